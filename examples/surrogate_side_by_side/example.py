# %% [markdown]
# # The continuum arm's FMU and its HYBRID surrogate FMU side by side in one SSP system
#
# Generate the stiff arm's data (D2 equilibria and D1 trajectories), fit HYBRID, save it, export
# it as a Co-Simulation FMU with the arm FMU's interface and its rest state as the start output
# (`export.to_fmu(..., like=arm_fmu, y_start="like")`), put both FMUs in one SSP system driven
# by the same tendon commands (a fresh draw of the training distribution) and run it on
# libcosim and in an fmucontainer. The run is stored as the project's trajectory HDF5 and as a
# Rerun recording (the rod and its surrogate, tip and shape errors). Checks: the surrogate
# inside the system is `predictor.rollout` (goal 1e-12), the arm FMU inside it is the native
# arm, the two engines agree exactly. The same from the command line:
#
#     anchortools generate --preset quick --out data
#     python -c "import anchortools as at; d = at.load_dataset('data'); \
#         at.save_predictor(at.make_predictor('hybrid', residual__alpha=1.0).fit(d.train, d.equilibria), 'arm_hybrid.npz')"
#     anchortools fmu build continuum_arm --fmi 2 --out fmus
#     anchortools fmu export arm_hybrid.npz --fmi 2 --like fmus/continuum_arm_fmi2_cs.fmu --y-start like \
#         --name arm_hybrid --out fmus
#     anchortools cosim arm.ssp --ssp-from side-by-side fmus/continuum_arm_fmi2_cs.fmu fmus/arm_hybrid_fmi2_cs.fmu \
#         --waveform 0.008,0.4,0,1 --waveform 0.006,0.3,0.25,2 --waveform 0.005,0.5,0.5,3 \
#         --stop-time 6 --out arm_run.h5 --record arm_recording
#
#     python examples/surrogate_side_by_side/example.py [--quick] [--out DIR]

# %%
import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

import anchortools as at
from anchortools.cli.cosim import record_system
from anchortools.data.dataset_files import read_trajectories_file
from anchortools.data.generation import PRESETS
from anchortools.data.inputs import TRAIN
from export.fmu_export import to_fmu
from fmu_models.catalog import make_plant
from fmu_models.packaging import build_fmu
from fmu_models.packaging.ssp import run_ssp, side_by_side_ssp, write_system_result

#: The quick mode's data: 60 equilibria, 8 training trajectories of 100 samples (3 s) -- the
#: small set of tests/anchortools/test_reproduce_continuum.py; the full mode uses the "quick"
#: generation preset (452 equilibria, 6 + 4 trajectories of 200 samples).
SMALL = dataclasses.replace(PRESETS["quick"], name="small", n_equilibria=60, n_train=8, n_test=3, n_steps=100,
                            equilibria_per_task=30)
TIP = [f"point5.p[{i}]" for i in (1, 2, 3)]  # the surrogate's tip: the last point of its predicted state


def main(quick: bool = False, out: Path | None = None) -> dict:
    """Run the example in ``out`` (kept), or in a temporary folder (removed at the end)."""
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        return run(Path(out), quick)
    with tempfile.TemporaryDirectory(prefix="arm_side_by_side_") as tmp:
        return run(Path(tmp), quick)


def run(work: Path, quick: bool) -> dict:
    # %% data and the HYBRID predictor (the stiff arm of anchortools.studies.regimes.ARMS)
    at.generate_dataset(work / "data", preset=SMALL if quick else "quick", workers=1 if quick else 2, seed=0,
                        progress=False)
    ds = at.load_dataset(work / "data")
    hybrid = at.make_predictor("hybrid", residual__alpha=1.0).fit(ds.train, ds.equilibria)
    at.save_predictor(hybrid, work / "arm_hybrid.npz")

    # %% the two FMUs and the SSP system
    arm = make_plant("continuum_arm")
    plant_fmu = build_fmu("continuum_arm", work / "fmus", fmi_version=2)
    surrogate_fmu = to_fmu(hybrid, work / "fmus", fmi_version=2, name="arm_hybrid", like=plant_fmu, y_start="like")
    n = 100 if quick else 200
    ssp = side_by_side_ssp(work / "arm_side_by_side.ssp", plant_fmu, surrogate_fmu, stop_time=n * arm.dt)
    U, _ = TRAIN.sample_inputs(np.random.default_rng(123), n + 1, arm.dt)  # starts at 0 (ramp): the arm at rest
    runs = {e: run_ssp(ssp, inputs={f"u{j + 1}": U[:, j] for j in range(3)}, engine=e) for e in ("libcosim", "container")}
    res = runs["libcosim"]
    h5 = write_system_result(res, work / "arm_side_by_side.h5", source=str(ssp))
    recording = record_system(res, work / "recording")

    # %% checks: the engines agree, the arm FMU is the native arm, the surrogate is the rollout
    engines_equal = bool(np.array_equal(runs["libcosim"].values, runs["container"].values))
    names = [m[len("surrogate."):] for m in res.names if m.startswith("surrogate.")]
    y_fmu = np.column_stack([res[f"surrogate.{m}"] for m in names])
    x_arm = np.column_stack([res[f"plant.{m}"] for m in names])
    native = arm.simulate(U)
    y0 = arm.equilibrium(U[0]).x
    y_roll = hybrid.rollout(y0[None], U[None, :n])[0, 1:]
    agreement = float(np.abs(y_fmu - y_roll).max())
    plant_vs_native = float(np.abs(x_arm - native.x[1:]).max())
    x_file, _, dt_file, _ = read_trajectories_file(h5)
    # %% and how well the surrogate predicts the arm: tip error over the run
    tip_err = 100 * np.linalg.norm(np.column_stack([res[f"plant.tip.p[{i}]"] for i in (1, 2, 3)])
                                   - np.column_stack([res[f"surrogate.{m}"] for m in TIP]), axis=1)
    tip_span = 100 * float(np.linalg.norm(np.ptp(arm.state_layout().tip_position(native.x), axis=0)))
    summary = {"samples": n, "agreement": agreement, "agreement_relative": agreement / float(np.abs(y_roll).max()),
               "plant_fmu_vs_native": plant_vs_native, "engines_equal": engines_equal,
               "tip_rmse_cm": float(np.sqrt(np.mean(tip_err ** 2))), "tip_max_cm": float(tip_err.max()),
               "tip_path_extent_cm": tip_span, "hdf5": str(h5), "recording": str(recording[0]), "folder": str(work)}
    print(f"arm + HYBRID surrogate, {n} samples of {arm.dt} s on libcosim and an fmucontainer "
          f"({'identical' if engines_equal else 'DIFFERENT'}): surrogate FMU vs predictor.rollout "
          f"{agreement:.1e} (relative {summary['agreement_relative']:.1e}); arm FMU vs native arm {plant_vs_native:.1e}; "
          f"tip error RMSE {summary['tip_rmse_cm']:.2f} cm, max {summary['tip_max_cm']:.2f} cm "
          f"(tip path extent {tip_span:.1f} cm); {h5.name} and {recording[0].name} in {work}")
    assert engines_equal and agreement <= 1e-12 and plant_vs_native == 0.0
    assert x_file.shape == (1, n, len(res.names)) and dt_file == arm.dt and np.array_equal(x_file[0], res.values)
    assert recording[0].stat().st_size > 0
    assert summary["tip_rmse_cm"] < 0.5 * tip_span  # a predictor, not noise (measured figures in the README)
    return summary


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="the arm FMU and its HYBRID surrogate FMU in one SSP system")
    parser.add_argument("--quick", action="store_true", help="the small data set and 100 samples")
    parser.add_argument("--out", type=Path, default=None, help="folder for data, model, FMUs, SSP and results")
    args = parser.parse_args()
    main(quick=args.quick, out=args.out)
