"""The virtual rig's plant: servo-valve spool dynamics, Stribeck friction, sensors.

Against independent solutions: the analytic second-order step response, scipy's Radau,
the friction law written out here, the statistics of the noise; the compiled step
against the Python one; the rig's FMUs against the in-process loop.
"""

from __future__ import annotations

import copy
import math
import random
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_plant import rich_input

from ehss_fmu.control import make_controller
from ehss_fmu.control.gains import rig_gains
from ehss_fmu.loop import simulate
from ehss_fmu.model import kernel
from ehss_fmu.model.hydraulics import load_flow
from ehss_fmu.model.params import (
    PAPER_DISTURBANCE,
    RIG_DISTURBANCE,
    RIG_SENSORS,
    RIG_VALVE,
    DisturbanceParams,
    InitialState,
    SensorParams,
    ValveParams,
)
from ehss_fmu.model.plant import Plant, PlantModel, make_advance, paper_plant, rhs, rig_plant
from ehss_fmu.model.plant import valve_opening as ideal_opening
from ehss_fmu.model.sensors import Sensors, quantise

H = 1e-3


def analytic_step(t: np.ndarray, target: float, omega: float, zeta: float) -> np.ndarray:
    """x(t) of x'' = omega^2 (target - x) - 2 zeta omega x' from rest at 0."""
    if zeta < 1.0:
        wd = omega * math.sqrt(1.0 - zeta * zeta)
        decay = np.exp(-zeta * omega * t)
        return target * (1.0 - decay * (np.cos(wd * t) + zeta * omega / wd * np.sin(wd * t)))
    if zeta == 1.0:
        return target * (1.0 - np.exp(-omega * t) * (1.0 + omega * t))
    r = math.sqrt(zeta * zeta - 1.0)
    s1, s2 = -omega * (zeta - r), -omega * (zeta + r)
    return target * (1.0 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))


@pytest.mark.parametrize(("f_hz", "zeta"), [(64.4, 0.7), (200.0, 0.2), (100.0, 1.0), (80.0, 2.5)])
@pytest.mark.parametrize("compiled", [False, True])
def test_spool_step_response_is_the_analytic_second_order_one(
    f_hz: float, zeta: float, compiled: bool
) -> None:
    """A step of u from rest: x_v follows the analytic response (the cylinder moves, the
    spool does not feel it), underdamped, critically damped and overdamped."""
    if compiled and not kernel.available():
        pytest.skip("the plant kernel is not built")
    omega = 2 * math.pi * f_hz
    model = PlantModel(disturbance=PAPER_DISTURBANCE, valve=ValveParams(omega, zeta))
    object.__setattr__(model, "_advance", make_advance(model, compiled))
    plant = Plant(model)
    u = 4.0
    xs = [plant.spool[0]]
    for k in range(60):
        plant.step(k * H, H, u)
        xs.append(plant.spool[0])
    t = np.arange(61) * H
    target = model.params.k_v * u
    expected = analytic_step(t, target, omega, zeta)
    assert np.max(np.abs(np.array(xs) - expected)) < 1e-9 * target
    if zeta < 1.0:  # it overshoots by exp(-zeta pi / sqrt(1 - zeta^2)), within the samples
        over = max(xs) / target - 1.0
        assert 0.0 < over <= math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta)) + 1e-9
    else:
        assert max(xs) <= target * (1 + 1e-12)


def test_ports_saturate_at_the_rated_opening() -> None:
    """A saturated command on a ringing spool: the spool overshoots k_v u_max, the flow
    stays that of the rated opening."""
    model = PlantModel(valve=ValveParams(2 * math.pi * 100, 0.3))
    plant = Plant(model)
    x_max = model.params.k_v * model.params.u_max
    beyond = 0
    for k in range(30):
        plant.step(k * H, H, 25.0)
        x_v, q = plant.flow(25.0)
        opening = min(x_v, x_max)
        assert q == load_flow(opening, plant.state[2], model.params, model.solver.dp_reg)
        beyond += x_v > x_max
    assert beyond > 0


def test_ideal_valve_is_the_default_and_the_spool_stays_idle() -> None:
    """valve_omega = 0: the state stays three values, x_v is k_v sat(u)."""
    model = PlantModel()
    assert not model.has_valve and model.valve == ValveParams()
    plant = Plant(model)
    plant.step(0.0, H, 3.0)
    assert len(plant.state) == 3 and plant.spool == (0.0, 0.0)
    assert plant.flow(3.0)[0] == ideal_opening(3.0, model.params)


def test_a_fast_valve_converges_to_the_ideal_one() -> None:
    """The spool's lag 2 zeta / omega vanishes with omega: the trajectory's distance to
    the ideal valve's falls about in proportion."""
    ideal = Plant(PlantModel())
    fast = {w: Plant(PlantModel(valve=ValveParams(w, 0.7))) for w in (2e3, 8e3)}
    dist = dict.fromkeys(fast, 0.0)
    for k in range(200):
        u = rich_input(k * H)
        ideal.step(k * H, H, u)
        for w, plant in fast.items():
            plant.step(k * H, H, u)
            dist[w] = max(dist[w], abs(plant.state[0] - ideal.state[0]))
    ratio = dist[2e3] / dist[8e3]
    assert 2.5 < ratio < 6.0, ratio


def radau_valve(model: PlantModel, commands, x0: np.ndarray) -> np.ndarray:
    """The 5-state plant (with the spool) held at each command, by scipy's Radau."""
    g = model.rhs_valve
    states = [np.asarray(x0, dtype=float)]
    for k, u in enumerate(commands):
        x_cmd = ideal_opening(float(u), model.params)
        sol = solve_ivp(
            lambda tt, x, x_cmd=x_cmd: g(tt, *x, x_cmd, 0.0),
            (k * H, (k + 1) * H),
            states[-1],
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-2, 1e-14, 1e-11],
        )
        assert sol.success
        states.append(sol.y[:, -1])
    return np.array(states)


@pytest.mark.parametrize(
    ("valve", "disturbance", "steps"),
    [
        (RIG_VALVE, RIG_DISTURBANCE, 400),
        (ValveParams(2 * math.pi * 1000, 0.5), DisturbanceParams(), 240),
        (ValveParams(2 * math.pi * 150, 1.8), PAPER_DISTURBANCE, 400),
    ],
)
def test_valve_plant_matches_radau(
    valve: ValveParams, disturbance: DisturbanceParams, steps: int
) -> None:
    """Rich commands (pulses past saturation, many spool reversals): every state within
    1e-6 of its range of Radau's (the step is split where the spool crosses a kink)."""
    model = PlantModel(disturbance=disturbance, valve=valve)
    plant = Plant(model, InitialState(y_0=0.01))
    ours = [plant.state + plant.spool]
    commands = [rich_input(k * H) for k in range(steps)]  # both pulses past saturation
    for k, u in enumerate(commands):
        plant.step(k * H, H, u)
        ours.append(plant.state + plant.spool)
    theirs = radau_valve(model, commands, np.array(ours[0]))
    span = theirs.max(axis=0) - theirs.min(axis=0)
    rel = np.max(np.abs(np.array(ours) - theirs), axis=0) / span
    assert np.all(rel < 1e-6), f"max error / range (y, v, p_L, x_v, w_v): {rel}"


def test_rig_closed_loop_plant_matches_radau() -> None:
    """NDO-ANC with its rig gains on the rig (valve, Stribeck, noisy sensors): the plant's
    trajectory equals Radau's driven by the same commands."""
    model = rig_plant(1)
    ctrl = make_controller("ndo_anc", rig_gains("ndo_anc"), velocity_source="estimated")
    run = simulate(ctrl, "sine", 0.3, plant=model, sensors=RIG_SENSORS)
    assert run.error is None
    ours = np.column_stack([run["plant.y"], run["plant.v"], run["plant.p_L"]])
    theirs = radau_valve(model, run["plant.u"][:-1], np.r_[ours[0], 0.0, 0.0])[:, :3]
    span = theirs.max(axis=0) - theirs.min(axis=0)
    rel = np.max(np.abs(ours - theirs), axis=0) / span
    assert np.all(rel < 1e-6), f"max error / range (y, v, p_L): {rel}"


def test_stribeck_friction_is_the_documented_law() -> None:
    """dv/dt loses (F_c + F_st exp(-(v/v_st)^2)) tanh(v/v_s) / m; F_st = 0 is the tanh law."""
    base = DisturbanceParams(F_c=50.0, v_s=0.01)
    plain, stribeck = (
        PlantModel(disturbance=base),
        PlantModel(disturbance=base.replace(F_st=30.0, v_st=0.02)),
    )
    none = PlantModel()
    m = plain.params.m
    forces = []
    for v in np.linspace(-0.2, 0.2, 81):
        free = rhs(0.0, 0.0, v, 1e5, 1e-4, 0.0, none)[1]
        f_plain = (free - rhs(0.0, 0.0, v, 1e5, 1e-4, 0.0, plain)[1]) * m
        f_str = (free - rhs(0.0, 0.0, v, 1e5, 1e-4, 0.0, stribeck)[1]) * m
        assert f_plain == pytest.approx(50.0 * math.tanh(v / 0.01), rel=1e-9, abs=1e-9)
        law = (50.0 + 30.0 * math.exp(-((v / 0.02) ** 2))) * math.tanh(v / 0.01)
        assert f_str == pytest.approx(law, rel=1e-9, abs=1e-9)
        forces.append(f_str)
    # The breakaway peak lies above F_c and the force falls back towards F_c.
    assert 60.0 < max(forces) < 80.0 and abs(forces[-1] - 50.0) < 0.1


def test_compiled_step_agrees_with_python_on_the_new_options() -> None:
    """Random states, steps and commands: the C step equals the Python one (bit for bit
    where libm agrees; 1e-12 relative asserted) with the spool and Stribeck friction."""
    if not kernel.available():
        pytest.skip("the plant kernel is not built")
    rng = random.Random(11)
    stribeck = PAPER_DISTURBANCE.replace(F_st=30.0, v_st=0.005)
    models = [
        PlantModel(disturbance=stribeck),
        PlantModel(valve=RIG_VALVE),
        PlantModel(disturbance=stribeck, valve=ValveParams(2 * math.pi * 300, 0.3)),
        PlantModel(paper_plant(3).params, stribeck, valve=ValveParams(500.0, 1.0)),
        PlantModel(disturbance=stribeck, valve=ValveParams(900.0, 2.0)),
    ]
    identical = 0
    for model in models:
        fast, slow = make_advance(model, compiled=True), make_advance(model, compiled=False)
        span = model.params.p_s - model.params.p_r
        x_max = model.params.k_v * model.params.u_max
        for _ in range(150):
            state = (rng.uniform(-0.1, 0.1), rng.uniform(-1, 1), rng.uniform(-1.2, 1.2) * span)
            if model.has_valve:
                w = model.valve.valve_omega
                state += (rng.uniform(-1.1, 1.1) * x_max, rng.uniform(-1, 1) * x_max * w)
            args = (rng.uniform(0, 3), state, rng.choice([1e-3, 5e-3, 2e-4]))
            u, F_ext, n = rng.uniform(-12, 12), rng.uniform(-500, 500), rng.choice([None, 1, 3])
            a, b = fast(*args, u, F_ext, n), slow(*args, u, F_ext, n)
            assert np.allclose(a, b, rtol=1e-12, atol=0.0), (args, u, F_ext, n)
            identical += a == b
    assert identical > 0.9 * 5 * 150


# ------------------------------------------------------------------------- sensors
def draws(params: SensorParams, n: int, y: float = 0.01, p_L: float = 2e6) -> np.ndarray:
    s = Sensors(params)
    return np.array([s.measure(y, p_L) for _ in range(n)])


def test_default_sensors_measure_exactly() -> None:
    s = Sensors()
    for y, p in ((0.0123456789, 3.3e6), (-1e-9, -7.0), (0.2, 0.0)):
        assert s.measure(y, p) == (y, p)


def test_noise_is_seeded_reproducible_and_restarts() -> None:
    params = SensorParams(noise_y=1e-4, noise_p=5e4, seed=7)
    a, b = draws(params, 500), draws(params, 500)
    assert np.array_equal(a, b)
    other = draws(params.replace(seed=8), 500)
    assert not np.any(other[:, 0] == a[:, 0])
    s = Sensors(params)
    first = [s.measure(0.0, 0.0) for _ in range(50)]
    saved = copy.deepcopy(s)  # what the FMU state keeps
    later = [s.measure(0.0, 0.0) for _ in range(50)]
    assert [saved.measure(0.0, 0.0) for _ in range(50)] == later
    s.reset()
    assert [s.measure(0.0, 0.0) for _ in range(50)] == first
    # Either sequence depends on the seed alone, not on whether the other noise is on.
    only_y = draws(params.replace(noise_p=0.0), 500)
    assert np.array_equal(only_y[:, 0], a[:, 0]) and np.all(only_y[:, 1] == 2e6)


def test_noise_statistics() -> None:
    """Mean and standard deviation of 40000 samples within their sampling bounds."""
    n = 40000
    d = draws(SensorParams(noise_y=2e-5, noise_p=3e4, seed=3), n, y=0.0, p_L=0.0)
    for column, sigma in ((0, 2e-5), (1, 3e4)):
        x = d[:, column]
        assert abs(x.mean()) < 4.0 * sigma / math.sqrt(n)
        assert abs(x.std(ddof=1) / sigma - 1.0) < 4.0 / math.sqrt(2 * n)
        assert abs(np.corrcoef(x[:-1], x[1:])[0, 1]) < 4.0 / math.sqrt(n)  # white


def test_quantisation_gives_multiples_of_the_resolution() -> None:
    params = SensorParams(noise_y=3e-6, noise_p=1e3, resolution_y=2e-6, resolution_p=6.1e3)
    rng = np.random.default_rng(1)
    s = Sensors(params)
    for y, p in zip(rng.uniform(-0.1, 0.1, 2000), rng.uniform(-2e7, 2e7, 2000), strict=True):
        y_m, p_m = s.measure(float(y), float(p))
        for value, r, true, sigma in ((y_m, 2e-6, y, 3e-6), (p_m, 6.1e3, p, 1e3)):
            k = value / r
            assert abs(k - round(k)) < 1e-6
            assert abs(value - true) <= r / 2 + 6 * sigma
    assert quantise(0.3e-6, 2e-6) == 0.0 and quantise(1.1e-6, 2e-6) == 2e-6
    assert quantise(-1.1e-6, 2e-6) == -2e-6 and quantise(0.123, 0.0) == 0.123


def test_bad_sensor_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="noise_y = -1"):
        Sensors(SensorParams(noise_y=-1.0))
    with pytest.raises(ValueError, match=r"seed = 1\.5 is not an integer"):
        Sensors(SensorParams(seed=1.5))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="valve_zeta = 0"):
        Plant(PlantModel(valve=ValveParams(100.0, 0.0)))


# ------------------------------------------------------------------------- the loop
def test_loop_with_silent_sensors_is_the_ideal_loop() -> None:
    ideal = simulate("ndo_anc", "sine", 0.2, plant=paper_plant(0))
    silent = simulate("ndo_anc", "sine", 0.2, plant=paper_plant(0), sensors=SensorParams())
    for name in ("plant.y", "plant.v", "plant.p_L", "plant.u"):
        assert np.array_equal(ideal[name], silent[name]), name
    assert np.array_equal(silent["plant.y_m"], silent["plant.y"])


def test_loop_feeds_the_controller_the_measurements() -> None:
    """With noise the controller's command changes, the run is reproducible per seed, and
    the recorded y_m - y has the sensor's statistics (quantised to its resolution)."""
    sensors = SensorParams(noise_y=2e-5, noise_p=2e4, resolution_y=1e-6, seed=5)
    a = simulate("pid", "sine", 0.5, plant=paper_plant(0), sensors=sensors)
    b = simulate("pid", "sine", 0.5, plant=paper_plant(0), sensors=sensors)
    c = simulate("pid", "sine", 0.5, plant=paper_plant(0), sensors=sensors.replace(seed=6))
    ideal = simulate("pid", "sine", 0.5, plant=paper_plant(0))
    assert np.array_equal(a["plant.u"], b["plant.u"])
    assert not np.array_equal(a["plant.u"], c["plant.u"])
    assert not np.array_equal(a["plant.u"], ideal["plant.u"])
    err = a["plant.y_m"] - a["plant.y"]
    assert abs(err.std() / 2e-5 - 1.0) < 0.15
    k = a["plant.y_m"] / 1e-6
    assert np.max(np.abs(k - np.round(k))) < 1e-6


# ------------------------------------------------------------------------- the FMUs


@pytest.mark.fmu
def test_rig_ssp_equals_the_core_rig_loop(fmu_dir: Path) -> None:
    """The rig's SSP (y_m -> y, p_L_m -> p_L, plant_rig.ssv, the NDO-ANC rig gains with the
    estimated velocity): the FMU pair's run equals the in-process loop with the same plant,
    valve, sensor noise sequence and controller."""
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.fmi import ssp

    result = run_ssp(
        fmu_dir / "ehss_rig.ssp", overrides={"controller.reference": "multisine"}, stop_time=0.3
    )
    assert result.error is None
    plant = rig_plant(ssp.UNCERTAIN_SEED)
    ctrl = make_controller("ndo_anc", rig_gains("ndo_anc"), velocity_source="estimated")
    core = simulate(ctrl, "multisine", 0.3, plant=plant, sensors=RIG_SENSORS)
    for name in ("plant.y", "plant.p_L", "plant.y_m", "plant.p_L_m", "plant.u"):
        a, b = result[name], core[name]
        assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b)), name
    assert not np.array_equal(result["plant.y_m"], result["plant.y"])  # the sensor is on


@pytest.mark.fmu
def test_plant_fmu_state_carries_the_noise_generator(fmu_dir: Path) -> None:
    """fmi2Get/SetFMUstate replay the same noise (and spool), reset restarts it, another
    seed gives another sequence."""
    from test_fmu_state import Unit

    unit = Unit(fmu_dir / "plant.fmu", "rig_plant", {})
    start = {"noise_y": 1e-4, "noise_p": 1e4, "seed": 3, "valve_omega": 405.0}

    def run(k0: int, k1: int) -> np.ndarray:
        rows = []
        for k in range(k0, k1):
            unit.set(u=2.0 * math.sin(20.0 * k * H))
            unit.fmu.doStep(k * H, H)
            rows.append(unit.get("y", "y_m", "p_L_m", "x_v"))
        return np.array(rows)

    unit.init(**start)
    first = run(0, 50)
    state = unit.fmu.getFMUstate()
    tail = run(50, 100)
    unit.fmu.setFMUstate(state)
    assert np.array_equal(run(50, 100), tail)
    unit.fmu.freeFMUstate(state)
    noise = first[:, 1] - first[:, 0]
    assert 0.5e-4 < noise.std() < 2e-4
    unit.fmu.reset()
    unit.init(**start)
    assert np.array_equal(run(0, 50), first)
    unit.fmu.reset()
    unit.init(**{**start, "seed": 4})
    again = run(0, 50)
    assert np.array_equal(again[:, 0], first[:, 0]) and not np.array_equal(again, first)
    unit.fmu.terminate()
    unit.fmu.freeInstance()


@pytest.mark.fmu
def test_fmpy_simulates_the_plant_fmu_with_valve_and_noise(fmu_dir: Path) -> None:
    from fmpy import simulate_fmu

    res = simulate_fmu(
        str(fmu_dir / "plant.fmu"),
        stop_time=0.1,
        output_interval=H,
        start_values={"u": 1.0, "valve_omega": 405.0, "noise_y": 1e-5, "resolution_y": 2e-6},
        output=["y", "y_m", "x_v"],
    )
    y, y_m, x_v = res["y"], res["y_m"], res["x_v"]
    assert y[-1] > 0.001  # the valve opened: the piston moves
    target = 1.5e-4  # k_v u
    assert 0.0 < x_v[5] < target < x_v[-1] * 1.05  # the spool lags, then arrives
    k = y_m / 2e-6
    assert np.max(np.abs(k - np.round(k))) < 1e-6
    assert 0.5e-5 < np.std(y_m - y) < 2e-5


@pytest.mark.fmu
def test_ehss_run_on_the_rig(fmu_dir: Path, capsys) -> None:
    """``ehss run --scenario rig``: the rig SSP with that controller's rig parameter set; the
    run equals the core rig loop of the same controller."""
    from ehss_fmu.study.main_job import run_main_job

    assert run_main_job(fmu_dir, "bc", "sine", 0.2, "rig") == 0
    assert "rig plant" in capsys.readouterr().err
    data = np.genfromtxt(fmu_dir / "results" / "bc_sine.csv", delimiter=",", names=True)
    ctrl = make_controller("bc", rig_gains("bc"), velocity_source="estimated")
    core = simulate(ctrl, "sine", 0.2, plant=rig_plant(0), sensors=RIG_SENSORS)
    assert np.max(np.abs(data["plantu"] - core["plant.u"])) <= 1e-9 * np.max(
        np.abs(core["plant.u"])
    )
