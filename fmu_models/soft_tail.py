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

Hardware effects (issue 27)
---------------------------
The plant above is the paper's. :class:`SoftTailHardwareParams` adds five effects of a real
tail, each off by default (then the plant is the one above to the last bit, tested), and
:meth:`SoftTail.hardware` turns them all on at the values stated here (:data:`HARDWARE_EFFECTS`,
:data:`HARDWARE_TRACKING`). With a :class:`SoftTailHardwareParams` the state grows by two
moments, appended so that ``theta`` keeps index 2 (the learned and measured state):
``x = [p1, p2, theta, omega, m_creep, m_hyst]`` (kPa, kPa, rad, rad/s, N m, N m), both extra
states 0 at rest; the parameter vector grows by the six effect parameters, appended in the
order below. Such a plant is named ``soft_tail_hardware`` (the catalogue entry, with the hardware
values of :meth:`SoftTail.hardware` as defaults, and the FMU model identifier): its FMU has the
six states and the 16 parameters with their units and ranges, so every effect can be switched
off (or set) in the FMU by its parameter; the Co-Simulation FMUs equal the native simulation bit
for bit, with the effects at the hardware values and off (tested). The tracking noise (item 5)
is not in the FMU: it is the error of the angle measurement (a video tracker's), not of the
tail, a random process whose realisation belongs to the data seed of a protocol; an FMU is
deterministic, and a master stepping it at another communication interval would draw a
different noise. A data set from the FMU adds :func:`tracking_error` to its ``theta`` output,
as :func:`anchortools.studies.softtail_protocol.simulate_protocol` does to the native plant's.

1. Wall compliance ``C_wall`` (mL/kPa): the elastomer walls swell with pressure, which adds
   to the air's compressibility: every ``C`` above becomes ``C + C_wall``. The steady
   pressures do not change; the time constant is ``tau = (C + C_wall) / (dq_out/dp +
   q_max w / p_stall)`` (``w`` the flow fraction of item 4). Hardware: 0.24 mL/kPa, the
   chambers swelling by their own 12 mL of air over 0-50 kPa (a PneuNet balloons as it bends),
   twice the air's 0.12 mL/kPa: the walls carry 2/3 of the compliance and every pressure time
   constant triples.
2. Visco-elastic creep (a standard linear solid, one Prony term, on the elastic moment): with
   ``s(theta) = k1 theta + k3 theta^3`` the relaxed (long-time) elastic moment, so that the
   static map above stays the static map::

       elastic moment  s(theta) + m_creep
       tau_c dm_creep/dt = -m_creep + tau_c g / (1 - g) s'(theta) omega

   A sudden bend meets the instantaneous stiffness ``s'/(1 - g)``; held, the overstress
   ``m_creep`` relaxes with ``tau_c``. Under a constant moment ``M`` (quasi-static, the
   bending mode settled) ``s(theta) = M - m_creep`` and ``m_creep`` decays as
   ``exp(-(1 - g) t / tau_c)``: after a step from rest the angle jumps to
   ``s^-1((1 - g) M)`` and creeps to the static angle ``s^-1(M)`` along
   ``s(theta(t)) = M (1 - g exp(-(1 - g) t / tau_c))`` (retardation time ``tau_c / (1 - g)``).
   Hardware: ``g`` = 0.25, ``tau_c`` = 5 s (silicone elastomers relax by tens of percent over
   seconds): the creep time is 6.7 s, slower than every other lag.
3. Rate-independent hysteresis (Bouc-Wen, n = 1, A = 1, beta = gamma = 1 / (2 r)) on the
   pressure moment ``v = a (p1 - p2)``: the bending is driven by ``v - m_hyst`` with::

       dm_hyst/dt = v' - (|v'| m_hyst + v' |m_hyst|) / (2 r),     v' = a (p1' - p2')

   ``dm_hyst/dv`` depends on the direction of ``v`` only, not on its rate. Moving up,
   ``m_hyst`` rises with slope 1 while negative, then approaches ``r`` as
   ``r - (r - m0) exp(-(v - v0) / r)``; moving down the mirror image (:func:`bouc_wen_branch`).
   So ``|m_hyst| < r`` and a large swing's loop has the width ``2 r`` in moment. Hardware:
   ``r`` = 6.0e-3 N m, 7.6 % of the full-duty moment ``a p*(1)`` = 0.0791 N m (the static
   angles of a large loop lie between ``s^-1(v - r)`` rising and ``s^-1(v + r)`` falling).
   Every ``m_hyst`` in (-r, r) is an equilibrium; :meth:`SoftTail.equilibrium` returns 0.
4. Pumps: the inflow of pump i is ``q_max eta_i w(u_i) (1 - p_i / p_stall)`` with
   ``eta_1 = 1``, ``eta_2`` = ``pump2_flow`` and the duty deadzone
   ``w(u) = max(u - u_dz, 0) / (1 - u_dz)``: below ``u_dz`` the motor does not turn, above it
   the duty is rescaled so that full duty still gives the full flow. The closed forms above
   hold with ``q_max u`` replaced by ``q_max eta_i w(u_i)``. Hardware: ``eta_2`` = 0.8,
   ``u_dz`` = 0.15.
5. Tracking noise (output side, like the white noise; the states and the FMU are
   deterministic, :class:`TrackingNoise`): the measured angle gets an AR(1) error of standard
   deviation ``sigma`` and correlation time ``tau_n`` (exact Ornstein-Uhlenbeck samples,
   ``e_k = phi e_(k-1) + sigma sqrt(1 - phi^2) w_k``, ``phi = exp(-dt / tau_n)``, started
   stationary, autocorrelation ``phi^k``) plus a random-walk drift of intensity ``D``
   (``d_0 = 0``, variance ``D^2 k dt``). Hardware: ``sigma`` = 0.5 deg, ``tau_n`` = 0.2 s
   (10 frames of a marker tracker), ``D`` = 0.5 deg/sqrt(s) (3.9 deg after a minute).

Explicit RK4 needs the effects' own time scales to be resolved by the sub-step ``h``: the
constructor refuses ``tau_c < h`` and, for ``r > 0``, ``r < h max|v'|`` (the hysteresis's
fastest rate ``|v'| / r`` then keeps ``|lambda h| <= 1``, RK4 is stable up to 2.8), with
``max|v'| = a (q_max (1 + eta_2) + 2 q_out(p_stall)) / (C + C_wall)``, the largest rate of
``a (p1 - p2)`` for pressures in [0, p_stall]. The hardware values pass by factors of 12
(hysteresis) and 2500 (creep).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.signal import lfilter

from .base import EquilibriumResult, SimulationResult
from .fmu_interface import Variable
from .ode import ODEPlant, make_rhs_function

__all__ = ["BOUND_TOL", "HARDWARE_EFFECTS", "HARDWARE_TRACKING", "U_MAX", "U_MIN", "SoftTail", "SoftTailHardwareParams",
           "SoftTailParams", "SoftTailSimulation", "TrackingNoise", "bouc_wen_branch", "duty_flow", "orifice_flow",
           "stiffening_angle", "tracking_error"]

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
class SoftTailHardwareParams(SoftTailParams):
    """:class:`SoftTailParams` plus the hardware effects of the module docstring, each off by
    default. A plant with these parameters has the six states
    ``[p1, p2, theta, omega, m_creep, m_hyst]``, even with every effect off.

    Parameters
    ----------
    C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3 : float
        As in :class:`SoftTailParams`.
    C_wall : float, default 0.0 (off)
        Elastomer wall compliance added to ``C``, mL/kPa, >= 0. Hardware: 0.24.
    g_creep : float, default 0.0 (off)
        Relaxing fraction of the elastic moment (standard linear solid), in [0, 0.9].
        Hardware: 0.25.
    tau_creep : float, default 5.0
        Relaxation time of the creep element, s, > 0 (used when ``g_creep > 0``). Hardware: 5.0.
    r_hyst : float, default 0.0 (off)
        Bouc-Wen hysteresis amplitude on the pressure moment, N m, >= 0. Hardware: 6.0e-3.
    pump2_flow : float, default 1.0 (off)
        Flow of pump 2 relative to pump 1, > 0. Hardware: 0.8.
    duty_deadzone : float, default 0.0 (off)
        PWM duty below which a pump gives no flow (above it rescaled to [0, 1]), in [0, 0.9].
        Hardware: 0.15.
    """

    C_wall: float = 0.0
    g_creep: float = 0.0
    tau_creep: float = 5.0
    r_hyst: float = 0.0
    pump2_flow: float = 1.0
    duty_deadzone: float = 0.0

    def __post_init__(self):
        super().__post_init__()
        for name, lo, hi, lo_open in (("C_wall", 0.0, np.inf, False), ("g_creep", 0.0, 0.9, False),
                                      ("tau_creep", 0.0, np.inf, True), ("r_hyst", 0.0, np.inf, False),
                                      ("pump2_flow", 0.0, np.inf, True), ("duty_deadzone", 0.0, 0.9, False)):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
                interval = f"{'(' if lo_open else '['}{lo}, {hi}{']' if np.isfinite(hi) else ')'}"
                raise ValueError(f"SoftTailHardwareParams.{name} must be a finite number in {interval}, "
                                 f"got {getattr(self, name)!r}")


#: The hardware values of the effects (module docstring): ``SoftTailHardwareParams(**HARDWARE_EFFECTS)``.
HARDWARE_EFFECTS = {"C_wall": 0.24, "g_creep": 0.25, "tau_creep": 5.0, "r_hyst": 6.0e-3, "pump2_flow": 0.8,
                    "duty_deadzone": 0.15}


@dataclass(frozen=True)
class TrackingNoise:
    """Coloured error and drift of the measured angle (output side, module docstring item 5).

    Parameters
    ----------
    std : float, default 0.0 (off)
        Standard deviation of the AR(1) (Ornstein-Uhlenbeck) error, rad, >= 0.
    corr_time : float, default 0.2
        Its correlation time, s, > 0.
    drift : float, default 0.0 (off)
        Random-walk intensity, rad/sqrt(s), >= 0: the drift after t seconds has the
        standard deviation ``drift sqrt(t)``.
    """

    std: float = 0.0
    corr_time: float = 0.2
    drift: float = 0.0

    def __post_init__(self):
        for name, v in (("std", self.std), ("drift", self.drift)):
            if not (float(v) >= 0 and np.isfinite(float(v))):
                raise ValueError(f"TrackingNoise.{name} must be a finite number >= 0, got {v!r}")
        if not (float(self.corr_time) > 0 and np.isfinite(float(self.corr_time))):
            raise ValueError(f"TrackingNoise.corr_time must be a finite number > 0 (s), got {self.corr_time!r}")


#: The hardware tracking noise: 0.5 deg AR(1) error over 0.2 s, 0.5 deg/sqrt(s) drift.
HARDWARE_TRACKING = TrackingNoise(std=float(np.deg2rad(0.5)), corr_time=0.2, drift=float(np.deg2rad(0.5)))


def tracking_error(tracking: TrackingNoise, shape, dt: float, rng: np.random.Generator) -> np.ndarray:
    """Samples of the tracking error: AR(1) error plus random-walk drift, time along the last axis.

    Parameters
    ----------
    tracking : TrackingNoise
    shape : tuple of int
        ``(..., T)``: independent series along the leading axes, T samples ``dt`` apart.
    dt : float
        Sample period (s).
    rng : numpy.random.Generator
        Draws the AR(1) innovations first, then the drift increments (each only if on).

    Returns
    -------
    array of ``shape``, rad
        ``e + d``: ``e`` stationary AR(1) (``e_0 ~ N(0, std^2)``, ``e_k = phi e_(k-1) +
        std sqrt(1 - phi^2) w_k``, ``phi = exp(-dt / corr_time)``), ``d_0 = 0``,
        ``d_k = d_(k-1) + drift sqrt(dt) w'_k``.
    """
    shape = tuple(int(n) for n in np.atleast_1d(shape))
    out = np.zeros(shape)
    if tracking.std > 0:
        phi = np.exp(-dt / tracking.corr_time)
        w = rng.standard_normal(shape)
        drive = tracking.std * np.sqrt(1 - phi**2) * w
        drive[..., 0] = tracking.std * w[..., 0]  # stationary start
        out += lfilter([1.0], [1.0, -phi], drive, axis=-1)  # e_k = phi e_(k-1) + drive_k
    if tracking.drift > 0:
        steps = tracking.drift * np.sqrt(dt) * rng.standard_normal(shape[:-1] + (shape[-1] - 1,))
        out[..., 1:] += np.cumsum(steps, axis=-1)
    return out


@dataclass(frozen=True)
class SoftTailSimulation(SimulationResult):
    """Outcome of :meth:`SoftTail.simulate`: a :class:`~fmu_models.base.SimulationResult` plus
    the measured angle.

    Parameters
    ----------
    x : array (T, n_x)
        True states [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)] (n_x = 4), plus
        [m_creep (N m), m_hyst (N m)] with hardware parameters (n_x = 6); NaN from the first failed sample.
    u : array (T, 2)
        The PWM duties applied (u[k] acts from t_k to t_{k+1}).
    converged : bool array (T,)
        Per-sample success flag.
    residual : array (T,)
        Zeros (explicit RK4).
    dt : float
        Sample period (s).
    y : array (T, 1)
        Measured bending angle (rad): ``theta`` plus the measurement noise and the tracking
        error (equal to ``x[:, 2:3]`` without them); NaN where ``x`` is.
    noise_std : float
        Standard deviation (rad) of the Gaussian measurement noise in ``y`` (0: none).
    tracking : TrackingNoise or None
        The plant's tracking error in ``y`` (None: none).
    """

    y: np.ndarray | None = None
    noise_std: float = 0.0
    tracking: TrackingNoise | None = None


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


def duty_flow(u, deadzone):
    """Flow fraction ``max(u - deadzone, 0) / (1 - deadzone)`` of a pump under the PWM duty ``u``
    (equal to ``u`` when ``deadzone = 0``); works on NumPy arrays and CasADi symbols.

    Parameters
    ----------
    u : array or casadi.SX
        PWM duty (-), in [0, 1].
    deadzone : float or casadi.SX
        Duty below which the pump gives no flow (-), in [0, 0.9].

    Returns
    -------
    Same type as ``u``
        Fraction of the full-duty flow (-), in [0, 1].
    """
    if isinstance(u, (ca.SX, ca.MX)) or isinstance(deadzone, (ca.SX, ca.MX)):
        return ca.fmax(u - deadzone, 0) / (1 - deadzone)
    return np.maximum(np.asarray(u, dtype=float) - deadzone, 0.0) / (1 - deadzone)


def bouc_wen_branch(v, v0, m0, r: float):
    """The hysteretic moment after the pressure moment moved monotonically from ``v0`` to ``v``
    (closed form of ``dm/dv`` of module docstring item 3).

    Rising (``v >= v0``): slope 1 while ``m < 0``, then ``m = r - (r - m_a) exp(-(v - v_a) / r)``
    from the point ``(v_a, m_a)`` where it turned non-negative; falling: the mirror image.

    Parameters
    ----------
    v : array
        Pressure moment ``a (p1 - p2)`` (N m), all on one side of ``v0``.
    v0 : float
        Moment (N m) where the branch starts (a reversal point).
    m0 : float
        Hysteretic moment there (N m), in (-r, r).
    r : float
        Bouc-Wen amplitude (N m), > 0.

    Returns
    -------
    array of the shape of ``v``, N m
    """
    v = np.asarray(v, dtype=float)
    sign = 1.0 if np.all(v >= v0) else -1.0  # direction of travel
    if sign < 0 and not np.all(v <= v0):
        raise ValueError("bouc_wen_branch: v must lie on one side of v0")
    # in the travel direction: sign * m rises with slope 1 up to 0, then saturates towards r
    dv, m = sign * (v - v0), sign * m0
    linear = np.minimum(dv, max(-m, 0.0))  # the slope-1 part, until m reaches 0
    m_a = m + linear
    out = np.where(m_a < 0, m_a, r - (r - m_a) * np.exp(-(dv - linear) / r))
    return sign * out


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
    params : SoftTailParams or SoftTailHardwareParams, default SoftTailParams()
        Physical parameters (chosen in the module docstring). With
        :class:`SoftTailHardwareParams` the hardware effects are modelled and the state is
        ``[p1, p2, theta, omega, m_creep (N m), m_hyst (N m)]``.
    dt : float, default 0.02
        Sample period (s).
    n_substeps : int, default 10
        RK4 sub-steps per sample period.
    tracking : TrackingNoise, optional
        Coloured error and drift added to the measured angle ``y`` of :meth:`simulate`
        (default none).

    Notes
    -----
    Parameter vector order: ``(C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3)``, then with
    hardware parameters ``(C_wall, g_creep, tau_creep, r_hyst, pump2_flow, duty_deadzone)``;
    the plant's :attr:`name` is then :attr:`hardware_name` (``"soft_tail_hardware"``).
    Inputs outside [0, 1] by more than :data:`BOUND_TOL` are refused (``ValueError`` natively,
    status Error in the FMU); NaN inputs make the samples from there on fail, as in the other
    ODE plants.
    """

    name = "soft_tail"
    #: The name of the six-state model (hardware parameters): its catalogue entry and FMU model identifier.
    hardware_name = "soft_tail_hardware"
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
        Variable("C", description="chamber compliance (mL/kPa)", min=0.0, min_open=True, unit="ml/kPa"),
        Variable("q_max", description="pump free-flow rate at full duty (mL/s)", min=0.0, min_open=True,
                 unit="ml/s"),
        Variable("p_stall", description="pump stall pressure (kPa)", min=0.0, min_open=True, unit="kPa"),
        Variable("c_v", description="vent orifice coefficient (mL/(s kPa^0.5))", min=0.0, min_open=True,
                 unit="ml/(s.kPa0.5)"),
        Variable("p_eps", description="smoothing pressure of the orifice law (kPa)", min=0.0, min_open=True,
                 unit="kPa"),
        Variable("a", description="bending moment per pressure difference (N m/kPa)", min=0.0, min_open=True,
                 unit="N.m/kPa"),
        Variable("J", description="bending moment of inertia (kg m^2)", min=0.0, min_open=True, unit="kg.m2"),
        Variable("b", description="viscous bending damping (N m s/rad)", min=0.0, unit="N.m.s/rad"),
        Variable("k1", description="linear elastomer stiffness (N m/rad)", min=0.0, min_open=True, unit="N.m/rad"),
        Variable("k3", description="cubic elastomer stiffness (N m/rad^3)", min=0.0, unit="N.m/rad3"),
        Variable("C_wall", description="elastomer wall compliance added to C (mL/kPa); 0: off", min=0.0,
                 unit="ml/kPa"),
        Variable("g_creep", description="relaxing fraction of the elastic moment (-), in [0, 0.9]; 0: off", min=0.0,
                 max=0.9, unit="1"),
        Variable("tau_creep", description="relaxation time of the creep (s)", min=0.0, min_open=True, unit="s"),
        Variable("r_hyst", description="Bouc-Wen hysteresis amplitude on the pressure moment (N m); 0: off", min=0.0,
                 unit="N.m"),
        Variable("pump2_flow", description="flow of pump 2 relative to pump 1 (-); 1: off", min=0.0, min_open=True,
                 unit="1"),
        Variable("duty_deadzone", description="PWM duty below which a pump gives no flow (-), in [0, 0.9]; 0: off",
                 min=0.0, max=0.9, unit="1"),
    )
    #: The two states the hardware effects add (appended after omega).
    hardware_state_names = ("m_creep", "m_hyst")
    hardware_state_descriptions = ("visco-elastic overstress added to the elastic moment (N m)",
                                   "Bouc-Wen hysteretic moment subtracted from a (p1 - p2) (N m)")

    def __init__(self, params=None, dt: float = 0.02, n_substeps: int = 10, tracking: TrackingNoise | None = None):
        super().__init__(params, dt=dt, n_substeps=n_substeps)
        if tracking is not None and not isinstance(tracking, TrackingNoise):
            raise TypeError(f"SoftTail tracking must be a TrackingNoise, got {type(tracking).__name__}")
        self.tracking = tracking
        #: True with :class:`SoftTailHardwareParams`: the six-state model of the hardware effects.
        self.has_hardware_effects = isinstance(self.params, SoftTailHardwareParams)
        # the effect values, off for the paper's plant (the closed forms read them either way)
        self._fx = (self.params if self.has_hardware_effects
                    else SoftTailHardwareParams(**dataclasses.asdict(self.params)))
        if self.has_hardware_effects:
            self.name = self.hardware_name
            # the FMU's default stop time bounds how long `anchortools learn` waits for a constant
            # input to settle: nine retardation times of the creep, at least the tail's 10 s
            creep = self.params.tau_creep / (1 - self.params.g_creep) if self.params.g_creep > 0 else 0.0
            self.reference_stop_time = max(type(self).reference_stop_time, float(np.ceil(9 * creep)))
            self.n_x = 6
            self.state_names = type(self).state_names + self.hardware_state_names
            self.state_units = type(self).state_units + ("N.m", "N.m")
            self.state_descriptions = type(self).state_descriptions + self.hardware_state_descriptions
            self.default_x0 = type(self).default_x0 + (0.0, 0.0)
            self._check_resolved()

    @classmethod
    def hardware(cls, dt: float = 0.02, n_substeps: int = 10) -> SoftTail:
        """The tail with every hardware effect on (:data:`HARDWARE_EFFECTS`,
        :data:`HARDWARE_TRACKING`, module docstring) and the paper's other parameters.

        Parameters
        ----------
        dt : float, default=0.02
            Sample period (s).
        n_substeps : int, default=10
            RK4 steps per sample.
        """
        return cls(SoftTailHardwareParams(**HARDWARE_EFFECTS), dt=dt, n_substeps=n_substeps, tracking=HARDWARE_TRACKING)

    def _check_resolved(self):
        """Refuse effect time scales the RK4 sub-step cannot resolve (module docstring)."""
        q, h = self.params, self.dt / self.n_substeps
        if q.tau_creep < h:
            raise ValueError(f"{self.name}: tau_creep = {q.tau_creep!r} s is shorter than the RK4 sub-step {h!r} s")
        q_vent = float(orifice_flow(q.p_stall, q.c_v, q.p_eps))
        v_rate = q.a * (q.q_max * (1 + q.pump2_flow) + 2 * q_vent) / (q.C + q.C_wall)  # max |v'|, N m/s
        if 0 < q.r_hyst < h * v_rate:
            raise ValueError(f"{self.name}: r_hyst = {q.r_hyst!r} N m is below {h * v_rate:.3g} N m, the change of "
                             f"a (p1 - p2) over one RK4 sub-step at its fastest (module docstring)")

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self.params))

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

    @staticmethod
    def rhs_expr_hardware(x, u, p):
        """:meth:`rhs_expr` with the hardware effects (module docstring); with every effect off
        its first four entries are :meth:`rhs_expr`'s, bit for bit.

        Parameters
        ----------
        x : casadi.SX (6 x 1)
            State [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s), m_creep (N m), m_hyst (N m)].
        u : casadi.SX (2 x 1)
            PWM duties [u1, u2] (-).
        p : casadi.SX (16 x 1)
            Parameters ``(C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3, C_wall, g_creep,
            tau_creep, r_hyst, pump2_flow, duty_deadzone)``.

        Returns
        -------
        casadi.SX (6 x 1)
            ``[kPa/s, kPa/s, rad/s, rad/s^2, N m/s, N m/s]``.
        """
        C, q_max, p_stall, c_v, p_eps, a, J, b, k1, k3 = (p[i] for i in range(10))
        C_wall, g, tau_c, r, eta2, u_dz = (p[i] for i in range(10, 16))
        flow = (q_max * duty_flow(u[0], u_dz), (q_max * eta2) * duty_flow(u[1], u_dz))
        dp = [(flow[i] * (1 - x[i] / p_stall) - orifice_flow(x[i], c_v, p_eps)) / (C + C_wall) for i in range(2)]
        theta, omega, m_creep, m_hyst = x[2], x[3], x[4], x[5]
        domega = (a * (x[0] - x[1]) - m_hyst - b * omega - k1 * theta - k3 * theta**3 - m_creep) / J
        dm_creep = -m_creep / tau_c + g / (1 - g) * (k1 + 3 * k3 * theta**2) * omega
        dv = a * (dp[0] - dp[1])
        dm_hyst = ca.if_else(r > 0, dv - (ca.fabs(dv) * m_hyst + dv * ca.fabs(m_hyst)) / (2 * r), 0)
        return ca.vertcat(dp[0], dp[1], omega, domega, dm_creep, dm_hyst)

    def rhs_function(self) -> ca.Function:
        """CasADi Function ``rhs(x, u, params) -> xdot``: :meth:`rhs_expr`, or
        :meth:`rhs_expr_hardware` with hardware parameters."""
        if self._rhs is None and self.has_hardware_effects:
            self._rhs = make_rhs_function(self.rhs_expr_hardware, self.n_x, self.n_u, len(self.param_names),
                                          name=f"{self.name}_rhs")
        return super().rhs_function()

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
        x : array (N, n_x)
            States [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)] (+ [m_creep, m_hyst] (N m)
            with hardware parameters).
        u : array (N, 2)
            PWM duties.

        Returns
        -------
        array (N, n_x)
            The states one sample period later.
        """
        return super().one_step(x, self._check_bounds(np.asarray(u, dtype=float), "u"))

    # ------------------------------------------------------------------ closed forms
    def _flow_fraction(self, u, pump: int) -> np.ndarray:
        """``eta_pump w(u)``: the pump's flow relative to ``q_max`` under duty ``u`` (module
        docstring item 4; ``u`` itself for the paper's plant)."""
        if pump not in (1, 2):
            raise ValueError(f"{self.name}: pump must be 1 or 2, got {pump!r}")
        eta = 1.0 if pump == 1 else self._fx.pump2_flow
        return eta * duty_flow(u, self._fx.duty_deadzone)

    def steady_pressure(self, u, pump: int = 1) -> np.ndarray:
        """Chamber pressure where pump inflow equals vent outflow under a constant duty (closed form).

        Parameters
        ----------
        u : array (...)
            PWM duty of one pump, in [0, 1].
        pump : {1, 2}, default 1
            Which pump (they differ with hardware ``pump2_flow``).

        Returns
        -------
        array (...) kPa
            ``p = r (r + 2 sqrt(p_eps))``, ``r`` the non-negative root of
            ``A r^2 + (c_v + 2 sqrt(p_eps) A) r - q_max w = 0``, ``A = q_max w / p_stall``
            (written as ``2 q_max w / (B + sqrt(B^2 + 4 A q_max w))``, exact at ``w = 0``);
            ``w = u`` for the paper's plant, ``eta_pump max(u - u_dz, 0) / (1 - u_dz)`` with
            hardware parameters.
        """
        u = self._check_bounds(np.asarray(u, dtype=float), "u")
        w = self._flow_fraction(u, pump)
        q = self.params
        A = q.q_max * w / q.p_stall
        B = q.c_v + 2 * np.sqrt(q.p_eps) * A
        r = 2 * q.q_max * w / (B + np.sqrt(B * B + 4 * A * q.q_max * w))
        return r * (r + 2 * np.sqrt(q.p_eps))

    def pressure_time_constant(self, u, pump: int = 1) -> np.ndarray:
        """Small-signal time constant of a chamber at its steady pressure under duty ``u``.

        Parameters
        ----------
        u : array (...)
            PWM duty, in [0, 1].
        pump : {1, 2}, default 1
            Which pump.

        Returns
        -------
        array (...) s
            ``tau = (C + C_wall) / (c_v / (2 sqrt(p + p_eps)) + q_max w / p_stall)`` at ``p`` =
            :meth:`steady_pressure` (``C_wall = 0``, ``w = u`` for the paper's plant).
        """
        u = self._check_bounds(np.asarray(u, dtype=float), "u")
        q = self.params
        p = self.steady_pressure(u, pump)
        w = self._flow_fraction(u, pump)
        return (q.C + self._fx.C_wall) / (q.c_v / (2 * np.sqrt(p + q.p_eps)) + q.q_max * w / q.p_stall)

    def static_angle(self, u, m_hyst=0.0) -> np.ndarray:
        """Static PWM -> angle map: the steady bending angle under constant duties.

        Parameters
        ----------
        u : array (..., 2)
            PWM duties [u1, u2], in [0, 1].
        m_hyst : float or array (...), default 0.0
            Hysteretic moment held (N m), in (-r_hyst, r_hyst) (hardware parameters only).

        Returns
        -------
        array (...) rad
            The root of ``k1 theta + k3 theta^3 = a (p1 - p2) - m_hyst`` at the steady pressures
            (the relaxed angle: the creep overstress is 0 at rest).
        """
        u = self._check_duty(u)
        m_hyst = np.asarray(m_hyst, dtype=float)
        if np.any(m_hyst != 0) and not np.all(np.abs(m_hyst) < self._fx.r_hyst):
            raise ValueError(f"{self.name}.static_angle: m_hyst must lie in (-r_hyst, r_hyst) = "
                             f"(-{self._fx.r_hyst!r}, {self._fx.r_hyst!r}) N m, got {m_hyst!r}")
        dp = self.steady_pressure(u[..., 0], 1) - self.steady_pressure(u[..., 1], 2)
        moment = self.params.a * dp if not np.any(m_hyst) else self.params.a * dp - m_hyst
        return stiffening_angle(moment, self.params.k1, self.params.k3)

    @property
    def bending_envelope(self) -> float:
        """Largest static bending angle (rad): :meth:`static_angle` at ``u = [1, 0]`` (the envelope
        is symmetric, ``-bending_envelope`` at ``[0, 1]``, unless ``pump2_flow`` < 1)."""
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
            ``x = [p1* (kPa), p2* (kPa), theta* (rad), 0]``, with hardware parameters followed by
            ``m_creep = 0`` and ``m_hyst = 0`` (every ``m_hyst`` in (-r_hyst, r_hyst) is an
            equilibrium too, at the angle ``static_angle(u, m_hyst)``); ``residual`` the largest
            entry of ``|rhs(x, u)|``; ``info`` holds ``dp`` (kPa), ``tau_p`` (s, both chambers),
            ``k_eff`` (N m/rad), ``omega_n`` (rad/s), ``zeta`` (the creep-free bending mode,
            :meth:`bending_mode`) and ``stable`` (True: every mode decays, for b > 0).
        """
        u = self._check_duty(np.asarray(u, dtype=float).reshape(-1))
        if u.shape != (2,):
            raise ValueError(f"{self.name}.equilibrium: u must be two duties [u1, u2], got {u!r}")
        p = np.array([self.steady_pressure(u[0], 1), self.steady_pressure(u[1], 2)])
        theta = float(stiffening_angle(self.params.a * (p[0] - p[1]), self.params.k1, self.params.k3))
        x = np.array([p[0], p[1], theta, 0.0] + [0.0] * (self.n_x - 4))
        omega_n, zeta = self.bending_mode(theta)
        residual = float(np.abs(self.rhs(x, u)).max())
        tau_p = (self.pressure_time_constant(u[0], 1), self.pressure_time_constant(u[1], 2))
        info = {"dp": float(p[0] - p[1]), "tau_p": tuple(float(t) for t in tau_p),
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
        x0 : array (n_x,), optional
            Initial state [p1 (kPa), p2 (kPa), theta (rad), omega (rad/s)], with hardware
            parameters followed by [m_creep (N m), m_hyst (N m)] (default rest, zeros).
        noise_std : float, default 0.0
            Standard deviation (rad) of white Gaussian noise added to the measured angle ``y``
            only (the states ``x`` stay the deterministic plant's).
        seed : int or numpy.random.Generator, optional
            Seed of the measurement noise and the tracking error (the same seed gives the same
            ``y``; the white noise is drawn first).

        Returns
        -------
        SoftTailSimulation
            T samples, ``x[0] = x0``, ``y = theta + noise + tracking error`` (T, 1).
        """
        noise_std = float(noise_std)
        if not (noise_std >= 0 and np.isfinite(noise_std)):
            raise ValueError(f"{self.name}.simulate: noise_std must be a finite number >= 0 (rad), got {noise_std!r}")
        res = super().simulate(u_seq, x0)
        y = res.x[:, 2:3].copy()
        rng = np.random.default_rng(seed)
        if noise_std > 0:
            y = y + noise_std * rng.standard_normal(y.shape)
        if self.tracking is not None:
            y = y + tracking_error(self.tracking, (len(y),), self.dt, rng)[:, None]
        fields = {f.name: getattr(res, f.name) for f in dataclasses.fields(SimulationResult)}
        return SoftTailSimulation(**fields, y=y, noise_std=noise_std, tracking=self.tracking)
