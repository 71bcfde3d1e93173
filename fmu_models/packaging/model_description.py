"""modelDescription.xml (FMI 2.0 and 3.0) and buildDescription.xml for an :class:`FMUSpec`.

Value references come from :meth:`FMUSpec.value_reference_blocks` (0 time | x | u | p | y |
der(x) for Model Exchange, the layout of the C core).
All variables are scalar Float64 (FMI 2 ``Real``). A variable's declared bounds and unit
(:class:`~fmu_models.fmu_interface.Variable` ``min``, ``max``, ``unit``) become the attributes
``min``, ``max``, ``unit`` and ``declaredType`` of its ``<Real>`` (FMI 2) / ``<Float64>`` (FMI 3)
element; every unit used is defined once under ``<UnitDefinitions>`` and has one type under
``<TypeDefinitions>`` (:mod:`.units`). ``der(x)`` carries the unit of the rate of x, time ``s``.
"""

from __future__ import annotations

import math
from typing import NamedTuple
from xml.sax.saxutils import quoteattr

from .spec import FMUSpec, Variable
from .units import derivative_unit, unit as unit_named

__all__ = ["model_description_xml", "build_description_xml", "C_SOURCES"]

#: The project's C sources of every FMU, in compile order (plant_casadi.c is generated).
C_SOURCES = ("fmu_core.c", "plant_casadi.c")
LOG_CATEGORIES = (("logStatusError", "errors and refused calls"), ("logStatusDiscard", "failed steps (Discard)"))


def _num(v: float) -> str:
    return repr(float(v))


class _Row(NamedTuple):
    name: str
    vr: int
    causality: str
    variability: str
    initial: str | None
    start: float | None
    min: float
    max: float
    unit: str
    description: str
    derivative_of: int | None  # value reference of the state (der rows)


def _row(v: Variable, vr: int, causality: str, variability: str, initial, start, description=None) -> _Row:
    return _Row(v.name, vr, causality, variability, initial, start, float(v.min), float(v.max), v.unit,
                v.description if description is None else description, None)


def _rows(spec: FMUSpec, kind: str) -> list[_Row]:
    """The variables in value-reference order; ``ValueError`` for a start value outside its
    variable's bounds or a unit :mod:`.units` does not define."""
    vr = spec.value_reference_blocks(kind)
    inf = math.inf
    rows = [_Row("time", vr["time"][0], "independent", "continuous", None, None, -inf, inf, "s", "simulation time (s)", None)]
    init = "exact" if spec.x_start_settable else "calculated"
    for v, r in zip(spec.states, vr["x"]):
        rows.append(_row(v, r, "output", "continuous", init, v.start if spec.x_start_settable else None))
    for v, r in zip(spec.inputs, vr["u"]):
        rows.append(_row(v, r, "input", "continuous", None, v.start))
    for v, r in zip(spec.params, vr["p"]):
        if v.min_open and not v.start > v.min:
            raise ValueError(f"{spec.plant_name}: start value {v.start!r} of {v.name!r} must be > {v.min!r}")
        rows.append(_row(v, r, "parameter", "tunable" if v.tunable else "fixed", "exact", v.start,
                         v.description + (" (> min)" if v.min_open else "")))
    for v, r in zip(spec.outputs, vr["y"]):
        rows.append(_row(v, r, "output", "continuous", "calculated", None))
    for v, r, rx in zip(spec.states, vr.get("der", ()), vr["x"]):
        rows.append(_Row(f"der({v.name})", r, "local", "continuous", "calculated", None, -inf, inf,
                         derivative_unit(v.unit), f"time derivative of {v.name}", rx))
    for r in rows:
        if r.unit:
            unit_named(r.unit, r.name)
        if r.start is not None and not (r.min <= r.start <= r.max):
            raise ValueError(f"{spec.plant_name}: start value {r.start!r} of {r.name!r} is outside its bounds "
                             f"[{r.min!r}, {r.max!r}]")
    return rows


def _attrs(r: _Row) -> str:
    """declaredType, unit, start, min, max of the <Real>/<Float64> element (those that apply)."""
    s = ""
    if r.unit:
        s += f" declaredType={quoteattr(unit_named(r.unit).quantity)} unit={quoteattr(r.unit)}"
    if r.start is not None:
        s += f" start={quoteattr(_num(r.start))}"
    if math.isfinite(r.min):
        s += f" min={quoteattr(_num(r.min))}"
    if math.isfinite(r.max):
        s += f" max={quoteattr(_num(r.max))}"
    return s


def _unit_sections(rows, fmi_version: int) -> str:
    """<UnitDefinitions> and <TypeDefinitions> of the units the rows use (in order of first use;
    empty without units)."""
    used = list(dict.fromkeys(r.unit for r in rows if r.unit))
    if not used:
        return ""
    units, types = [], []
    for name in used:
        u = unit_named(name)
        base = "".join(f' {k}="{e}"' for k, e in (("kg", u.kg), ("m", u.m), ("s", u.s), ("rad", u.rad)) if e)
        if u.factor != 1.0:
            base += f' factor="{_num(u.factor)}"'
        units.append(f"    <Unit name={quoteattr(u.name)}><BaseUnit{base}/></Unit>\n" if u.si
                     else f"    <Unit name={quoteattr(u.name)}/>\n")
        q, n = quoteattr(u.quantity), quoteattr(u.name)
        types.append(f"    <SimpleType name={q}><Real quantity={q} unit={n}/></SimpleType>\n" if fmi_version == 2
                     else f"    <Float64Type name={q} quantity={q} unit={n}/>\n")
    return ("  <UnitDefinitions>\n" + "".join(units) + "  </UnitDefinitions>\n"
            "  <TypeDefinitions>\n" + "".join(types) + "  </TypeDefinitions>\n")


def me_dependencies(spec: FMUSpec) -> dict[int, list[int]]:
    """Model Exchange: value reference of each output and derivative -> the value references of
    the states and inputs it depends on, from the Jacobian sparsity of ``out`` and ``rhs``
    (a state output depends on itself only)."""
    n_x, n_u = spec.n_x, spec.n_u
    blocks = spec.value_reference_blocks("me")
    vr_x, vr_u = list(blocks["x"]), list(blocks["u"])
    deps = {vr: [vr] for vr in vr_x}
    if spec.n_y:
        jy = spec.out.sparsity_jac(0, 0)  # y wrt x
        for i, vr in enumerate(blocks["y"]):
            deps[vr] = [vr_x[j] for j in range(n_x) if jy.has_nz(i, j)]
    jx, ju = spec.rhs.sparsity_jac(0, 0), spec.rhs.sparsity_jac(1, 0)
    for i, vr in enumerate(blocks["der"]):
        deps[vr] = [vr_x[j] for j in range(n_x) if jx.has_nz(i, j)] + [vr_u[j] for j in range(n_u) if ju.has_nz(i, j)]
    return deps


def model_description_xml(spec: FMUSpec, fmi_version: int, kind: str, token: str, sources=C_SOURCES) -> str:
    """The modelDescription.xml text.

    Parameters
    ----------
    spec : FMUSpec
        The FMU: its variables (value references from :meth:`FMUSpec.value_reference_blocks`
        of ``kind``), model identifier, description, ``dt`` (s, the default experiment's step)
        and ``reference_stop_time`` (s, its stop time).
    fmi_version : 2 or 3
    kind : "cs" or "me" (Model Exchange needs FMI 3 and a plant with ``rhs``)
    token : str
        GUID (FMI 2) / instantiationToken (FMI 3), also compiled into the binary.
    sources : tuple of str
        File names of the FMU's C sources (default :data:`C_SOURCES`); FMI 2 lists them,
        followed by ``fmi2_api.c``, under ``<SourceFiles>`` (FMI 3 names its sources in
        :func:`build_description_xml`).

    Returns
    -------
    str
        The XML text, UTF-8 declaration first.

    Raises
    ------
    ValueError
        For a variant other than FMI 2 CS, FMI 3 CS, or FMI 3 ME of a plant with ``rhs``.
    """
    if fmi_version not in (2, 3) or kind not in ("cs", "me") or (kind == "me" and (fmi_version != 3 or not spec.supports_me)):
        raise ValueError(f"unsupported FMU variant fmi_version={fmi_version!r}, kind={kind!r} for {spec.plant_name}")
    rows = _rows(spec, kind)
    mid = spec.model_identifier
    step = _num(spec.dt)
    exp = f'  <DefaultExperiment startTime="0.0" stopTime={quoteattr(_num(spec.reference_stop_time))} stepSize="{step}"/>\n'
    cats = "".join(f"    <Category name={quoteattr(n)} description={quoteattr(d)}/>\n" for n, d in LOG_CATEGORIES)
    outputs = [r for r in rows if r.causality == "output"]
    initial_unknowns = [r for r in rows if r.initial == "calculated"]
    unit_sections = _unit_sections(rows, fmi_version)
    L = []
    if fmi_version == 2:
        L.append('<?xml version="1.0" encoding="UTF-8"?>\n')
        L.append(f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(mid)} guid={quoteattr(token)}\n'
                 f'  description={quoteattr(spec.description)} generationTool="anchortools fmu_models.packaging"\n'
                 '  variableNamingConvention="structured" numberOfEventIndicators="0">\n')
        files = "".join(f'      <File name="{f}"/>\n' for f in sources + ("fmi2_api.c",))
        L.append(f'  <CoSimulation modelIdentifier={quoteattr(mid)} canHandleVariableCommunicationStepSize="true"\n'
                 '    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true">\n'
                 f'    <SourceFiles>\n{files}    </SourceFiles>\n  </CoSimulation>\n')
        L.append(unit_sections)
        L.append(f"  <LogCategories>\n{cats}  </LogCategories>\n")
        L.append(exp)
        L.append("  <ModelVariables>\n")
        index = {}
        for i, r in enumerate(rows, start=1):
            index[r.vr] = i
            a = f' initial="{r.initial}"' if r.initial and r.causality != "parameter" else ""
            L.append(f"    <!-- index {i} -->\n    <ScalarVariable name={quoteattr(r.name)} valueReference=\"{r.vr}\" "
                     f"description={quoteattr(r.description)} causality=\"{r.causality}\" variability=\"{r.variability}\"{a}>"
                     f"<Real{_attrs(r)}/></ScalarVariable>\n")
        L.append("  </ModelVariables>\n  <ModelStructure>\n")
        L.append("    <Outputs>\n" + "".join(f'      <Unknown index="{index[r.vr]}" dependencies=""/>\n' for r in outputs)
                 + "    </Outputs>\n")
        if initial_unknowns:
            L.append("    <InitialUnknowns>\n" + "".join(f'      <Unknown index="{index[r.vr]}"/>\n' for r in initial_unknowns)
                     + "    </InitialUnknowns>\n")
        L.append("  </ModelStructure>\n</fmiModelDescription>\n")
        return "".join(L)
    L.append('<?xml version="1.0" encoding="UTF-8"?>\n')
    L.append(f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(mid)} instantiationToken={quoteattr(token)}\n'
             f'  description={quoteattr(spec.description)} generationTool="anchortools fmu_models.packaging"\n'
             '  variableNamingConvention="structured">\n')
    if kind == "cs":
        L.append(f'  <CoSimulation modelIdentifier={quoteattr(mid)} canHandleVariableCommunicationStepSize="true"\n'
                 '    canGetAndSetFMUState="true" canSerializeFMUState="true" canReturnEarlyAfterIntermediateUpdate="false"\n'
                 '    hasEventMode="false" providesIntermediateUpdate="false"/>\n')
    else:
        L.append(f'  <ModelExchange modelIdentifier={quoteattr(mid)} canGetAndSetFMUState="true" canSerializeFMUState="true"\n'
                 '    needsCompletedIntegratorStep="false"/>\n')
    L.append(unit_sections)
    L.append(f"  <LogCategories>\n{cats}  </LogCategories>\n")
    L.append(exp)
    L.append("  <ModelVariables>\n")
    for r in rows:
        a = f' initial="{r.initial}"' if r.initial and r.causality != "parameter" else ""
        d = f' derivative="{r.derivative_of}"' if r.derivative_of is not None else ""
        L.append(f"    <Float64 name={quoteattr(r.name)} valueReference=\"{r.vr}\" description={quoteattr(r.description)} "
                 f"causality=\"{r.causality}\" variability=\"{r.variability}\"{a}{_attrs(r)}{d}/>\n")
    L.append("  </ModelVariables>\n  <ModelStructure>\n")
    deps = me_dependencies(spec) if kind == "me" else {}
    for r in outputs:
        d = " ".join(map(str, deps[r.vr])) if kind == "me" else ""
        L.append(f'    <Output valueReference="{r.vr}" dependencies="{d}"/>\n')
    if kind == "me":
        for r in rows:
            if r.derivative_of is not None:
                L.append(f'    <ContinuousStateDerivative valueReference="{r.vr}" dependencies="{" ".join(map(str, deps[r.vr]))}"/>\n')
    for r in initial_unknowns:
        L.append(f'    <InitialUnknown valueReference="{r.vr}"/>\n')
    L.append("  </ModelStructure>\n</fmiModelDescription>\n")
    return "".join(L)


def build_description_xml(spec: FMUSpec, sources=C_SOURCES) -> str:
    """sources/buildDescription.xml (FMI 3): one build configuration compiling the sources.

    Parameters
    ----------
    spec : FMUSpec
        The FMU; its ``model_identifier`` names the build configuration.
    sources : tuple of str
        File names of the FMU's C sources (default :data:`C_SOURCES`), listed in order and
        followed by ``fmi3_api.c`` (C99, linked with ``libm``).

    Returns
    -------
    str
        The XML text, UTF-8 declaration first.
    """
    files = "".join(f'      <SourceFile name="{f}"/>\n' for f in sources + ("fmi3_api.c",))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier={quoteattr(spec.model_identifier)}>\n'
            '    <SourceFileSet language="C99">\n'
            f"{files}"
            '      <PreprocessorDefinition name="CASADI_SYMBOL_EXPORT" value=""/>\n'
            "    </SourceFileSet>\n"
            '    <Library name="m"/>\n'
            "  </BuildConfiguration>\n"
            "</fmiBuildDescription>\n")
