"""The one Markdown table writer (variable tables, result tables)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def cell(value: Any, digits: int = 4) -> str:
    """A table cell: floats with ``digits`` significant digits, NaN empty, '|' escaped."""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.{digits}g}"
    return str(value).replace("|", "/")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 4) -> str:
    """A Markdown table with ``header`` and ``rows`` (cells formatted by :func:`cell`)."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(cell(v, digits) for v in row) + " |" for row in rows]
    return "\n".join(out)
