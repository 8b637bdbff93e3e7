"""Helpers for the thin pythonfmu slaves (the only core module that imports pythonfmu).

``register_table`` registers every variable of an FMU's table with a getter/setter on
one ``values`` dict, so a slave keeps no per-variable attributes of its own.
"""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from . import __version__
from .fmu_tables import Variable

_TYPES = {"Real": Real, "Integer": Integer, "String": String}
_CAUSALITY = {
    "parameter": Fmi2Causality.parameter,
    "input": Fmi2Causality.input,
    "output": Fmi2Causality.output,
}
_VARIABILITY = {
    "fixed": Fmi2Variability.fixed,
    "continuous": Fmi2Variability.continuous,
    "discrete": Fmi2Variability.discrete,
}

AUTHOR = "ehss-fmu developers"
LICENSE = "MIT"
VERSION = __version__


def register_table(slave: Fmi2Slave, table: list[Variable], values: dict[str, Any]) -> None:
    """Register the variables of ``table`` on ``slave``, stored in ``values``."""
    for var in table:
        values[var.name] = var.start
        kwargs: dict[str, Any] = {
            "causality": _CAUSALITY[var.causality],
            "variability": _VARIABILITY[var.variability],
            "description": var.description or None,
            "getter": (lambda name=var.name: values[name]),
            "setter": (lambda value, name=var.name: values.__setitem__(name, value)),
        }
        if var.causality == "output":
            # Outputs are computed in exit_initialization_mode: exact at t = 0.
            kwargs["initial"] = Fmi2Initial.exact
        slave.register_variable(_TYPES[var.type](var.name, **kwargs), nested=False)


def report(slave: Fmi2Slave, message: str) -> None:
    """Log ``message`` with status error on the slave's FMU logger."""
    slave.log(message, Fmi2Status.error)


def check_inputs(values: dict[str, Any], names: tuple[str, ...], t: float) -> str | None:
    """Message naming the first non-finite input among ``names``, else None."""
    for name in names:
        value = values[name]
        if not math.isfinite(value):
            return f"input {name} = {value!r} at t = {t:g} s is not finite"
    return None
