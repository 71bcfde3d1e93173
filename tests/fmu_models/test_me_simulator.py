"""The one-sample FMU simulators of :mod:`fmu_models.packaging`: Model Exchange stepped by RK4
here (:class:`~fmu_models.packaging.me_simulator.MESimulator`) against the Co-Simulation FMU
that embeds the same RK4 (:class:`~fmu_models.packaging.cosim.FMUSimulator`), and the
simulators' one-line refusals."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmu_models.packaging.cosim import FMUSimulator  # noqa: E402
from fmu_models.packaging.me_simulator import MESimulator  # noqa: E402
from fmu_testing import cached_fmu  # noqa: E402


@pytest.fixture(scope="module")
def vdp_cs():
    return cached_fmu("van_der_pol", 2, "cs")  # dt = 0.02 s, RK4 with 10 steps inside


@pytest.fixture(scope="module")
def vdp_me():
    return cached_fmu("van_der_pol", 3, "me")


def test_me_simulator_steps_like_the_co_simulation_fmu(vdp_cs, vdp_me):
    """50 samples of Van der Pol under a varying input: RK4 here equals the CS FMU's RK4."""
    with MESimulator(vdp_me, state_names=["x1", "x2"]) as me, FMUSimulator(vdp_cs, state_names=["x1", "x2"]) as cs:
        np.testing.assert_array_equal(me.reset([0.3]), cs.reset([0.3]))
        assert me.dt == cs.dt == 0.02
        assert me.input_names == cs.input_names == ("u",)
        for k in range(50):
            u = [2.0 * np.sin(0.2 * k)]
            np.testing.assert_allclose(me.step(u), cs.step(u), rtol=0, atol=1e-12)
        assert me.time == pytest.approx(cs.time) and me.time == pytest.approx(1.0)
    assert me._inst is None and cs._inst is None  # closed by the with block


def test_simulator_refusals(vdp_cs, vdp_me):
    with pytest.raises(ValueError, match="MESimulator: .* has no Model Exchange interface"):
        MESimulator(vdp_cs)
    with pytest.raises(ValueError, match="FMUSimulator: .* has no Co-Simulation interface"):
        FMUSimulator(vdp_me)
    with pytest.raises(ValueError, match="substeps must be >= 1, got 0"):
        MESimulator(vdp_me, substeps=0)
    with MESimulator(vdp_me, state_names=["x1", "x2"]) as me:
        with pytest.raises(RuntimeError, match=r"MESimulator.step: call reset\(\) first"):
            me.step([0.0])
        me.reset()
        for bad in ([0.0, 1.0], [np.nan]):
            with pytest.raises(ValueError, match="MESimulator: u must be 1 finite numbers"):
                me.step(bad)
