"""Co-Simulation FMUs (FMI 2.0 and 3.0) of the ODE plants against their native CasADi simulation.

Every FMU is built once per test session (``cached_fmu``). References are the plants' own
``simulate`` (RK4 sub-steps, zero-order hold) with the inputs an FMU sees when FMPy applies them
at communication points.
"""

from __future__ import annotations

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_testing import (  # noqa: E402
    cached_fmu,
    exported_symbols,
    fmi_function_names,
    held_inputs,
    input_signal,
    native_ode,
    open_instance,
    rebuild_from_sources,
    refused,
)

PLANTS = ("pendulum_cart", "van_der_pol")
VERSIONS = (2, 3)
CASES = [(p, v) for p in PLANTS for v in VERSIONS]
DT = 0.02
STATES = {"pendulum_cart": ("phi", "phidot"), "van_der_pol": ("x1", "x2")}


@pytest.fixture(scope="session")
def ode_fmus():
    """(plant, fmi version) -> path of the built Co-Simulation FMU."""
    return {(p, v): cached_fmu(p, v, "cs") for p, v in CASES}


def _u(t):
    return 0.8 * np.sin(1.7 * t) + 0.3 * np.sign(np.sin(0.9 * t))


def _run(fmu, plant, stop, interval, start_values=None, u=True):
    n = int(round(stop / DT))
    t = np.arange(n + 1) * DT
    sig = input_signal(["u"], t, _u(t)) if u else None
    res = fmpy.simulate_fmu(str(fmu), stop_time=stop, output_interval=interval, input=sig,
                            start_values=dict(start_values or {}), output=list(STATES[plant]))
    return res, t


def _native(plant, res, t, overrides=None, x0=None, u=True):
    p = native_ode(plant, overrides)
    uu = _u(t)[:, None] if u else np.zeros((t.size, 1))
    held = held_inputs(uu, DT, res["time"])
    sim = p.simulate(held, x0)
    idx = np.rint(res["time"] / DT).astype(int)
    return sim.x[idx]


def _x(res, plant):
    return np.column_stack([res[n] for n in STATES[plant]])


@pytest.mark.parametrize("plant,version", CASES)
def test_validates_and_exports_only_fmi_functions(ode_fmus, plant, version):
    fmu = ode_fmus[plant, version]
    assert validate_fmu(str(fmu)) == []
    assert exported_symbols(fmu) == fmi_function_names(version)
    md = fmpy.read_model_description(str(fmu))
    assert md.generationTool.startswith("anchortools")
    assert float(md.defaultExperiment.stepSize) == DT


@pytest.mark.parametrize("plant,version", CASES)
@pytest.mark.parametrize("interval,stop", [(DT, 2.0), (3 * DT, 2.0), (0.1, 1.54)])
def test_matches_native_simulation(ode_fmus, plant, version, interval, stop):
    res, t = _run(ode_fmus[plant, version], plant, stop, interval)
    assert res["time"][-1] == pytest.approx(stop, abs=1e-12)  # also guards a silently truncated result
    ref = _native(plant, res, t)
    assert np.abs(_x(res, plant) - ref).max() <= 1e-12


def test_reference_result_inside_fmu_equals_default_run(ode_fmus):
    import zipfile

    stop = {"pendulum_cart": 80.0, "van_der_pol": 10.0}  # the pendulum's: long enough to settle (learn)
    for (plant, version), fmu in ode_fmus.items():
        with zipfile.ZipFile(fmu) as z:
            text = z.read(f"resources/reference/{plant}_ref.csv").decode()
            assert f"StopTime, {stop[plant]}" in z.read(f"resources/reference/{plant}_ref.opt").decode()
        header = [h.strip('"') for h in text.splitlines()[0].split(",")]
        ref = np.loadtxt(text.splitlines()[1:], delimiter=",")
        res = fmpy.simulate_fmu(str(fmu), output=header[1:], output_interval=DT)  # FMPy's default thins long runs
        assert res["time"][-1] == pytest.approx(stop[plant])
        got = np.column_stack([res["time"]] + [res[n] for n in header[1:]])
        assert got.shape == ref.shape and np.abs(got - ref).max() <= 1e-12


PARAM_CHANGES = {
    "pendulum_cart": {"m": 1.4, "M": 0.6, "c": 0.7, "l": 0.8, "g": 3.7},
    "van_der_pol": {"mu": 2.5, "input_gain": -0.6},
}
X0_CHANGES = {"pendulum_cart": {"phi": 0.9, "phidot": -1.1}, "van_der_pol": {"x1": -0.4, "x2": 1.3}}


@pytest.mark.parametrize("plant,version", CASES)
def test_every_parameter_and_start_value_changes_the_result_as_natively(ode_fmus, plant, version):
    fmu = ode_fmus[plant, version]
    base, t = _run(fmu, plant, 1.0, DT)
    for name, value in {**PARAM_CHANGES[plant], **X0_CHANGES[plant]}.items():
        res, _ = _run(fmu, plant, 1.0, DT, start_values={name: value})
        if name in PARAM_CHANGES[plant]:
            ref = _native(plant, res, t, overrides={name: value})
        else:
            p = native_ode(plant)
            x0 = np.array(p.default_x0, dtype=float)
            x0[STATES[plant].index(name)] = value
            ref = _native(plant, res, t, x0=x0)
        got = _x(res, plant)
        assert np.abs(got - ref).max() <= 1e-12, name
        assert np.abs(got - _x(base, plant)).max() > 1e-4, f"{name} has no effect"
    if plant == "pendulum_cart":  # the extra output follows the parameter l
        res = fmpy.simulate_fmu(str(fmu), stop_time=0.2, start_values={"l": 0.5, "phi": 0.3}, output=["tip.p[1]", "phi"])
        assert np.allclose(res["tip.p[1]"], 0.5 * np.sin(res["phi"]), rtol=0, atol=1e-15)


def _start(inst, version, start=0.0):
    if version == 2:
        inst.setupExperiment(startTime=start)
        inst.enterInitializationMode()
    else:
        inst.enterInitializationMode(startTime=start)
    inst.exitInitializationMode()


def _get(inst, version, vrs):
    return np.array(inst.getReal(vrs) if version == 2 else inst.getFloat64(vrs))


def _set(inst, version, vrs, vals):
    (inst.setReal if version == 2 else inst.setFloat64)(list(vrs), list(vals))


def _steps(inst, version, n, t0=0.0, u=None):
    """n steps of DT; u(k) -> input value set before step k. Returns the states (n, 2)."""
    out = []
    for k in range(n):
        if u is not None:
            _set(inst, version, [3], [u(k)])
        inst.doStep(currentCommunicationPoint=t0 + k * DT, communicationStepSize=DT)
        out.append(_get(inst, version, [1, 2]))
    return np.array(out)


@pytest.mark.parametrize("plant,version", CASES)
def test_instances_reset_and_fmu_state(ode_fmus, plant, version):
    fmu = ode_fmus[plant, version]
    a, b = open_instance(fmu, name="a"), open_instance(fmu, name="b")
    try:
        _set(b, version, [4], [1.7])  # first parameter of b only
        _start(a, version)
        _start(b, version)
        ua = lambda k: 0.5 * np.sin(0.1 * k)  # noqa: E731
        xa, xb = [], []
        for k in range(40):  # interleaved
            xa.append(_steps(a, version, 1, t0=k * DT, u=lambda _: ua(k))[0])
            xb.append(_steps(b, version, 1, t0=k * DT, u=lambda _: -ua(k))[0])
        xa, xb = np.array(xa), np.array(xb)
        ref_a = native_ode(plant).simulate(np.array([[ua(k)] for k in range(41)])).x[1:]
        name0 = native_ode(plant).param_names[0]
        ref_b = native_ode(plant, {name0: 1.7}).simulate(np.array([[-ua(k)] for k in range(41)])).x[1:]
        assert np.abs(xa - ref_a).max() <= 1e-12 and np.abs(xb - ref_b).max() <= 1e-12
        # reset and rerun: bit-identical
        a.reset()
        _start(a, version)
        again = _steps(a, version, 40, u=ua)
        assert np.array_equal(again, xa)
        # FMU state: get at t = 20 DT, run on, set back, replay; also through serialisation
        a.reset()
        _start(a, version)
        _steps(a, version, 20, u=ua)
        state = a.getFMUstate() if version == 2 else a.getFMUState()
        blob = a.serializeFMUstate(state) if version == 2 else a.serializeFMUState(state)
        first = _steps(a, version, 20, t0=20 * DT, u=lambda k: ua(k + 20))
        (a.setFMUstate if version == 2 else a.setFMUState)(state)
        replay = _steps(a, version, 20, t0=20 * DT, u=lambda k: ua(k + 20))
        assert np.array_equal(first, replay) and np.array_equal(first, xa[20:])
        restored = a.deSerializeFMUstate(blob) if version == 2 else a.deserializeFMUState(blob)
        (a.setFMUstate if version == 2 else a.setFMUState)(restored)
        assert np.array_equal(_steps(a, version, 20, t0=20 * DT, u=lambda k: ua(k + 20)), first)
        with refused(a):  # a truncated blob is refused
            a.deSerializeFMUstate(blob[:-1]) if version == 2 else a.deserializeFMUState(blob[:-1])
        for s in (state, restored):
            (a.freeFMUstate if version == 2 else a.freeFMUState)(s)
    finally:
        for inst in (a, b):
            inst.terminate()
            inst.freeInstance()


@pytest.mark.parametrize("plant,version", CASES)
def test_refusals(ode_fmus, plant, version):
    fmu = ode_fmus[plant, version]
    log = []
    inst = open_instance(fmu, log)
    try:
        with refused(inst):  # doStep before initialization
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=DT)
        with refused(inst):  # unknown value reference
            _get(inst, version, [99])
        with refused(inst):
            _set(inst, version, [99], [1.0])
        with refused(inst):  # a parameter outside its range (mu < 0, masses <= 0)
            _set(inst, version, [4], [-1.0])
        with refused(inst):  # NaN input
            _set(inst, version, [3], [float("nan")])
        _start(inst, version)
        with refused(inst):  # states are outputs after initialization
            _set(inst, version, [1], [0.0])
        with refused(inst):  # time is not settable
            _set(inst, version, [0], [0.0])
        with refused(inst):  # wrong communication point
            inst.doStep(currentCommunicationPoint=0.5, communicationStepSize=DT)
        with refused(inst):  # not a multiple of the sample period
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.75 * DT)
        _set(inst, version, [4], [0.5])  # parameters are tunable between steps
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=2 * DT)
        assert _get(inst, version, [0])[0] == pytest.approx(2 * DT, abs=1e-15)
        messages = " | ".join(m for _, _, m in log)
        for text in ("unknown value reference 99", "outside its range", "must be finite", "not settable",
                     "differs from the FMU time", "not a multiple of the sample period", "must not be called"):
            assert text in messages, text
    finally:
        inst.terminate()
        inst.freeInstance()
    with pytest.raises(Exception):  # a foreign token is refused at instantiation
        open_instance(fmu, guid="{00000000-0000-4000-8000-000000000000}")


def test_tunable_parameter_change_between_steps_as_natively(ode_fmus):
    for version in VERSIONS:
        inst = open_instance(ode_fmus["van_der_pol", version])
        try:
            _start(inst, version)
            first = _steps(inst, version, 25)
            _set(inst, version, [4], [3.0])  # mu
            second = _steps(inst, version, 25, t0=25 * DT)
        finally:
            inst.terminate()
            inst.freeInstance()
        a = native_ode("van_der_pol").simulate(np.zeros((26, 1)))
        b = native_ode("van_der_pol", {"mu": 3.0}).simulate(np.zeros((26, 1)), x0=a.x[-1])
        assert np.abs(first - a.x[1:]).max() <= 1e-12 and np.abs(second - b.x[1:]).max() <= 1e-12


@pytest.mark.parametrize("version", VERSIONS)
def test_failed_step_is_discarded_with_a_message_and_the_state_kept(ode_fmus, version):
    """RK4 on Van der Pol with mu = 1e6 from x1 = 30 overflows in the first steps: the FMU must
    answer Discard, log why and keep the last good (finite) state."""
    fmu = ode_fmus["van_der_pol", version]
    log = []
    inst = open_instance(fmu, log)
    try:
        _set(inst, version, [1, 4], [30.0, 1e6])
        _start(inst, version)
        last_ok, t = _get(inst, version, [1, 2]), 0.0
        with pytest.raises(FMICallException) as err:
            for k in range(50):
                inst.doStep(currentCommunicationPoint=t, communicationStepSize=DT)
                t += DT
                last_ok = _get(inst, version, [1, 2])
        assert err.value.status == 2  # Discard
        assert np.array_equal(_get(inst, version, [1, 2]), last_ok) and np.isfinite(last_ok).all()
        assert any(s == 2 and "failed" in m for s, _, m in log)
        if version == 2:
            from fmpy.fmi2 import fmi2Terminated

            assert inst.getBooleanStatus(fmi2Terminated)
        with refused(inst):  # no further steps after a failure
            inst.doStep(currentCommunicationPoint=t, communicationStepSize=DT)
    finally:
        inst.terminate()
        inst.freeInstance()
    # FMPy's master: FMI 2 returns a truncated result (the last time is not the stop time), FMI 3 raises
    if version == 2:
        res = fmpy.simulate_fmu(str(fmu), stop_time=1.0, start_values={"x1": 30.0, "mu": 1e6}, output=["x1"])
        assert res["time"][-1] < 1.0 and np.isfinite(res["x1"]).all()
    else:
        with pytest.raises(Exception):
            fmpy.simulate_fmu(str(fmu), stop_time=1.0, start_values={"x1": 30.0, "mu": 1e6}, output=["x1"])


def test_sources_rebuild_with_strict_flags_and_give_identical_results(ode_fmus, tmp_path):
    for version in VERSIONS:
        fmu = ode_fmus["pendulum_cart", version]
        rebuilt = rebuild_from_sources(fmu, tmp_path)
        a, _ = _run(fmu, "pendulum_cart", 1.0, DT)
        b, _ = _run(rebuilt, "pendulum_cart", 1.0, DT)
        assert np.array_equal(_x(a, "pendulum_cart"), _x(b, "pendulum_cart"))


@pytest.mark.skipif(__import__("shutil").which("cmake") is None, reason="cmake not installed")
def test_fmi3_source_fmu_rebuilds_with_fmpy_cmake(ode_fmus, tmp_path):
    """The FMI 3 FMUs are source FMUs: FMPy's CMake build of sources/buildDescription.xml gives a
    binary with the same results."""
    import zipfile

    from fmpy.build import build_platform_binary

    fmu = ode_fmus["van_der_pol", 3]
    root = tmp_path / "unz"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(root)
    so = next(root.glob("binaries/*/*.so"))
    so.unlink()
    build_platform_binary(str(root.resolve()))
    assert so.exists()
    a, _ = _run(fmu, "van_der_pol", 1.0, DT)
    b, _ = _run(root, "van_der_pol", 1.0, DT)
    assert np.abs(_x(a, "van_der_pol") - _x(b, "van_der_pol")).max() <= 1e-13
