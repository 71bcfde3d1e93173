"""Co-Simulation FMUs (FMI 2.0 and 3.0) of the continuum arm against the native compiled step.

The FMU starts at rest in the equilibrium of its start inputs, solved inside the FMU (CasADi
seed + static Newton shooting + load ramps, as ``ContinuumArm.equilibrium``). Native references
start from ``equilibrium(u0, seed=<the FMU's seed>)`` so that both start from the same Newton
iterate; with the default numpy seed (equal to ~1e-15) the Newton solves, which stop at the
residual tolerance 1e-8, end ~2e-10 apart and the trajectories ~2e-8 apart (checked loosely).
"""

from __future__ import annotations

import dataclasses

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
    open_instance,
    refused,
)

VERSIONS = (2, 3)
INPUTS = ["u1", "u2", "u3"]


@pytest.fixture(scope="session")
def arm_fmus():
    return {v: cached_fmu("continuum_arm", v, "cs") for v in VERSIONS}


@pytest.fixture(scope="session")
def arm():
    from fmu_models.catalog import make_plant

    return make_plant("continuum_arm")


@pytest.fixture(scope="session")
def seed_fn(arm):
    return arm.seed_function()


@pytest.fixture(scope="session")
def vr(arm_fmus):
    md = fmpy.read_model_description(str(arm_fmus[2]))
    return {v.name: v.valueReference for v in md.modelVariables}


def _names(vr):
    return [n for n in vr if n.startswith("point")]


def _inputs(t):
    return np.column_stack([0.012 * np.sin(5 * t), 0.008 + 0 * t, 0.004 * (t > 0.2)])


def _fmu_run(fmu, vr, n, interval, start_values=None, u_fn=_inputs, dt=0.03):
    t = np.arange(n + 1) * dt
    U = u_fn(t)
    res = fmpy.simulate_fmu(str(fmu), stop_time=n * dt, output_interval=interval, input=input_signal(INPUTS, t, U),
                            start_values=dict(start_values or {}), output=_names(vr) + ["tip.p[1]", "tip.p[2]", "tip.p[3]"])
    assert res["time"][-1] == pytest.approx(n * dt, abs=1e-12)  # a truncated (Discarded) run fails here
    return res, np.column_stack([res[k] for k in _names(vr)]), held_inputs(U, dt, res["time"])


def _native(arm_obj, seed_fn, held, res, dt=0.03):
    u0 = held[0]
    eq = arm_obj.equilibrium(u0, seed=np.asarray(seed_fn(u0, arm_obj.param_vector())).ravel(), keep_state=True)
    sim = arm_obj.simulate(held, x0=eq)
    assert sim.ok
    return sim.x[np.rint(res["time"] / dt).astype(int)]


@pytest.mark.parametrize("version", VERSIONS)
def test_validates_and_exports_only_fmi_functions(arm_fmus, version):
    assert validate_fmu(str(arm_fmus[version])) == []
    assert exported_symbols(arm_fmus[version]) == fmi_function_names(version)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("steps_per_interval", (1, 2))
def test_matches_native_simulation(arm_fmus, vr, arm, seed_fn, version, steps_per_interval):
    res, X, held = _fmu_run(arm_fmus[version], vr, 16, 0.03 * steps_per_interval)
    ref = _native(arm, seed_fn, held, res)
    assert np.abs(X - ref).max() <= 1e-12
    tip = np.column_stack([res[f"tip.p[{i}]"] for i in (1, 2, 3)])
    assert np.array_equal(tip, X[:, 120:123])  # the tip output is the state's last point
    # against the default native path (numpy seed): equal to the Newton tolerance
    default = arm.simulate(held)
    assert np.abs(X[0] - default.x[0]).max() <= 1e-8
    assert np.abs(X - default.x[np.rint(res["time"] / 0.03).astype(int)]).max() <= 1e-6


def _arm_with(arm, name, value):
    """Native arm with one FMU parameter changed (shear modulus and bending damping kept at their
    resolved defaults: they are separate FMU parameters)."""
    from fmu_models.rod import ContinuumArm

    p = arm.params
    base = dict(shear_modulus=p.G, B_bt=p.B_bt_resolved)
    if name[-2:] in ("_x", "_y", "_z", "_1", "_2", "_3"):
        field = name[:-2] + ("s" if name.startswith("tendon_angle") else "")
        vec = list(base.get(field, getattr(p, field)))
        vec["xyz123".index(name[-1]) % 3] = value
        base[field] = tuple(vec)
    else:
        base[name] = value
    return ContinuumArm(dataclasses.replace(p, **base))


@pytest.mark.parametrize("version", VERSIONS)
def test_parameters_and_start_inputs_change_the_result_as_natively(arm_fmus, vr, arm, seed_fn, version):
    base_res, base_X, _ = _fmu_run(arm_fmus[version], vr, 6, 0.03)
    changes = {"youngs_modulus": 40e9, "density": 20000.0, "tendon_compliance": 3e-3, "gravity_x": -4.0,
               "tip_force_y": 0.01, "alpha": -0.1}
    for name, value in changes.items():
        res, X, held = _fmu_run(arm_fmus[version], vr, 6, 0.03, start_values={name: value})
        ref = _native(_arm_with(arm, name, value), seed_fn, held, res)
        assert np.abs(X - ref).max() <= 1e-12, name
        assert np.abs(X - base_X).max() > 1e-7, f"{name} has no effect"
    # start input: the FMU starts at rest under it
    res, X, held = _fmu_run(arm_fmus[version], vr, 6, 0.03, start_values={"u3": 0.006},
                            u_fn=lambda t: np.column_stack([0 * t, 0 * t, 0.006 + 0 * t]))
    ref = _native(arm, seed_fn, held, res)
    assert np.abs(X - ref).max() <= 1e-12 and np.abs(X - base_X).max() > 1e-4
    assert np.abs(X[-1] - X[0]).max() <= 1e-9  # at rest


def _start(inst, version):
    if version == 2:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
    else:
        inst.enterInitializationMode(startTime=0.0)
    inst.exitInitializationMode()


def _get(inst, version, vrs):
    return np.array(inst.getReal(vrs) if version == 2 else inst.getFloat64(vrs))


def _set(inst, version, vrs, vals):
    (inst.setReal if version == 2 else inst.setFloat64)(list(vrs), list(vals))


@pytest.mark.parametrize("version", VERSIONS)
def test_api_state_refusals_and_failures(arm_fmus, vr, version):
    fmu = arm_fmus[version]
    x_vrs = [vr[n] for n in _names(vr)]
    u1, fx, dtv = vr["u1"], vr["tip_force_x"], vr["dt"]
    log = []
    a, b = open_instance(fmu, log, name="a"), open_instance(fmu, name="b")
    try:
        with refused(a):  # tendon pull-in out of range
            _set(a, version, [u1], [0.03])
        with refused(a):  # non-physical parameters
            _set(a, version, [vr["radius"]], [0.0])
        with refused(a):
            _set(a, version, [vr["alpha"]], [0.2])
        with refused(a):  # the state is calculated, not a start value
            _set(a, version, [x_vrs[0]], [0.0])
        _set(b, version, [fx], [0.01])
        _start(a, version)
        _start(b, version)

        def run(inst, n, t0=0.0):
            out = []
            for k in range(n):
                _set(inst, version, [u1], [0.01 * np.sin(0.7 * (k + t0 / 0.03))])
                inst.doStep(currentCommunicationPoint=t0 + k * 0.03, communicationStepSize=0.03)
                out.append(_get(inst, version, x_vrs))
            return np.array(out)

        xa = np.concatenate([run(a, 1, 0.03 * k) for k in range(8)])
        xb = run(b, 8)
        assert np.abs(xa - xb).max() > 1e-6  # b carries its tip force; a is unaffected
        with refused(a):  # a fixed parameter (geometry) cannot change in step mode
            _set(a, version, [vr["radius"]], [0.8e-3])
        with refused(a):  # not a multiple of dt
            a.doStep(currentCommunicationPoint=8 * 0.03, communicationStepSize=0.04)
        # FMU state and its serialisation replay bit-identically
        s = a.getFMUstate() if version == 2 else a.getFMUState()
        blob = a.serializeFMUstate(s) if version == 2 else a.serializeFMUState(s)
        first = run(a, 4, 8 * 0.03)
        (a.setFMUstate if version == 2 else a.setFMUState)(s)
        assert np.array_equal(run(a, 4, 8 * 0.03), first)
        s2 = a.deSerializeFMUstate(blob) if version == 2 else a.deserializeFMUState(blob)
        (a.setFMUstate if version == 2 else a.setFMUState)(s2)
        assert np.array_equal(run(a, 4, 8 * 0.03), first)
        # reset and rerun: bit-identical
        a.reset()
        _start(a, version)
        assert np.array_equal(np.concatenate([run(a, 1, 0.03 * k) for k in range(8)]), xa)
        # a step whose Newton solve fails (5 N step load at the tip): Discard, logged, state kept
        before = _get(a, version, x_vrs)
        _set(a, version, [fx], [5.0])  # tunable
        with pytest.raises(FMICallException) as err:
            a.doStep(currentCommunicationPoint=8 * 0.03, communicationStepSize=0.03)
        assert err.value.status == 2
        assert np.array_equal(_get(a, version, x_vrs), before) and np.isfinite(before).all()
        assert any(st == 2 and "failed (solver residual" in m for st, _, m in log)
        if version == 2:
            from fmpy.fmi2 import fmi2Terminated

            assert a.getBooleanStatus(fmi2Terminated)
        # the saved state brings the instance back
        (a.setFMUstate if version == 2 else a.setFMUState)(s)
        _set(a, version, [fx], [0.0])
        assert np.array_equal(run(a, 4, 8 * 0.03), first)
        for st in (s, s2):
            (a.freeFMUstate if version == 2 else a.freeFMUState)(st)
        # dt is a fixed parameter: half the period means two samples per 0.03 s step
        a.reset()
        _set(a, version, [dtv], [0.015])
        _start(a, version)
        a.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.03)
        assert _get(a, version, [0])[0] == pytest.approx(0.03, abs=1e-15)
        with refused(a):
            a.doStep(currentCommunicationPoint=0.03, communicationStepSize=0.02)
        # an impossible start (huge tip load): initialization fails with a message
        a.reset()
        _set(a, version, [fx], [5000.0])
        if version == 2:
            a.setupExperiment(startTime=0.0)
            a.enterInitializationMode()
        else:
            a.enterInitializationMode(startTime=0.0)
        with pytest.raises(FMICallException):
            a.exitInitializationMode()
        assert any("initialization failed" in m for _, _, m in log)
    finally:
        for inst in (a, b):
            try:
                inst.terminate()
            except FMICallException:
                pass
            inst.freeInstance()


@pytest.mark.parametrize("version", VERSIONS)
def test_tunable_parameters_change_between_steps_as_the_native_step(arm_fmus, vr, arm, seed_fn, version):
    """Material stiffness and a tip load changed after 4 samples: the FMU equals the native
    compiled contract step fed with the changed parameter vector from then on."""
    from fmu_models.rod.params import PARAM_NAMES

    inst = open_instance(arm_fmus[version])
    x_vrs = [vr[n] for n in _names(vr)]
    u = np.array([0.006, 0.0, 0.002])
    try:
        _set(inst, version, [vr["u1"], vr["u2"], vr["u3"]], list(u))
        _start(inst, version)
        got = [_get(inst, version, x_vrs)]
        for k in range(8):
            if k == 4:
                _set(inst, version, [vr["youngs_modulus"], vr["tip_force_y"]], [45e9, 0.01])
            inst.doStep(currentCommunicationPoint=k * 0.03, communicationStepSize=0.03)
            got.append(_get(inst, version, x_vrs))
    finally:
        inst.terminate()
        inst.freeInstance()
    p = arm.param_vector()
    eq = arm.equilibrium(u, seed=np.asarray(seed_fn(u, p)).ravel(), keep_state=True)
    step = arm.step_function(compiled=True)
    S, ref = eq.info["sim_state"], [eq.x]
    for k in range(8):
        if k == 4:
            p = p.copy()
            p[PARAM_NAMES.index("youngs_modulus")], p[PARAM_NAMES.index("tip_force_y")] = 45e9, 0.01
        S, x, res = step(S, u, p)
        assert float(res) <= arm.params.tol
        ref.append(np.asarray(x).ravel())
    got, ref = np.array(got), np.array(ref)
    assert np.abs(got - ref).max() <= 1e-12
    assert np.abs(got[-1] - got[4]).max() > 1e-5  # the change acts


@pytest.mark.parametrize("version", VERSIONS)
def test_calculated_values_are_available_in_initialization_mode(arm_fmus, vr, version):
    inst = open_instance(arm_fmus[version])
    tip = [vr["tip.p[1]"], vr["tip.p[2]"], vr["tip.p[3]"]]
    try:
        if version == 2:
            inst.setupExperiment(startTime=0.0)
            inst.enterInitializationMode()
        else:
            inst.enterInitializationMode(startTime=0.0)
        straight = _get(inst, version, tip)
        _set(inst, version, [vr["u1"]], [0.01])  # a new start input invalidates the solve
        bent = _get(inst, version, tip)
        inst.exitInitializationMode()
        assert np.array_equal(_get(inst, version, tip), bent)
        assert abs(bent[0] - straight[0]) > 1e-3 and straight[2] > 0.39
    finally:
        inst.terminate()
        inst.freeInstance()


#: A changed value for every arm parameter but dt (tested above: it changes the sample grid).
ALL_CHANGES = {"length": 0.45, "radius": 0.75e-3, "youngs_modulus": 45e9, "shear_modulus": 15e9, "density": 20000.0,
               "tendon_offset": 0.018, "tendon_angle_1": 0.2, "tendon_angle_2": 2.2, "tendon_angle_3": 4.0,
               "tendon_base_length": 0.05, "tendon_compliance": 3e-3, "B_se_1": 1e-2, "B_se_2": 1e-2, "B_se_3": 1e-2,
               "B_bt_1": 2e-4, "B_bt_2": 2e-4, "B_bt_3": 1e-4, "drag_1": 0.5, "drag_2": 0.5, "drag_3": 0.5,
               "gravity_x": -4.0, "gravity_y": 2.0, "gravity_z": -3.0, "tip_force_x": 0.01, "tip_force_y": 0.01,
               "tip_force_z": -0.05, "tip_moment_x": 1e-3, "tip_moment_y": 1e-3, "tip_moment_z": 1e-3, "alpha": -0.1}


@pytest.mark.parametrize("version", VERSIONS)
def test_every_parameter_changes_the_result_as_natively(arm_fmus, vr, arm, seed_fn, version):
    from fmu_models.rod.params import PARAM_NAMES

    assert set(ALL_CHANGES) == set(PARAM_NAMES) - {"dt"}
    _, base_X, _ = _fmu_run(arm_fmus[version], vr, 5, 0.03)
    for name, value in ALL_CHANGES.items():
        res, X, held = _fmu_run(arm_fmus[version], vr, 5, 0.03, start_values={name: value})
        ref = _native(_arm_with(arm, name, value), seed_fn, held, res)
        assert np.abs(X - ref).max() <= 1e-12, name
        assert np.abs(X - base_X).max() > 0, f"{name} has no effect"


def test_fmu_initial_state_is_the_native_rest_state(arm, seed_fn):
    """The FMU's init Function (seed, static solve, load ramps, sim_state assembly) against
    ``ContinuumArm.equilibrium(..., keep_state=True)`` from the same seed: guards the sim_state
    layout the FMU assembles (``RodModel.rest_sim_state``)."""
    from fmu_models.packaging.spec import fmu_spec

    spec = fmu_spec(arm)
    p = arm.param_vector()
    for u in (np.zeros(3), np.array([0.01, -0.004, 0.0]), np.array([0.0, 0.02, 0.02])):
        S0, x0, res = (np.asarray(o, dtype=float).ravel() for o in spec.init(np.zeros(arm.n_x), u, p))
        eq = arm.equilibrium(u, seed=np.asarray(seed_fn(u, p)).ravel(), keep_state=True)
        native_S = np.asarray(eq.info["sim_state"], dtype=float).ravel()
        assert S0.shape == native_S.shape == (arm.n_sim_state,)
        assert np.abs(S0 - native_S).max() <= 1e-12 * max(1.0, np.abs(native_S).max())
        assert np.abs(x0 - eq.x).max() <= 1e-12 and res[0] <= arm.params.tol
        seed_np = arm.seed(u)
        assert np.abs(np.asarray(seed_fn(u, p)).ravel() - seed_np).max() <= 1e-12 * max(1.0, np.abs(seed_np).max())


@pytest.mark.parametrize("version", VERSIONS)
def test_reference_result_inside_fmu_equals_default_run(arm_fmus, version):
    import zipfile

    with zipfile.ZipFile(arm_fmus[version]) as z:
        text = z.read("resources/reference/continuum_arm_ref.csv").decode().splitlines()
    header = [h.strip('"') for h in text[0].split(",")]
    ref = np.loadtxt(text[1:], delimiter=",")
    assert header[1:4] == ["point0.p[1]", "point0.p[2]", "point0.p[3]"] and header[-3:] == ["tip.p[1]", "tip.p[2]", "tip.p[3]"]
    res = fmpy.simulate_fmu(str(arm_fmus[version]), output=header[1:])
    got = np.column_stack([res["time"]] + [res[n] for n in header[1:]])
    assert got.shape == ref.shape == (31, 148) and np.abs(got - ref).max() <= 1e-12
