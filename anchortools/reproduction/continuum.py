"""Reproduce the paper's continuum-arm study (Sec. III-IV, Table I, Figs. 4-5, sweeps, baselines).

``anchortools reproduce continuum --preset quick --out DIR`` generates the data set if it is
missing (Cosserat-rod arm, :mod:`fmu_models.rod`), selects hyper-parameters on a validation split
of the training trajectories, fits the five predictors, rolls them out on the OOD test set,
runs the D2-fraction, beta, lift and training-set-size sweeps and the extra baselines, and writes
``DIR/results.json``, ``DIR/report.md`` and the figures beside it.

Every stage stores its result in ``DIR/.stages/`` as soon as it finishes; a killed run restarted
with the same command and preset recomputes only the unfinished stages.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..baselines import DMDc, EDMDKoopman, MLPDynamics, N4SID, SINDYc
from ..dataset_files import load_dataset
from ..features import IdentityLift
from ..generation import generate_dataset
from ..metrics import score_rollouts, tip_lag
from ..predictors import make_predictor
from ..recording import record_results
from ..reports import json_safe, write_json
from ..rollouts import rollout_trajectories
from ..samples import Trajectories
from ..study import StudyConfig, run_study
from ..versions import package_versions
from .continuum_report import write_report

__all__ = ["ContinuumConfig", "PRESETS", "PAPER", "reproduce_continuum"]

#: The paper's Table I (OOD, N_test = 19): state RMSE, backbone cm, tip cm, tip orientation deg.
#: Its "state RMSE" equals the authors' artifact's *raw* figure (see artifact notes).
PAPER = {
    "table1": {
        "equilibrium_prior": {"state_rmse_raw": 2.513, "backbone_rmse_cm": 15.32, "tip_rmse_cm": 26.10, "tip_orientation_rmse_deg": 41.63},
        "neural_prior": {"state_rmse_raw": 2.515, "backbone_rmse_cm": 16.08, "tip_rmse_cm": 27.51, "tip_orientation_rmse_deg": 34.44},
        "residual": {"state_rmse_raw": 1.943, "backbone_rmse_cm": 12.21, "tip_rmse_cm": 20.62, "tip_orientation_rmse_deg": 23.06},
        "hybrid": {"state_rmse_raw": 1.914, "backbone_rmse_cm": 11.34, "tip_rmse_cm": 19.15, "tip_orientation_rmse_deg": 21.97},
        "neural_hybrid": {"state_rmse_raw": 1.900, "backbone_rmse_cm": 11.29, "tip_rmse_cm": 19.06, "tip_orientation_rmse_deg": 24.20},
    },
    "claims": {
        "hybrid_vs_equilibrium_prior_backbone": 0.26,
        "hybrid_vs_equilibrium_prior_tip": 0.27,
        "hybrid_vs_residual_backbone": 0.07,
        "hybrid_vs_residual_tip": 0.08,
    },
    "beta_sweep_state_rmse": {"0.25": 1.950, "0.5": 1.901, "0.75": 1.890},
    "d2_fraction_state_rmse_artifact": 1.8689,
    "baselines_artifact": {
        "edmdc": {"backbone_rmse_cm": 12.10, "tip_rmse_cm": 20.44, "tip_orientation_rmse_deg": 22.9},
        "n4sid": {"backbone_rmse_cm": 12.11, "tip_rmse_cm": 20.47, "tip_orientation_rmse_deg": 23.0},
        "sindyc": {"note": "diverged (infinite RMSE)"},
        "mlp": {"backbone_rmse_cm": 4.66, "tip_rmse_cm": 7.38, "tip_orientation_rmse_deg": 5.2},
    },
}

#: Fixed HYBRID settings of the sweeps (Sec. III-B): beta 0.5, linear features, lambda_P 1e-3,
#: lambda_R 1, clip_r 2; plus the artifact's normalised state/input saturation at 8.
SWEEP_PARAMS = {"beta": 0.5, "anchor__alpha": 1e-3, "residual__alpha": 1.0, "residual__clip": 2.0, "clip_x": 8.0, "clip_u": 8.0}


@dataclass(frozen=True)
class ContinuumConfig:
    """What a reproduction runs.

    Parameters
    ----------
    name : str
        Label of the protocol (the preset name), stored in the results.
    data_preset : str
        Generation preset of :func:`anchortools.generate_dataset` used when no data are given.
    mlp : dict
        Overrides of the neural anchors' MLP (``anchor__hidden_layer_sizes``, ``anchor__max_iter``).
    d2_fractions, d2_seeds : D2-fraction sweep (fraction of D2 kept, seeds per fraction).
    betas, beta_seeds : beta sweep.
    n_train_values, n_train_seeds : data-efficiency sweep over training trajectories.
    lifts : tuple of str
        Residual lifts of the lift ablation (besides identity).
    baselines : tuple of str
        Extra baselines (see :data:`BASELINES`).
    baseline_params : dict
        Per baseline, constructor overrides (e.g. a smaller MLP for the quick preset).
    fit_fraction : float
        Share of the training trajectories each seeded sweep run fits on (the artifact uses 70 %).
    seed : int
        Master seed of the splits and sweeps.
    """

    name: str
    data_preset: str = "paper"
    mlp: dict = field(default_factory=dict)
    d2_fractions: tuple = (0.1, 0.25, 0.5, 0.75, 1.0)
    d2_seeds: int = 5
    betas: tuple = (0.25, 0.5, 0.75)
    beta_seeds: int = 10
    n_train_values: tuple = (3, 6, 12, 21)
    n_train_seeds: int = 5
    lifts: tuple = ("quadratic",)
    baselines: tuple = ("dmdc", "edmdc", "n4sid", "sindyc", "mlp")
    baseline_params: dict = field(default_factory=dict)
    fit_fraction: float = 0.7
    seed: int = 0

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(json_safe(asdict(self)), sort_keys=True).encode()).hexdigest()[:16]


PRESETS = {
    "quick": ContinuumConfig(
        "quick", mlp={"anchor__hidden_layer_sizes": (64, 128), "anchor__max_iter": 100}, d2_seeds=2, beta_seeds=3, n_train_seeds=2,
        baseline_params={"mlp": {"hidden_layer_sizes": (256, 256), "max_iter": 40}},
    ),
    "paper": ContinuumConfig("paper"),
}


# ---------------------------------------------------------------------------- stage cache
class _Stages:
    """Results of finished stages in ``DIR/.stages/<name>.json`` (+ ``.npz`` for arrays),
    valid only for the configuration and data fingerprints they were computed with."""

    def __init__(self, out: Path, key: str):
        self.dir = out / ".stages"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.key = key

    def get(self, name: str):
        path = self.dir / f"{name}.json"
        if not path.is_file():
            return None
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError:
            return None
        return stored["result"] if stored.get("key") == self.key else None

    def put(self, name: str, result: dict) -> dict:
        write_json(self.dir / f"{name}.json", {"key": self.key, "result": result})
        return json_safe(result)

    def arrays_path(self, name: str) -> Path:
        return self.dir / f"{name}.npz"


def _log(msg: str) -> None:
    print(f"[reproduce continuum] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- pieces
def _score(predictor, test: Trajectories) -> dict:
    pred = rollout_trajectories(predictor, test)
    return score_rollouts(test.x, pred, test.layout, predictor.x_scaler_.std_, predictor.eps)


def _fit_split(train: Trajectories, fraction: float, seed: int) -> Trajectories:
    return train.split([fraction], seed=seed)[0] if fraction < 1 else train


def _aggregate(runs: list[dict]) -> dict:
    keys = runs[0].keys()
    out = {}
    for key in keys:
        vals = np.array([r[key] if r[key] is not None else np.nan for r in runs], dtype=float)
        out[key] = {"mean": float(np.nanmean(vals)) if np.isfinite(vals).any() else None,
                    "std": float(np.nanstd(vals)) if np.isfinite(vals).any() else None,
                    "n_failed": int((~np.isfinite(vals)).sum())}
    return out


def _reduction(ours: dict, base: str, other: str, key: str):
    a, b = ours[base].get(key), ours[other].get(key)
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or b == 0:
        return None
    return float((b - a) / b)


def claims(table1: dict) -> dict:
    """Measured relative reductions of HYBRID's backbone and tip RMSE, next to the paper's."""
    out = {}
    for other, tag in (("equilibrium_prior", "equilibrium_prior"), ("residual", "residual")):
        for key, short in (("backbone_rmse_cm", "backbone"), ("tip_rmse_cm", "tip")):
            name = f"hybrid_vs_{tag}_{short}"
            measured = _reduction(table1, "hybrid", other, key)
            out[name] = {
                "measured": measured,
                "paper": PAPER["claims"][name],
                "reproduced": bool(measured is not None and measured > 0 and abs(measured - PAPER["claims"][name]) < 0.1),
            }
    return out


def in_distribution_scores(ds, hyperparameters: dict, study: StudyConfig) -> dict:
    """The linear predictors with their selected hyper-parameters, fitted on the selection's fit
    split and rolled out on its validation trajectories (same input distribution as training)."""
    fit, val = ds.train.split([1 - study.validation_fraction, study.validation_fraction], seed=study.seed)
    out = {}
    for name in ("equilibrium_prior", "residual", "hybrid"):
        if name in hyperparameters:
            p = make_predictor(name, **hyperparameters[name]["best_params"]).fit(fit, ds.equilibria)
            out[name] = _score(p, val)
    return out


def sweep_d2_fraction(ds, config, progress) -> dict:
    rows = []
    for fraction in config.d2_fractions:
        for seed in range(config.d2_seeds):
            eq = ds.equilibria.subsample(fraction, seed=seed)
            fit = _fit_split(ds.train, config.fit_fraction, seed)
            p = make_predictor("hybrid", **SWEEP_PARAMS).fit(equilibria=eq, trajectories=fit)
            rows.append({"fraction": fraction, "seed": seed, "n_equilibria": len(eq), **_score(p, ds.test)})
            progress()
    return {"params": SWEEP_PARAMS, "runs": rows, "summary": _group(rows, "fraction")}


def sweep_beta(ds, config, progress) -> dict:
    rows = []
    for beta in config.betas:
        for seed in range(config.beta_seeds):
            fit = _fit_split(ds.train, config.fit_fraction, seed)
            p = make_predictor("hybrid", **{**SWEEP_PARAMS, "beta": beta}).fit(equilibria=ds.equilibria, trajectories=fit)
            rows.append({"beta": beta, "seed": seed, **_score(p, ds.test)})
            progress()
    return {"params": SWEEP_PARAMS, "runs": rows, "summary": _group(rows, "beta")}


def sweep_n_train(ds, config, progress) -> dict:
    rows = []
    for n in config.n_train_values:
        n = min(int(n), ds.train.n_traj)
        for seed in range(config.n_train_seeds):
            order = np.random.default_rng(seed).permutation(ds.train.n_traj)[:n]
            fit = ds.train.subset(order)
            for name in ("residual", "hybrid"):
                params = {k: v for k, v in SWEEP_PARAMS.items() if name == "hybrid" or k in ("residual__alpha", "residual__clip", "clip_x", "clip_u")}
                p = make_predictor(name, **params).fit(equilibria=ds.equilibria, trajectories=fit)
                rows.append({"predictor": name, "n_train": n, "n_transitions": n * (fit.n_steps - 1), "seed": seed,
                             **_score(p, ds.test)})
            progress()
    summary = {name: _group([r for r in rows if r["predictor"] == name], "n_train") for name in ("residual", "hybrid")}
    return {"params": SWEEP_PARAMS, "runs": rows, "summary": summary}


def sweep_lift(ds, config, progress) -> dict:
    rows = []
    for lift in ("identity",) + tuple(config.lifts):
        t0 = time.perf_counter()
        p = make_predictor("hybrid", **{**SWEEP_PARAMS, "residual__lift": lift}).fit(equilibria=ds.equilibria, trajectories=ds.train)
        rows.append({"lift_z": lift, "n_features": int(p.residual_.lift_.n_output_features_),
                     "fit_s": time.perf_counter() - t0, **_score(p, ds.test)})
        progress()
    return {"params": SWEEP_PARAMS, "runs": rows}


def _group(rows: list[dict], key: str) -> dict:
    metrics = ("state_rmse", "state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm", "tip_orientation_rmse_deg", "completion_rate")
    groups = {}
    for value in dict.fromkeys(r[key] for r in rows):
        groups[str(value)] = _aggregate([{m: r[m] for m in metrics} for r in rows if r[key] == value])
    return groups


#: Extra baselines: name -> (class, constructor kwargs).
BASELINES = {
    "dmdc": (DMDc, {}),
    "edmdc": (EDMDKoopman, {"lift": IdentityLift()}),
    "n4sid": (N4SID, {}),
    "sindyc": (SINDYc, {}),
    "mlp": (MLPDynamics, {}),
}


def _make_baseline(name: str, overrides: dict):
    cls, kwargs = BASELINES[name]
    return cls(**{**kwargs, **overrides})


def run_baselines(ds, config, std, progress) -> dict:
    """Each extra baseline fitted on all training trajectories and rolled out on the OOD set;
    a baseline whose optional library is missing is reported as skipped, with the reason."""
    out = {}
    for name in config.baselines:
        model = _make_baseline(name, config.baseline_params.get(name, {}))
        t0 = time.perf_counter()
        try:
            model.fit(ds.train)
        except ImportError as exc:
            out[name] = {"status": "skipped", "reason": f"ImportError: {exc}"}
            progress()
            continue
        t1 = time.perf_counter()
        pred = model.rollout(ds.test.x[:, 0], ds.test.u[:, :-1])
        scores = score_rollouts(ds.test.x, pred, ds.test.layout, std)
        out[name] = {"status": "ok", "params": json_safe(model.get_params()), "fit_s": t1 - t0,
                     "rollout_s": time.perf_counter() - t1, **scores}
        progress()
    return out


# ---------------------------------------------------------------------------- driver
def _dataset(out: Path, data_dir, config: ContinuumConfig, workers):
    files = ("D2_dataset.h5", "D1_train.h5", "D1_test.h5")
    if data_dir is not None:  # a data set the user names must exist: a typo never triggers a generation
        missing = [f for f in files if not (Path(data_dir) / f).is_file()]
        if missing:
            raise FileNotFoundError(
                f"no data set in {data_dir} (missing {', '.join(missing)}); omit --data to generate one into {out / 'data'}"
            )
        return load_dataset(data_dir), Path(data_dir)
    data_dir = out / "data"
    if not all((data_dir / f).is_file() for f in files):
        _log(f"generating the '{config.data_preset}' data set in {data_dir}")
        report = generate_dataset(data_dir, preset=config.data_preset, workers=workers, seed=config.seed)
        _log(report.summary())
    return load_dataset(data_dir), data_dir


def _data_fingerprint(ds) -> str:
    h = hashlib.sha256()
    for arr in (ds.equilibria.u, ds.equilibria.x, ds.train.x, ds.train.u, ds.test.x, ds.test.u):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def reproduce_continuum(out_dir, preset="quick", *, data_dir=None, workers=None, config: ContinuumConfig | None = None,
                        progress: bool = True, figures: bool = True, record: bool = False) -> dict:
    """Run the study and write ``results.json``, ``report.md`` and figures into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output directory (created; finished stages found there are reused).
    preset : {"quick", "paper"}
        Sweep sizes and MLP size (:data:`PRESETS`); ignored when ``config`` is given.
    data_dir : path-like, optional
        An existing data set (ours or the authors'); generated into ``out_dir/data`` if omitted.
    workers : int, optional
        Processes for data generation.
    config : ContinuumConfig, optional
        A custom protocol (e.g. a reduced one for tests).
    progress : bool, default=True
        Show progress bars and status messages (on stderr).
    figures : bool, default=True
        Write the figures and ``report.md`` (False: only ``results.json``).
    record : bool
        Also write one Rerun recording per test trajectory into ``out_dir/recordings``.

    Returns
    -------
    dict
        The contents of ``results.json``.
    """
    if config is None:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        config = PRESETS[preset]
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    ds, data_dir = _dataset(out, data_dir, config, workers)
    if ds.test.n_traj == 0 or ds.train.n_traj < 2:
        raise ValueError(f"{data_dir}: need at least 2 training and 1 test trajectory")
    stages = _Stages(out, f"{config.fingerprint()}-{_data_fingerprint(ds)}")
    timings = {}

    # main study: selection on validation, Table I, certificates
    main = stages.get("main")
    if main is None or not stages.arrays_path("main").is_file():
        _log("Table I: selecting hyper-parameters on validation data and fitting the five predictors")
        study = StudyConfig(seed=config.seed, memory=str(out / ".stages" / "mlp"))
        for name in ("neural_prior", "neural_hybrid"):
            study.fixed[name].update(config.mlp)
        t0 = time.perf_counter()
        result = run_study(ds.equilibria, ds.train, ds.test, study, progress=_log if progress else None)
        in_dist = in_distribution_scores(ds, result.summary["hyperparameters"], study)
        main = stages.put("main", {**result.summary, "in_distribution": in_dist,
                                   "std": result.predictors["hybrid"].x_scaler_.std_, "seconds": time.perf_counter() - t0})
        np.savez(stages.arrays_path("main"), **{k: v for k, v in result.predictions.items()})
    timings["main_s"] = main["seconds"]
    with np.load(stages.arrays_path("main"), allow_pickle=False) as f:
        predictions = {k: f[k] for k in f.files}

    # sweeps and baselines, each its own stage
    jobs = {
        "d2_fraction": (sweep_d2_fraction, len(config.d2_fractions) * config.d2_seeds),
        "beta": (sweep_beta, len(config.betas) * config.beta_seeds),
        "n_train": (sweep_n_train, len(config.n_train_values) * config.n_train_seeds),
        "lift": (sweep_lift, 1 + len(config.lifts)),
    }
    sweeps = {}
    for name, (fn, n_runs) in jobs.items():
        cached = stages.get(f"sweep_{name}")
        if cached is None:
            _log(f"sweep: {name} ({n_runs} fits)")
            t0 = time.perf_counter()
            with tqdm(total=n_runs, desc=name, disable=not progress, file=sys.stderr) as bar:
                res = fn(ds, config, bar.update)
            cached = stages.put(f"sweep_{name}", {**res, "seconds": time.perf_counter() - t0})
        sweeps[name] = cached
        timings[f"sweep_{name}_s"] = cached["seconds"]
    baselines = stages.get("baselines")
    if baselines is None:
        _log(f"extra baselines: {', '.join(config.baselines)}")
        t0 = time.perf_counter()
        with tqdm(total=len(config.baselines), desc="baselines", disable=not progress, file=sys.stderr) as bar:
            res = run_baselines(ds, config, np.asarray(main["std"], dtype=float), bar.update)
        baselines = stages.put("baselines", {"models": res, "seconds": time.perf_counter() - t0})
    timings["baselines_s"] = baselines["seconds"]
    timings["total_s"] = time.perf_counter() - t_start

    results = {
        "preset": config.name,
        "config": asdict(config),
        "dataset": {**main["dataset"], "path": str(data_dir), "source": ds.metadata.get("source"),
                    "assumptions": ds.metadata.get("assumptions", [])},
        "hyperparameters": main["hyperparameters"],
        "table1": main["table1"],
        "claims": claims(main["table1"]),
        "in_distribution": main["in_distribution"],
        "tip_lag_s": {name: _median_or_none(tip_lag(ds.test.x, pred, ds.layout, ds.dt)) for name, pred in predictions.items()},
        "sweeps": sweeps,
        "baselines": baselines["models"],
        "certificates": main["certificates"],
        "timings": {**timings, "per_predictor": main["timings"]},
        "paper": PAPER,
        "software": package_versions("python", "anchortools", "numpy", "scipy", "scikit-learn", "casadi", "h5py"),
    }
    write_json(out / "results.json", results)
    if figures:
        write_report(out, results, ds, predictions)
    if record:
        paths = record_results(
            out / "recordings", ds.test, predictions, layout=ds.layout, dt=ds.dt,
            metadata={"data": str(data_dir), "preset": config.name},
            predictor_params={k: v["best_params"] for k, v in results["hyperparameters"].items()},
        )
        _log(f"wrote {len(paths)} Rerun recordings to {out / 'recordings'}")
    return json_safe(results)


def _median_or_none(values):
    values = np.asarray(values, dtype=float)
    return float(np.nanmedian(values)) if np.isfinite(values).any() else None
