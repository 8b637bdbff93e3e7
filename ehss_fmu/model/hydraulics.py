"""Hydraulics of the servo valve and the cylinder chambers: the orifice law, once.

Critically centred 4-way valve, spool x_v = k_v sat(u, u_max)::

    Q_L = C_d w x_v sroot(p_s - p_r - sgn(x_v) p_L) / sqrt(rho)

``sroot(dp) = dp / (dp^2 + dp_reg^2)^(1/4)`` is the orifice root regularised near a zero
pressure drop: it equals ``sign(dp) sqrt(|dp|)`` to a relative ``(dp_reg/dp)^2 / 4`` and
has the finite slope ``1/sqrt(dp_reg)`` at zero (no NaN for ``p_L`` beyond the supply,
no infinite gain). The chambers' compressibility gives the pressure gain
``dp_L/dt = 4 beta_e / V_t (Q_L - A v - C_t p_L + Q_d)``.
"""

from __future__ import annotations

import math

from ..scalar import clip
from .params import PlantParams


def sroot(dp: float, dp_reg: float) -> float:
    """Regularised signed square root of a pressure drop [sqrt(Pa)]."""
    return dp / math.sqrt(math.sqrt(dp * dp + dp_reg * dp_reg))


def sroot_slope(dp: float, dp_reg: float) -> float:
    """d sroot / d dp [1/sqrt(Pa)]: (dp^2/2 + dp_reg^2) / (dp^2 + dp_reg^2)^(5/4)."""
    q = dp * dp + dp_reg * dp_reg
    return (0.5 * dp * dp + dp_reg * dp_reg) / (q * math.sqrt(math.sqrt(q)))


def valve_opening(u: float, p: PlantParams) -> float:
    """Spool position x_v = k_v sat(u, u_max) [m] for a command ``u`` [V]."""
    return p.k_v * clip(u, -p.u_max, p.u_max)


def load_flow(x_v: float, p_L: float, p: PlantParams, dp_reg: float) -> float:
    """Load flow Q_L [m3/s] through the critically centred 4-way valve."""
    dp = p.p_s - p.p_r - (p_L if x_v >= 0.0 else -p_L)
    return p.C_d * p.w * x_v * sroot(dp, dp_reg) / math.sqrt(p.rho)
