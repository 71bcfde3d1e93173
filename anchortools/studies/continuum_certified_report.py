"""The report section of the certified anchored predictor (issue 16; consumes its results only)."""

from __future__ import annotations

from anchortools.io.reports import fmt, markdown_table
from anchortools.models.baselines.names import baseline_label
from anchortools.studies.styles import LABELS

__all__ = ["certified_section"]

LABEL = "CERTIFIED ANCHORED"


def _name(key: str) -> str:
    return LABELS.get(key, baseline_label(key))  # baselines with memory: "DMDc (h = 2)"


def _configuration(chosen: dict) -> str:
    p = chosen["params"]
    if chosen["preset"].startswith("latent"):
        anchor = "neural anchor" if "neural" in chosen["preset"] else "linear anchor"
        rows = [f"{k.replace('_', ' ')} {p[k]}" for k in ("block_rows", "output_rank") if p.get(k)]
        return ", ".join([anchor, f"latent state of order {p['order']}", *rows])
    steps = (f"multi-step {p['multistep_iterations']} x {p['multistep_horizon']}" if p.get("multistep_iterations")
             else "one-step")
    extra = [f"{k}={v}" for k, v in sorted(p.items()) if k in ("equilibrium_weight", "residual__rank",
                                                                "enforce_stability")]
    anchor = "neural anchor" if chosen["preset"].startswith("neural") else "linear anchor"
    memory = f"history {p['history']}" if p.get("history") else "memoryless"
    return ", ".join([anchor, memory, steps, f"lambda_R {p['residual__alpha']:g}", *extra])


def _per_seed_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        c = res.get("certified")
        if c is None:
            continue
        if c.get("chosen") is None:
            rows.append([seed, "no candidate certified", "-", "-", "-", "-", "-", "-", "-"])
            continue
        t, cert, b = c["test"], c["certificate"], c.get("beats", {})
        m_c = f"{fmt(cert['M_c'], '.3g')} ({'exact' if cert.get('M_c_exact', True) else 'bound'})"
        verdict = "**yes**" if b.get("all") else "no: " + ", ".join(_name(n) for n in b.get("not_beaten", []))
        rows.append([seed, _configuration(c["chosen"]), fmt(c["chosen"]["validation_rollout_rmse"]),
                     fmt(t.get("backbone_rmse_cm"), ".2f"), fmt(t.get("tip_rmse_cm"), ".2f"),
                     f"{100 * t.get('completion_rate', 0):.0f} %",
                     f"{fmt(cert['lyapunov_contraction_factor'], '.4f')} (holds)", m_c, verdict])
    return markdown_table(["seed", "chosen (rollout validation)", "validation RMSE", "backbone cm", "tip cm",
                           "completed", "Lyapunov factor q", "M_c", "beats every other model?"], rows)


def _beside_table(regime: dict) -> str:
    seeds = [s for s, res in regime["seeds"].items() if (res.get("certified") or {}).get("test")]
    if not seeds:
        return ""
    first = regime["seeds"][seeds[0]]
    names = list(first["table1"]) + [k for k, v in first["baselines"].items() if v.get("status") == "ok"]

    def cell(scores):
        return f"{fmt(scores.get('backbone_rmse_cm'), '.2f')} / {fmt(scores.get('tip_rmse_cm'), '.2f')}"

    rows = []
    for name in names:
        rows.append([_name(name)] + [cell(regime["seeds"][s]["table1"].get(name) or regime["seeds"][s]["baselines"]
                                          .get(name) or {}) for s in seeds])
    rows.append([f"**{LABEL}**"] + [f"**{cell(regime['seeds'][s]['certified']['test'])}**" for s in seeds])
    return markdown_table(["model (backbone / tip cm)"] + [f"seed {s}" for s in seeds], rows)


def _ablation_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        c = res.get("certified") or {}
        if not c.get("ablation"):
            continue
        base = c["chosen"]["validation_rollout_rmse"]
        rows.append([seed, "chosen", fmt(base), "-", "yes", fmt(c["test"].get("backbone_rmse_cm"), ".2f")])
        for name, a in c["ablation"].items():
            v = a["validation_rollout_rmse"]
            delta = fmt(None if v is None else v - base, "+.3f", "failed")
            rows.append([seed, name, fmt(v, missing="failed"), delta, "yes" if a["certified"] else "no",
                         fmt((a.get("test") or {}).get("backbone_rmse_cm"), ".2f", "-")])
    return markdown_table(["seed", "configuration", "validation RMSE", "change", "Lyapunov holds",
                           "test backbone cm (information only)"], rows)


def _memory_table(regime: dict) -> str:
    rows = []
    for seed, res in regime["seeds"].items():
        memory = (res.get("certified") or {}).get("memory") or {}
        if len(memory) < 2:
            continue
        for h, m in memory.items():
            if m.get("chosen") is None:
                rows.append([seed, h, "no candidate certified", "-", "-", "-"])
                continue
            t = m["test"]
            rows.append([seed, h, _configuration(m["chosen"]), fmt(m["validation_rollout_rmse"]),
                         fmt(t.get("backbone_rmse_cm"), ".2f"), fmt(t.get("tip_rmse_cm"), ".2f")])
    if not rows:
        return ""
    return ("The gain of memory on the same data: per history length h (and for the latent-state candidates), the "
            "best certified candidate with that memory (validation decides; the test figures are the same model's):\n\n"
            + markdown_table(["seed", "h", "best certified with this h", "validation RMSE", "test backbone cm",
                              "test tip cm"], rows))


def _nonlinearity_note(regime: dict) -> str:
    """Per data seed where the MLP direct model is not beaten and its identity-activation
    ablation (``mlpaffine``) ran: whether the MLP's lead is its nonlinearity in the state (the
    affine network, trained the same way, scores worse than the certified predictor) or not."""
    lines = []
    for seed, res in regime["seeds"].items():
        c = res.get("certified") or {}
        affine = res["baselines"].get("mlpaffine") or {}
        if "mlp" not in (c.get("beats") or {}).get("not_beaten", []) or affine.get("status") != "ok":
            continue
        mine, mlp = c["test"]["backbone_rmse_cm"], res["baselines"]["mlp"]["backbone_rmse_cm"]
        worse = affine.get("backbone_rmse_cm")  # None when its rollouts failed: worse than any figure
        cause = ("its lead is its nonlinearity in the state" if worse is None or worse > mine else
                 "its lead does not come from its nonlinearity alone")
        lines.append(f"* seed {seed}: MLP {mlp:.2f} cm backbone against the certified {mine:.2f} cm; the same network "
                     f"with an identity activation, trained the same way, {fmt(worse, '.2f', 'failed')} cm: {cause}.")
    if not lines:
        return ""
    return "Where the MLP direct model leads, the ablation of its nonlinearity (`mlpaffine`):\n\n" + "\n".join(lines)


def certified_section(regime: dict) -> str:
    """The report section of the certified predictor for one regime.

    Parameters
    ----------
    regime : dict
        The regime's results (``seeds`` with each data set's ``certified`` stage, ``summary``).

    Returns
    -------
    str
        Markdown; empty when the stage did not run.
    """
    if not any("certified" in res for res in regime["seeds"].values()):
        return ""
    summary = regime["summary"].get("certified", {})
    head = (f"### A certified anchored predictor with memory (issues 16, 22)\n\nCandidates (linear or neural anchor, with or without "
            "memory of past samples, one-step or multi-step training, two ridge weights; no state or residual saturation, so the map is affine in the "
            "state; and, where the grid has them, latent-state anchored predictors: the anchor plus a linear latent "
            "system identified on the anchored residuals, certified on the joint state) are fitted on the fit split and scored by open-loop rollout RMSE on the validation split. Only a "
            "candidate whose Lyapunov-norm contraction holds can be chosen (`anchortools.analysis.lyapunov`: ||A||_P < 1 and a "
            "bound M_c on the input-driven offset; exact for a linear anchor, an interval-enclosure bound for a neural "
            "one), and the test set scores only the chosen one. The candidate grid was set from a research run on "
            "these same data seeds' training data (validation only), so fresh seeds are the confirmation still owed."
            " A neural anchor's M_c comes from interval arithmetic through the MLP: finite, so every rollout is "
            "bounded, but loose; the contraction factor is the informative figure."
            f"\n\nIt beats every Table I model and every baseline on backbone and tip RMSE on "
            f"{summary.get('beats_all', 0)} of {summary.get('n', 0)} data seed(s).")
    parts = [head, _per_seed_table(regime), "Beside every other model of the same data sets:", _beside_table(regime),
             _nonlinearity_note(regime),
             "Ablation: one option changed at a time from the chosen configuration (validation decides; the test "
             "figure is shown for information and chose nothing). Options 1-3 and multi-step training are issue 16's "
             "items 1-4; richer lifts (item 5) make the map non-affine, outside this certificate.",
             _ablation_table(regime), _memory_table(regime)]
    return "\n\n".join(p for p in parts if p)
