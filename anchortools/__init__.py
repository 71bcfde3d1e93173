"""anchortools: stable multi-step predictors of soft and continuum robots."""

from .data import Equilibria, Trajectories
from .datasets import Dataset, load_dataset
from .generation import generate_dataset
from .layout import StateLayout

__version__ = "0.1.0"

__all__ = ["Dataset", "Equilibria", "StateLayout", "Trajectories", "__version__", "generate_dataset", "load_dataset"]
