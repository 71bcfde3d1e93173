import numpy as np
import pytest

from anchortools import ridge_regression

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
