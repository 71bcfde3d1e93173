"""Online adaptation of an anchored predictor's residual by recursive least squares, in closed loop.

The residual of :class:`~anchortools.models.predictors.AnchoredPredictor` is linear in its
parameters: in normalised coordinates ``x_s+ = x_bar + phi(z) @ coef_ + intercept_`` with
``z = [x_bar; u_s]`` (the regressor, :meth:`AnchoredPredictor._regressor`) and ``phi`` a linear
lift. :class:`ResidualRLS` re-estimates a chosen block of those parameters from each measured
transition ``(x_k, u_k) -> x_{k+1}`` (the equation error of the one-step prediction):

* **which parameters** -- ``features="input"`` (default): the coefficients of the features
  that depend on the input only, and the intercept (the model's ``B`` and ``c``: static gain
  and offset, what a changed modulus or a tip load moves); ``features="all"``: every feature,
  the state's too;
* **recursive least squares** with one information matrix ``R = P^-1`` for all state rows (they
  share the regressor) and regularised exponential forgetting (Kulhavy & Zarrop):
  ``R <- lambda R + (1 - lambda) R_0 + v v'``, the estimate pulled toward the fitted parameters
  with the weight ``(1 - lambda) R_0`` -- the directions a constant target leaves unexcited
  neither wind up the covariance nor drift; and a **bounded step**: an update whose Frobenius norm exceeds ``max_step`` times
  that of the initial parameters is scaled down to it;
* **the certificate kept** -- with the input block only, the state matrix does not change, so
  the spectral radius and the Lyapunov certificate of the fitted model hold after every
  update as they did before; with ``features="all"`` each update is checked on the
  embedded map (:meth:`AnchoredPredictor.embedded_state_matrix`): when its spectral radius
  would exceed ``stability_margin``, the step is scaled back (bisection on its length) to the
  largest fraction that keeps it, or rejected.

:class:`AdaptiveController` runs it in a loop around an :class:`~export.controller.MPController`
of an affine model (the condensed QP): before each solve it updates the residual from the last
transition and gives the controller the new ``(B, c)`` (or rebuilds its affine maps when the state
block moved). The predictor object is changed in place (its ``residual_`` arrays); pass a copy to
keep the fitted one.
"""

from __future__ import annotations

import copy

import numpy as np

__all__ = ["AdaptiveController", "ResidualRLS"]


class ResidualRLS:
    """Recursive least squares on a block of an anchored predictor's residual (module docstring).

    Parameters
    ----------
    model : AnchoredPredictor
        Fitted, memoryless (``history=0``), with a residual whose lift is linear and no
        residual clip.
    forgetting : float in (0, 1], default=0.98
        Forgetting factor lambda (0.98: a memory of about 50 samples, 1.5 s at 30 ms).
    features : {"input", "all"}, default="input"
    initial_covariance : float, default=0.01
        ``P_0 = initial_covariance * I`` (normalised coordinates: the prior parameters count as
        ``1 / initial_covariance`` unit-size regressor rows, 100 by default).
    max_step : float, default=0.01
        Largest update per sample, relative to the Frobenius norm of the initial parameters.
    stability_margin : float or None, default=None
        Spectral radius bound of ``features="all"`` (default: the model's ``stability_margin``).

    Attributes
    ----------
    updates : int
        Transitions processed.
    rejected : int
        Updates the certificate rejected outright.
    scaled : int
        Updates scaled back (by the bound or the certificate).
    radius : float or None
        Spectral radius of the embedded map after the last update (``features="all"``).
    last_error : array (n_x,) or None
        The one-step prediction error of the last transition before its update, normalised
        units (``x_next`` minus the model's prediction, over the state's training scale).
    """

    def __init__(self, model, forgetting: float = 0.98, features: str = "input", initial_covariance: float = 0.01,
                 max_step: float = 0.01, stability_margin: float | None = None):
        res = getattr(model, "residual_", None)
        if res is None or getattr(res.lift_, "linear_map_", None) is None or res.clip is not None:
            raise ValueError("ResidualRLS needs a fitted anchored predictor whose residual has a linear lift and no clip")
        if int(getattr(model, "history", 0)) != 0 or model.clip_x is not None or model.clip_u is not None:
            raise ValueError("ResidualRLS adapts memoryless predictors without clips (history=0, clip_x=clip_u=None)")
        if not 0 < float(forgetting) <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if features not in ("input", "all"):
            raise ValueError(f"features must be 'input' or 'all', got {features!r}")
        self.model, self.res = model, res
        self.forgetting, self.features, self.max_step = float(forgetting), features, float(max_step)
        n_x, n_u = model.n_x_, model.n_u_
        Lmap = np.asarray(res.lift_.linear_map_, dtype=float)  # (d_z, n_features)
        used = np.abs(Lmap) > 0
        input_only = ~used[:n_x].any(axis=0) & used[n_x:n_x + n_u].any(axis=0)
        self.columns = np.flatnonzero(input_only if features == "input" else np.ones(Lmap.shape[1], bool))
        self.margin = float(model.stability_margin if stability_margin is None else stability_margin)
        k = self.columns.size + 1
        self.R0 = np.eye(k) / float(initial_covariance)  # the prior's information, P_0^-1
        self.R = self.R0.copy()
        self.theta = self.theta0 = self._theta()
        self._theta_norm = max(float(np.linalg.norm(self.theta)), 1e-12)
        self.updates = self.rejected = self.scaled = 0
        self.radius = self.last_error = None

    def _theta(self):
        return np.vstack([self.res.coef_[self.columns], self.res.intercept_[None]])

    def _write(self, theta):
        coef = self.res.coef_.copy()
        coef[self.columns] = theta[:-1]
        self.res.coef_, self.res.intercept_ = coef, theta[-1].copy()

    def _spectral_radius(self):
        return float(np.abs(np.linalg.eigvals(self.model.embedded_state_matrix())).max())

    def update(self, x, u, x_next) -> bool:
        """One transition ``(x, u) -> x_next`` (physical units, (n_x,), (n_u,), (n_x,)).

        Parameters
        ----------
        x : array (n_x,)
        u : array (n_u,)
        x_next : array (n_x,)

        Returns
        -------
        bool
            Whether the parameters changed.
        """
        m = self.model
        xs = m.x_scaler_.transform(np.asarray(x, float)[None])
        us = m._norm_u(np.asarray(u, float)[None])
        xbar = m._anchor(xs, us)
        phi = self.res.lift_.transform(m._regressor(xbar, us, xs))[0]
        y = m.x_scaler_.transform(np.asarray(x_next, float)[None])[0] - xbar[0]
        rest = phi @ self.res.coef_ - phi[self.columns] @ self.res.coef_[self.columns]
        v = np.r_[phi[self.columns], 1.0]
        err = y - rest - v @ self.theta
        self.last_error = err
        self.updates += 1
        if not np.all(np.isfinite(err)):
            return False
        lam = self.forgetting
        # regularised exponential forgetting (Kulhavy): the information forgets toward the prior's,
        # R <- lam R + (1 - lam) R_0 + v v', and the estimate toward the fitted parameters in the
        # directions the data do not excite -- bounded covariance, no wind-up
        self.R = lam * self.R + (1.0 - lam) * self.R0 + np.outer(v, v)
        step = np.linalg.solve(self.R, np.outer(v, err) + (1.0 - lam) * self.R0 @ (self.theta0 - self.theta))
        norm = float(np.linalg.norm(step))
        bound = self.max_step * self._theta_norm
        if norm > bound:
            step *= bound / norm
            self.scaled += 1
        old = self.theta
        if self.features == "input":
            self.theta = old + step
            self._write(self.theta)
            return True
        # the certificate: scale the step back until the embedded map's spectral radius holds
        self._write(old + step)
        if self._spectral_radius() <= self.margin:
            self.theta = old + step
            self.radius = self._spectral_radius()
            return True
        lo, hi = 0.0, 1.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            self._write(old + mid * step)
            lo, hi = (mid, hi) if self._spectral_radius() <= self.margin else (lo, mid)
        if lo == 0.0:
            self._write(old)
            self.rejected += 1
            self.radius = self._spectral_radius()
            return False
        self.theta = old + lo * step
        self._write(self.theta)
        self.scaled += 1
        self.radius = self._spectral_radius()
        return True


class AdaptiveController:
    """An :class:`~export.controller.MPController` whose model's residual adapts online by RLS.

    Parameters
    ----------
    controller : MPController
        On an affine model (method ``"qp"``): an anchored predictor as :class:`ResidualRLS`
        accepts. It is given the updated ``(B, c)`` (:meth:`MPController.set_input_map`), or
        rebuilt affine maps (:meth:`MPController.refresh_model`) when the state block adapts.
    rls : ResidualRLS, optional
        Default ``ResidualRLS(controller.model)``.
    update_every : int, default=1
        Samples between the controller's model refreshes (the RLS sees every transition).

    Attributes
    ----------
    prediction_errors : list of float
        Per sample, the RMS one-step prediction error of the measured state by the model
        before its update (normalised units).
    """

    def __init__(self, controller, rls: ResidualRLS | None = None, update_every: int = 1):
        if controller.method != "qp":
            raise ValueError(f"AdaptiveController needs a controller on an affine model (method 'qp'), got {controller.method!r}")
        self.controller = controller
        self.rls = rls if rls is not None else ResidualRLS(controller.model)
        self.update_every = int(update_every)
        self._last = None
        self._pending = 0
        self.prediction_errors = []

    @property
    def horizon(self) -> int:
        """The controller's horizon N."""
        return self.controller.horizon

    @property
    def method(self) -> str:
        """The controller's method."""
        return self.controller.method

    def solve(self, x, reference, **kwargs):
        """Update the residual from the last transition, refresh the controller, then solve.

        Parameters
        ----------
        x : array (n_x,)
            Measured state.
        reference : array (N, n_y) or (n_y,)
        **kwargs
            Passed to :meth:`MPController.solve` (``u_ref``, ``u_prev``).

        Returns
        -------
        MPCResult
        """
        x = np.asarray(x, dtype=float)
        ctl = self.controller
        if self._last is not None:
            x_prev, u_prev = self._last
            self._pending += int(self.rls.update(x_prev, u_prev, x))
            self.prediction_errors.append(float(np.sqrt(np.mean(self.rls.last_error ** 2))))
            m = ctl.model
            if self._pending and len(self.prediction_errors) % self.update_every == 0:
                if self.rls.features == "input":
                    ctl.set_input_map(*_input_map(m, ctl.n_z, ctl.u_min, ctl.u_max))
                else:
                    ctl.refresh_model()
                self._pending = 0
        result = ctl.solve(x, reference, **kwargs)
        self._last = (x, np.asarray(result.u, dtype=float).copy())
        return result


def _input_map(model, n_z, u_min, u_max):
    """(B, c) of an affine model from its step (exact for affine maps: differences of unit inputs)."""
    span = np.asarray(u_max, float) - np.asarray(u_min, float)
    n_u = span.size
    U = np.vstack([np.zeros(n_u), np.diag(span)])
    X = model.step(np.zeros((n_u + 1, n_z)), U)
    return ((X[1:] - X[0]) / span[:, None]).T, X[0].copy()


def adaptive_copy(model):
    """A deep copy of a predictor for :class:`AdaptiveController` (which changes it in place).

    Parameters
    ----------
    model : AnchoredPredictor

    Returns
    -------
    AnchoredPredictor
    """
    return copy.deepcopy(model)
