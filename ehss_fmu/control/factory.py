"""Controllers by name: validated parameters in, a ready :class:`Controller` out."""

from __future__ import annotations

import math
from typing import Any

from ..experiment import STEP_SIZE
from ..model.params import PlantParams
from .backstepping import Backstepping
from .base import Controller
from .estimator import EstimatedVelocity
from .excitation import Excitation
from .gains import EXCITE, GAINS, Bounds, ControllerConfig, EstimatorGains
from .pid import PID
from .smc import SlidingMode

#: The parts of the backstepping law each algorithm of the family switches on.
BACKSTEPPING_PARTS: dict[str, tuple[str, ...]] = {
    "bc": (),
    "anc": ("nn",),
    "ndo_anc": ("nn", "ndo", "constraints"),
}


def default_gains(algorithm: str) -> Any:
    """The tuned default gains of ``algorithm``."""
    if algorithm not in GAINS:
        raise ValueError(f"algorithm = {algorithm!r} is unknown; allowed: {', '.join(GAINS)}")
    return GAINS[algorithm]()


def make_controller(
    algorithm: str,
    gains: Any = None,
    nominal: PlantParams | None = None,
    bounds: Bounds | None = None,
    h: float = STEP_SIZE,
    sample_delay: int = 1,
    velocity_source: str = "measured",
    estimator: EstimatorGains | None = None,
) -> Controller:
    """Build a controller by name with validated parameters.

    Parameters
    ----------
    algorithm : str
        One of ``ndo_anc``, ``anc``, ``bc``, ``smc``, ``pid``, or ``excite`` (the
        identification experiment, :mod:`.excitation`).
    gains : dataclass, optional
        That algorithm's gains (default: its tuned defaults).
    nominal : PlantParams, optional
        The controller's nominal plant copy (default: the default plant).
    bounds : Bounds, optional
        State/input bounds.
    h : float
        Sample period [s].
    sample_delay : int
        1 for a Jacobi master (u reaches the plant one sample later), 0 for Gauss-Seidel.
    velocity_source : str
        ``measured`` (the law reads v) or ``estimated`` (the law gets v_hat from the
        observer of :mod:`.estimator` on y and p_L; the measured v is ignored).
    estimator : EstimatorGains, optional
        The observer's parameters (default: the tuned ones); used when ``estimated``.
    """
    ControllerConfig(
        algorithm=algorithm, sample_delay=sample_delay, velocity_source=velocity_source
    ).validate()
    gains = default_gains(algorithm) if gains is None else gains
    if type(gains) is not GAINS[algorithm]:
        raise ValueError(
            f"gains for algorithm {algorithm!r} must be {GAINS[algorithm].__name__}, "
            f"got {type(gains).__name__}"
        )
    gains.validate(prefix=algorithm + ".")
    nominal = nominal or PlantParams()
    nominal.validate(prefix="nominal.")
    bounds = bounds or Bounds()
    bounds.validate()
    if not (h > 0.0 and math.isfinite(h)):
        raise ValueError(f"sample period h = {h!r} s must be positive and finite")
    estimator = estimator or EstimatorGains()
    if type(estimator) is not EstimatorGains:
        raise ValueError(f"estimator must be EstimatorGains, got {type(estimator).__name__}")
    estimator.validate(prefix="estimator.")
    law = _law(algorithm, gains, nominal, bounds, h, sample_delay)
    if velocity_source == "estimated":
        return EstimatedVelocity(law, estimator, nominal, h)
    return law


def _law(
    algorithm: str, gains: Any, nominal: PlantParams, bounds: Bounds, h: float, sample_delay: int
) -> Controller:
    """The control law ``algorithm`` from validated parameters."""
    if algorithm in BACKSTEPPING_PARTS:
        parts = BACKSTEPPING_PARTS[algorithm]
        return Backstepping(
            gains,
            nominal,
            bounds,
            h,
            sample_delay,
            nn="nn" in parts,
            ndo="ndo" in parts,
            constrained="constraints" in parts,
            name=algorithm,
        )
    if algorithm == "smc":
        return SlidingMode(gains, nominal, bounds, h, sample_delay)
    if algorithm == EXCITE:
        return Excitation(gains, bounds, h)
    return PID(gains, bounds, h)
