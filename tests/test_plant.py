"""Plant: accuracy against an independent tight solution, robustness, feasibility."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehss_fmu.loop import constraint_stress, simulate
from ehss_fmu.model.params import PAPER_DISTURBANCE, InitialState, PlantParams
from ehss_fmu.model.plant import (
    Plant,
    PlantModel,
    inverse_dynamics,
    plant_step,
    rhs,
    substeps,
    valve_opening,
)
from ehss_fmu.signals import SIGNALS, make_reference


def rich_input(t: float) -> float:
    """A rich valve command: two tones, a square wave and two pulses past saturation."""
    return (
        0.5 * math.sin(2 * math.pi * 1.3 * t)
        + 0.4 * math.sin(2 * math.pi * 7.1 * t + 0.4)
        + (0.3 if (t % 0.37) < 0.18 else -0.3)
        + 12.0 * math.exp(-(((t - 0.15) / 0.01) ** 2))
        - 12.0 * math.exp(-(((t - 0.22) / 0.01) ** 2))
    )


@pytest.mark.parametrize(("h", "disturbed"), [(1e-3, True), (5e-3, False)])
def test_plant_matches_radau_reference(h: float, disturbed: bool) -> None:
    model = PlantModel(disturbance=PAPER_DISTURBANCE if disturbed else PlantModel().disturbance)
    t_end = 0.5 if h == 1e-3 else 2.0
    n = round(t_end / h)
    plant = Plant(model, InitialState(y_0=0.01))
    ours = [plant.state]
    ref_state = np.array(plant.state)
    theirs = [tuple(ref_state)]
    for k in range(n):
        t = k * h
        u = rich_input(t)
        plant.step(t, h, u)
        ours.append(plant.state)
        x_v = valve_opening(u, model.params)
        sol = solve_ivp(
            lambda tt, x, x_v=x_v: rhs(tt, x[0], x[1], x[2], x_v, 0.0, model),
            (t, t + h),
            ref_state,
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-2],
        )
        assert sol.success
        ref_state = sol.y[:, -1]
        theirs.append(tuple(ref_state))
    ours_a, theirs_a = np.array(ours), np.array(theirs)
    span = theirs_a.max(axis=0) - theirs_a.min(axis=0)
    rel = np.max(np.abs(ours_a - theirs_a), axis=0) / span
    assert np.all(rel <= 1e-6), f"max error / range per state (y, v, p_L): {rel}"


def test_rhs_finite_over_physical_range() -> None:
    model = PlantModel(disturbance=PAPER_DISTURBANCE)
    p = model.params
    rng = np.random.default_rng(7)
    for _ in range(5000):
        y, v = rng.uniform(-0.2, 0.2), rng.uniform(-10, 10)
        p_L = rng.uniform(-1.5, 1.5) * p.p_s  # includes drops through zero and negative
        x_v = valve_opening(rng.uniform(-20, 20), p)
        d = rhs(rng.uniform(0, 10), y, v, p_L, x_v, rng.uniform(-1e3, 1e3), model)
        assert all(math.isfinite(x) for x in d)


def test_orifice_is_regularised_near_zero_drop() -> None:
    model = PlantModel()
    p = model.params
    # p_L = p_s with a fully open valve: the classic sqrt has infinite slope here.
    dps = [
        rhs(0.0, 0.0, 0.0, p.p_s - p.p_r + dp, p.k_v * 10, 0.0, model)[2] for dp in (-1.0, 0.0, 1.0)
    ]
    assert all(math.isfinite(x) for x in dps)
    slope = (dps[2] - dps[0]) / 2.0
    assert math.isfinite(slope) and abs(slope) < 1e12


def test_plant_step_rejects_nan_input() -> None:
    plant = Plant()
    with pytest.raises(ValueError, match="u = nan"):
        plant.step(0.0, 1e-3, float("nan"))
    with pytest.raises(ValueError, match="F_ext"):
        plant.step(0.0, 1e-3, 0.0, float("inf"))


def test_substeps_converge_at_eighth_order() -> None:
    """Quartering the substep cuts the error by ~4^8: the integrator is what it claims."""
    model = PlantModel()
    h = 4e-3

    def run(n: int) -> float:
        state = (0.0, 0.0, 0.0)
        for k in range(20):
            state = plant_step(k * h, state, h, 3.0, 0.0, model, n=n)
        return state[2]

    exact = run(128)
    ratio = abs(run(2) - exact) / abs(run(8) - exact)
    assert 4.0**7 < ratio < 4.0**10


def test_substeps_follow_the_stiffness() -> None:
    """One substep on the nominal operating point, many near the supply pressure."""
    model = PlantModel()
    p = model.params
    assert substeps(0.0, (0.0, 0.0, 0.0), 1e-3, 0.5, 0.0, model) == 1
    near_supply = (0.0, 0.0, 0.999 * (p.p_s - p.p_r))
    assert substeps(0.0, near_supply, 1e-3, 10.0, 0.0, model) > 20


def radau_replay(model: PlantModel, u: np.ndarray, x0: np.ndarray, h: float) -> np.ndarray:
    """The plant driven by the held commands ``u``, integrated by scipy's Radau."""
    states = [x0]
    for k in range(len(u) - 1):
        x_v = valve_opening(float(u[k]), model.params)
        sol = solve_ivp(
            lambda tt, x, x_v=x_v: rhs(tt, x[0], x[1], x[2], x_v, 0.0, model),
            (k * h, (k + 1) * h),
            states[-1],
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-2],
        )
        assert sol.success
        states.append(sol.y[:, -1])
    return np.array(states)


@pytest.mark.parametrize("scenario", [*SIGNALS, "stress"])
def test_closed_loop_plant_matches_radau(scenario: str) -> None:
    """NDO-ANC's closed loop on every reference and in the constraint stress scenario:
    the plant's trajectory equals Radau's, driven by the same commands, to 1e-6 of range."""
    t_end = 0.3
    if scenario == "stress":
        run = constraint_stress("ndo_anc", t_end)
        model = PlantModel(disturbance=PAPER_DISTURBANCE)
    else:
        run = simulate("ndo_anc", scenario, t_end)
        model = PlantModel()
    assert run.error is None
    ours = np.column_stack([run.data["plant.y"], run.data["plant.v"], run.data["plant.p_L"]])
    theirs = radau_replay(model, run.data["plant.u"], ours[0], 1e-3)
    span = theirs.max(axis=0) - theirs.min(axis=0)
    rel = np.max(np.abs(ours - theirs), axis=0) / span
    assert np.all(rel < 1e-6), f"max error / range per state (y, v, p_L): {rel}"


@pytest.mark.parametrize("name", list(SIGNALS))
def test_reference_is_feasible_on_default_plant(name: str) -> None:
    p = PlantParams()
    t = np.linspace(0.0, 2.0, 20001)
    inv = inverse_dynamics(make_reference(name), p, t)
    assert np.max(np.abs(inv["u"])) <= 0.8 * p.u_max
    assert np.max(np.abs(inv["p_L"])) <= 0.8 * (p.p_s - p.p_r)


def test_inverse_dynamics_drives_plant_along_reference() -> None:
    """Feeding the inverse-dynamics command open loop reproduces the reference."""
    ref = make_reference("sine")
    p = PlantParams()
    h = 1e-4
    t = np.arange(0, 0.05 + h / 2, h)
    inv = inverse_dynamics(ref, p, t + h / 2)  # midpoint of each held interval
    jet0 = ref(0.0)
    p_L0 = (p.m * jet0[2] + p.K * jet0[0] + p.B * jet0[1]) / p.A
    plant = Plant(PlantModel(params=p), InitialState(y_0=jet0[0], v_0=jet0[1], p_L0=p_L0))
    for k in range(len(t) - 1):
        plant.step(t[k], h, float(inv["u"][k]))
    assert abs(plant.state[0] - ref(t[-1])[0]) < 1e-4  # 0.1 mm after 50 ms open loop
