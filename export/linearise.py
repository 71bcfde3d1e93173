"""Stage linearisations of a predictor for the SQP real-time iteration.

The SQP-RTI controller needs, each sample, the predicted outputs ``Y(U0)`` along a plan and
their exact sensitivity ``J = dY/dU``. Two routes:

* **rollout** (any predictor): ``jacobian`` of the exported ``mapaccum`` rollout
  (:meth:`export.MPController` builds it); general, but CasADi's AD through N dense steps is
  slow for 144 states (hundreds of ms for a NEURAL HYBRID).
* **stage** (predictors affine in the state, :func:`state_affine`): ``F(x, u) = A (x - x_bar) + h(u)``
  with a constant A (the exported Function's exact state Jacobian), so only ``h(u_k)`` and
  ``dh/du(u_k)`` at the N stages are needed; the outputs' sensitivity is then assembled as
  ``J[k, j] = C A^(k-j) dh/du(u_j)``. :class:`StageLinearisation` evaluates h and dh/du

  - with NumPy/BLAS when the anchor's input Jacobian has a closed form (EQUILIBRIUM PRIOR with a
    linear lift: constant; NEURAL PRIOR: the ReLU network's exact Jacobian), equal to CasADi's
    AD of the exported Function to round-off (tested);
  - otherwise with CasADi AD of the exported Function, mapped over the N stages on threads.
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np

from anchortools.core.capabilities import CasadiForm
from anchortools.models.anchors import EquilibriumPrior, NeuralPrior

from .affine import _symbols, constant_jacobian

__all__ = ["StageLinearisation", "state_affine"]


def state_affine(model) -> bool:
    """True when ``model``'s step is affine in its internal state z with a constant Jacobian
    (any dependence on u allowed) and its output is affine in z.

    Checked on the CasADi expressions (:func:`export.affine.constant_jacobian`), not on the
    class: it holds for an anchor that does not see the state (equilibrium or neural prior, or
    none) with a linear residual lift and no state or residual saturation (input saturation
    acts on u only), and for any affine model.

    Parameters
    ----------
    model : CasadiForm
        Fitted.

    Returns
    -------
    bool
    """
    if not isinstance(model, CasadiForm):
        return False
    z, u, z_next, y = _symbols(model)
    return constant_jacobian(z_next, z, ca.vertcat(z, u)) and constant_jacobian(y, z, z)


class StageLinearisation:
    """``h(u_k)`` and ``dh/du(u_k)`` at the N stages of a state-affine predictor.

    Parameters
    ----------
    model : CasadiForm
        Fitted, with ``state_affine(model)`` True.
    F : casadi.Function
        The one-step map ``F(z, u) -> z_next`` (the model's ``casadi_step``).
    horizon : int
        N.
    backend : {"auto", "numpy", "casadi"}, default="auto"
        "numpy" needs a closed-form anchor Jacobian (see the module docstring); "auto" uses it
        when available.

    Attributes
    ----------
    A : array (n_z, n_z)
        The constant state Jacobian dF/dz.
    x_bar : array (n_z,)
        The expansion point (the training state mean of an anchored predictor, else zero).
    backend : str
        "numpy" or "casadi".
    """

    def __init__(self, model, F: ca.Function, horizon: int, backend: str = "auto"):
        if not state_affine(model):
            raise ValueError("StageLinearisation needs a predictor affine in the state (see state_affine)")
        self.model, self.N = model, int(horizon)
        self.n_x, self.n_u = int(model.n_z_), int(model.n_u_)
        scaler = getattr(model, "x_scaler_", None)
        self.x_bar = np.zeros(self.n_x) if scaler is None or self.n_x != np.size(scaler.mean_) else \
            np.asarray(scaler.mean_, dtype=float)
        x, u = ca.MX.sym("x", self.n_x), ca.MX.sym("u", self.n_u)
        Ax = ca.Function("Ax", [x, u], [ca.jacobian(F(x, u), x)])
        self.A = np.asarray(Ax(self.x_bar, np.zeros(self.n_u)), dtype=float)
        numpy_ok = self._numpy_anchor_jacobian_available()
        if backend == "auto":
            backend = "numpy" if numpy_ok else "casadi"
        if backend == "numpy" and not numpy_ok:
            raise ValueError("backend='numpy' needs an EquilibriumPrior with a linear lift, a NeuralPrior or no anchor")
        if backend not in ("numpy", "casadi"):
            raise ValueError(f"backend must be 'auto', 'numpy' or 'casadi', got {backend!r}")
        self.backend = backend
        if backend == "numpy":
            self._prepare_numpy()
        else:
            h = F(ca.DM(self.x_bar), u)
            stage = ca.Function("stage", [u], [h, ca.jacobian(h, u)])
            threads = max(1, min(self.N, os.cpu_count() or 1))
            self._stage = stage.map(self.N, "thread", threads) if threads > 1 else stage.map(self.N)

    # ------------------------------------------------------------------ numpy route
    def _numpy_anchor_jacobian_available(self) -> bool:
        """The anchored predictors' internals (z = x, a closed-form anchor Jacobian) are there."""
        m = self.model
        if not all(hasattr(m, name) for name in ("anchor_", "residual_", "x_scaler_", "u_scaler_", "step")) or \
                m.n_z_ != m.n_x_:
            return False
        a = m.anchor_
        return a is None or isinstance(a, NeuralPrior) or (isinstance(a, EquilibriumPrior) and a.lift_.linear_map_ is not None)

    def _prepare_numpy(self):
        m, n_x = self.model, self.n_x
        self._su = np.asarray(m.u_scaler_.scale_, dtype=float)
        self._sx = np.asarray(m.x_scaler_.scale_, dtype=float)
        res = m.residual_
        if res is None:
            self._M = np.eye(n_x)  # d xs_next / d xbar
            self._Wu = np.zeros((self.n_u, n_x))
        else:
            W = res.lift_.linear_map_ @ res.coef_  # (n_x + n_u, n_x): R(z) = z @ W + b
            self._M = np.eye(n_x) + W[:n_x]
            self._Wu = W[n_x:]
        a = m.anchor_
        if isinstance(a, EquilibriumPrior):
            self._P_const = a.lift_.linear_map_ @ a.coef_  # (n_u, n_x): dP/dus = this, transposed

    def _anchor_jacobian(self, us):
        """dP/dus at the rows of us (N, n_u): (N, n_u, n_x) (row convention: dP_j / dus_i)."""
        a = self.model.anchor_
        N = us.shape[0]
        if isinstance(a, EquilibriumPrior):
            return np.broadcast_to(self._P_const, (N,) + self._P_const.shape)
        act = us
        T = np.broadcast_to(np.eye(self.n_u), (N, self.n_u, self.n_u))
        n_layers = len(a.coefs_)
        for i, (W, b) in enumerate(zip(a.coefs_, a.intercepts_)):
            pre = act @ W + b
            T = T @ W
            if i < n_layers - 1:
                mask = pre > 0
                act = np.where(mask, pre, 0.0)
                T = T * mask[:, None, :]
        out = np.zeros((N, self.n_u, self.n_x))
        out[:, :, a.varying_] = T
        return out

    def _numpy(self, U):
        m = self.model
        H = m.step(np.broadcast_to(self.x_bar, (U.shape[0], self.n_x)), U)  # h(u_k) = F(x_bar, u_k)
        z = (U - m.u_scaler_.mean_) / self._su
        gate = np.ones_like(z) if m.clip_u is None else (np.abs(z) < float(m.clip_u)).astype(float)
        us = z if m.clip_u is None else np.clip(z, -m.clip_u, m.clip_u)
        # xs_next = xbar M + us Wu + b with xbar = beta P(us) (or 0 without an anchor at x_bar)
        dxs = np.broadcast_to(self._Wu, (U.shape[0],) + self._Wu.shape).copy()  # (N, n_u, n_x)
        if m.anchor_ is not None:
            dxs += m.effective_beta * (self._anchor_jacobian(us) @ self._M)
        dh = dxs * (gate / self._su)[:, :, None] * self._sx[None, None, :]  # (N, n_u, n_x)
        return H, np.transpose(dh, (0, 2, 1))  # (N, n_x), (N, n_x, n_u)

    # ------------------------------------------------------------------ the call
    def __call__(self, U):
        """h and dh/du at the rows of U.

        Parameters
        ----------
        U : array (N, n_u)
            Inputs u_0..u_{N-1}, physical units.

        Returns
        -------
        h : array (N, n_x)
            ``F(x_bar, u_k)``, physical units.
        dh : array (N, n_x, n_u)
            ``dF/du`` at stage k (independent of x), physical units.
        """
        U = np.asarray(U, dtype=float)
        if self.backend == "numpy":
            return self._numpy(U)
        Hs, Bs = self._stage(U.T)
        Hs, Bs = np.asarray(Hs, dtype=float), np.asarray(Bs, dtype=float)
        return Hs.T, Bs.reshape(self.n_x, self.N, self.n_u).transpose(1, 0, 2)
