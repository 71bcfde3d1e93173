"""``anchortools reproduce STUDY``: regenerate a study of the paper, with its report.

Studies: ``continuum`` (:mod:`anchortools.studies.continuum`), ``softtail``
(:mod:`anchortools.studies.softtail`) and ``benchmarks``
(:mod:`anchortools.studies.benchmarks`). The study modules are imported when a study runs.
"""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from anchortools.studies.benchmarks_config import PRESETS as BENCHMARK_PRESETS
from anchortools.cli.errors import report
from anchortools.cli.options import add_progress_argument

#: Studies, in the order of ``anchortools reproduce --help``.
STUDIES = ("continuum", "softtail", "benchmarks")


def register(subparsers) -> None:
    """Add the ``reproduce`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser("reproduce", help="reproduce a study of the paper (results.json, report.md, figures)")
    studies = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    _add_continuum(studies)
    _add_softtail(studies)
    _add_benchmarks(studies)


@contextlib.contextmanager
def _remove_if_left_empty(out):
    """A study that fails before writing anything leaves no empty output folder behind (a
    folder that existed before is kept)."""
    out = Path(out)
    existed = out.exists()
    try:
        yield
    except BaseException:
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


# ---------------------------------------------------------------------------- continuum
def _add_continuum(studies) -> None:
    p = studies.add_parser(
        "continuum",
        help="Reproduce the paper's continuum-arm study (Sec. III-IV, Table I, Figs. 4-5, sweeps, baselines).",
        description=(
            "Reproduce the paper's continuum-arm study (Sec. III-IV, Table I, Figs. 4-5, sweeps, baselines) per arm "
            "regime (dynamic: the paper's arm with training below the OOD band; resonant: the same arm with training "
            "that reaches its first mode; stiff: almost quasi-static) and data seed: generate the data set "
            "if it is missing, select hyper-parameters on a validation split, fit the five predictors, roll them out "
            "on the OOD test set, compare three hyper-parameter selections, compute the diagnostics (quasi-static "
            "error, frequency response, learned modes, win rates), run the sweeps and the extra baselines, and "
            "write OUT/results.json, OUT/report.md and the figures (OUT/<arm>/). The quick preset studies the "
            "dynamic arm on one data seed; the paper preset the three arms on three seeds and draws the regime maps "
            "(per arm, and the two-axis map of training band x test band). "
            "Finished stages are kept in .stages folders: rerun the same command after an interruption to resume."
        ),
    )
    # the choices of reproduction.continuum.PRESETS (not imported here: the study module is heavy)
    p.add_argument("--preset", choices=("paper", "quick"), default="quick", help="study size (default: quick)")
    p.add_argument("--out", required=True, help="output folder (results.json, report.md, figures)")
    p.add_argument("--data", default=None,
                   help="an existing data set folder, ours or the paper authors' (default: generate one per arm and seed into OUT/<arm>/seed<k>/data)")
    p.add_argument("--arms", default=None, metavar="NAME[,NAME]",
                   help="arm regimes to study instead of the preset's (dynamic, resonant, stiff)")
    p.add_argument("--seeds", default=None, metavar="K[,K]", help="data seeds instead of the preset's (e.g. 0,1,2)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (default: one per CPU): data sets and maps in parallel, or the data generation")
    p.add_argument("--map", action="store_true",
                   help="run the fine two-axis regime map (training band x test band, 7 x 7) instead of the preset's")
    p.add_argument("--no-intercepts", action="store_true",
                   help="fit the linear anchors and residuals without intercepts, as the authors' code does")
    add_progress_argument(p, "progress bars")
    p.add_argument("--record", action="store_true", help="also write Rerun recordings to OUT/<arm>/recordings")
    p.set_defaults(func=run_continuum)


def _names(text: str | None) -> tuple | None:
    return None if text is None else tuple(t.strip() for t in text.split(",") if t.strip())


def _seeds(text: str | None) -> tuple | None:
    """``--seeds K[,K]`` as a tuple of ints; None when not given, () when malformed."""
    names = _names(text)
    if names is None:
        return None
    return tuple(int(s) for s in names) if names and all(s.isdigit() for s in names) else ()


def run_continuum(args: argparse.Namespace) -> int:
    """Run ``anchortools reproduce continuum``: the continuum-arm study; prints Table I.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 for a bad argument (``--data`` not a folder, bad ``--arms`` or
        ``--seeds``).
    """
    import dataclasses

    import numpy as np

    from anchortools.studies.continuum import PRESETS, reproduce_continuum
    from anchortools.analysis.study import format_table
    from anchortools.studies.styles import LABELS

    def fail(message: str) -> int:
        return report("reproduce continuum", message)

    if args.data is not None and not Path(args.data).is_dir():
        return fail(f"--data {args.data} is not a folder")
    config = PRESETS[args.preset]
    arms, seeds = _names(args.arms), _seeds(args.seeds)
    if arms is not None:
        config = dataclasses.replace(config, arms=arms)
    if seeds == ():
        return fail(f"--seeds must be non-negative integers separated by commas, got {args.seeds!r}")
    if seeds is not None:
        config = dataclasses.replace(config, data_seeds=seeds)
    if args.map:
        from anchortools.studies.continuum_map import BAND_MAPS

        config = dataclasses.replace(config, band_map=BAND_MAPS["fine"])
    if args.no_intercepts:
        config = dataclasses.replace(config, intercepts=False)
    with _remove_if_left_empty(args.out):  # a bad --arms is a ValueError: one line from the CLI's handler
        results = reproduce_continuum(args.out, config=config, data_dir=args.data, workers=args.workers,
                                      progress=not args.no_progress, record=args.record)
    for regime_name, regime in results["regimes"].items():
        for seed, res in regime["seeds"].items():
            d = res["dataset"]
            print(f"{regime_name} arm, data seed {seed}: D2 {d['equilibria']['used']}/{d['equilibria']['total']}, "
                  f"train {d['train']['used']}/{d['train']['total']}, test {d['test']['used']}/{d['test']['total']}")
            print(format_table({k: {m: (np.nan if v is None else v) for m, v in row.items()}
                                for k, row in res["table1"].items()}))
            for name, reason in res.get("failed", {}).items():
                print(f"  {LABELS.get(name, name)}: {reason}")
        for name, c in regime["summary"]["claims"].items():
            per = ", ".join("n/a" if m is None else f"{100 * m:+.1f} %" for m in c["measured"])
            print(f"  {name}: measured {per} (holds on {c['holds']} of {c['n']}), paper {100 * c['paper']:.0f} %")
        cert = regime["summary"].get("certified")
        if cert:
            figures = ", ".join("n/a" if b is None else f"{b:.2f} / {t:.2f}"
                                for b, t in zip(cert["backbone_rmse_cm"], cert["tip_rmse_cm"], strict=True))
            print(f"  certified anchored predictor, backbone / tip cm: {figures}; beats every other model on "
                  f"{cert['beats_all']} of {cert['n']} data seed(s)")
    bm = results.get("band_map")
    if bm:
        s = bm["summary"]
        print(f"two-axis regime map: {s['n_cells']} cells; HYBRID beats both EQUILIBRIUM PRIOR and RESIDUAL in "
              f"{s['n_hybrid_beats_both']}; {bm['seconds']:.0f} s")
    print(f"wrote {Path(args.out) / 'results.json'} and {Path(args.out) / 'report.md'} "
          f"in {results['timings']['total_s']:.0f} s")
    return 0


# ---------------------------------------------------------------------------- soft tail
def _add_softtail(studies) -> None:
    p = studies.add_parser(
        "softtail",
        help="Reproduce the paper's soft-tail study (Sec. IV-A, Fig. 6 f-h): actuation-frequency shift.",
        description=(
            "Reproduce the paper's soft-tail study (Sec. IV-A, Fig. 6 f-h) on the simulated two-pump PneuNet tail or on "
            "measured data (--data, e.g. from 'anchortools data import'): D2 from static PWM holds, D1 from 0.25 Hz "
            "antagonistic pump switching, open-loop tests at 0.5 and 1 Hz with the PWM levels unchanged. Fits "
            "EQUILIBRIUM PRIOR, RESIDUAL, HYBRID and the neural variants with the arm's protocol and writes "
            "OUT/results.json, OUT/report.md and the figures. The quick preset uses one data seed, the paper preset three."
        ),
        epilog="example: anchortools reproduce softtail --preset quick --out runs/softtail",
    )
    p.add_argument("--preset", choices=("paper", "quick", "hardware", "hardware-wall", "hardware-creep",
                                        "hardware-hysteresis", "hardware-pump", "hardware-tracking"), default="quick",
                   help="study size; hardware: SoftTail.hardware() under the paper's test conditions, "
                        "hardware-EFFECT: one effect only (default: quick)")
    p.add_argument("--out", required=True, help="output folder (results.json, report.md, figures)")
    p.add_argument("--data", default=None,
                   help="an existing data set folder (one state: the bending angle; two pump inputs; test runs "
                        "labelled with switching_hz) instead of generating one per data seed into OUT/seed<k>/data")
    p.add_argument("--angle-unit", choices=("rad", "deg"), default="rad",
                   help="unit of the stored angle (generated data: rad; default rad)")
    p.add_argument("--seeds", default=None, metavar="K[,K]", help="data seeds instead of the preset's (e.g. 0,1,2)")
    add_progress_argument(p, "progress lines on stderr")
    p.add_argument("--record", action="store_true", help="also write Rerun recordings to OUT/recordings")
    p.set_defaults(func=run_softtail)


def run_softtail(args: argparse.Namespace) -> int:
    """Run ``anchortools reproduce softtail``: prints the mean RMSE per frequency and the claims.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 for a bad argument (``--data`` not a folder, bad ``--seeds``).
    """
    import dataclasses

    from anchortools.io.reports import fmt, markdown_table
    from anchortools.studies.softtail import PRESETS, reproduce_softtail
    from anchortools.studies.styles import LABELS

    def fail(message: str) -> int:
        return report("reproduce softtail", message)

    if args.data is not None and not Path(args.data).is_dir():
        return fail(f"--data {args.data} is not a folder")
    if args.data is not None and args.seeds is not None:
        return fail("--seeds chooses generated data sets; a given data set (--data) is studied as it is")
    config = dataclasses.replace(PRESETS[args.preset], angle_unit=args.angle_unit)
    seeds = _seeds(args.seeds)
    if seeds == ():
        return fail(f"--seeds must be non-negative integers separated by commas, got {args.seeds!r}")
    if seeds is not None:
        config = dataclasses.replace(config, data_seeds=seeds)
    with _remove_if_left_empty(args.out):
        results = reproduce_softtail(args.out, config=config, data_dir=args.data, progress=not args.no_progress,
                                     record=args.record)
    means = results["summary"]["mean_rmse_deg"]
    seeds_text = "given data" if args.data is not None else "data seed " + " / ".join(results["seeds"])
    print(f"mean angle RMSE (deg) per test frequency, {seeds_text}")
    rows = [[LABELS.get(name, name)] + [" / ".join(fmt(v, ".2f", "inf") for v in means[label][name]) for label in means]
            for name in next(iter(means.values()))]
    print(markdown_table(["predictor"] + list(means), rows))
    for seed, res in results["seeds"].items():
        for name, reason in res["study"].get("failed", {}).items():
            print(f"  {LABELS.get(name, name)} ({'given data' if seed == 'given' else 'data seed ' + seed}): {reason}")
    for name, c in results["summary"]["claims"].items():
        per = ", ".join("n/a" if m is None else f"{100 * m:+.1f} %" for m in c["measured"])
        print(f"  {name}: at least {per} (holds on {c['holds']} of {c['n']}, reproduced on {c['reproduced']} of "
              f"{c['n']}), paper at least {100 * c['paper']:.0f} %")
    bm = results.get("band_map")
    if bm:
        s = bm["summary"]
        print(f"two-axis regime map: {s['n_cells']} cells; HYBRID beats both EQUILIBRIUM PRIOR and RESIDUAL in "
              f"{s['n_hybrid_beats_both']}; {bm['seconds']:.0f} s")
    print(f"wrote {Path(args.out) / 'results.json'} and {Path(args.out) / 'report.md'} "
          f"in {results['timings']['total_s']:.0f} s")
    return 0


# ---------------------------------------------------------------------------- benchmarks
def _add_benchmarks(studies) -> None:
    p = studies.add_parser(
        "benchmarks",
        help="Sec. IV-B benchmarks: pendulum-cart (Table II) and Van der Pol (Fig. 6 i-k) against residual Koopman.",
        description=(
            "Sec. IV-B benchmarks: pendulum-cart (Table II) and Van der Pol (Fig. 6 i-k). The physics-prior HYBRID "
            "(with the core study's saturation; an unsaturated ablation beside it) against Bruder, Bombara & Wood's "
            "residual Koopman model K_c in both of its modes, K_p, K_d and the template model alone, all fitted on "
            "the same fit split and tuned on the same validation split. --preset quick runs a reduced protocol in "
            "about a minute; --preset paper the full one (about 5-7 minutes on 2 cores)."
        ),
        epilog="example: anchortools reproduce benchmarks --preset quick --out runs/benchmarks",
    )
    p.add_argument("--preset", choices=sorted(BENCHMARK_PRESETS), default="quick",
                   help="protocol size: quick (~1-2 min, reduced) or paper (full protocol); default quick")
    p.add_argument("--out", required=True, help="output folder for results.json, report.md and figures")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    add_progress_argument(p, "progress lines on stderr")
    p.add_argument("--record", action="store_true", help="also write Rerun recordings to OUT/recordings")
    p.set_defaults(func=run_benchmarks)


def run_benchmarks(args: argparse.Namespace) -> int:
    """Run ``anchortools reproduce benchmarks``: the Sec. IV-B benchmarks; prints Table II.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 for a negative ``--seed``.
    """
    from anchortools.io.reports import markdown_table
    from anchortools.studies.benchmarks import reproduce_benchmarks
    from anchortools.studies.benchmarks_tables import TABLE2_HEADERS, table2_rows, vdp_rows

    if args.seed < 0:
        return report("reproduce benchmarks", f"--seed must be >= 0, got {args.seed}")
    with _remove_if_left_empty(args.out):
        results = reproduce_benchmarks(args.out, preset=args.preset, seed=args.seed, progress=not args.no_progress,
                                       record=args.record)
    for key, case in results["pendulum_cart"]["cases"].items():
        print(f"\nPendulum-cart |F| <= {case['force_bound']:g} N" + (" (Table II)" if key == "F1" else " (stress test)"))
        print(markdown_table(TABLE2_HEADERS, table2_rows(case["horizons"], with_paper=key == "F1")))
    for name in ("ood", "id"):
        block = results["van_der_pol"]["tests"][name]
        print(f"\nVan der Pol {name.upper()}: catastrophic rate (count) of {block['n_trials_per_m']} trials per m")
        print(markdown_table(["method"] + [f"m = {m}" for m in block["m"]] + ["max"], vdp_rows(block)))
    print(f"\ntotal {results['timings']['total_s']:.1f} s; wrote {Path(args.out) / 'report.md'}")
    return 0
