"""In-process closed loop: plant + controller + reference, sampled like the FMU master.

Sampling semantics (the same as :mod:`ehss_fmu.cosim.master`, libcosim and fmpy's SSP runner)
at communication points t_k = t_0 + k h:

* ``jacobi`` (default): at t_k the controller samples the plant outputs x_k and computes
  u_k; the plant integrates [t_k, t_k+1] with the controller output *of the previous
  step*, u_{k-1} (u_{-1} = 0). The controller's output reaches the plant one step later.
* ``gauss_seidel``: the controller steps first; the plant integrates [t_k, t_k+1] with
  u_k (no delay).

Recorded at t_k: the plant state x_k, the reference y_d(t_k), the command applied on
[t_k, t_k+1] (``u``) and the controller's internals from its step at t_k.

With ``sensors`` the controller reads the rig's measurements y_m, p_L_m (and the true
v) instead of the true y, p_L: the sensor model of the plant FMU
(:class:`ehss_fmu.model.sensors.Sensors`, one noise sample per communication point,
starting at t_0), recorded as ``plant.y_m`` and ``plant.p_L_m``.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

import numpy as np

from .control import default_gains, make_controller
from .control.base import Controller
from .control.gains import BOUND_NAMES, Bounds, bound_margins
from .experiment import ORDERS, STEP_SIZE, STOP_TIME, check_order, sample_delay
from .model.params import (
    PAPER_DISTURBANCE,
    InitialState,
    PlantParams,
    SensorParams,
    ValveParams,
)
from .model.plant import Plant, PlantModel, paper_plant
from .model.sensors import Sensors
from .results import RunResult, structured
from .signals import SIGNALS, make_reference


def simulate(
    controller: Controller | str = "ndo_anc",
    reference: Any = "sine",
    t_end: float = STOP_TIME,
    h: float = STEP_SIZE,
    plant: PlantModel | None = None,
    initial: InitialState | None = None,
    order: str = "jacobi",
    nominal: PlantParams | None = None,
    bounds: Bounds | None = None,
    start_on_reference: bool = True,
    bound_schedule: Callable[[float], Bounds] | None = None,
    velocity_source: str = "measured",
    sensors: SensorParams | None = None,
    stop_beyond: float | None = None,
) -> RunResult:
    """Run the sampled closed loop from t = 0 to ``t_end`` [s] with period ``h`` [s].

    Parameters
    ----------
    controller : Controller or str
        A controller instance, or an algorithm name (built with its tuned gains and
        ``nominal``/``bounds``).
    reference : callable or str
        A reference signal (t -> jet) or the name of a built-in one.
    plant : PlantModel, optional
        Truth plant (default: nominal parameters, no disturbance).
    initial : InitialState, optional
        Initial plant state; by default the plant starts at rest at y_d(0)
        (``start_on_reference``).
    order : {'jacobi', 'gauss_seidel'}
        Sampling order (module docstring).
    bound_schedule : callable, optional
        Time-varying bounds: t [s] -> :class:`Bounds`, handed to the controller at every
        sample where it changes (as the controller FMU's bound inputs do).
    velocity_source : {'measured', 'estimated'}
        For a controller given by name: the velocity its law uses (``estimated``: the
        observer of :mod:`ehss_fmu.control.estimator`). A controller instance carries its
        own (``make_controller(..., velocity_source=...)``); then only ``measured`` is
        accepted here.
    sensors : SensorParams, optional
        Feed the controller the measured y_m, p_L_m of these sensors (module
        docstring); None (the default): the true y, p_L.
    stop_beyond : float, optional
        End the run once the true y, v or p_L is more than this multiple (> 1) of its
        bound: a diverging run, told apart without integrating its growth (which costs
        the plant's step-size control most of the time). None (the default): never.

    A run whose plant state stops being finite, or leaves ``stop_beyond`` times a bound,
    ends early; ``error`` then says why and the series hold the samples up to that point.
    """
    check_order(order)
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end = {t_end!r} s must be positive and finite")
    if stop_beyond is not None and not (stop_beyond > 1.0 and math.isfinite(stop_beyond)):
        raise ValueError(f"stop_beyond = {stop_beyond!r} must be a finite factor > 1")
    ref = make_reference(reference) if isinstance(reference, str) else reference
    bounds = bounds or Bounds()
    if isinstance(controller, str):
        controller = make_controller(
            controller,
            nominal=nominal,
            bounds=bounds,
            h=h,
            sample_delay=sample_delay(order),
            velocity_source=velocity_source,
        )
    elif velocity_source != "measured":
        raise ValueError(
            f"velocity_source = {velocity_source!r} applies to a controller given by name; "
            "build an instance with make_controller(..., velocity_source=...)"
        )
    if initial is None:
        initial = InitialState(y_0=ref(0.0)[0]) if start_on_reference else InitialState()
    plant_block = Plant(plant or PlantModel(), initial)
    sensor_block = Sensors(sensors) if sensors is not None else None
    measured_rows: list[tuple[float, float]] = []
    controller.reset()
    n = round(t_end / h)
    names = controller.INTERNALS
    # An object with only the interface's internals() is recorded through its dict.
    internal_values = getattr(controller, "internal_values", None) or partial(
        Controller.internal_values, controller
    )
    t_arr = np.arange(n + 1) * h
    # Rows as Python tuples/lists, one array at the end: numpy scalars on the hot path
    # (a numpy time, row assignments) cost more than the arithmetic they carry.
    rows: list[tuple[float, ...]] = []
    internal_rows: list[Sequence[float]] = []
    u_prev = 0.0
    error = None
    k_done = n
    jacobi = order == "jacobi"
    limits = _limits(bounds, stop_beyond)  # stop_beyond times the bounds of y, v, p_L
    # A built-in signal evaluates its jets for the whole run at once (the same values:
    # signals.py); any other callable is called at each sample.
    jet_rows = getattr(ref, "jet_rows", None)
    table = jet_rows(t_arr) if jet_rows is not None else None
    for k in range(n + 1):
        t = k * h  # the same double as t_arr[k], as a float
        x = plant_block.state
        r = table[k] if table is not None else ref(t)
        if bound_schedule is not None:
            b = bound_schedule(t)
            if b != bounds:
                bounds = b
                controller.set_bounds(b)
                limits = _limits(bounds, stop_beyond)
        if sensor_block is not None:
            y_m, p_m = sensor_block.measure(x[0], x[2])
            measured_rows.append((y_m, p_m))
            u_k = controller.step(t, (y_m, x[1], p_m), r)
        else:
            u_k = controller.step(t, x, r)
        u_apply = u_prev if jacobi else u_k
        rows.append((x[0], x[1], x[2], u_apply, r[0], r[1]))
        if names:
            internal_rows.append(internal_values())
        u_prev = u_k
        if k == n:
            break
        if limits is not None and not all(
            lo <= v <= hi for v, (lo, hi) in zip(x[:3], limits, strict=True)
        ):  # a NaN state fails too
            error = f"a state left {stop_beyond:g} times its bound at t = {t:.4f} s"
            k_done = k
            break
        try:
            plant_block.step(t, h, u_apply)
        except FloatingPointError as exc:
            error = str(exc)
            k_done = k
            break
    sl = slice(0, k_done + 1)
    out = np.array(rows)[sl]
    internals = np.array(internal_rows).reshape(len(internal_rows), len(names))[sl]
    columns = {
        "time": t_arr[sl],
        "plant.u": out[:, 3],
        "plant.y": out[:, 0],
        "plant.v": out[:, 1],
        "plant.p_L": out[:, 2],
        "controller.y_d": out[:, 4],
        "controller.dy_d": out[:, 5],
    }
    columns.update({f"controller.{name}": internals[:, i] for i, name in enumerate(names)})
    if sensor_block is not None:
        measured = np.array(measured_rows)[sl]
        columns["plant.y_m"] = measured[:, 0]
        columns["plant.p_L_m"] = measured[:, 1]
    return RunResult(structured(columns), error=error, bounds=bounds.as_tuple())


def _limits(bounds: Bounds, factor: float | None) -> list[tuple[float, float]] | None:
    """``factor`` times the intervals of y, v and p_L (None without a factor)."""
    if factor is None:
        return None
    return [(factor * lo, factor * hi) for lo, hi in bounds.intervals()[:3]]


#: The constraint stress scenario: tight velocity bound, plant started off the reference.
STRESS_BOUNDS = Bounds(c_v=0.5)
STRESS_REFERENCE = "quasi_sine"
STRESS_OFFSET = 0.005


def constraint_stress(algorithm: str, t_end: float = 1.0, gains: Any = None) -> RunResult:
    """``quasi_sine`` with c_v = 0.5 m/s (its peak demand is 0.31 m/s), the plant started
    5 mm below y_d(0), disturbances on: the start-up pushes every state towards its bound.

    The plant's valve is the one the gains are designed for: ideal, unless they carry a
    servo-valve model (``valve_omega > 0``, docs/rig.md), whose spool the plant then has.
    """
    ref = make_reference(STRESS_REFERENCE)
    omega_v = getattr(gains, "valve_omega", 0.0)
    valve = ValveParams(omega_v, gains.valve_zeta) if omega_v > 0.0 else ValveParams()
    return simulate(
        make_controller(algorithm, gains, bounds=STRESS_BOUNDS),
        ref,
        t_end,
        plant=PlantModel(disturbance=PAPER_DISTURBANCE, valve=valve),
        initial=InitialState(y_0=ref(0.0)[0] - STRESS_OFFSET),
        bounds=STRESS_BOUNDS,
    )


def reference_needs(
    reference: str,
    plant: PlantModel | None = None,
    order: str = "jacobi",
    t_end: float = 1.0,
    steady: float = 0.3,
) -> tuple[float, float, float, float]:
    """What ``reference`` needs on ``plant``: (max|y_d| [m], max|dy_d| [m/s], max|p_L| [Pa],
    max|u| [V]).

    Position and velocity from the reference over [0, t_end]; pressure and input from a
    slack-bound NDO-ANC run, over t >= ``steady`` [s] (the start-up from rest with a
    velocity jump needs an unbounded acceleration: it is not part of the reference).
    """
    r = simulate("ndo_anc", reference, t_end, plant=plant, order=order)
    late = r.t >= steady
    return (
        float(np.max(np.abs(r.y_d))),
        float(np.max(np.abs(r.dy_d))),
        float(np.max(np.abs(r.p_L[late]))),
        float(np.max(np.abs(r.u[late]))),
    )


def tightened(needs: tuple[float, ...], bound: str, factor: float) -> Bounds:
    """Default bounds with ``bound`` (a name of :data:`BOUND_NAMES`, or ``all``) set to
    ``factor`` times what the reference needs."""
    names = _bound_names(bound)
    return Bounds().replace(**{n: factor * needs[BOUND_NAMES.index(n)] for n in names})


def _bound_names(bound: str) -> tuple[str, ...]:
    """The names ``bound`` stands for (one of :data:`BOUND_NAMES`, or ``all``)."""
    names = BOUND_NAMES if bound == "all" else (bound,)
    if not set(names) <= set(BOUND_NAMES):
        raise ValueError(f"bound = {bound!r} is unknown; allowed: {', '.join(BOUND_NAMES)}, all")
    return names


def constraint_sweep(
    algorithms: tuple[str, ...] = ("ndo_anc",),
    references: tuple[str, ...] = ("arctan_sine", "sine", "multisine", "quasi_sine"),
    bounds: tuple[str, ...] = (*BOUND_NAMES, "all"),
    factors: tuple[float, ...] = (1.01, 1.05, 1.5, 3.0),
    seeds: tuple[int, ...] = (0, 1, 2),
    orders: tuple[str, ...] = ("jacobi", "gauss_seidel"),
    t_end: float = 1.0,
    steady: float = 0.5,
    changes: dict[str, float] | None = None,
) -> list[dict[str, Any]]:
    """Bound factor against max|x|/c and mean error: one row per case and plant.

    Each bound (or ``all``) is set to ``factor`` times what the reference needs on the
    +-10 % plant ``seed`` with disturbances (:func:`reference_needs`); ``worst`` is the
    largest x / bound over y, v, p_L and u; ``ratio`` the steady mean error over the
    same controller's slack-bound one.

    Parameters
    ----------
    changes : dict of str to float, optional
        Fields of each algorithm's default gains to change (``{"omega_g": 0.0}``, applied
        with the gains' ``replace``; every name must be a field of every algorithm's
        gains): the slack-bound and the bounded runs use the changed gains, while the
        bounds stay "factor x what the default set needs" (:func:`reference_needs` runs
        the default NDO-ANC), the same for every change. None (the default) or an empty
        dict: the default gains.

    The other parameters span the grid: the references, the bounds set alone (a name
    of :data:`BOUND_NAMES`) or together (``all``), their factors, the plant seeds, the
    master orders, the run's length ``t_end`` [s] and the start [s] of the steady part
    the mean error is taken over.
    """
    rows = []
    for reference, seed, order in itertools.product(references, seeds, orders):
        plant = paper_plant(seed)
        needs = reference_needs(reference, plant, order, t_end)
        for algorithm in algorithms:
            gains = _changed_gains(algorithm, changes)
            slack = make_controller(algorithm, gains, sample_delay=sample_delay(order))
            base = simulate(slack, reference, t_end, plant=plant, order=order)
            mu_slack = base.indices(steady).mu_e
            for bound, factor in itertools.product(bounds, factors):
                r, margins = _bounded_run(
                    algorithm,
                    reference,
                    plant,
                    order,
                    tightened(needs, bound, factor),
                    t_end,
                    gains,
                )
                mu = r.indices(steady).mu_e if r.error is None else math.nan
                rows.append(
                    {
                        "algorithm": algorithm,
                        "reference": reference,
                        "seed": seed,
                        "order": order,
                        "bound": bound,
                        "factor": factor,
                        "worst": max(margins.values()),
                        **{f"m_{k}": v for k, v in margins.items()},
                        "mu_e": mu,
                        "mu_slack": mu_slack,
                        "ratio": mu / mu_slack,
                    }
                )
    return rows


def _changed_gains(algorithm: str, changes: dict[str, float] | None) -> Any:
    """``algorithm``'s default gains with ``changes``, or None (the defaults) without any."""
    if not changes:
        return None
    return default_gains(algorithm).replace(**changes)


def _bounded_run(
    algorithm: str,
    reference: str,
    plant: PlantModel,
    order: str,
    bounds: Bounds,
    t_end: float,
    gains: Any = None,
) -> tuple[RunResult, dict[str, float]]:
    """One run of ``algorithm`` (with ``gains``, default: its defaults) under ``bounds`` and
    its x / bound per state (y, v, p_L, u)."""
    c = make_controller(algorithm, gains, bounds=bounds, sample_delay=sample_delay(order))
    r = simulate(c, reference, t_end, plant=plant, order=order, bounds=bounds)
    return r, bound_margins(r.y, r.v, r.p_L, r.u, bounds)


def constraint_draws(
    bound: str,
    draws: int = 200,
    rng_seed: int = 7,
    t_end: float = 0.6,
    algorithm: str = "ndo_anc",
    references: Sequence[str] = tuple(sorted(SIGNALS)),
) -> list[dict[str, Any]]:
    """Random tight-bound cases, drawn as the property tests of tests/test_constraints.py
    draw them but many: how often a bound is reached, and where.

    Each draw takes, from ``random.Random(rng_seed)`` in this order, a reference (uniform
    over ``references``), a factor U(1.01, 3), a +-10 % plant seed in [0, 999] and the
    master's order; ``bound`` is set to factor x what the reference needs on that plant
    (:func:`reference_needs` over ``t_end``).

    Parameters
    ----------
    bound : str
        A name of :data:`BOUND_NAMES` (``c_y``, ``c_v``, ``c_p``, ``c_u``) or ``all``.
    draws : int
        Number of draws (>= 1).
    rng_seed : int
        Seed of the draws; the same seed gives the same cases for every ``bound``.
    t_end : float
        Length of each run [s].
    algorithm : str
        The controller (default ``ndo_anc``).
    references : sequence of str
        The references drawn from (names of :data:`ehss_fmu.signals.SIGNALS`).

    Returns
    -------
    list of dict
        Per draw: ``reference``, ``factor``, ``seed``, ``order``, ``worst`` (the largest
        x / bound over y, v, p_L, u), ``m_y``, ``m_v``, ``m_p_L``, ``m_u`` (each state's
        largest x / bound), ``t_p_L`` (the time [s] of the largest |p_L|, the state that
        reaches its bound) and ``error`` (the run's error, None if it ran through).
    """
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise ValueError(f"draws = {draws!r} must be an integer >= 1")
    unknown = [name for name in references if name not in SIGNALS]
    if not references or unknown:
        raise ValueError(
            f"references = {list(references)!r} must name one or more of {', '.join(SIGNALS)}"
        )
    _bound_names(bound)  # an unknown bound fails before any run
    rng = random.Random(rng_seed)
    cases = [
        (rng.choice(references), rng.uniform(1.01, 3.0), rng.randint(0, 999), rng.choice(ORDERS))
        for _ in range(draws)
    ]
    rows = []
    for reference, factor, seed, order in cases:
        plant = paper_plant(seed)
        b = tightened(reference_needs(reference, plant, order, t_end), bound, factor)
        r, margins = _bounded_run(algorithm, reference, plant, order, b, t_end)
        rows.append(
            {
                "reference": reference,
                "factor": factor,
                "seed": seed,
                "order": order,
                "worst": max(margins.values()),
                **{f"m_{k}": v for k, v in margins.items()},
                "t_p_L": float(r.t[int(np.argmax(np.abs(r.p_L)))]),
                "error": r.error,
            }
        )
    return rows
