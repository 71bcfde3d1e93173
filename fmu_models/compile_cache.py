"""The one on-disk compile cache and C compiler policy of :mod:`fmu_models`.

Both users of a C compiler go through this module: the compiled CasADi Functions of the rod
(:mod:`fmu_models.rod.compiled`, shared libraries under ``<root>/casadi``) and the FMU build
(:mod:`fmu_models.packaging.build`, the object file of the generated CasADi source under
``<root>/fmu_objects``). ``<root>`` is ``$ANCHORTOOLS_CACHE``, default ``~/.cache/anchortools``.

An entry is named by :func:`cache_key`, a SHA-256 of everything that determines it (source
text, compiler command and flags, CasADi version), so a change of any gives a new entry and
different parameter *values* (Function inputs) share one. :func:`cached_build` compiles into a
unique temporary file in the cache directory and renames it into place (atomic on POSIX), so
concurrent processes may at worst compile the same entry twice but never use a half-written one.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

__all__ = ["cache_root", "cache_dir", "find_compiler", "cache_key", "cached_build", "run_compiler"]


def cache_root() -> Path:
    """``$ANCHORTOOLS_CACHE``, default ``~/.cache/anchortools``."""
    root = os.environ.get("ANCHORTOOLS_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "anchortools"


def cache_dir(kind: str) -> Path:
    """Directory of one kind of cached build (``"casadi"``, ``"fmu_objects"``); not created here.

    Parameters
    ----------
    kind : str
        Subdirectory of :func:`cache_root`: ``"casadi"`` (rod shared libraries) or
        ``"fmu_objects"`` (FMU object files).

    Returns
    -------
    Path
        ``cache_root() / kind``.
    """
    return cache_root() / kind


def find_compiler() -> str | None:
    """Path of the C compiler: ``$CC``, else ``gcc``, else ``cc``; None if there is none."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def cache_key(*parts: bytes | str, length: int = 16) -> str:
    """Hex SHA-256 prefix of ``parts`` joined by NUL bytes, followed by the CasADi version.

    Parameters
    ----------
    *parts : bytes or str
        Everything that determines the entry (source text, compiler command, flags); ``str``
        is UTF-8 encoded. ``casadi.__version__`` is hashed as a last part.
    length : int
        Number of hex digits kept (default 16, i.e. 64 bits).

    Returns
    -------
    str
        The first ``length`` hex digits of the SHA-256 digest.
    """
    data = b"\0".join(p.encode() if isinstance(p, str) else p for p in (*parts, ca.__version__))
    return hashlib.sha256(data).hexdigest()[:length]


def run_compiler(cmd, cwd=None) -> None:
    """Run a compiler command; a failure raises RuntimeError with the command and its stderr.

    Parameters
    ----------
    cmd : sequence of str or Path
        The command line, compiler first; each item is converted with ``str``.
    cwd : str or Path, optional
        Working directory of the compiler (default: the current one).

    Raises
    ------
    RuntimeError
        On a non-zero exit status; the message holds the command and the last 6000
        characters of its stderr.
    """
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"C compilation failed: {' '.join(map(str, cmd))}\n{proc.stderr[-6000:]}")


#: Age (s) after which a temporary build file is taken as left by a killed build.
STALE_BUILD_AGE = 24 * 3600


def _remove_stale_builds(folder: Path) -> None:
    now = time.time()
    for stale in folder.glob(".build_*"):
        try:
            if now - stale.stat().st_mtime > STALE_BUILD_AGE:
                stale.unlink()
        except OSError:  # removed by another process meanwhile
            pass


def cached_build(path: Path, build) -> Path:
    """``path`` in the cache, built first if missing: ``build(tmp)`` must write the file ``tmp``
    (a unique sibling of ``path``), which is then renamed to ``path``. Returns ``path``.

    Parameters
    ----------
    path : Path or str
        The cache entry (e.g. ``cache_dir("casadi") / f"{cache_key(...)}.so"``); its parent
        directory is created if needed.
    build : callable
        ``build(tmp: Path) -> None``, writes the entry to ``tmp`` (same directory and suffix as
        ``path``). Not called if ``path`` already exists. If it raises, ``tmp`` is removed and
        the exception propagates. Temporary files of killed builds (older than
        :data:`STALE_BUILD_AGE`) are removed first.

    Returns
    -------
    Path
        ``path``, which now exists.
    """
    path = Path(path)
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_builds(path.parent)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix, dir=path.parent, prefix=".build_")
    os.close(fd)
    try:
        build(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
