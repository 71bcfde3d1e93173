"""Saving and loading fitted predictors without pickle.

File format (``.npz``, version 1): a NumPy zip archive read with ``allow_pickle=False``.
The entry ``__header__`` is a uint8 array holding UTF-8 JSON::

    {"format": "anchortools.predictor", "format_version": 1, "anchortools_version": "...",
     "kind": "hybrid", "params": {...}, "n_x": 144, "n_u": 3, "arrays": {"name": [shape], ...}}

Every other entry is a numeric array named ``<component>/<field>`` (``x_scaler/mean``,
``prior/coef``, ``residual/intercept``, ``boxes/input_lo``, ...). Lifts are stored as their
JSON spec inside ``params``; a physics prior (a CasADi Function) as its serialised SX graph,
``prior/function`` (uint8). A file that is not a zip archive, lacks the header, has another
format string or version, an unknown predictor kind or arrays of the wrong shape raises
:class:`FileFormatError`; nothing in the file is ever executed.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["FileFormatError", "save_predictor", "load_predictor", "FORMAT", "FORMAT_VERSION"]

FORMAT = "anchortools.predictor"
FORMAT_VERSION = 1


class FileFormatError(ValueError):
    """A file is corrupt, truncated, of a foreign format or of an unsupported version."""


def _jsonable_params(predictor) -> dict:
    from .features import Lift, make_lift

    out = {}
    for key, value in predictor.get_params(deep=False).items():
        if key == "prior_step":  # a CasADi Function: stored serialised among the arrays
            value = None
        elif isinstance(value, (Lift, str, dict)) and key.startswith("lift_"):
            value = make_lift(value).to_spec()
        elif isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out


def _component_arrays(predictor) -> dict[str, np.ndarray]:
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
    for part in ("prior", "residual"):
        component = getattr(predictor, f"{part}_")
        if component is not None:
            arrays.update({f"{part}/{k}": np.asarray(v) for k, v in component._arrays().items()})
    return arrays


def save_predictor(predictor, path) -> None:
    """Write a fitted predictor to ``path`` atomically (temporary file, then rename)."""
    from sklearn.utils.validation import check_is_fitted

    from . import __version__

    check_is_fitted(predictor, "x_scaler_")
    arrays = _component_arrays(predictor)
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "anchortools_version": __version__,
        "kind": predictor.name,
        "params": _jsonable_params(predictor),
        "n_x": int(predictor.n_x_),
        "n_u": int(predictor.n_u_),
        "arrays": {k: list(np.shape(v)) for k, v in arrays.items()},
    }
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
    os.replace(tmp, path)


def _read(path) -> tuple[dict, dict]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no predictor file at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise FileFormatError(f"{path} is not an anchortools predictor file (not a readable .npz: {exc})") from exc
    if "__header__" not in contents:
        raise FileFormatError(f"{path} is not an anchortools predictor file (no __header__ entry)")
    try:
        header = json.loads(contents.pop("__header__").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: the header is not valid JSON ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise FileFormatError(f"{path}: foreign file (format {header.get('format') if isinstance(header, dict) else None!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise FileFormatError(
            f"{path}: format version {header.get('format_version')!r} is not supported (expected {FORMAT_VERSION})"
        )
    for name, shape in dict(header.get("arrays", {})).items():
        if name not in contents or list(contents[name].shape) != list(shape):
            raise FileFormatError(f"{path}: array {name!r} is missing or has the wrong shape")
        if contents[name].dtype.kind not in "fiub" or not np.isfinite(contents[name]).all():
            raise FileFormatError(f"{path}: array {name!r} is not a finite numeric array")
    return header, contents


def load_predictor(path):
    """Restore any predictor written by :func:`save_predictor` (or ``predictor.save``)."""
    from .features import lift_from_spec
    from .normalization import ZScore
    from .predictors import PREDICTORS

    header, arrays = _read(path)
    kind = header.get("kind")
    if kind not in PREDICTORS:
        raise FileFormatError(f"{path}: unknown predictor kind {kind!r}; known: {list(PREDICTORS)}")
    cls = PREDICTORS[kind]
    params = dict(header.get("params", {}))
    for key in list(params):
        if key.startswith("lift_"):
            params[key] = lift_from_spec(params[key])
        if key == "hidden_layer_sizes":
            params[key] = tuple(params[key])
    try:
        predictor = cls(**params)
        predictor._validate_params()
        n_x, n_u = int(header["n_x"]), int(header["n_u"])
        predictor.n_x_, predictor.n_u_ = n_x, n_u
        for name, n in (("x_scaler", n_x), ("u_scaler", n_u)):
            scaler = ZScore(predictor.eps)
            scaler.mean_, scaler.std_ = arrays[f"{name}/mean"], arrays[f"{name}/std"]
            if scaler.mean_.shape != (n,) or scaler.std_.shape != (n,):
                raise ValueError(f"{name} has the wrong size")
            scaler.scale_ = scaler.std_ + float(predictor.eps)
            setattr(predictor, f"{name}_", scaler)
        predictor.input_box_ = (arrays["boxes/input_lo"], arrays["boxes/input_hi"])
        predictor.state_box_ = (arrays["boxes/state_lo"], arrays["boxes/state_hi"])
        predictor.shrink_factor_ = float(arrays["fit/shrink_factor"])
        predictor.prior_ = predictor.residual_ = None
        if cls._prior == "physics":
            from .physics import OneStepPrior

            predictor.prior_ = OneStepPrior.deserialize(arrays["prior/function"])
            predictor.prior_step = predictor.prior_.function
        elif cls._prior:
            prior = predictor._make_prior()
            predictor.prior_ = prior._restore(_part(arrays, "prior"), n_u)
        if cls._has_residual:
            from .components import Residual

            residual = Residual(predictor.lift_z, predictor.lambda_r, predictor.fit_intercept, predictor.clip_r)
            predictor.residual_ = residual._restore(_part(arrays, "residual"), n_x + n_u)
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{path}: inconsistent predictor file ({type(exc).__name__}: {exc})") from exc
    return predictor


def _part(arrays: dict, prefix: str) -> dict:
    return {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(prefix + "/")}
