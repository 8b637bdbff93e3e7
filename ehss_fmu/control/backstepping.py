"""The backstepping family: NDO-ANC (the paper's controller) and its BC/ANC baselines.

Controller coordinates and nominal model: :mod:`ehss_fmu.control.nominal`. With
s_i = T_i^-1(x_i) (the constraint-removing map), mu_i = ds_i/dx_i, z1 = s1 - s_d,
z_{i+1} = s_{i+1} - beta_i (q1_i, q2_i the second-order filter of
beta_i = T_{i+1}^-1(abar_i)) and h_{i+1} = (T(beta_i + z_{i+1}) - T(beta_i)) / z_{i+1},
step i = 1..3 of the recursion is::

    alpha_i = (1/g_i) [ -f_i - Dhat_i + (q2_{i-1} - k_i h_i z_i)/mu_i ... ]
            = (1/g_i) [ -f_i - Dhat_i + q2_{i-1}/mu_i - k_i h_i z_i
                        - mu_i z_i thhat_i Phi_i'Phi_i/(2 a_i^2)
                        - c mu_{i-1} h_i z_{i-1}/mu_i ]
    abar_i  = smooth saturation of alpha_i inside lam c_{i+1}

(q2_0 = ds_d/dt, g1 = g2 = 1, f1 = 0, g3 the valve gain, c the ``coupling`` weight).
The feedback is the secant form k_i h_i z_i (k_i z_i / mu_i in continuous time; the
secant keeps the sampled loop's gain bounded where the map is steep). Step 4 is
*collapsed*: u = abar_3 inside lam c_4, so |u| < c_4 by construction; the literal step 4
(u integrated from v_c) couples z3 and z4 at mu3 g3 c4 ~ 4000 rad/s, beyond what a 1 ms
sampled loop carries, so it is not offered (docs/design.md). ``bc`` uses identity maps
(s = x, mu = h = 1), no NDO, no NN, and clips u to +-c_u; ``anc`` is ``bc`` plus the NN
terms; ``ndo_anc`` has everything.

Delay compensation (``sample_delay = 1``, the Jacobi master's one-sample delay): the law
acts on the state predicted one sample ahead with the nominal model, the NDO estimates
and the command already on its way, and on the reference shifted by its Taylor series.
"""

from __future__ import annotations

from ..model.params import PlantParams
from ..scalar import clip
from ..signals import shift_jet
from .base import Controller, Jet, Measurements
from .blocks import (
    ConstraintMap,
    DisturbanceObserver,
    IdentityMap,
    MLPAdaptiveLaw,
    RBFNetwork,
    SecondOrderFilter,
)
from .gains import ANCGains, BCGains, Bounds, NDOANCGains
from .nominal import NominalModel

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
        Design constants (ANCGains or a subclass when ``nn``; NDOANCGains when ``ndo``
        or ``constrained``).
    nominal : PlantParams
        The controller's nominal plant copy.
    bounds : Bounds
        State and input bounds c_y [m], c_v [m/s], c_p [Pa], c_u [V].
    h : float
        Sample period [s].
    sample_delay : int
        Samples between computing u and its application (1 under a Jacobi master).
    nn, ndo, constrained : bool
        The parts that are on: RBF networks with adaptive laws, the disturbance
        observers, the constraint-removing maps with saturated virtual controls.
    name : str
        The algorithm's name.
    """

    INTERNALS = BACKSTEPPING_INTERNALS

    def __init__(
        self,
        gains: BCGains,
        nominal: PlantParams,
        bounds: Bounds,
        h: float,
        sample_delay: int = 1,
        *,
        nn: bool = False,
        ndo: bool = False,
        constrained: bool = False,
        name: str = "bc",
    ):
        self.gains = gains
        self.model = NominalModel(nominal)
        self.bounds = bounds
        self.h = h
        self.sample_delay = sample_delay
        self.use_nn, self.use_ndo, self.constrained = nn, ndo, constrained
        self.name = name
        c3 = self.model.p_to_x3 * bounds.c_p
        if constrained:
            assert isinstance(gains, NDOANCGains)
            self.maps = tuple(
                ConstraintMap(c, margin=gains.margin)
                for c in (bounds.c_y, bounds.c_v, c3, bounds.c_u)
            )
            self.lam, self.knee = gains.lam, gains.knee
        else:
            self.maps = tuple(IdentityMap(c) for c in (bounds.c_y, bounds.c_v, c3, bounds.c_u))
            self.lam = self.knee = 1.0
        self.scales = (bounds.c_y, bounds.c_v, c3)
        # Published z_i, beta_i, q1_i, q2_i are dimensionless for every member: the map's
        # coordinates s for ndo_anc, x / c (the state over its bound) for bc and anc.
        self._publish_scale = (
            (1.0, 1.0, 1.0) if constrained else tuple(1.0 / c for c in self.scales)
        )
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
        """Update the three NDOs with this sample; returns (Dhat_1, Dhat_2, Dhat_3).

        Each NDO is driven by the nominal model's derivative averaged over the last
        sample (trapezoid), with the command that was applied during it.
        """
        model = self.model
        prev = self._prev
        if prev is None:
            mean_1 = mean_2 = mean_3 = 0.0
        else:
            u_app = self.u_history[self.sample_delay]
            g_now = model.g3(x3, u_app)
            g_prev = model.g3(prev[2], u_app)
            mean_1 = 0.5 * (prev[1] + x2)
            mean_2 = 0.5 * (prev[2] + model.f2(prev[0], prev[1]) + x3 + f2)
            mean_3 = 0.5 * (model.f3(prev[1], prev[2]) + g_prev * u_app + f3 + g_now * u_app)
        n = self.ndos
        return n[0].update(x1, mean_1), n[1].update(x2, mean_2), n[2].update(x3, mean_3)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the backstepping law; returns u [V]."""
        g = self.gains
        model = self.model
        y, vel, p_L = measurements
        x1, x2, x3 = y, vel, model.p_to_x3 * p_L
        f2 = model.f2(x1, x2)
        f3 = model.f3(x2, x3)
        D = self._observe(x1, x2, x3, f2, f3) if self.use_ndo else (0.0, 0.0, 0.0)
        self._prev = (x1, x2, x3)
        if self.sample_delay:
            # u reaches the plant one sample late: act on the state and reference at t + h,
            # predicted with the nominal model, the estimates and the u already on its way.
            x1, x2, x3 = model.predict((x1, x2, x3), self.u_history[0], D, self.h)
            reference = shift_jet(reference, self.h)
            f2 = model.f2(x1, x2)
            f3 = model.f3(x2, x3)
        x = (x1, x2, x3)
        f = (0.0, f2, f3)
        k = (g.k_1, g.k_2, g.k_3)
        maps, filters, lam, knee = self.maps, self.filters, self.lam, self.knee
        use_nn = self.use_nn
        laws = self.laws if use_nn else ()
        if use_nn:
            c_y, c_v, c3 = self.scales
            # Phi'Phi of the inputs (x1), (x1, x2), (x1, x2, x3): prefixes of one product.
            phis = self.rbf.phi_sq_prefixes((x1 / c_y, x2 / c_v, x3 / c3))
        else:
            phis = [0.0, 0.0, 0.0]
        M1 = maps[0]
        target = M1.to_s(reference[0])  # s_d, then beta_1, beta_2
        d_target = M1.mu(reference[0]) * reference[1]  # ds_d/dt, then q2_1, q2_2
        z = [0.0, 0.0, 0.0]
        alpha = [0.0, 0.0, 0.0]
        mus = [0.0, 0.0, 0.0]
        betas, q1s, q2s = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        coupling = g.coupling
        for i in range(3):
            M = maps[i]
            mu = M.mu(x[i])
            z_i = M.to_s(x[i]) - target
            h_i = M.divided_difference(target, z_i)
            a = -f[i] - D[i] + d_target / mu - k[i] * h_i * z_i
            if i:  # cancel the coupling from step i - 1
                a -= coupling * mus[i - 1] * h_i * z[i - 1] / mu
            if use_nn:
                a -= laws[i].term(mu, z_i, phis[i])
            z[i], mus[i] = z_i, mu
            if i < 2:
                alpha[i] = a
                nxt = maps[i + 1]
                beta = nxt.to_s(nxt.saturate(a, lam, knee))
                filt = filters[i]
                filt.start(beta)
                q2 = filt.q2
                betas[i], q1s[i], q2s[i] = beta, filt.q1, q2
                target, d_target = beta, q2
            else:
                alpha[i] = a / model.g3(x3, a)
        if self.constrained:
            u = maps[3].saturate(alpha[2], lam, knee)
        else:
            u = clip(alpha[2], -self.bounds.c_u, self.bounds.c_u)

        # Advance the dynamic parts to the next sample (inputs held).
        if use_nn:
            for i in range(3):
                laws[i].update(mus[i], z[i], phis[i])
        filters[0].update(betas[0])
        filters[1].update(betas[1])
        history = self.u_history
        history[1] = history[0]
        history[0] = u
        # In place: no dict per step (callers copy the values they keep). z, beta, q are
        # published dimensionless (w = 1 for the maps' coordinates, 1/c for bc and anc).
        w1, w2, w3 = self._publish_scale
        last = self._last
        last["z_1"], last["z_2"], last["z_3"] = w1 * z[0], w2 * z[1], w3 * z[2]
        last["alpha_1"], last["alpha_2"], last["alpha_3"] = alpha
        last["beta_1"], last["beta_2"] = w2 * betas[0], w3 * betas[1]
        last["q1_1"], last["q2_1"] = w2 * q1s[0], w2 * q2s[0]
        last["q1_2"], last["q2_2"] = w3 * q1s[1], w3 * q2s[1]
        last["Dhat_1"], last["Dhat_2"], last["Dhat_3"] = D
        if use_nn:
            last["theta_1"], last["theta_2"], last["theta_3"] = (
                laws[0].theta,
                laws[1].theta,
                laws[2].theta,
            )
        return u

    def internals(self) -> dict[str, float]:
        """z_i, alpha_i, filter inputs/outputs, NDO estimates, adaptive parameters.

        z_i, beta_i, q1_i [1] and q2_i [1/s] in the map's coordinates (``ndo_anc``) or as
        the state over its bound (``bc``, ``anc``); alpha_i in the units of x_{i+1}
        (m/s, m/s2) and V; Dhat_i in those of dx_i/dt; theta_i in m2/s3, m2/s5, m2/s7.
        The same dict, updated by every step: copy what you keep.
        """
        return self._last
