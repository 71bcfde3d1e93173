"""Rerun recordings (``.rrd``) of rollouts, for inspection by eye in the Rerun viewer, offline.

This module consumes rollout *results* (plain arrays); predictors know nothing about it.

:func:`record_rollouts` writes one recording per trajectory of a continuum arm (a state layout
with positions ``p``). Each file's ``recording_id`` is the trajectory's name and it holds, on the
timelines ``step`` (sequence, sample index k) and ``time`` (duration, k dt):

=========================================  ========================================================
entity                                     content
=========================================  ========================================================
``/world``                                 static ``ViewCoordinates`` (right-handed, ``up_axis`` up)
``/world/truth/backbone``                  ``LineStrips3D``, one strip of ``n_points`` points a step
``/world/<predictor>/backbone``            the same for every predictor (finite steps only)
``/world/<source>/tip_path``               static ``LineStrips3D``: the whole tip path
``/world/<source>/frames``                 ``Arrows3D`` body frames at the points (``frames=True``)
``/inputs/u<j>``                           ``Scalars``: input j (physical units)
``/errors/<predictor>/tip_cm``             ``Scalars``: tip position error ||p_tip - p_tip_hat|| (cm)
``/errors/<predictor>/shape_rmse_cm``      ``Scalars``: backbone RMSE over the points (cm)
``/__properties/{dataset,predictors,...}`` recording properties (data set, hyper-parameters,
                                           software versions, failure steps)
=========================================  ========================================================

and a default blueprint: one 3D view holding ground truth and every prediction, beside it the
error and input plots.

:func:`record_state_trajectories` does the same for plants with a few states (the 2-D benchmark
plants): state time series per source and a phase portrait of the first two states.

:func:`record_results` picks one of the two from the state layout (for callers handling both).

Everything is logged in batches with ``send_columns``. Nothing spawns a viewer or opens a socket
unless ``spawn=True`` / ``serve=True``; see :func:`rerun_env` for how Rerun's usage analytics are
kept off for the viewer and CLI processes this module starts.
"""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fmu_models.files import atomic_write
from fmu_models.layout import StateLayout

from anchortools.data.dataset_files import DEFAULT_DT
from anchortools.core.files import json_safe
from anchortools.core.metrics import backbone_error_over_time
from anchortools.core.rollouts import first_failure
from anchortools.core.samples import Trajectories
from anchortools.versions import package_versions

__all__ = [
    "RecordingOptions",
    "RecordingError",
    "record_rollouts",
    "record_state_trajectories",
    "record_results",
    "rollout_entity_paths",
    "state_entity_paths",
    "state_blueprint",
    "software_versions",
    "open_viewer",
    "rerun_command",
    "rerun_env",
    "ANALYTICS_OFF_ENV",
]

#: Environment that keeps Rerun's usage analytics off. Rerun 0.41 (``re_analytics``, native
#: pipeline) skips analytics whenever ``CI`` is set (to any value) unless
#: ``FORCE_RERUN_ANALYTICS`` is set; ``rerun analytics disable`` (a config file) is the
#: user-wide alternative. Observed with 0.41.0: the ``rerun`` executable (viewer, server, CLI
#: such as ``rerun rrd verify``) queues events under ``~/.local/share/rerun/analytics`` unless one
#: of the two is in effect; writing ``.rrd`` files from Python queues none.
ANALYTICS_OFF_ENV: dict[str, str] = {"CI": "1"}

#: Error curves are in cm (as in :mod:`anchortools.core.metrics`); positions are in m.
_CM_PER_M = 100.0

_TRUTH = "truth"
_PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
_TRUTH_COLOR = (20, 20, 20)
_AXIS_COLORS = ((230, 40, 40), (40, 200, 40), (40, 80, 230))  # body x, y, z


#: ``up_axis`` -> name of the right-handed ``rr.ViewCoordinates`` constant with that axis up.
_UP_AXES = {"+x": "RIGHT_HAND_X_UP", "-x": "RIGHT_HAND_X_DOWN", "+y": "RIGHT_HAND_Y_UP",
            "-y": "RIGHT_HAND_Y_DOWN", "+z": "RIGHT_HAND_Z_UP", "-z": "RIGHT_HAND_Z_DOWN"}


class RecordingError(ValueError):
    """The results cannot be recorded as given (shapes, names, output folder)."""


@dataclass(frozen=True)
class RecordingOptions:
    """How recordings look and what they hold.

    Parameters
    ----------
    application_id : str
        Rerun application id of every recording.
    frames : bool
        Log the body frames (3 arrows per sample point and step) of every source; they more
        than double the file size, hence off by default.
    frame_axis_length : float
        Length of a frame arrow (m).
    backbone_radius : float
        Radius of the backbone lines (m).
    tip_radius : float
        Radius of the tip paths (m).
    up_axis : {"+x", "-x", "+y", "-y", "+z", "-z"}
        World axis the 3D view shows as up. Default ``"+x"``: the continuum arm's gravity points
        along -x of its base frame (``fmu_models.rod.params.ContinuumArmParams.gravity``) and the arm
        extends along +z.
    """

    application_id: str = "anchortools"
    frames: bool = False
    frame_axis_length: float = 0.015
    backbone_radius: float = 0.002
    tip_radius: float = 0.001
    up_axis: str = "+x"

    def __post_init__(self):
        if self.up_axis not in _UP_AXES:
            raise ValueError(f"RecordingOptions.up_axis must be one of {sorted(_UP_AXES)}, got {self.up_axis!r}")
        for name in ("frame_axis_length", "backbone_radius", "tip_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"RecordingOptions.{name} must be a positive length in m, got {value!r}")


# ---------------------------------------------------------------------------- analytics, viewer
def rerun_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment for a ``rerun`` subprocess (viewer, ``rerun rrd verify`` ...) with usage
    analytics off: ``base`` (default ``os.environ``) plus :data:`ANALYTICS_OFF_ENV`.
    A ``CI`` already set is kept (Rerun only checks that it is set).

    Parameters
    ----------
    base : mapping of str to str, optional
        Starting environment; defaults to ``os.environ``. Not modified.

    Returns
    -------
    dict of str to str
    """
    env = dict(os.environ if base is None else base)
    for key, value in ANALYTICS_OFF_ENV.items():
        env.setdefault(key, value)
    return env


def rerun_command() -> list[str]:
    """The ``rerun`` executable of the installed rerun-sdk, as an argv prefix."""
    return [sys.executable, "-m", "rerun"]


def open_viewer(paths: Sequence[os.PathLike | str], *, serve: bool = False,
                bind: str = "127.0.0.1") -> subprocess.Popen:
    """Open recordings in a Rerun viewer (``serve=False``: a native window, needs a display) or
    serve them to a web browser (``serve=True``: ``rerun --serve-web`` bound to ``bind``).

    Analytics are off in the started process (:func:`rerun_env`). Returns the running process;
    the caller decides whether to wait for it.

    Parameters
    ----------
    paths : sequence of path-like
        ``.rrd`` recordings to open.
    serve : bool, default=False
        Serve to a web browser instead of opening a native window.
    bind : str, default="127.0.0.1"
        Address the web server binds to (with ``serve=True``).

    Returns
    -------
    subprocess.Popen
    """
    argv = rerun_command() + [str(p) for p in paths]
    if serve:
        argv += ["--serve-web", "--bind", bind]
    return subprocess.Popen(argv, env=rerun_env())


# ---------------------------------------------------------------------------- checks
def _entity_name(name: str) -> str:
    """A predictor name usable as one entity-path part."""
    clean = re.sub(r"[^A-Za-z0-9_\-]", "_", str(name)).strip("_")
    if not clean:
        raise RecordingError(f"predictor name {name!r} has no usable character for an entity path")
    return clean


def _check_predictions(predictions: Mapping[str, np.ndarray], shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """Predictions as float arrays of ``shape`` keyed by entity-safe names."""
    if not isinstance(predictions, Mapping):
        raise RecordingError(f"predictions must be a dict name -> array, got {type(predictions).__name__}")
    out: dict[str, np.ndarray] = {}
    for name, arr in predictions.items():
        key = _entity_name(name)
        if key == _TRUTH:
            raise RecordingError(f"predictor name {name!r} is reserved for the ground truth")
        if key in out:
            raise RecordingError(f"predictor names collide after cleaning for entity paths: {key!r}")
        arr = np.asarray(arr, dtype=float)
        if arr.shape != shape:
            raise RecordingError(
                f"predictions[{name!r}] has shape {arr.shape}; expected {shape} (aligned with trajectories.x)"
            )
        out[key] = arr
    return out


def _as_trajectories(trajectories, dt, layout) -> Trajectories:
    """``trajectories`` as a :class:`Trajectories`: given as one, or as a pair ``(x, u)`` of arrays
    (n_traj, T, n_x) and (n_traj, T, n_u), with sample period ``dt`` (default 0.03 s)."""
    if isinstance(trajectories, Trajectories):
        return trajectories
    if not (isinstance(trajectories, (tuple, list)) and len(trajectories) == 2):
        raise RecordingError(
            f"trajectories must be a Trajectories or a pair (x, u) of arrays, got {type(trajectories).__name__}"
        )
    x, u = trajectories
    try:
        traj = Trajectories(x, u, DEFAULT_DT if dt is None else dt, layout)
    except ValueError as exc:
        raise RecordingError(f"ground truth: {exc}") from None
    if traj.n_excluded:
        raise RecordingError(f"ground truth trajectories {list(traj.excluded)} hold NaN or infinite values; "
                             f"drop them (and their predictions) before recording")
    return traj


def _check_indices(indices, n_traj: int) -> list[int]:
    if indices is None:
        return list(range(n_traj))
    idx = [int(i) for i in np.atleast_1d(indices)]
    if not idx:
        raise RecordingError("no trajectory selected to record")
    bad = [i for i in idx if not 0 <= i < n_traj]
    if bad:
        raise RecordingError(f"trajectory indices {bad} out of range: there are {n_traj} trajectories (0..{n_traj - 1})")
    return idx


def _check_names(names, indices: list[int]) -> list[str]:
    if names is None:
        width = max(2, len(str(max(indices))))
        return [f"traj_{i:0{width}d}" for i in indices]
    names = [str(n) for n in names]
    if len(names) != len(indices):
        raise RecordingError(f"{len(names)} names for {len(indices)} recorded trajectories")
    for n in names:
        if not n or re.search(r"[/\\\0]", n) or n in (".", ".."):
            raise RecordingError(f"trajectory name {n!r} cannot be a file name")
    if len(set(names)) != len(names):
        raise RecordingError(f"trajectory names must be unique, got {names}")
    return names


def _prepare_out_dir(out_dir) -> Path:
    """Create ``out_dir`` and prove it writable, or raise :class:`RecordingError` naming why."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RecordingError(f"output folder {out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RecordingError(f"output folder {out} is not writable: {exc.strerror or exc}") from None
    return out


# ---------------------------------------------------------------------------- properties
def _property_text(value) -> str:
    """A property value as text: strings as they are, everything else as JSON."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, str):
        return value
    return json.dumps(json_safe(value), sort_keys=True)


def _any_values(d: Mapping) -> "object":
    """``rr.AnyValues`` of ``d`` with every value as text (JSON for non-strings).

    Text throughout because Rerun fixes the Arrow type of a dynamic component name for the
    whole process at its first use: a key holding an int in one recording and a dict in the next
    would otherwise be dropped with a warning."""

    fields = {}
    for key, value in d.items():
        key = re.sub(r"[^A-Za-z0-9_]", "_", str(key)) or "_"
        fields[key] = _property_text(value)
    return rr.AnyValues(**fields)


def software_versions() -> dict[str, str | None]:
    """Versions of Python, anchortools, rerun-sdk and numpy."""
    return package_versions("python", "anchortools", "rerun_sdk", "numpy")


def _send_properties(rec, *, name: str, dt: float, metadata, predictor_params, failures) -> None:
    rec.send_recording_name(name)
    info = {"trajectory": name, "dt_s": dt}
    info.update(dict(metadata or {}))
    rec.send_property("dataset", _any_values(info))
    params = {k: v for k, v in (predictor_params or {}).items()}
    if params:
        rec.send_property("predictors", _any_values(params))
    if failures:  # source -> number of finite steps before its first non-finite one
        rec.send_property("failed_at_step", _any_values(failures))
    rec.send_property("software", _any_values(software_versions()))


# ---------------------------------------------------------------------------- logging helpers
def _send_inputs_and_properties(rec, u: np.ndarray, dt: float, **properties) -> None:
    """The input channels u_j(t) as scalar series, then the property record."""
    steps = np.arange(u.shape[0])
    for j in range(u.shape[1]):
        _send_scalars(rec, f"/inputs/u{j}", u[:, j], steps, dt, f"u{j}", _color(j))
    _send_properties(rec, dt=dt, **properties)


def _color(i: int) -> tuple[int, int, int]:
    return _PALETTE[i % len(_PALETTE)]


def _view_coordinates(up_axis: str):

    return getattr(rr.ViewCoordinates, _UP_AXES[up_axis])


def _time_columns(steps: np.ndarray, dt: float) -> list:

    return [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", duration=steps * dt)]


def _send_backbone(rec, path: str, points: np.ndarray, steps: np.ndarray, dt: float, color, radius: float) -> None:
    """One line strip per step; ``points`` (n_steps, n_points, 3) in m."""

    rec.log(path, rr.LineStrips3D.from_fields(colors=[color], radii=[radius]), static=True)
    strips = np.ascontiguousarray(points, dtype=np.float32)
    rec.send_columns(path, indexes=_time_columns(steps, dt),
                     columns=rr.LineStrips3D.columns(strips=strips).partition(np.ones(len(steps), dtype=int)))


def _send_tip_path(rec, path: str, tips: np.ndarray, color, radius: float) -> None:

    rec.log(path, rr.LineStrips3D([np.asarray(tips, dtype=np.float32)], colors=[color], radii=[radius]), static=True)


def _send_frames(rec, path: str, points: np.ndarray, rotations: np.ndarray, steps: np.ndarray, dt: float,
                 length: float) -> None:
    """Arrows along the body axes: ``points`` (n, P, 3), ``rotations`` (n, P, 3, 3) whose columns
    are the body axes in world coordinates."""

    n, n_points = points.shape[:2]
    origins = np.repeat(points[:, :, None, :], 3, axis=2).reshape(-1, 3)
    vectors = (length * np.swapaxes(rotations, -1, -2)).reshape(-1, 3)  # row a = axis a
    colors = np.tile(np.asarray(_AXIS_COLORS, dtype=np.uint8), (n_points, 1))
    rec.log(path, rr.Arrows3D.from_fields(colors=colors), static=True)
    rec.send_columns(path, indexes=_time_columns(steps, dt),
                     columns=rr.Arrows3D.columns(origins=origins.astype(np.float32),
                                                 vectors=vectors.astype(np.float32))
                     .partition(np.full(n, 3 * n_points, dtype=int)))


def _send_scalars(rec, path: str, values: np.ndarray, steps: np.ndarray, dt: float, label: str, color) -> None:

    rec.log(path, rr.SeriesLines(names=[label], colors=[color]), static=True)
    rec.send_columns(path, indexes=_time_columns(steps, dt), columns=rr.Scalars.columns(scalars=values))


def _finite_sources(x_true: np.ndarray, preds: Mapping[str, np.ndarray], failures: dict):
    """Yield ``(name, x, finite_steps, color)`` for the truth and every prediction that has at
    least one finite step; ``failures[name]`` receives the first failed step of each one that
    stopped early."""
    sources = {_TRUTH: x_true, **preds}
    colors = {_TRUTH: _TRUTH_COLOR, **{k: _color(i) for i, k in enumerate(preds)}}
    for src, x in sources.items():
        steps = _finite_steps(x)
        if len(steps) < x.shape[0]:
            failures[src] = int(len(steps))
        if len(steps):
            yield src, x, steps, colors[src]


def _finite_steps(x: np.ndarray) -> np.ndarray:
    """Steps 0 .. K-1 before the first non-finite sample of one trajectory ``x`` (T, n_x)."""
    return np.arange(int(first_failure(x[None])[0]))


def _write(path: Path, rec_id: str, options: RecordingOptions, blueprint, fill) -> None:
    """Write one recording through :func:`fmu_models.files.atomic_write` (a temporary sibling,
    replaced into ``path`` when complete; removed, and a one-line ``DiskFullError``, if the
    disk fills up). Rerun writes from its own thread and reports no write error to Python, so
    a file system left without free space after the flush is taken as a failed write."""
    with atomic_write(path, what="recording") as tmp:
        rec = rr.RecordingStream(options.application_id, recording_id=rec_id)
        try:
            rec.save(tmp, default_blueprint=blueprint)
            fill(rec)
            rec.flush()
        finally:
            rec.disconnect()
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise RecordingError(f"Rerun wrote no file for {path} (is the folder writable?)")
        if _free_bytes(tmp.parent) < _MIN_FREE:
            raise OSError(errno.ENOSPC, "No space left on device")


#: Free space below which a just-written recording is taken as cut short by a full disk.
_MIN_FREE = 64 * 1024


def _free_bytes(folder: Path) -> int:
    if not hasattr(os, "statvfs"):  # pragma: no cover - not POSIX
        return _MIN_FREE
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


def _check_viewer(spawn: bool, serve: bool) -> None:
    if spawn and serve:
        raise RecordingError("choose one of spawn (native viewer) and serve (web viewer), not both")


def _after_writing(paths: list[Path], spawn: bool, serve: bool) -> None:
    if spawn or serve:
        open_viewer(paths, serve=serve)


# ---------------------------------------------------------------------------- continuum arm
def rollout_entity_paths(predictor_names: Sequence[str], *, n_u: int, frames: bool = False) -> dict[str, str]:
    """Entity path -> archetype of a rollout recording, for tests and tools reading the files.

    Parameters
    ----------
    predictor_names : sequence of str
        Names as given to :func:`record_rollouts` (they are cleaned the same way).
    n_u : int
        Number of inputs.
    frames : bool
        Whether the recording holds body frames.
    """
    out = {"/world": "ViewCoordinates"}
    for src in [_TRUTH] + [_entity_name(n) for n in predictor_names]:
        out[f"/world/{src}/backbone"] = "LineStrips3D"
        out[f"/world/{src}/tip_path"] = "LineStrips3D"
        if frames:
            out[f"/world/{src}/frames"] = "Arrows3D"
        if src != _TRUTH:
            out[f"/errors/{src}/tip_cm"] = "Scalars"
            out[f"/errors/{src}/shape_rmse_cm"] = "Scalars"
    for j in range(n_u):
        out[f"/inputs/u{j}"] = "Scalars"
    return out


def _rollout_blueprint():
    """3D view of truth and predictions in one scene, with the tip-error, shape-RMSE and input
    plots stacked beside it."""

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="backbones: truth and predictions"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/errors", contents="$origin/*/tip_cm", name="tip error (cm)"),
                rrb.TimeSeriesView(origin="/errors", contents="$origin/*/shape_rmse_cm", name="shape RMSE (cm)"),
                rrb.TimeSeriesView(origin="/inputs", name="inputs u(t)"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def _error_curves(x_true: np.ndarray, x_pred: np.ndarray, layout: StateLayout) -> tuple[np.ndarray, np.ndarray]:
    """Tip error ||p_tip - p_tip_hat|| and shape RMSE (:func:`~anchortools.core.metrics.backbone_error_over_time`)
    per step, both (n_steps,) in cm, of states (n_steps, n_x)."""
    tip = _CM_PER_M * np.linalg.norm(layout.tip_position(x_pred) - layout.tip_position(x_true), axis=-1)
    shape = backbone_error_over_time(x_true[None], x_pred[None], layout, s_len=_CM_PER_M)[0]
    return tip, shape


def _fill_rollout(rec, *, x_true, u, preds, layout, dt, options, name, metadata, predictor_params):
    """Log one trajectory: ``x_true`` (T, n_x), ``u`` (T, n_u), ``preds`` name -> (T, n_x)."""

    rec.log("/world", _view_coordinates(options.up_axis), static=True)
    failures = {}
    for src, x, steps, color in _finite_sources(x_true, preds, failures):
        pts = layout.positions(x[steps])
        _send_backbone(rec, f"/world/{src}/backbone", pts, steps, dt, color, options.backbone_radius)
        _send_tip_path(rec, f"/world/{src}/tip_path", pts[:, -1], color, options.tip_radius)
        if options.frames and layout.has("R"):
            _send_frames(rec, f"/world/{src}/frames", pts, layout.rotations(x[steps]), steps, dt,
                         options.frame_axis_length)
        if src == _TRUTH:
            continue
        tip, shape = _error_curves(x_true[steps], x[steps], layout)
        _send_scalars(rec, f"/errors/{src}/tip_cm", tip, steps, dt, f"{src} tip", color)
        _send_scalars(rec, f"/errors/{src}/shape_rmse_cm", shape, steps, dt, f"{src} shape", color)
    _send_inputs_and_properties(rec, u, dt, name=name, metadata=metadata, predictor_params=predictor_params,
                                failures=failures)


def record_rollouts(
    out_dir,
    trajectories: Trajectories,
    predictions: Mapping[str, np.ndarray],
    *,
    layout: StateLayout | None = None,
    dt: float | None = None,
    indices: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
    metadata: Mapping | None = None,
    predictor_params: Mapping[str, Mapping] | None = None,
    frames: bool | None = None,
    options: RecordingOptions = RecordingOptions(),
    spawn: bool = False,
    serve: bool = False,
) -> list[Path]:
    """Write one ``.rrd`` recording per trajectory of rollouts of a continuum arm.

    Parameters
    ----------
    out_dir : path-like
        Folder for the recordings (created). File ``<name>.rrd`` per trajectory.
    trajectories : Trajectories or (x, u)
        Ground truth: states ``x`` (n_traj, T, n_x) and inputs ``u`` (n_traj, T, n_u), as a
        :class:`~anchortools.core.samples.Trajectories` or a pair of arrays (all finite).
    predictions : dict of str to array (n_traj, T, n_x)
        Predicted states of each predictor, aligned with ``trajectories.x`` (as from
        :func:`anchortools.core.rollouts.rollout_trajectories`); NaN after a failure, in which case
        only the steps before it are logged and ``failed_at_step`` is recorded.
    layout : StateLayout, optional
        Where positions (and rotations) sit in the state; default ``trajectories.layout``.
        Must have the field ``p``.
    dt : float, optional
        Sample period (s) for the ``time`` timeline; default ``trajectories.dt`` (0.03 s for a
        pair of arrays).
    indices : sequence of int, optional
        Trajectories to record (default all).
    names : sequence of str, optional
        Recording id and file stem of each recorded trajectory; default ``traj_<index>``.
    metadata : dict, optional
        Data-set description stored as the ``dataset`` property (e.g. ``Dataset.metadata``).
    predictor_params : dict of str to dict, optional
        Hyper-parameters of each predictor, stored as the ``predictors`` property.
    frames : bool, optional
        Also log body frames (overrides ``options.frames``).
    options : RecordingOptions
    spawn, serve : bool
        After writing, open the files in a native viewer / serve them to a web browser on
        127.0.0.1 (see :func:`open_viewer`). Off by default: nothing opens a window or socket.

    Returns
    -------
    list of Path
        The written files, in the order of ``indices``.

    Raises
    ------
    RecordingError
        Misaligned predictions, a layout without positions, bad indices or names, or an output
        folder that cannot be written.
    """
    trajectories = _as_trajectories(trajectories, dt, layout)
    layout = trajectories.layout if layout is None else layout
    if layout.n_x != trajectories.n_x:
        raise RecordingError(f"layout has n_x={layout.n_x} but the trajectories have n_x={trajectories.n_x}")
    if not layout.has("p"):
        raise RecordingError(
            "the state layout has no positions 'p': use record_state_trajectories for plants without a backbone"
        )
    if frames is not None:
        options = replace(options, frames=bool(frames))
    _check_viewer(spawn, serve)
    dt = _check_dt(trajectories.dt if dt is None else dt)
    preds = _check_predictions(predictions, trajectories.x.shape)
    idx = _check_indices(indices, trajectories.n_traj)
    rec_names = _check_names(names, idx)
    out = _prepare_out_dir(out_dir)
    blueprint = _rollout_blueprint()
    paths = []
    for i, name in zip(idx, rec_names):
        path = out / f"{name}.rrd"

        def fill(rec, i=i, name=name):
            _fill_rollout(rec, x_true=trajectories.x[i], u=trajectories.u[i], preds={k: v[i] for k, v in preds.items()},
                          layout=layout, dt=dt, options=options, name=name, metadata=metadata,
                          predictor_params=predictor_params)

        _write(path, name, options, blueprint, fill)
        paths.append(path)
    _after_writing(paths, spawn, serve)
    return paths


def _check_dt(dt) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise RecordingError(f"dt must be a positive number of seconds, got {dt!r}")
    return dt


# ---------------------------------------------------------------------------- 2-D plants
def state_entity_paths(predictor_names: Sequence[str], state_names: Sequence[str], *, n_u: int) -> dict[str, str]:
    """Entity path -> archetype of a :func:`record_state_trajectories` recording.

    Parameters
    ----------
    predictor_names : sequence of str
        Names of the recorded predictors (sanitised into entity-path parts).
    state_names : sequence of str
        Names of the recorded state entries.
    n_u : int
        Number of inputs.

    Returns
    -------
    dict of str to str
        Entity path -> Rerun archetype name (``"Scalars"``, ``"LineStrips2D"``, ``"Points2D"``).
    """
    out = {}
    for src in [_TRUTH] + [_entity_name(n) for n in predictor_names]:
        for s in state_names:
            out[f"/states/{src}/{s}"] = "Scalars"
        if len(state_names) >= 2:
            out[f"/phase/{src}/path"] = "LineStrips2D"
            out[f"/phase/{src}/state"] = "Points2D"
    for j in range(n_u):
        out[f"/inputs/u{j}"] = "Scalars"
    return out


def state_blueprint(state_names: Sequence[str]):
    """Phase portrait (first two states) beside one time-series plot per state and the inputs.

    Parameters
    ----------
    state_names : sequence of str
        Names of the recorded state entries; the portrait needs at least two.

    Returns
    -------
    rerun.blueprint.Blueprint
    """

    plots = [rrb.TimeSeriesView(origin="/states", contents=f"$origin/*/{s}", name=s) for s in state_names]
    plots.append(rrb.TimeSeriesView(origin="/inputs", name="inputs u(t)"))
    views = [rrb.Vertical(*plots)]
    if len(state_names) >= 2:
        views.insert(0, rrb.Spatial2DView(origin="/phase", name=f"phase portrait ({state_names[0]}, {state_names[1]})"))
    return rrb.Blueprint(rrb.Horizontal(*views), rrb.TimePanel(state="expanded"), collapse_panels=False)


def _fill_states(rec, *, x_true, u, preds, state_names, dt, name, metadata, predictor_params):

    failures = {}
    for src, x, steps, color in _finite_sources(x_true, preds, failures):
        for d, s in enumerate(state_names):
            _send_scalars(rec, f"/states/{src}/{s}", x[steps, d], steps, dt, f"{src} {s}", color)
        if len(state_names) >= 2:
            xy = np.ascontiguousarray(x[steps, :2], dtype=np.float32)
            rec.log(f"/phase/{src}/path", rr.LineStrips2D([xy], colors=[color]), static=True)
            rec.log(f"/phase/{src}/state", rr.Points2D.from_fields(colors=[color], radii=[-3.0]), static=True)
            rec.send_columns(f"/phase/{src}/state", indexes=_time_columns(steps, dt),
                             columns=rr.Points2D.columns(positions=xy).partition(np.ones(len(steps), dtype=int)))
    _send_inputs_and_properties(rec, u, dt, name=name, metadata=metadata, predictor_params=predictor_params,
                                failures=failures)


def record_state_trajectories(
    out_dir,
    trajectories: Trajectories,
    predictions: Mapping[str, np.ndarray] | None = None,
    *,
    state_names: Sequence[str] | None = None,
    dt: float | None = None,
    indices: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
    metadata: Mapping | None = None,
    predictor_params: Mapping[str, Mapping] | None = None,
    options: RecordingOptions = RecordingOptions(),
    spawn: bool = False,
    serve: bool = False,
) -> list[Path]:
    """Write one ``.rrd`` per trajectory of a plant with a small state (e.g. the 2-D benchmark
    plants): every state as a time series per source, and the phase portrait of the first two
    states (static path plus a moving point) on the ``step`` and ``time`` timelines.

    Parameters
    ----------
    out_dir : path-like
        Folder for the recordings (created).
    trajectories : Trajectories or (x, u)
        Ground truth, ``x`` (n_traj, T, n_x) and ``u`` (n_traj, T, n_u) (see :func:`record_rollouts`).
    predictions : dict of str to array (n_traj, T, n_x), optional
        Predicted states aligned with ``trajectories.x``; NaN after a failure.
    state_names : sequence of str, optional
        One name per state (entity-path parts); default ``trajectories.layout.state_names`` or
        ``x0, x1, ...``.
    dt, indices, names, metadata, predictor_params, options, spawn, serve
        As in :func:`record_rollouts`.

    Returns
    -------
    list of Path
    """
    trajectories = _as_trajectories(trajectories, dt, None)
    n_x = trajectories.n_x
    if state_names is None:
        state_names = trajectories.layout.state_names or tuple(f"x{d}" for d in range(n_x))
    state_names = [_entity_name(s) for s in state_names]
    if len(state_names) != n_x or len(set(state_names)) != n_x:
        raise RecordingError(f"need {n_x} distinct state names, got {state_names}")
    _check_viewer(spawn, serve)
    dt = _check_dt(trajectories.dt if dt is None else dt)
    preds = _check_predictions(predictions or {}, trajectories.x.shape)
    idx = _check_indices(indices, trajectories.n_traj)
    rec_names = _check_names(names, idx)
    out = _prepare_out_dir(out_dir)
    blueprint = state_blueprint(state_names)
    paths = []
    for i, name in zip(idx, rec_names):
        path = out / f"{name}.rrd"

        def fill(rec, i=i, name=name):
            _fill_states(rec, x_true=trajectories.x[i], u=trajectories.u[i], preds={k: v[i] for k, v in preds.items()},
                         state_names=state_names, dt=dt, name=name, metadata=metadata,
                         predictor_params=predictor_params)

        _write(path, name, options, blueprint, fill)
        paths.append(path)
    _after_writing(paths, spawn, serve)
    return paths


# ---------------------------------------------------------------------------- either
def record_results(out_dir, trajectories, predictions: Mapping[str, np.ndarray], *,
                   layout: StateLayout | None = None, dt: float | None = None, frames: bool | None = None,
                   **kwargs) -> list[Path]:
    """:func:`record_rollouts` when the state layout has backbone positions ``p``, else
    :func:`record_state_trajectories` (where ``frames`` does not apply). For callers that handle
    both kinds of plant, such as ``anchortools reproduce --record``.

    Parameters
    ----------
    out_dir, trajectories, predictions, layout, dt, frames
        As in :func:`record_rollouts`.
    **kwargs
        ``indices``, ``names``, ``metadata``, ``predictor_params``, ``options``, ``spawn``,
        ``serve`` (both functions), ``state_names`` (states only).

    Returns
    -------
    list of Path
    """
    traj = _as_trajectories(trajectories, dt, layout)
    layout = traj.layout if layout is None else layout
    if layout.has("p"):
        return record_rollouts(out_dir, traj, predictions, layout=layout, dt=dt, frames=frames, **kwargs)
    return record_state_trajectories(out_dir, traj, predictions, dt=dt, **kwargs)
