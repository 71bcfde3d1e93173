"""The units an FMU of the project may declare: FMI unit name -> quantity, SI definition.

A plant gives a variable its unit by name (:attr:`fmu_models.fmu_interface.Variable.unit`); the
model description (:mod:`.model_description`) declares each unit it uses once under
``<UnitDefinitions>`` (``<Unit name><BaseUnit .../></Unit>``, the same in FMI 2.0 and 3.0)
and one type per unit under ``<TypeDefinitions>`` (FMI 2 ``<SimpleType name><Real
quantity unit/>``, FMI 3 ``<Float64Type name quantity unit/>``), named after the quantity, that
the variables reference with ``declaredType``. Names follow the Modelica convention of the
standard's examples (``"N.m"``, ``"rad/s2"``; ``"1"`` is dimensionless).

The base unit relation is ``value_SI = factor * value`` (``offset`` 0 throughout), with the
exponents of kg, m, s and rad; a unit without an SI form of integer exponents (``si=False``)
is declared by its name only.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Unit", "UNITS", "unit", "derivative_unit"]


@dataclass(frozen=True)
class Unit:
    """One FMI unit.

    Parameters
    ----------
    name : str
        FMI unit name (``Unit name``).
    quantity : str
        Physical quantity; also the name of the unit's type (``declaredType``).
    kg, m, s, rad : int
        Exponents of the SI base units (rad as FMI's derived ``rad``).
    factor : float
        ``value_SI = factor * value`` (1000 for kPa).
    derivative : str
        Name of the unit of the time derivative (Model Exchange ``der(...)``), or empty.
    si : bool
        The unit has an SI form with integer exponents (declared as ``<BaseUnit>``); False for
        a unit without one (``ml/(s.kPa0.5)``, a square-root law's coefficient): declared by its
        name only, as FMI allows.
    """

    name: str
    quantity: str
    kg: int = 0
    m: int = 0
    s: int = 0
    rad: int = 0
    factor: float = 1.0
    derivative: str = ""
    si: bool = True


_ALL = (
    Unit("1", "DimensionlessRatio", derivative="1/s"),
    Unit("1/s", "Frequency", s=-1),
    Unit("s", "Time", s=1),
    Unit("m", "Length", m=1, derivative="m/s"),
    Unit("m/s", "Velocity", m=1, s=-1, derivative="m/s2"),
    Unit("m/s2", "Acceleration", m=1, s=-2),
    Unit("rad", "Angle", rad=1, derivative="rad/s"),
    Unit("rad/s", "AngularVelocity", rad=1, s=-1, derivative="rad/s2"),
    Unit("rad/s2", "AngularAcceleration", rad=1, s=-2),
    Unit("N", "Force", kg=1, m=1, s=-2),
    Unit("N.m", "Torque", kg=1, m=2, s=-2),
    Unit("kPa", "Pressure", kg=1, m=-1, s=-2, factor=1000.0, derivative="kPa/s"),
    Unit("kPa/s", "PressureRate", kg=1, m=-1, s=-3, factor=1000.0),
    # the soft tail's parameters
    Unit("ml/kPa", "PneumaticCompliance", kg=-1, m=4, s=2, factor=1e-9),
    Unit("ml/s", "VolumeFlowRate", m=3, s=-1, factor=1e-6),
    Unit("ml/(s.kPa0.5)", "OrificeCoefficient", si=False),
    Unit("N.m/kPa", "MomentPerPressure", m=3, factor=1e-3),
    Unit("kg.m2", "MomentOfInertia", kg=1, m=2),
    Unit("N.m.s/rad", "RotationalDampingConstant", kg=1, m=2, s=-1, rad=-1),
    Unit("N.m/rad", "RotationalSpringConstant", kg=1, m=2, s=-2, rad=-1),
    Unit("N.m/rad3", "CubicRotationalSpringConstant", kg=1, m=2, s=-2, rad=-3),
)

#: Every unit a plant may declare, by name.
UNITS: dict[str, Unit] = {u.name: u for u in _ALL}
assert len({u.quantity for u in _ALL}) == len(_ALL), "one quantity (type name) per unit"
assert all(not u.derivative or u.derivative in UNITS for u in _ALL)


def unit(name: str, variable: str = "") -> Unit:
    """The :class:`Unit` named ``name``; ``ValueError`` naming the variable and the known units.

    Parameters
    ----------
    name : str
        An FMI unit name (a key of :data:`UNITS`).
    variable : str, optional
        The variable declaring it (for the message).

    Returns
    -------
    Unit
    """
    try:
        return UNITS[name]
    except KeyError:
        of = f" of FMU variable {variable!r}" if variable else ""
        raise ValueError(f"unit {name!r}{of} is not defined in fmu_models.packaging.units.UNITS "
                         f"(known: {', '.join(UNITS)})") from None


def derivative_unit(name: str) -> str:
    """The unit name of the time derivative of a quantity in unit ``name`` ("" if none or unknown).

    Parameters
    ----------
    name : str
        A unit name, or empty.

    Returns
    -------
    str
    """
    return UNITS[name].derivative if name in UNITS else ""
