"""The backstepping controllers' compiled step against their pure-Python step (results,
not timings): random inputs, closed loops, copied states, and the FMU without its kernel."""

from __future__ import annotations

import copy
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ehss_fmu.control import kernel, make_controller
from ehss_fmu.control.gains import Bounds, NDOANCGains
from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.fmi.build import pack_ssp
from ehss_fmu.fmi.native import compile_kernel
from ehss_fmu.loop import constraint_stress, simulate
from ehss_fmu.model.params import PAPER_DISTURBANCE
from ehss_fmu.model.plant import PlantModel
from ehss_fmu.signals import SIGNALS

FAMILY = ("bc", "anc", "ndo_anc")
RTOL = 1e-12


@pytest.fixture
def built(controller_kernel) -> None:
    """The kernel beside the package (conftest's ``controller_kernel``)."""


def _pair(algorithm: str, **kwargs):
    """(compiled, pure-Python) controllers of ``algorithm`` built alike (``ndo_anc hard
    clip``: NDO-ANC with the governor's hard position clip, ``clip_zone`` 0)."""
    if algorithm == "ndo_anc hard clip":
        algorithm, kwargs["gains"] = "ndo_anc", NDOANCGains(clip_zone=0.0)
    previous = kernel.enabled()
    out = []
    try:
        for on in (True, False):
            kernel.set_enabled(on)
            out.append(make_controller(algorithm, **kwargs))
    finally:
        kernel.set_enabled(previous)
    assert out[0]._compiled and not out[1]._compiled
    return out


def _close(a: float, b: float, scale: float) -> bool:
    return a == b or abs(a - b) <= RTOL * max(abs(a), abs(b), scale)


def _agree(fast, slow, label) -> None:
    """Same shaped bounds and internals (to 1e-12 relative) after a step."""
    assert fast.shaped() == slow.shaped(), label
    da, db = fast.internals(), slow.internals()
    assert da.keys() == db.keys()
    for name in da:
        assert _close(da[name], db[name], 1e-300), (label, name, da[name], db[name])


def _random_inputs(rng: np.random.Generator, n: int, c: Bounds):
    """Measurements and reference jets wandering over (and past) the bounds, with jumps."""
    y = 0.0
    v = 0.0
    p = 0.0
    for k in range(n):
        if rng.random() < 0.05:  # a jump: saturations, barriers and the governor's limits
            y = rng.uniform(-1.2, 1.2) * c.c_y
            v = rng.uniform(-1.2, 1.2) * min(c.c_v, 1.0)
            p = rng.uniform(-1.1, 1.1) * c.c_p
        y += 1e-3 * v + rng.normal(0, 1e-4)
        v += rng.normal(0, 0.02)
        p += rng.normal(0, 2e5)
        phase = 2 * np.pi * 3.0 * k * 1e-3
        a = rng.choice([0.3, 0.9, 1.3]) * c.c_y
        w = 2 * np.pi * 3.0
        jet = (a * np.sin(phase), a * w * np.cos(phase), -a * w**2 * np.sin(phase))
        jet = (*jet, -a * w**3 * np.cos(phase))
        yield (float(y), float(v), float(p)), tuple(float(j) for j in jet)


@pytest.mark.parametrize("algorithm", [*FAMILY, "ndo_anc hard clip"])
@pytest.mark.parametrize("sample_delay", [0, 1])
def test_kernel_agrees_with_python_on_random_inputs(built, algorithm, sample_delay) -> None:
    """Random walks with jumps through the state space, symmetric, asymmetric and tight
    bounds, a bound change midway: u and every internal agree to 1e-12 relative."""
    rng = np.random.default_rng(11 + sample_delay)
    cases = (
        Bounds(),
        Bounds(c_y=0.063, c_y_lo=0.03, c_u=2.0, c_u_lo=1.0),
        Bounds(c_y=0.05, c_v=0.3, c_p=8e6, c_u=3.0, c_p_lo=5e6),
    )
    for bounds in cases:
        fast, slow = _pair(algorithm, bounds=bounds, sample_delay=sample_delay)
        _agree(fast, slow, (bounds, "before the first step"))
        for k, (meas, jet) in enumerate(_random_inputs(rng, 1500, bounds)):
            if k == 700:
                other = bounds.replace(c_y=0.8 * bounds.c_y, c_v=1.5 * bounds.c_v)
                fast.set_bounds(other)
                slow.set_bounds(other)
            ua, ub = fast.step(k * 1e-3, meas, jet), slow.step(k * 1e-3, meas, jet)
            assert _close(ua, ub, 1e-300), (bounds, k, ua, ub)
            _agree(fast, slow, (bounds, k))


def _closed_loop_columns(on: bool, algorithm: str, case: str, order: str):
    previous = kernel.enabled()
    kernel.set_enabled(on)
    try:
        if case == "stress":
            return constraint_stress(algorithm, 0.5)
        plant = PlantModel(disturbance=PAPER_DISTURBANCE)
        return simulate(algorithm, case, 0.5, plant=plant, order=order)
    finally:
        kernel.set_enabled(previous)


@pytest.mark.parametrize("algorithm", FAMILY)
@pytest.mark.parametrize("case", [*SIGNALS, "stress"])
def test_closed_loop_same_with_and_without_kernel(built, algorithm, case) -> None:
    """Every column (plant states, u, all internals) of closed loops with disturbances."""
    orders = ("jacobi",) if case == "stress" else ("jacobi", "gauss_seidel")
    for order in orders:
        a = _closed_loop_columns(True, algorithm, case, order)
        b = _closed_loop_columns(False, algorithm, case, order)
        assert a.error is None and b.error is None
        for name in b.data.dtype.names:
            x, y = a[name], b[name]
            scale = max(float(np.max(np.abs(y))), 1e-300)
            assert np.allclose(x, y, rtol=RTOL, atol=RTOL * scale), (order, name)


def test_copied_compiled_controller_continues_alike(built) -> None:
    """A deep copy and a pickled copy (what the FMU's get/set state does) of a compiled
    controller mid-run continue exactly as the original, and leave it untouched."""
    ctrl = make_controller("ndo_anc", bounds=Bounds(c_v=0.5))
    assert ctrl._compiled
    inputs = list(_random_inputs(np.random.default_rng(3), 600, Bounds(c_v=0.5)))
    for k, (meas, jet) in enumerate(inputs[:300]):
        ctrl.step(k * 1e-3, meas, jet)
    copies = [copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl))]
    runs = []
    for c in [ctrl, *copies]:
        runs.append([c.step(k * 1e-3, m, j) for k, (m, j) in enumerate(inputs[300:], 300)])
    assert runs[0] == runs[1] == runs[2]


def test_uncompiled_family_runs_in_python(built) -> None:
    """With the switch off, a controller takes the Python path (no kernel state)."""
    previous = kernel.enabled()
    kernel.set_enabled(False)
    try:
        c = make_controller("ndo_anc")
    finally:
        kernel.set_enabled(previous)
    assert not c._compiled and not hasattr(c, "_kstate")
    assert np.isfinite(c.step(0.0, (0.0, 0.0, 0.0), (0.0, 0.1, 0.0, 0.0)))


_RUN_STRIPPED = """
import sys
import numpy as np
from ehss_fmu.cosim.master import run_ssp
result = run_ssp(sys.argv[1], stop_time=0.2)
assert result.error is None, result.error
kernels = [m for n, m in sys.modules.items()
           if n.startswith("ehss_controller_") and n.endswith(".control.kernel")]
assert kernels and all(m._lib is None for m in kernels), "the kernel was loaded"
np.save(sys.argv[2], np.column_stack([result[n] for n in sys.argv[3:]]))
"""


def test_controller_fmu_runs_without_its_kernel(built, fmu_dir: Path, tmp_path: Path) -> None:
    """The controller FMU with the compiled step removed falls back and gives the same
    run (in a fresh interpreter: pythonfmu imports a core once per process)."""
    stripped = tmp_path / "controller.fmu"
    source = fmu_dir / "controller.fmu"
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(stripped, "w") as dst:
        assert any(n.endswith(kernel.LIBRARY.name) for n in src.namelist())
        for item in src.infolist():
            if not item.filename.endswith(kernel.LIBRARY.name):
                dst.writestr(item, src.read(item.filename))
    pkg = pack_ssp(tmp_path, {"plant": fmu_dir / "plant.fmu", "controller": stripped})
    columns = ["plant.y", "plant.v", "plant.p_L", "controller.u", "controller.theta_1"]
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
        assert np.allclose(a, b, rtol=RTOL, atol=RTOL * np.max(np.abs(b))), name


def test_stale_kernel_is_refused(built, tmp_path: Path, monkeypatch) -> None:
    """A kernel built from other sources (another hash) is never loaded."""
    from ehss_fmu.fmi.native import compiler

    stale = tmp_path / kernel.LIBRARY.name
    cmd = [compiler(), "-shared", "-fPIC", "-O2", '-DEHSS_KERNEL_HASH="0"']
    subprocess.run([*cmd, "-o", str(stale), str(kernel.SOURCES[0]), "-lm"], check=True)
    monkeypatch.setattr(kernel, "LIBRARY", stale)
    monkeypatch.setattr(kernel, "_lib", None)
    assert not kernel.available()
    fresh = compile_kernel(tmp_path / "fresh", kernel)  # from these sources
    monkeypatch.setattr(kernel, "LIBRARY", fresh)
    monkeypatch.setattr(kernel, "_lib", None)
    assert kernel.available()


def test_braking_envelope_same_with_and_without_kernel(built) -> None:
    """All four bounds 1 % above their need on arctan_sine: the braking envelope binds (y
    leaves c_y without it) and the compiled and Python steps still agree."""
    from ehss_fmu.control.gains import bound_margins
    from ehss_fmu.loop import reference_needs, tightened
    from ehss_fmu.model.plant import paper_plant

    plant = paper_plant(3)
    bounds = tightened(reference_needs("arctan_sine", plant), "all", 1.01)
    previous = kernel.enabled()
    runs = {}
    try:
        for on, tau_b in ((True, 4e-3), (False, 4e-3), (True, -1.0)):
            kernel.set_enabled(on)
            gains = NDOANCGains(tau_b=tau_b, gamma_1=1.0)  # step 1's NN on, as on the rig
            ctrl = make_controller("ndo_anc", gains, bounds=bounds)
            runs[on, tau_b] = simulate(ctrl, "arctan_sine", 1.0, plant=plant, bounds=bounds)
    finally:
        kernel.set_enabled(previous)
    a, b, off = runs[True, 4e-3], runs[False, 4e-3], runs[True, -1.0]
    margin = bound_margins(off.y, off.v, off.p_L, off.u, bounds)["y"]
    # Without the envelope y leaves c_y: 1.26 c_y with step 1's NN (on, as on the rig, so
    # that the case leaves by a clear margin), 1.10 c_y with the default gamma_1 = 0; with the
    # envelope 0.975 c_y (docs/constraints.md, "The braking envelope"): the envelope binds
    # here.
    assert margin > 1.1
    assert max(bound_margins(a.y, a.v, a.p_L, a.u, bounds).values()) < 1.0
    for name in b.data.dtype.names:
        x, y = a[name], b[name]
        scale = max(float(np.max(np.abs(y))), 1e-300)
        assert np.allclose(x, y, rtol=RTOL, atol=RTOL * scale), name


def test_fmus_built_in_this_process_run_their_kernels(built, tmp_path: Path) -> None:
    """pythonfmu's builder imports the slave in the building process; the staged copy must
    not stand in for the FMU's own (it pointed at the deleted staging folder's kernels,
    so an FMU run after an in-process build took the pure-Python steps)."""
    from ehss_fmu.fmi.build import build_all, core_name

    prefixes = {name: core_name(name) for name in ("plant", "controller")}
    for prefix in prefixes.values():  # FMUs run earlier in this session imported it
        for m in [m for m in list(sys.modules) if m.startswith(prefix)]:
            del sys.modules[m]
    out = build_all(tmp_path / "b")
    for name, prefix in prefixes.items():
        assert not any(m.startswith(prefix) for m in list(sys.modules)), name
    assert run_ssp(out["ssp"], stop_time=0.01).error is None
    for name, sub in (("plant", "model"), ("controller", "control")):
        module = sys.modules[f"{prefixes[name]}.{sub}.kernel"]
        assert module.available(), (name, module.LIBRARY)
