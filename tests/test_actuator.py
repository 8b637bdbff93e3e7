"""The actuator map (``ehss compare --scenario actuator``) and the loop's early stop."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
import pytest

from ehss_fmu.cli import main
from ehss_fmu.control.base import Controller
from ehss_fmu.control.gains import Bounds, rig_gains
from ehss_fmu.loop import simulate
from ehss_fmu.study import actuator

T = TypeVar("T")


class Full(Controller):
    """Full command, whatever the measurements: the cylinder runs into any position bound."""

    def reset(self) -> None:
        pass

    def step(self, t, measurements, reference) -> float:
        return 10.0


def test_stop_beyond_ends_a_run_past_the_factor_and_keeps_the_samples_before() -> None:
    """A run stopped at 1.5x a bound is the same run as an unstopped one up to the stop,
    its last sample is the first past 1.5x, and ``error`` says where."""
    bounds = Bounds(c_y=0.02)
    full = simulate(Full(), "sine", 0.3, bounds=bounds)
    cut = simulate(Full(), "sine", 0.3, bounds=bounds, stop_beyond=1.5)
    assert full.error is None and "left 1.5 times its bound" in cut.error
    n = len(cut["plant.y"])
    assert n < len(full["plant.y"])
    np.testing.assert_array_equal(cut["plant.y"], full["plant.y"][:n])
    over = np.abs(full["plant.y"]) > 1.5 * 0.02
    assert np.argmax(over) == n - 1  # stopped at the first sample beyond
    with pytest.raises(ValueError, match="stop_beyond"):
        simulate(Full(), "sine", 0.1, stop_beyond=1.0)


def test_regions_follow_the_targets_of_the_map() -> None:
    assert actuator.region(0.0, "nothing") == "b" and actuator.region(200.0, "nothing") == "b"
    assert actuator.region(150.0, "nothing") == "outside"
    assert actuator.region(30.0, "half") == "a" and actuator.region(500.0, "double") == "a"
    assert actuator.region(0.0, "truth") == "a"
    assert actuator.region(20.0, "truth") == "outside"


def test_the_declared_model_sets_only_ndo_anc_s_valve() -> None:
    """``half`` halves the real omega in NDO-ANC's rig set and nothing else; the others keep
    their rig sets; ``nothing`` is every default set; an ideal valve's truth is no model."""
    g = actuator.gains_for("ndo_anc", "half", 100.0, 0.5)
    assert g.valve_omega == pytest.approx(math.pi * 100.0) and g.valve_zeta == 0.5
    assert g.replace(valve_omega=0.0, valve_zeta=0.0) == rig_gains("ndo_anc").replace(
        valve_omega=0.0, valve_zeta=0.0
    )
    assert actuator.gains_for("ndo_anc", "truth", 0.0, 0.7).valve_omega == 0.0
    assert actuator.gains_for("pid", "double", 64.0, 0.7) == rig_gains("pid")
    assert actuator.gains_for("ndo_anc", "nothing", 64.0, 0.7).valve_omega == 0.0
    changes = actuator.parse_changes(["valve_omega=0", "valve_spool_input=0"])
    ablated = actuator.gains_for("ndo_anc", "truth", 64.0, 0.7, changes)
    assert ablated.valve_omega == 0.0 and ablated.valve_spool_input == 0
    assert isinstance(ablated.valve_spool_input, int)
    assert actuator.gains_for("pid", "truth", 64.0, 0.7, changes) == rig_gains("pid")
    cases = actuator.cases((0.0, 64.0), (0.5, 1.0), actuator.DECLARED, ["sine"], ["pid"], [1])
    # ideal: nothing, truth (zeta once); 64 Hz: 4 models x 2 dampings
    assert len(cases) == 2 + 8


def test_the_map_command_writes_its_table_figure_and_runs(tmp_path) -> None:
    """A small map through the command: every run is a row, the report has the target
    table, and NDO-ANC with the true valve declared (the rig's 64 Hz) stays inside."""
    out = tmp_path / "map"
    code = main(["compare", "--scenario", "actuator", "--valves", "64", "--zetas", "0.7",
                 "--declared", "truth", "--references", "sine", "--controllers",
                 "ndo_anc,pid", "--test", "3000", "--workers", "1", "--out", str(out)])  # fmt: skip
    assert code == 0
    with (out / "actuator_runs.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["algorithm"], r["declared"], r["region"]) for r in rows] == [
        ("ndo_anc", "truth", "a"),
        ("pid", "truth", "a"),
    ]
    ndo = rows[0]
    assert ndo["inside"] == "True" and float(ndo["worst"]) < 1.0
    assert "The targets, per region" in (out / "actuator_report.md").read_text()
    assert (out / "actuator_map.png").stat().st_size > 10_000


def test_bad_map_input_is_named_before_any_run(tmp_path, capsys) -> None:
    out = str(tmp_path / "m")
    base = ["compare", "--scenario", "actuator", "--out", out]
    assert main([*base, "--valves", "64,fast"]) == 2
    assert "--valves: 'fast' is not a number" in capsys.readouterr().err
    assert main([*base, "--zetas", "0"]) == 2
    assert "zeta 0.0: allowed (0, inf)" in capsys.readouterr().err
    assert main([*base, "--declared", "exact"]) == 2
    assert "'exact' is unknown; allowed: nothing, truth, half, double" in capsys.readouterr().err
    assert main([*base, "--ndo-anc", "rho_9=0"]) == 2
    assert "'rho_9=0': expected NAME=VALUE with NAME a field of NDOANCGains" in (
        capsys.readouterr().err
    )
    assert main([*base, "--ndo-anc", "lag_detect=1.5"]) == 2
    assert "ndo_anc.lag_detect" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # an actuator-only option in the paper's scenario
        main(["compare", "--valves", "64", "--out", out])
    assert not (tmp_path / "m").exists()


# --------------------------------------------------------------------------- the lag mode
def _lag_run(f_real: float, seed: int = 3000, reference: str = "sine", **changes):
    """NDO-ANC's default set (no valve declared) on the map's conditions with a real valve
    of ``f_real`` Hz (0: ideal), zeta 0.7; 1 s, stopped past 1.5x a bound."""
    case = actuator.Case("ndo_anc", reference, seed, f_real, 0.7, "nothing",
                         tuple(changes.items()))  # fmt: skip
    return actuator.simulate_case(case)


def test_the_lag_mode_holds_an_unknown_fast_valve_and_leaves_the_ideal_one_alone() -> None:
    """With nothing declared, a real valve of 200-500 Hz made the default set diverge
    (docs/actuator.md); the lag mode latches within 50 ms and keeps every state inside.
    On the ideal valve it never switches, so the run is the one without it, bit for bit."""
    for f_real in (500.0, 300.0, 200.0):
        run = _lag_run(f_real)
        mode = run["controller.mode"]
        assert run.error is None and max(run.margins().values()) < 1.0, f_real
        assert mode[run["time"] <= 0.05].max() >= 1.0 and mode[-1] >= 1.0, f_real
        if f_real <= 300.0:  # without it these diverge (at 500 Hz on 4 of 24 map runs)
            assert _lag_run(f_real, lag_detect=0.0).error is not None
    ideal, without = _lag_run(0.0), _lag_run(0.0, lag_detect=0.0)
    assert ideal["controller.mode"].max() == 0.0
    np.testing.assert_array_equal(ideal["plant.u"], without["plant.u"])


@pytest.mark.parametrize("reference", ["multisine", "arctan_sine"])
def test_the_lag_mode_over_draws_and_valves(reference: str) -> None:
    """Property over draws, real valves >= 200 Hz: inside and switched."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=6, deadline=None, derandomize=True)
    @given(st.integers(3100, 3999), st.floats(200.0, 800.0))
    def check(seed: int, f_real: float) -> None:
        run = _lag_run(f_real, seed, reference)
        assert run.error is None, (seed, f_real, run.error)
        assert max(run.margins().values()) < 1.0, (seed, f_real)
        assert run["controller.mode"][-1] == 2.0  # the lag mode with its lag bank

    check()


def test_the_lag_bank_holds_an_unknown_slow_valve_and_says_so(controller_kernel) -> None:
    """Nothing declared on a 64 Hz valve: the halved gains alone left a bound on the map
    (up to 1.79x); the lag bank takes over at the latch (mode 2), every state stays
    inside, and the run is the same through the compiled and the Python step."""
    from ehss_fmu.control import kernel

    run = _lag_run(64.0, 3001, "sine")
    assert run.error is None and max(run.margins().values()) < 1.0
    mode, t = run["controller.mode"], run["time"]
    assert mode[t <= 0.003].max() == 0.0 and np.all(mode[t >= 0.01] == 2.0)
    assert kernel.enabled()
    previous = kernel.enabled()
    try:
        kernel.set_enabled(False)
        python = _lag_run(64.0, 3001, "sine")
    finally:
        kernel.set_enabled(previous)
    for name in run.data.dtype.names:
        x, y = run[name], python[name]
        scale = max(float(np.max(np.abs(y))), 1e-300)
        assert np.allclose(x, y, rtol=1e-12, atol=1e-12 * scale), name


def test_the_lag_bank_starts_from_the_runs_own_commands(controller_kernel) -> None:
    """Started at the latch, the bank's models replay the ring of the last 64 commands:
    the spool states of models that followed every command from rest at t = 0, to the
    last bit, in the compiled and the Python step; a copy of the law after the start
    continues alike."""
    import copy
    import pickle

    from ehss_fmu.control import backstepping as bs
    from ehss_fmu.control import kernel

    step, start = bs.Backstepping.step, bs.Backstepping._start_lag_bank
    seen: list = []
    laws: list = []

    def spy_step(self, t, measurements, reference):
        u = step(self, t, measurements, reference)
        if not self.lag_bank:
            seen[-1][1].append(u)  # the law's own commands before the latch step
        return u

    def spy_start(self):
        bank = start(self)
        laws.append(self)
        seen[-1][2].extend((m.xi, m.rate, m.mean) for m in bank.models)
        return bank

    bs.Backstepping.step, bs.Backstepping._start_lag_bank = spy_step, spy_start
    previous = kernel.enabled()
    try:
        for on in (True, False):
            kernel.set_enabled(on)
            seen.append((on, [], []))
            assert _lag_run(100.0, 3002, "multisine").error is None
    finally:
        kernel.set_enabled(previous)
        bs.Backstepping.step, bs.Backstepping._start_lag_bank = step, start
    for _, commands, states in seen:
        assert 1 < len(commands) < bs.LAG_RING and states
        shadow = bs.lag_bank(1e-3, None, 1)
        for u in commands:  # up to the latch step's, which the bank takes itself
            shadow.follow(u)
        assert states == [(m.xi, m.rate, m.mean) for m in shadow.models]
    assert seen[0][2] == seen[-1][2]
    law = laws[0]  # after its run, the bank on
    twins = [copy.deepcopy(law), pickle.loads(pickle.dumps(law))]
    inputs = [(0.001 * math.sin(0.02 * k), 0.0, 1e5 * math.sin(0.1 * k)) for k in range(50)]
    outs = [[c.step(0.0, m, (0.0, 0.0, 0.0, 0.0)) for m in inputs] for c in [law, *twins]]
    assert outs[0] == outs[1] == outs[2]


@pytest.mark.parametrize("f_hz", [200.0, 120.0, 64.0, 30.0])
def test_the_lag_bank_holds_a_tight_velocity_bound_through_its_start(
    controller_kernel, f_hz: float
) -> None:
    """The tuner's stress run (c_v = 0.5 m/s, the plant started 5 mm off the reference)
    on an unknown valve: inside every bound, in the compiled and the Python step alike;
    the step-3 NDO, which read the lag as a disturbance before the latch, is 0 for the
    bank's 10 ms warm-up after it and then runs again. Without the hold v reached
    1.06-1.23 c_v on these valves."""
    from ehss_fmu.control import make_controller
    from ehss_fmu.control.gains import NDOANCGains
    from ehss_fmu.loop import STRESS_BOUNDS, STRESS_OFFSET, STRESS_REFERENCE
    from ehss_fmu.model.params import PAPER_DISTURBANCE, InitialState, ValveParams
    from ehss_fmu.model.plant import PlantModel
    from ehss_fmu.signals import make_reference

    ref = make_reference(STRESS_REFERENCE)
    plant = PlantModel(disturbance=PAPER_DISTURBANCE, valve=ValveParams(2 * math.pi * f_hz, 0.7))
    runs = on_both_steps(lambda: simulate(
        make_controller("ndo_anc", NDOANCGains(), bounds=STRESS_BOUNDS), ref, 0.3,
        plant=plant, initial=InitialState(y_0=ref(0.0)[0] - STRESS_OFFSET),
        bounds=STRESS_BOUNDS,
    ))  # fmt: skip
    for run in runs:
        assert run.error is None and max(run.margins().values()) <= 0.99 + 1e-9, run.margins()
        mode, d3 = np.asarray(run["controller.mode"]), np.asarray(run["controller.Dhat_3"])
        latch = int(np.argmax(mode == 2.0))
        assert 0 < latch < 10 and np.all(d3[latch + 1 : latch + 11] == 0.0)
        assert np.all(d3[latch + 12 : latch + 40] != 0.0)
    np.testing.assert_allclose(runs[0]["plant.y"], runs[1]["plant.y"], rtol=1e-12, atol=0)


def on_both_steps(run: Callable[[], T]) -> list[T]:
    """``run()`` through the compiled controller step, then the pure-Python one; the
    kernel's switch restored."""
    from ehss_fmu.control import kernel

    previous = kernel.enabled()
    out = []
    try:
        for on in (True, False):
            kernel.set_enabled(on)
            out.append(run())
    finally:
        kernel.set_enabled(previous)
    return out


def tight_bound_runs(
    reference: str, seed: int, f_hz: float, bound: str, factor: float
) -> list[tuple[Any, dict[str, float]]]:
    """NDO-ANC with ``bound`` at ``factor`` x what ``reference`` needs on the ideal-valve
    plant ``seed`` (the constraint grid's case), a valve of ``f_hz`` [Hz], zeta 0.7 in the
    plant, compiled and then Python: [(run, max|x|/c per state)] (1 s, Jacobi); every run
    checked to end in the lag bank (mode 2) and the two to agree on every state."""
    import dataclasses

    from ehss_fmu.loop import _bounded_run, paper_plant, reference_needs, tightened
    from ehss_fmu.model.params import ValveParams

    ideal = paper_plant(seed)
    bounds = tightened(reference_needs(reference, ideal, "jacobi", 1.0), bound, factor)
    plant = dataclasses.replace(ideal, valve=ValveParams(2 * math.pi * f_hz, 0.7))
    runs = on_both_steps(lambda: _bounded_run("ndo_anc", reference, plant, "jacobi", bounds, 1.0))
    for run, _ in runs:
        assert run.error is None and run["controller.mode"][-1] == 2.0
    for state in ("plant.y", "plant.v", "plant.p_L"):
        np.testing.assert_allclose(runs[0][0][state], runs[1][0][state], rtol=1e-9)
    return runs


@pytest.mark.parametrize(("f_hz", "reference"), [(300.0, "sine"), (64.0, "multisine")])
def test_the_lag_mode_holds_a_tight_pressure_bound(
    controller_kernel, f_hz: float, reference: str
) -> None:
    """c_p at 1.5x what the reference needs on the ideal-valve plant with an unknown valve
    in the plant: p_L stays inside, compiled and Python alike. With the pressure barrier's
    correction on the last miss alone (not the minmod of the last two) p_L grew to 14x
    (300 Hz, sine) and 11x (64 Hz, multisine) c_p."""
    for _, margins in tight_bound_runs(reference, 0, f_hz, "c_p", 1.5):
        assert margins["p_L"] <= 0.99, margins


@pytest.mark.parametrize(("f_hz", "seed"), [(120.0, 1), (300.0, 1), (64.0, 0)])
def test_the_lag_mode_holds_a_tight_velocity_bound(
    controller_kernel, f_hz: float, seed: int
) -> None:
    """c_v at 1.05x what ``sine`` needs on the ideal-valve plant with an unknown valve in the
    plant: v stays inside, compiled and Python alike. With the velocity barrier at its full
    rate in the lag mode v cycled at about 112 Hz to 1.19 (120 Hz), 1.07 (300 Hz) and 1.06
    (64 Hz) of c_v while the velocity demand saturated."""
    for _, margins in tight_bound_runs("sine", seed, f_hz, "c_v", 1.05):
        assert margins["v"] <= 0.99, margins


@pytest.mark.parametrize("f_hz", [30.0, 45.0])
def test_the_lag_bank_caps_its_lead_where_the_input_bound_is_tight(
    controller_kernel, f_hz: float
) -> None:
    """All four bounds at 3x what ``sine`` needs on the ideal-valve plant with a slow valve
    in the plant: every state stays inside, compiled and Python alike. With the slow
    models' full lead (k_r 17-32) the command clipped into +-c_u bang-bang and p_L
    limit-cycled at 4.4x (30 Hz) and 3.7x (45 Hz) c_p."""
    for _, margins in tight_bound_runs("sine", 0, f_hz, "all", 3.0):
        assert max(margins.values()) <= 0.99, margins


@pytest.mark.parametrize(("f_hz", "seen"), [(300.0, ""), (64.0, "about 60 Hz")])
def test_the_lag_mode_through_the_fmus_warns_and_shows_mode_2(
    fmu_dir, monkeypatch, f_hz: float, seen: str
) -> None:
    """A 300 or 64 Hz valve in the plant FMU, nothing declared: the controller FMU warns of
    the lag mode at the latch (what it saw, the parameter to check), then once, 60 ms
    later, which valve its bank acts as; its ``mode`` output is 2 from the latch on, every
    state stays inside; the shim's compiled step hands the switching step to Python and
    gives the same run as Python alone."""
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    overrides = {"plant.valve_omega": 2.0 * math.pi * f_hz, "plant.valve_zeta": 0.7,
                 "controller.reference": "sine"}  # fmt: skip
    runs = {}
    for off in ("", "1"):
        monkeypatch.setenv(NO_COMPILED_STEP, off)
        runs[off] = run_ssp(fmu_dir / "ehss.ssp", overrides=overrides, stop_time=0.3)
    run = runs[""]
    assert run.error is None and max(run.margins(Bounds().as_tuple()).values()) < 1.0
    mode, t = run["controller.mode"], run["time"]
    assert mode[t <= 0.003].max() == 0.0 and np.all(mode[t >= 0.01] == 2.0)
    warnings = [m for (name, status, m) in run.log if name == "controller" and status == 1]
    assert len(warnings) == 2, warnings  # the lag mode's, then the lag bank's
    assert "lag mode" in warnings[0] and "ndo_anc.valve_omega" in warnings[0]
    assert "at t = 0.00" in warnings[0] and "no valve declared" in warnings[0]
    assert f"valve of {seen}" in warnings[1] and "output mode = 2" in warnings[1]
    assert "ndo_anc.valve_omega" in warnings[1] and "at t = 0.06" in warnings[1]
    for name in run.data.dtype.names:
        np.testing.assert_array_equal(run[name], runs["1"][name], err_msg=name)


@pytest.mark.parametrize("reference", ["sine", "arctan_sine"])
def test_the_lag_bank_over_draws_and_slow_valves(reference: str) -> None:
    """Property over draws the map does not use, real valves of 30-190 Hz and dampings
    0.5-1.0 with nothing declared: never diverged, inside every bound, the lag mode on."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=6, deadline=None, derandomize=True)
    @given(st.integers(3100, 3999), st.floats(30.0, 190.0), st.floats(0.5, 1.0))
    def check(seed: int, f_real: float, zeta: float) -> None:
        case = actuator.Case("ndo_anc", reference, seed, f_real, zeta, "nothing")
        run = actuator.simulate_case(case)
        assert run.error is None, (case, run.error)
        assert max(run.margins().values()) < 1.0, (case, run.margins())
        assert run["controller.mode"][-1] in (1.0, 2.0)

    check()


@pytest.mark.parametrize(("f_real", "zeta"), [(500.0, 0.7), (300.0, 1.0), (200.0, 0.5)])
def test_the_lag_modes_reference_correction_beats_smc_on_arctan_sine(f_real, zeta) -> None:
    """On draws the map does not use (3900-3905), nothing declared on a 200-500 Hz valve:
    NDO-ANC, its lag mode correcting the reference by c r'', has a lower median mean error
    than SMC on the steep ``arctan_sine`` (where the halved gains alone were behind it) and
    is lower on most single draws, inside every bound; c stays at its start for 0.1 s
    after the latch and inside its range."""
    from ehss_fmu.control import backstepping as bs

    seeds = range(3900, 3906)
    rows = {
        alg: [
            actuator.run_case(actuator.Case(alg, "arctan_sine", s, f_real, zeta, "nothing"))
            for s in seeds
        ]
        for alg in ("ndo_anc", "smc")
    }
    assert all(not r["diverged"] and r["worst"] < 1.0 for r in rows["ndo_anc"])
    ours, smc = ([r["mu_e"] for r in rows[a]] for a in ("ndo_anc", "smc"))
    assert np.median(ours) < np.median(smc), (ours, smc)
    assert sum(a < b for a, b in zip(ours, smc, strict=True)) >= 4, (ours, smc)
    step = bs.Backstepping._lag_reference
    seen: list = []

    def spy(self, y, reference):
        out = step(self, y, reference)
        seen.append((self._ff_samples * self.h, self._ff_c))
        return out

    bs.Backstepping._lag_reference = spy
    try:
        assert _lag_run(300.0, 3003, "arctan_sine").error is None
    finally:
        bs.Backstepping._lag_reference = step
    lo, hi = bs.LAG_FF_RANGE
    assert all(c == bs.LAG_FF_START for t, c in seen if t <= bs.LAG_FF_DELAY + 1e-12)
    assert all(lo <= c <= hi for _, c in seen) and seen[-1][1] != bs.LAG_FF_START
