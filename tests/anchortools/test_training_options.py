"""Known answers of the default-off training options of the anchored predictor (issue 16):
weighted ridge rows, equilibrium rows, reduced (PCA) coordinates, multi-step data aggregation,
and condition (11) by construction on top of them."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import Equilibria, Trajectories, make_predictor
from anchortools.models.residual import Residual
from anchortools.models.ridge import ridge_regression

EXACT = {"anchor__alpha": 0.0, "residual__alpha": 0.0}  # least squares: an exact model is recovered exactly


def _max_step_error(p, plant, seed=5):
    rng = np.random.default_rng(seed)
    x, u = rng.normal(size=(40, 6)), rng.uniform(-1, 1, size=(40, 2))
    return np.abs(p.step(x, u) - (x @ plant.A.T + u @ plant.B.T)).max()


def test_integer_sample_weights_equal_repeated_rows():
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(30, 4)), rng.normal(size=(30, 2))
    w = rng.integers(0, 4, size=30)
    for intercept in (False, True):
        W, b = ridge_regression(X, Y, 0.7, fit_intercept=intercept, sample_weight=w)
        W_rep, b_rep = ridge_regression(np.repeat(X, w, axis=0), np.repeat(Y, w, axis=0), 0.7, fit_intercept=intercept)
        np.testing.assert_allclose(W, W_rep, atol=1e-12)
        np.testing.assert_allclose(b, b_rep, atol=1e-12)
    with pytest.raises(ValueError, match="sample_weight"):
        ridge_regression(X, Y, 1.0, sample_weight=-np.ones(30))


def test_full_rank_pca_residual_equals_the_unreduced_fit():
    rng = np.random.default_rng(1)
    Z, Y = rng.normal(size=(200, 9)), rng.normal(size=(200, 6))  # 6 states, 3 inputs
    w = rng.uniform(0.5, 2.0, size=200)
    full = Residual(alpha=0.3).fit(Z, Y, w)
    reduced = Residual(alpha=0.3, rank=6).fit(Z, Y, w)
    np.testing.assert_allclose(reduced.coef_, full.coef_, atol=1e-10)
    np.testing.assert_allclose(reduced.intercept_, full.intercept_, atol=1e-10)
    assert reduced.components_.shape == (6, 6)


def test_pca_residual_recovers_a_map_that_lives_in_its_subspace():
    """States confined to a 2-D subspace with targets linear in them: rank 2 fits exactly and
    only moves the state inside the subspace."""
    rng = np.random.default_rng(2)
    V = np.linalg.qr(rng.normal(size=(6, 2)))[0]
    S = rng.normal(size=(300, 2)) @ V.T
    U = rng.normal(size=(300, 1))
    G, g = rng.normal(size=(2, 2)), rng.normal(size=(1, 2))
    Y = (S @ V @ G + U @ g) @ V.T
    r = Residual(alpha=0.0, rank=2).fit(np.hstack([S, U]), Y)
    np.testing.assert_allclose(r.predict(np.hstack([S, U])), Y, atol=1e-10)
    P = V @ V.T
    np.testing.assert_allclose(r.coef_ @ P, r.coef_, atol=1e-12)  # outputs lie in span V


def test_pca_residual_needs_the_identity_lift_and_increment_form():
    Z, Y = np.random.default_rng(3).normal(size=(50, 5)), np.ones((50, 3))
    with pytest.raises(ValueError, match="needs the identity lift"):
        Residual(lift="quadratic", rank=2).fit(Z, Y)
    with pytest.raises(ValueError, match="needs the identity lift"):
        Residual(form="direct", rank=2).fit(Z, Y)


@pytest.mark.parametrize("options", [
    {"equilibrium_weight": 1.0},
    {"equilibrium_weight": 10.0, "residual__rank": 6},
    {"multistep_iterations": 2, "multistep_horizon": 7},
    {"equilibrium_weight": 1.0, "multistep_iterations": 2, "multistep_horizon": 25, "residual__rank": 6},
])
def test_options_leave_an_exact_linear_model_exact(linear_plant, linear_data, options):
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, **EXACT, **options).fit(train, equilibria)
    assert _max_step_error(p, linear_plant) < 1e-9
    rows = p.n_residual_rows_
    assert rows["one_step"] == train.n_traj * (train.n_steps - 1)
    assert rows["equilibria"] == (len(equilibria) if options.get("equilibrium_weight") else 0)
    assert (rows["multistep"] > 0) == bool(options.get("multistep_iterations"))


def test_equilibrium_rows_pin_the_fixed_points_of_a_biased_residual(linear_plant, linear_data):
    """A residual fitted on too few transitions (fewer rows than regressors) does not keep the
    plant's equilibria; heavily weighted D2 rows make them (nearly) fixed points again."""
    equilibria, train = linear_data
    short = Trajectories(train.x[:1, :5], train.u[:1, :5], dt=train.dt)
    def drift(weight):
        p = make_predictor("hybrid", beta=0.5, anchor__alpha=0.0, residual__alpha=1e-3,
                           equilibrium_weight=weight).fit(short, equilibria)
        return np.abs(p.step(equilibria.x, equilibria.u) - equilibria.x).max()
    assert drift(1e4) < 1e-3 * drift(0.0)


def test_multistep_rows_are_the_predictors_own_states(linear_plant, linear_data):
    """One aggregation iteration with horizon 2 adds, per window, the one-step prediction from
    the measured state as regressor and the measured next state as target."""
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, residual__alpha=1.0, multistep_iterations=1, multistep_horizon=2)
    p.fit(train, equilibria)
    T = train.n_steps
    n_windows = len(range(0, T - 2, 2))
    assert p.n_residual_rows_["multistep"] == train.n_traj * n_windows


def test_certified_options_satisfy_condition_11_on_random_data():
    rng = np.random.default_rng(4)
    n_x, n_u = 5, 2
    A = rng.normal(size=(n_x, n_x)) * 0.9  # unstable in general
    B = rng.normal(size=(n_x, n_u))
    u = rng.uniform(-1, 1, size=(6, 50, n_u))
    x = np.zeros((6, 50, n_x))
    x[:, 0] = rng.normal(size=(6, n_x))
    for k in range(49):
        x[:, k + 1] = np.tanh(x[:, k] @ A.T + u[:, k] @ B.T) + 0.01 * rng.normal(size=(6, n_x))
    u_eq = rng.uniform(-1, 1, size=(40, n_u))
    eq = Equilibria(u_eq, rng.normal(size=(40, n_x)))
    for beta in (0.3, 0.5, 0.8):
        p = make_predictor("hybrid", beta=beta, residual__alpha=1e-3, residual__rank=3, equilibrium_weight=1.0,
                           multistep_iterations=2, multistep_horizon=10, enforce_stability=True, clip_x=8.0)
        cert = p.fit(Trajectories(x, u, dt=0.1), eq).certificate()
        assert cert.condition_holds and cert.lipschitz_exact
        assert cert.contraction_factor < 1.0
        assert np.isfinite(p.rollout(x[:, 0], u[:, :-1])).all()


@pytest.mark.parametrize("name, params, match", [
    ("residual", {"equilibrium_weight": 1.0}, "needs an equilibrium anchor and a residual"),
    ("equilibrium_prior", {"equilibrium_weight": 1.0}, "needs an equilibrium anchor and a residual"),
    ("equilibrium_prior", {"multistep_iterations": 1}, "needs a residual"),
])
def test_options_without_their_components_are_clear_errors(name, params, match, linear_data):
    equilibria, train = linear_data
    with pytest.raises(ValueError, match=match):
        make_predictor(name, **params).fit(train, equilibria)


def test_trained_options_export_to_casadi_and_affine_form(linear_plant, linear_data):
    """The options only change the fitted arrays: export and the affine form see the same map."""
    from export import affine_form, to_casadi

    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, residual__alpha=1.0, residual__rank=4, equilibrium_weight=1.0,
                       multistep_iterations=2, multistep_horizon=10).fit(train, equilibria)
    rng = np.random.default_rng(6)
    x, u = rng.normal(size=(6,)), rng.uniform(-1, 1, size=(2,))
    F = to_casadi(p)
    np.testing.assert_allclose(np.asarray(F(x, u)).ravel(), p.step(x, u), atol=1e-10)
    A, B, c = affine_form(p)
    np.testing.assert_allclose(A @ x + B @ u + c, p.step(x, u), atol=1e-10)
