"""The paper's comparison (``ehss compare``): five controllers on four references.

Conditions (the paper's "model uncertainty at most 10 %", disturbances on): each run's
plant has its uncertain parameters scaled by U(1 - f, 1 + f) from a seed
(:func:`ehss_fmu.model.params.perturb`) and friction, load and flow disturbances
(``PAPER_DISTURBANCE``); the plant starts at rest at y_d(0). A run goes through the FMU
system and our master (``via='fmu'``, default) or the in-process loop (``via='core'``);
both have the same sampling semantics and agree to 1e-9.

Indices per run (:mod:`ehss_fmu.metrics`): Me, mu_e, sigma_e over the whole run and over
the steady part (t >= ``t_steady``), max|x|/c for y, v, p_L, u, and RMS of u and du/dt.
Monte Carlo (``runs > 1``) repeats every (controller, reference) pair on ``runs`` plants
(seeds ``seed .. seed + runs - 1``). Every run is a task of :mod:`.engine` on a Dask
cluster (local worker processes, or an existing cluster at ``scheduler``); each run depends
on its job only (its seed, never the worker), results are gathered in job order, so the
tables are byte-identical whatever the cluster. A run that fails (an FMU error, a state
that stops being finite) is a summary with ``error``: a row with its seed and message in
``runs_<reference>.csv``, counted in the Monte Carlo table; the other runs complete.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import platform
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client

from ..control.gains import ALGORITHMS, Bounds
from ..cosim.master import run_ssp
from ..experiment import STEADY_FROM, STEP_SIZE, STOP_TIME
from ..fmi.build import ensure_built
from ..loop import STRESS_REFERENCE, constraint_stress, simulate
from ..metrics import constraint_margins, control_effort, tracking_indices
from ..model.plant import paper_plant
from ..results import RunResult
from ..signals import SIGNALS, make_reference
from . import engine, report
from .paper import LABELS, PAPER_REDUCTION, check_selection
from .progress import Progress


@dataclass(frozen=True)
class Job:
    """One closed-loop run.

    ``overrides`` (``(("controller.ndo_anc.k_1", 150.0), ...)``, FMU runs only) are set
    after the plant drawn from ``seed``. ``ssp_digest`` (filled by :func:`run_jobs`) names
    the package by content, so a worker runs its own local copy of ``ssp``.
    """

    algorithm: str
    reference: str
    seed: int
    duration: float
    uncertainty: float
    via: str
    ssp: str | None = None
    keep_series: bool = False
    t_steady: float = STEADY_FROM
    overrides: tuple[tuple[str, Any], ...] = ()
    ssp_digest: str | None = None


@dataclass
class RunSummary:
    """Figures of one run (SI units) and, optionally, its time series."""

    job: Job
    whole: dict[str, float]
    steady: dict[str, float]
    margins: dict[str, float]
    effort: dict[str, float]
    error: str | None = None
    series: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def violated(self) -> bool:
        """Any constrained state reached its bound (or the run failed)."""
        return self.error is not None or max(self.margins.values()) >= 1.0


def plant_overrides(seed: int, uncertainty: float) -> dict[str, float]:
    """The perturbed, disturbed plant of ``seed`` as FMU parameter values."""
    model = paper_plant(seed, uncertainty)
    return {**dataclasses.asdict(model.params), **dataclasses.asdict(model.disturbance)}


MARGINS = ("y", "v", "p_L", "u")
EFFORT = ("u_rms", "du_rms")
#: FMU runs in one process go one at a time (a worker may run several threads).
_FMU_LOCK = threading.Lock()


def failed_summary(job: Job, message: str) -> RunSummary:
    """The summary of a run that produced no samples: NaN figures and ``message``."""
    return RunSummary(
        job, {}, {}, dict.fromkeys(MARGINS, math.nan), dict.fromkeys(EFFORT, math.nan), message
    )


def run_job(job: Job) -> RunSummary:
    """Run one job and summarise it; never raises (a failure is a summary with ``error``).

    Module-level so that workers import it by name.
    """
    try:
        return _run_job(job)
    except Exception as exc:  # one failed run is a row, never the end of the study
        return failed_summary(job, f"{type(exc).__name__}: {exc}")


def _run_job(job: Job) -> RunSummary:
    ref = make_reference(job.reference)
    bounds = Bounds()
    result: RunResult
    if job.via == "core":
        if job.overrides:
            raise ValueError("overrides need via='fmu'")
        plant = paper_plant(job.seed, job.uncertainty)
        result = simulate(job.algorithm, ref, job.duration, plant=plant)
    else:
        if job.ssp is None:
            raise ValueError("via='fmu' needs the SSP package (Job.ssp)")
        overrides: dict[str, Any] = {
            f"plant.{k}": v for k, v in plant_overrides(job.seed, job.uncertainty).items()
        }
        overrides.update({
            "plant.y_0": ref(0.0)[0],
            "controller.algorithm": job.algorithm,
            "controller.reference": job.reference,
        })  # fmt: skip
        overrides.update(job.overrides)
        for key, value in job.overrides:
            if key.startswith("controller.c_"):
                bounds = bounds.replace(**{key.split(".", 1)[1]: float(value)})
        # On a worker: its local copy, unpacked once per process next to it.
        local = engine.local_ssp(job.ssp_digest) if job.ssp_digest else None
        with _FMU_LOCK:
            if local is None:
                result = run_ssp(job.ssp, overrides=overrides, stop_time=job.duration)
            else:
                result = run_ssp(
                    local,
                    overrides=overrides,
                    stop_time=job.duration,
                    unpacked=local.parent / "unpacked",
                )
    t, y, v, p_L, u, y_d = result.t, result.y, result.v, result.p_L, result.u, result.y_d
    if len(t) == 0:
        return failed_summary(job, result.error or "no samples")
    e = y - y_d
    summary = RunSummary(
        job=job,
        whole=tracking_indices(t, e).as_dict(),
        steady=tracking_indices(t, e, job.t_steady).as_dict() if t[-1] >= job.t_steady else {},
        margins=constraint_margins(y, v, p_L, u, bounds.as_tuple()),
        effort=control_effort(t, u),
        error=result.error,
    )
    if job.keep_series:
        summary.series = {"t": t, "y": y, "v": v, "p_L": p_L, "u": u, "y_d": y_d}
        if "controller.beta_1" in result.names and job.algorithm in ("ndo_anc", "anc", "bc"):
            summary.series["beta_1"] = result["controller.beta_1"]
            summary.series["q2_1"] = result["controller.q2_1"]
    return summary


def run_jobs(
    jobs: list[Job],
    workers: int | None = None,
    progress: Callable[[float], None] | None = None,
    scheduler: str | None = None,
    client: Client | None = None,
) -> list[RunSummary]:
    """Run ``jobs`` on a Dask cluster and return their summaries in job order.

    Parameters
    ----------
    jobs : list of Job
        The runs.
    workers : int, optional
        Local worker processes (default: all cores) when neither ``scheduler`` nor
        ``client`` is given.
    progress : callable, optional
        Called with the fraction of runs done.
    scheduler : str, optional
        Address of an existing Dask scheduler.
    client : Client, optional
        An open client to use (and leave open).
    """
    if not jobs:
        return []
    with engine.connect(scheduler, workers, client) as c:
        return run_on(c, jobs, progress)


def run_on(
    client: Client, jobs: list[Job], progress: Callable[[float], None] | None = None
) -> list[RunSummary]:
    """:func:`run_jobs` on an open client: send the SSPs, map :func:`run_job`."""
    digests = {
        ssp: engine.send_ssp(client, ssp)
        for ssp in dict.fromkeys(j.ssp for j in jobs if j.via == "fmu" and j.ssp)
    }
    jobs = [
        dataclasses.replace(j, ssp_digest=digests[j.ssp])
        if j.via == "fmu" and j.ssp in digests
        else j
        for j in jobs
    ]
    return engine.map_ordered(client, run_job, jobs, progress, failed=failed_summary)


def run_rows(summaries: Iterable[RunSummary], reference: str) -> list[dict[str, Any]]:
    """One row per run of ``reference``: controller, seed, indices, margins, the states
    that left their bound, the error of a failed run."""
    rows = []
    for s in summaries:
        if s.job.reference != reference:
            continue
        rows.append({"controller": LABELS[s.job.algorithm], "seed": s.job.seed, **summary_row(s)})
    return rows


def summary_row(s: RunSummary) -> dict[str, Any]:
    """The figures of one run as table columns (mm for the indices; NaN if missing)."""
    row: dict[str, Any] = {}
    for part, idx in (("", s.steady), ("whole ", s.whole)):
        for key in ("Me", "mu_e", "sigma_e"):
            row[f"{part}{key} [mm]"] = idx.get(key, math.nan) * 1e3
    for key in MARGINS:
        row[f"max|{key}|/c"] = s.margins.get(key, math.nan)
    row["RMS u [V]"] = s.effort.get("u_rms", math.nan)
    row["RMS du/dt [V/s]"] = s.effort.get("du_rms", math.nan)
    row["bounds left"] = " ".join(k for k in MARGINS if s.margins.get(k, math.nan) >= 1.0)
    row["error"] = s.error or ""
    return row


def table_rows(summaries: Iterable[RunSummary], reference: str) -> list[dict[str, Any]]:
    """One row per controller for ``reference`` (single-seed runs), with reduction vs PID."""
    by_alg = {s.job.algorithm: s for s in summaries if s.job.reference == reference}
    pid = by_alg.get("pid")
    rows = []
    for alg in ALGORITHMS:
        if alg not in by_alg:
            continue
        s = by_alg[alg]
        row: dict[str, Any] = {"controller": LABELS[alg]}
        for part, idx in (("", s.steady), ("whole ", s.whole)):
            for key in ("Me", "mu_e", "sigma_e"):
                row[f"{part}{key} [mm]"] = idx.get(key, math.nan) * 1e3
        if pid is not None and pid.steady:
            row["mu_e vs PID [%]"] = 100.0 * (1.0 - s.steady["mu_e"] / pid.steady["mu_e"])
        row["paper [%]"] = PAPER_REDUCTION.get(alg, math.nan)
        for key, value in s.margins.items():
            row[f"max|{key}|/c"] = value
        row["RMS u [V]"] = s.effort["u_rms"]
        row["RMS du/dt [V/s]"] = s.effort["du_rms"]
        row["error"] = s.error or ""
        rows.append(row)
    return rows


def monte_carlo_rows(summaries: Iterable[RunSummary], reference: str) -> list[dict[str, Any]]:
    """Median and 95th percentile of the steady indices (over the runs that completed),
    the runs leaving a bound (failed runs included) and the failed runs."""
    groups: dict[str, list[RunSummary]] = {}
    for s in summaries:
        if s.job.reference == reference:
            groups.setdefault(s.job.algorithm, []).append(s)
    rows = []
    for alg in ALGORITHMS:
        runs = groups.get(alg)
        if not runs:
            continue
        row: dict[str, Any] = {"controller": LABELS[alg], "runs": len(runs)}
        ok = [r for r in runs if r.error is None and r.steady]
        for key in ("Me", "mu_e", "sigma_e"):
            vals = np.array([r.steady[key] for r in ok]) * 1e3
            row[f"{key} median [mm]"] = float(np.median(vals)) if ok else math.nan
            row[f"{key} p95 [mm]"] = float(np.percentile(vals, 95)) if ok else math.nan
        row["runs leaving a bound"] = sum(r.violated for r in runs)
        row["failed runs"] = sum(r.error is not None for r in runs)
        rows.append(row)
    return rows


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    """Rows as CSV (floats with 17 digits, so reruns compare exactly)."""
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    return path


def tool_versions() -> dict[str, str]:
    """Versions of what produced the results."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("ehss-fmu", "numpy", "scipy", "fmpy", "pythonfmu", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def stress_scenario() -> dict[str, RunSummary]:
    """BC vs NDO-ANC in :func:`ehss_fmu.loop.constraint_stress` (in-process)."""
    out = {}
    for alg in ("bc", "ndo_anc"):
        r = constraint_stress(alg)
        job = Job(alg, STRESS_REFERENCE, -1, float(r.t[-1]), 0.0, "core", keep_series=True)
        out[alg] = RunSummary(
            job, r.indices().as_dict(), r.indices(0.5).as_dict(),
            r.margins(), r.effort(), r.error,
            {"t": r.t, "y": r.y, "v": r.v, "p_L": r.p_L, "u": r.u, "y_d": r.y_d},
        )  # fmt: skip
    return out


def compare(
    out: Path,
    references: list[str] | None = None,
    controllers: list[str] | None = None,
    duration: float = STOP_TIME,
    uncertainty: float = 0.1,
    seed: int = 0,
    runs: int = 1,
    via: str = "fmu",
    workers: int | None = None,
    t_steady: float = STEADY_FROM,
    progress: Callable[[float], None] | None = None,
    build_dir: Path | None = None,
    scheduler: str | None = None,
    client: Client | None = None,
) -> dict[str, Any]:
    """Run the comparison and write tables, figures and ``report.md`` into ``out``.

    The runs go to the Dask cluster at ``scheduler``, to ``client``, or to a local cluster
    of ``workers`` processes (default: all cores); see :func:`run_jobs`. Files: per
    reference ``table_<ref>``, ``runs_<ref>.csv`` (every run, with its seed and error) and,
    for ``runs > 1``, ``montecarlo_<ref>`` (CSV and Markdown); figures; ``report.md``.
    """
    references = references or list(SIGNALS)
    controllers = controllers or list(ALGORITHMS)
    check_selection(references, controllers)
    if via not in ("fmu", "core"):
        raise ValueError(f"via = {via!r} is unknown; allowed: fmu, core")
    if runs < 1:
        raise ValueError(f"runs = {runs} must be >= 1")
    ssp = None
    if via == "fmu":
        ssp = str(ensure_built(build_dir or Path("build"))["ssp"])
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        Job(c, r, seed + i, duration, uncertainty, via, ssp, i == 0, t_steady)
        for i in range(runs) for r in references for c in controllers
    ]  # fmt: skip
    with engine.connect(scheduler, workers, client) as c:
        n_workers = engine.workers_of(c)
        t0 = time.perf_counter()
        summaries = run_on(c, jobs, progress)
        elapsed = time.perf_counter() - t0
    first = [s for s in summaries if s.job.seed == seed]
    tables = {}
    for ref in references:
        rows = table_rows(first, ref)
        tables[ref] = rows
        write_csv(rows, out / f"table_{ref}.csv")
        (out / f"table_{ref}.md").write_text(report.format_rows(rows) + "\n")
    for ref in references:
        write_csv(run_rows(summaries, ref), out / f"runs_{ref}.csv")
    mc = {}
    if runs > 1:
        for ref in references:
            rows = monte_carlo_rows(summaries, ref)
            mc[ref] = rows
            write_csv(rows, out / f"montecarlo_{ref}.csv")
            (out / f"montecarlo_{ref}.md").write_text(report.format_rows(rows) + "\n")
    figures = report.figures(first, references, out)
    stress = stress_scenario()
    figures["stress"] = report.stress_figure(stress, out / "stress.png")
    conditions = {
        "duration [s]": duration, "step [s]": STEP_SIZE, "order": "jacobi", "via": via,
        "uncertainty": uncertainty, "seed": seed, "runs": runs, "steady part from [s]": t_steady,
        "workers": n_workers, "scheduler": scheduler or "local", "wall time [s]": round(elapsed, 1),
        "command": " ".join(["ehss", *sys.argv[1:]]) if sys.argv else "",
    }  # fmt: skip
    report.write_report(out / "report.md", tables, mc, figures, conditions, stress, tool_versions())
    return {
        "tables": tables,
        "montecarlo": mc,
        "figures": figures,
        "elapsed": elapsed,
        "summaries": summaries,
        "stress": stress,
    }


def compare_command(
    out: Path,
    references: list[str],
    controllers: list[str],
    duration: float,
    uncertainty: float,
    seed: int,
    runs: int,
    via: str,
    workers: int | None,
    build_dir: Path,
    scheduler: str | None = None,
    t_steady: float = STEADY_FROM,
) -> int:
    """``ehss compare``: run the comparison, print its tables; 2 for a bad argument."""
    n_jobs = runs * len(references) * len(controllers)
    try:
        result = compare(
            out,
            references,
            controllers,
            duration,
            uncertainty,
            seed,
            runs,
            via,
            workers,
            t_steady,
            progress=Progress(f"{runs} x comparison", total=n_jobs),
            build_dir=build_dir,
            scheduler=scheduler,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for ref, rows in result["tables"].items():
        print(f"\n## {ref}\n")
        print(report.format_rows(rows))
    for ref, rows in result["montecarlo"].items():
        print(f"\n## Monte Carlo: {ref}\n")
        print(report.format_rows(rows))
    print(f"\nwrote {out / 'report.md'} ({result['elapsed']:.1f} s)")
    return 0
