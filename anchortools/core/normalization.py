"""z-score normalisation fit on valid training data."""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

__all__ = ["ZScore", "DEFAULT_EPS", "saved_scalers"]

#: The paper's epsilon in (x - mu) / (sigma + eps): keeps constant dimensions (e.g. the clamped
#: base point of the rod) finite.
DEFAULT_EPS = 1e-8


class ZScore(BaseEstimator):
    """``z = (v - mean_) / scale_`` with ``scale_ = std + eps`` per dimension.

    Parameters
    ----------
    eps : float, default=1e-8
        Added to every standard deviation (> 0).

    Attributes
    ----------
    mean_, std_, scale_ : arrays (d,)
    """

    def __init__(self, eps: float = DEFAULT_EPS):
        self.eps = eps

    def fit(self, V, y=None):
        """Fit on samples V of shape (..., d); leading axes are pooled.

        Parameters
        ----------
        V : array (..., d)
            Finite samples, physical units; at least one.
        y : None
            Ignored (scikit-learn convention).

        Returns
        -------
        self : ZScore
        """
        eps = float(self.eps)
        if not np.isfinite(eps) or eps <= 0:
            raise ValueError(f"ZScore: eps must be a finite number > 0, got {self.eps!r}")
        V = np.asarray(V, dtype=float)
        V = V.reshape(-1, V.shape[-1])
        if V.shape[0] == 0 or not np.isfinite(V).all():
            raise ValueError("ZScore: needs at least one sample and finite values")
        self.mean_ = V.mean(axis=0)
        self.std_ = V.std(axis=0)
        self.scale_ = self.std_ + eps
        return self

    def set_arrays(self, mean, std):
        """Restore a fit from saved deviations. Returns self.

        Parameters
        ----------
        mean, std : arrays (d,)
            ``mean_`` and ``std_`` (``std >= 0``; ValueError otherwise).
        """
        mean, std = np.asarray(mean, dtype=float), np.asarray(std, dtype=float)
        if mean.ndim != 1 or std.shape != mean.shape:
            raise ValueError(f"ZScore: mean {mean.shape} and std {std.shape} must be arrays of one shape (d,)")
        if (std < 0).any():
            raise ValueError(f"deviations must be non-negative, got {float(std.min())!r}")
        self.mean_, self.std_, self.scale_ = mean, std, std + float(self.eps)
        return self

    def transform(self, V) -> np.ndarray:
        """Normalise: ``(V - mean_) / scale_``.

        Parameters
        ----------
        V : array (..., d)
            Samples in physical units.

        Returns
        -------
        array (..., d)
            Normalised samples.
        """
        check_is_fitted(self, "mean_")
        return (np.asarray(V, dtype=float) - self.mean_) / self.scale_

    def inverse_transform(self, Z) -> np.ndarray:
        """Undo :meth:`transform`: ``Z * scale_ + mean_``.

        Parameters
        ----------
        Z : array (..., d)
            Normalised samples.

        Returns
        -------
        array (..., d)
            Samples in physical units.
        """
        check_is_fitted(self, "mean_")
        return np.asarray(Z, dtype=float) * self.scale_ + self.mean_


def saved_scalers(arrays: dict, eps: float = DEFAULT_EPS) -> tuple[ZScore, ZScore]:
    """The state and input normalisers of a saved fit (arrays ``x_scaler/mean``, ``x_scaler/std``,
    ``u_scaler/mean``, ``u_scaler/std``).

    Parameters
    ----------
    arrays : dict
        A model's saved arrays.
    eps : float, default=1e-8
        The model's ``eps``.

    Returns
    -------
    x_scaler, u_scaler : ZScore

    Raises
    ------
    ValueError
        Naming the array that does not fit.
    """
    out = []
    for name in ("x_scaler", "u_scaler"):
        try:
            out.append(ZScore(eps).set_arrays(arrays[f"{name}/mean"], arrays[f"{name}/std"]))
        except ValueError as exc:
            raise ValueError(f"array '{name}/std': {exc}") from None
    return out[0], out[1]
