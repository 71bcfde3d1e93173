"""Results as files: the one JSON converter and the atomic text and JSON writers.

Every file the toolkit writes goes through :func:`fmu_models.files.atomic_write` (a killed job
leaves the old file or the new one, never half of one; a full disk is a one-line error).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np

from fmu_models.files import atomic_write

__all__ = ["json_safe", "stable_repr", "write_json", "write_text"]


def json_safe(obj):
    """Plain-Python copy of ``obj`` for JSON: the one converter of anchortools' results,
    metadata and properties.

    Dataclass instances become dicts of their fields, numpy scalars and arrays numbers and
    lists, tuples lists, paths strings, lifts their spec, other objects their repr (without
    memory addresses, so it is stable between runs), and every non-finite float becomes ``None``
    (JSON has no NaN; a ``None`` in a results file means "failed / undefined", never silently a
    number).

    Parameters
    ----------
    obj : object
        Any result, metadata or property value.

    Returns
    -------
    object
        Nested dicts, lists, str, int, float, bool and None only.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: json_safe(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "to_spec"):  # lifts
        return json_safe(obj.to_spec())
    return stable_repr(obj)  # anything else (e.g. a CasADi Function among parameters) by its description


def stable_repr(obj) -> str:
    """``repr(obj)`` without memory addresses (`` at 0x7f...``).

    Parameters
    ----------
    obj : object
        Any object.

    Returns
    -------
    str
    """
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(obj))


def write_json(path, data) -> None:
    """Write ``json_safe(data)`` atomically (strict JSON: ``allow_nan=False``).

    Parameters
    ----------
    path : str or Path
        Destination file; written through :func:`fmu_models.files.atomic_write` (a full
        disk raises its one-line ``DiskFullError``).
    data : object
        Anything :func:`json_safe` accepts.
    """
    text = json.dumps(json_safe(data), indent=2, allow_nan=False)
    with atomic_write(Path(path), what="JSON file") as tmp:
        tmp.write_text(text)


def write_text(path, text: str, what: str = "file") -> None:
    """Write ``text`` to ``path`` atomically (:func:`fmu_models.files.atomic_write`).

    Parameters
    ----------
    path : str or Path
        Destination file; its folder must exist.
    text : str
        The contents.
    what : str, default="file"
        What is written, for the error messages (a full disk is a one-line ``DiskFullError``).
    """
    with atomic_write(Path(path), what=what) as tmp:
        tmp.write_text(text)
