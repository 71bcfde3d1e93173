"""Figures and ``report.md`` of the soft-tail reproduction (consumes its results only).

Fig. 6 f: mean angle RMSE per switching frequency (bars per predictor; whiskers the spread
over data seeds, or over runs with one seed). Fig. 6 g-h: open-loop angle rollouts at the
shifted frequencies against the measured angle, pump activation shaded, the bending envelope
dashed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


from anchortools.core.files import write_text
from anchortools.io.reports import fmt, markdown_table, new_figure, save_figure
from anchortools.studies.styles import COLORS, LABELS, LINESTYLES

__all__ = ["write_report"]

#: Predictors drawn in the rollout figures (the paper's Fig. 6 g-h).
ROLLOUT_PREDICTORS = ("equilibrium_prior", "residual", "hybrid")
PUMP_COLORS = ("tab:red", "tab:blue")


# ---------------------------------------------------------------------------- figures
def _bars(results: dict) -> tuple[list, list, np.ndarray, np.ndarray, np.ndarray]:
    """Test labels, predictor names, and per (predictor, label) the bar height (mean over data
    seeds of the mean RMSE, inf if any is) and the whisker ends (min and max over data seeds, or
    over runs with one seed)."""
    summary = results["summary"]["mean_rmse_deg"]
    labels, names = list(summary), list(next(iter(summary.values())))
    seeds = list(results["seeds"])
    first = results["seeds"][seeds[0]]["scores"]
    height, lo, hi = (np.full((len(names), len(labels)), np.inf) for _ in range(3))
    for j, name in enumerate(names):
        for i, label in enumerate(labels):
            means = np.array([np.inf if v is None else v for v in summary[label][name]], dtype=float)
            spread = np.asarray(first[label]["predictors"][name]["rmse_deg"], dtype=float) if len(seeds) == 1 else means
            height[j, i] = np.mean(means)
            lo[j, i], hi[j, i] = np.min(spread), np.max(spread)
    return labels, names, height, lo, hi


def fig_mean_rmse(out: Path, results: dict) -> str:
    """Fig. 6 f: mean RMSE per frequency and predictor."""
    labels, names, height, lo, hi = _bars(results)
    first = next(iter(results["seeds"].values()))["scores"]
    finite = np.isfinite(hi)
    top = 1.15 * float(hi[finite].max()) if finite.any() else 1.0
    fig, ax = new_figure(figsize=(1.6 + 1.4 * len(labels) * len(names) / 3, 3.4))
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        x = np.arange(len(labels)) + (j - (len(names) - 1) / 2) * width
        h = height[j]
        ok = np.isfinite(h) & np.isfinite(hi[j])
        err = np.where(ok, [h - lo[j], hi[j] - h], 0.0)
        bars = ax.bar(x, np.minimum(h, top), width, color=COLORS.get(name), label=_name(name),
                      yerr=err, capsize=2, ecolor="0.2", error_kw={"lw": 0.8})
        for b, v in zip(bars, h, strict=True):
            if v > top:  # off the scale (or a failed rollout): say so instead of hiding it
                b.set_hatch("//")
                ax.text(b.get_x() + b.get_width() / 2, top, "inf" if not np.isfinite(v) else f"{v:.0f}",
                        ha="center", va="bottom", fontsize=6, rotation=90)
    ticks = [f"{lab}\n(in distribution)" if first[lab]["in_distribution"] else lab for lab in labels]
    ax.set_xticks(np.arange(len(labels)), ticks)
    ax.set_ylim(0, top * 1.1)
    ax.set_xlabel("switching frequency of the test runs")
    ax.set_ylabel("mean angle RMSE (deg)")
    spread = "min-max over data seeds" if len(results["seeds"]) > 1 else "min-max over runs"
    ax.set_title(f"Open-loop angle RMSE (whiskers: {spread})", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save_figure(fig, out, "fig6f_mean_rmse")


def _pump_spans(ax, t: np.ndarray, u: np.ndarray) -> None:
    """Shade the samples where each pump is the active one."""
    for p, color in enumerate(PUMP_COLORS):
        on = u[:, p] > u[:, 1 - p]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
        dt = t[1] - t[0]
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            ax.axvspan(t[a], t[b - 1] + dt, color=color, alpha=0.15, lw=0,
                       label=f"pump {p + 1} on" if a == edges[0] else None)


def rollout_indices(ds, results_seed: dict) -> dict:
    """Per shifted frequency, the test run drawn: the first run at the highest PWM level (the
    largest swing), or the first run of that frequency."""
    labels = ds.metadata.get("trajectories", {}).get("test")
    out = {}
    for label, g in results_seed["groups"].items():
        if g["in_distribution"]:
            continue
        idx = g["indices"]
        if labels:
            best = max(idx, key=lambda i: (labels[i].get("level", 0) or 0, -i))
        else:
            best = max(idx, key=lambda i: (float(np.max(ds.test.u[i])), -i))
        out[label] = int(best)
    return out


def fig_rollouts(out: Path, ds, predictions: dict, results_seed: dict, scale: float) -> tuple[str, dict]:
    """Fig. 6 g-h: angle rollouts at the shifted frequencies."""
    chosen = rollout_indices(ds, results_seed)
    env = results_seed["envelope_deg"]
    t = ds.test.time
    fig, axes = new_figure(len(chosen), 1, figsize=(7.0, 2.6 * len(chosen)), sharex=True, squeeze=False)
    lim = 1.6 * env
    for ax, (label, i) in zip(axes[:, 0], chosen.items(), strict=True):
        _pump_spans(ax, t, ds.test.u[i])
        ax.plot(t, ds.test.x[i, :, 0] * scale, color=COLORS["truth"], lw=2.2, alpha=0.8,
                label="ground truth (measured)")
        for name in ROLLOUT_PREDICTORS:
            if name in predictions:
                y = predictions[name][i, :, 0] * scale
                ax.plot(t, np.clip(y, -lim, lim), color=COLORS[name], ls=LINESTYLES.get(name, "-"), lw=1.3,
                        label=LABELS[name])
        for sign in (1, -1):
            ax.axhline(sign * env, color="k", ls="--", lw=0.8, label="bending envelope" if sign == 1 else None)
        ax.set_ylim(-lim, lim)
        ax.set_ylabel("angle theta (deg)")
        level = (ds.metadata.get("trajectories", {}).get("test") or [{}] * (i + 1))[i].get("level")
        duty = f"duty {level:g}, " if isinstance(level, (int, float)) else ""
        ax.set_title(f"{label} switching ({duty}test run {i}; trained at {results_seed['train_hz']:g} Hz)",
                     fontsize=9)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=7, ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    return save_figure(fig, out, "fig6gh_rollouts"), chosen


# ---------------------------------------------------------------------------- tables
def _name(key: str) -> str:
    """Display name of a predictor (``_h0`` / ``_mem``: the rollout-selected memoryless / memory ones)."""
    base, suffix = (key[:-3], " (h=0, rollout-selected)") if key.endswith("_h0") else \
        (key[:-4], " (memory)") if key.endswith("_mem") else (key, "")
    label = "RESIDUAL (direct)" if base == "residual_direct" else LABELS.get(base, base.upper())
    return label + suffix


def _claim_name(key: str) -> str:
    ours, other = key.split("_vs_")
    return f"{_name(ours)} vs {_name(other)}"


def _claims_table(results: dict, summary_key: str = "summary") -> str:
    rows = []
    for key, c in results[summary_key]["claims"].items():
        per = " / ".join(fmt(None if v is None else 100 * v, "+.1f", "n/a") for v in c["measured"])
        rows.append([_claim_name(key), f"at least {100 * c['paper']:.0f} %", per,
                     f"{c['holds']} of {c['n']}", f"{c['reproduced']} of {c['n']}"])
    seeds = "given data" if results["data"] == "given" else "seed " + " / ".join(results["seeds"])
    return markdown_table(["claim (smallest reduction over the shifted frequencies)", "paper",
                           f"measured % ({seeds})", "holds (> 0)", "reproduced (>= paper - 10)"], rows)


def _per_frequency_table(res: dict) -> str:
    rows = []
    for label, s in res["scores"].items():
        for name, r in s["predictors"].items():
            runs = ", ".join(fmt(v, ".2f", "inf") for v in r["rmse_deg"])
            flags = "".join("x" if v else "." for v in r.get("outside_per_run", []))
            rows.append([label + (" (ID)" if s["in_distribution"] else ""), _name(name),
                         fmt(r["mean_rmse_deg"], ".2f", "inf"), runs, f"{r['completed']}/{s['n_runs']}",
                         f"{r['outside_envelope']}/{s['n_runs']} {flags}".strip(), fmt(r["peak_deg"], ".1f", "inf")])
    return markdown_table(["test", "predictor", "mean RMSE (deg)", "per run (deg)", "completed",
                           "left envelope (per run: x left)", "peak |theta| (deg)"], rows)


def _memory_table(res: dict) -> str:
    """Per variant: validation rollout RMSE per history, the chosen history, and the test RMSE of
    the memoryless and the chosen predictor at every shifted frequency."""
    shifted = [k for k, v in res["scores"].items() if not v["in_distribution"]]
    rows = []
    for variant, m in (res.get("memory") or {}).items():
        val = ", ".join(f"h={h}: {fmt(v, '.4f', 'n/a')}" for h, v in m["validation_by_history"].items())
        tests = []
        for label in shifted:
            preds = res["scores"][label]["predictors"]
            a, b = preds.get(f"{variant}_h0", {}), preds.get(f"{variant}_mem", {})
            tests.append(f"{fmt(a.get('mean_rmse_deg'), '.2f', 'n/a')} -> {fmt(b.get('mean_rmse_deg'), '.2f', 'n/a')}")
        cert = m.get("mem", {}).get("certified")
        rows.append([_name(variant), val, str(m["chosen_history"]), "n/a" if cert is None else ("yes" if cert else "no")]
                    + tests)
    return markdown_table(["predictor", "validation rollout RMSE per history (normalised)", "chosen h",
                           "certified"] + [f"{label}: RMSE h=0 -> chosen h (deg)" for label in shifted], rows)


def _outside_training(results: dict) -> str:
    """For the test runs on which a rollout left the envelope: how far their measured angle went
    beyond the training runs' range, and the residual lifts of the predictors that left."""
    notes = []
    for key, res in results["seeds"].items():
        lo, hi = res.get("train_range_deg", (None, None))
        if lo is None:
            continue
        for label, sc in res["scores"].items():
            for name, r in sc["predictors"].items():
                for j, out in enumerate(r.get("outside_per_run", [])):
                    if not out:
                        continue
                    mlo, mhi = sc["measured_range_per_run_deg"][j]
                    beyond = max(lo - mlo, mhi - hi, 0.0)
                    lift = res["study"]["hyperparameters"].get(name, {}).get("best_params", {}).get("residual__lift")
                    notes.append(f"{_name(name)} seed {key} {label} run {j}: the measured angle spans "
                                 f"{mlo:.1f} to {mhi:.1f} deg against {lo:.1f} to {hi:.1f} deg in training "
                                 f"({beyond:.1f} deg beyond), residual lift {lift if lift is not None else 'n/a'}")
    return (" " + "; ".join(notes) + ".") if notes else ""


def _drift_verdict(results: dict) -> str:
    """Which RESIDUAL form, memory and start condition (if any) left the envelope, and whether
    the paper's "at least 74 %" then holds (item 3 of issue 27)."""
    left, total = {}, {}
    for res in results["seeds"].values():
        tables = [("from rest", res["scores"])]
        if res.get("mid_motion"):
            tables.append(("mid-motion", res["mid_motion"]["scores"]))
        for start, scores in tables:
            for sc in scores.values():
                where = start + (", in distribution" if sc["in_distribution"] else ", shifted frequency")
                for name, r in sc["predictors"].items():
                    left[(name, where)] = left.get((name, where), 0) + r["outside_envelope"]
                    total[(name, where)] = total.get((name, where), 0) + sc["n_runs"]
    effects = results["config"].get("effects")
    plant = (f"SoftTail with the {' and '.join(effects)} effect{'s' if len(effects) > 1 else ''} only" if effects else
             "SoftTail.hardware() (all hardware effects on)") if results["config"].get("plant") == "hardware" else \
        "the idealised SoftTail()" if results["data"] == "generated" else "the given data"
    drifted = [f"{_name(n)} ({where}): {left[(n, where)]} of {total[(n, where)]} runs" for n, where in left
               if left[(n, where)]]
    shifted_residual = sum(v for (n, where), v in left.items() if n.startswith("residual") and "shifted" in where)
    n_shifted = sum(v for (n, where), v in total.items() if n.startswith("residual") and "shifted" in where)
    if not shifted_residual:
        text = (f"On {plant}, no RESIDUAL variant (increment or direct form, memoryless or with memory, started from "
                f"rest or mid-motion) left the bending envelope in a shifted-frequency run ({n_shifted} rollouts): "
                "the paper's drift at the shifted frequencies is not reproduced here, so none of the plant effects, "
                "RESIDUAL forms, memories or start conditions tested here is its cause.")
        if drifted:
            text += " Rollouts that did leave the envelope: " + "; ".join(drifted) + "." + _outside_training(results)
        return text
    claims = {**results["summary"]["claims"], **{f"mid-motion {k}": v for k, v in
                                                  (results.get("mid_motion_summary") or {}).get("claims", {}).items()}}
    res74 = [f"{_claim_name(k.replace('mid-motion ', ''))}{' (mid-motion)' if k.startswith('mid') else ''}: "
             + " / ".join(fmt(None if v is None else 100 * v, "+.1f", "n/a") for v in c["measured"]) + " %"
             for k, c in claims.items() if c["paper"] == 0.74]
    none = any(v is None for c in claims.values() for v in c["measured"])
    return (f"On {plant}, RESIDUAL left the bending envelope in: " + "; ".join(drifted) + ". HYBRID's reductions "
            "against RESIDUAL (paper: at least 74 %) per data seed: " + "; ".join(res74) + "."
            + (" n/a: a rollout of one of the pair did not stay finite at some shifted frequency, so there is no "
               "mean RMSE to compare (a diverged RESIDUAL: HYBRID better by any margin)." if none else ""))


def _reduction_table(res: dict) -> str:
    rows = []
    for key, c in res["claims"].items():
        for label, v in c["per_frequency"].items():
            rows.append([_claim_name(key), label,
                         fmt(None if v is None else 100 * v, "+.1f", "n/a")])
    return markdown_table(["claim", "test", "reduction of the mean RMSE (%)"], rows)


def _plant_table(plant: dict) -> str:
    rows = [[f"{lv:g}", f"{p:.2f}", f"{tau:.3f}", f"{th:.1f}", f"{f:.2f}", f"{z:.3f}"]
            for lv, p, tau, th, f, z in zip(plant["levels"], plant["steady_pressure_kpa"],
                                           plant["pressure_time_constant_s"], plant["static_angle_deg"],
                                           plant["bending_mode_hz"], plant["bending_zeta"], strict=True)]
    return markdown_table(["PWM level", "steady pressure (kPa)", "pressure tau (s)", "static angle (deg)",
                           "bending mode (Hz)", "zeta"], rows)


def _hyper_table(res: dict) -> str:
    rows = []
    anchors = res.get("anchor_static_rmse_deg", {})
    for name, h in res["study"]["hyperparameters"].items():
        params = ", ".join(f"{k}={v}" for k, v in sorted(h["best_params"].items()) if not k.startswith("clip_"))
        rows.append([LABELS.get(name, name), params or "-", fmt(anchors.get(name), ".2f", "-")])
    return markdown_table(["predictor", "selected (one-step validation RMSE)", "anchor P(u) RMSE on D2 (deg)"], rows)


def _cert_table(res: dict) -> str:
    rows = []
    for name, c in res["study"]["certificates"].items():
        holds = c.get("condition_11_holds")
        rows.append([LABELS.get(name, name), "n/a" if holds is None else ("yes" if holds else "no"),
                     fmt(c.get("contraction_factor"), ".3g", "-"), fmt(c.get("L_R"), ".3g", "-")])
    return markdown_table(["predictor", "condition (11) holds", "contraction factor", "L_R"], rows)


def _verdict(results: dict) -> str:
    c = results["summary"]["claims"]
    eq, res = c["hybrid_vs_equilibrium_prior"], c["hybrid_vs_residual"]
    parts = []
    for label, claim in (("EQUILIBRIUM PRIOR", eq), ("RESIDUAL", res)):
        vals = ", ".join(fmt(None if v is None else 100 * v, "+.1f", "n/a") for v in claim["measured"])
        if claim["reproduced"] == claim["n"]:
            verdict = "reproduces"
        elif claim["holds"] == claim["n"]:
            verdict = "holds in direction but is smaller than the paper's"
        elif claim["holds"] > 0:
            verdict = f"holds on {claim['holds']} of {claim['n']} data seeds only"
        else:
            verdict = "does not reproduce"
        per = "on the given data" if results["data"] == "given" else "per data seed"
        parts.append(f"against {label} (paper: at least {100 * claim['paper']:.0f} %) the smallest reduction over the "
                     f"shifted frequencies is {vals} % {per}: the claim {verdict}")
    left = runs = 0
    for res in results["seeds"].values():
        for sc in res["scores"].values():
            if not sc["in_distribution"]:
                left += sc["predictors"]["residual"]["outside_envelope"]
                runs += sc["n_runs"]
    drift = (f"RESIDUAL left the bending envelope in {left} of {runs} shifted-frequency test runs "
             "(the paper's Fig. 6 g-h shows it drifting past the envelope on the hardware).")
    return "HYBRID's reduction of the mean RMSE: " + "; ".join(parts) + ". " + drift


def _source(source: str) -> str:
    return "from the switching_hz labels" if source == "label" else "estimated from the commands"


def write_report(out, results: dict, ds, predictions: dict, config) -> dict:
    """Write the figures and ``report.md``; returns ``{"files": {...}, "rollout_indices": [...]}``.

    Parameters
    ----------
    out : path-like
        Output folder.
    results : dict
        The study's results (without ``figures``).
    ds : Dataset
        The first data seed's data set (drawn in Fig. 6 g-h).
    predictions : dict of name -> array (n_test, T, 1)
        Its test rollouts.
    config : SoftTailConfig
    """
    out = Path(out)
    first_key = next(iter(results["seeds"]))
    first = results["seeds"][first_key]
    files = {"f": fig_mean_rmse(out, results)}
    files["gh"], chosen = fig_rollouts(out, ds, predictions, first, config.to_degrees)
    lines = ["# Soft-tail study (Sec. IV-A, Fig. 6 f-h)", ""]
    data = ("the simulated two-pump PneuNet tail (`fmu_models.SoftTail`)" if results["data"] == "generated"
            else f"the given data set `{first['data_dir']}`")
    seeds = "" if results["data"] == "given" else f"; data seeds: {', '.join(results['seeds'])}"
    lines += [f"Preset `{config.name}`, {data}{seeds}. The learned state is the "
              f"measured bending angle; the predictors are trained on {first['train_hz']:g} Hz switching and rolled "
              "out in open loop on switching at other frequencies with the PWM levels unchanged. Hyper-parameters are "
              "selected by one-step validation RMSE on a split of the training runs; the test runs are never used "
              "to choose.", ""]
    lines += ["## The paper's claims, per data seed", "", _claims_table(results), "", _verdict(results), ""]
    if results.get("mid_motion_summary"):
        start = next(iter(results["seeds"].values()))["mid_motion"]["start_s"]
        lines += [f"### Runs started mid-motion ({start:g} s into every test run, from the measured angle and, "
                  "with memory, the measured past)", "", _claims_table(results, "mid_motion_summary"), ""]
    lines += ["## Does RESIDUAL drift past the envelope?", "", _drift_verdict(results), ""]
    lines += ["## Fig. 6 f: mean RMSE per switching frequency", "", f"![Fig. 6 f]({files['f']})", ""]
    lines += ["## Fig. 6 g-h: open-loop rollouts (first data seed)", "",
              "Shaded: the active pump; dashed: the bending envelope (largest static angle of D2). Predictions beyond "
              "1.6 times the envelope are drawn at that limit.", "", f"![Fig. 6 g-h]({files['gh']})", ""]
    if results.get("plant"):
        p = results["plant"]
        lines += ["## The plant at the protocol's levels (closed forms)", "", _plant_table(p), "",
                  f"Bending envelope {p['bending_envelope_deg']:.1f} deg (closed form, duty 1 on one pump); sample "
                  f"period {p['dt']} s.", ""]
    for key, res in results["seeds"].items():
        d = res["dataset"]
        counts = (f"D2 {d['equilibria']['used']}/{d['equilibria']['total']} holds, training "
                  f"{d['train']['used']}/{d['train']['total']} runs (fit/validation {d['fit_validation_split']}), "
                  f"test {d['test']['used']}/{d['test']['total']} runs; bending envelope {res['envelope_deg']:.1f} deg "
                  "(the largest measured static angle of D2)")
        if res.get("noise_floor_deg") is not None:
            counts += (f"; measurement error {res['noise_floor_deg']:.2f} deg RMS over a test run (white noise, "
                       "tracking error and drift: the RMSE floor of a perfect predictor)")
        sources = [f"training {res['train_hz']:g} Hz ({_source(res['train_hz_source'])})"]
        sources += [f"{label} ({_source(g['source'])})" for label, g in res["groups"].items()]
        heading = "## The given data set" if key == "given" else f"## Data seed {key}"
        lines += [heading, "", counts + ".", "", "Switching frequencies: " + ", ".join(sources) + ".", ""]
        for name, reason in res["study"].get("failed", {}).items():
            lines += [f"**{LABELS.get(name, name)} could not be fitted** ({reason}); its rows below are infinite.", ""]
        if res.get("quasi_static_error_deg"):
            q = res["quasi_static_error_deg"]
            lines += ["Quasi-static error (RMSE of the measured angle against the static angle of the current "
                      "command; a property of the data): " + ", ".join(f"{k} {v:.2f} deg" for k, v in q.items()) + ".",
                      ""]
        if res.get("memory"):
            lines += ["Memory (history chosen by open-loop rollout validation on the training runs; HYBRID among "
                      "certified candidates, RESIDUAL by the score alone):", "", _memory_table(res), ""]
        lines += [_per_frequency_table(res), ""]
        if res.get("mid_motion"):
            lines += [f"Started mid-motion ({res['mid_motion']['start_s']:g} s into every test run):", "",
                      _per_frequency_table({"scores": res["mid_motion"]["scores"]}), ""]
        lines += [_reduction_table(res), "", _hyper_table(res), "",
                  "Certificates (Prop. 1, condition (11)):", "", _cert_table(res), ""]
    text = "\n".join(lines)
    write_text(out / "report.md", text, what="report")
    return {"files": files, "rollout_indices": sorted(set(chosen.values()))}
