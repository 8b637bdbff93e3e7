"""Constraints that hold when they bind (docs/constraints.md): tight, infeasible,
asymmetric and time-varying bounds under NDO-ANC, in-process."""

from __future__ import annotations

import csv
import functools

import numpy as np
import pytest
from conftest import uncertain_plant
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehss_fmu.cli import main
from ehss_fmu.control import backstepping, make_controller
from ehss_fmu.control.backstepping import ndo_lag_gain
from ehss_fmu.control.blocks import DisturbanceObserver
from ehss_fmu.control.gains import BOUND_NAMES, Bounds, NDOANCGains, bound_margins
from ehss_fmu.control.nominal import input_gain_ratio
from ehss_fmu.experiment import sample_delay
from ehss_fmu.loop import constraint_draws, reference_needs, simulate, tightened
from ehss_fmu.metrics import limit_cycle_index
from ehss_fmu.signals import SIGNALS
from ehss_fmu.study.constraints import draws_table

T_END = 1.0
STEADY = 0.5
ORDERS = ("jacobi", "gauss_seidel")


@functools.cache
def slack(reference: str, seed: int, order: str, t_end: float = T_END, gains=None):
    """(needs, steady mean error [m]) of the slack-bound run on plant ``seed``: the needs
    from NDO-ANC's default run, the error from the run with ``gains`` (default NDO-ANC's)."""
    needs = reference_needs(reference, uncertain_plant(seed), order, t_end)
    controller = make_controller("ndo_anc", gains=gains, sample_delay=sample_delay(order))
    r = simulate(controller, reference, t_end, plant=uncertain_plant(seed), order=order)
    return needs, r.indices(min(STEADY, t_end / 2)).mu_e


def tight_run(
    reference: str,
    bound: str,
    factor: float,
    seed: int,
    order: str,
    t_end=T_END,
    gains=None,
    slack_gains=None,
):
    """A run with ``bound`` at ``factor`` x the reference's needs: (run, bounds, slack-bound
    mean error [m] with ``slack_gains``, default NDO-ANC's)."""
    needs, mu_slack = slack(reference, seed, order, t_end, slack_gains)
    bounds = tightened(needs, bound, factor)
    controller = make_controller(
        "ndo_anc", gains=gains, bounds=bounds, sample_delay=sample_delay(order)
    )
    r = simulate(controller, reference, t_end, plant=uncertain_plant(seed), order=order)
    return r, bounds, mu_slack


#: NDO-ANC without the input gain's spread (docs/constraints.md, "The input gain's
#: spread") and without the miss margin ("The miss margin"): both also cover the cases of
#: the pressure barrier's other terms (the lead, the NDO-lag term, the soft clip), so each of
#: those terms is checked on this design, where it is still needed.
WITHOUT_SPREAD = NDOANCGains(valve_gain_spread=0.0, miss_margin=0.0)
#: The same with the valve-gain estimate's prior at 0.01 instead of 0.001: with the smaller
#: prior r_hat leaves 1 soon enough that the lead's braking swing holds without the lead, so
#: the lead is checked on this prior (docs/constraints.md, "The valve-gain estimate's prior").
WITHOUT_SPREAD_FIRST_PRIOR = WITHOUT_SPREAD.replace(valve_gain_prior=0.01)


def with_and_without(
    field: str, without: float, reference, bound, factor, seed, order, t_end=T_END, base=None
):
    """A design term on and off: ``{value: (mean error / slack, x / bound per state)}`` for
    ``field`` as the gains ``base`` have it (default NDO-ANC's) and for ``without``; the
    slack-bound run that the error is divided by uses ``base`` too. Every run ends without
    error."""
    gains_on = base or NDOANCGains()
    out = {}
    for value in (getattr(gains_on, field), without):
        gains = gains_on.replace(**{field: value})
        r, bounds, mu_slack = tight_run(reference, bound, factor, seed, order, t_end, gains, base)
        assert r.error is None
        out[value] = (
            r.indices(STEADY).mu_e / mu_slack,
            bound_margins(r.y, r.v, r.p_L, r.u, bounds),
        )
    return out


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("bound", BOUND_NAMES)
@pytest.mark.parametrize("reference", list(SIGNALS))
def test_a_tight_bound_holds_and_tracking_survives(reference, bound, order) -> None:
    """Each bound at 1.05x and 1.01x what the reference needs, two +-10 % plants with
    disturbances: no sample of y, v, p_L, u reaches its bound; at 1.05x the mean error
    is at most twice the slack-bound error; at 1.01x the loop stays bounded."""
    for seed in (0, 1):
        for factor in (1.05, 1.01):
            _assert_the_bars(*tight_run(reference, bound, factor, seed, order), factor)


def _assert_the_bars(r, bounds, mu_slack, factor) -> None:
    """Issue 9's bars on one tight run: no sample of y, v, p_L, u reaches its bound; at
    >= 1.05x the mean error at most twice the slack-bound one, below it bounded."""
    assert r.error is None
    margins = bound_margins(r.y, r.v, r.p_L, r.u, bounds)
    assert max(margins.values()) < 1.0, (factor, margins)
    mu = r.indices(STEADY).mu_e
    if factor >= 1.05:
        assert mu <= 2.0 * mu_slack, (factor, mu, mu_slack)
    else:
        assert mu < 0.1 * np.max(np.abs(r.y_d)), (factor, mu)


PROPERTY = settings(
    max_examples=500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
CASES = {
    "reference": st.sampled_from(sorted(SIGNALS)),
    "factor": st.floats(1.01, 3.0),
    "seed": st.integers(0, 999),
    "order": st.sampled_from(ORDERS),
}


def _inside(reference, bound, factor, seed, order) -> None:
    r, bounds, _ = tight_run(reference, bound, factor, seed, order, t_end=0.6)
    assert r.error is None
    margins = bound_margins(r.y, r.v, r.p_L, r.u, bounds)
    assert max(margins.values()) < 1.0, margins


@PROPERTY
@given(bound=st.sampled_from((*BOUND_NAMES, "all")), **CASES)
def test_property_no_sample_reaches_a_tight_bound(reference, bound, factor, seed, order):
    """Random reference, bound (each alone or all four), factor in [1.01, 3], plant and
    order, 1 s: every sample of y, v, p_L, u inside; at >= 1.05x the mean error within 2x
    of the slack-bound one, below it bounded: the two bars of docs/constraints.md, "The
    guarantee". The grid behind it (each bound alone and all four at seven factors on plants
    0-1299, 364 000 runs) has no run that breaks either (docs/constraints.md, "The grid on
    random plants")."""
    _assert_the_bars(*tight_run(reference, bound, factor, seed, order), factor)


@pytest.mark.parametrize("rng_seed", [7, 8])
def test_pressure_bound_holds_on_random_draws(rng_seed) -> None:
    """200 c_p draws as the property tests draw them (``loop.constraint_draws``): none
    reaches c_p. Seed 7's draws are those the pressure barrier's lead and the NDO-lag term
    were designed on, seed 8's played no part in them. Measured: largest 0.9782 and
    0.9789 c_p; of 1000 draws of each of seeds 7-10 none reaches c_p (largest 0.9789;
    docs/constraints.md, "Random draws"). The guarantee is measured, not proven
    ("Where the guarantee ends"): without the valve-gain estimate, the input gain's spread,
    the lead or the one-sided correction such draws do reach c_p (docs/constraints.md, "The
    design of the constraint layer")."""
    rows = constraint_draws("c_p", draws=200, rng_seed=rng_seed)
    assert all(r["error"] is None for r in rows)
    assert max(r["m_p_L"] for r in rows) < 1.0, max(rows, key=lambda r: r["m_p_L"])


def test_the_pressure_barrier_lead_holds_the_braking_swing() -> None:
    """The lead's braking swing (sine, c_p 2.14x, plant 40, Jacobi; docs/constraints.md,
    "The pressure barrier's lead"): the catch-up after the start from rest brakes, p_L
    swings from 0.97 to 0.13 c_p and back within 6 ms, and the Euler prediction
    under-predicts the rise while v falls. With the one-sided second-order term p_L stays
    inside (0.972 c_p), without it (curvature = 0) it does not (1.017 c_p). Checked on
    ``WITHOUT_SPREAD_FIRST_PRIOR``: the spread, the miss margin and the smaller prior each
    cover this swing too (on the default gains 0.960 c_p with the term, 0.969 without)."""
    runs = with_and_without(
        "curvature",
        0.0,
        "sine",
        "c_p",
        2.1393,
        40,
        "jacobi",
        t_end=0.6,
        base=WITHOUT_SPREAD_FIRST_PRIOR,
    )
    worst = {value: m["p_L"] for value, (_, m) in runs.items()}
    assert worst[NDOANCGains().curvature] < 1.0 < worst[0.0], worst


def test_the_pressure_barrier_lead_holds_on_the_design_as_shipped() -> None:
    """The lead on NDO-ANC's default gains: without it (curvature = 0) 15 of the 1000 c_p
    draws of seed 7 reach c_p (up to 1.019, all Jacobi, in the start at t = 0.07-0.12 s),
    with it none. One of them: `multisine`, c_p 1.49x, plant 58, Jacobi, 0.975 c_p with the
    lead and 1.012 without (docs/constraints.md, "The pressure barrier's lead")."""
    runs = with_and_without("curvature", 0.0, "multisine", "c_p", 1.491, 58, "jacobi", 0.6)
    worst = {value: m["p_L"] for value, (_, m) in runs.items()}
    assert worst[NDOANCGains().curvature] < 1.0 < worst[0.0], worst


def test_the_leads_delay_share_follows_the_pressures_move() -> None:
    """`multisine`, c_p 1.05x, plant 42, Jacobi: a quasi-static hold, where the slack-bound
    run keeps p_L at its need (0.952 c_p) for about 40 ms. With the lead's delay share in
    full (``lead_move`` = 0) the barrier holds p_L lower and the error is 17.3x the
    slack-bound one; weighted by x3's move over the last sample (docs/constraints.md, "The
    lead's delay share") the hold keeps its band (1.23x)."""
    runs = with_and_without("lead_move", 0.0, "multisine", "c_p", 1.05, 42, "jacobi")
    assert all(max(m.values()) < 1.0 for _, m in runs.values()), runs
    ratio = {value: rm[0] for value, rm in runs.items()}
    assert ratio[NDOANCGains().lead_move] <= 1.5, ratio
    assert ratio[0.0] > 2.0, ratio


@pytest.mark.parametrize(("reference", "seed"), [("sine", 246), ("multisine", 244)])
def test_the_governors_soft_clip_keeps_the_pressure_inside_at_the_re_entry(reference, seed) -> None:
    """All four bounds at exactly 1.01x, Jacobi: runs of plants 0-299 on `sine` and
    `multisine` that a hard clip lets past c_p (docs/constraints.md, "The governor's soft
    clip"). The reference leaves the position band at its turn and re-enters it moving; a
    hard clip switches the governor's velocity feed-forward back on in one sample, and the
    pressure pulse that follows comes back past a tight c_p. Clipped smoothly, p_L stays
    inside. Checked on ``WITHOUT_SPREAD`` (hard clip 1.0003 and 1.0155 c_p, soft 0.977 and
    0.979): the spread and the miss margin cover these runs too (hard clip on the default
    gains: 0.978 and 0.974 c_p)."""
    runs = with_and_without(
        "clip_zone", 0.0, reference, "all", 1.01, seed, "jacobi", base=WITHOUT_SPREAD
    )
    worst = {value: m["p_L"] for value, (_, m) in runs.items()}
    assert worst[NDOANCGains().clip_zone] < 1.0 < worst[0.0], worst


def test_the_delay_predictor_damps_the_start_on_a_soft_plant() -> None:
    """`sine` with slack bounds, Jacobi, plant 255: 4 beta_e / V_t is 0.83 of the model's
    and r_hat reads 0.78, below the valve-gain band, so the law divides by r g_3 with
    r = 0.86 while Dhat_3 holds the rest of the gain's error at the last command. The
    start rings at the sample rate (docs/constraints.md, "The delay predictor's gain on the
    command's change"). With the command's change predicted at r_hat g_3 the ring decays
    several times faster: RMS change of p_L per sample over 0.1-0.15 s 0.06 MPa, against
    0.32 MPa without."""
    rms = {}
    for value in (1, 0):
        c = make_controller(
            "ndo_anc", gains=NDOANCGains(predict_change=value), sample_delay=sample_delay("jacobi")
        )
        r = simulate(c, "sine", T_END, plant=uncertain_plant(255), order="jacobi")
        assert r.error is None
        window = (r.t >= 0.1) & (r.t < 0.15)
        rms[value] = float(np.sqrt(np.mean(np.diff(r.p_L[window]) ** 2)))
    assert rms[1] < 0.15e6 < 0.25e6 < rms[0], rms


@pytest.mark.parametrize(("reference", "seed"), [("multisine", 123), ("sine", 255)])
def test_the_delay_predictors_gain_keeps_a_tight_c_y_within_2x(reference, seed) -> None:
    """c_y alone at 1.05x, Jacobi, on two plants of that corner of the family: without
    the command's change at r_hat g_3 the mean error is 49x and 21x the slack-bound one
    (the map's slope near c_y raises the loop gain on a loop with little margin left);
    with it, 0.98x and 0.94x. Inside every bound either way. Step 1's feed-forward of r'
    (``ff_reference``) removes most of that gain by itself, and without step 1's NN neither
    run is above 2x without the change (1.12x, 0.95x), so the change is checked on the
    design it was chosen on: ``ff_reference`` = 0 and step 1's NN on (``gamma_1`` = 1), for
    the tight and the slack-bound runs alike (docs/constraints.md, "The delay predictor's
    gain on the command's change")."""
    base = NDOANCGains(ff_reference=0, gamma_1=1.0)
    runs = with_and_without("predict_change", 0, reference, "c_y", 1.05, seed, "jacobi", base=base)
    assert all(max(m.values()) < 1.0 for _, m in runs.values()), runs
    ratio = {value: rm[0] for value, rm in runs.items()}
    assert ratio[1] <= 2.0 < ratio[0], ratio


@pytest.mark.parametrize("seed", [7, 254])
def test_step_1s_feed_forward_keeps_all_four_tight_bounds_within_2x(seed) -> None:
    """`arctan_sine`, all four bounds at 1.05x, Jacobi, plants 7 and 254. Over the last
    tenth of each 10 Hz swing y runs from 0.86 to 0.94 c_y, where the continuous design's
    feed-forward r' mu(r)/mu(y) adds the position gain (mu'/mu) r', 116-156 1/s against
    k_1 = 264 1/s: added on the way in, taken off on the way out (docs/constraints.md,
    "Step 1's feed-forward near c_y"). With that feed-forward (``ff_reference`` = 0) the
    error is above 2x the slack-bound one (2.08x and 2.03x); with r' fed forward it decays
    at k_1 in y: within 1.5x (1.29x). Inside every bound either way."""
    runs = with_and_without("ff_reference", 0, "arctan_sine", "all", 1.05, seed, "jacobi")
    assert all(max(m.values()) < 1.0 for _, m in runs.values()), runs
    ratio = {value: rm[0] for value, rm in runs.items()}
    assert ratio[1] <= 1.5 < 2.0 < ratio[0], ratio


@pytest.mark.parametrize("order", ORDERS)
def test_the_leads_signed_share_frees_the_pressure_band(order) -> None:
    """`arctan_sine`, c_p 1.05x, plant 49 (the worst c_p run of the 50-plant scan): while
    the piston accelerates, the Euler prediction over-predicts x3 by th1 h^2/2 dv/dt and the
    upper barrier held p_L at 0.77-0.81 c_p. With the lead's one-sample share signed
    (docs/constraints.md, "The lead's signed share") the mean error is within 1.25x of the
    slack-bound one (1.218x J, 1.069x GS); one-sided only (lead_trust = 0) it is above 1.5x
    (2.38x J, 1.86x GS)."""
    runs = with_and_without("lead_trust", 0.0, "arctan_sine", "c_p", 1.05, 49, order)
    assert all(max(m.values()) < 1.0 for _, m in runs.values()), runs
    ratio = {value: rm[0] for value, rm in runs.items()}
    assert ratio[NDOANCGains().lead_trust] <= 1.25, ratio
    assert ratio[0.0] > 1.5, ratio


@pytest.mark.parametrize(
    ("reference", "bound", "seed"), [("arctan_sine", "c_y", 7), ("sine", "all", 25)]
)
def test_the_nn_gain_cap_keeps_the_position_loop_from_ringing(reference, bound, seed) -> None:
    """The two runs of the 50-plant scan at 1.05x that the cap at 0.1 puts above 2x
    (``tools/constraints.py plants``; docs/constraints.md, "The NN gain cap"), Jacobi: with
    nn_cap 0.05 the mean error is within twice the slack-bound one (0.86x and 0.83x); at
    0.1 the step-1 NN term's gain near the position bound rings the loop (2.36x and 7.8x).
    Both inside every bound either way. The cap acts on step 1's NN, which NDO-ANC does not
    have (``gamma_1`` = 0; docs/constraints.md, "Step 1's NN"), and on plant 7, whose r_hat
    lies below the band, the delay predictor's gain on the command's change damps the same
    ring; so the cap is checked on the design it was chosen on, ``gamma_1`` = 1 and
    ``predict_change`` = 0, for the tight and the slack-bound runs alike."""
    base = NDOANCGains(predict_change=0, gamma_1=1.0)
    runs = with_and_without("nn_cap", 0.1, reference, bound, 1.05, seed, "jacobi", base=base)
    assert all(max(m.values()) < 1.0 for _, m in runs.values()), runs
    ratio = {value: rm[0] for value, rm in runs.items()}
    assert ratio[NDOANCGains().nn_cap] <= 2.0 < ratio[0.1], ratio


@pytest.mark.parametrize("sample_delay_", [0, 1, 2])
@pytest.mark.parametrize("kappa", [100.0, 600.0, 3000.0])
def test_ndo_lag_gain_is_what_the_sampled_observer_misses_on_a_ramp(kappa, sample_delay_):
    """``ndo_lag_gain`` against the sampled NDO itself: drive it with x' = d(t), d a ramp,
    and add up what a prediction with its estimate misses over the 1 + sample_delay
    samples the pressure barrier looks ahead, less the last sample's miss (the barrier's
    correction); all in units of the ramp's rise per sample."""
    h, slope = 1e-3, 2.0e4  # d(t) = slope t
    ndo = DisturbanceObserver(kappa, h)
    n = round(40.0 / (kappa * h)) + 10  # long past the start: the estimate's lag is steady
    for k in range(n + 1):
        # x(t) = slope t^2 / 2 exactly; the model F = 0, so the residual is the mean of d.
        estimate_prev = ndo.estimate
        estimate = ndo.update(0.5 * slope * (k * h) ** 2, 0.0)
    t_k = n * h

    def miss(start: float, estimate_used: float) -> float:
        # The integral of d - estimate over [start, start + h], per unit of slope h^2.
        mean_d = slope * (start + 0.5 * h)
        return (mean_d - estimate_used) * h / (slope * h * h)

    ahead = sum(miss(t_k + j * h, estimate) for j in range(sample_delay_ + 1))
    correction = miss(t_k - h, estimate_prev)
    # The gain is in units of dx3/dt per unit of Dhat_3's change per sample (slope h).
    assert ndo_lag_gain(kappa, h, sample_delay_) == pytest.approx(
        ahead - correction, rel=1e-6, abs=1e-9
    )


def test_the_ndo_lag_term_holds_the_start_from_rest(monkeypatch) -> None:
    """The worst of seed 7's 1000 c_p draws without the NDO-lag term (multisine, c_p
    1.085x, plant 348, Jacobi): p_L's first rise at t = 9 ms, while the disturbance the NDO
    tracks ramps with the velocity. With the term p_L stays inside (0.995 c_p); without it
    (``ndo_lag_gain`` = 0) it reaches 1.013 c_p (docs/constraints.md, "The NDO's lag").
    Checked on ``WITHOUT_SPREAD``: the spread covers this start too (on the default gains
    0.967 c_p with the term, 0.974 without)."""
    base = WITHOUT_SPREAD
    worst = {}
    for on in (True, False):
        if not on:
            monkeypatch.setattr(backstepping, "ndo_lag_gain", lambda *args: 0.0)
        r, bounds, _ = tight_run(
            "multisine", "c_p", 1.0845, 348, "jacobi", t_end=0.6, gains=base, slack_gains=base
        )
        assert r.error is None
        worst[on] = bound_margins(r.y, r.v, r.p_L, r.u, bounds)["p_L"]
    assert worst[True] < 1.0 < worst[False], worst


def test_pressure_bound_on_a_plant_whose_pressure_loop_limit_cycled() -> None:
    """The worst of 4000 random c_p draws (seeds 7-10) without the valve-gain estimate
    (1.241 c_p): plant 829, r = 1.28, whose pressure loop limit-cycles with slack bounds
    unless the estimate keeps the gain the loop sees inside its stable band
    (docs/constraints.md, "The pressure loop's limit cycle")."""
    _inside("multisine", "c_p", 1.2318, 829, "jacobi")


def test_the_input_gains_spread_holds_the_first_rise_from_rest() -> None:
    """The one c_p draw of 4000 (seeds 7-10) that reached its bound with the valve-gain
    estimate (multisine, c_p 1.15x, plant 628, Jacobi): the first pressure rise from rest,
    t = 8 ms, before the estimate has seen the command move, while the plant's input gain
    is 0.87 of the nominal. With the pressure barrier held for every gain within
    ``valve_gain_spread`` p_L stays inside (0.971 c_p); without it (0) p_L reaches
    1.0011 c_p (docs/constraints.md, "The input gain's spread"); the miss margin does not
    cover this rise."""
    out = with_and_without("valve_gain_spread", 0.0, "multisine", "c_p", 1.1518, 628, "jacobi", 0.6)
    worst = {value: margins["p_L"] for value, (_, margins) in out.items()}
    assert worst[NDOANCGains().valve_gain_spread] < 1.0 < worst[0.0], worst


@pytest.mark.parametrize(("seed", "worst_without"), [(630, 1.0211), (295, 1.0009)])
def test_the_miss_margin_holds_the_swings_of_the_start(seed, worst_without) -> None:
    """`multisine`, all four bounds at 1.5x, Jacobi, plants 630 (one of the plants 300-999
    held out from the design until this term) and 295: the runs that reach c_p without the
    miss margin. In the catch-up from rest p_L swings from +0.92 to -0.43 c_p and back within
    about 10 ms, and over the rise the delay predictor misses by up to 2.6 % of the band,
    one way and then the other. With each edge held a further the larger of the last two
    misses that point away from it, in proportion to x3's move (docs/constraints.md, "The
    miss margin"): inside (0.985 and 0.969 c_p); without it (0) 1.0211 and 1.0009 c_p."""
    runs = with_and_without("miss_margin", 0.0, "multisine", "all", 1.5, seed, "jacobi")
    worst = {value: m["p_L"] for value, (_, m) in runs.items()}
    assert worst[NDOANCGains().miss_margin] < 1.0 < worst[0.0], worst
    assert worst[0.0] == pytest.approx(worst_without, abs=1e-4)


def test_the_miss_margin_acts_only_under_a_delay() -> None:
    """Without a delay (Gauss-Seidel) the barrier's own Euler step misses smoothly, which the
    one-sided correction and the lead cover; there the miss margin acted against the
    signed share's freed band (`arctan_sine`, c_p 1.05x, plant 49: 2.52x the slack error
    against 1.07x), so it is off: the run is the same bit for bit with and without it."""
    runs = {}
    for value in (NDOANCGains().miss_margin, 0.0):
        gains = NDOANCGains(miss_margin=value)
        runs[value], _, _ = tight_run("arctan_sine", "c_p", 1.05, 49, "gauss_seidel", 0.6, gains)
    on, off = runs.values()
    assert on.error is None and off.error is None
    assert np.array_equal(on.u, off.u) and np.array_equal(on.p_L, off.p_L)


def test_the_valve_gain_estimate_follows_a_little_information() -> None:
    """`multisine`, c_p 1.5x, plant 40 (gain ratio 0.811), Jacobi. The spread's clamp keeps
    the command's sample-rate content small, so the estimate gathers little information
    (S about 3 P). With the prior 0.01 (and W = 0.01, no miss margin) it sits at 0.870,
    pulled towards 1: the loop then sees about 0.84 of its gain, below the band's edge, and
    the error is 2.27x the slack-bound one. With the design's prior 0.001 (the spread
    shrinking on its own weight) it reads 0.827 and the error is 1.08x
    (docs/constraints.md, "The valve-gain estimate's prior")."""
    first = NDOANCGains(valve_gain_prior=0.01, valve_gain_spread_weight=0.01, miss_margin=0.0)
    ratio, error = {}, {}
    for name, gains in (("design", NDOANCGains()), ("first", first)):
        r, bounds, mu_slack = tight_run("multisine", "c_p", 1.5, 40, "jacobi", T_END, gains, gains)
        assert max(bound_margins(r.y, r.v, r.p_L, r.u, bounds).values()) < 1.0
        ratio[name] = r.indices(STEADY).mu_e / mu_slack
        error[name] = abs(r.internals["r_hat"][-1] - input_gain_ratio(uncertain_plant(40).params))
    assert ratio["design"] <= 2.0 < ratio["first"], ratio
    assert error["design"] < 0.035 < error["first"], error


def test_limit_cycle_index_against_closed_forms() -> None:
    """A sine of n samples per period scores (2 pi / n)^2 / sqrt(2) (to the sampled sine's
    own second difference, 2 (1 - cos(2 pi / n))); a swing +-1 from sample to sample 4;
    too few samples or a NaN is named."""
    n = 48  # a multiple of 4: the samples hit the peak
    k = np.arange(100 * n + 2)
    sine = 3.0 * np.sin(2.0 * np.pi * k / n)
    assert limit_cycle_index(sine) == pytest.approx(
        2.0 * (1.0 - np.cos(2.0 * np.pi / n)) / np.sqrt(2.0), rel=1e-9
    )
    assert limit_cycle_index(np.array([1.0, -1.0] * 50)) == pytest.approx(4.0)
    assert limit_cycle_index(np.zeros(5)) == 0.0
    with pytest.raises(ValueError, match=">= 3 samples"):
        limit_cycle_index(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="non-finite"):
        limit_cycle_index(np.array([1.0, np.nan, 2.0]))


@pytest.mark.parametrize(
    ("seed", "reference", "order"),
    [
        (829, "multisine", "gauss_seidel"),  # r 1.28; without the estimate: index 3.45
        (9, "quasi_sine", "jacobi"),  # r 1.29: 1.42
        (84, "multisine", "jacobi"),  # r 0.77: 3.10
        (996, "sine", "jacobi"),  # r 0.77: 2.72
    ],
)
def test_the_valve_gain_estimate_ends_the_pressure_loops_limit_cycle(seed, reference, order):
    """Default bounds on plants whose valve gain r lies outside the band the sampled
    pressure loop is stable in: with the estimate p_L follows smoothly (index < 0.05, as
    on the other plants), without it (``valve_gain_prior = 0``) it swings at the sample
    rate (index > 0.5; docs/constraints.md, "The pressure loop's limit cycle")."""
    index = {}
    for prior in (NDOANCGains().valve_gain_prior, 0.0):
        gains = NDOANCGains(valve_gain_prior=prior)
        controller = make_controller("ndo_anc", gains, sample_delay=sample_delay(order))
        r = simulate(controller, reference, 0.6, plant=uncertain_plant(seed), order=order)
        assert r.error is None
        index[prior] = limit_cycle_index(r.p_L[r.t >= 0.3])
    assert index[NDOANCGains().valve_gain_prior] < 0.05 < 0.5 < index[0.0], index


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("seed", [0, 1])
def test_all_bounds_at_1_01x_hold_on_arctan_sine(seed, order) -> None:
    """Every bound 1 % above its need on the fastest reference: the braking envelope keeps
    y inside (docs/constraints.md, "The braking envelope")."""
    r, bounds, _ = tight_run("arctan_sine", "all", 1.01, seed, order)
    assert r.error is None
    assert max(bound_margins(r.y, r.v, r.p_L, r.u, bounds).values()) < 1.0


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("reference", ["sine", "multisine"])
def test_all_bounds_at_1_01x_hold_on_the_plants_that_broke_them(reference, order) -> None:
    """All four bounds 1 % above their needs on plants 3-5, where c_p is about 3.6 % of the
    supply: on the design the pressure barrier's lead was chosen on, 5 of the 6 Jacobi runs
    reached c_p without it (up to 1.063 c_p; the GS runs are here for both orders); with it
    at most 0.990 of a bound (docs/constraints.md, "The pressure barrier's lead")."""
    for seed in (3, 4, 5):
        r, bounds, _ = tight_run(reference, "all", 1.01, seed, order)
        assert r.error is None
        margins = bound_margins(r.y, r.v, r.p_L, r.u, bounds)
        assert max(margins.values()) < 1.0, (seed, margins)


@pytest.mark.parametrize("reference", ["sine", "multisine", "quasi_sine"])
def test_all_bounds_together_hold_from_1_5x(reference) -> None:
    """All four bounds at 1.5x at once, with the mean error within 2x the slack one."""
    r, bounds, mu_slack = tight_run(reference, "all", 1.5, 0, "jacobi")
    assert max(bound_margins(r.y, r.v, r.p_L, r.u, bounds).values()) < 1.0
    assert r.indices(STEADY).mu_e <= 2.0 * mu_slack


def test_infeasible_position_is_shaped_into_the_bound() -> None:
    """c_y = 0.85 x the sine amplitude: y stays inside and tracks the clipped reference."""
    bounds = Bounds(c_y=0.85 * 0.06)
    c = make_controller("ndo_anc", bounds=bounds)
    r = simulate(c, "sine", T_END, plant=uncertain_plant(0), bounds=bounds)
    assert bound_margins(r.y, r.v, r.p_L, r.u, bounds)["y"] < 1.0
    band = (1.0 - c.gains.margin) * bounds.c_y
    feasible = np.clip(r.y_d, -band, band)
    late = r.t >= STEADY
    assert np.mean(np.abs(r.y[late] - feasible[late])) < 2e-4
    assert "c_y" in _shaped_over(c, "sine", bounds)


def _shaped_over(controller, reference, bounds) -> set[str]:
    """Every bound the controller reported as shaping its command over a run."""
    seen: set[str] = set()
    original = controller.step

    def step(t, x, r):
        u = original(t, x, r)
        seen.update(controller.shaped())
        return u

    controller.step = step
    simulate(controller, reference, T_END, plant=uncertain_plant(0), bounds=bounds)
    return seen


def test_feasible_slack_run_reports_nothing() -> None:
    c = make_controller("ndo_anc")
    assert _shaped_over(c, "multisine", Bounds()) == set()


def test_asymmetric_bounds_hold_on_each_side() -> None:
    """-0.03 < y < 0.063 on the 60 mm sine: the lower side is infeasible and shaped, the
    upper side is tracked; u inside its own asymmetric range."""
    bounds = Bounds(c_y=0.063, c_y_lo=0.03, c_u=2.0, c_u_lo=1.0)
    c = make_controller("ndo_anc", bounds=bounds)
    r = simulate(c, "sine", T_END, plant=uncertain_plant(2), bounds=bounds)
    margins = bound_margins(r.y, r.v, r.p_L, r.u, bounds)
    assert max(margins.values()) < 1.0, margins
    assert r.y.min() < -0.9 * 0.03  # it uses the lower side up to its bound
    upper = (r.t >= STEADY) & (r.y_d > 0.0)
    assert np.mean(np.abs(r.e[upper])) < 1e-4


def test_time_varying_bound_holds_at_every_sample() -> None:
    """c_y(t) shrinking from 0.08 m to 0.045 m and back (below the 60 mm amplitude)."""

    def schedule(t: float) -> Bounds:
        return Bounds(c_y=0.0625 + 0.0175 * np.cos(2.0 * np.pi * 0.5 * t))

    r = simulate("ndo_anc", "sine", 2.0, plant=uncertain_plant(3), bound_schedule=schedule)
    assert r.error is None
    c_y = np.array([schedule(t).c_y for t in r.t])
    assert np.max(np.abs(r.y) / c_y) < 1.0
    free = np.abs(r.y_d) < 0.9 * c_y
    assert np.mean(np.abs(r.e[free & (r.t >= STEADY)])) < 1e-4


def test_bad_bounds_are_named() -> None:
    with pytest.raises(ValueError, match=r"c_y = -0.1"):
        Bounds(c_y=-0.1).validate()
    with pytest.raises(ValueError, match=r"c_p_lo = -1.0"):
        Bounds(c_p_lo=-1.0).validate()
    from ehss_fmu.control.gains import check_initial_state
    from ehss_fmu.model.params import InitialState

    with pytest.raises(ValueError, match=r"y_0 = -0.05 .* \(-0.04, 0.1\)"):
        check_initial_state(InitialState(y_0=-0.05), Bounds(c_y_lo=0.04))


def test_compare_constraints_writes_the_table_and_figure(tmp_path) -> None:
    """``ehss compare --constraints``: a row per run, the table and the figure; BC (which
    ignores the bounds) and NDO-ANC on one reference at two factors."""
    out = tmp_path / "c"
    argv = ["compare", "--constraints", "--out", str(out), "--controllers", "ndo_anc,bc",
            "--references", "sine", "--duration", "0.6"]  # fmt: skip
    assert main(argv) == 0
    with (out / "constraints.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # 2 controllers x 5 bounds (4 and all) x 4 factors
    assert len(rows) == 2 * 5 * 4
    ndo = [r for r in rows if r["algorithm"] == "ndo_anc" and r["bound"] != "all"]
    assert all(float(r["worst"]) < 1.0 for r in ndo), "NDO-ANC left a single bound"
    assert (out / "constraints.png").stat().st_size > 0
    assert "ndo_anc max x/c" in (out / "constraints.md").read_text()


def test_constraint_draws_repeat_the_runs_they_name() -> None:
    """``loop.constraint_draws``: the same draws for the same seed, inside the ranges the
    property tests draw from, and each row's ``worst`` is that of the run it names (the
    docs' failure rate over 1000 draws comes from it)."""
    rows = constraint_draws("c_p", draws=3, rng_seed=7)
    assert rows == constraint_draws("c_p", draws=3, rng_seed=7)
    assert [r["seed"] for r in rows] != [r["seed"] for r in constraint_draws("c_p", 3, 8)]
    for row in rows:
        assert row["reference"] in SIGNALS and row["order"] in ORDERS
        assert 1.01 <= row["factor"] <= 3.0 and 0 <= row["seed"] <= 999
        r, bounds, _ = tight_run(row["reference"], "c_p", row["factor"], row["seed"],
                                 row["order"], t_end=0.6)  # fmt: skip
        assert row["worst"] == max(bound_margins(r.y, r.v, r.p_L, r.u, bounds).values())
    assert "| all | J, GS | 3 |" in draws_table(rows)
    with pytest.raises(ValueError, match="draws = 0"):
        constraint_draws("c_p", draws=0)
    with pytest.raises(ValueError, match="references = \\[\\]"):
        constraint_draws("c_p", draws=1, references=())
    with pytest.raises(ValueError, match="bound = 'c_q'"):
        constraint_draws("c_q", draws=1)
