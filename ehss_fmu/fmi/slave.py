"""The base of the thin pythonfmu slaves (the only runtime module importing pythonfmu).

:class:`EhssSlave` registers every variable of an FMU's table with a getter/setter on
one ``values`` dict (a slave keeps no per-variable attributes), sets the metadata both
FMUs share and the FMI default experiment, logs errors with fmi2Error status, and saves
the complete FMU state: pythonfmu saves only registered variables by default, ours also
hold the core objects (integrator state, observers, adaptive parameters, filters).
A subclass sets ``STATE_ATTRS`` to the attributes that make up that state.

pythonfmu picks the class with the longest inheritance chain in the slave script, so a
subclass of :class:`EhssSlave` is found as the model class.
"""

from __future__ import annotations

import copy
import math
import pickle
from typing import Any

from pythonfmu import (
    DefaultExperiment,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.enums import Fmi2Status

from .. import __version__
from ..experiment import START_TIME, STEP_SIZE, STOP_TIME
from .variables import Variable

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


def first_non_finite(values: dict[str, Any], names: tuple[str, ...], t: float) -> str | None:
    """Message naming the first non-finite value among ``names``, else None."""
    for name in names:
        value = values[name]
        if not math.isfinite(value):
            return f"input {name} = {value!r} at t = {t:g} s is not finite"
    return None


class EhssSlave(Fmi2Slave):
    """Shared base: variable registration from a table, error log, complete FMU state."""

    author = AUTHOR
    license = LICENSE
    version = __version__
    default_experiment = DefaultExperiment(
        start_time=START_TIME, stop_time=STOP_TIME, step_size=STEP_SIZE
    )
    #: Attributes holding core objects that belong to the FMU state.
    STATE_ATTRS: tuple[str, ...] = ()

    def __init__(self, table: list[Variable], **kwargs: Any):
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}
        for var in table:
            self._register(var)

    def _register(self, var: Variable) -> None:
        values = self.values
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
        self.register_variable(_TYPES[var.type](var.name, **kwargs), nested=False)

    def log_error(self, message: str) -> None:
        """Log ``message`` with status fmi2Error (the FMI shim then returns fmi2Error)."""
        self.log(message, Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        """Log ``message`` with status fmi2Warning (the call itself still succeeds)."""
        self.log(message, Fmi2Status.warning)

    # ------------------------------------------------------------ complete FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        """A deep copy of the variables and core objects (fmi2GetFMUstate)."""
        return copy.deepcopy(
            {"values": self.values, **{name: getattr(self, name) for name in self.STATE_ATTRS}}
        )

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Restore a state (fmi2SetFMUstate); the state object stays reusable."""
        state = copy.deepcopy(state)
        self.values.clear()  # in place: the variable getters/setters close over this dict
        self.values.update(state.pop("values"))
        for name, value in state.items():
            setattr(self, name, value)

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        """Serialise a state (fmi2SerializeFMUstate). Only deserialise states you made."""
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict[str, Any]:
        """The inverse of :meth:`_fmu_state_to_bytes`."""
        return pickle.loads(data)
