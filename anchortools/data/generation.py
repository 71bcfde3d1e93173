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
    each worker builds its plant once per generation and closes it at the end
    (:class:`~anchortools.data.jobs.PlantScope`). The job -- tasks, parts, lock, resumption,
    assembly -- is :func:`anchortools.data.jobs.run_job`, shared with ``learn`` and the CSV import.

Resumption
    Each finished task is written atomically (temporary file + :func:`os.replace`) to
    ``DIR/.parts/``, next to ``manifest.json`` holding the generation configuration
    (:class:`PartStore`). A restart with the same configuration reuses every finished part and
    computes only the rest; a restart with a different configuration refuses with a
    :class:`ValueError`. The final HDF5 files are assembled at the end, each written
    atomically and carrying the configuration's hash (``generation`` and ``job``), and
    ``.parts`` is removed afterwards (unless ``keep_parts``). A lock file
    ``DIR/.generate.lock`` (:class:`~anchortools.data.jobs.DirectoryLock`) stops two jobs in
    one directory.
    The configuration includes a fingerprint of the plant's source files, so a resumed run never
    mixes data from two versions of the simulator.

Exclusion
    An equilibrium whose solve did not converge (or gave a non-finite state, or raised a
    ``RuntimeError``/``ArithmeticError``) is stored as a NaN state row; a trajectory is NaN from
    its first failed sample on. The loaders exclude and count them; the counts and reasons are
    stored in the files' ``counts`` attributes (:class:`~anchortools.data.dataset_files.Counts`)
    and printed.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import sys
import time
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from fmu_models import catalog
from fmu_models.layout import StateLayout

from anchortools.core.files import json_safe
from anchortools.data.dataset_files import (
    FILE_D2,
    FILE_TEST,
    FILE_TRAIN,
    FORMAT,
    Counts,
    write_equilibria,
    write_trajectories,
)
from anchortools.data.inputs import OOD, TRAIN, U_MAX, WaveformDistribution, sample_constant_inputs
from anchortools.data.jobs import (
    DataJob,
    DirectoryLock,
    PartStore,
    PlantScope,
    Task,
    factory_key,
    run_job,
    run_tasks,
)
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
    "run_tasks",
    "DirectoryLock",
    "PartStore",
]

SEED_DERIVATION = (
    "numpy.random.SeedSequence(seed, spawn_key=(stream, index)); stream 0: D2 sample index, "
    "1: D1 training trajectory index, 2: D1 test trajectory index"
)
_STREAMS = {"d2": 0, "train": 1, "test": 2}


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
_SOLVER_ERRORS = (RuntimeError, ArithmeticError, np.linalg.LinAlgError)


def _run_task(plant, task: Task) -> dict:
    """Compute one task with the worker's plant; returns numpy arrays only (they go into a part file)."""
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
        "factory": factory_key(factory),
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
    with PlantScope() as plants:
        plant = plants.plant(factory)  # this process's plant: describes the plant, and runs tasks when workers == 1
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
            raise ValueError(f"plant {plant_info['name']!r}: state layout has n_x={layout.n_x}, "
                             f"plant n_x={plant_info['n_x']}")
        config = {
            "format": FORMAT,
            "preset": json_safe(preset.to_dict()),
            "seed": seed,
            "seed_derivation": SEED_DERIVATION,
            "plant": json_safe(plant_info),
            "layout": layout.to_dict(),
        }
        versions = package_versions("python", "anchortools", "numpy", "h5py", "casadi")
        job = DataJob(out, config, versions, tuple(_make_tasks(preset, seed)), _run_task,
                      functools.partial(_assemble, out, preset, seed, config, layout),
                      (FILE_D2, FILE_TRAIN, FILE_TEST), factory, stored_config=_stored_config)
        done = run_job(job, plants=plants, executor=executor, workers=workers, keep_parts=keep_parts,
                       progress=progress, desc=f"generate {preset.name}")
    counts = {name: c.to_dict() for name, c in done.counts.items()}
    report = GenerationReport(out, tuple(out / n for n in job.files), counts, done.n_tasks, done.n_computed,
                              done.n_reused, time.perf_counter() - t0, done.already_complete)
    if progress:
        print(report.summary())
    return report


def _stored_config(path) -> dict:
    """The generation configuration as far as it can be rebuilt from a final file's attributes."""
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


def _reason_key(reason: str) -> str:
    if reason.startswith("error: "):
        return reason.split(":")[1].strip()  # exception type
    if "not converged" in reason:
        return "not converged"
    if "non-finite" in reason:
        return "non-finite state"
    return reason


def _assemble(out: Path, preset, seed, config, layout, parts, attrs) -> dict:
    """The three files from the finished parts (:class:`~anchortools.data.jobs.Parts`)."""
    common = {
        "parameters": {"preset": config["preset"]},
        "seeds": {"master": seed, "derivation": SEED_DERIVATION},
        "plant": config["plant"],
        "versions": attrs["versions"],
        "generation": attrs["job"],
        "job": attrs["job"],
        "layout": layout.to_dict(),
    }
    # D2
    u2 = np.concatenate([t.u for t in parts.tasks("d2")])
    x2 = parts.concat("d2", "x").reshape(-1, layout.n_x)
    conv2 = parts.concat("d2", "converged")
    reasons2 = [str(r) for r in parts.concat("d2", "reason")]
    errors = sorted({r for r in reasons2 if r.startswith("error: ")})[:5]
    counts = {FILE_D2: Counts.from_reasons(reasons2, _reason_key, n_not_converged=int((~conv2).sum()), errors=errors)}
    write_equilibria(out / FILE_D2, u2, x2, counts[FILE_D2], common, converged=conv2,
                     residual=parts.concat("d2", "residual"))
    # D1
    for kind, name in (("train", FILE_TRAIN), ("test", FILE_TEST)):
        tasks = parts.tasks(kind)
        reasons = [str(p["reason"]) for p in parts.arrays(kind)]
        failures = [{"index": t.index, "reason": reasons[k], "first_failed_sample": int(p["first_failed"])}
                    for k, (t, p) in enumerate(zip(tasks, parts.arrays(kind))) if reasons[k]]
        counts[name] = Counts.from_reasons(reasons, _reason_key, failures=failures)
        write_trajectories(out / name, parts.stack(kind, "x"), np.stack([t.u for t in tasks]), preset.dt,
                           counts[name], dict(common, waveforms=_waveforms(preset, seed, kind)),
                           converged=parts.stack(kind, "converged"), residual=parts.stack(kind, "residual"))
    return counts
