"""``anchortools demo``: the core pipeline on the built-in synthetic arm.

Generates D2 and training/OOD-test trajectories from :mod:`anchortools.studies.synthetic`, selects
hyper-parameters on a validation split, fits the five predictors, rolls them out on the OOD
test set and prints Table I and the Prop. 1 certificates.
"""

from __future__ import annotations

from anchortools.cli.text import plain_text

#: Data-set sizes, and the MLP of the neural anchors (quick: a smaller one, to finish in seconds).
PRESETS = {
    "quick": {
        "data": {"n_equilibria": 1000, "n_train": 30, "n_test": 20, "n_steps": 200},
        "mlp": {"anchor__hidden_layer_sizes": (64, 128), "anchor__max_iter": 100},
    },
    "paper": {
        "data": {"n_equilibria": 4520, "n_train": 30, "n_test": 20, "n_steps": 200},
        "mlp": {},
    },
}


def register(subparsers) -> None:
    """Add the ``demo`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "demo",
        help="fit and score the five predictors on the built-in synthetic arm",
        description=plain_text(__doc__),
        epilog="example: anchortools demo --preset quick --out runs/demo",
    )
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick", help="data-set size (default: quick)")
    p.add_argument("--seed", type=int, default=0, help="seed of data and splits (default: 0)")
    p.add_argument("--out", default=None, help="folder for results.json and the fitted predictors (optional)")
    p.set_defaults(func=run)


def _check_out(out):
    """``--out`` as a Path, checked before the demo runs: a folder, or a path whose nearest
    existing parent is a writable folder (ValueError otherwise)."""
    import os
    from pathlib import Path

    if out is None:
        return None
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder (the demo writes results.json and the predictors into it)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"--out {out}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: folder {parent} is not writable")
    return out


def run(args) -> int:
    """Run ``anchortools demo``: fit, score and certify the predictors on the synthetic arm.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0; 2 (one line on stderr) when ``--out`` is not a usable folder (checked
        first) or a file cannot be written.
    """
    import sys
    import tempfile
    import time

    from anchortools.io.persistence import save_predictor
    from anchortools.core.files import write_json
    from anchortools.analysis.study import StudyConfig, format_table, run_study
    from anchortools.studies.synthetic import make_synthetic_dataset

    t0 = time.perf_counter()
    out = _check_out(args.out)  # before the demo runs, not after it
    preset = PRESETS[args.preset]
    equilibria, train, test = make_synthetic_dataset(seed=args.seed, **preset["data"])
    # identical seeded networks (NEURAL PRIOR, NEURAL HYBRID, their grid points) train once
    memory = tempfile.TemporaryDirectory(prefix="anchortools_demo_mlp_")
    config = StudyConfig(seed=args.seed, memory=memory.name)
    for name in ("neural_prior", "neural_hybrid"):
        config.fixed[name].update(preset["mlp"])
    print(
        f"synthetic arm: D2 {equilibria.count_text()} equilibria, D1 {train.count_text()} training and "
        f"{test.count_text()} OOD test trajectories of T = {test.n_steps} (dt = {test.dt} s)"
    )
    result = run_study(
        equilibria, train, test, config,
        progress=lambda msg: print(f"  {msg}", file=sys.stderr, flush=True),
    )
    print("\nOOD rollout scores (state RMSE normalised by training std; positions in cm):")
    print(format_table(result.summary["table1"]))
    print("\nStability certificate (Prop. 1, normalised coordinates):")
    for name, cert in result.summary["certificates"].items():
        exact = "exact" if cert["L_R_exact"] else "bound"
        print(
            f"  {name:<18} L_R = {cert['L_R']:.3f} ({exact}), (1-beta)(1+L_R) = {cert['contraction_factor']:.3f}"
            f" -> (11) {'holds' if cert['condition_11_holds'] else 'fails'}; bound (9) = {cert['bound_9']:.1f},"
            f" rollouts within it: {cert['rollout_check']['holds']}"
        )
    print(f"\ntotal {time.perf_counter() - t0:.1f} s")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name, predictor in result.predictors.items():
            save_predictor(predictor, out / f"{name}.npz")
        write_json(out / "results.json", result.summary)
        print(f"wrote {out / 'results.json'} and {len(result.predictors)} predictor files")
    return 0
