"""The ``anchortools`` command line.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``, which adds its parser and sets ``func`` (called with the parsed
arguments; its return value is the exit code). Heavy imports happen inside ``func``.

Other installed packages add subcommands through the ``anchortools.commands`` entry-point
group (``name = "module:register"``, ``register(subparsers)`` as above; e.g. ``control`` from
:mod:`export`): a plugin is imported only when its command is chosen (``--help`` lists it by
name), so this package never imports them otherwise.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from anchortools.cli.errors import OneLineParser, report

#: Command modules, in the order they appear in ``anchortools --help``.
COMMAND_MODULES = ["demo", "generate", "data", "reproduce", "record", "fmu", "cosim", "learn"]


PLUGIN_GROUP = "anchortools.commands"


def _plugins() -> dict:
    """Entry points of :data:`PLUGIN_GROUP` by command name (built-in names win)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP) if ep.name not in COMMAND_MODULES}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser of every built-in command and of the plugin chosen in ``argv``.

    Parameters
    ----------
    argv : list of str, optional
        The arguments to be parsed: a plugin named by their first positional is loaded (and
        registers its real parser); the other plugins appear as names only.
    """
    parser = OneLineParser(
        prog="anchortools",
        description="Equilibrium-anchored predictors for soft and continuum robots.",
    )
    parser.add_argument("--version", action="version", version=f"anchortools {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").register(subparsers)
    chosen = next((a for a in (argv or []) if not a.startswith("-")), None)
    for name, ep in _plugins().items():
        if name == chosen:
            ep.load()(subparsers)
        else:
            subparsers.add_parser(name, help=f"(plugin {ep.value})")
    return parser


def _version() -> str:
    from anchortools import __version__

    return __version__


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings on the command line: ``warning: <message>`` on stderr, without the Python source line."""
    print(f"warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand.

    Bad input, a full disk or a refused run (``ValueError``, ``OSError``, ``RuntimeError``) is
    reported in one line on stderr, ``anchortools <command>: error: ...``, with exit code 2
    (:mod:`anchortools.cli.errors`); set ``ANCHORTOOLS_TRACEBACK`` for the full traceback.
    Ctrl-C ends with one line and exit code 130 (finished stages are kept: the same command
    resumes); warnings are printed as ``warning: <message>``.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit code: 0 on success, 2 on any error, bad usage or without a subcommand, 1 when the
        output pipe was closed, 130 when interrupted.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with warnings.catch_warnings():  # restores the caller's warning display afterwards
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"anchortools {args.command}: interrupted; run the same command again to resume what it had "
              "finished", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `anchortools data info DIR | head`: stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (ValueError, OSError, RuntimeError) as exc:
        # bad input (arguments, files, parameters), a full disk, a refused run: one line, not a
        # traceback, unless asked for
        if os.environ.get("ANCHORTOOLS_TRACEBACK"):
            raise
        action = next((getattr(args, a) for a in ("study", "data_command", "fmu_command") if getattr(args, a, None)), None)
        return report(f"{args.command} {action}" if action else args.command, exc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
