# %% [markdown]
# # The pendulum-cart FMU in closed loop with an MPC controller FMU, from one SSP file
#
# The controller is the project's condensed QP MPC (`export.MPController`, method "qp", DAQP),
# generated to C with its QP solver by CasADi and packaged as a Co-Simulation FMU by
# `export.mpc_fmu.controller_fmu` through the same build path as the plants and the surrogates
# (DAQP linked statically from CasADi's wheel; nothing runs Python inside the FMU). Its model is
# the pendulum's linearisation at the hanging rest with one sample of computation delay
# (`DelayedLinearModel`): a co-simulation master passes the plant's outputs at t_k to the
# controller, whose output acts from t_(k+1). The MPC brings the pendulum from 0.6 rad to rest
# with the force limited to +-3 N (the plant FMU declares +-10 N), active over the first
# swings, where a clipped LQR would not be optimal.
#
# The loop runs on libcosim and in an fmucontainer (identical), and is checked against the
# Python MPC: replayed on the measurements the FMU saw, the Python controller plans the same
# 30-stage plans (every stage is an FMU output) to round-off, and the same loop run natively
# in Python (plant and controller) gives the same trajectory. The Python MPC drives FMUs
# directly too: `anchortools control --model M.npz --fmu ARM.fmu` closes the loop of the arm FMU
# through FMPy (examples/arm_mpc).
#
#     python examples/pendulum_feedback/example.py [--quick]

# %%
import argparse
import tempfile
from pathlib import Path

import numpy as np

from export import ControllerConfig, DisturbanceEstimator, MPController, TrackingWeights
from export.mpc_fmu import DelayedLinearModel, controller_fmu
from fmu_models.catalog import make_plant
from fmu_models.packaging import build_fmu
from fmu_models.packaging.ssp import feedback_ssp, run_ssp

HORIZON, U_MAX = 30, 3.0  # 0.6 s of 20 ms; N


def linearisation(plant, eps: float = 1e-6):
    """(A, B) of the plant's sample map at the hanging rest, by central differences."""
    step = lambda x, u: plant.one_step(np.atleast_2d(x), np.atleast_2d(u))[0]  # noqa: E731
    A = np.column_stack([(step(e * eps, [0.0]) - step(-e * eps, [0.0])) / (2 * eps) for e in np.eye(2)])
    B = ((step(np.zeros(2), [eps]) - step(np.zeros(2), [-eps])) / (2 * eps))[:, None]
    return A, B


def make_controller(plant) -> MPController:
    A, B = linearisation(plant)
    config = ControllerConfig(horizon=HORIZON, method="qp", estimator=DisturbanceEstimator(model=None),
                              weights=TrackingWeights(q=1.0, r=1e-3, s=1e-2, y_scale=(0.05, 0.5), u_scale=(1.0,)))
    return MPController(DelayedLinearModel(A, B, plant.dt), [0, 1], -U_MAX, U_MAX, config)


def main(quick: bool = False) -> dict:
    plant = make_plant("pendulum_cart")
    dt, x0 = plant.dt, np.array([0.6, 0.0])
    mpc = make_controller(plant)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant_fmu = build_fmu("pendulum_cart", tmp, fmi_version=2)
        ctrl_fmu = controller_fmu(mpc, tmp, np.zeros(2), input_names=["phi", "phidot"], input_units=["rad", "rad/s"],
                                  plant_inputs=["u"], output_units=["N"])
        n = 150 if quick else 400
        ssp = feedback_ssp(tmp / "loop.ssp", plant_fmu, ctrl_fmu, parameters={"plant.phi": float(x0[0]),
                                                                              "plant.phidot": float(x0[1])},
                           stop_time=n * dt)
        loop = {e: run_ssp(ssp, engine=e) for e in ("libcosim", "container")}
        engines_equal = bool(np.array_equal(loop["libcosim"].values, loop["container"].values))
        res = loop["libcosim"]
    plans = np.column_stack([res["controller.u"]] + [res[f"controller.plan[{k}].u"] for k in range(1, HORIZON)])
    x = np.column_stack([res["plant.phi"], res["plant.phidot"]])
    # %% the Python MPC on the measurements the FMU saw (x at t_k, the input applied since t_k)
    measured = np.vstack([x0, x[:-1]])
    mpc.reset(u_prev=np.zeros(1))
    u_now, plan_diff = np.zeros(1), 0.0
    for k in range(n):
        out = mpc.solve(np.concatenate([measured[k], u_now]), np.zeros(2))
        plan_diff = max(plan_diff, float(np.abs(out.plan.ravel() - plans[k]).max()))
        u_now = out.u
    # %% the same loop natively in Python: plant.one_step and MPController.solve (Jacobi)
    mpc.reset(u_prev=np.zeros(1))
    xk, u_now, native = x0.copy(), np.zeros(1), []
    for _ in range(n):
        out = mpc.solve(np.concatenate([xk, u_now]), np.zeros(2))
        xk, u_now = plant.one_step(xk[None], u_now[None])[0], out.u
        native.append(xk)
    loop_diff = float(np.abs(np.array(native) - x).max())
    open_loop = plant.simulate(np.zeros((n + 1, 1)), x0=x0).x[1:, 0]
    tail = slice(n // 2, None)
    closed, free = float(np.abs(x[tail, 0]).max()), float(np.abs(open_loop[tail]).max())
    saturated = int(np.sum(np.abs(plans[:, 0]) >= U_MAX - 1e-9))
    print(f"MPC FMU loop ({n} samples, libcosim = container: {engines_equal}): plans = Python MPC's to {plan_diff:.1e} N, "
          f"trajectory = native Python loop to {loop_diff:.1e} rad; input at the +-{U_MAX:g} N bound in {saturated} "
          f"samples; |phi| over the second half {closed:.4f} rad (open loop {free:.4f} rad)")
    assert engines_equal and plan_diff <= 1e-9 and loop_diff <= 1e-9
    assert saturated > 0 and closed < 0.2 * free
    return {"plan_diff": plan_diff, "loop_diff": loop_diff, "saturated": saturated, "closed": closed, "open": free}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="pendulum-cart FMU with an MPC controller FMU in an SSP loop")
    parser.add_argument("--quick", action="store_true", help="150 samples instead of 400")
    main(quick=parser.parse_args().quick)
