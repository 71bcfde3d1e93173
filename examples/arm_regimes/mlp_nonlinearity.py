"""What puts the MLP direct model ahead on the arm's OOD set: the same network with and without its nonlinearity.

    OMP_NUM_THREADS=1 python examples/arm_regimes/mlp_nonlinearity.py resonant 0 --out results/ [--size paper]

An ablation of one cause (issue 22): the MLP direct model ``x_{k+1} = F(x_k, u_k)`` (the study's
baseline: 512-512 ReLU, Adam, early stopping) is fitted again with ``activation="identity"``,
which leaves the training (the optimiser, its early stopping, the weight penalty, the data)
unchanged and makes the network an affine map of the state and input; DMDc is the least-squares
affine map of the same pairs. If the affine network is as good as the ReLU one, the lead comes
from how the network is trained; if it falls back to DMDc's error, it comes from the
nonlinearity in the state. Data as ``latent_vs_baselines.py`` (``OUT/[SIZE/]REGIME/seedSEED``,
generated when missing); every model is fitted on all training trajectories with fixed settings
and scored once on the OOD set.

Prints one line per model (backbone and tip RMSE, cm) and writes ``OUT/[SIZE_]mlp_REGIME_seedSEED.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

from anchortools.core.files import write_json
from anchortools.models.baselines import DMDc, MLPDynamics

from arm_data import arm_arguments, arm_data_set, test_scores

#: The models of the ablation (fixed settings: the study's baselines).
MODELS = {
    "mlp (relu)": lambda: MLPDynamics(),
    "mlp (identity)": lambda: MLPDynamics(activation="identity"),
    "dmdc": lambda: DMDc(),
}


def run(regime: str, seed: int, out: Path, size: str = "quick") -> dict:
    """Fit and score every model of :data:`MODELS` on one data set; returns the results."""
    ds = arm_data_set(regime, seed, out, size)
    results = {"regime": regime, "seed": seed, "size": size, "models": {}}
    for name, make in MODELS.items():
        t0 = time.perf_counter()
        model = make().fit(ds.train)
        scores = test_scores(model, ds.test, ("backbone_rmse_cm", "tip_rmse_cm", "state_rmse", "completion_rate"))
        results["models"][name] = {"seconds": time.perf_counter() - t0, "n_iter": getattr(model, "n_iter_", None),
                                   **scores}
    return results


def main() -> None:
    args = arm_arguments(__doc__.splitlines()[0], "mlp_nonlinearity")
    res = run(args.regime, args.seed, args.out, args.size)
    for name, row in res["models"].items():
        print(f"{args.size} {args.regime} seed {args.seed} {name:15s} backbone {row['backbone_rmse_cm']:6.2f} cm  "
              f"tip {row['tip_rmse_cm']:6.2f} cm  ({row['seconds']:.0f} s)", flush=True)
    prefix = "" if args.size == "quick" else f"{args.size}_"
    write_json(args.out / f"{prefix}mlp_{args.regime}_seed{args.seed}.json", res)


if __name__ == "__main__":
    main()
