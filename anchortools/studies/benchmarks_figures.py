"""Figures of the Sec. IV-B benchmarks (PNG files in the output folder): pendulum-cart rollouts,
Van der Pol phase portraits (Fig. 6 i/j) and catastrophic rate vs m (Fig. 6 k)."""

from __future__ import annotations

import numpy as np

from anchortools.io.reports import new_figure, save_figure
from anchortools.studies.benchmarks_config import METHODS, PAPER_VDP_MAX_KC_RATE

__all__ = ["hardest_trials", "figure_pendulum", "figure_phase_portrait", "figure_catastrophic_vs_m"]


def hardest_trials(truth, preds: dict, keys, n: int = 3) -> np.ndarray:
    """Indices of the ``n`` test trials with the largest error of any of ``keys`` (a failed
    rollout counts as infinite error), hardest first -- the trials worth plotting.

    Parameters
    ----------
    truth : array (n, T + 1, n_x)
        True test states.
    preds : dict of str to array (n, T + 1, n_x)
        Predicted states per method key (NaN after a failure).
    keys : iterable of str
        Method keys of ``preds`` to consider.
    n : int, default=3
        Number of trials returned.

    Returns
    -------
    int array (n,)
        Trial indices, hardest first.
    """
    worst = np.zeros(truth.shape[0])
    for k in keys:
        with np.errstate(invalid="ignore"):
            r = np.sqrt(np.mean((preds[k] - truth) ** 2, axis=(1, 2)))
        worst = np.maximum(worst, np.where(np.isfinite(r), r, np.inf))
    return np.argsort(-worst, kind="stable")[:n]


def figure_pendulum(example: dict, bound: float, out_dir) -> str:
    """phi(t) of the three hardest test trajectories: truth, HYBRID and both K_c modes.

    Parameters
    ----------
    example : dict
        ``t`` (T + 1,) sample times (s), ``u`` (n, T + 1) forces (N), ``truth`` (n, T + 1, 2)
        and ``preds`` (method key -> (n, T + 1, 2)) states [phi (rad), phidot (rad/s)].
    bound : float
        The forcing case's force bound |F| (N), for the title and the file name.
    out_dir : str or Path
        Output directory.

    Returns
    -------
    str
        The PNG file name.
    """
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
    trials, unselected).

    Parameters
    ----------
    example : dict
        ``truth`` (n, T + 1, 2) and ``preds`` (method key -> (n, T + 1, 2)) states, ``mu``
        (the system's mu) and ``m`` (training pairs).
    title : str
        First title line.
    name : str
        File name without ``.png``.
    out_dir : str or Path
        Output directory.
    n_show : int, default=4
        Number of test trials drawn.

    Returns
    -------
    str
        The PNG file name.
    """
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
    """Fig. 6 (k): catastrophic-rollout rate vs m, ID and OOD.

    Parameters
    ----------
    vdp : dict
        The Van der Pol results: ``vdp["tests"][{"id", "ood"}]`` with ``m``, ``n_trials_per_m``
        and per method ``catastrophic_rate`` (one value per m).
    out_dir : str or Path
        Output directory.

    Returns
    -------
    str
        The PNG file name.
    """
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
