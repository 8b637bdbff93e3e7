"""The controller FMU's variables: measurements in, command and internals out, and
every controller parameter (configuration, bounds, nominal plant, references, gains)."""

from __future__ import annotations

from ..control.backstepping import BACKSTEPPING_INTERNALS
from ..control.gains import GAINS, Bounds, ControllerConfig
from ..model.params import PlantParams
from ..signals import SIGNALS
from .variables import Variable, io_variable, parameters_of


def controller_groups() -> dict[str, tuple[type, str]]:
    """Parameter groups of the controller FMU: group -> (dataclass, name prefix)."""
    groups: dict[str, tuple[type, str]] = {
        "config": (ControllerConfig, ""),
        "bounds": (Bounds, ""),
        "nominal": (PlantParams, "nominal."),
    }
    for name, cls in SIGNALS.items():
        groups["ref:" + name] = (cls, name + ".")
    for name, cls in GAINS.items():
        groups["gains:" + name] = (cls, name + ".")
    return groups


CONTROLLER_INPUTS = [
    io_variable("y", "input", "m", "measured piston position"),
    io_variable("v", "input", "m/s", "measured piston velocity"),
    io_variable("p_L", "input", "Pa", "measured load pressure"),
    io_variable("y_ref", "input", "m", "external reference position (reference = 'external')"),
    io_variable("dy_ref", "input", "m/s", "its first derivative"),
    io_variable("ddy_ref", "input", "m/s2", "its second derivative"),
]

_INTERNAL_DOC = {
    "z": ("1", "backstepping error z_{i} (mapped coordinates for ndo_anc)"),
    "alpha": ("", "virtual control alpha_{i} (physical units of x_{i+1}; V for i = 3)"),
    "beta": ("1", "filter input beta_{i} (virtual control in the coordinates of x_{i+1})"),
    "q1": ("1", "second-order filter output q1 of beta_{i}"),
    "q2": ("1/s", "second-order filter derivative estimate q2 of beta_{i}"),
    "Dhat": ("", "NDO estimate of the lumped disturbance D_{i} in dx_{i}/dt"),
    "theta": ("", "adaptive NN parameter theta_hat_{i}"),
}


def _internal(name: str) -> Variable:
    stem, index = name.rsplit("_", 1)
    unit, doc = _INTERNAL_DOC[stem]
    return io_variable(
        name, "output", unit, doc.replace("{i}", index).replace("{i+1}", str(int(index) + 1))
    )


CONTROLLER_OUTPUTS = [
    io_variable("u", "output", "V", "valve command"),
    io_variable("y_d", "output", "m", "reference position the controller tracks"),
    io_variable("dy_d", "output", "m/s", "its first derivative"),
    io_variable("e", "output", "m", "tracking error y - y_d at the last sample"),
] + [_internal(n) for n in BACKSTEPPING_INTERNALS]


def controller_table() -> list[Variable]:
    """All variables of the controller FMU."""
    table = CONTROLLER_INPUTS + CONTROLLER_OUTPUTS
    for group, (cls, prefix) in controller_groups().items():
        table += parameters_of(cls, prefix, group)
    return table
