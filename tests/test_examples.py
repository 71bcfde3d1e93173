"""Every example runs (in its quick mode) and checks itself."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parents[1] / "examples").glob("*/example.py"))
#: Examples that take more than a few seconds run in the slow step; the default run covers their
#: code paths with cheaper tests (mpc_tip_tracking: MPController closing the loop on a plant in
#: tests/export/test_casadi_export.py::test_mpc_tracks_a_reachable_output_on_the_true_plant;
#: surrogate_side_by_side: tests/export/test_fmu_export.py, tests/fmu_models/test_ssp.py and
#: tests/anchortools/test_cosim_record.py; pendulum_feedback: tests/export/test_mpc_fmu.py;
#: softtail_recordings: two studies, 9 s; tests/anchortools/test_softtail_recordings.py runs the same path).
SLOW = {"mpc_tip_tracking", "arm_mpc", "surrogate_side_by_side", "pendulum_feedback", "softtail_recordings"}


@pytest.mark.parametrize("path", [pytest.param(p, id=p.parent.name, marks=[pytest.mark.slow] * (p.parent.name in SLOW))
                                  for p in EXAMPLES])
def test_example_runs(path):
    spec = importlib.util.spec_from_file_location(f"example_{path.parent.name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(quick=True)
