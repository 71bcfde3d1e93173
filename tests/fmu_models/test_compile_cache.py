"""The one compile cache: root, keys and the atomic build shared by the rod and the FMU build."""

from __future__ import annotations

import hashlib

import casadi as ca
import pytest

from fmu_models import compile_cache


def test_root_and_directories_follow_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("ANCHORTOOLS_CACHE", str(tmp_path))
    assert compile_cache.cache_dir("casadi") == tmp_path / "casadi"
    assert compile_cache.cache_dir("fmu_objects") == tmp_path / "fmu_objects"
    monkeypatch.delenv("ANCHORTOOLS_CACHE")
    assert compile_cache.cache_root().parts[-2:] == (".cache", "anchortools")


def test_key_is_the_hash_of_the_parts_and_the_casadi_version():
    want = hashlib.sha256(b"src\0-O2\0" + ca.__version__.encode()).hexdigest()
    assert compile_cache.cache_key("src", "-O2") == want[:16]
    assert compile_cache.cache_key(b"src", "-O2", length=20) == want[:20]


def test_cached_build_is_atomic_and_builds_once(tmp_path):
    calls = []

    def build(tmp):
        calls.append(tmp)
        tmp.write_text("ok")

    path = tmp_path / "d" / "entry.o"
    assert compile_cache.cached_build(path, build) == path and path.read_text() == "ok"
    compile_cache.cached_build(path, build)
    assert len(calls) == 1 and calls[0].parent == path.parent and calls[0].name.startswith(".build_")

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("compiler failed")

    with pytest.raises(RuntimeError, match="compiler failed"):
        compile_cache.cached_build(tmp_path / "d" / "other.o", broken)
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["entry.o"]  # nothing half-written left


def test_a_failing_compiler_command_is_one_clear_error(tmp_path):
    cc = compile_cache.find_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    bad = tmp_path / "bad.c"
    bad.write_text("this is not C\n")
    with pytest.raises(RuntimeError, match="C compilation failed"):
        compile_cache.run_compiler([cc, "-c", bad, "-o", tmp_path / "bad.o"])
