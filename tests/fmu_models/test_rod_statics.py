"""Static known answers of the continuum arm (rod notes §2.4, §3 C1-C4, §7).

Every oracle here is computed independently of the model code: closed-form arcs, the tendon
length algebra solved with numpy, the elastica by quadrature of its first integral, and
Euler-Bernoulli sag with the shear term.
"""

import numpy as np
import pytest
from scipy.integrate import quad, simpson
from scipy.optimize import brentq

from fmu_models import ContinuumArm, ContinuumArmParams

NO_G = dict(gravity=(0.0, 0.0, 0.0))


def _rot(nodes):
    """Rotation matrices (n, 3, 3) from the column-major R entries of the node states."""
    return nodes[:, 3:12].reshape(-1, 3, 3).transpose(0, 2, 1)


def _orth_defect(nodes):
    R = _rot(nodes)
    return np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)).max()


@pytest.fixture(scope="module")
def disp_arm():
    return ContinuumArm(ContinuumArmParams(**NO_G))


@pytest.fixture(scope="module")
def tension_arm():
    return ContinuumArm(ContinuumArmParams(input_mode="tension", drag=(0, 0, 0), **NO_G))


#: A tendon is taut above this tension (N) and slack above this slack (m); the smooth split of the
#: model (tau * beta = eps^2 / 4, model.py) leaves at most ~1e-7 N or ~1e-10 m on the other side.
TAUT_N, SLACK_M = 1e-3, 1e-6


def _base_moment_error(arm, eq):
    """|m(0) + tendon moments at the base - moment of the weight about the base| (N m) and the
    size of the largest of those three terms, of a converged equilibrium (no tip load)."""
    P = arm.params
    nodes = eq.info["nodes"]
    s = np.linspace(0, P.length, P.n_nodes)
    weight_moment = simpson(np.cross(nodes[:, 0:3], P.density * P.area * np.array(P.gravity)), x=s, axis=0)
    v, u = nodes[0, 12:15], nodes[0, 15:18]
    r = P.tendon_positions()
    tendons = sum(t * np.cross(r[i], (v + np.cross(u, r[i])) / np.linalg.norm(v + np.cross(u, r[i])))
                  for i, t in enumerate(eq.info["tension"]))
    m0 = eq.x[15:18]
    scale = max(np.linalg.norm(weight_moment), np.linalg.norm(tendons), np.linalg.norm(m0))
    return np.linalg.norm(m0 + tendons - weight_moment), scale


def _check_tendons(arm, eq, u):
    """Complementarity of tension and slack at a displacement-mode equilibrium under commands
    ``u``, and the tensions' consistency with the base force and moment balance; returns which
    tendons are taut.

    * tension * slack = 0 (to the smoothing) for every tendon, and every tendon is either taut
      (tension > TAUT_N, slack ~ 0) or slack (slack > SLACK_M, tension ~ 0), never both nor neither;
    * a pulled tendon (u_i > 0) is taut (a pushed one may be either: the others' pull shortens
      the backbone under it too; callers state which they expect);
    * the tensions balance the base: n(0) + sum tau_i t_i = weight (composite force) and
      m(0) + sum tau_i r_i x t_i = int p x w ds (composite moment about the base), so a wrong
      split of the load among the tendons fails here.
    """
    tau, slack = eq.info["tension"], eq.info["slack"]
    assert np.all(tau * slack < 1e-10), (tau, slack)  # N m
    taut, loose = tau > TAUT_N, slack > SLACK_M
    assert np.all(taut ^ loose), (u, tau, slack)
    assert np.all(slack[taut] < 1e-10) and np.all(tau[loose] < 1e-6), (u, tau, slack)
    u = np.asarray(u)
    assert np.all(taut[u > 0]), (u, tau, slack)
    if np.any(arm.params.gravity):
        assert _balance_error(arm, eq) < 2e-6  # relative to the weight
    err, scale = _base_moment_error(arm, eq)
    assert err < 1e-6 * scale, (u, err, scale)
    return taut


# ----------------------------------------------------------------------------- C1
def test_tension_input_constant_curvature_and_tip(tension_arm):
    P = tension_arm.params
    tau = 2.0
    eq = tension_arm.equilibrium([tau, 0.0, 0.0], keep_state=True)
    assert eq.converged and eq.residual <= P.tol
    kappa = tau * P.tendon_offset / P.EI  # bends toward tendon 1 at +x: u = kappa e2
    assert kappa == pytest.approx(2.94609, rel=1e-5)  # the notes' number
    nodes = eq.info["nodes"]
    np.testing.assert_allclose(nodes[:, 16], kappa, rtol=1e-9)
    np.testing.assert_allclose(nodes[:, [15, 17]], 0.0, atol=1e-9 * kappa)
    v3 = 1.0 - tau / P.EA
    np.testing.assert_allclose(nodes[:, 14], v3, rtol=1e-12)
    L = P.length
    tip = np.array([v3 * (1 - np.cos(kappa * L)) / kappa, 0.0, v3 * np.sin(kappa * L) / kappa])
    layout = tension_arm.state_layout()
    np.testing.assert_allclose(layout.tip_position(eq.x), tip, atol=1e-6 * L)
    # every output point lies on the same arc
    s = np.asarray(layout.arc_length)
    arc = np.stack([v3 * (1 - np.cos(kappa * s)) / kappa, 0 * s, v3 * np.sin(kappa * s) / kappa], 1)
    np.testing.assert_allclose(layout.positions(eq.x), arc, atol=1e-6 * L)
    # tip rotation: angle kappa L about e2
    th = kappa * L
    Rt = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    np.testing.assert_allclose(layout.tip_rotation(eq.x), Rt, atol=1e-6)
    assert _orth_defect(nodes) < 1e-12


def test_euler_scheme_tip_error_within_the_first_order_bound():
    P = ContinuumArmParams(scheme="euler", n_nodes=51, input_mode="tension", **NO_G)
    eq = ContinuumArm(P).equilibrium([2.0, 0.0, 0.0])
    kappa, v3, L = 2.0 * P.tendon_offset / P.EI, 1 - 2.0 / P.EA, P.length
    tip = np.array([v3 * (1 - np.cos(kappa * L)) / kappa, 0.0, v3 * np.sin(kappa * L) / kappa])
    err = np.abs(eq.x[-24:-21] - tip).max()
    assert err < kappa * L * L / (2 * (P.n_nodes - 1))  # notes: theta L / (2 (N - 1))
    assert err > 1e-3 * L  # first order: visibly worse than RK4 (9e-8 L at 21 nodes)


# ----------------------------------------------------------------------------- C2
def test_displacement_one_tendon_with_slack(disp_arm):
    P = disp_arm.params
    L, EA, EI, rt, c = P.length, P.EA, P.EI, P.tendon_offset, P.tendon_compliance
    d = 0.025
    # L (1 - tau/EA - kappa rt) = (L - d)(1 + c tau), kappa = tau rt / EI: linear in tau
    tau1 = brentq(lambda t: L * (1 - t / EA - t * rt**2 / EI) - (L - d) * (1 + c * t), 0, 100, xtol=1e-15)
    assert tau1 == pytest.approx(2.71206, rel=1e-5)  # notes §3 C2
    # released tendons at 120 deg: path L (1 - tau/EA + kappa rt / 2), slack = l* - path
    slack = (L + d) - L * (1 - tau1 / EA + 0.5 * tau1 * rt**2 / EI)
    eq = disp_arm.equilibrium([d, -d, -d], keep_state=True)
    assert eq.converged
    np.testing.assert_allclose(eq.info["tension"][0], tau1, rtol=1e-8)
    np.testing.assert_allclose(eq.info["slack"][1:], slack, rtol=1e-8)
    assert eq.info["slack"][0] < 1e-9 and np.all(eq.info["tension"][1:] < 1e-8)
    _check_tendons(disp_arm, eq, [d, -d, -d])  # complementarity, taut/slack split, base balance
    theta = tau1 * rt / EI * L
    assert theta == pytest.approx(1.598, abs=1e-3)


@pytest.mark.parametrize("u", [(0.025, 0.0, 0.0), (0.020, 0.010, 0.0)])
def test_displacement_three_taut_tendons(disp_arm, u):
    P = disp_arm.params
    L, EA, EI, rt, c = P.length, P.EA, P.EI, P.tendon_offset, P.tendon_compliance
    th = np.asarray(P.tendon_angles)
    u = np.asarray(u)
    # l_j = L (1 - sum tau/EA - (rt^2/EI) sum_k tau_k cos(th_k - th_j)) = (L - u_j)(1 + c tau_j)
    A = L / EA + (L * rt**2 / EI) * np.cos(th[:, None] - th[None, :]) + np.diag(c * (L - u))
    tau = np.linalg.solve(A, u)
    assert np.all(tau > 0)
    eq = disp_arm.equilibrium(u, keep_state=True)
    assert eq.converged
    np.testing.assert_allclose(eq.info["tension"], tau, rtol=1e-9)
    if u[1] == 0:
        np.testing.assert_allclose(tau, [21.793, 19.922, 19.922], atol=1e-3)  # notes §7.2
    # tendon lengths: independent Simpson quadrature of |v + u x r_i| over the grid nodes
    nodes = eq.info["nodes"]
    s = np.linspace(0, L, P.n_nodes)
    r = P.tendon_positions()
    for i in range(3):
        w = nodes[:, 12:15] + np.cross(nodes[:, 15:18], r[i])
        li = simpson(np.linalg.norm(w, axis=1), x=s)
        assert li == pytest.approx(eq.info["tendon_length"][i], rel=1e-10)
        assert li + eq.info["slack"][i] == pytest.approx((L - u[i]) * (1 + c * eq.info["tension"][i]), rel=1e-10)


def test_cyclic_inputs_rotate_the_solution_by_120_degrees(disp_arm):
    u = np.array([0.018, 0.004, -0.011])
    a = disp_arm.equilibrium(u)
    b = disp_arm.equilibrium(np.roll(u, 1))  # tendon 1's command now on tendon 2 (at +120 deg)
    assert a.converged and b.converged
    lay = disp_arm.state_layout()
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(lay.positions(b.x), lay.positions(a.x) @ Rz.T, atol=1e-9)
    np.testing.assert_allclose(np.roll(a.info["tension"], 1), b.info["tension"], rtol=1e-8, atol=1e-9)


def test_zero_input_without_gravity_is_straight(tension_arm):
    eq = tension_arm.equilibrium([0.0, 0.0, 0.0])
    lay = tension_arm.state_layout()
    s = np.asarray(lay.arc_length)
    np.testing.assert_allclose(lay.positions(eq.x), np.stack([0 * s, 0 * s, s], 1), atol=1e-14)


# ----------------------------------------------------------------------------- C3
def _elastica(alpha):
    """Inextensible cantilever, tip load P normal to the unloaded axis, alpha = P L^2 / EI.

    First integral EI theta'^2 / 2 = P (sin theta0 - sin theta) gives
    sqrt(2 alpha) = int_0^theta0 dtheta / sqrt(sin theta0 - sin theta); then
    x/L = sqrt(2 sin theta0 / alpha) (axial) and delta/L = int sin / sqrt(...) / sqrt(2 alpha).
    """

    def integral(th0, num):
        # theta = theta0 - t^2 removes the inverse-square-root singularity at the tip
        def f(t):
            if t < 1e-5:  # limit t -> 0 of the integrand (error O(t^2) on a 1e-5 interval)
                return 2 * num(th0) / np.sqrt(np.cos(th0))
            th = th0 - t * t
            return 2 * t * num(th) / np.sqrt(np.sin(th0) - np.sin(th))

        return quad(f, 0, np.sqrt(th0), epsabs=1e-12, epsrel=1e-10, limit=200)[0]

    th0 = brentq(lambda t: integral(t, lambda th: 1.0) - np.sqrt(2 * alpha), 1e-6, np.pi / 2 - 1e-3, xtol=1e-15)
    axial = np.sqrt(2 * np.sin(th0) / alpha)
    defl = integral(th0, np.sin) / np.sqrt(2 * alpha)
    return defl, axial


# bracketing the tip angle probes near pi/2, where quad reports (harmless) roundoff
pytestmark_quad = pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")


@pytestmark_quad
def test_elastica_oracle_matches_the_notes():
    for alpha, d, x in [(1, 0.301721, 0.943567), (2, 0.493457, 0.839358), (5, 0.713792, 0.612372)]:
        defl, axial = _elastica(alpha)
        assert defl == pytest.approx(d, abs=2e-6) and axial == pytest.approx(x, abs=2e-6)


@pytestmark_quad
@pytest.mark.parametrize("alpha", [1.0, 2.0, 5.0])
def test_large_deflection_elastica(alpha):
    base = ContinuumArmParams(input_mode="tension", **NO_G)
    P = ContinuumArmParams(input_mode="tension", tip_force=(alpha * base.EI / base.length**2, 0, 0), **NO_G)
    arm = ContinuumArm(P)
    eq = arm.equilibrium([0.0, 0.0, 0.0])
    assert eq.converged, eq.info
    defl, axial = _elastica(alpha)
    tip = arm.state_layout().tip_position(eq.x)
    L = P.length
    # shear and extension (P/GA ~ 1e-5) are in the Cosserat model, not in the elastica
    assert abs(tip[0] - defl * L) < 2e-5 * L
    assert abs(tip[2] - axial * L) < 2e-5 * L
    assert abs(tip[1]) < 1e-12


def test_small_tip_load_limit():
    base = ContinuumArmParams(input_mode="tension", **NO_G)
    P_load = 1e-3 * base.EI / base.length**2
    arm = ContinuumArm(ContinuumArmParams(input_mode="tension", tip_force=(0, P_load, 0), **NO_G))
    eq = arm.equilibrium([0.0, 0.0, 0.0])
    L = base.length
    # Euler-Bernoulli plus the (unit-factor) shear term of the Cosserat model: P L^3/3EI + P L/GA
    delta = P_load * L**3 / (3 * base.EI) + P_load * L / (base.G * base.area)
    tip = arm.state_layout().tip_position(eq.x)
    assert tip[1] == pytest.approx(delta, rel=1e-5)
    assert tip[1] == pytest.approx(P_load * L**3 / (3 * base.EI), rel=1e-4)


# ----------------------------------------------------------------------------- C4
def test_gravity_sag_and_base_reaction():
    base = ContinuumArmParams(input_mode="tension")
    L, EI = base.length, base.EI
    w_per_g = base.density * base.area
    g = 0.006 * EI / (w_per_g * L**3)  # gravity number w L^3 / EI = 0.006
    P = ContinuumArmParams(input_mode="tension", gravity=(-g, 0, 0))
    arm = ContinuumArm(P)
    eq = arm.equilibrium([0.0, 0.0, 0.0])
    assert eq.converged
    w = w_per_g * g
    sag = w * L**4 / (8 * EI) + w * L**2 / (2 * P.G * P.area)  # + shear term
    lay = arm.state_layout()
    tip = lay.tip_position(eq.x)
    assert -tip[0] == pytest.approx(sag, rel=1e-4)
    # tip slope w L^3 / 6 EI
    slope = -lay.tip_rotation(eq.x)[0, 2]
    assert slope == pytest.approx(w * L**3 / (6 * EI), rel=1e-3)
    # base: the clamp carries the whole weight; n(0) is the force of the distal part on it.
    # Force balance holds to the solver's residual bound (tol, in N) on the tip force.
    n0 = eq.x[12:15]
    np.testing.assert_allclose(n0, w_per_g * L * np.array(P.gravity), rtol=1e-9, atol=P.tol)


def test_base_reaction_with_realistic_gravity_and_taut_tendons():
    arm = ContinuumArm(ContinuumArmParams(input_mode="tension"))
    P = arm.params
    eq = arm.equilibrium([3.0, 1.0, 0.0], keep_state=True)
    assert eq.converged
    # composite base force: backbone n(0) plus the tendon pulls at the base plate
    nodes = eq.info["nodes"]
    v, u = nodes[0, 12:15], nodes[0, 15:18]
    r = P.tendon_positions()
    pull = sum(t * (v + np.cross(u, r[i])) / np.linalg.norm(v + np.cross(u, r[i])) for i, t in enumerate([3.0, 1.0, 0.0]))
    weight = P.density * P.area * P.length * np.array(P.gravity)
    # not a discrete invariant once tendons load the rod (N_b is rebuilt from the RK4-integrated
    # strains): measured 9e-7 of the weight at 21 nodes, so 1e-6 (order ds^4)
    np.testing.assert_allclose(eq.x[12:15] + pull, weight, rtol=0, atol=2e-6 * np.linalg.norm(weight))


# ----------------------------------------------------------------------------- solver behaviour
def test_default_arm_equilibria_converge_from_the_closed_form_seed():
    arm = ContinuumArm()
    taut = {}
    for u in [(0.025, -0.025, -0.025), (0.025, 0, 0), (0.025, 0.025, 0.025), (-0.025, -0.025, -0.025), (0.01, 0, -0.01), (0, 0, 0)]:
        eq = arm.equilibrium(u, keep_state=True)
        assert eq.converged and eq.residual <= arm.params.tol and np.isfinite(eq.x).all(), u
        taut[u] = _check_tendons(arm, eq, u).tolist()
        assert _orth_defect(eq.info["nodes"]) < 1e-12
        again = arm.equilibrium(u, seed=eq)
        assert again.info["iterations"] == 0
        np.testing.assert_allclose(again.x, eq.x, atol=1e-12)


    # which tendons carry load is physics, not construction: a zero command is taut when the
    # others' pull (or gravity's sag toward -x, tendon 1's side) shortens the backbone under it
    assert taut == {(0.025, -0.025, -0.025): [True, False, False], (0.025, 0, 0): [True, True, True],
                    (0.025, 0.025, 0.025): [True, True, True], (-0.025, -0.025, -0.025): [False, False, False],
                    (0.01, 0, -0.01): [True, True, False], (0, 0, 0): [True, False, False]}


def test_non_converged_equilibrium_is_flagged_nan():
    arm = ContinuumArm(ContinuumArmParams(max_iter=1))
    eq = arm.equilibrium([0.025, 0.0, -0.02])
    assert not eq.converged
    assert np.isnan(eq.x).all() and np.isnan(eq.info["tension"]).all()
    assert eq.residual > arm.params.tol


def _balance_error(arm, eq):
    """|n(0) + tendon pulls at the base - weight| of a converged equilibrium (N)."""
    P = arm.params
    nodes = eq.info["nodes"]
    v, u = nodes[0, 12:15], nodes[0, 15:18]
    r = P.tendon_positions()
    pull = sum(t * (v + np.cross(u, r[i])) / np.linalg.norm(v + np.cross(u, r[i])) for i, t in enumerate(eq.info["tension"]))
    weight = P.density * P.area * P.length * np.array(P.gravity)
    return np.linalg.norm(eq.x[12:15] + pull - weight) / np.linalg.norm(weight)


def test_heavy_gravity_needs_and_gets_load_continuation():
    # gravity number about 11 (8x the default): Newton from the no-gravity seed fails for a
    # pulled tendon, the staged ramp of the loads succeeds, and the answer balances the weight
    # up to the O(ds^4) discretisation error (which shrinks 16x per halving of ds)
    errs = []
    for n in (21, 41):
        arm = ContinuumArm(ContinuumArmParams(gravity=(-80.0, 0.0, 0.0), n_nodes=n))
        eq = arm.equilibrium([0.025, 0.0, 0.0], keep_state=True)
        assert eq.converged and (eq.info["stages"] == 4 or n == 41)  # 41 nodes: direct solve works
        assert arm.equilibrium([0.025, 0.0, 0.0], seed=eq).info["iterations"] == 0
        errs.append(_balance_error(arm, eq))
    assert errs[0] < 3e-5  # measured 1.0e-5 of the weight at 21 nodes
    assert errs[1] < errs[0] / 8  # measured 16x
