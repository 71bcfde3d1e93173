"""A Model Exchange FMU behind the one-sample API of the Co-Simulation simulator, for ``anchortools learn``.

:class:`MESimulator` has the interface of :class:`fmu_models.packaging.cosim.FMUSimulator`
(``reset(u0) -> y``, ``step(u) -> y``, ``input_names``, ``u_start``, ``dt``, ``close()``) for
an FMU that has only a Model Exchange interface (FMI 2 or 3). FMPy instantiates the model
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

import shutil
from ctypes import POINTER, c_double
from pathlib import Path

import numpy as np
from fmpy import extract
from fmpy.fmi2 import FMU2Model
from fmpy.fmi3 import FMU3Model

from fmu_models.packaging.cosim import read_fmu_description

__all__ = ["MESimulator"]


class MESimulator:
    """A Model Exchange FMU stepped by RK4 at a fixed step (module docstring).

    Parameters
    ----------
    fmu : path
        The FMU file (a Model Exchange interface).
    start_values : dict, optional
        Parameter name -> value, set before every initialization.
    state_names : sequence of str
        The variables returned by :meth:`reset` and :meth:`step` (the learned outputs).
    substeps : int, default=10
        RK4 steps per sample period ``dt``.

    Attributes
    ----------
    dt : float
        Sample period (s): the model description's default step size.
    n_states : int
        Continuous states of the model.
    state_names, input_names : tuple of str
    """

    def __init__(self, fmu, start_values: dict | None = None, state_names=None, substeps: int = 10):
        self.fmu = Path(fmu)
        md = read_fmu_description(self.fmu)
        if md.modelExchange is None:
            raise ValueError(f"MESimulator: {self.fmu.name} has no Model Exchange interface")
        if int(substeps) < 1:
            raise ValueError(f"MESimulator: substeps must be >= 1, got {substeps!r}")
        if md.numberOfEventIndicators:
            raise ValueError(f"{self.fmu.name} declares {md.numberOfEventIndicators} event indicators: state events "
                             f"are not located by the fixed-step Model Exchange solver (use a Co-Simulation FMU)")
        self._md, self._v2 = md, md.fmiVersion == "2.0"
        byname = {v.name: v for v in md.modelVariables}
        if state_names is None:
            state_names = [v.name for v in md.modelVariables if v.causality == "output"]
        self.state_names = tuple(state_names)
        inputs = [v for v in md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")]
        self.input_names = tuple(v.name for v in inputs)
        self._y_vr = [byname[n].valueReference for n in self.state_names]
        self._u_vr = [v.valueReference for v in inputs]
        self._u_start = np.array([float(v.start) if v.start is not None else 0.0 for v in inputs])
        self._start = {byname[k].valueReference: float(val) for k, val in (start_values or {}).items()}
        exp = md.defaultExperiment
        if exp is None or exp.stepSize is None:
            raise ValueError(f"MESimulator: {self.fmu.name} declares no default step size")
        self.dt = float(exp.stepSize)
        self.substeps = int(substeps)
        self.n_states = int(md.numberOfContinuousStates)
        self._dir = extract(str(self.fmu))
        cls = FMU2Model if self._v2 else FMU3Model
        self._inst = cls(guid=md.guid, unzipDirectory=self._dir, modelIdentifier=md.modelExchange.modelIdentifier,
                         instanceName="MESimulator")
        self._inst.instantiate()
        self._x = np.zeros(self.n_states)
        self._buf = (np.zeros(self.n_states), np.zeros(self.n_states))  # contiguous ctypes targets
        self._initialized = self._started = False
        self._k, self.time = 0, 0.0

    @property
    def u_start(self) -> np.ndarray:
        """The inputs' start values, array (n_u,) (0 where none is declared). A copy."""
        return self._u_start.copy()

    # FMI 2 / 3 differences
    def _set(self, vrs, vals):
        (self._inst.setReal if self._v2 else self._inst.setFloat64)(list(vrs), [float(v) for v in vals])

    def _get(self, vrs) -> np.ndarray:
        return np.array((self._inst.getReal if self._v2 else self._inst.getFloat64)(list(vrs)), dtype=float)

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
        (self._inst.getDerivatives if self._v2 else self._inst.getContinuousStateDerivatives)(self._ptr(dx), self.n_states)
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

    def reset(self, u0=None) -> np.ndarray:
        """Initialize the FMU (again) at t = 0 with inputs ``u0`` and return the outputs.

        Parameters
        ----------
        u0 : array (n_u,), optional
            Inputs (the FMU's units); default the start values.

        Returns
        -------
        array (n_y,)
        """
        u0 = self._u_start.copy() if u0 is None else np.asarray(u0, dtype=float).reshape(-1)
        if self._started:
            self._inst.reset()
        if self._start:
            self._set(self._start.keys(), self._start.values())
        if self._u_vr:
            self._set(self._u_vr, u0)
        if self._v2:
            self._inst.setupExperiment(startTime=0.0)
            self._inst.enterInitializationMode()
        else:
            self._inst.enterInitializationMode(startTime=0.0)
        self._inst.exitInitializationMode()
        self._initialized = self._started = True
        self._k, self.time = 0, 0.0
        self._discrete_iteration()
        return self._get(self._y_vr)

    def step(self, u) -> np.ndarray:
        """Hold ``u`` for one sample period (``substeps`` RK4 steps) and return the outputs.

        Parameters
        ----------
        u : array (n_u,)
            Inputs (the FMU's units).

        Returns
        -------
        array (n_y,)
        """
        if not self._initialized:
            raise RuntimeError("MESimulator.step: call reset() first")
        u = np.asarray(u, dtype=float).reshape(-1)
        if self._u_vr:
            self._set(self._u_vr, u)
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
        self._k += 1
        self.time = self._k * self.dt
        return self._get(self._y_vr)

    def close(self) -> None:
        """Free the instance and remove the extracted files."""
        if self._inst is not None:
            try:
                if self._initialized:
                    self._inst.terminate()
            except Exception:  # noqa: BLE001, S110 - closing anyway, as FMUSimulator.close does
                pass
            finally:
                self._inst.freeInstance()
                self._inst = None
                shutil.rmtree(self._dir, ignore_errors=True)
