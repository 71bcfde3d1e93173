"""Saving and loading fitted predictors without pickle.

File format (``.npz``, version 3): a NumPy zip archive read with ``allow_pickle=False``.
The entry ``__header__`` is a uint8 array holding UTF-8 JSON::

    {"format": "anchortools.predictor", "format_version": 3, "anchortools_version": "...",
     "preset": "hybrid" or null, "params": {"beta": 0.5, ...},
     "anchor": {"type": "EquilibriumPrior", "params": {...}} or null,
     "residual": {"type": "Residual", "params": {...}} or null,
     "n_x": 144, "n_u": 3, "dt": 0.03, "layout": {...}, "arrays": {"name": [shape], ...},
     "sha256": "..."}

Every other entry is a numeric array named ``<part>/<field>`` (``x_scaler/mean``,
``anchor/coef``, ``residual/intercept``, ``boxes/input_lo``, ...); the header lists each with
its shape. ``sha256`` is the digest of the rest of the header and of every array (name, dtype,
shape, bytes; :func:`_digest`): a file changed after saving, in any field or any number, is
refused (version 2 files, which have no digest, are still read). Lifts are stored as their
JSON spec; a one-step anchor (a CasADi Function) as the numeric instruction table of its SX
graph (``anchor/op``, ``anchor/arg``, ``anchor/res``, ``anchor/value``), rebuilt from
elementary operations only: CasADi's deserialiser, which can load shared libraries, never
sees the file.

Reading is bounded and strict. The zip directory is checked first: every entry must be
listed in the header, and the header's shapes must be the shapes the declared model needs
(component types, hyper-parameters, ``n_x``, ``n_u``), all within :data:`MAX_ARRAY_BYTES`;
only then is any array decompressed, each read no further than its declared size. The header
is at most :data:`MAX_HEADER_BYTES` of JSON, nested at most :data:`MAX_JSON_DEPTH` deep, and
every field has one JSON type (no booleans for numbers, no numbers as strings, integers for
integers). Any departure raises :class:`FileFormatError` naming the file and the field;
nothing in the file is ever executed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from fmu_models.files import atomic_write
from fmu_models.layout import StateLayout

from .anchors import EquilibriumPrior, NeuralPrior, OneStepPrior
from .features import lift_from_spec, make_lift
from .normalization import ZScore
from .predictors import AnchoredPredictor, preset_name
from .residual import Residual
from .versions import __version__

__all__ = ["FileFormatError", "save_predictor", "load_predictor", "describe_predictor", "FORMAT", "FORMAT_VERSION"]

FORMAT = "anchortools.predictor"
FORMAT_VERSION = 3
#: Versions read: 2 (no digest) and 3.
READ_VERSIONS = (2, 3)

#: Bounds checked before anything is decompressed: the header's JSON text, its nesting depth,
#: the digits of a JSON integer, ``n_x`` and ``n_u``, the members of a concatenated lift, and
#: the total size of the arrays (a residual on the arm's quadratic lift is about 13 MB).
MAX_HEADER_BYTES = 1 << 20
MAX_JSON_DEPTH = 32
MAX_INT_DIGITS = 19
MAX_WIDTH = 1_000_000
MAX_LIFTS = 64
MAX_ARRAY_BYTES = 1 << 30

#: Component classes by the name stored in the header.
COMPONENTS = {cls.__name__: cls for cls in (EquilibriumPrior, NeuralPrior, OneStepPrior, Residual)}


class FileFormatError(ValueError):
    """A file is corrupt, truncated, tampered with, of a foreign format or of an unsupported version."""


def _json_params(estimator) -> dict:
    """Hyper-parameters as JSON values (components apart): lifts as specs, tuples as lists; a
    CasADi Function (stored among the arrays) and a cache directory (a property of this
    machine) as null."""
    out = {}
    for key, value in estimator.get_params(deep=False).items():
        if key in ("anchor", "residual"):
            continue
        if key == "memory" or isinstance(value, ca.Function):
            value = None
        elif key == "lift":
            value = make_lift(value).to_spec()
        elif isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


def _component_header(component) -> dict | None:
    return None if component is None else {"type": type(component).__name__, "params": _json_params(component)}


def describe_predictor(predictor: AnchoredPredictor) -> dict:
    """JSON-ready structure of a predictor: its preset name (or None), its own parameters and
    each component's type and parameters (the parts of the saved header that describe it).

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted or unfitted; a fitted one is described by its fitted components.

    Returns
    -------
    dict
        ``{"preset", "params", "anchor", "residual"}``.
    """
    fitted = hasattr(predictor, "x_scaler_")
    return {
        "preset": preset_name(predictor),
        "params": _json_params(predictor),
        "anchor": _component_header(predictor.anchor_ if fitted else predictor.anchor),
        "residual": _component_header(predictor.residual_ if fitted else predictor.residual),
    }


def _arrays(predictor: AnchoredPredictor) -> dict[str, np.ndarray]:
    arrays = {
        "x_scaler/mean": predictor.x_scaler_.mean_,
        "x_scaler/std": predictor.x_scaler_.std_,
        "u_scaler/mean": predictor.u_scaler_.mean_,
        "u_scaler/std": predictor.u_scaler_.std_,
        "boxes/input_lo": predictor.input_box_[0],
        "boxes/input_hi": predictor.input_box_[1],
        "boxes/state_lo": predictor.state_box_[0],
        "boxes/state_hi": predictor.state_box_[1],
        "fit/shrink_factor": np.array(predictor.shrink_factor_),
    }
    for part in ("anchor", "residual"):
        component = getattr(predictor, f"{part}_")
        if component is not None:
            arrays.update({f"{part}/{k}": np.asarray(v) for k, v in component.get_arrays().items()})
    return arrays


def _digest(header: dict, arrays: dict) -> str:
    """SHA-256 of the header without its ``sha256`` field (canonical JSON) and of every array
    (name, dtype, shape and C-order bytes, in name order)."""
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True,
                        separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(b"\0" + name.encode() + b"\0" + a.dtype.newbyteorder("<").str.encode()
                 + b"\0" + repr(tuple(a.shape)).encode() + b"\0")
        h.update(np.asarray(a, dtype=a.dtype.newbyteorder("<")).tobytes())
    return h.hexdigest()


def save_predictor(predictor: AnchoredPredictor, path) -> None:
    """Write a fitted predictor to ``path``, atomically (:func:`fmu_models.files.atomic_write`:
    a temporary file in the same folder, fsync, rename), so an interrupted save never leaves a
    partial file behind.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted.
    path : str or path
        Destination, conventionally ``*.npz``.

    Raises
    ------
    fmu_models.files.DiskFullError
        If the disk is full (nothing is written).
    """
    if not isinstance(predictor, AnchoredPredictor):
        raise ValueError(f"save_predictor saves an AnchoredPredictor, got {type(predictor).__name__}")
    check_is_fitted(predictor, "x_scaler_")
    arrays = {k: np.array(v, order="C") for k, v in _arrays(predictor).items()}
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
    """The JSON parameters of ``cls``, each of the JSON type of the class default."""
    _require(isinstance(params, dict), field, "an object", params)
    defaults = _defaults(cls)
    for key, value in params.items():
        where = f"{field}.{key}"
        _require(key in defaults and key not in ("anchor", "residual"), where,
                 f"a parameter of {cls.__name__} ({', '.join(sorted(set(defaults) - {'anchor', 'residual'}))})", key)
        default = defaults[key]
        if key == "lift":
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


def _expected_arrays(header: dict) -> dict[str, tuple]:
    """Shapes the declared model needs, by array name; a ``None`` dimension is free
    (checked against the other arrays after reading) and the last entry of each tuple is the
    dtype kind ("f" float64, "i" int64)."""
    n_x, n_u = header["n_x"], header["n_u"]
    out = {"x_scaler/mean": (n_x,), "x_scaler/std": (n_x,), "u_scaler/mean": (n_u,), "u_scaler/std": (n_u,),
           "boxes/input_lo": (n_u,), "boxes/input_hi": (n_u,), "boxes/state_lo": (n_x,), "boxes/state_hi": (n_x,),
           "fit/shrink_factor": ()}
    out = {k: (*v, "f") for k, v in out.items()}
    for part in ("anchor", "residual"):
        comp = header[part]
        if comp is None:
            continue
        kind, params = comp["type"], comp["params"]
        if kind in ("EquilibriumPrior", "Residual"):
            n_in = n_u if kind == "EquilibriumPrior" else n_x + n_u
            lift = lift_from_spec(params.get("lift", {"name": "identity", "columns": None}))
            try:
                d_phi = lift.fit_width(n_in).n_output_features_
            except ValueError as exc:
                raise _Bad(f"header field '{part}.params.lift': {exc}") from None
            out[f"{part}/coef"], out[f"{part}/intercept"] = (d_phi, n_x, "f"), (n_x, "f")
            out.update({f"{part}/lift/{k}": (*shape, "f") for k, shape in lift.array_shapes().items()})
        elif kind == "NeuralPrior":
            sizes = list(params.get("hidden_layer_sizes", NeuralPrior().hidden_layer_sizes))
            widths = [n_u, *sizes]
            for i, w in enumerate(widths):
                nxt = sizes[i] if i < len(sizes) else None  # the last layer: one column per varying output
                out[f"{part}/W{i}"], out[f"{part}/b{i}"] = (w, nxt, "f"), (nxt, "f")
            out.update({f"{part}/varying": (n_x, "f"), f"{part}/constant": (n_x, "f"),
                        f"{part}/n_iter": ("i",), f"{part}/validation_score": ("f",)})
        else:  # OneStepPrior: K instructions
            out.update({f"{part}/op": (None, "i"), f"{part}/arg": (None, 2, "i"), f"{part}/res": (None, 2, "i"),
                        f"{part}/value": (None, "f")})
    return out


def _check_header(header: dict) -> dict[str, tuple]:
    """Check every header field strictly; return the listed array shapes."""
    _require(header.get("format") == FORMAT, "format", repr(FORMAT), header.get("format"))
    version = header.get("format_version")
    if not (_is_int(version) and version in READ_VERSIONS):
        raise _Bad(f"header field 'format_version': version {version!r} is not supported (expected "
                   f"{FORMAT_VERSION}; fit and save the predictor again)")
    if version >= 3:
        _require(isinstance(header.get("sha256"), str), "sha256", "the SHA-256 digest of the file", header.get("sha256"))
    known = {"format", "format_version", "anchortools_version", "preset", "params", "anchor", "residual", "n_x", "n_u",
             "dt", "layout", "arrays", "sha256"}
    unknown = sorted(set(header) - known)
    _require(not unknown, unknown[0] if unknown else "", "no such field", "present")
    for key in ("n_x", "n_u", "dt", "layout", "arrays", "params", "anchor", "residual"):
        _require(key in header, key, "the field", "nothing")
    _require(isinstance(header.get("anchortools_version", ""), str), "anchortools_version", "a string",
             header.get("anchortools_version"))
    _require(header.get("preset") is None or isinstance(header.get("preset"), str), "preset", "a string or null",
             header.get("preset"))
    for key in ("n_x", "n_u"):
        _require(_is_int(header[key]) and 0 < header[key] <= MAX_WIDTH, key, f"an integer 1..{MAX_WIDTH}", header[key])
    dt = header["dt"]
    _require(_is_number(dt) and math.isfinite(dt) and dt > 0, "dt", "a positive number of seconds", dt)
    _check_layout(header["layout"], header["n_x"])
    _check_params(header["params"], AnchoredPredictor, "params")
    for part in ("anchor", "residual"):
        comp = header[part]
        if comp is None:
            continue
        _require(isinstance(comp, dict) and set(comp) == {"type", "params"}, part, 'null or {"type", "params"}', comp)
        _require(isinstance(comp["type"], str) and comp["type"] in COMPONENTS, f"{part}.type", f"one of {sorted(COMPONENTS)} (unknown {part})", comp["type"])
        _require((part == "residual") == (comp["type"] == "Residual"), f"{part}.type",
                 f"{'a Residual' if part == 'residual' else 'an anchor'} (a {comp['type']} cannot be the {part})",
                 comp["type"])
        _check_params(comp["params"], COMPONENTS[comp["type"]], f"{part}.params")
    listed = header["arrays"]
    _require(isinstance(listed, dict), "arrays", "an object of array names and shapes", listed)
    for name, shape in listed.items():
        _require(isinstance(shape, list) and len(shape) <= 4 and all(_is_int(d) and 0 <= d <= 1 << 40 for d in shape),
                 f"arrays.{name}", "a shape (a list of at most 4 non-negative integers)", shape)
    expected = _expected_arrays(header)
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
    return {name: (tuple(listed[name]), want[-1]) for name, want in expected.items()}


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


def _read(path: Path) -> tuple[dict, dict]:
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
            header = _parse_header(_read_member(zf, hinfo, "__header__", None, "u").tobytes())
            if header.get("format") != FORMAT:
                raise FileFormatError(f"{path}: foreign file (format {header.get('format')!r})")
            try:
                shapes = _check_header(header)  # nothing but the header has been decompressed so far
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
    if "sha256" in header and _digest(header, contents) != header["sha256"]:
        raise FileFormatError(f"{path}: header field 'sha256': the file was changed after it was saved "
                              "(the digest of its header and arrays does not match)")
    return header, contents


def _params(params: dict) -> dict:
    """Constructor arguments from checked JSON parameters (lifts and layer sizes rebuilt)."""
    params = dict(params)
    if "lift" in params:
        params["lift"] = lift_from_spec(params["lift"])
    if "hidden_layer_sizes" in params:
        params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
    return params


def _component(header, part: str, arrays: dict, n_in: int, n_out: int):
    if header is None:
        return None
    component = COMPONENTS[header["type"]](**_params(header["params"]))
    own = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(part + "/")}
    try:
        return component.set_arrays(own, n_in, n_out)
    except ValueError as exc:
        raise _Bad(f"arrays '{part}/*': {exc}") from None


def _scaler(arrays: dict, name: str, eps: float) -> ZScore:
    scaler = ZScore(eps)
    scaler.mean_, scaler.std_ = arrays[f"{name}/mean"], arrays[f"{name}/std"]
    if (scaler.std_ < 0).any():
        raise _Bad(f"array '{name}/std': deviations must be non-negative, got {float(scaler.std_.min())!r}")
    scaler.scale_ = scaler.std_ + float(eps)
    return scaler


def load_predictor(path) -> AnchoredPredictor:
    """Restore a predictor written by :func:`save_predictor`.

    Parameters
    ----------
    path : str or path

    Returns
    -------
    AnchoredPredictor
        Fitted, predicting exactly as the saved one did.

    Raises
    ------
    FileFormatError
        For any file that is not exactly such a predictor (see the module docstring); the
        message names the file and the field.
    FileNotFoundError
        If there is no file at ``path``.
    """
    path = Path(path)
    header, arrays = _read(path)
    n_x, n_u = header["n_x"], header["n_u"]
    try:
        anchor_header, residual_header = header["anchor"], header["residual"]
        anchor_io = (n_x, n_u) if (anchor_header or {}).get("type") == "OneStepPrior" else (n_u, n_x)
        predictor = AnchoredPredictor(
            anchor=_component(anchor_header, "anchor", arrays, *anchor_io),
            residual=_component(residual_header, "residual", arrays, n_x + n_u, n_x),
            **_params(header["params"]),
        )
        for part, component in (("params", predictor), ("anchor.params", predictor.anchor),
                                ("residual.params", predictor.residual)):
            if component is not None and getattr(type(component), "_parameter_constraints", None):
                try:
                    component._validate_params()
                except ValueError as exc:
                    raise _Bad(f"header field {part!r}: {exc}") from None
        predictor.anchor_, predictor.residual_ = predictor.anchor, predictor.residual
        predictor.n_x_, predictor.n_u_ = n_x, n_u
        predictor.dt_ = float(header["dt"])
        try:
            predictor.layout_ = StateLayout.from_dict(header["layout"])
        except ValueError as exc:
            raise _Bad(f"header field 'layout': {exc}") from None
        if predictor.layout_.to_dict() != header["layout"]:
            raise _Bad("header field 'layout': not a complete StateLayout description")
        predictor.x_scaler_ = _scaler(arrays, "x_scaler", predictor.eps)
        predictor.u_scaler_ = _scaler(arrays, "u_scaler", predictor.eps)
        predictor.state_std_ = predictor.x_scaler_.std_  # both are the deviations of the training states
        for name in ("input", "state"):
            lo, hi = arrays[f"boxes/{name}_lo"], arrays[f"boxes/{name}_hi"]
            if (hi < lo).any():
                raise _Bad(f"arrays 'boxes/{name}_lo', 'boxes/{name}_hi': the {name} box must be intervals lo <= hi")
            setattr(predictor, f"{name}_box_", (lo, hi))
        predictor.shrink_factor_ = float(arrays["fit/shrink_factor"])
        if not 0 < predictor.shrink_factor_ <= 1:
            raise _Bad(f"array 'fit/shrink_factor': must be in (0, 1], got {predictor.shrink_factor_!r}")
        preset = header.get("preset")
        if preset is not None and preset != preset_name(predictor):
            raise _Bad(f"header field 'preset': {preset!r} does not describe the stored components "
                       f"(they make {preset_name(predictor)!r})")
        if set(arrays) != set(_arrays(predictor)):  # _check_header matched them already: a safety net
            raise _Bad(f"arrays {sorted(set(arrays) ^ set(_arrays(predictor)))} do not fit the predictor")
    except _Bad as exc:
        raise FileFormatError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:  # a check above missed a case: still refused
        raise FileFormatError(f"{path}: inconsistent predictor file ({type(exc).__name__}: {exc})") from exc
    return predictor
