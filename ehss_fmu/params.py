"""Typed parameter sets: the one source of every number in ehss-fmu.

Every field carries its SI unit, the paper's symbol, a description and the allowed
range in its ``metadata``. The FMU variable tables, the ``.ssv`` parameter sets and the
README tables are generated from (or checked against) these dataclasses.

Default plant (DESIGN.md section 3, sized so that all four reference signals are
trackable; the paper's Table 1 is lost)::

    m = 20 kg, A = 6.4e-4 m^2, B = 500 N s/m, K = 1e4 N/m, beta_e = 7e8 Pa,
    V_t = 1.7e-4 m^3, C_t = 2e-12 m^3/(s Pa), C_d = 0.62, w = 0.03 m, rho = 850 kg/m^3,
    k_v = 1.5e-4 m/V, u_max = 10 V, p_s = 21 MPa, p_r = 0 Pa
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass, field
from typing import Any, TypeVar

T = TypeVar("T")


def param(
    default: Any,
    unit: str,
    symbol: str,
    description: str,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """Declare a parameter field with unit, paper symbol, description and allowed range.

    ``lo``/``hi`` bound the value (closed unless ``lo_open``/``hi_open``); ``choices``
    restricts a string parameter.
    """
    meta = {
        "unit": unit,
        "symbol": symbol,
        "description": description,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
    }
    return field(default=default, metadata=meta)


def redefault(parent: type, name: str, default: Any) -> Any:
    """The field ``name`` of the dataclass ``parent`` (unit, symbol, range) with another
    default: a subclass's tuned value without a second copy of the metadata."""
    return field(default=default, metadata=parent.__dataclass_fields__[name].metadata)


def positive(default: float, unit: str, symbol: str, description: str) -> Any:
    """A strictly positive real parameter."""
    return param(default, unit, symbol, description, lo=0.0, lo_open=True)


def nonnegative(default: float, unit: str, symbol: str, description: str) -> Any:
    """A real parameter >= 0."""
    return param(default, unit, symbol, description, lo=0.0)


def range_text(meta: dict) -> str:
    """Human-readable allowed range of a field, e.g. ``(0, inf)`` or ``[0, 1]``."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo = meta.get("lo")
    hi = meta.get("hi")
    left = "(" if (lo is None or meta.get("lo_open")) else "["
    right = ")" if (hi is None or meta.get("hi_open")) else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    return f"{left}{lo_s}, {hi_s}{right}"


def check_field(obj: Any, f: dataclasses.Field, prefix: str = "") -> None:
    """Raise ``ValueError`` if the value of field ``f`` of ``obj`` is outside its range."""
    value = getattr(obj, f.name)
    meta = f.metadata
    name = prefix + f.name
    if meta.get("choices"):
        if value not in meta["choices"]:
            raise ValueError(f"{name} = {value!r} is not allowed; allowed: {range_text(meta)}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} = {value!r} is not a number; allowed range {range_text(meta)}")
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value!r} is not finite; allowed range {range_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    bad_hi = hi is not None and (value >= hi if meta.get("hi_open") else value > hi)
    if bad_lo or bad_hi:
        raise ValueError(
            f"{name} = {value!r} {meta.get('unit', '')} is outside the allowed range "
            f"{range_text(meta)}".replace("  ", " ")
        )


class ParamSet:
    """Mixin: range validation from field metadata, plus cross-field checks."""

    def validate(self, prefix: str = "") -> None:
        """Raise ``ValueError`` naming the field, its value and the allowed range."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            check_field(self, f, prefix)
        self._check_relations(prefix)

    def _check_relations(self, prefix: str) -> None:
        """Cross-field checks; overridden where fields depend on each other."""

    def replace(self: T, **changes: Any) -> T:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class PlantParams(ParamSet):
    """Physical parameters of the valve-controlled cylinder (the plant's truth)."""

    m: float = positive(20.0, "kg", "m", "moving mass of piston and load")
    A: float = positive(6.4e-4, "m2", "A", "effective ram area")
    B: float = nonnegative(500.0, "N.s/m", "B", "viscous damping coefficient")
    K: float = nonnegative(1.0e4, "N/m", "K", "load spring stiffness")
    beta_e: float = positive(7.0e8, "Pa", "beta_e", "effective bulk modulus")
    V_t: float = positive(1.7e-4, "m3", "V_t", "total control volume of both chambers")
    C_t: float = nonnegative(2.0e-12, "m3/(s.Pa)", "C_t", "total internal leakage coefficient")
    C_d: float = positive(0.62, "1", "C_d", "valve discharge coefficient")
    w: float = positive(0.03, "m", "w", "valve orifice area gradient")
    rho: float = positive(850.0, "kg/m3", "rho", "hydraulic fluid density")
    k_v: float = positive(1.5e-4, "m/V", "k_v", "valve spool gain (spool position per volt)")
    u_max: float = positive(10.0, "V", "u_max", "valve input saturation")
    p_s: float = positive(21.0e6, "Pa", "p_s", "supply pressure")
    p_r: float = nonnegative(0.0, "Pa", "p_r", "return pressure")

    def _check_relations(self, prefix: str) -> None:
        if self.p_s <= self.p_r:
            raise ValueError(
                f"{prefix}p_s = {self.p_s!r} Pa must exceed {prefix}p_r = {self.p_r!r} Pa "
                f"(allowed range of p_s: ({self.p_r:g}, inf))"
            )

    @property
    def hydraulic_natural_frequency(self) -> float:
        """omega_h = sqrt(4 beta_e A^2 / (V_t m)) [rad/s]."""
        return math.sqrt(4.0 * self.beta_e * self.A**2 / (self.V_t * self.m))


#: Fields of :class:`PlantParams` that the "model uncertainty" perturbs. The valve's
#: flow gain C_d w k_v / sqrt(rho) is one identifiable quantity: its uncertainty is
#: carried by k_v alone (perturbing the four factors independently would make the flow
#: gain up to 35 % uncertain, not the paper's 10 %). A is the cylinder's geometry, and
#: p_s, p_r, u_max are set by the rig.
UNCERTAIN_FIELDS = ("m", "B", "K", "beta_e", "V_t", "C_t", "k_v")


def perturb(params: PlantParams, fraction: float, seed: int) -> PlantParams:
    """Scale each uncertain plant parameter by an independent factor U(1-f, 1+f).

    Parameters
    ----------
    params : PlantParams
        Nominal parameters.
    fraction : float
        Relative uncertainty f in [0, 1) (0.1 = the paper's "at most 10 %").
    seed : int
        Seed of the random draw; the same seed gives the same plant.
    """
    if not (0.0 <= fraction < 1.0) or not math.isfinite(fraction):
        raise ValueError(f"uncertainty fraction = {fraction!r} is outside [0, 1)")
    rng = random.Random(seed)
    changes = {
        name: getattr(params, name) * (1.0 + fraction * (2.0 * rng.random() - 1.0))
        for name in UNCERTAIN_FIELDS
    }
    return params.replace(**changes)


@dataclass(frozen=True)
class DisturbanceParams(ParamSet):
    """Friction and unmodelled load/flow disturbances (all off by default but ``v_s``).

    f_d(t) = F_d0 + F_da sin(2 pi f_F t),  Q_d(t) = Q_d0 + Q_da sin(2 pi f_Q t),
    friction F_c tanh(v / v_s).
    """

    F_c: float = nonnegative(0.0, "N", "F_c", "Coulomb friction force")
    v_s: float = positive(0.01, "m/s", "v_s", "velocity scale of the tanh friction")
    F_d0: float = param(0.0, "N", "F_d0", "constant part of the load disturbance f_d")
    F_da: float = nonnegative(0.0, "N", "F_da", "amplitude of the load disturbance f_d")
    f_F: float = nonnegative(0.0, "Hz", "f_F", "frequency of the load disturbance f_d")
    Q_d0: float = param(0.0, "m3/s", "Q_d0", "constant part of the flow disturbance Q_d")
    Q_da: float = nonnegative(0.0, "m3/s", "Q_da", "amplitude of the flow disturbance Q_d")
    f_Q: float = nonnegative(0.0, "Hz", "f_Q", "frequency of the flow disturbance Q_d")


#: The disturbed scenario used for the paper's comparison (friction, load and flow
#: disturbance on). Sized against the default plant: f_d up to ~3 % of the maximum
#: piston force, Q_d about 1 % of the flow the `sine` reference needs.
PAPER_DISTURBANCE = DisturbanceParams(
    F_c=50.0, v_s=0.01, F_d0=100.0, F_da=200.0, f_F=2.0, Q_d0=5.0e-7, Q_da=1.0e-6, f_Q=3.0
)


@dataclass(frozen=True)
class InitialState(ParamSet):
    """Plant state at the start time."""

    y_0: float = param(0.0, "m", "y_0", "initial piston position")
    v_0: float = param(0.0, "m/s", "v_0", "initial piston velocity")
    p_L0: float = param(0.0, "Pa", "p_L0", "initial load pressure p_1 - p_2")


@dataclass(frozen=True)
class SolverParams(ParamSet):
    """Settings of the plant's internal fixed-step integrator."""

    h_max: float = param(
        1.0e-4, "s", "h_max", "largest RK4 substep inside one communication step", lo=1e-7, hi=1e-2
    )
    dp_reg: float = param(
        1.0e4,
        "Pa",
        "dp_reg",
        "pressure drop below which the orifice law is regularised (linear near zero)",
        lo=0.0,
        lo_open=True,
        hi=1e6,
    )


@dataclass(frozen=True)
class Bounds(ParamSet):
    """Full-state constraints |y| < c_y, |v| < c_v, |p_L| < c_p, |u| < c_u."""

    c_y: float = positive(0.1, "m", "c_1", "position bound")
    c_v: float = positive(5.0, "m/s", "c_2", "velocity bound")
    c_p: float = positive(18.0e6, "Pa", "c_3 m/A", "load pressure bound")
    c_u: float = positive(10.0, "V", "c_4", "control input bound")

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(c_y, c_v, c_p, c_u)."""
        return (self.c_y, self.c_v, self.c_p, self.c_u)


def check_initial_state(initial: InitialState, bounds: Bounds, prefix: str = "") -> None:
    """Raise ``ValueError`` if the initial state lies on or outside the state bounds."""
    for name, value, bound in (
        ("y_0", initial.y_0, bounds.c_y),
        ("v_0", initial.v_0, bounds.c_v),
        ("p_L0", initial.p_L0, bounds.c_p),
    ):
        if abs(value) >= bound:
            raise ValueError(
                f"{prefix}{name} = {value!r} lies outside the state bound; allowed range "
                f"(-{bound:g}, {bound:g})"
            )


def to_flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Field values of a parameter dataclass as ``{prefix + name: value}``."""
    return {prefix + f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def from_flat(cls: type[T], values: dict[str, Any], prefix: str = "") -> T:
    """Build ``cls`` from ``{prefix + name: value}``, ignoring other keys."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs = {k[len(prefix) :]: v for k, v in values.items() if k.startswith(prefix)}
    return cls(**{k: v for k, v in kwargs.items() if k in names})


# --------------------------------------------------------------------------- controllers
ALGORITHMS = ("ndo_anc", "anc", "bc", "smc", "pid")
REFERENCES = ("external", "arctan_sine", "sine", "multisine", "quasi_sine")


@dataclass(frozen=True)
class ControllerConfig(ParamSet):
    """Which controller runs, what it tracks, and the loop's sampling order."""

    algorithm: str = param("ndo_anc", "", "", "control algorithm", choices=ALGORITHMS)
    reference: str = param(
        "arctan_sine",
        "",
        "",
        "tracked signal: 'external' (inputs y_ref, dy_ref, ddy_ref) or a built-in signal",
        choices=REFERENCES,
    )
    sample_delay: int = param(
        1,
        "",
        "",
        "samples between computing u and its application (1 = Jacobi master, 0 = "
        "Gauss-Seidel controller-first); the observers use it to know the applied input",
        lo=0,
        hi=1,
    )


@dataclass(frozen=True)
class PIDGains(ParamSet):
    """PID on the position error e = y_d - y, filtered derivative, back-calculation."""

    k_p: float = nonnegative(125.0, "V/m", "k_p", "proportional gain")
    k_i: float = nonnegative(1375.0, "V/(m.s)", "k_i", "integral gain")
    k_d: float = nonnegative(0.2, "V.s/m", "k_d", "derivative gain")
    T_f: float = positive(2.0e-3, "s", "T_f", "time constant of the derivative filter")
    k_aw: float = nonnegative(100.0, "1/s", "k_aw", "anti-windup back-calculation gain")


@dataclass(frozen=True)
class SMCGains(ParamSet):
    """Sliding mode on S = e'' + 2 lam e' + lam^2 e, equivalent control + boundary layer."""

    lam: float = positive(320.0, "rad/s", "lambda", "bandwidth of the sliding surface")
    k_s: float = nonnegative(1320.0, "1/s", "k_s", "linear reaching gain")
    eta: float = nonnegative(350.0, "m/s3", "eta", "switching gain")
    phi: float = positive(2.56, "m/s2", "phi", "boundary layer width on S")


@dataclass(frozen=True)
class BCGains(ParamSet):
    """Backstepping with second-order integral filters (no NDO, NN or constraint map)."""

    k_1: float = positive(264.0, "1/s", "k_1", "gain of step 1 (position)")
    k_2: float = positive(750.0, "1/s", "k_2", "gain of step 2 (velocity)")
    k_3: float = positive(1126.0, "1/s", "k_3", "gain of step 3 (pressure)")
    omega: float = positive(1000.0, "rad/s", "omega", "natural frequency of the filters")
    zeta: float = positive(0.9, "1", "zeta", "damping ratio of the filters")
    coupling: float = param(
        1.0,
        "1",
        "",
        "weight of the term cancelling the coupling from the previous step "
        "(1 = the continuous-time design)",
        lo=0.0,
        hi=1.0,
    )


@dataclass(frozen=True)
class ANCGains(BCGains):
    """Backstepping + RBF NN with minimal-learning-parameter adaptive laws."""

    a_1: float = positive(0.01, "m/s", "a_1", "NN design constant of step 1")
    a_2: float = positive(0.1, "m/s2", "a_2", "NN design constant of step 2")
    a_3: float = positive(2.5, "m/s3", "a_3", "NN design constant of step 3")
    gamma_1: float = nonnegative(4096.0, "1", "gamma_1", "adaptation rate of step 1")
    gamma_2: float = nonnegative(16.0, "1", "gamma_2", "adaptation rate of step 2")
    gamma_3: float = nonnegative(16.0, "1", "gamma_3", "adaptation rate of step 3")
    sigma_1: float = nonnegative(1.0, "1/s", "sigma_1", "sigma-modification of step 1")
    sigma_2: float = nonnegative(1.0, "1/s", "sigma_2", "sigma-modification of step 2")
    sigma_3: float = nonnegative(1.0, "1/s", "sigma_3", "sigma-modification of step 3")
    rbf_centres: int = param(5, "", "", "RBF centres per input dimension", lo=1, hi=15)
    rbf_width: float = positive(0.5, "1", "b", "width of the Gaussian RBFs (normalised)")


@dataclass(frozen=True)
class NDOANCGains(ANCGains):
    """NDO-ANC: ANC + nonlinear disturbance observers + constraint mapping."""

    k_1: float = redefault(BCGains, "k_1", 264.0)
    k_2: float = redefault(BCGains, "k_2", 600.0)
    k_3: float = redefault(BCGains, "k_3", 1500.0)
    # The NN constants live in mapped (dimensionless) coordinates here: other units.
    a_1: float = positive(0.5, "1/s", "a_1", "NN design constant of step 1")
    a_2: float = positive(0.5, "1/s", "a_2", "NN design constant of step 2")
    a_3: float = positive(0.5, "1/s", "a_3", "NN design constant of step 3")
    gamma_1: float = redefault(ANCGains, "gamma_1", 1.0)
    gamma_2: float = redefault(ANCGains, "gamma_2", 1.0)
    gamma_3: float = redefault(ANCGains, "gamma_3", 1.0)
    coupling: float = redefault(BCGains, "coupling", 0.0)  # 1 is unstable when sampled
    kappa_1: float = nonnegative(100.0, "1/s", "kappa_1", "NDO gain of step 1")
    kappa_2: float = nonnegative(400.0, "1/s", "kappa_2", "NDO gain of step 2")
    kappa_3: float = nonnegative(600.0, "1/s", "kappa_3", "NDO gain of step 3")
    lam: float = param(
        0.95,
        "1",
        "lambda",
        "virtual controls saturate at lam times the next bound",
        lo=0.0,
        hi=1.0,
        lo_open=True,
        hi_open=True,
    )
    margin: float = param(
        0.02,
        "1",
        "",
        "states are mapped no closer to a bound than this fraction of it",
        lo=0.0,
        hi=0.5,
    )
    knee: float = param(
        0.7,
        "1",
        "",
        "virtual controls pass unchanged up to knee * lam * bound",
        lo=0.0,
        hi=1.0,
        hi_open=True,
    )


#: Algorithm name -> its gain dataclass; FMU parameters are ``<algorithm>.<field>``.
GAINS: dict[str, type] = {
    "ndo_anc": NDOANCGains,
    "anc": ANCGains,
    "bc": BCGains,
    "smc": SMCGains,
    "pid": PIDGains,
}
