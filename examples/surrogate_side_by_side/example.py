# %% [markdown]
# # A plant FMU and its HYBRID surrogate FMU side by side in one SSP system
#
# The pendulum-cart FMU stands in for the continuum arm (the arm's data generation and its FMU
# step take minutes; the path is the same). A HYBRID predictor is fitted on the pendulum's
# trajectories and equilibria, exported with `export.to_fmu(..., like=plant_fmu)` (the plant's
# input names, bounds and output units), and both FMUs are driven by the same input in an SSP
# system run by libcosim; the run is stored as a trajectory file and a Rerun recording.

# %%
import tempfile
from pathlib import Path

import numpy as np

import anchortools as at
from anchortools.cli.cosim import record_system
from export.fmu_export import to_fmu
from fmu_models.catalog import make_plant
from fmu_models.packaging import build_fmu
from fmu_models.packaging.ssp import run_ssp, side_by_side_ssp, write_system_result


def main(quick: bool = False) -> dict:
    plant = make_plant("pendulum_cart")
    rng = np.random.default_rng(0)
    n_traj, T = (6, 150) if quick else (20, 400)
    # %% data: ramped random forces from rest; equilibria of constant forces
    u = np.cumsum(rng.normal(0, 0.3, (n_traj, T + 1, 1)), axis=1).clip(-2, 2)
    x = np.stack([plant.simulate(u[i]).x for i in range(n_traj)])  # x[k + 1] from u[k]; the last u unused
    u_eq = np.linspace(-2, 2, 41)[:, None]
    x_eq = np.stack([plant.equilibrium(v).x for v in u_eq])
    hybrid = at.make_predictor("hybrid").fit(at.Trajectories(x, u, plant.dt), at.Equilibria(u_eq, x_eq))

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant_fmu = build_fmu("pendulum_cart", tmp, fmi_version=2)
        surrogate_fmu = to_fmu(hybrid, tmp, fmi_version=2, name="pendulum_hybrid", like=plant_fmu)
        n = 100 if quick else 500
        ssp = side_by_side_ssp(tmp / "side_by_side.ssp", plant_fmu, surrogate_fmu, stop_time=n * plant.dt)
        force = 1.5 * np.sin(2 * np.pi * 0.4 * np.arange(n + 1) * plant.dt)
        res = run_ssp(ssp, inputs={"u": force}, engine="libcosim")
        write_system_result(res, tmp / "side_by_side.h5", source=str(ssp))
        rec = record_system(res, tmp / "recording")
        assert rec and rec[0].stat().st_size > 0

        # %% the surrogate inside the system is exactly the predictor's rollout
        y_fmu = np.column_stack([res["surrogate.phi"], res["surrogate.phidot"]])
        y_roll = hybrid.rollout(np.zeros((1, 2)), force[None, :n, None])[0, 1:]
        agreement = float(np.abs(y_fmu - y_roll).max())
        assert agreement <= 1e-12, agreement
        # %% and it predicts the plant: angle error against the angle's range
        err = np.abs(res["surrogate.phi"] - res["plant.phi"]).max()
        span = np.ptp(res["plant.phi"])
        print(f"surrogate vs rollout {agreement:.1e}; max |phi_surrogate - phi_plant| = {err:.4f} rad "
              f"({100 * err / span:.1f} % of the {span:.3f} rad range)")
        assert err < 0.2 * span
    return {"agreement": agreement, "phi_error": float(err), "phi_range": float(span)}


if __name__ == "__main__":
    main()
