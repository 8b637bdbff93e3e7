"""The controller FMU's variables: measurements in, command and internals out, and
every controller parameter (configuration, bounds, nominal plant, references, gains)."""

from __future__ import annotations

import functools

from ..control.backstepping import BACKSTEPPING_INTERNALS
from ..control.estimator import ESTIMATOR_INTERNALS
from ..control.excitation import Excitation
from ..control.gains import (
    GAINS,
    NDO_ANC_GROUPS,
    Bounds,
    ControllerConfig,
    EstimatorGains,
    parameter_roles,
)
from ..control.pid import PID
from ..control.smc import SlidingMode
from ..model.params import PlantParams
from ..signals import SIGNALS
from .variables import Variable, io_variable, parameters_of


def controller_groups() -> dict[str, tuple[type, str]]:
    """Parameter groups of the controller FMU: group -> (dataclass, name prefix)."""
    groups: dict[str, tuple[type, str]] = {
        "config": (ControllerConfig, ""),
        "bounds": (Bounds, ""),
        "nominal": (PlantParams, "nominal."),
        "estimator": (EstimatorGains, "estimator."),
    }
    for name, cls in SIGNALS.items():
        groups["ref:" + name] = (cls, name + ".")
    for name, cls in GAINS.items():
        groups["gains:" + name] = (cls, name + ".")
    return groups


CONTROLLER_INPUTS = [
    io_variable("y", "input", "m", "measured piston position"),
    io_variable(
        "v", "input", "m/s", "measured piston velocity (ignored if velocity_source = 'estimated')"
    ),
    io_variable("p_L", "input", "Pa", "measured load pressure"),
    io_variable("y_ref", "input", "m", "external reference position (reference = 'external')"),
    io_variable("dy_ref", "input", "m/s", "its first derivative"),
    io_variable("ddy_ref", "input", "m/s2", "its second derivative"),
]
#: Time-varying bounds: input -> (unit, the parameter it overrides while > 0).
BOUND_INPUTS: dict[str, tuple[str, str]] = {
    "c_y_t": ("m", "c_y"),
    "c_v_t": ("m/s", "c_v"),
    "c_p_t": ("Pa", "c_p"),
    "c_u_t": ("V", "c_u"),
    "c_y_lo_t": ("m", "c_y_lo"),
    "c_v_lo_t": ("m/s", "c_v_lo"),
    "c_p_lo_t": ("Pa", "c_p_lo"),
    "c_u_lo_t": ("V", "c_u_lo"),
}
CONTROLLER_INPUTS += [
    io_variable(
        name,
        "input",
        unit,
        f"time-varying {param} for a master to connect (0 = the parameter {param})",
    )
    for name, (unit, param) in BOUND_INPUTS.items()
]

_COORDINATES = "(ndo_anc: constraint-map coordinates; bc, anc: the state over its bound)"
#: Output -> (unit, description[, start]) of every controller internal, per algorithm family.
INTERNAL_DOC: dict[str, tuple[str, str] | tuple[str, str, float]] = {
    "z_1": ("1", f"backstepping error of step 1 {_COORDINATES}"),
    "z_2": ("1", f"backstepping error of step 2 {_COORDINATES}"),
    "z_3": ("1", f"backstepping error of step 3 {_COORDINATES}"),
    "alpha_1": ("m/s", "virtual control alpha_1 (a velocity)"),
    "alpha_2": ("m/s2", "virtual control alpha_2 (x_3 = A p_L / m)"),
    "alpha_3": ("V", "virtual control alpha_3 (the unsaturated command)"),
    "beta_1": ("1", f"filter input beta_1, alpha_1 in the coordinates of x_2 {_COORDINATES}"),
    "beta_2": ("1", f"filter input beta_2, alpha_2 in the coordinates of x_3 {_COORDINATES}"),
    "q1_1": ("1", "second-order filter output q1 of beta_1"),
    "q2_1": ("1/s", "second-order filter derivative estimate q2 of beta_1"),
    "q1_2": ("1", "second-order filter output q1 of the pressure demand, as beta_2: T_3^-1(q1)"),
    "q2_2": ("1/s", "the derivative of T_3^-1(q1) fed forward to step 3, mu_3(q1) q2"),
    "Dhat_1": ("m/s", "NDO estimate of the lumped disturbance D_1 in dx_1/dt"),
    "Dhat_2": ("m/s2", "NDO estimate of the lumped disturbance D_2 in dx_2/dt"),
    "Dhat_3": ("m/s3", "NDO estimate of the lumped disturbance D_3 in dx_3/dt"),
    "theta_1": ("m2/s3", "adaptive NN parameter theta_hat_1"),
    "theta_2": ("m2/s5", "adaptive NN parameter theta_hat_2"),
    "theta_3": ("m2/s7", "adaptive NN parameter theta_hat_3"),
    "r_hat": (
        "1",
        "valve-gain estimate: the plant's dx_3/du over the nominal g_3 (1 without it)",
        1.0,
    ),
    "mode": (
        "1",
        "ndo_anc's mode: 0 normal, 1 the lag mode (a valve lag the law does not model was "
        "detected: no gain correction, halved step gains; latched), 2 the lag mode with no "
        "valve declared (a bank of spool models around a generic valve compensates it, lower "
        "step gains, the reference corrected for them)",
    ),
    "smc.S": ("m/s2", "sliding variable S = e'' + 2 lam e' + lam^2 e (smc)"),
    "smc.e": ("m", "predicted error e = y - y_d one sample ahead (smc)"),
    "smc.de": ("m/s", "its derivative e' (smc)"),
    "smc.dde": ("m/s2", "its second derivative e'' from the nominal model (smc)"),
    "pid.e": ("m", "error y_d - y (pid)"),
    "pid.integral": ("V", "integral state I (pid)"),
    "pid.derivative": ("V", "filtered derivative state D (pid)"),
    "est.v_hat": ("m/s", "velocity estimate v_hat the law used (velocity_source = 'estimated')"),
    "est.d_hat": ("m/s2", "the observer's lumped acceleration disturbance d_hat (estimated)"),
    "excite.y_hold": ("m", "the point the experiment holds, y_0 +- the steps (excite)"),
    "excite.u_exc": ("V", "the multisine part of the command, 0 once cut (excite)"),
    "excite.cut": ("1", "1 once the excitation was cut: y left its band or v its limit (excite)"),
}
INTERNALS = (
    BACKSTEPPING_INTERNALS
    + SlidingMode.INTERNALS
    + PID.INTERNALS
    + ESTIMATOR_INTERNALS
    + Excitation.INTERNALS
)

CONTROLLER_OUTPUTS = [
    io_variable("u", "output", "V", "valve command"),
    io_variable("y_d", "output", "m", "reference position the controller tracks"),
    io_variable("dy_d", "output", "m/s", "its first derivative"),
    io_variable("e", "output", "m", "tracking error y - y_d at the last sample"),
    io_variable(
        "valve_model",
        "output",
        "1",
        "ndo_anc's acting servo-valve model: its omega over the declared ndo_anc.valve_omega "
        "(the valve bank's 0.125-5.7, 1 for the single compensator; 0 without a valve model or "
        "for another algorithm)",
    ),
] + [io_variable(name, "output", *INTERNAL_DOC[name]) for name in INTERNALS]


def controller_table() -> list[Variable]:
    """All variables of the controller FMU (a new list of the same frozen variables)."""
    return list(_controller_table())


@functools.cache
def _controller_table() -> tuple[Variable, ...]:
    # Built once per process: every FMU instance registers it (~1 ms to build).
    table = CONTROLLER_INPUTS + CONTROLLER_OUTPUTS
    roles = {"gains:ndo_anc": parameter_roles(NDO_ANC_GROUPS)}
    for group, (cls, prefix) in controller_groups().items():
        table += parameters_of(cls, prefix, group, roles.get(group))
    return tuple(table)
