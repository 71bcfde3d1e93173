"""A cheap stand-in for the continuum arm in the data-set tests: it follows
:class:`fmu_models.base.Plant` (three tendon inputs, dt = 0.03 s) and can be told to fail.

Three decoupled damped oscillators ``y_i'' = -w^2 (y_i - g u_i) - 2 zeta w y_i'`` with the state
``x = [y_1, y_2, y_3, v_1, v_2, v_3]`` (n_x = 6), sampled exactly under a zero-order-held input.
Equilibrium: ``y = g u``, ``v = 0`` (= ``self.discrete.M @ u``). The sampled oscillator is a
:class:`conftest.LinearPlant`, the tests' one linear-plant generator.

Failure switches (all off by default), decided by the first tendon's command ``u_1``:

* ``fail_equilibrium_above``: ``equilibrium(u)`` reports ``converged=False`` (with a *finite*
  state, to check that the pipeline never stores it as valid) when ``u_1`` exceeds it;
* ``fail_simulation_above``: ``simulate`` reports the first sample whose ``u_1`` exceeds it, and
  all later ones, as not converged, with NaN states;
* ``raise_equilibrium_above``: ``equilibrium`` raises ``RuntimeError`` instead.

``delay`` sleeps that many seconds per call (to make generation slow enough to be killed);
``log`` appends one line per call to that file (to see what a resumed run recomputed), and
one when the plant is built and when it is closed (to count plants per process). Both
default to the environment variables ``TOY_PLANT_DELAY`` and ``TOY_PLANT_LOG``, so that they do
not enter the plant's description (and hence the generation configuration).
"""

from __future__ import annotations

import os
import time

import numpy as np
from scipy.linalg import expm

from conftest import LinearPlant  # tests/ is on sys.path (pytest's rootdir conftest; _env in subprocesses)
from fmu_models.layout import StateLayout
from fmu_models.base import EquilibriumResult, Plant, SimulationResult


class ToyPlant(Plant):
    name = "toy-oscillator"
    n_x = 6
    n_u = 3

    def __init__(self, dt=0.03, freq=2.4, zeta=0.08, gain=10.0, fail_equilibrium_above=None,
                 fail_simulation_above=None, raise_equilibrium_above=None, delay=None, log=None):
        self.dt = float(dt)
        self.freq, self.zeta, self.gain = float(freq), float(zeta), float(gain)
        self.fail_equilibrium_above = fail_equilibrium_above
        self.fail_simulation_above = fail_simulation_above
        self.raise_equilibrium_above = raise_equilibrium_above
        self.delay = float(os.environ.get("TOY_PLANT_DELAY", 0.0) if delay is None else delay)
        self.log = os.environ.get("TOY_PLANT_LOG") if log is None else log
        w = 2 * np.pi * self.freq
        a = np.zeros((9, 9))
        a[0:3, 3:6] = np.eye(3)
        a[3:6, 0:3] = -w**2 * np.eye(3)
        a[3:6, 3:6] = -2 * self.zeta * w * np.eye(3)
        a[3:6, 6:9] = w**2 * self.gain * np.eye(3)
        e = expm(a * self.dt)
        #: the exact zero-order-hold sampling, stepped by the tests' one linear plant
        self.discrete = LinearPlant(e[:6, :6], e[:6, 6:])
        self._note("build", [0.0])

    def close(self):
        self._note("close", [0.0])

    @property
    def param_names(self):
        return ("freq", "zeta", "gain")

    def param_vector(self):
        return np.array([self.freq, self.zeta, self.gain])

    def step_function(self):
        raise NotImplementedError("the toy plant has no CasADi step Function")

    def state_layout(self):
        return StateLayout.flat(6, ("y1", "y2", "y3", "v1", "v2", "v3"))

    def _note(self, what, u):
        if self.log:
            with open(self.log, "a") as fh:
                fh.write(f"{os.getpid()} {what} {float(u[0])!r}\n")

    def equilibrium(self, u, seed=None):
        u = np.asarray(u, dtype=float).reshape(3)
        self._note("equilibrium", u)
        if self.delay:
            time.sleep(self.delay)
        if self.raise_equilibrium_above is not None and u[0] > self.raise_equilibrium_above:
            raise RuntimeError(f"toy solver blew up at u = {u}")
        x = np.concatenate([self.gain * u, np.zeros(3)])
        ok = not (self.fail_equilibrium_above is not None and u[0] > self.fail_equilibrium_above)
        return EquilibriumResult(x=x, converged=ok, residual=0.0 if ok else 1.0, info={})

    def simulate(self, u_seq, x0=None):
        u_seq = np.asarray(u_seq, dtype=float)
        self._note("simulate", u_seq[0])
        if self.delay:
            time.sleep(self.delay)
        T = u_seq.shape[0]
        start = np.concatenate([self.gain * u_seq[0], np.zeros(3)]) if x0 is None else np.asarray(x0, dtype=float)
        x = self.discrete.simulate(start[None], u_seq[None, :-1])[0]
        converged = np.ones(T, dtype=bool)
        if self.fail_simulation_above is not None:
            bad = np.flatnonzero(u_seq[:, 0] > self.fail_simulation_above)
            if bad.size:
                converged[bad[0]:] = False
                x[bad[0]:] = np.nan
        return SimulationResult(x=x, u=u_seq, converged=converged, residual=np.where(converged, 0.0, 1.0),
                                dt=self.dt)
