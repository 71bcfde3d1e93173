"""``anchortools cosim``: run an FMU (ours or anyone's) with FMPy and store the result as a trajectory.

The input is a CSV (``--input``: header ``time,<input names>``) or a waveform per input
(``--waveform A,F,PHI,M``, repeated in input order: amplitude, frequency (Hz), phase (cycles)
and waveform index 1-3 of :func:`anchortools.data.inputs.command`, ramped over ``--t-ramp``), or
none (inputs keep their start values). The result is written as a one-trajectory D1 HDF5 file
(``--out``, e.g. ``run/D1_fmu.h5``) readable by :func:`anchortools.data.dataset_files.read_trajectories_file`.

``anchortools cosim SYSTEM.ssp --out FILE.h5`` runs an SSP 1.0 system of FMUs
(:mod:`fmu_models.packaging.ssp`: connections and parameter values checked first) on libcosim
when every FMU is FMI 2.0, else in an fmu-manipulation-toolbox container (``--engine``
chooses); ``--input``/``--waveform`` drive the system inputs, sampled at the communication
steps (``--step-size``, default the file's or the FMUs' common step). Every component output
is stored (``component.variable``), and ``--record DIR`` writes a Rerun recording (a
``surrogate`` component shown as the prediction of the ``plant`` outputs of the same names).
``--ssp-from side-by-side|feedback PLANT.fmu OTHER.fmu`` writes the SSP file first (plant and
surrogate driven by the same inputs, or plant and controller in feedback).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from anchortools.cli.errors import report
from anchortools.cli.options import start_values
from anchortools.cli.text import plain_text


def register(subparsers) -> None:
    """Add the ``cosim`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "cosim",
        help="simulate an FMU with FMPy and store the result as a trajectory",
        description=plain_text(__doc__),
        epilog="example: anchortools cosim fmus/van_der_pol_fmi2_cs.fmu --waveform 0.5,0.2,0,1 --stop-time 10 --out run/vdp.h5",
    )
    p.add_argument("fmu", metavar="FMU|SSP", help="path of the .fmu file, or of an .ssp system")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--input", metavar="CSV", help="input signal CSV (time + input columns)")
    src.add_argument("--waveform", metavar="A,F,PHI,M", action="append",
                     help="waveform of one input (repeat once per input, in order)")
    p.add_argument("--t-ramp", type=float, default=0.5, help="waveform ramp duration in s (default: 0.5)")
    p.add_argument("--stop-time", type=float, default=None, help="stop time in s (default: the FMU's)")
    p.add_argument("--output-interval", type=float, default=None, help="output interval in s (default: the FMU's step size)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="start value of a parameter, start state or input (repeatable)")
    p.add_argument("--states", default=None, metavar="NAMES",
                   help="comma-separated variables stored as the state (default: the FMU's outputs, or its "
                        "continuous states if it has none; for anchortools FMUs the plant state)")
    p.add_argument("--out", required=True, help="output HDF5 file")
    p.add_argument("--engine", choices=("auto", "libcosim", "container"), default="auto",
                   help="SSP systems: libcosim (FMI 2.0 systems; the default for them) or an fmucontainer")
    p.add_argument("--step-size", type=float, default=None, help="SSP systems: communication step in s")
    p.add_argument("--record", metavar="DIR", default=None, help="SSP systems: also write a Rerun recording into DIR")
    p.add_argument("--ssp-from", nargs=3, metavar=("KIND", "PLANT", "OTHER"), default=None,
                   help="write the SSP file first: KIND side-by-side (PLANT and its surrogate OTHER driven by the "
                        "same inputs) or feedback (PLANT and controller OTHER)")
    p.set_defaults(func=run)


def _waveforms(items, n_inputs: int, inputs) -> np.ndarray:
    if len(items) != n_inputs:
        raise ValueError(f"give one --waveform per input ({n_inputs}: {inputs}), got {len(items)}")
    rows = []
    for item in items:
        try:
            row = [float(v) for v in item.split(",")]
        except ValueError:
            raise ValueError(f"--waveform expects four numbers A,F,PHI,M, got {item!r}") from None
        if len(row) != 4 or not np.isfinite(row).all():
            raise ValueError(f"--waveform expects four finite numbers A,F,PHI,M, got {item!r}")
        if not row[3].is_integer() or int(row[3]) not in (1, 2, 3):
            raise ValueError(f"--waveform {item}: the waveform index M must be an integer 1, 2 or 3, got {item.split(',')[3]}")
        rows.append(row)
    return np.array(rows)


def run(args) -> int:
    """Run ``anchortools cosim``: simulate an FMU with FMPy and save the trajectory.

    Everything is checked before the simulation starts (:func:`~fmu_models.packaging.cosim.check_run`).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 (one line on stderr) for bad options, a bad FMU or input
        file, a run the FMU refuses, or a full disk.
    """
    if args.fmu.endswith(".ssp") or args.ssp_from:
        return run_system(args)
    from fmpy.fmi1 import FMICallException

    from fmu_models.packaging.cosim import (
        check_run,
        read_fmu_description,
        read_input_csv,
        run_fmu,
        write_cosim_result,
    )

    try:
        if Path(args.out).is_dir():
            raise IsADirectoryError(f"--out {args.out} is a folder; give the name of the HDF5 file to write "
                                    f"(e.g. {Path(args.out) / 'cosim.h5'})")
        start = start_values(args.set)
        if not (np.isfinite(args.t_ramp) and args.t_ramp >= 0):
            raise ValueError(f"--t-ramp must be a finite duration >= 0 s, got {args.t_ramp!r}")
        md = read_fmu_description(args.fmu)
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        exp = md.defaultExperiment
        stop = args.stop_time if args.stop_time is not None else (float(exp.stopTime) if exp and exp.stopTime else 1.0)
        interval = args.output_interval if args.output_interval is not None else (
            float(exp.stepSize) if exp and exp.stepSize else stop / 500)
        try:
            n = check_run(md, start_time=0.0, stop_time=stop, output_interval=interval, start_values=start)
        except ValueError as exc:  # in the options' words
            msg = str(exc).replace("the stop time", "--stop-time").replace("the output interval", "--output-interval")
            raise ValueError(msg[0].lower() + msg[1:]) from None
        signal = None
        if args.input:
            signal = read_input_csv(args.input, inputs)
        elif args.waveform:
            from anchortools.data.inputs import command

            wf = _waveforms(args.waveform, len(inputs), inputs)
            t = np.arange(n + 1) * interval
            u = command(t, wf[:, 0], wf[:, 1], wf[:, 2], wf[:, 3].astype(int), t_ramp=args.t_ramp)
            signal = np.zeros(t.size, dtype=[("time", float)] + [(name, float) for name in inputs])
            signal["time"] = t
            for i, name in enumerate(inputs):
                signal[name] = u[:, i]
        states = [name.strip() for name in args.states.split(",") if name.strip()] if args.states else None
        result = run_fmu(args.fmu, stop_time=stop, output_interval=interval, input_signal=signal, start_values=start,
                         state_names=states)
        path = write_cosim_result(result, args.out, start_values=start)
    except FMICallException as exc:  # the FMU refused a call; it logged why above
        return report("cosim", f"the FMU refused the run: {exc}")
    except (ValueError, RuntimeError, OSError, KeyError) as exc:
        return report("cosim", exc)
    print(f"{path}: {result.time.size} samples of {result.x.shape[1]} states, dt = {result.time[1] - result.time[0]:g} s, "
          f"t = {result.time[0]:g} .. {result.time[-1]:g} s ({result.info['model_name']}, FMI {result.info['fmi_version']})")
    return 0


def _system_inputs(args, system, n: int, h: float) -> dict:
    """Signals of the system inputs at the n + 1 step times, from --input or --waveform."""
    t = system.start_time + np.arange(n + 1) * h
    names = list(system.inputs)
    if args.input:
        from fmu_models.packaging.cosim import read_input_csv

        sig = read_input_csv(args.input, names)
        missing = [m for m in names if m not in sig.dtype.names]
        if missing:
            raise ValueError(f"{args.input}: no columns for the system inputs {missing}")
        return {m: np.interp(t, sig["time"], sig[m]) for m in names}
    if args.waveform:
        from anchortools.data.inputs import command

        wf = _waveforms(args.waveform, len(names), names)
        u = command(t - t[0], wf[:, 0], wf[:, 1], wf[:, 2], wf[:, 3].astype(int), t_ramp=args.t_ramp)
        return {m: u[:, i] for i, m in enumerate(names)}
    return {}


def _cosserat_layout(names):
    """The rod layout when ``names`` are exactly the arm FMU's state outputs
    (``point<k>.<field>[<i>]`` in storage order, 24 per point), else None."""
    from fmu_models.layout import COSSERAT_FIELDS, StateLayout

    n_points, rest = divmod(len(names), 24)
    if rest or n_points < 2:
        return None
    expected = [f"point{k}.{f}[{i + 1}]" for k in range(n_points) for f, size in COSSERAT_FIELDS.items()
                for i in range(size)]
    if list(names) != expected:
        return None
    return StateLayout(n_x=len(names), n_points=n_points, fields=dict(COSSERAT_FIELDS), rotation_order="F")


def record_system(result, out_dir) -> list:
    """A Rerun recording of a system run: the ``plant`` outputs that the ``surrogate`` also has
    (same names) as the truth and the surrogate's as its prediction -- drawn as the rod
    (backbone, tip path, tip and shape errors) when they are the continuum arm's state outputs
    -- or, without such pairs, every output as the truth.

    Parameters
    ----------
    result : fmu_models.packaging.ssp.SystemResult
        The run.
    out_dir : path
        Folder of the recording (created).

    Returns
    -------
    list of Path
    """
    from anchortools.io.recording import record_rollouts, record_state_trajectories

    names = set(result.names)
    paired = [m[len("plant."):] for m in result.names
              if m.startswith("plant.") and "surrogate." + m[len("plant."):] in names]
    dt = float(result.time[1] - result.time[0]) if result.time.size > 1 else 1.0
    u = result.u if result.u.shape[1] else np.zeros((result.time.size, 1))
    if paired:
        x = np.column_stack([result["plant." + m] for m in paired])
        pred = np.column_stack([result["surrogate." + m] for m in paired])
        layout = _cosserat_layout(paired)
        if layout is not None:
            return record_rollouts(out_dir, (x[None], u[None]), {"surrogate": pred[None]}, layout=layout, dt=dt,
                                   names=["system"])
        return record_state_trajectories(out_dir, (x[None], u[None]), {"surrogate": pred[None]}, dt=dt,
                                         state_names=paired, names=["system"])
    return record_state_trajectories(out_dir, (result.values[None], u[None]), dt=dt, state_names=list(result.names),
                                     names=["system"])


def run_system(args) -> int:
    """Run ``anchortools cosim SYSTEM.ssp``: an SSP system on libcosim or an fmucontainer.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 (one line on stderr) for a bad SSP file, options or input,
        a failed run or a full disk.
    """
    from fmu_models.packaging.ssp import (feedback_ssp, read_ssp, run_ssp, side_by_side_ssp, step_size_of,
                                          write_system_result)

    try:
        if args.set or args.states:
            raise ValueError("--set and --states are for single FMUs; give parameter values in the SSP file")
        if args.ssp_from:
            kind, plant, other = args.ssp_from
            writers = {"side-by-side": side_by_side_ssp, "feedback": feedback_ssp}
            if kind not in writers:
                raise ValueError(f"--ssp-from KIND must be side-by-side or feedback, got {kind!r}")
            if not args.fmu.endswith(".ssp"):
                raise ValueError(f"with --ssp-from the first argument is the .ssp file to write, got {args.fmu!r}")
            writers[kind](args.fmu, plant, other, stop_time=args.stop_time, step_size=args.step_size)
        system = read_ssp(args.fmu)
        h = step_size_of(system, args.step_size)
        stop = args.stop_time if args.stop_time is not None else system.stop_time
        if stop is None:
            raise ValueError(f"{args.fmu}: the file gives no stop time: give --stop-time")
        n = int(round((stop - system.start_time) / h))
        result = run_ssp(args.fmu, stop_time=stop, step_size=h, engine=args.engine,
                         inputs=_system_inputs(args, system, max(n, 1), h))
        path = write_system_result(result, args.out, source=args.fmu)
        recorded = record_system(result, args.record) if args.record else []
    except (ValueError, RuntimeError, OSError, KeyError) as exc:
        return report("cosim", exc)
    print(f"{path}: {result.time.size} samples of {len(result.names)} outputs of {len(system.components)} FMUs, "
          f"step {h:g} s, t = {result.time[0]:g} .. {result.time[-1]:g} s ({result.engine})"
          + (f"; recording {recorded[0]}" if recorded else ""))
    return 0
