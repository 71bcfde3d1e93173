"""``anchortools generate``: make (or resume making) the paper's data sets."""

from __future__ import annotations

import argparse

from anchortools.cli.errors import report
from anchortools.cli.options import add_dask_argument, add_progress_argument, dask_executor


def register(subparsers) -> None:
    """Add the ``generate`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "generate",
        help="generate the D2 equilibria and D1 train/OOD-test trajectories (resumable)",
        description=(
            "Generate the paper's data sets (D2: constant commands and their equilibria; D1: training "
            "and OOD test trajectories) into DIR as D2_dataset.h5, D1_train.h5 and D1_test.h5. "
            "Finished work is kept in DIR/.parts: rerun the same command after an interruption to resume."
        ),
    )
    p.add_argument("--preset", choices=("quick", "paper"), default="quick",
                   help="quick: 452 equilibria, 6 + 4 trajectories of T = 200; paper: 4520, 30 + 20 of T = 200 "
                        "(default: quick)")
    p.add_argument("--arm", choices=("stiff", "dynamic", "resonant"), default=None,
                   help="arm regime (anchortools.studies.regimes.ARMS): stiff, the L = 0.4 m arm with the original training "
                        "and OOD commands (nearly quasi-static data); dynamic, the L = 0.8 m arm whose first mode "
                        "lies in the OOD band; resonant, the same arm with training commands that reach its first mode "
                        "(default: dynamic, as for reproduce; stiff's commands with --plant)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: number of CPUs; 1 runs in this process)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="master seed (default: 0)")
    p.add_argument("--plant", default=None, metavar="NAME",
                   help="plant: a name of `anchortools fmu list` (default: the arm of --arm) or "
                        "'module:callable', a zero-argument factory of a fmu_models.base.Plant, generated with the "
                        "stiff regime's commands; not with --arm dynamic, which has its own plant")
    add_dask_argument(p)
    add_progress_argument(p, "progress bar")
    p.add_argument("--keep-parts", action="store_true", help="keep DIR/.parts after the files are written")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``anchortools generate``: generate (or resume) a data set.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 on bad arguments or a failed generation.
    """
    from anchortools.data.generation import generate_dataset, plant_factory_from_name
    from anchortools.studies.regimes import ARMS

    try:
        arm = args.arm or ("dynamic" if args.plant is None else "stiff")
        regime = ARMS[arm]
        if args.plant is not None and arm != "stiff":
            raise ValueError(f"--plant cannot be combined with --arm {arm}: that regime has its own plant")
        factory = regime.plant if args.plant is None else plant_factory_from_name(args.plant)
        preset = regime.generation(args.preset)
        with dask_executor(args.dask) as executor:
            result = generate_dataset(args.out, preset, plant_factory=factory, workers=args.workers,
                                      seed=args.seed, executor=executor, progress=not args.no_progress,
                                      keep_parts=args.keep_parts)
    except (ValueError, RuntimeError, ImportError, OSError) as exc:
        return report("generate", exc)
    if args.no_progress:
        print(result.summary())
    return 0
