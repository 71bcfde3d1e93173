"""Shared machinery of explicit ODE plants: a fixed-step RK4 step with sub-steps and zero-order hold.

An ODE plant defines its right-hand side once as a CasADi expression ``xdot = f(x, u, p)``.
From it this module builds the two Functions of the :mod:`fmu_models.base` contract, both made of
plain SX arithmetic (no ``integrator``/``rootfinder`` plugin), so both generate compilable C:

``rhs(x, u, params) -> xdot``
    The continuous-time vector field.
``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``
    ``n_substeps`` classical RK4 steps of length ``dt / n_substeps`` with ``u`` held constant over
    the sample period (zero-order hold). For an ODE plant ``sim_state`` is the state itself, so
    ``x == sim_state_next``; ``residual_norm`` is identically 0 (explicit scheme).

:class:`ODEPlant` implements the rest of :class:`fmu_models.base.Plant` on top of these
(simulation, parameter vector, flat state layout, FMU interface), so a concrete plant only
supplies its parameter dataclass and its right-hand side, plus, for its FMU, the descriptions
of its variables and any extra outputs.
"""

from __future__ import annotations

import dataclasses
from abc import abstractmethod

import casadi as ca
import numpy as np

from .layout import StateLayout

from .base import Plant, SimulationResult
from .fmu_interface import FMUInterface, Variable

__all__ = ["ODEPlant", "rk4_step", "make_rhs_function"]


def rk4_step(f, x, u, p, h, n_substeps: int = 1):
    """``n_substeps`` classical RK4 steps of total length ``h`` with ``u`` held constant.

    Parameters
    ----------
    f : callable
        ``f(x, u, p) -> xdot``; may be a CasADi Function or any function of CasADi/NumPy
        expressions supporting ``+`` and scalar ``*``.
    x, u, p :
        State, input and parameters (CasADi symbols or numeric values).
    h : float or symbol
        Total step length (s).
    n_substeps : int
        Number of equal RK4 sub-steps.

    Returns
    -------
    Same type as ``x``: the state after time ``h``.
    """
    n_substeps = int(n_substeps)
    if n_substeps < 1:
        raise ValueError(f"n_substeps must be >= 1, got {n_substeps}")
    hs = h / n_substeps
    for _ in range(n_substeps):
        k1 = f(x, u, p)
        k2 = f(x + (hs / 2) * k1, u, p)
        k3 = f(x + (hs / 2) * k2, u, p)
        k4 = f(x + hs * k3, u, p)
        x = x + (hs / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def make_rhs_function(rhs_expr, n_x: int, n_u: int, n_p: int, name: str = "rhs") -> ca.Function:
    """CasADi Function ``rhs(x, u, params) -> xdot`` from a symbolic builder.

    Parameters
    ----------
    rhs_expr : callable
        ``rhs_expr(x, u, p) -> xdot`` on SX column vectors of sizes n_x, n_u, n_p.
    n_x : int
        State size.
    n_u : int
        Input size.
    n_p : int
        Parameter-vector size.
    name : str, default="rhs"
        Name of the Function.

    Returns
    -------
    casadi.Function
        ``(x (n_x,), u (n_u,), params (n_p,)) -> xdot (n_x,)``.
    """
    x = ca.SX.sym("x", n_x)
    u = ca.SX.sym("u", n_u)
    p = ca.SX.sym("params", n_p)
    xdot = rhs_expr(x, u, p)
    return ca.Function(name, [x, u, p], [xdot], ["x", "u", "params"], ["xdot"])


def _make_step_function(rhs: ca.Function, dt: float, n_substeps: int, name: str = "step") -> ca.Function:
    """CasADi Function ``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``.

    RK4 with ``n_substeps`` sub-steps over one sample period ``dt`` (s), zero-order hold on ``u``.
    The expression graph is expanded to SX, so it is plain arithmetic and C-generatable.

    Parameters
    ----------
    rhs : casadi.Function
        ``rhs(x, u, params) -> xdot`` (:func:`make_rhs_function`).
    dt : float
        Sample period (s).
    n_substeps : int
        RK4 sub-steps per sample period.
    name : str, default="step"
        Name of the Function.

    Returns
    -------
    casadi.Function
        ``(sim_state (n_x,), u (n_u,), params (n_p,)) -> (sim_state_next, x, residual_norm)``;
        for an ODE plant the simulator state is the state and the residual is 0.
    """
    n_x, n_u, n_p = rhs.size1_in(0), rhs.size1_in(1), rhs.size1_in(2)
    x = ca.SX.sym("sim_state", n_x)
    u = ca.SX.sym("u", n_u)
    p = ca.SX.sym("params", n_p)
    x_next = rk4_step(rhs, x, u, p, float(dt), n_substeps)
    return ca.Function(
        name,
        [x, u, p],
        [x_next, x_next, ca.SX(1, 1)],
        ["sim_state", "u", "params"],
        ["sim_state_next", "x", "residual_norm"],
    )


class ODEPlant(Plant):
    """An explicit ODE plant sampled with RK4 + zero-order hold (see the module docstring).

    Subclasses set the class attributes ``name``, ``n_x``, ``n_u``, ``state_names``,
    ``params_type`` (a frozen dataclass whose fields, in order, are the parameter vector) and
    ``default_x0``, and implement :meth:`rhs_expr`. Their inputs are declared once, in
    ``input_variables`` (name, start, description, unit, bounds: the FMU's input variables and
    :attr:`u_min` / :attr:`u_max`); for their FMU they may also set ``state_descriptions``,
    ``state_units`` and ``parameter_variables`` and override :meth:`fmu_outputs`; what they
    leave out gets plain names, no unit and no bounds.

    Parameters
    ----------
    params : dataclass instance of ``params_type``, optional
        Physical parameters (defaults to ``params_type()``).
    dt : float
        Sample period (s), > 0.
    n_substeps : int
        RK4 sub-steps per sample period, >= 1.
    """

    state_names: tuple[str, ...] = ()
    params_type: type = type(None)
    default_x0: tuple[float, ...] = ()
    #: FMU descriptions (with units) of the state entries, in order.
    state_descriptions: tuple[str, ...] = ()
    #: FMU units of the state entries, in order (:attr:`Variable.unit`; empty: none).
    state_units: tuple[str, ...] = ()
    #: The inputs, in order: name, start, description, unit and bounds (the only place they are
    #: declared; empty: ``u`` / ``u1..``, start 0, unbounded, no unit).
    input_variables: tuple[Variable, ...] = ()
    #: FMU parameter variables by name (description with unit, bounds); their start values
    #: are the instance's parameters.
    parameter_variables: tuple[Variable, ...] = ()
    #: Stop time (s) of the reference result packed into the FMU.
    reference_stop_time: float = 10.0

    def __init__(self, params=None, dt: float = 0.02, n_substeps: int = 10):
        params = self.params_type() if params is None else params
        if not isinstance(params, self.params_type):
            raise TypeError(f"{type(self).__name__} needs params of type {self.params_type.__name__}, "
                            f"got {type(params).__name__}")
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if int(n_substeps) != n_substeps or int(n_substeps) < 1:
            raise ValueError(f"n_substeps must be an integer >= 1, got {n_substeps!r}")
        self.params = params
        self.dt = dt
        self.n_substeps = int(n_substeps)
        self._rhs = None
        self._step = None
        self._sim_cache: dict[int, ca.Function] = {}

    # ------------------------------------------------------------------ definition
    @staticmethod
    @abstractmethod
    def rhs_expr(x, u, p):
        """Right-hand side ``xdot = f(x, u, p)`` on CasADi column vectors (p in
        :attr:`param_names` order).

        Parameters
        ----------
        x : casadi.SX (n_x x 1)
            State, physical units.
        u : casadi.SX (n_u x 1)
            Input, physical units.
        p : casadi.SX (n_p x 1)
            Parameters, in :attr:`param_names` order.

        Returns
        -------
        casadi.SX (n_x x 1)
            Time derivative of the state (units per second).
        """

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.params_type))

    def param_vector(self) -> np.ndarray:
        return np.array([float(getattr(self.params, n)) for n in self.param_names])

    def rhs_function(self) -> ca.Function:
        """CasADi Function ``rhs(x, u, params) -> xdot``."""
        if self._rhs is None:
            self._rhs = make_rhs_function(self.rhs_expr, self.n_x, self.n_u, len(self.param_names),
                                          name=f"{self.name}_rhs")
        return self._rhs

    def step_function(self) -> ca.Function:
        """CasADi Function ``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``:
        ``n_substeps`` RK4 sub-steps over ``dt`` with zero-order hold on ``u``."""
        if self._step is None:
            self._step = _make_step_function(self.rhs_function(), self.dt, self.n_substeps,
                                            name=f"{self.name}_step")
        return self._step

    def state_layout(self) -> StateLayout:
        return StateLayout.flat(self.n_x, self.state_names)

    # ------------------------------------------------------------------ inputs
    def declared_inputs(self) -> tuple[Variable, ...]:
        """The input variables (:attr:`input_variables`, or ``u`` / ``u1..u<n_u>`` with start 0,
        no unit and no bounds when the plant declares none).

        Returns
        -------
        tuple of Variable (n_u,)

        Raises
        ------
        ValueError
            If the plant declares a number of inputs other than ``n_u``.
        """
        if self.input_variables:
            if len(self.input_variables) != self.n_u:
                raise ValueError(f"{self.name}: {len(self.input_variables)} input variables declared for n_u = {self.n_u}")
            return tuple(self.input_variables)
        names = ("u",) if self.n_u == 1 else tuple(f"u{i + 1}" for i in range(self.n_u))
        return tuple(Variable(n, 0.0, f"input {n}") for n in names)

    @property
    def u_min(self) -> np.ndarray:
        """Lower input bounds (n_u,), from :attr:`input_variables` (``-inf``: none)."""
        return np.array([float(v.min) for v in self.declared_inputs()])

    @property
    def u_max(self) -> np.ndarray:
        """Upper input bounds (n_u,), from :attr:`input_variables` (``inf``: none)."""
        return np.array([float(v.max) for v in self.declared_inputs()])

    # ------------------------------------------------------------------ FMU
    def fmu_outputs(self, x, p):
        """Extra FMU outputs computed from the state: ``(y, variables)`` with ``y`` an SX column
        of the symbols ``x`` (n_x) and ``p`` (n_p), one :class:`Variable` per entry. None by default.

        Parameters
        ----------
        x : casadi.SX (n_x x 1)
            State symbols, physical units.
        p : casadi.SX (n_p x 1)
            Parameter symbols, in :attr:`param_names` order.

        Returns
        -------
        y : casadi.SX (n_y x 1)
            The outputs as expressions of ``x`` and ``p`` (here n_y = 0).
        variables : tuple of Variable
            One FMU output variable per entry of ``y``, in order (here empty).
        """
        return ca.SX(0, 1), ()

    def fmu_interface(self) -> FMUInterface:
        """The FMU of the plant: states (start values settable, default :attr:`default_x0`),
        inputs, tunable parameters (start = this instance's values), :meth:`fmu_outputs`,
        ``init`` passing the start state through (``S0 = x0 = x_start``, residual 0) and the
        right-hand side for Model Exchange."""
        name = self.name
        declared = {v.name: v for v in self.parameter_variables}
        params = tuple(
            dataclasses.replace(declared.get(n, Variable(n, description=f"parameter {n}")), start=float(v), tunable=True)
            for n, v in zip(self.param_names, self.param_vector())
        )
        state_names = self.state_names or tuple(f"x{i + 1}" for i in range(self.n_x))
        state_desc = self.state_descriptions or tuple(f"state {n}" for n in state_names)
        state_units = self.state_units or ("",) * self.n_x
        states = tuple(Variable(n, float(v), d, unit=un)
                       for n, v, d, un in zip(state_names, self.default_x0, state_desc, state_units))
        inputs = self.declared_inputs()
        n_p = len(params)
        x, u, p = ca.SX.sym("x_start", self.n_x), ca.SX.sym("u", self.n_u), ca.SX.sym("params", n_p)
        init = ca.Function(f"{name}_init", [x, u, p], [x, x, ca.SX(1, 1)], ["x_start", "u", "params"],
                           ["S0", "x0", "residual_norm"])
        xs = ca.SX.sym("x", self.n_x)
        y, outputs = self.fmu_outputs(xs, p)
        out = ca.Function(f"{name}_out", [xs, p], [y], ["x", "params"], ["y"])
        doc = (type(self).__doc__ or "").strip()
        summary = doc.splitlines()[0] if doc else name
        return FMUInterface(
            description=f"anchortools plant {name}: {summary} "
                        f"Sampled with RK4 ({self.n_substeps} sub-steps) and zero-order hold, dt = {self.dt} s.",
            states=states,
            inputs=inputs,
            params=params,
            outputs=tuple(outputs),
            init=init,
            out=out,
            rhs=self.rhs_function(),
            x_start_settable=True,
            n_sim=self.n_x,
            tol=1e-8,
            dt_param=-1,
            reference_stop_time=float(self.reference_stop_time),
        )

    # ------------------------------------------------------------------ numeric helpers
    def rhs(self, x, u=None) -> np.ndarray:
        """Numeric right-hand side at the plant's parameters, vectorised.

        Parameters
        ----------
        x : array (N, n_x) or (n_x,)
        u : array (N, n_u) or (n_u,), optional (default zero)

        Returns
        -------
        array of the shape of ``x``: dx/dt in state units per second.
        """
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        x2 = np.atleast_2d(x)
        u2 = np.zeros((x2.shape[0], self.n_u)) if u is None else np.atleast_2d(np.asarray(u, dtype=float))
        if x2.shape[1] != self.n_x or u2.shape[1] != self.n_u or u2.shape[0] != x2.shape[0]:
            raise ValueError(f"{self.name}.rhs: expected x (N, {self.n_x}) and u (N, {self.n_u}), "
                             f"got {x.shape} and {u2.shape}")
        out = np.asarray(self.rhs_function()(x2.T, u2.T, self.param_vector())).T
        return out[0] if single else out

    def one_step(self, x, u) -> np.ndarray:
        """Vectorised one-sample map (the RK4/ZOH step at the plant's parameters).

        Parameters
        ----------
        x : array (N, n_x)
        u : array (N, n_u)

        Returns
        -------
        array (N, n_x): the states one sample period later (non-finite where the step overflows).
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_x or u.shape != (x.shape[0], self.n_u):
            raise ValueError(f"{self.name}.one_step: expected x (N, {self.n_x}) and u (N, {self.n_u}), "
                             f"got {x.shape} and {u.shape}")
        with np.errstate(all="ignore"):
            out = self.step_function()(x.T, u.T, self.param_vector())[1]
        return np.asarray(out).reshape(self.n_x, -1).T

    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.asarray(self.default_x0 if x0 is None else x0, dtype=float).reshape(-1)
        if x0.shape != (self.n_x,):
            raise ValueError(f"{self.name}: x0 must have {self.n_x} entries, got shape {x0.shape}")
        return x0

    def _check_u(self, u_seq) -> np.ndarray:
        u = np.asarray(u_seq, dtype=float)
        if u.ndim == 1 and self.n_u == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_u or u.shape[0] < 1:
            raise ValueError(f"{self.name}: u_seq must have shape (T, {self.n_u}) with T >= 1, got {u.shape}")
        return u

    def simulate(self, u_seq, x0=None) -> SimulationResult:
        """Fixed-step RK4 simulation with zero-order hold.

        Parameters
        ----------
        u_seq : array (T, n_u)
            Inputs; ``u_seq[k]`` acts on [t_k, t_{k+1}). The last row is recorded but not used.
        x0 : array (n_x,), optional
            Initial state (default :attr:`default_x0`).

        Returns
        -------
        SimulationResult with T samples, x[0] = x0. From the first non-finite sample on, x is
        NaN and ``converged`` is False.
        """
        u = self._check_u(u_seq)
        x0 = self._check_x0(x0)
        T = u.shape[0]
        x = np.empty((T, self.n_x))
        x[0] = x0
        if T > 1:
            sim = self._sim_cache.get(T - 1)
            if sim is None:
                sim = self.step_function().mapaccum(f"{self.name}_sim", T - 1)
                self._sim_cache = {T - 1: sim}
            p = np.repeat(self.param_vector()[:, None], T - 1, axis=1)
            with np.errstate(all="ignore"):
                out = sim(x0, u[:-1].T, p)
            x[1:] = np.asarray(out[1]).T
        finite = np.isfinite(x).all(axis=1)
        converged = np.cumprod(finite).astype(bool)
        x[~converged] = np.nan
        return SimulationResult(x=x, u=u.copy(), converged=converged, residual=np.zeros(T), dt=self.dt)

    def simulate_batch(self, u, x0) -> np.ndarray:
        """Simulate several trajectories.

        Parameters
        ----------
        u : array (n_traj, T, n_u)
        x0 : array (n_traj, n_x)

        Returns
        -------
        x : array (n_traj, T, n_x), NaN from the first non-finite sample of each trajectory.
        """
        u = np.asarray(u, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        if u.ndim != 3 or u.shape[2] != self.n_u or x0.shape != (u.shape[0], self.n_x):
            raise ValueError(f"{self.name}.simulate_batch: expected u (n_traj, T, {self.n_u}) and "
                             f"x0 (n_traj, {self.n_x}), got {u.shape} and {x0.shape}")
        return np.stack([self.simulate(ui, xi).x for ui, xi in zip(u, x0)])
