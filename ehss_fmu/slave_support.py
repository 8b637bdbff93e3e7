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


# ---------------------------------------------------------------- complete FMU state
# pythonfmu saves only registered variables by default; ours also hold the core objects
# (integrator state, observers, adaptive parameters, filters, counters). A slave lists
# the attributes that make up its state (see ehss_slave below).


def get_state(slave: Any) -> dict[str, Any]:
    """A deep copy of the slave's variables and core objects (fmi2GetFMUstate)."""
    import copy

    return copy.deepcopy(
        {"values": slave.values, **{name: getattr(slave, name) for name in slave.STATE_ATTRS}}
    )


def set_state(slave: Any, state: dict[str, Any]) -> None:
    """Restore a state from :func:`get_state` (fmi2SetFMUstate); the state stays reusable."""
    import copy

    state = copy.deepcopy(state)
    slave.values.clear()  # in place: the variable getters/setters close over this dict
    slave.values.update(state.pop("values"))
    for name, value in state.items():
        setattr(slave, name, value)


def state_to_bytes(state: dict[str, Any]) -> bytes:
    """Serialise a state (fmi2SerializeFMUstate). Only deserialise states you made."""
    import pickle

    return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)


def state_from_bytes(data: bytes) -> dict[str, Any]:
    """The inverse of :func:`state_to_bytes`."""
    import pickle

    return pickle.loads(data)


def ehss_slave(description: str, state: tuple[str, ...]):
    """Class decorator: the metadata and complete-state hooks both slaves share.

    (A decorator, not a base class: pythonfmu finds the slave by the literal text
    ``class X(Fmi2Slave):``.) ``state`` names the attributes that hold core objects.
    """
    from pythonfmu import DefaultExperiment

    def apply(cls: type) -> type:
        cls.author = AUTHOR
        cls.license = LICENSE
        cls.version = VERSION
        cls.description = description
        cls.default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)
        cls.STATE_ATTRS = state
        cls._get_fmu_state = get_state
        cls._set_fmu_state = set_state
        cls._fmu_state_to_bytes = staticmethod(state_to_bytes)
        cls._fmu_state_from_bytes = staticmethod(state_from_bytes)
        return cls

    return apply
