"""Reference governor: the reference shaped into the set the bounds allow (docs/constraints.md).

The governor is a triple integrator r''' = j started on the plant's state (position,
velocity, acceleration) that tracks the reference jet (y_d, y_d', y_d'', y_d''') through
three nested saturated loops, one per bound::

    y*    = sigma(y_d)
    v_cmd = clip(y*' + k_1 (y* - r),                            v_lo', v_hi')
    a_cmd = clip(dv_cmd/dt [v unsaturated] + k_2 (v_cmd - r'), a_lo, a_hi)
    j     =      da_cmd/dt [a unsaturated] + k_3 (a_cmd - r'')
    v_hi' = min(v_hi, sqrt(2 a_dec d + (K/m) d^2)), d = y_hi - r   (likewise v_lo' towards y_lo)

with the feed-forward derivatives dv_cmd/dt = y*'' + k_1 (y*' - r') and
da_cmd/dt = y*''' + k_1 (y*'' - r'') + k_2 (dv_cmd/dt - r'') while nothing saturates.
sigma is the position clip into [y_lo, y_hi] made smooth (:func:`soft_clip`): the
identity short of a zone of width zone |e| inside each edge e, and in the zone

    sigma(x) = a + w tanh((x - a) / w),   a = (1 - zone) e,  w = 0.95 zone e
                                                          (towards y_hi; mirrored at y_lo)

so that y* stays short of the edge by 0.05 zone |e|. The feed-forward is the chain rule's,
y*' = sigma' y_d', y*'' = sigma'' y_d'^2 + sigma' y_d'', y*''' = sigma''' y_d'^3 +
3 sigma'' y_d' y_d'' + sigma' y_d''': y*' and y*'' are continuous where the reference leaves
the band and re-enters it (sigma is C2 at the zone's start; y*''' steps there by
-2 y_d'^3 / w^2, a step of the jerk the governor holds over a sample anyway). A
hard clip (zone = 0) switches the feed-forward from y_d' to 0 and back: the velocity
command jumps by y_d' at the re-entry, and the pressure pulse that follows overshoots a
tight c_p (docs/constraints.md, "The governor's soft clip").
On a feasible reference started on the plant's state the loops are silent and r = y_d
(to the cubic's truncation error per sample, corrected by the feedback); where a bound
would be crossed, r follows the feasible part: position clipped into its band, velocity
limited to what the available deceleration a_dec can stop before the position bound (the
viability envelope), acceleration limited to what the pressure bound allows. The jerk is
held over a sample. The governor's state is the deviation d = r - y_d (three
derivatives), advanced as a cubic with d''' = j - y_d''' held: a silent governor then
has d''' linear in d, and d = 0 stays exactly 0 (integrating r itself would add the
cubic's truncation error of y_d at every sample).
"""

from __future__ import annotations

import math

from .base import Jet


def stoppable_speed(a: float, d: float, spring: float, tau: float = 0.0) -> float:
    """The largest speed [m/s] that can still stop within the distance ``d`` [m].

    With the deceleration ``a`` [m/s2] available at the current position, the spring's
    share ``spring`` = K/m [1/s2] growing over the distance, and braking that starts after
    the reaction time ``tau`` [s]: v tau + (v^2 - spring d^2) / (2 a) <= d, i.e.

        v = sqrt(max((a tau)^2 + 2 a d + spring d^2, 0)) - a tau

    (the spring's credit is counted over the whole d, also the part covered while
    reacting: slightly optimistic by about spring d tau / 2). Used by the governor's
    envelope (tau = 0) and by the law's braking envelope on alpha_1 (tau = tau_b).
    """
    b = a * tau
    return math.sqrt(max(b * b + 2.0 * a * d + spring * d * d, 0.0)) - b


#: The share of the smooth zone that sigma's tanh reaches: y* stays short of the edge e by
#: (1 - ZONE_REACH) zone e.
ZONE_REACH = 0.95


def soft_clip(
    ref: Jet, lo: float, hi: float, zone: float
) -> tuple[float, float, float, float, bool]:
    """The reference jet's position clipped smoothly into [lo, hi] (module docstring).

    Parameters
    ----------
    ref : Jet
        (y_d [m], y_d' [m/s], y_d'' [m/s2], y_d''' [m/s3]).
    lo, hi : float
        The band's edges [m], lo < 0 < hi.
    zone : float
        The smooth zone's width as a share of each edge's distance from 0 (0: a hard
        clip, whose feed-forward is 0 outside the band).

    Returns
    -------
    tuple
        (y* [m], y*' [m/s], y*'' [m/s2], y*''' [m/s3]) and whether sigma is the identity
        at y_d (inside the band for the hard clip, short of both zones otherwise).
    """
    yd, yd1, yd2, yd3 = ref
    if zone <= 0.0:
        if lo <= yd <= hi:
            return yd, yd1, yd2, yd3, True
        return (hi if yd > hi else lo), 0.0, 0.0, 0.0, False
    if yd > hi - zone * hi:
        edge, sign = hi, 1.0
    elif yd < lo - zone * lo:
        edge, sign = -lo, -1.0
    else:
        return yd, yd1, yd2, yd3, True
    # In the zone's coordinates: x = sign y_d > a, t = tanh((x - a) / w); w is 0.95 of
    # the zone, so that y* stays short of the edge by a twentieth of it (the governed r may
    # overshoot y* by a little, and the braking envelope's speed is 0 at the edge).
    a = edge - zone * edge
    w = ZONE_REACH * zone * edge
    t = math.tanh((sign * yd - a) / w)
    s1 = 1.0 - t * t  # sigma'
    s2 = -2.0 * t * s1 / w  # sigma''
    s3 = (4.0 * t * t - 2.0 * s1) * s1 / (w * w)  # sigma'''
    x1, x2, x3 = sign * yd1, sign * yd2, sign * yd3
    y_star = a + w * t
    v = s1 * x1
    acc = s2 * x1 * x1 + s1 * x2
    jerk = s3 * x1 * x1 * x1 + 3.0 * s2 * x1 * x2 + s1 * x3
    return sign * y_star, sign * v, sign * acc, sign * jerk, False


#: Names of the limits the governor reports, in the order of the bounds they protect.
LIMITS = ("c_y", "c_v", "c_p")


class ReferenceGovernor:
    """Nested saturated tracking of a reference jet inside state limits.

    Parameters
    ----------
    k : tuple of float
        Gains (k_1, k_2, k_3) [1/s] of the position, velocity and acceleration loops;
        k_3 h < 1 keeps the sampled innermost loop monotone.
    h : float
        Sample period [s].
    spring : float
        K/m [1/s2] of the nominal model: the spring's share of the braking force grows
        towards a position bound (the viability envelope counts it).
    zone : float
        The position clip's smooth zone, a share of each edge (:func:`soft_clip`; 0: a
        hard clip).
    """

    __slots__ = ("active", "d", "h", "k", "r", "spring", "started", "zone")

    def __init__(
        self, k: tuple[float, float, float], h: float, spring: float = 0.0, zone: float = 0.0
    ):
        self.k = k
        self.h = h
        self.spring = spring
        self.zone = zone
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next :meth:`step` starts on the plant."""
        self.r = (0.0, 0.0, 0.0)
        self.d = (0.0, 0.0, 0.0)
        self.started = False
        self.active: tuple[bool, bool, bool] = (False, False, False)

    def start(self, ref: Jet, position: float, velocity: float, acceleration: float) -> None:
        """Start on the plant's state [m, m/s, m/s2] (``ref`` the reference jet then)."""
        if not self.started:
            self.d = (position - ref[0], velocity - ref[1], acceleration - ref[2])
            self.started = True

    def step(
        self,
        ref: Jet,
        y_band: tuple[float, float],
        v_band: tuple[float, float],
        a_band: tuple[float, float],
    ) -> Jet:
        """The governed jet at this sample, then advance one sample.

        Parameters
        ----------
        ref : Jet
            The reference jet (m, m/s, m/s2, m/s3) at this sample.
        y_band, v_band, a_band : tuple of float
            (lower, upper) limits of position [m], velocity [m/s], acceleration [m/s2].

        Returns
        -------
        Jet
            (r, r', r'', r''') at this sample; ``active`` says which bounds shaped it
            (c_y: its band or the clip's smooth zone; c_v: its band; c_p: the
            acceleration limit or the braking envelope, both set by the pressure bound).
        """
        k1, k2, k3 = self.k
        d0, d1, d2 = self.d
        r0, r1, r2 = ref[0] + d0, ref[1] + d1, ref[2] + d2
        self.r = (r0, r1, r2)
        y_lo, y_hi = y_band
        y_star, v_ff, dv_ff, ddv_ff, inside = soft_clip(ref, y_lo, y_hi, self.zone)
        a_lo, a_hi = a_band
        # Viability: a velocity the available deceleration can stop before the bound.
        # The spring's force grows towards either bound: over a distance d the braking
        # work is a d + spring d^2 / 2 (a the acceleration available here).
        d_hi, d_lo = max(y_hi - r0, 0.0), max(r0 - y_lo, 0.0)
        k_s = self.spring
        v_hi = min(v_band[1], stoppable_speed(-a_lo, d_hi, k_s))
        v_lo = max(v_band[0], -stoppable_speed(a_hi, d_lo, k_s))
        v_cmd = v_ff + k1 * (y_star - r0)
        dv_cmd = dv_ff + k1 * (v_ff - r1)
        ddv_cmd = ddv_ff + k1 * (dv_ff - r2)
        v_sat = not v_lo <= v_cmd <= v_hi
        if v_sat:
            v_cmd = v_hi if v_cmd > v_hi else v_lo
            dv_cmd = ddv_cmd = 0.0
        a_cmd = dv_cmd + k2 * (v_cmd - r1)
        da_cmd = ddv_cmd + k2 * (dv_cmd - r2)
        a_sat = not a_lo <= a_cmd <= a_hi
        if a_sat:
            a_cmd = a_hi if a_cmd > a_hi else a_lo
            da_cmd = 0.0
        j = da_cmd + k3 * (a_cmd - r2)
        # A velocity cut by the braking envelope is the pressure bound's doing, not c_v's.
        v_band_binds = v_sat and v_cmd in v_band
        self.active = (not inside, v_band_binds, a_sat or (v_sat and not v_band_binds))
        h = self.h
        dj = j - ref[3]
        self.d = (
            d0 + h * (d1 + h * (d2 / 2.0 + h * dj / 6.0)),
            d1 + h * (d2 + h * dj / 2.0),
            d2 + h * dj,
        )
        return (r0, r1, r2, j)
