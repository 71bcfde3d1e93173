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

from anchortools.versions import __version__

#: Public name -> the module that defines it (a submodule of this package unless under fmu_models).
_EXPORTS = {
    "ARMS": "studies.regimes",
    "AnchoredPredictor": "models.predictors",
    "ArmRegime": "studies.regimes",
    "Certificate": "models.certificate",
    "ConcatLift": "models.features",
    "Dataset": "data.dataset_files",
    "Equilibria": "core.samples",
    "EquilibriumPrior": "models.anchors",
    "FileFormatError": "io.persistence",
    "HermiteLift": "models.features",
    "IdentityLift": "models.features",
    "LATENT_PRESETS": "models.predictors",
    "LatentAnchoredPredictor": "models.latent",
    "LatentStateFilter": "models.latent",
    "NeuralPrior": "models.anchors",
    "OneStepPrior": "models.anchors",
    "PrincipalLift": "models.features",
    "PRESETS": "models.predictors",
    "Predictor": "core.estimator",
    "QuadraticLift": "models.features",
    "Residual": "models.residual",
    "StateLayout": "fmu_models.layout",
    "TABLE1_PREDICTORS": "models.predictors",
    "Trajectories": "core.samples",
    "ZScore": "core.normalization",
    "generate_dataset": "data.generation",
    "load_dataset": "data.dataset_files",
    "load_predictor": "io.persistence",
    "make_predictor": "models.predictors",
    "preset_name": "models.predictors",
    "prior_from_plant": "models.anchors",
    "ridge_regression": "models.ridge",
    "rollout_trajectories": "core.rollouts",
    "save_predictor": "io.persistence",
}
#: Modules reachable as attributes under their short names (``anchortools.metrics``, ...).
_SUBMODULES = {
    "baselines": "models.baselines",
    "inputs": "data.inputs",
    "metrics": "core.metrics",
    "plant_diagnostics": "studies.plant_diagnostics",
    "recording": "io.recording",
    "regimes": "studies.regimes",
    "reports": "io.reports",
    "selection": "analysis.selection",
    "study": "analysis.study",
    "synthetic": "studies.synthetic",
}

__all__ = sorted([*_EXPORTS, "__version__", *_SUBMODULES])


def __getattr__(name: str):
    if name in _EXPORTS:
        module = _EXPORTS[name]
        value = getattr(importlib.import_module(module if module.startswith("fmu_models.") else f".{module}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{_SUBMODULES[name]}", __name__)
    else:
        raise AttributeError(f"module 'anchortools' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return __all__
