"""Plant diagnostics against known answers: a sampled damped oscillator (exact poles and
discrete transfer function), the Euler-Bernoulli cantilever (first mode, gravity sag) and
shifted copies of exact equilibria (quasi-static error)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _toy_plant import ToyPlant
from scipy.linalg import expm

from anchortools import plant_diagnostics as pd
from fmu_models.rod import ContinuumArm, ContinuumArmParams


def test_matrix_pencil_recovers_two_damped_modes_and_ignores_the_offset():
    dt, t = 0.03, np.arange(300) * 0.03
    modes = [(1.3, 0.05, 2.0), (4.1, 0.2, 0.7)]
    y = 0.4 + sum(a * np.exp(-z * 2 * np.pi * f / math.sqrt(1 - z * z) * t) * np.cos(2 * np.pi * f * t + 0.3)
                  for f, z, a in modes)
    fit = pd.fit_damped_modes(y, dt)
    assert len(fit) == 2
    for m, (f, z, a) in zip(fit, modes):
        assert m.frequency == pytest.approx(f, rel=1e-8)
        assert m.damping_ratio == pytest.approx(z, rel=1e-7)
        assert m.amplitude == pytest.approx(a, rel=1e-6)


def test_step_response_mode_of_a_sampled_oscillator_is_its_continuous_pole():
    """The toy plant is sampled exactly (zero-order hold), so its poles are e^{s dt}."""
    plant = ToyPlant(freq=2.4, zeta=0.08)
    m = pd.plant_first_mode(plant, [0.01, 0.0, 0.0], output=lambda x: x[..., :3])
    assert m.frequency == pytest.approx(2.4 * math.sqrt(1 - 0.08**2), rel=1e-6)
    assert m.damping_ratio == pytest.approx(0.08, rel=1e-6)


def test_bdf_alpha_mode_matches_the_rod_notes_dispersion():
    """Rod notes C5' (alpha = 0 / -0.2 / -0.4: frequency -10.1 / -7.96 / -5.17 % at dt = 0.03 s
    for the notes' 3.54 Hz undamped mode)."""
    for alpha, shift in ((0.0, -10.1), (-0.2, -7.96), (-0.4, -5.17)):
        m = pd.bdf_alpha_mode(pd.Mode(3.5419, 0.0), 0.03, alpha)
        assert 100 * (m.frequency / 3.5419 - 1) == pytest.approx(shift, abs=0.05)


def test_arm_first_mode_is_the_cantilever_mode_through_bdf_alpha():
    """Free rod (tension input at zero, no gravity, so no tendon springs and no sag): the step
    response of the simulated arm shows the Euler-Bernoulli first mode with zeta = pi f tau_d,
    mapped through BDF-alpha at dt = 0.03 s, to 0.5 % in frequency and 0.002 in zeta (measured
    1e-4 relative); beam theory without the time-discretisation shift is 3.5 % higher."""
    prm = ContinuumArmParams(input_mode="tension", gravity=(0.0, 0.0, 0.0))
    arm = ContinuumArm(prm)
    beam = pd.beam_first_mode(prm)
    assert beam.frequency == pytest.approx(1.8751**2 / (2 * math.pi) * math.sqrt(prm.EI / (prm.density * prm.area))
                                           / prm.length**2 * math.sqrt(1 - beam.damping_ratio**2), rel=1e-4)
    assert beam.damping_ratio == pytest.approx(math.pi * beam.frequency / math.sqrt(1 - beam.damping_ratio**2)
                                               * prm.damping_time, rel=1e-9)
    expected = pd.bdf_alpha_mode(beam, prm.dt, prm.alpha)
    m = pd.plant_first_mode(arm, [0.0, 0.0, 0.0], step=0.02)
    assert m.frequency == pytest.approx(expected.frequency, rel=5e-3)
    assert m.damping_ratio == pytest.approx(expected.damping_ratio, abs=2e-3)
    assert m.frequency == pytest.approx(beam.frequency, rel=0.05)


def test_gravity_sag_of_the_free_rod_is_the_linear_cantilever_sag():
    """Weak gravity (1 % of g): wL^4 / (8 EI) to 0.1 %."""
    prm = ContinuumArmParams(input_mode="tension", gravity=(-0.0981, 0.0, 0.0))
    w = prm.density * prm.area * 0.0981
    assert pd.gravity_sag_cm(ContinuumArm(prm)) == pytest.approx(100 * w * prm.length**4 / (8 * prm.EI), rel=1e-3)


def _discrete_oscillator(freq, zeta, gain, dt):
    w = 2 * np.pi * freq
    a = np.zeros((3, 3))
    a[0, 1], a[1, 0], a[1, 1], a[1, 2] = 1.0, -w * w, -2 * zeta * w, w * w * gain
    e = expm(a * dt)
    return e[:2, :2], e[:2, 2]


def test_frequency_response_of_a_linear_plant_is_its_discrete_transfer_function():
    """Through the plant adapter (toy plant: three zero-order-held oscillators): gain and phase
    of y_k against u_k equal G(z) = C (z I - A_d)^{-1} B_d at z = exp(i 2 pi f dt) to 1e-4
    relative and 0.01 degrees, after a transient of 12 s (e^{-zeta w 12} = 5e-7)."""
    plant = ToyPlant(freq=2.4, zeta=0.08, gain=10.0)
    u0 = np.array([0.0, 0.005, 0.0])
    f = np.array([0.3, 1.0, 2.4, 4.0, 9.0])
    fr = pd.frequency_response(pd.plant_rollout(plant), plant.equilibrium(u0).x, u0, f, plant.dt, amplitude=2e-3,
                               tendon=1, output=lambda x: x[..., :3], coordinate=1, transient=12.0)
    Ad, Bd = _discrete_oscillator(2.4, 0.08, 10.0, plant.dt)
    G = np.array([np.linalg.solve(np.exp(2j * np.pi * fi * plant.dt) * np.eye(2) - Ad, Bd)[0] for fi in f])
    np.testing.assert_allclose(fr.gain, np.abs(G), rtol=1e-4)
    np.testing.assert_allclose(fr.phase, np.degrees(np.angle(G)), atol=1e-2)
    np.testing.assert_allclose(fr.offset, 10.0 * 0.005, rtol=1e-6)
    assert (fr.residual < 1e-4).all()
    assert np.abs(G).argmax() == 2  # resonance at 2.4 Hz


def test_plant_rollout_refuses_an_initial_state_that_is_not_the_rest_state():
    plant = ToyPlant()
    with pytest.raises(ValueError, match="starts at rest"):
        pd.plant_rollout(plant)(np.ones((1, 6)), np.zeros((1, 5, 3)))


def test_quasi_static_error_of_shifted_equilibria_is_the_shift():
    """States = exact equilibria at their inputs, every position moved 1 cm along x: backbone
    RMSE over the three coordinates is 1 / sqrt(3) cm, the tip the same."""
    arm = ContinuumArm()
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.02, 0.02, (2, 6, 3))
    x = np.stack([[arm.equilibrium(uk).x for uk in ui] for ui in u])
    layout = arm.state_layout()
    qs = pd.quasi_static_error(arm, x, u)
    assert qs.backbone_cm < 1e-6 and qs.n_samples == 12 and qs.n_failed == 0
    shifted = x.copy()
    shifted[..., layout.field_index("p")[:, 0]] += 0.01
    qs = pd.quasi_static_error(arm, shifted, u, every=2)
    assert qs.n_samples == 6 and qs.every == 2
    assert qs.backbone_cm == pytest.approx(100 * 0.01 / math.sqrt(3), rel=1e-6)
    assert qs.tip_cm == pytest.approx(100 * 0.01 / math.sqrt(3), rel=1e-6)


def test_arm_statics_of_the_default_arm():
    s = pd.arm_statics(ContinuumArm())
    assert 1.0 < s.sag_cm < 5.0 and s.sag_fraction == pytest.approx(s.sag_cm / 40)
    assert len(s.tensions_N) == 14 and 10 < s.max_tension_N < 200
    assert 0 < s.max_strain < 0.01 and "nitinol" in s.material["statement"]
