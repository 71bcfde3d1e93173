"""``anchortools learn``: learn an anchored predictor for an FMU (ours or anyone's).

Reads the FMU's model description (real inputs with min/max, real outputs, default step size),
makes D2 by settling runs at Latin-hypercube constant inputs and D1 by Eq. 16 excitation scaled
to the input box (a training and a harder OOD test distribution), fits the paper's predictors
with the study's selection protocol and writes OUT/results.json, OUT/report.md,
OUT/predictors/*.npz and the best predictor as a CasADi Function file
OUT/best_predictor.casadi (the certified model chosen by rollout validation; with memory where it
helps), with figures (error over time, per-output rollouts) in OUT/figures.
A Co-Simulation FMU steps itself; a Model Exchange one (used when there is no Co-Simulation
interface, or with --interface me) is integrated with fixed-step RK4, --me-substeps steps per
FMU step. A killed run resumes from OUT/data/.parts. An FMU call that takes longer than
--step-timeout (default 50 nominal step times of the preflight, at least 1 s), or data that
take longer than --timeout, stop the run with one line naming the FMU, the call and the time
(exit code 2; the hung worker is killed, finished tasks are kept and a rerun resumes); so does
an FMU that returns Fatal. An FMU without a default step size is stepped by --dt. FMUs without bounded real
inputs (declare min/max, or give --bounds), without outputs, or that fail to instantiate are
refused in one line (exit code 2). The export is the certified candidate with the lowest rollout
RMSE on held-out training trajectories (flagged when nothing is certified); a note names an
uncertified one that validates better, and a warning says
when fewer than half of the settling runs settle. Details: anchortools.fmu.learn.
"""

from __future__ import annotations

import math
import sys

from anchortools.cli.errors import report
from anchortools.cli.options import (
    add_dask_argument,
    add_progress_argument,
    dask_executor,
    start_values,
)
from anchortools.cli.text import plain_text


def register(subparsers) -> None:
    """Add the ``learn`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "learn",
        help="learn an anchored predictor for an FMU (data, fit, Table I, CasADi export)",
        description=plain_text(__doc__),
        epilog="example: anchortools learn fmus/van_der_pol_fmi2_cs.fmu --bounds u=-3:3 --dt 0.1 --out runs/vdp",
    )
    p.add_argument("fmu", metavar="FMU", help="path of the .fmu file (Co-Simulation or Model Exchange, FMI 2 or 3)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--inputs", default=None, metavar="NAMES", help="comma-separated inputs to excite (default: all real inputs)")
    p.add_argument("--outputs", default=None, metavar="NAMES", help="comma-separated outputs learned as the state (default: all real outputs)")
    p.add_argument("--dt", type=float, default=None, metavar="S",
                   help="sample period in s, a multiple of the FMU's step size (default: the step size)")
    p.add_argument("--preset", choices=["quick", "full"], default="quick", help="data sizes (default: quick)")
    p.add_argument("--workers", type=int, default=1, metavar="N", help="worker processes for the data (default: 1)")
    add_dask_argument(p)
    p.add_argument("--seed", type=int, default=0, help="data seed (default: 0)")
    p.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                   help="input range, for inputs without declared min/max (repeatable)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="start value of a parameter (repeatable)")
    p.add_argument("--settle-time", type=float, default=None, metavar="S",
                   help="time limit of a settling run in s (default: the FMU's default stop time, or 10 s)")
    p.add_argument("--interface", choices=["cs", "me"], default=None,
                   help="FMU interface to simulate (default: Co-Simulation if present, else Model Exchange)")
    p.add_argument("--me-substeps", type=int, default=10, metavar="N",
                   help="RK4 steps per FMU step for Model Exchange (default: 10)")
    p.add_argument("--step-timeout", type=float, default=None, metavar="S",
                   help="longest one FMU call may take, in s (default: 50 nominal step times, at least 1 s)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="longest the data (preflight and simulations) may take in total, in s (default: no limit)")
    p.add_argument("--baselines", default=None, metavar="NAMES",
                   help="comma-separated baselines compared with the export on fresh inputs; <name>_h<k> has k past "
                        "samples (default: n4sid,mlp,dmdc_h2,mlp_h2; also dmdc, edmdc, sindyc)")
    add_progress_argument(p)
    p.set_defaults(func=run)


def _bounds(items) -> dict:
    out = {}
    for item in items:
        name, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            a, b = float(lo), float(hi)
        except ValueError:
            a = b = None
        if not sep or not sep2 or not name.strip() or a is None:
            raise ValueError(f"--bounds expects NAME=LO:HI, got {item!r}")
        out[name.strip()] = (a, b)
    return out


def _list(text):
    return None if text is None else [n.strip() for n in text.split(",") if n.strip()]


def run(args) -> int:
    """Run ``anchortools learn``.

    Parameters
    ----------
    args : argparse.Namespace

    Returns
    -------
    int
        0 on success, 2 (one line on stderr) for a refused FMU, bad options or a failed run.
    """
    # heavy (CasADi, FMPy, scikit-learn): imported when the command runs, not at CLI start-up
    from anchortools.fmu.learn import SettlingCriterion, learn_fmu
    from anchortools.fmu.learn_report import uncertified_note

    try:
        criterion = None
        if args.settle_time is not None:
            if not (math.isfinite(args.settle_time) and args.settle_time > 0):
                raise ValueError(f"--settle-time must be a finite number > 0 s, got {args.settle_time:g}")
            criterion = SettlingCriterion(t_max=args.settle_time, window=0.05 * args.settle_time)
        with dask_executor(args.dask) as executor:
            result = learn_fmu(args.fmu, args.out, inputs=_list(args.inputs), outputs=_list(args.outputs),
                               dt=args.dt, preset=args.preset, workers=args.workers, executor=executor,
                               seed=args.seed, bounds=_bounds(args.bounds), start_values=start_values(args.set),
                               criterion=criterion, interface=args.interface, me_substeps=args.me_substeps,
                               step_timeout=args.step_timeout, timeout=args.timeout,
                               baselines=_list(args.baselines), progress=not args.no_progress)
    except (ValueError, RuntimeError, ImportError, OSError, KeyError) as exc:
        return report("learn", exc)
    s = result.summary
    c2 = s["data"]["counts"]["D2_dataset.h5"]
    print(f"{s['fmu']['model_name']}: D2 {c2['n_used']}/{c2['n_total']} settled"
          + (f" ({c2['n_excluded']} excluded: {', '.join(f'{v} {k}' for k, v in c2['reasons'].items())})" if c2["n_excluded"] else ""))
    for w in s.get("warnings", []):
        print(f"anchortools learn: warning: {w}", file=sys.stderr)
    print(result.table)
    best, fresh = s["best"], s["best"]["fresh_inputs"]["export"]
    print(f"export: {best['name']}{'' if best['certified'] else ' (NOT certified)'} -> "
          f"{result.out_dir / best['casadi']['path']} (matches its rollout to {best['casadi']['max_abs_diff']:.2g}); "
          f"fresh inputs: one-step RMSE {fresh['one_step']:.4g} (persistence {fresh['persistence_one_step']:.4g}), "
          f"{fresh['horizon']}-step {fresh['rollout']:.4g} (zero {fresh['zero']:.4g}); report {result.out_dir / 'report.md'}")
    if s["best"].get("uncertified_better"):
        print(f"note: {uncertified_note(s['best']['uncertified_better'], result.out_dir)}")
    return 0
