"""The solvers of :class:`~export.controller.MPController`: one backend object per method.

Every backend is built once for a :class:`Horizon` (the model's maps, the cost, the bounds, the
optional terminal weight) and then, each sample, solves one :class:`StepData`:

    backend = make_backend(method, horizon, ...)       # build
    sol = backend.solve(step)                          # -> BackendSolution (plan, status)
    Y = backend.outputs(plan)                          # (N, n_y) predicted for any plan, this sample

``solve`` returns the solver's plan (N, n_u) unclipped, whether it succeeded, its message,
iterations and time; ``outputs`` evaluates this sample's prediction (the condensed map, the
linearisation, or the exact rollout for ipopt) for the plan the controller finally applies (the
clipped solution or its fallback). Estimation, target, clipping and fallback are the
controller's.

* :class:`CondensedQP` (``"qp"``): affine models ``z+ = A z + B u + c``, ``y = C_y z + e_y``;
  the horizon condensed once (H constant), one warm-started dense QP per sample.
* :class:`SQPRTI` (``"sqp_rti"``): any model; one QP about the previous plan shifted by one
  step, with the exact output sensitivity along it: the stage route for models affine in z
  (:class:`export.linearise.StageLinearisation`), else the ``jacobian`` of the ``mapaccum``
  rollout.
* :class:`IpoptNLP` (``"ipopt"``): the reference, the same cost and constraints as an NLP.

Shapes: z (n_z,) internal state; plan and U0 (N, n_u); R (N n_y,) and Uref (N n_u,) stacked
rows; outputs (N, n_y) = y_1..y_N.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .cost import TrackingCost
from .linearise import StageLinearisation
from .qp_mpc import BoxQP, QPSolverConfig, condense

__all__ = ["Horizon", "StepData", "BackendSolution", "CondensedQP", "SQPRTI", "IpoptNLP"]


@dataclass
class Horizon:
    """What every backend is built from.

    Parameters
    ----------
    F : casadi.Function
        ``(z (n_z, 1), u (n_u, 1)) -> z_next``.
    Hy : casadi.Function
        ``z -> y (n_y, 1)``, the tracked outputs ``casadi_output(z)[outputs]``.
    cost : TrackingCost
        Resolved for the horizon N.
    lbx, ubx : arrays (N n_u,)
        Stacked input bounds.
    du_min, du_max : arrays (n_u,) or None
        Rate bounds per sample (None: none).
    affine : tuple (A, B, c, C_y, e_y) or None
        The affine form (:mod:`export.affine`) when the model has one.
    Pt : array (n_z, n_z) or None
        Terminal weight of ``(z_N - z_s)``.
    """

    F: ca.Function
    Hy: ca.Function
    cost: TrackingCost
    lbx: np.ndarray
    ubx: np.ndarray
    du_min: np.ndarray | None
    du_max: np.ndarray | None
    affine: tuple | None = None
    Pt: np.ndarray | None = None

    @property
    def N(self) -> int:
        return self.cost.N

    @property
    def n_u(self) -> int:
        return self.cost.n_u

    @property
    def n_y(self) -> int:
        return self.cost.n_y

    @property
    def n_z(self) -> int:
        return int(self.F.size1_in(0))

    def rate_rows(self, u_prev):
        """(lba, uba) of the rate rows ``D U`` for this ``u_prev``, or (None, None).

        Parameters
        ----------
        u_prev : array (n_u,)
            The input applied before u_0.

        Returns
        -------
        lba, uba : arrays (N n_u,) or None
        """
        if self.du_max is None:
            return None, None
        e = self.cost.first_block(u_prev)
        return np.tile(self.du_min, self.N) + e, np.tile(self.du_max, self.N) + e


@dataclass
class StepData:
    """One sample's problem.

    Parameters
    ----------
    z0 : array (n_z,)
        The internal state the prediction starts from.
    d_state : array (n_z,)
        State disturbance added to every step (zeros when none).
    d_out : array (n_y,)
        Output disturbance added to every predicted output (zeros when none).
    R : array (N n_y,)
        Stacked reference of y_1..y_N.
    Uref : array (N n_u,)
        Stacked input reference of the ``r`` weight.
    u_prev : array (n_u,)
        The input applied before u_0.
    U0 : array (N, n_u)
        Initial guess and SQP-RTI linearisation point (the previous plan shifted by one step).
    z_s : array (n_z,) or None
        Terminal target state (with a terminal weight).
    """

    z0: np.ndarray
    d_state: np.ndarray
    d_out: np.ndarray
    R: np.ndarray
    Uref: np.ndarray
    u_prev: np.ndarray
    U0: np.ndarray
    z_s: np.ndarray | None = None


@dataclass
class BackendSolution:
    """What :meth:`solve` returns.

    Parameters
    ----------
    plan : array (N, n_u)
        The solver's inputs (unclipped; meaningless when ``solved`` is False).
    solved : bool
    status : str
        The solver's message.
    iterations : int
        -1 when not reported.
    solve_time : float
        Wall time of the solver call (s).
    """

    plan: np.ndarray
    solved: bool
    status: str
    iterations: int
    solve_time: float


class _QPBackend:
    """Shared by the QP backends: the dense QP, its warm start and the prediction ``Y = G U + f``."""

    def __init__(self, horizon: Horizon, qp: QPSolverConfig):
        self.horizon = horizon
        N, n_u = horizon.N, horizon.n_u
        self.qp = BoxQP(N * n_u, horizon.cost.D if horizon.du_max is not None else None, qp)
        self._lam_x = self._lam_a = None
        self._G = self._f = None

    def reset(self) -> None:
        """Forget the multipliers of the warm start."""
        self._lam_x = self._lam_a = None

    def _solve_qp(self, H, g, step: StepData) -> BackendSolution:
        n_u = self.horizon.n_u
        lam_x0 = None if self._lam_x is None else np.concatenate([self._lam_x[n_u:], self._lam_x[-n_u:]])
        lam_a0 = None if self._lam_a is None else np.concatenate([self._lam_a[n_u:], self._lam_a[-n_u:]])
        lba, uba = self.horizon.rate_rows(step.u_prev)
        sol = self.qp.solve(H, g, self.horizon.lbx, self.horizon.ubx, lba, uba, step.U0.ravel(), lam_x0, lam_a0)
        self._lam_x, self._lam_a = (sol.lam_x, sol.lam_a) if sol.success else (None, None)
        return BackendSolution(sol.x.reshape(self.horizon.N, n_u), sol.success, sol.status, sol.iterations, sol.time)

    def outputs(self, plan) -> np.ndarray:
        """This sample's predicted outputs (N, n_y) for ``plan`` (N, n_u).

        Parameters
        ----------
        plan : array (N, n_u)
            Inputs u_0..u_{N-1}.

        Returns
        -------
        array (N, n_y)
        """
        return (self._G @ np.asarray(plan, dtype=float).ravel() + self._f).reshape(self.horizon.N, self.horizon.n_y)


class CondensedQP(_QPBackend):
    """``"qp"``: the condensed QP of an affine model (module docstring).

    Parameters
    ----------
    horizon : Horizon
        With ``affine`` set.
    qp : QPSolverConfig
    """

    method = "qp"

    def __init__(self, horizon: Horizon, qp: QPSolverConfig):
        super().__init__(horizon, qp)
        A, B, c, C, e = horizon.affine
        N = horizon.N
        self.A, self.C, self.e = A, C, e
        # what depends on A alone, once: Phi and Psi, the blocks C A^m of Gamma and, with a
        # terminal weight, the terminal terms' A factors; a new B (online adaptation) then costs
        # products with B only
        self._Phi, _, self._Psi = condense(A, B, c, C, N)
        self._CA = np.stack([C, *self._Phi[:-C.shape[0]].reshape(N - 1, *C.shape)])  # C A^m, m = 0..N-1
        self._Pt = horizon.Pt
        if self._Pt is not None:
            powers = [np.eye(A.shape[0])]
            for _ in range(N):
                powers.append(A @ powers[-1])
            self._A_rev = np.stack(powers[N - 1::-1])  # A^(N-1-j), j = 0..N-1
            self._PtAN = self._Pt @ powers[N]
            self._PtSN = self._Pt @ np.sum(powers[:N], axis=0)
        j, k = np.meshgrid(np.arange(N), np.arange(N))
        self._toeplitz = np.where(j <= k, k - j, N)  # block (k, j) of Gamma is C A^(k-j) B, zero above
        self.set_input_map(B, c)
        mid = 0.5 * (horizon.lbx[:horizon.n_u] + horizon.ubx[:horizon.n_u])
        self.qp.warm_up(self._H, horizon.lbx, horizon.ubx, *[v for v in horizon.rate_rows(mid) if v is not None])

    def set_input_map(self, B, c) -> None:
        """Re-condense for a new ``B`` (n_z, n_u) and ``c`` (n_z,) with ``A`` unchanged (online adaptation).

        Parameters
        ----------
        B : array (n_z, n_u)
        c : array (n_z,)
        """
        N, n_u, n_y = self.horizon.N, self.horizon.n_u, self.C.shape[0]
        self.B, self.c = np.asarray(B, dtype=float), np.asarray(c, dtype=float)
        CAB = (self._CA.reshape(N * n_y, -1) @ self.B).reshape(N, n_y, n_u)
        blocks = np.concatenate([CAB, np.zeros((1, n_y, n_u))])  # C A^m B, m = 0..N-1, then the zero block
        self._G = blocks[self._toeplitz].transpose(0, 2, 1, 3).reshape(N * n_y, N * n_u)
        self._H, self._L = self.horizon.cost.hessian_terms(self._G)
        if self._Pt is not None:
            n_z = self.B.shape[0]
            # one GEMM (a stacked matmul of small matrices is several times slower)
            GzN = (self._A_rev.reshape(N * n_z, n_z) @ self.B).reshape(N, n_z, n_u).transpose(1, 0, 2).reshape(n_z, N * n_u)
            self._GzPt = 2.0 * GzN.T @ self._Pt
            HzN = self._GzPt @ GzN
            self._H = self._H + 0.5 * (HzN + HzN.T)
            self._GzPt_AN = 2.0 * GzN.T @ self._PtAN
            self._GzPt_SN = 2.0 * GzN.T @ self._PtSN

    def solve(self, step: StepData) -> BackendSolution:
        """One QP (module docstring).

        Parameters
        ----------
        step : StepData
            This sample's problem.

        Returns
        -------
        BackendSolution
        """
        N = self.horizon.N
        self._f = self._Phi @ step.z0 + self._Psi @ (self.c + step.d_state) + np.tile(self.e + step.d_out, N)
        g = self.horizon.cost.gradient(self._L, self._f, step.R, step.Uref, step.u_prev)
        if self._Pt is not None:
            g = g + self._GzPt_AN @ step.z0 + self._GzPt_SN @ (self.c + step.d_state) - self._GzPt @ step.z_s
        return self._solve_qp(self._H, g, step)


class SQPRTI(_QPBackend):
    """``"sqp_rti"``: one QP per sample about the shifted plan (module docstring).

    Parameters
    ----------
    horizon : Horizon
    qp : QPSolverConfig
    stage : StageLinearisation or None
        The stage route (a model affine in z with an affine output ``horizon.affine``-like
        ``(C_y, e_y)`` given as ``output``); None: the rollout Jacobian.
    output : tuple (C_y, e_y) or None
        The affine output map, needed with ``stage``.
    """

    method = "sqp_rti"

    def __init__(self, horizon: Horizon, qp: QPSolverConfig, stage: StageLinearisation | None = None, output=None):
        super().__init__(horizon, qp)
        self.stage = stage
        self.linearisation = "rollout" if stage is None else "stage"
        N = horizon.N
        if stage is not None:
            self.C, self.e = output
            CA, M = [], self.C.copy()
            powers = [np.eye(stage.A.shape[0])]
            for _ in range(N):
                CA.append(M)
                M = M @ stage.A
                powers.append(stage.A @ powers[-1])
            self._CA = np.vstack(CA)  # block m = C A^m, (N n_y, n_z)
            self._Apow = np.stack(powers[:N])
        else:
            z0, d = ca.MX.sym("z0", horizon.n_z), ca.MX.sym("d", horizon.n_z)
            U = ca.MX.sym("U", horizon.n_u, N)
            Y = _rollout_outputs(horizon, z0, U, d)
            self._lin = ca.Function("rti_lin", [z0, U, d], [Y, ca.jacobian(Y, ca.vec(U))], ["z0", "U", "d"], ["Y", "J"])

    def linearise(self, z0, U0, d_state, terminal: bool = False):
        """The outputs along ``U0`` (N, n_u) and their sensitivity.

        Parameters
        ----------
        z0 : array (n_z,)
        U0 : array (N, n_u)
        d_state : array (n_z,)
        terminal : bool
            Also return z_N and dz_N/dU (stage route only).

        Returns
        -------
        Y : array (N n_y,)
            Outputs y_1..y_N (no output disturbance).
        J : array (N n_y, N n_u)
            dY/dU.
        zN, JzN : array (n_z,), array (n_z, N n_u)
            Only when ``terminal``.
        """
        N, n_u, n_y = self.horizon.N, self.horizon.n_u, self.horizon.n_y
        if self.stage is None:
            Y, J = self._lin(z0, U0.T, d_state)
            return np.asarray(Y, dtype=float).ravel(), np.asarray(J, dtype=float)
        Hs, Bs = self.stage(U0)  # (N, n_z) h(u_k), (N, n_z, n_u) dh/du(u_k)
        A, zbar = self.stage.A, self.stage.x_bar
        Y, zk = np.empty(N * n_y), z0
        for k in range(N):
            zk = A @ (zk - zbar) + Hs[k] + d_state
            Y[k * n_y:(k + 1) * n_y] = self.C @ zk + self.e
        J = np.zeros((N * n_y, N * n_u))
        for j in range(N):
            J[j * n_y:, j * n_u:(j + 1) * n_u] = self._CA[: (N - j) * n_y] @ Bs[j]
        if not terminal:
            return Y, J
        JzN = np.hstack([self._Apow[N - 1 - j] @ Bs[j] for j in range(N)])
        return Y, J, zk, JzN

    def solve(self, step: StepData) -> BackendSolution:
        """Linearise along ``step.U0``, then one QP (module docstring).

        Parameters
        ----------
        step : StepData
            This sample's problem.

        Returns
        -------
        BackendSolution
        """
        N, Pt = self.horizon.N, self.horizon.Pt
        terminal = Pt is not None
        lin = self.linearise(step.z0, step.U0, step.d_state, terminal)
        Yb, G = lin[0], lin[1]
        self._G, self._f = G, Yb - G @ step.U0.ravel() + np.tile(step.d_out, N)
        H, L = self.horizon.cost.hessian_terms(G)
        g = self.horizon.cost.gradient(L, self._f, step.R, step.Uref, step.u_prev)
        if terminal:
            zN, JzN = lin[2], lin[3]
            GzPt = 2.0 * JzN.T @ Pt
            H = H + GzPt @ JzN
            H = 0.5 * (H + H.T)
            g = g + GzPt @ (zN - JzN @ step.U0.ravel() - step.z_s)
        return self._solve_qp(H, g, step)


def _rollout_outputs(horizon: Horizon, z0, U, d, final: bool = False):
    """Stacked outputs (N n_y x 1) of the rollout with state disturbance d, as MX (and z_N)."""
    N, n_z, n_u = horizon.N, horizon.n_z, horizon.n_u
    z, u, dd = ca.MX.sym("z", n_z), ca.MX.sym("u", n_u), ca.MX.sym("d", n_z)
    Fd = ca.Function("Fd", [z, u, dd], [horizon.F(z, u) + dd])
    Z = Fd.mapaccum("roll", N, [0], [0])(z0, U, ca.repmat(d, 1, N))
    Y = ca.vec(horizon.Hy.map(N)(Z))
    return (Y, Z[:, -1]) if final else Y


class IpoptNLP:
    """``"ipopt"``: the NLP of the same cost and constraints, solved by ipopt (quiet).

    Parameters
    ----------
    horizon : Horizon
    max_iter : int
    constant_hessian : bool
        The model is affine without saturation (a quadratic cost: ipopt is told so).
    """

    method = "ipopt"

    def __init__(self, horizon: Horizon, max_iter: int, constant_hessian: bool = False):
        self.horizon = h = horizon
        N, n_u, n_y, n_z = h.N, h.n_u, h.n_y, h.n_z
        Uv = ca.MX.sym("U", N * n_u)
        z0, d = ca.MX.sym("z0", n_z), ca.MX.sym("d", n_z)
        dy, R = ca.MX.sym("dy", n_y), ca.MX.sym("R", N * n_y)
        Uref, u_prev = ca.MX.sym("Uref", N * n_u), ca.MX.sym("u_prev", n_u)
        zs = ca.MX.sym("z_s", n_z)
        Y, zN = _rollout_outputs(h, z0, ca.reshape(Uv, n_u, N), d, final=True)
        Y = Y + ca.repmat(dy, N, 1)
        f = h.cost.value(Y, R, Uv, Uref, u_prev)
        if h.Pt is not None:
            f = f + ca.bilin(ca.DM(h.Pt), zN - zs, zN - zs)
        p = ca.vertcat(z0, d, dy, R, Uref, u_prev, zs)
        g = ca.mtimes(ca.DM(h.cost.D), Uv) if h.du_max is not None else ca.MX(0, 1)
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.max_iter": int(max_iter),
                "ipopt.tol": 1e-10, "ipopt.jac_c_constant": "yes", "ipopt.jac_d_constant": "yes"}
        if constant_hessian:
            opts["ipopt.hessian_constant"] = "yes"
        self.solver = ca.nlpsol("mpc_ipopt", "ipopt", {"x": Uv, "p": p, "f": f, "g": g}, opts)
        self._yfun = ca.Function("Y", [Uv, p], [Y])
        self._p = None

    def reset(self) -> None:
        """Nothing to forget (ipopt starts from the given guess)."""

    def solve(self, step: StepData) -> BackendSolution:
        """One ipopt run from ``step.U0``.

        Parameters
        ----------
        step : StepData
            This sample's problem.

        Returns
        -------
        BackendSolution
        """
        h = self.horizon
        z_s = np.zeros(h.n_z) if step.z_s is None else step.z_s
        self._p = np.concatenate([step.z0, step.d_state, step.d_out, step.R, step.Uref, step.u_prev, z_s])
        args = {"x0": step.U0.ravel(), "p": self._p, "lbx": h.lbx, "ubx": h.ubx}
        lba, uba = h.rate_rows(step.u_prev)
        if lba is not None:
            args.update(lbg=lba, ubg=uba)
        t0 = time.perf_counter()
        out = self.solver(**args)
        elapsed = time.perf_counter() - t0
        stats = self.solver.stats()
        U = np.asarray(out["x"], dtype=float).ravel()
        solved = bool(stats.get("success", False)) and bool(np.all(np.isfinite(U)))
        return BackendSolution(U.reshape(h.N, h.n_u), solved, str(stats.get("return_status", "")),
                               int(stats.get("iter_count", -1)), elapsed)

    def outputs(self, plan) -> np.ndarray:
        """The exact rollout's outputs (N, n_y) for ``plan`` (N, n_u), this sample's disturbance included.

        Parameters
        ----------
        plan : array (N, n_u)
            Inputs u_0..u_{N-1}.

        Returns
        -------
        array (N, n_y)
        """
        Y = np.asarray(self._yfun(np.asarray(plan, dtype=float).ravel(), self._p), dtype=float)
        return Y.reshape(self.horizon.N, self.horizon.n_y)
