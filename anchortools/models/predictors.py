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
from anchortools.models.certificate import Certificate
from anchortools.core.estimator import Predictor
from anchortools.core.normalization import DEFAULT_EPS, ZScore
from anchortools.models.residual import Residual
from anchortools.core.rollouts import rollout_map

__all__ = ["AnchoredPredictor", "PRESETS", "TABLE1_PREDICTORS", "make_predictor", "preset_name"]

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
    clip_x, clip_u : float > 0 or None, default=None
        Saturation of normalised states and inputs (the paper's c; the authors use 8).
    eps : float > 0, default=1e-8
        Added to the standard deviations of the normalisers.
    enforce_stability : bool, default=False
        After fitting, shrink the residual so that condition (11) holds with
        ``L_R <= stability_margin * beta / (1 - beta)`` over the certificate's box
        (equilibrium anchor and residual only).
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
        "clip_u": Optional(_positive),
        "clip_x": Optional(_positive),
        "eps": _positive,
        "enforce_stability": Options((True, False)),
        "stability_margin": Interval(0, 1, "neither"),
        "equilibrium_weight": Interval(0, None, "left"),
        "multistep_iterations": Interval(0, None, "left", integer=True),
        "multistep_horizon": Interval(2, None, "left", integer=True),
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
        clip_x=None,
        clip_u=None,
        eps=DEFAULT_EPS,
        enforce_stability=False,
        stability_margin=0.99,
        equilibrium_weight=0.0,
        multistep_iterations=0,
        multistep_horizon=20,
    ):
        self.anchor = anchor
        self.residual = residual
        self.beta = beta
        self.clip_x = clip_x
        self.clip_u = clip_u
        self.eps = eps
        self.enforce_stability = enforce_stability
        self.stability_margin = stability_margin
        self.equilibrium_weight = equilibrium_weight
        self.multistep_iterations = multistep_iterations
        self.multistep_horizon = multistep_horizon

    # ------------------------------------------------------------------ structure
    @property
    def requires_equilibria(self) -> bool:
        return self.anchor is not None and self.anchor.needs_equilibria

    @property
    def effective_beta(self) -> float:
        """beta for an equilibrium anchor; 0 otherwise (no contraction toward an equilibrium)."""
        return float(self.beta) if self.requires_equilibria else 0.0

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

    # ------------------------------------------------------------------ fitting
    def _fit(self, sets, equilibria) -> None:
        x_all = np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])
        u_all = np.concatenate([s.u.reshape(-1, s.n_u) for s in sets])
        self.x_scaler_ = ZScore(self.eps).fit(x_all)
        self.u_scaler_ = ZScore(self.eps).fit(u_all)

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

        transitions = [s.transitions() for s in sets]
        xs0 = self._clip_x(self.x_scaler_.transform(np.concatenate([t[0] for t in transitions])))
        us0 = self._norm_u(np.concatenate([t[1] for t in transitions]))
        xs1 = self._clip_x(self.x_scaler_.transform(np.concatenate([t[2] for t in transitions])))
        xbar = self._anchor(xs0, us0)
        self.state_box_ = self._state_box(xbar)
        self.shrink_factor_ = 1.0
        self.residual_ = None
        self.n_residual_rows_ = {"one_step": 0, "equilibria": 0, "multistep": 0}
        if self.residual is None:
            return
        Z, Y, w = [np.hstack([xbar, us0])], [xs1 - xbar], [np.ones(len(xbar))]
        self.n_residual_rows_["one_step"] = len(xbar)
        if self.equilibrium_weight > 0:
            xbar_eq = self._anchor(xs_eq, us_eq)
            Z.append(np.hstack([xbar_eq, us_eq]))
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
        if self.requires_equilibria and self.enforce_stability and beta < 1:
            target = self.stability_margin * beta / (1 - beta)
            self.shrink_factor_ = self.residual_.enforce_lipschitz(target, *self._z_box(), self._state_mask())

    def _multistep_rows(self, sets):
        """Regressors at the current predictor's own states and measured next-state targets:
        windows of ``multistep_horizon`` steps tile every training trajectory, each rolled out
        from its measured first state; the rows are the window's predicted states after at
        least one predicted step."""
        H = int(self.multistep_horizon)
        Z, Y = [], []
        for s in sets:
            xs = self._clip_x(self.x_scaler_.transform(s.x.reshape(-1, s.n_x))).reshape(s.x.shape)
            us = self._norm_u(s.u.reshape(-1, s.n_u)).reshape(s.u.shape)
            T = xs.shape[1]
            for start in range(0, T - 2, H):
                stop = min(start + H, T - 1)  # the window predicts states start+1 .. stop
                x = xs[:, start]
                for k in range(start, stop):
                    if k > start:
                        xb = self._anchor(x, us[:, k])
                        Z.append(np.hstack([xb, us[:, k]]))
                        Y.append(xs[:, k + 1] - xb)
                    x = self._update(x, us[:, k])
        Z, Y = np.concatenate(Z), np.concatenate(Y)
        ok = np.isfinite(Z).all(axis=1) & np.isfinite(Y).all(axis=1)
        return Z[ok], Y[ok]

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
        return np.r_[np.ones(self.n_x_, bool), np.zeros(self.n_u_, bool)]

    # ------------------------------------------------------------------ normalised one-step map
    def _norm_u(self, u):
        return _clip(self.u_scaler_.transform(u), self.clip_u)

    def _clip_x(self, xs):
        return _clip(xs, self.clip_x)

    def _anchor(self, xs, us, prior_values=None):
        """x_bar (Eq. 2, or F(x, u) for a one-step anchor, or x without an anchor);
        ``prior_values`` are P(us) when already known."""
        return xs if self.anchor_ is None else self.anchor_.pull(xs, us, self.effective_beta, prior_values)

    def _update(self, xs, us, prior_values=None):
        xbar = self._anchor(xs, us, prior_values)
        if self.residual_ is not None:
            xbar = xbar + self.residual_.predict(np.concatenate([xbar, us], axis=1))
        return self._clip_x(xbar)

    # ------------------------------------------------------------------ physical-unit maps
    def _step(self, x, u):
        xs = self._clip_x(self.x_scaler_.transform(x))
        return self.x_scaler_.inverse_transform(self._update(xs, self._norm_u(u)))

    def _rollout(self, x0, u):
        us = self._norm_u(u.reshape(-1, self.n_u_)).reshape(u.shape)
        xs0 = self._clip_x(self.x_scaler_.transform(x0))
        n_u = self.n_u_
        pu = None if self.anchor_ is None else self.anchor_.prior_values(us.reshape(-1, n_u))
        if pu is not None:
            # P(u) does not depend on the state: evaluated for the whole input sequence at
            # once and carried beside u through the loop.
            pu = pu.reshape(us.shape[:2] + (-1,))
            xs = rollout_map(lambda x, a: self._update(x, a[:, :n_u], a[:, n_u:]), xs0, np.concatenate([us, pu], axis=2))
        else:
            xs = rollout_map(self._update, xs0, us)
        out = self.x_scaler_.inverse_transform(xs)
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
        xsc, usc = self.x_scaler_, self.u_scaler_
        xs = _clip_casadi((x - ca.DM(xsc.mean_)) / ca.DM(xsc.scale_), self.clip_x)
        us = _clip_casadi((u - ca.DM(usc.mean_)) / ca.DM(usc.scale_), self.clip_u)
        xbar = xs if self.anchor_ is None else self.anchor_.pull_casadi(xs, us, self.effective_beta)
        if self.residual_ is not None:
            xbar = xbar + self.residual_.casadi(ca.vertcat(xbar, us))
        return _clip_casadi(xbar, self.clip_x) * ca.DM(xsc.scale_) + ca.DM(xsc.mean_)

    # ------------------------------------------------------------------ state-space form (CasadiForm)
    @property
    def n_z_(self) -> int:
        """Size of the internal state: the state itself (memoryless)."""
        check_is_fitted(self, "x_scaler_")
        return self.n_x_

    def casadi_step(self, z, u):
        """:meth:`casadi` (the internal state is the state).

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_x x 1)
            State, physical units.
        u : casadi.SX or casadi.MX (n_u x 1)
            Input, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return self.casadi(z, u)

    def casadi_output(self, z):
        """The output of an internal state: the state itself.

        Parameters
        ----------
        z : casadi.SX or casadi.MX (n_x x 1)
            State, physical units.

        Returns
        -------
        casadi expression (n_x x 1)
        """
        return z

    def encode(self, x, past=None) -> np.ndarray:
        """The internal state of measured states: the states themselves (the past is unused).

        Parameters
        ----------
        x : array (m, n_x)
            Measured states, physical units.
        past : tuple or None
            Unused (memoryless).

        Returns
        -------
        array (m, n_x)
        """
        check_is_fitted(self, "x_scaler_")
        return np.array(x, dtype=float, ndmin=2)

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
            shapes = Residual.array_shapes_of(residual["params"], n_x + n_u, n_x)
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
        for name in ("x_scaler", "u_scaler"):
            try:
                setattr(self, f"{name}_", ZScore(self.eps).set_arrays(arrays[f"{name}/mean"], arrays[f"{name}/std"]))
            except ValueError as exc:
                raise ValueError(f"array '{name}/std': {exc}") from None
        self.state_std_ = self.x_scaler_.std_  # both are the deviations of the training states
        for part, component in (("anchor", self.anchor), ("residual", self.residual)):
            own = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(part + "/")}
            if component is not None:
                if part == "anchor":
                    component.set_coordinates(self.x_scaler_, self.u_scaler_)
                try:
                    component.set_arrays_for(own, n_x, n_u) if part == "anchor" else \
                        component.set_arrays(own, n_x + n_u, n_x)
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

#: The five predictors of the paper's Table I.
TABLE1_PREDICTORS = ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid")


def make_predictor(name: str, **params) -> AnchoredPredictor:
    """A preset of :data:`PRESETS` with its default components, then ``set_params(**params)``.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS`.
    **params
        Parameters of the predictor (``beta``, ``clip_x``, ...) and of its components by
        nested name (``anchor__alpha``, ``residual__lift``, ``anchor__function``, ...).

    Returns
    -------
    AnchoredPredictor
        Unfitted.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown predictor {name!r}; choose one of {list(PRESETS)}")
    anchor_cls, has_residual = PRESETS[name]
    predictor = AnchoredPredictor(anchor=None if anchor_cls is None else anchor_cls(),
                                  residual=Residual() if has_residual else None)
    valid = sorted(predictor.get_params(deep=True))
    unknown = sorted(set(params) - set(valid))
    if unknown:
        raise ValueError(f"predictor {name!r} has no parameter(s) {unknown}; its parameters are {valid}")
    return predictor.set_params(**params)


def preset_name(predictor) -> str | None:
    """The :data:`PRESETS` name whose structure ``predictor`` has (None for other estimators).

    Parameters
    ----------
    predictor : object
        Any estimator.

    Returns
    -------
    str or None
    """
    if not isinstance(predictor, AnchoredPredictor):
        return None
    structure = (None if predictor.anchor is None else type(predictor.anchor), predictor.residual is not None)
    return next((name for name, preset in PRESETS.items() if preset == structure), None)
