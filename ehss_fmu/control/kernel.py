"""The backstepping family's step compiled: ``csrc/backstepping_kernel.c`` via ctypes, if built.

``ehss build`` compiles the kernel into this package (``_backstepping_kernel.so``) and
into the controller FMU, as it does the plant's (:mod:`ehss_fmu.model.kernel`). Where it
is missing (no compiler, another platform, a stale build) or switched off
(:func:`set_enabled`, or ``EHSS_PURE_PYTHON=1``), :class:`~.backstepping.Backstepping`
runs its pure-Python step; the two agree to rounding (tests check 1e-12 relative; the
kernel repeats the Python arithmetic operand for operand). The kernel computes no
constant: :meth:`Backstepping._kernel_constants` takes them from the Python objects
(maps, observers, adaptive laws, filters, governor) in the order of
:data:`KERNEL_CONSTANTS`, and the controller's state lives in an ``array('d')`` in the
order of :data:`KERNEL_STATE`.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from pathlib import Path

from .. import compiled
from ..compiled import load_kernel

HERE = Path(__file__).resolve().parent
LIBRARY = HERE / "_backstepping_kernel.so"
SOURCES = (HERE / "csrc" / "backstepping_kernel.c",)
#: Most RBF centres per dimension the kernel holds (the gains allow up to 15).
MAX_CENTRES = 15
#: Per constraint map: kind (0 identity, 1 symmetric, 2 asymmetric), c_a, c_b, the
#: limits of to_x, the limits of clip.
MAP_FIELDS = ("kind", "c_a", "c_b", "x_hi", "x_lo", "hi", "lo")
#: The constants the kernel takes, in the order of the first enum in the C source.
KERNEL_CONSTANTS = (
    "K", "B", "m", "th1", "th2", "b", "p_to_x3", "x3_to_p", "dp_supply", "dp_reg", "h",
    "sample_delay", "use_nn", "use_ndo", "constrained", "has_gov",
    "k1", "k2", "k3", "coupling", "lam1", "lam2", "lam3", "knee", "nn_cap",
    "rho1", "rho2", "rho3",
    "band1_lo", "band1_hi", "band2_lo", "band2_hi", "band3_lo", "band3_hi",
    "kappa1", "kappa2", "kappa3", "ndo_decay1", "ndo_decay2", "ndo_decay3",
    "ndo_h1", "ndo_h2", "ndo_h3",
    "rbf_k", "n_centres", "scale1", "scale2", "scale3",
    "law_den1", "law_den2", "law_den3", "law_decay1", "law_decay2", "law_decay3",
    "law_gain1", "law_gain2", "law_gain3",
    "f1_p0", "f1_p1", "f1_p2", "f1_p3", "f1_g0", "f1_g1", "f1_ramp",
    "f2_p0", "f2_p1", "f2_p2", "f2_p3", "f2_g0", "f2_g1", "f2_ramp",
    "gov_k1", "gov_k2", "gov_k3", "gov_h", "gov_zone", "gov_width", "spring",
    "gy_lo", "gy_hi", "gv_lo", "gv_hi", "gp_lo", "gp_hi",
    "w1", "w2", "w3", "u_lo", "u_hi", "tau_b", "lead", "lead_share", "lead_trust", "move_scale",
    "ndo_lag",
    "vg_prior", "vg_lo", "vg_hi", "vg_min", "vg_max", "predict_change", "ff_reference",
    "vg_spread", "vg_spread_weight", "miss_margin", "lag_detect",
    "lag_k1", "lag_k2", "lag_k3",
    *(f"map{i}_{f}" for i in range(4) for f in MAP_FIELDS),
    *(f"centre{j}" for j in range(MAX_CENTRES)),
)  # fmt: skip
#: The commands the law remembers for a lag bank started during a run (LAG_RING in the C
#: source): a run's own commands for a latch within 64 samples; at 1 ms that is 4 decay
#: times (15 ms) of the lag bank's slowest model (15 Hz, zeta 0.7) for a later one.
LAG_RING = 64
#: The controller's state in the kernel's order (the second enum in the C source).
KERNEL_STATE = (
    "est1", "est2", "est3", "xprev1", "xprev2", "xprev3", "ndo_started",
    "prev1", "prev2", "prev3", "has_prev",
    "samples", "trust1", "trust2", "trust3",
    "gd0", "gd1", "gd2", "gstarted", "act1", "act2", "act3",
    "f1_q1", "f1_r2", "f1_started", "f2_q1", "f2_r2", "f2_started",
    "th1", "th2", "th3", "u1", "u2", "needs_u", "x3_pred", "d3_last", "d3_step", "x3_error_last",
    "vg_q1", "vg_q2", "vg_q3", "vg_p1", "vg_p2", "vg_p3", "vg_n", "vg_sxx", "vg_sxy", "mode",
    "ring_at", *(f"ring{i}" for i in range(LAG_RING)),
    "in_y", "in_v", "in_p", "in_r0", "in_r1", "in_r2", "in_r3", "out_u",
    *(f"out{i}" for i in range(20)),
)  # fmt: skip
#: Where the step's inputs and outputs sit in the state array.
IN_Y = KERNEL_STATE.index("in_y")
OUT_U = KERNEL_STATE.index("out_u")

_lib: ctypes.CDLL | None = None


def source_hash() -> str | None:
    """SHA-256 of the kernel's C source (None where it is not shipped, as in an FMU)."""
    return compiled.source_hash(SOURCES)


def _load() -> ctypes.CDLL | None:
    global _lib
    if _lib is None:
        counts = {"constant_count": len(KERNEL_CONSTANTS), "state_count": len(KERNEL_STATE)}
        lib = load_kernel(LIBRARY, SOURCES, "ehss_ctrl", counts)
        if lib is not None:
            # No argtypes: two ctypes arrays pass as pointers at a third of the checked cost.
            lib.ehss_ctrl_step.restype = ctypes.c_double
        _lib = lib
    return _lib


#: ``available()``, ``enabled()``, ``set_enabled(on)`` (:class:`compiled.Switch`); the
#: switch applies to controllers reset from then on.
_SWITCH = compiled.Switch(_load)
available, enabled, set_enabled = _SWITCH.available, _SWITCH.enabled, _SWITCH.set_enabled


def step_function() -> Callable[..., float]:
    """The kernel's ``ehss_ctrl_step`` (raises RuntimeError where it is not built)."""
    lib = _load()
    if lib is None:
        raise RuntimeError(f"the controller kernel {LIBRARY} is not built")
    return lib.ehss_ctrl_step
