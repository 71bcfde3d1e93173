"""The steady-state tracking floor: the smallest output error any admissible constant input reaches.

A controller is offset-free only where the target is reachable. Under a disturbance the plant's
set of steady outputs moves, and with fewer effective inputs than outputs (the arm's three
tendons act as two bending directions and an almost rigid common mode) a target can fall off
it: then no controller, however it is tuned, settles closer than

    floor = min_{u_min <= u <= u_max}  || y_eq(u) - r ||,

with ``y_eq(u)`` the plant's own static equilibrium. :func:`static_floor` computes it by
bounded nonlinear least squares (:func:`scipy.optimize.least_squares`, trust-region reflective,
finite differences) from several starts, on the plant's equilibrium solver, so the figure is a
property of the plant and the disturbance, not of any model. It is a local method: the figure is
the best of the starts (an upper bound of the true floor), and the starts are reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

__all__ = ["StaticFloor", "box_starts", "static_floor"]


@dataclass(frozen=True)
class StaticFloor:
    """The result of :func:`static_floor`.

    Parameters
    ----------
    error : float
        Smallest ``||y_eq(u) - r||`` found (output units, e.g. m).
    u : array (n_u,)
        The input that reaches it.
    residual : array (n_y,)
        ``y_eq(u) - r`` there.
    per_start : list of float
        The error each start converged to, in the order of the starts.
    evaluations : int
        Equilibria solved in all.
    """

    error: float
    u: np.ndarray
    residual: np.ndarray
    per_start: list
    evaluations: int

    def to_dict(self) -> dict:
        """JSON-ready figures (m for the error and the residual, the input in the plant's units)."""
        return {"error": self.error, "u": self.u.tolist(), "residual": self.residual.tolist(),
                "per_start": list(self.per_start), "evaluations": self.evaluations}


def box_starts(u_min, u_max, fraction: float = 0.8, extra=()) -> np.ndarray:
    """Starts for :func:`static_floor`: the given ones, the box centre and its 2^n_u corners
    pulled in to ``fraction`` of the half-width.

    Parameters
    ----------
    u_min, u_max : arrays (n_u,)
    fraction : float in (0, 1], default=0.8
    extra : sequence of arrays (n_u,)
        Placed first (e.g. the nominal plant's static inverse of the target).

    Returns
    -------
    array (n_starts, n_u)
    """
    lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * float(fraction)
    signs = np.array(np.meshgrid(*[(-1.0, 1.0)] * lo.size, indexing="ij")).reshape(lo.size, -1).T
    return np.vstack([*(np.asarray(e, dtype=float)[None] for e in extra), mid[None], mid + signs * half])


def static_floor(equilibrium_output, target, u_min, u_max, starts, *, tol: float = 1e-10,
                 max_evaluations: int = 200) -> StaticFloor:
    """The smallest steady-state output error over the input box (module docstring).

    Parameters
    ----------
    equilibrium_output : callable (u (n_u,)) -> y (n_y,)
        The plant's steady output under the constant input u (with the disturbance acting),
        e.g. the tip position of the rod's static equilibrium.
    target : array (n_y,)
        The output to reach, same units as ``y``.
    u_min, u_max : arrays (n_u,)
        The admissible inputs.
    starts : array (n_starts, n_u)
        Initial inputs (clipped into the box), e.g. :func:`box_starts`.
    tol : float, default=1e-10
        ``xtol`` and ``ftol`` of the least-squares solver.
    max_evaluations : int, default=200
        Equilibria per start at most.

    Returns
    -------
    StaticFloor
    """
    target = np.asarray(target, dtype=float)
    lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
    count = [0]

    def residual(u):
        count[0] += 1
        return np.asarray(equilibrium_output(u), dtype=float) - target

    scale = float(np.max(hi - lo))
    best, per_start = None, []
    for u0 in np.atleast_2d(np.asarray(starts, dtype=float)):
        # the start strictly inside the box: the trust-region reflective method needs it
        u0 = np.clip(u0, lo + 1e-9 * scale, hi - 1e-9 * scale)
        sol = least_squares(residual, u0, bounds=(lo, hi), diff_step=1e-4, xtol=tol, ftol=tol, gtol=tol,
                            max_nfev=max_evaluations)
        err = float(np.linalg.norm(sol.fun))
        per_start.append(err)
        if best is None or err < best[0]:
            best = (err, sol.x.copy(), sol.fun.copy())
    return StaticFloor(error=best[0], u=best[1], residual=best[2], per_start=per_start, evaluations=count[0])
