"""Closed-form ridge regression (multi-output).

Solves ``W = argmin ||X W - Y||_F^2 + alpha ||W||_F^2`` (the paper's Eq. 1 and 5; no 1/N
factor), with an optional unpenalised intercept obtained by centring X and Y.
:class:`LiftedRidge` is the estimator ``phi(v) @ coef_ + intercept_`` behind the equilibrium
anchor and the residual.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.linalg
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from anchortools.core.threads import single_threaded
from anchortools.core._validation import InstanceOf, Interval, Options, require_fitted, validate_params
from anchortools.models.features import Lift, lift_from_spec, make_lift
from anchortools.core.intervals import affine_box

__all__ = ["ridge_regression", "LiftedRidge", "check_xy"]

#: Above this many samples *and* features the SVD is replaced by a Cholesky solve.
_SVD_LIMIT = 1500
#: ... and so it is when the SVD would cost more than this many multiply-adds (N d min(N, d))
#: while the ridge keeps the normal equations well conditioned: cond(X^T X + alpha I) <=
#: (||X||_F^2 + alpha) / alpha at most _CHOLESKY_CONDITION, an estimated loss of about
#: 1e7 * 2.2e-16 = 2e-9 in relative accuracy (forming X^T X adds rounding of the same order).
#: In the continuum study this takes the multi-step fits (N ~ 5e4, d = 147 or 441 with two past
#: samples) and one-step fits with memory (N ~ 6e3, d = 441) to Cholesky; Table I's residual
#: (N <= 5970, d = 147: N d^2 = 1.3e8) stays on the SVD, as would a data set of up to 46
#: trajectories of 200 samples.
_SVD_WORK = 2e8
_CHOLESKY_CONDITION = 1e7


@single_threaded
def ridge_regression(X, Y, alpha: float, *, fit_intercept: bool = False, method: str = "auto", sample_weight=None):
    """Fit ridge regression (weighted: ``sum_i w_i ||x_i W + b - y_i||^2 + alpha ||W||_F^2``).

    Parameters
    ----------
    X : array (N, d)
        Regressors.
    Y : array (N, m)
        Targets.
    alpha : float
        Ridge weight, >= 0 (0 gives the minimum-norm least-squares solution via the SVD).
    fit_intercept : bool, default=False
        Fit an unpenalised intercept (by centring).
    method : {"auto", "svd", "cholesky"}
        ``"svd"`` is the most stable; ``"cholesky"`` solves the normal equations in the smaller
        of the primal (d x d) and dual (N x N) forms and needs ``alpha > 0``. ``"auto"`` uses
        the SVD unless both N and d exceed 1500, or the SVD would cost more than 2e8
        multiply-adds (N d min(N, d)) while ``(||X||_F^2 + alpha) / alpha`` (a bound on the
        normal equations' condition number) is at most 1e7.
    sample_weight : array (N,) of finite numbers >= 0, optional
        Row weights w_i (None: all 1, the unweighted fit). The intercept is then the weighted
        mean offset, and the rows enter the solve scaled by ``sqrt(w_i)``.

    Returns
    -------
    W : array (d, m)
    b : array (m,)
        Intercept (zeros when ``fit_intercept`` is False). Predictions are ``X @ W + b``.
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.ndim != 2:
        raise ValueError(f"ridge_regression: X and Y must be 2-D, got shapes {X.shape} and {Y.shape}")
    if X.shape[0] != Y.shape[0]:
        raise ValueError(f"ridge_regression: X has {X.shape[0]} rows but Y has {Y.shape[0]}")
    if X.shape[0] == 0:
        raise ValueError("ridge_regression: no samples")
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise ValueError("ridge_regression: X and Y must be finite (found NaN or infinity)")
    alpha = float(alpha)
    if not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"ridge_regression: alpha must be a finite number >= 0, got {alpha}")
    if method not in ("auto", "svd", "cholesky"):
        raise ValueError(f"ridge_regression: method must be 'auto', 'svd' or 'cholesky', got {method!r}")

    w = None
    if sample_weight is not None:
        w = np.asarray(sample_weight, dtype=float)
        if w.shape != (X.shape[0],) or not np.isfinite(w).all() or (w < 0).any() or not w.sum() > 0:
            raise ValueError(f"ridge_regression: sample_weight must be {X.shape[0]} finite numbers >= 0 with a positive "
                             f"sum, got shape {w.shape}")
    if fit_intercept:
        x_mean = X.mean(axis=0) if w is None else w @ X / w.sum()
        y_mean = Y.mean(axis=0) if w is None else w @ Y / w.sum()
        X, Y = X - x_mean, Y - y_mean
    if w is not None:
        root = np.sqrt(w)[:, None]
        X, Y = X * root, Y * root
    n, d = X.shape
    if method == "auto":
        method = "cholesky" if alpha > 0 and (min(n, d) > _SVD_LIMIT or _cholesky_is_accurate(X, alpha)) else "svd"
    if method == "cholesky" and alpha == 0:
        raise ValueError("ridge_regression: method='cholesky' needs alpha > 0")

    if method == "svd":
        U, s, Vt = scipy.linalg.svd(X, full_matrices=False, lapack_driver="gesdd")
        if alpha > 0:
            f = s / (s**2 + alpha)
        else:  # pseudo-inverse with the usual rank cutoff
            cutoff = s.max(initial=0.0) * max(n, d) * np.finfo(float).eps
            f = np.where(s > cutoff, 1.0 / np.where(s > cutoff, s, 1.0), 0.0)
        W = Vt.T @ (f[:, None] * (U.T @ Y))
    elif d <= n:  # primal: (X^T X + alpha I) W = X^T Y
        G = X.T @ X
        G[np.diag_indices_from(G)] += alpha
        W = scipy.linalg.solve(G, X.T @ Y, assume_a="pos")
    else:  # dual: W = X^T (X X^T + alpha I)^-1 Y
        K = X @ X.T
        K[np.diag_indices_from(K)] += alpha
        W = X.T @ scipy.linalg.solve(K, Y, assume_a="pos")

    b = (y_mean - x_mean @ W) if fit_intercept else np.zeros(Y.shape[1])
    return W, b


def _cholesky_is_accurate(X: np.ndarray, alpha: float) -> bool:
    """Whether the SVD of X (N, d) would be costly while the normal equations with ridge
    ``alpha`` > 0 are well conditioned (see :data:`_SVD_WORK`)."""
    n, d = X.shape
    if n * d * min(n, d) <= _SVD_WORK:
        return False
    return (float(np.vdot(X, X)) + alpha) / alpha <= _CHOLESKY_CONDITION


def check_xy(owner: str, X, Y) -> tuple[np.ndarray, np.ndarray]:
    """Training inputs X (N, d) and targets Y (N, m) as finite float arrays; ValueError otherwise.

    Parameters
    ----------
    owner : str
        Class name used in error messages (``"<owner>.fit: ..."``).
    X : array (N, d)
        Training inputs.
    Y : array (N, m)
        Training targets, same N.

    Returns
    -------
    X, Y : float arrays (N, d), (N, m)
    """
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
        raise ValueError(f"{owner}.fit: expected X (N, d) and Y (N, m) with equal N, got {X.shape} and {Y.shape}")
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise ValueError(f"{owner}.fit: training data contain NaN or infinity")
    return X, Y


class LiftedRidge(BaseEstimator):
    """``phi(v) @ coef_ + intercept_``, fitted by ridge regression on lifted features.

    Subclasses declare ``lift``, ``alpha`` and ``fit_intercept`` in ``__init__``.

    Attributes
    ----------
    lift_ : Lift
        The fitted lift phi.
    coef_ : array (d_phi, m)
    intercept_ : array (m,)
    n_features_in_, n_outputs_ : int
    """

    _parameter_constraints = {
        "lift": InstanceOf((Lift, str, dict)),
        "alpha": Interval(0, None, "left"),
        "fit_intercept": Options((True, False)),
    }

    def _validate_params(self) -> None:
        validate_params(type(self).__name__, self.get_params(deep=False), self._parameter_constraints)
        make_lift(self.lift)  # an unknown lift name fails here, before any work

    def fit(self, X, Y, sample_weight=None):
        """Fit on inputs X (N, d) and targets Y (N, m). Returns self.

        Parameters
        ----------
        X : array (N, d)
            Inputs, normalised coordinates.
        Y : array (N, m)
            Targets, normalised coordinates.
        sample_weight : array (N,), optional
            Row weights of the ridge objective (see :func:`ridge_regression`); None: all 1.

        Returns
        -------
        self
        """
        self._validate_params()
        X, Y = check_xy(type(self).__name__, X, Y)
        self.lift_ = make_lift(self.lift).fit(X)
        features, target = self.lift_.transform(X), self._regression_target(X, Y)
        self.coef_, self.intercept_ = ridge_regression(features, target, self.alpha, fit_intercept=self.fit_intercept,
                                                       sample_weight=sample_weight)
        self.n_features_in_ = X.shape[1]
        self.n_outputs_ = Y.shape[1]
        return self

    def _regression_target(self, X, Y):
        """What the ridge regresses on the lifted X (Y itself here)."""
        return Y

    @single_threaded
    def _linear_predict(self, X):
        require_fitted(self, "coef_")
        return self.lift_.transform(np.asarray(X, dtype=float)) @ self.coef_ + self.intercept_

    def _linear_box(self, lo, hi):
        return affine_box(self.coef_, self.intercept_, *self.lift_.feature_box(lo, hi))

    def _linear_casadi(self, v):
        check_is_fitted(self, "coef_")
        return ca.mtimes(ca.DM(self.coef_).T, self.lift_.casadi(v)) + ca.DM(self.intercept_)

    def get_arrays(self) -> dict:
        """The fitted arrays by name (``coef``, ``intercept`` and ``lift/*`` for a lift that
        learns from data), for saving."""
        check_is_fitted(self, "coef_")
        return {"coef": self.coef_, "intercept": self.intercept_,
                **{f"lift/{k}": v for k, v in self.lift_.get_arrays().items()}}

    @staticmethod
    def array_shapes_of(params: dict, n_features_in: int, n_outputs: int) -> dict:
        """Shapes (and dtype kind, last) of :meth:`get_arrays`.

        Parameters
        ----------
        params : dict
            JSON parameters (a lift as its spec).
        n_features_in, n_outputs : int
            Input and output widths.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``; ValueError for a lift that does not fit.
        """
        lift = lift_from_spec(params.get("lift", {"name": "identity", "columns": None})).fit_width(n_features_in)
        return {"coef": (lift.n_output_features_, n_outputs, "f"), "intercept": (n_outputs, "f"),
                **{f"lift/{k}": (*shape, "f") for k, shape in lift.array_shapes().items()}}

    def set_arrays(self, arrays: dict, n_features_in: int, n_outputs: int):
        """Restore a fit from :meth:`get_arrays` output; ValueError if the shapes do not fit the
        lift of ``n_features_in`` inputs and ``n_outputs`` outputs. Returns self.

        Parameters
        ----------
        arrays : dict
            ``{"coef": array (d_phi, n_outputs), "intercept": array (n_outputs,)}``, plus
            ``"lift/<name>"`` for the arrays of a lift fitted on data (:meth:`Lift.get_arrays`).
        n_features_in : int
            Input width d the lift is fitted to.
        n_outputs : int
            Number of outputs m.

        Returns
        -------
        self
        """
        self._validate_params()
        lift = make_lift(self.lift).fit_width(n_features_in)
        lift.set_arrays({k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("lift/")})
        coef, intercept = np.asarray(arrays["coef"], dtype=float), np.asarray(arrays["intercept"], dtype=float)
        if coef.shape != (lift.n_output_features_, n_outputs) or intercept.shape != (n_outputs,):
            raise ValueError(
                f"{type(self).__name__}: stored coefficients {coef.shape} and intercept {intercept.shape} do not "
                f"fit lift {lift.to_spec()} of {n_features_in} inputs and {n_outputs} outputs"
            )
        self.lift_, self.coef_, self.intercept_ = lift, coef, intercept
        self.n_features_in_, self.n_outputs_ = n_features_in, n_outputs
        return self
