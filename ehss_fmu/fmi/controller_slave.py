"""The EHSS controller's pythonfmu slave class: registers the table, delegates to
:mod:`ehss_fmu.control`.

The FMU's slave script (``controller_fmu/ehss_controller.py``) only subclasses
:class:`ControllerSlave`: pythonfmu compiles and runs that script at every
fmi2Instantiate (to find the slave class), which took 3.5 ms per instance while the class
body lived there.
"""

from __future__ import annotations

import ctypes
import math
from operator import itemgetter

import numpy as np

from ..control import kernel as control_kernel
from ..control import make_controller
from ..control.backstepping import LAG_BANK_HZ, Backstepping
from ..control.excitation import Excitation
from ..control.gains import BOUND_NAMES, GAINS
from ..control.step_range import check_step
from ..signals import make_reference
from . import fast_step
from .controller_variables import BOUND_INPUTS, controller_groups, controller_table
from .slave import EhssSlave, dict_assigner, first_non_finite
from .variables import build_group

MEASURED = ("y", "v", "p_L")
EXTERNAL = ("y_ref", "dy_ref", "ddy_ref")
#: The bound inputs' values as one tuple (a C-level lookup per step).
_bound_key = itemgetter(*BOUND_INPUTS)
#: Samples of a built-in reference evaluated at once (its numpy jets) when a step needs one.
JET_BLOCK = 256
#: A host's time within this fraction of the step of the grid t_start + k h is sample k.
GRID_TOLERANCE = 1e-3


class ControllerSlave(EhssSlave):
    """NDO-ANC (or a baseline: anc, bc, smc, pid) position controller of the EHSS."""

    description = "EHSS position controller: NDO-ANC with PID, SMC, BC and ANC baselines"
    STATE_ATTRS = (
        "controller",
        "reference",
        "h",
        "ddy_prev",
        "start_time",
        "groups",
        "ready",
        "bounds",
        "bound_inputs",
        "warned",
        "lag_warned",
        "lag_bank_warned",
        "valve_warned",
        "cut_warned",
        "uses_v",
    )

    def __init__(self, **kwargs):
        super().__init__(controller_table(), **kwargs)
        self.controller = None
        self.reference = None
        self.h: float | None = None
        self.ddy_prev: float | None = None
        self.start_time = 0.0
        self.groups: dict = {}
        self.ready = False  # parameters accepted in exit_initialization_mode
        # (reference, h, k_b, jets at t_start + (k_b + j) h as tuples, as an array, its
        # address): a block of the built-in reference's samples, evaluated at once
        # (derived data: not in the FMU state).
        self.jet_block: tuple | None = None
        self.bounds = None  # the bounds in force (parameters, overridden by bound inputs)
        self.bound_inputs: tuple | None = None  # the bound inputs self.bounds was made from
        self.warned: set[str] = set()  # bounds already reported as shaping the command
        self.lag_warned = False  # the law's lag mode reported
        self.lag_bank_warned = False  # the law's lag bank commanding reported
        self.valve_warned = False  # the valve bank's misfit reported
        self.cut_warned = False  # the experiment's cut excitation reported
        self.uses_v = True  # False with velocity_source = 'estimated': v is not read
        # (names, store): values[name] = ... for the controller's internals, made for the
        # names of the controller in use (a restored FMU state may bring another one).
        self.store_internals: tuple | None = None
        # (kernel parts, context, what it points into): the compiled step's context for the
        # controller whose kernel parts these are (fast_step.py; derived, not in the state).
        self.step_context: tuple | None = None

    def setup_experiment(self, start_time, stop_time, tolerance):
        self.start_time = start_time

    def on_exit_initialization_mode(self):
        values = self.values
        self.ready = False
        try:
            groups = {}
            for name, (cls, prefix) in controller_groups().items():
                groups[name] = build_group(cls, values, prefix)
                groups[name].validate(prefix=prefix)
            config = groups["config"]
            if config.reference != "external":
                ref_params = groups["ref:" + config.reference]
                self.reference = make_reference(config.reference, **ref_params.__dict__)
            self.groups = groups
            self.uses_v = config.velocity_source == "measured"
            self.bounds = groups["bounds"]
            self.bound_inputs = None
            self.warned = set()
            self.lag_warned = False
            self.lag_bank_warned = False
            self.valve_warned = False
            self.cut_warned = False
            self.controller = None  # built at the first do_step, with its step size
            self.jet_block = None
            self.values["u"] = self.values["valve_model"] = 0.0
            ref = self.reference
            jet = ref(self.start_time) if ref is not None else self._external_jet(None)
            self.values["y_d"], self.values["dy_d"] = jet[0], jet[1]
        except Exception as exc:
            # A raised exception becomes fmi2Fatal in pythonfmu and kills the instance;
            # log the error and refuse to step instead.
            self.log_error(f"controller: {exc}")
            return
        self.ready = True

    def _bounds_now(self, t: float):
        """The bounds in force at ``t``: parameters, overridden by bound inputs > 0.

        Returns (bounds, None) or (None, message) for a bad input value.
        """
        values = self.values
        changes = {}
        for name, (unit, param) in BOUND_INPUTS.items():
            value = values[name]
            if not (math.isfinite(value) and value >= 0.0):
                return None, (
                    f"input {name} = {value!r} {unit} at t = {t:g} s is not allowed; allowed "
                    f"range [0, inf) (0 = the parameter {param})"
                )
            if value > 0.0:
                changes[param] = float(value)
        base = self.groups["bounds"]
        return (base.replace(**changes) if changes else base), None

    def _check_inside(self, meas, t: float) -> str | None:
        """Message if a measured state lies on or outside its bounds (the initial state)."""
        for name, unit, value, (lo, hi), params in zip(
            MEASURED,
            ("m", "m/s", "Pa"),
            meas,
            self.bounds.intervals()[:3],
            (("y_0", "c_y"), ("v_0", "c_v"), ("p_L0", "c_p")),
            strict=True,
        ):
            if (self.uses_v or name != "v") and not lo < value < hi:
                return (
                    f"measured {name} = {value!r} {unit} at t = {t:g} s (the plant's initial state "
                    f"{params[0]}) lies outside its bounds; allowed range ({lo:g}, {hi:g}) "
                    f"(parameters {params[1]}, {params[1]}_lo)"
                )
        return None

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
            config.velocity_source,
            g["estimator"],
        )

    def _external_jet(self, h: float | None):
        """The external reference's jet from its inputs; the third derivative from
        successive ddy_ref samples (0 at the start, ``h`` None)."""
        values = self.values
        dddy = 0.0 if (self.ddy_prev is None or not h) else (values["ddy_ref"] - self.ddy_prev) / h
        return (values["y_ref"], values["dy_ref"], values["ddy_ref"], dddy)

    def _block_jets(self, t: float, h: float) -> tuple:
        """The built-in reference's jets at the sample t_k = t_start + k h [s] and at the
        next one, from a block of JET_BLOCK + 1 samples t_start + j h evaluated at once
        (numpy). A sample's time does not depend on the block it falls in, so a replay from
        a saved FMU state is bit for bit the same. A host's t may lie off the grid by its
        own rounding (a host that adds h at every step: 1.1e-7 h after 1e5 steps, 1.7e-5 h
        after 1e6); within ``GRID_TOLERANCE`` h it is the sample k, farther off it gets the
        jets at t and t + h."""
        t_start = self.start_time
        k = round((t - t_start) / h)
        if abs(t_start + k * h - t) > GRID_TOLERANCE * h:
            return self.reference(t), self.reference(t + h)
        block = self.jet_block
        if not (
            block is not None
            and block[0] is self.reference
            and block[1] == h
            and block[2] <= k < block[2] + JET_BLOCK
        ):
            rows = self.reference.jet_rows(t_start + (k + np.arange(JET_BLOCK + 1)) * h)
            # The same floats as one array too, and its address: the compiled step's.
            array = np.array(rows, dtype=float)
            block = (self.reference, h, k, rows, array, array.ctypes.data)
            self.jet_block = block
        i = k - block[2]
        rows = block[3]
        return rows[i], rows[i + 1]

    def _first_step(self, step_size: float) -> bool:
        """Check the step against the measured stable range; build the controller."""
        algorithm = self.groups["config"].algorithm
        default = self.groups["gains:" + algorithm] == GAINS[algorithm]()
        verdict = check_step(algorithm, step_size, default)
        if verdict is not None:
            kind, message = verdict
            if kind == "error":
                self.log_error(f"controller: {message}")
                return False
            self.log_warning(f"controller: {message}")
        self.h = step_size
        self.controller = self._build(step_size)
        return True

    def on_do_step(self, current_time, step_size):
        if not self.ready:
            self.log_error("controller: do_step without accepted parameters")
            return False
        try:
            return self._do_step(current_time, step_size)
        except Exception as exc:
            self.log_error(f"controller: {exc} (at t = {current_time:g} s)")
            return False

    def _do_step(self, current_time: float, step_size: float) -> bool:
        values = self.values
        controller = self.controller
        if controller is None:
            if not self._first_step(step_size):
                return False
            controller = self.controller
        elif step_size != self.h and not math.isclose(step_size, self.h, rel_tol=1e-9):
            self.log_error(
                f"controller: communication step {step_size!r} s differs from the first step "
                f"{self.h!r} s; the sampled design needs a fixed step",
            )
            return False
        meas = y, v, p_L = values["y"], values["v"], values["p_L"]
        isfinite = math.isfinite
        reference = self.reference
        # With an estimated velocity the input v is not read, hence not checked.
        finite = isfinite(y) and isfinite(p_L) and (isfinite(v) or not self.uses_v)
        if not finite or reference is None:  # the slow path names the first bad input
            inputs = (MEASURED if self.uses_v else ("y", "p_L")) + (
                EXTERNAL if reference is None else ()
            )
            problem = first_non_finite(values, inputs, current_time)
            if problem:
                self.log_error(f"controller: {problem}")
                return False
        key = _bound_key(values)
        if key != self.bound_inputs:  # the bounds change only when a bound input does
            bounds, problem = self._bounds_now(current_time)
            if problem:
                self.log_error(f"controller: {problem}")
                return False
            if bounds != self.bounds:
                try:
                    bounds.validate()
                except ValueError as exc:
                    self.log_error(f"controller: at t = {current_time:g} s: {exc}")
                    return False
                self.bounds = bounds
                controller.set_bounds(bounds)
            self.bound_inputs = key
        if current_time <= self.start_time + 0.5 * step_size:
            problem = self._check_inside(meas, current_time)
            if problem:
                self.log_error(f"controller: {problem}")
                return False
        # The controller's fixed step (a master's step sizes may differ in the last bit).
        if reference is not None:
            jet, nxt = self._block_jets(current_time, self.h)
        else:  # y_d, dy_d of the next sample: the external reference's, as now
            nxt = jet = self._external_jet(self.h)
            self.ddy_prev = values["ddy_ref"]
        u = controller.step(current_time, meas, jet)
        shaped = controller.shaped()
        if shaped:
            self._warn_shaped(shaped, current_time)
        law = getattr(controller, "law", controller)  # under a velocity estimate
        if isinstance(law, Backstepping):
            # With a valve declared its lag is expected: only a misfit is reported.
            if not self.lag_warned and law.lag_mode():
                self.lag_warned = True
                if law.declared_hz <= 0.0:
                    self._warn_lag(current_time, law)
            if self.lag_warned and not self.lag_bank_warned and law.declared_hz <= 0.0:
                f_hz = law.lag_bank_model()
                if f_hz:
                    self.lag_bank_warned = True
                    self._warn_lag_bank(current_time, law, f_hz)
            values["valve_model"] = law.valve_model()
            if not self.valve_warned:
                factor = law.valve_misfit()
                if factor:
                    self.valve_warned = True
                    self._warn_valve(current_time, law, factor)
                elif law.declared_unseen(current_time - self.start_time):
                    self.valve_warned = True
                    self._warn_unseen(current_time, law)
        if not isfinite(u):
            self.log_error(f"controller: command u = {u!r} at t = {current_time:g} s is not finite")
            return False
        if isinstance(law, Excitation):  # y_d, e: of the held point
            jet = nxt = (law.internals()["excite.y_hold"], 0.0, 0.0, 0.0)
            if law.cut and not self.cut_warned:
                self.cut_warned = True
                p = law.params
                self.log_warning(
                    f"controller: at t = {current_time:g} s y = {y:g} m left the experiment's "
                    f"band y_0 +- excite.y_band = {p.y_0:g} +- {p.y_band:g} m or |v| exceeded "
                    f"excite.v_limit = {p.v_limit:g} m/s: the excitation is cut for the rest "
                    "of the run (output excite.cut = 1), the holding loop stays; lower "
                    "excite.u_amplitude or raise excite.k_p"
                )
        values["u"] = u
        values["e"] = y - jet[0]
        names = controller.INTERNALS
        cached = self.store_internals
        if cached is None or cached[0] is not names:  # a new or restored controller
            cached = self.store_internals = (names, dict_assigner(names))
        cached[1](values, controller.internal_values())
        values["y_d"], values["dy_d"] = nxt[0], nxt[1]
        return True

    def _warn_shaped(self, shaped: tuple[str, ...], t: float) -> None:
        """Once per bound: the demand is infeasible, the feasible part is tracked."""
        for name in shaped:
            if name not in self.warned:
                self.warned.add(name)
                self.log_warning(
                    f"controller: at t = {t:g} s the reference needs more than the "
                    f"bound {name} allows ({_describe(self.bounds, name)}); "
                    f"{self.controller.name} tracks the feasible part (docs/constraints.md)"
                )

    def _warn_lag(self, t: float, c: Backstepping) -> None:
        """Once, with no valve declared: the law found a valve lag and took its lag mode."""
        g = c.gains
        then = (
            "output mode = 2: a bank of spool models compensates the valve, the step gains "
            "lowered and the reference corrected for them"
            if c.lag_bank
            else "output mode = 1: no gain correction, step gains halved"
        )
        self.log_warning(
            f"controller: at t = {t:g} s the plant answered the command later than within "
            f"a sample, as a servo valve would (valve-gain estimate r_hat = "
            f"{c.internals()['r_hat']:.3g} < ndo_anc.lag_detect = {g.lag_detect:g}; no valve "
            f"declared). {c.name} switched to its lag mode for the rest of the run ({then}). "
            f"If the real valve is known, declare it (ndo_anc.valve_omega, "
            f"ndo_anc.valve_zeta; docs/actuator.md)"
        )

    def _warn_lag_bank(self, t: float, c: Backstepping, f_hz: float) -> None:
        """Once: with no valve declared, the law's lag bank names the valve it sees."""
        self.log_warning(
            f"controller: at t = {t:g} s the plant's pressure answers the command as a servo "
            f"valve of about {f_hz:.3g} Hz would: {c.name}'s bank of spool models acts with "
            f"that model and compensates it, with lower step gains (output mode = 2). If "
            f"the real valve is known, declare it (ndo_anc.valve_omega, ndo_anc.valve_zeta): "
            f"the bank is then checked against it (docs/actuator.md)"
        )

    def _warn_unseen(self, t: float, law: Backstepping) -> None:
        """Once: a declared valve the plant's answers do not show (much faster, or none)."""
        self.log_warning(
            f"controller: at t = {t:g} s the plant has answered every command within the "
            f"sample (valve-gain estimate r_hat >= ndo_anc.lag_detect = "
            f"{law.gains.lag_detect:g}), faster than the declared "
            f"{law.declared_hz:.4g} Hz valve would: the real valve is much faster than "
            f"declared, or the plant has none. {law.name} keeps its design for a valve that "
            f"settles within the sample (output mode = 0) and starts its bank of spool "
            f"models if a lag shows. Check ndo_anc.valve_omega against the real valve's "
            f"datasheet (docs/actuator.md)"
        )

    def _warn_valve(self, t: float, law: Backstepping, factor: float) -> None:
        """Once: the valve bank acts with a model 2x or further off the declared valve."""
        side = "faster" if factor > 1.0 else "slower"
        if law.lag_bank:
            acting = (
                f"the bank of spool models ({LAG_BANK_HZ * min(law.valve.factors):.3g}-"
                f"{LAG_BANK_HZ * max(law.valve.factors):.3g} Hz) acts with its "
                f"{factor * law.declared_hz:.3g} Hz model"
            )
        else:
            low, high = min(law.valve.factors), max(law.valve.factors)
            acting = (
                f"the bank of spool models ({low:.2g}-{high:.2g}x) acts with its "
                f"{factor:.3g}x model"
            )
        self.log_warning(
            f"controller: at t = {t:g} s the plant's pressure answers the command as a servo "
            f"valve {side} than the declared one ({law.declared_hz:.4g} Hz) would: {acting}, "
            f"and the real valve may be about {factor:.3g}x the declared one or further off. "
            f"Check ndo_anc.valve_omega and ndo_anc.valve_zeta against the real valve's "
            f"datasheet (docs/actuator.md)"
        )

    # --------------------------------------------- compiled steps (fast_step.py)
    def compiled_step(self):
        """The shim's controller step: a compiled backstepping law without the valve model
        on a built-in reference, from the second step on, inside the current block."""
        c, slots, block = self.controller, self._slots, self.jet_block
        if not (self.ready and isinstance(c, Backstepping) and self.reference is not None):
            return None
        if slots is None or block is None or block[0] is not self.reference or block[1] != self.h:
            return None
        if self.bound_inputs is None:  # no step taken yet
            return None
        parts = c.kernel_parts()
        if parts is None:
            return None
        cached = self.step_context
        if cached is None or cached[0] is not parts:  # a new controller, or new constants
            cached = self.step_context = (parts, *self._context(c, parts, slots.slot_by_name))
        _, ctx, keep = cached
        if ctx is None:
            return None
        # What changes from one arming to the next: the block, the warned bounds, the key.
        ctx.rows, ctx.block_k = block[5], block[2]
        ctx.warned = sum(1 << i for i, n in enumerate(BOUND_NAMES) if n in self.warned)
        ctx.bound_key[: len(self.bound_inputs)] = self.bound_inputs
        return "ehss_fast_controller_step", ctx, (keep, block[4])

    def _context(self, c: Backstepping, parts: tuple, slot: dict[str, int]) -> tuple:
        """(the context's fixed fields for this controller, what they point into), or
        (None, None) where a name has no slot or a table is longer than the context's."""
        law, constants, state = parts
        names = ("y", "v", "p_L", "u", "e", "y_d", "dy_d", *BOUND_INPUTS, *c.INTERNALS)
        if (
            any(name not in slot for name in names)
            or len(BOUND_INPUTS) > fast_step.MAX_BOUND_INPUTS
            or len(c.INTERNALS) > fast_step.MAX_INTERNALS
        ):
            return None, None
        layout = control_kernel.KERNEL_STATE
        ctx = fast_step.ControllerContext()
        saved = (ctypes.c_double * len(state))()
        ctx.law, ctx.c = fast_step.address(law), fast_step.address(constants)
        ctx.s = fast_step.address(state)
        ctx.saved, ctx.n_state = fast_step.address(saved), len(state)
        ctx.in_y, ctx.in_r0 = control_kernel.IN_Y, layout.index("in_r0")
        ctx.out0 = control_kernel.OUT_U + 1
        ctx.flags = layout.index("act1") if c.constrained else -1
        ctx.needs_u = layout.index("needs_u")
        ctx.uses_v = int(self.uses_v)
        ctx.block_n = JET_BLOCK
        ctx.h, ctx.t_start, ctx.tolerance = self.h, self.start_time, GRID_TOLERANCE
        ctx.slot_y, ctx.slot_v, ctx.slot_p = slot["y"], slot["v"], slot["p_L"]
        ctx.slot_u, ctx.slot_e = slot["u"], slot["e"]
        ctx.slot_yd, ctx.slot_dyd = slot["y_d"], slot["dy_d"]
        ctx.n_bounds = len(BOUND_INPUTS)
        for i, name in enumerate(BOUND_INPUTS):
            ctx.slot_bound[i] = slot[name]
        ctx.n_internals = len(c.INTERNALS)
        for i, name in enumerate(c.INTERNALS):
            ctx.slot_internal[i] = slot[name]
        ctx.mode = layout.index("mode")
        return ctx, (c, law, constants, state, saved)


def _describe(bounds, name: str) -> str:
    """'lower < x < upper' of the bound ``name`` (c_y, c_v, c_p or c_u)."""
    index = BOUND_NAMES.index(name)
    lo, hi = bounds.intervals()[index]
    x = ("y [m]", "v [m/s]", "p_L [Pa]", "u [V]")[index]
    return f"{lo:g} < {x} < {hi:g}"
