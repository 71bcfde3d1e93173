"""The tendon-driven continuum arm plant (:class:`ContinuumArm`)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..layout import StateLayout

from ..base import EquilibriumResult, Plant, SimulationResult
from ..fmu_interface import FMUInterface
from . import fmu_variables
from .closed_form import constant_curvature, constant_curvature_function
from .compiled import compiled
from .model import N_Y, RodModel
from .params import LOAD_PARAMS, LOAD_RAMP_STAGES, PARAM_NAMES, ContinuumArmParams
from .rest_state import rest_state_function

__all__ = ["ContinuumArm", "PlantStepError", "RodSimulationResult"]

#: Inputs within this relative distance of a bound are clipped onto it rather than rejected.
BOUND_RTOL = 1e-9


class PlantStepError(RuntimeError):
    """A plant sample that did not converge, even with the rescue (a genuine failure).

    Parameters
    ----------
    message : str
        What failed, for the user.
    sample : int
        Index k of the failed sample (see the attribute).
    residual : float
        Final scaled residual of the step.
    u : array (3,)
        Input of the failed sample.

    Attributes
    ----------
    sample : int
        Index k of the failed sample: the step from t_k to t_{k+1} (0 = the first step after
        :meth:`ContinuumArm.reset`).
    residual : float
        Final scaled residual inf-norm of the step (inf for NaN).
    u : array (3,)
        The input of the failed sample.
    """

    def __init__(self, message: str, sample: int, residual: float, u):
        super().__init__(message)
        self.sample, self.residual, self.u = int(sample), float(residual), np.asarray(u, dtype=float).copy()

    def __reduce__(self):
        return (type(self), (self.args[0], self.sample, self.residual, self.u))

_LOCK = threading.Lock()
_MODELS: dict = {}  # structural key -> (RodModel, {"static", "step_full", "step"}, is_compiled), per process


def _model_for(params: ContinuumArmParams, use_compiled: bool):
    key = (tuple(sorted(params.structural_key().items())), use_compiled)
    with _LOCK:
        if key not in _MODELS:
            model = RodModel(params)
            funcs = [model.static, model.step_full, model.step, model.step_rescue]
            ok = False
            if use_compiled:
                mode = params.input_mode[:4]
                prefix = f"rod_{mode}_{params.scheme}_n{params.n_nodes}_s{params.n_substeps}"
                funcs, ok = compiled(prefix, funcs)
            _MODELS[key] = (model, dict(zip(("static", "step_full", "step", "step_rescue"), funcs)), ok)
        return _MODELS[key]


@dataclass(frozen=True)
class RodSimulationResult(SimulationResult):
    """:class:`SimulationResult` plus the arm's per-sample extras.

    ``info`` keys: ``tension`` (T, 3) N, ``slack`` (T, 3) m, ``tendon_length`` (T, 3) m (path
    length inside the arm), ``iterations`` (T,) solver levels used by the step (chord/Newton
    steps and Jacobian refreshes), ``retried`` (T,) bool (the step Function failed and the
    Python-side continuation retry ran), ``sim_state`` (n_s,) after the last good step,
    ``failed_at`` index of the first failed sample or None. ``retried[k]`` True means sample
    k needed the rescue (``rod_step_rescue``: adaptive continuation, see
    :meth:`ContinuumArm.step`).

    Parameters
    ----------
    x : array (T, 144)
        Output states at t_k = k dt (NaN from the first failed step on).
    u : array (T, 3)
        The inputs applied (u[k] held from t_k to t_{k+1}).
    converged : bool array (T,)
        Per-sample success flag.
    residual : array (T,)
        Final scaled residual of each step.
    dt : float
        Sample period (s).
    info : dict, default={}
        The per-sample extras listed above.
    """

    info: dict = field(default_factory=dict)


class ContinuumArm(Plant):
    """Tendon-driven Cosserat-rod continuum arm (Till/Aloi/Rucker 2019 dynamics with
    Rucker & Webster 2011 tendon loads; see :mod:`fmu_models.rod.model`).

    Parameters
    ----------
    params : ContinuumArmParams, optional
        Defaults to ``ContinuumArmParams()`` (the notes' recommended arm).
    compile : bool, default True
        Run the hot loops in generated, compiled C (cached on disk, see
        :mod:`fmu_models.rod.compiled`); False, or no compiler, uses CasADi's VM.

    State x (144,) = 6 points s = 0, L/5, ..., L, each [p (3), R (9, column-major), n (3, world),
    m (3, world), q (3, body), omega (3, body)]; see :meth:`state_layout`. Input u (3,):
    tendon pull-in (m, in [-0.025, 0.025], positive pulls) or tension (N, >= 0) by
    ``params.input_mode``. One instance per worker process is cheap: the CasADi model and the
    compiled library are built once per process and structural configuration, and the
    instance pickles as its parameters.
    """

    name = "continuum_arm"
    n_x = 144
    n_u = 3

    def __init__(self, params: ContinuumArmParams | None = None, compile: bool = True):
        if params is None:
            params = ContinuumArmParams()
        if not isinstance(params, ContinuumArmParams):
            raise ValueError(f"ContinuumArm: params must be a ContinuumArmParams, got {type(params).__name__}")
        self.params = params
        self.dt = float(params.dt)
        self._use_compiled = bool(compile)
        self._p = params.vector()
        self._p_dm = ca.DM(self._p)
        self._model, self._funcs, self.is_compiled = _model_for(params, self._use_compiled)
        self._S = None  # one-sample API state (reset/step)
        self._k = 0
        self._x = None

    def __getstate__(self):
        return {"params": self.params, "compile": self._use_compiled}

    def __setstate__(self, state):
        self.__init__(state["params"], state["compile"])

    def __repr__(self):
        return f"ContinuumArm({self.params!r})"

    # ------------------------------------------------------------------ contract
    @property
    def param_names(self) -> tuple[str, ...]:
        return PARAM_NAMES

    def param_vector(self) -> np.ndarray:
        return self._p.copy()

    def state_layout(self) -> StateLayout:
        return StateLayout.cosserat(6, self.params.length)

    @property
    def n_sim_state(self) -> int:
        """Length of the step Function's ``sim_state`` (warm start + BDF-alpha history)."""
        return self._model.n_sim

    def step_function(self, compiled: bool = False):
        """CasADi Function ``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``.

        ``compiled=False`` gives the symbolic Function (code-generatable, self-contained: no
        callbacks); ``compiled=True`` the same Function loaded from the compiled library, or
        the symbolic one if no compiler exists. (``simulate`` runs the compiled
        ``rod_step_full``, which also returns tendon tension/slack/length, the node states and
        solver counts.) A step is valid only if ``residual_norm <= params.tol`` and x is
        finite. ``sim_state`` (:attr:`n_sim_state` numbers) = [shooting unknowns, last shooting
        Jacobian, BDF-alpha history, last solution, previous history, previous input], see
        :class:`~fmu_models.rod.model.RodModel`; get an initial one from
        ``equilibrium(u, keep_state=True).info["sim_state"]``.

        Parameters
        ----------
        compiled : bool, default=False
            Return the compiled Function (when a compiler exists) instead of the symbolic one.

        Returns
        -------
        casadi.Function
        """
        return self._funcs["step"] if compiled else self._model.step

    def robust_step_function(self) -> ca.Function:
        """CasADi Function ``rod_step_robust(sim_state, u, params) -> (sim_state_next, x,
        residual_norm)``: :meth:`step_function` with the rescue of :meth:`step` built in (the
        rescue is evaluated only if the plain step fails). What the FMU calls; equal to
        :meth:`step` (to rounding of the compiler)."""
        return self._model.step_robust

    @property
    def u_min(self) -> np.ndarray:
        """Lower input bounds (3,): -U_MAX m (displacement mode) or 0 N (tension mode), as
        declared by :func:`fmu_variables.input_variables`."""
        return np.array([v.min for v in fmu_variables.input_variables(self.params.input_mode)])

    @property
    def u_max(self) -> np.ndarray:
        """Upper input bounds (3,): U_MAX m (displacement mode) or +inf N (tension mode), as
        declared by :func:`fmu_variables.input_variables`."""
        return np.array([v.max for v in fmu_variables.input_variables(self.params.input_mode)])

    # ------------------------------------------------------------------ input checks
    def _check_u(self, u, what: str = "u") -> np.ndarray:
        """u as floats, checked against the bounds; values within ``BOUND_RTOL`` (relative) of
        a bound are clipped onto it, others outside raise ValueError naming the value (repr)."""
        try:
            u = np.array(u, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"ContinuumArm: {what} must be numeric, got {u!r}") from exc
        if u.shape[-1:] != (3,):
            raise ValueError(f"ContinuumArm: {what} must have 3 entries (one per tendon) in its last axis, got shape {u.shape}")
        if not np.isfinite(u).all():
            raise ValueError(f"ContinuumArm: {what} holds NaN or infinite values")
        lo, hi = self.u_min, self.u_max
        slack_lo = BOUND_RTOL * np.maximum(np.abs(lo), 1.0 if self.params.input_mode == "tension" else 0.0)
        slack_hi = BOUND_RTOL * np.abs(hi)
        bad = (u < lo - slack_lo) | (u > hi + slack_hi)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            val = float(u[idx])
            j = idx[-1]
            if self.params.input_mode == "displacement":
                raise ValueError(
                    f"ContinuumArm: {what}{list(idx)} = {val!r} m: tendon displacement out of range "
                    f"[{float(lo[j])!r}, {float(hi[j])!r}] m"
                )
            raise ValueError(f"ContinuumArm: {what}{list(idx)} = {val!r} N: tendon tension must be >= 0 N")
        return np.clip(u, lo, hi)

    # ------------------------------------------------------------------ statics
    def _static(self, G0, u, p):
        """One compiled static solve; Y and H stay casadi.DM (converted only if kept)."""
        out = self._funcs["static"].call([ca.DM(G0), ca.DM(u), p if isinstance(p, ca.DM) else ca.DM(p)])
        G, x, aux = (o.full().ravel() for o in (out[0], out[1], out[3]))
        res = float(out[2])
        ok = res <= self.params.tol and np.isfinite(x).all() and np.isfinite(G).all()
        return ok, G, x, res, aux, out[4], out[5], int(out[6])

    def seed(self, u) -> np.ndarray:
        """Shooting unknowns of the exact no-gravity solution (the default static seed).

        Parameters
        ----------
        u : array (3,)
            Tendon displacements (m), or tensions (N) with ``input_mode="tension"``.

        Returns
        -------
        array (n_g,)
            Shooting unknowns for :meth:`equilibrium`'s ``seed``.
        """
        return constant_curvature(self.params, self._check_u(u)).shooting

    def seed_function(self) -> ca.Function:
        """SX Function ``continuum_arm_seed(u[3], params[31]) -> G0``: :meth:`seed` in CasADi
        (equal to rounding), for generated code."""
        return constant_curvature_function(self.params)

    def rest_state_function(self) -> ca.Function:
        """MX Function ``continuum_arm_init(x_start[144], u[3], params[31]) -> (S0[n_s], x0[144],
        residual_norm)``: :meth:`equilibrium` with ``keep_state=True`` from :meth:`seed_function`'s
        seed, as one Function (see :mod:`fmu_models.rod.rest_state`)."""
        return rest_state_function(self._model, self.params)

    # ------------------------------------------------------------------ FMU
    def fmu_interface(self) -> FMUInterface:
        """The arm's FMU: the 144 state entries and the tip position as outputs, the tendon
        inputs, the 31 parameters (start = this arm's values), starting at rest in the
        equilibrium of the start inputs (:meth:`rest_state_function`); Co-Simulation only. Each
        sample is :meth:`robust_step_function` (the step with the rescue of :meth:`step`), so
        the FMU completes the same input sequences as :meth:`step` and returns Discard only on
        a genuine failure."""
        prm = self.params
        layout = self.state_layout()
        out, outputs = fmu_variables.tip_outputs(layout)
        return FMUInterface(
            description="anchortools plant continuum_arm: tendon-driven Cosserat-rod continuum arm, implicit "
                        f"BDF-alpha in time with Newton shooting in arc length ({prm.n_nodes} nodes, {prm.scheme}), "
                        f"input mode {prm.input_mode}; starts at rest in the equilibrium of the start inputs.",
            states=fmu_variables.state_variables(layout),
            inputs=fmu_variables.input_variables(prm.input_mode),
            params=fmu_variables.parameter_variables(self._p),
            outputs=outputs,
            init=self.rest_state_function(),
            out=out,
            rhs=None,
            x_start_settable=False,
            n_sim=int(self.n_sim_state),
            tol=float(prm.tol),
            dt_param=PARAM_NAMES.index("dt"),
            reference_stop_time=round(30 * prm.dt, 12),
            step=self.robust_step_function(),
        )

    def equilibrium(self, u, seed=None, *, keep_state: bool = False) -> EquilibriumResult:
        """Static equilibrium under the constant input ``u`` (3,).

        Newton shooting from ``seed`` (shooting unknowns, or an EquilibriumResult whose
        ``info["shooting"]`` is used), else from the exact no-gravity solution. If that fails,
        the loads (gravity, tip force and moment) are ramped in 4 and then 16 stages from the
        no-gravity solution, each stage warm-started by the previous one.

        Parameters
        ----------
        u : array (3,)
            Tendon displacements (m), or tensions (N) with ``input_mode="tension"``.
        seed : array (n_g,) or EquilibriumResult, optional
            Starting shooting unknowns; default :meth:`seed` of ``u``.
        keep_state : bool, default=False
            Also return the simulator rest state and the node states in ``info``.

        Returns
        -------
        EquilibriumResult
            ``x`` (144,) (NaN if not converged), ``converged``, ``residual`` (scaled inf-norm),
            ``info``: ``tension`` (3, N), ``slack`` (3, m), ``tendon_length`` (3, m, inside
            the arm), ``shooting`` (warm start for later solves), ``iterations`` (solver levels
            used, all stages), ``stages`` (1 = direct); with ``keep_state=True`` also
            ``sim_state`` (a rest state for :meth:`simulate`) and ``nodes`` (n_nodes, 27:
            p, R, v, u, q, omega, l at every grid node).
        """
        u = self._check_u(u)
        if isinstance(seed, EquilibriumResult):
            seed = seed.info.get("shooting")
        if seed is not None:
            G0 = np.asarray(seed, dtype=float).reshape(-1)
            if G0.shape != (self._model.n_g,) or not np.isfinite(G0).all():
                raise ValueError(f"ContinuumArm.equilibrium: seed must be {self._model.n_g} finite numbers, got {seed!r}")
        else:
            G0 = self.seed(u)
        total_it = 0
        ok, G, x, res, aux, Y, H, it = self._static(G0, u, self._p_dm)
        total_it += it
        stages = 1
        if not ok:
            for n_stage in LOAD_RAMP_STAGES:
                G = self.seed(u)
                for lam in np.linspace(0, 1, n_stage + 1)[1:]:
                    p = self._p.copy()
                    p[list(LOAD_PARAMS)] *= lam
                    ok, G, x, res, aux, Y, H, it = self._static(G, u, p)
                    total_it += it
                    if not ok:
                        break
                stages = n_stage
                if ok:
                    break
        info = {
            "tension": aux[0:3].copy(),
            "slack": aux[3:6].copy(),
            "tendon_length": aux[6:9].copy(),
            "shooting": G.copy(),
            "iterations": total_it,
            "stages": stages,
        }
        if not ok:
            x = np.full(self.n_x, np.nan)
            for k in ("tension", "slack", "tendon_length"):
                info[k] = np.full(3, np.nan)
        elif keep_state:
            info["sim_state"] = self._model.initial_sim_state(G, H.full().ravel(), u, self.params.alpha, self.dt)
            info["nodes"] = Y.full().reshape(N_Y, -1, order="F").T.copy()
        return EquilibriumResult(x=x, converged=bool(ok), residual=res, info=info)

    # ------------------------------------------------------------------ dynamics
    def _step(self, S, u):
        """One compiled step. ``S`` stays a casadi.DM between steps: converting the ~4.5k
        numbers to and from numpy costs more than the solve of a smooth step."""
        out = self._funcs["step_full"].call([S, ca.DM(u), self._p_dm])
        res = float(out[2])
        x = out[1].full().ravel()
        ok = res <= self.params.tol and np.isfinite(x).all()
        return ok, out[0], x, res, out[3].full().ravel(), int(out[5])

    def _step_rescue(self, S, u):
        """The sample again from ``S`` by the compiled ``rod_step_rescue``: every sub-step solved
        by adaptive continuation from the previous step's equation (see :meth:`step`)."""
        out = self._funcs["step_rescue"].call([S, ca.DM(u), self._p_dm])
        res = float(out[2])
        x = out[1].full().ravel()
        ok = res <= self.params.tol and np.isfinite(x).all()
        return ok, out[0], x, res, out[3].full().ravel(), int(out[5])

    def _advance(self, S, u):
        """(ok, S1, x, res, aux, iterations, rescued): the fast step, and the rescue only if it
        failed. The one mechanism behind :meth:`simulate`, :meth:`step` and the FMU's
        ``rod_step_robust``."""
        ok, S1, x, res, aux, it = self._step(S, u)
        if ok:
            return ok, S1, x, res, aux, it, False
        ok, S1, x, res, aux, it2 = self._step_rescue(S, u)
        return ok, S1, x, res, aux, it + it2, True

    # ------------------------------------------------------------------ one-sample API
    def reset(self, u0=None, x0=None) -> np.ndarray:
        """Start the one-sample simulator (:meth:`step`) at rest.

        Parameters
        ----------
        u0 : array (3,), optional
            Input held at rest (default zeros); the state is ``equilibrium(u0)``.
        x0 : EquilibriumResult, optional
            A rest state computed with ``keep_state=True`` (as ``simulate``'s ``x0``); then u0
            is ignored.

        Returns
        -------
        array (144,)
            The state at t_0.

        Raises
        ------
        PlantStepError
            If the equilibrium under u0 does not converge (sample -1).
        """
        if x0 is None:
            u0 = np.zeros(3) if u0 is None else self._check_u(u0, "u0")
            if u0.shape != (3,):
                raise ValueError(f"ContinuumArm.reset: u0 must have shape (3,), got {u0.shape}")
            eq = self.equilibrium(u0, keep_state=True)
            if not eq.converged:
                raise PlantStepError(f"ContinuumArm.reset: the rest state under u0 = {u0.tolist()!r} did not converge "
                                     f"(residual {eq.residual!r}, tolerance {self.params.tol!r})", -1, eq.residual, u0)
            x0 = eq
        S = self._check_x0(x0, "reset")
        self._S, self._k, self._x = ca.DM(S), 0, np.array(x0.x, dtype=float)
        return self._x.copy()

    def step(self, u) -> np.ndarray:
        """Advance the one-sample simulator by one sample period under the held input ``u``.

        The step is the compiled BDF-alpha step (``n_substeps`` sub-steps, Newton from the warm
        start plus the step Function's own 16-stage continuation); only if it does not converge
        the sample is solved again from the same state by the rescue, ``rod_step_rescue``:
        every sub-step by *adaptive* continuation from the previous step's equation (history
        and input blended, the increment halved on failure and doubled on success, down to
        2^-20). The final equation is the step's own (same input, same time grid), so a rescued
        sample is the same solution up to the Newton tolerance; only the iterates differ.
        ``simulate`` and the FMU (``rod_step_robust``) use the same mechanism.

        Parameters
        ----------
        u : array (3,)
            Tendon displacements (m) or tensions (N) held from t_k to t_{k+1}; values within
            1e-9 (relative) of a bound are clipped onto it.

        Returns
        -------
        array (144,)
            The state at t_{k+1}.

        Raises
        ------
        PlantStepError
            If the sample did not converge even with the rescue; the simulator stays at t_k.
        RuntimeError
            If :meth:`reset` was not called.
        """
        if self._S is None:
            raise RuntimeError("ContinuumArm.step: call reset() first")
        u = self._check_u(u)
        if u.shape != (3,):
            raise ValueError(f"ContinuumArm.step: u must have shape (3,), got {u.shape}")
        ok, S1, x, res, _aux, _it, _rescued = self._advance(self._S, u)
        if not ok:
            raise PlantStepError(
                f"ContinuumArm.step: sample {self._k} (t = {self._k * self.dt!r} s -> {(self._k + 1) * self.dt!r} s) "
                f"failed: residual {res!r} > tolerance {self.params.tol!r} or a non-finite state, "
                f"even after the adaptive-continuation rescue (u = {u.tolist()!r})", self._k, res, u)
        self._S, self._k, self._x = S1, self._k + 1, x
        return x.copy()

    @property
    def sim_state(self) -> np.ndarray | None:
        """The one-sample simulator's current ``sim_state`` (n_s,), or None before :meth:`reset`."""
        return None if self._S is None else self._S.full().ravel()

    def _check_x0(self, x0, who: str) -> np.ndarray:
        if not isinstance(x0, EquilibriumResult) or "sim_state" not in x0.info:
            raise ValueError(
                f"ContinuumArm.{who}: x0 must be an EquilibriumResult computed with keep_state=True "
                "(e.g. arm_with_tip_load.equilibrium(u, keep_state=True) for a released load)"
            )
        S = np.asarray(x0.info["sim_state"], dtype=float)
        if S.shape != (self._model.n_sim,) or not np.isfinite(S).all() or not x0.converged:
            raise ValueError(
                f"ContinuumArm.{who}: x0 holds no converged sim_state of length {self._model.n_sim} "
                "(same n_nodes, scheme, input mode and n_substeps needed)"
            )
        return S

    def simulate(self, u_seq, x0=None) -> RodSimulationResult:
        """Simulate T samples under the inputs ``u_seq`` (T, 3), u[k] held from t_k to t_{k+1}.

        Starts at rest in ``equilibrium(u_seq[0])`` unless ``x0`` is given: an
        EquilibriumResult computed with ``keep_state=True``, possibly by another arm with the
        same structure, dt and alpha (e.g. one with a tip load, to simulate releasing it). Each sample is one implicit
        BDF-alpha step (``n_substeps`` sub-steps) solved by the compiled step Function; a step
        that does not converge is solved again by continuation from the previous step's
        equation by the rescue (adaptive continuation, see :meth:`step`; the same mechanism
        as :meth:`step` and the FMU), and if that fails too, that sample and all later ones are NaN and
        flagged (``converged`` False).

        Parameters
        ----------
        u_seq : array (T, 3)
            Tendon displacements (m) or tensions (N), per sample.
        x0 : EquilibriumResult, optional
            Initial rest state, computed with ``keep_state=True``; default
            ``equilibrium(u_seq[0], keep_state=True)``.

        Returns
        -------
        RodSimulationResult
            x (T, 144), u (T, 3), converged (T,), residual (T,), dt, info (see the class).
        """
        u_seq = self._check_u(u_seq, "u_seq")
        if u_seq.ndim != 2:
            raise ValueError(f"ContinuumArm.simulate: u_seq must have shape (T, 3), got {u_seq.shape}")
        T = u_seq.shape[0]
        X = np.full((T, self.n_x), np.nan)
        conv = np.zeros(T, dtype=bool)
        resid = np.full(T, np.nan)
        tens, slack, tlen = (np.full((T, 3), np.nan) for _ in range(3))
        iters = np.zeros(T, dtype=int)
        retried = np.zeros(T, dtype=bool)
        info = {"tension": tens, "slack": slack, "tendon_length": tlen, "iterations": iters, "retried": retried,
                "sim_state": None, "failed_at": None}
        if T == 0:
            return RodSimulationResult(x=X, u=u_seq, converged=conv, residual=resid, dt=self.dt, info=info)
        if x0 is None:
            eq = self.equilibrium(u_seq[0], keep_state=True)
            if not eq.converged:
                info["failed_at"] = 0
                return RodSimulationResult(x=X, u=u_seq, converged=conv, residual=resid, dt=self.dt, info=info)
            S = ca.DM(eq.info["sim_state"])
            X[0], resid[0] = eq.x, eq.residual
            tens[0], slack[0], tlen[0] = eq.info["tension"], eq.info["slack"], eq.info["tendon_length"]
        else:
            S = ca.DM(self._check_x0(x0, "simulate"))
            X[0], resid[0] = x0.x, x0.residual
            for key, arr in (("tension", tens), ("slack", slack), ("tendon_length", tlen)):
                arr[0] = x0.info[key]
        conv[0] = True
        for k in range(T - 1):
            ok, S1, x, res, aux, it, retried[k + 1] = self._advance(S, u_seq[k])
            iters[k + 1], resid[k + 1] = it, res
            if not ok:
                info["failed_at"] = k + 1
                break
            S = S1
            X[k + 1], conv[k + 1] = x, True
            tens[k + 1], slack[k + 1], tlen[k + 1] = aux[0:3], aux[3:6], aux[6:9]
        info["sim_state"] = S.full().ravel()
        return RodSimulationResult(x=X, u=u_seq, converged=conv, residual=resid, dt=self.dt, info=info)
