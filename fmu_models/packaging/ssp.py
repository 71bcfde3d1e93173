"""Systems of FMUs in SSP 1.0 files (System Structure and Parameterization): read and check,
write for the common cases, run on an existing co-simulation engine.

An ``.ssp`` file is a zip archive holding ``SystemStructure.ssd`` (the system: components,
their connectors, connections, parameter values, default experiment) and the FMUs it names
(``resources/<component>.fmu``). Only the flat case is read: one ``ssd:System`` of FMU
components (``type="application/x-fmu-sharedlibrary"``), system-level input connectors (the
external inputs), connections, and parameter values as inline ``ssv:ParameterSet`` bindings
or ``.ssv`` files inside the archive.

**Checks** (:func:`read_ssp`, each failure one line naming the file): well-formed XML in the
SSD 1.0 namespace with no DTD or entity declarations (parsed with :mod:`xml.etree` after the
text is checked for ``<!DOCTYPE``/``<!ENTITY``: defusedxml is not installed, and expat then
has nothing to expand or fetch); every component's FMU in the archive; every connector and
connection end a variable of its FMU with the matching causality (output or system input ->
input); the same unit and type at both ends of a connection, scalars only (sizes 1); each
input driven once; parameter values on parameters, inputs or exact start values (an ODE
plant's initial state) of the FMU, finite numbers.

**Engines** (:func:`run_ssp`; no master algorithm of the project): libcosim for systems of
FMI 2.0 FMUs (``CosimExecution.from_ssp_file`` on the extracted archive, external inputs by
its override manipulator), else fmu-manipulation-toolbox's container (the checked system
translated to its JSON description, built by ``fmucontainer`` and run with FMPy). Both run in
child processes. The result holds every component output after each communication step.

**Writing** (:func:`write_ssp`, :func:`side_by_side_ssp`, :func:`feedback_ssp`): a plant and
its surrogate driven by the same inputs, or a plant and a controller in feedback.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import fmpy
import numpy as np

from ..files import atomic_write

__all__ = ["SSPError", "SSPSystem", "SystemResult", "read_ssp", "write_ssp", "side_by_side_ssp", "feedback_ssp",
           "run_ssp", "write_system_result", "step_size_of"]

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
FMU_TYPE = "application/x-fmu-sharedlibrary"
#: Annotation of the default experiment holding the communication step (SSP 1.0 has none).
STEP_ANNOTATION = "org.anchortools.step"
_KIND_OF_CAUSALITY = {"input": "input", "output": "output", "parameter": "parameter",
                      "calculatedParameter": "calculatedParameter"}


class SSPError(ValueError):
    """A bad SSP file (one line, naming the file)."""


@dataclass(frozen=True)
class Variable:
    """One scalar variable of a component's FMU: ``name``, ``causality``, ``type``
    (``Real``/``Float64``...), ``unit`` (empty: none), ``scalar`` (False for FMI 3 arrays) and
    ``exact_start`` (its start value is an exact, settable one: ``initial="exact"``)."""

    name: str
    causality: str
    type: str
    unit: str
    scalar: bool
    exact_start: bool = False


@dataclass(frozen=True)
class Component:
    """A component: its ``name``, ``source`` inside the archive, FMI version (2 or 3), sample
    step of its default experiment (s, or None), variables by name and parameter values."""

    name: str
    source: str
    fmi_version: int
    step_size: float | None
    variables: dict
    parameters: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SSPSystem:
    """A checked system (:func:`read_ssp`).

    Parameters
    ----------
    path : Path
        The ``.ssp`` file.
    name : str
        Name of the ``ssd:System``.
    components : dict of str -> Component
        In document order.
    inputs : tuple of str
        System-level input connectors (external inputs).
    connections : tuple of ((str or None, str), (str, str))
        ``((start element, start connector), (end element, end connector))``; element None is
        the system itself (a system input).
    start_time, stop_time : float
        Default experiment (s); stop time None when the file gives none.
    step_size : float or None
        Communication step (s) from the file's annotation, or None.
    """

    path: Path
    name: str
    components: dict
    inputs: tuple
    connections: tuple
    start_time: float
    stop_time: float | None
    step_size: float | None

    @property
    def fmi_versions(self) -> set:
        return {c.fmi_version for c in self.components.values()}

    def outputs(self) -> list[str]:
        """Every component output as ``"<component>.<variable>"``, components in order."""
        return [f"{c.name}.{v.name}" for c in self.components.values() for v in c.variables.values()
                if v.causality == "output"]

    def driven_by(self, system_input: str) -> list[tuple[str, str]]:
        """(component, input) pairs a system input is connected to.

        Parameters
        ----------
        system_input : str
            Name of a system input connector.

        Returns
        -------
        list of (str, str)
        """
        return [end for start, end in self.connections if start == (None, system_input)]


@dataclass(frozen=True)
class SystemResult:
    """Outcome of :func:`run_ssp`, sampled after each communication step (libcosim initialises
    the FMUs inside its first step, so the start is not observable there).

    Parameters
    ----------
    time : array (n,)
        ``start + k * step`` (s) for k = 1 .. n.
    names : tuple of str
        The recorded outputs, ``component.variable``.
    values : array (n, len(names))
        Their values after each step.
    input_names : tuple of str
        The system inputs.
    u : array (n, n_in)
        Row k: the input held from ``time[k]`` on (the trajectory convention
        ``x[k + 1] = f(x[k], u[k])``).
    engine : str
        ``"libcosim"`` or ``"container"``.
    """

    time: np.ndarray
    names: tuple
    values: np.ndarray
    input_names: tuple
    u: np.ndarray
    engine: str

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[:, self.names.index(name)]


# ---------------------------------------------------------------------- reading
def _parse_xml(text: bytes, where: str) -> ET.Element:
    """Parse with xml.etree after refusing DTDs and entities (nothing to expand or fetch)."""
    if re.search(rb"<!\s*(DOCTYPE|ENTITY)", text, re.IGNORECASE):
        raise SSPError(f"{where}: DTDs and entity declarations are not accepted")
    try:
        return ET.fromstring(text)
    except ET.ParseError as exc:
        raise SSPError(f"{where}: not well-formed XML ({exc})") from None


def _fmu_variables(md) -> dict:
    return {v.name: Variable(v.name, v.causality, v.type, v.unit or (v.declaredType.unit if v.declaredType else "") or "",
                             not getattr(v, "dimensions", None), v.initial == "exact") for v in md.modelVariables}


def _parameter_values(node: ET.Element, archive: zipfile.ZipFile, where: str) -> dict:
    """name -> float of the ``ssd:ParameterBindings`` under ``node`` (inline or ``.ssv`` in the archive)."""
    values = {}
    for binding in node.findall(f"{{{SSD}}}ParameterBindings/{{{SSD}}}ParameterBinding"):
        prefix = binding.get("prefix", "")
        source = binding.get("source")
        if source:
            if source not in archive.namelist():
                raise SSPError(f"{where}: parameter file {source!r} is not in the archive")
            pset = _parse_xml(archive.read(source), f"{where}: {source}")
        else:
            pset = binding.find(f"{{{SSD}}}ParameterValues/{{{SSV}}}ParameterSet")
            if pset is None:
                raise SSPError(f"{where}: a ParameterBinding without source has no inline ssv:ParameterSet")
        if pset.tag != f"{{{SSV}}}ParameterSet":
            raise SSPError(f"{where}: parameter values must be an ssv:ParameterSet, got <{pset.tag}>")
        for par in pset.findall(f"{{{SSV}}}Parameters/{{{SSV}}}Parameter"):
            real = par.find(f"{{{SSV}}}Real")
            name = prefix + par.get("name", "")
            if real is None:
                raise SSPError(f"{where}: parameter {name!r} is not an ssv:Real (only real parameters are supported)")
            try:
                value = float(real.get("value", "nan"))
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise SSPError(f"{where}: parameter {name!r} has no finite value ({real.get('value')!r})")
            values[name] = value
    return values


def read_ssp(path) -> SSPSystem:
    """Read and check an SSP file (module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` archive.

    Returns
    -------
    SSPSystem

    Raises
    ------
    SSPError
        One line, naming the file, for anything the module docstring's checks refuse.
    FileNotFoundError
        If there is no file at ``path``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such SSP file")
    try:
        archive = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise SSPError(f"{path}: not an SSP archive (not a zip file)") from None
    with archive:
        if "SystemStructure.ssd" not in archive.namelist():
            raise SSPError(f"{path}: no SystemStructure.ssd in the archive")
        where = f"{path}: SystemStructure.ssd"
        root = _parse_xml(archive.read("SystemStructure.ssd"), where)
        if root.tag != f"{{{SSD}}}SystemStructureDescription":
            raise SSPError(f"{where}: root element is <{root.tag}>, not an SSP 1.0 ssd:SystemStructureDescription")
        if root.get("version") not in ("1.0", "1.0.1"):
            raise SSPError(f"{where}: version {root.get('version')!r}, expected SSP 1.0")
        system = root.find(f"{{{SSD}}}System")
        if system is None:
            raise SSPError(f"{where}: no ssd:System")
        if system.find(f"{{{SSD}}}Elements/{{{SSD}}}System") is not None:
            raise SSPError(f"{where}: nested systems are not supported (one flat ssd:System of FMUs)")
        components = {}
        tmp = Path(tempfile.mkdtemp(prefix="anchortools_ssp_read_"))
        try:
            for comp in system.findall(f"{{{SSD}}}Elements/{{{SSD}}}Component"):
                components[comp.get("name")] = _component(comp, archive, tmp, where, components)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if not components:
            raise SSPError(f"{where}: the system has no FMU component")
        inputs = []
        for con in system.findall(f"{{{SSD}}}Connectors/{{{SSD}}}Connector"):
            if con.get("kind") != "input":
                raise SSPError(f"{where}: system connector {con.get('name')!r} is {con.get('kind')!r}; only system inputs "
                               "are supported (component outputs are all recorded)")
            inputs.append(con.get("name"))
        connections = tuple(_connection(c, components, inputs, where)
                            for c in system.findall(f"{{{SSD}}}Connections/{{{SSD}}}Connection"))
        ends = [end for _, end in connections]
        twice = sorted({f"{e}.{c}" for e, c in ends if ends.count((e, c)) > 1})
        if twice:
            raise SSPError(f"{where}: input {twice[0]} is driven by more than one connection")
        unused = [n for n in inputs if not any(s == (None, n) for s, _ in connections)]
        if unused:
            raise SSPError(f"{where}: system input {unused[0]!r} is connected to nothing")
        exp = root.find(f"{{{SSD}}}DefaultExperiment")
        start, stop, step = 0.0, None, None
        if exp is not None:
            start = _number(exp.get("startTime", "0"), "startTime", where)
            stop = _number(exp.get("stopTime"), "stopTime", where) if exp.get("stopTime") else None
            ann = exp.find(f"{{{SSD}}}Annotations/{{{SSC}}}Annotation[@type='{STEP_ANNOTATION}']")
            if ann is not None and ann.find("Step") is not None:
                step = _number(ann.find("Step").get("size"), "step size", where)
        return SSPSystem(path, system.get("name", ""), components, tuple(inputs), connections, start, stop, step)


def _number(text, what: str, where: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise SSPError(f"{where}: {what} {text!r} is not a number") from None
    if not math.isfinite(v) or (what == "step size" and v <= 0):
        raise SSPError(f"{where}: {what} {text!r} is not a finite{' positive' if what == 'step size' else ''} number")
    return v


def _component(comp: ET.Element, archive, tmp: Path, where: str, seen: dict) -> Component:
    name, source = comp.get("name"), comp.get("source")
    if not name or not source:
        raise SSPError(f"{where}: a component needs a name and a source")
    if name in seen:
        raise SSPError(f"{where}: two components are named {name!r}")
    if comp.get("type", FMU_TYPE) != FMU_TYPE:
        raise SSPError(f"{where}: component {name!r} has type {comp.get('type')!r}; only FMUs ({FMU_TYPE}) are supported")
    if source not in archive.namelist():
        raise SSPError(f"{where}: component {name!r}: FMU {source!r} is not in the archive")
    fmu = tmp / f"{name}.fmu"
    fmu.write_bytes(archive.read(source))
    try:
        md = fmpy.read_model_description(str(fmu), validate=False)
    except Exception as exc:  # fmpy raises many kinds for a bad FMU
        raise SSPError(f"{where}: component {name!r}: {source} is not a readable FMU ({exc})") from None
    if md.coSimulation is None:
        raise SSPError(f"{where}: component {name!r}: {source} is not a Co-Simulation FMU")
    variables = _fmu_variables(md)
    for con in comp.findall(f"{{{SSD}}}Connectors/{{{SSD}}}Connector"):
        cname, kind = con.get("name"), con.get("kind")
        v = variables.get(cname)
        if v is None:
            raise SSPError(f"{where}: unknown connector {name}.{cname}: {source} has no variable {cname!r}")
        if _KIND_OF_CAUSALITY.get(v.causality) != kind:
            raise SSPError(f"{where}: connector {name}.{cname} is declared {kind!r} but is a{'n' if v.causality[0] in 'aeiou' else ''} "
                           f"{v.causality} of {source}")
        real = next((c for c in con if c.tag in (f"{{{SSC}}}Real", f"{{{SSC}}}Float64")), None)
        if real is not None and real.get("unit") and real.get("unit") != v.unit:
            raise SSPError(f"{where}: unit mismatch: connector {name}.{cname} is declared in {real.get('unit')!r}, "
                           f"the FMU variable in {v.unit or 'no unit'!r}")
    params = _parameter_values(comp, archive, f"{where}: component {name!r}")
    for pname in params:
        v = variables.get(pname)
        if v is None or not (v.causality in ("parameter", "input") or v.exact_start):
            raise SSPError(f"{where}: parameter value for {name}.{pname}: "
                           + ("no such variable" if v is None else f"it is an {v.causality} without an exact start value, "
                              "not a parameter, input or settable start value"))
    step = md.defaultExperiment.stepSize if md.defaultExperiment else None
    return Component(name, source, int(md.fmiVersion[0]), float(step) if step else None, variables, params)


def _connection(c: ET.Element, components: dict, inputs: list, where: str):
    start_el, start_con, end_el, end_con = (c.get(a) for a in ("startElement", "startConnector", "endElement", "endConnector"))
    text = f"{start_el or '(system)'}.{start_con} -> {end_el or '(system)'}.{end_con}"
    if not start_con or not end_con:
        raise SSPError(f"{where}: connection {text} needs a startConnector and an endConnector")
    if end_el is None:
        raise SSPError(f"{where}: connection {text}: system outputs are not supported (component outputs are all recorded)")
    for el in (start_el, end_el):
        if el is not None and el not in components:
            raise SSPError(f"{where}: connection {text}: no component {el!r}")
    end = components[end_el].variables.get(end_con)
    if end is None:
        raise SSPError(f"{where}: connection {text}: unknown connector {end_el}.{end_con}")
    if end.causality != "input":
        raise SSPError(f"{where}: causality mismatch in connection {text}: the end {end_el}.{end_con} is an {end.causality}, not an input")
    if start_el is None:
        if start_con not in inputs:
            raise SSPError(f"{where}: connection {text}: unknown connector {start_con!r} of the system (not a system input)")
        start = None
    else:
        start = components[start_el].variables.get(start_con)
        if start is None:
            raise SSPError(f"{where}: connection {text}: unknown connector {start_el}.{start_con}")
        if start.causality != "output":
            raise SSPError(f"{where}: causality mismatch in connection {text}: the start {start_el}.{start_con} is "
                           f"a{'n' if start.causality[0] in 'aeiou' else ''} {start.causality}, not an output")
        if start.type != end.type:
            raise SSPError(f"{where}: type mismatch in connection {text}: {start.type} -> {end.type}")
        if start.unit and end.unit and start.unit != end.unit:
            raise SSPError(f"{where}: unit mismatch in connection {text}: {start.unit!r} -> {end.unit!r}")
    if not end.scalar or (start is not None and not start.scalar):
        raise SSPError(f"{where}: size mismatch in connection {text}: only scalar variables (size 1) are connected")
    if end.type not in ("Real", "Float64"):
        raise SSPError(f"{where}: connection {text}: only real variables are supported, got {end.type}")
    return (start_el, start_con), (end_el, end_con)


# ---------------------------------------------------------------------- writing
def _real(unit: str) -> str:
    return f"<ssc:Real unit={quoteattr(unit)}/>" if unit else "<ssc:Real/>"


def write_ssp(path, components: dict, connections=(), inputs: dict | None = None, parameters: dict | None = None,
              stop_time: float | None = None, step_size: float | None = None, name: str = "system") -> Path:
    """Write an SSP 1.0 archive of FMU components, checked by :func:`read_ssp` before it is kept.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file (written atomically).
    components : dict of str -> path
        Component name -> its FMU file (stored as ``resources/<name>.fmu``).
    connections : sequence of (str, str)
        ``("<component>.<output>", "<component>.<input>")`` pairs.
    inputs : dict of str -> sequence of str, optional
        System input name -> the component inputs (``"<component>.<input>"``) it drives.
    parameters : dict of str -> float, optional
        ``"<component>.<variable>"`` -> value (inline ``ssv:ParameterSet`` per component).
    stop_time : float, optional
        Stop time (s) of the default experiment.
    step_size : float, optional
        Communication step (s), stored in the default experiment's annotation
        :data:`STEP_ANNOTATION`.
    name : str
        Name of the system.

    Returns
    -------
    Path
    """
    inputs, parameters = dict(inputs or {}), dict(parameters or {})
    mds = {c: fmpy.read_model_description(str(f), validate=False) for c, f in components.items()}
    units = {c: {v.name: (v.unit or (v.declaredType.unit if v.declaredType else "") or "") for v in md.modelVariables}
             for c, md in mds.items()}
    causality = {c: {v.name: v.causality for v in md.modelVariables} for c, md in mds.items()}

    def split(ref: str) -> tuple[str, str]:
        comp, _, var = ref.partition(".")
        if comp not in components or var not in units[comp]:
            raise ValueError(f"write_ssp: {ref!r} is not <component>.<variable> of the given FMUs")
        return comp, var

    pairs = [(split(a), split(b)) for a, b in connections]
    drives = [(n, split(ref)) for n, refs in inputs.items() for ref in refs]
    params = [(split(ref), float(v)) for ref, v in parameters.items()]
    used = {c: [] for c in components}
    for (a, b) in [p for pair in pairs for p in pair] + [d[1] for d in drives]:
        if b not in used[a]:
            used[a].append(b)
    L = ['<?xml version="1.0" encoding="UTF-8"?>\n',
         f'<ssd:SystemStructureDescription xmlns:ssd="{SSD}" xmlns:ssc="{SSC}" xmlns:ssv="{SSV}" '
         f'name={quoteattr(name)} version="1.0" generationTool="anchortools fmu_models.packaging.ssp">\n',
         f'  <ssd:System name={quoteattr(name)}>\n']
    if inputs:
        first_unit = {n: units[refs[0][0]][refs[0][1]] for n, refs in
                      ((n, [split(r) for r in rs]) for n, rs in inputs.items()) if refs}
        L.append("    <ssd:Connectors>\n" + "".join(
            f'      <ssd:Connector name={quoteattr(n)} kind="input">{_real(first_unit.get(n, ""))}</ssd:Connector>\n'
            for n in inputs) + "    </ssd:Connectors>\n")
    L.append("    <ssd:Elements>\n")
    for comp in components:
        L.append(f'      <ssd:Component name={quoteattr(comp)} type="{FMU_TYPE}" source="resources/{comp}.fmu">\n')
        L.append("        <ssd:Connectors>\n" + "".join(
            f'          <ssd:Connector name={quoteattr(v)} kind="{_KIND_OF_CAUSALITY.get(causality[comp][v], causality[comp][v])}">'
            f"{_real(units[comp][v])}</ssd:Connector>\n" for v in used[comp]) + "        </ssd:Connectors>\n")
        mine = [(v, x) for (c, v), x in params if c == comp]
        if mine:
            L.append('        <ssd:ParameterBindings>\n          <ssd:ParameterBinding>\n            <ssd:ParameterValues>\n'
                     f'              <ssv:ParameterSet version="1.0" name="{comp}_parameters">\n                <ssv:Parameters>\n'
                     + "".join(f'                  <ssv:Parameter name={quoteattr(v)}><ssv:Real value="{x!r}"/></ssv:Parameter>\n'
                               for v, x in mine)
                     + "                </ssv:Parameters>\n              </ssv:ParameterSet>\n"
                       "            </ssd:ParameterValues>\n          </ssd:ParameterBinding>\n        </ssd:ParameterBindings>\n")
        L.append("      </ssd:Component>\n")
    L.append("    </ssd:Elements>\n    <ssd:Connections>\n")
    L += [f'      <ssd:Connection startConnector={quoteattr(n)} endElement={quoteattr(c)} endConnector={quoteattr(v)}/>\n'
          for n, (c, v) in drives]
    L += [f'      <ssd:Connection startElement={quoteattr(a)} startConnector={quoteattr(av)} endElement={quoteattr(b)} '
          f'endConnector={quoteattr(bv)}/>\n' for (a, av), (b, bv) in pairs]
    L.append("    </ssd:Connections>\n  </ssd:System>\n")
    exp = f' stopTime="{float(stop_time)!r}"' if stop_time is not None else ""
    ann = (f'\n    <ssd:Annotations><ssc:Annotation type="{STEP_ANNOTATION}"><Step size="{float(step_size)!r}"/>'
           "</ssc:Annotation></ssd:Annotations>\n  " if step_size is not None else "")
    L.append(f'  <ssd:DefaultExperiment startTime="0.0"{exp}>{ann}</ssd:DefaultExperiment>\n' if ann else
             f'  <ssd:DefaultExperiment startTime="0.0"{exp}/>\n')
    L.append("</ssd:SystemStructureDescription>\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, what="SSP file") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", "".join(L))
        for comp, fmu in components.items():
            z.write(fmu, f"resources/{comp}.fmu")
    try:
        read_ssp(path)
    except SSPError:
        path.unlink()
        raise
    return path


def _outputs(fmu) -> list[str]:
    return [v.name for v in fmpy.read_model_description(str(fmu), validate=False).modelVariables if v.causality == "output"]


def _inputs(fmu) -> list[str]:
    return [v.name for v in fmpy.read_model_description(str(fmu), validate=False).modelVariables if v.causality == "input"]


def side_by_side_ssp(path, plant_fmu, surrogate_fmu, *, parameters: dict | None = None, stop_time=None,
                     step_size=None) -> Path:
    """An SSP system of a plant and its surrogate (components ``plant``, ``surrogate``) driven by
    the same system inputs, one per plant input and named after it.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file.
    plant_fmu, surrogate_fmu : path
        The two FMUs; the surrogate has the plant's input names (e.g. ``to_fmu(..., like=plant_fmu)``).
    parameters : dict, optional
        ``"<component>.<variable>"`` -> value.
    stop_time, step_size : float, optional
        Default experiment (s).

    Returns
    -------
    Path
    """
    names = _inputs(plant_fmu)
    missing = sorted(set(names) - set(_inputs(surrogate_fmu)))
    if missing:
        raise ValueError(f"the surrogate FMU {surrogate_fmu} has no inputs {missing} of the plant")
    return write_ssp(path, {"plant": plant_fmu, "surrogate": surrogate_fmu},
                     inputs={n: [f"plant.{n}", f"surrogate.{n}"] for n in names}, parameters=parameters,
                     stop_time=stop_time, step_size=step_size, name="side_by_side")


def feedback_ssp(path, plant_fmu, controller_fmu, *, parameters: dict | None = None, stop_time=None,
                 step_size=None) -> Path:
    """An SSP system of a plant and a controller in feedback (components ``plant``,
    ``controller``): every controller input is the plant output of the same name, every plant
    input the controller output of the same name.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file.
    plant_fmu, controller_fmu : path
        The two FMUs.
    parameters : dict, optional
        ``"<component>.<variable>"`` -> value.
    stop_time, step_size : float, optional
        Default experiment (s).

    Returns
    -------
    Path
    """
    p_out, c_out = _outputs(plant_fmu), _outputs(controller_fmu)
    c_in, p_in = _inputs(controller_fmu), _inputs(plant_fmu)
    for need, have, what in ((c_in, p_out, "plant outputs"), (p_in, c_out, "controller outputs")):
        missing = [n for n in need if n not in have]
        if missing:
            raise ValueError(f"feedback_ssp: no {what} named {missing}")
    links = [(f"plant.{n}", f"controller.{n}") for n in c_in] + [(f"controller.{n}", f"plant.{n}") for n in p_in]
    return write_ssp(path, {"plant": plant_fmu, "controller": controller_fmu}, links, parameters=parameters,
                     stop_time=stop_time, step_size=step_size, name="feedback")


# ---------------------------------------------------------------------- running
def step_size_of(system: SSPSystem, step_size=None) -> float:
    """The communication step (s): ``step_size`` if given, else the file's annotation, else the
    FMUs' common default step (``ValueError`` when they differ).

    Parameters
    ----------
    system : SSPSystem
        A checked system.
    step_size : float, optional
        The step asked for.

    Returns
    -------
    float
    """
    if step_size is not None:
        h = float(step_size)
    elif system.step_size is not None:
        h = system.step_size
    else:
        steps = {c.step_size for c in system.components.values() if c.step_size}
        if len(steps) != 1:
            raise ValueError(f"{system.path}: the FMUs' default steps differ ({sorted(steps)}) or are missing: give the step size")
        h = steps.pop()
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"step size must be a finite number > 0 s, got {h!r}")
    return h


def run_ssp(path, *, stop_time: float | None = None, step_size: float | None = None, inputs: dict | None = None,
            engine: str = "auto", timeout: float = 600.0) -> SystemResult:
    """Run an SSP system on libcosim (FMI 2.0 systems) or in an fmu-manipulation-toolbox container.

    Parameters
    ----------
    path : str or Path
        The ``.ssp`` file (checked with :func:`read_ssp` first).
    stop_time : float, optional
        End (s; default: the file's default experiment).
    step_size : float, optional
        Communication step (s; default: the file's annotation, else the FMUs' common default step).
    inputs : dict of str -> array (n,), optional
        Values of the system inputs, entry k held over ``[k, k + 1) * step_size``; missing
        inputs keep the start values of the inputs they drive (all must be given, or none).
    engine : {"auto", "libcosim", "container"}
        ``auto``: libcosim when every FMU is FMI 2.0, else the container.
    timeout : float
        Wall-time limit of each child process (s).

    Returns
    -------
    SystemResult
        Samples after each of the n steps (see :class:`SystemResult`).
    """
    system = read_ssp(path)
    if engine not in ("auto", "libcosim", "container"):
        raise ValueError(f"engine must be 'auto', 'libcosim' or 'container', got {engine!r}")
    if engine == "auto":
        engine = "libcosim" if system.fmi_versions == {2} else "container"
    if engine == "libcosim" and system.fmi_versions != {2}:
        raise ValueError(f"{path}: libcosim runs FMI 2.0 systems only (this one has FMI {sorted(system.fmi_versions)})")
    h = step_size_of(system, step_size)
    stop = stop_time if stop_time is not None else system.stop_time
    if stop is None:
        raise ValueError(f"{path}: the file gives no stop time: give one")
    n = int(round((stop - system.start_time) / h))
    if n < 1 or abs(system.start_time + n * h - stop) > 1e-9 * max(1.0, abs(stop)):
        raise ValueError(f"stop time {stop!r} s is not a positive multiple of the step {h!r} s after the start")
    inputs = dict(inputs or {})
    if inputs and set(inputs) != set(system.inputs):
        raise ValueError(f"give a signal for every system input {list(system.inputs)}, got {sorted(inputs)}")
    if not inputs and system.inputs:
        raise ValueError(f"the system inputs {list(system.inputs)} need signals")
    u = np.zeros((n + 1, len(system.inputs)))
    for i, name in enumerate(system.inputs):
        a = np.asarray(inputs[name], dtype=float).ravel()
        if a.size < n or not np.isfinite(a[:n]).all():
            raise ValueError(f"input {name!r}: {n} finite values needed, got {a.size}")
        u[:n, i] = a[:n]
        u[n, i] = a[n] if a.size > n else a[n - 1]
    names = system.outputs()
    job = {"ssp": str(Path(path).resolve()), "step": h, "n": n, "start": system.start_time, "names": names,
           "inputs": {name: u[:, i].tolist() for i, name in enumerate(system.inputs)},
           "drives": {name: system.driven_by(name) for name in system.inputs},
           "components": {c.name: c.source for c in system.components.values()},
           "parameters": {c.name: c.parameters for c in system.components.values()},
           "links": [[s[0], s[1], e[0], e[1]] for s, e in system.connections if s[0] is not None],
           "fmi": max(system.fmi_versions)}
    proc = subprocess.run([sys.executable, "-m", "fmu_models.packaging.ssp", engine], input=json.dumps(job),
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"
        raise RuntimeError(f"{path}: the {engine} run failed: {tail}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return SystemResult(np.asarray(out["time"]), tuple(names), np.asarray(out["values"], dtype=float).reshape(n, len(names)),
                        tuple(system.inputs), u[1:], engine)


def write_system_result(result: SystemResult, path, *, source: str = "") -> Path:
    """Store a system run as a one-trajectory trajectory HDF5 file: x = every recorded output
    (``state_names`` ``component.variable``), u = the system inputs (a zero column without any).

    Parameters
    ----------
    result : SystemResult
        The run.
    path : str or Path
        Output file (written atomically; parent folders created).
    source : str
        The SSP file, stored in the file's ``plant`` attribute.

    Returns
    -------
    Path
    """
    from ..layout import StateLayout
    from ..dataset_writers import write_trajectories_file

    u = result.u if result.u.shape[1] else np.zeros((result.time.size, 1))
    attrs = {"layout": StateLayout.flat(len(result.names), result.names).to_dict(),
             "plant": {"source": "ssp", "ssp": str(source), "engine": result.engine, "state_names": list(result.names),
                       "input_names": list(result.input_names) or ["(none: zero column)"]}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_trajectories_file(path, result.values[None], u[None], float(result.time[1] - result.time[0]), attrs=attrs)
    return path


# ---------------------------------------------------------------------- child processes
def _extract(ssp: str, work: Path) -> None:
    with zipfile.ZipFile(ssp) as z:
        z.extractall(work)


def _without_system_inputs(ssd: Path) -> None:
    """Drop the system-level connectors and their connections (libcosim reads connections
    between components only; the child drives those inputs with its override manipulator)."""
    for prefix, uri in (("ssd", SSD), ("ssc", SSC), ("ssv", SSV)):
        ET.register_namespace(prefix, uri)
    tree = ET.ElementTree(_parse_xml(ssd.read_bytes(), str(ssd)))
    system = tree.getroot().find(f"{{{SSD}}}System")
    for parent, tag in ((system, "Connectors"), (system.find(f"{{{SSD}}}Connections"), "Connection")):
        if parent is None:
            continue
        for el in parent.findall(f"{{{SSD}}}{tag}"):
            if tag == "Connectors" or el.get("startElement") is None:
                parent.remove(el)
    tree.write(ssd, encoding="UTF-8", xml_declaration=True)


def _libcosim_child(job: dict) -> dict:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver

    step_ns = int(round(job["step"] * 1e9))
    if abs(step_ns * 1e-9 - job["step"]) > 1e-12 * job["step"]:
        raise ValueError(f"libcosim counts time in nanoseconds: step {job['step']!r} s is not a whole number of them")
    work = Path(tempfile.mkdtemp(prefix="anchortools_ssp_libcosim_"))
    try:
        _extract(job["ssp"], work)
        _without_system_inputs(work / "SystemStructure.ssd")
        ex = CosimExecution.from_ssp_file(str(work), step_ns)
        slaves = {s.name.decode(): s.index for s in ex.slave_infos()}
        refs = {c: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for c, i in slaves.items()}
        # libcosim's SSP reader binds values to parameters only; set every value (start states too)
        for c, values in job["parameters"].items():
            for v, x in values.items():
                ex.real_initial_value(slaves[c], refs[c][v], x)
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        manip = CosimManipulator.create_override()
        ex.add_manipulator(manip)
        record = [n.split(".", 1) for n in job["names"]]
        by_comp = {}
        for k, (c, v) in enumerate(record):
            by_comp.setdefault(c, []).append((k, refs[c][v]))

        def sample() -> list:
            row = [0.0] * len(record)
            for c, items in by_comp.items():
                for (k, _), value in zip(items, obs.last_real_values(slaves[c], [r for _, r in items])):
                    row[k] = value
            return row

        rows = []
        for k in range(job["n"]):
            for name, targets in job["drives"].items():
                for c, v in targets:
                    manip.slave_real_values(slaves[c], [refs[c][v]], [job["inputs"][name][k]])
            if not ex.step(1):
                raise RuntimeError(f"libcosim step {k} failed")
            rows.append(sample())
        return {"time": [job["start"] + (k + 1) * job["step"] for k in range(job["n"])], "values": rows}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _container_child(job: dict) -> dict:
    from fmpy import simulate_fmu

    exe = Path(sys.executable).parent / "fmucontainer"
    exe = str(exe) if exe.exists() else shutil.which("fmucontainer")
    if exe is None:
        raise RuntimeError("fmucontainer (fmu-manipulation-toolbox) is not installed")
    work = Path(tempfile.mkdtemp(prefix="anchortools_ssp_container_"))
    try:
        _extract(job["ssp"], work / "ssp")
        fmus = {}
        for comp, source in job["components"].items():
            shutil.copyfile(work / "ssp" / source, work / f"{comp}.fmu")
            fmus[comp] = f"{comp}.fmu"
        desc = {"name": "system.fmu", "step_size": job["step"], "mt": False, "auto_link": False, "auto_input": False,
                "auto_output": False, "auto_parameter": False, "fmu": sorted(fmus.values()),
                "input": [[name, fmus[c], v] for name, targets in job["drives"].items() for c, v in targets],
                "output": [[fmus[n.split(".", 1)[0]], n.split(".", 1)[1], f"out{k}"] for k, n in enumerate(job["names"])],
                "link": [[fmus[a], av, fmus[b], bv] for a, av, b, bv in job["links"]],
                "start": [[fmus[c], v, x] for c, ps in job["parameters"].items() for v, x in ps.items()]}
        if not desc["input"]:
            del desc["input"]
        (work / "system.json").write_text(json.dumps(desc))
        proc = subprocess.run([exe, "-container", "system.json", "-fmi", str(job["fmi"]), "-fmu-directory", str(work)],
                              cwd=work, capture_output=True, text=True)
        if proc.returncode != 0 or not (work / "system.fmu").exists():
            raise RuntimeError(f"fmucontainer failed: {(proc.stdout + proc.stderr).strip().splitlines()[-1:]}")
        n, h = job["n"], job["step"]
        t = job["start"] + np.arange(n + 1) * h
        signal = None
        if job["drives"]:
            # values held over each step: each value at its step's start and just before the next
            names = list(job["drives"])
            signal = np.zeros(2 * n + 1, dtype=[("time", float)] + [(m, float) for m in names])
            signal["time"][0::2] = t
            signal["time"][1::2] = t[1:] - 1e-9 * h
            for m in names:
                vals = np.asarray(job["inputs"][m])
                signal[m][0::2] = vals
                signal[m][1::2] = vals[:n]
        ports = [f"out{k}" for k in range(len(job["names"]))]  # (the container names its own ports a.b)
        res = simulate_fmu(str(work / "system.fmu"), start_time=job["start"], stop_time=t[-1], step_size=h,
                           output_interval=h, input=signal, output=ports)
        if len(res) != n + 1 or np.abs(res["time"] - t).max() > 1e-9 * h:
            raise RuntimeError(f"the container returned {len(res)} samples, expected {n + 1} at the steps")
        return {"time": t[1:].tolist(), "values": [[float(res[m][k]) for m in ports] for k in range(1, n + 1)]}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _main(argv) -> int:
    if argv[:1] not in (["libcosim"], ["container"]):
        print("usage: python -m fmu_models.packaging.ssp libcosim|container < job.json", file=sys.stderr)
        return 2
    job = json.loads(sys.stdin.read())
    try:
        result = _libcosim_child(job) if argv[0] == "libcosim" else _container_child(job)
    except Exception as exc:  # reported to the parent in one line
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write("\n" + json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
