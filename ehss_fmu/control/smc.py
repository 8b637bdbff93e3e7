"""Sliding-mode control (SMC) with a model-based equivalent control and a boundary layer.

S = e'' + 2 lam e' + lam^2 e with e = y - y_d and e'' from the nominal model::

    u = (y_d''' - f2' - f3 - 2 lam e'' - lam^2 e' - k_s S - eta sat(S/phi)) / g3

clipped to +-c_u. Under a Jacobi master it acts on the state predicted one sample ahead.
"""

from __future__ import annotations

from ..model.params import PlantParams
from ..scalar import clip
from ..signals import shift_jet
from .base import Controller, Jet, Measurements
from .gains import Bounds, SMCGains
from .nominal import NominalModel


class SlidingMode(Controller):
    """Sliding-mode control with model-based equivalent control and a boundary layer."""

    name = "smc"
    INTERNALS = ("smc.S", "smc.e", "smc.de", "smc.dde")

    def __init__(
        self, gains: SMCGains, nominal: PlantParams, bounds: Bounds, h: float, sample_delay: int = 1
    ):
        self.gains, self.model, self.bounds, self.h = gains, NominalModel(nominal), bounds, h
        self.sample_delay = sample_delay
        self.reset()

    def reset(self) -> None:
        """Forget the last command; clears the recorded internals."""
        self.u_prev = 0.0
        self._last = dict.fromkeys(self.INTERNALS, 0.0)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the SMC law; returns u [V]."""
        g, m = self.gains, self.model
        y, v, p_L = measurements
        x3 = m.p_to_x3 * p_L
        if self.sample_delay:
            y, v, x3 = m.predict((y, v, x3), self.u_prev, (0.0, 0.0, 0.0), self.h)
            reference = shift_jet(reference, self.h)
        f2 = m.f2(y, v)
        acc = x3 + f2
        e = y - reference[0]
        de = v - reference[1]
        dde = acc - reference[2]
        lam = g.lam
        S = dde + 2.0 * lam * de + lam * lam * e
        df2 = -(m.p.K * v + m.p.B * acc) / m.p.m
        sat = S / g.phi
        sat = 1.0 if sat > 1.0 else (-1.0 if sat < -1.0 else sat)
        num = reference[3] - df2 - m.f3(v, x3) - 2.0 * lam * dde - lam * lam * de
        num -= g.k_s * S + g.eta * sat
        u = num / m.g3(x3, num)
        u = clip(u, -self.bounds.c_u, self.bounds.c_u)
        self.u_prev = u
        self._last = {"smc.S": S, "smc.e": e, "smc.de": de, "smc.dde": dde}
        return u

    def internals(self) -> dict[str, float]:
        """Sliding variable S and the error derivatives."""
        return self._last
