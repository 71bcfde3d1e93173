"""What an FMU of a plant contains: variables, bounds and the CasADi Functions behind them.

:func:`fmu_spec` turns a catalogue plant into an :class:`FMUSpec`. Its four Functions have the
fixed signatures the C core (``c/fmu_core.h``) calls:

``init(x_start[n_x], u[n_u], p[n_p]) -> (S0[n_s], x0[n_x], residual)``
    The simulator state at the start time. ODE plants: ``S0 = x0 = x_start``, residual 0. The
    continuum arm: its rest state under the start input, solved exactly as
    :meth:`fmu_models.rod.ContinuumArm.equilibrium` does (no-gravity seed, static Newton
    shooting, then a 4- and a 16-stage load ramp if needed) and turned into a sim_state as
    ``RodModel.initial_sim_state`` does.
``step(S[n_s], u, p) -> (S1, x1[n_x], residual)``
    The plant's own ``step_function()`` (one sample period ``dt``), unchanged.
``out(x, p) -> y[n_y]``
    Extra outputs computed from the state (tip positions).
``rhs(x, u, p) -> xdot``
    The ODE right-hand side (Model Exchange only; None for the arm).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..base import Plant
from ..ode import ODEPlant

__all__ = ["Variable", "FMUSpec", "fmu_spec"]

INF = float("inf")


@dataclass(frozen=True)
class Variable:
    """One scalar Float64 FMU variable.

    Parameters
    ----------
    name : str
        FMI name (structured naming convention).
    start : float
        Start value (ignored for calculated outputs).
    description : str
        Text for the model description, including the unit.
    min, max : float
        Closed bounds (``-inf``/``inf`` = none); the FMU refuses values outside.
    min_open : bool
        The lower bound itself is excluded (``value > min``).
    tunable : bool
        Parameters only: may be changed between communication steps (else fixed after
        initialization).
    """

    name: str
    start: float = 0.0
    description: str = ""
    min: float = -INF
    max: float = INF
    min_open: bool = False
    tunable: bool = True


@dataclass(frozen=True)
class FMUSpec:
    """Everything :mod:`fmu_models.packaging.build` needs to package one plant.

    Parameters
    ----------
    plant_name, model_identifier, description : str
        Catalogue name of the plant, FMI model identifier (the binary's name) and description.
    dt : float
        Sample period (s) when it is not a parameter; ``dt_param`` is the index of the
        parameter holding it, or -1.
    dt_param : int
        Index into ``params`` of the parameter holding the sample period, or -1.
    tol : float
        Acceptance bound on the step and init residuals.
    states, inputs, params, outputs : tuple of Variable
        x (n_x, the plant's output state), u (n_u), p (n_p, the plant's parameter vector in
        order), y (n_y, extra outputs).
    x_start_settable : bool
        The start values of x are FMU start values (ODE plants) rather than calculated.
    n_sim : int
        Length of the simulator state S.
    init, step, out, rhs : casadi.Function (rhs None without Model Exchange)
        The plant's simulator Functions: initial simulator state, one step, outputs, and the
        ODE right-hand side.
    reference_stop_time : float
        Stop time (s) of the reference result packed into each FMU.
    """

    plant_name: str
    model_identifier: str
    description: str
    dt: float
    dt_param: int
    tol: float
    states: tuple
    inputs: tuple
    params: tuple
    outputs: tuple
    x_start_settable: bool
    n_sim: int
    init: ca.Function
    step: ca.Function
    out: ca.Function
    rhs: ca.Function | None
    reference_stop_time: float

    @property
    def supports_me(self) -> bool:
        return self.rhs is not None

    @property
    def n_x(self) -> int:
        return len(self.states)

    @property
    def n_u(self) -> int:
        return len(self.inputs)

    @property
    def n_p(self) -> int:
        return len(self.params)

    @property
    def n_y(self) -> int:
        return len(self.outputs)

    def value_references(self) -> dict[str, int]:
        """Name -> value reference (0 time, then x, u, p, y; Model Exchange adds der(x) after y)."""
        names = ["time"] + [v.name for v in self.states + self.inputs + self.params + self.outputs]
        return {n: i for i, n in enumerate(names)}


# ---------------------------------------------------------------------------------------- ODE plants
#: Per plant: parameter -> (description with unit, min, max, min_open).
_ODE_PARAMS = {
    "pendulum_cart": {
        "m": ("pendulum bob mass (kg)", 0.0, INF, True),
        "M": ("cart mass (kg)", 0.0, INF, True),
        "c": ("viscous pivot damping (N m s/rad)", 0.0, INF, False),
        "l": ("rod length, pivot to bob (m)", 0.0, INF, True),
        "g": ("gravitational acceleration (m/s^2)", -INF, INF, False),
    },
    "van_der_pol": {
        "mu": ("nonlinear damping (-)", 0.0, INF, False),
        "input_gain": ("gain b of the input on x2' (1/s^2 per input unit)", -INF, INF, False),
    },
}
_ODE_STATES = {
    "pendulum_cart": ("pendulum angle from hanging down (rad)", "pendulum angular rate (rad/s)"),
    "van_der_pol": ("position x1 (-)", "velocity x2 (-)"),
}
_ODE_INPUTS = {"pendulum_cart": ("horizontal force on the cart (N)",), "van_der_pol": ("input u on x2' (-)",)}


def _ode_spec(plant: ODEPlant) -> FMUSpec:
    name = plant.name
    p0 = plant.param_vector()
    # plants without an entry in the tables get plain names and no bounds
    meta = {n: _ODE_PARAMS.get(name, {}).get(n, (f"parameter {n}", -INF, INF, False)) for n in plant.param_names}
    state_names = plant.state_names or tuple(f"x{i + 1}" for i in range(plant.n_x))
    state_desc = _ODE_STATES.get(name, tuple(f"state {n}" for n in state_names))
    input_names = ("u",) if plant.n_u == 1 else tuple(f"u{i + 1}" for i in range(plant.n_u))
    input_desc = _ODE_INPUTS.get(name, tuple(f"input {n}" for n in input_names))
    params = tuple(
        Variable(n, float(v), meta[n][0], min=meta[n][1], max=meta[n][2], min_open=meta[n][3], tunable=True)
        for n, v in zip(plant.param_names, p0)
    )
    states = tuple(Variable(n, float(v), d) for n, v, d in zip(state_names, plant.default_x0, state_desc))
    inputs = tuple(Variable(n, 0.0, d) for n, d in zip(input_names, input_desc))
    x, u, p = ca.SX.sym("x_start", plant.n_x), ca.SX.sym("u", plant.n_u), ca.SX.sym("params", len(p0))
    init = ca.Function(f"{name}_init", [x, u, p], [x, x, ca.SX(1, 1)], ["x_start", "u", "params"], ["S0", "x0", "residual_norm"])
    xs = ca.SX.sym("x", plant.n_x)
    if name == "pendulum_cart":
        l = p[plant.param_names.index("l")]
        y = ca.vertcat(l * ca.sin(xs[0]), -l * ca.cos(xs[0]))
        outputs = (Variable("tip.p[1]", 0.0, "bob position relative to the pivot, horizontal (m)"),
                   Variable("tip.p[2]", 0.0, "bob position relative to the pivot, vertical, up positive (m)"))
    else:
        y = ca.SX(0, 1)
        outputs = ()
    out = ca.Function(f"{name}_out", [xs, p], [y], ["x", "params"], ["y"])
    return FMUSpec(
        plant_name=name,
        model_identifier=name,
        description=f"anchortools plant {name}: {(type(plant).__doc__ or '').strip().splitlines()[0] if type(plant).__doc__ else name} "
                    f"Sampled with RK4 ({plant.n_substeps} sub-steps) and zero-order hold, dt = {plant.dt} s.",
        dt=float(plant.dt),
        dt_param=-1,
        tol=1e-8,
        states=states,
        inputs=inputs,
        params=params,
        outputs=outputs,
        x_start_settable=True,
        n_sim=plant.n_x,
        init=init,
        step=plant.step_function(),
        out=out,
        rhs=plant.rhs_function(),
        reference_stop_time=10.0,
    )


# ---------------------------------------------------------------------------------------- continuum arm
#: Arm parameters fixed after initialization: the geometry of the grid and tendons and the time
#: discretisation (the BDF-alpha history in the state is only valid for the dt and alpha it was
#: built with). Material, damping, drag, tendon compliance and loads are tunable between steps.
_ARM_FIXED = frozenset({"length", "radius", "tendon_offset", "tendon_base_length", "dt", "alpha"})


def _arm_param_variables(arm) -> tuple:
    from ..rod.params import PARAM_NAMES

    positive = {"length", "radius", "youngs_modulus", "shear_modulus", "density", "tendon_offset", "dt"}
    nonneg = {"tendon_base_length", "tendon_compliance"} | {f"{k}_{i}" for k in ("B_se", "B_bt", "drag") for i in (1, 2, 3)}
    units = {"length": "m", "radius": "m", "youngs_modulus": "Pa", "shear_modulus": "Pa", "density": "kg/m^3",
             "tendon_offset": "m", "tendon_base_length": "m", "tendon_compliance": "1/N", "dt": "s", "alpha": "-"}
    out = []
    for name, v in zip(PARAM_NAMES, arm.param_vector()):
        lo, hi, lo_open = -INF, INF, False
        if name in positive:
            lo, lo_open = 0.0, True
        elif name in nonneg:
            lo = 0.0
        elif name == "alpha":
            lo, hi = -0.5, 0.0
        unit = units.get(name) or ("rad" if name.startswith("tendon_angle") else "N s" if name.startswith("B_se")
                                   else "N m^2 s" if name.startswith("B_bt") else "kg/m^2" if name.startswith("drag")
                                   else "m/s^2" if name.startswith("gravity") else "N" if name.startswith("tip_force")
                                   else "N m")
        tunable = name not in _ARM_FIXED and not name.startswith("tendon_angle")
        desc = f"{name.replace('_', ' ')} ({unit})" + ("" if tunable else "; fixed after initialization")
        if name == "dt":
            desc = "sample period (s): every communication step must be a multiple of it; fixed after initialization"
        out.append(Variable(name, float(v), desc, min=lo, max=hi, min_open=lo_open, tunable=tunable))
    return tuple(out)


def _arm_seed_function(arm) -> ca.Function:
    """SX Function ``seed(u, p) -> G0``: :func:`fmu_models.rod.closed_form.constant_curvature`'s
    shooting unknowns, written in CasADi so the FMU computes its own start guess."""
    from ..rod.params import PARAM_NAMES

    ix = {n: i for i, n in enumerate(PARAM_NAMES)}
    u, p = ca.SX.sym("u", 3), ca.SX.sym("params", len(PARAM_NAMES))
    L, r, E = p[ix["length"]], p[ix["radius"]], p[ix["youngs_modulus"]]
    EA = E * (math.pi * r**2)
    EI = E * (math.pi * r**4 / 4.0)
    rho = p[ix["tendon_offset"]]
    th = [p[ix[f"tendon_angle_{j}"]] for j in (1, 2, 3)]
    tension_mode = arm.params.input_mode == "tension"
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


def _arm_init_function(arm) -> ca.Function:
    """MX Function ``init(x_start, u, p) -> (S0, x0, residual)`` (see the module docstring)."""
    from ..rod.model import bdf_coefficients
    from ..rod.params import PARAM_NAMES

    model = arm._model  # the RodModel the arm's own Functions come from
    static = model.static
    tol = float(arm.params.tol)
    n_p = len(PARAM_NAMES)
    loads = [i for i, n in enumerate(PARAM_NAMES) if n.startswith(("gravity", "tip_force", "tip_moment"))]
    seed = _arm_seed_function(arm)
    U, P = ca.MX.sym("u", 3), ca.MX.sym("params", n_p)

    def solve(n_stage: int) -> ca.Function:
        G = seed(U, P)
        if n_stage == 1:
            G, x, res, _aux, _Y, H, _it = static(G, U, P)
            return ca.Function(f"continuum_arm_init_direct", [U, P], [G, x, res, H])
        ok = ca.MX(1)
        for lam in np.linspace(0, 1, n_stage + 1)[1:]:
            scale = np.ones(n_p)
            scale[loads] = float(lam)
            G, x, res, _aux, _Y, H, _it = static(G, U, P * ca.DM(scale))
            ok = ok * (res <= tol)
        return ca.Function(f"continuum_arm_init_ramp{n_stage}", [U, P], [G, x, ca.if_else(ok, res, INF), H])

    def fallback(first: ca.Function, second: ca.Function, name: str) -> ca.Function:
        """first(U, P) if its residual is within tol, else second(U, P) (evaluated lazily)."""
        Gs, xs, rs, Hs = (ca.MX.sym(n, *first.size_out(i)) for i, n in enumerate(("G", "x", "res", "H")))
        keep = ca.Function(f"{name}_keep", [Gs, xs, rs, Hs, U, P], [Gs, xs, rs, Hs])
        again = ca.Function(f"{name}_again", [Gs, xs, rs, Hs, U, P], list(second(U, P)))
        branch = ca.Function.if_else(f"{name}_branch", keep, again)
        G1, x1, r1, H1 = first(U, P)
        return ca.Function(name, [U, P], list(branch(r1 <= tol, G1, x1, r1, H1, U, P)))

    ramps = fallback(solve(4), solve(16), "continuum_arm_init_ramps")
    equilibrium = fallback(solve(1), ramps, "continuum_arm_init_equilibrium")
    X0 = ca.MX.sym("x_start", arm.n_x)
    G, x, res, H = equilibrium(U, P)
    _, c1, c2, _ = bdf_coefficients(P[PARAM_NAMES.index("dt")] / arm.params.n_substeps, P[PARAM_NAMES.index("alpha")])
    hh = (c1 + c2) * H
    S0 = ca.vertcat(G, ca.MX.zeros(model.n_g**2), hh, H, hh, U)
    return ca.Function("continuum_arm_init", [X0, U, P], [S0, x, res], ["x_start", "u", "params"], ["S0", "x0", "residual_norm"])


def _arm_state_names(arm) -> tuple:
    layout = arm.state_layout()
    names = []
    for k in range(layout.n_points):
        for field, size in layout.fields.items():
            names += [f"point{k}.{field}[{i + 1}]" for i in range(size)]
    if len(names) != arm.n_x:
        raise RuntimeError(f"continuum arm layout gives {len(names)} names for n_x = {arm.n_x}")
    return tuple(names)


def _arm_spec(arm) -> FMUSpec:
    from ..rod.params import PARAM_NAMES, U_MAX

    prm = arm.params
    layout = arm.state_layout()
    point = {"p": "position (m, base frame)", "R": "rotation matrix entry, column-major (-)",
             "n": "internal force (N, world)", "m": "internal moment (N m, world)",
             "q": "velocity (m/s, body)", "omega": "angular velocity (rad/s, body)"}
    states = tuple(Variable(n, 0.0, f"{n.split('.')[0]} at s = {layout.arc_length[int(n[5])]:.4g} m: "
                                    f"{point[n.split('.')[1].split('[')[0]]}") for n in _arm_state_names(arm))
    if prm.input_mode == "displacement":
        inputs = tuple(Variable(f"u{j}", 0.0, f"pull-in of tendon {j} (m), positive pulls", min=-U_MAX, max=U_MAX) for j in (1, 2, 3))
    else:
        inputs = tuple(Variable(f"u{j}", 0.0, f"tension of tendon {j} (N)", min=0.0) for j in (1, 2, 3))
    xs, p = ca.SX.sym("x", arm.n_x), ca.SX.sym("params", len(PARAM_NAMES))
    tip = layout.tip_position(np.arange(arm.n_x)).astype(int)
    out = ca.Function("continuum_arm_out", [xs, p], [xs[[int(i) for i in tip]]], ["x", "params"], ["y"])
    outputs = tuple(Variable(f"tip.p[{i + 1}]", 0.0, f"tip position, {'xyz'[i]} (m, base frame)") for i in range(3))
    return FMUSpec(
        plant_name=arm.name,
        model_identifier=arm.name,
        description="anchortools plant continuum_arm: tendon-driven Cosserat-rod continuum arm, implicit "
                    f"BDF-alpha in time with Newton shooting in arc length ({prm.n_nodes} nodes, {prm.scheme}), "
                    f"input mode {prm.input_mode}; starts at rest in the equilibrium of the start inputs.",
        dt=float(prm.dt),
        dt_param=PARAM_NAMES.index("dt"),
        tol=float(prm.tol),
        states=states,
        inputs=inputs,
        params=_arm_param_variables(arm),
        outputs=outputs,
        x_start_settable=False,
        n_sim=int(arm.n_sim_state),
        init=_arm_init_function(arm),
        step=arm.step_function(compiled=False),
        out=out,
        rhs=None,
        reference_stop_time=round(30 * prm.dt, 12),
    )


def fmu_spec(plant: Plant) -> FMUSpec:
    """The :class:`FMUSpec` of a catalogue plant instance (its current parameters become the
    start values of the parameter variables).

    Parameters
    ----------
    plant : Plant
        A catalogue plant (an ODE plant or the continuum arm).

    Returns
    -------
    FMUSpec
    """
    from ..rod import ContinuumArm

    if isinstance(plant, ContinuumArm):
        return _arm_spec(plant)
    if isinstance(plant, ODEPlant):
        return _ode_spec(plant)
    raise ValueError(f"no FMU description for plant {getattr(plant, 'name', plant)!r}")
