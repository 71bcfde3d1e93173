"""The residual ``R(z) = clip(phi_z(z) @ coef_ + intercept_, -clip, clip)`` (Eq. 4-5), fitted on D1.

Acts in normalised coordinates on the regressor ``z = [state; input]``. Besides ``fit`` and
``predict`` it offers what the stability certificate (Prop. 1) needs over a box of regressors:
an enclosing interval of every output and a Lipschitz constant in the state entries.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from ._validation import Interval, Optional
from .intervals import box_norm
from .ridge import LiftedRidge

__all__ = ["Residual"]


class Residual(LiftedRidge):
    """Residual map ``R(z) = clip(phi_z(z) @ coef_ + intercept_, -clip, clip)`` (Eq. 4-5).

    Parameters
    ----------
    lift : Lift, str or dict, default="identity"
        Feature lift phi_z of the regressor z = [state; input].
    alpha : float, default=1.0
        Ridge weight lambda_R (>= 0).
    fit_intercept : bool, default=True
        Fit an unpenalised bias (see :class:`~anchortools.anchors.EquilibriumPrior`).
    clip : float or None, default=None
        Saturate each output to [-clip, clip] during prediction (the paper's clip_r).

    Attributes
    ----------
    lift_ : Lift
    coef_ : array (d_z, n_x)
    intercept_ : array (n_x,)
    """

    _parameter_constraints = {**LiftedRidge._parameter_constraints, "clip": Optional(Interval(0, None, "neither"))}

    def __init__(self, lift="identity", alpha=1.0, fit_intercept=True, clip=None):
        self.lift = lift
        self.alpha = alpha
        self.fit_intercept = fit_intercept
        self.clip = clip

    def predict(self, Z) -> np.ndarray:
        """R(z) for Z (N, d_z) -> (N, n_x).

        Parameters
        ----------
        Z : array (N, d_z)
            Regressors ``[state; input]``, normalised coordinates.

        Returns
        -------
        array (N, n_x)
            Residual corrections, normalised state coordinates (clipped when ``clip`` is set).
        """
        out = self._linear_predict(Z)
        return out if self.clip is None else np.clip(out, -self.clip, self.clip)

    def casadi(self, z):
        """R of a CasADi column vector z (d_z x 1) -> (n_x x 1).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (d_z x 1)
            Symbolic regressor ``[state; input]``, normalised coordinates.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        r = self._linear_casadi(z)
        return r if self.clip is None else ca.fmin(ca.fmax(r, -float(self.clip)), float(self.clip))

    def output_box(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Per-output interval of R over the regressor box (interval arithmetic).

        Parameters
        ----------
        lo, hi : arrays (d_z,)
            Lower and upper corners of the regressor box, normalised coordinates.

        Returns
        -------
        lo, hi : arrays (n_x,)
            Enclosing bounds of every output of R over the box.
        """
        flo, fhi = self._linear_box(lo, hi)
        if self.clip is not None:
            flo, fhi = np.clip(flo, -self.clip, self.clip), np.clip(fhi, -self.clip, self.clip)
        return flo, fhi

    def norm_bound(self, lo, hi) -> float:
        """M_R: an upper bound of sup ||R(z)|| over the box.

        Parameters
        ----------
        lo, hi : arrays (d_z,)
            Lower and upper corners of the regressor box, normalised coordinates.

        Returns
        -------
        float
        """
        return box_norm(*self.output_box(lo, hi))

    def state_jacobian(self, state_mask) -> np.ndarray | None:
        """For a linear lift, the constant ``d R / d z_state`` (before the clip) as a
        (n_state, n_x) matrix; None for a nonlinear lift. ``state_mask``: bool (d_z,).

        Parameters
        ----------
        state_mask : bool array (d_z,)
            True at the regressor entries that are state entries.

        Returns
        -------
        array (n_state, n_x) or None
        """
        check_is_fitted(self, "coef_")
        J = self.lift_.linear_map_
        return None if J is None else J[np.asarray(state_mask, dtype=bool)] @ self.coef_

    def lipschitz_bound(self, lo, hi, state_mask) -> tuple[float, bool]:
        """(L_R, exact): Lipschitz constant of R in the state entries ``state_mask`` (bool (d_z,))
        over the box. Exact -- the spectral norm of the constant Jacobian -- for linear lifts
        (saturation only lowers it); otherwise ``||coef_||_2 * ||g||_2`` with g the per-feature
        gradient bounds, a valid upper bound since ||J|| <= ||J||_F.

        Parameters
        ----------
        lo, hi : arrays (d_z,)
            Lower and upper corners of the regressor box, normalised coordinates.
        state_mask : bool array (d_z,)
            True at the regressor entries that are state entries.

        Returns
        -------
        L_R : float
            Lipschitz constant (or upper bound) in the state entries.
        exact : bool
            True when ``L_R`` is exact (linear lift).
        """
        J = self.state_jacobian(state_mask)
        if J is not None:
            return float(np.linalg.norm(J, 2)), True
        g = self.lift_.gradient_bounds(lo, hi, np.asarray(state_mask, dtype=bool))
        return float(np.linalg.norm(self.coef_, 2) * np.linalg.norm(g)), False

    def enforce_lipschitz(self, target: float, lo, hi, state_mask) -> float:
        """Shrink the coefficients so that ``lipschitz_bound <= target``; returns the factor
        applied (1 when nothing changed). For a linear lift whose state features are plain
        copies of state entries, only the singular values of the state block above ``target``
        are clipped (the nearest such matrix); otherwise the whole map is scaled.

        Parameters
        ----------
        target : float
            Largest Lipschitz constant allowed (> 0).
        lo, hi : arrays (d_z,)
            Lower and upper corners of the regressor box, normalised coordinates.
        state_mask : bool array (d_z,)
            True at the regressor entries that are state entries.

        Returns
        -------
        float
            ``target / L_R`` (before the change), or 1.0 when nothing changed.
        """
        L, _ = self.lipschitz_bound(lo, hi, state_mask)
        if L <= target:
            return 1.0
        J = self.lift_.linear_map_
        if J is not None:
            Js = J[np.asarray(state_mask, dtype=bool)]
            rows = Js.argmax(axis=1)
            if len(set(rows.tolist())) == rows.size and np.array_equal(Js, np.eye(J.shape[1])[rows]):
                U, s, Vt = np.linalg.svd(self.coef_[rows], full_matrices=False)
                self.coef_ = self.coef_.copy()
                self.coef_[rows] = (U * np.minimum(s, target)) @ Vt
                return float(target / L)
        self.coef_ = self.coef_ * (target / L)
        return float(target / L)
