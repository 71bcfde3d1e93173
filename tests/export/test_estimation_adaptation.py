"""Estimation that tolerates model error and online adaptation -- known answers on linear plants.

* The disturbance filter gain chosen from data (export.estimation): on a plant whose step
  response overshoots and whose static gain is 30 % above the model's, the FIR estimate of
  ``G_plant - G_model`` recovers that 0.3 (to 0.02), the chosen gain's loop is stable and
  offset-free (1e-8) and the hand-set 0.2 diverges, as the loop analysis predicts.
* The feed-forward-consistent reference (ControllerConfig.feedforward_error): with a 30 % gain
  error, tracking a sine with the exact feed-forward is several times better than with the
  constant-disturbance reference, and a constant target stays offset-free under a bias (1e-9).
* RLS adaptation (export.adaptation): after a 50 % input-gain change the adapted model's
  one-step error falls below 1e-6 of its first value, the loop without a disturbance model
  reaches the target (1e-6) where the fixed model leaves an offset (> 1e-2), the certificate
  (spectral radius) holds after every update, and two runs are identical.
"""

import copy

import casadi as ca
import numpy as np
import pytest

from anchortools import make_predictor
from export import ControllerConfig, DisturbanceEstimator, MPController, TrackingWeights
from export.adaptation import AdaptiveController, ResidualRLS
from export.estimation import disturbance_filter_gain


class Linear:
    """``z+ = A z + B u``, ``x = z`` (a CasadiForm model)."""

    def __init__(self, A, B):
        self.A, self.B = np.asarray(A, float), np.asarray(B, float)
        self.n_z_, self.n_u_ = self.A.shape[0], self.B.shape[1]

    def casadi_step(self, z, u):
        return ca.mtimes(ca.DM(self.A), z) + ca.mtimes(ca.DM(self.B), u)

    def casadi_output(self, z):
        return z

    def encode(self, x, past=None):
        return np.atleast_2d(x)


def overshooting_plant(gain=1.3, w=0.5, zeta=0.15):
    """Second-order plant (A (2, 2), b (2,), c (2,)), damping 0.15, static gain ``gain``."""
    r, th = np.exp(-zeta * w), w * np.sqrt(1 - zeta**2)
    A = np.array([[2 * r * np.cos(th), -r**2], [1.0, 0.0]])
    b, c = np.array([1.0, 0.0]), np.array([1.0, 0.0])
    return A, b * gain / (c @ np.linalg.solve(np.eye(2) - A, b)), c


def scalar_config(gain, **kw):
    return ControllerConfig(horizon=10, weights=TrackingWeights(r=1e-2, s=1e-3, y_scale=(1.0,), u_scale=(1.0,)),
                            target="steady_state", terminal="lyapunov",
                            estimator=DisturbanceEstimator("parallel", gain=gain), **kw)


def scalar_loop(ctl, plant, reference, steps, u_ref=None, bias=0.0):
    A, b, c = plant
    x, errors = np.zeros(2), []
    for k in range(steps):
        r = reference(k)
        res = ctl.solve(np.array([c @ x]), r, u_ref=None if u_ref is None else u_ref(k))
        x = A @ x + b * (res.u[0] + bias)
        errors.append(float(c @ x - np.ravel(r)[0]))  # row 0 is the target of this output
    return np.abs(errors)


# ---------------------------------------------------------------------------- the filter gain from data
@pytest.fixture(scope="module")
def gain_case():
    model = Linear([[0.8]], [[0.2]])  # gain 1, first order, no overshoot
    plant = overshooting_plant(1.3)
    rng = np.random.default_rng(0)
    U = np.repeat(rng.uniform(-1, 1, (4, 20, 1)), 10, axis=1)
    U[:, :10] = 0.0  # the data start at rest
    X = np.zeros((4, 200, 1))
    for i in range(4):
        x = np.zeros(2)
        for k in range(199):
            x = plant[0] @ x + plant[1] * U[i, k, 0]
            X[i, k + 1, 0] = plant[2] @ x
    return model, plant, X, U


def test_the_chosen_filter_gain_is_stable_and_offset_free_where_a_hand_set_one_diverges(gain_case):
    model, plant, X, U = gain_case
    ctl = MPController(model, [0], -5.0, 5.0, scalar_config(1.0))
    g, fir = disturbance_filter_gain(ctl, X, U)
    assert abs(fir.static_gain()[0, 0] - 0.3) < 0.02  # the known static-gain error
    K = ctl.target.disturbance_map()
    assert 0.03 < g < 0.1
    assert fir.loop_radius(K, g, 2.0) < 1 < fir.loop_radius(K, 0.2, 1.0)  # the analysis: 0.2 is unstable
    chosen = scalar_loop(MPController(model, [0], -5.0, 5.0, scalar_config(g)), plant, lambda k: np.array([0.5]), 600)
    assert chosen[-100:].max() < 1e-6 and chosen[-1] < 1e-8  # stable and offset-free
    hand_set = scalar_loop(MPController(model, [0], -5.0, 5.0, scalar_config(0.2)), plant, lambda k: np.array([0.5]), 600)
    assert hand_set[-100:].max() > 1.0  # the loop diverges


def test_the_filter_gain_needs_a_target_calculation(gain_case):
    model, _, X, U = gain_case
    ctl = MPController(model, [0], -5.0, 5.0, ControllerConfig(horizon=5, estimator=DisturbanceEstimator("parallel")))
    with pytest.raises(ValueError, match="target"):
        disturbance_filter_gain(ctl, X, U)


# ---------------------------------------------------------------------------- the feed-forward-consistent reference
def test_the_feedforward_error_reference_tracks_a_moving_target_with_a_gain_error():
    """Model gain 1, plant gain 1.3, same pole: u_ff = r / 1.3 is the plant's exact static inverse."""
    model = Linear([[0.8]], [[0.2]])
    A, b, c = np.array([[0.8, 0.0], [0.0, 0.0]]), np.array([0.26, 0.0]), np.array([1.0, 0.0])
    N, period = 10, 200
    r = lambda k: np.sin(2 * np.pi * (k + 1 + np.arange(N)) / period)[:, None]  # noqa: E731
    u_ff = lambda k: r(k) / 1.3  # noqa: E731
    rmse = {}
    for flag in (False, True):
        cfg = ControllerConfig(horizon=N, weights=TrackingWeights(r=0.1, s=1e-3, y_scale=(1.0,), u_scale=(1.0,)),
                               target="steady_state", terminal="lyapunov", feedforward_error=flag,
                               estimator=DisturbanceEstimator("parallel", gain=0.05))
        err = scalar_loop(MPController(model, [0], -5.0, 5.0, cfg), (A, b, c), r, 600, u_ref=u_ff)
        rmse[flag] = float(np.sqrt(np.mean(err[200:] ** 2)))
    assert rmse[True] < 0.25 * rmse[False]
    # a constant target with a bias: still offset-free
    cfg = ControllerConfig(horizon=N, weights=TrackingWeights(r=10.0, s=1e-3, y_scale=(1.0,), u_scale=(1.0,)),
                           target="steady_state", terminal="lyapunov", feedforward_error=True,
                           estimator=DisturbanceEstimator("parallel", gain=0.2))
    err = scalar_loop(MPController(model, [0], -5.0, 5.0, cfg), (A, b, c), lambda k: np.full((N, 1), 0.5), 400,
                      u_ref=lambda k: np.full((N, 1), 0.5 / 1.3), bias=0.05)
    assert err[-1] < 1e-9


def test_feedforward_error_needs_the_parallel_model_and_a_target():
    with pytest.raises(ValueError, match="feedforward_error"):
        ControllerConfig(feedforward_error=True, target="steady_state")
    with pytest.raises(ValueError, match="feedforward_error"):
        ControllerConfig(feedforward_error=True, estimator=DisturbanceEstimator("parallel"))


# ---------------------------------------------------------------------------- RLS adaptation
@pytest.fixture(scope="module")
def fitted_hybrid(linear_data):
    equilibria, train = linear_data
    return make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10, clip_x=None, clip_u=None).fit(
        equilibria=equilibria, trajectories=train)


def _adaptive_loop(model, plant_A, plant_B, target, steps, adapt, features="input", margin=None):
    m = copy.deepcopy(model)
    cfg = ControllerConfig(horizon=10, weights=TrackingWeights(r=1e-2), target="steady_state", estimator=DisturbanceEstimator(None))
    ctl = MPController(m, [0, 1], -1.0, 1.0, cfg)
    loop = AdaptiveController(ctl, ResidualRLS(m, forgetting=1.0, features=features, initial_covariance=1e8,
                                               max_step=1.0, stability_margin=margin)) if adapt else ctl
    radii, x = [], np.zeros(plant_A.shape[0])
    rng = np.random.default_rng(3)
    for k in range(steps):
        res = loop.solve(x, target)
        u = res.u + (0.05 * rng.uniform(-1, 1, 2) if k < steps // 2 else 0.0)  # probing, then none
        if adapt:
            loop._last = (x, u.copy())  # the input applied (probe included) is what the RLS sees
        x = plant_A @ x + plant_B @ u
        if adapt and loop.rls.radius is not None:
            radii.append(loop.rls.radius)
    return x, loop, radii


def test_rls_adaptation_removes_the_offset_of_a_gain_change(fitted_hybrid, linear_plant):
    target = (linear_plant.M @ np.array([0.3, -0.2]))[:2]
    B_new = 1.5 * linear_plant.B  # the plant's input gain changed by 50 %
    x_fixed, _, _ = _adaptive_loop(fitted_hybrid, linear_plant.A, B_new, target, 200, adapt=False)
    assert np.abs(x_fixed[:2] - target).max() > 1e-2  # the fixed model (no disturbance model) leaves an offset
    x, loop, _ = _adaptive_loop(fitted_hybrid, linear_plant.A, B_new, target, 200, adapt=True)
    errors = np.asarray(loop.prediction_errors)
    assert errors[-20:].max() < 1e-6 * errors[:5].max()  # the adapted model's one-step error falls
    assert np.abs(x[:2] - target).max() < 1e-6  # the loop reaches the target
    # the state matrix did not move: the certificate of the fitted model still holds
    before = fitted_hybrid.embedded_state_matrix()
    np.testing.assert_array_equal(loop.controller.model.embedded_state_matrix(), before)
    x2, loop2, _ = _adaptive_loop(fitted_hybrid, linear_plant.A, B_new, target, 200, adapt=True)
    np.testing.assert_array_equal(x, x2)  # deterministic
    np.testing.assert_array_equal(loop.rls.theta, loop2.rls.theta)


def test_rls_error_is_the_models_one_step_prediction_error(fitted_hybrid):
    """The error the RLS update computes is the model's one-step prediction error before the
    update (what AdaptiveController.prediction_errors reports), to round-off."""
    m = copy.deepcopy(fitted_hybrid)
    rls = ResidualRLS(m)
    rng = np.random.default_rng(0)
    x, u, x_next = rng.normal(size=m.n_x_), rng.normal(size=m.n_u_), rng.normal(size=m.n_x_)
    expected = (x_next - m.step(x[None], u[None])[0]) / m.x_scaler_.scale_
    rls.update(x, u, x_next)
    np.testing.assert_allclose(rls.last_error, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_rls_keeps_the_spectral_radius_after_every_update(fitted_hybrid, linear_plant):
    """features='all' with a plant whose spectral radius (0.96) exceeds the bound 0.85: every
    update that would break the bound is scaled back or rejected."""
    A_new = linear_plant.A * (0.96 / 0.8)
    target = (linear_plant.M @ np.array([0.3, -0.2]))[:2]
    _, loop, radii = _adaptive_loop(fitted_hybrid, A_new, linear_plant.B, target, 120, adapt=True, features="all",
                                    margin=0.85)
    assert len(radii) == loop.rls.updates and max(radii) <= 0.85 + 1e-12
    assert loop.rls.scaled + loop.rls.rejected > 0 and max(radii) > 0.8  # it adapted up to the bound


def test_rls_refuses_models_it_cannot_adapt(linear_data):
    equilibria, train = linear_data
    with pytest.raises(ValueError, match="clip"):
        ResidualRLS(make_predictor("hybrid", clip_x=8.0).fit(equilibria=equilibria, trajectories=train))
