"""Figures and report text of the two-axis regime map and of the comparison with the authors' code
(consumes results only; see :mod:`.continuum_map` and :func:`.continuum_diagnostics.authors_code`)."""

from __future__ import annotations

import numpy as np

from anchortools.io.reports import fmt, markdown_table, new_figure, save_figure
from anchortools.studies.continuum_map import CLEAR_MARGIN, summarise_band_map
from anchortools.studies.styles import LABELS

__all__ = ["FAMILIES", "RULE_FROM_COARSE_MAP", "authors_section", "band_map_figures", "band_map_section"]

#: Figure per predictor family: (file stem, title, models).
FAMILIES = (
    ("band_map_anchors", "anchors alone", ("equilibrium_prior", "neural_prior")),
    ("band_map_residual", "residual alone", ("residual",)),
    ("band_map_hybrids", "anchor + residual", ("hybrid", "neural_hybrid")),
    ("band_map_baselines", "baselines", ("persistence", "n4sid", "mlp")),
)
_NAMES = {**LABELS, "persistence": "PERSISTENCE", "n4sid": "N4SID", "mlp": "MLP", "dmdc": "DMDc", "edmdc": "EDMDc",
          "sindyc": "SINDYc"}
_WIN_COLORS = {"equilibrium_prior": "tab:blue", "neural_prior": "tab:purple", "residual": "tab:orange",
               "hybrid": "tab:green", "neural_hybrid": "tab:olive", "persistence": "0.6", "n4sid": "tab:red",
               "mlp": "tab:brown"}


def _grid(band_map: dict, model: str) -> np.ndarray:
    trains, tests = list(band_map["cells"]), list(band_map["test_bands"])
    out = np.full((len(trains), len(tests)), np.nan)
    for i, ctr in enumerate(trains):
        for j, cte in enumerate(tests):
            v = (band_map["cells"][ctr][cte].get(model) or {}).get("backbone_rmse_cm")
            out[i, j] = np.nan if v is None else v
    return out


def _axes_labels(ax, band_map: dict, y_labels: bool = True) -> None:
    """Ticks: band centres with the quasi-static error of each set; training centres upward."""
    trains, tests = list(band_map["cells"]), list(band_map["test_bands"])
    ax.set_xticks(range(len(tests)), [f"{c} f1\nqs {band_map['test_bands'][c]['quasi_static_error']['backbone_cm']:.1f} cm"
                                      for c in tests], fontsize=7)
    ax.set_xlabel("test-band centre (x f1)\nand quasi-static error of the test set", fontsize=8)
    if y_labels:
        ax.set_yticks(range(len(trains)), [f"{c} f1\nqs {band_map['train_bands'][c]['quasi_static_error']['backbone_cm']:.1f} cm"
                                           for c in trains], fontsize=7)
        ax.set_ylabel("training-band centre (x f1)\nand quasi-static error of the training set", fontsize=8)
    else:
        ax.set_yticks(range(len(trains)), [""] * len(trains))


def band_map_figures(out, band_map: dict) -> dict:
    """One heat map per predictor family (backbone RMSE, cm, a common logarithmic colour scale,
    the value in each cell) and the "who wins" map (among the paper's three predictors, and
    among every model), into ``out``.

    Parameters
    ----------
    out : Path
        Folder of the run.
    band_map : dict
        :func:`~anchortools.studies.continuum_map.run_band_map` output.

    Returns
    -------
    dict
        Figure key -> file name.
    """
    from matplotlib.colors import LogNorm

    models = [m for _, _, ms in FAMILIES for m in ms if m in band_map["models"]]
    grids = {m: _grid(band_map, m) for m in models}
    finite = np.concatenate([g[np.isfinite(g)] for g in grids.values()])
    norm = LogNorm(vmin=max(float(finite.min()), 0.1), vmax=float(finite.max())) if finite.size else None
    files = {}
    for stem, title, family in FAMILIES:
        shown = [m for m in family if m in grids]
        if not shown:
            continue
        fig, axes = new_figure(1, len(shown), figsize=(4.0 * len(shown) + 2.2, 4.4), squeeze=False, layout="constrained")
        for k, (ax, m) in enumerate(zip(axes[0], shown)):
            g = grids[m]
            im = ax.imshow(np.where(np.isfinite(g), g, np.nan), norm=norm, cmap="viridis", aspect="auto", origin="lower")
            for (i, j), v in np.ndenumerate(g):
                ax.text(j, i, "failed" if not np.isfinite(v) else f"{v:.1f}", ha="center", va="center", fontsize=7,
                        color="white" if np.isfinite(v) and norm is not None and norm(v) < 0.6 else "black")
            _axes_labels(ax, band_map, y_labels=k == 0)
            ax.set_title(f"{_NAMES.get(m, m)}: OOD backbone RMSE (cm)", fontsize=9)
        fig.colorbar(im, ax=list(axes[0]), label="backbone RMSE (cm, log scale; same scale in every figure)", shrink=0.85)
        fig.suptitle(f"two-axis regime map, {title} (dynamic arm, f1 = {band_map['f1_hz']:.2f} Hz)", fontsize=10)
        files[stem] = save_figure(fig, out, stem)

    cells = summarise_band_map(band_map)["cells"]
    trains, tests = [float(c) for c in band_map["cells"]], [float(c) for c in band_map["test_bands"]]
    fig, axes = new_figure(1, 2, figsize=(12.0, 5.8), squeeze=False, layout="constrained")
    for k, (ax, key, title) in enumerate( ((axes[0][0], "winner_paper3", "best of EQUILIBRIUM PRIOR / RESIDUAL / HYBRID"),
                           (axes[0][1], "winner", "best of every predictor and baseline"))):
        seen = {}
        for c in cells:
            i, j = trains.index(c["train"]), tests.index(c["test"])
            w = c[key]
            ax.add_patch(_rect(j, i, _WIN_COLORS.get(w, "k")))
            text = _NAMES.get(w, w).replace(" ", "\n", 1)
            if key == "winner":
                text += f"\n{c['winner_rmse_cm']:.1f} cm"
            elif c["hybrid_beats_both"]:
                text += f"\nbeats both by {100 * c['hybrid_margin']:.0f} %"
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="white" if w not in ("persistence",) else "black")
            seen[w] = _WIN_COLORS.get(w, "k")
        ax.set_xlim(-0.5, len(tests) - 0.5)
        ax.set_ylim(-0.5, len(trains) - 0.5)
        _axes_labels(ax, band_map, y_labels=k == 0)
        ax.set_title(title, fontsize=9)
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color=c, label=_NAMES.get(w, w)) for w, c in seen.items()], fontsize=7,
                  loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=min(4, len(seen)))
    fig.suptitle("who wins (lowest OOD backbone RMSE) per training band x test band", fontsize=10)
    files["band_map_winner"] = save_figure(fig, out, "band_map_winner")
    return files


def _rect(j, i, color):
    from matplotlib.patches import Rectangle

    return Rectangle((j - 0.5, i - 0.5), 1, 1, color=color, alpha=0.85)


#: The rule read from the paper preset's coarse map (seed 0); the per-cell figures above it are the
#: evidence of whichever map ran.
RULE_FROM_COARSE_MAP = (
    "The rule read from the paper preset's coarse map (seed 0), stated on r and on the test data's own "
    "quasi-static error qs_test: (1) **qs_test below about 1.5 cm** (commands well below the first mode): use an "
    "anchor alone (NEURAL PRIOR 0.9 cm, EQUILIBRIUM PRIOR 1.7 cm), a residual adds nothing unless trained on "
    "equally slow data; (2) **r below about 0.3** (training far milder than the test): the residual learned from "
    "near-static data hurts (RESIDUAL 14-17 cm, HYBRID 8-12 cm against the anchor's 4-9 cm): use the anchor alone; "
    "(3) **r about 0.5** (training reaching about half the test's distance from statics, e.g. training at 0.6 f1, "
    "tests at 0.9-1.2 f1): anchoring pays, HYBRID beats both EQUILIBRIUM PRIOR and RESIDUAL by 18-25 %: the "
    "paper's regime (the `resonant` regime's r is 0.60-0.70); (4) **r about 1 or above** with dynamic test data: the "
    "residual alone is as good, HYBRID and RESIDUAL are within 4 % and far below the anchor. In every cell with "
    "dynamic test data and r of 0.5 or more the unanchored MLP baseline is the best model (1.2-3.4 cm), and with "
    "r below 0.3 N4SID is (3.3-7.6 cm)."
)


def _user_rule(band_map: dict) -> str:
    """The map's finding as a rule on r, the ratio of the training set's to the test set's
    quasi-static error (computable from a user's own data and equilibria)."""
    cells = [c for c in summarise_band_map(band_map)["cells"] if c["ratio"] is not None]
    if not cells:
        return ""

    def span(sel):
        r = sorted(c["ratio"] for c in sel)
        return f"{len(sel)} of {len(cells)} cells (r = {', '.join(f'{v:.2f}' for v in r)})" if r else f"0 of {len(cells)} cells"

    clear = [c for c in cells if c["hybrid_beats_both"] and c["hybrid_margin"] >= CLEAR_MARGIN]
    tie = [c for c in cells if c["hybrid_beats_both"] and c["hybrid_margin"] < CLEAR_MARGIN]
    anchor = [c for c in cells if c["winner_paper3"] == "equilibrium_prior"]
    residual = [c for c in cells if c["winner_paper3"] == "residual"]
    lines = [
        "r = (quasi-static error of the training data) / (quasi-static error of the test data), both the backbone "
        "RMSE between the data and the static equilibria at each sample's input (from D2 or the plant's statics). "
        "Among the paper's three predictors, per cell:\n",
        f"* HYBRID beats both EQUILIBRIUM PRIOR and RESIDUAL by at least {100 * CLEAR_MARGIN:.0f} % in {span(clear)}, "
        f"and by less (a tie with RESIDUAL) in {span(tie)};",
        f"* EQUILIBRIUM PRIOR is the best of the three in {span(anchor)};",
        f"* RESIDUAL is the best of the three in {span(residual)}.",
    ]
    by_base = {}
    for c in cells:
        by_base.setdefault(c["winner"], []).append(c)
    lines.append("\nBest model of all: " + "; ".join(f"{_NAMES.get(w, w)} in {span(sel)}" for w, sel in by_base.items()) + ".")
    return "\n".join(lines)


def band_map_section(band_map: dict, files: dict) -> str:
    """The report section of the two-axis regime map.

    Parameters
    ----------
    band_map : dict
        :func:`~anchortools.studies.continuum_map.run_band_map` output.
    files : dict
        :func:`band_map_figures` output.

    Returns
    -------
    str
        Markdown.
    """
    spec = band_map["spec"]
    summary = summarise_band_map(band_map)["cells"]
    trains, tests = list(band_map["cells"]), list(band_map["test_bands"])
    rows = []
    for ctr in trains:
        for cte in tests:
            cell = band_map["cells"][ctr][cte]
            s = next(c for c in summary if f"{c['train']:g}" == ctr and f"{c['test']:g}" == cte)
            rows.append([ctr, cte, fmt(s["qs_train_cm"], ".2f"), fmt(s["qs_test_cm"], ".2f"), fmt(s["ratio"], ".2f")]
                        + [fmt((cell.get(m) or {}).get("backbone_rmse_cm"), ".2f") for m in band_map["models"]]
                        + [_NAMES.get(s["winner"], s["winner"]),
                           f"yes, by {100 * s['hybrid_margin']:.1f} %" if s["hybrid_beats_both"] else "no"])
    bands = [[f"{c} f1", "training", f"{1e3 * b['band']['amplitude'][0]:.1f}-{1e3 * b['band']['amplitude'][1]:.1f}",
              f"{b['band']['frequency'][0]:.2f}-{b['band']['frequency'][1]:.2f}", fmt(b["quasi_static_error"]["backbone_cm"], ".2f")]
             for c, b in band_map["train_bands"].items()]
    bands += [[f"{c} f1", "test", f"{1e3 * b['band']['amplitude'][0]:.1f}-{1e3 * b['band']['amplitude'][1]:.1f}",
               f"{b['band']['frequency'][0]:.2f}-{b['band']['frequency'][1]:.2f}", fmt(b["quasi_static_error"]["backbone_cm"], ".2f")]
              for c, b in band_map["test_bands"].items()]
    figs = "\n\n".join(f"![{k}]({v})" for k, v in files.items())
    return "\n\n".join([
        "## Two-axis regime map: training band x test band",
        f"The {spec['arm']} arm's plant (f1 = {band_map['f1_hz']:.2f} Hz), one data seed ({spec['seed']}): a training set "
        f"of {spec['n_train']} trajectories per training-band centre and a test set of {spec['n_test']} per test-band centre "
        f"(frequency band centre x (1 -/+ {spec['relative_width']:g}); amplitude scaled with the band as in the presets, "
        "see `anchortools.studies.continuum_map`), one D2 shared by all. Every model uses the paper's fixed setting "
        "(beta 0.5, lambda_P 1e-3, lambda_R 1, clip_r 2, saturation 8), so no hyper-parameter is chosen on any test set. "
        f"Compute: {band_map['seconds']:.0f} s for {len(trains)} x {len(tests)} cells (data generation and quasi-static "
        "errors included).",
        markdown_table(["centre", "set", "amplitude mm", "frequency Hz", "quasi-static error cm"], bands),
        figs,
        "### Where anchoring and the residual pay off (a rule to apply to your own data)\n\n" + _user_rule(band_map)
        + "\n\n" + RULE_FROM_COARSE_MAP,
        markdown_table(["train c", "test c", "qs train cm", "qs test cm", "ratio r"]
                       + [_NAMES.get(m, m) + " cm" for m in band_map["models"]] + ["best", "HYBRID beats both"], rows),
    ])


def authors_section(regime: dict) -> str:
    """The report's comparison with the authors' code: the two remaining differences per data seed.

    Parameters
    ----------
    regime : dict
        One regime's results (per seed ``diagnostics.authors_code``).

    Returns
    -------
    str
        Markdown (empty when no seed has the diagnostic).
    """
    rows, clip_rows = [], []
    for seed, res in regime["seeds"].items():
        a = res["diagnostics"].get("authors_code")
        if not a:
            continue
        for name, cases in a["intercepts"].items():
            label = "RESIDUAL (direct form)" if name == "residual_direct" else LABELS.get(name, name)
            rows.append([seed, label, fmt(cases["with"]["backbone_rmse_cm"], ".4f"), fmt(cases["without"]["backbone_rmse_cm"], ".4f")])
        sc = a["scoring_clip"]
        clip_rows.append([seed, fmt(sc["ours"]["backbone_rmse_cm"], ".2f"), fmt(sc["authors"]["backbone_rmse_cm"], ".2f"),
                          fmt(sc["unclipped"]["backbone_rmse_cm"], ".2f"), fmt(sc["unclipped"]["completion_rate"], ".0%")])
    if not rows:
        return ""
    return ("### The two remaining differences from the authors' code\n\n"
            "With the paper's fixed setting (the direct RESIDUAL without the residual clip, as the authors' rollout), "
            "fitted on all training trajectories. (1) This toolkit fits an unpenalised "
            "intercept in every ridge regression; the authors' code has none (`ContinuumConfig(intercepts=False)`, "
            "`reproduce continuum --no-intercepts`, fits without). Backbone RMSE, cm:\n\n"
            + markdown_table(["seed", "model", "with intercepts (default)", "without (authors)"], rows)
            + "\n\n(2) The authors' `rollout_direct` feeds the unclipped state forward but stores and scores the prediction "
            "clipped at +/-8 normalised units. Reproduced here as a diagnostic only (the clip hides how far a drifting "
            "rollout went); RESIDUAL in the direct form as theirs (intercepts off, no residual clip), all training "
            "trajectories (with their 21-trajectory fit split on the dynamic arm's seed 0: 15.96 -> 13.59 cm, the "
            "issue's figures), backbone RMSE cm:\n\n"
            + markdown_table(["seed", "ours (clipped state fed forward)", "authors' scoring (clip on the stored prediction)",
                              "no clip at all", "no clip: completed"], clip_rows))
