"""One instantiated FMU behind a one-sample API: the part both simulators share.

:class:`FMUInstance` holds the lifecycle of an FMPy instance (FMI 2 or 3) that is (re)initialised
at t = 0 and advanced one sample period ``dt`` (the model description's default step size) at a
time: extraction, value references of the named outputs and inputs, start values, ``reset(u0) ->
x``, ``step(u) -> x``, ``close()`` and the context-manager protocol. How one sample is advanced is
the subclass's :meth:`FMUInstance._advance`:

* :class:`fmu_models.packaging.cosim.FMUSimulator` -- Co-Simulation, the FMU steps itself (doStep);
* :class:`fmu_models.packaging.me_simulator.MESimulator` -- Model Exchange, RK4 here.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from fmpy import extract

__all__ = ["FMUInstance"]


class FMUInstance:
    """An instantiated FMU with named outputs ``x`` and real inputs ``u`` (module docstring).

    Subclasses read and check the model description, then call this ``__init__``; they set
    :attr:`_fmpy_classes` and implement :meth:`_advance`.

    Parameters
    ----------
    fmu : Path
        The FMU file.
    md : fmpy.model_description.ModelDescription
        Its model description.
    interface : fmpy.model_description.CoSimulation or ModelExchange
        The interface to instantiate (its ``modelIdentifier`` names the binary).
    state_names : sequence of str
        The variables returned by :meth:`reset` and :meth:`step`.
    inputs : list of fmpy.model_description.ScalarVariable
        The inputs set by :meth:`reset` and :meth:`step`, in this order.
    start_values : dict, optional
        Parameter name -> value, set before every initialization.

    Attributes
    ----------
    dt : float
        Sample period (s).
    time : float
        Time of the current sample (s).
    state_names, input_names : tuple of str
    """

    #: The FMPy classes for FMI 2 and FMI 3, e.g. ``(FMU2Slave, FMU3Slave)``.
    _fmpy_classes: tuple

    def __init__(self, fmu: Path, md, interface, state_names, inputs, start_values: dict | None = None):
        self.fmu = fmu
        self._md, self._v2 = md, md.fmiVersion == "2.0"
        byname = {v.name: v for v in md.modelVariables}
        self.state_names = tuple(state_names)
        self.input_names = tuple(v.name for v in inputs)
        self._x_vr = [byname[n].valueReference for n in self.state_names]
        self._u_vr = [v.valueReference for v in inputs]
        self._u_start = np.array([float(v.start) if v.start is not None else 0.0 for v in inputs])
        self._start = {byname[k].valueReference: float(val) for k, val in (start_values or {}).items()}
        exp = md.defaultExperiment
        if exp is None or exp.stepSize is None:
            raise ValueError(f"{type(self).__name__}: {self.fmu} declares no default step size")
        self.dt = float(exp.stepSize)
        self._dir = extract(str(self.fmu))
        cls = self._fmpy_classes[0 if self._v2 else 1]
        self._inst = cls(guid=md.guid, unzipDirectory=self._dir, modelIdentifier=interface.modelIdentifier,
                         instanceName=type(self).__name__)
        self._inst.instantiate()
        self._initialized = self._started = False
        self._k, self.time = 0, 0.0

    @property
    def u_start(self) -> np.ndarray:
        """The inputs' start values, array (n_u,) in the FMU's units (0 where none is declared):
        what :meth:`reset` applies without ``u0``. A copy."""
        return self._u_start.copy()

    def _md_vr(self, name: str) -> int:
        return next(v.valueReference for v in self._md.modelVariables if v.name == name)

    def set_parameters(self, values: dict) -> None:
        """Set (tunable) parameters by name now, e.g. between steps.

        Parameters
        ----------
        values : dict
            FMU parameter name -> value (the parameter's unit).
        """
        self._set([self._md_vr(k) for k in values], list(values.values()))

    # FMI 2 / 3 differences
    def _set(self, vrs, vals):
        (self._inst.setReal if self._v2 else self._inst.setFloat64)(list(vrs), [float(v) for v in vals])

    def _get(self, vrs) -> np.ndarray:
        return np.array((self._inst.getReal if self._v2 else self._inst.getFloat64)(list(vrs)), dtype=float)

    def _check_u(self, u, what="u") -> np.ndarray:
        """``u`` as n_u finite numbers, or a one-line ValueError."""
        u = np.array(u, dtype=float).reshape(-1)
        if u.shape != (len(self._u_vr),) or not np.isfinite(u).all():
            raise ValueError(f"{type(self).__name__}: {what} must be {len(self._u_vr)} finite numbers, got {u!r}")
        return u

    def reset(self, u0=None) -> np.ndarray:
        """Initialize the FMU (again) with start inputs ``u0`` (default: the start values) at
        t = 0 and return its state x at t_0.

        Parameters
        ----------
        u0 : array (n_u,), optional
            Start inputs (physical units).

        Returns
        -------
        array (n_x,)
        """
        u0 = self._u_start.copy() if u0 is None else self._check_u(u0, "u0")
        if self._started:
            self._inst.reset()
        if self._start:
            self._set(self._start.keys(), self._start.values())
        if len(self._u_vr):
            self._set(self._u_vr, u0)
        if self._v2:
            self._inst.setupExperiment(startTime=0.0)
            self._inst.enterInitializationMode()
        else:
            self._inst.enterInitializationMode(startTime=0.0)
        self._inst.exitInitializationMode()
        self._initialized = self._started = True
        self._k, self.time = 0, 0.0
        self._after_initialization()
        return self._get(self._x_vr)

    def _after_initialization(self) -> None:
        """Called by :meth:`reset` after exitInitializationMode (nothing to do by default)."""

    def step(self, u) -> np.ndarray:
        """Hold ``u`` for one sample period and return the state at the next sample.

        Parameters
        ----------
        u : array (n_u,)
            Inputs (physical units); :class:`~fmu_models.packaging.cosim.FMUSimulator` requires
            them within the FMU's declared bounds.

        Returns
        -------
        array (n_x,)

        Raises
        ------
        RuntimeError
            Before the first :meth:`reset`.
        fmu_models.PlantStepError, ValueError
            If the sample fails: see the subclass.
        """
        if not self._initialized:
            raise RuntimeError(f"{type(self).__name__}.step: call reset() first")
        u = self._check_u(u)
        if len(self._u_vr):
            self._set(self._u_vr, u)
        self._advance(u)
        self._k += 1
        self.time = self._k * self.dt
        return self._get(self._x_vr)

    def _advance(self, u: np.ndarray) -> None:
        """Advance the instance from ``self.time`` by ``self.dt`` with the inputs ``u`` (already set)."""
        raise NotImplementedError

    def close(self) -> None:
        """Free the instance and remove the extracted files."""
        if self._inst is not None:
            try:
                if self._initialized:
                    self._inst.terminate()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
            finally:
                self._inst.freeInstance()
                self._inst = None
                shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
