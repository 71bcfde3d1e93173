"""Snapshot pairs for operator regression, pooled from one or several trajectory sets.

A *pair* is ``(x_k, u_k, x_{k+1})``. Trajectory sets of different lengths (e.g. Bruder et al.'s
300 + 100 + 100 ... sample schedule) are passed as a sequence of :class:`~anchortools.Trajectories`;
pairs are stacked in order (set by set, trajectory by trajectory, time ascending), so a
"time-ordered" split takes its validation part from the end of that order.
"""

from __future__ import annotations

import numpy as np

__all__ = ["snapshot_pairs", "time_ordered_split"]


def snapshot_pairs(sets) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Stack all one-step transitions of trajectory sets already checked by
    :func:`anchortools.core.estimator.check_fit_data` (equal ``n_x``, ``n_u`` and ``dt``).

    Parameters
    ----------
    sets : list of Trajectories

    Returns
    -------
    x0 : array (N, n_x)
    u0 : array (N, n_u)
    x1 : array (N, n_x)
    dt : float
        The common sample period (s).
    """
    parts = [t.transitions() for t in sets]
    x0, u0, x1 = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return x0, u0, x1, float(sets[0].dt)


def time_ordered_split(n: int, validation_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the first ``1 - validation_fraction`` and the last ``validation_fraction`` of
    ``n`` pairs (each part non-empty).

    Parameters
    ----------
    n : int
        Number of pairs (>= 2).
    validation_fraction : float
        Share of the pairs for the validation part, in (0, 1).

    Returns
    -------
    fit, validation : int arrays
        Indices of the two parts.
    """
    n_val = int(round(validation_fraction * n))
    n_val = min(max(n_val, 1), n - 1)
    if n < 2:
        raise ValueError(f"need at least 2 snapshot pairs to split off a validation part, got {n}")
    return np.arange(n - n_val), np.arange(n - n_val, n)
