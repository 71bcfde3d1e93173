"""The anchored predictor, built from components, and the paper's predictors as its presets.

``AnchoredPredictor(anchor=..., residual=..., beta=...)`` runs, on the normalised state ``x``
under input ``u``, the one-step update ``x+ = clip(x_bar + R([x_bar; u]))`` where

* ``x_bar = (1 - beta) x + beta P(u)`` for an equilibrium anchor P (Eq. 2),
* ``x_bar = F(x, u)`` for a one-step anchor F (a template model, Sec. IV-B),
* ``x_bar = x`` without an anchor, and the residual term is absent without a residual.

:func:`make_predictor` returns the presets (the paper's Sec. II-D and IV-B):

=====================  =====================================================  ==========
name                   anchor, residual                                       paper
=====================  =====================================================  ==========
``equilibrium_prior``  :class:`EquilibriumPrior`, none                         Eq. 12
``neural_prior``       :class:`NeuralPrior`, none                              Eq. 14
``residual``           none, :class:`Residual`                                 Eq. 13
``hybrid``             :class:`EquilibriumPrior`, :class:`Residual`            Eq. 2, 6
``neural_hybrid``      :class:`NeuralPrior`, :class:`Residual`                 Eq. 15
``physics_prior``      :class:`OneStepPrior`, none                             IV-B
``physics_hybrid``     :class:`OneStepPrior`, :class:`Residual`                IV-B
=====================  =====================================================  ==========

and, with a linear latent-state residual (:class:`~anchortools.models.latent.LatentAnchoredPredictor`,
:data:`LATENT_PRESETS`): ``latent_hybrid`` (:class:`EquilibriumPrior`) and
``latent_neural_hybrid`` (:class:`NeuralPrior`).

Component parameters are set with scikit-learn's nested names, e.g.
``make_predictor("hybrid", beta=0.75, residual__alpha=1.0, residual__clip=2.0)``.
``residual__form="direct"`` makes the ridge regress the next state instead of the residual
target: ``make_predictor("residual", residual__form="direct")`` is RESIDUAL as the authors'
released code fits it, the form behind Table I's RESIDUAL row (the paper's text gives Eq. 13,
the default ``"increment"``); see :class:`Residual`.
The residual is trained *prior-consistently*: on anchored training states
``x_bar_{k+1} = (1 - beta) x_k + beta P(u_k)`` with target ``x_{k+1} - x_bar_{k+1}`` (Eq. 3).
Default-off options of :class:`AnchoredPredictor` change how the residual is trained (the
paper's predictors leave them off; measured effects on the continuum arm are in issue 16):

* ``equilibrium_weight`` > 0 adds D2 as residual rows: a resting arm ``x_k = x_{k+1} = x_eq(u)``
  gives the regressor ``[x_bar_eq; u]`` with target ``x_eq - x_bar_eq``, so the fitted
  residual (nearly) keeps every equilibrium of D2 fixed; the weight is their total share
  relative to D1 (1: D2's rows weigh as much as all of D1's together).
* ``multistep_iterations`` > 0 trains on the predictor's own multi-step states, staying linear
  in the parameters (data aggregation, "DAgger"/"data as demonstrator"): each iteration rolls
  the current predictor out over windows of ``multistep_horizon`` steps of every training
  trajectory, starting from the measured state, and adds rows whose regressor is the anchored
  *predicted* state and whose target is the *measured* next state minus it; the residual is
  refitted on all rows gathered so far.
* ``enforce_stability`` shrinks the residual after every fit so that condition (11) holds.

Users pass and receive physical units; internally every map runs on z-scored coordinates
whose statistics come from the valid training trajectories (D1).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from sklearn.base import clone
from sklearn.utils.validation import check_is_fitted

from anchortools.core._validation import InstanceOf, Interval, Optional, Options
from anchortools.models.anchors import ANCHORS, Anchor, EquilibriumPrior, NeuralPrior, OneStepPrior
from anchortools.models.baselines._embedding import casadi_shift, shift
from anchortools.models.certificate import Certificate
from anchortools.core.capabilities import rest_history
from anchortools.core.estimator import Predictor
from anchortools.core.normalization import DEFAULT_EPS, ZScore, saved_scalers
from anchortools.models.latent import LatentAnchoredPredictor
from anchortools.models.residual import Residual
from anchortools.core.rollouts import rollout_map

__all__ = ["AnchoredPredictor", "LATENT_PRESETS", "PRESETS", "TABLE1_PREDICTORS", "make_predictor", "preset_name"]

_positive = Interval(0, None, "neither")


def _clip(a, bound):
    return a if bound is None else np.clip(a, -bound, bound)


def _clip_casadi(expr, bound):
    return expr if bound is None else ca.fmin(ca.fmax(expr, -float(bound)), float(bound))


class AnchoredPredictor(Predictor):
    """An anchor and/or a lifted residual under one rollout interface (see the module docstring).

    Parameters
    ----------
    anchor : Anchor or None, default=None
        The anchor (:class:`~anchortools.models.anchors.Anchor`: EquilibriumPrior, NeuralPrior,
        OneStepPrior); an equilibrium anchor is fitted on D2, a one-step anchor is used as given.
    residual : Residual or None, default=None
        The residual, fitted on D1 (on the anchored states when there is an anchor).
    beta : float in (0, 1], default=0.5
        Anchoring strength of an equilibrium anchor (unused otherwise).
    anchor_time_constant : float > 0 or None, default=None
        The pull as a time constant tau (s) instead: ``beta = 1 - exp(-dt / tau)``, the sampled
        first-order lag toward ``P(u)``, so that the anchoring does not change with the sample
        period ``dt`` of the data; None uses ``beta``.
    clip_x, clip_u : float > 0 or None, default=None
        Saturation of normalised states and inputs (the paper's c; the authors use 8).
    eps : float > 0, default=1e-8
        Added to the standard deviations of the normalisers.
    enforce_stability : bool, default=False
        After fitting, shrink the residual so that condition (11) holds with
        ``L_R <= stability_margin * beta / (1 - beta)`` over the certificate's box
        (equilibrium anchor and residual only); with ``history`` > 0, scale its state
        coefficients until the embedded map's spectral radius is at most ``stability_margin``
        (saturation-free increment form), which makes the Lyapunov certificate hold.
    stability_margin : float in (0, 1), default=0.99
    equilibrium_weight : float >= 0, default=0.0
        Total weight of D2 as residual rows relative to D1's (each equilibrium row weighs
        ``equilibrium_weight * N1 / N2``); 0 (the paper) adds none. Needs an equilibrium
        anchor and a residual.
    multistep_iterations : int >= 0, default=0
        Data-aggregation refits on the predictor's own rollout states (see the module
        docstring); 0 (the paper) fits one step ahead only. Needs a residual.
    multistep_horizon : int >= 2, default=20
        Window length (steps) of those rollouts; windows tile each training trajectory.
    history : int >= 0, default=0
        Past samples the residual sees (delay embedding; 0, the paper, is memoryless): its
        regressor is ``[x_bar_k; u_k; x_{k-1}; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]``
        (normalised) while the anchor pulls the newest state ``x_k``. Rollouts from ``x0``
        alone take the plant at rest at ``x0`` with zero input before it (``rollout(..., past=)``
        gives a measured past); the exported state is
        ``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]`` (:meth:`encode`).

    Attributes
    ----------
    anchor_ : fitted copy of ``anchor`` or None
    residual_ : fitted copy of ``residual`` or None
    x_scaler_, u_scaler_ : ZScore
        State and input normalisation fitted on the valid training trajectories.
    input_box_, state_box_ : tuple (lo, hi)
        Normalised training input box U and the state set S used by :meth:`certificate`.
    shrink_factor_ : float
        Factor the residual was shrunk by to satisfy (11) (1 when not enforced or not needed),
        at the last fit.
    n_residual_rows_ : dict
        Rows the residual was fitted on by origin: ``one_step``, ``equilibria``, ``multistep``.
    n_x_, n_u_, dt_, layout_, state_std_
        See :class:`~anchortools.core.estimator.Predictor`.
    """

    _parameter_constraints = {
        "anchor": Optional(InstanceOf((Anchor,))),
        "residual": Optional(InstanceOf((Residual,))),
        "beta": Interval(0, 1, "right"),
        "anchor_time_constant": Optional(_positive),
        "clip_u": Optional(_positive),
        "clip_x": Optional(_positive),
        "eps": _positive,
        "enforce_stability": Options((True, False)),
        "stability_margin": Interval(0, 1, "neither"),
        "equilibrium_weight": Interval(0, None, "left"),
        "multistep_iterations": Interval(0, None, "left", integer=True),
        "multistep_horizon": Interval(2, None, "left", integer=True),
        "history": Interval(0, None, "left", integer=True),
    }
    _fitted_attr = "x_scaler_"
    #: The component parameters and the classes each may hold (by the name a saved file stores).
    _components = {"anchor": ANCHORS, "residual": {"Residual": Residual}}

    def __init__(
        self,
        anchor=None,
        residual=None,
        *,
        beta=0.5,
        anchor_time_constant=None,
        clip_x=None,
        clip_u=None,
        eps=DEFAULT_EPS,
        enforce_stability=False,
        stability_margin=0.99,
        equilibrium_weight=0.0,
        multistep_iterations=0,
        multistep_horizon=20,
        history=0,
    ):
        self.anchor = anchor
        self.residual = residual
        self.beta = beta
        self.anchor_time_constant = anchor_time_constant
        self.clip_x = clip_x
        self.clip_u = clip_u
        self.eps = eps
        self.enforce_stability = enforce_stability
        self.stability_margin = stability_margin
        self.equilibrium_weight = equilibrium_weight
        self.multistep_iterations = multistep_iterations
        self.multistep_horizon = multistep_horizon
        self.history = history

    # ------------------------------------------------------------------ structure
    @property
    def requires_equilibria(self) -> bool:
        return self.anchor is not None and self.anchor.needs_equilibria

    @property
    def effective_beta(self) -> float:
        """beta for an equilibrium anchor (from ``anchor_time_constant`` and the data's dt when
        given); 0 otherwise (no contraction toward an equilibrium)."""
        if not self.requires_equilibria:
            return 0.0
        if self.anchor_time_constant is None:
            return float(self.beta)
        check_is_fitted(self, "dt_")
        return float(-np.expm1(-self.dt_ / float(self.anchor_time_constant)))

    def _validate_params(self) -> None:
        super()._validate_params()
        if self.anchor is None and self.residual is None:
            raise ValueError("AnchoredPredictor needs an anchor, a residual or both")
        if self.equilibrium_weight > 0 and (self.residual is None or not self.requires_equilibria):
            raise ValueError(
                f"AnchoredPredictor: equilibrium_weight={self.equilibrium_weight} needs an equilibrium anchor and a "
                "residual (set it to 0 otherwise)"
            )
        if self.multistep_iterations > 0 and self.residual is None:
            raise ValueError(
                f"AnchoredPredictor: multistep_iterations={self.multistep_iterations} needs a residual (set it to 0)"
            )
        if self.history > 0 and self.residual is None:
            raise ValueError(f"AnchoredPredictor: history={self.history} is what the residual sees; it needs a residual")
        if self.history > 0 and self.enforce_stability and (self.clip_x is not None or self.residual.clip is not None
                                                             or self.residual.form != "increment"):
            raise ValueError("AnchoredPredictor: enforce_stability with history > 0 bounds the embedded map's spectral "
                             "radius, which needs it affine: clip_x=None, residual__clip=None, residual__form='increment'")

    # ------------------------------------------------------------------ fitting
    def _fit(self, sets, equilibria) -> None:
        x_all = np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])
        u_all = np.concatenate([s.u.reshape(-1, s.n_u) for s in sets])
        self.x_scaler_ = ZScore(self.eps).fit(x_all)
        self.u_scaler_ = ZScore(self.eps).fit(u_all)
        self.state_std_ = self.x_scaler_.std_  # one array: the deviations of the training states

        u_boxes = [self._norm_u(u_all)]
        us_eq = xs_eq = None
        if self.requires_equilibria:
            us_eq, xs_eq = self._norm_u(equilibria.u), self._clip_x(self.x_scaler_.transform(equilibria.x))
            u_boxes.append(us_eq)
        self.anchor_ = None
        if self.anchor is not None:
            self.anchor_ = clone(self.anchor).set_coordinates(self.x_scaler_, self.u_scaler_).fit_anchor(us_eq, xs_eq)
        u_all = np.concatenate(u_boxes)
        self.input_box_ = (u_all.min(axis=0), u_all.max(axis=0))

        rows = [self._embedded_transitions(s) for s in sets]
        zs0, us0, xs1 = (np.concatenate([r[i] for r in rows]) for i in range(3))
        xbar = self._anchor(zs0[:, : self.n_x_], us0)
        self.state_box_ = self._state_box(xbar)
        self.shrink_factor_ = 1.0
        self.residual_ = None
        self.n_residual_rows_ = {"one_step": 0, "equilibria": 0, "multistep": 0}
        if self.residual is None:
            return
        Z, Y, w = [self._regressor(xbar, us0, zs0)], [xs1 - xbar], [np.ones(len(xbar))]
        self.n_residual_rows_["one_step"] = len(xbar)
        if self.equilibrium_weight > 0:
            xbar_eq = self._anchor(xs_eq, us_eq)
            Z.append(self._regressor(xbar_eq, us_eq, self._embed(xs_eq, xs_eq, us_eq)))
            Y.append(xs_eq - xbar_eq)
            w.append(np.full(len(xs_eq), self.equilibrium_weight * len(xbar) / len(xs_eq)))
            self.n_residual_rows_["equilibria"] = len(xs_eq)
        self._fit_residual(Z, Y, w)
        for _ in range(self.multistep_iterations):
            z, y = self._multistep_rows(sets)
            Z.append(z)
            Y.append(y)
            w.append(np.ones(len(z)))
            self.n_residual_rows_["multistep"] += len(z)
            self._fit_residual(Z, Y, w)

    def _fit_residual(self, Z, Y, w) -> None:
        """Fit a fresh residual on the stacked rows, then shrink it if stability is enforced."""
        weights = np.concatenate(w)
        self.residual_ = clone(self.residual).fit(
            np.concatenate(Z), np.concatenate(Y), None if np.all(weights == 1.0) else weights
        )
        beta = self.effective_beta
        if self.enforce_stability and self.history > 0:
            self.shrink_factor_ = self._shrink_to_spectral_margin()
        elif self.requires_equilibria and self.enforce_stability and beta < 1:
            target = self.stability_margin * beta / (1 - beta)
            self.shrink_factor_ = self.residual_.enforce_lipschitz(target, *self._z_box(), self._state_mask())

    def _shrink_to_spectral_margin(self, iterations: int = 40, tol: float = 1e-12) -> float:
        """Scale the residual's state coefficients by a factor s in [0, 1] at which the embedded
        map's spectral radius reaches ``stability_margin`` from below (the boundary of the
        feasible bracket [lo, hi], found to ``tol`` by the Illinois variant of regula falsi,
        with a bisection step whenever a step fails to halve the bracket: each evaluation is an
        eigenvalue problem of the embedded state); then the Lyapunov certificate of the embedded
        state holds. Returns s (1: nothing changed). When even s = 0 exceeds the margin (no
        anchor: the state's own identity), nothing is changed."""
        res = self.residual_
        if res.lift_.linear_map_ is None:
            raise ValueError("AnchoredPredictor: enforce_stability with history > 0 needs a linear residual lift")
        rows = np.flatnonzero(np.abs(res.lift_.linear_map_[self._state_mask()]).sum(axis=0) > 0)  # features of state entries
        coef = res.coef_.copy()

        def radius(scale):
            res.coef_ = coef.copy()
            res.coef_[rows] *= scale
            return float(np.abs(np.linalg.eigvals(self.embedded_state_matrix())).max())

        margin = float(self.stability_margin)
        f_hi = radius(1.0) - margin
        if f_hi <= 0:
            return 1.0
        f_lo = radius(0.0) - margin
        if f_lo > 0:
            res.coef_ = coef
            return 1.0
        lo, hi, side = 0.0, 1.0, 0
        for _ in range(iterations):
            if hi - lo <= tol:
                break
            width = hi - lo
            mid = lo + width * f_lo / (f_lo - f_hi) if f_hi != f_lo else 0.5 * (lo + hi)
            if not lo < mid < hi:
                mid = 0.5 * (lo + hi)
            f_mid = radius(mid) - margin
            if f_mid <= 0:
                lo, f_lo = mid, f_mid
                f_hi = f_hi / 2 if side == -1 else f_hi  # Illinois: halve the end that stayed twice
                side = -1
            else:
                hi, f_hi = mid, f_mid
                f_lo = f_lo / 2 if side == 1 else f_lo
                side = 1
            if hi - lo > width / 2:  # too slow a step: bisect once
                mid = 0.5 * (lo + hi)
                f_mid = radius(mid) - margin
                if f_mid <= 0:
                    lo, f_lo = mid, f_mid
                else:
                    hi, f_hi = mid, f_mid
                side = 0
        radius(lo)
        return lo

    def _multistep_rows(self, sets):
        """Regressors at the current predictor's own states and measured next-state targets:
        windows of ``multistep_horizon`` steps tile every training trajectory, each rolled out
        from its measured first state; the rows are the window's predicted states after at
        least one predicted step."""
        H = int(self.multistep_horizon)
        n_x = self.n_x_
        Z, Y = [], []
        for s in sets:
            xs, us, zs = self._embedded_sequence(s)
            T = xs.shape[1]
            for start in range(0, T - 2, H):
                stop = min(start + H, T - 1)  # the window predicts states start+1 .. stop
                z = zs[:, start]
                for k in range(start, stop):
                    if k > start:
                        xb = self._anchor(z[:, :n_x], us[:, k])
                        Z.append(self._regressor(xb, us[:, k], z))
                        Y.append(xs[:, k + 1] - xb)
                    z = self._update(z, us[:, k])
        Z, Y = np.concatenate(Z), np.concatenate(Y)
        ok = np.isfinite(Z).all(axis=1) & np.isfinite(Y).all(axis=1)
        return Z[ok], Y[ok]

    def embedded_state_matrix(self) -> np.ndarray:
        """The saturation-free map's matrix on the normalised embedded state (row vectors:
        ``zs+ = zs M + c(u)``), the companion form of the delay embedding (:meth:`_update`).

        Returns
        -------
        array (n_z, n_z)
            ValueError when the map is not affine in the state (a nonlinear residual lift, a
            one-step anchor) or saturates it (``clip_x`` or the residual's ``clip``).
        """
        check_is_fitted(self, "x_scaler_")
        if self.clip_x is not None:
            raise ValueError(f"clip_x={self.clip_x} saturates the state, which is not non-expansive in a Lyapunov "
                             "norm; fit with clip_x=None")
        if self.anchor_ is not None and not self.anchor_.certifiable:
            raise ValueError(f"a {type(self.anchor_).__name__} anchor is not covered (equilibrium anchors only)")
        n_x, n_u, h = self.n_x_, self.n_u_, int(self.history)
        n_z = self.n_z_
        M = np.zeros((n_z, n_z))
        M[:n_x, :n_x] = np.eye(n_x)
        res = self.residual_
        if res is not None:
            if res.clip is not None:
                raise ValueError(f"the residual's clip={res.clip} saturates it; fit with residual__clip=None")
            J = res.state_jacobian(self._state_mask())  # u_k is the input, not part of the state
            if J is None:
                raise ValueError("the residual's lift must be linear (the map must be affine)")
            M[:n_x, :n_x] += J[:n_x]
            M[n_x:, :n_x] = J[n_x:]
        M[:n_x, :n_x] *= 1.0 - self.effective_beta
        for i in range(h):  # the past slides one slot: x_{k-i} -> slot i + 1, u_{k-1-j} -> slot j + 2
            M[n_x * i: n_x * (i + 1), n_x * (i + 1): n_x * (i + 2)] = np.eye(n_x)
        off = n_x * (h + 1)
        for j in range(h - 1):
            M[off + n_u * j: off + n_u * (j + 1), off + n_u * (j + 1): off + n_u * (j + 2)] = np.eye(n_u)
        return M

    def _state_box(self, xbar_train):
        """S: provably containing the anchored rollout states when states are clipped, else
        the range of the anchored training states."""
        if self.clip_x is None:
            return xbar_train.min(axis=0), xbar_train.max(axis=0)
        c = float(self.clip_x)
        if not self.requires_equilibria:
            return np.full(self.n_x_, -c), np.full(self.n_x_, c)
        plo, phi = self.anchor_.output_box(*self.input_box_)
        b = self.effective_beta
        return (1 - b) * -c + b * plo, (1 - b) * c + b * phi

    def _z_box(self):
        return (
            np.concatenate([self.state_box_[0], self.input_box_[0]]),
            np.concatenate([self.state_box_[1], self.input_box_[1]]),
        )

    def _state_mask(self):
        """True at the residual regressor's state entries: all but the input u_k (with h = 0,
        ``[x_bar; u]`` -> the first n_x)."""
        mask = np.ones((self.n_x_ + self.n_u_) * (int(self.history) + 1), bool)
        mask[self.n_x_: self.n_x_ + self.n_u_] = False
        return mask

    # ------------------------------------------------------------------ delay embedding (normalised)
    # The normalised embedded state is zs_k = [xs_k, xs_{k-1}, ..., xs_{k-h}, us_{k-1}, ..., us_{k-h}]
    # (n_x (h + 1) + n_u h columns); with h = 0 it is the state itself.
    def _embed(self, xs, past_xs, past_us):
        """zs of the newest states xs (m, n_x) and a past given as one state and one input
        repeated (rest) -- past_xs (m, n_x), past_us (m, n_u) -- for every past sample."""
        h = int(self.history)
        return np.hstack([xs, np.tile(past_xs, h), np.tile(past_us, h)])

    def _rest_input(self, m: int) -> np.ndarray:
        """The normalised zero input, (m, n_u)."""
        return np.repeat(self._norm_u(np.zeros((1, self.n_u_))), m, axis=0)

    def _embedded_sequence(self, s):
        """xs (n, T, n_x), us (n, T, n_u) normalised and zs (n, T, n_zs) of a trajectory set,
        the past before its first sample taken at rest with zero input."""
        h = int(self.history)
        xs = self._clip_x(self.x_scaler_.transform(s.x.reshape(-1, s.n_x))).reshape(s.x.shape)
        us = self._norm_u(s.u.reshape(-1, s.n_u)).reshape(s.u.shape)
        if h == 0:
            return xs, us, xs
        n, T = xs.shape[:2]
        x_pad = np.concatenate([np.repeat(xs[:, :1], h, axis=1), xs], axis=1)
        u_pad = np.concatenate([np.repeat(self._rest_input(n)[:, None], h, axis=1), us], axis=1)
        zs = np.concatenate([x_pad[:, h - i: h - i + T] for i in range(h + 1)]
                            + [u_pad[:, h - i: h - i + T] for i in range(1, h + 1)], axis=2)
        return xs, us, zs

    def _embedded_transitions(self, s):
        """(zs_k, us_k, xs_{k+1}) of every transition of a set, stacked (as ``transitions``)."""
        xs, us, zs = self._embedded_sequence(s)
        return zs[:, :-1].reshape(-1, zs.shape[2]), us[:, :-1].reshape(-1, us.shape[2]), xs[:, 1:].reshape(-1, xs.shape[2])

    def _regressor(self, xbar, us, zs):
        """The residual's regressor [x_bar; u_k; the past of zs]."""
        parts = [xbar, us] if self.history == 0 else [xbar, us, zs[:, self.n_x_:]]
        return np.concatenate(parts, axis=1)  # a rollout's hot path: no hstack, no empty piece

    # ------------------------------------------------------------------ normalised one-step map
    def _norm_u(self, u):
        return _clip(self.u_scaler_.transform(u), self.clip_u)

    def _clip_x(self, xs):
        return _clip(xs, self.clip_x)

    def _anchor(self, xs, us, prior_values=None):
        """x_bar (Eq. 2, or F(x, u) for a one-step anchor, or x without an anchor);
        ``prior_values`` are P(us) when already known."""
        return xs if self.anchor_ is None else self.anchor_.pull(xs, us, self.effective_beta, prior_values)

    def _update(self, zs, us, prior_values=None):
        """zs_{k+1} of the normalised embedded state zs_k (the state itself when h = 0)."""
        n_x, h = self.n_x_, int(self.history)
        xbar = self._anchor(zs[:, :n_x], us, prior_values)
        if self.residual_ is not None:
            xbar = xbar + self.residual_.predict(self._regressor(xbar, us, zs))
        return shift(zs, self._clip_x(xbar), us, n_x, self.n_u_, h)

    # ------------------------------------------------------------------ physical-unit maps
    def _encode_normalised(self, x, past=None):
        """zs of measured states x (m, n_x) and their past (see :meth:`encode`)."""
        xs = self._clip_x(self.x_scaler_.transform(x))
        if past is None:
            return self._embed(xs, xs, self._rest_input(len(xs)))
        x_past, u_past = past
        h = int(self.history)
        px = self._clip_x(self.x_scaler_.transform(x_past.reshape(-1, self.n_x_))).reshape(x_past.shape)
        pu = self._norm_u(u_past.reshape(-1, self.n_u_)).reshape(u_past.shape)
        return np.hstack([xs, *(px[:, h - i] for i in range(1, h + 1)), *(pu[:, h - i] for i in range(1, h + 1))])

    def _step(self, x, u):
        zs = self._encode_normalised(x)
        return self.x_scaler_.inverse_transform(self._update(zs, self._norm_u(u))[:, : self.n_x_])

    def _rollout(self, x0, u, past=None):
        us = self._norm_u(u.reshape(-1, self.n_u_)).reshape(u.shape)
        xs0 = self._encode_normalised(x0, None if past is None else self._check_past(x0, past))
        n_u = self.n_u_
        pu = None if self.anchor_ is None else self.anchor_.prior_values(us.reshape(-1, n_u))
        if pu is not None:
            # P(u) does not depend on the state: evaluated for the whole input sequence at
            # once and carried beside u through the loop.
            pu = pu.reshape(us.shape[:2] + (-1,))
            xs = rollout_map(lambda x, a: self._update(x, a[:, :n_u], a[:, n_u:]), xs0, np.concatenate([us, pu], axis=2))
        else:
            xs = rollout_map(self._update, xs0, us)
        out = self.x_scaler_.inverse_transform(xs[:, :, : self.n_x_])
        out[:, 0] = x0
        return out

    def casadi(self, x, u):
        """The one-step map of CasADi column vectors x (n_x x 1) and u (n_u x 1), physical units,
        equal to :meth:`step` to round-off (saturations become ``fmin``/``fmax``).

        Parameters
        ----------
        x : casadi.SX or casadi.MX (n_x x 1)
            Symbolic state, physical units.
        u : casadi.SX or casadi.MX (n_u x 1)
            Symbolic input, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
            Predicted next state, physical units.
        """
        check_is_fitted(self, "x_scaler_")
        if self.history > 0:
            raise ValueError(f"AnchoredPredictor.casadi maps the state of a memoryless predictor; with "
                             f"history={self.history} use casadi_step on the embedded state (encode)")
        return self.casadi_step(x, u)

    # ------------------------------------------------------------------ state-space form (CasadiForm)
    @property
    def n_z_(self) -> int:
        """Size of the internal state ``z_k = [x_k; ...; x_{k-h}; u_{k-1}; ...; u_{k-h}]``
        (the state itself when ``history`` is 0)."""
        check_is_fitted(self, "x_scaler_")
        return self.n_x_ * (self.history + 1) + self.n_u_ * self.history

    def casadi_step(self, z, u):
        """``z_{k+1}`` of the internal state (physical units; saturations become ``fmin``/``fmax``),
        equal to one step of :meth:`rollout` to round-off.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state (:attr:`n_z_`), physical units.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_z x 1)
        """
        check_is_fitted(self, "x_scaler_")
        n_x, n_u, h = self.n_x_, self.n_u_, int(self.history)
        xm, xsd, um, usd = (ca.DM(a) for a in (self.x_scaler_.mean_, self.x_scaler_.scale_, self.u_scaler_.mean_,
                                               self.u_scaler_.scale_))

        def norm_x(v):
            return _clip_casadi((v - xm) / xsd, self.clip_x)

        def norm_u(v):
            return _clip_casadi((v - um) / usd, self.clip_u)

        us = norm_u(u)
        xs = norm_x(z[:n_x])
        past = [norm_x(z[n_x * i: n_x * (i + 1)]) for i in range(1, h + 1)]
        past += [norm_u(z[n_x * (h + 1) + n_u * j: n_x * (h + 1) + n_u * (j + 1)]) for j in range(h)]
        xbar = xs if self.anchor_ is None else self.anchor_.pull_casadi(xs, us, self.effective_beta)
        if self.residual_ is not None:
            xbar = xbar + self.residual_.casadi(ca.vertcat(xbar, us, *past))
        return casadi_shift(z, _clip_casadi(xbar, self.clip_x) * xsd + xm, u, n_x, n_u, h)

    def casadi_output(self, z):
        """The output of an internal state: its newest state ``z[:n_x]``.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_z x 1)
            Internal state, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return z[: self.n_x_]

    def encode(self, x, past=None) -> np.ndarray:
        """The internal state of measured states and their past (physical units).

        Parameters
        ----------
        x : array (m, n_x)
            Newest measured states.
        past : tuple (x_past (m, h, n_x), u_past (m, h, n_u)) or None
            The h samples before ``x``, oldest first (``u_past[:, -1]`` applied just before
            ``x``); None: the plant at rest at ``x`` with zero input.

        Returns
        -------
        array (m, n_z)
            ``[x; x_past[:, -1]; ...; x_past[:, 0]; u_past[:, -1]; ...; u_past[:, 0]]``.
        """
        check_is_fitted(self, "x_scaler_")
        x = np.array(x, dtype=float, ndmin=2)
        h = int(self.history)
        x_past, u_past = rest_history(x, h, self.n_u_) if past is None else self._check_past(x, past)
        return np.hstack([x, *(x_past[:, h - i] for i in range(1, h + 1)), *(u_past[:, h - i] for i in range(1, h + 1))])

    def _check_past(self, x, past):
        h = int(self.history)
        try:
            x_past, u_past = (np.asarray(a, dtype=float) for a in past)
        except (TypeError, ValueError):
            raise ValueError("past must be a pair (x_past, u_past) of arrays") from None
        want = ((x.shape[0], h, self.n_x_), (x.shape[0], h, self.n_u_))
        if (x_past.shape, u_past.shape) != want:
            raise ValueError(f"past must be x_past {want[0]} and u_past {want[1]} (history={h}), got "
                             f"{x_past.shape} and {u_past.shape}")
        return x_past, u_past

    def one_step_predictions(self, trajectories) -> np.ndarray:
        """Predictions of ``x[:, k + 1]`` from each measured ``x[:, k]`` with its measured past
        (the past before the first sample at rest with zero input).

        Parameters
        ----------
        trajectories : Trajectories
            (n, T, n_x) states and inputs, physical units.

        Returns
        -------
        array (n, T - 1, n_x)
        """
        check_is_fitted(self, "x_scaler_")
        zs0, us0, _ = self._embedded_transitions(trajectories)
        with np.errstate(all="ignore"):
            nxt = self._update(zs0, us0)[:, : self.n_x_]
        n, T = trajectories.x.shape[:2]
        return self.x_scaler_.inverse_transform(nxt).reshape(n, T - 1, self.n_x_)

    # ------------------------------------------------------------------ saved arrays
    def get_arrays(self) -> dict:
        """The fit as named arrays: scalers, boxes, the shrink factor and each component's
        arrays under ``anchor/`` and ``residual/`` (:class:`~anchortools.core.capabilities.SavesArrays`)."""
        check_is_fitted(self, "x_scaler_")
        arrays = {
            "x_scaler/mean": self.x_scaler_.mean_, "x_scaler/std": self.x_scaler_.std_,
            "u_scaler/mean": self.u_scaler_.mean_, "u_scaler/std": self.u_scaler_.std_,
            "boxes/input_lo": self.input_box_[0], "boxes/input_hi": self.input_box_[1],
            "boxes/state_lo": self.state_box_[0], "boxes/state_hi": self.state_box_[1],
            "fit/shrink_factor": np.array(self.shrink_factor_),
        }
        for part in ("anchor", "residual"):
            component = getattr(self, f"{part}_")
            if component is not None:
                arrays.update({f"{part}/{k}": np.asarray(v) for k, v in component.get_arrays().items()})
        return arrays

    @classmethod
    def array_shapes(cls, params: dict, n_x: int, n_u: int) -> dict:
        """Shapes of :meth:`get_arrays`, from the JSON parameters alone.

        Parameters
        ----------
        params : dict
            JSON parameters; ``anchor`` and ``residual`` are ``{"type", "params"}`` or None.
        n_x, n_u : int
            State and input sizes.

        Returns
        -------
        dict
            name -> ``(*shape, dtype kind)``; ValueError for a lift that does not fit.
        """
        out = {"x_scaler/mean": (n_x,), "x_scaler/std": (n_x,), "u_scaler/mean": (n_u,), "u_scaler/std": (n_u,),
               "boxes/input_lo": (n_u,), "boxes/input_hi": (n_u,), "boxes/state_lo": (n_x,), "boxes/state_hi": (n_x,),
               "fit/shrink_factor": ()}
        out = {k: (*v, "f") for k, v in out.items()}
        anchor, residual = params.get("anchor"), params.get("residual")
        if anchor is not None:
            shapes = ANCHORS[anchor["type"]].array_shapes(anchor["params"], n_x, n_u)
            out.update({f"anchor/{k}": v for k, v in shapes.items()})
        if residual is not None:
            h = params.get("history", 0)
            shapes = Residual.array_shapes_of(residual["params"], (n_x + n_u) * (h + 1), n_x)
            out.update({f"residual/{k}": v for k, v in shapes.items()})
        return out

    def set_arrays(self, arrays: dict, n_x: int, n_u: int):
        """Restore a fit from :meth:`get_arrays` output on this (unfitted) predictor, whose
        ``anchor`` and ``residual`` become the fitted components. Returns self.

        Parameters
        ----------
        arrays : dict
            Output of :meth:`get_arrays`.
        n_x, n_u : int
            State and input sizes.

        Raises
        ------
        ValueError
            Naming the array that does not fit.
        """
        self.x_scaler_, self.u_scaler_ = saved_scalers(arrays, self.eps)
        self.state_std_ = self.x_scaler_.std_  # both are the deviations of the training states
        for part, component in (("anchor", self.anchor), ("residual", self.residual)):
            own = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(part + "/")}
            if component is not None:
                if part == "anchor":
                    component.set_coordinates(self.x_scaler_, self.u_scaler_)
                try:
                    component.set_arrays_for(own, n_x, n_u) if part == "anchor" else \
                        component.set_arrays(own, (n_x + n_u) * (self.history + 1), n_x)
                except ValueError as exc:
                    raise ValueError(f"arrays '{part}/*': {exc}") from None
        self.anchor_, self.residual_ = self.anchor, self.residual
        for name in ("input", "state"):
            lo, hi = arrays[f"boxes/{name}_lo"], arrays[f"boxes/{name}_hi"]
            if (hi < lo).any():
                raise ValueError(f"arrays 'boxes/{name}_lo', 'boxes/{name}_hi': the {name} box must be intervals lo <= hi")
            setattr(self, f"{name}_box_", (lo, hi))
        self.shrink_factor_ = float(arrays["fit/shrink_factor"])
        if not 0 < self.shrink_factor_ <= 1:
            raise ValueError(f"array 'fit/shrink_factor': must be in (0, 1], got {self.shrink_factor_!r}")
        self.n_residual_rows_ = {}  # not saved: how the residual was fitted, not what it is
        return self

    # ------------------------------------------------------------------ stability certificate
    def certificate(self) -> Certificate:
        """Prop. 1 figures over the training input box (see :class:`Certificate`)."""
        check_is_fitted(self, "x_scaler_")
        if self.history > 0:
            raise ValueError(f"AnchoredPredictor: Prop. 1 covers memoryless predictors; with history={self.history} use "
                             "anchortools.analysis.lyapunov.lyapunov_certificate (the embedded state's contraction)")
        if self.anchor_ is not None and not self.anchor_.certifiable:
            raise ValueError(f"AnchoredPredictor: Prop. 1 covers the equilibrium anchors; a {type(self.anchor_).__name__} "
                             "has no certificate")
        beta = self.effective_beta
        M_P, M_P_exact = self.anchor_.norm_bound(*self.input_box_) if self.anchor_ is not None else (0.0, True)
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


#: The presets of :func:`make_predictor`: name -> (anchor class or None, has a residual), in the
#: paper's Table I order, then the physics-prior pair.
PRESETS: dict[str, tuple[type | None, bool]] = {
    "equilibrium_prior": (EquilibriumPrior, False),
    "neural_prior": (NeuralPrior, False),
    "residual": (None, True),
    "hybrid": (EquilibriumPrior, True),
    "neural_hybrid": (NeuralPrior, True),
    "physics_prior": (OneStepPrior, False),
    "physics_hybrid": (OneStepPrior, True),
}

#: The presets of :func:`make_predictor` with a linear latent-state residual
#: (:class:`~anchortools.models.latent.LatentAnchoredPredictor`): name -> anchor class.
LATENT_PRESETS: dict[str, type] = {
    "latent_hybrid": EquilibriumPrior,
    "latent_neural_hybrid": NeuralPrior,
}

#: The five predictors of the paper's Table I.
TABLE1_PREDICTORS = ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid")


def make_predictor(name: str, **params):
    """A preset of :data:`PRESETS` or :data:`LATENT_PRESETS` with its default components, then
    ``set_params(**params)``.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS` or :data:`LATENT_PRESETS`.
    **params
        Parameters of the predictor (``beta``, ``clip_x``, ...) and of its components by
        nested name (``anchor__alpha``, ``residual__lift``, ``anchor__function``, ...).

    Returns
    -------
    AnchoredPredictor or LatentAnchoredPredictor
        Unfitted.
    """
    if name in LATENT_PRESETS:
        predictor = LatentAnchoredPredictor(anchor=LATENT_PRESETS[name]())
    elif name in PRESETS:
        anchor_cls, has_residual = PRESETS[name]
        predictor = AnchoredPredictor(anchor=None if anchor_cls is None else anchor_cls(),
                                      residual=Residual() if has_residual else None)
    else:
        raise ValueError(f"unknown predictor {name!r}; choose one of {list(PRESETS) + list(LATENT_PRESETS)}")
    valid = sorted(predictor.get_params(deep=True))
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"predictor {name!r} has no parameter(s) {unknown}; its parameters are {valid}")
    return predictor.set_params(**params)


def preset_name(predictor) -> str | None:
    """The :data:`PRESETS` or :data:`LATENT_PRESETS` name whose structure ``predictor`` has (None
    for other estimators).

    Parameters
    ----------
    predictor : object
        Any estimator.

    Returns
    -------
    str or None
    """
    if isinstance(predictor, LatentAnchoredPredictor):
        return next((name for name, cls in LATENT_PRESETS.items() if type(predictor.anchor) is cls), None)
    if not isinstance(predictor, AnchoredPredictor):
        return None
    structure = (None if predictor.anchor is None else type(predictor.anchor), predictor.residual is not None)
    return next((name for name, preset in PRESETS.items() if preset == structure), None)
