"""NDO-ANC's banks of spool models: the declared valve's (``valve_bank``, the valve design
without the valve-gain estimate) up to 2x off, and the rig set's lag bank checked against
the declared valve."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest

from ehss_fmu.control import blocks
from ehss_fmu.control.gains import NDOANCGains, rig_gains, valve_design_gains
from ehss_fmu.study import actuator
from ehss_fmu.study.actuator import VALVE_DESIGN_CHANGES as BANK
from ehss_fmu.study.actuator import Case, run_case


@contextlib.contextmanager
def misfits() -> Iterator[list[tuple[float, float]]]:
    """(t, valve_misfit()) after every NDO-ANC step while the block runs."""
    from ehss_fmu.control import backstepping

    seen: list[tuple[float, float]] = []
    step = backstepping.Backstepping.step

    def spy(self, t, measurements, reference):
        u = step(self, t, measurements, reference)
        seen.append((t, self.valve_misfit()))
        return u

    backstepping.Backstepping.step = spy
    try:
        yield seen
    finally:
        backstepping.Backstepping.step = step


def test_valve_design_carries_the_bank_on_the_step_command() -> None:
    g = valve_design_gains()
    assert g.valve_bank == 1 and g.valve_spool_input == 0 and g.valve_omega > 0.0
    assert g.valve_gain_prior == 0.0


def test_the_rig_set_covers_its_declared_valve_by_the_lag_bank() -> None:
    """The rig set (the defaults, the rig's valve declared) builds no model of the declared
    valve: the lag bank is due, and on the declared valve it starts at the lag mode's latch
    and acts within 1.2x of it from 60 ms on, inside every bound, with no misfit."""
    from ehss_fmu.control.factory import make_controller

    g = rig_gains("ndo_anc")
    assert g.replace(valve_omega=0.0, valve_zeta=NDOANCGains().valve_zeta) == NDOANCGains()
    law = make_controller("ndo_anc", g)
    law.reset()
    assert law.valve is None and law._lag_bank_due and law.declared_hz == pytest.approx(64.4, 0.01)
    models = []
    with misfits() as seen:
        step = blocks.ValveModelBank.observe

        def spy(self, x2, x3):
            switched = step(self, x2, x3)
            models.append(self.factor)
            return switched

        blocks.ValveModelBank.observe = spy
        try:
            row = run_case(Case("ndo_anc", "sine", 3000, 64.4, 0.7, "truth"))
        finally:
            blocks.ValveModelBank.observe = step
    assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9
    assert all(f == 0.0 for _, f in seen)
    ratio = np.array(models[60:]) * 120.0 / 64.4
    assert len(models) > 200 and np.all(np.abs(np.log(ratio)) <= np.log(1.2)), set(ratio)


@pytest.mark.parametrize(
    ("declared", "f_real"), [("half", 200.0), ("half", 30.0), ("double", 30.0)]
)
def test_bank_holds_a_declared_valve_2x_off(declared: str, f_real: float) -> None:
    """Declared at half or twice the real valve (the map's ``half`` diverged here without
    the bank): inside every bound, and the acting model is the real valve within 1.19x."""
    active = []
    observe = blocks.ValveModelBank.observe

    def spy(self, x2, x3):
        switched = observe(self, x2, x3)
        active.append(self.factors[self.active])
        return switched

    blocks.ValveModelBank.observe = spy
    try:
        row = run_case(Case("ndo_anc", "sine", 3000, f_real, 0.7, declared, BANK))
    finally:
        blocks.ValveModelBank.observe = observe
    assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9
    effective = actuator._DECLARED_FACTOR[declared] * np.array(active)
    assert np.all(np.abs(np.log(effective[50:])) <= np.log(1.2))  # from 50 ms on


def test_bank_off_is_the_single_compensator() -> None:
    """valve_bank = 0: the compensator of the declared valve alone (the path before)."""
    from ehss_fmu.control.factory import make_controller

    g = valve_design_gains().replace(valve_bank=0)
    ctrl = make_controller("ndo_anc", g)
    ctrl.reset()
    assert type(ctrl.valve) is blocks.ValveCompensator and not ctrl.bank


def test_bank_reports_a_declared_valve_2x_off_and_only_then() -> None:
    """valve_misfit: 2 (the real valve faster) on half, 0 on the truth, within 65 ms (the
    10 ms warm-up, the switch from the fastest model to the 2x one, 50 ms of evidence)."""
    seen = {}
    for declared in ("half", "truth"):
        with misfits() as seen[declared]:
            row = run_case(Case("ndo_anc", "multisine", 3001, 100.0, 0.7, declared, BANK))
        assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9
    half = [(t, f) for t, f in seen["half"] if f]
    assert half and half[0][0] <= 0.065 and {f for _, f in half} == {2.0}
    assert not any(f for _, f in seen["truth"])


@pytest.mark.fmu
def test_a_declared_valve_far_off_is_reported_once_through_the_fmus(fmu_dir) -> None:
    """The rig SSP (its NDO-ANC set declares the rig's 64 Hz valve) on plants whose valve
    is the declared one, 4x as fast, or ideal: inside every bound; on the declared valve
    the controller FMU says nothing, on the others once, with fmi2Warning, that the plant
    answers faster than the declared valve would, naming the parameter, within 70 ms. The
    output valve_model is the lag bank's acting model over the declared valve: within 1.2x
    of 1 on the declared valve, above 2 on the fast one, 0 on the ideal one (no lag seen);
    mode 2 where a lag shows, 0 on the ideal valve."""
    from ehss_fmu.control.gains import Bounds
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.model.params import RIG_VALVE

    plants = {"declared": RIG_VALVE.valve_omega, "fast": 4.0 * RIG_VALVE.valve_omega, "ideal": 0.0}
    warnings, runs = {}, {}
    for name, omega in plants.items():
        overrides = {"plant.valve_omega": omega, "controller.reference": "sine"}
        run = runs[name] = run_ssp(fmu_dir / "ehss_rig.ssp", overrides=overrides, stop_time=0.3)
        assert run.error is None and max(run.margins(Bounds().as_tuple()).values()) < 1.0
        warnings[name] = [m for (who, status, m) in run.log if who == "controller" and status == 1]
    assert warnings["declared"] == []
    for name in ("fast", "ideal"):
        assert len(warnings[name]) == 1, warnings[name]
        text = warnings[name][0]
        assert "faster than the declared" in text and "ndo_anc.valve_omega" in text, text
        assert float(text.split("at t = ")[1].split(" s")[0]) <= 0.07, text
    assert "Hz model" in warnings["fast"][0]
    assert "every command within the sample" in warnings["ideal"][0]
    late = runs["declared"].t >= 0.07
    model = runs["declared"]["controller.valve_model"]
    assert np.all(np.abs(np.log(model[late])) <= np.log(1.2))
    assert np.all(runs["fast"]["controller.valve_model"][late] > 2.0)
    assert np.all(runs["ideal"]["controller.valve_model"] == 0.0)
    assert runs["declared"]["controller.mode"][-1] == runs["fast"]["controller.mode"][-1] == 2.0
    assert runs["ideal"]["controller.mode"][-1] == 0.0


@pytest.mark.fmu
def test_lag_mode_warns_also_under_the_velocity_estimate(fmu_dir) -> None:
    """The lag mode's warning comes from the law inside the velocity estimate too (the
    controller FMU looks through the estimate to the backstepping law)."""
    import math

    from ehss_fmu.cosim.master import run_ssp

    overrides = {
        "plant.valve_omega": 2.0 * math.pi * 300.0,
        "plant.valve_zeta": 0.7,
        "controller.reference": "sine",
        "controller.velocity_source": "estimated",
    }
    run = run_ssp(fmu_dir / "ehss.ssp", overrides=overrides, stop_time=0.2)
    assert run.error is None and run["controller.mode"][-1] == 2.0  # nothing declared
    warnings = [m for (who, status, m) in run.log if who == "controller" and status == 1]
    assert len(warnings) == 2 and "lag mode" in warnings[0], warnings
    assert "valve of about" in warnings[1]


#: (design, its NDO-ANC changes, the declared/real span [octaves], the tie [octaves] within
#: which a misfit's direction is not asserted), per property-test reference.
PROPERTY_CASES = [
    *((("valve design", BANK, 1.0, 0.1), ref) for ref in ("sine", "multisine", "quasi_sine",
                                                          "arctan_sine")),
    *((("rig set", (), 3.0, 0.1375), ref) for ref in ("sine", "arctan_sine")),
]  # fmt: skip


@pytest.mark.parametrize(
    ("design", "reference"), PROPERTY_CASES, ids=lambda x: x[0] if isinstance(x, tuple) else x
)
def test_over_real_and_declared_valves(design: tuple, reference: str) -> None:
    """Property over draws the map does not use, real valves of 30-500 Hz and dampings
    0.5-1.0: the valve design's bank with a valve declared 0.5-2x the real one, the rig
    set (the lag bank, the declared valve checked; mode 2) with one 0.125-8x: inside every
    bound, not diverged; a misfit reported never in the wrong direction (faster than
    declared only where the real valve is the faster; at fast valves the models hardly
    differ, so a tie of 1.07x, 1.1x on the lag bank's coarser grid, is not asserted)."""
    import math

    from hypothesis import given, settings
    from hypothesis import strategies as st

    name, changes, span, tie = design

    @settings(max_examples=5, deadline=None, derandomize=True)
    @given(
        st.integers(3100, 3999),
        st.floats(30.0, 500.0),
        st.floats(0.5, 1.0),
        st.floats(-span, span),
    )
    def check(seed: int, f_real: float, zeta: float, log2_ratio: float) -> None:
        omega = 2.0 * math.pi * f_real * 2.0**log2_ratio
        case = Case("ndo_anc", reference, seed, f_real, zeta, "truth",
                    (*changes, ("valve_omega", omega)))  # fmt: skip
        with misfits() as seen:
            row = run_case(case)
        assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9, (case, row["worst"])
        if name == "rig set":
            assert row["t_mode"] == row["t_mode"], case  # the lag mode latched
        factors = {f for _, f in seen if f}
        if any(f > 1.0 for f in factors):  # reported faster than declared
            assert log2_ratio < tie, (case, factors)
        if any(f < 1.0 for f in factors):
            assert log2_ratio > -tie, (case, factors)

    check()


def test_a_declared_valve_far_above_the_sample_rate_is_the_fastest_modelled() -> None:
    """A declared valve of 5 kHz (its bank's models up to 28 kHz, omega h 180): the
    compensators take every spool beyond omega_v h = 20 as that one (the pole placement
    was singular there), and the valve design holds the map's ideal valve with it."""
    import math

    h = 1e-3
    fastest = blocks.ValveCompensator(blocks.ValveCompensator.FASTEST / h, 0.7, 6000.0, 0.9, h)
    beyond = blocks.ValveCompensator(1e5, 0.7, 6000.0, 0.9, h)
    assert (beyond.k_r, beyond._k, beyond._phi) == (fastest.k_r, fastest._k, fastest._phi)
    change = (*BANK, ("valve_omega", 2.0 * math.pi * 5000.0))
    row = run_case(Case("ndo_anc", "sine", 3000, 0.0, 0.7, "truth", change))
    assert not row["diverged"] and row["worst"] < 1.0


def test_the_lag_banks_lead_cap_holds_k_r_and_keeps_the_spool_estimates() -> None:
    """cap_lead(k) leaves every model's lead gain at most k, the capped ones at k to the
    bisection's resolution, every spool estimate as it was; cap_lead(inf) restores the
    designed models."""
    import math

    from ehss_fmu.control.backstepping import lag_bank
    from ehss_fmu.control.nominal import NominalModel
    from ehss_fmu.model.params import PlantParams

    bank = lag_bank(1e-3, NominalModel(PlantParams()), 1)
    designed = [m.k_r for m in bank.models]
    rng = np.random.default_rng(1)
    for u in rng.uniform(-1.0, 1.0, 30):
        bank.follow(float(u))
    states = [(m.xi, m.rate, m.mean) for m in bank.models]
    assert max(designed) > 10.0  # the slow models' lead is strong (k_r 17-32 at 30-42 Hz)
    bank.cap_lead(4.0)
    for k_design, m, state in zip(designed, bank.models, states, strict=True):
        assert (m.xi, m.rate, m.mean) == state
        if k_design > 4.0:
            assert m.k_r == pytest.approx(4.0, rel=1e-6) and m.k_r <= 4.0
        else:
            assert m.k_r == k_design
    bank.cap_lead(math.inf)
    assert [m.k_r for m in bank.models] == designed
