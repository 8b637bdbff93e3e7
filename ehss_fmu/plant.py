"""Valve-controlled hydraulic cylinder: the EHSS plant (DESIGN.md section 3).

State ``(y, v, p_L)`` [m, m/s, Pa]; inputs ``u`` [V] (valve command) and ``F_ext`` [N]::

    m dv/dt                = A p_L - K y - B v - F_c tanh(v/v_s) - F_ext - f_d(t)
    (V_t/(4 beta_e)) dp_L/dt = Q_L - A v - C_t p_L + Q_d(t)
    Q_L = C_d w x_v sroot(p_s - p_r - sgn(x_v) p_L) / sqrt(rho),   x_v = k_v sat(u, u_max)
    f_d(t) = F_d0 + F_da sin(2 pi f_F t),   Q_d(t) = Q_d0 + Q_da sin(2 pi f_Q t)

``sroot(dp) = dp / (dp^2 + dp_reg^2)^(1/4)`` is the orifice root regularised near a zero
pressure drop: it equals ``sign(dp) sqrt(|dp|)`` to a relative ``(dp_reg/dp)^2 / 4`` and
has the finite slope ``1/sqrt(dp_reg)`` at zero (no NaN for ``p_L`` beyond the supply,
no infinite gain). The integrator is fixed-step classical RK4 with the input held over
each communication step, split into ``ceil(h / h_max)`` equal substeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import DisturbanceParams, InitialState, PlantParams, SolverParams

TWO_PI = 2.0 * math.pi


def sroot(dp: float, dp_reg: float) -> float:
    """Regularised signed square root of a pressure drop [sqrt(Pa)]."""
    return dp / math.sqrt(math.sqrt(dp * dp + dp_reg * dp_reg))


def valve_opening(u: float, p: PlantParams) -> float:
    """Spool position x_v = k_v sat(u, u_max) [m] for a command ``u`` [V]."""
    if u > p.u_max:
        u = p.u_max
    elif u < -p.u_max:
        u = -p.u_max
    return p.k_v * u


def load_flow(x_v: float, p_L: float, p: PlantParams, dp_reg: float) -> float:
    """Load flow Q_L [m3/s] through the critically centred 4-way valve."""
    dp = p.p_s - p.p_r - (p_L if x_v >= 0.0 else -p_L)
    return p.C_d * p.w * x_v * sroot(dp, dp_reg) / math.sqrt(p.rho)


@dataclass(frozen=True)
class PlantModel:
    """Parameters bundled for the right-hand side (truth plant)."""

    params: PlantParams = PlantParams()
    disturbance: DisturbanceParams = DisturbanceParams()
    solver: SolverParams = SolverParams()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        self.params.validate()
        self.disturbance.validate()
        self.solver.validate()


def rhs(
    t: float, y: float, v: float, p_L: float, x_v: float, F_ext: float, model: PlantModel
) -> tuple[float, float, float]:
    """Time derivatives (dy/dt [m/s], dv/dt [m/s2], dp_L/dt [Pa/s]) at time ``t`` [s].

    ``x_v`` is the (already saturated) spool position [m], ``F_ext`` an external force
    [N] acting against positive motion.
    """
    p = model.params
    d = model.disturbance
    f_d = d.F_d0 + (d.F_da * math.sin(TWO_PI * d.f_F * t) if d.F_da else 0.0)
    Q_d = d.Q_d0 + (d.Q_da * math.sin(TWO_PI * d.f_Q * t) if d.Q_da else 0.0)
    friction = d.F_c * math.tanh(v / d.v_s) if d.F_c else 0.0
    dv = (p.A * p_L - p.K * y - p.B * v - friction - F_ext - f_d) / p.m
    Q_L = load_flow(x_v, p_L, p, model.solver.dp_reg)
    dp = 4.0 * p.beta_e / p.V_t * (Q_L - p.A * v - p.C_t * p_L + Q_d)
    return v, dv, dp


def rk4_step(
    t: float,
    state: tuple[float, float, float],
    h: float,
    u: float,
    F_ext: float,
    model: PlantModel,
) -> tuple[float, float, float]:
    """Advance ``state`` from ``t`` to ``t + h`` [s] with ``u`` [V] and ``F_ext`` [N] held.

    Uses ``ceil(h / h_max)`` classical RK4 substeps of equal length.
    """
    n = max(1, math.ceil(h / model.solver.h_max - 1e-9))
    dt = h / n
    x_v = valve_opening(u, model.params)
    y, v, p_L = state
    for i in range(n):
        ti = t + i * dt
        k1 = rhs(ti, y, v, p_L, x_v, F_ext, model)
        k2 = rhs(
            ti + 0.5 * dt,
            y + 0.5 * dt * k1[0],
            v + 0.5 * dt * k1[1],
            p_L + 0.5 * dt * k1[2],
            x_v,
            F_ext,
            model,
        )
        k3 = rhs(
            ti + 0.5 * dt,
            y + 0.5 * dt * k2[0],
            v + 0.5 * dt * k2[1],
            p_L + 0.5 * dt * k2[2],
            x_v,
            F_ext,
            model,
        )
        k4 = rhs(ti + dt, y + dt * k3[0], v + dt * k3[1], p_L + dt * k3[2], x_v, F_ext, model)
        y += dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        v += dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        p_L += dt / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    return y, v, p_L


class Plant:
    """The plant as a stateful block: ``reset()``, then ``step(t, h, u, F_ext)``.

    Parameters
    ----------
    model : PlantModel
        Truth parameters, disturbances and solver settings.
    initial : InitialState
        State at ``reset()``.
    """

    def __init__(self, model: PlantModel | None = None, initial: InitialState | None = None):
        self.model = model or PlantModel()
        self.initial = initial or InitialState()
        self.model.validate()
        self.initial.validate()
        self.reset()

    def reset(self) -> None:
        """Return to the initial state."""
        self.state = (self.initial.y_0, self.initial.v_0, self.initial.p_L0)

    def step(self, t: float, h: float, u: float, F_ext: float = 0.0) -> tuple[float, float, float]:
        """Advance from ``t`` to ``t + h`` [s] with the valve command ``u`` [V] held.

        Raises ``ValueError`` for a non-finite input and ``FloatingPointError`` if the
        state stops being finite (an unstable loop), so no NaN is ever returned.
        """
        if not math.isfinite(u):
            raise ValueError(f"plant input u = {u!r} V is not finite")
        if not math.isfinite(F_ext):
            raise ValueError(f"plant input F_ext = {F_ext!r} N is not finite")
        new = rk4_step(t, self.state, h, u, F_ext, self.model)
        if not all(math.isfinite(x) for x in new):
            raise FloatingPointError(
                f"plant state became non-finite at t = {t + h:g} s (from {self.state})"
            )
        self.state = new
        return new

    def flow(self, u: float) -> tuple[float, float]:
        """(x_v [m], Q_L [m3/s]) at the current state for the command ``u`` [V]."""
        x_v = valve_opening(u, self.model.params)
        return x_v, load_flow(x_v, self.state[2], self.model.params, self.model.solver.dp_reg)
