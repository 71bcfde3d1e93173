"""Snapshot pairs for operator regression, pooled from one or several trajectory sets.

A *pair* is ``(x_k, u_k, x_{k+1})``. Trajectory sets of different lengths (e.g. Bruder et al.'s
300 + 100 + 100 ... sample schedule) are passed as a sequence of :class:`~anchortools.Trajectories`;
pairs are stacked in order (set by set, trajectory by trajectory, time ascending), so a
"time-ordered" split takes its validation part from the end of that order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..samples import Trajectories

__all__ = ["snapshot_pairs", "time_ordered_split"]


def snapshot_pairs(trajectories, owner: str = "fit") -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Stack all one-step transitions.

    Parameters
    ----------
    trajectories : Trajectories or sequence of Trajectories
        All with the same ``n_x``, ``n_u`` and ``dt``.
    owner : str
        Name used in error messages.

    Returns
    -------
    x0 : array (N, n_x)
    u0 : array (N, n_u)
    x1 : array (N, n_x)
    dt : float
        The common sample period (s).
    """
    if isinstance(trajectories, Trajectories):
        sets = [trajectories]
    elif isinstance(trajectories, Sequence) and trajectories and all(isinstance(t, Trajectories) for t in trajectories):
        sets = list(trajectories)
    else:
        raise TypeError(f"{owner}: trajectories must be an anchortools.Trajectories or a non-empty sequence of them, "
                        f"got {type(trajectories).__name__}")
    first = sets[0]
    for t in sets[1:]:
        if (t.n_x, t.n_u) != (first.n_x, first.n_u) or not np.isclose(t.dt, first.dt, rtol=1e-12, atol=0):
            raise ValueError(f"{owner}: trajectory sets disagree on (n_x, n_u, dt): "
                             f"{(first.n_x, first.n_u, first.dt)} vs {(t.n_x, t.n_u, t.dt)}")
    parts = [t.transitions() for t in sets]
    x0, u0, x1 = (np.concatenate([p[i] for p in parts]) for i in range(3))
    return x0, u0, x1, float(first.dt)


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
