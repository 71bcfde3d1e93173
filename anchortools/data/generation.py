"""Parallel, resumable generation of the paper's data sets (Sec. III, III-A).

:func:`generate_dataset` makes D2 (equilibria under constant commands sampled uniformly over the
input box) and D1 (training trajectories under :data:`~anchortools.data.inputs.TRAIN` commands, OOD
test trajectories under :data:`~anchortools.data.inputs.OOD` commands) with any plant that follows
:class:`fmu_models.base.Plant`, and writes them with :mod:`anchortools.data.dataset_files`.

Determinism
    Every sample has its own random stream,
    ``numpy.random.SeedSequence(seed, spawn_key=(stream, index))`` with stream 0 for D2 sample
    ``index``, 1 for training trajectory ``index`` and 2 for test trajectory ``index`` (the same
    streams as ``SeedSequence(seed).spawn(3)[stream].spawn(index + 1)[index]``). Inputs are drawn
    in the parent; a task is a fixed chunk of D2 samples (``equilibria_per_task``) or one
    trajectory, and a plant that has a ``reset()`` method is reset before every task, so the
    data do not depend on the number of workers, the executor or the completion order.

Parallelism
    Tasks run through any :class:`concurrent.futures.Executor`: by default a process pool of
    ``workers`` processes (``spawn`` start method); ``workers=1`` runs in this process; a
    ``dask.distributed`` ``Client.get_executor()`` works as well. The plant is given as a
    picklable zero-argument factory (:class:`PlantSpec`, a :func:`functools.partial`, a class);
    each worker thread builds its plant once and reuses it (:func:`plant_for`). The loop is
    :func:`run_tasks`, which other generators of data sets (:mod:`anchortools.fmu.learn`) share.

Resumption
    Each finished task is written atomically (temporary file + :func:`os.replace`) to
    ``DIR/.parts/``, next to ``manifest.json`` holding the generation configuration
    (:class:`PartStore`). A restart with the same configuration reuses every finished part and
    computes only the rest; a restart with a different configuration refuses with a
    :class:`ValueError`. The final HDF5 files are assembled at the end, each written
    atomically, and ``.parts`` is removed afterwards (unless ``keep_parts``). A lock file
    ``DIR/.generate.lock`` (:class:`DirectoryLock`) stops two generations in one directory.
    The configuration includes a fingerprint of the plant's source files, so a resumed run never
    mixes data from two versions of the simulator.

Exclusion
    An equilibrium whose solve did not converge (or gave a non-finite state, or raised a
    ``RuntimeError``/``ArithmeticError``) is stored as a NaN state row; a trajectory is NaN from
    its first failed sample on. The loaders exclude and count them; the counts and reasons are
    stored in the files' ``counts`` attributes and printed.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import functools
import hashlib
import json
import multiprocessing
import os
import shutil
import sys
import threading
import time
import warnings
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmu_models import catalog
from fmu_models.files import atomic_write, remove_stale_temps
from fmu_models.layout import StateLayout

from anchortools.data.dataset_files import (
    FILE_D2,
    FILE_TEST,
    FILE_TRAIN,
    FORMAT,
    write_equilibria_file,
    write_trajectories_file,
)
from anchortools.data.inputs import OOD, TRAIN, U_MAX, WaveformDistribution, sample_constant_inputs
from anchortools.core.files import json_safe, stable_repr
from anchortools.versions import package_versions

__all__ = [
    "GenerationPreset",
    "PRESETS",
    "PlantSpec",
    "PLANTS",
    "plant_factory_from_name",
    "GenerationReport",
    "generate_dataset",
    "task_seed",
    "SEED_DERIVATION",
    "Task",
    "plant_for",
    "run_tasks",
    "DirectoryLock",
    "PartStore",
]

SEED_DERIVATION = (
    "numpy.random.SeedSequence(seed, spawn_key=(stream, index)); stream 0: D2 sample index, "
    "1: D1 training trajectory index, 2: D1 test trajectory index"
)
_STREAMS = {"d2": 0, "train": 1, "test": 2}
_PARTS = ".parts"
_LOCK = ".generate.lock"


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class GenerationPreset:
    """Sizes and input distributions of a data set.

    Parameters
    ----------
    name : str
    n_equilibria : int
        D2 size (constant commands).
    n_train, n_test : int
        Number of D1 training / OOD test trajectories.
    n_steps : int
        Samples per trajectory, T (>= 2).
    dt : float
        Sample period (s); must equal the plant's ``dt``.
    train_inputs, test_inputs : WaveformDistribution
        Command distributions of the training and test trajectories.
    u_max : float
        Half-width of the D2 input box (m).
    equilibria_per_task : int
        D2 samples per task (and per part file).
    """

    name: str
    n_equilibria: int
    n_train: int
    n_test: int
    n_steps: int
    dt: float = 0.03
    train_inputs: WaveformDistribution = TRAIN
    test_inputs: WaveformDistribution = OOD
    u_max: float = U_MAX
    equilibria_per_task: int = 40

    def __post_init__(self):
        for name in ("n_equilibria", "n_train", "n_test"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GenerationPreset.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.n_steps) < 2:
            raise ValueError(f"GenerationPreset.n_steps must be >= 2, got {self.n_steps!r}")
        if int(self.equilibria_per_task) < 1:
            raise ValueError(f"GenerationPreset.equilibria_per_task must be >= 1, got {self.equilibria_per_task!r}")
        if not (np.isfinite(self.dt) and self.dt > 0 and np.isfinite(self.u_max) and self.u_max > 0):
            raise ValueError(f"GenerationPreset needs dt > 0 and u_max > 0, got {self.dt!r}, {self.u_max!r}")
        if self.train_inputs.n_u != self.test_inputs.n_u:
            raise ValueError("GenerationPreset: train and test input distributions have different n_u")

    @property
    def n_u(self) -> int:
        return self.train_inputs.n_u

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["train_inputs"] = self.train_inputs.to_dict()
        d["test_inputs"] = self.test_inputs.to_dict()
        return d


#: ``paper``: the sizes of Sec. III (D2 of 4520, D1 of 30 training and 20 OOD test trajectories
#: of T = 200 at 0.03 s). ``quick``: 452 equilibria (10 % of D2, the smallest fraction of the
#: paper's D2 sweep, which it found as good as the full set) and 6 training + 4 test trajectories
#: of the full length T = 200, so downstream code sees the paper's shapes (a 6-trajectory
#: training set still splits into fit / validation / held-in test). Measured with the compiled
#: continuum arm on this 2-core machine: quick about 5 s, paper about 22 s (2 workers); the
#: budget for quick is "about a minute" should the plant become slower.
PRESETS: dict[str, GenerationPreset] = {
    "paper": GenerationPreset("paper", n_equilibria=4520, n_train=30, n_test=20, n_steps=200, dt=0.03,
                              equilibria_per_task=40),
    "quick": GenerationPreset("quick", n_equilibria=452, n_train=6, n_test=4, n_steps=200, dt=0.03,
                              equilibria_per_task=40),
}


@dataclass(frozen=True)
class PlantSpec:
    """Picklable plant factory: ``PlantSpec("module:Callable", {"arg": 1})()`` imports
    ``module.Callable`` and returns ``Callable(arg=1)``.

    Parameters
    ----------
    target : str
        ``"module:attribute"`` (attribute may be dotted).
    kwargs : dict
        JSON-able keyword arguments.
    """

    target: str = catalog.PLANTS["continuum_arm"]
    kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.target, str) or ":" not in self.target:
            raise ValueError(f"PlantSpec.target must be 'module:attribute', got {self.target!r}")

    def resolve(self):
        return catalog.resolve_target(self.target)

    def __call__(self):
        return self.resolve()(**dict(self.kwargs))

    def to_dict(self) -> dict:
        return {"target": self.target, "kwargs": dict(self.kwargs)}


#: Plant names accepted by ``anchortools generate --plant``: the catalogue's
#: (:data:`fmu_models.catalog.PLANTS`), each with its factory target.
PLANTS: dict[str, PlantSpec] = {name: PlantSpec(target) for name, target in catalog.PLANTS.items()}


def plant_factory_from_name(name: str) -> PlantSpec:
    """A catalogue plant name (:data:`PLANTS`) or ``"module:callable"`` (a zero-argument
    factory or class) to a :class:`PlantSpec`; anything else is refused with one line naming
    the plants.

    Parameters
    ----------
    name : str
        A key of :data:`PLANTS` (e.g. ``"continuum_arm"``), or ``"module:callable"``.

    Returns
    -------
    PlantSpec
        The catalogue entry, or a new spec with target ``name`` and no keyword arguments.

    Raises
    ------
    ValueError
        If ``name`` is neither a catalogue name nor contains ``":"``.
    """
    if name in PLANTS:
        return PLANTS[name]
    if ":" in name:
        return PlantSpec(name)
    raise ValueError(f"{catalog.unknown_plant_message(name)}, or 'module:callable'")


def task_seed(seed: int, stream: str, index: int) -> np.random.SeedSequence:
    """The seed sequence of sample ``index`` of ``stream`` (``"d2"``, ``"train"``, ``"test"``).

    Parameters
    ----------
    seed : int
        Master seed of the data set.
    stream : {"d2", "train", "test"}
        Which part of the data set the sample belongs to.
    index : int
        Equilibrium index (``"d2"``; one constant command each) or trajectory index
        (``"train"``, ``"test"``).

    Returns
    -------
    numpy.random.SeedSequence
        Independent of the sequence of every other (stream, index) under the same seed.
    """
    return np.random.SeedSequence(int(seed), spawn_key=(_STREAMS[stream], int(index)))


# ---------------------------------------------------------------------------- tasks (run in workers)
@dataclass(frozen=True, eq=False)
class Task:
    """One unit of work of a generation: a chunk of constant commands or one trajectory.

    Parameters
    ----------
    kind : str
        ``"d2"`` (a chunk of equilibria), ``"train"`` or ``"test"`` (one trajectory).
    index : int
        D2 chunk index, or trajectory index.
    u : array (n, n_u) or (T, n_u)
        The chunk's constant commands, or the trajectory's commands (the plant's input units).
    """

    kind: str
    index: int
    u: np.ndarray

    @property
    def part_name(self) -> str:
        """The file name of this task's part in a :class:`PartStore`."""
        return f"{self.kind}_{self.index:05d}.npz"


_local = threading.local()


def _factory_description(factory) -> dict:
    if isinstance(factory, PlantSpec):
        return {"spec": factory.to_dict()}
    if isinstance(factory, functools.partial):
        return {
            "partial": _factory_description(factory.func),
            "args": [stable_repr(a) for a in factory.args],
            "kwargs": {k: stable_repr(v) for k, v in sorted(factory.keywords.items())},
        }
    if hasattr(factory, "__qualname__") and hasattr(factory, "__module__"):
        return {"callable": f"{factory.__module__}:{factory.__qualname__}"}
    return {"repr": stable_repr(factory)}


def plant_for(factory):
    """This thread's plant of ``factory``, built on the first call and reused afterwards.

    Parameters
    ----------
    factory : callable
        Picklable zero-argument plant factory (:class:`PlantSpec`, a :func:`functools.partial`,
        a class); factories with the same description share one plant.

    Returns
    -------
    fmu_models.base.Plant
    """
    cache = getattr(_local, "plants", None)
    if cache is None:
        cache = _local.plants = {}
    key = json.dumps(_factory_description(factory), sort_keys=True)
    if key not in cache:
        cache[key] = factory()
    return cache[key]


_SOLVER_ERRORS = (RuntimeError, ArithmeticError, np.linalg.LinAlgError)


def _run_task(factory, task: Task) -> dict:
    """Compute one task; returns numpy arrays only (they go into a part file)."""
    plant = plant_for(factory)
    n_x = int(plant.n_x)
    if callable(getattr(plant, "reset", None)):
        plant.reset()
    if task.kind == "d2":
        n = task.u.shape[0]
        x = np.full((n, n_x), np.nan)
        converged = np.zeros(n, dtype=bool)
        residual = np.full(n, np.nan)
        reason = []
        for j in range(n):
            try:
                res = plant.equilibrium(task.u[j])
            except _SOLVER_ERRORS as exc:
                reason.append(f"error: {type(exc).__name__}: {exc}"[:300])
                continue
            xj = np.asarray(res.x, dtype=float).reshape(-1)
            if xj.shape != (n_x,):
                raise ValueError(f"plant {plant.name!r}: equilibrium returned {xj.shape[0]} states, n_x = {n_x}")
            converged[j] = bool(res.converged)
            residual[j] = float(res.residual)
            if not converged[j]:
                reason.append("not converged")
            elif not np.isfinite(xj).all():
                reason.append("non-finite state")
            else:
                x[j] = xj
                reason.append("")
        return {"x": x, "converged": converged, "residual": residual, "reason": np.array(reason, dtype=str)}

    T = task.u.shape[0]
    try:
        res = plant.simulate(task.u)
    except _SOLVER_ERRORS as exc:
        return {"x": np.full((T, n_x), np.nan), "converged": np.zeros(T, dtype=bool), "residual": np.full(T, np.nan),
                "reason": np.array(f"error: {type(exc).__name__}: {exc}"[:300]), "first_failed": np.array(0)}
    x = np.array(res.x, dtype=float)
    if x.shape != (T, n_x):
        raise ValueError(f"plant {plant.name!r}: simulate returned x of shape {x.shape}, expected {(T, n_x)}")
    converged = np.asarray(res.converged, dtype=bool).reshape(T)
    residual = np.asarray(res.residual, dtype=float).reshape(T)
    bad = ~converged | ~np.isfinite(x).all(axis=1)
    first = int(np.argmax(bad)) if bad.any() else -1
    reason = ""
    if first >= 0:
        reason = (f"sample {first} not converged (residual {residual[first]:.3g})" if not converged[first]
                  else f"non-finite state at sample {first}")
        x[first:] = np.nan
    return {"x": x, "converged": converged, "residual": residual, "reason": np.array(reason),
            "first_failed": np.array(first)}


# ---------------------------------------------------------------------------- helpers (parent)
def _source_fingerprint(obj) -> str | None:
    """SHA-256 (16 hex digits) of the Python sources next to the module defining ``type(obj)``:
    a plant whose code changed is a different plant, even at the same version number."""
    module = sys.modules.get(type(obj).__module__)
    path = getattr(module, "__file__", None)
    if not path:
        return None
    digest = hashlib.sha256()
    for src in sorted(Path(path).parent.glob("*.py")):
        digest.update(src.name.encode())
        digest.update(src.read_bytes())
    return digest.hexdigest()[:16]


def _describe_plant(plant, factory) -> dict:
    info = {
        "name": str(getattr(plant, "name", type(plant).__name__)),
        "class": f"{type(plant).__module__}.{type(plant).__qualname__}",
        "factory": _factory_description(factory),
        "n_x": int(plant.n_x),
        "n_u": int(plant.n_u),
        "dt": float(plant.dt),
        "source_sha256": _source_fingerprint(plant),
    }
    try:
        info["param_names"] = [str(n) for n in plant.param_names]
        info["param_vector"] = [float(v) for v in np.asarray(plant.param_vector(), dtype=float).reshape(-1)]
    except (NotImplementedError, AttributeError, TypeError):
        pass
    if dataclasses.is_dataclass(getattr(plant, "params", None)):
        info["params"] = json_safe(plant.params)
    return info


def _config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


def _differences(a, b, prefix="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                out.append(f"{key}: stored {a.get(k, '<absent>')!r}, requested {b.get(k, '<absent>')!r}")
            else:
                out.extend(_differences(a[k], b[k], key))
        return out
    return [] if a == b else [f"{prefix}: stored {a!r}, requested {b!r}"]


def _make_tasks(preset: GenerationPreset, seed: int) -> list[Task]:
    n_u = preset.n_u
    u2 = np.stack([sample_constant_inputs(np.random.default_rng(task_seed(seed, "d2", j)), 1, preset.u_max, n_u)[0]
                   for j in range(preset.n_equilibria)])
    tasks = []
    step = preset.equilibria_per_task
    for c, start in enumerate(range(0, preset.n_equilibria, step)):
        tasks.append(Task("d2", c, u2[start:start + step]))
    for kind, dist, n in (("train", preset.train_inputs, preset.n_train), ("test", preset.test_inputs, preset.n_test)):
        for i in range(n):
            rng = np.random.default_rng(task_seed(seed, kind, i))
            u, _ = dist.sample_inputs(rng, preset.n_steps, preset.dt)
            tasks.append(Task(kind, i, u))
    return tasks


def _waveforms(preset: GenerationPreset, seed: int, kind: str) -> list[dict]:
    dist, n = (preset.train_inputs, preset.n_train) if kind == "train" else (preset.test_inputs, preset.n_test)
    return [dist.sample(np.random.default_rng(task_seed(seed, kind, i))).to_dict() for i in range(n)]


# ---------------------------------------------------------------------------- running tasks, storing parts
def _exit_with_parent(parent_pid: int, period: float = 1.0) -> None:
    """Pool initializer: end this worker within ``period`` seconds of its parent's death (a
    killed run must not leave idle workers behind; the pool's own shutdown covers every other
    exit)."""

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(period)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def run_tasks(tasks, task_fn, factory, *, handle, executor: Executor | None = None, workers: int = 1) -> None:
    """Run ``task_fn(factory, task)`` for every task, calling ``handle(task, result)`` in this
    thread as each one finishes (in completion order).

    Parameters
    ----------
    tasks : sequence of Task
        The tasks to run (anything with ``kind`` and ``index`` that pickles).
    task_fn : callable
        Picklable module-level function ``task_fn(factory, task) -> result``; it usually gets
        its plant with :func:`plant_for`.
    factory : callable
        Picklable zero-argument plant factory, passed on to ``task_fn``.
    handle : callable
        ``handle(task, result)``, called in this thread (e.g. :meth:`PartStore.write`).
    executor : concurrent.futures.Executor, optional
        Where to run the tasks (e.g. a ``dask.distributed`` ``Client.get_executor()``); it is
        not shut down. Default: a process pool of ``workers`` processes (``spawn`` start
        method, each worker ending with this process), or this process if ``workers <= 1``.
    workers : int, default=1
        Worker processes of the default pool; ignored when ``executor`` is given.

    Raises
    ------
    RuntimeError
        A task failed in an executor (naming the task); pending tasks are cancelled. In this
        process (``workers <= 1``) the task's exception propagates unchanged.
    """
    if not tasks:
        return
    if executor is None and workers <= 1:
        for task in tasks:
            handle(task, task_fn(factory, task))
        return
    own = executor is None
    if own:
        executor = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_exit_with_parent, initargs=(os.getpid(),))
    futures = {}
    try:
        for task in tasks:
            futures[executor.submit(task_fn, factory, task)] = task
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:
                raise RuntimeError(f"generation task {task.kind} {task.index} failed: {type(exc).__name__}: {exc}") from exc
            handle(task, result)
    finally:
        for fut in futures:
            fut.cancel()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)


class DirectoryLock:
    """Context manager holding the exclusive lock file ``DIR/.generate.lock``: a second
    generation in the same directory is refused instead of mixing its files with the first's.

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


class PartStore:
    """The finished tasks of one resumable generation, one ``.npz`` part per :class:`Task`.

    The folder holds ``manifest.json`` (the configuration, its hash and the software versions)
    and the parts (:attr:`Task.part_name`), each written atomically and holding the task's
    result arrays plus its commands ``u`` and ``config_hash``. A store opened with another
    configuration than its manifest's is refused, so a resume never mixes two generations.
    Use it under a :class:`DirectoryLock` of the data-set directory.

    Parameters
    ----------
    folder : Path
        The parts folder (``DIR/.parts``; created by :meth:`open`).
    config : dict
        JSON-able configuration of the generation.
    versions : dict
        Software versions, stored in the manifest; resuming under other versions warns.

    Attributes
    ----------
    config_hash : str
        The first 16 hex digits of the SHA-256 of ``config`` (sorted-key JSON).
    """

    def __init__(self, folder: Path, config: dict, versions: dict):
        self.folder = Path(folder)
        self.config = config
        self.versions = versions
        self.config_hash = _config_hash(config)

    def open(self) -> None:
        """Create the folder, write its manifest or check it against ``config``, and remove the
        temporary files of dead writers.

        Raises
        ------
        ValueError
            The folder holds parts of another configuration, or an unreadable manifest.
        """
        self.folder.mkdir(exist_ok=True)
        manifest = self.folder / "manifest.json"
        if manifest.exists():
            try:
                stored = json.loads(manifest.read_text())
            except (OSError, ValueError) as exc:
                raise ValueError(f"{manifest}: unreadable generation manifest ({exc}); delete {self.folder} "
                                 f"to start afresh") from None
            if stored.get("hash") != self.config_hash:
                diffs = _differences(stored.get("config", {}), self.config)
                raise ValueError(
                    f"{self.folder.parent} holds an unfinished generation with different parameters; refusing "
                    f"to mix data. Differences: {'; '.join(diffs[:8]) or 'configuration hash'}. Rerun with the "
                    f"stored parameters to resume, or use another directory (or delete {self.folder})."
                )
            if stored.get("versions") != self.versions:
                warnings.warn(f"{self.folder.parent}: resuming a generation started with software versions "
                              f"{stored.get('versions')}; now {self.versions}", stacklevel=3)
        else:
            with atomic_write(manifest, what="generation manifest") as tmp:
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
            A part of another configuration, or computed for other commands than its task's.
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
            The stored arrays: ``result`` plus ``u`` (the task's commands) and ``config_hash``.
        """
        arrays = dict(result)
        arrays["u"] = task.u
        arrays["config_hash"] = np.array(self.config_hash)
        with atomic_write(self.folder / task.part_name, what="generation part") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        return arrays

    def remove(self) -> None:
        """Delete the folder and every part in it."""
        shutil.rmtree(self.folder)


# ---------------------------------------------------------------------------- report
@dataclass(frozen=True)
class GenerationReport:
    """What :func:`generate_dataset` did.

    Parameters
    ----------
    out_dir : Path
        The data-set directory.
    files : tuple of Path
        The three data-set files.
    counts : dict
        Per file name: ``n_total``, ``n_used``, ``n_excluded``, ``excluded`` (indices) and
        ``reasons`` (reason -> count), as stored in the files.
    n_tasks, n_computed, n_reused : int
        Tasks in the generation, computed by this call, and reused from ``DIR/.parts``.
    seconds : float
        Wall time of this call.
    already_complete : bool
        True if ``out_dir`` already held this data set and nothing was done (default False).
    """

    out_dir: Path
    files: tuple[Path, ...]
    counts: dict
    n_tasks: int
    n_computed: int
    n_reused: int
    seconds: float
    already_complete: bool = False

    def summary(self) -> str:
        head = (f"data set in {self.out_dir} already complete" if self.already_complete else
                f"generated data set in {self.out_dir} in {self.seconds:.1f} s "
                f"({self.n_computed} tasks computed, {self.n_reused} reused of {self.n_tasks})")
        lines = [head]
        for name, what, verb in ((FILE_D2, "equilibria", "converged"), (FILE_TRAIN, "trajectories", "finite"),
                                 (FILE_TEST, "trajectories", "finite")):
            c = self.counts.get(name, {})
            line = f"  {name}: {c.get('n_used', '?')}/{c.get('n_total', '?')} {what} {verb}"
            if c.get("n_excluded"):
                reasons = ", ".join(f"{v} {k}" for k, v in sorted(c.get("reasons", {}).items()))
                line += f", {c['n_excluded']} excluded ({reasons})"
            lines.append(line)
        return "\n".join(lines)


def _reason_key(reason: str) -> str:
    if reason.startswith("error: "):
        return reason.split(":")[1].strip()  # exception type
    if "not converged" in reason:
        return "not converged"
    if "non-finite" in reason:
        return "non-finite state"
    return reason


def _counts(reasons: list[str], extra: dict | None = None) -> dict:
    excluded = [i for i, r in enumerate(reasons) if r]
    tally: dict[str, int] = {}
    for r in reasons:
        if r:
            tally[_reason_key(r)] = tally.get(_reason_key(r), 0) + 1
    out = {"n_total": len(reasons), "n_used": len(reasons) - len(excluded), "n_excluded": len(excluded),
           "excluded": excluded, "reasons": tally}
    out.update(extra or {})
    return out


# ---------------------------------------------------------------------------- the entry point
def generate_dataset(out_dir, preset="quick", plant_factory=None, workers: int | None = None, seed: int = 0,
                     executor: Executor | None = None, progress: bool = True,
                     keep_parts: bool = False) -> GenerationReport:
    """Generate (or resume generating) a data set in ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Target directory (created). Receives ``D2_dataset.h5``, ``D1_train.h5``, ``D1_test.h5``.
    preset : {"quick", "paper"} or GenerationPreset
        Sizes and input distributions (:data:`PRESETS`).
    plant_factory : callable, optional
        Picklable zero-argument callable returning a :class:`fmu_models.base.Plant`; default
        ``PLANTS["continuum_arm"]`` (``PlantSpec("fmu_models:ContinuumArm")``).
    workers : int, optional
        Worker processes of the default process pool (default: the number of CPUs); 1 runs in
        this process. Ignored when ``executor`` is given.
    seed : int
        Master seed (>= 0); see the module docstring for the per-sample streams.
    executor : concurrent.futures.Executor, optional
        Where to run the tasks (e.g. a ``dask.distributed`` ``Client.get_executor()``); it is
        not shut down.
    progress : bool
        Show a tqdm progress bar (stderr) and print the summary (stdout).
    keep_parts : bool
        Keep ``DIR/.parts`` after the final files are written.

    Returns
    -------
    GenerationReport

    Raises
    ------
    ValueError
        Bad arguments, a plant that does not match the preset, or ``out_dir`` holding a (partial
        or complete) generation with other parameters.
    RuntimeError
        A task failed with an unexpected error (finished parts are kept: rerun to resume), or
        another generation holds the directory's lock.
    """
    t0 = time.perf_counter()
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}: use one of {sorted(PRESETS)} or a GenerationPreset")
        preset = PRESETS[preset]
    elif not isinstance(preset, GenerationPreset):
        raise ValueError(f"preset must be a name or a GenerationPreset, got {type(preset).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    if workers is None:
        workers = os.cpu_count() or 1
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    workers = int(workers)
    factory = PlantSpec() if plant_factory is None else plant_factory
    if not callable(factory):
        raise ValueError(f"plant_factory must be callable (a zero-argument plant factory), got {factory!r}")

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    plant = plant_for(factory)  # this thread's plant: describes the plant, and runs tasks when workers == 1
    plant_info = _describe_plant(plant, factory)
    if plant_info["n_u"] != preset.n_u:
        raise ValueError(f"plant {plant_info['name']!r} has n_u = {plant_info['n_u']} inputs, preset "
                         f"{preset.name!r} draws {preset.n_u}")
    if abs(plant_info["dt"] - preset.dt) > 1e-12 * preset.dt:
        raise ValueError(f"plant {plant_info['name']!r} samples at dt = {plant_info['dt']} s, preset "
                         f"{preset.name!r} needs dt = {preset.dt} s")
    try:
        layout = plant.state_layout()
    except NotImplementedError:
        layout = StateLayout.flat(plant_info["n_x"])
    if layout.n_x != plant_info["n_x"]:
        raise ValueError(f"plant {plant_info['name']!r}: state layout has n_x={layout.n_x}, plant n_x={plant_info['n_x']}")

    config = {
        "format": FORMAT,
        "preset": json_safe(preset.to_dict()),
        "seed": seed,
        "seed_derivation": SEED_DERIVATION,
        "plant": json_safe(plant_info),
        "layout": layout.to_dict(),
    }
    versions = package_versions("python", "anchortools", "numpy", "h5py", "casadi")
    store = PartStore(out / _PARTS, config, versions)
    chash = store.config_hash
    finals = [out / FILE_D2, out / FILE_TRAIN, out / FILE_TEST]

    with DirectoryLock(out):
        # under the lock no other writer runs here: every temporary file is a dead writer's
        for stale in out.glob(".*.h5.tmp-*"):
            stale.unlink()
        remove_stale_temps(out)
        existing = [p for p in finals if p.exists()]
        if existing:
            stored = _stored_generation(existing)
            if any(g != chash for g in stored.values()):
                diffs = _differences(_stored_config(existing[0]), config)
                raise ValueError(
                    f"{out} already holds data-set files from a different generation "
                    f"({', '.join(f'{p.name}: {g}' for p, g in stored.items())}; requested {chash}). "
                    f"Differences: {'; '.join(diffs[:8]) or 'unknown'}. Use another directory or remove them."
                )
            if len(existing) == 3:
                # Final files are written only once every part is done: the data set is complete
                # (a kill may have interrupted the removal of .parts).
                if store.folder.exists() and not keep_parts:
                    store.remove()
                counts = _stored_counts(finals)
                report = GenerationReport(out, tuple(finals), counts, 0, 0, 0, time.perf_counter() - t0, True)
                if progress:
                    print(report.summary())
                return report

        store.open()
        tasks = _make_tasks(preset, seed)
        done = store.finished(tasks)
        n_reused = len(done)
        pending = [t for t in tasks if t.part_name not in done]

        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), initial=n_reused, desc=f"generate {preset.name}", unit="task",
                   disable=not progress, file=sys.stderr, dynamic_ncols=True)

        def handle(task, result):
            done[task.part_name] = store.write(task, result)
            bar.update(1)

        try:
            run_tasks(pending, _run_task, factory, handle=handle, executor=executor, workers=workers)
        finally:
            bar.close()

        counts = _assemble(out, preset, seed, tasks, done, config, chash, versions, layout)
        if not keep_parts:
            store.remove()

    report = GenerationReport(out, tuple(finals), counts, len(tasks), len(pending), n_reused,
                              time.perf_counter() - t0)
    if progress:
        print(report.summary())
    return report


def _stored_generation(paths) -> dict:
    import h5py

    out = {}
    for p in paths:
        try:
            with h5py.File(p, "r") as f:
                g = f.attrs.get("generation")
            out[p] = json.loads(g) if g is not None else "<not written by anchortools>"
        except (OSError, ValueError):
            out[p] = "<unreadable>"
    return out


def _stored_config(path) -> dict:
    """The generation configuration as far as it can be rebuilt from a final file's attributes."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = {k: json.loads(f.attrs[k]) for k in ("parameters", "seeds", "plant", "layout") if k in f.attrs}
            fmt = f.attrs.get("format")
    except (OSError, ValueError):
        return {"<unreadable>": str(path)}
    return {
        "format": fmt.decode() if isinstance(fmt, bytes) else fmt,
        "preset": attrs.get("parameters", {}).get("preset"),
        "seed": attrs.get("seeds", {}).get("master"),
        "seed_derivation": attrs.get("seeds", {}).get("derivation"),
        "plant": attrs.get("plant"),
        "layout": attrs.get("layout"),
    }


def _stored_counts(paths) -> dict:
    import h5py

    out = {}
    for p in paths:
        with h5py.File(p, "r") as f:
            out[p.name] = json.loads(f.attrs.get("counts", "{}"))
    return out


def _assemble(out: Path, preset, seed, tasks, done, config, chash, versions, layout) -> dict:
    n_x = layout.n_x
    common = {
        "parameters": {"preset": config["preset"]},
        "seeds": {"master": seed, "derivation": SEED_DERIVATION},
        "plant": config["plant"],
        "versions": versions,
        "generation": chash,
        "layout": layout.to_dict(),
    }
    # D2
    d2 = [t for t in tasks if t.kind == "d2"]
    u2 = np.concatenate([t.u for t in d2])
    x2 = np.concatenate([done[t.part_name]["x"] for t in d2]).reshape(-1, n_x)
    conv2 = np.concatenate([done[t.part_name]["converged"] for t in d2])
    res2 = np.concatenate([done[t.part_name]["residual"] for t in d2])
    reasons2 = [str(r) for t in d2 for r in done[t.part_name]["reason"]]
    errors = sorted({r for r in reasons2 if r.startswith("error: ")})[:5]
    counts = {FILE_D2: _counts(reasons2, {"n_not_converged": int((~conv2).sum()), "errors": errors})}
    write_equilibria_file(out / FILE_D2, u2, x2, dict(common, counts=counts[FILE_D2]), converged=conv2, residual=res2)
    # D1
    for kind, name in (("train", FILE_TRAIN), ("test", FILE_TEST)):
        tr = [t for t in tasks if t.kind == kind]
        x = np.stack([done[t.part_name]["x"] for t in tr])
        u = np.stack([t.u for t in tr])
        conv = np.stack([done[t.part_name]["converged"] for t in tr])
        res = np.stack([done[t.part_name]["residual"] for t in tr])
        reasons = [str(done[t.part_name]["reason"]) for t in tr]
        failures = [{"index": t.index, "reason": str(done[t.part_name]["reason"]),
                     "first_failed_sample": int(done[t.part_name]["first_failed"])} for t in tr if reasons[t.index]]
        counts[name] = _counts(reasons, {"failures": failures})
        attrs = dict(common, counts=counts[name], waveforms=_waveforms(preset, seed, kind))
        write_trajectories_file(out / name, x, u, preset.dt, attrs, converged=conv, residual=res)
    return counts
