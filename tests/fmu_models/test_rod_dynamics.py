"""Dynamic known answers of the continuum arm (rod notes §3 C5/C5', §7.5).

* Free vibration after releasing a small tip load (no gravity, no damping, no tendon load):
  at dt = 2 ms the first bending frequency is Euler-Bernoulli's 1.8751^2/(2 pi L^2) sqrt(EI/rho A).
* At dt = 0.03 s the fitted frequency shift and decay equal those of the principal root of the
  BDF-alpha recursion applied to y' = i w y: (i w - c0) z^2 - (c1 + d1 i w) z - c2 = 0.
* A long constant input settles onto ``equilibrium(u)``; R stays orthonormal; the tendon length
  constraints hold at every sample; a failed step is flagged and NaN from there on.
"""

import numpy as np
import pytest
from scipy.optimize import curve_fit

from fmu_models import ContinuumArm, ContinuumArmParams

FREE = dict(input_mode="tension", gravity=(0.0, 0.0, 0.0), drag=(0.0, 0.0, 0.0), B_bt=(0.0, 0.0, 0.0))


def _released(dt, alpha, T, tension=0.0):
    """Tip x(t) (T,) of the arm released at rest from a small transverse tip load, all three
    tendons held at ``tension`` (N)."""
    P = ContinuumArmParams(dt=dt, alpha=alpha, **FREE)
    load = 0.01 * P.EI / P.length**2
    loaded = ContinuumArm(ContinuumArmParams(dt=dt, alpha=alpha, tip_force=(load, 0, 0), **FREE))
    eq = loaded.equilibrium([tension] * 3, keep_state=True)
    res = ContinuumArm(P).simulate(np.full((T, 3), tension), x0=eq)
    assert res.ok, res.info["failed_at"]
    return np.arange(T) * dt, res.x[:, -24], P


def _fit(t, x):
    """Frequency (Hz) and damping ratio of a damped sinusoid fitted to x(t)."""

    def model(t, A, s, w, ph, c):
        return A * np.exp(-s * t) * np.cos(w * t + ph) + c

    i0 = np.argmax(np.abs(np.diff(np.sign(x - x.mean()))) > 0)  # first zero crossing: period guess
    w0 = np.pi / (2 * max(t[i0], t[1]))
    p, _ = curve_fit(model, t, x, p0=[x[0], 0.0, w0, 0.0, 0.0], maxfev=20000)
    _, s, w, _, _ = p
    return abs(w) / (2 * np.pi), s / np.hypot(s, w)


def _principal_root(f, dt, alpha):
    c0 = (1.5 + alpha) / (dt * (1 + alpha))
    c1 = -2 / dt
    c2 = (0.5 + alpha) / (dt * (1 + alpha))
    d1 = alpha / (1 + alpha)
    w = 2 * np.pi * f
    z = np.roots([1j * w - c0, -(c1 + d1 * 1j * w), -c2])
    z = z[np.argmin(np.abs(z - np.exp(1j * w * dt)))]
    return np.angle(z) / (2 * np.pi * dt), -np.log(abs(z)) / np.hypot(np.log(abs(z)), np.angle(z))


@pytest.fixture(scope="module")
def small_dt_fit():
    t, x, P = _released(0.002, -0.2, 500)  # 1 s, about 2.4 periods
    return _fit(t, x), P


def test_first_bending_frequency_matches_beam_theory(small_dt_fit):
    (f, zeta), P = small_dt_fit
    f_beam = 1.87510407**2 / (2 * np.pi * P.length**2) * np.sqrt(P.EI / (P.density * P.area))
    assert f_beam == pytest.approx(2.40, abs=0.01)  # notes §6
    assert f == pytest.approx(f_beam, rel=0.01)  # measured -0.02 %
    assert abs(zeta) < 1e-3  # no physical damping, BDF-alpha damping ~ (w dt)^3 here


def test_equal_tendon_tension_does_not_soften_the_arm(small_dt_fit):
    # 3 x 20 N is 380 x the buckling load pi^2 EI / (4 L^2) = 0.157 N of a fixed-direction end
    # force; routed along the backbone the tendons load it internally, so the first mode stays
    # (a model with the tension as an external end force would buckle or lose its frequency)
    (f0, _), P = small_dt_fit
    assert 60.0 > 300 * np.pi**2 * P.EI / (4 * P.length**2)
    t, x, _ = _released(0.002, -0.2, 500, tension=20.0)
    f, zeta = _fit(t, x)
    assert f == pytest.approx(f0, rel=0.005)  # measured +0.07 %
    assert abs(zeta) < 1e-3


def test_principal_root_formula_matches_the_notes():
    # notes §3 C5': alpha = -0.2, f1 = 3.542 Hz, dt = 0.03 gives -7.96 % and zeta 2.23 %
    fn, zn = _principal_root(3.542, 0.03, -0.2)
    assert (fn - 3.542) / 3.542 == pytest.approx(-0.0796, abs=5e-4)
    assert zn == pytest.approx(0.0223, abs=5e-4)


@pytest.mark.parametrize("alpha", [-0.3, 0.0])
def test_bdf_alpha_dispersion_at_sample_period(small_dt_fit, alpha):
    (f_ref, _), _ = small_dt_fit
    t, x, _ = _released(0.03, alpha, 200)
    f, zeta = _fit(t[5:], x[5:])  # skip the quickly damped higher modes
    fn, zn = _principal_root(f_ref, 0.03, alpha)
    assert (fn - f_ref) / f_ref < -0.02  # the shift is real (3.4 % at alpha -0.3, 5.5 % at 0) ...
    assert (f - f_ref) / f_ref == pytest.approx((fn - f_ref) / f_ref, abs=0.005)  # ... and predicted
    assert zeta == pytest.approx(zn, abs=0.005)
    assert zn > 0.004


def test_constant_input_settles_onto_equilibrium():
    arm = ContinuumArm()  # recommended arm: gravity, Kelvin-Voigt damping, drag
    ua, ub = np.array([0.02, -0.01, 0.0]), np.array([-0.005, 0.02, 0.01])
    ramp = np.linspace(0, 1, 11)[:, None]
    U = np.vstack([ua + ramp * (ub - ua), np.tile(ub, (400, 1))])  # 0.3 s ramp, 12 s hold
    res = arm.simulate(U)
    assert res.ok and res.converged.all() and np.all(res.residual <= arm.params.tol)
    eq = arm.equilibrium(ub)
    lay = arm.state_layout()
    L = arm.params.length
    np.testing.assert_allclose(lay.positions(res.x[-1]), lay.positions(eq.x), atol=1e-6 * L)
    np.testing.assert_allclose(res.info["tension"][-1], eq.info["tension"], rtol=1e-5, atol=1e-6)
    assert np.abs(res.x[-1, lay.field_index("q")]).max() < 1e-5  # at rest
    # the motion was real: the tip travelled far from both equilibria on the way
    assert np.abs(lay.tip_position(res.x) - lay.tip_position(eq.x)).max() > 0.05
    # R orthonormal at every sample and point
    Rs = lay.rotations(res.x)
    defect = np.abs(np.einsum("...ji,...jl->...il", Rs, Rs) - np.eye(3)).max()
    assert defect < 1e-12
    # tendon length constraints l + beta = (L - u)(1 + c tau) at every sample; sample k + 1 is
    # the implicit step under u[k] (held from t_k to t_{k+1})
    c = arm.params.tendon_compliance
    u_acting = np.vstack([U[:1], U[:-1]])
    lhs = res.info["tendon_length"] + res.info["slack"]
    rhs = (L - u_acting) * (1 + c * res.info["tension"])
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-3 * arm.params.tol)  # residual is in mm
    # complementarity at every sample: tension * slack = 0 (to the smoothing, model.py), and
    # each tendon taut (tau > 1 mN, no slack) or slack (beta > 1 um, no tension), never neither
    tau, slack = res.info["tension"], res.info["slack"]
    assert np.all(tau * slack < 1e-10)  # N m
    taut, loose = tau > 1e-3, slack > 1e-6
    assert np.all(taut ^ loose)
    assert np.all(slack[taut] < 1e-10) and np.all(tau[loose] < 1e-6)
    # here every tendon stays taut (the others' pull shortens the backbone more than the 10 mm
    # and 5 mm pushes pay out); test_a_pushed_tendon_goes_slack_and_taut_again has the switch
    assert taut.all()


def _check_complementarity(res, U, arm):
    """Every sample: length constraint, tension * slack = 0 and taut xor slack; returns taut (T, 3)."""
    L, c = arm.params.length, arm.params.tendon_compliance
    u_acting = np.vstack([U[:1], U[:-1]])
    np.testing.assert_allclose(res.info["tendon_length"] + res.info["slack"],
                               (L - u_acting) * (1 + c * res.info["tension"]), rtol=0, atol=1e-3 * arm.params.tol)
    tau, slack = res.info["tension"], res.info["slack"]
    assert np.all(tau * slack < 1e-10)  # N m
    taut, loose = tau > 1e-3, slack > 1e-6
    assert np.all(taut ^ loose)
    assert np.all(slack[taut] < 1e-10) and np.all(tau[loose] < 1e-6)
    return taut


def test_a_pushed_tendon_goes_slack_and_taut_again():
    """Tendons 2 and 3 pushed out by 25 mm while tendon 1 pulls: they go slack in motion (the
    backbone bends toward tendon 1, so their paths shorten), carry no tension while slack, and
    take load again once pulled back; the tensions at the slack rest match the equilibrium."""
    arm = ContinuumArm()
    taut_u, slack_u = np.array([0.025, 0.0, 0.0]), np.array([0.025, -0.025, -0.025])
    ramp = np.linspace(0, 1, 6)[:, None]
    U = np.vstack([taut_u + ramp * (slack_u - taut_u), np.tile(slack_u, (60, 1)),
                   slack_u + ramp * (taut_u - slack_u), np.tile(taut_u, (20, 1))])
    res = arm.simulate(U)
    assert res.ok
    taut = _check_complementarity(res, U, arm)
    assert taut[0].all() and taut[-1].all()
    assert taut[:, 0].all()  # the pulling tendon never lets go
    gone = ~taut[:, 1:].any(axis=1)  # samples with tendons 2 and 3 both slack
    assert gone[6:66].sum() > 30 and not gone[-20:].any()
    np.testing.assert_array_equal(taut[:, 1], taut[:, 2])  # symmetric commands, symmetric state
    eq = arm.equilibrium(slack_u)
    np.testing.assert_allclose(res.info["tension"][65], eq.info["tension"], rtol=0.05, atol=1e-6)


def test_first_sample_is_the_equilibrium_and_rest_is_a_fixed_point():
    arm = ContinuumArm()
    u = np.array([0.01, 0.0, -0.01])
    res = arm.simulate(np.tile(u, (5, 1)))
    eq = arm.equilibrium(u)
    np.testing.assert_allclose(res.x[0], eq.x, atol=1e-12)
    np.testing.assert_allclose(res.x[1:], np.tile(eq.x, (4, 1)), atol=1e-9)
    assert (res.info["iterations"][1:] == 0).all()  # the rest state solves the step exactly


def test_failed_step_is_flagged_and_nan_afterwards():
    arm = ContinuumArm(ContinuumArmParams(input_mode="tension"))
    U = np.zeros((6, 3))
    U[2, 0] = 1e4  # curvature 1.5e4 /m: no shooting solution reachable
    res = arm.simulate(U)
    assert res.converged.tolist() == [True, True, True, False, False, False]
    assert res.info["failed_at"] == 3
    assert np.isfinite(res.x[:3]).all() and np.isnan(res.x[3:]).all()
    assert not res.ok and not (res.residual[3] <= arm.params.tol)


@pytest.mark.parametrize("T", [12, pytest.param(40, marks=pytest.mark.slow)])
def test_substeps_equal_a_finer_sample_period(T):
    # n_substeps = 2 at dt = 0.03 is the same recursion as dt = 0.015 with each input held twice
    t = np.arange(T) * 0.03
    U = 0.015 * np.stack([np.sin(2 * np.pi * t), np.sin(2 * np.pi * 0.7 * t + 1), np.sin(2 * np.pi * 1.3 * t + 2)], 1)
    coarse = ContinuumArm(ContinuumArmParams(n_substeps=2)).simulate(U)
    fine = ContinuumArm(ContinuumArmParams(dt=0.015)).simulate(np.repeat(U, 2, axis=0))
    assert coarse.ok and fine.ok
    np.testing.assert_allclose(coarse.x, fine.x[::2], rtol=1e-9, atol=1e-9)


def test_velocity_outputs_are_the_body_frame_rates_of_the_pose():
    # q and omega are integrated in arc length from compatibility equations, p and R from the
    # strains: they must agree with the BDF-alpha time rates of the sampled p and R,
    # p_t = R q and R^T R_t = hat(omega), up to the O(dt^2) time-discretisation mismatch.
    dt, alpha = 0.002, -0.2
    P = ContinuumArmParams(dt=dt, alpha=alpha, **FREE)
    load = 0.5 * P.EI / P.length**2
    loaded = ContinuumArm(ContinuumArmParams(dt=dt, alpha=alpha, tip_force=(load, 0, 0.5 * load), **FREE))
    arm = ContinuumArm(P)
    res = arm.simulate(np.zeros((150, 3)), x0=loaded.equilibrium([0.0, 0.0, 0.0], keep_state=True))
    assert res.ok
    lay = arm.state_layout()
    p, R, q, w = lay.positions(res.x), lay.rotations(res.x), lay.get(res.x, "q"), lay.get(res.x, "omega")
    c0 = (1.5 + alpha) / (dt * (1 + alpha))
    c1, c2, d1 = -2 / dt, (0.5 + alpha) / (dt * (1 + alpha)), alpha / (1 + alpha)
    pt, Rt = np.zeros_like(p), np.zeros_like(R)
    for i in range(1, len(p)):
        j = max(i - 2, 0)  # the rest state before t = 0 repeats x[0]
        pt[i] = c0 * p[i] + c1 * p[i - 1] + c2 * p[j] + d1 * pt[i - 1]
        Rt[i] = c0 * R[i] + c1 * R[i - 1] + c2 * R[j] + d1 * Rt[i - 1]
    Rq = np.einsum("kpij,kpj->kpi", R, q)
    assert np.abs(Rq).max() > 0.05  # a real motion (m/s)
    assert np.abs(pt - Rq)[:, 1:].max() < 1e-3 * np.abs(Rq).max()  # measured 2.5e-4
    W = np.einsum("kpji,kpjl->kpil", R, Rt)
    w_fd = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
    assert np.abs(w_fd - w)[:, 1:].max() < 2e-4 * np.abs(w).max()  # measured 2.3e-5
    np.testing.assert_array_equal(q[:, 0], 0.0)  # clamped base
    np.testing.assert_array_equal(w[:, 0], 0.0)
