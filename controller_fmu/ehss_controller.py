"""pythonfmu slave of the EHSS controller: registers the table, delegates to ehss_fmu."""

from __future__ import annotations

import math

from pythonfmu import Fmi2Slave

from ehss_fmu.controllers import BACKSTEPPING_INTERNALS, make_controller
from ehss_fmu.fmu_tables import build_group, controller_groups, controller_table
from ehss_fmu.references import make_reference
from ehss_fmu.slave_support import check_inputs, ehss_slave, register_table, report

MEASURED = ("y", "v", "p_L")
EXTERNAL = ("y_ref", "dy_ref", "ddy_ref")


@ehss_slave(
    "EHSS position controller: NDO-ANC with PID, SMC, BC and ANC baselines",
    state=("controller", "reference", "h", "ddy_prev", "start_time", "groups", "ready"),
)
class EhssController(Fmi2Slave):
    """NDO-ANC (or a baseline: anc, bc, smc, pid) position controller of the EHSS."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values: dict = {}
        register_table(self, controller_table(), self.values)
        self.controller = None
        self.reference = None
        self.h: float | None = None
        self.ddy_prev: float | None = None
        self.start_time = 0.0
        self.groups: dict = {}
        self.ready = False  # parameters accepted in exit_initialization_mode

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.start_time = start_time

    def exit_initialization_mode(self):
        v = self.values
        self.ready = False
        try:
            groups = {}
            for name, (cls, prefix) in controller_groups().items():
                groups[name] = build_group(cls, v, prefix)
                groups[name].validate(prefix=prefix)
            config = groups["config"]
            if config.reference != "external":
                ref_params = groups["ref:" + config.reference]
                self.reference = make_reference(config.reference, **ref_params.__dict__)
        except ValueError as exc:
            # A raised exception becomes fmi2Fatal in pythonfmu and kills the instance;
            # log the error and refuse to step instead.
            report(self, f"controller: {exc}")
            return
        self.groups = groups
        self.ready = True
        self.controller = None  # built at the first do_step, with its step size
        self.values["u"] = 0.0
        jet = self._reference_jet(self.start_time, None)
        self.values["y_d"], self.values["dy_d"] = jet[0], jet[1]

    def _build(self, h: float):
        g = self.groups
        config = g["config"]
        return make_controller(
            config.algorithm,
            g["gains:" + config.algorithm],
            g["nominal"],
            g["bounds"],
            h,
            config.sample_delay,
        )

    def _reference_jet(self, t: float, h: float | None):
        if self.reference is not None:
            return self.reference(t)
        v = self.values
        # External reference: the third derivative from successive ddy_ref samples.
        dddy = 0.0 if (self.ddy_prev is None or not h) else (v["ddy_ref"] - self.ddy_prev) / h
        return (v["y_ref"], v["dy_ref"], v["ddy_ref"], dddy)

    def do_step(self, current_time, step_size):
        v = self.values
        if not self.ready:
            report(self, "controller: do_step without accepted parameters")
            return False
        if self.controller is None:
            self.h = step_size
            self.controller = self._build(step_size)
        elif not math.isclose(step_size, self.h, rel_tol=1e-9):
            report(
                self,
                f"controller: communication step {step_size!r} s differs from the first step "
                f"{self.h!r} s; the sampled design needs a fixed step",
            )
            return False
        inputs = MEASURED + (EXTERNAL if self.reference is None else ())
        problem = check_inputs(v, inputs, current_time)
        if problem:
            report(self, f"controller: {problem}")
            return False
        jet = self._reference_jet(current_time, step_size)
        self.ddy_prev = v["ddy_ref"]
        meas = (v["y"], v["v"], v["p_L"])
        u = self.controller.step(current_time, meas, jet)
        if not math.isfinite(u):
            report(self, f"controller: command u = {u!r} at t = {current_time:g} s is not finite")
            return False
        v["u"] = u
        v["e"] = meas[0] - jet[0]
        internals = self.controller.internals()
        for name in BACKSTEPPING_INTERNALS:
            v[name] = internals.get(name, 0.0)
        nxt = self._reference_jet(current_time + step_size, step_size)
        v["y_d"], v["dy_d"] = nxt[0], nxt[1]
        return True
