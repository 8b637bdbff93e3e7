"""The paper's performance indices and the constraint / control-effort figures.

With e = y - y_d: Me = max|e|, mu_e = mean|e|, sigma_e = sqrt(mean((|e| - mu_e)^2)).
Constraint margin: max_t |x_i(t)| / c_i for x = (y, v, p_L, u) (< 1 means inside).
Control effort: RMS of u and RMS of du/dt (backward differences).
Limit cycle: RMS of x's second difference over max|x| (a swing from sample to sample).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Indices:
    """Tracking indices [m]."""

    Me: float
    mu_e: float
    sigma_e: float

    def as_dict(self) -> dict[str, float]:
        """{'Me': ..., 'mu_e': ..., 'sigma_e': ...}."""
        return asdict(self)


def tracking_indices(t: np.ndarray, e: np.ndarray, t_from: float = 0.0) -> Indices:
    """Me, mu_e, sigma_e of the error ``e`` [m] over samples with ``t >= t_from`` [s]."""
    t = np.asarray(t, dtype=float)
    a = np.abs(np.asarray(e, dtype=float))[t >= t_from - 1e-12]
    if a.size == 0:
        raise ValueError(
            f"no samples with t >= {t_from} s (run ends at {t[-1] if t.size else 0} s)"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError("tracking error contains non-finite values")
    mu = float(a.mean())
    return Indices(Me=float(a.max()), mu_e=mu, sigma_e=float(np.sqrt(np.mean((a - mu) ** 2))))


def constraint_margins(
    y: np.ndarray, v: np.ndarray, p_L: np.ndarray, u: np.ndarray, bounds: tuple[float, ...]
) -> dict[str, float]:
    """max|x|/c for y, v, p_L and u with ``bounds = (c_y, c_v, c_p, c_u)``."""
    return {
        name: float(np.max(np.abs(x)) / c)
        for name, x, c in zip(("y", "v", "p_L", "u"), (y, v, p_L, u), bounds, strict=True)
    }


def control_effort(t: np.ndarray, u: np.ndarray) -> dict[str, float]:
    """RMS of u [V] and of du/dt [V/s]."""
    u = np.asarray(u, dtype=float)
    du = np.diff(u) / np.diff(np.asarray(t, dtype=float)) if u.size > 1 else np.zeros(1)
    return {"u_rms": float(np.sqrt(np.mean(u**2))), "du_rms": float(np.sqrt(np.mean(du**2)))}


def limit_cycle_index(x: np.ndarray) -> float:
    """RMS of the second difference x_(k+1) - 2 x_k + x_(k-1) over max|x| [1].

    A signal sampled well above its bandwidth scores about 0 (a sine of n samples per
    period: (2 pi / n)^2 / sqrt(2)); a swing of the sampled loop at or near the sample
    rate scores about 1 or more (+1, -1, +1, ...: 4). On the +-10 % plants 0-299 with the
    paper's disturbances, NDO-ANC's p_L scored <= 0.041 (t >= 0.3 s of 0.6 s, every
    reference and order) except on the plants whose pressure loop limit-cycled before the
    valve-gain band, 0.05-3.5; with it, <= 0.05 on all 1000 plants (docs/constraints.md).
    """
    x = np.asarray(x, dtype=float)
    if x.size < 3:
        raise ValueError(f"a limit-cycle index needs >= 3 samples, got {x.size}")
    peak = float(np.max(np.abs(x)))
    if not np.isfinite(peak):
        raise ValueError("the signal contains non-finite values")
    if peak == 0.0:
        return 0.0
    return float(np.sqrt(np.mean(np.diff(x, 2) ** 2)) / peak)
