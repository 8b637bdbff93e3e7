"""The plant's compiled step against its pure-Python fallback (results, not timings)."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.fmi.build import pack_ssp
from ehss_fmu.fmi.native import compile_kernel
from ehss_fmu.loop import simulate
from ehss_fmu.model import kernel
from ehss_fmu.model.params import PAPER_DISTURBANCE
from ehss_fmu.model.plant import Plant, PlantModel, make_advance, paper_plant, rig_plant


@pytest.fixture(scope="module")
def built() -> None:
    """The kernel beside the package (what ``ehss build`` does)."""
    if not kernel.available():
        if compile_kernel(kernel.LIBRARY.parent) is None:
            pytest.skip("no C compiler: only the pure-Python plant exists")
    assert kernel.available()


def test_kernel_agrees_with_python_on_random_states(built) -> None:
    rng = random.Random(5)
    for model in (PlantModel(), PlantModel(disturbance=PAPER_DISTURBANCE), paper_plant(3)):
        fast, slow = make_advance(model, compiled=True), make_advance(model, compiled=False)
        span = model.params.p_s - model.params.p_r
        for _ in range(2000):
            state = (rng.uniform(-0.1, 0.1), rng.uniform(-1, 1), rng.uniform(-1.2, 1.2) * span)
            args = (rng.uniform(0, 3), state, rng.choice([1e-3, 5e-3, 2e-4]))
            u, F_ext = rng.uniform(-12, 12), rng.uniform(-500, 500)
            n = rng.choice([None, 1, 3])
            a, b = fast(*args, u, F_ext, n), slow(*args, u, F_ext, n)
            assert np.allclose(a, b, rtol=1e-12, atol=0.0), (args, u, F_ext, n)


def test_kernel_flow_equals_the_python_flow(built) -> None:
    """After a compiled step, Plant.flow(u) returns the kernel's (x_v, Q_L) at the state
    it reached: equal to the pure-Python orifice law there (ideal valve and spool)."""
    rng = random.Random(11)
    for model in (PlantModel(), paper_plant(3), rig_plant(2)):
        plant = Plant(model)
        assert getattr(model.advance, "flow", None) is not None  # the compiled step
        t = 0.0
        for _ in range(400):
            u, F_ext = rng.uniform(-12, 12), rng.uniform(-500, 500)
            plant.step(t, 1e-3, u, F_ext)
            t += 1e-3
            fast = plant.flow(u)
            plant._flow = None  # the Python law at the same state
            slow = plant.flow(u)
            assert fast == pytest.approx(slow, rel=1e-12, abs=0.0), (model.has_valve, u)


@pytest.mark.parametrize("reference", ["arctan_sine", "quasi_sine"])
def test_closed_loop_same_with_and_without_kernel(built, reference: str) -> None:
    runs = []
    previous = kernel.enabled()  # the fixture built it: this is the switch's state
    for on in (True, False):
        kernel.set_enabled(on)
        try:
            plant = PlantModel(disturbance=PAPER_DISTURBANCE)
            runs.append(simulate("ndo_anc", reference, 0.5, plant=plant))
        finally:
            kernel.set_enabled(previous)
    for name in ("plant.y", "plant.v", "plant.p_L", "plant.u"):
        a, b = runs[0][name], runs[1][name]
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b))), name


_RUN_STRIPPED = """
import sys
import numpy as np
from ehss_fmu.cosim.master import run_ssp
result = run_ssp(sys.argv[1], stop_time=0.2)
assert result.error is None, result.error
kernels = [m for n, m in sys.modules.items()
           if n.startswith("ehss_plant_") and n.endswith(".kernel")]
assert kernels and all(m._lib is None for m in kernels), "the kernel was loaded"
np.save(sys.argv[2], np.column_stack([result[n] for n in sys.argv[3:]]))
"""


def test_plant_fmu_runs_without_its_kernel(fmu_dir: Path, tmp_path: Path) -> None:
    """The plant FMU with the compiled step removed falls back and gives the same run.

    In a fresh interpreter: pythonfmu imports a core once per process, so one that
    already loaded the FMU with its kernel would reuse it.
    """
    stripped = tmp_path / "plant.fmu"
    with zipfile.ZipFile(fmu_dir / "plant.fmu") as src, zipfile.ZipFile(stripped, "w") as dst:
        names = src.namelist()
        assert any(n.endswith(kernel.LIBRARY.name) for n in names)
        for item in src.infolist():
            if not item.filename.endswith(kernel.LIBRARY.name):
                dst.writestr(item, src.read(item.filename))
    pkg = pack_ssp(tmp_path, {"plant": stripped, "controller": fmu_dir / "controller.fmu"})
    columns = ["plant.y", "plant.v", "plant.p_L", "controller.u"]
    out = tmp_path / "run.npy"
    subprocess.run(
        [sys.executable, "-c", _RUN_STRIPPED, str(pkg), str(out), *columns],
        check=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    without = np.load(out)
    with_kernel = run_ssp(fmu_dir / "ehss.ssp", stop_time=0.2)
    for i, name in enumerate(columns):
        a, b = with_kernel[name], without[:, i]
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b))), name
