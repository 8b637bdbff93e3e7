"""Identification of the plant from a logged experiment (``ehss identify``).

The data: a CSV log of the machine at its sample rate, columns ``time`` [s], ``u`` [V],
``y`` [m], ``p_L`` [Pa] (``v`` [m/s] optional), as a real rig logs it or as the plant
FMU's run writes it (``ehss excite --plant``). The parameters the user knows come from
``--set`` and ``--known``; A and p_s are required.

The model is the plant's own (:mod:`ehss_fmu.model.plant`: the same right-hand side and
integrator) with the lumped parameters the data can identify fitted:

- mechanics: m, B, K, the Coulomb friction F_c (over the tanh scale v_s) and a constant
  load F_d0;
- pressure: beta_e (with V_t known or at its default: the data fix the ratio
  beta_e / V_t, reported), the leakage C_t and a constant flow Q_d0;
- the valve: the flow gain through k_v (with C_d, w, rho known or at their defaults: the
  data fix C_d w k_v / sqrt(rho)), the spool's omega_v and zeta_v.

Fit: simulation error, by multiple shooting. The log is cut into segments of
``segment`` seconds; each segment is simulated from its own initial state (y, v, p_L),
free parameters started at the measured y and p_L and the smoothed derivative of y (a
measured start would carry its noise and quantisation through the whole segment), the
spool at the state the logged command drives it to (the spool's equation is linear and
independent of the cylinder), and the first ``burn_in`` of each segment left out of the
residual. The residual is
(y_sim - y) / s_y and (p_sim - p_L) / s_p over all segments, with s_y, s_p each channel's
residual RMS (a first pass with a fixed scale finds them). scipy's ``least_squares``
(trust region reflective, bounds: the parameters that cannot be negative stay >= 0,
finite-difference Jacobian with the segments' block sparsity) fits from a linear
equation-error estimate of the mechanics and the flow balance, restarted from
``restarts`` valve bandwidths; the lowest cost wins.

Uncertainty: the sandwich covariance (J^T J)^-1 B (J^T J)^-1 with B the Newey-West
long-run covariance of the scores J_t r_t (Bartlett window :data:`HAC_LAG` samples, per
channel and segment): simulation errors are coloured, and s^2 (J^T J)^-1 alone, which
takes them as white, gave intervals that held the hidden value on 82 % of the checks
(tools/identify_coverage.py). 95 % intervals +-1.96 sigma; the report also gives the
residual's integrated autocorrelation time tau = 1 + 2 sum rho_k. Pairs with
|correlation| > :data:`CORRELATED` are reported as not separable by these data.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares
from scipy.signal import lfilter, savgol_filter, ss2tf
from scipy.sparse import lil_matrix

from ..cosim.master import MasterError, read_parameter_file
from ..fmi.plant_variables import PLANT_GROUPS
from ..fmi.ssp import ssv
from ..model import kernel as plant_kernel
from ..model.hydraulics import flow_gain, hydraulic_natural_frequency
from ..model.params import (
    DisturbanceParams,
    PlantParams,
    SensorParams,
    ValveParams,
)
from ..model.plant import PlantModel
from ..parameters import from_flat
from .plots import pyplot
from .report import format_rows

#: Columns a log must have, and the names each may carry (a plant FMU's recorded ones).
COLUMNS: dict[str, tuple[str, ...]] = {
    "time": ("time",),
    "u": ("u", "plant.u", "controller.u"),
    "y": ("y", "plant.y_m", "plant.y"),
    "p_L": ("p_L", "plant.p_L_m", "plant.p_L"),
}
OPTIONAL_COLUMNS: dict[str, tuple[str, ...]] = {"v": ("v", "plant.v")}
#: Fewest samples a log must have.
MIN_SAMPLES = 500
#: The parameters the user must give (the data cannot tell A from the pressure's scale).
REQUIRED = ("A", "p_s")
#: Fitted parameters: name -> (lower bound, typical scale when the start is 0).
FITTED: dict[str, tuple[float, float]] = {
    "m": (1e-6, 1.0),
    "B": (0.0, 100.0),
    "K": (0.0, 1000.0),
    "F_c": (0.0, 10.0),
    "F_d0": (-math.inf, 10.0),
    "beta_e": (1e3, 1e8),
    "C_t": (0.0, 1e-12),
    "Q_d0": (-math.inf, 1e-7),
    "k_v": (1e-12, 1e-5),
    "valve_omega": (1.0, 100.0),
    "valve_zeta": (0.05, 0.5),
}
#: |correlation| above which two estimates count as not separable by the data.
CORRELATED = 0.95
#: Two-sided 95 % normal quantile.
Z95 = 1.959963984540054
#: Bartlett window of the covariance's long-run score covariance [samples]: the slow
#: parts of the residual (friction, offsets) correlate over tens of milliseconds.
HAC_LAG = 50
#: Relative finite-difference step of the optimiser's Jacobian, and of the central
#: differences the covariance takes (both above the plant step's piecewise smoothness).
DIFF_STEP = 1e-6
COV_STEP = 1e-4
#: A converged residual this autocorrelated [samples] is taken for a local minimum: the
#: next start is converged too (the fits of tools/identify_coverage.py at the hidden
#: values read 1.2-1.5; two at a wrong valve resonance 115-137).
TAU_SUSPECT = 10.0
#: The fit is refused when the y residual's RMS exceeds this share of y's spread.
MAX_Y_RESIDUAL = 0.2
#: Wall time a fit may take before it gives up [s] (``--max-seconds``). The fits of
#: tools/identify_coverage.py took 40-480 s on one loaded core.
MAX_SECONDS = 1800.0
#: The fastest mode a candidate may have, as a multiple of the log's Nyquist rate pi/h:
#: a candidate whose valve omega or hydraulic natural frequency lies beyond it is refused
#: (a huge residual). Faster modes are not seen in the data (a
#: spool that fast is an ideal valve at this sample rate: give valve_omega = 0), and a log
#: the model cannot explain drove the fit there (valve_omega 5e9 rad/s), where every
#: sample of the plant needs its most substeps.
FASTEST_MODE = 5.0


@dataclass(frozen=True)
class Log:
    """A validated log: equally spaced samples ``t`` [s] of ``u`` [V], ``y`` [m],
    ``p_L`` [Pa] and optionally ``v`` [m/s]; ``h`` [s] the sample period."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    p_L: np.ndarray
    v: np.ndarray | None
    h: float


def read_log(path: Path | str) -> Log:
    """Read and check a CSV log (module docstring); ``ValueError`` names what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"log {path} does not exist or is not a file")
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"log {path} is empty")
        header = [h.strip() for h in header]
        rows = list(reader)
    found: dict[str, int] = {}
    for name, aliases in {**COLUMNS, **OPTIONAL_COLUMNS}.items():
        for alias in aliases:
            if alias in header:
                found[name] = header.index(alias)
                break
        else:
            if name in COLUMNS:
                raise ValueError(
                    f"log {path} has no column {name!r} (accepted names: {', '.join(aliases)}); "
                    f"its columns: {', '.join(header)}"
                )
    data: dict[str, np.ndarray] = {}
    for name, col in found.items():
        values = []
        for i, row in enumerate(rows):
            try:
                values.append(float(row[col]))
            except (IndexError, ValueError):
                cell = row[col] if col < len(row) else "(missing)"
                raise ValueError(
                    f"log {path}, row {i + 2}: column {header[col]!r} = {cell!r} is not a number"
                ) from None
        data[name] = np.array(values)
    return check_log(data, str(path))


def check_log(data: Mapping[str, np.ndarray], source: str = "log") -> Log:
    """A :class:`Log` from arrays ``time``, ``u``, ``y``, ``p_L`` (``v``), checked."""
    t = np.asarray(data["time"], dtype=float)
    n = len(t)
    if n < MIN_SAMPLES:
        raise ValueError(f"{source} has {n} samples; at least {MIN_SAMPLES} are needed")
    for name, x in data.items():
        bad = ~np.isfinite(np.asarray(x, dtype=float))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(
                f"{source}: column {name!r} is not finite at sample {i} (t = {t[i]:g} s): "
                f"{x[i]!r}; every value must be a finite number"
            )
    dt = np.diff(t)
    if not (dt > 0).all():
        i = int(np.argmax(dt <= 0))
        raise ValueError(
            f"{source}: time is not increasing at sample {i + 1} "
            f"({t[i]:g} s -> {t[i + 1]:g} s); the log must be in time order, each time once"
        )
    h = float(np.median(dt))
    worst = float(np.max(np.abs(dt - h)))
    if worst > 1e-6 * h + 1e-12:
        i = int(np.argmax(np.abs(dt - h)))
        raise ValueError(
            f"{source}: time is not uniform: the step at t = {t[i]:g} s is {dt[i]:g} s, the "
            f"median step {h:g} s; resample the log to its sample rate (allowed deviation "
            f"{1e-6 * h:g} s)"
        )
    for name, unit in (("u", "V"), ("y", "m"), ("p_L", "Pa")):
        spread = float(np.ptp(data[name]))
        if spread <= 0.0:
            raise ValueError(
                f"{source}: column {name!r} never moves (constant {data[name][0]:g} {unit}); "
                "the experiment must excite the machine (ehss excite)"
            )
    v = np.asarray(data["v"], dtype=float) if "v" in data else None
    return Log(
        t - t[0],
        np.asarray(data["u"], float),
        np.asarray(data["y"], float),
        np.asarray(data["p_L"], float),
        v,
        h,
    )


# ------------------------------------------------------------------------ known values
def known_values(
    sets: Sequence[tuple[str, Any]] = (), known: Path | None = None
) -> dict[str, float]:
    """The user's known plant parameters: ``known`` (an ``.ssv`` of plant FMU names),
    then ``sets``; each checked against its parameter's range."""
    values: dict[str, float] = {}
    if known is not None:
        try:
            values.update(read_parameter_file(known))
        except MasterError as exc:
            raise ValueError(str(exc)) from None
    values.update(dict(sets))
    plant_names = {f.name for cls, _ in PLANT_GROUPS.values() for f in dataclasses.fields(cls)}
    for name in values:
        if name not in plant_names:
            raise ValueError(
                f"known parameter {name!r} is not a plant parameter; known: "
                f"{', '.join(sorted(plant_names))}"
            )
    missing = [n for n in REQUIRED if n not in values]
    if missing:
        raise ValueError(
            f"the identification needs {', '.join(missing)} given (--set {missing[0]}=VALUE or "
            "--known FILE.ssv): the data cannot tell the ram area from the pressure's scale"
        )
    model_of(values, {})  # every value checked against its range, named
    return values


def model_of(known: Mapping[str, Any], fitted: Mapping[str, float]) -> PlantModel:
    """The plant model with ``known`` and ``fitted`` values over the defaults (validated)."""
    values = {**known, **fitted}
    model = PlantModel(
        from_flat(PlantParams, values),
        from_flat(DisturbanceParams, values),
        valve=from_flat(ValveParams, values),
    )
    model.validate()
    return model


# ------------------------------------------------------------------------------- the fit
@dataclass(frozen=True)
class Segments:
    """The log cut for multiple shooting: start sample of each segment, its length in
    samples, the first sample of each that the residual counts."""

    starts: tuple[int, ...]
    length: int
    burn_in: int


def segments_of(n: int, h: float, segment: float, burn_in: float) -> Segments:
    """Segments of ``segment`` [s] over ``n`` samples of period ``h`` [s]."""
    length = max(round(segment / h), 20)
    if length >= n:
        length = n - 1
    starts = tuple(range(0, n - length, length))
    return Segments(starts, length, min(round(burn_in / h), length // 2))


def spool_states(model: PlantModel, log: Log) -> np.ndarray:
    """The spool's (x_v [m], w_v [m/s]) at every sample, driven by the logged command from
    rest: the plant's spool equation (:class:`ValveParams`), linear in its command
    k_v sat(u), solved exactly for a command held over each sample (zero-order hold)."""
    p, v = model.params, model.valve
    w, z = v.valve_omega, v.valve_zeta
    a = np.array([[0.0, 1.0, 0.0], [-(w**2), -2.0 * z * w, w**2], [0.0, 0.0, 0.0]])
    step = expm(a * log.h)
    ad, bd = step[:2, :2], step[:2, 2]
    x_cmd = p.k_v * np.clip(log.u, -p.u_max, p.u_max)
    out = np.zeros((len(log.u), 2))
    for i in range(2):  # state i as a filter of the command (x_k from x_0 = 0, u_0..u_k-1)
        num, den = ss2tf(ad, bd[:, None], np.eye(2)[i : i + 1], np.zeros((1, 1)))
        out[:, i] = lfilter(num[0], den, x_cmd)
    return out


def simulate_segments(
    model: PlantModel,
    log: Log,
    seg: Segments,
    initial: np.ndarray,
    deadline: float = math.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """(y, p_L) simulated over each segment (rows) with the logged u held per sample;
    each from its row (y, v, p_L) of ``initial`` and the spool's state under the logged
    command (:func:`spool_states`). Raises :class:`OutOfTime` at the first segment that
    starts after ``deadline`` (a ``time.perf_counter`` value)."""
    ys = np.empty((len(seg.starts), seg.length + 1))
    ps = np.empty_like(ys)
    spool = spool_states(model, log) if model.has_valve else None
    advance = model.advance  # Plant.step's integrator, without its per-step checks
    h = log.h
    u = log.u.tolist()
    for i, k0 in enumerate(seg.starts):
        if time.perf_counter() > deadline:
            raise OutOfTime
        state: tuple[float, ...] = tuple(float(x) for x in initial[i])
        if spool is not None:
            state += (float(spool[k0, 0]), float(spool[k0, 1]))
        ys[i, 0], ps[i, 0] = state[0], state[2]
        row_y, row_p = ys[i], ps[i]
        try:
            for j in range(seg.length):
                k = k0 + j
                state = advance(k * h, state, h, u[k], 0.0)
                row_y[j + 1], row_p[j + 1] = state[0], state[2]
        except (ArithmeticError, ValueError):
            row_y[:] = math.nan
        if not (np.isfinite(row_y).all() and np.isfinite(row_p).all()):
            row_y[:] = row_p[:] = 1e30  # a diverged candidate: a huge residual
    return ys, ps


def smoothing_window(h: float) -> int:
    """Samples of the Savitzky-Golay smooths (odd, ~15 ms, at least 7) at period ``h`` [s]."""
    return max(7, round(0.015 / h) | 1)


def smoothed_velocity(log: Log) -> np.ndarray:
    """The logged v, or the Savitzky-Golay derivative of y (window ~ 15 ms, cubic)."""
    if log.v is not None:
        return log.v
    window = smoothing_window(log.h)
    return savgol_filter(log.y, window, 3, deriv=1, delta=log.h)


def equation_error_start(log: Log, known: Mapping[str, Any]) -> dict[str, float]:
    """A start for the fit from two linear least-squares problems on smoothed derivatives:
    A p_L = m a + K y + B v + F_c tanh(v / v_s) + F_d0, and
    A v = q u sroot(p_s - p_r - sgn(u) p_L) - (V_t / (4 beta_e)) dp_L/dt - C_t p_L + Q_d0
    (the ideal valve's flow; q = C_d w k_v / sqrt(rho)). Negative or non-finite
    estimates of positive parameters fall back to the defaults."""
    base = model_of(known, {})
    p, d = base.params, base.disturbance
    window = smoothing_window(log.h)
    v = smoothed_velocity(log)
    a = savgol_filter(log.y, window, 3, deriv=2, delta=log.h)
    dp = savgol_filter(log.p_L, window, 3, deriv=1, delta=log.h)
    M = np.column_stack([a, log.y, v, np.tanh(v / d.v_s), np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(M, p.A * log.p_L, rcond=None)
    start: dict[str, float] = {}
    for name, value in zip(("m", "K", "B", "F_c", "F_d0"), coef, strict=True):
        start[name] = float(value)
    dp_s = p.p_s - p.p_r
    u_sat = np.clip(log.u, -p.u_max, p.u_max)
    root = np.sqrt(np.maximum(dp_s - np.sign(u_sat) * log.p_L, 0.0))
    M = np.column_stack([u_sat * root, -dp, -log.p_L, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(M, p.A * v, rcond=None)
    q, c_v, c_t, q_d0 = (float(x) for x in coef)
    if q > 0:
        start["k_v"] = q * math.sqrt(p.rho) / (p.C_d * p.w)
    if c_v > 0:
        start["beta_e"] = p.V_t / (4.0 * c_v)
    start["C_t"], start["Q_d0"] = c_t, q_d0
    defaults = {**dataclasses.asdict(p), **dataclasses.asdict(d)}
    for name, value in list(start.items()):
        lo = FITTED[name][0]
        if not (math.isfinite(value) and value >= lo):
            start[name] = max(float(defaults[name]), lo)
    return start


@dataclass
class Fit:
    """The outcome of :func:`identify`."""

    names: tuple[str, ...]
    estimate: dict[str, float]
    sigma: dict[str, float]
    correlation: np.ndarray
    start: dict[str, float]
    known: dict[str, Any]
    rms: dict[str, float]  #: residual RMS per channel: y [m], p_L [Pa]
    spread: dict[str, float]  #: std of the logged y [m], p_L [Pa]
    tau: float  #: the residual's integrated autocorrelation time [samples]
    cost: float
    evaluations: int
    restarts: list[dict[str, float]]  #: per start: valve_omega, cost, status
    quantisation: dict[str, float]  #: resolution of y, p_L read from the data (0: none)
    seconds: float
    segments: Segments
    simulated: tuple[np.ndarray, np.ndarray]  #: (y, p_L) per segment at the estimate

    def interval(self, name: str) -> tuple[float, float]:
        """95 % confidence interval of ``name``."""
        s = Z95 * self.sigma[name]
        return self.estimate[name] - s, self.estimate[name] + s

    def pairs(self) -> list[tuple[str, str, float]]:
        """(a, b, correlation) of the estimates the data do not separate."""
        out = []
        n = len(self.names)
        for i in range(n):
            for j in range(i + 1, n):
                c = float(self.correlation[i, j])
                if abs(c) > CORRELATED:
                    out.append((self.names[i], self.names[j], c))
        return out


class FitError(ValueError):
    """The fit did not converge or does not explain the data (nothing is written)."""


class OutOfTime(Exception):  # noqa: N818 - a signal, not an error of the caller's
    """The fit's wall time ran out inside a simulation (:func:`simulate_segments`)."""


def resolution(x: np.ndarray) -> float:
    """The quantisation step of a logged signal: the smallest step between its distinct
    values if they lie on one grid (0 where the signal is not quantised)."""
    values = np.unique(x)
    if len(values) < 3:
        return 0.0
    step = float(np.min(np.diff(values)))
    grid = (values - values[0]) / step
    return step if np.max(np.abs(grid - np.round(grid))) < 1e-3 else 0.0


def central_jacobian(
    f: Any, x: np.ndarray, groups: list[list[int]], pattern: np.ndarray, step: float
) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``x``: each group's columns perturbed
    together (their residuals are disjoint, ``pattern``), steps ``step`` max(|x_i|, 1)."""
    J = np.zeros((pattern.shape[0], len(x)))
    for cols in groups:
        d = np.zeros_like(x)
        hs = step * np.maximum(np.abs(x[cols]), 1.0)
        d[cols] = hs
        diff = f(x + d) - f(x - d)
        for c, h in zip(cols, hs, strict=True):
            rows = pattern[:, c]
            J[rows, c] = diff[rows] / (2.0 * h)
    return J


def residual_tau(r: np.ndarray, segments: int) -> float:
    """The largest :func:`autocorrelation_time` over the residual's channels and segments."""
    return max(
        autocorrelation_time(block) for ch in r.reshape(2, -1) for block in np.split(ch, segments)
    )


def sandwich_covariance(J: np.ndarray, r: np.ndarray, blocks: int, lag: int) -> np.ndarray:
    """Covariance of least-squares estimates under autocorrelated residuals:
    (J^T J)^-1 B (J^T J)^-1 with B the Newey-West (Bartlett-weighted, ``lag`` samples)
    long-run covariance of the scores J_t r_t, summed over ``blocks`` equal blocks of the
    residual (each channel of each segment: no correlation across them)."""
    scores = J * r[:, None]
    B = np.zeros((J.shape[1], J.shape[1]))
    for g in np.split(scores, blocks):
        B += g.T @ g
        for k in range(1, min(lag, len(g) - 1) + 1):
            gamma = g[k:].T @ g[:-k]
            B += (1.0 - k / (lag + 1.0)) * (gamma + gamma.T)
    A_inv = np.linalg.inv(J.T @ J)
    return A_inv @ B @ A_inv


def autocorrelation_time(r: np.ndarray, max_lag: int = 200) -> float:
    """tau = 1 + 2 sum_k rho_k of a residual series, summed up to the first lag at which
    the autocorrelation drops below 0 (Geyer's initial positive sequence, simplified)."""
    r = r - r.mean()
    var = float(np.dot(r, r))
    if var == 0.0:
        return 1.0
    tau = 1.0
    for k in range(1, min(max_lag, len(r) // 4)):
        rho = float(np.dot(r[:-k], r[k:])) / var
        if rho < 0.0:
            break
        tau += 2.0 * rho
    return tau


def identify(
    log: Log,
    known: Mapping[str, Any],
    segment: float = 0.5,
    burn_in: float = 0.01,
    restarts: Sequence[float] = (0.3, 0.6, 1.0, 2.0),
    max_evaluations: int = 150,
    probe: int = 3,
    hac_lag: int = HAC_LAG,
    max_seconds: float = MAX_SECONDS,
) -> Fit:
    """Fit the plant's unknown parameters to ``log`` (module docstring).

    Parameters
    ----------
    log : Log
        The experiment (:func:`read_log`).
    known : mapping
        The known plant parameters (:func:`known_values`; A and p_s at least). Those of
        :data:`FITTED` among them are held, not fitted; ``valve_omega = 0`` fits an ideal
        valve.
    segment, burn_in : float
        Multiple-shooting segment length and the part of each left out [s].
    restarts : sequence of float
        The starts' valve bandwidths, as factors of the start's (the user's
        ``valve_omega``, else 2 pi 100 rad/s).
    max_evaluations : int
        Residual evaluations of the converging fit (each pass).
    probe : int
        Residual evaluations of each start before the best one goes on.
    hac_lag : int
        Bartlett window of the covariance's long-run score covariance [samples].
    max_seconds : float
        Wall time the fit may take [s].

    Raises
    ------
    FitError
        If no start converged, the covariance is singular, the fitted model leaves a
        y residual above :data:`MAX_Y_RESIDUAL` of y's spread, or the fit ran out of
        ``max_seconds``.
    """
    if not (max_seconds > 0.0 and math.isfinite(max_seconds)):
        raise ValueError(f"--max-seconds = {max_seconds!r} must be a positive number of seconds")
    t0 = time.perf_counter()
    deadline = t0 + max_seconds
    if not plant_kernel.enabled():  # pragma: no cover - a machine without a compiler
        print("ehss identify: the compiled plant step is not available: the fit runs "
              "in pure Python (about 20x slower)", file=sys.stderr)  # fmt: skip
    ideal = float(known.get("valve_omega", -1.0)) == 0.0
    names = tuple(n for n in FITTED if n not in known and not (ideal and n.startswith("valve_")))
    if not names:
        raise ValueError("every fitted parameter is given as known: nothing to identify")
    seg = segments_of(len(log.t), log.h, segment, burn_in)
    start = equation_error_start(log, known)
    start = {n: v for n, v in start.items() if n in names}
    omega0 = float(known.get("valve_omega", 0.0)) or 2.0 * math.pi * 100.0
    if "valve_zeta" in names:
        start["valve_zeta"] = 0.7
    ks = list(seg.starts)
    n_seg = len(ks)
    # The segments' initial states, column-major: all y0, all v0, all p0.
    x_start = np.concatenate([log.y[ks], smoothed_velocity(log)[ks], log.p_L[ks]])
    n_init = 3 * n_seg
    scale = np.array([abs(start.get(n, 0.0)) or FITTED[n][1] for n in names] + [1.0] * n_init)
    v_scale = max(float(np.std(smoothed_velocity(log))), 1e-6)
    p_scale = max(float(np.std(log.p_L)), 1.0)
    y_scale = max(float(np.std(log.y)), 1e-9)
    n_g = len(names)
    scale[n_g : n_g + n_seg] = y_scale
    scale[n_g + n_seg : n_g + 2 * n_seg] = v_scale
    scale[n_g + 2 * n_seg :] = p_scale
    keep = np.arange(seg.burn_in, seg.length + 1)
    meas_y = np.array([log.y[k0 + keep] for k0 in seg.starts])
    meas_p = np.array([log.p_L[k0 + keep] for k0 in seg.starts])
    # First weights: 1 % of each channel's spread (the channels on a par); the second
    # pass below weights each by its own residual RMS.
    weights = [max(float(np.std(log.y)) * 0.01, 1e-9), max(float(np.std(log.p_L)) * 0.01, 1e-3)]

    def unpack(x: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
        phys = x * scale
        initial = phys[n_g:].reshape(3, n_seg).T  # row i: segment i's (y0, v0, p0)
        return {n: float(phys[i]) for i, n in enumerate(names)}, initial

    def residual(x: np.ndarray) -> np.ndarray:
        fitted, initial = unpack(x)
        try:
            model = model_of(known, fitted)
        except ValueError:
            return np.full(2 * meas_y.size, 1e6)
        if hydraulic_natural_frequency(model.params) > fastest or (
            model.has_valve and model.valve.valve_omega > fastest
        ):
            return np.full(2 * meas_y.size, 1e6)
        try:  # least_squares passes the error on
            ys, ps = simulate_segments(model, log, seg, initial, deadline)
        except OutOfTime:
            raise FitError(
                f"the fit ran out of its {max_seconds:.0f} s (--max-seconds) after "
                f"{len(runs)} of its starts; nothing written. Check the columns' units and "
                "the known parameters; on a slow machine give it more time"
            ) from None
        ry = (ys[:, keep] - meas_y) / weights[0]
        rp = (ps[:, keep] - meas_p) / weights[1]
        return np.clip(np.concatenate([ry.ravel(), rp.ravel()]), -1e6, 1e6)

    # Block sparsity: a segment's initial state moves only that segment's residuals.
    m_per = len(keep)
    sparsity = lil_matrix((2 * n_seg * m_per, n_g + n_init), dtype=int)
    sparsity[:, :n_g] = 1
    for i in range(n_seg):
        for c in (n_g + i, n_g + n_seg + i, n_g + 2 * n_seg + i):
            sparsity[i * m_per : (i + 1) * m_per, c] = 1
            sparsity[(n_seg + i) * m_per : (n_seg + i + 1) * m_per, c] = 1
    lo = np.array([FITTED[n][0] for n in names] + [-np.inf] * n_init) / scale
    hi = np.full(n_g + n_init, np.inf)
    # Refused, not bounded: a finite bound changes the trust region's scaling, and with
    # it the path of every fit that never comes near it.
    fastest = FASTEST_MODE * math.pi / log.h  # [rad/s]

    def solve(x0: np.ndarray, evaluations: int) -> Any:
        return least_squares(
            residual, np.clip(x0, lo + 1e-12, hi), jac_sparsity=sparsity, bounds=(lo, hi),
            x_scale="jac", max_nfev=evaluations, method="trf", xtol=1e-8, ftol=1e-10,
            diff_step=DIFF_STEP,
        )  # fmt: skip

    runs = []
    probes = []
    for factor in restarts if "valve_omega" in names else (1.0,):
        x0 = np.concatenate([
            [(start.get(n, omega0 * factor if n == "valve_omega" else 0.0)) for n in names],
            x_start,
        ]) / scale  # fmt: skip
        if "valve_omega" in names:
            x0[names.index("valve_omega")] = omega0 * factor / scale[names.index("valve_omega")]
        sol = solve(x0, probe)
        runs.append({"valve_omega": omega0 * factor, "cost": float(sol.cost),
                     "status": int(sol.status), "evaluations": int(sol.nfev)})  # fmt: skip
        if np.isfinite(sol.cost):
            probes.append(sol)
    # The best probe on to convergence; the next ones too while the converged residual is
    # structured (tau > TAU_SUSPECT: a local minimum, e.g. a valve resonance standing in for
    # the hydraulic one). Each converged fit is reweighted: every channel by its own
    # residual RMS, a second pass where the first weights were off by more than 1.5x. The
    # fits are compared by sum_c log(mean square residual of channel c), the likelihood
    # with each channel's noise unknown.
    first_weights = list(weights)
    best = None
    for probe_sol in sorted(probes, key=lambda s: s.cost):
        weights[:] = first_weights
        sol = solve(probe_sol.x, max_evaluations)
        record = {"valve_omega": 0.0, "cost": float(sol.cost), "status": int(sol.status),
                  "evaluations": int(sol.nfev), "converged": True}  # fmt: skip
        if sol.status > 0:
            r = sol.fun.reshape(2, -1)
            ratio = [float(np.sqrt(np.mean(r[i] ** 2))) for i in range(2)]
            if max(ratio) / min(ratio) > 1.5:
                weights[:] = [weights[i] * ratio[i] for i in range(2)]
                sol = solve(sol.x, max_evaluations)
                record.update(status=int(sol.status), evaluations=record["evaluations"] + sol.nfev)
        record["valve_omega"] = float(unpack(sol.x)[0].get("valve_omega", omega0))
        runs.append(record)
        if sol.status > 0:
            phys = sol.fun.reshape(2, -1) * np.array(weights)[:, None]
            score = float(np.sum(np.log(np.mean(phys**2, axis=1))))
            record["score"] = score
            if best is None or score < best[1]:
                best = (sol, score, list(weights))
        if best is not None and residual_tau(best[0].fun, n_seg) <= TAU_SUSPECT:
            break
    if best is None:
        raise FitError(
            f"the fit did not converge from any of its {len(probes)} starts "
            f"(least_squares status {[r['status'] for r in runs]}); nothing written. Give "
            "more parameters as known, a longer or richer log (ehss excite), or check the "
            "columns' units"
        )
    sol, _, kept = best
    weights[:] = kept
    evaluations = sum(int(x["evaluations"]) for x in runs)
    fitted, initial = unpack(sol.x)
    res = sol.fun
    # The covariance's Jacobian by central differences of a wider step than the optimiser's:
    # the plant's step picks its substeps from the state, which makes the residual
    # piecewise smooth at 1e-8 of a parameter (forward differences there read its jumps).
    groups = [[i] for i in range(n_g)] + [
        list(range(n_g + b * n_seg, n_g + (b + 1) * n_seg)) for b in range(3)
    ]  # a segment's initial state moves only its own residuals: one group per state
    J = central_jacobian(residual, sol.x, groups, sparsity.toarray().astype(bool), COV_STEP)
    tau = residual_tau(res, n_seg)
    try:
        cov = sandwich_covariance(J, res, 2 * n_seg, hac_lag)
    except np.linalg.LinAlgError:
        raise FitError(
            "the data do not determine the parameters (singular Jacobian); give more of them "
            "as known or excite the machine more (ehss excite); nothing written"
        ) from None
    cov_g = cov[:n_g, :n_g] * np.outer(scale[:n_g], scale[:n_g])
    sig = np.sqrt(np.maximum(np.diag(cov_g), 0.0))
    if not np.all(np.isfinite(sig)):
        raise FitError("the covariance of the estimates is not finite; nothing written")
    corr = cov_g / np.outer(np.where(sig > 0, sig, 1.0), np.where(sig > 0, sig, 1.0))
    model = model_of(known, fitted)
    ys, ps = simulate_segments(model, log, seg, initial)
    rms = {
        "y": float(np.sqrt(np.mean((ys[:, keep] - meas_y) ** 2))),
        "p_L": float(np.sqrt(np.mean((ps[:, keep] - meas_p) ** 2))),
    }
    spread = {"y": float(np.std(log.y)), "p_L": float(np.std(log.p_L))}
    if rms["y"] > MAX_Y_RESIDUAL * spread["y"]:
        raise FitError(
            f"the fitted model does not explain the log: y residual RMS {rms['y']:.3g} m is "
            f"{rms['y'] / spread['y']:.0%} of y's spread (limit {MAX_Y_RESIDUAL:.0%}); "
            "nothing written. Check the known parameters and the columns' units"
        )
    full_start = {n: start.get(n, omega0 if n == "valve_omega" else 0.0) for n in names}
    return Fit(
        names, fitted, {n: float(sig[i]) for i, n in enumerate(names)}, corr, full_start,
        dict(known), rms, spread, tau, float(sol.cost), evaluations, runs,
        {"y": resolution(log.y), "p_L": resolution(log.p_L)}, time.perf_counter() - t0,
        seg, (ys, ps),
    )  # fmt: skip


# ------------------------------------------------------------------------------- outputs
def plant_values(fit: Fit) -> dict[str, Any]:
    """Every plant FMU parameter of the identified plant: the defaults, the known values,
    the estimates, and the sensors read from the residual (noise) and the data (steps)."""
    sensors = SensorParams(
        noise_y=fit.rms["y"], noise_p=fit.rms["p_L"],
        resolution_y=fit.quantisation["y"], resolution_p=fit.quantisation["p_L"],
    )  # fmt: skip
    values = model_of(fit.known, fit.estimate).parameter_values(sensors)
    return values


def controller_values(fit: Fit, velocity_source: str) -> dict[str, Any]:
    """The controller FMU's parameters for the identified plant: ``nominal.*`` its
    parameters, NDO-ANC with its valve declared."""
    model = model_of(fit.known, fit.estimate)
    values: dict[str, Any] = {"algorithm": "ndo_anc", "velocity_source": velocity_source}
    values.update(
        {
            f"nominal.{f.name}": getattr(model.params, f.name)
            for f in dataclasses.fields(PlantParams)
        }
    )
    values["ndo_anc.valve_omega"] = model.valve.valve_omega
    values["ndo_anc.valve_zeta"] = model.valve.valve_zeta
    return values


def report_rows(fit: Fit) -> list[dict[str, Any]]:
    """One row per fitted parameter: estimate, 95 % interval, relative half-width, start."""
    units = {
        f.name: f.metadata.get("unit", "")
        for cls in (PlantParams, DisturbanceParams, ValveParams)
        for f in dataclasses.fields(cls)
    }
    rows = []
    for n in fit.names:
        lo, hi = fit.interval(n)
        est = fit.estimate[n]
        rows.append({
            "parameter": n, "unit": units.get(n, ""), "estimate": f"{est:.5g}",
            "95 % interval": f"[{lo:.4g}, {hi:.4g}]",
            "+- [%]": f"{100 * Z95 * fit.sigma[n] / abs(est):.2g}" if est else "-",
            "start": f"{fit.start[n]:.4g}",
        })  # fmt: skip
    return rows


def identify_figure(fit: Fit, log: Log, path: Path) -> Path:
    """Measured against simulated y and p_L over the segments (each from its start)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    seg = fit.segments
    ys, ps = fit.simulated
    for i, k0 in enumerate(seg.starts):
        tt = log.t[k0 : k0 + seg.length + 1]
        label = ("simulated", "measured") if i == 0 else (None, None)
        axes[0].plot(tt, log.y[k0 : k0 + seg.length + 1] * 1e3, "k", lw=0.6, label=label[1])
        axes[0].plot(tt, ys[i] * 1e3, "C1", lw=0.8, label=label[0])
        axes[1].plot(tt, log.p_L[k0 : k0 + seg.length + 1] / 1e6, "k", lw=0.6)
        axes[1].plot(tt, ps[i] / 1e6, "C1", lw=0.8)
    axes[0].set_ylabel("y [mm]")
    axes[1].set_ylabel("p_L [MPa]")
    axes[1].set_xlabel("t [s]")
    axes[0].legend(loc="upper right")
    axes[0].set_title("ehss identify: measured and simulated (each segment from its start)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def identify_report(fit: Fit, log_path: str) -> str:
    """identify.md's text."""
    model = model_of(fit.known, fit.estimate)
    p = model.params
    pairs = fit.pairs()
    known_rows = [{"parameter": k, "value": f"{v:.6g}" if isinstance(v, float) else v}
                  for k, v in fit.known.items()]  # fmt: skip
    lines = [
        "# Plant identified from a logged experiment",
        "",
        f"Log: `{log_path}`. Fit: simulation error by multiple shooting "
        f"({len(fit.segments.starts)} segments of {fit.segments.length} samples), scipy "
        f"least_squares, {fit.evaluations} residual evaluations over {len(fit.restarts)} "
        f"start(s), {fit.seconds:.1f} s (ehss_fmu/study/identify.py).",
        "",
        "## Estimates (95 % intervals from the Jacobian: sandwich covariance with the "
        f"residual's autocorrelation, Newey-West {HAC_LAG} samples; its integrated "
        f"autocorrelation time tau = {fit.tau:.2f} samples)",
        "",
        format_rows(report_rows(fit)),
        "",
        f"Lumped quantities the data fix: beta_e / V_t = {p.beta_e / p.V_t:.5g} Pa/m3, flow "
        f"gain C_d w k_v / sqrt(rho) = {flow_gain(p) * p.k_v:.5g} m3/(s V sqrt(Pa)) "
        f"(V_t, C_d, w, rho as given or at their defaults).",
        "",
        "## Known (given, not fitted)",
        "",
        format_rows(known_rows),
        "",
        "## What the data cannot separate",
        "",
        (
            "\n".join(f"- {a} and {b}: correlation {c:+.3f}" for a, b, c in pairs)
            if pairs
            else f"No pair of estimates correlates beyond |{CORRELATED}|."
        ),
        "",
        "## Residual",
        "",
        f"- y: RMS {fit.rms['y'] * 1e6:.3g} um ({fit.rms['y'] / fit.spread['y']:.2%} of the "
        f"logged y's standard deviation {fit.spread['y'] * 1e3:.3g} mm)",
        f"- p_L: RMS {fit.rms['p_L'] / 1e3:.3g} kPa ({fit.rms['p_L'] / fit.spread['p_L']:.2%} "
        f"of the logged p_L's {fit.spread['p_L'] / 1e6:.3g} MPa)",
        (
            f"- the residual's autocorrelation time is {fit.tau:.3g} samples: it is "
            "structured (more than noise): the model misses something the machine does, or "
            "the fit found a local minimum; treat the intervals with care"
            if fit.tau > TAU_SUSPECT
            else f"- the residual is close to white (autocorrelation time {fit.tau:.3g} samples)"
        ),
        f"- quantisation read from the data: y {fit.quantisation['y']:.3g} m, "
        f"p_L {fit.quantisation['p_L']:.3g} Pa (0: none)",
        "- starts: "
        + "; ".join(
            f"valve_omega {r['valve_omega']:.4g} rad/s: cost {r['cost']:.4g}, status {r['status']}"
            for r in fit.restarts
        ),
        "",
        "![measured and simulated](identify.png)",
        "",
        "Next: `ehss tune --plant plant_identified.ssv` (docs/own-actuator.md).",
        "",
    ]
    return "\n".join(lines)


def write_identified(fit: Fit, log: Log, log_path: str, out: Path) -> list[Path]:
    """Write plant_identified.ssv, controller_identified.ssv, identify.md and
    identify.png into ``out``: made in a staging folder beside it, then moved in, so that
    a failure leaves nothing written half."""
    source = "measured" if log.v is not None else "estimated"
    texts = {
        "plant_identified.ssv": ssv("plant_identified", plant_values(fit)),
        "controller_identified.ssv": ssv("controller_identified", controller_values(fit, source)),
        "identify.md": identify_report(fit, log_path),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".identify-") as tmp:
        staged = Path(tmp)
        identify_figure(fit, log, staged / "identify.png")
        for name, text in texts.items():
            (staged / name).write_text(text)
        out.mkdir(exist_ok=True)
        paths = []
        for path in sorted(staged.iterdir()):
            paths.append(Path(shutil.move(str(path), str(out / path.name))))
    return paths


def identify_command(
    data: Path,
    sets: Sequence[tuple[str, Any]] = (),
    known: Path | None = None,
    out: Path = Path("results/identify"),
    segment: float = 0.5,
    max_seconds: float = MAX_SECONDS,
) -> int:
    """``ehss identify``: 0 on success; 2 on bad input or a failed fit (named), nothing
    written then."""
    try:
        log = read_log(data)
        values = known_values(sets, known)
        fit = identify(log, values, segment=segment, max_seconds=max_seconds)
    except ValueError as exc:
        print(f"ehss identify: {exc}", file=sys.stderr)
        return 2
    paths = write_identified(fit, log, str(data), out)
    print(format_rows(report_rows(fit)))
    for a, b, c in fit.pairs():
        print(f"not separable by these data: {a} and {b} (correlation {c:+.3f})")
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0
