"""The soft-tail study (issue 14): switching commands, static holds, grouping, scores and claims
against known answers, and the quick preset end to end (CLI, report, figures, ``--data``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from anchortools.cli import main
from anchortools.data.dataset_files import (
    FILE_D2,
    FILE_TEST,
    FILE_TRAIN,
    load_dataset,
    write_equilibria_file,
    write_trajectories_file,
)
from anchortools.studies.softtail import (
    PRESETS,
    SoftTailConfig,
    claims,
    frequency_scores,
    group_test_runs,
    reproduce_softtail,
    run_softtail_data_set,
    switching_frequency,
)
from anchortools.studies.softtail_protocol import (
    SwitchingProtocol,
    generate_softtail_dataset,
    static_holds,
    switching_inputs,
)
from anchortools.models.predictors import TABLE1_PREDICTORS, make_predictor
from anchortools.studies.softtail_memory import candidates, mid_motion_rollouts
from fmu_models import SoftTail

TINY = SwitchingProtocol("tiny", levels=(0.6, 1.0), train_runs=2, test_runs=1, in_distribution_runs=1, train_s=8.0,
                         test_s=4.0, d2_levels=6, d2_repeats=1)


# ---------------------------------------------------------------------------- commands
def test_switching_inputs_alternate_the_pumps_every_half_period():
    dt, f = 0.02, 0.5
    u = switching_inputs(0.75, f, 300, dt, first_pump=1)
    half = int(round(1 / (2 * f) / dt))  # 50 samples
    assert np.array_equal(u[:half], np.tile([0.75, 0.0], (half, 1)))
    assert np.array_equal(u[half:2 * half], np.tile([0.0, 0.75], (half, 1)))
    assert np.array_equal(u[2 * half:3 * half], u[:half])
    assert set(np.unique(u)) == {0.0, 0.75}  # never both on, never an intermediate duty
    assert np.array_equal(switching_inputs(0.75, f, 300, dt, first_pump=2), u[:, ::-1])
    # a quarter-period phase starts half-way through pump 1's half period
    assert np.array_equal(switching_inputs(0.75, f, 300, dt, phase=0.25)[:25], u[25:50])
    assert np.array_equal(switching_inputs(0.75, f, 300, dt, phase=0.25)[25], [0.0, 0.75])


@pytest.mark.parametrize("f,T", [(0.25, 800), (0.25, 2000), (0.5, 400), (1.0, 400), (2.0, 2000)])
@pytest.mark.parametrize("phase", [0.0, 0.3, 0.77])
def test_the_switching_frequency_is_recovered_from_the_commands(f, T, phase):
    dt = 0.02
    changes = int(2 * f * T * dt)  # about as many switches as the run holds
    est = switching_frequency(switching_inputs(1.0, f, T, dt, phase=phase), dt)
    # whatever the phase and the run length: exact where a half-period is a whole number of samples
    # (0.25-1 Hz at 50 Hz), else within the sampling of the first and last switch, dt over the count
    assert est == pytest.approx(f, rel=1e-12 if (1 / (2 * f * dt)).is_integer() else 2 / changes)
    assert switching_frequency(np.tile([0.5, 0.0], (100, 1)), dt) == 0.0
    one = np.concatenate([np.tile([0.5, 0.0], (50, 1)), np.tile([0.0, 0.5], (50, 1))])
    assert switching_frequency(one, dt) == pytest.approx(1 / (2 * 100 * dt))  # one switch: the lower bound


def test_switching_inputs_refuse_a_third_pump():
    with pytest.raises(ValueError, match="first_pump must be 1 or 2"):
        switching_inputs(1.0, 1.0, 10, 0.02, first_pump=3)


# ---------------------------------------------------------------------------- static holds
def test_static_holds_measure_the_closed_form_static_map():
    plant = SoftTail()
    noise_free = static_holds(plant, SwitchingProtocol(noise_deg=0.0, d2_levels=6, d2_repeats=1),
                              np.random.default_rng(0))
    assert noise_free["settled"].all()
    # averaged over 5-6 s (ten or more time constants) the hold equals the closed form to 1e-4 rad
    # (measured: 2.4e-5 rad at duty 0.2, the slowest approach)
    np.testing.assert_allclose(noise_free["x"][:, 0], noise_free["true"], atol=1e-4)
    noisy = static_holds(plant, SwitchingProtocol(d2_levels=6, d2_repeats=2), np.random.default_rng(1))
    # 0.5 deg noise averaged over 50 samples: standard error 0.07 deg; allow 5 of them
    ok = noisy["settled"]
    assert ok.mean() > 0.9
    np.testing.assert_allclose(np.rad2deg(noisy["x"][ok, 0]), np.rad2deg(noisy["true"][ok]), atol=0.36)
    assert np.isnan(noisy["x"][~ok]).all()  # an unsettled hold is never kept


def test_a_hold_too_short_to_settle_is_excluded():
    plant = SoftTail()
    short = SwitchingProtocol(noise_deg=0.0, hold_s=0.4, average_s=0.2, d2_levels=3, d2_repeats=1)
    holds = static_holds(plant, short, np.random.default_rng(0))
    assert not holds["settled"][1:].any() and holds["settled"][0]  # only the rest state is steady at once
    assert np.isnan(holds["x"][1:]).all()


def test_protocol_settings_are_checked():
    with pytest.raises(ValueError, match="levels must be PWM duties"):
        SwitchingProtocol(levels=(0.5, 1.5))
    with pytest.raises(ValueError, match="two averaging windows"):
        SwitchingProtocol(hold_s=1.0, average_s=0.6)
    with pytest.raises(ValueError, match="angle_unit"):
        SoftTailConfig(angle_unit="grad")
    with pytest.raises(ValueError, match="must include 'hybrid'"):
        SoftTailConfig(predictors=("equilibrium_prior", "residual"))


# ---------------------------------------------------------------------------- data set
@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return generate_softtail_dataset(tmp_path_factory.mktemp("tail") / "data", TINY, seed=3)


def test_the_data_set_is_labelled_and_loads(tiny_data):
    ds = load_dataset(tiny_data)
    assert ds.layout.n_x == 1 and ds.layout.state_names == ("theta",)
    assert ds.train.x.shape == (4, 400, 1) and ds.test.x.shape == (6, 200, 1) and ds.dt == 0.02
    labels = ds.metadata["trajectories"]["test"]
    assert [d["switching_hz"] for d in labels] == [0.5, 0.5, 1.0, 1.0, 0.25, 0.25]
    assert [d["level"] for d in labels] == [0.6, 1.0] * 3
    groups = group_test_runs(ds, 0.25)
    assert {k: len(g["indices"]) for k, g in groups.items()} == {"0.25 Hz": 2, "0.5 Hz": 2, "1 Hz": 2}
    assert groups["0.25 Hz"]["in_distribution"] and not groups["1 Hz"]["in_distribution"]
    # each labelled frequency is also the one its commands switch at
    for g in groups.values():
        for i in g["indices"]:
            assert switching_frequency(ds.test.u[i], ds.dt) == pytest.approx(g["hz"], abs=1 / (2 * 4.0) + 1e-9)
    # the same seed gives the same bytes
    again = generate_softtail_dataset(tiny_data.parent / "again", TINY, seed=3)
    for name in (FILE_D2, FILE_TRAIN, FILE_TEST):
        assert (again / name).read_bytes() == (tiny_data / name).read_bytes()


# ---------------------------------------------------------------------------- scores and claims
def test_scores_of_known_errors(tiny_data):
    ds = load_dataset(tiny_data)
    groups = group_test_runs(ds, 0.25)
    config = SoftTailConfig()
    offset = np.deg2rad(3.0)
    preds = {"equilibrium_prior": ds.test.x + offset, "residual": ds.test.x - 2 * offset, "hybrid": ds.test.x.copy()}
    preds["hybrid"][0, 50:] = np.nan  # a failed rollout
    preds["residual"][1, 10, 0] = np.deg2rad(200.0)  # one sample far outside the envelope
    scores = frequency_scores(ds, preds, groups, envelope_deg=80.0, config=config)
    g = scores["0.5 Hz"]["predictors"]
    np.testing.assert_allclose(scores["1 Hz"]["predictors"]["equilibrium_prior"]["rmse_deg"], [3.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(scores["1 Hz"]["predictors"]["residual"]["rmse_deg"], [6.0, 6.0], atol=1e-9)
    i0 = groups["0.5 Hz"]["indices"].index(0)
    assert g["hybrid"]["rmse_deg"][i0] == np.inf and g["hybrid"]["mean_rmse_deg"] == np.inf
    assert g["hybrid"]["completed"] == 1
    assert g["residual"]["outside_envelope"] == 1 and g["equilibrium_prior"]["outside_envelope"] == 0


def _scores(values: dict) -> dict:
    return {label: {"in_distribution": label == "0.25 Hz",
                    "predictors": {n: {"mean_rmse_deg": v} for n, v in row.items()}} for label, row in values.items()}


def test_claims_are_the_smallest_shifted_reduction():
    s = _scores({"0.25 Hz": {"equilibrium_prior": 1.0, "residual": 1.0, "hybrid": 9.0},
                 "0.5 Hz": {"equilibrium_prior": 10.0, "residual": 20.0, "hybrid": 4.0},
                 "1 Hz": {"equilibrium_prior": 8.0, "residual": 40.0, "hybrid": 4.0}})
    c = claims(s)
    per = c["hybrid_vs_equilibrium_prior"]["per_frequency"]
    assert per == {"0.5 Hz": pytest.approx(0.6), "1 Hz": pytest.approx(0.5)}
    assert c["hybrid_vs_equilibrium_prior"]["at_least"] == pytest.approx(0.5)  # the in-distribution test is not a claim
    assert c["hybrid_vs_equilibrium_prior"]["holds"] and c["hybrid_vs_equilibrium_prior"]["reproduced"]  # 50 >= 51 - 10
    assert c["hybrid_vs_residual"]["at_least"] == pytest.approx(0.8) and c["hybrid_vs_residual"]["reproduced"]
    worse = claims(_scores({"1 Hz": {"equilibrium_prior": 1.0, "residual": np.inf, "hybrid": 2.0}}))
    assert worse["hybrid_vs_equilibrium_prior"]["at_least"] == pytest.approx(-1.0)
    assert not worse["hybrid_vs_equilibrium_prior"]["holds"]
    assert worse["hybrid_vs_residual"]["at_least"] is None  # a diverged baseline gives no number


# ---------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("softtail") / "quick"
    rc = main(["reproduce", "softtail", "--preset", "quick", "--out", str(out), "--quiet", "--record"])
    assert rc == 0
    return out


def test_quick_preset_end_to_end(quick_run, capsys):
    results = json.loads((quick_run / "results.json").read_text())
    assert list(results["seeds"]) == ["0"]
    res = results["seeds"]["0"]
    assert set(res["scores"]) == {"0.25 Hz", "0.5 Hz", "1 Hz"}
    for s in res["scores"].values():
        for name, row in s["predictors"].items():
            if name in TABLE1_PREDICTORS:  # the rollout-selected ones may diverge: that is what is measured
                assert row["completed"] == s["n_runs"]
            assert row["mean_rmse_deg"] == pytest.approx(np.mean(row["rmse_deg"]))
            assert len(row["outside_per_run"]) == s["n_runs"] and sum(row["outside_per_run"]) == row["outside_envelope"]
    # memory: per variant the history chosen by rollout validation, and both kept predictors scored
    histories = PRESETS["quick"].histories
    assert set(res["memory"]) == {"hybrid", "residual", "residual_direct"}
    for variant, m in res["memory"].items():
        assert m["chosen_history"] in histories and set(m["validation_by_history"]) == {str(h) for h in histories}
        assert m["h0"]["history"] == 0
        assert {f"{variant}_h0", f"{variant}_mem"} <= set(res["scores"]["1 Hz"]["predictors"])
    assert res["memory"]["hybrid"]["mem"]["certified"]  # HYBRID is chosen among certified candidates
    assert {"hybrid_mem_vs_residual_mem", "hybrid_mem_vs_residual_direct_mem"} <= set(res["claims"])
    # the quasi-static error grows with the switching frequency (a property of the plant)
    q = res["quasi_static_error_deg"]
    assert q["0.25 Hz"] < q["0.5 Hz"] < q["1 Hz"]
    # the envelope is the largest static angle of D2: the plant's, to the measurement noise
    assert res["envelope_deg"] == pytest.approx(results["plant"]["bending_envelope_deg"], abs=0.5)
    for key in ("hybrid_vs_equilibrium_prior", "hybrid_vs_residual"):
        assert results["summary"]["claims"][key]["n"] == 1
    report = (quick_run / "report.md").read_text()
    for needle in ("Fig. 6 f", "Fig. 6 g-h", "at least 51 %", "at least 74 %", "Quasi-static error",
                   "Does RESIDUAL drift past the envelope?", "chosen h", "RESIDUAL (direct) (memory)"):
        assert needle in report
    for fig in results["figures"]["files"].values():
        assert (quick_run / fig).stat().st_size > 10_000
    # one Rerun recording per run drawn in Fig. 6 g-h
    assert len(results["recordings"]) == len(results["figures"]["rollout_indices"]) == 2
    assert all(Path(p).stat().st_size > 1000 for p in results["recordings"])


def test_a_rerun_reuses_the_data(quick_run):
    data = quick_run / "seed0" / "data" / FILE_TRAIN
    before = data.stat().st_mtime_ns
    reproduce_softtail(quick_run, "quick", progress=False)
    assert data.stat().st_mtime_ns == before


def test_given_data_without_labels_are_grouped_by_their_commands(quick_run, tmp_path, capsys):
    src = quick_run / "seed0" / "data"
    dst = tmp_path / "measured"
    dst.mkdir()
    for name in (FILE_D2, FILE_TRAIN, FILE_TEST):
        (dst / name).write_bytes((src / name).read_bytes())
    for name in (FILE_TRAIN, FILE_TEST):
        with h5py.File(dst / name, "a") as f:
            del f.attrs["waveforms"]
    out = tmp_path / "out"
    assert main(["reproduce", "softtail", "--data", str(dst), "--out", str(out), "--quiet"]) == 0
    given = json.loads((out / "results.json").read_text())
    labelled = json.loads((quick_run / "results.json").read_text())
    assert given["seeds"]["given"]["groups"].keys() == labelled["seeds"]["0"]["groups"].keys()
    assert all(g["source"] == "estimated" for g in given["seeds"]["given"]["groups"].values())
    assert given["plant"] is None and "quasi_static_error_deg" not in given["seeds"]["given"]
    printed = capsys.readouterr().out
    assert "hybrid_vs_residual" in printed and "| HYBRID |" in printed


def test_bad_data_are_refused_in_one_line(tmp_path, capsys):
    assert main(["reproduce", "softtail", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "--data" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["reproduce", "softtail", "--data", str(empty), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "missing" in err and len(err.splitlines()) == 1
    assert main(["reproduce", "softtail", "--seeds", "a", "--out", str(tmp_path / "o")]) == 2


def test_a_data_set_with_more_states_is_not_a_tail(tiny_data, tmp_path):
    ds = load_dataset(tiny_data)
    wide = tmp_path / "wide"
    wide.mkdir()
    write_equilibria_file(wide / FILE_D2, ds.equilibria.u, np.repeat(ds.equilibria.x, 2, axis=1))
    for name, part in ((FILE_TRAIN, ds.train), (FILE_TEST, ds.test)):
        write_trajectories_file(wide / name, np.repeat(part.x, 2, axis=2), part.u, part.dt)
    with pytest.raises(ValueError, match="needs one state"):
        run_softtail_data_set(load_dataset(wide), PRESETS["quick"], progress=False)


def test_test_runs_all_at_the_training_frequency_are_refused(tiny_data, tmp_path):
    ds = load_dataset(tiny_data)
    same = tmp_path / "same"
    same.mkdir()
    write_equilibria_file(same / FILE_D2, ds.equilibria.u, ds.equilibria.x)
    write_trajectories_file(same / FILE_TRAIN, ds.train.x, ds.train.u, ds.dt)
    write_trajectories_file(same / FILE_TEST, ds.train.x[:, :200], ds.train.u[:, :200], ds.dt)
    with pytest.raises(ValueError, match="shifted-frequency test runs"):
        run_softtail_data_set(load_dataset(same), PRESETS["quick"], progress=False)


# ---------------------------------------------------------------------------- measured data (CSV)
def _write_csv(path, t, u, theta_deg):
    rows = ["time,pwm1,pwm2,theta_deg,likelihood"]
    rows += [f"{a:.4f},{b:.3f},{c:.3f},{d:.5f},0.99" for a, b, c, d in zip(t, u[:, 0], u[:, 1], theta_deg,
                                                                            strict=True)]
    path.write_text("\n".join(rows) + "\n")


def test_csv_round_trip_runs_the_study_on_measured_data(tmp_path, capsys):
    """Recordings as a video tracker would give them (angle in degrees at 50 frames/s, extra
    columns): a staircase of static holds, 0.25 Hz training runs and 0.5 / 1 Hz test runs, each
    imported with ``data import``, then ``reproduce softtail --data`` on the result."""
    plant, rng, dt = SoftTail(), np.random.default_rng(5), 0.02
    csv_dir, data = tmp_path / "csv", tmp_path / "tail"
    csv_dir.mkdir()

    def record(name, u):
        sim = plant.simulate(u, noise_std=np.deg2rad(0.5), seed=rng)
        _write_csv(csv_dir / name, np.arange(len(u)) * dt, u, np.rad2deg(sim.y[:, 0]))
        return str(csv_dir / name)

    levels = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    steps = [[v, 0.0] for v in levels] + [[0.0, v] for v in levels[1:]]
    holds = record("holds.csv", np.repeat(np.array(steps), 300, axis=0))  # 6 s per level
    train = [record(f"train{k}.csv", switching_inputs(lv, 0.25, 800, dt, first_pump=1 + k % 2))
             for k, lv in enumerate((0.6, 1.0, 0.6, 1.0))]
    tests = {f: [record(f"test{f}_{k}.csv", switching_inputs(lv, f, 400, dt, phase=0.1 * k))
                 for k, lv in enumerate((0.6, 1.0))] for f in (0.5, 1.0)}
    common = ["--time", "time", "--inputs", "pwm1,pwm2", "--states", "theta_deg", "--out", str(data)]
    assert main(["data", "import", "--csv", holds, "--static", "--hold", "1", *common]) == 0
    assert main(["data", "import", "--csv", *train, "--split", "train", "--window", "16",
                 "--label", "switching_hz=0.25", *common]) == 0
    for i, (f, files) in enumerate(tests.items()):
        extra = ["--append"] if i else []
        assert main(["data", "import", "--csv", *files, "--split", "test", "--window", "8",
                     "--label", f"switching_hz={f:g}", *extra, *common]) == 0
    ds = load_dataset(data)
    assert (len(ds.equilibria), ds.train.x.shape, ds.test.x.shape) == (11, (4, 800, 1), (4, 400, 1))
    # the staircase's plateaus are the plant's static angles, to the noise of 50 averaged frames
    np.testing.assert_allclose(ds.equilibria.x[:, 0], np.rad2deg(plant.static_angle(ds.equilibria.u)), atol=0.4)

    out = tmp_path / "out"
    assert main(["reproduce", "softtail", "--data", str(data), "--angle-unit", "deg", "--out", str(out),
                 "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    res = results["seeds"]["given"]
    assert res["train_hz"] == 0.25 and list(res["scores"]) == ["0.5 Hz", "1 Hz"]
    assert all(g["source"] == "label" for g in res["groups"].values())
    assert res["envelope_deg"] == pytest.approx(np.rad2deg(plant.bending_envelope), abs=0.5)
    for s in res["scores"].values():
        assert all(np.isfinite(r["mean_rmse_deg"]) for r in s["predictors"].values())
    assert "| HYBRID |" in capsys.readouterr().out


def _relabel(src, dst, split_file, mutate):
    dst.mkdir()
    for name in (FILE_D2, FILE_TRAIN, FILE_TEST):
        (dst / name).write_bytes((src / name).read_bytes())
    with h5py.File(dst / split_file, "a") as f:
        labels = json.loads(f.attrs["waveforms"])
        mutate(labels)
        f.attrs["waveforms"] = json.dumps(labels)
    return dst


@pytest.mark.parametrize("bad", [-1.0, 0.0, "abc", None, True])
def test_a_bad_switching_label_is_refused(tiny_data, tmp_path, bad):
    data = _relabel(tiny_data, tmp_path / "bad", FILE_TEST, lambda labels: labels[2].update(switching_hz=bad))
    with pytest.raises(ValueError, match=r"D1_test.h5 trajectory 2: switching_hz label .* is not a positive number"):
        run_softtail_data_set(load_dataset(data), PRESETS["quick"], progress=False)


def test_unlabelled_training_runs_give_the_exact_training_frequency(tiny_data, tmp_path):
    data = _relabel(tiny_data, tmp_path / "unlabelled", FILE_TRAIN,
                    lambda labels: [d.pop("switching_hz") for d in labels])
    ds = load_dataset(data)
    from anchortools.studies.softtail import training_frequency  # noqa: PLC0415

    assert training_frequency(ds) == (0.25, "estimated")
    assert group_test_runs(ds, 0.25)["0.25 Hz"]["in_distribution"]


def test_degrees_studied_as_radians_are_refused(tiny_data, tmp_path):
    ds = load_dataset(tiny_data)
    deg = tmp_path / "deg"
    deg.mkdir()
    write_equilibria_file(deg / FILE_D2, ds.equilibria.u, np.rad2deg(ds.equilibria.x))
    for name, part in ((FILE_TRAIN, ds.train), (FILE_TEST, ds.test)):
        write_trajectories_file(deg / name, np.rad2deg(part.x), part.u, part.dt)
    with pytest.raises(ValueError, match="looks like degrees; use --angle-unit deg"):
        run_softtail_data_set(load_dataset(deg), PRESETS["quick"], progress=False)


def test_seeds_with_given_data_are_refused(tiny_data, tmp_path, capsys):
    assert main(["reproduce", "softtail", "--data", str(tiny_data), "--seeds", "0,1", "--out", str(tmp_path / "o")]) == 2
    assert "--seeds chooses generated data sets" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------- what could not be fitted; resuming
def test_five_equilibria_give_rows_for_what_could_not_be_fitted(tiny_data, tmp_path, capsys):
    """issue 26, item 8: with 5 equilibria the neural anchors' early stopping cannot split D2;
    the study crashed (exit 2, scikit-learn's "validation set is too small", naming its option
    validation_fraction) instead of reporting the predictors it could fit."""
    ds = load_dataset(tiny_data)
    five = tmp_path / "five"
    five.mkdir()
    write_equilibria_file(five / FILE_D2, ds.equilibria.u[::2][:5], ds.equilibria.x[::2][:5])
    write_trajectories_file(five / FILE_TRAIN, ds.train.x, ds.train.u, ds.dt)
    write_trajectories_file(five / FILE_TEST, ds.test.x, ds.test.u, ds.dt)
    out = tmp_path / "out"
    assert main(["reproduce", "softtail", "--data", str(five), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    res = json.loads((out / "results.json").read_text())["seeds"]["given"]
    failed = res["study"]["failed"]
    assert set(failed) == {"neural_prior", "neural_hybrid"}
    reason = ("cannot be fitted on 5 equilibria and 4 training trajectories (ValueError: The validation set is too "
              "small)")
    assert failed["neural_prior"] == reason and "validation_fraction" not in printed
    assert f"  NEURAL PRIOR (given data): {reason}" in printed
    for s in res["scores"].values():
        assert s["predictors"]["neural_prior"]["failed"] == reason
        assert s["predictors"]["neural_prior"]["completed"] == 0
        assert s["predictors"]["hybrid"]["completed"] == s["n_runs"]
    assert res["claims"]["hybrid_vs_residual"]["at_least"] is not None
    assert "NEURAL PRIOR could not be fitted" in (out / "report.md").read_text()


def test_a_rerun_reuses_the_finished_data_seeds(tmp_path, monkeypatch):
    """issue 26, Poor: resuming refitted data seeds that had finished."""
    from anchortools.studies import softtail

    fits = []

    def counting(*args, **kwargs):
        fits.append(1)
        if len(fits) == 2 and interrupt:
            raise KeyboardInterrupt  # killed while fitting the second data seed
        return real(*args, **kwargs)

    real, interrupt = softtail.run_study, True
    monkeypatch.setattr(softtail, "run_study", counting)
    config = SoftTailConfig("tiny", protocol=TINY, data_seeds=(1, 2),
                            predictors=("equilibrium_prior", "residual", "hybrid"))
    with pytest.raises(KeyboardInterrupt):
        reproduce_softtail(tmp_path, config=config, progress=False)
    interrupt = False
    first = reproduce_softtail(tmp_path, config=config, progress=False)
    assert len(fits) == 3  # seed 1 once, seed 2 twice (interrupted, then finished)
    again = reproduce_softtail(tmp_path, config=config, progress=False)
    assert len(fits) == 3  # nothing refitted
    assert again["seeds"] == first["seeds"]
    reproduce_softtail(tmp_path, config=dataclasses.replace(config, seed=1), progress=False)
    assert len(fits) == 5  # another configuration: both seeds fitted again


# ---------------------------------------------------------------------------- memory and the hardware preset
def test_memory_candidates_cover_both_forms_and_every_history():
    for variant in ("residual", "residual_direct"):
        rows = candidates(variant, (0, 2, 5), (10.0,))
        assert sorted({p.get("history", 0) for _, p in rows}) == [0, 2, 5]
        assert all(p.get("residual__form", "increment") == ("direct" if variant.endswith("direct") else "increment")
                   for _, p in rows)
        assert not any(p.get("enforce_stability") for _, p in rows)  # RESIDUAL is not projected: it may drift
        # the Hermite lift only up to h = 2 (its cost grows as the cube of the regressor)
        assert all(p["residual__lift"] == "identity" for _, p in rows if p.get("history", 0) == 5)
    hybrid = candidates("hybrid", (0, 2), (10.0,), {"anchor__lift": "identity"})
    assert any(p.get("enforce_stability") and p["history"] == 2 for _, p in hybrid)


def test_mid_motion_rollouts_take_the_measured_past():
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(3, 30, 1)) * 0.1, rng.uniform(size=(3, 30, 2))
    from anchortools.core.samples import Trajectories
    from fmu_models.layout import StateLayout
    train = Trajectories(x, u, 0.02, StateLayout.flat(1))
    p = make_predictor("residual", history=2).fit(train)
    out = mid_motion_rollouts(p, x, u, 10)
    assert out.shape == (3, 20, 1) and np.allclose(out[:, 0], x[:, 10])
    want = p.rollout(x[:, 10], u[:, 10:-1], past=(x[:, 8:10], u[:, 8:10]))
    assert np.allclose(out, want)
    with pytest.raises(ValueError, match="start"):
        mid_motion_rollouts(p, x, u, 1)  # less past than the history


def test_hardware_preset_at_a_tiny_size(tmp_path, monkeypatch, capsys):
    from anchortools.studies import softtail

    protocol = dataclasses.replace(PRESETS["hardware"].protocol, test_runs=1, train_s=8.0, test_s=4.0,
                                   d2_levels=4, hold_s=8.0, settle_tol_deg=90.0)
    tiny = dataclasses.replace(PRESETS["hardware"], protocol=protocol, data_seeds=(0,), mid_motion_s=2.0,
                               predictors=("equilibrium_prior", "residual", "hybrid"), histories=(0, 2),
                               memory_alphas=(10.0,), memory_lifts=("identity",))
    monkeypatch.setitem(softtail.PRESETS, "hardware", tiny)
    assert main(["reproduce", "softtail", "--preset", "hardware", "--out", str(tmp_path / "hw"), "--quiet"]) == 0
    results = json.loads((tmp_path / "hw" / "results.json").read_text())
    res = results["seeds"]["0"]
    assert results["config"]["plant"] == "hardware" and results["plant"] is not None
    assert load_dataset(tmp_path / "hw" / "seed0" / "data").metadata["plant"]["tracking"]["corr_time"] == 0.2
    assert res["mid_motion"]["start_sample"] == 100
    assert set(res["mid_motion"]["scores"]) == set(res["scores"])
    assert "hybrid_mem_vs_residual_mem" in results["mid_motion_summary"]["claims"]
    report = (tmp_path / "hw" / "report.md").read_text()
    assert "Runs started mid-motion" in report and "SoftTail.hardware()" in report
    assert "hybrid_mem_vs_residual_direct_mem" in capsys.readouterr().out


def test_hardware_effect_presets_turn_on_one_effect():
    assert PRESETS["hardware"].make_plant().tracking is not None
    hyst = PRESETS["hardware-hysteresis"].make_plant()
    assert hyst.params.r_hyst > 0 and hyst.params.C_wall == 0 and hyst.params.g_creep == 0 and hyst.tracking is None
    assert PRESETS["hardware-hysteresis"].protocol.noise_deg == 0.5
    track = PRESETS["hardware-tracking"].make_plant()
    assert track.tracking is not None and track.params.r_hyst == 0 and track.params.pump2_flow == 1.0
    pump = PRESETS["hardware-pump"].make_plant()
    assert pump.params.pump2_flow == 0.8 and pump.params.duty_deadzone == 0.15
    with pytest.raises(ValueError, match="effects"):
        SoftTailConfig(effects=("wall",))  # the idealised plant has no effects to choose
