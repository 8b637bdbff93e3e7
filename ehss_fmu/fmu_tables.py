"""FMU variable tables, generated from the core's parameter dataclasses.

One table per FMU lists every variable: name, type, causality, variability, start
value, unit, description and range. The pythonfmu slaves register exactly these
variables, the ``.ssv`` parameter sets and the README tables are generated from them,
and tests check the built modelDescription.xml against them. No number is written
twice.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .controllers import BACKSTEPPING_INTERNALS
from .params import (
    GAINS,
    Bounds,
    ControllerConfig,
    DisturbanceParams,
    InitialState,
    PlantParams,
    SolverParams,
    range_text,
)
from .references import SIGNALS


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


def parameters_of(cls: type, prefix: str, group: str) -> list[Variable]:
    """Parameter variables for every field of the dataclass ``cls``."""
    out = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        symbol = meta.get("symbol") or ""
        desc = meta.get("description", "")
        if symbol and symbol != f.name:
            desc = f"{desc} ({symbol})"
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


def _io(name: str, causality: str, unit: str, description: str) -> Variable:
    return Variable(
        name=name,
        type="Real",
        causality=causality,
        variability="continuous",
        start=0.0,
        unit=unit,
        description=description,
    )


#: Parameter groups of the plant FMU: group -> (dataclass, name prefix).
PLANT_GROUPS: dict[str, tuple[type, str]] = {
    "params": (PlantParams, ""),
    "disturbance": (DisturbanceParams, ""),
    "initial": (InitialState, ""),
    "solver": (SolverParams, ""),
}

PLANT_INPUTS = [
    _io("u", "input", "V", "valve command"),
    _io("F_ext", "input", "N", "external load force (against positive motion)"),
]
PLANT_OUTPUTS = [
    _io("y", "output", "m", "piston position"),
    _io("v", "output", "m/s", "piston velocity"),
    _io("p_L", "output", "Pa", "load pressure p_1 - p_2"),
    _io("x_v", "output", "m", "valve spool position (saturated command times k_v)"),
    _io("Q_L", "output", "m3/s", "load flow through the valve"),
]


def plant_table() -> list[Variable]:
    """All variables of the plant FMU."""
    table = PLANT_INPUTS + PLANT_OUTPUTS
    for group, (cls, prefix) in PLANT_GROUPS.items():
        table += parameters_of(cls, prefix, group)
    return table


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
    _io("y", "input", "m", "measured piston position"),
    _io("v", "input", "m/s", "measured piston velocity"),
    _io("p_L", "input", "Pa", "measured load pressure"),
    _io("y_ref", "input", "m", "external reference position (reference = 'external')"),
    _io("dy_ref", "input", "m/s", "its first derivative"),
    _io("ddy_ref", "input", "m/s2", "its second derivative"),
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
    return _io(
        name, "output", unit, doc.replace("{i}", index).replace("{i+1}", str(int(index) + 1))
    )


CONTROLLER_OUTPUTS = [
    _io("u", "output", "V", "valve command"),
    _io("y_d", "output", "m", "reference position the controller tracks"),
    _io("dy_d", "output", "m/s", "its first derivative"),
    _io("e", "output", "m", "tracking error y - y_d at the last sample"),
] + [_internal(n) for n in BACKSTEPPING_INTERNALS]


def controller_table() -> list[Variable]:
    """All variables of the controller FMU."""
    table = CONTROLLER_INPUTS + CONTROLLER_OUTPUTS
    for group, (cls, prefix) in controller_groups().items():
        table += parameters_of(cls, prefix, group)
    return table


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

    def fmt(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.6g}"
        return f"`{value}`" if isinstance(value, str) else str(value)

    def rng(v: Variable) -> str:
        if v.lo is None and v.hi is None:
            return ""
        return range_text({"lo": v.lo, "hi": v.hi, "lo_open": v.lo_open, "hi_open": v.hi_open})

    rows = [
        "| name | causality | type | start | unit | range | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in table:
        start = fmt(v.start) if v.causality == "parameter" else ""
        rows.append(
            f"| `{v.name}` | {v.causality} | {v.type} | {start} | {v.unit} | {rng(v)} | "
            f"{v.description.replace('|', '/')} |"
        )
    return "\n".join(rows)
