"""Hydraulics of the servo valve and the cylinder chambers: the orifice law, once.

Critically centred 4-way valve, spool x_v = k_v sat(u, u_max)::

    Q_L = k_q x_v sroot(p_s - p_r - sgn(x_v) p_L),     k_q = C_d w / sqrt(rho)
    dp_L/dt = k_p (Q_L - A v - C_t p_L + Q_d),           k_p = 4 beta_e / V_t

``sroot(dp) = dp / (dp^2 + dp_reg^2)^(1/4)`` is the orifice root regularised near a zero
pressure drop: it equals ``sign(dp) sqrt(|dp|)`` to a relative ``(dp_reg/dp)^2 / 4`` and
has the finite slope ``1/sqrt(dp_reg)`` at zero (no NaN for ``p_L`` beyond the supply,
no infinite gain). ``k_p`` is the chambers' pressure gain (their compressibility).

Every user of the law (the plant's right-hand side and stiffness estimate, the load
flow, the inverse dynamics, the controllers' input gain g3) calls :func:`orifice_root`
(and :func:`sroot_slope`, its derivative), :func:`flow_gain` and
:func:`pressure_gain` from here. They work on floats and on numpy arrays alike
(``direction`` may be an array of +-1) without importing numpy.
"""

from __future__ import annotations

import math

from ..scalar import clip
from .params import PlantParams


def pressure_gain(p: PlantParams) -> float:
    """k_p = 4 beta_e / V_t [Pa/m3]: load-pressure rate per unit of net flow."""
    return 4.0 * p.beta_e / p.V_t


def hydraulic_natural_frequency(p: PlantParams) -> float:
    """omega_h = sqrt(4 beta_e A^2 / (V_t m)) [rad/s] of the cylinder and its load."""
    return math.sqrt(pressure_gain(p) * p.A**2 / p.m)


def flow_gain(p: PlantParams) -> float:
    """k_q = C_d w / sqrt(rho) [m2/(s sqrt(Pa))]: flow per spool opening and sqrt(drop)."""
    return p.C_d * p.w / p.rho**0.5


def orifice_root(p_L, direction, dp_supply: float, dp_reg: float):
    """sroot(dp_supply - direction p_L) [sqrt(Pa)] of the metering edges in use.

    ``p_L`` [Pa] the load pressure, ``direction`` +1 for a spool opening (or flow) >= 0
    else -1, ``dp_supply = p_s - p_r`` [Pa], ``dp_reg`` [Pa] the regularisation.
    """
    dp = dp_supply - direction * p_L
    return dp / (dp * dp + dp_reg * dp_reg) ** 0.25


def sroot_slope(dp, dp_reg: float):
    """d sroot / d dp [1/sqrt(Pa)] at a drop ``dp`` [Pa].

    (dp^2/2 + dp_reg^2) / (dp^2 + dp_reg^2)^(5/4), the derivative of :func:`orifice_root`'s
    law with respect to the drop.
    """
    q = dp * dp + dp_reg * dp_reg
    return (0.5 * dp * dp + dp_reg * dp_reg) / (q * q**0.25)


def direction_of(x: float) -> float:
    """+1.0 for ``x >= 0`` (a spool opening, a flow or a command), else -1.0."""
    return 1.0 if x >= 0.0 else -1.0


def valve_opening(u: float, p: PlantParams) -> float:
    """Spool position x_v = k_v sat(u, u_max) [m] for a command ``u`` [V]."""
    return p.k_v * clip(u, -p.u_max, p.u_max)


def load_flow(x_v: float, p_L: float, p: PlantParams, dp_reg: float) -> float:
    """Load flow Q_L [m3/s] through the critically centred 4-way valve."""
    return flow_gain(p) * x_v * orifice_root(p_L, direction_of(x_v), p.p_s - p.p_r, dp_reg)
