"""The latent anchored predictor against N4SID, the MLP direct model and HYBRID on the arm's OOD set.

    OMP_NUM_THREADS=1 python examples/arm_regimes/latent_vs_baselines.py dynamic 0 --out results/ [--size paper]

Protocol (the test set never enters a choice):

* data: the regime's data set of size ``--size`` (quick: 6 training, 4 OOD trajectories of 200
  samples, 452 equilibria; paper: 30, 20 and 4520), generated with ``generate_dataset(seed=SEED)``
  into ``OUT/REGIME/seedSEED`` (``OUT/paper/REGIME/seedSEED``) unless it is there already;
* the latent predictor (``latent_hybrid``, linear anchor; ``latent_neural_hybrid``, the neural
  anchor) is chosen over the grid :data:`GRID` by open-loop rollout RMSE
  (:func:`~anchortools.analysis.selection.select_hyperparameters`, ``criterion="rollout"``) on a
  held-out third of the training trajectories (quick: 4 fit / 2 validation, paper: 20 / 10;
  split seed 0), the best of
  both presets by validation score refitted on all training trajectories, certified
  (:func:`~anchortools.analysis.certified.certify`) and scored once on the OOD set;
* the baselines are fitted on all training trajectories with fixed settings: N4SID (full order,
  one block row), the MLP direct model (its defaults: 512-512, 200 epochs) and HYBRID with the
  paper's fixed setting (:data:`anchortools.studies.continuum.PAPER_FIXED`).

Prints one line per model (backbone and tip RMSE, cm) and writes ``OUT/[paper_]REGIME_seedSEED.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

from anchortools import make_predictor
from anchortools.analysis.certified import certify
from anchortools.analysis.selection import select_hyperparameters
from anchortools.core.files import write_json
from anchortools.models.baselines import MLPDynamics, N4SID
from anchortools.studies.continuum import PAPER_FIXED

from arm_data import arm_arguments, arm_data_set, test_scores

#: The latent predictor's candidates (fixed before any score was seen).
GRID = {"order": [4, 8, 16, 32], "block_rows": [4, 8], "output_rank": [8, 32]}
PRESETS = ("latent_hybrid", "latent_neural_hybrid")


def run(regime: str, seed: int, out: Path, size: str = "quick") -> dict:
    """Fit, select and score every model on one data set; returns the results."""
    ds = arm_data_set(regime, seed, out, size)
    train, test, eq = ds.train, ds.test, ds.equilibria
    fit, val = train.split([2 / 3, 1 / 3], seed=0)
    memory = str(out / ".mlp")
    results = {"regime": regime, "seed": seed, "size": size, "split": [fit.n_traj, val.n_traj], "models": {}}

    t0 = time.perf_counter()
    selections = {}
    for preset in PRESETS:
        extra = {"anchor__memory": memory} if "neural" in preset else {}
        selections[preset] = select_hyperparameters(preset, GRID, equilibria=eq, train=fit, validation=val,
                                                    extra=extra, criterion="rollout")
    preset = min(selections, key=lambda p: selections[p].best_score)
    chosen = selections[preset]
    extra = {"anchor__memory": memory} if "neural" in preset else {}
    latent = make_predictor(preset, **chosen.best_params, **extra).fit(train, eq)
    results["selection"] = {p: r.to_dict() for p, r in selections.items()}
    results["models"]["latent"] = {"preset": preset, "params": chosen.best_params,
                                   "validation_rollout_rmse": chosen.best_score, "certificate": certify(latent),
                                   "shrink_factor": latent.shrink_factor_, "seconds": time.perf_counter() - t0,
                                   **test_scores(latent, test)}
    for name, model in (("n4sid", N4SID()), ("mlp", MLPDynamics()),
                        ("hybrid", make_predictor("hybrid", **PAPER_FIXED["hybrid"]))):
        t0 = time.perf_counter()
        model.fit(train, eq) if name == "hybrid" else model.fit(train)
        results["models"][name] = {"seconds": time.perf_counter() - t0, **test_scores(model, test)}
    return results


def main() -> None:
    args = arm_arguments(__doc__.splitlines()[0], "latent_vs_baselines")
    res = run(args.regime, args.seed, args.out, args.size)
    for name, row in res["models"].items():
        extra = ""
        if name == "latent":
            extra = (f"  [{row['preset']} {row['params']}, validation {row['validation_rollout_rmse']:.3f}, "
                     f"certified {row['certificate']['holds']}, shrink {row['shrink_factor']:.3f}]")
        print(f"{args.size} {args.regime} seed {args.seed} {name:7s} backbone {row['backbone_rmse_cm']:6.2f} cm  "
              f"tip {row['tip_rmse_cm']:6.2f} cm{extra}", flush=True)
    prefix = "" if args.size == "quick" else f"{args.size}_"
    write_json(args.out / f"{prefix}{args.regime}_seed{args.seed}.json", res)


if __name__ == "__main__":
    main()
