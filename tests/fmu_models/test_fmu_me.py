"""FMI 3.0 Model-Exchange FMUs of the ODE plants against a reference integrator.

FMPy integrates the FMU with CVode (relative tolerance 1e-10); the reference is SciPy's DOP853
(rtol = atol = 1e-12) on the plant's own CasADi right-hand side. The input is a constant start
value: FMPy 0.3.32 applies ME input signals only at communication points (its CVode
right-hand side never calls ``input.apply``), so a time-varying signal is a sequence of jumps
that CVode does not restart at, and fails at tight tolerances.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
integrate = pytest.importorskip("scipy.integrate")

from fmpy.validation import validate_fmu  # noqa: E402

from fmu_testing import (  # noqa: E402
    cached_fmu,
    exported_symbols,
    fmi_function_names,
    native_ode,
    open_instance,
    refused,
)

PLANTS = ("pendulum_cart", "van_der_pol")
STATES = {"pendulum_cart": ("phi", "phidot"), "van_der_pol": ("x1", "x2")}
U0 = 0.4
TOL = 2e-7


@pytest.fixture(scope="session")
def me_fmus():
    return {p: cached_fmu(p, 3, "me") for p in PLANTS}


def _reference(plant, times, overrides=None, x0=None):
    p = native_ode(plant, overrides)
    x0 = np.array(p.default_x0 if x0 is None else x0, dtype=float)
    f = lambda t, x: p.rhs(x, [U0])  # noqa: E731
    sol = integrate.solve_ivp(f, (times[0], times[-1]), x0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=times)
    assert sol.success
    return sol.y.T


def _run(fmu, plant, start_values=None, interval=0.05):
    res = fmpy.simulate_fmu(str(fmu), stop_time=5.0, output_interval=interval, relative_tolerance=1e-10,
                            start_values={"u": U0, **(start_values or {})},
                            output=list(STATES[plant]))
    assert res["time"][-1] == pytest.approx(5.0)
    return res, np.column_stack([res[n] for n in STATES[plant]])


@pytest.mark.parametrize("plant", PLANTS)
def test_validates_and_exports_only_fmi_functions(me_fmus, plant):
    assert validate_fmu(str(me_fmus[plant])) == []
    assert exported_symbols(me_fmus[plant]) == fmi_function_names(3)
    md = fmpy.read_model_description(str(me_fmus[plant]))
    assert md.modelExchange is not None and md.coSimulation is None
    assert len(md.derivatives) == 2


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("interval", (0.05, 0.2))
def test_matches_reference_integrator(me_fmus, plant, interval):
    res, X = _run(me_fmus[plant], plant, interval=interval)
    assert np.abs(X - _reference(plant, res["time"])).max() <= TOL


@pytest.mark.parametrize("plant", PLANTS)
def test_parameters_and_start_values_change_the_result_as_in_the_reference(me_fmus, plant):
    base, Xb = _run(me_fmus[plant], plant)
    changes = {"pendulum_cart": {"m": 1.4, "c": 0.7, "l": 0.8, "g": 3.7, "M": 0.6, "phi": 0.5},
               "van_der_pol": {"mu": 2.5, "input_gain": -0.6, "x2": 1.0}}[plant]
    for name, value in changes.items():
        res, X = _run(me_fmus[plant], plant, start_values={name: value})
        if name in STATES[plant]:
            x0 = np.array(native_ode(plant).default_x0, dtype=float)
            x0[STATES[plant].index(name)] = value
            ref = _reference(plant, res["time"], x0=x0)
        else:
            ref = _reference(plant, res["time"], overrides={name: value})
        assert np.abs(X - ref).max() <= TOL, name
        assert np.abs(X - Xb).max() > 1e-3, f"{name} has no effect"


@pytest.mark.parametrize("plant", PLANTS)
def test_low_level_derivatives_state_and_refusals(me_fmus, plant):
    fmu = me_fmus[plant]
    log = []
    m = open_instance(fmu, log)
    try:
        m.setFloat64([3], [0.4])
        m.enterInitializationMode(startTime=0.0)
        m.exitInitializationMode()
        m.updateDiscreteStates()
        m.enterContinuousTimeMode()
        p = native_ode(plant)
        buf = (ctypes.c_double * 3)()
        for x in ([0.1, -0.2], [1.5, 2.0], [-3.0, 0.7]):
            m.setTime(0.3)
            m.setContinuousStates((ctypes.c_double * 2)(*x), 2)
            m.getContinuousStateDerivatives(buf, 2)
            assert np.array_equal(np.array(buf[:2]), p.rhs(np.array(x), [0.4]))
        state = m.getFMUState()
        blob = m.serializeFMUState(state)
        m.setContinuousStates((ctypes.c_double * 2)(9.0, 9.0), 2)
        m.setFMUState(m.deserializeFMUState(blob))
        m.getContinuousStates(buf, 2)
        assert buf[:2] == [-3.0, 0.7]
        with refused(m):  # wrong number of states
            m.getContinuousStates(buf, 3)
        with refused(m):  # a fixed-during-integration parameter: only in event mode
            m.setFloat64([4], [0.9])
        m.enterEventMode()
        m.setFloat64([4], [0.9])  # tunable parameters change in event mode
        der_vr = next(v.valueReference for v in fmpy.read_model_description(str(fmu)).modelVariables
                      if v.name.startswith("der("))
        with refused(m):  # derivatives are not settable
            m.setFloat64([der_vr], [0.0])
        assert any("not settable" in msg for _, _, msg in log)
    finally:
        m.terminate()
        m.freeInstance()
    from fmpy.fmi3 import FMU3Slave

    md = fmpy.read_model_description(str(fmu))
    from fmu_testing import unzipped

    s = FMU3Slave(guid=md.guid, unzipDirectory=str(unzipped(fmu)), modelIdentifier=md.modelExchange.modelIdentifier)
    with pytest.raises(Exception):  # a Model-Exchange FMU refuses Co-Simulation
        s.instantiate(logMessage=lambda *a: None)


@pytest.mark.parametrize("plant", PLANTS)
def test_declared_dependencies_match_the_fmu_numerically(me_fmus, plant):
    """Perturb each state and input of the running FMU: exactly the declared derivatives and
    outputs change."""
    fmu = me_fmus[plant]
    md = fmpy.read_model_description(str(fmu))
    declared = {u.variable.valueReference: {d.valueReference for d in (u.dependencies or [])}
                for u in list(md.outputs) + list(md.derivatives)}
    inputs = [v.valueReference for v in md.modelVariables if v.causality == "input"]
    knowns = inputs + [1, 2]
    m = open_instance(fmu)
    try:
        m.enterInitializationMode(startTime=0.0)
        m.exitInitializationMode()
        m.updateDiscreteStates()
        m.enterContinuousTimeMode()
        rng = np.random.default_rng(1)
        vals = {k: float(v) for k, v in zip(knowns, rng.uniform(0.3, 0.9, len(knowns)))}

        def apply(v):
            m.setFloat64(inputs, [v[k] for k in inputs])
            m.setContinuousStates((ctypes.c_double * 2)(v[1], v[2]), 2)

        unknowns = sorted(declared)
        apply(vals)
        base = np.array(m.getFloat64(unknowns))
        for k in knowns:
            apply({**vals, k: vals[k] + 1e-3})
            changed = {vr for vr, a, b in zip(unknowns, base, m.getFloat64(unknowns)) if a != b}
            assert changed == {vr for vr in unknowns if k in declared[vr]}, k
    finally:
        m.terminate()
        m.freeInstance()
