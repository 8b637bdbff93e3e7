"""NDO-ANC's bank of spool models (``valve_bank``): a declared valve up to 2x off."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest

from ehss_fmu.control import blocks
from ehss_fmu.control.gains import rig_gains
from ehss_fmu.study import actuator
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


def test_rig_set_carries_the_bank_on_the_step_command() -> None:
    g = rig_gains("ndo_anc")
    assert g.valve_bank == 1 and g.valve_spool_input == 0 and g.valve_omega > 0.0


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
        row = run_case(Case("ndo_anc", "sine", 3000, f_real, 0.7, declared))
    finally:
        blocks.ValveModelBank.observe = observe
    assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9
    effective = actuator._DECLARED_FACTOR[declared] * np.array(active)
    assert np.all(np.abs(np.log(effective[50:])) <= np.log(1.2))  # from 50 ms on


def test_bank_off_is_the_single_compensator() -> None:
    """valve_bank = 0: the compensator of the declared valve alone (the path before)."""
    from ehss_fmu.control.factory import make_controller

    g = rig_gains("ndo_anc").replace(valve_bank=0)
    ctrl = make_controller("ndo_anc", g)
    ctrl.reset()
    assert type(ctrl.valve) is blocks.ValveCompensator and not ctrl.bank


def test_bank_reports_a_declared_valve_2x_off_and_only_then() -> None:
    """valve_misfit: 2 (the real valve faster) on half, 0 on the truth, within 65 ms (the
    10 ms warm-up, the switch from the fastest model to the 2x one, 50 ms of evidence)."""
    seen = {}
    for declared in ("half", "truth"):
        with misfits() as seen[declared]:
            row = run_case(Case("ndo_anc", "multisine", 3001, 100.0, 0.7, declared))
        assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9
    half = [(t, f) for t, f in seen["half"] if f]
    assert half and half[0][0] <= 0.065 and {f for _, f in half} == {2.0}
    assert not any(f for _, f in seen["truth"])


@pytest.mark.fmu
def test_bank_warns_once_through_the_fmus(fmu_dir) -> None:
    """The rig SSP (its NDO-ANC set declares the rig's 64 Hz valve) on a plant whose valve
    is twice as fast: inside every bound, and the controller FMU says once, with
    fmi2Warning, that the valve answers as one 2x the declared or faster, naming the
    parameter; with the declared valve the run says nothing. The output valve_model shows
    the acting model: 2 (the bank's fastest) on the fast plant from the warning on, within
    1.2x of 1 on the declared one from 50 ms on."""
    from ehss_fmu.control.gains import Bounds
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.model.params import RIG_VALVE

    fast = {"plant.valve_omega": 2.0 * RIG_VALVE.valve_omega, "controller.reference": "sine"}
    runs = {
        "fast": run_ssp(fmu_dir / "ehss_rig.ssp", overrides=fast, stop_time=0.3),
        "declared": run_ssp(
            fmu_dir / "ehss_rig.ssp", overrides={"controller.reference": "sine"}, stop_time=0.3
        ),
    }
    warnings = {}
    for name, run in runs.items():
        assert run.error is None and max(run.margins(Bounds().as_tuple()).values()) < 1.0
        warnings[name] = [m for (who, status, m) in run.log if who == "controller" and status == 1]
    assert warnings["declared"] == []
    assert len(warnings["fast"]) == 1, warnings["fast"]
    text = warnings["fast"][0]
    assert "faster than the declared one" in text and "its 2x model" in text
    assert "ndo_anc.valve_omega" in text and "at t = 0.05" in text
    for name, run in runs.items():
        late = run.t >= 0.05
        model = run["controller.valve_model"]
        assert model[0] == 0.0 and np.all(model[1:] > 0.0)  # 0 before the first step
        if name == "fast":
            assert np.all(model[late] == 2.0)
        else:
            assert np.all(np.abs(np.log(model[late])) <= np.log(1.2))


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


@pytest.mark.parametrize("reference", ["sine", "multisine", "quasi_sine", "arctan_sine"])
def test_bank_over_real_and_declared_valves(reference: str) -> None:
    """Property over draws the map does not use, real valves of 30-500 Hz, dampings
    0.5-1.0 and a declared valve 0.5-2x the real one (the rig set with its bank): inside
    every bound, not diverged; the bank's warning never in the wrong direction (its 2x
    model only where the real valve is faster than declared, its 0.5x where slower; at
    fast valves the models hardly differ, so a 1.07x tie either way is not asserted)."""
    import math

    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=5, deadline=None, derandomize=True)
    @given(
        st.integers(3100, 3999),
        st.floats(30.0, 500.0),
        st.floats(0.5, 1.0),
        st.floats(-1.0, 1.0),
    )
    def check(seed: int, f_real: float, zeta: float, log2_ratio: float) -> None:
        omega = 2.0 * math.pi * f_real * 2.0**log2_ratio
        case = Case("ndo_anc", reference, seed, f_real, zeta, "truth", (("valve_omega", omega),))
        with misfits() as seen:
            row = run_case(case)
        assert not row["diverged"] and row["worst"] <= 0.99 + 1e-9, (case, row["worst"])
        factors = {f for _, f in seen}
        if 2.0 in factors:  # declared slower than the real valve
            assert log2_ratio < 0.1, (case, factors)
        if 0.5 in factors:  # declared faster
            assert log2_ratio > -0.1, (case, factors)

    check()


def test_a_declared_valve_far_above_the_sample_rate_is_the_fastest_modelled() -> None:
    """A declared valve of 5 kHz (its bank's models up to 28 kHz, omega h 180): the
    compensators take every spool beyond omega_v h = 20 as that one (the pole placement
    was singular there), and the rig set holds the map's ideal valve with it."""
    import math

    h = 1e-3
    fastest = blocks.ValveCompensator(blocks.ValveCompensator.FASTEST / h, 0.7, 6000.0, 0.9, h)
    beyond = blocks.ValveCompensator(1e5, 0.7, 6000.0, 0.9, h)
    assert (beyond.k_r, beyond._k, beyond._phi) == (fastest.k_r, fastest._k, fastest._phi)
    change = (("valve_omega", 2.0 * math.pi * 5000.0),)
    row = run_case(Case("ndo_anc", "sine", 3000, 0.0, 0.7, "truth", change))
    assert not row["diverged"] and row["worst"] < 1.0
