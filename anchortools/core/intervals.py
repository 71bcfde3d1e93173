"""Interval arithmetic over boxes ``lo <= v <= hi``, for the bounds of the stability certificate."""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["affine_box", "box_norm", "box_vertices"]


def affine_box(W, b, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-output interval of ``v @ W + b`` over the box: W (d, m), b (m,), lo/hi (d,).

    Parameters
    ----------
    W : array (d, m)
        Weight matrix of the affine map.
    b : array (m,)
        Offset of the affine map.
    lo, hi : arrays (d,)
        Lower and upper corners of the input box, ``lo <= hi``.

    Returns
    -------
    out_lo, out_hi : arrays (m,)
        Tight lower and upper bounds of each output over the box.
    """
    center, radius = (lo + hi) / 2, (hi - lo) / 2
    mid = center @ W + b
    half = radius @ np.abs(W)
    return mid - half, mid + half


def box_norm(lo, hi) -> float:
    """Largest Euclidean norm of a point in the box.

    Parameters
    ----------
    lo, hi : arrays (d,)
        Lower and upper corners of the box.

    Returns
    -------
    float
        ``max ||v||_2`` over ``lo <= v <= hi``.
    """
    return float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))


def box_vertices(lo, hi) -> np.ndarray:
    """The 2^d corners of the box: (2^d, d).

    Parameters
    ----------
    lo, hi : arrays (d,)
        Lower and upper corners of the box.

    Returns
    -------
    array (2^d, d)
        Every corner, one per row.
    """
    return np.array(list(itertools.product(*zip(lo, hi))))
