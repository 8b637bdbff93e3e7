"""Valve-controlled hydraulic cylinder: the EHSS plant (docs/design.md, "Plant").

State ``(y, v, p_L)`` [m, m/s, Pa]; inputs ``u`` [V] (valve command) and ``F_ext`` [N]::

    m dv/dt                = A p_L - K y - B v - F_c tanh(v/v_s) - F_ext - f_d(t)
    (V_t/(4 beta_e)) dp_L/dt = Q_L - A v - C_t p_L + Q_d(t)
    Q_L = C_d w x_v sroot(p_s - p_r - sgn(x_v) p_L) / sqrt(rho),   x_v = k_v sat(u, u_max)
    f_d(t) = F_d0 + F_da sin(2 pi f_F t),   Q_d(t) = Q_d0 + Q_da sin(2 pi f_Q t)

The orifice law and the pressure gain 4 beta_e/V_t are those of
:mod:`ehss_fmu.model.hydraulics`. The integrator is DOP853 (8th order, 12 stages,
:mod:`ehss_fmu.model.dop853`) with the input held over each communication step ``h``,
split into ``n`` equal substeps chosen from the state (:func:`make_substeps`)::

    n = max(ceil(h / h_max), ceil(h rho / Z), band),
    rho = omega_0 + k_p (k_q |x_v| sroot'(dp_near) + C_t) + (B + F_c / v_s) / m

``omega_0 = sqrt((K + k_p A^2) / m)`` bounds the hydraulic mode, the second term is the
pressure mode's own rate at the smallest drop ``dp_near`` the current pressure rate can
reach within the step (1e5 1/s near the supply), the third the friction's; ``Z`` keeps
``rho dt`` where the 8th-order error of the hydraulic mode, excited afresh by every new
input, stays below 5e-8 of the range (checked against Radau on every reference).
``band`` resolves a crossing of the friction's tanh band ``|v| < v_s``: substeps that move v by
less than v_s / 4 each, over the change ``|dv/dt| h + (A/m) |dp_L/dt| h^2 / 2`` the step can reach.

Where ``ehss build`` compiled it, the same step runs in C (:mod:`ehss_fmu.model.kernel`,
operand for operand the code below, so the two agree to rounding); elsewhere, or with
``EHSS_PURE_PYTHON=1``, the pure-Python code runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..scalar import clip
from . import kernel
from .dop853 import dop853_substep
from .hydraulics import (
    flow_gain,
    load_flow,
    orifice_root,
    pressure_gain,
    sroot_slope,
    valve_opening,
)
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
        # The compiled closures are rebuilt on demand, never pickled.
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def _cached(self, name: str, factory):
        f = self.__dict__.get(name)
        if f is None:
            f = factory(self)
            object.__setattr__(self, name, f)  # a cache on a frozen dataclass
        return f

    @property
    def rhs(self):
        """The compiled right-hand side ``f(t, y, v, p_L, x_v, F_ext / m)`` (cached)."""
        return self._cached("_rhs", make_rhs)

    @property
    def substeps(self):
        """The compiled substep count ``count(h, x_v, v, p_L, dv_dt, dp_dt)`` (cached)."""
        return self._cached("_substeps", make_substeps)

    @property
    def advance(self):
        """The compiled step ``advance(t, state, h, u, F_ext, n=None)`` (cached)."""
        return self._cached("_advance", make_advance)


def constants(model: PlantModel) -> dict[str, float]:
    """The constants of the right-hand side, the substep rule and the step, by name.

    One place for all three (and for the compiled kernel, which takes them in the order
    of :data:`ehss_fmu.model.kernel.KERNEL_CONSTANTS`).
    """
    p = model.params
    d = model.disturbance
    k_p = pressure_gain(p)
    # The rates that do not depend on the state: hydraulic/spring mode, damping,
    # friction, leakage.
    base = math.sqrt((p.K + k_p * p.A * p.A) / p.m) + (p.B + d.F_c / d.v_s) / p.m + k_p * p.C_t
    return {
        "A_m": p.A / p.m,
        "K_m": p.K / p.m,
        "B_m": p.B / p.m,
        "Fc_m": d.F_c / p.m,
        "inv_vs": 1.0 / d.v_s,
        "Fd0_m": d.F_d0 / p.m,
        "Fda_m": d.F_da / p.m,
        "wF": TWO_PI * d.f_F,
        "Qd0": d.Q_d0,
        "Qda": d.Q_da,
        "wQ": TWO_PI * d.f_Q,
        "gain": k_p,
        "A": p.A,
        "C_t": p.C_t,
        "dp_supply": p.p_s - p.p_r,
        "k_q": flow_gain(p),
        "dp_reg": model.solver.dp_reg,
        "h_max": model.solver.h_max,
        "k_pq": k_p * flow_gain(p),
        "base": base,
        "band": 3.0 * d.v_s if d.F_c else -1.0,
        "band_dv": BAND_STEP * d.v_s,
        "stiff_step": STIFF_STEP,
        "max_substeps": float(MAX_SUBSTEPS),
        "u_max": p.u_max,
        "k_v": p.k_v,
        "inv_m": 1.0 / p.m,
    }


def make_rhs(model: PlantModel):
    """The right-hand side of ``model`` with its constants bound (the hot path)."""
    c = constants(model)
    A_m, K_m, B_m, Fc_m, inv_vs = c["A_m"], c["K_m"], c["B_m"], c["Fc_m"], c["inv_vs"]
    Fd0_m, Fda_m, wF, Qd0, Qda, wQ = c["Fd0_m"], c["Fda_m"], c["wF"], c["Qd0"], c["Qda"], c["wQ"]
    gain, A, C_t, dp_supply = c["gain"], c["A"], c["C_t"], c["dp_supply"]
    k_q, dp_reg = c["k_q"], c["dp_reg"]
    sin, tanh = math.sin, math.tanh

    def f(
        t: float, y: float, v: float, p_L: float, x_v: float, F_ext_m: float
    ) -> tuple[float, float, float]:
        acc = A_m * p_L - K_m * y - B_m * v - F_ext_m - Fd0_m
        if Fda_m:
            acc -= Fda_m * sin(wF * t)
        if Fc_m:
            acc -= Fc_m * tanh(v * inv_vs)
        root = orifice_root(p_L, 1.0 if x_v >= 0.0 else -1.0, dp_supply, dp_reg)
        flow = k_q * x_v * root - A * v - C_t * p_L + Qd0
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


#: Largest rho dt of a DOP853 substep (rho: the rate bound of the module docstring).
#: Calibrated against Radau: every reference and the stress scenario stay below 5e-8
#: of their range (the bar is 1e-6). 2.2 takes one substep at 1 ms up to arctan_sine's
#: peak orifice rate; 1.0 would be 100x more accurate there at 1.6x the substeps.
STIFF_STEP = 2.2
#: Largest change of v within a substep inside the friction's tanh band [v_s].
BAND_STEP = 0.25
MAX_SUBSTEPS = 2000


def make_substeps(model: PlantModel):
    """``count(h, x_v, v, p_L, dv_dt, dp_dt) -> n`` of ``model`` (module docstring)."""
    c = constants(model)
    h_max, dp_reg, dp_supply, k_pq = c["h_max"], c["dp_reg"], c["dp_supply"], c["k_pq"]
    base, band, band_dv, A_m = c["base"], c["band"], c["band_dv"], c["A_m"]
    ceil = math.ceil

    def count(h: float, x_v: float, v: float, p_L: float, dv_dt: float, dp_dt: float) -> int:
        n = ceil(h / h_max - 1e-9)
        # The smallest metering drop the current pressure rate can reach within the step.
        drop = dp_supply - (p_L if x_v >= 0.0 else -p_L)
        near = abs(drop) - abs(dp_dt) * h
        rate = base + k_pq * abs(x_v) * sroot_slope(near if near > 0.0 else 0.0, dp_reg)
        n = max(n, ceil(h * rate / STIFF_STEP))
        # The velocity change the step can reach: the pressure rate changes the
        # acceleration within the step too (a valve reversal does it within one step).
        reach = abs(dv_dt) * h + 0.5 * A_m * abs(dp_dt) * h * h
        if abs(v) - reach < band:  # may cross the tanh band within the step
            n = max(n, ceil(reach / band_dv))
        return max(1, min(n, MAX_SUBSTEPS))

    return count


def make_advance(model: PlantModel, compiled: bool | None = None):
    """``advance(t, state, h, u, F_ext, n=None)`` of ``model``: one communication step.

    ``n`` forces the substep count (convergence tests); by default
    :func:`make_substeps` chooses it from the state. ``compiled``: use the C kernel
    (:mod:`ehss_fmu.model.kernel`; None: where it is built and not switched off), else
    the pure-Python path below; both give the same results to rounding.
    """
    if compiled is None:
        compiled = kernel.enabled()
    if compiled:
        return kernel.make_advance(constants(model))
    c = constants(model)
    f = model.rhs
    count = model.substeps
    inv_m, u_max, k_v = c["inv_m"], c["u_max"], c["k_v"]

    def advance(
        t: float, state: tuple[float, float, float], h: float, u: float, F_ext: float, n=None
    ) -> tuple[float, float, float]:
        x_v = k_v * clip(u, -u_max, u_max)  # valve_opening, without the attribute lookups
        F = F_ext * inv_m
        y, v, p_L = state
        k1 = f(t, y, v, p_L, x_v, F)  # also the first stage of the first substep
        if n is None:
            n = count(h, x_v, v, p_L, k1[1], k1[2])
        dt = h / n
        y, v, p_L = dop853_substep(f, t, y, v, p_L, dt, x_v, F, k1)
        for i in range(1, n):
            ti = t + i * dt
            y, v, p_L = dop853_substep(f, ti, y, v, p_L, dt, x_v, F, f(ti, y, v, p_L, x_v, F))
        return y, v, p_L

    return advance


def substeps(
    t: float,
    state: tuple[float, float, float],
    h: float,
    u: float,
    F_ext: float,
    model: PlantModel,
) -> int:
    """Number of DOP853 substeps the step from ``t`` over ``h`` [s] takes."""
    x_v = valve_opening(u, model.params)
    d = rhs(t, state[0], state[1], state[2], x_v, F_ext, model)
    return model.substeps(h, x_v, state[1], state[2], d[1], d[2])


def plant_step(
    t: float,
    state: tuple[float, float, float],
    h: float,
    u: float,
    F_ext: float,
    model: PlantModel,
    n: int | None = None,
) -> tuple[float, float, float]:
    """Advance ``state`` from ``t`` to ``t + h`` [s] with ``u`` [V] and ``F_ext`` [N] held.

    ``n`` equal DOP853 substeps; by default chosen from the state (module docstring).
    """
    return model.advance(t, state, h, u, F_ext, n)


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
        isfinite = math.isfinite
        if not isfinite(u):
            raise ValueError(f"plant input u = {u!r} V at t = {t:g} s is not finite")
        if not isfinite(F_ext):
            raise ValueError(f"plant input F_ext = {F_ext!r} N at t = {t:g} s is not finite")
        new = self.model.advance(t, self.state, h, u, F_ext)
        if not (isfinite(new[0]) and isfinite(new[1]) and isfinite(new[2])):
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
    Q_L = dp_L / pressure_gain(p) + p.A * v + p.C_t * p_L
    root = orifice_root(p_L, np.where(Q_L >= 0.0, 1.0, -1.0), p.p_s - p.p_r, dp_reg)
    x_v = Q_L / (flow_gain(p) * root)
    return {"u": x_v / p.k_v, "p_L": p_L, "Q_L": Q_L}


def paper_plant(seed: int, fraction: float = 0.1) -> PlantModel:
    """The paper's test condition: parameters within +-``fraction`` (drawn from ``seed``)
    and friction, load and flow disturbances on (``PAPER_DISTURBANCE``)."""
    return PlantModel(perturb(PlantParams(), fraction, seed), PAPER_DISTURBANCE)
