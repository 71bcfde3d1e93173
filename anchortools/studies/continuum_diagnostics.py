"""Diagnostics of the continuum-arm study that explain its numbers (issue: the paper's regime).

* :func:`dominant_modes`: the largest eigenvalues of each predictor's one-step map, linearised
  at the training mean (exact for the affine predictors with saturations inactive), as
  modulus, frequency and damping ratio: a learned mode that the arm does not have shows up here.
* :func:`win_rates`: per test trajectory, which of two predictors has the lower backbone RMSE.
* :func:`selection_modes`: RESIDUAL and HYBRID with the paper's fixed setting, with one-step
  validation selection (the paper's protocol) and with rollout validation selection, each
  fitted on all training trajectories and scored on the OOD test set.
* :func:`residual_forms`: RESIDUAL in the paper's form (Eq. 13, target ``x_{k+1} - x_k``) and in
  the authors' code's form (``x_{k+1}`` regressed directly), with the same hyper-parameters.
* :func:`authors_code`: the two remaining differences from the authors' released code, each
  measured: the unpenalised intercept of the ridge fits (their code has none) and their
  scoring of the direct RESIDUAL rollout (the unclipped state fed forward, the prediction
  stored and scored clipped at +/-8 normalised units), reproduced as a diagnostic only.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from anchortools.core.metrics import backbone_error_over_time, score_rollouts, win_rate
from anchortools.models.predictors import make_predictor
from anchortools.core.files import json_safe
from anchortools.core.rollouts import rollout_trajectories
from anchortools.analysis.selection import select_hyperparameters

__all__ = [
    "SELECTION_PREDICTORS",
    "authors_code",
    "authors_scoring_clip",
    "dominant_modes",
    "per_trajectory_backbone_rmse",
    "residual_forms",
    "selection_modes",
    "win_rates",
]

#: Predictors whose hyper-parameters the three selection modes compare.
SELECTION_PREDICTORS = ("residual", "hybrid")


def dominant_modes(predictor, n_modes: int = 6) -> list[dict]:
    """The ``n_modes`` eigenvalues of largest modulus of the Jacobian d x_{k+1} / d x_k of the
    predictor's one-step map at the training mean (x = mean state, u = mean input).

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted; needs ``casadi(x, u)``, ``x_scaler_``, ``u_scaler_`` and ``dt_`` (s).
    n_modes : int, default=6
        How many eigenvalues to return (complex pairs count twice; only the one with
        non-negative imaginary part is listed).

    Returns
    -------
    list of dict
        Per eigenvalue: ``modulus``, ``frequency_hz`` (|arg lambda| / (2 pi dt)), ``damping_ratio``
        (of the continuous-time pole ln(lambda) / dt), sorted by decreasing modulus.
    """
    n_x, n_u = predictor.n_x_, predictor.n_u_
    x, u = ca.SX.sym("x", n_x), ca.SX.sym("u", n_u)
    jac = ca.Function("step_jacobian", [x, u], [ca.jacobian(predictor.casadi(x, u), x)])
    a = np.asarray(jac(predictor.x_scaler_.mean_, predictor.u_scaler_.mean_))
    lam = np.linalg.eigvals(a)
    lam = lam[lam.imag >= 0]
    lam = lam[np.argsort(-np.abs(lam))][:n_modes]
    out = []
    for value in lam:
        s = np.log(value + 0j) / predictor.dt_ if value != 0 else complex(-np.inf, 0)
        out.append({"modulus": float(abs(value)), "frequency_hz": float(abs(s.imag) / (2 * np.pi)),
                    "damping_ratio": float(-s.real / abs(s)) if np.isfinite(s.real) and abs(s) > 0 else 1.0})
    return out


def per_trajectory_backbone_rmse(x_true, x_pred, layout) -> np.ndarray:
    """Backbone RMSE (cm) of each trajectory over its whole horizon; NaN where the rollout failed.

    Parameters
    ----------
    x_true, x_pred : arrays (n, T, n_x), physical units
    layout : StateLayout

    Returns
    -------
    array (n,)
    """
    e = backbone_error_over_time(x_true, x_pred, layout)
    return np.sqrt(np.mean(e**2, axis=1))


def win_rates(test, predictions: dict, pairs=(("hybrid", "equilibrium_prior"), ("hybrid", "residual"))) -> dict:
    """Share of test trajectories on which the first predictor of each pair has the lower
    backbone RMSE (a failed rollout loses).

    Parameters
    ----------
    test : Trajectories
        The test trajectories.
    predictions : dict of name -> array (n, T, n_x)
    pairs : sequence of (name, name)

    Returns
    -------
    dict
        ``"<a>_vs_<b>"`` -> {"win_rate", "wins", "n"}.
    """
    out = {}
    for a, b in pairs:
        if a not in predictions or b not in predictions:
            continue
        ra = np.nan_to_num(per_trajectory_backbone_rmse(test.x, predictions[a], test.layout), nan=np.inf)
        rb = np.nan_to_num(per_trajectory_backbone_rmse(test.x, predictions[b], test.layout), nan=np.inf)
        out[f"{a}_vs_{b}"] = {"win_rate": win_rate(ra, rb), "wins": int(np.sum(ra < rb)), "n": int(ra.size)}
    return out


def selection_modes(equilibria, train, test, study, fixed_params: dict, one_step: dict) -> dict:
    """RESIDUAL and HYBRID under three ways of setting their hyper-parameters.

    Parameters
    ----------
    equilibria, train, test : Equilibria, Trajectories, Trajectories
    study : StudyConfig
        Its grids, fixed parameters, validation fraction and seed (the same split as the main study).
    fixed_params : dict
        The paper's fixed setting (e.g. lambda_R = 1, clip_r = 2), per predictor name.
    one_step : dict
        The main study's one-step selection, per predictor name (``{"best_params": ...}``).

    Returns
    -------
    dict
        predictor -> mode (``paper_fixed``, ``one_step``, ``rollout``) -> {"params", OOD scores}.
    """
    fit, val = train.split([1 - study.validation_fraction, study.validation_fraction], seed=study.seed)
    out = {}
    for name in SELECTION_PREDICTORS:
        if name not in one_step:
            continue
        rollout_sel = select_hyperparameters(name, study.grids[name], equilibria=equilibria, train=fit, validation=val,
                                             fixed=study.fixed[name], criterion="rollout")
        modes = {"paper_fixed": fixed_params[name], "one_step": one_step[name]["best_params"],
                 "rollout": rollout_sel.best_params}
        out[name] = {}
        for mode, params in modes.items():
            p = make_predictor(name, **params).fit(train, equilibria)
            pred = rollout_trajectories(p, test)
            out[name][mode] = {"params": json_safe(params),
                               **score_rollouts(test.x, pred, test.layout, p.x_scaler_.std_, p.eps)}
        out[name]["rollout"]["validation_table"] = rollout_sel.to_dict()["table"]
    return out


def residual_forms(train, test, settings: dict) -> dict:
    """RESIDUAL with ``residual__form`` ``"increment"`` (the paper's Eq. 13, Table I's RESIDUAL
    here) and ``"direct"`` (the authors' code: ``x_{k+1}`` regressed on ``[x_k; u_k]``), for each
    setting, fitted on all training trajectories and scored on the test set.

    Parameters
    ----------
    train, test : Trajectories
    settings : dict
        Setting name -> RESIDUAL parameters (e.g. the paper's fixed ones, the selected ones).

    Returns
    -------
    dict
        setting -> form -> OOD scores.
    """
    out = {}
    for setting, params in settings.items():
        out[setting] = {}
        for form in ("increment", "direct"):
            p = make_predictor("residual", **{**params, "residual__form": form}).fit(train)
            pred = rollout_trajectories(p, test)
            out[setting][form] = score_rollouts(test.x, pred, test.layout, p.x_scaler_.std_, p.eps)
    return out


def authors_scoring_clip(predictor, test, bound: float = 8.0) -> np.ndarray:
    """The authors' ``rollout_direct`` scoring, reproduced: the state is fed forward unclipped
    (``predictor`` fitted with ``clip_x=None``), and the stored prediction is clipped at
    ``+/- bound`` in normalised units before it is scored. A diagnostic, never the default: the
    clip hides how far a drifting rollout has gone.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted, with ``clip_x=None``.
    test : Trajectories
    bound : float, default 8.0
        The clip, normalised units (their ``clip_x``).

    Returns
    -------
    array (n, T, n_x)
        The clipped predictions, physical units.
    """
    pred = rollout_trajectories(predictor, test)
    scaler = predictor.x_scaler_
    z = scaler.transform(pred.reshape(-1, pred.shape[-1]))
    return scaler.inverse_transform(np.clip(z, -bound, bound)).reshape(pred.shape)


def authors_code(equilibria, train, test, fixed_params: dict) -> dict:
    """The two differences from the authors' code that remain once the form and the settings
    match (issue 23), each on the OOD test set with the paper's fixed setting, fitted on all
    training trajectories.

    Parameters
    ----------
    equilibria, train, test : Equilibria, Trajectories, Trajectories
    fixed_params : dict
        The paper's fixed setting per predictor (``"residual"``, ``"hybrid"``; the anchor of
        EQUILIBRIUM PRIOR takes HYBRID's beta, ``anchor__alpha`` and saturations).

    Returns
    -------
    dict
        ``intercepts``: predictor (``equilibrium_prior``, ``hybrid``, ``residual_direct``) ->
        ``{"with": scores, "without": scores}``; ``scoring_clip``: the direct RESIDUAL as
        theirs (intercepts off, no residual clip) scored as here (clipped state fed forward,
        ``clip_x = 8``), as their code does (:func:`authors_scoring_clip`) and unclipped.
    """
    hybrid = dict(fixed_params["hybrid"])
    prior = {k: v for k, v in hybrid.items() if k in ("beta", "anchor__alpha", "clip_x", "clip_u")}
    # the authors' direct RESIDUAL feeds its regression output forward unsaturated: no clip_r
    direct = {**fixed_params["residual"], "residual__form": "direct", "residual__clip": None}
    settings = {
        "equilibrium_prior": (prior, {"anchor__fit_intercept": False}),
        "hybrid": (hybrid, {"anchor__fit_intercept": False, "residual__fit_intercept": False}),
        "residual_direct": (direct, {"residual__fit_intercept": False}),
    }
    intercepts = {}
    for label, (params, off) in settings.items():
        name = "residual" if label == "residual_direct" else label
        intercepts[label] = {}
        for case, extra in (("with", {}), ("without", off)):
            p = make_predictor(name, **params, **extra).fit(train, equilibria)
            pred = rollout_trajectories(p, test)
            intercepts[label][case] = {"params": json_safe({**params, **extra}),
                                       **score_rollouts(test.x, pred, test.layout, p.x_scaler_.std_, p.eps)}
    theirs = {**direct, "residual__fit_intercept": False}
    ours = make_predictor("residual", **theirs).fit(train)
    unclipped = make_predictor("residual", **{**theirs, "clip_x": None}).fit(train)
    clip = float(theirs.get("clip_x") or 8.0)
    scoring = {
        "bound": clip,
        "ours": score_rollouts(test.x, rollout_trajectories(ours, test), test.layout, ours.x_scaler_.std_, ours.eps),
        "authors": score_rollouts(test.x, authors_scoring_clip(unclipped, test, clip), test.layout,
                                  unclipped.x_scaler_.std_, unclipped.eps),
        "unclipped": score_rollouts(test.x, rollout_trajectories(unclipped, test), test.layout,
                                    unclipped.x_scaler_.std_, unclipped.eps),
    }
    return {"intercepts": intercepts, "scoring_clip": scoring}
