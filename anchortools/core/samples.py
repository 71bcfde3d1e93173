"""In-memory sample sets: dynamic trajectories (the paper's D1) and static equilibria (D2).

Axis convention, used everywhere in the package:

* trajectories: ``x`` has shape (n_traj, T, n_x) and ``u`` has shape (n_traj, T, n_u); sample
  ``k`` of trajectory ``i`` is ``x[i, k]`` and the input applied from ``t_k`` to ``t_{k+1}`` is
  ``u[i, k]``. ``dt`` is the sample period in seconds. Transitions are
  ``(x[i, k], u[i, k], x[i, k + 1])`` for ``k = 0 .. T - 2``.
* equilibria: ``u`` has shape (N, n_u) and ``x`` has shape (N, n_x); ``x[j]`` is the converged
  steady state under the constant input ``u[j]``.

Both containers drop non-finite entries on construction and *count* them, as the paper
reports (29/30 training and 19/20 test trajectories used).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fmu_models.layout import StateLayout

__all__ = ["Trajectories", "Equilibria"]


def _as_array(name: str, value, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Trajectories:
    """A set of sampled trajectories of equal length.

    Parameters
    ----------
    x : array of shape (n_traj, T, n_x)
        States, in physical units.
    u : array of shape (n_traj, T, n_u)
        Inputs, in physical units.
    dt : float
        Sample period (s), > 0.
    layout : StateLayout, optional
        Structure of the state vector; defaults to a flat layout.

    Attributes
    ----------
    n_total : int
        Number of trajectories given, before exclusion.
    excluded : tuple of int
        Indices (into the given arrays) of trajectories dropped because ``x`` or ``u`` held a
        NaN or infinity.
    """

    x: np.ndarray
    u: np.ndarray
    dt: float
    layout: StateLayout | None = None
    n_total: int = field(init=False)
    excluded: tuple[int, ...] = field(init=False)

    def __post_init__(self):
        x = _as_array("Trajectories.x", self.x, 3)
        u = _as_array("Trajectories.u", self.u, 3)
        if x.shape[:2] != u.shape[:2]:
            raise ValueError(
                f"Trajectories: x has (n_traj, T) = {x.shape[:2]} but u has {u.shape[:2]}; they must match"
            )
        if x.shape[1] < 2:
            raise ValueError(f"Trajectories need T >= 2 samples, got T = {x.shape[1]}")
        if x.shape[2] < 1 or u.shape[2] < 1:
            raise ValueError(f"Trajectories need n_x >= 1 and n_u >= 1, got shapes {x.shape}, {u.shape}")
        dt = float(self.dt)
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"Trajectories.dt must be a positive finite number of seconds, got {self.dt!r}")
        layout = self.layout or StateLayout.flat(x.shape[2])
        if layout.n_x != x.shape[2]:
            raise ValueError(f"Trajectories: layout has n_x={layout.n_x} but x has n_x={x.shape[2]}")
        finite = np.isfinite(x).all(axis=(1, 2)) & np.isfinite(u).all(axis=(1, 2))
        set_ = object.__setattr__
        set_(self, "n_total", int(x.shape[0]))
        set_(self, "excluded", tuple(int(i) for i in np.flatnonzero(~finite)))
        set_(self, "x", np.ascontiguousarray(x[finite]))
        set_(self, "u", np.ascontiguousarray(u[finite]))
        set_(self, "dt", dt)
        set_(self, "layout", layout)
        if self.x.shape[0] == 0:
            raise ValueError(f"Trajectories: all {self.n_total} trajectories hold non-finite values")

    # ------------------------------------------------------------------ shape
    def __len__(self) -> int:
        return self.x.shape[0]

    @property
    def n_traj(self) -> int:
        return self.x.shape[0]

    @property
    def n_steps(self) -> int:
        """Samples per trajectory, T."""
        return self.x.shape[1]

    @property
    def n_x(self) -> int:
        return self.x.shape[2]

    @property
    def n_u(self) -> int:
        return self.u.shape[2]

    @property
    def n_excluded(self) -> int:
        return len(self.excluded)

    @property
    def time(self) -> np.ndarray:
        """Sample times t_k = k dt, shape (T,)."""
        return np.arange(self.n_steps) * self.dt

    def count_text(self) -> str:
        """E.g. ``"29/30"``: trajectories used out of those given."""
        return f"{self.n_traj}/{self.n_total}"

    # ------------------------------------------------------------------ views
    def subset(self, index) -> "Trajectories":
        """Trajectories at ``index`` (int array, slice or boolean mask) of the valid ones.

        Parameters
        ----------
        index : int, array of int, slice or boolean mask (n_traj,)
            Selects among the valid (kept) trajectories.

        Returns
        -------
        Trajectories
            The selected trajectories, same ``dt`` and layout.
        """
        idx = np.arange(self.n_traj)[index]
        return Trajectories(self.x[np.atleast_1d(idx)], self.u[np.atleast_1d(idx)], self.dt, self.layout)

    def transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All one-step transitions stacked: (x_k, u_k, x_{k+1}), each (n_traj * (T - 1), .)."""
        x0 = self.x[:, :-1].reshape(-1, self.n_x)
        u0 = self.u[:, :-1].reshape(-1, self.n_u)
        x1 = self.x[:, 1:].reshape(-1, self.n_x)
        return x0, u0, x1

    def split(self, fractions, seed: int = 0) -> tuple["Trajectories", ...]:
        """Seeded random split into parts with the given fractions (summing to at most 1).

        Each part gets ``round(fraction * n_traj)`` trajectories (at least one); the last part
        takes what is left if the fractions sum to one.

        Parameters
        ----------
        fractions : sequence of float
            Fraction of the trajectories in each part, each > 0, summing to <= 1.
        seed : int, default=0
            Seed of the random permutation.

        Returns
        -------
        tuple of Trajectories
            One part per fraction, disjoint.
        """
        fractions = [float(f) for f in fractions]
        if any(f <= 0 for f in fractions) or sum(fractions) > 1 + 1e-9:
            raise ValueError(f"split fractions must be positive and sum to <= 1, got {fractions}")
        order = np.random.default_rng(seed).permutation(self.n_traj)
        counts = [max(1, int(round(f * self.n_traj))) for f in fractions]
        if abs(sum(fractions) - 1) < 1e-9:
            counts[-1] = self.n_traj - sum(counts[:-1])
        if sum(counts) > self.n_traj or min(counts) < 1:
            raise ValueError(f"cannot split {self.n_traj} trajectories into parts of {counts}")
        bounds = np.cumsum([0] + counts)
        return tuple(self.subset(order[a:b]) for a, b in zip(bounds[:-1], bounds[1:]))


@dataclass(frozen=True, eq=False)
class Equilibria:
    """Static equilibria: pairs of a constant input and its steady state.

    Parameters
    ----------
    u : array of shape (N, n_u)
        Constant inputs, physical units.
    x : array of shape (N, n_x)
        Converged equilibrium states, physical units.

    Attributes
    ----------
    n_total : int
        Number of samples given, before exclusion.
    excluded : tuple of int
        Indices of samples dropped because they held a NaN or infinity.
    """

    u: np.ndarray
    x: np.ndarray
    n_total: int = field(init=False)
    excluded: tuple[int, ...] = field(init=False)

    def __post_init__(self):
        u = _as_array("Equilibria.u", self.u, 2)
        x = _as_array("Equilibria.x", self.x, 2)
        if u.shape[0] != x.shape[0]:
            raise ValueError(f"Equilibria: u has {u.shape[0]} samples but x has {x.shape[0]}; they must match")
        finite = np.isfinite(u).all(axis=1) & np.isfinite(x).all(axis=1)
        set_ = object.__setattr__
        set_(self, "n_total", int(u.shape[0]))
        set_(self, "excluded", tuple(int(i) for i in np.flatnonzero(~finite)))
        set_(self, "u", np.ascontiguousarray(u[finite]))
        set_(self, "x", np.ascontiguousarray(x[finite]))
        if self.u.shape[0] == 0:
            raise ValueError(f"Equilibria: none of the {self.n_total} samples is finite")

    def __len__(self) -> int:
        return self.u.shape[0]

    @property
    def n_x(self) -> int:
        return self.x.shape[1]

    @property
    def n_u(self) -> int:
        return self.u.shape[1]

    @property
    def n_excluded(self) -> int:
        return len(self.excluded)

    def count_text(self) -> str:
        return f"{len(self)}/{self.n_total}"

    def subsample(self, fraction: float, seed: int = 0, minimum: int = 10) -> "Equilibria":
        """Uniform subsample without replacement of ``fraction`` of the samples (at least
        ``minimum``), as in the paper's D2-fraction sweep.

        Parameters
        ----------
        fraction : float
            Fraction of the samples kept, in (0, 1].
        seed : int, default=0
            Seed of the random choice.
        minimum : int, default=10
            Smallest number of samples kept (capped at the number available).

        Returns
        -------
        Equilibria
            The subsample, in the original order.
        """
        if not 0 < fraction <= 1:
            raise ValueError(f"fraction must be in (0, 1], got {fraction}")
        n = min(len(self), max(int(minimum), int(round(fraction * len(self)))))
        idx = np.sort(np.random.default_rng(seed).choice(len(self), size=n, replace=False))
        return Equilibria(self.u[idx], self.x[idx])
