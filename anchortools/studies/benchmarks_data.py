"""Data of the Sec. IV-B benchmarks: per-stage random streams, forcing signals, measurement
noise and one-step pairs as trajectories (arrays are (n_traj, T + 1, n) with n = n_x or n_u)."""

from __future__ import annotations

import numpy as np

from anchortools.core.samples import Trajectories

__all__ = ["stage_rng", "steps_in", "piecewise_linear_force", "add_noise", "pairs_as_trajectories", "template_mismatch_rms"]


def stage_rng(seed: int, *keys: int) -> np.random.Generator:
    """Independent generator per stage: the stage's numbers do not depend on other stages.

    Parameters
    ----------
    seed : int
        Master seed of the run.
    *keys : int
        Stage identifiers, appended to the seed in the ``SeedSequence`` entropy.

    Returns
    -------
    numpy.random.Generator
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, keys)]))


def steps_in(duration_s: float, dt: float) -> int:
    """Number of sample periods ``dt`` (s) in ``duration_s`` (s), rounded.

    Parameters
    ----------
    duration_s : float
        Duration (s).
    dt : float
        Sample period (s).

    Returns
    -------
    int
    """
    return int(round(duration_s / dt))


def piecewise_linear_force(rng, n: int, n_steps: int, dt: float, bound: float, spacing_s: float) -> np.ndarray:
    """Random force: waypoints every ``spacing_s`` seconds drawn U[-bound, bound], linearly
    interpolated and clipped, held over each sample period.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the waypoints.
    n : int
        Number of signals (trajectories).
    n_steps : int
        Sample periods per signal; ``n_steps + 1`` samples are returned.
    dt : float
        Sample period (s).
    bound : float
        Force bound F (N); waypoints are U[-F, F].
    spacing_s : float
        Waypoint spacing (s).

    Returns
    -------
    array (n, n_steps + 1, 1)
        Force (N) at t_k = k dt; sample k is held from t_k to t_{k+1}.
    """
    t = np.arange(n_steps + 1) * dt
    tw = np.arange(0.0, t[-1] + spacing_s + 1e-9, spacing_s)
    u = np.stack([np.interp(t, tw, rng.uniform(-bound, bound, tw.size)) for _ in range(n)])
    return np.clip(u, -bound, bound)[:, :, None]


def add_noise(rng, x: np.ndarray, std: float) -> np.ndarray:
    """Measurement noise on every sample except x0 (as [17]).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the noise.
    x : array (n, T + 1, n_x)
        Clean states, physical units; not modified.
    std : float
        Standard deviation of the additive Gaussian noise, state units.

    Returns
    -------
    array (n, T + 1, n_x)
        Noisy copy; ``[:, 0]`` is unchanged.
    """
    out = x.copy()
    out[:, 1:] += std * rng.standard_normal(out[:, 1:].shape)
    return out


def pairs_as_trajectories(x0, u0, x1, dt):
    """One-step transitions as two-sample trajectories (so pooled, shuffled pairs can be fitted).

    Parameters
    ----------
    x0, x1 : arrays (n, n_x)
        States before and after each transition.
    u0 : array (n, n_u)
        Input held over the transition (repeated as the second sample's input).
    dt : float
        Sample period (s).
    """
    return Trajectories(np.stack([x0, x1], axis=1), np.stack([u0, u0], axis=1), dt)


def template_mismatch_rms(true_plant, template, x, u) -> np.ndarray:
    """RMS over the clean training samples of ``F_true(x, u) - F_template(x, u)`` per state entry:
    what the residual has to learn (a diagnostic for the report; never used for fitting).

    Parameters
    ----------
    true_plant, template : plants with ``one_step(X, U)``
        The true simulator and the template model.
    x : array (n, T, n_x)
        Clean training states, physical units.
    u : array (n, T, n_u)
        Their inputs, physical units.

    Returns
    -------
    array (n_x,)
    """
    X, U = x[:, :-1].reshape(-1, x.shape[2]), u[:, :-1].reshape(-1, u.shape[2])
    return np.sqrt(np.mean((true_plant.one_step(X, U) - template.one_step(X, U)) ** 2, axis=0))
