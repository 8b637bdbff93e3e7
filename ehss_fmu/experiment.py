"""The default experiment and the sampling orders, defined once for every layer.

The FMUs' DefaultExperiment, the SSD's DefaultExperiment (with the OSP step size), the
in-process loop, the master's fallback and the command line all read these values.
"""

from __future__ import annotations

START_TIME = 0.0  #: [s]
STOP_TIME = 2.0  #: [s]
STEP_SIZE = 1e-3  #: communication step [s] (1 kHz)
STEADY_FROM = 0.5  #: start of the steady part the indices are judged on [s]

#: Sampling orders: ``jacobi`` (every input from the outputs at t_k, then every FMU
#: steps; the controller's command reaches the plant one sample later) and
#: ``gauss_seidel`` (controller first, then plant: no delay).
ORDERS = ("jacobi", "gauss_seidel")


def check_order(order: str) -> str:
    """``order`` if it is one of :data:`ORDERS`, else ``ValueError`` naming the allowed."""
    if order not in ORDERS:
        raise ValueError(f"order = {order!r} is unknown; allowed: {', '.join(ORDERS)}")
    return order


def sample_delay(order: str) -> int:
    """Samples between a controller's command and its application under ``order``."""
    return 1 if check_order(order) == "jacobi" else 0
