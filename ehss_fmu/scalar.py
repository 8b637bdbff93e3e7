"""Scalar helpers shared by every layer (no imports): the one clip."""

from __future__ import annotations


def clip(x: float, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi] (NaN passes through, so callers can detect it)."""
    return hi if x > hi else (lo if x < lo else x)
