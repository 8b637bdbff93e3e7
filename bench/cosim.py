"""Benchmark: speed of every way to run the same system, step costs and plant accuracy.

Scenario: NDO-ANC on ``arctan_sine``, nominal plant, 1 ms steps, ``--stop`` seconds.

(a) the FMU pair through our fmpy master (``run_ssp`` with its defaults: every connector
    recorded, the path of ``ehss run``; the package unpacked once per process), (a1) the
    same as the first run of a package in a process (unpacked into a fresh folder), (a2)
    the same as (a) with the FMI shim's fast values off (every get/set through Python),
    (b) the FMU pair in a plain fmpy loop (Jacobi, reading the 4 connected outputs and
    y_d: 5 values per step; it unpacks the FMUs in every run), (c) the in-process
    core loop, (d) libcosim on the same ``.ssp``, (e) ``fmpy.ssp.simulate_ssp`` on it
    with the parameter sets passed explicitly (it ignores ParameterBindings). Each is
    run ``--repeat`` times in this one process; the best time counts.

For (a), (b) and (d), whose set-up (unpacking, loading and instantiating the FMUs) is a
large part of a short run, it also prints the set-up (the best time of a one-step run)
and the stepping rate without it: ``stop`` over the run's time less the set-up.

Then the mean and p99 cost of one controller step (every algorithm, measurements of the
closed loop) and of one 1 ms plant step (best of ``--repeat`` passes), and the plant's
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
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
import zipfile
from datetime import datetime, timezone
from pathlib import Path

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


def run_master(ssp: Path, stop: float, fresh: bool = False, fast_values: bool = True) -> None:
    """``run_ssp`` with its defaults (the process's unpacked copy of the package).

    ``fresh``: unpack into a new folder, as the first run of a package in a process does
    (new FMU binaries loaded, model descriptions parsed). ``fast_values=False``: the FMUs
    answer every get/set in Python (``EHSS_NO_FAST_VALUES``, read when an instance is made).
    """
    import tempfile

    from ehss_fmu.cosim.master import run_ssp
    from ehss_fmu.fmi.slave import NO_FAST_VALUES

    before = os.environ.get(NO_FAST_VALUES)
    if not fast_values:
        os.environ[NO_FAST_VALUES] = "1"
    try:
        if fresh:
            with tempfile.TemporaryDirectory(prefix="bench_fresh_") as folder:
                result = run_ssp(ssp, stop_time=stop, unpacked=folder)
        else:
            result = run_ssp(ssp, stop_time=stop)
    finally:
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


def plain_fmpy_loop(ssp: Path, stop: float) -> None:
    """The FMU pair in a hand-written fmpy loop: Jacobi, 5 values read per step."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    params = _parameters(ssp)
    workdir = ssp.parent / "bench_fmus"
    with zipfile.ZipFile(ssp) as zf:
        for name in ("plant", "controller"):
            zf.extract(f"resources/{name}.fmu", workdir)
    fmus, vrs = {}, {}
    for name in ("plant", "controller"):
        path = str(workdir / "resources" / f"{name}.fmu")
        md = read_model_description(path)
        vrs[name] = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=extract(path),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0, stopTime=stop)
        fmu.enterInitializationMode()
        for key, value in params[name].items():
            vr, kind = vrs[name][key]
            {"Real": fmu.setReal, "Integer": fmu.setInteger, "String": fmu.setString}[kind](
                [vr], [value]
            )
        fmu.exitInitializationMode()
        fmus[name] = fmu
    plant, ctrl = fmus["plant"], fmus["controller"]
    p_out = [vrs["plant"][n][0] for n in ("y", "v", "p_L")]
    c_in = [vrs["controller"][n][0] for n in ("y", "v", "p_L")]
    c_out = [vrs["controller"][n][0] for n in ("u", "y_d")]
    p_in = [vrs["plant"]["u"][0]]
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


def _mean_p99(samples: list[float]) -> tuple[float, float]:
    """(mean, 99th percentile) [us] of durations in seconds."""
    arr = np.array(samples) * 1e6
    return float(arr.mean()), float(np.percentile(arr, 99))


def _best(passes: list[tuple[float, float]]) -> tuple[float, float]:
    """The smallest mean and the smallest p99 over passes."""
    return min(m for m, _ in passes), min(p for _, p in passes)


def step_costs(stop: float, repeat: int) -> dict[str, tuple[float, float]]:
    """Mean and p99 [us] of one controller step per algorithm and of one plant step.

    Inputs are those of the closed loop (NDO-ANC on the benchmark reference). Each
    statistic is the smallest over ``max(repeat, 5)`` passes: on a shared machine a pass
    that the scheduler interrupts (4 ms time slices) says nothing about the step.
    """
    from ehss_fmu.control import make_controller
    from ehss_fmu.control.gains import ALGORITHMS
    from ehss_fmu.loop import simulate
    from ehss_fmu.model.params import RIG_VALVE, InitialState
    from ehss_fmu.model.plant import Plant, PlantModel, rig_plant
    from ehss_fmu.signals import make_reference

    ref = make_reference(REFERENCE)
    run = simulate("ndo_anc", ref, stop)
    n = len(run.data)
    # Python floats, as an FMU receives them (numpy scalars would slow the arithmetic).
    columns = (run["plant.y"].tolist(), run["plant.v"].tolist(), run["plant.p_L"].tolist())
    meas = list(zip(*columns, strict=True))
    commands = run["plant.u"].tolist()
    jets = [ref(k * STEP) for k in range(n)]
    clock = time.perf_counter
    out = {}
    repeat = max(repeat, 5)
    for algorithm in ALGORITHMS:
        passes = []
        for _ in range(repeat):
            ctrl = make_controller(algorithm)
            samples = []
            for k in range(n):
                t0 = clock()
                ctrl.step(k * STEP, meas[k], jets[k])
                samples.append(clock() - t0)
            passes.append(_mean_p99(samples))
        out[f"controller step {algorithm}"] = _best(passes)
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

    from ehss_fmu.loop import constraint_stress, simulate
    from ehss_fmu.model.params import PAPER_DISTURBANCE, RIG_SENSORS
    from ehss_fmu.model.plant import PlantModel, rhs, rig_plant, valve_opening
    from ehss_fmu.signals import SIGNALS

    out = {}
    for scenario in [*SIGNALS, "stress", "rig sine"]:
        if scenario == "stress":
            run = constraint_stress("ndo_anc", stop)
            model = PlantModel(disturbance=PAPER_DISTURBANCE)
        elif scenario == "rig sine":  # spool, Stribeck friction, noisy sensors
            model = rig_plant(0)
            run = simulate("ndo_anc", "sine", stop, plant=model, sensors=RIG_SENSORS)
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


def measure(ssp: Path, stop: float, repeat: int, tag: str) -> None:
    """Print the speed of every case, their ratios and the step costs."""
    fmpy_ssp = fmpy_package(ssp)
    cases = {
        "(a) FMU pair, our master": lambda t: run_master(ssp, t),
        "(a1) our master, first run of package": lambda t: run_master(ssp, t, fresh=True),
        "(a2) our master, no fast values": lambda t: run_master(ssp, t, fast_values=False),
        "(b) FMU pair, plain fmpy loop": lambda t: plain_fmpy_loop(ssp, t),
        "(c) in-process core loop": run_core,
        "(d) libcosim": lambda t: run_libcosim(ssp, t),
        "(e) fmpy.ssp.simulate_ssp": lambda t: run_fmpy_ssp(fmpy_ssp, t),
    }
    # The stepping rate without the set-up (unpacking, loading, instantiating): the run's
    # time less that of a one-step run, for the engines whose set-up is large.
    steady = ("(a)", "(b)", "(d)")
    rates = {}
    run_master(ssp, STEP)  # (a) is the package's second and later runs in a process
    for label, fn in cases.items():
        name = f"{label} [{tag}]"
        try:
            wall, worst, cpu = best_of(lambda fn=fn: fn(stop), repeat)
            one_step = lambda fn=fn: fn(STEP)  # noqa: E731
            set_up = best_of(one_step, max(repeat, 5))[0] if label[:3] in steady else 0.0
        except Exception as exc:  # report, do not hide, a case that cannot run
            print(f"{name:40s} failed: {exc}", flush=True)
            continue
        rates[label] = stop / wall
        # CPU time of this thread: what an idle machine would give, for the cases that
        # run on the calling thread only (libcosim steps its FMUs on worker threads).
        on_thread = label[:3] in ("(a)", "(a1", "(a2", "(b)", "(c)")
        extra = f"   cpu {stop / cpu:7.2f} x" if on_thread else ""
        print(
            f"{name:40s} {wall:8.3f} s wall  ->  {rates[label]:7.2f} x real time "
            f"(slowest {stop / worst:6.2f} x){extra}",
            flush=True,
        )
        if 0.0 < set_up < wall:
            print(
                f"{'    stepping only':40s} {stop / (wall - set_up):7.2f} x real time "
                f"(set-up, a one-step run: {1e3 * set_up:5.1f} ms)",
                flush=True,
            )
    base = rates.get("(a) FMU pair, our master")
    if base:
        ratios = ", ".join(f"{k.split()[0]} {v / base:.2f}" for k, v in rates.items())
        print(f"ratios to (a) [{tag}]: {ratios}", flush=True)
    for label, (mean, p99) in step_costs(stop, repeat).items():
        print(f"{label + f' [{tag}]':40s} mean {mean:6.1f} us   p99 {p99:6.1f} us", flush=True)


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("build"))
    parser.add_argument("--accuracy-stop", type=float, default=0.5)
    parser.add_argument("--only-python", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    from ehss_fmu.fmi.build import ensure_built

    try:
        from ehss_fmu.model import kernel
    except ImportError:  # a checkout from before the kernel: it measures the same way
        kernel = None
    ssp = ensure_built(args.out)["ssp"]
    if args.only_python:  # the child of the run below
        measure(ssp, args.stop, args.repeat, "py")
        return
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"# {stamp}, {platform.node()}, {platform.processor() or platform.machine()}, ", end="")
    print(f"{os.cpu_count()} CPUs, Python {platform.python_version()}; ", end="")
    print(f"{args.stop:g} s of {REFERENCE}, 1 ms steps, best of {args.repeat}", flush=True)
    if kernel is not None and kernel.available():
        measure(ssp, args.stop, args.repeat, "C")
        child = [sys.executable, __file__, "--only-python", "--stop", str(args.stop)]
        child += ["--repeat", str(args.repeat), "--out", str(args.out)]
        subprocess.run(child, check=True, env={**os.environ, "EHSS_PURE_PYTHON": "1"})
    else:
        print("plant kernel not built (no C compiler): the pure-Python path only")
        measure(ssp, args.stop, args.repeat, "py")
    for scenario, rel in plant_accuracy(args.accuracy_stop).items():
        print(f"plant vs Radau, {scenario:18s} max error / range {rel:.2e}")


if __name__ == "__main__":
    main()
