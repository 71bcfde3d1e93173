"""fmu_models.files.atomic_write: atomic replacement, cleanup, full disk, stale temporary files."""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import pytest

from fmu_models.files import DiskFullError, atomic_write, remove_stale_temps


def test_the_target_is_replaced_only_when_complete(tmp_path):
    target = tmp_path / "a.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]
    with atomic_write(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".a.json.")
        tmp.write_text("new")
    assert target.read_text() == "new" and sorted(tmp_path.iterdir()) == [target]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("where", ["write", "fsync"])
def test_a_full_disk_is_one_line_naming_the_path(tmp_path, monkeypatch, where):
    target = tmp_path / "x.npz"
    target.write_text("old")
    if where == "fsync":  # delayed allocation: the error surfaces when the data reach the disk
        monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    with pytest.raises(DiskFullError) as info:
        with atomic_write(target, what="the predictor") as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"x")
                if where == "write":
                    raise OSError(errno.ENOSPC, "No space left on device")
    msg = str(info.value)
    assert msg.startswith(f"cannot write the predictor {target}: no space left on device") and "\n" not in msg
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, OSError)
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]


def test_a_library_message_of_a_full_disk_is_recognised(tmp_path):
    with pytest.raises(DiskFullError):
        with atomic_write(tmp_path / "d.h5"):
            raise OSError("Unable to synchronously write data (file write failed: errno = 28, error message = "
                          "'No space left on device')")


def test_stale_temporary_files_of_dead_writers_are_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    stale = [tmp_path / f".traj_05.rrd.tmp-{pid}", tmp_path / f".m.npz.{pid}.0123abcd.tmp",
             tmp_path / f".fmu.fmu.{pid}.tmp"]
    live = tmp_path / f".other.npz.{os.getpid()}.0123abcd.tmp"  # a writer still running: kept
    keep = [tmp_path / "data.tmp", tmp_path / ".hidden", tmp_path / "traj_05.rrd", tmp_path / ".new.npz.ab12cd34.tmp"]
    old = [tmp_path / ".m.npz.k3j_9x2a.tmp", tmp_path / "results.json.tmp"]  # earlier writers', a day old
    for f in (*stale, live, *keep, *old):
        f.write_text("x")
    for f in old:
        os.utime(f, (0, 0))
    stale += old
    assert sorted(remove_stale_temps(tmp_path)) == sorted(stale)
    assert sorted(tmp_path.iterdir()) == sorted([live, *keep])
    # and every atomic write cleans its folder first
    stale[0].write_text("x")
    with atomic_write(tmp_path / "y.json") as tmp:
        tmp.write_text("{}")
    assert not stale[0].exists()


def test_a_missing_folder_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="folder .*nope does not exist"):
        with atomic_write(tmp_path / "nope" / "x.json"):
            pass


def test_a_folder_as_the_target_is_one_line_naming_it(tmp_path):
    """issue 26, Poor: os.replace(tmp, folder) named the temporary file."""
    folder = tmp_path / "out"
    folder.mkdir()
    with pytest.raises(IsADirectoryError, match=f"^cannot write data set {folder}: it is a folder; give a file name$"):
        with atomic_write(folder, what="data set") as tmp:
            tmp.write_text("x")
    assert sorted(tmp_path.iterdir()) == [folder] and not any(folder.iterdir())
