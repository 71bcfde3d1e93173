import numpy as np
import pytest

from anchortools.studies.synthetic import SyntheticArm, SyntheticArmParams, make_synthetic_dataset


def test_straight_at_zero_input_and_constant_arc_geometry():
    arm = SyntheticArm()
    L = arm.layout
    x = arm.equilibria(np.array([[0.0, 0.0, 0.0], [0.01, 0.01, 0.01], [0.025, -0.025, -0.025]]))
    p, R = L.positions(x), L.rotations(x)
    assert np.allclose(p[0, :, :2], 0) and np.allclose(p[0, :, 2], L.arc_length)  # straight
    assert np.allclose(x[1], x[0])  # common mode does not bend
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-14)
    # on a circular arc of curvature k, the chord between points ds apart is 2 sin(k ds / 2) / k
    k = np.linalg.norm(arm.equilibrium_curvature(np.array([0.025, -0.025, -0.025])))
    chords = np.linalg.norm(np.diff(p[2], axis=0), axis=1)
    assert np.allclose(chords, 2 * np.sin(k * 0.08 / 2) / k, rtol=1e-12)
    # tendon 1 at angle 0 pulls the tip toward +x; the bend is ~90 degrees for a 25 mm pull
    assert p[2, -1, 0] > 0.2 and abs(p[2, -1, 1]) < 1e-12
    assert np.degrees(k * 0.4) == pytest.approx(90, abs=5)


def test_dynamics_settle_on_the_equilibrium_and_velocities_are_consistent():
    arm = SyntheticArm()
    u = np.tile([0.02, -0.01, 0.0], (1, 800, 1))  # 24 s: the mode decays as exp(-zeta w0 t) = e^-36
    u[:, :1] = 0.0  # start straight, then step
    x = arm.simulate(u)
    assert np.abs(x[0, -1] - arm.equilibria(u[0, -1:])[0]).max() < 1e-8
    # the body-frame tip velocity q matches the finite difference of the tip position (a fine
    # time grid, dt = 1 ms: central-difference error (w dt)^2 / 6 ~ 4e-5 relative)
    fine = SyntheticArm(SyntheticArmParams(dt=0.001, substeps=1))
    u = np.tile([0.02, -0.01, 0.0], (1, 600, 1))
    u[:, :1] = 0.0
    x = fine.simulate(u)[0, 5:]
    L = fine.layout
    p, R, q = L.tip_position(x), L.tip_rotation(x), L.get(x, "q")[:, -1]
    dp = (p[2:] - p[:-2]) / (2 * fine.params.dt)
    q_world = np.einsum("kij,kj->ki", R[1:-1], q[1:-1])
    assert np.abs(dp - q_world).max() < 1e-3 * np.abs(q_world).max()


def test_dataset_shapes_and_errors():
    eq, train, test = make_synthetic_dataset(n_equilibria=20, n_train=2, n_test=3, n_steps=10)
    assert eq.x.shape == (20, 144) and train.x.shape == (2, 10, 144) and test.u.shape == (3, 10, 3)
    assert np.abs(test.u).max() > np.abs(train.u).max()  # OOD is stronger
    with pytest.raises(ValueError, match="damping_ratio"):
        SyntheticArmParams(damping_ratio=-1.0)
    with pytest.raises(ValueError, match="\\(n, T, 3\\)"):
        SyntheticArm().simulate(np.zeros((5, 3)))
