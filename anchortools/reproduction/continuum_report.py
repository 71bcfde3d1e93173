"""Figures and ``report.md`` of the continuum-arm reproduction (consumes its results only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..metrics import backbone_error_over_time, error_along_arc, median_band, time_averaged_error
from ..reports import fmt, markdown_table, new_figure, save_figure

__all__ = ["write_report"]

LABELS = {
    "equilibrium_prior": "EQUILIBRIUM PRIOR",
    "neural_prior": "NEURAL PRIOR",
    "residual": "RESIDUAL",
    "hybrid": "HYBRID",
    "neural_hybrid": "NEURAL HYBRID",
}
COLORS = {"truth": "0.45", "equilibrium_prior": "tab:blue", "neural_prior": "tab:purple", "residual": "tab:orange",
          "hybrid": "tab:green", "neural_hybrid": "tab:olive"}


# ---------------------------------------------------------------------------- figures
def fig4(out, ds, predictions) -> dict:
    """Fig. 4 (a) median + IQR of shape RMSE over time, (b) error vs arc length, (c) tip x/y/z of a
    representative trajectory, (d) boxplots of time-averaged error. Returns {panel: file}."""
    test, layout = ds.test, ds.layout
    t = test.time
    errors = {name: backbone_error_over_time(test.x, p, layout) for name, p in predictions.items()}
    files = {}

    fig, axes = new_figure(1, len(errors), figsize=(3.2 * len(errors), 2.8), sharey=True)
    for ax, (name, e) in zip(np.atleast_1d(axes), errors.items()):
        med, q25, q75 = median_band(e)
        ax.fill_between(t, q25, q75, color=COLORS[name], alpha=0.25, lw=0)
        ax.plot(t, med, color=COLORS[name])
        ax.set_title(LABELS.get(name, name), fontsize=9)
        ax.set_xlabel("t (s)")
    np.atleast_1d(axes)[0].set_ylabel("shape RMSE e_k (cm)")
    files["a"] = save_figure(fig, out, "fig4a_error_over_time")

    fig, ax = new_figure(figsize=(4.5, 3.2))
    s = np.asarray(layout.arc_length) * 100
    for name, p in predictions.items():
        ax.plot(s, error_along_arc(test.x, p, layout), "o-", color=COLORS[name], label=LABELS.get(name, name))
    ax.set_xlabel("arc length s (cm)")
    ax.set_ylabel("position RMSE (cm)")
    ax.legend(fontsize=7)
    files["b"] = save_figure(fig, out, "fig4b_error_along_arc")

    hybrid = predictions["hybrid"]
    avg = time_averaged_error(errors["hybrid"])
    finite = np.flatnonzero(np.isfinite(avg))
    i = int(finite[np.argsort(avg[finite])[len(finite) // 2]]) if finite.size else 0
    fig, axes = new_figure(3, 1, figsize=(5.5, 5), sharex=True)
    for j, (ax, c) in enumerate(zip(axes, "xyz")):
        ax.plot(t, 100 * layout.tip_position(test.x[i])[:, j], color=COLORS["truth"], label="ground truth")
        ax.plot(t, 100 * layout.tip_position(hybrid[i])[:, j], "--", color=COLORS["hybrid"], label="HYBRID")
        ax.set_ylabel(f"tip {c} (cm)")
    axes[0].legend(fontsize=7)
    axes[0].set_title(f"test trajectory {i} (median HYBRID error)", fontsize=9)
    axes[-1].set_xlabel("t (s)")
    files["c"] = save_figure(fig, out, "fig4c_tip_coordinates")

    fig, ax = new_figure(figsize=(5.5, 3.2))
    data = [time_averaged_error(e) for e in errors.values()]
    ax.boxplot([d[np.isfinite(d)] for d in data], tick_labels=[LABELS.get(n, n).replace(" ", "\n") for n in errors])
    ax.set_ylabel("time-averaged shape RMSE (cm)")
    ax.tick_params(axis="x", labelsize=7)
    files["d"] = save_figure(fig, out, "fig4d_boxplots")
    return files


def fig5(out, ds, predictions) -> dict:
    """Fig. 5-like backbone snapshots at t = 0, 3, 6 s (one row of panels per time, so the times
    cannot be confused) and top-view tip paths over [0, 1.5] s."""
    test, layout = ds.test, ds.layout
    shown = [n for n in ("equilibrium_prior", "residual", "hybrid") if n in predictions]
    trajs = list(range(min(4, test.n_traj)))
    times = [k for k in (0.0, 3.0, 6.0) if round(k / test.dt) <= test.n_steps] or [0.0]  # 6 s = last sample
    files = {}
    fig, axes = new_figure(len(times), len(trajs), figsize=(3.4 * len(trajs), 3.2 * len(times)),
                           subplot_kw={"projection": "3d"}, squeeze=False)
    for row, tk in enumerate(times):
        k = min(int(round(tk / test.dt)), test.n_steps - 1)
        for ax, i in zip(axes[row], trajs):
            for name, x in [("truth", test.x)] + [(n, predictions[n]) for n in shown]:
                p = 100 * layout.positions(x[i, k])
                ax.plot(p[:, 0], p[:, 1], p[:, 2], "-o" if name == "truth" else "--", ms=2, color=COLORS[name],
                        label=LABELS.get(name, "ground truth"))
            ax.set_title(f"trajectory {i}, t = {k * test.dt:.1f} s", fontsize=8)
            ax.set_xlabel("x (cm)", fontsize=7)
            ax.set_ylabel("y (cm)", fontsize=7)
            ax.set_zlabel("z (cm)", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.set_box_aspect(None, zoom=0.82)  # room for the z label inside the panel
    axes[0][0].legend(fontsize=6, loc="upper left")
    files["snapshots"] = save_figure(fig, out, "fig5a_backbone_snapshots")

    k_end = min(int(round(1.5 / test.dt)) + 1, test.n_steps)
    fig, axes = new_figure(1, len(trajs), figsize=(3.0 * len(trajs), 3.0))
    for ax, i in zip(np.atleast_1d(axes), trajs):
        for name, x in [("truth", test.x)] + [(n, predictions[n]) for n in ("residual", "hybrid") if n in predictions]:
            tip = 100 * layout.tip_position(x[i, :k_end])
            ax.plot(tip[:, 0], tip[:, 1], "-" if name == "truth" else "--", color=COLORS[name],
                    label=LABELS.get(name, "ground truth"))
        ax.set_title(f"trajectory {i}: tip, top view", fontsize=8)
        ax.set_xlabel("x (cm)")
        ax.set_aspect("equal", adjustable="datalim")
    np.atleast_1d(axes)[0].set_ylabel("y (cm)")
    np.atleast_1d(axes)[0].legend(fontsize=6)
    files["tip_paths"] = save_figure(fig, out, "fig5e_tip_paths")
    return files


def fig_sweeps(out, sweeps) -> str:
    fig, axes = new_figure(1, 3, figsize=(12, 3.2))
    for ax, (name, key) in zip(axes[:2], (("d2_fraction", "fraction"), ("beta", "beta"))):
        summary = sweeps[name]["summary"]
        xs = [float(k) for k in summary]
        for metric, color in (("backbone_rmse_cm", "tab:green"), ("tip_rmse_cm", "tab:red")):
            m = np.array([summary[k][metric]["mean"] or np.nan for k in summary], dtype=float)
            sd = np.array([summary[k][metric]["std"] or 0 for k in summary], dtype=float)
            ax.errorbar(xs, m, yerr=sd, fmt="o-", color=color, capsize=3, label=metric.replace("_rmse_cm", " RMSE"))
        ax.set_xlabel(key)
        ax.set_ylabel("HYBRID OOD RMSE (cm)")
        ax.legend(fontsize=7)
    ax = axes[2]
    for name, color in (("residual", "tab:orange"), ("hybrid", "tab:green")):
        summary = sweeps["n_train"]["summary"][name]
        xs = [int(k) for k in summary]
        m = np.array([summary[k]["backbone_rmse_cm"]["mean"] or np.nan for k in summary], dtype=float)
        sd = np.array([summary[k]["backbone_rmse_cm"]["std"] or 0 for k in summary], dtype=float)
        ax.errorbar(xs, m, yerr=sd, fmt="o-", color=color, capsize=3, label=LABELS[name])
    ax.set_xlabel("training trajectories")
    ax.set_ylabel("OOD backbone RMSE (cm)")
    ax.legend(fontsize=7)
    return save_figure(fig, out, "fig_sweeps")


# ---------------------------------------------------------------------------- text
def _table1(results) -> str:
    paper = results["paper"]["table1"]
    rows = []
    for name, row in results["table1"].items():
        p = paper.get(name, {})
        rows.append([
            LABELS.get(name, name),
            fmt(row.get("state_rmse")),
            f"{fmt(row.get('state_rmse_raw'))} ({fmt(p.get('state_rmse_raw'))})",
            f"{fmt(row.get('backbone_rmse_cm'), '.2f')} ({fmt(p.get('backbone_rmse_cm'), '.2f')})",
            f"{fmt(row.get('tip_rmse_cm'), '.2f')} ({fmt(p.get('tip_rmse_cm'), '.2f')})",
            f"{fmt(row.get('tip_orientation_rmse_deg'), '.2f')} ({fmt(p.get('tip_orientation_rmse_deg'), '.2f')})",
            fmt(row.get("completion_rate"), ".0%"),
        ])
    return markdown_table(
        ["Model", "State RMSE (normalised)", "State RMSE raw (paper)", "Backbone cm (paper)", "Tip cm (paper)",
         "Tip orientation deg (paper)", "Completed"], rows)


def _claims(results) -> tuple[str, bool]:
    rows, all_ok = [], True
    for name, c in results["claims"].items():
        measured = "n/a" if c["measured"] is None else f"{100 * c['measured']:+.1f} %"
        rows.append([name.replace("_", " "), measured, f"{100 * c['paper']:.0f} %", "yes" if c["reproduced"] else "**no**"])
        all_ok &= c["reproduced"]
    table = markdown_table(["Reduction of HYBRID's RMSE", "measured", "paper", "reproduced"], rows)
    return table, all_ok


def _sweep_table(summary, key_name) -> str:
    rows = []
    for key, s in summary.items():
        rows.append([key] + [f"{fmt(s[m]['mean'], '.3f')} ± {fmt(s[m]['std'], '.3f')}" for m in
                             ("state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm")] + [str(s["state_rmse_raw"]["n_failed"])])
    return markdown_table([key_name, "state RMSE raw", "backbone cm", "tip cm", "failed runs"], rows)


def _analysis(results) -> str:
    t = results["table1"]
    lines = []
    prior, hyb, res = (t.get(n, {}).get("backbone_rmse_cm") for n in ("equilibrium_prior", "hybrid", "residual"))
    if None not in (prior, hyb, res):
        if hyb < prior:
            lines.append(f"HYBRID improves on the anchor alone ({hyb:.2f} vs {prior:.2f} cm backbone RMSE), as the paper reports.")
        else:
            lines.append(
                f"**Not reproduced:** on this simulator the anchor alone is the better predictor: EQUILIBRIUM PRIOR reaches "
                f"{prior:.2f} cm backbone RMSE, HYBRID {hyb:.2f} cm and RESIDUAL {res:.2f} cm (paper: 15.32, 11.34, 12.21 cm). "
                "Our equilibrium prior is far more accurate than the paper's, so little is left for a residual to gain, "
                "while the linear residual is fitted on the small, slow training commands only and must extrapolate to "
                "the larger, faster OOD commands (D2, in contrast, covers the whole input box). The in-distribution "
                "figures below show how much of the residual's error comes from that shift."
            )
        if hyb < res:
            lines.append(f"HYBRID beats RESIDUAL ({hyb:.2f} vs {res:.2f} cm), the paper's 7-8 % claim in direction.")
        else:
            lines.append(f"HYBRID does not beat RESIDUAL here ({hyb:.2f} vs {res:.2f} cm).")
    idc = results.get("in_distribution", {})
    if all(n in idc for n in ("residual", "hybrid")) and None not in (res, hyb):
        lines.append(
            "In distribution -- fitted on the fit split, rolled out on the validation trajectories, which follow the "
            f"training input distribution -- RESIDUAL reaches {fmt(idc['residual']['backbone_rmse_cm'], '.2f')} cm and "
            f"HYBRID {fmt(idc['hybrid']['backbone_rmse_cm'], '.2f')} cm backbone RMSE, against {res:.2f} and {hyb:.2f} cm "
            f"out of distribution (EQUILIBRIUM PRIOR: {fmt(idc.get('equilibrium_prior', {}).get('backbone_rmse_cm'), '.2f')} "
            f"cm in distribution): the growth from one to the other measures how much each learner loses under the "
            "actuation shift."
        )
    lag = results.get("tip_lag_s", {})
    if lag.get("hybrid") is not None and lag.get("equilibrium_prior") is not None:
        lines.append(
            "Timing of the predicted motion (median over test trajectories of the delay that best aligns the predicted "
            "with the true tip path): " + ", ".join(f"{LABELS.get(n, n)} {fmt(v, '.2f')} s" for n, v in lag.items())
            + ". A predictor that lags the truth by more than the priors do has learned dynamics slower than the "
            "arm's response to the faster OOD commands, which its training commands hardly excite."
        )
    raw_prior = t.get("equilibrium_prior", {}).get("state_rmse_raw")
    if raw_prior is not None:
        lines.append(
            f"Our raw state RMSE of EQUILIBRIUM PRIOR is {raw_prior:.3f} against the paper's 2.513: the two simulators "
            "(and their force/moment scales, which dominate the raw figure) differ, so raw state RMSEs are not comparable "
            "across them; the normalised figure follows the paper's formula."
        )
    return "\n\n".join(lines)


def write_report(out, results, ds, predictions) -> Path:
    """Write all figures and ``report.md``; returns the report path.

    Parameters
    ----------
    out : str or Path
        Output directory.
    results : dict
        The run's results (the contents of ``results.json``).
    ds : Dataset
        The data set the study ran on (its test trajectories and layout).
    predictions : dict of str to array (n_test, T, n_x)
        Test rollouts per predictor, physical units.

    Returns
    -------
    Path
        ``out / "report.md"``.
    """
    out = Path(out)
    f4 = fig4(out, ds, predictions)
    f5 = fig5(out, ds, predictions)
    fs = fig_sweeps(out, results["sweeps"])
    claims_table, all_ok = _claims(results)
    d = results["dataset"]
    sweeps = results["sweeps"]
    lift_rows = [[r["lift_z"], str(r["n_features"]), fmt(r["backbone_rmse_cm"], ".2f"), fmt(r["tip_rmse_cm"], ".2f"),
                  fmt(r["state_rmse_raw"]), f"{r['fit_s']:.1f}"] for r in sweeps["lift"]["runs"]]
    base_rows = []
    paper_base = results["paper"]["baselines_artifact"]
    for name, b in results["baselines"].items():
        pb = paper_base.get(name, {})
        if not pb:  # e.g. DMDc: the artifact has no such result
            ref = "not reported"
        else:
            ref = pb.get("note") or f"{fmt(pb.get('backbone_rmse_cm'), '.2f')} / {fmt(pb.get('tip_rmse_cm'), '.2f')}"
        if b["status"] != "ok":
            base_rows.append([name, "skipped: " + b["reason"], "", "", "", ref])
            continue
        base_rows.append([name, fmt(b["backbone_rmse_cm"], ".2f"), fmt(b["tip_rmse_cm"], ".2f"),
                          fmt(b.get("tip_orientation_rmse_deg"), ".2f"), fmt(b["completion_rate"], ".0%"), ref])
    cert_rows = [[LABELS.get(n, n), fmt(c["L_R"]), "exact" if c["L_R_exact"] else "bound", fmt(c["contraction_factor"]),
                  "holds" if c["condition_11_holds"] else "fails", fmt(c["bound_9"], ".1f"),
                  "yes" if c["rollout_check"]["holds"] else "**no**"] for n, c in results["certificates"].items()]
    hp_rows = [[LABELS.get(n, n), ", ".join(f"{k}={v}" for k, v in h["best_params"].items())]
               for n, h in results["hyperparameters"].items()]
    timing = results["timings"]
    text = f"""# Continuum-arm reproduction ({results['preset']} preset)

Five predictors of the paper rolled out {ds.test.n_steps - 1} steps (dt = {ds.dt} s) on
{d['test']['used']} out-of-distribution test trajectories of the Cosserat-rod arm.
Hyper-parameters were selected on a validation split of the training trajectories only.
Numbers in parentheses are the paper's.

**Data:** D2 {d['equilibria']['used']}/{d['equilibria']['total']} equilibria converged,
D1 {d['train']['used']}/{d['train']['total']} training and {d['test']['used']}/{d['test']['total']} test
trajectories finite (the paper: 29/30 and 19/20); split for selection {d['fit_validation_split'][0]} fit /
{d['fit_validation_split'][1]} validation. Source: `{d['path']}`.

## Table I: OOD rollout RMSE

{_table1(results)}

"State RMSE (normalised)" follows the paper's formula (per-dimension training std + eps). The paper's
"State RMSE" column equals the authors' artifact's raw figure, so it is shown beside our raw one.

## The paper's claims

{claims_table}

{"All headline claims reproduce." if all_ok else "Some claims do **not** reproduce on this simulator; see the analysis."}

{_analysis(results)}

## Figures

Fig. 4 (a) median and 25-75 % band of the shape RMSE over time:
![fig4a]({f4['a']})

(b) error along the arc, (c) tip coordinates of a representative trajectory, (d) per-trajectory time-averaged error:
![fig4b]({f4['b']}) ![fig4c]({f4['c']}) ![fig4d]({f4['d']})

Fig. 5: backbone snapshots and top-view tip paths over [0, 1.5] s:
![fig5a]({f5['snapshots']})
![fig5e]({f5['tip_paths']})

## Sweeps (HYBRID with beta 0.5, linear features, lambda_P 1e-3, lambda_R 1, clip_r 2)

![sweeps]({fs})

D2 fraction ({len(results['config']['d2_fractions'])} fractions x {results['config']['d2_seeds']} seeds; the artifact reports 1.8689 at every fraction):

{_sweep_table(sweeps['d2_fraction']['summary'], 'fraction')}

beta ({results['config']['beta_seeds']} seeds; paper: 1.950 / 1.901 / 1.890 for 0.25 / 0.5 / 0.75):

{_sweep_table(sweeps['beta']['summary'], 'beta')}

Training-set size (data efficiency, {results['config']['n_train_seeds']} seeds): RESIDUAL

{_sweep_table(sweeps['n_train']['summary']['residual'], 'n_train')}

HYBRID

{_sweep_table(sweeps['n_train']['summary']['hybrid'], 'n_train')}

Lift ablation (the paper: a quadratic lift gave no rollout improvement):

{markdown_table(['residual lift', 'features', 'backbone cm', 'tip cm', 'state RMSE raw', 'fit s'], lift_rows)}

## Extra baselines (same OOD protocol)

{markdown_table(['baseline', 'backbone cm', 'tip cm', 'tip deg', 'completed', "authors' artifact backbone / tip cm"], base_rows)}

## Stability certificate (Prop. 1, normalised coordinates)

{markdown_table(['predictor', 'L_R', 'L_R is', '(1-beta)(1+L_R)', 'condition (11)', 'bound (9)', 'rollouts within (9)'], cert_rows)}

## Selected hyper-parameters

{markdown_table(['predictor', 'parameters'], hp_rows)}

## Timings

Total {timing['total_s']:.0f} s: Table I {timing['main_s']:.0f} s, sweeps
{sum(v for k, v in timing.items() if k.startswith('sweep_')):.0f} s, baselines {timing['baselines_s']:.0f} s.
"""
    path = out / "report.md"
    path.write_text(text)
    return path
