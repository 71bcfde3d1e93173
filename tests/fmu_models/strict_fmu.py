"""Build the strict, misbehaving test FMU of ``strict_fmu.c`` (FMI 2 / 3, Co-Simulation or Model
Exchange): one binary per FMI version, compiled once per process, and one small ``.fmu`` per
misbehaviour (the misbehaviour is written into the instantiation token).

    fmu = strict_fmu(tmp_path, 2, "cs", fail="DoStep", status=4)

Set ``ANCHORTOOLS_STRICT_TRACE`` to a file to get every call (and every VIOLATION of the state
machine by the importer) as a line; :func:`violations` reads them.
"""

from __future__ import annotations

import functools
import re
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path

from fmu_models.packaging.build import fmi_headers_dir

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "strict_fmu.c"
TRACE_ENV = "ANCHORTOOLS_STRICT_TRACE"
CRASH_ENV = "ANCHORTOOLS_STRICT_CRASH"

#: The FMI function names (without the fmiN prefix) strict_fmu.c implements; every other
#: function of the standard header is a stub that returns Error.
_IMPLEMENTED = re.compile(r"^(?:const char \*|fmi\d\w+ )fmi\d(\w+)\(", re.M)


@functools.lru_cache(maxsize=None)
def _binary(version: int) -> Path:
    out = Path(tempfile.mkdtemp(prefix="anchortools_strict_fmu_build_"))
    text = SOURCE.read_text()
    done = set(_IMPLEMENTED.findall(text)) | {"FreeInstance"}
    header = (fmi_headers_dir() / f"fmi{version}Functions.h").read_text()
    names = re.findall(rf"FMI{version}_Export\s+fmi{version}(\w+)TYPE", header)
    stubs = out / "stubs.c"
    stubs.write_text("int strict_unsupported(const char *name);\n" + "".join(
        f'int fmi{version}{n}() {{ return strict_unsupported("{n}"); }}\n' for n in names if n not in done))
    so = out / "strict.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-std=gnu99", "-Wall", "-Werror", "-Wno-strict-prototypes",
                    f"-DFMI_VERSION={version}", "-I", str(fmi_headers_dir()), str(SOURCE), str(stubs), "-o", str(so),
                    "-lm"], check=True, capture_output=True, text=True)
    return so


def _description(version: int, kind: str, token: str) -> str:
    iface = ('<CoSimulation modelIdentifier="strict" canHandleVariableCommunicationStepSize="true"/>' if kind == "cs"
             else '<ModelExchange modelIdentifier="strict"/>')
    if version == 2:
        return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="strict" guid="{token}" generationTool="strict test FMU"
  numberOfEventIndicators="0">
  {iface}
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="der(x)" valueReference="1" causality="local" variability="continuous"><Real derivative="1"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0" min="-10" max="10"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="3" causality="parameter" variability="tunable"><Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1"/></Outputs>
    <Derivatives><Unknown index="2"/></Derivatives>
  </ModelStructure>
</fmiModelDescription>
"""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="strict" instantiationToken="{token}" generationTool="strict test FMU">
  {iface}
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.1"/>
  <ModelVariables>
    <Float64 name="time" valueReference="9" causality="independent" variability="continuous"/>
    <Float64 name="x" valueReference="0" causality="output" variability="continuous" initial="exact" start="0"/>
    <Float64 name="der(x)" valueReference="1" causality="local" variability="continuous" derivative="0"/>
    <Float64 name="u" valueReference="2" causality="input" variability="continuous" start="0" min="-10" max="10"/>
    <Float64 name="k" valueReference="3" causality="parameter" variability="tunable" start="1"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="0"/>
    <ContinuousStateDerivative valueReference="1"/>
  </ModelStructure>
</fmiModelDescription>
"""


def strict_fmu(out_dir, version: int, kind: str = "cs", *, fail: str = "", status: int = 0, nth: int = 1,
               hang: str = "", name: str | None = None) -> Path:
    """A strict test FMU whose ``nth`` call of ``fmiN<fail>`` returns ``status`` (or whose
    ``fmiN<hang>`` sleeps forever); a new instantiation token every time.

    Parameters
    ----------
    out_dir : path
        Folder of the new ``.fmu``.
    version : {2, 3}
    kind : {"cs", "me"}
    fail : str
        FMI function name without the prefix (``"DoStep"``, ``"SetReal"``, ``"Instantiate"``...).
    status : int
        1 warning, 2 discard, 3 error, 4 fatal, 5 pending (FMI 2 doStep).
    nth : int
        Which call of ``fail`` misbehaves (1 = the first).
    hang : str
        FMI function name that never returns.
    name : str, optional
        File name (default from the misbehaviour).

    Returns
    -------
    Path
    """
    token = f"strict;fail={fail};status={status};nth={nth};hang={hang};uid={uuid.uuid4().hex}"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = name or f"strict{version}{kind}_{fail or hang or 'ok'}{status or ''}_{nth}"
    path = out_dir / f"{stem}.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", _description(version, kind, token))
        z.write(_binary(version), f"binaries/{'linux64' if version == 2 else 'x86_64-linux'}/strict.so")
    return path


def trace_lines(path) -> list[str]:
    """The lines of a trace file (none if it does not exist)."""
    path = Path(path)
    return path.read_text().splitlines() if path.exists() else []


def violations(path) -> list[str]:
    """The VIOLATION lines of a trace file."""
    return [line for line in trace_lines(path) if line.startswith("VIOLATION")]
