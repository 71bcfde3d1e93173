"""Common machinery of lifted linear predictors ``z_{k+1} = K z_k`` with ``z = [psi(x); u]``.

The state lift ``psi`` must reproduce the state in its first ``n_x`` features (Hermite and
identity lifts do), so the prediction is read back as ``x_{k+1} = (K z_k)[:n_x]`` and the next
step re-lifts ``x_{k+1}`` with the next input (Bruder et al.'s rollout). Operators are stored in
the column convention (``K`` of shape (d, d) acting on column vectors ``z``).

Because the rollout re-lifts every step, these models are memoryless by default: their internal
state (:class:`~anchortools.core.capabilities.CasadiForm`) is the state ``x`` itself, and
:meth:`LiftedLinearPredictor.casadi_step` is ``K[:n_x] [psi(x); u]`` with the lift's own CasADi
expression. With a ``history`` h > 0 (DMDc, EDMDKoopman), the lift acts on the delay-embedded
state ``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]``
(:mod:`anchortools.models.baselines._embedding`): ``x_{k+1} = K[:n_x] [psi(z_k); u_k]``, the past
slides one slot, and the operator's delay rows are the exact shift. The physics-prior and
residual Koopman models stay memoryless: the template's lifted space is that of the state.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import InstanceOf, Optional
from anchortools.core.estimator import Predictor
from anchortools.models.baselines._embedding import DelayEmbedding
from anchortools.models.features import HermiteLift, Lift, make_lift

__all__ = ["LIFT_CONSTRAINT", "LiftedLinearPredictor", "fit_state_lift", "spectral_radius"]

#: Constraint of a ``lift`` hyper-parameter: None (HermiteLift(3)), a Lift, or its name or spec.
LIFT_CONSTRAINT = Optional(InstanceOf((Lift, str, dict), "an anchortools.models.features Lift (or its name/spec)"))


def spectral_radius(K) -> float:
    """Largest eigenvalue modulus of a square matrix (NaN if it holds non-finite entries).

    Parameters
    ----------
    K : array (d, d)
        Square matrix.

    Returns
    -------
    float
    """
    K = np.asarray(K, dtype=float)
    if not np.isfinite(K).all():
        return float("nan")
    return float(np.max(np.abs(np.linalg.eigvals(K))))


def fit_state_lift(lift, n_x: int, owner: str) -> Lift:
    """Fitted copy of ``lift`` on ``n_x`` state columns, checked to return the raw state as its
    first ``n_x`` features.

    Parameters
    ----------
    lift : Lift, str, dict or None
        The lift, its name or spec (checked by :data:`LIFT_CONSTRAINT`); None is ``HermiteLift(3)``.
    n_x : int
        Number of state columns.
    owner : str
        Name used in error messages.

    Returns
    -------
    Lift
        Fitted (a clone when ``lift`` is a Lift object).
    """
    lift = HermiteLift(3) if lift is None else lift
    fitted = make_lift(lift if not isinstance(lift, Lift) else clone(lift)).fit_width(n_x)
    probe = np.random.default_rng(12345).uniform(-1.5, 1.5, (7, n_x))
    out = fitted.transform(probe)
    if out.shape[1] < n_x or not np.allclose(out[:, :n_x], probe, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{owner}: the state lift must return the state itself as its first n_x={n_x} features "
                         f"(e.g. HermiteLift or IdentityLift + ...); {type(lift).__name__} does not")
    return fitted


class LiftedLinearPredictor(DelayEmbedding, Predictor):
    """Base class: one-step prediction ``x+ = (K [psi(z); u])[:n_x]`` of a fitted lifted operator
    (rollouts re-lift every step), ``z`` the state, or with a ``history`` the delay-embedded
    state (:class:`~anchortools.models.baselines._embedding.DelayEmbedding`).

    Subclasses set, in ``_fit``: ``lift_`` (fitted lift of ``z``), ``spectral_radius_`` and, last,
    ``koopman_`` (d, d). The state-space form (:class:`~anchortools.core.capabilities.CasadiForm`)
    is ``z = x``, ``n_z_ = n_x_`` when memoryless.
    """

    _fitted_attr = "koopman_"

    def lift_features(self, x, u) -> np.ndarray:
        """Lifted vectors ``[psi(x); u]``.

        Parameters
        ----------
        x : array (N, n_z)
            States (embedded states with a history, :meth:`encode`), physical units.
        u : array (N, n_u)
            Inputs.

        Returns
        -------
        array (N, d)
            inf/NaN where the lift overflows.
        """
        check_is_fitted(self, self._fitted_attr)
        with np.errstate(all="ignore"):
            return np.hstack([self.lift_.transform(x), u])

    @property
    def n_features_(self) -> int:
        """Dimension d of the lifted space."""
        check_is_fitted(self, self._fitted_attr)
        return self.koopman_.shape[0]

    def _next_state(self, z, u):
        """``x_{k+1} = K[:n_x] [psi(z); u]``, physical units."""
        with np.errstate(all="ignore"):
            return np.hstack([self.lift_.transform(z), u]) @ self.koopman_[: self.n_x_].T

    def _casadi_next(self, z, u):
        """:meth:`_next_state` of CasADi columns (n_z x 1), (n_u x 1)."""
        return ca.mtimes(ca.DM(self.koopman_[: self.n_x_]), ca.vertcat(self.lift_.casadi(z), u))

    # ------------------------------------------------------------------ saved arrays (helpers)
    def _operator_arrays(self) -> dict:
        """``operator/koopman`` (d, d), ``fit/n_pairs`` and the training deviations ``state/std`` (n_x,)."""
        check_is_fitted(self, self._fitted_attr)
        return {"operator/koopman": self.koopman_, "fit/n_pairs": np.array(self.n_pairs_), "state/std": self.state_std_}

    @staticmethod
    def _operator_shapes(d: int, n_x: int) -> dict:
        """Shapes of :meth:`_operator_arrays` for a lifted space of dimension d."""
        return {"operator/koopman": (d, d, "f"), "fit/n_pairs": ("i",), "state/std": (n_x, "f")}

    def _set_operator_arrays(self, arrays: dict, lift: Lift, n_x: int, n_u: int) -> None:
        """Restore ``lift_`` (the fitted lift of the state, or of the embedded state), ``state_std_``,
        ``n_pairs_``, ``spectral_radius_`` and, last, ``koopman_``."""
        d = lift.n_output_features_ + n_u
        K = np.asarray(arrays["operator/koopman"], dtype=float)
        std = np.asarray(arrays["state/std"], dtype=float)
        if K.shape != (d, d):
            raise ValueError(f"array 'operator/koopman': shape {K.shape}, the lift and inputs need {(d, d)}")
        if std.shape != (n_x,) or (std < 0).any():
            raise ValueError(f"array 'state/std': non-negative deviations of shape ({n_x},) expected")
        self.lift_, self.state_std_, self.n_pairs_ = lift, std, int(arrays["fit/n_pairs"])
        self.spectral_radius_ = spectral_radius(K)
        self.koopman_ = K
