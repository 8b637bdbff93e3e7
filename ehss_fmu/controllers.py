"""Controllers: NDO-ANC and the paper's four baselines (DESIGN.md section 5).

Controller coordinates: x1 = y, x2 = v, x3 = A p_L / m; nominal model ::

    x1' = x2 + D1,   x2' = x3 + f2 + D2,   x3' = f3 + g3 u + D3
    f2 = -(K x1 + B x2)/m,   f3 = -th1 x2 - th2 x3,
    g3 = b sroot(p_s - p_r - sgn(u) m x3 / A)
    th1 = 4 beta_e A^2/(m V_t),  th2 = 4 beta_e C_t/V_t,  b = 4 beta_e A C_d w k_v/(m V_t sqrt(rho))

Backstepping family (``ndo_anc``, ``anc``, ``bc`` are one law with parts switched on):
with s_i = T_i^-1(x_i), mu_i = ds_i/dx_i, z1 = s1 - s_d, z_{i+1} = s_{i+1} - q1_i
(q1_i, q2_i the second-order filter of beta_i = T_{i+1}^-1(abar_i)) and
h_{i+1} = (T(q1_i + z_{i+1}) - T(q1_i)) / z_{i+1}::

    alpha_i = (1/g_i) [ -f_i - Dhat_i + (q2_{i-1} - k_i z_i)/mu_i
                        - mu_i z_i thhat_i Phi_i'Phi_i/(2 a_i^2)
                        - mu_{i-1} g_{i-1} h_i z_{i-1}/mu_i ]
    abar_i  = lam c_{i+1} tanh(alpha_i / (lam c_{i+1}))        (smooth saturation)

(q2_0 = ds_d/dt, g1 = g2 = 1, f1 = 0). Step 4 is *collapsed*: the augmented state
x4 = u is the saturated virtual control u = abar_3 = lam c_4 tanh(alpha_3/(lam c_4)), so
|u| < c_4 by construction. The literal step 4 (u integrated from v_c) couples z3 and z4
at mu3 g3 c4 ~ 4000 rad/s, beyond what a 1 ms sampled loop can carry (DESIGN.md,
"Discrete time"), so it is not offered. ``bc`` uses identity maps (s = x, mu = h = 1),
no NDO, no NN, and clips u to +-c_u; ``anc`` is ``bc`` plus the NN terms.

``smc``: S = e'' + 2 lam e' + lam^2 e with e = y - y_d and e'' from the model,
u = (y_d''' - f2' - f3 - 2 lam e'' - lam^2 e' - k_s S - eta sat(S/phi)) / g3.

``pid``: u = k_p e + I + D on e = y_d - y, D a first-order filtered derivative, I with
back-calculation anti-windup, u clipped to +-c_u.

Delay compensation (``sample_delay = 1``, the Jacobi master's one-sample delay): the
model-based laws act on the state predicted one sample ahead with the nominal model, the
NDO estimates (``ndo_anc``) and the command already on its way, and on the reference
shifted by its Taylor series. PID has no model and sees the delay as it is.

Every controller has ``reset()`` and ``step(t, measurements, reference) -> u`` with
measurements (y [m], v [m/s], p_L [Pa]) and reference (y_d, dy_d, ddy_d, dddy_d).
"""

from __future__ import annotations

import math
from typing import Any

from .components import (
    ConstraintMap,
    DisturbanceObserver,
    IdentityMap,
    MLPAdaptiveLaw,
    RBFNetwork,
    SecondOrderFilter,
)
from .params import (
    GAINS,
    ANCGains,
    BCGains,
    Bounds,
    ControllerConfig,
    NDOANCGains,
    PIDGains,
    PlantParams,
    SMCGains,
    SolverParams,
)
from .plant import sroot
from .references import shift_jet

Measurements = tuple[float, float, float]
Jet = tuple[float, float, float, float]


class NominalModel:
    """The controller's own copy of the plant in controller coordinates."""

    __slots__ = ("b", "dp_reg", "dp_supply", "p", "p_to_x3", "th1", "th2", "x3_to_p")

    def __init__(self, p: PlantParams, dp_reg: float = SolverParams().dp_reg):
        self.p = p
        self.th1 = 4.0 * p.beta_e * p.A**2 / (p.m * p.V_t)
        self.th2 = 4.0 * p.beta_e * p.C_t / p.V_t
        self.b = 4.0 * p.beta_e * p.A * p.C_d * p.w * p.k_v / (p.m * p.V_t * math.sqrt(p.rho))
        self.dp_reg = dp_reg
        self.p_to_x3 = p.A / p.m
        self.x3_to_p = p.m / p.A
        self.dp_supply = p.p_s - p.p_r

    def f2(self, x1: float, x2: float) -> float:
        """-(K x1 + B x2)/m [m/s2]."""
        return -(self.p.K * x1 + self.p.B * x2) / self.p.m

    def f3(self, x2: float, x3: float) -> float:
        """-th1 x2 - th2 x3 [m/s3]."""
        return -self.th1 * x2 - self.th2 * x3

    def g3(self, x3: float, sign: float) -> float:
        """Input gain b sroot(p_s - p_r - sgn(u) p_L) [m/(s3 V)] for a command of ``sign``."""
        p_L = self.x3_to_p * x3
        return self.b * sroot(self.dp_supply - (p_L if sign >= 0.0 else -p_L), self.dp_reg)

    def derivatives(
        self, x1: float, x2: float, x3: float, u: float, D: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """(x1', x2', x3') of the nominal model plus the disturbance estimates ``D``."""
        return (
            x2 + D[0],
            x3 + self.f2(x1, x2) + D[1],
            self.f3(x2, x3) + self.g3(x3, u) * u + D[2],
        )

    def predict(
        self,
        x: tuple[float, float, float],
        u: float,
        D: tuple[float, float, float],
        h: float,
        substeps: int = 4,
    ) -> tuple[float, float, float]:
        """State after ``h`` [s] with ``u`` [V] held (Heun substeps; compensates the delay)."""
        x1, x2, x3 = x
        dt = h / substeps
        for _ in range(substeps):
            a = self.derivatives(x1, x2, x3, u, D)
            b = self.derivatives(x1 + dt * a[0], x2 + dt * a[1], x3 + dt * a[2], u, D)
            x1 += 0.5 * dt * (a[0] + b[0])
            x2 += 0.5 * dt * (a[1] + b[1])
            x3 += 0.5 * dt * (a[2] + b[2])
        return x1, x2, x3


class Controller:
    """Base class: ``reset()``, ``step(t, measurements, reference) -> u``, ``internals()``."""

    name = "controller"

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

    #: Names returned by :meth:`internals` (fixed per class; FMU outputs use them).
    INTERNALS: tuple[str, ...] = ()


BACKSTEPPING_INTERNALS = (
    "z_1", "z_2", "z_3",
    "alpha_1", "alpha_2", "alpha_3",
    "beta_1", "beta_2",
    "q1_1", "q2_1", "q1_2", "q2_2",
    "Dhat_1", "Dhat_2", "Dhat_3",
    "theta_1", "theta_2", "theta_3",
)  # fmt: skip


class Backstepping(Controller):
    """The backstepping family: ``bc``, ``anc`` and ``ndo_anc`` (see module docstring).

    Parameters
    ----------
    gains : BCGains | ANCGains | NDOANCGains
        Design constants; the class of the gains decides which parts are on.
    nominal : PlantParams
        The controller's nominal plant copy.
    bounds : Bounds
        State and input bounds c_y [m], c_v [m/s], c_p [Pa], c_u [V].
    h : float
        Sample period [s].
    sample_delay : int
        Samples between computing u and its application (1 under a Jacobi master).
    """

    INTERNALS = BACKSTEPPING_INTERNALS

    def __init__(
        self,
        gains: BCGains,
        nominal: PlantParams,
        bounds: Bounds,
        h: float,
        sample_delay: int = 1,
    ):
        self.gains = gains
        self.model = NominalModel(nominal)
        self.bounds = bounds
        self.h = h
        self.sample_delay = sample_delay
        self.constrained = isinstance(gains, NDOANCGains)
        self.use_ndo = isinstance(gains, NDOANCGains)
        self.use_nn = isinstance(gains, ANCGains)
        self.name = "ndo_anc" if self.use_ndo else ("anc" if self.use_nn else "bc")
        c3 = self.model.p_to_x3 * bounds.c_p
        if self.constrained:
            self.maps = tuple(
                ConstraintMap(c, margin=gains.margin)  # type: ignore[attr-defined]
                for c in (bounds.c_y, bounds.c_v, c3, bounds.c_u)
            )
            self.lam = gains.lam  # type: ignore[attr-defined]
            self.knee = gains.knee  # type: ignore[attr-defined]
        else:
            self.maps = tuple(IdentityMap(c) for c in (bounds.c_y, bounds.c_v, c3, bounds.c_u))
            self.lam = 1.0
            self.knee = 1.0
        self.scales = (bounds.c_y, bounds.c_v, c3)
        self.reset()

    def reset(self) -> None:
        """Zero the observers, adaptive parameters and filters."""
        g = self.gains
        h = self.h
        self.filters = (
            SecondOrderFilter(g.omega, g.zeta, h),
            SecondOrderFilter(g.omega, g.zeta, h),
        )
        if self.use_nn:
            assert isinstance(g, ANCGains)
            self.rbf = RBFNetwork(g.rbf_centres, g.rbf_width)
            self.laws = (
                MLPAdaptiveLaw(g.gamma_1, g.sigma_1, g.a_1, h),
                MLPAdaptiveLaw(g.gamma_2, g.sigma_2, g.a_2, h),
                MLPAdaptiveLaw(g.gamma_3, g.sigma_3, g.a_3, h),
            )
        if self.use_ndo:
            assert isinstance(g, NDOANCGains)
            self.ndos = (
                DisturbanceObserver(g.kappa_1, h),
                DisturbanceObserver(g.kappa_2, h),
                DisturbanceObserver(g.kappa_3, h),
            )
        self.u_history = [0.0, 0.0]  # u_{k-1}, u_{k-2}
        self._prev: tuple[float, float, float] | None = None
        self._last: dict[str, float] = dict.fromkeys(self.INTERNALS, 0.0)

    def _observe(
        self, x1: float, x2: float, x3: float, f2: float, f3: float
    ) -> tuple[float, float, float]:
        """Update the three NDOs with this sample; returns (Dhat_1, Dhat_2, Dhat_3)."""
        m = self.model
        prev = self._prev
        if prev is None:
            F1 = F2 = F3 = 0.0
        else:
            u_app = self.u_history[self.sample_delay]
            g_now = m.g3(x3, u_app)
            g_prev = m.g3(prev[2], u_app)
            F1 = 0.5 * (prev[1] + x2)
            F2 = 0.5 * (prev[2] + m.f2(prev[0], prev[1]) + x3 + f2)
            F3 = 0.5 * (m.f3(prev[1], prev[2]) + g_prev * u_app + f3 + g_now * u_app)
        n = self.ndos
        return n[0].update(x1, F1), n[1].update(x2, F2), n[2].update(x3, F3)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the backstepping law; returns u [V]."""
        g = self.gains
        m = self.model
        M1, M2, M3, M4 = self.maps
        y, v, p_L = measurements
        x1, x2, x3 = y, v, m.p_to_x3 * p_L
        f2 = m.f2(x1, x2)
        f3 = m.f3(x2, x3)
        D1, D2, D3 = self._observe(x1, x2, x3, f2, f3) if self.use_ndo else (0.0, 0.0, 0.0)
        self._prev = (x1, x2, x3)
        if self.sample_delay:
            # u reaches the plant one sample late: act on the state and reference at t + h,
            # predicted with the nominal model, the estimates and the u already on its way.
            x1, x2, x3 = m.predict((x1, x2, x3), self.u_history[0], (D1, D2, D3), self.h)
            reference = shift_jet(reference, self.h)
            f2 = m.f2(x1, x2)
            f3 = m.f3(x2, x3)
        lam = self.lam
        knee = self.knee
        F1, F2 = self.filters

        # Step 1: position.
        s1, mu1 = M1.to_s(x1), M1.mu(x1)
        s_d = M1.to_s(reference[0])
        ds_d = M1.mu(reference[0]) * reference[1]
        z1 = s1 - s_d
        h1 = M1.divided_difference(s_d, z1)
        alpha1 = -D1 + ds_d / mu1 - g.k_1 * h1 * z1
        if self.use_nn:
            c_y, c_v, c3 = self.scales
            phi1 = self.rbf.phi_sq((x1 / c_y,))
            alpha1 -= self.laws[0].term(mu1, z1, phi1)
        abar1 = M2.saturate(alpha1, lam, knee)
        beta1 = M2.to_s(abar1)
        F1.start(beta1)
        q1_1, q2_1 = F1.q1, F1.q2

        # Step 2: velocity.
        s2, mu2 = M2.to_s(x2), M2.mu(x2)
        z2 = s2 - beta1
        h2 = M2.divided_difference(beta1, z2)
        alpha2 = -f2 - D2 + q2_1 / mu2 - g.k_2 * h2 * z2 - g.coupling * mu1 * h2 * z1 / mu2
        if self.use_nn:
            phi2 = self.rbf.phi_sq((x1 / c_y, x2 / c_v))
            alpha2 -= self.laws[1].term(mu2, z2, phi2)
        abar2 = M3.saturate(alpha2, lam, knee)
        beta2 = M3.to_s(abar2)
        F2.start(beta2)
        q1_2, q2_2 = F2.q1, F2.q2

        # Step 3: pressure (x3); collapsed step 4 gives u.
        s3, mu3 = M3.to_s(x3), M3.mu(x3)
        z3 = s3 - beta2
        h3 = M3.divided_difference(beta2, z3)
        num = -f3 - D3 + q2_2 / mu3 - g.k_3 * h3 * z3 - g.coupling * mu2 * h3 * z2 / mu3
        if self.use_nn:
            phi3 = self.rbf.phi_sq((x1 / c_y, x2 / c_v, x3 / c3))
            num -= self.laws[2].term(mu3, z3, phi3)
        alpha3 = num / m.g3(x3, num)
        if self.constrained:
            u = M4.saturate(alpha3, lam, knee)
        else:
            c_u = self.bounds.c_u
            u = c_u if alpha3 > c_u else (-c_u if alpha3 < -c_u else alpha3)

        # Advance the dynamic parts to the next sample (inputs held).
        if self.use_nn:
            self.laws[0].update(mu1, z1, phi1)
            self.laws[1].update(mu2, z2, phi2)
            self.laws[2].update(mu3, z3, phi3)
        F1.update(beta1)
        F2.update(beta2)
        self.u_history[1] = self.u_history[0]
        self.u_history[0] = u
        self._last = {
            "z_1": z1, "z_2": z2, "z_3": z3,
            "alpha_1": alpha1, "alpha_2": alpha2, "alpha_3": alpha3,
            "beta_1": beta1, "beta_2": beta2,
            "q1_1": q1_1, "q2_1": q2_1, "q1_2": q1_2, "q2_2": q2_2,
            "Dhat_1": D1, "Dhat_2": D2, "Dhat_3": D3,
            "theta_1": self.laws[0].theta if self.use_nn else 0.0,
            "theta_2": self.laws[1].theta if self.use_nn else 0.0,
            "theta_3": self.laws[2].theta if self.use_nn else 0.0,
        }  # fmt: skip
        return u

    def internals(self) -> dict[str, float]:
        """z_i, alpha_i, filter inputs/outputs, NDO estimates, adaptive parameters."""
        return self._last


class SlidingMode(Controller):
    """Sliding-mode control with model-based equivalent control and a boundary layer."""

    name = "smc"
    INTERNALS = ("S", "e", "de", "dde")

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
        c_u = self.bounds.c_u
        u = c_u if u > c_u else (-c_u if u < -c_u else u)
        self.u_prev = u
        self._last = {"S": S, "e": e, "de": de, "dde": dde}
        return u

    def internals(self) -> dict[str, float]:
        """Sliding variable S and the error derivatives."""
        return self._last


class PID(Controller):
    """PID with a first-order filtered derivative and back-calculation anti-windup."""

    name = "pid"
    INTERNALS = ("e", "integral", "derivative")

    def __init__(self, gains: PIDGains, bounds: Bounds, h: float):
        self.gains, self.bounds, self.h = gains, bounds, h
        self.reset()

    def reset(self) -> None:
        """Zero the integrator and the derivative filter."""
        self.integral = 0.0
        self.derivative = 0.0
        self.e_prev: float | None = None
        self._last = dict.fromkeys(self.INTERNALS, 0.0)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the PID law; returns u [V]."""
        g, h = self.gains, self.h
        e = reference[0] - measurements[0]
        if self.e_prev is not None:
            # Backward-Euler filtered derivative: T_f D' + D = k_d e'.
            self.derivative = (g.T_f * self.derivative + g.k_d * (e - self.e_prev)) / (g.T_f + h)
        self.e_prev = e
        raw = g.k_p * e + self.integral + self.derivative
        c_u = self.bounds.c_u
        u = c_u if raw > c_u else (-c_u if raw < -c_u else raw)
        self.integral += h * (g.k_i * e + g.k_aw * (u - raw))
        self._last = {"e": e, "integral": self.integral, "derivative": self.derivative}
        return u

    def internals(self) -> dict[str, float]:
        """Error, integral state and derivative state."""
        return self._last


def default_gains(algorithm: str) -> Any:
    """The tuned default gains of ``algorithm``."""
    if algorithm not in GAINS:
        raise ValueError(f"algorithm = {algorithm!r} is unknown; allowed: {', '.join(GAINS)}")
    return GAINS[algorithm]()


def make_controller(
    algorithm: str,
    gains: Any = None,
    nominal: PlantParams | None = None,
    bounds: Bounds | None = None,
    h: float = 1e-3,
    sample_delay: int = 1,
) -> Controller:
    """Build a controller by name with validated parameters.

    Parameters
    ----------
    algorithm : str
        One of ``ndo_anc``, ``anc``, ``bc``, ``smc``, ``pid``.
    gains : dataclass, optional
        That algorithm's gains (default: its tuned defaults).
    nominal : PlantParams, optional
        The controller's nominal plant copy (default: the default plant).
    bounds : Bounds, optional
        State/input bounds.
    h : float
        Sample period [s].
    sample_delay : int
        1 for a Jacobi master (u reaches the plant one sample later), 0 for Gauss-Seidel.
    """
    ControllerConfig(algorithm=algorithm, sample_delay=sample_delay).validate()
    gains = default_gains(algorithm) if gains is None else gains
    if type(gains) is not GAINS[algorithm]:
        raise ValueError(
            f"gains for algorithm {algorithm!r} must be {GAINS[algorithm].__name__}, "
            f"got {type(gains).__name__}"
        )
    gains.validate(prefix=algorithm + ".")
    nominal = nominal or PlantParams()
    nominal.validate(prefix="nominal.")
    bounds = bounds or Bounds()
    bounds.validate()
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"sample period h = {h!r} s must be positive and finite")
    if algorithm in ("ndo_anc", "anc", "bc"):
        return Backstepping(gains, nominal, bounds, h, sample_delay)
    if algorithm == "smc":
        return SlidingMode(gains, nominal, bounds, h, sample_delay)
    return PID(gains, bounds, h)
