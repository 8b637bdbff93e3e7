"""Random FMI 2.0 call sequences on both FMUs, each example in a child fmpy host.

A hypothesis ``RuleBasedStateMachine`` drives ``tests/fuzz_host.py`` (a child process
that makes the raw FMI calls through fmpy) with calls in any order, legal or not, with
any values (NaN, +-inf, huge, denormal, negative, empty, long, non-ASCII or invalid
strings, NULL, stale or foreign instance and state pointers). The child runs with
Python's and glibc's allocator checks on (``PYTHONMALLOC=debug``, ``MALLOC_CHECK_=3``,
``MALLOC_PERTURB_``), so a double free or a use after free aborts it. Properties, per
call: the child answers (no crash, no hang) with a status, never fmi2Fatal; a call the
standard does not allow in the current state gets fmi2Error with a message naming the
call and the state; a refused argument gets fmi2Error and changes nothing; restoring an
FMU state restores the outputs and the machine state. At the end of each example the
child must exit with status 0 (heap corruption shows at exit).

Budget: ``EHSS_FUZZ_EXAMPLES`` examples (default 40, about 40 s on two cores) of up
to ``EHSS_FUZZ_STEPS`` calls (default 40). The long run (docs/robustness.md)::

    EHSS_FUZZ_EXAMPLES=2000 PYTHONPATH=. python3 -m pytest -q tests/test_fmi_fuzz.py
"""

from __future__ import annotations

import math
import os
import pickle
import random
import select
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from fmpy import read_model_description
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    Bundle,
    RuleBasedStateMachine,
    consumes,
    initialize,
    invariant,
    multiple,
    precondition,
    rule,
    run_state_machine_as_test,
)

pytestmark = pytest.mark.fmu
HERE = Path(__file__).resolve().parent
EXAMPLES = int(os.environ.get("EHSS_FUZZ_EXAMPLES", "40"))
STEPS = int(os.environ.get("EHSS_FUZZ_STEPS", "40"))
CALL_TIMEOUT = 60.0  # [s] a call that takes longer is a hang
OK, WARNING, DISCARD, ERROR, FATAL = range(5)
#: Calls made per (function -> status), printed at the end (pytest -s).
COUNTS: Counter = Counter()

# The FMI 2.0 co-simulation states the shim keeps.
INST, INIT, DONE, FAILED, TERM, ERR = (
    "instantiated",
    "initializationMode",
    "stepComplete",
    "stepFailed",
    "terminated",
    "error",
)
ANY = {INST, INIT, DONE, FAILED, TERM, ERR}
GETTABLE = {INIT, DONE, FAILED, TERM, ERR}
SETTABLE = {INST, INIT, DONE}

SPECIAL_REALS = [
    0.0, -0.0, 1.0, -1.0, 1e-3, 25.0, math.nan, math.inf, -math.inf, 1e308, -1e308,
    5e-324, -5e-324, 2.2250738585072014e-308, 1e-300,
]  # fmt: skip
REALS = st.one_of(st.sampled_from(SPECIAL_REALS), st.floats(allow_nan=True))
INTEGERS = st.one_of(st.sampled_from([0, 1, -1, 2, 15, 2**31 - 1, -(2**31)]),
                     st.integers(-(2**31), 2**31 - 1))  # fmt: skip
GOOD_STRINGS = st.one_of(
    st.sampled_from(["ndo_anc", "pid", "smc", "sine", "external", "lqr", "", "ü日本"]),
    st.text(max_size=20),
    st.just("x" * 100_000),
).map(lambda s: s.encode("utf-8", "surrogatepass"))
BAD_STRINGS = st.sampled_from([None, b"\xff\xfe", b"abc\xc3", b"\xed\xa0\x80", b"\xc0\xaf"])
STEPS_H = st.one_of(
    st.just(1e-3),
    st.sampled_from(
        [5e-4, 2e-3, 1e-2, 0.0, -0.0, -1e-3, math.nan, math.inf, -math.inf, 1e300, 5e-324, 1e-7]
    ),
)


def _bad_utf8(data: bytes | None) -> bool:
    if data is None:
        return True
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return True
    return False


class Child:
    """The child host: one process per example."""

    def __init__(self, folder: Path):
        env = dict(os.environ)
        env.update(
            PYTHONMALLOC="debug",
            MALLOC_CHECK_="3",
            MALLOC_PERTURB_="165",
            PYTHONPATH=os.pathsep.join([str(HERE.parent), env.get("PYTHONPATH", "")]),
        )
        self.proc = subprocess.Popen(
            [sys.executable, str(HERE / "fuzz_host.py"), str(folder)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        self.calls: list[str] = []
        assert self._read() == "ready"

    def _read(self):
        head = self._read_exact(8)
        (n,) = struct.unpack("<Q", head)
        return pickle.loads(self._read_exact(n))

    def _read_exact(self, n: int) -> bytes:
        out = b""
        fd = self.proc.stdout.fileno()
        while len(out) < n:
            ready, _, _ = select.select([fd], [], [], CALL_TIMEOUT)
            if not ready:
                self.proc.kill()
                raise AssertionError(f"hang: no answer in {CALL_TIMEOUT} s after {self.calls}")
            chunk = os.read(fd, n - len(out))
            if not chunk:
                code = self.proc.wait()
                err = self.proc.stderr.read().decode("utf-8", "replace")[-3000:]
                raise AssertionError(f"the host died (exit {code}) after {self.calls[-5:]}:\n{err}")
            out += chunk
        return out

    def __call__(self, op: str, *args):
        self.calls.append(op)
        data = pickle.dumps((op, args))
        self.proc.stdin.write(struct.pack("<Q", len(data)) + data)
        self.proc.stdin.flush()
        status, payload, log = self._read()
        COUNTS[f"{args[1] if op == 'simple' else op} -> {status}"] += 1
        assert status in (OK, WARNING, DISCARD, ERROR), f"{op}{args!r:.200}: status {status}"
        return status, payload, log

    def close(self) -> None:
        data = pickle.dumps(("quit", ()))
        self.proc.stdin.write(struct.pack("<Q", len(data)) + data)
        self.proc.stdin.close()
        try:
            code = self.proc.wait(timeout=CALL_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError(f"hang at exit after {self.calls[-5:]}") from None
        err = self.proc.stderr.read().decode("utf-8", "replace")[-3000:]
        assert code == 0, f"the host exited with {code} after {self.calls[-5:]}:\n{err}"


class Instance:
    """The test's model of one instance."""

    def __init__(self, index: int, fmu: str):
        self.index, self.fmu = index, fmu
        self.phase = INST
        self.freed = False
        self.t = 0.0


class State:
    """The test's model of one FMU state."""

    def __init__(self, slot: int, owner: Instance, phase: str, outputs: list | None):
        self.slot, self.owner, self.phase, self.outputs = slot, owner, phase, outputs
        self.freed = False


def _names(log) -> str:
    return " | ".join(m for _, m in log)


class FmiCalls(RuleBasedStateMachine):
    """FMI calls on both FMUs in any order with any values."""

    folder: Path  # set by the test
    instances = Bundle("instances")
    states = Bundle("states")

    def __init__(self):
        super().__init__()
        self.child = Child(self.folder)
        self.vars = {}
        for fmu in ("plant", "controller"):
            md = read_model_description(str(self.folder / f"{fmu}.fmu"))
            self.vars[fmu] = {v.name: v for v in md.modelVariables}
        self.next_slot = 0
        self.stale: list[Instance] = []  # freed instances: their pointers are stale
        self.blobs: list[tuple[Instance, bytes, State]] = []

    def teardown(self):
        self.child.close()

    # ------------------------------------------------------------------ helpers
    def expect_refused(self, inst: Instance, call: str, allowed: set, status, log) -> bool:
        """Check the answer of a call the state machine forbids; True if it was forbidden."""
        if inst.freed:
            assert status == ERROR, f"{call} on a freed instance: status {status}"
            return True
        if inst.phase not in allowed:
            assert status == ERROR, f"{call} in state {inst.phase}: status {status}"
            text = _names(log)
            assert call in text and inst.phase in text, f"{call} in {inst.phase}: log {text!r}"
            return True
        return False

    def outputs_of(self, inst: Instance) -> list[float] | None:
        names = [n for n, v in self.vars[inst.fmu].items() if v.causality == "output"]
        vrs = [self.vars[inst.fmu][n].valueReference for n in names]
        status, values, _ = self.child("get", inst.index, "Real", vrs)
        assert status == OK
        return values

    def valid_refs(self, inst: Instance, vrs: list[int], kind: str, setting: bool) -> bool:
        by_vr = {v.valueReference: v for v in self.vars[inst.fmu].values()}
        for vr in vrs:
            v = by_vr.get(vr)
            if v is None or v.type != kind:
                return False
            if setting:
                if v.causality not in ("parameter", "input"):
                    return False
                if (
                    v.causality == "parameter"
                    and v.variability == "fixed"
                    and inst.phase
                    not in (
                        INST,
                        INIT,
                    )
                ):
                    return False
        return True

    # ------------------------------------------------------------------ instances
    @initialize(target=instances)
    def first(self):
        status, index, _ = self.child("instantiate", "plant", b"p0", 1, True)
        assert status == OK
        plant = Instance(index, "plant")
        status, index, _ = self.child("instantiate", "controller", b"c0", 1, True)
        assert status == OK
        return multiple(plant, Instance(index, "controller"))

    @rule(
        target=instances,
        fmu=st.sampled_from(["plant", "controller"]),
        name=st.one_of(st.just(b"x"), st.none(), st.just("ü".encode()), st.just(b"\xff")),
        kind=st.sampled_from([1, 1, 1, 0, 7]),
        resources=st.booleans(),
    )
    def instantiate(self, fmu, name, kind, resources):
        status, index, log = self.child("instantiate", fmu, name, kind, resources)
        good = name is not None and not _bad_utf8(name) and kind == 1 and resources
        if not good:
            assert status == ERROR, f"instantiate({name!r}, {kind}, {resources}) succeeded"
            return multiple()
        assert status == OK, _names(log)
        return Instance(index, fmu)

    @rule(inst=consumes(instances))
    def free_instance(self, inst):
        self.child("free_instance", inst.index)
        inst.freed = True
        self.stale.append(inst)

    @precondition(lambda self: self.stale)
    @rule(data=st.data())
    def call_freed_instance(self, data):
        inst = data.draw(st.sampled_from(self.stale))
        status, _, _ = self.child("simple", inst.index, "fmi2DoStep", 0.0, 1e-3, 1)
        assert status == ERROR
        status, _, _ = self.child("get", inst.index, "Real", [0])
        assert status == ERROR

    # ------------------------------------------------------------------ the state machine
    @rule(inst=instances, t0=REALS, stop=st.one_of(st.none(), REALS))
    def setup_experiment(self, inst, t0, stop):
        args = (0, 0.0, t0, int(stop is not None), stop if stop is not None else 0.0)
        status, _, log = self.child("simple", inst.index, "fmi2SetupExperiment", *args)
        if self.expect_refused(inst, "fmi2SetupExperiment", {INST}, status, log):
            return
        good = math.isfinite(t0) and (stop is None or (math.isfinite(stop) and stop >= t0))
        assert status == (OK if good else ERROR), _names(log)
        if good:
            inst.t = t0

    @rule(inst=instances)
    def enter_initialization_mode(self, inst):
        status, _, log = self.child("simple", inst.index, "fmi2EnterInitializationMode")
        if self.expect_refused(inst, "fmi2EnterInitializationMode", {INST}, status, log):
            return
        assert status == OK, _names(log)
        inst.phase = INIT

    @rule(inst=instances)
    def exit_initialization_mode(self, inst):
        status, _, log = self.child("simple", inst.index, "fmi2ExitInitializationMode")
        if self.expect_refused(inst, "fmi2ExitInitializationMode", {INIT}, status, log):
            return
        assert status in (OK, ERROR), _names(log)  # ERROR: a parameter set is rejected
        inst.phase = DONE if status == OK else ERR

    @rule(inst=instances, h=STEPS_H, on_time=st.booleans())
    def do_step(self, inst, h, on_time):
        t = inst.t if on_time else -1.0
        status, _, log = self.child("simple", inst.index, "fmi2DoStep", t, h, 1)
        if self.expect_refused(inst, "fmi2DoStep", {DONE}, status, log):
            return
        if not (math.isfinite(h) and h > 0):
            assert status == ERROR and "communicationStepSize" in _names(log)
            return  # refused before the model: the instance stays usable
        assert status in (OK, WARNING, ERROR), _names(log)
        if status == ERROR:
            inst.phase = ERR
        else:
            inst.t = t + h

    @rule(inst=instances, reference=st.sampled_from([None, b"sine", b"external"]))
    def initialise(self, inst, reference):
        """The usual prefix (setup, enter, parameters, exit): reaches the deeper states."""
        self.setup_experiment(inst, 0.0, None)
        self.enter_initialization_mode(inst)
        if reference is not None and inst.fmu == "controller":
            self._set(inst, "String", [self.vars["controller"]["reference"].valueReference],
                      [reference])  # fmt: skip
        self.exit_initialization_mode(inst)

    @rule(inst=instances, n=st.integers(1, 30), h=st.sampled_from([1e-3, 1e-3, 5e-4, 2e-3]),
          u=REALS)  # fmt: skip
    def run_steps(self, inst, n, h, u):
        """Legal steps with an input set before each: the model's own checks at work."""
        name = "u" if inst.fmu == "plant" else "y"
        for _ in range(n):
            self._set(inst, "Real", [self.vars[inst.fmu][name].valueReference], [u])
            self.do_step(inst, h, True)
            if inst.phase != DONE:
                break
            u = 0.0 if not math.isfinite(u) else u * 0.5

    @rule(inst=instances)
    def terminate(self, inst):
        status, _, log = self.child("simple", inst.index, "fmi2Terminate")
        if self.expect_refused(inst, "fmi2Terminate", {DONE, FAILED, ERR}, status, log):
            return
        assert status == OK, _names(log)
        inst.phase = TERM

    @rule(inst=instances)
    def reset(self, inst):
        status, _, log = self.child("simple", inst.index, "fmi2Reset")
        if self.expect_refused(inst, "fmi2Reset", ANY, status, log):
            return
        assert status == OK, _names(log)
        inst.phase, inst.t = INST, 0.0

    @rule(inst=instances, call=st.sampled_from(["fmi2CancelStep"]))
    def cancel_step(self, inst, call):
        status, _, _ = self.child("simple", inst.index, call)
        assert status == ERROR

    @rule(inst=instances, kind=st.sampled_from([0, 1, 2, 3, 99]))
    def real_status(self, inst, kind):
        status, _, log = self.child("real_status", inst.index, kind)
        if self.expect_refused(inst, "fmi2GetRealStatus", {DONE, FAILED, TERM}, status, log):
            return
        assert status in (OK, DISCARD, ERROR)

    @rule(inst=instances, on=st.booleans(), cats=st.lists(st.sampled_from([b"logAll", None])))
    def debug_logging(self, inst, on, cats):
        status, _, log = self.child("debug_logging", inst.index, int(on), cats)
        if self.expect_refused(inst, "fmi2SetDebugLogging", ANY, status, log):
            return
        assert status == (ERROR if None in cats else OK)

    # ------------------------------------------------------------------ variables
    def _vrs(self, data, inst: Instance, kind: str) -> list[int]:
        own = [v.valueReference for v in self.vars[inst.fmu].values() if v.type == kind]
        other = [v.valueReference for v in self.vars[inst.fmu].values() if v.type != kind]
        pools = [pool for pool in (own, other, [10**6, 2**32 - 1, 2**31]) if pool]
        choice = st.one_of(*(st.sampled_from(pool) for pool in pools))
        return data.draw(st.lists(choice, max_size=4))

    @rule(inst=instances, kind=st.sampled_from(["Real", "Integer", "String", "Boolean"]),
          data=st.data())  # fmt: skip
    def get(self, inst, kind, data):
        vrs = self._vrs(data, inst, kind)
        status, _, log = self.child("get", inst.index, kind, vrs)
        if self.expect_refused(inst, f"fmi2Get{kind}", GETTABLE, status, log):
            return
        assert status == (OK if self.valid_refs(inst, vrs, kind, False) else ERROR), _names(log)

    @rule(inst=instances, data=st.data())
    def set_named(self, inst, data):
        """A parameter, input or output by name, with any value of its type."""
        name = data.draw(st.sampled_from(sorted(self._interesting(inst.fmu))))
        var = self.vars[inst.fmu][name]
        kind = var.type
        strategy = {
            "Real": REALS,
            "Integer": INTEGERS,
            "String": st.one_of(GOOD_STRINGS, BAD_STRINGS),
        }[kind]
        value = data.draw(strategy)
        self._set(inst, kind, [var.valueReference], [value])

    @rule(inst=instances, kind=st.sampled_from(["Real", "Integer", "Boolean", "String"]),
          data=st.data())  # fmt: skip
    def set_any(self, inst, kind, data):
        vrs = self._vrs(data, inst, kind)
        strategy = {"Real": REALS, "Integer": INTEGERS, "Boolean": st.sampled_from([0, 1, 7]),
                    "String": GOOD_STRINGS}[kind]  # fmt: skip
        values = [data.draw(strategy) for _ in vrs]
        self._set(inst, kind, vrs, values)

    def _set(self, inst: Instance, kind: str, vrs: list[int], values: list):
        status, _, log = self.child("set", inst.index, kind, vrs, values)
        if self.expect_refused(inst, f"fmi2Set{kind}", SETTABLE, status, log):
            return
        good = self.valid_refs(inst, vrs, kind, True)
        if kind == "String":
            good = good and not any(_bad_utf8(v) for v in values)
        assert status == (OK if good else ERROR), (vrs, values, _names(log))

    @staticmethod
    def _interesting(fmu: str) -> set[str]:
        if fmu == "plant":
            return {"u", "F_ext", "m", "beta_e", "V_t", "y_0", "p_L0", "h_max", "y"}
        return {"y", "v", "p_L", "y_ref", "algorithm", "reference", "sample_delay",
                "ndo_anc.kappa_2", "c_y", "pid.k_p", "u"}  # fmt: skip

    # ------------------------------------------------------------------ FMU states
    @rule(target=states, inst=instances)
    def get_state(self, inst):
        slot = self.next_slot
        self.next_slot += 1
        status, _, log = self.child("get_state", inst.index, slot)
        if self.expect_refused(inst, "fmi2GetFMUstate", ANY, status, log):
            return multiple()
        assert status == OK, _names(log)
        outputs = self.outputs_of(inst) if inst.phase in GETTABLE else None
        return State(slot, inst, inst.phase, outputs)

    @rule(inst=instances, state=states)
    def set_state(self, inst, state):
        status, _, log = self.child("set_state", inst.index, state.slot)
        if self.expect_refused(inst, "fmi2SetFMUstate", ANY, status, log):
            return
        if state.freed or state.owner is not inst:
            assert status == ERROR and "not an FMU state of this instance" in _names(log)
            return
        assert status == OK, _names(log)
        inst.phase = state.phase
        if state.outputs is not None:
            assert _same(self.outputs_of(inst), state.outputs)

    @rule(inst=instances, state=states)
    def free_state(self, inst, state):
        status, cleared, log = self.child("free_state", inst.index, state.slot)
        if self.expect_refused(inst, "fmi2FreeFMUstate", ANY, status, log):
            return
        if state.freed or state.owner is not inst:
            assert status == ERROR, _names(log)
            return
        assert status == OK and cleared is None  # the host's pointer is cleared
        state.freed = True

    @rule(inst=instances, state=states, delta=st.sampled_from([0, 0, 0, -1, 1, -(10**6)]))
    def serialize(self, inst, state, delta):
        status, blob, log = self.child("serialize", inst.index, state.slot, delta)
        if self.expect_refused(inst, "fmi2SerializedFMUstateSize", ANY, status, log):
            return
        if state.freed or state.owner is not inst:
            assert status == ERROR
            return
        assert status == (OK if delta == 0 else ERROR), _names(log)
        if status == OK:
            self.blobs.append((inst, blob, state))

    @precondition(lambda self: self.blobs)
    @rule(target=states, inst=instances, data=st.data(),
          damage=st.sampled_from(["none", "none", "flip", "cut", "empty", "junk"]))  # fmt: skip
    def deserialize(self, inst, data, damage):
        source, blob, origin = data.draw(st.sampled_from(self.blobs))
        if damage == "flip" and blob:
            i = data.draw(st.integers(0, len(blob) - 1))
            blob = blob[:i] + bytes([blob[i] ^ 0x40]) + blob[i + 1 :]
        elif damage == "cut":
            blob = blob[: len(blob) // 2]
        elif damage == "empty":
            blob = b""
        elif damage == "junk":
            blob = os.urandom(64)
        slot = self.next_slot
        self.next_slot += 1
        status, _, log = self.child("deserialize", inst.index, blob, slot)
        if self.expect_refused(inst, "fmi2DeSerializeFMUstate", ANY, status, log):
            return multiple()
        if damage != "none" or source.fmu != inst.fmu:
            assert status == ERROR, (damage, source.fmu, inst.fmu)
            return multiple()
        assert status == OK, _names(log)
        return State(slot, inst, origin.phase, origin.outputs)

    @invariant()
    def alive(self):
        assert self.child.proc.poll() is None, "the host process died"


def _same(a: list[float], b: list[float]) -> bool:
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def test_random_fmi_call_sequences_never_crash(fmu_dir: Path) -> None:
    FmiCalls.folder = fmu_dir
    budget = settings(
        max_examples=EXAMPLES,
        stateful_step_count=STEPS,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    COUNTS.clear()
    run_state_machine_as_test(FmiCalls, settings=budget)
    print(f"{EXAMPLES} examples, {sum(COUNTS.values())} FMI calls; per call -> status:")
    for key, n in sorted(COUNTS.items()):
        print(f"  {key}: {n}")


def stress(folder: Path, seed: int, n: int = 300) -> Counter:
    """The issue's stress loop: get/set/free FMU states (twice, after a free, after a
    reset), calls before initialisation, reset and terminate, in a seeded random order
    on plant instances in one child host. Returns the statuses; raises if the host dies.
    """
    rng = random.Random(seed)
    child = Child(folder)
    statuses: Counter = Counter()
    live: list[int] = []
    slot = 0
    for _ in range(n):
        if not live or rng.random() < 0.05:
            _, index, _ = child("instantiate", "plant", b"p", 1, True)
            live.append(index)
        i = rng.choice(live)
        op = rng.choice(
            ["init", "step", "get", "get", "set", "free", "free", "serialize", "reset",
             "terminate", "free_instance"]
        )  # fmt: skip
        if op == "init":
            for call in ("fmi2SetupExperiment", "fmi2EnterInitializationMode",
                         "fmi2ExitInitializationMode"):  # fmt: skip
                args = (0, 0.0, 0.0, 0, 0.0) if call == "fmi2SetupExperiment" else ()
                statuses[child("simple", i, call, *args)[0]] += 1
        elif op == "step":
            statuses[child("simple", i, "fmi2DoStep", 0.0, 1e-3, 1)[0]] += 1
        elif op == "get":
            statuses[child("get_state", i, slot)[0]] += 1
            slot += 1
        elif op in ("set", "free", "serialize") and slot:
            which = rng.randrange(slot)  # any state made so far: live, freed, foreign
            call = {"set": "set_state", "free": "free_state", "serialize": "serialize"}[op]
            extra = (0,) if op == "serialize" else ()
            statuses[child(call, i, which, *extra)[0]] += 1
        elif op in ("reset", "terminate"):
            statuses[child("simple", i, "fmi2Reset" if op == "reset" else "fmi2Terminate")[0]] += 1
        elif op == "free_instance" and len(live) > 1:
            child("free_instance", i)
            live.remove(i)
    child.close()
    return statuses


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_state_function_stress_loop_survives(fmu_dir: Path, seed: int) -> None:
    statuses = stress(fmu_dir, seed)
    assert statuses[OK] > 0 and statuses[ERROR] > 0  # both legal and refused calls ran
