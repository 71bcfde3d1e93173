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

This module is the protocol (data, fits, scores per benchmark and the entry point); its parts
live beside it: :mod:`~anchortools.studies.benchmarks_config` (presets),
:mod:`~anchortools.studies.benchmarks_data`, :mod:`~anchortools.studies.benchmarks_fitting`,
:mod:`~anchortools.studies.benchmarks_scoring`, and for the outputs
:mod:`~anchortools.studies.benchmarks_figures`, :mod:`~anchortools.studies.benchmarks_tables`
and :mod:`~anchortools.studies.benchmarks_report`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from fmu_models import PendulumCart, VanDerPol, VanDerPolParams

from anchortools.models.anchors import prior_from_plant
from anchortools.io.recording import record_state_trajectories
from anchortools.core.files import write_json
from anchortools.core.samples import Trajectories
from anchortools.versions import package_versions
from anchortools.studies.benchmarks_config import BASELINES, HYBRIDS, METHODS, PRESETS, BenchmarkConfig, HybridGrid
from anchortools.studies.benchmarks_data import (add_noise, pairs_as_trajectories, piecewise_linear_force, stage_rng, steps_in,
                              template_mismatch_rms)
from anchortools.studies.benchmarks_figures import figure_catastrophic_vs_m, figure_pendulum, figure_phase_portrait
from anchortools.studies.benchmarks_fitting import (PhysicsPriorModel, fit_direct_encoding_prior, fit_hybrid, fit_hybrid_variants,
                                 fit_koopman_family, rollout_all)
from anchortools.studies.benchmarks_report import build_report
from anchortools.studies.benchmarks_scoring import all_pairs, mark_divergence, saturated_trials, score_all_solo

__all__ = ["reproduce_benchmarks", "run_pendulum", "run_van_der_pol", "noise_free_hybrid", "record_examples"]


class _Progress:
    """Per-stage lines on stderr with the elapsed time."""

    def __init__(self, enabled: bool):
        self.enabled = bool(enabled)
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[benchmarks {time.perf_counter() - self.t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


def run_pendulum(cfg: BenchmarkConfig, seed: int, progress) -> tuple[dict, dict]:
    """Both forcing cases of the pendulum-cart benchmark.

    Parameters
    ----------
    cfg : BenchmarkConfig
        Protocol settings.
    seed : int
        Master seed (every stage derives its own stream from it).
    progress : callable (str) -> None
        Called with status messages.

    Returns
    -------
    results : dict  (JSON-ready: config, K_p log, per forcing case and horizon the paired scores)
    examples : dict  arrays for the figures (truth and rollouts of the longest horizon)
    """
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
    physics = PhysicsPriorModel(prior_step)
    results = {"protocol": asdict(p), "kp": {"spectral_radius": kp.spectral_radius_, "seconds": t_kp,
                                             "random_state": int(seed)}, "cases": {}}
    examples = {}
    for ci, bound in enumerate(p.force_bounds):
        key = f"F{bound:g}"
        n_tr = steps_in(p.train_duration_s, p.dt)
        rng = stage_rng(seed, 1, ci, 0)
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
            n_steps = steps_in(horizon, p.dt)
            rng = stage_rng(seed, 1, ci, 1 + hi)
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
    prior_step : casadi.Function
        The template's one-step map ``(x, u) -> x_next``, physical units.
    grid : HybridGrid
        HYBRID's hyper-parameter grid.
    fit, validation : Trajectories
        Clean counterparts of the benchmark's fit and validation data.
    tests : dict
        name -> (x0 (n, n_x), u (n, T, n_u), truth (n, T + 1, n_x)).
    bound : float
        Divergence bound on the state norm.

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


def run_van_der_pol(cfg: BenchmarkConfig, seed: int, progress) -> tuple[dict, dict]:
    """The Van der Pol sweep over systems and m.

    Parameters
    ----------
    cfg : BenchmarkConfig
        Protocol settings.
    seed : int
        Master seed (every stage derives its own stream from it).
    progress : callable (str) -> None
        Called with status messages.

    Returns
    -------
    results : dict  (per test set and m: pooled catastrophic counts and rates per method, paired
                     scores against HYBRID per system; per system and m: selection and K_c logs)
    examples : dict  arrays of the first system at the largest m for the phase portraits
    """
    v = cfg.van_der_pol
    template = VanDerPol(VanDerPolParams(mu=v.mu_guess, input_gain=0.0), dt=v.dt, n_substeps=v.n_substeps)
    prior_step = prior_from_plant(template)
    physics = PhysicsPriorModel(prior_step)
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
        rng = stage_rng(seed, 2, s, 0)
        mu = float(rng.uniform(*v.mu_range))
        plant = VanDerPol(VanDerPolParams(mu=mu, input_gain=0.0), dt=v.dt, n_substeps=v.n_substeps)
        n_tr = steps_in(v.train_duration_s, v.dt)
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
        val = pairs_as_trajectories(x0[val_idx], ones(n_val), x1[val_idx], v.dt)
        test_data = {}
        for ti, (name, (duration, box)) in enumerate(tests.items()):
            trng = stage_rng(seed, 2, s, 1 + ti)
            n_steps = steps_in(duration, v.dt)
            xt0 = trng.uniform(*box, (v.n_test, 2))
            ut = np.full((v.n_test, n_steps + 1, 1), v.dummy_input)
            test_data[name] = (xt0, ut, plant.simulate_batch(ut, xt0))
        sys_log = {"system": s, "mu": mu, "n_pairs": int(order.size), "n_fit_pool": int(fit_idx.size),
                   "n_validation": n_val, "cells": []}
        for j, m in enumerate(m_values):
            idx = fit_idx[:m]
            fit = pairs_as_trajectories(x0[idx], ones(m), x1[idx], v.dt)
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
            prior_step, cfg.hybrid_grid, pairs_as_trajectories(c0[fit_idx[:m]], ones(m), c1[fit_idx[:m]], v.dt),
            pairs_as_trajectories(c0[val_idx], ones(n_val), c1[val_idx], v.dt), test_data, cfg.divergence_bound)}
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
        "software": package_versions("anchortools", "python", "numpy", "scipy", "scikit-learn", "casadi"),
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
    and Van der Pol test set, one ``.rrd`` per trial. Returns the number of files written.

    Parameters
    ----------
    rec_dir : Path
        Output directory of the recordings.
    pend_examples : dict
        Forcing case key -> example of :func:`run_pendulum` (``t``, ``u``, ``truth``, ``preds``).
    vdp_examples : dict
        Test set key -> example of :func:`run_van_der_pol` (``truth``, ``preds``, ``mu``, ``m``).
    config : BenchmarkConfig
        For the sample periods.

    Returns
    -------
    int
    """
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
