"""Common base of the extra baselines (N4SID, linear SINDYc, MLP direct dynamics): z-scoring.

Each of them learns a one-step map on **z-scored** coordinates: the state ``x`` (physical
units) becomes ``z = (x - mean) / (std + eps)`` and the input ``u`` becomes ``v`` likewise, with
statistics pooled over all training samples. State dimensions that do not vary on the training
data (spread of ``z`` at most ``CONSTANT_SPREAD``, e.g. the clamped base point of the continuum
arm, or round-off noise on it) are left out of the model and predicted as their training mean.
The model proper maps the *varying* coordinates ``z_v`` and ``v`` to the next ``z_v``.

With a ``history`` h > 0 (MLP, SINDYc; :mod:`anchortools.models.baselines._embedding`) the model
proper sees the normalised embedded state ``zeta_k = [z_k; z_{k-1}; ...; z_{k-h}; v_{k-1}; ...;
v_{k-h}]`` (the varying coordinates of every past state, the normalised past inputs) beside
``v_k``, and still predicts the next ``z_v``; the physical embedded state ``[x_k; ...; u_{k-h}]``
of the CasADi form is normalised slot by slot. N4SID needs no history: its latent state carries
the past.

Users pass and receive physical units (:class:`anchortools.core.estimator.Predictor`'s ``step``,
``rollout`` and ``score``); the normalised-space helpers here are private. They come in numpy
and CasADi versions (for the subclasses' state-space form,
:class:`~anchortools.core.capabilities.CasadiForm`), and the scalers and the mask of varying
dimensions are saved as the arrays ``x_scaler/*``, ``u_scaler/*`` and ``state/varying``
(:class:`~anchortools.core.capabilities.SavesArrays`).
"""

from __future__ import annotations

import importlib

import casadi as ca
import numpy as np

from anchortools.core.estimator import Predictor
from anchortools.core.normalization import DEFAULT_EPS, ZScore, saved_scalers
from anchortools.core.samples import Trajectories
from anchortools.models.baselines._embedding import DelayEmbedding, embed_sequences

__all__ = ["CONSTANT_SPREAD", "NormalisedStatePredictor", "require_optional"]

#: A state dimension whose z-scored training values span at most this is treated as constant.
CONSTANT_SPREAD = 1e-6

#: Install hint for the optional third-party libraries.
EXTRA_HINT = 'pip install "anchortools[baselines]"'


def require_optional(module: str, owner: str, package: str):
    """Import an optional library, or raise ImportError naming the extra that provides it.

    Parameters
    ----------
    module : str
        Module to import (e.g. ``"pysindy"``).
    owner : str
        Name of the class that needs it, for the message.
    package : str
        Distribution name with version bound, for the message (e.g. ``"pysindy>=2"``).

    Returns
    -------
    module
        The imported module.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{owner} needs the optional library {package!r}, which is not installed: "
                          f"{EXTRA_HINT}  (or pip install {package!r})") from exc


class NormalisedStatePredictor(DelayEmbedding, Predictor):
    """Base class: a one-step map on z-scored coordinates, used in physical units.

    Subclasses call :meth:`_fit_normalisation` in ``_fit`` (then :meth:`_pairs` for the
    regression pairs), set the attribute named by ``_fitted_attr`` last, and implement
    ``_step_normalised(zeta, v)``: zeta (m, n_y (h + 1) + n_u h), the normalised embedded state
    (the varying state coordinates z when memoryless), v (m, n_u) -> the next z (m, n_y); and,
    for the CasADi form, ``_casadi_step_normalised(zeta, v)``, the same of CasADi columns.

    Attributes (after ``fit``)
    --------------------------
    x_scaler_, u_scaler_ : ZScore
        State and input normalisation (``eps`` = 1e-8, the toolkit's default).
    varying_ : bool array (n_x,)
        State dimensions the model predicts; the others are held at ``x_scaler_.mean_``.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`anchortools.core.estimator.Predictor`.
    """

    _fitted_attr = "x_scaler_"

    # ------------------------------------------------------------------ fitting helpers
    def _fit_normalisation(self, sets: list[Trajectories]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Fit the scalers on all training samples; return per set (z_v (n_traj, T, n_v), v (n_traj, T, n_u))."""
        x_all = np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])
        u_all = np.concatenate([s.u.reshape(-1, s.n_u) for s in sets])
        x_scaler = ZScore(DEFAULT_EPS).fit(x_all)
        u_scaler = ZScore(DEFAULT_EPS).fit(u_all)
        z_all = x_scaler.transform(x_all)
        varying = (z_all.max(axis=0) - z_all.min(axis=0)) > CONSTANT_SPREAD
        if not varying.any():
            raise ValueError(f"{type(self).__name__}: every state dimension is constant on the training data")
        self.x_scaler_, self.u_scaler_, self.varying_ = x_scaler, u_scaler, varying
        return [(x_scaler.transform(s.x)[..., varying], u_scaler.transform(s.u)) for s in sets]

    def _pairs(self, normalised_sets):
        """Stacked one-step pairs (zeta_k, v_k, z_{k+1}) of normalised sets: zeta the normalised
        embedded state (the past before each trajectory's first sample at rest at its first
        state with zero input), z itself when memoryless."""
        v_rest = self.u_scaler_.transform(np.zeros(self.u_scaler_.mean_.shape))
        zetas = [embed_sequences(z, v, self._history, v_rest) for z, v in normalised_sets]
        z0 = np.concatenate([zeta[:, :-1].reshape(-1, zeta.shape[2]) for zeta in zetas])
        v0 = np.concatenate([v[:, :-1].reshape(-1, v.shape[2]) for _, v in normalised_sets])
        z1 = np.concatenate([z[:, 1:].reshape(-1, z.shape[2]) for z, _ in normalised_sets])
        return z0, v0, z1

    # ------------------------------------------------------------------ prediction
    def _step_normalised(self, z, v):  # pragma: no cover - abstract
        raise NotImplementedError

    def _casadi_step_normalised(self, zeta, v):  # pragma: no cover - abstract
        raise NotImplementedError

    def _normalised_embedding(self, z):
        """zeta of physical embedded states z (m, n_z): each state slot by :meth:`_to_normalised`,
        each input slot z-scored (:meth:`_to_normalised` of z when memoryless)."""
        h = self._history
        if h == 0:
            return self._to_normalised(z)
        m, n_x, n_u = z.shape[0], self.n_x_, self.n_u_
        states = self._to_normalised(z[:, : n_x * (h + 1)].reshape(m, h + 1, n_x)).reshape(m, -1)
        inputs = self.u_scaler_.transform(z[:, n_x * (h + 1):].reshape(m, h, n_u)).reshape(m, -1)
        return np.concatenate([states, inputs], axis=1)

    def _next_state(self, z, u):
        """The next physical state from embedded states z (m, n_z) under u (m, n_u)."""
        with np.errstate(all="ignore"):
            return self._to_physical(self._step_normalised(self._normalised_embedding(z), self.u_scaler_.transform(u)))

    def _casadi_next(self, z, u):
        """:meth:`_next_state` of CasADi columns (n_z x 1), (n_u x 1)."""
        return self._casadi_to_physical(self._casadi_step_normalised(self._casadi_normalised_embedding(z),
                                                                     self._casadi_input(u)))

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

    # ------------------------------------------------------------------ CasADi versions
    def _casadi_to_normalised(self, x):
        """:meth:`_to_normalised` of a CasADi column ``x`` (n_x x 1) -> (n_y x 1)."""
        sc, idx = self.x_scaler_, np.flatnonzero(self.varying_)
        return (x[idx.tolist()] - ca.DM(sc.mean_[idx])) / ca.DM(sc.scale_[idx])

    def _casadi_to_physical(self, z):
        """:meth:`_to_physical` of a CasADi column ``z`` (n_y x 1) -> (n_x x 1): the varying
        dimensions scattered by a 0/1 matrix, the constant ones added as their training mean."""
        sc, idx = self.x_scaler_, np.flatnonzero(self.varying_)
        varying = z * ca.DM(sc.scale_[idx]) + ca.DM(sc.mean_[idx])
        if idx.size == self.n_x_:
            return varying
        scatter = ca.DM.triplet(idx.tolist(), list(range(idx.size)), ca.DM.ones(idx.size), self.n_x_, idx.size)
        return ca.mtimes(scatter, varying) + ca.DM(np.where(self.varying_, 0.0, sc.mean_))

    def _casadi_input(self, u):
        """The normalised input of a CasADi column ``u`` (n_u x 1), physical units."""
        sc = self.u_scaler_
        return (u - ca.DM(sc.mean_)) / ca.DM(sc.scale_)

    def _casadi_normalised_embedding(self, z):
        """:meth:`_normalised_embedding` of a CasADi column ``z`` (n_z x 1)."""
        h, n_x, n_u = self._history, self.n_x_, self.n_u_
        if h == 0:
            return self._casadi_to_normalised(z)
        off = n_x * (h + 1)
        return ca.vertcat(*(self._casadi_to_normalised(z[n_x * i: n_x * (i + 1)]) for i in range(h + 1)),
                          *(self._casadi_input(z[off + n_u * j: off + n_u * (j + 1)]) for j in range(h)))

    # ------------------------------------------------------------------ saved arrays
    def _normalisation_arrays(self) -> dict:
        """``x_scaler/mean``, ``x_scaler/std`` (n_x,), ``u_scaler/*`` (n_u,) and the 0/1 mask
        ``state/varying`` (n_x,) of the varying state dimensions."""
        return {"x_scaler/mean": self.x_scaler_.mean_, "x_scaler/std": self.x_scaler_.std_,
                "u_scaler/mean": self.u_scaler_.mean_, "u_scaler/std": self.u_scaler_.std_,
                "state/varying": self.varying_.astype(np.int64)}

    @staticmethod
    def _normalisation_shapes(n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`_normalisation_arrays`."""
        return {"x_scaler/mean": (n_x, "f"), "x_scaler/std": (n_x, "f"), "u_scaler/mean": (n_u, "f"),
                "u_scaler/std": (n_u, "f"), "state/varying": (n_x, "i")}

    def _set_normalisation_arrays(self, arrays: dict) -> int:
        """Restore the scalers, ``varying_`` and ``state_std_`` (the training deviations, equal
        to ``x_scaler_.std_``); returns the number n_y of varying dimensions."""
        self.x_scaler_, self.u_scaler_ = saved_scalers(arrays, DEFAULT_EPS)
        varying = np.asarray(arrays["state/varying"])
        if not np.isin(varying, (0, 1)).all() or not varying.any():
            raise ValueError("array 'state/varying': a 0/1 mask with at least one varying dimension expected")
        self.varying_ = varying.astype(bool)
        self.state_std_ = self.x_scaler_.std_
        return int(self.varying_.sum())
