"""Hostile predictor files (issue 13): bounded reading, strict types, no code from the file.

Each test is one measured case of the issue or of the attacker review; every file must be
refused with a FileFormatError that names the file and the field, before anything large is
decompressed and without any exception of another type.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from anchortools import FileFormatError, load_predictor, make_predictor, save_predictor
from anchortools.io.persistence import MAX_JSON_DEPTH, _digest


@pytest.fixture(scope="module")
def saved(linear_data, tmp_path_factory):
    equilibria, train = linear_data
    path = tmp_path_factory.mktemp("attacks") / "good.npz"
    save_predictor(make_predictor("hybrid").fit(train, equilibria), path)
    with np.load(path, allow_pickle=False) as data:
        contents = {k: data[k] for k in data.files}
    return path, json.loads(contents.pop("__header__").tobytes()), contents


def _npy(a) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def _zip(path, members: dict, compression=zipfile.ZIP_STORED):
    """A zip of raw members (name -> bytes), as an attacker writes it."""
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _file(path, header, arrays, resign=True, raw_header=None, extra=None):
    if resign and "sha256" in header:
        header = {**header, "sha256": _digest(header, arrays)}
    text = raw_header if raw_header is not None else json.dumps(header).encode()
    members = {"__header__.npy": _npy(np.frombuffer(text, dtype=np.uint8))}
    members.update({f"{k}.npy": _npy(v) for k, v in arrays.items()})
    members.update(extra or {})
    return _zip(path, members)


def _refused(path, *fragments):
    with pytest.raises(FileFormatError) as info:
        load_predictor(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


def _huge_shape_member(shape) -> bytes:
    """A .npy entry whose header claims ``shape`` but holds 48 bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue() + bytes(48)


# --------------------------------------------------------------------------------- Bad 1
def test_no_casadi_serialisation_is_ever_deserialised(saved, tmp_path, monkeypatch):
    """Bad 1: a CasADi serialisation in the file (which can load a shared library) is refused
    from the zip directory alone; CasADi's deserialiser is never called."""
    import casadi as ca

    _, header, arrays = saved
    called = []
    monkeypatch.setattr(ca.Function, "deserialize", staticmethod(lambda *a: called.append(a)))
    monkeypatch.setattr(ca.Function, "load", staticmethod(lambda *a: called.append(a)))
    blob = np.frombuffer(b"serialized External('evil', 'libevil.so')", dtype=np.uint8)
    h = json.loads(json.dumps(header))
    h["params"]["anchor"] = {"type": "OneStepPrior", "params": {"function": None}}
    h["arrays"] = {k: v for k, v in h["arrays"].items() if not k.startswith("anchor/")} | {"anchor/function": [blob.size]}
    a = {k: v for k, v in arrays.items() if not k.startswith("anchor/")} | {"anchor/function": blob}
    _refused(_file(tmp_path / "external.npz", h, a), "header field 'arrays'", "anchor/op")
    assert not called


# --------------------------------------------------------------------------------- Bad 2
def test_tampered_files_that_loaded_silently_are_refused(saved, tmp_path):
    path, header, arrays = saved

    def case(name, mutate=None, replace=None, drop=None, resign=True):
        h, a = json.loads(json.dumps(header)), dict(arrays)
        if mutate:
            mutate(h)
        a.update(replace or {})
        if drop:
            a.pop(drop)
        return _file(tmp_path / name, h, a, resign=resign)

    # the output width cut to 1 (header updated): refused, not broadcast
    _refused(case("width.npz", lambda h: h["arrays"].update({"residual/coef": [8, 1], "residual/intercept": [1]}),
                  {"residual/coef": np.zeros((8, 1)), "residual/intercept": np.zeros(1)}),
             "'arrays.residual/coef'", "[8, 6]")
    _refused(case("anchor_width.npz", lambda h: h["arrays"].update({"anchor/coef": [2, 1], "anchor/intercept": [1]}),
                  {"anchor/coef": np.zeros((2, 1)), "anchor/intercept": np.zeros(1)}), "'arrays.anchor/coef'")
    # a NaN array left out of the header's list
    _refused(case("nan_unlisted.npz", replace={"extra/nan": np.full(6, np.nan)}), "unlisted ['extra/nan']")
    _refused(case("std.npz", replace={"x_scaler/std": -np.ones(6)}), "'x_scaler/std'", "non-negative")
    # a wrong-size box array (header updated): refused before certificate() could fail
    _refused(case("box.npz", lambda h: h["arrays"].update({"boxes/state_lo": [5]}),
                  {"boxes/state_lo": np.zeros(5)}), "'arrays.boxes/state_lo'")
    _refused(case("arrays_int.npz", lambda h: h.update(arrays=3)), "'arrays': expected an object")
    _refused(case("params_list.npz", lambda h: h.update(params=[1, 2])), "'params': expected an object")
    _refused(case("lift.npz", lambda h: h["params"]["residual"]["params"].update(lift={"name": "hermite", "degree": "3"})),
             "'params.residual.params.lift.degree'")
    # any change without a matching digest: the file was changed after saving
    _refused(case("coef.npz", replace={"residual/coef": arrays["residual/coef"] * 2}, resign=False),
             "header field 'sha256'", "changed after it was saved")
    _refused(case("beta.npz", lambda h: h["params"].update(beta=0.25), resign=False), "'sha256'")


# --------------------------------------------------------------------------- attacker review
def test_a_huge_npy_shape_is_refused_before_any_allocation(saved, tmp_path):
    _, header, arrays = saved
    members = {f"{k}.npy": _npy(v) for k, v in arrays.items()}
    members["residual/coef.npy"] = _huge_shape_member((10**12, 6))
    h = {**header, "sha256": _digest(header, arrays)}
    members["__header__.npy"] = _npy(np.frombuffer(json.dumps(h).encode(), dtype=np.uint8))
    _refused(_zip(tmp_path / "huge_member.npz", members), "array 'residual/coef'", "[1000000000000, 6]")
    # the header claims the huge shape too: refused by the declared model's shapes
    h = json.loads(json.dumps(header))
    h["arrays"]["residual/coef"] = [10**12, 6]
    _refused(_file(tmp_path / "huge_listed.npz", h, arrays, extra={"residual/coef.npy": _huge_shape_member((10**12, 6))}),
             "'arrays.residual/coef'")
    # a huge header member
    _refused(_zip(tmp_path / "huge_header.npz", {"__header__.npy": _huge_shape_member((10**12,))}), "__header__")


def test_deep_nesting_long_integers_and_duplicate_keys_in_the_header(saved, tmp_path):
    _, header, arrays = saved
    text = json.dumps(header)
    deep = text[:-1] + ', "x": ' + "[" * 100_000 + "]" * 100_000 + "}"
    _refused(_file(tmp_path / "deep.npz", header, arrays, raw_header=deep.encode()), "__header__", "nested 100001 deep")
    assert MAX_JSON_DEPTH < 100
    digits = text.replace('"n_x": 6', '"n_x": ' + "1" * 4300)
    _refused(_file(tmp_path / "digits.npz", header, arrays, raw_header=digits.encode()), "__header__", "4300 digits")
    dup = text.replace('"n_x": 6', '"n_x": 6, "n_x": 7')
    _refused(_file(tmp_path / "dup.npz", header, arrays, raw_header=dup.encode()), "'n_x' appears twice")
    _refused(_file(tmp_path / "utf.npz", header, arrays, raw_header=b"\xff\xfe{}"), "__header__", "UTF-8")
    _refused(_file(tmp_path / "list.npz", header, arrays, raw_header=b"[1, 2]"), "__header__", "JSON object")


def test_an_unlisted_entry_is_refused_without_being_decompressed(saved, tmp_path, monkeypatch):
    _, header, arrays = saved
    path = tmp_path / "bomb.npz"
    _file(path, header, arrays)
    with zipfile.ZipFile(path, "a", zipfile.ZIP_DEFLATED) as zf:  # 64 MiB of zeros, about 64 kB on disk
        with zf.open("bomb.npy", "w", force_zip64=True) as fh:
            fh.write(_npy(np.zeros(0))[:128])
            for _ in range(64):
                fh.write(bytes(1 << 20))
    opened = []
    real_open = zipfile.ZipFile.open
    monkeypatch.setattr(zipfile.ZipFile, "open",
                        lambda self, name, *a, **k: opened.append(getattr(name, "filename", name)) or real_open(self, name, *a, **k))
    _refused(path, "unlisted ['bomb']")
    assert opened == ["__header__.npy"]  # only the header was read


@pytest.mark.parametrize("field, value, fragment", [
    ("dt", True, "'dt': expected a positive number"),
    ("dt", "0.1", "'dt'"),
    ("dt", 0, "'dt'"),
    ("n_x", 6.0, "'n_x': expected an integer"),
    ("n_u", True, "'n_u'"),
    ("format_version", 3.0, "'format_version'"),
    ("preset", 3, "'preset'"),
    (("params", "beta"), "0.5", "'params.beta': expected a number"),
    (("params", "enforce_stability"), 1, "'params.enforce_stability': expected true or false"),
    (("params", "clip_x"), "8", "'params.clip_x'"),
    (("params", "bogus"), 1, "'params.bogus'"),
    (("params", "residual", "params", "fit_intercept"), 1, "'params.residual.params.fit_intercept'"),
    (("params", "residual", "params", "lift"), {"name": "identity", "columns": [0.0, 1.0]}, "'params.residual.params.lift.columns'"),
    (("layout", "n_points"), "1", "'layout.n_points'"),
    (("layout", "arc_length"), ["0"], "'layout.arc_length'"),
    (("arrays", "x_scaler/mean"), [6.0], "'arrays.x_scaler/mean'"),
    (("arrays", "x_scaler/mean"), [True] * 6, "'arrays.x_scaler/mean'"),
    ("extra", 1, "'extra'"),
])
def test_lax_coercions_are_refused(saved, tmp_path, field, value, fragment):
    _, header, arrays = saved
    h = json.loads(json.dumps(header))
    node, key = (h, field) if isinstance(field, str) else (h, field[-1])
    if not isinstance(field, str):
        for k in field[:-1]:
            node = node[k]
    node[key] = value
    _refused(_file(tmp_path / "lax.npz", h, arrays), fragment)


def test_array_dtypes_and_layouts_are_strict(saved, tmp_path):
    _, header, arrays = saved
    for what, replacement, fragment in [
        ("float32", arrays["residual/coef"].astype(np.float32), "dtype <f4"),
        ("int", arrays["residual/coef"].astype(np.int64), "dtype <i8"),
        ("complex", arrays["residual/coef"].astype(complex), "dtype <c16"),
        ("strings", np.array(["a"] * 6), "dtype <U1"),
    ]:
        a = {**arrays, "x_scaler/mean" if what == "strings" else "residual/coef": replacement}
        _refused(_file(tmp_path / f"{what}.npz", header, a), fragment)
    # a Fortran-ordered array (as np.save writes a transposed one) is read right, not refused
    a = {**arrays, "residual/coef": np.asfortranarray(arrays["residual/coef"])}
    p = _file(tmp_path / "fortran.npz", header, a)
    assert np.array_equal(load_predictor(p).residual_.coef_, arrays["residual/coef"])


def _version_3_header(header: dict) -> dict:
    """A version 4 header of an anchored predictor in the version 3 structure (components at the top)."""
    h = json.loads(json.dumps(header))
    del h["model"]
    h["format_version"] = 3
    h["anchor"], h["residual"] = h["params"].pop("anchor"), h["params"].pop("residual")
    return h


def test_version_3_files_still_load(saved, tmp_path):
    path, header, arrays = saved
    p = _file(tmp_path / "v3.npz", _version_3_header(header), arrays)
    assert np.array_equal(load_predictor(p).rollout(np.zeros((1, 6)), np.ones((1, 5, 2))),
                          load_predictor(path).rollout(np.zeros((1, 6)), np.ones((1, 5, 2))))


def test_version_2_files_without_a_digest_are_refused_unless_allowed(saved, tmp_path):
    path, header, arrays = saved
    h = {k: v for k, v in _version_3_header(header).items() if k != "sha256"} | {"format_version": 2}
    p = _file(tmp_path / "v2.npz", h, arrays, resign=False)
    _refused(p, "allow_legacy=True")
    assert np.array_equal(load_predictor(p, allow_legacy=True).residual_.coef_, load_predictor(path).residual_.coef_)
    h3 = {k: v for k, v in header.items() if k != "sha256"}
    _refused(_file(tmp_path / "v3_no_digest.npz", h3, arrays, resign=False), "'sha256'")


# ---------------------------------------------------------------------------- authenticity (keyed HMAC)
KEY = b"0123456789abcdef-secret"


def test_a_keyed_file_loads_only_with_its_key(linear_data, tmp_path, monkeypatch):
    equilibria, train = linear_data
    p = make_predictor("hybrid").fit(train, equilibria)
    save_predictor(p, tmp_path / "signed.npz", key=KEY)
    save_predictor(p, tmp_path / "plain.npz")
    x0, u = train.x[:, 0], train.u[:, :-1]
    np.testing.assert_array_equal(load_predictor(tmp_path / "signed.npz", key=KEY).rollout(x0, u), p.rollout(x0, u))
    # without a key configured both load (the digest still refuses accidental changes)
    load_predictor(tmp_path / "signed.npz")
    load_predictor(tmp_path / "plain.npz")
    with pytest.raises(FileFormatError, match="not saved with the configured model key"):
        load_predictor(tmp_path / "signed.npz", key=b"another key, 16 bytes+")
    with pytest.raises(FileFormatError, match="no HMAC, but a model key is configured"):
        load_predictor(tmp_path / "plain.npz", key=KEY)
    # the key from the environment, or from a file
    monkeypatch.setenv("ANCHORTOOLS_MODEL_KEY", KEY.decode())
    load_predictor(tmp_path / "signed.npz")
    with pytest.raises(FileFormatError, match="no HMAC"):
        load_predictor(tmp_path / "plain.npz")
    monkeypatch.delenv("ANCHORTOOLS_MODEL_KEY")
    (tmp_path / "key").write_bytes(KEY)
    monkeypatch.setenv("ANCHORTOOLS_MODEL_KEY_FILE", str(tmp_path / "key"))
    load_predictor(tmp_path / "signed.npz")
    with pytest.raises(ValueError, match="at least 16"):
        save_predictor(p, tmp_path / "x.npz", key=b"short")


def test_an_attacker_who_recomputes_the_digest_is_caught_by_the_hmac(linear_data, tmp_path):
    """Changing a coefficient and recomputing the SHA-256 passes the digest check, not the HMAC."""
    equilibria, train = linear_data
    save_predictor(make_predictor("hybrid").fit(train, equilibria), tmp_path / "signed.npz", key=KEY)
    with np.load(tmp_path / "signed.npz", allow_pickle=False) as data:
        contents = {k: data[k] for k in data.files}
    header = json.loads(contents.pop("__header__").tobytes())
    contents["residual/coef"] = contents["residual/coef"] * 1.01
    forged = _file(tmp_path / "forged.npz", header, contents)  # a fresh sha256, the old hmac
    load_predictor(forged)  # no key configured: only the digest is checked, and it matches
    with pytest.raises(FileFormatError, match="hmac_sha256"):
        load_predictor(forged, key=KEY)
    stripped = _file(tmp_path / "stripped.npz", {k: v for k, v in header.items() if k != "hmac_sha256"}, contents)
    with pytest.raises(FileFormatError, match="no HMAC"):
        load_predictor(stripped, key=KEY)
