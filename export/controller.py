"""Real-time output-tracking MPC of any model in state-space form: one controller, three backends.

:class:`MPController` tracks outputs ``y = casadi_output(z)[outputs]`` of a model with the
:class:`~anchortools.core.capabilities.CasadiForm` capability (an anchored predictor, whose
internal state z is the state x; N4SID, whose z is its latent state; a delay-embedded model)
with the cost of :mod:`export.cost` under input bounds and optional input-rate bounds. It
predicts in z with ``casadi_step``, estimates z from the measurements with ``encode`` and owns
the estimator, the target calculation (:mod:`export.target`) and the fallback; the solver is
one backend object (:mod:`export.backends`) chosen by ``config.method``:

* ``"qp"`` -- models affine in (z, u) with an affine output (:func:`export.affine.is_affine`):
  the condensed QP (:class:`~export.backends.CondensedQP`);
* ``"sqp_rti"`` -- any model: one QP per call about the previous plan shifted by one step, with
  the exact output sensitivity (:class:`~export.backends.SQPRTI`; the stage route for models
  affine in z, :mod:`export.linearise`, else the Jacobian of the ``mapaccum`` rollout);
* ``"ipopt"`` -- the reference: the same cost and constraints as an NLP;
* ``"auto"`` (default) -- ``"qp"`` when the model is affine, else ``"sqp_rti"``.

Shape convention (one sample is a row, time runs down the first axis):

    x          (n_x,)       measured (physical) state
    z          (n_z,)       the model's internal state (z = x for memoryless models)
    u          (n_u,)       one input, physical units
    plan       (N, n_u)     row k is u_k, k = 0..N-1 (row 0 is applied now)
    reference  (N, n_y)     row k is the target of y_{k+1}; (n_y,) = constant
    outputs    (N, n_y)     predicted y_1..y_N (row k after applying u_0..u_k)

Offset-free tracking: a disturbance estimate, updated from each new measurement, is added to
the model over the horizon (:class:`DisturbanceEstimator`). ``"parallel"`` (recommended for
learned models of a real plant) runs the model beside the plant from the applied inputs,
predicts from that model state ``z_hat`` and adds the output disturbance
``d_y = y_measured - h(z_hat)``; at a steady state ``y_model + d_y = y_plant``, so a converged
loop has ``y_plant = r``. ``ControllerConfig(target="steady_state")`` adds the target calculation
(:meth:`MPController.steady_state`): the input ``u_s`` whose steady output plus ``d_y`` is the
reference, restricted to the directions the model's static gain has, about a fixed centre (the
input reference ``u_ref`` or the middle of the box) and within the box, so it cannot wind up
(and the part of the reference it cannot reach is taken out of the reference rows, so the
output cost does not wind up along it either);
the ``r`` weight then pulls toward ``u_s`` (toward ``u_ref + (u_s - u_c)`` per stage when a
``u_ref`` preview is given), which keeps the loop offset-free with and without a feed-forward.
``terminal="lyapunov"`` adds the exact infinite-tail output cost about ``z_s``. The ``"state"``
model adds ``d = z_measured - F(z_previous, u_applied)`` to every predicted step, ``"output"``
adds ``d_y = y_measured - y_predicted`` to the predicted outputs only (it removes most, not all,
of a constant offset).

``u_prev`` (the input before u_0, for the rate weight and rate bounds) is the input the
controller returned last -- the input actually applied; pass ``u_prev=`` to :meth:`solve` or
:meth:`reset` when something else was applied.

Failure policy: when the solver fails (``status.solved`` False, ``status.status`` holds the
solver's message) the controller returns the previous plan shifted by one step, clipped into
the input and rate bounds, and sets ``status.fallback``; without a previous plan it holds
``u_prev``. Returned inputs are always clipped into ``[u_min, u_max]`` (removing solver round-off).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy import sparse
from scipy.linalg import solve_discrete_lyapunov

from anchortools.core.capabilities import CasadiForm
from anchortools.core.threads import single_threaded

from .affine import affine_form, affine_output, is_affine, saturation_free, why_not_affine
from .backends import SQPRTI, CondensedQP, Horizon, IpoptNLP, StepData
from .cost import TrackingCost, TrackingWeights
from .linearise import StageLinearisation, state_affine
from .qp_mpc import QPSolverConfig
from .target import SteadyStateTarget

__all__ = ["ControllerConfig", "DisturbanceEstimator", "MPController", "MPCResult", "MPCStatus"]

METHODS = ("auto", "qp", "sqp_rti", "ipopt")
MODELS = ("parallel", "state", "output", None)


#: A state matrix with at most this share of nonzeros is applied as a sparse matrix.
SPARSE_STATE_MATRIX = 0.3


def _state_product(A):
    """``z -> A z``, through a CSR matrix when ``A`` is mostly zeros (a delay-embedded model's
    shift blocks: at history 3 on the arm, a quarter of the products), else the dense one."""
    A = np.asarray(A, dtype=float)
    if np.count_nonzero(A) <= SPARSE_STATE_MATRIX * A.size:
        return sparse.csr_array(A).dot
    return A.dot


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
        outputs; ``"state"``: ``d`` (n_z,) added to every predicted step, the prediction
        starts from the measured state; ``"output"``: ``d_y = y_measured - y_predicted`` (n_y,)
        added to the predicted outputs, from the measured state; None: no estimate (plain MPC).
        For a model with an internal state z (:class:`~anchortools.core.capabilities.CasadiForm`)
        all of this is in z: the parallel model starts at ``encode(x)`` and then carries
        ``z_hat`` itself (the recommended estimator for latent and delay-embedded models); the
        other estimators re-encode each measurement with ``encode(x)`` (no past: exact for
        memoryless models), or, for a model with its own state estimator (``correct(z, u, x)``,
        the Kalman filter of :class:`~anchortools.models.latent.LatentAnchoredPredictor`), update
        the previous estimate with it.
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
    blas_threads : {1, None}, default=1
        1: :meth:`MPController.solve` runs under :data:`anchortools.core.threads.single_threaded`
        (results independent of the BLAS thread count, and faster for these small products:
        measured 7 ms with 1 thread vs 54 ms with 2 on a busy 2-core machine, NEURAL HYBRID,
        144 states, N = 20); None: leave the BLAS setting alone.
    target : {None, "steady_state"}, default=None
        Offset-free target calculation (Muske-Badgwell / Pannocchia): each call solves the
        model's steady-state equations for the input ``u_s`` whose steady output plus the
        disturbance estimate equals the horizon's last reference row, restricted to the
        directions of the model's static gain and to the input box, about the input reference
        (:mod:`export.target`), and uses ``u_s`` as the input reference of the ``r`` weight (so
        ``r > 0`` leaves no offset); see :meth:`MPController.steady_state`. Needs a model
        affine in (z, u) or in z (any method).
    target_rank_tol : float, default=1e-6
        Singular directions of the scaled static gain below this fraction of the largest are
        left out of the target calculation (:class:`export.target.SteadyStateTarget`).
    target_regularisation : float, default=0.0
        Relative Tikhonov weight of the target toward its centre on the kept directions (0:
        exact, offset-free).
    terminal : {None, "lyapunov"}, default=None
        Terminal cost ``(x_N - x_s)' A' P A (x_N - x_s)`` with ``P = A' P A + C' Wq C`` (discrete
        Lyapunov equation of the model's stable A, Wq the per-step output weight): the exact
        output-error cost of the infinite tail k > N when the input is held at the target
        ``u_s`` after the horizon (dual-mode with zero terminal control, Rawlings-Muske). Needs
        ``target="steady_state"`` and a model with spectral radius < 1.
    feedforward_error : bool, default=False
        With an input-reference preview ``u_ref`` (N, n_u) (a feed-forward, e.g. the exact static
        inverse of the reference): the model's static error along it, ``e_j = r_j - y_s(u_ref_j)``,
        is taken as the known change of the output disturbance over the horizon -- the reference
        rows become ``r_j - (e_j - e_f)``, ``e_f`` the error at the current sample filtered like
        the disturbance estimate. A learned model whose static gain is 20-40 % wrong then no
        longer mistakes the lagged, constant ``d`` for the error at the end of a moving
        reference's horizon (the cause of issue 24's circle regression: the target at row N was
        corrected by an error measured about N + 1/gain samples earlier). For a constant target
        ``e_j = e_f`` at steady state: still offset-free. Needs ``target="steady_state"`` and the
        ``"parallel"`` estimator.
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
    target_rank_tol: float = 1e-6
    target_regularisation: float = 0.0
    terminal: str | None = None
    feedforward_error: bool = False

    def __post_init__(self):
        if self.blas_threads not in (1, None):
            raise ValueError(f"ControllerConfig.blas_threads must be 1 or None, got {self.blas_threads!r}")
        if not (0 <= float(self.target_rank_tol) < 1) or not (float(self.target_regularisation) >= 0):
            raise ValueError("ControllerConfig.target_rank_tol must be in [0, 1) and target_regularisation >= 0, got "
                             f"{self.target_rank_tol!r} and {self.target_regularisation!r}")
        if self.target not in (None, "steady_state"):
            raise ValueError(f"ControllerConfig.target must be None or 'steady_state', got {self.target!r}")
        if self.terminal not in (None, "lyapunov"):
            raise ValueError(f"ControllerConfig.terminal must be None or 'lyapunov', got {self.terminal!r}")
        if self.terminal is not None and self.target is None:
            raise ValueError("ControllerConfig.terminal='lyapunov' needs target='steady_state' (the terminal cost "
                             "penalises x_N - x_s)")
        if self.feedforward_error and (self.target is None or self.estimator.model != "parallel"):
            raise ValueError("ControllerConfig.feedforward_error needs target='steady_state' and the 'parallel' estimator")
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
    disturbance : array (n_z,) or (n_y,) or None
        The disturbance estimate used.
    status : MPCStatus
    u_target : array (n_u,) or None, default=None
        The steady-state target input ``u_s`` (``target="steady_state"``), else None.
    cpu_time : float, default=0.0
        CPU time of the calling thread over the whole call (s).
    """

    u: np.ndarray
    plan: np.ndarray
    outputs: np.ndarray
    disturbance: np.ndarray | None
    status: MPCStatus
    u_target: np.ndarray | None = None
    cpu_time: float = 0.0


def _vector(value, n, name):
    a = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return a


def _scale(model, attribute, n, rows=None):
    """The model's z-score deviations (``x_scaler_`` / ``u_scaler_``) when it has them, else ones."""
    scaler = getattr(model, attribute, None)
    s = None if scaler is None else np.asarray(getattr(scaler, "scale_", None), dtype=float)
    if s is None or s.ndim != 1 or (rows is None and s.size != n):
        return np.ones(n if rows is None else len(rows))
    return s if rows is None else s[rows]


class MPController:
    """Output-tracking MPC of a fitted model in state-space form (see the module docstring).

    Parameters
    ----------
    model : CasadiForm
        Fitted model with ``n_z_``, ``casadi_step``, ``casadi_output`` and ``encode``
        (physical input units; ``casadi_output`` gives the physical state, n_x entries).
    outputs : sequence of int
        Indices of the tracked entries of the physical state ``casadi_output(z)``, n_y of them.
    u_min, u_max : float or array (n_u,)
        Input bounds, physical units, finite with u_min < u_max.
    config : ControllerConfig, optional

    Attributes
    ----------
    method : str
        The solver used ("qp", "sqp_rti" or "ipopt").
    backend : CondensedQP or SQPRTI or IpoptNLP
        The solver object (:mod:`export.backends`).
    target : SteadyStateTarget or None
        The target calculation (``target="steady_state"``).
    linearisation : {"stage", "rollout"} or None
        The SQP-RTI linearisation.
    cost : TrackingCost
        The resolved cost.
    C : array (n_y, n_z) or None
        ``C_y`` of an affine output map ``y = C_y z + e_y`` (None for a nonlinear output).
    n_x, n_z, n_u, n_y, horizon : int
    """

    def __init__(self, model, outputs, u_min, u_max, config: ControllerConfig | None = None):
        if not isinstance(model, CasadiForm):
            raise ValueError(f"MPController needs a fitted model with the CasadiForm capability (casadi_step, "
                             f"casadi_output, encode, n_z_), got {type(model).__name__}")
        self.config = cfg = config or ControllerConfig()
        self.model = model
        self.n_z, self.n_u = int(model.n_z_), int(model.n_u_)
        self._correct = getattr(model, "correct", None) if callable(getattr(model, "correct", None)) else None
        z, u = ca.MX.sym("z", self.n_z), ca.MX.sym("u", self.n_u)
        y_full = model.casadi_output(z)
        self.n_x = int(y_full.size1())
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

        affine = is_affine(model)
        method = cfg.method if cfg.method != "auto" else ("qp" if affine else "sqp_rti")
        if method == "qp" and not affine:
            raise ValueError(f"method='qp' needs an affine model, but {why_not_affine(model)}; use 'sqp_rti'")
        self.method = method
        N = self.horizon
        self._F = ca.Function("F", [z, u], [model.casadi_step(z, u)], ["z", "u"], ["z_next"])
        self._Hy = ca.Function("Hy", [z], [y_full[self.outputs.tolist()]], ["z"], ["y"])
        self.cost = TrackingCost(cfg.weights, N, _scale(model, "x_scaler_", self.n_x, self.outputs),
                                 _scale(model, "u_scaler_", self.n_u))
        self._affine = self._A_times = None
        if affine:
            A, B, c = affine_form(model)
            self._affine = (A, B, c, *affine_output(model, self.outputs))
            self._A_times = _state_product(A)
        in_z = affine or state_affine(model)  # affine in z with an affine output
        if cfg.linearisation == "stage" and method == "sqp_rti" and not in_z:
            raise ValueError("linearisation='stage' needs a model affine in the state; use 'rollout'")
        self.linearisation = None
        if method == "sqp_rti":
            self.linearisation = "stage" if in_z and cfg.linearisation != "rollout" else "rollout"
        stage = None
        if self.linearisation == "stage" or (cfg.target is not None and not affine and in_z):
            stage = StageLinearisation(model, self._F, N, cfg.linearisation_backend)
        self._output_map = None if not in_z else (self._affine[3:] if affine else affine_output(model, self.outputs))
        self.C = None if self._output_map is None else self._output_map[0]
        self.target, Pt = self._build_target(stage)
        horizon = Horizon(self._F, self._Hy, self.cost, np.tile(self.u_min, N), np.tile(self.u_max, N),
                          self.du_min, self.du_max, affine=self._affine, Pt=Pt)
        if method == "qp":
            self.backend = CondensedQP(horizon, cfg.qp)
        elif method == "sqp_rti":
            self.backend = SQPRTI(horizon, cfg.qp, stage if self.linearisation == "stage" else None, self._output_map)
        else:
            self.backend = IpoptNLP(horizon, cfg.ipopt_max_iter, constant_hessian=affine and saturation_free(model) is model)
        self.reset()

    # ------------------------------------------------------------------ builders
    def _build_target(self, stage):
        """The target calculation and the Lyapunov terminal weight (or None, None)."""
        cfg = self.config
        if cfg.target is None:
            return None, None
        if self._affine is not None:
            A, B, c, C, e = self._affine
            kw = {"B": B, "c": c}
        elif stage is not None:
            A, (C, e) = stage.A, self._output_map
            kw = {"stage": stage}
        else:
            raise ValueError("target='steady_state' needs a model affine in (z, u) or in z (with an affine output); "
                             f"this one is neither (method {self.method!r}, linearisation {self.linearisation!r})")
        wq = self.cost.wy[: self.n_y].copy()  # per-step output weight (1 / output units^2)
        u_scale = self.cost.u_scale
        target = SteadyStateTarget(A, C, e, wq, u_scale, self.u_min, self.u_max, rank_tol=cfg.target_rank_tol,
                                   regularisation=cfg.target_regularisation, qp=cfg.qp, **kw)
        if cfg.terminal is None:
            return target, None
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        if not rho < 1:
            raise ValueError(f"terminal='lyapunov' needs a stable model, but its spectral radius is {rho:.4g}")
        P = solve_discrete_lyapunov(A.T, C.T @ (wq[:, None] * C))
        Pt = A.T @ P @ A
        return target, 0.5 * (Pt + Pt.T)  # the tail k = N+1.. of the output cost

    def steady_state(self, r, d_out=None, d_state=None, u_centre=None):
        """The target calculation: ``(u_s, z_s)`` with ``y_s(u_s) + d_out = r`` at the model's
        steady state ``z_s = F(z_s, u_s) + d_state`` (:class:`export.target.SteadyStateTarget`).

        Parameters
        ----------
        r : array (n_y,)
            Output target, physical units.
        d_out : array (n_y,), optional
            Output disturbance (default 0).
        d_state : array (n_z,), optional
            State disturbance (default 0).
        u_centre : array (n_u,), optional
            The centre of the restricted search (default: the middle of the input box).

        Returns
        -------
        u_s : array (n_u,)
        z_s : array (n_z,)
        """
        if self.target is None:
            raise ValueError("steady_state needs ControllerConfig(target='steady_state')")
        return self.target.solve(_vector(r, self.n_y, "r"), d_out, d_state, u_centre)

    # ------------------------------------------------------------------ online model changes
    def set_input_map(self, B, c) -> None:
        """Give the controller a new ``B`` (n_z, n_u) and ``c`` (n_z,) of its affine model with ``A``
        unchanged (:class:`export.adaptation.AdaptiveController`): the condensed QP and the target
        are updated; the estimator state, plan and multipliers are kept. ``"qp"`` only.

        Parameters
        ----------
        B : array (n_z, n_u)
        c : array (n_z,)
        """
        if self.method != "qp":
            raise ValueError(f"set_input_map needs the condensed QP (method 'qp'), not {self.method!r}")
        A, _, _, C, e = self._affine
        self._affine = (A, np.asarray(B, float), np.asarray(c, float), C, e)
        self.backend.set_input_map(B, c)
        if self.target is not None:
            self.target.set_input_map(B, c)

    def refresh_model(self) -> None:
        """Rebuild the affine maps, target, terminal weight and QP from the model as it is now (its
        parameters changed in place); the estimator state and the last input are kept. ``"qp"`` only.
        """
        if self.method != "qp":
            raise ValueError(f"refresh_model needs the condensed QP (method 'qp'), not {self.method!r}")
        keep = (self._u_applied, self._plan, self._z_prev, self._z_hat, self._u_s, self._d, self._e_ff, self._e_ff_next)
        z, u = ca.MX.sym("z", self.n_z), ca.MX.sym("u", self.n_u)
        self._F = ca.Function("F", [z, u], [self.model.casadi_step(z, u)], ["z", "u"], ["z_next"])
        A, B, c = affine_form(self.model)
        self._affine = (A, B, c, *affine_output(self.model, self.outputs))
        self._A_times = _state_product(A)
        self.target, Pt = self._build_target(None)
        horizon = Horizon(self._F, self._Hy, self.cost, np.tile(self.u_min, self.horizon), np.tile(self.u_max, self.horizon),
                          self.du_min, self.du_max, affine=self._affine, Pt=Pt)
        self.backend = CondensedQP(horizon, self.config.qp)
        (self._u_applied, self._plan, self._z_prev, self._z_hat, self._u_s, self._d, self._e_ff,
         self._e_ff_next) = keep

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
        self._z_prev = None
        self._z_hat = None
        self._u_s = None
        self._e_ff = self._e_ff_next = None
        self.backend.reset()
        d_model = self.config.estimator.model
        self._d = None if d_model is None else np.zeros(self.n_z if d_model == "state" else self.n_y)

    @property
    def model_state(self):
        """The parallel model's state ``z_hat`` (n_z,) (``"parallel"`` estimator; None before the
        first call or with another estimator)."""
        return None if self._z_hat is None else self._z_hat.copy()

    @property
    def disturbance(self):
        """The current disturbance estimate ((n_z,), (n_y,) or None)."""
        return None if self._d is None else self._d.copy()

    def predict_next(self, z, u) -> np.ndarray:
        """The controller's model one step ahead, without the disturbance estimate.

        Parameters
        ----------
        z : array (n_z,)
            Internal state (the state x for memoryless models).
        u : array (n_u,)
            Input, physical units.

        Returns
        -------
        array (n_z,)
            Next internal state (the affine form for "qp", the CasADi step otherwise).
        """
        if self.method == "qp":
            _, B, c = self._affine[:3]
            return self._A_times(z) + B @ u + c
        return np.asarray(self._F(z, u), dtype=float).ravel()

    def _y(self, z):
        if self._affine is not None:
            return self._affine[3] @ z + self._affine[4]
        return np.asarray(self._Hy(z), dtype=float).ravel()

    def _encode(self, x):
        return np.asarray(self.model.encode(x[None]), dtype=float).reshape(self.n_z)

    def _measured_state(self, x, u_applied):
        """The model's own state estimator (``correct``: a latent model's Kalman filter) from the
        previous state estimate, the input applied since and the new measurement."""
        z = np.asarray(self._correct(self._z_prev[None], u_applied[None], x[None]), dtype=float).reshape(self.n_z)
        return z if np.all(np.isfinite(z)) else self._encode(x)

    def _update_disturbance(self, x, u_applied):
        """Update the estimate from the measured x; return the z the prediction starts from."""
        est = self.config.estimator
        if est.model == "parallel":
            if self._z_hat is None:
                self._z_hat = self._encode(x)
            else:
                pred = self.predict_next(self._z_hat, u_applied)
                L = float(est.observer_gain)
                self._z_hat = pred if L == 0 else pred + L * (self._encode(x) - pred)
                if not np.all(np.isfinite(self._z_hat)):  # a diverged model: restart it at the measurement
                    self._z_hat = self._encode(x)
            raw = x[self.outputs] - self._y(self._z_hat)
            self._d = self._d + float(est.gain) * (raw - self._d)
            return self._z_hat
        z = self._encode(x) if self._z_prev is None or self._correct is None else self._measured_state(x, u_applied)
        if est.model is not None and self._z_prev is not None:
            pred = self.predict_next(self._z_prev, u_applied)
            raw = x[self.outputs] - self._y(pred) if est.model == "output" else z - pred
            self._d = self._d + float(est.gain) * (raw - self._d)
        self._z_prev = z
        return z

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

    def _input_reference(self, u_ref):
        """u_ref as (N, n_u) rows (default: the middle of the box)."""
        N, n_u = self.horizon, self.n_u
        if u_ref is None:
            return np.tile((self.u_min + self.u_max) / 2, (N, 1))
        a = np.asarray(u_ref, dtype=float)
        if a.shape == (n_u,) or a.size == 1:
            return np.tile(_vector(a, n_u, "u_ref"), (N, 1))
        if a.shape != (N, n_u) or not np.all(np.isfinite(a)):
            raise ValueError(f"u_ref must be finite with shape ({n_u},) or ({N}, {n_u}), got {a.shape}")
        return a

    def _clip_plan(self, U, u_prev):
        """Clip (N, n_u) into the box and, step by step, the rate bounds (round-off removal)."""
        U = np.clip(U, self.u_min, self.u_max)
        if self.du_max is not None:
            steps = np.diff(np.vstack([u_prev, U]), axis=0)
            if np.all(steps >= self.du_min) and np.all(steps <= self.du_max):
                return U
            # sequential (each row's window depends on the clipped row before), from the first
            # row out of its window (the rows before it are unchanged); plain floats are faster
            # than NumPy calls on rows of n_u entries
            first = int(np.flatnonzero(((steps < self.du_min) | (steps > self.du_max)).any(axis=1))[0])
            rows = U.tolist()
            prev = [float(v) for v in (u_prev if first == 0 else U[first - 1])]
            umin, umax, dmin, dmax = (v.tolist() for v in (self.u_min, self.u_max, self.du_min, self.du_max))
            for row in rows[first:]:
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
        u_ref : array (n_u,) or (N, n_u), optional
            Input reference of the ``r`` weight (a feed-forward, per stage when (N, n_u)); with
            a target calculation it is the target's centre (its last row) and the stages are
            pulled toward ``u_ref + (u_s - u_c)``; default: the middle of the input box.

        Returns
        -------
        MPCResult
            ``u`` (n_u,), ``plan`` (N, n_u), ``outputs`` (N, n_y), the disturbance estimate, the
            :class:`MPCStatus` and the target input.
        """
        t_start, c_start = time.perf_counter(), time.thread_time()
        with single_threaded if self.config.blas_threads == 1 else contextlib.nullcontext():
            result = self._solve(x, reference, u_prev, u_ref, t_start)
        result.cpu_time = time.thread_time() - c_start
        return result

    def _solve(self, x, reference, u_prev, u_ref, t_start) -> MPCResult:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_x,) or not np.all(np.isfinite(x)):
            raise ValueError(f"expected a finite state x of shape ({self.n_x},), got {x.shape}")
        R = self._reference(reference)
        N, n_u = self.horizon, self.n_u
        u_prev = self._u_applied if u_prev is None else _vector(u_prev, n_u, "u_prev")
        Uref = self._input_reference(u_ref)
        z = self._update_disturbance(x, u_prev)  # the internal state the prediction starts from
        d_model = self.config.estimator.model
        d_state = self._d if d_model == "state" else np.zeros(self.n_z)
        d_out = self._d if d_model in ("output", "parallel") else np.zeros(self.n_y)
        u_s = z_s = None
        if self.target is not None:
            if self.config.feedforward_error and u_ref is not None:
                R = self._feedforward_reference(R, Uref)
            u_c = np.clip(Uref[-1], self.u_min, self.u_max)
            u_s, z_s = self.target.solve(R[-self.n_y:], d_out, d_state, u_c, u_start=self._u_s)
            self._u_s = u_s
            Uref = Uref + (u_s - u_c)
            # what the target cannot reach (outside the kept directions or the box) is taken out
            # of the reference, so the output cost does not wind up along it either
            R = R - np.tile(R[-self.n_y:] - (self.C @ z_s + self._output_map[1] + d_out), N)
        shifted = (np.tile(np.clip(u_prev, self.u_min, self.u_max), (N, 1)) if self._plan is None
                   else np.vstack([self._plan[1:], self._plan[-1:]]))
        step = StepData(z0=z, d_state=d_state, d_out=d_out, R=R, Uref=Uref.ravel(), u_prev=u_prev, U0=shifted, z_s=z_s)
        sol = self.backend.solve(step)
        plan = self._clip_plan(sol.plan if sol.solved else shifted, u_prev)
        outputs = self.backend.outputs(plan)
        self._plan = plan
        self._u_applied = plan[0].copy()
        status = MPCStatus(solved=sol.solved, fallback=not sol.solved, status=sol.status, iterations=sol.iterations,
                           solve_time=sol.solve_time, total_time=time.perf_counter() - t_start, method=self.method)
        return MPCResult(u=plan[0].copy(), plan=plan.copy(), outputs=outputs, disturbance=self.disturbance,
                         status=status, u_target=None if u_s is None else u_s.copy())

    def _feedforward_reference(self, R, Uref):
        """The reference rows ``r_j - (e_j - e_f)`` of ``feedforward_error`` (ControllerConfig)."""
        N, n_y = self.horizon, self.n_y
        E = R.reshape(N, n_y) - self.target.outputs(np.clip(Uref, self.u_min, self.u_max))
        gain = float(self.config.estimator.gain)
        if self._e_ff is None:  # the parallel model starts at the measurement: no error seen yet
            self._e_ff = np.zeros(n_y)
        elif self._e_ff_next is not None:  # the error at this sample (row 0 of the last call)
            self._e_ff = self._e_ff + gain * (self._e_ff_next - self._e_ff)
        self._e_ff_next = E[0].copy()
        return (R.reshape(N, n_y) - (E - self._e_ff)).ravel()

    def cost_value(self, x, reference, plan, *, u_prev=None, u_ref=None) -> float:
        """The cost J of ``plan`` (N, n_u) from the measured state ``x`` (n_x,) on the model's
        exact rollout from ``encode(x)`` (no disturbance), for comparing solvers.

        Parameters
        ----------
        x : array (n_x,)
        reference : array (N, n_y) or (n_y,)
        plan : array (N, n_u)
        u_prev : array (n_u,), optional
            Default as in :meth:`solve` (the last returned input).
        u_ref : array (n_u,) or (N, n_u), optional
            Default: the middle of the input box.

        Returns
        -------
        float
        """
        plan = np.asarray(plan, dtype=float)
        z, Y = self._encode(np.asarray(x, dtype=float)), []
        for u in plan:
            z = self.predict_next(z, u)
            Y.append(self._y(z))
        u_prev = self._u_applied if u_prev is None else _vector(u_prev, self.n_u, "u_prev")
        return self.cost.value(np.concatenate(Y), self._reference(reference), plan.ravel(),
                               self._input_reference(u_ref).ravel(), u_prev)
