"""``anchortools cosim``: run an FMU (ours or anyone's) with FMPy and store the result as a trajectory.

The input is a CSV (``--input``: header ``time,<input names>``) or a waveform per input
(``--waveform A,F,PHI,M``, repeated in input order: amplitude, frequency (Hz), phase (cycles)
and waveform index 1-3 of :func:`anchortools.inputs.command`, ramped over ``--t-ramp``), or
none (inputs keep their start values). The result is written as a one-trajectory D1 HDF5 file
(``--out``, e.g. ``run/D1_fmu.h5``) readable by :func:`anchortools.dataset_files.read_trajectories_file`.
"""

from __future__ import annotations

from .text import plain_text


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


def _start_values(items) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {name}: {value!r} is not a number") from None
    return out


def run(args) -> int:
    """Run ``anchortools cosim``: simulate an FMU with FMPy and save the trajectory.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 1 when the FMU refuses the run or the inputs are bad.
    """
    import sys

    import fmpy
    import numpy as np
    from fmpy.fmi1 import FMICallException

    from fmu_models.packaging.cosim import read_input_csv, run_fmu, write_cosim_result

    try:
        start = _start_values(args.set)
        md = fmpy.read_model_description(args.fmu)
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        exp = md.defaultExperiment
        stop = args.stop_time if args.stop_time is not None else (float(exp.stopTime) if exp and exp.stopTime else 1.0)
        interval = args.output_interval if args.output_interval is not None else (
            float(exp.stepSize) if exp and exp.stepSize else stop / 500)
        signal = None
        if args.input:
            signal = read_input_csv(args.input, inputs)
        elif args.waveform:
            from anchortools.inputs import command

            if len(args.waveform) != len(inputs):
                raise ValueError(f"give one --waveform per input ({len(inputs)}: {inputs}), got {len(args.waveform)}")
            try:
                wf = np.array([[float(v) for v in w.split(",")] for w in args.waveform])
            except ValueError:
                raise ValueError("--waveform expects four numbers A,F,PHI,M") from None
            if wf.shape[1] != 4:
                raise ValueError("--waveform expects four numbers A,F,PHI,M")
            t = np.arange(int(round(stop / interval)) + 1) * interval
            u = command(t, wf[:, 0], wf[:, 1], wf[:, 2], wf[:, 3].astype(int), t_ramp=args.t_ramp)
            signal = np.zeros(t.size, dtype=[("time", float)] + [(n, float) for n in inputs])
            signal["time"] = t
            for i, n in enumerate(inputs):
                signal[n] = u[:, i]
        states = [n.strip() for n in args.states.split(",") if n.strip()] if args.states else None
        result = run_fmu(args.fmu, stop_time=stop, output_interval=interval, input_signal=signal, start_values=start,
                         state_names=states)
        path = write_cosim_result(result, args.out, start_values=start)
    except FMICallException as exc:  # the FMU refused a call; it logged why above
        print(f"anchortools cosim: the FMU refused the run: {exc}", file=sys.stderr)
        return 1
    except (ValueError, RuntimeError, FileNotFoundError, KeyError) as exc:
        print(f"anchortools cosim: {exc}", file=sys.stderr)
        return 1
    print(f"{path}: {result.time.size} samples of {result.x.shape[1]} states, dt = {result.time[1] - result.time[0]:g} s, "
          f"t = {result.time[0]:g} .. {result.time[-1]:g} s ({result.info['model_name']}, FMI {result.info['fmi_version']})")
    return 0
