# %% [markdown]
# # The pendulum-cart FMU in closed loop with a controller FMU, from one SSP file
#
# The controller is a discrete LQR state feedback designed on the pendulum's linearisation with
# one sample of computation delay (a co-simulation master passes the plant's outputs at t_k to
# the controller, whose output acts from t_{k+1}). It is written as a CasADi step
# (internal state = its last output) and packaged by `export.to_fmu` exactly like a surrogate.
# The QP MPC could be packaged the same way but is not here: CasADi 3.8's code generator does
# emit C for a `conic` Function (checked for the daqp, qrqp and osqp plugins); qrqp's code is
# self-contained, daqp's and osqp's call their libraries, which the FMU would have to compile
# in. The condensed QP (export.qp_mpc) was not wired into an FMU step for lack of time.

# %%
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.linalg import solve_discrete_are

from export.fmu_export import to_fmu
from fmu_models.catalog import make_plant
from fmu_models.packaging import build_fmu
from fmu_models.packaging.ssp import feedback_ssp, run_ssp


class DelayedStateFeedback:
    """``u_{k+1} = -K [x_k; u_k]`` as a CasadiForm model: z = the last output u, inputs the
    measured state (phi, phidot), output the force."""

    def __init__(self, K, dt):
        self.K, self.dt_, self.n_z_, self.n_x_, self.n_u_ = np.asarray(K, float), float(dt), 1, 1, 2

    def casadi_step(self, z, x):
        return -ca.DM(self.K[:, :2]) @ x - ca.DM(self.K[:, 2:]) @ z

    def casadi_output(self, z):
        return z

    def encode(self, x, past=None):
        return np.array(x, dtype=float, ndmin=2)


def main(quick: bool = False) -> dict:
    plant = make_plant("pendulum_cart")
    dt, x0 = plant.dt, np.array([0.6, 0.0])
    # %% linearisation at the hanging rest (central differences of the plant's own step)
    eps = 1e-6
    step = lambda x, u: plant.one_step(np.atleast_2d(x), np.atleast_2d(u))[0]  # noqa: E731
    A = np.column_stack([(step(e * eps, [0.0]) - step(-e * eps, [0.0])) / (2 * eps) for e in np.eye(2)])
    B = ((step(np.zeros(2), [eps]) - step(np.zeros(2), [-eps])) / (2 * eps))[:, None]
    Aa = np.block([[A, B], [np.zeros((1, 3))]])
    Ba = np.array([[0.0], [0.0], [1.0]])
    Q, R = np.diag([50.0, 1.0, 0.0]), np.array([[0.1]])
    P = solve_discrete_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    controller = DelayedStateFeedback(K, dt)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant_fmu = build_fmu("pendulum_cart", tmp, fmi_version=2)
        ctrl_fmu = to_fmu(controller, tmp, fmi_version=2, name="lqr", input_names=["phi", "phidot"],
                          output_names=["u"], output_units=["N"], input_units=["rad", "rad/s"])
        n = 150 if quick else 500
        params = {"plant.phi": float(x0[0]), "plant.phidot": float(x0[1])}
        ssp = feedback_ssp(tmp / "loop.ssp", plant_fmu, ctrl_fmu, parameters=params, stop_time=n * dt)
        loop = {e: run_ssp(ssp, engine=e) for e in ("libcosim", "container")}
        assert np.array_equal(loop["libcosim"].values, loop["container"].values)
        # %% the same loop by hand on the native plant (Jacobi: both use the outputs at t_k)
        x, u, phi = x0.copy(), 0.0, []
        for _ in range(n):
            x, u = step(x, [u]), float(-K[0, :2] @ x - K[0, 2] * u)
            phi.append(x[0])
        agreement = float(np.abs(loop["libcosim"]["plant.phi"] - np.array(phi)).max())
        open_loop = plant.simulate(np.zeros((n + 1, 1)), x0=x0).x[1:, 0]
        tail = slice(n // 2, None)
        closed, free = np.abs(loop["libcosim"]["plant.phi"][tail]).max(), np.abs(open_loop[tail]).max()
        print(f"closed loop = native loop to {agreement:.1e}; |phi| over the second half: {closed:.4f} rad "
              f"(open loop {free:.4f} rad)")
        assert agreement <= 1e-10 and closed < 0.2 * free
    return {"agreement": agreement, "closed": float(closed), "open": float(free)}


if __name__ == "__main__":
    main()
