"""Input design of the paper (Sec. III-A, Eq. 16): ramped, smoothed, saturated periodic tendon
commands for the dynamic data set D1, and constant commands over the input box for D2.

For tendon ``i`` the continuous-time command is

.. math:: u_i^{cmd}(t) = r(t)\\, a_i\\, p_{m_i}(f_i t + \\phi_i), \\qquad r(t) = \\min(1, t / t_{ramp}),

with the waveform family (``tau`` is the waveform phase in cycles, period 1)

* ``p_1(tau) = sin(2 pi tau)``
* ``p_2(tau) = sin(2 pi tau) + 0.4 sin(4 pi tau)``  (peak ``|p_2|`` = :data:`P2_PEAK` = 1.21467)
* ``p_3(tau) = (2 / pi) arcsin(sin(2 pi tau))``  (an exact triangle wave of peak 1)

The command is sampled at ``t_k = k dt``, optionally low-pass filtered (first order, time
constant ``tau_f``) and saturated to ``[-u_max, u_max]``. Units: metres (tendon displacement,
positive pulls), seconds, hertz; phases in cycles.

The two presets :data:`TRAIN` and :data:`OOD` are the training and the out-of-distribution test
distributions; their bounds are justified in the docstring of :data:`OOD`.

Everything random takes a :class:`numpy.random.Generator`, so a caller that derives one generator
per trajectory from a master seed (:mod:`anchortools.data.generation` does) gets data that do not
depend on the order in which trajectories are made.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "U_MAX",
    "P2_PEAK",
    "WAVEFORMS",
    "p1",
    "p2",
    "p3",
    "waveform",
    "ramp",
    "command",
    "lowpass",
    "saturate",
    "WaveformParams",
    "WaveformDistribution",
    "TRAIN",
    "OOD",
    "sample_constant_inputs",
]

#: Saturation limit of the tendon displacement commands (m), Sec. III-A.
U_MAX = 0.025

#: Peak of ``|p_2|``: at ``cos(2 pi tau) = (-1 + sqrt(6.12)) / 3.2`` it reaches 1.2146735.
P2_PEAK = 1.2146735


# ---------------------------------------------------------------------------- waveforms (Eq. 16)
def p1(tau):
    """Sine, ``sin(2 pi tau)``. ``tau``: array of phases (cycles); returns the same shape.

    Parameters
    ----------
    tau : float or array
        Waveform phase (cycles, period 1).

    Returns
    -------
    array
        Same shape as ``tau``, dimensionless.
    """
    return np.sin(2 * np.pi * np.asarray(tau, dtype=float))


def p2(tau):
    """Sine with its second harmonic, ``sin(2 pi tau) + 0.4 sin(4 pi tau)`` (peak :data:`P2_PEAK`).

    Parameters
    ----------
    tau : float or array
        Waveform phase (cycles, period 1).

    Returns
    -------
    array
        Same shape as ``tau``, dimensionless.
    """
    tau = np.asarray(tau, dtype=float)
    return np.sin(2 * np.pi * tau) + 0.4 * np.sin(4 * np.pi * tau)


def p3(tau):
    """Triangle wave ``(2/pi) arcsin(sin(2 pi tau))``: 0 at tau = 0, +1 at 1/4, -1 at 3/4, linear between.

    Parameters
    ----------
    tau : float or array
        Waveform phase (cycles, period 1).

    Returns
    -------
    array
        Same shape as ``tau``, dimensionless.
    """
    return (2 / np.pi) * np.arcsin(np.clip(np.sin(2 * np.pi * np.asarray(tau, dtype=float)), -1.0, 1.0))


#: Waveform index m (1, 2, 3 as in the paper) to function.
WAVEFORMS = {1: p1, 2: p2, 3: p3}


def waveform(m: int, tau):
    """``p_m(tau)`` for waveform index ``m`` in {1, 2, 3}.

    Parameters
    ----------
    m : int
        Waveform index, 1, 2 or 3 (:data:`WAVEFORMS`).
    tau : float or array
        Waveform phase (cycles, period 1).

    Returns
    -------
    array
        Same shape as ``tau``, dimensionless.
    """
    try:
        return WAVEFORMS[int(m)](tau)
    except KeyError:
        raise ValueError(f"waveform index must be one of {sorted(WAVEFORMS)}, got {m!r}") from None


def ramp(t, t_ramp: float = 0.5):
    """Ramp ``r(t) = min(1, t / t_ramp)`` for ``t >= 0`` (0 before); ``t_ramp = 0`` gives 1 for t >= 0.

    Parameters
    ----------
    t : array of times (s)
    t_ramp : float
        Ramp duration (s), >= 0.
    """
    t = np.asarray(t, dtype=float)
    if t_ramp < 0 or not np.isfinite(t_ramp):
        raise ValueError(f"t_ramp must be a finite duration >= 0 s, got {t_ramp!r}")
    if t_ramp == 0:
        return np.where(t >= 0, 1.0, 0.0)
    return np.clip(t / t_ramp, 0.0, 1.0)


def command(t, amplitude, frequency, phase, waveform_index, t_ramp: float = 0.5) -> np.ndarray:
    """Unfiltered, unsaturated command ``u_i(t) = r(t) a_i p_{m_i}(f_i t + phi_i)``.

    Parameters
    ----------
    t : array (T,)
        Times (s).
    amplitude, frequency, phase, waveform_index : array (n_u,)
        ``a_i`` (m), ``f_i`` (Hz), ``phi_i`` (cycles), ``m_i`` in {1, 2, 3}.
    t_ramp : float
        Ramp duration (s).

    Returns
    -------
    array (T, n_u) of tendon displacements (m).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    a, f, phi = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (amplitude, frequency, phase))
    m = np.atleast_1d(np.asarray(waveform_index))
    if not (a.shape == f.shape == phi.shape == m.shape) or a.ndim != 1:
        raise ValueError(
            f"amplitude, frequency, phase and waveform_index must be 1-D of equal length, got shapes "
            f"{a.shape}, {f.shape}, {phi.shape}, {m.shape}"
        )
    tau = f[None, :] * t[:, None] + phi[None, :]
    out = np.empty_like(tau)
    for i in range(a.size):
        out[:, i] = a[i] * waveform(m[i], tau[:, i])
    return ramp(t, t_ramp)[:, None] * out


def lowpass(u, dt: float, tau_f: float, y0=0.0) -> np.ndarray:
    """First-order low-pass ``tau_f y' = u - y`` on a sampled signal, discretised exactly.

    The input is taken as zero-order held between samples (which is how the plant applies
    ``u_k`` from ``t_k`` to ``t_{k+1}``), so the recursion

        ``y_0 = y0``,  ``y_{k+1} = e^{-dt/tau_f} y_k + (1 - e^{-dt/tau_f}) u_k``

    is exact at the sample times: a unit step ``u_k = 1`` (k >= 0) from rest gives
    ``y_k = 1 - exp(-k dt / tau_f)`` to rounding error.

    Parameters
    ----------
    u : array (T,) or (T, n_u)
        Samples of the input.
    dt : float
        Sample period (s), > 0.
    tau_f : float
        Time constant (s), > 0.
    y0 : float or array (n_u,)
        Filter state at t_0 (default 0: at rest).

    Returns
    -------
    array of the shape of ``u``.
    """
    u = np.asarray(u, dtype=float)
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(tau_f) and tau_f > 0):
        raise ValueError(f"lowpass needs dt > 0 and tau_f > 0 (s), got dt={dt!r}, tau_f={tau_f!r}")
    alpha = np.exp(-dt / tau_f)
    y = np.empty_like(u)
    if u.shape[0] == 0:
        return y
    state = np.broadcast_to(np.asarray(y0, dtype=float), u.shape[1:]).astype(float)
    for k in range(u.shape[0]):
        y[k] = state
        state = alpha * state + (1 - alpha) * u[k]
    return y


def saturate(u, limit: float = U_MAX) -> np.ndarray:
    """Clip ``u`` to ``[-limit, limit]`` (m).

    Parameters
    ----------
    u : array
        Tendon displacement commands (m), any shape.
    limit : float, default=U_MAX
        Saturation limit (m), > 0.

    Returns
    -------
    array
        Same shape as ``u``.
    """
    if not (np.isfinite(limit) and limit > 0):
        raise ValueError(f"saturation limit must be a positive finite number, got {limit!r}")
    return np.clip(np.asarray(u, dtype=float), -limit, limit)


# ---------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class WaveformParams:
    """The randomised parameters of one trajectory's commands, one entry per tendon.

    Parameters
    ----------
    amplitude : tuple of float
        ``a_i`` (m).
    frequency : tuple of float
        ``f_i`` (Hz).
    phase : tuple of float
        ``phi_i`` (cycles).
    waveform : tuple of int
        ``m_i`` in {1, 2, 3}.
    """

    amplitude: tuple[float, ...]
    frequency: tuple[float, ...]
    phase: tuple[float, ...]
    waveform: tuple[int, ...]

    def to_dict(self) -> dict:
        return {k: list(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "WaveformParams":
        """Rebuild from :meth:`to_dict` output.

        Parameters
        ----------
        d : dict
            ``amplitude``, ``frequency``, ``phase`` and ``waveform``, each a list of n_u values.

        Returns
        -------
        WaveformParams
        """
        return cls(
            amplitude=tuple(float(v) for v in d["amplitude"]),
            frequency=tuple(float(v) for v in d["frequency"]),
            phase=tuple(float(v) for v in d["phase"]),
            waveform=tuple(int(v) for v in d["waveform"]),
        )


def _check_interval(name: str, bounds, lower: float, allow_equal: bool = True) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"WaveformDistribution.{name} must be a pair (low, high), got {bounds!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi or lo < lower or (lo == lower and not allow_equal):
        raise ValueError(
            f"WaveformDistribution.{name} = {bounds!r} must satisfy {lower} {'<=' if allow_equal else '<'} low <= high"
        )
    return lo, hi


@dataclass(frozen=True)
class WaveformDistribution:
    """Distribution of the Eq. 16 commands of one trajectory.

    Each tendon independently gets ``a_i ~ U(amplitude)``, ``f_i ~ U(frequency)``,
    ``phi_i ~ U(phase)`` and ``m_i`` uniform over ``waveforms`` (drawn in that order, all
    ``n_u`` values of one parameter at a time, from the generator given to :meth:`sample`).

    Parameters
    ----------
    amplitude : (float, float)
        Bounds of ``a_i`` (m), 0 < low <= high.
    frequency : (float, float)
        Bounds of ``f_i`` (Hz), 0 < low <= high.
    phase : (float, float), default (0, 1)
        Bounds of ``phi_i`` (cycles).
    waveforms : tuple of int, default (1, 2, 3)
        Allowed waveform indices ``m_i``.
    t_ramp : float, default 0.5
        Ramp duration (s).
    use_lowpass : bool, default True
        Apply the first-order low-pass of time constant ``tau_f`` (see :func:`lowpass`).
    tau_f : float, default 0.08
        Low-pass time constant (s).
    u_max : float, default 0.025
        Saturation limit (m).
    n_u : int, default 3
        Number of tendons.
    name : str
        Label stored with the data.
    """

    amplitude: tuple[float, float]
    frequency: tuple[float, float]
    phase: tuple[float, float] = (0.0, 1.0)
    waveforms: tuple[int, ...] = (1, 2, 3)
    t_ramp: float = 0.5
    use_lowpass: bool = True
    tau_f: float = 0.08
    u_max: float = U_MAX
    n_u: int = 3
    name: str = ""

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "amplitude", _check_interval("amplitude", self.amplitude, 0.0, allow_equal=False))
        set_(self, "frequency", _check_interval("frequency", self.frequency, 0.0, allow_equal=False))
        set_(self, "phase", _check_interval("phase", self.phase, -np.inf))
        wf = tuple(int(m) for m in self.waveforms)
        if not wf or any(m not in WAVEFORMS for m in wf):
            raise ValueError(f"WaveformDistribution.waveforms must be a non-empty subset of {sorted(WAVEFORMS)}, "
                             f"got {self.waveforms!r}")
        set_(self, "waveforms", wf)
        for name in ("t_ramp", "tau_f", "u_max"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0 or (v == 0 and name != "t_ramp"):
                raise ValueError(f"WaveformDistribution.{name} must be a finite number > 0, got {v!r}")
            set_(self, name, v)
        if int(self.n_u) < 1:
            raise ValueError(f"WaveformDistribution.n_u must be >= 1, got {self.n_u!r}")
        set_(self, "n_u", int(self.n_u))
        set_(self, "use_lowpass", bool(self.use_lowpass))

    # ------------------------------------------------------------------ sampling
    def sample(self, rng: np.random.Generator) -> WaveformParams:
        """Draw one trajectory's parameters from ``rng``.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness; advanced by 4 n_u draws.

        Returns
        -------
        WaveformParams
        """
        n = self.n_u
        a = rng.uniform(*self.amplitude, size=n)
        f = rng.uniform(*self.frequency, size=n)
        phi = rng.uniform(*self.phase, size=n)
        m = rng.choice(np.asarray(self.waveforms), size=n)
        return WaveformParams(tuple(map(float, a)), tuple(map(float, f)), tuple(map(float, phi)),
                              tuple(map(int, m)))

    def inputs(self, params: WaveformParams, n_steps: int, dt: float) -> np.ndarray:
        """The sampled, filtered and saturated commands ``u_k``, k = 0 .. n_steps - 1.

        Parameters
        ----------
        params : WaveformParams
            One trajectory's parameters, n_u entries each.
        n_steps : int
            Number of samples T (>= 1).
        dt : float
            Sample period (s), > 0.

        Returns
        -------
        array (n_steps, n_u) of tendon displacements (m), within ``[-u_max, u_max]``.
        """
        if int(n_steps) < 1 or not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"need n_steps >= 1 and dt > 0, got {n_steps!r}, {dt!r}")
        if len(params.amplitude) != self.n_u:
            raise ValueError(f"params describe {len(params.amplitude)} tendons, distribution has n_u={self.n_u}")
        t = np.arange(int(n_steps)) * float(dt)
        u = command(t, params.amplitude, params.frequency, params.phase, params.waveform, self.t_ramp)
        if self.use_lowpass:
            u = lowpass(u, dt, self.tau_f)
        return saturate(u, self.u_max)

    def sample_inputs(self, rng: np.random.Generator, n_steps: int, dt: float):
        """Draw parameters and return ``(u, params)``; ``u`` is (n_steps, n_u) in metres.

        Parameters
        ----------
        rng : numpy.random.Generator
            Source of randomness.
        n_steps : int
            Number of samples T (>= 1).
        dt : float
            Sample period (s), > 0.

        Returns
        -------
        u : array (n_steps, n_u)
            Commands (m), within ``[-u_max, u_max]``.
        params : WaveformParams
        """
        params = self.sample(rng)
        return self.inputs(params, n_steps, dt), params

    # ------------------------------------------------------------------ description
    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("amplitude", "frequency", "phase", "waveforms"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "WaveformDistribution":
        """Rebuild from :meth:`to_dict` output; ValueError for unknown keys.

        Parameters
        ----------
        d : dict
            Constructor parameters by name (lists become tuples).

        Returns
        -------
        WaveformDistribution
        """
        try:
            return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
        except TypeError as exc:
            raise ValueError(f"not a WaveformDistribution description: {d!r} ({exc})") from exc


#: Training distribution of the D1 commands.
#:
#: * ``a_i`` in [4, 11] mm: moderate bending, at most 44 % of the 25 mm stroke; every
#:   waveform's peak ``a P2_PEAK <= 13.4 mm`` stays well inside the saturation, so the training
#:   set never clips.
#: * ``f_i`` in [0.15, 0.6] Hz: at most a quarter of the arm's first bending mode (about 2.4 Hz;
#:   2.3 Hz after the BDF-alpha shift at dt = 0.03 s), so even the second harmonic of ``p_2``
#:   (<= 1.2 Hz) stays below half of it: quasi-static to moderately dynamic motion. The low
#:   bound still gives about one cycle in a 6 s trajectory (T = 200 at 0.03 s). The low-pass
#:   (corner 1 / (2 pi tau_f) = 2.0 Hz) barely attenuates it (gain >= 0.94).
TRAIN = WaveformDistribution(amplitude=(0.004, 0.011), frequency=(0.15, 0.6), name="train")

#: Out-of-distribution test distribution: same family, strictly larger amplitudes and higher
#: dominant frequencies (disjoint parameter ranges).
#:
#: * ``f_i`` in [0.8, 1.6] Hz: one third to two thirds of the first mode, so the arm responds
#:   dynamically (resonant amplification up to about 1.8 at 1.6 Hz with its ~8 % damping) while
#:   the fundamental stays below resonance; the harmonics of ``p_2`` (2 f) and ``p_3`` (3 f, 5 f)
#:   reach and pass the first mode. Every OOD frequency exceeds every training one by >= 0.2 Hz.
#: * ``a_i`` in [14.5, 20.5] mm: the upper bound is the largest for which the peak of every
#:   waveform stays inside the saturation (20.5 mm x P2_PEAK = 24.9 mm < 25 mm), so the commands
#:   are not clipped into square-ish waves that no training waveform resembles. The lower bound
#:   is chosen so that even after the low-pass (discrete gain 0.78 at 1.6 Hz) the smallest OOD
#:   fundamental amplitude, 14.5 mm x 0.78 = 11.3 mm, exceeds the largest training amplitude
#:   (11 mm): the shift in amplitude survives the filtering.
OOD = WaveformDistribution(amplitude=(0.0145, 0.0205), frequency=(0.8, 1.6), name="ood")


def sample_constant_inputs(rng: np.random.Generator, n: int, u_max: float = U_MAX, n_u: int = 3) -> np.ndarray:
    """Constant commands for D2, uniform over the input box ``[-u_max, u_max]^n_u``.

    Parameters
    ----------
    rng : numpy.random.Generator
    n : int
        Number of commands.
    u_max : float
        Half-width of the box (m).
    n_u : int
        Number of tendons.

    Returns
    -------
    array (n, n_u) of tendon displacements (m).
    """
    if int(n) < 0 or int(n_u) < 1 or not (np.isfinite(u_max) and u_max > 0):
        raise ValueError(f"need n >= 0, n_u >= 1 and u_max > 0, got {n!r}, {n_u!r}, {u_max!r}")
    return rng.uniform(-u_max, u_max, size=(int(n), int(n_u)))
