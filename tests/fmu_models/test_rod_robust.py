"""The arm survives any admissible input sequence: bang-bang inputs, the rescue step, the one-sample
API (reset/step), input clipping at the bounds and the report of a genuine failure."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fmu_models import ContinuumArm, ContinuumArmParams, EquilibriumResult, PlantStepError
from fmu_models.rod.params import U_MAX


@pytest.fixture(scope="module")
def arm():
    return ContinuumArm()


def bang_bang(T, seed=0):
    return np.random.default_rng(seed).choice([-U_MAX, U_MAX], size=(T, 3))


def alternating(T):
    a = np.array([U_MAX, -U_MAX, U_MAX])
    return np.array([a if k % 2 == 0 else -a for k in range(T)])


#: Bang-bang samples: 25 in the default run (the rescue is needed from sample 9 on), 100 under -m slow.
BB_SAMPLES = [25, pytest.param(100, marks=pytest.mark.slow)]


@pytest.fixture(scope="module", params=BB_SAMPLES, ids=lambda n: f"T{n}")
def bb_sim(arm, request):
    return arm.simulate(bang_bang(request.param))


def test_random_bang_bang_completes_without_failures(arm, bb_sim):
    assert bb_sim.ok and bb_sim.info["failed_at"] is None
    assert np.isfinite(bb_sim.x).all() and (bb_sim.residual <= arm.params.tol).all()
    assert bb_sim.info["retried"].any()  # the sequence does need the rescue
    assert np.abs(np.diff(bb_sim.x[:, 120:123], axis=0)).max() > 1e-3  # and the arm moves


def test_reset_and_step_equal_simulate(arm, bb_sim):
    U = bb_sim.u
    xs = [arm.reset(U[0])]
    xs += [arm.step(u) for u in U[:-1]]
    assert np.abs(np.array(xs) - bb_sim.x).max() <= 1e-12
    assert arm.u_min.shape == arm.u_max.shape == (3,)
    assert np.array_equal(arm.u_max, np.full(3, U_MAX)) and np.array_equal(arm.u_min, np.full(3, -U_MAX))


@pytest.mark.parametrize("T", [5, pytest.param(31, marks=pytest.mark.slow)])
def test_full_range_alternating_steps(arm, T):
    U = alternating(T)
    sim = arm.simulate(U)
    assert sim.ok and np.isfinite(sim.x).all()
    x0 = arm.reset(U[0])
    assert np.array_equal(x0, sim.x[0])
    for k in range(T - 1):
        assert np.abs(arm.step(U[k]) - sim.x[k + 1]).max() <= 1e-12


def test_reset_defaults_and_equilibrium_start(arm):
    eq = arm.equilibrium(np.zeros(3), keep_state=True)
    assert np.array_equal(arm.reset(), eq.x)
    x1 = arm.step([0.01, 0.0, 0.0])
    assert np.array_equal(arm.reset(x0=eq), eq.x)
    assert np.array_equal(arm.step([0.01, 0.0, 0.0]), x1)
    with pytest.raises(ValueError, match="keep_state"):
        arm.reset(x0=arm.equilibrium(np.zeros(3)))
    with pytest.raises(RuntimeError, match="reset"):
        ContinuumArm().step(np.zeros(3))


def test_inputs_within_1e9_of_a_bound_are_clipped(arm):
    over = U_MAX * (1 + 5e-10)
    x_clip = arm.reset([over, -over, 0.0])
    assert np.array_equal(x_clip, arm.reset([U_MAX, -U_MAX, 0.0]))
    a = arm.step([over, 0.0, -over])
    arm.reset([U_MAX, -U_MAX, 0.0])
    assert np.array_equal(a, arm.step([U_MAX, 0.0, -U_MAX]))
    sim = arm.simulate(np.array([[over, 0.0, 0.0]] * 3))
    assert sim.ok and np.array_equal(sim.u[:, 0], np.full(3, U_MAX))
    bad = U_MAX * (1 + 3e-9)
    with pytest.raises(ValueError) as err:
        arm.step([0.0, bad, 0.0])
    assert repr(bad) in str(err.value)  # the offending value to full precision
    with pytest.raises(ValueError, match=repr(-bad).replace(".", r"\.")):
        arm.simulate(np.array([[0.0, 0.0, -bad]]))


def test_tension_mode_bounds():
    arm = ContinuumArm(ContinuumArmParams(input_mode="tension"))
    assert np.array_equal(arm.u_min, np.zeros(3)) and np.isinf(arm.u_max).all()
    with pytest.raises(ValueError, match=repr(-1e-6)):
        arm.equilibrium([-1e-6, 0, 0])
    assert arm.equilibrium([-1e-10, 0, 0]).converged  # clipped onto 0


def test_a_genuine_failure_is_reported(arm):
    arm.reset(np.zeros(3))
    arm.step(np.zeros(3))
    S = arm.sim_state.copy()
    S[: arm._model.n_g] = np.nan  # a NaN state (warm start) cannot be continued from
    arm._S = ca.DM(S)
    with pytest.raises(PlantStepError) as err:
        arm.step(np.zeros(3))
    assert isinstance(err.value, RuntimeError)
    assert err.value.sample == 1 and not err.value.residual <= arm.params.tol
    assert "sample 1" in str(err.value) and "residual" in str(err.value)
    # simulate reports it as failed_at, NaN from there on, never garbage
    eq = arm.equilibrium(np.zeros(3), keep_state=True)
    bad = EquilibriumResult(x=eq.x, converged=True, residual=eq.residual, info={**eq.info, "sim_state": S})
    with pytest.raises(ValueError):  # a non-finite start state is refused up front
        arm.simulate(np.zeros((3, 3)), x0=bad)


def test_an_impossible_rest_state_is_reported():
    arm = ContinuumArm(ContinuumArmParams(tip_force=(5000.0, 0.0, 0.0)))
    with pytest.raises(PlantStepError) as err:
        arm.reset(np.zeros(3))
    assert err.value.sample == -1
    sim = arm.simulate(np.zeros((3, 3)))
    assert not sim.ok and sim.info["failed_at"] == 0 and np.isnan(sim.x).all()
