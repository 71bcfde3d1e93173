"""The soft-tail data set and its CSV recordings (issue 27): the written data set is the protocol's
realisation (tracking noise included), and ``data import`` + ``reproduce softtail --data`` on the
recordings of the hardware tail give the native run's table exactly."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from anchortools.cli import main
from anchortools.data.dataset_files import load_dataset
from anchortools.studies import softtail
from anchortools.studies.softtail import PRESETS, noise_floor
from anchortools.studies.softtail_protocol import (
    SwitchingProtocol,
    generate_softtail_dataset,
    switching_inputs,
    trajectory_plan,
)
from anchortools.studies.softtail_recordings import MANIFEST, import_arguments, write_softtail_recordings
from fmu_models import SoftTail
from fmu_models.soft_tail import HARDWARE_TRACKING, tracking_error

#: The hardware protocol at a tiny size (one level, 8 s training and 4 s test runs, 8 s holds).
TINY_HW = dataclasses.replace(PRESETS["hardware"].protocol, test_runs=1, train_s=8.0, test_s=4.0, d2_levels=4,
                              hold_s=8.0, settle_tol_deg=90.0)
#: The hardware preset on it, with few candidates.
TINY_CONFIG = dataclasses.replace(PRESETS["hardware"], protocol=TINY_HW, data_seeds=(0,), mid_motion_s=2.0,
                                  predictors=("equilibrium_prior", "residual", "hybrid"), histories=(0, 2),
                                  memory_alphas=(10.0,), memory_lifts=("identity",))


def _clean_runs(plant, plan, seconds):
    T = int(round(seconds / plant.dt))
    u = np.stack([switching_inputs(w["level"], w["switching_hz"], T, plant.dt, first_pump=w["first_pump"],
                                   phase=w["phase"]) for w in plan])
    return plant.simulate_batch(u, np.zeros((len(u), plant.n_x)))[:, :, 2], u


def test_the_written_data_set_is_the_protocol_realisation_with_the_tracking_noise(tmp_path):
    """Rebuilt from the documented draws (one generator ``default_rng([seed, 14])``: plan, holds,
    training runs, test runs; each white noise then tracking error), the written D1 is the
    noise-free plant plus exactly that AR(1) error and drift, bit for bit."""
    plant = SoftTail.hardware()
    ds = load_dataset(generate_softtail_dataset(tmp_path / "data", TINY_HW, seed=4, plant=plant))
    rng = np.random.default_rng([4, 14])
    plan = trajectory_plan(TINY_HW, rng)
    T_hold = int(round(TINY_HW.hold_s / plant.dt)) + 1
    n_holds = 1 + 2 * (TINY_HW.d2_levels - 1)
    rng.standard_normal((n_holds, T_hold))  # the holds' white noise (0 deg here, but drawn)
    tracking_error(HARDWARE_TRACKING, (n_holds, T_hold), plant.dt, rng)
    for split, seconds in (("train", TINY_HW.train_s), ("test", TINY_HW.test_s)):
        theta, u = _clean_runs(plant, plan[split], seconds)
        white = np.deg2rad(TINY_HW.noise_deg) * rng.standard_normal(theta.shape)
        error = tracking_error(HARDWARE_TRACKING, theta.shape, plant.dt, rng)
        got = getattr(ds, split)
        np.testing.assert_array_equal(got.u, u)
        np.testing.assert_array_equal(got.x[:, :, 0], theta + white + error)
        assert np.rad2deg(np.abs(error).max()) > 0.5  # the tracking error is there, not negligible
    assert ds.metadata["plant"]["tracking"] == {k: float(v) for k, v in dataclasses.asdict(HARDWARE_TRACKING).items()}
    assert ds.metadata["plant"]["name"] == "soft_tail_hardware"
    # the RMSE floor of a perfect predictor: the RMS of the error over a test run (drift from 0)
    e = tracking_error(HARDWARE_TRACKING, (4000, ds.test.x.shape[1]), plant.dt, np.random.default_rng(0))
    assert noise_floor(ds) == pytest.approx(np.rad2deg(np.sqrt(np.mean(e**2))), rel=0.02)


def test_a_stored_data_set_of_another_tracking_noise_is_not_reused(tmp_path):
    """The native study reuses OUT/seed<k>/data only for the same protocol, seed and plant
    description, tracking noise included (it is not a plant parameter)."""
    out = tmp_path / "out"
    plant = SoftTail.hardware()
    quiet = dataclasses.replace(plant.tracking, std=0.0)
    generate_softtail_dataset(out / "seed0" / "data", TINY_HW, 0, SoftTail(plant.params, tracking=quiet))
    ds = softtail._dataset(out, None, TINY_CONFIG, 0, plant, progress=False)
    assert ds.metadata["plant"]["tracking"]["std"] == HARDWARE_TRACKING.std
    stamp = (out / "seed0" / "data" / "D1_test.h5").stat().st_mtime_ns
    again = softtail._dataset(out, None, TINY_CONFIG, 0, plant, progress=False)  # the same plant: reused
    assert (out / "seed0" / "data" / "D1_test.h5").stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(again.test.x, ds.test.x)


def test_the_recordings_round_trip_exactly_and_leave_out_unsettled_holds(tmp_path):
    short = SwitchingProtocol("short", levels=(0.75,), train_runs=2, test_runs=1, in_distribution_runs=0, train_s=4.0,
                              test_s=2.0, d2_levels=3, d2_repeats=1, hold_s=0.4, average_s=0.2, noise_deg=0.0)
    man = write_softtail_recordings(tmp_path / "csv", short, seed=1)
    # from rest only the rest state (hold 0) is steady within 0.4 s
    assert man["holds_unsettled"] == [1, 2, 3, 4] and man["files"]["holds"] == ["holds/hold_000.csv"]
    assert man["hold_s"] == pytest.approx(0.18) and json.loads((tmp_path / "csv" / MANIFEST).read_text())["seed"] == 1
    text = (tmp_path / "csv" / "train" / "train_001.csv").read_text().splitlines()
    assert text[0] == "t,pwm1,pwm2,theta" and len(text) == 1 + 200
    rows = np.array([[float(c) for c in line.split(",")] for line in text[1:]])
    from anchortools.studies.softtail_protocol import simulate_protocol

    y, u = simulate_protocol(short, 1)["train"]
    np.testing.assert_array_equal(rows[:, 0], np.arange(200) * 0.02)
    np.testing.assert_array_equal(rows[:, 1:3], u[1])
    np.testing.assert_array_equal(rows[:, 3], y[1, :, 0])  # repr floats read back exactly
    deg = write_softtail_recordings(tmp_path / "deg", short, seed=1, angle_unit="deg")
    lines = (tmp_path / "deg" / "train" / "train_001.csv").read_text().splitlines()
    assert deg["angle_column"] == "theta_deg" and lines[0].endswith(",theta_deg")
    np.testing.assert_array_equal([float(v.split(",")[3]) for v in lines[1:]], np.rad2deg(y[1, :, 0]))
    args = import_arguments(deg, tmp_path / "d", tmp_path / "deg")
    assert [a[a.index("--states") + 1] for a in args] == ["theta_deg"] * len(args)
    targets = [a[a.index("--split") + 1] if "--split" in a else "static" for a in args]
    assert targets == ["static", "train", "test", "test"]
    script = (tmp_path / "deg" / "import.sh").read_text()
    assert script.count("anchortools data import") == 4 and '"$HERE"/holds/hold_000.csv' in script
    with pytest.raises(ValueError, match="angle_unit must be 'rad' or 'deg'"):
        write_softtail_recordings(tmp_path / "x", short, angle_unit="grad")


def test_data_import_and_reproduce_data_on_the_hardware_recordings_give_the_native_table(tmp_path, monkeypatch,
                                                                                         capsys):
    """The user's path on the hardware tail's seed-0 recording: write the CSV files, ``data
    import`` them, ``reproduce softtail --data DIR --preset hardware``; the imported arrays are the
    native data set's bit for bit and every score, claim, table and choice equals the native
    ``reproduce softtail --preset hardware --seeds 0`` run's exactly. Only the plant's diagnostics
    (quasi-static errors, noise floor, the plant table) are missing from the --data run."""
    monkeypatch.setitem(softtail.PRESETS, "hardware", TINY_CONFIG)
    native, given, data = tmp_path / "native", tmp_path / "given", tmp_path / "data"
    assert main(["reproduce", "softtail", "--preset", "hardware", "--seeds", "0", "--out", str(native), "--quiet"]) == 0
    table_native = capsys.readouterr().out
    man = write_softtail_recordings(tmp_path / "csv", TINY_HW, seed=0, plant=TINY_CONFIG.make_plant())
    assert man["holds_unsettled"] == []
    for args in import_arguments(man, data, tmp_path / "csv"):
        assert main(args) == 0, args
    a, b = load_dataset(native / "seed0" / "data"), load_dataset(data)
    for part in ("equilibria", "train", "test"):
        np.testing.assert_array_equal(getattr(a, part).x, getattr(b, part).x, err_msg=part)
        np.testing.assert_array_equal(getattr(a, part).u, getattr(b, part).u, err_msg=part)
    assert [w["switching_hz"] for w in b.metadata["trajectories"]["test"]] == [0.5, 1.0, 0.25]
    capsys.readouterr()
    assert main(["reproduce", "softtail", "--preset", "hardware", "--data", str(data), "--out", str(given),
                 "--quiet"]) == 0
    table_given = capsys.readouterr().out
    ra = json.loads((native / "results.json").read_text())
    rb = json.loads((given / "results.json").read_text())
    assert ra["summary"] == rb["summary"] and ra["mid_motion_summary"] == rb["mid_motion_summary"]
    sa, sb = ra["seeds"]["0"], rb["seeds"]["given"]
    for key in ("scores", "claims", "mid_motion", "mid_motion_claims", "memory", "envelope_deg", "groups",
                "train_hz", "train_range_deg", "anchor_static_rmse_deg", "dataset"):
        assert sa[key] == sb[key], key
    for key in ("hyperparameters", "table1", "certificates", "failed"):
        assert sa["study"][key] == sb["study"][key], key
    assert "quasi_static_error_deg" in sa and "quasi_static_error_deg" not in sb
    assert sa["noise_floor_deg"] > 0 and sb["noise_floor_deg"] is None and rb["plant"] is None
    # the printed table and claims are the same text (only the data line and the timing differ)
    body = [line for line in table_native.splitlines() if line.startswith(("|", "  "))]
    assert body and body == [line for line in table_given.splitlines() if line.startswith(("|", "  "))]
