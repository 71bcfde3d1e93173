"""The offset-free target calculation of :class:`~export.controller.MPController`, built so it
cannot wind up.

At a steady state of the model ``z_s = A z_s + B u_s + c + d_state`` (or, for a model affine in
z only, ``z_s = A (z_s - z_bar) + h(u_s) + d_state``) the outputs are
``y_s(u) = C_y z_s + e_y``. The target is the input ``u_s`` whose steady output plus the output
disturbance estimate is the reference, ``y_s(u_s) + d_out = r``, found as follows:

1. **Only the directions the static gain has.** ``G = dy_s/du`` (n_y, n_u) is scaled by the cost
   (``W^1/2 G S_u``, W the per-step output weight, S_u the input scale) and split by its SVD;
   singular directions below ``rank_tol`` times the largest are dropped. A learned model's
   spurious direction (the arm models' common-mode tendon pull, whose true gain is ~20x smaller)
   then never moves the target, however the disturbance estimate drifts.
2. **About a fixed centre.** ``u_s = u_c + S_u V_k alpha``, ``u_c`` the input reference (the
   middle of the box, or a feed-forward such as the reference's static inverse), never the
   previous target: nothing integrates along a weak direction.
3. **Within the input box.** The bounded least squares in ``alpha`` is solved exactly (a k-variable
   QP, DAQP) whenever the unconstrained solution leaves the box.

With ``regularisation = 0`` (the default) the kept directions are solved exactly, so whenever
``r - d_out`` is reachable in them the loop is offset-free (tested on a linear plant with a
constant input bias, with and without a feed-forward centre). Gauss-Newton from the centre for
models affine in z only (three steps per call, from the previous target).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from .qp_mpc import BoxQP, QPSolverConfig

__all__ = ["SteadyStateTarget"]


class SteadyStateTarget:
    """Steady-state target ``(u_s, z_s)`` restricted to the static gain's directions (module docstring).

    Parameters
    ----------
    A : array (n_z, n_z)
        State matrix (spectral radius need not be < 1, but ``I - A`` must be invertible).
    C, e : array (n_y, n_z), array (n_y,)
        Affine output ``y = C z + e``.
    output_weight : array (n_y,)
        Per-step output weight W (1 / output units^2).
    u_scale : array (n_u,)
        Input scale S_u (input units).
    u_min, u_max : arrays (n_u,)
        Input bounds.
    B, c : array (n_z, n_u), array (n_z,), optional
        For an affine model.
    stage : StageLinearisation, optional
        For a model affine in z only (``h``, ``dh/du``, ``x_bar``).
    rank_tol : float, default=1e-6
        Relative singular-value threshold of the scaled static gain.
    regularisation : float, default=0.0
        Relative Tikhonov weight toward the centre on the kept directions (0: exact).
    qp : QPSolverConfig, optional

    Attributes
    ----------
    gain : array (n_y, n_u) or None
        The static gain ``C (I - A)^-1 B`` of an affine model.
    singular_values : array (min(n_y, n_u),)
        Of the scaled gain at the last call (affine: constant).
    rank : int
        Directions kept at the last call.
    """

    def __init__(self, A, C, e, output_weight, u_scale, u_min, u_max, *, B=None, c=None, stage=None,
                 rank_tol: float = 1e-6, regularisation: float = 0.0, qp: QPSolverConfig | None = None):
        if (B is None) == (stage is None):
            raise ValueError("SteadyStateTarget needs either (B, c) of an affine model or a stage linearisation")
        self.A, self.C, self.e = np.asarray(A, float), np.asarray(C, float), np.asarray(e, float)
        self.w_half = np.sqrt(np.asarray(output_weight, dtype=float))
        self.s_u = np.asarray(u_scale, dtype=float)
        self.u_min, self.u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        self.rank_tol, self.regularisation = float(rank_tol), float(regularisation)
        self.stage = stage
        self._lu = lu_factor(np.eye(self.A.shape[0]) - self.A)
        self.M = lu_solve(self._lu, self.C.T, trans=1).T  # C (I - A)^-1, (n_y, n_z)
        self.gain = None
        if B is not None:
            self.set_input_map(B, c)
        self._qp_config = qp or QPSolverConfig()
        self._qps = {}
        self.singular_values, self.rank = None, 0

    def set_input_map(self, B, c) -> None:
        """A new ``B`` (n_z, n_u) and ``c`` (n_z,) of an affine model, ``A`` unchanged (online adaptation).

        Parameters
        ----------
        B : array (n_z, n_u)
        c : array (n_z,)
        """
        self.B, self.c = np.asarray(B, float), np.asarray(c, float)
        self.gain = self.M @ self.B
        self._zB, self._zc = lu_solve(self._lu, self.B), lu_solve(self._lu, self.c)

    def state(self, u, d_state=None) -> np.ndarray:
        """The model's steady state under ``u``.

        Parameters
        ----------
        u : array (n_u,)
            Input, physical units.
        d_state : array (n_z,), optional
            State disturbance added to every step.

        Returns
        -------
        array (n_z,)
        """
        d = 0.0 if d_state is None else lu_solve(self._lu, d_state)
        if self.stage is None:
            return self._zB @ u + self._zc + d
        h, _ = self.stage(np.asarray(u, float)[None])
        return lu_solve(self._lu, h[0] - self.A @ self.stage.x_bar) + d

    def outputs(self, U) -> np.ndarray:
        """The model's steady outputs ``y_s(u)`` (no disturbance) at the rows of ``U``.

        Parameters
        ----------
        U : array (m, n_u)
            Inputs, physical units.

        Returns
        -------
        array (m, n_y)
        """
        U = np.atleast_2d(np.asarray(U, dtype=float))
        if self.stage is None:
            return U @ self.gain.T + (self.C @ self._zc + self.e)[None]
        h, _ = self.stage(U)
        Z = lu_solve(self._lu, (h - (self.A @ self.stage.x_bar)[None]).T)
        return (self.C @ Z).T + self.e[None]

    def disturbance_map(self, u=None) -> np.ndarray:
        """``K = -du_s / dd_out`` (n_u, n_y) of the restricted, unconstrained target (box inactive).

        Parameters
        ----------
        u : array (n_u,), optional
            Linearisation point of a model affine in z only (default: the middle of the box).

        Returns
        -------
        array (n_u, n_y)
        """
        u = (self.u_min + self.u_max) / 2 if u is None else np.asarray(u, float)
        _, G = self._linear(u, np.zeros(self.A.shape[0]))
        Gs = (self.w_half[:, None] * G) * self.s_u[None, :]
        _, sv, Vt = np.linalg.svd(Gs, full_matrices=False)
        k = int(np.sum(sv > self.rank_tol * sv[0])) if sv.size and sv[0] > 0 else 0
        if k == 0:
            return np.zeros((self.s_u.size, self.w_half.size))
        T = self.s_u[:, None] * Vt[:k].T
        Mk = self.w_half[:, None] * (G @ T)
        H = Mk.T @ Mk + self.regularisation * sv[0] ** 2 * np.eye(k)
        return T @ np.linalg.solve(H, Mk.T * self.w_half[None, :])

    def _linear(self, u, d_state):
        """(y_s(u), G(u)) of the steady outputs at u."""
        if self.stage is None:
            return self.C @ self.state(u, d_state) + self.e, self.gain
        h, dh = self.stage(np.asarray(u, float)[None])
        z = lu_solve(self._lu, h[0] - self.A @ self.stage.x_bar + d_state)
        return self.C @ z + self.e, self.M @ dh[0]

    def _restricted(self, y_lin, G, u_lin, u_c, r):
        """argmin over u = u_c + T alpha in the box of ||W^1/2 (y_lin + G (u - u_lin) - r)||^2 + mu ||alpha||^2."""
        Gs = (self.w_half[:, None] * G) * self.s_u[None, :]
        _, sv, Vt = np.linalg.svd(Gs, full_matrices=False)
        self.singular_values = sv
        k = int(np.sum(sv > self.rank_tol * sv[0])) if sv.size and sv[0] > 0 else 0
        self.rank = k
        if k == 0:
            return u_c.copy()
        T = self.s_u[:, None] * Vt[:k].T  # (n_u, k): kept input directions, physical units
        Mk = self.w_half[:, None] * (G @ T)  # (n_y, k)
        e = self.w_half * (r - y_lin - G @ (u_c - u_lin))
        mu = self.regularisation * sv[0] ** 2
        H = Mk.T @ Mk + mu * np.eye(k)
        alpha = np.linalg.solve(H, Mk.T @ e)
        u = u_c + T @ alpha
        span = self.u_max - self.u_min
        if np.all(u >= self.u_min - 1e-12 * span) and np.all(u <= self.u_max + 1e-12 * span):
            return np.clip(u, self.u_min, self.u_max)
        qp = self._qps.get(k)
        if qp is None:
            qp = self._qps[k] = BoxQP(k, np.ones((self.s_u.size, k)), self._qp_config)
        sol = qp.solve(2.0 * H, -2.0 * Mk.T @ e, np.full(k, -np.inf), np.full(k, np.inf),
                       self.u_min - u_c, self.u_max - u_c, a=T)
        if not sol.success:  # keep the box-clipped unconstrained target
            return np.clip(u, self.u_min, self.u_max)
        return np.clip(u_c + T @ sol.x, self.u_min, self.u_max)

    def solve(self, r, d_out=None, d_state=None, u_centre=None, iterations: int = 3, u_start=None):
        """The target ``(u_s, z_s)``.

        Parameters
        ----------
        r : array (n_y,)
            Output reference, physical units.
        d_out : array (n_y,), optional
            Output disturbance estimate (default 0).
        d_state : array (n_z,), optional
            State disturbance estimate (default 0).
        u_centre : array (n_u,), optional
            Centre u_c (default the middle of the box); clipped into the box.
        iterations : int, default=3
            Gauss-Newton steps of a model affine in z only.
        u_start : array (n_u,), optional
            First linearisation point of those steps (default the centre; the controller passes
            the previous target, so the iterations accumulate over the calls). The search stays
            about the centre.

        Returns
        -------
        u_s : array (n_u,)
        z_s : array (n_z,)
        """
        n_z = self.A.shape[0]
        r = np.asarray(r, float) - (0.0 if d_out is None else np.asarray(d_out, float))
        d_state = np.zeros(n_z) if d_state is None else np.asarray(d_state, float)
        u_c = (self.u_min + self.u_max) / 2 if u_centre is None else np.clip(np.asarray(u_centre, float),
                                                                               self.u_min, self.u_max)
        u = u_c.copy() if u_start is None or self.stage is None else np.clip(np.asarray(u_start, float), self.u_min,
                                                                              self.u_max)
        for _ in range(1 if self.stage is None else int(iterations)):
            y_lin, G = self._linear(u, d_state)
            u = self._restricted(y_lin, G, u, u_c, r)
        return u, self.state(u, d_state)
