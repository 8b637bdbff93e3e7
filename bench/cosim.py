"""Benchmark: speed of every way to run the same system, step costs and plant accuracy.

Scenario: NDO-ANC on ``arctan_sine``, nominal plant, 1 ms steps, ``--stop`` seconds.

(a) the FMU pair through our fmpy master (``run_ssp`` with its defaults: every connector
    recorded, the path of ``ehss run``; the package unpacked once per process), (a1) the
    same as the first run of a package in a process (unpacked into a fresh folder), (a2)
    the same as (a) with the FMI shim's fast values off (every get/set through Python),
    (a3) the same as (a) with the master's Python stepping loop instead of its compiled one
    (:mod:`ehss_fmu.cosim.stepper`), (a4) the same as (a) with the FMI shim's compiled
    steps off (``EHSS_NO_COMPILED_STEP=1``: every step through the slaves' Python,
    :mod:`ehss_fmu.fmi.fast_step`; likewise (b2) for (b) and (d2) for (d)),
    (b) the FMU pair in a plain fmpy loop (Jacobi, reading the 4 connected outputs and
    y_d: 5 values per step; it unpacks the FMUs in every run), (c) the in-process
    core loop, (d) libcosim on the same ``.ssp``, (e) ``fmpy.ssp.simulate_ssp`` on it
    with the parameter sets passed explicitly (it ignores ParameterBindings). Each is
    run ``--repeat`` times in this one process; the best time counts.

The host floors, each run right after its row: (a-floor C) and (a-floor pythonfmu) our
master on the two null pairs below, (b-floor C) the same loop as (b)
(:func:`fmpy_pair_loop`: the same fmpy calls per step) on two null C FMUs
(``bench/null_fmu.c``, compiled at bench time into a temporary folder against the FMI 2.0
headers fmpy ships: values in an array, get/set copy, ``fmi2DoStep`` does nothing) with the
connected variables of ours (names, causality, variability, initial, start, from our model
descriptions; no parameters), (b-floor pythonfmu) the same on two bare
``pythonfmu.Fmi2Slave`` subclasses with those Real variables and an empty ``do_step``,
built by plain pythonfmu (its binary, without our FMI shim), (d-floor C) and (d-floor
pythonfmu) libcosim on the two null pairs, each packed in an ``.ssp`` wired as ours
(:data:`ehss_fmu.fmi.ssp.CONNECTIONS`, 1 ms step). Then each of (a), (b), (d) against
its floors (speed ratios, whole run and stepping only) and its step decomposed: the host's
cost per step (the C floor, stepping only), the set-ups, pythonfmu's extra per step (its
floor less the C floor) and the row's own beyond the pythonfmu floor (negative where our
shim beats plain pythonfmu).

For (a), (b), (d) and the floors, whose set-up (unpacking, loading and instantiating the
FMUs) is a large part of a short run, it also prints the set-up (the best time of a
one-step run) and the stepping rate without it: ``stop`` over the run's time less the
set-up. The floors run in the ``[C]`` and the ``[py]`` process alike (the null FMUs do
not depend on that switch), beside the rows they bound.

Then the mean and p99 cost of one controller step (every algorithm, measurements of the
closed loop; and NDO-ANC's valve models on closed loops with a servo valve: the rig set's
bank and its single compensator on the rig's plant, the default set's lag bank on a 64 Hz
valve it is not told of) and of one 1 ms plant step (best of ``--repeat`` passes), and the plant's
accuracy: the closed loop's plant trajectory on every reference and in the constraint
stress scenario against scipy's Radau (rtol 1e-10) driven by the same commands, as max
error / range over (y, v, p_L). Prints the table and the ratios. No targets: it measures.

The speeds and step costs are printed for both paths of the plant and of the
backstepping controllers: their compiled steps (``[C]``, :mod:`ehss_fmu.model.kernel` and
:mod:`ehss_fmu.control.kernel`, as ``ehss build`` makes them) and the pure-Python
fallbacks (``[py]``, measured in a child process with ``EHSS_PURE_PYTHON=1``: an FMU's
core is imported once per process, so the switch must precede the first FMU). Each speed
is the best of the repeats (the slowest in brackets: the spread on a shared machine);
for (a)-(c), which run on the calling thread, ``cpu`` is the speed by that thread's CPU
time, which other processes' load does not inflate.

Usage::

    python bench/cosim.py [--stop 2] [--repeat 3] [--out build] [--accuracy-stop 0.5]
                          [--rows b,b-floor C,b-floor pythonfmu,d,...]

``--rows``: only these rows (their keys without brackets), and of the rest only what is
named: ``steps`` (the step costs), ``py`` (the pure-Python child), ``accuracy``.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import time
import zipfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

STEP = 1e-3
REFERENCE = "arctan_sine"


def best_of(fn, repeat: int) -> tuple[float, float, float]:
    """(smallest, largest wall time [s], smallest CPU time of this thread [s]) of
    ``repeat`` calls of ``fn``."""
    walls, cpus = [], []
    for _ in range(repeat):
        c0, t0 = time.thread_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.thread_time() - c0)
    return min(walls), max(walls), min(cpus)


def run_master(
    ssp: Path,
    stop: float,
    fresh: bool = False,
    fast_values: bool = True,
    compiled_loop: bool = True,
) -> None:
    """``run_ssp`` with its defaults (the process's unpacked copy of the package).

    ``fresh``: unpack into a new folder, as the first run of a package in a process does
    (new FMU binaries loaded, model descriptions parsed). ``fast_values=False``: the FMUs
    answer every get/set in Python (``EHSS_NO_FAST_VALUES``, read when an instance is made).
    ``compiled_loop=False``: the master steps with its Python loop, not the compiled one
    (:mod:`ehss_fmu.cosim.stepper`).
    """
    import tempfile

    from ehss_fmu.cosim import stepper
    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.fmi.slave import NO_FAST_VALUES

    before = os.environ.get(NO_FAST_VALUES)
    if not fast_values:
        os.environ[NO_FAST_VALUES] = "1"
    loop_before = stepper.enabled()
    stepper.set_enabled(compiled_loop and loop_before)
    try:
        if fresh:
            with tempfile.TemporaryDirectory(prefix="bench_fresh_") as folder:
                result = run_ssp(ssp, stop_time=stop, unpacked=folder)
        else:
            result = run_ssp(ssp, stop_time=stop)
    finally:
        stepper.set_enabled(loop_before)
        if before is None:
            os.environ.pop(NO_FAST_VALUES, None)
        else:
            os.environ[NO_FAST_VALUES] = before
    assert result.error is None, result.error


def _parameters(ssp: Path) -> dict[str, dict[str, object]]:
    """The nominal plant's and NDO-ANC's parameter sets of the package, per component."""
    from ehss_fmu.cosim.master import read_parameter_file

    out = {}
    with zipfile.ZipFile(ssp) as zf:
        sets = (("plant", "plant_nominal.ssv"), ("controller", "controller_ndo_anc.ssv"))
        for comp, name in sets:
            zf.extract(f"resources/{name}", ssp.parent / "bench_ssv")
            out[comp] = read_parameter_file(ssp.parent / "bench_ssv" / "resources" / name)
    return out


#: The plain loop's variables by role: the plant outputs the controller reads, the
#: controller inputs they feed, the controller outputs read (u and y_d), the plant input u.
LOOP_NAMES = {
    "p_out": ("y", "v", "p_L"),
    "c_in": ("y", "v", "p_L"),
    "c_out": ("u", "y_d"),
    "p_in": ("u",),
}


def open_fmu(
    path: Path, name: str, stop: float | None = None, params: dict[str, object] | None = None
) -> tuple[Any, dict[str, tuple[int, str]]]:
    """The FMU at ``path`` unpacked, instantiated and initialised through fmpy, with
    ``params`` (name -> value) set in initialisation mode; and its name -> (value
    reference, type)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path))
    vrs = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(path)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0, stopTime=stop)
    fmu.enterInitializationMode()
    for key, value in (params or {}).items():
        vr, kind = vrs[key]
        {"Real": fmu.setReal, "Integer": fmu.setInteger, "String": fmu.setString}[kind](
            [vr], [value]
        )
    fmu.exitInitializationMode()
    return fmu, vrs


def fmpy_pair_loop(
    fmu_files: dict[str, Path], stop: float, params: dict[str, dict[str, object]]
) -> None:
    """Two FMUs (``plant``, ``controller``) in a hand-written fmpy loop: Jacobi, per step
    one setReal, doStep and getReal per FMU (5 values read). Unpacks them in every run."""
    opened = {
        name: open_fmu(fmu_files[name], name, stop, params.get(name))
        for name in ("plant", "controller")
    }
    fmus = {name: fmu for name, (fmu, _) in opened.items()}
    vrs = {name: table for name, (_, table) in opened.items()}
    plant, ctrl = fmus["plant"], fmus["controller"]
    p_out = [vrs["plant"][n][0] for n in LOOP_NAMES["p_out"]]
    c_in = [vrs["controller"][n][0] for n in LOOP_NAMES["c_in"]]
    c_out = [vrs["controller"][n][0] for n in LOOP_NAMES["c_out"]]
    p_in = [vrs["plant"][n][0] for n in LOOP_NAMES["p_in"]]
    n = round(stop / STEP)
    log = np.empty((n + 1, 5))
    x = plant.getReal(p_out)
    u = ctrl.getReal(c_out)
    for k in range(n + 1):
        log[k, :3], log[k, 3:] = x, u
        if k == n:
            break
        t = k * STEP
        ctrl.setReal(c_in, x)
        plant.setReal(p_in, u[:1])
        ctrl.doStep(t, STEP)
        plant.doStep(t, STEP)
        x = plant.getReal(p_out)
        u = ctrl.getReal(c_out)
    for fmu in fmus.values():
        fmu.terminate()
        fmu.freeInstance()


def plain_fmpy_loop(ssp: Path, stop: float, parameters: bool = True) -> None:
    """(b): the package's FMU pair in :func:`fmpy_pair_loop`, with the package's nominal
    plant and NDO-ANC parameter sets (``parameters=False``: none, for the null FMUs)."""
    params = _parameters(ssp) if parameters else {}
    workdir = ssp.parent / "bench_fmus"
    with zipfile.ZipFile(ssp) as zf:
        for name in ("plant", "controller"):
            zf.extract(f"resources/{name}.fmu", workdir)
    files = {name: workdir / "resources" / f"{name}.fmu" for name in ("plant", "controller")}
    fmpy_pair_loop(files, stop, params)


def run_core(stop: float) -> None:
    from ehss_fmu.loop import simulate

    assert simulate("ndo_anc", REFERENCE, stop).error is None


def fmpy_package(ssp: Path) -> Path:
    """The same system for fmpy's simulate_ssp: the SSD without the unconnected inputs.

    fmpy 0.3.32 wires every unconnected input connector to the source of the last
    connection it saw (plant.F_ext <- controller.u, the controller's bound inputs <-
    plant.p_L), so the full SSD would run another system there (docs/design.md).
    """
    from ehss_fmu.fmi.build import pack_ssp
    from ehss_fmu.fmi.ssp import system_description

    name = "ehss_fmpy.ssp"
    fmus = {n: ssp.parent / f"{n}.fmu" for n in ("plant", "controller")}
    return pack_ssp(ssp.parent, fmus, name, system_description(fed_inputs_only=True))


def run_fmpy_ssp(ssp: Path, stop: float) -> None:
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    params = ParameterSet(name="explicit")
    for comp, values in _parameters(ssp).items():
        for name, value in values.items():
            if isinstance(value, str):
                continue  # fmpy's set_value has no String branch; the defaults match
            kind = "Integer" if isinstance(value, int) else "Real"
            params.parameters.append(Parameter(name=f"{comp}.{name}", type=kind, value=value))
    simulate_ssp(str(ssp), stop_time=stop, step_size=STEP, parameter_set=params)


def run_libcosim(ssp: Path, stop: float) -> None:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp))
    assert ex.simulate_until(target_time=round(stop * 1e9))


# --- The host floors: null FMUs with the connected variables of ours ----------------

#: The null FMUs' model identifiers per component and kind.
NULL_IDS = {
    "C": {"plant": "NullPlantC", "controller": "NullControllerC"},
    "pythonfmu": {"plant": "NullPlantPy", "controller": "NullControllerPy"},
}


def _connected(ssp: Path) -> dict[str, list[tuple[str, str, str, str | None, float]]]:
    """Per component, (name, causality, variability, initial, start) of the variables the
    plain loop exchanges (:data:`LOOP_NAMES`), as our FMUs' model descriptions write them
    (``initial`` None where they leave it out), in their order there."""
    import io
    import xml.etree.ElementTree as ET

    wanted = {
        "plant": set(LOOP_NAMES["p_out"]) | set(LOOP_NAMES["p_in"]),
        "controller": set(LOOP_NAMES["c_in"]) | set(LOOP_NAMES["c_out"]),
    }
    out = {}
    with zipfile.ZipFile(ssp) as zf:
        for comp in ("plant", "controller"):
            with zipfile.ZipFile(io.BytesIO(zf.read(f"resources/{comp}.fmu"))) as fmu:
                root = ET.fromstring(fmu.read("modelDescription.xml"))
            out[comp] = [
                (
                    v.get("name"),
                    v.get("causality", "local"),
                    v.get("variability", "continuous"),
                    v.get("initial"),
                    float(v.find("Real").get("start", "0")),
                )
                for v in root.iter("ScalarVariable")
                if v.get("name") in wanted[comp]
            ]
            assert {v[0] for v in out[comp]} == wanted[comp], out[comp]
    return out


def _null_model_description(identifier: str, variables: list) -> str:
    """A co-simulation model description of ``variables`` (value reference = index)."""
    rows, outputs = [], []
    for i, (name, causality, variability, initial, start) in enumerate(variables):
        init = f' initial="{initial}"' if initial else ""
        # FMI 2.0: no start for initial = calculated (an output's default initial).
        calculated = initial == "calculated" or (causality == "output" and not initial)
        real = "<Real/>" if calculated else f'<Real start="{start!r}"/>'
        rows.append(
            f'    <ScalarVariable name="{name}" valueReference="{i}" causality="{causality}" '
            f'variability="{variability}"{init}>{real}</ScalarVariable>'
        )
        if causality == "output":
            outputs.append(f'      <Unknown index="{i + 1}"/>')
    body, outs = "\n".join(rows), "\n".join(outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{identifier}" guid="{{null-{identifier}}}"
  generationTool="ehss-fmu bench/null_fmu.c" variableNamingConvention="flat">
  <CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
{body}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outs}
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def null_c_fmu(folder: Path, identifier: str, variables: list) -> Path:
    """The FMU of ``bench/null_fmu.c`` for ``variables``, compiled into ``folder``."""
    import fmpy

    headers = Path(fmpy.__file__).parent / "c-code"
    work = folder / identifier
    (work / "binaries" / "linux64").mkdir(parents=True)
    starts = ",".join(repr(v[4]) for v in variables)
    cmd = ["gcc", "-O2", "-shared", "-fPIC", f"-I{headers}", f"-DNULL_NVARS={len(variables)}"]
    cmd += [f"-DNULL_STARTS={starts}", str(Path(__file__).parent / "null_fmu.c")]
    cmd += ["-o", str(work / "binaries" / "linux64" / f"{identifier}.so")]
    subprocess.run(cmd, check=True)
    (work / "modelDescription.xml").write_text(_null_model_description(identifier, variables))
    fmu = folder / f"{identifier}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(work.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(work).as_posix())
    return fmu


def null_pythonfmu_fmu(folder: Path, identifier: str, variables: list) -> Path:
    """A bare ``pythonfmu.Fmi2Slave`` with ``variables`` (Real) and a ``do_step`` that
    does nothing, built by plain pythonfmu (its own binary: no FMI shim) into ``folder``."""
    from pythonfmu.builder import FmuBuilder

    lines = [
        "from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real",
        "",
        "",
        f"class {identifier}(Fmi2Slave):",
        "    def __init__(self, **kwargs):",
        "        super().__init__(**kwargs)",
    ]
    for name, causality, variability, initial, start in variables:
        init = f", initial=Fmi2Initial.{initial}" if initial else ""
        lines += [
            f"        self.{name} = {start!r}",
            f"        self.register_variable(Real({name!r}, causality=Fmi2Causality.{causality},"
            f" variability=Fmi2Variability.{variability}{init}))",
        ]
    lines += ["", "    def do_step(self, current_time, step_size):", "        return True", ""]
    script = folder / f"{identifier.lower()}.py"
    script.write_text("\n".join(lines))
    return FmuBuilder.build_FMU(script, dest=folder)


def null_ssp(folder: Path, name: str, fmus: dict[str, Path], variables: dict) -> Path:
    """A package of the null pair, wired as ``ehss.ssp`` (its connections, step size, the
    same SSD writer), without parameter sets."""
    from ehss_fmu.fmi.ssp import CONNECTIONS, component_element, ssd_document

    elements = [
        component_element(comp, [(v[0], v[1]) for v in variables[comp]])
        for comp in ("controller", "plant")
    ]
    sub = folder / name
    sub.mkdir()
    path = sub / f"{name}.ssp"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", ssd_document(name, elements, CONNECTIONS))
        for comp, fmu in fmus.items():
            zf.write(fmu, f"resources/{comp}.fmu")
    return path


def null_packages(ssp: Path, folder: Path) -> dict[str, Path]:
    """Kind (``C``, ``pythonfmu``) -> the null pair's package, built in ``folder``."""
    variables = _connected(ssp)
    makers = {"C": null_c_fmu, "pythonfmu": null_pythonfmu_fmu}
    out = {}
    for kind, ids in NULL_IDS.items():
        try:
            fmus = {comp: makers[kind](folder, ids[comp], variables[comp]) for comp in ids}
            out[kind] = null_ssp(folder, f"null_{kind.lower()}", fmus, variables)
        except Exception as exc:  # report: its floor rows then fail
            print(f"null {kind} FMUs: build failed: {exc}", flush=True)
    return out


def _mean_p99(samples: list[float]) -> tuple[float, float]:
    """(mean, 99th percentile) [us] of durations in seconds."""
    arr = np.array(samples) * 1e6
    return float(arr.mean()), float(np.percentile(arr, 99))


def _best(passes: list[tuple[float, float]]) -> tuple[float, float]:
    """The smallest mean and the smallest p99 over passes."""
    return min(m for m, _ in passes), min(p for _, p in passes)


def step_costs(stop: float, repeat: int) -> dict[str, tuple[float, float]]:
    """Mean and p99 [us] of one controller step per algorithm and of one plant step.

    Each controller step is timed inside its own closed loop (``loop.simulate``, NDO-ANC's
    benchmark reference on the nominal plant, the plant's steps not counted): a replay of
    recorded measurements would not answer the commands, which NDO-ANC's valve-gain
    estimate reads as a lagging valve. Each statistic is the smallest over
    ``max(repeat, 5)`` passes: on a shared machine a pass that the scheduler interrupts
    (4 ms time slices) says nothing about the step.
    """
    from ehss_fmu.control import make_controller
    from ehss_fmu.control.gains import ALGORITHMS, valve_design_gains
    from ehss_fmu.loop import simulate
    from ehss_fmu.model.params import RIG_VALVE, InitialState, ValveParams
    from ehss_fmu.model.plant import Plant, PlantModel, rig_plant
    from ehss_fmu.signals import make_reference

    ref = make_reference(REFERENCE)
    run = simulate("ndo_anc", ref, stop)
    commands = run["plant.u"].tolist()
    n = len(commands)
    clock = time.perf_counter
    out = {}
    repeat = max(repeat, 5)

    def closed_loop(algorithm: str, gains, model) -> tuple[float, float]:
        passes = []
        for _ in range(repeat):
            ctrl = make_controller(algorithm, gains)
            step, samples = ctrl.step, []

            def timed(t, measurements, reference, step=step, samples=samples):
                t0 = clock()
                u = step(t, measurements, reference)
                samples.append(clock() - t0)
                return u

            ctrl.step = timed
            simulate(ctrl, ref, stop, plant=model)
            passes.append(_mean_p99(samples))
        return _best(passes)

    for algorithm in ALGORITHMS:
        out[f"controller step {algorithm}"] = closed_loop(algorithm, None, None)
    # NDO-ANC's spool models on closed loops with a servo valve: the valve design's bank and
    # its single compensator on the rig's plant, the default set's lag bank (nothing
    # declared) on a 64 Hz valve.
    rig = valve_design_gains()
    cases = (
        ("controller step ndo_anc, bank", rig, rig_plant(0)),
        ("controller step ndo_anc, one compensator", rig.replace(valve_bank=0), rig_plant(0)),
        ("controller step ndo_anc, lag bank", None,
         PlantModel(valve=ValveParams(2.0 * math.pi * 64.0, 0.7))),
    )  # fmt: skip
    for label, gains, model in cases:
        out[label] = closed_loop("ndo_anc", gains, model)
    # The same commands on the ideal-valve plant, with the rig's valve, and on the rig's
    # plant (valve, Stribeck friction, disturbances): what the valve costs.
    models = (
        ("plant step (1 ms)", PlantModel()),
        ("plant step, rig valve", PlantModel(valve=RIG_VALVE)),
        ("plant step, rig plant", rig_plant(0)),
    )
    for label, model in models:
        passes = []
        for _ in range(repeat):
            plant = Plant(model, InitialState(y_0=float(run["plant.y"][0])))
            samples = []
            for k in range(n - 1):
                t0 = clock()
                plant.step(k * STEP, STEP, commands[k])
                samples.append(clock() - t0)
            passes.append(_mean_p99(samples))
        out[label] = _best(passes)
    return out


def plant_accuracy(stop: float) -> dict[str, float]:
    """Max error / range over (y, v, p_L) of the closed loop's plant against Radau."""
    from scipy.integrate import solve_ivp

    from ehss_fmu.control.factory import make_controller
    from ehss_fmu.control.gains import rig_gains
    from ehss_fmu.loop import constraint_stress, simulate
    from ehss_fmu.model.params import PAPER_DISTURBANCE, RIG_SENSORS
    from ehss_fmu.model.plant import PlantModel, rhs, rig_plant, valve_opening
    from ehss_fmu.signals import SIGNALS

    out = {}
    for scenario in [*SIGNALS, "stress", "rig sine"]:
        if scenario == "stress":
            run = constraint_stress("ndo_anc", stop)
            model = PlantModel(disturbance=PAPER_DISTURBANCE)
        elif scenario == "rig sine":  # spool, Stribeck friction, noisy sensors, rig gains
            model = rig_plant(0)
            ctrl = make_controller("ndo_anc", rig_gains("ndo_anc"), velocity_source="estimated")
            run = simulate(ctrl, "sine", stop, plant=model, sensors=RIG_SENSORS)
        else:
            run = simulate("ndo_anc", scenario, stop)
            model = PlantModel()
        ours = np.column_stack([run["plant.y"], run["plant.v"], run["plant.p_L"]])
        theirs = [np.r_[ours[0], 0.0, 0.0] if model.has_valve else ours[0]]
        for k, u in enumerate(run["plant.u"][:-1]):
            x_v = valve_opening(float(u), model.params)
            if model.has_valve:  # the spool's (x_v, w_v) too; x_v is then its command
                g = model.rhs_valve
                f = lambda tt, x, x_v=x_v, g=g: g(tt, *x, x_v, 0.0)  # noqa: E731
                atol = [1e-13, 1e-11, 1e-2, 1e-14, 1e-11]
            else:
                f = lambda tt, x, x_v=x_v, m=model: rhs(tt, x[0], x[1], x[2], x_v, 0.0, m)  # noqa: E731
                atol = [1e-13, 1e-11, 1e-2]
            sol = solve_ivp(
                f, (k * STEP, (k + 1) * STEP), theirs[-1], method="Radau", rtol=1e-10, atol=atol
            )
            theirs.append(sol.y[:, -1])
        ref = np.array(theirs)[:, :3]
        span = ref.max(axis=0) - ref.min(axis=0)
        out[scenario] = float(np.max(np.max(np.abs(ours - ref), axis=0) / span))
    return out


def _key(label: str) -> str:
    """A row's key: ``(b)``, ``(b-floor C)``, ..."""
    return label[: label.index(")") + 1]


def _wanted(rows: set[str] | None, key: str) -> bool:
    return rows is None or key.strip("()") in rows


#: What ``--rows`` can name: the cases' keys without brackets, and the other sections.
ROW_KEYS = ("a", "a1", "a2", "a3", "a4", "a-floor C", "a-floor pythonfmu")
ROW_KEYS += ("b", "b2", "b-floor C", "b-floor pythonfmu", "c", "d", "d2", "d-floor C")
ROW_KEYS += ("d-floor pythonfmu", "e", "steps", "py", "accuracy")
#: The rows whose set-up is large: their stepping-only rate is printed.
STEADY = ("(a)", "(a3)", "(a4)", "(a-floor C)", "(a-floor pythonfmu)")
STEADY += ("(b)", "(b2)", "(d)", "(d2)", "(b-floor C)", "(b-floor pythonfmu)")
STEADY += ("(d-floor C)", "(d-floor pythonfmu)")
#: The rows that run on the calling thread only (libcosim steps on worker threads).
ON_THREAD = ("(a)", "(a1)", "(a2)", "(a3)", "(a4)", "(a-floor C)", "(a-floor pythonfmu)")
ON_THREAD += ("(b)", "(b2)", "(c)", "(b-floor C)", "(b-floor pythonfmu)")


def python_steps(run):
    """``run`` with the FMI shim's compiled steps off (every step in the slaves' Python)."""
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    def case(t: float) -> None:
        before = os.environ.get(NO_COMPILED_STEP)
        os.environ[NO_COMPILED_STEP] = "1"
        try:
            run(t)
        finally:
            if before is None:
                os.environ.pop(NO_COMPILED_STEP, None)
            else:
                os.environ[NO_COMPILED_STEP] = before

    return case


def _floor_summary(stop: float, runs: dict[str, tuple[float, float]], tag: str) -> None:
    """Each row against its floors, and the decomposition of its step (from the best
    runs: ``runs[key] = (wall, set-up)`` [s])."""
    n = round(stop / STEP)

    def per_step(key: str) -> float | None:  # [us], stepping only
        wall, set_up = runs.get(key, (0.0, 0.0))
        return 1e6 * (wall - set_up) / n if 0.0 < set_up < wall else None

    for row, host in (("(a)", "a"), ("(b)", "b"), ("(d)", "d")):
        c_key, py_key = f"({host}-floor C)", f"({host}-floor pythonfmu)"
        if c_key not in runs and py_key not in runs:
            continue
        ratios = []
        for key, name in ((c_key, "C"), (py_key, "pythonfmu")):
            if row in runs and key in runs:
                whole = runs[key][0] / runs[row][0]
                ratios.append(f"{name} floor {whole:.2f} (whole run)")
                if per_step(row) and per_step(key):
                    ratios[-1] += f" {per_step(key) / per_step(row):.2f} (stepping only)"
        if ratios:
            print(f"{row}'s speed / its floors' [{tag}]: " + ", ".join(ratios), flush=True)
        parts = []
        c_step, py_step, own = per_step(c_key), per_step(py_key), per_step(row)
        if c_step is not None:
            parts.append(f"host {c_step:.1f} us/step (C floor, stepping only)")
        set_ups = [(k, runs[k][1]) for k in (c_key, py_key, row) if k in runs]
        parts.append("set-up " + ", ".join(f"{k} {1e3 * v:.1f} ms" for k, v in set_ups))
        if c_step is not None and py_step is not None:
            parts.append(f"pythonfmu's extra {py_step - c_step:.1f} us/step")
        if py_step is not None and own is not None:
            parts.append(f"{row} beyond the pythonfmu floor {own - py_step:.1f} us/step")
        print(f"{row} decomposition [{tag}]: " + "; ".join(parts), flush=True)
    if any(f"({h}-floor pythonfmu)" in runs for h in "abd"):
        print(
            "    (the pythonfmu floor is plain pythonfmu's binary: every get/set through "
            "Python, a thread state made per call from libcosim's workers; our FMUs' FMI "
            "shim answers get/set in C and keeps one per thread, so (a), (b) and (d) may beat it)",
            flush=True,
        )


def measure(ssp: Path, stop: float, repeat: int, tag: str, rows: set[str] | None = None) -> None:
    """Print the speed of every case (of ``rows``: keys without brackets; all if None),
    their ratios, the floors' summary and the step costs."""
    import tempfile

    fmpy_ssp = fmpy_package(ssp)
    floors_dir = tempfile.TemporaryDirectory(prefix="bench_null_")
    wants_floor = rows is None or any("floor" in r for r in rows)
    null = null_packages(ssp, Path(floors_dir.name)) if wants_floor else {}

    def on_null(run, kind: str, *args):
        def case(t: float) -> None:
            if kind not in null:
                raise RuntimeError(f"no null {kind} FMUs (their build failed)")
            run(null[kind], t, *args)

        return case

    cases = {
        "(a) FMU pair, our master": lambda t: run_master(ssp, t),
        "(a1) our master, first run of package": lambda t: run_master(ssp, t, fresh=True),
        "(a2) our master, no fast values": lambda t: run_master(ssp, t, fast_values=False),
        "(a3) our master, Python stepping loop": lambda t: run_master(ssp, t, compiled_loop=False),
        "(a4) our master, no compiled steps": python_steps(lambda t: run_master(ssp, t)),
        "(a-floor C) our master, null C": on_null(run_master, "C"),
        "(a-floor pythonfmu) our master, null": on_null(run_master, "pythonfmu"),
        "(b) FMU pair, plain fmpy loop": lambda t: plain_fmpy_loop(ssp, t),
        "(b2) plain fmpy loop, no compiled steps": python_steps(lambda t: plain_fmpy_loop(ssp, t)),
        "(b-floor C) plain fmpy loop, null C": on_null(plain_fmpy_loop, "C", False),
        "(b-floor pythonfmu) plain fmpy loop, null": on_null(plain_fmpy_loop, "pythonfmu", False),
        "(c) in-process core loop": run_core,
        "(d) libcosim": lambda t: run_libcosim(ssp, t),
        "(d2) libcosim, no compiled steps": python_steps(lambda t: run_libcosim(ssp, t)),
        "(d-floor C) libcosim, null C": on_null(run_libcosim, "C"),
        "(d-floor pythonfmu) libcosim, null": on_null(run_libcosim, "pythonfmu"),
        "(e) fmpy.ssp.simulate_ssp": lambda t: run_fmpy_ssp(fmpy_ssp, t),
    }
    # The stepping rate without the set-up (unpacking, loading, instantiating): the run's
    # time less that of a one-step run, for the engines whose set-up is large.
    rates, runs = {}, {}
    run_master(ssp, STEP)  # (a) is the package's second and later runs in a process
    for label, fn in cases.items():
        key = _key(label)
        if not _wanted(rows, key):
            continue
        name = f"{label} [{tag}]"
        try:
            wall, worst, cpu = best_of(lambda fn=fn: fn(stop), repeat)
            one_step = lambda fn=fn: fn(STEP)  # noqa: E731
            set_up = best_of(one_step, max(repeat, 5))[0] if key in STEADY else 0.0
        except Exception as exc:  # report, do not hide, a case that cannot run
            print(f"{name:46s} failed: {exc}", flush=True)
            continue
        rates[label] = stop / wall
        runs[key] = (wall, set_up)
        # CPU time of this thread: what an idle machine would give, for the cases that
        # run on the calling thread only (libcosim steps its FMUs on worker threads).
        extra = f"   cpu {stop / cpu:7.2f} x" if key in ON_THREAD else ""
        print(
            f"{name:46s} {wall:8.3f} s wall  ->  {rates[label]:7.2f} x real time "
            f"(slowest {stop / worst:6.2f} x){extra}",
            flush=True,
        )
        if 0.0 < set_up < wall:
            print(
                f"{'    stepping only':46s} {stop / (wall - set_up):7.2f} x real time "
                f"(set-up, a one-step run: {1e3 * set_up:5.1f} ms)",
                flush=True,
            )
    base = rates.get("(a) FMU pair, our master")
    if base:
        ratios = ", ".join(f"{_key(k)} {v / base:.2f}" for k, v in rates.items())
        print(f"ratios to (a) [{tag}]: {ratios}", flush=True)
    _floor_summary(stop, runs, tag)
    floors_dir.cleanup()
    if _wanted(rows, "(steps)"):
        for label, (mean, p99) in step_costs(stop, repeat).items():
            print(f"{label + f' [{tag}]':46s} mean {mean:6.1f} us   p99 {p99:6.1f} us", flush=True)


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("build"))
    parser.add_argument("--accuracy-stop", type=float, default=0.5)
    parser.add_argument(
        "--rows",
        default="all",
        help="comma-separated rows to run, keys without brackets ("
        + ",".join(k for k in ROW_KEYS if k not in ("steps", "py", "accuracy"))
        + "), and 'steps' (step costs), 'py' (the pure-Python child), 'accuracy'; "
        "default all",
    )
    parser.add_argument("--only-python", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    rows = None if args.rows == "all" else {r.strip() for r in args.rows.split(",")}
    unknown = sorted((rows or set()) - set(ROW_KEYS))
    if unknown:
        parser.error(f"--rows: unknown {', '.join(unknown)}; allowed: {', '.join(ROW_KEYS)}")
    from ehss_fmu.fmi.build import ensure_built

    try:
        from ehss_fmu.model import kernel
    except ImportError:  # a checkout from before the kernel: it measures the same way
        kernel = None
    ssp = ensure_built(args.out)["ssp"]
    if args.only_python:  # the child of the run below
        measure(ssp, args.stop, args.repeat, "py", rows)
        return
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"# {stamp}, {platform.node()}, {platform.processor() or platform.machine()}, ", end="")
    print(f"{os.cpu_count()} CPUs, Python {platform.python_version()}; ", end="")
    print(f"{args.stop:g} s of {REFERENCE}, 1 ms steps, best of {args.repeat}", flush=True)
    if kernel is not None and kernel.available():
        measure(ssp, args.stop, args.repeat, "C", rows)
        if rows is None or "py" in rows:
            child = [sys.executable, __file__, "--only-python", "--stop", str(args.stop)]
            child += ["--repeat", str(args.repeat), "--out", str(args.out)]
            child += ["--rows", args.rows]
            subprocess.run(child, check=True, env={**os.environ, "EHSS_PURE_PYTHON": "1"})
    else:
        print("plant kernel not built (no C compiler): the pure-Python path only")
        measure(ssp, args.stop, args.repeat, "py", rows)
    if rows is None or "accuracy" in rows:
        for scenario, rel in plant_accuracy(args.accuracy_stop).items():
            print(f"plant vs Radau, {scenario:18s} max error / range {rel:.2e}")


if __name__ == "__main__":
    main()
