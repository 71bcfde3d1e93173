"""The residual ``R(z) = clip(phi_z(z) @ coef_ + intercept_, -clip, clip)`` (Eq. 4-5), fitted on D1
(``- x_bar`` inside the clip for ``form="direct"``).

Acts in normalised coordinates on the regressor ``z = [state; input]``, whose first ``n_x``
entries are the (anchored) state ``x_bar``: the predictor's update is ``x+ = x_bar + R(z)``.
Besides ``fit`` and ``predict`` it offers what the stability certificate (Prop. 1) needs over a
box of regressors: an enclosing interval of every output and a Lipschitz constant in the state
entries.

Two parametrisations of R, set by ``form``, give the same map class for a lift that contains
the state (identity lifts) but different ridge solutions:

* ``"increment"`` -- the ridge regresses the residual target ``x+ - x_bar`` (Eq. 3, 5, 13), so
  regularisation pulls the update toward ``x+ = x_bar`` (the identity for RESIDUAL);
* ``"direct"`` -- the ridge regresses the next state ``x+`` itself, ``R(z) = phi_z(z) @ coef_ +
  intercept_ - x_bar``, so regularisation pulls ``x+`` toward zero. This is how the paper
  authors' released code (artifact rss2026-artifact-v1) fits RESIDUAL: it regresses x_{k+1}
  directly on [x_k; u_k], although the paper's text writes RESIDUAL as Eq. 13.

The paper's Table I reports the authors' code: its RESIDUAL row (state RMSE 1.943, equal to
their released 30-seed summary "RESIDUAL (direct) 1.943") is ``form="direct"``; its HYBRID and
NEURAL HYBRID rows use the residual target of Eq. 3, ``form="increment"``.

``rank`` (default None, off) fits R in reduced coordinates: the state block of the regressors
and the targets are projected on the ``rank`` leading principal directions V (n_x, r) of the
(weighted, centred) state block of the training regressors, the ridge is solved there, and
the result is folded back, ``coef_ = blockdiag(V, I) W V^T``, ``intercept_ = b V^T``. R then
only reads and moves the state along V; the folded map is an ordinary identity-lift residual
(certificate, CasADi export and saving unchanged). At full rank it equals the unreduced fit,
ridge being invariant under orthogonal changes of the regressor and target coordinates.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import Interval, Optional, Options
from anchortools.models.features import make_lift
from anchortools.core.intervals import affine_box, box_norm
from anchortools.models.ridge import LiftedRidge, check_xy, ridge_regression

__all__ = ["Residual"]


class Residual(LiftedRidge):
    """Residual map ``R(z) = clip(phi_z(z) @ coef_ + intercept_, -clip, clip)`` (Eq. 4-5), or
    ``clip(phi_z(z) @ coef_ + intercept_ - x_bar, -clip, clip)`` for ``form="direct"``.

    Parameters
    ----------
    lift : Lift, str or dict, default="identity"
        Feature lift phi_z of the regressor z = [state; input].
    alpha : float, default=1.0
        Ridge weight lambda_R (>= 0).
    fit_intercept : bool, default=True
        Fit an unpenalised bias (see :class:`~anchortools.models.anchors.EquilibriumPrior`).
    clip : float or None, default=None
        Saturate each output of R -- the step ``x+ - x_bar`` in either ``form`` -- to
        [-clip, clip] during prediction (the paper's clip_r). None for the authors' direct
        RESIDUAL, which feeds its regression output forward unsaturated.
    form : {"increment", "direct"}, default="increment"
        What the ridge regresses (see the module docstring): the residual target
        ``x+ - x_bar`` (the paper's Eq. 3 and 13) or the next state ``x+`` (the authors' code
        for RESIDUAL, whose figures are Table I's RESIDUAL row). ``fit`` takes the residual
        target in both cases. E.g. ``make_predictor("residual", residual__form="direct")``.
    rank : int >= 1 or None, default=None
        Fit in the ``rank`` leading principal directions of the regressors' state block (see
        the module docstring); None (the paper) fits in all state coordinates. Needs the
        identity lift and ``form="increment"``; a rank above the state dimension is capped.

    Attributes
    ----------
    lift_ : Lift
    coef_ : array (d_z, n_x)
        Coefficients of the regression: of ``x+ - x_bar`` or of ``x+``, after ``form``.
    intercept_ : array (n_x,)
    components_ : array (n_x, r)
        The principal directions V when ``rank`` is set (absent otherwise).
    """

    _parameter_constraints = {
        **LiftedRidge._parameter_constraints,
        "clip": Optional(Interval(0, None, "neither")),
        "form": Options(("increment", "direct")),
        "rank": Optional(Interval(1, None, "left", integer=True)),
    }

    def __init__(self, lift="identity", alpha=1.0, fit_intercept=True, clip=None, form="increment", rank=None):
        self.lift = lift
        self.alpha = alpha
        self.fit_intercept = fit_intercept
        self.clip = clip
        self.form = form
        self.rank = rank

    def fit(self, Z, Y, sample_weight=None):
        """Fit on regressors Z (N, d_z) and residual targets Y (N, n_x). Returns self.

        Parameters
        ----------
        Z : array (N, d_z)
            Regressors ``[state; input]``, normalised coordinates; the first ``n_x`` columns
            are the state ``x_bar``.
        Y : array (N, n_x)
            Residual targets ``x+ - x_bar`` (Eq. 3), normalised coordinates, whatever
            ``form``: with ``form="direct"`` the ridge regresses ``Y + x_bar``.
        sample_weight : array (N,), optional
            Row weights of the ridge objective; None: all 1.

        Returns
        -------
        self
        """
        if self.rank is None:
            return super().fit(Z, Y, sample_weight)
        self._validate_params()
        Z, Y = check_xy(type(self).__name__, Z, Y)
        lift = make_lift(self.lift).fit(Z)
        n_x = Y.shape[1]
        if self.form != "increment" or lift.linear_map_ is None or not np.array_equal(lift.linear_map_, np.eye(Z.shape[1])):
            raise ValueError(
                f"Residual.fit: rank={self.rank} needs the identity lift and form='increment', got lift "
                f"{lift.to_spec()} and form={self.form!r}"
            )
        w = None if sample_weight is None else np.asarray(sample_weight, dtype=float)
        S = Z[:, :n_x]
        mean = S.mean(axis=0) if w is None else w @ S / w.sum()
        C = (S - mean) if w is None else (S - mean) * np.sqrt(w)[:, None]
        V = np.linalg.svd(C, full_matrices=False)[2][: min(int(self.rank), n_x)].T  # (n_x, r)
        reduced = np.hstack([S @ V, Z[:, n_x:]])
        W, b = ridge_regression(reduced, Y @ V, self.alpha, fit_intercept=self.fit_intercept, sample_weight=w)
        T = np.zeros((Z.shape[1], reduced.shape[1]))
        T[:n_x, : V.shape[1]] = V
        T[n_x:, V.shape[1]:] = np.eye(Z.shape[1] - n_x)
        self.lift_, self.components_ = lift, V
        self.coef_, self.intercept_ = T @ W @ V.T, b @ V.T
        self.n_features_in_, self.n_outputs_ = Z.shape[1], n_x
        return self

    def _regression_target(self, X, Y):
        if self.form == "increment":
            return Y
        if X.shape[1] < Y.shape[1]:
            raise ValueError(
                f"Residual.fit: form='direct' needs the {Y.shape[1]} states as the first regressor columns, "
                f"got {X.shape[1]} columns"
            )
        return Y + X[:, : Y.shape[1]]

    def _state_selection(self) -> np.ndarray | None:
        """E (d_z, n_x) with ``z @ E = x_bar`` for ``form="direct"``; None for "increment"."""
        return None if self.form == "increment" else np.eye(self.n_features_in_, self.n_outputs_)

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
        Z = np.asarray(Z, dtype=float)
        out = self._linear_predict(Z)
        if self.form == "direct":
            out = out - Z[:, : self.n_outputs_]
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
        if self.form == "direct":
            r = r - z[: self.n_outputs_]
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
        E = self._state_selection()
        J = None if E is None else self.lift_.linear_map_
        if E is None:
            flo, fhi = self._linear_box(lo, hi)
        elif J is not None:  # exact: R is affine in z
            flo, fhi = affine_box(J @ self.coef_ - E, self.intercept_, np.asarray(lo, float), np.asarray(hi, float))
        else:  # the regression's box minus the state box
            rlo, rhi = self._linear_box(lo, hi)
            m = self.n_outputs_
            flo, fhi = rlo - np.asarray(hi, float)[:m], rhi - np.asarray(lo, float)[:m]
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
        if J is None:
            return None
        mask = np.asarray(state_mask, dtype=bool)
        E = self._state_selection()
        return J[mask] @ self.coef_ if E is None else J[mask] @ self.coef_ - E[mask]

    def lipschitz_bound(self, lo, hi, state_mask) -> tuple[float, bool]:
        """(L_R, exact): Lipschitz constant of R in the state entries ``state_mask`` (bool (d_z,))
        over the box. Exact -- the spectral norm of the constant Jacobian -- for linear lifts
        (saturation only lowers it); otherwise ``||coef_||_2 * ||g||_2`` with g the per-feature
        gradient bounds, a valid upper bound since ||J|| <= ||J||_F, plus 1 for
        ``form="direct"`` (the subtracted state). A lift with a linear block
        (:meth:`~anchortools.models.features.Lift.linear_features`, e.g. ``PrincipalLift``) has that
        block's spectral norm taken exactly and only the rest bounded so.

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
        mask = np.asarray(state_mask, dtype=bool)
        g = self.lift_.gradient_bounds(lo, hi, mask)
        E = self._state_selection()
        idx, Jlin = self.lift_.linear_features()
        if idx.size:  # the linear block exactly, the rest by its gradient bounds (triangle inequality)
            rest = np.setdiff1d(np.arange(self.coef_.shape[0]), idx)
            lin = Jlin[mask] @ self.coef_[idx] - (0.0 if E is None else E[mask])
            bound = float(np.linalg.norm(lin, 2)) + float(np.linalg.norm(self.coef_[rest], 2) * np.linalg.norm(g[rest]))
            return bound, False
        shift = 0.0 if E is None else float(np.linalg.norm(E[mask], 2))
        return float(np.linalg.norm(self.coef_, 2) * np.linalg.norm(g)) + shift, False

    def enforce_lipschitz(self, target: float, lo, hi, state_mask) -> float:
        """Shrink the coefficients so that ``lipschitz_bound <= target``; returns the factor
        applied (1 when nothing changed). For a linear lift whose state features are plain
        copies of state entries, only the singular values of the state block above ``target``
        are clipped (the nearest such matrix); otherwise the whole map is scaled, which
        ``form="direct"`` cannot express (ValueError): there the state block must be copies.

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
                E = self._state_selection()
                shift = 0.0 if E is None else E[np.asarray(state_mask, dtype=bool)]
                U, s, Vt = np.linalg.svd(self.coef_[rows] - shift, full_matrices=False)
                self.coef_ = self.coef_.copy()
                self.coef_[rows] = (U * np.minimum(s, target)) @ Vt + shift
                return float(target / L)
        if self.form == "direct":
            raise ValueError(
                "Residual.enforce_lipschitz: with form='direct' the lift must copy every state entry "
                f"(e.g. 'identity'), got {self.lift_.to_spec()}"
            )
        self.coef_ = self.coef_ * (target / L)
        return float(target / L)
