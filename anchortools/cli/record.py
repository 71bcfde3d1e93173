"""``anchortools record``: Rerun recordings of saved predictors' rollouts on a data set's test split.

Loads the data set and every predictor file, rolls each predictor out open loop on the OOD test
trajectories and writes one ``.rrd`` per trajectory into the output folder (see
:mod:`anchortools.io.recording` for what a recording holds). Open them with ``rerun DIR/*.rrd``.
Nothing opens a window or a socket unless ``--spawn`` or ``--serve`` is given; Rerun's usage
analytics are off for this command and the viewer it starts.
"""

from __future__ import annotations

from anchortools.cli.errors import report
from anchortools.cli.options import add_allow_legacy_argument
from anchortools.cli.text import plain_text


def register(subparsers) -> None:
    """Add the ``record`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "record",
        help="write Rerun .rrd recordings of predictor rollouts on the test trajectories",
        description=plain_text(__doc__),
        epilog="example: anchortools record --data data/quick --model runs/demo/hybrid.npz "
               "runs/demo/residual.npz --out runs/rrd --traj 0 3",
    )
    p.add_argument("--data", required=True, metavar="DATA_DIR", help="data-set folder (D2/D1 HDF5 files)")
    p.add_argument("--model", required=True, nargs="+", metavar="MODEL_FILE",
                   help="saved predictor file(s) (.npz); each is named by its file stem")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the .rrd files (created)")
    p.add_argument("--traj", type=int, nargs="+", default=None, metavar="I",
                   help="indices of the test trajectories to record, as 'anchortools data info' counts them "
                        "(in the file; default: all usable ones)")
    p.add_argument("--frames", action="store_true", help="also record body frames at the sample points (larger files)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="open the recordings in a native Rerun viewer (needs a display)")
    view.add_argument("--serve", action="store_true",
                      help="serve the recordings to a web browser on 127.0.0.1 until interrupted")
    add_allow_legacy_argument(p)
    p.set_defaults(func=run)


class _UsageError(Exception):
    """A problem with the command's arguments or inputs, reported without a traceback."""


def _check_model_files(paths) -> list:
    from pathlib import Path

    files = [Path(p) for p in paths]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        raise _UsageError(f"model file(s) not found: {', '.join(missing)}")
    stems = [f.stem for f in files]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise _UsageError(f"model files share the name(s) {dup}; predictors are named by file stem, rename one")
    return files


def _load_test_set(data_dir):
    import sys
    from pathlib import Path

    from anchortools.data.dataset_files import FILE_TEST, load_dataset, read_trajectories_file

    data = Path(data_dir)
    if not data.is_dir():
        raise _UsageError(f"data-set folder {data} not found")
    if not (data / FILE_TEST).is_file():
        raise _UsageError(f"data set {data} has no test trajectories ({FILE_TEST} is missing); "
                          f"record needs the test split")
    try:
        n_test = read_trajectories_file(data / FILE_TEST)[0].shape[0]
    except (OSError, ValueError):
        n_test = None  # unreadable: load_dataset below says why
    if n_test == 0:
        raise _UsageError(f"data set {data} has no test trajectories ({FILE_TEST} holds 0); "
                          f"record needs the test split")
    try:
        ds = load_dataset(data)
    except (FileNotFoundError, ValueError) as exc:
        raise _UsageError(f"cannot load data set {data}: {exc}") from None
    for warning in ds.input_warnings():  # recorded anyway, but not silently
        print(f"anchortools record: warning: {warning}", file=sys.stderr)
    return ds


def _load_predictors(files, n_x: int, n_u: int, allow_legacy: bool = False) -> dict:
    from anchortools import load_predictor

    predictors = {}
    for f in files:
        try:
            pred = load_predictor(f, allow_legacy=allow_legacy)
        except (OSError, ValueError) as exc:
            raise _UsageError(f"cannot load model file {f}: {exc}") from None
        if (pred.n_x_, pred.n_u_) != (n_x, n_u):
            raise _UsageError(f"model {f} was fitted for n_x={pred.n_x_}, n_u={pred.n_u_} but the data set has "
                              f"n_x={n_x}, n_u={n_u}")
        predictors[f.stem] = pred
    return predictors


def _select(test, traj):
    """The test trajectories to record and their indices in the file (the indices ``data
    info`` reports; trajectories excluded for non-finite values have an index but no record)."""
    n_file = test.n_traj + test.n_excluded
    kept = [i for i in range(n_file) if i not in set(test.excluded)]
    if traj is None:
        return test, kept
    bad = [i for i in traj if not 0 <= i < n_file]
    if bad:
        raise _UsageError(f"--traj {bad} out of range: the test file holds {n_file} trajectories (0..{n_file - 1})")
    excluded = [i for i in traj if i in set(test.excluded)]
    if excluded:
        raise _UsageError(f"--traj {excluded}: excluded from the data set (non-finite values); usable: "
                          f"{kept[:20]}{' ...' if len(kept) > 20 else ''}")
    position = {f: k for k, f in enumerate(kept)}
    return test.subset([position[i] for i in traj]), list(traj)


def _predictor_params(files, predictors) -> dict:
    from anchortools.io.persistence import describe_predictor

    return {name: {"file": str(f), **describe_predictor(pred)}
            for f, (name, pred) in zip(files, predictors.items())}


def run(args) -> int:
    """Run ``anchortools record``: write Rerun recordings of the predictors' test rollouts.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 on bad usage (missing files, mismatched predictors).
    """
    import os
    import time

    # Rerun's usage analytics off for this process and every rerun process it starts
    # (anchortools.io.recording.ANALYTICS_OFF_ENV: Rerun skips analytics when CI is set).
    from anchortools.io.recording import ANALYTICS_OFF_ENV

    for key, value in ANALYTICS_OFF_ENV.items():
        os.environ.setdefault(key, value)
    try:
        return _record(args, time.perf_counter())
    except _UsageError as exc:
        return report("record", exc)


def _record(args, t0) -> int:
    import time

    from anchortools.io.recording import RecordingError, open_viewer, record_results
    from anchortools.core.rollouts import rollout_trajectories

    files = _check_model_files(args.model)
    ds = _load_test_set(args.data)
    test, indices = _select(ds.test, args.traj)
    predictors = _load_predictors(files, ds.layout.n_x, test.n_u, args.allow_legacy)
    predictions = {name: rollout_trajectories(p, test) for name, p in predictors.items()}
    width = max(2, len(str(ds.test.n_traj + ds.test.n_excluded - 1)))
    common = dict(
        names=[f"traj_{i:0{width}d}" for i in indices],
        metadata={"path": str(ds.path), "test_indices": indices, **ds.metadata},
        predictor_params=_predictor_params(files, predictors),
    )
    try:
        paths = record_results(args.out, test, predictions, layout=ds.layout, frames=args.frames, **common)
    except RecordingError as exc:
        raise _UsageError(str(exc)) from None
    size = sum(p.stat().st_size for p in paths)
    print(f"recorded {len(paths)} trajectories x ({len(predictors)} predictors + truth) of T = {test.n_steps} "
          f"into {args.out}: {size / 1e6:.2f} MB in {time.perf_counter() - t0:.1f} s")
    for p in paths:
        print(f"  {p}")
    if args.spawn or args.serve:
        proc = open_viewer(paths, serve=args.serve)
        if args.serve:
            print("serving on 127.0.0.1 (the address is printed by rerun above); Ctrl-C to stop")
            try:
                proc.wait()
            except KeyboardInterrupt:
                proc.terminate()
                proc.wait()
    else:
        print(f"open with: rerun {args.out}/*.rrd")
    return 0
