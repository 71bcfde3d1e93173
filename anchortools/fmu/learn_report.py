"""The report of ``anchortools learn`` (:func:`anchortools.fmu.learn.learn_fmu`): ``OUT/report.md``
with a Table-I-style table and two figures, every file written atomically.

* ``figures/error_over_time.png`` -- the normalised state error of the open-loop OOD test
  rollouts over time, ``e_k^(i) = sqrt(mean_j ((x_kj - x_hat_kj) / (sigma_j + eps))^2)``
  (dimensionless, sigma_j the training standard deviation of output j): median and 25-75 %
  band across the test trajectories, one line per predictor, on a log axis.
* ``figures/rollout_outputs.png`` -- one test trajectory: truth and every predictor's rollout,
  one panel per output (in the FMU's units), and the inputs below. At most
  :data:`MAX_OUTPUT_PANELS` outputs are drawn: those that move most on that trajectory in
  units of their training standard deviation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN
from anchortools.core.metrics import median_band
from anchortools.io.reports import markdown_table, new_figure, save_figure

__all__ = ["MAX_OUTPUT_PANELS", "report_markdown", "state_error_over_time", "table_markdown",
           "uncertified_note", "write_figures"]

#: Most output panels of the rollout figure.
MAX_OUTPUT_PANELS = 8


def state_error_over_time(x_true, x_pred, std, eps: float = 1e-8) -> np.ndarray:
    """Normalised state error of each trajectory at each sample.

    Parameters
    ----------
    x_true, x_pred : array (n_traj, T, n_x)
        Truth and prediction, physical units (NaN after a failure).
    std : array (n_x,)
        Training standard deviation of each state, physical units.
    eps : float, default=1e-8

    Returns
    -------
    array (n_traj, T)
        ``sqrt(mean_j ((x - x_hat) / (std + eps))^2)``, dimensionless; NaN after a failure.
    """
    d = (np.asarray(x_true, dtype=float) - np.asarray(x_pred, dtype=float)) / (np.asarray(std, dtype=float) + eps)
    return np.sqrt(np.mean(d**2, axis=-1))


def _positive(a) -> np.ndarray:
    """``a`` with its non-positive entries NaN (a log axis shows no zeros)."""
    return np.where(a > 0, a, np.nan)


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def write_figures(fig_dir, test, predictions: dict, std, eps: float, *, output_names, output_units=(),
                  input_names=(), input_units=(), traj: int = 0) -> dict:
    """Draw the two figures of the module docstring into ``fig_dir``.

    Parameters
    ----------
    fig_dir : path
        Created if missing.
    test : Trajectories
        The OOD test trajectories (``x`` (n_traj, T, n_x), ``u`` (n_traj, T, n_u), ``dt`` s).
    predictions : dict
        Predictor name -> rollouts, array (n_traj, T, n_x), physical units.
    std : array (n_x,)
        Training standard deviation of the states (normalises the error).
    eps : float
    output_names, output_units, input_names, input_units : sequence of str
    traj : int, default=0
        The test trajectory of the rollout figure.

    Returns
    -------
    dict
        ``error_over_time`` and ``rollout_outputs``: file paths relative to ``fig_dir``'s parent,
        ``outputs_drawn``: the names of the drawn outputs.
    """
    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    t = np.arange(test.x.shape[1]) * float(test.dt)
    files = {}

    fig, ax = new_figure(figsize=(6.4, 3.6))
    for name, pred in predictions.items():
        e = state_error_over_time(test.x, pred, std, eps)
        med, q25, q75 = median_band(e)
        (line,) = ax.plot(t[1:], _positive(med[1:]), lw=1.6, label=name)
        ax.fill_between(t[1:], _positive(q25[1:]), _positive(q75[1:]), color=line.get_color(), alpha=0.2, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("time since rollout start [s]")
    ax.set_ylabel("normalised state error [-]")
    ax.set_title(f"OOD test rollouts: median and 25-75 % band over {test.x.shape[0]} trajectories", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    files["error_over_time"] = f"{fig_dir.name}/" + save_figure(fig, fig_dir, "error_over_time")

    x = test.x[traj]
    n_x = x.shape[1]
    units = tuple(output_units) or ("",) * n_x
    spread = np.nanstd(x, axis=0) / (np.asarray(std, dtype=float) + eps)
    drawn = sorted(np.argsort(-spread, kind="stable")[:MAX_OUTPUT_PANELS].tolist())
    n_rows = len(drawn) + 1
    fig, axes = new_figure(n_rows, 1, figsize=(6.4, 1.7 * n_rows), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, j in zip(axes, drawn):
        ax.plot(t, x[:, j], color="k", lw=2.2, label="FMU (truth)")
        for name, pred in predictions.items():
            ax.plot(t, pred[traj, :, j], lw=1.2, ls="--", label=name)
        ax.set_ylabel(_label(output_names[j], units[j]), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[0].set_title(f"OOD test trajectory {traj}: open-loop rollouts"
                      + (f" ({len(drawn)} of {n_x} outputs, those moving most)" if len(drawn) < n_x else ""), fontsize=9)
    u = test.u[traj]
    iu = tuple(input_units) or ("",) * u.shape[1]
    for k in range(u.shape[1]):
        axes[-1].plot(t, u[:, k], lw=1.2, label=_label(input_names[k] if k < len(input_names) else f"u{k}", iu[k]))
    axes[-1].set_ylabel("input", fontsize=8)
    axes[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[-1].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since rollout start [s]")
    files["rollout_outputs"] = f"{fig_dir.name}/" + save_figure(fig, fig_dir, "rollout_outputs")
    files["outputs_drawn"] = [output_names[j] for j in drawn]
    return files


def _names(names, most: int = 12) -> str:
    names = list(names)
    if len(names) <= most:
        return ", ".join(names)
    return f"{len(names)} outputs ({', '.join(names[:3])}, ..., {', '.join(names[-3:])})"


def _num(v, spec: str = ".4g") -> str:
    return format(v, spec) if v is not None and np.isfinite(v) else "failed"


def table_markdown(summary: dict) -> str:
    """Table I of ``results.json`` as Markdown: one row per predictor.

    Parameters
    ----------
    summary : dict
        The contents of ``results.json``.

    Returns
    -------
    str
    """
    validation = {c["name"]: c for c in summary["best"]["candidates"]}
    rows = []
    for name, r in summary["table1"].items():
        c = validation.get(name, {})
        rows.append([name, _num(r.get("state_rmse")), _num(r.get("state_rmse_raw")),
                     _num(r.get("completion_rate"), ".0%"), "yes" if c.get("certified") else "no",
                     _num(c.get("validation_rollout_rmse"))])
    return markdown_table(["predictor", "state RMSE (normalised)", "state RMSE (raw)", "completed",
                           "certified", "validation rollout RMSE"], rows)


def fresh_inputs_markdown(best: dict) -> str:
    """The export (and the best uncertified candidate) on fresh inputs beside the trivial predictors.

    Parameters
    ----------
    best : dict
        ``results.json``'s ``best``.

    Returns
    -------
    str
    """
    labels = {"export": f"export ({best['name']})",
              "memoryless": f"without memory, h = 0 ({best.get('memoryless_name', best['name'])})",
              "best_uncertified": f"best uncertified ({(best.get('uncertified_better') or {}).get('name')})",
              "N4SID": "N4SID (baseline)", "MLP": "MLP direct model (baseline)",
              "MLP (h = 2)": "MLP direct model, h = 2 (baseline)"}
    rows = []
    for who, f in best["fresh_inputs"].items():
        label = labels.get(who, f"{who} (baseline)")
        if "refused" in f:
            rows.append([label, f"refused: {f['refused']}", "", "", "", ""])
            continue
        rows.append([label, _num(f["one_step"]), _num(f["persistence_one_step"]), _num(f["rollout"]),
                     _num(f["zero"]), _num(f["hold"])])
    H = best["fresh_inputs"]["export"]["horizon"]
    return markdown_table(["model", "one-step RMSE", "persistence (repeat y_k)", f"{H}-step rollout RMSE",
                           "predicting zero", "holding y_0"], rows)


def uncertified_note(better: dict, out_dir=None) -> str:
    """One sentence on the uncertified candidate that beat the exported one on validation rollouts.

    Parameters
    ----------
    better : dict
        ``results.json``'s ``best.uncertified_better`` (``name``, ``ratio``, ``file``).
    out_dir : path, optional
        Prefixes the file name (the CLI's note); default: the name relative to the report.

    Returns
    -------
    str
    """
    ratio = better["ratio"]
    lower = f"a {ratio:.3g}x lower" if np.isfinite(ratio) else "a lower (zero)"
    file = better["file"] if out_dir is None else str(Path(out_dir) / better["file"])
    return f"{better['name']} (not certified) has {lower} validation rollout RMSE; its file is {file}"


def _export_lines(best: dict) -> list[str]:
    c = best["casadi"]
    flag = "" if best["certified"] else " **(not certified: no candidate's certificate holds)**"
    memory = (f"`z_k = [y_k; ...; y_{{k-{c['history']}}}; u_{{k-1}}; ...; u_{{k-{c['history']}}}]` ({c['n_z']} entries), "
              f"`y_k = z_k[:{c['n_y']}]`" if c["history"] else f"`z = y` ({c['n_y']} entries)")
    n_cand = len(best["candidates"])
    return ["## The exported model", "",
            (f"**{best['name']}**{flag}, chosen among {n_cand} candidates (the Table I predictors and the certified "
             f"family with memory) by {best['rule']}. Validation rollout RMSE {_num(best['validation_rollout_rmse'])} "
             f"(normalised); certificate: {best['certificate'].get('kind') or 'none'}."), "",
            (f"Saved to `{best['file']}` and exported to `{c['path']}` as `F(z, u) -> z_next` with {memory}; "
             f"`encode` of the saved model builds `z_0` from a measured history (at rest with zero input by default). "
             f"Iterating the loaded Function matches the rollout to {c['max_abs_diff']:.2g}."), "",
            "On fresh inputs (the OOD test set, which chose nothing), RMSE in output units:", "",
            fresh_inputs_markdown(best), ""]


def report_markdown(summary: dict) -> str:
    """The text of ``report.md``.

    Parameters
    ----------
    summary : dict
        The contents of ``results.json`` (``figures`` included).

    Returns
    -------
    str
    """
    f, d = summary["fmu"], summary["data"]["counts"]
    c2 = d[FILE_D2]
    interface = {"cs": "Co-Simulation", "me": f"Model Exchange, RK4 with {f.get('me_substeps')} steps per FMU step"}
    figs = summary.get("figures", {})
    lines = [f"# anchortools learn: {f['model_name']}", "",
             (f"FMU `{Path(f['path']).name}` (FMI {f['fmi_version']} {interface[f.get('interface', 'cs')]}, "
              f"SHA-256 `{f['sha256'][:16]}...`), inputs "
              + ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(f["input_names"], f["u_min"], f["u_max"]))
              + f", state (outputs) {_names(f['output_names'])}, dt = {f['dt']:g} s."), "",
             (f"D2: {c2['n_used']}/{c2['n_total']} constant-input runs settled "
              f"(median settling time {_num(c2['t_settle_s']['median'], '.3g')} s)"
              + (f", {c2['n_excluded']} excluded ({', '.join(f'{v} {k}' for k, v in c2['reasons'].items())})"
                 if c2["n_excluded"] else "")
              + f". D1: {d[FILE_TRAIN]['n_used']}/{d[FILE_TRAIN]['n_total']} training and "
              f"{d[FILE_TEST]['n_used']}/{d[FILE_TEST]['n_total']} OOD test trajectories of "
              f"{summary['preset']['n_steps']} samples."), "",
             "## Table I (OOD test, open-loop rollouts from the first state)", "", table_markdown(summary), "",
             *_export_lines(summary["best"])]
    better = summary["best"].get("uncertified_better")
    if better:
        lines += [f"Note: {uncertified_note(better)}.", ""]
    for w in summary.get("warnings", []):
        lines += [f"**Warning:** {w}.", ""]
    if figs:
        drawn = figs.get("outputs_drawn", [])
        lines += ["## Error over time", "",
                  ("Normalised state error sqrt(mean_j ((x_j - x_hat_j) / sigma_j)^2) of the OOD test rollouts "
                   "(sigma_j: training standard deviation of output j); median and 25-75 % band."), "",
                  f"![state error over time]({figs['error_over_time']})", "",
                  "## Per-output rollouts", "",
                  (f"OOD test trajectory 0: the FMU (truth) and each predictor's open-loop rollout; outputs "
                   f"{', '.join(drawn)}; inputs in the bottom panel."), "",
                  f"![per-output rollouts]({figs['rollout_outputs']})", ""]
    return "\n".join(lines)
