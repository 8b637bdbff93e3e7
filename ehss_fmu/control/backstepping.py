"""The backstepping family: NDO-ANC (the paper's controller) and its BC/ANC baselines.

Controller coordinates and nominal model: :mod:`ehss_fmu.control.nominal`. With
s_i = T_i^-1(x_i) (the constraint-removing map), mu_i = ds_i/dx_i, z1 = s1 - s_d,
z_{i+1} = s_{i+1} - beta_i (q1_i, q2_i the second-order filter of
beta_i = T_{i+1}^-1(abar_i)) and h_{i+1} = (T(beta_i + z_{i+1}) - T(beta_i)) / z_{i+1},
step i = 1..3 of the recursion is::

    alpha_i = (1/g_i) [ -f_i - Dhat_i + (q2_{i-1} - k_i h_i z_i)/mu_i ... ]
            = (1/g_i) [ -f_i - Dhat_i + q2_{i-1}/mu_i - k_i h_i z_i
                        - mu_i z_i thhat_i Phi_i'Phi_i/(2 a_i^2)
                        - c mu_{i-1} h_i z_{i-1}/mu_i ]
    abar_i  = smooth saturation of alpha_i inside lam c_{i+1}

(q2_0 = ds_d/dt, g1 = g2 = 1, f1 = 0, g3 the valve gain, c the ``coupling`` weight).
With ``ff_reference`` (``ndo_anc``'s default) step 1 feeds forward r' itself in place of
q2_0/mu_1 = r' mu_1(r)/mu_1(y). With the secant feedback that is
alpha_1 = r' - Dhat_1 - k_1 (y - r) minus the NN term, and the position error decays at
k_1 in y. The continuous design's ratio of slopes adds the position gain
(mu_1'/mu_1) r', which near c_y is of the order of k_1: on ``arctan_sine`` with c_y at
1.05x, 116-156 1/s over the last tenth of each swing against k_1 = 264 1/s, added on the
way towards the bound and taken off on the way back (docs/constraints.md, "Step 1's
feed-forward near c_y").
The feedback is the secant form k_i h_i z_i (k_i z_i / mu_i in continuous time; the
secant keeps the sampled loop's gain bounded where the map is steep). Step 4 is
*collapsed*: u = abar_3 inside lam c_4, so |u| < c_4 by construction; the literal step 4
(u integrated from v_c) couples z3 and z4 at mu3 g3 c4 ~ 4000 rad/s, beyond what a 1 ms
sampled loop carries, so it is not offered (docs/design.md). ``bc`` uses identity maps
(s = x, mu = h = 1), no NDO, no NN, and clips u to +-c_u; ``anc`` is ``bc`` plus the NN
terms; ``ndo_anc`` has everything.

Delay compensation (``sample_delay = 1``, the Jacobi master's one-sample delay): the law
acts on the state predicted one sample ahead with the nominal model, the NDO estimates
and the command already on its way, and on the reference shifted by its Taylor series.

Constraints that hold when they bind (``ndo_anc``; docs/constraints.md):

* the NN term's gain on z_i, G_i = mu_i^2 thhat_i Phi'Phi/(2 a_i^2), is capped at
  nn_cap / h (it grows without limit near a bound; a sampled loop with G h > 2 diverges);
  ``ndo_anc`` has no NN in step 1 (gamma_1 = 0): y' = v is exact, and there the term only
  added that gain near c_y (docs/constraints.md, "Step 1's NN");
* one-sample barriers: alpha_1, alpha_2 and u are clamped so that the Euler step of the
  nominal model plus the NDO estimate, x_i+ = x_i + h (f_i + D_i + g_i w), satisfies
  H(x_i+) >= (1 - rho_i) H(x_i) for H = b_hi - x_i and H = x_i - b_lo, b = (1 - margin) c;
  the pressure's barrier also moves x_3+ by the last one-sample prediction's error
  e = x_3 - x_3,pred, and by h times the lead -curvature (1 + sample_delay) (h/2) th1 dx_2/dt
  (the velocity's change over the sample, which the Euler step leaves out), and by h times
  ndo_lag_gain (:func:`ndo_lag_gain`) times Dhat_3's slope per sample (the minmod of its
  last two changes: what the NDO's lag behind a ramping disturbance adds beyond e), each
  towards the edge it points to only (one-sided); the lead's one-sample share
  s = -curvature (h/2) th1 dx_2/dt (a rate: h s per sample), the nominal model's own
  second-order term, also moves x_3+ the other way, weighted 1 / (1 + (G / lead_trust)^2),
  G = g_3 h / b [1/V] the share of the band b it loosens that one volt moves x_3 in a
  sample (where the band is narrow against the command, the Euler step's bias stays as the
  margin the model error needs); under a delay the lead's delay share counts in proportion
  to x_3's move over the last sample, in full from ``lead_move`` x half the band (a hold
  keeps its band); with the valve-gain estimate a second pressure clamp, at rho_3 without
  the NDO's start-up trust, holds for every input gain within (1 +- e) r g_3,
  e = valve_gain_spread sqrt(W / (W + S)) (the weight W, ``valve_gain_spread_weight``,
  against the estimate's information S), on the command's changes since u_app, the
  command at which Dhat_3 holds the gain's error: |u - u_app| for the command it clamps,
  and, under a delay, e r g_3 |u_k-1 - u_app| on both sides for the one on its way;
  under a delay the miss margin holds the upper edge a further
  miss_margin w max(0, -e_k, -e_k-1) / h and the lower one
  miss_margin w max(0, e_k, e_k-1) / h (the misses that point away from each edge: in a
  swing the predictor's miss reverses, which the one-sided e does not cover), w as for the
  lead's delay share;
* the reference passes a governor (:mod:`ehss_fmu.control.governor`) that shapes it into
  the position band, the velocity and pressure limits and the braking envelope;
* alpha_1 saturates inside lam_v c_v, alpha_2 inside lam c_3, u inside lam_u c_u.

Bounds may be asymmetric (-c_lo < x < c_hi) and change between samples (:meth:`set_bounds`).

The valve-gain band (``ndo_anc``, ``valve_gain_prior > 0``; docs/constraints.md, "The
valve-gain estimate"): :class:`~.blocks.ValveGainEstimator` estimates r, the plant's
dx_3/du over the nominal g_3, from the sample-rate part of x_3's increments. Wherever the
law, the NDO, the delay predictor and the barrier use g_3 they use r g_3 with
r = r_hat / clip(r_hat, r_lo, r_hi): 1.0 exactly while r_hat is inside [r_lo, r_hi], so
that the sampled pressure loop (k_3 h = 1.5) sees a gain ratio inside the band it is
stable in (it limit-cycles at r <= 0.84 under Jacobi and r >= 1.22 under Gauss-Seidel).
Below the band (r_hat < r_lo, so r_hat < r < 1), the delay predictor
(``predict_change``) adds (r_hat - r) g_3 (u_k-1 - u_app): Dhat_3 holds the gain's error
at u_app, the command of the NDO's last sample, so only the change since then is missing
from it; the pressure barrier keeps the prediction without it as a one-sided margin.
(Above 1 the same term cost the slack-bound `arctan_sine` run up to 13 %, and inside the
band it let the start from rest overshoot c_p by 4.8 %: docs/constraints.md, "The delay
predictor's gain on the command's change".)

The lag mode (``ndo_anc``, ``lag_detect > 0`` with the valve-gain estimate): r_hat below
lag_detect says the plant answers the command later than within the sample, a servo valve
slower than the one the law models (docs/actuator.md), not a low gain: dividing by it would
raise the loop gain where the lag already erodes the phase. The law then latches its lag
mode (the internal ``mode`` = 1, for good): r = 1 (no gain correction) and the step gains
k_i scaled by SAFE_SCALE.

The lag bank (the lag mode on a constrained law; docs/design.md, "The lag bank"): at the
latch the law starts a :class:`~.blocks.ValveModelBank` around a generic valve
(LAG_BANK_HZ, LAG_BANK_ZETA, compensated towards LAG_BANK_OMEGA_F), its models having
followed the last LAG_RING commands from rest. From then on the bank commands, as a
declared one with ``valve_spool_input = 0`` would, and the step gains take the shares
LAG_BANK_SHARES of k_1, k_2, k_3 by the acting model (the internal ``mode`` = 2). The
step-3 NDO, which has read the lag as a disturbance until the latch, is zeroed and held at
0 (its decay set to 1) over the VALVE_BANK_WARMUP / h samples after it, while the bank
still acts with its fastest model; without it a 5 mm start-up step drove v to 1.06-1.23 of
a tight c_v on 200-30 Hz valves. The velocity barrier's rate becomes rho_2
max(LAG_RHO2_FLOOR, 1 / (1 + (G / LAG_RHO2_SHARE)^2)), G = b_3 h / b_2 the share of the
velocity band b_2 that the pressure band b_3 moves v in one sample (each band's narrower
side): its one-sample prediction assumes x_3 follows its demand within the sample, which
under the lag it does about 3 ms late, and where G is large (a tight c_v) the barrier's
full rate drove v round a limit cycle to 1.07-1.19 of c_v. Where one volt moves x_3 by
more than LAG_BANK_NARROW pressure bands in a sample (G = g_3 h / b_3 [1/V]: about 0.4 at
the default c_p, 2-9 at a tight one) the bank moves one model (2^LAG_BANK_STEP) per switch
once it has scored LAG_BANK_FREE: on a smooth command ramp the slow models' scores drift
below the hysteresis without evidence, and a switch to a model 2-5x too slow for 2-8
samples gave the plant, through that model's lead, a command the pressure barrier (which
clamps the lead's input) never saw. Where besides the whole command range moves x_3 by
less than LAG_LEAD_RANGE bands (G c_u: c_u tight against c_p), every model's lead gain k_r
is capped at LAG_LEAD_KR (:meth:`~.blocks.ValveModelBank.cap_lead`): the 30-42 Hz models'
k_r of 17-32 turned the barrier's small changes into commands clipped on 62-93 % of the
samples, +-c_u bang-bang, and p_L limit-cycled at 4-10x c_p. With lowered gains the position
runs ahead of the reference by about c r'' (c of the order of 1e-5 s^2 on arctan_sine's
flanks); from the sample after the latch the law tracks (r + c r'', r' + c r''', r'', r''')
instead, c starting at LAG_FF_START and adapted from LAG_FF_DELAY after the latch so that
the error keeps no share along r'':
c <- clip(c - gamma h (y - r) r'' / (m + eps), LAG_FF_RANGE), m the mean of r''^2 over
LAG_FF_TAU, gamma = LAG_FF_GAIN, eps = LAG_FF_FLOOR. A declared valve (``valve_omega > 0``)
changes none of this: it is what the bank's acting model is checked against
(:meth:`Backstepping.valve_misfit`, :meth:`Backstepping.declared_unseen`).

The servo valve in the design (``ndo_anc`` with ``valve_omega > 0`` and no lag mode, i.e.
without the valve-gain estimate, ``valve_gain_prior = 0``: the valve design, docs/rig.md): the
step's command alpha is the spool position the law wants; :class:`~.blocks.ValveCompensator`
turns it into u = sat(k_r alpha - K X_v), X_v a spool estimate (the known second-order
valve driven by u), K placing the spool's poles at a faster lag (``valve_omega_f``,
``valve_zeta_f``), clipped to the command's range; with ``valve_spool_input`` the NDO and
the delay predictor then take the spool estimate's mean over each sample as the applied
command (the kernel's u_{k-1}). Applied after the step, the same code for the compiled
and the Python step; ``valve_omega = 0`` (the default) leaves the law as it was, bit for
bit.

Where ``ehss build`` compiled it, the step runs in C (:mod:`ehss_fmu.control.kernel`, the
same arithmetic operand for operand, on the constants of this module's objects); else,
or with ``EHSS_PURE_PYTHON=1``, :meth:`Backstepping._step_python` runs. The two give the
same results (bit for bit on the test runs; the tests allow 1e-12 relative).
"""

from __future__ import annotations

import ctypes
import itertools
import math
from array import array
from collections.abc import Sequence
from typing import Any

from ..model.params import PlantParams
from ..scalar import clip, minmod
from ..signals import shift_jet
from .base import Controller, Jet, Measurements
from .blocks import (
    ConstraintMap,
    DisturbanceObserver,
    IdentityMap,
    MLPAdaptiveLaw,
    RBFNetwork,
    SecondOrderFilter,
    ValveCompensator,
    ValveGainEstimator,
    ValveModelBank,
)
from .gains import BOUND_NAMES, ANCGains, BCGains, Bounds, NDOANCGains
from .governor import ZONE_REACH, ReferenceGovernor, stoppable_speed
from .kernel import (
    IN_Y,
    KERNEL_CONSTANTS,
    KERNEL_STATE,
    LAG_RING,
    MAP_FIELDS,
    MAX_CENTRES,
    OUT_U,
    step_function,
)
from .kernel import enabled as kernel_enabled
from .nominal import NominalModel

#: The barriers trust the NDO estimates as 1 - exp(-kappa t / TRUST_SLOWDOWN) after a start.
TRUST_SLOWDOWN = 2.0
#: The lag mode's share of the step gains k_1, k_2, k_3 (module docstring).
SAFE_SCALE = 0.5
FULL_TRUST = (1.0, 1.0, 1.0)


def ndo_lag_gain(kappa: float, h: float, sample_delay: int) -> float:
    """What the pressure barrier's prediction misses per unit of Dhat_3's change per
    sample [1] while the disturbance ramps (docs/constraints.md, "The NDO's lag").

    For a disturbance d rising by s per sample, the sampled NDO's estimate
    Dhat_k = a Dhat_(k-1) + (1 - a) r_k (a = exp(-kappa h), r_k the residual over the
    last sample, d at its middle) trails d(t_k) by s (a / (1 - a) + 1/2). The barrier
    predicts x3 over the 1 + sample_delay samples to the one its command reaches, each
    with the same Dhat_k; the j-th misses h s (a / (1 - a) + 1/2 + j) per unit of h s,
    and the correction (the last sample's miss, h s (a / (1 - a) + 1/2)) covers one of
    them. The rest, in units of s / h [dx3/dt]:

        sample_delay (a / (1 - a) + 1/2) + ((1 + sample_delay)^2 - 1) / 2

    (0 without a delay: then the correction covers it; 3.22 at kappa h = 0.6 with one).
    """
    if kappa <= 0.0 or not sample_delay:
        return 0.0
    a = math.exp(-kappa * h)
    d = sample_delay
    return d * (a / (1.0 - a) + 0.5) + ((d + 1) ** 2 - 1) / 2.0


_ACT1 = KERNEL_STATE.index("act1")
_NEEDS_U = KERNEL_STATE.index("needs_u")
_U1 = KERNEL_STATE.index("u1")
_U2 = KERNEL_STATE.index("u2")
#: The bank's spool models (valve_bank = 1), in multiples of the declared valve's omega:
#: 2^(k/4), k = -12..10 (0.125-5.7x, neighbours 1.19x apart: with valve_spool_input = 0 a
#: model 1.2x off already touches a bound on a 30 Hz valve, and a bank of five, 1.41x
#: apart, diverged on 4 of 1152 runs between them). The range reaches well past the 2x the
#: declared valve is trusted to, so that one from 8x too fast to 5.7x too slow stays inside
#: (docs/actuator.md, "Where it ends").
VALVE_BANK_FACTORS = tuple(2.0 ** (k / 4.0) for k in range(-12, 11))
#: The model the bank starts on [1 of the declared omega]: a declared valve faster than the
#: real one is benign (started on the 2x one, a valve 4x faster than declared diverged at
#: 30 Hz; started on the fastest, 5.7x, one 8x slower than declared left a bound at 300 Hz).
VALVE_BANK_START = 2.0 ** (6 / 4.0)
#: The bank's models this far off the declared one, or further, make the law report the
#: declared valve as off (:meth:`Backstepping.valve_misfit`) [1].
VALVE_BANK_FAR = 2.0
#: The bank's scores' forgetting time [s] (20 ms switched up to 40 times a run, 0.1 s at
#: most 6), its switching hysteresis [1] and each model's disturbance-estimate bandwidth
#: [rad/s]: design constants, not tuned (docs/design.md, "The valve bank").
VALVE_BANK_TAU = 0.1
VALVE_BANK_HYSTERESIS = 0.2
VALVE_BANK_KAPPA = 100.0
#: How long the bank scores its models before it may switch [s].
VALVE_BANK_WARMUP = 0.01
#: How long the bank must act with a model VALVE_BANK_FAR or further off (<= 0.5x or >= 2x)
#: before the law reports the declared valve as off by that much [s]
#: (:meth:`Backstepping.valve_misfit`).
VALVE_BANK_EDGE_TIME = 0.05
#: The lag bank's generic valve (module docstring): natural frequency [Hz] and damping [1],
#: and the lag the compensated spool follows [rad/s], [1].
LAG_BANK_HZ = 120.0
LAG_BANK_ZETA = 0.7
LAG_BANK_OMEGA_F = 6000.0
LAG_BANK_ZETA_F = 0.9
#: Its models, in multiples of LAG_BANK_HZ: 2^(k LAG_BANK_STEP) [octaves], k = -8..6,
#: 30-340 Hz, the industrial valves' span (with the declared bank's 0.125-5.7x, 15-680 Hz,
#: a 30 Hz valve touched 1.02 of a bound). A declared valve neither moves nor widens them:
#: models down to a quarter of it let 43 of the map's 1168 declared runs on draws 3012-3015
#: diverge (half the real valve declared, 30-100 Hz), and started on the declared model
#: instead of the fastest the bank diverged wherever the declared valve is the slower.
LAG_BANK_STEP = 0.25
LAG_BANK_FACTORS = tuple(2.0 ** (k * LAG_BANK_STEP) for k in range(-8, 7))
#: The step gains' shares of (k_1, k_2, k_3) with the lag bank, by the acting model's
#: natural frequency: below the first bound [Hz], else below the second.
LAG_BANK_SHARES = ((80.0, (0.5, 0.35, 0.35)), (math.inf, (0.5, 0.5, 0.3)))
#: The velocity barrier's rate with the lag bank (module docstring): rho_2 times
#: max(LAG_RHO2_FLOOR, 1 / (1 + (G / LAG_RHO2_SHARE)^2)), G the share of the velocity band
#: that the whole pressure band moves v in one sample [1].
LAG_RHO2_SHARE = 0.5
LAG_RHO2_FLOOR = 0.2
#: Where one volt moves x_3 by more than LAG_BANK_NARROW pressure bands in a sample
#: (G = g_3 h / b_3 [1/V]), the lag bank moves one model per switch once it has scored
#: LAG_BANK_FREE [s]; where besides the whole command range moves it by less than
#: LAG_LEAD_RANGE bands (G_u = G c_u: the input bound tight against the pressure's), each
#: model's lead gain k_r is capped at LAG_LEAD_KR (module docstring).
LAG_BANK_NARROW = 1.0
LAG_BANK_FREE = 0.03
LAG_LEAD_RANGE = 12.0
LAG_LEAD_KR = 4.0
#: The lag mode's reference correction with nothing declared (module docstring): c at the
#: latch [s^2], its range [s^2], the adaptation's gain [1/s], the time of the mean of r''^2
#: it normalises by [s], that mean's floor [m^2/s^4], and its start after the latch [s]
#: (docs/design.md, "The lag bank").
LAG_FF_START = 6e-6
LAG_FF_RANGE = (0.0, 2e-5)
LAG_FF_GAIN = 5.0
LAG_FF_TAU = 0.05
LAG_FF_FLOOR = 1.0
LAG_FF_DELAY = 0.1


def valve_bank(
    omega_v: float, zeta_v: float, omega_f: float, zeta_f: float, h: float,
    factors: tuple[float, ...], model: Any, sample_delay: int,
) -> ValveModelBank:  # fmt: skip
    """A bank of spool models at ``factors`` x the valve (omega_v [rad/s], zeta_v [1]),
    each compensated towards the lag (omega_f [rad/s], zeta_f [1]), at rest, on the
    VALVE_BANK_* design constants: the valve design's bank and the lag bank alike.

    Parameters
    ----------
    h : float
        Sample period [s].
    model : NominalModel
        The law's nominal model (the models' pressure misses).
    sample_delay : int
        Samples between computing u and its application.
    """
    return ValveModelBank(
        omega_v, zeta_v, omega_f, zeta_f, h, factors, model, sample_delay,
        start=VALVE_BANK_START, tau=VALVE_BANK_TAU, kappa=VALVE_BANK_KAPPA,
        hysteresis=VALVE_BANK_HYSTERESIS, warmup=VALVE_BANK_WARMUP, far=VALVE_BANK_FAR,
    )  # fmt: skip


def lag_bank(h: float, model: Any, sample_delay: int) -> ValveModelBank:
    """The lag bank's spool models around the generic valve, at rest (module docstring;
    the parameters as :func:`valve_bank`'s); free to switch by any step for its first
    LAG_BANK_FREE (its owner sets ``max_step``)."""
    bank = valve_bank(
        2.0 * math.pi * LAG_BANK_HZ, LAG_BANK_ZETA, LAG_BANK_OMEGA_F, LAG_BANK_ZETA_F, h,
        LAG_BANK_FACTORS, model, sample_delay,
    )  # fmt: skip
    bank.free_samples = round(LAG_BANK_FREE / h)
    return bank


_MODE = KERNEL_STATE.index("mode")
_EST3 = KERNEL_STATE.index("est3")
_NDO_DECAY3 = KERNEL_CONSTANTS.index("ndo_decay3")
_RHO2 = KERNEL_CONSTANTS.index("rho2")
#: valve_misfit's factor 2 on the lag bank's grid, to within half a step [octaves].
_LAG_FAR = math.log2(VALVE_BANK_FAR) - LAG_BANK_STEP / 2.0
_LAG_K = tuple(KERNEL_CONSTANTS.index(f"lag_k{i}") for i in (1, 2, 3))
_RING_AT = KERNEL_STATE.index("ring_at")
_RING0 = KERNEL_STATE.index("ring0")
_IN_Y, _IN_V, _IN_P, _IN_R0, _IN_R1, _IN_R2, _IN_R3 = range(IN_Y, IN_Y + 7)
_OUT0 = OUT_U + 1

#: Shape flags (c_y, c_v, c_p, c_u) -> the names of the bounds that are on.
_SHAPED = {
    flags: tuple(name for name, on in zip(BOUND_NAMES, flags, strict=True) if on)
    for flags in itertools.product((False, True), repeat=4)
}

BACKSTEPPING_INTERNALS = (
    "z_1", "z_2", "z_3",
    "alpha_1", "alpha_2", "alpha_3",
    "beta_1", "beta_2",
    "q1_1", "q2_1", "q1_2", "q2_2",
    "Dhat_1", "Dhat_2", "Dhat_3",
    "theta_1", "theta_2", "theta_3",
    "r_hat", "mode",
)  # fmt: skip
_OUT_MODE = _OUT0 + BACKSTEPPING_INTERNALS.index("mode")


class Backstepping(Controller):
    """The backstepping family: ``bc``, ``anc`` and ``ndo_anc`` (see module docstring).

    Parameters
    ----------
    gains : BCGains | ANCGains | NDOANCGains
        Design constants (ANCGains or a subclass when ``nn``; NDOANCGains when ``ndo``
        or ``constrained``).
    nominal : PlantParams
        The controller's nominal plant copy.
    bounds : Bounds
        State and input bounds c_y [m], c_v [m/s], c_p [Pa], c_u [V].
    h : float
        Sample period [s].
    sample_delay : int
        Samples between computing u and its application (1 under a Jacobi master).
    nn, ndo, constrained : bool
        The parts that are on: RBF networks with adaptive laws, the disturbance
        observers, the constraint-removing maps with saturated virtual controls.
    name : str
        The algorithm's name.
    """

    INTERNALS = BACKSTEPPING_INTERNALS

    def __init__(
        self,
        gains: BCGains,
        nominal: PlantParams,
        bounds: Bounds,
        h: float,
        sample_delay: int = 1,
        *,
        nn: bool = False,
        ndo: bool = False,
        constrained: bool = False,
        name: str = "bc",
    ):
        self.gains = gains
        self.model = NominalModel(nominal)
        self.spring = nominal.K / nominal.m  # K/m [1/s2] of the nominal model
        self.bounds = bounds
        self.h = h
        self.sample_delay = sample_delay
        self.use_nn, self.use_ndo, self.constrained = nn, ndo, constrained
        self.name = name
        # The valve-gain estimate's prior P [m2/s6], in the units of sum d3p^2: the weight
        # (samples of a 1 V third difference of u) times (g_3 at p_L = 0 for 1 V)^2.
        # The spread's weight W in the same units.
        unit = self.model.g3(0.0, 1.0) ** 2
        self.valve_gain_prior = getattr(gains, "valve_gain_prior", 0.0) * unit
        self.valve_gain_spread_weight = getattr(gains, "valve_gain_spread_weight", 0.0) * unit
        self.valve_gain_band = (getattr(gains, "r_lo", 1.0), getattr(gains, "r_hi", 1.0))
        self.predict_change = bool(getattr(gains, "predict_change", 0))
        self.ff_reference = bool(getattr(gains, "ff_reference", 0))
        self.valve_gain_spread = float(getattr(gains, "valve_gain_spread", 0.0))
        self.miss_margin = float(getattr(gains, "miss_margin", 0.0))
        # The lag mode reads the valve-gain estimate: without the estimate, no lag mode.
        lag_detect = float(getattr(gains, "lag_detect", 0.0))
        self.lag_detect = lag_detect if self.valve_gain_prior > 0.0 else 0.0
        self.set_bounds(bounds)
        self.reset()

    def set_bounds(self, bounds: Bounds) -> None:
        """Take new bounds (constant, or the current value of time-varying ones).

        The maps, saturation levels and barrier bands follow at once; observers, filters,
        adaptive parameters and the governor keep their state.
        """
        gains = self.gains
        self.bounds = bounds
        p_to_x3 = self.model.p_to_x3
        (y_lo, c_y), (v_lo, c_v), (p_lo, c_p), (u_lo, c_u) = bounds.intervals()
        uppers = (c_y, c_v, p_to_x3 * c_p, c_u)
        lowers = (-y_lo, -v_lo, -p_to_x3 * p_lo, -u_lo)
        if self.constrained:
            assert isinstance(gains, NDOANCGains)
            self.maps = tuple(
                ConstraintMap(hi, lo, margin=gains.margin)
                for hi, lo in zip(uppers, lowers, strict=True)
            )
            # Saturation levels of alpha_1 (in c_v), alpha_2 (in c_3) and u (in c_u).
            self.lams = (gains.lam_v, gains.lam, gains.lam_u)
            self.knee = gains.knee
            self.nn_gain_cap = gains.nn_cap / self.h
            self.rho = (gains.rho_1, gains.rho_2, gains.rho_3)
            self.tau_b = gains.tau_b
            # The pressure barrier's one-sided second-order term per unit of dv/dt [1/s]
            # (the lead is -lead_gain dv/dt, in units of dx3/dt): h/2 th1 for the velocity's
            # change over the sample, once more under a delay, whose prediction rests on
            # the NDO's estimate from one sample earlier.
            horizon = 1 + self.sample_delay
            self.lead_gain = gains.curvature * horizon * 0.5 * self.h * self.model.th1
            # Its one-sample share (without the delay's), signed on both sides where the band
            # is wide against what one volt does in a sample (docs/constraints.md, "The
            # lead's signed share").
            self.lead_share = self.lead_gain / horizon
            self.lead_trust = gains.lead_trust
            self.ndo_lag_gain = ndo_lag_gain(gains.kappa_3, self.h, self.sample_delay)
            # The barriers keep each state inside its bounds less the mapping margin.
            self._band = tuple(
                (-(1.0 - gains.margin) * m.c_a, (1.0 - gains.margin) * m.c_b) for m in self.maps[:3]
            )
            # The pressure move over a sample [unit of x3] from which the delay's share of
            # the lead counts in full: lead_move times half the pressure band.
            self.move_scale = gains.lead_move * (0.5 * (self._band[2][1] - self._band[2][0]))
            self._rho_free = self.rho  # the barriers' rates without the lag bank
        else:
            self.maps = tuple(IdentityMap(c) for c in uppers)
            self.lams = (1.0, 1.0, 1.0)
            self.knee = 1.0
            self.nn_gain_cap = math.inf
            self.rho = (0.0, 0.0, 0.0)
            self.tau_b = -1.0
            self.lead_gain = 0.0
            self.lead_share = 0.0
            self.lead_trust = 0.0
            self.move_scale = 0.0
            self.ndo_lag_gain = 0.0
            self._rho_free = self.rho
        self.u_range = (-lowers[3], uppers[3])
        # The compensated command's range: that of the step's own command.
        if self.constrained:
            lam_u = gains.lam_u
            self._valve_range = (-lam_u * self.maps[3].c_a, lam_u * self.maps[3].c_b)
            if getattr(self, "lag_bank", False):
                self._fit_lag_bank()
        else:
            self._valve_range = self.u_range
        self.scales = uppers[:3]
        if self.constrained:
            # The governor's position and velocity bands and the pressure's share of its
            # acceleration band (fixed until the bounds change).
            fy, fv, fp = (1.0 - gains.margin), gains.gov, gains.gov
            my, mv, mp = self.maps[:3]
            self._gov_bands = (
                (-fy * my.c_a, fy * my.c_b),
                (-fv * mv.c_a, fv * mv.c_b),
                (fp * mp.c_a, fp * mp.c_b),
            )
        # Published z_i, beta_i, q1_i, q2_i are dimensionless for every member: the map's
        # coordinates s for ndo_anc, x / c (the state over its bound) for bc and anc.
        self._publish_scale = (
            (1.0, 1.0, 1.0) if self.constrained else tuple(1.0 / c for c in self.scales)
        )
        if getattr(self, "_compiled", False):
            self._pack_constants()

    def reset(self) -> None:
        """Zero the observers, adaptive parameters and filters."""
        g = self.gains
        h = self.h
        self.filters = (
            SecondOrderFilter(g.omega, g.zeta, h),
            SecondOrderFilter(g.omega, g.zeta, h),
        )
        if self.use_nn:
            assert isinstance(g, ANCGains)
            self.rbf = RBFNetwork(g.rbf_centres, g.rbf_width)
            self.laws = (
                MLPAdaptiveLaw(g.gamma_1, g.sigma_1, g.a_1, h),
                MLPAdaptiveLaw(g.gamma_2, g.sigma_2, g.a_2, h),
                MLPAdaptiveLaw(g.gamma_3, g.sigma_3, g.a_3, h),
            )
        if self.use_ndo:
            assert isinstance(g, NDOANCGains)
            self.ndos = (
                DisturbanceObserver(g.kappa_1, h),
                DisturbanceObserver(g.kappa_2, h),
                DisturbanceObserver(g.kappa_3, h),
            )
        self.governor = None
        if self.constrained and g.omega_g > 0.0:
            # k_3 h < 1: the sampled innermost loop of the governor stays monotone.
            w = min(g.omega_g, 0.9 / (6.0 * h))
            self.governor = ReferenceGovernor((w, 3.0 * w, 6.0 * w), h, self.spring, g.clip_zone)
        self.u_history = [0.0, 0.0]  # u_{k-1}, u_{k-2}
        # The valve's spool inverted on the command (ndo_anc with valve_omega > 0).
        self.valve = None
        self.valve_input = False
        self.bank = False
        # With the lag mode (the valve-gain estimate on) the lag bank covers any valve, a
        # declared one too: the declaration only names the valve the bank is checked
        # against (docs/design.md, "The lag bank"). Without it, the declared valve's model.
        lag_design = self.lag_detect > 0.0 and self.constrained
        self.declared_hz = getattr(g, "valve_omega", 0.0) / (2.0 * math.pi)
        if self.declared_hz > 0.0 and not lag_design:
            assert isinstance(g, NDOANCGains)
            if g.valve_bank:
                self.valve = valve_bank(
                    g.valve_omega, g.valve_zeta, g.valve_omega_f, g.valve_zeta_f, h,
                    VALVE_BANK_FACTORS, self.model, self.sample_delay,
                )  # fmt: skip
            else:
                self.valve = ValveCompensator(
                    g.valve_omega, g.valve_zeta, g.valve_omega_f, g.valve_zeta_f, h
                )
            self.valve_input = bool(g.valve_spool_input)
            self.bank = bool(g.valve_bank)
        # The lag bank (module docstring): due once the lag mode latches.
        self.lag_bank = False
        self.rho = self._rho_free
        self._lag_bank_due = lag_design
        self._ndo_hold = 0  # samples the step-3 NDO stays held at 0 after the latch
        self._lag_shares = (SAFE_SCALE,) * 3
        self._lag_k = (SAFE_SCALE * g.k_1, SAFE_SCALE * g.k_2, SAFE_SCALE * g.k_3)
        # The lag mode's reference correction: c [s^2], the mean of r''^2, samples since.
        self._ff_c, self._ff_r2, self._ff_samples = LAG_FF_START, 0.0, 0
        # The last LAG_RING commands (the kernel's ring), the newest at _ring_at - 1: the
        # lag bank's models replay them when it starts.
        self._ring = [0.0] * LAG_RING
        self._ring_at = 0
        self._samples = 0
        self._trust = (0.0, 0.0, 0.0)
        self._shaped: tuple[str, ...] = ()
        self._prev: tuple[float, float, float] | None = None
        self._x3_pred = 0.0  # x3 predicted for the next sample (constrained members)
        # Dhat_3 of the last sample and its change over it (the NDO-lag term's slope).
        self._d3_last = 0.0
        self._d3_step = 0.0
        self._x3_error_last = 0.0  # the pressure prediction's miss one sample earlier
        self.valve_gain = ValveGainEstimator(self.valve_gain_prior, self.valve_gain_spread_weight)
        self._last: dict[str, float] = dict.fromkeys(self.INTERNALS, 0.0)
        self._last["r_hat"] = self.valve_gain.ratio  # 1 before any sample
        # The compiled step (ehss_fmu.control.kernel) where built and switched on: the
        # same law on the constants of the objects above, its state in one array.
        self._compiled = kernel_enabled()
        self._kview = None
        if self._compiled:
            self._kstate = array("d", bytes(8 * len(KERNEL_STATE)))
            self._kstate[_OUT0 + self.INTERNALS.index("r_hat")] = self._last["r_hat"]
            self._pack_constants()

    def _pack_constants(self) -> None:
        """The kernel's constants (``kernel.KERNEL_CONSTANTS``), taken from the objects."""
        g, model, p = self.gains, self.model, self.model.p
        c = dict.fromkeys(KERNEL_CONSTANTS, 0.0)
        c.update(K=p.K, B=p.B, m=p.m, th1=model.th1, th2=model.th2, b=model.b)
        c.update(p_to_x3=model.p_to_x3, x3_to_p=model.x3_to_p, dp_supply=model.dp_supply)
        c.update(dp_reg=model.dp_reg, h=self.h, sample_delay=float(self.sample_delay))
        c.update(use_nn=float(self.use_nn), use_ndo=float(self.use_ndo))
        c.update(constrained=float(self.constrained), has_gov=float(self.governor is not None))
        c.update(k1=g.k_1, k2=g.k_2, k3=g.k_3, coupling=g.coupling, knee=self.knee)
        c.update(nn_cap=self.nn_gain_cap, lam1=self.lams[0], lam2=self.lams[1], lam3=self.lams[2])
        for i in range(3):
            c[f"rho{i + 1}"] = self.rho[i]
            c[f"scale{i + 1}"] = self.scales[i]
            c[f"w{i + 1}"] = self._publish_scale[i]
            if self.constrained:
                c[f"band{i + 1}_lo"], c[f"band{i + 1}_hi"] = self._band[i]
        c["u_lo"], c["u_hi"] = self.u_range
        c["tau_b"], c["spring"], c["lead"] = self.tau_b, self.spring, self.lead_gain
        c["lead_share"], c["lead_trust"] = self.lead_share, self.lead_trust
        c["move_scale"] = self.move_scale
        c["ndo_lag"], c["vg_prior"] = self.ndo_lag_gain, self.valve_gain_prior
        c["vg_lo"], c["vg_hi"] = self.valve_gain_band
        c["predict_change"] = float(self.predict_change)
        c["ff_reference"] = float(self.ff_reference)
        c["vg_spread"] = self.valve_gain_spread
        c["vg_spread_weight"] = self.valve_gain_spread_weight
        c["miss_margin"] = self.miss_margin
        c["lag_detect"] = self.lag_detect
        c["lag_k1"], c["lag_k2"], c["lag_k3"] = self._lag_k
        c["vg_min"], c["vg_max"] = ValveGainEstimator.RANGE
        if self.use_ndo:
            for i, ndo in enumerate(self.ndos, 1):
                c[f"kappa{i}"], c[f"ndo_decay{i}"], c[f"ndo_h{i}"] = ndo.kappa, ndo._decay, ndo.h
        elif self.constrained:
            assert isinstance(g, NDOANCGains)
            c.update(kappa1=g.kappa_1, kappa2=g.kappa_2, kappa3=g.kappa_3)
        if self.use_nn:
            if len(self.rbf.centres) > MAX_CENTRES:  # pragma: no cover - gains cap it
                raise ValueError(f"the kernel holds at most {MAX_CENTRES} RBF centres")
            c["rbf_k"], c["n_centres"] = self.rbf._k, float(len(self.rbf.centres))
            for j, centre in enumerate(self.rbf.centres):
                c[f"centre{j}"] = centre
            for i, law in enumerate(self.laws, 1):
                c[f"law_den{i}"] = 2.0 * law.a * law.a
                c[f"law_decay{i}"], c[f"law_gain{i}"] = law._decay, law._gain
        for i, filt in enumerate(self.filters, 1):
            c[f"f{i}_p0"], c[f"f{i}_p1"], c[f"f{i}_p2"], c[f"f{i}_p3"] = filt._phi
            c[f"f{i}_g0"], c[f"f{i}_g1"] = filt._gamma
            c[f"f{i}_ramp"] = filt.ramp_gain
        gov = self.governor
        if gov is not None:
            c["gov_k1"], c["gov_k2"], c["gov_k3"] = gov.k
            # The zone's tanh width, as governor.soft_clip computes it.
            c["gov_h"], c["gov_zone"], c["gov_width"] = gov.h, gov.zone, ZONE_REACH * gov.zone
            (c["gy_lo"], c["gy_hi"]), (c["gv_lo"], c["gv_hi"]), (c["gp_lo"], c["gp_hi"]) = (
                self._gov_bands
            )
        for i, m in enumerate(self.maps):
            if isinstance(m, ConstraintMap):
                kind = 1.0 if m.symmetric else 2.0
                values = (kind, m.c_a, m.c_b, m._x_hi, m._x_lo, m._hi, m._lo)
            else:
                values = (0.0, m.c_a, m.c_b, 0.0, 0.0, 0.0, 0.0)
            for field, value in zip(MAP_FIELDS, values, strict=True):
                c[f"map{i}_{field}"] = value
        self._kconst = array("d", [float(c[name]) for name in KERNEL_CONSTANTS])
        self._kview = None

    def _kernel_view(self):
        """(step, constants, state) for ctypes; rebuilt after a copy or unpickling."""
        n_c, n_s = len(KERNEL_CONSTANTS), len(KERNEL_STATE)
        self._kview = (
            step_function(),
            (ctypes.c_double * n_c).from_buffer(self._kconst),
            (ctypes.c_double * n_s).from_buffer(self._kstate),
        )
        return self._kview

    def kernel_parts(self) -> tuple[Any, Any, Any] | None:
        """(law, constants, state): the compiled ``ehss_ctrl_step`` and the ctypes arrays it
        steps on (inputs at ``kernel.IN_Y``, the jet after them, ``out_u`` and the
        internals at ``kernel.OUT_U``), where :meth:`step` is exactly that call (compiled,
        no valve model); else None. For a host that runs the same step itself (the FMI
        shim's compiled step, ehss_fmu/fmi/fast_step.py)."""
        if not self._compiled or self.valve is not None:
            return None
        return self._kview or self._kernel_view()

    def __getstate__(self) -> dict:
        """Picklable and deep-copyable: the ctypes views are rebuilt on the next step."""
        state = self.__dict__.copy()
        state["_kview"] = None
        return state

    def _observe(
        self, x1: float, x2: float, x3: float, f2: float, f3: float, f3_prev: float,
        g_now: float, g_prev: float, ru_app: float,
    ) -> tuple[float, float, float]:  # fmt: skip
        """Update the three NDOs with this sample; returns (Dhat_1, Dhat_2, Dhat_3).

        Each NDO is driven by the nominal model's derivative averaged over the last
        sample (trapezoid), with the command that was applied during it (``ru_app``,
        times r_hat; ``g_now``, ``g_prev`` nominal g_3 at x_3 and the last sample's).
        """
        model = self.model
        prev = self._prev
        if prev is None:
            mean_1 = mean_2 = mean_3 = 0.0
        else:
            mean_1 = 0.5 * (prev[1] + x2)
            mean_2 = 0.5 * (prev[2] + model.f2(prev[0], prev[1]) + x3 + f2)
            mean_3 = 0.5 * (f3_prev + g_prev * ru_app + f3 + g_now * ru_app)
        n = self.ndos
        return n[0].update(x1, mean_1), n[1].update(x2, mean_2), n[2].update(x3, mean_3)

    def _barrier(
        self,
        i: int,
        x_i: float,
        drift: float,
        value: float,
        gain_pos: float,
        gain_neg: float,
        correction: float = 0.0,
        lead: float = 0.0,
        lag: float = 0.0,
        predictor_gap: float = 0.0,
        u_ref: float = 0.0,
        gain_error: float = 0.0,
        uncertainty: float = 0.0,
        margin_hi: float = 0.0,
        margin_lo: float = 0.0,
    ) -> float:
        """``value`` clamped so that x_i one sample after it acts stays inside its band.

        dx_i/dt = drift + gain * value (gain_pos for value >= 0, gain_neg below), Euler
        over h: the next sample keeps b_hi - x_i shrinking by at most the fraction rho_i
        (and likewise towards b_lo), the zero-order-hold barrier condition
        h(x_(k+1)) >= (1 - rho_i) h(x_k) with h = b_hi - x_i and h = x_i - b_lo. While
        the NDO converges after a start its estimate is not yet a prediction: rho_i is
        scaled by 1 - exp(-kappa_i t / 2) (measured on sine, c_p 1.05x: p_L 1.015 c_p at
        t = 5 ms without it, 1.001 c_p with 1 - exp(-kappa_i t), 0.985 c_p with this).
        ``correction`` [unit of x_i] is the last one-sample prediction's error (measured
        minus predicted); it tightens only the side it points to: the next sample's x_i
        is predicted that much further towards that edge (one-sided, so a stale error
        never loosens the barrier). ``lead`` [unit of x_i / s] is a second-order term of
        the prediction, the rate the drift gains over the sample (h/2 d(drift)/dt, times
        curvature (1 + sample_delay): docs/constraints.md, "The pressure barrier's lead"); it
        too tightens only the side it points to (one-sided). The pressure step passes its
        weighted signed share (the lead's one-sample part, ``lead_trust``) in ``drift``
        instead, and only the rest as ``lead``.
        ``lag`` [unit of x_i / s] is what a ramping disturbance adds to the prediction
        beyond the correction while the NDO's estimate lags it (:func:`ndo_lag_gain`);
        one-sided like the others.
        ``predictor_gap`` [unit of x_i / s] is how far the delay predictor's other estimate
        of x_i+ lies (with r g_3 for the command's change, not r_hat g_3; over h); one-sided.
        ``gain_error`` [1] > 0 adds a second clamp: the same condition at rho_i itself (not
        scaled by the NDO's start-up trust, so that it binds only near the band), tightened
        on both sides by ``uncertainty`` [unit of x_i / s], held for every input gain
        within (1 +- gain_error) times the nominal one on the value's change from ``u_ref``
        (the value the drift already holds the gain's error at):
        g value + gain_error g |value - u_ref| within the limit, solved on each side of
        u_ref as u_ref + (v - u_ref) / (1 +- gain_error).
        ``margin_hi`` and ``margin_lo`` [unit of x_i / s, >= 0] tighten the upper and the
        lower side alone (the miss margin).
        """
        # each one-sided
        terms = (correction / self.h, lead, lag, predictor_gap, margin_hi, -margin_lo)
        rate = self.rho[i] * self._trust[i] / self.h
        v_lo, v_hi = self._limits(i, rate, x_i, drift, terms, gain_pos, gain_neg, 0.0)
        if gain_error > 0.0:
            # At the barrier's own rate, not the NDO's start-up trust.
            rate = self.rho[i] / self.h
            w_lo, w_hi = self._limits(i, rate, x_i, drift, terms, gain_pos, gain_neg, uncertainty)
            w_hi = u_ref + (w_hi - u_ref) / (1.0 + (gain_error if w_hi > u_ref else -gain_error))
            w_lo = u_ref + (w_lo - u_ref) / (1.0 + (gain_error if w_lo < u_ref else -gain_error))
            if w_hi < v_hi:
                v_hi = w_hi
            if w_lo > v_lo:
                v_lo = w_lo
        if value > v_hi:
            value = v_hi
        if value < v_lo:
            value = v_lo
        return value

    def _limits(
        self,
        i: int,
        rate: float,
        x_i: float,
        drift: float,
        terms: tuple[float, ...],
        gain_pos: float,
        gain_neg: float,
        uncertainty: float,
    ) -> tuple[float, float]:
        """The barrier's (lower, upper) limits on the value: the rate [1/s] towards each edge
        of band i the Euler step may close, less ``drift``, each one-sided term on the side
        it points to and ``uncertainty`` on both, over the value's gain."""
        lo, hi = self._band[i]
        v_hi = rate * (hi - x_i) - drift - uncertainty
        v_lo = rate * (lo - x_i) - drift + uncertainty
        for term in terms:
            if term > 0.0:
                v_hi -= term
            elif term < 0.0:
                v_lo -= term
        v_hi /= gain_pos if v_hi >= 0.0 else gain_neg
        v_lo /= gain_pos if v_lo >= 0.0 else gain_neg
        return v_lo, v_hi

    def _govern(
        self,
        reference: Jet,
        x1: float,
        x2: float,
        x3: float,
        f2: float,
        D: tuple[float, float, float],
    ) -> Jet:
        """The reference shaped by the governor into what the bounds allow."""
        gov = self.governor
        gov.start(reference, x1, x2, x3 + f2 + D[1])
        y_band, v_band, (p_lo, p_hi) = self._gov_bands
        r0, r1 = reference[0] + gov.d[0], reference[1] + gov.d[1]
        accel = self.model.f2(r0, r1) + D[1]  # the acceleration at x3 = 0 along r
        return gov.step(reference, y_band, v_band, (accel - p_lo, accel + p_hi))

    def _envelope(self, x1: float, accel: float, v_demand: float) -> float:
        """The velocity demand [m/s] limited to what can still stop inside the position
        band: with a the deceleration the pressure band allows at x1 (``accel`` = f_2 + D_2
        [m/s2], the spring's force at x1 included) and d the distance to the band, the
        stopping distance v tau_b + v^2/(2 a) - (K/m) d^2/(2 a) must not exceed d, i.e.

            |v| <= sqrt((a tau_b)^2 + 2 a d + (K/m) d^2) - a tau_b

        (docs/constraints.md, "The braking envelope"). tau_b covers the inner loops'
        reaction: the filter's lag 2 zeta/omega, the pressure step and the sample the
        command waits."""
        y_lo, y_hi = self._band[0]
        x3_lo, x3_hi = self._band[2]
        tau, k_s = self.tau_b, self.spring
        a_up = max(-(accel + x3_lo), 1e-9)  # braking an upward motion: x3 at its lower edge
        a_dn = max(accel + x3_hi, 1e-9)
        d_hi, d_lo = max(y_hi - x1, 0.0), max(x1 - y_lo, 0.0)
        v_hi = stoppable_speed(a_up, d_hi, k_s, tau)
        v_lo = -stoppable_speed(a_dn, d_lo, k_s, tau)
        return v_lo if v_demand < v_lo else (v_hi if v_demand > v_hi else v_demand)

    def step(self, t: float, measurements: Measurements, reference: Jet) -> float:
        """One sample of the backstepping law; returns u [V]."""
        if self.lag_bank:  # the lag mode with nothing declared: the corrected reference
            reference = self._lag_reference(measurements[0], reference)
        if self._compiled:
            fn, const, view = self._kview or self._kernel_view()
            st = self._kstate
            st[_IN_Y], st[_IN_V], st[_IN_P] = measurements
            st[_IN_R0], st[_IN_R1], st[_IN_R2], st[_IN_R3] = reference
            u = fn(const, view)
        else:
            u = self._step_python(measurements, reference)
        valve = self.valve
        if valve is None:
            if not (self._lag_bank_due and self.lag_mode()):
                return u
            valve = self._start_lag_bank()
        # The applied commands the NDO and the predictor read next (valve_spool_input): the
        # kernel's u1, u2, or the Python step's history.
        applied = (self._kstate, _U1, _U2) if self._compiled else (self.u_history, 0, 1)
        banked = self.bank or self.lag_bank
        if banked and valve.observe(measurements[1], self.model.p_to_x3 * measurements[2]):
            if self.valve_input:  # switched: the new model's spool over the last sample
                applied[0][applied[2]] = valve.applied(0)
            if self.lag_bank:  # the next step's gains, for the new acting model
                self._lag_bank_gains(valve)
        u = valve.command(u, *self._valve_range)
        if self.valve_input:
            applied[0][applied[1]] = valve.mean
        if self._ndo_hold:
            self._ndo_hold -= 1
            if not self._ndo_hold:
                self._hold_ndo3(False)
        return u

    def _step_python(self, measurements: Measurements, reference: Jet) -> float:
        """The law in Python (the reference the compiled kernel mirrors)."""
        g = self.gains
        model = self.model
        y, vel, p_L = measurements
        x1, x2, x3 = y, vel, model.p_to_x3 * p_L
        f2 = model.f2(x1, x2)
        f3 = model.f3(x2, x3)
        # How far the pressure's last one-sample prediction (made at every constrained
        # step) missed: the barrier's correction, the model error the NDO lags behind.
        prev = self._prev
        x3_pred_last = self._x3_pred
        x3_error = x3 - x3_pred_last if prev is not None else 0.0
        estimator = self.valve_gain
        estimating = estimator.prior > 0.0
        g_now = g_prev = f3_prev = u_app = 0.0
        if prev is not None and (self.use_ndo or estimating):
            u_app = self.u_history[self.sample_delay]
            g_now = model.g3(x3, u_app)
            g_prev = model.g3(prev[2], u_app)
            f3_prev = model.f3(prev[1], prev[2])
            if estimating:
                # What the model leaves over the sample, and the nominal input term in it.
                q = (x3 - prev[2]) / self.h - 0.5 * (f3_prev + f3)
                estimator.update(q, 0.5 * (g_prev + g_now) * u_app)
        r_hat = estimator.ratio
        # The input gain the law divides by, over the nominal: 1.0 exactly while r_hat lies
        # in the band; outside it the loop's gain ratio (the plant's over r g_3) is about
        # the band's nearer edge.
        lo, hi = self.valve_gain_band
        r = r_hat / clip(r_hat, lo, hi)
        last = self._last
        if self.lag_detect > 0.0:
            # A lag the model lacks (module docstring); latched from 0 only: the lag bank's
            # mode 2 stays.
            if r_hat < self.lag_detect and last["mode"] == 0.0:
                last["mode"] = 1.0
            if last["mode"] != 0.0:
                r = 1.0
        if self.use_ndo:
            D = self._observe(x1, x2, x3, f2, f3, f3_prev, g_now, g_prev, r * u_app)
        else:
            D = (0.0, 0.0, 0.0)
        self._prev = (x1, x2, x3)
        if self.constrained and self._trust != FULL_TRUST:
            # Samples the NDOs have had to converge (they start at 0 with the first sample);
            # 1 - exp(-x) rounds to 1 for good (x >= ~38), after which nothing changes.
            elapsed = self._samples * self.h
            self._samples += 1
            kappas = (g.kappa_1, g.kappa_2, g.kappa_3)
            self._trust = tuple(
                -math.expm1(-kap * elapsed / TRUST_SLOWDOWN) if kap > 0 else 1.0 for kap in kappas
            )
        if self.governor is not None:
            reference = self._govern(reference, x1, x2, x3, f2, D)
        predictor_gap = 0.0
        if self.sample_delay:
            # u reaches the plant one sample late: act on the state and reference at t + h,
            # predicted with the nominal model, the estimates and the u already on its way.
            # Dhat_3 holds the input gain's error (the plant's, estimated by (r_hat - r)
            # g_3 u_app) at the command of the NDO's last sample; below the valve-gain band
            # the change since then acts with r_hat g_3 (docs/constraints.md, "The delay
            # predictor's gain on the command's change"). The pressure barrier keeps the
            # prediction with r g_3 throughout as a one-sided margin (``predictor_gap``): r_hat
            # lags a large swing.
            u_next = self.u_history[0]
            if self.predict_change and u_app != u_next and r_hat < r < 1.0:
                state = (x1, x2, x3)
                u_pred = r * u_next + (r_hat - r) * (u_next - u_app)
                x1, x2, x3 = model.predict(state, u_pred, D, self.h)
                predictor_gap = model.predict(state, r * u_next, D, self.h)[2] - x3
            else:
                x1, x2, x3 = model.predict((x1, x2, x3), r * u_next, D, self.h)
            if self.constrained:
                self._x3_pred = x3
            reference = shift_jet(reference, self.h)
            f2 = model.f2(x1, x2)
            f3 = model.f3(x2, x3)
        x = (x1, x2, x3)
        f = (0.0, f2, f3)
        k = (g.k_1, g.k_2, g.k_3)
        if self._last["mode"] != 0.0:
            k = self._lag_k
        if self.use_nn:
            c_y, c_v, c3 = self.scales
            # Phi'Phi of (x1), (x1, x2), (x1, x2, x3): the prefixes of one product.
            phis = self.rbf.phi_sq_prefixes((x1 / c_y, x2 / c_v, x3 / c3))
        else:
            phis = [0.0, 0.0, 0.0]
        M1 = self.maps[0]
        target = M1.to_s(reference[0])  # s_d, then beta_1, beta_2
        # ds_d/dt, then q2_1, q2_2 (with ff_reference step 1 feeds forward r' itself)
        d_target = 0.0 if self.ff_reference else M1.mu(reference[0]) * reference[1]
        z = [0.0, 0.0, 0.0]
        alpha = [0.0, 0.0, 0.0]
        mus = [0.0, 0.0, 0.0]
        betas, q1s, q2s = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
        filter_in = [0.0, 0.0]  # the filters' inputs: beta_1, and alpha_2 (saturated) in x3
        for i in range(3):
            M = self.maps[i]
            mu = M.mu(x[i])
            z_i = M.to_s(x[i]) - target
            h_i = M.divided_difference(target, z_i)
            # Step 1's feed-forward: r' itself (ff_reference), or ds_d/dt / mu(y), which is
            # r' mu(r) / mu(y) (docs/constraints.md, "Step 1's feed-forward near c_y").
            ff = reference[1] if i == 0 and self.ff_reference else d_target / mu
            a = -f[i] - D[i] + ff - k[i] * h_i * z_i
            if i:  # cancel the coupling from step i - 1
                a -= g.coupling * mus[i - 1] * h_i * z[i - 1] / mu
            if self.use_nn:
                a -= self.laws[i].term(mu, z_i, phis[i], self.nn_gain_cap)
            z[i], mus[i] = z_i, mu
            if i < 2:
                alpha[i] = a
                nxt = self.maps[i + 1]
                a_sat = nxt.saturate(a, self.lams[i], self.knee)
                if self.rho[i]:
                    a_sat = self._barrier(i, x[i], f[i] + D[i], a_sat, 1.0, 1.0)
                if i == 0 and self.tau_b >= 0.0:
                    a_sat = self._envelope(x1, f2 + D[1], a_sat)
                beta = nxt.to_s(a_sat)
                filt = self.filters[i]
                if i == 0:
                    filt.start(beta)
                    q1s[0], q2s[0], filter_in[0] = filt.q1, filt.q2, beta
                else:
                    # Step 2's filter runs on the pressure demand itself (x3), and the
                    # derivative fed forward is that of T^-1(q1), mu(q1) q2: filtered in the
                    # map's coordinates, a demand that the barriers clamp near a tight bound
                    # moves s by steps that ring the loops (docs/constraints.md, "The
                    # pressure demand's filter in x_3").
                    filt.start(a_sat)
                    q1s[1], q2s[1], filter_in[1] = (
                        nxt.to_s(filt.q1),
                        filt.q2 * nxt.mu(filt.q1),
                        a_sat,
                    )
                betas[i] = beta
                target, d_target = beta, q2s[i]
            else:
                alpha[i] = a / (r * model.g3(x3, a))
        if self.constrained:
            u = self.maps[3].saturate(alpha[2], self.lams[2], self.knee)
            # g3 for each sign of u: the barrier's gains and the Euler prediction's.
            g_pos, g_neg = r * model.g3(x3, 1.0), r * model.g3(x3, -1.0)
            if self.rho[2]:
                # While v changes, -th1 v moves x3's drift within the sample: Euler then
                # under-predicts x3+ on the side the change points to (braking: upwards).
                accel = x3 + f2 + D[1]
                lead_full = -self.lead_gain * accel
                lead = lead_full
                one_sample = -self.lead_share * accel  # the lead's share without the delay's
                # The lead's one-sample share is the nominal model's own second-order term:
                # it also loosens the other side (a drift on both), trusted as far as the band
                # is wide against G, the band's share one volt moves x3 in a sample (where
                # it is narrow, the model error the Euler step's bias covers dominates).
                signed = 0.0
                if self.lead_trust > 0.0:
                    signed = one_sample
                    b_lo, b_hi = self._band[2]
                    G = (g_neg / -b_lo if signed > 0.0 else g_pos / b_hi) * self.h
                    q = G / self.lead_trust
                    signed /= 1.0 + q * q
                    lead -= signed
                # Under a delay, x3's move over the last sample (x3 is this sample's
                # prediction, x3_pred_last the last one's) over move_scale, at most 1 (1 with
                # move_scale = 0): it weighs the lead's delay share (insurance for the delay
                # predictor's error in a swing) and the miss margin; a hold keeps its band.
                move = 1.0
                if self.move_scale > 0.0 and self.sample_delay:
                    move = 0.0
                    if prev is not None:
                        move = abs(x3 - x3_pred_last) / self.move_scale
                        if move > 1.0:
                            move = 1.0
                    lead -= (lead_full - one_sample) * (1.0 - move)
                # The NDO's lag behind a ramping disturbance: its slope is Dhat_3's change
                # over the last two samples, limited (minmod) so that an alternating one
                # gives none.
                lag = self.ndo_lag_gain * minmod(D[2] - self._d3_last, self._d3_step)
                drift = f3 + D[2] + signed
                # The input gain's error the NDO has not yet seen (docs/constraints.md, "The
                # input gain's spread"): Dhat_3 holds it at u_app, so each change of the
                # command since then moves x3 by up to gain_error of its nominal effect.
                gain_error = uncertainty = 0.0
                if estimating and self.valve_gain_spread > 0.0 and prev is not None:
                    gain_error = self.valve_gain_spread * estimator.spread_factor
                    if self.sample_delay:  # u_next's change, on its way: over this sample
                        g_next = g_pos if u_next >= 0.0 else g_neg
                        uncertainty = gain_error * abs(g_next * (u_next - u_app))
                # Under a delay, in a swing, the predictor's miss reverses (docs/constraints.md,
                # "The miss margin"): the correction covers a miss that persists, and each
                # edge is held a further miss_margin times the larger of the last two misses
                # that point away from it, weighted by x3's move as the lead's delay share.
                margin_hi = margin_lo = 0.0
                if self.miss_margin > 0.0 and self.sample_delay and prev is not None:
                    last = self._x3_error_last
                    over = max(-last, -x3_error, 0.0)  # measured below predicted: the top
                    under = max(last, x3_error, 0.0)
                    margin_hi = self.miss_margin * over / self.h * move
                    margin_lo = self.miss_margin * under / self.h * move
                # In the lag mode the correction is the minmod of the last two misses: the
                # lag the predictor lacks makes the miss alternate with the command, and a
                # correction that follows it clamps every other sample (a period-2 mode
                # that grows where the band is narrow against g_3 h; docs/design.md).
                correction = x3_error
                if self._last["mode"] != 0.0:
                    correction = minmod(x3_error, self._x3_error_last)
                u = self._barrier(
                    2,
                    x3,
                    drift,
                    u,
                    g_pos,
                    g_neg,
                    correction,
                    lead,
                    lag,
                    predictor_gap / self.h,
                    u_app,
                    gain_error,
                    uncertainty,
                    margin_hi,
                    margin_lo,
                )
                lam_u = self.lams[2]
                u = clip(u, -lam_u * self.maps[3].c_a, lam_u * self.maps[3].c_b)
            if not self.sample_delay:  # u acts now: the barrier's own (Euler) prediction
                self._x3_pred = x3 + self.h * (f3 + D[2] + (g_pos if u >= 0.0 else g_neg) * u)
        else:
            u = clip(alpha[2], self.u_range[0], self.u_range[1])

        # Advance the dynamic parts to the next sample (inputs held).
        if self.use_nn:
            for i in range(3):
                self.laws[i].update(mus[i], z[i], phis[i])
        self.filters[0].update(filter_in[0])
        self.filters[1].update(filter_in[1])
        self.u_history[1] = self.u_history[0]
        self.u_history[0] = u
        at = self._ring_at
        self._ring[at] = u
        self._ring_at = 0 if at + 1 == LAG_RING else at + 1
        if self.constrained:
            self._d3_step = D[2] - self._d3_last
            self._d3_last = D[2]
            self._x3_error_last = x3_error
            gov = self.governor.active if self.governor is not None else (False,) * 3
            lo, hi = self.u_range
            lam_u = self.lams[2]
            needs_u = not lam_u * lo <= alpha[2] <= lam_u * hi
            self._shaped = _SHAPED[(*gov, needs_u)]
        # In place: no dict per step (callers copy the values they keep). z, beta, q are
        # published dimensionless (w = 1 for the maps' coordinates, 1/c for bc and anc).
        w1, w2, w3 = self._publish_scale
        last = self._last
        last["z_1"], last["z_2"], last["z_3"] = w1 * z[0], w2 * z[1], w3 * z[2]
        last["alpha_1"], last["alpha_2"], last["alpha_3"] = alpha
        last["beta_1"], last["beta_2"] = w2 * betas[0], w3 * betas[1]
        last["q1_1"], last["q2_1"] = w2 * q1s[0], w2 * q2s[0]
        last["q1_2"], last["q2_2"] = w3 * q1s[1], w3 * q2s[1]
        last["Dhat_1"], last["Dhat_2"], last["Dhat_3"] = D
        last["r_hat"] = r_hat
        if self.use_nn:
            laws = self.laws
            last["theta_1"], last["theta_2"], last["theta_3"] = (
                laws[0].theta,
                laws[1].theta,
                laws[2].theta,
            )
        return u

    def _lag_reference(self, y: float, reference: Jet) -> Jet:
        """The reference the lag mode tracks with nothing declared (module docstring):
        (r + c r'', r' + c r''', r'', r''') with c adapted on the error y - r [m]."""
        r0, r1, r2, r3 = reference
        self._ff_samples += 1
        if self._ff_samples * self.h > LAG_FF_DELAY:
            h = self.h
            self._ff_r2 += (r2 * r2 - self._ff_r2) * min(1.0, h / LAG_FF_TAU)
            change = LAG_FF_GAIN * h * (y - r0) * r2 / (self._ff_r2 + LAG_FF_FLOOR)
            self._ff_c = clip(self._ff_c - change, *LAG_FF_RANGE)
        c = self._ff_c
        return (r0 + c * r2, r1 + c * r3, r2, r3)

    def _start_lag_bank(self) -> ValveModelBank:
        """The lag bank (module docstring), its models having followed the commands of the
        last LAG_RING samples from rest (exactly the run's, for a latch within them)."""
        bank = lag_bank(self.h, self.model, self.sample_delay)
        if self._compiled:
            at, ring = int(self._kstate[_RING_AT]), self._kstate[_RING0 : _RING0 + LAG_RING]
        else:
            at, ring = self._ring_at, self._ring
        recent = list(ring[at:]) + list(ring[:at])  # oldest first
        for u in recent[:-1]:  # the newest, this step's, the bank takes itself
            bank.follow(u)
        self.valve, self.lag_bank, self.valve_input = bank, True, False
        self._lag_bank_gains(bank)
        self._fit_lag_bank()
        # The step-3 NDO read the lag as a disturbance: forget it, and hold it at 0 while
        # the bank warms up on its fastest model (module docstring).
        self._hold_ndo3(True)
        self._ndo_hold = round(VALVE_BANK_WARMUP / self.h) + 1  # counted down from this step
        if self._compiled:  # the state and its published copy (the kernel keeps a mode != 0)
            self._kstate[_MODE] = self._kstate[_OUT_MODE] = 2.0
        else:
            self._last["mode"] = 2.0
        return bank

    def _fit_lag_bank(self) -> None:
        """The lag bank's part that depends on the bounds (at the latch and on each new
        bound; module docstring): the velocity barrier slowed where the pressure band moves
        v by much of the velocity band in a sample (LAG_RHO2_*), and the bank's switches
        and lead where the pressure band is narrow against what the command does in a
        sample (LAG_BANK_NARROW, LAG_LEAD_*)."""
        rho_1, rho_2, rho_3 = self._rho_free
        (v_lo, v_hi), (x3_lo, x3_hi) = self._band[1], self._band[2]
        x3_band = min(x3_hi, -x3_lo)
        share = x3_band * self.h / min(v_hi, -v_lo)
        slow = max(LAG_RHO2_FLOOR, 1.0 / (1.0 + (share / LAG_RHO2_SHARE) ** 2))
        self.rho = (rho_1, rho_2 * slow, rho_3)
        if self._compiled:  # set_bounds packs all constants after this
            self._kconst[_RHO2] = self.rho[1]
        volt = self.model.g3(0.0, 1.0) * self.h / x3_band  # G [1/V]
        u_lo, u_hi = self._valve_range
        narrow = volt > LAG_BANK_NARROW
        self.valve.max_step = 1 if narrow else 0
        tight_u = narrow and volt * min(u_hi, -u_lo) < LAG_LEAD_RANGE
        self.valve.cap_lead(LAG_LEAD_KR if tight_u else math.inf)

    def _hold_ndo3(self, hold: bool) -> None:
        """Zero the step-3 NDO's estimate and hold it (decay 1), or release it (its own
        decay), in the Python observer and the kernel's state and constants alike."""
        ndo = self.ndos[2]
        if hold:
            self._ndo3_decay, ndo.estimate = ndo._decay, 0.0
        decay = ndo._decay = 1.0 if hold else self._ndo3_decay
        if self._compiled:
            self._kconst[_NDO_DECAY3] = decay
            if hold:
                self._kstate[_EST3] = 0.0

    def _lag_bank_gains(self, bank: ValveModelBank) -> None:
        """The step gains' shares for the lag bank's acting model (LAG_BANK_SHARES)."""
        f_hz = bank.factor * LAG_BANK_HZ  # the acting model [Hz]
        shares = next(values for below, values in LAG_BANK_SHARES if f_hz < below)
        if shares != self._lag_shares:
            g = self.gains
            self._lag_shares = shares
            self._lag_k = tuple(a * k for a, k in zip(shares, (g.k_1, g.k_2, g.k_3), strict=True))
            if self._compiled:
                for index, k in zip(_LAG_K, self._lag_k, strict=True):
                    self._kconst[index] = k

    def lag_bank_model(self) -> float:
        """The lag bank's acting model [Hz] once it has scored its models for
        VALVE_BANK_WARMUP + VALVE_BANK_EDGE_TIME, else 0 (also without the lag bank)."""
        bank = self.valve
        if not self.lag_bank or bank.samples * self.h < VALVE_BANK_WARMUP + VALVE_BANK_EDGE_TIME:
            return 0.0
        return self._lag_model_hz()

    def _lag_model_hz(self) -> float:
        """The lag bank's acting model [Hz]."""
        return self.valve.factor * LAG_BANK_HZ

    def declared_unseen(self, elapsed: float) -> bool:
        """Whether a valve is declared to the lag design and ``elapsed`` [s] into the run
        (at least VALVE_BANK_WARMUP + VALVE_BANK_EDGE_TIME) the lag mode has not latched:
        the plant has answered every command within the sample, as a valve much faster than
        the declared one (or none) would."""
        if self.lag_bank or not (self._lag_bank_due and self.declared_hz > 0.0):
            return False
        return elapsed >= VALVE_BANK_WARMUP + VALVE_BANK_EDGE_TIME and not self.lag_mode()

    def valve_misfit(self) -> float:
        """The acting spool model over the declared valve where it is VALVE_BANK_FAR off
        or further, else 0 (also without a bank or a declared valve): the real valve is
        about that much slower or faster than declared, or more.

        The declared valve's bank: once such models have acted for VALVE_BANK_EDGE_TIME.
        The lag bank: once it reports its acting model (:meth:`lag_bank_model`), its Hz over
        the declared, the factor 2 read on the bank's grid (to within half its 2^(1/4)
        step); its fastest model says nothing against a faster declared valve, its slowest
        nothing against a slower one.
        """
        bank = self.valve
        if self.lag_bank:
            ratio = self.lag_bank_model() / self.declared_hz if self.declared_hz > 0.0 else 0.0
            if ratio <= 0.0 or abs(math.log2(ratio)) < _LAG_FAR:
                return 0.0
            # Its fastest (slowest) model, LAG_BANK_FACTORS ascending, stands for that valve
            # or a faster (slower) one.
            top = bank.active == len(bank.factors) - 1
            return 0.0 if (top and ratio < 1.0) or (bank.active == 0 and ratio > 1.0) else ratio
        if not self.bank or bank.edge_samples * self.h < VALVE_BANK_EDGE_TIME:
            return 0.0
        return bank.factor

    def valve_model(self) -> float:
        """The acting spool model's omega over the declared ``valve_omega`` [1]: the bank's
        0.125-5.7, 1 for the single compensator, the lag bank's acting model over the
        declared valve; 0 without a declared one or before the lag bank acts."""
        if self.valve is None or (self.lag_bank and self.declared_hz <= 0.0):
            return 0.0
        if self.lag_bank:
            return self._lag_model_hz() / self.declared_hz
        return self.valve.factor if self.bank else 1.0

    def lag_mode(self) -> bool:
        """Whether the law has latched its lag mode (module docstring)."""
        if self._compiled:
            return self._kstate[_MODE] != 0.0
        return self._last["mode"] != 0.0

    def shaped(self) -> tuple[str, ...]:
        """Bounds that shaped the last command: the governor's active limits (c_y, c_v,
        c_p) and c_u when the unsaturated command alpha_3 lay beyond lam_u c_u."""
        if self._compiled and self.constrained:
            st = self._kstate
            i = _ACT1
            return _SHAPED[(st[i] != 0.0, st[i + 1] != 0.0, st[i + 2] != 0.0, st[_NEEDS_U] != 0.0)]
        return self._shaped

    def internals(self) -> dict[str, float]:
        """z_i, alpha_i, filter inputs/outputs, NDO estimates, adaptive parameters.

        z_i, beta_i, q1_i [1] and q2_i [1/s] in the map's coordinates (``ndo_anc``) or as
        the state over its bound (``bc``, ``anc``); alpha_i in the units of x_{i+1}
        (m/s, m/s2) and V; Dhat_i in those of dx_i/dt; theta_i in m2/s3, m2/s5, m2/s7.
        The same dict, brought up to date when this is called (after a compiled step, from
        the kernel's state): copy what you keep.
        """
        if self._compiled:  # the kernel's state holds them: copied only when asked
            self._last.update(zip(self.INTERNALS, self._kstate[_OUT0:], strict=True))
        return self._last

    def internal_values(self) -> Sequence[float]:
        """The internals in the order of :attr:`INTERNALS`, a copy (the compiled step's
        straight from its state: no dict per step)."""
        if self._compiled:
            return self._kstate[_OUT0:]
        last = self._last
        return [last[name] for name in self.INTERNALS]
