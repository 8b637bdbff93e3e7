"""Control: the controllers (backstepping family, SMC, PID), their blocks and gains.

``make_controller(name, ...)`` builds any of them with validated parameters; each has
``reset()`` and ``step(t, measurements, reference) -> u`` (:mod:`.base`).
"""

from .factory import default_gains, make_controller

__all__ = ["default_gains", "make_controller"]
