"""Residual-Koopman baselines (Bruder, Bombara & Wood, IJRR 2025) and DMDc.

* exact recovery of a linear plant x+ = A x + B u by every baseline (rollout error < 1e-10);
* the direct-encoding K_p and EDMD K_d on [17]'s Van der Pol protocol against the figures in
  shared/notes/koopman.md (physics-only error ~0.386, data-only error ~0.94 -> ~0.22 for
  m = 300 -> 1100);
* divergence handling and bad-input errors.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import logm
from sklearn.exceptions import NotFittedError

from anchortools import Trajectories
from anchortools.core._validation import InvalidParameterError
from anchortools.models.baselines import DMDc, DirectEncodingKoopman, EDMDKoopman, ResidualKoopman
from anchortools.models.baselines.koopman import lift_time_derivative
from anchortools.models.features import HermiteLift, IdentityLift, Lift, QuadraticLift
from conftest import LinearPlant
from fmu_models import VanDerPol, VanDerPolParams
from fmu_models.van_der_pol import MU_TEMPLATE

DT = 0.02
PLANT = LinearPlant(np.array([[0.95, 0.1], [-0.2, 0.9]]), np.array([[0.0], [0.5]]))
A, B = PLANT.A, PLANT.B


def linear_data(A, B, n_traj=4, T=101, seed=0):
    return LinearPlant(A, B).trajectories(n_traj, T, seed, dt=DT)


def linear_rollout(A, B, x0, u):
    return LinearPlant(A, B).simulate(x0, u)


def continuous_template(A, B, dt):
    """(A_c, B_c) whose zero-order-hold discretisation over dt is exactly (A, B)."""
    n_x, n_u = B.shape
    M = np.zeros((n_x + n_u, n_x + n_u))
    M[:n_x, :n_x], M[:n_x, n_x:], M[n_x:, n_x:] = A, B, np.eye(n_u)
    L = np.real(logm(M)) / dt
    return L[:n_x, :n_x], L[:n_x, n_x:]


def linear_field(Ac, Bc):
    return lambda x, u: x @ Ac.T + u @ Bc.T


@pytest.fixture(scope="module")
def test_inputs():
    rng = np.random.default_rng(7)
    return rng.uniform(-2, 2, (3, 2)), rng.uniform(-1, 1, (3, 200, 1))


def _max_rollout_error(model, x0, u, A=A, B=B):
    pred = model.rollout(x0, u)
    assert pred.shape == (x0.shape[0], u.shape[1] + 1, x0.shape[1])
    np.testing.assert_array_equal(pred[:, 0], x0)
    return np.abs(pred - linear_rollout(A, B, x0, u)).max()


# ---------------------------------------------------------------------------- exact linear recovery
# EDMD/DMDc fit every lifted row separately, so the state rows are exact for any lift that contains
# x (the rollout only reads those rows). The direct encoding is exact only when the lifted span is
# invariant under the template generator AND the projection is a true least-squares projection:
# with an input, the identity lift (x, u) (Hermite terms of degree >= 2 produce x*u products
# outside the span) and gram="full" (the diagonal Gram of [17] ignores the Monte Carlo
# non-orthogonality); without input, Hermite polynomials of any degree are invariant.
@pytest.mark.parametrize("model", [
    EDMDKoopman(lift=HermiteLift(3)),
    EDMDKoopman(lift=IdentityLift()),
    EDMDKoopman(lift=QuadraticLift()),
    DMDc(),
    DMDc(rank=3),
], ids=["edmd-hermite3", "edmd-identity", "edmd-quadratic", "dmdc", "dmdc-rank3"])
def test_data_models_recover_linear_plant(model, test_inputs):
    model.fit(linear_data(A, B))
    assert _max_rollout_error(model, *test_inputs) < 1e-10
    if isinstance(model, DMDc):
        np.testing.assert_allclose(model.A_, A, atol=1e-12)
        np.testing.assert_allclose(model.B_, B, atol=1e-12)


def test_direct_encoding_recovers_linear_plant(test_inputs):
    Ac, Bc = continuous_template(A, B, DT)
    kp = DirectEncodingKoopman(linear_field(Ac, Bc), lift=IdentityLift(), state_box=([-2, -2], [2, 2]),
                               input_box=([-1], [1]), n_samples=2000, gram="full", dt=DT).fit()
    assert _max_rollout_error(kp, *test_inputs) < 1e-10
    np.testing.assert_allclose(kp.koopman_[:2], np.hstack([A, B]), atol=1e-12)
    assert kp.spectral_radius_ == pytest.approx(1.0)  # the held input's eigenvalue
    # fitting from data takes dt (and the sizes) from the trajectories
    kp2 = DirectEncodingKoopman(linear_field(Ac, Bc), lift="identity", state_box=(-2, 2), input_box=(-1, 1),
                                n_samples=2000, gram="full").fit(linear_data(A, B))
    assert kp2.dt_ == DT and _max_rollout_error(kp2, *test_inputs) < 1e-10


def test_direct_encoding_hermite_exact_for_autonomous_linear_plant():
    Bz = np.zeros((2, 1))
    Ac, _ = continuous_template(A, Bz, DT)
    kp = DirectEncodingKoopman(linear_field(Ac, Bz), lift=HermiteLift(3), state_box=([-2, -2], [2, 2]),
                               input_box=([0], [1]), n_samples=5000, gram="full", dt=DT).fit()
    x0 = np.random.default_rng(3).uniform(-2, 2, (4, 2))
    assert _max_rollout_error(kp, x0, np.ones((4, 200, 1)), B=Bz) < 1e-10


@pytest.mark.parametrize("mode", ["faithful", "paper_described"])
def test_residual_recovers_linear_plant_from_wrong_template(mode, test_inputs):
    # template with 30 % too much stiffness and damping and half the input gain
    Ac, Bc = continuous_template(A, B, DT)
    prior = DirectEncodingKoopman(linear_field(1.3 * Ac, 0.5 * Bc), lift=IdentityLift(), state_box=(-2, 2),
                                  input_box=(-1, 1), n_samples=2000, gram="full")
    kwargs = {"ridge": 0.0} if mode == "paper_described" else {}
    kc = ResidualKoopman(prior, mode=mode, **kwargs).fit(linear_data(A, B))
    assert kc.gamma_ == pytest.approx(1.0, abs=1e-9)
    assert _max_rollout_error(kc, *test_inputs) < 1e-10
    assert _max_rollout_error(kc.data_model_, *test_inputs) < 1e-10  # K_d alone
    assert _max_rollout_error(kc.prior_, *test_inputs) > 1e-2  # K_p alone is wrong
    # an explicit validation set gives the same answer
    kv = ResidualKoopman(prior, mode=mode, **kwargs).fit(linear_data(A, B), validation=linear_data(A, B, seed=5))
    assert _max_rollout_error(kv, *test_inputs) < 1e-10
    info = kc.summary()
    assert info["mode"] == mode and info["gamma"] == kc.gamma_ and np.isfinite(info["spectral_radius_Kp"])


def test_lift_time_derivative_exact_for_hermite():
    lift = HermiteLift(6).fit_width(2)
    rng = np.random.default_rng(0)
    x, v = rng.uniform(-10, 10, (500, 2)), rng.uniform(-100, 100, (500, 2))
    d = lift_time_derivative(lift, x, v, 6)
    # features 0, 1 are x1, x2; feature 2 is H_2(x1)/2 = 2 x1^2 - 1, feature 3 is H_1(x1) H_1(x2)/2 = 2 x1 x2
    np.testing.assert_allclose(d[:, :2], v, rtol=0, atol=1e-10)  # |v| up to 100
    np.testing.assert_allclose(d[:, 2], 4 * x[:, 0] * v[:, 0], rtol=1e-10)
    np.testing.assert_allclose(d[:, 3], 2 * (v[:, 0] * x[:, 1] + x[:, 0] * v[:, 1]), rtol=1e-10)


# ---------------------------------------------------------------------------- Van der Pol, [17]'s protocol
#: mu of [17]'s nine "real" systems (notes, section 1.4).
MUS_17 = (0.0112, 0.9416, 0.6899, 0.0396, 0.4231, 0.2097, 0.3028, 0.8398, 0.2220)


def vdp_protocol_errors(seed, modes=("faithful",), mus=MUS_17, sigma=0.025):
    """[17]'s Van der Pol protocol with freshly simulated data.

    Per system: 10 trials of 10 s (501 samples, dt 0.02) from x0 ~ U[-1, 1]^2 with noise
    N(0, sigma^2) on every sample but x0, a dummy input u = 1. Training with ii = 1..9 trials: the
    first 300 samples of trial 1 plus the first 100 of trials 2..ii (m = 300..1100 snapshots).
    Validation: the first 300 samples of trial 10, scored by the mean Euclidean error of the open-
    loop rollout against the noisy samples. Returns {model: array (n_systems, 9)}.
    """
    rng = np.random.default_rng(seed)
    template = VanDerPol(VanDerPolParams(mu=MU_TEMPLATE, input_gain=0.0))
    kp = DirectEncodingKoopman(template.rhs_function(), template.param_vector(), lift=HermiteLift(3),
                               state_box=(-2.5, 2.5), input_box=(0.0, 1.0), n_samples=10_000, dt=DT,
                               random_state=seed).fit()
    errors = {k: np.zeros((len(mus), 9)) for k in ("K_p", "K_d") + tuple(modes)}
    ones = lambda n: np.ones((1, n, 1))  # noqa: E731
    for s, mu in enumerate(mus):
        plant = VanDerPol(VanDerPolParams(mu=mu, input_gain=0.0), dt=DT)
        trials = []
        for _ in range(10):
            x = plant.simulate(np.ones((501, 1)), rng.uniform(-1, 1, 2)).x
            x[1:] += sigma * rng.standard_normal(x[1:].shape)
            trials.append(x)
        val = trials[9][:300]
        for ii in range(1, 10):
            data = [Trajectories(trials[0][None, :300], ones(300), DT)]
            data += [Trajectories(trials[j][None, :100], ones(100), DT) for j in range(1, ii)]
            models = {"K_p": kp, "K_d": EDMDKoopman(lift=HermiteLift(3)).fit(data)}
            for mode in modes:
                models[mode] = ResidualKoopman(kp, mode=mode).fit(data)
            for name, model in models.items():
                pred = model.rollout(val[None, 0], ones(299))[0]
                with np.errstate(over="ignore"):  # a divergent-but-finite rollout
                    errors[name][s, ii - 1] = np.mean(np.linalg.norm(pred - val, axis=1))
    return errors, kp


def test_vdp_direct_encoding_and_edmd_match_notes():
    """Notes (their reimplementation on [17]'s own data): K_p 0.386 for every m; K_d 0.939 at
    m = 300 falling to 0.219 at m = 1100; K_c between. Measured here with fresh data, data seeds
    0..5: K_p 0.36-0.41; K_d 1.07-1.41 at m = 300 (one seed had a divergent rollout for one
    system) and 0.13-0.29 at m = 1100; faithful K_c 0.32-0.60 at m = 300, 0.11-0.24 at m = 1100.
    Tolerances below cover that spread (seed 2 is tested; the slow test pools seeds 1-5).
    Pooled over seeds 0..5 (mean over systems, then seeds), m = 300, 400, ..., 1100:
    K_p 0.381 (all m); K_d 1.20 0.77 0.51 0.34 0.30 0.26 0.24 0.22 0.21;
    K_c faithful 0.40 0.44 0.42 0.31 0.28 0.26 0.22 0.20 0.19;
    K_c paper_described 0.40 0.44 0.45 0.32 0.33 0.29 0.28 0.25 0.24."""
    errors, kp = vdp_protocol_errors(seed=2)
    p, d, c = (errors[k].mean(axis=0) for k in ("K_p", "K_d", "faithful"))
    assert np.ptp(p) == 0  # the physics model does not see data
    assert 0.30 < p[0] < 0.45, p
    assert 0.6 < d[0] < 1.6, d
    assert 0.10 < d[-1] < 0.35, d
    assert d[-1] < 0.4 * d[0] and d[:3].mean() > 1.5 * d[-3:].mean(), d
    assert c[0] < 0.7 * d[0] and c[-1] < p[0], (c, p, d)
    assert 0.99 < kp.spectral_radius_ < 1.02


@pytest.mark.slow
def test_vdp_protocol_pooled_over_seeds_slow():
    runs = [vdp_protocol_errors(seed, modes=("faithful", "paper_described"))[0] for seed in range(1, 6)]
    mean = {k: np.mean([np.nanmean(r[k], axis=0) for r in runs], axis=0) for k in runs[0]}
    p, d, c = mean["K_p"], mean["K_d"], mean["faithful"]
    assert abs(p[0] - 0.386) < 0.05, p
    assert abs(d[0] - 0.939) < 0.45 and abs(d[-1] - 0.219) < 0.08, d
    assert np.all(np.diff(d) < 0.05), d  # monotone up to noise
    assert c[0] < d[0] and c[-1] < p[0], c
    assert mean["paper_described"][0] < d[0], mean["paper_described"]


# ---------------------------------------------------------------------------- divergence, interface
def test_rollout_marks_divergence_with_nan():
    model = DMDc().fit(linear_data(2.0 * np.eye(2), B))
    x0 = np.array([[0.0, 0.0], [1.0, 1.0]])
    u = np.zeros((2, 1500, 1))
    pred = model.rollout(x0, u)
    assert np.isfinite(pred[0]).all() and np.all(pred[0] == 0)
    finite = np.isfinite(pred[1]).all(axis=1)
    first_bad = int(np.argmin(finite))
    assert 1000 < first_bad < 1100 and np.isnan(pred[1, first_bad:]).all() and finite[:first_bad].all()
    # a Hermite model overflows much earlier, without warnings or exceptions
    kd = EDMDKoopman(lift=HermiteLift(3)).fit(linear_data(1.5 * np.eye(2), B, T=15))
    with np.errstate(all="raise"):
        out = kd.rollout(x0, u)
    assert np.isnan(out[1, -1]).all() and np.isfinite(out[1, 1]).all()


def test_step_matches_rollout_and_reports_attributes():
    kc = ResidualKoopman(DirectEncodingKoopman(VanDerPol(VanDerPolParams(input_gain=0.0)).rhs_function(),
                                               [MU_TEMPLATE, 0.0], n_samples=2000)).fit(
        linear_data(A, B, T=60))
    x0, u = np.array([[0.1, -0.2], [0.3, 0.0]]), np.full((2, 3, 1), 0.5)
    r = kc.rollout(x0, u)
    np.testing.assert_allclose(kc.step(x0, u[:, 0]), r[:, 1], rtol=1e-13)
    assert kc.n_features_ == 10 and kc.koopman_.shape == (10, 10)
    assert 0 <= kc.gamma_ <= 1 and np.isfinite(kc.prior_spectral_radius_)
    assert kc.n_fit_pairs_ + kc.n_validation_pairs_ == 4 * 59


def test_bad_input_errors():
    data = linear_data(A, B)
    Ac, Bc = continuous_template(A, B, DT)
    prior = DirectEncodingKoopman(linear_field(Ac, Bc), lift=IdentityLift(), input_box=(-1, 1))
    with pytest.raises(ValueError, match="'mode' parameter of ResidualKoopman must be one of 'faithful', 'paper_described'"):
        ResidualKoopman(prior, mode="exact").fit(data)
    with pytest.raises(InvalidParameterError, match="'ridge' parameter of EDMDKoopman must be a number in"):
        EDMDKoopman(ridge=-1.0).fit(data)
    with pytest.raises(InvalidParameterError, match="'ridge' parameter of ResidualKoopman"):
        ResidualKoopman(prior, mode="paper_described", ridge=[1e-3, -1.0]).fit(data)
    with pytest.raises(ValueError, match="ridge applies to mode='paper_described' only"):
        ResidualKoopman(prior, mode="faithful", ridge=1e-3).fit(data)
    with pytest.raises(InvalidParameterError, match="'gamma_grid' parameter of ResidualKoopman"):
        ResidualKoopman(prior, mode="paper_described", gamma_grid=[0.5, -1]).fit(data)
    with pytest.raises(ValueError, match="rank must be an integer"):
        DMDc(rank=5).fit(data)
    with pytest.raises(InvalidParameterError, match="'rank' parameter of DMDc"):
        DMDc(rank=0).fit(data)
    with pytest.raises(ValueError, match="either rank truncation or ridge"):
        DMDc(rank=2, ridge=1e-3).fit(data)
    with pytest.raises(InvalidParameterError, match="'validation_fraction' parameter of ResidualKoopman"):
        ResidualKoopman(prior, validation_fraction=1.0).fit(data)
    with pytest.raises(InvalidParameterError, match="'prior' parameter of ResidualKoopman"):
        ResidualKoopman(EDMDKoopman()).fit(data)
    with pytest.raises(InvalidParameterError, match="'lift' parameter of EDMDKoopman"):
        EDMDKoopman(lift=3).fit(data)
    with pytest.raises(ValueError, match="'weight' parameter of DirectEncodingKoopman must be"):
        DirectEncodingKoopman(linear_field(Ac, Bc), weight="gauss", dt=DT).fit(data)
    with pytest.raises(ValueError, match="state_box needs finite bounds"):
        DirectEncodingKoopman(linear_field(Ac, Bc), state_box=(1, -1)).fit(data)
    with pytest.raises(ValueError, match="cannot infer n_x"):
        DirectEncodingKoopman(linear_field(Ac, Bc), dt=DT).fit()
    with pytest.raises(ValueError, match="dt is unknown"):
        DirectEncodingKoopman(VanDerPol().rhs_function(), [1.0, 1.0]).fit()
    with pytest.raises(ValueError, match="pass vector_field_params"):
        DirectEncodingKoopman(VanDerPol().rhs_function(), dt=DT).fit()
    with pytest.raises(TypeError, match="'vector_field' parameter of DirectEncodingKoopman must be a callable"):
        DirectEncodingKoopman("f", dt=DT).fit(data)
    with pytest.raises(ValueError, match="first n_x=2 features"):
        EDMDKoopman(lift=HermiteLift(3, columns=[1])).fit(data)
    with pytest.raises(ValueError, match="polynomial lift"):
        DirectEncodingKoopman(linear_field(Ac, Bc), lift=_NonPolynomialLift(), input_box=(-1, 1)).fit(data)
    with pytest.raises(ValueError, match="EDMDKoopman.fit needs trajectories=Trajectories"):
        EDMDKoopman().fit(np.zeros((2, 10, 2)))
    with pytest.raises(ValueError, match="validation data disagree"):
        ResidualKoopman(prior).fit(data, validation=linear_data(A, np.zeros((2, 2))))
    with pytest.raises(ValueError, match="validation data: ResidualKoopman.fit needs trajectories"):
        ResidualKoopman(prior).fit(data, validation=data.x)
    with pytest.raises(TypeError, match="unexpected keyword argument 'validation'"):
        EDMDKoopman().fit(data, validation=data)
    with pytest.raises(ValueError, match="no training deviations"):
        DirectEncodingKoopman(linear_field(Ac, Bc), lift=IdentityLift(), state_box=([-2, -2], [2, 2]),
                              input_box=([-1], [1]), n_samples=100, dt=DT).fit().score(data)
    for model in (EDMDKoopman(), DMDc(), ResidualKoopman(prior), prior):
        with pytest.raises(NotFittedError):
            model.rollout(np.zeros((1, 2)), np.zeros((1, 5, 1)))
        with pytest.raises(NotFittedError):
            model.step(np.zeros((1, 2)), np.zeros((1, 1)))
    model = EDMDKoopman().fit(data)
    with pytest.raises(ValueError, match="x has 2 rows but u has 3"):
        model.rollout(np.zeros((2, 2)), np.zeros((3, 5, 1)))
    with pytest.raises(ValueError, match=r"x: expected trailing shape \(2,\)"):
        model.rollout(np.zeros((2, 3)), np.zeros((2, 5, 1)))
    with pytest.raises(ValueError, match=r"u: expected trailing shape \(1,\)"):
        model.step(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="NaN or infinity"):
        model.rollout(np.array([[np.nan, 0.0]]), np.zeros((1, 5, 1)))
    with pytest.raises(ValueError, match="NaN or infinity"):
        model.step(np.zeros((1, 2)), np.array([[np.inf]]))
    with pytest.raises(ValueError, match="expected 3 dimensions"):
        model.rollout(np.zeros((2, 2)), np.zeros((2, 1)))
    np.testing.assert_allclose(model.step(np.ones(2), np.ones(1)), model.step(np.ones((1, 2)), np.ones((1, 1)))[0])
    x = data.x.copy()
    x[0, 3, 0] = np.nan  # Trajectories drops (and counts) the trajectory; the fit still works
    assert EDMDKoopman().fit(Trajectories(x, data.u, DT)).n_pairs_ == 3 * 100


class _NonPolynomialLift(Lift):
    """phi(x) = [x, sin(x1)]: starts with the state but is not polynomial."""

    def __init__(self, columns=None):
        self.columns = columns

    def _fit_columns(self, d_sel):
        self.n_output_features_ = d_sel + 1

    def _transform_selected(self, Zs):
        return np.hstack([Zs, np.sin(Zs[:, :1])])


@pytest.mark.slow
def test_pendulum_cart_direct_encoding_slow():
    """[17]'s pendulum-cart prior: Hermite degree 6 (27 + 1 features), 1e6 Monte Carlo samples over
    x in [-10, 10]^2, u in [-10, 10], template m = 0.9, M = 1.1, c = 1.0. The notes report
    max |eig| = 1.0 and a finite 30 s ramp rollout. Measured (seeds 0, 1, 2): max |eig| 1.0079,
    1.0000, 1.0000; under ramps |F| <= 1 (waypoints every 2 s) 10, 8 and 10 of 10 rollouts of 30 s
    stay finite (median mean-error 0.35, 0.25, 0.35); under |F| <= 10 only 4-10 of 10 do."""
    from fmu_models import PendulumCart

    template, true = PendulumCart.template(), PendulumCart.true()
    kp = DirectEncodingKoopman(template.rhs_function(), template.param_vector(), lift=HermiteLift(6),
                               state_box=(-10, 10), input_box=(-10, 10), n_samples=1_000_000, dt=DT,
                               random_state=2).fit()
    assert kp.n_features_ == 28
    assert abs(kp.spectral_radius_ - 1.0) < 0.01
    rng = np.random.default_rng(0)
    t, tw = np.arange(1501) * DT, np.arange(0, 32, 2.0)
    u = np.stack([np.interp(t, tw, rng.uniform(-1, 1, tw.size)) for _ in range(10)])[:, :, None]
    x0 = np.stack([rng.uniform(-np.pi / 2, 0, 10), np.zeros(10)], axis=1)
    truth = true.simulate_batch(u, x0)
    pred = kp.rollout(x0, u[:, :-1])
    finite = np.isfinite(pred).all(axis=(1, 2))
    assert finite.sum() >= 8
    err = np.mean(np.linalg.norm(pred[finite] - truth[finite], axis=2), axis=1)
    assert np.median(err) < 0.6
