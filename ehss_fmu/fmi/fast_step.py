"""Compiled steps: the FMI shim steps a slave in C where its Python step would do the same.

Point 11 of ``csrc/fmi_shim.c``. Behind the shim, a slave's value slab (point 9) can carry
a step function of the shim and its context. The slave arms it after each of its own
steps (and after its initialisation or a restored FMU state) when the step it would take
next is the plain one:

- the plant (:class:`PlantContext`): the compiled plant kernel, no sensor noise;
- the controller (:class:`ControllerContext`): a compiled backstepping law (``ndo_anc``,
  ``anc``, ``bc``) without the valve model, a built-in reference.

The shim's ``fmi2DoStep`` then calls the C step, which repeats the slave's Python step
operand for operand (the same kernel calls on the same values; the controller's reference
jets come from the block the slave evaluated). Wherever the Python step would do anything
else (a non-finite input, a changed bound input, the first step, a sample outside the
block, a bound shaping the command for the first time, an error) the C step changes
nothing and the shim forwards the call to Python, which takes the step as before and arms
again. After compiled steps the slab's ``stepped`` flag is set; the slave brings its
Python side up to date from the slab and the context before it next reads anything
(:meth:`ehss_fmu.fmi.slave.EhssSlave.sync`).

The contexts' layouts are the C structs ``PlantCtx`` and ``ControllerCtx`` of the shim:
keep both. ``EHSS_NO_COMPILED_STEP=1`` (read when an instance is made) keeps every step
in Python; results are bit for bit the same either way (tests/test_fmu.py).
"""

from __future__ import annotations

import ctypes
import os
from array import array
from typing import Any

NO_COMPILED_STEP = "EHSS_NO_COMPILED_STEP"
MAX_BOUND_INPUTS = 16
MAX_INTERNALS = 32


def switched_off() -> bool:
    """True with ``EHSS_NO_COMPILED_STEP`` set (to anything but 0)."""
    return os.environ.get(NO_COMPILED_STEP, "") not in ("", "0")


def address(obj: Any) -> int:
    """The address of a ctypes function, array or ``array.array``'s data."""
    if isinstance(obj, array):
        return obj.buffer_info()[0]
    if isinstance(obj, ctypes._CFuncPtr):  # type: ignore[attr-defined]
        return ctypes.cast(obj, ctypes.c_void_p).value or 0
    return ctypes.addressof(obj)


def shim_step(lib: Any, name: str) -> int | None:
    """The address of the shim's ``name`` (None in a shim without compiled steps)."""
    try:
        return address(getattr(lib, name))
    except AttributeError:
        return None


class PlantContext(ctypes.Structure):
    """``PlantCtx`` of the shim: the plant's kernel, slots and state."""

    _fields_ = [
        ("advance", ctypes.c_void_p),
        ("c", ctypes.c_void_p),
        ("n", ctypes.c_int),
        ("slot_u", ctypes.c_int),
        ("slot_F", ctypes.c_int),
        ("slot_y", ctypes.c_int),
        ("slot_v", ctypes.c_int),
        ("slot_p", ctypes.c_int),
        ("slot_xv", ctypes.c_int),
        ("slot_Q", ctypes.c_int),
        ("slot_ym", ctypes.c_int),
        ("slot_pm", ctypes.c_int),
        ("res_y", ctypes.c_double),
        ("res_p", ctypes.c_double),
        ("state", ctypes.c_double * 5),
    ]


class ControllerContext(ctypes.Structure):
    """``ControllerCtx`` of the shim: the law, its state, the reference block, slots."""

    _fields_ = [
        ("law", ctypes.c_void_p),
        ("c", ctypes.c_void_p),
        ("s", ctypes.c_void_p),
        ("saved", ctypes.c_void_p),
        ("n_state", ctypes.c_int),
        ("in_y", ctypes.c_int),
        ("in_r0", ctypes.c_int),
        ("out0", ctypes.c_int),
        ("flags", ctypes.c_int),
        ("needs_u", ctypes.c_int),
        ("warned", ctypes.c_int),
        ("uses_v", ctypes.c_int),
        ("rows", ctypes.c_void_p),
        ("block_k", ctypes.c_longlong),
        ("block_n", ctypes.c_longlong),
        ("h", ctypes.c_double),
        ("t_start", ctypes.c_double),
        ("tolerance", ctypes.c_double),
        ("slot_y", ctypes.c_int),
        ("slot_v", ctypes.c_int),
        ("slot_p", ctypes.c_int),
        ("slot_u", ctypes.c_int),
        ("slot_e", ctypes.c_int),
        ("slot_yd", ctypes.c_int),
        ("slot_dyd", ctypes.c_int),
        ("n_bounds", ctypes.c_int),
        ("slot_bound", ctypes.c_int * MAX_BOUND_INPUTS),
        ("bound_key", ctypes.c_double * MAX_BOUND_INPUTS),
        ("n_internals", ctypes.c_int),
        ("slot_internal", ctypes.c_int * MAX_INTERNALS),
        ("mode", ctypes.c_int),
    ]
