"""FMU packaging of the catalogue plants (FMI 2.0 / 3.0 Co-Simulation, FMI 3.0 Model Exchange).

The same CasADi Functions the native simulators use are generated to C and wrapped by the
project's own FMI layer (``c/``: ``fmu_core`` + ``fmi2_api`` / ``fmi3_api``)::

    from fmu_models.packaging import build_fmu
    path = build_fmu("van_der_pol", "/tmp/fmus", fmi_version=3, kind="cs")

* :mod:`.spec`              -- :class:`FMUSpec`: the plant's FMU interface + name, dt, step Function
* :mod:`.model_description` -- modelDescription.xml and buildDescription.xml
* :mod:`.build`             -- code generation, compiling (through :mod:`fmu_models.compile_cache`),
  reference result, zip
* :mod:`.cosim`             -- run any FMU with FMPy and store the result as a D1 trajectory file;
  :class:`~.cosim.FMUSimulator`, a Co-Simulation FMU stepped one sample at a time
* :mod:`.me_simulator`      -- :class:`~.me_simulator.MESimulator`, a Model Exchange FMU stepped by RK4
* :mod:`.instance`          -- :class:`~.instance.FMUInstance`, the lifecycle both simulators share
* :mod:`.guard`             -- the FMI state machine on the importer's side: every call of an FMPy
  instance checked and its status followed (one-line :class:`~.guard.FMUCallError`)
* :mod:`.extraction`        -- extracted FMU folders per process, removed on close, at exit and,
  after a kill, by the next process
* :mod:`.importers`         -- second, independent FMU importers (C master, libcosim, FMU container)
"""

from __future__ import annotations

from pathlib import Path

from ..catalog import make_plant
from .build import BuildOptions, build_fmu_from_spec
from .spec import FMUSpec, Variable, fmu_spec

__all__ = ["build_fmu", "build_fmu_from_spec", "BuildOptions", "FMUSpec", "Variable", "fmu_spec"]


def build_fmu(plant_name: str, out_dir, fmi_version: int = 2, kind: str = "cs", *, plant=None,
              options: BuildOptions = BuildOptions()) -> Path:
    """Build the FMU of a catalogue plant and return the path of the ``.fmu`` file.

    Parameters
    ----------
    plant_name : str
        A name of :data:`fmu_models.catalog.PLANTS`.
    out_dir : path
        Output folder (created); the file is ``<plant>_fmi<v>_<kind>.fmu``.
    fmi_version : {2, 3}
    kind : {"cs", "me"}
        Co-Simulation (every plant) or Model Exchange (FMI 3, ODE plants).
    plant : Plant, optional
        A configured instance to package instead of the catalogue default (same name); its
        parameters become the parameter start values.
    options : BuildOptions, default=BuildOptions()
        Compiler and flags.

    Returns
    -------
    Path
    """
    if plant is None:
        plant = make_plant(plant_name)
    elif plant.name != plant_name:
        raise ValueError(f"plant instance is {plant.name!r}, not {plant_name!r}")
    return build_fmu_from_spec(fmu_spec(plant), plant, out_dir, fmi_version=fmi_version, kind=kind, options=options)
