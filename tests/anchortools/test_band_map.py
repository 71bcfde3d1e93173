"""The two-axis regime map (training band x test band) on a tiny grid and tiny data sets: its
grid, its bands, its summary and its report section; and the comparison with the authors' code."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from anchortools.data.generation import PRESETS, GenerationPreset
from anchortools.data.inputs import P2_PEAK
from anchortools.studies.continuum import _make_baseline, _Stages
from anchortools.studies.continuum_map import BAND_MAPS, BandMap, band, run_band_map
from anchortools.studies.continuum_map_report import band_map_figures, band_map_section

TINY = GenerationPreset("paper", n_equilibria=12, n_train=1, n_test=1, n_steps=12, equilibria_per_task=12)
SPEC = BandMap(train_centres=(0.3, 0.9), test_centres=(0.3, 0.6, 1.2), n_train=3, n_test=2,
               baselines=("persistence", "mlp"), baseline_params={"mlp": {"hidden_layer_sizes": (8,), "max_iter": 5}})
MLP = {"anchor__hidden_layer_sizes": (8,), "anchor__max_iter": 5}


def test_bands_scale_amplitude_with_frequency_and_never_clip():
    f1 = 1.54
    bands = [band(c, f1, BAND_MAPS["fine"], "b") for c in BAND_MAPS["fine"].train_centres]
    for c, b in zip(BAND_MAPS["fine"].train_centres, bands):
        assert b.frequency == pytest.approx((0.6 * c * f1, 1.4 * c * f1))
        assert b.amplitude[1] * P2_PEAK <= 0.025 and b.amplitude[0] > 0
    centres = [np.mean(b.amplitude) for b in bands]
    assert centres == sorted(centres)  # larger amplitudes with higher frequencies, as in the presets
    # the presets' own points: the resonant training centre at 1.0 Hz is 14 mm
    assert np.mean(band(1.0 / f1, f1, BandMap(), "r").amplitude) == pytest.approx(0.014)
    assert len(BAND_MAPS["coarse"].train_centres) >= 4 and len(BAND_MAPS["coarse"].test_centres) >= 4


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setitem(PRESETS, "paper", TINY)
    out = tmp_path_factory.mktemp("band_map")
    try:
        result = run_band_map(out / "band_map", SPEC, mlp=MLP, make_baseline=_make_baseline,
                              stages=_Stages(out / "band_map", "t"), workers=1)
    finally:
        mp.undo()
    return out, result


def test_grid_has_every_cell_model_and_quasi_static_error(tiny_map):
    out, result = tiny_map
    assert list(result["cells"]) == ["0.3", "0.9"] and list(result["test_bands"]) == ["0.3", "0.6", "1.2"]
    assert result["models"] == ["equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid", "persistence",
                                "mlp"]
    for row in result["cells"].values():
        assert list(row) == ["0.3", "0.6", "1.2"]
        for cell in row.values():
            assert set(cell) == set(result["models"])
            assert all(s["completion_rate"] == 1.0 for s in cell.values())
    for b in (*result["train_bands"].values(), *result["test_bands"].values()):
        assert b["quasi_static_error"]["backbone_cm"] > 0
    s = result["summary"]
    assert s["n_cells"] == 6 and len(s["cells"]) == 6
    for c in s["cells"]:
        assert c["winner"] in result["models"] and c["winner_paper3"] in ("equilibrium_prior", "residual", "hybrid")
        assert c["ratio"] == pytest.approx(c["qs_train_cm"] / c["qs_test_cm"])
    # a finished map is read back from its stage, not recomputed
    again = run_band_map(out / "band_map", SPEC, mlp=MLP, make_baseline=_make_baseline,
                         stages=_Stages(out / "band_map", "t"), workers=1)
    assert again["cells"] == result["cells"]


def test_report_section_and_figures(tiny_map):
    out, result = tiny_map
    files = band_map_figures(out, result)
    assert set(files) == {"band_map_anchors", "band_map_residual", "band_map_hybrids", "band_map_baselines",
                          "band_map_winner"}
    for f in files.values():
        assert (out / f).stat().st_size > 5000
    text = band_map_section(result, files)
    assert "Two-axis regime map" in text and "a rule to apply to your own data" in text
    assert "HYBRID beats both EQUILIBRIUM PRIOR and RESIDUAL" in text and "PERSISTENCE cm" in text
    assert text.count("\n| 0.") >= 6  # one table row per cell (and the bands)


def test_authors_code_diagnostic(tiny_map):
    """Intercepts off change the linear fits; the authors' scoring clip never increases the error
    of the unclipped rollout, and is not the default."""
    from anchortools import generate_dataset, load_dataset
    from anchortools.studies.continuum import PAPER_FIXED
    from anchortools.studies.continuum_diagnostics import authors_code

    out, _ = tiny_map
    ds = load_dataset(out / "band_map" / "train_0.9")
    eq = load_dataset(out / "band_map" / "d2").equilibria
    test = load_dataset(out / "band_map" / "test_1.2").test
    a = authors_code(eq, ds.train, test, PAPER_FIXED)
    assert set(a["intercepts"]) == {"equilibrium_prior", "hybrid", "residual_direct"}
    for cases in a["intercepts"].values():
        assert cases["without"]["params"] != cases["with"]["params"]
        assert cases["without"]["backbone_rmse_cm"] != cases["with"]["backbone_rmse_cm"]
    sc = a["scoring_clip"]
    assert sc["authors"]["backbone_rmse_cm"] <= sc["unclipped"]["backbone_rmse_cm"] + 1e-9
    assert generate_dataset is not None


def test_resonant_arm_on_fresh_seeds_through_the_command_line(tmp_path, monkeypatch, capsys):
    """``reproduce continuum --arms resonant --seeds 3,4`` on tiny data (generation presets and
    protocol monkeypatched): both seeds run, the resonant rule is checked on each, and the
    authors'-code comparison is in the report."""
    import anchortools.studies.continuum as continuum
    from anchortools.cli import main
    from anchortools.studies.continuum_certified import CertifiedGrid

    tiny = GenerationPreset("quick", n_equilibria=12, n_train=4, n_test=2, n_steps=12, equilibria_per_task=12)
    monkeypatch.setitem(PRESETS, "quick", tiny)
    small = continuum.ContinuumConfig(
        "quick", arms=("dynamic",), data_seeds=(0,), data_preset="quick", mlp=MLP, d2_fractions=(1.0,), d2_seeds=1,
        betas=(0.5,), beta_seeds=1, n_train_values=(2,), n_train_seeds=1, lifts=(), baselines=("persistence",),
        response_frequencies=(1.0,), map_scales=(), certified=CertifiedGrid(presets=("hybrid",), multistep=((0, None),),
                                                                            alphas=(10.0,)), band_map=None)
    monkeypatch.setitem(continuum.PRESETS, "quick", small)
    out = tmp_path / "run"
    assert main(["reproduce", "continuum", "--arms", "resonant", "--seeds", "3,4", "--out", str(out), "--workers", "1",
                 "--no-progress"]) == 0
    import json

    res = json.loads((out / "results.json").read_text())["regimes"]["resonant"]
    assert list(res["seeds"]) == ["3", "4"] and res["plant"]["rule"] == "resonant"
    assert set(res["plant"]["per_seed"]) == {"3", "4"}
    names = {c["name"] for c in res["plant"]["per_seed"]["3"]["clauses"]}
    assert {"S1 OOD shifted up", "S2 train reaches the first mode", "S3 train dynamic, milder"} <= names
    assert res["seeds"]["3"]["baselines"]["persistence"]["status"] == "ok"
    report = (out / "report.md").read_text()
    assert "resonant-regime rule" in report and "remaining differences from the authors' code" in report
    assert "resonant arm, data seed 4" in capsys.readouterr().out
