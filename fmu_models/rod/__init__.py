"""Tendon-driven Cosserat-rod continuum arm written in CasADi (the plant of the paper).

* :mod:`.params`      -- :class:`ContinuumArmParams`, the documented parameter dataclass
* :mod:`.model`       -- the CasADi expressions and Functions (statics, BDF-alpha step)
* :mod:`.closed_form` -- exact no-gravity constant-curvature solution (seed and oracle), numpy and CasADi
* :mod:`.rest_state`  -- the rest state (equilibrium + sim_state) as one CasADi Function (FMU init)
* :mod:`.fmu_variables` -- the arm's FMU variables (states, inputs, parameters, tip outputs)
* :mod:`.compiled`    -- compiled CasADi Functions through :mod:`fmu_models.compile_cache`
* :mod:`.arm`         -- :class:`ContinuumArm`, the :class:`~fmu_models.base.Plant`
"""

from .arm import ContinuumArm, PlantStepError, RodSimulationResult
from .params import ContinuumArmParams

__all__ = ["ContinuumArm", "ContinuumArmParams", "PlantStepError", "RodSimulationResult"]
