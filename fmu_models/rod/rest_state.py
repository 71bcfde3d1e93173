"""The arm's rest state as one CasADi Function, for code that cannot call back into Python (the FMU).

:func:`rest_state_function` solves what :meth:`fmu_models.rod.ContinuumArm.equilibrium` solves
(no-gravity seed, static Newton shooting, then the load ramps of :data:`.params.LOAD_RAMP_STAGES`
if needed, each later stage evaluated only if the one before failed) and assembles the
simulator state with :meth:`fmu_models.rod.model.RodModel.rest_sim_state`, the same code the
Python simulator uses.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .closed_form import constant_curvature_function
from .model import RodModel
from .params import LOAD_PARAMS, LOAD_RAMP_STAGES, PARAM_NAMES, ContinuumArmParams

__all__ = ["rest_state_function"]


def rest_state_function(model: RodModel, params: ContinuumArmParams) -> ca.Function:
    """MX Function ``continuum_arm_init(x_start[144], u[3], params[31]) -> (S0[n_s], x0[144],
    residual_norm)``: the rest state under the constant input ``u`` (``x_start`` is unused: the
    arm always starts at rest). ``residual_norm`` is +inf if every stage failed.

    Parameters
    ----------
    model : RodModel
        The model whose ``static`` Function is solved (the arm's own).
    params : ContinuumArmParams
        For its structural entries (input mode, tolerance, sub-steps); the physical values come
        from the ``params`` input.
    """
    static = model.static
    tol = float(params.tol)
    n_p = len(PARAM_NAMES)
    seed = constant_curvature_function(params)
    U, P = ca.MX.sym("u", 3), ca.MX.sym("params", n_p)

    def solve(n_stage: int) -> ca.Function:
        G = seed(U, P)
        if n_stage == 1:
            G, x, res, _aux, _Y, H, _it = static(G, U, P)
            return ca.Function("continuum_arm_init_direct", [U, P], [G, x, res, H])
        ok = ca.MX(1)
        for lam in np.linspace(0, 1, n_stage + 1)[1:]:
            scale = np.ones(n_p)
            scale[list(LOAD_PARAMS)] = float(lam)
            G, x, res, _aux, _Y, H, _it = static(G, U, P * ca.DM(scale))
            ok = ok * (res <= tol)
        return ca.Function(f"continuum_arm_init_ramp{n_stage}", [U, P], [G, x, ca.if_else(ok, res, np.inf), H])

    def fallback(first: ca.Function, second: ca.Function, name: str) -> ca.Function:
        """first(U, P) if its residual is within tol, else second(U, P) (evaluated lazily)."""
        Gs, xs, rs, Hs = (ca.MX.sym(n, *first.size_out(i)) for i, n in enumerate(("G", "x", "res", "H")))
        keep = ca.Function(f"{name}_keep", [Gs, xs, rs, Hs, U, P], [Gs, xs, rs, Hs])
        again = ca.Function(f"{name}_again", [Gs, xs, rs, Hs, U, P], list(second(U, P)))
        branch = ca.Function.if_else(f"{name}_branch", keep, again)
        G1, x1, r1, H1 = first(U, P)
        return ca.Function(name, [U, P], list(branch(r1 <= tol, G1, x1, r1, H1, U, P)))

    ramps = solve(LOAD_RAMP_STAGES[-1])
    for k, n_stage in enumerate(reversed(LOAD_RAMP_STAGES[:-1])):
        ramps = fallback(solve(n_stage), ramps, "continuum_arm_init_ramps" + (f"{k}" if k else ""))
    equilibrium = fallback(solve(1), ramps, "continuum_arm_init_equilibrium")
    n_x = static.size1_out(1)
    X0 = ca.MX.sym("x_start", n_x)
    G, x, res, H = equilibrium(U, P)
    S0 = model.rest_sim_state(G, H, U, P[PARAM_NAMES.index("dt")], P[PARAM_NAMES.index("alpha")])
    return ca.Function("continuum_arm_init", [X0, U, P], [S0, x, res], ["x_start", "u", "params"],
                       ["S0", "x0", "residual_norm"])
