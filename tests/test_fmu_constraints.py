"""Constraints through the FMUs (1 ms Jacobi and Gauss-Seidel, +-10 % plant with
disturbances): tight bounds hold, an infeasible one is warned about once, bad bounds
and an initial state outside them are fmi2Error naming the value."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from conftest import uncertain_plant

from ehss_fmu.control import make_controller
from ehss_fmu.control.gains import Bounds, NDOANCGains
from ehss_fmu.cosim.master import MasterError, run_ssp
from ehss_fmu.fmi import ssp
from ehss_fmu.loop import reference_needs, simulate, tightened
from ehss_fmu.metrics import limit_cycle_index

ROOT = Path(__file__).resolve().parents[1]
PLANT = [("plant", ROOT / "ssp" / "plant_uncertain.ssv")]


def test_tight_position_bound_holds_through_the_fmus(fmu_dir: Path) -> None:
    """arctan_sine with c_y 5 % above its peak (the issue's 1.34 c_y case): inside, and
    the FMU system equals the core loop."""
    c_y = 1.05 * 0.04712
    result = run_ssp(fmu_dir / "ehss.ssp", PLANT, {"controller.c_y": c_y}, stop_time=0.6)
    assert result.error is None
    assert np.max(np.abs(result["plant.y"])) < c_y
    core = simulate(
        "ndo_anc",
        "arctan_sine",
        0.6,
        plant=uncertain_plant(ssp.UNCERTAIN_SEED),
        bounds=Bounds(c_y=c_y),
    )
    scale = np.max(np.abs(core.y))
    assert np.max(np.abs(result["plant.y"] - core.y)) <= 1e-9 * scale


def test_tight_velocity_bound_holds_gauss_seidel(fmu_dir: Path) -> None:
    """sine with c_v 5 % above its peak velocity (the issue's 2.8 c_v case)."""
    c_v = 1.05 * 0.06 * 2.0 * np.pi
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        PLANT,
        {"controller.reference": "sine", "controller.c_v": c_v, "controller.sample_delay": 0},
        stop_time=0.6,
        order="gauss_seidel",
        sequence=["controller", "plant"],
    )
    assert result.error is None
    assert np.max(np.abs(result["plant.v"])) < c_v


def _fmus_equal_core(fmu_dir: Path, reference: str, start: dict, gains, plant, bounds=None):
    """The FMU system's run (0.6 s, Jacobi) with ``start``, after checking that its command
    equals the core loop's with ``gains`` on ``plant`` to 1e-9."""
    start = {"controller.reference": reference, **start}
    result = run_ssp(fmu_dir / "ehss.ssp", PLANT, start, stop_time=0.6)
    assert result.error is None
    c = make_controller("ndo_anc", gains=gains, bounds=bounds or Bounds(), sample_delay=1)
    core = simulate(c, reference, 0.6, plant=plant)
    assert np.max(np.abs(result["plant.u"] - core.u)) <= 1e-9 * np.max(np.abs(core.u))
    return result


def test_the_pressure_barriers_lead_is_an_fmu_parameter(fmu_dir: Path) -> None:
    """``controller.ndo_anc.curvature`` reaches the law: `sine` with c_p 5 % above its
    need, through the FMUs with the default lead and with none, each equal to the core
    loop with the same gains, and the two commands differ (by 0.10 V, measured)."""
    plant = uncertain_plant(ssp.UNCERTAIN_SEED)
    bounds = tightened(reference_needs("sine", plant, "jacobi", 0.6), "c_p", 1.05)
    commands = []
    for curvature in (NDOANCGains().curvature, 0.0):
        start = {"controller.c_p": bounds.c_p, "controller.ndo_anc.curvature": curvature}
        gains = NDOANCGains().replace(curvature=curvature)
        result = _fmus_equal_core(fmu_dir, "sine", start, gains, plant, bounds)
        assert np.max(np.abs(result["plant.p_L"])) < bounds.c_p
        commands.append(result["plant.u"])
    assert np.max(np.abs(commands[0] - commands[1])) > 1e-3


def test_the_valve_gain_band_is_an_fmu_parameter(fmu_dir: Path) -> None:
    """The uncertain plant with its valve 1.3x stronger (``plant.k_v``), `multisine`,
    default bounds: through the FMUs with the default ``controller.ndo_anc.valve_gain_prior``
    p_L follows smoothly and ``controller.r_hat`` reads the gain (1.33, measured); with 0
    the pressure loop limit-cycles (index 1.37) and r_hat stays 1. Each run equals the
    core loop with the same gains."""
    plant = uncertain_plant(ssp.UNCERTAIN_SEED)
    plant = replace(plant, params=replace(plant.params, k_v=1.3 * plant.params.k_v))
    runs = {}
    for prior in (NDOANCGains().valve_gain_prior, 0.0):
        start = {"controller.ndo_anc.valve_gain_prior": prior, "plant.k_v": plant.params.k_v}
        gains = NDOANCGains(valve_gain_prior=prior)
        runs[prior] = _fmus_equal_core(fmu_dir, "multisine", start, gains, plant)
    on, off = runs[NDOANCGains().valve_gain_prior], runs[0.0]
    steady = on["time"] >= 0.3
    assert limit_cycle_index(on["plant.p_L"][steady]) < 0.05
    assert limit_cycle_index(off["plant.p_L"][steady]) > 0.5
    assert 1.2 < on["controller.r_hat"][-1] < 1.45
    assert np.all(off["controller.r_hat"] == 1.0)


def test_infeasible_bound_is_warned_once_and_held(fmu_dir: Path) -> None:
    c_y = 0.85 * 0.06
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        PLANT,
        {"controller.reference": "sine", "controller.c_y": c_y},
        stop_time=0.6,
    )
    assert result.error is None
    assert np.max(np.abs(result["plant.y"])) < c_y
    warnings = [m for (name, status, m) in result.log if name == "controller" and status == 1]
    assert len(warnings) == 1, warnings
    assert "bound c_y" in warnings[0] and "at t = " in warnings[0]


def test_slack_bounds_warn_nothing(fmu_dir: Path) -> None:
    result = run_ssp(fmu_dir / "ehss.ssp", PLANT, stop_time=0.3)
    assert result.error is None
    assert not [m for (_, status, m) in result.log if status == 1]


def test_bound_input_overrides_the_parameter(fmu_dir: Path) -> None:
    """A bound input (what a master connects for a time-varying bound) > 0 replaces the
    parameter: the same run as the core with that bound."""
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        PLANT,
        {"controller.reference": "sine", "controller.c_y_t": 0.05, "controller.c_y_lo_t": 0.04},
        stop_time=0.4,
    )
    assert result.error is None
    y = result["plant.y"]
    assert y.max() < 0.05 and y.min() > -0.04
    bounds = Bounds(c_y=0.05, c_y_lo=0.04)
    core = simulate(
        make_controller("ndo_anc", bounds=bounds),
        "sine",
        0.4,
        plant=uncertain_plant(ssp.UNCERTAIN_SEED),
        bounds=bounds,
    )
    assert np.max(np.abs(y - core.y)) <= 1e-9 * np.max(np.abs(core.y))


def _failure(fmu_dir: Path, overrides: dict) -> str:
    """The FMU's error message for a run with ``overrides`` (raised or in the result)."""
    try:
        result = run_ssp(fmu_dir / "ehss.ssp", PLANT, overrides, stop_time=0.01)
    except MasterError as exc:
        return str(exc)
    assert result.error is not None
    return result.error


def test_bad_bounds_are_fmi2error_naming_the_value(fmu_dir: Path) -> None:
    cases = {
        "controller.c_y": (-0.1, "c_y = -0.1"),
        "controller.c_p_lo": (-1.0, "c_p_lo = -1.0"),
        "controller.c_u_t": (-2.0, "input c_u_t = -2.0 V"),
    }
    for name, (value, message) in cases.items():
        error = _failure(fmu_dir, {name: value})
        assert message in error and "allowed range" in error, error
    error = _failure(fmu_dir, {"controller.c_y": 0.01, "plant.y_0": 0.02})
    assert "measured y = 0.02 m" in error and "y_0" in error and "(-0.01, 0.01)" in error
