"""The tracking cost shared by every MPC solver of :mod:`export` (QP, SQP-RTI, ipopt).

Over a horizon of N steps, with stacked predicted outputs ``Y = [y_1; ...; y_N]``, reference
``R = [r_1; ...; r_N]`` and inputs ``U = [u_0; ...; u_{N-1}]``, the cost is

    J = sum_k  q_k  * || (y_k - r_k) / y_scale ||^2          k = 1..N, q_N = q + q_terminal
      + sum_k  r    * || (u_k - u_ref) / u_scale ||^2          k = 0..N-1
      + sum_k  s    * || (u_k - u_{k-1}) / u_scale ||^2        k = 0..N-1, u_{-1} = u_prev

i.e. ``J = (Y-R)' Wy (Y-R) + (U-Uref)' Wu (U-Uref) + (D U - e u_prev)' Ws (D U - e u_prev)``
with diagonal weights and D the first-difference matrix. The scales make the weights
dimensionless: by default ``y_scale`` and ``u_scale`` are the predictor's z-score standard
deviations (errors in "training standard deviations").
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["TrackingWeights", "TrackingCost"]


def _nonneg(name, value, size=None):
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"TrackingWeights.{name} must be finite and >= 0, got {value!r}")
    return a


@dataclass(frozen=True)
class TrackingWeights:
    """Weights of the tracking cost (see the module docstring), in scaled units.

    Parameters
    ----------
    q : float or array (n_y,), default=1.0
        Weight of the scaled output error ``(y - r) / y_scale`` at every step.
    r : float or array (n_u,), default=0.0
        Weight of the scaled input deviation ``(u - u_ref) / u_scale``. Keep 0 for offset-free
        tracking unless ``u_ref`` is the steady-state input.
    s : float or array (n_u,), default=1e-2
        Weight of the scaled input increments ``(u_k - u_{k-1}) / u_scale``.
    q_terminal : float or array (n_y,), default=0.0
        Extra weight of the last output error (terminal cost).
    y_scale : array (n_y,) or None, default=None
        Output scale, physical output units; None: the predictor's state standard deviations
        at the tracked outputs (``x_scaler_.scale_[outputs]``).
    u_scale : array (n_u,) or None, default=None
        Input scale, physical input units; None: ``u_scaler_.scale_``.
    """

    q: float | tuple = 1.0
    r: float | tuple = 0.0
    s: float | tuple = 1e-2
    q_terminal: float | tuple = 0.0
    y_scale: tuple | None = None
    u_scale: tuple | None = None

    def __post_init__(self):
        for name in ("q", "r", "s", "q_terminal"):
            _nonneg(name, getattr(self, name))
        for name in ("y_scale", "u_scale"):
            value = getattr(self, name)
            if value is not None and (np.any(~np.isfinite(np.asarray(value, float))) or np.any(np.asarray(value, float) <= 0)):
                raise ValueError(f"TrackingWeights.{name} must be finite and > 0, got {value!r}")
        if np.all(np.asarray(self.r, float) == 0) and np.all(np.asarray(self.s, float) == 0):
            raise ValueError("TrackingWeights: r or s must be > 0 (otherwise the QP Hessian can be singular)")


class TrackingCost:
    """:class:`TrackingWeights` resolved for a horizon: diagonal weight vectors and D.

    Parameters
    ----------
    weights : TrackingWeights
    horizon : int
        N.
    y_scale : array (n_y,)
        Output scale (physical output units), used when ``weights.y_scale`` is None.
    u_scale : array (n_u,)
        Input scale (physical input units), used when ``weights.u_scale`` is None.

    Attributes
    ----------
    wy : array (N n_y,)
        Diagonal of Wy (1 / output units^2).
    wu, ws : arrays (N n_u,)
        Diagonals of Wu and Ws (1 / input units^2).
    y_scale : array (n_y,)
        The output scale used (physical output units).
    u_scale : array (n_u,)
        The input scale used (physical input units).
    D : array (N n_u, N n_u)
        First-difference matrix: ``(D U)_k = u_k - u_{k-1}`` (with u_{-1} = 0).
    """

    def __init__(self, weights: TrackingWeights, horizon: int, y_scale, u_scale):
        N = int(horizon)
        # the predictor's deviations fix the sizes; a scalar weight scale applies to every entry
        ys = np.broadcast_to(np.asarray(y_scale if weights.y_scale is None else weights.y_scale, dtype=float),
                             np.shape(y_scale)).ravel()
        us = np.broadcast_to(np.asarray(u_scale if weights.u_scale is None else weights.u_scale, dtype=float),
                             np.shape(u_scale)).ravel()
        n_y, n_u = ys.size, us.size
        q = np.broadcast_to(np.asarray(weights.q, float), (n_y,)) / ys**2
        qt = np.broadcast_to(np.asarray(weights.q_terminal, float), (n_y,)) / ys**2
        wy = np.tile(q, N)
        wy[-n_y:] += qt
        self.N, self.n_y, self.n_u = N, n_y, n_u
        self.wy = wy
        self.wu = np.tile(np.broadcast_to(np.asarray(weights.r, float), (n_u,)) / us**2, N)
        self.ws = np.tile(np.broadcast_to(np.asarray(weights.s, float), (n_u,)) / us**2, N)
        self.y_scale, self.u_scale = ys, us
        self.D = np.eye(N * n_u) - np.eye(N * n_u, k=-n_u)

    def first_block(self, u_prev) -> np.ndarray:
        """``e u_prev``: u_prev in the first n_u entries, zeros elsewhere.

        Parameters
        ----------
        u_prev : array (n_u,)
            The input applied before u_0, physical units.

        Returns
        -------
        array (N n_u,)
        """
        e = np.zeros(self.N * self.n_u)
        e[: self.n_u] = u_prev
        return e

    def hessian_terms(self, G) -> tuple[np.ndarray, np.ndarray]:
        """(H, L) with ``H = 2 (G' Wy G + Wu + D' Ws D)`` and ``L = 2 G' Wy``.

        Parameters
        ----------
        G : array (N n_y, N n_u)
            Output sensitivity dY/dU.

        Returns
        -------
        H : array (N n_u, N n_u)
        L : array (N n_u, N n_y)
        """
        L = 2.0 * G.T * self.wy
        H = L @ G + 2.0 * (np.diag(self.wu) + self.D.T @ (self.ws[:, None] * self.D))
        return 0.5 * (H + H.T), L

    def gradient(self, L, f, R, Uref, u_prev) -> np.ndarray:
        """QP gradient ``g = L (f - R) - 2 Wu Uref - 2 D' Ws e u_prev`` for ``Y = G U + f``.

        Parameters
        ----------
        L : array (N n_u, N n_y)
            ``2 G' Wy`` from :meth:`hessian_terms`.
        f : array (N n_y,)
            Output prediction at U = 0 (the affine part of Y), physical units.
        R : array (N n_y,)
            Stacked reference, physical units.
        Uref : array (N n_u,)
            Stacked input reference, physical units.
        u_prev : array (n_u,)
            The input applied before u_0.

        Returns
        -------
        array (N n_u,)
        """
        return L @ (f - R) - 2.0 * self.wu * Uref - 2.0 * self.D.T @ (self.ws * self.first_block(u_prev))

    def value(self, Y, R, U, Uref, u_prev):
        """J for stacked vectors (numpy arrays or CasADi column expressions).

        Parameters
        ----------
        Y, R : (N n_y,)
            Predicted outputs and reference, physical units.
        U, Uref : (N n_u,)
            Inputs and input reference, physical units.
        u_prev : (n_u,)
            The input applied before u_0.

        Returns
        -------
        float or CasADi scalar
        """
        if isinstance(Y, (ca.MX, ca.SX, ca.DM)) or isinstance(U, (ca.MX, ca.SX, ca.DM)):
            e, v = Y - R, U - Uref
            du = ca.mtimes(ca.DM(self.D), U) - ca.vertcat(u_prev, ca.DM.zeros((self.N - 1) * self.n_u))
            return ca.dot(e, ca.DM(self.wy) * e) + ca.dot(v, ca.DM(self.wu) * v) + ca.dot(du, ca.DM(self.ws) * du)
        e, v = np.asarray(Y) - R, np.asarray(U) - Uref
        du = self.D @ U - self.first_block(u_prev)
        return float(e @ (self.wy * e) + v @ (self.wu * v) + du @ (self.ws * du))
