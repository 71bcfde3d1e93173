"""Report formatting: numbers, Markdown tables and PNG figures (written atomically).

Reports consume results (dicts and arrays); nothing here knows about predictors or plants.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fmu_models.files import atomic_write

__all__ = ["fmt", "markdown_table", "new_figure", "save_figure"]


def fmt(value, spec: str = ".3f", missing: str = "failed") -> str:
    """Format a number, or ``missing`` for None / NaN / inf.

    Parameters
    ----------
    value : float, int, str or None
        The value; strings are returned unchanged.
    spec : str, default=".3f"
        A :func:`format` specification.
    missing : str, default="failed"
        Text for None and non-finite values.

    Returns
    -------
    str
    """
    if value is None or (isinstance(value, (float, np.floating)) and not np.isfinite(value)):
        return missing
    if isinstance(value, str):
        return value
    return format(value, spec)


def markdown_table(headers, rows) -> str:
    """A GitHub-flavoured Markdown table from a header list and rows of cell strings.

    Parameters
    ----------
    headers : sequence
        Column headers (converted with ``str``).
    rows : iterable of sequences
        Table rows, one cell per header (converted with ``str``).

    Returns
    -------
    str
        The table, lines joined by newlines (no trailing newline).
    """
    lines = ["| " + " | ".join(map(str, headers)) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(map(str, row)) + " |" for row in rows]
    return "\n".join(lines)


def new_figure(*args, **kwargs):
    """``matplotlib.pyplot.subplots`` on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def save_figure(fig, out_dir, name: str, dpi: int = 120) -> str:
    """Save ``fig`` as ``out_dir/name.png`` (atomically), close it, and return the file name (for Markdown).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure; closed afterwards.
    out_dir : str or Path
        Existing output directory.
    name : str
        File name without the ``.png`` suffix.
    dpi : int, default=120
        Resolution (dots per inch).

    Returns
    -------
    str
        ``name + ".png"``.
    """
    import matplotlib.pyplot as plt

    fname = f"{name}.png"
    try:
        with atomic_write(Path(out_dir) / fname, what="figure") as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return fname
