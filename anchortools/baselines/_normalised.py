"""Common machinery of the extra baselines (N4SID, linear SINDYc, MLP direct dynamics).

Each of them learns a one-step map on **z-scored** coordinates: the state ``x`` (physical
units) becomes ``z = (x - mean) / (std + eps)`` and the input ``u`` becomes ``v`` likewise, with
statistics pooled over all training samples. State dimensions that do not vary on the training
data (spread of ``z`` at most ``CONSTANT_SPREAD``, e.g. the clamped base point of the continuum
arm, or round-off noise on it) are left out of the model and predicted as their training mean.
The model proper maps the *varying* coordinates ``z_v`` and ``v`` to the next ``z_v``.

Users pass and receive physical units. Rollouts go through the core
:func:`anchortools.rollouts.rollout_map`, so they never raise on divergence.
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral, Real

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from .._validation import check_array
from ..samples import Trajectories
from ..normalization import DEFAULT_EPS, ZScore
from ..rollouts import rollout_map
from .snapshots import snapshot_pairs

__all__ = ["CONSTANT_SPREAD", "NormalisedStatePredictor", "trajectory_sets", "check_real", "check_int",
           "require_optional"]

#: A state dimension whose z-scored training values span at most this is treated as constant.
CONSTANT_SPREAD = 1e-6

#: Install hint for the optional third-party libraries.
EXTRA_HINT = 'pip install "anchortools[baselines]"'


def require_optional(module: str, owner: str, package: str):
    """Import an optional library, or raise ImportError naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{owner} needs the optional library {package!r}, which is not installed: "
                          f"{EXTRA_HINT}  (or pip install {package!r})") from exc


def check_real(owner, name, value, low=None, low_open=False, high=None):
    """A finite real number within the given bounds, as float; ValueError naming it otherwise."""
    if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(value):
        raise ValueError(f"{owner}: {name} must be a finite number, got {value!r}")
    if low is not None and (value <= low if low_open else value < low):
        raise ValueError(f"{owner}: {name} must be {'>' if low_open else '>='} {low}, got {value!r}")
    if high is not None and value > high:
        raise ValueError(f"{owner}: {name} must be <= {high}, got {value!r}")
    return float(value)


def check_int(owner, name, value, low=1, allow_none=False):
    """An integer >= low (or None when allowed); ValueError naming it otherwise."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, Integral) or value < low:
        raise ValueError(f"{owner}: {name} must be an integer >= {low}{' or None' if allow_none else ''}, "
                         f"got {value!r}")
    return int(value)


def trajectory_sets(trajectories, owner: str) -> list[Trajectories]:
    """The trajectory sets as a list, checked like :func:`snapshot_pairs` (same n_x, n_u, dt)."""
    snapshot_pairs(trajectories, owner)  # type and consistency checks, with the toolkit's messages
    return [trajectories] if isinstance(trajectories, Trajectories) else list(trajectories)


class NormalisedStatePredictor(BaseEstimator):
    """Base class: one-step prediction and vectorised rollout of a map on z-scored coordinates.

    Subclasses call :meth:`_fit_normalisation` in ``fit``, set the attribute named by
    ``_fitted_attr`` last, and implement ``_step_normalised(z, v)``: z (m, n_varying),
    v (m, n_u) -> (m, n_varying).

    Attributes (after ``fit``)
    --------------------------
    x_scaler_, u_scaler_ : ZScore
        State and input normalisation (``eps`` = 1e-8, the toolkit's default).
    varying_ : bool array (n_x,)
        State dimensions the model predicts; the others are held at ``x_scaler_.mean_``.
    n_x_, n_u_ : int
    dt_ : float
        Sample period of the training data (s).
    """

    _fitted_attr = "x_scaler_"

    # ------------------------------------------------------------------ fitting helpers
    def _fit_normalisation(self, trajectories, owner: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """Fit the scalers on all training samples; return per set (z_v (n_traj, T, n_v), v (n_traj, T, n_u))."""
        if trajectories is None:
            raise ValueError(f"{owner}: fit needs trajectories=Trajectories(...)")
        sets = trajectory_sets(trajectories, owner)
        x_all = np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])
        u_all = np.concatenate([s.u.reshape(-1, s.n_u) for s in sets])
        x_scaler = ZScore(DEFAULT_EPS).fit(x_all)
        u_scaler = ZScore(DEFAULT_EPS).fit(u_all)
        z_all = x_scaler.transform(x_all)
        varying = (z_all.max(axis=0) - z_all.min(axis=0)) > CONSTANT_SPREAD
        if not varying.any():
            raise ValueError(f"{owner}: every state dimension is constant on the training data")
        self.x_scaler_, self.u_scaler_, self.varying_ = x_scaler, u_scaler, varying
        self.n_x_, self.n_u_, self.dt_ = sets[0].n_x, sets[0].n_u, float(sets[0].dt)
        return [(x_scaler.transform(s.x)[..., varying], u_scaler.transform(s.u)) for s in sets]

    @staticmethod
    def _pairs(normalised_sets):
        """Stacked one-step pairs (z_k, v_k, z_{k+1}) of normalised sets."""
        z0 = np.concatenate([z[:, :-1].reshape(-1, z.shape[2]) for z, _ in normalised_sets])
        v0 = np.concatenate([v[:, :-1].reshape(-1, v.shape[2]) for _, v in normalised_sets])
        z1 = np.concatenate([z[:, 1:].reshape(-1, z.shape[2]) for z, _ in normalised_sets])
        return z0, v0, z1

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self):
        check_is_fitted(self, self._fitted_attr)

    def _check_xu(self, x, u, what):
        owner = f"{type(self).__name__}.{what}"
        x = check_array(f"{owner}: x", x, (self.n_x_,), ndim=(2,) if what == "rollout" else (1, 2))
        u = check_array(f"{owner}: u", u, (self.n_u_,), ndim=(x.ndim + (what == "rollout"),))
        if u.shape[0] != x.shape[0] and x.ndim == 2:
            raise ValueError(f"{owner}: x has {x.shape[0]} rows but u has {u.shape[0]}")
        return x, u

    def _step_normalised(self, z, v):  # pragma: no cover - abstract
        raise NotImplementedError

    def _to_normalised(self, x):
        """Varying z-scored state coordinates of physical states x (..., n_x) -> (..., n_y)."""
        sc = self.x_scaler_
        with np.errstate(all="ignore"):
            return ((x - sc.mean_) / sc.scale_)[..., self.varying_]

    def _to_physical(self, z):
        """Physical states (..., n_x) from varying normalised coordinates z (..., n_y); the
        constant dimensions take their training value."""
        sc = self.x_scaler_
        out = np.broadcast_to(sc.mean_, z.shape[:-1] + sc.mean_.shape).copy()
        with np.errstate(all="ignore"):
            out[..., self.varying_] = z * sc.scale_[self.varying_] + sc.mean_[self.varying_]
        return out

    def _step_unchecked(self, x, u):
        with np.errstate(all="ignore"):
            return self._to_physical(self._step_normalised(self._to_normalised(x), self.u_scaler_.transform(u)))

    def step(self, x, u) -> np.ndarray:
        """One-step prediction.

        Parameters
        ----------
        x : array (n, n_x) or (n_x,)
            States, physical units.
        u : array (n, n_u) or (n_u,)
            Inputs held over the step, physical units.

        Returns
        -------
        array of the shape of ``x``: predicted next states, physical units (inf/NaN where the
        map overflows).
        """
        self._check_fitted()
        x, u = self._check_xu(x, u, "step")
        return self._step_unchecked(np.atleast_2d(x), np.atleast_2d(u)).reshape(x.shape)

    def rollout(self, x0, u) -> np.ndarray:
        """Open-loop rollout, vectorised over trajectories.

        Parameters
        ----------
        x0 : array (n, n_x)
            Initial states, physical units.
        u : array (n, T, n_u)
            Inputs; ``u[:, k]`` is held from step k to k + 1.

        Returns
        -------
        array (n, T + 1, n_x)
            ``[:, 0]`` is ``x0``. Never raises on divergence: from the first step at which a
            trajectory's prediction is non-finite, all its entries are NaN.
        """
        self._check_fitted()
        x0, u = self._check_xu(x0, u, "rollout")
        return rollout_map(self._step_unchecked, x0, u)
