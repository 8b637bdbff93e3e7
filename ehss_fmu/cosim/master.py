"""A fixed-step co-simulation master for SSP packages, built on fmpy.

It reads an ``.ssp`` with fmpy's SSD/SSV readers (schema-validated), instantiates each
component with :class:`fmpy.fmi2.FMU2Slave`, and applies parameters in this order:
the SSD's ParameterBindings, then any ``.ssv`` the caller names, then per-run overrides
(``{"plant.m": 22.0}``). It honours the DefaultExperiment (start/stop time and the OSP
``baseStepSize``) unless the caller overrides them.

Stepping (communication points t_k = t_0 + k h):

* ``jacobi`` (default; libcosim's and ``fmpy.ssp.simulate_ssp``'s semantics): at t_k
  every input is set from the outputs at t_k, then every component steps to t_k+1.
* ``gauss_seidel``: components step one after another in ``sequence`` (default: the
  SSD's element order), each reading the outputs its predecessors just produced.

Recorded at t_k: what the caller names in ``record`` (default: every connector of every
component), as ``component.variable``: outputs as they are at t_k, inputs as the values
used for the step from t_k. Every connection is exchanged whatever is recorded. Gets
and sets are batched per component into buffers allocated once (the FMI calls write
and read them in place; the recorder copies each buffer into its row). An FMU that
fails a step (fmi2Discard, fmi2Error, fmi2Fatal) stops the run: the samples recorded so
far are kept in the result, whose ``error`` names the component, the time and the FMU's
own log messages.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import math
import os
import shutil
import tempfile
import threading
import zipfile
from collections.abc import Callable, Iterable, Mapping
from ctypes import byref, c_double, c_long, c_uint, c_void_p
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2True,
    fmi2Warning,
)
from fmpy.logging import addLoggerProxy
from fmpy.ssp.ssd import read_ssd, read_ssv

from ..experiment import ORDERS, START_TIME, STOP_TIME
from ..results import RunResult, structured
from . import stepper

_OSP = "{http://opensimulationplatform.com/SSP/OSPAnnotations}"
_SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"


class MasterError(Exception):
    """A problem found before or during a co-simulation, with a message that names it."""


class _Log(list):
    """The FMUs' messages, (instance, status, message), with their count as a C long (the
    compiled loop reads it to know which messages a failed step logged)."""

    def __init__(self) -> None:
        super().__init__()
        self.counter = c_long(0)


def _callbacks(sink: list):
    """fmi2 callbacks whose logger appends (instance, status, message) to ``sink`` (and
    keeps the counter of a :class:`_Log`)."""
    counter = sink.counter if isinstance(sink, _Log) else None

    def logger(env, instance, status, category, message):
        sink.append(
            (
                (instance or b"").decode("utf-8", "replace"),
                int(status),
                (message or b"").decode("utf-8", "replace"),
            )
        )
        if counter is not None:
            counter.value = len(sink)

    global _FMPY_PROXY_TARGET
    callbacks = fmi2CallbackFunctions()
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    target_logger = fmi2CallbackLoggerTYPE(logger)
    proxy = stepper.log_proxy()
    if proxy is not None:  # our proxy: this run's messages to this run's logger
        target = stepper.LogTarget(ctypes.cast(target_logger, c_void_p).value, None)
        callbacks.logger = fmi2CallbackLoggerTYPE(proxy)
        callbacks.componentEnvironment = ctypes.addressof(target)
        callbacks.keep_alive = (target_logger, target)  # as long as the callbacks live
    else:  # fmpy's proxy sends every message to the logger registered last: keep it
        callbacks.logger = target_logger
        addLoggerProxy(byref(callbacks))  # formats the FMU's printf-style arguments
        _FMPY_PROXY_TARGET = callbacks
    return callbacks


#: The callbacks last registered with fmpy's logger proxy (its one process-wide target
#: must never be freed: a message would then call freed memory).
_FMPY_PROXY_TARGET: Any = None


def read_default_experiment(ssp: Path) -> dict[str, float]:
    """startTime, stopTime and the OSP baseStepSize of the SSD's DefaultExperiment."""
    with zipfile.ZipFile(ssp) as zf:
        root = ElementTree.fromstring(zf.read("SystemStructure.ssd"))
    out: dict[str, float] = {}
    exp = root.find(f"{_SSD}DefaultExperiment")
    if exp is not None:
        for key in ("startTime", "stopTime"):
            if exp.get(key) is not None:
                out[key] = float(exp.get(key))  # type: ignore[arg-type]
        step = exp.find(f".//{_OSP}FixedStepAlgorithm")
        if step is not None and step.get("baseStepSize"):
            out["stepSize"] = float(step.get("baseStepSize"))  # type: ignore[arg-type]
    return out


def _parse_value(kind: str, text: str) -> Any:
    if kind == "Real":
        return float(text)
    if kind == "Integer":
        return int(text)
    if kind == "Boolean":
        return text.strip().lower() in ("true", "1")
    return text


def read_parameter_file(path: Path | str) -> dict[str, Any]:
    """Parameters of an ``.ssv`` file (schema-validated) as ``{name: value}``."""
    path = Path(path)
    if not path.exists():
        raise MasterError(f"parameter file {path} does not exist")
    try:
        pset = read_ssv(str(path))
    except Exception as exc:
        raise MasterError(f"parameter file {path} is not a valid SSV 1.0 file: {exc}") from exc
    return {p.name: _parse_value(p.type, p.value) for p in pset.parameters}


#: Marks a completely unpacked package in a reused folder (``run_ssp(unpacked=...)``).
_UNPACKED_MARK = ".ehss-unpacked"
#: Per process: parsed SSDs of reused folders and model descriptions of their FMUs.
_SSDS: dict[Path, Any] = {}
_MODEL_DESCRIPTIONS: dict[str, Any] = {}
#: Per process id: the folder holding one unpacked copy per package content, removed at
#: exit (by pid: a forked child makes its own, never unpacking into its parent's).
_PROCESS_FOLDER: dict[int, Path] = {}
#: Unpacking a folder is done by one thread at a time (threads may share a package).
_UNPACK_LOCK = threading.Lock()
#: Per process: loaded FMUs (fmpy's ``FMU2Slave``, library open, no instance) by
#: (FMU file, instance name), taken by a run and given back when it freed its instance.
#: ``FMU2Slave()`` wraps each FMI function with ``inspect.signature``: 2.5 ms per FMU
#: and run, measured (docs/speed.md). A run on a fresh unpacking never takes one.
_LOADED: dict[tuple[str, str], list[FMU2Slave]] = {}
_LOADED_LOCK = threading.Lock()


def _process_copy(ssp: Path) -> Path:
    """This process's folder for the package ``ssp``, named by its content (SHA-256).

    Runs of the same content share the unpacked files, the parsed SSD and the model
    descriptions, and load each FMU binary once; a changed package gets a new folder.
    The content is hashed on every run (~0.5 ms for the 0.6 MB package): a package
    rewritten in place is never mistaken for the old one. A process that ends without
    running its exit handlers (killed, ``os._exit``) leaves its folder in the temporary
    directory (``ehss_master_*``).
    """
    digest = hashlib.sha256(ssp.read_bytes()).hexdigest()[:20]
    pid = os.getpid()
    with _UNPACK_LOCK:
        if pid not in _PROCESS_FOLDER:
            folder = Path(tempfile.mkdtemp(prefix="ehss_master_"))
            atexit.register(shutil.rmtree, folder, True)
            _PROCESS_FOLDER[pid] = folder
        return _PROCESS_FOLDER[pid] / digest


def _unpack_beside(fmu: str, folder: Path) -> None:
    """Unpack ``fmu`` into ``folder`` through a new sibling folder renamed into place.

    A library of the old files may still be mapped in this process (the FMI shim stays
    loaded for good); writing over it in place crashed the process (measured), while
    unlinked files stay valid for their mappings and the new files are new inodes, which
    dlopen loads afresh.
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    fresh = Path(tempfile.mkdtemp(prefix=folder.name + ".", dir=folder.parent))
    extract(fmu, unzipdir=str(fresh))
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(fresh, folder)


class _Component:
    """One FMU instance with its variable maps and batched I/O references."""

    def __init__(self, name: str, fmu_path: Path, workdir: Path, sink: list, unzip: bool):
        if not fmu_path.exists():
            raise MasterError(f"component {name!r}: FMU {fmu_path.name} is missing from the SSP")
        self.name = name
        key = str(fmu_path)
        if not unzip and key in _MODEL_DESCRIPTIONS:
            self.md = _MODEL_DESCRIPTIONS[key]
        else:
            self.md = read_model_description(key)
        if self.md.coSimulation is None:
            raise MasterError(f"component {name!r}: {fmu_path.name} has no co-simulation interface")
        _MODEL_DESCRIPTIONS[key] = self.md
        self.vars = {v.name: v for v in self.md.modelVariables}
        folder = str(workdir / name)
        self.pool_key = (key, name)
        if unzip:
            with _LOADED_LOCK:
                stale = _LOADED.pop(self.pool_key, [])
            for old in stale:  # the pool's handles on the files replaced below
                old.freeLibrary()
            _unpack_beside(key, Path(folder))
        self.sink = sink
        with _LOADED_LOCK:
            idle = _LOADED.get(self.pool_key)
            fmu = idle.pop() if idle else None
        self.fmu = fmu or FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=folder,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.alive = False

    def close(self) -> None:
        """Terminate and free the instance (if it lives) and give the loaded FMU back for
        the next run. After fmi2Fatal the instance is left alone and the FMU not reused."""
        if not self.alive:
            return
        fmu = self.fmu
        try:
            fmu.terminate()
        except Exception:
            pass
        try:
            # fmi2FreeInstance without fmpy's freeInstance, which also closes the library.
            fmu.fmi2FreeInstance(fmu.component)
        except Exception:
            fmu.freeLibrary()
            return
        finally:
            self.alive = False
        fmu.component = None
        fmu.callbacks = None
        with _LOADED_LOCK:
            _LOADED.setdefault(self.pool_key, []).append(fmu)

    def variable(self, name: str, what: str) -> Any:
        if name not in self.vars:
            close = [n for n in self.vars if n.split(".")[-1] == name.split(".")[-1]][:3]
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise MasterError(f"component {self.name!r} has no variable {name!r} ({what}){hint}")
        return self.vars[name]

    def set_values(self, values: Mapping[str, Any], source: str) -> None:
        """Set parameters/start values by name, checking names and types."""
        grouped: dict[str, tuple[list[int], list[Any]]] = {}
        for key, value in values.items():
            var = self.variable(key, source)
            if var.causality not in ("parameter", "input") and var.variability != "tunable":
                raise MasterError(
                    f"{self.name}.{key} is an {var.causality}, not a parameter or input ({source})"
                )
            grouped.setdefault(var.type, ([], []))
            grouped[var.type][0].append(var.valueReference)
            grouped[var.type][1].append(_coerce(self.name, key, var.type, value, source))
        setters = {
            "Real": self.fmu.setReal,
            "Integer": self.fmu.setInteger,
            "Boolean": self.fmu.setBoolean,
            "String": self.fmu.setString,
        }
        for kind, (vrs, vals) in grouped.items():
            setters[kind](vrs, vals)


def _coerce(component: str, name: str, kind: str, value: Any, source: str) -> Any:
    where = f"{component}.{name}"
    if kind == "Real":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MasterError(
                f"{where} is Real; got {value!r} ({type(value).__name__}) from {source}"
            )
        return float(value)
    if kind == "Integer":
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise MasterError(f"{where} is Integer; got {value!r} from {source}")
        return int(value)
    if kind == "String":
        if not isinstance(value, str):
            raise MasterError(
                f"{where} is String; got {value!r} ({type(value).__name__}) from {source}"
            )
        return value
    if kind == "Boolean":
        return bool(value)
    raise MasterError(f"{where} has unsupported type {kind}")


ParameterFiles = Iterable[str | Path | tuple[str, str | Path]]
#: Parameter values per component: {component: {variable: (value, where it came from)}}.
Values = dict[str, dict[str, tuple[Any, str]]]
#: A connection as (source component, source vr, target component, target vr).
Link = tuple[str, int, str, int]
#: A recorded column as (component, connector, vr, causality).
Column = tuple[str, str, int, str]


def run_ssp(
    ssp: str | Path,
    parameter_files: ParameterFiles = (),
    overrides: Mapping[str, Any] | None = None,
    start_time: float | None = None,
    stop_time: float | None = None,
    step_size: float | None = None,
    order: str = "jacobi",
    sequence: Iterable[str] | None = None,
    progress: Callable[[float], None] | None = None,
    unpacked: str | Path | None = None,
    record: Iterable[str] | None = None,
) -> RunResult:
    """Run the system of an ``.ssp`` package and return the recorded time series.

    The stages: load the SSD and the FMUs, bind the parameters (SSD bindings, then
    ``parameter_files``, then ``overrides``), check connections and values, initialise,
    step.

    Parameters
    ----------
    ssp : path
        The SSP package (zip with ``SystemStructure.ssd`` and the FMUs).
    parameter_files : iterable
        ``.ssv`` files applied after the SSD's bindings. A plain path holds names
        ``component.variable``; a ``(component, path)`` pair holds names relative to
        that component (the form libcosim binds).
    overrides : mapping, optional
        ``{"component.variable": value}`` applied last.
    start_time, stop_time, step_size : float, optional
        Override the DefaultExperiment [s].
    order : {'jacobi', 'gauss_seidel'}
        Stepping order (module docstring).
    sequence : iterable of str, optional
        Component order for Gauss-Seidel (default: the SSD's element order).
    progress : callable, optional
        Called with the fraction done (0..1) every ~2 % of the run.
    unpacked : path, optional
        A folder kept for this package (one package per folder: name it by the package's
        content hash). The first run extracts the package and its FMUs into it; later
        runs in the process reuse the files, the parsed SSD and the model descriptions.
        Every run still gets fresh FMU instances. Default: a folder of this process
        named by the package's content (SHA-256), removed when the process exits: the
        same reuse without naming a folder (it saves ~45 ms of a run's ~60 ms set-up).
    record : iterable of str, optional
        The Real variables to record, as ``component.variable`` (default: every
        connector, in SSD order). Connections are exchanged either way.

    Raises
    ------
    MasterError
        For anything wrong before the first step. Failures during the run are
        returned in ``RunResult.error`` with the samples recorded so far.
    """
    ssp = Path(ssp)
    if order not in ORDERS:
        raise MasterError(f"order = {order!r} is unknown; allowed: {', '.join(ORDERS)}")
    if not ssp.is_file():
        raise MasterError(f"SSP file {ssp} does not exist or is not a file")
    workdir = Path(unpacked) if unpacked is not None else _process_copy(ssp)
    ssd = _SSDS.get(workdir)
    if ssd is None:
        ssd = _read_package(ssp)
    t0, h, n_steps = _experiment(ssp, start_time, stop_time, step_size)
    sink = _Log()
    callbacks = _callbacks(sink)
    components: dict[str, _Component] = {}
    try:
        with _UNPACK_LOCK:
            components = _load(ssp, ssd, workdir, sink)
            _SSDS[workdir] = ssd
        values = _bind(ssd, components, parameter_files, overrides)
        links = _check(ssd, components, values)
        columns = _columns(ssd, components) if record is None else _named(components, record)
        _initialise(components, values, callbacks, t0, t0 + n_steps * h, sink)
        result = _run(components, links, columns, t0, h, n_steps, order, sequence, sink, progress)
    finally:
        logged = len(sink)
        for comp in components.values():
            comp.close()
    result.log.extend(sink[logged:])  # what the FMUs said at fmi2Terminate
    return result


def _read_package(ssp: Path) -> Any:
    """The package's SSD, schema-validated by fmpy (``run_ssp`` checked that it exists)."""
    try:
        return read_ssd(str(ssp))
    except Exception as exc:
        raise MasterError(f"{ssp}: not a valid SSP 1.0 package: {exc}") from exc


def _experiment(
    ssp: Path, start_time: float | None, stop_time: float | None, step_size: float | None
) -> tuple[float, float, int]:
    """(t0 [s], h [s], number of steps): the caller's values, else the DefaultExperiment."""
    experiment = read_default_experiment(ssp)
    t0 = experiment.get("startTime", START_TIME) if start_time is None else start_time
    t_end = experiment.get("stopTime", STOP_TIME) if stop_time is None else stop_time
    h = experiment.get("stepSize") if step_size is None else step_size
    if h is None:
        raise MasterError(
            "no step size: the SSD has no osp:FixedStepAlgorithm baseStepSize and none was given"
        )
    for label, value in (("start_time", t0), ("stop_time", t_end), ("step_size", h)):
        if not math.isfinite(value):
            raise MasterError(f"{label} = {value!r} is not finite")
    if not h > 0:
        raise MasterError(f"step_size = {h!r} s must be > 0")
    if not t_end > t0:
        raise MasterError(f"stop_time = {t_end!r} s must exceed start_time = {t0!r} s")
    return t0, h, round((t_end - t0) / h)


def _load(ssp: Path, ssd: Any, workdir: Path, sink: list) -> dict[str, _Component]:
    """Extract the package (unless ``workdir`` holds it already) and load every
    component's FMU (not yet instantiated)."""
    mark = workdir / _UNPACKED_MARK
    unzip = not mark.exists()
    if unzip:
        with zipfile.ZipFile(ssp) as zf:
            zf.extractall(workdir / "ssp")
    components: dict[str, _Component] = {}
    for element in ssd.system.elements:
        if element.source is None:
            raise MasterError(f"component {element.name!r} has no source FMU")
        components[element.name] = _Component(
            element.name, workdir / "ssp" / element.source, workdir / "fmus", sink, unzip
        )
    mark.touch()
    return components


def _bind(
    ssd: Any,
    components: Mapping[str, _Component],
    parameter_files: ParameterFiles,
    overrides: Mapping[str, Any] | None,
) -> Values:
    """Parameter values per component: SSD bindings, then caller files, then overrides."""
    values: Values = {name: {} for name in components}
    for element in ssd.system.elements:
        for binding in element.parameterBindings:
            prefix = binding.prefix or ""
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    name = p.name[len(prefix) :] if prefix and p.name.startswith(prefix) else p.name
                    values[element.name][name] = (_parse_value(p.type, p.value), "SSD binding")
    for item in parameter_files:
        if isinstance(item, tuple):
            comp, path = item
            if comp not in components:
                raise MasterError(
                    f"parameter file {path}: no component {comp!r} in the SSP "
                    f"(components: {', '.join(components)})"
                )
            for key, value in read_parameter_file(path).items():
                values[comp][key] = (value, str(path))
        else:
            for key, value in read_parameter_file(item).items():
                comp, _, var = key.partition(".")
                if comp not in components or not var:
                    raise MasterError(
                        f"parameter file {item}: {key!r} does not name a component "
                        f"({', '.join(components)}) as 'component.variable'"
                    )
                values[comp][var] = (value, str(item))
    for key, value in (overrides or {}).items():
        comp, _, var = key.partition(".")
        if comp not in components or not var:
            raise MasterError(
                f"override {key!r} does not name a component ({', '.join(components)}) "
                "as 'component.variable'"
            )
        values[comp][var] = (value, "override")
    return values


def _check(ssd: Any, components: Mapping[str, _Component], values: Values) -> list[Link]:
    """Check every connection and parameter value before anything is instantiated."""
    links = []
    for c in ssd.system.connections:
        for comp_name in (c.startElement, c.endElement):
            if comp_name not in components:
                raise MasterError(f"connection names unknown component {comp_name!r}")
        src = components[c.startElement].variable(c.startConnector, "connection source")
        dst = components[c.endElement].variable(c.endConnector, "connection target")
        if src.causality != "output":
            raise MasterError(f"{c.startElement}.{c.startConnector} is not an output")
        if dst.causality != "input":
            raise MasterError(f"{c.endElement}.{c.endConnector} is not an input")
        if src.type != dst.type:
            raise MasterError(
                f"type mismatch: {c.startElement}.{c.startConnector} ({src.type}) -> "
                f"{c.endElement}.{c.endConnector} ({dst.type})"
            )
        links.append((c.startElement, src.valueReference, c.endElement, dst.valueReference))
    for name in components:
        for key, (value, source) in values[name].items():
            var = components[name].variable(key, source)
            _coerce(name, key, var.type, value, source)
    return links


def _columns(ssd: Any, components: Mapping[str, _Component]) -> list[Column]:
    """The recorded (Real) connectors, per component in SSD order."""
    columns: list[Column] = []
    for element in ssd.system.elements:
        comp = components[element.name]
        for conn in element.connectors:
            var = comp.variable(conn.name, "connector")
            if var.type == "Real":
                columns.append((element.name, conn.name, var.valueReference, var.causality))
    return columns


def _named(components: Mapping[str, _Component], names: Iterable[str]) -> list[Column]:
    """The columns of the Real variables ``names`` (``component.variable``), checked."""
    columns: list[Column] = []
    for key in names:
        comp, _, var_name = key.partition(".")
        if comp not in components or not var_name:
            raise MasterError(
                f"record {key!r} does not name a component ({', '.join(components)}) "
                "as 'component.variable'"
            )
        var = components[comp].variable(var_name, "record")
        if var.type != "Real":
            raise MasterError(f"record {key!r} is {var.type}; only Real variables are recorded")
        columns.append((comp, var_name, var.valueReference, var.causality))
    return columns


def _initialise(
    components: Mapping[str, _Component],
    values: Values,
    callbacks: Any,
    t0: float,
    t_end: float,
    sink: list,
) -> None:
    """Instantiate, set the parameters in initialisation mode, exit it (errors named)."""
    for name, comp in components.items():
        comp.fmu.instantiate(callbacks=callbacks, loggingOn=True)
        comp.alive = True
        comp.fmu.setupExperiment(startTime=t0, stopTime=t_end)
        comp.fmu.enterInitializationMode()
        comp.set_values({k: v for k, (v, _) in values[name].items()}, "parameters")
    for name, comp in components.items():
        before = len(sink)
        _call(comp, "exitInitializationMode", t0, sink)
        errors = [m for (_, status, m) in sink[before:] if status >= 3]
        if errors:
            raise MasterError(f"component {name!r} rejected its parameters: " + "; ".join(errors))


def _call(comp: _Component, method: str, t: float, sink: list, *args: Any) -> None:
    """Call an FMI function; turn its failure into a MasterError with the FMU's log."""
    before = len(sink)
    try:
        getattr(comp.fmu, method)(*args)
    except FMICallException as exc:
        raise _failure(comp, t, exc, sink[before:]) from exc


def _failure(
    comp: _Component, t: float, exc: FMICallException, logged: list[tuple[str, int, str]]
) -> MasterError:
    """The MasterError for a failed FMI call of ``comp``, with what it logged meanwhile."""
    msgs = [m for (_, status, m) in logged if status >= 2]
    if "fatal" in str(exc):
        comp.alive = False  # after fmi2Fatal the instance must not be touched again
    detail = "; ".join(msgs) if msgs else "no log message"
    return MasterError(f"component {comp.name!r} at t = {t:g} s: {exc} FMU says: {detail}")


def _raw(fmu: FMU2Slave, name: str) -> Callable[..., Any]:
    """The FMI function ``name`` of ``fmu`` as a bare ctypes call that raises
    FMICallException on a status above fmi2Warning, as fmpy's wrapper does.

    fmpy's own wrapper (logging hooks, a dict lookup per call) is used where its table
    of loaded functions (``_functions``, fmpy 0.3) is not there.
    """
    f = stepper.bare_function(fmu, name)
    if f is None:
        return getattr(fmu, name)

    def call(*args: Any) -> int:
        status = f(*args)
        if status > fmi2Warning:
            raise FMICallException(function=name, status=status)
        return status

    return call


class _Port:
    """One component's batched I/O: value references and value buffers, allocated once."""

    def __init__(self, comp: _Component, out_vrs: list[int], in_vrs: list[int]):
        fmu = comp.fmu
        self.comp = comp
        self.handle = fmu.component
        self.get_real = _raw(fmu, "fmi2GetReal")
        self.set_real = _raw(fmu, "fmi2SetReal")
        self.do_step = _raw(fmu, "fmi2DoStep")
        #: All three are bare ctypes calls (the compiled loop can call them directly).
        self.raw = all(stepper.bare_function(fmu, n) is not None for n in stepper.CALLS)
        self.n_out, self.n_in = len(out_vrs), len(in_vrs)
        self.out_vrs = (c_uint * self.n_out)(*out_vrs)
        self.out = (c_double * self.n_out)()
        self.in_vrs = (c_uint * self.n_in)(*in_vrs)
        self.inp = (c_double * self.n_in)()
        self.out_view = np.frombuffer(self.out, dtype=np.float64) if self.n_out else None
        self.in_view = np.frombuffer(self.inp, dtype=np.float64) if self.n_in else None
        #: (input slot, source port, source output slot) per connection into this one.
        self.feeds: list[tuple[int, _Port, int]] = []

    def read(self) -> None:
        if self.n_out:
            self.get_real(self.handle, self.out_vrs, self.n_out, self.out)

    def feed(self) -> None:
        if self.n_in:
            inp = self.inp
            for slot, src, j in self.feeds:
                inp[slot] = src.out[j]
            self.set_real(self.handle, self.in_vrs, self.n_in, inp)

    def step(self, t: float, h: float) -> None:
        self.do_step(self.handle, t, h, fmi2True)


def _step_python(
    port_list: list[_Port],
    seq_ports: list[_Port],
    outs: dict[str, np.ndarray],
    ins: dict[str, np.ndarray],
    t0: float,
    h: float,
    n_steps: int,
    order: str,
    sink: list,
    progress: Callable[[float], None] | None,
) -> tuple[int, str | None]:
    """The stepping loop in Python (the twin of ``csrc/stepper.c``): (k_done, error)."""
    error = None
    k_done = -1
    next_report = 0.0
    fed_ports = [p for p in port_list if p.n_in]
    current = port_list[0]  # the component being called (for the error message)
    for k in range(n_steps + 1):
        t = t0 + k * h
        before = len(sink)
        try:
            for port in port_list:
                if port.n_out:
                    outs[port.comp.name][k] = port.out_view
            if order == "jacobi" or k == n_steps:
                for port in fed_ports:
                    current = port
                    port.feed()
                    ins[port.comp.name][k] = port.in_view
                if k == n_steps:
                    k_done = k
                    break
                for port in port_list:
                    current = port
                    port.step(t, h)
                for port in port_list:
                    current = port
                    port.read()
            else:
                for port in seq_ports:
                    current = port
                    if port.n_in:
                        port.feed()
                        ins[port.comp.name][k] = port.in_view
                    port.step(t, h)
                    port.read()
        except FMICallException as exc:
            error = _step_failure(current, t, exc, sink[before:])
            k_done = k - 1 if k > 0 else 0
            break
        k_done = k
        if progress is not None and k / n_steps >= next_report:
            progress(k / n_steps)
            next_report += 0.02
    return k_done, error


def _step_failure(port: _Port, t: float, exc: FMICallException, logged: list) -> str:
    """The error of a failed step: the FMU's own messages of that step, else all of them."""
    name = port.comp.name
    mine = [m for m in logged if m[0] == name] or logged
    return str(_failure(port.comp, t, exc, mine))


def _compiled_loop(
    port_list: list[_Port], sequence: list[int], outs: dict[str, np.ndarray], ins: dict
) -> stepper.Loop | None:
    """The compiled loop over these ports, or None where the Python loop must run (not
    built, switched off, or an FMU whose calls fmpy wraps)."""
    if not stepper.enabled() or not all(p.raw for p in port_list):
        return None
    index = {id(p): i for i, p in enumerate(port_list)}
    return stepper.Loop(
        [
            (
                p.comp.fmu, p.handle, p.out_vrs, p.out, p.in_vrs, p.inp,
                [(slot, index[id(src)], j) for slot, src, j in p.feeds],
                outs[p.comp.name], ins[p.comp.name],
            )
            for p in port_list
        ],
        sequence,
    )  # fmt: skip


#: Communication points per call of the compiled loop without a progress callback (the
#: interpreter gets control back between calls: Ctrl-C stays prompt).
CHUNK = 5000


def _step_compiled(
    loop: stepper.Loop,
    port_list: list[_Port],
    t0: float,
    h: float,
    n_steps: int,
    order: str,
    sink: _Log,
    progress: Callable[[float], None] | None,
) -> tuple[int, str | None]:
    """The stepping loop in C, in chunks that end where ``progress`` is due: (k_done,
    error), as :func:`_step_python` returns them."""
    jacobi = order == "jacobi"
    k, next_report = 0, 0.0
    while k <= n_steps:
        k_to = min(n_steps, k + CHUNK - 1)
        if progress is not None:  # the first k whose fraction reaches the next report
            due = max(k, min(n_steps, math.ceil(next_report * n_steps)))
            while due > k and (due - 1) / n_steps >= next_report:
                due -= 1
            while due < n_steps and due / n_steps < next_report:
                due += 1
            k_to = min(k_to, due)
        if not loop.run(jacobi, t0, h, k, k_to, n_steps, sink.counter):
            stop = loop.stop
            exc = FMICallException(function=stepper.CALLS[stop.call], status=stop.status)
            t = t0 + stop.k * h
            error = _step_failure(port_list[stop.port], t, exc, sink[stop.logged :])
            return (stop.k - 1 if stop.k > 0 else 0), error
        if k_to == n_steps:
            return n_steps, None
        if progress is not None and k_to / n_steps >= next_report:
            progress(k_to / n_steps)
            next_report += 0.02
        k = k_to + 1
    return n_steps, None


def _run(
    components: dict[str, _Component],
    links: list[Link],
    columns: list[Column],
    t0: float,
    h: float,
    n_steps: int,
    order: str,
    sequence: Iterable[str] | None,
    sink: _Log,
    progress: Callable[[float], None] | None,
) -> RunResult:
    names = list(components)
    seq = list(sequence) if sequence is not None else names
    unknown = [s for s in seq if s not in components]
    if unknown or sorted(seq) != sorted(names):
        raise MasterError(f"sequence {seq} must name each component once: {', '.join(names)}")
    # Outputs read each step: the recorded ones and the connections' sources.
    out_vrs: dict[str, list[int]] = {n: [] for n in names}
    for c, _, vr, caus in columns:
        if caus == "output" and vr not in out_vrs[c]:
            out_vrs[c].append(vr)
    for src, vr, _, _ in links:
        if vr not in out_vrs[src]:
            out_vrs[src].append(vr)
    in_vrs: dict[str, list[int]] = {n: [] for n in names}
    for _, _, dst, dvr in links:
        in_vrs[dst].append(dvr)
    ports = {n: _Port(components[n], out_vrs[n], in_vrs[n]) for n in names}
    for src, svr, dst, dvr in links:
        port = ports[dst]
        port.feeds.append((in_vrs[dst].index(dvr), ports[src], out_vrs[src].index(svr)))
    # Per-step copies of every buffer; the recorded columns are picked at the end.
    outs = {n: np.full((n_steps + 1, ports[n].n_out), np.nan) for n in names}
    ins = {n: np.full((n_steps + 1, ports[n].n_in), np.nan) for n in names}
    times = t0 + h * np.arange(n_steps + 1)
    # Inputs no connection feeds keep the values set at initialisation: read them once.
    fed = {(dst, dvr) for (_, _, dst, dvr) in links}
    unfed: dict[tuple[str, int], float] = {}
    for c in names:
        vrs = [vr for (cc, _, vr, caus) in columns if cc == c and caus == "input"]
        vrs = [vr for vr in vrs if (c, vr) not in fed]
        if vrs:
            unfed.update(zip([(c, vr) for vr in vrs], components[c].fmu.getReal(vrs), strict=True))

    port_list = [ports[n] for n in names]
    for port in port_list:
        port.read()
    loop = _compiled_loop(port_list, [names.index(n) for n in seq], outs, ins)
    if loop is not None:
        k_done, error = _step_compiled(loop, port_list, t0, h, n_steps, order, sink, progress)
    else:
        seq_ports = [ports[n] for n in seq]
        k_done, error = _step_python(
            port_list, seq_ports, outs, ins, t0, h, n_steps, order, sink, progress
        )
    if progress is not None and error is None:
        progress(1.0)
    rows = slice(0, k_done + 1)
    table: dict[str, np.ndarray] = {"time": times[rows]}
    for c, conn, vr, caus in columns:
        key = f"{c}.{conn}"
        if caus == "output":
            table[key] = outs[c][rows, out_vrs[c].index(vr)]
        elif (c, vr) in fed:
            table[key] = ins[c][rows, in_vrs[c].index(vr)]
        elif (c, vr) in unfed:
            table[key] = np.full(k_done + 1, unfed[(c, vr)])
        else:  # a parameter or local: its value does not change during the run
            table[key] = np.full(k_done + 1, components[c].fmu.getReal([vr])[0])
    return RunResult(data=structured(table), error=error, log=list(sink))
