"""The base of the thin pythonfmu slaves (the only runtime module importing pythonfmu).

:class:`EhssSlave` registers every variable of an FMU's table with a getter/setter on
one ``values`` dict (a slave keeps no per-variable attributes), sets the metadata both
FMUs share and the FMI default experiment, logs errors with fmi2Error status, and saves
the complete FMU state: pythonfmu saves only registered variables by default, ours also
hold the core objects (integrator state, observers, adaptive parameters, filters).
A subclass sets ``STATE_ATTRS`` to the attributes that make up that state.

pythonfmu's binary calls ``get_real(vrs)``/``set_real(vrs, values)`` by name with lists;
the base class's versions loop over variable objects and call a getter/setter lambda
per value. Ours index the ``values`` dict directly through a value reference -> name
list (the same values, a fraction of the cost on the hot path of every step).

Fast values (point 9 of ``csrc/fmi_shim.c``): where the FMU runs behind the FMI shim, the
shim offers each new slave a slab of value slots while pythonfmu constructs it. The slave
puts its Real inputs in slots ``0 .. n_in-1`` and its Real outputs after them, and the shim
then answers fmi2GetReal/fmi2SetReal on those without calling Python. The slave reads the
input slots into ``values`` when the initialisation or a step starts (and before saving an
FMU state) and writes the output slots when they end (all slots after restoring a state).
Subclasses implement :meth:`on_exit_initialization_mode` and :meth:`on_do_step`; the base
class wraps them with that exchange. ``EHSS_NO_FAST_VALUES=1`` keeps every call in Python.

pythonfmu picks the class with the longest inheritance chain in the slave script, so a
subclass of :class:`EhssSlave` is found as the model class.
"""

from __future__ import annotations

import copy
import ctypes
import math
import os
import pickle
import struct
import sys
from operator import itemgetter
from pathlib import Path
from typing import Any

from pythonfmu import (
    DefaultExperiment,
    Fmi2Causality,
    Fmi2Initial,
    Fmi2Slave,
    Fmi2Variability,
    Integer,
    Real,
    String,
)
from pythonfmu.enums import Fmi2Status

from .. import __version__
from ..experiment import START_TIME, STEP_SIZE, STOP_TIME
from . import fast_step
from .variables import Variable

_TYPES = {"Real": Real, "Integer": Integer, "String": String}
_CAUSALITY = {
    "parameter": Fmi2Causality.parameter,
    "input": Fmi2Causality.input,
    "output": Fmi2Causality.output,
}
_VARIABILITY = {
    "fixed": Fmi2Variability.fixed,
    "continuous": Fmi2Variability.continuous,
    "discrete": Fmi2Variability.discrete,
}

AUTHOR = "ehss-fmu developers"
LICENSE = "MIT"
#: Set to 1 to keep every get/set in Python (the fast values of the FMI shim unused).
NO_FAST_VALUES = "EHSS_NO_FAST_VALUES"
_FAST_MAGIC = b"EHSSFV01"


class _FastValues(ctypes.Structure):
    """The FMI shim's ``FastValues`` (csrc/fmi_shim.c, point 9): keep the layouts equal."""

    _fields_ = [
        ("magic", ctypes.c_char * 8),
        ("version", ctypes.c_int),
        ("n", ctypes.c_int),
        ("values", ctypes.POINTER(ctypes.c_double)),
        ("slot", ctypes.POINTER(ctypes.c_int)),
        ("attached", ctypes.c_int),
        ("stepped", ctypes.c_int),  # point 11 (fast_step.py)
        ("step", ctypes.c_void_p),
        ("ctx", ctypes.c_void_p),
        ("compiled", ctypes.c_longlong),
    ]


def offered_slab(resources: str | None, model_identifier: str) -> tuple[Any, Any] | None:
    """The FMI shim's slab for the slave being created and the shim (ctypes), or None.

    None without a shim (no linux64 shim loaded beside ``resources``, an older shim
    without ``ehss_fast_values``, another platform), when the shim offers none (no
    variable table) or with ``EHSS_NO_FAST_VALUES`` set. Only a library that the host has
    already loaded is used (RTLD_NOLOAD): the slave never loads a second copy.
    """
    if os.environ.get(NO_FAST_VALUES, "") not in ("", "0") or not resources:
        return None
    if not sys.platform.startswith("linux"):
        return None
    shim = Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so"
    try:
        lib = ctypes.CDLL(str(shim), mode=os.RTLD_NOLOAD | os.RTLD_NOW)
        offer = lib.ehss_fast_values
    except (OSError, AttributeError):
        return None
    offer.restype = ctypes.POINTER(_FastValues)
    offer.argtypes = []
    pointer = offer()
    if not pointer:
        return None
    slab = pointer.contents
    if slab.magic != _FAST_MAGIC or slab.version != 2 or slab.n <= 0:
        return None
    return slab, lib


def _tuple_getter(names: tuple[str, ...]) -> Any:
    """``values -> tuple`` of ``values[name]`` for ``names`` (one C call for two or more)."""
    if len(names) == 1:
        name = names[0]
        return lambda values: (values[name],)
    return itemgetter(*names) if names else (lambda values: ())


def dict_assigner(names: tuple[str, ...]) -> Any:
    """``store(values, seq)``: ``values[name] = item`` for ``names`` and the items of
    ``seq``, generated as one tuple assignment into the dict's keys (as namedtuple
    generates its methods): 0.3 us for the controller's 14 inputs, where
    ``dict.update(zip(...))`` took 1.4 us."""
    if not names:
        return lambda values, seq: None
    targets = ", ".join(f"values[{name!r}]" for name in names)
    scope: dict[str, Any] = {}
    exec(f"def store(values, seq):\n    {targets}, = seq\n", scope)  # names: our own tables
    return scope["store"]


class _Slots:
    """The slave's side of the slab: which variable lives in which slot.

    Inputs occupy slots ``0 .. n_in-1`` and outputs ``n_in ..``, so that one
    ``struct`` call moves each group (about 1 us for the controller's 31 outputs).
    """

    def __init__(
        self, slab: Any, lib: Any, inputs: list[tuple[int, str]], outputs: list[tuple[int, str]]
    ):
        self.slab, self.lib = slab, lib
        # The slots as a typed array over the shim's memory (it lives as long as the
        # instance, which outlives this slave).
        array_type = ctypes.c_double * slab.n
        self.array = array_type.from_address(ctypes.addressof(slab.values.contents))
        # struct reads and writes through a byte view made once: a ctypes array builds
        # its buffer format at every export, a memoryview does not (1.8 -> 0.3 us).
        self.bytes = memoryview(self.array).cast("B")
        self.in_names = tuple(name for _, name in inputs)
        self.out_names = tuple(name for _, name in outputs)
        self.slot_of = {vr: k for k, (vr, _) in enumerate(inputs + outputs)}
        #: Variable name -> slot (the compiled steps' contexts name their slots).
        self.slot_by_name = {name: k for k, (_, name) in enumerate(inputs + outputs)}
        for vr, k in self.slot_of.items():
            slab.slot[vr] = k
        self._all = struct.Struct(f"{len(inputs) + len(outputs)}d")
        self._store_all = dict_assigner(self.in_names + self.out_names)
        self._inputs = struct.Struct(f"{len(inputs)}d")
        self._outputs = struct.Struct(f"{len(outputs)}d")
        self._out_offset = 8 * len(inputs)
        self._get_inputs = _tuple_getter(self.in_names)
        self._get_outputs = _tuple_getter(self.out_names)
        self.pull_inputs = self._make_pull()

    def _make_pull(self) -> Any:
        """``pull_inputs(values)``: the inputs from the slab into ``values`` (a host may
        have set them there), one tuple assignment (:func:`dict_assigner`)."""
        if not self.in_names:
            return lambda values: None
        store = dict_assigner(self.in_names)
        unpack, view = self._inputs.unpack_from, self.bytes
        return lambda values: store(values, unpack(view))

    def pull_all(self, values: dict[str, Any]) -> None:
        """Every served variable from the slab into ``values`` (after compiled steps)."""
        self._store_all(values, self._all.unpack_from(self.bytes))

    def push_outputs(self, values: dict[str, Any]) -> None:
        """Outputs from ``values`` into the slab (where the shim answers the host)."""
        self._outputs.pack_into(self.bytes, self._out_offset, *self._get_outputs(values))

    def push_all(self, values: dict[str, Any]) -> None:
        """Every served variable from ``values`` into the slab."""
        self._inputs.pack_into(self.bytes, 0, *self._get_inputs(values))
        self.push_outputs(values)


#: The slave scripts' module namespaces, one reference per execution (:func:`keep_namespace`).
_SCRIPT_NAMESPACES: list[dict[str, Any]] = []


def keep_namespace(namespace: dict[str, Any]) -> None:
    """Hold one more reference to a slave script's module namespace (its ``globals()``).

    pythonfmu 0.7.0 finds the slave class by compiling the script and running it again at
    every fmi2Instantiate, in the namespace of the script's module, and then releases one
    reference to that namespace it never took (``Py_DECREF`` of ``PyModule_GetDict``'s
    borrowed result). A script whose functions keep the namespace referenced hides this
    for a while; a script of a few lines has its module's namespace freed at the second
    instance (a segfault, measured). The scripts call this once per execution, which
    gives back what pythonfmu takes: 8 bytes per instance, kept for the process.
    """
    _SCRIPT_NAMESPACES.append(namespace)


def first_non_finite(values: dict[str, Any], names: tuple[str, ...], t: float) -> str | None:
    """Message naming the first non-finite value among ``names``, else None."""
    for name in names:
        value = values[name]
        if not math.isfinite(value):
            return f"input {name} = {value!r} at t = {t:g} s is not finite"
    return None


class EhssSlave(Fmi2Slave):
    """Shared base: variable registration from a table, error log, complete FMU state."""

    author = AUTHOR
    license = LICENSE
    version = __version__
    default_experiment = DefaultExperiment(
        start_time=START_TIME, stop_time=STOP_TIME, step_size=STEP_SIZE
    )
    #: Attributes holding core objects that belong to the FMU state.
    STATE_ATTRS: tuple[str, ...] = ()

    def __init__(self, table: list[Variable], **kwargs: Any):
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}
        #: Value reference -> name for Real variables, None for the others.
        self._real_names: list[str | None] = []
        inputs: list[tuple[int, str]] = []
        outputs: list[tuple[int, str]] = []
        for var in table:
            vr = self._register(var)
            if var.type == "Real" and var.causality in ("input", "output"):
                (inputs if var.causality == "input" else outputs).append((vr, var.name))
        #: The FMI shim's value slots (module docstring), or None: every call in Python.
        self._slots: _Slots | None = None
        #: What the armed compiled step's context points into (fast_step.py), kept alive.
        self._armed: tuple | None = None
        #: The shim may take compiled steps (``EHSS_NO_COMPILED_STEP`` unset).
        self._compiled_steps = not fast_step.switched_off()
        offer = offered_slab(self.resources, self.modelName or type(self).__name__)
        if offer is not None and all(vr < offer[0].n for vr, _ in inputs + outputs):
            slab, lib = offer
            self._slots = _Slots(slab, lib, inputs, outputs)
            self._slots.push_all(self.values)
            slab.attached = 1

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode: says whether the fast values are in use.

        Not logged from the constructor: pythonfmu relays a slave's log queue after each
        call except fmi2Instantiate and fmi2Reset, and its instance destructor reads a
        non-empty queue after releasing it (a crash when a host frees an instance right
        after creating it). Status OK: the shim passes it on only to a host that turned
        logging on.
        """
        slots = self._slots
        if slots is not None:
            self.log(
                f"fast values: the FMI shim answers get/set of {len(slots.in_names)} Real "
                f"inputs and {len(slots.out_names)} Real outputs"
            )

    def _register(self, var: Variable) -> int:
        values = self.values
        values[var.name] = var.start
        kwargs: dict[str, Any] = {
            "causality": _CAUSALITY[var.causality],
            "variability": _VARIABILITY[var.variability],
            "description": var.description or None,
            "getter": (lambda name=var.name: values[name]),
            "setter": (lambda value, name=var.name: values.__setitem__(name, value)),
        }
        if var.causality == "output":
            # Outputs are computed in exit_initialization_mode: exact at t = 0.
            kwargs["initial"] = Fmi2Initial.exact
        scalar = _TYPES[var.type](var.name, **kwargs)
        self.register_variable(scalar, nested=False)
        names = self._real_names
        names.extend([None] * (scalar.value_reference + 1 - len(names)))
        names[scalar.value_reference] = var.name if var.type == "Real" else None
        return scalar.value_reference

    def get_real(self, vrs: list[int]) -> list[float]:
        """Values of the Real variables ``vrs`` (fmi2GetReal); TypeError for another type."""
        names = self._real_names
        values = self.values
        if self._slots is not None:  # a host may have set served inputs in the slab
            self.sync()
            self._slots.pull_inputs(values)
        try:
            return [values[names[vr]] for vr in vrs]
        except (KeyError, IndexError, TypeError):
            return super().get_real(vrs)  # raises the base class's error for a bad vr

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """Set the Real variables ``vrs`` (fmi2SetReal); TypeError for another type."""
        names = self._real_names
        store = self.values
        for vr, value in zip(vrs, values, strict=True):
            name = names[vr] if 0 <= vr < len(names) else None
            if name is None:
                super().set_real([vr], [value])  # raises the base class's error
            else:
                store[name] = value
        slots = self._slots
        if slots is not None:  # keep the slab's copy of a served input current
            slot_of = slots.slot_of
            for vr, value in zip(vrs, values, strict=True):
                k = slot_of.get(vr)
                if k is not None:
                    slots.array[k] = value

    # ------------------------------------------------------ steps, with the slab exchange
    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode: :meth:`on_exit_initialization_mode` between the
        exchange of inputs and outputs with the FMI shim's slab."""
        slots = self._slots
        if slots is None:
            self.on_exit_initialization_mode()
            return
        slots.pull_inputs(self.values)
        self.on_exit_initialization_mode()  # an exception is fmi2Fatal: no outputs then
        slots.push_outputs(self.values)
        self.arm()

    def do_step(self, current_time: float, step_size: float) -> bool:
        """fmi2DoStep: :meth:`on_do_step` between the slab exchange (see above); then the
        compiled step is armed for the next step, where it applies."""
        slots = self._slots
        if slots is None:
            return self.on_do_step(current_time, step_size)
        self.sync()
        slots.pull_inputs(self.values)
        ok = self.on_do_step(current_time, step_size)  # an exception is fmi2Fatal
        slots.push_outputs(self.values)  # also after a refused step: as the dict shows
        self.arm()
        return ok

    # ------------------------------------------------- compiled steps (fast_step.py)
    def compiled_step(self) -> tuple[str, Any, tuple] | None:
        """(the shim's step function, its filled context, what the context points into)
        for the next step, or None: that step stays in Python. Subclasses decide."""
        return None

    def after_compiled_steps(self) -> None:
        """Bring the core objects up to date after compiled steps (the slab's outputs are
        in ``values`` already). Subclasses whose state the context holds implement it."""

    def arm(self) -> None:
        """Arm the compiled step for the next fmi2DoStep, or disarm it."""
        slots = self._slots
        if slots is None:
            return
        slab = slots.slab
        slab.step = None  # first: the context may change below
        self._armed = None
        if not self._compiled_steps:
            return
        offer = self.compiled_step()
        if offer is None:
            return
        function, ctx, keep = offer
        step = fast_step.shim_step(slots.lib, function)
        if step is None:
            return
        self._armed = (ctx, keep)
        slab.ctx = ctypes.addressof(ctx)
        slab.step = step

    def terminate(self) -> None:
        """fmi2Terminate: says how many steps the shim took compiled (status OK: only a
        host that turned logging on sees it)."""
        slots = self._slots
        if slots is not None and slots.slab.compiled:
            self.log(
                f"compiled steps: {slots.slab.compiled} steps taken by the FMI shim's "
                f"compiled step ({fast_step.NO_COMPILED_STEP}=1 keeps every step in Python)"
            )

    def sync(self) -> None:
        """After compiled steps: the slab's values into ``values``, then the core objects
        (:meth:`after_compiled_steps`). Called before the Python side reads anything."""
        slots = self._slots
        if slots is None or not slots.slab.stepped:
            return
        slots.pull_all(self.values)
        self.after_compiled_steps()
        slots.slab.stepped = 0

    def on_exit_initialization_mode(self) -> None:
        """Validate the parameters, build the core objects, compute the outputs at t_0."""
        raise NotImplementedError

    def on_do_step(self, current_time: float, step_size: float) -> bool:
        """Advance from ``current_time`` by ``step_size`` [s]; False refuses the step."""
        raise NotImplementedError

    def log_error(self, message: str) -> None:
        """Log ``message`` with status fmi2Error (the FMI shim then returns fmi2Error)."""
        self.log(message, Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        """Log ``message`` with status fmi2Warning (the FMI shim then returns fmi2Warning)."""
        self.log(message, Fmi2Status.warning)

    # ------------------------------------------------------------ complete FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        """A deep copy of the variables and core objects (fmi2GetFMUstate)."""
        if self._slots is not None:
            self.sync()
            self._slots.pull_inputs(self.values)
        return copy.deepcopy(
            {"values": self.values, **{name: getattr(self, name) for name in self.STATE_ATTRS}}
        )

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Restore a state (fmi2SetFMUstate); the state object stays reusable."""
        state = copy.deepcopy(state)
        if self._slots is not None:
            self._slots.slab.step = None  # its context points into the objects replaced
            self._slots.slab.stepped = 0  # what they did is replaced too
        self.values.clear()  # in place: the variable getters/setters close over this dict
        self.values.update(state.pop("values"))
        for name, value in state.items():
            setattr(self, name, value)
        if self._slots is not None:
            self._slots.push_all(self.values)
            self.arm()

    @staticmethod
    def _fmu_state_to_bytes(state: dict[str, Any]) -> bytes:
        """Serialise a state (fmi2SerializeFMUstate). Only deserialise states you made."""
        return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)

    @staticmethod
    def _fmu_state_from_bytes(data: bytes) -> dict[str, Any]:
        """The inverse of :meth:`_fmu_state_to_bytes`."""
        return pickle.loads(data)
