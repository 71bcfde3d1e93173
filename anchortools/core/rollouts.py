"""Vectorised multi-step rollouts that never raise on divergence.

A rollout iterates a one-step map over all trajectories at once. When a trajectory's state
becomes non-finite it is marked failed from that step on: its remaining entries are NaN and it
is no longer stepped (so one diverging trajectory cannot disturb the others or flood the log
with overflow warnings).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from anchortools.core.samples import Trajectories

__all__ = ["rollout_map", "first_failure", "rollout_trajectories"]


def rollout_map(step: Callable[[np.ndarray, np.ndarray], np.ndarray], x0, u) -> np.ndarray:
    """Iterate ``x_{k+1} = step(x_k, u_k)``.

    Parameters
    ----------
    step : callable
        Maps states (m, n_x) and inputs (m, n_u) to next states (m, n_x), for any m.
    x0 : array (n, n_x)
        Initial states.
    u : array (n, T, n_u)
        Inputs; ``u[:, k]`` drives the step from k to k + 1.

    Returns
    -------
    array (n, T + 1, n_x)
        ``out[:, 0] = x0``; entries from a trajectory's first non-finite step on are NaN.
    """
    n, T = u.shape[0], u.shape[1]
    out = np.full((n, T + 1, x0.shape[1]), np.nan)
    out[:, 0] = x0
    alive = np.isfinite(x0).all(axis=1)
    out[~alive, 0] = np.nan
    x = x0.copy()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(T):
            if alive.all():  # the usual case: no gather, no scatter
                nxt = step(x, u[:, k])
                if np.isfinite(nxt).all():
                    x = nxt
                    out[:, k + 1] = nxt
                    continue
                idx = np.arange(n)
            elif alive.any():
                idx = np.flatnonzero(alive)
                nxt = step(x[idx], u[idx, k])
            else:
                break
            ok = np.isfinite(nxt).all(axis=1)
            x[idx[ok]] = nxt[ok]
            out[idx[ok], k + 1] = nxt[ok]
            alive[idx[~ok]] = False
    return out


def first_failure(x_pred) -> np.ndarray:
    """Index of the first non-finite sample of every trajectory, or T if it has none.

    Parameters
    ----------
    x_pred : array (n, T, n_x)

    Returns
    -------
    int array (n,)
    """
    x_pred = np.asarray(x_pred, dtype=float)
    bad = ~np.isfinite(x_pred).all(axis=2)
    return np.where(bad.any(axis=1), bad.argmax(axis=1), x_pred.shape[1])


def rollout_trajectories(predictor, trajectories: Trajectories) -> np.ndarray:
    """Open-loop predictions aligned with ``trajectories.x``: start from each ``x[:, 0]`` and
    apply ``u[:, :T-1]``; returns (n_traj, T, n_x).

    Parameters
    ----------
    predictor : Predictor
        A fitted predictor with ``rollout(x0, u)``.
    trajectories : Trajectories
        Reference trajectories, ``x`` (n_traj, T, n_x) and ``u`` (n_traj, T, n_u), physical units.

    Returns
    -------
    array (n_traj, T, n_x)
        Predicted states, physical units; index 0 is the given initial state.
    """
    return predictor.rollout(trajectories.x[:, 0], trajectories.u[:, :-1])
