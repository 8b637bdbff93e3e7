"""pythonfmu slave of the EHSS plant: registers the table, delegates to ehss_fmu.plant."""

from __future__ import annotations

from pythonfmu import DefaultExperiment, Fmi2Slave

from ehss_fmu import slave_support
from ehss_fmu.fmu_tables import PLANT_GROUPS, build_group, plant_table
from ehss_fmu.params import Bounds
from ehss_fmu.plant import Plant, PlantModel
from ehss_fmu.slave_support import AUTHOR, LICENSE, VERSION, check_inputs, register_table, report


class EhssPlant(Fmi2Slave):
    """Valve-controlled hydraulic cylinder (y, v, p_L) driven by the valve command u."""

    author = AUTHOR
    license = LICENSE
    version = VERSION
    description = "EHSS plant: valve-controlled cylinder with load, friction and disturbances"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)

    # Complete FMU state: variables plus core objects (see slave_support).
    STATE_ATTRS = ("plant",)
    _get_fmu_state = slave_support.get_state
    _set_fmu_state = slave_support.set_state
    _fmu_state_to_bytes = staticmethod(slave_support.state_to_bytes)
    _fmu_state_from_bytes = staticmethod(slave_support.state_from_bytes)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.values: dict = {}
        register_table(self, plant_table(), self.values)
        self.plant: Plant | None = None

    def exit_initialization_mode(self):
        v = self.values
        try:
            groups = {g: build_group(cls, v, prefix) for g, (cls, prefix) in PLANT_GROUPS.items()}
            model = PlantModel(groups["params"], groups["disturbance"], groups["solver"])
            model.validate()
            groups["initial"].validate()
            # Physically possible initial state: |p_L0| below supply minus return.
            span = model.params.p_s - model.params.p_r
            Bounds(c_p=span).validate()
            if abs(groups["initial"].p_L0) >= 2.0 * span:
                raise ValueError(
                    f"p_L0 = {groups['initial'].p_L0!r} Pa is outside the allowed range "
                    f"(-{2 * span:g}, {2 * span:g})"
                )
            self.plant = Plant(model, groups["initial"])
        except ValueError as exc:
            # A raised exception becomes fmi2Fatal in pythonfmu and kills the instance;
            # log the error and refuse to step instead.
            report(self, f"plant: {exc}")
            self.plant = None
            return
        self._publish()

    def _publish(self) -> None:
        assert self.plant is not None
        y, vel, p_L = self.plant.state
        x_v, Q_L = self.plant.flow(self.values["u"])
        self.values.update(y=y, v=vel, p_L=p_L, x_v=x_v, Q_L=Q_L)

    def do_step(self, current_time, step_size):
        if self.plant is None:
            report(self, "plant: do_step called before initialization")
            return False
        problem = check_inputs(self.values, ("u", "F_ext"), current_time)
        if problem:
            report(self, f"plant: {problem}")
            return False
        try:
            self.plant.step(current_time, step_size, self.values["u"], self.values["F_ext"])
        except (ValueError, FloatingPointError, OverflowError) as exc:
            report(self, f"plant: {exc}")
            return False
        self._publish()
        return True
