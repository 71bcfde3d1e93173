"""The paper's evaluation protocol as one function: select, fit, roll out, score, certify.

:func:`run_study` takes D2, the training trajectories and the (OOD) test trajectories. It
splits the training trajectories into a fit and a validation part, picks every predictor's
hyper-parameters by one-step validation RMSE (never looking at the test set), refits the
winner on all training trajectories, rolls it out on the test set and scores it with the
Table I metrics and the Prop. 1 certificate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from anchortools.models.anchors import NeuralPrior
from anchortools.models.certificate import check_rollout_bound
from anchortools.core.metrics import score_rollouts
from anchortools.models.predictors import LATENT_PRESETS, PRESETS, TABLE1_PREDICTORS, make_predictor
from anchortools.core.rollouts import rollout_trajectories
from anchortools.core.samples import Equilibria, Trajectories
from anchortools.analysis.selection import select_hyperparameters

__all__ = ["StudyConfig", "StudyResult", "format_table", "memory_params", "run_study"]


def _default_grids() -> dict:
    return {
        "equilibrium_prior": {"anchor__alpha": [1e-3, 1e-1]},
        "neural_prior": {},
        # the paper's clip_r = 2 is a candidate, not a given: whether saturating the residual at 2
        # normalised units helps depends on the plant's scales, so validation decides
        "residual": {"residual__alpha": [0.1, 1.0, 10.0], "residual__clip": [2.0, None]},
        "hybrid": {"residual__alpha": [0.1, 1.0, 10.0], "residual__clip": [2.0, None]},
        "neural_hybrid": {"residual__alpha": [1.0], "residual__clip": [2.0, None]},
    }


def _default_fixed() -> dict:
    # The authors' artifact defaults (artifact.md): beta 0.5, lambda_P 1e-3, lambda_R 1,
    # clip_r 2, normalised state and input saturation at +-8.
    common = {"clip_u": 8.0, "clip_x": 8.0}
    return {
        "equilibrium_prior": {"beta": 0.5, **common},
        "neural_prior": {"beta": 0.5, **common},
        "residual": {"residual__clip": 2.0, **common},
        "hybrid": {"beta": 0.5, "anchor__alpha": 1e-3, "residual__clip": 2.0, **common},
        "neural_hybrid": {"beta": 0.5, "residual__clip": 2.0, **common},
    }


@dataclass(frozen=True)
class StudyConfig:
    """Protocol settings of :func:`run_study`.

    Parameters
    ----------
    predictors : tuple of str
        Which of :data:`anchortools.PRESETS` to evaluate.
    grids : dict
        Per predictor, a dict of hyper-parameter name (nested, e.g. ``residual__alpha``) ->
        candidate values (may be empty).
    fixed : dict
        Per predictor, hyper-parameters held fixed.
    memory : str or None
        Directory where neural anchors keep their fitted weights (``NeuralPrior(memory=)``),
        so that identical networks are trained once; not a hyper-parameter, not reported.
    validation_fraction : float
        Share of the training trajectories held out for selection.
    seed : int
        Seed of the fit/validation split.
    s_len : float
        Length scale of the reported position errors (100: metres to centimetres).
    """

    predictors: tuple = TABLE1_PREDICTORS
    grids: dict = field(default_factory=_default_grids)
    fixed: dict = field(default_factory=_default_fixed)
    validation_fraction: float = 0.2
    seed: int = 0
    s_len: float = 100.0
    memory: str | None = None

    def __post_init__(self):
        unknown = set(self.predictors) - set(PRESETS)
        if unknown:
            raise ValueError(f"StudyConfig: unknown predictors {sorted(unknown)}; choose from {list(PRESETS)}")
        if not 0 < self.validation_fraction < 1:
            raise ValueError(f"StudyConfig: validation_fraction must be in (0, 1), got {self.validation_fraction}")


@dataclass
class StudyResult:
    """Everything :func:`run_study` measured.

    Parameters
    ----------
    predictors : dict of name -> fitted predictor
        Each predictor refitted on all training trajectories with its selected parameters.
    predictions : dict of name -> array (n_test, T, n_x), aligned with ``test.x``
        Open-loop test rollouts, physical units.
    summary : dict
        JSON-ready: ``dataset`` counts, ``hyperparameters``, ``table1``, ``certificates``,
        ``timings``.
    """

    predictors: dict
    predictions: dict
    summary: dict


def memory_params(name: str, directory: str | None) -> dict:
    """``{"anchor__memory": directory}`` for a preset with a neural anchor when a directory is
    given, else ``{}``: the setting that lets identical networks be trained once.

    Parameters
    ----------
    name : str
        A preset of :func:`~anchortools.make_predictor`.
    directory : str or None
        The memory directory (:class:`~anchortools.NeuralPrior`'s ``memory``).

    Returns
    -------
    dict
    """
    anchor = LATENT_PRESETS[name] if name in LATENT_PRESETS else PRESETS[name][0]
    return {"anchor__memory": directory} if directory is not None and anchor is NeuralPrior else {}


def run_study(
    equilibria: Equilibria,
    train: Trajectories,
    test: Trajectories,
    config: StudyConfig | None = None,
    progress=None,
    keep_going: bool = False,
) -> StudyResult:
    """Run the protocol (see the module docstring).

    ``progress``, if given, is called with a short message before each predictor.

    Parameters
    ----------
    equilibria : Equilibria
        D2, the static equilibria (physical units).
    train : Trajectories
        Training trajectories (D1); split into fit and validation parts for selection.
    test : Trajectories
        Test (OOD) trajectories; their layout decides the position / rotation metrics.
    config : StudyConfig, optional
        Protocol settings; defaults to ``StudyConfig()``.
    progress : callable (str) -> None, optional
        Called with a short status message before each predictor.
    keep_going : bool, default=False
        A predictor that cannot be selected, fitted or rolled out (a ``ValueError``,
        ``ArithmeticError`` or ``RuntimeError``, e.g. too few equilibria for a neural anchor's
        early-stopping split) is left out of the results and its reason recorded in
        ``summary["failed"]``, instead of ending the study.

    Returns
    -------
    StudyResult
    """
    config = config or StudyConfig()
    fit_part, val_part = train.split([1 - config.validation_fraction, config.validation_fraction], seed=config.seed)
    summary = {
        "dataset": {
            "equilibria": {"used": len(equilibria), "total": equilibria.n_total},
            "train": {"used": train.n_traj, "total": train.n_total},
            "test": {"used": test.n_traj, "total": test.n_total},
            "fit_validation_split": [fit_part.n_traj, val_part.n_traj],
        },
        "hyperparameters": {},
        "table1": {},
        "certificates": {},
        "timings": {},
        "failed": {},
    }
    fitted, predictions = {}, {}
    for name in config.predictors:
        if progress:
            progress(f"{name}: selecting hyper-parameters")
        try:
            _study_one(name, config, equilibria, train, test, fit_part, val_part, summary, fitted, predictions)
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            if not keep_going:
                raise
            # the first sentence: a library's advice after it names its own options, not ours
            what = (str(exc).strip().splitlines() or ["no message"])[0].split(". ")[0].rstrip(".")
            summary["failed"][name] = (f"cannot be fitted on {len(equilibria)} equilibria and {train.n_traj} "
                                       f"training trajectories ({type(exc).__name__}: {what})")
            for part in ("hyperparameters", "table1", "certificates", "timings"):
                summary[part].pop(name, None)
            fitted.pop(name, None)
            predictions.pop(name, None)
            if progress:
                progress(f"{name}: {summary['failed'][name]}")
    return StudyResult(fitted, predictions, summary)


def _study_one(name, config, equilibria, train, test, fit_part, val_part, summary, fitted, predictions) -> None:
    """Select, fit, roll out and score predictor ``name``; the results go into ``summary``,
    ``fitted`` and ``predictions``."""
    layout = test.layout
    t0 = time.perf_counter()
    fixed = dict(config.fixed.get(name, {}))
    grid = dict(config.grids.get(name, {}))
    memory = memory_params(name, config.memory)
    if int(np.prod([len(v) for v in grid.values()])) > 1:
        selection = select_hyperparameters(
            name, grid, equilibria=equilibria, train=fit_part, validation=val_part, fixed=fixed, extra=memory
        )
        params, sel = selection.best_params, selection.to_dict()
    else:  # nothing to choose: no selection fits
        params = {**fixed, **{k: v[0] for k, v in grid.items()}}
        sel = {"best_params": params, "table": []}
    t1 = time.perf_counter()
    predictor = make_predictor(name, **params, **memory).fit(train, equilibria)
    t2 = time.perf_counter()
    pred = rollout_trajectories(predictor, test)
    t3 = time.perf_counter()
    fitted[name], predictions[name] = predictor, pred
    summary["hyperparameters"][name] = sel
    summary["table1"][name] = score_rollouts(
        test.x, pred, layout, predictor.x_scaler_.std_, predictor.eps, config.s_len
    )
    cert = predictor.certificate()
    xs_pred = predictor.x_scaler_.transform(pred)
    summary["certificates"][name] = {**cert.to_dict(), "rollout_check": check_rollout_bound(cert, xs_pred)}
    summary["timings"][name] = {"select_s": t1 - t0, "fit_s": t2 - t1, "rollout_s": t3 - t2}


def format_table(table1: dict) -> str:
    """Plain-text Table I.

    Parameters
    ----------
    table1 : dict
        Predictor name -> :func:`~anchortools.core.metrics.score_rollouts` dict
        (``StudyResult.summary["table1"]``).

    Returns
    -------
    str
        One row per predictor, one column per metric present in any row.
    """
    cols = [
        ("state_rmse", "State RMSE", "{:.3f}"),
        ("state_rmse_raw", "State (raw)", "{:.3f}"),
        ("backbone_rmse_cm", "Backbone cm", "{:.2f}"),
        ("tip_rmse_cm", "Tip cm", "{:.2f}"),
        ("tip_orientation_rmse_deg", "Tip deg", "{:.2f}"),
        ("completion_rate", "Completed", "{:.0%}"),
    ]
    present = [c for c in cols if any(c[0] in row for row in table1.values())]
    head = f"{'Model':<18}" + "".join(f"{label:>13}" for _, label, _ in present)
    lines = [head, "-" * len(head)]
    for name, row in table1.items():
        cells = []
        for key, _, fmt in present:
            v = row.get(key, np.nan)
            cells.append(f"{(fmt.format(v) if np.isfinite(v) else 'failed'):>13}")
        lines.append(f"{name:<18}" + "".join(cells))
    return "\n".join(lines)
