"""Exact constant-curvature solution of the arm without gravity or external loads.

With straight tendons parallel to the backbone and no distributed or tip loads, every tendon
tangent stays parallel to the backbone tangent and the full Cosserat model is solved by a
constant-curvature arc (rod notes §2.4)::

    u = (1/EI) sum_j tau_j (e3 x r_j),   v = (1 - sum_j tau_j / EA) e3,
    l_j = L (1 - sum tau / EA - u . (e3 x r_j))   (tendon path length in the arm).

Under displacement control the three length constraints with compliance and slack,
``l_q + l_j + beta_j = (L + l_q - Delta_j)(1 + c tau_j)``, are the linear complementarity
problem ``beta = M tau - Delta, tau >= 0, beta >= 0, tau . beta = 0`` with
``M_jk = L/EA + (L rho_t^2 / EI) cos(theta_j - theta_k) + c l*_j delta_jk``. M is a Gram
matrix plus a positive diagonal (a P-matrix), so the solution is unique; it is found by
trying the 8 taut/slack patterns. Used as the seed of every static solve, by the simulator
(:func:`constant_curvature`, numpy) and inside the FMU (:func:`constant_curvature_function`).
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np

from .params import PARAM_NAMES, ContinuumArmParams

__all__ = ["ConstantCurvature", "constant_curvature", "constant_curvature_function"]


class ConstantCurvature:
    """Result of :func:`constant_curvature`.

    Parameters
    ----------
    tension : array (3,)
        Tendon tensions (N).
    slack : array (3,)
        Tendon slack (m).
    curvature : array (3,)
        Body-frame curvature u (1/m).
    stretch : float
        Axial stretch v3 (dimensionless).
    shooting : array (9,) or (6,)
        The static shooting unknowns [n_b(0), u(0), gamma] of this solution.
    """

    def __init__(self, tension, slack, curvature, stretch, shooting):
        self.tension = tension
        self.slack = slack
        self.curvature = curvature
        self.stretch = stretch
        self.shooting = shooting


def _lcp_matrix(params: ContinuumArmParams, u) -> np.ndarray:
    L, EA, EI = params.length, params.EA, params.EI
    th = np.asarray(params.tendon_angles)
    lstar = L + params.tendon_base_length - np.asarray(u)
    M = L / EA + (L * params.tendon_offset**2 / EI) * np.cos(th[:, None] - th[None, :])
    return M + np.diag(params.tendon_compliance * lstar)


def constant_curvature(params: ContinuumArmParams, u) -> ConstantCurvature:
    """Exact no-gravity solution for input ``u`` (m in displacement mode, N in tension mode).

    Parameters
    ----------
    params : ContinuumArmParams
        The arm (gravity and tip loads are ignored).
    u : array (3,)
        Tendon displacements (m) or tensions (N), per ``params.input_mode``.

    Returns
    -------
    ConstantCurvature
    """
    u = np.asarray(u, dtype=float).reshape(3)
    if params.input_mode == "tension":
        tau = u.copy()
        slack = np.zeros(3)
    else:
        M = _lcp_matrix(params, u)
        best = None
        for taut in itertools.product((True, False), repeat=3):
            idx = np.flatnonzero(taut)
            tau = np.zeros(3)
            if idx.size:
                tau[idx] = np.linalg.solve(M[np.ix_(idx, idx)], u[idx])
            beta = M @ tau - u
            beta[idx] = 0.0
            viol = max(-tau.min(), -beta.min(), 0.0)
            if best is None or viol < best[0]:
                best = (viol, tau, beta)
        _, tau, beta = best
        tau = np.maximum(tau, 0.0)
        slack = np.maximum(beta, 0.0)
    r = params.tendon_positions()
    e3 = np.array([0.0, 0.0, 1.0])
    curv = sum(tau[j] * np.cross(e3, r[j]) for j in range(3)) / params.EI
    stretch = 1.0 - tau.sum() / params.EA
    n_b0 = np.array([0.0, 0.0, -tau.sum()])
    G = np.concatenate([n_b0, curv])
    if params.input_mode != "tension":
        gamma = np.where(tau > 0, tau, -1e3 * slack)
        G = np.concatenate([G, gamma])
    return ConstantCurvature(tau, slack, curv, stretch, G)


def constant_curvature_function(params: ContinuumArmParams) -> ca.Function:
    """SX Function ``continuum_arm_seed(u[3], params[31]) -> G0[n_g]``: the shooting unknowns of
    :func:`constant_curvature` written in CasADi (same LCP by the 8 taut/slack patterns), so that
    generated C code (the FMU) computes its own start guess. Only ``params.input_mode`` is baked
    in; every physical value comes from the parameter vector (:data:`PARAM_NAMES` order).
    Agrees with :func:`constant_curvature` to rounding (~1e-15); the simulator keeps the numpy
    version, whose results the data sets pin.

    Parameters
    ----------
    params : ContinuumArmParams
        Only its ``input_mode`` is used (``"tension"``: ``u`` are tendon tensions (N);
        ``"displacement"``: tendon displacements (m), solved by the LCP).

    Returns
    -------
    casadi.Function
        ``continuum_arm_seed(u[3], params[len(PARAM_NAMES)]) -> G0[n_g]`` with
        ``G0 = [n_b(0) (3,) N, u(0) (3,) 1/m, gamma]``: body-frame internal force and
        curvature at the base and, in displacement mode only, ``gamma`` (3,), the tension (N)
        of a taut tendon or ``-1e3 *`` the slack (m) of a slack one (n_g = 6 in tension mode,
        9 in displacement mode), as :attr:`ConstantCurvature.shooting`.
    """
    ix = {n: i for i, n in enumerate(PARAM_NAMES)}
    u, p = ca.SX.sym("u", 3), ca.SX.sym("params", len(PARAM_NAMES))
    L, r, E = p[ix["length"]], p[ix["radius"]], p[ix["youngs_modulus"]]
    EA = E * (math.pi * r**2)
    EI = E * (math.pi * r**4 / 4.0)
    rho = p[ix["tendon_offset"]]
    th = [p[ix[f"tendon_angle_{j}"]] for j in (1, 2, 3)]
    tension_mode = params.input_mode == "tension"
    if tension_mode:
        tau = u
    else:
        lstar = L + p[ix["tendon_base_length"]] - u
        M = ca.SX(3, 3)
        for j in range(3):
            for k in range(3):
                M[j, k] = L / EA + (L * rho**2 / EI) * ca.cos(th[j] - th[k]) + (p[ix["tendon_compliance"]] * lstar[j] if j == k else 0)
        best_viol, best_tau, best_beta = None, None, None
        for taut in itertools.product((True, False), repeat=3):
            idx = [j for j in range(3) if taut[j]]
            tau_c = ca.SX.zeros(3)
            if idx:
                sol = ca.solve(M[idx, idx], u[idx])
                for a, j in enumerate(idx):
                    tau_c[j] = sol[a]
            beta = ca.mtimes(M, tau_c) - u
            for j in idx:
                beta[j] = 0
            viol = ca.fmax(ca.fmax(-ca.mmin(tau_c), -ca.mmin(beta)), 0)
            if best_viol is None:
                best_viol, best_tau, best_beta = viol, tau_c, beta
            else:
                better = viol < best_viol
                best_tau = ca.if_else(better, tau_c, best_tau)
                best_beta = ca.if_else(better, beta, best_beta)
                best_viol = ca.if_else(better, viol, best_viol)
        tau = ca.fmax(best_tau, 0)
        slack = ca.fmax(best_beta, 0)
    curv = ca.SX.zeros(3)
    for j in range(3):
        rj = ca.vertcat(rho * ca.cos(th[j]), rho * ca.sin(th[j]), 0)
        curv += tau[j] * ca.vertcat(-rj[1], rj[0], 0)
    curv = curv / EI
    n_b0 = ca.vertcat(0, 0, -ca.sum1(tau))
    G = ca.vertcat(n_b0, curv)
    if not tension_mode:
        G = ca.vertcat(G, ca.if_else(tau > 0, tau, -1e3 * slack))
    return ca.Function("continuum_arm_seed", [u, p], [G], ["u", "params"], ["G0"])
