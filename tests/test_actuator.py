"""The actuator map (``ehss compare --scenario actuator``) and the loop's early stop."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from ehss_fmu.cli import main
from ehss_fmu.control.base import Controller
from ehss_fmu.control.gains import Bounds, rig_gains
from ehss_fmu.loop import simulate
from ehss_fmu.study import actuator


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
        assert mode[run["time"] <= 0.05].max() == 1.0 and mode[-1] == 1.0, f_real
        if f_real <= 300.0:  # without it these diverge (at 500 Hz on 4 of 24 map runs)
            assert _lag_run(f_real, lag_detect=0.0).error is not None
    ideal, without = _lag_run(0.0), _lag_run(0.0, lag_detect=0.0)
    assert ideal["controller.mode"].max() == 0.0
    np.testing.assert_array_equal(ideal["plant.u"], without["plant.u"])


@pytest.mark.parametrize("reference", ["multisine", "arctan_sine"])
def test_the_lag_mode_over_draws_and_valves(reference: str) -> None:
    """Property over draws, real valves >= 200 Hz and dampings: inside and switched."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=6, deadline=None, derandomize=True)
    @given(st.integers(3100, 3999), st.floats(200.0, 800.0))
    def check(seed: int, f_real: float) -> None:
        run = _lag_run(f_real, seed, reference)
        assert run.error is None, (seed, f_real, run.error)
        assert max(run.margins().values()) < 1.0, (seed, f_real)
        assert run["controller.mode"][-1] == 1.0

    check()


def test_the_lag_mode_through_the_fmus_warns_once_and_shows_in_the_output(
    fmu_dir, monkeypatch
) -> None:
    """A 300 Hz valve in the plant FMU, nothing declared: the controller FMU says once,
    with fmi2Warning, what it saw and which parameter to check, its ``mode`` output turns
    1, every state stays inside; the shim's compiled step hands the switching step to
    Python and gives the same run as Python alone."""
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    overrides = {"plant.valve_omega": 2.0 * math.pi * 300.0, "plant.valve_zeta": 0.7,
                 "controller.reference": "sine"}  # fmt: skip
    runs = {}
    for off in ("", "1"):
        monkeypatch.setenv(NO_COMPILED_STEP, off)
        runs[off] = run_ssp(fmu_dir / "ehss.ssp", overrides=overrides, stop_time=0.5)
    run = runs[""]
    assert run.error is None and max(run.margins(Bounds().as_tuple()).values()) < 1.0
    mode = run["controller.mode"]
    assert mode[run["time"] <= 0.05].max() == 1.0 and mode[-1] == 1.0
    warnings = [m for (name, status, m) in run.log if name == "controller" and status == 1]
    assert len(warnings) == 1, warnings
    assert "lag mode" in warnings[0] and "ndo_anc.valve_omega" in warnings[0]
    assert "at t = 0.00" in warnings[0] and "declared valve: none" in warnings[0]
    for name in run.data.dtype.names:
        np.testing.assert_array_equal(run[name], runs["1"][name], err_msg=name)
