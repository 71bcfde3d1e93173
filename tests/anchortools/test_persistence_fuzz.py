"""Fuzz test of the predictor file reader: every header field and every array of each predictor
kind is mutated; each mutated file must be refused with a FileFormatError naming the file, or
predict exactly as the original did. Never a silent change, never another exception.

Two tamperers: one who edits the file and leaves the digest as it was (every change must be
refused), and one who rewrites the digest to match (``resign``): then a change that still
describes a valid model (another beta, other coefficients) may load, but must load as a
working predictor of the declared sizes; anything inconsistent must still be refused.
"""

from __future__ import annotations

import copy
import io
import json
import time
import zipfile

import numpy as np
import pytest

from anchortools import PRESETS, FileFormatError, load_predictor, make_predictor, save_predictor
from anchortools.io.persistence import _digest

#: Replacement values tried for every header leaf (the original value is skipped), besides
#: deleting it and, for numbers, changing it a little.
VALUES = (None, True, -1, 2.5, 1e300, "0.5", [], {})
DELETE = object()


def _kinds(linear_plant):
    small = {"anchor__hidden_layer_sizes": (4,), "anchor__max_iter": 5}
    phys = {"anchor__function": linear_plant.one_step_function(0.8 * linear_plant.A)}
    return {name: small if name.startswith("neural") else phys if name.startswith("physics") else {} for name in PRESETS}


@pytest.fixture(scope="module")
def originals(linear_plant, linear_data, tmp_path_factory):
    equilibria, train = linear_data
    folder = tmp_path_factory.mktemp("fuzz")
    out = {}
    for name, extra in _kinds(linear_plant).items():
        path = folder / f"{name}.npz"
        save_predictor(make_predictor(name, **extra).fit(train, equilibria), path)
        with np.load(path, allow_pickle=False) as data:
            contents = {k: data[k] for k in data.files}
        header = json.loads(contents.pop("__header__").tobytes())
        out[name] = (header, contents, load_predictor(path))
    return out


def _leaves(obj, path=()):
    """Every (path, value) of a JSON tree, containers included."""
    yield path, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))


def _set(tree, path, value):
    tree = copy.deepcopy(tree)
    node = tree
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return tree


def _group(header, path):
    """What a mutation exercises, so that a part shared by several kinds (the layout, the
    predictor's parameters, the scalers and boxes, a component type) is fuzzed on the first
    kind that has it; None: fuzzed on every kind (the sizes, the version, whole components)."""
    if path[0] == "params" and len(path) > 1 and path[1] in ("anchor", "residual"):
        return (path[1], header["params"][path[1]]["type"]) if len(path) > 2 else None
    if path[0] in ("layout", "params"):
        return path[0]
    if path[0] == "arrays" and len(path) > 1:
        part = path[1].split("/")[0]
        if part in ("anchor", "residual"):
            return part, header["params"][part]["type"]
        return "fixed arrays"
    return None


def _header_mutations(header):
    for path, old in _leaves(header):
        if not path or path == ("sha256",):
            continue
        near = ()
        if isinstance(old, (int, float)) and not isinstance(old, bool):
            near = (old + 1, old * 1.5) if isinstance(old, int) else (old * 1.5,)
        values = (*VALUES, *near, DELETE)
        if path[0] == "arrays" and len(path) == 3:  # a dimension of a listed shape
            values = (-1, 2.5, "6", *near)
        for value in values:
            if value is DELETE and isinstance(path[-1], int):
                continue
            if value is not DELETE and json.dumps(value) == json.dumps(old):
                continue
            yield f"header {'.'.join(map(str, path))} = {'<deleted>' if value is DELETE else repr(value)}", \
                _set(header, path, value), None, _group(header, path)


def _array_mutations(header, contents):
    for name, a in contents.items():
        flat = a.reshape(-1)

        def changed(f, what):
            b = a.copy().reshape(-1)
            f(b)
            return what, b.reshape(a.shape)

        variants = []
        if flat.size:
            if a.dtype.kind == "f":
                variants += [changed(lambda b: b.__setitem__(0, np.nan), "NaN"),
                             changed(lambda b: b.__setitem__(0, np.nextafter(b[0], np.inf)), "+1 ulp")]
            variants += [changed(lambda b: b.__setitem__(0, -b[0] - 1), "negated"),
                         ("float32", a.astype(np.float32)), ("int64" if a.dtype.kind == "f" else "float64",
                                                            a.astype(np.int64 if a.dtype.kind == "f" else float)),
                         ("one fewer", flat[:-1].copy())]
        variants += [("one more", np.append(flat, flat[:1] if flat.size else [0]).astype(a.dtype)),
                     ("2-D", a.reshape(1, -1)), ("absent", None)]
        for what, b in variants:
            arrays = dict(contents)
            if b is None:
                del arrays[name]
            else:
                arrays[name] = b
            # with the header's list left as it was, or updated (when the shape changed)
            for relist in (False, True) if b is None or b.shape != a.shape else (False,):
                h = copy.deepcopy(header)
                if relist:
                    if b is None:
                        h["arrays"].pop(name)
                    else:
                        h["arrays"][name] = list(b.shape)
                yield f"array {name} {what}{' (listed)' if relist else ''}", h, arrays, _group(header, ("arrays", name))
    h = copy.deepcopy(header)
    h["arrays"]["extra/x"] = [3]
    yield "an extra array", h, {**contents, "extra/x": np.zeros(3)}, None
    yield "an unlisted extra array", header, {**contents, "extra/x": np.zeros(3)}, None


_NPY = {}


def _npy(a) -> bytes:
    """The .npy bytes of an array (cached: most arrays of a mutated file are the original ones)."""
    key = id(a)
    if key not in _NPY or _NPY[key][0] is not a:
        buf = io.BytesIO()
        np.lib.format.write_array(buf, np.asanyarray(a), allow_pickle=False)
        _NPY[key] = (a, buf.getvalue())
    return _NPY[key][1]


def _write(path, header, arrays, resign):
    """What np.savez writes (an uncompressed zip of .npy entries), faster."""
    if resign and isinstance(header, dict) and "sha256" in header:
        header = {**header, "sha256": _digest(header, arrays)}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("__header__.npy", _npy(np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)))
        for name, a in arrays.items():
            zf.writestr(f"{name}.npy", _npy(a))


def _same(p, q, x0, u):
    if not np.array_equal(p.rollout(x0, u), q.rollout(x0, u), equal_nan=True):
        return False
    return p.dt_ == q.dt_ and p.layout_ == q.layout_


def test_every_mutation_is_refused_or_changes_nothing(originals, linear_data, tmp_path):
    _, train = linear_data
    x0, u = train.x[:2, 0], train.u[:2, :6]
    t0 = time.perf_counter()
    failures, owner = [], {}
    counts = {"refused": 0, "identical": 0, "valid other model": 0}
    for kind, (header, contents, original) in originals.items():
        mutations = [*_header_mutations(header), *_array_mutations(header, contents)]
        for i, (what, h, arrays, group) in enumerate(mutations):
            if owner.setdefault(group, kind) != kind and group is not None:
                continue
            # a stale digest refuses every change: tried on a third of the changes
            for resign in (False, True) if i % 3 == 0 else (True,):
                path = tmp_path / f"{kind}_{i}_{int(resign)}.npz"
                _write(path, h, contents if arrays is None else arrays, resign)
                try:
                    loaded = load_predictor(path)
                except FileFormatError as exc:
                    if str(path) not in str(exc):
                        failures.append(f"{kind}, {what}: the message does not name the file: {exc}")
                    counts["refused"] += 1
                    continue
                except Exception as exc:  # noqa: BLE001 - the point of the test
                    failures.append(f"{kind}, {what} (resign={resign}): {type(exc).__name__} instead of "
                                    f"FileFormatError: {exc}")
                    continue
                finally:
                    path.unlink()
                try:
                    if _same(loaded, original, x0, u):
                        counts["identical"] += 1
                        continue
                    if not resign:
                        failures.append(f"{kind}, {what}: loaded with a stale digest and predicts differently")
                        continue
                    # a consistent re-signed file of another model: it must be a working predictor
                    x = loaded.rollout(x0, u)
                    assert x.shape == (2, 7, original.n_x_), f"rollout shape {x.shape}"
                    assert (loaded.n_x_, loaded.n_u_) == (original.n_x_, original.n_u_), "other sizes"
                    if not kind.startswith("physics"):
                        loaded.certificate()
                    counts["valid other model"] += 1
                except Exception as exc:  # noqa: BLE001
                    failures.append(f"{kind}, {what} (resign={resign}): loaded, then {type(exc).__name__}: {exc}")
    elapsed = time.perf_counter() - t0
    print(f"fuzz: {sum(counts.values()) + len(failures)} loads in {elapsed:.1f} s: {counts}")
    assert not failures, f"{len(failures)} mutated files were not refused cleanly:\n" + "\n".join(failures[:40])
    assert counts["refused"] > 0.8 * sum(counts.values())
