"""The latent-state anchored predictor: known answers on exactly recoverable plants.

The plant is a damped two-mass spring chain (4 states) observed through its two positions, with
a force on the second mass, sampled with the exact zero-order hold; the data start at rest at
the origin. With the exact linear anchor ``P(u) = C (I - A)^-1 B u`` the anchored residual is

    r_k = C (A - (1 - beta) I) xi_k + (C B - beta G) u_k,

an LTI system of order 4 driven by u with zero DC gain, so the latent predictor (order 4)
recovers the input-output map to round-off, while the memoryless HYBRID cannot. The Hammerstein
plant ``xi+ = A xi + B f(u)``, ``f(u) = u + 0.8 u^2``, is recovered exactly only when the latent
system is driven by the anchor's prior (``latent_input="prior"``, a quadratic Hermite lift):
``P(u) = G f(u)``, so ``f`` is an affine function of the prior.
"""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import (Equilibria, LatentAnchoredPredictor, LatentStateFilter, Trajectories, load_predictor,
                         make_predictor, preset_name, save_predictor)
from anchortools.analysis.certified import MIN_PROJECTION, certify
from anchortools.analysis.lyapunov import lyapunov_certificate
from anchortools.analysis.selection import one_step_rmse, select_hyperparameters
from anchortools.models.anchors import EquilibriumPrior, OneStepPrior
from anchortools.models.features import HermiteLift
from anchortools.models.latent import project_spectrum
from export import MPController, is_affine, rollout_function, to_casadi

from _spring_chain import DT, chain, inputs, simulate  # the positions-only chain (tests/anchortools)

#: The chain's damping here (|eig| = 0.980).
DAMPING = 0.8


def _f(u):
    return u + 0.8 * u**2


def _data(nonlinearity=None, seed=0):
    rng = np.random.default_rng(seed)
    A, B, C = chain(DAMPING)
    g = (lambda a: a) if nonlinearity is None else nonlinearity
    u_eq = rng.uniform(-1.6, 1.6, size=(40, 1))
    x_eq = np.linalg.solve(np.eye(4) - A, B @ g(u_eq).T).T
    equilibria = Equilibria(u=u_eq, x=x_eq @ C.T)
    u_train, u_test = inputs(rng, 12, 200), inputs(rng, 5, 200)
    return (equilibria, Trajectories(x=simulate(u_train, DAMPING, nonlinearity), u=u_train, dt=DT),
            Trajectories(x=simulate(u_test, DAMPING, nonlinearity), u=u_test, dt=DT))


@pytest.fixture(scope="module")
def data():
    return _data()


@pytest.fixture(scope="module")
def model(data):
    equilibria, train, _ = data
    return _latent().fit(train, equilibria)


def _latent(**extra):
    return make_predictor("latent_hybrid", **{"order": 4, "block_rows": 3, "anchor__alpha": 1e-12, **extra})


def _relative_error(pred, test):
    return float(np.abs(pred - test.x).max() / np.abs(test.x).max())


# ---------------------------------------------------------------------------- known answers
def test_latent_predictor_recovers_the_input_output_map_and_memoryless_hybrid_cannot(data, model):
    equilibria, train, test = data
    memoryless = make_predictor("hybrid", anchor__alpha=1e-12, residual__alpha=1e-12).fit(train, equilibria)
    x0, U = test.x[:, 0], test.u[:, :-1]
    assert _relative_error(model.rollout(x0, U), test) < 1e-8
    assert _relative_error(memoryless.rollout(x0, U), test) > 1e-2
    # the latent modes are the plant's
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(model.A_))),
                               np.sort(np.abs(np.linalg.eigvals(chain(DAMPING)[0]))), atol=1e-9)
    assert model.shrink_factor_ == 1.0 and model.spectral_radius_ < model.stability_margin
    # the Kalman filter of the exact model predicts every next sample exactly
    assert one_step_rmse(model, test) < 1e-8 < 1e-3 < one_step_rmse(memoryless, test)


def test_zero_dc_gain_makes_the_anchor_the_equilibrium(data, model):
    I = np.eye(model.order_)
    assert np.abs(model.C_ @ np.linalg.solve(I - model.A_, model.B_) + model.D_).max() < 1e-12
    assert np.abs(model.C_ @ np.linalg.solve(I - model.A_, model.c_) + model.e_).max() < 1e-12
    # held long at a constant input, the rollout settles exactly on the anchor's P(u)
    u = np.array([[-1.2], [0.3], [1.5]])
    pred = model.rollout(np.zeros((3, 2)), np.repeat(u[:, None], 3000, axis=1))
    anchor = model.x_scaler_.inverse_transform(model.anchor_.predict(model._norm_u(u)))
    np.testing.assert_allclose(pred[:, -1], anchor, rtol=0, atol=1e-10 * np.abs(anchor).max())


def test_the_prior_drives_a_hammerstein_plant(tmp_path):
    """f(u) = u + 0.8 u^2 before linear dynamics: exact with the prior as the latent input."""
    equilibria, train, test = _data(_f, seed=1)
    x0, U = test.x[:, 0], test.u[:, :-1]
    kw = {"anchor__lift": HermiteLift(2), "stability_margin": 0.999}
    prior = _latent(latent_input="prior", **kw).fit(train, equilibria)
    assert prior.prior_basis_.shape == (2, 1)  # P(u) = G f(u): one direction
    assert _relative_error(prior.rollout(x0, U), test) < 1e-8
    assert _relative_error(_latent(latent_input="input", **kw).fit(train, equilibria).rollout(x0, U), test) > 1e-3
    # the certificate's offset enclosure with a nonlinear lift, and the round trip of the prior's basis
    cert = lyapunov_certificate(prior)
    assert cert.holds and not cert.M_c_exact
    save_predictor(prior, tmp_path / "prior.npz")
    np.testing.assert_array_equal(load_predictor(tmp_path / "prior.npz").rollout(x0, U), prior.rollout(x0, U))


# ---------------------------------------------------------------------------- initial state and filter
def test_rest_before_the_first_sample(model):
    """encode(x) without a past: the steady latent state under the input that holds x at rest."""
    u = np.array([[0.7]])
    x_rest = model.x_scaler_.inverse_transform(model.anchor_.predict(model._norm_u(u)))
    z = model.encode(x_rest)
    np.testing.assert_array_equal(z[:, :2], x_rest)
    # from that rest, holding the same input nothing moves
    pred = model.rollout(x_rest, np.repeat(u[:, None], 50, axis=1))
    np.testing.assert_allclose(pred, np.repeat(x_rest[:, None], 51, axis=1), rtol=0, atol=1e-10)


def test_a_measured_past_starts_the_rollout_mid_motion(data, model):
    _, _, test = data
    k = 120
    past = (test.x[:, :k], test.u[:, :k])
    pred = model.rollout(test.x[:, k], test.u[:, k:-1], past=past)
    assert np.abs(pred - test.x[:, k:]).max() / np.abs(test.x).max() < 1e-6
    # from rest instead, the same start is wrong: the latent state matters
    assert np.abs(model.rollout(test.x[:, k], test.u[:, k:-1]) - test.x[:, k:]).max() / np.abs(test.x).max() > 1e-2
    with pytest.raises(ValueError, match="past must be x_past"):
        model.rollout(test.x[:, k], test.u[:, k:-1], past=(test.x[:, :k], test.u[:, : k - 1]))


def test_the_state_filter_converges_from_a_wrong_latent_state(data, model):
    """The true latent state of the exact model: its open-loop latent sequence from rest."""
    _, _, test = data
    n_x = model.n_x_
    js = model._encode_normalised(test.x[:, 0])
    true = [js[:, n_x:]]
    for k in range(test.u.shape[1] - 1):
        js = model._update(js, model._norm_u(test.u[:, k]))
        true.append(js[:, n_x:])
    f = LatentStateFilter(model)
    rng = np.random.default_rng(3)
    wrong = true[0] + rng.normal(scale=5 * np.abs(true).max(), size=true[0].shape)
    f.reset(test.x[:, 0], latent=wrong)
    errors = [np.abs(f.latent - true[0]).max()]
    for k in range(test.u.shape[1] - 1):
        z = f.update(test.u[:, k], test.x[:, k + 1])
        np.testing.assert_array_equal(z[:, :n_x], test.x[:, k + 1])
        errors.append(np.abs(f.latent - true[k + 1]).max())
    assert errors[0] > 1.0 and errors[-1] < 1e-8 * errors[0]
    assert errors[30] < 1e-2 * errors[0]  # not merely the open-loop decay 0.98^30 = 0.55
    with pytest.raises(ValueError, match="before reset"):
        LatentStateFilter(model).update(test.u[:, 0], test.x[:, 1])


# ---------------------------------------------------------------------------- export, persistence, certificate
def test_the_exported_state_reproduces_the_rollout(data, model):
    _, _, test = data
    assert model.n_z_ == 2 + 4
    x0, U = test.x[:2, 0], test.u[:2, :-1]
    F, H = to_casadi(model), rollout_function(model, U.shape[1])
    assert F.name_in(0) == "z"
    z0 = model.encode(x0)
    np.testing.assert_array_equal(z0[:, :2], x0)
    zk, ys = z0.copy(), [x0]
    for k in range(U.shape[1]):
        zk = np.array(F(zk.T, U[:, k].T)).T
        ys.append(zk[:, :2])
    want = model.rollout(x0, U)
    np.testing.assert_allclose(np.stack(ys, axis=1), want, rtol=0, atol=1e-10 * np.abs(test.x).max())
    np.testing.assert_allclose(np.array(H(z0[0], U[0].T)).T, want[0, 1:], rtol=0, atol=1e-10 * np.abs(test.x).max())
    # one step of the numpy map (from rest) is the Function from encode(x)
    np.testing.assert_allclose(model.step(x0, U[:, 0]), np.array(F(z0.T, U[:, 0].T)).T[:, :2], atol=1e-12)


def test_save_and_load_are_exact(data, model, tmp_path):
    _, _, test = data
    save_predictor(model, tmp_path / "latent.npz")
    loaded = load_predictor(tmp_path / "latent.npz")
    assert isinstance(loaded, LatentAnchoredPredictor) and preset_name(loaded) == "latent_hybrid"
    x0, U = test.x[:, 0], test.u[:, :-1]
    np.testing.assert_array_equal(loaded.rollout(x0, U), model.rollout(x0, U))
    past = (test.x[:, :20], test.u[:, :20])
    np.testing.assert_array_equal(loaded.rollout(test.x[:, 20], U[:, 20:], past=past),
                                  model.rollout(test.x[:, 20], U[:, 20:], past=past))


def test_the_certificate_is_on_the_joint_state(data, model):
    M = model.embedded_state_matrix()
    beta = model.effective_beta
    eig = np.sort(np.abs(np.linalg.eigvals(M)))
    want = np.sort(np.r_[np.full(2, 1 - beta), np.abs(np.linalg.eigvals(model.A_))])
    np.testing.assert_allclose(eig, want, atol=1e-12)
    cert = lyapunov_certificate(model)
    assert cert.holds and cert.M_c_exact and cert.spectral_radius == pytest.approx(model.spectral_radius_, abs=1e-12)
    # the bound holds along a rollout of the normalised joint state
    _, train, _ = data
    js = model._encode_normalised(train.x[:, 0])
    norms = [cert.norm(js)]
    for k in range(train.u.shape[1] - 1):
        js = model._update(js, model._norm_u(train.u[:, k]))
        norms.append(cert.norm(js))
    assert np.all(np.array(norms).T <= cert.bound_at(np.arange(len(norms)), norms[0][:, None]) + 1e-9)
    with pytest.raises(ValueError, match="Prop. 1 covers memoryless"):
        model.certificate()


def test_an_unstable_fit_is_projected_into_the_margin(data):
    """A margin below the plant's modes (0.980): the projection scales them onto it, reports the
    shrink, keeps the zero DC gain, and the certificate holds."""
    equilibria, train, _ = data
    p = _latent(stability_margin=0.95).fit(train, equilibria)
    assert p.spectral_radius_fit_ == pytest.approx(np.abs(np.linalg.eigvals(chain(DAMPING)[0])).max(), abs=1e-9)
    assert p.spectral_radius_ == pytest.approx(0.95, abs=1e-9)
    assert p.shrink_factor_ == pytest.approx(0.95 / p.spectral_radius_fit_, rel=1e-12)
    I = np.eye(4)
    assert np.abs(p.C_ @ np.linalg.solve(I - p.A_, p.B_) + p.D_).max() < 1e-12
    assert lyapunov_certificate(p).holds and certify(p)["holds"]
    # scaled by more than MIN_PROJECTION allows (0.9 / 0.980): reported as not certified
    q = _latent(stability_margin=0.9).fit(train, equilibria)
    assert q.shrink_factor_ < MIN_PROJECTION and lyapunov_certificate(q).holds
    assert not certify(q)["holds"] and "scaled by" in certify(q)["refused"]


@pytest.mark.parametrize("settings", [{"output_fit": "projection"}, {"output_rank": 2}, {"output_rank": 2, "block_rows": 2}],
                         ids=["projection", "output-rank", "output-rank-2-rows"])
def test_other_fits_of_the_output_equation_are_exact_too(data, settings):
    """Noise-free data: the one-step fit on the projection's states and a projection that sees
    the residual's principal directions recover the plant as the rollout fit does."""
    equilibria, train, test = data
    p = _latent(**settings).fit(train, equilibria)
    assert _relative_error(p.rollout(test.x[:, 0], test.u[:, :-1]), test) < 1e-8


def test_a_saved_model_that_is_not_stable_is_refused(model):
    arrays = model.get_arrays()
    bad = make_predictor("latent_hybrid", order=4, block_rows=3)
    with pytest.raises(ValueError, match="'latent/A': spectral radius >= 1"):
        bad.set_arrays({**arrays, "latent/A": 1.5 * arrays["latent/A"]}, 2, 1)
    with pytest.raises(ValueError, match="nonzero entries on constant"):
        bad.set_arrays({**arrays, "state/varying": np.array([1, 0])}, 2, 1)


def test_project_spectrum_keeps_the_stable_modes():
    A = np.diag([1.2, 0.5, -0.3])
    out, shrink = project_spectrum(A, 0.9)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(out).real), [-0.3, 0.5, 0.9], atol=1e-12)
    assert shrink == pytest.approx(0.75)
    same, one = project_spectrum(np.diag([0.5, 0.2]), 0.9)
    assert one == 1.0 and np.array_equal(same, np.diag([0.5, 0.2]))


# ---------------------------------------------------------------------------- selection, control, errors
def test_order_is_chosen_by_rollout_validation(data):
    """Orders 2 and 6 under- and over-fit the order-4 plant; the rollout criterion picks 4."""
    equilibria, train, _ = data
    fit, val = Trajectories(x=train.x[:8], u=train.u[:8], dt=DT), Trajectories(x=train.x[8:], u=train.u[8:], dt=DT)
    result = select_hyperparameters("latent_hybrid", {"order": [2, 4]}, equilibria=equilibria, train=fit,
                                    validation=val, fixed={"block_rows": 3, "anchor__alpha": 1e-12}, criterion="rollout")
    assert result.best_params["order"] == 4 and result.best_score < 1e-8 < result.table[0][1]


def test_the_mpc_drives_the_plant_with_the_latent_model(data, model):
    """The joint map is affine: the condensed QP. The controller's estimator updates the latent
    state with the model's Kalman filter (``correct``); the model being exact, the disturbance
    estimate stays zero and the loop settles on the target."""
    assert is_affine(model)
    A, B, C = chain(DAMPING)
    target = np.array([0.05])
    ctl = MPController(model, [0], -3.0, 3.0)
    assert ctl.method == "qp"
    xi = np.zeros(4)
    for _ in range(600):
        u = ctl.solve(xi @ C.T, target).u
        xi = A @ xi + B @ u
    assert abs((C @ xi)[0] - target[0]) < 1e-8
    assert np.abs(ctl.disturbance).max() < 1e-10


def test_bad_settings_are_named(data):
    equilibria, train, _ = data
    with pytest.raises(ValueError, match="needs an equilibrium anchor"):
        LatentAnchoredPredictor().fit(train, equilibria)
    with pytest.raises(ValueError, match="needs an equilibrium anchor"):
        LatentAnchoredPredictor(OneStepPrior(function=None)).fit(train, equilibria)
    with pytest.raises(ValueError, match="prior_rank=2 is for latent_input='prior'"):
        _latent(prior_rank=2).fit(train, equilibria)
    with pytest.raises(ValueError, match="order=9 exceeds the 6 rows"):
        _latent(order=9).fit(train, equilibria)
    with pytest.raises(ValueError, match="needs equilibria"):
        _latent().fit(train)
    with pytest.raises(ValueError, match="past= is for models with memory"):
        make_predictor("hybrid").fit(train, equilibria).rollout(train.x[:, 0], train.u[:, :-1],
                                                                past=(train.x[:, :1], train.u[:, :1]))
    assert isinstance(make_predictor("latent_neural_hybrid"), LatentAnchoredPredictor)
    assert isinstance(make_predictor("latent_hybrid").anchor, EquilibriumPrior)
