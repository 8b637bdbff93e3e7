"""Scalar helpers shared by every layer (no imports): the one clip and the one minmod."""

from __future__ import annotations


def clip(x: float, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi] (NaN passes through, so callers can detect it)."""
    return hi if x > hi else (lo if x < lo else x)


def minmod(a: float, b: float) -> float:
    """The smaller of ``a`` and ``b`` in magnitude if they share a sign, else 0."""
    if a > 0.0 and b > 0.0:
        return a if a < b else b
    if a < 0.0 and b < 0.0:
        return a if a > b else b
    return 0.0
