"""Learn an anchored predictor for any FMU (issue 15): ``anchortools learn``.

:func:`learn_fmu` turns an FMU (ours or anyone's, FMI 2 or 3, Co-Simulation or Model
Exchange) into the paper's
data sets, fits the paper's predictors with the protocol of :func:`anchortools.analysis.study.run_study`
and exports the best one as a CasADi Function file.

Model description (:func:`describe_fmu`)
    Inputs are the real variables of causality ``input`` (``--inputs`` selects some; the others
    keep their start values); each needs finite ``min < max`` (declared, or given with
    ``bounds``). The state ``x`` of the learned predictor is the FMU's real outputs
    (``--outputs`` selects some). The sample period is the FMU's default step size, or ``dt``
    (a whole multiple of it: each sample is that many FMU steps). An FMU without bounded real
    inputs, without outputs, without the interface asked for or that fails to instantiate is
    refused with a one-line :class:`ValueError`. An FMU without a default step size (e.g.
    pythonfmu's default) is stepped by ``dt``, which it then needs.

Co-Simulation or Model Exchange
    A Co-Simulation FMU steps itself (``doStep`` over each FMU step). A Model Exchange FMU
    (used when the FMU has no Co-Simulation interface, or with ``interface="me"``) is
    integrated by :class:`~fmu_models.packaging.me_simulator.MESimulator`: fixed-step RK4,
    ``me_substeps`` steps per FMU step, inputs held over the step; FMUs with state or time
    events are refused (a fixed step does not locate them).

D2 by settling (:func:`~anchortools.fmu.settling.settle`, :class:`~anchortools.fmu.settling.SettlingCriterion`)
    ``n_equilibria`` constant inputs from a Latin hypercube over the input box (one stratum per
    sample and input, :func:`~anchortools.fmu.settling.latin_hypercube`). Each run starts from the FMU's initial state
    with the constant input and is stepped until the outputs settle: every output's rate
    ``|y_j(t_{k+1}) - y_j(t_k)| / dt`` stays at or below ``rate_tol * s_j`` for ``window``
    seconds in a row, where ``s_j = max(max_{i <= k+1} |y_j(t_i)|, abs_floor)`` is the output's
    largest magnitude so far (1/s: ``rate_tol = 1e-3`` means 0.1 % of the output's size per
    second). The settling time is the start of that quiet window, the equilibrium is the output
    at its end. A run still moving at ``t_max`` is not settled: it is excluded (a NaN row in
    D2) and counted, never kept. For a first-order lag ``tau y' = u - y`` from rest the
    criterion is met at ``t_s = tau ln(1 + 1 / (rate_tol tau))`` (to one sample).

D1 by excitation
    The Eq. 16 family (:class:`~anchortools.data.inputs.WaveformDistribution`) in normalised input
    units ``s in [-1, 1]``, mapped to the box as ``u = c + h s`` (centre ``c``, half-width
    ``h``), with the arm's ratios: training amplitudes 0.16-0.44 of the half-width and 0.9-3.6
    cycles per trajectory, OOD test amplitudes 0.58-0.82 and 4.8-9.6 cycles (the arm's 4-11 mm
    and 14.5-20.5 mm of 25 mm, 0.15-0.6 Hz and 0.8-1.6 Hz over 6 s), ramp 1/12 and low-pass
    1/75 of the trajectory length. Every trajectory starts from the settled state at the box
    centre (the warm-up at ``u_0 = c`` stops when settled or at ``t_max``).

Parallelism and resumption
    The data are a job of :mod:`anchortools.data.jobs`, the skeleton of
    :func:`~anchortools.data.generation.generate_dataset` and the CSV import: tasks (a chunk of
    D2 runs, or one trajectory) run in a process pool of ``workers`` (``spawn``) or any
    :class:`concurrent.futures.Executor` (``executor``, e.g. dask's), each worker building its
    FMU plant once per job and closing it at the job's end (:class:`FMUPlant` behind a
    :class:`~anchortools.data.generation.PlantSpec`). Finished tasks are kept in
    ``OUT/data/.parts`` with a manifest of the configuration (FMU SHA-256 included): a rerun
    with the same configuration reuses every finished part, a different configuration is
    refused. The data sets are written in the project's HDF5 layout (``OUT/data``:
    ``D2_dataset.h5``, ``D1_train.h5``, ``D1_test.h5``), the ``plant`` attribute naming the
    FMU, its SHA-256, its variable names, input bounds and sample period.

Misbehaving FMUs
    A preflight (instantiate, initialise, :data:`PREFLIGHT_STEPS` FMU steps at the box centre)
    measures the nominal step time. Every FMI call is then limited to ``step_timeout`` seconds
    (default :data:`STEP_TIMEOUT_FACTOR` times the nominal step time, at least
    :data:`STEP_TIMEOUT_FLOOR`; the preflight's own calls to ``step_timeout`` or
    :data:`PREFLIGHT_TIMEOUT`), and the data (preflight included) to ``timeout`` seconds in
    total. A call over its limit cannot be interrupted: the worker process making it is killed
    (in this process, with ``workers=1``, its thread is abandoned), and the run stops with
    one line naming the FMU, the call and the time
    (:class:`~fmu_models.packaging.guard.FMUTimeoutError`; over ``timeout``,
    :class:`~anchortools.data.jobs.JobTimeoutError`). The run is not retried: a hung FMU hangs
    again, so stopping is what can be done; finished tasks are kept, and a rerun (with a longer
    limit) resumes. The extracted FMU folders of killed workers are removed before the error is
    raised. An FMU that returns Fatal (:class:`~fmu_models.packaging.guard.FMUFatalError`) ends
    the run with its one line as well (it is not counted as a failed run: no further call to
    the FMU is allowed), while Discard and Error in a run exclude and count that run.

Outputs
    ``OUT/results.json`` (data counts, settling statistics, the study configuration, selected
    hyper-parameters, Table I, certificates, the best predictor and the export check),
    ``OUT/report.md`` (a Table-I-style table and the figures of
    :mod:`anchortools.fmu.learn_report`: error over time, per-output rollouts, in ``OUT/figures``),
    ``OUT/predictors/<name>.npz`` (:func:`~anchortools.io.persistence.save_predictor`) and the
    export: ``OUT/best_predictor.casadi`` (``casadi.Function("F", [z, u], [z_next])``, the model's
    state-space form, loaded back and iterated against its rollout) and
    ``OUT/predictors/best_predictor.npz``. The export is chosen by
    :func:`~anchortools.fmu.export_choice.choose_export` among the Table I predictors and the
    certified family with memory: the certified candidate with the lowest open-loop rollout RMSE
    on held-out *training* trajectories (the OOD test set chooses nothing); when no candidate is
    certified, the best overall, and then both files are named ``best_predictor_uncertified``.
    When an uncertified candidate validated better than the export, ``best.uncertified_better``
    names it and it is saved as ``OUT/predictors/best_uncertified.npz`` (the trade the rule
    made). ``best.fresh_inputs`` compares the export (and that candidate) on the test set with
    repeating the last output and with predicting zero. When fewer than half of the D2 runs
    settle, ``warnings`` says so (:func:`settling_warning`). Every file is written atomically
    (:func:`fmu_models.files.atomic_write`).

Fitting protocol
    :func:`~anchortools.analysis.study.run_study` with ``study`` (a
    :class:`~anchortools.analysis.study.StudyConfig`: predictors, selection grids, fixed
    hyper-parameters); by default the study's grids for the preset's predictors. E.g. a linear
    FMU is learned exactly by a HYBRID with a linear unsaturated residual and almost no ridge
    (``grids={"hybrid": {}}``, ``fixed={"hybrid": {"residual__alpha": 1e-12,
    "anchor__alpha": 1e-12, "residual__clip": None, "clip_x": None, "clip_u": None}}``): the
    default grid's ``residual__alpha >= 0.1`` and ``residual__clip = 2`` would bias or saturate it.
"""

from __future__ import annotations

import difflib
import functools
import hashlib
import json
import math
import sys
import time
from concurrent.futures import Executor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from fmu_models.base import EquilibriumResult, Plant, SimulationResult
from fmu_models.layout import StateLayout
from fmu_models.packaging.cosim import FMUSimulator, read_fmu_description
from fmu_models.packaging.extraction import remove_stale_folders
from fmu_models.packaging.guard import FMUFatalError, FMUTimeoutError, calls_in_progress
from fmu_models.packaging.me_simulator import MESimulator

from anchortools.data.dataset_files import (
    FILE_D2,
    FILE_TEST,
    FILE_TRAIN,
    Counts,
    load_dataset,
    write_equilibria,
    write_trajectories,
)
from anchortools.data.generation import PlantSpec, task_seed
from anchortools.data.jobs import DataJob, JobTimeoutError, Task, TimeLimits, call_with_limits, run_job
from anchortools.data.inputs import WaveformDistribution
from anchortools.fmu.export_choice import (COMPARISON_BASELINES, LEARN_GRID, baseline_checks, choose_export,
                                           export_function, fresh_input_check)
from anchortools.fmu.learn_report import report_markdown, write_figures
from anchortools.io.persistence import save_predictor
from anchortools.models.baselines.names import make_baseline
from anchortools.models.predictors import LATENT_PRESETS
from anchortools.core.files import json_safe, write_json, write_text
from anchortools.fmu.settling import SettlingCriterion, latin_hypercube, settle
from anchortools.analysis.certified import MEMORY_OPTIONS, CertifiedGrid, candidate_label, fit_candidate
from anchortools.analysis.study import StudyConfig, format_table, run_study
from anchortools.core.rollouts import rollout_trajectories
from anchortools.versions import package_versions

__all__ = [
    "PRESETS",
    "FMUInfo",
    "FMUPlant",
    "LearnPreset",
    "LearnResult",
    "SettlingCriterion",
    "describe_fmu",
    "latin_hypercube",
    "learn_fmu",
    "run_preflight",
    "settle",
    "settling_warning",
]


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class LearnPreset:
    """Sizes of the data sets of :func:`learn_fmu`.

    Parameters
    ----------
    name : str
    n_equilibria, n_train, n_test : int
        D2 size, D1 training and OOD test trajectories.
    n_steps : int
        Samples per trajectory.
    equilibria_per_task : int
        D2 runs per task (and part file).
    predictors : tuple of str
        The predictors fitted (:data:`anchortools.models.predictors.TABLE1_PREDICTORS` by default).
    """

    name: str
    n_equilibria: int
    n_train: int
    n_test: int
    n_steps: int
    equilibria_per_task: int = 20
    predictors: tuple = ("equilibrium_prior", "neural_prior", "residual", "hybrid", "neural_hybrid")

    def __post_init__(self):
        for name in ("n_equilibria", "n_train", "n_test", "equilibria_per_task"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"LearnPreset.{name} must be >= 1, got {getattr(self, name)!r}")
        if int(self.n_train) < 2:
            raise ValueError("LearnPreset.n_train must be >= 2 (fit and validation parts)")
        if int(self.n_steps) < 2:
            raise ValueError(f"LearnPreset.n_steps must be >= 2, got {self.n_steps!r}")


#: ``quick``: 200 equilibria, 10 training + 6 test trajectories of 200 samples; ``full``: the
#: paper's sizes (4520 equilibria, 30 + 20 trajectories of 200 samples).
PRESETS = {
    "quick": LearnPreset("quick", n_equilibria=200, n_train=10, n_test=6, n_steps=200),
    "full": LearnPreset("full", n_equilibria=4520, n_train=30, n_test=20, n_steps=200, equilibria_per_task=40),
}

#: FMU steps of the preflight (at the box centre), whose median wall time is the nominal step time.
PREFLIGHT_STEPS = 10
#: The default per-call limit is this many nominal step times ...
STEP_TIMEOUT_FACTOR = 50.0
#: ... and at least this many seconds.
STEP_TIMEOUT_FLOOR = 1.0
#: Per-call limit of the preflight (s) when no ``step_timeout`` is given (instantiation included).
PREFLIGHT_TIMEOUT = 60.0

#: Eq. 16 ratios of the arm (module docstring): amplitudes as fractions of the half-width,
#: frequencies in cycles per trajectory.
TRAIN_RATIOS = {"amplitude": (0.16, 0.44), "cycles": (0.9, 3.6)}
OOD_RATIOS = {"amplitude": (0.58, 0.82), "cycles": (4.8, 9.6)}


def waveform_distributions(n_u: int, n_steps: int, dt: float) -> tuple[WaveformDistribution, WaveformDistribution]:
    """The training and OOD test distributions in normalised input units (module docstring).

    Parameters
    ----------
    n_u : int
    n_steps : int
        Samples per trajectory.
    dt : float
        Sample period (s).

    Returns
    -------
    (WaveformDistribution, WaveformDistribution)
    """
    length = n_steps * dt
    out = []
    for name, r in (("train", TRAIN_RATIOS), ("ood", OOD_RATIOS)):
        out.append(WaveformDistribution(amplitude=r["amplitude"], frequency=tuple(c / length for c in r["cycles"]),
                                        t_ramp=length / 12, tau_f=length / 75, u_max=1.0, n_u=n_u, name=name))
    return out[0], out[1]


# ---------------------------------------------------------------------------- the model description
@dataclass(frozen=True)
class FMUInfo:
    """What :func:`learn_fmu` uses of an FMU (from :func:`describe_fmu`).

    Parameters
    ----------
    path : str
    sha256 : str
        Hash of the ``.fmu`` file.
    model_name, fmi_version : str
    input_names : tuple of str
        The learned inputs.
    u_min, u_max : tuple of float
        Their bounds.
    output_names : tuple of str
        The learned state (FMU outputs).
    fmu_step : float
        The FMU's default step size (s).
    dt : float
        The sample period (s), ``substeps * fmu_step``.
    substeps : int
    stop_time : float or None
        The default experiment's stop time (s).
    interface : {"cs", "me"}
        Co-Simulation (the FMU steps itself) or Model Exchange (:class:`MESimulator`, RK4).
    me_substeps : int
        RK4 steps per FMU step for Model Exchange (unused for Co-Simulation).
    input_units, output_units : tuple of str
        The variables' declared units ("" where none).
    """

    path: str
    sha256: str
    model_name: str
    fmi_version: str
    input_names: tuple
    u_min: tuple
    u_max: tuple
    output_names: tuple
    fmu_step: float
    dt: float
    substeps: int
    stop_time: float | None
    interface: str = "cs"
    me_substeps: int = 10
    input_units: tuple = ()
    output_units: tuple = ()

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def _sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _names(given, available, what: str) -> tuple:
    if given is None:
        return tuple(available)
    names = tuple(given)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"the FMU has no real {what} {unknown[0]!r} (its real {what}s: {', '.join(available) or 'none'})")
    if len(set(names)) != len(names):
        raise ValueError(f"an {what} is named twice in {list(names)}")
    return names


def _g(v) -> str:
    """``v`` as typed: ``3``, ``-0.5``, ``nan``, ``-inf`` (``repr`` where ``:g`` would round)."""
    v = float(v)
    text = f"{v:g}"
    return text if not np.isfinite(v) or float(text) == v else repr(v)


def _unit(v) -> str:
    return str(v.unit or (v.declaredType.unit if v.declaredType is not None else None) or "")


def describe_fmu(fmu, *, inputs=None, outputs=None, dt: float | None = None, bounds: dict | None = None,
                 start_values: dict | None = None, interface: str | None = None, me_substeps: int = 10,
                 preflight: bool = True) -> FMUInfo:
    """Read the model description and check that ``fmu`` can be learned (module docstring).

    Parameters
    ----------
    fmu : path
    inputs, outputs : sequence of str, optional
        Subsets of the FMU's real inputs / outputs (default: all).
    dt : float, optional
        Sample period (s), a whole multiple of the FMU's default step size (default: that
        size); required for an FMU without a default step size, which is then stepped by ``dt``.
    bounds : dict, optional
        Input name -> (min, max), replacing or supplying the declared bounds.
    start_values : dict, optional
        Start values set before each run (checked by instantiating the FMU).
    interface : {"cs", "me"}, optional
        Which interface to simulate; default Co-Simulation when the FMU has it, else Model
        Exchange (:class:`~fmu_models.packaging.me_simulator.MESimulator`).
    me_substeps : int, default=10
        RK4 steps per FMU step (Model Exchange only).
    preflight : bool, default=True
        Instantiate the FMU and step it (:func:`run_preflight`, without time limits).

    Returns
    -------
    FMUInfo

    Raises
    ------
    ValueError
        One line: not an FMU, neither a Co-Simulation nor a Model Exchange interface (or not
        the one asked for), no bounded real inputs, given ``bounds`` that are not finite with
        ``LO < HI``, no real outputs, neither a default step size nor ``dt``, a ``dt`` that is
        not > 0 or not a multiple of the step size, a start value for a variable the FMU does
        not have, or an FMU that fails to instantiate and initialise.
    """
    if dt is not None:
        if not np.isfinite(float(dt)):
            raise ValueError(f"--dt must be a finite number > 0 s, got {_g(dt)}")
        if not float(dt) > 0:
            raise ValueError(f"--dt must be > 0 s, got {_g(dt)}")
    path = Path(fmu)
    md = read_fmu_description(path)
    have = {"cs": md.coSimulation is not None, "me": md.modelExchange is not None}
    if interface is None:
        interface = "cs" if have["cs"] else "me"
    if interface not in have:
        raise ValueError(f"interface must be 'cs' or 'me', got {interface!r}")
    if not have[interface]:
        raise ValueError(f"{path.name} has no {'Co-Simulation' if interface == 'cs' else 'Model Exchange'} interface")
    if int(me_substeps) < 1:
        raise ValueError(f"me_substeps must be >= 1, got {me_substeps!r}")
    reals = [v for v in md.modelVariables if v.type in ("Real", "Float64")]
    all_in = [v.name for v in reals if v.causality == "input"]
    all_out = [v.name for v in reals if v.causality == "output"]
    if not all_in:
        raise ValueError(f"{path.name} has no real inputs: nothing to excite")
    if not all_out:
        raise ValueError(f"{path.name} has no real outputs: nothing to learn")
    in_names = _names(inputs, all_in, "input")
    out_names = _names(outputs, all_out, "output")
    if not in_names or not out_names:
        raise ValueError("give at least one input and one output")
    byname = {v.name: v for v in reals}
    bounds = dict(bounds or {})
    unknown = [k for k in bounds if k not in in_names]
    if unknown:
        raise ValueError(f"--bounds names {unknown[0]!r}, which is not a learned input ({', '.join(in_names)})")
    lo, hi = [], []
    for n in in_names:
        v = byname[n]
        a, b = bounds.get(n, (v.min, v.max))
        a = float(a) if a is not None else float("nan")
        b = float(b) if b is not None else float("nan")
        if n in bounds and not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"--bounds {n}={_g(a)}:{_g(b)}: need LO < HI, both finite")
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"{path.name}: input {n!r} has no bounded range (min {v.min}, max {v.max}); "
                             f"declare min/max in the FMU or give --bounds {n}=LO:HI")
        lo.append(a)
        hi.append(b)
    exp = md.defaultExperiment
    step = float(exp.stepSize) if exp is not None and exp.stepSize is not None else None
    if (step is None or not step > 0) and dt is None:
        raise ValueError(f"{path.name} declares no default step size (DefaultExperiment stepSize): give the "
                         f"sample period with --dt, the FMU is then stepped by it")
    if step is None or not step > 0:
        step, k = float(dt), 1
    elif dt is None:
        dt, k = step, 1
    else:
        k = round(float(dt) / step)
        if not (np.isfinite(dt) and k >= 1 and abs(k * step - dt) <= 1e-9 * dt):
            raise ValueError(f"--dt {dt!r} s is not a whole multiple of the FMU's step size {step!r} s")
        dt = k * step
    info = FMUInfo(str(path), _sha256(path), md.modelName, md.fmiVersion, in_names, tuple(lo), tuple(hi), out_names,
                   step, float(dt), int(k),
                   float(exp.stopTime) if exp is not None and exp.stopTime is not None else None,
                   interface, int(me_substeps) if interface == "me" else 1,
                   tuple(_unit(byname[n]) for n in in_names), tuple(_unit(byname[n]) for n in out_names))
    every = [v.name for v in md.modelVariables]
    for name in start_values or {}:
        if name not in every:
            close = difflib.get_close_matches(name, every, n=3)
            raise ValueError(f"--set {name}: the FMU has no variable {name!r}"
                             + (f" (close names: {', '.join(close)})" if close else ""))
    if preflight:
        run_preflight(info, start_values)
    return info


def run_preflight(info: FMUInfo, start_values: dict | None = None, limits: TimeLimits | None = None) -> float | None:
    """The preflight: instantiate and initialise the FMU and take :data:`PREFLIGHT_STEPS` FMU
    steps at the box centre, under ``limits``.

    Parameters
    ----------
    info : FMUInfo
    start_values : dict, optional
        FMU variable name -> start value.
    limits : TimeLimits, optional
        Per-call and total limits (:class:`~anchortools.data.jobs.TimeLimits`); None: none.

    Returns
    -------
    float or None
        The nominal step time: the median wall time of one FMU step (s).

    Raises
    ------
    ValueError
        One line: the FMU fails to instantiate, initialise or step.
    fmu_models.packaging.guard.FMUTimeoutError, anchortools.data.jobs.JobTimeoutError
        A call or the preflight over its limit (its thread is abandoned).
    """
    centre = 0.5 * (np.array(info.u_min) + np.array(info.u_max))

    def run():
        plant = FMUPlant(info.to_dict(), start_values=start_values)
        try:
            plant.reset()
            plant._hold(centre, PREFLIGHT_STEPS)
            return plant.nominal_step_time
        finally:
            plant.close()

    name = Path(info.path).name
    try:
        return call_with_limits(run, limits, what="the preflight was abandoned")
    except (FMUTimeoutError, JobTimeoutError):
        raise
    except Exception as exc:  # noqa: BLE001 - FMPy and FMUs raise anything
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        msg = msg[len(name) + 2:] if msg.startswith(f"{name}: ") else msg
        raise ValueError(f"{name} failed its preflight (instantiate, initialise, {PREFLIGHT_STEPS} steps at the "
                         f"centre of the input box): {msg}") from None


class FMUPlant(Plant):
    """An FMU as a :class:`fmu_models.base.Plant` for the learning pipeline: its Co-Simulation
    interface (:class:`~fmu_models.packaging.cosim.FMUSimulator`) or its Model Exchange one
    (:class:`~fmu_models.packaging.me_simulator.MESimulator`, after ``info["interface"]``).

    ``equilibrium(u)`` is a settling run (:func:`settle`) from the FMU's initial state;
    ``simulate(u_seq)`` warms up at ``u_seq[0]`` (until settled or ``t_max``) and then records
    ``len(u_seq)`` samples. Built in each worker from JSON-able arguments (picklable through
    :class:`~anchortools.data.generation.PlantSpec`).

    Parameters
    ----------
    info : dict
        :meth:`FMUInfo.to_dict`.
    start_values : dict, optional
        FMU variable name -> start value.
    criterion : dict, optional
        :class:`SettlingCriterion` fields.
    """

    name = "fmu"

    def __init__(self, info: dict, start_values: dict | None = None, criterion: dict | None = None):
        self.info = dict(info)
        self.name = str(info["model_name"])
        self.criterion = SettlingCriterion(**(criterion or {}))
        self.n_x = len(info["output_names"])
        self.n_u = len(info["input_names"])
        self.dt = float(info["dt"])
        self._k = int(info["substeps"])
        step = float(info["fmu_step"])
        if info.get("interface", "cs") == "me":
            self._sim = MESimulator(info["path"], start_values=start_values, state_names=info["output_names"],
                                    substeps=int(info["me_substeps"]), step_size=step)
        else:
            self._sim = FMUSimulator(info["path"], start_values=start_values, state_names=info["output_names"],
                                     step_size=step)
        names = list(self._sim.input_names)
        self._cols = [names.index(n) for n in info["input_names"]]
        self._u_full = self._sim.u_start

    @property
    def nominal_step_time(self) -> float | None:
        """Median wall time of one FMU step so far (s), None before the first."""
        return self._sim.nominal_step_time

    @property
    def param_names(self):
        return ()

    def param_vector(self):
        return np.zeros(0)

    def step_function(self):
        raise NotImplementedError("an FMU plant has no CasADi step function")

    def state_layout(self):
        return StateLayout.flat(self.n_x, tuple(self.info["output_names"]))

    def _full(self, u) -> np.ndarray:
        full = self._u_full.copy()
        full[self._cols] = np.asarray(u, dtype=float).reshape(-1)
        return full

    def reset(self, u=None) -> np.ndarray:
        """Re-initialise the FMU at t = 0 (its initial state).

        Parameters
        ----------
        u : array (n_u,), optional
            The learned inputs applied at t = 0 (default: their start values).

        Returns
        -------
        array (n_x,)
            The outputs at t = 0.
        """
        return self._sim.reset(None if u is None else self._full(u))

    def _hold(self, u, n: int = 1) -> np.ndarray:
        full = self._full(u)
        for _ in range(n):
            x = self._sim.step(full)
        return x

    def _settle_from_reset(self, u):
        y0 = self.reset(u)
        return settle(lambda: self._hold(u, self._k), y0, self.dt, self.criterion)

    def equilibrium(self, u, seed=None) -> EquilibriumResult:
        """The settled outputs under the constant input ``u`` (a settling run from reset).

        Parameters
        ----------
        u : array (n_u,)
            Constant input (the FMU's units).
        seed : int, optional
            Unused (a settling run is deterministic); part of the plant interface.

        Returns
        -------
        fmu_models.base.EquilibriumResult
            ``x`` the outputs at the end of the quiet window (NaN if not settled), ``converged``
            whether they settled, ``info`` the settling time ``t_settle`` and end ``t_end`` (s).
        """
        y, ok, t_s, t_end = self._settle_from_reset(u)
        return EquilibriumResult(x=y if ok else np.full(self.n_x, np.nan), converged=bool(ok),
                                 residual=float("nan"), info={"t_settle": t_s, "t_end": t_end})

    def simulate(self, u_seq, x0=None) -> SimulationResult:
        """A trajectory from the state settled at ``u_seq[0]``.

        Parameters
        ----------
        u_seq : array (T, n_u)
            Inputs, one per sample (the FMU's units).
        x0 : None
            Unused: the start is the settled state (an FMU's state cannot be set from outputs).

        Returns
        -------
        fmu_models.base.SimulationResult
            ``x`` of shape (T, n_x), NaN from the first non-finite sample on.
        """
        u_seq = np.asarray(u_seq, dtype=float)
        T = u_seq.shape[0]
        y, _, _, _ = self._settle_from_reset(u_seq[0])
        x = np.full((T, self.n_x), np.nan)
        x[0] = y
        conv = np.zeros(T, dtype=bool)
        conv[0] = np.isfinite(y).all()
        for k in range(T - 1):
            x[k + 1] = self._hold(u_seq[k], self._k)
            conv[k + 1] = np.isfinite(x[k + 1]).all()
            if not conv[k + 1]:
                x[k + 1:] = np.nan
                break
        return SimulationResult(x=x, u=u_seq, converged=conv, residual=np.zeros(T), dt=self.dt)

    def close(self) -> None:
        self._sim.close()


# ---------------------------------------------------------------------------- tasks
def _run_task(plant: FMUPlant, task: Task) -> dict:
    """One task in a worker: a chunk of D2 runs (``task.kind == "d2"``) or one trajectory. A run
    that fails is excluded and counted; Fatal ends the job (no further call is allowed)."""
    u = task.u
    if task.kind == "d2":
        out = {"x": np.full((u.shape[0], plant.n_x), np.nan), "settled": np.zeros(u.shape[0], dtype=bool),
               "t_settle": np.full(u.shape[0], np.nan), "error": np.array([""] * u.shape[0], dtype="<U300")}
        for j, uj in enumerate(u):
            try:
                res = plant.equilibrium(uj)
            except FMUFatalError:
                raise
            except Exception as exc:  # noqa: BLE001 - an FMU that fails a run: exclude and count
                out["error"][j] = f"{type(exc).__name__}: {exc}"[:300]
                continue
            out["settled"][j] = res.converged
            out["t_settle"][j] = res.info["t_settle"]
            if res.converged:
                out["x"][j] = res.x
        return out
    try:
        res = plant.simulate(u)
        return {"x": res.x, "error": np.array("" if res.ok else "non-finite output")}
    except FMUFatalError:
        raise
    except Exception as exc:  # noqa: BLE001
        return {"x": np.full((u.shape[0], plant.n_x), np.nan), "error": np.array(f"{type(exc).__name__}: {exc}"[:300])}


# ---------------------------------------------------------------------------- the pipeline
@dataclass
class LearnResult:
    """What :func:`learn_fmu` made.

    Parameters
    ----------
    out_dir : Path
    summary : dict
        The contents of ``results.json``.
    table : str
        Plain-text Table I.
    predictors : dict
        Name -> fitted predictor.
    """

    out_dir: Path
    summary: dict
    table: str
    predictors: dict = field(default_factory=dict)


def _tasks(info: FMUInfo, preset: LearnPreset, seed: int):
    lo, hi = np.array(info.u_min), np.array(info.u_max)
    u2 = latin_hypercube(np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,))), preset.n_equilibria, lo, hi)
    tasks = [Task("d2", c, u2[s:s + preset.equilibria_per_task])
             for c, s in enumerate(range(0, preset.n_equilibria, preset.equilibria_per_task))]
    train, ood = waveform_distributions(len(lo), preset.n_steps, info.dt)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    waves = {}
    for kind, dist, n in (("train", train, preset.n_train), ("test", ood, preset.n_test)):
        waves[kind] = []
        for i in range(n):
            rng = np.random.default_rng(task_seed(seed, kind, i))
            s, params = dist.sample_inputs(rng, preset.n_steps, info.dt)
            tasks.append(Task(kind, i, centre + half * s))
            waves[kind].append(params.to_dict())
    return tasks, {"train": train.to_dict(), "test": ood.to_dict()}, waves


def _generate(out: Path, info: FMUInfo, preset: LearnPreset, seed: int, start_values: dict,
              criterion: SettlingCriterion, progress: bool, *, executor: Executor | None, workers: int,
              limits: TimeLimits | None) -> dict:
    """Make (or resume) the three data-set files; returns the counts and what was computed."""
    tasks, dists, waves = _tasks(info, preset, seed)
    factory = PlantSpec("anchortools.fmu.learn:FMUPlant", {"info": info.to_dict(), "start_values": dict(start_values),
                                                           "criterion": asdict(criterion)})
    config = {"fmu": {k: v for k, v in info.to_dict().items() if k != "path"}, "preset": asdict(preset),
              "seed": seed, "start_values": dict(start_values), "criterion": asdict(criterion),
              "distributions": dists, "sampler": "latin hypercube (anchortools.fmu.learn.latin_hypercube)"}
    config = json.loads(json.dumps(config))
    versions = package_versions("python", "anchortools", "numpy", "h5py", "fmpy")
    out.mkdir(parents=True, exist_ok=True)
    job = DataJob(out, config, versions, tuple(tasks), _run_task,
                  functools.partial(_assemble, out, info, preset, config, waves, criterion),
                  (FILE_D2, FILE_TRAIN, FILE_TEST), factory, mismatch="another learn configuration")
    report = run_job(job, executor=executor, workers=workers, limits=limits, progress=progress, desc="learn: data")
    return {"counts": {name: c.to_dict() for name, c in report.counts.items()}, "n_computed": report.n_computed,
            "n_reused": report.n_reused, "seconds": report.seconds, "already_complete": report.already_complete}


def _assemble(out, info, preset, config, waves, criterion, parts, attrs) -> dict:
    layout = StateLayout.flat(len(info.output_names), tuple(info.output_names))
    plant = {"source": "fmu", "name": info.model_name, "fmu": Path(info.path).name, "fmu_sha256": info.sha256,
             "fmi_version": info.fmi_version, "state_names": list(info.output_names),
             "input_names": list(info.input_names), "u_min": list(info.u_min), "u_max": list(info.u_max),
             "dt": info.dt, "n_x": len(info.output_names), "n_u": len(info.input_names),
             "start_values": config["start_values"]}
    common = {"parameters": {"learn": config}, "plant": plant, "versions": attrs["versions"],
              "generation": attrs["job"], "job": attrs["job"], "layout": layout.to_dict(),
              "seeds": {"master": config["seed"]}}
    u2 = np.concatenate([t.u for t in parts.tasks("d2")])
    x2 = parts.concat("d2", "x")
    settled = parts.concat("d2", "settled").astype(bool)
    t_s = parts.concat("d2", "t_settle")
    errors = [str(e) for e in parts.concat("d2", "error")]
    n_err = sum(1 for e in errors if e)
    n_unsettled = int((~settled).sum()) - n_err
    reasons = {}
    if n_unsettled:
        reasons[f"not settled within {criterion.t_max:g} s"] = n_unsettled
    if n_err:
        reasons["FMU error"] = n_err
    c2 = Counts(int(u2.shape[0]), int(settled.sum()), tuple(int(i) for i in np.flatnonzero(~settled)), reasons,
                {"errors": sorted({e for e in errors if e})[:5],
                 "t_settle_s": {"median": float(np.nanmedian(t_s)) if settled.any() else None,
                                "max": float(np.nanmax(t_s)) if settled.any() else None},
                 "criterion": asdict(criterion)})
    if not settled.any():
        raise RuntimeError(f"none of the {u2.shape[0]} constant-input runs settled within {criterion.t_max:g} s "
                           f"(rate_tol {criterion.rate_tol:g}/s over {criterion.window:g} s): the FMU has no "
                           f"stable equilibria in the input box (an integrator?) or settles more slowly (try a "
                           f"longer --settle-time), so no anchor can be fitted")
    write_equilibria(out / FILE_D2, u2, x2, c2, common, converged=settled, residual=np.where(settled, 0.0, np.nan))
    counts = {FILE_D2: c2}
    for kind, name in (("train", FILE_TRAIN), ("test", FILE_TEST)):
        x = parts.stack(kind, "x")
        u = np.stack([t.u for t in parts.tasks(kind)])
        counts[name] = Counts.from_reasons([str(p["error"]) for p in parts.arrays(kind)])
        conv = np.isfinite(x).all(axis=2)
        write_trajectories(out / name, x, u, info.dt, counts[name], dict(common, waveforms=waves[kind]),
                           converged=conv, residual=np.zeros(conv.shape))
    return counts


def _limits(step: float | None, total: float | None, given_total: float | None = None) -> TimeLimits:
    """The time limits of the FMU's calls (module docstring); ``total`` what is left of the
    user's ``given_total``."""
    return TimeLimits(step=step, total=total, probe=calls_in_progress, error=FMUTimeoutError,
                      cleanup=remove_stale_folders, what="learn data (preflight and simulations)",
                      given_total=given_total)


#: How the export is chosen (results.json and report.md).
EXPORT_RULE = ("the certified candidate (Lyapunov on the embedded state, or condition 11) with the lowest open-loop "
               "rollout RMSE on held-out training trajectories; without a certified one, the lowest overall (flagged)")


def _best_summary(choice: dict, data, out: Path, memory: str, baselines=COMPARISON_BASELINES) -> dict:
    """Save and export the chosen model (and the best uncertified one when it validated better)
    and describe them for ``results.json`` (:mod:`anchortools.fmu.export_choice`); ``memory`` is
    the neural anchors' weight cache of the candidate fits, ``baselines`` the names compared on
    fresh inputs."""
    predictor, certified = choice["predictor"], choice["certified"]
    stem = "best_predictor" if certified else "best_predictor_uncertified"
    save_predictor(predictor, out / "predictors" / f"{stem}.npz")
    best = {"name": choice["name"], "preset": choice["preset"], "params": choice["params"], "rule": EXPORT_RULE,
            "certified": certified, "certificate": choice["certificate"],
            "validation_rollout_rmse": choice["validation_rollout_rmse"], "file": f"predictors/{stem}.npz",
            "casadi": export_function(predictor, out / f"{stem}.casadi", data.test),
            "fresh_inputs": {"export": fresh_input_check(predictor, data.test)},
            "candidates": [{k: r[k] for k in ("name", "origin", "validation_rollout_rmse", "certified")}
                           | {"certificate": r["certificate"].get("kind")} for r in choice["candidates"]],
            "rejected_after_refit": choice["rejected_after_refit"]}
    other = choice["best_uncertified"]
    if certified and other is not None and other["validation_rollout_rmse"] < choice["validation_rollout_rmse"]:
        q = fit_candidate(other["preset"], other["params"], data.train, data.equilibria, memory)
        save_predictor(q, out / "predictors" / "best_uncertified.npz")
        ratio = choice["validation_rollout_rmse"] / other["validation_rollout_rmse"] \
            if other["validation_rollout_rmse"] > 0 else float("inf")
        best["uncertified_better"] = {"name": other["name"], "validation_rollout_rmse": other["validation_rollout_rmse"],
                                      "ratio": float(ratio), "file": "predictors/best_uncertified.npz"}
        best["fresh_inputs"]["best_uncertified"] = fresh_input_check(q, data.test)
    memoryless = _memoryless_counterpart(choice)
    if memoryless is not None:  # the gain of memory on the same data
        best["memoryless_name"] = memoryless[0]
        q = fit_candidate(*memoryless[1:], data.train, data.equilibria, memory)
        best["fresh_inputs"]["memoryless"] = fresh_input_check(q, data.test)
    best["fresh_inputs"].update(baseline_checks(baselines, data.train, data.test))
    return best


def _memoryless_counterpart(choice: dict):
    """``(name, preset, params)`` of the export without memory, or None when it has none: the same
    configuration without its history (and without the stability projection memory brings) for
    a delay-embedded export; for a latent-state export, the best memoryless certified candidate
    by validation (a Table I predictor or one of the grid)."""
    if choice["params"].get("history"):
        params = {k: v for k, v in choice["params"].items() if k not in MEMORY_OPTIONS}
        return candidate_label(choice["preset"], params), choice["preset"], params
    if choice["preset"] not in LATENT_PRESETS:
        return None
    rows = [r for r in choice["candidates"] if r["certified"] and r["validation_rollout_rmse"] is not None
            and r["preset"] not in LATENT_PRESETS and not r["params"].get("history")]
    if not rows:
        return None
    r = min(rows, key=lambda r: r["validation_rollout_rmse"])
    return r["name"], r["preset"], r["params"]


def settling_warning(counts: dict, criterion: SettlingCriterion) -> str | None:
    """A warning when fewer than half of the D2 settling runs settled, else None.

    Parameters
    ----------
    counts : dict
        The D2 counts of ``results.json`` (``n_used``, ``n_total``).
    criterion : SettlingCriterion

    Returns
    -------
    str or None
    """
    n_used, n_total = int(counts["n_used"]), int(counts["n_total"])
    if 2 * n_used >= n_total:
        return None
    return (f"only {n_used} of {n_total} constant-input runs settled within {criterion.t_max:g} s; the anchor "
            f"sees a small part of the input box (a longer --settle-time may help)")


def learn_fmu(fmu, out_dir, *, inputs=None, outputs=None, dt: float | None = None, preset="quick",
              workers: int = 1, executor: Executor | None = None, seed: int = 0, bounds: dict | None = None,
              start_values: dict | None = None, criterion: SettlingCriterion | None = None, predictors=None,
              study: StudyConfig | None = None, interface: str | None = None, me_substeps: int = 10,
              export_grid: CertifiedGrid | None = None, step_timeout: float | None = None,
              timeout: float | None = None, baselines=None, progress: bool = True) -> LearnResult:
    """Run ``anchortools learn`` (module docstring).

    Parameters
    ----------
    fmu : path
    out_dir : path
        Receives ``data/``, ``predictors/``, ``results.json``, ``report.md`` and the export
        ``best_predictor.casadi`` (``best_predictor_uncertified.casadi`` when nothing is certified).
    inputs, outputs : sequence of str, optional
        Learned inputs and outputs (default: all real ones).
    dt : float, optional
        Sample period (s), a multiple of the FMU's step size.
    preset : {"quick", "full"} or LearnPreset
    workers : int, default=1
        Worker processes for the data (1: this process). Ignored when ``executor`` is given.
    executor : concurrent.futures.Executor, optional
        Where to run the data tasks (e.g. a ``dask.distributed`` ``Client.get_executor()``); it
        is not shut down.
    seed : int, default=0
    bounds : dict, optional
        Input name -> (min, max).
    start_values : dict, optional
        FMU variable name -> start value.
    criterion : SettlingCriterion, optional
        Default: ``t_max`` the FMU's default stop time (10 s without one), window 5 % of it.
    predictors : sequence of str, optional
        Override the preset's predictors.
    study : StudyConfig, optional
        The fitting protocol (predictors, selection grids, fixed hyper-parameters); default
        ``StudyConfig(predictors=<the preset's or predictors>, s_len=1.0)``, the study's grids.
        Give either ``study`` or ``predictors``. E.g. ``StudyConfig(predictors=("hybrid",),
        grids={"hybrid": {}}, fixed={"hybrid": {"residual__alpha": 1e-12, ...}})`` fits one
        HYBRID without selection.
    interface : {"cs", "me"}, optional
        The FMU interface simulated (default Co-Simulation when present, else Model Exchange).
    me_substeps : int, default=10
        RK4 steps per FMU step for Model Exchange.
    export_grid : CertifiedGrid, optional
        The certified family with memory the export is also chosen from; default
        :data:`~anchortools.fmu.export_choice.LEARN_GRID`.
    baselines : sequence of str, optional
        Baselines compared with the export on fresh inputs (names of
        :mod:`anchortools.models.baselines.names`, e.g. ``"mlp_h3"`` for the MLP with three past
        samples); default :data:`~anchortools.fmu.export_choice.COMPARISON_BASELINES`. They choose
        nothing.
    step_timeout : float, optional
        Longest one FMI call may take (s); default :data:`STEP_TIMEOUT_FACTOR` nominal step
        times, at least :data:`STEP_TIMEOUT_FLOOR` (module docstring).
    timeout : float, optional
        Longest the data (preflight and simulations) may take in total (s); default no limit.
    progress : bool, default=True

    Returns
    -------
    LearnResult

    Raises
    ------
    ValueError
        One line: a refused FMU or bad arguments.
    RuntimeError
        One line: a hung FMU call (:class:`~fmu_models.packaging.guard.FMUTimeoutError`), the
        data over ``timeout`` (:class:`~anchortools.data.jobs.JobTimeoutError`), an FMU that
        returned Fatal, a failed task, or no settled run.
    """
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}: use one of {sorted(PRESETS)}")
        preset = PRESETS[preset]
    if int(workers) < 1:
        raise ValueError(f"--workers must be >= 1, got {workers!r}")
    if study is not None and predictors is not None:
        raise ValueError("give the predictors in study (a StudyConfig) or as predictors, not both")
    for name, value in (("--step-timeout", step_timeout), ("--timeout", timeout)):
        if value is not None and not (math.isfinite(float(value)) and float(value) > 0):
            raise ValueError(f"{name} must be a finite number > 0 s, got {_g(value)}")
    baselines = COMPARISON_BASELINES if baselines is None else tuple(baselines)
    for name in baselines:
        make_baseline(name)  # an unknown name is refused before anything is simulated
    start_values = dict(start_values or {})
    info = describe_fmu(fmu, inputs=inputs, outputs=outputs, dt=dt, bounds=bounds, start_values=start_values,
                        interface=interface, me_substeps=me_substeps, preflight=False)
    t_start = time.monotonic()
    nominal = run_preflight(info, start_values, _limits(step_timeout or PREFLIGHT_TIMEOUT, timeout))
    if step_timeout is None:
        step_timeout = max(STEP_TIMEOUT_FLOOR, STEP_TIMEOUT_FACTOR * (nominal or 0.0))
    left = None if timeout is None else max(timeout - (time.monotonic() - t_start), 1e-3)
    if criterion is None:
        t_max = info.stop_time if info.stop_time else 10.0
        criterion = SettlingCriterion(t_max=t_max, window=max(0.05 * t_max, info.dt))
    out = Path(out_dir)
    t0 = time.perf_counter()
    say = (lambda m: print(m, file=sys.stderr)) if progress else (lambda m: None)
    say(f"learn: {info.model_name}: inputs {list(info.input_names)}, outputs {list(info.output_names)}, dt {info.dt:g} s")
    gen = _generate(out / "data", info, preset, int(seed), start_values, criterion, progress, executor=executor,
                    workers=int(workers), limits=_limits(step_timeout, left, timeout))
    gen["limits_s"] = {"step_timeout": step_timeout, "timeout": timeout, "nominal_step": nominal}
    data = load_dataset(out / "data")
    t1 = time.perf_counter()
    if study is None:
        names = tuple(predictors) if predictors is not None else preset.predictors
        study = StudyConfig(predictors=names, s_len=1.0)
    settling = settling_warning(gen["counts"][FILE_D2], criterion)
    try:
        fit = run_study(data.equilibria, data.train, data.test, study, progress=say if progress else None)
    except ValueError as exc:  # few settled equilibria are the likely cause: say so
        raise ValueError(f"{exc}; {settling}" if settling else str(exc)) from None
    t2 = time.perf_counter()
    (out / "predictors").mkdir(parents=True, exist_ok=True)
    for name, p in fit.predictors.items():
        save_predictor(p, out / "predictors" / f"{name}.npz")
    weights = str(out / ".cache" / "anchor_weights")  # the neural anchors' weight cache of every candidate fit
    choice = choose_export(fit, data, study, export_grid or LEARN_GRID, memory=weights,
                           progress=say if progress else None)
    best = _best_summary(choice, data, out, weights, baselines)
    t3 = time.perf_counter()
    warnings = [w for w in (settling,) if w]
    ref = choice["predictor"]
    predictions = {**fit.predictions, f"export: {choice['name']}": rollout_trajectories(ref, data.test)}
    figures = write_figures(out / "figures", data.test, predictions, ref.x_scaler_.std_, ref.eps,
                            output_names=info.output_names, output_units=info.output_units,
                            input_names=info.input_names, input_units=info.input_units)
    summary = {"fmu": info.to_dict(), "preset": asdict(preset), "seed": int(seed), "start_values": start_values,
               "settling_criterion": asdict(criterion), "data": gen, "study_config": asdict(study),
               "study": fit.summary, "table1": fit.summary["table1"], "figures": figures,
               "best": best, "warnings": warnings,
               "timings_s": {"data": t1 - t0, "study": t2 - t1, "export": t3 - t2, "total": time.perf_counter() - t0}}
    summary = json_safe(summary)
    write_json(out / "results.json", summary)
    write_text(out / "report.md", report_markdown(summary), what="report")
    return LearnResult(out, summary, format_table(fit.summary["table1"]), fit.predictors)
