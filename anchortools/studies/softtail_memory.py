"""Predictors with memory in the soft-tail study (issues 22 and 27): HYBRID and RESIDUAL (both
forms) with the history chosen by open-loop rollout validation on the training runs.

For every variant of :data:`VARIANTS` (HYBRID; RESIDUAL in the increment form; RESIDUAL in the
authors' direct form, ``residual__form="direct"``) and every history ``h`` of the grid, the
candidates (residual ridge weights) are fitted on the *fit* part of the training runs and scored
by their open-loop rollout RMSE on the *validation* part, the same split as the one-step stage
(:func:`anchortools.analysis.study.run_study`); the test runs are never used. Two predictors are
kept per variant, both refitted on all training runs:

* ``<variant>_h0``: the best memoryless candidate (the same family, linear residual lift);
* ``<variant>_mem``: the best candidate over all histories (its ``h`` may be 0).

The residual lift is linear or Hermite-3 (:data:`LIFTS`, the latter up to
:data:`MAX_HERMITE_HISTORY`). HYBRID's linear candidates are those of
:class:`~anchortools.analysis.certified.CertifiedGrid` (with memory its residual is projected
onto the certified set), and HYBRID is chosen among the certified candidates
(:func:`~anchortools.analysis.certified.choose_certified`: the paper's HYBRID is the certified
one); RESIDUAL's candidates have no stability projection and are chosen by the rollout score
alone, as the paper's RESIDUAL (a certified RESIDUAL could not drift by construction).
"""

from __future__ import annotations

import numpy as np

from anchortools.analysis.certified import COMMON, CertifiedGrid, choose_certified, evaluate_candidate

__all__ = ["LIFTS", "MAX_HERMITE_HISTORY", "VARIANTS", "candidates", "memory_stage", "mid_motion_rollouts"]

#: Variant name -> (preset, fixed parameters).
VARIANTS = {
    "hybrid": ("hybrid", {}),
    "residual": ("residual", {}),
    "residual_direct": ("residual", {"residual__form": "direct"}),
}


#: Residual lifts of the candidates: linear (the only one a certified candidate with memory can
#: have: its certificate needs the embedded map affine) and Hermite-3 (the tail's static map saturates).
LIFTS = ("identity", {"name": "hermite", "degree": 3})
#: Largest history with a Hermite-3 candidate: the lift of the whole regressor grows as the cube of
#: its size (h = 5: 13 inputs, 9 s per fit against 0.8 s at h = 2), a cost rule fixed before any
#: test score was seen.
MAX_HERMITE_HISTORY = 2


def candidates(variant: str, histories, alphas, anchor_params: dict | None = None,
               lifts=LIFTS) -> list[tuple[str, dict]]:
    """(preset, parameters) of every candidate of one variant, in a fixed order.

    Parameters
    ----------
    variant : str
        A key of :data:`VARIANTS`.
    histories : tuple of int
        Past samples the residual sees.
    alphas : tuple of float
        Residual ridge weights.
    anchor_params : dict, optional
        Anchor settings of HYBRID (e.g. the anchor lift the one-step stage selected).
    lifts : tuple, default=LIFTS
        Residual lifts; nonlinear ones only up to :data:`MAX_HERMITE_HISTORY`. HYBRID always has
        the linear candidates of the certified grid besides.

    Returns
    -------
    list of (str, dict)
    """
    preset, fixed = VARIANTS[variant]
    if variant == "hybrid":
        grid = CertifiedGrid(presets=("hybrid",), multistep=((0, None),), alphas=tuple(alphas),
                             histories=tuple(histories))
        out = []
        for p, params in grid.candidates():
            h = int(params.get("history", 0))
            out.append((p, {**params, **(anchor_params or {})}))  # the certified grid's (linear) candidate
            for lift in lifts:
                if lift != "identity" and h <= MAX_HERMITE_HISTORY:  # without the (linear-only) stability projection
                    nonlinear = {k: v for k, v in params.items() if k != "enforce_stability"}
                    out.append((p, {**nonlinear, **(anchor_params or {}), "residual__lift": lift}))
        return out
    out = []
    for alpha in alphas:
        for h in histories:
            for lift in (lift for lift in lifts if lift == "identity" or h <= MAX_HERMITE_HISTORY):
                params = {**COMMON, **fixed, "residual__alpha": float(alpha), "residual__lift": lift}
                if h:
                    params["history"] = int(h)
                out.append((preset, params))
    return out


def _best(rows: list, train, equilibria, certified: bool):
    chosen, predictor, cert, _ = choose_certified(rows, train, equilibria, certified_only=certified)
    return chosen, predictor, cert


def memory_stage(fit, val, train, equilibria, histories=(0, 2, 5), alphas=(1.0, 10.0),
                 anchor_params: dict | None = None, progress=None, lifts=LIFTS) -> tuple[dict, dict]:
    """Select and refit ``<variant>_h0`` and ``<variant>_mem`` for every variant (module docstring).

    Parameters
    ----------
    fit, val : Trajectories
        Fit and validation parts of the training runs.
    train : Trajectories
        All training runs (the refits).
    equilibria : Equilibria
        D2.
    histories : tuple of int, default=(0, 2, 5)
    alphas : tuple of float, default=(1.0, 10.0)
    anchor_params : dict, optional
        HYBRID's anchor settings (:func:`candidates`).
    progress : callable, optional
        Called with a status line per variant.
    lifts : tuple, default=LIFTS
        Residual lifts of the candidates (:func:`candidates`).

    Returns
    -------
    summary : dict
        Per variant: ``validation_by_history`` (the best validation rollout RMSE per ``h``,
        normalised units, None when no candidate qualifies), ``chosen_history``, and per kept
        predictor its ``params``, ``certified`` and ``failed`` (a reason, when none qualifies).
    predictors : dict of name -> fitted AnchoredPredictor
    """
    summary, predictors = {}, {}
    for variant in VARIANTS:
        if progress:
            progress(f"{variant} with memory: rollout validation over histories {list(histories)}")
        rows = [evaluate_candidate(p, params, fit, val, equilibria)
                for p, params in candidates(variant, histories, alphas, anchor_params, lifts)]
        certified = variant == "hybrid"  # module docstring
        ok = [r for r in rows if r["validation_rollout_rmse"] is not None and (r["certified"] or not certified)]
        by_h = {}
        for h in histories:
            scores = [r["validation_rollout_rmse"] for r in ok if int(r["params"].get("history", 0)) == int(h)]
            by_h[str(h)] = min(scores) if scores else None
        entry = {"validation_by_history": by_h, "chosen_history": None}
        refits = {}
        for suffix, pool in (("h0", [r for r in rows if not r["params"].get("history", 0)]), ("mem", rows)):
            best = min((r for r in pool if r["validation_rollout_rmse"] is not None and (r["certified"] or not certified)),
                       key=lambda r: r["validation_rollout_rmse"], default=None)
            if best is not None and id(best) in refits:  # the same candidate: one refit
                chosen, predictor, cert = refits[id(best)]
            else:
                chosen, predictor, cert = _best(pool, train, equilibria, certified)
                if chosen is not None:
                    refits[id(chosen)] = (chosen, predictor, cert)
            name = f"{variant}_{suffix}"
            if predictor is None:
                entry[suffix] = {"failed": "no candidate has a finite" + (" certified" if certified else "")
                                           + " validation rollout"}
                continue
            predictors[name] = predictor
            entry[suffix] = {"params": {k: v for k, v in chosen["params"].items() if not k.startswith("clip_")},
                             "history": int(chosen["params"].get("history", 0)),
                             "validation_rollout_rmse": chosen["validation_rollout_rmse"],
                             "certified": bool(cert["holds"])}
            if suffix == "mem":
                entry["chosen_history"] = entry["mem"]["history"]
        summary[variant] = entry
    return summary, predictors


def mid_motion_rollouts(predictor, x: np.ndarray, u: np.ndarray, start: int) -> np.ndarray:
    """Open-loop rollouts started at sample ``start`` of measured runs, with their measured past.

    Parameters
    ----------
    predictor : AnchoredPredictor
        Fitted; with ``history`` h > 0 it is given the h measured samples before ``start``.
    x : array (n, T, 1)
        Measured states.
    u : array (n, T, n_u)
        Inputs.
    start : int
        First sample of the rollout, ``history <= start < T``.

    Returns
    -------
    array (n, T - start, 1)
        Aligned with ``x[:, start:]``.
    """
    h = int(getattr(predictor, "history", 0))
    if not h <= start < x.shape[1]:
        raise ValueError(f"mid_motion_rollouts: start must be in [{h}, {x.shape[1]}), got {start}")
    past = (x[:, start - h:start], u[:, start - h:start]) if h else None
    kwargs = {"past": past} if past is not None else {}
    out = predictor.rollout(x[:, start], u[:, start:-1], **kwargs)
    return out
