"""The EHSS plant's pythonfmu slave class: registers the table, delegates to
:mod:`ehss_fmu.model`.

The FMU's slave script (``plant_fmu/ehss_plant.py``) only subclasses :class:`PlantSlave`
(pythonfmu compiles and runs that script at every fmi2Instantiate; see
:mod:`ehss_fmu.fmi.controller_slave`).
"""

from __future__ import annotations

from ..model.plant import Plant, PlantModel
from ..model.sensors import Sensors
from . import fast_step
from .plant_variables import PLANT_GROUPS, plant_table
from .slave import EhssSlave
from .variables import build_group


class PlantSlave(EhssSlave):
    """Valve-controlled hydraulic cylinder (y, v, p_L) driven by the valve command u."""

    description = "EHSS plant: valve-controlled cylinder with load, friction and disturbances"
    STATE_ATTRS = ("plant", "sensors")  # the sensors hold the noise generator's state

    def __init__(self, **kwargs):
        super().__init__(plant_table(), **kwargs)
        self.plant: Plant | None = None
        self.sensors: Sensors | None = None

    # A raised exception becomes fmi2Fatal in pythonfmu and kills the instance: every
    # failure is logged (fmi2Error through the FMI shim) and the call refused instead.
    def on_exit_initialization_mode(self):
        values = self.values
        try:
            groups = {
                g: build_group(cls, values, prefix) for g, (cls, prefix) in PLANT_GROUPS.items()
            }
            model = PlantModel(
                groups["params"], groups["disturbance"], groups["solver"], groups["valve"]
            )
            self.plant = Plant(model, groups["initial"])  # validates everything
            self.sensors = Sensors(groups["sensors"])  # the noise sequence starts here
            self._publish()
        except Exception as exc:
            self.log_error(f"plant: {exc}")
            self.plant = None

    def _publish(self) -> None:
        """The outputs at the current communication point (one noise sample each)."""
        assert self.plant is not None and self.sensors is not None
        values = self.values
        values["y"], values["v"], values["p_L"] = self.plant.state
        values["x_v"], values["Q_L"] = self.plant.flow(values["u"])
        values["y_m"], values["p_L_m"] = self.sensors.measure(values["y"], values["p_L"])

    def on_do_step(self, current_time, step_size):
        if self.plant is None:
            self.log_error("plant: do_step without accepted parameters")
            return False
        try:  # the core checks the inputs (a non-finite one is a ValueError)
            self.plant.step(current_time, step_size, self.values["u"], self.values["F_ext"])
            self._publish()
        except Exception as exc:
            self.log_error(f"plant: {exc}")
            return False
        return True

    # --------------------------------------------- compiled steps (fast_step.py)
    def compiled_step(self):
        """The shim's plant step: the compiled kernel's, without sensor noise."""
        plant, sensors, slots = self.plant, self.sensors, self._slots
        if plant is None or sensors is None or sensors.noisy or slots is None:
            return None
        raw = getattr(plant.model.advance, "raw", None)  # the compiled kernel's, if in use
        if raw is None:
            return None
        function, constants = raw
        ctx = fast_step.PlantContext()
        ctx.advance = fast_step.address(function)
        ctx.c = fast_step.address(constants)
        slot = slots.slot_by_name
        for field in ("u", "F_ext", "y", "v", "p_L", "x_v", "Q_L", "y_m", "p_L_m"):
            if field not in slot:
                return None
        ctx.slot_u, ctx.slot_F = slot["u"], slot["F_ext"]
        ctx.slot_y, ctx.slot_v, ctx.slot_p = slot["y"], slot["v"], slot["p_L"]
        ctx.slot_xv, ctx.slot_Q = slot["x_v"], slot["Q_L"]
        ctx.slot_ym, ctx.slot_pm = slot["y_m"], slot["p_L_m"]
        ctx.res_y = sensors.params.resolution_y
        ctx.res_p = sensors.params.resolution_p
        state = plant.state + plant.spool if plant.model.has_valve else plant.state
        ctx.n = len(state)
        for i, x in enumerate(state):
            ctx.state[i] = x
        return "ehss_fast_plant_step", ctx, (function, constants)

    def after_compiled_steps(self) -> None:
        """The plant's state (and spool) from the context the shim stepped (a new state
        object: ``Plant.flow`` computes at it, its cache is for the object it stepped to)."""
        assert self._armed is not None and self.plant is not None
        ctx = self._armed[0]
        self.plant.state = (ctx.state[0], ctx.state[1], ctx.state[2])
        if ctx.n == 5:
            self.plant.spool = (ctx.state[3], ctx.state[4])
