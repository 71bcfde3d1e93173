"""Benchmark: the continuum-arm Co-Simulation FMU in FMPy versus the native compiled step.

Builds the arm's FMI 2.0 (or 3.0) CS FMU into a temporary folder, then simulates the same
ramped sum-of-sines tendon commands (T samples of dt = 0.03 s) with

* ``native``     -- ``ContinuumArm.simulate`` (compiled CasADi step via casadi.external, Python loop,
                    including the initial equilibrium),
* ``native loop``-- a bare loop over the compiled contract step (no retries, no bookkeeping),
* ``fmpy``       -- ``fmpy.simulate_fmu`` on the extracted FMU (load, instantiate, initial
                    equilibrium inside the FMU, input interpolation, recording all 144 states),
* ``fmpy .fmu``  -- the same on the .fmu file (adds unzipping),
* ``FMU C API``  -- the FMU driven directly through FMPy's low-level FMU2Slave (doStep + getReal).

and prints the wall time per simulated second of each (median of ``--repeats``) and the ratio
FMU / native (goal <= 1.5). Run it alone on a quiet machine for clean numbers:

    /work/venv/bin/python benchmarks/bench_fmu.py [--steps 200] [--repeats 5] [--fmi 2]

``--surrogate`` instead times a predictor's surrogate FMU (:func:`export.fmu_export.to_fmu`; a
HYBRID with memory, history 2, of a 6-state 2-input linear plant): one ``doStep`` + ``getReal``
of the outputs through FMPy's FMU2Slave against one call of the CasADi step Function it wraps
(``F(z, u)`` then ``H(z)`` from Python), and prints the ratio (goal <= 2).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np


def commands(T: int, dt: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    a, f, ph = rng.uniform(0.005, 0.02, 3), rng.uniform(0.2, 1.5, 3), rng.uniform(0, 2 * np.pi, 3)
    u = np.minimum(1.0, t / 0.5)[:, None] * a * np.sin(2 * np.pi * f * t[:, None] + ph)
    return np.clip(u, -0.025, 0.025)


def surrogate(steps: int, repeats: int) -> int:
    """The ``--surrogate`` benchmark (module docstring)."""
    import sys

    import fmpy
    from fmpy.fmi2 import FMU2Slave

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import LinearPlant

    from anchortools import Equilibria, Trajectories, make_predictor
    from export import output_function, to_casadi
    from export.fmu_export import to_fmu

    plant = LinearPlant.random(6, 2, seed=42, radius=0.8)
    rng = np.random.default_rng(7)
    u_eq = rng.uniform(-1, 1, size=(200, 2))
    u = rng.uniform(-1, 1, size=(8, 60, 2))
    train = Trajectories(plant.simulate(rng.normal(size=(8, 6)), u[:, :-1]), u, dt=0.1)
    p = make_predictor("hybrid", history=2).fit(equilibria=Equilibria(u_eq, u_eq @ plant.M.T), trajectories=train)
    tmp = Path(tempfile.mkdtemp(prefix="anchortools_bench_surrogate_"))
    fmu = to_fmu(p, tmp, fmi_version=2, name="bench_surrogate")
    unz = tmp / "unzipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unz)
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    vr_u, vr_y = [vr["u[1]"], vr["u[2]"]], [vr[f"y[{i + 1}]"] for i in range(6)]
    U = rng.uniform(-1, 1, (steps, 2))
    F, H = to_casadi(p), output_function(p)

    def casadi_loop():
        z = p.encode(np.zeros((1, 6)))[0]
        for k in range(steps):
            z = F(z, U[k])
            H(z)

    def fmu_loop():
        s = FMU2Slave(guid=md.guid, unzipDirectory=str(unz), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        t0 = time.perf_counter()
        for k in range(steps):
            s.setReal(vr_u, list(U[k]))
            s.doStep(k * 0.1, 0.1)
            s.getReal(vr_y)
        dt = time.perf_counter() - t0
        s.terminate()
        s.freeInstance()
        return dt

    def timed(f):
        t0 = time.perf_counter()
        f()
        return time.perf_counter() - t0

    t_cas = statistics.median(timed(casadi_loop) for _ in range(repeats)) / steps
    t_fmu = statistics.median(fmu_loop() for _ in range(repeats)) / steps
    print(f"surrogate FMU (HYBRID, history 2, n_z = {p.n_z_}), {steps} steps, median of {repeats}:")
    print(f"  CasADi F(z, u) + H(z) call  {1e6 * t_cas:8.2f} us per step")
    print(f"  FMU setReal+doStep+getReal  {1e6 * t_fmu:8.2f} us per step")
    print(f"  ratio FMU / CasADi call = {t_fmu / t_cas:.2f}  (goal <= 2)")
    return 0


def main(argv=None) -> int:
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    from fmu_models.catalog import make_plant
    from fmu_models.packaging import build_fmu

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="samples per run (default 200 = 6 s)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fmi", type=int, choices=(2, 3), default=2)
    ap.add_argument("--surrogate", action="store_true", help="time a predictor's surrogate FMU instead (see above)")
    args = ap.parse_args(argv)
    if args.surrogate:
        return surrogate(max(args.steps, 1000), args.repeats)

    arm = make_plant("continuum_arm")
    dt, T = arm.dt, args.steps
    sim_seconds = (T - 1) * dt
    U = commands(T, dt)
    tmp = Path(tempfile.mkdtemp(prefix="anchortools_bench_fmu_"))
    t0 = time.perf_counter()
    fmu = build_fmu("continuum_arm", tmp, fmi_version=args.fmi, kind="cs")
    print(f"built {fmu.name} in {time.perf_counter() - t0:.1f} s")
    unz = tmp / "unzipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unz)
    md = fmpy.read_model_description(str(fmu))
    names = [v.name for v in md.modelVariables if v.name.startswith("point")]
    # FMPy's structured input signal: time plus one column per input
    sig = np.zeros(T, dtype=[("time", float), ("u1", float), ("u2", float), ("u3", float)])
    sig["time"] = np.arange(T) * dt
    for i, name in enumerate(("u1", "u2", "u3")):
        sig[name] = U[:, i]

    def native():
        res = arm.simulate(U)
        assert res.ok
        return res.x

    step = arm.step_function(compiled=True)
    p = arm.param_vector()
    eq = arm.equilibrium(U[0], keep_state=True)

    def native_loop():
        S = eq.info["sim_state"]
        out = np.empty((T, 144))
        out[0] = eq.x
        for k in range(T - 1):
            S, x, _ = step(S, U[k], p)
            out[k + 1] = np.asarray(x).ravel()
        return out

    def run_fmpy(path):
        res = fmpy.simulate_fmu(str(path), stop_time=sim_seconds, output_interval=dt, input=sig, output=names,
                                model_description=md)
        assert abs(res["time"][-1] - sim_seconds) < 1e-9
        return np.column_stack([res[n] for n in names])

    vr = {v.name: v.valueReference for v in md.modelVariables}
    x_vrs = [vr[n] for n in names]
    u_vrs = [vr["u1"], vr["u2"], vr["u3"]]

    def c_api():
        if args.fmi != 2:
            return None
        s = FMU2Slave(guid=md.guid, unzipDirectory=str(unz), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
        s.instantiate()
        s.setReal(u_vrs, list(U[0]))
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        out = np.empty((T, 144))
        out[0] = s.getReal(x_vrs)
        for k in range(T - 1):
            s.setReal(u_vrs, list(U[k]))
            s.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
            out[k + 1] = s.getReal(x_vrs)
        s.terminate()
        s.freeInstance()
        return out

    cases = {"native": native, "native loop": native_loop, "fmpy": lambda: run_fmpy(unz),
             "fmpy .fmu": lambda: run_fmpy(fmu), "FMU C API": c_api}
    results, times = {}, {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, fn in cases.items():
            t = time.perf_counter()
            results[name] = fn()
            times[name].append(time.perf_counter() - t)
    per_s = {k: statistics.median(v) / sim_seconds for k, v in times.items() if results[k] is not None}
    print(f"continuum arm, {T} samples (dt = {dt} s, {sim_seconds:.2f} s simulated), median of {args.repeats}:")
    for k, v in per_s.items():
        print(f"  {k:12s} {1e3 * v:8.2f} ms per simulated second  ({1e6 * v * dt:7.1f} us per sample)")
    for k in ("fmpy", "fmpy .fmu", "FMU C API"):
        if k in per_s:
            print(f"  ratio {k} / native      = {per_s[k] / per_s['native']:.2f}  (goal <= 1.5)")
            print(f"  ratio {k} / native loop = {per_s[k] / per_s['native loop']:.2f}")
    ref = results["native"]
    for k in ("fmpy", "FMU C API"):
        if results.get(k) is not None:
            print(f"  max |{k} - native| = {np.abs(results[k] - ref).max():.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
