"""``report.md`` of the Sec. IV-B benchmarks: protocol prose, the tables, the measured-vs-paper
notes and the computed analysis, from the results dict alone."""

from __future__ import annotations

import numpy as np

from anchortools.io.reports import markdown_table
from anchortools.studies.benchmarks_config import HYBRIDS, METHODS, PAPER_TABLE2, PAPER_VDP_MAX_KC_RATE
from anchortools.studies.benchmarks_tables import (EXTRA_HEADERS, TABLE2_HEADERS, pooled_median, extra_baselines_rows, noise_free_row,
                                table2_rows, vdp_koopman_log_rows, vdp_noise_free_rows, vdp_rmse_rows, vdp_rows)

__all__ = ["build_report", "comparison_notes", "analysis_points"]


def comparison_notes(results: dict) -> list:
    """Measured-vs-paper statements for every Table II cell and Fig. 6 (k) that differ.

    Parameters
    ----------
    results : dict
        The run's results, as :func:`~anchortools.studies.benchmarks.reproduce_benchmarks` writes
        them (``pendulum_cart``, ``van_der_pol``, ``config``, ...).

    Returns
    -------
    list of str
        Markdown sentences.
    """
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
    """Short, number-backed analysis of the differences (computed, so it stays true for any preset).

    Parameters
    ----------
    results : dict
        The run's results, as :func:`~anchortools.studies.benchmarks.reproduce_benchmarks` writes
        them (``pendulum_cart``, ``van_der_pol``, ``config``, ...).

    Returns
    -------
    list of str
        Markdown paragraphs.
    """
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
        nf = pooled_median(case["noise_free_hybrid"]["tests"][last]["rmse"])
        pts.append(
            f"**The residual barely corrects the template on the pendulum-cart.** At |F| <= 1 and {last}, HYBRID's median "
            f"RMSE is {hyb:.3f} against {tmpl:.3f} for the template model alone (selected lift_z = {sel['residual__lift']}, "
            f"lambda_r = {sel['residual__alpha']:g}). The one-step mismatch the residual has to learn (true minus template map "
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
    """The Markdown report of a benchmark run.

    Parameters
    ----------
    results : dict
        The run's results, as :func:`~anchortools.studies.benchmarks.reproduce_benchmarks` writes
        them (``pendulum_cart``, ``van_der_pol``, ``config``, ...).
    figures : dict of str to str
        Figure key -> PNG file name (relative to the report).

    Returns
    -------
    str
        Markdown text.
    """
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
        lines += [f"HYBRID selected lambda_r = {hs['residual__alpha']:g}, lift_z = {hs['residual__lift']} (validation one-step RMSE "
                  f"{sel['hybrid']['validation_one_step_rmse']:.4g}); the unsaturated ablation lambda_r = "
                  f"{hu['residual__alpha']:g}, lift_z = {hu['residual__lift']}. K_c paper_described: gamma = "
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
