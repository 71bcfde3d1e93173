"""Closed-loop tip tracking of the Cosserat-rod arm with fitted predictors: ``anchortools control``.

For each saved predictor (``--model FILE``, :func:`anchortools.save_predictor`) and a target
(``point``: the rest tip under a constant command; ``circle``: the rest tips under a rotating
command), the arm (``--arm``: a regime of :data:`anchortools.studies.regimes.ARMS`, native
:class:`fmu_models.rod.ContinuumArm`, or the arm FMU through FMPy with ``--fmu``) is driven for
``--samples`` 30 ms samples by

* ``mpc``: :class:`~export.controller.MPController` on the predictor alone (condensed QP for
  affine models, SQP-RTI otherwise): the parallel model (``DisturbanceEstimator("parallel")``,
  a slow output-disturbance filter), the steady-state target restricted to the directions of
  the model's static gain (:mod:`export.target`) and the Lyapunov terminal cost;
* ``mpc+ff``: the same MPC with the reference's static inverse as its input reference and the
  target's centre (a two-degree-of-freedom loop, :class:`~export.closed_loop.WithInputReference`):
  the feed-forward carries the motion, the target removes what it misses, offset-free;

and beside them the feed-forward of the static inverse alone (``feed_forward``, the exact
inverse of the nominal arm). ``--disturbance`` names what the controllers do not know
(:class:`Disturbance`): a constant input bias, a tip-load step, a changed Young's modulus or
damping. A predictor fitted on another plant (a different state layout, arm length, input
count or sample period) is refused with one line. It writes ``results.json`` (one row per
controller, the settings, the plant), ``results.md`` (the table) and ``loop.rrd`` (Rerun:
target, tip and predicted tip plan of every loop on a ``time`` timeline), each atomically.
With ``--fmu`` every loop also runs natively and the largest state difference is reported
(``fmu_vs_native``).

This module is the command's whole implementation; the ``anchortools`` CLI finds it through the
``anchortools.commands`` entry point (``register``), so :mod:`anchortools` never imports
:mod:`export`. ``python -m export.arm_control ...`` runs it without the CLI.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import casadi as ca
import numpy as np
import rerun as rr

from anchortools.cli.options import add_allow_legacy_argument
from anchortools.cli.text import plain_text
from anchortools.core.files import write_json, write_text
from anchortools.io.recording import software_versions
from anchortools.studies.regimes import ARMS
from anchortools.versions import __version__
from fmu_models import ContinuumArm
from fmu_models.packaging.cosim import FMUSimulator
from fmu_models.rod import PlantStepError
from fmu_models.rod.params import PARAM_NAMES

from .adaptation import AdaptiveController, adaptive_copy
from .affine import affine_form, is_affine
from .closed_loop import InputSchedule, WithInputReference, circle_reference, point_reference, run_closed_loop
from .controller import ControllerConfig, DisturbanceEstimator, MPController
from .cost import TrackingWeights
from .estimation import disturbance_filter_gain
from .linearise import state_affine
from .reachability import StaticFloor, box_starts, static_floor

__all__ = ["ArmControlSettings", "Disturbance", "DisturbedArm", "arm_controller", "check_predictor_fits", "loop_metrics",
           "point_floor", "register", "run_arm_control", "main"]

POINT_COMMAND = (0.012, -0.004, 0.0)  # m of tendon displacement: a reachable tip about 12 cm off the axis
CIRCLE_AMPLITUDE, CIRCLE_PERIOD_S = 0.010, 6.0
RECOVERY_BAND_M = 0.002  # "back within 0.2 cm"
DISTURBANCE_KINDS = ("none", "bias", "tip-load", "modulus", "damping")
VARIANTS = ("mpc", "mpc+ff", "mpc+adapt", "mpc+ff+adapt")


@dataclass(frozen=True)
class Disturbance:
    """What the controllers do not know, as named on the command line (``--disturbance``).

    Parameters
    ----------
    kind : {"none", "bias", "tip-load", "modulus", "damping"}
        ``bias``: ``values`` (m, 3) added to every applied input (then clipped into the box);
        ``tip-load``: a tip force ``values`` (N, 3, base frame) from sample ``start`` on;
        ``modulus`` / ``damping``: Young's modulus / the bending damping scaled by
        ``values[0]`` for the whole run.
    values : tuple of float, default=()
    start : int, default=0
        Sample from which it acts (tip load; 0 for the others).
    """

    kind: str = "none"
    values: tuple = ()
    start: int = 0

    @classmethod
    def parse(cls, text: str) -> "Disturbance":
        """``none``, ``bias:U1,U2,U3``, ``tip-load:FX,FY,FZ@K``, ``modulus:SCALE`` or
        ``damping:SCALE`` to a :class:`Disturbance` (one-line ``ValueError`` otherwise).

        Parameters
        ----------
        text : str

        Returns
        -------
        Disturbance
        """
        usage = "expected none, bias:U1,U2,U3 (m), tip-load:FX,FY,FZ@K (N, sample K), modulus:SCALE or damping:SCALE"
        kind, _, rest = str(text).strip().partition(":")
        if kind == "none" and not rest:
            return cls()
        start = 0
        if kind == "tip-load":
            rest, at, k = rest.partition("@")
            if not at or not k.strip().isdigit():
                raise ValueError(f"--disturbance {text!r}: the tip load needs its start sample, @K; {usage}")
            start = int(k)
        try:
            values = tuple(float(v) for v in rest.split(","))
        except ValueError:
            raise ValueError(f"--disturbance {text!r}: {usage}") from None
        n = {"bias": 3, "tip-load": 3, "modulus": 1, "damping": 1}.get(kind)
        if n is None or len(values) != n or not all(math.isfinite(v) for v in values):
            raise ValueError(f"--disturbance {text!r}: {usage}")
        if kind in ("modulus", "damping") and not values[0] > 0:
            raise ValueError(f"--disturbance {text!r}: the scale must be > 0")
        return cls(kind, values, start)

    def __str__(self):
        if self.kind == "none":
            return "none"
        body = ",".join(f"{v:g}" for v in self.values)
        return f"{self.kind}:{body}" + (f"@{self.start}" if self.kind == "tip-load" else "")

    def plant_params(self, params):
        """The arm's parameters with a modulus or damping change applied (others unchanged).

        Parameters
        ----------
        params : ContinuumArmParams

        Returns
        -------
        ContinuumArmParams
        """
        if self.kind == "modulus":
            return replace(params, youngs_modulus=params.youngs_modulus * self.values[0])
        if self.kind == "damping":
            if params.B_bt is None:
                return replace(params, damping_time=params.damping_time * self.values[0])
            return replace(params, B_bt=tuple(b * self.values[0] for b in params.B_bt))
        return params


class DisturbedArm:
    """The native arm with a :class:`Disturbance` (a plant: ``reset(u0) -> x``, ``step(u) -> x``,
    ``dt``; also a context manager, as :class:`~fmu_models.packaging.cosim.FMUSimulator`).

    The tip load is switched on by writing the arm's parameter vector between two samples (the
    rod's loads are parameters of its step Function, tunable between steps as in its FMU).

    Parameters
    ----------
    params : ContinuumArmParams
        The nominal arm.
    disturbance : Disturbance
    """

    def __init__(self, params, disturbance: Disturbance):
        self.disturbance = disturbance
        self.arm = ContinuumArm(disturbance.plant_params(params))
        self.dt, self.u_min, self.u_max = self.arm.dt, self.arm.u_min, self.arm.u_max
        self._nominal = self.arm._p.copy()
        self._k = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def _set_tip_force(self, force):
        p = self._nominal.copy()
        i = PARAM_NAMES.index("tip_force_x")
        p[i:i + 3] = force
        self.arm._p, self.arm._p_dm = p, ca.DM(p)

    def reset(self, u0=None):
        """The arm at rest under ``u0`` (n_u,), the nominal load; returns x (n_x,).

        Parameters
        ----------
        u0 : array (3,), optional
        """
        self._k = 0
        self.arm._p, self.arm._p_dm = self._nominal.copy(), ca.DM(self._nominal)
        return self.arm.reset(u0)

    def step(self, u):
        """One sample under ``u`` (3,) (plus the bias; the tip load from its sample on); returns x (n_x,).

        Parameters
        ----------
        u : array (3,)
        """
        d = self.disturbance
        if d.kind == "tip-load" and self._k == d.start:
            self._set_tip_force(d.values)
        if d.kind == "bias":
            u = np.clip(np.asarray(u, dtype=float) + np.asarray(d.values), self.u_min, self.u_max)
        self._k += 1
        return self.arm.step(u)


def point_floor(params, disturbance: Disturbance, command=POINT_COMMAND) -> StaticFloor:
    """The best steady tip error (m) any admissible tendon input reaches for the ``point`` target
    once the disturbance acts (:func:`export.reachability.static_floor` on the rod's own static
    equilibria): the floor under every controller's final error.

    Parameters
    ----------
    params : ContinuumArmParams
        The nominal arm; the target is its rest tip under ``command``.
    disturbance : Disturbance
        Its steady effect: the tip load, the input bias (clipped into the box), the modulus;
        damping has none.
    command : array (3,), default=POINT_COMMAND

    Returns
    -------
    StaticFloor
        From the nominal command, the box centre and the eight corners at 80 % of the box.
    """
    nominal = ContinuumArm(params)
    tip = nominal.state_layout().field_index("p", nominal.state_layout().n_points - 1)
    target = np.asarray(nominal.equilibrium(np.asarray(command, dtype=float)).x)[tip]
    p = disturbance.plant_params(params)
    if disturbance.kind == "tip-load":
        p = replace(p, tip_force=tuple(disturbance.values))
    plant = ContinuumArm(p)
    bias = np.asarray(disturbance.values, dtype=float) if disturbance.kind == "bias" else np.zeros(3)
    seed = [None]

    def tip_at_rest(u):
        res = plant.equilibrium(np.clip(u + bias, plant.u_min, plant.u_max), seed[0])
        seed[0] = res  # the next solve starts from this one (least-squares steps are small)
        return np.asarray(res.x)[tip]

    starts = box_starts(plant.u_min, plant.u_max, extra=[np.asarray(command, dtype=float)])
    return static_floor(tip_at_rest, target, plant.u_min, plant.u_max, starts)


def _count(n, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def check_predictor_fits(model, arm, name: str, arm_name: str) -> None:
    """Refuse (one-line ``ValueError``) a predictor of another plant than ``arm``: other state or
    input counts, another state layout (e.g. another arm length) or another sample period.

    Parameters
    ----------
    model : fitted predictor
        With ``n_x_``, ``n_u_`` and, when saved, ``layout_`` and ``dt_``.
    arm : ContinuumArm
    name : str
        The predictor's name (its file).
    arm_name : str
        The regime's name, for the message.
    """
    n_x, n_u = getattr(model, "n_x_", None), getattr(model, "n_u_", None)
    if n_x != arm.n_x or n_u != arm.n_u:
        raise ValueError(f"{name}: a predictor of {_count(n_x, 'state')} and {_count(n_u, 'input')}, but the "
                         f"{arm_name} arm has {arm.n_x} states and {arm.n_u} inputs: it is a predictor of another plant")
    layout = getattr(model, "layout_", None)
    mine = arm.state_layout()
    if layout is not None and layout.to_dict() != mine.to_dict():
        theirs_l, mine_l = (max(lay.arc_length, default=float("nan")) for lay in (layout, mine))
        what = (f"an arm of length {theirs_l:g} m, but the {arm_name} arm is {mine_l:g} m long"
                if theirs_l != mine_l else f"another state layout than the {arm_name} arm's")
        raise ValueError(f"{name}: fitted on {what} (choose the arm with --arm)")
    dt = getattr(model, "dt_", None)
    if dt is not None and not math.isclose(float(dt), arm.dt, rel_tol=1e-9):
        raise ValueError(f"{name}: fitted at a sample period of {dt:g} s, the {arm_name} arm runs at {arm.dt:g} s")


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
    target_rank_tol : float, default=0.15
        Relative singular-value threshold of the target calculation: the arm's static gain
        from the tendons to the tip (scaled by 1 cm and the training input spread) has singular
        values (6.0, 5.6, 0.022) at the point command, so its common-mode direction is nearly
        empty; the learned models put 0.24-0.53 there (relative 0.02-0.12) and a target using it
        winds up. 0.15 keeps the two bending directions of every model and drops that one.
    feedforward_error : bool, default=True
        ``mpc+ff``: the model's static error along the feed-forward is the known change of the
        output disturbance over the horizon (``ControllerConfig.feedforward_error``).
    adapt_every : int, default=10
        ``+adapt``: samples between the controller's model refreshes (the RLS sees every
        transition; re-condensing the 144-state QP for a new input map costs ~2 ms of CPU, about
        what the QP itself costs, so not every sample).
    """

    horizon: int = 20
    du_max: float = 0.003
    y_scale: float = 0.01
    s: float = 0.01
    r: float = 1.0
    r_feedforward: float = 10.0
    disturbance_gain: float = 0.05
    target_rank_tol: float = 0.15
    feedforward_error: bool = True
    adapt_every: int = 10


def arm_controller(model, arm, outputs, settings: ArmControlSettings | None = None, feedforward: bool = False,
                   gain: float | None = None):
    """The :class:`~export.controller.MPController` of the command for one predictor.

    Parameters
    ----------
    model : CasadiForm
        Fitted on the arm (144 states, 3 inputs).
    arm : ContinuumArm
        For the input bounds.
    outputs : array of int (3,)
        The tip position's state entries.
    settings : ArmControlSettings, optional
    feedforward : bool, default=False
        True: the ``mpc+ff`` variant (the input reference, given per call, is also the
        target's centre; weight ``r_feedforward``).
    gain : float, optional
        The disturbance filter gain (default ``settings.disturbance_gain``; see
        :func:`export.estimation.disturbance_filter_gain` for one chosen from data).

    Returns
    -------
    MPController
    """

    st = settings or ArmControlSettings()
    target = terminal = None
    if is_affine(model) or state_affine(model):
        target, terminal = "steady_state", "lyapunov"
        if is_affine(model) and np.max(np.abs(np.linalg.eigvals(affine_form(model)[0]))) >= 1:
            terminal = None
    r = st.r_feedforward if feedforward else (st.r if target else 0.0)
    config = ControllerConfig(horizon=st.horizon, du_max=st.du_max, weights=TrackingWeights(y_scale=st.y_scale, s=st.s, r=r),
                              estimator=DisturbanceEstimator(model="parallel", gain=st.disturbance_gain if gain is None else gain),
                              target=target, terminal=terminal, target_rank_tol=st.target_rank_tol,
                              feedforward_error=bool(feedforward and target and st.feedforward_error))
    try:
        return MPController(model, outputs, arm.u_min, arm.u_max, config)
    except ValueError as exc:
        if "stable model" not in str(exc):
            raise
        return MPController(model, outputs, arm.u_min, arm.u_max, replace(config, terminal=None))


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


def _recovery(after, band, dt):
    """Time (s) from the first of ``after`` until the error stays within ``band``; None if it never does."""
    outside = np.flatnonzero(after > band)
    if outside.size == 0:
        return 0.0
    if outside[-1] == after.size - 1:
        return None
    return float((outside[-1] + 1) * dt)


def loop_metrics(res, start: int = 0, floor: float | None = None) -> dict:
    """The figures of one loop (cm, s, ms).

    Parameters
    ----------
    res : ClosedLoopResult
    start : int, default=0
        Sample from which the disturbance acts (the "after" figures and the recovery count
        from it).
    floor : float, optional
        The steady tip error no admissible input improves on (m, :func:`point_floor`): then
        also ``recovery_to_floor_s``, the time until the error stays within 0.2 cm of it.

    Returns
    -------
    dict
        ``tip_rmse_cm``, ``final_error_cm``, ``last_10pct_mean_error_cm``, ``max_error_cm``,
        ``rmse_after_cm``, ``peak_after_cm``, ``recovery_s`` (from ``start`` until the error
        stays within 0.2 cm; None if it never does), solve median and p99 wall and CPU (ms).
    """
    err = np.linalg.norm(res.y[1:] - res.y_ref, axis=1)
    n = err.size
    tail = max(1, n // 10)
    after = err[min(start, n - 1):]
    dt = res.t[1] - res.t[0]
    recovery = _recovery(after, RECOVERY_BAND_M, dt)
    ms = lambda v, q: None if v is None else 1e3 * float(np.quantile(v, q))  # noqa: E731
    extra = {} if floor is None else {"recovery_to_floor_s": _recovery(after, floor + RECOVERY_BAND_M, dt)}
    return {
        "tip_rmse_cm": 100 * res.tracking_rmse(), "final_error_cm": 100 * res.final_error(),
        "last_10pct_mean_error_cm": 100 * float(err[-tail:].mean()), "max_error_cm": 100 * float(err.max()),
        "rmse_after_cm": 100 * float(np.sqrt(np.mean(after**2))), "peak_after_cm": 100 * float(after.max()),
        "recovery_s": recovery,
        "solve_median_ms": ms(res.solve_time_s, 0.5), "solve_p99_ms": ms(res.solve_time_s, 0.99),
        "solve_cpu_median_ms": ms(res.solve_cpu_s, 0.5), "solve_cpu_p99_ms": ms(res.solve_cpu_s, 0.99),
        **extra,
    }


def _row(res, target, name, model_name, method, n_steps, failure, start, floor=None):
    row = {"target": target, "controller": name, "model": model_name, "method": method, "samples": n_steps}
    if res is None:
        return {**row, "plant_failures": 1, "failure": failure}
    row.update(loop_metrics(res, start, floor))
    if method == "feed_forward":
        row.update({k: None for k in row if k.startswith("solve_")})
    return {**row, "unsolved": int((~res.solved).sum()), "plant_failures": 0}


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
    """The markdown table of results.md (one row per loop; the column "recovery to floor s" when
    a steady-state floor was computed)."""
    floor = any("recovery_to_floor_s" in r for r in rows)
    lines = ["| target | controller | method | tip RMSE cm | final error cm | mean error last 10% cm | "
             "solve median ms (wall) | p99 ms (wall) | median ms (CPU) | p99 ms (CPU) | RMSE after cm | "
             "peak after cm | recovery s | " + ("recovery to floor s | " if floor else "") + "unsolved | plant failures |",
             "| --- " * (16 if floor else 15) + "|"]
    fmt = lambda v, p=2: "--" if v is None else f"{v:.{p}f}"  # noqa: E731

    def when(r, key):
        return "never" if key in r and r[key] is None else fmt(r.get(key))

    for r in rows:
        tail = next((v for k, v in r.items() if k.startswith("last_")), None)
        lines.append(f"| {r['target']} | {r['controller']} | {r['method']} | {fmt(r.get('tip_rmse_cm'))} | "
                     f"{fmt(r.get('final_error_cm'), 3)} | {fmt(tail, 3)} | {fmt(r.get('solve_median_ms'))} | "
                     f"{fmt(r.get('solve_p99_ms'))} | {fmt(r.get('solve_cpu_median_ms'))} | "
                     f"{fmt(r.get('solve_cpu_p99_ms'))} | {fmt(r.get('rmse_after_cm'))} | {fmt(r.get('peak_after_cm'))} | "
                     f"{when(r, 'recovery_s')} | " + (f"{when(r, 'recovery_to_floor_s')} | " if floor else "")
                     + f"{r.get('unsolved', '--')} | {r['plant_failures']} |")
    return "\n".join(lines) + "\n"


def run_arm_control(models: dict, targets, out, *, n_steps: int = 200, fmu=None, variants=("mpc", "mpc+ff"),
                    settings: ArmControlSettings | None = None, record: bool = True, arm: str = "stiff",
                    disturbance: Disturbance | str = "none", data=None, floor: bool = False, log=print) -> dict:
    """Run every (target, predictor, variant) loop and the feed-forward baseline; write the results.

    Parameters
    ----------
    models : dict name -> CasadiForm
        Fitted predictors of the arm (each checked by :func:`check_predictor_fits`).
    targets : sequence of {"point", "circle"}
    out : path
        Output folder (created).
    n_steps : int, default=200
        Closed-loop samples.
    fmu : path, optional
        The arm FMU (FMI 2 or 3 co-simulation): the loops drive it through FMPy, and also the
        native arm, whose states must agree (the stiff arm, no disturbance).
    variants : sequence of {"mpc", "mpc+ff", "mpc+adapt", "mpc+ff+adapt"}
        ``+adapt``: the residual adapts online by recursive least squares
        (:class:`export.adaptation.AdaptiveController`; affine models only, the others skip it).
    settings : ArmControlSettings, optional
    record : bool, default=True
        Write ``loop.rrd``.
    arm : str, default="stiff"
        A regime of :data:`anchortools.studies.regimes.ARMS`.
    disturbance : Disturbance or str, default="none"
        What the plant does that the controllers do not know (:meth:`Disturbance.parse`).
    data : tuple (x (n, T, n_x), u (n, T, n_u)), optional
        Training trajectories of the arm (from rest): each predictor's disturbance filter gain is
        then chosen from its error on them (:func:`export.estimation.disturbance_filter_gain`)
        instead of ``settings.disturbance_gain``.
    floor : bool, default=False
        For the ``point`` target, also compute the best steady tip error any admissible input
        reaches under the disturbance (:func:`point_floor`; about ten least-squares searches on
        the rod's equilibria, a minute or two).
    log : callable
        Progress lines.

    Returns
    -------
    dict
        What results.json holds: ``rows``, ``settings``, ``plant``, ``arm``, ``disturbance``,
        ``fmu_vs_native``, ``static_floor`` (None unless ``floor``).
    """
    st = settings or ArmControlSettings()
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; the regimes are {sorted(ARMS)}")
    dist = disturbance if isinstance(disturbance, Disturbance) else Disturbance.parse(disturbance)
    nominal = ARMS[arm].plant()
    if not isinstance(nominal, ContinuumArm):
        raise ValueError(f"the {arm} regime's plant is a {type(nominal).__name__}, not the rod arm")
    if fmu is not None and (dist.kind != "none" or arm != "stiff"):
        raise ValueError("--fmu drives the FMU of the default (stiff) arm without a disturbance")
    for name, model in models.items():
        check_predictor_fits(model, nominal, name, arm)
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {v!r}")
    if dist.kind == "tip-load" and not 0 <= dist.start < n_steps:
        raise ValueError(f"the tip load starts at sample {dist.start}, outside the {n_steps} samples")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tip = nominal.state_layout().field_index("p", 5)
    N = st.horizon

    def plant_factory(use_fmu):
        if use_fmu:
            return lambda: FMUSimulator(fmu)
        return lambda: DisturbedArm(nominal.params, dist)

    static = None
    if floor and "point" in targets:  # before the loops: their recovery is also timed to it
        t0 = time.perf_counter()
        static = point_floor(nominal.params, dist)
        log(f"point: the best steady tip error any admissible input reaches under {dist}: {100 * static.error:.3f} cm "
            f"at u = {np.round(1e3 * static.u, 2).tolist()} mm ({len(static.per_start)} starts, {static.evaluations} "
            f"equilibria, {time.perf_counter() - t0:.0f} s)")
    gains = {name: None for name in models}
    if data is not None:
        for name, model in models.items():
            ctl = arm_controller(model, nominal, tip, st, False)
            if ctl.target is not None:
                gains[name], fir = disturbance_filter_gain(ctl, *data)
                log(f"{name}: disturbance filter gain {gains[name]:.4f} from the data (parallel-model error RMS "
                    f"{100 * fir.rms_error:.2f} cm)")

    def controller(model, name, ff, adapt, u_ff):
        m = adaptive_copy(model) if adapt else model
        ctl = arm_controller(m, nominal, tip, st, ff, gains[name])
        ctl = AdaptiveController(ctl, update_every=st.adapt_every) if adapt else ctl
        return WithInputReference(ctl, u_ff[1:]) if ff else ctl

    rows, loops, fmu_diff = [], {}, {}
    for target in targets:
        ref, u_ff = references(nominal, target, n_steps, N, tip)
        cases = [("feed_forward", None, "feed_forward", lambda: InputSchedule(u_ff[1:]))]
        for name, model in models.items():
            for v in variants:
                ff, adapt = v.startswith("mpc+ff"), v.endswith("+adapt")
                if adapt and (not is_affine(model) or getattr(model, "residual_", None) is None):
                    log(f"{name}: not an affine model with a residual, no online adaptation ({v} skipped)")
                    continue
                make = lambda m=model, n=name, ff=ff, a=adapt, u=u_ff: controller(m, n, ff, a, u)  # noqa: E731
                cases.append((f"{name} {v}", name, None, make))
        for label, model_name, method, make in cases:
            t0 = time.perf_counter()
            ctl_probe = None
            if method is None:  # the controller's solver, for the table
                ctl_probe = make()
                method = getattr(ctl_probe, "controller", ctl_probe).method
            factory = (lambda c=ctl_probe: c) if ctl_probe is not None else make
            res, failure = _loop(plant_factory(fmu is not None), factory, ref, tip, n_steps, N)
            row = _row(res, target, label, model_name, method, n_steps, failure, dist.start,
                       static.error if static is not None and target == "point" else None)
            if fmu is not None and res is not None:
                native, _ = _loop(plant_factory(False), make, ref, tip, n_steps, N)
                diff = float("inf") if native is None else float(np.abs(native.x - res.x).max())
                row["fmu_vs_native_max_abs_x"] = diff
                fmu_diff[f"{target}/{label}"] = diff
            rows.append(row)
            if res is not None:
                loops[target, label] = res
            log(f"{target:<7}{label:<30}{method:<13}"
                + (f"RMSE {row['tip_rmse_cm']:6.2f} cm  final {row['final_error_cm']:6.3f} cm  last10% "
                   f"{row['last_10pct_mean_error_cm']:6.3f} cm  peak after {row['peak_after_cm']:6.2f} cm  recovery "
                   + ("never" if row["recovery_s"] is None else f"{row['recovery_s']:.2f} s")
                   + ("" if row["solve_cpu_p99_ms"] is None else f"  CPU p99 {row['solve_cpu_p99_ms']:.2f} ms")
                   if res is not None else f"PLANT FAILURE: {failure}") + f"  ({time.perf_counter() - t0:.1f} s)")
    result = {
        "anchortools": __version__, "samples": n_steps, "dt_s": nominal.dt, "targets": list(targets),
        "arm": arm, "arm_description": ARMS[arm].description, "disturbance": str(dist),
        "plant": "fmu" if fmu is not None else "native", "fmu": None if fmu is None else str(fmu),
        "settings": asdict(st), "disturbance_gains": gains, "point_command": list(POINT_COMMAND),
        "circle": {"amplitude": CIRCLE_AMPLITUDE, "period_s": CIRCLE_PERIOD_S},
        "rows": rows, "fmu_vs_native": fmu_diff or None,
        "static_floor": None if static is None else {"point": {**static.to_dict(), "error_cm": 100 * static.error}},
    }
    write_json(out / "results.json", result)
    floor_line = ("" if result["static_floor"] is None else
                  f"\nSteady-state floor (point): no admissible input brings the tip closer than "
                  f"{result['static_floor']['point']['error_cm']:.3f} cm to the target under {dist}.\n")
    write_text(out / "results.md", format_table(rows) + floor_line, what="results table")
    if record and loops:
        _record(out / "loop.rrd", loops, nominal.dt)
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
    parser.add_argument("--variant", choices=list(VARIANTS), nargs="+", default=["mpc", "mpc+ff"],
                        help="MPC alone and/or with the static-inverse input reference (default both); +adapt: "
                             "with online RLS adaptation of the residual")
    parser.add_argument("--adapt", action="store_true",
                        help="also run each variant with online RLS adaptation of the residual (affine predictors)")
    parser.add_argument("--data", type=Path, default=None, metavar="DIR",
                        help="the predictors' data set (anchortools generate): choose each disturbance filter gain "
                             "from the predictor's error on its training trajectories (default: the fixed 0.05)")
    parser.add_argument("--no-record", action="store_true", help="skip the Rerun recording")
    parser.add_argument("--arm", choices=sorted(ARMS), default="stiff",
                        help="the arm regime controlled (anchortools.studies.regimes.ARMS; default stiff)")
    parser.add_argument("--disturbance", default="none", metavar="SPEC",
                        help="none | bias:U1,U2,U3 (m, added to the applied input) | tip-load:FX,FY,FZ@K (N, from "
                             "sample K) | modulus:SCALE | damping:SCALE (default none)")
    parser.add_argument("--floor", action="store_true",
                        help="also compute, for the point target, the best steady tip error any admissible input "
                             "reaches under the disturbance (the rod's own equilibria; a minute or two)")
    add_allow_legacy_argument(parser)


def _run(args) -> int:
    import anchortools as at

    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    models = {}
    for path in args.model:
        name = path.stem
        while name in models:
            name += "_"
        models[name] = at.load_predictor(path, allow_legacy=args.allow_legacy)
    if args.fmu is not None and not Path(args.fmu).is_file():
        raise ValueError(f"no FMU at {args.fmu}")
    variants = list(args.variant)
    if args.adapt:
        variants += [v + "+adapt" for v in args.variant if not v.endswith("+adapt") and v + "+adapt" not in variants]
    data = None
    if args.data is not None:
        train = at.load_dataset(args.data).train
        data = (train.x, train.u)
    result = run_arm_control(models, args.target, args.out, n_steps=args.samples, fmu=args.fmu, variants=variants,
                             record=not args.no_record, arm=args.arm, disturbance=Disturbance.parse(args.disturbance),
                             data=data, floor=args.floor)
    print(format_table(result["rows"]), end="")
    if result["static_floor"] is not None:
        print(f"steady-state floor (point): {result['static_floor']['point']['error_cm']:.3f} cm")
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
        "arm that is controlled (--arm, as in anchortools generate --arm); another plant's predictor is refused.")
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
