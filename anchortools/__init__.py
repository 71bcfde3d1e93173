"""anchortools: stable multi-step predictors of soft and continuum robots.

The core objects, in the order data flows through them::

    Equilibria, Trajectories, StateLayout      data (D2, D1) and the state's structure
    AnchoredPredictor(anchor=, residual=)      a predictor from components
    make_predictor(name, **params)             the paper's predictors as presets
    predictor.fit(trajectories, equilibria).rollout(x0, u), predictor.score(test)
    anchortools.metrics, predictor.certificate()
    save_predictor(predictor, path) / load_predictor(path)

The names below are imported on first use (PEP 562), so that ``import anchortools`` -- and the
command line, which lives in this package -- starts without loading scikit-learn or CasADi.
"""

from __future__ import annotations

import importlib

from .versions import __version__

#: Public name -> the module that defines it (a submodule of this package unless dotted).
_EXPORTS = {
    "ARMS": "regimes",
    "AnchoredPredictor": "predictors",
    "ArmRegime": "regimes",
    "Certificate": "certificate",
    "ConcatLift": "features",
    "Dataset": "dataset_files",
    "Equilibria": "samples",
    "EquilibriumPrior": "anchors",
    "FileFormatError": "persistence",
    "HermiteLift": "features",
    "IdentityLift": "features",
    "NeuralPrior": "anchors",
    "OneStepPrior": "anchors",
    "PrincipalLift": "features",
    "PRESETS": "predictors",
    "Predictor": "estimator",
    "QuadraticLift": "features",
    "Residual": "residual",
    "StateLayout": "fmu_models.layout",
    "TABLE1_PREDICTORS": "predictors",
    "Trajectories": "samples",
    "ZScore": "normalization",
    "generate_dataset": "generation",
    "load_dataset": "dataset_files",
    "load_predictor": "persistence",
    "make_predictor": "predictors",
    "preset_name": "predictors",
    "prior_from_plant": "anchors",
    "ridge_regression": "ridge",
    "rollout_trajectories": "rollouts",
    "save_predictor": "persistence",
}
_SUBMODULES = ("baselines", "metrics", "recording", "reports", "selection", "study", "synthetic", "inputs",
               "plant_diagnostics", "regimes")

__all__ = sorted([*_EXPORTS, "__version__", *_SUBMODULES])


def __getattr__(name: str):
    if name in _EXPORTS:
        module = _EXPORTS[name]
        value = getattr(importlib.import_module(module if "." in module else f".{module}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'anchortools' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return __all__
