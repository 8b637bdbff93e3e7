"""The plant FMU's variables: its inputs, outputs and every plant parameter."""

from __future__ import annotations

import functools

from ..model.params import (
    DisturbanceParams,
    InitialState,
    PlantParams,
    SensorParams,
    SolverParams,
    ValveParams,
)
from .variables import Variable, io_variable, parameters_of

#: Parameter groups of the plant FMU: group -> (dataclass, name prefix).
PLANT_GROUPS: dict[str, tuple[type, str]] = {
    "params": (PlantParams, ""),
    "disturbance": (DisturbanceParams, ""),
    "initial": (InitialState, ""),
    "solver": (SolverParams, ""),
    "valve": (ValveParams, ""),
    "sensors": (SensorParams, ""),
}

PLANT_INPUTS = [
    io_variable("u", "input", "V", "valve command"),
    io_variable("F_ext", "input", "N", "external load force (against positive motion)"),
]
PLANT_OUTPUTS = [
    io_variable("y", "output", "m", "piston position"),
    io_variable("v", "output", "m/s", "piston velocity"),
    io_variable("p_L", "output", "Pa", "load pressure p_1 - p_2"),
    io_variable(
        "x_v",
        "output",
        "m",
        "valve spool position (k_v sat(u) for the ideal valve, else the spool's state)",
    ),
    io_variable("Q_L", "output", "m3/s", "load flow through the valve"),
    io_variable(
        "y_m", "output", "m", "measured piston position (y with sensor noise and resolution)"
    ),
    io_variable(
        "p_L_m", "output", "Pa", "measured load pressure (p_L with sensor noise and resolution)"
    ),
]


def plant_table() -> list[Variable]:
    """All variables of the plant FMU (a new list of the same frozen variables)."""
    return list(_plant_table())


@functools.cache
def _plant_table() -> tuple[Variable, ...]:
    # Built once per process: every FMU instance registers it (~1 ms to build).
    table = PLANT_INPUTS + PLANT_OUTPUTS
    for group, (cls, prefix) in PLANT_GROUPS.items():
        table += parameters_of(cls, prefix, group)
    return tuple(table)
