"""The one contract every predictor and baseline follows (scikit-learn's estimator conventions).

========================================  ===================================================
``Predictor(**hyper_parameters)``         parameters only, checked in ``fit`` against
                                          ``_parameter_constraints``
``fit(trajectories, equilibria=None)``    returns ``self``; records ``n_x_``, ``n_u_``,
                                          ``dt_`` (s), ``layout_`` and ``state_std_``;
                                          extra fit data keyword-only (``validation=``)
``step(x, u)``                            ``(n, n_x), (n, n_u) -> (n, n_x)`` (or 1-D)
``rollout(x0, u)``                        ``(n, n_x), (n, T, n_u) -> (n, T + 1, n_x)``
``score(trajectories)``                   the paper's metrics of the open-loop rollouts
========================================  ===================================================

Everything is in physical units; normalised-space helpers are private. Rollouts are vectorised
over trajectories and never raise on divergence: a trajectory is NaN from its first non-finite
step on. Before ``fit``, ``step``/``rollout``/``score`` raise ``NotFittedError``. ``fit``, ``step``
and ``rollout`` run with one BLAS thread (:mod:`anchortools.core.threads`), so their results
are bit-identical whatever the thread settings or the machine's load.
"""

from __future__ import annotations

import inspect

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.utils.validation import check_is_fitted

from anchortools.core.threads import single_threaded
from anchortools.core._validation import check_array, validate_params
from anchortools.core.metrics import score_rollouts
from anchortools.core.normalization import ZScore
from anchortools.core.rollouts import rollout_map
from anchortools.core.samples import Equilibria, Trajectories

__all__ = ["Predictor", "check_fit_data"]


def check_fit_data(owner: str, trajectories, equilibria, *, needs_equilibria: bool) -> list[Trajectories]:
    """The training trajectory sets as a list (one or several sets of equal n_x, n_u and dt),
    with the equilibria checked against them; ValueError naming the problem otherwise.

    Parameters
    ----------
    owner : str
        Estimator name used in error messages (``"<owner>.fit: ..."``).
    trajectories : Trajectories or sequence of Trajectories
        Training trajectories (D1); several sets must share n_x, n_u and dt.
    equilibria : Equilibria or None
        Training equilibria (D2), checked for matching n_x and n_u when given.
    needs_equilibria : bool
        Whether ``equilibria`` is required (estimators with an equilibrium anchor).

    Returns
    -------
    list of Trajectories
    """
    if isinstance(trajectories, Equilibria) or isinstance(equilibria, Trajectories):
        raise ValueError(f"{owner}.fit takes (trajectories, equilibria=None): the arguments are swapped")
    sets = [trajectories] if isinstance(trajectories, Trajectories) else trajectories
    if not isinstance(sets, (list, tuple)) or not sets or not all(isinstance(s, Trajectories) for s in sets):
        raise ValueError(f"{owner}.fit needs trajectories=Trajectories(...), got {type(trajectories).__name__}")
    first = sets[0]
    for s in sets[1:]:
        if (s.n_x, s.n_u) != (first.n_x, first.n_u) or not np.isclose(s.dt, first.dt, rtol=1e-12):
            raise ValueError(
                f"{owner}.fit: trajectory sets differ in (n_x, n_u, dt): {(first.n_x, first.n_u, first.dt)} "
                f"vs {(s.n_x, s.n_u, s.dt)}"
            )
    if needs_equilibria and not isinstance(equilibria, Equilibria):
        raise ValueError(f"{owner}.fit needs equilibria=Equilibria(...) for its equilibrium anchor, got {equilibria!r}")
    if isinstance(equilibria, Equilibria) and (equilibria.n_x, equilibria.n_u) != (first.n_x, first.n_u):
        raise ValueError(
            f"{owner}.fit: equilibria have (n_x, n_u) = {(equilibria.n_x, equilibria.n_u)} but trajectories "
            f"have {(first.n_x, first.n_u)}"
        )
    return list(sets)


class Predictor(BaseEstimator):
    """Base class of every predictor and baseline.

    Subclasses declare their hyper-parameters in ``__init__`` and their checks in
    ``_parameter_constraints``, and implement

    ``_fit(sets, equilibria, *, ...)``
        Fit on the checked training sets (a list of :class:`Trajectories`) and the equilibria
        (or None); ``n_x_``, ``n_u_``, ``dt_``, ``layout_`` and ``state_std_`` are already set.
        The attribute named by ``_fitted_attr`` must be set last. Extra fit data (e.g. a
        separate validation set) are keyword-only parameters of ``_fit``; ``fit`` passes them
        through and rejects any keyword ``_fit`` does not declare.
    ``_step(x, u)``
        The unchecked one-step map in physical units, (m, n_x), (m, n_u) -> (m, n_x); it may
        return inf or NaN.

    and may override ``_rollout(x0, u)`` with a faster equivalent of iterating ``_step``.
    """

    _parameter_constraints: dict = {}
    _fitted_attr = "n_x_"

    @property
    def requires_equilibria(self) -> bool:
        """Whether ``fit`` needs static equilibria (D2)."""
        return False

    @property
    def has_memory(self) -> bool:
        """Whether predictions depend on samples before the newest measurement (a delay
        embedding, ``history`` > 0, or a latent state); such a model's ``rollout`` takes ``past=``."""
        return bool(getattr(self, "history", 0))

    # ------------------------------------------------------------------ fitting
    def _validate_params(self) -> None:
        validate_params(type(self).__name__, self.get_params(deep=False), self._parameter_constraints)

    @single_threaded
    def fit(self, trajectories, equilibria: Equilibria | None = None, **fit_params):
        """Fit on dynamic trajectories (D1) and, for an equilibrium anchor, static equilibria (D2).

        Parameters
        ----------
        trajectories : Trajectories or list of Trajectories
            Training trajectories (several sets must share n_x, n_u and dt).
        equilibria : Equilibria, optional
            Required when :attr:`requires_equilibria` is True, otherwise ignored.
        **fit_params
            Keyword-only data a subclass's ``_fit`` declares (e.g. ``validation``); any other
            keyword is a TypeError.

        Returns
        -------
        self
        """
        owner = type(self).__name__
        accepted = inspect.signature(self._fit).parameters
        for name in fit_params:
            if name not in accepted or accepted[name].kind is not inspect.Parameter.KEYWORD_ONLY:
                raise TypeError(f"{owner}.fit got an unexpected keyword argument {name!r}")
        self._validate_params()
        sets = check_fit_data(owner, trajectories, equilibria, needs_equilibria=self.requires_equilibria)
        self.n_x_, self.n_u_ = sets[0].n_x, sets[0].n_u
        self.dt_ = float(sets[0].dt)
        self.layout_ = sets[0].layout
        self.state_std_ = ZScore().fit(np.concatenate([s.x.reshape(-1, s.n_x) for s in sets])).std_
        self._fit(sets, equilibria, **fit_params)
        return self

    def _fit(self, sets: list[Trajectories], equilibria: Equilibria | None) -> None:  # pragma: no cover
        raise NotImplementedError

    # ------------------------------------------------------------------ prediction
    def _check_xu(self, x, u, what: str):
        check_is_fitted(self, self._fitted_attr)
        owner = f"{type(self).__name__}.{what}"
        x = check_array(f"{owner}: x", x, (self.n_x_,), ndim=(2,) if what == "rollout" else (1, 2))
        u = check_array(f"{owner}: u", u, (self.n_u_,), ndim=(x.ndim + (what == "rollout"),))
        if x.ndim == 2 and u.shape[0] != x.shape[0]:
            raise ValueError(f"{owner}: x has {x.shape[0]} rows but u has {u.shape[0]}")
        return x, u

    def _step(self, x, u) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def _rollout(self, x0, u) -> np.ndarray:
        return rollout_map(self._step, x0, u)

    @single_threaded
    def step(self, x, u) -> np.ndarray:
        """One-step prediction in physical units.

        Parameters
        ----------
        x : array (n, n_x) or (n_x,)
            States.
        u : array (n, n_u) or (n_u,)
            Inputs held over the step.

        Returns
        -------
        array of the shape of ``x``
            Predicted next states (inf or NaN where the map overflows).
        """
        x, u = self._check_xu(x, u, "step")
        if x.ndim == 2 and x.shape[0] == 0:  # no states: nothing to map
            return x.copy()
        with np.errstate(all="ignore"):
            return self._step(np.atleast_2d(x), np.atleast_2d(u)).reshape(x.shape)

    @single_threaded
    def rollout(self, x0, u, past=None) -> np.ndarray:
        """Open-loop rollout in physical units, vectorised over trajectories.

        Parameters
        ----------
        x0 : array (n, n_x)
            Initial states.
        u : array (n, T, n_u)
            Inputs; ``u[:, k]`` is held from step k to k + 1.
        past : tuple (x_past (n, h, n_x), u_past (n, h, n_u)), optional
            For a model with memory (:attr:`has_memory`: ``history`` h > 0, or a latent state):
            the measured past before ``x0``, oldest first; by default the plant is taken at rest
            at ``x0`` (with zero input for a delay embedding).

        Returns
        -------
        array (n, T + 1, n_x)
            ``[:, 0]`` is ``x0``; a trajectory that becomes non-finite is NaN from that step on.
            With T = 0 it is ``x0[:, None]``, with n = 0 empty.
        """
        x0, u = self._check_xu(x0, u, "rollout")
        if x0.shape[0] == 0 or u.shape[1] == 0:  # no trajectory or no step: nothing to predict
            out = np.full((x0.shape[0], u.shape[1] + 1, self.n_x_), np.nan)
            out[:, 0] = x0
            return out
        if past is not None and not self.has_memory:
            raise ValueError(f"{type(self).__name__}.rollout: past= is for models with memory (history > 0 or a "
                             "latent state)")
        with np.errstate(all="ignore"):
            return self._rollout(x0, u) if past is None else self._rollout(x0, u, past=past)

    def one_step_predictions(self, trajectories: Trajectories) -> np.ndarray:
        """Predictions of every ``x[:, k + 1]`` from the measured ``x[:, k]`` (and, for a model
        with memory, its measured past) under ``u[:, k]``.

        Parameters
        ----------
        trajectories : Trajectories
            (n, T, n_x) states and inputs, physical units.

        Returns
        -------
        array (n, T - 1, n_x)
        """
        x0, u0, _ = trajectories.transitions()
        n, T = trajectories.x.shape[:2]
        return self.step(x0, u0).reshape(n, T - 1, self.n_x_)

    def score(self, trajectories: Trajectories) -> dict:
        """The paper's metrics (Table I) of open-loop rollouts from each ``x[:, 0]`` under
        ``u[:, :-1]``, with the state RMSE normalised by the training deviations ``state_std_``.

        Parameters
        ----------
        trajectories : Trajectories
            Test trajectories (n, T, n_x); their ``layout`` decides which position and
            orientation metrics exist.

        Returns
        -------
        dict
            ``state_rmse``, ``state_rmse_raw``, ``completion_rate`` and, where the layout has
            them, ``backbone_rmse_cm``, ``tip_rmse_cm``, ``tip_orientation_rmse_deg``.
        """
        if not isinstance(trajectories, Trajectories):
            raise ValueError(f"{type(self).__name__}.score needs Trajectories, got {type(trajectories).__name__}")
        x_pred = self.rollout(trajectories.x[:, 0], trajectories.u[:, :-1])
        return score_rollouts(trajectories.x, x_pred, trajectories.layout, self.state_std_)
