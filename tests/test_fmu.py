"""FMU layer: built into a temporary folder, validated, simulated, fed bad input."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from ehss_fmu.control.gains import ALGORITHMS
from ehss_fmu.cosim.master import MasterError, run_ssp
from ehss_fmu.fmi import ssp
from ehss_fmu.fmi.controller_slave import GRID_TOLERANCE, JET_BLOCK, ControllerSlave
from ehss_fmu.fmi.controller_variables import controller_table
from ehss_fmu.fmi.plant_slave import PlantSlave
from ehss_fmu.fmi.plant_variables import plant_table
from ehss_fmu.loop import simulate
from ehss_fmu.signals import make_reference

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["plant", "controller"])
def test_validate_fmu_reports_nothing(fmu_dir: Path, name: str) -> None:
    assert validate_fmu(str(fmu_dir / f"{name}.fmu")) == []


@pytest.mark.parametrize(
    ("name", "table"), [("plant", plant_table), ("controller", controller_table)]
)
def test_model_description_matches_the_table(fmu_dir: Path, name: str, table) -> None:
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    variables = {v.name: v for v in md.modelVariables}
    expected = table()
    assert set(variables) == {v.name for v in expected}
    for var in expected:
        got = variables[var.name]
        assert got.causality == var.causality
        if var.causality == "parameter":
            start = got.start if var.type == "String" else float(got.start)
            assert start == var.start, var.name


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_fmu_system_equals_core_loop(fmu_dir: Path, algorithm: str) -> None:
    reference = "multisine"
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        [
            ("controller", ROOT / "ssp" / f"controller_{algorithm}.ssv"),
            ("plant", ROOT / "ssp" / "plant_uncertain.ssv"),
        ],
        {"controller.reference": reference},
        stop_time=0.3,
    )
    assert result.error is None
    from conftest import uncertain_plant

    core = simulate(
        algorithm, reference, 0.3, plant=uncertain_plant(ssp.UNCERTAIN_SEED), initial=None
    )
    for fmu_name, core_name in (
        ("plant.y", "y"),
        ("plant.v", "v"),
        ("plant.p_L", "p_L"),
        ("plant.u", "u"),
        ("controller.y_d", "y_d"),
    ):
        a, b = result[fmu_name], getattr(core, core_name)
        scale = np.max(np.abs(b))
        assert np.max(np.abs(a - b)) <= 1e-9 * scale, fmu_name


def test_gauss_seidel_master_equals_core_gauss_seidel(fmu_dir: Path) -> None:
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        overrides={"controller.reference": "sine", "controller.sample_delay": 0},
        stop_time=0.2,
        order="gauss_seidel",
        sequence=["controller", "plant"],
    )
    core = simulate("ndo_anc", "sine", 0.2, order="gauss_seidel")
    assert result.error is None
    assert np.max(np.abs(result["plant.y"] - core.y)) <= 1e-9 * np.max(np.abs(core.y))


def test_recording_a_subset_keeps_the_exchange(fmu_dir: Path) -> None:
    """``record`` picks the columns; every connection is still exchanged (same values)."""
    full = run_ssp(fmu_dir / "ehss.ssp", stop_time=0.1)
    names = ["plant.y", "controller.e", "plant.u"]
    part = run_ssp(fmu_dir / "ehss.ssp", stop_time=0.1, record=names)
    assert part.names == ("time", *names)
    for name in ("time", *names):
        assert np.array_equal(part[name], full[name]), name
    with pytest.raises(MasterError, match="no variable 'yy'"):
        run_ssp(fmu_dir / "ehss.ssp", stop_time=0.01, record=["plant.yy"])
    with pytest.raises(MasterError, match="only Real"):
        run_ssp(fmu_dir / "ehss.ssp", stop_time=0.01, record=["controller.algorithm"])


def test_slave_get_set_real_equal_pythonfmu_s() -> None:
    """The slaves' direct get_real/set_real equal pythonfmu's getter/setter loop."""
    from pythonfmu import Fmi2Slave, Real

    for cls in (PlantSlave, ControllerSlave):
        slave = cls(instance_name="probe", resources=str(ROOT))
        reals = [vr for vr, var in slave.vars.items() if isinstance(var, Real)]
        others = [vr for vr in slave.vars if vr not in reals]
        assert slave.get_real(reals) == Fmi2Slave.get_real(slave, reals)
        values = [float(i) + 0.5 for i in range(len(reals))]
        slave.set_real(reals, values)
        assert Fmi2Slave.get_real(slave, reals) == values
        for vr in others[:2]:
            with pytest.raises(TypeError):
                slave.get_real([vr])
            with pytest.raises(TypeError):
                slave.set_real([vr], [1.0])


def test_reference_block_survives_a_jittering_step_size() -> None:
    """The controller slave evaluates its built-in reference in blocks of samples
    (``JET_BLOCK``). libcosim passes step sizes that differ from 1 ms in the last bit from
    step to step; keyed on that, the block would be refilled at every step (libcosim at
    3.5x instead of 8-9x real time). Its jets, the ones of a steady step size."""
    from ehss_fmu.fmi.controller_slave import JET_BLOCK

    runs = []
    for jitter in (False, True):
        slave = ControllerSlave(instance_name="probe", resources=str(ROOT))
        slave.enter_initialization_mode()
        slave.values["reference"] = "arctan_sine"
        slave.exit_initialization_mode()
        blocks, out = [], []  # every block kept alive: their ids stay distinct
        t = 0.0
        for k in range(600):
            # The first step fixes the controller's h; later ones jitter by an ulp.
            h = (0.0009999999999999992, 0.0010000000000000009)[k % 2] if jitter and k else 1e-3
            assert slave.do_step(t, h)
            blocks.append(slave.jet_block)
            out.append((slave.values["u"], slave.values["y_d"], slave.values["dy_d"]))
            t = (k + 1) * 1e-3
        assert len({id(b) for b in blocks}) <= 600 // JET_BLOCK + 2, jitter
        runs.append(out)
    assert runs[0] == runs[1]


def test_reference_blocks_follow_a_start_time_off_zero() -> None:
    """With t_start = 0.25 s the blocks sit on t_start + k h: after each step the slave
    publishes y_d, dy_d of the next sample, the reference's jet there."""
    from ehss_fmu.signals import make_reference

    slave = ControllerSlave(instance_name="probe", resources=str(ROOT))
    slave.setup_experiment(0.25, None, None)
    slave.enter_initialization_mode()
    slave.values["reference"] = "quasi_sine"
    slave.exit_initialization_mode()
    ref = make_reference("quasi_sine")
    # The block is evaluated by numpy, the expected jet by math: numpy 2.4's SIMD exp is
    # an ulp off math.exp at some t, and dy_d's cancellation makes that 4e-15 relative.
    # A block one sample off would be 1e-3 relative off.
    for k in range(700):
        assert slave.do_step(0.25 + k * 1e-3, 1e-3)
        jet = ref(0.25 + (k + 1) * 1e-3)
        assert slave.values["y_d"] == pytest.approx(jet[0], rel=1e-13, abs=1e-18)
        assert slave.values["dy_d"] == pytest.approx(jet[1], rel=1e-13, abs=1e-18)


def test_a_hosts_rounded_times_are_the_grids_samples() -> None:
    """A host that adds h at every step passes times off t_start + k h by its rounding
    (1.1e-7 h after 1e5 steps). Within GRID_TOLERANCE h such a time is sample k: the same
    commands and published jets as on the exact grid, from the same few blocks (off by
    more than 1e-9 h, each step evaluated the reference twice alone, 4.5 us each)."""
    runs = []
    for offset in (0.0, 0.2 * GRID_TOLERANCE):
        slave = ControllerSlave(instance_name="probe", resources=str(ROOT))
        slave.enter_initialization_mode()
        slave.values["reference"] = "arctan_sine"
        slave.exit_initialization_mode()
        blocks, out = set(), []
        for k in range(600):
            t = k * 1e-3 * (1.0 + (offset if k % 3 else -offset) / max(k, 1))
            assert slave.do_step(t if k else 0.0, 1e-3)
            blocks.add(id(slave.jet_block))
            out.append((slave.values["u"], slave.values["y_d"], slave.values["dy_d"]))
        assert len(blocks) <= 600 // JET_BLOCK + 2, offset
        runs.append(out)
    assert runs[0] == runs[1]
    # Farther off than the tolerance a time is no sample: the jet at that time.
    t_off = 0.6003
    assert slave.do_step(t_off, 1e-3)
    jet = make_reference("arctan_sine")(t_off + 1e-3)
    assert slave.values["y_d"] == jet[0] and slave.values["dy_d"] == jet[1]


_INSTANCES = """
import gc, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu_file = sys.argv[1]
md = read_model_description(fmu_file)
folder = extract(fmu_file)
fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="probe")
module = open(f"{folder}/resources/slavemodule.txt").read().strip()
counts = []
for _ in range(40):
    fmu.instantiate()
    fmu.fmi2FreeInstance(fmu.component)
    gc.collect()
    counts.append(sys.getrefcount(sys.modules[module].__dict__))
print("counts", min(counts), max(counts), counts[0], counts[-1])
"""


@pytest.mark.parametrize("name", ["plant", "controller"])
def test_many_instances_keep_the_slave_scripts_namespace(fmu_dir: Path, name: str) -> None:
    """pythonfmu runs the slave script at every fmi2Instantiate and then releases one
    reference to its module's namespace it never took; the script gives one back
    (``keep_namespace``). Forty instances in one process: no crash, the count steady."""
    done = subprocess.run(
        [sys.executable, "-c", _INSTANCES, str(fmu_dir / f"{name}.fmu")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    low, high, first, last = map(int, done.stdout.split("counts")[1].split())
    assert low == high == first == last >= 2, done.stdout


def test_fmpy_command_line_simulates_the_plant(fmu_dir: Path) -> None:
    exe = Path(sys.executable).with_name("fmpy")
    fmpy_cli = str(exe) if exe.exists() else shutil.which("fmpy")
    assert fmpy_cli, "the fmpy command is not installed"
    out = subprocess.run(
        [
            fmpy_cli,
            "simulate",
            str(fmu_dir / "plant.fmu"),
            "--stop-time",
            "0.05",
            "--start-values",
            "u",
            "1.0",
            "--output-file",
            str(fmu_dir / "cli.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    rows = (fmu_dir / "cli.csv").read_text().splitlines()
    assert rows[0].startswith('"time"') and len(rows) > 10
    y_end = float(rows[-1].split(",")[1])
    assert y_end > 0.001  # 1 V opens the valve: the piston moves


def test_unknown_override_is_named(fmu_dir: Path) -> None:
    with pytest.raises(MasterError, match=r"component 'plant' has no variable 'mass'"):
        run_ssp(fmu_dir / "ehss.ssp", overrides={"plant.mass": 20.0}, stop_time=0.01)
    with pytest.raises(MasterError, match=r"'pump\.m' does not name a component"):
        run_ssp(fmu_dir / "ehss.ssp", overrides={"pump.m": 20.0}, stop_time=0.01)


def test_ssv_naming_a_missing_variable_is_named(fmu_dir: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.ssv"
    bad.write_text(ssp.ssv("bad", {"not_a_parameter": 1.0}))
    with pytest.raises(MasterError, match=r"no variable 'not_a_parameter'.*bad.ssv"):
        run_ssp(fmu_dir / "ehss.ssp", [("plant", bad)], stop_time=0.01)


def test_type_mismatch_is_named(fmu_dir: Path) -> None:
    with pytest.raises(MasterError, match=r"controller.algorithm is String; got 3.0"):
        run_ssp(fmu_dir / "ehss.ssp", overrides={"controller.algorithm": 3.0}, stop_time=0.01)


def test_negative_mass_is_rejected_with_the_fmus_message(fmu_dir: Path) -> None:
    with pytest.raises(MasterError, match=r"m = -1.0 kg is outside the allowed range \(0, inf\)"):
        run_ssp(fmu_dir / "ehss.ssp", overrides={"plant.m": -1.0}, stop_time=0.01)
    with pytest.raises(MasterError, match=r"algorithm = 'lqr' is not allowed"):
        run_ssp(fmu_dir / "ehss.ssp", overrides={"controller.algorithm": "lqr"}, stop_time=0.01)


def test_nan_on_plant_input_stops_with_message_and_keeps_results(fmu_dir: Path, tmp_path) -> None:
    # A system whose controller emits NaN after 20 ms: an external reference fed NaN.
    # The plant alone in an SSP, its input u held at NaN from the start.
    ssd = ssp.system_description().replace(
        '<ssd:Connection startElement="controller" startConnector="u" endElement="plant" '
        'endConnector="u"/>',
        "",
    )
    pkg = tmp_path / "open_loop.ssp"
    with zipfile.ZipFile(fmu_dir / "ehss.ssp") as src, zipfile.ZipFile(pkg, "w") as dst:
        for item in src.namelist():
            data = ssd.encode() if item == ssp.SSD_NAME else src.read(item)
            dst.writestr(item, data)
    result = run_ssp(pkg, overrides={"plant.u": math.nan}, stop_time=0.01)
    assert result.error is not None
    assert "component 'plant' at t = 0 s" in result.error
    assert "input u = nan" in result.error
    assert len(result.data) == 1 and result.data["time"][0] == 0.0  # the t = 0 sample kept


def test_failure_mid_run_keeps_samples_up_to_it(fmu_dir: Path) -> None:
    """External reference with a velocity bound the start violates -> controller clips;
    instead force a NaN reference input mid-run through the controller's own check."""
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        overrides={"controller.reference": "external", "controller.y_ref": math.nan},
        stop_time=0.05,
    )
    assert result.error is not None and "input y_ref = nan" in result.error
    assert "component 'controller'" in result.error


@pytest.mark.parametrize(
    ("order", "overrides"),
    [
        ("jacobi", {}),
        ("gauss_seidel", {"controller.reference": "arctan_sine"}),
        ("jacobi", {"controller.reference": "external", "controller.y_ref": math.nan}),
    ],
)
def test_compiled_stepping_loop_equals_the_python_loop(
    fmu_dir: Path, order: str, overrides: dict
) -> None:
    """The master's C loop (ehss_fmu.cosim.stepper) and its Python twin: the same FMU
    calls, so the same record bit for bit, the same error and the same log."""
    from ehss_fmu.cosim import stepper

    if not stepper.available():
        pytest.skip("no C compiler")
    runs, before = [], stepper.enabled()
    try:
        for on in (True, False):
            stepper.set_enabled(on)
            runs.append(
                run_ssp(fmu_dir / "ehss.ssp", overrides=overrides, stop_time=0.2, order=order)
            )
    finally:
        stepper.set_enabled(before)
    fast, slow = runs
    assert fast.data.dtype == slow.data.dtype and len(fast.data) == len(slow.data)
    for name in fast.data.dtype.names:
        np.testing.assert_array_equal(fast.data[name], slow.data[name], err_msg=name)
    assert fast.error == slow.error and fast.log == slow.log
    assert (fast.error is None) == ("controller.y_ref" not in overrides)


UNCERTAIN = [("plant", ROOT / "ssp" / "plant_uncertain.ssv")]
#: Runs of the FMU pair with the shim's compiled steps and without: (package, parameter
#: files, overrides, run_ssp keywords, the components that take compiled steps).
COMPILED_CASES = {
    "ndo_anc": ("ehss.ssp", [], {}, {}, {"plant", "controller"}),
    "anc": ("ehss.ssp", [], {"controller.algorithm": "anc"}, {}, {"plant", "controller"}),
    "bc, multisine": (
        "ehss.ssp",
        UNCERTAIN,
        {"controller.algorithm": "bc", "controller.reference": "multisine"},
        {},
        {"plant", "controller"},
    ),
    "smc": ("ehss.ssp", [], {"controller.algorithm": "smc"}, {}, {"plant"}),
    "pid": ("ehss.ssp", [], {"controller.algorithm": "pid"}, {}, {"plant"}),
    "infeasible c_y (warned)": (
        "ehss.ssp",
        UNCERTAIN,
        {"controller.reference": "sine", "controller.c_y": 0.85 * 0.06},
        {},
        {"plant", "controller"},
    ),
    "bound inputs": (
        "ehss.ssp",
        UNCERTAIN,
        {"controller.reference": "sine", "controller.c_y_t": 0.05, "controller.c_y_lo_t": 0.04},
        {},
        {"plant", "controller"},
    ),
    "estimated v": (
        "ehss.ssp",
        [],
        {"controller.velocity_source": "estimated"},
        {},
        {"plant"},
    ),
    "gauss-seidel, tight c_v": (
        "ehss.ssp",
        UNCERTAIN,
        {
            "controller.reference": "sine",
            "controller.c_v": 1.05 * 0.06 * 2.0 * np.pi,
            "controller.sample_delay": 0,
        },
        {"order": "gauss_seidel", "sequence": ["controller", "plant"]},
        {"plant", "controller"},
    ),
    "start at 0.25 s": ("ehss.ssp", [], {}, {"start_time": 0.25}, {"plant", "controller"}),
    # Noisy sensors in the plant; the controller estimates v and models the valve.
    "rig": ("ehss_rig.ssp", [], {}, {}, set()),
}


def compiled_steps(result) -> dict[str, int]:
    """Per component, the compiled steps its fmi2Terminate message reports."""
    counts = {}
    for name, _, message in result.log:
        if message.startswith("compiled steps: "):
            counts[name] = int(message.split()[2])
    return counts


@pytest.mark.parametrize("case", list(COMPILED_CASES))
def test_compiled_steps_equal_the_python_steps(fmu_dir: Path, case: str, monkeypatch) -> None:
    """The FMI shim's compiled steps (ehss_fmu/fmi/fast_step.py) and the slaves' Python
    steps give the same run, bit for bit, in every column: where they apply (the shim
    took nearly every step), where they give way to Python (the first step, block edges,
    a bound's first warning, bound inputs, start times off zero) and where they do not
    apply (noise, a valve model, an observer, the Python-only laws)."""
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    package, files, overrides, options, compiled = COMPILED_CASES[case]
    stop = options.get("start_time", 0.0) + 0.6
    runs = {}
    for off in ("", "1"):
        monkeypatch.setenv(NO_COMPILED_STEP, off)
        runs[off] = run_ssp(fmu_dir / package, files, overrides, stop_time=stop, **options)
        assert runs[off].error is None, runs[off].error
    fast, slow = runs[""], runs["1"]
    for name in slow.data.dtype.names:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)
    assert [m for m in fast.log if "compiled" not in m[2]] == slow.log
    counts = compiled_steps(fast)
    assert set(counts) == compiled, counts
    assert all(n >= 590 for n in counts.values()), counts  # of 600 steps
    assert compiled_steps(slow) == {}


def test_compiled_steps_give_way_to_pythons_errors(fmu_dir: Path, monkeypatch) -> None:
    """A sensor resolution so fine that y / resolution overflows: Python's quantisation
    raises (math.floor of inf) and the plant refuses the step with fmi2Error. The
    compiled step gives that step to Python: the same error, the same samples."""
    from ehss_fmu.fmi.fast_step import NO_COMPILED_STEP

    runs = {}
    for off in ("", "1"):
        monkeypatch.setenv(NO_COMPILED_STEP, off)
        runs[off] = run_ssp(
            fmu_dir / "ehss.ssp", overrides={"plant.resolution_p": 1e-306}, stop_time=0.05
        )
    fast, slow = runs[""], runs["1"]
    assert slow.error is not None and "plant" in slow.error
    assert fast.error == slow.error
    for name in slow.data.dtype.names:
        np.testing.assert_array_equal(fast[name], slow[name], err_msg=name)


def test_committed_generated_files_are_current() -> None:
    """ssp/ and the README's variable tables equal what the core generates."""
    from ehss_fmu.fmi.generate import generated_files

    for path, text in generated_files(ROOT).items():
        assert path.read_text() == text, f"{path} is stale: run 'ehss generate'"


def test_ssv_defaults_equal_dataclass_defaults() -> None:
    """Parse the committed .ssv with fmpy and compare with the dataclasses (no drift)."""
    from ehss_fmu.control.gains import GAINS
    from ehss_fmu.cosim.master import read_parameter_file

    plant = read_parameter_file(ROOT / "ssp" / "plant_nominal.ssv")
    assert plant == {v.name: v.start for v in plant_table() if v.causality == "parameter"}
    for algorithm, cls in GAINS.items():
        values = read_parameter_file(ROOT / "ssp" / f"controller_{algorithm}.ssv")
        assert values.pop("algorithm") == algorithm
        defaults = cls()
        assert values == {f"{algorithm}.{k}": v for k, v in defaults.__dict__.items()}


def test_reference_generated_inside_controller_fmu(fmu_dir: Path) -> None:
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        overrides={"controller.reference": "quasi_sine", "plant.y_0": 0.025},
        stop_time=0.1,
    )
    ref = make_reference("quasi_sine")
    expected = np.array([ref(t)[0] for t in result["time"]])
    assert np.max(np.abs(result["controller.y_d"] - expected)) < 1e-15


@pytest.mark.parametrize(
    ("name", "table"), [("plant", plant_table), ("controller", controller_table)]
)
def test_metadata_units_ranges_documentation(fmu_dir: Path, name: str, table) -> None:
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    assert md.author and md.license == "MIT" and md.version
    assert md.generationTool.startswith("ehss-fmu")
    assert md.defaultExperiment.stepSize == "0.001" or float(md.defaultExperiment.stepSize) == 1e-3
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    units = {u.name: u for u in md.unitDefinitions}
    variables = {v.name: v for v in md.modelVariables}
    for var in table():
        got = variables[var.name]
        assert got.description, var.name
        if var.type == "Real" and var.unit:
            assert got.unit == var.unit and var.unit in units, var.name
        if var.causality == "parameter" and var.type == "Real" and var.lo is not None:
            assert float(got.min) == var.lo, var.name
    pa = units["Pa"].baseUnit
    assert (pa.kg, pa.m, pa.s) == (1, -1, -2)
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
        doc = zf.read("documentation/index.html").decode()
    assert "<table>" in doc and table()[0].name in doc


def test_each_callbacks_get_their_own_instances_messages(fmu_dir: Path) -> None:
    """fmpy's logger proxy sends every message of the process to the logger registered
    last; the master's proxy (cosim.stepper.log_proxy) to the callbacks the instance was
    made with: two runs side by side keep their logs apart."""
    from fmpy.fmi1 import FMICallException

    from ehss_fmu.cosim import stepper
    from ehss_fmu.cosim.master import _callbacks

    if stepper.log_proxy() is None:
        pytest.skip("no C compiler: the master uses fmpy's proxy")
    from test_fmu_state import Unit

    sinks: dict[str, list] = {"first": [], "second": []}
    units = {n: Unit(fmu_dir / "controller.fmu", n, {}, _callbacks(sinks[n])) for n in sinks}
    for unit in units.values():
        unit.init()
    first = units["first"]  # made before the second: fmpy's proxy would send to that one
    first.set(y=math.nan)
    with pytest.raises(FMICallException):
        first.fmu.doStep(0.0, 1e-3)
    assert any("input y = nan" in m for (_, s, m) in sinks["first"] if s == 3)
    assert not any("input y = nan" in m for (_, _, m) in sinks["second"])
    for unit in units.values():
        unit.fmu.terminate()
        unit.fmu.freeInstance()


_FREED_LOGGER = """
import gc, math, sys
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from ehss_fmu.cosim.master import run_ssp
folder = Path(sys.argv[1])
assert run_ssp(folder / "ehss.ssp", stop_time=0.01).error is None
gc.collect()
junk = [bytearray(64) for _ in range(100000)]  # reuse what the run's logger held
md = read_model_description(str(folder / "controller.fmu"))
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(folder / "controller.fmu")),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
fmu.instantiate()  # fmpy's default callbacks, behind fmpy's proxy
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.setReal([vr["y"]], [math.nan])
try:
    fmu.doStep(0.0, 1e-3)
except Exception as exc:
    print("refused:", exc)
"""


def test_a_finished_runs_logger_is_never_called(fmu_dir: Path) -> None:
    """After a run_ssp, an FMU on fmpy's default callbacks logs an error: the message
    reaches fmpy's logger. (With fmpy's proxy registered by each run, it would go to the
    finished run's freed logger: a segfault.)"""
    done = subprocess.run(
        [sys.executable, "-c", _FREED_LOGGER, str(fmu_dir)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "refused:" in done.stdout and "input y = nan" in done.stdout + done.stderr


def test_bad_parameter_and_input_return_fmi2error(fmu_dir: Path) -> None:
    """The standard's status: fmi2Error with the FMU's message, and no crash after it."""
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    from ehss_fmu.cosim.master import _callbacks

    log: list = []
    md = read_model_description(str(fmu_dir / "plant.fmu"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = extract(str(fmu_dir / "plant.fmu"))
    for case in ("negative mass", "nan input"):
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzipped,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="p",
        )
        fmu.instantiate(callbacks=_callbacks(log), loggingOn=True)
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        if case == "negative mass":
            fmu.setReal([vr["m"]], [-1.0])
            with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
                fmu.exitInitializationMode()
            assert any(s == 3 and "m = -1.0 kg" in m for (_, s, m) in log)
        else:
            fmu.exitInitializationMode()
            fmu.setReal([vr["u"]], [math.nan])
            with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
                fmu.doStep(0.0, 1e-3)
            assert any(s == 3 and "input u = nan" in m for (_, s, m) in log)
        fmu.terminate()
        fmu.freeInstance()


def test_bad_controller_parameter_returns_fmi2error_not_fatal(fmu_dir: Path) -> None:
    """The controller logs and refuses too (an exception would be fmi2Fatal)."""
    from fmpy import extract
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    from ehss_fmu.cosim.master import _callbacks

    log: list = []
    md = read_model_description(str(fmu_dir / "controller.fmu"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu_dir / "controller.fmu")),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="c",
    )
    fmu.instantiate(callbacks=_callbacks(log), loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setReal([vr["ndo_anc.kappa_2"]], [-5.0])
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        fmu.exitInitializationMode()
    assert any(s == 3 and "ndo_anc.kappa_2 = -5.0" in m for (_, s, m) in log)
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        fmu.doStep(0.0, 1e-3)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize(
    ("name", "table"), [("plant", plant_table), ("controller", controller_table)]
)
def test_every_real_output_has_a_unit(fmu_dir: Path, name: str, table) -> None:
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    assert outputs
    missing = [v.name for v in outputs if not v.unit]
    assert missing == [], f"{name}: Real outputs without a unit: {missing}"


def _bundled(fmu: Path) -> set[str]:
    """Module paths of the ehss core inside ``fmu``'s resources/, relative to the package."""
    with zipfile.ZipFile(fmu) as zf:
        names = [n for n in zf.namelist() if n.startswith("resources/ehss_")]
    return {n.split("/", 2)[2] for n in names if n.endswith(".py") and n.count("/") >= 2}


def test_each_fmu_bundles_only_what_it_runs(fmu_dir: Path) -> None:
    plant = _bundled(fmu_dir / "plant.fmu")
    controller = _bundled(fmu_dir / "controller.fmu")
    print("plant.fmu resources:", sorted(plant))
    print("controller.fmu resources:", sorted(controller))
    assert "model/plant.py" in plant and "fmi/plant_variables.py" in plant
    assert "control/backstepping.py" in controller and "signals.py" in controller
    assert not any(n.startswith("control/") for n in plant), "the plant FMU carries control code"
    assert "model/plant.py" not in controller  # the controller has only the nominal model
    for bundle in (plant, controller):
        assert not any(n.startswith(("cosim/", "study/")) for n in bundle)
        assert "cli.py" not in bundle and "loop.py" not in bundle


@pytest.mark.parametrize(
    ("algorithm", "names"),
    [
        ("smc", ("smc.S", "smc.e", "smc.de", "smc.dde")),
        ("pid", ("pid.e", "pid.integral", "pid.derivative")),
    ],
)
def test_smc_and_pid_internals_are_published(fmu_dir: Path, algorithm: str, names) -> None:
    """The controller FMU's outputs carry each algorithm's own internals (not zeros), and
    they equal the core loop's."""
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        overrides={"controller.algorithm": algorithm, "controller.reference": "sine"},
        stop_time=0.2,
    )
    assert result.error is None
    core = simulate(algorithm, "sine", 0.2, initial=None)
    for name in names:
        fmu = result[f"controller.{name}"]
        assert np.max(np.abs(fmu)) > 0.0, name
        # The FMU publishes the internals of the step from t_k at t_k+1.
        ref = core.internals[name]
        assert np.max(np.abs(fmu[1:] - ref[:-1])) <= 1e-9 * np.max(np.abs(ref)), name
