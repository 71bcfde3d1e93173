"""Versions: the toolkit's own (``__version__``, the one definition the package, saved files and
the CLI read) and those of the software a result was produced with (logged in results files,
data sets and recordings)."""

from __future__ import annotations

import platform
from importlib import metadata

__all__ = ["__version__", "package_versions"]

__version__ = "0.1.0"


def package_versions(*names: str) -> dict:
    """``{name: version}`` for each of ``names``, in that order.

    ``"python"`` is the interpreter's version; any other name is an installed distribution
    (``"scikit-learn"``, ``"rerun_sdk"``, ...), looked up with :func:`importlib.metadata.version`;
    ``None`` when it is not installed.
    """
    out = {}
    for name in names:
        if name == "python":
            out[name] = platform.python_version()
            continue
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
