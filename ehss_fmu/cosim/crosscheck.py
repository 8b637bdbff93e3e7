"""Cross-check artefacts (the FMI cross-check format) and their standalone re-simulation.

``ehss build`` runs the default system (``ehss.ssp``, its DefaultExperiment) through the
master once and writes beside each FMU, as the FMI cross-check rules name them:

* ``<model>_in.csv``: the FMU's inputs as the system fed them, one row per
  communication point (``"time","u","F_ext"`` for the plant);
* ``<model>_ref.csv``: the FMU's Real outputs at the same points;
* ``<model>_ref.opt``: ``StartTime``, ``StopTime``, ``StepSize`` and ``RelTol``.

``ehss validate`` (:func:`crosscheck`) then simulates each FMU *alone*: every input set
from its ``_in.csv`` row at t_k, one ``fmi2DoStep`` of ``StepSize``, outputs read at
t_k+1, and compares them with ``_ref.csv``. A sample deviates when
``|sim - ref| > RelTol * max|ref|`` of its column (an absolute floor of 1e-300 for all-zero
columns); the first deviation in time is named by variable, time and both values. A CI
job that keeps the artefacts of a released build and validates each new build against
them catches an FMU that changed behaviour (docs/robustness.md).
"""

from __future__ import annotations

import csv
import math
import tempfile
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from .master import _callbacks, run_ssp

FMU_NAMES = ("plant", "controller")
#: Relative tolerance written to ``_ref.opt``: the re-simulation is deterministic, so
#: anything above rounding in the CSV (17 significant digits) is a change.
REL_TOL = 1e-9


def artefact_paths(folder: Path, name: str) -> dict[str, Path]:
    """The three cross-check files of the FMU ``name`` in ``folder``."""
    return {
        "in": folder / f"{name}_in.csv",
        "ref": folder / f"{name}_ref.csv",
        "opt": folder / f"{name}_ref.opt",
    }


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, quoting=csv.QUOTE_NONNUMERIC)
        w.writerow(list(columns))
        for row in zip(*columns.values(), strict=True):
            w.writerow([float(x) for x in row])  # repr: 17 significant digits, round trip


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A cross-check CSV (header of quoted names, then numbers) as columns."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path}: empty")
    header = [h.strip().strip('"') for h in rows[0]]
    data = np.array([[float(x) for x in row] for row in rows[1:]], dtype=float)
    if data.ndim != 2 or data.shape[1] != len(header):
        raise ValueError(f"{path}: rows do not match the {len(header)} columns of the header")
    return {name: data[:, i] for i, name in enumerate(header)}


def read_options(path: Path) -> dict[str, float]:
    """``_ref.opt`` (``Key, value`` per line) as ``{key: value}``."""
    out = {}
    for line in path.read_text().splitlines():
        if "," in line:
            key, value = line.split(",", 1)
            out[key.strip()] = float(value)
    for key in ("StartTime", "StopTime", "StepSize"):
        if key not in out:
            raise ValueError(f"{path}: no {key}")
    return out


def write_artefacts(folder: Path) -> dict[str, dict[str, Path]]:
    """Run ``folder/ehss.ssp`` (its DefaultExperiment) and write the cross-check files.

    Returns ``{fmu: {"in" | "ref" | "opt": path}}``.
    """
    folder = Path(folder)
    result = run_ssp(folder / "ehss.ssp")
    if result.error:
        raise RuntimeError(f"the reference run of {folder / 'ehss.ssp'} failed: {result.error}")
    t = np.asarray(result["time"])
    h = float(t[1] - t[0])
    written = {}
    for name in FMU_NAMES:
        md = read_model_description(str(folder / f"{name}.fmu"))
        real = [v for v in md.modelVariables if v.type == "Real"]
        inputs = [v.name for v in real if v.causality == "input"]
        outputs = [v.name for v in real if v.causality == "output"]
        recorded = set(result.data.dtype.names)
        missing = [n for n in inputs + outputs if f"{name}.{n}" not in recorded]
        if missing:
            raise RuntimeError(f"the SSP does not record {name}: {', '.join(missing)}")
        paths = artefact_paths(folder, name)
        _write_csv(paths["in"], {"time": t, **{n: result[f"{name}.{n}"] for n in inputs}})
        _write_csv(paths["ref"], {"time": t, **{n: result[f"{name}.{n}"] for n in outputs}})
        paths["opt"].write_text(
            f"StartTime, {float(t[0])!r}\nStopTime, {float(t[-1])!r}\n"
            f"StepSize, {h!r}\nRelTol, {REL_TOL!r}\n"
        )
        written[name] = paths
    return written


def resimulate(fmu: Path, inputs: dict[str, np.ndarray], options: dict[str, float]) -> dict:
    """Simulate ``fmu`` alone, its inputs set from ``inputs`` at each communication point.

    Returns the Real outputs per variable over ``inputs["time"]`` (row k before the step
    from t_k, as the master records them) and ``error`` (None or the FMU's message).
    """
    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    names_in = [n for n in inputs if n != "time"]
    unknown = [n for n in names_in if n not in variables or variables[n].causality != "input"]
    if unknown:
        raise ValueError(f"{fmu.name}: {', '.join(unknown)} in _in.csv is not an input")
    outputs = [v.name for v in md.modelVariables if v.type == "Real" and v.causality == "output"]
    vr_in = [variables[n].valueReference for n in names_in]
    vr_out = [variables[n].valueReference for n in outputs]
    t = inputs["time"]
    h = options["StepSize"]
    sim = {n: np.full(len(t), np.nan) for n in outputs}
    log: list = []
    with tempfile.TemporaryDirectory(prefix="ehss_xcheck_") as tmp:
        unit = FMU2Slave(
            guid=md.guid,
            unzipDirectory=extract(str(fmu), unzipdir=tmp),
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=fmu.stem,
        )
        unit.instantiate(callbacks=_callbacks(log), loggingOn=False)
        error = None
        try:
            unit.setupExperiment(startTime=options["StartTime"], stopTime=options["StopTime"])
            unit.enterInitializationMode()
            unit.exitInitializationMode()
            for k in range(len(t)):
                values = unit.getReal(vr_out)
                for name, value in zip(outputs, values, strict=True):
                    sim[name][k] = value
                if k == len(t) - 1:
                    break
                unit.setReal(vr_in, [float(inputs[n][k]) for n in names_in])
                unit.doStep(options["StartTime"] + k * h, h)
        except FMICallException as exc:
            messages = "; ".join(m for (_, s, m) in log if s >= 2) or "no log message"
            error = f"{exc} FMU says: {messages}"
        finally:
            try:
                unit.terminate()
            except FMICallException:
                pass
            unit.freeInstance()
    return {"outputs": sim, "error": error}


def first_deviation(
    t: np.ndarray, sim: dict[str, np.ndarray], ref: dict[str, np.ndarray], rel_tol: float
) -> str | None:
    """Message naming the variable and time of the earliest deviation, else None."""
    first: tuple[int, str] | None = None
    for name, expected in ref.items():
        if name == "time":
            continue
        if name not in sim:
            return f"{name} is in _ref.csv but not an output of the FMU"
        got = sim[name]
        scale = max(float(np.max(np.abs(expected))), 1e-300)
        bad = ~(np.abs(got - expected) <= rel_tol * scale)  # NaN counts as a deviation
        if np.any(bad):
            k = int(np.argmax(bad))
            if first is None or k < first[0]:
                first = (k, name)
    if first is None:
        return None
    k, name = first
    got, expected = sim[name][k], ref[name][k]
    scale = max(float(np.max(np.abs(ref[name]))), 1e-300)
    return (
        f"{name} deviates first at t = {t[k]:.6g} s: {got!r} vs reference {expected!r} "
        f"(|difference| {abs(got - expected):.3g} > RelTol {rel_tol:g} x max|ref| {scale:.3g})"
    )


def crosscheck(folder: Path, reference: Path | None = None) -> list[str]:
    """Re-simulate each FMU of ``folder`` against the artefacts in ``reference``.

    ``reference`` defaults to ``folder`` (the files ``ehss build`` wrote beside the FMUs);
    point it at a kept copy from a released build to catch a change of behaviour.
    Returns the problems found (an empty list if every FMU reproduces its reference).
    """
    reference = Path(reference) if reference is not None else Path(folder)
    problems = []
    for name in FMU_NAMES:
        fmu = Path(folder) / f"{name}.fmu"
        paths = artefact_paths(reference, name)
        missing = [str(p) for p in paths.values() if not p.exists()]
        if missing:
            problems.append(f"{name}: cross-check files missing: {', '.join(missing)} "
                            "(ehss build writes them)")  # fmt: skip
            continue
        if not fmu.exists():
            continue  # reported by the other checks
        try:
            options = read_options(paths["opt"])
            inputs = read_csv(paths["in"])
            ref = read_csv(paths["ref"])
            if len(ref["time"]) != len(inputs["time"]) or not np.array_equal(
                ref["time"], inputs["time"]
            ):
                raise ValueError("_in.csv and _ref.csv have different times")
            run = resimulate(fmu, inputs, options)
        except (ValueError, OSError) as exc:
            problems.append(f"{name}: cross-check could not run: {exc}")
            continue
        rel_tol = options.get("RelTol", REL_TOL)
        if not (math.isfinite(rel_tol) and rel_tol >= 0):
            rel_tol = REL_TOL
        finding = first_deviation(ref["time"], run["outputs"], ref, rel_tol)
        if run["error"] and finding is None:
            finding = f"the standalone run failed: {run['error']}"
        elif run["error"]:
            finding += f" (the run then failed: {run['error']})"
        if finding:
            problems.append(f"{fmu}: cross-check against {paths['ref']}: {finding}")
        else:
            print(f"{fmu}: reproduces {paths['ref'].name} ({len(ref['time'])} samples, "
                  f"RelTol {rel_tol:g})")  # fmt: skip
    return problems
