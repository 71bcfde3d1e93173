"""``anchortools data info DIR``: what a data set holds."""

from __future__ import annotations

import argparse
import json

from .errors import report


def register(subparsers) -> None:
    """Add the ``data`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser("data", help="inspect data sets", description="Inspect data-set directories.")
    sub = p.add_subparsers(dest="data_command", metavar="ACTION")
    info = sub.add_parser(
        "info",
        help="print what a data set holds",
        description=("Print the files, shapes, used/excluded counts, dt, state layout, parameters, seeds and "
                     "software versions of a data set (ours or in the paper authors' layout)."),
    )
    info.add_argument("dir", metavar="DIR", help="data-set directory")
    info.add_argument("--json", action="store_true", help="print the metadata as JSON")
    info.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_info(args: argparse.Namespace) -> int:
    """Run ``anchortools data info``: print a data set's summary (or its metadata as JSON).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 when the folder is not a readable data set.
    """
    from ..dataset_files import load_dataset

    try:
        ds = load_dataset(args.dir)
    except (ValueError, OSError) as exc:
        return report("data info", exc)
    if args.json:
        print(json.dumps(ds.metadata, indent=1, sort_keys=True))
    else:
        print(ds.summary())
    return 0
