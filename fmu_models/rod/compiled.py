"""C code generation and a compile cache for CasADi Functions.

:func:`compiled` generates C for a set of Functions, builds a shared library once per
source hash and loads it with ``casadi.external``. The cache directory is
``$ANCHORTOOLS_CACHE/casadi`` (default ``~/.cache/anchortools/casadi``); each library is
``<prefix>_<sha256[:16]>.so``, keyed by the generated source and the compiler flags, so
different parameter *values* share one build (they are Function inputs) and a change of the
model or of its structure gives a new one. The build writes to a unique temporary file in
the same directory and renames it into place (atomic on POSIX), so concurrent worker
processes may at worst compile the same library twice but never load a half-written one.

If no C compiler is found (or the build fails) the uncompiled Functions are returned, i.e.
CasADi's own virtual machine evaluates them: slower, same results.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

__all__ = ["compiled", "cache_dir", "find_compiler"]

CFLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off")


def cache_dir() -> Path:
    """Directory holding the compiled libraries (created on demand)."""
    root = os.environ.get("ANCHORTOOLS_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "anchortools"
    return base / "casadi"


def find_compiler() -> str | None:
    """Path of the C compiler ($CC, else gcc, else cc), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def _generate(prefix: str, functions) -> str:
    with tempfile.TemporaryDirectory(prefix="anchortools_cg_") as tmp:
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{prefix}.c").read_text()


def library_path(prefix: str, functions) -> tuple[Path, str]:
    """(cache path, generated source) of the library for ``functions``."""
    src = _generate(prefix, functions)
    key = hashlib.sha256((src + "\0" + " ".join(CFLAGS) + "\0" + ca.__version__).encode()).hexdigest()[:16]
    return cache_dir() / f"{prefix}_{key}.so", src


def build(path: Path, src: str, compiler: str) -> None:
    """Compile ``src`` into ``path`` via a temporary file and an atomic rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_c = tempfile.mkstemp(suffix=".c", dir=path.parent, prefix=".build_")
    tmp_so = tmp_c[:-2] + ".so"
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(src)
        proc = subprocess.run([compiler, *CFLAGS, tmp_c, "-o", tmp_so, "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"C compilation of {path.name} failed:\n{proc.stderr[-4000:]}")
        os.replace(tmp_so, path)
    finally:
        for f in (tmp_c, tmp_so):
            try:
                os.unlink(f)
            except FileNotFoundError:
                pass


def compiled(prefix: str, functions, *, required: bool = False) -> tuple[list, bool]:
    """Compiled versions of ``functions`` (same names and signatures).

    Returns ``(functions, is_compiled)``. Without a compiler, or if the build fails and
    ``required`` is False, the input Functions are returned with a warning.

    Parameters
    ----------
    prefix : str
        Name prefix of the cached shared library (its file name also carries a digest of the
        Functions).
    functions : iterable of casadi.Function
        The Functions to generate C code for and compile.
    required : bool, default=False
        Raise ``RuntimeError`` instead of falling back when no compiler exists or the build
        fails.

    Returns
    -------
    functions : list of casadi.Function
        Compiled Functions, or the given ones on fallback.
    is_compiled : bool
    """
    functions = list(functions)
    path, src = library_path(prefix, functions)
    if not path.exists():
        compiler = find_compiler()
        if compiler is None:
            if required:
                raise RuntimeError("no C compiler found (set $CC) for the compiled rod Functions")
            warnings.warn("no C compiler found: the rod model runs in CasADi's virtual machine (slow)", RuntimeWarning, stacklevel=3)
            return functions, False
        try:
            build(path, src, compiler)
        except RuntimeError:
            if required:
                raise
            warnings.warn(f"building {path.name} failed; falling back to CasADi evaluation", RuntimeWarning, stacklevel=3)
            return functions, False
    return [ca.external(f.name(), str(path)) for f in functions], True
