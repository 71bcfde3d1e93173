# %% [markdown]
# # Closed-loop tip tracking on the real Cosserat-rod arm, natively and as an FMU
#
# Generate D2/D1 with the rod arm (quick preset), fit EQUILIBRIUM PRIOR, HYBRID (affine:
# condensed QP) and NEURAL HYBRID (SQP real-time iteration), save them, and run what
# `anchortools control --model FILE... --target point circle --out DIR` runs
# (:func:`export.arm_control.run_arm_control`): per predictor the offset-free MPC alone (parallel
# model, output disturbance, steady-state target, Lyapunov terminal cost) and with the static
# inverse of the reference as its input reference, beside the feed-forward of the static inverse
# alone. Then the HYBRID loops drive the arm FMU through FMPy and must equal the native ones.
# Writes results.json, results.md and loop.rrd (target, tip, plan) in the output folder.
#
#     python examples/arm_mpc/example.py [--quick] [--out DIR]

# %%
import argparse
import tempfile
from pathlib import Path

import anchortools as at
from export.arm_control import format_table, run_arm_control
from fmu_models.packaging import build_fmu


def fit_models(data_dir: Path, quick: bool, out: Path) -> dict:
    ds = at.load_dataset(data_dir)
    off = {"clip_x": None, "clip_u": None}  # clips off: the HYBRID and PRIOR models are affine (condensed QP)
    mlp = {"anchor__hidden_layer_sizes": (32, 64) if quick else (128, 256, 256), "anchor__max_iter": 50 if quick else 200}
    models = {
        "equilibrium_prior": at.make_predictor("equilibrium_prior", **off).fit(ds.train, ds.equilibria),
        "hybrid": at.make_predictor("hybrid", residual__alpha=1.0, **off).fit(ds.train, ds.equilibria),
        "neural_hybrid": at.make_predictor("neural_hybrid", residual__alpha=1.0, **off, **mlp).fit(ds.train, ds.equilibria),
    }
    for name, model in models.items():  # the files `anchortools control --model` reads
        at.save_predictor(model, out / f"{name}.npz")
    return models


def main(quick: bool = False, out: Path | None = None) -> dict:
    work = Path(tempfile.mkdtemp(prefix="arm_mpc_")) if out is None else Path(out)
    work.mkdir(parents=True, exist_ok=True)
    at.generate_dataset(work / "data", preset="quick", workers=2, progress=False)
    models = fit_models(work / "data", quick, work)
    n = 60 if quick else 200
    result = run_arm_control(models, ["point", "circle"], work / "native", n_steps=n)
    print(format_table(result["rows"]), end="")
    fmu = build_fmu("continuum_arm", work / "fmu", fmi_version=2)
    via_fmu = run_arm_control({"hybrid": models["hybrid"]}, ["point"], work / "fmu_loop", n_steps=15 if quick else 40,
                              fmu=fmu, record=False)
    fmu_diff = max(via_fmu["fmu_vs_native"].values())
    print(f"native vs FMU closed loops (HYBRID, point): max |x_fmu - x_native| = {fmu_diff:.2e}; results in {work}")
    assert fmu_diff < 1e-9
    rows = result["rows"] + via_fmu["rows"]
    assert all(r["plant_failures"] == 0 and r["unsolved"] == 0 for r in rows)
    return {"rows": result["rows"], "fmu_diff": fmu_diff}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="closed-loop MPC of the Cosserat-rod arm")
    parser.add_argument("--out", type=Path, default=None, help="folder for data, models, FMU and results")
    parser.add_argument("--quick", action="store_true", help="60 samples per loop and a smaller network")
    args = parser.parse_args()
    main(quick=args.quick, out=args.out)
