"""FMU variables of the continuum arm: state entries, tendon inputs, the 31 parameters, tip outputs."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..fmu_interface import INF, Variable
from ..layout import StateLayout
from .params import PARAM_NAMES, U_MAX

__all__ = ["FIXED_PARAMS", "state_variables", "input_variables", "parameter_variables", "tip_outputs"]

#: Parameters fixed after initialization: the geometry of the grid and tendons and the time
#: discretisation (the BDF-alpha history in the state is only valid for the dt and alpha it was
#: built with). Material, damping, drag, tendon compliance and loads are tunable between steps.
FIXED_PARAMS = frozenset({"length", "radius", "tendon_offset", "tendon_base_length", "dt", "alpha"})

_POINT_FIELDS = {"p": "position (m, base frame)", "R": "rotation matrix entry, column-major (-)",
                 "n": "internal force (N, world)", "m": "internal moment (N m, world)",
                 "q": "velocity (m/s, body)", "omega": "angular velocity (rad/s, body)"}
#: FMU unit of each state field (:attr:`Variable.unit`).
_FIELD_UNITS = {"p": "m", "R": "1", "n": "N", "m": "N.m", "q": "m/s", "omega": "rad/s"}


def state_variables(layout: StateLayout) -> tuple:
    """One variable per entry of x, named ``point<k>.<field>[<i>]`` (i from 1) in storage order,
    described with the point's arc length (m) and the field's unit and frame.

    Parameters
    ----------
    layout : StateLayout
        The arm's state layout (:meth:`ContinuumArm.state_layout`): ``n_points`` blocks of the
        fields ``p``, ``R``, ``n``, ``m``, ``q``, ``omega`` with ``arc_length`` (m) per point.

    Returns
    -------
    tuple of Variable (n_x,)
        Start 0.0, no bounds (the start state is calculated by ``init``), the field's unit.

    Raises
    ------
    RuntimeError
        If the layout's fields do not give ``n_x`` entries.
    """
    out = []
    for k in range(layout.n_points):
        for field, size in layout.fields.items():
            for i in range(size):
                out.append(Variable(f"point{k}.{field}[{i + 1}]", 0.0,
                                    f"point{k} at s = {layout.arc_length[k]:.4g} m: {_POINT_FIELDS[field]}",
                                    unit=_FIELD_UNITS[field]))
    if len(out) != layout.n_x:
        raise RuntimeError(f"continuum arm layout gives {len(out)} state names for n_x = {layout.n_x}")
    return tuple(out)


def input_variables(input_mode: str) -> tuple:
    """u1..u3: tendon pull-in (m, within +-U_MAX) or tendon tension (N, >= 0): the one
    declaration of the arm's inputs (the FMU's input variables and ``ContinuumArm.u_min`` /
    ``u_max``).

    Parameters
    ----------
    input_mode : {"displacement", "tension"}
        ``ContinuumArmParams.input_mode``; anything other than ``"displacement"`` gives
        tensions.

    Returns
    -------
    tuple of Variable (3,)
        Start 0.0; bounds ``[-U_MAX, U_MAX]`` (unit m) or ``>= 0`` (unit N).
    """
    if input_mode == "displacement":
        return tuple(Variable(f"u{j}", 0.0, f"pull-in of tendon {j} (m), positive pulls", min=-U_MAX, max=U_MAX,
                              unit="m") for j in (1, 2, 3))
    return tuple(Variable(f"u{j}", 0.0, f"tension of tendon {j} (N)", min=0.0, unit="N") for j in (1, 2, 3))


def parameter_variables(p) -> tuple:
    """The 31 parameters (:data:`PARAM_NAMES` order) with start values ``p`` (31,), units,
    bounds (positive lengths and moduli, non-negative damping, alpha in [-0.5, 0]) and
    tunability (:data:`FIXED_PARAMS` and the tendon angles are fixed).

    Parameters
    ----------
    p : array (31,)
        Parameter vector of the arm (``ContinuumArmParams.vector()``), physical units.

    Returns
    -------
    tuple of Variable (31,)
        Named as :data:`PARAM_NAMES`, descriptions carrying the unit.
    """
    positive = {"length", "radius", "youngs_modulus", "shear_modulus", "density", "tendon_offset", "dt"}
    nonneg = {"tendon_base_length", "tendon_compliance"} | {f"{k}_{i}" for k in ("B_se", "B_bt", "drag") for i in (1, 2, 3)}
    units = {"length": "m", "radius": "m", "youngs_modulus": "Pa", "shear_modulus": "Pa", "density": "kg/m^3",
             "tendon_offset": "m", "tendon_base_length": "m", "tendon_compliance": "1/N", "dt": "s", "alpha": "-"}
    out = []
    for name, v in zip(PARAM_NAMES, p):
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
        tunable = name not in FIXED_PARAMS and not name.startswith("tendon_angle")
        desc = f"{name.replace('_', ' ')} ({unit})" + ("" if tunable else "; fixed after initialization")
        if name == "dt":
            desc = "sample period (s): every communication step must be a multiple of it; fixed after initialization"
        out.append(Variable(name, float(v), desc, min=lo, max=hi, min_open=lo_open, tunable=tunable))
    return tuple(out)


def tip_outputs(layout: StateLayout) -> tuple[ca.Function, tuple]:
    """``(out, variables)``: SX Function ``continuum_arm_out(x[n_x], params[31]) -> y[3]``, the tip
    position (m, base frame), and its variables ``tip.p[1..3]``.

    Parameters
    ----------
    layout : StateLayout
        The arm's state layout; gives ``n_x`` and the indices of the last point's ``p``.

    Returns
    -------
    out : casadi.Function
        ``continuum_arm_out(x[n_x], params[31]) -> y[3]``, y = the tip position (m) picked
        out of x (``params`` is unused).
    variables : tuple of Variable (3,)
        ``tip.p[1]``, ``tip.p[2]``, ``tip.p[3]``: x, y, z (m, base frame).
    """
    xs, p = ca.SX.sym("x", layout.n_x), ca.SX.sym("params", len(PARAM_NAMES))
    tip = layout.tip_position(np.arange(layout.n_x)).astype(int)
    out = ca.Function("continuum_arm_out", [xs, p], [xs[[int(i) for i in tip]]], ["x", "params"], ["y"])
    return out, tuple(Variable(f"tip.p[{i + 1}]", 0.0, f"tip position, {'xyz'[i]} (m, base frame)", unit="m")
                      for i in range(3))
