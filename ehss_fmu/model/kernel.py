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
            for fn in (lib.ehss_plant_advance, lib.ehss_plant_advance_valve):
                fn.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.c_double,
                               ctypes.c_double, ctypes.c_double, ctypes.c_double,
                               ctypes.c_int, ctypes.POINTER(ctypes.c_double)]  # fmt: skip
                fn.restype = ctypes.c_int
        _lib = lib
    return _lib


#: ``available()``, ``enabled()``, ``set_enabled(on)`` (:class:`compiled.Switch`); the
#: switch applies to plants built from then on.
_SWITCH = compiled.Switch(_load)
available, enabled, set_enabled = _SWITCH.available, _SWITCH.enabled, _SWITCH.set_enabled


def make_advance(constants: dict[str, float], valve: bool = False):
    """``advance(t, state, h, u, F_ext, n=None)`` on the kernel, for these constants.

    ``valve``: the step with the spool's dynamics, state (y, v, p_L, x_v, w_v).
    """
    lib = _load()
    if lib is None:
        raise RuntimeError(f"the plant kernel {LIBRARY} is not built")
    c = (ctypes.c_double * len(KERNEL_CONSTANTS))(*[constants[k] for k in KERNEL_CONSTANTS])
    if valve:
        fn5 = lib.ehss_plant_advance_valve
        buf5 = (ctypes.c_double * 5)()

        def advance_valve(
            t: float,
            state: tuple[float, float, float, float, float],
            h: float,
            u: float,
            F_ext: float,
            n=None,
        ) -> tuple[float, float, float, float, float]:
            buf5[0], buf5[1], buf5[2], buf5[3], buf5[4] = state
            fn5(c, t, h, u, F_ext, 0 if n is None else n, buf5)
            return buf5[0], buf5[1], buf5[2], buf5[3], buf5[4]

        return advance_valve
    fn = lib.ehss_plant_advance
    buf = (ctypes.c_double * 3)()

    def advance(
        t: float, state: tuple[float, float, float], h: float, u: float, F_ext: float, n=None
    ) -> tuple[float, float, float]:
        buf[0], buf[1], buf[2] = state
        fn(c, t, h, u, F_ext, 0 if n is None else n, buf)
        return buf[0], buf[1], buf[2]

    return advance
