"""The soft-tail protocol (Sec. IV-A): antagonistic pump switching, static holds, the data set.

The paper's hardware study, on the simulated two-pump PneuNet tail (:class:`fmu_models.SoftTail`):
the learned state is the *measured* bending angle ``x = theta`` (rad, one number, as the
paper's ``theta(t) = x(t)``; the chamber pressures are hidden), the input the two PWM duties
``u = [u1, u2]``.

Antagonistic switching (:func:`switching_inputs`)
    At level ``L`` and switching frequency ``f``: pump 1 at duty ``L`` and pump 2 off for half a
    period ``1 / (2 f)``, then the other way round, repeated. A run starts at a random phase of
    the cycle (uniform in [0, 1) periods) with a random first pump, from rest (both chambers
    vented, tail straight).

D2, static holds (:func:`static_holds`)
    One pump at each of ``d2_levels`` duties in [0, 1] (the other off), both pumps in turn, every
    level ``d2_repeats`` times (the rest state ``u = 0`` once per repeat). Each hold runs
    ``hold_s`` seconds from rest; its equilibrium is the mean measured angle over the last
    ``average_s`` seconds. A hold counts as settled when that mean differs from the mean of the
    ``average_s`` seconds before by at most ``settle_tol_deg``; an unsettled hold is stored as a
    NaN row (excluded and counted on loading), never kept.

D1 (:func:`generate_softtail_dataset`)
    Training: ``train_runs`` runs per level at ``train_hz`` (0.25 Hz), ``train_s`` seconds each.
    Test: ``test_runs`` runs per level at each of ``test_hz`` (0.5 and 1 Hz: the frequency shift,
    with the PWM levels unchanged), ``test_s`` seconds each; ``in_distribution_runs`` further
    runs per level at the training frequency are kept apart as an in-distribution check. Every
    trajectory's ``waveforms`` entry records ``switching_hz``, ``level``, ``first_pump``,
    ``phase`` and ``run``.

How the defaults (:data:`PROTOCOLS`) were chosen, before any predictor was fitted, from the
plant only (:mod:`fmu_models.soft_tail` gives the time constants and the static map):

* levels 0.5 / 0.75 / 1: the static angle spans 65-79 deg there (the saturating part of the
  map), and at 1 Hz the swing reached is 71 % / 68 % of the static one at L = 0.5 / 1, so the
  frequency shift is a clearly dynamic test at every level;
* hold 6 s: at least ten pressure time constants (0.36-0.57 s) at every duty; settling
  tolerance 0.5 deg: five standard errors of the difference of two 1 s means of the noisy
  angle (0.5 deg / sqrt(50) each), so noise alone almost never rejects a settled hold;
* measurement noise 0.5 deg (the order of a video keypoint tracker's error on a tail a few
  centimetres long at 50 frames per second);
* lengths: training runs 16 s = 4 cycles at 0.25 Hz; test runs 8 s = 4 and 8 cycles at 0.5 and
  1 Hz (400 steps, the order of the paper's 200-step arm rollouts at twice the frame rate).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from fmu_models import SoftTail
from fmu_models.soft_tail import tracking_error
from fmu_models.layout import StateLayout

from anchortools.data.dataset_files import FILE_D2, FILE_TEST, FILE_TRAIN, write_equilibria_file, write_trajectories_file
from anchortools.core.files import stable_repr
from anchortools.versions import package_versions

__all__ = ["PROTOCOLS", "STATE_NAME", "SwitchingProtocol", "generate_softtail_dataset", "plant_description",
           "simulate_protocol", "static_holds", "switching_inputs", "trajectory_plan"]

#: Name of the learned state (the measured bending angle, rad).
STATE_NAME = "theta"


@dataclass(frozen=True)
class SwitchingProtocol:
    """Sizes and settings of the soft-tail data set (module docstring).

    Parameters
    ----------
    name : str
        Label (the preset name).
    levels : tuple of float
        PWM duties of the switching runs, in (0, 1].
    train_hz : float
        Switching frequency of the training runs (Hz).
    test_hz : tuple of float
        Shifted switching frequencies of the test runs (Hz).
    train_runs, test_runs, in_distribution_runs : int
        Runs per level (and per test frequency).
    train_s, test_s : float
        Duration of a training / test run (s).
    d2_levels, d2_repeats : int
        Static duties per pump (including 0) and repetitions of every hold.
    hold_s, average_s : float
        Duration of a static hold and of its averaging window (s).
    settle_tol_deg : float
        Largest change of the windowed mean angle of a settled hold (deg).
    noise_deg : float
        Standard deviation of the angle measurement noise (deg).
    """

    name: str = "paper"
    levels: tuple = (0.5, 0.75, 1.0)
    train_hz: float = 0.25
    test_hz: tuple = (0.5, 1.0)
    train_runs: int = 3
    test_runs: int = 2
    in_distribution_runs: int = 1
    train_s: float = 16.0
    test_s: float = 8.0
    d2_levels: int = 21
    d2_repeats: int = 2
    hold_s: float = 6.0
    average_s: float = 1.0
    settle_tol_deg: float = 0.5
    noise_deg: float = 0.5

    def __post_init__(self):
        if not self.levels or not all(0 < float(v) <= 1 for v in self.levels):
            raise ValueError(f"SwitchingProtocol.levels must be PWM duties in (0, 1], got {self.levels!r}")
        for name in ("train_hz", "train_s", "test_s", "hold_s", "average_s", "settle_tol_deg"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"SwitchingProtocol.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.test_hz or not all(float(f) > 0 for f in self.test_hz):
            raise ValueError(f"SwitchingProtocol.test_hz must be positive frequencies, got {self.test_hz!r}")
        for name in ("train_runs", "test_runs", "d2_repeats"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SwitchingProtocol.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.in_distribution_runs) < 0 or int(self.d2_levels) < 2:
            raise ValueError("SwitchingProtocol: in_distribution_runs must be >= 0 and d2_levels >= 2")
        if 2 * self.average_s > self.hold_s:
            raise ValueError(f"SwitchingProtocol: a hold of {self.hold_s} s cannot hold two averaging windows of "
                             f"{self.average_s} s")
        if not float(self.noise_deg) >= 0:
            raise ValueError(f"SwitchingProtocol.noise_deg must be >= 0, got {self.noise_deg!r}")

    def to_dict(self) -> dict:
        return asdict(self)


#: The protocol presets: ``paper`` (three levels, two test runs per frequency as in the paper,
#: three training runs per level), ``quick`` (the same design, smaller) and ``hardware`` (for
#: ``SoftTail.hardware()``, the paper's test conditions). ``hardware``'s values were fixed from the
#: plant and the paper's text before any predictor was fitted: one PWM level (the paper holds it
#: fixed; 0.75, the middle of the other presets' levels), two test runs per frequency, three
#: training runs (one is left for validation); holds of 36 s, at least five creep retardation
#: times ``tau_c / (1 - g)`` = 6.7 s (the slowest lag; 0.45 % of the creep left); runs twice as long
#: (32 s training, 16 s test) so that creep and drift act within a run; no white noise (the
#: tracking noise of the plant replaces it) and a settling tolerance of 3 deg, five standard
#: errors of the difference of two 1 s means of the tracked angle (AR(1) 0.5 deg over 0.2 s:
#: 0.32 deg per mean; drift 0.5 deg/sqrt(s): 0.41 deg between consecutive means).
PROTOCOLS = {
    "paper": SwitchingProtocol("paper"),
    "quick": SwitchingProtocol("quick", train_runs=2, d2_levels=11, d2_repeats=1, in_distribution_runs=1),
    "hardware": SwitchingProtocol("hardware", levels=(0.75,), train_runs=3, test_runs=2, in_distribution_runs=1,
                                  train_s=32.0, test_s=16.0, d2_levels=11, d2_repeats=1, hold_s=36.0,
                                  settle_tol_deg=3.0, noise_deg=0.0),
}


def switching_inputs(level: float, frequency: float, n_steps: int, dt: float, *, first_pump: int = 1,
                     phase: float = 0.0) -> np.ndarray:
    """Antagonistic switching commands, sampled with zero-order hold.

    Parameters
    ----------
    level : float
        PWM duty of the active pump, in [0, 1].
    frequency : float
        Switching frequency f (Hz): each pump is on for ``1 / (2 f)`` seconds per period.
    n_steps : int
        Samples T.
    dt : float
        Sample period (s).
    first_pump : {1, 2}
        The pump active at phase 0.
    phase : float
        Phase of the first sample, in periods ([0, 1)).

    Returns
    -------
    array (T, 2)
        ``[u1, u2]`` at ``t_k = k dt``: ``[L, 0]`` while ``frac(phase + f t_k) < 1/2`` (for
        ``first_pump = 1``), ``[0, L]`` otherwise.
    """
    if first_pump not in (1, 2):
        raise ValueError(f"switching_inputs: first_pump must be 1 or 2, got {first_pump!r}")
    t = np.arange(int(n_steps)) * float(dt)
    # a small offset keeps samples on a switching instant from being decided by rounding
    first_half = np.mod(phase + frequency * t + 1e-9, 1.0) < 0.5
    on_1 = first_half if first_pump == 1 else ~first_half
    u = np.zeros((len(t), 2))
    u[on_1, 0] = level
    u[~on_1, 1] = level
    return u


def trajectory_plan(protocol: SwitchingProtocol, rng: np.random.Generator) -> dict[str, list[dict]]:
    """Which runs make up the data set: per split (``train``, ``test``) one dict per trajectory
    with ``switching_hz``, ``level``, ``first_pump``, ``phase``, ``run`` and ``in_distribution``.

    Parameters
    ----------
    protocol : SwitchingProtocol
    rng : numpy.random.Generator
        Draws the phases and first pumps.

    Returns
    -------
    dict
    """
    def runs(frequency, n, in_distribution):
        out = []
        for level in protocol.levels:
            for r in range(n):
                out.append({"pattern": "antagonistic", "switching_hz": float(frequency), "level": float(level),
                            "first_pump": int(rng.integers(1, 3)), "phase": float(rng.uniform()), "run": r,
                            "in_distribution": bool(in_distribution)})
        return out

    train = runs(protocol.train_hz, protocol.train_runs, True)
    test = [w for f in protocol.test_hz for w in runs(f, protocol.test_runs, False)]
    test += runs(protocol.train_hz, protocol.in_distribution_runs, True)
    return {"train": train, "test": test}


def _simulate(plant: SoftTail, u: np.ndarray, noise_std: float, rng: np.random.Generator):
    """True states (n, T, n_x) and measured angles (n, T) of runs from rest: the angle plus white
    noise and, for a plant with tracking noise (``SoftTail.hardware()``), its tracking error."""
    x = plant.simulate_batch(u, np.zeros((u.shape[0], plant.n_x)))
    y = x[:, :, 2] + noise_std * rng.standard_normal(u.shape[:2])
    if plant.tracking is not None:
        y = y + tracking_error(plant.tracking, u.shape[:2], plant.dt, rng)
    return x, y


def static_holds(plant: SoftTail, protocol: SwitchingProtocol, rng: np.random.Generator) -> dict:
    """D2 by static holds (module docstring).

    Parameters
    ----------
    plant : SoftTail
    protocol : SwitchingProtocol
    rng : numpy.random.Generator
        Draws the measurement noise.

    Returns
    -------
    dict
        ``u`` (N, 2) duties, ``x`` (N, 1) equilibria (rad, NaN where unsettled), ``settled`` (N,)
        bool, ``drift_deg`` (N,) the change of the windowed mean, ``true`` (N,) the plant's
        static angle (rad, for checks), ``y`` (N, T) the measured angle of every hold from rest
        (rad, ``T = hold_s / dt + 1`` samples, ``t_k = k dt``: the recordings the equilibria
        are the means of, last ``average_s / dt`` samples).
    """
    levels = np.linspace(0.0, 1.0, int(protocol.d2_levels))
    one = [np.zeros(2)] + [np.array([v, 0.0]) for v in levels[1:]] + [np.array([0.0, v]) for v in levels[1:]]
    u = np.array(one * int(protocol.d2_repeats))
    T = int(round(protocol.hold_s / plant.dt)) + 1
    w = int(round(protocol.average_s / plant.dt))
    _, y = _simulate(plant, np.repeat(u[:, None, :], T, axis=1), np.deg2rad(protocol.noise_deg), rng)
    last, before = y[:, -w:].mean(axis=1), y[:, -2 * w:-w].mean(axis=1)
    drift = np.rad2deg(np.abs(last - before))
    settled = drift <= protocol.settle_tol_deg
    x = np.where(settled, last, np.nan)[:, None]
    return {"u": u, "x": x, "settled": settled, "drift_deg": drift, "true": plant.static_angle(u), "y": y}


def _runs(plant: SoftTail, plan: list[dict], seconds: float, noise_std: float, rng: np.random.Generator):
    T = int(round(seconds / plant.dt))
    u = np.stack([switching_inputs(w["level"], w["switching_hz"], T, plant.dt, first_pump=w["first_pump"],
                                   phase=w["phase"]) for w in plan])
    _, y = _simulate(plant, u, noise_std, rng)
    return y[:, :, None], u


def plant_description(plant: SoftTail) -> dict:
    """The plant entry of the data-set metadata: name, parameters (with the hardware effects'
    when on) and, for a plant with tracking noise, its settings.

    Parameters
    ----------
    plant : SoftTail

    Returns
    -------
    dict
    """
    params = {k: float(v) for k, v in asdict(plant.params).items()}
    description = {"name": plant.name, "class": type(plant).__name__, "n_x": 1, "n_u": plant.n_u, "dt": plant.dt,
                   "factory": "fmu_models:SoftTail", "param_names": list(params), "param_vector": list(params.values()),
                   "bending_envelope_rad": plant.bending_envelope,
                   "state": "measured bending angle theta (rad); the plant's pressures and rate are hidden"}
    if plant.tracking is not None:
        description["tracking"] = {k: float(v) for k, v in asdict(plant.tracking).items()}
    return description


def simulate_protocol(protocol: SwitchingProtocol, seed: int = 0, plant: SoftTail | None = None) -> dict:
    """Every run of the protocol on the plant, measured: the one realisation of a data seed.

    The random draws come from one generator, ``numpy.random.default_rng([seed, 14])``, in this
    order: the trajectory plan (first pumps and phases), the static holds' white noise and then
    their tracking error, the training runs' (white noise, tracking error), the test runs'.
    :func:`generate_softtail_dataset` writes these arrays as the data set the study reads, and
    :mod:`.softtail_recordings` the same arrays as CSV recordings, so both carry the same noise
    realisation (including ``SoftTail.hardware()``'s AR(1) tracking error and drift).

    Parameters
    ----------
    protocol : SwitchingProtocol
    seed : int, default=0
        Data seed.
    plant : SoftTail, optional
        Default ``SoftTail()``.

    Returns
    -------
    dict
        ``plant`` (the plant used), ``plan`` (:func:`trajectory_plan`), ``holds``
        (:func:`static_holds`, with the hold recordings ``y``), ``train`` and ``test``: each
        ``(y (n, T, 1) measured angle in rad, u (n, T, 2) duties)`` with ``t_k = k dt``.
    """
    plant = plant or SoftTail()
    rng = np.random.default_rng([int(seed), 14])
    plan = trajectory_plan(protocol, rng)
    holds = static_holds(plant, protocol, rng)
    noise = float(np.deg2rad(protocol.noise_deg))
    train = _runs(plant, plan["train"], protocol.train_s, noise, rng)
    test = _runs(plant, plan["test"], protocol.test_s, noise, rng)
    return {"plant": plant, "plan": plan, "holds": holds, "train": train, "test": test}


def generate_softtail_dataset(out_dir, protocol: SwitchingProtocol, seed: int = 0,
                              plant: SoftTail | None = None) -> Path:
    """Write the soft-tail data set (D2, D1 train, D1 test) into ``out_dir``: the runs of
    :func:`simulate_protocol` (the equilibria of the settled holds, NaN rows for the others).

    Every file is written atomically; the three files share one ``generation`` hash (of the
    protocol, the plant description (parameters and tracking noise) and the seed), so a mixed
    directory is refused on loading.

    Parameters
    ----------
    out_dir : path-like
        Target folder (created).
    protocol : SwitchingProtocol
    seed : int, default=0
        Data seed: the phases, first pumps, measurement noise and tracking error.
    plant : SoftTail, optional
        Default ``SoftTail()`` (the documented parameters, dt = 0.02 s).

    Returns
    -------
    Path
        ``out_dir``.
    """
    runs = simulate_protocol(protocol, seed, plant)
    plant, plan, holds = runs["plant"], runs["plan"], runs["holds"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    description = plant_description(plant)
    generation = stable_repr({"protocol": protocol.to_dict(), "plant": description, "seed": int(seed)})
    versions = package_versions("python", "anchortools", "numpy", "h5py", "casadi")
    common = {"layout": StateLayout.flat(1, state_names=(STATE_NAME,)).to_dict(),
              "parameters": {"protocol": protocol.to_dict()}, "seeds": {"data": int(seed)},
              "plant": description, "versions": versions, "generation": generation}
    n_unsettled = int((~holds["settled"]).sum())
    write_equilibria_file(out / FILE_D2, holds["u"], holds["x"],
                          dict(common, counts={"given": len(holds["u"]), "unsettled": n_unsettled,
                                               "max_drift_deg": float(holds["drift_deg"].max())}),
                          converged=holds["settled"])
    for name, kind in ((FILE_TRAIN, "train"), (FILE_TEST, "test")):
        y, u = runs[kind]
        write_trajectories_file(out / name, y, u, plant.dt,
                                dict(common, counts={"given": len(y)}, waveforms=plan[kind]))
    return out
