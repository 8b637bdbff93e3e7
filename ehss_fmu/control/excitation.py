"""The identification experiment (``algorithm = 'excite'``; ``ehss excite``).

A weak position loop holds the machine at its working point while a multisine on the
command excites the valve, the pressure and the load::

    y_h(t)  = y_0 + a_s sq(t / T_s)                  held point: steps up and down
    u_e(t)  = sat(sum_k a cos(2 pi f_k t + phi_k), a_u)        multisine, k = 0..n-1
    u(t)    = sat(k_p (y_h(t) - y) + u_e(t), u_limit, c_u)

with sq = +1 over the first half of each period and -1 over the second, the tones f_k
log-spaced from f_lo to f_hi, per-tone amplitude a = a_u / sqrt(n) (the sum's RMS is
a_u / sqrt(2), a single sine's) and Schroeder's phases phi_k = -pi k (k + 1) / n, which
keep the sum's crest factor low. A holding loop is what makes the experiment safe on a
cylinder without a spring, whose position integrates the flow: open loop, any offset of
the valve drifts it into its end stop.

Safety: once |y - y_0| > ``y_band`` or |v| > ``v_limit`` (v from successive samples of y),
the multisine is cut for the rest of the run (output ``excite.cut`` = 1); the holding loop
stays. The identification (:mod:`ehss_fmu.study.identify`) uses the applied u, so the
feedback part of the command is excitation too.

:func:`excitation` evaluates (y_h, u_e) at one time or an array of times with the same
numpy arithmetic: ``ehss excite``'s CSV holds the samples the controller FMU computes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..scalar import clip
from .base import Controller, Jet, Measurements
from .gains import Bounds, ExcitationParams


def tone_table(p: ExcitationParams) -> tuple[np.ndarray, np.ndarray, float]:
    """(f_k [Hz], phi_k [rad], per-tone amplitude a [V]) of the multisine."""
    n = p.tones
    k = np.arange(n)
    f = p.f_lo * (p.f_hi / p.f_lo) ** (k / max(n - 1, 1))
    phi = -math.pi * k * (k + 1) / n
    return f, phi, p.u_amplitude / math.sqrt(n)


def excitation(
    p: ExcitationParams, t: Any, tones: tuple[np.ndarray, np.ndarray, float] | None = None
) -> tuple[Any, Any]:
    """(y_h [m], u_e [V]) at the time or times ``t`` [s] (module docstring); ``tones``:
    :func:`tone_table` of ``p``, if made already."""
    f, phi, a = tone_table(p) if tones is None else tones
    t_arr = np.asarray(t, dtype=float)
    u = a * np.cos(2.0 * math.pi * np.multiply.outer(t_arr, f) + phi).sum(axis=-1)
    u_e = np.clip(u, -p.u_amplitude, p.u_amplitude)
    phase = np.mod(t_arr, p.step_period)
    y_h = p.y_0 + p.step_amplitude * np.where(phase < 0.5 * p.step_period, 1.0, -1.0)
    if t_arr.ndim == 0:
        return float(y_h), float(u_e)
    return y_h, u_e


class Excitation(Controller):
    """The identification experiment as a controller: ``step`` returns u [V]."""

    name = "excite"
    INTERNALS = ("excite.y_hold", "excite.u_exc", "excite.cut")

    def __init__(self, params: ExcitationParams, bounds: Bounds, h: float):
        params.validate(prefix="excite.")
        self.params, self.h = params, h
        self.tones = tone_table(params)
        self.set_bounds(bounds)
        self.reset()

    def set_bounds(self, bounds: Bounds) -> None:
        """Take new bounds: the command stays inside both c_u and +-u_limit."""
        super().set_bounds(bounds)
        lo, hi = self.u_range
        self.u_range = (max(lo, -self.params.u_limit), min(hi, self.params.u_limit))

    def reset(self) -> None:
        """Back to the start: excitation on, no previous sample."""
        self.cut = False
        self.y_prev: float | None = None
        self._last = dict.fromkeys(self.INTERNALS, 0.0)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the experiment (the reference is not used); returns u [V]."""
        p = self.params
        y = measurements[0]
        v = 0.0 if self.y_prev is None else (y - self.y_prev) / self.h
        self.y_prev = y
        if not self.cut and (abs(y - p.y_0) > p.y_band or abs(v) > p.v_limit):
            self.cut = True
        y_hold, u_exc = excitation(p, t, self.tones)
        if self.cut:
            u_exc = 0.0
        u = clip(p.k_p * (y_hold - y) + u_exc, *self.u_range)
        last = self._last
        last["excite.y_hold"], last["excite.u_exc"] = y_hold, u_exc
        last["excite.cut"] = 1.0 if self.cut else 0.0
        return u

    def internals(self) -> dict[str, float]:
        """Held point, multisine part of the command and the cut flag (updated in place)."""
        return self._last
