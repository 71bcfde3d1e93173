"""Anchors: what the predictor's state is pulled toward (or mapped through) before the residual.

* :class:`EquilibriumPrior` -- ridge map ``P(u) = phi_u(u) W_P + b`` fitted on D2 (Eq. 1).
* :class:`NeuralPrior` -- an MLP ``f_theta(u)`` fitted on D2 (trained with scikit-learn).
* :class:`OneStepPrior` -- a template model's one-step map ``F(x, u)`` (Sec. IV-B), not fitted.

Every anchor implements the one interface :class:`Anchor`, which is all that
:class:`~anchortools.models.predictors.AnchoredPredictor` and :mod:`anchortools.io.persistence`
use: ``fit_anchor`` (on D2 in the predictor's normalised coordinates), the anchored state
``pull`` and its CasADi form ``pull_casadi``, the state-independent part ``prior_values`` (for
fast rollouts), the ``output_box``/``norm_bound`` the stability certificate needs (or
``certifiable = False``), and the arrays of a fit (``get_arrays``, ``set_arrays``,
``array_shapes``). The two equilibrium anchors (``needs_equilibria = True``) act in normalised
coordinates and give the contractive pull ``x_bar = (1 - beta) x + beta P(u)`` (Eq. 2). The
one-step anchor gives ``x_bar = F(x, u)`` with ``F`` in physical units. A new anchor is one new
subclass of :class:`Anchor` in this file, listed in :data:`ANCHORS`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import ConvergenceWarning
from sklearn.neural_network import MLPRegressor
from sklearn.utils.validation import check_is_fitted

from anchortools.core.threads import single_threaded
from anchortools.core._validation import InstanceOf, Interval, Optional, Options, require_fitted, validate_params
from anchortools.core.intervals import affine_box, box_norm, box_vertices
from anchortools.models.ridge import LiftedRidge, check_xy

__all__ = ["ANCHORS", "Anchor", "EquilibriumPrior", "NeuralPrior", "OneStepPrior", "prior_from_plant"]


class Anchor(BaseEstimator):
    """The interface every anchor implements (see the module docstring).

    States ``xs`` (m, n_x) and inputs ``us`` (m, n_u) are in the predictor's normalised
    coordinates; :meth:`set_coordinates` gives an anchor the predictor's scalers (the one-step
    anchor maps physical units). The methods below are the equilibrium anchors'; the one-step
    anchor overrides them.
    """

    #: Fitted on static equilibria (D2), pulling the state toward ``P(u)`` with ``beta``.
    needs_equilibria = True
    #: Covered by Prop. 1 (``output_box`` and ``norm_bound`` exist).
    certifiable = True

    def set_coordinates(self, x_scaler, u_scaler):
        """Record the predictor's normalisation. Returns self.

        Parameters
        ----------
        x_scaler, u_scaler : ZScore
            The predictor's fitted state and input scalers.
        """
        self.x_scaler_, self.u_scaler_ = x_scaler, u_scaler
        return self

    def fit_anchor(self, us_eq, xs_eq):
        """Fit on D2 in normalised coordinates. Returns self.

        Parameters
        ----------
        us_eq : array (N, n_u) or None
            Inputs of the equilibria (None for an anchor that does not use D2).
        xs_eq : array (N, n_x) or None
            The equilibrium states.
        """
        return self.fit(us_eq, xs_eq)

    def prior_values(self, us):
        """The state-independent part of :meth:`pull`, for evaluating a whole input sequence at once.

        Parameters
        ----------
        us : array (m, n_u)
            Inputs, normalised.

        Returns
        -------
        array (m, n_x) or None
            ``P(us)``; None when the pull depends on the state only through the map itself.
        """
        return self.predict(us)

    def pull(self, xs, us, beta: float, prior=None):
        """The anchored state ``x_bar = (1 - beta) xs + beta P(us)``.

        Parameters
        ----------
        xs : array (m, n_x)
            States, normalised.
        us : array (m, n_u)
            Inputs, normalised.
        beta : float
            Anchoring strength in (0, 1].
        prior : array (m, n_x), optional
            ``P(us)`` when already known (:meth:`prior_values`).

        Returns
        -------
        array (m, n_x)
        """
        return (1.0 - beta) * xs + beta * (self.predict(us) if prior is None else prior)

    def pull_casadi(self, xs, us, beta: float):
        """:meth:`pull` of CasADi column vectors.

        Parameters
        ----------
        xs : casadi.SX or casadi.MX (n_x x 1)
            State, normalised.
        us : casadi.SX or casadi.MX (n_u x 1)
            Input, normalised.
        beta : float
            Anchoring strength.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return (1.0 - beta) * xs + beta * self.casadi(us)

    def set_arrays_for(self, arrays: dict, n_x: int, n_u: int):
        """:meth:`set_arrays` for a predictor of ``n_x`` states and ``n_u`` inputs. Returns self.

        Parameters
        ----------
        arrays : dict
            Output of :meth:`get_arrays`.
        n_x, n_u : int
            The predictor's state and input sizes.
        """
        return self.set_arrays(arrays, n_u, n_x)


class EquilibriumPrior(LiftedRidge, Anchor):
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
        """P(u) for U (N, n_u) -> (N, n_x).

        Parameters
        ----------
        U : array (N, n_u)
            Inputs, normalised coordinates.

        Returns
        -------
        array (N, n_x)
            Anchor states, normalised coordinates.
        """
        return self._linear_predict(U)

    def casadi(self, u):
        """P of a CasADi column vector u (n_u x 1) -> (n_x x 1).

        Parameters
        ----------
        u : casadi.SX or casadi.MX (n_u x 1)
            Symbolic input, normalised coordinates.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return self._linear_casadi(u)

    def output_box(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension interval of P over the input box (exact for linear lifts).

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Lower and upper corners of the input box, normalised coordinates.

        Returns
        -------
        lo, hi : arrays (n_x,)
            Enclosing bounds of every output over the box.
        """
        return self._linear_box(lo, hi)

    def norm_bound(self, lo, hi) -> tuple[float, bool]:
        """(M_P, exact): sup ||P(u)|| over the box. Exact (a vertex maximum, ||P|| being convex)
        for linear lifts of up to 16 inputs; otherwise the norm of the enclosing output box.

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Lower and upper corners of the input box, normalised coordinates.

        Returns
        -------
        M_P : float
            Upper bound (or the exact value) of ``sup ||P(u)||`` over the box.
        exact : bool
            Whether ``M_P`` is the exact supremum.
        """
        if self.lift_.linear_map_ is not None and self.n_features_in_ <= 16:
            return float(np.linalg.norm(self.predict(box_vertices(lo, hi)), axis=1).max()), True
        return box_norm(*self.output_box(lo, hi)), False

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`, from the JSON parameters alone (checked before a saved
        file is decompressed).

        Parameters
        ----------
        params : dict
            JSON parameters (a lift as its spec).
        n_x, n_u : int
            The predictor's state and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        return LiftedRidge.array_shapes_of(params, n_u, n_x)


#: Hidden-layer activations of :class:`NeuralPrior` (scikit-learn's names): the numpy and the
#: CasADi form of each, both monotone (so that interval bounds pass through them).
_ACTIVATIONS = {
    "relu": (lambda a: np.maximum(a, 0.0), lambda a: ca.fmax(a, 0)),
    "identity": (lambda a: a, lambda a: a),
}


class _WeightMemory:
    """Fitted MLP weights kept as ``.npz`` files in a directory, keyed by a digest of the
    hyper-parameters and the training data. Read with ``allow_pickle=False``; a file that does
    not load or does not fit the network is ignored (and replaced), never half-used."""

    def __init__(self, directory):
        self.directory = Path(directory)

    def load(self, key: str) -> dict | None:
        path = self.directory / f"{key}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                return {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            return None

    def save(self, key: str, arrays: dict) -> None:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=f".{key}.", suffix=".npz")
            try:
                with os.fdopen(fd, "wb") as fh:
                    np.savez(fh, **arrays)
                os.replace(tmp, self.directory / f"{key}.npz")
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        except OSError as exc:  # a cache that cannot be written costs time, not results
            warnings.warn(f"NeuralPrior: could not store the fitted weights in {self.directory}: {exc}", RuntimeWarning,
                          stacklevel=3)


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(str(a.shape).encode())
    return h.hexdigest()


class NeuralPrior(Anchor):
    """Neural equilibrium map ``f_theta(u)``: an MLP (ReLU by default) trained on D2 with scikit-learn's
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
    activation : {"relu", "identity"}, default="relu"
        Hidden-layer activation; ``"identity"`` makes the network an affine map trained the
        same way (an ablation of the nonlinearity).
    memory : str, path or None, default=None
        Directory that keeps fitted weights (as ``.npz``), keyed by the other parameters and
        the training data: an identical fit is then read instead of trained (as NEURAL PRIOR,
        NEURAL HYBRID and every grid point of their selection train the same seeded network).

    Attributes
    ----------
    coefs_, intercepts_ : lists of arrays
        Layer weights (d_in, d_out) and biases.
    varying_ : bool array (n_x,)
        Outputs the network predicts; the others are the constants ``constant_``.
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
        "activation": Options(tuple(_ACTIVATIONS)),
        "memory": Optional(InstanceOf((str, os.PathLike))),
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
        activation="relu",
        memory=None,
    ):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.alpha = alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state
        self.activation = activation
        self.memory = memory

    def _validate_params(self) -> tuple:
        validate_params(type(self).__name__, self.get_params(deep=False), self._parameter_constraints)
        sizes = self.hidden_layer_sizes
        if not isinstance(sizes, (tuple, list)) or not sizes or any(
            isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1 for s in sizes
        ):
            raise ValueError(f"NeuralPrior: hidden_layer_sizes must be positive integers, got {self.hidden_layer_sizes!r}")
        return tuple(int(s) for s in sizes)

    @single_threaded
    def fit(self, U, X):
        """Fit on inputs U (N, n_u) and equilibrium states X (N, n_x), normalised. Returns self.

        Parameters
        ----------
        U : array (N, n_u)
            Constant inputs of the equilibria (D2), normalised coordinates.
        X : array (N, n_x)
            Equilibrium states, normalised coordinates.

        Returns
        -------
        self
        """
        sizes = self._validate_params()
        U, X = check_xy(type(self).__name__, U, X)
        memory = None if self.memory is None else _WeightMemory(self.memory)
        params = {k: v for k, v in self.get_params(deep=False).items() if k != "memory"}
        if params["activation"] == "relu":  # the key of every network stored before the option existed
            del params["activation"]
        key = _digest(np.frombuffer(repr(sorted(params.items())).encode(), dtype=np.uint8), U, X)
        stored = memory.load(key) if memory else None
        if stored is not None:
            try:
                return self.set_arrays(stored, U.shape[1], X.shape[1])
            except (KeyError, ValueError):
                pass  # not this network: train and replace it
        self._train(U, X, sizes)
        if memory:
            memory.save(key, self.get_arrays())
        return self

    def _train(self, U, X, sizes):
        mlp = MLPRegressor(
            hidden_layer_sizes=sizes,
            activation=self.activation,
            solver="adam",
            alpha=self.alpha,
            # early stopping trains on the samples left after its validation split
            batch_size=max(1, min(self.batch_size, U.shape[0] - int(np.ceil(self.validation_fraction * U.shape[0])))),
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
            target = X[:, self.varying_]
            mlp.fit(U, target[:, 0] if target.shape[1] == 1 else target)  # one output: 1-D, as sklearn expects
        self.coefs_ = [np.asarray(w) for w in mlp.coefs_]
        self.intercepts_ = [np.asarray(b) for b in mlp.intercepts_]
        self.n_iter_ = int(mlp.n_iter_)
        self.validation_score_ = float(mlp.best_validation_score_)
        self.n_features_in_, self.n_outputs_ = U.shape[1], X.shape[1]

    def _scatter(self, varying_part, constant_part):
        out = np.broadcast_to(constant_part, varying_part.shape[:-1] + (self.n_outputs_,)).copy()
        out[..., self.varying_] = varying_part
        return out

    @single_threaded
    def predict(self, U) -> np.ndarray:
        """f_theta(u) for U (N, n_u) -> (N, n_x).

        Parameters
        ----------
        U : array (N, n_u)
            Inputs, normalised coordinates.

        Returns
        -------
        array (N, n_x)
            Anchor states, normalised coordinates.
        """
        require_fitted(self, "coefs_")
        a = np.asarray(U, dtype=float)
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            a = a @ W + b
            if i < len(self.coefs_) - 1:
                a = _ACTIVATIONS[self.activation][0](a)
        return self._scatter(a, self.constant_)

    def casadi(self, u):
        """f_theta of a CasADi column vector u (n_u x 1) -> (n_x x 1).

        Parameters
        ----------
        u : casadi.SX or casadi.MX (n_u x 1)
            Symbolic input, normalised coordinates.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        check_is_fitted(self, "coefs_")
        a = u
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            a = ca.mtimes(ca.DM(W).T, a) + ca.DM(b)
            if i < len(self.coefs_) - 1:
                a = _ACTIVATIONS[self.activation][1](a)
        # scatter the varying outputs among the constant ones with one (sparse) product, not
        # one MX element access per output (which makes AD through the network slow)
        varying = np.flatnonzero(self.varying_)
        n_out = self.varying_.size
        if varying.size == n_out:
            return a
        E = ca.DM.triplet(varying.tolist(), list(range(varying.size)), ca.DM.ones(varying.size), n_out, varying.size)
        constant = np.where(self.varying_, 0.0, self.constant_)
        return ca.mtimes(E, a) + ca.DM(constant)

    def output_box(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Interval bound propagation through the network: a rigorous (if loose) per-output
        interval over the input box.

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Lower and upper corners of the input box, normalised coordinates.

        Returns
        -------
        lo, hi : arrays (n_x,)
            Enclosing bounds of every output over the box.
        """
        check_is_fitted(self, "coefs_")
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            lo, hi = affine_box(W, b, lo, hi)
            if i < len(self.coefs_) - 1:  # a monotone activation maps the interval's ends
                lo, hi = _ACTIVATIONS[self.activation][0](lo), _ACTIVATIONS[self.activation][0](hi)
        return self._scatter(lo, self.constant_), self._scatter(hi, self.constant_)

    def norm_bound(self, lo, hi) -> tuple[float, bool]:
        """(M_P, False): the norm of the interval-propagated output box, an upper bound.

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Lower and upper corners of the input box, normalised coordinates.

        Returns
        -------
        M_P : float
            Upper bound (or the exact value) of ``sup ||P(u)||`` over the box.
        exact : bool
            Whether ``M_P`` is the exact supremum.
        """
        return box_norm(*self.output_box(lo, hi)), False

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays` (None: the number of varying outputs, free).

        Parameters
        ----------
        params : dict
            JSON parameters (``hidden_layer_sizes`` as a list).
        n_x, n_u : int
            The predictor's state and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        sizes = list(params.get("hidden_layer_sizes", cls().hidden_layer_sizes))
        widths = [n_u, *sizes]
        out = {}
        for i, w in enumerate(widths):
            nxt = sizes[i] if i < len(sizes) else None  # the last layer: one column per varying output
            out[f"W{i}"], out[f"b{i}"] = (w, nxt, "f"), (nxt, "f")
        out.update({"varying": (n_x, "f"), "constant": (n_x, "f"), "n_iter": ("i",), "validation_score": ("f",)})
        return out

    def get_arrays(self) -> dict:
        """The layer weights ``W<i>``, biases ``b<i>``, the output mask and training figures."""
        check_is_fitted(self, "coefs_")
        out = {}
        for i, (W, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            out[f"W{i}"], out[f"b{i}"] = W, b
        out["varying"], out["constant"] = self.varying_.astype(float), self.constant_
        out["n_iter"], out["validation_score"] = np.array(self.n_iter_), np.array(self.validation_score_)
        return out

    def set_arrays(self, arrays: dict, n_features_in: int, n_outputs: int):
        """Restore a fit from :meth:`get_arrays` output; ValueError if the network does not have
        ``hidden_layer_sizes``, ``n_features_in`` inputs and ``n_outputs`` outputs. Returns self.

        Parameters
        ----------
        arrays : dict
            ``W<i>``, ``b<i>`` per layer, ``varying`` and ``constant`` (n_outputs,), optionally
            ``n_iter`` and ``validation_score``.
        n_features_in : int
            Number of inputs n_u.
        n_outputs : int
            Number of outputs n_x.

        Returns
        -------
        self
        """
        sizes = self._validate_params()
        n_layers = len(sizes) + 1
        try:
            coefs = [np.asarray(arrays[f"W{i}"], dtype=float) for i in range(n_layers)]
            intercepts = [np.asarray(arrays[f"b{i}"], dtype=float) for i in range(n_layers)]
            varying = np.asarray(arrays["varying"])
            constant = np.asarray(arrays["constant"], dtype=float)
        except KeyError as exc:
            raise ValueError(f"NeuralPrior: stored network lacks array {exc}") from exc
        if f"W{n_layers}" in arrays:
            raise ValueError("NeuralPrior: stored network has more layers than hidden_layer_sizes")
        widths = (n_features_in, *sizes)
        for W, b, width, nxt in zip(coefs, intercepts, widths, (*sizes, None)):
            if W.ndim != 2 or W.shape[0] != width or (nxt is not None and W.shape[1] != nxt) or b.shape != (W.shape[1],):
                raise ValueError("NeuralPrior: stored layer shapes do not match hidden_layer_sizes")
        if not np.isin(varying, (0.0, 1.0)).all() or varying.shape != (n_outputs,) or constant.shape != (n_outputs,):
            raise ValueError(f"NeuralPrior: stored output mask does not describe {n_outputs} outputs")
        varying = varying.astype(bool)
        if int(varying.sum()) != coefs[-1].shape[1]:
            raise ValueError("NeuralPrior: stored output mask does not match the network")
        self.coefs_, self.intercepts_, self.varying_, self.constant_ = coefs, intercepts, varying, constant
        self.n_features_in_, self.n_outputs_ = n_features_in, n_outputs
        self.n_iter_ = int(arrays.get("n_iter", 0))
        self.validation_score_ = float(arrays.get("validation_score", np.nan))
        return self


class OneStepPrior(Anchor):
    """A template model's one-step map ``F(x, u) -> x_next`` as the anchor (physical units).

    Instead of contracting toward an equilibrium, the anchored state is the template model's
    prediction ``x_bar = F(x, u)`` (e.g. one RK4 sample period of a wrong-parameter pendulum,
    the HYBRID of the paper's benchmarks, Sec. IV-B); the residual then learns
    ``x_{k+1} - F(x_k, u_k)``. ``F`` is kept expanded to an ``SXFunction`` -- a pure expression
    graph with no external code -- so a saved predictor carries it without pickle and without
    loading any shared library.

    Parameters
    ----------
    function : casadi.Function
        Two inputs ``x`` (n_x, 1) and ``u`` (n_u, 1), one output (n_x, 1); expandable to SX
        (no callbacks, no external code). See :func:`prior_from_plant`.

    Attributes
    ----------
    function_ : casadi.Function
        The SX form of ``function``.
    n_x_, n_u_ : int
    """

    needs_equilibria = False
    certifiable = False

    def __init__(self, function=None):
        self.function = function

    def fit_anchor(self, us_eq=None, xs_eq=None):
        """Check and expand ``function`` against the predictor's sizes (nothing is fitted). Returns self.

        Parameters
        ----------
        us_eq, xs_eq : None
            Ignored: a one-step anchor does not use D2.
        """
        self.fit()
        sizes = (self.x_scaler_.mean_.size, self.u_scaler_.mean_.size)
        if (self.n_x_, self.n_u_) != sizes:
            raise ValueError(f"physics prior maps (n_x, n_u) = {(self.n_x_, self.n_u_)} but the trajectories have {sizes}")
        return self

    def prior_values(self, us):
        """None: ``F(x, u)`` has no state-independent part.

        Parameters
        ----------
        us : array (m, n_u)
            Inputs, normalised (unused).
        """
        return None

    def pull(self, xs, us, beta: float = 0.0, prior=None):
        """``x_bar = F(x, u)``, in the predictor's normalised coordinates.

        Parameters
        ----------
        xs : array (m, n_x)
            States, normalised.
        us : array (m, n_u)
            Inputs, normalised.
        beta : float
            Unused (no contraction toward an equilibrium).
        prior : None
            Unused.

        Returns
        -------
        array (m, n_x)
        """
        x, u = self.x_scaler_.inverse_transform(xs), self.u_scaler_.inverse_transform(us)
        return self.x_scaler_.transform(self.predict(x, u))

    def pull_casadi(self, xs, us, beta: float = 0.0):
        """:meth:`pull` of CasADi column vectors.

        Parameters
        ----------
        xs : casadi.SX or casadi.MX (n_x x 1)
            State, normalised.
        us : casadi.SX or casadi.MX (n_u x 1)
            Input, normalised.
        beta : float
            Unused.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        xsc, usc = self.x_scaler_, self.u_scaler_
        x = xs * ca.DM(xsc.scale_) + ca.DM(xsc.mean_)
        u = us * ca.DM(usc.scale_) + ca.DM(usc.mean_)
        return (self.casadi(x, u) - ca.DM(xsc.mean_)) / ca.DM(xsc.scale_)

    def output_box(self, lo, hi):
        """Refused: Prop. 1 covers the equilibrium anchors only (``certifiable = False``).

        Parameters
        ----------
        lo, hi : arrays (n_u,)
            Input box (unused).
        """
        raise ValueError("OneStepPrior: Prop. 1 covers the equilibrium anchors; a one-step anchor has no certificate")

    norm_bound = output_box

    def set_arrays_for(self, arrays: dict, n_x: int, n_u: int):
        """:meth:`set_arrays` for a predictor of ``n_x`` states and ``n_u`` inputs. Returns self.

        Parameters
        ----------
        arrays : dict
            Output of :meth:`get_arrays`.
        n_x, n_u : int
            The predictor's state and input sizes.
        """
        return self.set_arrays(arrays, n_x, n_u)

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of the instruction table (None: its length K, free).

        Parameters
        ----------
        params : dict
            JSON parameters (unused: the table's length is free).
        n_x, n_u : int
            The predictor's state and input sizes (unused).

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``.
        """
        return {"op": (None, "i"), "arg": (None, 2, "i"), "res": (None, 2, "i"), "value": (None, "f")}

    def fit(self, X=None, y=None):
        """Check and expand ``function`` (there is nothing to learn; X and y are ignored). Returns self.

        Parameters
        ----------
        X : None
            Ignored.
        y : None
            Ignored.

        Returns
        -------
        self
        """
        self._set_function(self.function)
        return self

    def _set_function(self, function):
        if not isinstance(function, ca.Function):
            raise ValueError(f"a physics prior must be a casadi.Function (x, u) -> x_next, got {type(function).__name__}")
        if function.n_in() != 2 or function.n_out() != 1:
            raise ValueError(
                f"physics prior {function.name()!r} must have 2 inputs (x, u) and 1 output, "
                f"has {function.n_in()} and {function.n_out()}"
            )
        n_x, n_u = function.size1_in(0), function.size1_in(1)
        if function.size_in(0) != (n_x, 1) or function.size_in(1) != (n_u, 1) or function.size_out(0) != (n_x, 1):
            raise ValueError(
                f"physics prior {function.name()!r}: expected column inputs x (n_x, 1), u (n_u, 1) and output "
                f"(n_x, 1), got {function.size_in(0)}, {function.size_in(1)} -> {function.size_out(0)}"
            )
        try:
            self.function_ = function if function.class_name() == "SXFunction" else function.expand()
        except RuntimeError as exc:
            raise ValueError(f"physics prior {function.name()!r} cannot be expanded to SX: {exc}") from exc
        if self.function_.has_free() or _unsupported_ops(self.function_):
            raise ValueError(
                f"physics prior {function.name()!r} must be a pure expression of x and u (elementary functions only: "
                "no free variables, no calls to other or external functions)"
            )
        self.n_x_, self.n_u_ = n_x, n_u
        self._maps = {}

    def predict(self, x, u) -> np.ndarray:
        """F for every row: x (m, n_x), u (m, n_u) -> (m, n_x), physical units.

        Parameters
        ----------
        x : array (m, n_x)
            States, physical units.
        u : array (m, n_u)
            Inputs, physical units.

        Returns
        -------
        array (m, n_x)
            Next states, physical units.
        """
        require_fitted(self, "function_")
        m = x.shape[0]
        if m not in self._maps:
            self._maps[m] = self.function_.map(m)
        return np.asarray(self._maps[m](x.T, u.T)).T.reshape(m, self.n_x_)

    def casadi(self, x, u):
        """F of CasADi column vectors x (n_x x 1) and u (n_u x 1), physical units.

        Parameters
        ----------
        x : casadi.SX or casadi.MX (n_x x 1)
            Symbolic state, physical units.
        u : casadi.SX or casadi.MX (n_u x 1)
            Symbolic input, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
            Next state.
        """
        check_is_fitted(self, "function_")
        return self.function_(x, u)

    def get_arrays(self) -> dict:
        """The SX graph as a numeric instruction table (see :func:`sx_instruction_table`)."""
        check_is_fitted(self, "function_")
        return sx_instruction_table(self.function_)

    def set_arrays(self, arrays: dict, n_x: int, n_u: int):
        """Rebuild the map from :meth:`get_arrays` output. Only arithmetic and elementary
        functions are rebuilt (:data:`SX_UNARY`, :data:`SX_BINARY`); a table with any other
        operation, or with indices out of range, is refused.

        Parameters
        ----------
        arrays : dict of arrays
            ``op``, ``arg``, ``res``, ``value`` (see :func:`sx_instruction_table`).
        n_x, n_u : int
            Sizes of the state and the input.

        Returns
        -------
        self
        """
        self._set_function(sx_from_instruction_table(arrays, n_x, n_u))
        self.function = self.function_
        return self


#: Operations an instruction table may hold, besides inputs, outputs and constants: the
#: elementary functions of one argument and of two (no calls, no external code).
SX_UNARY = frozenset(getattr(ca, f"OP_{n}") for n in (
    "ASSIGN", "NEG", "EXP", "LOG", "SQRT", "SQ", "TWICE", "SIN", "COS", "TAN", "ASIN", "ACOS", "ATAN", "NOT",
    "FLOOR", "CEIL", "FABS", "SIGN", "ERF", "ERFINV", "INV", "SINH", "COSH", "TANH", "ASINH", "ACOSH", "ATANH",
    "LOG1P", "EXPM1"))
SX_BINARY = frozenset(getattr(ca, f"OP_{n}") for n in (
    "ADD", "SUB", "MUL", "DIV", "POW", "CONSTPOW", "LT", "LE", "EQ", "NE", "AND", "OR", "IF_ELSE_ZERO", "FMIN",
    "FMAX", "FMOD", "COPYSIGN", "ATAN2", "HYPOT"))


def _unsupported_ops(function) -> set:
    ops = {function.instruction_id(k) for k in range(function.n_instructions())}
    return ops - SX_UNARY - SX_BINARY - {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}


def sx_instruction_table(function) -> dict:
    """A two-input, one-output ``SXFunction`` as numeric arrays (one row per instruction k):
    ``op`` (K,) the CasADi operation code, ``arg`` (K, 2) its work-vector arguments (input index
    and entry for an input; -1 where unused), ``res`` (K, 2) its result (work index, or output
    index and entry for an output), ``value`` (K,) the constant of a constant.

    Parameters
    ----------
    function : casadi.Function
        An SXFunction made only of :data:`SX_UNARY` and :data:`SX_BINARY` operations.

    Returns
    -------
    dict of arrays
    """
    K = function.n_instructions()
    op = np.array([function.instruction_id(k) for k in range(K)], dtype=np.int64)
    arg, res = np.full((K, 2), -1, dtype=np.int64), np.full((K, 2), -1, dtype=np.int64)
    value = np.zeros(K)
    for k in range(K):
        a, r = function.instruction_input(k), function.instruction_output(k)
        arg[k, :len(a)], res[k, :len(r)] = a, r
        if op[k] == ca.OP_CONST:
            value[k] = function.instruction_constant(k)
    return {"op": op, "arg": arg, "res": res, "value": value}


def sx_from_instruction_table(arrays: dict, n_x: int, n_u: int) -> ca.Function:
    """The ``SXFunction (x (n_x, 1), u (n_u, 1)) -> x_next (n_x, 1)`` of an instruction table
    (:func:`sx_instruction_table`), built from elementary operations only.

    Parameters
    ----------
    arrays : dict of arrays
        ``op``, ``arg``, ``res``, ``value``.
    n_x, n_u : int
        Sizes of the state and the input.

    Returns
    -------
    casadi.Function
    """
    try:
        op, arg, res, value = (np.asarray(arrays[k]) for k in ("op", "arg", "res", "value"))
    except KeyError as exc:
        raise ValueError(f"stored physics prior lacks array {exc}") from exc
    K = op.shape[0]
    if op.shape != (K,) or arg.shape != (K, 2) or res.shape != (K, 2) or value.shape != (K,) or op.dtype.kind not in "iu" \
            or arg.dtype.kind not in "iu" or res.dtype.kind not in "iu":
        raise ValueError("stored physics prior: the instruction table has inconsistent shapes or types")
    inputs = [ca.SX.sym("x", n_x), ca.SX.sym("u", n_u)]
    sizes = (n_x, n_u)
    out = [None] * n_x
    work = {}

    def operand(i):
        if int(i) not in work:
            raise ValueError(f"stored physics prior: instruction reads work entry {int(i)} before it is set")
        return work[int(i)]

    for k in range(K):
        code, (a, b), (r0, r1) = int(op[k]), arg[k], res[k]
        if code == ca.OP_INPUT:
            if not (0 <= a < 2 and 0 <= b < sizes[a]):
                raise ValueError(f"stored physics prior: input ({a}, {b}) out of range")
            work[int(r0)] = inputs[int(a)][int(b)]
        elif code == ca.OP_OUTPUT:
            if not (r0 == 0 and 0 <= r1 < n_x):
                raise ValueError(f"stored physics prior: output ({r0}, {r1}) out of range")
            out[int(r1)] = operand(a)
        elif code == ca.OP_CONST:
            work[int(r0)] = ca.SX(float(value[k]))
        elif code in SX_UNARY:
            work[int(r0)] = ca.SX.unary(code, operand(a))
        elif code in SX_BINARY:
            work[int(r0)] = ca.SX.binary(code, operand(a), operand(b))
        else:
            raise ValueError(f"stored physics prior: operation {code} is not an elementary function (refused)")
    if any(o is None for o in out):
        raise ValueError("stored physics prior: not every output entry is set")
    return ca.Function("physics_prior", inputs, [ca.vertcat(*out)], ["x", "u"], ["x_next"])


#: The anchors by the class name a saved predictor stores.
ANCHORS = {cls.__name__: cls for cls in (EquilibriumPrior, NeuralPrior, OneStepPrior)}


def prior_from_plant(plant, params=None) -> ca.Function:
    """The one-step map ``(x, u) -> x_next`` of an ODE plant of :mod:`fmu_models` (whose
    ``sim_state`` is its state), as a CasADi Function with the parameters baked in.

    Parameters
    ----------
    plant : fmu_models.ode.ODEPlant
        The plant; its ``step_function()`` advances one sample period.
    params : array (n_p,), optional
        Parameter vector; defaults to ``plant.param_vector()``.

    Returns
    -------
    casadi.Function
        ``(x (n_x,), u (n_u,)) -> x_next (n_x,)``, physical units.
    """
    step = plant.step_function()
    p = plant.param_vector() if params is None else np.asarray(params, dtype=float)
    x = ca.SX.sym("x", plant.n_x)
    u = ca.SX.sym("u", plant.n_u)
    x_next = step(x, u, p)[0]
    return ca.Function(f"{plant.name}_prior", [x, u], [x_next], ["x", "u"], ["x_next"])
