"""``anchortools fmu``: list the plants and build their FMUs.

``anchortools fmu list`` prints the catalogue's plant names, one a line.
``anchortools fmu build PLANT --out DIR [--fmi 2|3] [--kind cs|me]`` builds
``DIR/<PLANT>_fmi<v>_<kind>.fmu`` from the plant's CasADi Functions (Co-Simulation for every
plant, Model Exchange for the ODE plants with FMI 3) and prints its path.
``anchortools fmu export MODEL.npz --out DIR [--fmi 2|3] [--like PLANT.fmu]`` builds the
Co-Simulation FMU of a saved predictor (inputs with their bounds, the predicted outputs, the
internal state inside, sample period dt) with the action of the ``anchortools.fmu_actions``
entry point ``export`` (:func:`export.fmu_export.run_cli`) and prints its path.
"""

from __future__ import annotations

from anchortools.cli.errors import report
from anchortools.cli.options import add_allow_legacy_argument
from anchortools.cli.text import plain_text

#: Entry points of actions other packages implement (``name = "module:function"``, called with the
#: parsed arguments); anchortools defines their options and never imports them otherwise.
ACTION_GROUP = "anchortools.fmu_actions"


def register(subparsers) -> None:
    """Add the ``fmu`` subcommand to the ``anchortools`` parser.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's subcommands; the new parser's ``func`` runs the command.
    """
    p = subparsers.add_parser(
        "fmu",
        help="list the plants and build their FMUs (FMI 2.0/3.0)",
        description=plain_text(__doc__),
        epilog="example: anchortools fmu build van_der_pol --out fmus --fmi 3 --kind cs",
    )
    sub = p.add_subparsers(dest="fmu_command", metavar="ACTION")
    ls = sub.add_parser("list", help="print the plant names, one a line")
    ls.set_defaults(func=run_list)
    b = sub.add_parser("build", help="build one FMU")
    b.add_argument("plant", metavar="PLANT", help="plant name (see `anchortools fmu list`)")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default: 2)")
    b.add_argument("--kind", choices=("cs", "me"), default="cs",
                   help="cs = Co-Simulation (default), me = Model Exchange (FMI 3, ODE plants)")
    b.set_defaults(func=run_build)
    e = sub.add_parser("export", help="build the Co-Simulation FMU of a saved predictor (needs the export package)")
    e.add_argument("model", metavar="MODEL", help="saved predictor (.npz, anchortools.save_predictor)")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default: 2)")
    e.add_argument("--name", default="surrogate", help="model identifier, a C identifier (default: surrogate)")
    e.add_argument("--like", metavar="FMU", help="the plant's FMU: input names, units and bounds, output units")
    e.add_argument("--inputs", metavar="NAMES", help="comma-separated input names (default: --like's, else u[1], ...)")
    e.add_argument("--outputs", metavar="NAMES", help="comma-separated output names (default: the model's state names)")
    e.add_argument("--bounds", metavar="LO:HI[,LO:HI...]", help="input bounds, one pair for all or one per input")
    e.add_argument("--y-start", metavar="VALUES",
                   help="comma-separated default start output (default: zeros), or 'like': the --like FMU's "
                        "outputs after its initialisation (the plant at rest)")
    add_allow_legacy_argument(e)
    e.set_defaults(func=run_export)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_list(args) -> int:
    """Run ``anchortools fmu list``: print the catalogue's plant names, one a line.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0.
    """
    from fmu_models.catalog import plant_names

    for name in plant_names():
        print(name)
    return 0


def run_build(args) -> int:
    """Run ``anchortools fmu build``: build one plant's FMU and print its path.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 for an unknown plant or a failed build.
    """
    from fmu_models.catalog import plant_names, unknown_plant_message
    from fmu_models.packaging import build_fmu

    if args.plant not in plant_names():
        return report("fmu build", unknown_plant_message(args.plant))
    try:
        path = build_fmu(args.plant, args.out, fmi_version=args.fmi, kind=args.kind)
    except (ValueError, RuntimeError, OSError) as exc:
        return report("fmu build", exc)
    print(path)
    return 0


def run_export(args) -> int:
    """Run ``anchortools fmu export`` through the ``export`` action of :data:`ACTION_GROUP`.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command-line arguments.

    Returns
    -------
    int
        Exit code: 0 on success, 2 (one line) without the export package, for a bad model
        file or options, or a failed build.
    """
    from importlib.metadata import entry_points

    action = next((ep for ep in entry_points(group=ACTION_GROUP) if ep.name == "export"), None)
    if action is None:
        return report("fmu export", "no FMU exporter installed (the export package registers the entry point "
                                    f"{ACTION_GROUP}:export; reinstall anchortools)")
    try:
        return int(action.load()(args) or 0)
    except (ValueError, RuntimeError, OSError) as exc:
        return report("fmu export", exc)
