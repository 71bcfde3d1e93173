"""``anchortools cosim``: run an FMU (ours or anyone's) with FMPy and store the result as a trajectory.

The input is a CSV (``--input``: header ``time,<input names>``) or a waveform per input
(``--waveform A,F,PHI,M``, repeated in input order: amplitude, frequency (Hz), phase (cycles)
and waveform index 1-3 of :func:`anchortools.data.inputs.command`, ramped over ``--t-ramp``), or
none (inputs keep their start values). The result is written as a one-trajectory D1 HDF5 file
(``--out``, e.g. ``run/D1_fmu.h5``) readable by :func:`anchortools.data.dataset_files.read_trajectories_file`.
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
    p.add_argument("fmu", metavar="FMU", help="path of the .fmu file")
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
