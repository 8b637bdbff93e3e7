"""The reusable pieces alone: constraint map, RBF network, adaptive law, NDO, filter,
valve-gain estimate, the governor's soft clip."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from ehss_fmu.control.blocks import (
    ConstraintMap,
    DisturbanceObserver,
    MLPAdaptiveLaw,
    RBFNetwork,
    SecondOrderFilter,
    ValveGainEstimator,
    expm,
)
from ehss_fmu.control.governor import ZONE_REACH, soft_clip
from ehss_fmu.control.nominal import input_gain_ratio
from ehss_fmu.model.params import PlantParams
from ehss_fmu.scalar import minmod

MAPS = [ConstraintMap(0.1), ConstraintMap(5.0), ConstraintMap(2.0, c_a=0.5)]


@pytest.mark.parametrize("cmap", MAPS, ids=["sym-0.1", "sym-5", "asym"])
def test_constraint_map_round_trip_and_derivative(cmap: ConstraintMap) -> None:
    xs = np.linspace(-cmap.c_a, cmap.c_b, 2003)[1:-1]
    for x in xs:
        s = cmap.to_s(x)
        assert cmap.to_x(s) == pytest.approx(x, rel=1e-12, abs=1e-12 * cmap.c_b)
        d = 1e-7 * (cmap.c_a + cmap.c_b)
        if -cmap.c_a + 2 * d < x < cmap.c_b - 2 * d:
            fd = (cmap.to_s(x + d) - cmap.to_s(x - d)) / (2 * d)
            assert cmap.mu(x) == pytest.approx(fd, rel=1e-5)
            assert cmap.dx_ds(x) * cmap.mu(x) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("cmap", MAPS, ids=["sym-0.1", "sym-5", "asym"])
def test_constraint_map_is_monotonic_and_strictly_inside(cmap: ConstraintMap) -> None:
    s = np.linspace(-20.0, 20.0, 40001)
    x = np.array([cmap.to_x(v) for v in s])
    assert np.all(np.diff(x) >= 0.0)
    assert np.all(x < cmap.c_b) and np.all(x > -cmap.c_a)
    for v in (-1e6, -40.0, 40.0, 1e6):
        assert -cmap.c_a < cmap.to_x(v) < cmap.c_b


@pytest.mark.parametrize("cmap", MAPS, ids=["sym-0.1", "sym-5", "asym"])
def test_saturation_is_bounded_c1_and_identity_below_knee(cmap: ConstraintMap) -> None:
    lam, knee = 0.95, 0.7
    for alpha in np.linspace(-3 * cmap.c_a, 3 * cmap.c_b, 3001):
        abar = cmap.saturate(alpha, lam, knee)
        assert -lam * cmap.c_a < abar < lam * cmap.c_b or abar == alpha
        if -knee * lam * cmap.c_a <= alpha <= knee * lam * cmap.c_b:
            assert abar == alpha
    for edge in (knee * lam * cmap.c_b, -knee * lam * cmap.c_a):
        d = 1e-7 * cmap.c_b
        slope_in = (cmap.saturate(edge, lam, knee) - cmap.saturate(edge - d, lam, knee)) / d
        slope_out = (cmap.saturate(edge + d, lam, knee) - cmap.saturate(edge, lam, knee)) / d
        assert slope_in == pytest.approx(1.0, abs=1e-5)
        assert slope_out == pytest.approx(1.0, abs=1e-5)
    # knee = 0 is the reconstruction's lam c tanh(alpha / (lam c)).
    sym = MAPS[1]
    assert sym.saturate(3.0, lam, 0.0) == pytest.approx(lam * 5.0 * math.tanh(3.0 / (lam * 5.0)))


def test_divided_difference_reproduces_the_map() -> None:
    cmap = ConstraintMap(5.0)
    for s in (-3.0, -0.2, 0.0, 1.5):
        for z in (-2.0, -1e-12, 0.0, 0.3):
            h = cmap.divided_difference(s, z)
            assert 0.0 < h <= 5.0
            assert cmap.to_x(s) + h * z == pytest.approx(cmap.to_x(s + z), abs=1e-9)


def test_rbf_factorised_phi_sq_equals_full_basis() -> None:
    net = RBFNetwork(5, 0.5)
    rng = np.random.default_rng(3)
    for dims in (1, 2, 3):
        for _ in range(20):
            x = tuple(rng.uniform(-1.2, 1.2, dims))
            phi = net.basis(x)
            assert phi.size == 5**dims
            assert net.phi_sq(x) == pytest.approx(float(phi @ phi), rel=1e-12)


def test_adaptive_law_matches_its_ode_and_stays_bounded() -> None:
    gamma, sigma, a, h = 50.0, 2.0, 0.3, 1e-3
    law = MLPAdaptiveLaw(gamma, sigma, a, h)
    mu, z, phi = 3.0, 0.4, 0.8
    r = (mu * z) ** 2 * phi / (2 * a * a)
    for _ in range(100):
        law.update(mu, z, phi)
    exact = r / sigma * (1.0 - math.exp(-gamma * sigma * 0.1))  # theta(0.1 s), input held
    assert law.theta == pytest.approx(exact, rel=1e-12)
    for _ in range(100000):
        law.update(mu, z, phi)
    assert law.theta <= r / sigma * (1 + 1e-12)


def test_ndo_estimate_converges_within_five_time_constants() -> None:
    """x' = -2 x + u(t) + D(t); the NDO sees samples of x and the model -2 x + u."""
    kappa, h = 400.0, 1e-3

    def u(t: float) -> float:
        return math.sin(3 * t) + 0.5

    def disturbance(t: float) -> float:
        return 0.3 + 0.2 * math.sin(2 * math.pi * 0.5 * t)

    t_end = 0.2
    sol = solve_ivp(
        lambda t, x: [-2 * x[0] + u(t) + disturbance(t)],
        (0, t_end),
        [0.1],
        method="DOP853",
        rtol=1e-12,
        atol=1e-14,
        dense_output=True,
    )
    ndo = DisturbanceObserver(kappa, h)
    x_prev = None
    amplitude = 0.5  # max |D|
    for k in range(round(t_end / h) + 1):
        t = k * h
        x = float(sol.sol(t)[0])
        F_mean = 0.0 if x_prev is None else 0.5 * ((-2 * x_prev + u(t - h)) + (-2 * x + u(t)))
        est = ndo.update(x, F_mean)
        x_prev = x
        if t >= 5.0 / kappa:
            # The estimate is the mean of D over the last sample.
            assert abs(est - disturbance(t - h / 2)) < 0.02 * amplitude, t


def test_ndo_paper_form_state_is_consistent() -> None:
    ndo = DisturbanceObserver(100.0, 1e-3)
    ndo.update(0.2, 0.0)
    ndo.update(0.21, 5.0)
    assert ndo.p + ndo.kappa * ndo.x_prev == pytest.approx(ndo.estimate)


def test_second_order_filter_estimates_derivative() -> None:
    omega, zeta, h = 1000.0, 0.9, 1e-3
    filt = SecondOrderFilter(omega, zeta, h)
    # Phase lag ~ 2 zeta w_in / omega: 3.6 % at omega / 50 (it is 9 % at omega / 20).
    w_in = omega / 50.0
    filt.start(0.0)
    errors = []
    for k in range(2000):
        t = k * h
        _q1, q2 = filt.q1, filt.q2
        if t > 0.05:
            errors.append(abs(q2 - w_in * math.cos(w_in * t)))
        filt.update(math.sin(w_in * t))
    assert max(errors) < 0.05 * w_in


def test_second_order_filter_discretisation_is_exact() -> None:
    """One step equals scipy's tight solution of the filter ODE with the input held."""
    omega, zeta, h = 2000.0, 0.7, 1e-3
    filt = SecondOrderFilter(omega, zeta, h)
    filt.start(0.3)
    filt.update(0.8)  # from rest at 0.3 with 0.8 held
    q_start = (filt.q1, filt.r2)
    filt.update(1.0)

    def ode(t: float, q: np.ndarray) -> list[float]:
        return [q[1], -2 * zeta * omega * q[1] - omega**2 * (q[0] - 1.0)]

    sol = solve_ivp(ode, (0, h), q_start, method="DOP853", rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose([filt.q1, filt.r2], sol.y[:, -1], rtol=1e-8, atol=1e-9)
    a = np.array([[0, 1, 0], [-(omega**2), -2 * zeta * omega, omega**2], [0, 0, 0]]) * h
    np.testing.assert_allclose(expm(a), scipy.linalg.expm(a), rtol=1e-10, atol=1e-12)


def test_second_order_filter_is_unbiased_on_a_ramp() -> None:
    """The staircase correction: along a sampled ramp q2 equals the slope."""
    for omega in (300.0, 1000.0, 2000.0):
        filt = SecondOrderFilter(omega, 0.9, 1e-3)
        filt.start(0.0)
        for k in range(400):
            filt.update(2.5 * k * 1e-3)
        assert filt.q2 == pytest.approx(2.5, rel=1e-9)
        assert filt.ramp_gain < 1.0  # the raw sampled state reads low


def _valve_gain_run(
    r: float,
    alternating: float,
    t_end: float = 0.3,
    prior: float = 0.01,
    spread_weight: float | None = None,
) -> ValveGainEstimator:
    """x' = r G u + D(t) with u held over each 1 ms sample (a 5 Hz sine plus +-alternating
    from sample to sample, random sign flips), integrated by DOP853; the estimate (prior
    and spread weight in samples of a 1 V third difference) sees the samples of x and the
    nominal input term G u."""
    h, G = 1e-3, 2.0e3
    rng = np.random.default_rng(5)
    weight = None if spread_weight is None else spread_weight * G**2
    est = ValveGainEstimator(prior * G**2, weight)
    x = 0.0
    for k in range(round(t_end / h)):
        t = k * h
        u = 0.3 * math.sin(2 * math.pi * 5 * t) + alternating * rng.choice([-1.0, 1.0])
        sol = solve_ivp(
            lambda s, y, u=u: [r * G * u + 40.0 * math.sin(2 * math.pi * 3 * s) + 25.0],
            (t, t + h),
            [x],
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        x_next = float(sol.y[0, -1])
        est.update((x_next - x) / h, G * u)
        x = x_next
    return est


@pytest.mark.parametrize("r", [0.75, 1.3])
def test_valve_gain_estimate_finds_the_gain_from_sample_rate_content(r: float) -> None:
    """A command that moves at the sample rate (+-0.05 V) reveals r to 1e-3 despite a
    smooth disturbance 40x the input term's swing."""
    assert _valve_gain_run(r, 0.05).ratio == pytest.approx(r, rel=1e-3)


def test_valve_gain_estimate_keeps_its_prior_without_sample_rate_content() -> None:
    """A smooth command (5 Hz) leaves r_hat at its prior 1 (to 1 %) on a plant whose gain
    is 1.3x; it is clipped to [0.5, 2]; without a prior it is off (exactly 1)."""
    assert _valve_gain_run(1.3, 0.0).ratio == pytest.approx(1.0, abs=0.01)
    assert _valve_gain_run(3.0, 0.05, t_end=0.05).ratio == ValveGainEstimator.RANGE[1]
    off = ValveGainEstimator(0.0)
    for k in range(10):
        off.update(float(k % 2), 1.0 - k % 2)
    assert off.ratio == 1.0


def test_valve_gain_spread_factor_is_the_posterior_over_the_prior_deviation() -> None:
    """The pressure barrier's gain spread shrinks as sqrt(W / (W + S)), here W = P: 1 before
    any sample and while the command is smooth (S stays near 0), below 0.1 once the command has
    moved at the sample rate (S = sum of (d3 p)^2, which for +-0.05 V steps of G u is
    thousands of P), 0 without the estimate (measured 0.999999 and 0.026)."""
    fresh = ValveGainEstimator(0.01 * 2.0e3**2)
    assert fresh.spread_factor == 1.0
    smooth, moving = _valve_gain_run(1.3, 0.0), _valve_gain_run(1.3, 0.05)
    assert smooth.spread_factor > 0.99
    assert moving.spread_factor == pytest.approx(
        math.sqrt(moving.prior / (moving.prior + moving.sxx)), rel=1e-15
    )
    assert moving.spread_factor < 0.1
    assert ValveGainEstimator(0.0).spread_factor == 0.0


def test_the_spread_weight_sets_the_trust_and_the_prior_only_the_mean() -> None:
    """With little information (an alternation of +-2 mV for 0.3 s: S about 0.024 samples
    of a 1 V third difference, as on plant 40 in docs/constraints.md, "The valve-gain
    estimate's prior") a prior of 0.01
    holds r_hat at 0.858 on a plant of gain 0.8, a prior of 0.001 lets it read 0.808. The
    spread's weight changes the factor, sqrt(W / (W + S)), and nothing of r_hat; W = 0
    switches the spread off (factor 0) and leaves the estimate on."""
    strong = _valve_gain_run(0.8, 2e-3, prior=0.01)
    weak = _valve_gain_run(0.8, 2e-3, prior=0.001, spread_weight=0.02)
    assert abs(weak.ratio - 0.8) < 0.02 < 0.04 < abs(strong.ratio - 0.8)
    same = _valve_gain_run(0.8, 2e-3, prior=0.001)
    assert same.ratio == weak.ratio
    assert weak.spread_factor == pytest.approx(
        math.sqrt(weak.spread_weight / (weak.spread_weight + weak.sxx)), rel=1e-15
    )
    assert same.spread_factor < weak.spread_factor
    assert ValveGainEstimator(0.0, 1.0).spread_factor == 0.0
    no_spread = _valve_gain_run(0.8, 2e-3, prior=0.001, spread_weight=0.0)
    assert no_spread.spread_factor == 0.0
    assert no_spread.ratio == weak.ratio


def test_input_gain_ratio_in_the_controllers_units() -> None:
    """r scales with the valve's k_v and with beta_e / V_t, and not with the mass: x_3 is
    the measured p_L times the nominal A/m, so the plant's 1/m in dx_3/du cancels."""
    nominal = PlantParams()
    assert input_gain_ratio(nominal) == 1.0
    assert input_gain_ratio(nominal.replace(k_v=0.9 * nominal.k_v)) == pytest.approx(0.9)
    assert input_gain_ratio(nominal.replace(beta_e=1.1 * nominal.beta_e)) == pytest.approx(1.1)
    assert input_gain_ratio(nominal.replace(V_t=1.25 * nominal.V_t)) == pytest.approx(0.8)
    assert input_gain_ratio(nominal.replace(m=1.3 * nominal.m)) == pytest.approx(1.0)


def test_minmod_keeps_the_smaller_change_of_one_sign() -> None:
    """The NDO-lag term's slope limiter: the smaller magnitude of two same-signed changes,
    0 when they alternate or one is 0."""
    assert minmod(3.0, 2.0) == minmod(2.0, 3.0) == 2.0
    assert minmod(-3.0, -2.0) == minmod(-2.0, -3.0) == -2.0
    assert minmod(3.0, -2.0) == minmod(-3.0, 2.0) == minmod(0.0, 5.0) == 0.0


@given(
    lo=st.floats(-0.2, -1e-3),
    hi=st.floats(1e-3, 0.2),
    zone=st.floats(1e-3, 0.5),
    x=st.floats(-3.0, 3.0),
    x2=st.floats(-3.0, 3.0),
)
def test_soft_clip_is_the_identity_short_of_its_zone_and_stays_inside(lo, hi, zone, x, x2) -> None:
    """sigma is the identity (bit for bit, the feed-forward too) short of the zones,
    monotone, and short of each edge e by (1 - ZONE_REACH) zone |e| everywhere."""
    ref = (x, 0.3, -2.0, 40.0)
    y, v, a, j, identity = soft_clip(ref, lo, hi, zone)
    if lo - zone * lo <= x <= hi - zone * hi:
        assert identity and (y, v, a, j) == ref
    else:
        assert not identity
    reach = 1.0 - (1.0 - ZONE_REACH) * zone
    assert reach * lo * (1 + 1e-12) <= y <= reach * hi * (1 + 1e-12)
    y2 = soft_clip((x2, 0.0, 0.0, 0.0), lo, hi, zone)[0]
    assert (y2 - y) * (x2 - x) >= 0.0


def test_soft_clip_feed_forward_is_the_derivative_of_the_clipped_reference() -> None:
    """Along y_d(t) = A sin(w t), 1.4x the band: the returned first, second and third
    derivatives equal the finite differences of y*(t) = sigma(y_d(t)) (an independent
    differentiation), and the first is continuous where y_d enters and leaves the zones;
    the hard clip's (zone 0) jumps by y_d' at the band's edge."""
    lo, hi, zone, amp, w = -0.04, 0.05, 0.05, 0.07, 2 * math.pi
    dt = 1e-5
    t = np.arange(0.0, 1.0, dt)

    def jet(tk):
        s, c = math.sin(w * tk), math.cos(w * tk)
        return (amp * s, amp * w * c, -amp * w**2 * s, -amp * w**3 * c)

    runs = [soft_clip(jet(tk), lo, hi, zone) for tk in t]
    out = np.array([r[:4] for r in runs])
    identity = np.array([r[4] for r in runs])
    y = out[:, 0]
    # The n-th difference of y, at the middle of its n + 1 samples; the third derivative
    # jumps where the zone starts (sigma is C2 there), so windows across it are left out.
    for n in (1, 2, 3):
        fd = np.diff(y, n=n) / dt**n
        at = out[:, n]
        lo_i, hi_i = n // 2, (n + 1) // 2
        mid = 0.5 * (at[lo_i : len(at) - n + lo_i] + at[hi_i : len(at) - n + hi_i])
        same = np.array([identity[i : i + n + 1].all() or not identity[i : i + n + 1].any()
                         for i in range(len(fd))])  # fmt: skip
        scale = np.max(np.abs(at))
        assert np.max(np.abs(fd - mid)[same]) < 2e-3 * scale, n
    # No jump: y*' moves per step by no more than its derivative allows.
    assert np.max(np.abs(np.diff(out[:, 1]))) <= 1.01 * dt * np.max(np.abs(out[:, 2]))
    hard = np.array([soft_clip(jet(tk), lo, hi, 0.0)[1] for tk in t])
    assert np.max(np.abs(np.diff(hard))) > 0.5 * amp * w * math.sqrt(1 - (hi / amp) ** 2)


def test_component_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="omega"):
        SecondOrderFilter(-1.0, 0.9, 1e-3)
    with pytest.raises(ValueError, match="rbf_width"):
        RBFNetwork(5, 0.0)
    with pytest.raises(ValueError, match="bounds"):
        ConstraintMap(-1.0)
