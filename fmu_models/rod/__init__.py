"""Tendon-driven Cosserat-rod continuum arm written in CasADi (the plant of the paper).

* :mod:`.params`      -- :class:`ContinuumArmParams`, the documented parameter dataclass
* :mod:`.model`       -- the CasADi expressions and Functions (statics, BDF-alpha step)
* :mod:`.closed_form` -- exact no-gravity constant-curvature solution (seed and oracle)
* :mod:`.compiled`    -- C code generation with an on-disk compile cache
* :mod:`.arm`         -- :class:`ContinuumArm`, the :class:`~fmu_models.base.Plant`
"""

from .arm import ContinuumArm, RodSimulationResult
from .params import ContinuumArmParams

__all__ = ["ContinuumArm", "ContinuumArmParams", "RodSimulationResult"]
