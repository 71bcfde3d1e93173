# %% [markdown]
# # Closed-loop tip tracking on the real Cosserat-rod arm, natively and as an FMU
#
# Generate D2/D1 with the rod arm, fit EQUILIBRIUM PRIOR, HYBRID (affine: condensed QP) and
# NEURAL HYBRID (SQP real-time iteration), and close the loop on the true arm: at every 30 ms
# sample `MPController` plans 20 samples of tendon commands for the tip, the first is applied to
# `ContinuumArm.step`, and the offset-free estimator corrects the model from the measurement.
# Beside them, the feed-forward of the exact static inverse (the commands that generate the
# reference). The same HYBRID loop then drives the arm FMU through FMPy and must give the same
# states. A Rerun recording shows target, tip and plan.
#
# Measured (README, "Model predictive control"): the arm survives every loop and the FMU loop
# equals the native one, but the learned models do not yet track the arm well -- their free
# response from a measured state drifts over the horizon, which an output-disturbance estimate
# does not remove; the static-inverse feed-forward is far better. The example prints the table
# and checks only what holds: no plant failure, no solver failure, FMU = native.
#
#     python examples/arm_mpc/example.py [--out DIR]

# %%
import argparse
import tempfile
from pathlib import Path

import numpy as np
import rerun as rr

import anchortools as at
from export import (ControllerConfig, DisturbanceEstimator, MPCResult, MPCStatus, MPController, TrackingWeights,
                    circle_reference, point_reference, run_closed_loop)
from fmu_models import ContinuumArm
from fmu_models.packaging import build_fmu
from fmu_models.packaging.cosim import FMUSimulator

HORIZON = 20
DU_MAX = 0.003  # m per 30 ms sample: a rate bound a tendon drive can follow


class InputSchedule:
    """Feed-forward of known inputs, one row per sample (here: the exact static inverse of a
    reference generated from them)."""

    def __init__(self, u_seq):
        self.u_seq, self.k = np.asarray(u_seq, dtype=float), 0

    def solve(self, x, reference):
        u = self.u_seq[min(self.k, len(self.u_seq) - 1)]
        self.k += 1
        status = MPCStatus(True, False, "feed-forward", 0, 0.0, 0.0, "feed_forward")
        return MPCResult(u=u, plan=u[None], outputs=np.asarray(reference)[:1], disturbance=None, status=status)


def fit_models(data_dir: Path, quick: bool) -> dict:
    ds = at.load_dataset(data_dir)
    off = {"clip_x": None, "clip_u": None}  # clips off: the HYBRID and PRIOR models are affine (condensed QP)
    mlp = {"anchor__hidden_layer_sizes": (32, 64) if quick else (128, 256, 256), "anchor__max_iter": 50 if quick else 200}
    return {
        "equilibrium_prior": at.make_predictor("equilibrium_prior", **off).fit(ds.train, ds.equilibria),
        "hybrid": at.make_predictor("hybrid", residual__alpha=1.0, **off).fit(ds.train, ds.equilibria),
        "neural_hybrid": at.make_predictor("neural_hybrid", residual__alpha=1.0, **off, **mlp).fit(ds.train, ds.equilibria),
    }


def controller(model, arm, tip):
    # the tip coordinates weigh alike (1 cm scale): the training spread of z is tiny, and weighting
    # by it makes the controller chase millimetres of z with common-mode tendon pull
    config = ControllerConfig(horizon=HORIZON, du_max=DU_MAX, weights=TrackingWeights(y_scale=0.01),
                              estimator=DisturbanceEstimator(model="output"))
    return MPController(model, tip, arm.u_min, arm.u_max, config)


def record(path: Path, name: str, result, dt: float) -> None:
    """Target, tip and the tip plan of every sample on a ``time`` timeline (Rerun ``.rrd``)."""
    rec = rr.RecordingStream("anchortools_arm_mpc", recording_id=name)
    for k in range(len(result.u)):
        rec.set_time("time", duration=(k + 1) * dt)
        rec.log("arm/target", rr.Points3D(result.y_ref[k], colors=[(214, 39, 40)], radii=0.004))
        rec.log("arm/tip", rr.Points3D(result.y[k + 1], colors=[(31, 119, 180)], radii=0.004))
        rec.log("arm/plan", rr.LineStrips3D([result.plans[k]], colors=[(44, 160, 44)]))
        for i, u in enumerate(result.u[k]):
            rec.log(f"input/u{i + 1}", rr.Scalars(u))
    rec.save(path)


def main(quick: bool = False, out: Path | None = None) -> dict:
    work = Path(tempfile.mkdtemp(prefix="arm_mpc_")) if out is None else Path(out)
    work.mkdir(parents=True, exist_ok=True)
    at.generate_dataset(work / "data", preset="quick", workers=2, progress=False)
    models = fit_models(work / "data", quick)
    arm = ContinuumArm()
    tip = arm.state_layout().field_index("p", 5)
    n_point, n_circle = (40, 60) if quick else (150, 200)
    point = point_reference(arm, [0.012, -0.004, 0.0], tip, n_point + HORIZON)
    circle, u_circle = circle_reference(arm, 0.010, 6.0, tip, n_circle + HORIZON)
    references = {"point": (point, n_point, np.tile([0.012, -0.004, 0.0], (n_point + 1, 1))),
                  "circle": (circle, n_circle, u_circle)}

    rows = {}
    for target, (ref, n, u_ff) in references.items():
        runs = {name: controller(model, arm, tip) for name, model in models.items()}
        runs["feed_forward"] = InputSchedule(u_ff[1:])
        for name, ctrl in runs.items():
            res = run_closed_loop(ContinuumArm(), ctrl, ref, tip, n, HORIZON)
            rows[(target, name)] = {
                "tip_rmse_cm": 100 * res.tracking_rmse(), "final_error_cm": 100 * res.final_error(),
                "median_ms": 1e3 * np.median(res.solve_time_s), "p99_ms": 1e3 * np.quantile(res.solve_time_s, 0.99),
                "unsolved": int((~res.solved).sum()), "samples": n,
            }
            if name == "hybrid":
                record(work / f"loop_{target}_{name}.rrd", f"{target}_{name}", res, arm.dt)

    # the same HYBRID loop through the arm FMU (FMPy) gives the same states
    fmu = build_fmu("continuum_arm", work / "fmu", fmi_version=2)
    n_fmu = 15 if quick else 40
    native = run_closed_loop(ContinuumArm(), controller(models["hybrid"], arm, tip), point, tip, n_fmu, HORIZON)
    with FMUSimulator(fmu) as sim:
        via_fmu = run_closed_loop(sim, controller(models["hybrid"], arm, tip), point, tip, n_fmu, HORIZON)
    fmu_diff = float(np.abs(via_fmu.x - native.x).max())

    print(f"{'target':<8}{'controller':<19}{'tip RMSE cm':>12}{'final cm':>10}{'median ms':>11}{'p99 ms':>9}{'unsolved':>10}")
    for (target, name), r in rows.items():
        print(f"{target:<8}{name:<19}{r['tip_rmse_cm']:>12.3f}{r['final_error_cm']:>10.3f}{r['median_ms']:>11.2f}"
              f"{r['p99_ms']:>9.2f}{r['unsolved']:>10d}")
    print(f"plant failures: 0 (a failure raises PlantStepError); native vs FMU closed loop, {n_fmu} samples: "
          f"max |x_fmu - x_native| = {fmu_diff:.2e}; recordings in {work}")
    assert fmu_diff < 1e-9
    assert all(r["unsolved"] == 0 for r in rows.values())
    return {"rows": rows, "fmu_diff": fmu_diff}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="closed-loop MPC of the Cosserat-rod arm")
    parser.add_argument("--out", type=Path, default=None, help="folder for data, FMU and recordings")
    parser.add_argument("--quick", action="store_true", help="shorter runs and a smaller network")
    args = parser.parse_args()
    main(quick=args.quick, out=args.out)
