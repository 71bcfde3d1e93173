"""Prop. 1 figures against closed forms on linear plants, and numerically on rollouts."""

import itertools

import numpy as np
import pytest

from anchortools import Equilibria, Trajectories, make_predictor
from anchortools.models.certificate import check_rollout_bound

def _normalised_rollout(p, xs0, us):
    """A rollout in the predictor's normalised coordinates (those of the certificate)."""
    x = p.rollout(p.x_scaler_.inverse_transform(xs0), p.u_scaler_.inverse_transform(us))
    return p.x_scaler_.transform(x)


EXACT = {"anchor__alpha": 1e-10, "residual__alpha": 1e-10}


def _data(A, B, seed=0):
    rng = np.random.default_rng(seed)
    n_x, n_u = B.shape
    M = np.linalg.solve(np.eye(n_x) - A, B)
    u_eq = rng.uniform(-1, 1, size=(300, n_u))
    u = rng.uniform(-1, 1, size=(6, 80, n_u))
    x = np.zeros((6, 80, n_x))
    x[:, 0] = rng.normal(size=(6, n_x))
    for k in range(79):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    return Equilibria(u_eq, u_eq @ M.T), Trajectories(x, u, 0.1)


def _exact_lipschitz(p, A, beta):
    # exact residual of a linear plant: R = A (x_bar - beta P) / (1 - beta) + B u - x_bar, so in
    # normalised coordinates dR/dx_bar = S^-1 (A / (1 - beta) - I) S with S = diag(scale)
    S = np.diag(p.x_scaler_.scale_)
    return np.linalg.norm(np.linalg.inv(S) @ (A / (1 - beta) - np.eye(len(A))) @ S, 2)


def test_condition_holds_and_rollouts_contract():
    rng = np.random.default_rng(1)
    A = 0.05 * np.linalg.qr(rng.normal(size=(4, 4)))[0]
    B = rng.normal(size=(4, 2))
    equilibria, train = _data(A, B)
    beta = 0.9
    p = make_predictor("hybrid", beta=beta, **EXACT).fit(equilibria=equilibria, trajectories=train)
    cert = p.certificate()
    assert cert.lipschitz_exact
    assert cert.lipschitz == pytest.approx(_exact_lipschitz(p, A, beta), rel=1e-7)
    assert cert.contraction_factor == pytest.approx((1 - beta) * (1 + cert.lipschitz))
    assert cert.condition_holds and cert.contraction_factor < 1
    # contraction, checked numerically: two rollouts under the same input approach each other
    u = rng.uniform(-1, 1, size=(1, 60, 2))
    xa = _normalised_rollout(p, rng.normal(size=(1, 4)) * 3, p._norm_u(u[0])[None])
    xb = _normalised_rollout(p, rng.normal(size=(1, 4)), p._norm_u(u[0])[None])
    d = np.linalg.norm(xa - xb, axis=2)[0]
    k = np.arange(d.size)
    assert np.all(d <= cert.contraction_factor**k * d[0] * (1 + 1e-9) + 1e-12)


def test_condition_fails_for_a_slow_plant(linear_plant, linear_data):
    equilibria, train = linear_data
    beta = 0.5
    p = make_predictor("hybrid", beta=beta, **EXACT).fit(equilibria=equilibria, trajectories=train)
    cert = p.certificate()
    assert cert.lipschitz == pytest.approx(_exact_lipschitz(p, linear_plant.A, beta), rel=1e-7)
    assert not cert.condition_holds and cert.contraction_factor > 1


def test_enforce_stability_guarantees_condition_11(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, enforce_stability=True, stability_margin=0.9, **EXACT)
    cert = p.fit(equilibria=equilibria, trajectories=train).certificate()
    assert cert.condition_holds
    assert cert.lipschitz == pytest.approx(0.9 * 0.5 / 0.5, rel=1e-9)  # clipped to the target exactly
    assert p.shrink_factor_ < 1
    # with a nonlinear lift the whole residual is scaled below the (bound) target
    q = make_predictor("hybrid", beta=0.5, residual__lift="quadratic", enforce_stability=True, clip_x=4.0)
    cert_q = q.fit(equilibria=equilibria, trajectories=train).certificate()
    assert not cert_q.lipschitz_exact and cert_q.condition_holds


def test_bound_9_holds_on_rollouts_with_clipped_states(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", beta=0.5, clip_x=3.0, residual__clip=1.0).fit(equilibria=equilibria, trajectories=train)
    cert = p.certificate()
    assert cert.state_set == "clip" and np.isfinite(cert.bound)
    assert cert.bound == pytest.approx(cert.M_P + cert.M_R / 0.5)
    rng = np.random.default_rng(2)
    lo, hi = cert.input_box
    us = rng.uniform(lo, hi, size=(20, 300, 2))
    xs = _normalised_rollout(p, rng.uniform(-3, 3, size=(20, 6)), us)
    assert check_rollout_bound(cert, xs)["holds"]
    # M_P is the exact maximum of ||P|| over the input box: attained at a vertex
    vertices = np.array(list(itertools.product(*zip(lo, hi))))
    assert cert.M_P_exact and cert.M_P == pytest.approx(np.linalg.norm(p.anchor_.predict(vertices), axis=1).max())
    # and M_R bounds ||R|| on random points of the state box x input box
    zlo, zhi = p._z_box()
    z = rng.uniform(zlo, zhi, size=(5000, 8))
    assert np.linalg.norm(p.residual_.predict(z), axis=1).max() <= cert.M_R


def test_nonlinear_lipschitz_bound_dominates_sampled_slopes(linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", residual__lift="quadratic", clip_x=3.0).fit(equilibria=equilibria, trajectories=train)
    cert = p.certificate()
    zlo, zhi = p._z_box()
    rng = np.random.default_rng(3)
    z1 = rng.uniform(zlo, zhi, size=(2000, 8))
    z2 = z1.copy()
    z2[:, :6] = rng.uniform(zlo[:6], zhi[:6], size=(2000, 6))  # same input, other state
    slopes = np.linalg.norm(p.residual_.predict(z1) - p.residual_.predict(z2), axis=1) / np.linalg.norm(
        z1[:, :6] - z2[:, :6], axis=1
    )
    assert not cert.lipschitz_exact and slopes.max() <= cert.lipschitz


def test_neural_prior_bound_encloses_samples(linear_data):
    equilibria, train = linear_data
    p = make_predictor("neural_prior", anchor__hidden_layer_sizes=(16, 16), anchor__max_iter=50).fit(equilibria=equilibria, trajectories=train)
    cert = p.certificate()
    lo, hi = cert.input_box
    u = np.random.default_rng(4).uniform(lo, hi, size=(5000, 2))
    assert np.linalg.norm(p.anchor_.predict(u), axis=1).max() <= cert.M_P
    assert cert.lipschitz == 0 and cert.contraction_factor == pytest.approx(0.5)


def test_residual_only_has_no_anchor(linear_data):
    _, train = linear_data
    cert = make_predictor("residual").fit(trajectories=train).certificate()
    assert cert.beta == 0 and not cert.condition_holds and cert.bound == np.inf
    assert cert.bound_at(10, 1.0) == pytest.approx(1.0 + 10 * cert.M_R)
