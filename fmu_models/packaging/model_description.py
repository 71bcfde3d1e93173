"""modelDescription.xml (FMI 2.0 and 3.0) and buildDescription.xml for an :class:`FMUSpec`.

Value references come from :meth:`FMUSpec.value_reference_blocks` (0 time | x | u | p | y |
der(x) for Model Exchange, the layout of the C core).
All variables are scalar Float64 (FMI 2 ``Real``).
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

from .spec import FMUSpec, Variable

__all__ = ["model_description_xml", "build_description_xml", "C_SOURCES"]

#: The project's C sources of every FMU, in compile order (plant_casadi.c is generated).
C_SOURCES = ("fmu_core.c", "plant_casadi.c")
LOG_CATEGORIES = (("logStatusError", "errors and refused calls"), ("logStatusDiscard", "failed steps (Discard)"))


def _num(v: float) -> str:
    return repr(float(v))


def _bounds(v: Variable) -> str:
    s = ""
    if math.isfinite(v.min):
        s += f" min={quoteattr(_num(v.min))}"
    if math.isfinite(v.max):
        s += f" max={quoteattr(_num(v.max))}"
    return s


def _rows(spec: FMUSpec, kind: str):
    """(name, vr, causality, variability, initial or None, start or None, bounds, description, derivative_of)."""
    vr = spec.value_reference_blocks(kind)
    rows = [("time", vr["time"][0], "independent", "continuous", None, None, "", "simulation time (s)", None)]
    init = "exact" if spec.x_start_settable else "calculated"
    for v, r in zip(spec.states, vr["x"]):
        rows.append((v.name, r, "output", "continuous", init, v.start if spec.x_start_settable else None, "", v.description, None))
    for v, r in zip(spec.inputs, vr["u"]):
        rows.append((v.name, r, "input", "continuous", None, v.start, _bounds(v), v.description, None))
    for v, r in zip(spec.params, vr["p"]):
        rows.append((v.name, r, "parameter", "tunable" if v.tunable else "fixed", "exact", v.start, _bounds(v),
                     v.description + (" (> min)" if v.min_open else ""), None))
    for v, r in zip(spec.outputs, vr["y"]):
        rows.append((v.name, r, "output", "continuous", "calculated", None, "", v.description, None))
    for v, r, rx in zip(spec.states, vr.get("der", ()), vr["x"]):
        rows.append((f"der({v.name})", r, "local", "continuous", "calculated", None, "", f"time derivative of {v.name}", rx))
    return rows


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
    outputs = [r for r in rows if r[2] == "output"]
    initial_unknowns = [r for r in rows if r[4] == "calculated"]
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
        L.append(f"  <LogCategories>\n{cats}  </LogCategories>\n")
        L.append(exp)
        L.append("  <ModelVariables>\n")
        index = {}
        for i, (name, vr, caus, var, init, start, bounds, desc, _der) in enumerate(rows, start=1):
            index[vr] = i
            a = f' initial="{init}"' if init and caus != "parameter" else ""
            st = f" start={quoteattr(_num(start))}" if start is not None else ""
            L.append(f"    <!-- index {i} -->\n    <ScalarVariable name={quoteattr(name)} valueReference=\"{vr}\" "
                     f"description={quoteattr(desc)} causality=\"{caus}\" variability=\"{var}\"{a}>"
                     f"<Real{st}{bounds}/></ScalarVariable>\n")
        L.append("  </ModelVariables>\n  <ModelStructure>\n")
        L.append("    <Outputs>\n" + "".join(f'      <Unknown index="{index[r[1]]}" dependencies=""/>\n' for r in outputs)
                 + "    </Outputs>\n")
        if initial_unknowns:
            L.append("    <InitialUnknowns>\n" + "".join(f'      <Unknown index="{index[r[1]]}"/>\n' for r in initial_unknowns)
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
    L.append(f"  <LogCategories>\n{cats}  </LogCategories>\n")
    L.append(exp)
    L.append("  <ModelVariables>\n")
    for name, vr, caus, var, init, start, bounds, desc, der in rows:
        a = f' initial="{init}"' if init and caus != "parameter" else ""
        st = f" start={quoteattr(_num(start))}" if start is not None else ""
        d = f' derivative="{der}"' if der is not None else ""
        L.append(f"    <Float64 name={quoteattr(name)} valueReference=\"{vr}\" description={quoteattr(desc)} "
                 f"causality=\"{caus}\" variability=\"{var}\"{a}{st}{bounds}{d}/>\n")
    L.append("  </ModelVariables>\n  <ModelStructure>\n")
    deps = me_dependencies(spec) if kind == "me" else {}
    for r in outputs:
        d = " ".join(map(str, deps[r[1]])) if kind == "me" else ""
        L.append(f'    <Output valueReference="{r[1]}" dependencies="{d}"/>\n')
    if kind == "me":
        for r in rows:
            if r[8] is not None:
                L.append(f'    <ContinuousStateDerivative valueReference="{r[1]}" dependencies="{" ".join(map(str, deps[r[1]]))}"/>\n')
    for r in initial_unknowns:
        L.append(f'    <InitialUnknown valueReference="{r[1]}"/>\n')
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
