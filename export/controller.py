"""Real-time output-tracking MPC of a fitted predictor: one controller, three solvers.

:class:`MPController` tracks outputs ``y = x[outputs]`` with the cost of :mod:`export.cost`
under input bounds and optional input-rate bounds. ``config.method`` selects the solver:

* ``"qp"`` -- affine models (:func:`export.affine_form`: EQUILIBRIUM PRIOR, RESIDUAL, HYBRID with
  linear lifts): the horizon is condensed once (:func:`export.qp_mpc.condense`), H is constant,
  and each call assembles the gradient and runs one warm-started dense QP (:class:`BoxQP`).
* ``"sqp_rti"`` -- any predictor (NEURAL HYBRID, physics priors, nonlinear lifts, or an affine
  model with active saturations): one QP per call about the previous plan shifted by one step
  (SQP real-time iteration: a full step, no line search), with the exact output sensitivity
  ``dY/dU`` along that plan (:mod:`export.linearise`): for predictors affine in the state
  (NEURAL HYBRID with a linear residual lift, no state clip) from the constant state Jacobian and
  per-stage input Jacobians; otherwise the CasADi ``jacobian`` of the exported ``mapaccum``
  rollout.
* ``"ipopt"`` -- the reference: the same cost and constraints as an NLP solved by ipopt (quiet).
* ``"auto"`` (default) -- ``"qp"`` when the predictor is affine, else ``"sqp_rti"``.

Shape convention (the toolkit's: one sample is a row, time runs down the first axis):

    x          (n_x,)       measured state, physical units
    u          (n_u,)       one input, physical units
    plan       (N, n_u)     row k is u_k, k = 0..N-1 (row 0 is applied now)
    reference  (N, n_y)     row k is the target of y_{k+1} = x_{k+1}[outputs]; (n_y,) = constant
    outputs    (N, n_y)     predicted y_1..y_N (row k after applying u_0..u_k)

Offset-free tracking: a disturbance estimate, updated from each new measurement, is added to
the model over the horizon (:class:`DisturbanceEstimator`). ``"parallel"`` (recommended for
learned models of a real plant) runs the model beside the plant from the applied inputs,
predicts from that model state ``x_hat`` (not from the measured state, from which a learned
model's free response may drift) and adds the output disturbance ``d_y = y_measured - C x_hat``;
at a steady state the model is then at its own fixed point and ``y_model + d_y = y_plant``, so a
converged loop has ``y_plant = r``. ``ControllerConfig(target="steady_state")`` adds the
offset-free target calculation (``u_s``, ``x_s`` from the model's steady-state equations,
:meth:`MPController.steady_state`) and ``terminal="lyapunov"`` the terminal cost about ``x_s``.
The ``"state"`` model adds
``d = x_measured - F(x_previous, u_applied)`` (filtered) to every predicted step,
``x_{k+1} = F(x_k, u_k) + d``, so the corrected model has the measured steady state as its fixed
point and a constant model offset leaves no steady-state tracking error (with ``r = 0`` or
``u_ref`` the steady-state input). ``"output"`` adds ``d_y = y_measured - y_predicted`` to the
predicted outputs only (the classic output-disturbance model): it corrects the one-step
prediction, but an offset that the model integrates over the horizon still biases the later
predictions, so it leaves a small steady-state error (on the test plant it removes about 97%
of the offset; ``"state"`` removes it to round-off). Use ``"output"`` when only the outputs are
trusted measurements.

``u_prev`` (the input before u_0, for the rate weight and rate bounds) is the input the
controller returned last -- the input actually applied; pass ``u_prev=`` to :meth:`solve` or
:meth:`reset` when something else was applied.

Failure policy: when the solver fails (``status.solved`` False, ``status.status`` holds the
solver's message) the controller returns the previous plan shifted by one step (its first row
is the input the previous solution planned for now; the last row repeated), clipped into the
input and rate bounds, and sets ``status.fallback``. Without a previous plan it holds
``u_prev``. Returned inputs are always clipped into ``[u_min, u_max]`` (removing solver round-off).
"""

from __future__ import annotations


import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.linalg import lu_factor, lu_solve, solve_discrete_lyapunov
from sklearn.utils.validation import check_is_fitted
from threadpoolctl import ThreadpoolController

from anchortools import AnchoredPredictor

from .affine import affine_form, is_affine, why_not_affine
from .casadi_export import to_casadi
from .cost import TrackingCost, TrackingWeights
from .linearise import StageLinearisation, state_affine
from .qp_mpc import BoxQP, QPSolverConfig, condense

__all__ = ["ControllerConfig", "DisturbanceEstimator", "MPController", "MPCResult", "MPCStatus"]

METHODS = ("auto", "qp", "sqp_rti", "ipopt")
MODELS = ("parallel", "state", "output", None)


@dataclass(frozen=True)
class DisturbanceEstimator:
    """Offset-free disturbance model and filter (see the module docstring).

    Parameters
    ----------
    model : {"parallel", "state", "output", None}, default="state"
        ``"parallel"``: the model runs beside the plant from the inputs applied (a model-state
        observer ``x_hat``, with ``observer_gain`` L: ``x_hat <- F(x_hat, u) + L (x - F(x_hat, u))``;
        L = 0 is the parallel model of IMC/DMC), the prediction starts from ``x_hat`` and the
        output disturbance ``d_y = y_measured - C x_hat`` (n_y,) is added to the predicted
        outputs; ``"state"``: ``d`` (n_x,) added to every predicted state step, the prediction
        starts from the measured state; ``"output"``: ``d_y = y_measured - y_predicted`` (n_y,)
        added to the predicted outputs, from the measured state; None: no estimate (plain MPC).
    gain : float in (0, 1], default=1.0
        First-order filter ``d <- d + gain (d_raw - d)``; 1 uses the latest residual as is
        (with ``"parallel"`` a gain < 1 is the IMC robustness filter).
    observer_gain : float in [0, 1], default=0.0
        L of the ``"parallel"`` model-state observer (0: the pure parallel model, offset-free for
        a constant target; 1: ``x_hat`` is the measured state, as ``"output"`` without the
        one-step correction). Ignored by the other models.
    """

    model: str | None = "state"
    gain: float = 1.0
    observer_gain: float = 0.0

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"DisturbanceEstimator.model must be one of {MODELS}, got {self.model!r}")
        if not (0 < float(self.gain) <= 1):
            raise ValueError(f"DisturbanceEstimator.gain must be in (0, 1], got {self.gain!r}")
        if not (0 <= float(self.observer_gain) <= 1):
            raise ValueError(f"DisturbanceEstimator.observer_gain must be in [0, 1], got {self.observer_gain!r}")


@dataclass(frozen=True)
class ControllerConfig:
    """Configuration of :class:`MPController`.

    Parameters
    ----------
    horizon : int, default=20
        Prediction steps N.
    weights : TrackingWeights
        Cost weights and scales (:mod:`export.cost`).
    du_max : float or array (n_u,) or None, default=None
        Rate bound ``|u_k - u_{k-1}| <= du_max`` per sample, physical input units (None: none).
    du_min : float or array (n_u,) or None, default=None
        Lower rate bound (default ``-du_max``).
    estimator : DisturbanceEstimator
        Offset-free disturbance model.
    method : {"auto", "qp", "sqp_rti", "ipopt"}, default="auto"
    qp : QPSolverConfig
        The QP solver of the "qp" and "sqp_rti" methods.
    ipopt_max_iter : int, default=200
        Iteration limit of the "ipopt" method.
    linearisation : {"auto", "stage", "rollout"}, default="auto"
        SQP-RTI linearisation (:mod:`export.linearise`): "stage" for predictors affine in the
        state (auto when possible), "rollout" (the Jacobian of the whole ``mapaccum`` rollout)
        otherwise or when forced.
    linearisation_backend : {"auto", "numpy", "casadi"}, default="auto"
        How the stage route evaluates ``dh/du`` (see :class:`export.linearise.StageLinearisation`).
    blas_threads : int or None, default=1
        BLAS threads during :meth:`MPController.solve` (None: leave the BLAS default). One
        thread is faster for these small products and avoids the collapse of multi-threaded
        BLAS on a loaded machine (measured 7 ms with 1 thread vs 54 ms with 2 on a busy 2-core
        machine, NEURAL HYBRID, 144 states, N = 20).
    target : {None, "steady_state"}, default=None
        Offset-free target calculation (Muske-Badgwell / Pannocchia): each call solves the
        model's steady-state equations for the input ``u_s`` whose steady output plus the
        disturbance estimate equals the horizon's last reference row (bounded weighted least
        squares, clipped into the input box), and uses ``u_s`` as the input reference of the
        ``r`` weight (so ``r > 0`` leaves no offset); see :meth:`MPController.steady_state`.
        Needs an affine or state-affine model (QP, stage SQP-RTI, or ipopt on an affine model).
    target_regularisation : float, default=1e-9
        Relative Tikhonov weight of the target calculation toward the previous ``u_s`` (larger
        values keep a weakly controllable input direction from winding up, at the price of an
        inexact target while it acts).
    terminal : {None, "lyapunov"}, default=None
        Terminal cost ``(x_N - x_s)' A' P A (x_N - x_s)`` with ``P = A' P A + C' Wq C`` (discrete
        Lyapunov equation of the model's stable A, Wq the per-step output weight): the exact
        output-error cost of the infinite tail k > N when the input is held at the target
        ``u_s`` after the horizon (dual-mode with zero terminal control, Rawlings-Muske). Needs
        ``target="steady_state"`` and a model with spectral radius < 1.
    """

    horizon: int = 20
    weights: TrackingWeights = field(default_factory=TrackingWeights)
    du_max: float | tuple | None = None
    du_min: float | tuple | None = None
    estimator: DisturbanceEstimator = field(default_factory=DisturbanceEstimator)
    method: str = "auto"
    qp: QPSolverConfig = field(default_factory=QPSolverConfig)
    ipopt_max_iter: int = 200
    linearisation: str = "auto"
    linearisation_backend: str = "auto"
    blas_threads: int | None = 1
    target: str | None = None
    target_regularisation: float = 1e-9
    terminal: str | None = None

    def __post_init__(self):
        if self.target not in (None, "steady_state"):
            raise ValueError(f"ControllerConfig.target must be None or 'steady_state', got {self.target!r}")
        if self.terminal not in (None, "lyapunov"):
            raise ValueError(f"ControllerConfig.terminal must be None or 'lyapunov', got {self.terminal!r}")
        if self.terminal is not None and self.target is None:
            raise ValueError("ControllerConfig.terminal='lyapunov' needs target='steady_state' (the terminal cost "
                             "penalises x_N - x_s)")
        if isinstance(self.horizon, bool) or int(self.horizon) != self.horizon or int(self.horizon) < 1:
            raise ValueError(f"ControllerConfig.horizon must be an integer >= 1, got {self.horizon!r}")
        if self.linearisation not in ("auto", "stage", "rollout"):
            raise ValueError(f"ControllerConfig.linearisation must be 'auto', 'stage' or 'rollout', got {self.linearisation!r}")
        if self.method not in METHODS:
            raise ValueError(f"ControllerConfig.method must be one of {METHODS}, got {self.method!r}")


@dataclass
class MPCStatus:
    """Outcome of one :meth:`MPController.solve`.

    Parameters
    ----------
    solved : bool
        The solver succeeded (False: the fallback was used).
    fallback : bool
        The returned plan is the fallback (see the module docstring).
    status : str
        The solver's return status.
    iterations : int
        Solver iterations (-1 when not reported).
    solve_time : float
        Wall time of the solver call (s).
    total_time : float
        Wall time of the whole :meth:`MPController.solve` call (s).
    method : str
        "qp", "sqp_rti" or "ipopt".
    """

    solved: bool
    fallback: bool
    status: str
    iterations: int
    solve_time: float
    total_time: float
    method: str


@dataclass
class MPCResult:
    """What :meth:`MPController.solve` returns.

    Parameters
    ----------
    u : array (n_u,)
        The input to apply now (= ``plan[0]``), physical units, within [u_min, u_max].
    plan : array (N, n_u)
        Inputs u_0..u_{N-1}, physical units.
    outputs : array (N, n_y)
        Outputs y_1..y_N predicted for ``plan`` (disturbance estimate included; for "sqp_rti"
        from the linearisation).
    disturbance : array (n_x,) or (n_y,) or None
        The disturbance estimate used.
    status : MPCStatus
    u_target : array (n_u,) or None, default=None
        The steady-state target input ``u_s`` (``target="steady_state"``), else None.
    """

    u: np.ndarray
    plan: np.ndarray
    outputs: np.ndarray
    disturbance: np.ndarray | None
    status: MPCStatus
    u_target: np.ndarray | None = None


_BLAS = []


def _blas_controller():
    """One cached ``threadpoolctl.ThreadpoolController`` (creating one costs milliseconds)."""
    if not _BLAS:
        _BLAS.append(ThreadpoolController())
    return _BLAS[0]


def _vector(value, n, name):
    a = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return a


class MPController:
    """Output-tracking MPC of a fitted predictor (see the module docstring).

    Parameters
    ----------
    model : AnchoredPredictor
        Fitted predictor (physical units in and out).
    outputs : sequence of int
        Indices of the tracked state entries, n_y of them.
    u_min, u_max : float or array (n_u,)
        Input bounds, physical units, finite with u_min < u_max.
    config : ControllerConfig, optional

    Attributes
    ----------
    method : str
        The solver used ("qp", "sqp_rti" or "ipopt").
    cost : TrackingCost
        The resolved cost.
    n_x, n_u, n_y, horizon : int
    """

    def __init__(self, model, outputs, u_min, u_max, config: ControllerConfig | None = None):
        if not isinstance(model, AnchoredPredictor):
            raise ValueError(f"MPController needs a fitted AnchoredPredictor, got {type(model).__name__}")
        check_is_fitted(model, "x_scaler_")
        self.config = cfg = config or ControllerConfig()
        self.model = model
        self.n_x, self.n_u = int(model.n_x_), int(model.n_u_)
        self.outputs = np.asarray(outputs, dtype=int).ravel()
        if self.outputs.size == 0 or self.outputs.min() < 0 or self.outputs.max() >= self.n_x:
            raise ValueError(f"outputs must be state indices in [0, {self.n_x}), got {self.outputs.tolist()}")
        self.n_y, self.horizon = self.outputs.size, int(cfg.horizon)
        self.u_min, self.u_max = _vector(u_min, self.n_u, "u_min"), _vector(u_max, self.n_u, "u_max")
        if not np.all(self.u_min < self.u_max):
            raise ValueError(f"need finite input bounds with u_min < u_max, got {self.u_min} and {self.u_max}")
        self.du_max = None if cfg.du_max is None else _vector(cfg.du_max, self.n_u, "du_max")
        if cfg.du_min is not None and self.du_max is None:
            raise ValueError("du_min needs du_max")
        self.du_min = None if self.du_max is None else (-self.du_max if cfg.du_min is None else _vector(cfg.du_min, self.n_u, "du_min"))
        if self.du_max is not None and not np.all(self.du_min <= self.du_max):
            raise ValueError(f"need du_min <= du_max, got {self.du_min} and {self.du_max}")

        method = cfg.method
        if method == "auto":
            method = "qp" if is_affine(model) else "sqp_rti"
        if method == "qp" and not is_affine(model):
            raise ValueError(f"method='qp' needs an affine predictor, but {why_not_affine(model)}; use 'sqp_rti'")
        self.method = method

        N, n_u, n_y = self.horizon, self.n_u, self.n_y
        self.C = np.zeros((n_y, self.n_x))
        self.C[np.arange(n_y), self.outputs] = 1.0
        self.cost = TrackingCost(cfg.weights, N, model.x_scaler_.scale_[self.outputs], model.u_scaler_.scale_)
        self._lbx, self._ubx = np.tile(self.u_min, N), np.tile(self.u_max, N)
        self._F = to_casadi(model, "F")

        if method == "qp":
            self.A, self.B, self.c = affine_form(model)
            self._Phi, self._Gamma, self._Psi = condense(self.A, self.B, self.c, self.C, N)
            self._H, self._L = self.cost.hessian_terms(self._Gamma)
        self.linearisation = None
        if method == "sqp_rti":
            if cfg.linearisation == "stage" and not state_affine(model):
                raise ValueError("linearisation='stage' needs a predictor affine in the state; use 'rollout'")
            self.linearisation = "stage" if state_affine(model) and cfg.linearisation != "rollout" else "rollout"
            if self.linearisation == "stage":
                self._build_stage_linearisation()
            else:
                self._lin = self._linearisation()
        self._build_target()
        if method == "qp" and self._Pt is not None:
            self._H = self._H + self._HxN
        if method in ("qp", "sqp_rti"):
            self._qp = BoxQP(N * n_u, self.cost.D if self.du_max is not None else None, cfg.qp)
            if method == "qp":
                rate = None if self.du_max is None else (np.tile(self.du_min, N), np.tile(self.du_max, N))
                mid = self.cost.first_block((self.u_min + self.u_max) / 2)
                self._qp.warm_up(self._H, self._lbx, self._ubx, *(() if rate is None else (rate[0] + mid, rate[1] + mid)))
        if method == "ipopt":
            self._nlp = self._ipopt()
        self.reset()

    # ------------------------------------------------------------------ builders
    def _build_target(self):
        """Steady-state maps of the target calculation and the Lyapunov terminal weight."""
        cfg, N, n_x = self.config, self.horizon, self.n_x
        self._Pt = None
        self._ss_kind = None
        if cfg.target is None:
            return
        if self.method in ("qp", "ipopt") and is_affine(self.model):
            if self.method == "ipopt":
                self.A, self.B, self.c = affine_form(self.model)
            A, kind = self.A, "affine"
        elif self.linearisation == "stage":
            A, kind = self._stage.A, "stage"
        else:
            raise ValueError("target='steady_state' needs an affine predictor (method 'qp' or 'ipopt') or one affine "
                             f"in the state (SQP-RTI with the stage linearisation); this one has method {self.method!r}"
                             + ("" if self.linearisation is None else f" and linearisation {self.linearisation!r}"))
        self._ss_kind, self._ss_A = kind, A
        self._ss_lu = lu_factor(np.eye(n_x) - A)
        self._Mss = lu_solve(self._ss_lu, self.C.T, trans=1).T  # C (I - A)^-1, (n_y, n_x)
        if kind == "affine":
            self._Gss, self._y0 = self._Mss @ self.B, self._Mss @ self.c
            self._Xs_B, self._Xs_c = lu_solve(self._ss_lu, self.B), lu_solve(self._ss_lu, self.c)  # x_s maps
        self._wq = self.cost.wy[: self.n_y].copy()  # per-step output weight (1 / output units^2)
        if cfg.terminal is None:
            return
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if not rho < 1:
            raise ValueError(f"terminal='lyapunov' needs a stable model, but its spectral radius is {rho:.4g}")
        P = solve_discrete_lyapunov(A.T, self.C.T @ (self._wq[:, None] * self.C))
        Pt = A.T @ P @ A
        self._Pt = 0.5 * (Pt + Pt.T)  # the tail k = N+1.. of the output cost (the step-N error is in the stage cost)
        powers = [np.eye(n_x)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        if kind == "affine":
            GxN = np.hstack([powers[N - 1 - j] @ self.B for j in range(N)])  # d x_N / d U, (n_x, N n_u)
            self._GxPt = 2.0 * GxN.T @ self._Pt  # (N n_u, n_x)
            self._HxN = self._GxPt @ GxN
            self._HxN = 0.5 * (self._HxN + self._HxN.T)
            self._GxPt_AN = self._GxPt @ powers[N]
            self._GxPt_SN = self._GxPt @ np.sum(powers[:N], axis=0)
        else:
            self._Apow = np.stack(powers[:N])  # A^m, m = 0..N-1

    def steady_state(self, r, d_out=None, d_state=None, u_start=None, iterations: int = 3):
        """The target calculation: ``(u_s, x_s)`` with ``C x_s + d_out = r`` at the model's steady
        state ``x_s = F(x_s, u_s) + d_state``.

        Weighted least squares in the output weight (a tiny Tikhonov term toward ``u_start``
        keeps redundant inputs well posed), clipped into the input box; exact in one solve for
        an affine model, Gauss-Newton from ``u_start`` for a state-affine one
        (``x_s = (I - A)^-1 (h(u_s) - A x_bar + d_state)``).

        Parameters
        ----------
        r : array (n_y,)
            Output target, physical units.
        d_out : array (n_y,), optional
            Output disturbance (default 0).
        d_state : array (n_x,), optional
            State disturbance (default 0).
        u_start : array (n_u,), optional
            Starting point and Tikhonov centre (default: the middle of the input box).
        iterations : int, default=3
            Gauss-Newton steps (state-affine models).

        Returns
        -------
        u_s : array (n_u,)
        x_s : array (n_x,)
        """
        if self._ss_kind is None:
            raise ValueError("steady_state needs ControllerConfig(target='steady_state')")
        r = _vector(r, self.n_y, "r") - (0.0 if d_out is None else np.asarray(d_out, dtype=float))
        d_state = np.zeros(self.n_x) if d_state is None else np.asarray(d_state, dtype=float)
        u = (self.u_min + self.u_max) / 2 if u_start is None else np.clip(_vector(u_start, self.n_u, "u_start"),
                                                                          self.u_min, self.u_max)
        u_c, su2 = u.copy(), 1.0 / np.asarray(self.model.u_scaler_.scale_, dtype=float) ** 2
        w = self._wq
        if self._ss_kind == "affine":
            steps, base = 1, self._y0 + self._Mss @ d_state
        else:
            steps, A, xbar = int(iterations), self._ss_A, self._stage.x_bar
        for _ in range(steps):
            if self._ss_kind == "affine":
                y, J, u_lin = base, self._Gss, np.zeros(self.n_u)
            else:
                h, dh = self._stage(u[None])
                y, J, u_lin = self._Mss @ (h[0] - A @ xbar + d_state), self._Mss @ dh[0], u
            # min ||y + J (u - u_lin) - r||_W^2 + mu ||u - u_c||_S^2
            JW = J.T * w
            G = JW @ J
            mu = float(self.config.target_regularisation) * max(np.trace(G) / max(np.sum(su2), 1e-300), 1e-300)
            rhs = JW @ (r - y + J @ u_lin) + mu * su2 * u_c
            u = np.clip(np.linalg.solve(G + mu * np.diag(su2), rhs), self.u_min, self.u_max)
        if self._ss_kind == "affine":
            x_s = self._Xs_B @ u + self._Xs_c
            if np.any(d_state):
                x_s = x_s + lu_solve(self._ss_lu, d_state)
        else:
            h, _ = self._stage(u[None])
            x_s = lu_solve(self._ss_lu, h[0] - self._ss_A @ self._stage.x_bar + d_state)
        return u, x_s

    def _rollout_outputs(self, x0, U, d, final=False):
        """Stacked outputs (N n_y x 1) of the rollout with state disturbance d, as MX (and the
        last state x_N when ``final``)."""
        N = self.horizon
        x, u, dd = ca.MX.sym("x", self.n_x), ca.MX.sym("u", self.n_u), ca.MX.sym("d", self.n_x)
        Fd = ca.Function("Fd", [x, u, dd], [self._F(x, u) + dd])
        roll = Fd.mapaccum("roll", N, [0], [0])
        X = roll(x0, U, ca.repmat(d, 1, N))
        Y = ca.vec(ca.mtimes(ca.DM(self.C), X))
        return (Y, X[:, -1]) if final else Y

    def _linearisation(self) -> ca.Function:
        x0, d = ca.MX.sym("x0", self.n_x), ca.MX.sym("d", self.n_x)
        U = ca.MX.sym("U", self.n_u, self.horizon)
        Y = self._rollout_outputs(x0, U, d)
        return ca.Function("rti_lin", [x0, U, d], [Y, ca.jacobian(Y, ca.vec(U))], ["x0", "U", "d"], ["Y", "J"])

    def _build_stage_linearisation(self):
        """The stage route of :mod:`export.linearise` and ``C A^m`` for m = 0..N-1."""
        N = self.horizon
        self._stage = StageLinearisation(self.model, self._F, N, self.config.linearisation_backend)
        CA, M = [], self.C.copy()
        for _ in range(N):
            CA.append(M)
            M = M @ self._stage.A
        self._CA = np.vstack(CA)  # block m = C A^m, (N n_y, n_x)

    def _stage_linearise(self, x, U0, d_state, terminal=False):
        """(Y(U0) (N n_y,), J = dY/dU (N n_y, N n_u), x_N(U0), dx_N/dU) by the stage linearisation
        (the last two only when ``terminal``)."""
        N, n_u, n_y = self.horizon, self.n_u, self.n_y
        Hs, Bs = self._stage(U0)  # (N, n_x) h(u_k), (N, n_x, n_u) dh/du(u_k)
        A, xbar = self._stage.A, self._stage.x_bar
        Y, xk = np.empty(N * n_y), x
        for k in range(N):
            xk = A @ (xk - xbar) + Hs[k] + d_state
            Y[k * n_y:(k + 1) * n_y] = xk[self.outputs]
        J = np.zeros((N * n_y, N * n_u))
        for j in range(N):
            J[j * n_y:, j * n_u:(j + 1) * n_u] = self._CA[: (N - j) * n_y] @ Bs[j]
        if not terminal:
            return Y, J
        JxN = np.hstack([self._Apow[N - 1 - j] @ Bs[j] for j in range(N)])  # d x_N / d U, (n_x, N n_u)
        return Y, J, xk, JxN

    def _ipopt(self):
        N, n_u, n_y = self.horizon, self.n_u, self.n_y
        Uv = ca.MX.sym("U", N * n_u)
        x0, d = ca.MX.sym("x0", self.n_x), ca.MX.sym("d", self.n_x)
        dy, R = ca.MX.sym("dy", n_y), ca.MX.sym("R", N * n_y)
        Uref, u_prev = ca.MX.sym("Uref", N * n_u), ca.MX.sym("u_prev", n_u)
        xs = ca.MX.sym("x_s", self.n_x)
        Y, xN = self._rollout_outputs(x0, ca.reshape(Uv, n_u, N), d, final=True)
        Y = Y + ca.repmat(dy, N, 1)
        f = self.cost.value(Y, R, Uv, Uref, u_prev)
        if self._Pt is not None:
            f = f + ca.bilin(ca.DM(self._Pt), xN - xs, xN - xs)
        p = ca.vertcat(x0, d, dy, R, Uref, u_prev, xs)
        g = ca.mtimes(ca.DM(self.cost.D), Uv) if self.du_max is not None else ca.MX(0, 1)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": int(self.config.ipopt_max_iter), "ipopt.tol": 1e-10,
                "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes"}  # the constraints are linear in U
        if is_affine(self.model) and self.model.clip_x is None and self.model.clip_u is None and (
                self.model.residual_ is None or self.model.residual_.clip is None):
            opts["ipopt.hessian_constant"] = "yes"  # quadratic cost of an affine model
        solver = ca.nlpsol("mpc_ipopt", "ipopt", {"x": Uv, "p": p, "f": f, "g": g}, opts)
        yfun = ca.Function("Y", [Uv, p], [Y])
        return solver, yfun

    # ------------------------------------------------------------------ state
    def reset(self, u_prev=None) -> None:
        """Forget the plan, multipliers and disturbance estimate; set the last applied input.

        Parameters
        ----------
        u_prev : array (n_u,), optional
            The input applied before the next call (default: the middle of the input box).
        """
        self._u_applied = (self.u_min + self.u_max) / 2 if u_prev is None else _vector(u_prev, self.n_u, "u_prev")
        self._plan = None
        self._lam_x = None
        self._lam_a = None
        self._x_prev = None
        self._x_hat = None
        self._u_s = None
        d_model = self.config.estimator.model
        self._d = None if d_model is None else np.zeros(self.n_x if d_model == "state" else self.n_y)

    @property
    def model_state(self):
        """The parallel model's state ``x_hat`` (n_x,) (``"parallel"`` estimator; None before the
        first call or with another estimator)."""
        return None if self._x_hat is None else self._x_hat.copy()

    @property
    def disturbance(self):
        """The current disturbance estimate ((n_x,), (n_y,) or None)."""
        return None if self._d is None else self._d.copy()

    def predict_next(self, x, u) -> np.ndarray:
        """The controller's model one step ahead, without the disturbance estimate.

        Parameters
        ----------
        x : array (n_x,)
            State, physical units.
        u : array (n_u,)
            Input, physical units.

        Returns
        -------
        array (n_x,)
            Next state, physical units (the affine form for "qp", the exported Function otherwise).
        """
        if self.method == "qp":
            return self.A @ x + self.B @ u + self.c
        return np.asarray(self._F(x, u), dtype=float).ravel()

    def _update_disturbance(self, x, u_applied):
        """Update the estimate from the measured x; return the state the prediction starts from."""
        est = self.config.estimator
        if est.model == "parallel":
            if self._x_hat is None:
                self._x_hat = x.copy()
            else:
                pred = self.predict_next(self._x_hat, u_applied)
                L = float(est.observer_gain)
                self._x_hat = pred if L == 0 else pred + L * (x - pred)
                if not np.all(np.isfinite(self._x_hat)):  # a diverged model: restart it at the measurement
                    self._x_hat = x.copy()
            raw = x[self.outputs] - self._x_hat[self.outputs]
            self._d = self._d + float(est.gain) * (raw - self._d)
            return self._x_hat
        if est.model is None or self._x_prev is None:
            return x
        raw = x - self.predict_next(self._x_prev, u_applied)
        if est.model == "output":
            raw = raw[self.outputs]
        self._d = self._d + float(est.gain) * (raw - self._d)
        return x

    def _reference(self, reference):
        r = np.asarray(reference, dtype=float)
        N, n_y = self.horizon, self.n_y
        if r.shape == (n_y,):
            r = np.tile(r, (N, 1))
        if r.shape != (N, n_y):
            raise ValueError(f"reference must have shape ({n_y},) or ({N}, {n_y}), got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("reference must be finite")
        return r.ravel()

    def _clip_plan(self, U, u_prev):
        """Clip (N, n_u) into the box and, step by step, the rate bounds (round-off removal)."""
        U = np.clip(U, self.u_min, self.u_max)
        if self.du_max is not None:
            steps = np.diff(np.vstack([u_prev, U]), axis=0)
            if np.all(steps >= self.du_min) and np.all(steps <= self.du_max):
                return U
            # sequential (each row's window depends on the clipped row before); plain floats
            # are faster than NumPy calls on rows of n_u entries
            rows, prev = U.tolist(), [float(v) for v in u_prev]
            umin, umax, dmin, dmax = (v.tolist() for v in (self.u_min, self.u_max, self.du_min, self.du_max))
            for row in rows:
                for i, v in enumerate(row):
                    lo, hi = max(umin[i], prev[i] + dmin[i]), min(umax[i], prev[i] + dmax[i])
                    if lo <= hi:  # else u_prev is outside the reach of the box: keep the box clip
                        row[i] = min(max(v, lo), hi)
                prev = row
            U = np.asarray(rows)
        return U

    # ------------------------------------------------------------------ the call
    def solve(self, x, reference, *, u_prev=None, u_ref=None) -> MPCResult:
        """One MPC step from the measured state: the input to apply now and the plan.

        Parameters
        ----------
        x : array (n_x,)
            Measured state, physical units.
        reference : array (N, n_y) or (n_y,)
            Output targets of y_1..y_N (a constant when (n_y,)), physical units.
        u_prev : array (n_u,), optional
            The input applied since the last call; default: the input this controller returned
            last (or the one given to :meth:`reset`).
        u_ref : array (n_u,), optional
            Input reference of the ``r`` weight; default: the middle of the input box.

        Returns
        -------
        MPCResult
            ``u`` (n_u,), ``plan`` (N, n_u), ``outputs`` (N, n_y), the disturbance estimate and
            the :class:`MPCStatus`.
        """
        t_start = time.perf_counter()
        if self.config.blas_threads is None:
            return self._solve(x, reference, u_prev, u_ref, t_start)
        with _blas_controller().limit(limits=int(self.config.blas_threads), user_api="blas"):
            return self._solve(x, reference, u_prev, u_ref, t_start)

    def _solve(self, x, reference, u_prev, u_ref, t_start) -> MPCResult:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_x,) or not np.all(np.isfinite(x)):
            raise ValueError(f"expected a finite state x of shape ({self.n_x},), got {x.shape}")
        R = self._reference(reference)
        N, n_u = self.horizon, self.n_u
        u_prev = self._u_applied if u_prev is None else _vector(u_prev, n_u, "u_prev")
        x_meas = x
        x = self._update_disturbance(x_meas, u_prev)  # the state the prediction starts from
        d = self._d
        d_model = self.config.estimator.model
        d_state = d if d_model == "state" else np.zeros(self.n_x)
        d_out = np.tile(d, N) if d_model in ("output", "parallel") else 0.0
        u_s = x_s = None
        if self._ss_kind is not None:
            start = self._u_s if self._u_s is not None else u_prev
            u_s, x_s = self.steady_state(R[-self.n_y:], d if d_model in ("output", "parallel") else None,
                                         d_state, start)
            self._u_s = u_s
        if u_ref is not None:
            Uref = np.tile(_vector(u_ref, n_u, "u_ref"), N)
        else:
            Uref = np.tile((self.u_min + self.u_max) / 2 if u_s is None else u_s, N)

        if self._plan is None:
            U0 = np.tile(np.clip(u_prev, self.u_min, self.u_max), (N, 1))
        else:
            U0 = np.vstack([self._plan[1:], self._plan[-1:]])
        shifted = U0.copy()

        lba = uba = None
        if self.du_max is not None:
            e = self.cost.first_block(u_prev)
            lba, uba = np.tile(self.du_min, N) + e, np.tile(self.du_max, N) + e

        if self.method == "ipopt":
            solver, yfun = self._nlp
            p = np.concatenate([x, d_state, d if d_model in ("output", "parallel") else np.zeros(self.n_y),
                                R, Uref, u_prev, np.zeros(self.n_x) if x_s is None else x_s])
            args = {"x0": U0.ravel(), "p": p, "lbx": self._lbx, "ubx": self._ubx}
            if lba is not None:
                args.update(lbg=lba, ubg=uba)
            t0 = time.perf_counter()
            out = solver(**args)
            solve_time = time.perf_counter() - t0
            stats = solver.stats()
            Uv = np.asarray(out["x"], dtype=float).ravel()
            solved = bool(stats.get("success", False)) and bool(np.all(np.isfinite(Uv)))
            status, iterations = str(stats.get("return_status", "")), int(stats.get("iter_count", -1))
            G = f = None
        else:
            if self.method == "qp":
                G, H, L = self._Gamma, self._H, self._L
                f = self._Phi @ x + self._Psi @ (self.c + d_state) + d_out
                gvec = self.cost.gradient(L, f, R, Uref, u_prev)
                if self._Pt is not None:  # H holds the terminal term already
                    gvec = gvec + self._GxPt_AN @ x + self._GxPt_SN @ (self.c + d_state) - self._GxPt @ x_s
            else:
                xN = JxN = None
                if self.linearisation == "stage":
                    if self._Pt is None:
                        Yb, G = self._stage_linearise(x, U0, d_state)
                    else:
                        Yb, G, xN, JxN = self._stage_linearise(x, U0, d_state, terminal=True)
                else:
                    Yb, J = self._lin(x, U0.T, d_state)
                    G, Yb = np.asarray(J, dtype=float), np.asarray(Yb, dtype=float).ravel()
                f = Yb - G @ U0.ravel() + d_out
                H, L = self.cost.hessian_terms(G)
                gvec = self.cost.gradient(L, f, R, Uref, u_prev)
                if JxN is not None:
                    GxPt = 2.0 * JxN.T @ self._Pt
                    H = H + GxPt @ JxN
                    H = 0.5 * (H + H.T)
                    gvec = gvec + GxPt @ (xN - JxN @ U0.ravel() - x_s)
            lam_x0 = None if self._lam_x is None else np.concatenate([self._lam_x[n_u:], self._lam_x[-n_u:]])
            lam_a0 = None if self._lam_a is None else np.concatenate([self._lam_a[n_u:], self._lam_a[-n_u:]])
            sol = self._qp.solve(H, gvec, self._lbx, self._ubx, lba, uba, U0.ravel(), lam_x0, lam_a0)
            solved, status, iterations, solve_time, Uv = sol.success, sol.status, sol.iterations, sol.time, sol.x
            if solved:
                self._lam_x, self._lam_a = sol.lam_x, sol.lam_a
            else:
                self._lam_x = self._lam_a = None

        if solved:
            plan = self._clip_plan(Uv.reshape(N, n_u), u_prev)
        else:
            plan = self._clip_plan(shifted, u_prev)
        if G is not None:
            Yv = G @ plan.ravel() + f
        else:
            Yv = np.asarray(yfun(plan.ravel(), p), dtype=float).ravel()
        self._plan = plan
        self._u_applied = plan[0].copy()
        self._x_prev = x_meas.copy()
        status_obj = MPCStatus(solved=solved, fallback=not solved, status=status, iterations=iterations,
                               solve_time=solve_time, total_time=time.perf_counter() - t_start, method=self.method)
        return MPCResult(u=plan[0].copy(), plan=plan.copy(), outputs=Yv.reshape(N, self.n_y),
                         disturbance=self.disturbance, status=status_obj,
                         u_target=None if u_s is None else u_s.copy())

    def cost_value(self, x, reference, plan, *, u_prev=None, u_ref=None) -> float:
        """The cost J of ``plan`` (N, n_u) from state ``x`` (n_x,) on the model's exact rollout
        (no disturbance), for comparing solvers.

        Parameters
        ----------
        x : array (n_x,)
        reference : array (N, n_y) or (n_y,)
        plan : array (N, n_u)
        u_prev, u_ref : arrays (n_u,), optional
            Defaults as in :meth:`solve` (u_prev: the last returned input).

        Returns
        -------
        float
        """
        plan = np.asarray(plan, dtype=float)
        N = self.horizon
        Y = np.asarray(self._rollout_numeric(x, plan), dtype=float).ravel()
        u_prev = self._u_applied if u_prev is None else _vector(u_prev, self.n_u, "u_prev")
        Uref = np.tile((self.u_min + self.u_max) / 2 if u_ref is None else _vector(u_ref, self.n_u, "u_ref"), N)
        return self.cost.value(Y, self._reference(reference), plan.ravel(), Uref, u_prev)

    def _rollout_numeric(self, x, plan):
        xs, out = np.asarray(x, dtype=float), []
        for u in plan:
            xs = self.predict_next(xs, u)
            out.append(xs[self.outputs])
        return np.concatenate(out)
