"""Fitted predictors as Co-Simulation FMUs (FMI 2.0 / 3.0), through the plants' own build path.

:func:`to_fmu` packages any fitted model with the
:class:`~anchortools.core.capabilities.CasadiForm` capability. The predictor's CasADi step and
output (:mod:`export.casadi_export`) are generated to C by CasADi and compiled with the
project's C FMI core (:func:`fmu_models.packaging.build.build_fmu_from_spec`); nothing runs
Python inside the FMU. The mapping onto the core's blocks (:mod:`fmu_models.packaging.spec`):

=================  ===========================================================================
core block         surrogate FMU
=================  ===========================================================================
x (outputs)        the predicted outputs ``y = H(z)`` (named, with units where known)
u (inputs)         the plant's inputs, with their bounds (values outside are refused)
p (parameters)     ``start.<output>``: the start output ``y0`` (fixed parameters)
S (internal)       the predictor's internal state ``z`` (history or latent state included)
=================  ===========================================================================

``init`` sets ``z0 = encode(y0)`` with the convention of ``predictor.rollout(y0, u)`` (the
plant at rest at ``y0`` with zero input before it; ``encode`` is affine in ``y0`` for every
CasadiForm model and is checked to be); ``step`` is one sample period, ``z1 = F(z, u)`` with
output ``H(z1)``. The FMU's sample period is ``predictor.dt_``: a doStep of k periods makes k
steps, any other step size is refused. FMU states (get/set, serialisation) copy ``z``.

Names, units and bounds: a saved predictor knows its output names (``layout_.state_names``,
when the training data had names) and its sample period, not its inputs' names, units or
bounds. They are arguments, or come from the plant's own FMU (``like=``), whose inputs
(names, units, min/max) and outputs (units, by name or in order) the surrogate copies.

The ``anchortools fmu export`` command (:func:`run_cli`) is registered through the
``anchortools.fmu_actions`` entry point (``anchortools`` never imports ``export``).
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import fmpy
import numpy as np

from anchortools.core.capabilities import CasadiForm
from fmu_models.fmu_interface import Variable
from fmu_models.packaging.build import BuildOptions, build_fmu_from_spec
from fmu_models.packaging.spec import FMUSpec

from .casadi_export import output_function, to_casadi

__all__ = ["to_fmu", "surrogate_spec", "run_cli"]

#: Number of samples of the reference result packed into the FMU (resources/reference).
REFERENCE_SAMPLES = 20


def _affine_encode(model) -> tuple[np.ndarray, np.ndarray]:
    """``(c, M)`` with ``encode(y) = c + M y`` (the rest convention), checked at random points."""
    n_x = model.n_x_
    c = np.asarray(model.encode(np.zeros((1, n_x))), dtype=float)[0]
    M = np.asarray(model.encode(np.eye(n_x)), dtype=float) - c
    M = M.T
    y = np.random.default_rng(0).normal(size=(3, n_x))
    got = np.asarray(model.encode(y), dtype=float)
    if not np.allclose(got, c + y @ M.T, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(got).max())):
        raise ValueError(f"{type(model).__name__}.encode is not affine in the start output: it cannot be an FMU init")
    return c, M


def _fmu_interface(like, n_u: int):
    """Inputs (names, units, bounds) and output units of the plant FMU ``like``."""
    md = fmpy.read_model_description(str(like))
    ins = [v for v in md.modelVariables if v.causality == "input" and v.type in ("Real", "Float64")]
    if len(ins) != n_u:
        raise ValueError(f"{like}: {len(ins)} real inputs, the predictor has {n_u}")
    inputs = [(v.name, v.unit or "", float(v.min) if v.min is not None else -math.inf,
               float(v.max) if v.max is not None else math.inf) for v in ins]
    outs = {v.name: (v.unit or "") for v in md.modelVariables if v.causality == "output"}
    return inputs, outs


def _initial_outputs(like, names) -> np.ndarray:
    """The outputs ``names`` of the FMU ``like`` right after its initialisation (its start state;
    for the project's plant FMUs the plant at rest at its start inputs)."""
    md = fmpy.read_model_description(str(like))
    have = {v.name for v in md.modelVariables if v.causality == "output"}
    missing = [n for n in names if n not in have]
    if missing:
        raise ValueError(f"y_start='like': {like} has no outputs {missing[:3]}{' ...' if len(missing) > 3 else ''}")
    step = md.defaultExperiment.stepSize if md.defaultExperiment and md.defaultExperiment.stepSize else None
    if step is None:
        raise ValueError(f"y_start='like': {like} gives no default step size to start it with")
    res = fmpy.simulate_fmu(str(like), stop_time=float(step), output_interval=float(step), output=list(names))
    return np.array([res[n][0] for n in names], dtype=float)


def surrogate_spec(predictor, *, name: str = "surrogate", input_names=None, input_units=None, input_bounds=None,
                   output_names=None, output_units=None, y_start=None, like=None,
                   description: str | None = None) -> FMUSpec:
    """The :class:`~fmu_models.packaging.spec.FMUSpec` of a predictor's surrogate FMU.

    Parameters
    ----------
    predictor : estimator with the CasadiForm capability
        Fitted; its ``dt_`` is the FMU's sample period and ``n_x_``, ``n_u_`` its output and
        input sizes (any object with these and the CasadiForm methods, e.g. a controller).
    name : str
        Model identifier (a C identifier); the FMU file is ``<name>_fmi<v>_cs.fmu``.
    input_names, input_units : sequence of str, optional
        One per input (default: from ``like``, else ``u[1]`` ... without units).
    input_bounds : (lo, hi) of arrays (n_u,), optional
        Closed input bounds in physical units (default: from ``like``, else none).
    output_names, output_units : sequence of str, optional
        One per predicted output (default names: ``layout_.state_names``, else ``y[1]`` ...;
        units: those of ``like``'s outputs of the same names, else none).
    y_start : array (n_x,) or "like", optional
        Default start output (the ``start.<output>`` parameters; default zeros); ``"like"``:
        the outputs of the same names of ``like`` after its initialisation (for a plant FMU of
        the project, the plant at rest at its start inputs, e.g. the arm's 144-entry rest state).
    like : path, optional
        The plant's FMU: inputs (names, units, min/max) and output units are copied from it
        where not given.
    description : str, optional
        The model description's ``description``.

    Returns
    -------
    FMUSpec
    """
    if not isinstance(predictor, CasadiForm):
        raise ValueError(f"an FMU is made of a fitted model in state-space form (CasadiForm), got {type(predictor).__name__}")
    n_x, n_u = int(predictor.n_x_), int(predictor.n_u_)
    dt = float(getattr(predictor, "dt_", float("nan")))
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"the predictor has no sample period (dt_ = {dt!r}): fit it on data with a dt")
    if not str(name).isidentifier():
        raise ValueError(f"name {name!r} is not a C identifier (the FMU's model identifier)")
    lo, hi = np.full(n_u, -math.inf), np.full(n_u, math.inf)
    names_u, units_u, like_out = [f"u[{i + 1}]" for i in range(n_u)], [""] * n_u, {}
    if like is not None:
        face, like_out = _fmu_interface(like, n_u)
        names_u, units_u = [f[0] for f in face], [f[1] for f in face]
        lo, hi = np.array([f[2] for f in face]), np.array([f[3] for f in face])
    names_u = list(input_names) if input_names is not None else names_u
    units_u = list(input_units) if input_units is not None else units_u
    if input_bounds is not None:
        lo, hi = (np.broadcast_to(np.asarray(b, dtype=float), (n_u,)).copy() for b in input_bounds)
    layout_names = tuple(getattr(getattr(predictor, "layout_", None), "state_names", ()) or ())
    if output_names is None:
        if layout_names:
            output_names = layout_names
        elif like_out and len(like_out) >= n_x:
            output_names = list(like_out)[:n_x]  # a plant FMU lists its state outputs first
        else:
            output_names = [f"y[{i + 1}]" for i in range(n_x)]
    output_names = list(output_names)
    output_units = list(output_units) if output_units is not None else [like_out.get(n, "") for n in output_names]
    for what, seq, n in (("input_names", names_u, n_u), ("input_units", units_u, n_u),
                         ("output_names", output_names, n_x), ("output_units", output_units, n_x)):
        if len(seq) != n:
            raise ValueError(f"{what}: {len(seq)} entries, the predictor has {n}")
    if len(set(names_u + output_names)) != n_u + n_x:
        raise ValueError(f"input and output names must be distinct, got {names_u} and {output_names}")
    if isinstance(y_start, str):
        if y_start != "like" or like is None:
            raise ValueError(f"y_start must be numbers, or 'like' with a plant FMU given as like=, got {y_start!r}")
        y_start = _initial_outputs(like, output_names)
    y0 = np.zeros(n_x) if y_start is None else np.asarray(y_start, dtype=float).ravel()
    if y0.shape != (n_x,) or not np.isfinite(y0).all():
        raise ValueError(f"y_start must be {n_x} finite numbers, got {y_start!r}")

    u_start = np.clip(0.0, lo, hi)
    inputs = tuple(Variable(n, start=float(s), min=float(a), max=float(b), unit=un, description="plant input")
                   for n, s, a, b, un in zip(names_u, u_start, lo, hi, units_u))
    states = tuple(Variable(n, unit=un, description="predicted output") for n, un in zip(output_names, output_units))
    params = tuple(Variable(f"start.{n}", start=float(v), unit=un, tunable=False,
                            description=f"start output {n} (the plant at rest there, zero input before)")
                   for n, v, un in zip(output_names, y0, output_units))

    F, H = to_casadi(predictor, "F"), output_function(predictor, "H")
    c, M = _affine_encode(predictor)
    n_z = int(predictor.n_z_)
    x_start, u, p, S = ca.MX.sym("x_start", n_x), ca.MX.sym("u", n_u), ca.MX.sym("p", n_x), ca.MX.sym("S", n_z)
    z0 = ca.DM(c) + ca.DM(M) @ p
    init = ca.Function(f"{name}_init", [x_start, u, p], [z0, H(z0), 0.0], ["x_start", "u", "p"], ["S0", "x0", "residual"])
    z1 = F(S, u)
    step = ca.Function(f"{name}_step", [S, u, p], [z1, H(z1), 0.0], ["S", "u", "p"], ["S1", "x1", "residual"])
    out = ca.Function(f"{name}_out", [x_start, p], [ca.MX(0, 1)], ["x", "p"], ["y"])
    text = description or (f"{type(predictor).__name__} surrogate ({n_x} outputs, {n_u} inputs, internal state of "
                           f"{n_z}, dt = {dt!r} s), exported by anchortools")
    return FMUSpec(plant_name=name, model_identifier=name, description=text, dt=dt, dt_param=-1, tol=0.0,
                   states=states, inputs=inputs, params=params, outputs=(), x_start_settable=False, n_sim=n_z,
                   init=init, step=step, out=out, rhs=None, reference_stop_time=REFERENCE_SAMPLES * dt)


def _reference(spec: FMUSpec) -> tuple[str, str]:
    """(ref.csv, ref.opt) of the surrogate: its own init and step from the start output under
    the start inputs (the plants' reference format; equal to ``predictor.rollout``)."""
    n = REFERENCE_SAMPLES
    p = [v.start for v in spec.params]
    u = [v.start for v in spec.inputs]
    z, y, _ = spec.init(np.zeros(spec.n_x), u, p)
    rows = [np.asarray(y).ravel()]
    for _ in range(n):
        z, y, _ = spec.step(z, u, p)
        rows.append(np.asarray(y).ravel())
    lines = [",".join(f'"{c}"' for c in ["time"] + [v.name for v in spec.states])]
    lines += [",".join(repr(float(v)) for v in [k * spec.dt, *rows[k]]) for k in range(n + 1)]
    opt = (f"StartTime, 0.0\nStopTime, {spec.reference_stop_time!r}\nStepSize, {spec.dt!r}\nRelTol, 1e-10\n"
           f"OutputIntervalLength, {spec.dt!r}\n")
    return "\n".join(lines) + "\n", opt


def to_fmu(predictor, out_dir, *, fmi_version: int = 2, name: str = "surrogate", options: BuildOptions = BuildOptions(),
           **interface) -> Path:
    """Build a Co-Simulation FMU of a fitted predictor (module docstring) and return its path.

    Parameters
    ----------
    predictor : estimator with the CasadiForm capability
        Fitted (e.g. ``anchortools.load_predictor(path)``).
    out_dir : str or Path
        Output folder (created); the file is ``<name>_fmi<v>_cs.fmu``.
    fmi_version : {2, 3}
        FMI version (Co-Simulation).
    name : str
        Model identifier (a C identifier).
    options : BuildOptions
        Compiler and flags.
    **interface
        ``input_names``, ``input_units``, ``input_bounds``, ``output_names``, ``output_units``,
        ``y_start``, ``like``, ``description`` of :func:`surrogate_spec`.

    Returns
    -------
    Path
    """
    spec = surrogate_spec(predictor, name=name, **interface)
    return build_fmu_from_spec(spec, None, out_dir, fmi_version=fmi_version, kind="cs", options=options,
                               reference=_reference(spec))


def _bounds(text: str | None, n_u: int):
    """``--bounds LO:HI[,LO:HI...]`` (one pair for every input, or one per input)."""
    if text is None:
        return None
    try:
        pairs = [tuple(float(v) for v in item.split(":")) for item in text.split(",")]
    except ValueError:
        raise ValueError(f"--bounds expects LO:HI pairs separated by commas, got {text!r}") from None
    if any(len(p) != 2 or not p[0] <= p[1] for p in pairs) or len(pairs) not in (1, n_u):
        raise ValueError(f"--bounds expects 1 or {n_u} pairs LO:HI with LO <= HI, got {text!r}")
    pairs = pairs * n_u if len(pairs) == 1 else pairs
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def run_cli(args) -> int:
    """Run ``anchortools fmu export MODEL.npz --fmi 2|3 --out DIR``: build the surrogate FMU of
    a saved predictor and print its path.

    Parameters
    ----------
    args : argparse.Namespace
        ``model``, ``fmi``, ``out``, ``name``, ``like``, ``inputs``, ``outputs``, ``bounds``,
        ``y_start`` (see ``anchortools fmu export --help``).

    Returns
    -------
    int
        Exit code: 0; bad input raises ``ValueError``/``OSError`` (one line, exit 2, from the CLI).
    """
    from anchortools import load_predictor

    predictor = load_predictor(args.model, allow_legacy=getattr(args, "allow_legacy", False))
    if not isinstance(predictor, CasadiForm):
        raise ValueError(f"{args.model}: a {type(predictor).__name__} has no state-space form (CasadiForm)")
    split = (lambda s: [v.strip() for v in s.split(",")] if s else None)
    y0 = None
    if args.y_start == "like":
        y0 = "like"
    elif args.y_start:
        try:
            y0 = [float(v) for v in args.y_start.split(",")]
        except ValueError:
            raise ValueError(f"--y-start expects comma-separated numbers, got {args.y_start!r}") from None
    path = to_fmu(predictor, args.out, fmi_version=args.fmi, name=args.name, like=args.like,
                  input_names=split(args.inputs), output_names=split(args.outputs),
                  input_bounds=_bounds(args.bounds, predictor.n_u_), y_start=y0)
    print(path)
    return 0
