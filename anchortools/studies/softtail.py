"""Reproduce the paper's soft-tail study (Sec. IV-A, Fig. 6 f-h) on the simulated two-pump tail or
on measured data.

``anchortools reproduce softtail --preset quick --out DIR``, for each data seed of the preset:

1. generates the data set if it is missing (:mod:`.softtail_protocol`: static holds for D2,
   0.25 Hz antagonistic switching for D1, 0.5 and 1 Hz switching at the same PWM levels for
   the test) or reads the user's (``--data``, e.g. imported with ``anchortools data import``);
2. runs the paper's protocol (:func:`anchortools.analysis.study.run_study`: hyper-parameters selected
   by one-step validation RMSE on a split of the training runs, the test runs never used to
   choose) for EQUILIBRIUM PRIOR, RESIDUAL, HYBRID and the neural variants, with the same code
   as the arm;
3. scores the open-loop test rollouts per switching frequency: the angle RMSE of every run
   (deg), its mean over the runs (the paper's Fig. 6 f), and how often a rollout leaves the
   bending envelope (the largest static angle of D2, by more than ``envelope_margin_deg``);
4. states the paper's claims per data seed: HYBRID's reduction of the mean RMSE against
   EQUILIBRIUM PRIOR (paper: at least 51 %) and RESIDUAL (at least 74 %), the smallest over the
   shifted frequencies.

With the simulated plant it also gives the quasi-static error of every test frequency (RMSE
between the measured angle and the static angle of the current command: how far the test is
from a sequence of equilibria, a property of the data alone). Writes ``DIR/results.json``,
``DIR/report.md`` and the figures; ``--record`` adds Rerun recordings of the figure runs.

:mod:`.softtail_recordings` writes a simulated data seed as the CSV recordings of a real tail,
with the ``data import`` commands that make them a data set: the ``--data`` run on it gives the
native run's scores and claims exactly (tested), without the plant's diagnostics.

Test runs are grouped by their ``switching_hz`` label (``waveforms`` attribute of the D1 files;
``data import --label switching_hz=F`` sets it); runs without one are grouped by the
frequency estimated from their commands (:func:`switching_frequency`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from fmu_models import SoftTail
from fmu_models.soft_tail import HARDWARE_EFFECTS, HARDWARE_TRACKING, SoftTailHardwareParams

from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN, load_dataset
from anchortools.models.predictors import TABLE1_PREDICTORS
from anchortools.io.recording import record_state_trajectories
from anchortools.core.files import json_safe, write_json
from anchortools.core.rollouts import rollout_trajectories
from anchortools.core.samples import Trajectories
from anchortools.analysis.study import StudyConfig, run_study
from anchortools.versions import package_versions
from anchortools.studies.softtail_memory import LIFTS, memory_stage, mid_motion_rollouts
from anchortools.studies.softtail_protocol import (PROTOCOLS, SwitchingProtocol, generate_softtail_dataset,
                                                      plant_description)
from anchortools.studies.softtail_report import write_report
from anchortools.studies.stages import Stages, data_fingerprint

__all__ = ["HARDWARE_EFFECT_GROUPS", "PAPER", "PRESETS", "SoftTailConfig", "check_data_set", "reproduce_softtail", "run_softtail_data_set",
           "switching_frequency"]

#: The paper's soft-tail claims (Sec. IV-A): HYBRID's smallest reduction of the mean RMSE over
#: the shifted-frequency tests.
PAPER = {"hybrid_vs_equilibrium_prior": 0.51, "hybrid_vs_residual": 0.74}

#: The claims per data seed: name -> (HYBRID's variant, the other predictor, the paper's figure).
#: The first two are the paper's (memoryless predictors of the one-step stage); the others compare
#: the rollout-selected predictors of :mod:`.softtail_memory`, memoryless (``_h0``) and with the
#: chosen history (``_mem``), against both RESIDUAL forms. A claim whose predictors are missing is
#: left out.
CLAIMS = {
    "hybrid_vs_equilibrium_prior": ("hybrid", "equilibrium_prior", 0.51),
    "hybrid_vs_residual": ("hybrid", "residual", 0.74),
    "hybrid_h0_vs_residual_h0": ("hybrid_h0", "residual_h0", 0.74),
    "hybrid_h0_vs_residual_direct_h0": ("hybrid_h0", "residual_direct_h0", 0.74),
    "hybrid_mem_vs_equilibrium_prior": ("hybrid_mem", "equilibrium_prior", 0.51),
    "hybrid_mem_vs_residual_mem": ("hybrid_mem", "residual_mem", 0.74),
    "hybrid_mem_vs_residual_direct_mem": ("hybrid_mem", "residual_direct_mem", 0.74),
}

_FILES = (FILE_D2, FILE_TRAIN, FILE_TEST)

#: The hardware effects one at a time (``SoftTailConfig.effects``): name -> the parameters of
#: :data:`fmu_models.soft_tail.HARDWARE_EFFECTS` it turns on ("tracking": the tracking noise).
HARDWARE_EFFECT_GROUPS = {"wall": ("C_wall",), "creep": ("g_creep",), "hysteresis": ("r_hyst",),
                          "pump": ("pump2_flow", "duty_deadzone"), "tracking": ()}
#: The effect parameters with every effect off (the idealised plant).
_IDEAL_EFFECTS = {"C_wall": 0.0, "g_creep": 0.0, "tau_creep": HARDWARE_EFFECTS["tau_creep"], "r_hyst": 0.0,
                  "pump2_flow": 1.0, "duty_deadzone": 0.0}


def _grids() -> dict:
    # The tail's static map saturates (module fmu_models.soft_tail), so the anchor's input lift
    # is a candidate, as are the residual's lift and the default ridge weights and clips.
    anchor_lifts = ["identity", {"name": "hermite", "degree": 3}, {"name": "hermite", "degree": 5}]
    residual_lifts = ["identity", {"name": "hermite", "degree": 2}, {"name": "hermite", "degree": 3}]
    ridge = {"residual__alpha": [0.1, 1.0, 10.0], "residual__clip": [2.0, None]}
    return {
        "equilibrium_prior": {"anchor__alpha": [1e-3, 1e-1], "anchor__lift": anchor_lifts},
        "neural_prior": {},
        "residual": {**ridge, "residual__lift": residual_lifts},
        "hybrid": {**ridge, "anchor__lift": anchor_lifts, "residual__lift": residual_lifts},
        "neural_hybrid": {"residual__alpha": [1.0], "residual__clip": [2.0, None], "residual__lift": residual_lifts},
    }


@dataclass(frozen=True)
class SoftTailConfig:
    """What a soft-tail reproduction runs.

    Parameters
    ----------
    name : str
        The preset name, stored in the results.
    protocol : SwitchingProtocol
        Data-set design (generated data only).
    data_seeds : tuple of int
        Independently drawn data sets (phases, first pumps, measurement noise).
    predictors : tuple of str
        Predictors of :data:`anchortools.PRESETS` to evaluate.
    grids : dict
        Per predictor, the hyper-parameter candidates (see :class:`~anchortools.analysis.study.StudyConfig`).
    mlp : dict
        Overrides of the neural anchors' MLP.
    envelope_margin_deg : float
        A rollout leaves the bending envelope when its largest ``|theta|`` exceeds the envelope by
        more than this (deg).
    angle_unit : {"rad", "deg"}
        Unit of the stored angle (generated data: rad; imported data as measured).
    seed : int
        Seed of the fit / validation split.
    histories : tuple of int
        Histories of the rollout-validated predictors (:mod:`.softtail_memory`); empty: no
        memory stage.
    memory_alphas : tuple of float
        Their residual ridge weights.
    memory_lifts : tuple
        Their residual lifts (:data:`.softtail_memory.LIFTS`).
    plant : {"paper", "hardware"}
        The simulated tail: ``SoftTail()`` or ``SoftTail.hardware()`` (generated data only).
    mid_motion_s : float or None
        Also score every predictor on the test runs started this far (s) into each run, from
        the measured angle (and, with memory, the measured past); None: not scored.
    effects : tuple of str or None
        With ``plant="hardware"``, only these effects of :data:`HARDWARE_EFFECT_GROUPS` on (the
        others at their idealised values); None: all of them (``SoftTail.hardware()``).
    """

    name: str = "paper"
    protocol: SwitchingProtocol = PROTOCOLS["paper"]
    data_seeds: tuple = (0, 1, 2)
    predictors: tuple = TABLE1_PREDICTORS
    grids: dict = field(default_factory=_grids)
    mlp: dict = field(default_factory=dict)
    envelope_margin_deg: float = 2.0
    angle_unit: str = "rad"
    seed: int = 0
    histories: tuple = (0, 2, 5)
    memory_alphas: tuple = (1.0, 10.0)
    memory_lifts: tuple = LIFTS
    plant: str = "paper"
    mid_motion_s: float | None = None
    effects: tuple | None = None

    def __post_init__(self):
        unknown = set(self.effects or ()) - set(HARDWARE_EFFECT_GROUPS)
        if unknown or (self.effects is not None and self.plant != "hardware"):
            raise ValueError(f"SoftTailConfig.effects must be names of {sorted(HARDWARE_EFFECT_GROUPS)} with "
                             f"plant='hardware', got {self.effects!r}")
        if self.plant not in ("paper", "hardware"):
            raise ValueError(f"SoftTailConfig.plant must be 'paper' or 'hardware', got {self.plant!r}")
        if self.histories and 0 not in self.histories:
            raise ValueError(f"SoftTailConfig.histories must include 0 (the memoryless reference), got {self.histories!r}")
        if self.angle_unit not in ("rad", "deg"):
            raise ValueError(f"SoftTailConfig.angle_unit must be 'rad' or 'deg', got {self.angle_unit!r}")
        if not self.data_seeds or not all(isinstance(s, int) and s >= 0 for s in self.data_seeds):
            raise ValueError(f"SoftTailConfig.data_seeds must be non-negative integers, got {self.data_seeds!r}")
        for needed in ("equilibrium_prior", "residual", "hybrid"):
            if needed not in self.predictors:
                raise ValueError(f"SoftTailConfig.predictors must include {needed!r} (the paper's claims compare it)")

    @property
    def to_degrees(self) -> float:
        """Factor from the stored angle unit to degrees."""
        return float(np.rad2deg(1.0)) if self.angle_unit == "rad" else 1.0

    def to_dict(self) -> dict:
        return json_safe(asdict(self))

    def make_plant(self) -> SoftTail:
        """The simulated tail of this configuration."""
        if self.plant != "hardware":
            return SoftTail()
        if self.effects is None:
            return SoftTail.hardware()
        values = dict(_IDEAL_EFFECTS)
        for name in self.effects:
            values.update({k: HARDWARE_EFFECTS[k] for k in HARDWARE_EFFECT_GROUPS[name]})
        return SoftTail(SoftTailHardwareParams(**values), tracking=HARDWARE_TRACKING if "tracking" in self.effects
                        else None)


PRESETS = {
    "paper": SoftTailConfig("paper"),
    "quick": SoftTailConfig("quick", protocol=PROTOCOLS["quick"], data_seeds=(0,), histories=(0, 2),
                            memory_alphas=(10.0,), memory_lifts=(LIFTS[1],),
                            mlp={"anchor__hidden_layer_sizes": (32, 32), "anchor__max_iter": 400}),
    # SoftTail.hardware() under the paper's test conditions (softtail_protocol.PROTOCOLS["hardware"]);
    # the second table starts the test rollouts 8 s (half) into every run, from the measured past
    "hardware": SoftTailConfig("hardware", protocol=PROTOCOLS["hardware"], plant="hardware", mid_motion_s=8.0,
                               mlp={"anchor__hidden_layer_sizes": (32, 32), "anchor__max_iter": 400}),
}
# one effect at a time (the question of the report's drift section: which effect makes RESIDUAL drift);
# without the tracking noise the protocol's white noise (0.5 deg) and settling tolerance (0.5 deg) are the paper's
for _effect in HARDWARE_EFFECT_GROUPS:
    _protocol = PROTOCOLS["hardware"] if _effect == "tracking" else dataclasses.replace(
        PROTOCOLS["hardware"], name=f"hardware-{_effect}", noise_deg=0.5, settle_tol_deg=0.5)
    PRESETS[f"hardware-{_effect}"] = dataclasses.replace(PRESETS["hardware"], name=f"hardware-{_effect}",
                                                         protocol=_protocol, effects=(_effect,))



def _log(msg: str) -> None:
    print(f"[reproduce softtail] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- grouping and scores
def switching_frequency(u: np.ndarray, dt: float) -> float:
    """Switching frequency of antagonistic commands, from the instants the active pump changes.

    Parameters
    ----------
    u : array (T, 2)
        PWM duties of one run.
    dt : float
        Sample period (s).

    Returns
    -------
    float
        ``1 / (2 h)`` (Hz) with ``h`` the mean time between the first and the last change (s),
        exact for a regular switching sequence whatever its phase (to the sampling of the
        switches, ``dt / (n_changes - 1)`` in ``h``); with a single change, ``1 / (2 T dt)`` (a lower
        bound: at most one switch fitted in the run); 0 when the active pump never changes.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ValueError(f"switching_frequency needs two-pump commands (T, 2), got shape {u.shape}")
    sign = np.sign(u[:, 0] - u[:, 1])
    on = np.flatnonzero(sign != 0)  # samples with one pump ahead; ties (both off) keep the last
    changes = on[1:][np.diff(sign[on]) != 0]
    if len(changes) >= 2:
        return float((len(changes) - 1) / (2 * (changes[-1] - changes[0]) * dt))
    return 1.0 / (2 * len(u) * dt) if len(changes) == 1 else 0.0


def _label_hz(labels: list | None, i: int, what: str):
    """The ``switching_hz`` label of trajectory ``i`` (Hz), or None when it has none; a label
    that is not a positive finite number is refused."""
    if not labels or "switching_hz" not in labels[i]:
        return None
    given = labels[i]["switching_hz"]
    if isinstance(given, bool) or not isinstance(given, (int, float)) or not (np.isfinite(given) and given > 0):
        raise ValueError(f"{what} trajectory {i}: switching_hz label {given!r} is not a positive number of Hz")
    return float(given)


def _hz(value: float) -> float:
    return float(f"{value:.3g}")


def group_test_runs(ds, train_hz: float) -> dict:
    """Test-run indices per switching frequency, and which group is in distribution.

    Parameters
    ----------
    ds : Dataset
    train_hz : float
        The training frequency (Hz): a group within 10 % of it is in distribution.

    Returns
    -------
    dict
        ``{label: {"hz": f, "indices": [...], "in_distribution": bool, "source": "label"|"estimated"}}``,
        labels like ``"0.5 Hz"`` (frequencies to 3 significant digits), in increasing frequency.
    """
    labels = ds.metadata.get("trajectories", {}).get("test")
    groups: dict = {}
    for i in range(ds.test.n_traj):
        given = _label_hz(labels, i, "D1_test.h5")
        hz, source = (given, "label") if given is not None else (_hz(switching_frequency(ds.test.u[i], ds.dt)),
                                                                 "estimated")
        g = groups.setdefault(f"{hz:g} Hz", {"hz": hz, "indices": [], "source": source})
        g["indices"].append(i)
    for g in groups.values():
        g["in_distribution"] = bool(abs(g["hz"] - train_hz) <= 0.1 * train_hz)
    return dict(sorted(groups.items(), key=lambda kv: kv[1]["hz"]))


def training_frequency(ds) -> tuple[float, str]:
    """Switching frequency of the training runs (Hz), the median over the runs of their label,
    or of the frequency estimated from their commands where a run has none; and ``"label"``
    or ``"estimated"`` (any run estimated)."""
    labels = ds.metadata.get("trajectories", {}).get("train")
    values, source = [], "label"
    for i in range(ds.train.n_traj):
        given = _label_hz(labels, i, "D1_train.h5")
        if given is None:
            given, source = switching_frequency(ds.train.u[i], ds.dt), "estimated"
        values.append(given)
    return _hz(float(np.median(values))), source


def _run_rmse(x_true: np.ndarray, x_pred: np.ndarray, scale: float) -> np.ndarray:
    """Per-run angle RMSE (deg), inf for a rollout that failed."""
    err = (x_pred[..., 0] - x_true[..., 0]) * scale
    with np.errstate(invalid="ignore", over="ignore"):
        out = np.sqrt(np.mean(err**2, axis=1))
    return np.where(np.isfinite(out), out, np.inf)


def frequency_scores(ds, predictions: dict, groups: dict, envelope_deg: float, config: SoftTailConfig,
                     failed: dict | None = None) -> dict:
    """Per switching frequency and predictor: per-run RMSE (deg), its mean, completion, and
    how many rollouts leave the envelope.

    Parameters
    ----------
    ds : Dataset
    predictions : dict of name -> array (n_test, T, 1)
        Open-loop test rollouts (stored angle unit).
    groups : dict
        :func:`group_test_runs`.
    envelope_deg : float
        Bending envelope (deg).
    config : SoftTailConfig
    failed : dict of name -> str, optional
        Predictors that could not be fitted and why: each is a row with infinite RMSE, no
        completed run and its ``failed`` reason.

    Returns
    -------
    dict
        ``{label: {"hz", "in_distribution", "n_runs", "measured_peak_deg", "predictors": {name:
        {"rmse_deg": [...], "mean_rmse_deg", "completed", "outside_envelope", "peak_deg"}}}}``
        (and ``"failed"`` in the rows of the predictors that could not be fitted).
    """
    scale = config.to_degrees
    out = {}
    for label, g in groups.items():
        idx = np.asarray(g["indices"])
        truth = ds.test.x[idx]
        rows = {}
        for name, pred in predictions.items():
            p = pred[idx]
            rmse = _run_rmse(truth, p, scale)
            with np.errstate(invalid="ignore"):
                peak = np.nanmax(np.abs(p[..., 0]), axis=1) * scale
            rows[name] = {
                "rmse_deg": rmse.tolist(),
                "mean_rmse_deg": float(np.mean(rmse)),
                "completed": int(np.isfinite(p).all(axis=(1, 2)).sum()),
                "outside_envelope": int((peak > envelope_deg + config.envelope_margin_deg).sum()),
                "outside_per_run": [bool(v) for v in peak > envelope_deg + config.envelope_margin_deg],
                "peak_deg": float(np.max(peak)),
            }
        for name, reason in (failed or {}).items():
            rows[name] = {"rmse_deg": [np.inf] * len(idx), "mean_rmse_deg": np.inf, "completed": 0,
                          "outside_envelope": 0, "peak_deg": None, "failed": reason}
        out[label] = {"hz": g["hz"], "in_distribution": g["in_distribution"], "label_source": g["source"],
                      "measured_range_per_run_deg": [[float(np.min(t) * scale), float(np.max(t) * scale)]
                                                     for t in truth[..., 0]],
                      "n_runs": int(len(idx)), "measured_peak_deg": float(np.max(np.abs(truth)) * scale),
                      "predictors": rows}
    return out


def _reduction(ours: float, other: float):
    if not (np.isfinite(ours) and np.isfinite(other)) or other == 0:
        return None
    return float((other - ours) / other)


def claims(scores: dict) -> dict:
    """HYBRID's reduction of the mean RMSE against EQUILIBRIUM PRIOR and RESIDUAL, per shifted
    frequency and their minimum (the paper's "at least"), next to the paper's figures, for every
    claim of :data:`CLAIMS` whose predictors were scored.

    Parameters
    ----------
    scores : dict
        :func:`frequency_scores`.

    Returns
    -------
    dict
        ``{claim: {"per_frequency": {label: reduction}, "at_least", "paper", "holds", "reproduced"}}``;
        ``holds`` when the smallest reduction is positive, ``reproduced`` when it is at least
        the paper's less 10 points.
    """
    out = {}
    shifted = {k: v for k, v in scores.items() if not v["in_distribution"]}
    present = set(next(iter(scores.values()))["predictors"]) if scores else set()
    for name, (ours, other, paper) in CLAIMS.items():
        if ours not in present or other not in present:
            continue
        per = {label: _reduction(s["predictors"][ours]["mean_rmse_deg"], s["predictors"][other]["mean_rmse_deg"])
               for label, s in shifted.items()}
        values = [v for v in per.values() if v is not None]
        least = min(values) if values and len(values) == len(per) else None
        out[name] = {"per_frequency": per, "at_least": least, "paper": paper,
                     "holds": bool(least is not None and least > 0),
                     "reproduced": bool(least is not None and least >= paper - 0.10)}
    return out


def quasi_static_errors(ds, groups: dict, plant: SoftTail, scale: float) -> dict:
    """RMSE (deg) between the measured angle and the plant's static angle of the current command,
    per test frequency and for the training runs: how far each set is from a sequence of
    equilibria (a property of the data, not of any predictor)."""
    def rmse(x, u):
        return float(np.sqrt(np.mean((x[..., 0] - plant.static_angle(u)) ** 2)) * scale)

    out = {"train": rmse(ds.train.x, ds.train.u)}
    for label, g in groups.items():
        idx = np.asarray(g["indices"])
        out[label] = rmse(ds.test.x[idx], ds.test.u[idx])
    return out


def plant_summary(plant: SoftTail, levels) -> dict:
    """The plant's time constants and static angles at the protocol's levels (closed forms)."""
    levels = np.asarray(levels, dtype=float)
    theta = plant.static_angle(np.stack([levels, np.zeros_like(levels)], axis=-1))
    omega_n, zeta = plant.bending_mode(theta)
    return {"levels": levels.tolist(), "steady_pressure_kpa": plant.steady_pressure(levels).tolist(),
            "pressure_time_constant_s": plant.pressure_time_constant(levels).tolist(),
            "static_angle_deg": np.rad2deg(theta).tolist(), "bending_mode_hz": (omega_n / (2 * np.pi)).tolist(),
            "bending_zeta": zeta.tolist(), "bending_envelope_deg": float(np.rad2deg(plant.bending_envelope)),
            "dt": plant.dt}


def anchor_static_errors(predictors: dict, equilibria, scale: float) -> dict:
    """RMSE (deg) of every fitted equilibrium anchor's ``P(u)`` against D2, the data it was fitted on.

    Parameters
    ----------
    predictors : dict of name -> fitted AnchoredPredictor
    equilibria : Equilibria
    scale : float
        Stored angle unit to degrees.

    Returns
    -------
    dict of name -> float, for the predictors with an equilibrium anchor
    """
    out = {}
    for name, p in predictors.items():
        if p.anchor_ is None or not p.requires_equilibria:
            continue
        static = p.x_scaler_.inverse_transform(p.anchor_.predict(p.u_scaler_.transform(equilibria.u)))
        out[name] = float(np.sqrt(np.mean((static - equilibria.x) ** 2)) * scale)
    return out


def mid_motion_scores(ds, fitted: dict, groups: dict, envelope_deg: float, config: SoftTailConfig) -> dict:
    """:func:`frequency_scores` of rollouts started ``config.mid_motion_s`` into every test run,
    from the measured angle and (predictors with memory) the measured past.

    Parameters
    ----------
    ds : Dataset
    fitted : dict of name -> fitted predictor
    groups : dict
        :func:`group_test_runs`.
    envelope_deg : float
    config : SoftTailConfig

    Returns
    -------
    dict
        ``start_s``, ``start_sample`` and ``scores`` (:func:`frequency_scores` of the remainders).
    """
    start = int(round(config.mid_motion_s / ds.dt))
    x, u = ds.test.x, ds.test.u
    if not 0 < start < x.shape[1] - 1:
        raise ValueError(f"mid_motion_s = {config.mid_motion_s} s is not inside the {x.shape[1] * ds.dt:g} s test runs")
    rest = Trajectories(x[:, start:], u[:, start:], ds.dt, ds.test.layout)
    preds = {}
    for name, p in fitted.items():
        preds[name] = (mid_motion_rollouts(p, x, u, start) if start >= int(getattr(p, "history", 0))
                       else np.full(rest.x.shape, np.nan))
    view = SimpleNamespace(test=rest)
    return {"start_s": start * ds.dt, "start_sample": start,
            "scores": frequency_scores(view, preds, groups, envelope_deg, config)}


def noise_floor(ds) -> float | None:
    """RMS (deg) of the measurement error of a generated test run: the RMSE of a perfect predictor.

    The error is the protocol's white noise (``noise_deg``) plus, for a plant with tracking noise
    (``plant.tracking`` of the metadata), the AR(1) error (``std``) and the drift random walk
    (``drift``, started at 0): over a run of ``T`` samples its mean square is
    ``noise^2 + std^2 + drift^2 dt (T - 1) / 2``.

    Parameters
    ----------
    ds : Dataset

    Returns
    -------
    float or None
        None for data that do not state their noise (imported recordings).
    """
    noise = (ds.metadata.get("parameters") or {}).get("protocol", {}).get("noise_deg")
    if isinstance(noise, bool) or not isinstance(noise, (int, float)):
        return None
    tracking = (ds.metadata.get("plant") or {}).get("tracking") or {}
    std, drift = np.rad2deg(float(tracking.get("std", 0.0))), np.rad2deg(float(tracking.get("drift", 0.0)))
    T = ds.test.x.shape[1]
    return float(np.sqrt(float(noise) ** 2 + std**2 + drift**2 * ds.dt * (T - 1) / 2))


# ---------------------------------------------------------------------------- one data set
def _study_config(config: SoftTailConfig) -> StudyConfig:
    study = StudyConfig(predictors=config.predictors, grids=config.grids, seed=config.seed, s_len=1.0)
    for name in ("neural_prior", "neural_hybrid"):
        if name in study.fixed:
            study.fixed[name].update(config.mlp)
    return study


def check_data_set(ds, config: SoftTailConfig) -> tuple[float, str, dict]:
    """Refuse, in one line, a data set the soft-tail study cannot run on.

    Parameters
    ----------
    ds : Dataset
    config : SoftTailConfig

    Returns
    -------
    train_hz : float
        The training runs' switching frequency (Hz), :func:`training_frequency`.
    train_source : {"label", "estimated"}
    groups : dict
        :func:`group_test_runs`.

    Raises
    ------
    ValueError
        Not one state (the angle) and two pump inputs, training runs that never switch, an
        angle over 2 pi stored as radians, or no test run at a shifted frequency.
    """
    n_u = ds.equilibria.u.shape[1]
    if ds.layout.n_x != 1 or n_u != 2:
        hint = "; for the continuum arm use `anchortools reproduce continuum --data`" if ds.layout.has("p") else ""
        raise ValueError(f"{ds.path}: the soft-tail study needs one state (the measured angle) and two pump inputs, "
                         f"got n_x = {ds.layout.n_x}, n_u = {n_u}{hint}")
    train_hz, train_source = training_frequency(ds)
    if not train_hz > 0:
        raise ValueError(f"{ds.path}: the training runs never switch pumps (no switching frequency)")
    peak = max(float(np.max(np.abs(part))) for part in (ds.equilibria.x, ds.train.x, ds.test.x))
    if config.angle_unit == "rad" and peak > 2 * np.pi:
        raise ValueError(f"{ds.path}: the angle reaches {peak:.4g}, more than 2 pi: it looks like degrees; "
                         "use --angle-unit deg (angle_unit='deg')")
    groups = group_test_runs(ds, train_hz)
    if all(g["in_distribution"] for g in groups.values()):
        raise ValueError(f"{ds.path}: every test run switches at the training frequency ({train_hz:g} Hz); the study "
                         "needs shifted-frequency test runs (label them with switching_hz)")
    return train_hz, train_source, groups


def run_softtail_data_set(ds, config: SoftTailConfig, plant: SoftTail | None = None,
                          progress: bool = True) -> tuple[dict, dict]:
    """The soft-tail protocol on one data set.

    Parameters
    ----------
    ds : Dataset
        One-dimensional state (the measured angle); two pump commands.
    config : SoftTailConfig
    plant : SoftTail, optional
        The simulated plant the data came from (adds the quasi-static errors); None for measured data.
    progress : bool, default=True

    Returns
    -------
    results : dict
        JSON-ready: ``dataset``, ``groups``, ``envelope_deg``, ``scores`` (:func:`frequency_scores`),
        ``claims``, ``study`` (hyper-parameters, Table I over all test runs, certificates,
        timings, ``failed``: the reason of each predictor that could not be fitted, whose
        scores are rows with infinite RMSE), ``anchor_static_rmse_deg`` (:func:`anchor_static_errors`),
        ``quasi_static_error_deg`` (simulated plant only), ``noise_floor_deg`` (:func:`noise_floor`,
        generated data only).
    predictions : dict of name -> array (n_test, T, 1)
    """
    train_hz, train_source, groups = check_data_set(ds, config)
    scale = config.to_degrees
    envelope = float(np.max(np.abs(ds.equilibria.x[:, 0])) * scale)
    say = _log if progress else None
    study_config = _study_config(config)
    study = run_study(ds.equilibria, ds.train, ds.test, study_config, progress=say, keep_going=True)
    failed = study.summary["failed"]
    fitted, predictions = dict(study.predictors), dict(study.predictions)
    memory = None
    if config.histories:
        # the same fit / validation split as the one-step stage; the test runs are never used to choose
        fit_part, val_part = ds.train.split([1 - study_config.validation_fraction, study_config.validation_fraction],
                                            seed=study_config.seed)
        hybrid = study.summary["hyperparameters"].get("hybrid", {}).get("best_params", {})
        anchor = {k: v for k, v in hybrid.items() if k == "anchor__lift"}
        memory, extra = memory_stage(fit_part, val_part, ds.train, ds.equilibria, config.histories,
                                     config.memory_alphas, anchor, progress=say, lifts=config.memory_lifts)
        for name, p in extra.items():
            fitted[name] = p
            predictions[name] = rollout_trajectories(p, ds.test)
    scores = frequency_scores(ds, predictions, groups, envelope, config, failed)
    results = {
        "dataset": study.summary["dataset"],
        "train_hz": train_hz,
        "train_hz_source": train_source,
        "groups": groups,
        "envelope_deg": envelope,
        "train_range_deg": [float(np.min(ds.train.x) * scale), float(np.max(ds.train.x) * scale)],
        "noise_floor_deg": noise_floor(ds),
        "scores": scores,
        "claims": claims(scores),
        "study": {k: study.summary[k] for k in ("hyperparameters", "table1", "certificates", "timings", "failed")},
        "anchor_static_rmse_deg": anchor_static_errors(study.predictors, ds.equilibria, scale),
        "memory": memory,
    }
    if config.mid_motion_s is not None:
        results["mid_motion"] = mid_motion_scores(ds, fitted, groups, envelope, config)
        results["mid_motion_claims"] = claims(results["mid_motion"]["scores"])
    if plant is not None:
        results["quasi_static_error_deg"] = quasi_static_errors(ds, groups, plant, scale)
    return json_safe(results), predictions


# ---------------------------------------------------------------------------- entry point
def _given_dataset(data_dir, config: SoftTailConfig):
    """The user's data set, read and checked (:func:`check_data_set`) before anything is written."""
    missing = [f for f in _FILES if not (Path(data_dir) / f).is_file()]
    if missing:
        raise FileNotFoundError(f"no data set in {data_dir} (missing {', '.join(missing)}); omit --data to "
                                "generate one")
    ds = load_dataset(data_dir)
    check_data_set(ds, config)
    return ds


def _dataset(out: Path, given, config: SoftTailConfig, seed: int, plant: SoftTail, progress: bool):
    if given is not None:
        return given
    target = out / f"seed{seed}" / "data"
    if all((target / f).is_file() for f in _FILES):
        try:
            ds = load_dataset(target)
            stored = (ds.metadata.get("parameters") or {}).get("protocol")
            # the whole description: parameters and the tracking noise (an output-side effect, not a parameter)
            same_plant = json_safe(ds.metadata.get("plant") or {}) == json_safe(plant_description(plant))
            if (stored == json_safe(config.protocol.to_dict()) and ds.metadata.get("seeds", {}).get("data") == seed
                    and same_plant):
                return ds
        except (OSError, ValueError) as exc:
            _log(f"{target} does not read back ({exc}); generating it again")
    if progress:
        _log(f"generating the soft-tail data set (protocol '{config.protocol.name}', seed {seed}) in {target}")
    generate_softtail_dataset(target, config.protocol, seed, plant)
    return load_dataset(target)


def _config_fingerprint(config: SoftTailConfig) -> str:
    return hashlib.sha256(json.dumps(config.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def _summary(per_seed: dict) -> dict:
    """Per claim, the measured values per seed and how many hold / reproduce; per frequency and
    predictor, the mean RMSE per seed."""
    seeds = list(per_seed)
    first = per_seed[seeds[0]]
    out = {"claims": {}, "mean_rmse_deg": {}}
    for name in first["claims"]:
        got = [per_seed[s]["claims"].get(name, {}) for s in seeds]
        out["claims"][name] = {"measured": [c.get("at_least") for c in got], "paper": first["claims"][name]["paper"],
                               "n": len(seeds), "holds": sum(bool(c.get("holds")) for c in got),
                               "reproduced": sum(bool(c.get("reproduced")) for c in got)}
    for label in first["scores"]:
        out["mean_rmse_deg"][label] = {
            name: [per_seed[s]["scores"].get(label, {}).get("predictors", {}).get(name, {}).get("mean_rmse_deg")
                   for s in seeds]
            for name in first["scores"][label]["predictors"]}
    return out


def reproduce_softtail(out_dir, preset: str = "quick", *, data_dir=None, config: SoftTailConfig | None = None,
                       progress: bool = True, record: bool = False) -> dict:
    """Run the soft-tail study (module docstring) and write its results, report and figures.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created): ``results.json``, ``report.md``, figures, ``seed<k>/data`` and
        ``.stages`` (the study of each finished data seed, reused by a rerun with the same
        configuration and data).
    preset : {"quick", "paper"}
        Used when ``config`` is not given.
    data_dir : path-like, optional
        A data set to study instead of generating one per data seed (then one "seed",
        ``"given"``, and no plant diagnostics).
    config : SoftTailConfig, optional
    progress : bool, default=True
        Status lines on stderr.
    record : bool, default=False
        Also write Rerun recordings of the figure runs to ``out_dir/recordings``.

    Returns
    -------
    dict
        The results (as written to ``results.json``).
    """
    if config is None:
        if preset not in PRESETS:
            raise ValueError(f"unknown soft-tail preset {preset!r}; choose from {sorted(PRESETS)}")
        config = PRESETS[preset]
    out = Path(out_dir)
    given = _given_dataset(data_dir, config) if data_dir is not None else None
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    plant = None if data_dir is not None else config.make_plant()
    seeds = ("given",) if data_dir is not None else config.data_seeds
    per_seed, first_predictions, first_ds = {}, None, None
    for seed in seeds:
        ds = _dataset(out, given, config, seed, plant, progress)
        if progress:
            _log(f"data seed {seed}: D2 {ds.equilibria.count_text()}, train {ds.train.count_text()}, "
                 f"test {ds.test.count_text()}")
        # a finished data seed is reused (same configuration and data): a rerun after an interruption resumes
        stages = Stages(out, f"{_config_fingerprint(config)}-{data_fingerprint(ds)}")
        name = "given" if seed == "given" else f"seed{seed}"
        res, predictions = stages.get(name), stages.get_arrays(name)
        if res is None or predictions is None:
            res, predictions = run_softtail_data_set(ds, config, plant, progress)
            stages.put_arrays(name, predictions)
            res = stages.put(name, res)
        elif progress:
            _log(f"data seed {seed}: reusing its finished study ({stages.dir / name}.json)")
        res["data_dir"] = str(ds.path)
        per_seed[str(seed)] = res
        if first_ds is None:
            first_ds, first_predictions = ds, predictions
    results = {
        "config": config.to_dict(),
        "paper": PAPER,
        "data": "given" if data_dir is not None else "generated",
        "plant": plant_summary(plant, config.protocol.levels) if plant is not None else None,
        "seeds": per_seed,
        "summary": _summary(per_seed),
        "mid_motion_summary": (_summary({k: {"claims": v["mid_motion_claims"], "scores": v["mid_motion"]["scores"]}
                                         for k, v in per_seed.items()}) if config.mid_motion_s is not None else None),
        "software": package_versions("python", "anchortools", "numpy", "scipy", "scikit-learn", "casadi"),
    }
    results["figures"] = write_report(out, results, first_ds, first_predictions, config)
    if record:
        results["recordings"] = _record(out, first_ds, first_predictions, results, config)
    results["timings"] = {"total_s": time.perf_counter() - t0}
    write_json(out / "results.json", results)
    return json_safe(results)


def _record(out: Path, ds, predictions: dict, results: dict, config: SoftTailConfig) -> list[str]:
    """Rerun recordings of the runs drawn in the rollout figures (first data seed)."""
    indices = results["figures"].get("rollout_indices", [])
    test = Trajectories(ds.test.x * config.to_degrees, ds.test.u, ds.dt, ds.layout)
    preds = {k: v * config.to_degrees for k, v in predictions.items()}
    paths = record_state_trajectories(out / "recordings", test, preds, state_names=("theta_deg",), indices=indices,
                                      names=[f"test{i}" for i in indices],
                                      metadata={"study": "softtail", "preset": config.name, "unit": "deg"})
    return [str(p) for p in paths]
