"""Scores of the Sec. IV-B benchmarks: divergence marking, paired (HYBRID vs a baseline) and
solo scores of rollouts.

Rollouts and truth are arrays (n_trials, T + 1, n_x) in raw state units; a failed rollout is
NaN from its first failed step on.
"""

from __future__ import annotations

import numpy as np

from anchortools.core.metrics import catastrophic_rate, shared_prefix_rmse, stable_subset_rmse, win_rate
from anchortools.core.rollouts import first_failure
from anchortools.studies.benchmarks_config import BASELINES, HYBRIDS

__all__ = ["mark_divergence", "mean_euclidean_error", "paired_scores", "all_pairs", "solo_scores",
           "saturated_trials", "score_all_solo"]


def mark_divergence(x_pred: np.ndarray, bound: float) -> np.ndarray:
    """Copy of a rollout (n, T, n_x) that is NaN from the first step whose state norm is >= bound.

    Parameters
    ----------
    x_pred : array (n, T, n_x)
        Rollouts, raw units; not modified.
    bound : float
        Divergence bound on the Euclidean state norm (non-finite states also count).

    Returns
    -------
    array (n, T, n_x)
    """
    out = np.array(x_pred, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~(np.linalg.norm(out, axis=2) < bound)
    first = np.where(bad.any(axis=1), bad.argmax(axis=1), out.shape[1])
    for i, k in enumerate(first):
        out[i, k:] = np.nan
    return out


def mean_euclidean_error(x_true, x_pred) -> np.ndarray:
    """[17]'s metric ``mean_t |x_hat_t - x_t|`` per trajectory (NaN when the rollout failed).

    Parameters
    ----------
    x_true : array (n, T + 1, n_x)
        Clean true states, raw units.
    x_pred : array (n, T + 1, n_x)
        Rollouts, raw units, NaN after a failure.

    Returns
    -------
    array (n,)
        Raw units.
    """
    return np.mean(np.linalg.norm(x_pred - x_true, axis=2), axis=1)


def paired_scores(x_true, pred_hybrid, pred_baseline, threshold: float) -> dict:
    """Table II figures of HYBRID against one baseline on identical x0 and forcing.

    Parameters
    ----------
    x_true, pred_hybrid, pred_baseline : arrays (n, T, n_x)
        Clean truth and the two rollouts (NaN after failure).
    threshold : float
        Catastrophic shared-prefix RMSE.

    Returns
    -------
    dict with, per side (``hybrid``, ``baseline``): completion and catastrophic rates, median
    and mean shared-prefix RMSE, win rate, stable-subset mean RMSE, per-trial RMSEs, completion
    flags, [17]'s mean Euclidean error (over completed trials); plus ``stable_n``, ``k_common``.
    """
    rmse, k_common = shared_prefix_rmse(x_true, [pred_hybrid, pred_baseline])
    stable, stable_n = stable_subset_rmse(x_true, [pred_hybrid, pred_baseline])
    out = {"stable_n": stable_n, "n": int(x_true.shape[0]), "k_common": k_common.tolist()}
    for side, pred, r, other in (("hybrid", pred_hybrid, rmse[0], rmse[1]),
                                 ("baseline", pred_baseline, rmse[1], rmse[0])):
        completed = first_failure(pred) == pred.shape[1]
        mee = mean_euclidean_error(x_true, pred)
        out[side] = {
            "completion_rate": float(completed.mean()),
            "catastrophic_rate": catastrophic_rate(r, completed, threshold),
            "n_catastrophic": int(np.sum(~completed | ~(r <= threshold))),
            "median_rmse": float(np.median(r)),
            "mean_rmse": float(np.mean(r)),
            "win_rate": win_rate(r, other),
            "stable_rmse": float(stable[0 if side == "hybrid" else 1]),
            "mean_euclidean_error_completed": float(np.mean(mee[completed])) if completed.any() else float("nan"),
            "rmse": r.tolist(),
            "completed": completed.tolist(),
        }
    return out


def all_pairs(x_true, preds: dict, threshold: float) -> dict:
    """``pairs[h][b]``: :func:`paired_scores` of every HYBRID variant h against every baseline b.

    Parameters
    ----------
    x_true : array (n, T + 1, n_x)
        Clean true states, raw units.
    preds : dict of str to array (n, T + 1, n_x)
        Rollouts per method key (every key of :data:`HYBRIDS` and :data:`BASELINES`).
    threshold : float
        Catastrophic shared-prefix RMSE.

    Returns
    -------
    dict of dict
    """
    return {h: {b: paired_scores(x_true, preds[h], preds[b], threshold) for b in BASELINES} for h in HYBRIDS}


def solo_scores(x_true, pred, threshold: float) -> dict:
    """Completion, catastrophic rate (own full horizon) and RMSE of one method alone.

    Parameters
    ----------
    x_true : array (n, T + 1, n_x)
        Clean true states, raw units.
    pred : array (n, T + 1, n_x)
        The method's rollouts, NaN after a failure.
    threshold : float
        RMSE above which (or NaN) a trial is catastrophic.

    Returns
    -------
    dict
        ``completion_rate``, ``n_catastrophic``, ``catastrophic_rate``,
        ``median_rmse_completed`` and per-trial ``rmse``.
    """
    completed = first_failure(pred) == pred.shape[1]
    with np.errstate(invalid="ignore"):
        r = np.sqrt(np.mean(np.sum((pred - x_true) ** 2, axis=2) / x_true.shape[2], axis=1))
    bad = ~completed | ~(r <= threshold)
    return {"completion_rate": float(completed.mean()), "n_catastrophic": int(bad.sum()),
            "catastrophic_rate": float(bad.mean()),
            "median_rmse_completed": float(np.median(r[completed])) if completed.any() else float("nan"),
            "rmse": r.tolist()}


def saturated_trials(model, pred) -> np.ndarray:
    """Trials (bool (n,)) on which a HYBRID rollout touched its normalised state bound clip_x:
    bounded by construction there, but not a prediction any more.

    Parameters
    ----------
    model : AnchoredPredictor or other model
        The fitted model; without a ``clip_x`` (or with None) no trial is saturated.
    pred : array (n, T + 1, n_x)
        Its rollouts, raw units.

    Returns
    -------
    bool array (n,)
    """
    clip = getattr(model, "clip_x", None)
    if clip is None:
        return np.zeros(pred.shape[0], bool)
    xs = model.x_scaler_.transform(pred.reshape(-1, pred.shape[2])).reshape(pred.shape)
    with np.errstate(invalid="ignore"):
        return np.any(np.abs(xs) >= float(clip) * (1 - 1e-9), axis=(1, 2))


def score_all_solo(truth, preds: dict, models: dict, threshold: float) -> dict:
    """:func:`solo_scores` of every method; HYBRID variants also count their saturated trials.

    Parameters
    ----------
    truth : array (n, T + 1, n_x)
        Clean true states, raw units.
    preds : dict of str to array (n, T + 1, n_x)
        Rollouts per method key.
    models : dict
        Method key -> fitted model (needed for the keys of :data:`HYBRIDS`).
    threshold : float
        Catastrophic RMSE.

    Returns
    -------
    dict
        Method key -> :func:`solo_scores` dict (plus ``n_saturated`` for HYBRID variants).
    """
    out = {k: solo_scores(truth, p, threshold) for k, p in preds.items()}
    for k in HYBRIDS:
        out[k]["n_saturated"] = int(saturated_trials(models[k], preds[k]).sum())
    return out
