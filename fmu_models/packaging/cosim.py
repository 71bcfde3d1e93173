"""Run any Co-Simulation or Model-Exchange FMU with FMPy and keep the result as a trajectory.

:func:`run_fmu` simulates one FMU (ours or anyone's) under an input signal and returns a
:class:`CosimResult`; :func:`write_cosim_result` stores it as a D1 trajectory file
(:func:`fmu_models.dataset_writers.write_trajectories_file`), so data sets and evaluations can be
made from FMUs like from any native simulator.

State columns: for an anchortools FMU the plant state ``x`` (the output variables before the
inputs); for another FMU every output variable, or its continuous states if it has no outputs,
unless ``state_names`` selects them.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.fmi3 import FMU3Model, FMU3Slave

from ..dataset_writers import write_trajectories_file
from ..layout import StateLayout
from .extraction import extracted
from .guard import FMUCallError, release
from .instance import FMUInstance, open_guarded

__all__ = ["CosimResult", "FMUSimulator", "run_fmu", "read_input_csv", "read_fmu_description", "check_run",
           "fmu_state_names", "write_cosim_result", "MAX_SAMPLES"]


@dataclass(frozen=True)
class CosimResult:
    """Outcome of :func:`run_fmu`.

    Parameters
    ----------
    time : array (T,)
        Output times (s), time[0] = start time, time[-1] = stop time.
    x : array (T, n_x)
        State (output) columns named by ``state_names``.
    u : array (T, n_u)
        The inputs as applied at each output time (zero columns if the FMU has none).
    state_names : tuple of str
        FMU variable names of the columns of ``x``.
    input_names : tuple of str
        FMU variable names of the columns of ``u``.
    outputs : dict, default={}
        Every recorded variable name -> array (T,).
    info : dict, default={}
        FMU metadata: ``model_name``, ``fmi_version``, ``kind``, ``token``, ``fmu``.
    """

    time: np.ndarray
    x: np.ndarray
    u: np.ndarray
    state_names: tuple
    input_names: tuple
    outputs: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def _variables(md):
    return list(md.modelVariables)


def fmu_state_names(md) -> tuple:
    """Default state columns of a model description (see the module docstring).

    Parameters
    ----------
    md : fmpy.model_description.ModelDescription
        The FMU's model description (:func:`fmpy.read_model_description`).

    Returns
    -------
    tuple of str
        Variable names.
    """
    vs = _variables(md)
    outs = [v for v in vs if v.causality == "output"]
    if "anchortools" in (md.generationTool or ""):
        first_in = min((v.valueReference for v in vs if v.causality in ("input", "parameter")), default=None)
        if first_in is not None:
            outs = [v for v in outs if v.valueReference < first_in]
    if not outs:  # no outputs (e.g. a Model-Exchange FMU with local states): its continuous states
        outs = [d.variable.derivative for d in (md.derivatives or []) if d.variable.derivative is not None]
    return tuple(v.name for v in outs)


def read_input_csv(path, input_names) -> np.ndarray:
    """A structured array (``time`` + input columns) from a CSV with a header row.

    The header names the columns (``time`` first, then FMU input names, optionally quoted);
    every row has one number per column, all finite, and times must be non-decreasing. A
    problem is a ValueError naming the file, the line and the column.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    input_names : collection of str
        The FMU's input names; other columns are an error.

    Returns
    -------
    structured array (n_rows,)
        Fields ``time`` (s) and one per input column.
    """
    path = Path(path)
    raw = path.read_bytes()
    if b"\0" in raw:
        raise ValueError(f"{path}: not a text CSV file (it holds NUL bytes: a binary file?)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text CSV file (byte {exc.start} is not UTF-8)") from None
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    if len(lines) < 2:
        raise ValueError(f"{path}: an input CSV needs a header and at least one row")
    header = [h.strip().strip('"') for h in lines[0][1].split(",")]
    if header[0] != "time":
        raise ValueError(f"{path}: the first column must be 'time', got {header[0]!r}")
    unknown = [h for h in header[1:] if h not in input_names]
    if unknown:
        raise ValueError(f"{path}: columns {unknown} are not inputs of the FMU (inputs: {list(input_names)})")
    if len(set(header)) != len(header):
        raise ValueError(f"{path}: a column is named twice in the header {header}")
    data = np.empty((len(lines) - 1, len(header)))
    for row, (n, ln) in enumerate(lines[1:]):
        values = ln.split(",")
        if len(values) != len(header):
            raise ValueError(f"{path} line {n}: {len(values)} values, the header has {len(header)} columns")
        for j, v in enumerate(values):
            try:
                data[row, j] = float(v)
            except ValueError:
                raise ValueError(f"{path} line {n}, column {header[j]!r}: {v.strip()!r} is not a number") from None
            if not np.isfinite(data[row, j]):
                raise ValueError(f"{path} line {n}, column {header[j]!r}: {v.strip()!r} is not finite")
        if row and data[row, 0] < data[row - 1, 0]:
            raise ValueError(f"{path} line {n}: time {float(data[row, 0])!r} s is before the previous row's "
                             f"{float(data[row - 1, 0])!r} s")
    sig = np.zeros(data.shape[0], dtype=[(h, float) for h in header])
    for i, h in enumerate(header):
        sig[h] = data[:, i]
    return sig


#: At most this many output samples per run: the result is held in memory (a memory guard
#: against a tiny output interval).
MAX_SAMPLES = 2_000_000


def read_fmu_description(fmu):
    """The model description of ``fmu``, or a one-line error if the file is not an FMU.

    Parameters
    ----------
    fmu : str or Path

    Returns
    -------
    fmpy.model_description.ModelDescription

    Raises
    ------
    FileNotFoundError
        If there is no file.
    ValueError
        If the file is not a readable FMU (a text file, a truncated download, a zip archive
        without ``modelDescription.xml``, an invalid description).
    """
    path = Path(fmu)
    if not path.is_file():
        raise FileNotFoundError(f"no FMU file at {path}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not an FMU (not a zip archive: a text file or a truncated download?)")
    try:
        with zipfile.ZipFile(path) as z:
            if "modelDescription.xml" not in z.namelist():
                raise ValueError(f"{path} is not an FMU (the archive has no modelDescription.xml)")
            bad = z.testzip()
        if bad is not None:
            raise ValueError(f"{path} is a damaged FMU (entry {bad} fails its checksum)")
        return fmpy.read_model_description(str(path))
    except ValueError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as exc:
        raise ValueError(f"{path} is a damaged FMU ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for invalid descriptions
        raise ValueError(f"{path}: invalid modelDescription.xml ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None


def _multiple(a: float, b: float) -> int | None:
    """``a / b`` if it is a whole number (to 1e-9 relative), else None."""
    k = round(a / b)
    return int(k) if k >= 1 and abs(k * b - a) <= 1e-9 * max(abs(a), abs(b)) else None


def check_run(md, *, start_time: float, stop_time: float, output_interval: float | None, start_values: dict) -> int:
    """Check a run before it starts; return its number of output intervals.

    Stop time after the start time, a positive output interval that divides the run (a
    trajectory has one sample period) and, for an anchortools FMU, is a multiple of its fixed
    sample period; at most :data:`MAX_SAMPLES` samples; start values only for variables of
    the FMU.

    Parameters
    ----------
    md : fmpy.model_description.ModelDescription
    start_time, stop_time : float
        Seconds.
    output_interval : float or None
        Seconds (None: FMPy's default, the stop time / 500).
    start_values : dict
        Variable name -> value.

    Returns
    -------
    int
        Number of output intervals.

    Raises
    ------
    ValueError
        One line saying what is wrong and what would do.
    """
    for name, v in (("start time", start_time), ("stop time", stop_time)):
        if not np.isfinite(v):
            raise ValueError(f"the {name} must be a finite number of seconds, got {v!r}")
    if stop_time <= start_time:
        raise ValueError(f"the stop time ({stop_time!r} s) must be after the start time ({start_time!r} s)")
    exp = md.defaultExperiment
    period = float(exp.stepSize) if exp is not None and exp.stepSize is not None else None
    fixed = period is not None and "anchortools" in (md.generationTool or "")
    if output_interval is None:
        output_interval = period if period is not None else (stop_time - start_time) / 500
    if not (np.isfinite(output_interval) and output_interval > 0):
        raise ValueError(f"the output interval must be a positive number of seconds, got {output_interval!r}")
    if fixed and _multiple(output_interval, period) is None:
        raise ValueError(f"the output interval {output_interval!r} s is not a multiple of the FMU's sample period "
                         f"{period!r} s (it steps with that period only)")
    n = _multiple(stop_time - start_time, output_interval)
    if n is None:
        k = max(1, math.floor((stop_time - start_time) / output_interval))
        unit = "the FMU's sample period" if fixed and output_interval == period else "the output interval"
        raise ValueError(f"the run from {start_time!r} s to {stop_time!r} s is not a whole number of {unit} "
                         f"{output_interval!r} s (a trajectory has one sample period): use a stop time of "
                         f"{start_time + k * output_interval:.10g} or {start_time + (k + 1) * output_interval:.10g} s")
    if n + 1 > MAX_SAMPLES:
        raise ValueError(f"the run would record {n + 1} samples ({stop_time - start_time!r} s / {output_interval!r} s; "
                         f"at most {MAX_SAMPLES}): use a longer output interval or a shorter run")
    names = {v.name: v for v in _variables(md)}
    unknown = [k for k in start_values if k not in names]
    if unknown:
        settable = [v.name for v in _variables(md) if v.causality in ("parameter", "input")
                    or (v.causality != "independent" and v.initial in (None, "exact") and v.start is not None)]
        shown = ", ".join(settable[:12]) + (", ..." if len(settable) > 12 else "")
        raise ValueError(f"the FMU has no variable {unknown[0]!r} to set (settable: {shown})")
    return n


def run_fmu(fmu, *, stop_time: float | None = None, output_interval: float | None = None, input_signal=None,
            start_values: dict | None = None, state_names=None, start_time: float = 0.0) -> CosimResult:
    """Simulate ``fmu`` with :func:`fmpy.simulate_fmu`.

    Parameters
    ----------
    fmu : path
        A ``.fmu`` file (Co-Simulation preferred when it supports both).
    stop_time, output_interval : float, optional
        Defaults from the FMU's DefaultExperiment (stepSize for the interval).
    input_signal : structured array, optional
        ``time`` plus input columns (see :func:`read_input_csv`); inputs not given keep their
        start values.
    start_values : dict, optional
        Variable name -> start value (parameters, start states, inputs).
    state_names : sequence of str, optional
        State columns (default :func:`fmu_state_names`).
    start_time : float, default=0.0
        Start time (s).

    Returns
    -------
    CosimResult

    Raises
    ------
    ValueError
        If the file is not an FMU or the run is not possible (:func:`check_run`), before
        anything is simulated.
    RuntimeError
        If the simulation stops before ``stop_time`` (a Discard of an FMI 2 FMU makes FMPy
        return a truncated result without raising).
    """
    fmu = str(fmu)
    md = read_fmu_description(fmu)
    kind = "cs" if md.coSimulation is not None else "me"
    exp = md.defaultExperiment
    if stop_time is None:
        stop_time = float(exp.stopTime) if exp is not None and exp.stopTime is not None else 1.0
    if output_interval is None and exp is not None and exp.stepSize is not None:
        output_interval = float(exp.stepSize)
    n = check_run(md, start_time=float(start_time), stop_time=float(stop_time), output_interval=output_interval,
                  start_values=dict(start_values or {}))
    if output_interval is None:
        output_interval = (stop_time - start_time) / n
    names = {v.name for v in _variables(md)}
    states = tuple(state_names) if state_names is not None else fmu_state_names(md)
    missing = [n for n in states if n not in names]
    if missing:
        raise ValueError(f"{fmu}: no variables {missing}")
    inputs = tuple(v.name for v in _variables(md) if v.causality == "input")
    extra = tuple(v.name for v in _variables(md) if v.causality == "output" and v.name not in states)
    # FMPy simulates an instance made here: extracted into this process's folder (removed on
    # success, on error, at exit, or after a kill by the next process) and guarded (every call
    # follows the FMI state machine; a failure is a one-line FMUCallError naming the FMU).
    with extracted(fmu) as unzipdir:
        classes = (FMU2Slave, FMU3Slave) if kind == "cs" else (FMU2Model, FMU3Model)
        inst, g = open_guarded(Path(fmu), md, md.coSimulation if kind == "cs" else md.modelExchange, unzipdir,
                               classes, Path(fmu).stem)
        try:
            res = fmpy.simulate_fmu(
                str(unzipdir), start_time=start_time, stop_time=stop_time, output_interval=output_interval,
                fmi_type="CoSimulation" if kind == "cs" else "ModelExchange", model_description=md,
                fmu_instance=inst, input=input_signal, start_values=dict(start_values or {}),
                output=list(states + inputs + extra),
            )
        except FMUCallError:
            raise
        except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions (e.g. an early return)
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise RuntimeError(f"{Path(fmu).name}: the simulation failed ({msg})") from None
        finally:
            release(inst, g)
    t = np.asarray(res["time"], dtype=float)
    if t.size == 0 or not np.isclose(t[-1], stop_time, rtol=0, atol=1e-9 * max(1.0, abs(stop_time))):
        raise RuntimeError(f"{fmu}: the simulation stopped at t = {t[-1] if t.size else start_time} s before the "
                           f"stop time {stop_time} s (the FMU discarded a step; see its log)")
    x = np.column_stack([res[n] for n in states]) if states else np.zeros((t.size, 0))
    # u[k] must be the input acting from t_k on (the D1 convention). FMPy records each sample after
    # the step that ends there, i.e. with the input of the interval before it, so the applied
    # values are re-evaluated from the signal the way FMPy applies them (linear interpolation
    # at communication points); inputs without a signal keep their initial value.
    cols = []
    for n in inputs:
        if input_signal is not None and n in input_signal.dtype.names:
            cols.append(np.interp(t, input_signal["time"], input_signal[n]))
        else:
            cols.append(np.full(t.size, float(res[n][0])))
    u = np.column_stack(cols) if inputs else np.zeros((t.size, 0))
    info = {"model_name": md.modelName, "fmi_version": md.fmiVersion, "kind": kind,
            "token": md.guid, "fmu": Path(fmu).name}
    return CosimResult(time=t, x=x, u=u, state_names=states, input_names=inputs,
                       outputs={n: np.asarray(res[n], dtype=float) for n in states + inputs + extra}, info=info)


def write_cosim_result(result: CosimResult, path, start_values: dict | None = None) -> Path:
    """Store ``result`` as a one-trajectory D1 file (x (1, T, n_x), u (1, T, n_u), dt).

    The sample period is the (uniform) output interval; the file's ``plant`` attribute names
    the FMU, its variables and the start values, and a 144-state arm result gets the Cosserat
    layout.

    Parameters
    ----------
    result : CosimResult
        A result with uniform output times and at least one state column.
    path : str or Path
        Output file (parent folders are created).
    start_values : dict, optional
        Start values used for the run, stored in the file's ``plant`` attribute.

    Returns
    -------
    Path
    """
    t = result.time
    dts = np.diff(t)
    if dts.size == 0 or not np.allclose(dts, dts[0], rtol=1e-9, atol=0):
        raise ValueError("write_cosim_result: the output times are not uniform; a trajectory needs one sample period")
    if result.x.shape[1] == 0:
        raise ValueError("write_cosim_result: the FMU result has no state columns")
    u = result.u if result.u.shape[1] else np.zeros((t.size, 1))
    if result.x.shape[1] == 144 and result.info.get("model_name") == "continuum_arm":
        layout = StateLayout.cosserat(6, float((start_values or {}).get("length", 0.4)))
    else:
        layout = StateLayout.flat(result.x.shape[1], result.state_names)
    attrs = {
        "layout": layout.to_dict(),
        "plant": {"source": "fmu", **result.info, "state_names": list(result.state_names),
                  "input_names": list(result.input_names) or ["(none: zero column)"],
                  "start_values": {k: float(v) for k, v in (start_values or {}).items()}},
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_trajectories_file(path, result.x[None], u[None], float(dts[0]), attrs=attrs)
    return path


class FMUSimulator(FMUInstance):
    """A Co-Simulation FMU behind the one-sample API of :meth:`fmu_models.rod.ContinuumArm.step`,
    for closed loops: ``reset(u0) -> x``, ``step(u) -> x``, ``close()``.

    One FMPy instance (FMI 2 or 3 Co-Simulation) is kept; each :meth:`step` sets the inputs and
    calls doStep over one sample period ``dt`` (the model description's default step size).
    ``x`` is the state columns of :func:`fmu_state_names` (the 144 states of the arm FMU). The
    lifecycle is :class:`~fmu_models.packaging.instance.FMUInstance`'s; inputs outside the
    declared bounds are refused, and a failed doStep is a :class:`fmu_models.PlantStepError`
    (call :meth:`reset` to go on).

    Parameters
    ----------
    fmu : path
        The FMU file.
    start_values : dict, optional
        Parameter name -> value, set before every initialization.
    state_names : sequence of str, optional
        The variables returned as ``x``; default :func:`fmu_state_names`.
    step_size : float, optional
        Sample period (s); default the model description's default step size.

    Attributes
    ----------
    dt : float
        Sample period (s).
    u_min, u_max : array (n_u,)
        Input bounds from the model description (-inf / +inf where none are declared).
    state_names, input_names : tuple of str
    """

    _fmpy_classes = (FMU2Slave, FMU3Slave)

    def __init__(self, fmu, start_values: dict | None = None, state_names=None, step_size: float | None = None):
        fmu = Path(fmu)
        md = read_fmu_description(fmu)
        if md.coSimulation is None:
            raise ValueError(f"FMUSimulator: {fmu} has no Co-Simulation interface")
        inputs = [v for v in md.modelVariables if v.causality == "input"]
        self.u_min = np.array([float(v.min) if v.min is not None else -np.inf for v in inputs])
        self.u_max = np.array([float(v.max) if v.max is not None else np.inf for v in inputs])
        super().__init__(fmu, md, md.coSimulation, fmu_state_names(md) if state_names is None else state_names,
                         inputs, start_values, step_size)

    def _check_u(self, u, what="u") -> np.ndarray:
        """``u`` as finite numbers within the declared bounds (to 1e-9 relative, then clipped)."""
        u = super()._check_u(u, what)
        tol = 1e-9 * np.maximum(np.abs(np.where(np.isfinite(self.u_min), self.u_min, 0)),
                                np.abs(np.where(np.isfinite(self.u_max), self.u_max, 0)))
        bad = (u < self.u_min - tol) | (u > self.u_max + tol)
        if bad.any():
            j = int(np.argmax(bad))
            raise ValueError(f"FMUSimulator: {what}[{j}] = {float(u[j])!r} is outside "
                             f"[{float(self.u_min[j])!r}, {float(self.u_max[j])!r}]")
        return np.clip(u, self.u_min, self.u_max)

    def _advance(self, u: np.ndarray) -> None:
        """One doStep over ``dt``. A failed doStep (Discard, Error) is turned into a
        :class:`fmu_models.PlantStepError` by :meth:`step`, after which :meth:`reset` goes on;
        an FMI 3 FMU that asks to terminate or returns early is a ValueError."""
        out = self._inst.doStep(currentCommunicationPoint=self.time, communicationStepSize=self.dt)
        if not self._v2:
            _, terminate, early, last = out
            if terminate or early:
                raise ValueError(f"{self.fmu.name} {'asked to terminate the simulation' if terminate else 'returned early'}"
                                 f" at t = {float(last)!r} s (sample {self._k}, t = {self.time!r} s)")
