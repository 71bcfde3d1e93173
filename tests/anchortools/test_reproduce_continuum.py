"""The continuum reproduction end to end on a small data set, its resumption, and a regression
pin of its headline numbers."""

import dataclasses
import json
import math
import shutil
from pathlib import Path

import h5py
import pytest
from threadpoolctl import threadpool_limits

from anchortools import generate_dataset, load_dataset
from anchortools.cli import main
from anchortools.data.dataset_files import FILE_D2
from anchortools.studies import continuum
from anchortools.data.generation import PRESETS as GENERATION_PRESETS
from anchortools.studies.continuum import PRESETS, ContinuumConfig, reproduce_continuum
from anchortools.studies.continuum_certified import CertifiedGrid
from fmu_models.dataset_writers import write_equilibria_file

SMOKE = ContinuumConfig(
    "smoke",
    data_preset="quick",
    mlp={"anchor__hidden_layer_sizes": (16,), "anchor__max_iter": 30},
    d2_fractions=(0.1, 1.0),
    d2_seeds=1,
    betas=(0.5,),
    beta_seeds=1,
    n_train_values=(2, 5),
    n_train_seeds=1,
    lifts=(),
    baselines=("dmdc", "edmdc", "dmdc_h2"),
    certified=CertifiedGrid(presets=("hybrid",), multistep=((0, None), (2, 10)), alphas=(10.0,), histories=(0, 2)),
)

#: A small data set of the stiff arm for the default run: the whole study runs on it in every
#: stage (the full quick data set, 452 equilibria and 10 trajectories of 200 samples, is the
#: slow run's, where the pins below are checked).
SMALL_DATA = dataclasses.replace(GENERATION_PRESETS["quick"], name="small", n_equilibria=60, n_train=8, n_test=3,
                                 n_steps=100, equilibria_per_task=30)

#: Headline numbers of SMOKE on the quick data set (seed 0), pinned to catch silent changes.
#: Regenerate deliberately (and say why in the commit) if a change is meant to alter results.
PINNED = {
    "equilibrium_prior": {"backbone_rmse_cm": 2.3952, "tip_rmse_cm": 4.3937},
    "residual": {"backbone_rmse_cm": 6.1729, "tip_rmse_cm": 11.7466},
    "hybrid": {"backbone_rmse_cm": 6.1976, "tip_rmse_cm": 11.7992},
}


@pytest.fixture(scope="module")
def quick_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("small_data")
    generate_dataset(out, preset=SMALL_DATA, workers=1, seed=0, progress=False)
    return out


@pytest.fixture(scope="module")
def smoke_run(quick_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    results = reproduce_continuum(out, data_dir=quick_data, config=SMOKE, progress=False)
    return out, results


def _numbers(obj, path=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield path, obj


def _given(results):
    """The results of the one data set a ``data_dir`` run studies."""
    return results["regimes"]["given"]["seeds"]["given"]


def test_files_structure_and_sanity(smoke_run):
    out, results = smoke_run
    full = json.loads((out / "results.json").read_text())  # strict JSON: no NaN tokens
    for path, value in _numbers(full):
        assert math.isfinite(value), path
    assert set(full["regimes"]) == {"given"}
    on_disk = _given(full)
    assert set(on_disk) >= {"dataset", "hyperparameters", "table1", "claims", "sweeps", "baselines", "certificates", "timings",
                            "diagnostics"}
    d = on_disk["dataset"]
    assert d["train"]["used"] <= d["train"]["total"] and d["test"]["used"] <= d["test"]["total"]
    assert sum(d["fit_validation_split"]) == d["train"]["used"]
    assert set(on_disk["table1"]) == {"equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid"}
    for name, row in on_disk["table1"].items():
        assert set(row) >= {"state_rmse", "state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm", "tip_orientation_rmse_deg",
                            "completion_rate"}
        # every figure a finite number, or an explicit null when no rollout completed
        assert all(v is None or math.isfinite(v) for v in row.values()), name
        assert row["backbone_rmse_cm"] is not None or row["completion_rate"] == 0.0, name
    assert set(on_disk["sweeps"]) == {"d2_fraction", "beta", "n_train", "lift"}
    assert len(on_disk["sweeps"]["d2_fraction"]["runs"]) == 2
    assert on_disk["baselines"]["dmdc"]["status"] == "ok"
    assert on_disk["baselines"]["dmdc_h2"]["status"] == "ok" and on_disk["baselines"]["dmdc_h2"]["params"]["history"] == 2
    diag = on_disk["diagnostics"]
    assert set(diag["selection_modes"]) == {"residual", "hybrid"}
    for name, modes in diag["selection_modes"].items():
        assert set(modes) == {"paper_fixed", "one_step", "rollout"}
        assert modes["paper_fixed"]["params"]["residual__alpha"] == 1.0 and modes["paper_fixed"]["params"]["residual__clip"] == 2.0
        assert modes["one_step"]["params"] == on_disk["hyperparameters"][name]["best_params"]
    # the paper's form with the selected parameters is Table I's RESIDUAL, refitted: the same numbers
    forms = diag["residual_forms"]
    assert forms["one_step"]["increment"] == pytest.approx(on_disk["table1"]["residual"], rel=1e-12)
    assert forms["one_step"]["direct"]["backbone_rmse_cm"] != forms["one_step"]["increment"]["backbone_rmse_cm"]
    for name, modes in diag["dominant_modes"].items():
        moduli = [m["modulus"] for m in modes]
        assert moduli == sorted(moduli, reverse=True) and len(moduli) > 0, name
    n_test = d["test"]["used"]
    assert all(w["n"] == n_test and 0 <= w["wins"] <= n_test for w in diag["win_rates"].values())
    summary = full["regimes"]["given"]["summary"]
    assert summary["seeds"] == ["given"]
    assert summary["table1"]["hybrid"]["backbone_rmse_cm"]["mean"] == pytest.approx(on_disk["table1"]["hybrid"]["backbone_rmse_cm"])
    assert all(c["n"] == 1 and c["holds"] in (0, 1) for c in summary["claims"].values())
    report = (out / "report.md").read_text()
    for png in ("fig4a_error_over_time", "fig4b_error_along_arc", "fig4c_tip_coordinates", "fig4d_boxplots",
                "fig5a_backbone_snapshots", "fig5e_tip_paths", "fig_sweeps"):
        assert (out / "given" / f"{png}.png").stat().st_size > 1000 and f"given/{png}.png" in report
    assert "Three ways to set" in report and "holds (> 0)" in report and "RESIDUAL's two forms" in report
    assert "Table I" in report and "(15.32)" in report  # the paper's numbers beside ours
    dmdc_row = next(line for line in report.splitlines() if line.startswith("| dmdc |"))
    assert dmdc_row.rstrip(" |").endswith("not reported")  # the artifact has no DMDc result (not "failed")
    # the certified predictor: chosen among certified candidates only, scored beside every other model
    cert = on_disk["certified"]
    assert len(cert["candidates"]) == 4 and cert["chosen"]["preset"] == "hybrid"
    assert set(cert["memory"]) == {"0", "2"}  # the gain of memory: the best certified per history
    assert cert["certificate"]["lyapunov_holds"] and cert["certificate"]["M_c_exact"]
    best = min((c for c in cert["candidates"] if c["certified"]), key=lambda c: c["validation_rollout_rmse"])
    assert cert["chosen"]["validation_rollout_rmse"] == best["validation_rollout_rmse"]
    assert set(cert["beats"]["not_beaten"]) <= set(on_disk["table1"]) | {"dmdc", "edmdc"}
    assert len(cert["ablation"]) == 5 and "anchor: neural_hybrid" in cert["ablation"]
    assert summary["certified"]["n"] == 1
    assert "A certified anchored predictor" in report and "**CERTIFIED ANCHORED**" in report


def test_resume_reuses_finished_stages(smoke_run, quick_data):
    out, results = smoke_run
    stage = Path(out) / "given" / ".stages" / "main.json"
    before = stage.stat().st_mtime_ns
    again = reproduce_continuum(out, data_dir=quick_data, config=SMOKE, progress=False, record=True)
    assert stage.stat().st_mtime_ns == before
    assert _given(again)["table1"] == _given(results)["table1"]
    # --record: one Rerun recording per test trajectory
    assert len(list((Path(out) / "given" / "recordings").glob("*.rrd"))) == _given(results)["dataset"]["test"]["used"]


def test_a_truncated_stage_file_is_recomputed_with_a_warning(smoke_run, quick_data, tmp_path):
    out, results = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    arrays = copy / "given" / ".stages" / "main.npz"
    arrays.write_bytes(arrays.read_bytes()[:100])  # as a kill during the write of a non-atomic writer would leave it
    with pytest.warns(RuntimeWarning, match="does not read back"):
        again = reproduce_continuum(copy, data_dir=quick_data, config=SMOKE, progress=False, figures=False)
    assert _given(again)["table1"] == _given(results)["table1"]


#: The keys of wall times (and of the data set's path) in a study's results.
_TIMING_KEYS = {"seconds", "timings", "path", "fit_s", "rollout_s", "select_s"}


def _without_timings(obj):
    """``obj`` without the wall times and paths (:data:`_TIMING_KEYS`)."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in _TIMING_KEYS}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def test_the_paper_preset_runs_in_parts_the_quick_one_in_one(tmp_path):
    """The paper preset's ten parts, the longest first (the two-axis map, then each regime's first
    seed, which also carries the regime's sweeps and map); the quick preset is one part, so it runs
    as before, its data generation using the workers."""
    parts = continuum._parts(tmp_path, PRESETS["paper"])
    assert [p.describe() for p in parts] == ["the two-axis map"] + [
        f"{arm} seed {seed}" for seed in (0, 1, 2) for arm in ("dynamic", "resonant", "stiff")]
    assert [p.index for p in parts] == list(range(10))
    assert [p.describe() for p in continuum._parts(tmp_path, PRESETS["quick"])] == ["dynamic seed 0"]


@pytest.mark.slow
def test_data_sets_computed_in_parallel_give_the_serial_results(quick_data, tmp_path, capfd):
    """Two data seeds of the stiff arm computed in two worker processes (each into its stage
    files, read back by the serial pass) give the results of the serial run, number for number."""
    config = dataclasses.replace(SMOKE, arms=("stiff",), data_seeds=(0, 1), map_scales=(), band_map=None)
    data = {0: quick_data, 1: tmp_path / "seed1"}
    generate_dataset(data[1], preset=SMALL_DATA, workers=1, seed=1, progress=False)
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"workers{workers}"
        for seed in config.data_seeds:  # the data sets are in place: the parts fit, they do not generate
            shutil.copytree(data[seed], out / "stiff" / f"seed{seed}" / "data")
        runs[workers] = reproduce_continuum(out, config=config, workers=workers, progress=False, figures=False)
        log = capfd.readouterr().err
        assert ("computing the run's 2 parts" in log) == (workers == 2), log
    assert "part 2 of 2 done" in log
    assert (tmp_path / "workers2" / "stiff" / "seed1" / ".stages" / "main.json").is_file()
    assert _without_timings(runs[2]["regimes"]) == _without_timings(runs[1]["regimes"])
    seeds = runs[2]["regimes"]["stiff"]["seeds"]
    assert set(seeds) == {"0", "1"} and seeds["0"]["table1"] != seeds["1"]["table1"]  # two data sets


@pytest.mark.slow
def test_regression_pins(tmp_path):
    generate_dataset(tmp_path / "data", preset="quick", workers=2, seed=0, progress=False)
    results = reproduce_continuum(tmp_path / "out", data_dir=tmp_path / "data", config=SMOKE, progress=False,
                                  figures=False)
    for name, pins in PINNED.items():
        for key, value in pins.items():
            assert _given(results)["table1"][name][key] == pytest.approx(value, rel=0.02), (name, key)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        reproduce_continuum(tmp_path, preset="huge")
    with pytest.raises(ValueError, match="unknown arm regime"):
        reproduce_continuum(tmp_path, config=dataclasses.replace(SMOKE, arms=("floppy",)))
    # two parts of one run must not generate into the same folder
    with pytest.raises(ValueError, match=r"the data seeds \[0, 0\] repeat an entry"):
        reproduce_continuum(tmp_path, config=dataclasses.replace(SMOKE, arms=("stiff",), data_seeds=(0, 0)))
    with pytest.raises(ValueError, match="the arms .* repeat an entry"):
        reproduce_continuum(tmp_path, config=dataclasses.replace(SMOKE, arms=("stiff", "stiff")))
    for workers in (0, -2, 1.5):
        with pytest.raises(ValueError, match="workers must be a whole number of at least 1"):
            reproduce_continuum(tmp_path, config=SMOKE, workers=workers)
    (tmp_path / "partial").mkdir()
    with pytest.raises(FileNotFoundError, match="missing D2_dataset.h5, D1_train.h5, D1_test.h5"):
        reproduce_continuum(tmp_path / "out", data_dir=tmp_path / "partial", config=SMOKE)
    assert not (tmp_path / "partial" / ".parts").exists()  # nothing was generated there


def test_five_equilibria_give_rows_for_what_could_not_be_fitted(quick_data, tmp_path, capsys, monkeypatch):
    """issue 26, item 8: with 5 equilibria the neural anchors' early stopping cannot split D2;
    the continuum study ended there (scikit-learn's "validation set is too small") instead of
    reporting the predictors it could fit and running its later stages on them."""
    five = tmp_path / "five"
    shutil.copytree(quick_data, five)
    with h5py.File(quick_data / FILE_D2) as f:  # the same generation attributes: one data set
        attrs = {k: json.loads(v) for k, v in f.attrs.items() if k != "format"}
    d2 = load_dataset(quick_data).equilibria
    write_equilibria_file(five / FILE_D2, d2.u[:5], d2.x[:5], attrs=attrs)
    monkeypatch.setitem(continuum.PRESETS, "quick", SMOKE)  # the command line with a small protocol
    out = tmp_path / "out"
    assert main(["reproduce", "continuum", "--data", str(five), "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    res = _given(json.loads((out / "results.json").read_text()))
    reason = ("cannot be fitted on 5 equilibria and 8 training trajectories (ValueError: The validation set is too "
              "small)")
    assert res["failed"] == {"neural_prior": reason, "neural_hybrid": reason}
    assert set(res["table1"]) == {"equilibrium_prior", "residual", "hybrid"}
    assert f"  NEURAL PRIOR: {reason}" in printed and "validation_fraction" not in printed
    # every later stage ran on what could be fitted
    assert res["claims"]["hybrid_vs_residual_backbone"]["measured"] is not None
    assert set(res["diagnostics"]["dominant_modes"]) == set(res["table1"])
    assert all(b["status"] == "ok" for b in res["baselines"].values())
    assert res["certified"]["candidates"]
    report = (out / "report.md").read_text()
    assert f"| NEURAL PRIOR | {reason} |" in report and "| given | NEURAL HYBRID | not fitted | not fitted |" in report


#: Table I of `anchortools reproduce continuum --preset quick` (the README's main command: the
#: dynamic arm, data seed 0, paper-sized data): the headline numbers a change must not alter silently.
QUICK_PINNED = {
    "equilibrium_prior": {"backbone_rmse_cm": 7.6729, "tip_rmse_cm": 13.5244, "state_rmse": 4.9846},
    "neural_prior": {"backbone_rmse_cm": 7.768, "tip_rmse_cm": 13.6838},
    "residual": {"backbone_rmse_cm": 19.9093, "tip_rmse_cm": 37.6075, "state_rmse": 7.6994},
    "hybrid": {"backbone_rmse_cm": 16.2063, "tip_rmse_cm": 30.4447, "state_rmse": 7.1942},
    "neural_hybrid": {"backbone_rmse_cm": 8.0181, "tip_rmse_cm": 14.1857},
}


@pytest.mark.slow
def test_quick_preset_headline_numbers(tmp_path):
    """The full quick preset, data generation included (about 1.5 minutes on 2 cores, so in the
    slow step): the dynamic arm's Table I, and its regime rule on this data set. Fast coverage of
    the same path: ``smoke_run`` runs the whole study on a small data set (reduced sweeps),
    pinned by ``test_regression_pins``; its wall time is printed by ``benchmarks/bench_reproduce.py``."""
    results = reproduce_continuum(tmp_path, "quick", workers=2, progress=False, figures=False)
    assert set(results["regimes"]) == {"dynamic"}
    regime = results["regimes"]["dynamic"]
    res = regime["seeds"]["0"]
    assert res["dataset"]["equilibria"] == {"used": 4520, "total": 4520}
    for name, pins in QUICK_PINNED.items():
        for key, value in pins.items():
            assert res["table1"][name][key] == pytest.approx(value, rel=0.02), (name, key)
    assert all(row["completion_rate"] == 1.0 for row in res["table1"].values())
    assert regime["plant"]["per_seed"]["0"]["holds"], regime["plant"]["per_seed"]["0"]["clauses"]

    # the same folder with a regime map added: every data-set stage is reused, only the map runs
    main_stage = tmp_path / "dynamic" / "seed0" / ".stages" / "main.json"
    before = main_stage.stat().st_mtime_ns
    with_map = dataclasses.replace(PRESETS["quick"], map_scales=(0.5, 1.0), map_n_test=2)
    again = reproduce_continuum(tmp_path, config=with_map, workers=2, progress=False, figures=False)
    assert main_stage.stat().st_mtime_ns == before
    assert again["regimes"]["dynamic"]["seeds"]["0"]["table1"] == res["table1"]
    runs = again["regimes"]["dynamic"]["regime_map"]["runs"]
    assert [r["scale"] for r in runs] == [0.5, 1.0]
    for r in runs:
        q = r["quasi_static_error"]
        assert q["n_failed"] == 0 and q["backbone_cm"] > 0, q
        assert all(r[name]["completion_rate"] == 1.0 for name in ("equilibrium_prior", "residual", "hybrid", "neural_hybrid"))
    # faster commands move the arm further from statics (0.5 f1 and f1 both below resonance's peak response)
    assert runs[1]["quasi_static_error"]["backbone_cm"] > runs[0]["quasi_static_error"]["backbone_cm"]


def _pinned_numbers(pins, results, path=""):
    """(path, pinned, measured) for every number of ``pins`` (a sub-tree of ``results``)."""
    if isinstance(pins, dict):
        for key, value in pins.items():
            yield from _pinned_numbers(value, results[key], f"{path}/{key}")
    else:
        yield path, pins, results


#: The paper preset restricted to the stiff arm and its first data seed: the protocol the pins of
#: ``data/paper_preset_pins.json`` were taken with.
PAPER_STIFF_SEED0 = dataclasses.replace(PRESETS["paper"], arms=("stiff",), data_seeds=(0,), map_scales=(), band_map=None)


@pytest.mark.slow
def test_paper_preset_numbers_are_those_before_the_component_refactor(tmp_path):
    """The paper preset's stiff arm, data seed 0 (data generation included) gives, to 1e-9, the
    numbers pinned in ``data/paper_preset_pins.json`` (see its ``_about``): Table I, the claims,
    the baselines, the in-distribution scores, every sweep summary and the certificates. BLAS
    runs on 2 threads to show that the thread count no longer matters (the fits and rollouts pin
    their own)."""
    pins = json.loads((Path(__file__).parent / "data" / "paper_preset_pins.json").read_text())
    pins.pop("_about")
    with threadpool_limits(2):
        reproduce_continuum(tmp_path, config=PAPER_STIFF_SEED0, workers=2, progress=False, figures=False)
    results = json.loads((tmp_path / "results.json").read_text())["regimes"]["stiff"]["seeds"]["0"]
    results["claims"] = {k: v["measured"] for k, v in results["claims"].items()}
    results["sweeps"] = {k: v["summary"] for k, v in results["sweeps"].items() if "summary" in v}
    for path, pinned, measured in _pinned_numbers(pins, results):
        if pinned is None:  # JSON null: a bound that is infinite (no anchor)
            assert measured is None, path
        else:
            assert measured == pytest.approx(pinned, rel=1e-9, abs=1e-12), path
