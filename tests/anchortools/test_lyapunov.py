"""The Lyapunov-norm certificate of affine anchored predictors (anchortools.analysis.lyapunov)."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import Equilibria, Trajectories, make_predictor
from anchortools.analysis.lyapunov import lyapunov_certificate

EXACT = {"anchor__alpha": 0.0, "residual__alpha": 0.0}


def _plant_data(A, B, seed=0, n=8, T=60):
    rng = np.random.default_rng(seed)
    n_x, n_u = B.shape
    u = rng.uniform(-1, 1, size=(n, T, n_u))
    x = np.zeros((n, T, n_x))
    x[:, 0] = rng.normal(size=(n, n_x))
    for k in range(T - 1):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    u_eq = rng.uniform(-1, 1, size=(100, n_u))
    x_eq = u_eq @ np.linalg.solve(np.eye(n_x) - A, B).T
    return Trajectories(x, u, dt=0.1), Equilibria(u_eq, x_eq)


def test_certifies_a_stable_lightly_damped_model_that_prop1_cannot():
    """A recovered strongly non-normal stable plant (a 3 x 3 Jordan-like block, eigenvalue 0.98):
    Prop. 1 and even the exact Euclidean factor fail, the Lyapunov norm contracts, and the
    bound in that norm holds along rollouts."""
    A = np.array([[0.98, 0.6, 0.0], [0.0, 0.98, 0.6], [0.0, 0.0, 0.98]])
    B = np.array([[0.0], [0.0], [1.0]])
    train, eq = _plant_data(A, B)
    p = make_predictor("hybrid", beta=0.5, **EXACT).fit(train, eq)
    assert not p.certificate().condition_holds
    cert = lyapunov_certificate(p)
    assert cert.holds and cert.spectral_radius == pytest.approx(0.98, abs=1e-4)  # a defective eigenvalue
    assert cert.euclidean_norm > 1 and cert.spectral_radius < cert.contraction_factor < cert.rate < 1
    rng = np.random.default_rng(1)
    x0, u = rng.normal(size=(5, 3)) * 10, rng.uniform(-1, 1, size=(5, 300, 1))
    xs = p.x_scaler_.transform(p.rollout(x0, u))
    norms = cert.norm(xs)
    assert np.all(norms <= cert.bound_at(np.arange(301)[None], norms[:, :1]) * (1 + 1e-9))


def test_unstable_model_does_not_hold():
    A = np.array([[1.05, 0.0], [0.1, 0.5]])
    train, eq = _plant_data(A, np.array([[1.0], [0.0]]), T=20)
    p = make_predictor("hybrid", beta=0.5, **EXACT).fit(train, eq)
    cert = lyapunov_certificate(p)
    assert cert.spectral_radius == pytest.approx(1.05, abs=1e-8) and not cert.holds and cert.P is None


def test_anchor_alone_contracts_at_one_minus_beta(linear_data):
    equilibria, train = linear_data
    cert = lyapunov_certificate(make_predictor("equilibrium_prior", beta=0.3).fit(train, equilibria))
    assert cert.holds and cert.contraction_factor < 0.85 + 1e-12 and cert.spectral_radius == pytest.approx(0.7)


@pytest.mark.parametrize("params, match", [
    ({"clip_x": 8.0}, "clip_x"),
    ({"residual__clip": 2.0}, "residual's clip"),
    ({"residual__lift": "quadratic"}, "lift must be linear"),
])
def test_saturated_or_nonlinear_predictors_are_refused(params, match, linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", **params).fit(train, equilibria)
    with pytest.raises(ValueError, match=match):
        lyapunov_certificate(p)


def test_a_neural_anchor_is_certified_with_an_enclosure_bound():
    """A neural anchor reads u only: the map stays affine in the state, the contraction factor is
    exact and M_c an upper bound, never below the sampled maximum of ||c(u)||_P, and the bound
    holds along rollouts."""
    A = np.array([[0.9, 0.3], [0.0, 0.8]])
    train, eq = _plant_data(A, np.array([[0.0], [1.0]]))
    p = make_predictor("neural_hybrid", beta=0.5, residual__alpha=1e-6, anchor__hidden_layer_sizes=(16,),
                       anchor__max_iter=300).fit(train, eq)
    cert = lyapunov_certificate(p)
    assert cert.holds and not cert.M_c_exact
    lo, hi = p.input_box_
    us = np.random.default_rng(2).uniform(lo, hi, size=(4000, len(lo)))
    cs = p._update(np.zeros((len(us), 2)), us)
    assert cert.norm(cs).max() <= cert.M_c
    x0, u = np.random.default_rng(3).normal(size=(4, 2)) * 5, np.random.default_rng(4).uniform(-1, 1, (4, 200, 1))
    norms = cert.norm(p.x_scaler_.transform(p.rollout(x0, u)))
    assert np.all(norms <= cert.bound_at(np.arange(201)[None], norms[:, :1]) * (1 + 1e-9))
    assert cert.to_dict()["M_c_exact"] is False
    assert lyapunov_certificate(make_predictor("hybrid", **EXACT).fit(train, eq)).M_c_exact
