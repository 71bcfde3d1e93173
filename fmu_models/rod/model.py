"""CasADi expressions of the tendon-driven Cosserat rod (Till, Aloi & Rucker 2019 with
Rucker & Webster 2011 tendon loads), written once and used for statics, dynamics and C code.

Frames and fields
-----------------
World = base frame, origin at the clamped base, e3 along the unbent backbone. Per arc-length
grid node the integrated state ``y`` (27 numbers) is::

    p (3, world, m) | R (9, column-major: columns = body axes in world) |
    v (3, body shear/extension strain, v* = e3) | u (3, body curvature/torsion, 1/m) |
    q (3, body linear velocity, m/s) | omega (3, body angular velocity, rad/s) |
    l (3, integrated tendon path lengths from the base plate, m)

The 24-variable output point is ``[p, R, n, m, q, omega]`` with n = R n_b and m = R m_b the
*backbone* internal force and moment in world components (n_b = K_se (v - e3) + B_se v_t,
m_b = K_bt u + B_bt u_t); the tendon tension is not included in n, m.

Tendon loads
------------
With the tendons massless and frictionless (constant tension along each tendon), the
composite cross-section (backbone + tendons) carries N_b = n_b + sum_i tau_i t_i and
M_b = m_b + sum_i tau_i r_i x t_i (body frame), t_i = w_i / |w_i| the unit tendon tangent,
w_i = v + u x r_i. The composite obeys the plain rod balance laws, and differentiating
(N_b, M_b) in s gives exactly Rucker & Webster's 6x6 system
``J [v_s; u_s] = rhs`` with J = d(N_b, M_b)/d(v, u) (the K + A, G, G^T, K + H blocks of the notes
plus c0 B from the damping), built here by symbolic differentiation. The tip boundary
condition is then simply N_b(L) = R^T F_tip, M_b(L) = R^T M_tip.

Time discretisation (BDF-alpha)
-------------------------------
y_t = c0 y + y_h for v, u, q, omega; the history is kept at every arc-length evaluation point
(each RK4 stage, see :class:`RodModel`) in ``z = [v, u, q, omega, v_s, u_s]`` (18 numbers; v_s,
u_s for the s-derivative of the damping terms).
Statics is the same ODE with c0 = 0, zero history and q = omega = 0.

Shooting
--------
Newton-chord iterations with a forward-difference Jacobian (relative increment 1e-7, as
Till) that is reused across iterations and time steps while it contracts well, and a line
search when fresh; written as nested conditional CasADi Functions so the generated C stops
once converged (see :meth:`RodModel._newton`).

Unknowns G = [n_b(0) (N), u(0) (1/m), gamma (3)] (gamma only in displacement mode). Tendon
tension and slack from one unknown each: tau = pos(gamma) N, beta = pos(-gamma) mm with
pos(x) = (x + sqrt(x^2 + eps^2)) / 2 (eps = ``slack_smoothing``). That is Till's linear split
(unit slope on either side, which plain Newton needs; the squared split has zero slope at
the switch and stalls) rounded off over |gamma| < eps so the residual is C-infinity:
tau >= 0 and beta >= 0 hold exactly, tau * beta = eps^2/4 (2.5e-9 N mm at the default).
Residual (scaled): tip force (N), tip moment / L (N), tendon length error (mm)::

    l_q + l_i(L) + beta_i - (L + l_q - u_i) (1 + c tau_i) = 0

(l_i(L) is the path length inside the arm, l_q the free length behind the base plate).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .params import PARAM_NAMES, ContinuumArmParams

__all__ = ["RodModel", "bdf_coefficients", "N_Y", "N_Z"]

N_Y = 27  # integrated state per grid point
N_Z = 18  # BDF-alpha history variables per evaluation point
N_P = len(PARAM_NAMES)
_IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
MM = 1e3  # unit of the tendon length residual and of the slack unknowns: mm
FD_STEP = 1e-7  # relative forward-difference increment of the shooting Jacobian
CHORD_RATIO = 0.5  # a chord step is kept if it at least halves |r|_2, else J is refreshed
# Adaptive continuation of the rescue step (:meth:`RodModel._build_adaptive`): first increment,
# largest increment, smallest increment before giving up, and the number of attempts.
RESCUE_DLAM0 = 1.0 / 16
RESCUE_DLAM_MAX = 0.25
RESCUE_DLAM_MIN = 2.0**-20
RESCUE_ATTEMPTS = 1024

# Layout of the derived-constant vector handed to the pointwise Functions (computed once per
# shooting from the parameter vector so sin/cos and section properties are not re-evaluated
# at every arc-length stage).
_DC = {"Kse": 3, "Kbt": 3, "Bse": 3, "Bbt": 3, "Cd": 3, "rhoA": 1, "rhoJ": 3, "g": 3, "rxy": 6, "tau": 3, "c0": 1, "h": 1}
_DC_OFF = {}
_o = 0
for _k, _s in _DC.items():
    _DC_OFF[_k] = (_o, _o + _s)
    _o += _s
N_DC = _o


def _dc(dc, name):
    a, b = _DC_OFF[name]
    return dc[a] if b - a == 1 else dc[a:b]


def _pget(p, name, size=1):
    i = _IDX[name]
    return p[i] if size == 1 else p[i : i + size]


def bdf_coefficients(h, alpha):
    """(c0, c1, c2, d1) of BDF-alpha with step h: y_t(t_i) = c0 y_i + c1 y_{i-1} + c2 y_{i-2}
    + d1 y_t(t_{i-1}). Works on numbers and CasADi expressions.

    Parameters
    ----------
    h : float or casadi expression
        Time step (s): the sub-step ``dt / n_substeps`` of the rod.
    alpha : float or casadi expression
        BDF-alpha parameter in [-0.5, 0] (dimensionless): 0 is BDF2, -0.5 the trapezoidal rule.

    Returns
    -------
    c0, c1, c2 : same type as h
        Coefficients of y_i, y_{i-1}, y_{i-2} (1/s); ``c0 + c1 + c2 = 0``.
    d1 : same type as alpha
        Coefficient of the previous rate y_t(t_{i-1}) (dimensionless).
    """
    c0 = (1.5 + alpha) / (h * (1 + alpha))
    c1 = -2 / h
    c2 = (0.5 + alpha) / (h * (1 + alpha))
    d1 = alpha / (1 + alpha)
    return c0, c1, c2, d1


def _hat(a):
    return ca.vertcat(ca.horzcat(0, -a[2], a[1]), ca.horzcat(a[2], 0, -a[0]), ca.horzcat(-a[1], a[0], 0))


def _ldl_solve(J, b):
    """x = J^{-1} b for a symmetric positive definite 6x6 SX matrix (LDL^T, lower triangle)."""
    n = J.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        s = J[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k] * d[k]
        d[j] = s
        for i in range(j + 1, n):
            s = J[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = s / d[j]
    z = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * z[k]
        z[i] = s
    x = [None] * n
    for i in reversed(range(n)):
        s = z[i] / d[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s
    return ca.vertcat(*x)


class RodModel:
    """Builds the CasADi Functions of one structural configuration.

    Parameters
    ----------
    params : ContinuumArmParams
        Only its structural entries (input mode, grid, scheme, sub-steps, smoothing and solver
        settings) are baked into the Functions; every physical value enters through the flat
        parameter vector ``p`` (31,).

    History layout
    --------------
    The BDF-alpha history is stored at every point where the arc-length integrator evaluates
    the right-hand side: the 4 RK4 stages of each of the n - 1 intervals (1 stage for Euler)
    plus the tip, 18 numbers each, ``H = [vec(H_int) (18 n_stage x (n - 1), column-major), z_tip]``.
    Storing the stage values (instead of interpolating node values to the midpoints) makes a
    rod at rest an exact fixed point of the time stepper: a long constant input settles onto
    the static solution of the same grid, not onto an O(ds^2)-shifted one.

    Functions (code-generatable; n = n_nodes, n_g = 9 or 6 shooting unknowns, n_h = len(H))
    -------------------------------------------------------------------------------------
    static : (G0[n_g], u[3], p[31]) -> (G[n_g], x[144], res, aux[9], Y[27 x n], H[n_h], iters)
        Static Newton solve from the guess G0. ``aux`` = [tau (N), beta (m), l(L) (m)].
    step_full : (sim_state[n_s], u[3], p[31]) -> (sim_state_next, x[144], res, aux[9], Y, iters, jacobians)
        One sample period (n_substeps implicit BDF-alpha steps). ``res`` is the largest scaled
        residual inf-norm over the sub-steps (+inf if NaN), ``iters`` the solver levels used
        (chord or Newton steps and Jacobian refreshes), ``jacobians`` the fresh Jacobians.
    step : (sim_state, u, p) -> (sim_state_next, x[144], residual_norm), the plant contract.

    ``sim_state = [G (n_g), J (n_g^2, last shooting Jacobian, column-major; zeros = none),
    H_h (n_h, history y_h), H_prev (n_h, last solution z), H_h of the previous step (n_h),
    u of the previous step (3)]``; the last two define the previous step's equation, from
    which a failed step is solved again by continuation (:meth:`_build_retry`).
    """

    def __init__(self, params: ContinuumArmParams):
        self.params = params
        self.n = params.n_nodes
        self.tension_mode = params.input_mode == "tension"
        self.n_g = 6 if self.tension_mode else 9
        self.n_stage = 4 if params.scheme == "rk4" else 1
        self.n_h = N_Z * self.n_stage * (self.n - 1) + N_Z
        self.n_sim = self.n_g + self.n_g**2 + 3 * self.n_h + 3
        self.out_nodes = [k * (self.n - 1) // 5 for k in range(6)]
        self.eps = params.slack_smoothing
        self._rhs = {dyn: self._build_rhs(dyn) for dyn in (False, True)}
        self._sweep = {dyn: self._build_interval(dyn).mapaccum(f"rod_sweep_{'dyn' if dyn else 'sta'}", self.n - 1) for dyn in (False, True)}
        self._wrench = self._build_wrench()
        self._out_point = self._build_out_point()
        self.static = self._build_static()
        self.step_full = self._build_step()
        S, U, P = ca.MX.sym("sim_state", self.n_sim), ca.MX.sym("u", 3), ca.MX.sym("params", N_P)
        outs = self.step_full(S, U, P)
        self.step = ca.Function(
            "rod_step", [S, U, P], list(outs[:3]), ["sim_state", "u", "params"], ["sim_state_next", "x", "residual_norm"]
        )
        self.step_rescue = self._build_step(rescue=True)
        self.step_robust = self._build_robust()

    # ------------------------------------------------------------------ pointwise pieces
    def _tendon_split(self, gamma):
        """tau (N) >= 0 and beta (m) >= 0 from the unknowns gamma (3)."""
        root = ca.sqrt(gamma**2 + self.eps**2)
        return 0.5 * (gamma + root), 0.5 * (root - gamma) / MM

    @staticmethod
    def _derived(p, tau, c0, n):
        rho = _pget(p, "density")
        r = _pget(p, "radius")
        E, G = _pget(p, "youngs_modulus"), _pget(p, "shear_modulus")
        A, I = ca.pi * r**2, ca.pi * r**4 / 4
        rt, th = _pget(p, "tendon_offset"), _pget(p, "tendon_angle_1", 3)
        rxy = ca.vertcat(*[ca.vertcat(rt * ca.cos(th[i]), rt * ca.sin(th[i])) for i in range(3)])
        dc = ca.vertcat(
            ca.vertcat(G * A, G * A, E * A),
            ca.vertcat(E * I, E * I, 2 * G * I),
            _pget(p, "B_se_1", 3),
            _pget(p, "B_bt_1", 3),
            _pget(p, "drag_1", 3),
            rho * A,
            rho * ca.vertcat(I, I, 2 * I),
            _pget(p, "gravity_x", 3),
            rxy,
            tau,
            c0,
            _pget(p, "length") / (n - 1),
        )
        assert dc.shape[0] == N_DC
        return dc

    @staticmethod
    def _constitutive(v, u, vt, ut, dc):
        """Backbone (n_b, m_b), composite (N_b, M_b) body wrenches and tendon vectors w_i."""
        Kse, Kbt, Bse, Bbt = (_dc(dc, k) for k in ("Kse", "Kbt", "Bse", "Bbt"))
        tau, rxy = _dc(dc, "tau"), _dc(dc, "rxy")
        n_b = Kse * (v - ca.DM([0, 0, 1])) + Bse * vt
        m_b = Kbt * u + Bbt * ut
        Nb, Mb, ws = n_b, m_b, []
        for i in range(3):
            ri = ca.vertcat(rxy[2 * i], rxy[2 * i + 1], 0)
            w = v + ca.cross(u, ri)
            t = w / ca.norm_2(w)
            Nb = Nb + tau[i] * t
            Mb = Mb + tau[i] * ca.cross(ri, t)
            ws.append(w)
        return n_b, m_b, Nb, Mb, ws

    def _build_rhs(self, dynamic: bool):
        """(y, zh, dc) -> (y_s, z): the arc-length ODE at one point and its history variables
        z = [v, u, q, omega, v_s, u_s] (18)."""
        y, zh, dc = ca.SX.sym("y", N_Y), ca.SX.sym("zh", N_Z), ca.SX.sym("dc", N_DC)
        c0 = _dc(dc, "c0")
        R = ca.reshape(y[3:12], 3, 3)
        v, u, q, om = y[12:15], y[15:18], y[18:21], y[21:24]
        if dynamic:
            vh, uh, qh, omh, vsh, ush = (zh[3 * k : 3 * k + 3] for k in range(6))
            vt, ut, qt, omt = c0 * v + vh, c0 * u + uh, c0 * q + qh, c0 * om + omh
        else:
            vt = ut = ca.SX.zeros(3)
        n_b, m_b, Nb, Mb, ws = self._constitutive(v, u, vt, ut, dc)
        rhoA = _dc(dc, "rhoA")
        rhsF = -ca.cross(u, Nb) - rhoA * (R.T @ _dc(dc, "g"))
        rhsM = -ca.cross(u, Mb) - ca.cross(v, Nb)
        if dynamic:
            rhoJ = _dc(dc, "rhoJ")
            rhsF += rhoA * (ca.cross(om, q) + qt) + _dc(dc, "Cd") * q * ca.fabs(q) - _dc(dc, "Bse") * vsh
            rhsM += ca.cross(om, rhoJ * om) + rhoJ * omt - _dc(dc, "Bbt") * ush
        # d(N_b, M_b)/d(v, u) is symmetric positive definite (K + c0 B + sum of PSD tendon terms)
        Jac = ca.jacobian(ca.vertcat(Nb, Mb), ca.vertcat(v, u))
        vu_s = _ldl_solve(Jac, ca.vertcat(rhsF, rhsM))
        if dynamic:
            q_s = vt - ca.cross(u, q) + ca.cross(om, v)
            om_s = ut - ca.cross(u, om)
        else:
            q_s = om_s = ca.SX.zeros(3)
        l_s = ca.vertcat(*[ca.norm_2(wi) for wi in ws])
        ys = ca.vertcat(R @ v, ca.reshape(R @ _hat(u), 9, 1), vu_s, q_s, om_s, l_s)
        z = ca.vertcat(y[12:24], vu_s)
        return ca.Function("rod_rhs_dyn" if dynamic else "rod_rhs_sta", [y, zh, dc], [ys, z])

    @staticmethod
    def _reorthonormalize(y):
        """R <- R (3 I - R^T R) / 2: one Newton step toward the polar factor. RK4 does not keep R
        on SO(3) (defect ~1e-7 at ds = 2 cm, 90 deg bends); this squares the defect each node
        (~1e-14) without changing the order of accuracy."""
        R = ca.reshape(y[3:12], 3, 3)
        R = 0.5 * R @ (3 * ca.DM.eye(3) - R.T @ R)
        return ca.vertcat(y[0:3], ca.reshape(R, 9, 1), y[12:])

    def _build_interval(self, dynamic: bool):
        """(y, zh_stages, dc) -> (y_right, z_stages) over one arc-length interval."""
        rhs = self._rhs[dynamic]
        y, zh, dc = ca.SX.sym("y", N_Y), ca.SX.sym("zh", N_Z * self.n_stage), ca.SX.sym("dc", N_DC)
        h = _dc(dc, "h")
        if self.n_stage == 1:
            k1, z1 = rhs(y, zh, dc)
            name = "rod_interval_" + ("dyn" if dynamic else "sta")
            return ca.Function(name, [y, zh, dc], [self._reorthonormalize(y + h * k1), z1])
        k1, z1 = rhs(y, zh[0:18], dc)
        k2, z2 = rhs(y + 0.5 * h * k1, zh[18:36], dc)
        k3, z3 = rhs(y + 0.5 * h * k2, zh[36:54], dc)
        k4, z4 = rhs(y + h * k3, zh[54:72], dc)
        yn = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        yn = self._reorthonormalize(yn)
        return ca.Function("rod_interval_" + ("dyn" if dynamic else "sta"), [y, zh, dc], [yn, ca.vertcat(z1, z2, z3, z4)])

    def _build_wrench(self):
        """(y, zh, dc) -> (N_b, M_b) composite body wrench at one point."""
        y, zh, dc = ca.SX.sym("y", N_Y), ca.SX.sym("zh", N_Z), ca.SX.sym("dc", N_DC)
        c0 = _dc(dc, "c0")
        v, u = y[12:15], y[15:18]
        _, _, Nb, Mb, _ = self._constitutive(v, u, c0 * v + zh[0:3], c0 * u + zh[3:6], dc)
        return ca.Function("rod_wrench", [y, zh, dc], [Nb, Mb])

    def _build_out_point(self):
        """(y, zh, dc) -> the 24 output variables [p, R, n, m, q, omega] of one node."""
        y, zh, dc = ca.SX.sym("y", N_Y), ca.SX.sym("zh", N_Z), ca.SX.sym("dc", N_DC)
        c0 = _dc(dc, "c0")
        R = ca.reshape(y[3:12], 3, 3)
        v, u = y[12:15], y[15:18]
        n_b, m_b, _, _, _ = self._constitutive(v, u, c0 * v + zh[0:3], c0 * u + zh[3:6], dc)
        return ca.Function("rod_out_point", [y, zh, dc], [ca.vertcat(y[0:12], R @ n_b, R @ m_b, y[18:24])])

    # ------------------------------------------------------------------ shooting
    def _split_history(self, H):
        ns = N_Z * self.n_stage
        Hint = ca.reshape(H[: ns * (self.n - 1)], ns, self.n - 1)
        return Hint, H[ns * (self.n - 1) :]

    def _shoot(self, G, u_in, p, H, c0, dynamic: bool):
        """Integrate base to tip for the unknowns G.

        Returns (residual (n_g), Y (27 x n), Z (n_h, the new history variables), aux (9), dc).
        """
        if self.tension_mode:
            tau, beta = u_in, ca.MX.zeros(3)
        else:
            tau, beta = self._tendon_split(G[6:9])
        dc = self._derived(p, tau, c0, self.n)
        Hint, htip = self._split_history(H)
        Kse, Bse = _dc(dc, "Kse"), _dc(dc, "Bse")
        v0 = (G[0:3] + Kse * ca.DM([0, 0, 1]) - Bse * Hint[0:3, 0]) / (Kse + c0 * Bse)
        y0 = ca.vertcat(ca.MX.zeros(3), ca.DM(np.eye(3).reshape(-1, order="F")), v0, G[3:6], ca.MX.zeros(9))
        Ynext, Zint = self._sweep[dynamic](y0, Hint, dc)
        Y = ca.horzcat(y0, Ynext)
        yL = Y[:, -1]
        _, ztip = self._rhs[dynamic](yL, htip, dc)
        Nb, Mb = self._wrench(yL, htip, dc)
        R = ca.reshape(yL[3:12], 3, 3)
        L = _pget(p, "length")
        res = [Nb - R.T @ _pget(p, "tip_force_x", 3), (Mb - R.T @ _pget(p, "tip_moment_x", 3)) / L]
        lL = yL[24:27]
        if not self.tension_mode:
            lq = _pget(p, "tendon_base_length")
            res.append(MM * (lL + lq + beta - (L + lq - u_in) * (1 + _pget(p, "tendon_compliance") * tau)))
        return ca.vertcat(*res), Y, ca.vertcat(ca.vec(Zint), ztip), ca.vertcat(tau, beta, lL), dc

    def _outputs(self, Y, H, dc):
        Hint, htip = self._split_history(H)
        pts = []
        for k in self.out_nodes:
            zh = htip if k == self.n - 1 else Hint[0:N_Z, k]
            pts.append(self._out_point(Y[:, k], zh, dc))
        return ca.vertcat(*pts)

    @staticmethod
    def _safe_norm(r):
        """inf-norm of r, +inf if r holds a NaN (norm_inf alone would skip it)."""
        return ca.if_else(ca.norm_2(r) < 1e300, ca.norm_inf(r), ca.inf)

    @staticmethod
    def _safe_norm2(r):
        return ca.if_else(ca.norm_2(r) < 1e300, ca.norm_2(r), ca.inf)

    def _newton(self, name, resid):
        """Newton-chord solver as nested conditional Functions (plain C when generated: no
        loops, no callbacks; the C stops evaluating once converged).

        resid : Function (G, A) -> r (n_g). Returns a Function
        ``(G0, J0, A) -> (G, n_levels, J, n_jacobians)``.

        Each level first checks ``|r|_inf < tol``. Otherwise:

        * with a Jacobian J that is *stale* (from an earlier iterate, or ``J0`` from the
          previous time step) it tries the chord step ``G - J^{-1} r`` and keeps it if |r|_2
          at least halves; if not, it evaluates a fresh forward-difference Jacobian at G (relative
          increment 1e-7) and goes on;
        * with a *fresh* J it takes the Newton step with a backtracking line search on |r|_2
          (lengths 1, 1/2, ..., 2^-10, Armijo; NaN is no decrease; the last length is taken
          regardless, to leave local minima of |r|_2).

        A zero ``J0`` makes the first chord step NaN, i.e. forces a fresh Jacobian. Reusing J
        across iterations and time steps cuts the cost of a warm-started dynamic step from
        about 2 Jacobians (18 shooting sweeps) to a few sweeps when the motion is smooth.
        """
        ng, na = self.n_g, resid.size1_in(1)
        sym = lambda n, r=1, c=1: ca.MX.sym(n, r, c)  # noqa: E731
        G, A, r = sym("G", ng), sym("A", na), sym("r", ng)
        hcol = FD_STEP * (1 + ca.fabs(G))
        Rp = resid.map(ng)(ca.repmat(G, 1, ng) + ca.diag(hcol), A)
        jac = ca.Function(f"{name}_jac", [G, r, A], [(Rp - ca.repmat(r, 1, ng)) / ca.repmat(hcol.T, ng, 1)])
        Js, rs = ca.SX.sym("J", ng, ng), ca.SX.sym("r", ng)
        lin = ca.Function(f"{name}_lin", [Js, rs], [-ca.solve(Js, rs)])
        # line search chain
        ls = None
        for j in reversed(range(11)):
            G, d, nr, A = sym("G", ng), sym("d", ng), sym("nr"), sym("A", na)
            lam = 0.5**j
            Gt = G + lam * d
            rt = resid(Gt, A)
            if ls is None:
                ls = ca.Function(f"{name}_ls{j}", [G, d, nr, A], [Gt, rt])
                continue
            Gt_, rt_ = sym("Gt", ng), sym("rt", ng)
            accept = ca.Function(f"{name}_acc{j}", [Gt_, rt_, G, d, nr, A], [Gt_, rt_])
            reject = ca.Function(f"{name}_rej{j}", [Gt_, rt_, G, d, nr, A], list(ls(G, d, nr, A)))
            branch = ca.Function.if_else(f"{name}_lsbr{j}", accept, reject)
            ok = self._safe_norm2(rt) < (1 - 1e-4 * lam) * nr
            ls = ca.Function(f"{name}_ls{j}", [G, d, nr, A], list(branch(ok, Gt, rt, G, d, nr, A)))
        # levels, innermost first; signature (G, r, J, fresh, A) -> (G, level, J, n_jac)
        tol = self.params.tol
        K = self.params.max_iter
        level = None
        for k in reversed(range(K + 1)):
            G, r, J, fr, A = sym("G", ng), sym("r", ng), sym("J", ng, ng), sym("fresh"), sym("A", na)
            args = [G, r, J, A]
            if k == K:
                level = ca.Function(f"{name}_{k}", [G, r, J, fr, A], [G, ca.MX(k), J, ca.MX(0)])
                continue
            stop = ca.Function(f"{name}_stop{k}", args, [G, ca.MX(k), J, ca.MX(0)])
            # fresh Jacobian: damped Newton step
            G1, r1 = ls(G, lin(J, r), self._safe_norm2(r), A)
            newton = ca.Function(f"{name}_newton{k}", args, list(level(G1, r1, J, 0, A)))
            # stale Jacobian: chord step, or refresh
            Gt = G + lin(J, r)
            rt = resid(Gt, A)
            Gt_, rt_ = sym("Gt", ng), sym("rt", ng)
            keep = ca.Function(f"{name}_keep{k}", [Gt_, rt_, G, r, J, A], list(level(Gt_, rt_, J, 0, A)))
            Gk, itk, Jk, njk = level(G, r, jac(G, r, A), 1, A)
            refresh = ca.Function(f"{name}_refresh{k}", [Gt_, rt_, G, r, J, A], [Gk, itk, Jk, njk + 1])
            chord_br = ca.Function.if_else(f"{name}_chordbr{k}", keep, refresh)
            contracts = self._safe_norm2(rt) < CHORD_RATIO * self._safe_norm2(r)
            chord = ca.Function(f"{name}_chord{k}", args, list(chord_br(contracts, Gt, rt, G, r, J, A)))
            go = ca.Function.if_else(f"{name}_gobr{k}", newton, chord)
            go_f = ca.Function(f"{name}_go{k}", [G, r, J, fr, A], list(go(fr, G, r, J, A)))
            stop_f = ca.Function(f"{name}_stopf{k}", [G, r, J, fr, A], list(stop(G, r, J, A)))
            br = ca.Function.if_else(f"{name}_br{k}", stop_f, go_f)
            level = ca.Function(f"{name}_{k}", [G, r, J, fr, A], list(br(self._safe_norm(r) < tol, G, r, J, fr, A)))
        G, J, A = sym("G", ng), sym("J", ng, ng), sym("A", na)
        return ca.Function(name, [G, J, A], list(level(G, resid(G, A), J, 0, A)))

    def _build_static(self):
        n, ng = self.n, self.n_g
        G, U, P = ca.MX.sym("G", ng), ca.MX.sym("u", 3), ca.MX.sym("params", N_P)
        H = ca.MX.zeros(self.n_h)
        res, *_ = self._shoot(G, U, P, H, 0, False)
        A = ca.vertcat(U, P)
        resid = ca.Function("rod_static_residual", [G, A], [res])
        solver = self._newton("rod_static_newton", resid)
        G0 = ca.MX.sym("G0", ng)
        Gs, iters, _, _ = solver(G0, ca.MX.zeros(ng, ng), A)
        res, Y, Z, aux, dc = self._shoot(Gs, U, P, H, 0, False)
        x = self._outputs(Y, H, dc)
        return ca.Function(
            "rod_static",
            [G0, U, P],
            [Gs, x, self._safe_norm(res), aux, Y, Z, iters],
            ["G0", "u", "params"],
            ["G", "x", "residual_norm", "aux", "Y", "H", "iters"],
        )

    def _step_solver(self):
        if not hasattr(self, "_step_solver_cache"):
            ng, nh = self.n_g, self.n_h
            G, U, P, Hh, c0s = (ca.MX.sym("G", ng), ca.MX.sym("u", 3), ca.MX.sym("params", N_P), ca.MX.sym("Hh", nh),
                                ca.MX.sym("c0"))
            res, *_ = self._shoot(G, U, P, Hh, c0s, True)
            A = ca.vertcat(U, P, Hh, c0s)
            resid = ca.Function("rod_step_residual", [G, A], [res])
            self._step_solver_cache = (self._newton("rod_step_newton", resid), resid)
        return self._step_solver_cache

    def _build_step(self, rescue: bool = False):
        """``rod_step_full`` (each sub-step: Newton from the warm start, then the 16-stage
        continuation of :meth:`_build_retry`), or with ``rescue=True`` ``rod_step_rescue``, the
        same sample with every sub-step solved by the adaptive continuation of
        :meth:`_build_adaptive` (same outputs)."""
        ng, nh = self.n_g, self.n_h
        solver, resid = self._step_solver()
        retry = self._build_adaptive(solver) if rescue else self._build_retry(solver, resid)
        S, U, P = ca.MX.sym("sim_state", self.n_sim), ca.MX.sym("u", 3), ca.MX.sym("params", N_P)
        nj = ng * ng
        o = np.cumsum([0, ng, nj, nh, nh, nh, 3])
        Gk, Jk = S[o[0] : o[1]], ca.reshape(S[o[1] : o[2]], ng, ng)
        hh, zprev, hh_prev, u_prev = S[o[2] : o[3]], S[o[3] : o[4]], S[o[4] : o[5]], S[o[5] : o[6]]
        h = _pget(P, "dt") / self.params.n_substeps
        c0, c1, c2, d1 = bdf_coefficients(h, _pget(P, "alpha"))
        worst, total, njac = ca.MX(0), ca.MX(0), ca.MX(0)
        for _ in range(self.params.n_substeps):
            Gk, it, Jk, nji = retry(Gk, Jk, U, P, hh, hh_prev, u_prev, c0)
            res, Y, Z, aux, dc = self._shoot(Gk, U, P, hh, c0, True)
            x = self._outputs(Y, hh, dc)
            e = self._safe_norm(res)
            worst = ca.if_else(e > worst, e, worst)
            total, njac = total + it, njac + nji
            hh_prev, u_prev = hh, U
            hh, zprev = (c1 + c0 * d1) * Z + c2 * zprev + d1 * hh, Z
        S_next = ca.vertcat(Gk, ca.vec(Jk), hh, zprev, hh_prev, u_prev)
        return ca.Function(
            "rod_step_rescue" if rescue else "rod_step_full",
            [S, U, P],
            [S_next, x, worst, aux, Y, total, njac],
            ["sim_state", "u", "params"],
            ["sim_state_next", "x", "residual_norm", "aux", "Y", "iters", "jacobians"],
        )

    def _build_retry(self, solver, resid, n_stages: int = 16):
        """(G, J, u, p, hh, hh_prev, u_prev, c0) -> (G, levels, J, n_jac): the implicit step
        solved from the warm start G; if that fails (residual above tol or NaN), solved again
        by continuation from the previous step's equation (history hh_prev, input u_prev),
        whose solution G is: (1 - lam) (hh_prev, u_prev) + lam (hh, u), lam = 1/16 .. 1, each
        stage warm-started by the last. The final equation is the step's own, so a success
        is the same step; only the path of the iterates differs."""
        ng, nh = self.n_g, self.n_h
        G, J, U, P = ca.MX.sym("G", ng), ca.MX.sym("J", ng, ng), ca.MX.sym("u", 3), ca.MX.sym("p", N_P)
        hh, hp, up, c0 = ca.MX.sym("hh", nh), ca.MX.sym("hh_prev", nh), ca.MX.sym("u_prev", 3), ca.MX.sym("c0")
        G1, it1, J1, nj1 = solver(G, J, ca.vertcat(U, P, hh, c0))
        ins = [G, J, U, P, hh, hp, up, c0]
        G1s, J1s, it1s, nj1s = ca.MX.sym("G1", ng), ca.MX.sym("J1", ng, ng), ca.MX.sym("it1"), ca.MX.sym("nj1")
        extra = [G1s, J1s, it1s, nj1s]
        keep = ca.Function("rod_step_keep", extra + ins, [G1s, it1s, J1s, nj1s])
        Gc, Jc, itc, njc = G, J, it1s, nj1s
        for lam in np.linspace(0, 1, n_stages + 1)[1:]:
            lam = float(lam)
            Gc, it, Jc, nj = solver(Gc, Jc, ca.vertcat((1 - lam) * up + lam * U, P, (1 - lam) * hp + lam * hh, c0))
            itc, njc = itc + it, njc + nj
        again = ca.Function("rod_step_continuation", extra + ins, [Gc, itc, Jc, njc])
        branch = ca.Function.if_else("rod_step_retry_br", keep, again)
        ok = self._safe_norm(resid(G1, ca.vertcat(U, P, hh, c0))) <= self.params.tol
        return ca.Function("rod_step_retry", ins, list(branch(ok, G1, J1, it1, nj1, *ins)))

    def _build_adaptive(self, solver):
        """(G, J, u, p, hh, hh_prev, u_prev, c0) -> (G, levels, J, n_jac), the signature of
        :meth:`_build_retry`: the implicit step solved by *adaptive* continuation from the
        previous step's equation (history hh_prev, input u_prev; its solution is the warm start
        G): the equation at lam is that of (1 - lam) (hh_prev, u_prev) + lam (hh, u). From
        lam = 0 it tries lam + dlam (dlam = 1/16 first), warm-started by the last converged
        stage; on convergence lam advances and dlam doubles (at most 1/4), on failure dlam
        halves and the stage is tried again from the same iterate. It stops when lam = 1
        converged (a solution of the step's own equation: the same step, only the path of the
        Newton iterates differs), or gives up when dlam < 2^-20 or after 1024 attempts, in which
        case G is the last converged stage's and the caller's residual check reports the
        failure. A fixed-count ``mapaccum`` whose finished iterations are a cheap copy
        (conditional Function), so the generated C needs no loops of its own."""
        ng, nh, K = self.n_g, self.n_h, self.params.max_iter
        nc = 5 + ng + ng * ng
        X = ca.MX.sym("X", nc)
        U, P, hh, hp, up, c0 = (ca.MX.sym("u", 3), ca.MX.sym("p", N_P), ca.MX.sym("hh", nh), ca.MX.sym("hh_prev", nh),
                                ca.MX.sym("u_prev", 3), ca.MX.sym("c0"))
        lam, dlam, it, nj = X[0], X[1], X[3], X[4]
        G, J = X[5 : 5 + ng], ca.reshape(X[5 + ng :], ng, ng)
        lt = ca.fmin(lam + dlam, 1)
        G1, it1, J1, nj1 = solver(G, J, ca.vertcat((1 - lt) * up + lt * U, P, (1 - lt) * hp + lt * hh, c0))
        ok = ca.logic_and(it1 < K, ca.norm_2(G1) < 1e300)  # a level below K stopped on |r|_inf < tol
        dl = ca.if_else(ok, ca.fmin(2 * dlam, RESCUE_DLAM_MAX), 0.5 * dlam)
        status = ca.if_else(ca.logic_and(ok, lt >= 1), 1, ca.if_else(dl < RESCUE_DLAM_MIN, 2, 0))
        Xn = ca.vertcat(ca.if_else(ok, lt, lam), dl, status, it + it1, nj + nj1,
                        ca.if_else(ok, G1, G), ca.if_else(ok, ca.vec(J1), ca.vec(J)))
        ins = [X, U, P, hh, hp, up, c0]
        attempt = ca.Function("rod_rescue_attempt", ins, [Xn])
        done = ca.Function("rod_rescue_done", ins, [X])
        branch = ca.Function.if_else("rod_rescue_br", attempt, done)
        body = ca.Function("rod_rescue_body", ins, [branch(X[2] == 0, *ins)])
        loop = body.mapaccum("rod_rescue_loop", RESCUE_ATTEMPTS)
        Gs, Js = ca.MX.sym("G", ng), ca.MX.sym("J", ng, ng)
        X0 = ca.vertcat(0, RESCUE_DLAM0, 0, 0, 0, Gs, ca.vec(Js))
        Xall = loop(X0, U, P, hh, hp, up, c0)
        Xl = Xall[:, -1]
        return ca.Function("rod_step_adaptive", [Gs, Js, U, P, hh, hp, up, c0],
                           [Xl[5 : 5 + ng], Xl[3], ca.reshape(Xl[5 + ng :], ng, ng), Xl[4]])

    def _build_robust(self):
        """``rod_step_robust(sim_state, u, params) -> (sim_state_next, x, residual_norm)``: the
        plant step with its rescue, as one Function (what the FMU calls): ``rod_step_full``,
        and only if that did not converge (residual above tol, or x not finite)
        ``rod_step_rescue`` from the same state, evaluated lazily."""
        S, U, P = ca.MX.sym("sim_state", self.n_sim), ca.MX.sym("u", 3), ca.MX.sym("params", N_P)
        S1, x1, r1 = (ca.MX.sym(n, *self.step.size_out(i)) for i, n in enumerate(("S1", "x1", "r1")))
        keep = ca.Function("rod_step_robust_keep", [S1, x1, r1, S, U, P], [S1, x1, r1])
        outs = self.step_rescue(S, U, P)
        again = ca.Function("rod_step_robust_again", [S1, x1, r1, S, U, P], list(outs[:3]))
        branch = ca.Function.if_else("rod_step_robust_br", keep, again)
        S1, x1, r1 = self.step(S, U, P)
        ok = ca.logic_and(r1 <= self.params.tol, ca.norm_2(x1) < 1e300)
        return ca.Function("rod_step_robust", [S, U, P], list(branch(ok, S1, x1, r1, S, U, P)),
                           ["sim_state", "u", "params"], ["sim_state_next", "x", "residual_norm"])

    # ------------------------------------------------------------------ helpers for Python
    def rest_sim_state(self, G, H, u, dt, alpha):
        """sim_state (n_s,) of a rod at rest in the static configuration with unknowns G (n_g),
        history variables H (n_h, the ``H`` output of :attr:`static`) and input u (3): y_h =
        (c1 + c2) z and z_prev = z, so every BDF-alpha rate y_t = c0 z + y_h starts at zero
        (c0 + c1 + c2 = 0); a rest state solves its own step, so it is also the "previous step"
        (hh_prev, u_prev). Works on numbers (a casadi.DM results) and on MX/SX symbols (dt in s).

        Parameters
        ----------
        G : array or casadi (n_g,)
            Static shooting unknowns ``[n_b(0) (N), u(0) (1/m), gamma]`` (gamma in
            displacement mode only), the ``G`` output of :attr:`static`.
        H : array or casadi (n_h,)
            History variables z of the static solution, the ``H`` output of :attr:`static`.
        u : array or casadi (3,)
            The input held at rest: tendon displacements (m) or tensions (N).
        dt : float or casadi scalar
            Sample period (s); the BDF-alpha step is ``dt / params.n_substeps``.
        alpha : float or casadi scalar
            BDF-alpha parameter in [-0.5, 0] (see :func:`bdf_coefficients`).

        Returns
        -------
        casadi.DM or MX/SX (n_s,)
            ``[G, zeros(n_g^2), hh, H, hh, u]`` with ``hh = (c1 + c2) H``.
        """
        _, c1, c2, _ = bdf_coefficients(dt / self.params.n_substeps, alpha)
        hh = (c1 + c2) * H
        return ca.vertcat(G, ca.DM.zeros(self.n_g**2), hh, H, hh, u)

    def initial_sim_state(self, G, H, u, alpha: float, dt: float) -> np.ndarray:
        """:meth:`rest_sim_state` of numbers, as a numpy array (n_s,).

        Parameters
        ----------
        G : array (n_g,)
            Static shooting unknowns (the ``G`` output of :attr:`static`).
        H : array (n_h,)
            History variables of the static solution (the ``H`` output of :attr:`static`).
        u : array (3,)
            The input held at rest: tendon displacements (m) or tensions (N).
        alpha : float
            BDF-alpha parameter in [-0.5, 0] (see :func:`bdf_coefficients`).
        dt : float
            Sample period (s).

        Returns
        -------
        array (n_s,)
            The simulator state; n_s = n_g + n_g^2 + 3 n_h + 3.

        Raises
        ------
        ValueError
            If G, H or u (flattened) do not have n_g, n_h, 3 entries.
        """
        H = np.asarray(H, dtype=float).reshape(-1)
        G = np.asarray(G, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        if H.shape != (self.n_h,) or G.shape != (self.n_g,) or u.shape != (3,):
            raise ValueError(f"initial_sim_state: expected G ({self.n_g},), H ({self.n_h},), u (3,), got {G.shape}, {H.shape}, {u.shape}")
        return np.asarray(self.rest_sim_state(G, H, u, float(dt), float(alpha))).ravel()
