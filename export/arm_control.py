"""Closed-loop tip tracking of the Cosserat-rod arm with fitted predictors: ``anchortools control``.

For each saved predictor (``--model FILE``, :func:`anchortools.save_predictor`) and a target
(``point``: the rest tip under a constant command; ``circle``: the rest tips under a rotating
command), the arm (native :class:`fmu_models.rod.ContinuumArm`, or the arm FMU through FMPy with
``--fmu``) is driven for ``--samples`` 30 ms samples by

* ``mpc``: :class:`~export.controller.MPController` on the predictor alone (condensed QP for
  affine models, SQP-RTI otherwise): the parallel model (``DisturbanceEstimator("parallel")``,
  a slow output-disturbance filter), the offset-free steady-state target and the Lyapunov
  terminal cost of :mod:`export.controller`;
* ``mpc+ff``: the same MPC with the reference's static inverse as its input reference (a
  two-degree-of-freedom loop, :class:`~export.closed_loop.WithInputReference`, no target
  calculation);

and beside them the feed-forward of the static inverse alone (``feed_forward``). It writes
``results.json`` (one row per controller, the settings, the plant), ``results.md`` (the table)
and ``loop.rrd`` (Rerun: target, tip and predicted tip plan of every loop on a ``time``
timeline). With ``--fmu`` every loop also runs natively and the largest state difference is
reported (``fmu_vs_native``).

This module is the command's whole implementation; the ``anchortools`` CLI finds it through the
``anchortools.commands`` entry point (``register``), so :mod:`anchortools` never imports
:mod:`export`. ``python -m export.arm_control ...`` runs it without the CLI.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from anchortools.cli.text import plain_text
from anchortools.io.recording import software_versions
from anchortools.versions import __version__
from fmu_models import ContinuumArm
from fmu_models.packaging.cosim import FMUSimulator
from fmu_models.rod import PlantStepError

from .affine import affine_form, is_affine
from .closed_loop import InputSchedule, WithInputReference, circle_reference, point_reference, run_closed_loop
from .controller import ControllerConfig, DisturbanceEstimator, MPController
from .cost import TrackingWeights
from .linearise import state_affine

__all__ = ["ArmControlSettings", "arm_controller", "register", "run_arm_control", "main"]

POINT_COMMAND = (0.012, -0.004, 0.0)  # m of tendon displacement: a reachable tip about 12 cm off the axis
CIRCLE_AMPLITUDE, CIRCLE_PERIOD_S = 0.010, 6.0


@dataclass(frozen=True)
class ArmControlSettings:
    """The controller settings of the command (one place; recorded in results.json).

    Parameters
    ----------
    horizon : int, default=20
        N (samples of 30 ms).
    du_max : float, default=0.003
        Rate bound per sample (m of tendon displacement): what a tendon drive can follow.
    y_scale : float, default=0.01
        One output scale for x, y and z (m): the training spread of z is tiny, and weighting by
        it makes the controller chase millimetres of z with common-mode tendon pull.
    s : float, default=0.01
        Input-rate weight.
    r : float, default=1.0
        Weight of ``u - u_s`` (``mpc``: the steady-state target input).
    r_feedforward : float, default=10.0
        Weight of ``u - u_ff`` (``mpc+ff``: the static-inverse input).
    disturbance_gain : float, default=0.05
        Filter gain of the output disturbance: the feedback must be slower than the arm's
        settling (its step response overshoots by ~50% and creeps for ~40 samples), or the
        loop through a model that gets that transient wrong oscillates.
    target_regularisation : float, default=1e-2
        Tikhonov weight of the target calculation (keeps its weakly observable common-mode
        direction from winding up; see ``ControllerConfig.target_regularisation``).
    """

    horizon: int = 20
    du_max: float = 0.003
    y_scale: float = 0.01
    s: float = 0.01
    r: float = 1.0
    r_feedforward: float = 10.0
    disturbance_gain: float = 0.05
    target_regularisation: float = 1e-2


def arm_controller(model, arm, outputs, settings: ArmControlSettings | None = None, feedforward: bool = False):
    """The :class:`~export.controller.MPController` of the command for one predictor.

    Parameters
    ----------
    model : AnchoredPredictor
        Fitted on the arm (144 states, 3 inputs).
    arm : ContinuumArm
        For the input bounds.
    outputs : array of int (3,)
        The tip position's state entries.
    settings : ArmControlSettings, optional
    feedforward : bool, default=False
        True: the ``mpc+ff`` variant (input reference given per call, no target calculation).

    Returns
    -------
    MPController
    """

    st = settings or ArmControlSettings()
    target = terminal = None
    if not feedforward and (is_affine(model) or state_affine(model)):
        target = "steady_state"
        terminal = "lyapunov"
        if is_affine(model) and np.max(np.abs(np.linalg.eigvals(affine_form(model)[0]))) >= 1:
            terminal = None
    weights = TrackingWeights(y_scale=st.y_scale, s=st.s, r=st.r_feedforward if feedforward else (st.r if target else 0.0))
    config = ControllerConfig(horizon=st.horizon, du_max=st.du_max, weights=weights,
                              estimator=DisturbanceEstimator(model="parallel", gain=st.disturbance_gain),
                              target=target, terminal=terminal, target_regularisation=st.target_regularisation)
    try:
        return MPController(model, outputs, arm.u_min, arm.u_max, config)
    except ValueError as exc:
        if "stable model" not in str(exc):
            raise
        return MPController(model, outputs, arm.u_min, arm.u_max, ControllerConfig(**{**config.__dict__, "terminal": None}))


def references(arm, target: str, n_steps: int, horizon: int, outputs):
    """(reference (n_steps + horizon + 1, 3), static-inverse inputs (n_steps + horizon + 1, 3))."""

    n = n_steps + horizon
    if target == "point":
        return point_reference(arm, POINT_COMMAND, outputs, n), np.tile(POINT_COMMAND, (n + 1, 1))
    if target == "circle":
        return circle_reference(arm, CIRCLE_AMPLITUDE, CIRCLE_PERIOD_S, outputs, n)
    raise ValueError(f"target must be 'point' or 'circle', got {target!r}")


def _loop(plant_factory, controller_factory, ref, outputs, n_steps, horizon):
    """One closed loop; (ClosedLoopResult or None, failure message or None)."""


    try:
        with plant_factory() as plant:
            return run_closed_loop(plant, controller_factory(), ref, outputs, n_steps, horizon), None
    except PlantStepError as exc:
        return None, str(exc)


class _Native:
    """A native arm as a context manager (as FMUSimulator is)."""

    def __enter__(self):

        return ContinuumArm()

    def __exit__(self, *exc):
        return False


def _row(res, target, name, model_name, method, n_steps, failure):
    if res is None:
        return {"target": target, "controller": name, "model": model_name, "method": method, "samples": n_steps,
                "plant_failures": 1, "failure": failure}
    err = np.linalg.norm(res.y[1:] - res.y_ref, axis=1)
    tail = max(1, n_steps // 10)
    is_ff = method == "feed_forward"
    return {
        "target": target, "controller": name, "model": model_name, "method": method, "samples": n_steps,
        "tip_rmse_cm": 100 * res.tracking_rmse(), "final_error_cm": 100 * res.final_error(),
        f"last_{tail}_mean_error_cm": 100 * float(err[-tail:].mean()),
        "max_error_cm": 100 * float(err.max()),
        "solve_median_ms": None if is_ff else 1e3 * float(np.median(res.solve_time_s)),
        "solve_p99_ms": None if is_ff else 1e3 * float(np.quantile(res.solve_time_s, 0.99)),
        "unsolved": int((~res.solved).sum()), "plant_failures": 0,
    }


def _record(path: Path, loops: dict, dt: float) -> None:
    """Target, tip and tip plan of every loop (entity ``/<target>/<controller>/...``)."""


    rec = rr.RecordingStream("anchortools_control", recording_id="control")
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        rec.save(tmp)
        rec.send_property("versions", rr.AnyValues(**{k: str(v) for k, v in software_versions().items()}))
        for (target, name), res in loops.items():
            base = f"{target}/{name.replace('+', '_plus_').replace(' ', '_')}"
            rec.log(f"{base}/target_path", rr.LineStrips3D([res.y_ref], colors=[(214, 39, 40)]), static=True)
            for k in range(len(res.u)):
                rec.set_time("step", sequence=k + 1)
                rec.set_time("time", duration=(k + 1) * dt)
                rec.log(f"{base}/target", rr.Points3D(res.y_ref[k], colors=[(214, 39, 40)], radii=0.004))
                rec.log(f"{base}/tip", rr.Points3D(res.y[k + 1], colors=[(31, 119, 180)], radii=0.004))
                if res.plans.shape[1] > 1:
                    rec.log(f"{base}/plan", rr.LineStrips3D([res.plans[k]], colors=[(44, 160, 44)]))
                rec.log(f"{base}/tip_error_cm", rr.Scalars(100 * float(np.linalg.norm(res.y[k + 1] - res.y_ref[k]))))
        rec.flush()
    finally:
        rec.disconnect()
    tmp.replace(path)


def format_table(rows: list[dict]) -> str:
    """The markdown table of results.md."""
    lines = ["| target | controller | method | tip RMSE cm | final error cm | mean error last 10% cm | "
             "solve median ms | solve p99 ms | unsolved | plant failures |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    fmt = lambda v, p=2: "--" if v is None else f"{v:.{p}f}"  # noqa: E731
    for r in rows:
        tail = next((v for k, v in r.items() if k.startswith("last_")), None)
        lines.append(f"| {r['target']} | {r['controller']} | {r['method']} | {fmt(r.get('tip_rmse_cm'))} | "
                     f"{fmt(r.get('final_error_cm'), 3)} | {fmt(tail, 3)} | {fmt(r.get('solve_median_ms'))} | "
                     f"{fmt(r.get('solve_p99_ms'))} | {r.get('unsolved', '--')} | {r['plant_failures']} |")
    return "\n".join(lines) + "\n"


def run_arm_control(models: dict, targets, out, *, n_steps: int = 200, fmu=None, variants=("mpc", "mpc+ff"),
                    settings: ArmControlSettings | None = None, record: bool = True, log=print) -> dict:
    """Run every (target, predictor, variant) loop and the feed-forward baseline; write the results.

    Parameters
    ----------
    models : dict name -> AnchoredPredictor
        Fitted predictors of the arm.
    targets : sequence of {"point", "circle"}
    out : path
        Output folder (created).
    n_steps : int, default=200
        Closed-loop samples.
    fmu : path, optional
        The arm FMU (FMI 2 or 3 co-simulation): the loops drive it through FMPy, and also the
        native arm, whose states must agree.
    variants : sequence of {"mpc", "mpc+ff"}
    settings : ArmControlSettings, optional
    record : bool, default=True
        Write ``loop.rrd``.
    log : callable
        Progress lines.

    Returns
    -------
    dict
        What results.json holds: ``rows``, ``settings``, ``plant``, ``fmu_vs_native``.
    """


    st = settings or ArmControlSettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arm = ContinuumArm()
    tip = arm.state_layout().field_index("p", 5)
    N = st.horizon
    for v in variants:
        if v not in ("mpc", "mpc+ff"):
            raise ValueError(f"variant must be 'mpc' or 'mpc+ff', got {v!r}")

    def plant_factory(use_fmu):
        if not use_fmu:
            return _Native
        return lambda: FMUSimulator(fmu)

    rows, loops, fmu_diff = [], {}, {}
    for target in targets:
        ref, u_ff = references(arm, target, n_steps, N, tip)
        cases = [("feed_forward", None, "feed_forward", lambda: InputSchedule(u_ff[1:]))]
        for name, model in models.items():
            for v in variants:
                ff = v == "mpc+ff"
                make = (lambda m=model, ff=ff: WithInputReference(arm_controller(m, arm, tip, st, True), u_ff[1:])
                        if ff else arm_controller(m, arm, tip, st, False))
                cases.append((f"{name} {v}", name, None, make))
        for label, model_name, method, make in cases:
            t0 = time.perf_counter()
            ctl_probe = None
            if method is None:  # the controller's solver, for the table
                ctl_probe = make()
                inner = getattr(ctl_probe, "controller", ctl_probe)
                method = inner.method
            factory = (lambda c=ctl_probe: c) if ctl_probe is not None else make
            res, failure = _loop(plant_factory(fmu is not None), factory, ref, tip, n_steps, N)
            row = _row(res, target, label, model_name, method, n_steps, failure)
            if fmu is not None and res is not None:
                native, _ = _loop(plant_factory(False), make, ref, tip, n_steps, N)
                diff = float("inf") if native is None else float(np.abs(native.x - res.x).max())
                row["fmu_vs_native_max_abs_x"] = diff
                fmu_diff[f"{target}/{label}"] = diff
            rows.append(row)
            if res is not None:
                loops[target, label] = res
            log(f"{target:<7}{label:<34}{method:<13}"
                + (f"RMSE {row['tip_rmse_cm']:7.3f} cm  final {row['final_error_cm']:7.3f} cm" if res is not None
                   else f"PLANT FAILURE: {failure}") + f"  ({time.perf_counter() - t0:.1f} s)")
    result = {
        "anchortools": __version__, "samples": n_steps, "dt_s": arm.dt, "targets": list(targets),
        "plant": "fmu" if fmu is not None else "native", "fmu": None if fmu is None else str(fmu),
        "settings": asdict(st), "point_command": list(POINT_COMMAND),
        "circle": {"amplitude": CIRCLE_AMPLITUDE, "period_s": CIRCLE_PERIOD_S},
        "rows": rows, "fmu_vs_native": fmu_diff or None,
    }
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "results.md").write_text(format_table(rows))
    if record and loops:
        _record(out / "loop.rrd", loops, arm.dt)
    return result


# ---------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``anchortools control``."""
    parser.add_argument("--model", type=Path, nargs="+", required=True, metavar="FILE",
                        help="saved predictor(s) of the arm (anchortools save_predictor .npz)")
    parser.add_argument("--target", choices=["point", "circle"], nargs="+", default=["point"],
                        help="reference: a reachable point or a circle (default point)")
    parser.add_argument("--fmu", type=Path, default=None, help="drive the arm FMU (FMPy) and compare with the native arm")
    parser.add_argument("--out", type=Path, required=True, help="folder for results.json, results.md, loop.rrd")
    parser.add_argument("--samples", type=int, default=200, help="closed-loop samples of 30 ms (default 200)")
    parser.add_argument("--variant", choices=["mpc", "mpc+ff"], nargs="+", default=["mpc", "mpc+ff"],
                        help="MPC alone and/or with the static-inverse input reference (default both)")
    parser.add_argument("--no-record", action="store_true", help="skip the Rerun recording")


def _run(args) -> int:
    import anchortools as at

    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    models = {}
    for path in args.model:
        name = path.stem
        while name in models:
            name += "_"
        models[name] = at.load_predictor(path)
    if args.fmu is not None and not Path(args.fmu).is_file():
        raise ValueError(f"no FMU at {args.fmu}")
    result = run_arm_control(models, args.target, args.out, n_steps=args.samples, fmu=args.fmu,
                             variants=args.variant, record=not args.no_record)
    print(format_table(result["rows"]), end="")
    failures = sum(r["plant_failures"] for r in result["rows"])
    unsolved = sum(r.get("unsolved", 0) for r in result["rows"])
    print(f"plant failures {failures}, unsolved {unsolved}"
          + ("" if result["fmu_vs_native"] is None else
             f", max |x_fmu - x_native| {max(result['fmu_vs_native'].values()):.2e}")
          + f"; results in {args.out}")
    return 0


def register(subparsers) -> None:
    """Add ``control`` to the ``anchortools`` subcommands (the entry point of this plugin).

    Parameters
    ----------
    subparsers : argparse subparsers action
        The ``anchortools`` CLI's subcommands.
    """
    parser = subparsers.add_parser(
        "control", help="closed-loop MPC of the rod arm with saved predictors",
        description=plain_text(__doc__.split("\n\n")[0]) + " The predictors must be fitted on data of the "
        "arm that is controlled (the default ContinuumArm: anchortools generate --arm stiff).")
    add_arguments(parser)
    parser.set_defaults(func=_run)


def main(argv=None) -> int:
    """``python -m export.arm_control`` (the same options as ``anchortools control``).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code.
    """
    parser = argparse.ArgumentParser(prog="anchortools control", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return _run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
