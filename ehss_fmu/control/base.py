"""The controller interface every control law implements.

A controller is a small stateful object: ``reset()`` returns it to its initial state,
``step(t, measurements, reference)`` samples the plant at ``t`` [s] and returns the
valve command u [V], ``internals()`` names the signals of the last step (published
by the controller FMU and recorded by the in-process loop). Measurements are
(y [m], v [m/s], p_L [Pa]); the reference is the jet (y_d, dy_d, ddy_d, dddy_d).
"""

from __future__ import annotations

from collections.abc import Sequence

from .gains import Bounds

Measurements = tuple[float, float, float]
Jet = tuple[float, float, float, float]


class Controller:
    """Base class: ``reset()``, ``step(t, measurements, reference) -> u``, ``internals()``."""

    name = "controller"

    #: Names returned by :meth:`internals` (fixed per class; FMU outputs use them).
    INTERNALS: tuple[str, ...] = ()

    def reset(self) -> None:  # pragma: no cover - overridden
        """Return to the initial state."""
        raise NotImplementedError

    def step(
        self, t: float, measurements: Measurements, reference: Jet
    ) -> float:  # pragma: no cover
        """Sample the measurements at ``t`` [s] and return the command u [V]."""
        raise NotImplementedError

    def internals(self) -> dict[str, float]:
        """Named internal signals of the last step (for plots and tests)."""
        return {}

    def internal_values(self) -> list[float] | Sequence[float]:
        """The values of :meth:`internals` in the order of :attr:`INTERNALS` (what a
        recorder keeps per step; a subclass may return them without building the dict)."""
        d = self.internals()
        return [d[name] for name in self.INTERNALS]

    def set_bounds(self, bounds: Bounds) -> None:
        """Take new bounds (the current value of time-varying ones); here only u's range."""
        self.bounds = bounds
        self.u_range = bounds.intervals()[3]

    def shaped(self) -> tuple[str, ...]:
        """Bounds (``c_y``, ``c_v``, ``c_p``, ``c_u``) that shaped the last command because
        the reference, or what it needs, lay outside them (the feasible part was tracked)."""
        return ()
