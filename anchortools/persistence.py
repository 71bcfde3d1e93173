"""Saving and loading fitted predictors without pickle.

File format (``.npz``, version 2): a NumPy zip archive read with ``allow_pickle=False``.
The entry ``__header__`` is a uint8 array holding UTF-8 JSON::

    {"format": "anchortools.predictor", "format_version": 2, "anchortools_version": "...",
     "preset": "hybrid" or null, "params": {"beta": 0.5, ...},
     "anchor": {"type": "EquilibriumPrior", "params": {...}} or null,
     "residual": {"type": "Residual", "params": {...}} or null,
     "n_x": 144, "n_u": 3, "dt": 0.03, "layout": {...}, "arrays": {"name": [shape], ...}}

Every other entry is a numeric array named ``<part>/<field>`` (``x_scaler/mean``,
``anchor/coef``, ``residual/intercept``, ``boxes/input_lo``, ...); the header lists each with
its shape. Lifts are stored as their JSON spec; a one-step anchor (a CasADi Function) as the
numeric instruction table of its SX graph (``anchor/op``, ``anchor/arg``, ``anchor/res``,
``anchor/value``), rebuilt from elementary operations only: CasADi's deserialiser, which can
load shared libraries, never sees the file. A file that is not a zip archive, lacks the
header, has another format string or version, an unknown component type, or arrays that are
missing, unlisted, non-finite or of shapes that do not fit the predictor raises
:class:`FileFormatError`; nothing in the file is ever executed.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
from sklearn.utils.validation import check_is_fitted

from fmu_models.layout import StateLayout

from .anchors import EquilibriumPrior, NeuralPrior, OneStepPrior
from .features import lift_from_spec, make_lift
from .normalization import ZScore
from .predictors import AnchoredPredictor, preset_name
from .residual import Residual
from .versions import __version__

__all__ = ["FileFormatError", "save_predictor", "load_predictor", "describe_predictor", "FORMAT", "FORMAT_VERSION"]

FORMAT = "anchortools.predictor"
FORMAT_VERSION = 2

#: The process's umask, read once at import (reading it means setting it): saved files get the
#: permissions of any new file, not mkstemp's private 0600.
_UMASK = os.umask(0o022)
os.umask(_UMASK)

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


def save_predictor(predictor: AnchoredPredictor, path) -> None:
    """Write a fitted predictor to ``path``, atomically (a temporary file in the same folder,
    then a rename), so an interrupted save never leaves a partial file behind.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted.
    path : str or path
        Destination, conventionally ``*.npz``.
    """
    if not isinstance(predictor, AnchoredPredictor):
        raise ValueError(f"save_predictor saves an AnchoredPredictor, got {type(predictor).__name__}")
    check_is_fitted(predictor, "x_scaler_")
    arrays = _arrays(predictor)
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
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot save the predictor to {path}: folder {path.parent} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # as an ordinary new file (mkstemp makes it private)
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, __header__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8), **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        raise OSError(f"could not write the predictor to {path}: {exc.strerror or exc}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _read(path: Path) -> tuple[dict, dict]:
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
            f"{path}: format version {header.get('format_version')!r} is not supported (expected {FORMAT_VERSION}; "
            "fit and save the predictor again)"
        )
    listed = header.get("arrays")
    if not isinstance(listed, dict) or set(listed) != set(contents):
        raise FileFormatError(f"{path}: the header's array list does not match the arrays in the file")
    for name, shape in listed.items():
        if not isinstance(shape, list) or list(contents[name].shape) != shape:
            raise FileFormatError(f"{path}: array {name!r} has the wrong shape")
        if contents[name].dtype.kind not in "fiub" or not np.isfinite(contents[name]).all():
            raise FileFormatError(f"{path}: array {name!r} is not a finite numeric array")
    return header, contents


def _params(header: dict, what: str) -> dict:
    params = header.get("params")
    if not isinstance(params, dict):
        raise ValueError(f"{what} params must be a JSON object")
    params = dict(params)
    if "lift" in params:
        params["lift"] = lift_from_spec(params["lift"])
    if "hidden_layer_sizes" in params:
        if not isinstance(params["hidden_layer_sizes"], list):
            raise ValueError("hidden_layer_sizes must be a list")
        params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
    return params


def _component(header, part: str, arrays: dict, n_in: int, n_out: int):
    if header is None:
        return None
    if not isinstance(header, dict) or header.get("type") not in COMPONENTS:
        raise ValueError(f"unknown {part} {header!r}; known: {sorted(COMPONENTS)}")
    cls = COMPONENTS[header["type"]]
    if (part == "residual") != (cls is Residual):
        raise ValueError(f"a {cls.__name__} cannot be the {part}")
    component = cls(**_params(header, part))
    own = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(part + "/")}
    return component.set_arrays(own, n_in, n_out)


def _scaler(arrays: dict, name: str, n: int, eps: float) -> ZScore:
    scaler = ZScore(eps)
    scaler.mean_, scaler.std_ = arrays[f"{name}/mean"], arrays[f"{name}/std"]
    if scaler.mean_.shape != (n,) or scaler.std_.shape != (n,) or (scaler.std_ < 0).any():
        raise ValueError(f"{name} must hold {n} means and {n} non-negative deviations")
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
    """
    path = Path(path)
    header, arrays = _read(path)
    try:
        n_x, n_u = header["n_x"], header["n_u"]
        if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in (n_x, n_u)):
            raise ValueError("n_x and n_u must be positive integers")
        anchor_header, residual_header = header.get("anchor"), header.get("residual")
        anchor_io = (n_x, n_u) if (anchor_header or {}).get("type") == "OneStepPrior" else (n_u, n_x)
        predictor = AnchoredPredictor(
            anchor=_component(anchor_header, "anchor", arrays, *anchor_io),
            residual=_component(residual_header, "residual", arrays, n_x + n_u, n_x),
            **_params(header, "predictor"),
        )
        predictor._validate_params()
        predictor.anchor_, predictor.residual_ = predictor.anchor, predictor.residual
        predictor.n_x_, predictor.n_u_ = n_x, n_u
        predictor.dt_ = float(header["dt"])
        if not np.isfinite(predictor.dt_) or predictor.dt_ <= 0:
            raise ValueError(f"dt must be > 0, got {predictor.dt_}")
        predictor.layout_ = StateLayout.from_dict(header["layout"])
        if predictor.layout_.n_x != n_x:
            raise ValueError(f"the layout describes {predictor.layout_.n_x} states, not {n_x}")
        predictor.x_scaler_ = _scaler(arrays, "x_scaler", n_x, predictor.eps)
        predictor.u_scaler_ = _scaler(arrays, "u_scaler", n_u, predictor.eps)
        predictor.state_std_ = predictor.x_scaler_.std_  # both are the deviations of the training states
        for name, n in (("input", n_u), ("state", n_x)):
            lo, hi = arrays[f"boxes/{name}_lo"], arrays[f"boxes/{name}_hi"]
            if lo.shape != (n,) or hi.shape != (n,) or (hi < lo).any():
                raise ValueError(f"the {name} box must be {n} intervals lo <= hi")
            setattr(predictor, f"{name}_box_", (lo, hi))
        predictor.shrink_factor_ = float(arrays["fit/shrink_factor"])
        unused = sorted(set(arrays) - set(_arrays(predictor)))
        if unused:  # e.g. an anchor's arrays beside "anchor": null
            raise ValueError(f"arrays {unused} belong to no part of this predictor")
        if getattr(predictor.anchor, "memory", None) is not None:
            raise ValueError("a saved predictor names no cache directory (anchor memory must be null)")
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise FileFormatError(f"{path}: inconsistent predictor file ({type(exc).__name__}: {exc})") from exc
    return predictor
