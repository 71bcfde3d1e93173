"""The settling criterion of ``anchortools learn``'s D2 and its Latin-hypercube inputs
(the numerics of :mod:`anchortools.fmu.learn`, free of any FMU).

A constant-input run has settled when every output's rate ``|y_j(t_{k+1}) - y_j(t_k)| / dt``
stays at or below ``rate_tol * s_j`` for ``window`` seconds in a row, where ``s_j =
max(max_{i <= k+1} |y_j(t_i)|, abs_floor)`` is the output's largest magnitude so far (1/s). The
settling time is the start of that quiet window, the equilibrium is the output at its end; a
run still moving at ``t_max`` is not settled. For a first-order lag ``tau y' = u - y`` from rest
the criterion is met at ``t_s = tau ln(1 + 1 / (rate_tol tau))`` (to one sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SettlingCriterion", "latin_hypercube", "settle"]


@dataclass(frozen=True)
class SettlingCriterion:
    """When a constant-input run has settled (see the module docstring).

    Parameters
    ----------
    rate_tol : float, default=1e-3
        Largest relative output rate (1/s) counted as settled.
    window : float, default=1.0
        Length (s) of the quiet window the rate must stay below ``rate_tol`` (at least one sample).
    t_max : float, default=100.0
        Time limit (s) of a run; a run still moving then is not settled.
    abs_floor : float, default=1e-9
        Smallest output scale ``s_j`` (outputs that stay at 0).
    """

    rate_tol: float = 1e-3
    window: float = 1.0
    t_max: float = 100.0
    abs_floor: float = 1e-9

    def __post_init__(self):
        for name in ("rate_tol", "window", "t_max", "abs_floor"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"SettlingCriterion.{name} must be a finite number > 0, got {getattr(self, name)!r}")
        if self.window >= self.t_max:
            raise ValueError(f"SettlingCriterion: window {self.window!r} s must be shorter than t_max {self.t_max!r} s")


def latin_hypercube(rng: np.random.Generator, n: int, lo, hi) -> np.ndarray:
    """``n`` points of a Latin hypercube over the box ``[lo, hi]``: each input's range is cut
    into ``n`` equal strata, each stratum holds one point (uniform within it), and the strata
    are paired across inputs by independent random permutations.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
    lo, hi : array (n_u,)

    Returns
    -------
    array (n, n_u)
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    strata = np.stack([rng.permutation(n) for _ in range(lo.size)], axis=1)
    s = (strata + rng.uniform(size=(n, lo.size))) / n
    return lo + s * (hi - lo)


def settle(step, y0, dt: float, criterion: SettlingCriterion):
    """Step a constant-input run until its outputs settle (module docstring).

    Parameters
    ----------
    step : callable () -> array (n_y,)
        Advances the run by one sample and returns the outputs.
    y0 : array (n_y,)
        Outputs at t = 0.
    dt : float
        Sample period (s).
    criterion : SettlingCriterion

    Returns
    -------
    (y, settled, t_settle, t_end)
        The outputs at the end of the run, whether they settled, the settling time (s; NaN if
        not settled) and the time the run ended (s).
    """
    y = np.asarray(y0, dtype=float).reshape(-1)
    scale = np.maximum(np.abs(y), criterion.abs_floor)
    need = max(1, int(np.ceil(criterion.window / dt - 1e-9)))
    n_max = int(np.floor(criterion.t_max / dt + 1e-9))
    quiet = 0
    for k in range(n_max):
        y_next = np.asarray(step(), dtype=float).reshape(-1)
        if not np.isfinite(y_next).all():
            return y_next, False, float("nan"), (k + 1) * dt
        scale = np.maximum(scale, np.abs(y_next))
        rate = np.abs(y_next - y) / dt
        quiet = quiet + 1 if np.all(rate <= criterion.rate_tol * scale) else 0
        y = y_next
        if quiet >= need:
            return y, True, (k + 1 - quiet) * dt, (k + 1) * dt
    return y, False, float("nan"), n_max * dt
