"""The exported Function equals the numpy predictor; the MPC tracks a reachable output."""

import casadi as ca
import numpy as np
import pytest

from anchortools import PRESETS, HermiteLift, IdentityLift, make_predictor
from export import ControllerConfig, DisturbanceEstimator, MPController, TrackingWeights, rollout_function, to_casadi

CASES = [
    ("equilibrium_prior", {"clip_x": 2.0, "clip_u": 1.0}),
    ("neural_prior", {"anchor__hidden_layer_sizes": (8, 8), "anchor__max_iter": 20}),
    ("residual", {"residual__clip": 0.05}),
    ("hybrid", {"clip_x": 2.0, "clip_u": 1.0, "residual__clip": 0.05}),
    ("hybrid", {"residual__lift": HermiteLift(2, columns=[0, 1, 2, 6]) + IdentityLift(), "anchor__lift": "quadratic"}),
    ("neural_hybrid", {"anchor__hidden_layer_sizes": (8,), "anchor__max_iter": 20, "residual__lift": "quadratic"}),
    ("physics_hybrid", {}),
    ("physics_prior", {}),
]


@pytest.fixture(scope="module")
def fitted(linear_plant, linear_data):
    equilibria, train = linear_data
    out = []
    for name, params in CASES:
        if name.startswith("physics"):
            params = {**params, "anchor__function": linear_plant.one_step_function(0.8 * linear_plant.A)}
        out.append(make_predictor(name, **params).fit(equilibria=equilibria, trajectories=train))
    return out


def test_every_predictor_kind_is_covered():
    assert {name for name, _ in CASES} == set(PRESETS)


@pytest.mark.parametrize("i", range(len(CASES)), ids=[f"{n}-{k}" for k, (n, _) in enumerate(CASES)])
@pytest.mark.parametrize("kind", ["MX", "SX"])
def test_exported_step_equals_numpy_step(fitted, linear_data, i, kind):
    p = fitted[i]
    _, train = linear_data
    F = to_casadi(p, kind=kind)
    assert F.name_in() == ["x", "u"] and F.name_out() == ["x_next"]
    x, u = train.x[:, 5], train.u[:, 5] * 3  # larger inputs: saturations become active
    ours = np.stack([np.asarray(F(x[j], u[j])).ravel() for j in range(len(x))])
    assert np.abs(ours - p.step(x, u)).max() <= 1e-10 * max(1.0, np.abs(x).max())


@pytest.mark.parametrize("i", [3, 6])
def test_rollout_function_and_save_load(fitted, linear_data, tmp_path, i):
    p = fitted[i]
    _, train = linear_data
    R = rollout_function(p, 40)
    X = np.asarray(R(train.x[0, 0], train.u[0, :40].T)).T
    assert np.abs(X - p.rollout(train.x[:1, 0], train.u[:1, :40])[0, 1:]).max() < 1e-9
    R.save(str(tmp_path / "r.casadi"))
    again = ca.Function.load(str(tmp_path / "r.casadi"))
    assert np.array_equal(np.asarray(again(train.x[0, 0], train.u[0, :40].T)), np.asarray(R(train.x[0, 0], train.u[0, :40].T)))


def test_mpc_tracks_a_reachable_output_on_the_true_plant(linear_plant, linear_data):
    equilibria, train = linear_data
    p = make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(equilibria=equilibria, trajectories=train)
    u_star = np.array([0.3, -0.2])
    y_ref = (linear_plant.M @ u_star)[:2]  # outputs 0 and 1 of the steady state under u*
    # the ipopt reference on the exported rollout, weights in physical units, no disturbance model
    weights = TrackingWeights(q=1.0, r=0.0, s=1e-6, y_scale=(1.0, 1.0), u_scale=(1.0, 1.0))
    mpc = MPController(p, outputs=[0, 1], u_min=-1.0, u_max=1.0,
                       config=ControllerConfig(horizon=10, weights=weights, method="ipopt", estimator=DisturbanceEstimator(None)))
    x = np.zeros(6)
    for _ in range(40):  # closed loop on the true plant
        u = mpc.solve(x, y_ref).u
        assert np.all(u >= -1 - 1e-8) and np.all(u <= 1 + 1e-8)
        x = linear_plant.A @ x + linear_plant.B @ u
    assert np.abs(x[:2] - y_ref).max() < 1e-3


def test_mpc_and_export_errors(fitted):
    with pytest.raises(ValueError, match="kind"):
        to_casadi(fitted[0], kind="XX")
    with pytest.raises(ValueError, match="n_steps"):
        rollout_function(fitted[0], 0)
    with pytest.raises(ValueError, match="outputs"):
        MPController(fitted[3], outputs=[9], u_min=-1, u_max=1)
    with pytest.raises(ValueError, match="u_min < u_max"):
        MPController(fitted[3], outputs=[0], u_min=1, u_max=-1)
    with pytest.raises(ValueError, match="horizon"):
        ControllerConfig(horizon=0)
    mpc = MPController(fitted[3], outputs=[0], u_min=-1, u_max=1, config=ControllerConfig(horizon=3, method="ipopt"))
    with pytest.raises(ValueError, match="state x"):
        mpc.solve(np.zeros(5), [0.0])
