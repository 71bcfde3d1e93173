"""Tables of the Sec. IV-B benchmarks: rows of cell strings (for
:func:`anchortools.io.reports.markdown_table`) built from the results dict; rates are printed in
percent, RMSEs in raw state units."""

from __future__ import annotations

import numpy as np

from anchortools.io.reports import fmt
from anchortools.studies.benchmarks_config import METHODS, PAPER_TABLE2

__all__ = ["TABLE2_HEADERS", "EXTRA_HEADERS", "table2_rows", "extra_baselines_rows", "noise_free_row", "vdp_rows",
           "vdp_rmse_rows", "vdp_noise_free_rows", "vdp_koopman_log_rows"]


def _pct(x) -> str:
    return fmt(None if x is None else 100 * x, ".0f") + ("" if x is None or not np.isfinite(x) else " %")


TABLE2_HEADERS = ["metric", "HYBRID (vs K_c pd)", "K_c paper_described", "HYBRID (vs K_c f)", "K_c faithful",
                  "paper: HYBRID / K_c"]


def table2_rows(horizons: dict, with_paper: bool, hybrid: str = "hybrid") -> list:
    """Rows of Table II (a HYBRID variant vs K_c paper_described and vs K_c faithful), ours beside
    the paper's.

    Parameters
    ----------
    horizons : dict
        Horizon key (e.g. ``"4s"``) -> results of one forcing case and horizon: ``n_test``,
        ``pairs`` (HYBRID variant -> baseline -> paired scores) and ``solo`` (method -> solo
        scores).
    with_paper : bool
        Add the paper's figures (for the |F| <= 1 case, which the paper reports).
    hybrid : str, default="hybrid"
        The HYBRID variant (a key of :data:`HYBRIDS`).

    Returns
    -------
    list of list of str
        Rows matching :data:`TABLE2_HEADERS`.
    """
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


EXTRA_HEADERS = ["horizon", "method", "completion", "catastrophic (own horizon)", "RMSE median (completed)",
                 "HYBRID win rate vs it", "[17] mean Eucl. error (completed)"]


def extra_baselines_rows(horizons: dict) -> list:
    """Rows of the "every method" table: solo scores, HYBRID's win rate and [17]'s error.

    Parameters
    ----------
    horizons : dict
        Horizon key (e.g. ``"4s"``) -> results of one forcing case and horizon: ``n_test``,
        ``pairs`` (HYBRID variant -> baseline -> paired scores) and ``solo`` (method -> solo
        scores).

    Returns
    -------
    list of list of str
        Rows matching :data:`EXTRA_HEADERS`.
    """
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
    """The "Every method" table row of the noise-free HYBRID diagnostic.

    Parameters
    ----------
    case : dict
        One forcing case's results (with ``noise_free_hybrid``).
    hkey : str
        Horizon key, e.g. ``"4s"``.

    Returns
    -------
    list of str
        A row matching :data:`EXTRA_HEADERS`.
    """
    d = case["noise_free_hybrid"]["tests"][hkey]
    r = np.array(d["rmse"], dtype=float)
    med = float(np.median(r[np.isfinite(r)])) if np.isfinite(r).any() else float("nan")
    return [hkey, "HYBRID fitted on noise-free training data (diagnostic)", _pct(d["completion_rate"]), "-", fmt(med),
            "-", "-"]


def vdp_rows(block: dict) -> list:
    """Catastrophic rate (and count) per m of every method, with its maximum over m.

    Parameters
    ----------
    block : dict
        One Van der Pol test set's results: per method of :data:`METHODS`, values per m.

    Returns
    -------
    list of list of str
    """
    rows = []
    for k in METHODS:
        e = block["methods"][k]
        cells = [f"{100 * r:.2f} % ({c})" for r, c in zip(e["catastrophic_rate"], e["n_catastrophic"])]
        rows.append([METHODS[k], *cells, fmt(max(e["catastrophic_rate"]) * 100, ".2f") + " %"])
    return rows


def vdp_rmse_rows(block: dict) -> list:
    """Median shared-prefix RMSE per m of every method.

    Parameters
    ----------
    block : dict
        One Van der Pol test set's results: per method of :data:`METHODS`, values per m.

    Returns
    -------
    list of list of str
    """
    return [[METHODS[k]] + [fmt(x) for x in block["methods"][k]["median_shared_prefix_rmse"]] for k in METHODS]


def pooled_median(values) -> float:
    r = np.array([x for x in values if x is not None], dtype=float)
    r = r[np.isfinite(r)]
    return float(np.median(r)) if r.size else float("nan")


def vdp_noise_free_rows(vdp: dict) -> list:
    """Per test set: pooled median RMSE at the largest m of HYBRID (noisy / noise-free data),
    the template alone and K_c paper_described.

    Parameters
    ----------
    vdp : dict
        The Van der Pol results (``systems``, ``tests``).

    Returns
    -------
    list of list of str
        One row per test set (ID, OOD).
    """
    rows = []
    for name in ("id", "ood"):
        solo = [s["cells"][-1]["tests"][name]["solo"] for s in vdp["systems"]]
        clean = [x for s in vdp["systems"] for x in s["noise_free_hybrid"]["tests"][name]["rmse"]]
        med = {k: pooled_median([x for d in solo for x in d[k]["rmse"]])
               for k in ("hybrid", "physics_prior", "kc_paper_described")}
        rows.append([name.upper(), fmt(med["hybrid"], ".3g"), fmt(pooled_median(clean), ".3g"),
                     fmt(med["physics_prior"], ".3g"), fmt(med["kc_paper_described"], ".3g")])
    return rows


def vdp_koopman_log_rows(vdp: dict) -> list:
    """Per m: mean (min-max) gamma of both modes and max spectral radius of K_c over systems.

    Parameters
    ----------
    vdp : dict
        The Van der Pol results (``systems``, ``tests``).

    Returns
    -------
    list of list of str
        One row per m.
    """
    rows = []
    m_values = vdp["tests"]["id"]["m"]
    for j, m in enumerate(m_values):
        row = [str(m)]
        for mode in ("paper_described", "faithful"):
            g = np.array([s["cells"][j]["koopman"][mode]["gamma"] for s in vdp["systems"]])
            rho = np.array([s["cells"][j]["koopman"][mode]["spectral_radius_Kc"] for s in vdp["systems"]], dtype=float)
            row += [f"{g.mean():.3f} ({g.min():.2f}-{g.max():.2f})", f"{np.nanmax(rho):.4f}"]
        lifts = [s["cells"][j]["hybrid"]["best_params"]["residual__lift"] for s in vdp["systems"]]
        lams = [s["cells"][j]["hybrid"]["best_params"]["residual__alpha"] for s in vdp["systems"]]
        # the saturated and unsaturated variants share the grid and usually the choice
        row.append(", ".join(f"{a}/{b:g}" for a, b in zip(lifts, lams)))
        rows.append(row)
    return rows
