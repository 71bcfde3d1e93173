"""HDF5 storage: the paper authors' layout (incl. MATLAB-style transposed arrays), our metadata,
NaN-row exclusion counts, and clear errors for missing, corrupt and foreign files."""

import json

import h5py
import numpy as np
import pytest

from anchortools import Dataset, StateLayout, load_dataset
from anchortools.data.dataset_files import (
    FORMAT,
    describe_dataset,
    read_equilibria_file,
    read_trajectories_file,
    write_equilibria_file,
    write_trajectories_file,
)

N, T, NTR, NTE = 12, 15, 4, 3


def _arrays(seed=0):
    rng = np.random.default_rng(seed)
    return {
        "u2": rng.uniform(-0.025, 0.025, (N, 3)),
        "x2": rng.normal(size=(N, 144)),
        "xtr": rng.normal(size=(NTR, T, 144)),
        "utr": rng.uniform(-0.025, 0.025, (NTR, T, 3)),
        "xte": rng.normal(size=(NTE, T, 144)),
        "ute": rng.uniform(-0.025, 0.025, (NTE, T, 3)),
    }


def _write_authors(d, a, *, matlab=False, alt_names=False, dt=True):
    """Files as the authors' artifact lays them out (no attributes)."""
    d.mkdir(exist_ok=True)
    sn, in_ = ("states", "inputs") if alt_names else ("D1_states", "D1_inputs")
    s2, i2 = ("states", "inputs") if alt_names else ("D2_states", "D2_inputs")
    with h5py.File(d / "D2_dataset.h5", "w") as f:
        f[s2] = a["x2"].T if matlab else a["x2"]
        f[i2] = a["u2"].T if matlab else a["u2"]
    for name, x, u in (("D1_train.h5", a["xtr"], a["utr"]), ("D1_test.h5", a["xte"], a["ute"])):
        with h5py.File(d / name, "w") as f:
            f[sn] = x.transpose(2, 1, 0) if matlab else x
            f[in_] = u.transpose(2, 1, 0) if matlab else u
            if dt:
                f["dt"] = np.array([[0.03]]) if matlab else 0.03


@pytest.mark.parametrize("matlab,alt_names,dt", [(False, False, True), (True, False, True), (True, True, False),
                                                 (False, True, False)])
def test_reads_the_authors_layout(tmp_path, matlab, alt_names, dt):
    a = _arrays()
    a["x2"][5] = np.nan  # a failed equilibrium
    a["xtr"][2, 7:] = np.nan  # a failed training trajectory
    _write_authors(tmp_path, a, matlab=matlab, alt_names=alt_names, dt=dt)
    ds = load_dataset(tmp_path)
    assert isinstance(ds, Dataset)
    keep = np.arange(N) != 5
    np.testing.assert_array_equal(ds.equilibria.u, a["u2"][keep])
    np.testing.assert_array_equal(ds.equilibria.x, a["x2"][keep])
    np.testing.assert_array_equal(ds.train.x, a["xtr"][[0, 1, 3]])
    np.testing.assert_array_equal(ds.train.u, a["utr"][[0, 1, 3]])
    np.testing.assert_array_equal(ds.test.x, a["xte"])
    assert ds.equilibria.count_text() == f"{N - 1}/{N}" and ds.equilibria.excluded == (5,)
    assert ds.train.count_text() == "3/4" and ds.train.excluded == (2,)
    assert ds.test.count_text() == "3/3"
    assert ds.dt == 0.03 and ds.test.dt == 0.03
    assert ds.layout == StateLayout.cosserat(6, 0.4) and ds.train.layout == ds.layout
    assert ds.metadata["source"] == "external"
    text = " ".join(ds.metadata["assumptions"])
    assert "StateLayout.cosserat(6, 0.4)" in text
    assert ("transposed" in text) == matlab
    assert ("assumed dt = 0.03" in text) == (not dt)
    assert "used 3/4 trajectories, excluded 1" in ds.summary()


def test_single_matlab_trajectory_and_dt_value(tmp_path):
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=(T, 144)), rng.normal(size=(T, 3))
    with h5py.File(tmp_path / "one.h5", "w") as f:
        f["D1_states"], f["D1_inputs"], f["dt"] = x.T, u.T, 0.05
    xr, ur, dt, info = read_trajectories_file(tmp_path / "one.h5")
    np.testing.assert_array_equal(xr[0], x)
    np.testing.assert_array_equal(ur[0], u)
    assert dt == 0.05 and info["transposed"] and info["dt_in_file"]


def test_our_files_round_trip_with_metadata(tmp_path):
    a = _arrays(2)
    a["x2"][[1, 4]] = np.nan
    layout = StateLayout.cosserat(6, 0.5)
    common = {"layout": layout.to_dict(), "generation": "abc", "parameters": {"preset": {"n": N}},
              "seeds": {"master": 3}, "versions": {"numpy": np.__version__}, "plant": {"name": "arm"}}
    write_equilibria_file(tmp_path / "D2_dataset.h5", a["u2"], a["x2"],
                          dict(common, counts={"n_total": N, "n_excluded": 2}),
                          converged=~np.isnan(a["x2"][:, 0]), residual=np.zeros(N))
    write_trajectories_file(tmp_path / "D1_train.h5", a["xtr"], a["utr"], 0.03, dict(common, counts={"n_total": NTR}))
    write_trajectories_file(tmp_path / "D1_test.h5", a["xte"], a["ute"], 0.03, dict(common, counts={"n_total": NTE}))
    with h5py.File(tmp_path / "D2_dataset.h5", "r") as f:
        assert f.attrs["format"] == FORMAT
        assert json.loads(f.attrs["seeds"]) == {"master": 3}
        assert f["D2_states"].shape == (N, 144) and f["D2_inputs"].shape == (N, 3)
        assert f["D2_states"].dtype == np.float64
    ds = load_dataset(tmp_path)
    assert ds.metadata["source"] == "anchortools" and ds.metadata["assumptions"] == []
    assert ds.layout == layout  # the stored layout, not the assumed one
    # Field order is storage order (dict equality ignores it, so check it explicitly).
    assert list(ds.layout.fields) == ["p", "R", "n", "m", "q", "omega"]
    np.testing.assert_array_equal(ds.layout.field_index("p"), layout.field_index("p"))
    assert ds.metadata["seeds"] == {"master": 3} and ds.metadata["plant"] == {"name": "arm"}
    assert ds.metadata["counts"]["D2_dataset.h5"]["n_excluded"] == 2
    assert ds.equilibria.count_text() == f"{N - 2}/{N}"
    np.testing.assert_array_equal(ds.train.x, a["xtr"])
    text = describe_dataset(tmp_path)
    for piece in ("D2_dataset.h5", "D2_states (12, 144)", "used 10/12 equilibria, excluded 2", "dt: 0.03 s",
                  "layout: n_x=144, 6 points", "seeds:", "versions:"):
        assert piece in text
    # Files of different generations do not make one data set.
    write_trajectories_file(tmp_path / "D1_test.h5", a["xte"], a["ute"], 0.03, dict(common, generation="other"))
    with pytest.raises(ValueError, match="different generations"):
        load_dataset(tmp_path)


def test_missing_directory_and_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="data-set directory not found"):
        load_dataset(tmp_path / "nope")
    _write_authors(tmp_path, _arrays())
    (tmp_path / "D1_test.h5").unlink()
    with pytest.raises(FileNotFoundError, match="D1_test.h5"):
        load_dataset(tmp_path)
    with pytest.raises(FileNotFoundError, match="file not found"):
        read_equilibria_file(tmp_path / "absent.h5")


def test_truncated_file_is_a_clear_error(tmp_path):
    _write_authors(tmp_path, _arrays())
    path = tmp_path / "D2_dataset.h5"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match=r"D2_dataset\.h5.*(corrupt|truncated)"):
        load_dataset(tmp_path)
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"D2_dataset\.h5: not a readable HDF5 file"):
        load_dataset(tmp_path)


def test_foreign_files_are_clear_errors(tmp_path):
    _write_authors(tmp_path, _arrays())
    (tmp_path / "D1_train.h5").write_text("time,x\n0,1\n")
    with pytest.raises(ValueError, match=r"D1_train\.h5: not a readable HDF5 file"):
        load_dataset(tmp_path)
    with h5py.File(tmp_path / "D1_train.h5", "w") as f:
        f["images"] = np.zeros((2, 2))
    with pytest.raises(ValueError, match=r"D1_train\.h5: no state dataset .*'images'"):
        load_dataset(tmp_path)
    with h5py.File(tmp_path / "D1_train.h5", "w") as f:
        f["D1_states"] = np.zeros((4, T, 144))
        f["D1_inputs"] = np.zeros((5, T + 1, 3))
    with pytest.raises(ValueError, match=r"D1_train\.h5: .*do not describe the same trajectories"):
        load_dataset(tmp_path)
    with h5py.File(tmp_path / "D1_train.h5", "w") as f:
        f["D1_states"] = np.zeros((4, T, 144))
        f["D1_inputs"] = np.array([["a"] * 3] * T * 4, dtype="S1").reshape(4, T, 3)
    with pytest.raises(ValueError, match="non-numeric"):
        load_dataset(tmp_path)


def test_inconsistent_files_are_clear_errors(tmp_path):
    a = _arrays()
    _write_authors(tmp_path, a)
    with h5py.File(tmp_path / "D1_test.h5", "w") as f:
        f["D1_states"], f["D1_inputs"], f["dt"] = a["xte"][..., :24], a["ute"], 0.03
    with pytest.raises(ValueError, match=r"D1_test\.h5: .*n_x=24"):
        load_dataset(tmp_path)
    with h5py.File(tmp_path / "D1_test.h5", "w") as f:
        f["D1_states"], f["D1_inputs"], f["dt"] = a["xte"], a["ute"], 0.05
    with pytest.raises(ValueError, match="dt=0.03 s but D1_test.h5 has dt=0.05"):
        load_dataset(tmp_path)
    with h5py.File(tmp_path / "D1_test.h5", "w") as f:
        f["D1_states"], f["D1_inputs"] = np.full((NTE, T, 144), np.nan), a["ute"]
    with pytest.raises(ValueError, match=r"D1_test\.h5: Trajectories: all 3"):
        load_dataset(tmp_path)


def test_writers_validate_shapes(tmp_path):
    with pytest.raises(ValueError, match="write_equilibria_file"):
        write_equilibria_file(tmp_path / "x.h5", np.zeros((3, 3)), np.zeros((4, 144)))
    with pytest.raises(ValueError, match="write_trajectories_file"):
        write_trajectories_file(tmp_path / "x.h5", np.zeros((3, 5, 144)), np.zeros((3, 4, 3)), 0.03)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_damaged_data_fail_their_checksum(tmp_path):
    rng = np.random.default_rng(0)
    write_equilibria_file(tmp_path / "D2_dataset.h5", rng.normal(size=(100, 3)), rng.normal(size=(100, 144)))
    _, x, _ = read_equilibria_file(tmp_path / "D2_dataset.h5")
    assert x.shape == (100, 144)
    data = bytearray((tmp_path / "D2_dataset.h5").read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the D2_states array
    (tmp_path / "D2_dataset.h5").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"D2_dataset\.h5: cannot read dataset 'D2_states'"):
        read_equilibria_file(tmp_path / "D2_dataset.h5")


def test_trajectory_labels_follow_the_kept_trajectories(tmp_path):
    a = _arrays(3)
    a["xtr"][1, 5] = np.nan  # excluded on load: its label goes with it
    labels = [{"i": i, "hz": 0.5 * i} for i in range(NTR)]
    write_equilibria_file(tmp_path / "D2_dataset.h5", a["u2"], a["x2"], {"counts": {}})
    write_trajectories_file(tmp_path / "D1_train.h5", a["xtr"], a["utr"], 0.03, {"waveforms": labels})
    write_trajectories_file(tmp_path / "D1_test.h5", a["xte"], a["ute"], 0.03, {"counts": {}})
    ds = load_dataset(tmp_path)
    assert ds.train.excluded == (1,)
    assert ds.metadata["trajectories"] == {"train": [labels[0], labels[2], labels[3]], "test": None}
    for label, x in zip(ds.metadata["trajectories"]["train"], ds.train.x):
        np.testing.assert_array_equal(x, a["xtr"][label["i"]])  # aligned with the kept trajectories
    write_trajectories_file(tmp_path / "D1_test.h5", a["xte"], a["ute"], 0.03, {"waveforms": labels[:2]})
    with pytest.raises(ValueError, match=r"D1_test\.h5: attribute 'waveforms' must be a list of 3 dicts"):
        load_dataset(tmp_path)
