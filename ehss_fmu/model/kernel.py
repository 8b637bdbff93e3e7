"""The plant's step compiled: ``csrc/plant_kernel.c`` loaded with ctypes, if built.

``ehss build`` compiles the kernel into this package (``_plant_kernel.so``) and into
each plant FMU. Where it is missing (no compiler, another platform) or switched off
(:func:`set_enabled`, or the environment variable ``EHSS_PURE_PYTHON=1``), the plant
runs the pure-Python path of :func:`ehss_fmu.model.plant.make_advance`; the two agree
to rounding (a test checks 1e-12 relative). The kernel repeats the Python arithmetic
operand for operand (see the C source), so there is nothing to tune in one path only.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from .. import compiled
from ..compiled import load_kernel

HERE = Path(__file__).resolve().parent
LIBRARY = HERE / "_plant_kernel.so"
SOURCES = (HERE / "csrc" / "plant_kernel.c", HERE / "csrc" / "dop853_tableau.h")
#: The constants the kernel takes, in the order of the enum in ``plant_kernel.c``.
KERNEL_CONSTANTS = (
    "A_m", "K_m", "B_m", "Fc_m", "inv_vs", "Fd0_m", "Fda_m", "wF", "Qd0", "Qda", "wQ",
    "gain", "A", "C_t", "dp_supply", "k_q", "dp_reg",
    "h_max", "k_pq", "base", "band", "band_dv", "stiff_step", "max_substeps",
    "u_max", "k_v", "inv_m",
    "Fst_m", "inv_vst", "w2", "zw2", "x_max", "base_v", "valve_acc", "valve_step",
    "sp_kind", "sp_a", "sp_b", "sp_scan", "bisections", "max_events", "max_found",
)  # fmt: skip

_lib: ctypes.CDLL | None = None


def source_hash() -> str | None:
    """SHA-256 of the kernel's C sources (None where they are not shipped, as in an FMU)."""
    return compiled.source_hash(SOURCES)


def _load() -> ctypes.CDLL | None:
    global _lib
    if _lib is None:
        lib = load_kernel(LIBRARY, SOURCES, "ehss_plant", {"constant_count": len(KERNEL_CONSTANTS)})
        if lib is not None:
            # No argtypes: two ctypes arrays pass as pointers (make_advance).
            for fn in (lib.ehss_plant_step, lib.ehss_plant_step_valve):
                fn.restype = ctypes.c_int
        _lib = lib
    return _lib


#: ``available()``, ``enabled()``, ``set_enabled(on)`` (:class:`compiled.Switch`); the
#: switch applies to plants built from then on.
_SWITCH = compiled.Switch(_load)
available, enabled, set_enabled = _SWITCH.available, _SWITCH.enabled, _SWITCH.set_enabled


def make_advance(constants: dict[str, float], valve: bool = False):
    """``advance(t, state, h, u, F_ext, n=None)`` on the kernel, for these constants.

    ``valve``: the step with the spool's dynamics, state (y, v, p_L, x_v, w_v). The call
    goes through ``ehss_plant_step``: the arguments in one array, no ctypes argtypes.
    ``advance.flow()`` returns the last step's (x_v [m], Q_L [m3/s]) at its new state,
    what :meth:`ehss_fmu.model.plant.Plant.flow` computes there; ``advance.raw`` is
    (``ehss_plant_step`` or ``ehss_plant_step_valve``, the constants array), for a host
    that calls the kernel itself (the FMI shim's compiled step).
    """
    lib = _load()
    if lib is None:
        raise RuntimeError(f"the plant kernel {LIBRARY} is not built")
    c = (ctypes.c_double * len(KERNEL_CONSTANTS))(*[constants[k] for k in KERNEL_CONSTANTS])
    if valve:
        fn5 = lib.ehss_plant_step_valve
        io5 = (ctypes.c_double * 12)()

        def advance_valve(
            t: float,
            state: tuple[float, float, float, float, float],
            h: float,
            u: float,
            F_ext: float,
            n=None,
        ) -> tuple[float, float, float, float, float]:
            io5[0], io5[1], io5[2], io5[3], io5[4] = t, h, u, F_ext, 0 if n is None else n
            io5[5], io5[6], io5[7], io5[8], io5[9] = state
            fn5(c, io5)
            return io5[5], io5[6], io5[7], io5[8], io5[9]

        advance_valve.flow = lambda: (io5[10], io5[11])  # type: ignore[attr-defined]
        advance_valve.raw = (fn5, c)  # type: ignore[attr-defined]
        return advance_valve
    fn = lib.ehss_plant_step
    io = (ctypes.c_double * 10)()

    def advance(
        t: float, state: tuple[float, float, float], h: float, u: float, F_ext: float, n=None
    ) -> tuple[float, float, float]:
        io[0], io[1], io[2], io[3], io[4] = t, h, u, F_ext, 0 if n is None else n
        io[5], io[6], io[7] = state
        fn(c, io)
        return io[5], io[6], io[7]

    advance.flow = lambda: (io[8], io[9])  # type: ignore[attr-defined]
    advance.raw = (fn, c)  # type: ignore[attr-defined]
    return advance
