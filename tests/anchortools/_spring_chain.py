"""A linear plant observed through part of its state: the two-mass spring chain of
``test_memory.py`` (4 states, positions only, a force on the second mass, exact zero-order hold).

Its observability index is 2, so the next positions are an exact linear function of
``[y_k, y_{k-1}, u_k, u_{k-1}]``: a model with one past sample (``history=1``) can recover the
input-output map, no memoryless map of the positions can.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from anchortools import Trajectories

DT = 0.05


def chain(damping: float = 0.3):
    """(A, B, C) of the sampled chain: masses 1, springs 4 (ground-1) and 2 (1-2), dampers
    ``damping`` N s/m on both masses."""
    k1, k2, c = 4.0, 2.0, float(damping)
    K = np.array([[k1 + k2, -k2], [-k2, k2]])
    Ac = np.block([[np.zeros((2, 2)), np.eye(2)], [-K, -c * np.eye(2)]])
    Bc = np.array([[0.0], [0.0], [0.0], [1.0]])
    E = scipy.linalg.expm(np.block([[Ac, Bc], [np.zeros((1, 5))]]) * DT)
    return E[:4, :4], E[:4, 4:], np.hstack([np.eye(2), np.zeros((2, 2))])


def simulate(u, damping: float = 0.3, nonlinearity=None):
    """Positions (n, T, 2) from rest at the origin under inputs u (n, T, 1), the force
    ``nonlinearity(u)`` when given (a Hammerstein plant)."""
    A, B, C = chain(damping)
    force = (lambda a: a) if nonlinearity is None else nonlinearity
    n, T = u.shape[:2]
    x = np.zeros((n, 4))
    y = np.empty((n, T, 2))
    for k in range(T):
        y[:, k] = x @ C.T
        x = x @ A.T + force(u[:, k]) @ B.T
    return y


def inputs(rng, n, T):
    """Smooth random forces: a sum of three sines of random frequency and phase, held per sample."""
    t = np.arange(T) * DT
    f = rng.uniform(0.1, 1.5, size=(n, 3, 1))
    ph = rng.uniform(0, 2 * np.pi, size=(n, 3, 1))
    return np.sin(2 * np.pi * f * t + ph).sum(axis=1)[:, :, None] * 0.5


def trajectories(seed: int = 0, n_train: int = 12, n_test: int = 5, T: int = 200):
    """(train, test) Trajectories of the positions from rest at the origin; the two input draws
    are independent (the test set does not change with ``n_train``)."""
    u_train = inputs(np.random.default_rng([seed, 0]), n_train, T)
    u_test = inputs(np.random.default_rng([seed, 1]), n_test, T)
    return (Trajectories(x=simulate(u_train), u=u_train, dt=DT), Trajectories(x=simulate(u_test), u=u_test, dt=DT))
