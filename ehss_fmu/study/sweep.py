"""Parameter sweeps (``ehss sweep``): cases x controllers x references x seeds.

A case is a set of FMU parameter values (``{"controller.ndo_anc.k_1": 150, "plant.m": 20}``):
the grid of ``--set NAME=V1,V2,...`` options (every combination; the first name varies
slowest) or the rows of a CSV whose header holds the names. Every (case, controller,
reference, seed) is one run through the FMUs and our master: the plant drawn from the seed
(:func:`ehss_fmu.study.compare.plant_overrides`), then the case's values, which win. The
runs go through the engine of ``ehss compare`` (:func:`ehss_fmu.study.compare.run_jobs`):
same cluster options, same determinism (each run depends on its job only, rows in job
order), same failure rows (``error`` holds the message, the figures are NaN).

Output: ``sweep.csv`` (one row per run: case, the values, controller, reference, seed,
indices, margins, effort, error) and, for one or two swept names, ``sweep.png``: the median
over seeds of one steady index against the value (one name) or as a heat map (two names),
per controller and reference.
"""

from __future__ import annotations

import csv
import itertools
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client

from ..experiment import STEADY_FROM, STOP_TIME
from ..fmi.build import ensure_built, table
from .compare import Job, RunSummary, run_jobs, summary_row, write_csv
from .paper import check_selection
from .plots import pyplot
from .progress import Progress

#: Set by every run itself (use --controllers / --references).
RESERVED = ("controller.algorithm", "controller.reference")
METRICS = ("Me", "mu_e", "sigma_e")


def parse_value(raw: str) -> Any:
    """``'100'`` -> 100, ``'1.5e3'`` -> 1500.0, anything else stays a string."""
    text = raw.strip()
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            continue
    return text


def parse_set(text: str) -> tuple[str, list[Any]]:
    """``'plant.m=18,20,22'`` -> ``('plant.m', [18, 20, 22])``."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip() or not values.strip():
        raise ValueError(f"--set expects component.variable=v1,v2,..., got {text!r}")
    return name.strip(), [parse_value(v) for v in values.split(",")]


def grid(sets: Iterable[tuple[str, list[Any]]]) -> list[dict[str, Any]]:
    """Every combination of the values, the first name varying slowest."""
    sets = list(sets)
    names = [name for name, _ in sets]
    if len(set(names)) != len(names):
        raise ValueError(f"a name is set twice: {', '.join(names)}")
    combos = itertools.product(*(values for _, values in sets))
    return [dict(zip(names, combo, strict=True)) for combo in combos]


def read_cases(path: Path) -> list[dict[str, Any]]:
    """The cases of a CSV file: a header of names, one case per row."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no cases (a header of names and one row per case)")
    return [{k.strip(): parse_value(v) for k, v in row.items()} for row in rows]


def fmu_parameters() -> dict[str, set[str]]:
    """Names of the parameters a case may set, per component."""
    return {
        comp: {v.name for v in table(comp) if v.causality == "parameter"}
        for comp in ("plant", "controller")
    }


def check_cases(cases: list[dict[str, Any]]) -> None:
    """Raise ValueError naming the first unknown or reserved name."""
    if not cases:
        raise ValueError("no cases: give --set NAME=V1,V2,... or --cases FILE.csv")
    params = fmu_parameters()
    for name in dict.fromkeys(k for case in cases for k in case):
        comp, _, var = name.partition(".")
        if name in RESERVED:
            raise ValueError(f"{name} is set by each run; use --controllers / --references")
        if comp not in params or var not in params[comp]:
            close = [
                f"{c}.{n}" for c, names in params.items() for n in sorted(names)
                if n.split(".")[-1] == var.split(".")[-1]
            ][:3]  # fmt: skip
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(f"{name!r} is no plant or controller parameter{hint}")


def sweep_jobs(
    cases: list[dict[str, Any]],
    controllers: list[str],
    references: list[str],
    seeds: list[int],
    duration: float,
    uncertainty: float,
    ssp: str,
    t_steady: float = STEADY_FROM,
) -> list[Job]:
    """One FMU job per (case, controller, reference, seed), in that nesting order."""
    return [
        Job(c, r, s, duration, uncertainty, "fmu", ssp, False, t_steady, tuple(case.items()))
        for case in cases for c in controllers for r in references for s in seeds
    ]  # fmt: skip


def sweep_rows(cases: list[dict[str, Any]], summaries: list[RunSummary]) -> list[dict[str, Any]]:
    """One row per run: case index, the case's values, controller, reference, seed, figures."""
    names = list(dict.fromkeys(k for case in cases for k in case))
    index: dict[tuple[tuple[str, Any], ...], int] = {}
    for i, case in enumerate(cases):
        index.setdefault(tuple(case.items()), i)
    rows = []
    for s in summaries:
        case = dict(s.job.overrides)
        row: dict[str, Any] = {"case": index[s.job.overrides]}
        row.update({name: case.get(name, "") for name in names})
        row.update({"controller": s.job.algorithm, "reference": s.job.reference})
        row["seed"] = s.job.seed
        row.update(summary_row(s))
        rows.append(row)
    return rows


def medians(
    rows: list[dict[str, Any]], names: list[str], column: str
) -> dict[tuple[Any, ...], float]:
    """Median over seeds of ``column`` (NaN of failed runs left out; NaN if all failed)
    per (controller, reference, *values of ``names``)."""
    groups: dict[tuple[Any, ...], list[float]] = {}
    for r in rows:
        key = (r["controller"], r["reference"], *(r[n] for n in names))
        groups.setdefault(key, []).append(r[column])
    out = {}
    for key, values in groups.items():
        finite = [v for v in values if math.isfinite(v)]
        out[key] = float(np.median(finite)) if finite else math.nan
    return out


def sweep_figure(
    rows: list[dict[str, Any]],
    names: list[str],
    metric: str,
    path: Path,
    t_steady: float = STEADY_FROM,
) -> Path | None:
    """Median over seeds of ``metric`` (steady, mm) against one name (lines) or two (heat
    map), one panel per controller and reference; None for more than two names."""
    if not 1 <= len(names) <= 2:
        return None
    med = medians(rows, names, f"{metric} [mm]")
    pairs = list(dict.fromkeys((r["controller"], r["reference"]) for r in rows))
    label = f"{metric} [mm] (t >= {t_steady:g} s, median over seeds)"
    plt = pyplot()
    if len(names) == 1:
        fig, ax = plt.subplots(figsize=(7, 4))
        values = list(dict.fromkeys(r[names[0]] for r in rows))
        for alg, ref in pairs:
            ax.plot(values, [med[(alg, ref, v)] for v in values], "o-", label=f"{alg}, {ref}")
        ax.set_xlabel(names[0])
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    else:
        ys = list(dict.fromkeys(r[names[0]] for r in rows))
        xs = list(dict.fromkeys(r[names[1]] for r in rows))
        fig, axes = plt.subplots(1, len(pairs), figsize=(4.8 * len(pairs), 4), squeeze=False)
        for ax, (alg, ref) in zip(axes[0], pairs, strict=True):
            cells = np.array([[med.get((alg, ref, y, x), np.nan) for x in xs] for y in ys])
            image = ax.imshow(cells, origin="lower", aspect="auto", cmap="viridis")
            for (i, j), value in np.ndenumerate(cells):
                if math.isfinite(value):
                    color = "k" if image.norm(value) > 0.5 else "w"
                    ax.text(j, i, f"{value:.3g}", ha="center", va="center", color=color, fontsize=7)
            ax.set_xticks(range(len(xs)), [str(x) for x in xs], rotation=30)
            ax.set_yticks(range(len(ys)), [str(y) for y in ys])
            ax.set_xlabel(names[1])
            ax.set_ylabel(names[0])
            ax.set_title(f"{alg}, {ref}", fontsize=9)
            fig.colorbar(image, ax=ax, label=label)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sweep(
    out: Path,
    cases: list[dict[str, Any]],
    references: list[str] | None = None,
    controllers: list[str] | None = None,
    seed: int = 0,
    runs: int = 1,
    duration: float = STOP_TIME,
    uncertainty: float = 0.1,
    metric: str = "mu_e",
    workers: int | None = None,
    scheduler: str | None = None,
    client: Client | None = None,
    build_dir: Path | None = None,
    progress: Callable[[float], None] | None = None,
    t_steady: float = STEADY_FROM,
) -> dict[str, Any]:
    """Run every case on every controller, reference and seed; write ``sweep.csv``
    (and ``sweep.png``) into ``out``.

    Parameters
    ----------
    out : Path
        Output folder.
    cases : list of dict
        FMU parameter values per case (:func:`grid`, :func:`read_cases`).
    references, controllers : list of str, optional
        Default: ``sine`` and ``ndo_anc``.
    seed, runs : int
        Plants ``seed .. seed + runs - 1`` (parameters within +-``uncertainty``).
    metric : {'Me', 'mu_e', 'sigma_e'}
        The steady index the figure shows.
    workers, scheduler, client
        The cluster (:func:`ehss_fmu.study.compare.run_jobs`).

    Returns
    -------
    dict
        ``rows`` (as written), ``csv``, ``figure`` (None for more than two names),
        ``elapsed`` [s], ``summaries``.
    """
    references = references or ["sine"]
    controllers = controllers or ["ndo_anc"]
    check_selection(references, controllers)
    if runs < 1:
        raise ValueError(f"runs = {runs} must be >= 1")
    if metric not in METRICS:
        raise ValueError(f"metric {metric!r} is unknown; allowed: {', '.join(METRICS)}")
    check_cases(cases)
    ssp = str(ensure_built(build_dir or Path("build"))["ssp"])
    seeds = list(range(seed, seed + runs))
    jobs = sweep_jobs(cases, controllers, references, seeds, duration, uncertainty, ssp, t_steady)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summaries = run_jobs(jobs, workers, progress, scheduler, client)
    elapsed = time.perf_counter() - t0
    rows = sweep_rows(cases, summaries)
    names = list(dict.fromkeys(k for case in cases for k in case))
    csv_path = write_csv(rows, out / "sweep.csv")
    figure = sweep_figure(rows, names, metric, out / "sweep.png", t_steady)
    return {
        "rows": rows,
        "csv": csv_path,
        "figure": figure,
        "elapsed": elapsed,
        "summaries": summaries,
    }


def sweep_command(
    out: Path,
    sets: list[str],
    cases_file: Path | None,
    references: list[str],
    controllers: list[str],
    seed: int,
    runs: int,
    duration: float,
    uncertainty: float,
    metric: str,
    workers: int | None,
    scheduler: str | None,
    build_dir: Path,
    t_steady: float = STEADY_FROM,
) -> int:
    """``ehss sweep``: run the cases, write ``sweep.csv`` (+ figure); 2 for a bad argument."""
    try:
        if sets and cases_file:
            raise ValueError("give either --set options or --cases, not both")
        cases = read_cases(cases_file) if cases_file else grid(parse_set(s) for s in sets)
        n_jobs = len(cases) * len(references) * len(controllers) * runs
        result = sweep(
            out,
            cases,
            references,
            controllers,
            seed,
            runs,
            duration,
            uncertainty,
            metric,
            workers,
            scheduler,
            build_dir=build_dir,
            progress=Progress(f"sweep of {len(cases)} cases", total=n_jobs),
            t_steady=t_steady,
        )
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    failed = sum(bool(r["error"]) for r in result["rows"])
    print(f"{len(result['rows'])} runs ({failed} failed) in {result['elapsed']:.1f} s")
    print(f"wrote {result['csv']}")
    if result["figure"] is not None:
        print(f"wrote {result['figure']}")
    return 0
