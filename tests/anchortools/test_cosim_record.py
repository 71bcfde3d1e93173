"""The Rerun recording of an SSP system run (``anchortools cosim SYSTEM.ssp --record``): the plant
outputs the surrogate also has are paired as truth and prediction -- drawn as the rod when they
are the arm FMU's state outputs -- and a system without such pairs records every output."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools.cli.cosim import _cosserat_layout, record_system
from fmu_models.layout import StateLayout
from fmu_models.packaging.ssp import SystemResult
from fmu_models.rod.fmu_variables import state_variables

RrdReader = pytest.importorskip("rerun.chunk").RrdReader


def _entities(path):
    return {chunk.entity_path for chunk in RrdReader(path).stream()}


def _result(plant_names, surrogate_names, n=12, seed=0):
    rng = np.random.default_rng(seed)
    names = tuple([f"plant.{m}" for m in plant_names] + [f"surrogate.{m}" for m in surrogate_names])
    return SystemResult(0.03 * np.arange(1, n + 1), names, rng.normal(size=(n, len(names))), ("u1",),
                        rng.normal(size=(n, 1)), "libcosim")


def test_the_arm_fmus_state_names_give_the_rod_layout():
    names = [v.name for v in state_variables(StateLayout.cosserat())]
    layout = _cosserat_layout(names)
    assert layout is not None and layout.n_points == 6 and layout.n_x == 144 and layout.has("p")
    assert _cosserat_layout(names[:-1]) is None and _cosserat_layout(names[24:] + names[:24]) is None
    assert _cosserat_layout(["phi", "phidot"]) is None


def test_arm_system_is_recorded_as_the_rod_with_its_surrogate(tmp_path):
    """The arm FMU has 3 tip outputs beyond its 144 states; the surrogate predicts the states."""
    states = [v.name for v in state_variables(StateLayout.cosserat())]
    paths = record_system(_result(states + ["tip.p[1]", "tip.p[2]", "tip.p[3]"], states), tmp_path)
    entities = _entities(paths[0])
    assert {"/world/truth/backbone", "/world/surrogate/backbone", "/errors/surrogate/tip_cm"} <= entities


def test_small_system_pairs_the_shared_outputs(tmp_path):
    paths = record_system(_result(["phi", "phidot", "tip.p[1]"], ["phi", "phidot"]), tmp_path / "pairs")
    entities = _entities(paths[0])
    assert any("phi" in e and "surrogate" in e for e in entities)
    assert not any("tip" in e for e in entities)  # unpaired plant outputs are left out
    alone = record_system(_result(["x1", "x2"], []), tmp_path / "alone")  # no surrogate: every output as truth
    assert any("x1" in e for e in _entities(alone[0]))
