"""The one error format of the command line: ``anchortools <command>: error: <one line>`` on
stderr, exit code 2 (:data:`EXIT_ERROR`), for bad arguments, bad or unreadable files, a full
disk and a refused run alike (``argparse``'s own usage errors have the same form and code)."""

from __future__ import annotations

import sys

__all__ = ["EXIT_ERROR", "report"]

#: Exit code of every failed command.
EXIT_ERROR = 2


def report(command: str, error) -> int:
    """Print ``anchortools <command>: error: <error>`` (its first line) on stderr.

    Parameters
    ----------
    command : str
        The command as typed, e.g. ``"cosim"`` or ``"data info"``.
    error : str or BaseException
        What went wrong.

    Returns
    -------
    int
        :data:`EXIT_ERROR`.
    """
    text = str(error).strip() or type(error).__name__
    lines = text.splitlines()
    line = lines[0] + (" (...)" if len(lines) > 1 else "")
    print(f"anchortools {command}: error: {line}", file=sys.stderr)
    return EXIT_ERROR
