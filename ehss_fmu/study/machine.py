"""The user's own machine as a scenario: ``ehss tune --plant`` and ``ehss compare --plant``.

A plant parameter set (``PLANT.ssv``, the plant FMU's names: what ``ehss identify`` writes
as ``plant_identified.ssv``) and the machine's bounds (stroke c_y, speed c_v, pressure
rating c_p, valve input range c_u) make a scenario of :mod:`.tuning`:

- draw k: the set's plant with every uncertain parameter (``UNCERTAIN_FIELDS``) and the
  valve's omega_v within +-``uncertainty`` (from seed k), its friction and disturbances
  and its sensors (noise seed k);
- every controller has the set's plant as its nominal model and the machine's bounds, and
  estimates the velocity from y and p_L (a machine has no velocity sensor);
- the references are the paper's four, each scaled down (never up) until the nominal
  plant follows it within :data:`FILL` of every bound (:func:`machine_references`: the
  inverse dynamics of :func:`ehss_fmu.model.plant.inverse_dynamics`);
- where the set has a servo valve, every controller's tuning starts from its rig set
  (:data:`~ehss_fmu.control.gains.RIG_GAIN_CHANGES`, tuned on a plant with a servo valve),
  NDO-ANC from its valve design (:data:`~ehss_fmu.control.gains.VALVE_DESIGN`, the valve
  inverted, no valve-gain estimate) with the set's valve declared (``valve_omega``,
  ``valve_zeta``; the single compensator, ``valve_bank = 0``) and its compensator target
  ``valve_omega_f`` searched after k_3; without one, from the defaults. NDO-ANC's NDO and
  delay predictor take the spool estimate's mean (``valve_spool_input = 1``) where
  omega_v h < :data:`SPOOL_INPUT_BELOW`, the step's command where the valve settles within
  about a sample: on the small fast example (omega_v h = 1.64) the spool mean cost NDO-ANC
  4.7x its training cost (0.0526 against 0.0112 with the command, the same gains), on the
  large cylinder (0.50) the command put 13 of its 24 training runs past a bound (its tuned
  gains).

:data:`EXAMPLES` are two actuators unlike the paper's, for trying the path end to end
(``ssp/plant_<name>.ssv``, generated from them).
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..control.factory import default_gains
from ..control.gains import ALGORITHMS, RIG_GAIN_CHANGES, VALVE_DESIGN, Bounds
from ..cosim.master import MasterError, read_parameter_file, run_ssp
from ..experiment import STEP_SIZE
from ..fmi.build import ensure_built
from ..fmi.plant_variables import PLANT_GROUPS
from ..fmi.ssp import ssv
from ..model.examples import EXAMPLE_PLANTS
from ..model.params import (
    DisturbanceParams,
    PlantParams,
    SensorParams,
    ValveParams,
    perturb,
)
from ..model.plant import PlantModel, inverse_dynamics
from ..parameters import from_flat
from ..signals import SIGNALS, make_reference
from . import engine
from .compare import write_csv
from .paper import LABELS, check_selection
from .report import format_rows
from .tuning import (
    INDICES,
    Scenario,
    Tuned,
    failed_indices,
    format_seeds,
    parse_seeds,
    result_indices,
    summary,
    tune_study,
)

#: The references scale until the nominal plant needs at most this share of every bound.
FILL = 0.7
#: omega_v h [1] from which NDO-ANC's machine start takes the step's command, not the
#: spool mean, in its NDO (module docstring; between the two examples' 0.50 and 1.64).
SPOOL_INPUT_BELOW = 1.0
#: The machine scenario's references (the rig's four).
REFERENCES = ("sine", "multisine", "quasi_sine", "arctan_sine")
#: Where tune --plant writes the scenario that compare --plant re-reads.
SCENARIO_FILE = "scenario.json"


@dataclass(frozen=True)
class Machine:
    """A plant parameter set and the machine's bounds."""

    model: PlantModel
    sensors: SensorParams
    bounds: Bounds


#: The example actuators (:data:`~ehss_fmu.model.examples.EXAMPLE_PLANTS`) with their
#: machines' bounds: stroke, speed, pressure rating and valve input.
EXAMPLES: dict[str, Machine] = {
    "large_cylinder": Machine(
        *EXAMPLE_PLANTS["large_cylinder"], Bounds(c_y=0.15, c_v=0.5, c_p=11e6, c_u=10.0)
    ),
    "small_fast": Machine(
        *EXAMPLE_PLANTS["small_fast"], Bounds(c_y=0.05, c_v=1.0, c_p=17e6, c_u=10.0)
    ),
}


def read_plant_set(path: Path) -> tuple[PlantModel, SensorParams]:
    """The plant and sensors of a plant parameter set (missing names: the defaults);
    ``ValueError`` naming a bad value or a name the plant does not have."""
    try:
        values = read_parameter_file(path)
    except MasterError as exc:
        raise ValueError(str(exc)) from None
    names = {f.name for cls, _ in PLANT_GROUPS.values() for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{path}: {unknown[0]!r} is not a plant parameter")
    model = PlantModel(
        from_flat(PlantParams, values),
        from_flat(DisturbanceParams, values),
        valve=from_flat(ValveParams, values),
    )
    sensors = from_flat(SensorParams, values)
    try:
        model.validate()
        sensors.validate()
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return model, sensors


@dataclass(frozen=True)
class MachineDraw:
    """Draw k of a machine (module docstring): a Dask-picklable callable."""

    model: PlantModel
    fraction: float

    def __call__(self, seed: int) -> PlantModel:
        params = perturb(self.model.params, self.fraction, seed)
        valve = self.model.valve
        if valve.valve_omega > 0.0:
            rng = random.Random(f"valve {seed}")  # its own stream: params' draw unchanged
            factor = 1.0 + self.fraction * (2.0 * rng.random() - 1.0)
            valve = valve.replace(valve_omega=valve.valve_omega * factor)
        return PlantModel(params, self.model.disturbance, self.model.solver, valve)


@dataclass(frozen=True)
class MachineSensors:
    """The machine's sensors with the noise sequence of draw k."""

    sensors: SensorParams

    def __call__(self, seed: int) -> SensorParams:
        return self.sensors.replace(seed=seed)


def reference_scale(name: str, nominal: PlantParams, bounds: Bounds, fill: float = FILL) -> float:
    """The largest factor s <= 1 of the reference's sizes (its fields in m) at which the
    nominal plant follows it within ``fill`` of every bound (bisection, 30 halvings)."""
    t = np.arange(0.0, 2.0, 1e-3)

    def need(s: float) -> float:
        ref = scaled_reference(name, s)
        y, v, _, _ = ref.jets(t)
        inv = inverse_dynamics(ref, nominal, t)
        ratios = [
            np.max(np.abs(y)) / bounds.c_y,
            np.max(np.abs(v)) / bounds.c_v,
            np.max(np.abs(inv["p_L"])) / bounds.c_p,
            np.max(np.abs(inv["u"])) / min(bounds.c_u, nominal.u_max),
        ]
        worst = max(ratios)
        return worst if math.isfinite(worst) else math.inf

    if need(1.0) <= fill:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if need(mid) <= fill else (lo, mid)
    return lo


def scaled_sizes(name: str, scale: float) -> dict[str, float]:
    """The reference's length fields (unit m) times ``scale``."""
    cls = SIGNALS[name]
    return {
        f.name: f.default * scale for f in dataclasses.fields(cls) if f.metadata.get("unit") == "m"
    }


def size_scale(name: str, sizes: dict[str, float]) -> float:
    """The factor ``sizes`` apply to the reference's default sizes (their largest ratio)."""
    paper = scaled_sizes(name, 1.0)
    return max(sizes[k] / v for k, v in paper.items() if v)


def scaled_reference(name: str, scale: float) -> Any:
    """The reference ``name`` with its sizes times ``scale``."""
    return make_reference(name, **scaled_sizes(name, scale))


def machine_references(
    nominal: PlantParams, bounds: Bounds, references: Sequence[str] = REFERENCES
) -> dict[str, dict[str, float]]:
    """Reference -> its size parameters for the machine (:func:`reference_scale`)."""
    out = {}
    for name in references:
        s = reference_scale(name, nominal, bounds)
        if s <= 1e-6:
            raise ValueError(
                f"reference {name!r}: the machine cannot follow even a millionth of it within "
                f"{FILL:.0%} of its bounds {bounds.as_tuple()}; check the plant set and bounds"
            )
        out[name] = scaled_sizes(name, s)
    return out


def machine_scenario(
    machine: Machine, uncertainty: float, references: dict[str, dict[str, float]] | None = None
) -> Scenario:
    """The tuning scenario of a machine (module docstring)."""
    if not (0.0 <= uncertainty < 1.0):
        raise ValueError(f"--uncertainty = {uncertainty!r} is outside [0, 1)")
    model = machine.model
    refs = references or machine_references(model.params, machine.bounds)
    design: dict[str, dict[str, float]] = {}
    extra: dict[str, dict[str, str]] = {}
    if model.valve.valve_omega > 0.0:  # start from the rig's sets: tuned with a servo valve
        design = {alg: dict(RIG_GAIN_CHANGES.get(alg, {})) for alg in ALGORITHMS}
        design["ndo_anc"] = dict(VALVE_DESIGN)
        # The identified valve is known to a few per cent (its interval): the declared
        # model alone, not the rig set's bank for a valve known to 2x. The NDO on the
        # spool estimate for a valve slower than the sample rate, on the step's command
        # for one that settles within about a sample (SPOOL_INPUT_BELOW; module docstring).
        design["ndo_anc"].update(
            valve_omega=model.valve.valve_omega, valve_zeta=model.valve.valve_zeta,
            valve_bank=0,
            valve_spool_input=int(model.valve.valve_omega * STEP_SIZE < SPOOL_INPUT_BELOW),
        )  # fmt: skip
        extra["ndo_anc"] = {"valve_omega_f": "k_3"}
    return Scenario(
        "machine",
        MachineDraw(model, uncertainty),
        f"the user's machine: +-{uncertainty:.0%} plant and valve bandwidth about the given "
        f"set, its friction, disturbances and sensors, velocity estimated; bounds c_y "
        f"{machine.bounds.c_y:g} m, c_v {machine.bounds.c_v:g} m/s, c_p {machine.bounds.c_p:g} "
        f"Pa, c_u {machine.bounds.c_u:g} V",
        references=tuple(refs),
        sensors=MachineSensors(machine.sensors),
        velocity_source="estimated",
        nominal=model.params,
        bounds=machine.bounds,
        reference_params=tuple((name, tuple(sorted(p.items()))) for name, p in refs.items()),
        design=tuple((alg, tuple(sorted(d.items()))) for alg, d in design.items()),
        search_extra=tuple((alg, tuple(e.items())) for alg, e in extra.items()),
        stress=False,
    )


def parse_bounds(sets: Sequence[str]) -> Bounds:
    """``c_y=0.1`` ... -> Bounds (the others at their defaults), checked."""
    names = {f.name for f in dataclasses.fields(Bounds)}
    changes = {}
    for text in sets:
        key, eq, raw = text.partition("=")
        key = key.strip()
        if not eq or key not in names:
            raise ValueError(
                f"--bound {text!r}: expected NAME=VALUE with NAME one of {', '.join(sorted(names))}"
            )
        try:
            changes[key] = float(raw)
        except ValueError:
            raise ValueError(f"--bound {text!r}: {raw!r} is not a number") from None
    bounds = Bounds(**changes)
    bounds.validate()
    return bounds


def controller_set(tuned_gains: Any, algorithm: str, scenario: Scenario) -> dict[str, Any]:
    """The controller FMU's parameters of a tuned controller on the machine: algorithm,
    velocity source, bounds, nominal model, the references' sizes and the gains."""
    values: dict[str, Any] = {"algorithm": algorithm, "velocity_source": scenario.velocity_source}
    values.update(dataclasses.asdict(scenario.bounds or Bounds()))
    values.update(
        {
            f"nominal.{k}": v
            for k, v in dataclasses.asdict(scenario.nominal or PlantParams()).items()
        }
    )
    for name, params in scenario.reference_params:
        values.update({f"{name}.{k}": v for k, v in params})
    values.update({f"{algorithm}.{k}": v for k, v in dataclasses.asdict(tuned_gains).items()})
    return values


def gain_changes(tuned: dict[str, Tuned]) -> list[dict[str, Any]]:
    """Per controller and searched gain: its default, start and tuned value."""
    rows = []
    for alg, t in tuned.items():
        defaults = default_gains(alg)
        for name in t.searched:
            rows.append({
                "controller": LABELS[alg], "gain": name, "default": getattr(defaults, name),
                "start": getattr(t.start, name), "tuned": getattr(t.gains, name),
            })  # fmt: skip
    return rows


def tune_plant_command(
    out: Path,
    plant: Path,
    bounds: Sequence[str],
    uncertainty: float,
    controllers: Sequence[str],
    train: str,
    test: str,
    budget: int,
    workers: int | None = None,
    scheduler: str | None = None,
    rule: str = "worst",
    refine: Path | None = None,
) -> int:
    """``ehss tune --plant``: 0 on success, 2 on bad input (named; nothing written).
    ``refine``: a previous ``tune --plant`` folder of the same plant set, uncertainty and
    bounds (its scenario file, checked), whose gains the descent refines
    (:func:`.tuning.tune_study`)."""
    try:
        model, sensors = read_plant_set(plant)
        machine = Machine(model, sensors, parse_bounds(bounds))
        scenario = machine_scenario(machine, uncertainty)
        train_seeds, test_seeds = parse_seeds(train), parse_seeds(test)
        check_selection(scenario.references, controllers)
        if refine is not None:
            check_refined(refine, plant, uncertainty, machine.bounds)
    except ValueError as exc:
        print(f"ehss tune --plant: {exc}", file=sys.stderr)
        return 2
    try:
        table, tuned = tune_study(
            out, scenario, controllers, train_seeds, test_seeds, budget, workers, scheduler,
            rule=rule, extra_sections=lambda t: _machine_sections(t, scenario), refine=refine,
        )  # fmt: skip
    except ValueError as exc:
        print(f"ehss tune --plant: {exc}", file=sys.stderr)
        return 2
    for alg, t in tuned.items():
        name = f"controller_{alg}.ssv"
        (out / name).write_text(ssv(f"controller_{alg}", controller_set(t.gains, alg, scenario)))
    (out / SCENARIO_FILE).write_text(
        json.dumps(
            {
                "plant": str(plant),
                "uncertainty": uncertainty,
                "bounds": dataclasses.asdict(machine.bounds),
                "references": {n: dict(p) for n, p in scenario.reference_params},
                "train": train,
                "test": test,
                "controllers": list(controllers),
            },
            indent=1,
        )
        + "\n"
    )
    print(format_rows(table))
    print(f"wrote {out}/controller_<algorithm>.ssv for {', '.join(controllers)}, {SCENARIO_FILE}")
    return 0


def check_refined(folder: Path, plant: Path, uncertainty: float, bounds: Bounds) -> None:
    """A ``--refine`` folder must come from ``tune --plant`` on the same plant set (by
    content), uncertainty and bounds: else ``ValueError`` naming what differs."""
    path = Path(folder) / SCENARIO_FILE
    try:
        earlier = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"--refine {folder}: cannot read {path}: {exc}") from None
    before = Path(earlier.get("plant", ""))
    same_plant = before.is_file() and before.read_bytes() == Path(plant).read_bytes()
    if not same_plant:
        raise ValueError(
            f"--refine {folder}: it was tuned for the plant set {str(before)!r}, which is "
            f"not (or no longer) the same file as {str(plant)!r}"
        )
    if earlier.get("uncertainty") != uncertainty:
        raise ValueError(
            f"--refine {folder}: it was tuned with --uncertainty {earlier.get('uncertainty')}"
            f", not {uncertainty:g}"
        )
    if earlier.get("bounds") != dataclasses.asdict(bounds):
        raise ValueError(
            f"--refine {folder}: it was tuned with the bounds {earlier.get('bounds')}, not "
            f"{dataclasses.asdict(bounds)}"
        )


def _machine_sections(tuned: dict[str, Tuned], scenario: Scenario) -> list[str]:
    refs = [
        {
            "reference": n,
            "sizes": ", ".join(f"{k} {v * 1e3:.4g} mm" for k, v in p),
            "scale of the paper's": f"{size_scale(n, dict(p)):.3g}",
        }
        for n, p in scenario.reference_params
    ]
    return [
        "## The references, sized for the machine",
        "",
        f"Each of the paper's references scaled until the nominal plant needs at most "
        f"{FILL:.0%} of every bound (ehss_fmu/study/machine.py):",
        "",
        format_rows(refs),
        "",
        "## What each gain became",
        "",
        format_rows(gain_changes(tuned)),
        "",
        "Each controller's parameter set: `controller_<algorithm>.ssv` (the controller FMU's "
        "names: gains, bounds, nominal model, reference sizes, estimated velocity).",
        "",
    ]


# ----------------------------------------------------------------- compare --plant (FMUs)
@dataclass(frozen=True)
class FMURun:
    """One run of ``compare --plant`` through the FMUs (a Dask task's item)."""

    algorithm: str
    reference: str
    seed: int
    scenario: Scenario
    controller_set: str  #: path of the tuned controller_<algorithm>.ssv
    ssp: str
    ssp_digest: str | None = None


def run_fmu_indices(run: FMURun) -> dict[str, Any]:
    """:func:`.tuning.run_indices` of one run through the FMUs (the rig's SSP: the
    controller sees the measured y_m, p_L_m)."""
    sc = run.scenario
    ref = make_reference(run.reference, **dict(dict(sc.reference_params)[run.reference]))
    model = sc.draw(run.seed)
    sensors = sc.sensors(run.seed) if sc.sensors is not None else SensorParams()
    overrides = {f"plant.{k}": v for k, v in model.parameter_values(sensors).items()}
    overrides.update({"plant.y_0": ref(0.0)[0], "controller.reference": run.reference})
    local = engine.local_ssp(run.ssp_digest) if run.ssp_digest else None
    ssp = local if local is not None else Path(run.ssp)
    kwargs = {"unpacked": local.parent / "unpacked"} if local is not None else {}
    try:
        r = run_ssp(
            ssp, parameter_files=[("controller", run.controller_set)], overrides=overrides,
            stop_time=sc.t_end, **kwargs,
        )  # fmt: skip
    except MasterError as exc:
        return failed_indices(str(exc))
    r.bounds = (sc.bounds or Bounds()).as_tuple()
    return result_indices(r, sc.steady_from)


def compare_plant_command(
    out: Path,
    plant: Path,
    params: Path,
    test: str | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    build: Path = Path("build"),
) -> int:
    """``ehss compare --plant PLANT.ssv --params DIR``: the tuned controllers of DIR
    through the FMUs on the test draws of DIR's tuning; writes compare_report.md,
    compare_runs.csv; 0 on success, 2 on bad input."""
    try:
        meta_path = params / SCENARIO_FILE
        if not meta_path.is_file():
            raise ValueError(f"{meta_path} does not exist: --params must be the folder of "
                             "an `ehss tune --plant` run")  # fmt: skip
        meta = json.loads(meta_path.read_text())
        model, sensors = read_plant_set(plant)
        machine = Machine(model, sensors, Bounds(**meta["bounds"]))
        scenario = machine_scenario(machine, meta["uncertainty"], meta["references"])
        seeds = parse_seeds(test or meta["test"])
        sets = {alg: params / f"controller_{alg}.ssv" for alg in meta["controllers"]}
        for alg, path in sets.items():
            if not path.is_file():
                raise ValueError(f"{path} does not exist (controller {alg} of the tuning)")
    except (ValueError, KeyError) as exc:
        print(f"ehss compare --plant: {exc}", file=sys.stderr)
        return 2
    paths = ensure_built(build)
    t0 = time.perf_counter()
    runs = [
        FMURun(alg, ref, k, scenario, str(path), str(paths["rig_ssp"]))
        for alg, path in sets.items()
        for ref in scenario.references
        for k in seeds
    ]
    with engine.connect(scheduler=scheduler, workers=workers) as client:
        digest = engine.send_ssp(client, str(paths["rig_ssp"]))
        runs = [dataclasses.replace(r, ssp_digest=digest) for r in runs]
        results = engine.map_ordered(client, run_fmu_indices, runs)
    rows = [
        {"algorithm": r.algorithm, "reference": r.reference, "seed": r.seed, **x}
        for r, x in zip(runs, results, strict=True)
    ]
    table = summary(rows, scenario.references)
    out.mkdir(parents=True, exist_ok=True)
    keys = ["algorithm", "reference", "seed", *INDICES, "amplitude", "diverged", "inside"]
    write_csv([{k: r[k] for k in [*keys, "message"]} for r in rows], out / "compare_runs.csv")
    lines = [
        "# The tuned controllers through the FMUs on the machine",
        "",
        f"Plant set `{plant}`, parameter sets of `{params}` (ehss tune --plant); "
        f"{scenario.description}. References {', '.join(scenario.references)} sized for the "
        f"machine; {scenario.t_end:g} s runs through plant.fmu and controller.fmu (the rig's "
        f"SSP, our master, 1 ms Jacobi); test draws {format_seeds(seeds)}; "
        f"{time.perf_counter() - t0:.0f} s. Indices in mm over t >= {scenario.steady_from:g} s.",
        "",
        format_rows(table),
        "",
    ]
    (out / "compare_report.md").write_text("\n".join(lines))
    print(format_rows(table))
    print(f"wrote {out / 'compare_report.md'}, compare_runs.csv")
    return 0
