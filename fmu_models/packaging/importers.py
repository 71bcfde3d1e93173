"""Second, independent FMU importers, each run in a child process (a crash there cannot take
the caller down; libcosim segfaults on FMI 3 FMUs).

:func:`run_c_master` runs an FMI 2.0 Co-Simulation FMU with the project's minimal pure-C master
(``c/master_fmi2.c``: dlopen + the FMI call sequence, no Python in the host), compiled once per
process.

:func:`run_libcosim` drives an FMI 2.0 Co-Simulation FMU with libcosim (the C++ co-simulation
library of the Open Simulation Platform, through the ``libcosimpy`` wheel), at a fixed step,
with per-step input overrides, and returns the recorded variables.

:func:`run_container` wraps a Co-Simulation FMU (FMI 2 or 3) into an FMU container of
fmu-manipulation-toolbox (``fmucontainer``, whose own C runtime is then the importer of our FMU)
and runs the container with FMPy in a child process.

Child entry points: ``python -m fmu_models.packaging.importers libcosim|container`` reading a
JSON job from stdin and writing a JSON result to stdout.
"""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import fmpy

from ..compile_cache import find_compiler
from .build import C_DIR, fmi_headers_dir

import numpy as np

__all__ = ["run_libcosim", "libcosim_available", "run_c_master", "c_master", "run_container", "fmucontainer_exe"]


def libcosim_available() -> bool:
    """libcosimpy can be imported (checked in a child process)."""
    proc = subprocess.run([sys.executable, "-c", "import libcosimpy.CosimExecution"], capture_output=True)
    return proc.returncode == 0


def run_libcosim(fmu, step_size: float, n_steps: int, record, inputs=None, start_values=None,
                 timeout: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """Simulate with libcosim in a child process.

    Parameters
    ----------
    fmu : path
        FMI 2.0 Co-Simulation FMU.
    step_size : float
        Fixed step (s); libcosim counts time in integer nanoseconds.
    n_steps : int
        Number of steps; the run ends at ``n_steps * step_size`` (s).
    record : sequence of str
        Real variables to record after every step (not after initialization: libcosim
        overrides inputs only from the first step on).
    inputs : dict name -> array (n_steps,), optional
        Values overridden before each step k (``inputs[name][k]`` holds over
        ``[k, k + 1) * step_size``), in the variables' units.
    start_values : dict name -> float, optional
        Initial values set before initialization (units of the variables).
    timeout : float
        Wall-time limit of the child process (s, default 120); ``subprocess.TimeoutExpired``
        when exceeded.

    Returns
    -------
    time : array (n_steps,) s
        ``(k + 1) * step_size`` for k = 0 .. n_steps - 1.
    values : array (n_steps, len(record))
        The recorded variables after each step, columns in ``record`` order.

    Raises
    ------
    RuntimeError
        If the child fails (e.g. a variable not in the FMU, a failed step); with its stderr.
    """
    job = {"fmu": str(Path(fmu).resolve()), "step_ns": int(round(step_size * 1e9)), "n_steps": int(n_steps),
           "record": list(record), "inputs": {k: [float(v) for v in np.asarray(a).ravel()] for k, a in (inputs or {}).items()},
           "start_values": {k: float(v) for k, v in (start_values or {}).items()}}
    proc = subprocess.run([sys.executable, "-m", "fmu_models.packaging.importers", "libcosim"], input=json.dumps(job),
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"libcosim child failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return np.asarray(out["time"], dtype=float), np.asarray(out["values"], dtype=float)


@functools.lru_cache(maxsize=None)
def c_master() -> Path:
    """Path of the compiled C master (built once per process into a temporary folder)."""
    cc = find_compiler()
    if cc is None:
        raise RuntimeError("the C master needs a C compiler: none found (set $CC)")
    out = Path(tempfile.mkdtemp(prefix="anchortools_c_master_")) / "master_fmi2"
    cmd = [cc, "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-O2", "-Wall", "-Wextra", "-Werror",
           "-I", str(fmi_headers_dir()), str(C_DIR / "master_fmi2.c"), "-o", str(out), "-ldl"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"building the C master failed:\n{proc.stderr[-3000:]}")
    return out


def run_c_master(fmu, step_size: float, n_steps: int, record, start_values=None, inputs=None, quiet: bool = False,
                 timeout: float = 300.0) -> tuple[np.ndarray, np.ndarray]:
    """Simulate an FMI 2.0 CS FMU with the C master.

    ``inputs``: dict name -> array (n_steps,), value k set before step k (else inputs keep their
    start values).

    Returns ``(time (n_steps + 1,), values (n_steps + 1, len(record)))``; with ``quiet`` only the
    last row. Raises RuntimeError with the FMU's log if a call fails.

    Parameters
    ----------
    fmu : path
        FMI 2.0 Co-Simulation FMU with a ``binaries/linux64`` library (``ValueError`` for any
        other FMI version or interface).
    step_size : float
        Communication step (s).
    n_steps : int
        Number of ``fmi2DoStep`` calls; the run ends at ``n_steps * step_size`` (s).
    record : sequence of str
        Real variables read after initialization and after every step.
    start_values : dict name -> float, optional
        Values set with ``fmi2SetReal`` after instantiation, before initialization.
    inputs : dict name -> array (n_steps,), optional
        Real inputs; entry k is set before step k, i.e. held over ``[k, k + 1) * step_size``.
        Longer arrays are cut to ``n_steps``.
    quiet : bool
        Print (and return) only the last row (default False), e.g. for timing long runs.
    timeout : float
        Wall-time limit of the master process (s, default 300); ``subprocess.TimeoutExpired``
        when exceeded.

    Returns
    -------
    time : array (n_steps + 1,) s
        ``k * step_size`` for k = 0 .. n_steps (shape (1,) with ``quiet``).
    values : array (n_steps + 1, len(record))
        The recorded variables, columns in ``record`` order (shape (1, len(record)) with
        ``quiet``).
    """
    fmu = Path(fmu)
    md = fmpy.read_model_description(str(fmu))
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ValueError(f"{fmu}: the C master runs FMI 2.0 Co-Simulation FMUs only")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unz = Path(tempfile.mkdtemp(prefix="anchortools_c_master_fmu_"))
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unz)
    so = unz / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    sets = ",".join(f"{vr[k]}={float(v)!r}" for k, v in (start_values or {}).items()) or "-"
    outs = ",".join(str(vr[n]) for n in record)
    in_names = list(inputs or {})
    ins = ",".join(str(vr[n]) for n in in_names) or "-"
    stdin = ""
    if in_names:
        table = np.column_stack([np.asarray(inputs[n], dtype=float).ravel()[:n_steps] for n in in_names])
        stdin = "\n".join(" ".join(repr(float(v)) for v in row) for row in table) + "\n"
    cmd = [str(c_master()), str(so), md.guid, repr(float(step_size)), str(int(n_steps)), sets, outs, ins] + (["quiet"] if quiet else [])
    proc = subprocess.run(cmd, input=stdin, capture_output=True, text=True, timeout=timeout)
    shutil.rmtree(unz, ignore_errors=True)
    if proc.returncode != 0:
        raise RuntimeError(f"C master failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    rows = np.array([[float(v) for v in line.split(",")] for line in proc.stdout.split()])
    return rows[:, 0], rows[:, 1:]


def _libcosim_child(job: dict) -> dict:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    ex = CosimExecution.from_step_size(job["step_ns"])
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=job["fmu"], instance_name="plant"))
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    missing = [n for n in list(job["record"]) + list(job["inputs"]) + list(job["start_values"]) if n not in refs]
    if missing:
        raise KeyError(f"variables not in the FMU: {missing}")
    for name, value in job["start_values"].items():
        ex.real_initial_value(idx, refs[name], value)
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manip)
    rec = [refs[n] for n in job["record"]]
    in_names = list(job["inputs"])
    times, values = [], []
    for k in range(job["n_steps"]):
        if in_names:
            manip.slave_real_values(idx, [refs[n] for n in in_names], [job["inputs"][n][k] for n in in_names])
        if not ex.step(1):
            raise RuntimeError(f"libcosim step {k} failed")
        times.append((k + 1) * job["step_ns"] * 1e-9)
        values.append(list(obs.last_real_values(idx, rec)))
    return {"time": times, "values": values}


def fmucontainer_exe() -> str | None:
    """The ``fmucontainer`` executable (next to the running Python, or on PATH), or None."""
    cand = Path(sys.executable).parent / "fmucontainer"
    return str(cand) if cand.exists() else shutil.which("fmucontainer")


def run_container(fmu, step_size: float, stop_time: float, inputs, outputs, signal=None,
                  timeout: float = 300.0) -> dict:
    """Wrap ``fmu`` into an fmu-manipulation-toolbox container (same FMI version, step
    ``step_size``) exposing ``inputs`` and ``outputs``, and simulate the container with FMPy in a
    child process. ``signal``: dict name -> (times, values) of the inputs. Returns name -> array,
    with ``time``.

    Parameters
    ----------
    fmu : path
        Co-Simulation FMU, FMI 2 or 3; the container has the same FMI version.
    step_size : float
        Step of the container's internal master and output interval of the run (s).
    stop_time : float
        End of the simulation (s); it starts at 0.
    inputs : sequence of str
        Input variables of ``fmu`` exposed as container inputs of the same name.
    outputs : sequence of str
        Variables of ``fmu`` exposed as container outputs of the same name, and recorded.
    signal : dict name -> (times, values), optional
        Input signal per name of ``inputs``: ``times`` (m,) s and ``values`` (m,), given to
        FMPy as its input table (all names must share the first name's ``times``). Without
        it the inputs keep their start values.
    timeout : float
        Wall-time limit (s, default 300) of each of the ``fmucontainer`` and simulation child
        processes.

    Returns
    -------
    dict of str -> array (n_out,)
        ``"time"`` (s) and every name of ``outputs``, sampled every ``step_size`` from 0 to
        ``stop_time`` (n_out = stop_time / step_size + 1).

    Raises
    ------
    RuntimeError
        If ``fmucontainer`` is not installed, fails to build the container, or the run fails.
    """
    exe = fmucontainer_exe()
    if exe is None:
        raise RuntimeError("fmucontainer (fmu-manipulation-toolbox) is not installed")
    md = fmpy.read_model_description(str(fmu))
    version = md.fmiVersion[0]
    work = Path(tempfile.mkdtemp(prefix="anchortools_container_"))
    try:
        shutil.copyfile(fmu, work / "plant.fmu")
        rows = ["rule;from_fmu;from_port;to_fmu;to_port", "FMU;plant.fmu;;;"]
        rows += [f"INPUT;;{n};plant.fmu;{n}" for n in inputs] + [f"OUTPUT;plant.fmu;{n};;{n}" for n in outputs]
        (work / "container.csv").write_text("\n".join(rows) + "\n")
        proc = subprocess.run([exe, "-container", f"container.csv:{step_size!r}", "-fmi", version, "-fmu-directory", str(work)],
                              cwd=work, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0 or not (work / "container.fmu").exists():
            raise RuntimeError(f"fmucontainer failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        job = {"fmu": str(work / "container.fmu"), "stop_time": float(stop_time), "interval": float(step_size),
               "outputs": list(outputs), "signal": {k: [list(map(float, t)), list(map(float, v))] for k, (t, v) in (signal or {}).items()}}
        proc = subprocess.run([sys.executable, "-m", "fmu_models.packaging.importers", "container"], input=json.dumps(job),
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"container run failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        return {k: np.asarray(v, dtype=float) for k, v in out.items()}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _container_child(job: dict) -> dict:
    signal = None
    if job["signal"]:
        names = list(job["signal"])
        t = np.asarray(job["signal"][names[0]][0])
        signal = np.zeros(t.size, dtype=[("time", float)] + [(n, float) for n in names])
        signal["time"] = t
        for n in names:
            signal[n] = job["signal"][n][1]
    res = fmpy.simulate_fmu(job["fmu"], stop_time=job["stop_time"], output_interval=job["interval"], input=signal,
                            output=job["outputs"])
    return {"time": res["time"].tolist(), **{n: res[n].tolist() for n in job["outputs"]}}


def _main(argv) -> int:
    if argv[:1] not in (["libcosim"], ["container"]):
        print("usage: python -m fmu_models.packaging.importers libcosim|container < job.json", file=sys.stderr)
        return 2
    job = json.loads(sys.stdin.read())
    result = _libcosim_child(job) if argv[0] == "libcosim" else _container_child(job)
    sys.stdout.write("\n" + json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
