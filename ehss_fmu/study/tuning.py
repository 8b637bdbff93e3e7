"""Gains tuned on seeded training draws, judged on disjoint test draws (``ehss tune``).

A *scenario* fixes the references, the run length, the steady part and the truth plant of
draw ``k`` (:data:`SCENARIOS`): ``paper`` is the paper's comparison (a +-10 % plant from
seed k, ``PAPER_DISTURBANCE``); ``family`` draws the plant and a disturbance of
``DISTURBANCE_FAMILY`` from seed k (issue 9: F_c 0-60 N, F_d0 +-150 N, F_da 0-250 N at
0.5-5 Hz, Q_d0 +-8e-7 m3/s, Q_da 0-2e-6 m3/s at 0.5-5 Hz); ``rig`` is the virtual rig of
issue 10 (servo valve, Stribeck friction, noisy sensors of y and p_L only, the velocity
estimated by every controller; docs/rig.md).

Tuning (:func:`tune`) is coordinate descent in log space from the algorithm's defaults
(with the scenario's design constants, :data:`DESIGN`: on the rig, NDO-ANC's valve model):
each searched gain (:data:`SEARCH`, plus the scenario's :data:`SEARCH_EXTRA`) is scaled by
f and 1/f (f = 4, 1.6, 1.25, 1.1) while that lowers the cost, until ``budget`` candidates
have been evaluated. Every algorithm gets the same budget and the same training draws.
A refinement (``refine``: ``ehss tune --refine DIR``) starts every algorithm from a
previous tuning's gains (``DIR/gains.json``) and scales by the fine factors only
(:data:`REFINE_FACTORS`): a second stage with the same budget for all, for where the
first stage's budget ended in its coarse round (many searched gains).
The cost of gains g is::

    J(g) = mean over references r of  max over training draws k of
           (Me + mu_e + sigma_e)(r, k) / A_r          (rule 'worst', the default;
                                                       rule 'mean' averages over k)

with the indices over t >= ``steady_from`` and A_r = max|y_d| of reference r: the three
indices the paper judges by, each reference weighted by its size. J is infinite when a
run diverges or a state reaches its bound, and, for ``ndo_anc``, when it leaves a bound
in the constraint stress scenario (:func:`ehss_fmu.loop.constraint_stress`), the
property it exists for.

Judging (:func:`judge`): each algorithm with its tuned gains on the test draws (disjoint
from the training draws: checked); per reference and index the median and the 95th
percentile over the draws, on how many draws each controller has the lowest value of all,
and how many runs diverged or reached a bound.
Runs are in-process (:func:`ehss_fmu.loop.simulate`, the code the FMUs run), tasks of
:mod:`.engine` on a Dask cluster; results do not depend on the worker.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..control.factory import default_gains, make_controller
from ..control.gains import RIG_DESIGN, Bounds
from ..experiment import STEADY_FROM
from ..loop import constraint_stress, simulate
from ..model.params import (
    DISTURBANCE_FAMILY,
    RIG_SENSORS,
    PlantParams,
    SensorParams,
    family_disturbance,
    perturb,
)
from ..model.plant import PlantModel, paper_plant, rig_plant
from ..parameters import to_flat
from ..results import RunResult
from ..signals import SIGNALS, make_reference
from . import engine
from .compare import write_csv
from .paper import LABELS, check_selection
from .report import format_rows

#: The gains coordinate descent searches, per algorithm (shared filter settings stay).
SEARCH: dict[str, tuple[str, ...]] = {
    "pid": ("k_p", "k_i", "k_d"),
    "smc": ("lam", "k_s", "eta", "phi"),
    "bc": ("k_1", "k_2", "k_3"),
    "anc": ("k_1", "k_2", "k_3", "a_1", "a_2", "a_3", "gamma_1", "gamma_2", "gamma_3"),
    "ndo_anc": (
        "k_1", "k_2", "k_3", "kappa_1", "kappa_2", "kappa_3", "a_1", "a_2", "a_3",
        "gamma_1", "gamma_2", "gamma_3",
    ),
}  # fmt: skip
#: Design constants per scenario and algorithm: the descent starts from the defaults with
#: these (the rig's NDO-ANC carries the rig's valve model, docs/rig.md); it searches those
#: of them named in :data:`SEARCH_EXTRA`.
DESIGN: dict[str, dict[str, dict[str, float]]] = {"rig": RIG_DESIGN}
#: Gains searched only in a scenario, each after the named gain of :data:`SEARCH`: where
#: NDO-ANC carries a valve model, the lag its compensated spool follows (valve_omega_f)
#: sets the pressure loop's bandwidth beside k_3; without one it does nothing.
SEARCH_EXTRA: dict[str, dict[str, dict[str, str]]] = {
    "rig": {"ndo_anc": {"valve_omega_f": "k_3"}},
}
#: Scale factors of the descent, coarse to fine.
FACTORS = (4.0, 1.6, 1.25, 1.1)
#: Scale factors of a refinement (``refine``): the descent's fine end.
REFINE_FACTORS = FACTORS[2:]
#: The tuned gains a tuning writes in its folder, and a refinement reads.
GAINS_FILE = "gains.json"
INDICES = ("Me", "mu_e", "sigma_e")


def family_draw(seed: int) -> PlantModel:
    """A +-10 % plant and a disturbance of the family, both from ``seed``."""
    return PlantModel(perturb(PlantParams(), 0.1, seed), family_disturbance(seed))


def rig_sensors(seed: int) -> SensorParams:
    """The rig's sensors with the noise sequence of draw ``seed``."""
    return RIG_SENSORS.replace(seed=seed)


@dataclass(frozen=True)
class Scenario:
    """What a gain set is tuned and judged on.

    ``sensors`` (draw seed -> sensor parameters) feeds the controllers measured y_m and
    p_L_m instead of the true values; ``velocity_source`` is the controllers' (the
    estimator replaces the velocity sensor the rig does not have). The indices are of the
    true position.

    A user's machine (:mod:`.machine`) sets the rest: the controllers' ``nominal`` model
    and ``bounds`` (None: the defaults), the references' sizes (``reference_params``:
    (name, ((field, value), ...)) pairs), the design constants the tuning starts from
    (``design``, per algorithm, over :data:`DESIGN`), the gains searched besides
    :data:`SEARCH` (``search_extra``, as :data:`SEARCH_EXTRA`), and whether NDO-ANC's
    candidates must also pass the constraint stress run (``stress``, on the paper's plant).
    """

    name: str
    draw: Callable[[int], PlantModel]
    description: str
    references: tuple[str, ...] = tuple(SIGNALS)
    t_end: float = 1.0
    steady_from: float = STEADY_FROM
    sensors: Callable[[int], SensorParams] | None = None
    velocity_source: str = "measured"
    nominal: PlantParams | None = None
    bounds: Bounds | None = None
    reference_params: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    design: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    search_extra: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = ()
    stress: bool = True

    def reference(self, name: str) -> Any:
        """The reference ``name`` with this scenario's sizes."""
        return make_reference(name, **dict(dict(self.reference_params).get(name, ())))

    def start(self, algorithm: str) -> Any:
        """The gains the tuning of ``algorithm`` starts from: its defaults with the design
        constants of :data:`DESIGN` and of ``design``."""
        changes = {**DESIGN.get(self.name, {}).get(algorithm, {}),
                   **dict(dict(self.design).get(algorithm, ()))}  # fmt: skip
        return default_gains(algorithm).replace(**changes)

    def extra(self, algorithm: str) -> dict[str, str]:
        """The gains searched besides :data:`SEARCH` (name -> the gain it follows)."""
        own = dict(self.search_extra).get(algorithm)
        return dict(own) if own is not None else SEARCH_EXTRA.get(self.name, {}).get(algorithm, {})


SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario("paper", paper_plant, "+-10 % plant, the paper's disturbance"),
    "family": Scenario(
        "family",
        family_draw,
        "+-10 % plant, disturbance drawn from "
        + ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in DISTURBANCE_FAMILY.items()),
    ),
    "rig": Scenario(
        "rig",
        rig_plant,
        "the virtual rig (docs/rig.md): +-10 % plant, servo valve RIG_VALVE, Stribeck "
        "friction and disturbances RIG_DISTURBANCE, noisy quantised y and p_L sensors "
        "RIG_SENSORS (noise seed = draw seed), velocity estimated from them",
        references=("sine", "multisine", "quasi_sine", "arctan_sine"),
        sensors=rig_sensors,
        velocity_source="estimated",
    ),
}


def scenario_of(name: str) -> Scenario:
    """The scenario called ``name``; a clear error for an unknown one."""
    if name not in SCENARIOS:
        raise ValueError(f"scenario = {name!r} is unknown; allowed: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


@dataclass(frozen=True)
class Run:
    """One closed-loop run of a tuning or judging study (a Dask task's item)."""

    algorithm: str
    gains: Any
    scenario: Scenario
    reference: str
    seed: int | None  # None: the constraint stress run


def run_indices(run: Run) -> dict[str, Any]:
    """Indices of one run (a Dask task's item).

    Parameters
    ----------
    run : Run
        Algorithm, gains, scenario, reference and draw seed (None: the stress run).

    Returns
    -------
    dict
        ``Me``, ``mu_e``, ``sigma_e`` [m] over the steady part, ``amplitude`` [m] (max|y_d|),
        ``diverged``, ``inside`` (no state or u reached its bound), ``excess``
        (:func:`excess`), ``message``; the indices are inf when the run diverged, and the
        stress run has ``stress`` True.
    """
    bad = {"Me": math.inf, "mu_e": math.inf, "sigma_e": math.inf, "amplitude": 1.0}
    try:
        if run.seed is None:
            r = constraint_stress(run.algorithm, gains=run.gains)
            over = excess(r)
            message = "" if over == 0.0 else "left a bound (stress)"
            return {**bad, "diverged": bool(r.error), "inside": over == 0.0, "stress": True,
                    "excess": over, "message": message}  # fmt: skip
        sc = run.scenario
        ctrl = make_controller(
            run.algorithm, run.gains, nominal=sc.nominal, bounds=sc.bounds,
            velocity_source=sc.velocity_source,
        )  # fmt: skip
        sensors = sc.sensors(run.seed) if sc.sensors is not None else None
        r = simulate(
            ctrl, sc.reference(run.reference), sc.t_end, plant=sc.draw(run.seed),
            sensors=sensors, bounds=sc.bounds,
        )  # fmt: skip
        return result_indices(r, sc.steady_from)
    except (ArithmeticError, ValueError) as exc:
        return failed_indices(f"{type(exc).__name__}: {exc}")


def failed_indices(message: str) -> dict[str, Any]:
    """:func:`run_indices`' row of a run that diverged or could not run."""
    return {"Me": math.inf, "mu_e": math.inf, "sigma_e": math.inf, "amplitude": 1.0,
            "diverged": True, "inside": False, "excess": math.inf, "message": message}  # fmt: skip


def result_indices(r: RunResult, steady_from: float) -> dict[str, Any]:
    """:func:`run_indices`' row of a finished run (in process or through the FMUs; its
    ``bounds`` set)."""
    if r.error:
        return failed_indices(r.error)
    over = excess(r)
    if math.isinf(over):  # a margin that is not finite
        return failed_indices("a state or u is not finite")
    inside = over == 0.0
    return {**r.indices(steady_from).as_dict(), "amplitude": float(np.abs(r.y_d).max()),
            "diverged": False, "inside": inside, "excess": over,
            "message": "" if inside else "left a bound"}  # fmt: skip


def excess(r: RunResult) -> float:
    """How far a run went past its bounds: 0 inside, else the largest x/c - 1 + 1e-3
    (> 0 also for a run that just touched a bound); inf when it diverged."""
    if r.error:
        return math.inf
    worst = max(r.margins().values())
    if not math.isfinite(worst):
        return math.inf
    return worst - 1.0 + 1e-3 if worst >= 1.0 else 0.0


#: How a candidate's runs become one cost: ``worst`` (default) averages over the
#: references the worst training draw, ``mean`` averages over every run.
RULES = ("worst", "mean")


def cost_of(results: Sequence[dict[str, Any]], rule: str = "worst") -> float:
    """J of a candidate from its runs (module docstring); inf if a run diverged or left
    a bound. Runs are grouped by their ``reference`` key (one group without it)."""
    if rule not in RULES:
        raise ValueError(f"rule = {rule!r} is unknown; allowed: {', '.join(RULES)}")
    if not all(x["inside"] and not x["diverged"] for x in results):
        return math.inf
    groups: dict[str, list[float]] = {}
    for x in results:
        if not x.get("stress"):  # the stress run only checks the bounds
            value = (x["Me"] + x["mu_e"] + x["sigma_e"]) / x["amplitude"]
            groups.setdefault(x.get("reference", ""), []).append(value)
    if not groups:
        raise ValueError("cost_of needs at least one run that is not the stress run")
    if rule == "mean":
        values = [v for vs in groups.values() for v in vs]
        return sum(values) / len(values)
    return sum(max(vs) for vs in groups.values()) / len(groups)


def check_seeds(train: Sequence[int], test: Sequence[int]) -> None:
    """Training and test draws must be non-empty and disjoint."""
    if not train or not test:
        raise ValueError(f"need training and test draws, got train={train!r}, test={test!r}")
    common = sorted(set(train) & set(test))
    if common:
        raise ValueError(
            f"training and test draws overlap in seeds {common}: they must be disjoint"
        )


def improves(candidate: tuple[float, float], best: tuple[float, float]) -> bool:
    """Whether a candidate's (excess, J) beats the best so far by more than 1e-4 relative:
    while either goes past a bound the smaller excess wins, else the smaller J."""
    if candidate[0] > 0.0 or best[0] > 0.0:
        return candidate[0] < best[0] * (1.0 - 1e-4)
    return candidate[1] < best[1] * (1.0 - 1e-4)


@dataclass
class Tuned:
    """The outcome of tuning one algorithm."""

    algorithm: str
    gains: Any
    start_cost: float
    cost: float
    evaluations: int
    changes: list[str]
    #: The gains the descent scaled (its names less the :func:`inert` ones).
    searched: tuple[str, ...] = ()
    #: The gains it started from.
    start: Any = None


def tune(
    client: Any,
    algorithm: str,
    scenario: Scenario,
    train: Sequence[int],
    budget: int,
    log: Callable[[str], None] = print,
    rule: str = "worst",
    start: Any = None,
    factors: Sequence[float] = FACTORS,
) -> Tuned:
    """Coordinate descent from the defaults of ``algorithm`` (module docstring).

    Parameters
    ----------
    client : distributed.Client
        The cluster the runs go to (:func:`.engine.connect`).
    algorithm : str
        One of ``ALGORITHMS``.
    scenario : Scenario
        References, run length and plant draws.
    train : sequence of int
        Training draw seeds.
    budget : int
        Candidate evaluations allowed, the defaults' included (>= 1).
    rule : {'worst', 'mean'}
        How the runs make the cost (:func:`cost_of`).
    start : gains, optional
        Where the descent starts (default: the scenario's start, :meth:`Scenario.start`).
    factors : sequence of float
        The scale factors, coarse to fine (default :data:`FACTORS`).
    """
    if budget < 1:
        raise ValueError(f"budget = {budget!r} candidate evaluations must be >= 1")

    def cost(gains: Any) -> tuple[float, float]:
        """(total excess over the bounds, J) of ``gains`` on the training draws."""
        runs = [Run(algorithm, gains, scenario, r, k) for r in scenario.references for k in train]
        if algorithm == "ndo_anc" and scenario.stress:
            runs.append(Run(algorithm, gains, scenario, "", None))
        results = engine.map_ordered(client, run_indices, runs)
        tagged = [{**x, "reference": r.reference} for r, x in zip(runs, results, strict=True)]
        return sum(x["excess"] for x in results), cost_of(tagged, rule)

    names = searched(scenario.name, algorithm, scenario.extra(algorithm))
    first = scenario.start(algorithm) if start is None else start
    return descend(algorithm, cost, budget, log, first, names, factors)


def searched(scenario: str, algorithm: str, extra: dict[str, str] | None = None) -> tuple[str, ...]:
    """The gains the descent scales for ``algorithm`` in ``scenario``, in order: its
    :data:`SEARCH`, with the scenario's :data:`SEARCH_EXTRA` (or ``extra``) inserted after
    their anchors."""
    if extra is None:
        extra = SEARCH_EXTRA.get(scenario, {}).get(algorithm, {})
    for name, after in extra.items():
        if name in SEARCH[algorithm]:
            raise ValueError(f"{scenario}: {algorithm}'s extra gain {name!r} is searched already")
        if after not in SEARCH[algorithm]:
            raise ValueError(
                f"{scenario}: {algorithm}'s extra gain {name!r} follows {after!r}, which is not "
                f"searched; allowed: {', '.join(SEARCH[algorithm])}"
            )
    names = []
    for anchor in SEARCH[algorithm]:
        names += [anchor, *(name for name, after in extra.items() if after == anchor)]
    return tuple(names)


def inert(gains: Any, name: str) -> bool:
    """Whether scaling the gain ``name`` cannot change the controller: it is 0 (the
    descent scales by factors), or it is a_i, which only scales step i's NN term, and that
    step has none (gamma_i = 0; NDO-ANC's step 1, docs/constraints.md, "Step 1's NN")."""
    if getattr(gains, name) == 0:
        return True
    if name.startswith("a_") and name[2:].isdigit():
        return getattr(gains, f"gamma_{name[2:]}", None) == 0
    return False


def descend(
    algorithm: str,
    cost: Callable[[Any], tuple[float, float]],
    budget: int,
    log: Callable[[str], None] = print,
    start: Any = None,
    names: Sequence[str] | None = None,
    factors: Sequence[float] = FACTORS,
) -> Tuned:
    """Coordinate descent in log space from ``start`` (default: the defaults of ``algorithm``).

    Each gain of ``names`` (default: :data:`SEARCH` of ``algorithm``) that is not
    :func:`inert` at the start is scaled by f and 1/f
    for f in ``factors`` (default :data:`FACTORS`) while that :func:`improves` the candidate's
    ``cost(gains) = (excess over the bounds, J)``; after an improvement the sweep starts
    again; it stops after ``budget`` evaluations.
    """
    names = SEARCH[algorithm] if names is None else names
    first = best = default_gains(algorithm) if start is None else start
    skipped = [name for name in names if inert(best, name)]
    names = [name for name in names if name not in skipped]
    evaluations = 0

    def evaluate(gains: Any) -> tuple[float, float]:
        nonlocal evaluations
        evaluations += 1
        return cost(gains)

    best_key = start_key = evaluate(best)
    changes: list[str] = []
    log(f"{algorithm}: start excess {best_key[0]:.4g}, cost {best_key[1]:.5g}")
    if skipped:
        log(f"  {algorithm}: not searched (no effect at the start): {', '.join(skipped)}")
    for factor in factors:
        improved = True
        while improved and evaluations < budget:
            improved = False
            for name in names:
                for f in (factor, 1.0 / factor):
                    if evaluations >= budget:
                        break
                    trial = dataclasses.replace(best, **{name: getattr(best, name) * f})
                    c = evaluate(trial)
                    if improves(c, best_key):
                        best, best_key, improved = trial, c, True
                        changes.append(
                            f"{name} -> {getattr(best, name):.4g} (J = {c[1]:.5g}"
                            + (f", excess {c[0]:.3g})" if c[0] else ")")
                        )
                        log(f"  {algorithm}: {changes[-1]}")
                        break
                if improved or evaluations >= budget:
                    break
    start_cost, best_cost = start_key[1], best_key[1]
    log(f"{algorithm}: cost {start_cost:.5g} -> {best_cost:.5g} in {evaluations} evaluations")
    return Tuned(algorithm, best, start_cost, best_cost, evaluations, changes, tuple(names), first)


def judge(
    client: Any, tuned: dict[str, Any], scenario: Scenario, test: Sequence[int]
) -> list[dict[str, Any]]:
    """Every algorithm's gains on every reference and test draw.

    Parameters
    ----------
    client : distributed.Client
        The cluster.
    tuned : dict
        Algorithm -> its gains.
    scenario : Scenario
        References, run length, plant draws, sensors.
    test : sequence of int
        Test draw seeds.

    Returns
    -------
    list of dict
        One row per run: ``algorithm``, ``reference``, ``seed`` and :func:`run_indices`.
    """
    runs = [
        Run(alg, gains, scenario, ref, k)
        for alg, gains in tuned.items()
        for ref in scenario.references
        for k in test
    ]
    results = engine.map_ordered(client, run_indices, runs)
    return [
        {"algorithm": r.algorithm, "reference": r.reference, "seed": r.seed, **x}
        for r, x in zip(runs, results, strict=True)
    ]


def summary(rows: list[dict[str, Any]], references: Sequence[str]) -> list[dict[str, Any]]:
    """Per reference and controller over the test draws.

    Parameters
    ----------
    rows : list of dict
        :func:`judge`'s rows (every controller on the same draws).
    references : sequence of str
        The references, in table order.

    Returns
    -------
    list of dict
        Per (reference, controller): median and 95th percentile (inverted CDF: the 19th
        smallest of 20) of Me, mu_e, sigma_e [mm]; ``lowest <index>``, the draws on which
        it has the lowest value of all controllers (``'k/n'``); runs that diverged or
        reached a bound.
    """
    out = []
    algorithms = list(dict.fromkeys(r["algorithm"] for r in rows))
    for ref in references:
        by_alg = {
            alg: sorted(
                (r for r in rows if r["reference"] == ref and r["algorithm"] == alg),
                key=lambda r: r["seed"],
            )
            for alg in algorithms
        }
        n = len(by_alg[algorithms[0]])
        for alg, sel in by_alg.items():
            row: dict[str, Any] = {"reference": ref, "controller": LABELS[alg]}
            for idx in INDICES:
                vals = np.array([r[idx] for r in sel]) * 1e3
                row[f"{idx} median"] = float(np.median(vals))
                row[f"{idx} p95"] = float(np.percentile(vals, 95, method="inverted_cdf"))
            for idx in INDICES:
                lowest = sum(
                    all(sel[i][idx] < other[i][idx] for a, other in by_alg.items() if a != alg)
                    for i in range(n)
                )
                row[f"lowest {idx}"] = f"{lowest}/{n}"
            row["diverged"] = sum(r["diverged"] for r in sel)
            row["reached a bound"] = sum(not r["inside"] and not r["diverged"] for r in sel)
            out.append(row)
    return out


def parse_seeds(text: str) -> list[int]:
    """``'100-107'``, ``'1,5,9'`` or both, comma separated -> the seeds (>= 0, each once)."""
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, dash, hi = part.partition("-")
        if not (lo.isdigit() and (not dash or hi.isdigit())):
            raise ValueError(f"seeds = {text!r}: {part!r} is not a seed or a range lo-hi >= 0")
        first, last = int(lo), int(hi) if dash else int(lo)
        if last < first:
            raise ValueError(f"seeds = {text!r}: the range {part!r} is empty (lo > hi)")
        seeds += range(first, last + 1)
    repeated = sorted({k for k in seeds if seeds.count(k) > 1})
    if repeated:
        raise ValueError(f"seeds = {text!r} names {repeated} more than once")
    return seeds


def gains_json(tuned: dict[str, Tuned]) -> dict[str, dict[str, float]]:
    """``{algorithm: {gain: value}}`` of the tuned gains (the FMU parameter
    ``controller.<algorithm>.<gain>`` takes each value)."""
    return {alg: to_flat(t.gains) for alg, t in tuned.items()}


def tune_study(
    out: Path,
    scenario: str | Scenario,
    algorithms: Sequence[str],
    train: Sequence[int],
    test: Sequence[int],
    budget: int,
    workers: int | None = None,
    scheduler: str | None = None,
    log: Callable[[str], None] = print,
    rule: str = "worst",
    extra_sections: Callable[[dict[str, Tuned]], list[str]] | None = None,
    refine: Path | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Tuned]]:
    """Tune every algorithm on ``train``, judge all on ``test``.

    Parameters
    ----------
    out : Path
        Folder for ``report.md``, ``runs.csv`` and ``gains.json``.
    scenario : str or Scenario
        A name of :data:`SCENARIOS`, or a scenario (a machine's, :mod:`.machine`).
    algorithms : sequence of str
        Controllers to tune and judge.
    train, test : sequence of int
        Disjoint training and test draw seeds.
    budget : int
        Candidate evaluations per algorithm (>= 1).
    workers, scheduler
        The cluster (:func:`.engine.connect`).
    rule : {'worst', 'mean'}
        How the training runs make the cost (:func:`cost_of`).
    extra_sections : callable, optional
        Lines for the report after its tables, from the tuned controllers.
    refine : Path, optional
        A previous tuning's folder: every algorithm starts from its ``gains.json``
        (:func:`read_tuned_gains`) and the descent scales by :data:`REFINE_FACTORS` only.

    Returns
    -------
    (list of dict, dict)
        :func:`summary` of the test draws, and the :class:`Tuned` per algorithm. Bad input
        raises ``ValueError`` naming it, before any run.
    """
    sc = scenario if isinstance(scenario, Scenario) else scenario_of(scenario)
    check_selection(sc.references, algorithms)
    check_seeds(train, test)
    if budget < 1:
        raise ValueError(f"budget = {budget!r} candidate evaluations must be >= 1")
    if rule not in RULES:
        raise ValueError(f"rule = {rule!r} is unknown; allowed: {', '.join(RULES)}")
    starts = read_tuned_gains(refine, algorithms) if refine is not None else {}
    factors = REFINE_FACTORS if refine is not None else FACTORS
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with engine.connect(scheduler=scheduler, workers=workers) as client:
        tuned = {
            alg: tune(client, alg, sc, train, budget, log, rule, starts.get(alg), factors)
            for alg in algorithms
        }
        t_tune = time.perf_counter() - t0
        rows = judge(client, {a: t.gains for a, t in tuned.items()}, sc, test)
    t_all = time.perf_counter() - t0
    table = summary(rows, sc.references)
    (out / GAINS_FILE).write_text(json.dumps(gains_json(tuned), indent=1) + "\n")
    keys = ["algorithm", "reference", "seed", *INDICES, "amplitude", "diverged", "inside"]
    write_csv([{k: r[k] for k in [*keys, "message"]} for r in rows], out / "runs.csv")
    lines = [
        f"# Tuned on training draws, judged on test draws: scenario `{sc.name}`",
        "",
        f"Scenario: {sc.description}; references {', '.join(sc.references)}; "
        f"{sc.t_end:g} s runs, 1 ms Jacobi, indices over t >= {sc.steady_from:g} s.",
        f"Training draws (seeds): {format_seeds(train)}. Test draws (seeds): "
        f"{format_seeds(test)}. Budget: {budget} candidate evaluations per algorithm "
        + (
            f"(coordinate descent from the gains of {refine}/{GAINS_FILE} at factors "
            f"{', '.join(f'{f:g}' for f in factors)}, a refinement, "
            if refine is not None
            else "(coordinate descent from the defaults, "
        )
        + f"cost J with rule '{rule}', ehss_fmu/study/tuning.py).",
        f"Tuning {t_tune:.0f} s, all {t_all:.0f} s. Indices in mm over the test draws; "
        "'lowest': on how many test draws the controller's index is below every other "
        "controller's (with its own tuned gains each).",
        "",
        "## Tuning",
        "",
        format_rows(
            [
                {
                    "controller": LABELS[a],
                    "J start" if refine is not None else "J defaults": t.start_cost,
                    "J tuned": t.cost,
                    "evaluations": t.evaluations,
                    "searched": ", ".join(t.searched),
                    "changes": "; ".join(t.changes) or "none",
                }
                for a, t in tuned.items()
            ]
        ),
        "",
        "## Test draws",
        "",
        format_rows(table),
        "",
    ]
    if extra_sections is not None:
        lines += extra_sections(tuned)
    (out / "report.md").write_text("\n".join(lines))
    log(f"wrote {out / 'report.md'}, runs.csv, gains.json ({t_all:.0f} s)")
    return table, tuned


def read_tuned_gains(folder: Path, algorithms: Sequence[str]) -> dict[str, Any]:
    """The gains a previous tuning wrote to ``folder/gains.json``, per algorithm, checked.

    Raises ``ValueError`` naming the file, a missing algorithm, an unknown gain or a value
    outside its range.
    """
    path = Path(folder) / GAINS_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--refine {folder}: cannot read {path}: {exc}") from None
    starts = {}
    for alg in algorithms:
        values = data.get(alg) if isinstance(data, dict) else None
        if not isinstance(values, dict):
            raise ValueError(f"--refine {folder}: {path} has no gains of {alg!r}")
        defaults = default_gains(alg)
        names = {f.name for f in dataclasses.fields(defaults)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"--refine {folder}: {path}: {alg} has no gain {unknown[0]!r}")
        gains = defaults.replace(**values)
        gains.validate(prefix=f"{alg}.")
        starts[alg] = gains
    return starts


def format_seeds(seeds: Sequence[int]) -> str:
    """``[100, 101, 102, 7]`` -> ``'100-102, 7'``."""
    parts: list[str] = []
    seeds = list(seeds)
    i = 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(str(seeds[i]) if i == j else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ", ".join(parts)


def tune_command(
    out: Path,
    scenario: str,
    controllers: Sequence[str],
    train: str,
    test: str,
    budget: int,
    workers: int | None = None,
    scheduler: str | None = None,
    rule: str = "worst",
    refine: Path | None = None,
) -> int:
    """``ehss tune``: :func:`tune_study` with its inputs checked; 0 on success, 2 on bad
    input (the message names it)."""
    try:
        table, _ = tune_study(
            out, scenario, controllers, parse_seeds(train), parse_seeds(test), budget,
            workers, scheduler, rule=rule, refine=refine,
        )  # fmt: skip
    except ValueError as exc:
        print(f"ehss tune: {exc}", file=sys.stderr)
        return 2
    print(format_rows(table))
    return 0
