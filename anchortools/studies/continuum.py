"""Reproduce the paper's continuum-arm study (Sec. III-IV, Table I, Figs. 4-5, sweeps, baselines)
in three arm regimes and over several data seeds.

``anchortools reproduce continuum --preset quick --out DIR``, for each arm regime of the preset
(:data:`anchortools.studies.regimes.ARMS`: ``dynamic``, training below the OOD band; ``resonant``, the
same arm with training that reaches its first mode, the paper's shift as its text words it; and
``stiff``, an almost quasi-static one) and each data seed:

1. generates the data set if it is missing (Cosserat-rod arm, :mod:`fmu_models.rod`);
2. selects hyper-parameters on a validation split of the training trajectories, fits the five
   predictors, rolls them out on the OOD test set (Table I) and checks the certificates;
3. compares three ways of setting RESIDUAL's and HYBRID's hyper-parameters (the paper's fixed
   setting, one-step and rollout validation) and computes the diagnostics that explain the
   numbers (:mod:`.continuum_diagnostics`: learned modes, win rates; with the plant: the
   quasi-static error of the data and the frequency response of truth and predictors);
4. runs the extra baselines, and on the first data seed the D2-fraction, beta, lift and
   training-set-size sweeps;

then, per regime, summarises Table I and the claims over the seeds ("holds on k of n"), checks
the regime's rule (:func:`anchortools.studies.regimes.check_regime`) and, if the preset asks, draws the
regime map (error against the quasi-static error of test sets at multiples of the first mode);
with ``band_map``, it then runs the two-axis regime map (:mod:`.continuum_map`: training-band
centre x test-band centre on the dynamic arm's plant). It writes ``DIR/results.json``, ``DIR/report.md`` and the figures under ``DIR/<arm>/``.

Every stage stores its result in ``.stages/`` folders as soon as it finishes; a killed run
restarted with the same command and preset recomputes only the unfinished stages (a stage file
that does not read back is recomputed, with a warning). With several data sets or maps to
compute and several worker processes, they are computed in parallel into those stage files, and
the results are assembled from them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from anchortools.models.baselines.names import BASELINES as MODEL_BASELINES, baseline_params, make_baseline
from anchortools.data.dataset_files import Dataset, load_dataset
from anchortools.data.generation import generate_dataset
from anchortools.data.jobs import run_tasks
from anchortools.core.metrics import score_rollouts, tip_lag
from anchortools.studies.plant_diagnostics import frequency_response, plant_rollout, quasi_static_error
from anchortools.models.predictors import make_predictor
from anchortools.io.recording import record_results
from anchortools.studies.regimes import ARMS, ArmRegime, describe_rule, regime_figures
from anchortools.core.files import json_safe, write_json
from anchortools.core.rollouts import rollout_trajectories
from anchortools.core.samples import Trajectories
from anchortools.analysis.study import StudyConfig, memory_params, run_study
from anchortools.versions import package_versions
from anchortools.studies.continuum_certified import CertifiedGrid, beats, run_certified
from anchortools.studies.continuum_map import BAND_MAPS, BandMap, run_band_map
from anchortools.studies.continuum_diagnostics import (
    authors_code,
    dominant_modes,
    residual_forms,
    selection_modes,
    win_rates,
)
from anchortools.studies.continuum_report import write_figures, write_report
from anchortools.studies.stages import Stages as _Stages
from anchortools.studies.stages import data_fingerprint as _data_fingerprint

__all__ = ["BASELINES", "PAPER", "PRESETS", "ContinuumConfig", "Persistence", "baseline_overrides", "reproduce_continuum",
           "run_data_set", "run_regime"]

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

#: The paper's fixed setting of RESIDUAL and HYBRID, one of the three selection modes compared.
PAPER_FIXED = {
    "residual": {k: v for k, v in SWEEP_PARAMS.items() if k in ("residual__alpha", "residual__clip", "clip_x", "clip_u")},
    "hybrid": dict(SWEEP_PARAMS),
}

#: Predictors drawn in the regime map.
MAP_PREDICTORS = ("equilibrium_prior", "residual", "hybrid", "neural_hybrid")


@dataclass(frozen=True)
class ContinuumConfig:
    """What a reproduction runs.

    Parameters
    ----------
    name : str
        Label of the protocol (the preset name), stored in the results.
    arms : tuple of str
        Arm regimes studied (keys of :data:`anchortools.studies.regimes.ARMS`), in report order.
    data_seeds : tuple of int
        Seeds of the independently drawn data sets per regime (new input draws, same arm);
        the sweeps and figures use the first.
    data_preset : str
        Size preset (``"quick"`` or ``"paper"``) of the generated data sets.
    mlp : dict
        Overrides of the neural anchors' MLP (``anchor__hidden_layer_sizes``, ``anchor__max_iter``).
    d2_fractions, d2_seeds : D2-fraction sweep (fraction of D2 kept, seeds per fraction).
    betas, beta_seeds : beta sweep.
    n_train_values, n_train_seeds : data-efficiency sweep over training trajectories.
    lifts : tuple of str
        Residual lifts of the lift ablation (besides identity).
    baselines : tuple of str
        Extra baselines (see :data:`BASELINES`; ``<key>_h<k>``: with k past samples).
    baseline_params : dict
        Per baseline, constructor overrides (e.g. a smaller MLP for the quick preset); a
        ``<key>_h<k>`` also takes those of ``<key>`` (:func:`baseline_overrides`).
    fit_fraction : float
        Share of the training trajectories each seeded sweep run fits on (the artifact uses 70 %).
    seed : int
        Master seed of the splits and sweeps.
    response_frequencies : tuple of float
        Frequencies (Hz) of the frequency-response diagnostic.
    response_amplitude : float
        Amplitude (m) of its sinusoidal pull of tendon 1.
    quasi_static_stride : int
        Every how many samples the quasi-static error is evaluated (one equilibrium solve each).
    map_scales : tuple of float
        Regime map: dominant test frequencies as multiples of the first mode (empty: no map).
    map_n_test : int
        Test trajectories per regime-map point.
    certified : CertifiedGrid or None
        Candidates of the certified anchored predictor (issue 16, :mod:`.continuum_certified`);
        None: no such stage.
    intercepts : bool
        Fit the ridge regressions of the linear anchors and of the residuals with an
        unpenalised intercept (the toolkit's default); False fits them without, as the authors'
        code does (Table I, the selection and the selection modes; the sweeps keep the default).
    authors_code : bool
        Measure the two remaining differences from the authors' code per data set
        (:func:`~anchortools.studies.continuum_diagnostics.authors_code`).
    band_map : BandMap or None
        The two-axis regime map (training-band centre x test-band centre, :mod:`.continuum_map`),
        run once per invocation on the dynamic arm's plant; None: no such map.
    """

    name: str
    arms: tuple = ("dynamic", "stiff")
    data_seeds: tuple = (0, 1, 2)
    data_preset: str = "paper"
    mlp: dict = field(default_factory=dict)
    d2_fractions: tuple = (0.1, 0.25, 0.5, 0.75, 1.0)
    d2_seeds: int = 5
    betas: tuple = (0.25, 0.5, 0.75)
    beta_seeds: int = 10
    n_train_values: tuple = (3, 6, 12, 21)
    n_train_seeds: int = 5
    lifts: tuple = ("quadratic",)
    baselines: tuple = ("persistence", "dmdc", "edmdc", "n4sid", "sindyc", "mlp")
    baseline_params: dict = field(default_factory=dict)
    fit_fraction: float = 0.7
    seed: int = 0
    response_frequencies: tuple = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0)
    response_amplitude: float = 0.005
    quasi_static_stride: int = 2
    map_scales: tuple = (0.15, 0.3, 0.5, 0.75, 1.0, 1.5)
    map_n_test: int = 8
    certified: CertifiedGrid | None = field(default_factory=CertifiedGrid)
    intercepts: bool = True
    authors_code: bool = True
    band_map: BandMap | None = field(default_factory=lambda: BAND_MAPS["coarse"])

    def fingerprint(self, without: tuple = ()) -> str:
        """Hash of the settings, leaving out the fields named in ``without``.

        Parameters
        ----------
        without : tuple of str
            Fields the caller's results do not depend on.

        Returns
        -------
        str
            16 hex digits.
        """
        settings = {k: v for k, v in asdict(self).items() if k not in without}
        return hashlib.sha256(json.dumps(json_safe(settings), sort_keys=True).encode()).hexdigest()[:16]


#: Settings a data set's own stages do not depend on (which arms and seeds run, the regime map):
#: changing them keeps every finished data-set stage.
_NOT_PER_DATA_SET = ("arms", "data_seeds", "map_scales", "map_n_test", "certified", "band_map", "authors_code")
#: Settings a regime's stages do not depend on.
_NOT_PER_REGIME = ("arms", "data_seeds", "certified", "band_map", "authors_code")


#: The latent-state candidates of the paper preset's certified stage: order x block rows x
#: output rank, the grid of ``examples/arm_regimes/latent_vs_baselines.py`` (fixed before any
#: score was seen; about 60 s per paper-size data set for both anchors).
PAPER_LATENT = tuple({"order": n, "block_rows": i, "output_rank": r} for n in (4, 8, 16, 32) for i in (4, 8)
                     for r in (8, 32))

#: ``quick`` (the README's main command): the dynamic arm, one data seed, reduced sweeps and
#: MLPs, no regime map. ``paper``: the three arms (``dynamic``, ``resonant``, ``stiff``), three data
#: seeds, the paper's sweeps, the regime map per arm and the coarse two-axis map, DMDc with two
#: past samples among the baselines (``dmdc_h2``, about 1 s per data set), the MLP with an identity
#: activation (``mlpaffine``, the ablation of its nonlinearity: where the MLP leads, the report says
#: whether its nonlinearity is why; 12-30 s per data set), and the latent-state
#: anchored candidates of :data:`PAPER_LATENT` in the certified stage. ``mlp_h2`` is left out:
#: 55 s per data set (nine of them) on a preset over its time goal, and on the dynamic arm's
#: seed-0 data the MLP with two past samples was worse than without (10.97 vs 6.70 cm backbone).
PRESETS = {
    "quick": ContinuumConfig(
        "quick", arms=("dynamic",), data_seeds=(0,),
        mlp={"anchor__hidden_layer_sizes": (64, 128), "anchor__max_iter": 100}, d2_seeds=2, beta_seeds=3, n_train_seeds=2,
        baseline_params={"mlp": {"hidden_layer_sizes": (256, 256), "max_iter": 40}}, map_scales=(),
        certified=CertifiedGrid(multistep=((4, 50),), alphas=(10.0,)), band_map=None, authors_code=False,
    ),
    "paper": ContinuumConfig("paper", arms=("dynamic", "resonant", "stiff"),
                             baselines=(*ContinuumConfig.baselines, "dmdc_h2", "mlpaffine"),
                             certified=CertifiedGrid(latent=PAPER_LATENT)),
}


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


class Persistence:
    """The persistence baseline: the rollout repeats its initial state (x_k = x_0), nothing is fitted.

    It is the error of predicting no motion at all; a model that does not beat it has learned
    nothing usable open loop.
    """

    def fit(self, trajectories, equilibria=None):
        """Nothing to fit.

        Parameters
        ----------
        trajectories : Trajectories
            Ignored.
        equilibria : Equilibria, optional
            Ignored.

        Returns
        -------
        Persistence
        """
        return self

    def get_params(self) -> dict:
        """No hyper-parameters.

        Returns
        -------
        dict
        """
        return {}

    def rollout(self, x0, u):
        """``x0`` repeated over the horizon of ``u``.

        Parameters
        ----------
        x0 : array (n, n_x)
        u : array (n, H, n_u)

        Returns
        -------
        array (n, H + 1, n_x)
        """
        x0 = np.asarray(x0, dtype=float)
        return np.repeat(x0[:, None, :], np.asarray(u).shape[1] + 1, axis=1)


#: Extra baselines: name -> (class, constructor kwargs): persistence and
#: :data:`anchortools.models.baselines.names.BASELINES`. Those with a ``history`` parameter (dmdc,
#: edmdc, sindyc, mlp) also come with memory as ``<name>_h<k>``, e.g. ``"dmdc_h2"``: the same
#: baseline with ``history=k`` (delay embedding, :mod:`anchortools.models.baselines._embedding`).
BASELINES = {"persistence": (Persistence, {}), **MODEL_BASELINES}


def _make_baseline(name: str, overrides: dict):
    """The unfitted baseline ``name`` (a :data:`BASELINES` key, or ``<key>_h<k>`` with history k)."""
    return make_baseline(name, overrides, BASELINES)


def baseline_overrides(config, name: str) -> dict:
    """The constructor overrides of the baseline ``name``: ``config.baseline_params`` of its
    family (``"mlp"`` for ``"mlp_h2"``, so a variant with memory keeps the preset's network size),
    updated with the name's own entry.

    Parameters
    ----------
    config : ContinuumConfig or BandMap
        Has ``baseline_params``.
    name : str
        A baseline name (:data:`BASELINES`).

    Returns
    -------
    dict
    """
    return baseline_params(config.baseline_params, name)


def run_baselines(ds, config, std, progress) -> dict:
    """Each extra baseline fitted on all training trajectories and rolled out on the OOD set;
    a baseline whose optional library is missing is reported as skipped, with the reason."""
    out = {}
    for name in config.baselines:
        model = _make_baseline(name, baseline_overrides(config, name))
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


# ---------------------------------------------------------------------------- data and plant
_FILES = ("D2_dataset.h5", "D1_train.h5", "D1_test.h5")


def _given_dataset(data_dir) -> Dataset:
    """The data set the user names, refused in one line when it is missing (a typo never
    triggers a generation) or when its states are not a rod's: the study scores backbone
    positions, so the layout needs the field ``p`` (e.g. ``StateLayout.cosserat``)."""
    missing = [f for f in _FILES if not (Path(data_dir) / f).is_file()]
    if missing:
        raise FileNotFoundError(f"no data set in {data_dir} (missing {', '.join(missing)}); omit --data to generate one")
    ds = load_dataset(data_dir)
    layout = ds.layout
    if not layout.has("p"):
        names = f" ({', '.join(layout.state_names)})" if 0 < len(layout.state_names) <= 6 else ""
        raise ValueError(f"{data_dir}: the continuum study needs backbone positions in the state (a layout with "
                         f"the field 'p', as the continuum arm's); this data set has {layout.n_x} state(s){names} "
                         f"with fields {list(layout.fields) or 'none'} and {ds.equilibria.u.shape[1]} input(s)"
                         + ("; for the soft tail use `anchortools reproduce softtail --data`"
                            if layout.n_x == 1 and ds.equilibria.u.shape[1] == 2 else ""))
    if ds.test.n_traj == 0 or ds.train.n_traj < 2:
        raise ValueError(f"{data_dir}: need at least 2 training and 1 test trajectory")
    return ds


def _dataset(out: Path, data_dir, regime: ArmRegime | None, config: ContinuumConfig, seed: int, workers, progress):
    """The data set of one (regime, data seed): the user's (``data_dir``, a path or the
    :class:`Dataset` already read from it), or generated into ``out / "data"`` if it is not
    there yet."""
    if isinstance(data_dir, Dataset):
        ds, path = data_dir, Path(data_dir.path)
    elif data_dir is not None:
        ds, path = _given_dataset(data_dir), Path(data_dir)
    else:
        path = out / "data"
        if not all((path / f).is_file() for f in _FILES):
            _log(f"generating the '{regime.name}' arm data set (size '{config.data_preset}', seed {seed}) in {path}")
            generate_dataset(path, preset=regime.generation(config.data_preset), plant_factory=regime.plant,
                             workers=workers, seed=seed, progress=progress)  # prints its summary when progress is on
        ds = load_dataset(path)
    if ds.test.n_traj == 0 or ds.train.n_traj < 2:
        raise ValueError(f"{path}: need at least 2 training and 1 test trajectory")
    return ds, path


class _Plant:
    """The regime's plant, built (and its C code compiled) on first use only."""

    def __init__(self, regime: ArmRegime | None):
        self.regime, self._plant = regime, None

    def __bool__(self) -> bool:
        return self.regime is not None

    def get(self):
        if self._plant is None:
            self._plant = self.regime.plant()
        return self._plant


# ---------------------------------------------------------------------------- one data set
def _no_intercepts(name: str) -> dict:
    """The settings that fit predictor ``name``'s ridge regressions without an intercept."""
    out = {}
    if name in ("equilibrium_prior", "hybrid"):
        out["anchor__fit_intercept"] = False
    if name in ("residual", "hybrid", "neural_hybrid"):
        out["residual__fit_intercept"] = False
    return out


def _study_config(config: ContinuumConfig, out: Path) -> StudyConfig:
    study = StudyConfig(seed=config.seed, memory=str(out / ".stages" / "mlp"))
    for name in ("neural_prior", "neural_hybrid"):
        study.fixed[name].update(config.mlp)
    if not config.intercepts:
        for name in study.fixed:
            study.fixed[name].update(_no_intercepts(name))
    return study


def _paper_fixed(config: ContinuumConfig) -> dict:
    """:data:`PAPER_FIXED`, without intercepts when the configuration says so."""
    if config.intercepts:
        return PAPER_FIXED
    return {name: {**params, **_no_intercepts(name)} for name, params in PAPER_FIXED.items()}


def _fit_selected(ds, hyperparameters: dict, study: StudyConfig) -> dict:
    """The main study's predictors again (selected parameters, all training data); the neural
    anchors come from the memory directory, so this costs seconds."""
    return {name: make_predictor(name, **h["best_params"], **memory_params(name, study.memory)).fit(ds.train, ds.equilibria)
            for name, h in hyperparameters.items()}


def run_data_set(out: Path, ds, config: ContinuumConfig, *, sweeps: bool, plant: _Plant, progress: bool) -> tuple[dict, dict]:
    """Table I, claims, selection modes, baselines and diagnostics on one data set (and the
    sweeps if ``sweeps``); every stage cached in ``out/.stages``.

    Parameters
    ----------
    out : Path
        Folder of this data set's stages (``<run>/<arm>/seed<k>``).
    ds : Dataset
        The data set.
    config : ContinuumConfig
        The protocol.
    sweeps : bool
        Also run the D2-fraction, beta, training-size and lift sweeps.
    plant : _Plant
        The regime's plant (built on first use), or an empty one for a user's data set: then
        the plant diagnostics (quasi-static error, frequency response) are left out.
    progress : bool
        Show progress bars and status messages.

    Returns
    -------
    results : dict
        JSON-ready results of this data set.
    predictions : dict of name -> array (n_test, T, n_x)
        Table I rollouts on the test set, physical units.
    predictors : callable () -> dict of name -> fitted predictor
        The Table I predictors: those this call fitted, or, when every stage came from the
        cache, refitted with the selected parameters on first call (the neural anchors come
        from the memory directory).
    """
    stages = _Stages(out, f"{config.fingerprint(without=_NOT_PER_DATA_SET)}-{_data_fingerprint(ds)}")
    study = _study_config(config, out)
    fitted = {}
    timings = {}

    main = stages.get("main")
    predictions = stages.get_arrays("main") if main is not None else None
    if predictions is None:
        _log(f"{out}: Table I: selecting hyper-parameters on validation data and fitting the five predictors")
        t0 = time.perf_counter()
        # a predictor that cannot be fitted on these data (a neural anchor on a handful of
        # equilibria) is a row with its reason; the later stages use what could be fitted
        result = run_study(ds.equilibria, ds.train, ds.test, study, progress=_log if progress else None,
                           keep_going=True)
        if not result.predictors:
            raise ValueError(f"no Table I predictor can be fitted on {ds.metadata.get('source') or out}: "
                             + "; ".join(f"{k}: {v}" for k, v in result.summary["failed"].items()))
        in_dist = in_distribution_scores(ds, result.summary["hyperparameters"], study)
        # every Table I predictor z-scores with the same training statistics
        std = next(iter(result.predictors.values())).x_scaler_.std_
        main = stages.put("main", {**result.summary, "in_distribution": in_dist,
                                   "std": std, "seconds": time.perf_counter() - t0})
        predictions = stages.put_arrays("main", result.predictions)
        fitted = result.predictors
    timings["main_s"] = main["seconds"]

    def predictors():
        if not fitted:
            fitted.update(_fit_selected(ds, main["hyperparameters"], study))
        return fitted

    diag = stages.get("diagnostics")
    if diag is None:
        _log(f"{out}: diagnostics (selection modes, learned modes, win rates, quasi-static error)")
        t0 = time.perf_counter()
        diag = {
            "selection_modes": selection_modes(ds.equilibria, ds.train, ds.test, study, _paper_fixed(config),
                                               main["hyperparameters"]),
            "residual_forms": residual_forms(ds.train, ds.test, {
                "paper_fixed": PAPER_FIXED["residual"],
                "one_step": main["hyperparameters"].get("residual", {}).get("best_params", PAPER_FIXED["residual"])}),
            "dominant_modes": {name: dominant_modes(p) for name, p in predictors().items()},
            "win_rates": win_rates(ds.test, predictions),
        }
        if plant:
            diag["quasi_static_error"] = {
                part: quasi_static_error(plant.get(), getattr(ds, part).x, getattr(ds, part).u,
                                         every=config.quasi_static_stride, layout=ds.layout).to_dict()
                for part in ("train", "test")}
            diag["frequency_response"] = response_table(plant.get(), predictors(), config)
        diag = stages.put("diagnostics", {**diag, "seconds": time.perf_counter() - t0})
    timings["diagnostics_s"] = diag["seconds"]

    authors = stages.get("authors_code-v2") if config.authors_code else {"seconds": 0.0}
    if authors is None:
        _log(f"{out}: the two differences from the authors' code (intercepts, scoring clip)")
        t0 = time.perf_counter()
        authors = stages.put("authors_code-v2", {**authors_code(ds.equilibria, ds.train, ds.test, PAPER_FIXED),
                                              "seconds": time.perf_counter() - t0})
    timings["authors_code_s"] = authors["seconds"]

    sweep_results = {}
    if sweeps:
        jobs = {
            "d2_fraction": (sweep_d2_fraction, len(config.d2_fractions) * config.d2_seeds),
            "beta": (sweep_beta, len(config.betas) * config.beta_seeds),
            "n_train": (sweep_n_train, len(config.n_train_values) * config.n_train_seeds),
            "lift": (sweep_lift, 1 + len(config.lifts)),
        }
        for name, (fn, n_runs) in jobs.items():
            cached = stages.get(f"sweep_{name}")
            if cached is None:
                _log(f"{out}: sweep {name} ({n_runs} fits)")
                t0 = time.perf_counter()
                with tqdm(total=n_runs, desc=name, disable=not progress, file=sys.stderr) as bar:
                    res = fn(ds, config, bar.update)
                cached = stages.put(f"sweep_{name}", {**res, "seconds": time.perf_counter() - t0})
            sweep_results[name] = cached
            timings[f"sweep_{name}_s"] = cached["seconds"]

    baselines = stages.get("baselines")
    if baselines is None:
        _log(f"{out}: extra baselines: {', '.join(config.baselines)}")
        t0 = time.perf_counter()
        with tqdm(total=len(config.baselines), desc="baselines", disable=not progress, file=sys.stderr) as bar:
            res = run_baselines(ds, config, np.asarray(main["std"], dtype=float), bar.update)
        baselines = stages.put("baselines", {"models": res, "seconds": time.perf_counter() - t0})
    timings["baselines_s"] = baselines["seconds"]

    certified = None
    if config.certified is not None:
        # keyed by its own candidates' parameters too (not only the grid's fields, which do not
        # change when a candidate's settings do), so that changing them keeps every other stage
        name = "certified-" + hashlib.sha256(json.dumps(json_safe(config.certified.candidates()), sort_keys=True)
                                             .encode()).hexdigest()[:12]
        certified = stages.get(name)
        if certified is None:
            n = len(config.certified.candidates())
            _log(f"{out}: certified anchored predictor ({n} candidates by rollout validation, then an ablation)")
            res, _ = run_certified(ds, study, config.certified, config.mlp, progress=_log if progress else None)
            certified = stages.put(name, res)
        timings["certified_s"] = certified["seconds"]
        if certified.get("test") is not None:
            # a baseline skipped for a missing optional library is not a competitor that lost
            others = {**main["table1"], **{k: v for k, v in baselines["models"].items() if v.get("status") == "ok"}}
            certified["beats"] = beats(certified["test"], others)

    results = {
        "dataset": {**main["dataset"], "source": ds.metadata.get("source"), "assumptions": ds.metadata.get("assumptions", [])},
        "hyperparameters": main["hyperparameters"],
        "table1": main["table1"],
        "failed": main.get("failed", {}),
        "claims": claims(main["table1"]),
        "in_distribution": main["in_distribution"],
        "tip_lag_s": {name: _median_or_none(tip_lag(ds.test.x, pred, ds.layout, ds.dt)) for name, pred in predictions.items()},
        "diagnostics": {**{k: v for k, v in diag.items() if k != "seconds"},
                        **({"authors_code": {k: v for k, v in authors.items() if k != "seconds"}} if config.authors_code else {})},
        "baselines": baselines["models"],
        "certificates": main["certificates"],
        "timings": {**timings, "per_predictor": main["timings"]},
    }
    if sweeps:
        results["sweeps"] = sweep_results
    if certified is not None:
        results["certified"] = certified
    return json_safe(results), predictions, predictors


def response_table(plant, predictors: dict, config: ContinuumConfig) -> dict:
    """Gain and phase of the tip under a sinusoidal pull of tendon 1 about the unactuated arm,
    for the plant and each predictor (see :func:`anchortools.studies.plant_diagnostics.frequency_response`)."""
    u0 = np.zeros(plant.n_u)
    x0 = np.asarray(plant.equilibrium(u0).x, dtype=float)
    kwargs = {"frequencies": config.response_frequencies, "dt": plant.dt, "amplitude": config.response_amplitude}
    out = {"truth": frequency_response(plant_rollout(plant), x0, u0, **kwargs).to_dict()}
    for name, p in predictors.items():
        out[name] = frequency_response(p.rollout, x0, u0, **kwargs).to_dict()
    return out


# ---------------------------------------------------------------------------- one regime
def _summary(per_seed: dict) -> dict:
    """Across data seeds: Table I mean, spread, min and max per predictor and metric; per claim,
    on how many seeds HYBRID's reduction is positive ("holds") and within 10 points of the paper."""
    seeds = list(per_seed)
    table = {}
    # a predictor that could not be fitted on some data set is absent from its Table I: counted as failed there
    names = dict.fromkeys(name for s in seeds for name in (*per_seed[s]["table1"], *per_seed[s].get("failed", {})))
    for name in names:
        table[name] = {}
        for metric in ("state_rmse", "state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm", "tip_orientation_rmse_deg",
                       "completion_rate"):
            vals = np.array([np.nan if per_seed[s]["table1"].get(name, {}).get(metric) is None
                             else per_seed[s]["table1"][name][metric] for s in seeds], dtype=float)
            ok = vals[np.isfinite(vals)]
            table[name][metric] = {"mean": float(ok.mean()) if ok.size else None, "std": float(ok.std()) if ok.size else None,
                                   "min": float(ok.min()) if ok.size else None, "max": float(ok.max()) if ok.size else None,
                                   "n_failed": int(vals.size - ok.size)}
    claim_summary = {}
    for claim in per_seed[seeds[0]]["claims"]:
        measured = [per_seed[s]["claims"][claim]["measured"] for s in seeds]
        claim_summary[claim] = {
            "paper": PAPER["claims"][claim], "measured": measured, "n": len(seeds),
            "holds": sum(m is not None and m > 0 for m in measured),
            "reproduced": sum(bool(per_seed[s]["claims"][claim]["reproduced"]) for s in seeds),
        }
    out = {"seeds": seeds, "table1": table, "claims": claim_summary}
    certified = [per_seed[s].get("certified") for s in seeds]
    if all(c is not None for c in certified):
        out["certified"] = {
            "n": len(seeds),
            "beats_all": sum(bool((c.get("beats") or {}).get("all")) for c in certified),
            "backbone_rmse_cm": [(c.get("test") or {}).get("backbone_rmse_cm") for c in certified],
            "tip_rmse_cm": [(c.get("test") or {}).get("tip_rmse_cm") for c in certified],
            "not_beaten": [(c.get("beats") or {}).get("not_beaten") for c in certified],
        }
    return out


def run_regime(out: Path, regime: ArmRegime | None, config: ContinuumConfig, *, data_dir=None, workers=None,
               progress=True, figures=True, record=False) -> dict:
    """Every data seed of one arm regime (or the user's data set), the regime's rule checked on
    each seed, its regime map and its figures.

    Parameters
    ----------
    out : Path
        The regime's folder (``<run>/<arm>``).
    regime : ArmRegime or None
        The regime; None for the user's data set ``data_dir``.
    config : ContinuumConfig
        The protocol (its ``data_seeds``, sweeps, diagnostics and regime map).
    data_dir : path-like or Dataset, optional
        The user's data set (one data set, no plant), or the :class:`Dataset` read from it.
    workers : int, optional
        Processes for data generation.
    progress, figures, record : bool
        As for :func:`reproduce_continuum`.

    Returns
    -------
    dict
        ``arm`` (the regime's description), ``seeds`` (per data seed, the results of
        :func:`run_data_set`), ``summary`` (across seeds), and with a plant ``plant`` (the rule
        per seed) and ``regime_map``; ``figures`` (file names) when figures are written.
    """
    plant = _Plant(regime)
    seeds = (None,) if data_dir is not None else tuple(config.data_seeds)
    per_seed, first = {}, None
    for seed in seeds:
        seed_out = out if seed is None else out / f"seed{seed}"
        ds, path = _dataset(seed_out, data_dir, regime, config, seed, workers, progress)
        res, predictions, predictors = run_data_set(seed_out, ds, config, sweeps=seed == seeds[0], plant=plant,
                                                    progress=progress)  # the sweeps on the first seed
        res["dataset"]["path"] = str(path)
        per_seed["given" if seed is None else str(seed)] = res
        if first is None:
            first = (seed_out, ds, predictions, res, predictors)
    regime_results = {
        "arm": None if regime is None else regime.to_dict(),
        "seeds": per_seed,
        "summary": _summary(per_seed),
    }
    if plant:
        figures_, regime_map = _regime_stages(out, regime, config, plant, first, workers)
        regime_results["plant"] = _rule_per_seed(figures_, per_seed, regime.rule)
        if regime_map is not None:
            regime_results["regime_map"] = regime_map
    seed_out, ds, predictions, res, _ = first
    if figures:
        regime_results["figures"] = write_figures(out, res, ds, predictions)
    if record:
        paths = record_results(
            out / "recordings", ds.test, predictions, layout=ds.layout, dt=ds.dt,
            metadata={"data": res["dataset"]["path"], "preset": config.name, "arm": getattr(regime, "name", "given")},
            predictor_params={k: v["best_params"] for k, v in res["hyperparameters"].items()},
        )
        _log(f"wrote {len(paths)} Rerun recordings to {out / 'recordings'}")
    return regime_results


def _regime_stages(out: Path, regime: ArmRegime, config: ContinuumConfig, plant: _Plant, first: tuple, workers):
    """The regime's own stages: its plant quantities and, when the protocol has map scales, its
    regime map (None otherwise); ``first`` is what :func:`run_data_set` gave on the regime's
    first data seed, with its folder and data set in front."""
    # keyed by the protocol, the regime's definition and (the map's predictors) the first data set
    regime_key = hashlib.sha256(json.dumps(json_safe(regime.to_dict()), sort_keys=True).encode()).hexdigest()[:16]
    stages = _Stages(out, f"{config.fingerprint(without=_NOT_PER_REGIME)}-{regime_key}-{_data_fingerprint(first[1])}")
    figures_ = stages.get("plant_figures")
    if figures_ is None:
        _log(f"{out}: the regime's plant quantities (first mode, sag, tensions)")
        figures_ = stages.put("plant_figures", regime_figures(regime, data=False))
    regime_map = _regime_map(out, regime, plant, first, config, workers, stages) if config.map_scales else None
    return figures_, regime_map


def _rule_per_seed(figures: dict, per_seed: dict, rule: str = "dynamic") -> dict:
    """The regime's rule (:mod:`anchortools.studies.regimes`) with the quasi-static errors of each data
    seed's own training and test sets: the data clauses are checked on every seed."""
    out = {"figures": figures, "rule": rule, "per_seed": {}}
    for seed, res in per_seed.items():
        q = res["diagnostics"]["quasi_static_error"]
        clauses = describe_rule({**figures, "qs_train_cm": q["train"]["backbone_cm"], "qs_ood_cm": q["test"]["backbone_cm"]},
                                rule)
        out["per_seed"][seed] = {"clauses": clauses, "holds": all(c["holds"] for c in clauses)}
    out["holds_on"] = sum(r["holds"] for r in out["per_seed"].values())
    return out


def _regime_map(out, regime, plant, first, config, workers, stages) -> dict:
    """The seed-0 predictors rolled out on test sets whose dominant frequencies are fixed
    multiples of the arm's first mode (amplitudes of the regime's OOD distribution), against the
    quasi-static error of each test set."""
    cached = stages.get("regime_map")
    if cached is not None:
        return cached
    fitted = first[4]()
    predictors = {name: fitted[name] for name in MAP_PREDICTORS if name in fitted}
    f1 = stages.get("plant_figures")["mode_actuated_hz"]
    rows = []
    t0 = time.perf_counter()
    for scale in config.map_scales:
        band = (0.8 * scale * f1, 1.2 * scale * f1)
        inputs = dataclasses.replace(regime.test_inputs, frequency=band, name=f"map_{scale:g}")
        preset = dataclasses.replace(regime.generation(config.data_preset), name=f"map_{scale:g}", n_equilibria=1,
                                     n_train=1, n_test=config.map_n_test, test_inputs=inputs)
        map_dir = out / "regime_map" / f"scale_{scale:g}"
        generate_dataset(map_dir, preset=preset, plant_factory=regime.plant, workers=workers, seed=config.seed, progress=False)
        test = load_dataset(map_dir).test
        row = {"scale": scale, "frequency_band_hz": list(band),
               "quasi_static_error": quasi_static_error(plant.get(), test.x, test.u, every=config.quasi_static_stride,
                                                        layout=test.layout).to_dict()}
        for name, p in predictors.items():
            row[name] = _score(p, test)
        rows.append(row)
        _log(f"regime map {regime.name}: scale {scale:g} done")
    return stages.put("regime_map", {"first_mode_hz": f1, "runs": rows, "seconds": time.perf_counter() - t0})


# ---------------------------------------------------------------------------- driver
def reproduce_continuum(out_dir, preset="quick", *, data_dir=None, workers=None, config: ContinuumConfig | None = None,
                        progress: bool = True, figures: bool = True, record: bool = False) -> dict:
    """Run the study and write ``results.json``, ``report.md`` and figures into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output directory (created; finished stages found there are reused). Each arm regime
        gets ``out_dir/<arm>/``, each of its data seeds ``out_dir/<arm>/seed<k>/``.
    preset : {"quick", "paper"}
        Arms, data seeds, sweep sizes and MLP size (:data:`PRESETS`); ignored when ``config`` is given.
    data_dir : path-like, optional
        An existing data set (ours or the authors'), studied instead of the preset's arms
        (one data set, no plant diagnostics); generated per arm and seed if omitted.
    workers : int >= 1, optional
        Processes (None: one per CPU). With more than one part to compute (data sets, maps),
        the parts run in this many processes (at most one per part; each generates its data in
        one and needs up to about 2.4 GB on the paper preset); otherwise the data generation
        uses them.
    config : ContinuumConfig, optional
        A custom protocol (e.g. a reduced one for tests).
    progress : bool, default=True
        Show progress bars and status messages (on stderr).
    figures : bool, default=True
        Write the figures and ``report.md`` (False: only ``results.json``).
    record : bool
        Also write one Rerun recording per test trajectory (first data seed of each regime)
        into ``out_dir/<arm>/recordings``.

    Returns
    -------
    dict
        The contents of ``results.json``.
    """
    if config is None:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        config = PRESETS[preset]
    unknown = [a for a in config.arms if a not in ARMS]
    if unknown:
        raise ValueError(f"unknown arm regime(s) {unknown}; choose from {sorted(ARMS)}")
    for name, values in (("arms", config.arms), ("data seeds", config.data_seeds)):
        if len(set(values)) < len(values):
            raise ValueError(f"the {name} {list(values)} repeat an entry; give each once")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a whole number of at least 1, got {workers!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {out} exists and is not a folder")
    if data_dir is not None:
        data_dir = _given_dataset(data_dir)  # checked before the output folder is made
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    if data_dir is not None:
        plan = {"given": None}
    else:
        plan = {name: ARMS[name] for name in config.arms}
    if data_dir is None:
        _compute_in_parallel(out, config, workers, progress)
    regimes = {}
    for name, regime in plan.items():
        regimes[name] = run_regime(out / name, regime, config, data_dir=data_dir, workers=workers, progress=progress,
                                   figures=figures, record=record)
    band_map = None
    if config.band_map is not None and data_dir is None:
        band_map = _band_map(out, config, workers, progress)
    results = {
        "preset": config.name,
        "config": asdict(config),
        "regimes": regimes,
        "timings": {"total_s": time.perf_counter() - t_start,
                    "stages_s": _stage_seconds(regimes) + (band_map["seconds"] if band_map else 0.0),
                    "band_map_s": band_map["seconds"] if band_map else None},
        "paper": PAPER,
        "band_map": band_map,
        "software": package_versions("python", "anchortools", "numpy", "scipy", "scikit-learn", "casadi", "h5py"),
    }
    results = json_safe(results)
    write_json(out / "results.json", results)
    if figures:
        write_report(out, results)
    return results


def _band_map(out: Path, config: ContinuumConfig, workers, progress: bool) -> dict:
    spec = config.band_map
    _log(f"two-axis regime map ({len(spec.train_centres)} training x {len(spec.test_centres)} test bands on the "
         f"{spec.arm} arm)")
    return run_band_map(out / "band_map", spec, mlp=config.mlp, make_baseline=_make_baseline,
                        stages=_Stages(out / "band_map", "band-map-v1"), workers=workers, log=_log if progress else None)


# ---------------------------------------------------------------------------- parallel parts
@dataclass(frozen=True)
class _Part:
    """A part of a run that a worker process computes into its stage files: one generated data
    set (for a regime's first data seed, with the regime's own stages: sweeps, plant quantities,
    regime map) or the two-axis map. ``kind`` and ``index`` name it for the process pool."""

    kind: str  # "data set" or "band map"
    index: int
    out: str
    config: ContinuumConfig
    arm: str = ""
    seed: int = 0
    progress: bool = True

    def describe(self) -> str:
        return "the two-axis map" if self.kind == "band map" else f"{self.arm} seed {self.seed}"


def _compute_part(_plant, part: _Part) -> float:
    """Compute one part's stages (module level: runs in a worker process); returns its wall time
    (s). A failure is logged at once, naming the part (the pool reports it only once the parts
    already running have finished), and raised."""
    t0 = time.perf_counter()
    out, config = Path(part.out), part.config
    try:
        if part.kind == "band map":
            _band_map(out, config, 1, progress=part.progress)
            return time.perf_counter() - t0
        regime, first = ARMS[part.arm], part.seed == config.data_seeds[0]
        plant, seed_out = _Plant(regime), out / part.arm / f"seed{part.seed}"
        ds, _ = _dataset(seed_out, None, regime, config, part.seed, 1, progress=False)
        res, predictions, predictors = run_data_set(seed_out, ds, config, sweeps=first, plant=plant, progress=False)
        if first:
            _regime_stages(out / part.arm, regime, config, plant, (seed_out, ds, predictions, res, predictors), 1)
    except Exception as exc:
        _log(f"{part.describe()} failed ({type(exc).__name__}: {exc}); the run stops once the running parts have "
             "finished (their stages are kept)")
        raise RuntimeError(f"{part.describe()}: {exc}") from exc
    return time.perf_counter() - t0


def _parts(out: Path, config: ContinuumConfig, progress: bool = True) -> list[_Part]:
    """The run's parts, the longest first: the two-axis map, each regime's first data seed (with
    the regime's own stages), then the other seeds."""
    parts = [_Part("band map", 0, str(out), config)] if config.band_map is not None else []
    parts += [_Part("data set", 0, str(out), config, arm, seed) for seed in config.data_seeds for arm in config.arms]
    return [dataclasses.replace(p, index=i, progress=progress) for i, p in enumerate(parts)]


def _compute_in_parallel(out: Path, config: ContinuumConfig, workers, progress: bool) -> None:
    """With more than one worker process (``workers``; None: one per CPU) and more than one part,
    compute the run's parts (:func:`_parts`) in a process pool. Every result lands in its stage
    files, which the serial pass that follows reads back: the results do not depend on the
    number of processes, and a killed run resumes from the finished stages."""
    parts = _parts(out, config, progress)
    n = min(workers or os.cpu_count() or 1, len(parts))
    if n <= 1:
        return
    _log(f"computing the run's {len(parts)} parts (data sets with their stages, maps) in {n} processes")
    done = []

    def handle(part: _Part, seconds: float) -> None:
        done.append(part)
        _log(f"part {len(done)} of {len(parts)} done: {part.describe()} ({seconds:.0f} s)")

    run_tasks(parts, _compute_part, None, handle=handle, workers=n)


def _stage_seconds(regimes: dict) -> float:
    """Compute time of every stage of the results, whichever invocation computed it (s)."""
    total = 0.0
    for regime in regimes.values():
        for res in regime["seeds"].values():
            total += sum(v for k, v in res["timings"].items() if k.endswith("_s"))
        total += (regime.get("regime_map") or {}).get("seconds", 0.0)
    return total


def _median_or_none(values):
    values = np.asarray(values, dtype=float)
    return float(np.nanmedian(values)) if np.isfinite(values).any() else None
