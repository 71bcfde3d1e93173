"""The plant catalogue: every plant the toolkit can simulate and package as an FMU.

``PLANTS`` maps a plant name to a factory returning a fresh :class:`~fmu_models.base.Plant` with
its default parameters. ``anchortools fmu list`` prints these names and
:func:`fmu_models.packaging.build_fmu` accepts them.
"""

from __future__ import annotations

from typing import Callable

from .base import Plant

__all__ = ["PLANTS", "plant_names", "make_plant"]


def _continuum_arm() -> Plant:
    from .rod import ContinuumArm

    return ContinuumArm()


def _pendulum_cart() -> Plant:
    from .pendulum_cart import PendulumCart

    return PendulumCart.true()


def _van_der_pol() -> Plant:
    from .van_der_pol import VanDerPol

    return VanDerPol()


#: Plant name -> factory of the plant with default parameters.
PLANTS: dict[str, Callable[[], Plant]] = {
    "continuum_arm": _continuum_arm,
    "pendulum_cart": _pendulum_cart,
    "van_der_pol": _van_der_pol,
}


def plant_names() -> tuple[str, ...]:
    """The catalogue's plant names, sorted."""
    return tuple(sorted(PLANTS))


def make_plant(name: str) -> Plant:
    """A fresh plant by catalogue name; raises ``KeyError`` naming the known plants.

    Parameters
    ----------
    name : str
        A catalogue name (see :func:`plant_names`).

    Returns
    -------
    Plant
    """
    try:
        factory = PLANTS[name]
    except KeyError:
        raise KeyError(f"unknown plant {name!r}; known plants: {', '.join(plant_names())}") from None
    return factory()
