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
from pathlib import Path

import casadi as ca

__all__ = ["cache_root", "cache_dir", "find_compiler", "cache_key", "cached_build", "run_compiler"]


def cache_root() -> Path:
    """``$ANCHORTOOLS_CACHE``, default ``~/.cache/anchortools``."""
    root = os.environ.get("ANCHORTOOLS_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "anchortools"


def cache_dir(kind: str) -> Path:
    """Directory of one kind of cached build (``"casadi"``, ``"fmu_objects"``); not created here."""
    return cache_root() / kind


def find_compiler() -> str | None:
    """Path of the C compiler: ``$CC``, else ``gcc``, else ``cc``; None if there is none."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def cache_key(*parts: bytes | str, length: int = 16) -> str:
    """Hex SHA-256 prefix of ``parts`` joined by NUL bytes, followed by the CasADi version."""
    data = b"\0".join(p.encode() if isinstance(p, str) else p for p in (*parts, ca.__version__))
    return hashlib.sha256(data).hexdigest()[:length]


def run_compiler(cmd, cwd=None) -> None:
    """Run a compiler command; a failure raises RuntimeError with the command and its stderr."""
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"C compilation failed: {' '.join(map(str, cmd))}\n{proc.stderr[-6000:]}")


def cached_build(path: Path, build) -> Path:
    """``path`` in the cache, built first if missing: ``build(tmp)`` must write the file ``tmp``
    (a unique sibling of ``path``), which is then renamed to ``path``. Returns ``path``."""
    path = Path(path)
    if path.exists():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix, dir=path.parent, prefix=".build_")
    os.close(fd)
    try:
        build(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
