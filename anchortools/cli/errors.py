"""The one error format of the command line: ``anchortools <command>: error: <one line>`` on
stderr, exit code 2 (:data:`EXIT_ERROR`), for bad arguments, bad or unreadable files, a full
disk and a refused run alike (usage errors too: :class:`OneLineParser`)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["EXIT_ERROR", "OneLineParser", "report"]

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


class OneLineParser(argparse.ArgumentParser):
    """An ``argparse`` parser whose usage errors are one line, without the usage block (that is
    what ``--help`` shows), naming the command they concern; its subcommands' parsers are of
    this class too.

    Parameters
    ----------
    *args, **kwargs
        As for :class:`argparse.ArgumentParser`.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        """As :meth:`argparse.ArgumentParser.parse_known_args`, but unknown arguments are refused
        by the (sub)command's own parser, so that the error names it (argparse leaves them to the
        top-level parser).

        Parameters
        ----------
        args : list of str, optional
        namespace : argparse.Namespace, optional
        """
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras

    def error(self, message: str):
        """Print ``<prog>: error: <message> (see <prog> --help)`` on stderr and exit with :data:`EXIT_ERROR`.

        Parameters
        ----------
        message : str
            What is wrong with the arguments.
        """
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(EXIT_ERROR)
