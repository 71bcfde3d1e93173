"""Hyper-parameter selection over a small grid, scored on validation trajectories (Sec. III-B).

Two criteria:

* ``"one_step"`` (the paper's): RMSE of one-step predictions from the measured states;
* ``"rollout"``: RMSE of open-loop rollouts over each validation trajectory's whole horizon,
  from its first state, which is what the predictors are judged on. A rollout that leaves the
  finite numbers scores +inf.

Only the validation trajectories (a split of the *training* trajectories) are scored; the
test set never enters selection.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from anchortools.models.predictors import make_predictor
from anchortools.core.files import json_safe
from anchortools.core.rollouts import rollout_trajectories
from anchortools.core.samples import Equilibria, Trajectories

__all__ = ["CRITERIA", "SelectionResult", "one_step_rmse", "rollout_rmse", "select_hyperparameters"]


def one_step_rmse(predictor, trajectories: Trajectories) -> float:
    """RMSE of one-step predictions of all transitions of ``trajectories``, in the predictor's
    normalised state coordinates (so every state dimension weighs alike).

    Parameters
    ----------
    predictor : AnchoredPredictor
        A fitted predictor (needs ``x_scaler_`` and ``one_step_predictions``: a model with
        memory predicts from the measured past).
    trajectories : Trajectories
        Validation trajectories, physical units.

    Returns
    -------
    float
        Dimensionless RMSE over all transitions and state entries.
    """
    pred = predictor.one_step_predictions(trajectories)
    err = predictor.x_scaler_.transform(pred) - predictor.x_scaler_.transform(trajectories.x[:, 1:])
    return float(np.sqrt(np.mean(err**2)))


def rollout_rmse(predictor, trajectories: Trajectories) -> float:
    """RMSE of open-loop rollouts over the whole horizon of ``trajectories`` (from each
    trajectory's first state under its recorded inputs), in the predictor's normalised state
    coordinates; +inf if any rollout stops being finite.

    Parameters
    ----------
    predictor : AnchoredPredictor
        A fitted predictor (needs ``x_scaler_`` and ``rollout``).
    trajectories : Trajectories
        Validation trajectories, physical units, ``x`` (n, T, n_x).

    Returns
    -------
    float
        Dimensionless RMSE over all trajectories, samples and state entries.
    """
    pred = rollout_trajectories(predictor, trajectories)
    if not np.isfinite(pred).all():
        return float("inf")
    err = predictor.x_scaler_.transform(pred) - predictor.x_scaler_.transform(trajectories.x)
    with np.errstate(over="ignore"):  # a finite but runaway rollout scores inf
        return float(np.sqrt(np.mean(err**2)))


#: Selection criteria by name: validation score of a fitted predictor (lower is better).
CRITERIA = {"one_step": one_step_rmse, "rollout": rollout_rmse}


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of :func:`select_hyperparameters`.

    Parameters
    ----------
    best_params : dict
        The grid point with the lowest validation score (merged with the fixed parameters).
    best_score : float
        Its validation score (normalised coordinates).
    table : list of (dict, float)
        Every grid point and its score, in grid order.
    criterion : str
        The score: a key of :data:`CRITERIA`.
    """

    best_params: dict
    best_score: float
    table: list
    criterion: str = "one_step"

    def to_dict(self) -> dict:
        """JSON-ready (lifts as specs, other objects such as a CasADi prior by their repr)."""
        return json_safe({
            "best_params": self.best_params,
            "best_score": self.best_score,
            "criterion": self.criterion,
            "table": [{"params": p, f"{self.criterion}_rmse": s} for p, s in self.table],
        })


def select_hyperparameters(
    name: str,
    grid: dict,
    *,
    equilibria: Equilibria | None,
    train: Trajectories,
    validation: Trajectories,
    fixed: dict | None = None,
    extra: dict | None = None,
    criterion: str = "one_step",
) -> SelectionResult:
    """Fit ``make_predictor(name, **fixed, **point, **extra)`` on ``train`` for every point of
    the grid (the Cartesian product of ``grid``'s value lists) and keep the lowest validation
    score under ``criterion``. A grid point whose fit fails numerically scores +inf; ties go to
    the earlier grid point.

    Parameters
    ----------
    name : str
        A preset of :func:`~anchortools.make_predictor`.
    grid : dict
        Parameter name -> candidate values.
    equilibria : Equilibria or None
        D2, for presets with an equilibrium anchor.
    train, validation : Trajectories
        Fit and validation trajectories (both splits of the training data).
    fixed : dict, optional
        Parameters held fixed; reported with the grid point.
    extra : dict, optional
        Settings that are not hyper-parameters (e.g. ``anchor__memory``): passed on, not reported.
    criterion : {"one_step", "rollout"}, default="one_step"
        The validation score (see the module docstring).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"select_hyperparameters: unknown criterion {criterion!r}; choose one of {sorted(CRITERIA)}")
    score_fn = CRITERIA[criterion]
    fixed = dict(fixed or {})
    extra = dict(extra or {})
    if not grid:
        raise ValueError("select_hyperparameters: the grid is empty")
    keys = list(grid)
    table = []
    for values in itertools.product(*(grid[k] for k in keys)):
        params = {**fixed, **dict(zip(keys, values))}
        predictor = make_predictor(name, **params, **extra)
        try:
            predictor.fit(train, equilibria)
            score = score_fn(predictor, validation)
        except (np.linalg.LinAlgError, FloatingPointError):
            score = float("inf")
        table.append((params, score if np.isfinite(score) else float("inf")))
    best_params, best_score = min(table, key=lambda row: row[1])
    return SelectionResult(best_params=best_params, best_score=best_score, table=table, criterion=criterion)
