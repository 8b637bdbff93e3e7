"""Benchmark: what one ``fmi2DoStep`` of our FMUs costs, beside a bare pythonfmu slave's.

Each FMU is instantiated through fmpy and initialised with its defaults (the plant at rest,
the controller on ``arctan_sine`` with its inputs held at their start values, so that it
commands its limit), then stepped ``--steps`` times through the raw ctypes function
(``fmi2DoStep`` without fmpy's wrapper), interleaved over ``--repeat`` rounds with two bare
``pythonfmu.Fmi2Slave`` FMUs that register the same connected variables and do nothing in
``do_step`` (bench/cosim.py's null pythonfmu pair); ours take the FMI shim's compiled
steps where they apply (``EHSS_NO_COMPILED_STEP=1``: every step through the slaves'
Python). Then the in-process pieces of a step (no FMI): the plant's ``Plant.step`` and
``flow``, the sensors, the reference jet, the controller's ``step`` and the copy of its
internals; and the two slave classes built
in-process in a closed loop on ``arctan_sine``, each ``do_step`` beside the core step inside
it (their difference: the slave's own Python). Prints best and median per call [us].

Usage::

    python bench/slave_step.py [--steps 2000] [--repeat 5] [--out build]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import timeit
import zipfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/cosim.py
import cosim

from ehss_fmu.control import make_controller
from ehss_fmu.fmi.build import ensure_built
from ehss_fmu.fmi.controller_slave import ControllerSlave
from ehss_fmu.fmi.plant_slave import PlantSlave
from ehss_fmu.model.params import SensorParams
from ehss_fmu.model.plant import Plant, PlantModel
from ehss_fmu.model.sensors import Sensors
from ehss_fmu.signals import SIGNALS

STEP = 1e-3


def fmi_steps(ssp: Path, steps: int, repeat: int) -> dict[str, list[float]]:
    """Per FMU, the cost [us] of one raw ``fmi2DoStep`` in each round."""
    work = Path(tempfile.mkdtemp(prefix="bench_slave_"))
    variables = cosim._connected(ssp)
    files = {}
    with zipfile.ZipFile(ssp) as zf:
        for comp in ("plant", "controller"):
            zf.extract(f"resources/{comp}.fmu", work / "ours")
            files[f"ours: {comp}"] = work / "ours" / "resources" / f"{comp}.fmu"
            ident = cosim.NULL_IDS["pythonfmu"][comp]
            files[f"bare pythonfmu: {comp}"] = cosim.null_pythonfmu_fmu(
                work, ident, variables[comp]
            )
    fmus = {label: cosim.open_fmu(path, label.split(": ")[1])[0] for label, path in files.items()}
    out: dict[str, list[float]] = {label: [] for label in fmus}
    t = 0.0
    for _ in range(repeat):
        for label, fmu in fmus.items():
            do_step, component = fmu.fmi2DoStep, fmu.component
            t0 = time.perf_counter()
            for k in range(steps):
                do_step(component, t + k * STEP, STEP, 1)
            out[label].append((time.perf_counter() - t0) / steps * 1e6)
        t += steps * STEP
    for fmu in fmus.values():
        fmu.terminate()
        fmu.freeInstance()
    return out


def core_pieces(steps: int, repeat: int) -> dict[str, list[float]]:
    """The cost [us] of each in-process piece of the two slaves' steps, per round."""
    plant = Plant(PlantModel())
    sensors = Sensors(SensorParams())
    controller = make_controller("ndo_anc")
    reference = SIGNALS["arctan_sine"]()
    clock = [0.0]
    values: dict[str, float] = {}

    def plant_step() -> None:
        plant.step(clock[0], STEP, 1.0, 0.0)
        clock[0] += STEP

    def controller_step() -> None:
        controller.step(clock[0], plant.state, reference(clock[0]))
        clock[0] += STEP

    pieces = {
        "Plant.step (1 ms, u = 1 V)": plant_step,
        "Plant.flow": lambda: plant.flow(1.0),
        "Sensors.measure": lambda: sensors.measure(0.01, 1e5),
        "reference jet (arctan_sine)": lambda: reference(0.123),
        "NDO-ANC step": controller_step,
        "internals copied into the values": lambda: values.update(controller.internals()),
    }
    return {
        name: [t / steps * 1e6 for t in timeit.repeat(fn, number=steps, repeat=repeat)]
        for name, fn in pieces.items()
    }


def slave_bookkeeping(steps: int, repeat: int) -> dict[str, list[float]]:
    """Per slave, the cost [us] of its ``do_step`` and of the core step inside it, in-process
    (no FMI: the slave classes built directly), in a closed loop of the two on
    ``arctan_sine``: the difference is the slave's own Python around its core."""
    root = Path(__file__).resolve().parent.parent
    ctrl = ControllerSlave(instance_name="c", resources=str(root))
    plant = PlantSlave(instance_name="p", resources=str(root))
    for slave in (ctrl, plant):
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
    cv, pv = ctrl.values, plant.values
    spent = {"controller core": 0.0, "plant core": 0.0}

    def timed(fn, key):
        def wrapper(*args):
            t0 = time.perf_counter()
            out = fn(*args)
            spent[key] += time.perf_counter() - t0
            return out

        return wrapper

    ctrl.do_step(0.0, STEP)  # builds the controller
    ctrl.controller.step = timed(ctrl.controller.step, "controller core")
    plant.plant.step = timed(plant.plant.step, "plant core")
    out: dict[str, list[float]] = {
        k: [] for k in ("controller do_step", "controller core", "plant do_step", "plant core")
    }
    t = STEP
    for _ in range(repeat):
        spent.update({"controller core": 0.0, "plant core": 0.0})
        wall = {"controller do_step": 0.0, "plant do_step": 0.0}
        for _ in range(steps):
            cv["y"], cv["v"], cv["p_L"] = pv["y"], pv["v"], pv["p_L"]
            pv["u"] = cv["u"]
            t0 = time.perf_counter()
            ctrl.do_step(t, STEP)
            t1 = time.perf_counter()
            plant.do_step(t, STEP)
            wall["controller do_step"] += t1 - t0
            wall["plant do_step"] += time.perf_counter() - t1
            t += STEP
        for key, total in (*wall.items(), *spent.items()):
            out[key].append(total / steps * 1e6)
    return out


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("build"))
    args = parser.parse_args()
    ssp = ensure_built(args.out)["ssp"]
    for title, result in (
        (
            f"one raw fmi2DoStep, {args.steps} calls per round",
            fmi_steps(ssp, args.steps, args.repeat),
        ),
        ("in-process pieces of a step", core_pieces(args.steps, args.repeat)),
        ("in-process slaves in a closed loop", slave_bookkeeping(args.steps, args.repeat)),
    ):
        print(f"# {title}, best / median of {args.repeat} rounds [us]")
        for label, costs in result.items():
            print(f"{label:40s} {min(costs):7.2f} / {statistics.median(costs):7.2f}", flush=True)


if __name__ == "__main__":
    main()
