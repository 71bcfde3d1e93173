"""HDF5 storage of the paper's data sets, laid out as the authors' released artifact.

A data-set directory holds three files:

``D2_dataset.h5``
    ``D2_inputs`` (N, n_u) constant commands and ``D2_states`` (N, n_x) their equilibria.
``D1_train.h5``, ``D1_test.h5``
    ``D1_inputs`` (n_traj, T, n_u), ``D1_states`` (n_traj, T, n_x) and the scalar ``dt`` (s).

Reading also accepts what the authors' own loader accepts: the alternative names ``inputs`` /
``states``, MATLAB-style arrays stored transposed, (n_x, T, n_traj) and (n_u, T, n_traj) for D1
and (n_x, N) / (n_u, N) for D2, and a missing ``dt`` (then 0.03 s). Their files carry no state
layout; a 144-dimensional state is then taken to be ``StateLayout.cosserat(6, 0.4)`` and the
metadata says so.

Files written by anchortools (:mod:`fmu_models.dataset_writers`, the one writer) additionally carry

* HDF5 attributes, each a JSON string: ``format`` (``"anchortools-dataset/1"``, plain string),
  ``layout`` (the :class:`~fmu_models.layout.StateLayout` dict), ``counts`` (a :class:`Counts`:
  samples given, used, excluded and why, and the writer's details), ``parameters``, ``seeds``,
  ``plant``, ``versions``, ``generation`` (hash of the generation configuration, equal in all
  three files of one generated data set), ``job`` (hash of the configuration of the job that
  wrote the file: its record of completion, :mod:`anchortools.data.jobs`) and, for D1,
  ``waveforms`` (per-trajectory command parameters);
* Fletcher-32 checksums on every array, so damage after writing is detected on reading;
* extra datasets ``D2_converged`` / ``D2_residual`` (N,) and ``D1_converged`` /
  ``D1_residual`` (n_traj, T), which readers of the authors' layout ignore.

Failed samples are stored as NaN rows of the states, so that :class:`~anchortools.core.samples.Equilibria`
and :class:`~anchortools.core.samples.Trajectories` exclude and count them on load. Nothing is pickled.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

from fmu_models.dataset_writers import FORMAT, write_equilibria_file, write_trajectories_file
from fmu_models.layout import StateLayout

from anchortools.core.samples import Equilibria, Trajectories

__all__ = [
    "Counts",
    "Dataset",
    "read_job_attrs",
    "write_equilibria",
    "write_trajectories",
    "load_dataset",
    "describe_dataset",
    "read_equilibria_file",
    "read_trajectories_file",
    "write_equilibria_file",
    "write_trajectories_file",
    "FILE_D2",
    "FILE_TRAIN",
    "FILE_TEST",
    "FORMAT",
    "DEFAULT_DT",
]

FILE_D2 = "D2_dataset.h5"
FILE_TRAIN = "D1_train.h5"
FILE_TEST = "D1_test.h5"
#: Sample period assumed when a D1 file has no ``dt`` (the authors' default), s.
DEFAULT_DT = 0.03
#: Arm length assumed for the layout of 144-dimensional states without a stored layout, m.
DEFAULT_ARM_LENGTH = 0.4

_JSON_ATTRS = ("layout", "counts", "parameters", "seeds", "plant", "versions", "generation", "job", "waveforms")
_COUNT_KEYS = ("n_total", "n_used", "n_excluded", "excluded", "reasons")


# ---------------------------------------------------------------------------- counts
@dataclass(frozen=True)
class Counts:
    """What a data-set file holds: the one layout of its ``counts`` attribute.

    Stored as ``{"n_total", "n_used", "n_excluded", "excluded", "reasons", **details}``.

    Parameters
    ----------
    n_total : int
        Samples (equilibria or trajectories) stored, failed ones included.
    n_used : int
        Samples that are usable (not excluded).
    excluded : tuple of int, default=()
        Indices of the excluded samples (as far as the writer records them).
    reasons : dict, default={}
        Reason -> number of samples excluded for it.
    details : dict, default={}
        The writer's own JSON-able entries (e.g. ``errors``, ``failures``, ``imports``).
    """

    n_total: int
    n_used: int
    excluded: tuple = ()
    reasons: dict = field(default_factory=dict)
    details: dict = field(default_factory=dict)

    @property
    def n_excluded(self) -> int:
        """Samples excluded, ``n_total - n_used``."""
        return self.n_total - self.n_used

    @classmethod
    def from_reasons(cls, reasons, key: Callable[[str], str] = str, **details) -> "Counts":
        """Counts of samples with one reason each (``""``: used).

        Parameters
        ----------
        reasons : sequence of str
            Per sample, why it is excluded, or ``""``.
        key : callable, default=str
            Reason -> the category it is tallied under.
        **details
            Stored as :attr:`details`.

        Returns
        -------
        Counts
        """
        reasons = [str(r) for r in reasons]
        excluded = tuple(i for i, r in enumerate(reasons) if r)
        tally: dict[str, int] = {}
        for r in reasons:
            if r:
                tally[key(r)] = tally.get(key(r), 0) + 1
        return cls(len(reasons), len(reasons) - len(excluded), excluded, tally, details)

    @classmethod
    def from_dict(cls, d: dict | None) -> "Counts":
        """Read a ``counts`` attribute, of this layout or of the files of older versions (an
        import's ``{"n_total", "imports"}``; entries missing are taken as nothing excluded).

        Parameters
        ----------
        d : dict or None

        Returns
        -------
        Counts
        """
        d = dict(d or {})
        excluded = tuple(int(i) for i in d.get("excluded", ()))
        n_total = int(d.get("n_total", 0))
        n_used = int(d.get("n_used", n_total - int(d.get("n_excluded", len(excluded)))))
        details = {k: v for k, v in d.items() if k not in _COUNT_KEYS}
        return cls(n_total, n_used, excluded, dict(d.get("reasons", {})), details)

    def to_dict(self) -> dict:
        """The stored layout (JSON-able)."""
        return {"n_total": int(self.n_total), "n_used": int(self.n_used), "n_excluded": int(self.n_excluded),
                "excluded": [int(i) for i in self.excluded], "reasons": dict(self.reasons), **self.details}


def write_equilibria(path, u, x, counts: Counts, attrs: dict, converged=None, residual=None) -> None:
    """Write a D2 file (atomically) with its :class:`Counts`.

    Parameters
    ----------
    path : path-like
    u : array (N, n_u)
        Constant commands (the plant's input units).
    x : array (N, n_x)
        Equilibria; NaN rows for samples that failed.
    counts : Counts
    attrs : dict
        The other attributes (JSON-able).
    converged : bool array (N,), optional
    residual : array (N,), optional
    """
    write_equilibria_file(path, u, x, dict(attrs, counts=counts.to_dict()), converged=converged, residual=residual)


def write_trajectories(path, x, u, dt: float, counts: Counts, attrs: dict, converged=None, residual=None) -> None:
    """Write a D1 file (atomically) with its :class:`Counts`.

    Parameters
    ----------
    path : path-like
    x : array (n_traj, T, n_x)
        States; a failed trajectory is NaN from its first failed sample on.
    u : array (n_traj, T, n_u)
        Commands (the plant's input units).
    dt : float
        Sample period (s).
    counts : Counts
    attrs : dict
        The other attributes (JSON-able).
    converged : bool array (n_traj, T), optional
    residual : array (n_traj, T), optional
    """
    write_trajectories_file(path, x, u, dt, dict(attrs, counts=counts.to_dict()), converged=converged,
                            residual=residual)


def read_job_attrs(path) -> tuple[str, Counts]:
    """The hash of the job that wrote ``path`` and its counts.

    Parameters
    ----------
    path : path-like
        A data-set file.

    Returns
    -------
    (str, Counts)
        The ``job`` attribute (files of older versions: ``generation``), or
        ``"<not written by anchortools>"`` / ``"<unreadable>"``; the :class:`Counts` (empty
        when unreadable).
    """
    try:
        with h5py.File(path, "r") as f:
            raw = f.attrs.get("job", f.attrs.get("generation"))
            counts = f.attrs.get("counts")
            job = json.loads(raw) if raw is not None else "<not written by anchortools>"
            return job, Counts.from_dict(json.loads(counts) if counts is not None else None)
    except (OSError, ValueError, TypeError):
        return "<unreadable>", Counts(0, 0)


# ---------------------------------------------------------------------------- reading
def _open(path: Path):
    if not path.exists():
        raise FileNotFoundError(f"{path}: file not found")
    if not path.is_file():
        raise ValueError(f"{path}: not a regular file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 file (corrupt, truncated or another format): {exc}") from None


def _read_array(path: Path, f, name: str) -> np.ndarray:
    try:
        obj = f[name]
        if not hasattr(obj, "dtype"):
            raise ValueError(f"{path}: {name!r} is a group, expected a numeric dataset")
        arr = obj[()]
    except (OSError, KeyError, RuntimeError) as exc:
        raise ValueError(f"{path}: cannot read dataset {name!r} (file corrupt or truncated?): {exc}") from None
    arr = np.asarray(arr)
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{path}: dataset {name!r} has non-numeric dtype {arr.dtype}")
    return arr.astype(float)


def _find(path: Path, f, names: tuple[str, ...], what: str) -> tuple[str, np.ndarray]:
    try:
        keys = list(f.keys())
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"{path}: cannot list the file's contents (corrupt or truncated?): {exc}") from None
    for name in names:
        if name in keys:
            return name, _read_array(path, f, name)
    raise ValueError(
        f"{path}: no {what} dataset (looked for {', '.join(repr(n) for n in names)}; the file holds "
        f"{keys or 'nothing'}): not a data-set file in the anchortools/artifact layout"
    )


def _read_attrs(path: Path, f) -> tuple[bool, dict]:
    """(written by anchortools?, attributes); our JSON attributes are decoded."""
    try:
        raw = {k: f.attrs[k] for k in f.attrs.keys()}
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"{path}: cannot read the file's attributes (corrupt?): {exc}") from None

    def text(v):
        return v.decode() if isinstance(v, bytes) else v

    ours = text(raw.get("format")) == FORMAT
    out = {}
    for key, value in raw.items():
        value = text(value)
        if ours and key in _JSON_ATTRS:
            try:
                out[key] = json.loads(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{path}: attribute {key!r} is not valid JSON ({exc})") from None
        elif isinstance(value, np.ndarray):
            out[key] = value.tolist()
        elif isinstance(value, np.generic):
            out[key] = value.item()
        else:
            out[key] = value
    return ours, out


def _read_dt(path: Path, f, attrs: dict) -> tuple[float, bool]:
    """(dt, taken from the file?)."""
    if "dt" in f:
        arr = _read_array(path, f, "dt").reshape(-1)
        if arr.size != 1:
            raise ValueError(f"{path}: 'dt' must be a scalar, got {arr.size} values")
        dt = float(arr[0])
    elif "dt" in attrs:
        dt = float(np.asarray(attrs["dt"]).reshape(-1)[0])
    else:
        return DEFAULT_DT, False
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"{path}: 'dt' = {dt!r} is not a positive sample period")
    return dt, True


def read_equilibria_file(path, n_x: int | None = None, n_u: int | None = None):
    """Read a D2 file, ours or the authors'.

    Parameters
    ----------
    path : path-like
    n_x, n_u : int, optional
        Expected dimensions, used to resolve the rare shapes that are consistent with both the
        row-major and the MATLAB (transposed) layout.

    Returns
    -------
    u : array (N, n_u)
    x : array (N, n_x), NaN rows where a sample failed
    info : dict
        ``names`` (datasets used), ``transposed`` (bool), ``ours`` (written by anchortools),
        ``attrs`` (decoded attributes), ``datasets`` (name -> shape of every dataset).
    """
    path = Path(path)
    with _open(path) as f:
        ours, attrs = _read_attrs(path, f)
        xname, x = _find(path, f, ("D2_states", "states"), "state")
        uname, u = _find(path, f, ("D2_inputs", "inputs"), "input")
        shapes = _shapes(path, f)
    if x.ndim != 2 or u.ndim != 2:
        raise ValueError(f"{path}: D2 needs 2-D states and inputs, got {xname} {x.shape} and {uname} {u.shape}")
    direct = x.shape[0] == u.shape[0]
    transposed = x.shape[1] == u.shape[1]
    if direct and transposed:
        # Square ambiguity: prefer the reading that matches the expected widths.
        if (n_x is not None and x.shape[0] == n_x and x.shape[1] != n_x) or (
            n_u is not None and u.shape[0] == n_u and u.shape[1] != n_u
        ):
            direct = False
        else:
            transposed = False
    if direct:
        flip = False
    elif transposed:
        flip = True
        x, u = x.T, u.T
    else:
        raise ValueError(
            f"{path}: {xname} {x.shape} and {uname} {u.shape} do not describe the same samples "
            f"(expected (N, n_x) and (N, n_u), or MATLAB-style (n_x, N) and (n_u, N))"
        )
    info = {"names": [uname, xname], "transposed": flip, "ours": ours, "attrs": attrs, "datasets": shapes}
    return np.ascontiguousarray(u), np.ascontiguousarray(x), info


def read_trajectories_file(path, n_x: int | None = None, n_u: int | None = None):
    """Read a D1 file, ours or the authors'.

    Parameters
    ----------
    path : path-like
    n_x, n_u : int, optional
        Expected dimensions, to resolve shapes consistent with both layouts.

    Returns
    -------
    x : array (n_traj, T, n_x)
    u : array (n_traj, T, n_u)
    dt : float
        Sample period (s); :data:`DEFAULT_DT` if the file has none.
    info : dict
        As for :func:`read_equilibria_file`, plus ``dt_in_file`` (bool).
    """
    path = Path(path)
    with _open(path) as f:
        ours, attrs = _read_attrs(path, f)
        xname, x = _find(path, f, ("D1_states", "states"), "state")
        uname, u = _find(path, f, ("D1_inputs", "inputs"), "input")
        dt, dt_in_file = _read_dt(path, f, attrs)
        shapes = _shapes(path, f)
    if x.ndim == 2 and u.ndim == 2:  # a single trajectory, (T, n) or MATLAB (n, T)
        x, u = x[None], u[None]
        single = True
    else:
        single = False
    if x.ndim != 3 or u.ndim != 3:
        raise ValueError(f"{path}: D1 needs 3-D states and inputs, got {xname} {x.shape} and {uname} {u.shape}")
    if single:
        direct = x.shape[1] == u.shape[1]
        transposed = x.shape[2] == u.shape[2]
    else:
        direct = x.shape[:2] == u.shape[:2]
        transposed = x.shape[1:] == u.shape[1:]
    if direct and transposed:
        last_x, last_u = x.shape[-1], u.shape[-1]
        first_x = x.shape[1] if single else x.shape[0]
        if (n_x is not None and last_x != n_x and first_x == n_x) or (n_u is not None and last_u != n_u):
            direct = False
        else:
            transposed = False
    if direct:
        flip = False
    elif transposed:
        flip = True
        if single:  # (1, n, T) -> (1, T, n)
            x, u = np.swapaxes(x, 1, 2), np.swapaxes(u, 1, 2)
        else:  # (n, T, n_traj) -> (n_traj, T, n)
            x, u = x.transpose(2, 1, 0), u.transpose(2, 1, 0)
    else:
        raise ValueError(
            f"{path}: {xname} {x.shape} and {uname} {u.shape} do not describe the same trajectories "
            f"(expected (n_traj, T, n_x) and (n_traj, T, n_u), or MATLAB-style (n_x, T, n_traj) and (n_u, T, n_traj))"
        )
    info = {"names": [uname, xname], "transposed": flip, "ours": ours, "attrs": attrs, "datasets": shapes,
            "dt_in_file": dt_in_file}
    return np.ascontiguousarray(x), np.ascontiguousarray(u), dt, info


def _shapes(path: Path, f) -> dict:
    out = {}
    try:
        for key in f.keys():
            obj = f[key]
            out[key] = list(obj.shape) if hasattr(obj, "shape") else "group"
    except (OSError, RuntimeError) as exc:
        raise ValueError(f"{path}: cannot list the file's datasets (corrupt?): {exc}") from None
    return out


# ---------------------------------------------------------------------------- the data set
@dataclass(frozen=True, eq=False)
class Dataset:
    """A loaded data set: D2 equilibria, D1 training and OOD test trajectories.

    Parameters
    ----------
    equilibria : Equilibria
        D2 (non-converged samples excluded and counted).
    train : Trajectories
        D1 training trajectories (non-finite ones excluded and counted).
    test : Trajectories
        D1 OOD test trajectories.
    layout : StateLayout
        Structure of the state vector (stored, or assumed: see ``metadata["assumptions"]``).
    metadata : dict
        ``source`` ("anchortools" or "external"), ``files`` (per file: datasets and shapes,
        names used, transposed or not, counts), ``assumptions`` (list of str), and for our
        files ``parameters``, ``seeds``, ``plant``, ``versions``, ``generation``, ``counts``;
        ``trajectories``: ``{"train": [...], "test": [...]}``, the per-trajectory dicts of the D1
        files' ``waveforms`` attribute aligned with the kept trajectories (None for a file without it).
    path : Path or None, default=None
        The directory it was read from.
    """

    equilibria: Equilibria
    train: Trajectories
    test: Trajectories
    layout: StateLayout
    metadata: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def dt(self) -> float:
        return self.train.dt

    def input_warnings(self) -> list[str]:
        """Inputs beyond the bounds the data set was generated with (``parameters.preset``:
        ``u_max`` for D2, ``train_inputs.u_max`` and ``test_inputs.u_max`` for D1), one line
        each; empty when they are within them or when the file states no bounds (e.g. the
        authors' files).

        Returns
        -------
        list of str
        """
        params = self.metadata.get("parameters")
        preset = params.get("preset") if isinstance(params, dict) else None
        if not isinstance(preset, dict):
            return []
        out = []
        for what, part, bound in (("D2", self.equilibria, preset.get("u_max")),
                                  ("train", self.train, (preset.get("train_inputs") or {}).get("u_max")),
                                  ("test", self.test, (preset.get("test_inputs") or {}).get("u_max"))):
            if not isinstance(bound, (int, float)) or isinstance(bound, bool) or not bound > 0 or part.u.size == 0:
                continue
            peak = float(np.max(np.abs(part.u)))
            if peak > bound * (1 + 1e-6):
                out.append(f"{what} inputs reach |u| = {peak:.6g} m, {peak / bound:.3g}x the bound {bound:g} m "
                           "they were generated with")
        return out

    def summary(self) -> str:
        """Short human-readable description (what ``anchortools data info`` prints)."""
        return describe(self)


def _layout_for(n_x: int, stored: dict | None, assumptions: list, path: Path) -> StateLayout:
    if stored is not None:
        try:
            layout = StateLayout.from_dict(stored)
        except ValueError as exc:
            raise ValueError(f"{path}: attribute 'layout' is not a valid StateLayout: {exc}") from None
        if layout.n_x != n_x:
            raise ValueError(f"{path}: stored layout has n_x={layout.n_x} but the states have {n_x} entries")
        return layout
    if n_x == 144:
        assumptions.append(
            f"no state layout stored: assumed StateLayout.cosserat(6, {DEFAULT_ARM_LENGTH}) for the "
            f"144-dimensional states (6 points x [p, R, n, m, q, omega], as the paper describes)"
        )
        return StateLayout.cosserat(6, DEFAULT_ARM_LENGTH)
    assumptions.append(f"no state layout stored: assumed a flat layout of {n_x} states")
    return StateLayout.flat(n_x)


def load_dataset(directory) -> Dataset:
    """Read a data-set directory written by :func:`anchortools.generate_dataset` or by the
    paper authors (see the module docstring for the accepted layouts).

    Parameters
    ----------
    directory : path-like
        Holds ``D2_dataset.h5``, ``D1_train.h5`` and ``D1_test.h5``.

    Returns
    -------
    Dataset

    Raises
    ------
    FileNotFoundError
        The directory or one of the three files does not exist.
    ValueError
        A file is corrupt, truncated, not HDF5, lacks the expected datasets, has inconsistent
        shapes, or the files do not belong together.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: data-set directory not found")
    missing = [n for n in (FILE_D2, FILE_TRAIN, FILE_TEST) if not (directory / n).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{directory}: missing data-set file(s) {', '.join(missing)} (a data set needs "
            f"{FILE_D2}, {FILE_TRAIN} and {FILE_TEST})"
        )
    u2, x2, info2 = read_equilibria_file(directory / FILE_D2)
    n_x, n_u = x2.shape[1], u2.shape[1]
    xtr, utr, dttr, infotr = read_trajectories_file(directory / FILE_TRAIN, n_x=n_x, n_u=n_u)
    xte, ute, dtte, infote = read_trajectories_file(directory / FILE_TEST, n_x=n_x, n_u=n_u)
    for name, x, u in ((FILE_TRAIN, xtr, utr), (FILE_TEST, xte, ute)):
        if x.shape[2] != n_x or u.shape[2] != n_u:
            raise ValueError(
                f"{directory / name}: states/inputs have n_x={x.shape[2]}, n_u={u.shape[2]} but "
                f"{FILE_D2} has n_x={n_x}, n_u={n_u}"
            )
    if dttr != dtte:
        raise ValueError(f"{directory}: {FILE_TRAIN} has dt={dttr} s but {FILE_TEST} has dt={dtte} s")

    infos = {FILE_D2: info2, FILE_TRAIN: infotr, FILE_TEST: infote}
    ours = [i["ours"] for i in infos.values()]
    assumptions: list[str] = []
    metadata: dict = {}
    if all(ours):
        gens = {n: i["attrs"].get("generation") for n, i in infos.items()}
        if len({json.dumps(g, sort_keys=True) for g in gens.values()}) > 1:
            raise ValueError(
                f"{directory}: the three files come from different generations ({gens}); "
                f"regenerate the data set rather than mixing files"
            )
        a2 = info2["attrs"]
        metadata.update({k: a2[k] for k in ("parameters", "seeds", "plant", "versions", "generation") if k in a2})
        metadata["source"] = "anchortools"
        metadata["counts"] = {n: i["attrs"].get("counts", {}) for n, i in infos.items()}
        stored_layout = a2.get("layout")
    else:
        metadata["source"] = "external" if not any(ours) else "mixed"
        if any(ours):
            assumptions.append("some files were written by anchortools and some not; only the data are used")
        stored_layout = None
    for name, info in infos.items():
        if info["transposed"]:
            assumptions.append(f"{name}: arrays stored MATLAB-style (transposed); read transposed")
    if not infotr["dt_in_file"] or not infote["dt_in_file"]:
        assumptions.append(f"no 'dt' in a D1 file: assumed dt = {DEFAULT_DT} s")
    layout = _layout_for(n_x, stored_layout, assumptions, directory / FILE_D2)

    try:
        equilibria = Equilibria(u2, x2)
    except ValueError as exc:
        raise ValueError(f"{directory / FILE_D2}: {exc}") from None
    try:
        train = Trajectories(xtr, utr, dttr, layout)
    except ValueError as exc:
        raise ValueError(f"{directory / FILE_TRAIN}: {exc}") from None
    try:
        test = Trajectories(xte, ute, dtte, layout)
    except ValueError as exc:
        raise ValueError(f"{directory / FILE_TEST}: {exc}") from None
    metadata["files"] = {
        FILE_D2: _file_summary(info2, equilibria),
        FILE_TRAIN: _file_summary(infotr, train),
        FILE_TEST: _file_summary(infote, test),
    }
    metadata["trajectories"] = {
        "train": _kept_labels(infotr, train, directory / FILE_TRAIN),
        "test": _kept_labels(infote, test, directory / FILE_TEST),
    }
    metadata["dt"] = dttr
    metadata["layout"] = layout.to_dict()
    metadata["assumptions"] = assumptions
    return Dataset(equilibria, train, test, layout, metadata, directory)


def _kept_labels(info: dict, container: Trajectories, path: Path) -> list[dict] | None:
    """The ``waveforms`` attribute's per-trajectory dicts of the trajectories kept after
    exclusion (aligned with ``container.x``), or None when the file has none."""
    labels = info["attrs"].get("waveforms") if info["ours"] else None
    if labels is None:
        return None
    if not isinstance(labels, list) or len(labels) != container.n_total or not all(isinstance(d, dict)
                                                                                   for d in labels):
        raise ValueError(f"{path}: attribute 'waveforms' must be a list of {container.n_total} dicts, one per "
                         "stored trajectory")
    excluded = set(container.excluded)
    return [d for i, d in enumerate(labels) if i not in excluded]


def _file_summary(info: dict, container) -> dict:
    out = {
        "datasets": info["datasets"],
        "names": info["names"],
        "transposed": info["transposed"],
        "written_by_anchortools": info["ours"],
        "n_total": container.n_total,
        "n_used": len(container),
        "excluded": list(container.excluded),
    }
    if not info["ours"] and info["attrs"]:
        out["attrs"] = {k: (v if isinstance(v, (int, float, str, bool, list)) else str(v))
                        for k, v in info["attrs"].items()}
    return out


def describe(ds: Dataset) -> str:
    """Multi-line description of a loaded :class:`Dataset`."""
    md = ds.metadata
    lines = [f"data set: {ds.path}", f"source: {md.get('source', '?')}"]
    counts = md.get("counts", {})
    for name, part in ((FILE_D2, ds.equilibria), (FILE_TRAIN, ds.train), (FILE_TEST, ds.test)):
        f = md["files"][name]
        shapes = ", ".join(f"{k} {tuple(v) if isinstance(v, list) else v}" for k, v in f["datasets"].items())
        lines.append(f"{name}: {shapes}{' (MATLAB-style, transposed)' if f['transposed'] else ''}")
        what = "equilibria" if name == FILE_D2 else "trajectories"
        line = f"  used {part.count_text()} {what}, excluded {part.n_excluded}"
        if part.excluded:
            shown = list(part.excluded[:10])
            line += f" (indices {shown}{' ...' if part.n_excluded > 10 else ''})"
        lines.append(line)
        c = counts.get(name) or {}
        if c.get("reasons"):
            lines.append(f"  failures: {c['reasons']}")
    lines.append(f"dt: {ds.dt} s, T = {ds.train.n_steps} (train), {ds.test.n_steps} (test)")
    lay = ds.layout
    fields = ", ".join(f"{k}({v})" for k, v in lay.fields.items()) or "flat"
    lines.append(f"layout: n_x={lay.n_x}, {lay.n_points} points x [{fields}], "
                 f"arc length {list(lay.arc_length) if lay.arc_length else '-'}")
    if "parameters" in md:
        lines.extend(_describe_parameters(md["parameters"]))
    seeds = md.get("seeds")
    if isinstance(seeds, dict) and "master" in seeds:
        lines.append(f"seeds: master {seeds['master']}; per sample {seeds.get('derivation', '?')}")
    elif seeds is not None:
        lines.append("seeds: " + json.dumps(seeds, sort_keys=True))
    plant = md.get("plant")
    if isinstance(plant, dict) and "name" in plant:
        lines.append(f"plant: {plant['name']} ({plant.get('class', '?')}), n_x {plant.get('n_x')}, "
                     f"n_u {plant.get('n_u')}, dt {plant.get('dt')} s, factory "
                     f"{json.dumps(plant.get('factory'), sort_keys=True)}")
        if plant.get("param_names") and plant.get("param_vector"):
            pairs = ", ".join(f"{n}={v:.6g}" for n, v in zip(plant["param_names"], plant["param_vector"]))
            lines.append(f"plant parameters: {pairs}")
    elif plant is not None:
        lines.append("plant: " + json.dumps(plant, sort_keys=True))
    if "versions" in md:
        lines.append("versions: " + ", ".join(f"{k} {v}" for k, v in sorted(md["versions"].items())))
    for a in md.get("assumptions", []):
        lines.append(f"assumption: {a}")
    lines.extend(f"WARNING: {w}" for w in ds.input_warnings())
    return "\n".join(lines)


def _describe_parameters(params: dict) -> list[str]:
    preset = params.get("preset") if isinstance(params, dict) else None
    try:
        lines = [
            f"preset: {preset['name']} (D2 {preset['n_equilibria']} over [-{preset['u_max']}, {preset['u_max']}] m, "
            f"D1 {preset['n_train']} train + {preset['n_test']} test of T = {preset['n_steps']}, dt = {preset['dt']} s, "
            f"{preset['equilibria_per_task']} equilibria per task)"
        ]
        for key in ("train_inputs", "test_inputs"):
            d = preset[key]
            lowpass = f"low-pass tau_f = {d['tau_f']} s" if d["use_lowpass"] else "no low-pass"
            lines.append(
                f"{key.replace('_', ' ')}: a in [{d['amplitude'][0]}, {d['amplitude'][1]}] m, "
                f"f in [{d['frequency'][0]}, {d['frequency'][1]}] Hz, phase in [{d['phase'][0]}, {d['phase'][1]}] "
                f"cycles, waveforms {d['waveforms']}, ramp {d['t_ramp']} s, {lowpass}, saturation {d['u_max']} m"
            )
        return lines
    except (KeyError, TypeError, IndexError):
        return ["parameters: " + json.dumps(params, sort_keys=True)]


def describe_dataset(directory) -> str:
    """Load ``directory`` and describe it (see :meth:`Dataset.summary`).

    Parameters
    ----------
    directory : str or Path
        A data-set directory (ours or the authors'), as :func:`load_dataset` reads it.

    Returns
    -------
    str
    """
    return describe(load_dataset(directory))
