"""A Model Exchange FMU behind the one-sample API of the Co-Simulation simulator (used by ``anchortools learn``).

:class:`MESimulator` has the interface of :class:`fmu_models.packaging.cosim.FMUSimulator`
(``reset(u0) -> y``, ``step(u) -> y``, ``input_names``, ``u_start``, ``dt``, ``close()``; both
are :class:`fmu_models.packaging.instance.FMUInstance`) for an FMU that has only a Model
Exchange interface (FMI 2 or 3). FMPy instantiates the model
(:class:`fmpy.fmi2.FMU2Model` / :class:`fmpy.fmi3.FMU3Model`); the continuous states are
integrated here with the classical fixed-step Runge-Kutta scheme (RK4), ``substeps`` steps of
``h = dt / substeps`` per sample, the inputs held over the sample (zero-order hold, as a
Co-Simulation step holds them). A fixed-step scheme makes every run deterministic and its
error known (O(h^4) globally, exact for polynomial solutions up to degree 4), and gives the
same map as a Co-Simulation FMU that embeds RK4 at the same ``h`` (the project's ODE plants do).

Events: ``completedIntegratorStep`` is called after every RK4 step and step events are
handled (event mode, discrete-state iteration, back to continuous time). State events
(event indicators) and time events are not located by a fixed-step scheme, so an FMU that
declares event indicators, or announces a time event, is refused with a one-line
:class:`ValueError`.
"""

from __future__ import annotations

from ctypes import POINTER, c_double
from pathlib import Path

import numpy as np
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model

from .cosim import read_fmu_description
from .instance import FMUInstance

__all__ = ["MESimulator"]


class MESimulator(FMUInstance):
    """A Model Exchange FMU stepped by RK4 at a fixed step (module docstring).

    Parameters
    ----------
    fmu : path
        The FMU file (a Model Exchange interface).
    start_values : dict, optional
        Parameter name -> value, set before every initialization.
    state_names : sequence of str, optional
        The variables returned by :meth:`reset` and :meth:`step` (the learned outputs);
        default every output.
    substeps : int, default=10
        RK4 steps per sample period ``dt``.
    step_size : float, optional
        Sample period ``dt`` (s); default the model description's default step size.

    Attributes
    ----------
    dt : float
        Sample period (s): the model description's default step size.
    n_states : int
        Continuous states of the model.
    state_names, input_names : tuple of str
    """

    _fmpy_classes = (FMU2Model, FMU3Model)

    def __init__(self, fmu, start_values: dict | None = None, state_names=None, substeps: int = 10,
                 step_size: float | None = None):
        fmu = Path(fmu)
        md = read_fmu_description(fmu)
        if md.modelExchange is None:
            raise ValueError(f"MESimulator: {fmu.name} has no Model Exchange interface")
        if int(substeps) < 1:
            raise ValueError(f"MESimulator: substeps must be >= 1, got {substeps!r}")
        if md.numberOfEventIndicators:
            raise ValueError(f"{fmu.name} declares {md.numberOfEventIndicators} event indicators: state events "
                             f"are not located by the fixed-step Model Exchange solver (use a Co-Simulation FMU)")
        if state_names is None:
            state_names = [v.name for v in md.modelVariables if v.causality == "output"]
        inputs = [v for v in md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")]
        super().__init__(fmu, md, md.modelExchange, state_names, inputs, start_values, step_size)
        self.substeps = int(substeps)
        self.n_states = int(md.numberOfContinuousStates)
        self._x = np.zeros(self.n_states)
        self._buf = (np.zeros(self.n_states), np.zeros(self.n_states))  # contiguous ctypes targets

    @staticmethod
    def _ptr(a: np.ndarray):
        return a.ctypes.data_as(POINTER(c_double))

    def _states(self) -> np.ndarray:
        x = self._buf[0]
        self._inst.getContinuousStates(self._ptr(x), self.n_states)
        return x.copy()

    def _set_states(self, t: float, x: np.ndarray) -> None:
        self._inst.setTime(float(t))
        xc = np.ascontiguousarray(x, dtype=float)
        self._inst.setContinuousStates(self._ptr(xc), self.n_states)

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        self._set_states(t, x)
        dx = self._buf[1]
        derivatives = self._inst.getDerivatives if self._v2 else self._inst.getContinuousStateDerivatives
        derivatives(self._ptr(dx), self.n_states)
        return dx.copy()

    def _discrete_iteration(self) -> None:
        """Iterate the discrete states in event mode until settled, then enter continuous time."""
        while True:
            out = self._inst.newDiscreteStates() if self._v2 else self._inst.updateDiscreteStates()
            need, terminate, _, _, time_event, _ = out
            if terminate:
                raise ValueError(f"{self.fmu.name} asked to terminate the simulation at t = {self.time!r} s")
            if time_event:
                raise ValueError(f"{self.fmu.name} announces a time event: time events are not located by the "
                                 f"fixed-step Model Exchange solver (use a Co-Simulation FMU)")
            if not need:
                break
        self._inst.enterContinuousTimeMode()
        self._x = self._states() if self.n_states else self._x

    def _after_initialization(self) -> None:
        """After initialization the FMU is in event mode: settle the discrete states first."""
        self._discrete_iteration()

    def _advance(self, u: np.ndarray) -> None:
        """``substeps`` RK4 steps over ``dt`` with ``u`` held; step events are handled after each.

        Raises
        ------
        ValueError
            If the FMU asks to terminate, or announces a time event.
        """
        h = self.dt / self.substeps
        t0 = self._k * self.dt
        x = self._x
        for i in range(self.substeps):
            t = t0 + i * h
            k1 = self._rhs(t, x)
            k2 = self._rhs(t + 0.5 * h, x + 0.5 * h * k1)
            k3 = self._rhs(t + 0.5 * h, x + 0.5 * h * k2)
            k4 = self._rhs(t + h, x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            self._set_states(t + h, x)
            event, terminate = self._inst.completedIntegratorStep()
            if terminate:
                raise ValueError(f"{self.fmu.name} asked to terminate the simulation at t = {t + h!r} s")
            if event:
                self._inst.enterEventMode()
                self._discrete_iteration()
                x = self._x
        self._x = x
