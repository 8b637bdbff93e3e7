"""In-process closed loop: plant + controller + reference, sampled like the FMU master.

Sampling semantics (the same as :mod:`ehss_fmu.master`, libcosim and fmpy's SSP runner)
at communication points t_k = t_0 + k h:

* ``jacobi`` (default): at t_k the controller samples the plant outputs x_k and computes
  u_k; the plant integrates [t_k, t_k+1] with the controller output *of the previous
  step*, u_{k-1} (u_{-1} = 0). The controller's output reaches the plant one step later.
* ``gauss_seidel``: the controller steps first; the plant integrates [t_k, t_k+1] with
  u_k (no delay).

Recorded at t_k: the plant state x_k, the reference y_d(t_k), the command applied on
[t_k, t_k+1] (``u``) and the controller's internals from its step at t_k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controllers import Controller, make_controller
from .metrics import Indices, constraint_margins, control_effort, tracking_indices
from .params import Bounds, InitialState, PlantParams
from .plant import Plant, PlantModel
from .references import make_reference

ORDERS = ("jacobi", "gauss_seidel")


@dataclass
class SimulationResult:
    """Time series of one closed-loop run (SI units)."""

    t: np.ndarray
    y: np.ndarray
    v: np.ndarray
    p_L: np.ndarray
    u: np.ndarray
    y_d: np.ndarray
    dy_d: np.ndarray
    internals: dict[str, np.ndarray] = field(default_factory=dict)
    bounds: tuple[float, float, float, float] = Bounds().as_tuple()
    error: str | None = None

    @property
    def e(self) -> np.ndarray:
        """Tracking error y - y_d [m]."""
        return self.y - self.y_d

    def indices(self, t_from: float = 0.0) -> Indices:
        """Me, mu_e, sigma_e over t >= t_from [s]."""
        return tracking_indices(self.t, self.e, t_from)

    def margins(self) -> dict[str, float]:
        """max|x|/c for y, v, p_L, u."""
        return constraint_margins(self.y, self.v, self.p_L, self.u, self.bounds)

    def effort(self) -> dict[str, float]:
        """RMS of u and du/dt."""
        return control_effort(self.t, self.u)

    def violated(self) -> bool:
        """True if any of y, v, p_L, u reached or left its bound."""
        return any(m >= 1.0 for m in self.margins().values())


def simulate(
    controller: Controller | str = "ndo_anc",
    reference: Any = "sine",
    t_end: float = 2.0,
    h: float = 1e-3,
    plant: PlantModel | None = None,
    initial: InitialState | None = None,
    order: str = "jacobi",
    nominal: PlantParams | None = None,
    bounds: Bounds | None = None,
    start_on_reference: bool = True,
) -> SimulationResult:
    """Run the sampled closed loop from t = 0 to ``t_end`` [s] with period ``h`` [s].

    Parameters
    ----------
    controller : Controller or str
        A controller instance, or an algorithm name (built with its tuned gains and
        ``nominal``/``bounds``).
    reference : callable or str
        A reference signal (t -> jet) or the name of a built-in one.
    plant : PlantModel, optional
        Truth plant (default: nominal parameters, no disturbance).
    initial : InitialState, optional
        Initial plant state; by default the plant starts at rest at y_d(0)
        (``start_on_reference``).
    order : {'jacobi', 'gauss_seidel'}
        Sampling order (module docstring).

    A run whose plant state stops being finite ends early; ``error`` then says why and
    the series hold the samples up to that point.
    """
    if order not in ORDERS:
        raise ValueError(f"order = {order!r} is unknown; allowed: {', '.join(ORDERS)}")
    if not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end = {t_end!r} s must be positive and finite")
    ref = make_reference(reference) if isinstance(reference, str) else reference
    bounds = bounds or Bounds()
    if isinstance(controller, str):
        controller = make_controller(
            controller, nominal=nominal, bounds=bounds, h=h, sample_delay=int(order == "jacobi")
        )
    if initial is None:
        initial = InitialState(y_0=ref(0.0)[0]) if start_on_reference else InitialState()
    plant_block = Plant(plant or PlantModel(), initial)
    controller.reset()
    n = round(t_end / h)
    names = controller.INTERNALS
    t_arr = np.arange(n + 1) * h
    out = np.full((n + 1, 6), np.nan)
    internals = np.full((n + 1, len(names)), np.nan)
    u_prev = 0.0
    error = None
    k_done = n
    for k in range(n + 1):
        t = t_arr[k]
        x = plant_block.state
        r = ref(t)
        u_k = controller.step(t, x, r)
        u_apply = u_prev if order == "jacobi" else u_k
        out[k] = (x[0], x[1], x[2], u_apply, r[0], r[1])
        if names:
            d = controller.internals()
            internals[k] = [d[name] for name in names]
        u_prev = u_k
        if k == n:
            break
        try:
            plant_block.step(t, h, u_apply)
        except FloatingPointError as exc:
            error = str(exc)
            k_done = k
            break
    sl = slice(0, k_done + 1)
    return SimulationResult(
        t=t_arr[sl],
        y=out[sl, 0],
        v=out[sl, 1],
        p_L=out[sl, 2],
        u=out[sl, 3],
        y_d=out[sl, 4],
        dy_d=out[sl, 5],
        internals={name: internals[sl, i] for i, name in enumerate(names)},
        bounds=bounds.as_tuple(),
        error=error,
    )


#: The constraint stress scenario: tight velocity bound, plant started off the reference.
STRESS_BOUNDS = Bounds(c_v=0.5)
STRESS_REFERENCE = "quasi_sine"
STRESS_OFFSET = 0.005


def constraint_stress(algorithm: str, t_end: float = 1.0, gains: Any = None) -> SimulationResult:
    """``quasi_sine`` with c_v = 0.5 m/s (its peak demand is 0.31 m/s), the plant started
    5 mm below y_d(0), disturbances on: the start-up pushes every state towards its bound.
    """
    from .params import PAPER_DISTURBANCE

    ref = make_reference(STRESS_REFERENCE)
    return simulate(
        make_controller(algorithm, gains, bounds=STRESS_BOUNDS),
        ref,
        t_end,
        plant=PlantModel(disturbance=PAPER_DISTURBANCE),
        initial=InitialState(y_0=ref(0.0)[0] - STRESS_OFFSET),
        bounds=STRESS_BOUNDS,
    )
