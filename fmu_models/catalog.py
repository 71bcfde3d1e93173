"""The plant catalogue: every plant the toolkit can simulate, generate data with and package as an FMU.

``PLANTS`` maps a plant name to the ``"module:attribute"`` target of a zero-argument factory
returning a fresh :class:`~fmu_models.base.Plant` with its default parameters. These names are
the only plant names: ``anchortools fmu list`` prints them, :func:`fmu_models.packaging.build_fmu`
and ``anchortools generate --plant`` accept them. Targets (not callables) are stored so that a
factory is picklable by name and recorded as the same text in every data set.
"""

from __future__ import annotations

import importlib

from .base import Plant

__all__ = ["PLANTS", "plant_names", "make_plant", "resolve_target", "unknown_plant_message"]

#: Plant name -> "module:attribute" of the factory of the plant with default parameters.
PLANTS: dict[str, str] = {
    "continuum_arm": "fmu_models:ContinuumArm",
    "pendulum_cart": "fmu_models:PendulumCart.true",
    "soft_tail": "fmu_models:SoftTail",
    "soft_tail_hardware": "fmu_models:SoftTail.hardware",
    "van_der_pol": "fmu_models:VanDerPol",
}


def plant_names() -> tuple[str, ...]:
    """The catalogue's plant names, sorted."""
    return tuple(sorted(PLANTS))


def unknown_plant_message(name: str) -> str:
    """One line naming the valid plants (and the catalogue spelling of a near miss).

    Parameters
    ----------
    name : str
        The refused plant name; if it is a catalogue name once hyphens become underscores and
        it is lower-cased (``"Continuum-Arm"``), that spelling is suggested.

    Returns
    -------
    str
        ``"unknown plant 'NAME' [(hint)]; known plants: a, b, c"``.
    """
    hint = ""
    near = str(name).replace("-", "_").lower()
    if near != name and near in PLANTS:
        hint = f" (plant names use underscores: {near!r})"
    return f"unknown plant {name!r}{hint}; known plants: {', '.join(plant_names())}"


def _plant_target(name: str) -> str:
    """The ``"module:attribute"`` factory target of a plant; ``KeyError`` naming the known plants.

    Parameters
    ----------
    name : str
        A catalogue plant name (a key of :data:`PLANTS`).

    Returns
    -------
    str
        The factory target, e.g. ``"fmu_models:ContinuumArm"``.
    """
    try:
        return PLANTS[name]
    except KeyError:
        raise KeyError(unknown_plant_message(name)) from None


def resolve_target(target: str):
    """The object ``"module:attribute"`` names (attribute may be dotted); ``ImportError`` if absent.

    Parameters
    ----------
    target : str
        ``"module:attribute"``, e.g. ``"fmu_models:PendulumCart.true"``; the module is
        imported and the dotted attribute path followed from it.

    Returns
    -------
    object
        The named object (for a plant target, a zero-argument factory or class).

    Raises
    ------
    ValueError
        If ``target`` lacks the module, the ``":"`` or the attribute.
    ImportError
        If the module cannot be imported or has no such attribute.
    """
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"a plant factory target must be 'module:attribute', got {target!r}")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"cannot import the plant module {module!r} of {target!r}: {exc}") from exc
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ImportError(f"module {module!r} has no attribute {attr!r} (plant {target!r})") from None
    return obj


def make_plant(name: str) -> Plant:
    """A fresh plant by catalogue name; raises ``KeyError`` naming the known plants.

    Parameters
    ----------
    name : str
        A catalogue plant name (a key of :data:`PLANTS`).

    Returns
    -------
    Plant
        A new instance with the plant's default parameters.
    """
    return resolve_target(_plant_target(name))()
