"""Valve-controlled hydraulic cylinder: the EHSS plant (docs/design.md, "Plant").

State ``(y, v, p_L)`` [m, m/s, Pa]; inputs ``u`` [V] (valve command) and ``F_ext`` [N]::

    m dv/dt                = A p_L - K y - B v - F_c tanh(v/v_s) - F_ext - f_d(t)
    (V_t/(4 beta_e)) dp_L/dt = Q_L - A v - C_t p_L + Q_d(t)
    Q_L = C_d w x_v sroot(p_s - p_r - sgn(x_v) p_L) / sqrt(rho),   x_v = k_v sat(u, u_max)
    f_d(t) = F_d0 + F_da sin(2 pi f_F t),   Q_d(t) = Q_d0 + Q_da sin(2 pi f_Q t)

``sroot(dp) = dp / (dp^2 + dp_reg^2)^(1/4)`` is the orifice root regularised near a zero
pressure drop: it equals ``sign(dp) sqrt(|dp|)`` to a relative ``(dp_reg/dp)^2 / 4`` and
has the finite slope ``1/sqrt(dp_reg)`` at zero (no NaN for ``p_L`` beyond the supply,
no infinite gain). The integrator is classical RK4 with the input held over each
communication step, split into at least ``ceil(h / h_max)`` equal substeps, and into more
where the orifice or the friction law makes the step stiff (:func:`substeps`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .hydraulics import load_flow, sroot_slope, valve_opening
from .params import (
    PAPER_DISTURBANCE,
    DisturbanceParams,
    InitialState,
    PlantParams,
    SolverParams,
    perturb,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PlantModel:
    """Parameters bundled for the right-hand side (truth plant)."""

    params: PlantParams = field(default_factory=PlantParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    solver: SolverParams = field(default_factory=SolverParams)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        self.params.validate()
        self.disturbance.validate()
        self.solver.validate()

    def __getstate__(self) -> dict:
        # The compiled right-hand side is a closure: rebuilt on demand, never pickled.
        return {k: v for k, v in self.__dict__.items() if k != "_rhs"}

    @property
    def rhs(self):
        """The compiled right-hand side ``f(t, y, v, p_L, x_v, F_ext / m)`` (cached)."""
        f = self.__dict__.get("_rhs")
        if f is None:
            f = make_rhs(self)
            object.__setattr__(self, "_rhs", f)  # a cache on a frozen dataclass
        return f


def make_rhs(model: PlantModel):
    """The right-hand side of ``model`` with its constants bound (the hot path)."""
    p = model.params
    d = model.disturbance
    A_m, K_m, B_m = p.A / p.m, p.K / p.m, p.B / p.m
    Fc_m, inv_vs = d.F_c / p.m, 1.0 / d.v_s
    Fd0_m, Fda_m, wF = d.F_d0 / p.m, d.F_da / p.m, TWO_PI * d.f_F
    Qd0, Qda, wQ = d.Q_d0, d.Q_da, TWO_PI * d.f_Q
    gain = 4.0 * p.beta_e / p.V_t
    A, C_t, dp_supply = p.A, p.C_t, p.p_s - p.p_r
    orifice = p.C_d * p.w / math.sqrt(p.rho)
    reg2 = model.solver.dp_reg**2
    sin, tanh, sqrt = math.sin, math.tanh, math.sqrt

    def f(
        t: float, y: float, v: float, p_L: float, x_v: float, F_ext_m: float
    ) -> tuple[float, float, float]:
        acc = A_m * p_L - K_m * y - B_m * v - F_ext_m - Fd0_m
        if Fda_m:
            acc -= Fda_m * sin(wF * t)
        if Fc_m:
            acc -= Fc_m * tanh(v * inv_vs)
        dp = dp_supply - (p_L if x_v >= 0.0 else -p_L)
        flow = orifice * x_v * dp / sqrt(sqrt(dp * dp + reg2)) - A * v - C_t * p_L + Qd0
        if Qda:
            flow += Qda * sin(wQ * t)
        return v, acc, gain * flow

    return f


def rhs(
    t: float, y: float, v: float, p_L: float, x_v: float, F_ext: float, model: PlantModel
) -> tuple[float, float, float]:
    """Time derivatives (dy/dt [m/s], dv/dt [m/s2], dp_L/dt [Pa/s]) at time ``t`` [s].

    ``x_v`` is the (already saturated) spool position [m], ``F_ext`` an external force
    [N] acting against positive motion.
    """
    return model.rhs(t, y, v, p_L, x_v, F_ext / model.params.m)


#: Largest |lambda| dt an RK4 substep may take on the stiff orifice and friction modes.
STIFF_STEP = 0.4
MAX_SUBSTEPS = 2000


def substeps(
    t: float,
    state: tuple[float, float, float],
    h: float,
    x_v: float,
    F_ext: float,
    model: PlantModel,
) -> int:
    """Number of RK4 substeps for one communication step of ``h`` [s].

    At least ``ceil(h / h_max)``; more where the flow law is stiff: near a zero pressure
    drop across an open orifice (the load pressure approaching supply) the pressure
    mode's rate 4 beta_e/V_t C_d w |x_v| sroot'(dp)/sqrt(rho) reaches 1e5 1/s. The drop
    is taken at its smallest value the current pressure rate can reach within the step,
    so a pressure heading for the supply is caught before it gets there. Likewise a
    velocity that may cross the friction's tanh band within the step gets substeps that
    move it by less than v_s/2 each.
    """
    p = model.params
    n = math.ceil(h / model.solver.h_max - 1e-9)
    _, dv_dt, dp_dt = rhs(t, state[0], state[1], state[2], x_v, F_ext, model)
    p_L = state[2]
    dp = p.p_s - p.p_r - (p_L if x_v >= 0.0 else -p_L)
    dp_near = max(abs(dp) - abs(dp_dt) * h, 0.0)
    gain = 4.0 * p.beta_e / p.V_t
    lam = (
        gain
        * (p.C_d * p.w * abs(x_v) / math.sqrt(p.rho))
        * sroot_slope(dp_near, model.solver.dp_reg)
        + gain * p.C_t
    )
    n = max(n, math.ceil(h * lam / STIFF_STEP))
    d = model.disturbance
    if d.F_c:
        n = max(n, math.ceil(h * d.F_c / (d.v_s * p.m) / STIFF_STEP))
        # Crossing the tanh band |v| < v_s: resolve it with substeps of < v_s / 2 each.
        if abs(state[1]) - abs(dv_dt) * h < 3.0 * d.v_s:
            n = max(n, math.ceil(abs(dv_dt) * h / (0.5 * d.v_s)))
    return max(1, min(n, MAX_SUBSTEPS))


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
    x_v = valve_opening(u, model.params)
    n = substeps(t, state, h, x_v, F_ext, model)
    dt = h / n
    half = 0.5 * dt
    sixth = dt / 6.0
    f = model.rhs
    F = F_ext / model.params.m
    y, v, p_L = state
    for i in range(n):
        ti = t + i * dt
        a1, b1, c1 = f(ti, y, v, p_L, x_v, F)
        a2, b2, c2 = f(ti + half, y + half * a1, v + half * b1, p_L + half * c1, x_v, F)
        a3, b3, c3 = f(ti + half, y + half * a2, v + half * b2, p_L + half * c2, x_v, F)
        a4, b4, c4 = f(ti + dt, y + dt * a3, v + dt * b3, p_L + dt * c3, x_v, F)
        y += sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        v += sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        p_L += sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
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
        span = self.model.params.p_s - self.model.params.p_r
        if abs(self.initial.p_L0) >= 2.0 * span:
            # Beyond twice the supply drop no flow law or seal is meaningful.
            raise ValueError(
                f"p_L0 = {self.initial.p_L0!r} Pa is outside the allowed range "
                f"(-{2 * span:g}, {2 * span:g})"
            )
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
            raise ValueError(f"plant input u = {u!r} V at t = {t:g} s is not finite")
        if not math.isfinite(F_ext):
            raise ValueError(f"plant input F_ext = {F_ext!r} N at t = {t:g} s is not finite")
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


def inverse_dynamics(
    reference: object, params: PlantParams, t: np.ndarray, dp_reg: float = SolverParams().dp_reg
) -> dict[str, np.ndarray]:
    """Open-loop command that makes the nominal plant follow ``reference`` exactly.

    From the jet (y_d, v_d, a_d, j_d): p_L = (m a + K y + B v)/A,
    dp_L = (m j + K v + B a)/A, Q_L = V_t/(4 beta_e) dp_L + A v + C_t p_L, then the
    orifice law solved for x_v and u = x_v / k_v. Returns arrays ``u`` [V], ``p_L`` [Pa],
    ``Q_L`` [m3/s] over the times ``t`` [s] (a feasibility check of a reference).
    """
    p = params
    jets = np.array([reference(float(ti)) for ti in t])  # type: ignore[operator]
    y, v, a, j = jets.T
    p_L = (p.m * a + p.K * y + p.B * v) / p.A
    dp_L = (p.m * j + p.K * v + p.B * a) / p.A
    Q_L = p.V_t / (4.0 * p.beta_e) * dp_L + p.A * v + p.C_t * p_L
    dp = p.p_s - p.p_r - np.where(Q_L >= 0.0, p_L, -p_L)
    root = dp / np.sqrt(np.sqrt(dp * dp + dp_reg * dp_reg))
    x_v = Q_L * math.sqrt(p.rho) / (p.C_d * p.w * root)
    return {"u": x_v / p.k_v, "p_L": p_L, "Q_L": Q_L}


def paper_plant(seed: int, fraction: float = 0.1) -> PlantModel:
    """The paper's test condition: parameters within +-``fraction`` (drawn from ``seed``)
    and friction, load and flow disturbances on (``PAPER_DISTURBANCE``)."""
    return PlantModel(perturb(PlantParams(), fraction, seed), PAPER_DISTURBANCE)
