"""Interval arithmetic over boxes ``lo <= v <= hi``, for the bounds of the stability certificate."""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["affine_box", "box_norm", "box_vertices"]


def affine_box(W, b, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-output interval of ``v @ W + b`` over the box: W (d, m), b (m,), lo/hi (d,)."""
    center, radius = (lo + hi) / 2, (hi - lo) / 2
    mid = center @ W + b
    half = radius @ np.abs(W)
    return mid - half, mid + half


def box_norm(lo, hi) -> float:
    """Largest Euclidean norm of a point in the box."""
    return float(np.linalg.norm(np.maximum(np.abs(lo), np.abs(hi))))


def box_vertices(lo, hi) -> np.ndarray:
    """The 2^d corners of the box: (2^d, d)."""
    return np.array(list(itertools.product(*zip(lo, hi))))
