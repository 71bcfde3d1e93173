"""Baseline predictors for the benchmarks: Bruder et al.'s residual Koopman family and DMDc.

Every model has the toolkit's predictor interface: hyper-parameters in ``__init__``,
``fit(trajectories, ...) -> self``, ``step(x, u)`` and ``rollout(x0, u)``.
"""

from .dmdc import DMDc
from .koopman import DEFAULT_GAMMA_GRID, DirectEncodingKoopman, EDMDKoopman, ResidualKoopman, edmd_operator
from .lifted import LiftedLinearPredictor, spectral_radius

__all__ = [
    "DEFAULT_GAMMA_GRID",
    "DMDc",
    "DirectEncodingKoopman",
    "EDMDKoopman",
    "LiftedLinearPredictor",
    "ResidualKoopman",
    "edmd_operator",
    "spectral_radius",
]
