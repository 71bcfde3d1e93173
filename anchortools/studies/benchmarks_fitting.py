"""Every fit of the Sec. IV-B benchmarks: K_p by direct encoding, HYBRID (``physics_hybrid``,
selected on validation data, with and without its saturation), K_c in both modes with K_d, and
the template model alone; plus their rollouts.

All predictor construction and fitting of the benchmarks happens here (``fit_hybrid`` for
HYBRID, ``fit_koopman_family`` and ``fit_direct_encoding_prior`` for the Koopman baselines).
"""

from __future__ import annotations

import numpy as np

from anchortools.models.baselines import DirectEncodingKoopman, ResidualKoopman
from anchortools.models.features import HermiteLift
from anchortools.models.anchors import OneStepPrior
from anchortools.models.predictors import make_predictor
from anchortools.core.rollouts import rollout_map
from anchortools.analysis.selection import select_hyperparameters
from anchortools.studies.benchmarks_config import HYBRIDS, HybridGrid
from anchortools.studies.benchmarks_scoring import mark_divergence

__all__ = ["fit_direct_encoding_prior", "fit_hybrid", "fit_hybrid_variants", "fit_koopman_family", "rollout_all"]


def fit_direct_encoding_prior(plant, degree, state_box, input_box, n_samples, dt, seed):
    """K_p by direct encoding of ``plant``'s vector field (Monte Carlo over the box).

    Parameters
    ----------
    plant : fmu_models.ode.ODEPlant
        The template plant (its ``rhs_function()`` and ``param_vector()`` are encoded).
    degree : int
        Degree of the Hermite lift.
    state_box : (float, float)
        Monte Carlo box of every state entry, raw units.
    input_box : (float, float)
        Monte Carlo box of every input entry, raw units.
    n_samples : int
        Monte Carlo sample count.
    dt : float
        Sample period (s).
    seed : int
        Seed of the Monte Carlo samples.

    Returns
    -------
    DirectEncodingKoopman
        Fitted.
    """
    return DirectEncodingKoopman(plant.rhs_function(), plant.param_vector(), lift=HermiteLift(int(degree)),
                                 state_box=tuple(state_box), input_box=tuple(input_box), n_samples=int(n_samples),
                                 dt=dt, random_state=int(seed)).fit()


def fit_hybrid(prior_step, grid: HybridGrid, fit, validation, saturate: bool = True):
    """physics_hybrid with hyper-parameters chosen by one-step validation RMSE (with the grid's
    fixed saturation when ``saturate``, without any for the ablation).

    Parameters
    ----------
    prior_step : casadi.Function
        The template's one-step map ``(x, u) -> x_next``, physical units.
    grid : HybridGrid
        Hyper-parameter grid and fixed saturation.
    fit : Trajectories
        Fit trajectories, physical units.
    validation : Trajectories
        Validation trajectories for the one-step selection.
    saturate : bool, default=True
        Apply ``grid.fixed`` (the saturation); False for the unsaturated ablation.

    Returns
    -------
    predictor : fitted AnchoredPredictor (the physics_hybrid preset) (refitted on ``fit`` with the best parameters)
    log : dict
        Best parameters (without the prior Function), best score and the whole grid.
    """
    sel = select_hyperparameters("physics_hybrid", grid.as_grid(), equilibria=None, train=fit,
                                 validation=validation,
                                 fixed={"anchor__function": prior_step, **(dict(grid.fixed) if saturate else {})})
    if not np.isfinite(sel.best_score):
        raise RuntimeError("HYBRID: every grid point failed to fit (non-finite validation RMSE)")
    predictor = make_predictor("physics_hybrid", **sel.best_params).fit(fit)
    strip = lambda p: {k: v for k, v in p.items() if k != "anchor__function"}  # noqa: E731
    log = {"best_params": strip(sel.best_params), "validation_one_step_rmse": sel.best_score,
           "grid": [{"params": strip(p), "validation_one_step_rmse": s} for p, s in sel.table]}
    return predictor, log


def fit_hybrid_variants(prior_step, grid: HybridGrid, fit, validation):
    """HYBRID with the fixed saturation and the unsaturated ablation: (models, logs) keyed by
    :data:`HYBRIDS`.

    Parameters
    ----------
    prior_step : casadi.Function
        The template's one-step map ``(x, u) -> x_next``, physical units.
    grid : HybridGrid
        Hyper-parameter grid and fixed saturation.
    fit : Trajectories
        Fit trajectories, physical units.
    validation : Trajectories
        Validation trajectories for the one-step selection.

    Returns
    -------
    models : dict
        Key of :data:`HYBRIDS` -> fitted predictor.
    logs : dict
        Key -> selection log of :func:`fit_hybrid`.
    """
    models, logs = {}, {}
    for key, saturate in zip(HYBRIDS, (True, False)):
        models[key], logs[key] = fit_hybrid(prior_step, grid, fit, validation, saturate=saturate)
    return models, logs


def fit_koopman_family(kp, ridges, fit, validation):
    """K_c in both modes on the same split, and K_d, with their logs.

    Parameters
    ----------
    kp : DirectEncodingKoopman
        The fitted K_p (:func:`fit_direct_encoding_prior`).
    ridges : sequence of float
        Ridge values searched by K_c ``paper_described``.
    fit : Trajectories
        Fit trajectories, physical units.
    validation : Trajectories
        Validation trajectories for the one-step selection.

    Returns
    -------
    models : dict  method key -> fitted model with ``rollout(x0, u)``
    log : dict  per mode: gamma, ridge, spectral radii of K_c, K_p, K_d and pair counts
    """
    models, log = {}, {}
    for mode in ("paper_described", "faithful"):
        kwargs = {"ridge": list(ridges)} if mode == "paper_described" else {}
        kc = ResidualKoopman(kp, mode=mode, **kwargs).fit(fit, validation=validation)
        models[f"kc_{mode}"] = kc
        s = kc.summary()
        log[mode] = {k: s[k] for k in ("gamma", "ridge", "spectral_radius_Kc", "spectral_radius_Kp",
                                       "spectral_radius_Kd", "n_fit_pairs", "n_validation_pairs")}
    models["kd"] = models["kc_faithful"].data_model_
    models["kp"] = kp
    return models, log


class PhysicsPriorModel:
    """The template model alone, with a baseline's ``rollout(x0, u)``."""

    def __init__(self, prior_step):
        self.prior = OneStepPrior(prior_step).fit()

    def rollout(self, x0, u):
        return rollout_map(self.prior.predict, np.asarray(x0, float), np.asarray(u, float))


def rollout_all(models: dict, x0, u, bound: float) -> dict:
    """Every model's rollout (n, T + 1, n_x), failed from the first step with |x| >= bound.

    Parameters
    ----------
    models : dict
        Method key -> model with ``rollout(x0, u)``.
    x0 : array (n, n_x)
        Initial states, physical units.
    u : array (n, T, n_u)
        Inputs, physical units.
    bound : float
        Divergence bound on the state norm.

    Returns
    -------
    dict
        Method key -> array (n, T + 1, n_x), NaN from the first diverged step on.
    """
    return {k: mark_divergence(m.rollout(x0, u), bound) for k, m in models.items()}
