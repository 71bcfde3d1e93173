"""What a plant declares about its FMU: scalar variables and the CasADi Functions behind them.

Every plant returns an :class:`FMUInterface` from ``Plant.fmu_interface()``;
:func:`fmu_models.packaging.spec.fmu_spec` adds the plant's name, sample period and step
Function and packages it. Value references are not declared here: they follow from the order
of the variables (see :meth:`fmu_models.packaging.spec.FMUSpec.value_reference_blocks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

__all__ = ["Variable", "FMUInterface", "INF"]

INF = float("inf")


@dataclass(frozen=True)
class Variable:
    """One scalar Float64 FMU variable.

    Parameters
    ----------
    name : str
        FMI name (structured naming convention).
    start : float
        Start value, in the variable's unit (default 0.0; ignored for calculated outputs).
    description : str
        Text for the model description (default empty).
    min, max : float
        Closed bounds (default ``-inf``/``inf`` = none), in ``unit``: the model description
        declares them (``min``/``max``) and the FMU refuses input and parameter values outside.
    unit : str
        FMI unit name, e.g. ``"m"``, ``"N.m"``, ``"rad/s"``, ``"kPa"``, ``"1"`` (dimensionless);
        default empty = none declared. The model description declares it with a
        ``UnitDefinitions`` entry and a type (``declaredType``); the names it knows are
        :data:`fmu_models.packaging.units.UNITS`.
    min_open : bool
        The lower bound itself is excluded (``value > min``; default False).
    tunable : bool
        Parameters only: may be changed between communication steps (else fixed after
        initialization; default True).
    """

    name: str
    start: float = 0.0
    description: str = ""
    min: float = -INF
    max: float = INF
    min_open: bool = False
    tunable: bool = True
    unit: str = ""

    def __post_init__(self):
        lo, hi = float(self.min), float(self.max)
        if lo != lo or hi != hi or lo > hi or (self.min_open and lo == hi):
            raise ValueError(f"FMU variable {self.name!r}: bounds [{self.min!r}, {self.max!r}] are not an interval")


@dataclass(frozen=True)
class FMUInterface:
    """The plant-specific part of an FMU.

    Parameters
    ----------
    description : str
        The model description's ``description`` text.
    states, inputs, params, outputs : tuple of Variable
        x (n_x, the plant's output state), u (n_u), p (n_p, the plant's parameter vector in
        order, start = the instance's values), y (n_y, extra outputs computed from x).
    init : casadi.Function
        ``init(x_start[n_x], u[n_u], params[n_p]) -> (S0[n_s], x0[n_x], residual_norm)``: the
        simulator state at the start time from the start values.
    out : casadi.Function
        ``out(x[n_x], params[n_p]) -> y[n_y]``.
    rhs : casadi.Function or None
        ``rhs(x, u, params) -> xdot`` for Model Exchange (None: Co-Simulation only).
    x_start_settable : bool
        The start values of x are FMU start values (ODE plants) rather than calculated by init.
    n_sim : int
        Length of the simulator state S (n_s).
    tol : float
        Acceptance bound on the step and init residuals.
    dt_param : int
        Index of the parameter holding the sample period (s), or -1 if it is not a parameter.
    reference_stop_time : float
        Stop time (s) of the reference result packed into the FMU.
    step : casadi.Function or None, default None
        ``step(S, u, params) -> (S1, x1, residual_norm)`` the FMU calls once per sample, when
        it is not the plant's ``step_function()`` (the continuum arm: its step with the
        rescue built in, ``rod_step_robust``).
    """

    description: str
    states: tuple
    inputs: tuple
    params: tuple
    outputs: tuple
    init: ca.Function
    out: ca.Function
    rhs: ca.Function | None
    x_start_settable: bool
    n_sim: int
    tol: float
    dt_param: int
    reference_stop_time: float
    step: ca.Function | None = None
