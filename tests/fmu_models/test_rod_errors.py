"""Bad parameters and inputs give clear errors that name the problem."""

import math

import numpy as np
import pytest

from fmu_models import ContinuumArm, ContinuumArmParams


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(radius=-1e-3), "radius"),
        (dict(radius=0.0), "radius"),
        (dict(length=float("nan")), "length"),
        (dict(youngs_modulus=math.inf), "youngs_modulus"),
        (dict(density=-1.0), "density"),
        (dict(poisson_ratio=0.7), "poisson_ratio"),
        (dict(shear_modulus=-5.0), "shear_modulus"),
        (dict(tendon_offset=0.3), "tendon_offset"),
        (dict(tendon_compliance=-1e-3), "tendon_compliance"),
        (dict(gravity=(0.0, float("nan"), 0.0)), "gravity"),
        (dict(tip_force=(1.0, 2.0)), "tip_force"),
        (dict(B_bt=(-1.0, 0.0, 0.0)), "B_bt"),
        (dict(drag=(0.0, -1.0, 0.0)), "drag"),
        (dict(dt=0.0), "dt"),
        (dict(alpha=0.2), "alpha"),
        (dict(alpha=-0.6), "alpha"),
        (dict(n_nodes=20), "n_nodes"),
        (dict(scheme="rk45"), "scheme"),
        (dict(input_mode="torque"), "input_mode"),
        (dict(n_substeps=0), "n_substeps"),
    ],
)
def test_bad_parameters_name_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        ContinuumArmParams(**kw)


def test_params_must_be_the_dataclass():
    with pytest.raises(ValueError, match="ContinuumArmParams"):
        ContinuumArm({"radius": 1e-3})


@pytest.fixture(scope="module")
def arm():
    return ContinuumArm()


@pytest.mark.parametrize(
    "u, match",
    [
        ([0.03, 0.0, 0.0], r"out of range \[-0.025, 0.025\]"),
        ([0.0, -0.0251, 0.0], "out of range"),
        ([0.0, float("nan"), 0.0], "NaN"),
        ([0.0, 0.0], "3 entries"),
        ("abc", "numeric"),
    ],
)
def test_bad_inputs(arm, u, match):
    with pytest.raises(ValueError, match=match):
        arm.equilibrium(u)


def test_bad_input_sequences(arm):
    U = np.zeros((5, 3))
    U[3, 1] = 0.04
    with pytest.raises(ValueError, match="u_seq.*out of range"):
        arm.simulate(U)
    with pytest.raises(ValueError, match=r"shape \(T, 3\)"):
        arm.simulate(np.zeros(3))
    with pytest.raises(ValueError, match="keep_state=True"):
        arm.simulate(np.zeros((3, 3)), x0=arm.equilibrium([0, 0, 0]))
    with pytest.raises(ValueError, match="seed"):
        arm.equilibrium([0, 0, 0], seed=[1.0, 2.0])


def test_tension_mode_rejects_negative_tension():
    arm = ContinuumArm(ContinuumArmParams(input_mode="tension"))
    with pytest.raises(ValueError, match=">= 0 N"):
        arm.equilibrium([1.0, -0.5, 0.0])
    assert arm.equilibrium([1.0, 0.5, 0.0]).converged


def test_limits_of_the_input_box_are_allowed(arm):
    assert arm.equilibrium([0.025, -0.025, 0.025]).converged


def test_params_round_trip_through_json():
    import json

    p = ContinuumArmParams(gravity=(0.0, 0.0, -9.81), B_bt=(1e-4, 1e-4, 8e-5), input_mode="tension")
    assert ContinuumArmParams.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    with pytest.raises(ValueError, match="unknown fields.*colour"):
        ContinuumArmParams.from_dict({"colour": "red"})
    # derived entries of the flat vector: G from nu, B_bt from the damping time
    q = ContinuumArmParams()
    v = dict(zip(ContinuumArm(q).param_names, q.vector()))
    assert v["shear_modulus"] == pytest.approx(54e9 / 2.6)
    assert v["B_bt_1"] == pytest.approx(0.01 * 54e9 * np.pi * 0.7e-3**4 / 4)
