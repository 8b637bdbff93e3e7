"""The servo valve in the NDO-ANC design (docs/rig.md, "The valve in the design").

The compensator's spool estimate against the rig plant's spool, its transfer against
its design (poles, unit gain, noise gain, mean opening), the default off and inert,
the compiled and the Python step alike with it on, and what it buys on a rig draw.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from ehss_fmu.control import kernel, make_controller
from ehss_fmu.control.blocks import SecondOrderFilter, ValveCompensator, expm
from ehss_fmu.control.gains import RIG_DESIGN, NDOANCGains, rig_gains, valve_design_gains
from ehss_fmu.loop import (
    STRESS_BOUNDS,
    STRESS_OFFSET,
    STRESS_REFERENCE,
    constraint_stress,
    simulate,
)
from ehss_fmu.model.params import PAPER_DISTURBANCE, RIG_SENSORS, RIG_VALVE, InitialState
from ehss_fmu.model.plant import Plant, PlantModel, rig_plant
from ehss_fmu.signals import make_reference

H = 1e-3
W_V, Z_V = RIG_VALVE.valve_omega, RIG_VALVE.valve_zeta
VALVE = {"valve_omega": W_V, "valve_zeta": Z_V}


def test_rig_design_is_the_rig_valve() -> None:
    """The rig's NDO-ANC and its valve design carry the rig's valve (one source:
    RIG_VALVE); the rig set is the default set with it declared."""
    assert {k: RIG_DESIGN["ndo_anc"][k] for k in VALVE} == VALVE
    for g in (rig_gains("ndo_anc"), valve_design_gains()):
        assert (g.valve_omega, g.valve_zeta) == (W_V, Z_V)
    assert rig_gains("ndo_anc") == NDOANCGains().replace(**VALVE)


def test_spool_estimate_is_the_rig_plants_spool() -> None:
    """Driven by the commands it computes, clipped ones included, the estimate times the
    plant's (perturbed) k_v is the rig plant's spool state (x_v, w_v) at every sample."""
    model = rig_plant(3)
    plant = Plant(model)
    comp = ValveCompensator(W_V, Z_V, 1000.0, 0.9, H)
    rng = np.random.default_rng(5)
    k_v = model.params.k_v
    clipped = 0
    worst_x = worst_w = 0.0
    for k in range(400):
        alpha = rng.normal(0.0, 1.5) if k % 100 < 80 else 6.0 * (1 if k % 200 < 100 else -1)
        u = comp.command(alpha, -2.5, 2.5)
        clipped += abs(u) == 2.5
        plant.step(k * H, H, u)
        x_v, w_v = plant.spool
        worst_x = max(worst_x, abs(comp.xi * k_v - x_v))
        worst_w = max(worst_w, abs(comp.rate * k_v - w_v))
    assert clipped > 20
    full = k_v * 2.5  # the spool's travel at the clip
    assert worst_x < 1e-10 * full
    assert worst_w < 1e-10 * full * W_V


@pytest.mark.parametrize(("omega_f", "zeta_f"), [(1000.0, 0.9), (700.0, 0.7), (2000.0, 1.0)])
def test_compensated_spool_is_the_faster_lag_with_the_valves_zero(
    omega_f: float, zeta_f: float
) -> None:
    """alpha -> spool: the target lag's poles, the valve's own sampling zero, unit DC
    gain; the command's gain at the Nyquist frequency is ``high_frequency_gain``."""
    comp = ValveCompensator(W_V, Z_V, omega_f, zeta_f, H)
    phi = np.array(comp._phi).reshape(2, 2)
    gamma = np.array(comp._gamma)
    closed = phi - np.outer(gamma, comp._k)
    target = np.array(SecondOrderFilter(omega_f, zeta_f, H)._phi).reshape(2, 2)
    assert np.allclose(np.sort_complex(np.linalg.eigvals(closed)),
                       np.sort_complex(np.linalg.eigvals(target)), atol=1e-12)  # fmt: skip
    # A unit step of alpha: the spool settles on it.
    xs = []
    for _ in range(300):
        comp.command(1.0, -1e9, 1e9)
        xs.append(comp.xi)
    assert xs[-1] == pytest.approx(1.0, abs=1e-12)
    # Spool samples equal the sampled faster lag (same poles) driven through the
    # valve's zero: k_r N_v(z)/D_f(z), checked as a difference equation.
    comp.reset()
    rng = np.random.default_rng(1)
    alpha = rng.normal(size=200)
    x = np.zeros(200)
    for k, a in enumerate(alpha):
        comp.command(a, -1e9, 1e9)
        x[k] = comp.xi  # the spool at the end of the sample alpha_k's command acts in
    a1, a0 = -np.trace(target), np.linalg.det(target)
    n1 = gamma[0]
    n0 = phi[0, 1] * gamma[1] - phi[1, 1] * gamma[0]
    for k in range(2, 200):  # x_k + a1 x_k-1 + a0 x_k-2 = k_r (n1 alpha_k + n0 alpha_k-1)
        lhs = x[k] + a1 * x[k - 1] + a0 * x[k - 2]
        assert lhs == pytest.approx(comp.k_r * (n1 * alpha[k] + n0 * alpha[k - 1]), abs=1e-12)
    # Alternating alpha: |u| settles at the gain at z = -1.
    comp.reset()
    us = [comp.command((-1.0) ** k, -1e9, 1e9) for k in range(400)]
    assert abs(us[-1]) == pytest.approx(comp.high_frequency_gain(), rel=1e-9)


def test_mean_opening_is_the_integral_of_the_spool() -> None:
    """``mean`` is the spool estimate's average over the sample its command is held."""
    comp = ValveCompensator(W_V, Z_V, 1000.0, 0.9, H)
    for a in (0.3, -1.0, 2.0):
        comp.command(a, -9.9, 9.9)
    xi, rate = comp.xi, comp.rate
    u = comp.command(1.7, -9.9, 9.9)
    n = 2000
    f = np.array([[0.0, 1.0, 0.0], [-(W_V**2), -2 * Z_V * W_V, W_V**2], [0.0, 0.0, 0.0]])
    step = expm(f * H / n)
    state = np.array([xi, rate, u])
    samples = [state[0]]
    for _ in range(n):
        state = step @ state
        samples.append(state[0])
    trapezoid = (sum(samples) - 0.5 * (samples[0] + samples[-1])) / n
    assert comp.mean == pytest.approx(trapezoid, rel=1e-6)
    assert state[0] == pytest.approx(comp.xi, rel=1e-12)


def test_valve_off_is_the_design_without_it_bit_for_bit() -> None:
    """valve_omega = 0 (the default): no compensator, and the other valve constants are
    inert (the same run to the last bit)."""
    assert NDOANCGains().valve_omega == 0.0
    # Any gains would do; these are away from the defaults so that more of the law moves.
    base = NDOANCGains().replace(k_1=66.0, k_2=9.375, k_3=93.75, kappa_1=400.0)
    other = base.replace(valve_zeta=0.3, valve_omega_f=3000.0, valve_zeta_f=0.5)
    other = other.replace(valve_spool_input=0)
    runs = []
    for g in (base, other):
        ctrl = make_controller("ndo_anc", g, velocity_source="estimated")
        assert ctrl.law.valve is None
        r = simulate(ctrl, "sine", 0.3, plant=rig_plant(0), sensors=RIG_SENSORS)
        runs.append(r)
    for name in runs[0].data.dtype.names:
        assert np.array_equal(runs[0][name], runs[1][name]), name


def test_compiled_and_python_steps_agree_with_the_valve_on() -> None:
    """The compensator runs after either step: a rig closed loop and a deep/pickled copy
    mid-run agree (every column to 1e-12 relative; copies exactly)."""
    if not kernel.available():
        pytest.skip("the controller kernel is not built")
    g = valve_design_gains()
    assert g.valve_omega > 0.0
    previous = kernel.enabled()
    runs = []
    try:
        for on in (True, False):
            kernel.set_enabled(on)
            ctrl = make_controller("ndo_anc", g, velocity_source="estimated")
            assert ctrl.law._compiled is on
            runs.append(simulate(ctrl, "multisine", 0.4, plant=rig_plant(1), sensors=RIG_SENSORS))
    finally:
        kernel.set_enabled(previous)
    a, b = runs
    for name in b.data.dtype.names:
        x, y = a[name], b[name]
        scale = max(float(np.max(np.abs(y))), 1e-300)
        assert np.allclose(x, y, rtol=1e-12, atol=1e-12 * scale), name
    ctrl = make_controller("ndo_anc", g)
    jets = [(0.01 * np.sin(k * 0.02), 0.5 * np.cos(k * 0.02), 0.0, 0.0) for k in range(200)]
    for k, j in enumerate(jets[:100]):
        ctrl.step(k * H, (j[0] * 0.9, j[1], 1e5 * np.sin(k * 0.1)), j)
    copies = [copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl))]
    out = []
    for c in [ctrl, *copies]:
        out.append([c.step(k * H, (j[0], j[1], 0.0), j) for k, j in enumerate(jets[100:], 100)])
    assert out[0] == out[1] == out[2]


def test_stress_run_carries_the_valve_the_gains_are_designed_for() -> None:
    """The tuner's stress run: the plant has the spool of the gains' valve model (the
    ideal valve for gains without one), and the rig's NDO-ANC stays inside the bounds."""
    g = valve_design_gains()
    r = constraint_stress("ndo_anc", 0.3, gains=g)
    ref = make_reference(STRESS_REFERENCE)
    by_hand = simulate(
        make_controller("ndo_anc", g, bounds=STRESS_BOUNDS),
        ref,
        0.3,
        plant=PlantModel(disturbance=PAPER_DISTURBANCE, valve=RIG_VALVE),
        initial=InitialState(y_0=ref(0.0)[0] - STRESS_OFFSET),
        bounds=STRESS_BOUNDS,
    )
    assert np.array_equal(r.u, by_hand.u) and np.array_equal(r.p_L, by_hand.p_L)
    ideal = constraint_stress("ndo_anc", 0.3, gains=g.replace(valve_omega=0.0))
    assert not np.array_equal(ideal.u, r.u)
    assert r.error is None
    assert max(constraint_stress("ndo_anc", gains=g).margins().values()) < 1.0


def _rig_draw(gains, reference: str, seed: int = 2000) -> tuple[float, float]:
    """(mean error [m], largest max|x|/c) of NDO-ANC with ``gains`` on rig draw ``seed``."""
    ctrl = make_controller("ndo_anc", gains, velocity_source="estimated")
    r = simulate(
        ctrl, reference, 1.0, plant=rig_plant(seed), sensors=RIG_SENSORS.replace(seed=seed)
    )
    assert r.error is None
    return r.indices(0.5).as_dict()["mu_e"], max(r.margins().values())


def test_the_valve_model_restores_a_fast_pressure_loop_on_a_rig_draw() -> None:
    """Gains with the ideal-valve pressure bandwidth (the default k_3 = 1500; k_2 and
    kappa_1 from a rig tuning of the valve design on training draws 200-205, docs/rig.md):
    on rig draw 2000 (sine) the valve model keeps the mean error a fraction of what the
    same gains give without it (0.24 against 5.6 mm when measured)."""
    fast = NDOANCGains().replace(**RIG_DESIGN["ndo_anc"], k_2=9.375, kappa_1=6400.0)
    with_model = _rig_draw(fast, "sine")
    without = _rig_draw(fast.replace(valve_omega=0.0), "sine")
    assert with_model[1] < 1.0
    assert with_model[0] < 0.1 * without[0]


def test_the_rig_gains_need_their_valve_model_to_keep_the_bounds() -> None:
    """The rig's NDO-ANC gains (tuned with the valve model) on the 20 rig test draws
    2000-2019, arctan_sine: inside every bound with the model (max|x|/c up to 0.990, mu_e
    6.4-7.6 mm), and a lower mean error than the same gains without it on every draw;
    without it they reach a bound on 6 of the 20 (up to 1.196; 18 of 20 without the
    miss margin, which holds the pressure's swings on the others; on the slow
    references they track better without it: docs/rig.md)."""
    g = valve_design_gains()
    seeds = range(2000, 2020)
    with_model = [_rig_draw(g, "arctan_sine", k) for k in seeds]
    without = [_rig_draw(g.replace(valve_omega=0.0), "arctan_sine", k) for k in seeds]
    assert all(m < 1.0 for _, m in with_model)
    assert all(a[0] < b[0] for a, b in zip(with_model, without, strict=True))
    assert sum(m >= 1.0 for _, m in without) >= 5
