"""Figures and ``report.md`` of the continuum-arm reproduction (consumes its results only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


from anchortools.core.metrics import (
    backbone_error_over_time,
    error_along_arc,
    median_band,
    time_averaged_error,
)
from anchortools.core.files import write_text
from anchortools.io.reports import fmt, markdown_table, new_figure, save_figure
from anchortools.studies.continuum_certified_report import certified_section
from anchortools.studies.continuum_map_report import authors_section, band_map_figures, band_map_section
from anchortools.studies.styles import COLORS, LABELS, LINESTYLES, MARKERS

__all__ = ["write_figures", "write_report"]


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
        ax.plot(s, error_along_arc(test.x, p, layout), marker=MARKERS.get(name, "o"), ls=LINESTYLES.get(name, "-"),
                color=COLORS[name], label=LABELS.get(name, name), mfc="none")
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
            for axis in (ax.xaxis, ax.yaxis, ax.zaxis):  # no "1e-18" offset text over the labels
                axis.get_major_formatter().set_useOffset(False)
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
        ax.set_xlabel({"fraction": "fraction of D2 kept", "beta": "beta"}[key])
        ax.set_title({"fraction": "D2 fraction", "beta": "anchoring strength beta"}[key], fontsize=9)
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
    ax.set_title("training-set size", fontsize=9)
    ax.set_ylabel("OOD backbone RMSE (cm)")
    ax.legend(fontsize=7)
    return save_figure(fig, out, "fig_sweeps")


def fig_frequency_response(out, response: dict, title: str) -> str:
    """Bode-style plot of the tip's gain and phase under the sinusoidal tendon pull, truth and
    predictors, one line style per model."""
    fig, (ax_g, ax_p) = new_figure(2, 1, figsize=(5.5, 5), sharex=True)
    for name, r in response.items():
        style = "-o" if name == "truth" else "--s"
        f = np.asarray(r["frequency"], dtype=float)
        gain = np.array([np.nan if g is None else g for g in r["gain"]], dtype=float)
        phase = np.array([np.nan if p is None else p for p in r["phase"]], dtype=float)
        ax_g.plot(f, gain, style, ms=4, color=COLORS.get(name, "k"), label=LABELS.get(name, "ground truth"))
        ax_p.plot(f, np.degrees(np.unwrap(np.radians(phase))), style, ms=4, color=COLORS.get(name, "k"))
    ax_g.set_xscale("log")
    freqs = [float(f) for f in response["truth"]["frequency"]]
    ax_p.set_xticks(freqs, [f"{f:g}" for f in freqs])
    ax_p.minorticks_off()
    ax_g.minorticks_off()
    ax_g.set_ylabel("tip gain (m/m)")
    ax_p.set_ylabel("tip phase (deg)")
    ax_p.set_xlabel("tendon-1 input frequency (Hz)")
    ax_g.set_title(title, fontsize=9)
    ax_g.legend(fontsize=7)
    return save_figure(fig, out, "fig_frequency_response")


def fig_regime_map(out, regimes: dict) -> str | None:
    """Backbone RMSE of each predictor against the quasi-static error of the test set, one
    marker per regime, one colour per predictor (the regime map)."""
    maps = {name: r["regime_map"] for name, r in regimes.items() if r.get("regime_map")}
    if not maps:
        return None
    markers = dict(zip(maps, "os^D"))
    lines = dict(zip(maps, ("-", "--", "-.", ":")))
    fig, ax = new_figure(figsize=(7.5, 5))
    for regime, m in maps.items():
        qs = np.array([row["quasi_static_error"]["backbone_cm"] for row in m["runs"]], dtype=float)
        order = np.argsort(qs)
        for name in MAP_ORDER:
            if name not in m["runs"][0]:
                continue
            e = np.array([np.nan if row[name]["backbone_rmse_cm"] is None else row[name]["backbone_rmse_cm"]
                          for row in m["runs"]], dtype=float)
            ax.plot(qs[order], e[order], lines[regime] + markers[regime], color=COLORS[name], ms=5,
                    label=f"{LABELS[name]} ({regime} arm)")
            if name == "equilibrium_prior":  # which multiple of the first mode each point is
                for q, y, row in zip(qs, e, m["runs"]):
                    ax.annotate(f"{row['scale']:g} f1", (q, y), textcoords="offset points", xytext=(4, -10), fontsize=6,
                                color="0.3")
    lo, hi = ax.get_xlim()
    ax.plot([lo, hi], [lo, hi], ":", color="0.4", lw=1, label="error = quasi-static error")
    ax.set_xlabel("quasi-static error of the test data (cm, backbone)")
    ax.set_ylabel("OOD backbone RMSE (cm)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("regime map: test commands at multiples of the first mode f1 (labels)", fontsize=9)
    return save_figure(fig, out, "fig_regime_map")


MAP_ORDER = ("equilibrium_prior", "residual", "hybrid", "neural_hybrid")


# ---------------------------------------------------------------------------- text
def _preset_note(config: dict) -> str:
    """What a reduced preset changes against the paper's protocol, in words."""
    notes = []
    if config.get("mlp"):
        notes.append("smaller neural anchors (" + ", ".join(f"{k.split('__')[-1]} {v}" for k, v in config["mlp"].items()) + ")")
    mlp = config.get("baseline_params", {}).get("mlp")
    if mlp:
        notes.append("a smaller MLP baseline (" + ", ".join(f"{k} {v}" for k, v in mlp.items()) + ")")
    if not config.get("map_scales"):
        notes.append("no regime map")
    return "; ".join(notes)


def _pm(stat: dict, spec: str = ".2f") -> str:
    """mean ± std (min-max) over seeds; the value alone for one seed."""
    if stat is None or stat.get("mean") is None:
        return "failed"
    if stat["min"] == stat["max"]:
        return fmt(stat["mean"], spec)
    return f"{fmt(stat['mean'], spec)} ± {fmt(stat['std'], spec)} ({fmt(stat['min'], spec)}-{fmt(stat['max'], spec)})"


def _table1(res, paper) -> str:
    rows = []
    for name, row in res["table1"].items():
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
    for name, reason in res.get("failed", {}).items():
        rows.append([LABELS.get(name, name), reason, "", "", "", "", "0%"])
    return markdown_table(
        ["Model", "State RMSE (normalised)", "State RMSE raw (paper)", "Backbone cm (paper)", "Tip cm (paper)",
         "Tip orientation deg (paper)", "Completed"], rows)


def _fitted(stats: dict) -> bool:
    """Whether a predictor's seed summary has any data set it was fitted on (a fitted predictor
    always has a completion rate, a failed rollout included)."""
    return stats["completion_rate"]["mean"] is not None


def _seed_summary_table(summary: dict) -> str:
    rows = [[LABELS.get(n, n), *(_pm(t[k], spec) if _fitted(t) else "not fitted" for k, spec in
                                 (("backbone_rmse_cm", ".2f"), ("tip_rmse_cm", ".2f"), ("state_rmse", ".3f"))),
             fmt(t["completion_rate"]["mean"], ".0%") if _fitted(t) else "not fitted"] for n, t in summary["table1"].items()]
    return markdown_table(["Model", "backbone cm: mean ± std (min-max)", "tip cm", "state RMSE (normalised)",
                           "completed (mean)"], rows)


def _claims_table(summary: dict) -> str:
    rows = []
    for name, c in summary["claims"].items():
        per = ", ".join("n/a" if m is None else f"{100 * m:+.0f} %" for m in c["measured"])
        rows.append([name.replace("_", " "), per, f"{100 * c['paper']:.0f} %", f"{c['holds']} of {c['n']}",
                     f"{c['reproduced']} of {c['n']}"])
    return markdown_table(["Reduction of HYBRID's RMSE", "measured per seed", "paper", "holds (> 0)",
                           "reproduced (within 10 points)"], rows)


def _rule_table(plant: dict) -> str:
    seeds = list(plant["per_seed"])
    for s in seeds:  # in the rule's order: R1, R2, R3a, R3b, R4 ...
        plant["per_seed"][s]["clauses"].sort(key=lambda c: c["name"])
    first = plant["per_seed"][seeds[0]]["clauses"]
    rows = []
    for i, c in enumerate(first):
        per = [plant["per_seed"][s]["clauses"][i] for s in seeds]
        data_clause = len({p["value"] for p in per}) > 1 or c["name"].startswith(("R2", "R3b"))
        value = "; ".join(f"seed {s}: {p['value']}" for s, p in zip(seeds, per)) if data_clause else c["value"]
        rows.append([c["name"], value, c["threshold"], ", ".join("yes" if p["holds"] else "**no**" for p in per)])
    return markdown_table(["clause", "measured", "required", "holds (per data seed)"], rows)


def _quasi_static_rows(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        q = res["diagnostics"].get("quasi_static_error")
        if q:
            rows.append([seed, fmt(q["train"]["backbone_cm"], ".2f"), fmt(q["train"]["tip_cm"], ".2f"),
                         fmt(q["test"]["backbone_cm"], ".2f"), fmt(q["test"]["tip_cm"], ".2f"),
                         fmt(res["table1"].get("equilibrium_prior", {}).get("backbone_rmse_cm"), ".2f")])
    return markdown_table(["data seed", "train: backbone cm", "train: tip cm", "OOD test: backbone cm", "OOD test: tip cm",
                           "EQUILIBRIUM PRIOR OOD backbone cm"], rows) if rows else "(no plant: not computed)"


def _selection_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        for name, modes in res["diagnostics"]["selection_modes"].items():
            for mode in ("paper_fixed", "one_step", "rollout"):
                m = modes[mode]
                params = ", ".join(f"{k}={v}" for k, v in m["params"].items() if k.startswith("residual__"))
                rows.append([seed, LABELS[name], mode.replace("_", " "), params, fmt(m["backbone_rmse_cm"], ".2f"),
                             fmt(m["tip_rmse_cm"], ".2f"), fmt(m["completion_rate"], ".0%")])
    return markdown_table(["seed", "model", "selection", "residual parameters", "backbone cm", "tip cm", "completed"], rows)


def _forms_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        for setting, forms in res["diagnostics"].get("residual_forms", {}).items():
            rows.append([seed, setting.replace("_", " ")] + [f"{fmt(forms[f]['backbone_rmse_cm'], '.2f')} / "
                                                             f"{fmt(forms[f]['tip_rmse_cm'], '.2f')}"
                                                             for f in ("increment", "direct")])
    return markdown_table(["seed", "RESIDUAL setting", "paper's form (Eq. 13): backbone / tip cm",
                           "authors' code (direct): backbone / tip cm"], rows) if rows else ""


def _response_table(response: dict) -> str:
    freqs = response["truth"]["frequency"]
    rows = []
    for name, r in response.items():
        rows.append([LABELS.get(name, "ground truth")] + [f"{fmt(g, '.3f')} / {fmt(p, '.0f')}"
                                                         for g, p in zip(r["gain"], r["phase"])])
    return markdown_table(["model"] + [f"{f:g} Hz: gain m/m / phase deg" for f in freqs], rows)


def _modes_table(res: dict) -> str:
    rows = []
    for name, modes in res["diagnostics"]["dominant_modes"].items():
        rows.append([LABELS.get(name, name)] + [f"{m['modulus']:.3f} @ {m['frequency_hz']:.2f} Hz (zeta {m['damping_ratio']:.2f})"
                                                for m in modes[:4]])
    return markdown_table(["model", "1st", "2nd", "3rd", "4th"], rows)


def _win_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        w = res["diagnostics"]["win_rates"]
        rows.append([seed] + [f"{v['wins']} of {v['n']}" for v in w.values()])
    names = list(next(iter(regime["seeds"].values()))["diagnostics"]["win_rates"])
    return markdown_table(["data seed"] + [n.replace("_vs_", " beats ").replace("_", " ") for n in names], rows)


def _sweep_table(summary, key_name) -> str:
    rows = []
    for key, s in summary.items():
        rows.append([key] + [f"{fmt(s[m]['mean'], '.3f')} ± {fmt(s[m]['std'], '.3f')}" for m in
                             ("state_rmse_raw", "backbone_rmse_cm", "tip_rmse_cm")] + [str(s["state_rmse_raw"]["n_failed"])])
    return markdown_table([key_name, "state RMSE raw", "backbone cm", "tip cm", "failed runs"], rows)


def _analysis(res) -> str:
    t = res["table1"]
    lines = []
    prior, hyb, rsd = (t.get(n, {}).get("backbone_rmse_cm") for n in ("equilibrium_prior", "hybrid", "residual"))
    if None not in (prior, hyb, rsd):
        if hyb < prior:
            lines.append(f"HYBRID improves on the anchor alone ({hyb:.2f} vs {prior:.2f} cm backbone RMSE), as the paper reports.")
        else:
            lines.append(f"**Not reproduced:** the anchor alone is the better predictor here: EQUILIBRIUM PRIOR reaches "
                         f"{prior:.2f} cm backbone RMSE, HYBRID {hyb:.2f} cm and RESIDUAL {rsd:.2f} cm (paper: 15.32, 11.34, "
                         "12.21 cm).")
        if hyb < rsd:
            lines.append(f"HYBRID beats RESIDUAL ({hyb:.2f} vs {rsd:.2f} cm), the paper's 7-8 % claim in direction.")
        else:
            lines.append(f"HYBRID does not beat RESIDUAL here ({hyb:.2f} vs {rsd:.2f} cm).")
    idc = res.get("in_distribution", {})
    if all(n in idc for n in ("residual", "hybrid")) and None not in (rsd, hyb):
        lines.append(
            "In distribution (fit split, rolled out on the validation trajectories, which follow the training input "
            f"distribution) RESIDUAL reaches {fmt(idc['residual']['backbone_rmse_cm'], '.2f')} cm and HYBRID "
            f"{fmt(idc['hybrid']['backbone_rmse_cm'], '.2f')} cm, against {rsd:.2f} and {hyb:.2f} cm out of distribution "
            f"(EQUILIBRIUM PRIOR {fmt(idc.get('equilibrium_prior', {}).get('backbone_rmse_cm'), '.2f')} cm in "
            "distribution): the growth measures what each learner loses under the actuation shift.")
    lag = res.get("tip_lag_s", {})
    if lag.get("hybrid") is not None and lag.get("equilibrium_prior") is not None:
        lines.append("Median delay that best aligns the predicted with the true tip path: "
                     + ", ".join(f"{LABELS.get(n, n)} {fmt(v, '.2f')} s" for n, v in lag.items()) + ".")
    return "\n\n".join(lines)


def _diagnosis(regime: dict, res: dict) -> str:
    """What the diagnostics say about the first data set: the static anchor's floor, the best
    HYBRID any selection reached, and HYBRID's learned mode against the arm's."""
    lines = []
    t, diag = res["table1"], res["diagnostics"]
    prior = t.get("equilibrium_prior", {}).get("backbone_rmse_cm")
    q = diag.get("quasi_static_error")
    if q and prior is not None:
        qs = q["test"]["backbone_cm"]
        why = ("below it, because the beta = 0.5 pull toward P(u) is a first-order lag that follows fast commands only "
               "partly, as the arm does" if prior < qs else "above it, by the fitting error of the linear anchor")
        lines.append(
            f"A perfect static anchor would score {qs:.2f} cm on this test set (its quasi-static error); EQUILIBRIUM "
            f"PRIOR scores {prior:.2f} cm, {why}. The training set is {q['train']['backbone_cm']:.2f} cm from statics: "
            "that is all the dynamics the residual sees before the shift.")
    modes = diag.get("selection_modes", {}).get("hybrid")
    if modes and prior is not None:
        best = min(modes, key=lambda m: modes[m]["backbone_rmse_cm"] if modes[m]["backbone_rmse_cm"] is not None else np.inf)
        value = modes[best]["backbone_rmse_cm"]
        verdict = "beats" if value is not None and value < prior else "does not beat"
        lines.append(f"The best HYBRID of the three selections ({best.replace('_', ' ')}, {fmt(value, '.2f')} cm) {verdict} "
                     f"the anchor alone ({prior:.2f} cm).")
    best_table = min((v for v in t.values() if v.get("backbone_rmse_cm") is not None), key=lambda v: v["backbone_rmse_cm"],
                     default=None)
    better = [f"{n} ({b['backbone_rmse_cm']:.2f} cm)" for n, b in res.get("baselines", {}).items()
              if b.get("status") == "ok" and b.get("backbone_rmse_cm") is not None and best_table is not None
              and b["backbone_rmse_cm"] < best_table["backbone_rmse_cm"]]
    if better:
        lines.append("Of the extra baselines, " + ", ".join(better) + " beat every predictor of Table I here "
                     f"(best: {best_table['backbone_rmse_cm']:.2f} cm).")
    learned = diag.get("dominant_modes", {}).get("hybrid")
    figures = (regime.get("plant") or {}).get("figures")
    if learned and figures:
        osc = [m for m in learned if m["frequency_hz"] > 0.2]
        if osc:
            m, f_arm, z_arm = osc[0], figures["mode_actuated_hz"], figures["zeta_actuated"]
            if m["damping_ratio"] < 0.5 * z_arm:
                meaning = "much less damped than the arm's, so the predicted arm rings after every fast command"
            elif abs(m["frequency_hz"] - f_arm) > 0.25 * f_arm:
                meaning = "at a frequency the arm does not have, so the predicted motion oscillates and lags where the arm does not"
            else:
                meaning = "close to the arm's in frequency and damping"
            lines.append(
                f"HYBRID's least damped oscillatory mode is |lambda| = {m['modulus']:.3f} at {m['frequency_hz']:.2f} Hz "
                f"(damping ratio {m['damping_ratio']:.3f}); the arm's first actuated mode is {f_arm:.2f} Hz with damping "
                f"ratio {z_arm:.3f}: the learned mode is {meaning}. The frequency response below shows where the learned "
                "gains depart from the arm's.")
    return ("\n\n" + "\n\n".join(lines)) if lines else ""


def _baseline_rows(res, paper_base) -> list:
    rows = []
    for name, b in res["baselines"].items():
        pb = paper_base.get(name, {})
        ref = "not reported" if not pb else (pb.get("note") or f"{fmt(pb.get('backbone_rmse_cm'), '.2f')} / "
                                                                f"{fmt(pb.get('tip_rmse_cm'), '.2f')}")
        if b["status"] != "ok":
            rows.append([name, "skipped: " + b["reason"], "", "", "", ref])
        else:
            rows.append([name, fmt(b["backbone_rmse_cm"], ".2f"), fmt(b["tip_rmse_cm"], ".2f"),
                         fmt(b.get("tip_orientation_rmse_deg"), ".2f"), fmt(b["completion_rate"], ".0%"), ref])
    return rows


def _regime_section(out: Path, name: str, regime: dict, results: dict) -> str:
    """The report section of one regime; its figures live in ``out / name``."""
    paper = results["paper"]
    config = results["config"]
    seeds = regime["summary"]["seeds"]
    first = regime["seeds"][seeds[0]]
    figs = {k: f"{name}/{v}" for k, v in regime.get("figures", {}).items()}
    d = first["dataset"]
    parts = [f"## Regime `{name}`"]
    if regime.get("arm"):
        parts.append(regime["arm"].get("description", ""))
    if regime.get("plant"):
        plant = regime["plant"]
        parts.append(f"### The arm against the {plant.get('rule', 'dynamic')}-regime rule (predictor-independent; written before any predictor was fitted)\n\n"
                     + _rule_table(plant)
                     + f"\n\nThe rule holds on {plant['holds_on']} of {len(plant['per_seed'])} data seed(s) "
                     f"(the data clauses {'R2 and S3' if plant.get('rule') == 'resonant' else 'R2 and R3b'} are measured on "
                     "each seed's own data; the regime was chosen on a separate evaluation, see "
                     "`anchortools.studies.regimes`).")
        parts.append("### Quasi-static error of the data\n\nBackbone RMSE between the true states and the exact static "
                     f"equilibrium at each sample's input (every k-th sample, k = {config['quasi_static_stride']}): how far the data "
                     "are from what a perfect static anchor predicts.\n\n" + _quasi_static_rows(regime))
    parts.append(
        f"### Table I over {len(seeds)} data set(s)\n\nData seeds {', '.join(seeds)}; each data set is drawn anew (D2, "
        f"training and test commands) for the same arm. First data set: D2 {d['equilibria']['used']}/"
        f"{d['equilibria']['total']} equilibria converged, D1 {d['train']['used']}/{d['train']['total']} training and "
        f"{d['test']['used']}/{d['test']['total']} test trajectories finite; split for selection "
        f"{d['fit_validation_split'][0]} fit / {d['fit_validation_split'][1]} validation.\n\n"
        + _seed_summary_table(regime["summary"])
        + f"\n\nThe first data set (seed {seeds[0]}) in the paper's format, the paper's figures in parentheses:\n\n"
        + _table1(first, paper["table1"]))
    unfitted = [f"{LABELS.get(n, n)}, data set {seed}: {reason}."
                for seed, res in regime["seeds"].items() for n, reason in res.get("failed", {}).items()]
    if unfitted:
        parts.append("\n".join(unfitted) + " The other predictors, the baselines and the later stages are reported "
                     "without it.")
    parts.append("### The paper's claims, per data seed\n\n" + _claims_table(regime["summary"]))
    parts.append("### Why: analysis of the first data set\n\n" + _analysis(first) + _diagnosis(regime, first))
    parts.append("Per-trajectory wins (backbone RMSE over the whole horizon; a failed rollout loses):\n\n" + _win_table(regime))
    parts.append("Dominant eigenvalues of each predictor's one-step map at the training mean (modulus @ frequency): a "
                 "lightly damped learned mode that the arm does not have makes a rollout ring or lag.\n\n" + _modes_table(first))
    response = first["diagnostics"].get("frequency_response")
    if response:
        parts.append(f"Frequency response of the tip to a {1000 * config['response_amplitude']:g} mm sinusoidal pull of "
                     "tendon 1 about the unactuated arm (gain: tip displacement along the pull per tendon displacement, "
                     f"m/m; phase against the input, wrapped to (-180, 180] here and unwrapped in the figure):\n\n{_response_table(response)}\n\n![frequency response]({name}/{regime['response_figure']})")
    parts.append("### Three ways to set RESIDUAL's and HYBRID's hyper-parameters\n\nThe paper's fixed setting "
                 "(lambda_R = 1, clip_r = 2), one-step validation selection (the paper's protocol, used for Table I) and "
                 "rollout validation selection (open-loop RMSE over the validation trajectories' horizon), each refitted "
                 "on all training trajectories and scored on the OOD test set:\n\n" + _selection_table(regime))
    forms = _forms_table(regime)
    if forms:
        parts.append("### RESIDUAL's two forms\n\nThe paper's Eq. 13 (`Residual(form=\"increment\")`, target "
                     "x_{k+1} - x_k, ridge pulls the map toward the identity; our Table I) and the authors' released code "
                     "(`form=\"direct\"`, x_{k+1} regressed on [x_k; u_k], ridge pulls toward zero; the paper's Table I "
                     "RESIDUAL row, 1.943, is this form's figure in the authors' artifact), same hyper-parameters:\n\n" + forms)
    if figs:
        parts.append(
            f"### Figures (data seed {seeds[0]})\n\nFig. 4 (a) median and 25-75 % band of the shape RMSE over time:\n"
            f"![fig4a]({figs['a']})\n\n(b) error along the arc, (c) tip coordinates of a representative trajectory, (d) "
            f"per-trajectory time-averaged error:\n![fig4b]({figs['b']}) ![fig4c]({figs['c']}) ![fig4d]({figs['d']})\n\n"
            f"Fig. 5: backbone snapshots at t = 0, 3 and 6 s (one row per time), and top-view tip paths over "
            f"[0, 1.5] s:\n![fig5a]({figs['snapshots']})\n"
            f"![fig5e]({figs['tip_paths']})")
    sweeps = first.get("sweeps")
    if sweeps:
        lift_rows = [[r["lift_z"], str(r["n_features"]), fmt(r["backbone_rmse_cm"], ".2f"), fmt(r["tip_rmse_cm"], ".2f"),
                      fmt(r["state_rmse_raw"]), f"{r['fit_s']:.1f}"] for r in sweeps["lift"]["runs"]]
        parts.append(
            f"### Sweeps (data seed {seeds[0]}; HYBRID with beta 0.5, linear features, lambda_P 1e-3, lambda_R 1, "
            f"clip_r 2)\n\n" + (f"![sweeps]({figs['sweeps']})\n\n" if "sweeps" in figs else "")
            + f"D2 fraction ({len(config['d2_fractions'])} fractions x {config['d2_seeds']} seeds; the artifact reports "
            f"1.8689 at every fraction):\n\n{_sweep_table(sweeps['d2_fraction']['summary'], 'fraction')}\n\n"
            f"beta ({config['beta_seeds']} seeds; paper: 1.950 / 1.901 / 1.890 for 0.25 / 0.5 / 0.75):\n\n"
            f"{_sweep_table(sweeps['beta']['summary'], 'beta')}\n\n"
            f"Training-set size ({config['n_train_seeds']} seeds): RESIDUAL\n\n"
            f"{_sweep_table(sweeps['n_train']['summary']['residual'], 'n_train')}\n\nHYBRID\n\n"
            f"{_sweep_table(sweeps['n_train']['summary']['hybrid'], 'n_train')}\n\n"
            "Lift ablation (the paper: a quadratic lift gave no rollout improvement):\n\n"
            + markdown_table(['residual lift', 'features', 'backbone cm', 'tip cm', 'state RMSE raw', 'fit s'], lift_rows))
    parts.append(f"### Extra baselines (data seed {seeds[0]}, same OOD protocol)\n\n"
                 + markdown_table(['baseline', 'backbone cm', 'tip cm', 'tip deg', 'completed',
                                   "authors' artifact backbone / tip cm"], _baseline_rows(first, paper["baselines_artifact"])))
    parts.append(authors_section(regime))
    parts.append(certified_section(regime))
    cert_rows = [[LABELS.get(n, n), fmt(c["L_R"]), "exact" if c["L_R_exact"] else "bound", fmt(c["contraction_factor"]),
                  "holds" if c["condition_11_holds"] else "fails", fmt(c["bound_9"], ".1f", missing="none (no anchor)"),
                  "yes" if c["rollout_check"]["holds"] else "**no**"] for n, c in first["certificates"].items()]
    parts.append(f"### Stability certificate (Prop. 1, normalised coordinates, data seed {seeds[0]})\n\n"
                 "L_R is the residual's Lipschitz constant over the training box (exact for linear lifts, a bound "
                 "otherwise); condition (11), (1 - beta)(1 + L_R) < 1, makes the anchored map a contraction, and then "
                 "bound (9) limits every rollout. When (11) fails, (9) is still a valid but growing bound; the last "
                 "column checks the actual rollouts against it.\n\n"
                 + markdown_table(['predictor', 'L_R', 'L_R is', '(1-beta)(1+L_R)', 'condition (11)', 'bound (9)',
                                   'rollouts within (9)'], cert_rows))
    hp_rows = [[seed, LABELS.get(n, n), ", ".join(f"{k}={v}" for k, v in h["best_params"].items())]
               for seed, res in regime["seeds"].items() for n, h in res["hyperparameters"].items()]
    parts.append("### Selected hyper-parameters (one-step validation)\n\n"
                 + markdown_table(['seed', 'predictor', 'parameters'], hp_rows))
    return "\n\n".join(p for p in parts if p)


def write_figures(out, res: dict, ds, predictions: dict) -> dict:
    """Figures 4 and 5 (and the sweeps, if ``res`` has them) of one data set into ``out``.

    Parameters
    ----------
    out : str or Path
        The regime's output directory (existing).
    res : dict
        That data set's results (:func:`~anchortools.studies.continuum.run_data_set`).
    ds : Dataset
        The data set (its test trajectories and layout).
    predictions : dict of str to array (n_test, T, n_x)
        Test rollouts per predictor, physical units.

    Returns
    -------
    dict
        Panel -> file name (relative to ``out``).
    """
    out = Path(out)
    files = {**fig4(out, ds, predictions), **fig5(out, ds, predictions)}
    if res.get("sweeps"):
        files["sweeps"] = fig_sweeps(out, res["sweeps"])
    return files


def write_report(out, results) -> Path:
    """Write the cross-regime figures and ``report.md`` (the per-regime figures were written
    by :func:`write_figures`); returns the report path.

    Parameters
    ----------
    out : str or Path
        Output directory of the run.
    results : dict
        The run's results (the contents of ``results.json``).

    Returns
    -------
    Path
        ``out / "report.md"``.
    """
    out = Path(out)
    regimes = results["regimes"]
    for name, regime in regimes.items():
        response = next(iter(regime["seeds"].values()))["diagnostics"].get("frequency_response")
        if response:
            regime["response_figure"] = fig_frequency_response(out / name, response, f"{name} arm: tip response to tendon 1")
    map_fig = fig_regime_map(out, regimes)
    overview = []
    for name, regime in regimes.items():
        s = regime["summary"]
        for model, t in s["table1"].items():
            overview.append([name, LABELS.get(model, model), *(_pm(t[k]) if _fitted(t) else "not fitted"
                                                                for k in ("backbone_rmse_cm", "tip_rmse_cm"))])
    claim_rows = [[name, c.replace("_", " "), f"{v['holds']} of {v['n']}", f"{100 * v['paper']:.0f} %"]
                  for name, regime in regimes.items() for c, v in regime["summary"]["claims"].items()]
    parts = [
        f"# Continuum-arm study ({results['preset']} preset)",
        "The paper's five predictors rolled out open loop on out-of-distribution test trajectories of the Cosserat-rod "
        f"arm, in {len(regimes)} regime(s): {', '.join(f'`{n}`' for n in regimes)}. Hyper-parameters were selected on a "
        "validation split of the training trajectories only; every claim is stated per data seed. "
        + (f"Preset settings: {_preset_note(results['config'])}." if _preset_note(results['config']) else ""),
        "## Overview: Table I over data seeds (backbone and tip RMSE, cm)\n\n"
        + markdown_table(["regime", "model", "backbone: mean ± std (min-max)", "tip"], overview),
        "## The paper's claims, per regime\n\n"
        + markdown_table(["regime", "claim (HYBRID's reduction)", "holds on", "paper"], claim_rows),
    ]
    if map_fig:
        rows = []
        for name, regime in regimes.items():
            for row in regime.get("regime_map", {}).get("runs", []):
                rows.append([name, f"{row['scale']:g}", f"{row['frequency_band_hz'][0]:.2f}-{row['frequency_band_hz'][1]:.2f}",
                             fmt(row["quasi_static_error"]["backbone_cm"], ".2f")]
                            + [fmt(row[m]["backbone_rmse_cm"], ".2f") if m in row else "" for m in MAP_ORDER])
        parts.append(
            "## Regime map: when does anchoring plus a residual pay off?\n\nEach regime's predictors (first data seed) "
            "rolled out on test sets whose dominant command frequencies are fixed multiples of the arm's first bending "
            "mode (amplitudes of the OOD distribution), plotted against the quasi-static error of those test sets, i.e. "
            "the error of a perfect static anchor. Below the dotted line a predictor beats a perfect static anchor.\n\n"
            f"![regime map]({map_fig})\n\n"
            + markdown_table(["regime", "f / f1", "band Hz", "quasi-static cm"] + [LABELS[m] + " cm" for m in MAP_ORDER], rows))
    if results.get("band_map"):
        parts.append(band_map_section(results["band_map"], band_map_figures(out, results["band_map"])))
    parts += [_regime_section(out, name, regime, results) for name, regime in regimes.items()]
    parts.append(f"## Timings\n\nThe stages took {results['timings']['stages_s']:.0f} s of computation (data generation "
                 f"not included); this invocation ran {results['timings']['total_s']:.0f} s (stages finished by an earlier "
                 "invocation are reused).")
    path = out / "report.md"
    write_text(path, "\n\n".join(parts) + "\n", what="report")
    return path
