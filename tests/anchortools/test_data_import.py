"""Measured-data import (issue 14, item 4): CSV recordings -> data-set files, known answers.

The recordings are a first-order lag ``tau theta' = u - theta`` under a square-wave input
(levels 0.2 and 1.0, switching every second), whose solution is known in closed form. Linear
interpolation of a function with ``|theta''| <= M`` on samples at most ``h`` apart errs by at
most ``h**2 M / 8``; across a kink (a switch between two samples) with slope jump ``J`` the
error is at most ``h J / 4`` more.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import tracemalloc

import h5py
import numpy as np
import pytest

from anchortools.data import csv_import as data_import
from anchortools.cli import main
from anchortools.data.csv_import import import_csv, parse_labels, resample
from anchortools.data.dataset_files import load_dataset
from fmu_models.files import DiskFullError

TAU, PERIOD, LEVELS = 0.3, 1.0, (0.2, 1.0)
M = (LEVELS[1] - LEVELS[0]) / TAU**2  # bound on |theta''|
J = (LEVELS[1] - LEVELS[0]) / TAU  # bound on the slope jump at a switch


def square(t):
    return np.where(np.floor(np.asarray(t) / PERIOD + 1e-9) % 2 == 0, LEVELS[0], LEVELS[1])


def lag(t):
    """theta(t) of the lag from theta(0) = 0 under :func:`square` (exact)."""
    t = np.asarray(t, dtype=float)
    k = np.floor(t / PERIOD).astype(int)
    theta0 = [0.0]
    for i in range(int(k.max()) + 1):
        u = LEVELS[i % 2]
        theta0.append(u + (theta0[-1] - u) * np.exp(-PERIOD / TAU))
    u = np.where(k % 2 == 0, LEVELS[0], LEVELS[1])
    return u + (np.take(theta0, k) - u) * np.exp(-(t - k * PERIOD) / TAU)


def write_csv(path, columns: dict, header=None):
    names = list(columns) if header is None else header
    rows = zip(*columns.values())
    lines = [",".join(names)] + [",".join("" if np.isnan(v) else repr(float(v)) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def recording(path, t, *, nan_rows=()):
    theta = lag(t)
    theta[list(nan_rows)] = np.nan
    return write_csv(path, {"t": t, "pwm": square(t), "theta": theta, "likelihood": np.ones_like(t)})


def one_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("anchortools data import: error: "), err
    for needle in needles:
        assert needle in err[0], err[0]
    return err[0]


BASE = ["data", "import", "--time", "t", "--inputs", "pwm", "--states", "theta"]


def test_round_trip_resamples_states_linearly_and_holds_inputs(tmp_path):
    dt = 0.02
    regular = recording(tmp_path / "regular.csv", np.arange(1501) * 0.008)  # 0..12 s at dt / 2.5
    rng = np.random.default_rng(0)
    t = np.arange(801) * 0.01 + rng.uniform(-0.003, 0.003, 801)
    t[0] = 0.0
    t = t[(t < 4.5) | (t > 5.1)]  # a 0.6 s gap: two pieces
    jittered = recording(tmp_path / "jittered.csv", t, nan_rows=(50, 51, 300))
    res = import_csv([regular, jittered], tmp_path / "ds", target="train", time="t", inputs=["pwm"],
                     states=["theta"], dt=dt, window=2.0, labels=["switching_hz=0.5", "rig=tail A"])
    c = res.counts
    # regular: 601 samples -> 6 windows of 100 + 1 leftover; jittered: ~4.5 s -> 2, ~2.9 s -> 1
    assert (res.n_added, res.n_steps, res.dt) == (9, 100, dt)
    assert (c["pieces"], c["gaps_split"], c["rows_with_nan"], c["windows_kept"]) == (3, 1, 3, 9)
    assert [f["windows"] for f in c["per_file"]] == [6, 3]

    with h5py.File(res.path, "r") as f:
        x, u = f["D1_states"][()], f["D1_inputs"][()]
        waveforms = json.loads(f.attrs["waveforms"])
        assert json.loads(f.attrs["plant"])["files"][1]["name"] == "jittered.csv" and "generation" not in f.attrs
    assert x.shape == (9, 100, 1) and u.shape == (9, 100, 1) and len(waveforms) == 9
    valid = t[~np.isin(np.arange(t.size), (50, 51, 300))]
    h_jit = np.diff(valid)[np.diff(valid) < 0.5].max()
    for i, label in enumerate(waveforms):
        assert label["switching_hz"] == 0.5 and label["rig"] == "tail A"
        tk = label["t_start"] + dt * np.arange(100)
        if label["source"] == "regular.csv":  # switches fall on samples: only the smooth bound
            tol = 0.008**2 * M / 8 + 1e-12
            assert u[i, :, 0] == pytest.approx(square(np.round(tk / dt) * dt), abs=0)  # held exactly
        else:
            tol = h_jit * J / 4 + h_jit**2 * M / 8
            assert set(np.unique(u[i])) <= set(LEVELS)  # nothing intermediate at the switches
        assert np.max(np.abs(x[i, :, 0] - lag(tk))) <= tol
    assert [w["t_start"] for w in waveforms[:6]] == pytest.approx([0, 2, 4, 6, 8, 10], abs=1e-12)


def test_resample_is_exact_on_linear_data_and_holds_the_previous_input():
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.5])
    u = np.array([[1.0], [2.0], [3.0], [4.0], [5.0]])
    tk, uk, xk = resample(t, u, 3 * t[:, None] - 1, 0.1)
    np.testing.assert_allclose(tk, [0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-15)
    np.testing.assert_allclose(xk[:, 0], 3 * tk - 1, atol=1e-12)
    np.testing.assert_array_equal(uk[:, 0], [1, 2, 2, 4, 4, 5])


def test_default_window_truncates_every_piece_to_the_shortest(tmp_path, capsys):
    a = recording(tmp_path / "a.csv", np.arange(301) * 0.01)
    b = recording(tmp_path / "b.csv", np.arange(501) * 0.01)
    assert main([*BASE, "--csv", str(a), str(b), "--split", "test", "--out", str(tmp_path)]) == 0
    line = capsys.readouterr().out.strip()
    assert line.count("\n") == 0 and "+2 trajectories of T = 301 at dt = 0.01 s" in line
    assert "200 samples truncated" in line
    with h5py.File(tmp_path / "D1_test.h5", "r") as f:
        assert f["dt"][()] == pytest.approx(0.01, rel=1e-12)
        assert json.loads(f.attrs["counts"])["imports"][0]["samples_truncated"] == 200


def test_hold_gives_the_plateau_means(tmp_path):
    levels = [0.0, 0.5, 1.0, 0.5, 0.8]  # the last is held 0.4 s only
    lengths = [3.0, 3.0, 3.0, 3.0, 0.4]
    t, u, x1, x2 = [], [], [], []
    rng = np.random.default_rng(1)
    start = 0.0
    for level, length in zip(levels, lengths):
        tt = start + np.arange(round(length / 0.01)) * 0.01
        settled = tt >= start + 1.5
        t.append(tt), u.append(np.full(tt.size, level))
        x1.append(np.where(settled, 2 * level, rng.normal(size=tt.size)))  # a transient, then the plateau
        x2.append(np.where(settled, 0.1 - level, rng.normal(size=tt.size)))
        start += length
    cols = {"t": np.concatenate(t), "pwm": np.concatenate(u), "a": np.concatenate(x1), "b": np.concatenate(x2)}
    cols["a"][1000] = np.nan
    path = write_csv(tmp_path / "steps.csv", cols)
    res = import_csv([path], tmp_path, target="static", time="t", inputs=["pwm"], states=["a", "b"], hold=1.0)
    assert (res.n_added, res.counts["segments"], res.counts["segments_too_short"], res.counts["rows_with_nan"]) == (
        4, 5, 1, 1)
    with h5py.File(res.path, "r") as f:
        np.testing.assert_array_equal(f["D2_inputs"][()][:, 0], levels[:4])
        np.testing.assert_allclose(f["D2_states"][()], [[2 * v, 0.1 - v] for v in levels[:4]], atol=1e-12)


def test_three_imports_make_a_data_set(tmp_path, capsys):
    out = tmp_path / "tail"
    rows = write_csv(tmp_path / "static.csv", {"pwm": [0.1, 0.2, np.nan, 0.4], "theta": [1.0, 2.0, 3.0, 4.0]})
    train = recording(tmp_path / "train.csv", np.arange(601) * 0.01)
    test = recording(tmp_path / "test.csv", np.arange(401) * 0.01)
    more = recording(tmp_path / "more.csv", np.arange(401) * 0.01)
    common = ["--inputs", "pwm", "--states", "theta", "--out", str(out)]
    assert main(["data", "import", "--csv", str(rows), "--static", *common]) == 0
    assert main([*BASE, "--csv", str(train), "--split", "train", "--window", "2", "--label", "hz=0.5",
                 "--out", str(out)]) == 0
    assert main([*BASE, "--csv", str(test), "--split", "test", "--window", "1", "--label", "hz=2",
                 "--out", str(out)]) == 0
    # appending takes dt and T from the file
    assert main([*BASE, "--csv", str(more), "--split", "train", "--append", "--label", "hz=3", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4 and "+3 equilibria" in lines[0] and "1 with NaN dropped" in lines[0]
    assert "+2 trajectories" in lines[3] and "(5 in the file)" in lines[3]

    ds = load_dataset(out)
    assert ds.equilibria.x.shape == (3, 1) and ds.equilibria.u.shape == (3, 1)
    assert ds.train.x.shape == (5, 200, 1) and ds.test.x.shape == (4, 100, 1) and ds.dt == pytest.approx(0.01)
    assert ds.layout.state_names == ("theta",) and ds.metadata["source"] == "anchortools"
    labels = ds.metadata["trajectories"]
    assert [d["hz"] for d in labels["train"]] == [0.5, 0.5, 0.5, 3.0, 3.0]
    assert [d["source"] for d in labels["test"]] == ["test.csv"] * 4
    assert ds.metadata["plant"]["name"] == "imported" and ds.metadata["plant"]["files"][0]["name"] == "static.csv"
    for d, (name, t0) in zip(labels["train"], [("train.csv", 0), ("train.csv", 2), ("train.csv", 4),
                                               ("more.csv", 0), ("more.csv", 2)]):
        assert d["source"] == name and d["t_start"] == pytest.approx(t0)
    assert main(["data", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "used 5/5 trajectories" in text and "D1_test.h5" in text


def test_labels_parse_numbers_as_floats():
    assert parse_labels(["a=0.5", "b=x", "c=1e3", "d=-.5", "e=tail A", "f=1.2.3"]) == {
        "a": 0.5, "b": "x", "c": 1000.0, "d": -0.5, "e": "tail A", "f": "1.2.3"}
    with pytest.raises(ValueError, match="reserved"):
        parse_labels(["source=x"])


BAD_LABELS = {
    "nan": (["switching_hz=nan"], "label 'switching_hz=nan': 'nan' is not a finite number"),
    "overflow": (["switching_hz=1e999"], "label 'switching_hz=1e999': '1e999' is not a finite number"),
    "inf": (["switching_hz=inf"], "label 'switching_hz=inf': 'inf' is not a finite number"),
    "-infinity": (["k=-Infinity"], "label 'k=-Infinity': '-Infinity' is not a finite number"),
    "empty": (["k="], "label 'k=' has an empty value"),
    "blank": (["k=  "], "label 'k=  ' has an empty value"),
    "repeated": (["k=1", "k=2"], "label key 'k' is given twice"),
    "underscore": (["k=1_000"], "label 'k=1_000': '1_000' is not a plain decimal number (e.g. 1000 or 1e3)"),
}


@pytest.mark.parametrize("case", list(BAD_LABELS))
def test_bad_labels_are_refused(case):
    items, message = BAD_LABELS[case]
    with pytest.raises(ValueError) as info:
        parse_labels(items)
    assert str(info.value) == message


def test_bad_labels_are_one_line_from_the_cli(tmp_path, capsys):
    _, good = _files(tmp_path)
    argv = [*BASE, "--csv", str(good), "--split", "train", "--out", str(tmp_path / "o")]
    msg = one_error(capsys, [*argv, "--label", "k=1", "--label", "k=2"])
    assert msg == "anchortools data import: error: label key 'k' is given twice"
    msg = one_error(capsys, [*argv, "--label", "switching_hz=nan"])
    assert msg == "anchortools data import: error: label 'switching_hz=nan': 'nan' is not a finite number"
    with pytest.raises(ValueError, match="^label 'hz=nan': 'nan' is not a finite number$"):
        import_csv([good], tmp_path / "o", target="train", time="t", inputs=["pwm"], states=["theta"],
                   labels={"hz": float("nan")})
    assert not (tmp_path / "o").exists()


def _files(tmp_path):
    t = np.arange(101) * 0.01
    good = recording(tmp_path / "good.csv", t)
    return t, good


ERRORS = {
    "missing column": (lambda p, t: write_csv(p, {"t": t, "pwm": square(t)}),
                       [], ["bad.csv", "no column 'theta'", "the file has 't', 'pwm'"]),
    "text cell": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,1,abc\n"), [],
                  ["bad.csv: line 3, column 'theta': 'abc' is not a number"]),
    "time goes back": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.2,1,2\n0.1,1,2\n"), [],
                       ["bad.csv: time 't' does not increase at line 4"]),
    "empty": (lambda p, t: p.write_text(""), [], ["bad.csv: empty file"]),
    "header only": (lambda p, t: p.write_text("t,pwm,theta\n"), [], ["bad.csv: no data rows"]),
    "irregular without dt": (lambda p, t: recording(p, np.cumsum(np.r_[0, np.full(100, 0.01), np.full(100, 0.012)])),
                             [], ["bad.csv: sample intervals", "give dt (--dt)"]),
    "hold for trajectories": (lambda p, t: recording(p, t), ["--hold", "1"],
                              ["hold (--hold) not used for trajectories (--split)"]),
    "window not a multiple": (lambda p, t: recording(p, t), ["--window", "0.105"],
                              ["window (--window) 0.105 s is not a whole number"]),
    "row longer than the header": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,1,2,3\n0.2,1,2\n"), [],
                                   ["bad.csv: line 3: 4 fields, more than the 3 of the header"]),
    "trailing comma": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2,\n"), [],
                       ["bad.csv: line 2: 4 fields, more than the 3 of the header"]),
    "underscore": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,1_000,2\n"), [],
                   [("bad.csv: line 3, column 'pwm': '1_000' is not a number (plain decimal or scientific "
                     "notation, e.g. -0.5 or 1e-3)")]),
    "non-ASCII digits": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,\u0661,2\n"), [],
                         ["bad.csv: line 3, column 'pwm': '\u0661' is not a number"]),
    "infinity": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,1,-inf\n"), [],
                 ["bad.csv: line 3, column 'theta': '-inf' is not a finite number"]),
    "overflow": (lambda p, t: p.write_text("t,pwm,theta\n0,1,2\n0.1,1,1e999\n"), [],
                 ["bad.csv: line 3, column 'theta': '1e999' is not a finite number"]),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_errors_are_one_line(tmp_path, capsys, case):
    make, extra, needles = ERRORS[case]
    t, good = _files(tmp_path)
    bad = tmp_path / "bad.csv"
    make(bad, t)
    files = [str(bad)] if case != "missing column" else [str(good), str(bad)]
    msg = one_error(capsys, [*BASE, "--csv", *files, "--split", "train", "--out", str(tmp_path / "o"), *extra],
                    *needles)
    if case == "missing column":
        assert "(which good.csv has)" in msg
    assert not (tmp_path / "o").exists()


def test_existing_files_are_refused_or_must_match(tmp_path, capsys):
    _, good = _files(tmp_path)
    argv = [*BASE, "--csv", str(good), "--split", "train", "--out", str(tmp_path)]
    assert main([*argv, "--window", "0.5"]) == 0
    msg = one_error(capsys, argv, "D1_train.h5 exists; use append (--append) to add to it, or remove it")
    assert "append=True" not in msg
    one_error(capsys, [*argv, "--append", "--window", "0.2"], "T = 50", "T = 20")
    one_error(capsys, [*argv, "--append", "--dt", "0.02"], "has dt = 0.01 s", "dt = 0.02 s")
    other = write_csv(tmp_path / "other.csv", {"t": [0.0, 0.01], "pwm": [1.0, 1.0], "phi": [0.0, 0.0]})
    one_error(capsys, ["data", "import", "--csv", str(other), "--time", "t", "--inputs", "pwm", "--states", "phi",
                       "--split", "test", "--out", str(tmp_path)], "same channels")


def test_a_full_disk_is_one_line(tmp_path, capsys, monkeypatch):
    _, good = _files(tmp_path)

    def full(*args, **kwargs):
        raise DiskFullError(errno.ENOSPC, f"cannot write data set file {tmp_path}/D1_train.h5: no space left on device")

    monkeypatch.setattr(data_import, "write_trajectories", full)
    one_error(capsys, [*BASE, "--csv", str(good), "--split", "train", "--out", str(tmp_path)], "no space left")


def test_a_short_row_is_nan_and_plain_numbers_are_read(tmp_path):
    path = tmp_path / "rows.csv"
    path.write_text("t,pwm,theta\n0,+1,2\n0.1,1\n0.2,.5,-3.\n0.3,1E-3,2e+1\n")
    res = import_csv([path], tmp_path, target="static", time="t", inputs=["pwm"], states=["theta"])
    assert (res.n_added, res.counts["rows_read"], res.counts["rows_with_nan"]) == (3, 4, 1)
    with h5py.File(res.path, "r") as f:
        np.testing.assert_array_equal(f["D2_inputs"][()][:, 0], [1.0, 0.5, 0.001])
        np.testing.assert_array_equal(f["D2_states"][()][:, 0], [2.0, -3.0, 20.0])


# ---------------------------------------------------------------------------- dt and the sample limit
def _fifty_hz(path, n=500):
    return recording(path, np.arange(n) * 0.02)


@pytest.mark.parametrize("dt", ["1e-8", "1e-300", "1e-5", "0.0019"])
def test_a_dt_much_finer_than_the_recording_is_refused(tmp_path, capsys, monkeypatch, dt):
    monkeypatch.chdir(tmp_path)
    _fifty_hz(tmp_path / "fifty.csv")
    msg = one_error(capsys, [*BASE, "--csv", "fifty.csv", "--split", "train", "--dt", dt, "--out", "o"])
    assert msg == (f"anchortools data import: error: fifty.csv: dt = {float(dt):g} s is more than 10 times finer than "
                   "the file's median sample interval 0.02 s (upsampling invents data); give dt (--dt) of at least "
                   "0.002 s")
    assert not (tmp_path / "o").exists()


def test_a_dt_ten_times_finer_is_accepted(tmp_path):
    path = _fifty_hz(tmp_path / "fifty.csv")
    res = import_csv([path], tmp_path, target="train", time="t", inputs=["pwm"], states=["theta"], dt=0.002)
    assert (res.n_added, res.n_steps) == (1, 4991)  # 9.98 s / 0.002 s + 1


def test_a_piece_over_the_sample_limit_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(data_import, "MAX_PIECE_SAMPLES", 1000)
    monkeypatch.chdir(tmp_path)
    recording(tmp_path / "long.csv", np.arange(1001) * 0.01)
    msg = one_error(capsys, [*BASE, "--csv", "long.csv", "--split", "train", "--out", "o"])
    assert msg == ("anchortools data import: error: long.csv: the piece from 0 s to 10 s is 1e+03 samples at "
                   "dt = 0.01 s, more than the limit of 1000 per piece; split the file or give a coarser dt (--dt)")
    assert main([*BASE, "--csv", "long.csv", "--split", "train", "--dt", "0.0101", "--out", "o"]) == 0  # 991


@pytest.mark.parametrize("dt", [1e-300, 5e-324])
def test_resample_refuses_a_grid_over_the_limit_without_allocating_it(dt):
    with pytest.raises(ValueError, match=r"^1 s at dt = .* s is inf samples, more than the limit of 10000000 per "
                                         r"piece$"):
        resample([0.0, 1.0], [[0.0], [1.0]], [[0.0], [1.0]], dt)
    assert data_import.MAX_PIECE_SAMPLES == 10_000_000


# ---------------------------------------------------------------------------- the end of the grid
def test_resample_takes_a_last_instant_within_half_a_sample_and_holds_there():
    tk, uk, xk = resample([0.0, 0.1, 0.196], [[1.0], [2.0], [3.0]], [[0.0], [1.0], [5.0]], 0.1)
    np.testing.assert_allclose(tk, [0.0, 0.1, 0.2], atol=1e-15)
    np.testing.assert_array_equal(uk[:, 0], [1, 2, 3])
    np.testing.assert_allclose(xk[:, 0], [0.0, 1.0, 5.0], atol=1e-12)  # held, not extrapolated
    tk, _, _ = resample([0.0, 0.1, 0.149], [[1.0], [2.0], [3.0]], [[0.0], [1.0], [5.0]], 0.1)
    np.testing.assert_allclose(tk, [0.0, 0.1], atol=1e-15)  # 0.2 is more than half a sample after 0.149


def test_timestamp_jitter_does_not_cost_the_last_window(tmp_path, capsys):
    rng = np.random.default_rng(2)
    t = np.arange(800) * 0.02 + rng.uniform(-0.002, 0.002, 800)  # 16 s at 50 Hz, +-2 ms
    t[0], t[-1] = 0.002, 15.98 - 0.002  # the worst case: the last valid time 15.976 s after the first
    path = recording(tmp_path / "jitter.csv", t)
    assert main([*BASE, "--csv", str(path), "--split", "train", "--dt", "0.02", "--window", "8",
                 "--out", str(tmp_path)]) == 0
    line = capsys.readouterr().out
    assert "+2 trajectories of T = 400 at dt = 0.02 s" in line and "0 leftover samples dropped" in line
    with h5py.File(tmp_path / "D1_train.h5", "r") as f:
        x = f["D1_states"][()]
    assert x[1, -1, 0] == lag(t[-1:])[0]  # the grid's last instant, 15.982 s, holds the last sample


# ---------------------------------------------------------------------------- files that cannot be read
def test_unreadable_paths_are_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _files(tmp_path)
    (tmp_path / "adir.csv").mkdir()
    head = "anchortools data import: error: "
    argv = [*BASE, "--split", "train"]
    assert one_error(capsys, [*argv, "--csv", "adir.csv", "--out", "o"]) == head + \
        "adir.csv: is a directory, not a CSV file"
    assert one_error(capsys, [*argv, "--csv", "good.csv", "nonexist.csv", "--out", "o"]) == head + \
        "nonexist.csv: file not found"
    assert one_error(capsys, [*argv, "--csv", "good.csv", "--out", "good.csv"]) == head + \
        "--out good.csv: exists and is not a folder"
    assert not (tmp_path / "o").exists()
    with pytest.raises(NotADirectoryError, match="^good.csv: exists and is not a folder$"):
        import_csv(["good.csv"], "good.csv", target="train", time="t", inputs=["pwm"], states=["theta"])
    with pytest.raises(FileNotFoundError, match="^nonexist.csv: file not found$"):
        import_csv(["nonexist.csv"], "o", target="train", time="t", inputs=["pwm"], states=["theta"])


# ---------------------------------------------------------------------------- DeepLabCut files
def _dlc(path, frames, tip_x, tip_y, base_x, *, individuals=None):
    rows = ["scorer," + ",".join(["DLC_resnet50_tailJan1shuffle1_100000"] * 6)]
    if individuals:
        rows.append("individuals," + ",".join([individuals] * 6))
    rows += ["bodyparts,tip,tip,tip,base,base,base", "coords,x,y,likelihood,x,y,likelihood"]
    for row in zip(frames, tip_x, tip_y, base_x):
        rows.append(f"{row[0]},{float(row[1])!r},{float(row[2])!r},0.99,{float(row[3])!r},5.0,0.98")
    path.write_text("\n".join(rows) + "\n")
    return path


def test_a_deeplabcut_file_is_read_with_joined_column_names(tmp_path):
    frames = np.arange(6)
    tip_x, tip_y, base_x = 10.0 + frames, 20.0 - frames, np.repeat([0.0, 1.0, 2.0], 2)
    path = _dlc(tmp_path / "video1DLC.csv", frames, tip_x, tip_y, base_x)
    res = import_csv([path], tmp_path, target="static", time="frame", inputs=["base_x"],
                     states=["tip_x", "tip_y", "tip_likelihood"], hold=1.0)
    assert (res.n_added, res.counts["segments"]) == (3, 3)  # one per held base_x, the mean of 2 frames
    with h5py.File(res.path, "r") as f:
        np.testing.assert_array_equal(f["D2_inputs"][()][:, 0], [0.0, 1.0, 2.0])
        np.testing.assert_allclose(f["D2_states"][()], [[10.5, 19.5, 0.99], [12.5, 17.5, 0.99], [14.5, 15.5, 0.99]])
    multi = _dlc(tmp_path / "multi.csv", frames, tip_x, tip_y, base_x, individuals="mouse1")
    rec = data_import.read_recording(multi, "frame", ["mouse1_base_x"], ["mouse1_tip_y"])
    np.testing.assert_array_equal(rec.x[:, 0], tip_y)


DLC_ERRORS = {
    "missing column": ("scorer,s,s\nbodyparts,tip,tip\ncoords,x,y\n0,1,2\n",
                       ("dlc.csv: no column 'pwm', 'theta'; the file has 'frame', 'tip_x', 'tip_y' (joined from its "
                        "DeepLabCut header rows as <bodypart>_<coord>)")),
    "one header row": ("scorer,pwm,theta\n0,1,2\n",
                       ("dlc.csv: line 2: this looks like a DeepLabCut file with a 3-row header "
                        "(scorer/bodyparts/coords), but this row starts with '0'; flatten it to one header row "
                        "(e.g. tip_x, tip_y) first")),
    "no coords row": ("Scorer,s,s\nbodyparts,tip,tip\n",
                      ("dlc.csv: line 2: this looks like a DeepLabCut file with a 3-row header "
                       "(scorer/bodyparts/coords), but the file ends before the 'coords' row; flatten it to one "
                       "header row (e.g. tip_x, tip_y) first")),
    "short row": ("scorer,s,s\nbodyparts,tip\ncoords,x,y\n",
                  ("dlc.csv: line 2: this looks like a DeepLabCut file with a 3-row header (scorer/bodyparts/coords), "
                   "but its 'bodyparts' row has 2 cells, the 'scorer' row 3; flatten it to one header row "
                   "(e.g. tip_x, tip_y) first")),
}


@pytest.mark.parametrize("case", list(DLC_ERRORS))
def test_deeplabcut_header_errors(tmp_path, capsys, monkeypatch, case):
    text, message = DLC_ERRORS[case]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "dlc.csv").write_text(text)
    msg = one_error(capsys, ["data", "import", "--csv", "dlc.csv", "--inputs", "pwm", "--states", "theta",
                             "--static", "--out", "o"])
    assert msg == "anchortools data import: error: " + message


# ---------------------------------------------------------------------------- only regular files, bounded memory
@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_devices_and_pipes_are_refused_in_one_line(tmp_path, capsys, monkeypatch, kind):
    """issue 26, item 4: /dev/zero (or a pipe) was read without bound until memory ran out."""
    monkeypatch.chdir(tmp_path)
    if kind == "fifo":
        os.mkfifo("pipe.csv")  # no writer: opening it for reading must not wait
        path, what = "pipe.csv", "a pipe (FIFO)"
    else:
        path, what = "/dev/zero", "a character device"
    msg = one_error(capsys, [*BASE, "--csv", path, "--split", "train", "--out", "o"])
    assert msg == (f"anchortools data import: error: {path}: is {what}, not a regular file; CSV files are read from "
                   "regular files only")
    assert not (tmp_path / "o").exists()


def test_a_line_without_end_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(data_import, "MAX_LINE_CHARS", 1000)
    path = tmp_path / "long.csv"
    path.write_text("t,pwm,theta\n" + "1" * 5000)
    with pytest.raises(ValueError, match="^.*long.csv: a line is longer than 1000 characters"):
        data_import.read_recording(path, "t", ["pwm"], ["theta"])


def test_lines_and_digest_do_not_depend_on_the_read_blocks(tmp_path, monkeypatch):
    """A "\\r\\n", a multi-byte character or the byte-order mark split across two read blocks."""
    text = "\ufefft,pwm,theta\r\n0,1,2\r\n0.1,1,\"3\"\r0.2,1,4\n0.3,\u00e9\n"
    path = tmp_path / "f.csv"
    path.write_bytes(text.encode())
    for size in (1, 2, 3, 5, 7, 1 << 20):
        monkeypatch.setattr(data_import, "_READ_BYTES", size)
        with pytest.raises(ValueError, match="line 5, column 'pwm': '\u00e9' is not a number"):
            data_import.read_recording(path, "t", ["pwm"], ["theta"])
    good = text[:text.index("0.3")].encode()
    path.write_bytes(good + b"0.3,1,\xff\n")
    for size in (1, 4, 1 << 20):
        monkeypatch.setattr(data_import, "_READ_BYTES", size)
        with pytest.raises(ValueError, match=rf"f.csv: not UTF-8 text \(invalid start byte at byte {len(good) + 6}\)$"):
            data_import.read_recording(path, "t", ["pwm"], ["theta"])
    path.write_bytes(good)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    for size in (1, 3, 1 << 20):
        monkeypatch.setattr(data_import, "_READ_BYTES", size)
        rec = data_import.read_recording(path, "t", ["pwm"], ["theta"])
        assert rec.sha256 == digest and rec.n_rows == 3
        np.testing.assert_array_equal(rec.x[:, 0], [2.0, 3.0, 4.0])


#: Peak memory (tracemalloc) of reading a recording, at most this many times its arrays (every
#: used column of every row, float64), plus a constant of a few read blocks.
READ_PEAK_MULTIPLE = 2.5
#: Peak memory of the whole import, at most this many times the output arrays (states and inputs).
IMPORT_PEAK_MULTIPLE = 8.0
#: Constant part of the bounds: the reader's read blocks, decoded text and rows of a float64 block.
READ_SLACK = 3 * 2**20


@pytest.fixture(scope="module")
def big_csv(tmp_path_factory):
    """A ~20 MB DeepLabCut-like recording: t, pwm, theta and 80 columns that are not imported
    (other body parts), 20 000 rows at 50 frames/s."""
    path = tmp_path_factory.mktemp("big") / "big.csv"
    n = 20_000
    t = np.arange(n) * 0.02
    unused = ",".join(f"{0.5 + j / 1000:.9f}" for j in range(80))
    with open(path, "w") as fh:
        fh.write("t,pwm,theta," + ",".join(f"part{j}" for j in range(80)) + "\n")
        fh.writelines(f"{ti:.2f},{ui:.1f},{xi:.9f},{unused}\n" for ti, ui, xi in zip(t, square(t), np.sin(t)))
    return path


def test_reading_takes_a_bounded_multiple_of_its_arrays(big_csv):
    """issue 26, item 4: a 244 MB CSV peaked at 4.76 GB (the file's bytes, its text and every
    row's cells in Python lists); the peak is now set by the used columns, not the file."""
    assert big_csv.stat().st_size > 19e6
    tracemalloc.start()
    try:
        rec = data_import.read_recording(big_csv, "t", ["pwm"], ["theta"])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    arrays = rec.n_rows * 3 * 8
    assert rec.n_rows == 20_000 and rec.x[-1, 0] == round(np.sin(19_999 * 0.02), 9)
    assert peak < READ_PEAK_MULTIPLE * arrays + READ_SLACK, (peak, arrays)


def test_the_import_takes_a_bounded_multiple_of_its_output(big_csv, tmp_path):
    tracemalloc.start()
    try:
        res = import_csv([big_csv], tmp_path, target="train", time="t", inputs=["pwm"], states=["theta"],
                         window=10.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    output = res.n_added * res.n_steps * 2 * 8
    assert res.n_added == 40
    assert peak < IMPORT_PEAK_MULTIPLE * output + READ_SLACK, (peak, output)
