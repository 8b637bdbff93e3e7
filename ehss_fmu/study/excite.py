"""The identification experiment as files (``ehss excite``).

``ehss excite`` writes, for the experiment of :mod:`ehss_fmu.control.excitation`
(its parameters from ``--set excite.NAME=VALUE``):

- ``excite.csv``: the planned signals at the sample rate, ``time`` [s], ``y_hold`` [m] (the
  held point) and ``u_exc`` [V] (the multisine), for a rig that plays its own files: add
  ``u_exc`` to the command of a position loop of gain ``excite.k_p`` holding ``y_hold``;
- ``controller_excite.ssv``: the controller FMU's parameters that run the same experiment
  (``algorithm = excite``): the FMU computes the same samples from them, the CSV is what
  it plays;
- with ``--plant PLANT.ssv``: the experiment run through the FMUs (the rig's SSP: the
  controller sees the plant's measured y_m and p_L_m) on that plant, ``log.csv`` with the
  columns ``ehss identify`` reads (``time``, ``u``, ``y``, ``p_L``), and the peaks of y, v
  and u against the experiment's limits.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..control import make_controller
from ..control.excitation import excitation
from ..control.gains import EXCITE, ExcitationParams
from ..cosim.master import MasterError, read_parameter_file, run_ssp
from ..experiment import STEP_SIZE
from ..fmi.build import ensure_built
from ..fmi.ssp import ssv
from ..loop import simulate
from ..model.params import (
    RIG_SENSORS,
    DisturbanceParams,
    InitialState,
    PlantParams,
    SensorParams,
    ValveParams,
    perturb,
)
from ..model.plant import PlantModel
from ..results import RunResult
from .compare import write_csv
from .identify import Log, check_log

#: Length of the default experiment [s].
DURATION = 4.0


def excitation_params(sets: Sequence[tuple[str, Any]] = ()) -> ExcitationParams:
    """The experiment's parameters: the defaults with ``excite.NAME=VALUE`` changes,
    checked (the message names the parameter, its value and the allowed range)."""
    fields = {f.name for f in dataclasses.fields(ExcitationParams)}
    changes = {}
    for key, value in sets:
        name = key.removeprefix("excite.")
        if name not in fields:
            raise ValueError(
                f"{key!r} is not a parameter of the experiment; known: "
                + ", ".join(f"excite.{n}" for n in sorted(fields))
            )
        changes[name] = value
    params = ExcitationParams(**changes)
    params.validate(prefix="excite.")
    return params


def controller_values(params: ExcitationParams) -> dict[str, Any]:
    """The controller FMU's parameters that run the experiment."""
    values: dict[str, Any] = {"algorithm": EXCITE, "velocity_source": "measured"}
    values.update({f"excite.{k}": v for k, v in dataclasses.asdict(params).items()})
    return values


def planned(params: ExcitationParams, duration: float, h: float = STEP_SIZE) -> dict[str, Any]:
    """The planned samples ``time``, ``y_hold``, ``u_exc`` at t = k h, k = 0..n."""
    t = np.arange(round(duration / h) + 1) * h
    y_hold, u_exc = excitation(params, t)
    return {"time": t, "y_hold": y_hold, "u_exc": u_exc}


def log_columns(result: RunResult) -> dict[str, np.ndarray]:
    """What ``ehss identify`` reads from a run: time, the applied u, the measured y, p_L."""
    names = result.names
    y = "plant.y_m" if "plant.y_m" in names else "plant.y"
    p = "plant.p_L_m" if "plant.p_L_m" in names else "plant.p_L"
    return {"time": result.t, "u": result.u, "y": result[y], "p_L": result[p]}


def run_core(
    model: PlantModel, sensors: SensorParams | None, params: ExcitationParams, duration: float
) -> RunResult:
    """The experiment in process on ``model`` from rest at the working point."""
    controller = make_controller(EXCITE, params)
    return simulate(
        controller, "sine", duration, plant=model, initial=InitialState(y_0=params.y_0),
        sensors=sensors,
    )  # fmt: skip


def run_fmu(
    plant_ssv: Path, params: ExcitationParams, duration: float, build: Path = Path("build")
) -> RunResult:
    """The experiment through the FMUs: the rig's SSP with ``plant_ssv`` on the plant and
    the experiment's parameters on the controller, the plant at rest at the working
    point."""
    paths = ensure_built(build)
    overrides = {f"controller.{k}": v for k, v in controller_values(params).items()}
    overrides["plant.y_0"] = params.y_0
    return run_ssp(
        paths["rig_ssp"], parameter_files=[("plant", plant_ssv)], overrides=overrides,
        stop_time=duration,
    )  # fmt: skip


def peaks(result: RunResult, params: ExcitationParams) -> list[str]:
    """Lines: the experiment's peaks of y - y_0, v and u against its limits."""
    dy = float(np.max(np.abs(result.y - params.y_0)))
    v = float(np.max(np.abs(result.v)))
    u = float(np.max(np.abs(result.u)))
    cut = "controller.excite.cut" in result.names and result["controller.excite.cut"].max() > 0
    lines = [
        f"max |y - y_0| = {dy * 1e3:.3g} mm (excite.y_band {params.y_band * 1e3:g} mm)",
        f"max |v| = {v:.3g} m/s (excite.v_limit {params.v_limit:g} m/s)",
        f"max |u| = {u:.3g} V (excite.u_limit {params.u_limit:g} V)",
    ]
    if cut:
        k = int(np.argmax(result["controller.excite.cut"] > 0))
        lines.append(
            f"the excitation was cut at t = {result.t[k]:g} s (a limit was reached): lower "
            "excite.u_amplitude or excite.step_amplitude, or raise excite.k_p"
        )
    return lines


def excite_command(
    out: Path,
    sets: Sequence[tuple[str, Any]] = (),
    duration: float = DURATION,
    plant: Path | None = None,
    build: Path = Path("build"),
) -> int:
    """``ehss excite``: 0 on success; 2 on bad input (named), nothing written then."""
    try:
        if not (duration > 0 and math.isfinite(duration)):
            raise ValueError(f"--duration = {duration!r} s must be positive and finite")
        params = excitation_params(sets)
        if plant is not None:
            read_parameter_file(plant)  # a missing or broken file, before anything runs
        result = run_fmu(plant, params, duration, build) if plant is not None else None
    except (ValueError, MasterError) as exc:
        print(f"ehss excite: {exc}", file=sys.stderr)
        return 2
    if result is not None and result.error:
        print(f"ehss excite: the experiment failed: {result.error}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    sample = planned(params, duration)
    rows = [dict(zip(sample, values, strict=True)) for values in zip(*sample.values(), strict=True)]
    written = [write_csv([{k: float(v) for k, v in r.items()} for r in rows], out / "excite.csv")]
    path = out / "controller_excite.ssv"
    path.write_text(ssv("controller_excite", controller_values(params)))
    written.append(path)
    if result is not None:
        columns = log_columns(result)
        rows = [
            dict(zip(columns, map(float, values), strict=True))
            for values in zip(*columns.values(), strict=True)
        ]
        written.append(write_csv(rows, out / "log.csv"))
        print("\n".join(peaks(result, params)))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


# ----------------------------------------------------------- hidden plants for tests
def hidden_plant(seed: int) -> PlantModel:
    """A hidden plant for identification checks: every uncertain parameter +-30 % about
    the default, Coulomb friction 10-60 N, a constant load +-100 N and flow +-5e-7 m3/s,
    a servo valve of 40-250 Hz with zeta 0.5-1.0 (all from ``seed``)."""
    rng = np.random.default_rng(seed)
    params = perturb(PlantParams(), 0.3, seed)
    disturbance = DisturbanceParams(
        F_c=float(rng.uniform(10, 60)), F_d0=float(rng.uniform(-100, 100)),
        Q_d0=float(rng.uniform(-5e-7, 5e-7)),
    )  # fmt: skip
    valve = ValveParams(
        valve_omega=2 * math.pi * float(rng.uniform(40, 250)),
        valve_zeta=float(rng.uniform(0.5, 1.0)),
    )
    return PlantModel(params, disturbance, valve=valve)


def hidden_case(seed: int, duration: float = DURATION) -> tuple[dict[str, float], Log, dict]:
    """(the hidden plant's values as the fit estimates them, the experiment's log on it
    with the rig's sensors of noise seed ``seed``, the known values A and p_s).

    The fit knows A and p_s only: it estimates beta_e at the default V_t, so the value to
    compare is the hidden beta_e / V_t times the default V_t."""
    model = hidden_plant(seed)
    result = run_core(model, RIG_SENSORS.replace(seed=seed), ExcitationParams(), duration)
    known = {"A": model.params.A, "p_s": model.params.p_s}
    return hidden_truth(model), check_log(log_columns(result), f"hidden plant {seed}"), known


def hidden_truth(model: PlantModel) -> dict[str, float]:
    """The values of ``model`` as a fit that knows A and p_s estimates them: beta_e at
    the default V_t (the data fix beta_e / V_t)."""
    truth = {
        **dataclasses.asdict(model.params),
        **dataclasses.asdict(model.disturbance),
        **dataclasses.asdict(model.valve),
    }
    truth["beta_e"] = model.params.beta_e / model.params.V_t * PlantParams().V_t
    return truth
