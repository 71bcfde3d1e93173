"""Hyper-parameter selection by one-step validation RMSE over a small grid (Sec. III-B).

Only the validation trajectories (a split of the *training* trajectories) are scored; the
test set never enters selection.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .samples import Equilibria, Trajectories
from .predictors import make_predictor
from .reports import json_safe

__all__ = ["one_step_rmse", "SelectionResult", "select_hyperparameters"]


def one_step_rmse(predictor, trajectories: Trajectories) -> float:
    """RMSE of one-step predictions of all transitions of ``trajectories``, in the predictor's
    normalised state coordinates (so every state dimension weighs alike).

    Parameters
    ----------
    predictor : AnchoredPredictor
        A fitted predictor (needs ``x_scaler_`` and ``step``).
    trajectories : Trajectories
        Validation trajectories, physical units.

    Returns
    -------
    float
        Dimensionless RMSE over all transitions and state entries.
    """
    x0, u0, x1 = trajectories.transitions()
    err = predictor.x_scaler_.transform(predictor.step(x0, u0)) - predictor.x_scaler_.transform(x1)
    return float(np.sqrt(np.mean(err**2)))


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of :func:`select_hyperparameters`.

    Parameters
    ----------
    best_params : dict
        The grid point with the lowest validation score (merged with the fixed parameters).
    best_score : float
        Its one-step validation RMSE (normalised coordinates).
    table : list of (dict, float)
        Every grid point and its score, in grid order.
    """

    best_params: dict
    best_score: float
    table: list

    def to_dict(self) -> dict:
        """JSON-ready (lifts as specs, other objects such as a CasADi prior by their repr)."""
        return json_safe({
            "best_params": self.best_params,
            "best_score": self.best_score,
            "table": [{"params": p, "one_step_rmse": s} for p, s in self.table],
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
) -> SelectionResult:
    """Fit ``make_predictor(name, **fixed, **point, **extra)`` on ``train`` for every point of
    the grid (the Cartesian product of ``grid``'s value lists) and keep the lowest one-step RMSE
    on ``validation``. A grid point whose fit fails numerically scores +inf.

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
    """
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
            score = one_step_rmse(predictor, validation)
        except (np.linalg.LinAlgError, FloatingPointError):
            score = float("inf")
        table.append((params, score if np.isfinite(score) else float("inf")))
    best_params, best_score = min(table, key=lambda row: row[1])
    return SelectionResult(best_params=best_params, best_score=best_score, table=table)
