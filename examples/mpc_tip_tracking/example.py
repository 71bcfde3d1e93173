# %% [markdown]
# # Tip tracking with MPC on an exported HYBRID predictor
#
# Fit HYBRID on the synthetic arm and close the loop with `export.MPController`: at every
# sample the MPC plans tendon commands over a short horizon to bring the tip to a target, the
# first command is applied to the (simulated) arm, and the plan is repeated from the new state.

# %%
import time

import numpy as np

import anchortools as at
from anchortools.studies.synthetic import SyntheticArm, make_synthetic_dataset
from export import ControllerConfig, DisturbanceEstimator, MPController, TrackingWeights


def main(quick: bool = False) -> float:
    arm = SyntheticArm()
    equilibria, train, _ = make_synthetic_dataset(n_equilibria=400, n_train=12, n_test=1, n_steps=100)
    hybrid = at.make_predictor("hybrid", beta=0.5, residual__alpha=1.0).fit(train, equilibria)

    # a reachable target: the tip at rest under a command inside the box
    u_star = np.array([0.012, -0.004, 0.0])
    tip = arm.layout.field_index("p", arm.layout.n_points - 1)
    target = arm.equilibria(u_star[None])[0, tip]

    # the condensed QP (HYBRID is affine), weights in physical units (m, m), no disturbance model
    weights = TrackingWeights(q=1e4, r=0.0, s=1.0, y_scale=1.0, u_scale=1.0)
    config = ControllerConfig(horizon=10, weights=weights, estimator=DisturbanceEstimator(None))
    mpc = MPController(hybrid, outputs=tip, u_min=-0.025, u_max=0.025, config=config)
    n_steps = 25 if quick else 60
    u_applied = np.zeros((1, 1, 3))
    x = arm.simulate(u_applied)[0, -1]
    t0 = time.perf_counter()
    for _ in range(n_steps):
        u = mpc.solve(x, target).u
        u_applied = np.concatenate([u_applied, u[None, None]], axis=1)
        x = arm.simulate(np.concatenate([u_applied, u_applied[:, -1:]], axis=1))[0, -1]  # the arm, one sample on
    per_step = (time.perf_counter() - t0) / n_steps
    error_cm = 100 * np.linalg.norm(x[tip] - target)
    print(f"tip error after {n_steps} samples: {error_cm:.2f} cm (target {100 * target.round(4)} cm); "
          f"{1e3 * per_step:.0f} ms per MPC step")
    assert error_cm < 1.0
    return error_cm


if __name__ == "__main__":
    main()
