"""One instantiated FMU behind a one-sample API: the part both simulators share.

:class:`FMUInstance` holds the lifecycle of an FMPy instance (FMI 2 or 3) that is (re)initialised
at t = 0 and advanced one sample period ``dt`` (the model description's default step size) at a
time: extraction, value references of the named outputs and inputs, start values, ``reset(u0) ->
x``, ``step(u) -> x``, ``close()`` and the context-manager protocol. How one sample is advanced is
the subclass's :meth:`FMUInstance._advance`:

* :class:`fmu_models.packaging.cosim.FMUSimulator` -- Co-Simulation, the FMU steps itself (doStep);
* :class:`fmu_models.packaging.me_simulator.MESimulator` -- Model Exchange, RK4 here.

Every FMI call goes through a :class:`~fmu_models.packaging.guard.CallGuard`, which follows the
standard's state machine on every path: a failed call is a one-line
:class:`~fmu_models.packaging.guard.FMUCallError` naming the FMU file, the call and the status
(:class:`~fmu_models.packaging.guard.FMUFatalError` for Fatal), and :meth:`FMUInstance.close`
makes only the calls the instance's state allows (after Fatal none). The FMU is extracted into
this process's folder of :mod:`fmu_models.packaging.extraction`, removed by :meth:`close`, at
exit, or (after a kill) by the next process.

For a watchdog (an FMI call cannot be interrupted: a hung FMU needs its process killed):
:attr:`FMUInstance.call_in_progress` (the FMI call running and for how long, readable from
another thread) and :attr:`FMUInstance.nominal_step_time` (the median wall time of a sample).
"""

from __future__ import annotations

import os
import shutil
import time
from collections import deque
from pathlib import Path

import numpy as np

from ..rod.arm import PlantStepError
from .extraction import extract_fmu, register_for_exit
from .guard import FMUCallError, FMUFatalError, guard, release

__all__ = ["FMUInstance", "open_guarded"]


def open_guarded(fmu: Path, md, interface, unzipdir, classes: tuple, instance_name: str):
    """Load the FMU's library from ``unzipdir``, guard the instance and instantiate it.

    Parameters
    ----------
    fmu : Path
        The FMU file (for messages).
    md : fmpy.model_description.ModelDescription
    interface : fmpy.model_description.CoSimulation or ModelExchange
    unzipdir : path
        The extracted FMU.
    classes : tuple
        The FMPy classes for FMI 2 and FMI 3, e.g. ``(FMU2Slave, FMU3Slave)``.
    instance_name : str

    Returns
    -------
    (FMPy instance, fmu_models.packaging.guard.CallGuard)

    Raises
    ------
    ValueError
        If the library cannot be loaded (one line naming the FMU).
    fmu_models.packaging.guard.FMUCallError
        If instantiation fails; nothing is left loaded.
    """
    cls = classes[0 if md.fmiVersion == "2.0" else 1]
    try:
        raw = cls(guid=md.guid, unzipDirectory=str(unzipdir), modelIdentifier=interface.modelIdentifier,
                  instanceName=instance_name)
    except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions (no binary for this platform...)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{Path(fmu).name} failed to instantiate: cannot load its binary ({msg})") from None
    try:
        g = guard(raw, fmu, md)
    except BaseException:
        raw.freeLibrary()
        raise
    try:
        raw.instantiate()
    except BaseException:
        release(raw, g)
        raise
    return raw, g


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
    step_size : float, optional
        Sample period (s); default the model description's default step size (required when
        it declares none).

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

    def __init__(self, fmu: Path, md, interface, state_names, inputs, start_values: dict | None = None,
                 step_size: float | None = None):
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
        if step_size is None and (exp is None or exp.stepSize is None):
            raise ValueError(f"{type(self).__name__}: {self.fmu} declares no default step size (give step_size)")
        self.dt = float(exp.stepSize if step_size is None else step_size)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"{type(self).__name__}: step size must be > 0 s, got {self.dt!r}")
        self._pid = os.getpid()
        self._initialized = False
        self._k, self.time = 0, 0.0
        self._step_times: deque = deque(maxlen=256)
        self._dir = extract_fmu(self.fmu)
        try:
            self._inst, self._guard = open_guarded(self.fmu, md, interface, self._dir, self._fmpy_classes,
                                                   type(self).__name__)
        except BaseException:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None
            raise
        register_for_exit(self)

    @property
    def state(self) -> str:
        """The instance's state in the FMI state machine (:mod:`fmu_models.packaging.guard`), or
        ``"closed"``."""
        return self._guard.state if self._inst is not None else "closed"

    @property
    def call_in_progress(self):
        """``(FMI function, seconds running)`` of the call in progress, or None: for a watchdog
        thread (an FMI call releases the GIL; it cannot be interrupted)."""
        return self._guard.call_in_progress if self._inst is not None else None

    @property
    def nominal_step_time(self) -> float | None:
        """Median wall time (s) of the last (up to 256) successful :meth:`step` calls, None before
        the first: the basis of a per-step time limit."""
        return float(np.median(self._step_times)) if self._step_times else None

    def _check_open(self, what: str) -> None:
        if self._inst is None:
            raise RuntimeError(f"{type(self).__name__}.{what}: the instance is closed ({self.fmu.name})")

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
        self._check_open("reset")
        self._initialized = False
        g = self._guard
        if g.mode != "instantiated" or g.failure is not None:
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
        self._k, self.time = 0, 0.0
        self._after_initialization()
        x = self._get(self._x_vr)
        self._initialized = True
        return x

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
            Before the first :meth:`reset`, and after a failed one.
        fmu_models.PlantStepError
            If an FMI call of the sample fails with Discard or Error (one line naming the FMU file,
            the call and the status; :meth:`reset` goes on).
        fmu_models.packaging.guard.FMUFatalError
            If the FMU returned Fatal (now or before): it cannot be used again in this process.
        ValueError
            See the subclass.
        """
        self._check_open("step")
        name = type(self).__name__
        if self._guard.failure == "fatal" or not self._guard.allowed(f"fmi{2 if self._v2 else 3}Reset"):
            raise self._guard.refusal(f"{name}.step")
        if not self._initialized:
            raise RuntimeError(f"{name}.step: call reset() first")
        u = self._check_u(u)
        t0 = time.perf_counter()
        try:
            if len(self._u_vr):
                self._set(self._u_vr, u)
            self._advance(u)
            self._k += 1
            self.time = self._k * self.dt
            x = self._get(self._x_vr)
        except FMUFatalError:
            self._initialized = False
            raise
        except FMUCallError as exc:
            self._initialized = False
            raise PlantStepError(f"{name}.step: sample {self._k} (t = {self.time!r} s) failed: {exc} "
                                 f"(u = {u.tolist()!r})", self._k, float("nan"), u) from exc
        except BaseException:
            self._initialized = False
            raise
        self._step_times.append(time.perf_counter() - t0)
        return x

    def _advance(self, u: np.ndarray) -> None:
        """Advance the instance from ``self.time`` by ``self.dt`` with the inputs ``u`` (already set)."""
        raise NotImplementedError

    def close(self) -> None:
        """End the instance with only the calls its state allows (terminate if initialized, free
        unless it returned Fatal: :func:`fmu_models.packaging.guard.release`) and remove the
        extracted files. Idempotent; never raises. In a forked child that inherited the instance
        nothing is called or removed (they are the parent's)."""
        inst, self._inst = getattr(self, "_inst", None), None
        folder, self._dir = getattr(self, "_dir", None), None
        if getattr(self, "_pid", os.getpid()) != os.getpid():
            return
        self._initialized = False
        if inst is not None:
            release(inst, self._guard)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
