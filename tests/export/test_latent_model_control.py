"""A latent-state model in closed loop: N4SID, saved and loaded, drives the stiff arm in MPController.

N4SID's internal state is its latent state; the controller starts from ``encode(x)`` of the
measured arm state and predicts the tip through ``casadi_output``. Its step is affine, so the
controller runs the condensed QP. Fitted on a few short trajectories it is a rough model, so the
check is what the controller guarantees whatever the model: every QP solved, no plant failure,
and, being offset-free, a small error at the end of a point move.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from anchortools import load_dataset, load_predictor, save_predictor
from anchortools.data.generation import generate_dataset
from anchortools.models.baselines import N4SID
from anchortools.studies.regimes import ARMS
from export import MPController, is_affine
from export.arm_control import run_arm_control


@pytest.fixture(scope="module")
def n4sid_file(tmp_path_factory):
    arm = ARMS["stiff"]
    out = tmp_path_factory.mktemp("n4sid_arm")
    preset = dataclasses.replace(arm.generation("quick"), n_equilibria=3, n_train=6, n_test=1, n_steps=120,
                                 equilibria_per_task=3)
    generate_dataset(out / "data", preset=preset, plant_factory=arm.plant, workers=1, seed=0, progress=False)
    save_predictor(N4SID().fit(load_dataset(out / "data").train), out / "n4sid.npz")
    return out / "n4sid.npz"


def test_n4sid_drives_the_arm(n4sid_file, tmp_path):
    model = load_predictor(n4sid_file)
    assert model.n_z_ < model.n_x_ and is_affine(model)
    arm = ARMS["stiff"].plant()
    tip = arm.state_layout().field_index("p", 5)
    ctl = MPController(model, tip, arm.u_min, arm.u_max)
    assert ctl.method == "qp"
    result = run_arm_control({"n4sid": model}, ["point"], tmp_path / "ctl", n_steps=60, variants=("mpc",),
                             record=False, log=lambda m: None)
    (row,) = [r for r in result["rows"] if r["model"] == "n4sid"]
    assert row["plant_failures"] == 0 and row["unsolved"] == 0
    assert row["final_error_cm"] < 1.0
    assert np.isfinite(row["tip_rmse_cm"])
