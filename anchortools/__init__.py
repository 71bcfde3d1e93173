"""anchortools: stable multi-step predictors of soft and continuum robots."""

from .data import Equilibria, Trajectories
from .layout import StateLayout

__version__ = "0.1.0"

__all__ = ["Equilibria", "StateLayout", "Trajectories", "__version__"]
