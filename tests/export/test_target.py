"""The controller on any CasadiForm model (a latent-state linear model), the target calculation
that cannot wind up, and offset-free tracking under a constant input bias -- known answers on
linear plants (tolerances: round-off, 1e-9 relative or absolute as stated)."""

import casadi as ca
import numpy as np
import pytest

from anchortools import make_predictor
from anchortools.core.capabilities import CasadiForm
from export import (ControllerConfig, DisturbanceEstimator, MPController, TrackingWeights, affine_form, affine_output,
                    is_affine)

U_STAR = np.array([0.3, -0.2])


class LatentLinear:
    """``z+ = A z + B u``, physical state ``x = T z + e`` (a latent-state model, not an
    AnchoredPredictor): implements the CasadiForm capability only."""

    def __init__(self, A, B, T=None, e=None):
        self.A, self.B = np.asarray(A, float), np.asarray(B, float)
        n = self.A.shape[0]
        self.T = np.eye(n) if T is None else np.asarray(T, float)
        self.e = np.zeros(n) if e is None else np.asarray(e, float)
        self.n_z_, self.n_u_ = n, self.B.shape[1]

    def casadi_step(self, z, u):
        return ca.mtimes(ca.DM(self.A), z) + ca.mtimes(ca.DM(self.B), u)

    def casadi_output(self, z):
        return ca.mtimes(ca.DM(self.T), z) + ca.DM(self.e)

    def encode(self, x, past=None):
        return np.linalg.solve(self.T, (np.atleast_2d(x) - self.e).T).T


def biased_loop(ctl, plant, reference, bias, steps, u_ref=None):
    """Closed loop on ``x+ = A x + B (u + bias)`` from rest; the final state and the results."""
    x, results = np.zeros(plant.A.shape[0]), []
    for _ in range(steps):
        res = ctl.solve(x, reference, u_ref=u_ref)
        results.append(res)
        x = plant.A @ x + plant.B @ (res.u + bias)
    return x, results


@pytest.fixture(scope="module")
def exact_hybrid(linear_data):
    equilibria, train = linear_data
    return make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(equilibria=equilibria, trajectories=train)


@pytest.fixture(scope="module")
def target(linear_plant):
    return (linear_plant.M @ U_STAR)[:2]


# ---------------------------------------------------------------------------- any CasadiForm model
def test_a_latent_state_model_is_controlled_in_its_own_coordinates(linear_plant, target):
    """The plant in other coordinates (x = T z + e): the controller predicts in z, encodes the
    measurement, outputs casadi_output(z)[outputs]; QP, SQP-RTI and ipopt agree and the loop
    reaches the target to round-off."""
    rng = np.random.default_rng(5)
    T = np.eye(6) + 0.3 * rng.normal(size=(6, 6))
    e = rng.normal(size=6)
    Ti = np.linalg.inv(T)
    model = LatentLinear(Ti @ linear_plant.A @ T, Ti @ linear_plant.B, T, e)
    assert isinstance(model, CasadiForm) and is_affine(model)
    C, ey = affine_output(model, [0, 1])
    assert np.allclose(C, T[:2]) and np.allclose(ey, e[:2])
    shifted_target = target + e[:2]  # the plant's rest outputs in the model's physical state
    plans = {}
    for method in ("qp", "sqp_rti", "ipopt"):
        cfg = ControllerConfig(horizon=8, method=method, target="steady_state", terminal="lyapunov",
                               weights=TrackingWeights(r=1e-2, y_scale=(1.0, 1.0), u_scale=(1.0, 1.0)),
                               estimator=DisturbanceEstimator("parallel", gain=0.5))
        ctl = MPController(model, [0, 1], -1.0, 1.0, cfg)
        assert ctl.n_z == 6 and ctl.method == method
        x = e.copy()  # the plant at rest at z = 0
        for _ in range(60 if method != "ipopt" else 1):
            res = ctl.solve(x, shifted_target)
            plans.setdefault(method, res.plan)
            x = T @ (Ti @ linear_plant.A @ T @ np.linalg.solve(T, x - e) + Ti @ linear_plant.B @ res.u) + e
        if method != "ipopt":
            assert np.abs(x[:2] - shifted_target).max() < 1e-9
    assert np.abs(plans["qp"] - plans["ipopt"]).max() < 1e-6 and np.abs(plans["qp"] - plans["sqp_rti"]).max() < 1e-8


def test_a_model_without_the_capability_is_refused():
    with pytest.raises(ValueError, match="CasadiForm"):
        MPController(object(), [0], -1, 1)


# ---------------------------------------------------------------------------- offset-free under an input bias
MPC = dict(target="steady_state", terminal="lyapunov")


@pytest.mark.parametrize("variant", ["mpc", "mpc+ff"])
@pytest.mark.parametrize("method", ["qp", "sqp_rti"])
def test_offset_free_under_a_constant_input_bias(exact_hybrid, linear_plant, target, variant, method):
    """x+ = A x + B (u + b) with b = (0.05, -0.03): the parallel model and the restricted target
    leave no steady-state error (1e-9), with and without the exact static inverse of the
    unbiased plant as the input reference (the feed-forward that the bias makes wrong)."""
    bias = np.array([0.05, -0.03])
    u_ff = U_STAR if variant == "mpc+ff" else None
    cfg = ControllerConfig(horizon=10, method=method, weights=TrackingWeights(r=10.0 if u_ff is not None else 1.0),
                           estimator=DisturbanceEstimator("parallel", gain=0.5), **MPC)
    ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg)
    x, results = biased_loop(ctl, linear_plant, target, bias, 200, u_ref=u_ff)
    assert all(r.status.solved for r in results)
    assert np.abs(x[:2] - target).max() < 1e-9
    np.testing.assert_allclose(results[-1].u, U_STAR - bias, atol=1e-8)  # the bias is cancelled


def test_the_old_feedforward_loop_is_not_offset_free(exact_hybrid, linear_plant, target):
    """The two-degree-of-freedom loop without a target (r pulls toward the biased feed-forward)."""
    cfg = ControllerConfig(horizon=10, weights=TrackingWeights(r=10.0), estimator=DisturbanceEstimator("parallel", gain=0.5))
    x, _ = biased_loop(MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg), linear_plant, target,
                       np.array([0.05, -0.03]), 200, u_ref=U_STAR)
    assert np.abs(x[:2] - target).max() > 1e-3


def test_feedforward_preview_rows(exact_hybrid, target):
    """u_ref (N, n_u): the stages are pulled toward u_ref + (u_s - u_c), u_c its last row."""
    cfg = ControllerConfig(horizon=5, weights=TrackingWeights(r=1.0), estimator=DisturbanceEstimator("parallel"), **MPC)
    ctl = MPController(exact_hybrid, [0, 1], -1.0, 1.0, cfg)
    rows = np.linspace(0, 1, 5)[:, None] * U_STAR
    res = ctl.solve(np.zeros(6), target, u_ref=rows)
    np.testing.assert_allclose(res.u_target, U_STAR, atol=1e-9)  # the exact model's static inverse
    with pytest.raises(ValueError, match="u_ref"):
        ctl.solve(np.zeros(6), target, u_ref=np.zeros((4, 2)))


# ---------------------------------------------------------------------------- no wind-up
def _spurious_direction_pair():
    """(model, plant): static gains U diag(s) V' with s = (1, 0.6, 0.3) for the model and
    (1, 0.6, 0.003) for the plant -- a learned model's spurious third direction."""
    rng = np.random.default_rng(11)
    U, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A = 0.5 * np.eye(3)
    gain = lambda s: U @ np.diag(s) @ V.T  # noqa: E731
    model = LatentLinear(A, 0.5 * gain([1.0, 0.6, 0.3]))  # G = (I - A)^-1 B = gain
    plant = LatentLinear(A, 0.5 * gain([1.0, 0.6, 0.003]))
    return model, plant, U, V


@pytest.mark.parametrize("rank_tol, winds_up", [(0.5, False), (0.0, True)])
def test_the_target_cannot_wind_up_along_a_spurious_direction(rank_tol, winds_up):
    model, plant, U, V = _spurious_direction_pair()
    weights = TrackingWeights(q=1.0, r=1e-2, s=1e-2, y_scale=(1.0,) * 3, u_scale=(1.0,) * 3)
    cfg = ControllerConfig(horizon=8, weights=weights, target="steady_state", terminal="lyapunov",
                           target_rank_tol=rank_tol, estimator=DisturbanceEstimator("parallel", gain=0.5))
    ctl = MPController(model, [0, 1, 2], -1.0, 1.0, cfg)
    r = U @ np.array([0.2, -0.1, 0.05])  # a third component the plant can hardly produce
    x = np.zeros(3)
    for _ in range(300):
        res = ctl.solve(x, r)
        x = plant.A @ x + plant.B @ res.u
    assert ctl.target.rank == (2 if not winds_up else 3)
    if winds_up:
        assert np.isclose(np.abs(res.u).max(), 1.0)  # the target ran into the input bounds
        return
    assert abs(V[:, 2] @ res.u_target) < 1e-12  # nothing along the dropped direction
    assert np.abs(res.u).max() < 0.5
    err = U.T @ (x - r)
    assert np.abs(err[:2]).max() < 1e-9  # offset-free in the directions the gain has


def test_the_target_respects_the_input_bounds(exact_hybrid, target):
    cfg = ControllerConfig(horizon=5, target="steady_state", estimator=DisturbanceEstimator("parallel"))
    ctl = MPController(exact_hybrid, [0, 1], -0.25, 0.25, cfg)
    u_s, x_s = ctl.steady_state(5 * target)  # unreachable inside the box
    assert np.all(np.abs(u_s) <= 0.25) and np.isclose(np.abs(u_s).max(), 0.25)
    A, B, c = affine_form(exact_hybrid)
    assert np.abs(A @ x_s + B @ u_s + c - x_s).max() < 1e-10
    # the box-constrained least squares: no feasible input does better
    grid = np.stack(np.meshgrid(*[np.linspace(-0.25, 0.25, 41)] * 2), -1).reshape(-1, 2)
    G, w = ctl.target.gain, ctl.cost.wy[:2]
    y0 = ctl.C @ ctl.target.state(np.zeros(2))
    best = min(float(((G @ u + y0 - 5 * target) ** 2 * w).sum()) for u in grid)
    assert float(((G @ u_s + y0 - 5 * target) ** 2 * w).sum()) <= best + 1e-12
