"""Finished stages of a study kept on disk, so that the same command resumes after an
interruption: ``DIR/.stages/<name>.json`` (JSON results) and ``<name>.npz`` (arrays, read
without pickle), each tagged with a key (the fingerprints of the configuration and the data it
was computed from) and valid only for that key. Files are written atomically."""

from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np

from fmu_models.files import atomic_write

from anchortools.core.files import json_safe, write_json

__all__ = ["Stages", "data_fingerprint"]


def data_fingerprint(ds) -> str:
    """16 hex digits of the SHA-256 of a data set's arrays (D2 and both D1 splits).

    Parameters
    ----------
    ds : Dataset

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    for arr in (ds.equilibria.u, ds.equilibria.x, ds.train.x, ds.train.u, ds.test.x, ds.test.u):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


class Stages:
    """Results of finished stages in ``DIR/.stages/<name>.json`` (+ ``.npz`` for arrays),
    valid only for the configuration and data fingerprints they were computed with.

    Parameters
    ----------
    out : Path
        The folder whose ``.stages`` subfolder holds the stages (created).
    key : str
        The fingerprint a stored stage must carry to be reused.
    """

    def __init__(self, out: Path, key: str):
        self.dir = Path(out) / ".stages"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.key = key

    def get(self, name: str):
        """The JSON result of stage ``name`` for this key, or None (missing, stale or unreadable:
        then the stage is recomputed; unreadable with a warning).

        Parameters
        ----------
        name : str
        """
        path = self.dir / f"{name}.json"
        if not path.is_file():
            return None
        try:
            stored = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            warnings.warn(f"{path} does not read back ({exc}); recomputing its stage", RuntimeWarning, stacklevel=2)
            return None
        if not isinstance(stored, dict) or stored.get("key") != self.key or "result" not in stored:
            return None
        return stored["result"]

    def put(self, name: str, result: dict) -> dict:
        """Store ``result`` (JSON-ready) as stage ``name``; returns it as read back.

        Parameters
        ----------
        name : str
        result : dict
        """
        write_json(self.dir / f"{name}.json", {"key": self.key, "result": result})
        return json_safe(result)

    def get_arrays(self, name: str) -> dict | None:
        """The arrays stored by :meth:`put_arrays` for this key, or None (missing, stale or
        unreadable: then the stage is recomputed).

        Parameters
        ----------
        name : str
        """
        path = self.dir / f"{name}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            warnings.warn(f"{path} does not read back ({exc}); recomputing its stage", RuntimeWarning, stacklevel=2)
            return None
        key = arrays.pop("_key", None)
        return arrays if key is not None and str(key) == self.key else None

    def put_arrays(self, name: str, arrays: dict) -> dict:
        """Store ``arrays`` atomically (temporary sibling, then rename), tagged with the key.

        Parameters
        ----------
        name : str
        arrays : dict of str -> ndarray
        """
        with atomic_write(self.dir / f"{name}.npz", what="stage file") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, _key=np.array(self.key), **arrays)
        return dict(arrays)
