"""The one way anchortools writes a file: :func:`atomic_write`.

A file is written to a temporary sibling (``.<name>.<pid>.<random>.tmp``, same folder, so the
rename cannot cross file systems), flushed to disk with ``fsync``, then renamed over the
target with :func:`os.replace`: a reader sees the old file or the complete new one, never a
partial one, and a crash or a kill leaves at most the temporary sibling. On any error the
temporary file is removed; a full disk (``ENOSPC``, ``EDQUOT``) becomes a :class:`DiskFullError`
whose message is one line naming the target. Temporary files of processes that no longer run
are removed by :func:`remove_stale_temps` (the writers call it on the target's folder).

Both packages use it (``fmu_models`` is the lowest layer): the predictor ``.npz`` files, JSON
results, Rerun ``.rrd`` recordings, the HDF5 data-set files and the FMU archives.
"""

from __future__ import annotations

import errno
import os
import re
import secrets
import time
from contextlib import contextmanager
from pathlib import Path

__all__ = ["DiskFullError", "atomic_write", "remove_stale_temps"]

#: errno values of a full disk or an exhausted quota.
_FULL = frozenset(e for e in (errno.ENOSPC, getattr(errno, "EDQUOT", None)) if e is not None)

#: Temporary names of :func:`atomic_write` (``.<name>.<pid>.<token>.tmp``) and of the writers
#: before it (``.<name>.tmp-<pid>``, ``.<name>.<pid>.tmp``): group 1 is the writer's pid.
_TEMP = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$|^\..+\.tmp-(\d+)$|^\..+\.(\d+)\.tmp$")

#: Temporary names of writers that named no process (``mkstemp``'s ``.<name>.<random>.tmp``,
#: ``<name>.json.tmp``): removed once older than :data:`STALE_AGE` seconds.
_LEGACY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$|^[^.].*\.json\.tmp$")
STALE_AGE = 24 * 3600

#: The process's umask, read once (reading it means setting it): new files get the permissions
#: of any new file.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


class DiskFullError(OSError):
    """A file could not be written because its file system is full (or the quota is exhausted);
    nothing was replaced and no temporary file is left behind. ``str()`` is the one-line message."""

    def __str__(self) -> str:
        return self.strerror or super().__str__()


def _is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or an exception it was raised from) reports a full disk.

    HDF5 and other C libraries do not always set ``errno``; their message then says
    "No space left on device" or "Disk quota exceeded".

    Parameters
    ----------
    exc : BaseException

    Returns
    -------
    bool
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in _FULL:
            return True
        text = str(exc)
        if "No space left on device" in text or "Disk quota exceeded" in text:
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):  # another user's process, or not a pid at all
        return pid < 2**22
    return True


def remove_stale_temps(folder) -> list[Path]:
    """Remove the temporary files of writers that no longer run from ``folder``.

    A temporary file names its writer's process id; one whose process is alive (a concurrent
    writer) is kept. Temporary files of the earlier writers, which named no process, are
    removed once they are older than :data:`STALE_AGE`.

    Parameters
    ----------
    folder : str or Path
        The folder (nothing happens if it does not exist).

    Returns
    -------
    list of Path
        The files removed.
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError, PermissionError):
        return removed
    now = time.time()
    for entry in entries:
        m = _TEMP.match(entry.name)
        if m:
            if _pid_alive(int(next(g for g in m.groups() if g is not None))):
                continue
        elif _LEGACY.match(entry.name):
            try:
                if now - entry.stat().st_mtime < STALE_AGE:
                    continue
            except OSError:
                continue
        else:
            continue
        try:
            entry.unlink()
            removed.append(entry)
        except (FileNotFoundError, IsADirectoryError, PermissionError):
            pass
    return removed


def _fsync_path(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path, *, what: str = "file"):
    """Write ``path`` atomically: the body writes the yielded temporary path (by name, as
    h5py, Rerun and ``zipfile`` do, or with ``open(tmp, "wb")``); on success it is fsynced and
    renamed over ``path``, on an error it is removed.

    Parameters
    ----------
    path : str or Path
        Target file; its folder must exist.
    what : str, default="file"
        What is written, for the messages ("predictor", "data set", ...).

    Yields
    ------
    Path
        The temporary sibling to write.

    Raises
    ------
    DiskFullError
        If the file system is full: ``"cannot write <what> <path>: no space left on device"``.
    FileNotFoundError
        If the folder of ``path`` does not exist.
    IsADirectoryError
        If ``path`` is a folder (checked before anything is written).

    Examples
    --------
    >>> with atomic_write(out / "x.json") as tmp:        # doctest: +SKIP
    ...     tmp.write_text(text)
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write {what} {path}: folder {path.parent} does not exist")
    if path.is_dir():  # os.replace would fail naming the temporary file
        raise IsADirectoryError(f"cannot write {what} {path}: it is a folder; give a file name")
    remove_stale_temps(path.parent)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666 & ~_UMASK)
        os.close(fd)
        yield tmp
        if not tmp.is_file():
            raise OSError(f"cannot write {what} {path}: the writer produced no file")
        _fsync_path(tmp)
        os.replace(tmp, path)
        try:
            _fsync_path(path.parent, directory=True)
        except OSError:  # some file systems cannot fsync a folder; the rename itself is done
            pass
    except BaseException as exc:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        except OSError:  # pragma: no cover - a vanished or read-only folder: report the first error
            pass
        if isinstance(exc, Exception) and _is_disk_full(exc) and not isinstance(exc, DiskFullError):
            raise DiskFullError(errno.ENOSPC, f"cannot write {what} {path}: no space left on device "
                                              f"(nothing was changed; free some space and run again)") from None
        raise
