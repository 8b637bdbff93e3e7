"""The master's native parts: ``csrc/stepper.c`` loaded with ctypes, if built.

Its stepping loop, and a logger proxy (:func:`log_proxy`, below the loop).

The loop of :func:`ehss_fmu.cosim.master._run` (set the inputs from the connected outputs,
``fmi2DoStep`` every component, read the outputs, copy every buffer into its row) costs
about 20 us per 1 ms step in Python on this project's VM, against the FMUs' own work of
50-60 us. In C it calls the same FMI functions through the FMUs' own function pointers,
with the same buffers, in the same order: the results are the same bit for bit (a test
checks), and a failed call stops it at the same point with the same record.

``ehss build`` compiles it beside this module (``_stepper-<hash>.so``); a run compiles it on
first use where that was not done and a C compiler exists. Without one, with a stale library, or
with ``EHSS_PURE_PYTHON=1`` (or :func:`set_enabled`), the master runs its Python loop.
"""

from __future__ import annotations

import ctypes
import subprocess
import warnings
from collections.abc import Sequence
from ctypes import POINTER, c_double, c_int, c_long, c_size_t, c_uint, c_void_p
from pathlib import Path
from typing import Any

import numpy as np

from .. import compiled
from ..compiled import load_kernel
from ..fmi.native import compile_library

HERE = Path(__file__).resolve().parent
SOURCES = (HERE / "csrc" / "stepper.c",)
#: The FMI call a stop names, by the code the C loop returns.
CALLS = ("fmi2GetReal", "fmi2SetReal", "fmi2DoStep")


class CPort(ctypes.Structure):
    """One component's buffers and FMI functions, as ``ehss_port`` in ``stepper.c``."""

    _fields_ = [
        ("handle", c_void_p),
        ("do_step", c_void_p),
        ("get_real", c_void_p),
        ("set_real", c_void_p),
        ("out_vrs", POINTER(c_uint)),
        ("n_out", c_size_t),
        ("out", POINTER(c_double)),
        ("in_vrs", POINTER(c_uint)),
        ("n_in", c_size_t),
        ("inp", POINTER(c_double)),
        ("n_feeds", c_size_t),
        ("feeds", POINTER(c_long)),
        ("out_rows", POINTER(c_double)),
        ("in_rows", POINTER(c_double)),
    ]


class Stop(ctypes.Structure):
    """Where the loop stopped on a failed call, as ``ehss_stop`` in ``stepper.c``."""

    _fields_ = [
        ("k", c_long),
        ("port", c_long),
        ("call", c_long),
        ("status", c_long),
        ("logged", c_long),
    ]


class LogTarget(ctypes.Structure):
    """Where :func:`log_proxy` sends a message, as ``ehss_log_target`` in ``stepper.c``."""

    _fields_ = [("logger", c_void_p), ("env", c_void_p)]


_lib: ctypes.CDLL | None = None
_tried = False


def source_hash() -> str | None:
    """SHA-256 of the loop's C source (None where it is not shipped)."""
    return compiled.source_hash(SOURCES)


def library() -> Path:
    """The library's path, named by its source's hash: a process that loaded a stale
    build can still load the new one (the loader keeps one handle per file name)."""
    return HERE / f"_stepper-{(source_hash() or 'nosource')[:16]}.so"


def build() -> Path | None:
    """Compile the loop beside this module and remove the builds of other sources; None
    without a C compiler or the source."""
    if source_hash() is None:
        return None
    target = compile_library(SOURCES[0], library(), source_hash())
    for old in HERE.glob("_stepper-*.so"):
        if target is not None and old != target:
            old.unlink(missing_ok=True)
    return target


def _counts() -> dict[str, int]:
    return {
        "port_size": ctypes.sizeof(CPort),
        "stop_size": ctypes.sizeof(Stop),
        "log_target_size": ctypes.sizeof(LogTarget),
    }


def _load() -> ctypes.CDLL | None:
    """The library, compiled first if it is missing or stale and a compiler exists."""
    global _lib, _tried
    if _lib is None and not _tried:
        _tried = True
        lib = None
        if source_hash() is not None:  # without its source no build is trusted
            lib = load_kernel(library(), SOURCES, "ehss_stepper", _counts())
        if lib is None:
            try:
                if build() is not None:
                    lib = load_kernel(library(), SOURCES, "ehss_stepper", _counts())
            except OSError:
                lib = None  # a read-only installation: the Python loop runs
            except subprocess.CalledProcessError as exc:  # a compiler that fails: say so
                warnings.warn(
                    f"the master's compiled loop did not build ({exc.stderr.strip()[:500]}); "
                    "it steps in Python",
                    stacklevel=2,
                )
                lib = None
        if lib is not None:
            lib.ehss_stepper_run.argtypes = [
                POINTER(CPort), c_long, POINTER(c_long), c_int, c_double, c_double,
                c_long, c_long, c_long, POINTER(c_long), POINTER(Stop),
            ]  # fmt: skip
            lib.ehss_stepper_run.restype = c_int
        _lib = lib
    return _lib


#: ``available()``, ``enabled()``, ``set_enabled(on)`` (:class:`compiled.Switch`); the
#: switch applies to the master's runs from then on.
_SWITCH = compiled.Switch(_load)
available, enabled, set_enabled = _SWITCH.available, _SWITCH.enabled, _SWITCH.set_enabled


def log_proxy() -> int | None:
    """The address of ``ehss_log_proxy``, an FMI logger that formats the FMU's printf
    arguments and calls the :class:`LogTarget` its ``componentEnvironment`` points to
    (per callbacks, unlike fmpy's one process-wide target); None where the library is
    not built (the master then uses fmpy's proxy)."""
    lib = _load()
    return None if lib is None else ctypes.cast(lib.ehss_log_proxy, c_void_p).value


def bare_function(fmu: Any, name: str) -> Any:
    """The ctypes function of the FMI function ``name`` fmpy loaded for ``fmu`` (fmpy 0.3's
    ``_functions`` table), or None where it is not there or fmpy logs the calls (then only
    fmpy's own wrapper does what the host asked for)."""
    functions = getattr(fmu, "_functions", None)
    f = functions.get(name) if isinstance(functions, dict) else None
    return None if f is None or getattr(fmu, "fmiCallLogger", None) is not None else f


def function_address(fmu: Any, name: str) -> int | None:
    """The address of :func:`bare_function` (None where there is none)."""
    f = bare_function(fmu, name)
    return None if f is None else ctypes.cast(f, c_void_p).value


class Loop:
    """The compiled loop over a fixed set of components' buffers.

    Parameters
    ----------
    ports : sequence
        Per component: ``(fmu, handle, out_vrs, out, in_vrs, inp, feeds, out_rows,
        in_rows)`` with the ctypes buffers of the master (read and written in place),
        ``feeds`` the (input slot, source port index, source output slot) triples and the
        row arrays (n_steps + 1, n) float64 C-contiguous.
    sequence : sequence of int
        Port indices in Gauss-Seidel order.
    """

    def __init__(self, ports: Sequence[tuple], sequence: Sequence[int]):
        lib = _load()
        if lib is None:
            raise RuntimeError(f"the compiled stepping loop {library()} is not built")
        self._run = lib.ehss_stepper_run
        self._ports = (CPort * len(ports))()
        self._keep: list[Any] = []  # the arrays the structs point into
        for cport, (fmu, handle, out_vrs, out, in_vrs, inp, feeds, out_rows, in_rows) in zip(
            self._ports, ports, strict=True
        ):
            # In the struct's order: do_step, get_real, set_real.
            addresses = [function_address(fmu, n) for n in (CALLS[2], CALLS[0], CALLS[1])]
            if None in addresses:
                raise RuntimeError("an FMU's FMI functions are not reachable as pointers")
            n_out, n_in = len(out), len(inp)
            if len(out_vrs) != n_out or len(in_vrs) != n_in:
                raise ValueError("value references and buffers differ in length")
            for rows, n in ((out_rows, n_out), (in_rows, n_in)):
                if not (rows.dtype == np.float64 and rows.flags.c_contiguous):
                    raise ValueError("row arrays must be C-contiguous float64")
                if rows.ndim != 2 or rows.shape != (len(ports[0][7]), n):
                    raise ValueError(f"row arrays of shape {rows.shape}: (n_steps + 1, {n})")
            for slot, src, j in feeds:  # the C loop indexes with these unchecked
                if not (0 <= slot < n_in and 0 <= src < len(ports)):
                    raise ValueError(f"feed ({slot}, {src}, {j}) is out of range")
                if not 0 <= j < len(ports[src][3]):
                    raise ValueError(f"feed ({slot}, {src}, {j}): no output slot {j}")
            flat = (c_long * max(1, 3 * len(feeds)))(*[v for f in feeds for v in f])
            self._keep += [flat, out_rows, in_rows]
            cport.handle = handle
            cport.do_step, cport.get_real, cport.set_real = addresses
            cport.out_vrs, cport.n_out, cport.out = out_vrs, len(out), out
            cport.in_vrs, cport.n_in, cport.inp = in_vrs, len(inp), inp
            cport.n_feeds, cport.feeds = len(feeds), flat
            cport.out_rows = out_rows.ctypes.data_as(POINTER(c_double))
            cport.in_rows = in_rows.ctypes.data_as(POINTER(c_double))
        self._n = len(ports)
        self._rows = len(ports[0][7]) if ports else 0
        if sorted(sequence) != list(range(len(ports))):
            raise ValueError(f"sequence {list(sequence)} must name each port once")
        self._seq = (c_long * max(1, len(sequence)))(*sequence)
        self.stop = Stop()

    def run(
        self, jacobi: bool, t0: float, h: float, k_from: int, k_to: int, n_steps: int,
        logged: c_long,
    ) -> bool:  # fmt: skip
        """Step the communication points ``k_from`` .. ``k_to``; False if a call failed
        (then :attr:`stop` says where, which call, its status and ``logged`` then)."""
        if not 0 <= k_from <= k_to <= n_steps < self._rows:
            raise ValueError(f"steps {k_from}..{k_to} of {n_steps} outside {self._rows} rows")
        failed = self._run(
            self._ports, self._n, self._seq, int(jacobi), t0, h, k_from, k_to, n_steps,
            ctypes.byref(logged), ctypes.byref(self.stop),
        )  # fmt: skip
        return not failed
