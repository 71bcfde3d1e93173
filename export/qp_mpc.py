"""Condensed, box-constrained dense QP of the MPC horizon, solved with CasADi ``conic``.

Condensing (single shooting, states eliminated): for an affine model
``x_{k+1} = A x_k + B u_k + c + d`` and outputs ``y = C x``, the stacked outputs over the
horizon are ``Y = Phi x0 + Gamma U + Psi (c + d)`` (:func:`condense`). For a nonlinear model the
SQP real-time iteration linearises the rollout about a plan instead (``Y ~ Y(U0) + J (U - U0)``,
:mod:`export.controller`). Either way the QP in the N n_u inputs is

    min_U  1/2 U' H U + g' U   s.t.  u_min <= u_k <= u_max,
                                     du_min <= u_k - u_{k-1} <= du_max   (optional, u_{-1} = u_prev)

with the box in the solver's variable bounds and the rate limits as the banded rows ``D U``.
:class:`BoxQP` creates the ``conic`` solver once (dense active-set DAQP by default; qpOASES,
OSQP or any conic plugin by name) and warm-starts each call from a given primal/dual guess.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["QPSolverConfig", "BoxQP", "QPSolution", "condense"]


def condense(A, B, c, C, horizon):
    """Condensed output prediction ``Y = Phi x0 + Gamma U + Psi w`` of ``x+ = A x + B u + w``.

    Parameters
    ----------
    A : array (n_x, n_x)
    B : array (n_x, n_u)
    c : array (n_x,)
        Unused except for its shape check; the constant offset enters as ``w`` through Psi.
    C : array (n_y, n_x)
        Output matrix.
    horizon : int
        N >= 1.

    Returns
    -------
    Phi : array (N n_y, n_x)
        Block k (k = 1..N) is ``C A^k``.
    Gamma : array (N n_y, N n_u)
        Block (k, j) is ``C A^(k-1-j) B`` for j < k, else 0.
    Psi : array (N n_y, n_x)
        Block k is ``C (I + A + ... + A^(k-1))``.
    """
    A, B, C = (np.asarray(v, dtype=float) for v in (A, B, C))
    n_x, n_u, n_y, N = A.shape[0], B.shape[1], C.shape[0], int(horizon)
    if np.asarray(c).shape != (n_x,):
        raise ValueError(f"c must have shape ({n_x},), got {np.asarray(c).shape}")
    Phi, Psi = np.zeros((N * n_y, n_x)), np.zeros((N * n_y, n_x))
    Gamma = np.zeros((N * n_y, N * n_u))
    CAk = C.copy()  # C A^(k-1)
    S = np.zeros((n_y, n_x))  # C (I + ... + A^(k-2))
    CAB = []  # C A^j B, j = 0..N-1
    for k in range(N):
        CAB.append(CAk @ B)
        S = S + CAk
        CAk = CAk @ A
        Phi[k * n_y:(k + 1) * n_y] = CAk
        Psi[k * n_y:(k + 1) * n_y] = S
    for k in range(N):
        for j in range(k + 1):
            Gamma[k * n_y:(k + 1) * n_y, j * n_u:(j + 1) * n_u] = CAB[k - j]
    return Phi, Gamma, Psi


def _without_c_stdout(fn):
    """Call ``fn()`` with file descriptor 1 pointed at /dev/null (C-level output dropped)."""
    try:
        sys.stdout.flush()
        saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):
        return fn()
    try:
        os.dup2(devnull, 1)
        out = fn()
        ctypes.CDLL(None).fflush(None)
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
    return out


@dataclass(frozen=True)
class QPSolverConfig:
    """The ``conic`` plugin and its options.

    Parameters
    ----------
    plugin : str, default="daqp"
        A CasADi conic plugin for dense QPs: ``"daqp"`` (dense active set, the default),
        ``"qpoases"`` (active set, hot-starts its working set internally), ``"osqp"`` (ADMM,
        warm-started primal and dual), or another conic plugin.
    options : dict, default={}
        Extra plugin options (merged over the quiet defaults).

    Notes
    -----
    DAQP and the ipopt reference print nothing. qpOASES prints its licence banner when the
    first solver of the process is created (dropped where C stdout can be redirected) and OSQP
    may print "Polishing not needed" lines despite ``verbose=False``.
    """

    plugin: str = "daqp"
    options: dict = field(default_factory=dict)

    def solver_options(self) -> dict:
        """The options passed to ``casadi.conic``: quiet, no exception on failure."""
        opts = {"error_on_fail": False, "print_time": False}
        if self.plugin == "qpoases":
            opts.update({"printLevel": "none", "sparse": False})
        elif self.plugin == "osqp":
            opts.update({"warm_start_primal": True, "warm_start_dual": True,
                         "osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True, "max_iter": 20000}})
        opts.update(self.options)
        return opts


@dataclass
class QPSolution:
    """One QP solve.

    Parameters
    ----------
    x : array (n,)
        Primal solution (meaningless when ``success`` is False).
    lam_x : array (n,)
        Multipliers of the variable bounds.
    lam_a : array (m,)
        Multipliers of the rows ``a x``.
    success : bool
        The solver reported success and the solution is finite.
    status : str
        The plugin's return status.
    iterations : int
        Iterations reported by the plugin (-1 when it reports none).
    time : float
        Wall time of the solver call (s).
    """

    x: np.ndarray
    lam_x: np.ndarray
    lam_a: np.ndarray
    success: bool
    status: str
    iterations: int
    time: float


class BoxQP:
    """``min 1/2 x'Hx + g'x  s.t. lbx <= x <= ubx, lba <= a x <= uba`` with a dense H,
    a fixed constraint matrix ``a`` and one ``conic`` solver created once.

    Parameters
    ----------
    n : int
        Number of variables.
    a : array (m, n) or None
        Constant constraint rows (m may be 0).
    config : QPSolverConfig
    """

    def __init__(self, n: int, a=None, config: QPSolverConfig | None = None):
        self.config = config or QPSolverConfig()
        self.n = int(n)
        self.a = np.zeros((0, self.n)) if a is None else np.asarray(a, dtype=float)
        hs = ca.Sparsity.dense(self.n, self.n)
        as_ = ca.DM(self.a).sparsity() if self.a.shape[0] else ca.Sparsity(0, self.n)
        self._a = ca.DM(self.a) if self.a.shape[0] else ca.DM(0, self.n)
        self._cache = {}
        make = lambda: ca.conic("mpc_qp", self.config.plugin, {"h": hs, "a": as_}, self.config.solver_options())  # noqa: E731
        # qpOASES prints its licence banner to C stdout when created, whatever printLevel says
        self.solver = _without_c_stdout(make) if self.config.plugin == "qpoases" else make()

    def warm_up(self, H, lbx, ubx, lba=None, uba=None) -> None:
        """Solve one QP with H and zero gradient so that the solver's one-off set-up (memory,
        factorisation workspaces) happens at build time, not in the first control call.

        Parameters
        ----------
        H : array (n, n)
        lbx, ubx : arrays (n,)
        lba, uba : arrays (m,), optional
        """
        self.solve(H, np.zeros(self.n), lbx, ubx, lba, uba)

    def _dm(self, array):
        """``casadi.DM`` of an array, cached by identity for arrays passed again unchanged (the
        constant H of an affine model, the input box): converting a dense 60 x 60 matrix costs
        more than the QP solve itself. Callers must not modify a cached array in place."""
        key = id(array)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is array:
            return hit[1]
        dm = ca.DM(array)
        if len(self._cache) > 8:
            self._cache.clear()
        self._cache[key] = (array, dm)
        return dm

    def solve(self, H, g, lbx, ubx, lba=None, uba=None, x0=None, lam_x0=None, lam_a0=None, a=None) -> QPSolution:
        """Solve once, warm-started from ``x0``, ``lam_x0``, ``lam_a0`` when given.

        Parameters
        ----------
        H : array (n, n)
        g, lbx, ubx : arrays (n,)
        lba, uba : arrays (m,), optional
        x0, lam_x0 : arrays (n,), optional
        lam_a0 : array (m,), optional
        a : array (m, n), optional
            Constraint rows for this call (default: the constructor's), within the
            constructor's sparsity (build with a dense ``a`` to change any entry).

        Returns
        -------
        QPSolution
        """
        m = self.a.shape[0]
        args = {"h": self._dm(H), "g": g, "a": self._a if a is None else ca.DM(a), "lbx": self._dm(lbx), "ubx": self._dm(ubx)}
        if m:
            args["lba"], args["uba"] = lba, uba
        if x0 is not None:
            args["x0"] = x0
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        if lam_a0 is not None and m:
            args["lam_a0"] = lam_a0
        t0 = time.perf_counter()
        out = self.solver.call(args)
        elapsed = time.perf_counter() - t0
        stats = self.solver.stats()
        x = np.asarray(out["x"], dtype=float).ravel()
        success = bool(stats.get("success", False)) and bool(np.all(np.isfinite(x)))
        return QPSolution(x=x, lam_x=np.asarray(out["lam_x"], dtype=float).ravel(),
                          lam_a=np.asarray(out["lam_a"], dtype=float).ravel(), success=success,
                          status=f"{stats.get('unified_return_status', '')} ({stats.get('return_status', '')})",
                          iterations=int(stats.get("iter_count", -1)), time=elapsed)
