"""The one writer of the anchortools HDF5 data-set files (D2 equilibria, D1 trajectories).

Used by the data-set generation (:mod:`anchortools.data.generation`) and by the FMU co-simulation
results (:func:`fmu_models.packaging.cosim.write_cosim_result`); read back by
:mod:`anchortools.data.dataset_files`, which describes the artifact layout and the readers.

Every file is written atomically (:func:`fmu_models.files.atomic_write`: temporary sibling,
fsync, ``os.replace``; a full disk is a one-line ``DiskFullError``) with

* the datasets ``D2_inputs`` (N, n_u) / ``D2_states`` (N, n_x), or ``D1_states``
  (n_traj, T, n_x) / ``D1_inputs`` (n_traj, T, n_u) and the scalar ``dt`` (s), plus the
  optional ``*_converged`` (uint8) and ``*_residual`` arrays;
* Fletcher-32 checksums on every non-empty array, no timestamps (equal data give equal bytes);
* the attribute ``format`` (:data:`FORMAT`, a plain string) and every other attribute as a
  JSON string, in the order given. Nothing is pickled.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from .files import atomic_write

__all__ = ["FORMAT", "write_equilibria_file", "write_trajectories_file"]

#: Value of the ``format`` attribute of files written by anchortools.
FORMAT = "anchortools-dataset/1"


def _write_atomic(path: Path, fill) -> None:
    """Write an HDF5 file through :func:`fmu_models.files.atomic_write`, so that ``path`` is
    either absent, the old file or the complete new one.

    The file is assembled in memory (HDF5's core driver, no backing store) and its image
    written with Python's own I/O: HDF5 never writes to the disk, so a full disk is a one-line
    ``DiskFullError`` and not a crash inside HDF5 (whose handles, once a write to disk failed,
    can neither be closed nor survive the interpreter's exit).
    """
    with atomic_write(Path(path), what="data set file") as tmp:
        f = h5py.File(f"{tmp.name}.image", "w", driver="core", backing_store=False, libver="earliest",
                      track_order=False)
        try:
            fill(f)
            f.flush()
            image = f.id.get_file_image()
        finally:
            f.close()
        with open(tmp, "wb") as fh:
            fh.write(image)


def _set_attrs(f, attrs: dict | None) -> None:
    f.attrs["format"] = FORMAT
    for key, value in (attrs or {}).items():
        if key == "format":
            continue
        # Key order is kept (not sorted): the order of a StateLayout's fields is its storage order.
        f.attrs[key] = json.dumps(value, allow_nan=True)


def _dataset(f, name, data, dtype=float):
    # Fletcher-32 checksums: a file damaged after writing fails to read instead of giving garbage.
    data = np.asarray(data, dtype=dtype)
    return f.create_dataset(name, data=data, track_times=False, fletcher32=data.size > 0)


def write_equilibria_file(path, u, x, attrs: dict | None = None, converged=None, residual=None) -> None:
    """Write a D2 file (atomically).

    Parameters
    ----------
    path : path-like
        Target file, e.g. ``DIR / "D2_dataset.h5"``.
    u : array (N, n_u)
        Constant commands (m).
    x : array (N, n_x)
        Equilibria; NaN rows for samples that failed.
    attrs : dict, optional
        Metadata; each value is stored as a JSON-string attribute.
    converged : bool array (N,), optional
    residual : array (N,), optional
    """
    u = np.asarray(u, dtype=float)
    x = np.asarray(x, dtype=float)
    if u.ndim != 2 or x.ndim != 2 or u.shape[0] != x.shape[0]:
        raise ValueError(f"write_equilibria_file: need u (N, n_u) and x (N, n_x), got {u.shape} and {x.shape}")

    def fill(f):
        _dataset(f, "D2_inputs", u)
        _dataset(f, "D2_states", x)
        if converged is not None:
            _dataset(f, "D2_converged", converged, dtype=np.uint8)
        if residual is not None:
            _dataset(f, "D2_residual", residual)
        _set_attrs(f, attrs)

    _write_atomic(Path(path), fill)


def write_trajectories_file(path, x, u, dt: float, attrs: dict | None = None, converged=None,
                            residual=None) -> None:
    """Write a D1 file (atomically).

    Parameters
    ----------
    path : path-like
        Target file, e.g. ``DIR / "D1_train.h5"``.
    x : array (n_traj, T, n_x)
        States; a failed trajectory is NaN from its first failed sample on.
    u : array (n_traj, T, n_u)
        Commands (m).
    dt : float
        Sample period (s).
    attrs : dict, optional
        Metadata; each value is stored as a JSON-string attribute.
    converged : bool array (n_traj, T), optional
    residual : array (n_traj, T), optional
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != u.shape[:2]:
        raise ValueError(
            f"write_trajectories_file: need x (n_traj, T, n_x) and u (n_traj, T, n_u), got {x.shape} and {u.shape}"
        )

    def fill(f):
        _dataset(f, "D1_states", x)
        _dataset(f, "D1_inputs", u)
        f.create_dataset("dt", data=float(dt), track_times=False)
        if converged is not None:
            _dataset(f, "D1_converged", converged, dtype=np.uint8)
        if residual is not None:
            _dataset(f, "D1_residual", residual)
        _set_attrs(f, attrs)

    _write_atomic(Path(path), fill)
