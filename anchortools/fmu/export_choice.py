"""Which model ``anchortools learn`` exports, and how it compares on fresh inputs.

The candidates are the study's Table I predictors (with the hyper-parameters the study chose)
and the certified anchored family with memory (:data:`LEARN_GRID`: HYBRID, RESIDUAL and NEURAL
HYBRID without saturation, with 0, 1 or 3 past samples, one-step or multi-step training, two
ridge weights; the latent-state anchored predictors of :mod:`anchortools.models.latent`, linear
and neural anchor, of order 2, 4 and 8; each linear anchor also with a quadratic Hermite lift). Every candidate is fitted on the fit part of the training trajectories and scored
by its open-loop rollout RMSE on the held-out part (:mod:`anchortools.analysis.certified`); the
export is the best one whose certificate holds, refitted on all training trajectories. When no
candidate is certified, the export is the best one overall and says so (``certified`` False,
the file ``best_predictor_uncertified.casadi``). The OOD test set chooses nothing: it only shows,
in :func:`fresh_input_check`, how the export compares with repeating the last output and with
predicting zero, with the best uncertified candidate and, in :func:`baseline_checks`, with the
baselines of :data:`COMPARISON_BASELINES` (N4SID, the MLP direct model, and DMDc and the MLP with
two past samples, the delay embedding of :mod:`anchortools.models.baselines._embedding`).

The exported Function is the model's state-space form (:class:`~anchortools.core.capabilities.CasadiForm`):
``F(z, u) -> z_next`` with ``z_k = [y_k; ...; y_{k-h}; u_{k-1}; ...; u_{k-h}]`` and ``y_k = z_k[:n_y]``
(``z = y`` for a memoryless model, ``z = [y; s]`` with the latent state ``s`` for a latent-state
one); :meth:`encode` of the saved predictor builds ``z_0``.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from fmu_models.files import atomic_write

from anchortools.analysis.certified import CertifiedGrid, candidate_label, choose_certified, evaluate_candidate
from anchortools.core.rollouts import rollout_trajectories
from anchortools.models.baselines.names import baseline_label, make_baseline

__all__ = ["COMPARISON_BASELINES", "LEARN_GRID", "baseline_checks", "choose_export", "export_function",
           "fresh_input_check"]

#: Baselines ``learn`` compares the export with on fresh inputs (names of
#: :mod:`anchortools.models.baselines.names`; ``_h2``: with two past samples).
COMPARISON_BASELINES = ("n4sid", "mlp", "dmdc_h2", "mlp_h2")

#: The certified family with memory that ``learn`` adds to the Table I predictors.
LEARN_GRID = CertifiedGrid(presets=("hybrid", "residual", "neural_hybrid"), multistep=((0, None), (4, 50)),
                           alphas=(1e-4, 1.0), histories=(0, 1, 3), latent=({"order": 2}, {"order": 4}, {"order": 8}),
                           anchor_lifts=("identity", {"name": "hermite", "degree": 2}))


def choose_export(study_result, data, study, grid: CertifiedGrid = LEARN_GRID, memory=None, progress=None) -> dict:
    """The exported model among the Table I predictors and ``grid`` (module docstring).

    Parameters
    ----------
    study_result : StudyResult
        The study's fitted Table I predictors and their selected hyper-parameters.
    data : Dataset
        D2, training and test trajectories.
    study : StudyConfig
        Its validation split and seed are reused.
    grid : CertifiedGrid
    memory : str or None
        Weight cache of the neural anchors.
    progress : callable (str) -> None, optional

    Returns
    -------
    dict
        ``predictor`` (the refit chosen model), ``name``, ``certified``, ``certificate``,
        ``candidates`` (every row), ``best_uncertified`` (the best uncertified row or None),
        ``rejected_after_refit``.
    """
    say = progress or (lambda m: None)
    fit, val = data.train.split([1 - study.validation_fraction, study.validation_fraction], seed=study.seed)
    eq = data.equilibria
    pool = [(name, dict(study_result.summary["hyperparameters"][name]["best_params"]), "table1")
            for name in study_result.predictors]
    pool += [(preset, params, "memory family") for preset, params in grid.candidates()]
    rows = []
    for preset, params, origin in pool:
        row = evaluate_candidate(preset, params, fit, val, eq, memory)
        rows.append({**row, "origin": origin, "name": candidate_label(preset, params)})
        say(f"export candidate {len(rows)}/{len(pool)}: {rows[-1]['name']}: validation rollout "
            f"{row['validation_rollout_rmse']}, certified {row['certified']}")
    chosen, final, cert, rejected = choose_certified(rows, data.train, eq, memory)
    certified = chosen is not None
    if not certified:
        chosen, final, cert, _ = choose_certified(rows, data.train, eq, memory, certified_only=False)
    if chosen is None:
        raise ValueError("no export candidate gave a finite validation rollout")
    uncertified = [r for r in rows if not r["certified"] and r["validation_rollout_rmse"] is not None]
    best_uncertified = min(uncertified, key=lambda r: r["validation_rollout_rmse"]) if uncertified else None
    return {"predictor": final, "name": chosen["name"], "preset": chosen["preset"], "params": chosen["params"],
            "validation_rollout_rmse": chosen["validation_rollout_rmse"], "certified": certified,
            "certificate": cert, "candidates": rows, "best_uncertified": best_uncertified,
            "rejected_after_refit": rejected}


def fresh_input_check(predictor, test, horizon: int = 100) -> dict:
    """How ``predictor`` does on fresh inputs (the OOD test set), beside the trivial predictors.

    Parameters
    ----------
    predictor : fitted estimator
    test : Trajectories
        Fresh trajectories (n, T, n_y), T > 1.
    horizon : int, default=100
        Steps of the open-loop comparison (capped at T - 1).

    Returns
    -------
    dict
        RMSE in physical units over every output: ``one_step`` and ``persistence_one_step``
        (``y_{k+1} = y_k``); ``rollout`` over ``horizon`` steps from each first sample, beside
        ``zero`` (predicting 0) and ``hold`` (predicting ``y_0``); ``horizon``.
    """
    H = min(int(horizon), test.x.shape[1] - 1)
    truth = test.x[:, 1:H + 1]

    def rmse(pred):
        with np.errstate(over="ignore", invalid="ignore"):
            return float(np.sqrt(np.mean((pred - truth) ** 2))) if np.isfinite(pred).all() else float("inf")

    one = predictor.one_step_predictions(test)
    roll = rollout_trajectories(predictor, test)[:, 1:H + 1]
    return {"horizon": H,
            "one_step": float(np.sqrt(np.mean((one - test.x[:, 1:]) ** 2))),
            "persistence_one_step": float(np.sqrt(np.mean((test.x[:, :-1] - test.x[:, 1:]) ** 2))),
            "rollout": rmse(roll), "zero": rmse(np.zeros_like(truth)), "hold": rmse(np.broadcast_to(test.x[:, :1], truth.shape))}


def baseline_checks(names, train, test) -> dict:
    """:func:`fresh_input_check` of each baseline fitted on ``train``.

    Parameters
    ----------
    names : sequence of str
        Baseline names (:mod:`anchortools.models.baselines.names`, e.g. ``"mlp_h2"``).
    train, test : Trajectories
        Training and fresh trajectories.

    Returns
    -------
    dict
        Display name (``"N4SID"``, ``"MLP (h = 2)"``) -> the check, or ``{"refused": reason}``
        when the baseline cannot be fitted on these data (e.g. too few of them).
    """
    models = [(baseline_label(name), make_baseline(name)) for name in names]  # a bad name: refused before fitting
    out = {}
    for label, model in models:
        try:
            out[label] = fresh_input_check(model.fit(train), test)
        except ValueError as exc:
            out[label] = {"refused": str(exc)}
    return out


def export_function(predictor, path, test) -> dict:
    """Save ``F(z, u) -> z_next`` (the model's CasADi state-space form) to ``path``, load it back
    and iterate it from ``encode(y_0)`` over two test trajectories, against ``rollout``.

    Parameters
    ----------
    predictor : fitted estimator with the CasadiForm capability
    path : path
    test : Trajectories

    Returns
    -------
    dict
        ``path`` (file name), ``n_z``, ``n_y``, ``history``, ``max_abs_diff`` (loaded Function
        against ``rollout``, physical units).
    """
    z = ca.MX.sym("z", predictor.n_z_)
    u = ca.MX.sym("u", predictor.n_u_)
    F = ca.Function("F", [z, u], [predictor.casadi_step(z, u)], ["z", "u"], ["z_next"])
    H = ca.Function("H", [z], [predictor.casadi_output(z)], ["z"], ["y"])
    path = Path(path)
    with atomic_write(path, what="CasADi Function") as tmp:
        F.save(str(tmp))
    G = ca.Function.load(str(path))
    x0, U = test.x[:2, 0], test.u[:2, :-1]
    ref = predictor.rollout(x0, U)
    zk, ys = predictor.encode(x0), [x0]
    for k in range(U.shape[1]):
        zk = np.asarray(G(zk.T, U[:, k].T)).T
        ys.append(np.asarray(H(zk.T)).T)
    got = np.stack(ys, axis=1)
    with np.errstate(invalid="ignore"):
        diff = float(np.nanmax(np.abs(got - ref))) if np.isfinite(ref).any() else float("nan")
    return {"path": path.name, "n_z": int(predictor.n_z_), "n_y": int(predictor.n_x_),
            "history": int(getattr(predictor, "history", 0)), "max_abs_diff": diff}
