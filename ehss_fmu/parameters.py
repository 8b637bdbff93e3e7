"""Typed parameter declarations: the one source of every number in ehss-fmu.

Every field carries its SI unit, the paper's symbol, a description and the allowed
range in its ``metadata`` (:func:`param`). The FMU variable tables, the ``.ssv``
parameter sets and the documentation tables are generated from these dataclasses;
:class:`ParamSet` validates a set against its ranges and names the offending field.
The plant's parameters live in :mod:`ehss_fmu.model.params`, the controllers' in
:mod:`ehss_fmu.control.gains`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field
from typing import Any, TypeVar

T = TypeVar("T")


def param(
    default: Any,
    unit: str,
    symbol: str,
    description: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """Declare a parameter field with unit, paper symbol, description and allowed range.

    ``lo``/``hi`` bound the value (closed unless ``lo_open``/``hi_open``); ``choices``
    restricts a string parameter.
    """
    meta = {
        "unit": unit,
        "symbol": symbol,
        "description": description,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
    }
    return field(default=default, metadata=meta)


def redefault(parent: type, name: str, default: Any) -> Any:
    """The field ``name`` of the dataclass ``parent`` (unit, symbol, range) with another
    default: a subclass's tuned value without a second copy of the metadata."""
    return field(default=default, metadata=parent.__dataclass_fields__[name].metadata)


def positive(default: float, unit: str, symbol: str, description: str) -> Any:
    """A strictly positive real parameter."""
    return param(default, unit, symbol, description, lo=0.0, lo_open=True)


def nonnegative(default: float, unit: str, symbol: str, description: str) -> Any:
    """A real parameter >= 0."""
    return param(default, unit, symbol, description, lo=0.0)


def range_text(meta: dict) -> str:
    """Human-readable allowed range of a field, e.g. ``(0, inf)`` or ``[0, 1]``."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = meta.get("lo")
    hi = meta.get("hi")
    left = "(" if (lo is None or meta.get("lo_open")) else "["
    right = ")" if (hi is None or meta.get("hi_open")) else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def check_field(obj: Any, f: dataclasses.Field, prefix: str = "") -> None:
    """Raise ``ValueError`` if the value of field ``f`` of ``obj`` is outside its range."""
    value = getattr(obj, f.name)
    meta = f.metadata
    name = prefix + f.name
    if meta.get("choices"):
        if value not in meta["choices"]:
            raise ValueError(f"{name} = {value!r} is not allowed; allowed: {range_text(meta)}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} = {value!r} is not a number; allowed range {range_text(meta)}")
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value!r} is not finite; allowed range {range_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    bad_hi = hi is not None and (value >= hi if meta.get("hi_open") else value > hi)
    if bad_lo or bad_hi:
        raise ValueError(
            f"{name} = {value!r} {meta.get('unit', '')} is outside the allowed range "
            f"{range_text(meta)}".replace("  ", " ")
        )


class ParamSet:
    """Mixin: range validation from field metadata, plus cross-field checks."""

    def validate(self, prefix: str = "") -> None:
        """Raise ``ValueError`` naming the field, its value and the allowed range."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            check_field(self, f, prefix)
        self._check_relations(prefix)

    def _check_relations(self, prefix: str) -> None:
        """Cross-field checks; overridden where fields depend on each other."""

    def replace(self: T, **changes: Any) -> T:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


def to_flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Field values of a parameter dataclass as ``{prefix + name: value}``."""
    return {prefix + f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def from_flat(cls: type[T], values: dict[str, Any], prefix: str = "") -> T:
    """Build ``cls`` from ``{prefix + name: value}``, ignoring other keys."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs = {k[len(prefix) :]: v for k, v in values.items() if k.startswith(prefix)}
    return cls(**{k: v for k, v in kwargs.items() if k in names})
