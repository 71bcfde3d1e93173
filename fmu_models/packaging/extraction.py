"""Extracted FMU folders that do not outlive their process.

Every FMU this package instantiates is extracted into a folder of one per-process parent,
``<tempdir>/anchortools-fmu-<pid>-<start>/`` (``start``: the process's start time in clock ticks
since boot, so that a reused pid is not taken for the owner; empty where unknown). A folder is
removed

* by the owner when it is done with it (:meth:`FMUInstance.close`, :func:`extracted`), on
  success and on error;
* at the owner's exit, with the whole parent (``atexit`` and, for ``multiprocessing`` workers,
  which leave through ``os._exit``, :class:`multiprocessing.util.Finalize`); live instances are
  closed first;
* after the owner was killed (SIGKILL, or SIGTERM without a handler: no code of a killed process
  runs), by the next extraction of any process: :func:`extract_fmu` first removes every parent
  whose process no longer runs (:func:`remove_stale_folders`). Until then a killed process's
  folder stays.
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing.util
import os
import re
import shutil
import tempfile
import threading
import weakref
from pathlib import Path

from ..files import _pid_alive

__all__ = ["PREFIX", "process_folder", "extract_fmu", "extracted", "remove_process_folder", "remove_stale_folders",
           "register_for_exit"]

PREFIX = "anchortools-fmu-"
_NAME = re.compile(rf"^{re.escape(PREFIX)}(\d+)-(\d*)$")

_lock = threading.Lock()
_parent: tuple[int, Path] | None = None
_live: "weakref.WeakSet" = weakref.WeakSet()


def _start_ticks(pid: int) -> str:
    """The start time of process ``pid`` (field 22 of /proc/<pid>/stat), or "" if unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2:].split()[19]
    except (OSError, ValueError, IndexError):
        return ""


def _owner_alive(pid: int, start: str) -> bool:
    if pid == os.getpid():
        return True
    if not _pid_alive(pid):
        return False
    now = _start_ticks(pid)
    return not (start and now and now != start)  # the pid now names another process


def remove_stale_folders(root=None) -> list[Path]:
    """Remove the parent folders of processes that no longer run.

    Parameters
    ----------
    root : path, optional
        Where to look (default :func:`tempfile.gettempdir`).

    Returns
    -------
    list of Path
        The folders removed.
    """
    root = Path(root or tempfile.gettempdir())
    removed = []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    for entry in entries:
        m = _NAME.match(entry.name)
        if m is None or _owner_alive(int(m.group(1)), m.group(2)):
            continue
        shutil.rmtree(entry, ignore_errors=True)
        if not entry.exists():
            removed.append(entry)
    return removed


def _at_exit(pid: int, folder: Path) -> None:
    if os.getpid() != pid:  # a forked child inherited the handler: not its folder
        return
    for obj in list(_live):
        with contextlib.suppress(Exception):
            obj.close()
    shutil.rmtree(folder, ignore_errors=True)


def remove_process_folder() -> None:
    """Remove this process's folder now, without closing its instances (for a process about to
    end abruptly, e.g. a worker whose parent was killed: an instance may be inside a call in
    another thread, and a mapped library's file can be unlinked on POSIX)."""
    with _lock:
        own = _parent is not None and _parent[0] == os.getpid()
    if own:
        shutil.rmtree(_parent[1], ignore_errors=True)


def process_folder() -> Path:
    """This process's parent folder (created, and stale ones removed, on the first call; a forked
    child gets its own)."""
    global _parent
    pid = os.getpid()
    with _lock:
        if _parent is None or _parent[0] != pid:
            folder = Path(tempfile.gettempdir()) / f"{PREFIX}{pid}-{_start_ticks(pid)}"
            folder.mkdir(exist_ok=True)
            atexit.register(_at_exit, pid, folder)
            multiprocessing.util.Finalize(None, _at_exit, args=(pid, folder), exitpriority=10)
            _parent = (pid, folder)
        return _parent[1]


def register_for_exit(obj) -> None:
    """Close ``obj`` when the process exits.

    Parameters
    ----------
    obj : object
        Anything with ``close()``; held weakly.
    """
    _live.add(obj)


def extract_fmu(fmu) -> Path:
    """Extract ``fmu`` into a new folder of :func:`process_folder`; nothing is left on error.

    Parameters
    ----------
    fmu : str or Path

    Returns
    -------
    Path
        The folder; remove it with :func:`shutil.rmtree` when done.

    Raises
    ------
    ValueError
        One line naming the FMU if it cannot be extracted (a damaged archive, a full disk).
    """
    fmu = Path(fmu)
    remove_stale_folders()
    folder = Path(tempfile.mkdtemp(prefix=re.sub(r"[^\w.-]", "_", fmu.stem)[:40] + "-", dir=process_folder()))
    try:
        from fmpy import extract

        extract(str(fmu), unzipdir=str(folder))
    except Exception as exc:  # noqa: BLE001 - FMPy raises bare Exceptions for illegal entries
        shutil.rmtree(folder, ignore_errors=True)
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{fmu.name}: could not be extracted ({msg})") from None
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return folder


@contextlib.contextmanager
def extracted(fmu):
    """``with extracted(fmu) as folder:`` -- :func:`extract_fmu`, removed at the end of the block.

    Parameters
    ----------
    fmu : path
        The FMU file.
    """
    folder = extract_fmu(fmu)
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)
