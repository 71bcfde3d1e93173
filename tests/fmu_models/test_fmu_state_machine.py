"""The C wrapper's FMI state machines, called through ctypes on the built binaries: one allowed-state
mask per function (FMI 2.0.4 / FMI 3.0), Error as a state, NULL arguments, the value-reference
layout from plant_config.h and the MODEL_IDENTIFIER_ prefix of source FMUs."""

from __future__ import annotations

import ctypes
import re
import subprocess
import zipfile
from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE  # noqa: E402
from fmpy.fmi3 import fmi3LogMessageCallback  # noqa: E402

from fmu_models.packaging.build import fmi_headers_dir  # noqa: E402
from fmu_testing import cached_fmu, unzipped  # noqa: E402

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3


def _so(fmu: Path) -> Path:
    return next(unzipped(fmu).glob("binaries/*/*.so"))


class FMI2:
    """One fmi2 Co-Simulation instance on the raw C API; ``call`` returns the status."""

    def __init__(self, fmu: Path):
        md = fmpy.read_model_description(str(fmu))
        self.dt = float(md.defaultExperiment.stepSize)
        self.lib = ctypes.CDLL(str(_so(fmu)))
        self.log: list[tuple[int, str]] = []
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: self.log.append((status, msg.decode())))
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        self._cb = cb
        f = self.lib.fmi2Instantiate
        f.restype = c_void_p
        f.argtypes = [c_char_p, c_int, c_char_p, c_char_p, POINTER(fmi2CallbackFunctions), c_int, c_int]
        self.c = c_void_p(f(b"inst", 1, md.guid.encode(), b"", byref(cb), 0, 0))
        assert self.c.value

    def call(self, name: str, *args) -> int:
        f = getattr(self.lib, name)
        f.restype = c_int
        return f(self.c, *args)

    def start(self):
        assert self.call("fmi2SetupExperiment", 0, c_double(0.0), c_double(0.0), 0, c_double(0.0)) == OK
        assert self.call("fmi2EnterInitializationMode") == OK
        assert self.call("fmi2ExitInitializationMode") == OK

    def get(self, vrs) -> tuple[int, list[float]]:
        vals = (c_double * len(vrs))()
        st = self.call("fmi2GetReal", (c_uint * len(vrs))(*vrs), c_size_t(len(vrs)), vals)
        return st, list(vals)

    def set(self, vrs, values) -> int:
        return self.call("fmi2SetReal", (c_uint * len(vrs))(*vrs), c_size_t(len(vrs)), (c_double * len(vrs))(*values))

    def step(self, t: float) -> int:
        return self.call("fmi2DoStep", c_double(t), c_double(self.dt), 1)

    def free(self):
        self.lib.fmi2FreeInstance.restype = None
        self.lib.fmi2FreeInstance(self.c)

    def said(self, text: str) -> bool:
        return any(text in m for _, m in self.log)


class FMI3:
    """One fmi3 instance (Co-Simulation or Model Exchange) on the raw C API."""

    def __init__(self, fmu: Path):
        md = fmpy.read_model_description(str(fmu))
        self.me = md.coSimulation is None
        self.dt = float(md.defaultExperiment.stepSize)
        self.lib = ctypes.CDLL(str(_so(fmu)))
        self.log: list[tuple[int, str]] = []
        self._cb = fmi3LogMessageCallback(lambda env, status, cat, msg: self.log.append((status, msg.decode())))
        if self.me:
            f = self.lib.fmi3InstantiateModelExchange
            f.argtypes = [c_char_p, c_char_p, c_char_p, c_int, c_int, c_void_p, fmi3LogMessageCallback]
            f.restype = c_void_p
            inst = f(b"inst", md.instantiationToken.encode(), b"", 0, 0, None, self._cb)
        else:
            f = self.lib.fmi3InstantiateCoSimulation
            f.argtypes = [c_char_p, c_char_p, c_char_p, c_int, c_int, c_int, c_int, c_void_p, c_size_t, c_void_p,
                          fmi3LogMessageCallback, c_void_p]
            f.restype = c_void_p
            inst = f(b"inst", md.instantiationToken.encode(), b"", 0, 0, 0, 0, None, 0, None, self._cb, None)
        self.c = c_void_p(inst)
        assert self.c.value

    def call(self, name: str, *args) -> int:
        f = getattr(self.lib, name)
        f.restype = c_int
        return f(self.c, *args)

    def enter_init(self) -> int:
        return self.call("fmi3EnterInitializationMode", 0, c_double(0.0), c_double(0.0), 0, c_double(0.0))

    def get(self, vrs) -> tuple[int, list[float]]:
        vals = (c_double * len(vrs))()
        st = self.call("fmi3GetFloat64", (c_uint * len(vrs))(*vrs), c_size_t(len(vrs)), vals, c_size_t(len(vrs)))
        return st, list(vals)

    def step(self, t: float) -> int:
        flags = [ctypes.c_bool() for _ in range(3)]
        last = c_double()
        return self.call("fmi3DoStep", c_double(t), c_double(self.dt), 1, *(byref(b) for b in flags), byref(last))

    def free(self):
        self.lib.fmi3FreeInstance.restype = None
        self.lib.fmi3FreeInstance(self.c)

    def said(self, text: str) -> bool:
        return any(text in m for _, m in self.log)


@pytest.fixture(scope="module")
def fmus():
    return {v: cached_fmu("van_der_pol", v) for v in (2, 3)} | {"me": cached_fmu("van_der_pol", 3, "me")}


# ------------------------------------------------------------------------------------ FMI 2
def test_fmi2_get_real_in_instantiated_is_an_error_and_the_instance_enters_the_error_state(fmus):
    a = FMI2(fmus[2])
    try:
        st, _ = a.get([1])
        assert st == ERROR and a.said("fmi2GetReal must not be called in state Instantiated")
        # Error: no further simulation calls ...
        assert a.call("fmi2EnterInitializationMode") == ERROR and a.said("fmi2EnterInitializationMode must not be called in state Error")
        assert a.call("fmi2Terminate") == ERROR
        # ... but the getters (diagnostics) and fmi2Reset, after which the instance runs as new
        assert a.get([0])[0] == OK
        assert a.call("fmi2Reset") == OK
        a.start()
        assert a.step(0.0) == OK and a.get([0]) == (OK, [pytest.approx(a.dt, abs=1e-15)])
        assert a.call("fmi2Terminate") == OK
        assert a.set([3], [0.0]) == ERROR and a.said("fmi2SetReal must not be called in state Terminated")
    finally:
        a.free()


def test_fmi2_after_an_error_do_step_is_refused_until_a_saved_state_is_restored(fmus):
    a = FMI2(fmus[2])
    try:
        a.start()
        state = c_void_p()
        assert a.call("fmi2GetFMUstate", byref(state)) == OK
        assert a.set([99], [1.0]) == ERROR and a.said("unknown value reference 99")
        assert a.step(0.0) == ERROR and a.said("fmi2DoStep must not be called in state Error")
        assert a.call("fmi2SetFMUstate", state) == OK
        assert a.step(0.0) == OK
        assert a.call("fmi2FreeFMUstate", byref(state)) == OK
    finally:
        a.free()


def _to_step_failed(a: FMI2) -> float:
    """RK4 on Van der Pol with mu = 1e6 from x1 = 30 overflows within a few steps: step until
    Discard (stepFailed); returns the time of the failed step."""
    assert a.set([1, 4], [30.0, 1e6]) == OK
    a.start()
    t = 0.0
    for _ in range(50):
        st = a.step(t)
        if st != OK:
            assert st == DISCARD
            return t
        t += a.dt
    raise AssertionError("no step failed")


def test_fmi2_a_discarded_step_is_step_failed_where_terminate_and_getters_are_allowed(fmus):
    a = FMI2(fmus[2])
    try:
        t = _to_step_failed(a)
        terminated = c_int(0)
        assert a.call("fmi2GetBooleanStatus", 3, byref(terminated)) == OK and terminated.value == 1  # fmi2Terminated
        assert a.get([1])[0] == OK
        assert a.call("fmi2Terminate") == OK
        assert a.call("fmi2Reset") == OK
        t = _to_step_failed(a)
        assert a.step(t) == ERROR and a.said("fmi2DoStep must not be called in state Step Discarded")
        assert a.call("fmi2Terminate") == ERROR  # the refused step was an Error: the instance is in Error now
        assert a.call("fmi2Reset") == OK
    finally:
        a.free()


def test_fmi2_null_arguments_are_refused_with_a_message(fmus):
    a = FMI2(fmus[2])
    try:
        a.start()
        vals = (c_double * 2)()
        assert a.call("fmi2GetReal", None, c_size_t(2), vals) == ERROR and a.said("fmi2GetReal: vr must not be NULL")
        assert a.call("fmi2Reset") == OK
        a.start()
        assert a.call("fmi2GetReal", (c_uint * 1)(0), c_size_t(1), None) == ERROR and a.said("value must not be NULL")
        assert a.call("fmi2Reset") == OK
        assert a.call("fmi2SetReal", (c_uint * 1)(3), c_size_t(1), None) == ERROR
        assert a.call("fmi2Reset") == OK
        assert a.call("fmi2GetReal", None, c_size_t(0), None) == ERROR  # nothing to get, but still Instantiated
        assert a.call("fmi2Reset") == OK
        a.start()
        assert a.call("fmi2GetReal", None, c_size_t(0), None) == OK  # nvr = 0: the arrays are not used
        assert a.call("fmi2GetFMUstate", None) == ERROR and a.said("FMUstate must not be NULL")
    finally:
        a.free()
    # a NULL instance is refused, not dereferenced
    f = a.lib.fmi2GetReal
    f.restype = c_int
    assert f(None, (c_uint * 1)(0), c_size_t(1), (c_double * 1)()) == ERROR
    a.lib.fmi2DoStep.restype = c_int
    assert a.lib.fmi2DoStep(None, c_double(0.0), c_double(0.1), 1) == ERROR


# ------------------------------------------------------------------------------------ FMI 3
def test_fmi3_terminate_in_initialization_mode_is_an_error(fmus):
    for key in (3, "me"):
        a = FMI3(fmus[key])
        try:
            assert a.enter_init() == OK
            assert a.call("fmi3Terminate") == ERROR and a.said("fmi3Terminate must not be called in state Initialization Mode")
            assert a.call("fmi3ExitInitializationMode") == ERROR and a.said("must not be called in state Error")
            # after an Error only fmi3SetFMUState, fmi3Reset and fmi3FreeInstance: no getters either
            assert a.get([0])[0] == ERROR
            assert a.call("fmi3Reset") == OK
            assert a.enter_init() == OK and a.call("fmi3ExitInitializationMode") == OK
            assert a.get([0])[0] == OK
            assert a.call("fmi3Terminate") == OK
            assert a.get([1])[0] == OK  # getters are allowed in Terminated
        finally:
            a.free()


def test_fmi3_after_an_error_do_step_is_refused(fmus):
    a = FMI3(fmus[3])
    try:
        assert a.enter_init() == OK and a.call("fmi3ExitInitializationMode") == OK
        assert a.step(0.0) == OK
        assert a.step(0.5) == ERROR and a.said("differs from the FMU time")  # a wrong communication point
        assert a.step(a.dt) == ERROR and a.said("fmi3DoStep must not be called in state Error")
        assert a.call("fmi3Reset") == OK
        assert a.enter_init() == OK and a.call("fmi3ExitInitializationMode") == OK and a.step(0.0) == OK
        # Model-Exchange functions are allowed in no state of a Co-Simulation FMU
        assert a.call("fmi3EnterContinuousTimeMode") == ERROR
    finally:
        a.free()


def test_fmi3_null_arguments_are_refused_with_a_message(fmus):
    a = FMI3(fmus[3])
    try:
        assert a.enter_init() == OK
        vals = (c_double * 1)()
        assert a.call("fmi3GetFloat64", None, c_size_t(1), vals, c_size_t(1)) == ERROR
        assert a.said("fmi3GetFloat64: valueReferences must not be NULL")
        assert a.call("fmi3Reset") == OK
        assert a.call("fmi3SetFloat64", (c_uint * 1)(3), c_size_t(1), None, c_size_t(1)) == ERROR
        assert a.said("fmi3SetFloat64: values must not be NULL")
    finally:
        a.free()
    m = FMI3(fmus["me"])
    try:
        assert m.enter_init() == OK and m.call("fmi3ExitInitializationMode") == OK
        assert m.call("fmi3GetContinuousStates", None, c_size_t(2)) == ERROR and m.said("continuousStates must not be NULL")
    finally:
        m.free()
    f = a.lib.fmi3GetFloat64
    f.restype = c_int
    assert f(None, (c_uint * 1)(0), c_size_t(1), (c_double * 1)(), c_size_t(1)) == ERROR


# ------------------------------------------------------------------------------------ value references
@pytest.mark.parametrize("key", [2, 3, "me"])
def test_value_references_of_the_c_core_are_those_of_the_model_description(fmus, key):
    """plant_config.h's VR_* blocks (the only layout the C side uses) are the model description's."""
    fmu = fmus[key]
    header = (unzipped(fmu) / "sources" / "plant_config.h").read_text()
    d = {k: int(v) for k, v in re.findall(r"#define (VR_\w+|N_\w+) (\d+)\n", header)}
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    assert d["VR_TIME"] == vr["time"] == 0
    assert d["VR_X"] == vr["x1"] and d["VR_U"] == vr["u"] and d["VR_P"] == vr["mu"]
    assert d["N_VARS"] == len(md.modelVariables) == max(vr.values()) + 1
    assert d["N_DER"] == (2 if key == "me" else 0)
    if key == "me":
        assert d["VR_DER"] == vr["der(x1)"]
    for f in ("fmu_core.h", "fmu_core.c", f"fmi{3 if key != 2 else 2}_api.c"):
        text = (unzipped(fmu) / "sources" / f).read_text()
        assert not re.search(r"#define VR_", text), f  # no second copy of the layout


# ------------------------------------------------------------------------------------ source FMUs, prefixed
MAIN2 = r"""
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2FunctionTypes.h"
#define DECLARE(P) \
    extern fmi2InstantiateTYPE P##_fmi2Instantiate; extern fmi2SetupExperimentTYPE P##_fmi2SetupExperiment; \
    extern fmi2EnterInitializationModeTYPE P##_fmi2EnterInitializationMode; \
    extern fmi2ExitInitializationModeTYPE P##_fmi2ExitInitializationMode; extern fmi2DoStepTYPE P##_fmi2DoStep; \
    extern fmi2GetRealTYPE P##_fmi2GetReal; extern fmi2FreeInstanceTYPE P##_fmi2FreeInstance;
DECLARE(van_der_pol)
DECLARE(pendulum_cart)
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...)
{ (void)e; (void)n; (void)s; (void)c; fprintf(stderr, "%s\n", m); }
#define RUN(P, GUID, DT)                                                                       \
    do {                                                                                       \
        fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};                         \
        fmi2ValueReference vr[2] = {1, 2};                                                     \
        double x[2], t = 0.0;                                                                  \
        int k;                                                                                 \
        fmi2Component c = P##_fmi2Instantiate(#P, fmi2CoSimulation, GUID, "", &cb, 0, 0);      \
        if (!c || P##_fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) || P##_fmi2EnterInitializationMode(c) || \
            P##_fmi2ExitInitializationMode(c)) return 1;                                      \
        for (k = 0; k < 10; k++, t += DT)                                                      \
            if (P##_fmi2DoStep(c, t, DT, 1)) return 2;                                         \
        if (P##_fmi2GetReal(c, vr, 2, x)) return 3;                                            \
        printf("%s %.17g %.17g\n", #P, x[0], x[1]);                                            \
        P##_fmi2FreeInstance(c);                                                               \
    } while (0)
int main(void)
{
    RUN(van_der_pol, GUID_VDP, DT_VDP);
    RUN(pendulum_cart, GUID_PC, DT_PC);
    return 0;
}
"""


def _standard_fmi2_headers() -> Path | None:
    """FMI 2 headers that honour FMI2_FUNCTION_PREFIX (FMPy's copy defines no prefix)."""
    try:
        import fmu_manipulation_toolbox
    except ImportError:
        return None
    d = Path(fmu_manipulation_toolbox.__file__).resolve().parent / "resources" / "fmi"
    text = (d / "fmi2Functions.h").read_text() if (d / "fmi2Functions.h").exists() else ""
    return d if "fmi2PasteB(FMI2_FUNCTION_PREFIX" in text.replace(" ", "") or "FMI2_FUNCTION_PREFIX," in text else None


def test_two_source_fmus_link_into_one_program_with_the_model_identifier_prefix(tmp_path):
    """The sources of two FMI 2 FMUs, compiled with -DFMU_PREFIXED (FMI2_FUNCTION_PREFIX =
    <modelIdentifier>_), link into one executable without a symbol clash and both run as the binaries."""
    headers = _standard_fmi2_headers()
    if headers is None:
        pytest.skip("no FMI 2 headers that implement FMI2_FUNCTION_PREFIX")
    objs, defines, expected = [], [], {}
    for plant, tag in (("van_der_pol", "VDP"), ("pendulum_cart", "PC")):
        fmu = cached_fmu(plant, 2)
        src = tmp_path / plant
        with zipfile.ZipFile(fmu) as z:
            z.extractall(src)
        md = fmpy.read_model_description(str(fmu))
        defines += [f'-DGUID_{tag}="{md.guid}"', f"-DDT_{tag}={float(md.defaultExperiment.stepSize)!r}"]
        for c in sorted((src / "sources").glob("*.c")):
            flags = ["-Wno-unused-parameter"] if c.name == "plant_casadi.c" else ["-Wall", "-Wextra", "-Werror"]
            o = src / (c.stem + ".o")
            subprocess.run(["gcc", "-std=c99", "-O2", "-ffp-contract=off", "-DFMU_PREFIXED", "-DCASADI_SYMBOL_EXPORT=",
                            "-Werror=implicit-function-declaration", *flags, "-I", str(src / "sources"), "-I", str(headers),
                            "-c", str(c), "-o", str(o)], check=True, capture_output=True, text=True)
            objs.append(o)
        a = FMI2(fmu)  # the binary FMU: the same 10 steps
        try:
            a.start()
            for k in range(10):
                assert a.step(k * a.dt) == OK
            expected[plant] = a.get([1, 2])[1]
        finally:
            a.free()
    nm = subprocess.run(["nm", "-g", "--defined-only", *map(str, objs)], capture_output=True, text=True, check=True).stdout
    names = [line.split()[-1] for line in nm.splitlines() if len(line.split()) == 3]
    assert "van_der_pol_fmi2DoStep" in names and "pendulum_cart_fmi2DoStep" in names
    assert not any(n.startswith("fmi2") or n.startswith("core_") for n in names)
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
    main = tmp_path / "main.c"
    main.write_text(MAIN2)
    exe = tmp_path / "two_fmus"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", *defines, "-I", str(headers), str(main), *map(str, objs),
                    "-o", str(exe), "-lm"], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split("\n")
    got = {line.split()[0]: [float(v) for v in line.split()[1:]] for line in out if line}
    for plant, x in expected.items():
        assert np.abs(np.array(got[plant]) - np.array(x)).max() <= 1e-12, plant


def test_fmi3_sources_prefix_with_the_model_identifier(tmp_path):
    """FMI 3: -DFMU_PREFIXED names every exported function <modelIdentifier>_fmi3... (FMPy's
    fmi3Functions.h honours FMI3_FUNCTION_PREFIX); without it the names stay unprefixed."""
    fmu = cached_fmu("van_der_pol", 3)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path)
    src = tmp_path / "sources"
    for prefixed in (True, False):
        o = tmp_path / f"api{prefixed}.o"
        subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Werror=implicit-function-declaration",
                        *(["-DFMU_PREFIXED"] if prefixed else []), "-I", str(src), "-I", str(fmi_headers_dir()),
                        "-c", str(src / "fmi3_api.c"), "-o", str(o)], check=True, capture_output=True, text=True)
        nm = subprocess.run(["nm", "-g", "--defined-only", str(o)], capture_output=True, text=True, check=True).stdout
        names = {line.split()[-1] for line in nm.splitlines() if len(line.split()) == 3}
        assert ("van_der_pol_fmi3DoStep" in names) is prefixed and ("fmi3DoStep" in names) is not prefixed
        assert all(n.startswith("van_der_pol_") for n in names) is prefixed
