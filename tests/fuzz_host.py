"""Child process of the FMI fuzz test (``tests/test_fmi_fuzz.py``): an fmpy host.

It runs the FMI 2.0 calls the test sends, on the FMUs of the folder given as its first
argument, and answers each with ``(status, payload, log)``. Calls go to the raw FMI
functions (fmpy's FMU2Slave only loads the library and types the arguments), so any
argument, NULL included, reaches the FMU. A crash, an abort or a hang of this process
is what the test looks for: the parent sees it as a failing example.

Protocol on stdin/stdout: 8-byte little-endian length, then a pickle, both ways.
"""

from __future__ import annotations

import ctypes
import pickle
import struct
import sys
from ctypes import byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

LOG: list[tuple[int, str]] = []


def _logger(env, instance, status, category, message):
    LOG.append((int(status), (message or b"").decode("utf-8", "replace")))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(CALLBACKS))


def status_of(function, *args) -> int:
    """The FMI status of a call through fmpy's wrapper (which raises above warning)."""
    try:
        return int(function(*args))
    except FMICallException as exc:
        return int(exc.status)


class Host:
    """Instances (index -> FMU2Slave, the component pointer kept after a free) and
    FMU states (slot -> pointer value, kept after a free too)."""

    def __init__(self, folder: Path):
        self.md = {}
        self.unzipped = {}
        for name in ("plant", "controller"):
            path = folder / f"{name}.fmu"
            self.md[name] = read_model_description(str(path))
            self.unzipped[name] = extract(str(path))
        self.units: list[FMU2Slave] = []
        self.states: dict[int, int] = {}

    def instantiate(self, fmu: str, name: bytes | None, kind: int, resources: bool):
        md = self.md[fmu]
        unit = FMU2Slave(
            guid=md.guid,
            unzipDirectory=self.unzipped[fmu],
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="fuzz",
        )
        uri = Path(self.unzipped[fmu], "resources").as_uri().encode() if resources else None
        f = unit.dll.fmi2Instantiate
        f.argtypes = [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]
        f.restype = c_void_p
        component = f(name, kind, md.guid.encode(), uri, ctypes.addressof(CALLBACKS), 0, 1)
        unit.component = component
        self.units.append(unit)
        return 0 if component else 3, len(self.units) - 1

    def c(self, i: int) -> c_void_p:
        return c_void_p(self.units[i].component)

    def free_instance(self, i: int):
        unit = self.units[i]
        f = unit.dll.fmi2FreeInstance
        f.argtypes = [c_void_p]
        f.restype = None
        f(self.c(i))
        return 0, None

    def simple(self, i: int, name: str, *args):
        unit = self.units[i]
        return status_of(getattr(unit, name), self.c(i), *args), None

    def get(self, i: int, kind: str, vrs: list[int]):
        unit = self.units[i]
        n = len(vrs)
        ctype = {"Real": c_double, "Integer": c_int, "Boolean": c_int, "String": c_char_p}[kind]
        values = (ctype * n)()
        s = status_of(getattr(unit, f"fmi2Get{kind}"), self.c(i), (c_uint * n)(*vrs), n, values)
        return s, list(values)

    def set(self, i: int, kind: str, vrs: list[int], values: list):
        unit = self.units[i]
        n = len(vrs)
        ctype = {"Real": c_double, "Integer": c_int, "Boolean": c_int, "String": c_char_p}[kind]
        array = (ctype * n)(*values)
        return status_of(getattr(unit, f"fmi2Set{kind}"), self.c(i), (c_uint * n)(*vrs), n,
                         array), None  # fmt: skip

    def get_state(self, i: int, slot: int):
        unit = self.units[i]
        state = c_void_p()
        s = status_of(unit.fmi2GetFMUstate, self.c(i), byref(state))
        if state.value:
            self.states[slot] = state.value
        return s, None

    def set_state(self, i: int, slot: int):
        unit = self.units[i]
        return status_of(unit.fmi2SetFMUstate, self.c(i), c_void_p(self.states.get(slot))), None

    def free_state(self, i: int, slot: int):
        unit = self.units[i]
        state = c_void_p(self.states.get(slot))  # the value stays in states: a stale pointer
        s = status_of(unit.fmi2FreeFMUstate, self.c(i), byref(state))
        return s, state.value

    def serialize(self, i: int, slot: int, size_delta: int):
        unit = self.units[i]
        state = c_void_p(self.states.get(slot))
        size = c_size_t()
        s = status_of(unit.fmi2SerializedFMUstateSize, self.c(i), state, byref(size))
        if s > 1:
            return s, None
        n = max(0, size.value + size_delta)
        buffer = ctypes.create_string_buffer(n + 64)  # room: a wrong size must not overflow
        s = status_of(unit.fmi2SerializeFMUstate, self.c(i), state, buffer, n)
        return s, buffer.raw[:n]

    def deserialize(self, i: int, blob: bytes, slot: int):
        unit = self.units[i]
        state = c_void_p()
        buffer = ctypes.create_string_buffer(blob, len(blob))
        s = status_of(unit.fmi2DeSerializeFMUstate, self.c(i), buffer, len(blob), byref(state))
        if state.value:
            self.states[slot] = state.value
        return s, None

    def real_status(self, i: int, kind: int):
        unit = self.units[i]
        value = c_double()
        return status_of(unit.fmi2GetRealStatus, self.c(i), kind, byref(value)), value.value

    def debug_logging(self, i: int, on: int, categories: list[bytes | None]):
        unit = self.units[i]
        n = len(categories)
        return status_of(unit.fmi2SetDebugLogging, self.c(i), on, n,
                         (c_char_p * n)(*categories)), None  # fmt: skip


def read_message():
    head = sys.stdin.buffer.read(8)
    if len(head) < 8:
        return None
    (n,) = struct.unpack("<Q", head)
    return pickle.loads(sys.stdin.buffer.read(n))


def write_message(obj) -> None:
    data = pickle.dumps(obj)
    sys.stdout.buffer.write(struct.pack("<Q", len(data)) + data)
    sys.stdout.buffer.flush()


def main() -> int:
    host = Host(Path(sys.argv[1]))
    write_message("ready")
    while (message := read_message()) is not None:
        op, args = message
        if op == "quit":
            break
        LOG.clear()
        status, payload = getattr(host, op)(*args)
        write_message((status, payload, list(LOG)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
