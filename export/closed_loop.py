"""Closed loops of a controller and a plant, tracking references, and the static-inverse baseline.

Shape convention (as everywhere in :mod:`export`): a state is ``x`` (n_x,), an input ``u``
(n_u,), a reference over the horizon ``(N, n_y)``; a closed-loop run of T samples stores
``x`` (T + 1, n_x), ``u`` (T, n_u), ``y`` (T + 1, n_y) and ``y_ref`` (T, n_y).

A *plant* is anything with ``reset(u0) -> x`` and ``step(u) -> x`` (the native
:class:`fmu_models.rod.ContinuumArm`, or an FMU through
:class:`fmu_models.packaging.cosim.FMUSimulator`); a *controller* anything with
``solve(x, reference) -> MPCResult`` (:class:`~export.controller.MPController`, or
:class:`StaticInverseFeedforward`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .controller import MPCResult, MPCStatus

__all__ = ["ClosedLoopResult", "run_closed_loop", "point_reference", "circle_reference", "StaticInverseFeedforward",
           "InputSchedule", "WithInputReference"]


@dataclass(frozen=True)
class ClosedLoopResult:
    """What :func:`run_closed_loop` measured.

    Parameters
    ----------
    t : array (T + 1,)
        Sample times (s).
    x : array (T + 1, n_x)
        Plant states, physical units.
    u : array (T, n_u)
        Applied inputs.
    y : array (T + 1, n_y)
        Tracked outputs of the plant, ``x[:, outputs]``.
    y_ref : array (T, n_y)
        Reference the output should follow at ``t[1:]`` (the target of each sample's input).
    solved : bool array (T,)
        Whether the controller's solver succeeded at each sample.
    solve_time_s : array (T,)
        Wall time of each ``solve`` call (s).
    plans : array (T, N, n_y)
        The outputs each solve predicted over its horizon (the plan, in output space).
    solve_cpu_s : array (T,) or None, default=None
        CPU time of the calling thread in each ``solve`` call (s).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_ref: np.ndarray
    solved: np.ndarray
    solve_time_s: np.ndarray
    plans: np.ndarray
    solve_cpu_s: np.ndarray | None = None

    def tracking_rmse(self, start: int = 0) -> float:
        """RMS of ``||y_{k+1} - y_ref_k||`` over samples ``start..T-1`` (output units).

        Parameters
        ----------
        start : int
            First sample counted (e.g. skip the transient for a steady-state figure).
        """
        err = self.y[1 + start:] - self.y_ref[start:]
        return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))

    def final_error(self) -> float:
        """``||y_T - y_ref_{T-1}||`` (output units): the steady-state error for a constant target."""
        return float(np.linalg.norm(self.y[-1] - self.y_ref[-1]))


def run_closed_loop(plant, controller, reference, outputs, n_steps: int, horizon: int, u0=None) -> ClosedLoopResult:
    """Run ``n_steps`` samples of ``u_k = controller.solve(x_k, reference[k + 1 : k + 1 + horizon]).u``,
    ``x_{k+1} = plant.step(u_k)`` from ``plant.reset(u0)``.

    Parameters
    ----------
    plant : object with ``reset(u0) -> x`` and ``step(u) -> x``
    controller : object with ``solve(x, reference) -> MPCResult``
    reference : array (n_steps + horizon + 1, n_y)
        Output reference per sample time ``t_k`` (the last rows repeat as needed for the preview).
    outputs : array of int (n_y,)
        State entries that are the tracked outputs.
    n_steps : int
        Closed-loop samples T.
    horizon : int
        Rows of the reference passed to the controller at each sample (its preview).
    u0 : array (n_u,), optional
        Input the plant rests under at the start (default: zeros).

    Returns
    -------
    ClosedLoopResult
    """
    reference = np.asarray(reference, dtype=float)
    outputs = np.asarray(outputs, dtype=int)
    if reference.ndim != 2 or reference.shape[1] != outputs.size:
        raise ValueError(f"reference must be (T, {outputs.size}), got {reference.shape}")
    if reference.shape[0] < n_steps + 1:
        raise ValueError(f"reference has {reference.shape[0]} rows, need at least n_steps + 1 = {n_steps + 1}")
    padded = np.vstack([reference, np.repeat(reference[-1:], horizon, axis=0)])
    x = np.asarray(plant.reset(u0), dtype=float)
    xs, us, solved, times, cpu, plans = [x], [], [], [], [], []
    for k in range(n_steps):
        t0, c0 = time.perf_counter(), time.thread_time()
        result = controller.solve(x, padded[k + 1:k + 1 + horizon])
        cpu.append(time.thread_time() - c0)
        times.append(time.perf_counter() - t0)
        solved.append(bool(result.status.solved))
        plans.append(np.broadcast_to(result.outputs, (horizon, outputs.size)))
        x = np.asarray(plant.step(result.u), dtype=float)
        xs.append(x)
        us.append(np.asarray(result.u, dtype=float))
    X = np.array(xs)
    dt = float(getattr(plant, "dt", 1.0))
    return ClosedLoopResult(
        t=dt * np.arange(n_steps + 1), x=X, u=np.array(us), y=X[:, outputs], y_ref=reference[1:n_steps + 1],
        solved=np.array(solved), solve_time_s=np.array(times), plans=np.array(plans), solve_cpu_s=np.array(cpu),
    )


def point_reference(plant, u_star, outputs, n_steps: int) -> np.ndarray:
    """A constant, reachable reference: the outputs of the plant at rest under ``u_star``.

    Parameters
    ----------
    plant : object with ``equilibrium(u) -> EquilibriumResult``
    u_star : array (n_u,)
    outputs : array of int (n_y,)
    n_steps : int

    Returns
    -------
    array (n_steps + 1, n_y)
    """
    eq = plant.equilibrium(np.asarray(u_star, dtype=float))
    if not eq.converged:
        raise ValueError(f"no equilibrium under u* = {u_star!r}")
    return np.repeat(eq.x[np.asarray(outputs, dtype=int)][None], n_steps + 1, axis=0)


def circle_reference(plant, amplitude: float, period_s: float, outputs, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """A moving, reachable reference: the rest outputs under the rotating tendon command
    ``u_i(t) = amplitude cos(2 pi t / period_s + 2 pi i / n_u)`` (for the arm, the tip circles).

    Parameters
    ----------
    plant : object with ``equilibrium(u, seed=)``, ``dt`` (s) and ``u_min`` (n_u,)
    amplitude : float
        Input amplitude (input units; within the plant's bounds).
    period_s : float
        Period of one revolution (s).
    outputs : array of int (n_y,)
    n_steps : int

    Returns
    -------
    reference : array (n_steps + 1, n_y)
    u_ref : array (n_steps + 1, n_u)
        The commands that generate it (the exact static inverse of the reference).
    """
    n_u = np.size(plant.u_min)
    t = plant.dt * np.arange(n_steps + 1)
    u_ref = amplitude * np.cos(2 * np.pi * t[:, None] / period_s + 2 * np.pi * np.arange(n_u)[None] / n_u)
    rows, seed = [], None
    for u in u_ref:
        eq = plant.equilibrium(u, seed=seed)
        if not eq.converged:
            raise ValueError(f"no equilibrium under u = {u!r}")
        rows.append(eq.x[np.asarray(outputs, dtype=int)])
        seed = eq
    return np.array(rows), u_ref


class StaticInverseFeedforward:
    """Feed-forward of the exact static inverse: ``u_k`` solves ``y_eq(u) = reference[0]`` (bounded
    least squares, warm-started from the last solution), where ``y_eq(u)`` are
    the outputs of the plant's own equilibrium under ``u``. It ignores the measured state: the
    baseline a learned model's MPC has to beat on a slowly moving target.

    Parameters
    ----------
    plant : object with ``equilibrium(u, seed=)``
        The true plant (a separate instance from the one in the loop).
    outputs : array of int (n_y,)
    u_min, u_max : arrays (n_u,)
        Input bounds.
    tol : float, default=1e-4
        Largest output error (output units; 1e-4 m for the arm's tip) counted as solved: the
        arm's static map is redundant (three tendons, two bending directions), so an exact
        inverse may not be reachable from every warm start.
    """

    def __init__(self, plant, outputs, u_min, u_max, tol: float = 1e-4):
        self.tol = float(tol)
        self.plant = plant
        self.outputs = np.asarray(outputs, dtype=int)
        self.u_min, self.u_max = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
        self._u = (self.u_min + self.u_max) / 2
        self._seed = None

    def _outputs(self, u):
        eq = self.plant.equilibrium(np.clip(u, self.u_min, self.u_max), seed=self._seed)
        if eq.converged:
            self._seed = eq
        return eq.x[self.outputs] if eq.converged else np.full(self.outputs.size, 1e3)

    def solve(self, x, reference) -> MPCResult:
        """The static inverse of ``reference[0]``.

        Parameters
        ----------
        x : array (n_x,)
            Measured state (unused).
        reference : array (N, n_y)

        Returns
        -------
        MPCResult
            ``u`` the inverse (a one-row plan); ``outputs`` the rest outputs it reaches;
            ``status.solved`` when they are within ``tol`` of the target.
        """
        t0 = time.perf_counter()
        target = np.asarray(reference, dtype=float)[0]
        scale = self.u_max - self.u_min
        u0 = self._u.copy()
        if np.linalg.norm(u0 / scale) < 1e-2:  # scipy's first trust radius is ||u0 / scale||: keep it usable
            u0 = np.clip(u0 + 1e-2 * scale, self.u_min, self.u_max)
        fit = least_squares(lambda u: self._outputs(u) - target, u0, diff_step=1e-6, x_scale=scale,
                            bounds=(self.u_min, self.u_max), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        u, r = np.clip(fit.x, self.u_min, self.u_max), fit.fun
        self._u = u
        residual = float(np.linalg.norm(r))
        elapsed = time.perf_counter() - t0
        status = MPCStatus(solved=residual <= self.tol, fallback=False, status=f"residual {residual:.3g}",
                           iterations=int(fit.nfev), solve_time=elapsed, total_time=elapsed, method="static_inverse")
        return MPCResult(u=u.copy(), plan=u[None].copy(), outputs=(target + r)[None], disturbance=None, status=status)


class InputSchedule:
    """Feed-forward of known inputs, one row per sample: for a reference generated from known
    commands (:func:`point_reference`, :func:`circle_reference`) these are its exact static
    inverse, what :class:`StaticInverseFeedforward` finds, without the equilibrium solves.

    Parameters
    ----------
    u_seq : array (T, n_u)
        Row k is applied at sample k (the last row is held after the end).
    """

    def __init__(self, u_seq):
        self.u_seq, self.k = np.asarray(u_seq, dtype=float), 0

    def solve(self, x, reference) -> MPCResult:
        """The next scheduled input.

        Parameters
        ----------
        x : array (n_x,)
            Measured state (unused).
        reference : array (N, n_y)
            Output reference (unused but for the returned ``outputs``).

        Returns
        -------
        MPCResult
        """
        u = self.u_seq[min(self.k, len(self.u_seq) - 1)].copy()
        self.k += 1
        status = MPCStatus(True, False, "feed-forward", 0, 0.0, 0.0, "feed_forward")
        return MPCResult(u=u, plan=u[None], outputs=np.asarray(reference, dtype=float)[:1], disturbance=None,
                         status=status)


class WithInputReference:
    """A two-degree-of-freedom loop: an :class:`~export.controller.MPController` whose input
    reference ``u_ref`` (of the ``r`` weight, and the centre of its target calculation) is a
    feed-forward schedule, e.g. the static inverse of the reference; the MPC's feedback
    corrects what the feed-forward misses.

    Parameters
    ----------
    controller : MPController
    u_seq : array (T, n_u)
        Input reference per sample (the last row is held after the end); at sample k the
        controller gets the rows k..k+N-1 as its preview (N its horizon).
    """

    def __init__(self, controller, u_seq):
        self.controller = controller
        self.u_seq, self.k = np.asarray(u_seq, dtype=float), 0

    def solve(self, x, reference) -> MPCResult:
        """``controller.solve(x, reference, u_ref=u_seq[k:k + N])``.

        Parameters
        ----------
        x : array (n_x,)
            Measured state.
        reference : array (N, n_y)
            Output reference over the horizon.

        Returns
        -------
        MPCResult
        """
        rows = np.minimum(np.arange(self.k, self.k + self.controller.horizon), len(self.u_seq) - 1)
        self.k += 1
        return self.controller.solve(x, reference, u_ref=self.u_seq[rows])
