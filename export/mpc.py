"""Output-tracking MPC on an exported predictor (single shooting with CasADi Opti).

Over a horizon of N steps the controller minimises

    sum_k ||C x_{k+1} - y_ref||_Q^2 + ||u_k - u_ref||_R^2 + ||u_k - u_{k-1}||_S^2

subject to ``u_min <= u_k <= u_max``, where ``x_{k+1}`` is the predictor's rollout from the
measured state (``x`` is eliminated: single shooting on the ``mapaccum`` unroll) and ``C`` selects
the tracked outputs (e.g. the tip position of the arm). The problem is built once and turned
into a CasADi Function (``Opti.to_function``), so each call is one solver run warm-started from
the previous solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .casadi_export import rollout_function

__all__ = ["MPCConfig", "TrackingMPC"]


@dataclass(frozen=True)
class MPCConfig:
    """Weights, horizon and solver of :class:`TrackingMPC`.

    Parameters
    ----------
    horizon : int
        Prediction steps N (>= 1).
    q : float
        Weight of the output error (per output, in the outputs' units squared).
    r : float
        Weight of ``u - u_ref``.
    s : float
        Weight of the input increments.
    solver : str
        A CasADi ``nlpsol`` plugin (``"ipopt"`` ships with the wheel; ``"sqpmethod"`` runs
        quietly with qrqp).
    max_iter : int
        Solver iteration limit.
    """

    horizon: int = 15
    q: float = 1.0
    r: float = 1e-4
    s: float = 1e-3
    solver: str = "ipopt"
    max_iter: int = 100

    def __post_init__(self):
        if int(self.horizon) < 1:
            raise ValueError(f"MPCConfig.horizon must be >= 1, got {self.horizon!r}")
        for name in ("q", "r", "s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"MPCConfig.{name} must be a finite number >= 0, got {value!r}")


class TrackingMPC:
    """Track outputs ``y = x[outputs]`` of a fitted predictor.

    Parameters
    ----------
    predictor : fitted predictor
    outputs : sequence of int
        Indices of the tracked state entries (e.g. ``layout.field_index("p", -1)`` for the tip).
    u_min, u_max : array (n_u,)
        Input bounds (physical units).
    config : MPCConfig
    """

    def __init__(self, predictor, outputs, u_min, u_max, config: MPCConfig | None = None):
        self.config = config or MPCConfig()
        self.outputs = np.asarray(outputs, dtype=int).ravel()
        n_x, n_u = predictor.n_x_, predictor.n_u_
        if self.outputs.size == 0 or self.outputs.min() < 0 or self.outputs.max() >= n_x:
            raise ValueError(f"outputs must be state indices in [0, {n_x}), got {self.outputs.tolist()}")
        self.u_min = np.broadcast_to(np.asarray(u_min, dtype=float), (n_u,)).copy()
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (n_u,)).copy()
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max)) and np.all(self.u_min < self.u_max)):
            raise ValueError(f"need finite input bounds with u_min < u_max, got {self.u_min} and {self.u_max}")
        self.n_x, self.n_u = n_x, n_u
        self._function = self._build(predictor)
        self._U = np.tile(((self.u_min + self.u_max) / 2)[:, None], (1, self.config.horizon))
        self._u_applied = (self.u_min + self.u_max) / 2

    def _build(self, predictor) -> ca.Function:
        cfg = self.config
        N, n_y = int(cfg.horizon), self.outputs.size
        roll = rollout_function(predictor, N)
        opti = ca.Opti()
        U = opti.variable(self.n_u, N)
        x0 = opti.parameter(self.n_x)
        y_ref = opti.parameter(n_y)
        u_ref = opti.parameter(self.n_u)
        u_prev = opti.parameter(self.n_u)
        X = roll(x0, U)
        C = np.zeros((n_y, self.n_x))
        C[np.arange(n_y), self.outputs] = 1.0
        E = ca.mtimes(ca.DM(C), X) - ca.repmat(y_ref, 1, N)
        dU = ca.horzcat(U[:, 0] - u_prev, U[:, 1:] - U[:, :-1]) if N > 1 else U[:, 0] - u_prev
        cost = cfg.q * ca.sumsqr(E) + cfg.r * ca.sumsqr(U - ca.repmat(u_ref, 1, N)) + cfg.s * ca.sumsqr(dU)
        opti.minimize(cost)
        opti.subject_to(opti.bounded(ca.repmat(ca.DM(self.u_min), 1, N), U, ca.repmat(ca.DM(self.u_max), 1, N)))
        opts = {"print_time": False}
        if cfg.solver == "ipopt":
            opts.update({"ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": int(cfg.max_iter)})
        elif cfg.solver == "sqpmethod":  # quiet: no iteration table, header or QP output
            opts.update({"print_header": False, "print_iteration": False, "print_status": False,
                         "max_iter": int(cfg.max_iter), "qpsol": "qrqp",
                         "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                                           "error_on_fail": False}, "error_on_fail": False})
        opti.solver(cfg.solver, opts)
        return opti.to_function("mpc", [x0, y_ref, u_ref, u_prev, U], [U], ["x0", "y_ref", "u_ref", "u_prev", "U_init"],
                                ["U"])

    def solve(self, x0, y_ref, u_ref=None, u_prev=None) -> np.ndarray:
        """Optimal input sequence (N, n_u) from the measured state ``x0`` (n_x,); the first row
        is the input to apply. Warm-starts from the previous solution, shifted by one step.

        Parameters
        ----------
        x0 : array (n_x,)
            Measured state, physical units.
        y_ref : array (n_y,)
            Reference of the tracked outputs ``x[outputs]``, physical units.
        u_ref : array (n_u,), optional
            Input reference of the ``r`` term; defaults to the middle of the input box.
        u_prev : array (n_u,), optional
            Input applied last, for the increment penalty; defaults to the input returned by the
            previous call (the middle of the input box before the first call).

        Returns
        -------
        array (N, n_u)
            Optimal inputs over the horizon, physical units, clipped into ``[u_min, u_max]``
            (ipopt's interior-point round-off removed).

        See Also
        --------
        export.MPController : the real-time controller (condensed QP / SQP-RTI, status,
            fallback, rate bounds, preview, offset-free tracking).
        """
        x0 = np.asarray(x0, dtype=float).ravel()
        y_ref = np.asarray(y_ref, dtype=float).ravel()
        if x0.shape != (self.n_x,) or y_ref.shape != (self.outputs.size,):
            raise ValueError(f"expected x0 ({self.n_x},) and y_ref ({self.outputs.size},), got {x0.shape}, {y_ref.shape}")
        if not (np.isfinite(x0).all() and np.isfinite(y_ref).all()):
            raise ValueError("x0 and y_ref must be finite")
        mid = (self.u_min + self.u_max) / 2
        u_ref = mid if u_ref is None else np.asarray(u_ref, dtype=float).ravel()
        u_prev = self._u_applied if u_prev is None else np.asarray(u_prev, dtype=float).ravel()
        U = np.clip(np.asarray(self._function(x0, y_ref, u_ref, u_prev, self._U)), self.u_min[:, None], self.u_max[:, None])
        self._U = np.hstack([U[:, 1:], U[:, -1:]])
        self._u_applied = U[:, 0].copy()
        return U.T
