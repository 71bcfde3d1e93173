"""anchortools: stable multi-step predictors of soft and continuum robots.

The core objects, in the order data flows through them::

    Equilibria, Trajectories, StateLayout      data (D2, D1) and the state's structure
    make_predictor(name, **params)             the five predictors of the paper
    predictor.fit(equilibria=..., trajectories=...).rollout(x0, u)
    anchortools.metrics, predictor.certificate()
    predictor.save(path) / load_predictor(path)
"""

from fmu_models.layout import StateLayout

from .certificate import Certificate
from .components import EquilibriumPrior, NeuralPrior, Residual
from .samples import Equilibria, Trajectories
from .dataset_files import Dataset, load_dataset
from .features import ConcatLift, HermiteLift, IdentityLift, QuadraticLift
from .generation import generate_dataset
from .normalization import ZScore
from .persistence import FileFormatError, load_predictor
from .predictors import (
    PREDICTORS,
    EquilibriumPriorPredictor,
    HybridPredictor,
    NeuralHybridPredictor,
    NeuralPriorPredictor,
    PhysicsHybridPredictor,
    PhysicsPriorPredictor,
    ResidualPredictor,
    make_predictor,
)
from .ridge import ridge_regression
from .rollouts import rollout_trajectories

__version__ = "0.1.0"

__all__ = [
    "Certificate",
    "ConcatLift",
    "Dataset",
    "Equilibria",
    "EquilibriumPrior",
    "EquilibriumPriorPredictor",
    "FileFormatError",
    "HermiteLift",
    "HybridPredictor",
    "IdentityLift",
    "NeuralHybridPredictor",
    "NeuralPrior",
    "NeuralPriorPredictor",
    "PREDICTORS",
    "PhysicsHybridPredictor",
    "PhysicsPriorPredictor",
    "QuadraticLift",
    "Residual",
    "ResidualPredictor",
    "StateLayout",
    "Trajectories",
    "ZScore",
    "__version__",
    "generate_dataset",
    "load_dataset",
    "load_predictor",
    "make_predictor",
    "ridge_regression",
    "rollout_trajectories",
]
