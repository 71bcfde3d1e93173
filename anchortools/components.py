"""The fitted maps the predictors are built from, all acting in normalised coordinates.

* :class:`EquilibriumPrior` -- ridge map ``P(u) = phi_u(u) W_P + b`` fitted on D2 (Eq. 1).
* :class:`NeuralPrior` -- an MLP ``f_theta(u)`` fitted on D2 (trained with scikit-learn).
* :class:`Residual` -- ridge map ``R(z) = clip(phi_z(z) W_R + b, +-clip)`` fitted on D1 (Eq. 5).

Besides ``fit``/``predict`` each offers the bounds the stability certificate (Prop. 1) needs
over a box of inputs: an enclosing interval of every output (``output_box``) and, for the
residual, a Lipschitz constant with respect to its state argument.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import ConvergenceWarning
from sklearn.utils.validation import check_is_fitted

from ._validation import Interval, Optional, Options, validate_params
from .features import make_lift
from .ridge import ridge_regression

__all__ = ["EquilibriumPrior", "NeuralPrior", "Residual"]


def _check_xy(owner, X, Y):
    X = np.asarray(X, dtype=float)
    Y = np.asarray(Y, dtype=float)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
        raise ValueError(f"{owner}.fit: expected X (N, d) and Y (N, m) with equal N, got {X.shape} and {Y.shape}")
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise ValueError(f"{owner}.fit: training data contain NaN or infinity")
    return X, Y


def _affine_box(W, b, flo, fhi):
    """Exact per-output interval of ``f @ W + b`` over the feature box [flo, fhi]."""
    center, radius = (flo + fhi) / 2, (fhi - flo) / 2
    mid = center @ W + b
    half = radius @ np.abs(W)
    return mid - half, mid + half


def _box_norm(lo, hi) -> float:
    """Largest Euclidean norm of a point in the box [lo, hi]."""
    return float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))


def _vertices(lo, hi):
    return np.array(list(itertools.product(*zip(lo, hi))))


class _LiftedRidge(BaseEstimator):
    """``phi(v) @ coef_ + intercept_``, fitted by ridge regression on lifted features."""

    _parameter_constraints = {
        "alpha": Interval(0, None, "left"),
        "fit_intercept": Options((True, False)),
    }

    def fit(self, X, Y):
        X, Y = _check_xy(type(self).__name__, X, Y)
        validate_params(type(self).__name__, self.get_params(deep=False), self._parameter_constraints)
        self.lift_ = make_lift(self.lift).fit(X)
        self.coef_, self.intercept_ = ridge_regression(
            self.lift_.transform(X), Y, self.alpha, fit_intercept=self.fit_intercept
        )
        self.n_features_in_ = X.shape[1]
        self.n_outputs_ = Y.shape[1]
        return self

    def _linear_predict(self, X):
        check_is_fitted(self, "coef_")
        return self.lift_.transform(np.asarray(X, dtype=float)) @ self.coef_ + self.intercept_

    def _linear_box(self, lo, hi):
        return _affine_box(self.coef_, self.intercept_, *self.lift_.feature_box(lo, hi))

    # persistence: parameters go to JSON, fitted arrays to npz
    def _arrays(self) -> dict:
        check_is_fitted(self, "coef_")
        return {"coef": self.coef_, "intercept": self.intercept_}

    def _restore(self, arrays: dict, n_features_in: int):
        self.lift_ = make_lift(self.lift).fit_width(n_features_in)
        self.coef_, self.intercept_ = arrays["coef"], arrays["intercept"]
        if self.coef_.shape != (self.lift_.n_output_features_, self.intercept_.shape[0]):
            raise ValueError(
                f"{type(self).__name__}: stored coefficients {self.coef_.shape} do not fit lift "
                f"{self.lift_.to_spec()} of {n_features_in} inputs"
            )
        self.n_features_in_, self.n_outputs_ = n_features_in, self.intercept_.shape[0]
        return self


class EquilibriumPrior(_LiftedRidge):
    """Equilibrium map ``P(u) = phi_u(u) @ coef_ + intercept_`` (Eq. 1), normalised coordinates.

    Parameters
    ----------
    lift : Lift, str or dict, default="identity"
        Feature lift phi_u of the input.
    alpha : float, default=1e-3
        Ridge weight lambda_P (>= 0).
    fit_intercept : bool, default=True
        Fit an unpenalised bias. The paper omits it, reasoning that z-scoring centres the data;
        but D2 is normalised with D1's statistics, so its mean is not zero and an affine
        equilibrium map (e.g. ``(I - A)^-1 B u`` of a linear plant seen through the scaler) is
        only recovered exactly with a bias. Set False for the paper's exact form.

    Attributes
    ----------
    lift_ : Lift
    coef_ : array (d_u, n_x)
    intercept_ : array (n_x,)
    """

    def __init__(self, lift="identity", alpha=1e-3, fit_intercept=True):
        self.lift = lift
        self.alpha = alpha
        self.fit_intercept = fit_intercept

    def predict(self, U) -> np.ndarray:
        """P(u) for U (N, n_u) -> (N, n_x)."""
        return self._linear_predict(U)

    def output_box(self, lo, hi):
        """Per-dimension interval of P over the input box (exact for linear lifts)."""
        return self._linear_box(lo, hi)

    def norm_bound(self, lo, hi) -> tuple[float, bool]:
        """(M_P, exact): sup ||P(u)|| over the box. Exact (a vertex maximum, ||P|| being convex)
        for linear lifts of up to 16 inputs; otherwise the norm of the enclosing output box."""
        if self.lift_.linear_map_ is not None and self.n_features_in_ <= 16:
            return float(np.linalg.norm(self.predict(_vertices(lo, hi)), axis=1).max()), True
        return _box_norm(*self.output_box(lo, hi)), False


class Residual(_LiftedRidge):
    """Residual map ``R(z) = clip(phi_z(z) @ coef_ + intercept_, -clip, clip)`` (Eq. 4-5).

    Parameters
    ----------
    lift : Lift, str or dict, default="identity"
        Feature lift phi_z of the regressor z = [state; input].
    alpha : float, default=1.0
        Ridge weight lambda_R (>= 0).
    fit_intercept : bool, default=True
        Fit an unpenalised bias (see :class:`EquilibriumPrior`).
    clip : float or None, default=None
        Saturate each output to [-clip, clip] during prediction (the paper's clip_r).

    Attributes
    ----------
    lift_ : Lift
    coef_ : array (d_z, n_x)
    intercept_ : array (n_x,)
    """

    _parameter_constraints = {**_LiftedRidge._parameter_constraints, "clip": Optional(Interval(0, None, "neither"))}

    def __init__(self, lift="identity", alpha=1.0, fit_intercept=True, clip=None):
        self.lift = lift
        self.alpha = alpha
        self.fit_intercept = fit_intercept
        self.clip = clip

    def predict(self, Z) -> np.ndarray:
        """R(z) for Z (N, d_z) -> (N, n_x)."""
        out = self._linear_predict(Z)
        return out if self.clip is None else np.clip(out, -self.clip, self.clip)

    def output_box(self, lo, hi):
        flo, fhi = self._linear_box(lo, hi)
        if self.clip is not None:
            flo, fhi = np.clip(flo, -self.clip, self.clip), np.clip(fhi, -self.clip, self.clip)
        return flo, fhi

    def norm_bound(self, lo, hi) -> float:
        """M_R: an upper bound of sup ||R(z)|| over the box (interval arithmetic)."""
        return _box_norm(*self.output_box(lo, hi))

    def _state_jacobian(self, state_mask):
        """For a linear lift: d R / d z_state as a (n_state, n_x) matrix, else None."""
        J = self.lift_.linear_map_
        return None if J is None else J[state_mask] @ self.coef_

    def lipschitz_bound(self, lo, hi, state_mask) -> tuple[float, bool]:
        """(L_R, exact): Lipschitz constant of R in the state entries ``state_mask`` (bool (d_z,))
        over the box. Exact -- the spectral norm of the constant Jacobian -- for linear lifts
        (saturation only lowers it); otherwise ``||coef_||_2 * ||g||_2`` with g the per-feature
        gradient bounds, a valid upper bound since ||J|| <= ||J||_F."""
        check_is_fitted(self, "coef_")
        state_mask = np.asarray(state_mask, dtype=bool)
        J = self._state_jacobian(state_mask)
        if J is not None:
            return float(np.linalg.norm(J, 2)), True
        g = self.lift_.gradient_bounds(lo, hi, state_mask)
        return float(np.linalg.norm(self.coef_, 2) * np.linalg.norm(g)), False

    def enforce_lipschitz(self, target: float, lo, hi, state_mask) -> float:
        """Shrink the coefficients so that ``lipschitz_bound <= target``; returns the factor
        applied (1 when nothing changed). For a linear lift whose state features are plain
        copies of state entries, only the singular values of the state block above ``target``
        are clipped (the nearest such matrix); otherwise the whole map is scaled."""
        L, _ = self.lipschitz_bound(lo, hi, state_mask)
        if L <= target:
            return 1.0
        J = self.lift_.linear_map_
        if J is not None:
            Js = J[np.asarray(state_mask, dtype=bool)]
            rows = Js.argmax(axis=1)
            if len(set(rows.tolist())) == rows.size and np.array_equal(Js, np.eye(J.shape[1])[rows]):
                U, s, Vt = np.linalg.svd(self.coef_[rows], full_matrices=False)
                self.coef_ = self.coef_.copy()
                self.coef_[rows] = (U * np.minimum(s, target)) @ Vt
                return float(target / L)
        self.coef_ = self.coef_ * (target / L)
        return float(target / L)


def _relu(a):
    return np.maximum(a, 0.0)


#: Fitted MLP weights by (hyper-parameters, data digest): NEURAL PRIOR, NEURAL HYBRID and every
#: grid point of their selection train the identical, seeded network on the same D2, so it is
#: trained once per process. Small, so it never holds more than a few networks.
_MLP_CACHE: dict = {}
_MLP_CACHE_SIZE = 4


def _digest(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(str(a.shape).encode())
    return h.hexdigest()


class NeuralPrior(BaseEstimator):
    """Neural equilibrium map ``f_theta(u)``: a ReLU MLP trained on D2 with scikit-learn's
    ``MLPRegressor`` (Adam, validation-based early stopping, seeded). Prediction is a plain
    numpy forward pass of the stored weights, so a saved model needs no pickle.

    Parameters
    ----------
    hidden_layer_sizes : tuple of int, default=(128, 256, 256)
        The authors' artifact uses 3 -> (128, 256, 256) -> 144.
    alpha : float, default=1e-4
        L2 weight penalty.
    learning_rate_init : float, default=1e-3
    max_iter : int, default=200
        Maximum epochs.
    batch_size : int, default=128
    validation_fraction : float, default=0.1
        Fraction of D2 held out for early stopping.
    n_iter_no_change : int, default=10
        Early-stopping patience (epochs).
    random_state : int, default=0

    Attributes
    ----------
    coefs_, intercepts_ : lists of arrays
        Layer weights (d_in, d_out) and biases.
    n_iter_ : int
        Epochs run.
    validation_score_ : float
        Best validation R^2 reached.
    """

    _parameter_constraints = {
        "alpha": Interval(0, None, "left"),
        "learning_rate_init": Interval(0, None, "neither"),
        "max_iter": Interval(1, None, "left", integer=True),
        "batch_size": Interval(1, None, "left", integer=True),
        "validation_fraction": Interval(0, 1, "neither"),
        "n_iter_no_change": Interval(1, None, "left", integer=True),
        "random_state": Interval(0, None, "left", integer=True),
    }

    def __init__(
        self,
        hidden_layer_sizes=(128, 256, 256),
        alpha=1e-4,
        learning_rate_init=1e-3,
        max_iter=200,
        batch_size=128,
        validation_fraction=0.1,
        n_iter_no_change=10,
        random_state=0,
    ):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state

    def _check_params(self):
        validate_params(type(self).__name__, self.get_params(deep=False), self._parameter_constraints)
        sizes = tuple(self.hidden_layer_sizes)
        if not sizes or any(not isinstance(s, (int, np.integer)) or s < 1 for s in sizes):
            raise ValueError(f"NeuralPrior: hidden_layer_sizes must be positive integers, got {self.hidden_layer_sizes!r}")
        return sizes

    def fit(self, U, X):
        sizes = self._check_params()
        U, X = _check_xy(type(self).__name__, U, X)
        key = (repr(sorted(self.get_params(deep=False).items())), _digest(U, X))
        if key not in _MLP_CACHE:
            self._train(U, X, sizes)
            if len(_MLP_CACHE) >= _MLP_CACHE_SIZE:
                _MLP_CACHE.pop(next(iter(_MLP_CACHE)))
            _MLP_CACHE[key] = self._arrays()
        else:
            self._restore({k: v.copy() for k, v in _MLP_CACHE[key].items()}, U.shape[1])
        return self

    def _train(self, U, X, sizes):
        from sklearn.neural_network import MLPRegressor

        mlp = MLPRegressor(
            hidden_layer_sizes=sizes,
            activation="relu",
            solver="adam",
            alpha=self.alpha,
            batch_size=min(self.batch_size, U.shape[0]),
            learning_rate_init=self.learning_rate_init,
            max_iter=self.max_iter,
            early_stopping=True,
            validation_fraction=self.validation_fraction,
            n_iter_no_change=self.n_iter_no_change,
            random_state=self.random_state,
        )
        # Outputs (nearly) constant on D2 -- every velocity at rest, round-off-level entries --
        # are copied, not learned: scikit-learn's early stopping scores the mean R^2 over
        # outputs, which a constant target turns into -inf and so into noise. X is in the
        # normalised units of D1, so "nearly" means a spread below 1e-6 training deviations.
        spread = X.max(axis=0) - X.min(axis=0)
        self.varying_ = spread > 1e-6
        self.constant_ = np.where(self.varying_, 0.0, X.mean(axis=0))
        if not self.varying_.any():
            raise ValueError("NeuralPrior.fit: every output is constant on the training data")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)  # max_iter is a budget here
            mlp.fit(U, X[:, self.varying_])
        self.coefs_ = [np.asarray(w) for w in mlp.coefs_]
        self.intercepts_ = [np.asarray(b) for b in mlp.intercepts_]
        self.n_iter_ = int(mlp.n_iter_)
        self.validation_score_ = float(mlp.best_validation_score_)
        self.n_features_in_, self.n_outputs_ = U.shape[1], X.shape[1]

    def _scatter(self, varying_part, constant_part):
        out = np.broadcast_to(constant_part, varying_part.shape[:-1] + (self.n_outputs_,)).copy()
        out[..., self.varying_] = varying_part
        return out

    def predict(self, U) -> np.ndarray:
        """f_theta(u) for U (N, n_u) -> (N, n_x)."""
        check_is_fitted(self, "coefs_")
        a = np.asarray(U, dtype=float)
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            a = a @ W + b
            if i < len(self.coefs_) - 1:
                a = _relu(a)
        return self._scatter(a, self.constant_)

    def output_box(self, lo, hi):
        """Interval bound propagation through the network: a rigorous (if loose) per-output
        interval over the input box."""
        check_is_fitted(self, "coefs_")
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            lo, hi = _affine_box(W, b, lo, hi)
            if i < len(self.coefs_) - 1:
                lo, hi = _relu(lo), _relu(hi)
        return self._scatter(lo, self.constant_), self._scatter(hi, self.constant_)

    def norm_bound(self, lo, hi) -> tuple[float, bool]:
        return _box_norm(*self.output_box(lo, hi)), False

    def _arrays(self) -> dict:
        check_is_fitted(self, "coefs_")
        out = {}
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            out[f"W{i}"], out[f"b{i}"] = W, b
        out["varying"], out["constant"] = self.varying_.astype(float), self.constant_
        out["n_iter"], out["validation_score"] = np.array(self.n_iter_), np.array(self.validation_score_)
        return out

    def _restore(self, arrays: dict, n_features_in: int):
        n_layers = len(tuple(self.hidden_layer_sizes)) + 1
        try:
            self.coefs_ = [arrays[f"W{i}"] for i in range(n_layers)]
            self.intercepts_ = [arrays[f"b{i}"] for i in range(n_layers)]
            self.varying_ = arrays["varying"].astype(bool)
            self.constant_ = arrays["constant"]
        except KeyError as exc:
            raise ValueError(f"NeuralPrior: stored network lacks array {exc}") from exc
        width = n_features_in
        for W, b in zip(self.coefs_, self.intercepts_):
            if W.ndim != 2 or W.shape[0] != width or b.shape != (W.shape[1],):
                raise ValueError("NeuralPrior: stored layer shapes are inconsistent")
            width = W.shape[1]
        if self.varying_.shape != self.constant_.shape or int(self.varying_.sum()) != width:
            raise ValueError("NeuralPrior: stored output mask does not match the network")
        self.n_features_in_, self.n_outputs_ = n_features_in, self.varying_.size
        self.n_iter_ = int(arrays.get("n_iter", 0))
        self.validation_score_ = float(arrays.get("validation_score", np.nan))
        return self
