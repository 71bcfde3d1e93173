"""Sec. IV-B benchmarks: pendulum-cart (Table II) and Van der Pol (Fig. 6 i-k) against residual Koopman.

HYBRID here is the physics-prior HYBRID (``physics_hybrid``: the template model's one-step RK4
map as the anchor, a ridge residual on ``[x_bar; u]``, with the core study's saturation
clip_r = 2, clip_x = clip_u = 8 in normalised units; an unsaturated variant is reported as an
ablation), compared with Bruder, Bombara & Wood's residual Koopman model ``K_c = K_p + gamma K_r``
in both of its modes (``faithful`` to the source paper, ``paper_described`` as the HYBRID paper
describes it), and with ``K_p``, ``K_d`` and the template model alone. Every method is fitted on
the same fit split and tuned on the same validation split (one-step RMSE); test rollouts never
enter selection. ``anchortools reproduce benchmarks --preset quick`` runs a reduced protocol in
about a minute; ``--preset paper`` the full one (about 5-7 minutes on 2 cores).
"""

from __future__ import annotations

import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "PendulumProtocol",
    "VanDerPolProtocol",
    "HybridGrid",
    "BenchmarkConfig",
    "PRESETS",
    "PAPER_TABLE2",
    "PAPER_VDP_MAX_KC_RATE",
    "reproduce_benchmarks",
    "add_arguments",
    "run",
]

#: The paper's Table II (pendulum-cart, |F| <= 1, n = 10 per horizon).
PAPER_TABLE2 = {
    "4s": {
        "hybrid": {"completion_rate": 1.0, "catastrophic_rate": 0.0, "median_rmse": 3.835, "win_rate": 0.6,
                   "stable_rmse": 5.095},
        "kc": {"completion_rate": 0.7, "catastrophic_rate": 0.3, "median_rmse": 4.144, "win_rate": 0.4,
               "stable_rmse": 3.398},
        "stable_n": 7,
    },
    "30s": {
        "hybrid": {"completion_rate": 1.0, "catastrophic_rate": 0.0, "median_rmse": 46.171, "win_rate": 0.5,
                   "stable_rmse": 62.793},
        "kc": {"completion_rate": 0.6, "catastrophic_rate": 0.4, "median_rmse": 70.455, "win_rate": 0.5,
               "stable_rmse": 59.756},
        "stable_n": 6,
    },
}
#: Fig. 6 (k): K_c's catastrophic-rollout rate reaches 4.44 % at some m; HYBRID stays at 0 %.
PAPER_VDP_MAX_KC_RATE = 0.0444

#: Method keys, in report order, with their display names.
METHODS = {
    "hybrid": "HYBRID (physics_hybrid)",
    "hybrid_unclipped": "HYBRID without saturation (ablation)",
    "kc_paper_described": "K_c paper_described",
    "kc_faithful": "K_c faithful",
    "kp": "K_p alone",
    "kd": "K_d alone",
    "physics_prior": "template model alone",
}
#: HYBRID variants (each is paired with every baseline) and the baselines.
HYBRIDS = ("hybrid", "hybrid_unclipped")
BASELINES = tuple(k for k in METHODS if k not in HYBRIDS)


# ============================================================================ configuration
@dataclass(frozen=True)
class HybridGrid:
    """Grid of HYBRID's hyper-parameters, searched by one-step validation RMSE.

    Attributes
    ----------
    lambda_r : tuple of float
        Ridge weights of the residual.
    lift_z : tuple of str
        Feature lifts of the residual regressor ``[x_bar; u]`` (normalised coordinates).
    """

    lambda_r: tuple = (1e-4, 1e-2, 1.0, 100.0)
    lift_z: tuple = ("identity", "quadratic", "hermite")
    #: Held fixed: the saturation of the core study (normalised residual output at +-2, states
    #: and inputs at +-8). The ablation variant ``hybrid_unclipped`` drops it.
    fixed: tuple = (("clip_r", 2.0), ("clip_x", 8.0), ("clip_u", 8.0))

    def as_grid(self) -> dict:
        return {"lambda_r": list(self.lambda_r), "lift_z": list(self.lift_z)}


@dataclass(frozen=True)
class PendulumProtocol:
    """Pendulum-cart protocol (state [phi (rad), phidot (rad/s)], force u (N)).

    Attributes
    ----------
    dt : float
        Sample period (s).
    n_substeps : int
        RK4 sub-steps per sample of the true and template simulators.
    force_bounds : tuple of float
        |F| bounds (N) of the forcing cases; each case trains and tests under its own bound.
    horizons_s : tuple of float
        Test horizons (s).
    n_train, train_duration_s : int, float
        Training trajectories and their length (s).
    n_validation : int
        Training trajectories held out (from the end) for one-step validation.
    n_test : int
        Fresh test trajectories per horizon.
    waypoint_spacing_s : float
        Spacing (s) of the piecewise-linear force waypoints, drawn U[-F, F].
    phi0_box : tuple of float
        phi0 ~ U[phi0_box] (rad); phidot0 = 0.
    noise_std : float
        Measurement noise added to training states after x0.
    hermite_degree, kp_state_box, kp_input_box, kp_samples
        Direct-encoding K_p: Hermite degree, Monte Carlo box and sample count.
    kc_ridges : tuple of float
        Ridge values searched (with gamma) by K_c paper_described.
    """

    dt: float = 0.02
    n_substeps: int = 10
    force_bounds: tuple = (1.0, 10.0)
    horizons_s: tuple = (4.0, 30.0)
    n_train: int = 10
    train_duration_s: float = 30.0
    n_validation: int = 1
    n_test: int = 10
    waypoint_spacing_s: float = 2.0
    phi0_box: tuple = (-np.pi / 2, 0.0)
    noise_std: float = 0.025
    hermite_degree: int = 6
    kp_state_box: tuple = (-10.0, 10.0)
    kp_input_box: tuple = (-10.0, 10.0)
    kp_samples: int = 1_000_000
    kc_ridges: tuple = (1e-8, 1e-6, 1e-4, 1e-2)


@dataclass(frozen=True)
class VanDerPolProtocol:
    """Van der Pol protocol (state [x1, x2], constant dummy input u = 1 that the plant ignores).

    Attributes
    ----------
    dt : float
        Sample period (s).
    n_systems : int
        Systems, one mu ~ U[mu_range] each.
    mu_guess : float
        The template's mu (the paper's rounded 0.72).
    n_train_traj, train_duration_s, train_box
        Training trajectories per system, their length (s) and the x0 box.
    noise_std : float
        Measurement noise added to training states after x0.
    validation_fraction : float
        Share of the shuffled pooled pairs held out for validation.
    m_values : tuple of int
        Fit-pair counts swept (nested subsets of the shuffled fit pool).
    n_test : int
        Test trajectories per system and test set.
    id_duration_s, id_box, ood_duration_s, ood_box
        In-distribution and out-of-distribution tests: length (s) and x0 box.
    hermite_degree, kp_state_box, kp_input_box, kp_samples
        Direct-encoding K_p settings ([17]'s VdP values by default).
    kc_ridges : tuple of float
        Ridge values searched (with gamma) by K_c paper_described.
    """

    dt: float = 0.02
    n_substeps: int = 10
    n_systems: int = 9
    mu_range: tuple = (0.0, 1.0)
    mu_guess: float = 0.72
    n_train_traj: int = 9
    train_duration_s: float = 9.0
    train_box: tuple = (-2.0, 2.0)
    noise_std: float = 0.025
    validation_fraction: float = 0.1
    m_values: tuple = (300, 400, 500, 600, 700, 800, 900, 1000, 1100)
    n_test: int = 10
    id_duration_s: float = 6.0
    id_box: tuple = (-2.0, 2.0)
    ood_duration_s: float = 12.0
    ood_box: tuple = (-3.0, 3.0)
    dummy_input: float = 1.0
    hermite_degree: int = 3
    kp_state_box: tuple = (-2.5, 2.5)
    kp_input_box: tuple = (0.0, 1.0)
    kp_samples: int = 10_000
    kc_ridges: tuple = (1e-8, 1e-6, 1e-4, 1e-2)


@dataclass(frozen=True)
class BenchmarkConfig:
    """Everything a run depends on besides the seed.

    Attributes
    ----------
    pendulum : PendulumProtocol
    van_der_pol : VanDerPolProtocol
    hybrid_grid : HybridGrid
    catastrophic_threshold : float
        A trial is catastrophic when its shared-prefix RMSE exceeds this or it did not complete.
    divergence_bound : float
        A rollout has failed from the first step whose state norm reaches this (or is non-finite).
    reductions : tuple of str
        Human-readable list of the departures from the full protocol (quick preset).
    """

    pendulum: PendulumProtocol = field(default_factory=PendulumProtocol)
    van_der_pol: VanDerPolProtocol = field(default_factory=VanDerPolProtocol)
    hybrid_grid: HybridGrid = field(default_factory=HybridGrid)
    catastrophic_threshold: float = 100.0
    divergence_bound: float = 1e6
    reductions: tuple = ()


PRESETS = {
    "paper": BenchmarkConfig(),
    "quick": BenchmarkConfig(
        pendulum=PendulumProtocol(kp_samples=100_000),
        van_der_pol=VanDerPolProtocol(n_systems=3, m_values=(300, 700, 1100), n_test=5),
        reductions=(
            "pendulum-cart K_p from 1e5 Monte Carlo samples instead of 1e6",
            "Van der Pol: 3 systems instead of 9, m in {300, 700, 1100} instead of 300..1100 step 100, "
            "5 test trajectories per system and test set instead of 10",
        ),
    ),
}


# ============================================================================ small helpers
def _rng(seed: int, *keys: int) -> np.random.Generator:
    """Independent generator per stage: the stage's numbers do not depend on other stages."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), *map(int, keys)]))


def _n_steps(duration_s: float, dt: float) -> int:
    return int(round(duration_s / dt))


def piecewise_linear_force(rng, n: int, n_steps: int, dt: float, bound: float, spacing_s: float) -> np.ndarray:
    """Random force: waypoints every ``spacing_s`` seconds drawn U[-bound, bound], linearly
    interpolated and clipped, held over each sample period.

    Returns
    -------
    array (n, n_steps + 1, 1)
        Force (N) at t_k = k dt; sample k is held from t_k to t_{k+1}.
    """
    t = np.arange(n_steps + 1) * dt
    tw = np.arange(0.0, t[-1] + spacing_s + 1e-9, spacing_s)
    u = np.stack([np.interp(t, tw, rng.uniform(-bound, bound, tw.size)) for _ in range(n)])
    return np.clip(u, -bound, bound)[:, :, None]


def add_noise(rng, x: np.ndarray, std: float) -> np.ndarray:
    """Measurement noise on every sample except x0 (as [17])."""
    out = x.copy()
    out[:, 1:] += std * rng.standard_normal(out[:, 1:].shape)
    return out


def mark_divergence(x_pred: np.ndarray, bound: float) -> np.ndarray:
    """Copy of a rollout (n, T, n_x) that is NaN from the first step whose state norm is >= bound."""
    out = np.array(x_pred, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        bad = ~(np.linalg.norm(out, axis=2) < bound)
    first = np.where(bad.any(axis=1), bad.argmax(axis=1), out.shape[1])
    for i, k in enumerate(first):
        out[i, k:] = np.nan
    return out


def mean_euclidean_error(x_true, x_pred) -> np.ndarray:
    """[17]'s metric ``mean_t |x_hat_t - x_t|`` per trajectory (NaN when the rollout failed)."""
    return np.mean(np.linalg.norm(x_pred - x_true, axis=2), axis=1)


def _pairs_as_trajectories(x0, u0, x1, dt):
    """One-step transitions as two-sample trajectories (so pooled, shuffled pairs can be fitted)."""
    from ..samples import Trajectories

    return Trajectories(np.stack([x0, x1], axis=1), np.stack([u0, u0], axis=1), dt)


class _Progress:
    """Per-stage lines on stderr with the elapsed time."""

    def __init__(self, enabled: bool):
        self.enabled = bool(enabled)
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[benchmarks {time.perf_counter() - self.t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


# ============================================================================ fitting
def fit_direct_encoding_prior(plant, degree, state_box, input_box, n_samples, dt, seed):
    """K_p by direct encoding of ``plant``'s vector field (Monte Carlo over the box)."""
    from ..baselines import DirectEncodingKoopman
    from ..features import HermiteLift

    return DirectEncodingKoopman(plant.rhs_function(), plant.param_vector(), lift=HermiteLift(int(degree)),
                                 state_box=tuple(state_box), input_box=tuple(input_box), n_samples=int(n_samples),
                                 dt=dt, random_state=int(seed)).fit()


def fit_hybrid(prior_step, grid: HybridGrid, fit, validation, saturate: bool = True):
    """physics_hybrid with hyper-parameters chosen by one-step validation RMSE (with the grid's
    fixed saturation when ``saturate``, without any for the ablation).

    Returns
    -------
    predictor : fitted PhysicsHybridPredictor (refitted on ``fit`` with the best parameters)
    log : dict
        Best parameters (without the prior Function), best score and the whole grid.
    """
    from ..predictors import make_predictor
    from ..selection import select_hyperparameters

    sel = select_hyperparameters("physics_hybrid", grid.as_grid(), equilibria=None, train=fit,
                                 validation=validation,
                                 fixed={"prior_step": prior_step, **(dict(grid.fixed) if saturate else {})})
    if not np.isfinite(sel.best_score):
        raise RuntimeError("HYBRID: every grid point failed to fit (non-finite validation RMSE)")
    predictor = make_predictor("physics_hybrid", **sel.best_params).fit(trajectories=fit)
    strip = lambda p: {k: v for k, v in p.items() if k != "prior_step"}  # noqa: E731
    log = {"best_params": strip(sel.best_params), "validation_one_step_rmse": sel.best_score,
           "grid": [{"params": strip(p), "validation_one_step_rmse": s} for p, s in sel.table]}
    return predictor, log


def fit_hybrid_variants(prior_step, grid: HybridGrid, fit, validation):
    """HYBRID with the fixed saturation and the unsaturated ablation: (models, logs) keyed by
    :data:`HYBRIDS`."""
    models, logs = {}, {}
    for key, saturate in zip(HYBRIDS, (True, False)):
        models[key], logs[key] = fit_hybrid(prior_step, grid, fit, validation, saturate=saturate)
    return models, logs


def fit_koopman_family(kp, ridges, fit, validation):
    """K_c in both modes on the same split, and K_d, with their logs.

    Returns
    -------
    models : dict  method key -> fitted model with ``rollout(x0, u)``
    log : dict  per mode: gamma, ridge, spectral radii of K_c, K_p, K_d and pair counts
    """
    from ..baselines import ResidualKoopman

    models, log = {}, {}
    for mode in ("paper_described", "faithful"):
        kwargs = {"ridge": list(ridges)} if mode == "paper_described" else {}
        kc = ResidualKoopman(kp, mode=mode, **kwargs).fit(fit, validation=validation)
        models[f"kc_{mode}"] = kc
        s = kc.summary()
        log[mode] = {k: s[k] for k in ("gamma", "ridge", "spectral_radius_Kc", "spectral_radius_Kp",
                                       "spectral_radius_Kd", "n_fit_pairs", "n_validation_pairs")}
    models["kd"] = models["kc_faithful"].data_model_
    models["kp"] = kp
    return models, log


def rollout_all(models: dict, x0, u, bound: float) -> dict:
    """Every model's rollout (n, T + 1, n_x), failed from the first step with |x| >= bound."""
    return {k: mark_divergence(m.rollout(x0, u), bound) for k, m in models.items()}


# ============================================================================ scoring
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
    from ..metrics import catastrophic_rate, shared_prefix_rmse, stable_subset_rmse, win_rate
    from ..rollouts import first_failure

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
    """``pairs[h][b]``: :func:`paired_scores` of every HYBRID variant h against every baseline b."""
    return {h: {b: paired_scores(x_true, preds[h], preds[b], threshold) for b in BASELINES} for h in HYBRIDS}


def solo_scores(x_true, pred, threshold: float) -> dict:
    """Completion, catastrophic rate (own full horizon) and RMSE of one method alone."""
    from ..rollouts import first_failure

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
    bounded by construction there, but not a prediction any more."""
    clip = getattr(model, "clip_x", None)
    if clip is None:
        return np.zeros(pred.shape[0], bool)
    xs = model.x_scaler_.transform(pred.reshape(-1, pred.shape[2])).reshape(pred.shape)
    with np.errstate(invalid="ignore"):
        return np.any(np.abs(xs) >= float(clip) * (1 - 1e-9), axis=(1, 2))


def score_all_solo(truth, preds: dict, models: dict, threshold: float) -> dict:
    """:func:`solo_scores` of every method; HYBRID variants also count their saturated trials."""
    out = {k: solo_scores(truth, p, threshold) for k, p in preds.items()}
    for k in HYBRIDS:
        out[k]["n_saturated"] = int(saturated_trials(models[k], preds[k]).sum())
    return out


# ============================================================================ pendulum-cart
def run_pendulum(cfg: BenchmarkConfig, seed: int, progress) -> tuple[dict, dict]:
    """Both forcing cases of the pendulum-cart benchmark.

    Returns
    -------
    results : dict  (JSON-ready: config, K_p log, per forcing case and horizon the paired scores)
    examples : dict  arrays for the figures (truth and rollouts of the longest horizon)
    """
    from fmu_models import PendulumCart

    from ..samples import Trajectories
    from ..physics import prior_from_plant

    p = cfg.pendulum
    true_plant = PendulumCart.true(dt=p.dt, n_substeps=p.n_substeps)
    template = PendulumCart.template(dt=p.dt, n_substeps=p.n_substeps)
    prior_step = prior_from_plant(template)
    t0 = time.perf_counter()
    kp = fit_direct_encoding_prior(template, p.hermite_degree, p.kp_state_box, p.kp_input_box, p.kp_samples,
                                   p.dt, seed)
    t_kp = time.perf_counter() - t0
    progress(f"pendulum-cart: K_p (Hermite degree {p.hermite_degree}, {p.kp_samples:.0e} samples) in {t_kp:.1f} s, "
             f"spectral radius {kp.spectral_radius_:.4f}")
    physics = _PhysicsPriorModel(prior_step)
    results = {"protocol": asdict(p), "kp": {"spectral_radius": kp.spectral_radius_, "seconds": t_kp,
                                             "random_state": int(seed)}, "cases": {}}
    examples = {}
    for ci, bound in enumerate(p.force_bounds):
        key = f"F{bound:g}"
        n_tr = _n_steps(p.train_duration_s, p.dt)
        rng = _rng(seed, 1, ci, 0)
        u = piecewise_linear_force(rng, p.n_train, n_tr, p.dt, bound, p.waypoint_spacing_s)
        x0 = np.stack([rng.uniform(*p.phi0_box, p.n_train), np.zeros(p.n_train)], axis=1)
        x_clean = true_plant.simulate_batch(u, x0)
        x = add_noise(rng, x_clean, p.noise_std)
        train = Trajectories(x, u, p.dt)
        n_fit = p.n_train - p.n_validation
        fit, val = train.subset(slice(0, n_fit)), train.subset(slice(n_fit, None))
        hybrids, hlog = fit_hybrid_variants(prior_step, cfg.hybrid_grid, fit, val)
        models, klog = fit_koopman_family(kp, p.kc_ridges, fit, val)
        models = {**hybrids, **models, "physics_prior": physics}
        progress(f"pendulum-cart |F| <= {bound:g}: fitted on {fit.n_traj} x {fit.n_steps} samples; HYBRID "
                 f"{hlog['hybrid']['best_params']}, gamma paper_described {klog['paper_described']['gamma']:.3g}, "
                 f"faithful {klog['faithful']['gamma']:.3g}")
        case = {"force_bound": bound, "hybrid_selection": hlog, "koopman": klog,
                "n_fit": fit.n_traj, "n_validation": val.n_traj,
                "template_mismatch_rms": template_mismatch_rms(true_plant, template, x_clean, u).tolist(),
                "horizons": {}}
        test_sets = {}
        for hi, horizon in enumerate(p.horizons_s):
            n_steps = _n_steps(horizon, p.dt)
            rng = _rng(seed, 1, ci, 1 + hi)
            ut = piecewise_linear_force(rng, p.n_test, n_steps, p.dt, bound, p.waypoint_spacing_s)
            xt0 = np.stack([rng.uniform(*p.phi0_box, p.n_test), np.zeros(p.n_test)], axis=1)
            truth = true_plant.simulate_batch(ut, xt0)
            preds = rollout_all(models, xt0, ut[:, :-1], cfg.divergence_bound)
            hkey = f"{horizon:g}s"
            case["horizons"][hkey] = {
                "n_test": p.n_test, "n_steps": n_steps,
                "pairs": all_pairs(truth, preds, cfg.catastrophic_threshold),
                "solo": score_all_solo(truth, preds, models, cfg.catastrophic_threshold),
            }
            if hi == len(p.horizons_s) - 1:
                examples[key] = {"t": np.arange(n_steps + 1) * p.dt, "u": ut[:, :, 0], "truth": truth, "preds": preds}
            test_sets[hkey] = (xt0, ut, truth)
            pair = case["horizons"][hkey]["pairs"]["hybrid"]["kc_paper_described"]
            progress(f"pendulum-cart |F| <= {bound:g}, {hkey}: completion HYBRID {pair['hybrid']['completion_rate']:.0%}"
                     f", K_c {pair['baseline']['completion_rate']:.0%}")
        clean = Trajectories(x_clean, u, p.dt)
        case["noise_free_hybrid"] = noise_free_hybrid(prior_step, cfg.hybrid_grid, clean.subset(slice(0, n_fit)),
                                                      clean.subset(slice(n_fit, None)), test_sets,
                                                      cfg.divergence_bound)
        results["cases"][key] = case
    return results, examples


def noise_free_hybrid(prior_step, grid: HybridGrid, fit, validation, tests: dict, bound: float) -> dict:
    """Diagnostic: HYBRID fitted and selected exactly as in the benchmark, but on the noise-free
    version of the same training data, rolled out on the same tests.

    Parameters
    ----------
    fit, validation : Trajectories
        Clean counterparts of the benchmark's fit and validation data.
    tests : dict
        name -> (x0 (n, n_x), u (n, T, n_u), truth (n, T + 1, n_x)).

    Returns
    -------
    dict with the selected parameters and, per test, completion rate and per-trial full-horizon
    RMSE (NaN where the rollout failed).
    """
    model, log = fit_hybrid(prior_step, grid, fit, validation)
    out = {"best_params": log["best_params"], "tests": {}}
    for name, (x0, u, truth) in tests.items():
        pred = mark_divergence(model.rollout(x0, u[:, :-1]), bound)
        with np.errstate(invalid="ignore"):
            r = np.sqrt(np.mean((pred - truth) ** 2, axis=(1, 2)))
        out["tests"][name] = {"completion_rate": float(np.isfinite(r).mean()), "rmse": r.tolist(),
                              "n_saturated": int(saturated_trials(model, pred).sum())}
    return out


def template_mismatch_rms(true_plant, template, x, u) -> np.ndarray:
    """RMS over the clean training samples of ``F_true(x, u) - F_template(x, u)`` per state entry:
    what the residual has to learn (a diagnostic for the report; never used for fitting).

    Parameters
    ----------
    x : array (n, T, n_x)  clean training states
    u : array (n, T, n_u)  their inputs

    Returns
    -------
    array (n_x,)
    """
    X, U = x[:, :-1].reshape(-1, x.shape[2]), u[:, :-1].reshape(-1, u.shape[2])
    return np.sqrt(np.mean((true_plant.one_step(X, U) - template.one_step(X, U)) ** 2, axis=0))


class _PhysicsPriorModel:
    """The template model alone, with a baseline's ``rollout(x0, u)``."""

    def __init__(self, prior_step):
        from ..physics import OneStepPrior
        from ..rollouts import rollout_map

        self._prior = OneStepPrior(prior_step)
        self._rollout_map = rollout_map

    def rollout(self, x0, u):
        return self._rollout_map(self._prior.predict, np.asarray(x0, float), np.asarray(u, float))


# ============================================================================ Van der Pol
def run_van_der_pol(cfg: BenchmarkConfig, seed: int, progress) -> tuple[dict, dict]:
    """The Van der Pol sweep over systems and m.

    Returns
    -------
    results : dict  (per test set and m: pooled catastrophic counts and rates per method, paired
                     scores against HYBRID per system; per system and m: selection and K_c logs)
    examples : dict  arrays of the first system at the largest m for the phase portraits
    """
    from fmu_models import VanDerPol, VanDerPolParams

    from ..physics import prior_from_plant

    v = cfg.van_der_pol
    template = VanDerPol(VanDerPolParams(mu=v.mu_guess, input_gain=0.0), dt=v.dt, n_substeps=v.n_substeps)
    prior_step = prior_from_plant(template)
    physics = _PhysicsPriorModel(prior_step)
    kp = fit_direct_encoding_prior(template, v.hermite_degree, v.kp_state_box, v.kp_input_box, v.kp_samples,
                                   v.dt, seed)
    progress(f"Van der Pol: K_p (Hermite degree {v.hermite_degree}, {v.kp_samples:.0e} samples), "
             f"spectral radius {kp.spectral_radius_:.4f}")
    tests = {"id": (v.id_duration_s, v.id_box), "ood": (v.ood_duration_s, v.ood_box)}
    m_values = [int(m) for m in v.m_values]
    counts = {t: {k: np.zeros(len(m_values), int) for k in METHODS} for t in tests}
    paired = {t: {b: [[] for _ in m_values] for b in METHODS} for t in tests}
    saturated = {t: np.zeros(len(m_values), int) for t in tests}
    systems, examples = [], {}
    for s in range(v.n_systems):
        rng = _rng(seed, 2, s, 0)
        mu = float(rng.uniform(*v.mu_range))
        plant = VanDerPol(VanDerPolParams(mu=mu, input_gain=0.0), dt=v.dt, n_substeps=v.n_substeps)
        n_tr = _n_steps(v.train_duration_s, v.dt)
        u = np.full((v.n_train_traj, n_tr + 1, 1), v.dummy_input)
        x_clean = plant.simulate_batch(u, rng.uniform(*v.train_box, (v.n_train_traj, 2)))
        x = add_noise(rng, x_clean, v.noise_std)
        x0, x1 = x[:, :-1].reshape(-1, 2), x[:, 1:].reshape(-1, 2)
        order = rng.permutation(x0.shape[0])
        n_val = int(round(v.validation_fraction * order.size))
        fit_idx, val_idx = order[: order.size - n_val], order[order.size - n_val:]
        if max(m_values) > fit_idx.size:
            raise ValueError(f"Van der Pol: m = {max(m_values)} exceeds the {fit_idx.size} fit pairs of a system")
        ones = lambda n: np.full((n, 1), v.dummy_input)  # noqa: E731
        val = _pairs_as_trajectories(x0[val_idx], ones(n_val), x1[val_idx], v.dt)
        test_data = {}
        for ti, (name, (duration, box)) in enumerate(tests.items()):
            trng = _rng(seed, 2, s, 1 + ti)
            n_steps = _n_steps(duration, v.dt)
            xt0 = trng.uniform(*box, (v.n_test, 2))
            ut = np.full((v.n_test, n_steps + 1, 1), v.dummy_input)
            test_data[name] = (xt0, ut, plant.simulate_batch(ut, xt0))
        sys_log = {"system": s, "mu": mu, "n_pairs": int(order.size), "n_fit_pool": int(fit_idx.size),
                   "n_validation": n_val, "cells": []}
        for j, m in enumerate(m_values):
            idx = fit_idx[:m]
            fit = _pairs_as_trajectories(x0[idx], ones(m), x1[idx], v.dt)
            hybrids, hlog = fit_hybrid_variants(prior_step, cfg.hybrid_grid, fit, val)
            models, klog = fit_koopman_family(kp, v.kc_ridges, fit, val)
            models = {**hybrids, **models, "physics_prior": physics}
            cell = {"m": m, "koopman": klog, "tests": {},
                    **{h: {k: hlog[h][k] for k in ("best_params", "validation_one_step_rmse")} for h in HYBRIDS}}
            for name, (xt0, ut, truth) in test_data.items():
                preds = rollout_all(models, xt0, ut[:, :-1], cfg.divergence_bound)
                solo = score_all_solo(truth, preds, models, cfg.catastrophic_threshold)
                pairs = all_pairs(truth, preds, cfg.catastrophic_threshold)
                for b in BASELINES:
                    paired[name][b][j].append(pairs["hybrid"][b])
                    counts[name][b][j] += pairs["hybrid"][b]["baseline"]["n_catastrophic"]
                # a HYBRID variant's count is taken in its pair with the reported K_c (paper_described)
                for h in HYBRIDS:
                    counts[name][h][j] += pairs[h]["kc_paper_described"]["hybrid"]["n_catastrophic"]
                    paired[name][h][j].append(pairs[h]["kc_paper_described"])
                saturated[name][j] += solo["hybrid"]["n_saturated"]
                cell["tests"][name] = {"solo": solo}
                if s == 0 and j == len(m_values) - 1:
                    examples[name] = {"truth": truth, "preds": preds, "mu": mu, "m": m}
            sys_log["cells"].append(cell)
        c0, c1 = x_clean[:, :-1].reshape(-1, 2), x_clean[:, 1:].reshape(-1, 2)
        m = m_values[-1]
        sys_log["noise_free_hybrid"] = {"m": m, **noise_free_hybrid(
            prior_step, cfg.hybrid_grid, _pairs_as_trajectories(c0[fit_idx[:m]], ones(m), c1[fit_idx[:m]], v.dt),
            _pairs_as_trajectories(c0[val_idx], ones(n_val), c1[val_idx], v.dt), test_data, cfg.divergence_bound)}
        systems.append(sys_log)
        progress(f"Van der Pol system {s + 1}/{v.n_systems} (mu = {mu:.3f}): {len(m_values)} values of m done; "
                 f"OOD K_c catastrophic so far {int(counts['ood']['kc_paper_described'].sum())} (paper_described), "
                 f"{int(counts['ood']['kc_faithful'].sum())} (faithful), HYBRID {int(counts['ood']['hybrid'].sum())}")
    n_trials = v.n_systems * v.n_test
    summary = {}
    for name in tests:
        summary[name] = {"n_trials_per_m": n_trials, "m": m_values, "methods": {},
                         "hybrid_n_saturated": saturated[name].tolist()}
        for k in METHODS:
            c = counts[name][k]
            entry = {"n_catastrophic": c.tolist(), "catastrophic_rate": (c / n_trials).tolist()}
            side = "hybrid" if k in HYBRIDS else "baseline"
            entry["median_shared_prefix_rmse"] = [
                float(np.median(np.concatenate([ps[side]["rmse"] for ps in paired[name][k][j]])))
                for j in range(len(m_values))]
            entry["win_rate_of_hybrid"] = [
                float(np.mean(np.concatenate([np.array(ps["hybrid"]["rmse"]) < np.array(ps["baseline"]["rmse"])
                                              for ps in paired[name][k][j]]))) for j in range(len(m_values))]
            summary[name]["methods"][k] = entry
    results = {"protocol": asdict(v), "kp": {"spectral_radius": kp.spectral_radius_, "random_state": int(seed)},
               "tests": summary, "systems": systems}
    return results, examples


# ============================================================================ figures
def hardest_trials(truth, preds: dict, keys, n: int = 3) -> np.ndarray:
    """Indices of the ``n`` test trials with the largest error of any of ``keys`` (a failed
    rollout counts as infinite error), hardest first -- the trials worth plotting."""
    worst = np.zeros(truth.shape[0])
    for k in keys:
        with np.errstate(invalid="ignore"):
            r = np.sqrt(np.mean((preds[k] - truth) ** 2, axis=(1, 2)))
        worst = np.maximum(worst, np.where(np.isfinite(r), r, np.inf))
    return np.argsort(-worst, kind="stable")[:n]


def figure_pendulum(example: dict, bound: float, out_dir) -> str:
    """phi(t) of the three hardest test trajectories: truth, HYBRID and both K_c modes."""
    from ..reports import new_figure, save_figure

    fig, axes = new_figure(3, 1, figsize=(8, 7), sharex=True)
    t = example["t"]
    trials = hardest_trials(example["truth"], example["preds"], ("hybrid", "kc_paper_described", "kc_faithful"))
    for i, ax in zip(trials, np.atleast_1d(axes)):
        ax.plot(t, example["truth"][i, :, 0], "k-", lw=1.5, label="ground truth")
        ax.plot(t, example["preds"]["hybrid"][i, :, 0], "C0-", lw=1, label="HYBRID")
        ax.plot(t, example["preds"]["kc_paper_described"][i, :, 0], "C3--", lw=1, label="K_c paper_described")
        ax.plot(t, example["preds"]["kc_faithful"][i, :, 0], "C2:", lw=1, label="K_c faithful")
        lim = 1.5 * np.nanmax(np.abs(example["truth"][i, :, 0])) + 0.5
        ax.set_ylim(-lim, lim)
        ax.set_ylabel(f"phi (rad), trial {i}")
    axes[0].legend(loc="upper right", fontsize=7, ncol=2)
    axes[0].set_title(f"pendulum-cart, |F| <= {bound:g} N: the 3 hardest test trials (curves end where a rollout "
                      f"failed)", fontsize=9)
    axes[-1].set_xlabel("t (s)")
    return save_figure(fig, out_dir, f"pendulum_cart_F{bound:g}_rollouts")


def figure_phase_portrait(example: dict, title: str, name: str, out_dir, n_show: int = 4) -> str:
    """Fig. 6 (i)/(j): (x1, x2) trajectories of truth, HYBRID and K_c (the first ``n_show`` test
    trials, unselected)."""
    from ..reports import new_figure, save_figure

    fig, ax = new_figure(figsize=(6, 6))
    truth, preds = example["truth"], example["preds"]
    for i in range(min(n_show, truth.shape[0])):
        lab = i == 0
        ax.plot(truth[i, :, 0], truth[i, :, 1], "k-", lw=1.5, label="ground truth" if lab else None)
        ax.plot(preds["hybrid"][i, :, 0], preds["hybrid"][i, :, 1], "C0-", lw=1, label="HYBRID" if lab else None)
        ax.plot(preds["kc_paper_described"][i, :, 0], preds["kc_paper_described"][i, :, 1], "C3--", lw=1,
                label="K_c paper_described" if lab else None)
        ax.plot(preds["kc_faithful"][i, :, 0], preds["kc_faithful"][i, :, 1], "C2:", lw=1,
                label="K_c faithful" if lab else None)
        ax.plot(*truth[i, 0], "ko", ms=3)
    lim = 1.3 * np.nanmax(np.abs(truth[:n_show]))
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_title(f"{title}\nsystem 1 (mu = {example['mu']:.3f}), m = {example['m']}, first {n_show} test trials",
                 fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    return save_figure(fig, out_dir, name)


def figure_catastrophic_vs_m(vdp: dict, out_dir) -> str:
    """Fig. 6 (k): catastrophic-rollout rate vs m, ID and OOD."""
    from ..reports import new_figure, save_figure

    fig, axes = new_figure(1, 2, figsize=(10, 4), sharey=True)
    styles = {"hybrid": "C0o-", "hybrid_unclipped": "C9v-.", "kc_paper_described": "C3s--", "kc_faithful": "C2^:",
              "kp": "C7x-", "kd": "C1d-"}
    for ax, name in zip(axes, ("id", "ood")):
        block = vdp["tests"][name]
        for k, st in styles.items():
            ax.plot(block["m"], 100 * np.array(block["methods"][k]["catastrophic_rate"]), st, label=METHODS[k])
        ax.axhline(100 * PAPER_VDP_MAX_KC_RATE, color="C3", lw=0.8, alpha=0.5)
        ax.set_title(f"{name.upper()} (n = {block['n_trials_per_m']} per m; line: paper's K_c max 4.44 %)",
                     fontsize=9)
        ax.set_xlabel("training snapshots m")
    axes[0].set_ylabel("catastrophic rollouts (%)")
    axes[0].legend(fontsize=7)
    return save_figure(fig, out_dir, "van_der_pol_catastrophic_vs_m")


# ============================================================================ report
def _pct(x) -> str:
    from ..reports import fmt

    return fmt(None if x is None else 100 * x, ".0f") + ("" if x is None or not np.isfinite(x) else " %")


def table2_rows(horizons: dict, with_paper: bool, hybrid: str = "hybrid") -> list:
    """Rows of Table II (a HYBRID variant vs K_c paper_described and vs K_c faithful), ours beside
    the paper's."""
    from ..reports import fmt

    rows = []
    for hkey, h in horizons.items():
        pd_, fa = h["pairs"][hybrid]["kc_paper_described"], h["pairs"][hybrid]["kc_faithful"]
        paper = PAPER_TABLE2.get(hkey) if with_paper else None
        rows.append([f"**horizon {hkey} (n = {h['n_test']})**", "", "", "", "", ""])
        for label, key, f in (("completion rate", "completion_rate", _pct),
                              ("catastrophic rate", "catastrophic_rate", _pct),
                              ("shared-prefix RMSE (median)", "median_rmse", fmt),
                              ("win rate (shared prefix)", "win_rate", _pct)):
            ours = [f(pair[side][key]) for pair in (pd_, fa) for side in ("hybrid", "baseline")]
            rows.append([label, *ours, f"{f(paper['hybrid'][key])} / {f(paper['kc'][key])}" if paper else "-"])
        n_sat = h["solo"][hybrid]["n_saturated"]
        rows.append(["HYBRID trials at its state bound clip_x", f"{n_sat} / {h['n_test']}", "-",
                     f"{n_sat} / {h['n_test']}", "-", "not reported"])
        rows.append([f"stable-subset RMSE (mean; n = {pd_['stable_n']} / {fa['stable_n']})",
                     fmt(pd_["hybrid"]["stable_rmse"]), fmt(pd_["baseline"]["stable_rmse"]),
                     fmt(fa["hybrid"]["stable_rmse"]), fmt(fa["baseline"]["stable_rmse"]),
                     f"{fmt(paper['hybrid']['stable_rmse'])} / {fmt(paper['kc']['stable_rmse'])} (n = {paper['stable_n']})"
                     if paper else "-"])
    return rows


TABLE2_HEADERS = ["metric", "HYBRID (vs K_c pd)", "K_c paper_described", "HYBRID (vs K_c f)", "K_c faithful",
                  "paper: HYBRID / K_c"]


def extra_baselines_rows(horizons: dict) -> list:
    from ..reports import fmt

    rows = []
    for hkey, h in horizons.items():
        for k in METHODS:
            s = h["solo"][k]
            pair = h["pairs"]["hybrid"].get(k)
            mee = (pair["baseline"] if pair else h["pairs"][k]["kp"]["hybrid"])["mean_euclidean_error_completed"]
            rows.append([hkey, METHODS[k], _pct(s["completion_rate"]), _pct(s["catastrophic_rate"]),
                         fmt(s["median_rmse_completed"]), _pct(pair["hybrid"]["win_rate"]) if pair else "-", fmt(mee)])
    return rows


def noise_free_row(case: dict, hkey: str) -> list:
    """The "Every method" table row of the noise-free HYBRID diagnostic."""
    from ..reports import fmt

    d = case["noise_free_hybrid"]["tests"][hkey]
    r = np.array(d["rmse"], dtype=float)
    med = float(np.median(r[np.isfinite(r)])) if np.isfinite(r).any() else float("nan")
    return [hkey, "HYBRID fitted on noise-free training data (diagnostic)", _pct(d["completion_rate"]), "-", fmt(med),
            "-", "-"]


EXTRA_HEADERS = ["horizon", "method", "completion", "catastrophic (own horizon)", "RMSE median (completed)",
                 "HYBRID win rate vs it", "[17] mean Eucl. error (completed)"]


def vdp_rows(block: dict) -> list:
    from ..reports import fmt

    rows = []
    for k in METHODS:
        e = block["methods"][k]
        cells = [f"{100 * r:.2f} % ({c})" for r, c in zip(e["catastrophic_rate"], e["n_catastrophic"])]
        rows.append([METHODS[k], *cells, fmt(max(e["catastrophic_rate"]) * 100, ".2f") + " %"])
    return rows


def vdp_rmse_rows(block: dict) -> list:
    from ..reports import fmt

    return [[METHODS[k]] + [fmt(x) for x in block["methods"][k]["median_shared_prefix_rmse"]] for k in METHODS]


def _pooled_median(values) -> float:
    r = np.array([x for x in values if x is not None], dtype=float)
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def vdp_noise_free_rows(vdp: dict) -> list:
    """Per test set: pooled median RMSE at the largest m of HYBRID (noisy / noise-free data),
    the template alone and K_c paper_described."""
    from ..reports import fmt

    rows = []
    for name in ("id", "ood"):
        solo = [s["cells"][-1]["tests"][name]["solo"] for s in vdp["systems"]]
        clean = [x for s in vdp["systems"] for x in s["noise_free_hybrid"]["tests"][name]["rmse"]]
        med = {k: _pooled_median([x for d in solo for x in d[k]["rmse"]])
               for k in ("hybrid", "physics_prior", "kc_paper_described")}
        rows.append([name.upper(), fmt(med["hybrid"], ".3g"), fmt(_pooled_median(clean), ".3g"),
                     fmt(med["physics_prior"], ".3g"), fmt(med["kc_paper_described"], ".3g")])
    return rows


def vdp_koopman_log_rows(vdp: dict) -> list:
    """Per m: mean (min-max) gamma of both modes and max spectral radius of K_c over systems."""
    rows = []
    m_values = vdp["tests"]["id"]["m"]
    for j, m in enumerate(m_values):
        row = [str(m)]
        for mode in ("paper_described", "faithful"):
            g = np.array([s["cells"][j]["koopman"][mode]["gamma"] for s in vdp["systems"]])
            rho = np.array([s["cells"][j]["koopman"][mode]["spectral_radius_Kc"] for s in vdp["systems"]], dtype=float)
            row += [f"{g.mean():.3f} ({g.min():.2f}-{g.max():.2f})", f"{np.nanmax(rho):.4f}"]
        lifts = [s["cells"][j]["hybrid"]["best_params"]["lift_z"] for s in vdp["systems"]]
        lams = [s["cells"][j]["hybrid"]["best_params"]["lambda_r"] for s in vdp["systems"]]
        # the saturated and unsaturated variants share the grid and usually the choice
        row.append(", ".join(f"{a}/{b:g}" for a, b in zip(lifts, lams)))
        rows.append(row)
    return rows


def comparison_notes(results: dict) -> list:
    """Measured-vs-paper statements for every Table II cell and Fig. 6 (k) that differ."""
    notes = []
    case = results["pendulum_cart"]["cases"].get("F1")
    if case:
        for hkey, h in case["horizons"].items():
            paper = PAPER_TABLE2.get(hkey)
            if not paper:
                continue
            pair = h["pairs"]["hybrid"]["kc_paper_described"]
            for side, pside in (("hybrid", "hybrid"), ("baseline", "kc")):
                who = "HYBRID" if side == "hybrid" else "K_c (paper_described)"
                for key, label, tol in (("completion_rate", "completion", 0.05),
                                        ("catastrophic_rate", "catastrophic rate", 0.05),
                                        ("median_rmse", "median shared-prefix RMSE", None)):
                    ours, theirs = pair[side][key], paper[pside][key]
                    close = abs(ours - theirs) <= (tol if tol is not None else 0.25 * abs(theirs))
                    if not close:
                        fmt_ = (lambda x: f"{100 * x:.0f} %") if tol is not None else (lambda x: f"{x:.3f}")
                        notes.append(f"{hkey}, {who}: {label} {fmt_(ours)} here vs {fmt_(theirs)} in the paper.")
    vdp = results["van_der_pol"]["tests"]["ood"]["methods"]
    for k in ("kc_paper_described", "kc_faithful", "hybrid", "hybrid_unclipped"):
        mx = max(vdp[k]["catastrophic_rate"])
        target = 0.0 if k in HYBRIDS else PAPER_VDP_MAX_KC_RATE
        if abs(mx - target) > 1e-3:
            notes.append(f"Van der Pol OOD, {METHODS[k]}: highest catastrophic rate over m {100 * mx:.2f} % here vs "
                         f"{100 * target:.2f} % in the paper.")
    return notes


def _completion_totals(results: dict, key: str) -> tuple[int, int]:
    """(completed, total) test rollouts of method ``key`` over every pendulum-cart and Van der Pol cell."""
    done = total = 0
    for case in results["pendulum_cart"]["cases"].values():
        for h in case["horizons"].values():
            done += round(h["solo"][key]["completion_rate"] * h["n_test"])
            total += h["n_test"]
    n_test = results["config"]["van_der_pol"]["n_test"]
    for sys_log in results["van_der_pol"]["systems"]:
        for cell in sys_log["cells"]:
            for test in cell["tests"].values():
                done += round(test["solo"][key]["completion_rate"] * n_test)
                total += n_test
    return done, total


def _saturated_total(results: dict) -> int:
    n = sum(h["solo"]["hybrid"]["n_saturated"] for case in results["pendulum_cart"]["cases"].values()
            for h in case["horizons"].values())
    return n + sum(t["solo"]["hybrid"]["n_saturated"] for s in results["van_der_pol"]["systems"]
                   for c in s["cells"] for t in c["tests"].values())


def analysis_points(results: dict) -> list:
    """Short, number-backed analysis of the differences (computed, so it stays true for any preset)."""
    pts = []
    sat, tot = _completion_totals(results, "hybrid")
    uns, _ = _completion_totals(results, "hybrid_unclipped")
    kc_pd, _ = _completion_totals(results, "kc_paper_described")
    kc_f, _ = _completion_totals(results, "kc_faithful")
    n_sat = _saturated_total(results)
    pts.append(
        f"**HYBRID's robustness here rests on its saturation.** Over all {tot} test rollouts of this run, HYBRID "
        f"completed {sat}, and {n_sat} of them touched the state bound clip_x; without the saturation (same grid, "
        f"same selection) it completed {uns}, against {kc_pd} for "
        f"K_c paper_described and {kc_f} for K_c faithful. clip_x = 8 bounds HYBRID's normalised state, so it cannot "
        "diverge and its shared-prefix RMSE cannot exceed 100; a 0 % catastrophic rate is then guaranteed by "
        "construction and says nothing about accuracy. A trial that touched the bound is bounded but is no longer a "
        "prediction (in the pendulum-cart figures such a HYBRID rollout sits flat at the bound); compare the "
        "stable-subset mean with the median in the Table II rows.")
    case = results["pendulum_cart"]["cases"].get("F1")
    if case:
        last = list(case["horizons"])[-1]
        h = case["horizons"][last]
        hyb, tmpl = h["solo"]["hybrid"]["median_rmse_completed"], h["solo"]["physics_prior"]["median_rmse_completed"]
        sel = case["hybrid_selection"]["hybrid"]["best_params"]
        mis, noise = case["template_mismatch_rms"], results["config"]["pendulum"]["noise_std"]
        nf = _pooled_median(case["noise_free_hybrid"]["tests"][last]["rmse"])
        pts.append(
            f"**The residual barely corrects the template on the pendulum-cart.** At |F| <= 1 and {last}, HYBRID's median "
            f"RMSE is {hyb:.3f} against {tmpl:.3f} for the template model alone (selected lift_z = {sel['lift_z']}, "
            f"lambda_r = {sel['lambda_r']:g}). The one-step mismatch the residual has to learn (true minus template map "
            f"on the clean training states, mostly the template's damping c = 1.0 instead of 0.2) has RMS "
            f"{mis[0]:.2g} rad in phi and {mis[1]:.2g} rad/s in phidot, at or below the measurement noise "
            f"(sigma = {noise:g}) that sits on both the regressor and the target; the one-step ridge fit is then "
            "dominated by errors in variables and learns little of the mismatch, and the one-step validation RMSE, "
            "itself noise-dominated, barely separates the candidates (see the grid in results.json). Fitted and "
            "selected the same way on the noise-free version of the same training data, HYBRID's median RMSE at "
            f"{last} is {nf:.3f}: the structure works, the noisy one-step fit is what limits it.")
        paper = PAPER_TABLE2.get("4s")
        if paper and "4s" in case["horizons"]:
            c4 = case["horizons"]["4s"]["pairs"]["hybrid"]
            pts.append(
                f"**K_c fails less often on the pendulum-cart than in the paper.** At 4 s the paper's K_c completes "
                f"{100 * paper['kc']['completion_rate']:.0f} %; ours completes "
                f"{100 * c4['kc_paper_described']['baseline']['completion_rate']:.0f} % (paper_described) and "
                f"{100 * c4['kc_faithful']['baseline']['completion_rate']:.0f} % (faithful). Our K_p has spectral radius "
                f"{results['pendulum_cart']['kp']['spectral_radius']:.4f} (above 1 means a slowly growing mode, which can "
                "let long K_c/K_p rollouts run away); the paper reports neither its K_p's spectrum, nor its K_r ridge, "
                "nor gamma, so we cannot tell which ingredient makes its K_c fail within 4 s.")
    vdp = results["van_der_pol"]
    ood = vdp["tests"]["ood"]["methods"]
    per_sys = []
    for s in vdp["systems"]:
        n = sum(c["tests"]["ood"]["solo"]["kc_paper_described"]["n_catastrophic"]
                + c["tests"]["ood"]["solo"]["kc_faithful"]["n_catastrophic"] for c in s["cells"])
        per_sys.append((s["mu"], n))
    bad = [f"mu = {mu:.3f} ({n})" for mu, n in per_sys if n]
    pts.append(
        f"**Van der Pol: K_c fails more often than the paper's 4.44 %.** Highest OOD rate over m: "
        f"{100 * max(ood['kc_paper_described']['catastrophic_rate']):.2f} % (paper_described), "
        f"{100 * max(ood['kc_faithful']['catastrophic_rate']):.2f} % (faithful); ID: "
        f"{100 * max(vdp['tests']['id']['methods']['kc_paper_described']['catastrophic_rate']):.2f} % / "
        f"{100 * max(vdp['tests']['id']['methods']['kc_faithful']['catastrophic_rate']):.2f} %. The OOD failures "
        f"(both modes, summed over m) come from the systems {', '.join(bad) if bad else '(none)'}: with small mu the "
        "limit cycle attracts slowly, OOD trajectories stay at radius up to 3 sqrt(2), outside both the training data "
        "(|x| <= 2) and K_p's projection box (2.5), where the cubic Hermite lift of K_d / K_r extrapolates. The "
        "paper's rate depends on its (unstated) number of systems, test trajectories and mu draws; with 9 x 10 trials "
        "one trial is 1.11 %, so 4.44 % is 4 trials.")
    acc, kc_better, cells = [], 0, 0
    for name in ("id", "ood"):
        meth = vdp["tests"][name]["methods"]
        h = np.array(meth["hybrid"]["median_shared_prefix_rmse"], dtype=float)
        kc = np.array(meth["kc_paper_described"]["median_shared_prefix_rmse"], dtype=float)
        tm = np.array(meth["physics_prior"]["median_shared_prefix_rmse"], dtype=float)
        kc_better, cells = kc_better + int(np.sum(kc < h)), cells + h.size
        acc.append(f"{name.upper()}: K_c paper_described has the lower median in {int(np.sum(kc < h))} of {h.size} "
                   f"values of m, the template alone beats HYBRID in {int(np.sum(tm < h))} of {h.size}")
    pts.append(
        "**Van der Pol accuracy.** Median paired shared-prefix RMSE over all trials of a given m: "
        + "; ".join(acc) + ". "
        + ("So on this benchmark HYBRID's advantage, where there is one, is robustness (and that through the "
           "saturation), not accuracy; its residual is fitted to noisy one-step pairs as on the pendulum-cart "
           "(see the noise-free diagnostic table above)."
           if kc_better > cells / 2 else
           "HYBRID is the more accurate of the two in most cells, as well as the more robust."))
    return pts


CONTEXT = """\
* **Units and scale of the pendulum-cart RMSE.** Our RMSEs are in raw state units (rad, rad/s)
  over both state entries, against clean ground truth. The paper's HYBRID medians (3.8 at 4 s,
  46 at 30 s) are far larger than a pendulum whose angle starts in [-pi/2, 0] and is driven by
  |F| <= 1 N can produce for a bounded prediction (the true phidot stays within a few rad/s), so
  the paper's numbers are most likely computed on a different scale, state or set-up that the
  text does not describe. We do not try to match those magnitudes; what carries over is
  qualitative: who completes, who diverges, who is more accurate when both are stable.
* **Which K_c.** The paper's text describes the `paper_described` mode (ridge K_r, gamma by
  one-step validation RMSE); the source paper's own recipe (`faithful`: K_r = K_d - K_p, gamma in
  closed form clipped to [0, 1]) is reported beside it. A large gamma brings K_c close to K_d,
  whose Hermite lift extrapolates badly outside the training data; gamma near 0 leaves K_c close
  to K_p.
* **Assumptions the paper leaves open** (all logged in `results.json`): dt = 0.02 s and training
  noise sigma = 0.025 for the pendulum-cart (as [17]); pendulum training data drawn under the same
  force bound as the test (10 trajectories of 30 s, 9 fit / 1 validation); phi0 ~ U[-pi/2, 0],
  phidot0 = 0; Van der Pol pairs pooled per system, shuffled, split 90/10, m = nested prefixes of
  the shuffled fit pool; `n_test` test trajectories per system; catastrophic also when not completed.
"""


def build_report(results: dict, figures: dict) -> str:
    from ..reports import fmt, markdown_table

    cfg = results["config"]
    pend, vdp = results["pendulum_cart"], results["van_der_pol"]
    p, v = cfg["pendulum"], cfg["van_der_pol"]
    lines = [f"# Sec. IV-B benchmarks: pendulum-cart and Van der Pol (preset `{results['preset']}`)", ""]
    lines += [f"Seed {results['seeds']['master']}; total wall time {results['timings']['total_s']:.1f} s "
              f"(pendulum-cart {results['timings']['pendulum_cart_s']:.1f} s, Van der Pol "
              f"{results['timings']['van_der_pol_s']:.1f} s). Software: "
              + ", ".join(f"{k} {val}" for k, val in results["software"].items()) + ".", ""]
    if cfg["reductions"]:
        lines += ["**Reduced protocol (quick preset)** -- numbers are not comparable one to one with the paper's:", ""]
        lines += [f"* {r}" for r in cfg["reductions"]] + [""]
    lines += [
        "## Protocol", "",
        "* **Catastrophic** = the rollout did not complete (a non-finite state or |x| >= "
        f"{cfg['divergence_bound']:.0e}) **or** its paired shared-prefix RMSE (Eq. 17, over the steps on which "
        f"HYBRID and the baseline are both finite) exceeds {cfg['catastrophic_threshold']:g}. "
        "A non-completed trial is therefore always catastrophic.",
        "* RMSE = sqrt(mean over steps and state entries of the squared error), raw units, against clean states.",
        "* Hyper-parameters are chosen on validation data only: HYBRID by `select_hyperparameters` (one-step RMSE in "
        f"normalised coordinates) over lambda_r in {cfg['hybrid_grid']['lambda_r']} x lift_z in "
        f"{cfg['hybrid_grid']['lift_z']}, with the core study's saturation held fixed ("
        + ", ".join(f"{k} = {val:g}" for k, val in cfg["hybrid_grid"]["fixed"])
        + "; the ablation drops it); K_c paper_described by one-step state RMSE over ridge in "
        f"{list(p['kc_ridges'])} x gamma in {{0, 0.05, ..., 1, 1.5, 2}}; K_c faithful by [17]'s closed-form gamma on "
        "the same validation data. Test rollouts never enter selection.",
        f"* **Pendulum-cart:** dt = {p['dt']} s, RK4 with {p['n_substeps']} sub-steps (truth and template); true "
        "m = M = 1, c = 0.2; template m = 0.9, M = 1.1, c = 1.0. Per forcing case |F| <= F_max: "
        f"{p['n_train']} training trajectories of {p['train_duration_s']:g} s ({p['n_train'] - p['n_validation']} fit, "
        f"{p['n_validation']} validation), noise sigma = {p['noise_std']} on training states; {p['n_test']} fresh clean "
        f"test trajectories per horizon {list(p['horizons_s'])} s; force waypoints every {p['waypoint_spacing_s']:g} s, "
        f"U[-F_max, F_max], linear interpolation; phi0 ~ U[{p['phi0_box'][0]:.4f}, {p['phi0_box'][1]:g}], phidot0 = 0. "
        f"K_p: Hermite degree {p['hermite_degree']}, Monte Carlo box x in {list(p['kp_state_box'])}^2, u in "
        f"{list(p['kp_input_box'])}, {p['kp_samples']:.0e} samples (seed {pend['kp']['random_state']}), "
        f"spectral radius **{pend['kp']['spectral_radius']:.4f}**.",
        f"* **Van der Pol:** {v['n_systems']} systems, mu ~ U{list(v['mu_range'])}, template mu_guess = {v['mu_guess']}, "
        f"dt = {v['dt']} s, {v['n_train_traj']} trajectories of {v['train_duration_s']:g} s per system from "
        f"U({list(v['train_box'])}^2), noise sigma = {v['noise_std']}; pooled pairs shuffled and split "
        f"{100 * (1 - v['validation_fraction']):.0f}/{100 * v['validation_fraction']:.0f} into fit/validation; "
        f"m in {list(v['m_values'])} = the first m pairs of the shuffled fit pool (nested, identical for every method); "
        f"{v['n_test']} test trajectories per system: ID {v['id_duration_s']:g} s from U({list(v['id_box'])}^2), OOD "
        f"{v['ood_duration_s']:g} s from U({list(v['ood_box'])}^2). Koopman models carry the dummy input u = "
        f"{v['dummy_input']:g}. K_p: Hermite degree {v['hermite_degree']}, box x in {list(v['kp_state_box'])}^2, u in "
        f"{list(v['kp_input_box'])}, {v['kp_samples']:.0e} samples, spectral radius "
        f"**{vdp['kp']['spectral_radius']:.4f}**. System mu values: "
        + ", ".join(f"{s['mu']:.3f}" for s in vdp["systems"]) + ".",
        "",
    ]
    for key, case in pend["cases"].items():
        bound = case["force_bound"]
        title = "Table II (moderate forcing)" if key == "F1" else "stress test"
        lines += [f"## Pendulum-cart, |F| <= {bound:g} N: {title}", ""]
        sel = case["hybrid_selection"]
        hs, hu = sel["hybrid"]["best_params"], sel["hybrid_unclipped"]["best_params"]
        kl = case["koopman"]
        lines += [f"HYBRID selected lambda_r = {hs['lambda_r']:g}, lift_z = {hs['lift_z']} (validation one-step RMSE "
                  f"{sel['hybrid']['validation_one_step_rmse']:.4g}); the unsaturated ablation lambda_r = "
                  f"{hu['lambda_r']:g}, lift_z = {hu['lift_z']}. K_c paper_described: gamma = "
                  f"{kl['paper_described']['gamma']:.3g}, ridge = {kl['paper_described']['ridge']}, spectral radius "
                  f"{kl['paper_described']['spectral_radius_Kc']:.4f}; K_c faithful: gamma = {kl['faithful']['gamma']:.3g}, "
                  f"spectral radius {kl['faithful']['spectral_radius_Kc']:.4f}; K_d spectral radius "
                  f"{kl['faithful']['spectral_radius_Kd']:.4f}.", ""]
        lines += [markdown_table(TABLE2_HEADERS, table2_rows(case["horizons"], with_paper=key == "F1")), ""]
        lines += ["Ablation: the same table for HYBRID **without** the saturation (clip_r, clip_x, clip_u off):", ""]
        lines += [markdown_table(TABLE2_HEADERS, table2_rows(case["horizons"], key == "F1", "hybrid_unclipped")), ""]
        lines += ["Every method on the same test trials (catastrophic here over its own full horizon; win rate and "
                  "[17]'s mean Euclidean error from the pair with HYBRID):", ""]
        rows = extra_baselines_rows(case["horizons"]) + [noise_free_row(case, hk) for hk in case["horizons"]]
        lines += [markdown_table(EXTRA_HEADERS, rows), ""]
        if key in figures:
            lines += [f"![pendulum-cart |F| <= {bound:g}]({figures[key]})", ""]
    lines += ["## Van der Pol: catastrophic-rollout rate vs m (Fig. 6 k)", ""]
    for name, label in (("ood", "OOD (12 s, x0 in [-3, 3]^2)"), ("id", "ID (6 s, x0 in [-2, 2]^2)")):
        block = vdp["tests"][name]
        lines += [f"### {label}; rate (count) out of {block['n_trials_per_m']} trials per m", ""]
        lines += [markdown_table(["method"] + [f"m = {m}" for m in block["m"]] + ["max"], vdp_rows(block)), ""]
        lines += ["HYBRID trials that touched its state bound clip_x, per m: "
                  + ", ".join(map(str, block["hybrid_n_saturated"])) + ".", ""]
        lines += [f"Median paired shared-prefix RMSE ({label}; HYBRID's from its pair with K_c paper_described):", ""]
        lines += [markdown_table(["method"] + [f"m = {m}" for m in block["m"]], vdp_rmse_rows(block)), ""]
    lines += ["The HYBRID variants' catastrophic counts are taken in their pair with K_c paper_described; the "
              "baselines' in their pair with (saturated) HYBRID. Paper: K_c up to 4.44 %, HYBRID 0 % (the test set "
              "of Fig. 6 k is not stated; OOD is the harder one).", ""]
    lines += ["Per m over systems: gamma mean (min-max) and largest spectral radius of K_c, both modes; HYBRID's "
              "selected lift_z/lambda_r per system:", ""]
    lines += [markdown_table(["m", "gamma pd", "rho(K_c) pd", "gamma faithful", "rho(K_c) faithful",
                              "HYBRID lift/lambda per system"], vdp_koopman_log_rows(vdp)), ""]
    lines += ["Diagnostic at the largest m: median full-horizon RMSE over all trials (completed ones) of HYBRID fitted "
              "on the noisy training pairs (the benchmark) and on their noise-free version (same split, grid and "
              "selection), beside the template alone and K_c paper_described:", ""]
    lines += [markdown_table(["test", "HYBRID (noisy data)", "HYBRID (noise-free data)", "template alone",
                              "K_c paper_described"], vdp_noise_free_rows(vdp)), ""]
    for k in ("vdp_id", "vdp_ood", "vdp_k"):
        if k in figures:
            lines += [f"![{k}]({figures[k]})", ""]
    lines += ["## Where our numbers differ from the paper's", ""]
    notes = comparison_notes(results)
    lines += [f"* {n}" for n in notes] if notes else ["* No cell differs beyond the stated tolerances."]
    lines += ["", "Analysis (computed from this run):", ""] + [f"* {pt}" for pt in analysis_points(results)]
    lines += ["", "Context:", "", CONTEXT]
    return "\n".join(lines)


# ============================================================================ entry points
def _check_arguments(preset, seed, config):
    if config is None:
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        config = PRESETS[preset]
    elif not isinstance(config, BenchmarkConfig):
        raise TypeError(f"config must be a BenchmarkConfig, got {type(config).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return config


def _software() -> dict:
    import casadi
    import scipy
    import sklearn

    from .. import __version__

    return {"anchortools": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "scikit-learn": sklearn.__version__, "casadi": casadi.__version__}


def reproduce_benchmarks(out_dir, preset: str = "quick", seed: int = 0, progress: bool = True,
                         config: BenchmarkConfig | None = None, record: bool = False) -> dict:
    """Run both benchmarks and write ``results.json``, ``report.md`` and the PNG figures.

    Parameters
    ----------
    out_dir : path
        Output folder (created if missing; must not be a file).
    preset : {"quick", "paper"}
        Protocol size; ignored when ``config`` is given (the results then record ``"custom"``).
    seed : int >= 0
        Master seed; every stage draws from its own generator derived from it (logged).
    progress : bool
        Per-stage lines on stderr.
    config : BenchmarkConfig, optional
        A custom protocol (e.g. a further-reduced one for tests).
    record : bool
        Also write Rerun recordings (state time series and phase portraits) of the example
        rollouts into ``out_dir/recordings``.

    Returns
    -------
    dict
        The results as written to ``results.json`` (before NaN -> null conversion).
    """
    from ..reports import write_json

    config = _check_arguments(preset, seed, config)
    label = preset if config is PRESETS.get(preset) else "custom"
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    log = _Progress(progress)
    log(f"preset {label}, seed {seed}, output {out}")
    t0 = time.perf_counter()
    pend, pend_examples = run_pendulum(config, int(seed), log)
    t1 = time.perf_counter()
    vdp, vdp_examples = run_van_der_pol(config, int(seed), log)
    t2 = time.perf_counter()
    figures = {}
    for key, ex in pend_examples.items():
        figures[key] = figure_pendulum(ex, pend["cases"][key]["force_bound"], out)
    if "id" in vdp_examples:
        for key, title in (("id", "ID (Fig. 6 i)"), ("ood", "OOD (Fig. 6 j)")):
            figures[f"vdp_{key}"] = figure_phase_portrait(vdp_examples[key], f"Van der Pol {title}",
                                                         f"van_der_pol_phase_{key}", out)
    figures["vdp_k"] = figure_catastrophic_vs_m(vdp, out)
    results = {
        "preset": label,
        "seeds": {"master": int(seed),
                  "derivation": "numpy SeedSequence([master, *keys]); keys: pendulum (1, case, 0) training, "
                                "(1, case, 1 + horizon) tests; Van der Pol (2, system, 0) mu + training data + split, "
                                "(2, system, 1) ID tests, (2, system, 2) OOD tests; K_p Monte Carlo random_state = master"},
        "config": asdict(config),
        "pendulum_cart": pend,
        "van_der_pol": vdp,
        "figures": figures,
        "timings": {"pendulum_cart_s": t1 - t0, "van_der_pol_s": t2 - t1, "total_s": time.perf_counter() - t0},
        "software": _software(),
    }
    write_json(out / "results.json", results)
    (out / "report.md").write_text(build_report(results, figures))
    if record:
        n = record_examples(out / "recordings", pend_examples, vdp_examples, config)
        log(f"wrote {n} Rerun recordings to {out / 'recordings'}")
    log(f"wrote {out / 'results.json'}, {out / 'report.md'} and {len(figures)} figures")
    return results


def record_examples(rec_dir: Path, pend_examples: dict, vdp_examples: dict, config: BenchmarkConfig) -> int:
    """Rerun recordings of the figures' example rollouts: one folder per pendulum forcing case
    and Van der Pol test set, one ``.rrd`` per trial. Returns the number of files written."""
    from ..recording import record_state_trajectories

    sets = []
    for key, ex in pend_examples.items():
        u = ex["u"][..., None]
        if u.shape[1] == ex["truth"].shape[1] - 1:  # the last sample has no input of its own
            u = np.concatenate([u, u[:, -1:]], axis=1)
        sets.append((f"pendulum_cart_{key}", ex, u, ("phi", "phidot"), config.pendulum.dt))
    for key, ex in vdp_examples.items():
        u = np.zeros(ex["truth"].shape[:2] + (1,))  # the autonomous oscillator: zero input
        sets.append((f"van_der_pol_{key}", ex, u, ("x1", "x2"), config.van_der_pol.dt))
    n = 0
    for name, ex, u, state_names, dt in sets:
        n += len(record_state_trajectories(rec_dir / name, (ex["truth"], u), ex["preds"], state_names=state_names,
                                           dt=dt, metadata={"benchmark": name}))
    return n


def add_arguments(parser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="quick",
                        help="protocol size: quick (~1-2 min, reduced) or paper (full protocol); default quick")
    parser.add_argument("--out", required=True, help="output folder for results.json, report.md and figures")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.add_argument("--record", action="store_true", help="also write Rerun recordings to OUT/recordings")
    parser.epilog = "example: anchortools reproduce benchmarks --preset quick --out runs/benchmarks"


def run(args) -> int:
    from ..reports import markdown_table

    if args.seed < 0:
        print(f"error: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    results = reproduce_benchmarks(args.out, preset=args.preset, seed=args.seed, progress=not args.quiet,
                                   record=args.record)
    for key, case in results["pendulum_cart"]["cases"].items():
        print(f"\nPendulum-cart |F| <= {case['force_bound']:g} N" + (" (Table II)" if key == "F1" else " (stress test)"))
        print(markdown_table(TABLE2_HEADERS, table2_rows(case["horizons"], with_paper=key == "F1")))
    for name in ("ood", "id"):
        block = results["van_der_pol"]["tests"][name]
        print(f"\nVan der Pol {name.upper()}: catastrophic rate (count) of {block['n_trials_per_m']} trials per m")
        print(markdown_table(["method"] + [f"m = {m}" for m in block["m"]] + ["max"], vdp_rows(block)))
    print(f"\ntotal {results['timings']['total_s']:.1f} s; wrote {Path(args.out) / 'report.md'}")
    return 0
