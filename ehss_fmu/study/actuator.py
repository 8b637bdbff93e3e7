"""The actuator robustness map (``ehss compare --scenario actuator``).

Every real EHSS has a servo valve whose bandwidth is known only roughly. The map runs
each controller on the virtual rig's conditions (:data:`.tuning.SCENARIOS` ``rig``: +-10 %
plant, Stribeck friction and disturbances, noisy quantised y and p_L sensors, the velocity
estimated, 1 ms Jacobi) with the rig's servo valve replaced by a real valve of natural
frequency ``f_real`` [Hz] and damping ``zeta`` (``f_real = 0``: an ideal valve), against
what the controllers are told about it (``declared``):

- ``nothing``: every controller with its default parameter set (the paper's; NDO-ANC with
  no valve model, ``ndo_anc.valve_omega = 0``);
- ``truth``, ``half``, ``double``: every controller with its rig parameter set (the gains
  tuned on the rig, whose valve is a servo valve), NDO-ANC's valve model set to the real
  valve's omega (``truth``; on an ideal valve: none), half or twice it, with the real zeta.

Per run: ``worst`` = max over y, v, p_L, u of max|x|/c (true states), Me, mu_e, sigma_e [mm]
of the true position over the steady part. A run that leaves 1.5 times a bound is stopped
there (:data:`STOP_BEYOND`) and counts as diverged, with ``worst`` >= 1.5. ``t_mode`` [s] is
when NDO-ANC latched its lag mode (nan: it did not; docs/design.md, "The lag mode").

The targets a design is judged by (:func:`region`):

- (a) a declared valve within a factor 2 of the real one, either side (``truth``, ``half``,
  ``double``), real valves 30-500 Hz or ideal (``truth`` only);
- (b) nothing declared and a real valve of >= 200 Hz, or an ideal one;
- elsewhere the model is grossly wrong (e.g. nothing declared on a 60 Hz valve).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..control.factory import default_gains, make_controller
from ..control.gains import ALGORITHMS, VALVE_DESIGN, NDOANCGains, rig_gains
from ..loop import simulate
from ..markdown import markdown_table
from ..model.params import ValveParams
from ..results import RunResult
from . import engine
from .compare import write_csv
from .paper import LABELS, check_selection
from .plots import pyplot
from .progress import Progress
from .tuning import SCENARIOS, format_seeds, parse_seeds

#: The real valves' natural frequencies [Hz] (0: ideal) and dampings of the map.
VALVES_HZ: tuple[float, ...] = (0.0, 500.0, 300.0, 200.0, 150.0, 100.0, 64.0, 45.0, 30.0)
ZETAS: tuple[float, ...] = (0.5, 0.7, 1.0)
#: What the controllers are told about the valve (module docstring).
DECLARED: tuple[str, ...] = ("nothing", "truth", "half", "double")
_DECLARED_FACTOR = {"truth": 1.0, "half": 0.5, "double": 2.0}
#: NDO-ANC's valve design (``VALVE_DESIGN``) as a case's changes: its fields but the valve,
#: which the declared model sets (the valve design on the map, in the tools and tests).
VALVE_DESIGN_CHANGES: tuple[tuple[str, Any], ...] = tuple(
    (k, v) for k, v in VALVE_DESIGN.items() if k not in ("valve_omega", "valve_zeta")
)
#: A run is stopped, and counted as diverged, once a state is this far past its bound.
STOP_BEYOND = 1.5
#: Default draws: held out from every tuning's training and test draws.
DEFAULT_TEST = "3000-3003"
#: The regions of :func:`region`, in report order.
REGIONS = {
    "a": "(a) declared within 2x of the real valve",
    "b": "(b) nothing declared, real valve >= 200 Hz or ideal",
    "outside": "outside (a) and (b): the model grossly wrong",
}


@dataclass(frozen=True)
class Case:
    """One run of the map: a controller on a reference and draw, with a real valve
    (``f_real`` [Hz], 0 = ideal; ``zeta``) and what it is told about it (``declared``);
    ``changes`` are NDO-ANC parameters set on top of its set (an ablation)."""

    algorithm: str
    reference: str
    seed: int
    f_real: float
    zeta: float
    declared: str
    changes: tuple[tuple[str, Any], ...] = ()


def region(f_real: float, declared: str) -> str:
    """The target region (``'a'``, ``'b'`` or ``'outside'``) of a real valve [Hz, 0 =
    ideal] under a declared model (module docstring)."""
    if declared == "nothing":
        return "b" if f_real == 0.0 or f_real >= 200.0 else "outside"
    if f_real == 0.0:
        return "a" if declared == "truth" else "outside"
    return "a" if 30.0 <= f_real <= 500.0 else "outside"


def gains_for(
    algorithm: str,
    declared: str,
    f_real: float,
    zeta: float,
    changes: tuple[tuple[str, Any], ...] = (),
) -> Any:
    """The parameter set ``algorithm`` runs with under ``declared`` (module docstring),
    with ``changes`` (NDO-ANC parameter, value) set last on NDO-ANC's."""
    if declared == "nothing":
        gains = default_gains(algorithm)
    else:
        gains = rig_gains(algorithm)
        if algorithm == "ndo_anc":
            omega = 2.0 * math.pi * f_real * _DECLARED_FACTOR[declared]
            if omega == 0.0:
                gains = gains.replace(valve_omega=0.0)
            else:
                gains = gains.replace(valve_omega=omega, valve_zeta=zeta)
    if algorithm == "ndo_anc" and changes:
        gains = gains.replace(**dict(changes))
    return gains


def parse_changes(items: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """``['rho_3=0', 'valve_spool_input=0']`` -> checked (name, value) pairs of NDO-ANC's
    parameters; ``ValueError`` naming an unknown name or a value outside its range."""
    out = []
    fields = {f.name: f for f in dataclasses.fields(NDOANCGains)}
    for item in items:
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not sep or name not in fields:
            raise ValueError(f"--ndo-anc {item!r}: expected NAME=VALUE with NAME a field of "
                             "NDOANCGains (docs/variables.md, NDO-ANC's parameters)")  # fmt: skip
        try:
            value = type(fields[name].default)(float(raw))
        except ValueError:
            raise ValueError(f"--ndo-anc {name}: {raw!r} is not a number") from None
        out.append((name, value))
    NDOANCGains().replace(**dict(out)).validate(prefix="ndo_anc.")
    return tuple(out)


def cases(
    valves_hz: Sequence[float],
    zetas: Sequence[float],
    declared: Sequence[str],
    references: Sequence[str],
    algorithms: Sequence[str],
    seeds: Sequence[int],
    changes: tuple[tuple[str, Any], ...] = (),
) -> list[Case]:
    """Every run of the map (an ideal valve once, not per zeta; ``half`` and ``double`` of
    an ideal valve do not exist and are left out)."""
    out = []
    for f_real in valves_hz:
        for zeta in zetas if f_real > 0.0 else zetas[:1]:
            for model in declared:
                if f_real == 0.0 and model in ("half", "double"):
                    continue
                for ref in references:
                    for seed in seeds:
                        for alg in algorithms:
                            out.append(Case(alg, ref, seed, f_real, zeta, model, changes))
    return out


def simulate_case(case: Case) -> RunResult:
    """The closed-loop run of ``case``: the rig's draw with the case's real valve, the
    controller with its set for the declared model, stopped past :data:`STOP_BEYOND`."""
    sc = SCENARIOS["rig"]
    omega = 2.0 * math.pi * case.f_real
    valve = ValveParams(omega, case.zeta) if omega > 0.0 else ValveParams()
    plant = dataclasses.replace(sc.draw(case.seed), valve=valve)
    gains = gains_for(case.algorithm, case.declared, case.f_real, case.zeta, case.changes)
    ctrl = make_controller(case.algorithm, gains, velocity_source=sc.velocity_source)
    return simulate(
        ctrl,
        case.reference,
        sc.t_end,
        plant=plant,
        sensors=sc.sensors(case.seed),
        stop_beyond=STOP_BEYOND,
    )


def _case_row(case: Case) -> dict[str, Any]:
    """The fields of ``case`` as a result row's first columns, with its region."""
    row: dict[str, Any] = dataclasses.asdict(case)
    row["changes"] = " ".join(f"{k}={v}" for k, v in case.changes)
    row["region"] = region(case.f_real, case.declared)
    return row


def run_case(case: Case) -> dict[str, Any]:
    """One run of the map (a Dask task's item): the case's fields and its figures."""
    sc = SCENARIOS["rig"]
    r = simulate_case(case)
    row = _case_row(case)
    worst = max(r.margins().values())
    diverged = r.error is not None or not math.isfinite(worst)
    row["worst"] = max(worst, STOP_BEYOND) if diverged and math.isfinite(worst) else worst
    if diverged:
        row.update(Me=math.inf, mu_e=math.inf, sigma_e=math.inf)
    else:
        ind = r.indices(sc.steady_from)
        row.update(Me=ind.Me * 1e3, mu_e=ind.mu_e * 1e3, sigma_e=ind.sigma_e * 1e3)
    row["diverged"] = diverged
    row["inside"] = not diverged and worst < 1.0
    # NDO-ANC's lag mode: when it latched (nan: never; the others have none).
    names = r.data.dtype.names
    mode = r["controller.mode"] if "controller.mode" in names else np.zeros(1)
    row["t_mode"] = float(r["time"][np.argmax(mode > 0.0)]) if mode.max() > 0.0 else math.nan
    row["message"] = r.error or ""
    return row


def failed_case(case: Case, message: str) -> dict[str, Any]:
    """The row of a run whose task raised: diverged, with the message."""
    row = _case_row(case)
    row.update(worst=math.inf, Me=math.inf, mu_e=math.inf, sigma_e=math.inf, diverged=True,
               inside=False, t_mode=math.nan, message=message)  # fmt: skip
    return row


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else math.nan


def cut_cell(rows: list[dict[str, Any]]) -> str:
    """'largest max x/c / median mu_e [mm]' of runs on one cut of the map, or 'DIV (n/N)'
    with the diverged runs (the ablation tools' cells)."""
    diverged = sum(r["diverged"] for r in rows)
    if diverged:
        return f"DIV ({diverged}/{len(rows)})"
    return f"{max(r['worst'] for r in rows):.2f} / {_median([r['mu_e'] for r in rows]):.3g}"


def _valve_label(f_real: float) -> str:
    return "ideal" if f_real == 0.0 else f"{f_real:g}"


def map_table(rows: list[dict[str, Any]], references: Sequence[str]) -> list[dict[str, Any]]:
    """Per (declared, real valve, zeta, controller): the worst max|x|/c over references
    and draws, the runs that diverged, the median mu_e [mm] per reference over the draws."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["declared"], r["f_real"], r["zeta"], r["algorithm"])].append(r)
    out = []
    for (model, f_real, zeta, alg), sel in groups.items():
        row: dict[str, Any] = {
            "declared": model,
            "real valve [Hz]": _valve_label(f_real),
            "zeta": zeta,
            "region": region(f_real, model),
            "controller": LABELS[alg],
            "max x/c": max(r["worst"] for r in sel),
            "diverged": sum(r["diverged"] for r in sel),
            "runs": len(sel),
        }
        for ref in references:
            row[f"mu_e {ref} [mm]"] = _median([r["mu_e"] for r in sel if r["reference"] == ref])
        out.append(row)
    return out


def summary_table(rows: list[dict[str, Any]], candidate: str = "ndo_anc") -> list[dict[str, Any]]:
    """Per (declared, real valve), dampings and references pooled: ``candidate``'s largest
    max|x|/c, its diverged runs and median mu_e [mm], beside the controller with the lowest
    median mu_e of the others and every other controller's largest max|x|/c."""
    groups: dict[tuple, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[(r["declared"], r["f_real"])][r["algorithm"]].append(r)
    order = {m: i for i, m in enumerate(DECLARED)}
    out = []
    for (model, f_real), by_alg in sorted(
        groups.items(), key=lambda kv: (order[kv[0][0]], -(kv[0][1] or math.inf))
    ):
        own = by_alg.get(candidate, [])
        others = {
            a: _median([r["mu_e"] for r in sel]) for a, sel in by_alg.items() if a != candidate
        }
        best = min(others, key=others.get) if others else None
        row: dict[str, Any] = {
            "declared": model,
            "real valve [Hz]": _valve_label(f_real),
            "region": region(f_real, model),
            f"{LABELS[candidate]} max x/c": max((r["worst"] for r in own), default=math.nan),
            "diverged": f"{sum(r['diverged'] for r in own)}/{len(own)}",
            "lag mode": f"{sum(r['t_mode'] == r['t_mode'] for r in own)}/{len(own)}",
            "mu_e median [mm]": _median([r["mu_e"] for r in own]),
            "best other": LABELS[best] if best else "",
            "its mu_e median [mm]": others[best] if best else math.nan,
        }
        for alg, sel in by_alg.items():
            if alg != candidate:
                row[f"{LABELS[alg]} max x/c"] = max(r["worst"] for r in sel)
        out.append(row)
    return out


def targets(rows: list[dict[str, Any]], candidate: str = "ndo_anc") -> list[dict[str, Any]]:
    """Per region: how ``candidate`` meets the targets over its (declared, valve) cases.

    Counts the cases, the runs of ``candidate`` that left a bound or diverged, and the
    (case, reference) pairs on which its median mu_e over the draws is the lowest of all
    controllers, and the single runs (case, reference, draw) on which it is.
    """
    by_case: dict[tuple, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        key = (r["declared"], r["f_real"], r["zeta"], r["reference"])
        by_case[key][r["algorithm"]][r["seed"]] = r["mu_e"]
    out = []
    for reg, title in REGIONS.items():
        sel = [r for r in rows if r["region"] == reg and r["algorithm"] == candidate]
        if not sel:
            continue
        pairs = [k for k in by_case if region(k[1], k[0]) == reg]
        lowest_median = lowest_single = singles = 0
        for key in pairs:
            runs = by_case[key]
            if candidate not in runs or len(runs) < 2:
                continue
            own = runs[candidate]
            others = [a for a in runs if a != candidate]
            if all(_median(list(own.values())) < _median(list(runs[a].values())) for a in others):
                lowest_median += 1
            for seed, value in own.items():
                singles += 1
                lowest_single += all(value < runs[a].get(seed, math.inf) for a in others)
        cases_in = {(r["declared"], r["f_real"], r["zeta"]) for r in sel}
        out.append({
            "region": title,
            "cases": len(cases_in),
            f"{LABELS[candidate]} runs": len(sel),
            "left a bound": sum(not r["inside"] for r in sel),
            "diverged": sum(r["diverged"] for r in sel),
            "largest max x/c": max(r["worst"] for r in sel),
            "lowest median mu_e": f"{lowest_median}/{len(pairs)}",
            "lowest mu_e, single draws": f"{lowest_single}/{singles}",
        })  # fmt: skip
    return out


def map_figure(
    rows: list[dict[str, Any]], declared: Sequence[str], algorithms: Sequence[str], path: Path
) -> Path:
    """max|x|/c (top) and the median mu_e over references and draws (bottom) against the
    real valve's bandwidth, one column per declared model, one line per controller (zeta
    0.7 solid; other dampings as markers). An ideal valve is drawn at the right edge."""
    plt = pyplot()
    fig, axes = plt.subplots(2, len(declared), figsize=(3.6 * len(declared), 6.2), squeeze=False)
    finite = [r["f_real"] for r in rows if r["f_real"] > 0.0]
    ideal_x = 2.0 * max(finite) if finite else 1000.0
    colours = {alg: f"C{i}" for i, alg in enumerate(algorithms)}
    markers = {0.5: "v", 0.7: "o", 1.0: "^"}
    for col, model in enumerate(declared):
        top, bottom = axes[0][col], axes[1][col]
        for alg in algorithms:
            sel = [r for r in rows if r["declared"] == model and r["algorithm"] == alg]
            for zeta in sorted({r["zeta"] for r in sel}):
                pts = defaultdict(list)
                for r in sel:
                    if r["zeta"] == zeta or r["f_real"] == 0.0:
                        pts[r["f_real"] or ideal_x].append(r)
                xs = sorted(pts)
                worst = [min(max(r["worst"] for r in pts[x]), 2.0) for x in xs]
                mu = [_median([r["mu_e"] for r in pts[x]]) for x in xs]
                mu = [m if math.isfinite(m) else np.nan for m in mu]
                style = dict(color=colours[alg], marker=markers.get(zeta, "s"), ms=4)
                label = LABELS[alg] if zeta == 0.7 or len(markers) == 1 else None
                ls = "-" if zeta == 0.7 else "none"
                top.plot(xs, worst, ls=ls, label=label, **style)
                bottom.plot(xs, mu, ls=ls, **style)
        top.axhline(1.0, color="k", lw=0.8, ls="--")
        top.set_title(f"declared: {model}")
        top.set_ylim(0.0, 2.05)
        bottom.set_yscale("log")
        present = {r["f_real"] for r in rows if r["declared"] == model}
        ticks = sorted(f for f in present if f > 0.0)
        labels = [f"{t:g}" for t in ticks]
        if 0.0 in present:
            ticks, labels = [*ticks, ideal_x], [*labels, "ideal"]
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.grid(True, alpha=0.3, which="both")
            ax.set_xticks(ticks)
            ax.set_xticklabels(labels, fontsize=7)
            ax.minorticks_off()
        bottom.set_xlabel("real valve [Hz]")
    axes[0][0].set_ylabel("max |x| / c  (clipped at 2)")
    axes[1][0].set_ylabel("median mu_e [mm]")
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle("Actuator map: markers v / o / ^ = valve zeta 0.5 / 0.7 / 1.0; a diverged run "
                 f"is stopped at {STOP_BEYOND:g}x a bound", fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def actuator_study(
    out: Path,
    test: Sequence[int],
    algorithms: Sequence[str] = ALGORITHMS,
    references: Sequence[str] | None = None,
    valves_hz: Sequence[float] = VALVES_HZ,
    zetas: Sequence[float] = ZETAS,
    declared: Sequence[str] = DECLARED,
    workers: int | None = None,
    scheduler: str | None = None,
    changes: tuple[tuple[str, Any], ...] = (),
) -> list[dict[str, Any]]:
    """Run the actuator map.

    Parameters
    ----------
    out : Path
        Folder for ``actuator_runs.csv``, ``actuator_map.csv``, ``actuator_report.md`` and
        ``actuator_map.png``.
    test : sequence of int
        Draws (plant and noise seeds).
    algorithms, references : sequence of str
        Controllers and references (default: the rig's references).
    valves_hz : sequence of float
        Real valves' natural frequencies [Hz], 0 = ideal; each >= 0.
    zetas : sequence of float
        Real valves' dampings, each > 0.
    declared : sequence of str
        Declared models, of :data:`DECLARED`.
    workers, scheduler
        The cluster (:func:`.engine.connect`).
    changes : tuple of (str, value)
        NDO-ANC parameters set on top of its set in every run (:func:`parse_changes`).

    Returns
    -------
    list of dict
        The per-region target rows (:func:`targets`).
    """
    sc = SCENARIOS["rig"]
    references = tuple(references or sc.references)
    check_selection(references, algorithms)
    for f in valves_hz:
        if not (f >= 0.0 and math.isfinite(f)):
            raise ValueError(f"real valve {f!r} Hz: allowed a frequency >= 0 (0 = ideal)")
    for z in zetas:
        if not (z > 0.0 and math.isfinite(z)):
            raise ValueError(f"real valve zeta {z!r}: allowed (0, inf)")
    for model in declared:
        if model not in DECLARED:
            raise ValueError(f"declared model {model!r} is unknown; allowed: {', '.join(DECLARED)}")
    todo = cases(valves_hz, zetas, declared, references, algorithms, test, changes)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    progress = Progress("actuator map", total=len(todo))
    with engine.connect(scheduler=scheduler, workers=workers) as client:
        rows = engine.map_ordered(client, run_case, todo, progress=progress, failed=failed_case)
    elapsed = time.perf_counter() - t0
    table = map_table(rows, references)
    goals = targets(rows)
    summary = summary_table(rows)
    write_csv(rows, out / "actuator_runs.csv")
    write_csv(table, out / "actuator_map.csv")
    figure = map_figure(rows, declared, algorithms, out / "actuator_map.png")
    lines = [
        "# The actuator map",
        "",
        f"The virtual rig's conditions with the real servo valve varied: {sc.description}; "
        f"real valves {', '.join('ideal' if f == 0 else f'{f:g} Hz' for f in valves_hz)}, "
        f"zeta {', '.join(f'{z:g}' for z in zetas)}; declared {', '.join(declared)} "
        f"(ehss_fmu.study.actuator). References {', '.join(references)}; {sc.t_end:g} s "
        f"runs, indices of the true position over t >= {sc.steady_from:g} s, in mm. Draws "
        f"{format_seeds(test)}. A run past {STOP_BEYOND:g}x a bound is stopped and counts "
        f"as diverged. {len(rows)} runs, {elapsed:.0f} s."
        + (f" NDO-ANC with {rows[0]['changes']}." if changes else ""),
        "",
        "## The targets, per region (NDO-ANC)",
        "",
        markdown_table(list(goals[0]), [list(g.values()) for g in goals], 4) if goals else "",
        "",
        "## NDO-ANC against the others, dampings and references pooled",
        "",
        markdown_table(list(summary[0]), [list(t.values()) for t in summary], 3),
        "",
        "## The map",
        "",
        markdown_table(list(table[0]), [list(t.values()) for t in table], 4),
        "",
        f"Figure: `{figure.name}`.",
        "",
    ]
    (out / "actuator_report.md").write_text("\n".join(lines))
    print(f"wrote {out / 'actuator_report.md'}, actuator_map.csv, actuator_runs.csv, {figure.name}")
    return goals


def parse_floats(text: str, what: str) -> list[float]:
    """``'ideal,500,64'`` or ``'0.5,0.7'`` -> floats (``ideal`` = 0); a clear error."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if item == "ideal":
            out.append(0.0)
            continue
        try:
            out.append(float(item))
        except ValueError:
            raise ValueError(f"{what}: {item!r} is not a number") from None
    return out


def actuator_command(
    out: Path,
    test: str,
    algorithms: Sequence[str],
    references: Sequence[str] | None,
    valves: str,
    zetas: str,
    declared: str,
    workers: int | None = None,
    scheduler: str | None = None,
    changes: Sequence[str] = (),
) -> int:
    """``ehss compare --scenario actuator``: 0 on success, 2 on bad input (named)."""
    try:
        goals = actuator_study(
            out,
            parse_seeds(test),
            algorithms,
            references,
            parse_floats(valves, "--valves"),
            parse_floats(zetas, "--zetas"),
            [d.strip() for d in declared.split(",")],
            workers,
            scheduler,
            parse_changes(changes),
        )
    except ValueError as exc:
        print(f"ehss compare --scenario actuator: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(list(goals[0]), [list(g.values()) for g in goals], 4) if goals else "")
    return 0
