"""The baselines by name, as the studies and ``anchortools learn`` list them, with or without memory.

A name is a key of :data:`BASELINES` (``"dmdc"``, ``"edmdc"``, ``"n4sid"``, ``"sindyc"``,
``"mlp"``, and ``"mlpaffine"``: the MLP with an identity activation, the ablation of its
nonlinearity, which takes the MLP's settings), or ``<key>_h<k>`` for the same baseline with
``history=k`` past samples (the delay embedding of :mod:`anchortools.models.baselines._embedding`),
e.g. ``"mlp_h2"``. A baseline
without a ``history`` parameter (N4SID, whose latent state carries the past) has no such variant.
"""

from __future__ import annotations

import re

from anchortools.models.baselines.dmdc import DMDc
from anchortools.models.baselines.koopman import EDMDKoopman
from anchortools.models.baselines.mlp import MLPDynamics
from anchortools.models.baselines.n4sid import N4SID
from anchortools.models.baselines.sindy import SINDYc
from anchortools.models.features import IdentityLift

__all__ = ["BASELINES", "LABELS", "baseline_family", "baseline_label", "baseline_params", "make_baseline"]

#: name -> (class, constructor keyword arguments).
BASELINES = {
    "dmdc": (DMDc, {}),
    "edmdc": (EDMDKoopman, {"lift": IdentityLift()}),
    "n4sid": (N4SID, {}),
    "sindyc": (SINDYc, {}),
    "mlp": (MLPDynamics, {}),
    "mlpaffine": (MLPDynamics, {"activation": "identity"}),
}
#: Baselines that are variants of another and take its settings (:func:`baseline_params`) first.
_VARIANT_OF = {"mlpaffine": "mlp"}

#: Display names of the families.
LABELS = {"dmdc": "DMDc", "edmdc": "EDMDc", "n4sid": "N4SID", "sindyc": "SINDYc", "mlp": "MLP",
          "mlpaffine": "MLP, identity activation", "persistence": "persistence"}

_WITH_HISTORY = re.compile(r"^(?P<family>[a-z0-9]+)_h(?P<history>[0-9]+)$")


def _split(name: str, registry: dict) -> tuple[str, int | None]:
    """(family, history or None) of a name; ValueError for a name that is neither form."""
    if not isinstance(name, str):
        raise ValueError(f"a baseline name must be a string, got {name!r}")
    if name in registry:
        return name, None
    match = _WITH_HISTORY.match(name)
    if match is None or match["family"] not in registry:
        raise ValueError(f"unknown baseline {name!r}; choose one of {sorted(registry)}, or <name>_h<k> for one with "
                         "k past samples (history)")
    return match["family"], int(match["history"])


def baseline_family(name: str, registry: dict | None = None) -> str:
    """The registry key of a baseline name (``"mlp_h2"`` -> ``"mlp"``).

    Parameters
    ----------
    name : str
        A baseline name (module docstring).
    registry : dict, optional
        name -> (class, kwargs); default :data:`BASELINES`.

    Returns
    -------
    str
    """
    return _split(name, BASELINES if registry is None else registry)[0]


def baseline_params(params: dict, name: str) -> dict:
    """The constructor overrides of ``name`` in a per-baseline table: for ``<key>_h<k>`` the
    entry of ``<key>`` (so ``"mlp_h2"`` keeps the table's ``"mlp"`` network size) updated with
    the name's own, else the name's entry; a variant (``"mlpaffine"``) starts from the entry of
    the baseline it varies (``"mlp"``).

    Parameters
    ----------
    params : dict
        Baseline name -> constructor overrides.
    name : str
        A baseline name (not checked here: :func:`make_baseline` does).

    Returns
    -------
    dict
    """
    match = _WITH_HISTORY.match(name)
    family = match["family"] if match is not None else name
    return {**params.get(_VARIANT_OF.get(family, family), {}), **params.get(family, {}), **params.get(name, {})}


def baseline_label(name: str) -> str:
    """Display name: ``"DMDc"``, ``"MLP (h = 2)"``; an unknown name is returned as is.

    Parameters
    ----------
    name : str
        A baseline name.

    Returns
    -------
    str
    """
    match = None if name in LABELS else _WITH_HISTORY.match(name)
    if match is not None and match["family"] in LABELS:
        return f"{LABELS[match['family']]} (h = {int(match['history'])})"
    return LABELS.get(name, name)


def make_baseline(name: str, overrides: dict | None = None, registry: dict | None = None):
    """The unfitted baseline ``name``, with ``history=k`` for ``<key>_h<k>``.

    Parameters
    ----------
    name : str
        A baseline name (module docstring).
    overrides : dict, optional
        Constructor keyword arguments over the registry's (a ``history`` here wins over the name's).
    registry : dict, optional
        name -> (class, kwargs); default :data:`BASELINES` (a study adds its persistence baseline).

    Returns
    -------
    estimator
        Unfitted.
    """
    registry = BASELINES if registry is None else registry
    family, history = _split(name, registry)
    cls, kwargs = registry[family]
    if history is not None:
        if "history" not in cls().get_params():
            why = " (a latent-state model: its state carries the past)" if cls is N4SID else ""
            raise ValueError(f"baseline {name!r}: {family} takes no history{why}")
        kwargs = {**kwargs, "history": history}
    return cls(**{**kwargs, **(overrides or {})})
