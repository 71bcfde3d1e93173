"""The one job skeleton of the data-set writers: generation, ``learn`` and CSV import.

A job (:class:`DataJob`) turns a list of :class:`Task` s into data-set files in a directory
``DIR``; :func:`run_job` runs it::

    report = run_job(DataJob(out, config, versions, tasks, task_fn, assemble, files, factory))

Lock
    :class:`DirectoryLock` (``DIR/.generate.lock``): one job per directory at a time.
Completion
    Every file a job writes carries the attribute ``job``, the hash of its configuration
    (:attr:`PartStore.config_hash`). A job whose files all exist with its hash is complete: it
    is not run again, and its counts are read back from the files. Files of older versions,
    without ``job``, are recognised by their ``generation`` attribute. Files of another
    configuration are refused (one line naming the differences where they are known).
Resumption
    Each finished task is one ``.npz`` part of a :class:`PartStore` (``DIR/<parts>``, written
    atomically next to a manifest of the configuration); a rerun computes only the missing
    tasks, a rerun with another configuration is refused (or, for ``restart=True``, starts
    afresh). The files are assembled from the parts once every task is done, then the parts
    are removed: a kill at any point loses no finished task.
Tasks
    :func:`run_tasks` runs ``task_fn(plant, task)`` in this process (``workers=1``), in a pool
    of ``workers`` spawned processes, or through any :class:`concurrent.futures.Executor`
    (e.g. ``dask.distributed``'s). Results come back to this thread in completion order; the
    data never depend on the number of workers or the order.
Plants
    A :class:`PlantScope` holds the plants of one job: each worker process (or thread of this
    process) builds a plant once per job, reuses it for every task of the job and closes it at
    the job's end: in this process when the scope closes, in the workers of the job's own pool
    when the pool shuts down (an exit finaliser), in ``dask.distributed`` workers through
    ``Client.run``; with any other executor a worker closes the plants of a finished job when
    a task of the next job reaches it, or at its exit. Workers build their plants with this
    process's compile cache (``ANCHORTOOLS_CACHE``, :mod:`fmu_models.compile_cache`) unless
    they set their own.
Time limits
    :class:`TimeLimits`: a per-call limit (a watchdog reads the calls in progress, e.g. FMI
    calls, :func:`fmu_models.packaging.guard.calls_in_progress`) and a total one. A call that
    cannot be interrupted (a hung C function) is left behind: in this process its thread is
    abandoned, a worker process of the job's pool kills itself. The job stops with the
    limit's one-line error; finished tasks are kept, so a rerun resumes.
Assembly
    ``assemble(parts, attrs)`` writes the job's files (with
    :func:`~anchortools.data.dataset_files.write_equilibria` /
    :func:`~anchortools.data.dataset_files.write_trajectories`, adding ``attrs`` -- the
    ``job`` hash and the versions) and returns their :class:`~anchortools.data.dataset_files.Counts`.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import hashlib
import json
import multiprocessing
import multiprocessing.util
import os
import queue
import shutil
import signal
import sys
import threading
import time
import uuid
import warnings
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm.auto import tqdm

from fmu_models import compile_cache
from fmu_models.files import atomic_write, remove_stale_temps
from fmu_models.packaging.extraction import remove_process_folder

from anchortools.core.files import stable_repr
from anchortools.data.dataset_files import read_job_attrs

__all__ = [
    "Task",
    "Parts",
    "PartStore",
    "DirectoryLock",
    "PlantScope",
    "TimeLimits",
    "JobTimeoutError",
    "DataJob",
    "JobReport",
    "run_tasks",
    "run_job",
    "call_with_limits",
    "factory_key",
    "config_hash",
    "differences",
]

_LOCK = ".generate.lock"


# ---------------------------------------------------------------------------- tasks and their parts
@dataclass(frozen=True, eq=False)
class Task:
    """One unit of work of a job, stored as one part.

    Parameters
    ----------
    kind : str
        E.g. ``"d2"`` (a chunk of equilibria), ``"train"`` / ``"test"`` (one trajectory),
        ``"csv"`` (one file read).
    index : int
        Index of the task among those of its kind.
    u : array
        The task's inputs, e.g. (n, n_u) constant commands or (T, n_u) commands (the plant's
        units); stored with the part and checked on resumption (empty where there are none).
    """

    kind: str
    index: int
    u: np.ndarray

    @property
    def part_name(self) -> str:
        """The file name of this task's part in a :class:`PartStore`."""
        return f"{self.kind}_{self.index:05d}.npz"


class Parts:
    """The finished parts of a job, for its assembly.

    Parameters
    ----------
    tasks : sequence of Task
    done : dict
        Part name -> the part's arrays (:meth:`PartStore.finished`, :meth:`PartStore.write`).
    """

    def __init__(self, tasks, done: dict):
        self._tasks, self._done = list(tasks), done

    def tasks(self, kind: str) -> list[Task]:
        """The tasks of ``kind``, in task order.

        Parameters
        ----------
        kind : str
            The tasks' kind (e.g. ``"d2"``).

        Returns
        -------
        list of Task
        """
        return [t for t in self._tasks if t.kind == kind]

    def arrays(self, kind: str) -> list[dict]:
        """The parts of the tasks of ``kind``, in task order.

        Parameters
        ----------
        kind : str
            The tasks' kind (e.g. ``"d2"``).

        Returns
        -------
        list of dict
        """
        return [self._done[t.part_name] for t in self.tasks(kind)]

    def concat(self, kind: str, key: str) -> np.ndarray:
        """Array ``key`` of every part of ``kind`` concatenated along axis 0 (chunks of samples).

        Parameters
        ----------
        kind : str
            The tasks' kind (e.g. ``"d2"``).
        key : str
            The array's name in the parts.

        Returns
        -------
        array (sum of the parts' lengths, ...)
        """
        return np.concatenate([p[key] for p in self.arrays(kind)])

    def stack(self, kind: str, key: str) -> np.ndarray:
        """Array ``key`` of every part of ``kind`` stacked on a new axis 0 (one per task).

        Parameters
        ----------
        kind : str
            The tasks' kind (e.g. ``"d2"``).
        key : str
            The array's name in the parts.

        Returns
        -------
        array (n_tasks, ...)
        """
        return np.stack([p[key] for p in self.arrays(kind)])


def config_hash(config: dict) -> str:
    """The first 16 hex digits of the SHA-256 of ``config`` as sorted-key JSON.

    Parameters
    ----------
    config : dict
        JSON-able configuration of a job.

    Returns
    -------
    str
    """
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def differences(a, b, prefix: str = "") -> list[str]:
    """``"key.sub: stored A, requested B"`` for every leaf where the nested dicts differ.

    Parameters
    ----------
    a, b : dict or leaf
        Stored and requested configuration.
    prefix : str, default=""
        Key path of ``a`` and ``b``.

    Returns
    -------
    list of str
    """
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                out.append(f"{key}: stored {a.get(k, '<absent>')!r}, requested {b.get(k, '<absent>')!r}")
            else:
                out.extend(differences(a[k], b[k], key))
        return out
    return [] if a == b else [f"{prefix}: stored {a!r}, requested {b!r}"]


class PartStore:
    """The finished tasks of one resumable job, one ``.npz`` part per :class:`Task`.

    The folder holds ``manifest.json`` (the configuration, its hash and the software versions)
    and the parts (:attr:`Task.part_name`), each written atomically and holding the task's
    result arrays plus its inputs ``u`` and ``config_hash``. Use it under a
    :class:`DirectoryLock` of the data-set directory.

    Parameters
    ----------
    folder : Path
        The parts folder (e.g. ``DIR/.parts``; created by :meth:`open`).
    config : dict
        JSON-able configuration of the job.
    versions : dict
        Software versions, stored in the manifest; resuming under other versions warns.
    restart : bool, default=False
        On a manifest of another configuration, remove the folder and start afresh instead of
        refusing.

    Attributes
    ----------
    config_hash : str
        :func:`config_hash` of ``config``.
    """

    def __init__(self, folder: Path, config: dict, versions: dict, restart: bool = False):
        self.folder = Path(folder)
        self.config = config
        self.versions = versions
        self.restart = bool(restart)
        self.config_hash = config_hash(config)

    def open(self) -> None:
        """Create the folder, write its manifest or check it against ``config``, and remove the
        temporary files of dead writers.

        Raises
        ------
        ValueError
            The folder holds parts of another configuration (and not ``restart``), or an
            unreadable manifest.
        """
        manifest = self.folder / "manifest.json"
        if manifest.exists():
            try:
                stored = json.loads(manifest.read_text())
            except (OSError, ValueError) as exc:
                raise ValueError(f"{manifest}: unreadable job manifest ({exc}); delete {self.folder} "
                                 f"to start afresh") from None
            if stored.get("hash") != self.config_hash and self.restart:
                self.remove()
            elif stored.get("hash") != self.config_hash:
                diffs = differences(stored.get("config", {}), self.config)
                raise ValueError(
                    f"{self.folder.parent} holds an unfinished generation with different parameters; refusing "
                    f"to mix data. Differences: {'; '.join(diffs[:8]) or 'configuration hash'}. Rerun with the "
                    f"stored parameters to resume, or use another directory (or delete {self.folder})."
                )
            elif stored.get("versions") != self.versions:
                warnings.warn(f"{self.folder.parent}: resuming a job started with software versions "
                              f"{stored.get('versions')}; now {self.versions}", stacklevel=3)
        self.folder.mkdir(exist_ok=True)
        if not manifest.exists():
            with atomic_write(manifest, what="job manifest") as tmp:
                tmp.write_text(json.dumps({"hash": self.config_hash, "config": self.config, "versions": self.versions},
                                          indent=1, sort_keys=True))
        for stale in self.folder.glob(".*.tmp-*"):
            stale.unlink()
        remove_stale_temps(self.folder)

    def finished(self, tasks) -> dict[str, dict]:
        """The stored parts of ``tasks``; an unreadable part is skipped with a warning (it is
        recomputed).

        Parameters
        ----------
        tasks : sequence of Task

        Returns
        -------
        dict
            Part name -> the part's arrays, for every task with a valid part.

        Raises
        ------
        ValueError
            A part of another configuration, or computed for other inputs than its task's.
        """
        done = {}
        for task in tasks:
            path = self.folder / task.part_name
            if path.exists():
                data = self._read(path, task)
                if data is not None:
                    done[task.part_name] = data
        return done

    def _read(self, path: Path, task: Task) -> dict | None:
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile/OSError/ValueError: corrupt part, recompute it
            # numpy's own text for an object array invites allow_pickle=True, which is never done here
            why = ("it declares object (pickled) arrays, which are never loaded" if "pickle" in str(exc)
                   else f"{type(exc).__name__}: {exc}")
            warnings.warn(f"{path}: unreadable part ({why}); recomputing it", stacklevel=4)
            return None
        if str(data.get("config_hash", "")) != self.config_hash:
            raise ValueError(f"{path}: part belongs to another generation (hash {data.get('config_hash')}, "
                             f"expected {self.config_hash}); delete {path.parent} to start afresh")
        if not np.array_equal(data.get("u"), task.u):
            raise ValueError(
                f"{path}: part was computed for other inputs than this run draws for {task.kind} {task.index} "
                f"(the input sampler changed?); delete {path.parent} to start afresh"
            )
        return data

    def write(self, task: Task, result: dict) -> dict:
        """Store ``result`` as the part of ``task`` (atomically).

        Parameters
        ----------
        task : Task
        result : dict
            Name -> numpy array (no object arrays).

        Returns
        -------
        dict
            The stored arrays: ``result`` plus ``u`` (the task's inputs) and ``config_hash``.
        """
        arrays = dict(result)
        arrays["u"] = task.u
        arrays["config_hash"] = np.array(self.config_hash)
        with atomic_write(self.folder / task.part_name, what="job part") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        return arrays

    def remove(self) -> None:
        """Delete the folder and every part in it."""
        shutil.rmtree(self.folder, ignore_errors=True)


class DirectoryLock:
    """Context manager holding the exclusive lock file ``DIR/.generate.lock``: a second job in
    the same directory is refused instead of mixing its files with the first's.

    Parameters
    ----------
    directory : Path
        The data-set directory (must exist).

    Raises
    ------
    RuntimeError
        On entry, if another process holds the lock.
    """

    def __init__(self, directory: Path):
        self.path = Path(directory) / _LOCK
        self.fh = None

    def __enter__(self):
        self.fh = open(self.path, "a")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            self.fh.close()
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                raise RuntimeError(f"{self.path.parent}: another generation is running in this directory") from None
            raise
        return self

    def __exit__(self, *exc):
        try:
            self.path.unlink()
        except OSError:
            pass
        self.fh.close()


# ---------------------------------------------------------------------------- plants of one job
def factory_key(factory) -> dict:
    """A JSON-able description of a plant factory; factories with equal descriptions share plants.

    Parameters
    ----------
    factory : callable
        A zero-argument plant factory: an object with ``to_dict()`` (e.g.
        :class:`~anchortools.data.generation.PlantSpec`), a :func:`functools.partial`, a class
        or function.

    Returns
    -------
    dict
    """
    if callable(getattr(factory, "to_dict", None)) and hasattr(factory, "target"):
        return {"spec": factory.to_dict()}
    if isinstance(factory, functools.partial):
        return {
            "partial": factory_key(factory.func),
            "args": [stable_repr(a) for a in factory.args],
            "kwargs": {k: stable_repr(v) for k, v in sorted(factory.keywords.items())},
        }
    if hasattr(factory, "__qualname__") and hasattr(factory, "__module__"):
        return {"callable": f"{factory.__module__}:{factory.__qualname__}"}
    return {"repr": stable_repr(factory)}


_plants_lock = threading.Lock()
#: This process's idle plants: job id -> factory key -> list of plants.
_idle: dict[str, dict[str, list]] = {}
#: Jobs of this process's scopes that ended (a plant handed back later is closed, not kept).
_ended: set[str] = set()
#: Jobs whose scope is open in this process (their idle plants are not evicted by other jobs).
_owned: set[str] = set()


def _close(plant) -> None:
    close = getattr(plant, "close", None)
    if callable(close):
        try:
            close()
        except Exception:  # noqa: BLE001 - closing must not hide the job's own outcome
            pass


def _acquire(job_id: str, factory):
    key = json.dumps(factory_key(factory), sort_keys=True)
    stale = []
    with _plants_lock:
        for other in [j for j in _idle if j != job_id and j not in _owned]:
            # a worker serving a new job: the plants of the jobs before it are done with
            stale.extend(p for plants in _idle.pop(other).values() for p in plants)
        free = _idle.setdefault(job_id, {}).setdefault(key, [])
        plant = free.pop() if free else None
    for p in stale:
        _close(p)
    return factory() if plant is None else plant


def _hand_back(job_id: str, factory, plant) -> None:
    key = json.dumps(factory_key(factory), sort_keys=True)
    with _plants_lock:
        if job_id not in _ended:
            _idle.setdefault(job_id, {}).setdefault(key, []).append(plant)
            return
    _close(plant)


def release_plants(job_id: str) -> int:
    """Close this process's idle plants of job ``job_id`` (those in use are closed when handed back).

    Parameters
    ----------
    job_id : str
        :attr:`PlantScope.id`.

    Returns
    -------
    int
        The number of plants closed.
    """
    with _plants_lock:
        _ended.add(job_id)
        plants = [p for ps in _idle.pop(job_id, {}).values() for p in ps]
    for p in plants:
        _close(p)
    return len(plants)


def _release_all() -> None:
    for job_id in list(_idle):
        release_plants(job_id)


class PlantScope:
    """The plants of one job (module docstring): built once per worker process or thread of
    this process, closed at the job's end.

    ``with PlantScope() as plants:`` -- :meth:`plant` gives this process's plant (e.g. to
    describe it before the job runs; it then runs this process's tasks), :func:`run_tasks`
    builds the workers' plants, and leaving the block closes them all.

    Attributes
    ----------
    id : str
        A new random id per scope (the key of the plants in every process).
    """

    def __init__(self):
        self.id = uuid.uuid4().hex
        self._executors: list = []
        with _plants_lock:
            _owned.add(self.id)

    def plant(self, factory):
        """This process's plant of ``factory`` in this job, built on the first call.

        Parameters
        ----------
        factory : callable
            Picklable zero-argument plant factory.

        Returns
        -------
        fmu_models.base.Plant
            Use it only while no task of the job runs in this process.
        """
        plant = _acquire(self.id, factory)
        _hand_back(self.id, factory, plant)
        return plant

    def used_by(self, executor) -> None:
        """Note that ``executor`` (not the job's own pool) runs tasks of this job, so that
        :meth:`close` reaches its workers where it can (``dask.distributed``).

        Parameters
        ----------
        executor : concurrent.futures.Executor or None
        """
        if executor is not None and executor not in self._executors:
            self._executors.append(executor)

    def close(self) -> None:
        """Close the job's plants in this process and, through ``Client.run``, in the workers of
        a ``dask.distributed`` executor it ran on. Idempotent."""
        release_plants(self.id)
        with _plants_lock:
            _owned.discard(self.id)
        for executor in self._executors:
            client = getattr(executor, "_client", None)  # dask.distributed's ClientExecutor
            if callable(getattr(client, "run", None)):
                try:
                    client.run(release_plants, self.id)
                except Exception:  # noqa: BLE001 - a worker that went away has nothing to close
                    pass
        self._executors.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass(frozen=True)
class _Work:
    """What a worker needs to run a task of a job (pickled with every task)."""

    job_id: str
    task_fn: Callable
    factory: Callable | None
    cache_root: str


def _execute(work: _Work, task):
    """Run one task with this process's plant of the job (module level: runs in workers)."""
    os.environ.setdefault("ANCHORTOOLS_CACHE", work.cache_root)  # the parent's compile cache
    if work.factory is None:
        return work.task_fn(None, task)
    plant = _acquire(work.job_id, work.factory)
    try:
        return work.task_fn(plant, task)
    finally:
        _hand_back(work.job_id, work.factory, plant)


# ---------------------------------------------------------------------------- time limits
class JobTimeoutError(RuntimeError):
    """A job that did not finish within its total time limit (one line)."""


@dataclass(frozen=True)
class TimeLimits:
    """Time limits of a job's tasks (module docstring).

    Parameters
    ----------
    step : float, optional
        Longest a single call reported by ``probe`` may run (s).
    total : float, optional
        Longest the whole job may run (s), from :func:`run_tasks` (or :func:`call_with_limits`).
    probe : callable, optional
        Module-level ``probe() -> [(name, call, seconds running), ...]``: the calls in progress
        in the calling process, e.g. :func:`fmu_models.packaging.guard.calls_in_progress`.
    error : callable, optional
        ``error(name, call, elapsed, limit, what) -> Exception`` for a call over ``step``
        (default :class:`RuntimeError` with one line), e.g.
        :class:`fmu_models.packaging.guard.FMUTimeoutError`.
    cleanup : callable, optional
        Called in this process after a worker was killed (e.g.
        :func:`fmu_models.packaging.extraction.remove_stale_folders`).
    what : str, default="job"
        What the total limit bounds, for its message.
    given_total : float, optional
        The total limit as the user gave it, for the message, when ``total`` is what is left of
        it (default ``total``).
    """

    step: float | None = None
    total: float | None = None
    probe: Callable | None = None
    error: Callable | None = None
    cleanup: Callable | None = None
    what: str = "job"
    given_total: float | None = None

    def total_error(self, done: int, n: int) -> JobTimeoutError:
        """The error of the exceeded total limit.

        Parameters
        ----------
        done, n : int
            Tasks finished (and kept) and tasks this run had to compute (a resumed job's
            reused tasks are not among them).

        Returns
        -------
        JobTimeoutError
        """
        limit = self.given_total if self.given_total is not None else self.total
        return JobTimeoutError(f"the {self.what} did not finish within the time limit of {limit:g} s "
                               f"({done} of the {n} tasks of this run done and kept: rerun to resume)")

    def exceeded(self, deadline: float | None, done: int, n: int, where: str) -> Exception | None:
        """The error for the first limit exceeded now, or None.

        Parameters
        ----------
        deadline : float or None
            ``time.monotonic()`` at which the total limit ends.
        done, n : int
            Tasks finished and in the job (for the message).
        where : str
            What is done about a hung call (``"the worker process was killed"``).

        Returns
        -------
        Exception or None
        """
        if self.step is not None and self.probe is not None:
            for name, call, elapsed in self.probe():
                if elapsed > self.step:
                    make = self.error or _call_timeout
                    return make(name, call, elapsed, self.step, where)
        if deadline is not None and time.monotonic() > deadline:
            return self.total_error(done, n)
        return None


def _call_timeout(name, call, elapsed, limit, what):
    return RuntimeError(f"{name}: {call} did not return within {limit:.3g} s (running for {elapsed:.3g} s): {what}")


def _poll(limits: TimeLimits) -> float:
    return min(0.05, limits.step / 10) if limits.step else 0.05


def call_with_limits(fn, limits: TimeLimits | None, *, what: str = "the call was abandoned"):
    """``fn()`` under ``limits``: run in a daemon thread and abandoned there when a limit is
    exceeded (the thread of a hung C call cannot be stopped).

    Parameters
    ----------
    fn : callable
        Zero-argument function.
    limits : TimeLimits or None
        None calls ``fn()`` here.
    what : str
        What is done about a hung call, for the message.

    Returns
    -------
    object
        ``fn()``.

    Raises
    ------
    Exception
        ``fn``'s own exception, or the limit's error.
    """
    if limits is None:
        return fn()
    box: queue.Queue = queue.Queue()

    def run():
        try:
            box.put((True, fn()))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            box.put((False, exc))

    threading.Thread(target=run, name="anchortools-limited-call", daemon=True).start()
    deadline = time.monotonic() + limits.total if limits.total is not None else None
    while True:
        try:
            ok, value = box.get(timeout=_poll(limits))
        except queue.Empty:
            error = limits.exceeded(deadline, 0, 1, what)
            if error is not None:
                raise error from None
            continue
        if ok:
            return value
        raise value


# ---------------------------------------------------------------------------- running tasks
#: What a worker's watchdog reports when the job's total time is up.
_TOTAL_EXCEEDED = "total time limit exceeded"


def _exit_with_parent(parent_pid: int, period: float = 1.0) -> None:
    """End this worker within ``period`` seconds of its parent's death (a killed run must not
    leave idle workers behind)."""

    def watch():
        while True:
            if os.getppid() != parent_pid:
                try:
                    remove_process_folder()  # os._exit runs no finalizer: the extracted FMUs go now
                finally:
                    os._exit(1)
            time.sleep(period)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _worker_init(parent_pid: int, reports, limits: TimeLimits | None, deadline_s: float | None) -> None:
    """Initializer of the job's own pool: end with the parent, close the job's plants at exit,
    and, with limits, kill this process when a call hangs or the job's time is up (after
    putting the one-line error on ``reports``)."""
    _exit_with_parent(parent_pid)
    multiprocessing.util.Finalize(None, _release_all, exitpriority=20)  # before the FMU folders go
    if limits is None:
        return
    deadline = time.monotonic() + deadline_s if deadline_s is not None else None

    def watchdog():
        while True:
            time.sleep(_poll(limits))
            error = limits.exceeded(deadline, 0, 0, "the worker process was killed")
            if error is not None:  # the parent knows how many tasks are done: it words the total's error
                reports.put(_TOTAL_EXCEEDED if isinstance(error, JobTimeoutError) else error)
                time.sleep(0.05)  # the queue's feeder thread sends it
                os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watchdog, name="anchortools-watchdog", daemon=True).start()


def run_tasks(tasks, task_fn, factory, *, handle, plants: PlantScope | None = None,
              executor: Executor | None = None, workers: int = 1, limits: TimeLimits | None = None) -> None:
    """Run ``task_fn(plant, task)`` for every task, calling ``handle(task, result)`` in this
    thread as each one finishes (in completion order).

    Parameters
    ----------
    tasks : sequence of Task
        The tasks to run (anything with ``kind`` and ``index`` that pickles).
    task_fn : callable
        Picklable module-level function ``task_fn(plant, task) -> result``; ``plant`` is the
        worker's plant of ``factory`` in this job (None without a factory).
    factory : callable or None
        Picklable zero-argument plant factory.
    handle : callable
        ``handle(task, result)``, called in this thread (e.g. :meth:`PartStore.write`).
    plants : PlantScope, optional
        The job's plants; default a scope of this call.
    executor : concurrent.futures.Executor, optional
        Where to run the tasks (e.g. a ``dask.distributed`` ``Client.get_executor()``); it is
        not shut down, and ``limits`` do not apply to it. Default: a process pool of
        ``workers`` processes (``spawn`` start method, each worker ending with this process),
        or this process if ``workers <= 1``.
    workers : int, default=1
        Worker processes of the default pool; ignored when ``executor`` is given.
    limits : TimeLimits, optional
        Per-call and total limits (module docstring).

    Raises
    ------
    RuntimeError
        A task failed in a worker (naming the task); pending tasks are cancelled. In this
        process the task's exception propagates unchanged.
    Exception
        The error of an exceeded limit (``limits.error`` or :class:`JobTimeoutError`).
    """
    if plants is None:
        with PlantScope() as scope:
            return run_tasks(tasks, task_fn, factory, handle=handle, plants=scope, executor=executor,
                             workers=workers, limits=limits)
    tasks = list(tasks)
    if not tasks:
        return
    work = _Work(plants.id, task_fn, factory, str(compile_cache.cache_root()))
    if executor is None and workers <= 1:
        _run_here(work, tasks, handle, limits)
        return
    own = executor is None
    reports = None
    if own:
        ctx = multiprocessing.get_context("spawn")
        reports = ctx.Queue()
        executor = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                       initargs=(os.getpid(), reports, limits, limits.total if limits else None))
    else:
        plants.used_by(executor)
    futures = {}
    done = 0
    try:
        for task in tasks:
            futures[executor.submit(_execute, work, task)] = task
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                task = futures[fut]
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise _killed_worker(reports, limits, done, len(tasks)) from None
                except Exception as exc:
                    raise RuntimeError(f"task {task.kind} {task.index} failed: "
                                       f"{type(exc).__name__}: {exc}") from exc
                handle(task, result)
                done += 1
    finally:
        for fut in futures:
            fut.cancel()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
            if limits is not None and limits.cleanup is not None:
                limits.cleanup()
            reports.close()


def _killed_worker(reports, limits, done: int, n: int) -> Exception:
    """The error of a worker process that died: the one its watchdog reported, if any (``done``
    of ``n`` tasks finished, for the total limit's message)."""
    try:
        report = reports.get(timeout=1.0) if reports is not None else None
    except queue.Empty:
        report = None
    if isinstance(report, BaseException):
        return report
    if report == _TOTAL_EXCEEDED:
        return limits.total_error(done, n)
    return RuntimeError("a worker process died (killed by the system, out of memory, or a crash in the plant's "
                        "native code); finished tasks are kept: rerun to resume")


def _run_here(work: _Work, tasks, handle, limits: TimeLimits | None) -> None:
    """Tasks in this process: in this thread, or with limits in a job thread that is abandoned
    when a limit is exceeded."""
    if limits is None:
        for task in tasks:
            handle(task, _execute(work, task))
        return
    results: queue.Queue = queue.Queue()
    handled = threading.Semaphore(0)  # a task starts once the one before it is stored, as in this thread
    stop = threading.Event()

    def run():
        for task in tasks:
            if stop.is_set():
                return
            try:
                results.put((task, True, _execute(work, task)))
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                results.put((task, False, exc))
                return
            handled.acquire()

    threading.Thread(target=run, name="anchortools-job", daemon=True).start()
    deadline = time.monotonic() + limits.total if limits.total is not None else None
    done = 0
    try:
        while done < len(tasks):
            try:
                task, ok, value = results.get(timeout=_poll(limits))
            except queue.Empty:
                error = limits.exceeded(deadline, done, len(tasks), "its thread was abandoned")
                if error is not None:
                    raise error from None
                continue
            if not ok:
                raise value
            handle(task, value)
            done += 1
            handled.release()
    finally:
        stop.set()
        handled.release()


# ---------------------------------------------------------------------------- the job
@dataclass(frozen=True, eq=False)
class DataJob:
    """A resumable job that writes data-set files (module docstring).

    Parameters
    ----------
    out : Path
        The data-set directory (must exist).
    config : dict
        JSON-able configuration; its hash identifies the job's parts and files.
    versions : dict
        Software versions (in the manifest and the files).
    tasks : sequence of Task
    task_fn : callable
        Module-level ``task_fn(plant, task) -> dict of arrays`` (a part).
    assemble : callable
        ``assemble(parts: Parts, attrs: dict) -> dict`` of file name -> Counts; writes the
        files, each with ``attrs`` among its attributes.
    files : tuple of str
        The names of the files ``assemble`` writes.
    factory : callable, optional
        Picklable zero-argument plant factory (None: ``task_fn`` gets no plant).
    parts : str, default=".parts"
        The parts folder, under ``out``.
    mismatch : str, default="a different generation"
        How files of another configuration are named in the refusal.
    stored_config : callable, optional
        ``stored_config(path) -> dict``: the configuration of an existing file, for the
        differences in the refusal.
    restart : bool, default=False
        Parts of another configuration are removed instead of refused (:class:`PartStore`).
    replace : bool, default=False
        Existing files of another configuration are the job's input, replaced by the assembly
        (an import that appends), not a conflict.
    """

    out: Path
    config: dict
    versions: dict
    tasks: tuple
    task_fn: Callable
    assemble: Callable
    files: tuple
    factory: Callable | None = None
    parts: str = ".parts"
    mismatch: str = "a different generation"
    stored_config: Callable | None = None
    restart: bool = False
    replace: bool = False
    hash: str = field(init=False)

    def __post_init__(self):
        object.__setattr__(self, "hash", config_hash(self.config))


@dataclass(frozen=True)
class JobReport:
    """What :func:`run_job` did.

    Parameters
    ----------
    counts : dict
        File name -> :class:`~anchortools.data.dataset_files.Counts`.
    n_tasks, n_computed, n_reused : int
        Tasks of the job, computed by this call, and reused from the parts.
    seconds : float
        Wall time of this call (s).
    already_complete : bool, default=False
        The files were already there; nothing was done.
    """

    counts: dict
    n_tasks: int
    n_computed: int
    n_reused: int
    seconds: float
    already_complete: bool = False


def run_job(job: DataJob, *, plants: PlantScope | None = None, executor: Executor | None = None,
            workers: int = 1, limits: TimeLimits | None = None, keep_parts: bool = False,
            progress: bool = False, desc: str = "job") -> JobReport:
    """Run (or resume, or recognise as complete) ``job`` under the directory's lock.

    Parameters
    ----------
    job : DataJob
    plants : PlantScope, optional
        The job's plants (default a scope of this call, closed at its end).
    executor, workers, limits
        As for :func:`run_tasks`.
    keep_parts : bool, default=False
        Keep the parts folder after the files are written.
    progress : bool, default=False
        Show a tqdm progress bar on stderr.
    desc : str, default="job"
        The bar's label.

    Returns
    -------
    JobReport

    Raises
    ------
    ValueError
        The directory holds files or parts of another configuration.
    RuntimeError
        Another job holds the directory, or a task failed (finished parts are kept: rerun to
        resume).
    """
    if plants is None:
        with PlantScope() as scope:
            return run_job(job, plants=scope, executor=executor, workers=workers, limits=limits,
                           keep_parts=keep_parts, progress=progress, desc=desc)
    t0 = time.perf_counter()
    out = Path(job.out)
    store = PartStore(out / job.parts, job.config, job.versions, restart=job.restart)
    finals = [out / name for name in job.files]
    with DirectoryLock(out):
        # under the lock no other writer runs here: every temporary file is a dead writer's
        for stale in out.glob(".*.h5.tmp-*"):
            stale.unlink()
        remove_stale_temps(out)
        existing = [p for p in finals if p.exists()]
        if existing:
            stored = {p: read_job_attrs(p)[0] for p in existing}
            if any(h != job.hash for h in stored.values()) and not job.replace:
                diffs = differences(job.stored_config(existing[0]), job.config) if job.stored_config else []
                raise ValueError(
                    f"{out} already holds data-set files from {job.mismatch} "
                    f"({', '.join(f'{p.name}: {h}' for p, h in stored.items())}; requested {job.hash}). "
                    f"Differences: {'; '.join(diffs[:8]) or 'unknown'}. Use another directory or remove them."
                )
            if all(h == job.hash for h in stored.values()) and len(existing) == len(finals):
                # files are written only once every part is done: the job is complete (a kill
                # may have interrupted the removal of the parts)
                if store.folder.exists() and not keep_parts:
                    store.remove()
                counts = {p.name: read_job_attrs(p)[1] for p in finals}
                return JobReport(counts, len(job.tasks), 0, 0, time.perf_counter() - t0, True)
        store.open()
        done = store.finished(job.tasks)
        n_reused = len(done)
        pending = [t for t in job.tasks if t.part_name not in done]
        bar = tqdm(total=len(job.tasks), initial=n_reused, desc=desc, unit="task", disable=not progress,
                   file=sys.stderr, dynamic_ncols=True)

        def handle(task, result):
            done[task.part_name] = store.write(task, result)
            bar.update(1)

        try:
            run_tasks(pending, job.task_fn, job.factory, handle=handle, plants=plants, executor=executor,
                      workers=workers, limits=limits)
        finally:
            bar.close()
        counts = job.assemble(Parts(job.tasks, done), {"job": job.hash, "versions": job.versions})
        if not keep_parts:
            store.remove()
    return JobReport(counts, len(job.tasks), len(pending), n_reused, time.perf_counter() - t0)
