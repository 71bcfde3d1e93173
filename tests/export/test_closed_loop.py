"""export.closed_loop on the true linear plant: the runner, the references and the static inverse."""

import numpy as np
import pytest

from anchortools import make_predictor
from export import ControllerConfig, MPController, StaticInverseFeedforward, circle_reference, point_reference, run_closed_loop
from fmu_models.base import EquilibriumResult


class Plant:
    """The linear plant of tests/conftest.py behind the plant protocol (reset/step/equilibrium)."""

    dt = 0.1

    def __init__(self, lp):
        self.A, self.B, self.M = lp.A, lp.B, lp.M
        self.u_min, self.u_max = -np.ones(2), np.ones(2)

    def equilibrium(self, u, seed=None):
        return EquilibriumResult(x=self.M @ np.asarray(u, dtype=float), converged=True, residual=0.0, info={})

    def reset(self, u0=None):
        self.x = self.M @ (np.zeros(2) if u0 is None else np.asarray(u0, dtype=float))
        return self.x.copy()

    def step(self, u):
        self.x = self.A @ self.x + self.B @ np.asarray(u, dtype=float)
        return self.x.copy()


OUTPUTS = [0, 1]


@pytest.fixture(scope="module")
def plant(linear_plant):
    return Plant(linear_plant)


def test_mpc_on_an_exact_model_reaches_a_point_reference(plant, linear_data):
    equilibria, train = linear_data
    model = make_predictor("hybrid", anchor__alpha=1e-10, residual__alpha=1e-10).fit(train, equilibria)
    ref = point_reference(plant, [0.3, -0.2], OUTPUTS, 60)
    assert ref.shape == (61, 2) and np.allclose(ref, plant.M[OUTPUTS] @ [0.3, -0.2])
    ctl = MPController(model, OUTPUTS, plant.u_min, plant.u_max, ControllerConfig(horizon=10))
    res = run_closed_loop(plant, ctl, ref, OUTPUTS, n_steps=40, horizon=10)
    assert res.x.shape == (41, 6) and res.u.shape == (40, 2) and res.plans.shape == (40, 10, 2)
    assert np.allclose(res.t, 0.1 * np.arange(41)) and res.solved.all()
    assert res.final_error() < 1e-6
    assert res.tracking_rmse(start=30) < 1e-6 < res.tracking_rmse()  # transient, then exact


def test_static_inverse_and_circle_reference(plant):
    ref, u_ref = circle_reference(plant, 0.5, 2.0, OUTPUTS, 20)
    assert ref.shape == (21, 2) and u_ref.shape == (21, 2)
    assert np.allclose(ref, u_ref @ plant.M[OUTPUTS].T)  # the outputs at rest under the commands
    ff = StaticInverseFeedforward(plant, OUTPUTS, plant.u_min, plant.u_max, tol=1e-8)
    res = run_closed_loop(plant, ff, ref, OUTPUTS, n_steps=20, horizon=1)
    assert res.solved.all()
    np.testing.assert_allclose(res.u, u_ref[1:], atol=1e-6)  # the exact inverse of a square invertible map


def test_reference_errors(plant):
    with pytest.raises(ValueError, match="reference must be"):
        run_closed_loop(plant, None, np.zeros((5, 3)), OUTPUTS, n_steps=2, horizon=1)
    with pytest.raises(ValueError, match="at least n_steps"):
        run_closed_loop(plant, None, np.zeros((2, 2)), OUTPUTS, n_steps=5, horizon=1)
