"""The five predictors of the paper (Sec. II-D) under one rollout interface.

They differ only in the one-step update of the normalised state ``x`` under input ``u``:

=====================  =====================================================  ==========
name                   one-step update                                        paper
=====================  =====================================================  ==========
``equilibrium_prior``  x+ = x_bar,  x_bar = (1 - beta) x + beta P(u)          Eq. 12
``neural_prior``       x+ = (1 - beta) x + beta f_theta(u)                    Eq. 14
``residual``           x+ = x + R([x; u])                                     Eq. 13
``hybrid``             x+ = x_bar + R([x_bar; u])                             Eq. 2, 6
``neural_hybrid``      x+ = x_bar + R([x_bar; u]),  x_bar with f_theta        Eq. 15
``physics_prior``      x+ = F(x, u), a template model's one-step map          IV-B
``physics_hybrid``     x+ = x_bar + R([x_bar; u]),  x_bar = F(x, u)           IV-B
=====================  =====================================================  ==========

HYBRID's residual is trained *prior-consistently*: on anchored training states
``x_bar_{k+1} = (1 - beta) x_k + beta P(u_k)`` with target ``x_{k+1} - x_bar_{k+1}`` (Eq. 3).
Users pass and receive physical units; internally every map runs on z-scored coordinates
whose statistics come from the valid training trajectories (D1).
"""

from __future__ import annotations

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from ._validation import Interval, Optional, Options, check_array, validate_params
from .certificate import Certificate
from .components import EquilibriumPrior, NeuralPrior, Residual
from .samples import Equilibria, Trajectories
from .features import Lift, make_lift
from .normalization import DEFAULT_EPS, ZScore
from .rollouts import rollout_map

__all__ = [
    "AnchoredPredictor",
    "EquilibriumPriorPredictor",
    "NeuralPriorPredictor",
    "ResidualPredictor",
    "HybridPredictor",
    "NeuralHybridPredictor",
    "PhysicsPriorPredictor",
    "PhysicsHybridPredictor",
    "PREDICTORS",
    "TABLE1_PREDICTORS",
    "make_predictor",
]

_positive = Interval(0, None, "neither")
_CONSTRAINTS = {
    "beta": Interval(0, 1, "right"),
    "lambda_p": Interval(0, None, "left"),
    "lambda_r": Interval(0, None, "left"),
    "fit_intercept": Options((True, False)),
    "clip_u": Optional(_positive),
    "clip_x": Optional(_positive),
    "clip_r": Optional(_positive),
    "eps": _positive,
    "enforce_stability": Options((True, False)),
    "stability_margin": Interval(0, 1, "neither"),
    "mlp_alpha": Interval(0, None, "left"),
    "learning_rate_init": _positive,
    "max_iter": Interval(1, None, "left", integer=True),
    "batch_size": Interval(1, None, "left", integer=True),
    "validation_fraction": Interval(0, 1, "neither"),
    "n_iter_no_change": Interval(1, None, "left", integer=True),
    "random_state": Interval(0, None, "left", integer=True),
}


class AnchoredPredictor(BaseEstimator):
    """Shared machinery of the five predictors; use a subclass or :func:`make_predictor`.

    Subclasses set ``name``, ``_prior`` (``"ridge"`` or ``"neural"`` for an equilibrium anchor,
    ``"physics"`` for a one-step-map anchor, None for no anchor) and ``_has_residual``, and
    declare their hyper-parameters in ``__init__``.

    Attributes (after ``fit``)
    --------------------------
    x_scaler_, u_scaler_ : ZScore
        State and input normalisation fitted on the valid training trajectories.
    prior_ : EquilibriumPrior, NeuralPrior, OneStepPrior or None
    residual_ : Residual or None
    input_box_, state_box_ : tuple (lo, hi)
        Normalised training input box U and the state set S used by :meth:`certificate`.
    n_x_, n_u_ : int
    shrink_factor_ : float
        Factor the residual was shrunk by to satisfy (11) (1 when not enforced or not needed).
    """

    name = "anchored"
    _prior: str | None = None
    _has_residual = False

    # ------------------------------------------------------------------ fitting
    @property
    def _equilibrium_anchor(self) -> bool:
        return self._prior in ("ridge", "neural")

    @property
    def _beta(self) -> float:
        return float(self.beta) if self._equilibrium_anchor else 0.0

    def _validate_params(self):
        params = self.get_params(deep=False)
        validate_params(type(self).__name__, params, _CONSTRAINTS)
        for key in ("lift_u", "lift_z"):
            if key in params and not isinstance(params[key], (Lift, str, dict)):
                raise ValueError(
                    f"{type(self).__name__}: {key} must be a Lift, a lift name or a spec, got {params[key]!r}"
                )
            if key in params:
                make_lift(params[key])  # unknown names fail here, before any work

    def fit(self, equilibria: Equilibria | None = None, trajectories: Trajectories | None = None):
        """Fit on static equilibria (D2, for an equilibrium anchor) and trajectories (D1).

        Parameters
        ----------
        equilibria : Equilibria
            Required by the four predictors with an equilibrium anchor; ignored by ``residual``
            and the physics-prior predictors.
        trajectories : Trajectories
            Always required: it fixes the normalisation and trains the residual.

        Returns
        -------
        self
        """
        self._validate_params()
        if not isinstance(trajectories, Trajectories):
            raise ValueError(f"{type(self).__name__}.fit needs trajectories=Trajectories(...), got {trajectories!r}")
        if self._equilibrium_anchor and not isinstance(equilibria, Equilibria):
            raise ValueError(f"{type(self).__name__}.fit needs equilibria=Equilibria(...), got {equilibria!r}")
        if self._equilibrium_anchor and (equilibria.n_x, equilibria.n_u) != (trajectories.n_x, trajectories.n_u):
            raise ValueError(
                f"equilibria have (n_x, n_u) = {(equilibria.n_x, equilibria.n_u)} but trajectories have "
                f"{(trajectories.n_x, trajectories.n_u)}"
            )
        self.n_x_, self.n_u_ = trajectories.n_x, trajectories.n_u
        self.x_scaler_ = ZScore(self.eps).fit(trajectories.x)
        self.u_scaler_ = ZScore(self.eps).fit(trajectories.u)

        u_boxes = [self._norm_u(trajectories.u.reshape(-1, self.n_u_))]
        self.prior_ = None
        if self._prior == "physics":
            self.prior_ = self._make_prior()
            if (self.prior_.n_x, self.prior_.n_u) != (self.n_x_, self.n_u_):
                raise ValueError(
                    f"physics prior maps (n_x, n_u) = {(self.prior_.n_x, self.prior_.n_u)} but the trajectories "
                    f"have {(self.n_x_, self.n_u_)}"
                )
        elif self._prior:
            us_eq = self._norm_u(equilibria.u)
            xs_eq = self._clip_x(self.x_scaler_.transform(equilibria.x))
            self.prior_ = self._make_prior().fit(us_eq, xs_eq)
            u_boxes.append(us_eq)
        u_all = np.concatenate(u_boxes)
        self.input_box_ = (u_all.min(axis=0), u_all.max(axis=0))

        x0, u0, x1 = trajectories.transitions()
        xs0 = self._clip_x(self.x_scaler_.transform(x0))
        xs1 = self._clip_x(self.x_scaler_.transform(x1))
        us0 = self._norm_u(u0)
        xbar = self._anchor(xs0, us0)
        self.residual_ = None
        self.shrink_factor_ = 1.0
        if self._has_residual:
            self.residual_ = Residual(self.lift_z, self.lambda_r, self.fit_intercept, self.clip_r)
            self.residual_.fit(np.hstack([xbar, us0]), xs1 - xbar)
        self.state_box_ = self._state_box(xbar)
        if self._has_residual and self._equilibrium_anchor and self.enforce_stability and self._beta < 1:
            target = self.stability_margin * self._beta / (1 - self._beta)
            self.shrink_factor_ = self.residual_.enforce_lipschitz(target, *self._z_box(), self._state_mask())
        return self

    def _make_prior(self):
        if self._prior == "physics":
            from .physics import OneStepPrior

            return OneStepPrior(self.prior_step)
        if self._prior == "ridge":
            return EquilibriumPrior(self.lift_u, self.lambda_p, self.fit_intercept)
        return NeuralPrior(
            hidden_layer_sizes=tuple(self.hidden_layer_sizes),
            alpha=self.mlp_alpha,
            learning_rate_init=self.learning_rate_init,
            max_iter=self.max_iter,
            batch_size=self.batch_size,
            validation_fraction=self.validation_fraction,
            n_iter_no_change=self.n_iter_no_change,
            random_state=self.random_state,
        )

    def _state_box(self, xbar_train):
        """S: provably containing the anchored rollout states when states are clipped, else
        the range of the anchored training states."""
        if self.clip_x is None:
            return xbar_train.min(axis=0), xbar_train.max(axis=0)
        c = float(self.clip_x)
        if not self._equilibrium_anchor:
            return np.full(self.n_x_, -c), np.full(self.n_x_, c)
        plo, phi = self.prior_.output_box(*self.input_box_)
        b = self._beta
        return (1 - b) * -c + b * plo, (1 - b) * c + b * phi

    def _z_box(self):
        return (
            np.concatenate([self.state_box_[0], self.input_box_[0]]),
            np.concatenate([self.state_box_[1], self.input_box_[1]]),
        )

    def _state_mask(self):
        return np.r_[np.ones(self.n_x_, bool), np.zeros(self.n_u_, bool)]

    # ------------------------------------------------------------------ normalised one-step map
    def _norm_u(self, u):
        us = self.u_scaler_.transform(u)
        return us if self.clip_u is None else np.clip(us, -self.clip_u, self.clip_u)

    def _clip_x(self, xs):
        return xs if self.clip_x is None else np.clip(xs, -self.clip_x, self.clip_x)

    def _anchor(self, xs, us, prior_values=None):
        """x_bar = (1 - beta) x + beta P(u) (Eq. 2); F(x, u) for a physics prior; the identity
        without an anchor. ``prior_values`` are P(us) when already known."""
        if not self._prior:
            return xs
        if self._prior == "physics":
            x = self.x_scaler_.inverse_transform(xs)
            return self.x_scaler_.transform(self.prior_.predict(x, self.u_scaler_.inverse_transform(us)))
        pu = self.prior_.predict(us) if prior_values is None else prior_values
        return (1.0 - self._beta) * xs + self._beta * pu

    def _update(self, xs, us, prior_values=None):
        xbar = self._anchor(xs, us, prior_values)
        if self.residual_ is not None:
            xbar = xbar + self.residual_.predict(np.hstack([xbar, us]))
        return self._clip_x(xbar)

    def step_normalized(self, xs, us) -> np.ndarray:
        """One step in normalised coordinates: xs (m, n_x), us (m, n_u) -> (m, n_x)."""
        return self._update(xs, us)

    # ------------------------------------------------------------------ public prediction API
    def _check_inputs(self, x, u, what):
        check_is_fitted(self, "x_scaler_")
        owner = f"{type(self).__name__}.{what}"
        x = check_array(f"{owner}: x", x, (self.n_x_,), ndim=(1, 2))
        u = check_array(f"{owner}: u", u, (self.n_u_,), ndim=(x.ndim + (what == "rollout"),))
        if x.ndim == 2 and u.shape[0] != x.shape[0]:
            raise ValueError(f"{owner}: x has {x.shape[0]} rows but u has {u.shape[0]}")
        return x, u

    def step(self, x, u) -> np.ndarray:
        """One-step prediction in physical units: x (n, n_x) or (n_x,), u (n, n_u) or (n_u,)."""
        x, u = self._check_inputs(x, u, "step")
        x2, u2 = np.atleast_2d(x), np.atleast_2d(u)
        xs = self._clip_x(self.x_scaler_.transform(x2))
        out = self.x_scaler_.inverse_transform(self.step_normalized(xs, self._norm_u(u2)))
        return out.reshape(x.shape)

    def rollout_normalized(self, xs0, us) -> np.ndarray:
        """Rollout in normalised coordinates: xs0 (n, n_x), us (n, T, n_u) -> (n, T + 1, n_x)."""
        if not self._equilibrium_anchor:
            return rollout_map(self._update, self._clip_x(xs0), us)
        # P(u) does not depend on the state: evaluate it for the whole input sequence at once
        # and carry it beside u through the loop.
        n_u = us.shape[2]
        pu = self.prior_.predict(us.reshape(-1, n_u)).reshape(us.shape[:2] + (-1,))
        return rollout_map(
            lambda x, a: self._update(x, a[:, :n_u], a[:, n_u:]), self._clip_x(xs0), np.concatenate([us, pu], axis=2)
        )

    def rollout(self, x0, u) -> np.ndarray:
        """Open-loop rollout in physical units.

        Parameters
        ----------
        x0 : array (n, n_x)
        u : array (n, T, n_u)

        Returns
        -------
        array (n, T + 1, n_x)
            First entry x0; a trajectory that becomes non-finite is NaN from that step on.
        """
        x0, u = self._check_inputs(x0, u, "rollout")
        if x0.ndim != 2:
            raise ValueError(f"{type(self).__name__}.rollout: x0 must be (n, n_x), got {x0.shape}")
        us = self._norm_u(u.reshape(-1, self.n_u_)).reshape(u.shape)
        xs = self.rollout_normalized(self.x_scaler_.transform(x0), us)
        out = self.x_scaler_.inverse_transform(xs)
        out[:, 0] = x0
        return out

    # ------------------------------------------------------------------ stability certificate
    def certificate(self) -> Certificate:
        """Prop. 1 figures over the training input box (see :class:`Certificate`)."""
        check_is_fitted(self, "x_scaler_")
        if self._prior == "physics":
            raise ValueError(
                f"{type(self).__name__}: Prop. 1 covers the equilibrium anchor; a physics-prior anchor has no certificate"
            )
        beta = self._beta
        M_P, M_P_exact = self.prior_.norm_bound(*self.input_box_) if self.prior_ is not None else (0.0, True)
        L_R, L_exact, M_R = 0.0, True, 0.0
        if self.residual_ is not None:
            zlo, zhi = self._z_box()
            L_R, L_exact = self.residual_.lipschitz_bound(zlo, zhi, self._state_mask())
            M_R = self.residual_.norm_bound(zlo, zhi)
        factor = (1.0 - beta) * (1.0 + L_R)
        return Certificate(
            beta=beta,
            lipschitz=L_R,
            lipschitz_exact=L_exact,
            contraction_factor=factor,
            condition_holds=bool(factor < 1.0),
            M_P=float(M_P),
            M_P_exact=bool(M_P_exact),
            M_R=float(M_R),
            bound=float(M_P + M_R / beta) if beta > 0 else float("inf"),
            input_box=self.input_box_,
            state_box=self.state_box_,
            state_set="clip" if self.clip_x is not None else "training",
        )

    # ------------------------------------------------------------------ persistence
    def save(self, path) -> None:
        """Write the fitted predictor to ``path`` (pickle-free ``.npz``, see :mod:`anchortools.persistence`)."""
        from .persistence import save_predictor

        save_predictor(self, path)


class EquilibriumPriorPredictor(AnchoredPredictor):
    """EQUILIBRIUM PRIOR (Eq. 12): anchor only, ``x+ = (1 - beta) x + beta P(u)``.

    Parameters
    ----------
    beta : float in (0, 1], default=0.5
        Anchoring strength.
    lambda_p : float >= 0, default=1e-3
        Ridge weight of the equilibrium prior.
    lift_u : Lift, str or dict, default="identity"
        Feature lift of the input for the prior.
    fit_intercept : bool, default=True
        Unpenalised bias in the ridge maps (see :class:`~anchortools.components.EquilibriumPrior`).
    clip_u, clip_x : float > 0 or None, default=None
        Saturation of normalised inputs and states (the paper's c; the authors use 8).
    eps : float > 0, default=1e-8
        Added to the standard deviations of the normaliser.
    """

    name = "equilibrium_prior"
    _prior = "ridge"

    def __init__(self, beta=0.5, *, lambda_p=1e-3, lift_u="identity", fit_intercept=True, clip_u=None, clip_x=None, eps=DEFAULT_EPS):
        self.beta = beta
        self.lambda_p = lambda_p
        self.lift_u = lift_u
        self.fit_intercept = fit_intercept
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps


class ResidualPredictor(AnchoredPredictor):
    """RESIDUAL (Eq. 13): no anchor, ``x+ = x + R([x; u])`` with R fitted on D1 alone.

    Parameters
    ----------
    lambda_r : float >= 0, default=1.0
        Ridge weight of the residual.
    lift_z : Lift, str or dict, default="identity"
        Feature lift of the regressor [x; u].
    fit_intercept : bool, default=True
    clip_r : float > 0 or None, default=None
        Saturation of normalised residual outputs (the paper uses 2).
    clip_u, clip_x : float > 0 or None, default=None
    eps : float > 0, default=1e-8
    """

    name = "residual"
    _has_residual = True

    def __init__(self, lambda_r=1.0, *, lift_z="identity", fit_intercept=True, clip_r=None, clip_u=None, clip_x=None, eps=DEFAULT_EPS):
        self.lambda_r = lambda_r
        self.lift_z = lift_z
        self.fit_intercept = fit_intercept
        self.clip_r = clip_r
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps


class HybridPredictor(AnchoredPredictor):
    """HYBRID (Eq. 2-6, Algorithm 1): ridge anchor plus a prior-consistent lifted residual.

    Parameters
    ----------
    beta : float in (0, 1], default=0.5
    lambda_p : float >= 0, default=1e-3
    lambda_r : float >= 0, default=1.0
    lift_u : default="identity"
        Feature lift of the input for the prior.
    lift_z : default="identity"
        Feature lift of z = [x_bar; u] for the residual.
    fit_intercept : bool, default=True
    clip_r, clip_u, clip_x : float > 0 or None, default=None
    eps : float > 0, default=1e-8
    enforce_stability : bool, default=False
        After fitting, shrink the residual so that condition (11) holds with
        ``L_R <= stability_margin * beta / (1 - beta)`` over the certificate's box.
    stability_margin : float in (0, 1), default=0.99
    """

    name = "hybrid"
    _prior = "ridge"
    _has_residual = True

    def __init__(
        self,
        beta=0.5,
        *,
        lambda_p=1e-3,
        lambda_r=1.0,
        lift_u="identity",
        lift_z="identity",
        fit_intercept=True,
        clip_r=None,
        clip_u=None,
        clip_x=None,
        eps=DEFAULT_EPS,
        enforce_stability=False,
        stability_margin=0.99,
    ):
        self.beta = beta
        self.lambda_p = lambda_p
        self.lambda_r = lambda_r
        self.lift_u = lift_u
        self.lift_z = lift_z
        self.fit_intercept = fit_intercept
        self.clip_r = clip_r
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps
        self.enforce_stability = enforce_stability
        self.stability_margin = stability_margin


class NeuralPriorPredictor(AnchoredPredictor):
    """NEURAL PRIOR (Eq. 14): ``x+ = (1 - beta) x + beta f_theta(u)`` with an MLP anchor.

    Parameters
    ----------
    beta : float in (0, 1], default=0.5
    hidden_layer_sizes : tuple of int, default=(128, 256, 256)
    mlp_alpha : float >= 0, default=1e-4
        L2 penalty of the MLP.
    learning_rate_init : float > 0, default=1e-3
    max_iter : int, default=200
        Maximum training epochs.
    batch_size : int, default=128
    validation_fraction : float in (0, 1), default=0.1
        Share of D2 held out for early stopping.
    n_iter_no_change : int, default=10
    random_state : int, default=0
    clip_u, clip_x : float > 0 or None, default=None
    eps : float > 0, default=1e-8
    """

    name = "neural_prior"
    _prior = "neural"

    def __init__(
        self,
        beta=0.5,
        *,
        hidden_layer_sizes=(128, 256, 256),
        mlp_alpha=1e-4,
        learning_rate_init=1e-3,
        max_iter=200,
        batch_size=128,
        validation_fraction=0.1,
        n_iter_no_change=10,
        random_state=0,
        clip_u=None,
        clip_x=None,
        eps=DEFAULT_EPS,
    ):
        self.beta = beta
        self.hidden_layer_sizes = hidden_layer_sizes
        self.mlp_alpha = mlp_alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps


class NeuralHybridPredictor(AnchoredPredictor):
    """NEURAL HYBRID (Eq. 15): MLP anchor plus the same prior-consistent lifted residual.

    Parameters are those of :class:`NeuralPriorPredictor` plus the residual's
    (``lambda_r``, ``lift_z``, ``fit_intercept``, ``clip_r``) and ``enforce_stability``,
    ``stability_margin`` as in :class:`HybridPredictor`.
    """

    name = "neural_hybrid"
    _prior = "neural"
    _has_residual = True

    def __init__(
        self,
        beta=0.5,
        *,
        hidden_layer_sizes=(128, 256, 256),
        mlp_alpha=1e-4,
        learning_rate_init=1e-3,
        max_iter=200,
        batch_size=128,
        validation_fraction=0.1,
        n_iter_no_change=10,
        random_state=0,
        lambda_r=1.0,
        lift_z="identity",
        fit_intercept=True,
        clip_r=None,
        clip_u=None,
        clip_x=None,
        eps=DEFAULT_EPS,
        enforce_stability=False,
        stability_margin=0.99,
    ):
        self.beta = beta
        self.hidden_layer_sizes = hidden_layer_sizes
        self.mlp_alpha = mlp_alpha
        self.learning_rate_init = learning_rate_init
        self.max_iter = max_iter
        self.batch_size = batch_size
        self.validation_fraction = validation_fraction
        self.n_iter_no_change = n_iter_no_change
        self.random_state = random_state
        self.lambda_r = lambda_r
        self.lift_z = lift_z
        self.fit_intercept = fit_intercept
        self.clip_r = clip_r
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps
        self.enforce_stability = enforce_stability
        self.stability_margin = stability_margin


class PhysicsPriorPredictor(AnchoredPredictor):
    """PHYSICS PRIOR: the template model alone, ``x+ = F(x, u)`` (the benchmarks' prior).

    Parameters
    ----------
    prior_step : casadi.Function
        One-step map ``(x, u) -> x_next`` in physical units (see
        :func:`anchortools.physics.prior_from_plant`).
    clip_u, clip_x : float > 0 or None, default=None
    eps : float > 0, default=1e-8
    """

    name = "physics_prior"
    _prior = "physics"

    def __init__(self, prior_step=None, *, clip_u=None, clip_x=None, eps=DEFAULT_EPS):
        self.prior_step = prior_step
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps


class PhysicsHybridPredictor(AnchoredPredictor):
    """HYBRID with a physics-prior anchor (Sec. IV-B): ``x_bar = F(x, u)``, then the lifted
    residual ``x+ = x_bar + R([x_bar; u])`` trained on ``x_{k+1} - F(x_k, u_k)``.

    Parameters
    ----------
    prior_step : casadi.Function
        One-step map ``(x, u) -> x_next`` of the template model, physical units.
    lambda_r, lift_z, fit_intercept, clip_r, clip_u, clip_x, eps
        As in :class:`HybridPredictor`.
    """

    name = "physics_hybrid"
    _prior = "physics"
    _has_residual = True

    def __init__(
        self,
        prior_step=None,
        *,
        lambda_r=1.0,
        lift_z="identity",
        fit_intercept=True,
        clip_r=None,
        clip_u=None,
        clip_x=None,
        eps=DEFAULT_EPS,
    ):
        self.prior_step = prior_step
        self.lambda_r = lambda_r
        self.lift_z = lift_z
        self.fit_intercept = fit_intercept
        self.clip_r = clip_r
        self.clip_u = clip_u
        self.clip_x = clip_x
        self.eps = eps


#: Predictor classes by name, in the paper's Table I order (then the physics-prior pair).
PREDICTORS: dict[str, type[AnchoredPredictor]] = {
    cls.name: cls
    for cls in (
        EquilibriumPriorPredictor,
        NeuralPriorPredictor,
        ResidualPredictor,
        HybridPredictor,
        NeuralHybridPredictor,
        PhysicsPriorPredictor,
        PhysicsHybridPredictor,
    )
}

#: The five predictors of the paper's Table I.
TABLE1_PREDICTORS = ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid")


def make_predictor(name: str, **params) -> AnchoredPredictor:
    """Construct a predictor by name (see :data:`PREDICTORS`) with hyper-parameters ``params``."""
    if name not in PREDICTORS:
        raise ValueError(f"unknown predictor {name!r}; choose one of {list(PREDICTORS)}")
    cls = PREDICTORS[name]
    valid = cls._get_param_names()
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"predictor {name!r} has no parameter(s) {unknown}; its parameters are {valid}")
    return cls(**params)
