"""A full disk (issue 13, Bad 5): every writer reports one line naming the path, leaves the
old file as it was and no temporary file behind; the CLI exits with 2; HDF5 does not crash.

ENOSPC is simulated where it really surfaces: in a write, or in the fsync of delayed
allocation. A run on a real 256 kB tmpfs (root only, in a private mount namespace) checks the
same for HDF5 and Rerun, whose writes are in C and in Rust.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
import textwrap

import h5py
import pytest

from anchortools import make_predictor, save_predictor
from anchortools.core.files import write_json
from fmu_models.dataset_writers import write_trajectories_file
from fmu_models.files import DiskFullError


def _full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


@pytest.fixture
def fsync_full(monkeypatch):
    monkeypatch.setattr(os, "fsync", _full)


def _check(tmp_path, target, exc, before):
    msg = str(exc.value)
    assert str(target) in msg and "no space left on device" in msg and "\n" not in msg, msg
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # the old file, no temporary file
    return msg


def test_predictor_json_and_hdf5_writers(linear_data, tmp_path, fsync_full):
    equilibria, train = linear_data
    predictor = make_predictor("hybrid").fit(train, equilibria)
    for name in ("m.npz", "r.json", "d.h5"):
        (tmp_path / name).write_text("old")
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(DiskFullError) as exc:
        save_predictor(predictor, tmp_path / "m.npz")
    assert _check(tmp_path, tmp_path / "m.npz", exc, before).startswith("cannot write the predictor")
    with pytest.raises(DiskFullError) as exc:
        write_json(tmp_path / "r.json", {"a": 1})
    _check(tmp_path, tmp_path / "r.json", exc, before)
    with pytest.raises(DiskFullError) as exc:
        write_trajectories_file(tmp_path / "d.h5", train.x, train.u, train.dt)
    _check(tmp_path, tmp_path / "d.h5", exc, before)
    assert all((tmp_path / n).read_text() == "old" for n in ("m.npz", "r.json", "d.h5"))


def test_hdf5_write_error_closes_the_file_without_a_crash(linear_data, tmp_path, monkeypatch):
    _, train = linear_data
    real = h5py.Group.create_dataset
    calls = []

    def create(self, name, *args, **kwargs):  # the second dataset hits the full disk
        calls.append(name)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "Unable to synchronously write data (No space left on device)")
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", create)
    with pytest.raises(DiskFullError, match="cannot write data set file .*d.h5: no space left on device"):
        write_trajectories_file(tmp_path / "d.h5", train.x, train.u, train.dt)
    assert list(tmp_path.iterdir()) == []


def test_the_cli_reports_a_full_disk_in_one_line_with_exit_code_2(tmp_path, capsys, monkeypatch):
    from anchortools.cli import demo, main

    monkeypatch.setitem(demo.PRESETS, "quick", {
        "data": {"n_equilibria": 60, "n_train": 3, "n_test": 2, "n_steps": 20},
        "mlp": {"anchor__hidden_layer_sizes": (4,), "anchor__max_iter": 3, "anchor__batch_size": 16}})
    monkeypatch.setattr(os, "fsync", _full)
    assert main(["demo", "--out", str(tmp_path / "demo")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]  # besides the progress lines
    assert len(err) == 1 and err[0].startswith("anchortools demo: error: cannot write the predictor ") and \
        err[0].endswith("no space left on device (nothing was changed; free some space and run again)"), err
    assert not [p for p in (tmp_path / "demo").iterdir() if p.name.startswith(".")]


_REAL = textwrap.dedent("""
    import sys, numpy as np
    from fmu_models.dataset_writers import write_trajectories_file
    from anchortools.io.recording import record_rollouts
    from anchortools import Trajectories, StateLayout
    out = sys.argv[1]
    x = np.random.default_rng(0).normal(size=(2, 400, 144))
    try:
        write_trajectories_file(out + "/big.h5", x, x[:, :, :3], 0.03)
    except OSError as exc:
        print("h5:", exc)
    layout = StateLayout.cosserat(6, 0.4)
    traj = Trajectories(x[:, :50], x[:, :50, :3], 0.03, layout=layout)
    try:
        record_rollouts(out, traj, {"m": x[:, :50]}, layout=layout)
    except OSError as exc:
        print("rrd:", exc)
""")


@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("unshare"), reason="needs root to mount a small tmpfs")
def test_a_real_full_disk_hdf5_and_rerun(tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = tmp_path / "fill.py"
    script.write_text(_REAL)
    cmd = f"mount -t tmpfs -o size=256k tmpfs {mnt} && {sys.executable} {script} {mnt}; echo rc=$?; ls -a {mnt}"
    proc = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=300, check=False,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})
    if "mount:" in proc.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    out = proc.stdout
    assert "rc=0" in out, (out, proc.stderr[-3000:])  # no segfault (rc 139), no traceback
    assert f"h5: cannot write data set file {mnt}/big.h5: no space left on device" in out, out
    assert "rrd:" in out and "no space left on device" in out, out
    listing = out.split("rc=0", 1)[1].split()
    assert not [n for n in listing if n.endswith(".tmp") or ".tmp-" in n], listing  # no temporary file left
