import numpy as np
import pytest

from anchortools import ridge_regression
from anchortools.models import ridge

rng = np.random.default_rng(1)


@pytest.mark.parametrize("shape", [(200, 5), (20, 60)])
@pytest.mark.parametrize("method", ["svd", "cholesky"])
def test_matches_normal_equations(shape, method):
    X = rng.normal(size=shape)
    Y = rng.normal(size=(shape[0], 3))
    alpha = 0.7
    W, b = ridge_regression(X, Y, alpha, method=method)
    expected = np.linalg.solve(X.T @ X + alpha * np.eye(shape[1]), X.T @ Y)
    assert np.allclose(W, expected, atol=1e-10) and np.all(b == 0)


def test_exact_recovery_with_intercept_is_unpenalised():
    X = rng.normal(size=(100, 4))
    W_true, b_true = rng.normal(size=(4, 2)), np.array([3.0, -5.0])
    W, b = ridge_regression(X, X @ W_true + b_true, 0.0, fit_intercept=True)
    assert np.allclose(W, W_true, atol=1e-12) and np.allclose(b, b_true, atol=1e-12)
    # a large penalty shrinks W to 0 but leaves the intercept at the target mean
    Y = X @ W_true + b_true
    W, b = ridge_regression(X, Y, 1e12, fit_intercept=True)
    assert np.abs(W).max() < 1e-8 and np.allclose(b, Y.mean(axis=0), atol=1e-6)


def test_rank_deficient_zero_alpha_gives_minimum_norm_solution():
    X = np.hstack([rng.normal(size=(30, 2))] * 2)  # duplicated columns
    Y = X[:, :1] * 2.0
    W, _ = ridge_regression(X, Y, 0.0)
    assert np.allclose(X @ W, Y, atol=1e-12)
    assert np.allclose(W.ravel(), [1.0, 0.0, 1.0, 0.0], atol=1e-12)  # split evenly, minimum norm


@pytest.mark.parametrize(
    "X, Y, alpha, match",
    [
        (np.zeros((3, 2)), np.zeros((4, 1)), 1.0, "rows"),
        (np.zeros((3, 2)), np.zeros((3, 1)), -1.0, ">= 0"),
        (np.full((3, 2), np.nan), np.zeros((3, 1)), 1.0, "finite"),
        (np.zeros(3), np.zeros((3, 1)), 1.0, "2-D"),
    ],
)
def test_bad_input(X, Y, alpha, match):
    with pytest.raises(ValueError, match=match):
        ridge_regression(X, Y, alpha)


def test_auto_takes_the_normal_equations_only_where_they_are_accurate(monkeypatch):
    """A large regression (N d^2 = 2.7e8, above the SVD's budget) with a ridge that bounds the
    normal equations' condition number by (||X||_F^2 + alpha) / alpha ~ 1.4e4 is solved by
    Cholesky and agrees with the SVD to 1e-9 relative (the estimate: 1.4e4 * eps ~ 3e-12); the same
    data with alpha = 1e-4 (bound 1.4e9) stay on the SVD, as does a small problem."""
    calls = []
    svd = ridge.scipy.linalg.svd
    monkeypatch.setattr(ridge.scipy.linalg, "svd", lambda *a, **k: calls.append("svd") or svd(*a, **k))
    X = rng.normal(size=(12000, 150)) @ np.diag(np.geomspace(1, 1e-3, 150))  # correlated scales, as embedded states
    Y = X @ rng.normal(size=(150, 4)) + 0.1 * rng.normal(size=(12000, 4))
    W_auto, b_auto = ridge_regression(X, Y, 10.0, fit_intercept=True)
    assert calls == []
    W_svd, b_svd = ridge_regression(X, Y, 10.0, fit_intercept=True, method="svd")
    assert np.abs(W_auto - W_svd).max() <= 1e-9 * np.abs(W_svd).max()
    assert np.abs(b_auto - b_svd).max() <= 1e-9 * np.abs(b_svd).max()
    calls.clear()
    ridge_regression(X, Y, 1e-4)
    ridge_regression(X[:2000], Y[:2000], 10.0)  # N d^2 = 4.5e7: the SVD is cheap
    assert calls == ["svd", "svd"]
