"""The one result type of a closed-loop run, from the in-process loop or the SSP master.

A :class:`RunResult` holds a numpy structured array with a ``time`` column [s] and one
column per signal named ``component.variable`` (the SSP's names: ``plant.y``,
``plant.u``, ``controller.y_d``, ``controller.beta_1``, ...), the error that ended the
run early (None for a complete run; the samples before it are kept) and the FMUs' log.
The EHSS accessors (``y``, ``u``, ``indices()``, ``margins()``...) read the columns of
the plant/controller system.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .metrics import Indices, constraint_margins, control_effort, tracking_indices

#: Controller connectors that are not internals of the control law.
CONTROLLER_IO = ("y", "v", "p_L", "y_ref", "dy_ref", "ddy_ref", "u", "y_d", "dy_d", "e")


def structured(columns: dict[str, np.ndarray]) -> np.ndarray:
    """A structured array (float64 columns, in the given order) from named 1-D arrays."""
    n = len(next(iter(columns.values()))) if columns else 0
    data = np.empty(n, dtype=[(name, "f8") for name in columns])
    for name, values in columns.items():
        data[name] = values
    return data


@dataclass
class RunResult:
    """Time series of one run (SI units); see the module docstring."""

    data: np.ndarray
    error: str | None = None
    log: list[tuple[str, int, str]] = field(default_factory=list)
    #: The controller's bounds (c_y [m], c_v [m/s], c_p [Pa], c_u [V]) for margins().
    bounds: tuple[float, float, float, float] | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def names(self) -> tuple[str, ...]:
        """Column names."""
        return self.data.dtype.names or ()

    def write_csv(self, path: Path | str) -> Path:
        """Write all columns as CSV (header row of names, floats round-trip exactly)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(self.names)
            for row in self.data:
                writer.writerow([repr(float(x)) for x in row])
        return path

    # ------------------------------------------------------------------ EHSS views
    @property
    def t(self) -> np.ndarray:
        """Communication points [s]."""
        return self.data["time"]

    @property
    def y(self) -> np.ndarray:
        """Piston position [m]."""
        return self.data["plant.y"]

    @property
    def v(self) -> np.ndarray:
        """Piston velocity [m/s]."""
        return self.data["plant.v"]

    @property
    def p_L(self) -> np.ndarray:
        """Load pressure [Pa]."""
        return self.data["plant.p_L"]

    @property
    def u(self) -> np.ndarray:
        """Valve command applied from each sample on [V]."""
        return self.data["plant.u"]

    @property
    def y_d(self) -> np.ndarray:
        """Reference position [m]."""
        return self.data["controller.y_d"]

    @property
    def dy_d(self) -> np.ndarray:
        """Reference velocity [m/s]."""
        return self.data["controller.dy_d"]

    @property
    def e(self) -> np.ndarray:
        """Tracking error y - y_d [m]."""
        return self.y - self.y_d

    @property
    def internals(self) -> dict[str, np.ndarray]:
        """The control law's internal signals, by their names without ``controller.``."""
        return {
            name.split(".", 1)[1]: self.data[name]
            for name in self.names
            if name.startswith("controller.") and name.split(".", 1)[1] not in CONTROLLER_IO
        }

    def indices(self, t_from: float = 0.0) -> Indices:
        """Me, mu_e, sigma_e over t >= t_from [s]."""
        return tracking_indices(self.t, self.e, t_from)

    def margins(self, bounds: tuple[float, float, float, float] | None = None) -> dict[str, float]:
        """max|x|/c for y, v, p_L, u (``bounds`` default: the run's own)."""
        bounds = bounds or self.bounds
        if bounds is None:
            raise ValueError("margins() needs the bounds (c_y, c_v, c_p, c_u) of the run")
        return constraint_margins(self.y, self.v, self.p_L, self.u, bounds)

    def effort(self) -> dict[str, float]:
        """RMS of u [V] and du/dt [V/s]."""
        return control_effort(self.t, self.u)

    def violated(self) -> bool:
        """True if any of y, v, p_L, u reached or left its bound."""
        return any(m >= 1.0 for m in self.margins().values())
