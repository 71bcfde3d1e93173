"""Common machinery of lifted linear predictors ``z_{k+1} = K z_k`` with ``z = [psi(x); u]``.

The state lift ``psi`` must reproduce the state in its first ``n_x`` features (Hermite and
identity lifts do), so the prediction is read back as ``x_{k+1} = (K z_k)[:n_x]`` and the next
step re-lifts ``x_{k+1}`` with the next input (Bruder et al.'s rollout). Operators are stored in
the column convention (``K`` of shape (d, d) acting on column vectors ``z``).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.utils.validation import check_is_fitted

from .._validation import check_array
from ..features import HermiteLift, Lift, make_lift
from ..rollouts import rollout_map

__all__ = ["LiftedLinearPredictor", "fit_state_lift", "spectral_radius"]


def spectral_radius(K) -> float:
    """Largest eigenvalue modulus of a square matrix (NaN if it holds non-finite entries)."""
    K = np.asarray(K, dtype=float)
    if not np.isfinite(K).all():
        return float("nan")
    return float(np.max(np.abs(np.linalg.eigvals(K))))


def fit_state_lift(lift, n_x: int, owner: str) -> Lift:
    """Fitted copy of ``lift`` (default ``HermiteLift(3)``) on ``n_x`` state columns, checked to
    return the raw state as its first ``n_x`` features."""
    lift = HermiteLift(3) if lift is None else lift
    if not isinstance(lift, (Lift, str, dict)):
        raise TypeError(f"{owner}: lift must be an anchortools.features Lift (or its name/spec), "
                        f"got {type(lift).__name__}")
    fitted = make_lift(lift if not isinstance(lift, Lift) else clone(lift)).fit_width(n_x)
    probe = np.random.default_rng(12345).uniform(-1.5, 1.5, (7, n_x))
    out = fitted.transform(probe)
    if out.shape[1] < n_x or not np.allclose(out[:, :n_x], probe, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{owner}: the state lift must return the state itself as its first n_x={n_x} features "
                         f"(e.g. HermiteLift or IdentityLift + ...); {type(lift).__name__} does not")
    return fitted


class LiftedLinearPredictor(BaseEstimator):
    """Base class: one-step prediction and vectorised open-loop rollout of a fitted operator.

    Subclasses set, in ``fit``: ``lift_`` (fitted state lift), ``koopman_`` (d, d), ``n_x_``,
    ``n_u_``, ``dt_`` and ``spectral_radius_``.
    """

    _fitted_attr = "koopman_"

    # ------------------------------------------------------------------ helpers
    def _check_fitted(self):
        check_is_fitted(self, self._fitted_attr)

    def lift_features(self, x, u) -> np.ndarray:
        """Lifted vectors ``z = [psi(x); u]``: x (N, n_x), u (N, n_u) -> (N, d)."""
        self._check_fitted()
        with np.errstate(all="ignore"):
            return np.hstack([self.lift_.transform(x), u])

    @property
    def n_features_(self) -> int:
        """Dimension d of the lifted space."""
        self._check_fitted()
        return self.koopman_.shape[0]

    def _check_xu(self, x, u, what):
        owner = f"{type(self).__name__}.{what}"
        x = check_array(f"{owner}: x", x, (self.n_x_,), ndim=(2,) if what == "rollout" else (1, 2))
        u = check_array(f"{owner}: u", u, (self.n_u_,), ndim=(x.ndim + (what == "rollout"),))
        if u.shape[0] != x.shape[0] and x.ndim == 2:
            raise ValueError(f"{owner}: x has {x.shape[0]} rows but u has {u.shape[0]}")
        return x, u

    # ------------------------------------------------------------------ prediction
    def step(self, x, u) -> np.ndarray:
        """One-step prediction.

        Parameters
        ----------
        x : array (n, n_x) or (n_x,)
            States, physical units.
        u : array (n, n_u) or (n_u,)
            Inputs held over the step.

        Returns
        -------
        array of the shape of ``x``: predicted next states (inf/NaN where the lift overflows).
        """
        self._check_fitted()
        x, u = self._check_xu(x, u, "step")
        return self._step_unchecked(np.atleast_2d(x), np.atleast_2d(u)).reshape(x.shape)

    def _step_unchecked(self, x, u):
        with np.errstate(all="ignore"):
            return self.lift_features(x, u) @ self.koopman_[: self.n_x_].T

    def rollout(self, x0, u) -> np.ndarray:
        """Open-loop rollout, re-lifting at every step, vectorised over trajectories.

        Parameters
        ----------
        x0 : array (n, n_x)
            Initial states.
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
