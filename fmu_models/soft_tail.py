"""PneuNet soft tail bent by two antagonistic pumps (the soft-tail experiment, Sec. IV-A, Fig. 6 f-h).

State ``x = [p1, p2, theta, omega]``: the gauge pressures of the two chambers (kPa), the bending
angle (rad, positive towards chamber 1) and its rate (rad/s). Input ``u = [u1, u2]``: the PWM
duty of the two pumps, each in [0, 1]. Measured output: ``theta`` (with optional measurement
noise, an output-side option of :meth:`SoftTail.simulate`; the CasADi model is deterministic).

Chambers (i = 1, 2), volumetric flows in mL/s::

    C dp_i/dt = q_in(u_i, p_i) - q_out(p_i)
    q_in  = q_max u_i (1 - p_i / p_stall)                     pump, PWM-driven, stalls at p_stall
    q_out = c_v p / (sqrt(|p| + p_eps) + sqrt(p_eps))         vent orifice, square-root law

The orifice law equals ``c_v sign(p) (sqrt(|p| + p_eps) - sqrt(p_eps))``: ``c_v sqrt(p)`` for
``p >> p_eps`` and linear with the finite slope ``c_v / (2 sqrt(p_eps))`` at ``p = 0``, so the
Jacobian is finite everywhere (and correct under automatic differentiation at ``p = 0``).

Bending (a stiffening elastomer, moment proportional to the pressure difference)::

    J theta'' + b theta' + k1 theta + k3 theta^3 = a (p1 - p2)

Closed forms (used by :meth:`SoftTail.equilibrium` and checked by the tests):

* steady pressure: with ``r = sqrt(p + p_eps) - sqrt(p_eps)`` inflow = outflow is the quadratic
  ``(q_max u / p_stall) r^2 + (c_v + 2 sqrt(p_eps) q_max u / p_stall) r - q_max u = 0``, whose
  non-negative root gives ``p = r (r + 2 sqrt(p_eps))`` (:meth:`SoftTail.steady_pressure`);
* steady angle: the unique real root of ``k3 theta^3 + k1 theta = a (p1 - p2)``
  (:func:`stiffening_angle`, the hyperbolic form of Cardano's solution, polished by Newton);
* pressure time constant at the operating point (linearisation of the chamber equation):
  ``tau = C / (dq_out/dp + q_max u / p_stall)`` with ``dq_out/dp = c_v / (2 sqrt(p + p_eps))``;
* bending mode about the static angle: ``k_eff = k1 + 3 k3 theta^2``,
  ``omega_n = sqrt(k_eff / J)``, ``zeta = b / (2 sqrt(k_eff J))``. The pressures do not depend on
  ``theta``, so this is the exact small-signal angle response at fixed pressures.

How the default parameters (:class:`SoftTailParams`) were chosen. Only these plant quantities
were used, never a predictor's result:

1. Pressure range: a small diaphragm pump (free flow ``q_max`` = 20 mL/s, stall ``p_stall`` =
   80 kPa) against a vent of ``c_v`` = 1.2 mL/(s kPa^0.5) (``p_eps`` = 0.5 kPa) gives steady
   pressures 4.68 / 15.88 / 32.03 / 42.54 / 49.46 kPa at u = 0.1 / 0.25 / 0.5 / 0.75 / 1: the
   typical 0-50 kPa of a PneuNet, convex at low duty (square-root vent) and saturating towards
   full duty (pump back-pressure).
2. Pressure time constant: the chamber compliance ``C`` = 0.12 mL/kPa (about 12 mL of air at
   atmospheric pressure, ``V / p_atm``) gives ``tau`` = 0.42 / 0.57 / 0.52 / 0.43 / 0.36 s at
   those duties (0.14 s venting near 0 kPa). A 0.25 Hz switching half-period (2 s) is 3.5-5.6
   ``tau``; a 1 Hz half-period (0.5 s) is 0.9-1.4 ``tau``.
3. Bending: ``J`` = 1.25e-4 kg m^2 (about 30 g at 6 cm), ``k1`` = 0.02 N m/rad,
   ``b`` = 1.0e-3 N m s/rad give the small-signal mode ``f_n`` = 2.01 Hz, ``zeta`` = 0.316 at
   rest; the stiffening ``k3`` = 0.02 N m/rad^3 raises it to 4.42 Hz, ``zeta`` = 0.144 at the
   u = 0.5 static angle and 5.19 Hz, 0.123 at full duty. The mode is faster than the pressure
   lag, so the pressures set the time scale and the angle's inertia adds phase on top.
4. Static map: ``a`` = 1.6e-3 N m/kPa puts the static angles at 0.336 / 0.785 / 1.128 / 1.284 /
   1.372 rad (19 / 45 / 65 / 74 / 79 deg) for u = [u1, 0] at the duties above: monotone,
   nonlinear, and saturating towards the bending envelope 1.372 rad (u = [1, 0]): the slope
   d theta / d u1 peaks at 3.96 rad per unit duty (u1 = 0.08) and is 0.07 of its u1 = 0.1
   value at full duty.
5. The three switching frequencies (antagonistic square wave, one pump at duty L, the other
   off, swapped every half-period; periodic regime, reference integrator): the angle reached at
   the end of each half-period is 99.1 % / 89.6 % / 71.0 % of the static angle for L = 0.5 and
   99.8 % / 92.5 % / 67.8 % for L = 1 at 0.25 / 0.5 / 1 Hz. 0.25 Hz is quasi-static (each
   hold settles), 1 Hz clearly dynamic (a third of the swing is lost to the lags).

Sampling: ``dt`` = 0.02 s (50 Hz, a video frame rate), 10 RK4 sub-steps of 2 ms with zero-order
hold (the fastest mode, 33 rad/s at the envelope, has ``omega h`` = 0.07). Against a reference
integrator over a switching sequence the error is at most 2.3e-7 kPa and 2.8e-8 rad, largest
where a pump starts from 0 kPa (the orifice law curves over ``p_eps``); it is fourth order in h.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .base import EquilibriumResult, SimulationResult
from .fmu_interface import Variable
from .ode import ODEPlant

__all__ = ["BOUND_TOL", "U_MAX", "U_MIN", "SoftTail", "SoftTailParams", "SoftTailSimulation", "orifice_flow",
           "stiffening_angle"]

#: PWM duty bounds of each pump (-).
U_MIN, U_MAX = 0.0, 1.0
#: Inputs within this distance of a bound are clipped onto it rather than rejected.
BOUND_TOL = 1e-9


@dataclass(frozen=True)
class SoftTailParams:
    """Physical parameters of the two-pump PneuNet tail (units as stated; pressures in kPa,
    flows in mL/s). The defaults are chosen in the module docstring.

    Parameters
    ----------
    C : float
        Chamber compliance (capacitance), mL/kPa, > 0.
    q_max : float
        Pump free-flow rate at full duty and zero back-pressure, mL/s, > 0.
    p_stall : float
        Pump stall pressure (inflow vanishes), kPa, > 0.
    c_v : float
        Vent orifice coefficient of the square-root law, mL/(s kPa^0.5), > 0.
    p_eps : float
        Smoothing pressure of the orifice law near 0 kPa, kPa, > 0.
    a : float
        Bending moment per unit pressure difference p1 - p2, N m/kPa, > 0.
    J : float
        Moment of inertia of the tail about its bending axis, kg m^2, > 0.
    b : float
        Viscous bending damping, N m s/rad, >= 0.
    k1 : float
        Linear elastomer stiffness, N m/rad, > 0.
    k3 : float
        Cubic (stiffening) elastomer stiffness, N m/rad^3, >= 0.
    """

    C: float = 0.12
    q_max: float = 20.0
    p_stall: float = 80.0
    c_v: float = 1.2
    p_eps: float = 0.5
    a: float = 1.6e-3
    J: float = 1.25e-4
    b: float = 1.0e-3
    k1: float = 0.02
    k3: float = 0.02

    def __post_init__(self):
        for name in ("C", "q_max", "p_stall", "c_v", "p_eps", "a", "J", "k1"):
            v = float(getattr(self, name))
            if not (v > 0 and np.isfinite(v)):
                raise ValueError(f"SoftTailParams.{name} must be a finite number > 0, got {getattr(self, name)!r}")
        for name in ("b", "k3"):
            v = float(getattr(self, name))
            if not (v >= 0 and np.isfinite(v)):
                raise ValueError(f"SoftTailParams.{name} must be a finite number >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SoftTailSimulation(SimulationResult):
    """Outcome of :meth:`SoftTail.simulate`: a :class:`~fmu_models.base.SimulationResult` plus
    the measured angle.

    Parameters
    ----------
    x : array (T, 4)
        True states [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)]; NaN from the first failed sample.
    u : array (T, 2)
        The PWM duties applied (u[k] acts from t_k to t_{k+1}).
    converged : bool array (T,)
        Per-sample success flag.
    residual : array (T,)
        Zeros (explicit RK4).
    dt : float
        Sample period (s).
    y : array (T, 1)
        Measured bending angle (rad): ``theta`` plus the measurement noise (equal to
        ``x[:, 2:3]`` without noise); NaN where ``x`` is.
    noise_std : float
        Standard deviation (rad) of the Gaussian measurement noise in ``y`` (0: none).
    """

    y: np.ndarray | None = None
    noise_std: float = 0.0


def orifice_flow(p, c_v: float, p_eps: float):
    """Vent flow ``c_v p / (sqrt(|p| + p_eps) + sqrt(p_eps))`` (mL/s); works on NumPy arrays and
    CasADi symbols.

    Parameters
    ----------
    p : array or casadi.SX
        Chamber gauge pressure (kPa).
    c_v : float or casadi.SX
        Orifice coefficient, mL/(s kPa^0.5).
    p_eps : float or casadi.SX
        Smoothing pressure (kPa), > 0.

    Returns
    -------
    Same type as ``p``
        ``c_v sign(p) (sqrt(|p| + p_eps) - sqrt(p_eps))`` written without the cancellation.
    """
    if isinstance(p, (ca.SX, ca.MX, ca.DM)) or isinstance(c_v, (ca.SX, ca.MX)) or isinstance(p_eps, (ca.SX, ca.MX)):
        return c_v * p / (ca.sqrt(ca.fabs(p) + p_eps) + ca.sqrt(p_eps))
    p = np.asarray(p, dtype=float)
    return c_v * p / (np.sqrt(np.abs(p) + p_eps) + np.sqrt(p_eps))


def stiffening_angle(moment, k1: float, k3: float):
    """The unique real root ``theta`` of ``k1 theta + k3 theta^3 = moment`` (k1 > 0, k3 >= 0).

    Hyperbolic form of Cardano's solution (no cancellation for small ``k3``),
    ``theta = 2 sqrt(k1 / (3 k3)) sinh(asinh(3 moment / (2 k1) sqrt(3 k3 / k1)) / 3)``, then
    two Newton steps; ``moment / k1`` when ``k3 = 0``.

    Parameters
    ----------
    moment : array
        Driving moment ``a (p1 - p2)`` (N m).
    k1 : float
        Linear stiffness (N m/rad), > 0.
    k3 : float
        Cubic stiffness (N m/rad^3), >= 0.

    Returns
    -------
    array of the shape of ``moment``
        Angle (rad), odd and increasing in ``moment``.
    """
    m = np.asarray(moment, dtype=float)
    k1, k3 = float(k1), float(k3)
    if not k1 > 0 or not k3 >= 0:
        raise ValueError(f"stiffening_angle needs k1 > 0 and k3 >= 0, got k1={k1!r}, k3={k3!r}")
    if k3 == 0:
        return m / k1
    g = np.sqrt(3 * k3 / k1)
    theta = (2 / g) * np.sinh(np.arcsinh(1.5 * m / k1 * g) / 3)
    for _ in range(2):
        theta = theta - (k1 * theta + k3 * theta**3 - m) / (k1 + 3 * k3 * theta**2)
    return theta


class SoftTail(ODEPlant):
    """Two-pump PneuNet soft tail, state ``x = [p1, p2 (kPa), theta (rad), omega (rad/s)]``.

    Input ``u = [u1, u2]``: the PWM duties of the two pumps, each in [0, 1].

    Parameters
    ----------
    params : SoftTailParams, default SoftTailParams()
        Physical parameters (chosen in the module docstring).
    dt : float, default 0.02
        Sample period (s).
    n_substeps : int, default 10
        RK4 sub-steps per sample period.

    Notes
    -----
    Parameter vector order: ``(C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3)``. Inputs outside
    [0, 1] by more than :data:`BOUND_TOL` are refused (``ValueError`` natively, status Error in
    the FMU); NaN inputs make the samples from there on fail, as in the other ODE plants.
    """

    name = "soft_tail"
    n_x = 4
    n_u = 2
    state_names = ("p1", "p2", "theta", "omega")
    params_type = SoftTailParams
    default_x0 = (0.0, 0.0, 0.0, 0.0)
    state_descriptions = ("gauge pressure of chamber 1 (kPa)", "gauge pressure of chamber 2 (kPa)",
                          "bending angle, positive towards chamber 1 (rad)", "bending rate (rad/s)")
    state_units = ("kPa", "kPa", "rad", "rad/s")
    input_variables = tuple(Variable(f"u{i}", 0.0, f"PWM duty of pump {i} (-), in [0, 1]", unit="1",
                                     min=U_MIN, max=U_MAX) for i in (1, 2))
    parameter_variables = (
        Variable("C", description="chamber compliance (mL/kPa)", min=0.0, min_open=True),
        Variable("q_max", description="pump free-flow rate at full duty (mL/s)", min=0.0, min_open=True),
        Variable("p_stall", description="pump stall pressure (kPa)", min=0.0, min_open=True),
        Variable("c_v", description="vent orifice coefficient (mL/(s kPa^0.5))", min=0.0, min_open=True),
        Variable("p_eps", description="smoothing pressure of the orifice law (kPa)", min=0.0, min_open=True),
        Variable("a", description="bending moment per pressure difference (N m/kPa)", min=0.0, min_open=True),
        Variable("J", description="bending moment of inertia (kg m^2)", min=0.0, min_open=True),
        Variable("b", description="viscous bending damping (N m s/rad)", min=0.0),
        Variable("k1", description="linear elastomer stiffness (N m/rad)", min=0.0, min_open=True),
        Variable("k3", description="cubic elastomer stiffness (N m/rad^3)", min=0.0),
    )

    @staticmethod
    def rhs_expr(x, u, p):
        """``[dp1/dt, dp2/dt, omega, domega/dt]`` of the chambers and the bending (module docstring).

        Parameters
        ----------
        x : casadi.SX (4 x 1)
            State [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)].
        u : casadi.SX (2 x 1)
            PWM duties [u1, u2] (-).
        p : casadi.SX (10 x 1)
            Parameters ``(C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3)``.

        Returns
        -------
        casadi.SX (4 x 1)
            ``[kPa/s, kPa/s, rad/s, rad/s^2]``.
        """
        C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3 = (p[i] for i in range(10))
        dp = [(q_max * u[i] * (1 - x[i] / p_stall) - orifice_flow(x[i], c_v, p_eps)) / C for i in range(2)]
        theta, omega = x[2], x[3]
        domega = (a * (x[0] - x[1]) - b * omega - k1 * theta - k3 * theta**3) / J
        return ca.vertcat(dp[0], dp[1], omega, domega)

    # ------------------------------------------------------------------ inputs
    def _check_u(self, u_seq) -> np.ndarray:
        u = super()._check_u(u_seq)
        return self._check_bounds(u, "u_seq")

    def _check_bounds(self, u, what: str) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            bad = (u < U_MIN - BOUND_TOL) | (u > U_MAX + BOUND_TOL)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{self.name}: {what}{list(idx)} = {float(u[idx])!r} is outside the PWM duty range "
                             f"[{U_MIN!r}, {U_MAX!r}]")
        return np.clip(u, U_MIN, U_MAX)  # keeps NaN

    def _check_duty(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (2,) or not np.isfinite(u).all():
            raise ValueError(f"{self.name}: u must be finite PWM duties [u1, u2] in its last axis, got {u!r}")
        return self._check_bounds(u, "u")

    @property
    def u_min(self) -> np.ndarray:
        """Lower input bounds (2,): 0 (pump off)."""
        return np.full(2, U_MIN)

    @property
    def u_max(self) -> np.ndarray:
        """Upper input bounds (2,): 1 (full PWM duty)."""
        return np.full(2, U_MAX)

    def one_step(self, x, u) -> np.ndarray:
        """As :meth:`ODEPlant.one_step`, with the duties checked against [0, 1].

        Parameters
        ----------
        x : array (N, 4)
            States [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)].
        u : array (N, 2)
            PWM duties.

        Returns
        -------
        array (N, 4)
            The states one sample period later.
        """
        return super().one_step(x, self._check_bounds(np.asarray(u, dtype=float), "u"))

    # ------------------------------------------------------------------ closed forms
    def steady_pressure(self, u) -> np.ndarray:
        """Chamber pressure where pump inflow equals vent outflow under a constant duty (closed form).

        Parameters
        ----------
        u : array (...)
            PWM duty of one pump, in [0, 1].

        Returns
        -------
        array (...) kPa
            ``p = r (r + 2 sqrt(p_eps))``, ``r`` the non-negative root of
            ``A r^2 + (c_v + 2 sqrt(p_eps) A) r - q_max u = 0``, ``A = q_max u / p_stall``
            (written as ``2 q_max u / (B + sqrt(B^2 + 4 A q_max u))``, exact at ``u = 0``).
        """
        u = self._check_bounds(np.asarray(u, dtype=float), "u")
        q = self.params
        A = q.q_max * u / q.p_stall
        B = q.c_v + 2 * np.sqrt(q.p_eps) * A
        r = 2 * q.q_max * u / (B + np.sqrt(B * B + 4 * A * q.q_max * u))
        return r * (r + 2 * np.sqrt(q.p_eps))

    def pressure_time_constant(self, u) -> np.ndarray:
        """Small-signal time constant of a chamber at its steady pressure under duty ``u``.

        Parameters
        ----------
        u : array (...)
            PWM duty, in [0, 1].

        Returns
        -------
        array (...) s
            ``tau = C / (c_v / (2 sqrt(p + p_eps)) + q_max u / p_stall)`` at ``p`` =
            :meth:`steady_pressure`.
        """
        u = self._check_bounds(np.asarray(u, dtype=float), "u")
        q = self.params
        p = self.steady_pressure(u)
        return q.C / (q.c_v / (2 * np.sqrt(p + q.p_eps)) + q.q_max * u / q.p_stall)

    def static_angle(self, u) -> np.ndarray:
        """Static PWM -> angle map: the steady bending angle under constant duties.

        Parameters
        ----------
        u : array (..., 2)
            PWM duties [u1, u2], in [0, 1].

        Returns
        -------
        array (...) rad
            The root of ``k1 theta + k3 theta^3 = a (p1 - p2)`` at the steady pressures.
        """
        u = self._check_duty(u)
        dp = self.steady_pressure(u[..., 0]) - self.steady_pressure(u[..., 1])
        return stiffening_angle(self.params.a * dp, self.params.k1, self.params.k3)

    @property
    def bending_envelope(self) -> float:
        """Largest static bending angle (rad): :meth:`static_angle` at ``u = [1, 0]`` (the envelope
        is symmetric, ``-bending_envelope`` at ``[0, 1]``)."""
        return float(self.static_angle([1.0, 0.0]))

    def bending_mode(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """Small-signal bending mode about the angle ``theta`` (pressures held).

        Parameters
        ----------
        theta : array (...)
            Angle of linearisation (rad), e.g. :meth:`static_angle`.

        Returns
        -------
        omega_n : array (...) rad/s
            ``sqrt(k_eff / J)`` with ``k_eff = k1 + 3 k3 theta^2``.
        zeta : array (...)
            Damping ratio ``b / (2 sqrt(k_eff J))``.
        """
        q = self.params
        k_eff = q.k1 + 3 * q.k3 * np.asarray(theta, dtype=float) ** 2
        return np.sqrt(k_eff / q.J), q.b / (2 * np.sqrt(k_eff * q.J))

    def equilibrium(self, u, seed=None) -> EquilibriumResult:
        """Steady state under constant duties (closed form): ``[p1*, p2*, theta*, 0]``.

        Parameters
        ----------
        u : array (2,)
            PWM duties [u1, u2], in [0, 1].
        seed : None
            Unused (closed form).

        Returns
        -------
        EquilibriumResult
            ``x = [p1* (kPa), p2* (kPa), theta* (rad), 0]``, ``residual`` the largest entry of
            ``|rhs(x, u)|``; ``info`` holds ``dp`` (kPa), ``tau_p`` (s, both chambers), ``k_eff``
            (N m/rad), ``omega_n`` (rad/s), ``zeta`` and ``stable`` (True: every mode decays,
            for b > 0).
        """
        u = self._check_duty(np.asarray(u, dtype=float).reshape(-1))
        if u.shape != (2,):
            raise ValueError(f"{self.name}.equilibrium: u must be two duties [u1, u2], got {u!r}")
        p = self.steady_pressure(u)
        theta = float(stiffening_angle(self.params.a * (p[0] - p[1]), self.params.k1, self.params.k3))
        x = np.array([p[0], p[1], theta, 0.0])
        omega_n, zeta = self.bending_mode(theta)
        residual = float(np.abs(self.rhs(x, u)).max())
        info = {"dp": float(p[0] - p[1]), "tau_p": tuple(float(t) for t in self.pressure_time_constant(u)),
                "k_eff": float(self.params.k1 + 3 * self.params.k3 * theta**2), "omega_n": float(omega_n),
                "zeta": float(zeta), "stable": bool(self.params.b > 0)}
        return EquilibriumResult(x=x, converged=bool(np.isfinite(x).all()), residual=residual, info=info)

    # ------------------------------------------------------------------ simulation
    def simulate(self, u_seq, x0=None, noise_std: float = 0.0, seed=None) -> SoftTailSimulation:
        """Fixed-step RK4 simulation with zero-order hold, plus the measured angle.

        Parameters
        ----------
        u_seq : array (T, 2)
            PWM duties in [0, 1]; ``u_seq[k]`` acts on [t_k, t_{k+1}). The last row is recorded
            but not used.
        x0 : array (4,), optional
            Initial state [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)] (default rest, zeros).
        noise_std : float, default 0.0
            Standard deviation (rad) of white Gaussian noise added to the measured angle ``y``
            only (the states ``x`` stay the deterministic plant's).
        seed : int or numpy.random.Generator, optional
            Seed of the measurement noise (the same seed gives the same ``y``).

        Returns
        -------
        SoftTailSimulation
            T samples, ``x[0] = x0``, ``y = theta + noise`` (T, 1).
        """
        noise_std = float(noise_std)
        if not (noise_std >= 0 and np.isfinite(noise_std)):
            raise ValueError(f"{self.name}.simulate: noise_std must be a finite number >= 0 (rad), got {noise_std!r}")
        res = super().simulate(u_seq, x0)
        y = res.x[:, 2:3].copy()
        if noise_std > 0:
            y = y + noise_std * np.random.default_rng(seed).standard_normal(y.shape)
        fields = {f.name: getattr(res, f.name) for f in dataclasses.fields(SimulationResult)}
        return SoftTailSimulation(**fields, y=y, noise_std=noise_std)
