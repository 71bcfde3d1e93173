"""Independent importers and checkers of the FMI 2.0 Co-Simulation FMUs.

* libcosim (Open Simulation Platform, C++; ``libcosimpy``), in a child process, at a fixed step
  with per-step input overrides, must agree with FMPy (it has its own FMI loader and master);
* ``fmutool -check`` (fmu-manipulation-toolbox) is a second XSD + semantic validator, for
  FMI 2 and FMI 3 FMUs.

Both packages are optional: the tests skip when they are missing.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmu_models.packaging.importers import libcosim_available, run_libcosim  # noqa: E402
from fmu_testing import cached_fmu, input_signal  # noqa: E402

needs_libcosim = pytest.mark.skipif(not libcosim_available(), reason="libcosimpy not installed")
CASES = {
    "van_der_pol": (0.02, 80, ["u"], ["x1", "x2"], {"mu": 1.7}),
    "pendulum_cart": (0.02, 80, ["u"], ["phi", "phidot", "tip.p[1]", "tip.p[2]"], {"l": 0.7, "phi": 0.4}),
    "continuum_arm": (0.03, 12, ["u1", "u2", "u3"], [f"point{k}.p[{i}]" for k in (3, 5) for i in (1, 2, 3)]
                      + ["tip.p[1]", "tip.p[3]", "point5.omega[2]"], {"tip_force_y": 0.01}),
}


def _inputs(names, n):
    k = np.arange(n + 1)
    cols = [0.01 * np.sin(0.4 * k + j) if len(names) > 1 else 0.7 * np.sin(0.2 * k) for j in range(len(names))]
    return np.column_stack(cols)


@needs_libcosim
@pytest.mark.parametrize("plant", sorted(CASES))
def test_libcosim_agrees_with_fmpy(plant):
    dt, n, in_names, record, start = CASES[plant]
    fmu = cached_fmu(plant, 2, "cs")
    U = _inputs(in_names, n)
    # the initial inputs as start values: libcosim overrides inputs only from the first step on,
    # FMPy applies them before initialization (the arm starts at rest under them)
    start = {**start, **{nm: float(U[0, j]) for j, nm in enumerate(in_names)}}
    t_lc, v_lc = run_libcosim(fmu, dt, n, record, inputs={nm: U[:n, j] for j, nm in enumerate(in_names)},
                              start_values=start)
    res = fmpy.simulate_fmu(str(fmu), stop_time=n * dt, output_interval=dt, start_values=start,
                            input=input_signal(in_names, np.arange(n + 1) * dt, U), output=record)
    assert res["time"][-1] == pytest.approx(n * dt)
    v_fp = np.column_stack([res[r] for r in record])[1:]
    assert np.allclose(t_lc, res["time"][1:], rtol=0, atol=1e-12)
    assert np.abs(v_lc - v_fp).max() <= 1e-12 * max(1.0, np.abs(v_fp).max())


@pytest.mark.skipif(shutil.which("fmutool") is None and not (Path(sys.executable).parent / "fmutool").exists(),
                    reason="fmu-manipulation-toolbox not installed")
@pytest.mark.parametrize("plant,version", [("van_der_pol", 2), ("van_der_pol", 3), ("pendulum_cart", 2),
                                           ("continuum_arm", 2), ("continuum_arm", 3)])
def test_fmutool_check_reports_compliance(plant, version):
    exe = shutil.which("fmutool") or str(Path(sys.executable).parent / "fmutool")
    out = subprocess.run([exe, "-input", str(cached_fmu(plant, version, "cs")), "-check"], capture_output=True,
                         text=True, timeout=120)
    text = out.stdout + out.stderr
    assert f"compliant with FMI-{version}.0" in text and f"No semantic error against the FMI-{version} standard" in text, text


@pytest.mark.parametrize("plant", ["van_der_pol", "continuum_arm"])
def test_pure_c_master_agrees_with_fmpy_bit_for_bit(plant):
    """The project's minimal C master (no Python in the host) against FMPy, with inputs."""
    from fmu_models.packaging.importers import run_c_master

    dt, n = {"van_der_pol": (0.02, 100), "continuum_arm": (0.03, 10)}[plant]
    record = {"van_der_pol": ["x1", "x2"], "continuum_arm": ["tip.p[1]", "tip.p[3]", "point3.q[1]"]}[plant]
    start = {"van_der_pol": {"mu": 1.3, "u": 0.2, "x2": 0.5}, "continuum_arm": {"tip_force_y": 0.02}}[plant]
    fmu = cached_fmu(plant, 2, "cs")
    in_names = ["u"] if plant == "van_der_pol" else ["u1", "u2", "u3"]
    U = _inputs(in_names, n)
    start = {**start, **{nm: float(U[0, j]) for j, nm in enumerate(in_names)}}
    t, v = run_c_master(fmu, dt, n, record, start_values=start, inputs={nm: U[:n, j] for j, nm in enumerate(in_names)})
    res = fmpy.simulate_fmu(str(fmu), stop_time=n * dt, output_interval=dt, start_values=start, output=record,
                            input=input_signal(in_names, np.arange(n + 1) * dt, U))
    assert np.allclose(t, res["time"], rtol=0, atol=1e-12)
    assert np.array_equal(v, np.column_stack([res[r] for r in record]))


@pytest.mark.skipif(__import__("fmu_models.packaging.importers", fromlist=["x"]).fmucontainer_exe() is None,
                    reason="fmu-manipulation-toolbox not installed")
@pytest.mark.parametrize("plant,version", [("van_der_pol", 2), ("van_der_pol", 3), ("continuum_arm", 2)])
def test_fmu_container_runtime_agrees_with_fmpy(plant, version):
    """fmu-manipulation-toolbox's container (its own C runtime loads and steps our FMU), run by
    FMPy in a child process, against FMPy on our FMU directly."""
    from fmu_models.packaging.importers import run_container

    dt, n, in_names, record, _ = CASES[plant]
    n = min(n, 40)
    fmu = cached_fmu(plant, version, "cs")
    t = np.arange(n + 1) * dt
    U = _inputs(in_names, n)
    got = run_container(fmu, dt, n * dt, in_names, record, signal={nm: (t, U[:, j]) for j, nm in enumerate(in_names)})
    res = fmpy.simulate_fmu(str(fmu), stop_time=n * dt, output_interval=dt, input=input_signal(in_names, t, U),
                            output=record)
    assert got["time"][-1] == pytest.approx(n * dt) and got["time"].shape == res["time"].shape
    for r in record:
        assert np.abs(got[r] - res[r]).max() <= 1e-12 * max(1.0, np.abs(res[r]).max()), r
