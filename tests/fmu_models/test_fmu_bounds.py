"""Input bounds and units of the project's FMUs (issue 25, item 4).

Every plant declares its inputs once (``ODEPlant.input_variables``, the arm's
``fmu_variables.input_variables``): bounds and unit. The model description of each built FMU
(FMI 2 CS, FMI 3 CS and, for the ODE plants, FMI 3 ME) must carry them, ``min``/``max``/
``unit``/``declaredType`` on the ``<Real>`` (FMI 2) or ``<Float64>`` (FMI 3) element, every
unit defined under ``<UnitDefinitions>``, and still pass FMPy's validation and
``fmutool -check`` without a warning.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from fmpy.validation import validate_fmu  # noqa: E402

from fmu_models.catalog import make_plant, plant_names  # noqa: E402
from fmu_models.fmu_interface import Variable  # noqa: E402
from fmu_models.packaging.model_description import model_description_xml  # noqa: E402
from fmu_models.packaging.spec import fmu_spec  # noqa: E402
from fmu_testing import cached_fmu  # noqa: E402
from fmu_models.packaging.units import UNITS  # noqa: E402

#: The plants' real input ranges and units (what the issue asks for, written out once more).
EXPECTED = {
    "continuum_arm": ([-0.025] * 3, [0.025] * 3, "m"),   # tendon pull-in +-25 mm
    "soft_tail": ([0.0] * 2, [1.0] * 2, "1"),            # PWM duties
    "soft_tail_hardware": ([0.0] * 2, [1.0] * 2, "1"),   # the same pumps
    "pendulum_cart": ([-10.0], [10.0], "N"),             # the benchmark protocol's larger forcing case
    "van_der_pol": ([-math.inf], [math.inf], ""),        # dimensionless, no actuator, stable only for |b u| > 1
}
VARIANTS = [(p, 2, "cs") for p in plant_names()] + [(p, 3, "cs") for p in plant_names()] + \
           [(p, 3, "me") for p in plant_names() if fmu_spec(make_plant(p)).supports_me]


def _float(v, default):
    return float(v) if v is not None else default


def _unit(v):
    return v.unit or (v.declaredType.unit if v.declaredType is not None else None) or ""


def test_every_catalogue_plant_is_covered():
    assert set(EXPECTED) == set(plant_names())
    assert {p for p, _v, k in VARIANTS if k == "me"} == {"pendulum_cart", "soft_tail", "soft_tail_hardware",
                                                                 "van_der_pol"}


@pytest.mark.parametrize("plant", sorted(EXPECTED))
def test_plant_declares_its_bounds_once(plant):
    """The plant's u_min / u_max, its FMU interface and the expected ranges agree."""
    p = make_plant(plant)
    lo, hi, unit = EXPECTED[plant]
    inputs = fmu_spec(p).inputs
    np.testing.assert_array_equal(p.u_min, lo)
    np.testing.assert_array_equal(p.u_max, hi)
    assert [v.min for v in inputs] == lo and [v.max for v in inputs] == hi
    assert {v.unit for v in inputs} == {unit}


@pytest.mark.parametrize("plant,version,kind", VARIANTS)
def test_model_description_carries_bounds_and_units(plant, version, kind):
    fmu = cached_fmu(plant, version, kind)
    md = fmpy.read_model_description(str(fmu))
    spec = fmu_spec(make_plant(plant))
    units = {u.name: u for u in md.unitDefinitions}
    types = {t.name: t for t in md.typeDefinitions}
    byname = {v.name: v for v in md.modelVariables}
    lo, hi, unit = EXPECTED[plant]
    for j, decl in enumerate(spec.inputs):
        v = byname[decl.name]
        assert v.causality == "input" and v.type == ("Real" if version == 2 else "Float64")
        vmin, vmax = _float(v.min, -math.inf), _float(v.max, math.inf)
        assert (vmin, vmax) == (decl.min, decl.max) == (lo[j], hi[j])
        assert vmin <= float(v.start) <= vmax, f"{decl.name}: start {v.start} outside [{vmin}, {vmax}]"
        assert _unit(v) == decl.unit == unit
    # every variable with a unit: the unit is defined, the declared type exists and has that unit
    with_unit = [v for v in md.modelVariables if v.unit]
    assert with_unit, "no variable declares a unit"
    for v in with_unit:
        assert v.unit in units, v.name
        assert v.declaredType is not None and v.declaredType.name in types and v.declaredType.unit == v.unit, v.name
        base, ref = units[v.unit].baseUnit, UNITS[v.unit]
        if not ref.si:  # no SI form with integer exponents: declared by its name only
            assert base is None, v.name
            continue
        assert base is not None and (base.kg, base.m, base.s, base.rad, base.factor) == (ref.kg, ref.m, ref.s, ref.rad,
                                                                                         ref.factor), v.name
    # states and extra outputs carry the plant's units
    for decl in spec.states + spec.outputs:
        assert (byname[decl.name].unit or "") == decl.unit, decl.name
    assert byname["time"].unit == "s"
    if kind == "me":
        for decl in spec.states:
            assert (byname[f"der({decl.name})"].unit or "") == (UNITS[decl.unit].derivative if decl.unit else "")
    # only the units used are defined, each once
    used = {v.unit for v in md.modelVariables if v.unit}
    assert set(units) == used and len(md.unitDefinitions) == len(units)


def _fmutool():
    exe = shutil.which("fmutool") or str(Path(sys.executable).parent / "fmutool")
    return exe if Path(exe).exists() else None


@pytest.mark.parametrize("plant,version,kind", VARIANTS)
def test_validators_accept_without_warning(plant, version, kind):
    fmu = cached_fmu(plant, version, kind)
    assert validate_fmu(str(fmu)) == []
    exe = _fmutool()
    if exe is None:
        pytest.skip("fmu-manipulation-toolbox not installed")
    out = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)
    text = out.stdout + out.stderr
    assert f"compliant with FMI-{version}.0" in text and f"No semantic error against the FMI-{version} standard" in text, text
    levels = {line.split("|")[0].strip() for line in text.splitlines() if line.strip()}
    assert levels == {"INFO"}, text  # no WARNING or ERROR line


def test_start_outside_bounds_or_unknown_unit_is_refused():
    spec = fmu_spec(make_plant("soft_tail"))
    bad_start = dataclasses.replace(spec, inputs=(dataclasses.replace(spec.inputs[0], start=1.5), spec.inputs[1]))
    with pytest.raises(ValueError, match=r"start value 1.5 of 'u1' is outside its bounds \[0.0, 1.0\]"):
        model_description_xml(bad_start, 2, "cs", "{token}")
    bad_unit = dataclasses.replace(spec, inputs=(dataclasses.replace(spec.inputs[0], unit="furlong"), spec.inputs[1]))
    with pytest.raises(ValueError, match="unit 'furlong' of FMU variable 'u1' is not defined"):
        model_description_xml(bad_unit, 3, "cs", "{token}")
    with pytest.raises(ValueError, match="not an interval"):
        Variable("u", min=1.0, max=0.0)


def _vr(fmu, name):
    return next(v.valueReference for v in fmpy.read_model_description(str(fmu)).modelVariables if v.name == name)


def test_fmu_refuses_inputs_outside_the_declared_bounds():
    """The C core enforces the declared bounds (soft tail: duties in [0, 1]; pendulum: +-10 N,
    Van der Pol: none, so any finite input runs)."""
    from fmu_testing import open_instance, refused

    fmu = cached_fmu("soft_tail", 3, "cs")
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    log = []
    inst = open_instance(fmu, log)
    try:
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        inst.setFloat64([vr["u1"]], [1.0])
        with refused(inst):
            inst.setFloat64([vr["u1"]], [1.0 + 1e-6])
        assert any("is outside its range [0, 1]" in m for _s, _c, m in log), log
    finally:
        inst.terminate()
        inst.freeInstance()
    res = fmpy.simulate_fmu(str(cached_fmu("pendulum_cart", 2, "cs")), stop_time=0.2, start_values={"u": 10.0})
    assert np.isfinite(res["phi"]).all() and res["phi"][-1] < 0  # the bound itself is allowed
    cart = cached_fmu("pendulum_cart", 3, "cs")
    vr_u, log = _vr(cart, "u"), []
    inst = open_instance(cart, log)
    try:
        inst.setFloat64([vr_u], [-10.0])
        with refused(inst):
            inst.setFloat64([vr_u], [10.000001])
        assert any(f"input {vr_u} = 10.000001 is outside its range [-10, 10]" in m for _s, _c, m in log), log
    finally:
        inst.freeInstance()
    res = fmpy.simulate_fmu(str(cached_fmu("van_der_pol", 2, "cs")), stop_time=0.2, start_values={"u": 1e3})
    assert np.isfinite(res["x1"]).all()
