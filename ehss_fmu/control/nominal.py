"""The controllers' nominal model of the plant, in controller coordinates.

x1 = y, x2 = v, x3 = A p_L / m::

    x1' = x2 + D1,   x2' = x3 + f2 + D2,   x3' = f3 + g3 u + D3
    f2 = -(K x1 + B x2)/m,   f3 = -th1 x2 - th2 x3,
    g3 = b sroot(p_s - p_r - sgn(u) m x3 / A)
    th1 = 4 beta_e A^2/(m V_t),  th2 = 4 beta_e C_t/V_t,  b = 4 beta_e A C_d w k_v/(m V_t sqrt(rho))

D_i lumps what the nominal model misses (estimated by the NDOs of ``ndo_anc``).
:meth:`NominalModel.predict` carries the state one sample ahead: the model-based laws
use it to compensate the Jacobi master's one-sample delay.
"""

from __future__ import annotations

from ..model.hydraulics import flow_gain, orifice_root, pressure_gain
from ..model.params import PlantParams, SolverParams


class NominalModel:
    """The controller's own copy of the plant in controller coordinates."""

    __slots__ = ("b", "dp_reg", "dp_supply", "p", "p_to_x3", "th1", "th2", "x3_to_p")

    def __init__(self, p: PlantParams, dp_reg: float = SolverParams().dp_reg):
        self.p = p
        k_p = pressure_gain(p)
        self.th1 = k_p * p.A**2 / p.m
        self.th2 = k_p * p.C_t
        self.b = k_p * p.A * flow_gain(p) * p.k_v / p.m
        self.dp_reg = dp_reg
        self.p_to_x3 = p.A / p.m
        self.x3_to_p = p.m / p.A
        self.dp_supply = p.p_s - p.p_r

    def f2(self, x1: float, x2: float) -> float:
        """-(K x1 + B x2)/m [m/s2]."""
        return -(self.p.K * x1 + self.p.B * x2) / self.p.m

    def f3(self, x2: float, x3: float) -> float:
        """-th1 x2 - th2 x3 [m/s3]."""
        return -self.th1 * x2 - self.th2 * x3

    def g3(self, x3: float, sign: float) -> float:
        """Input gain b sroot(p_s - p_r - sgn(u) p_L) [m/(s3 V)] for a command of ``sign``."""
        p_L = self.x3_to_p * x3
        direction = 1.0 if sign >= 0.0 else -1.0
        return self.b * orifice_root(p_L, direction, self.dp_supply, self.dp_reg)

    def derivatives(
        self, x1: float, x2: float, x3: float, u: float, D: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """(x1', x2', x3') of the nominal model plus the disturbance estimates ``D``."""
        return (
            x2 + D[0],
            x3 + self.f2(x1, x2) + D[1],
            self.f3(x2, x3) + self.g3(x3, u) * u + D[2],
        )

    def predict(
        self,
        x: tuple[float, float, float],
        u: float,
        D: tuple[float, float, float],
        h: float,
        substeps: int = 4,
    ) -> tuple[float, float, float]:
        """State after ``h`` [s] with ``u`` [V] held (Heun substeps; compensates the delay).

        The same arithmetic as :meth:`derivatives`, inlined (the controllers' hot path).
        """
        x1, x2, x3 = x
        D1, D2, D3 = D
        dt = h / substeps
        half = 0.5 * dt
        p = self.p
        K, B, m = p.K, p.B, p.m
        th1, th2, b = self.th1, self.th2, self.b
        to_p, dp_supply, dp_reg = self.x3_to_p, self.dp_supply, self.dp_reg
        direction = 1.0 if u >= 0.0 else -1.0  # u is held: one metering edge throughout
        for _ in range(substeps):
            a1 = x2 + D1
            a2 = x3 + -(K * x1 + B * x2) / m + D2
            g = b * orifice_root(to_p * x3, direction, dp_supply, dp_reg)
            a3 = -th1 * x2 - th2 * x3 + g * u + D3
            y1, y2, y3 = x1 + dt * a1, x2 + dt * a2, x3 + dt * a3
            b1 = y2 + D1
            b2 = y3 + -(K * y1 + B * y2) / m + D2
            g = b * orifice_root(to_p * y3, direction, dp_supply, dp_reg)
            b3 = -th1 * y2 - th2 * y3 + g * u + D3
            x1 += half * (a1 + b1)
            x2 += half * (a2 + b2)
            x3 += half * (a3 + b3)
        return x1, x2, x3


def input_gain_ratio(plant: PlantParams, nominal: PlantParams | None = None) -> float:
    """r [1]: the plant's dx_3/du at p_L = 0 over the nominal model's, in the controller's
    units (x_3 is the measured p_L times the nominal A/m): what the valve-gain estimate
    r_hat of ``ndo_anc`` estimates.

    Parameters
    ----------
    plant : PlantParams
        The true plant's parameters.
    nominal : PlantParams, optional
        The controller's nominal copy (default: the nominal parameters).
    """
    true, model = NominalModel(plant), NominalModel(nominal or PlantParams())
    return true.g3(0.0, 1.0) / model.g3(0.0, 1.0) * model.p_to_x3 / true.p_to_x3
