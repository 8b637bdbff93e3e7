"""The rig's sensors: measured position and load pressure from the true ones.

One implementation for the plant FMU (outputs ``y_m``, ``p_L_m``) and the in-process
loop (:func:`ehss_fmu.loop.simulate` with ``sensors``)::

    y_m   = q(y   + sigma_y n_y, q_y)
    p_L_m = q(p_L + sigma_p n_p, q_p),      q(x, r) = r floor(x / r + 1/2)  (r > 0)

n_y, n_p ~ N(0, 1) are drawn as one pair per communication point (also when only one
of sigma_y, sigma_p is on, so either sequence depends on the seed alone) from a
Mersenne Twister seeded with ``seed`` (Python's :class:`random.Random`, Box-Muller
``gauss``): the same seed gives the same sequence wherever libm's log/cos/sqrt agree, :meth:`reset`
restarts it, and the generator's state is part of the object (a deep copy, as the FMU
state takes, carries it). With every field 0 no number is drawn: y_m = y, p_L_m = p_L.
"""

from __future__ import annotations

import math
import random

from .params import SensorParams


def quantise(x: float, resolution: float) -> float:
    """``x`` rounded to the nearest multiple of ``resolution`` (0: ``x`` unchanged)."""
    if resolution <= 0.0:
        return x
    return resolution * math.floor(x / resolution + 0.5)


class Sensors:
    """Position and pressure sensors with seeded noise and quantisation.

    Parameters
    ----------
    params : SensorParams
        Noise standard deviations [m, Pa], resolutions [m, Pa] and the seed.
    """

    def __init__(self, params: SensorParams | None = None):
        self.params = params or SensorParams()
        self.params.validate()
        p = self.params
        self._noisy = p.noise_y > 0.0 or p.noise_p > 0.0
        self.reset()

    @property
    def noisy(self) -> bool:
        """True if a sample adds noise (a noise standard deviation is > 0)."""
        return self._noisy

    def reset(self) -> None:
        """Restart the noise sequence from the seed."""
        self.rng = random.Random(self.params.seed)

    def measure(self, y: float, p_L: float) -> tuple[float, float]:
        """(y_m [m], p_L_m [Pa]) of the true ``y`` [m], ``p_L`` [Pa]: one sample."""
        p = self.params
        if self._noisy:
            gauss = self.rng.gauss
            n_y = gauss(0.0, 1.0)
            n_p = gauss(0.0, 1.0)
            y = y + p.noise_y * n_y
            p_L = p_L + p.noise_p * n_p
        return quantise(y, p.resolution_y), quantise(p_L, p.resolution_p)
