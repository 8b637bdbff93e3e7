"""Issue #11: the state machine's messages, recoverable caller errors, fmi2Fatal without a
crash, the step-size guard, the cross-check artefacts and (``EHSS_SOAK=1``) the soak."""

from __future__ import annotations

import csv
import importlib.util
import math
import os
import pickle
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from test_fmi_fuzz import ERROR, FATAL, OK, WARNING, Child

from ehss_fmu.control.gains import ALGORITHMS
from ehss_fmu.control.step_range import STEP_RANGES, check_step
from ehss_fmu.cosim.crosscheck import artefact_paths, crosscheck
from ehss_fmu.cosim.master import _callbacks, run_ssp
from ehss_fmu.fmi.controller_variables import controller_table
from ehss_fmu.fmi.native import VARIABLES_ENTRY
from ehss_fmu.fmi.plant_variables import plant_table

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[1]


class Unit:
    """One instance through fmpy with a log; ``call`` returns the status, never raises."""

    def __init__(self, folder: Path, name: str, unzipped: dict):
        fmu = folder / f"{name}.fmu"
        md = read_model_description(str(fmu))
        if fmu not in unzipped:
            unzipped[fmu] = extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.log: list = []
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzipped[fmu],
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=_callbacks(self.log), loggingOn=True)

    def call(self, name: str, *args) -> int:
        try:
            result = getattr(self.fmu, name)(*args)
        except FMICallException as exc:
            return exc.status
        return result if isinstance(result, int) else OK

    def step(self, t: float, h: float) -> int:
        """fmi2DoStep's status (fmpy's doStep drops a warning)."""
        try:
            return self.fmu.fmi2DoStep(self.fmu.component, t, h, 1)
        except FMICallException as exc:
            return exc.status

    def messages(self, status: int) -> str:
        return " | ".join(m for (_, s, m) in self.log if s == status)

    def init(self, **strings: str) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for key, value in strings.items():
            self.fmu.setString([self.vr[key]], [value])
        self.fmu.exitInitializationMode()


@pytest.fixture()
def unzipped() -> dict:
    return {}


def test_illegal_calls_name_the_call_and_the_state(fmu_dir: Path, unzipped) -> None:
    unit = Unit(fmu_dir, "plant", unzipped)
    assert unit.call("doStep", 0.0, 1e-3) == ERROR
    assert "fmi2DoStep: not allowed in state instantiated (allowed in: stepComplete)" in (
        unit.messages(ERROR)
    )
    assert unit.call("getReal", [unit.vr["y"]]) == ERROR
    assert "fmi2GetReal: not allowed in state instantiated" in unit.messages(ERROR)
    assert unit.call("exitInitializationMode") == ERROR
    assert unit.call("terminate") == ERROR
    # A refused call changes nothing: the usual sequence still works.
    unit.init()
    assert unit.call("setupExperiment", False, 0.0, 0.0) == ERROR
    assert "fmi2SetupExperiment: not allowed in state stepComplete" in unit.messages(ERROR)
    assert unit.call("setReal", [unit.vr["m"]], [20.0]) == ERROR
    assert "m is a fixed parameter" in unit.messages(ERROR)
    assert unit.call("setReal", [unit.vr["y"]], [0.0]) == ERROR
    assert "y is not a parameter or an input" in unit.messages(ERROR)
    assert unit.call("getReal", [10**6]) == ERROR
    assert "value reference 1000000 is not a variable" in unit.messages(ERROR)
    assert unit.call("doStep", 0.0, 1e-3) == OK
    unit.fmu.terminate()
    assert unit.call("doStep", 1e-3, 1e-3) == ERROR
    assert "fmi2DoStep: not allowed in state terminated" in unit.messages(ERROR)
    unit.fmu.freeInstance()


@pytest.mark.parametrize("name", ["plant", "controller"])
@pytest.mark.parametrize("h", [-1e-3, 0.0, math.nan, math.inf])
def test_bad_step_size_is_a_recoverable_error(fmu_dir: Path, unzipped, name, h) -> None:
    """The issue's sequence: doStep(h = -1e-3) was fmi2Fatal, the next setReal a crash."""
    unit = Unit(fmu_dir, name, unzipped)
    unit.init()
    assert unit.call("doStep", 0.0, h) == ERROR
    assert f"communicationStepSize = {h:g} s must be > 0 and finite" in unit.messages(ERROR)
    assert unit.call("setReal", [unit.vr["y" if name == "controller" else "u"]], [0.0]) == OK
    assert unit.call("doStep", 0.0, 1e-3) == OK  # refused before the model: still usable
    unit.fmu.terminate()
    unit.fmu.freeInstance()


def test_model_error_then_reset_runs_again(fmu_dir: Path, unzipped) -> None:
    unit = Unit(fmu_dir, "plant", unzipped)
    unit.init()
    unit.fmu.setReal([unit.vr["u"]], [math.inf])
    assert unit.call("doStep", 0.0, 1e-3) == ERROR
    assert "input u = inf" in unit.messages(ERROR)
    assert unit.call("doStep", 0.0, 1e-3) == ERROR  # the error state refuses steps
    assert "fmi2DoStep: not allowed in state error" in unit.messages(ERROR)
    (y,) = unit.fmu.getReal([unit.vr["y"]])  # getters work in the error state
    unit.fmu.reset()
    unit.init()
    assert unit.call("doStep", 0.0, 1e-3) == OK
    assert unit.fmu.getReal([unit.vr["y"]]) == [y]  # from the same initial state
    unit.fmu.terminate()
    unit.fmu.freeInstance()


def test_set_state_restores_the_machine_state(fmu_dir: Path, unzipped) -> None:
    unit = Unit(fmu_dir, "plant", unzipped)
    unit.init()
    state = unit.fmu.getFMUstate()
    unit.fmu.terminate()
    assert unit.call("doStep", 0.0, 1e-3) == ERROR
    unit.fmu.setFMUstate(state)  # back in stepComplete
    assert unit.call("doStep", 0.0, 1e-3) == OK
    unit.fmu.freeFMUstate(state)
    assert state.value is None  # the host's pointer is cleared
    other = Unit(fmu_dir, "plant", unzipped)
    mine = unit.fmu.getFMUstate()
    assert other.call("setFMUstate", mine) == ERROR
    assert "is not an FMU state of this instance" in other.messages(ERROR)
    blob = bytearray(unit.fmu.serializeFMUstate(mine))
    blob[-1] ^= 1
    assert other.call("deSerializeFMUstate", bytes(blob)) == ERROR
    assert "rejected: corrupted (checksum)" in other.messages(ERROR)
    for u in (unit, other):
        u.fmu.freeInstance()  # frees the states it still holds


def _without_variable_table(fmu_dir: Path, out: Path) -> Path:
    """A copy of the FMUs whose shim has no variable table: a bad value reference then
    reaches pythonfmu, whose KeyError is fmi2Fatal."""
    out.mkdir()
    for name in ("plant", "controller"):
        with (
            zipfile.ZipFile(fmu_dir / f"{name}.fmu") as src,
            zipfile.ZipFile(out / f"{name}.fmu", "w") as dst,
        ):
            for item in src.infolist():
                if item.filename != VARIABLES_ENTRY:
                    dst.writestr(item, src.read(item.filename))
    return out


def test_after_fatal_every_call_is_an_error_not_a_crash(fmu_dir: Path, tmp_path: Path) -> None:
    folder = _without_variable_table(fmu_dir, tmp_path / "no_table")
    child = Child(folder)
    _, i, _ = child("instantiate", "plant", b"p", 1, True)
    child("simple", i, "fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
    child("simple", i, "fmi2EnterInitializationMode")
    status, _, log = _raw(child, "get", i, "Real", [10**6])  # KeyError in pythonfmu
    assert status == FATAL, log
    for op, args in (("set", ("Real", [0], [1.0])), ("simple", ("fmi2DoStep", 0.0, 1e-3, 1)),
                     ("get_state", (0,)), ("simple", ("fmi2Reset",))):  # fmt: skip
        status, _, log = child(op, i, *args)
        assert status == ERROR
        assert "lost when fmi2GetReal returned fmi2Fatal" in " ".join(m for _, m in log)
    child("free_instance", i)  # frees only the shim's part: no double release
    _, j, _ = child("instantiate", "plant", b"q", 1, True)  # the process goes on
    assert child("simple", j, "fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)[0] == OK
    child.close()  # and exits cleanly


def _raw(child: Child, op: str, *args):
    """A call whose status may be fmi2Fatal (Child's own call asserts it never is)."""
    data = pickle.dumps((op, args))
    child.proc.stdin.write(struct.pack("<Q", len(data)) + data)
    child.proc.stdin.flush()
    return child._read()


# --------------------------------------------------------------------------- step guard
def test_step_table_covers_every_algorithm_and_its_design_step() -> None:
    assert set(STEP_RANGES) == set(ALGORITHMS)
    for algorithm, rng in STEP_RANGES.items():
        assert check_step(algorithm, 1e-3) is None, algorithm  # the design step is fine
        assert rng.diverges_above is not None and rng.diverges_above > rng.hi
        kind, message = check_step(algorithm, 1e-2)
        assert kind == "error" and "h = 0.01 s" in message and "stable range" in message
        assert check_step(algorithm, 1e-2, default_gains=False)[0] == "warning"


def test_ten_ms_step_is_refused_with_the_step_and_the_range(fmu_dir: Path) -> None:
    """The issue: 10 ms ran the sampled controller silently unstable."""
    result = run_ssp(fmu_dir / "ehss.ssp", stop_time=0.1, step_size=1e-2)
    assert result.error is not None and "component 'controller'" in result.error
    rng = STEP_RANGES["ndo_anc"]
    assert (
        f"h = 0.01 s: ndo_anc with its default gains diverges from h = {rng.diverges_above:g}"
        in result.error
    )
    assert f"stable range {rng.lo:g} s to {rng.hi:g} s" in result.error


def test_untested_step_warns_and_runs(fmu_dir: Path, unzipped) -> None:
    rng = STEP_RANGES["ndo_anc"]
    h = 0.5 * (rng.hi + rng.diverges_above)  # between the stable and the diverging step
    unit = Unit(fmu_dir, "controller", unzipped)
    unit.init(reference="sine")
    assert unit.step(0.0, h) == WARNING
    assert f"communication step h = {h:g} s is outside the stable range" in unit.messages(WARNING)
    assert unit.step(h, h) == OK  # checked once, at the first step
    unit.fmu.terminate()
    unit.fmu.freeInstance()


def test_other_gains_only_warn(fmu_dir: Path) -> None:
    result = run_ssp(
        fmu_dir / "ehss.ssp", overrides={"controller.pid.k_p": 100.0,
                                         "controller.algorithm": "pid"},
        stop_time=0.1, step_size=2e-2,
    )  # fmt: skip
    warnings = [m for (_, s, m) in result.log if s == WARNING]
    assert any("pid diverges there with the default gains" in m for m in warnings), warnings


# --------------------------------------------------------------------------- cross-check
def test_build_artefacts_reproduce(fmu_dir: Path) -> None:
    for name in ("plant", "controller"):
        paths = artefact_paths(fmu_dir, name)
        assert all(p.exists() for p in paths.values())
        opt = paths["opt"].read_text()
        assert "StartTime, 0.0" in opt and "StopTime, 2.0" in opt and "StepSize, 0.001" in opt
        header = paths["in"].read_text().splitlines()[0]
        table = plant_table() if name == "plant" else controller_table()
        inputs = [v.name for v in table if v.causality == "input"]
        assert header == ",".join(f'"{n}"' for n in ["time", *inputs])
    assert crosscheck(fmu_dir) == []


def _copy_artefacts(fmu_dir: Path, out: Path) -> Path:
    out.mkdir()
    for name in ("plant", "controller"):
        for path in artefact_paths(fmu_dir, name).values():
            shutil.copy(path, out / path.name)
    return out


def test_crosscheck_names_variable_and_time_of_first_deviation(
    fmu_dir: Path, tmp_path: Path
) -> None:
    ref = _copy_artefacts(fmu_dir, tmp_path / "kept")
    path = ref / "plant_ref.csv"
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    col = rows[0].index("p_L")
    rows[501][col] = repr(float(rows[501][col]) * (1 + 1e-6))  # t = 0.5 s
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    problems = crosscheck(fmu_dir, ref)
    assert len(problems) == 1, problems
    assert "plant.fmu" in problems[0] and "p_L deviates first at t = 0.5 s" in problems[0]


def test_crosscheck_catches_a_changed_input_response(fmu_dir: Path, tmp_path: Path) -> None:
    """Inputs that differ from the recorded ones: the outputs of the next sample deviate."""
    ref = _copy_artefacts(fmu_dir, tmp_path / "kept")
    path = ref / "controller_in.csv"
    rows = path.read_text().splitlines()
    t, *values = rows[301].split(",")  # t = 0.3 s
    values[0] = repr(float(values[0]) + 1e-4)  # y 0.1 mm off
    rows[301] = ",".join([t, *values])
    path.write_text("\n".join(rows) + "\n")
    problems = crosscheck(fmu_dir, ref)
    assert len(problems) == 1 and "controller.fmu" in problems[0], problems
    assert "deviates first at t = 0.301 s" in problems[0]


def test_validate_cli_takes_a_reference_folder(fmu_dir: Path, tmp_path: Path, capsys) -> None:
    from ehss_fmu.cli import main

    ref = _copy_artefacts(fmu_dir, tmp_path / "kept")
    (ref / "plant_ref.opt").unlink()
    assert main(["validate", str(fmu_dir), "--reference", str(ref)]) == 1
    assert "plant: cross-check files missing" in capsys.readouterr().err


# --------------------------------------------------------------------------- soak
@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("EHSS_SOAK"), reason="set EHSS_SOAK=1 (600 s simulated, about 20 s)"
)
def test_soak_600_s(fmu_dir: Path) -> None:
    spec = importlib.util.spec_from_file_location("soak", ROOT / "tools" / "soak.py")
    soak = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(soak)
    figures = soak.soak(fmu_dir, seconds=float(os.environ.get("EHSS_SOAK_SECONDS", "600")))
    assert soak.verdict(figures) == []
    assert np.isfinite([w["mu_e_mm"] for w in figures["windows"]]).all()


# --------------------------------------------------------------------------- process exit

#: A process that loads several copies of both FMUs (our master, fmpy's own extraction,
#: libcosim), runs them and exits normally (no os._exit): pythonfmu 0.7.0's exit-time use
#: after free corrupted the heap in such processes (docs/robustness.md, shim point 8).
_MANY_COPIES = """
import sys
from pathlib import Path
from fmpy import simulate_fmu
from ehss_fmu.cosim.master import run_ssp
folder = Path(sys.argv[1])
run_ssp(folder / "ehss.ssp", stop_time=0.02)
for name in ("plant", "controller"):
    simulate_fmu(str(folder / f"{name}.fmu"), stop_time=0.01, output_interval=1e-3)
if sys.argv[2] == "libcosim":
    from libcosimpy.CosimExecution import CosimExecution
    ex = CosimExecution.from_ssp_file(ssp_path=str(folder / "ehss.ssp"))
    assert ex.simulate_until(target_time=20_000_000)
print("done", flush=True)
"""


def test_pythonfmu_binary_exports_the_guard_the_shim_releases(fmu_dir: Path, tmp_path) -> None:
    """The shim's exit fix calls pythonfmu's own finalizePythonInterpreter: a pythonfmu
    release without it would silently lose the fix."""
    import ctypes

    with zipfile.ZipFile(fmu_dir / "plant.fmu") as zf:
        names = [n for n in zf.namelist() if n.endswith("_pythonfmu.so")]
        assert names, "no pythonfmu binary behind the shim"
        zf.extract(names[0], tmp_path)
    lib = ctypes.CDLL(str(tmp_path / names[0]))
    assert hasattr(lib, "finalizePythonInterpreter")


def _exit_child(fmu_dir: Path, engine: str, wrap: list[str] | None = None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [*(wrap or []), sys.executable, "-c", _MANY_COPIES, str(fmu_dir), engine]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)


def test_process_with_many_fmu_copies_exits_cleanly(fmu_dir: Path) -> None:
    for _ in range(3):
        r = _exit_child(fmu_dir, "libcosim")
        assert "done" in r.stdout, r.stderr[-2000:]
        assert r.returncode == 0, f"exit status {r.returncode}: {r.stderr[-2000:]}"
        assert "corrupted" not in r.stderr and "double free" not in r.stderr


@pytest.mark.skipif(
    not (os.environ.get("EHSS_VALGRIND") and shutil.which("valgrind")),
    reason="set EHSS_VALGRIND=1 (needs valgrind; about 2 min)",
)
def test_no_use_after_free_at_exit_under_valgrind(fmu_dir: Path) -> None:
    """Deterministic: memcheck reports pythonfmu's destructor reading freed memory once per
    loaded binary copy unless the shim releases its guard first."""
    r = _exit_child(fmu_dir, "fmpy", ["valgrind", "--tool=memcheck"])
    assert "done" in r.stdout, r.stderr[-2000:]
    assert "finalizePythonInterpreter" not in r.stderr, r.stderr[-4000:]
    assert "Invalid free" not in r.stderr
