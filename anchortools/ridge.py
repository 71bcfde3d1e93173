"""Closed-form ridge regression (multi-output).

Solves ``W = argmin ||X W - Y||_F^2 + alpha ||W||_F^2`` (the paper's Eq. 1 and 5; no 1/N
factor), with an optional unpenalised intercept obtained by centring X and Y.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["ridge_regression"]

#: Above this many samples *and* features the SVD is replaced by a Cholesky solve.
_SVD_LIMIT = 1500


def ridge_regression(X, Y, alpha: float, *, fit_intercept: bool = False, method: str = "auto"):
    """Fit ridge regression.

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
        the SVD unless both N and d exceed 1500.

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

    if fit_intercept:
        x_mean, y_mean = X.mean(axis=0), Y.mean(axis=0)
        X, Y = X - x_mean, Y - y_mean
    n, d = X.shape
    if method == "auto":
        method = "svd" if min(n, d) <= _SVD_LIMIT or alpha == 0 else "cholesky"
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
