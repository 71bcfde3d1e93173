"""Shared fixtures: a stable linear plant with known equilibria and dynamics."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pytest

from anchortools import Equilibria, Trajectories

# rerun-sdk 0.41 sends no usage analytics when CI is set (there is no dedicated switch): the
# project's own test runs never phone home, even from subprocesses.
os.environ.setdefault("CI", "1")


@dataclass
class LinearPlant:
    """x+ = A x + B u; its equilibria are x_eq = (I - A)^-1 B u.

    The one linear-plant generator of the tests: the ``linear_plant`` fixture (6 states,
    2 inputs, spectral radius 0.8), modules with their own small plant (``LinearPlant(A, B)``,
    ``LinearPlant.random(...)``, imported with ``from conftest import LinearPlant``) and the toy
    oscillator of the data-set tests (``_toy_plant``) all step through :meth:`simulate`.
    """

    A: np.ndarray
    B: np.ndarray

    @classmethod
    def random(cls, n_x=6, n_u=2, seed=42, radius=0.8):
        """Normal random (A, B), A scaled to the spectral radius ``radius``."""
        rng = np.random.default_rng(seed)
        A = rng.normal(size=(n_x, n_x))
        A *= radius / np.max(np.abs(np.linalg.eigvals(A)))
        return cls(A, rng.normal(size=(n_x, n_u)))

    def trajectories(self, n_traj=4, T=101, seed=0, dt=0.02, x_offset=0.0):
        """Trajectories of T samples under inputs U[-1, 1] (the last one unused) from initial
        states U[-1.5, 1.5] + ``x_offset``."""
        rng = np.random.default_rng(seed)
        u = rng.uniform(-1, 1, (n_traj, T, self.B.shape[1]))
        x0 = rng.uniform(-1.5, 1.5, (n_traj, self.A.shape[0])) + x_offset
        return Trajectories(self.simulate(x0, u[:, :-1]), u, dt)

    @property
    def M(self):
        return np.linalg.solve(np.eye(self.A.shape[0]) - self.A, self.B)

    def one_step_function(self, A=None):
        """CasADi Function (x, u) -> A x + B u (the plant's own A unless another is given)."""
        import casadi as ca

        A = self.A if A is None else A
        x, u = ca.SX.sym("x", self.A.shape[0]), ca.SX.sym("u", self.B.shape[1])
        return ca.Function("linear_prior", [x, u], [ca.DM(A) @ x + ca.DM(self.B) @ u])

    def simulate(self, x0, u):
        """States x_0 .. x_T for inputs u (n, T, n_u): (n, T + 1, n_x)."""
        xs = [x0]
        for k in range(u.shape[1]):
            xs.append(xs[-1] @ self.A.T + u[:, k] @ self.B.T)
        return np.stack(xs, axis=1)


@pytest.fixture(scope="session")
def linear_plant():
    return LinearPlant.random(6, 2, seed=42, radius=0.8)


@pytest.fixture(scope="session")
def linear_data(linear_plant):
    """(equilibria, training trajectories) of the linear plant."""
    rng = np.random.default_rng(7)
    u_eq = rng.uniform(-1, 1, size=(200, 2))
    equilibria = Equilibria(u_eq, u_eq @ linear_plant.M.T)
    u = rng.uniform(-1, 1, size=(8, 60, 2))
    x = linear_plant.simulate(rng.normal(size=(8, 6)), u[:, :-1])
    return equilibria, Trajectories(x, u, dt=0.1)
