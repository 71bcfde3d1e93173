"""Saving and loading fitted models without pickle.

File format (``.npz``, version 4): a NumPy zip archive read with ``allow_pickle=False``.
The entry ``__header__`` is a uint8 array holding UTF-8 JSON::

    {"format": "anchortools.predictor", "format_version": 4, "anchortools_version": "...",
     "model": "AnchoredPredictor", "preset": "hybrid" or null,
     "params": {"beta": 0.5, ..., "anchor": {"type": "EquilibriumPrior", "params": {...}},
                "residual": {"type": "Residual", "params": {...}}},
     "n_x": 144, "n_u": 3, "dt": 0.03, "layout": {...}, "arrays": {"name": [shape], ...},
     "sha256": "...", "hmac_sha256": "..." (only when saved with a key)}

Any model with the :class:`~anchortools.core.capabilities.SavesArrays` capability that the
toolkit ships (:data:`MODELS`: the anchored predictors, the latent anchored predictor and the
linear and MLP baselines) is
saved this way: its hyper-parameters as JSON (components as ``{"type", "params"}``, lifts as
their spec), its fit as numeric arrays named ``<part>/<field>`` (``x_scaler/mean``,
``anchor/coef``, ...), each listed in the header with its shape. A one-step anchor (a CasADi
Function) is stored as the numeric instruction table of its SX graph, rebuilt from elementary
operations only: CasADi's deserialiser, which can load shared libraries, never sees the file.
Version 3 files (anchored predictors, components at the top of the header) are read as well.

**Integrity and authenticity.** ``sha256`` is the digest of the rest of the header and of every
array (name, dtype, shape, bytes; :func:`_digest`): any accidental change -- a flipped bit, a
truncation, a NaN -- is refused. A digest does not stop someone who can write the file: they can
recompute it. For that, save with a secret key (``key=``, or the environment variable
``ANCHORTOOLS_MODEL_KEY``, or a file named by ``ANCHORTOOLS_MODEL_KEY_FILE``): the header then
carries ``hmac_sha256``, a keyed HMAC-SHA256 of the digest, and whenever a key is configured
:func:`load_predictor` refuses every file without a matching one. Version 2 files have no
digest at all and are refused unless ``allow_legacy=True``. Nothing protects a file from a
holder of the key, and without a key only accidental changes are detected.

Reading is bounded and strict. The zip directory is checked first: every entry must be
listed in the header, and the header's shapes must be the shapes the declared model needs
(model and component types, hyper-parameters, ``n_x``, ``n_u``), all within
:data:`MAX_ARRAY_BYTES`; only then is any array decompressed, each read no further than its
declared size. The header is at most :data:`MAX_HEADER_BYTES` of JSON, nested at most
:data:`MAX_JSON_DEPTH` deep, and every field has one JSON type (no booleans for numbers, no
numbers as strings, integers for integers). Any departure raises :class:`FileFormatError`
naming the file and the field; nothing in the file is ever executed.
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import json
import math
import os
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from fmu_models.files import atomic_write
from fmu_models.layout import StateLayout

from anchortools.core._validation import Optional
from anchortools.core.capabilities import SavesArrays
from anchortools.models.baselines import DMDc, EDMDKoopman, MLPDynamics, N4SID
from anchortools.models.features import lift_from_spec, make_lift
from anchortools.models.latent import LatentAnchoredPredictor
from anchortools.models.predictors import AnchoredPredictor, preset_name
from anchortools.versions import __version__

__all__ = ["FileFormatError", "save_predictor", "load_predictor", "describe_predictor", "model_key", "FORMAT",
           "FORMAT_VERSION", "MODELS"]

FORMAT = "anchortools.predictor"
FORMAT_VERSION = 4
#: Versions read: 3 and 4 (2, which has no digest, only with ``allow_legacy=True``).
READ_VERSIONS = (3, 4)
LEGACY_VERSIONS = (2,)

#: Environment variables that configure the key of :func:`model_key`.
KEY_ENV, KEY_FILE_ENV = "ANCHORTOOLS_MODEL_KEY", "ANCHORTOOLS_MODEL_KEY_FILE"
MIN_KEY_BYTES = 16

#: Bounds checked before anything is decompressed: the header's JSON text, its nesting depth,
#: the digits of a JSON integer, ``n_x`` and ``n_u``, the members of a concatenated lift, and
#: the total size of the arrays (a residual on the arm's quadratic lift is about 13 MB).
MAX_HEADER_BYTES = 1 << 20
MAX_JSON_DEPTH = 32
MAX_INT_DIGITS = 19
MAX_WIDTH = 1_000_000
MAX_LIFTS = 64
MAX_ARRAY_BYTES = 1 << 30

#: The models a file can hold, by the class name its header stores: every shipped estimator
#: with the :class:`~anchortools.core.capabilities.SavesArrays` capability.
MODELS = {cls.__name__: cls for cls in (AnchoredPredictor, LatentAnchoredPredictor, N4SID, DMDc, EDMDKoopman, MLPDynamics)
          if all(callable(getattr(cls, m, None)) for m in ("get_arrays", "array_shapes", "set_arrays"))}


class FileFormatError(ValueError):
    """A file is corrupt, truncated, tampered with, of a foreign format or of an unsupported version."""


def model_key(key=None) -> bytes | None:
    """The secret key of saved models: ``key`` if given, else ``$ANCHORTOOLS_MODEL_KEY`` (UTF-8
    text), else the bytes of the file ``$ANCHORTOOLS_MODEL_KEY_FILE``, else None (no key).

    Parameters
    ----------
    key : bytes, str or None
        An explicit key (at least 16 bytes).

    Returns
    -------
    bytes or None
    """
    if key is None:
        if os.environ.get(KEY_ENV):
            key = os.environ[KEY_ENV]
        elif os.environ.get(KEY_FILE_ENV):
            path = Path(os.environ[KEY_FILE_ENV])
            try:
                key = path.read_bytes()
            except OSError as exc:
                raise ValueError(f"cannot read the model key file {path} (${KEY_FILE_ENV}): {exc.strerror}") from None
        else:
            return None
    key = key.encode() if isinstance(key, str) else bytes(key)
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f"the model key has {len(key)} bytes; use at least {MIN_KEY_BYTES}")
    return key


def _components(cls) -> dict:
    """Parameter name -> {type name: class} of the components a model class takes."""
    return getattr(cls, "_components", {})


def _json_params(estimator, fitted: bool = False) -> dict:
    """Hyper-parameters as JSON values: components as ``{"type", "params"}`` (their fitted
    copies when ``fitted``), lifts as specs, tuples as lists; a CasADi Function (stored among
    the arrays) and a cache directory (a property of this machine) as null."""
    components = _components(type(estimator))
    out = {}
    for key, value in estimator.get_params(deep=False).items():
        if key in components:
            c = getattr(estimator, f"{key}_") if fitted else value
            value = None if c is None else {"type": type(c).__name__, "params": _json_params(c)}
        elif key == "memory" or isinstance(value, ca.Function):
            value = None
        elif key == "lift":
            value = make_lift(value).to_spec()
        elif isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


def describe_predictor(predictor) -> dict:
    """JSON-ready structure of a model: its class, its preset name (or None) and its
    parameters, components included (the parts of the saved header that describe it).

    Parameters
    ----------
    predictor : estimator
        Fitted or unfitted; a fitted one is described by its fitted components.

    Returns
    -------
    dict
        ``{"model", "preset", "params"}``.
    """
    fitted = all(hasattr(predictor, f"{k}_") for k in _components(type(predictor)))
    return {"model": type(predictor).__name__, "preset": preset_name(predictor),
            "params": _json_params(predictor, fitted=fitted and bool(_components(type(predictor))))}


def _digest(header: dict, arrays: dict) -> str:
    """SHA-256 of the header without its ``sha256`` and ``hmac_sha256`` fields (canonical JSON)
    and of every array (name, dtype, shape and C-order bytes, in name order)."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in header.items() if k not in ("sha256", "hmac_sha256")}, sort_keys=True,
                        separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(b"\0" + name.encode() + b"\0" + a.dtype.newbyteorder("<").str.encode()
                 + b"\0" + repr(tuple(a.shape)).encode() + b"\0")
        h.update(np.asarray(a, dtype=a.dtype.newbyteorder("<")).tobytes())
    return h.hexdigest()


def _hmac(key: bytes, digest: str) -> str:
    return hmac.new(key, digest.encode(), hashlib.sha256).hexdigest()


def save_predictor(predictor, path, *, key=None) -> None:
    """Write a fitted model to ``path``, atomically (:func:`fmu_models.files.atomic_write`:
    a temporary file in the same folder, fsync, rename), so an interrupted save never leaves a
    partial file behind.

    Parameters
    ----------
    predictor : estimator with the SavesArrays capability, one of :data:`MODELS`
        Fitted.
    path : str or path
        Destination, conventionally ``*.npz``.
    key : bytes or str, optional
        Secret key for the ``hmac_sha256`` field (default: :func:`model_key`'s environment).

    Raises
    ------
    fmu_models.files.DiskFullError
        If the disk is full (nothing is written).
    """
    name = type(predictor).__name__
    if not isinstance(predictor, SavesArrays) or MODELS.get(name) is not type(predictor):
        raise ValueError(f"save_predictor saves one of {sorted(MODELS)} (models whose fit is a set of arrays), "
                         f"got {name}")
    check_is_fitted(predictor, "n_x_")
    arrays = {k: np.array(v, order="C") for k, v in predictor.get_arrays().items()}
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "anchortools_version": __version__,
        **describe_predictor(predictor),
        "n_x": int(predictor.n_x_),
        "n_u": int(predictor.n_u_),
        "dt": float(predictor.dt_),
        "layout": predictor.layout_.to_dict(),
        "arrays": {k: list(np.shape(v)) for k, v in arrays.items()},
    }
    header["sha256"] = _digest(header, arrays)
    secret = model_key(key)
    if secret is not None:
        header["hmac_sha256"] = _hmac(secret, header["sha256"])
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot save the predictor to {path}: folder {path.parent} does not exist")
    with atomic_write(path, what="the predictor") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)


# ------------------------------------------------------------------------------- reading
class _Bad(Exception):
    """A problem of one field, turned into a FileFormatError naming the file by :func:`_read`."""


def _json_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Bad(f"an integer of {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _json_object(pairs) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise _Bad(f"the key {key!r} appears twice")
        out[key] = value
    return out


def _json_depth(text: str) -> int:
    """Greatest nesting of ``[``/``{`` outside strings (a bound checked before parsing)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _parse_header(raw: bytes) -> dict:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _Bad(f"__header__: not UTF-8 text ({exc})") from None
    depth = _json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise _Bad(f"__header__: JSON nested {depth} deep (at most {MAX_JSON_DEPTH})")
    try:
        header = json.loads(text, parse_int=_json_int, object_pairs_hook=_json_object,
                            parse_constant=lambda c: float(c))
    except _Bad as exc:
        raise _Bad(f"__header__: {exc}") from None
    except (json.JSONDecodeError, RecursionError, ValueError) as exc:
        raise _Bad(f"__header__: not valid JSON ({exc})") from None
    if not isinstance(header, dict):
        raise _Bad(f"__header__: a JSON object expected, got {type(header).__name__}")
    return header


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_name(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "a list",
            dict: "an object", type(None): "null"}.get(type(v), type(v).__name__)


def _require(ok: bool, field: str, expected: str, value) -> None:
    if not ok:
        shown = repr(value) if not isinstance(value, (dict, list)) or len(repr(value)) < 80 else _type_name(value)
        raise _Bad(f"header field {field!r}: expected {expected}, got {shown}")


def _check_lift_spec(spec, field: str, depth: int = 0) -> int:
    """Check a lift spec strictly and return an upper bound of its feature count per lifted
    input width (computed from the spec alone)."""
    _require(isinstance(spec, dict) and isinstance(spec.get("name"), str), field, "a lift spec {\"name\": ...}", spec)
    name = spec["name"]
    allowed = {"identity": {"columns"}, "quadratic": {"columns"}, "hermite": {"degree", "columns"}, "concat": {"lifts"},
               "principal": {"rank", "degree", "columns", "basis"}}
    _require(name in allowed, f"{field}.name", f"one of {sorted(allowed)}", name)
    extra = set(spec) - allowed[name] - {"name"}
    _require(not extra, field, f"only the keys {sorted(allowed[name])} for a {name} lift", sorted(extra))
    if name == "concat":
        lifts = spec.get("lifts")
        _require(isinstance(lifts, list) and 0 < len(lifts) <= MAX_LIFTS and depth < 3, f"{field}.lifts",
                 f"a list of 1..{MAX_LIFTS} lift specs (nested at most 3 deep)", lifts)
        return sum(_check_lift_spec(s, f"{field}.lifts[{i}]", depth + 1) for i, s in enumerate(lifts))
    cols = spec.get("columns")
    _require(cols is None or (isinstance(cols, list) and cols and all(_is_int(c) and 0 <= c < MAX_WIDTH for c in cols)),
             f"{field}.columns", "null or a non-empty list of non-negative integers", cols)
    if name == "hermite":
        degree = spec.get("degree", 3)
        _require(_is_int(degree) and 1 <= degree <= 32, f"{field}.degree", "an integer 1..32", degree)
    if name == "principal":
        _require(depth == 0, field, "a principal lift on its own (not inside a concatenation)", spec)
        degree, rank = spec.get("degree", 2), spec.get("rank", 4)
        _require(_is_int(degree) and 2 <= degree <= 8, f"{field}.degree", "an integer 2..8", degree)
        _require(_is_int(rank) and 1 <= rank <= 64, f"{field}.rank", "an integer 1..64", rank)
        _require(spec.get("basis", "hermite") in ("hermite", "monomial"), f"{field}.basis", "'hermite' or 'monomial'",
                 spec.get("basis"))
    return 1


@functools.cache
def _defaults(cls) -> dict:
    return cls().get_params(deep=False)


def _check_params(params, cls, field: str) -> dict:
    """The JSON parameters of ``cls``, each of the JSON type of the class default; components
    checked recursively against the types the class takes."""
    _require(isinstance(params, dict), field, "an object", params)
    defaults, components = _defaults(cls), _components(cls)
    for key, value in params.items():
        where = f"{field}.{key}"
        _require(key in defaults, where, f"a parameter of {cls.__name__} ({', '.join(sorted(defaults))})", key)
        default = defaults[key]
        if value is None and isinstance(getattr(cls, "_parameter_constraints", {}).get(key), Optional):
            continue  # a parameter the class declares optional (e.g. N4SID's block_rows=None: automatic)
        if key in components:
            if value is None:
                continue
            _require(isinstance(value, dict) and set(value) == {"type", "params"}, where, 'null or {"type", "params"}',
                     value)
            _require(isinstance(value["type"], str) and value["type"] in components[key], f"{where}.type",
                     f"one of {sorted(components[key])} (unknown {key})", value["type"])
            _check_params(value["params"], components[key][value["type"]], f"{where}.params")
        elif key == "lift":
            _check_lift_spec(value, where)
        elif key in ("memory", "function"):
            _require(value is None, where, "null (stored elsewhere or not at all)", value)
        elif isinstance(default, bool):
            _require(isinstance(value, bool), where, "true or false", value)
        elif _is_int(default):
            _require(_is_int(value), where, "an integer", value)
        elif isinstance(default, float):
            _require(_is_number(value), where, "a number", value)
        elif isinstance(default, str):
            _require(isinstance(value, str), where, "a string", value)
        elif isinstance(default, tuple):
            _require(isinstance(value, list) and 0 < len(value) <= 64 and all(_is_int(v) and 0 < v <= MAX_WIDTH for v in value),
                     where, "a list of 1..64 positive integers", value)
        elif default is None:
            _require(value is None or _is_number(value), where, "null or a number", value)
    return params


def _check_layout(layout, n_x: int) -> None:
    _require(isinstance(layout, dict), "layout", "an object", layout)
    types = {"n_x": _is_int, "n_points": _is_int, "rotation_order": lambda v: isinstance(v, str),
             "fields": lambda v: isinstance(v, dict) and all(_is_int(s) for s in v.values()),
             "arc_length": lambda v: isinstance(v, list) and all(_is_number(a) for a in v),
             "state_names": lambda v: isinstance(v, list) and all(isinstance(a, str) for a in v)}
    for key, value in layout.items():
        _require(key in types, f"layout.{key}", f"one of the keys {sorted(types)}", key)
        _require(types[key](value), f"layout.{key}", "a value of the StateLayout type", value)
    _require(layout.get("n_x") == n_x, "layout.n_x", f"n_x = {n_x}", layout.get("n_x"))


def _upgrade(header: dict) -> dict:
    """A version 3 header in the version 4 structure (the digest is over the stored header)."""
    if header.get("format_version") != 3:
        return header
    _require("model" not in header, "model", "no such field in a version 3 file", "present")
    for key in ("anchor", "residual", "params"):
        _require(key in header, key, "the field", "nothing")
    _require(isinstance(header["params"], dict), "params", "an object", header["params"])
    upgraded = {k: v for k, v in header.items() if k not in ("anchor", "residual")}
    upgraded["model"] = "AnchoredPredictor"
    upgraded["params"] = {**header["params"], "anchor": header["anchor"], "residual": header["residual"]}
    return upgraded


def _check_header(header: dict, allow_legacy: bool) -> tuple[dict, dict[str, tuple]]:
    """Check every header field strictly; return the (upgraded) header and the listed array shapes."""
    _require(header.get("format") == FORMAT, "format", repr(FORMAT), header.get("format"))
    version = header.get("format_version")
    if _is_int(version) and version in LEGACY_VERSIONS and not allow_legacy:
        raise _Bad(f"header field 'format_version': version {version} files carry no digest, so a change to them "
                   "cannot be detected; load with allow_legacy=True (command line: --allow-legacy) if you trust "
                   "this file, then save it again")
    if not (_is_int(version) and version in (*READ_VERSIONS, *LEGACY_VERSIONS)):
        raise _Bad(f"header field 'format_version': version {version!r} is not supported (expected "
                   f"{FORMAT_VERSION}; fit and save the predictor again)")
    if version >= 3:
        _require(isinstance(header.get("sha256"), str), "sha256", "the SHA-256 digest of the file", header.get("sha256"))
    if version == 2:
        header = {**header, "format_version": 3, "sha256": ""}  # read as version 3 without its digest
    header = _upgrade(header)
    known = {"format", "format_version", "anchortools_version", "model", "preset", "params", "n_x", "n_u", "dt",
             "layout", "arrays", "sha256", "hmac_sha256"}
    unknown = sorted(set(header) - known)
    _require(not unknown, unknown[0] if unknown else "", "no such field", "present")
    for key in ("model", "n_x", "n_u", "dt", "layout", "arrays", "params"):
        _require(key in header, key, "the field", "nothing")
    _require(isinstance(header["model"], str) and header["model"] in MODELS, "model", f"one of {sorted(MODELS)}",
             header["model"])
    _require(isinstance(header.get("hmac_sha256", ""), str), "hmac_sha256", "a hexadecimal HMAC", header.get("hmac_sha256"))
    _require(isinstance(header.get("anchortools_version", ""), str), "anchortools_version", "a string",
             header.get("anchortools_version"))
    _require(header.get("preset") is None or isinstance(header.get("preset"), str), "preset", "a string or null",
             header.get("preset"))
    for key in ("n_x", "n_u"):
        _require(_is_int(header[key]) and 0 < header[key] <= MAX_WIDTH, key, f"an integer 1..{MAX_WIDTH}", header[key])
    dt = header["dt"]
    _require(_is_number(dt) and math.isfinite(dt) and dt > 0, "dt", "a positive number of seconds", dt)
    _check_layout(header["layout"], header["n_x"])
    cls = MODELS[header["model"]]
    _check_params(header["params"], cls, "params")
    listed = header["arrays"]
    _require(isinstance(listed, dict), "arrays", "an object of array names and shapes", listed)
    for name, shape in listed.items():
        _require(isinstance(shape, list) and len(shape) <= 4 and all(_is_int(d) and 0 <= d <= 1 << 40 for d in shape),
                 f"arrays.{name}", "a shape (a list of at most 4 non-negative integers)", shape)
    try:
        expected = cls.array_shapes(header["params"], header["n_x"], header["n_u"])
    except ValueError as exc:
        raise _Bad(f"header field 'params': {exc}") from None
    missing, unlisted = sorted(set(expected) - set(listed)), sorted(set(listed) - set(expected))
    if missing or unlisted:
        raise _Bad("header field 'arrays': the array list does not match the declared model ("
                   + "; ".join(s for s in (missing and f"missing {missing}", unlisted and f"not part of it {unlisted}") if s)
                   + ")")
    free = {}
    for name, want in expected.items():
        shape, dims = listed[name], want[:-1]
        ok = len(shape) == len(dims) and all(w is None or w == d for w, d in zip(dims, shape))
        _require(ok, f"arrays.{name}", f"the shape {[('K' if w is None else w) for w in dims]} of the declared model",
                 shape)
        for w, d in zip(dims, shape):
            if w is None:
                free.setdefault(name.split("/")[0], set()).add(d)
    for part, dims in free.items():
        _require(len(dims) == 1, f"arrays.{part}/*", f"one size K shared by the {part}'s arrays", sorted(dims))
    total = sum(8 * math.prod(listed[n]) for n in expected)
    if total > MAX_ARRAY_BYTES:
        raise _Bad(f"header field 'arrays': {total} bytes of arrays (at most {MAX_ARRAY_BYTES})")
    return header, {name: (tuple(listed[name]), want[-1]) for name, want in expected.items()}


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str, shape: tuple | None, kind: str):
    """One ``.npy`` entry, read no further than its declared size (``shape`` None: any 1-D)."""
    try:
        with zf.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                got, fortran, dtype = np.lib.format.read_array_header_1_0(fh, max_header_size=10000)
            elif version == (2, 0):
                got, fortran, dtype = np.lib.format.read_array_header_2_0(fh, max_header_size=10000)
            else:
                raise _Bad(f"array {name!r}: .npy version {version} is not supported")
            if dtype.hasobject or dtype.kind != kind or dtype.itemsize != (1 if kind == "u" else 8) or dtype.fields:
                raise _Bad(f"array {name!r}: dtype {dtype.str} (expected "
                           f"{ {'f': 'float64', 'i': 'int64', 'u': 'uint8'}[kind] })")
            if (shape is not None and tuple(got) != shape) or (shape is None and len(got) != 1):
                raise _Bad(f"array {name!r}: shape {list(got)} in the archive, {list(shape)} in the header"
                           if shape is not None else f"array {name!r}: not a 1-D array")
            nbytes = math.prod(got) * dtype.itemsize
            if info.file_size != fh.tell() + nbytes:
                raise _Bad(f"array {name!r}: {info.file_size} bytes in the archive, its shape needs {fh.tell() + nbytes}")
            data = fh.read(nbytes)
            if len(data) != nbytes or fh.read(1):
                raise _Bad(f"array {name!r}: truncated")
    except _Bad:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:  # includes zlib errors and CRC mismatches
        raise _Bad(f"array {name!r}: unreadable ({exc})") from None
    arr = np.frombuffer(bytearray(data), dtype=dtype)
    arr = arr.reshape(tuple(got)[::-1]).T if fortran else arr.reshape(tuple(got))
    return np.array(arr, dtype=dtype.newbyteorder("="), order="C")


def _read(path: Path, allow_legacy: bool, key: bytes | None) -> tuple[dict, dict]:
    if not path.is_file():
        raise FileNotFoundError(f"no predictor file at {path}")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise FileFormatError(f"{path} is not an anchortools predictor file (not a readable .npz: {exc})") from exc
    try:
        with zf:
            infos = {}
            for info in zf.infolist():
                if not info.filename.endswith(".npy") or info.filename[:-4] in infos or info.flag_bits & 0x1:
                    raise _Bad(f"the archive entry {info.filename!r} is not a (single, unencrypted) .npy array")
                infos[info.filename[:-4]] = info
            if "__header__" not in infos:
                raise FileFormatError(f"{path} is not an anchortools predictor file (no __header__ entry)")
            hinfo = infos.pop("__header__")
            if hinfo.file_size > MAX_HEADER_BYTES + 1024:
                raise _Bad(f"__header__: {hinfo.file_size} bytes (at most {MAX_HEADER_BYTES})")
            stored = _parse_header(_read_member(zf, hinfo, "__header__", None, "u").tobytes())
            if stored.get("format") != FORMAT:
                raise FileFormatError(f"{path}: foreign file (format {stored.get('format')!r})")
            try:
                header, shapes = _check_header(stored, allow_legacy)  # nothing else has been decompressed so far
            except (TypeError, KeyError, AttributeError, ValueError) as exc:  # a case the checks missed: still refused
                raise _Bad(f"malformed header ({type(exc).__name__}: {exc})") from None
            unlisted = sorted(set(infos) - set(shapes))
            missing = sorted(set(shapes) - set(infos))
            if unlisted or missing:
                raise _Bad("the header's array list does not match the arrays in the file ("
                           + "; ".join(s for s in (missing and f"absent {missing}", unlisted and f"unlisted {unlisted}") if s)
                           + ")")
            contents = {name: _read_member(zf, infos[name], name, shape, kind) for name, (shape, kind) in shapes.items()}
    except _Bad as exc:
        raise FileFormatError(f"{path}: {exc}") from None
    for name, arr in contents.items():
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise FileFormatError(f"{path}: array {name!r} is not a finite numeric array (NaN or infinity)")
    if stored.get("format_version", 0) >= 3:
        digest = _digest(stored, contents)
        if digest != stored["sha256"]:
            raise FileFormatError(f"{path}: header field 'sha256': the file was changed after it was saved "
                                  "(the digest of its header and arrays does not match)")
        if key is not None and not hmac.compare_digest(stored.get("hmac_sha256", ""), _hmac(key, digest)):
            raise FileFormatError(f"{path}: header field 'hmac_sha256': " + (
                "the file was not saved with the configured model key (or was changed by someone without it)"
                if "hmac_sha256" in stored else "no HMAC, but a model key is configured: only files saved with "
                "the key are read"))
    elif key is not None:
        raise FileFormatError(f"{path}: a version {stored.get('format_version')} file has no HMAC, but a model key "
                              "is configured: only files saved with the key are read")
    return header, contents


def _constructor_params(cls, params: dict) -> dict:
    """Constructor arguments of ``cls`` from checked JSON parameters (components, lifts and
    layer sizes rebuilt)."""
    components = _components(cls)
    out = {}
    for key, value in params.items():
        if key in components and value is not None:
            part = components[key][value["type"]]
            value = part(**_constructor_params(part, value["params"]))
        elif key == "lift":
            value = lift_from_spec(value)
        elif key == "hidden_layer_sizes":
            value = tuple(value)
        out[key] = value
    return out


def _validate(model, field: str = "params") -> None:
    """Each of the model's and its components' own parameter checks, as a header error."""
    if getattr(type(model), "_parameter_constraints", None):
        try:
            model._validate_params()
        except ValueError as exc:
            raise _Bad(f"header field {field!r}: {exc}") from None
    for key in _components(type(model)):
        component = getattr(model, key)
        if component is not None:
            _validate(component, f"{field}.{key}")


def load_predictor(path, *, allow_legacy: bool = False, key=None):
    """Restore a model written by :func:`save_predictor`.

    Parameters
    ----------
    path : str or path
    allow_legacy : bool, default=False
        Also read version 2 files, which carry no digest (a change to them goes undetected).
    key : bytes or str, optional
        The secret model key (default: :func:`model_key`'s environment); when there is one,
        only files saved with it are read.

    Returns
    -------
    estimator
        Fitted, predicting exactly as the saved one did (one of :data:`MODELS`).

    Raises
    ------
    FileFormatError
        For any file that is not exactly such a model (see the module docstring); the
        message names the file and the field.
    FileNotFoundError
        If there is no file at ``path``.
    """
    path = Path(path)
    header, arrays = _read(path, allow_legacy, model_key(key))
    n_x, n_u = header["n_x"], header["n_u"]
    cls = MODELS[header["model"]]
    try:
        model = cls(**_constructor_params(cls, header["params"]))
        _validate(model)
        model.n_x_, model.n_u_ = n_x, n_u
        model.dt_ = float(header["dt"])
        try:
            model.layout_ = StateLayout.from_dict(header["layout"])
        except ValueError as exc:
            raise _Bad(f"header field 'layout': {exc}") from None
        if model.layout_.to_dict() != header["layout"]:
            raise _Bad("header field 'layout': not a complete StateLayout description")
        try:
            model.set_arrays(arrays, n_x, n_u)
        except ValueError as exc:
            raise _Bad(str(exc)) from None
        preset = header.get("preset")
        if preset is not None and preset != preset_name(model):
            raise _Bad(f"header field 'preset': {preset!r} does not describe the stored components "
                       f"(they make {preset_name(model)!r})")
        if set(arrays) != set(model.get_arrays()):  # _check_header matched them already: a safety net
            raise _Bad(f"arrays {sorted(set(arrays) ^ set(model.get_arrays()))} do not fit the model")
    except _Bad as exc:
        raise FileFormatError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:  # a check above missed a case: still refused
        raise FileFormatError(f"{path}: inconsistent predictor file ({type(exc).__name__}: {exc})") from exc
    return model
