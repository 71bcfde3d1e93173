"""anchortools: stable multi-step predictors of soft and continuum robots.

The core objects, in the order data flows through them::

    Equilibria, Trajectories, StateLayout      data (D2, D1) and the state's structure
    AnchoredPredictor(anchor=, residual=)      a predictor from components
    make_predictor(name, **params)             the paper's predictors as presets
    predictor.fit(trajectories, equilibria).rollout(x0, u), predictor.score(test)
    anchortools.metrics, predictor.certificate()
    save_predictor(predictor, path) / load_predictor(path)
"""

from . import metrics
from .anchors import EquilibriumPrior, NeuralPrior, OneStepPrior, prior_from_plant
from .certificate import Certificate
from .dataset_files import Dataset, load_dataset
from .estimator import Predictor
from .features import ConcatLift, HermiteLift, IdentityLift, QuadraticLift
from .generation import generate_dataset
from .layout import StateLayout
from .normalization import ZScore
from .persistence import FileFormatError, load_predictor, save_predictor
from .predictors import PRESETS, TABLE1_PREDICTORS, AnchoredPredictor, make_predictor, preset_name
from .residual import Residual
from .ridge import ridge_regression
from .rollouts import rollout_trajectories
from .samples import Equilibria, Trajectories
from .version import __version__

__all__ = [
    "AnchoredPredictor",
    "Certificate",
    "ConcatLift",
    "Dataset",
    "Equilibria",
    "EquilibriumPrior",
    "FileFormatError",
    "HermiteLift",
    "IdentityLift",
    "NeuralPrior",
    "OneStepPrior",
    "PRESETS",
    "Predictor",
    "QuadraticLift",
    "Residual",
    "StateLayout",
    "TABLE1_PREDICTORS",
    "Trajectories",
    "ZScore",
    "__version__",
    "generate_dataset",
    "load_dataset",
    "load_predictor",
    "make_predictor",
    "metrics",
    "preset_name",
    "prior_from_plant",
    "ridge_regression",
    "rollout_trajectories",
    "save_predictor",
]
