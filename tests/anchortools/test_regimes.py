"""The arm regimes: the dynamic regime satisfies the rule of anchortools.studies.regimes (the cheap
clauses here, the data clauses on a small set in the slow test), and ``anchortools generate
--arm`` makes the regime's data."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import load_dataset
from anchortools import plant_diagnostics as pd
from anchortools.cli import main
from anchortools.data.generation import PRESETS, GenerationPreset
from anchortools.data.inputs import OOD, P2_PEAK
from anchortools.studies.regimes import ARMS, RULE, check_rule, regime_figures


def test_stiff_regime_is_the_original_data_set():
    stiff = ARMS["stiff"]
    for size in PRESETS:
        assert stiff.generation(size) is PRESETS[size]
    assert stiff.plant.target == "fmu_models:ContinuumArm" and stiff.plant.kwargs == {}


def test_dynamic_regime_presets_replace_only_the_distributions():
    dyn = ARMS["dynamic"]
    for size, base in PRESETS.items():
        g = dyn.generation(size)
        assert (g.n_equilibria, g.n_train, g.n_test, g.n_steps, g.dt) == (base.n_equilibria, base.n_train, base.n_test,
                                                                          base.n_steps, base.dt)
        assert g.train_inputs == dyn.train_inputs and g.test_inputs == dyn.test_inputs == OOD
    with pytest.raises(ValueError, match="unknown generation size"):
        dyn.generation("huge")


def test_dynamic_training_band_is_milder_than_ood_and_nothing_clips():
    """R3a and the no-clipping part of R4."""
    tr, te = ARMS["dynamic"].train_inputs, ARMS["dynamic"].test_inputs
    assert tr.amplitude[1] < RULE["train_amplitude_max"] < te.amplitude[0]
    assert tr.frequency[1] < te.frequency[0] == RULE["train_frequency_max"]
    assert max(tr.amplitude[1], te.amplitude[1]) * P2_PEAK < tr.u_max


def test_dynamic_arm_first_actuated_mode_lies_in_the_ood_band():
    """R1 (the cheap clause): the mode at the actuated input, and the R4 statics."""
    f = regime_figures(ARMS["dynamic"], data=False)
    ok = check_rule(f)
    assert set(ok) == {"R1 mode in OOD band", "R3a train below OOD", "R4 strain", "R4 sag", "R4 tension",
                       "R4 no clipping", "R4 material"}
    assert all(ok.values()), ok
    assert OOD.frequency[0] <= f["mode_actuated_hz"] <= OOD.frequency[1]
    # the stiff arm's mode is above the OOD band (the reason for the dynamic regime)
    stiff = pd.plant_first_mode(ARMS["stiff"].plant(), np.asarray(RULE["actuated_input"]))
    assert stiff.frequency > OOD.frequency[1]


@pytest.mark.slow
def test_dynamic_regime_ood_data_are_far_from_statics():
    """R2 and R3b, with the rule's own thresholds, on a small data set (6 training, 4 OOD
    trajectories of T = 200; about 20 s): OOD quasi-static error >= 5 cm (paper-size sets of
    seeds 0-2: 8.7-9.6 cm), training >= 1 cm (1.33-1.51 cm) and below OOD. The
    reproduction checks both on every data seed of its own data sets."""
    f = regime_figures(ARMS["dynamic"], n_train=6, n_test=4, workers=1)
    assert check_rule(f) == dict.fromkeys(check_rule(f), True), check_rule(f)
    assert f["qs_ood_cm"] >= RULE["ood_quasi_static_min_cm"]
    assert RULE["train_quasi_static_min_cm"] <= f["qs_train_cm"] < f["qs_ood_cm"]


def test_generate_dynamic_arm_from_the_command_line(tmp_path, monkeypatch, capsys):
    """``anchortools generate`` on a tiny preset: by default (as ``reproduce``) the dynamic regime,
    the 0.8 m arm's data with its distributions; ``--plant`` cannot override the dynamic regime's
    plant; ``--arm stiff`` is the 0.4 m arm."""
    tiny = GenerationPreset("quick", n_equilibria=3, n_train=1, n_test=1, n_steps=12, equilibria_per_task=3)
    monkeypatch.setitem(PRESETS, "quick", tiny)
    out = tmp_path / "dyn"
    assert main(["generate", "--preset", "quick", "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    ds = load_dataset(out)
    assert ds.train.x.shape == (1, 12, 144) and ds.test.x.shape == (1, 12, 144) and len(ds.equilibria.u) == 3
    tip = ds.layout.tip_position(ds.equilibria.x)
    assert np.all(np.linalg.norm(tip, axis=1) > 0.6)  # the 0.8 m arm, not the 0.4 m one
    assert main(["generate", "--arm", "dynamic", "--plant", "continuum_arm", "--out", str(tmp_path / "x")]) == 2
    assert "--plant cannot be combined with --arm dynamic" in capsys.readouterr().err
    out_stiff = tmp_path / "stiff"
    assert main(["generate", "--arm", "stiff", "--preset", "quick", "--out", str(out_stiff), "--workers", "1",
                 "--no-progress"]) == 0
    tip = load_dataset(out_stiff).layout.tip_position(load_dataset(out_stiff).equilibria.x)
    assert np.all(np.linalg.norm(tip, axis=1) < 0.41)


# ---------------------------------------------------------------------------- the resonant regime (issue 23)
@pytest.fixture(scope="module")
def resonant_figures():
    return regime_figures(ARMS["resonant"], data=False)


def test_resonant_regime_is_the_dynamic_arm_with_training_on_its_first_mode(resonant_figures):
    res, dyn = ARMS["resonant"], ARMS["dynamic"]
    assert res.plant == dyn.plant and res.test_inputs == dyn.test_inputs == OOD and res.rule == "resonant"
    assert res.train_inputs.amplitude == (0.010, 0.018) and res.train_inputs.frequency == (0.6, 1.4)
    g = res.generation("paper")
    assert (g.n_equilibria, g.n_train, g.n_test) == (PRESETS["paper"].n_equilibria, PRESETS["paper"].n_train,
                                                     PRESETS["paper"].n_test)
    ok = check_rule(resonant_figures, "resonant")
    assert set(ok) == {"R1 mode in OOD band", "S1 OOD shifted up", "S2 train reaches the first mode", "R4 strain",
                       "R4 sag", "R4 tension", "R4 no clipping", "R4 material"}
    assert all(ok.values()), ok
    # the bands overlap: the dynamic rule's R3a (disjoint bands) rejects it, the resonant rule does not ask for it
    assert not check_rule(resonant_figures)["R3a train below OOD"]
    assert res.train_inputs.amplitude[1] > OOD.amplitude[0] and res.train_inputs.frequency[1] > OOD.frequency[0]


def test_resonant_rule_clauses_reject_what_they_should(resonant_figures):
    f = dict(resonant_figures)
    # S1: a band about the same centre but wider is not a shift up
    wide = check_rule({**f, "ood_amplitude": (0.008, 0.020)}, "resonant")
    assert not wide["S1 OOD shifted up"]
    # S2: training that stops below the first mode's lower half-power frequency
    slow = check_rule({**f, "train_frequency": (0.25, 0.7)}, "resonant")
    assert not slow["S2 train reaches the first mode"]
    # S3 on the data: at least half the OOD quasi-static error, and below it
    assert check_rule({**f, "qs_train_cm": 5.0, "qs_ood_cm": 9.0}, "resonant")["S3 train dynamic, milder"]
    assert not check_rule({**f, "qs_train_cm": 4.0, "qs_ood_cm": 9.0}, "resonant")["S3 train dynamic, milder"]
    assert not check_rule({**f, "qs_train_cm": 9.5, "qs_ood_cm": 9.0}, "resonant")["S3 train dynamic, milder"]
    with pytest.raises(ValueError, match="unknown regime rule"):
        check_rule(f, "floppy")


def test_the_reproduction_checks_the_resonant_rule_on_every_seed(resonant_figures):
    """``continuum._rule_per_seed`` with the regime's own rule and each seed's quasi-static errors."""
    from anchortools.studies.continuum import _rule_per_seed

    def seed(train, test):
        return {"diagnostics": {"quasi_static_error": {"train": {"backbone_cm": train}, "test": {"backbone_cm": test}}}}

    out = _rule_per_seed(resonant_figures, {"0": seed(6.2, 8.9), "1": seed(5.4, 8.7), "2": seed(3.0, 9.6)}, "resonant")
    assert out["rule"] == "resonant" and out["holds_on"] == 2
    assert not out["per_seed"]["2"]["holds"]
    assert {c["name"] for c in out["per_seed"]["0"]["clauses"]} >= {"S1 OOD shifted up", "S3 train dynamic, milder",
                                                                   "R2 OOD quasi-static"}


@pytest.mark.slow
def test_resonant_regime_data_clauses_on_a_small_set():
    """S3 and R2 with the rule's thresholds on a small data set (6 training, 4 OOD trajectories);
    paper-size sets of seeds 0-2: see the module docstring."""
    f = regime_figures(ARMS["resonant"], n_train=6, n_test=4, workers=1)
    assert all(check_rule(f, "resonant").values()), check_rule(f, "resonant")
