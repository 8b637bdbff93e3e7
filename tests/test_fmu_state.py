"""FMUs in a host's hands: complete state save/restore, reset, many instances."""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from ehss_fmu.loop import simulate
from ehss_fmu.model.params import PlantParams
from ehss_fmu.model.plant import PlantModel

pytestmark = pytest.mark.fmu
H = 1e-3


class Unit:
    """One FMU instance driven by hand through fmpy's FMU2Slave."""

    def __init__(self, fmu: Path, name: str, unzipped: dict, callbacks=None):
        """``callbacks``: fmi2CallbackFunctions for the instance (default: fmpy's, no
        logging); given, the FMU logs through them."""
        md = read_model_description(str(fmu))
        if fmu not in unzipped:
            unzipped[fmu] = extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.types = {v.name: v.type for v in md.modelVariables}
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzipped[fmu],
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=callbacks, loggingOn=callbacks is not None)

    def init(self, **params) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for key, value in params.items():
            if self.types[key] == "String":
                self.fmu.setString([self.vr[key]], [value])
            elif self.types[key] == "Integer":
                self.fmu.setInteger([self.vr[key]], [value])
            else:
                self.fmu.setReal([self.vr[key]], [value])
        self.fmu.exitInitializationMode()

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))


def loop(plant: Unit, ctrl: Unit, k0: int, k1: int) -> np.ndarray:
    """Jacobi steps k0..k1-1; returns rows (y, v, p_L, u) at each step's start."""
    rows = []
    for k in range(k0, k1):
        y, v, p = plant.get("y", "v", "p_L")
        (u,) = ctrl.get("u")
        rows.append((y, v, p, u))
        ctrl.set(y=y, v=v, p_L=p)
        plant.set(u=u)
        ctrl.fmu.doStep(k * H, H)
        plant.fmu.doStep(k * H, H)
    return np.array(rows)


@pytest.fixture(params=["measured", "estimated"])
def pair(fmu_dir: Path, request):
    """Plant and controller (with each velocity source: the observer's state is saved)."""
    unz: dict = {}
    plant = Unit(fmu_dir / "plant.fmu", "plant", unz)
    ctrl = Unit(fmu_dir / "controller.fmu", "controller", unz)
    plant.init()
    ctrl.init(reference="sine", velocity_source=request.param)
    ctrl.source = request.param
    yield plant, ctrl
    for unit in (plant, ctrl):
        unit.fmu.terminate()
        unit.fmu.freeInstance()


def test_get_set_state_replays_bit_identically(pair) -> None:
    plant, ctrl = pair
    loop(plant, ctrl, 0, 150)
    states = plant.fmu.getFMUstate(), ctrl.fmu.getFMUstate()
    first = loop(plant, ctrl, 150, 300)
    plant.fmu.setFMUstate(states[0])
    ctrl.fmu.setFMUstate(states[1])
    again = loop(plant, ctrl, 150, 300)
    assert np.array_equal(first, again)
    plant.fmu.freeFMUstate(states[0])
    ctrl.fmu.freeFMUstate(states[1])


def test_serialized_state_continues_in_a_fresh_instance(pair, fmu_dir: Path) -> None:
    plant, ctrl = pair
    loop(plant, ctrl, 0, 120)
    blobs = []
    for unit in (plant, ctrl):
        state = unit.fmu.getFMUstate()
        blobs.append(unit.fmu.serializeFMUstate(state))
        unit.fmu.freeFMUstate(state)
    reference = loop(plant, ctrl, 120, 260)
    unz: dict = {}
    plant2 = Unit(fmu_dir / "plant.fmu", "plant2", unz)
    ctrl2 = Unit(fmu_dir / "controller.fmu", "controller2", unz)
    plant2.init()
    ctrl2.init(reference="sine", velocity_source=ctrl.source)
    for unit, blob in ((plant2, blobs[0]), (ctrl2, blobs[1])):
        state = unit.fmu.deSerializeFMUstate(blob)
        unit.fmu.setFMUstate(state)
        unit.fmu.freeFMUstate(state)
    assert np.array_equal(loop(plant2, ctrl2, 120, 260), reference)
    for unit in (plant2, ctrl2):
        unit.fmu.terminate()
        unit.fmu.freeInstance()


def test_reset_returns_to_the_initial_state(pair) -> None:
    plant, ctrl = pair
    fresh = loop(plant, ctrl, 0, 100)
    for unit in (plant, ctrl):
        unit.fmu.reset()
    plant.init()
    ctrl.init(reference="sine", velocity_source=ctrl.source)
    assert np.array_equal(loop(plant, ctrl, 0, 100), fresh)


def test_restoring_a_state_of_another_algorithm_continues_it(pair) -> None:
    """A state saved under one algorithm, restored after the instance was reset to another
    (other internals: pid has 3, smc 4, the estimator adds 2): the restored controller
    continues as it would have, its internals published under its own names."""
    plant, ctrl = pair
    for unit in (plant, ctrl):
        unit.fmu.reset()
    plant.init()
    ctrl.init(reference="sine", algorithm="pid", velocity_source=ctrl.source)
    loop(plant, ctrl, 0, 60)
    states = plant.fmu.getFMUstate(), ctrl.fmu.getFMUstate()
    expected = loop(plant, ctrl, 60, 120)
    for unit in (plant, ctrl):
        unit.fmu.reset()
    plant.init()
    ctrl.init(reference="sine", algorithm="smc", velocity_source=ctrl.source)
    loop(plant, ctrl, 0, 30)
    plant.fmu.setFMUstate(states[0])
    ctrl.fmu.setFMUstate(states[1])
    assert np.array_equal(loop(plant, ctrl, 60, 120), expected)
    for unit, state in zip((plant, ctrl), states, strict=True):
        unit.fmu.freeFMUstate(state)


def test_two_plants_and_two_controllers_stay_independent(fmu_dir: Path) -> None:
    unz: dict = {}
    units = [
        Unit(fmu_dir / f, n, unz)
        for f, n in (
            ("plant.fmu", "p1"),
            ("plant.fmu", "p2"),
            ("controller.fmu", "c1"),
            ("controller.fmu", "c2"),
        )
    ]
    p1, p2, c1, c2 = units
    p1.init()
    p2.init(m=25.0, beta_e=6.0e8)
    c1.init(reference="sine", algorithm="ndo_anc")
    c2.init(reference="sine", algorithm="pid")
    rows = [[], []]
    for k in range(300):  # interleaved: any shared state would mix the two loops
        for i, (p, c) in enumerate(((p1, c1), (p2, c2))):
            rows[i].append(loop(p, c, k, k + 1)[0])
    core1 = simulate("ndo_anc", "sine", 0.299, start_on_reference=True)
    core2 = simulate("pid", "sine", 0.299, plant=PlantModel(PlantParams(m=25.0, beta_e=6.0e8)))
    for r, core in zip(rows, (core1, core2), strict=True):
        r = np.array(r)
        assert np.max(np.abs(r[:, 0] - core.y)) <= 1e-12
        assert np.max(np.abs(r[:, 3] - core.u)) <= 1e-9
    for unit in units:
        unit.fmu.terminate()
        unit.fmu.freeInstance()


def rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc)."""
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def test_200_instantiate_free_cycles_do_not_grow_memory(fmu_dir: Path) -> None:
    unz: dict = {}

    def cycle() -> None:
        unit = Unit(fmu_dir / "controller.fmu", "c", unz)
        unit.init(reference="multisine")
        unit.fmu.doStep(0.0, H)
        unit.fmu.terminate()
        unit.fmu.freeInstance()

    for _ in range(20):  # warm-up: imports, caches, allocator pools
        cycle()
    before = rss_mb()
    for _ in range(200):
        cycle()
    growth = rss_mb() - before
    print(f"RSS growth over 200 instantiate/free cycles: {growth:.2f} MB")
    assert growth < 20.0, growth
