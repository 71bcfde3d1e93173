"""Second, independent FMU importers, each run in a child process (a crash there cannot take
the caller down; libcosim segfaults on FMI 3 FMUs).

:func:`run_libcosim` drives an FMI 2.0 Co-Simulation FMU with libcosim (the C++ co-simulation
library of the Open Simulation Platform, through the ``libcosimpy`` wheel), at a fixed step,
with per-step input overrides, and returns the recorded variables.

Child entry point: ``python -m fmu_models.packaging.importers libcosim`` reading a JSON job
from stdin and writing a JSON result to stdout.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

__all__ = ["run_libcosim", "libcosim_available"]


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
    record : sequence of str
        Real variables to record after initialization and after every step.
    inputs : dict name -> array (n_steps,), optional
        Values overridden before each step k.
    start_values : dict name -> float, optional

    Returns
    -------
    time : array (n_steps + 1,) s
    values : array (n_steps + 1, len(record))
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
        if k == 0:
            pass
        times.append((k + 1) * job["step_ns"] * 1e-9)
        values.append(list(obs.last_real_values(idx, rec)))
    return {"time": times, "values": values}


def _main(argv) -> int:
    if argv[:1] != ["libcosim"]:
        print("usage: python -m fmu_models.packaging.importers libcosim < job.json", file=sys.stderr)
        return 2
    result = _libcosim_child(json.loads(sys.stdin.read()))
    sys.stdout.write("\n" + json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
