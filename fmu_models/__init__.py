"""Plant models written once in CasADi (simulators, and later their FMU packaging)."""

from .base import EquilibriumResult, Plant, SimulationResult
from .ode import ODEPlant
from .pendulum_cart import PendulumCart, PendulumCartParams
from .van_der_pol import VanDerPol, VanDerPolParams
from .rod import ContinuumArm, ContinuumArmParams

__all__ = ["EquilibriumResult", "Plant", "SimulationResult"]
__all__ += ["ODEPlant", "PendulumCart", "PendulumCartParams", "VanDerPol", "VanDerPolParams"]
__all__ += ["ContinuumArm", "ContinuumArmParams"]
