"""Parameters of the controllers: bounds, configuration and each algorithm's gains."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..model.params import RIG_VALVE, InitialState, ValveParams
from ..parameters import ParamSet, nonnegative, param, positive, redefault

_LOWER = "magnitude of the lower {what} bound, {x} > -{name}_lo (0 = -{name}, symmetric)"


@dataclass(frozen=True)
class Bounds(ParamSet):
    """Full-state constraints -c_y_lo < y < c_y, -c_v_lo < v < c_v, -c_p_lo < p_L < c_p,
    -c_u_lo < u < c_u; a lower magnitude of 0 means the symmetric bound (|y| < c_y ...).
    """

    c_y: float = positive(0.1, "m", "c_1", "position bound (upper; both sides if c_y_lo = 0)")
    c_v: float = positive(5.0, "m/s", "c_2", "velocity bound (upper; both sides if c_v_lo = 0)")
    c_p: float = positive(
        18.0e6, "Pa", "c_3 m/A", "load pressure bound (upper; both sides if c_p_lo = 0)"
    )
    c_u: float = positive(10.0, "V", "c_4", "control input bound (upper; both sides if c_u_lo = 0)")
    c_y_lo: float = nonnegative(0.0, "m", "", _LOWER.format(what="position", x="y", name="c_y"))
    c_v_lo: float = nonnegative(0.0, "m/s", "", _LOWER.format(what="velocity", x="v", name="c_v"))
    c_p_lo: float = nonnegative(
        0.0, "Pa", "", _LOWER.format(what="load pressure", x="p_L", name="c_p")
    )
    c_u_lo: float = nonnegative(0.0, "V", "", _LOWER.format(what="input", x="u", name="c_u"))

    def as_tuple(self) -> tuple[float, float, float, float]:
        """The upper bounds (c_y, c_v, c_p, c_u)."""
        return (self.c_y, self.c_v, self.c_p, self.c_u)

    def lower(self) -> tuple[float, float, float, float]:
        """Magnitudes of the lower bounds (c_y_lo or c_y, ...)."""
        return tuple(  # type: ignore[return-value]
            lo if lo > 0.0 else hi
            for lo, hi in zip(
                (self.c_y_lo, self.c_v_lo, self.c_p_lo, self.c_u_lo), self.as_tuple(), strict=True
            )
        )

    def intervals(self) -> tuple[tuple[float, float], ...]:
        """((lower, upper) of y [m], v [m/s], p_L [Pa], u [V]), lower < 0 < upper."""
        return tuple((-lo, hi) for lo, hi in zip(self.lower(), self.as_tuple(), strict=True))

    @property
    def symmetric(self) -> bool:
        """True if every lower bound mirrors its upper bound."""
        return self.lower() == self.as_tuple()


#: The bounds' names, in the order of :meth:`Bounds.as_tuple` and :meth:`Bounds.intervals`.
BOUND_NAMES = ("c_y", "c_v", "c_p", "c_u")


def check_initial_state(initial: InitialState, bounds: Bounds, prefix: str = "") -> None:
    """Raise ``ValueError`` if the initial state lies on or outside the state bounds."""
    for name, value, (lo, hi) in zip(
        ("y_0", "v_0", "p_L0"),
        (initial.y_0, initial.v_0, initial.p_L0),
        bounds.intervals()[:3],
        strict=True,
    ):
        if not lo < value < hi:
            raise ValueError(
                f"{prefix}{name} = {value!r} lies outside the state bound; allowed range "
                f"({lo:g}, {hi:g})"
            )


def bound_margins(y, v, p_L, u, bounds: Bounds) -> dict[str, float]:
    """Largest x / x_max or x / x_min over a run for y, v, p_L, u (< 1 means inside).

    ``y, v, p_L, u`` are arrays [m, m/s, Pa, V]; asymmetric bounds count each side.
    """
    out = {}
    for name, x, (lo, hi) in zip(
        ("y", "v", "p_L", "u"), (y, v, p_L, u), bounds.intervals(), strict=True
    ):
        x = np.asarray(x, dtype=float)
        out[name] = float(max(np.max(x) / hi, np.min(x) / lo))
    return out


# --------------------------------------------------------------------------- controllers
ALGORITHMS = ("ndo_anc", "anc", "bc", "smc", "pid")
#: The controller FMU's other mode: the identification experiment (``ehss excite``).
EXCITE = "excite"
REFERENCES = ("external", "arctan_sine", "sine", "multisine", "quasi_sine")
VELOCITY_SOURCES = ("measured", "estimated")


@dataclass(frozen=True)
class ControllerConfig(ParamSet):
    """Which controller runs, what it tracks, and the loop's sampling order."""

    algorithm: str = param(
        "ndo_anc",
        "",
        "",
        "control algorithm ('excite': the identification experiment of ehss excite, "
        "docs/own-actuator.md)",
        choices=(*ALGORITHMS, EXCITE),
    )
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
    velocity_source: str = param(
        "measured",
        "",
        "",
        "velocity the control law uses: 'measured' (the input v) or 'estimated' (the "
        "observer on y and p_L; the input v is ignored)",
        choices=VELOCITY_SOURCES,
    )


@dataclass(frozen=True)
class EstimatorGains(ParamSet):
    """Velocity observer (``velocity_source = 'estimated'``): extended-state observer on
    the nominal mechanics with the measured p_L as input (:mod:`.estimator`)."""

    omega_o: float = positive(
        400.0,
        "rad/s",
        "omega_o",
        "observer bandwidth: the three eigenvalues of the sampled error at exp(-omega_o h)",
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
    gamma_1: float = nonnegative(
        0.0,
        "1",
        "gamma_1",
        "adaptation rate of step 1 (0: no NN in step 1, whose y' = v is exact; there the NN "
        "only added a gain growing as mu_1^2 near c_y)",
    )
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
        "alpha_2 (the pressure demand) saturates at lam times c_p",
        lo=0.0,
        hi=1.0,
        lo_open=True,
        hi_open=True,
    )
    lam_v: float = param(
        0.99,
        "1",
        "lambda_v",
        "alpha_1 (the velocity demand) saturates at lam_v times c_v",
        lo=0.0,
        hi=1.0,
        lo_open=True,
        hi_open=True,
    )
    lam_u: float = param(
        0.99,
        "1",
        "lambda_u",
        "the command u saturates at lam_u times c_u",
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
    nn_cap: float = param(
        0.05,
        "1",
        "",
        "the NN term's gain in the map's coordinates is capped at nn_cap / h (sampled-loop "
        "stability near a bound)",
        lo=0.0,
        lo_open=True,
    )
    omega_g: float = nonnegative(
        150.0,
        "rad/s",
        "omega_g",
        "reference governor bandwidth: loop gains omega_g, 3 omega_g, 6 omega_g (0 = no governor)",
    )
    gov: float = param(
        0.97,
        "1",
        "",
        "the governed reference keeps v and p_L inside gov times their bounds",
        lo=0.0,
        hi=1.0,
        lo_open=True,
    )
    clip_zone: float = param(
        0.025,
        "1",
        "",
        "the governor clips the position reference smoothly: inside this share of each edge "
        "of the position band it is compressed (tanh) towards the edge, so that leaving and "
        "re-entering the band keeps the feed-forward continuous (0 = a hard clip)",
        lo=0.0,
        hi=0.5,
    )
    rho_1: float = param(
        0.5,
        "1",
        "rho_1",
        "one-sample barrier on y: alpha_1 keeps c_y - y shrinking by at most this fraction "
        "per sample (0 = off)",
        lo=0.0,
        hi=1.0,
    )
    rho_2: float = param(
        0.5,
        "1",
        "rho_2",
        "one-sample barrier on v: alpha_2 keeps c_v - v shrinking by at most this fraction "
        "per sample (0 = off)",
        lo=0.0,
        hi=1.0,
    )
    rho_3: float = param(
        0.8,
        "1",
        "rho_3",
        "one-sample barrier on p_L: u keeps c_p - p_L shrinking by at most this fraction "
        "per sample (0 = off)",
        lo=0.0,
        hi=1.0,
    )
    curvature: float = param(
        1.0,
        "1",
        "",
        "the pressure barrier's prediction adds curvature * (1 + sample_delay) * h^2/2 * "
        "(-th1 dv/dt), the velocity's change over the sample and, under a delay, the NDO's "
        "estimate one sample older, on the side it tightens (its one-sample share also on the "
        "other, see lead_trust; 0 = Euler prediction)",
        lo=0.0,
        hi=10.0,
    )
    lead_trust: float = param(
        0.7,
        "1/V",
        "",
        "the lead's one-sample share, curvature * h^2/2 * (-th1 dv/dt) per sample, also counts "
        "on the side it loosens, weighted 1 / (1 + (G / lead_trust)^2) with G [1/V] the share "
        "of the pressure band one volt moves x3 in a sample (0 = one-sided only)",
        lo=0.0,
    )
    lead_move: float = param(
        0.1,
        "1",
        "",
        "under a delay the lead's delay share counts in full once x3 (the barrier's, predicted) "
        "moved by lead_move x half the pressure band over the last sample, in proportion below "
        "(a hold keeps its band; 0 = always in full)",
        lo=0.0,
    )
    valve_gain_prior: float = param(
        0.001,
        "1",
        "",
        "weight of r_hat = 1 in the valve-gain estimate r_hat (the plant's input gain over "
        "the nominal model's, by least squares on the sample-rate part of x_3's increments), "
        "in samples of a 1 V third difference of the applied command (0 = no estimate; it "
        "assumes the command reaches the flow within a sample)",
        lo=0.0,
        hi=1.0e6,
    )
    r_lo: float = param(
        0.9,
        "1",
        "",
        "lower edge of the valve-gain band: below it the law divides by r_hat / r_lo times "
        "the nominal g_3, so that the loop sees about r_lo (0.5 = no correction, 1 = the "
        "full correction below 1)",
        lo=0.5,
        hi=1.0,
    )
    r_hi: float = param(
        1.15,
        "1",
        "",
        "upper edge of the valve-gain band: above it the law divides by r_hat / r_hi times "
        "the nominal g_3, so that the loop sees about r_hi (2 = no correction, 1 = the "
        "full correction above 1)",
        lo=1.0,
        hi=2.0,
    )
    predict_change: int = param(
        1,
        "",
        "",
        "1: where r_hat lies below the valve-gain band (r_hat < r_lo), the delay predictor "
        "applies the command's change since the NDO's last sample with r_hat g_3, not the "
        "r g_3 the law divides by (Dhat_3 holds the gain's error at the old command); 0: "
        "r g_3 throughout",
        lo=0,
        hi=1,
    )
    ff_reference: int = param(
        1,
        "",
        "",
        "1: step 1 feeds forward the governed reference's velocity r', so that the position "
        "error decays at k_1 in y itself; 0: the continuous design's ds_d/dt / mu(y), whose "
        "ratio of the map's slopes mu(r) / mu(y) adds the position gain (mu'/mu) r' near c_y "
        "(raised where r moves towards the bound, lowered where it moves away)",
        lo=0,
        hi=1,
    )
    valve_gain_spread: float = param(
        0.3,
        "1",
        "",
        "relative spread of the plant's input gain about the one the pressure barrier uses "
        "(r g_3) that a second pressure clamp covers on the command's change since the NDO's "
        "last sample, shrunk by the valve-gain estimate's information S to spread "
        "sqrt(W / (W + S)), W = valve_gain_spread_weight (0 = none; only with the estimate; "
        "the +-10 % family's gain ratio lies within 0.78-1.30 on 98 % of its plants)",
        lo=0.0,
        hi=0.9,
    )
    valve_gain_spread_weight: float = param(
        0.01,
        "1",
        "",
        "information at which the input gain's spread has shrunk to 1/sqrt(2) of "
        "valve_gain_spread, in samples of a 1 V third difference of the applied command "
        "(valve_gain_prior's units): e = valve_gain_spread sqrt(W / (W + S)) (0 = no spread); "
        "kept apart from the estimate's prior, which only regularises r_hat",
        lo=0.0,
        hi=1.0e6,
    )
    miss_margin: float = param(
        1.0,
        "1",
        "",
        "under a delay, in a swing, the pressure barrier holds each edge a further miss_margin "
        "times the larger of the delay predictor's last two one-sample misses that point away "
        "from it (the one-sided correction covers a miss that persists, this one that "
        "reverses), in proportion to x3's move over the last sample (in full from lead_move x "
        "half the pressure band, always with lead_move = 0; a hold keeps its band; 0 = off)",
        lo=0.0,
        hi=10.0,
    )
    tau_b: float = param(
        4.0e-3,
        "s",
        "tau_b",
        "braking envelope on alpha_1: the velocity demand stays stoppable before c_y by the "
        "deceleration c_p allows after this reaction time (negative = envelope off)",
        lo=-1.0,
        hi=0.1,
    )
    knee: float = param(
        0.95,
        "1",
        "",
        "virtual controls pass unchanged up to knee * lam * bound",
        lo=0.0,
        hi=1.0,
        hi_open=True,
    )
    lag_detect: float = param(
        0.65,
        "1",
        "",
        "with the valve-gain estimate (valve_gain_prior > 0): r_hat below this reads as a "
        "servo-valve lag the law does not model, not a low gain; the law latches its lag "
        "mode: no gain correction and, on the constrained law, a bank of spool models "
        "with lower step gains and a reference correction (output mode = 2; docs/design.md, "
        "'The lag bank'; unconstrained: k_1-k_3 halved, mode = 1); a declared valve is then "
        "only checked against the bank (0 = off)",
        lo=0.0,
        hi=1.0,
        hi_open=True,
    )
    # The valve model of the law: the plant's valve parameters (unit, symbol, range and
    # default from ValveParams; 0 = ideal valve, u = the pressure step's command).
    valve_omega: float = redefault(ValveParams, "valve_omega", ValveParams.valve_omega)
    valve_zeta: float = redefault(ValveParams, "valve_zeta", ValveParams.valve_zeta)
    valve_omega_f: float = positive(
        1000.0,
        "rad/s",
        "omega_f",
        "natural frequency of the lag the compensated spool follows (valve_omega > 0, "
        "valve_gain_prior = 0)",
    )
    valve_zeta_f: float = positive(0.9, "1", "zeta_f", "damping ratio of that lag")
    valve_spool_input: int = param(
        1,
        "",
        "",
        "1: the NDO and the delay predictor take the spool estimate's mean over each sample "
        "as the applied command; 0: the pressure step's command (valve_omega > 0, "
        "valve_gain_prior = 0)",
        lo=0,
        hi=1,
    )
    valve_bank: int = param(
        0,
        "",
        "",
        "1: a bank of spool models at 0.125-5.7x valve_omega, the one whose spool best "
        "predicts the measured pressure acts; 0: the declared model alone (valve_omega > 0, "
        "valve_gain_prior = 0)",
        lo=0,
        hi=1,
    )


@dataclass(frozen=True)
class ParameterGroup:
    """A group of an algorithm's parameters, as a user meets them.

    ``user_set`` are the fields a user (or ``ehss tune``) is expected to set; the other
    ``fields`` are design constants, kept at their defaults unless the docs say otherwise.
    """

    key: str
    title: str
    summary: str
    fields: tuple[str, ...]
    user_set: tuple[str, ...]

    def role(self, name: str) -> str:
        """The role of field ``name`` in one phrase (the FMU description's prefix)."""
        who = "user-set" if name in self.user_set else "design constant"
        return f"{self.key}, {who}"


_DESIGN_GAINS = (
    "k_1", "k_2", "k_3", "omega", "zeta", "a_1", "a_2", "a_3", "gamma_1", "gamma_2",
    "gamma_3", "sigma_1", "sigma_2", "sigma_3", "rbf_centres", "rbf_width", "kappa_1",
    "kappa_2", "kappa_3", "lam", "lam_v", "lam_u",
)  # fmt: skip
_CONSTRAINT_LAYER = (
    "margin", "nn_cap", "omega_g", "gov", "clip_zone", "rho_1", "rho_2", "rho_3",
    "curvature", "lead_trust", "lead_move", "valve_gain_prior", "r_lo", "r_hi",
    "predict_change", "ff_reference", "valve_gain_spread", "valve_gain_spread_weight",
    "miss_margin", "tau_b", "knee",
)  # fmt: skip
_ACTUATOR = (
    "valve_omega", "valve_zeta", "valve_omega_f", "valve_zeta_f", "valve_spool_input",
    "valve_bank", "lag_detect",
)  # fmt: skip

#: NDO-ANC's parameters in the four groups of docs/variables.md (every field of
#: NDOANCGains in exactly one; a test checks it).
NDO_ANC_GROUPS: tuple[ParameterGroup, ...] = (
    ParameterGroup(
        "design gain",
        "The paper's design gains",
        "The gains of the 4-step backstepping design: step gains, the filters, the RBF "
        "networks and their adaptive laws, the NDOs, and the saturation levels of the "
        "virtual controls. Set them yourself or let `ehss tune` set them.",
        _DESIGN_GAINS,
        _DESIGN_GAINS,
    ),
    ParameterGroup(
        "constraint layer",
        "The sampled-data constraint layer",
        "What keeps every state inside its bound when the law is sampled at the "
        "communication step: the reference governor, the braking envelope, the one-sample "
        "barriers and their lead, the valve-gain estimate and the miss margin "
        "([constraints.md](constraints.md)). Design constants: the bounds themselves "
        "(`c_y`, `c_v`, `c_p`, `c_u`) are what a user sets.",
        _CONSTRAINT_LAYER,
        (),
    ),
    ParameterGroup(
        "actuator model",
        "The actuator model",
        "The servo valve. Set `valve_omega` and `valve_zeta` from the valve's datasheet (the "
        "90-degree phase point and its damping; `valve_omega = 0` declares none). With the "
        "valve-gain estimate (the default) the lag bank compensates whatever valve the plant "
        "shows and a declared one is what it is checked against (a warning when the plant "
        "answers 2x or further off it); without it (`valve_gain_prior = 0`) the law inverts "
        "the declared valve (`valve_bank`, the compensator's lag and input choice). These, "
        "and the lag mode's threshold, are design constants.",
        _ACTUATOR,
        ("valve_omega", "valve_zeta"),
    ),
    ParameterGroup(
        "other",
        "The rest",
        "The paper's cross term between the steps, 0 in the sampled design (1 is unstable "
        "when sampled at 1 ms): a design constant.",
        ("coupling",),
        (),
    ),
)


def parameter_roles(groups: tuple[ParameterGroup, ...]) -> dict[str, str]:
    """Field name -> its role phrase (``"design gain, user-set"``), over ``groups``."""
    return {name: group.role(name) for group in groups for name in group.fields}


@dataclass(frozen=True)
class ExcitationParams(ParamSet):
    """The identification experiment (``algorithm = 'excite'``, :mod:`.excitation`): a weak
    position loop holds the working point, stepped up and down, and a multisine on the
    command excites the valve, the pressure and the load; the excitation is cut for good
    (the hold stays) once y leaves its band about the held point or |v| its limit."""

    y_0: float = param(0.0, "m", "y_0", "working point the experiment holds")
    k_p: float = positive(50.0, "V/m", "k_p", "gain of the holding position loop")
    u_amplitude: float = nonnegative(
        0.3, "V", "a_u", "peak of the multisine added to the command (0 = none)"
    )
    f_lo: float = positive(0.5, "Hz", "f_lo", "lowest tone of the multisine")
    f_hi: float = positive(60.0, "Hz", "f_hi", "highest tone of the multisine")
    tones: int = param(24, "", "", "tones of the multisine, log-spaced f_lo-f_hi", lo=1, hi=200)
    step_amplitude: float = nonnegative(
        0.002, "m", "a_s", "steps of the held point: y_0 +- this (0 = none)"
    )
    step_period: float = positive(1.0, "s", "T_s", "period of the up-and-down steps")
    y_band: float = positive(
        0.03, "m", "", "the excitation is cut once |y - held point| exceeds this"
    )
    v_limit: float = positive(
        0.5, "m/s", "", "the excitation is cut once |v| (from successive y) exceeds this"
    )
    u_limit: float = positive(5.0, "V", "", "the command is clipped to +-u_limit")

    def _check_relations(self, prefix: str) -> None:
        if self.f_hi < self.f_lo:
            raise ValueError(
                f"{prefix}f_hi = {self.f_hi!r} Hz lies below {prefix}f_lo = {self.f_lo!r} Hz; "
                f"allowed range [{self.f_lo:g}, inf)"
            )
        if self.y_band <= self.step_amplitude:
            raise ValueError(
                f"{prefix}y_band = {self.y_band!r} m must exceed {prefix}step_amplitude = "
                f"{self.step_amplitude!r} m (the steps would cut the excitation); allowed "
                f"range ({self.step_amplitude:g}, inf)"
            )


#: Algorithm name -> its gain dataclass; FMU parameters are ``<algorithm>.<field>``
#: (the five controllers, then the experiment's ``excite``).
GAINS: dict[str, type] = {
    "ndo_anc": NDOANCGains,
    "anc": ANCGains,
    "bc": BCGains,
    "smc": SMCGains,
    "pid": PIDGains,
    EXCITE: ExcitationParams,
}


#: Design constants an algorithm's rig gains start from (the rig's tuning searches
#: valve_omega_f from this value, tuning.SEARCH_EXTRA; the rest it keeps): NDO-ANC carries
#: the rig's servo-valve model and the lag its compensated spool follows (docs/rig.md,
#: "The valve in the design"); the others none.
RIG_DESIGN: dict[str, dict[str, float]] = {
    # No valve-gain estimate: its regression takes the command to reach the flow within the
    # sample, which the spool's lag and the noisy p_L break (docs/constraints.md). The NN
    # gain cap of the rig's tuning, 0.1: with its k_1 of 66 (a quarter of the ideal plant's)
    # the step-1 NN term carries a share of the loop that the default cap of 0.05 cuts
    # (arctan_sine Me median 12.4 mm against 9.57 on draws 2000-2019; docs/rig.md). The
    # lead's signed share off, as in the rig's tuning (on, Me median differs by < 0.1 %).
    # Step 1's NN kept (gamma_1 1, the rig's tuning's): on the ideal plant NDO-ANC drops it
    # (docs/constraints.md, "Step 1's NN"), but here its term is a share of the
    # low-k_1 position loop, as the cap's figures above show.
    "ndo_anc": {
        **asdict(RIG_VALVE),
        "valve_omega_f": 1500.0,
        "valve_gain_prior": 0.0,
        "gamma_1": 1.0,
        "nn_cap": 0.1,
        "lead_trust": 0.0,
        "lead_move": 0.0,
    },
}
#: How the rig gains below were found (quoted by every rig study's report, rig_report.md,
#: after "Gains: "). 12 training draws, because 6 miss the high-gain plants on which
#: NDO-ANC's pressure loop cycles; valve_omega_f searched, because at a fixed 1500 rad/s
#: NDO-ANC falls behind PID on the low-k_v plants on arctan_sine (docs/rig.md).
RIG_TUNING = (
    "ANC, BC, SMC and PID tuned for the rig by `ehss tune --scenario rig --train 200-211 "
    "--test 2000-2019 --budget 40` (rule worst, the same budget and the same 12 training "
    "draws for each); NDO-ANC its defaults with the rig's valve declared, not tuned (the "
    "same tuning of its design with the valve inverted, VALVE_DESIGN, is 4-10x less "
    "accurate; docs/rig.md)"
)
#: NDO-ANC with the valve in its design and without the valve-gain estimate (RIG_DESIGN),
#: tuned for the rig by RIG_TUNING's `ehss tune` command, its spool placed at 6000 rad/s:
#: the declared valve inverted by a bank of spool models at 0.125-5.7x it (``valve_bank``),
#: the NDO and the delay predictor on the step's command. The default set with the rig's
#: valve declared is 4-10x more accurate on the rig (docs/rig.md); a machine's tuning
#: starts from this one (study/machine.py).
VALVE_DESIGN: dict[str, float] = {
    **RIG_DESIGN["ndo_anc"],
    "k_1": 66.0,
    "k_2": 150.0,
    "k_3": 375.0,
    "valve_omega_f": 6000.0,
    "valve_bank": 1,
    "valve_spool_input": 0,
}
#: Gains for the virtual rig (docs/rig.md): per algorithm, the fields that differ from its
#: defaults (the four others: the tuning's gains.json, copied).
RIG_GAIN_CHANGES: dict[str, dict[str, float]] = {
    # NDO-ANC: its defaults with the rig's valve declared. The lag bank covers the valve
    # (docs/design.md, "The lag bank"); the declared one is what it is checked against.
    "ndo_anc": {"valve_omega": RIG_VALVE.valve_omega, "valve_zeta": RIG_VALVE.valve_zeta},
    # ANC: the least-excess gains of the budget (none inside every bound on the training
    # draws); on the test draws they reach a bound on arctan_sine only.
    "anc": {"k_1": 1.03125, "k_2": 46.875, "k_3": 281.5, "a_1": 0.04},
    "bc": {"k_1": 20.625, "k_2": 187.5, "k_3": 1801.6000000000001},
    "smc": {"lam": 50.0, "k_s": 2062.5, "eta": 140.0},
    "pid": {"k_p": 200.0, "k_i": 0.537109375, "k_d": 0.8},
}


def valve_design_gains() -> NDOANCGains:
    """NDO-ANC's set with the valve in its design (:data:`VALVE_DESIGN`), the rig's valve
    declared."""
    return NDOANCGains().replace(**VALVE_DESIGN)


def rig_gains(algorithm: str) -> Any:
    """``algorithm``'s gains for the virtual rig (its defaults with ``RIG_GAIN_CHANGES``)."""
    if algorithm not in GAINS:
        raise ValueError(f"algorithm = {algorithm!r} is unknown; allowed: {', '.join(GAINS)}")
    return GAINS[algorithm]().replace(**RIG_GAIN_CHANGES.get(algorithm, {}))
