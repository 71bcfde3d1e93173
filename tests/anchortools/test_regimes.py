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
