"""Declarative hyper-parameter checks (scikit-learn style) and array checks."""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np
from sklearn.exceptions import NotFittedError

__all__ = [
    "InvalidParameterError",
    "Interval",
    "Options",
    "Optional",
    "AnyOf",
    "InstanceOf",
    "Callable",
    "Sequence",
    "validate_params",
    "check_array",
    "require_fitted",
]


class InvalidParameterError(ValueError, TypeError):
    """A hyper-parameter is outside its allowed set (subclasses ValueError and TypeError)."""


@dataclass(frozen=True)
class Interval:
    """Real (or integer) numbers between ``low`` and ``high``; ``closed`` in
    {"both", "left", "right", "neither"}; ``None`` bounds are unbounded."""

    low: float | None
    high: float | None
    closed: str = "both"
    integer: bool = False

    def accepts(self, value) -> bool:
        kind = Integral if self.integer else Real
        if isinstance(value, bool) or not isinstance(value, kind) or not np.isfinite(value):
            return False
        lo_ok = self.low is None or (value >= self.low if self.closed in ("both", "left") else value > self.low)
        hi_ok = self.high is None or (value <= self.high if self.closed in ("both", "right") else value < self.high)
        return lo_ok and hi_ok

    def __str__(self) -> str:
        left = "[" if self.closed in ("both", "left") else "("
        right = "]" if self.closed in ("both", "right") else ")"
        kind = "an integer" if self.integer else "a number"
        lo = "-inf" if self.low is None else self.low
        hi = "inf" if self.high is None else self.high
        return f"{kind} in {left}{lo}, {hi}{right}"


@dataclass(frozen=True)
class Options:
    """One of a fixed set of values."""

    values: tuple

    def accepts(self, value) -> bool:
        return any(value is v or (type(value) is type(v) and value == v) for v in self.values)

    def __str__(self) -> str:
        return "one of " + ", ".join(repr(v) for v in self.values)


@dataclass(frozen=True)
class Optional:
    """``None`` or anything ``inner`` accepts."""

    inner: object

    def accepts(self, value) -> bool:
        return value is None or self.inner.accepts(value)

    def __str__(self) -> str:
        return f"None or {self.inner}"


@dataclass(frozen=True)
class AnyOf:
    """Anything one of ``options`` (constraints) accepts."""

    options: tuple

    def accepts(self, value) -> bool:
        return any(option.accepts(value) for option in self.options)

    def __str__(self) -> str:
        return " or ".join(str(option) for option in self.options)


@dataclass(frozen=True)
class InstanceOf:
    """An instance of ``types`` (a class or a tuple of classes), described as ``description``."""

    types: type | tuple
    description: str = ""

    def accepts(self, value) -> bool:
        return isinstance(value, self.types)

    def __str__(self) -> str:
        if self.description:
            return self.description
        types = self.types if isinstance(self.types, tuple) else (self.types,)
        return "an instance of " + " or ".join(t.__name__ for t in types)


@dataclass(frozen=True)
class Callable:
    """A callable (function, CasADi Function, ...)."""

    def accepts(self, value) -> bool:
        return callable(value)

    def __str__(self) -> str:
        return "a callable"


@dataclass(frozen=True)
class Sequence:
    """A list, tuple or 1-D array of at least ``min_len`` items, each accepted by ``inner``."""

    inner: object
    min_len: int = 1

    def accepts(self, value) -> bool:
        if not isinstance(value, (list, tuple, np.ndarray)) or np.ndim(value) != 1 or len(value) < self.min_len:
            return False
        return all(self.inner.accepts(item) for item in value)

    def __str__(self) -> str:
        return f"a sequence of at least {self.min_len} item(s), each {self.inner}"


def validate_params(owner: str, params: dict, constraints: dict) -> None:
    """Raise :class:`InvalidParameterError` for the first parameter its constraint rejects."""
    for name, constraint in constraints.items():
        if name in params and not constraint.accepts(params[name]):
            raise InvalidParameterError(
                f"The {name!r} parameter of {owner} must be {constraint}. Got {params[name]!r} instead."
            )


def check_array(name: str, value, shape_tail: tuple, *, ndim: tuple = (1, 2), finite: bool = True) -> np.ndarray:
    """Convert to a float array, check its number of dimensions and trailing shape."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim not in ndim:
        raise ValueError(f"{name}: expected {' or '.join(map(str, ndim))} dimensions, got shape {arr.shape}")
    tail = arr.shape[arr.ndim - len(shape_tail):] if shape_tail else ()
    if tuple(tail) != tuple(shape_tail):
        raise ValueError(f"{name}: expected trailing shape {tuple(shape_tail)}, got {arr.shape}")
    if finite and not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or infinity")
    return arr


def require_fitted(estimator, attribute: str) -> None:
    """Raise scikit-learn's ``NotFittedError`` unless ``attribute`` is set: the check of
    ``check_is_fitted`` at the cost of one attribute lookup, for methods called every step."""
    if not hasattr(estimator, attribute):
        raise NotFittedError(
            f"This {type(estimator).__name__} instance is not fitted yet. Call 'fit' with appropriate arguments "
            "before using this estimator."
        )
