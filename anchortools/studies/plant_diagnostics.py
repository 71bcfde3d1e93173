"""Predictor-independent diagnostics of a plant and of its data: how dynamic is the motion?

Everything here looks only at the plant (or at any rollout callable) and at the data, never at
a fitted predictor's *score*, so the arm regimes of :mod:`anchortools.studies.regimes` can be chosen by
these quantities before any predictor is fitted. The frequency response and the step-response
mode take any rollout callable, so the same functions later serve the true plant
(:func:`plant_rollout`) and every fitted predictor (``predictor.rollout``).

Conventions
    A rollout callable maps ``x0 (n, n_x)`` and ``u (n, T, n_u)`` to ``x (n, T + 1, n_x)``
    (``x[:, k + 1]`` is the state after ``u[:, k]`` was held for one sample period ``dt``), the
    :class:`anchortools.core.estimator.Predictor` contract. An *output* maps states ``(..., n_x)``
    to ``(..., n_y)``; the default is the rod's tip position (m, base frame) of
    :meth:`fmu_models.layout.StateLayout.cosserat`. Units: SI, except the errors in cm and the
    phases in degrees.

Estimators
    * :func:`fit_damped_modes` -- matrix pencil (Hua & Sarkar 1990): the sampled signal is a
      sum of damped complex exponentials ``sum_i a_i z_i^k``; the poles ``z_i`` are the
      eigenvalues of the shifted pencil of the signal's Hankel matrix truncated to its ``M``
      dominant singular values, the amplitudes a linear least-squares fit. A pole gives the
      continuous-time ``s = ln(z) / dt``, frequency ``|Im s| / (2 pi)`` and damping ratio
      ``-Re s / |s|``. Exact (to rounding) for a noise-free sum of ``M`` exponentials.
    * :func:`step_response_mode` -- from rest at ``u0``, one tendon is stepped by a small
      ``step``; the output is projected on its principal direction of motion (first right
      singular vector of the deviation) and the oscillatory pole of largest amplitude of that
      scalar free response is the first bending mode (the constant offset is a pole at z = 1 and
      is ignored, higher modes have smaller amplitude and larger damping).
    * :func:`frequency_response` -- one trajectory per drive frequency ``f``,
      ``u = u0 + a sin(2 pi f t_k)`` on one tendon; after discarding ``transient`` seconds, the
      output coordinate is fitted by least squares with ``c + A sin(2 pi f t_k) + B cos(2 pi f t_k)``;
      gain ``sqrt(A^2 + B^2) / a``, phase ``atan2(B, A)`` (output relative to input, both at the
      sample times ``t_k``, so a zero-order-held linear system gives exactly its discrete
      transfer function ``G(e^{i 2 pi f dt})``).
    * :func:`beam_first_mode` -- the Euler-Bernoulli cantilever's first mode
      ``f_1 = 1.8751^2 / (2 pi) sqrt(EI / (rho A L^4))``; the Kelvin-Voigt bending damping
      ``B = damping_time * EI`` gives ``zeta = pi f_1 damping_time``; :func:`bdf_alpha_mode`
      maps it through the BDF-alpha time discretisation of the rod (the principal root of
      ``(s - c0) z^2 - (c1 + d1 s) z - c2 = 0``, rod notes C5'), the value a sampled rollout of
      the arm at ``dt`` should show at zero input (gravity and tendon loads aside).
    * :func:`quasi_static_error` -- backbone RMSE (cm, :func:`anchortools.core.metrics.backbone_rmse`)
      between the data's states ``x_k`` and the exact static equilibria ``plant.equilibrium(u_k)``
      at each sample's own input ``u_k`` (the command held from ``t_k``); equilibria are
      warm-started along each trajectory. It is the error of a perfect static anchor.
    * :func:`arm_statics` -- gravity sag of the unactuated arm, tendon tensions and peak bending
      strain at the extreme inputs of the box, and a material statement.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from fmu_models.layout import StateLayout

from anchortools.core.metrics import backbone_rmse, tip_rmse

__all__ = [
    "ArmStatics",
    "FrequencyResponse",
    "Mode",
    "QuasiStaticError",
    "arm_statics",
    "bdf_alpha_mode",
    "beam_first_mode",
    "extreme_inputs",
    "fit_damped_modes",
    "frequency_response",
    "gravity_sag_cm",
    "plant_first_mode",
    "plant_rollout",
    "quasi_static_error",
    "step_response_mode",
]


# ---------------------------------------------------------------------------- modes
@dataclass(frozen=True)
class Mode:
    """A damped mode: ``frequency`` (Hz, damped, ``|Im s| / 2 pi``), ``damping_ratio``
    (``-Re s / |s|``) and ``amplitude`` (of the signal it was fitted on, its units; NaN if not
    from a fit).

    Parameters
    ----------
    frequency : float
        Hz.
    damping_ratio : float
        Dimensionless.
    amplitude : float, default nan
        Peak amplitude of the mode in the fitted signal.
    """

    frequency: float
    damping_ratio: float
    amplitude: float = float("nan")

    @property
    def pole(self) -> complex:
        """Continuous-time pole ``s`` (1/s) with positive imaginary part."""
        wd = 2 * math.pi * self.frequency
        z = self.damping_ratio
        wn = wd / math.sqrt(max(1 - z * z, 1e-300))
        return complex(-z * wn, wd)

    def to_dict(self) -> dict:
        return asdict(self)


def fit_damped_modes(y, dt: float, order: int | None = None, rtol: float = 1e-6, max_order: int = 12) -> list[Mode]:
    """Oscillatory modes of a sampled signal by the matrix-pencil method (see the module docstring).

    Parameters
    ----------
    y : array (N,)
        Samples ``y_k = y(k dt)``, real, N >= 8.
    dt : float
        Sample period (s).
    order : int, optional
        Number of exponentials M (a damped oscillation counts 2, a constant 1); default: the
        number of singular values of the Hankel matrix above ``rtol`` times the largest, at most
        ``max_order``.
    rtol, max_order : float, int
        See ``order``.

    Returns
    -------
    list of Mode
        One per complex-conjugate pole pair (real poles, e.g. an offset or a creeping decay,
        are left out), sorted by decreasing amplitude; ``amplitude`` is the peak ``2 |a_i|``.
    """
    y = np.asarray(y, dtype=float).reshape(-1)
    N = y.size
    if N < 8 or not np.isfinite(y).all():
        raise ValueError(f"fit_damped_modes needs at least 8 finite samples, got {N} (finite: {np.isfinite(y).all()})")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"fit_damped_modes: dt must be > 0 s, got {dt!r}")
    L = N // 3
    H = np.lib.stride_tricks.sliding_window_view(y, L + 1)  # (N - L, L + 1)
    _, s, Vh = np.linalg.svd(H, full_matrices=False)
    if order is None:
        order = int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0
        order = min(max(order, 1), max_order)
    M = int(order)
    if not 1 <= M <= L:
        raise ValueError(f"fit_damped_modes: order must be in [1, {L}], got {order!r}")
    V = Vh[:M].conj().T  # (L + 1, M)
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    Z = z[None, :] ** np.arange(N)[:, None]
    a = np.linalg.lstsq(Z, y.astype(complex), rcond=None)[0]
    modes = []
    for zi, ai in zip(z, a):
        if zi.imag <= 1e-12 or abs(zi) == 0:
            continue  # real pole, or the conjugate partner of one already taken
        sp = np.log(zi) / dt
        modes.append(Mode(float(abs(sp.imag) / (2 * math.pi)), float(-sp.real / abs(sp)), float(2 * abs(ai))))
    return sorted(modes, key=lambda m: -m.amplitude)


def _default_output(x):
    x = np.asarray(x, dtype=float)
    return StateLayout.cosserat(6).tip_position(x)


def step_response_mode(rollout, x0, u0, dt: float, *, step: float = 5e-4, tendon: int = 0, duration: float = 6.0,
                       output=None, order: int | None = None) -> Mode:
    """First (dominant) damped mode of the response to a small step on one tendon.

    From ``x0`` (rest at ``u0``) the input is ``u0`` for the first sample and ``u0 + step e_tendon``
    after; the output from sample 2 on (the free response under the new constant input) is
    projected on its principal direction and fitted by :func:`fit_damped_modes`.

    Parameters
    ----------
    rollout : callable
        ``rollout(x0 (n, n_x), u (n, T, n_u)) -> (n, T + 1, n_x)``.
    x0 : array (n_x,)
        Rest state at ``u0`` (e.g. ``plant.equilibrium(u0).x``).
    u0 : array (n_u,)
        Operating input (m).
    dt : float
        Sample period (s).
    step : float, default 5e-4
        Step height (m); small, so the response is linear about ``u0``.
    tendon : int, default 0
        Index of the stepped input.
    duration : float, default 6.0
        Length of the response (s).
    output : callable, optional
        States ``(..., n_x)`` to outputs ``(..., n_y)``; default the rod's tip position.
    order : int, optional
        Matrix-pencil order (see :func:`fit_damped_modes`).

    Returns
    -------
    Mode
        The oscillatory mode of largest amplitude (amplitude in output units, m for the tip).

    Raises
    ------
    ValueError
        If the response is not finite or has no oscillatory mode.
    """
    output = _default_output if output is None else output
    u0 = np.asarray(u0, dtype=float).reshape(-1)
    T = round(duration / dt) + 1
    u = np.repeat(u0[None, None, :], T, axis=1)
    u[0, 1:, int(tendon)] += step
    x = np.asarray(rollout(np.asarray(x0, dtype=float).reshape(1, -1), u))[0]
    y = np.asarray(output(x[2:]), dtype=float).reshape(x.shape[0] - 2, -1)
    if not np.isfinite(y).all():
        raise ValueError("step_response_mode: the step response is not finite")
    dev = y - y[-1]
    _, _, Vh = np.linalg.svd(dev - dev.mean(axis=0), full_matrices=False)
    modes = fit_damped_modes(y @ Vh[0], dt, order=order)
    if not modes:
        raise ValueError("step_response_mode: the step response has no oscillatory mode")
    return modes[0]


def plant_first_mode(plant, u0, *, step: float = 5e-4, tendon: int = 0, duration: float = 6.0, output=None) -> Mode:
    """:func:`step_response_mode` of a plant about its rest state at ``u0``.

    Parameters
    ----------
    plant : fmu_models.base.Plant
        Needs ``equilibrium``, ``simulate`` and ``dt``.
    u0 : array (n_u,)
        Operating input (m).
    step, tendon, duration, output
        As in :func:`step_response_mode`.

    Returns
    -------
    Mode
    """
    eq = plant.equilibrium(np.asarray(u0, dtype=float))
    if not eq.converged:
        raise ValueError(f"plant_first_mode: the equilibrium at u0 = {np.asarray(u0).tolist()} did not converge")
    return step_response_mode(plant_rollout(plant), eq.x, u0, plant.dt, step=step, tendon=tendon,
                              duration=duration, output=output)


def beam_first_mode(params) -> Mode:
    """First bending mode of the Euler-Bernoulli cantilever with the rod's section and density.

    ``f_1 = 1.8751^2 / (2 pi) sqrt(EI / (rho A L^4))`` (undamped), ``zeta = pi f_1 damping_time``
    (Kelvin-Voigt ``B_bt = damping_time EI``: ``s^2 + damping_time w^2 s + w^2 = 0``); the
    returned frequency is the damped one, ``f_1 sqrt(1 - zeta^2)``. No gravity, no tendons.

    Parameters
    ----------
    params : fmu_models.rod.ContinuumArmParams

    Returns
    -------
    Mode
    """
    wn = 1.8751040687**2 * math.sqrt(params.EI / (params.density * params.area * params.length**4))
    zeta = 0.5 * params.damping_time * wn
    return Mode(wn * math.sqrt(max(1 - zeta**2, 0.0)) / (2 * math.pi), zeta)


def bdf_alpha_mode(mode: Mode, dt: float, alpha: float) -> Mode:
    """The mode a BDF-alpha discretisation at step ``dt`` shows for the continuous ``mode``.

    The principal root ``z`` of ``(s - c0) z^2 - (c1 + d1 s) z - c2 = 0`` (``s`` the
    continuous pole, ``c0 = (1.5 + alpha) / (dt (1 + alpha))``, ``c1 = -2 / dt``,
    ``c2 = (0.5 + alpha) / (dt (1 + alpha))``, ``d1 = alpha / (1 + alpha)``), read back as
    ``s_num = ln(z) / dt``.

    Parameters
    ----------
    mode : Mode
        Continuous-time mode.
    dt : float
        Time step (s).
    alpha : float
        BDF-alpha parameter in [-0.5, 0].

    Returns
    -------
    Mode
    """
    s = mode.pole
    c0 = (1.5 + alpha) / (dt * (1 + alpha))
    c1 = -2.0 / dt
    c2 = (0.5 + alpha) / (dt * (1 + alpha))
    d1 = alpha / (1 + alpha)
    roots = np.roots([s - c0, -(c1 + d1 * s), -c2])
    z = roots[np.argmin(np.abs(np.log(roots) / dt - s))]
    sn = np.log(z) / dt
    return Mode(float(abs(sn.imag) / (2 * math.pi)), float(-sn.real / abs(sn)))


# ---------------------------------------------------------------------------- rollouts of a plant
def plant_rollout(plant, *, rtol: float = 1e-6, atol: float = 1e-6):
    """A rollout callable (``x0 (n, n_x), u (n, T, n_u) -> (n, T + 1, n_x)``) of a plant's ``simulate``.

    A plant simulation starts at rest: trajectory ``i`` is ``plant.simulate`` of ``u[i]`` (its
    last command repeated once, unused), which starts at ``plant.equilibrium(u[i, 0])``; ``x0[i]``
    must be that rest state (checked to ``rtol``/``atol``, ValueError otherwise). A failed sample
    and all later ones are NaN, as in a predictor rollout.

    Parameters
    ----------
    plant : fmu_models.base.Plant
    rtol, atol : float
        Tolerances of the check of ``x0`` against the plant's rest state.

    Returns
    -------
    callable
    """

    def rollout(x0, u):
        x0 = np.asarray(x0, dtype=float)
        u = np.asarray(u, dtype=float)
        if u.ndim != 3 or x0.shape != (u.shape[0], plant.n_x):
            raise ValueError(f"plant rollout: expected x0 (n, {plant.n_x}) and u (n, T, n_u), got {x0.shape}, {u.shape}")
        out = np.full((u.shape[0], u.shape[1] + 1, plant.n_x), np.nan)
        for i in range(u.shape[0]):
            res = plant.simulate(np.concatenate([u[i], u[i, -1:]], axis=0))
            x = np.asarray(res.x, dtype=float)
            if not np.allclose(x[0], x0[i], rtol=rtol, atol=atol):
                raise ValueError("plant rollout: a plant simulation starts at rest at u[:, 0]; x0 must be "
                                 "plant.equilibrium(u[i, 0]).x")
            bad = ~np.asarray(res.converged, dtype=bool) | ~np.isfinite(x).all(axis=1)
            if bad.any():
                x[int(np.argmax(bad)):] = np.nan
            out[i] = x
        return out

    return rollout


# ---------------------------------------------------------------------------- frequency response
@dataclass(frozen=True)
class FrequencyResponse:
    """Gain and phase of one output coordinate against a sinusoidal input.

    Parameters
    ----------
    frequency : array (n_f,)
        Drive frequencies (Hz).
    gain : array (n_f,)
        Output amplitude / input amplitude (output units per input unit: m/m for the tip).
    phase : array (n_f,)
        Output phase minus input phase (degrees, in (-180, 180]; ``numpy.unwrap`` for a plot).
    offset : array (n_f,)
        Fitted mean of the output.
    residual : array (n_f,)
        RMS of the fit residual relative to the fitted output amplitude (harmonics,
        transient left-overs, nonlinearity); NaN where the rollout failed.
    amplitude : float
        Input amplitude (m).
    """

    frequency: np.ndarray
    gain: np.ndarray
    phase: np.ndarray
    offset: np.ndarray
    residual: np.ndarray
    amplitude: float

    def to_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}


def frequency_response(rollout, x0, u0, frequencies, dt: float, *, amplitude: float = 1e-3, tendon: int = 0,
                       output=None, coordinate: int = 0, transient: float = 4.0, cycles: float = 3.0,
                       min_window: float = 3.0) -> FrequencyResponse:
    """Gain and phase of ``output(x)[coordinate]`` under ``u = u0 + a sin(2 pi f t_k) e_tendon``.

    All frequencies run as one batch of the rollout (one trajectory each, of the common length
    ``transient + max(cycles / min(f), min_window)``); samples ``t_k >= transient`` are fitted
    (see the module docstring).

    Parameters
    ----------
    rollout : callable
        ``rollout(x0 (n, n_x), u (n, T, n_u)) -> (n, T + 1, n_x)``; :func:`plant_rollout` for a plant.
    x0 : array (n_x,)
        Rest state at ``u0`` (``plant.equilibrium(u0).x``).
    u0 : array (n_u,)
        Operating input (m).
    frequencies : array (n_f,)
        Drive frequencies (Hz), below the Nyquist frequency ``1 / (2 dt)``.
    dt : float
        Sample period (s).
    amplitude : float, default 1e-3
        ``a`` (input units, m); small for the linearisation about ``u0``.
    tendon : int, default 0
        Driven input.
    output : callable, optional
        States ``(..., n_x)`` to outputs ``(..., n_y)``; default the rod's tip position (m).
    coordinate : int, default 0
        Output coordinate fitted; with the default output, 0 is the tip's base-frame x, the
        bending direction of tendon 1 (at angle 0) and of gravity.
    transient : float, default 4.0
        Discarded start (s).
    cycles, min_window : float
        The fitted window is at least ``cycles`` periods of the lowest frequency and
        ``min_window`` seconds.

    Returns
    -------
    FrequencyResponse
    """
    output = _default_output if output is None else output
    f = np.atleast_1d(np.asarray(frequencies, dtype=float))
    if f.ndim != 1 or not (f > 0).all() or not (f < 0.5 / dt).all():
        raise ValueError(f"frequency_response: frequencies must be in (0, {0.5 / dt}) Hz, got {f.tolist()}")
    u0 = np.asarray(u0, dtype=float).reshape(-1)
    T = math.ceil((transient + max(cycles / f.min(), min_window)) / dt)
    t = np.arange(T + 1) * dt
    u = np.repeat(u0[None, None, :], f.size, axis=0).repeat(T, axis=1)
    u[:, :, int(tendon)] += amplitude * np.sin(2 * np.pi * f[:, None] * t[None, :T])
    x = np.asarray(rollout(np.repeat(np.asarray(x0, dtype=float).reshape(1, -1), f.size, axis=0), u))
    y = np.asarray(output(x), dtype=float)[..., int(coordinate)]  # (n_f, T + 1)
    keep = t >= transient - 1e-12
    gain, phase, offset, resid = (np.full(f.size, np.nan) for _ in range(4))
    for i, fi in enumerate(f):
        yi = y[i, keep]
        if not np.isfinite(yi).all():
            continue
        w = 2 * np.pi * fi * t[keep]
        A = np.stack([np.ones_like(w), np.sin(w), np.cos(w)], axis=1)
        c, *_ = np.linalg.lstsq(A, yi, rcond=None)
        amp = math.hypot(c[1], c[2])
        gain[i], phase[i], offset[i] = amp / amplitude, math.degrees(math.atan2(c[2], c[1])), c[0]
        resid[i] = float(np.sqrt(np.mean((yi - A @ c) ** 2)) / amp) if amp > 0 else np.inf
    return FrequencyResponse(f, gain, phase, offset, resid, float(amplitude))


# ---------------------------------------------------------------------------- quasi-static error
@dataclass(frozen=True)
class QuasiStaticError:
    """Distance of a trajectory set from the exact statics at its own inputs.

    Parameters
    ----------
    backbone_cm : float
        Backbone RMSE (cm, :func:`anchortools.core.metrics.backbone_rmse`) between ``x_k`` and
        ``equilibrium(u_k)``.
    tip_cm : float
        Tip RMSE (cm) of the same pairs.
    n_samples : int
        Samples compared.
    n_failed : int
        Samples left out because the equilibrium did not converge or ``x_k`` was not finite.
    every : int
        Every ``every``-th sample of each trajectory was used (k = 0, every, 2 every, ...).
    seconds : float
        Wall time of the equilibrium solves.
    """

    backbone_cm: float
    tip_cm: float
    n_samples: int
    n_failed: int
    every: int
    seconds: float

    def to_dict(self) -> dict:
        return asdict(self)


def quasi_static_error(plant, x, u, *, every: int = 1, layout: StateLayout | None = None) -> QuasiStaticError:
    """Backbone RMSE between trajectory states and the exact equilibria at their inputs.

    For every trajectory ``i`` and sample ``k = 0, every, 2 every, ...``: ``x[i, k]`` against
    ``plant.equilibrium(u[i, k]).x``, each solve warm-started by the previous one of the same
    trajectory (when the plant's ``equilibrium`` takes a ``seed``). Measured on this 2-core
    machine: about 0.7-1 ms per warm-started arm equilibrium, so a 20 x 200 set takes about 4 s
    at ``every=1``; no subsampling is needed.

    Parameters
    ----------
    plant : fmu_models.base.Plant
    x : array (n, T, n_x)
        States (physical units).
    u : array (n, T, n_u)
        Their inputs (m); ``u[i, k]`` is the command held from ``t_k``.
    every : int, default 1
        Sample stride.
    layout : StateLayout, optional
        Default ``plant.state_layout()``.

    Returns
    -------
    QuasiStaticError
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != u.shape[:2]:
        raise ValueError(f"quasi_static_error: expected x (n, T, n_x) and u (n, T, n_u), got {x.shape}, {u.shape}")
    every = int(every)
    if every < 1:
        raise ValueError(f"quasi_static_error: every must be >= 1, got {every!r}")
    layout = plant.state_layout() if layout is None else layout
    xs = x[:, ::every]
    us = u[:, ::every]
    xe = np.full_like(xs, np.nan)
    t0 = time.perf_counter()
    for i in range(xs.shape[0]):
        seed = None
        for k in range(xs.shape[1]):
            if not np.isfinite(us[i, k]).all():
                continue
            try:
                res = plant.equilibrium(us[i, k], seed=seed)
            except (RuntimeError, ArithmeticError, np.linalg.LinAlgError):
                res = None
            if res is not None and res.converged:
                xe[i, k] = res.x
                seed = res
    seconds = time.perf_counter() - t0
    a = xs.reshape(-1, 1, x.shape[2])
    b = xe.reshape(-1, 1, x.shape[2])
    ok = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=(1, 2))
    return QuasiStaticError(backbone_rmse(a[ok], b[ok], layout), tip_rmse(a[ok], b[ok], layout), int(ok.sum()),
                            int((~ok).sum()), every, seconds)


# ---------------------------------------------------------------------------- statics and material
def extreme_inputs(u_max: float = 0.025) -> np.ndarray:
    """The extreme inputs of the box ``[-u_max, u_max]^3``: its 8 vertices and the 6 one-tendon
    inputs ``+-u_max e_i``.

    Parameters
    ----------
    u_max : float, default 0.025
        Half-width of the box (m).

    Returns
    -------
    array (14, 3)
        Inputs (m).
    """
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return u_max * np.concatenate([v, np.eye(3), -np.eye(3)], axis=0)


@dataclass(frozen=True)
class ArmStatics:
    """Gravity sag, tendon tensions and bending strain of a continuum arm (static).

    Parameters
    ----------
    sag_cm : float
        Tip distance from the straight axis under gravity at u = 0 (cm).
    sag_fraction : float
        ``sag / length``.
    max_tension_N : float
        Largest tendon tension over :func:`extreme_inputs` (N).
    tensions_N : list of list of float
        Tensions (N), one row of 3 per extreme input.
    max_strain : float
        Largest bending strain ``radius * |kappa|`` over the grid nodes and the extreme inputs.
    max_stress_MPa : float
        ``E * max_strain`` (MPa), linear elastic.
    material : dict
        ``E_GPa``, ``G_GPa``, ``density``, ``radius_mm``, ``length_m``, ``EI_Nm2``,
        ``mass_per_length_g_per_m``, ``tendon_stiffness_N_per_m`` (series spring of one tendon,
        ``1 / (c L)``), ``damping_time_s``, and ``statement`` (text).
    """

    sag_cm: float
    sag_fraction: float
    max_tension_N: float
    tensions_N: list
    max_strain: float
    max_stress_MPa: float
    material: dict

    def to_dict(self) -> dict:
        return asdict(self)


def gravity_sag_cm(plant) -> float:
    """Tip distance (cm) from the straight axis of an arm at rest under u = 0 (gravity sag).

    Parameters
    ----------
    plant : fmu_models.rod.ContinuumArm
        Any input mode (in tension mode u = 0 is the free cantilever).

    Returns
    -------
    float
    """
    eq = plant.equilibrium(np.zeros(3))
    tip = plant.state_layout().tip_position(eq.x)
    return float(100 * math.hypot(tip[0], tip[1]))


def arm_statics(plant, inputs=None) -> ArmStatics:
    """Sag, tensions, strain and material of a displacement-controlled :class:`fmu_models.rod.ContinuumArm`.

    Parameters
    ----------
    plant : fmu_models.rod.ContinuumArm
    inputs : array (n, 3), optional
        Inputs (m) at which tensions and strain are evaluated; default :func:`extreme_inputs`
        of the plant's box.

    Returns
    -------
    ArmStatics
    """
    prm = plant.params
    sag = gravity_sag_cm(plant) / 100
    inputs = extreme_inputs(float(plant.u_max[0])) if inputs is None else np.asarray(inputs, dtype=float)
    tensions, strain = [], 0.0
    for u in inputs:
        eq = plant.equilibrium(u, keep_state=True)
        tensions.append([float(v) for v in eq.info["tension"]])
        if eq.converged:
            kappa = eq.info["nodes"][:, 15:17]  # body-frame curvature u_1, u_2 (nodes: p, R, v, u, ...)
            strain = max(strain, float(prm.radius * np.max(np.hypot(kappa[:, 0], kappa[:, 1]))))
    tmax = float(np.nanmax(np.asarray(tensions)))
    E = prm.youngs_modulus
    name = ("nitinol (austenite, E about 40-75 GPa)" if 30e9 <= E <= 90e9 else
            "spring steel (E about 200 GPa)" if 180e9 <= E <= 220e9 else f"E = {E / 1e9:g} GPa")
    material = {
        "E_GPa": E / 1e9, "G_GPa": prm.G / 1e9, "density": prm.density, "radius_mm": prm.radius * 1e3,
        "length_m": prm.length, "EI_Nm2": prm.EI, "mass_per_length_g_per_m": prm.density * prm.area * 1e3,
        "tendon_stiffness_N_per_m": (1.0 / (prm.tendon_compliance * prm.length)
                                     if prm.tendon_compliance > 0 else float("inf")),
        "damping_time_s": prm.damping_time,
        "statement": (f"{name} rod of diameter {2e3 * prm.radius:.2f} mm and length {prm.length:g} m, effective "
                      f"density {prm.density:g} kg/m^3 (spacer disks included), peak bending strain "
                      f"{100 * strain:.2f} % ({E * strain / 1e6:.0f} MPa) and peak tendon tension {tmax:.1f} N "
                      f"over the input box"),
    }
    return ArmStatics(100 * sag, sag / prm.length, tmax, tensions, strain, E * strain / 1e6, material)
