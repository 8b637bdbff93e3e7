"""FMU variable tables, generated from the core's parameter dataclasses.

One table per FMU (:mod:`.plant_variables`, :mod:`.controller_variables`) lists every
variable: name, type, causality, variability, start value, unit, description and
range. The pythonfmu slaves register exactly these variables, the ``.ssv`` parameter
sets and the documentation tables are generated from them, and tests check the built
modelDescription.xml against them. No number is written twice.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..markdown import markdown_table
from ..parameters import range_text


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    ``group`` and ``field`` locate a parameter in the core's dataclasses (``group`` is a
    key of the FMU's parameter groups); inputs and outputs have ``group = None``.
    """

    name: str
    type: str  # "Real", "Integer" or "String"
    causality: str  # "parameter", "input", "output"
    variability: str  # "fixed", "continuous", "discrete"
    start: Any
    unit: str = ""
    description: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    group: str | None = None
    field: str | None = None


def _type_of(value: Any) -> str:
    if isinstance(value, str):
        return "String"
    if isinstance(value, int) and not isinstance(value, bool):
        return "Integer"
    return "Real"


def parameters_of(
    cls: type, prefix: str, group: str, roles: Mapping[str, str] | None = None
) -> list[Variable]:
    """Parameter variables for every field of the dataclass ``cls``.

    ``roles`` maps a field to its role phrase, which opens its description in brackets
    (``[design gain, user-set] gain of step 1``).
    """
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        symbol = meta.get("symbol") or ""
        desc = meta.get("description", "")
        if symbol and symbol != f.name:
            desc = f"{desc} ({symbol})"
        if roles is not None:
            desc = f"[{roles[f.name]}] {desc}"
        out.append(
            Variable(
                name=prefix + f.name,
                type=_type_of(f.default),
                causality="parameter",
                variability="fixed",
                start=f.default,
                unit=meta.get("unit", ""),
                description=desc,
                lo=meta.get("lo"),
                hi=meta.get("hi"),
                lo_open=bool(meta.get("lo_open")),
                hi_open=bool(meta.get("hi_open")),
                group=group,
                field=f.name,
            )
        )
    return out


def io_variable(
    name: str, causality: str, unit: str, description: str, start: float = 0.0
) -> Variable:
    """An input or output Real (``start`` its value before the first step)."""
    return Variable(
        name=name,
        type="Real",
        causality=causality,
        variability="continuous",
        start=start,
        unit=unit,
        description=description,
    )


def build_group(cls: type, values: dict[str, Any], prefix: str) -> Any:
    """Instantiate ``cls`` from the FMU's current values (keyed by variable name)."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        value = values[prefix + f.name]
        if isinstance(f.default, float) and isinstance(value, int):
            value = float(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def markdown(table: list[Variable]) -> str:
    """A Markdown table of ``table`` (name, causality, type, start, unit, range, meaning)."""

    def start(v: Variable) -> str:
        if v.causality != "parameter":
            return ""
        if isinstance(v.start, float):
            return f"{v.start:.6g}"
        return f"`{v.start}`" if isinstance(v.start, str) else str(v.start)

    def rng(v: Variable) -> str:
        if v.lo is None and v.hi is None:
            return ""
        return range_text({"lo": v.lo, "hi": v.hi, "lo_open": v.lo_open, "hi_open": v.hi_open})

    header = ("name", "causality", "type", "start", "unit", "range", "description")
    rows = [
        (f"`{v.name}`", v.causality, v.type, start(v), v.unit, rng(v), v.description) for v in table
    ]
    return markdown_table(header, rows)
