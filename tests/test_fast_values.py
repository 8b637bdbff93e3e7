"""The FMI shim's fast values (point 9 of csrc/fmi_shim.c): the shim answers get/set of
the slaves' Real inputs and outputs from a value slab, and every host sees the values of
the forwarded (pure pythonfmu) path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2LastSuccessfulTime,
)

from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.fmi.native import compiler
from ehss_fmu.fmi.slave import NO_FAST_VALUES

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.skipif(compiler() is None, reason="no C compiler: no FMI shim"),
]
H = 1e-3


class Instance:
    """One FMU instance through fmpy, its log messages collected."""

    def __init__(self, fmu: Path, folder: str, name: str = "unit"):
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[str] = []

        def log(env, name, status, category, message):  # the FMI logger's signature
            self.messages.append(message.decode())

        self._logger = fmi2CallbackLoggerTYPE(log)  # kept alive as long as the instance
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = self._logger
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=folder,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def close(self) -> None:
        self.fmu.freeInstance()  # allowed in every state


@pytest.fixture(scope="module")
def unpacked(fmu_dir: Path) -> dict[str, tuple[Path, str]]:
    fmus = {n: fmu_dir / f"{n}.fmu" for n in ("plant", "controller")}
    return {n: (fmu, str(extract(str(fmu)))) for n, fmu in fmus.items()}


def attached(inst: Instance) -> bool:
    return any(m.startswith("fast values:") for m in inst.messages)


@pytest.mark.parametrize("name", ["plant", "controller"])
def test_each_instance_attaches_its_slab_unless_switched_off(
    unpacked, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    fmu, folder = unpacked[name]
    on = Instance(fmu, folder)
    monkeypatch.setenv(NO_FAST_VALUES, "1")
    off = Instance(fmu, folder)
    for inst in (on, off):
        inst.fmu.enterInitializationMode()
    assert attached(on) and not attached(off)
    on.close()
    off.close()


def test_fast_and_forwarded_calls_see_the_same_values(unpacked) -> None:
    """A value set through one path is read back through the other, in every phase."""
    fmu, folder = unpacked["controller"]
    c = Instance(fmu, folder)
    c.fmu.enterInitializationMode()
    assert attached(c)
    c.set(y=0.0123)  # served: the slab
    assert c.get("y", "c_y")[0] == 0.0123  # with a parameter: forwarded to Python
    c.fmu.setReal([c.vr["p_L"], c.vr["c_y"]], [1.5e5, 0.05])  # forwarded, mixed
    assert c.get("p_L") == [1.5e5]  # served
    c.set(y=0.0, p_L=0.0)
    c.fmu.exitInitializationMode()
    for k in range(20):
        c.set(y=1e-4 * k, v=1e-3, p_L=1e4)
        c.fmu.doStep(k * H, H)
        fast = c.get("u", "e", "z_1", "alpha_1", "y_d")
        forwarded = c.get("u", "e", "z_1", "alpha_1", "y_d", "c_y")[:-1]
        assert fast == forwarded
        assert c.get("y") == [1e-4 * k]  # the input the step used
    c.close()


def test_restored_state_and_reset_reach_the_slab(unpacked) -> None:
    fmu, folder = unpacked["plant"]
    p = Instance(fmu, folder)
    p.fmu.enterInitializationMode()
    p.fmu.exitInitializationMode()
    start = p.get("y", "v", "p_L", "u")
    p.set(u=2.0)
    for k in range(5):
        p.fmu.doStep(k * H, H)
    state = p.fmu.getFMUstate()
    saved = p.get("y", "v", "p_L", "u")
    p.set(u=-3.0)
    p.fmu.doStep(5 * H, H)
    assert p.get("y", "v", "p_L", "u") != saved
    p.fmu.setFMUstate(state)
    assert p.get("y", "v", "p_L", "u") == saved  # outputs and the input u restored
    p.fmu.freeFMUstate(state)
    p.fmu.reset()
    p.fmu.setupExperiment(startTime=0.0)
    p.fmu.enterInitializationMode()
    p.fmu.exitInitializationMode()
    assert p.get("y", "v", "p_L", "u") == start
    p.close()


@pytest.mark.parametrize("order", ["jacobi", "gauss_seidel"])
def test_closed_loop_is_bit_identical_with_and_without_fast_values(
    fmu_dir: Path, order: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = {"stop_time": 0.3, "order": order, "overrides": {"controller.reference": "multisine"}}
    fast = run_ssp(fmu_dir / "ehss.ssp", **run)
    monkeypatch.setenv(NO_FAST_VALUES, "1")
    slow = run_ssp(fmu_dir / "ehss.ssp", **run)
    assert fast.error is None and slow.error is None
    assert fast.data.dtype.names == slow.data.dtype.names
    for name in fast.data.dtype.names:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
    assert np.ptp(fast["plant.y"]) > 1e-3  # the loop really moved


def test_instances_freed_right_after_instantiate_or_reset_exit_cleanly(unpacked) -> None:
    """pythonfmu's destructor crashes on a log message left from the constructor; the
    slaves log nothing there (checked in a child process, which a crash would kill)."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        """
        import sys
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave
        for fmu, folder in zip(sys.argv[1::2], sys.argv[2::2]):
            md = read_model_description(fmu)
            for reset in (False, True):
                inst = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                                 modelIdentifier=md.coSimulation.modelIdentifier,
                                 instanceName="x")
                inst.instantiate(loggingOn=True)
                if reset:
                    inst.reset()
                inst.freeInstance()
        print("done")
        """
    )
    args = [str(a) for pair in unpacked.values() for a in pair]
    child = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=120
    )
    assert child.returncode == 0 and "done" in child.stdout, child.stderr[-2000:]


def test_instances_made_on_several_threads_at_once_each_get_their_slab(unpacked) -> None:
    """The shim offers the slab per thread: plants made and stepped on four threads at
    the same time all attach theirs and give the same trajectory."""
    from concurrent.futures import ThreadPoolExecutor

    fmu, folder = unpacked["plant"]

    def run(_: int) -> tuple[bool, list[list[float]]]:
        p = Instance(fmu, folder)
        p.fmu.enterInitializationMode()
        p.fmu.exitInitializationMode()
        rows = []
        for k in range(50):
            p.set(u=0.5 * (-1) ** (k // 10))
            p.fmu.doStep(k * H, H)
            rows.append(p.get("y", "v", "p_L"))
        p.close()
        return attached(p), rows

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(run, range(8)))
    assert all(ok for ok, _ in results)
    assert all(rows == results[0][1] for _, rows in results)


def _slave_named(class_name: str, instance_name: str):
    """The Python slave object of an instance in this process (fmpy runs it here)."""
    import gc

    found = [
        o
        for o in gc.get_objects()
        if type(o).__name__ == class_name and getattr(o, "instance_name", None) == instance_name
    ]
    assert len(found) == 1, found
    return found[0]


@pytest.mark.parametrize("fast", [True, False])
def test_a_served_get_is_answered_by_the_shim_not_by_python(
    unpacked, fast: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Change the slave's Python value of an output behind the host's back: a served
    fmi2GetReal still answers the slab's value (Python is not asked); with the fast values
    off, and for a call that also names a parameter, Python answers. (With the shim's
    compiled steps on, the slave would first take its values from the slab, which the
    compiled step wrote: they are off here, so that the poke shows who answers.)"""
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    monkeypatch.setenv(NO_COMPILED_STEP, "1")
    if not fast:
        monkeypatch.setenv(NO_FAST_VALUES, "1")
    fmu, folder = unpacked["plant"]
    p = Instance(fmu, folder, name="probe")
    p.fmu.enterInitializationMode()
    p.fmu.exitInitializationMode()
    p.fmu.doStep(0.0, H)
    (y,) = p.get("y")
    _slave_named("EhssPlant", "probe").values["y"] = 123.0
    assert p.get("y") == ([y] if fast else [123.0])
    assert p.get("y", "m")[0] == 123.0  # mixed with a parameter: forwarded to Python
    p.close()


def test_dict_assigner_stores_by_name_and_refuses_a_wrong_count() -> None:
    from ehss_fmu.fmi.slave import dict_assigner

    store = dict_assigner(("z_1", "est.v_hat", "it's"))
    values: dict = {"other": 7.0}
    store(values, (1.0, 2.0, 3.0))
    assert values == {"other": 7.0, "z_1": 1.0, "est.v_hat": 2.0, "it's": 3.0}
    with pytest.raises(ValueError):
        store(values, (1.0, 2.0))
    dict_assigner(())(values, ())  # no names: nothing stored
    assert len(values) == 4


def _probe_plant(unpacked, compiled: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[dict, list]:
    """40 steps, reads, a saved state, 20 steps, the state restored, the 20 steps again."""
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    monkeypatch.setenv(NO_COMPILED_STEP, "" if compiled else "1")
    fmu, folder = unpacked["plant"]
    p = Instance(fmu, folder, name="probe")
    p.fmu.enterInitializationMode()
    p.set(u=2.5)
    p.fmu.exitInitializationMode()
    for k in range(40):
        p.fmu.doStep(k * H, H)
    out = {"at 40": p.get("y", "v", "p_L"), "mixed": p.get("y", "m", "Q_L")}
    out["time"] = p.fmu.getRealStatus(fmi2LastSuccessfulTime)
    state = p.fmu.getFMUstate()
    for k in range(40, 60):
        p.fmu.doStep(k * H, H)
    out["on"] = p.get("y", "v", "p_L", "x_v", "Q_L")
    p.fmu.setFMUstate(state)
    out["time after restore"] = p.fmu.getRealStatus(fmi2LastSuccessfulTime)
    out["restored"] = p.get("y", "v", "p_L")
    for k in range(40, 60):
        p.fmu.doStep(k * H, H)
    out["replayed"] = p.get("y", "v", "p_L", "x_v", "Q_L")
    p.fmu.freeFMUstate(state)
    p.fmu.terminate()
    said = [m for m in p.messages if m.startswith("compiled steps: ")]
    p.close()
    return out, said


def test_a_plant_stepped_compiled_answers_as_stepped_in_python(
    unpacked, monkeypatch: pytest.MonkeyPatch
) -> None:
    """After compiled steps (the shim's, fast_step.py) what Python answers is what the
    steps made: a get forwarded to Python, fmi2LastSuccessfulTime, a saved FMU state
    restored and stepped on; fmi2Terminate reports the count. The same calls with the
    compiled steps off give the same values, bit for bit."""
    fast, said = _probe_plant(unpacked, True, monkeypatch)
    slow, said_slow = _probe_plant(unpacked, False, monkeypatch)
    assert fast == slow
    assert fast["time"] == 40 * H and fast["time after restore"] == 59 * H + H
    assert fast["mixed"][0] == fast["at 40"][0] and fast["restored"] == fast["at 40"]
    assert fast["replayed"] == fast["on"]
    assert len(said) == 1 and said[0].startswith("compiled steps: 80 steps")
    assert said_slow == []
