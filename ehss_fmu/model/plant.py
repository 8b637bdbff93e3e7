"""Valve-controlled hydraulic cylinder: the EHSS plant (docs/design.md, "Plant").

State ``(y, v, p_L)`` [m, m/s, Pa]; inputs ``u`` [V] (valve command) and ``F_ext`` [N]::

    m dv/dt                = A p_L - K y - B v - F_f(v) - F_ext - f_d(t)
    (V_t/(4 beta_e)) dp_L/dt = Q_L - A v - C_t p_L + Q_d(t)
    Q_L = C_d w x_o sroot(p_s - p_r - sgn(x_o) p_L) / sqrt(rho)
    F_f(v) = (F_c + F_st exp(-(v/v_st)^2)) tanh(v/v_s)       (F_st = 0: F_c tanh(v/v_s))
    f_d(t) = F_d0 + F_da sin(2 pi f_F t),   Q_d(t) = Q_d0 + Q_da sin(2 pi f_Q t)

The valve opening x_o is the ideal valve's x_v = k_v sat(u, u_max) (``valve_omega = 0``,
the default) or, with the servo valve's spool dynamics on, the spool state (x_v, w_v)
added to the state::

    dx_v/dt = w_v,   dw_v/dt = omega_v^2 (k_v sat(u, u_max) - x_v) - 2 zeta_v omega_v w_v
    x_o = sat(x_v, k_v u_max)     (the ports are fully open at the rated opening)

The spool starts centred and at rest (x_v = w_v = 0, the ideal valve's opening at u = 0).

The orifice law and the pressure gain 4 beta_e/V_t are those of
:mod:`ehss_fmu.model.hydraulics`. The integrator is DOP853 (8th order, 12 stages,
:mod:`ehss_fmu.model.dop853`) with the input held over each communication step ``h``,
split into ``n`` equal substeps chosen from the state (:func:`make_substeps`)::

    n = max(ceil(h / h_max), ceil(h rho / Z), band),
    rho = omega_0 + k_p (k_q |x_v| sroot'(dp_near) + C_t) + (B + F_c / v_s) / m
          [+ F_st (1/v_s + 1/v_st) / m]  [+ lambda_v]

``omega_0 = sqrt((K + k_p A^2) / m)`` bounds the hydraulic mode, the second term is the
pressure mode's own rate at the smallest drop ``dp_near`` the current pressure rate can
reach within the step (1e5 1/s near the supply), the third the friction's; ``Z`` keeps
``rho dt`` where the 8th-order error of the hydraulic mode, excited afresh by every new
input, stays below 5e-8 of the range (checked against Radau on every reference).
``band`` resolves a crossing of the friction's tanh band ``|v| < v_s``: substeps that move v by
less than v_s / 4 each, over the change ``|dv/dt| h + (A/m) |dp_L/dt| h^2 / 2`` the step can reach.
The bracketed terms are on only with the Stribeck excess (which also widens the band to
3 max(v_s, v_st) and refines it to min(v_s, v_st) / 4) and with the valve's spool,
``lambda_v`` = omega_v (zeta_v <= 1) or omega_v (zeta_v + sqrt(zeta_v^2 - 1)), the
modulus of its fastest eigenvalue. With the spool, |x_v| is the larger of the opening
and the command, ``dp_near`` comes from the smaller metering drop ``p_s - p_r - |p_L|``,
the pressure rate in the band's reach grows by the spool's travel
``k_q k_p sqrt(p_s - p_r + |p_L|) s`` with s = min(2 |x_cmd - x_v| + |w_v| h,
|w_v| h + (omega_v^2 |x_cmd - x_v| + 2 zeta_v omega_v |w_v|) h^2 / 2), and the spool's own
accuracy adds ``n >= ceil(h lambda_v / (min(1, 2 zeta_v) Z_v))`` (Z_v = 0.7: a lightly
damped spool rings long and carries every substep's phase error). Over a step the spool
is linear and independent of the cylinder, so its crossings of the flow law's kinks
(x_v = 0 and +-k_v u_max) are found from its analytic free response
(:func:`make_spool_events`) and the step is split there: no substep integrates across a
kink (one that does loses the 8th order: 1e-5 of p_L's range at 1 ms). Checked against
Radau on rich commands for 64 Hz to 2 kHz valves with zeta_v 0.1 to 3: below 2e-8 of the
range of every state.

Where ``ehss build`` compiled it, the same step runs in C (:mod:`ehss_fmu.model.kernel`,
operand for operand the code below, so the two agree to rounding); elsewhere, or with
``EHSS_PURE_PYTHON=1``, the pure-Python code runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..scalar import clip
from . import kernel
from .dop853 import dop853_substep, dop853_substep5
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
    RIG_DISTURBANCE,
    RIG_VALVE,
    DisturbanceParams,
    InitialState,
    PlantParams,
    SensorParams,
    SolverParams,
    ValveParams,
    perturb,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class PlantModel:
    """Parameters bundled for the right-hand side (truth plant)."""

    params: PlantParams = field(default_factory=PlantParams)
    disturbance: DisturbanceParams = field(default_factory=DisturbanceParams)
    solver: SolverParams = field(default_factory=SolverParams)
    valve: ValveParams = field(default_factory=ValveParams)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        self.params.validate()
        self.disturbance.validate()
        self.solver.validate()
        self.valve.validate()

    def parameter_values(self, sensors: SensorParams | None = None) -> dict[str, Any]:
        """The plant FMU's parameters of this model (and ``sensors``), flat by name: what
        a plant ``.ssv`` holds (the initial state and solver left out)."""
        values: dict[str, Any] = {}
        for obj in (self.params, self.disturbance, self.valve, sensors):
            if obj is not None:
                values.update({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
        return values

    @property
    def has_valve(self) -> bool:
        """True if the spool dynamics are on (the state is then (y, v, p_L, x_v, w_v))."""
        return self.valve.valve_omega > 0.0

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
    def rhs_valve(self):
        """The right-hand side with the spool ``f(t, y, v, p_L, x_v, w_v, x_cmd, F_ext / m)``
        (cached)."""
        return self._cached("_rhs_valve", make_rhs_valve)

    @property
    def substeps(self):
        """The compiled substep count ``count(h, x_v, v, p_L, dv_dt, dp_dt)`` (cached)."""
        return self._cached("_substeps", make_substeps)

    @property
    def substeps_valve(self):
        """The substep count with the spool
        ``count(h, x_cmd, x_v, w_v, v, p_L, dv_dt, dp_dt)`` (cached)."""
        return self._cached("_substeps_valve", make_substeps_valve)

    @property
    def advance(self):
        """The compiled step ``advance(t, state, h, u, F_ext, n=None)`` (cached); the state
        is (y, v, p_L), or (y, v, p_L, x_v, w_v) with the spool (:attr:`has_valve`)."""
        return self._cached("_advance", make_advance)


def constants(model: PlantModel) -> dict[str, float]:
    """The constants of the right-hand side, the substep rule and the step, by name.

    One place for all three (and for the compiled kernel, which takes them in the order
    of :data:`ehss_fmu.model.kernel.KERNEL_CONSTANTS`).
    """
    p = model.params
    d = model.disturbance
    va = model.valve
    k_p = pressure_gain(p)
    # The rates that do not depend on the state: hydraulic/spring mode, damping,
    # friction, leakage.
    if d.F_st:  # the Stribeck term's slope: its tanh and its exponential
        friction = (p.B + (d.F_c + d.F_st) / d.v_s + d.F_st / d.v_st) / p.m
        band, band_dv = 3.0 * max(d.v_s, d.v_st), BAND_STEP * min(d.v_s, d.v_st)
    else:
        friction = (p.B + d.F_c / d.v_s) / p.m
        band, band_dv = (3.0 * d.v_s if d.F_c else -1.0), BAND_STEP * d.v_s
    base = math.sqrt((p.K + k_p * p.A * p.A) / p.m) + friction + k_p * p.C_t
    # The spool's mode: |lambda| = omega (zeta <= 1), else omega (zeta + sqrt(zeta^2 - 1)).
    omega, zeta = va.valve_omega, va.valve_zeta
    valve_rate = omega * (zeta + math.sqrt(zeta * zeta - 1.0) if zeta > 1.0 else 1.0)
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
        "band": band,
        "band_dv": band_dv,
        "stiff_step": STIFF_STEP,
        "max_substeps": float(MAX_SUBSTEPS),
        "u_max": p.u_max,
        "k_v": p.k_v,
        "inv_m": 1.0 / p.m,
        "Fst_m": d.F_st / p.m,
        "inv_vst": 1.0 / d.v_st,
        "w2": omega * omega,
        "zw2": 2.0 * zeta * omega,
        "x_max": p.k_v * p.u_max,
        "base_v": base + valve_rate,
        # The spool mode's accuracy: a lightly damped spool rings over 1/(zeta omega),
        # carrying each substep's phase error along.
        "valve_acc": valve_rate / min(1.0, 2.0 * zeta),
        "valve_step": VALVE_STEP,
        **_spool_constants(omega, zeta),
        "bisections": float(BISECTIONS),
        "max_events": float(MAX_EVENTS),
        "max_found": float(MAX_FOUND),
    }


def _spool_constants(omega: float, zeta: float) -> dict[str, float]:
    """The spool's free response e = x_v - x_cmd: kind 0 underdamped (a = zeta omega,
    b = the damped frequency), 1 critical (a = omega), 2 overdamped (a, b the two real
    eigenvalues); ``scan`` samples per second of the event scan (8 + scan h per step)."""
    if omega == 0.0:
        return {"sp_kind": 0.0, "sp_a": 0.0, "sp_b": 1.0, "sp_scan": 0.0}
    if zeta < 1.0:
        kind, a, b = 0.0, zeta * omega, omega * math.sqrt(1.0 - zeta * zeta)
    elif zeta == 1.0:
        kind, a, b = 1.0, omega, 0.0
    else:
        root = math.sqrt(zeta * zeta - 1.0)
        kind, a, b = 2.0, -omega * (zeta - root), -omega * (zeta + root)
    return {"sp_kind": kind, "sp_a": a, "sp_b": b, "sp_scan": SCAN_RATE * omega}


#: Event scan of the spool: samples per radian of its natural frequency (a crossing of
#: a kink lies between two samples at most 1/4 rad apart, far below a half period).
SCAN_RATE = 4.0
#: Bisection steps locating a kink crossing (2^-60 of a scan interval).
BISECTIONS = 60
#: Most kink crossings split off within one step (more: the rest stay unsplit).
MAX_EVENTS = 16
#: Most crossings the scan collects before it sorts them.
MAX_FOUND = 64


def make_rhs(model: PlantModel) -> Callable[..., Any]:
    """The right-hand side of ``model`` with its constants bound (the hot path)."""
    c = constants(model)
    A_m, K_m, B_m, Fc_m, inv_vs = c["A_m"], c["K_m"], c["B_m"], c["Fc_m"], c["inv_vs"]
    Fd0_m, Fda_m, wF, Qd0, Qda, wQ = c["Fd0_m"], c["Fda_m"], c["wF"], c["Qd0"], c["Qda"], c["wQ"]
    gain, A, C_t, dp_supply = c["gain"], c["A"], c["C_t"], c["dp_supply"]
    k_q, dp_reg = c["k_q"], c["dp_reg"]
    Fst_m, inv_vst = c["Fst_m"], c["inv_vst"]
    sin, tanh, exp = math.sin, math.tanh, math.exp

    def f(
        t: float, y: float, v: float, p_L: float, x_v: float, F_ext_m: float
    ) -> tuple[float, float, float]:
        acc = A_m * p_L - K_m * y - B_m * v - F_ext_m - Fd0_m
        if Fda_m:
            acc -= Fda_m * sin(wF * t)
        if Fst_m:  # Stribeck: the excess decays with (v / v_st)^2
            s = v * inv_vst
            acc -= (Fc_m + Fst_m * exp(-(s * s))) * tanh(v * inv_vs)
        elif Fc_m:
            acc -= Fc_m * tanh(v * inv_vs)
        root = orifice_root(p_L, 1.0 if x_v >= 0.0 else -1.0, dp_supply, dp_reg)
        flow = k_q * x_v * root - A * v - C_t * p_L + Qd0
        if Qda:
            flow += Qda * sin(wQ * t)
        return v, acc, gain * flow

    return f


def make_rhs_valve(model: PlantModel) -> Callable[..., Any]:
    """The right-hand side with the spool's two states (module docstring), constants bound."""
    c = constants(model)
    f = model.rhs
    w2, zw2, x_max = c["w2"], c["zw2"], c["x_max"]

    def g(
        t: float, y: float, v: float, p_L: float, x_v: float, w_v: float, x_cmd: float, F: float
    ) -> tuple[float, float, float, float, float]:
        x_o = x_max if x_v > x_max else (-x_max if x_v < -x_max else x_v)
        dy, dv, dp = f(t, y, v, p_L, x_o, F)
        return dy, dv, dp, w_v, w2 * (x_cmd - x_v) - zw2 * w_v

    return g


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
#: Largest omega_v dt of a substep with the spool (its mode's own accuracy, see
#: :func:`make_substeps_valve`).
VALVE_STEP = 0.7
#: Largest change of v within a substep inside the friction's tanh band [v_s].
BAND_STEP = 0.25
MAX_SUBSTEPS = 2000


def make_substeps(model: PlantModel) -> Callable[..., Any]:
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


def make_substeps_valve(model: PlantModel) -> Callable[..., Any]:
    """``count(h, x_cmd, x_v, w_v, v, p_L, dv_dt, dp_dt) -> n`` with the spool (module
    docstring)."""
    c = constants(model)
    h_max, dp_reg, dp_supply, k_pq = c["h_max"], c["dp_reg"], c["dp_supply"], c["k_pq"]
    base, band, band_dv, A_m = c["base_v"], c["band"], c["band_dv"], c["A_m"]
    x_max, valve_acc, valve_step = c["x_max"], c["valve_acc"], c["valve_step"]
    w2, zw2 = c["w2"], c["zw2"]
    ceil, sqrt = math.ceil, math.sqrt

    def count(
        h: float,
        x_cmd: float,
        x_v: float,
        w_v: float,
        v: float,
        p_L: float,
        dv_dt: float,
        dp_dt: float,
    ) -> int:
        n = ceil(h / h_max - 1e-9)
        x_o = abs(x_v)
        if x_o > x_max:
            x_o = x_max
        if abs(x_cmd) > x_o:
            x_o = abs(x_cmd)
        near = dp_supply - abs(p_L) - abs(dp_dt) * h  # either metering edge
        rate = base + k_pq * x_o * sroot_slope(near if near > 0.0 else 0.0, dp_reg)
        n = max(n, ceil(h * rate / STIFF_STEP), ceil(h * valve_acc / valve_step))
        # The spool's travel within the step: at most twice its distance to the command
        # (a full overshoot), and what its initial speed and acceleration give.
        e0 = abs(x_cmd - x_v)
        wh = abs(w_v) * h
        travel = 2.0 * e0 + wh
        early = wh + 0.5 * (w2 * e0 + zw2 * abs(w_v)) * h * h
        if early < travel:
            travel = early
        dp_reach = abs(dp_dt) + k_pq * sqrt(dp_supply + abs(p_L)) * travel
        reach = abs(dv_dt) * h + 0.5 * A_m * dp_reach * h * h
        if abs(v) - reach < band:
            n = max(n, ceil(reach / band_dv))
        return max(1, min(n, MAX_SUBSTEPS))

    return count


def make_spool_events(model: PlantModel) -> Callable[..., Any]:
    """``events(h, x_cmd, x_v, w_v) -> [tau, ...]``: the times in (0, h) [s] at which the
    spool crosses a kink of the flow law (x_v = 0, where the metering edges switch, and
    x_v = +-k_v u_max, where the ports are fully open), sorted.

    Over a step the spool is a linear system with a constant input, independent of the
    cylinder: its free response is analytic (:func:`_spool_constants`). The step's
    integration is split at these times, so no DOP853 substep integrates across a kink
    (a kink inside a substep costs its 8th order: 1e-5 of p_L's range at 1 ms).
    """
    c = constants(model)
    kind, a, b, scan, x_max = c["sp_kind"], c["sp_a"], c["sp_b"], c["sp_scan"], c["x_max"]
    bisections, max_events, max_found = BISECTIONS, MAX_EVENTS, MAX_FOUND
    exp, cos, sin, ceil = math.exp, math.cos, math.sin, math.ceil
    levels = (0.0, x_max, -x_max)

    def events(h: float, x_cmd: float, x_v: float, w_v: float) -> list[float]:
        e0 = x_v - x_cmd
        if kind == 0.0:
            c1 = (w_v + a * e0) / b

            def e(tau: float) -> float:
                return exp(-(a * tau)) * (e0 * cos(b * tau) + c1 * sin(b * tau))
        elif kind == 1.0:
            c1 = w_v + a * e0

            def e(tau: float) -> float:
                return exp(-(a * tau)) * (e0 + c1 * tau)
        else:
            c1 = (w_v - b * e0) / (a - b)
            c2 = (a * e0 - w_v) / (a - b)

            def e(tau: float) -> float:
                return c1 * exp(a * tau) + c2 * exp(b * tau)

        n = 8 + ceil(scan * h)
        found: list[float] = []
        prev = [(x_cmd - level) + e0 > 0.0 for level in levels]
        lo_tau = 0.0
        for i in range(1, n + 1):
            tau = h * i / n
            ei = e(tau)
            for j, level in enumerate(levels):
                offset = x_cmd - level
                above = offset + ei > 0.0
                if above != prev[j] and len(found) < max_found:
                    lo, hi, side = lo_tau, tau, prev[j]
                    for _ in range(bisections):
                        mid = 0.5 * (lo + hi)
                        if (offset + e(mid) > 0.0) == side:
                            lo = mid
                        else:
                            hi = mid
                    found.append(0.5 * (lo + hi))
                prev[j] = above
            lo_tau = tau
        found.sort()
        out: list[float] = []
        edge = 1e-9 * h
        for r in found:
            if edge < r < h - edge and (not out or r - out[-1] > edge) and len(out) < max_events:
                out.append(r)
        return out

    return events


def make_advance(model: PlantModel, compiled: bool | None = None) -> Callable[..., Any]:
    """``advance(t, state, h, u, F_ext, n=None)`` of ``model``: one communication step.

    ``n`` forces the substep count (convergence tests); by default
    :func:`make_substeps` chooses it from the state. ``compiled``: use the C kernel
    (:mod:`ehss_fmu.model.kernel`; None: where it is built and not switched off), else
    the pure-Python path below; both give the same results to rounding.
    """
    if compiled is None:
        compiled = kernel.enabled()
    if compiled:
        return kernel.make_advance(constants(model), valve=model.has_valve)
    if model.has_valve:
        return _make_advance_valve(model)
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


def _make_advance_valve(model: PlantModel):
    """The pure-Python step with the spool: state (y, v, p_L, x_v, w_v)."""
    c = constants(model)
    g = model.rhs_valve
    count = model.substeps_valve
    events = make_spool_events(model)
    inv_m, u_max, k_v = c["inv_m"], c["u_max"], c["k_v"]
    ceil = math.ceil

    def advance(
        t: float,
        state: tuple[float, float, float, float, float],
        h: float,
        u: float,
        F_ext: float,
        n=None,
    ) -> tuple[float, float, float, float, float]:
        x_cmd = k_v * clip(u, -u_max, u_max)
        F = F_ext * inv_m
        y, v, p_L, x_v, w_v = state
        k1 = g(t, y, v, p_L, x_v, w_v, x_cmd, F)
        if n is None:
            n = count(h, x_cmd, x_v, w_v, v, p_L, k1[1], k1[2])
        bounds = [0.0, *events(h, x_cmd, x_v, w_v), h]
        x = state
        for j in range(len(bounds) - 1):
            start = bounds[j]
            length = bounds[j + 1] - start
            m = ceil(n * length / h - 1e-9)  # the step's substep size, per segment
            if m < 1:
                m = 1
            dt = length / m
            ts = t + start
            if j > 0:
                k1 = g(ts, *x, x_cmd, F)
            x = dop853_substep5(g, ts, *x, dt, x_cmd, F, k1)
            for i in range(1, m):
                ti = ts + i * dt
                x = dop853_substep5(g, ti, *x, dt, x_cmd, F, g(ti, *x, x_cmd, F))
        return x

    return advance


def substeps(
    t: float,
    state: tuple[float, float, float],
    h: float,
    u: float,
    F_ext: float,
    model: PlantModel,
) -> int:
    """Number of DOP853 substeps the step from ``t`` over ``h`` [s] takes (``state``
    with the spool's (x_v, w_v) where :attr:`PlantModel.has_valve`)."""
    x_v = valve_opening(u, model.params)
    if model.has_valve:
        y, v, p_L, xs, ws = state
        d = model.rhs_valve(t, y, v, p_L, xs, ws, x_v, F_ext / model.params.m)
        return model.substeps_valve(h, x_v, xs, ws, v, p_L, d[1], d[2])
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
        """Return to the initial state (the spool, if modelled, centred and at rest)."""
        self.state = (self.initial.y_0, self.initial.v_0, self.initial.p_L0)
        #: The spool's (x_v [m], w_v [m/s]); stays (0, 0) for the ideal valve.
        self.spool = (0.0, 0.0)
        #: (u, state, (x_v, Q_L)): the compiled step's flow at the state it reached.
        self._flow: tuple | None = None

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
        self._flow = None
        advance = self.model.advance
        if self.model.has_valve:
            full = advance(t, self.state + self.spool, h, u, F_ext)
            new = full[:3]
            if not all(isfinite(x) for x in full):
                raise FloatingPointError(
                    f"plant state became non-finite at t = {t + h:g} s "
                    f"(from {self.state}, spool {self.spool})"
                )
            self.spool = full[3:]
        else:
            new = advance(t, self.state, h, u, F_ext)
        if not (isfinite(new[0]) and isfinite(new[1]) and isfinite(new[2])):
            raise FloatingPointError(
                f"plant state became non-finite at t = {t + h:g} s (from {self.state})"
            )
        self.state = new
        flow = getattr(advance, "flow", None)  # the compiled step's
        if flow is not None:
            self._flow = (u, new, flow())
        return new

    def flow(self, u: float) -> tuple[float, float]:
        """(x_v [m], Q_L [m3/s]) at the current state for the command ``u`` [V].

        The ideal valve's x_v = k_v sat(u); with the spool dynamics the spool's state
        (``u`` acts only through the next steps) and Q_L through its opening
        sat(x_v, k_v u_max). Right after a compiled step with this ``u`` (the same object)
        the kernel's values at the state it reached, the same arithmetic.
        """
        cached = self._flow
        if cached is not None and cached[0] is u and cached[1] is self.state:
            return cached[2]
        p = self.model.params
        if self.model.has_valve:
            x_v = self.spool[0]
            x_max = p.k_v * p.u_max
            return x_v, load_flow(
                clip(x_v, -x_max, x_max), self.state[2], p, self.model.solver.dp_reg
            )
        x_v = valve_opening(u, p)
        return x_v, load_flow(x_v, self.state[2], p, self.model.solver.dp_reg)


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


def rig_plant(seed: int, fraction: float = 0.1) -> PlantModel:
    """The virtual rig's plant: parameters within +-``fraction`` (drawn from ``seed``),
    the rig's friction and disturbances (``RIG_DISTURBANCE``) and its servo valve
    (``RIG_VALVE``). Its sensors are ``RIG_SENSORS`` (the loop's ``sensors``)."""
    return PlantModel(perturb(PlantParams(), fraction, seed), RIG_DISTURBANCE, valve=RIG_VALVE)
