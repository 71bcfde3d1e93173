"""Plant models written once in CasADi: native simulators, their FMU interfaces and packaging.

The bottom of the package graph (``fmu_models`` <- ``anchortools`` <- ``export``): nothing here
imports ``anchortools``. What both sides need lives here: :mod:`.layout` (the state's
structure), :mod:`.dataset_writers` (the HDF5 data-set format), :mod:`.catalog` (plant names),
:mod:`.compile_cache` (C compiler and on-disk cache).
"""

from .base import EquilibriumResult, Plant, SimulationResult
from .ode import ODEPlant
from .pendulum_cart import PendulumCart, PendulumCartParams
from .van_der_pol import VanDerPol, VanDerPolParams
from .soft_tail import SoftTail, SoftTailParams
from .rod import ContinuumArm, ContinuumArmParams, PlantStepError

__all__ = ["EquilibriumResult", "Plant", "SimulationResult"]
__all__ += ["ODEPlant", "PendulumCart", "PendulumCartParams", "VanDerPol", "VanDerPolParams"]
__all__ += ["SoftTail", "SoftTailParams"]
__all__ += ["ContinuumArm", "ContinuumArmParams", "PlantStepError"]
