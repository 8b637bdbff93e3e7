"""Reusable pieces of the NDO-ANC design (docs/design.md), each testable alone.

* :class:`ConstraintMap` - the nonlinear mapping x = T(s) that removes a constraint
  -c_a < x < c_b::

      x = c_a c_b (e^s - e^-s) / (c_a e^s + c_b e^-s)      (= c tanh(s) if c_a = c_b = c)
      s = 0.5 ln( c_b (c_a + x) / (c_a (c_b - x)) )
      mu = ds/dx = (c_a + c_b) / (2 (c_a + x)(c_b - x))    (= c / (c^2 - x^2))

* :class:`IdentityMap` - the same interface without a constraint (for ``bc``/``anc``).
* :class:`RBFNetwork` - Gaussian RBFs on a product grid; Phi'Phi factorises over the
  input dimensions, so it costs ``n_centres * dims`` exp() calls.
* :class:`MLPAdaptiveLaw` - minimal-learning-parameter law with sigma-modification,
  theta_hat' = gamma (mu^2 z^2 Phi'Phi / (2 a^2) - sigma theta_hat), discretised exactly
  with its input held over a sample.
* :class:`DisturbanceObserver` - the NDO Dhat = p + kappa x, p' = -kappa (F + Dhat), so
  that Dhat' = kappa (D - Dhat); realised in sampled data with the exact pole
  exp(-kappa h) and the model derivative F averaged over the sample (trapezoid), which
  makes it unbiased for a constant D.
* :class:`SecondOrderFilter` - the second-order integral filter
  q1' = q2, q2' = -2 zeta omega q2 - omega^2 (q1 - x), discretised exactly (matrix
  exponential) with the input held over each sample, so omega may exceed 1/h; q2 is
  divided by its exact steady response to a ramp, so the derivative estimate is unbiased.
* :class:`ValveCompensator` - the servo valve's spool lag moved on the command: a spool
  estimate driven by the command (exact for a known second-order valve under a
  zero-order hold) fed back so that the spool follows a faster lag of the pressure
  step's command (docs/rig.md, "The valve in the design").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..scalar import clip


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a degree-18 Taylor series.

    Only used at set-up (small matrices); avoids a run-time dependency on scipy.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    scaled = a / (2.0**squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 19):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class ConstraintMap:
    """Constraint-removing map between a bounded state x in (-c_a, c_b) and s in R.

    Parameters
    ----------
    c_b : float
        Upper bound (x < c_b), same unit as x.
    c_a : float, optional
        Magnitude of the lower bound (x > -c_a); defaults to ``c_b`` (symmetric).
    margin : float, optional
        States are read no closer to a bound than this fraction of it before they are
        mapped (``to_s``, ``mu``): a sampled loop can overshoot a bound between samples,
        and at the bound itself mu and s are unbounded. ``to_x`` always stays strictly
        inside the true bounds.
    """

    __slots__ = ("_hi", "_lo", "_x_hi", "_x_lo", "c_a", "c_b", "symmetric")

    def __init__(self, c_b: float, c_a: float | None = None, margin: float = 0.0):
        c_a = c_b if c_a is None else c_a
        if not (c_a > 0.0 and c_b > 0.0) or not (math.isfinite(c_a) and math.isfinite(c_b)):
            raise ValueError(f"constraint bounds must be positive and finite, got ({-c_a}, {c_b})")
        self.c_a = float(c_a)
        self.c_b = float(c_b)
        self.symmetric = self.c_a == self.c_b
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"constraint margin = {margin!r} is outside [0, 1)")
        self._x_hi = math.nextafter(self.c_b, 0.0)
        self._x_lo = -math.nextafter(self.c_a, 0.0)
        self._hi = self.c_b * (1.0 - margin) if margin else self._x_hi
        self._lo = -self.c_a * (1.0 - margin) if margin else self._x_lo

    def to_x(self, s: float) -> float:
        """x = T(s), strictly inside the bounds for every finite s."""
        if self.symmetric:
            x = self.c_b * math.tanh(s)
        else:
            ca, cb = self.c_a, self.c_b
            if s >= 0.0:
                e = math.exp(-2.0 * s)
                x = ca * cb * (1.0 - e) / (ca + cb * e)
            else:
                e = math.exp(2.0 * s)
                x = ca * cb * (e - 1.0) / (ca * e + cb)
        # Floating point rounds c tanh(s) onto the bound for |s| > ~19: keep it inside.
        if x >= self._x_hi:
            return self._x_hi
        if x <= self._x_lo:
            return self._x_lo
        return x

    def clip(self, x: float) -> float:
        """``x`` moved inside the bounds less the margin (measurements can overshoot)."""
        if x >= self._hi:
            return self._hi
        if x <= self._lo:
            return self._lo
        return x

    def to_s(self, x: float) -> float:
        """s = T^-1(x); ``x`` is first clipped strictly inside the bounds."""
        x = self.clip(x)
        if self.symmetric:
            return math.atanh(x / self.c_b)
        return 0.5 * math.log(self.c_b * (self.c_a + x) / (self.c_a * (self.c_b - x)))

    def mu(self, x: float) -> float:
        """mu = ds/dx [1/unit of x] at ``x`` (clipped inside the bounds)."""
        x = self.clip(x)
        return (self.c_a + self.c_b) / (2.0 * (self.c_a + x) * (self.c_b - x))

    def dx_ds(self, x: float) -> float:
        """dx/ds = 1/mu at ``x``."""
        x = self.clip(x)
        return 2.0 * (self.c_a + x) * (self.c_b - x) / (self.c_a + self.c_b)

    def divided_difference(self, s: float, z: float) -> float:
        """h = (T(s + z) - T(s)) / z, in (0, max slope]; T'(s) for z -> 0."""
        if abs(z) < 1e-9:
            return self.dx_ds(self.to_x(s))
        return (self.to_x(s + z) - self.to_x(s)) / z

    def saturate(self, alpha: float, lam: float, knee: float = 0.0) -> float:
        """Smooth saturation of a virtual control inside lam times the bounds.

        Identity for alpha within ``knee`` lam c, then a C1 tanh approach to lam c (with
        ``knee = 0`` it is lam c tanh(alpha / (lam c)), the reconstruction's form, which already
        compresses alpha by 17 % at 0.8 lam c; the knee keeps a feasible demand intact).
        """
        limit = lam * (self.c_b if alpha >= 0.0 else self.c_a)
        a0 = knee * limit
        mag = abs(alpha)
        if mag <= a0:
            return alpha
        span = limit - a0
        return math.copysign(a0 + span * math.tanh((mag - a0) / span), alpha)


class IdentityMap:
    """No constraint: s = x, mu = 1, no saturation of virtual controls."""

    __slots__ = ("c_a", "c_b")

    def __init__(self, c_b: float = math.inf):
        self.c_b = c_b
        self.c_a = c_b

    def to_x(self, s: float) -> float:
        """x = s."""
        return s

    def clip(self, x: float) -> float:
        """x unchanged."""
        return x

    def to_s(self, x: float) -> float:
        """s = x."""
        return x

    def mu(self, x: float) -> float:
        """1."""
        return 1.0

    def dx_ds(self, x: float) -> float:
        """1."""
        return 1.0

    def divided_difference(self, s: float, z: float) -> float:
        """1."""
        return 1.0

    def saturate(self, alpha: float, lam: float, knee: float = 0.0) -> float:
        """alpha unchanged."""
        return alpha


class RBFNetwork:
    """Gaussian RBF basis on a product grid of centres over normalised inputs.

    Phi_j(X) = exp(-||X - c_j||^2 / b^2), centres on ``n_centres`` points per dimension
    evenly spaced in [-1, 1]; inputs are the states divided by their bounds.
    """

    __slots__ = ("_k", "centres", "width")

    def __init__(self, n_centres: int, width: float):
        if n_centres < 1:
            raise ValueError(f"rbf_centres = {n_centres!r} must be >= 1")
        if not width > 0.0:
            raise ValueError(f"rbf_width = {width!r} must be > 0")
        if n_centres == 1:
            self.centres = (0.0,)
        else:
            self.centres = tuple(-1.0 + 2.0 * j / (n_centres - 1) for j in range(n_centres))
        self.width = float(width)
        self._k = 2.0 / (self.width * self.width)

    def phi_sq(self, inputs: tuple[float, ...]) -> float:
        """Phi(X)'Phi(X) = prod_d sum_j exp(-2 (X_d - c_j)^2 / b^2)."""
        return self.phi_sq_prefixes(inputs)[-1]

    def phi_sq_prefixes(self, inputs: tuple[float, ...]) -> list[float]:
        """[phi_sq(inputs[:1]), phi_sq(inputs[:2]), ...]: each factor computed once."""
        out = []
        total = 1.0
        k = self._k
        exp = math.exp
        centres = self.centres
        for x in inputs:
            acc = 0.0  # a plain running sum (no list per dimension on the hot path)
            for c in centres:
                acc += exp(-k * (x - c) * (x - c))
            total *= acc
            out.append(total)
        return out

    def basis(self, inputs: tuple[float, ...]) -> np.ndarray:
        """The full basis vector Phi(X) (for tests and inspection; not on the hot path)."""
        grids = np.meshgrid(*[np.array(self.centres)] * len(inputs), indexing="ij")
        d2 = sum((g - x) ** 2 for g, x in zip(grids, inputs, strict=True))
        return np.exp(-d2 / self.width**2).ravel()


class MLPAdaptiveLaw:
    """theta_hat' = gamma (mu^2 z^2 Phi'Phi / (2 a^2) - sigma theta_hat), theta_hat >= 0."""

    __slots__ = ("_decay", "_gain", "a", "gamma", "h", "sigma", "theta")

    def __init__(self, gamma: float, sigma: float, a: float, h: float, theta_0: float = 0.0):
        self.gamma, self.sigma, self.a, self.h = gamma, sigma, a, h
        rate = gamma * sigma
        self._decay = math.exp(-rate * h)
        # Exact response to an input r held over the sample: (1 - e^{-rate h}) / rate * gamma r.
        self._gain = gamma * (-math.expm1(-rate * h) / rate if rate > 0.0 else h)
        self.theta = theta_0

    def term(self, mu: float, z: float, phi_sq: float, gain_cap: float = math.inf) -> float:
        """The NN compensation mu z theta_hat Phi'Phi / (2 a^2) used in a virtual control.

        Its gain on z in the map's coordinates is G = mu^2 theta_hat Phi'Phi / (2 a^2)
        [1/s] (dz/dt gets -G z); ``gain_cap`` [1/s] caps G, keeping the term's direction:
        a sampled loop with G h > 2 is unstable, and near a bound both mu and the
        adaptation input (mu z)^2 grow without limit.
        """
        w = self.theta * phi_sq / (2.0 * self.a * self.a)
        gain = mu * mu * w
        if gain > gain_cap:
            return gain_cap * z / mu
        return mu * z * w

    def update(self, mu: float, z: float, phi_sq: float) -> float:
        """Advance theta_hat over one sample with the current (mu, z, Phi'Phi) held."""
        r = (mu * z) ** 2 * phi_sq / (2.0 * self.a * self.a)
        self.theta = self._decay * self.theta + self._gain * r
        return self.theta


class DisturbanceObserver:
    """Nonlinear disturbance observer for x' = F(x, u) + D (one backstepping step).

    Dhat = p + kappa x with p' = -kappa (F + Dhat). In sampled data, with x_k measured
    and F averaged over [t_{k-1}, t_k]::

        Dhat_k = e^{-kappa h} Dhat_{k-1} + (1 - e^{-kappa h}) ((x_k - x_{k-1}) / h - F_mean)

    Parameters
    ----------
    kappa : float
        Observer gain [1/s]; the estimate error decays as exp(-kappa t).
    h : float
        Sample period [s].
    """

    __slots__ = ("_decay", "estimate", "h", "kappa", "x_prev")

    def __init__(self, kappa: float, h: float):
        self.kappa, self.h = kappa, h
        self._decay = math.exp(-kappa * h)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the previous sample."""
        self.estimate = 0.0
        self.x_prev: float | None = None

    @property
    def p(self) -> float:
        """The observer's internal state p = Dhat - kappa x (paper form)."""
        return self.estimate - self.kappa * (self.x_prev or 0.0)

    def update(self, x: float, F_mean: float) -> float:
        """Take the sample ``x`` and the model's mean derivative over the last sample."""
        if self.x_prev is not None:
            residual = (x - self.x_prev) / self.h - F_mean
            self.estimate = self._decay * self.estimate + (1.0 - self._decay) * residual
        self.x_prev = x
        return self.estimate


class ValveGainEstimator:
    """Least-squares estimate r_hat of the plant's input gain over the nominal model's.

    Per sample, q = (x_k - x_(k-1)) / h - F_mean [m/s3] is what the model leaves to the
    command and the disturbance, and p = G_mean u_app the nominal input term over the
    sample (G_mean = (g_3,prev + g_3) / 2), so q = r p + D. Third differences
    d3 z_k = z_k - 3 z_(k-1) + 3 z_(k-2) - z_(k-3) keep what alternates from sample to
    sample (a gain of 8) and drop a smooth D (by (2 pi f h)^3: 2.5e-4 at 10 Hz, 1 ms)::

        r_hat = (P + sum d3p d3q) / (P + sum d3p^2),  clipped to [0.5, 2]

    P [m2/s6] is the prior's weight (r_hat = 1 until the command moves at the sample
    rate); nothing is forgotten, as r is a constant of the plant. It reads the gain at the
    sample rate: a valve whose spool lags within the sample reads low (docs/constraints.md).
    How far r_hat is trusted, sqrt(W / (W + S)) with S = sum d3p^2, has its own weight W:
    the prior only regularises the mean, and a small P must not make the trust grow as
    fast (docs/constraints.md, "The valve-gain estimate's prior").

    Parameters
    ----------
    prior : float
        P [m2/s6]; 0 switches the estimate off (``ratio`` stays 1).
    spread_weight : float, optional
        W [m2/s6] (default: P, the Bayesian posterior's own ratio).
    """

    __slots__ = ("n", "p", "prior", "q", "spread_weight", "sxx", "sxy")

    #: The range r_hat is clipped to [1].
    RANGE = (0.5, 2.0)

    def __init__(self, prior: float, spread_weight: float | None = None):
        self.prior = prior
        self.spread_weight = prior if spread_weight is None else spread_weight
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.q = [0.0, 0.0, 0.0]  # q_(k-1), q_(k-2), q_(k-3)
        self.p = [0.0, 0.0, 0.0]
        self.n = 0
        self.sxx = 0.0
        self.sxy = 0.0

    @property
    def ratio(self) -> float:
        """r_hat [1] (1 before any sample, and without the estimate)."""
        prior = self.prior
        if prior <= 0.0:
            return 1.0
        return clip((prior + self.sxy) / (prior + self.sxx), *self.RANGE)

    @property
    def spread_factor(self) -> float:
        """sqrt(W / (W + S)) [1], S the information gathered: with W = P the estimate's
        posterior standard deviation over its prior one (1 before any sample; 0 without
        the estimate or with W = 0).
        """
        weight = self.spread_weight
        if self.prior <= 0.0 or weight <= 0.0:
            return 0.0
        return math.sqrt(weight / (weight + self.sxx))

    def update(self, q: float, p: float) -> None:
        """Take one sample's increment ``q`` and input term ``p`` [m/s3]."""
        qs, ps = self.q, self.p
        if self.n >= 3:
            d3q = q - 3.0 * qs[0] + 3.0 * qs[1] - qs[2]
            d3p = p - 3.0 * ps[0] + 3.0 * ps[1] - ps[2]
            self.sxx += d3p * d3p
            self.sxy += d3p * d3q
        else:
            self.n += 1
        qs[2], qs[1], qs[0] = qs[1], qs[0], q
        ps[2], ps[1], ps[0] = ps[1], ps[0], p


class SecondOrderFilter:
    """Second-order integral filter q1 ~ x, q2 ~ dx/dt, exact ZOH discretisation.

    The input is held over each sample and the filter ODE solved exactly (matrix
    exponential), so omega may exceed 1/h. Sampled at the instants, the held input's
    staircase makes q2 read low by a constant factor at low frequency (8 % at
    omega h = 1, 0.9 zeta); q2 is divided by that factor (its exact response to a ramp),
    so the derivative estimate is unbiased without adding lead.

    Parameters
    ----------
    omega : float
        Natural frequency [rad/s].
    zeta : float
        Damping ratio.
    h : float
        Sample period [s].
    """

    __slots__ = ("_gamma", "_phi", "h", "omega", "q1", "r2", "ramp_gain", "started", "zeta")

    def __init__(self, omega: float, zeta: float, h: float):
        if not omega > 0.0 or not zeta > 0.0 or not h > 0.0:
            raise ValueError(
                f"filter needs omega > 0, zeta > 0, h > 0; got omega={omega}, zeta={zeta}, h={h}"
            )
        self.omega, self.zeta, self.h = omega, zeta, h
        aug = np.zeros((3, 3))
        aug[0, 1] = 1.0
        aug[1, 0] = -(omega**2)
        aug[1, 1] = -2.0 * zeta * omega
        aug[1, 2] = omega**2
        e = expm(aug * h)
        phi = e[:2, :2]
        gamma = e[:2, 2]
        self._phi = (float(phi[0, 0]), float(phi[0, 1]), float(phi[1, 0]), float(phi[1, 1]))
        self._gamma = (float(gamma[0]), float(gamma[1]))
        self.ramp_gain = self._ramp_gain()
        self.reset()

    def _ramp_gain(self) -> float:
        """Steady sampled q2 per unit true slope under a ramp input x_k = k h.

        Along the ramp, q1_k = k h + e1 and q2_k = r are constant offsets; the update
        gives (phi - I)(e1, r) = (h, 0) because phi_11 + gamma_1 = 1, phi_21 + gamma_2 = 0.
        """
        p = self._phi
        m = np.array([[p[0] - 1.0, p[1]], [p[2], p[3] - 1.0]])
        _, r = np.linalg.solve(m, np.array([self.h, 0.0]))
        return float(r)

    @property
    def q2(self) -> float:
        """Derivative estimate [unit of x / s], corrected for the staircase bias."""
        return self.r2 / self.ramp_gain

    def reset(self) -> None:
        """Mark the filter as not started (it starts at its first input)."""
        self.q1 = 0.0
        self.r2 = 0.0
        self.started = False

    def start(self, x: float) -> None:
        """Start at rest on the input ``x`` if not started yet."""
        if not self.started:
            self.q1, self.r2, self.started = x, 0.0, True

    def update(self, x: float) -> tuple[float, float]:
        """Advance one sample with the input ``x`` held; returns (q1, q2)."""
        p = self._phi
        g = self._gamma
        q1, r2 = self.q1, self.r2
        self.q1 = p[0] * q1 + p[1] * r2 + g[0] * x
        self.r2 = p[2] * q1 + p[3] * r2 + g[1] * x
        return self.q1, self.r2 / self.ramp_gain


class ValveCompensator:
    """The valve's spool lag moved on the command (docs/rig.md, "The valve in the design").

    The spool, in the command's units (xi = x_v / k_v [V]), is the second-order lag
    xi'' = omega_v^2 (u - xi) - 2 zeta_v omega_v xi' with u held over each sample; sampled
    exactly, X_(k+1) = Phi_v X_k + Gamma_v u_k with X = (xi, xi'). The pressure step's
    command alpha is the spool position the law wants [V]. The command feeds the spool
    estimate back::

        u_k     = sat(k_r alpha_k - K X_k)                 (clipped to the command's range)
        X_(k+1) = Phi_v X_k + Gamma_v u_k                   (the spool estimate, driven by u)

    with K placing the eigenvalues of Phi_v - Gamma_v K at those of the sampled lag
    (omega_f, zeta_f) (Ackermann) and k_r the unit DC gain. For the known valve the
    estimate is the spool's state (exact under the zero-order hold, also when u clips,
    as long as the clip lies inside the valve's own input limit u_max: lam_u c_u does while
    c_u <= u_max / lam_u, as with the defaults 10 V / 10 V; a larger c_u, or a larger c_u_t
    input, lets the estimate drift from the spool whenever u saturates),
    and alpha -> xi is k_r N_v(z) / D_f(z): the valve's own sampling zero kept, its poles
    replaced by the faster lag's. Seen from alpha, u = k_r D_v(z) / D_f(z) alpha, the
    sampled form of the lead (1 + 2 zeta_v s/omega_v + s^2/omega_v^2) / (1 + 2 zeta_f
    s/omega_f + s^2/omega_f^2), whose high-frequency gain (its value at z = -1) is what the
    sensor noise sees. ``mean`` is the estimate's mean over the sample the command acts
    in (exact: the integral of the held response), the opening the command really gives.

    Parameters
    ----------
    omega_v, zeta_v : float
        The valve's spool natural frequency [rad/s] and damping ratio [1].
    omega_f, zeta_f : float
        The lag the compensated spool follows [rad/s], [1].
    h : float
        Sample period [s].
    """

    __slots__ = ("_gamma", "_k", "_mean", "_phi", "k_r", "mean", "rate", "xi")

    #: The fastest spool the compensator models, omega_v h [1]: beyond it the sampled pole
    #: placement is ill-conditioned (K grows by orders of magnitude from omega_v h = 30 on,
    #: singular near 100), while such a spool answers within the sample; a faster one is
    #: taken as this one.
    FASTEST = 20.0

    def __init__(self, omega_v: float, zeta_v: float, omega_f: float, zeta_f: float, h: float):
        omega_v = min(omega_v, self.FASTEST / h)
        valve = SecondOrderFilter(omega_v, zeta_v, h)  # its exact ZOH form is the spool's
        target = SecondOrderFilter(omega_f, zeta_f, h)
        phi = np.array(valve._phi).reshape(2, 2)
        gamma = np.array(valve._gamma)
        phi_f = np.array(target._phi).reshape(2, 2)
        c1, c0 = -np.trace(phi_f), np.linalg.det(phi_f)  # z^2 + c1 z + c0: the lag's poles
        ctrb = np.column_stack([gamma, phi @ gamma])
        k = np.linalg.solve(ctrb, phi @ phi + c1 * phi + c0 * np.eye(2))[1]
        closed = phi - np.outer(gamma, k)
        self.k_r = float(1.0 / np.linalg.solve(np.eye(2) - closed, gamma)[0])
        self._k = (float(k[0]), float(k[1]))
        self._phi = tuple(float(a) for a in phi.ravel())
        self._gamma = (float(gamma[0]), float(gamma[1]))
        # Mean of xi over a sample: the state (xi, xi', u, integral of xi), exponentiated.
        aug = np.zeros((4, 4))
        aug[0, 1] = 1.0
        aug[1, 0] = -(omega_v**2)
        aug[1, 1] = -2.0 * zeta_v * omega_v
        aug[1, 2] = omega_v**2
        aug[3, 0] = 1.0
        e = expm(aug * h)
        self._mean = (float(e[3, 0] / h), float(e[3, 1] / h), float(e[3, 2] / h))
        self.reset()

    def reset(self) -> None:
        """The spool estimate centred and at rest (as the plant's spool starts)."""
        self.xi = self.rate = self.mean = 0.0

    def high_frequency_gain(self) -> float:
        """|u / alpha| at z = -1 (the Nyquist frequency): the lead's noise gain."""
        p = self._phi
        d_v = 1.0 + (p[0] + p[3]) + (p[0] * p[3] - p[1] * p[2])  # D_v(-1)
        k0, k1 = self._k
        g0, g1 = self._gamma
        q = (p[0] - g0 * k0, p[1] - g0 * k1, p[2] - g1 * k0, p[3] - g1 * k1)
        d_f = 1.0 + (q[0] + q[3]) + (q[0] * q[3] - q[1] * q[2])  # D_f(-1)
        return abs(self.k_r * d_v / d_f)

    def command(self, alpha: float, lo: float, hi: float) -> float:
        """The command u [V] in [lo, hi] for the spool position ``alpha`` [V]."""
        xi, rate = self.xi, self.rate
        k0, k1 = self._k
        u = self.k_r * alpha - k0 * xi - k1 * rate
        if u > hi:
            u = hi
        elif u < lo:
            u = lo
        self.follow(u)
        return u

    def follow(self, u: float) -> None:
        """Advance the spool estimate under the held command ``u`` [V]: ``mean`` over the
        sample and the state at its end (:meth:`command`'s, or another model's command for
        a bank's inactive member)."""
        xi, rate = self.xi, self.rate
        m0, m1, m2 = self._mean
        self.mean = m0 * xi + m1 * rate + m2 * u
        p, g = self._phi, self._gamma
        self.xi = p[0] * xi + p[1] * rate + g[0] * u
        self.rate = p[2] * xi + p[3] * rate + g[1] * u


class ValveModelBank:
    """Multiple-model spool estimate: compensators for valves at ``factors`` x the declared
    omega, all driven by the same command; the one whose spool mean best predicts the
    pressure's increments acts (docs/actuator.md, "The valve bank").

    Each sample, model j's one-sample pressure miss is
    ``e_j = (x3_k - x3_k-1)/h - mean(f3) - mean(g3(x3, m_j)) m_j`` with m_j its spool mean
    over the last sample (the command of ``delay`` samples before it); each model keeps its
    own disturbance estimate d_j (a first-order low-pass of e_j at ``kappa`` [rad/s]), and
    its score is the exponentially forgotten sum (time constant ``tau`` [s]) of
    (e_j - d_j)^2. The active model changes to the best one when the best's score is below
    ``1 - hysteresis`` times the active one's, after ``warmup`` [s]. With ``max_step`` > 0
    it moves at most that many models towards the best per switch once it has scored
    ``free_samples`` samples (0: to the best at once; set by the owner). :meth:`cap_lead`
    lowers the models' compensated lag where their lead gain would exceed a cap.

    ``command`` keeps the :class:`ValveCompensator` interface (``mean``, ``k_r``).
    """

    def __init__(
        self, omega_v: float, zeta_v: float, omega_f: float, zeta_f: float, h: float,
        factors: tuple[float, ...], model: Any, delay: int, *, start: float, tau: float,
        kappa: float, hysteresis: float, warmup: float, far: float,
    ):  # fmt: skip
        self.models = [ValveCompensator(f * omega_v, zeta_v, omega_f, zeta_f, h) for f in factors]
        self._design = (omega_v, zeta_v, omega_f, zeta_f, h)
        self._leads = tuple(self.models)  # as designed, before any cap
        self.lead_cap = math.inf
        self.factors = tuple(factors)
        # The model nearest ``start`` (in multiples of omega_v) acts first.
        self.start = min(range(len(factors)), key=lambda j: abs(math.log(factors[j] / start)))
        # The models ``far`` or further off the declared one (valve_misfit's evidence).
        reach = math.log(far) - 1e-9
        self._far = frozenset(j for j, f in enumerate(factors) if abs(math.log(f)) >= reach)
        self._declared = min(range(len(factors)), key=lambda j: abs(math.log(factors[j])))
        self.h, self.model, self.delay = h, model, delay
        self._forget = math.exp(-h / tau)
        self._a = -math.expm1(-kappa * h)
        self._keep = 1.0 - hysteresis
        self._warmup = round(warmup / h)
        self.max_step = 0
        self.free_samples = 0
        self.reset()

    def reset(self) -> None:
        for m in self.models:
            m.reset()
        n = len(self.models)
        self.active = self.start
        self.scores = [0.0] * n
        self._d = [0.0] * n
        self._means = [[0.0] * (self.delay + 1) for _ in range(n)]  # newest first
        self._prev: tuple[float, float] | None = None
        self._samples = 0
        self.switches = 0
        self.edge_samples = 0  # samples the active model has been a far one, evidently

    def follow(self, u: float) -> None:
        """Every model follows the command ``u`` [V] (a bank started during a run replays
        the commands before it)."""
        for m in self.models:
            m.follow(u)
        self._record()

    def _record(self) -> None:
        """Each model's spool mean over the sample just commanded, newest first."""
        for m, hist in zip(self.models, self._means, strict=True):
            hist.pop()
            hist.insert(0, m.mean)

    @property
    def k_r(self) -> float:
        return self.models[self.active].k_r

    @property
    def mean(self) -> float:
        """The acting model's spool mean over the last sample [V]."""
        return self.models[self.active].mean

    def observe(self, x2: float, x3: float) -> bool:
        """Score the models on this sample's measured (x2, x3); True if the active changed."""
        prev = self._prev
        self._prev = (x2, x3)
        if prev is None:
            return False
        model, h = self.model, self.h
        x2p, x3p = prev
        q = (x3 - x3p) / h - 0.5 * (model.f3(x2p, x3p) + model.f3(x2, x3))
        # The input gain depends on the command's sign only: once per sign, not per model.
        g_pos = 0.5 * (model.g3(x3p, 1.0) + model.g3(x3, 1.0))
        g_neg = 0.5 * (model.g3(x3p, -1.0) + model.g3(x3, -1.0))
        lam, a = self._forget, self._a
        for j in range(len(self.models)):
            m = self._means[j][self.delay]
            e = q - (g_pos if m >= 0.0 else g_neg) * m
            r = e - self._d[j]
            self.scores[j] = lam * self.scores[j] + r * r
            self._d[j] += a * r
        self._samples += 1
        if self._samples < self._warmup:
            return False
        best = min(range(len(self.models)), key=self.scores.__getitem__)
        switched = False
        if best != self.active and self.scores[best] < self._keep * self.scores[self.active]:
            step = best - self.active
            if self.max_step and self._samples >= self.free_samples:
                step = max(-self.max_step, min(self.max_step, step))
            self.active += step
            self.switches += 1
            switched = True
        # A far model acting, the best of all and clearly better than the declared one
        # (where the models hardly differ, e.g. a spool much faster than the sample rate,
        # the start model stays on without evidence against the declared one).
        act = self.active
        far = act in self._far
        evident = act == best and self.scores[act] < self._keep * self.scores[self._declared]
        self.edge_samples = self.edge_samples + 1 if far and evident else 0
        return switched

    def cap_lead(self, k_max: float) -> None:
        """Each model's lead gain k_r [1] at most ``k_max`` (inf: every model as designed).

        A model whose designed k_r exceeds it is rebuilt on the compensated lag omega_f in
        [its omega_v, the designed omega_f] that gives k_r = k_max from below (bisection on
        log omega_f, once per call; no run-time scipy), its omega_v where even that exceeds
        it; its spool estimate is kept: the spool's model, its mean and the scores do not
        depend on omega_f.
        """
        if k_max == self.lead_cap:
            return
        self.lead_cap = k_max
        omega_v, zeta_v, omega_f, zeta_f, h = self._design
        for j, (f, lead) in enumerate(zip(self.factors, self._leads, strict=True)):
            model = lead
            if lead.k_r > k_max:
                w_v = min(f * omega_v, ValveCompensator.FASTEST / h)
                lo, hi = math.log(w_v), math.log(omega_f)
                if ValveCompensator(f * omega_v, zeta_v, w_v, zeta_f, h).k_r < k_max:
                    for _ in range(40):
                        mid = 0.5 * (lo + hi)
                        k_r = ValveCompensator(f * omega_v, zeta_v, math.exp(mid), zeta_f, h).k_r
                        lo, hi = (lo, mid) if k_r > k_max else (mid, hi)
                model = ValveCompensator(f * omega_v, zeta_v, math.exp(lo), zeta_f, h)
            old = self.models[j]
            model.xi, model.rate, model.mean = old.xi, old.rate, old.mean
            self.models[j] = model

    @property
    def samples(self) -> int:
        """The samples the bank has scored its models on."""
        return self._samples

    @property
    def factor(self) -> float:
        """The acting model's omega over the declared one [1]."""
        return self.factors[self.active]

    def applied(self, lag: int) -> float:
        """The active model's spool mean ``lag`` commands ago (0: the newest)."""
        return self._means[self.active][lag]

    def command(self, alpha: float, lo: float, hi: float) -> float:
        """The active model's command; every model follows it."""
        act = self.active
        u = self.models[act].command(alpha, lo, hi)
        for j, m in enumerate(self.models):
            if j != act:
                m.follow(u)
        self._record()
        return u
