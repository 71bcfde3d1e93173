"""Helpers for testing built FMUs: per-process build cache, low-level instances with a captured
log, exported-symbol listing, input signals and native references.

Test code, not part of the installed package (it lived in ``fmu_models/packaging/testing.py``).
Importable as ``fmu_testing`` from every test (pytest puts ``tests/`` on ``sys.path`` for its
``conftest.py``). :func:`cached_fmu` builds each FMU once per test process (each xdist worker).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import functools
import re
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import fmpy
import numpy as np
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Model, FMU3Slave

from fmu_models.catalog import make_plant
from fmu_models.compile_cache import find_compiler
from fmu_models.packaging import build_fmu
from fmu_models.packaging.build import fmi_headers_dir

__all__ = ["cached_fmu", "unzipped", "open_instance", "exported_symbols", "fmi_function_names",
           "input_signal", "held_inputs", "native_ode"]

_BUILD_DIR = None


def _build_dir() -> Path:
    global _BUILD_DIR
    if _BUILD_DIR is None:
        _BUILD_DIR = Path(tempfile.mkdtemp(prefix="anchortools_test_fmus_"))
        atexit.register(shutil.rmtree, _BUILD_DIR, True)
    return _BUILD_DIR


@functools.lru_cache(maxsize=None)
def cached_fmu(plant: str, fmi_version: int, kind: str = "cs") -> Path:
    """Build once per process, into a temporary folder removed when the process exits."""
    return build_fmu(plant, _build_dir() / f"{plant}_{fmi_version}_{kind}", fmi_version=fmi_version, kind=kind)


@functools.lru_cache(maxsize=None)
def unzipped(fmu: Path) -> Path:
    """The FMU extracted once per process."""
    d = Path(tempfile.mkdtemp(prefix="anchortools_unzipped_", dir=_build_dir()))
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    return d


def open_instance(fmu: Path, log: list | None = None, name: str = "instance", guid: str | None = None):
    """An instantiated FMPy FMU2Slave/FMU3Slave/FMU3Model; log messages are appended to ``log``
    as ``(status, category, message)``.

    Parameters
    ----------
    fmu : Path
        A built FMU: FMI 2 Co-Simulation, or FMI 3 Co-Simulation or Model Exchange (the class
        follows from its model description). Extracted once per process (:func:`unzipped`).
    log : list, optional
        Receives ``(status: int, category: str, message: str)`` for every log message of the
        instance; None discards them.
    name : str
        Instance name passed to ``instantiate`` (default ``"instance"``).
    guid : str, optional
        GUID / instantiation token passed instead of the model description's (to test that
        the FMU refuses a wrong one).

    Returns
    -------
    fmpy.fmi2.FMU2Slave or fmpy.fmi3.FMU3Slave or fmpy.fmi3.FMU3Model
        Instantiated (not yet initialized); free it with ``freeInstance()``.
    """
    md = fmpy.read_model_description(str(fmu))
    kw = dict(guid=guid or md.guid, unzipDirectory=str(unzipped(fmu)), instanceName=name)
    sink = log if log is not None else []
    if md.fmiVersion == "2.0":
        kw["modelIdentifier"] = md.coSimulation.modelIdentifier
        inst = FMU2Slave(**kw)

        def logger(env, instance_name, status, category, message):
            sink.append((int(status), category.decode(), message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = defaultCallbacks.allocateMemory
        cb.freeMemory = defaultCallbacks.freeMemory
        inst._test_callbacks = cb
        inst.instantiate(callbacks=cb)
        return inst

    def log3(env, status, category, message):
        sink.append((int(status), category.decode(), message.decode()))

    if md.coSimulation is not None:
        kw["modelIdentifier"] = md.coSimulation.modelIdentifier
        inst = FMU3Slave(**kw)
    else:
        kw["modelIdentifier"] = md.modelExchange.modelIdentifier
        inst = FMU3Model(**kw)
    inst.instantiate(logMessage=log3)
    return inst


class Refusal:
    """What :func:`refused` saw: the FMI status of the refused call."""

    status: int | None = None


@contextlib.contextmanager
def refused(inst, status: int = 3):
    """The FMI call in the block must fail with ``status`` (Error). An Error puts the instance in
    the Error state, so the FMU state saved before the block is set again afterwards (besides a
    reset the way back from an Error the standard allows) and the instance goes on as before."""
    from fmpy.fmi1 import FMICallException

    v2 = type(inst).__name__.startswith("FMU2")
    get, put, free = ((inst.getFMUstate, inst.setFMUstate, inst.freeFMUstate) if v2
                      else (inst.getFMUState, inst.setFMUState, inst.freeFMUState))
    saved, seen = get(), Refusal()
    try:
        yield seen
    except FMICallException as e:
        seen.status = e.status
    finally:
        put(saved)
        free(saved)
    if seen.status is None:
        raise AssertionError("the call was not refused")
    if seen.status != status:
        raise AssertionError(f"the call was refused with status {seen.status}, expected {status}")


def exported_symbols(fmu: Path) -> set[str]:
    """Names of the defined dynamic symbols of the FMU's binary (``nm -D --defined-only``).

    Parameters
    ----------
    fmu : Path
        A built FMU; its first ``binaries/*/*.so`` is listed (needs ``nm`` on PATH).

    Returns
    -------
    set of str
        The symbol names.
    """
    so = next(unzipped(fmu).glob("binaries/*/*.so"))
    out = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def fmi_function_names(fmi_version: int) -> set[str]:
    """FMI functions of the standard headers: all 75 of FMI 3; the common and Co-Simulation
    functions of FMI 2.

    Parameters
    ----------
    fmi_version : {2, 3}
        Which standard's ``fmiNFunctions.h`` (from :func:`fmu_models.packaging.build.fmi_headers_dir`)
        is read; any value other than 3 means FMI 2.

    Returns
    -------
    set of str
        Function names such as ``"fmi3DoStep"``; for FMI 2 without the Model Exchange-only ones.
    """
    if fmi_version == 3:
        text = (fmi_headers_dir() / "fmi3Functions.h").read_text()
        return set(re.findall(r"FMI3_Export\s+(fmi3\w+)TYPE", text))
    text = (fmi_headers_dir() / "fmi2Functions.h").read_text()
    names = re.findall(r"FMI2_Export\s+(fmi2\w+)TYPE", text)
    me_only = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode", "fmi2CompletedIntegratorStep",
               "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2GetEventIndicators",
               "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates"}
    return set(names) - me_only


def input_signal(names, t, u) -> np.ndarray:
    """Structured FMPy input signal: ``time`` plus one column per input name.

    Parameters
    ----------
    names : sequence of str
        FMU input variable names, n_u of them.
    t : array (m,) s
        Sample times.
    u : array (m, n_u) or (m,)
        Input values at ``t``, columns in ``names`` order (reshaped to (m, n_u)).

    Returns
    -------
    numpy structured array (m,)
        Fields ``time`` and one per name, float64, for ``fmpy.simulate_fmu(input=...)``.
    """
    sig = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in names])
    sig["time"] = t
    u = np.asarray(u, dtype=float).reshape(len(t), -1)
    for i, n in enumerate(names):
        sig[n] = u[:, i]
    return sig


def held_inputs(u, dt: float, comm_times) -> np.ndarray:
    """The per-sample inputs an FMU sees when FMPy applies ``u`` (sampled at k dt) only at the
    communication times: sample k gets the value of the last communication point <= k dt.

    Parameters
    ----------
    u : array (n, n_u) or (n,)
        Inputs at the samples ``k dt``, k = 0 .. n - 1.
    dt : float
        Sample period (s).
    comm_times : array (m,) s
        Communication times of the FMPy run (e.g. ``result["time"]``), ascending, multiples
        of ``dt``, the first 0 (samples before it are left uninitialized).

    Returns
    -------
    array, same shape as ``u``
        Row k is ``u`` at the last communication point at or before ``k dt``.
    """
    u = np.asarray(u, dtype=float)
    idx = np.rint(np.asarray(comm_times) / dt).astype(int)
    out = np.empty_like(u)
    for j, k0 in enumerate(idx):
        k1 = idx[j + 1] if j + 1 < len(idx) else len(u)
        out[k0:k1] = u[k0]
    return out


def native_ode(plant_name: str, overrides: dict | None = None):
    """The catalogue ODE plant with some parameters replaced (same dt and sub-steps).

    Parameters
    ----------
    plant_name : str
        Catalogue name of an ODE plant (``"van_der_pol"``, ``"pendulum_cart"``).
    overrides : dict, optional
        Field name of the plant's parameter dataclass -> value (physical units, e.g.
        ``{"mu": 0.5}``); None or empty keeps the defaults.

    Returns
    -------
    ODEPlant
        A new instance with the catalogue plant's ``dt`` and ``n_substeps``.
    """
    plant = make_plant(plant_name)
    if overrides:
        params = dataclasses.replace(plant.params, **overrides)
        plant = type(plant)(params, dt=plant.dt, n_substeps=plant.n_substeps)
    return plant


def rebuild_from_sources(fmu: Path, out_dir: Path, cc: str | None = None) -> Path:
    """Compile the FMU's embedded ``sources/`` again with strict flags and repack it; the new
    binary replaces the shipped one (checks that the sources are complete and warning-clean).
    ``cc`` defaults to :func:`fmu_models.compile_cache.find_compiler`."""
    cc = cc or find_compiler() or "gcc"
    md = fmpy.read_model_description(str(fmu))
    version = int(md.fmiVersion[0])
    mid = (md.coSimulation or md.modelExchange).modelIdentifier
    root = Path(tempfile.mkdtemp(prefix="anchortools_rebuild_", dir=_build_dir()))
    with zipfile.ZipFile(fmu) as z:
        z.extractall(root)
    src = root / "sources"
    so = next(root.glob("binaries/*/*.so"))
    so.unlink()
    files = sorted(str(p) for p in src.glob("*.c"))
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden", "-ffp-contract=off",
                    "-DCASADI_SYMBOL_EXPORT=", "-Werror=implicit-function-declaration", "-I", str(src),
                    "-I", str(fmi_headers_dir()), *files, "-o", str(so), "-lm"], check=True, capture_output=True)
    assert so.name == f"{mid}.so" and version in (2, 3)
    out = Path(out_dir) / f"rebuilt_{Path(fmu).name}"
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(root.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(root).as_posix())
    shutil.rmtree(root, ignore_errors=True)
    return out
