"""The arm FMU (FMI 2 and 3 Co-Simulation) survives bang-bang inputs exactly as the native
``ContinuumArm.step`` loop, through :class:`fmu_models.packaging.cosim.FMUSimulator`."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmu_models import ContinuumArm, PlantStepError  # noqa: E402
from fmu_models.packaging.cosim import FMUSimulator  # noqa: E402
from fmu_testing import cached_fmu  # noqa: E402
from fmu_models.rod.params import U_MAX  # noqa: E402

VERSIONS = (2, 3)


@pytest.fixture(scope="module", params=[25, pytest.param(100, marks=pytest.mark.slow)], ids=lambda n: f"T{n}")
def native(request):
    """The native one-sample loop under seeded bang-bang samples (25 in the default run, the
    rescue step needed from sample 9 on; 100 under -m slow), from the FMU's seed."""
    arm = ContinuumArm()
    U = np.random.default_rng(0).choice([-U_MAX, U_MAX], size=(request.param, 3))
    u0 = np.zeros(3)
    seed = np.asarray(arm.seed_function()(u0, arm.param_vector())).ravel()
    xs = [arm.reset(x0=arm.equilibrium(u0, seed=seed, keep_state=True))]
    xs += [arm.step(u) for u in U]
    return U, np.array(xs)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_completes_bang_bang_as_native(native, version):
    U, X = native
    with FMUSimulator(cached_fmu("continuum_arm", version, "cs")) as sim:
        assert sim.dt == pytest.approx(0.03) and sim.state_names[0].startswith("point")
        assert np.array_equal(sim.u_max, np.full(3, U_MAX)) and np.array_equal(sim.u_min, np.full(3, -U_MAX))
        xs = [sim.reset(np.zeros(3))] + [sim.step(u) for u in U]
        Y = np.array(xs)
        assert Y.shape == (len(U) + 1, 144)
        assert np.abs(Y - X).max() <= 1e-9
        # reset starts over: the same run again
        assert np.array_equal(sim.reset(np.zeros(3)), Y[0])
        assert np.array_equal(sim.step(U[0]), Y[1])


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_genuine_failure_raises(version):
    """A NaN-free but impossible step (a 5 kN step load at the tip, set between samples) still
    comes back as Discard, reported as PlantStepError."""
    with FMUSimulator(cached_fmu("continuum_arm", version, "cs")) as sim:
        sim.reset(np.zeros(3))
        sim.step(np.zeros(3))
        sim.set_parameters({"tip_force_x": 5000.0})
        with pytest.raises(PlantStepError, match="sample 1"):
            sim.step(np.zeros(3))
        assert np.isfinite(sim.reset(np.zeros(3))).all()  # reset recovers after a Discard (start parameters)
        assert np.isfinite(sim.step(np.zeros(3))).all()
        with pytest.raises(ValueError, match=repr(0.03)):
            sim.step([0.03, 0.0, 0.0])
