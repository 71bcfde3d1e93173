"""A cheap synthetic continuum arm for demos and tests (numpy only, not a physics model).

The arm is a constant-curvature rod of length L whose bending vector ``kappa = (kx, ky)``
(body frame, 1/m) follows damped, stiffening second-order dynamics toward an input-dependent
equilibrium::

    kappa_eq(u) = gain * sum_i s_i(u) (-sin th_i, cos th_i),
    s_i(u)      = w * softplus((u_i - mean(u)) / w)           (tendons go slack, never push)
    kappa''     = -w0^2 (1 + a |kappa - kappa_eq|^2)(kappa - kappa_eq) - 2 zeta w0 kappa'

It is integrated with RK4 under zero-order hold. Its output has exactly the layout of the
Cosserat arm (:meth:`anchortools.StateLayout.cosserat`): 6 points x [p, R, n, m, q, omega],
computed from the arc kinematics, so the whole pipeline -- predictors, metrics, reports,
recordings -- runs on it in seconds. The equilibrium map is nonlinear in u (slack and arc
geometry), so a linear anchor is imperfect, as on the real arm.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from fmu_models.layout import StateLayout

from anchortools.core.samples import Equilibria, Trajectories

__all__ = ["SyntheticArmParams", "SyntheticArm", "make_synthetic_dataset"]


@dataclass(frozen=True)
class SyntheticArmParams:
    """Parameters of :class:`SyntheticArm` (SI units).

    Parameters
    ----------
    length : float, default=0.4
        Arm length (m).
    n_points : int, default=6
        Output sample points, base to tip.
    gain : float, default=118.0
        Curvature per metre of effective pull (1/m^2): a 25 mm pull gives about 90 degrees.
    slack_width : float, default=0.003
        Smoothing width of the slack nonlinearity (m).
    frequency : float, default=2.4
        Natural frequency of the bending mode (Hz).
    damping_ratio : float, default=0.1
        Damping ratio zeta of the bending mode (dimensionless).
    stiffening : float, default=0.05
        Coefficient a in (1 + a |dkappa|^2) (m^2).
    bending_stiffness : float, default=0.0102
        EI (N m^2); only scales the output moments.
    tendon_stiffness : float, default=800.0
        Tension per metre of effective pull (N/m); only scales the output forces.
    dt : float, default=0.03
        Sample period (s).
    substeps : int, default=6
        RK4 steps per sample.
    """

    length: float = 0.4  #: arm length (m)
    n_points: int = 6  #: output sample points, base to tip
    gain: float = 118.0  #: curvature per metre of effective pull (1/m^2): 25 mm pull ~ 90 deg
    slack_width: float = 0.003  #: smoothing width of the slack nonlinearity (m)
    frequency: float = 2.4  #: natural frequency of the bending mode (Hz)
    damping_ratio: float = 0.1
    stiffening: float = 0.05  #: a in (1 + a |dkappa|^2), (m^2)
    bending_stiffness: float = 0.0102  #: EI (N m^2), only scales the output moments
    tendon_stiffness: float = 800.0  #: tension per metre of effective pull (N/m), output forces
    dt: float = 0.03  #: sample period (s)
    substeps: int = 6  #: RK4 steps per sample

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"SyntheticArmParams.{name} must be a positive finite number, got {value!r}")


def _hat(k3):
    """Skew matrices of vectors (..., 3) -> (..., 3, 3)."""
    z = np.zeros(k3.shape[:-1])
    x, y, w = k3[..., 0], k3[..., 1], k3[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _arc_coefficients(kappa_s):
    """(sin t / t, (1 - cos t) / t^2, (t - sin t) / t^3) with series near t = 0."""
    t = kappa_s
    small = t < 1e-3
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1 - t**2 / 6, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t**2 / 24, (1 - np.cos(ts)) / ts**2)
    c = np.where(small, 1 / 6 - t**2 / 120, (ts - np.sin(ts)) / ts**3)
    return a, b, c


class SyntheticArm:
    """The synthetic arm; see the module docstring. ``n_x = 24 n_points``, ``n_u = 3``.

    Parameters
    ----------
    params : SyntheticArmParams, optional
        Defaults to ``SyntheticArmParams()``.
    """

    n_u = 3

    def __init__(self, params: SyntheticArmParams | None = None):
        self.params = params or SyntheticArmParams()
        p = self.params
        self.layout = StateLayout.cosserat(p.n_points, p.length)
        self.n_x = self.layout.n_x
        self._s = np.asarray(self.layout.arc_length)
        th = np.deg2rad([0.0, 120.0, 240.0])
        self._dirs = np.stack([-np.sin(th), np.cos(th)], axis=1)  # (3, 2)

    # ------------------------------------------------------------------ statics
    def _pulls(self, u):
        w = self.params.slack_width
        d = (u - u.mean(axis=-1, keepdims=True)) / w
        return w * np.logaddexp(0.0, d)

    def equilibrium_curvature(self, u) -> np.ndarray:
        """kappa_eq(u): (..., 3) tendon displacements (m) -> (..., 2) curvature (1/m).

        Parameters
        ----------
        u : array (..., 3)
            Tendon displacements (m).

        Returns
        -------
        array (..., 2)
            Equilibrium bending vector (1/m), body frame.
        """
        return self.params.gain * self._pulls(np.asarray(u, dtype=float)) @ self._dirs

    def equilibria(self, u) -> np.ndarray:
        """Equilibrium states for constant inputs u (N, 3) -> (N, n_x).

        Parameters
        ----------
        u : array (N, 3)
            Constant tendon displacements (m).

        Returns
        -------
        array (N, n_x)
            Equilibrium states (Cosserat layout, SI units).
        """
        u = np.asarray(u, dtype=float)
        k = self.equilibrium_curvature(u)
        return self.output(k, np.zeros_like(k), u)

    # ------------------------------------------------------------------ dynamics
    def _accel(self, k, kd, k_eq):
        p = self.params
        w0 = 2 * np.pi * p.frequency
        dk = k - k_eq
        return -(w0**2) * (1 + p.stiffening * np.sum(dk**2, -1, keepdims=True)) * dk - 2 * p.damping_ratio * w0 * kd

    def _advance(self, k, kd, k_eq):
        """One sample period of RK4 sub-steps with the input held."""
        h = self.params.dt / self.params.substeps
        for _ in range(self.params.substeps):
            a1, v1 = self._accel(k, kd, k_eq), kd
            a2, v2 = self._accel(k + h / 2 * v1, kd + h / 2 * a1, k_eq), kd + h / 2 * a1
            a3, v3 = self._accel(k + h / 2 * v2, kd + h / 2 * a2, k_eq), kd + h / 2 * a2
            a4, v4 = self._accel(k + h * v3, kd + h * a3, k_eq), kd + h * a3
            k = k + h / 6 * (v1 + 2 * v2 + 2 * v3 + v4)
            kd = kd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        return k, kd

    def simulate(self, u) -> np.ndarray:
        """States at every sample for inputs u (n, T, 3), starting at rest in the equilibrium
        of u[:, 0]; returns (n, T, n_x).

        Parameters
        ----------
        u : array (n, T, 3)
            Tendon displacements (m); ``u[:, k]`` is held from ``t_k`` to ``t_{k+1}``.

        Returns
        -------
        array (n, T, n_x)
            States at ``t_k = k dt`` (Cosserat layout, SI units).
        """
        u = np.asarray(u, dtype=float)
        if u.ndim != 3 or u.shape[2] != 3:
            raise ValueError(f"SyntheticArm.simulate: u must be (n, T, 3), got {u.shape}")
        k = self.equilibrium_curvature(u[:, 0])
        kd = np.zeros_like(k)
        ks, kds = [k], [kd]
        for step in range(u.shape[1] - 1):
            k, kd = self._advance(k, kd, self.equilibrium_curvature(u[:, step]))
            ks.append(k)
            kds.append(kd)
        return self.output(np.stack(ks, 1), np.stack(kds, 1), u)

    # ------------------------------------------------------------------ output state
    def _pose(self, k):
        """Positions (..., P, 3) and rotations (..., P, 3, 3) along the arc for kappa (..., 2)."""
        k3 = np.concatenate([k, np.zeros(k.shape[:-1] + (1,))], -1)[..., None, :] * self._s[:, None]  # (..., P, 3)
        t = np.linalg.norm(k3, axis=-1)
        a, b, c = _arc_coefficients(t)
        K = _hat(k3)
        K2 = K @ K
        eye = np.eye(3)
        R = eye + a[..., None, None] * K + b[..., None, None] * K2
        e3 = np.array([0.0, 0.0, 1.0])
        # p(s) = s (I + b K + c K^2) e3 with K = hat(kappa s)
        p = self._s[:, None] * ((eye + b[..., None, None] * K + c[..., None, None] * K2) @ e3)
        return p, R

    def output(self, k, kd, u) -> np.ndarray:
        """The 144-vector (..., n_x) for curvature k, its rate kd (..., 2) and input u (..., 3).

        Parameters
        ----------
        k : array (..., 2)
            Bending vector (1/m), body frame.
        kd : array (..., 2)
            Its time derivative (1/(m s)).
        u : array (..., 3)
            Tendon displacements (m), for the tendon forces.

        Returns
        -------
        array (..., n_x)
            The state packed by ``layout`` (p, R, n, m, q, omega per point).
        """
        par = self.params
        p, R = self._pose(k)
        eps = 1e-6  # central difference in time for the velocities of the arc
        p_plus, R_plus = self._pose(k + eps * kd)
        p_minus, R_minus = self._pose(k - eps * kd)
        q_world = (p_plus - p_minus) / (2 * eps)
        Rdot = (R_plus - R_minus) / (2 * eps)
        Rt = np.swapaxes(R, -1, -2)
        W = Rt @ Rdot
        omega = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)
        q = np.einsum("...ji,...j->...i", R, q_world)
        k3 = np.concatenate([k, np.zeros(k.shape[:-1] + (1,))], -1)
        m_body = par.bending_stiffness * np.broadcast_to(k3[..., None, :], p.shape)
        tension = par.tendon_stiffness * self._pulls(np.broadcast_to(u, k.shape[:-1] + (3,))).sum(-1)
        n_body = np.zeros(p.shape)
        n_body[..., 2] = -tension[..., None]
        n = np.einsum("...ij,...j->...i", R, n_body)
        m = np.einsum("...ij,...j->...i", R, m_body)
        return self.layout.pack(p=p, R=R, n=n, m=m, q=q, omega=omega)


def make_synthetic_dataset(
    n_equilibria: int = 1000,
    n_train: int = 30,
    n_test: int = 20,
    n_steps: int = 200,
    seed: int = 0,
    params: SyntheticArmParams | None = None,
) -> tuple[Equilibria, Trajectories, Trajectories]:
    """D2 over the input box, training trajectories from the TRAIN waveform distribution and
    OOD test trajectories from the OOD one (:mod:`anchortools.data.inputs`).

    Parameters
    ----------
    n_equilibria : int, default=1000
        Number of equilibria in D2.
    n_train : int, default=30
        Number of training trajectories.
    n_test : int, default=20
        Number of test trajectories.
    n_steps : int, default=200
        Samples per trajectory T.
    seed : int, default=0
        Master seed (three independent streams are spawned from it).
    params : SyntheticArmParams, optional
        Arm parameters; defaults to ``SyntheticArmParams()``.

    Returns
    -------
    equilibria : Equilibria
    train : Trajectories
    test : Trajectories
    """
    from anchortools.data.inputs import OOD, TRAIN, sample_constant_inputs

    arm = SyntheticArm(params)
    dt = arm.params.dt
    rng_eq, rng_train, rng_test = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    u_eq = sample_constant_inputs(rng_eq, n_equilibria)
    equilibria = Equilibria(u_eq, arm.equilibria(u_eq))

    def trajectories(dist, rng, n):
        u = np.stack([dist.sample_inputs(rng, n_steps, dt)[0] for _ in range(n)])
        return Trajectories(arm.simulate(u), u, dt, arm.layout)

    return equilibria, trajectories(TRAIN, rng_train, n_train), trajectories(OOD, rng_test, n_test)
