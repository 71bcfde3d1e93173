"""Compiled CasADi Functions of the rod, built through the one compile cache.

:func:`compiled` generates C for a set of Functions, builds a shared library once per source
(:func:`fmu_models.compile_cache.cached_build`, under ``<cache root>/casadi``) and loads it
with ``casadi.external``. Each library is ``<prefix>_<key>.so``, keyed by the generated source
and the compiler flags, so different parameter *values* share one build (they are Function
inputs) and a change of the model or of its structure gives a new one.

If no C compiler is found (or the build fails) the uncompiled Functions are returned, i.e.
CasADi's own virtual machine evaluates them: slower, same results.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import casadi as ca

from .. import compile_cache

__all__ = ["compiled", "library_path", "CFLAGS"]

#: -ffp-contract=off: no fused multiply-adds, so the compiled Functions round as CasADi's VM does.
CFLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off")


def _generate(prefix: str, functions) -> str:
    with tempfile.TemporaryDirectory(prefix="anchortools_cg_") as tmp:
        cg = ca.CodeGenerator(f"{prefix}.c", {"with_header": False})
        for f in functions:
            cg.add(f)
        cg.generate(tmp + os.sep)
        return (Path(tmp) / f"{prefix}.c").read_text()


def library_path(prefix: str, functions) -> tuple[Path, str]:
    """(cache path, generated source) of the library for ``functions``.

    Parameters
    ----------
    prefix : str
        Name of the generated C file and prefix of the library's file name.
    functions : iterable of casadi.Function
        The Functions to generate C code for (in this order); the path does not depend on
        their input values, only on the generated source.

    Returns
    -------
    path : Path
        ``<cache root>/casadi/<prefix>_<key>.so``, ``key`` = :func:`fmu_models.compile_cache.cache_key`
        of the source and :data:`CFLAGS` (the file need not exist yet).
    source : str
        The generated C source.
    """
    src = _generate(prefix, functions)
    key = compile_cache.cache_key(src, " ".join(CFLAGS))
    return compile_cache.cache_dir("casadi") / f"{prefix}_{key}.so", src


def _build(src: str, compiler: str, out: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="anchortools_cc_") as tmp:
        c_file = Path(tmp) / f"{out.stem}.c"
        c_file.write_text(src)
        compile_cache.run_compiler([compiler, *CFLAGS, c_file, "-o", out, "-lm"])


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
        compiler = compile_cache.find_compiler()
        if compiler is None:
            if required:
                raise RuntimeError("no C compiler found (set $CC) for the compiled rod Functions")
            warnings.warn("no C compiler found: the rod model runs in CasADi's virtual machine (slow)", RuntimeWarning, stacklevel=3)
            return functions, False
        try:
            compile_cache.cached_build(path, lambda tmp: _build(src, compiler, tmp))
        except RuntimeError:
            if required:
                raise
            warnings.warn(f"building {path.name} failed; falling back to CasADi evaluation", RuntimeWarning, stacklevel=3)
            return functions, False
    return [ca.external(f.name(), str(path)) for f in functions], True
