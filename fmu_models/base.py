"""The contract every plant in :mod:`fmu_models` follows.

A plant is written once as CasADi expressions and exposed through CasADi Functions, so the
same definition drives the native simulator, compiled C code and the FMU:

``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``
    One sample period. ``sim_state`` is whatever the simulator must carry between samples
    (for an ODE plant simply the state; for the rod also the warm start and the BDF-alpha
    history). ``x`` is the plant's output state after the step (the vector learned from),
    ``residual_norm`` the final nonlinear-solve residual (0 for explicit schemes). A caller
    must treat a step whose residual is above the plant's tolerance, or whose output is
    non-finite, as failed.
``rhs(x, u, params) -> xdot``
    Only for ODE plants: the continuous-time right-hand side.

Parameters are passed as a flat numeric vector ``params`` whose entries are named by
``param_names`` so they can become tunable FMU variables.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

__all__ = ["Plant", "SimulationResult", "EquilibriumResult"]


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of :meth:`Plant.simulate`.

    Parameters
    ----------
    x : array (T, n_x)
        Output states at the samples t_k = k dt, k = 0..T-1 (x[0] is the initial state).
        Samples from the first failed step on are NaN.
    u : array (T, n_u)
        The inputs that were applied (u[k] acts from t_k to t_{k+1}).
    converged : bool array (T,)
        Per-sample success flag (converged[0] refers to the initial state).
    residual : array (T,)
        Final solver residual of each sample (0 for explicit steps).
    dt : float
        Sample period (s).
    """

    x: np.ndarray
    u: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    dt: float

    @property
    def ok(self) -> bool:
        return bool(np.all(self.converged)) and bool(np.isfinite(self.x).all())


@dataclass(frozen=True)
class EquilibriumResult:
    """Outcome of :meth:`Plant.equilibrium`.

    Parameters
    ----------
    x : array (n_x,)
        Equilibrium state (NaN where not converged).
    converged : bool
        True only if the solver reached its tolerance and ``x`` is finite.
    residual : float
        Final residual norm of the static problem.
    info : dict
        Plant-specific extras (e.g. tendon tensions, iterations).
    """

    x: np.ndarray
    converged: bool
    residual: float
    info: dict


class Plant(ABC):
    """Base class of every plant (see the module docstring for the Function contract).

    Subclasses set ``name``, ``n_x``, ``n_u``, ``dt`` and implement the abstract methods.
    """

    name: str = "plant"
    n_x: int
    n_u: int
    dt: float

    @property
    @abstractmethod
    def param_names(self) -> tuple[str, ...]:
        """Names of the entries of the flat parameter vector."""

    @abstractmethod
    def param_vector(self) -> np.ndarray:
        """Current parameters as the flat vector passed to the Functions."""

    @abstractmethod
    def step_function(self):
        """CasADi Function ``step(sim_state, u, params) -> (sim_state_next, x, residual_norm)``."""

    @abstractmethod
    def state_layout(self):
        """:class:`~fmu_models.layout.StateLayout` of the output state ``x``."""

    @abstractmethod
    def simulate(self, u_seq, x0=None) -> SimulationResult:
        """Simulate under inputs ``u_seq`` of shape (T, n_u), returning T samples.

        Parameters
        ----------
        u_seq : array (T, n_u)
            Inputs, physical units; ``u_seq[k]`` acts from t_k to t_{k+1}.
        x0 : optional
            Initial condition (plant-specific: a state (n_x,) for ODE plants, a rest state for
            the rod); plant default if omitted.

        Returns
        -------
        SimulationResult
        """

    def equilibrium(self, u, seed=None) -> EquilibriumResult:
        """Steady state under the constant input ``u`` (plants that have one).

        Parameters
        ----------
        u : array (n_u,)
            Constant input, physical units.
        seed : optional
            Starting point of the solver (plant-specific; unused by closed-form plants).

        Returns
        -------
        EquilibriumResult
        """
        raise NotImplementedError(f"plant {self.name!r} defines no equilibrium solver")

    def fmu_interface(self):
        """:class:`~fmu_models.fmu_interface.FMUInterface`: the variables and the init/out (and
        rhs) Functions of the plant's FMU (plants that can be packaged)."""
        raise NotImplementedError(f"plant {self.name!r} declares no FMU interface")
