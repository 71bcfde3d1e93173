"""A certified anchored predictor beside Table I and the baselines (issue 16), on one data set.

The family: :class:`~anchortools.AnchoredPredictor` with an equilibrium anchor (linear, as in
HYBRID, or neural, as in NEURAL HYBRID), a linear residual without saturation (so that the map is
affine in the state and :func:`~anchortools.analysis.lyapunov.lyapunov_certificate` applies) and the
default-off training options of issue 16.

Protocol (the candidates are fixed in :class:`CertifiedGrid` before any test score is seen):

1. the training trajectories are split as in the study (``StudyConfig.validation_fraction`` and
   ``seed``);
2. every candidate (anchor x multi-step training x ridge weight) is fitted on the fit part and
   scored by its open-loop **rollout** RMSE on the validation part; its Lyapunov certificate is
   computed on that fit;
3. the chosen one is the best-scoring candidate whose certificate holds (stability by selection:
   an uncertified candidate is never chosen); it is refitted on all training trajectories and
   its certificate checked again (if the refit fails it, the next candidate is taken);
4. the test set scores the chosen predictor only, next to every Table I predictor and baseline
   of the same data set;
5. an ablation changes one option of the chosen configuration at a time (equilibrium rows, reduced
   coordinates, stability enforcement, multi-step training, the anchor) and reports the validation
   score, the certificate and, for information only, the test score of each variant.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from anchortools.analysis.lyapunov import lyapunov_certificate
from anchortools.core.metrics import score_rollouts
from anchortools.models.predictors import make_predictor
from anchortools.core.rollouts import rollout_trajectories
from anchortools.analysis.selection import rollout_rmse
from anchortools.analysis.study import StudyConfig, memory_params

__all__ = ["CertifiedGrid", "beats", "run_certified"]

#: Settings every candidate shares: the paper's beta and input saturation, no state or residual
#: saturation (the certificate needs the map affine in the state).
COMMON = {"beta": 0.5, "clip_u": 8.0, "clip_x": None, "residual__clip": None}
#: Fixed anchor settings per preset (HYBRID's lambda_P).
ANCHOR = {"hybrid": {"anchor__alpha": 1e-3}, "neural_hybrid": {}}
#: The ablation: issue 16's option -> the change applied to the chosen configuration.
ABLATIONS = {
    "1 equilibrium rows (D2 weight 1)": {"equilibrium_weight": 1.0},
    "2 reduced coordinates (rank 40)": {"residual__rank": 40},
    "3 stability enforced (condition 11)": {"enforce_stability": True},
}


@dataclass(frozen=True)
class CertifiedGrid:
    """The candidates of the certified predictor.

    Parameters
    ----------
    presets : tuple of str
        Anchored presets with a residual: ``"hybrid"`` (linear anchor), ``"neural_hybrid"``.
    multistep : tuple of (int, int or None)
        ``(multistep_iterations, multistep_horizon)`` pairs; ``(0, None)`` is one-step training.
    alphas : tuple of float
        Residual ridge weights.
    """

    presets: tuple = ("hybrid", "neural_hybrid")
    multistep: tuple = ((0, None), (4, 50), (8, 50))
    alphas: tuple = (10.0, 100.0)

    def candidates(self) -> list[tuple[str, dict]]:
        """(preset, parameters) of every candidate, in a fixed order."""
        out = []
        for preset in self.presets:
            for iterations, horizon in self.multistep:
                for alpha in self.alphas:
                    params = {**COMMON, **ANCHOR[preset], "residual__alpha": float(alpha)}
                    if iterations:
                        params.update(multistep_iterations=int(iterations), multistep_horizon=int(horizon))
                    out.append((preset, params))
        return out


def _certify(predictor) -> dict:
    try:
        return lyapunov_certificate(predictor).to_dict()
    except ValueError as exc:  # not affine (e.g. a nonlinear lift): no certificate
        return {"lyapunov_holds": False, "refused": str(exc)}


def _fit(preset, params, train, equilibria, memory):
    return make_predictor(preset, **params, **memory_params(preset, memory)).fit(train, equilibria)


def _evaluate(preset, params, fit, val, equilibria, study, mlp) -> dict:
    t0 = time.perf_counter()
    full = {**params, **(mlp if preset.startswith("neural") else {})}
    try:
        p = _fit(preset, full, fit, equilibria, study.memory)
        score, cert = rollout_rmse(p, val), _certify(p)
    except (ValueError, np.linalg.LinAlgError) as exc:
        score, cert = float("inf"), {"lyapunov_holds": False, "refused": str(exc)}
    return {"preset": preset, "params": full, "validation_rollout_rmse": float(score) if np.isfinite(score) else None,
            "certified": bool(cert.get("lyapunov_holds")), "certificate": cert, "seconds": time.perf_counter() - t0}


def _variant(chosen: dict, change: dict) -> tuple[str, dict]:
    return chosen["preset"], {**chosen["params"], **change}


def _ablation_changes(chosen: dict) -> dict:
    """Issue 16's options 1-4 and the anchor, each changed alone from the chosen configuration."""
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
    changes[f"anchor: {other}"] = (other, {**kept, **ANCHOR[other]})
    return changes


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
        say(f"certified candidate {len(rows)}: {preset} {params.get('multistep_iterations', 0)}x"
            f"{params.get('multistep_horizon')} alpha {params['residual__alpha']}: validation "
            f"{r['validation_rollout_rmse']}, certified {r['certified']}")
    eligible = sorted((r for r in rows if r["certified"] and r["validation_rollout_rmse"] is not None),
                      key=lambda r: r["validation_rollout_rmse"])
    results = {"candidates": rows, "chosen": None, "rejected_after_refit": []}
    chosen = final = None
    for r in eligible:
        final = _fit(r["preset"], r["params"], ds.train, eq, study.memory)
        cert = _certify(final)
        if cert.get("lyapunov_holds"):
            chosen = r
            break
        results["rejected_after_refit"].append({"preset": r["preset"], "params": r["params"], "certificate": cert})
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
        "prop1": final.certificate().to_dict(),
    })
    ablation = {}
    for name, (preset, params) in _ablation_changes(chosen).items():
        say(f"certified ablation: {name}")
        row = _evaluate(preset, params, fit, val, eq, study, {})
        try:  # the test score of a variant is for information only: it chooses nothing
            p = _fit(preset, params, ds.train, eq, study.memory)
            row["test"] = score_rollouts(ds.test.x, rollout_trajectories(p, ds.test), ds.layout, std, final.eps)
        except (ValueError, np.linalg.LinAlgError) as exc:
            row["test"] = {"refused": str(exc)}
        ablation[name] = row
    results["ablation"] = ablation
    results["seconds"] = time.perf_counter() - t0
    return results, pred
