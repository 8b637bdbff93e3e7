"""The master's compiled stepping loop against its Python twin (core layer: no FMU).

Two fake components whose FMI functions are ctypes callbacks (outputs computed from the
inputs and the step count; a call fails with a chosen status at a chosen point and logs
a message first, as an FMU does) run through both loops of :mod:`ehss_fmu.cosim.master`:
the recorded rows, the point reached, the error and the progress reports must be equal.
The FMU-level twin (the real FMUs through ``run_ssp``, bit for bit) is in test_fmu.py.
"""

from __future__ import annotations

from ctypes import CFUNCTYPE, POINTER, c_double, c_int, c_size_t, c_uint, c_void_p
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ehss_fmu.cosim import master, stepper

pytestmark = pytest.mark.skipif(not stepper.available(), reason="no C compiler")


@pytest.fixture(autouse=True)
def compiled_loop_on():
    """The compiled loop on for these tests, also under EHSS_PURE_PYTHON=1."""
    before = stepper.enabled()
    stepper.set_enabled(True)
    yield
    stepper.set_enabled(before)


DoStep = CFUNCTYPE(c_int, c_void_p, c_double, c_double, c_int)
GetReal = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double))
SetReal = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double))


class FakeFMU:
    """An FMU-like object: fmpy's ``_functions`` table of ctypes functions, no library.

    Its state x advances by x <- 0.5 x + sum(inputs) + t per step; its outputs are
    (x, x * vr) for the requested value references. ``fail`` = (call, k, status): that
    call returns ``status`` at communication point ``k`` after logging a message (a get
    at k is the read after step k - 1; k = 0 would be the read before the loop).
    """

    def __init__(self, name: str, sink: master._Log, fail: tuple[str, int, int] | None):
        self.name, self.sink, self.fail = name, sink, fail
        self.x, self.inputs, self.k = 0.1 * len(name), [], 0
        self._functions = {
            "fmi2DoStep": DoStep(self._do_step),
            "fmi2GetReal": GetReal(self._get),
            "fmi2SetReal": SetReal(self._set),
        }
        self.component = 1234  # a handle the fakes ignore

    def _status(self, call: str) -> int:
        if self.fail is not None and self.fail[0] == call and self.fail[1] == self.k:
            self.sink.append((self.name, self.fail[2], f"{self.name}: {call} fails at {self.k}"))
            self.sink.counter.value = len(self.sink)
            return self.fail[2]
        if call == "fmi2DoStep" and self.k % 3 == 0:  # a warning is not a failure
            self.sink.append((self.name, 1, f"{self.name}: warning at {self.k}"))
            self.sink.counter.value = len(self.sink)
            return 1
        if call == "fmi2SetReal" and self.k % 7 == 4:
            # An error logged by a call that still succeeds: it belongs to its own step,
            # never to the message of a later failure.
            self.sink.append((self.name, 3, f"{self.name}: stray error at {self.k}"))
            self.sink.counter.value = len(self.sink)
        return 0

    def _do_step(self, handle, t, h, no_set_prior):
        status = self._status("fmi2DoStep")
        if status <= 1:
            self.x = 0.5 * self.x + sum(self.inputs) + t
            self.k += 1
        return status

    def _get(self, handle, vrs, n, values):
        for i in range(n):
            values[i] = self.x * (1.0 + vrs[i])
        return self._status("fmi2GetReal")

    def _set(self, handle, vrs, n, values):
        self.inputs = [values[i] * (1.0 + vrs[i]) for i in range(n)]
        return self._status("fmi2SetReal")


def system(fail: dict[str, tuple[str, int, int]]):
    """Two fakes, a feeding b's two inputs and b feeding a's one (as plant and controller)."""
    sink = master._Log()
    ports = {}
    shape = {"a": ([0, 1], [7]), "b": ([2], [3, 4])}
    for name, (outs, ins) in shape.items():
        fmu = FakeFMU(name, sink, fail.get(name))
        comp = SimpleNamespace(name=name, fmu=fmu, alive=True)
        ports[name] = master._Port(comp, outs, ins)  # type: ignore[arg-type]
    a, b = ports["a"], ports["b"]
    a.feeds.append((0, b, 0))
    b.feeds += [(0, a, 1), (1, a, 0)]
    return sink, [a, b]


def run(compiled: bool, order: str, fail: dict, n_steps: int, progress: bool):
    sink, ports = system(fail)
    outs = {p.comp.name: np.full((n_steps + 1, p.n_out), np.nan) for p in ports}
    ins = {p.comp.name: np.full((n_steps + 1, p.n_in), np.nan) for p in ports}
    for p in ports:
        p.read()
    reports: list[float] = []
    report = reports.append if progress else None
    if compiled:
        loop = master._compiled_loop(ports, [1, 0], outs, ins)
        assert loop is not None
        done = master._step_compiled(loop, ports, 0.0, 1e-3, n_steps, order, sink, report)
    else:
        done = master._step_python(
            ports, [ports[1], ports[0]], outs, ins, 0.0, 1e-3, n_steps, order, sink, report
        )
    return done, outs, ins, reports, list(sink)


def assert_same(order: str, fail: dict, n_steps: int, progress: bool) -> None:
    c = run(True, order, fail, n_steps, progress)
    p = run(False, order, fail, n_steps, progress)
    assert c[0] == p[0]  # (k_done, error)
    for name in ("a", "b"):
        np.testing.assert_array_equal(c[1][name], p[1][name])
        np.testing.assert_array_equal(c[2][name], p[2][name])
    assert c[3] == p[3] and c[4] == p[4]


@pytest.mark.parametrize("order", ["jacobi", "gauss_seidel"])
def test_a_clean_run_is_the_same(order: str) -> None:
    assert_same(order, {}, 200, progress=True)
    k_done, error = run(True, order, {}, 200, False)[0]
    assert k_done == 200 and error is None


@pytest.mark.parametrize("call", stepper.CALLS)
@pytest.mark.parametrize("order", ["jacobi", "gauss_seidel"])
def test_a_failed_call_stops_both_at_the_same_point(order: str, call: str) -> None:
    for k in (0 if call != "fmi2GetReal" else 1, 2, 37):
        assert_same(order, {"b": (call, k, 3)}, 60, progress=True)
    (k_done, error) = run(True, order, {"b": (call, 37, 3)}, 60, False)[0]
    assert k_done == (35 if call == "fmi2GetReal" else 36)
    assert "component 'b'" in error and f"b: {call} fails at 37" in error
    assert "stray error" not in error  # logged at k = 32, in an earlier step


@settings(max_examples=40, deadline=None)
@given(
    order=st.sampled_from(["jacobi", "gauss_seidel"]),
    who=st.sampled_from(["a", "b"]),
    call=st.sampled_from(stepper.CALLS),
    k=st.integers(0, 80),
    status=st.sampled_from([2, 3, 4]),
    n_steps=st.integers(1, 120),
    progress=st.booleans(),
)
def test_any_failure_point_is_the_same(order, who, call, k, status, n_steps, progress) -> None:
    """Discard, Error and Fatal from any call of either component at any point, short
    runs (fewer steps than progress reports) included."""
    assume(k > 0 or call != "fmi2GetReal")
    assert_same(order, {who: (call, k, status)}, n_steps, progress)


def test_chunks_without_progress_cover_a_long_run(monkeypatch) -> None:
    monkeypatch.setattr(master, "CHUNK", 7)
    assert_same("jacobi", {"a": ("fmi2DoStep", 50, 3)}, 100, progress=False)
    assert_same("gauss_seidel", {}, 100, progress=False)


def test_a_stale_or_foreign_library_is_not_loaded(tmp_path) -> None:
    """The loop is trusted only as the build of its source (the kernels' rule)."""
    from ehss_fmu.compiled import load_kernel

    other = tmp_path / "stepper.c"
    other.write_text(stepper.SOURCES[0].read_text() + "\n/* edited */\n")
    counts = stepper._counts()
    assert load_kernel(stepper.library(), (other,), "ehss_stepper", counts) is None
    assert load_kernel(stepper.library(), stepper.SOURCES, "ehss_stepper", counts) is not None


def test_buffers_that_do_not_fit_are_refused_before_any_call() -> None:
    """The C loop indexes its rows and feeds unchecked: Loop checks them once."""
    sink, ports = system({})
    outs = {p.comp.name: np.full((11, p.n_out), np.nan) for p in ports}
    short = {p.comp.name: np.full((10, p.n_in), np.nan) for p in ports}
    with pytest.raises(ValueError, match="shape"):
        master._compiled_loop(ports, [1, 0], outs, short)
    ins = {p.comp.name: np.full((11, p.n_in), np.nan) for p in ports}
    with pytest.raises(ValueError, match="sequence"):
        master._compiled_loop(ports, [0, 0], outs, ins)
    loop = master._compiled_loop(ports, [1, 0], outs, ins)
    with pytest.raises(ValueError, match="outside 11 rows"):
        loop.run(True, 0.0, 1e-3, 0, 11, 11, sink.counter)
    ports[1].feeds.append((5, ports[0], 0))  # b has 2 inputs
    with pytest.raises(ValueError, match="out of range"):
        master._compiled_loop(ports, [1, 0], outs, ins)
