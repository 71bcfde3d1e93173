"""A certified anchored predictor beside Table I and the baselines (issue 16), on one data set.

The family: :class:`~anchortools.AnchoredPredictor` with an equilibrium anchor (linear, as in
HYBRID, or neural, as in NEURAL HYBRID), a linear residual without saturation (so that the map is
affine in the state and :func:`~anchortools.analysis.lyapunov.lyapunov_certificate` applies), the
default-off training options of issue 16 and memory of past samples; and, where the grid has them,
:class:`~anchortools.models.latent.LatentAnchoredPredictor` (certified on its joint state).

Protocol (the candidates are fixed in :class:`CertifiedGrid` before any test score is seen):

1. the training trajectories are split as in the study (``StudyConfig.validation_fraction`` and
   ``seed``);
2. every candidate (:meth:`CertifiedGrid.candidates`: anchor and its lift, pull, history,
   training mode, ridge weight; latent-state settings) is fitted on the fit part and
   scored by its open-loop **rollout** RMSE on the validation part; its Lyapunov certificate is
   computed on that fit;
3. the chosen one is the best-scoring candidate whose certificate holds (stability by selection:
   an uncertified candidate is never chosen); it is refitted on all training trajectories and
   its certificate checked again (if the refit fails it, the next candidate is taken);
4. the test set scores the chosen predictor only, next to every Table I predictor and baseline
   of the same data set;
5. an ablation changes one option of the chosen configuration at a time (equilibrium rows, reduced
   coordinates, stability enforcement, multi-step training, the anchor; for a latent-state choice
   its order and its anchor) and reports the validation score, the certificate and, for
   information only, the test score of each variant;
6. the gain of memory: per history length of the grid (``CertifiedGrid.histories``) and for the
   latent-state candidates, the best certified candidate, its validation and its test score.
"""

from __future__ import annotations

import time

import numpy as np

from anchortools.analysis.certified import (ANCHOR, CertifiedGrid, candidate_label, choose_certified, evaluate_candidate,
                                            fit_candidate)
from anchortools.analysis.study import StudyConfig
from anchortools.core.metrics import score_rollouts
from anchortools.core.rollouts import rollout_trajectories
from anchortools.models.predictors import LATENT_PRESETS

__all__ = ["CertifiedGrid", "beats", "run_certified"]

#: The ablation: issue 16's option -> the change applied to the chosen configuration.
ABLATIONS = {
    "1 equilibrium rows (D2 weight 1)": {"equilibrium_weight": 1.0},
    "2 reduced coordinates (rank 40)": {"residual__rank": 40},
    "3 stability enforced (condition 11)": {"enforce_stability": True},
}


def _with_mlp(preset: str, params: dict, mlp: dict) -> dict:
    """``params`` with the study's MLP settings for a preset with a neural anchor."""
    return {**params, **(mlp if "neural" in preset else {})}


def _evaluate(preset, params, fit, val, equilibria, study, mlp) -> dict:
    return evaluate_candidate(preset, _with_mlp(preset, params, mlp), fit, val, equilibria, study.memory)


def _variant(chosen: dict, change: dict) -> tuple[str, dict]:
    return chosen["preset"], {**chosen["params"], **change}


def _latent_changes(chosen: dict) -> dict:
    """From a latent choice: its order halved (when at least 2) and doubled (with twice the
    projection's block rows, when given, so that the order still fits them), and the other anchor."""
    params, preset = chosen["params"], chosen["preset"]
    order = params["order"]
    other = "latent_hybrid" if preset == "latent_neural_hybrid" else "latent_neural_hybrid"
    changes = {}
    if order >= 2:
        changes[f"latent order {order // 2}"] = (preset, {**params, "order": order // 2})
    double = {**params, "order": 2 * order}
    if params.get("block_rows"):
        double["block_rows"] = 2 * params["block_rows"]
    changes[f"latent order {2 * order}"] = (preset, double)
    changes[f"anchor: {other}"] = (other, {k: v for k, v in params.items() if not k.startswith("anchor__")})
    return changes


def _ablation_changes(chosen: dict) -> dict:
    """Issue 16's options 1-4 and the anchor, each changed alone from the chosen configuration
    (for a latent-state choice: its order and its anchor)."""
    if chosen["preset"] in LATENT_PRESETS:
        return _latent_changes(chosen)
    params = chosen["params"]
    changes = {name: (chosen["preset"], {**params, **c}) for name, c in ABLATIONS.items()}
    if params.get("multistep_iterations"):
        drop = {k: v for k, v in params.items() if k not in ("multistep_iterations", "multistep_horizon")}
        changes["4 one-step training (no multi-step)"] = (chosen["preset"], drop)
    else:
        changes["4 multi-step training (4 x 50)"] = _variant(chosen, {"multistep_iterations": 4,
                                                                      "multistep_horizon": 50})
    other = "hybrid" if chosen["preset"] == "neural_hybrid" else "neural_hybrid"
    kept = {k: v for k, v in params.items() if not k.startswith("anchor__")}
    changes[f"anchor: {other}"] = (other, {**kept, **ANCHOR.get(other, {})})
    return changes


def _memory_kind(row: dict) -> str:
    """``"latent"`` for a latent-state candidate, else its history length as a string."""
    return "latent" if row["preset"] in LATENT_PRESETS else str(row["params"].get("history", 0))


def _memory_rows(rows: list, ds, eq, study, std, eps, overall: dict, overall_test: dict) -> dict:
    """The gain of memory on the same data: per history length of the grid (and for the
    latent-state candidates), the best certified candidate (by validation), its validation
    score and its test score. The group of the overall choice ``overall`` (a row of ``rows``)
    has it as its best too (every row that validated better was uncertified or failed its
    refit), so its refit and test score ``overall_test`` are reused, not computed again."""
    out = {}
    kinds = sorted({_memory_kind(r) for r in rows}, key=lambda k: (k == "latent", int(k) if k.isdigit() else 0))
    for h in kinds:
        same = [r for r in rows if _memory_kind(r) == h]
        if any(r is overall for r in same):
            chosen, test = overall, overall_test
        else:
            chosen, final, _, _ = choose_certified(same, ds.train, eq, study.memory)
            if chosen is None:
                out[h] = {"chosen": None}
                continue
            test = score_rollouts(ds.test.x, rollout_trajectories(final, ds.test), ds.layout, std, eps)
        out[h] = {"chosen": {"preset": chosen["preset"], "params": chosen["params"]},
                  "validation_rollout_rmse": chosen["validation_rollout_rmse"], "test": test}
    return out


def beats(row: dict, others: dict, keys=("backbone_rmse_cm", "tip_rmse_cm")) -> dict:
    """Whether ``row`` has lower figures than every one of ``others`` (a failed or missing
    figure of another model counts as beaten; a failed one of ``row`` beats nothing).

    Parameters
    ----------
    row : dict
        Scores of the new predictor (:func:`~anchortools.core.metrics.score_rollouts`).
    others : dict of name -> scores
    keys : tuple of str
        The figures compared.

    Returns
    -------
    dict
        ``{"all": bool, "not_beaten": [names], "completion": row's completion rate}``.
    """
    def value(scores, key):
        v = scores.get(key) if isinstance(scores, dict) else None
        return float(v) if isinstance(v, (int, float)) and np.isfinite(v) else np.inf

    complete = float(row.get("completion_rate", 0.0)) == 1.0
    not_beaten = sorted(name for name, s in others.items() if not complete or
                        any(value(row, k) >= value(s, k) for k in keys))
    return {"all": bool(complete and not not_beaten), "not_beaten": not_beaten,
            "completion": row.get("completion_rate")}


def run_certified(ds, study: StudyConfig, grid: CertifiedGrid, mlp: dict, progress=None) -> tuple[dict, np.ndarray]:
    """The protocol of the module docstring on one data set.

    Parameters
    ----------
    ds : Dataset
    study : StudyConfig
        The Table I protocol (its split, seed and neural-anchor memory are reused).
    grid : CertifiedGrid
    mlp : dict
        The neural anchors' MLP settings (as for Table I).
    progress : callable (str) -> None, optional

    Returns
    -------
    results : dict
        ``candidates`` (validation score, certificate, seconds), ``chosen`` (preset, parameters,
        validation score), ``test`` (:func:`~anchortools.core.metrics.score_rollouts` of the refit),
        ``certificate`` (Lyapunov) and ``prop1`` (condition (11)) of the refit, ``ablation``
        (per option: validation score, certificate, test backbone/tip), ``seconds``; or, when
        no candidate is certified, ``chosen`` None.
    predictions : array (n_test, T, n_x) or None
        Test rollouts of the chosen predictor.
    """
    t0 = time.perf_counter()
    fit, val = ds.train.split([1 - study.validation_fraction, study.validation_fraction], seed=study.seed)
    eq = ds.equilibria
    say = progress or (lambda m: None)
    rows = []
    for preset, params in grid.candidates():
        rows.append(_evaluate(preset, params, fit, val, eq, study, mlp))
        r = rows[-1]
        say(f"certified candidate {len(rows)}: {candidate_label(preset, params)}: validation "
            f"{r['validation_rollout_rmse']}, certified {r['certified']}")
    chosen, final, cert, rejected = choose_certified(rows, ds.train, eq, study.memory)
    results = {"candidates": rows, "chosen": None, "rejected_after_refit": rejected}
    if chosen is None:
        results["seconds"] = time.perf_counter() - t0
        return results, None
    pred = rollout_trajectories(final, ds.test)
    std = final.x_scaler_.std_
    results.update({
        "chosen": {"preset": chosen["preset"], "params": chosen["params"],
                   "validation_rollout_rmse": chosen["validation_rollout_rmse"]},
        "test": score_rollouts(ds.test.x, pred, ds.layout, std, final.eps),
        "certificate": cert,
        "prop1": None if final.has_memory else final.certificate().to_dict(),  # Prop. 1 is memoryless
    })
    ablation = {}
    for name, (preset, params) in _ablation_changes(chosen).items():
        say(f"certified ablation: {name}")
        row = _evaluate(preset, params, fit, val, eq, study, mlp)
        try:  # the test score of a variant is for information only: it chooses nothing
            p = fit_candidate(preset, _with_mlp(preset, params, mlp), ds.train, eq, study.memory)
            row["test"] = score_rollouts(ds.test.x, rollout_trajectories(p, ds.test), ds.layout, std, final.eps)
        except (ValueError, np.linalg.LinAlgError) as exc:
            row["test"] = {"refused": str(exc)}
        ablation[name] = row
    results["ablation"] = ablation
    results["memory"] = _memory_rows(rows, ds, eq, study, std, final.eps, chosen, results["test"])
    results["seconds"] = time.perf_counter() - t0
    return results, pred
