"""Help texts of the command line."""

from __future__ import annotations

import re

__all__ = ["plain_text"]


def plain_text(doc: str) -> str:
    """A module docstring as terminal help: reStructuredText roles and literals as plain text
    (``:mod:`a.b``` and ````x```` become ``a.b`` and ``x``).

    Parameters
    ----------
    doc : str
        The docstring.

    Returns
    -------
    str
    """
    doc = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc)
    return re.sub(r"``([^`]+)``", r"\1", doc)
