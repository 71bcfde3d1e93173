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

``--surrogate [linear|arm]`` instead times a predictor's surrogate FMU
(:func:`export.fmu_export.to_fmu`): ``linear`` (default) a HYBRID with memory, history 2, of a
6-state 2-input linear plant; ``arm`` the stiff arm's HYBRID (144 outputs, 3 inputs) fitted on a
small generated data set and exported with the arm FMU's interface. One ``setReal`` +
``doStep`` + ``getReal`` of the outputs through FMPy's FMU2Slave against one call of the
CasADi step Function it wraps (``F(z, u)`` then ``H(z)`` from Python), and the ratio (goal <= 2).

``--controller`` times the MPC controller FMU of examples/pendulum_feedback
(:func:`export.mpc_fmu.controller_fmu`, horizon 30, DAQP): one FMU step against one call of the
CasADi step Function it wraps (the QP inside) and against ``MPController.solve``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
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


def _linear_hybrid():
    """HYBRID with memory (history 2) of a 6-state 2-input linear plant: (predictor, like FMU (None),
    input names, output names, input signal maker, start output (None: zeros))."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import LinearPlant

    from anchortools import Equilibria, Trajectories, make_predictor

    plant = LinearPlant.random(6, 2, seed=42, radius=0.8)
    rng = np.random.default_rng(7)
    u_eq = rng.uniform(-1, 1, size=(200, 2))
    u = rng.uniform(-1, 1, size=(8, 60, 2))
    train = Trajectories(plant.simulate(rng.normal(size=(8, 6)), u[:, :-1]), u, dt=0.1)
    p = make_predictor("hybrid", history=2).fit(equilibria=Equilibria(u_eq, u_eq @ plant.M.T), trajectories=train)
    return p, None, ["u[1]", "u[2]"], [f"y[{i + 1}]" for i in range(6)], lambda n: rng.uniform(-1, 1, (n, 2)), None


def _arm_hybrid(tmp: Path):
    """HYBRID (memoryless, residual alpha 1) of the stiff arm on a small data set (60 equilibria,
    8 trajectories of 100 samples), exported with the arm FMU's interface."""
    import dataclasses

    import fmpy

    import anchortools as at
    from anchortools.data.generation import PRESETS
    from fmu_models.packaging import build_fmu

    small = dataclasses.replace(PRESETS["quick"], name="small", n_equilibria=60, n_train=8, n_test=3, n_steps=100,
                                equilibria_per_task=30)
    at.generate_dataset(tmp / "data", preset=small, workers=1, seed=0, progress=False)
    ds = at.load_dataset(tmp / "data")
    p = at.make_predictor("hybrid", residual__alpha=1.0).fit(ds.train, ds.equilibria)
    like = build_fmu("continuum_arm", tmp, fmi_version=2)
    names = [v.name for v in fmpy.read_model_description(str(like)).modelVariables if v.causality == "output"][:144]
    y0 = ds.equilibria.x[0]
    return p, like, ["u1", "u2", "u3"], names, lambda n: commands(n, 0.03), y0


def surrogate(steps: int, repeats: int, which: str = "linear") -> int:
    """The ``--surrogate`` benchmark (module docstring)."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    from export import output_function, to_casadi
    from export.fmu_export import to_fmu

    tmp = Path(tempfile.mkdtemp(prefix="anchortools_bench_surrogate_"))
    p, like, in_names, out_names, make_u, y0 = _arm_hybrid(tmp) if which == "arm" else _linear_hybrid()
    kw = {"like": like, "y_start": "like"} if like is not None else {}
    fmu = to_fmu(p, tmp, fmi_version=2, name="bench_surrogate", **kw)
    unz = tmp / "unzipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unz)
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    vr_u, vr_y = [vr[n] for n in in_names], [vr[n] for n in out_names]
    U = make_u(steps)
    F, H = to_casadi(p), output_function(p)
    dt = float(p.dt_)
    z0 = p.encode(np.zeros((1, p.n_x_)) if like is None else np.asarray(y0)[None])[0]

    def casadi_loop():
        z = z0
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
            s.doStep(k * dt, dt)
            s.getReal(vr_y)
        elapsed = time.perf_counter() - t0
        s.terminate()
        s.freeInstance()
        return elapsed

    def timed(f):
        t0 = time.perf_counter()
        f()
        return time.perf_counter() - t0

    t_cas = statistics.median(timed(casadi_loop) for _ in range(repeats)) / steps
    t_fmu = statistics.median(fmu_loop() for _ in range(repeats)) / steps
    what = "the stiff arm's HYBRID (144 outputs, 3 inputs)" if which == "arm" else "a linear plant's HYBRID, history 2"
    print(f"surrogate FMU of {what}, n_z = {p.n_z_}, {steps} steps, median of {repeats}:")
    print(f"  CasADi F(z, u) + H(z) call  {1e6 * t_cas:8.2f} us per step")
    print(f"  FMU setReal+doStep+getReal  {1e6 * t_fmu:8.2f} us per step")
    print(f"  ratio FMU / CasADi call = {t_fmu / t_cas:.2f}  (goal <= 2)")
    return 0


def controller(steps: int, repeats: int) -> int:
    """The ``--controller`` benchmark (module docstring)."""
    import importlib.util

    import fmpy
    from fmpy.fmi2 import FMU2Slave

    from export import to_casadi
    from export.mpc_fmu import QPControllerStep, controller_fmu
    from fmu_models.catalog import make_plant

    path = Path(__file__).resolve().parents[1] / "examples" / "pendulum_feedback" / "example.py"
    spec = importlib.util.spec_from_file_location("pendulum_feedback", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    plant = make_plant("pendulum_cart")
    mpc = example.make_controller(plant)
    tmp = Path(tempfile.mkdtemp(prefix="anchortools_bench_mpc_"))
    fmu = controller_fmu(mpc, tmp, np.zeros(2), input_names=["phi", "phidot"], plant_inputs=["u"])
    unz = tmp / "unzipped"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(unz)
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    vr_in, vr_out = [vr["phi"], vr["phidot"]], [vr["u"]] + [vr[f"plan[{k}].u"] for k in range(1, example.HORIZON)]
    rng = np.random.default_rng(0)
    Y = np.column_stack([rng.uniform(-0.6, 0.6, steps), rng.uniform(-2, 2, steps)])
    F = to_casadi(QPControllerStep(mpc, np.zeros(2)))

    def timed(f):
        t0 = time.perf_counter()
        f()
        return time.perf_counter() - t0

    def function_loop():
        z = np.zeros(2 * example.HORIZON)
        for y in Y:
            z = F(z, y)

    def python_loop():
        mpc.reset(u_prev=np.zeros(1))
        u = np.zeros(1)
        for y in Y:
            u = mpc.solve(np.concatenate([y, u]), np.zeros(2)).u

    def fmu_loop():
        s = FMU2Slave(guid=md.guid, unzipDirectory=str(unz), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="bench")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        t0 = time.perf_counter()
        for k, y in enumerate(Y):
            s.setReal(vr_in, list(y))
            s.doStep(k * plant.dt, plant.dt)
            s.getReal(vr_out)
        elapsed = time.perf_counter() - t0
        s.terminate()
        s.freeInstance()
        return elapsed

    t_fun = statistics.median(timed(function_loop) for _ in range(repeats)) / steps
    t_py = statistics.median(timed(python_loop) for _ in range(repeats)) / steps
    t_fmu = statistics.median(fmu_loop() for _ in range(repeats)) / steps
    print(f"MPC controller FMU (pendulum example: horizon {example.HORIZON}, DAQP), {steps} steps, median of {repeats}:")
    print(f"  CasADi step Function (QP inside)  {1e6 * t_fun:8.2f} us per step")
    print(f"  MPController.solve (Python)       {1e6 * t_py:8.2f} us per step")
    print(f"  FMU setReal+doStep+getReal        {1e6 * t_fmu:8.2f} us per step")
    print(f"  ratio FMU / CasADi Function = {t_fmu / t_fun:.2f}  (goal <= 2); FMU / MPController.solve = {t_fmu / t_py:.2f}")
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
    ap.add_argument("--surrogate", nargs="?", const="linear", choices=("linear", "arm"), default=None,
                    help="time a predictor's surrogate FMU instead (see above): a linear plant's HYBRID (default) "
                         "or the stiff arm's")
    ap.add_argument("--controller", action="store_true",
                    help="time the pendulum example's MPC controller FMU instead (see above)")
    args = ap.parse_args(argv)
    if args.controller:
        return controller(max(args.steps, 1000), args.repeats)
    if args.surrogate:
        return surrogate(max(args.steps, 1000), args.repeats, args.surrogate)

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
