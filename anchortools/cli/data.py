"""``anchortools data info DIR``: what a data set holds; ``anchortools data import``: CSV recordings of
a real plant as a data-set file (:mod:`anchortools.data.csv_import`)::

    anchortools data import --csv FILE [FILE ...] --inputs COLS --states COLS
        (--static | --split {train,test}) --out DIR [--time COL] [--dt S] [--window S]
        [--hold S] [--max-gap S] [--label KEY=VALUE ...] [--append]

``COLS`` is a comma-separated list of column names; one line per written file is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import textwrap

from anchortools.cli.errors import report


def register(subparsers) -> None:
    """Add the ``data`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser("data", help="inspect data sets, import measured ones",
                              description="Inspect data-set directories; import CSV recordings into one.")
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
    _register_import(sub)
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
    from anchortools.data.dataset_files import load_dataset

    try:
        ds = load_dataset(args.dir)
    except (ValueError, OSError) as exc:
        return report("data info", exc)
    if args.json:
        print(json.dumps(ds.metadata, indent=1, sort_keys=True))
    else:
        print(ds.summary())
    return 0


_IMPORT_EXAMPLE = """\
D2 from a staircase of held commands, then D1 train and test from runs of the tail:
  anchortools data import --csv steps.csv --time t --inputs pwm --states theta --static --hold 2 --out tail
  anchortools data import --csv run1.csv run2.csv --time t --inputs pwm --states theta \\
      --split train --dt 0.03 --window 6 --label switching_hz=0.5 --out tail
  anchortools data import --csv run3.csv --time t --inputs pwm --states theta --split test --window 6 --out tail
  anchortools data info tail
"""


def _columns(text: str) -> list[str]:
    names = [c.strip() for c in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of column names")
    return names


def _register_import(sub) -> None:
    imp = sub.add_parser(
        "import",
        help="write a data-set file from CSV recordings (e.g. angles tracked in video)",
        description=textwrap.fill(
            "Write one file of data-set directory DIR from CSV files with a header row: D2_dataset.h5 "
            "(--static: every row is an equilibrium, or with --hold the end of each constant-input segment) or "
            "D1_train.h5 / D1_test.h5 (--split: resampled to dt, states linearly, inputs by zero-order hold, "
            "split at gaps, cut into windows). Rows with a NaN are dropped and counted. Three calls (--static, "
            "--split train, --split test) make a data set for `anchortools data info` and `reproduce --data`.",
            width=88,
        ),
        epilog=_IMPORT_EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    imp.add_argument("--csv", nargs="+", required=True, metavar="FILE",
                     help="CSV recordings (comma-separated, one header row, or the 3 of a DeepLabCut file)")
    imp.add_argument("--time", metavar="COL", help="time column, s (needed for --split and --hold)")
    imp.add_argument("--inputs", required=True, type=_columns, metavar="COLS", help="input columns, e.g. pwm1,pwm2")
    imp.add_argument("--states", required=True, type=_columns, metavar="COLS", help="state columns, e.g. theta")
    what = imp.add_mutually_exclusive_group(required=True)
    what.add_argument("--static", action="store_true", help="write the equilibria, D2_dataset.h5")
    what.add_argument("--split", choices=("train", "test"), help="write the trajectories D1_train.h5 or D1_test.h5")
    imp.add_argument("--out", required=True, metavar="DIR", help="data-set directory (created if needed)")
    imp.add_argument("--dt", type=float, metavar="S",
                     help="sample period, s, at most 10 times finer than each file's median interval (default: "
                          "that of a D1 file in DIR, else the median interval of the first file if the intervals "
                          "agree within 1 %%)")
    imp.add_argument("--window", type=float, metavar="S",
                     help="trajectory length, s, a whole number of dt; each piece is cut into consecutive windows "
                          "(default: one trajectory per piece, truncated to the shortest piece; appending, the "
                          "file's length)")
    imp.add_argument("--hold", type=float, metavar="S",
                     help="with --static: one equilibrium per constant-input segment lasting S s or more, the mean "
                          "of the states over its last S s")
    imp.add_argument("--max-gap", type=float, metavar="S",
                     help="split a recording where valid rows are more than S s apart (default: 5 median intervals)")
    imp.add_argument("--label", action="append", default=[], metavar="KEY=VALUE",
                     help="with --split: stored with every trajectory (plain decimal numbers as floats, which "
                          "must be finite); repeatable, each KEY once")
    imp.add_argument("--append", action="store_true", help="add to an existing file instead of refusing")
    imp.set_defaults(func=run_import)


def run_import(args: argparse.Namespace) -> int:
    """Run ``anchortools data import``: write one data-set file and print its summary line.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 on bad settings or files or a full disk.
    """
    from anchortools.data.csv_import import import_csv

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        return report("data import", f"--out {args.out}: exists and is not a folder")
    try:
        result = import_csv(args.csv, args.out, target="static" if args.static else args.split, inputs=args.inputs,
                            states=args.states, time=args.time, dt=args.dt, window=args.window, hold=args.hold,
                            max_gap=args.max_gap, labels=args.label, append=args.append)
    except (ValueError, OSError) as exc:
        return report("data import", exc)
    print(result.summary())
    return 0
