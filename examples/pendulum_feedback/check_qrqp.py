# %% [markdown]
# # Why the controller FMU links DAQP and not CasADi's qrqp
#
# CasADi's `qrqp` conic plugin generates self-contained C, which would make a controller FMU
# need nothing but the generated code. On the condensed QP of examples/pendulum_feedback
# (horizon 30, here with a +-2 N box) it reports success at points that violate the bounds.
# This script solves the QP at random states (angle, rate, applied force) with DAQP (the
# project's default, the reference) and with qrqp, cold-started and warm-started from a
# neighbouring state's solution, and counts the solutions more than 1e-8 N from DAQP's.
# Measured with CasADi 3.8.2 (1000 states, seed 2): 224 cold and 588 warm of 1000, worst 36 N.
#
#     python examples/pendulum_feedback/check_qrqp.py [--states 1000] [--u-max 2]

# %%
import argparse
import importlib.util
from pathlib import Path

import casadi as ca
import numpy as np

from export.mpc_fmu import QPControllerStep
from fmu_models.catalog import make_plant


def main(states: int = 1000, u_max: float = 2.0) -> dict:
    spec = importlib.util.spec_from_file_location("pendulum_feedback", Path(__file__).with_name("example.py"))
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    example.U_MAX = u_max
    step = QPControllerStep(example.make_controller(make_plant("pendulum_cart")), np.zeros(2))
    H, n = step.H, step.H.shape[0]
    box = {"lbx": step.lbx, "ubx": step.ubx}
    sp = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity(0, n)}
    daqp = ca.conic("daqp", "daqp", sp, {"error_on_fail": False})
    qrqp = ca.conic("qrqp", "qrqp", sp, {"error_on_fail": False, "print_iter": False, "print_header": False,
                                         "print_info": False})
    rng = np.random.default_rng(2)
    xi = np.column_stack([rng.uniform(-1.5, 1.5, states), rng.uniform(-5, 5, states), rng.uniform(-u_max, u_max, states)])
    g = [step.g0 + step.G_xi @ v + step.G_u @ v[2:] for v in xi]
    ref = [np.array(daqp(h=H, g=gk, **box)["x"]).ravel() for gk in g]
    cold = warm = 0
    worst = 0.0
    for i, (gk, r) in enumerate(zip(g, ref)):
        x = np.array(qrqp(h=H, g=gk, **box)["x"]).ravel()
        cold += np.abs(x - r).max() > 1e-8
        worst = max(worst, float(np.abs(x - r).max()))
        near = qrqp(h=H, g=g[(i + 1) % states], **box)
        x = np.array(qrqp(h=H, g=gk, x0=near["x"], lam_x0=near["lam_x"], **box)["x"]).ravel()
        warm += np.abs(x - r).max() > 1e-8
        worst = max(worst, float(np.abs(x - r).max()))
    print(f"CasADi {ca.__version__}, {states} states, box +-{u_max:g} N: qrqp differs from DAQP by > 1e-8 N in "
          f"{cold} cold-started and {warm} warm-started solves (worst {worst:.3g} N)")
    return {"cold": int(cold), "warm": int(warm), "worst": worst}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="qrqp against DAQP on the pendulum MPC's QP")
    parser.add_argument("--states", type=int, default=1000)
    parser.add_argument("--u-max", type=float, default=2.0)
    args = parser.parse_args()
    main(args.states, args.u_max)
