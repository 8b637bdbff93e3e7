"""The paper's reference signals with analytic derivatives (docs/design.md, "Reference signals").

========== ===================================================== ==========
name       y_d(t)                                                 default
========== ===================================================== ==========
arctan_sine  a atan(sin(2 pi f t)) (1 - exp(-r t))               a = 60 mm, f = 10 Hz, r = 8 1/s
sine         a sin(2 pi f t)                                      a = 60 mm, f = 1 Hz
multisine    a_1 sin(2 pi f_1 t) + a_2 sin(2 pi f_2 t)            50 mm @ 1 Hz + 30 mm @ 2 Hz
quasi_sine   c - a cos(2 pi f t) (1 - exp(-r t))                  c = a = 25 mm, f = 2 Hz, r = 1 1/s
========== ===================================================== ==========

(The paper prints ``60 arctan(sin(20 pi t))``, i.e. f = 10 Hz; kept as printed.) Each
signal returns the jet ``(y_d, dy_d, ddy_d, dddy_d)`` in m, m/s, m/s2, m/s3, computed
with Leibniz' and Faa di Bruno's rules (no numerical differentiation).

One formula per signal serves a time and an array of times: ``signal(t)`` evaluates it
with :mod:`math`, ``signal.jets(times)`` with numpy's ufuncs on every time at once (the
in-process loop's references for a whole run; numpy's sin/cos/exp/arctan may differ from
libm's in the last bit).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .parameters import ParamSet, nonnegative, param

Jet = tuple[float, float, float, float]
TWO_PI = 2.0 * math.pi


class _Functions:
    """The elementary functions a formula evaluates with: libm's for a time, numpy's for
    an array of times."""

    def __init__(self, sin: Any, cos: Any, exp: Any, atan: Any):
        self.sin, self.cos, self.exp, self.atan = sin, cos, exp, atan


SCALAR = _Functions(math.sin, math.cos, math.exp, math.atan)
ARRAY = _Functions(np.sin, np.cos, np.exp, np.arctan)


class Signal(ParamSet):
    """A reference: ``signal(t)`` is the jet at t [s]; :meth:`jets` the jets at many."""

    def __call__(self, t: float, fn: _Functions = SCALAR) -> Jet:  # pragma: no cover
        raise NotImplementedError

    def jets(self, times: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(y_d, dy_d, ddy_d, dddy_d) at every time of ``times`` [s], as float arrays."""
        t = np.asarray(times, dtype=float)
        return tuple(np.broadcast_to(np.asarray(c, dtype=float), t.shape) for c in self(t, ARRAY))

    def jet_rows(self, times: Any) -> list[Jet]:
        """The jets at ``times`` [s] as one tuple of floats per time (what a loop steps
        through: no numpy scalars on its hot path)."""
        return list(zip(*(c.tolist() for c in self.jets(times)), strict=True))


def _product(a: Jet, b: Jet) -> Jet:
    """Derivatives up to order 3 of a product (Leibniz)."""
    return (
        a[0] * b[0],
        a[1] * b[0] + a[0] * b[1],
        a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2],
        a[3] * b[0] + 3.0 * a[2] * b[1] + 3.0 * a[1] * b[2] + a[0] * b[3],
    )


def _sin_jet(amplitude: float, omega: float, t: float, fn: _Functions = SCALAR) -> Jet:
    s, c = fn.sin(omega * t), fn.cos(omega * t)
    return (
        amplitude * s,
        amplitude * omega * c,
        -amplitude * omega**2 * s,
        -amplitude * omega**3 * c,
    )


def _rise_jet(rate: float, t: float, fn: _Functions = SCALAR) -> Jet:
    """1 - exp(-r t) and its derivatives."""
    e = fn.exp(-rate * t)
    return (1.0 - e, rate * e, -(rate**2) * e, rate**3 * e)


@dataclass(frozen=True)
class ArctanSine(Signal):
    """a atan(sin(2 pi f t)) (1 - exp(-r t)): the paper's simulation signal (Fig. 2)."""

    amplitude: float = param(0.06, "m", "a", "gain of the arctan", lo=0.0)
    frequency: float = nonnegative(10.0, "Hz", "f", "frequency of the inner sine")
    rise_rate: float = nonnegative(8.0, "1/s", "r", "rate of the start-up envelope")

    def __call__(self, t: float, fn: _Functions = SCALAR) -> Jet:
        w = TWO_PI * self.frequency
        s = _sin_jet(1.0, w, t, fn)
        q = 1.0 + s[0] * s[0]
        # Products, not powers: numpy's and libm's pow may differ in the last bit.
        d1, d2, d3 = 1.0 / q, -2.0 * s[0] / (q * q), (6.0 * s[0] * s[0] - 2.0) / (q * q * q)
        inner = (
            fn.atan(s[0]),
            d1 * s[1],
            d2 * s[1] * s[1] + d1 * s[2],
            d3 * s[1] * s[1] * s[1] + 3.0 * d2 * s[1] * s[2] + d1 * s[3],
        )
        y = _product(inner, _rise_jet(self.rise_rate, t, fn))
        return (
            self.amplitude * y[0],
            self.amplitude * y[1],
            self.amplitude * y[2],
            self.amplitude * y[3],
        )


@dataclass(frozen=True)
class Sine(Signal):
    """a sin(2 pi f t): the paper's first experiment (Fig. 4)."""

    amplitude: float = param(0.06, "m", "a", "amplitude", lo=0.0)
    frequency: float = nonnegative(1.0, "Hz", "f", "frequency")

    def __call__(self, t: float, fn: _Functions = SCALAR) -> Jet:
        return _sin_jet(self.amplitude, TWO_PI * self.frequency, t, fn)


@dataclass(frozen=True)
class Multisine(Signal):
    """a_1 sin(2 pi f_1 t) + a_2 sin(2 pi f_2 t): the paper's Fig. 5."""

    amplitude_1: float = param(0.05, "m", "a_1", "amplitude of the first tone", lo=0.0)
    frequency_1: float = nonnegative(1.0, "Hz", "f_1", "frequency of the first tone")
    amplitude_2: float = param(0.03, "m", "a_2", "amplitude of the second tone", lo=0.0)
    frequency_2: float = nonnegative(2.0, "Hz", "f_2", "frequency of the second tone")

    def __call__(self, t: float, fn: _Functions = SCALAR) -> Jet:
        a = _sin_jet(self.amplitude_1, TWO_PI * self.frequency_1, t, fn)
        b = _sin_jet(self.amplitude_2, TWO_PI * self.frequency_2, t, fn)
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3])


@dataclass(frozen=True)
class QuasiSine(Signal):
    """c - a cos(2 pi f t) (1 - exp(-r t)): the paper's Fig. 6 (starts at c)."""

    offset: float = param(0.025, "m", "c", "offset")
    amplitude: float = param(0.025, "m", "a", "amplitude of the cosine", lo=0.0)
    frequency: float = nonnegative(2.0, "Hz", "f", "frequency")
    rise_rate: float = nonnegative(1.0, "1/s", "r", "rate of the start-up envelope")

    def __call__(self, t: float, fn: _Functions = SCALAR) -> Jet:
        w = TWO_PI * self.frequency
        c, s = fn.cos(w * t), fn.sin(w * t)
        cos_jet = (c, -w * s, -(w**2) * c, w**3 * s)
        y = _product(cos_jet, _rise_jet(self.rise_rate, t, fn))
        a = self.amplitude
        return (self.offset - a * y[0], -a * y[1], -a * y[2], -a * y[3])


def shift_jet(jet: Jet, h: float) -> Jet:
    """The jet ``h`` [s] later by its Taylor series (exact for cubics)."""
    y, d1, d2, d3 = jet
    return (
        y + h * (d1 + h * (d2 / 2.0 + h * d3 / 6.0)),
        d1 + h * (d2 + h * d3 / 2.0),
        d2 + h * d3,
        d3,
    )


#: Reference name -> its parameter dataclass (defaults are the paper's values).
SIGNALS: dict[str, type] = {
    "arctan_sine": ArctanSine,
    "sine": Sine,
    "multisine": Multisine,
    "quasi_sine": QuasiSine,
}


def make_reference(name: str, **params: Any) -> Any:
    """The reference signal ``name`` with optional parameter overrides.

    Raises ``ValueError`` for an unknown name or parameter.
    """
    if name not in SIGNALS:
        raise ValueError(f"reference = {name!r} is unknown; allowed: {', '.join(SIGNALS)}")
    cls = SIGNALS[name]
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(params) - known
    if unknown:
        raise ValueError(
            f"reference {name!r} has no parameter {sorted(unknown)[0]!r}; known: {sorted(known)}"
        )
    ref = cls(**params)
    ref.validate(prefix=name + ".")
    return ref
