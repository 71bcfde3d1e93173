"""``record`` and ``data info`` count trajectories alike, and inputs beyond the generation
bounds are reported, not passed silently (issue 13, Poor)."""

from __future__ import annotations

import numpy as np
import pytest

from anchortools import make_predictor, save_predictor
from anchortools.cli import main
from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN, load_dataset
from fmu_models.dataset_writers import write_equilibria_file, write_trajectories_file


@pytest.fixture
def dataset(tmp_path):
    from anchortools.studies.synthetic import make_synthetic_dataset

    equilibria, train, test = make_synthetic_dataset(n_equilibria=60, n_train=3, n_test=4, n_steps=12, seed=2)
    data = tmp_path / "data"
    data.mkdir()
    bound = float(max(np.abs(equilibria.u).max(), np.abs(train.u).max(), np.abs(test.u).max()))
    preset = {"u_max": bound, "train_inputs": {"u_max": bound}, "test_inputs": {"u_max": bound}}
    attrs = {"layout": test.layout.to_dict(), "parameters": {"preset": preset}}
    x, u = test.x.copy(), test.u.copy()
    x[1, 5:] = np.nan  # file index 1 is excluded: usable trajectories 0, 2, 3
    u[3] *= 100 * bound / np.abs(u[3]).max()  # 100x the bound
    write_equilibria_file(data / FILE_D2, equilibria.u, equilibria.x, attrs)
    write_trajectories_file(data / FILE_TRAIN, train.x, train.u, train.dt, attrs)
    write_trajectories_file(data / FILE_TEST, x, u, test.dt, attrs)
    model = tmp_path / "hybrid.npz"
    save_predictor(make_predictor("hybrid").fit(train, equilibria), model)
    return data, model


def test_inputs_beyond_the_generation_bounds_are_reported(dataset, capsys):
    data, _ = dataset
    warnings = load_dataset(data).input_warnings()
    assert len(warnings) == 1 and warnings[0].startswith("test inputs reach |u| = ") and ", 100x the bound " in warnings[0]
    assert main(["data", "info", str(data)]) == 0
    assert f"WARNING: {warnings[0]}" in capsys.readouterr().out


def test_record_takes_the_file_indices_that_data_info_reports(dataset, tmp_path, capsys):
    data, model = dataset
    assert main(["data", "info", str(data)]) == 0
    assert "excluded 1 (indices [1])" in capsys.readouterr().out
    out = tmp_path / "rrd"
    assert main(["record", "--data", str(data), "--model", str(model), "--out", str(out), "--traj", "2", "3"]) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["traj_02.rrd", "traj_03.rrd"]
    assert "anchortools record: warning: test inputs reach" in captured.err
    assert main(["record", "--data", str(data), "--model", str(model), "--out", str(out), "--traj", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == "anchortools record: error: --traj [1]: excluded from the data set (non-finite values); usable: [0, 2, 3]"
    assert main(["record", "--data", str(data), "--model", str(model), "--out", str(out), "--traj", "4"]) == 2
    assert "--traj [4] out of range: the test file holds 4 trajectories (0..3)" in capsys.readouterr().err


def test_a_version_2_model_file_needs_allow_legacy(dataset, tmp_path, capsys):
    """A digest-less version 2 file is refused in one line; --allow-legacy reads it."""
    import json

    data, model = dataset
    with np.load(model, allow_pickle=False) as f:
        contents = {k: f[k] for k in f.files}
    header = json.loads(contents.pop("__header__").tobytes())
    del header["sha256"], header["model"]
    header["format_version"] = 2
    header["anchor"], header["residual"] = header["params"].pop("anchor"), header["params"].pop("residual")
    old = tmp_path / "old.npz"
    np.savez(old, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **contents)
    out = tmp_path / "rrd"
    assert main(["record", "--data", str(data), "--model", str(old), "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "error" in line]
    assert len(err) == 1 and "--allow-legacy" in err[0]  # one error line (beside the data set's input warning)
    assert main(["record", "--data", str(data), "--model", str(old), "--out", str(out), "--allow-legacy"]) == 0
