"""Soft-tail plant: closed forms (steady pressure, static angle, pressure time constant, bending
mode) against simulations, the static map's shape, the switching-frequency design claim, an
adaptive reference integrator, measurement noise, input bounds, and its FMUs (FMI 2/3 CS, FMI 3
ME) against the native plant; then the hardware effects (wall compliance, creep, hysteresis,
pumps, tracking noise) against their closed forms, an adaptive reference integrator, and their
FMUs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_models import SoftTail, SoftTailParams
from fmu_models.soft_tail import (
    HARDWARE_EFFECTS,
    HARDWARE_TRACKING,
    SoftTailHardwareParams,
    TrackingNoise,
    bouc_wen_branch,
    orifice_flow,
    stiffening_angle,
    tracking_error,
)

P = SoftTailParams()


def tail_numpy(t, x, u1, u2, q=P):
    """The model of the module docstring written again in NumPy (reference for the CasADi rhs)."""
    def chamber(p, u):
        q_out = q.c_v * np.sign(p) * (np.sqrt(abs(p) + q.p_eps) - np.sqrt(q.p_eps))
        return (q.q_max * u * (1 - p / q.p_stall) - q_out) / q.C

    p1, p2, th, om = x
    return [chamber(p1, u1), chamber(p2, u2), om, (q.a * (p1 - p2) - q.b * om - q.k1 * th - q.k3 * th**3) / q.J]


def square_wave(level, freq, T, dt=0.02):
    """Antagonistic switching: pump 1 at ``level`` and pump 2 off, swapped every half-period."""
    half = round(0.5 / freq / dt)
    k = np.arange(T)
    on1 = (k // half) % 2 == 0
    return np.column_stack([np.where(on1, level, 0.0), np.where(on1, 0.0, level)]), half


# ---------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("u1", [0.0, 0.05, 0.3, 0.7, 1.0])
def test_steady_pressure_closed_form_equals_long_simulation(u1):
    plant = SoftTail()
    u = np.array([u1, 0.4])
    p_ss = plant.steady_pressure(u)
    # closed form: inflow = outflow, to rounding
    q_in = P.q_max * u * (1 - p_ss / P.p_stall)
    assert np.abs(q_in - orifice_flow(p_ss, P.c_v, P.p_eps)).max() <= 1e-13 * P.q_max
    # 40 s from rest (> 70 pressure time constants, > 130 bending decay times): the fixed point
    x = plant.simulate(np.tile(u, (2001, 1))).x
    eq = plant.equilibrium(u)
    assert eq.converged and eq.residual <= 1e-12
    np.testing.assert_allclose(x[-1, :2], p_ss, rtol=0, atol=1e-9)  # kPa
    np.testing.assert_allclose(x[-1], eq.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plant.rhs(eq.x, u), 0.0, atol=1e-12)


def test_static_angle_solves_the_stiffening_balance():
    rng = np.random.default_rng(0)
    moments = np.concatenate([[0.0, 1e-12, -1e-12], rng.uniform(-0.2, 0.2, 200)])  # N m
    for k1, k3 in [(P.k1, P.k3), (0.02, 0.0), (0.02, 1e-14), (1e-3, 5.0)]:
        th = stiffening_angle(moments, k1, k3)
        terms = np.abs(k1 * th) + np.abs(k3 * th**3)  # the rounding scale of the balance
        assert np.all(np.abs(k1 * th + k3 * th**3 - moments) <= 1e-15 * terms), (k1, k3)
        # the unique real root (the cubic's derivative k1 + 3 k3 theta^2 > 0)
        for m, t in zip(moments[::40], th[::40]):
            roots = np.roots([k3, 0.0, k1, -m]) if k3 > 0 else np.array([m / k1])
            real = roots[np.abs(roots.imag) < 1e-9].real
            assert real.size == 1 and abs(real[0] - t) <= 1e-9 * max(1.0, abs(t))
    plant = SoftTail()
    for u in ([0.6, 0.1], [0.2, 0.95], [1.0, 0.0]):
        p1, p2 = plant.steady_pressure(u)
        th = plant.static_angle(u)
        assert abs(P.k1 * th + P.k3 * th**3 - P.a * (p1 - p2)) <= 1e-15
        assert plant.equilibrium(u).x[2] == pytest.approx(float(th), abs=1e-15)
    with pytest.raises(ValueError, match="k1 > 0"):
        stiffening_angle(1.0, 0.0, 1.0)


@pytest.mark.parametrize("u0,du", [(0.1, 1e-4), (0.5, 1e-4), (1.0, -1e-4), (0.0, 1e-6)])
def test_pressure_time_constant_matches_a_step_response_fit(u0, du):
    """Small step of one duty from its equilibrium; tau from a log-linear fit of
    p_ss_new - p(t) over three time constants equals C / (dq_out/dp + q_max u / p_stall)."""
    plant = SoftTail()
    tau = float(plant.pressure_time_constant(u0))
    x0 = plant.equilibrium([u0, 0.0]).x
    T = int(3 * tau / plant.dt) + 1
    p = plant.simulate(np.tile([u0 + du, 0.0], (T, 1)), x0).x[:, 0]
    gap = np.abs(float(plant.steady_pressure(u0 + du)) - p)
    t = np.arange(T) * plant.dt
    slope = np.polyfit(t, np.log(gap), 1)[0]
    assert -1 / slope == pytest.approx(tau, rel=2e-3), (-1 / slope, tau)
    # closed form written out independently
    p_ss = float(plant.steady_pressure(u0))
    expected = P.C / (P.c_v / (2 * np.sqrt(p_ss + P.p_eps)) + P.q_max * u0 / P.p_stall)
    assert tau == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("u", [[0.0, 0.0], [0.5, 0.2], [0.3, 0.9], [1.0, 0.0]])
def test_small_signal_bending_mode_matches_closed_form(u):
    """An angular-rate impulse at the static state: the free response is an AR(2) sequence whose
    poles give omega_n = sqrt(k_eff / J) and zeta = b / (2 sqrt(k_eff J)), k_eff = k1 + 3 k3 theta*^2
    (the pressures do not depend on theta, so they stay at their steady values)."""
    plant = SoftTail()
    eq = plant.equilibrium(u)
    x0 = eq.x + np.array([0.0, 0.0, 0.0, 1e-5])
    x = plant.simulate(np.tile(u, (151, 1)), x0).x  # 3 s
    assert np.abs(x[:, :2] - eq.x[:2]).max() <= 1e-12  # kPa
    e = x[:, 2] - eq.x[2]
    alpha = np.linalg.lstsq(np.column_stack([e[1:-1], e[:-2]]), e[2:], rcond=None)[0]
    s = np.log(np.roots([1.0, -alpha[0], -alpha[1]]).astype(complex)) / plant.dt
    omega_n, zeta = abs(s[0]), -s[0].real / abs(s[0])
    k_eff = P.k1 + 3 * P.k3 * eq.x[2] ** 2
    assert omega_n == pytest.approx(np.sqrt(k_eff / P.J), rel=1e-5)
    assert zeta == pytest.approx(P.b / (2 * np.sqrt(k_eff * P.J)), rel=1e-4)
    closed = (np.sqrt(k_eff / P.J), P.b / (2 * np.sqrt(k_eff * P.J)))
    assert (eq.info["omega_n"], eq.info["zeta"]) == pytest.approx(closed, rel=1e-14)


def test_static_map_is_monotone_saturating_and_antisymmetric():
    plant = SoftTail()
    L = np.linspace(0.0, 1.0, 201)
    th = plant.static_angle(np.column_stack([L, np.zeros_like(L)]))
    assert th[0] == 0.0 and np.all(np.diff(th) > 0)
    slope = np.diff(th) / np.diff(L)
    assert slope[-1] < 0.1 * slope.max()  # saturates towards the envelope
    assert plant.bending_envelope == pytest.approx(th[-1], abs=0) and 1.3 < plant.bending_envelope < 1.45
    np.testing.assert_allclose(plant.static_angle(np.column_stack([np.zeros_like(L), L])), -th, rtol=0, atol=1e-15)
    np.testing.assert_allclose(plant.static_angle(np.column_stack([L, L])), 0.0, atol=0)
    # nonlinear: far from proportional to the duty
    assert th[100] / th[-1] > 0.75  # half duty already gives over 3/4 of the envelope
    # every pair of duties stays inside the envelope
    grid = np.random.default_rng(1).uniform(0, 1, (500, 2))
    assert np.abs(plant.static_angle(grid)).max() <= plant.bending_envelope


def test_switching_frequencies_span_quasi_static_to_dynamic():
    """The design numbers of the module docstring: fraction of the static angle reached at the
    end of each half-period of antagonistic switching (periodic regime)."""
    plant = SoftTail()
    expected = {0.5: (0.991, 0.896, 0.710), 1.0: (0.998, 0.925, 0.678)}
    for level, fractions in expected.items():
        static = float(plant.static_angle([level, 0.0]))
        for freq, want in zip((0.25, 0.5, 1.0), fractions):
            u, half = square_wave(level, freq, 1201)  # 24 s
            x = plant.simulate(u).x
            ends = half * np.arange(1, len(x) // half + 1)
            ends = ends[ends * plant.dt >= 12.0]  # ends of the half-periods after 12 s
            reached = np.abs(x[ends, 2]).mean() / static
            assert reached == pytest.approx(want, abs=2e-3), (level, freq, reached)


def test_matches_adaptive_integrator_on_a_switching_sequence_with_rk4_order():
    """RK4 (10 sub-steps of 2 ms) against DOP853 (rtol = atol = 1e-13) on the NumPy model.
    Measured: largest errors 2.3e-7 kPa, 2.8e-8 rad, 7.8e-7 rad/s, where a pump starts from
    0 kPa (the orifice law curves over p_eps = 0.5 kPa, which the pressure crosses within one
    sub-step); 20 and 40 sub-steps divide them by 15.3 and 15.8 (fourth order)."""
    u, half = square_wave(0.8, 1.0, 301)  # 6 s at 1 Hz
    u[150:] *= 0.5  # and a level change
    xk, ref = np.zeros(4), [np.zeros(4)]
    for j in range(0, 300, half):  # u is constant over each half-period: one solve per hold
        t = np.arange(half + 1) * 0.02
        sol = solve_ivp(tail_numpy, (0, t[-1]), xk, args=tuple(u[j]), method="DOP853", rtol=1e-13, atol=1e-13,
                        t_eval=t)
        ref.extend(sol.y.T[1:])
        xk = sol.y[:, -1]
    ref = np.array(ref)
    errs = np.array([np.abs(SoftTail(n_substeps=n).simulate(u).x - ref).max(axis=0) for n in (10, 20, 40)])
    assert np.all(errs[0] < [5e-7, 5e-7, 6e-8, 1.5e-6]), errs[0]  # kPa, kPa, rad, rad/s
    ratios = errs[:-1] / errs[1:]
    assert np.all((ratios > 13) & (ratios < 19)), ratios


# ---------------------------------------------------------------------------- contract
def test_metadata_and_contract():
    plant = SoftTail()
    assert plant.param_names == ("C", "q_max", "p_stall", "c_v", "p_eps", "a", "J", "b", "k1", "k3")
    np.testing.assert_array_equal(plant.param_vector(), [0.12, 20.0, 80.0, 1.2, 0.5, 1.6e-3, 1.25e-4, 1e-3, 0.02, 0.02])
    assert plant.state_layout().state_names == ("p1", "p2", "theta", "omega")
    assert (plant.n_x, plant.n_u, plant.dt, plant.n_substeps) == (4, 2, 0.02, 10)
    step = plant.step_function()
    assert step.name_in() == ["sim_state", "u", "params"]
    assert step.name_out() == ["sim_state_next", "x", "residual_norm"]
    x0, u0 = np.array([10.0, 3.0, 0.2, -1.0]), np.array([0.7, 0.1])
    s1, x1, r = step(x0, u0, plant.param_vector())
    assert float(r) == 0.0 and np.array_equal(np.asarray(s1), np.asarray(x1))
    np.testing.assert_allclose(plant.simulate(np.vstack([u0, u0]), x0).x[1], np.asarray(x1).ravel(), atol=1e-15)
    np.testing.assert_allclose(plant.one_step(x0[None], u0[None])[0], np.asarray(x1).ravel(), atol=1e-15)
    np.testing.assert_allclose(plant.rhs(x0, u0), tail_numpy(0, x0, *u0), rtol=1e-14)
    # the Jacobian is finite at zero pressure (smoothed orifice) and has the orifice's slope there
    import casadi as ca

    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    jac = ca.Function("j", [xs, us], [ca.jacobian(plant.rhs_function()(xs, us, plant.param_vector()), xs)])
    J0 = np.asarray(jac(np.zeros(4), np.zeros(2)))
    assert np.isfinite(J0).all() and J0[0, 0] == pytest.approx(-P.c_v / (2 * np.sqrt(P.p_eps)) / P.C, rel=1e-14)
    assert J0[0, 0] == pytest.approx(-1 / float(plant.pressure_time_constant(0.0)), rel=1e-14)


def test_measurement_noise_is_output_side_and_seeded():
    plant = SoftTail()
    u, _ = square_wave(0.6, 0.5, 2001)
    clean = plant.simulate(u)
    np.testing.assert_array_equal(clean.y, clean.x[:, 2:3])
    assert clean.ok and clean.noise_std == 0.0 and clean.y.shape == (2001, 1)
    a = plant.simulate(u, noise_std=0.01, seed=3)
    b = plant.simulate(u, noise_std=0.01, seed=3)
    c = plant.simulate(u, noise_std=0.01, seed=4)
    np.testing.assert_array_equal(a.x, clean.x)  # the states are not touched
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    assert np.std(a.y - clean.y) == pytest.approx(0.01, rel=0.05) and abs(np.mean(a.y - clean.y)) < 1e-3
    with pytest.raises(ValueError, match="noise_std"):
        plant.simulate(u, noise_std=-0.1)


def test_input_bounds_and_bad_input_errors():
    plant = SoftTail()
    for bad in (1.2, -0.01):
        with pytest.raises(ValueError, match=r"outside the PWM duty range \[0.0, 1.0\]"):
            plant.simulate(np.tile([0.5, bad], (5, 1)))
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.one_step(np.zeros((1, 4)), np.array([[bad, 0.0]]))
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.equilibrium([bad, 0.0])
        with pytest.raises(ValueError, match="outside the PWM duty range"):
            plant.static_angle([0.0, bad])
    res = plant.simulate(np.tile([1.0 + 1e-12, -1e-12], (3, 1)))  # rounding of a bound is clipped onto it
    np.testing.assert_array_equal(res.u, np.tile([1.0, 0.0], (3, 1)))
    np.testing.assert_array_equal(plant.u_min, [0.0, 0.0])
    np.testing.assert_array_equal(plant.u_max, [1.0, 1.0])
    res = plant.simulate(np.array([[0.5, 0.0], [np.nan, 0.0], [0.5, 0.0], [0.5, 0.0]]))  # NaN: failed from there on
    assert res.converged.tolist() == [True, True, False, False] and not res.ok and np.isnan(res.y[2:]).all()
    with pytest.raises(ValueError, match="u_seq must have shape"):
        plant.simulate(np.zeros((5, 1)))
    with pytest.raises(ValueError, match="x0"):
        plant.simulate(np.zeros((5, 2)), x0=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"PWM duties \[u1, u2\]"):
        plant.equilibrium([0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="finite PWM duties"):
        plant.equilibrium([np.nan, 0.0])
    for name in ("C", "q_max", "p_stall", "c_v", "p_eps", "a", "J", "k1"):
        with pytest.raises(ValueError, match=f"{name} must be a finite number > 0"):
            SoftTailParams(**{name: 0.0})
    for name in ("b", "k3"):
        with pytest.raises(ValueError, match=f"{name} must be a finite number >= 0"):
            SoftTailParams(**{name: -1.0})
    with pytest.raises(TypeError, match="SoftTailParams"):
        SoftTail(params={"C": 1.0})


# ---------------------------------------------------------------------------- FMUs
@pytest.fixture(scope="module")
def fmus():
    pytest.importorskip("fmpy")
    from fmu_testing import cached_fmu

    return {(v, k): cached_fmu("soft_tail", v, k) for v, k in ((2, "cs"), (3, "cs"), (3, "me"))}


STATES = ["p1", "p2", "theta", "omega"]


@pytest.mark.parametrize("version", [2, 3])
def test_cs_fmu_matches_the_native_plant_over_a_switching_sequence(fmus, version):
    import fmpy
    from fmpy.validation import validate_fmu

    from fmu_testing import (
        exported_symbols,
        fmi_function_names,
        held_inputs,
        input_signal,
    )

    fmu = fmus[version, "cs"]
    assert validate_fmu(str(fmu)) == []
    assert exported_symbols(fmu) == fmi_function_names(version)
    md = fmpy.read_model_description(str(fmu))
    bounds = {v.name: (float(v.min), float(v.max)) for v in md.modelVariables if v.causality == "input"}
    assert bounds == {"u1": (0.0, 1.0), "u2": (0.0, 1.0)}
    plant = SoftTail()
    u, _ = square_wave(0.9, 1.0, 301)
    u[100:200] = square_wave(0.4, 0.5, 100)[0]  # 0.5 Hz at another level in the middle
    t = np.arange(301) * plant.dt
    for interval in (plant.dt, 5 * plant.dt):
        res = fmpy.simulate_fmu(str(fmu), stop_time=6.0, output_interval=interval,
                                input=input_signal(["u1", "u2"], t, u), output=STATES)
        assert res["time"][-1] == pytest.approx(6.0, abs=1e-12)  # also guards a truncated FMI 2 result
        ref = plant.simulate(held_inputs(u, plant.dt, res["time"])).x[np.rint(res["time"] / plant.dt).astype(int)]
        got = np.column_stack([res[n] for n in STATES])
        assert np.abs(got - ref).max() <= 1e-9, np.abs(got - ref).max()
    # parameters are FMU parameters: a changed compliance as natively
    res = fmpy.simulate_fmu(str(fmu), stop_time=2.0, start_values={"C": 0.3, "u1": 0.7}, output=STATES)
    import dataclasses

    ref = SoftTail(dataclasses.replace(P, C=0.3)).simulate(np.tile([0.7, 0.0], (101, 1))).x
    assert np.abs(np.column_stack([res[n] for n in STATES]) - ref).max() <= 1e-9


@pytest.mark.parametrize("version", [2, 3])
def test_cs_fmu_refuses_duties_outside_the_range(fmus, version):
    from fmu_testing import open_instance, refused

    log = []
    inst = open_instance(fmus[version, "cs"], log)
    setter = inst.setReal if version == 2 else inst.setFloat64
    try:
        with refused(inst):
            setter([5], [1.5])  # u1
        with refused(inst):
            setter([6], [-0.1])  # u2
        with refused(inst):
            setter([7], [0.0])  # C must be > 0
        setter([5, 6], [1.0, 0.0])  # the bounds themselves are accepted
        if version == 2:
            inst.setupExperiment(startTime=0.0)
            inst.enterInitializationMode()
        else:
            inst.enterInitializationMode(startTime=0.0)
        inst.exitInitializationMode()
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.02)
        with refused(inst):  # also between steps
            setter([5], [1.0 + 1e-6])
        assert any("outside its range" in m for _, _, m in log)
    finally:
        inst.terminate()
        inst.freeInstance()


def test_me_fmu_matches_a_reference_integrator(fmus):
    import fmpy
    from fmpy.validation import validate_fmu

    fmu = fmus[3, "me"]
    assert validate_fmu(str(fmu)) == []
    md = fmpy.read_model_description(str(fmu))
    assert md.modelExchange is not None and len(md.derivatives) == 4
    res = fmpy.simulate_fmu(str(fmu), stop_time=4.0, output_interval=0.05, relative_tolerance=1e-10,
                            start_values={"u1": 0.6, "u2": 0.1}, output=STATES)
    assert res["time"][-1] == pytest.approx(4.0)
    plant = SoftTail()
    sol = solve_ivp(lambda t, x: plant.rhs(x, [0.6, 0.1]), (0, 4.0), np.zeros(4), method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=res["time"])
    scale = np.array([50.0, 50.0, 1.0, 10.0])
    assert np.abs((np.column_stack([res[n] for n in STATES]) - sol.y.T) / scale).max() <= 1e-7


def test_cli_lists_and_builds_the_plant(tmp_path, capsys):
    pytest.importorskip("fmpy")
    from anchortools.cli import main

    assert main(["fmu", "list"]) == 0
    assert "soft_tail" in capsys.readouterr().out.split()
    assert main(["fmu", "build", "soft_tail", "--out", str(tmp_path), "--fmi", "3", "--kind", "me"]) == 0
    assert (tmp_path / "soft_tail_fmi3_me.fmu").exists()


# ============================================================================ hardware effects
HW = SoftTailHardwareParams(**HARDWARE_EFFECTS)
HW_STATES = STATES + ["m_creep", "m_hyst"]


def effects(**on):
    """The six-state plant with only the named effects on (the others off)."""
    return SoftTail(SoftTailHardwareParams(**on))


def tail_hardware_numpy(t, x, u1, u2, q=HW):
    """The hardware model of the module docstring written again in NumPy (reference)."""
    def w(u):
        return max(u - q.duty_deadzone, 0.0) / (1 - q.duty_deadzone)

    def chamber(p, flow):
        q_out = q.c_v * np.sign(p) * (np.sqrt(abs(p) + q.p_eps) - np.sqrt(q.p_eps))
        return (flow * (1 - p / q.p_stall) - q_out) / (q.C + q.C_wall)

    p1, p2, th, om, m_creep, m_hyst = x
    dp1, dp2 = chamber(p1, q.q_max * w(u1)), chamber(p2, q.pump2_flow * q.q_max * w(u2))
    dv = q.a * (dp1 - dp2)
    dm_hyst = dv - (abs(dv) * m_hyst + dv * abs(m_hyst)) / (2 * q.r_hyst) if q.r_hyst > 0 else 0.0
    dm_creep = -m_creep / q.tau_creep + q.g_creep / (1 - q.g_creep) * (q.k1 + 3 * q.k3 * th**2) * om
    dom = (q.a * (p1 - p2) - m_hyst - q.b * om - q.k1 * th - q.k3 * th**3 - m_creep) / q.J
    return [dp1, dp2, om, dom, dm_creep, dm_hyst]


def test_hardware_layout_and_effects_off_are_the_paper_plant_bit_for_bit():
    plant = SoftTail.hardware()
    assert plant.n_x == 6 and plant.state_layout().state_names == tuple(HW_STATES)
    assert plant.state_names[2] == "theta"  # the learned angle keeps its index
    assert plant.param_names == SoftTail().param_names + tuple(HARDWARE_EFFECTS)
    np.testing.assert_array_equal(plant.param_vector()[10:], list(HARDWARE_EFFECTS.values()))
    assert plant.tracking == HARDWARE_TRACKING and SoftTail().tracking is None
    assert SoftTail.n_x == 4 and SoftTail().n_x == 4  # the class and the paper's plant keep four states
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(-5, 60, (50, 2)), rng.uniform(-1.5, 1.5, 50), rng.uniform(-5, 5, 50),
                         rng.uniform(-0.02, 0.02, (50, 2))])
    u = rng.uniform(0, 1, (50, 2))
    np.testing.assert_allclose(plant.rhs(x, u), [tail_hardware_numpy(0, xi, *ui) for xi, ui in zip(x, u)],
                               rtol=1e-13, atol=1e-15)
    # every effect off: the first four states are the paper plant's exactly, the two moments stay 0
    u_seq = rng.uniform(0, 1, (400, 2))
    u_seq[::9] = 0.0
    off = effects().simulate(u_seq)
    assert off.x.shape == (400, 6)
    np.testing.assert_array_equal(off.x[:, :4], SoftTail().simulate(u_seq).x)
    np.testing.assert_array_equal(off.x[:, 4:], 0.0)
    eq = plant.equilibrium([0.6, 0.3])
    assert eq.x.shape == (6,) and eq.x[3:].tolist() == [0.0, 0.0, 0.0] and eq.residual <= 1e-12


def test_wall_compliance_scales_the_pressure_time_constant():
    """C_wall adds to C: the steady pressures stay, tau = (C + C_wall) / (dq_out/dp + q_max u / p_stall)
    (3x the paper's with the hardware 0.24 mL/kPa), checked by the step-response fit of the base test."""
    plant, base = effects(C_wall=HW.C_wall), SoftTail()
    L = np.linspace(0, 1, 11)
    np.testing.assert_array_equal(plant.steady_pressure(L), base.steady_pressure(L))
    np.testing.assert_allclose(plant.pressure_time_constant(L), 3 * base.pressure_time_constant(L), rtol=1e-14)
    for u0 in (0.1, 0.5, 1.0):
        tau = float(plant.pressure_time_constant(u0))
        p_ss = float(plant.steady_pressure(u0))
        slope_out = P.c_v / (2 * np.sqrt(p_ss + P.p_eps))
        assert tau == pytest.approx((P.C + HW.C_wall) / (slope_out + P.q_max * u0 / P.p_stall), rel=1e-14)
        du = 1e-4 if u0 < 1 else -1e-4
        T = int(3 * tau / plant.dt) + 1
        p = plant.simulate(np.tile([u0 + du, 0.0], (T, 1)), plant.equilibrium([u0, 0.0]).x).x[:, 0]
        slope = np.polyfit(np.arange(T) * plant.dt, np.log(np.abs(float(plant.steady_pressure(u0 + du)) - p)), 1)[0]
        assert -1 / slope == pytest.approx(tau, rel=2e-3)


@pytest.mark.parametrize("u", [[0.5, 0.0], [1.0, 0.2], [0.0, 0.7]])
def test_creep_follows_the_standard_linear_solid_closed_form(u):
    """Held moment M = a (p1* - p2*). From the instantaneous equilibrium s(theta0) = (1 - g) M,
    m_creep = g M, the angle creeps along s(theta(t)) = M (1 - g exp(-(1 - g) t / tau_c)) to the
    relaxed static angle s^-1(M). The closed form is quasi-static: the bending mode's damping lags
    it by b theta' / s' (measured at most 1.4e-3 of the creep for t >= 1 s at these duties; 6e-3
    in the first second, where the mode starts from rest)."""
    g, tau = HW.g_creep, HW.tau_creep
    plant = effects(g_creep=g, tau_creep=tau)
    eq = plant.equilibrium(u)
    M = P.a * (eq.x[0] - eq.x[1])
    x0 = eq.x.copy()
    x0[2], x0[4] = stiffening_angle((1 - g) * M, P.k1, P.k3), g * M
    t = np.arange(5001) * plant.dt  # 100 s, 15 creep times
    x = plant.simulate(np.tile(u, (len(t), 1)), x0).x
    np.testing.assert_array_equal(x[:, :2], np.tile(eq.x[:2], (len(t), 1)))  # the pressures stay
    closed = stiffening_angle(M * (1 - g * np.exp(-(1 - g) * t / tau)), P.k1, P.k3)
    creep = abs(eq.x[2] - x0[2])
    assert np.abs(x[t >= 1, 2] - closed[t >= 1]).max() <= 2e-3 * creep
    assert abs(x[-1, 2] - float(plant.static_angle(u))) <= 1e-7  # relaxed: the static map of the paper's plant
    # a true step from rest: after the pressure and bending transients the gap M - s(theta) decays
    # with the retardation rate (1 - g) / tau_c (fit over 4-30 s; measured within 3.5e-4)
    x = plant.simulate(np.tile(u, (len(t), 1))).x
    sel = (t >= 4) & (t <= 30)
    gap = np.abs(M - (P.k1 * x[sel, 2] + P.k3 * x[sel, 2] ** 3))
    assert -np.polyfit(t[sel], np.log(gap), 1)[0] == pytest.approx((1 - g) / tau, rel=2e-3)
    assert abs(x[-1, 2] - eq.x[2]) <= 1e-7


def hysteresis_cycle(plant, freq, periods=3):
    """Slow sine on pump 1, u1 = (1 - cos 2 pi f t) / 2, pump 2 off: the last period's pressure
    moment v = a (p1 - p2), hysteretic moment and angle, split at the reversals of v."""
    per = round(1 / freq / plant.dt)
    t = np.arange(periods * per + 1) * plant.dt
    x = plant.simulate(np.column_stack([0.5 * (1 - np.cos(2 * np.pi * freq * t)), np.zeros_like(t)])).x[-per - 1:]
    v, m, th = P.a * (x[:, 0] - x[:, 1]), x[:, 5], x[:, 2]
    lo, hi = int(np.argmin(v)), int(np.argmax(v))
    assert lo < hi  # the period starts near the minimum
    up, down = slice(lo, hi + 1), slice(hi, None)
    return {"v": v, "m": m, "theta": th, "up": up, "down": down, "lo": lo, "hi": hi}


def test_hysteresis_is_rate_independent_with_the_bouc_wen_loop():
    """Bouc-Wen on the pressure moment, r = 6e-3 N m, at 0.01 and 0.02 Hz (100 and 50 s periods):
    1. each branch of m_hyst(v) equals the closed form bouc_wen_branch from its reversal point to
       1e-7 r (RK4 over the kinks of |v'| and |m|; measured 4e-9 r) at both frequencies, so the
       loop is the same at both (only the reversal points could move, by the pressure lag);
    2. the loop width in moment at the middle of the swing is 2 r (1 - exp(-(dv/2 - r)/r)) for a
       swing dv >> r (saturated reversals, |m| = r (1 - 5e-6));
    3. the angle loop width at mid-swing, theta_down - theta_up, is the rate-independent
       s^-1(v - m_down) - s^-1(v - m_up) plus the viscous lag, linear in the frequency (measured
       +0.7 % and +1.4 %): the Richardson value 2 W(f) - W(2 f) equals the closed forms' to 2e-4
       (measured 1e-5)."""
    r = HW.r_hyst
    plant = effects(r_hyst=r)
    widths = {}
    for freq in (0.01, 0.02):
        c = hysteresis_cycle(plant, freq)
        v, m, th = c["v"], c["m"], c["theta"]
        for branch, start in ((c["up"], c["lo"]), (c["down"], c["hi"])):
            assert np.abs(m[branch] - bouc_wen_branch(v[branch], v[start], m[start], r)).max() <= 1e-7 * r
        assert abs(m[c["hi"]]) == pytest.approx(r, rel=1e-5) and abs(m[c["lo"]]) == pytest.approx(r, rel=1e-5)
        assert np.abs(m).max() < r
        swing = v[c["hi"]] - v[c["lo"]]
        vm = v[c["lo"]] + swing / 2
        vd, md, thd = v[c["down"]][::-1], m[c["down"]][::-1], th[c["down"]][::-1]  # ascending v for interp
        m_up, m_down = np.interp(vm, v[c["up"]], m[c["up"]]), np.interp(vm, vd, md)
        assert m_up - m_down == pytest.approx(2 * r * (1 - np.exp(-(swing / 2 - r) / r)), rel=1e-5)
        closed = stiffening_angle(vm - m_down, P.k1, P.k3) - stiffening_angle(vm - m_up, P.k1, P.k3)
        widths[freq] = (np.interp(vm, vd, thd) - np.interp(vm, v[c["up"]], th[c["up"]]), closed)
    (w1, c1), (w2, c2) = widths[0.01], widths[0.02]
    assert abs(c1 - c2) <= 2e-4 * c1  # the same loop: the pressure lag moves the reversals by 1e-5 N m only
    assert 0 < w1 - c1 < 0.01 * c1 and 0 < w2 - c2 < 0.02 * c1
    assert 2 * w1 - w2 == pytest.approx(2 * c1 - c2, rel=2e-4)


def test_bouc_wen_branch_closed_form():
    """bouc_wen_branch against dm/dv integrated by DOP853 (slope 1 while m is behind, exponential
    approach to +-r ahead), rising and falling, from inside and from the far side of 0."""
    r = 6e-3
    for v0, m0, sign in ((0.0, -0.9 * r, 1.0), (0.01, 0.3 * r, 1.0), (0.05, 0.99 * r, -1.0), (0.0, -0.2 * r, -1.0)):
        v = v0 + sign * np.linspace(0, 0.04, 401)

        def dmdv(_, mu):  # mu = sign m along the travel sign (v - v0)
            return [1.0 - max(mu[0], 0.0) / r]

        ref = solve_ivp(dmdv, (0, 0.04), [sign * m0], method="DOP853", rtol=1e-12, atol=1e-15,
                        t_eval=np.linspace(0, 0.04, 401)).y[0] * sign
        np.testing.assert_allclose(bouc_wen_branch(v, v0, m0, r), ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="one side"):
        bouc_wen_branch([0.0, 2.0], 1.0, 0.0, r)


def test_pump_mismatch_and_deadzone_static_pressures_and_angles():
    """Pump 2 at 80 % flow, a 15 % deadzone rescaled above (w = (u - 0.15) / 0.85): inflow equals
    outflow at the closed-form pressures (to rounding), a 40 s hold reaches them (1e-9 kPa), a duty
    below the deadzone gives exactly 0 kPa, full duty the full flow, and the static angles are
    s^-1(a (p1* - p2*)) with the asymmetric pumps."""
    plant = effects(pump2_flow=HW.pump2_flow, duty_deadzone=HW.duty_deadzone)
    base = SoftTail()
    L = np.array([0.0, 0.1, 0.15, 0.2, 0.5, 0.8, 1.0])
    w = np.maximum(L - 0.15, 0.0) / 0.85
    for pump, eta in ((1, 1.0), (2, 0.8)):
        p = plant.steady_pressure(L, pump)
        q_in = P.q_max * eta * w * (1 - p / P.p_stall)
        assert np.abs(q_in - orifice_flow(p, P.c_v, P.p_eps)).max() <= 1e-13 * P.q_max
        np.testing.assert_allclose(p, base.steady_pressure(eta * w), rtol=1e-14, atol=0)  # only q_max w counts
    assert plant.steady_pressure(1.0, 1) == base.steady_pressure(1.0)  # rescaled: full duty, full flow
    assert plant.steady_pressure(0.15, 2) == 0.0
    for u in ([0.1, 0.05], [0.6, 0.0], [0.0, 0.6], [0.9, 0.4], [0.3, 1.0]):
        x = plant.simulate(np.tile(u, (2001, 1))).x
        eq = plant.equilibrium(u)
        np.testing.assert_allclose(x[-1], eq.x, rtol=0, atol=1e-9)
        wu = np.maximum(np.array(u) - 0.15, 0.0) / 0.85
        closed = stiffening_angle(P.a * (base.steady_pressure(wu[0]) - base.steady_pressure(0.8 * wu[1])), P.k1, P.k3)
        assert float(plant.static_angle(u)) == pytest.approx(float(closed), abs=1e-15)
        assert eq.info["tau_p"][1] == pytest.approx(float(plant.pressure_time_constant(u[1], 2)), rel=1e-15)
    x = plant.simulate(np.tile([0.15, 0.149], (500, 1))).x
    assert np.all(x == 0.0)  # below/at the deadzone nothing moves
    assert -plant.static_angle([0.0, 1.0]) < plant.bending_envelope  # pump 2 bends less far
    with pytest.raises(ValueError, match="pump must be 1 or 2"):
        plant.steady_pressure(0.5, pump=3)


def test_hardware_plant_matches_adaptive_integrator():
    """All effects at the hardware values, RK4 (10 sub-steps) against DOP853 (rtol = atol = 1e-12)
    on the NumPy model over a switching sequence with a level change and pump 2 inside its
    deadzone. Measured: 2.7e-9 kPa, 1.0e-6 rad, 9.2e-6 rad/s, 7e-9 / 3.5e-8 N m (creep /
    hysteresis); the angle converges at order ~2.5 (ratios 5.5-5.9 per halving), not 4, over
    the kinks of the Bouc-Wen law (|v'|, |m_hyst|)."""
    plant = SoftTail.hardware()
    u, half = square_wave(0.8, 1.0, 301)
    u[150:] *= 0.5
    u[200:250, 1] = 0.1  # below the deadzone
    xk, ref = np.zeros(6), [np.zeros(6)]
    for j in range(0, 300, half):
        t = np.arange(half + 1) * plant.dt
        sol = solve_ivp(tail_hardware_numpy, (0, t[-1]), xk, args=tuple(u[j]), method="DOP853", rtol=1e-12,
                        atol=1e-12, t_eval=t)
        ref.extend(sol.y.T[1:])
        xk = sol.y[:, -1]
    ref = np.array(ref)
    errs = np.array([np.abs(SoftTail(HW, n_substeps=n).simulate(u).x - ref).max(axis=0) for n in (10, 20)])
    assert np.all(errs[0] < [1e-8, 1e-8, 3e-6, 3e-5, 3e-8, 1e-7]), errs[0]  # kPa, kPa, rad, rad/s, N m, N m
    assert np.all(errs[0, 2:4] / errs[1, 2:4] > 4), errs  # converges (at least order 2)


def test_tracking_error_statistics():
    """AR(1) error (0.5 deg, 0.2 s): the autocovariance at lags 0-25 (5 correlation times) is
    sigma^2 phi^k, phi = exp(-dt / tau_n), over 4e6 samples (400 series; known zero mean). The
    estimator's standard error is at most sigma^2 sqrt(2 (1 + phi^2) / ((1 - phi^2) N)) = 2.2e-3
    sigma^2; tolerance 5 of them. Drift (0.5 deg/sqrt(s)): the variance after k samples is
    D^2 k dt over 20 000 walks (relative standard error sqrt(2 / 20000) = 1 %; tolerance 5 %),
    its increments are white (lag-1 correlation within 5 / sqrt(N))."""
    dt, sigma, tau_n, D = 0.02, HARDWARE_TRACKING.std, HARDWARE_TRACKING.corr_time, HARDWARE_TRACKING.drift
    e = tracking_error(TrackingNoise(std=sigma, corr_time=tau_n), (400, 10000), dt, np.random.default_rng(11))
    phi = np.exp(-dt / tau_n)
    se = np.sqrt(2 * (1 + phi**2) / ((1 - phi**2) * e.size))
    for k in range(26):
        c = np.mean(e[:, : e.shape[1] - k] * e[:, k:]) / sigma**2
        assert abs(c - phi**k) <= 5 * se, (k, c, phi**k)
    assert np.abs(e[:, 0]).mean() == pytest.approx(sigma * np.sqrt(2 / np.pi), rel=0.15)  # starts stationary
    d = tracking_error(TrackingNoise(drift=D), (20000, 251), dt, np.random.default_rng(12))
    assert np.all(d[:, 0] == 0.0)
    for k in (25, 50, 100, 250):
        assert np.mean(d[:, k] ** 2) == pytest.approx(D**2 * k * dt, rel=0.05), k
    steps = np.diff(d, axis=1)
    assert np.mean(steps**2) == pytest.approx(D**2 * dt, rel=0.01)
    assert abs(np.mean(steps[:, 1:] * steps[:, :-1])) / (D**2 * dt) <= 5 / np.sqrt(steps.size)
    assert np.all(tracking_error(TrackingNoise(), (3, 7), dt, np.random.default_rng(0)) == 0.0)


def test_tracking_error_is_output_side_and_seeded():
    plant = SoftTail.hardware()
    u, _ = square_wave(0.6, 0.5, 1001)
    a, b, c = plant.simulate(u, seed=3), plant.simulate(u, seed=3), plant.simulate(u, seed=4)
    np.testing.assert_array_equal(a.x, c.x)  # the states are not touched
    np.testing.assert_array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y) and a.tracking == HARDWARE_TRACKING
    expected = tracking_error(HARDWARE_TRACKING, (1001,), plant.dt, np.random.default_rng(3))
    np.testing.assert_array_equal(a.y[:, 0], a.x[:, 2] + expected)
    # with white noise too: the white noise is drawn first, from the same generator
    rng = np.random.default_rng(3)
    white = 0.01 * rng.standard_normal((1001, 1))
    both = plant.simulate(u, noise_std=0.01, seed=3)
    np.testing.assert_array_equal(both.y, a.x[:, 2:3] + white + tracking_error(HARDWARE_TRACKING, (1001,), plant.dt,
                                                                              rng)[:, None])
    with pytest.raises(ValueError, match="corr_time"):
        TrackingNoise(corr_time=0.0)
    with pytest.raises(TypeError, match="TrackingNoise"):
        SoftTail(tracking={"std": 0.1})


def test_hardware_plant_is_robust_to_admissible_inputs_and_refuses_unresolved_effects():
    """Random duty steps (exact 0 and 1, around the deadzone, every sample a new level) from rest
    and from a bent state simulate without failure, also at the extremes of the effect
    parameters; the hysteretic moment stays inside (-r, r)."""
    rng = np.random.default_rng(21)
    u = rng.choice([0.0, 0.1, 0.15, 0.1500001, 0.5, 0.9, 1.0], size=(8, 750, 2))
    u[4:] = rng.uniform(0, 1, (4, 750, 2))
    u[6, ::2] = [1.0, 0.0]
    u[6, 1::2] = [0.0, 1.0]  # full antagonistic switching every sample
    extreme = dict(HARDWARE_EFFECTS, g_creep=0.9, tau_creep=0.002, duty_deadzone=0.9, pump2_flow=2.0, C_wall=0.0)
    probe = SoftTail(SoftTailHardwareParams(**dict(extreme, r_hyst=1.0)))
    h = probe.dt / probe.n_substeps
    q = probe.params
    r_min = h * q.a * (q.q_max * 3.0 + 2 * float(orifice_flow(q.p_stall, q.c_v, q.p_eps))) / q.C
    for params in (HW, SoftTailHardwareParams(**dict(extreme, r_hyst=1.0001 * r_min))):
        plant = SoftTail(params)
        x0 = np.zeros((8, 6))
        x0[4:, :3] = [40.0, 5.0, 1.2]
        x = plant.simulate_batch(u, x0)
        assert np.isfinite(x).all()
        assert np.abs(x[:, :, 5]).max() < params.r_hyst
        assert np.all(x[:, :, :2] > -1e-9) and np.all(x[:, :, :2] < P.p_stall)
    with pytest.raises(ValueError, match="r_hyst = .* is below"):
        SoftTail(SoftTailHardwareParams(**dict(extreme, r_hyst=0.99 * r_min)))
    with pytest.raises(ValueError, match="tau_creep = .* shorter than the RK4 sub-step"):
        SoftTail(SoftTailHardwareParams(tau_creep=1e-3))
    for name, bad in (("C_wall", -0.1), ("g_creep", 0.95), ("tau_creep", 0.0), ("r_hyst", -1e-3),
                      ("pump2_flow", 0.0), ("duty_deadzone", 0.91), ("g_creep", np.nan)):
        with pytest.raises(ValueError, match=f"SoftTailHardwareParams.{name} must be a finite number in"):
            SoftTailHardwareParams(**{name: bad})
    with pytest.raises(ValueError, match="m_hyst must lie in"):
        SoftTail.hardware().static_angle([0.5, 0.0], m_hyst=HW.r_hyst)
    assert SoftTail.hardware().static_angle([0.5, 0.0], m_hyst=-0.5 * HW.r_hyst) > SoftTail.hardware().static_angle(
        [0.5, 0.0])


# ---------------------------------------------------------------------------- hardware FMUs
#: Every effect off: the six-state model reduces to the paper's plant.
EFFECTS_OFF = {"C_wall": 0.0, "g_creep": 0.0, "r_hyst": 0.0, "pump2_flow": 1.0, "duty_deadzone": 0.0}
#: The units and ranges the hardware tail's FMU parameters declare (written out once more).
PARAM_UNITS = {"C": "ml/kPa", "q_max": "ml/s", "p_stall": "kPa", "c_v": "ml/(s.kPa0.5)", "p_eps": "kPa",
               "a": "N.m/kPa", "J": "kg.m2", "b": "N.m.s/rad", "k1": "N.m/rad", "k3": "N.m/rad3", "C_wall": "ml/kPa",
               "g_creep": "1", "tau_creep": "s", "r_hyst": "N.m", "pump2_flow": "1", "duty_deadzone": "1"}


@pytest.fixture(scope="module")
def hardware_fmus():
    """The catalogue's ``soft_tail_hardware`` FMUs (parameter start values: SoftTail.hardware())."""
    pytest.importorskip("fmpy")
    from fmu_testing import cached_fmu

    return {(v, k): cached_fmu("soft_tail_hardware", v, k) for v, k in ((2, "cs"), (3, "cs"), (3, "me"))}


def test_the_hardware_tail_is_a_catalogue_plant():
    from fmu_models.catalog import make_plant

    plant = make_plant("soft_tail_hardware")
    assert plant.name == "soft_tail_hardware" and effects().name == "soft_tail_hardware"
    assert SoftTail().name == "soft_tail" and SoftTail.name == "soft_tail"
    assert plant.params == HW and plant.tracking == HARDWARE_TRACKING and plant.n_x == 6


@pytest.mark.parametrize("version", [2, 3])
def test_hardware_cs_fmu_declares_the_effects_and_matches_the_native_plant_bit_for_bit(hardware_fmus, version):
    """The FMU at its defaults (every effect at the hardware value), with every effect off, and
    with one effect at a time, against the native plant with the same parameters: equal bit for
    bit at every communication point (at 0.02 s, the sample period, and 0.1 s)."""
    import fmpy
    from fmpy.validation import validate_fmu

    from fmu_testing import held_inputs, input_signal

    fmu = hardware_fmus[version, "cs"]
    assert validate_fmu(str(fmu)) == []
    md = fmpy.read_model_description(str(fmu))
    assert md.modelName == md.coSimulation.modelIdentifier == "soft_tail_hardware"
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert list(params) == list(SoftTail.hardware().param_names) == list(PARAM_UNITS)
    assert {n: v.unit or v.declaredType.unit for n, v in params.items()} == PARAM_UNITS
    assert {n: float(v.start) for n, v in params.items()} == dict(zip(params, SoftTail.hardware().param_vector()))
    assert all(float(v.min) == 0.0 for v in params.values())
    assert {n for n, v in params.items() if v.max is not None} == {"g_creep", "duty_deadzone"}
    assert float(params["g_creep"].max) == 0.9 and float(params["duty_deadzone"].max) == 0.9
    u, _ = square_wave(0.9, 1.0, 301)
    u[100:200] = square_wave(0.4, 0.5, 100)[0]
    u[200:250, 0] = 0.12  # inside the deadzone
    t = np.arange(301) * 0.02
    cases = [({}, SoftTail.hardware()), (EFFECTS_OFF, effects())]
    cases += [(dict(EFFECTS_OFF, **{k: HARDWARE_EFFECTS[k] for k in keys}), effects(**{k: HARDWARE_EFFECTS[k]
                                                                                         for k in keys}))
              for keys in (("C_wall",), ("g_creep", "tau_creep"), ("r_hyst",), ("pump2_flow", "duty_deadzone"))]
    theta = []
    for start, native in cases:
        for interval in (0.02, 0.1):
            res = fmpy.simulate_fmu(str(fmu), stop_time=6.0, output_interval=interval, start_values=start,
                                    input=input_signal(["u1", "u2"], t, u), output=HW_STATES)
            assert res["time"][-1] == pytest.approx(6.0, abs=1e-12)
            k = np.rint(res["time"] / native.dt).astype(int)
            ref = native.simulate(held_inputs(u, native.dt, res["time"])).x[k]
            got = np.column_stack([res[n] for n in HW_STATES])
            np.testing.assert_array_equal(got, ref, err_msg=f"start values {start}, interval {interval}")
            if start == EFFECTS_OFF:  # the paper's plant, and the moments stay 0
                np.testing.assert_array_equal(got[:, :4], SoftTail().simulate(held_inputs(u, 0.02, res["time"])).x[k])
                assert np.all(got[:, 4:] == 0.0)
        theta.append(got[:, 2])
    # each effect moves the angle (by more than 0.5 deg somewhere): the comparisons above are not of idle effects
    for i in (0, 2, 3, 4, 5):
        assert np.abs(theta[i] - theta[1]).max() > np.deg2rad(0.5), cases[i][0]


def test_a_data_set_from_the_fmu_is_the_native_one_plus_the_tracking_error(hardware_fmus):
    """The tracking noise is not in the FMU (an FMU is deterministic; module docstring): the
    measured angle of a run is the FMU's theta plus :func:`tracking_error` of the run's seed,
    equal bit for bit to the native ``SoftTail.hardware().simulate(u, seed=...)``."""
    import fmpy

    from fmu_testing import input_signal

    plant = SoftTail.hardware()
    u, _ = square_wave(0.75, 0.5, 501)
    t = np.arange(501) * plant.dt
    res = fmpy.simulate_fmu(str(hardware_fmus[2, "cs"]), stop_time=t[-1], output_interval=plant.dt,
                            input=input_signal(["u1", "u2"], t, u), output=["theta"])
    measured = res["theta"] + tracking_error(HARDWARE_TRACKING, (501,), plant.dt, np.random.default_rng(7))
    np.testing.assert_array_equal(measured, plant.simulate(u, seed=7).y[:, 0])


def test_hardware_me_fmu_matches_a_reference_integrator(hardware_fmus):
    import fmpy

    fmu = hardware_fmus[3, "me"]
    assert len(fmpy.read_model_description(str(fmu)).derivatives) == 6
    res = fmpy.simulate_fmu(str(fmu), stop_time=6.0, output_interval=0.05, relative_tolerance=1e-10,
                            start_values={**HARDWARE_EFFECTS, "u1": 0.6, "u2": 0.3}, output=HW_STATES)
    assert res["time"][-1] == pytest.approx(6.0)
    sol = solve_ivp(tail_hardware_numpy, (0, 6.0), np.zeros(6), args=(0.6, 0.3), method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=res["time"])
    scale = np.array([50.0, 50.0, 1.0, 10.0, HW.g_creep * 0.08, HW.r_hyst])  # kPa, kPa, rad, rad/s, N m, N m
    assert np.abs((np.column_stack([res[n] for n in HW_STATES]) - sol.y.T) / scale).max() <= 1e-7
