"""Choosing bounds (``ehss compare --constraints``): bound factor against max|x|/c and error.

Each bound (c_y, c_v, c_p, c_u, or all four) is set to factor x what the reference needs
on a +-10 % plant with disturbances (:func:`ehss_fmu.loop.reference_needs`); every run's
largest x / bound over y, v, p_L, u and its steady mean error are recorded
(:func:`ehss_fmu.loop.constraint_sweep`, in-process: it equals the FMU system to 1e-9).
Output: ``constraints.csv`` (one row per run), ``constraints.md`` (per bound, factor and
reference: each controller's worst max x/c and mean error), ``constraints.png`` (per
bound: worst max|x|/c over the references and the median error over the slack-bound
one, against the factor). docs/constraints.md explains what the figures mean.
"""

from __future__ import annotations

import collections
import csv
import sys
from pathlib import Path

import numpy as np

from ..control.gains import ALGORITHMS, BOUND_NAMES
from ..loop import constraint_sweep
from ..markdown import markdown_table
from ..signals import SIGNALS
from .paper import check_selection
from .plots import pyplot

plt = pyplot()
BOUNDS = (*BOUND_NAMES, "all")
FACTORS = (1.01, 1.05, 1.5, 3.0)


def _order_label(order: str) -> str:
    """The tables' short name of a master's order."""
    return "GS" if order == "gauss_seidel" else "J"


def _grouped(rows: list[dict], *keys: str) -> dict[tuple, list[dict]]:
    """The rows by the values of ``keys``, in the order each group first appears."""
    groups = collections.defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in keys)].append(r)
    return groups


def ndo_table(rows: list[dict]) -> str:
    """Per bound, factor, reference, order: worst over the plants."""
    out = []
    for (bound, factor, ref, order), rs in _grouped(
        rows, "bound", "factor", "reference", "order"
    ).items():
        worst = max(r["worst"] for r in rs)
        out.append(
            (
                bound,
                factor,
                ref,
                _order_label(order),
                worst,
                max(r["mu_e"] for r in rs) * 1e3,
                max(r["ratio"] for r in rs),
                "yes" if worst < 1.0 else "**no**",
            )
        )
    out.sort(key=lambda t: (BOUNDS.index(t[0]), t[1], t[2], t[3]))
    header = ["bound", "factor", "reference", "order", "max x/c", "mu_e [mm]", "mu_e / slack",
              "inside"]  # fmt: skip
    return markdown_table(header, out, 3)


def plants_table(rows: list[dict], bar: float = 2.0) -> str:
    """One factor on many plants (:func:`ehss_fmu.loop.constraint_sweep` over a range of
    seeds), per reference and bound: the mean error over the slack-bound one (median, 95th
    percentile by the inverted CDF, largest and its plant and order), how many runs exceed
    ``bar`` times the slack error, how many reach a bound (max x/c >= 1), the largest x/c."""
    groups = _grouped(rows, "reference", "bound")
    out = []
    for (ref, bound), rs in sorted(
        groups.items(), key=lambda kv: (kv[0][0], BOUNDS.index(kv[0][1]))
    ):
        ratios = np.array([r["ratio"] for r in rs])
        top = max(rs, key=lambda r: r["ratio"])
        out.append(
            (
                ref,
                bound,
                len(rs),
                float(np.median(ratios)),
                float(np.percentile(ratios, 95, method="inverted_cdf")),
                f"{top['ratio']:.3g} ({top['seed']} {_order_label(top['order'])})",
                int(np.sum(ratios > bar)),
                sum(r["worst"] >= 1.0 for r in rs),
                max(r["worst"] for r in rs),
            )
        )
    header = ["reference", "bound", "runs", "ratio median", "ratio p95", "ratio max (plant)",
              f"ratio > {bar:g}", "reached", "max x/c"]  # fmt: skip
    return markdown_table(header, out, 3)


def draws_table(rows: list[dict]) -> str:
    """Random draws (:func:`ehss_fmu.loop.constraint_draws`) per reference and order: how
    many, how many reached a bound (``worst`` >= 1), and the largest x / bound."""
    groups = {k: [r["worst"] for r in rs] for k, rs in _grouped(rows, "reference", "order").items()}
    out = [
        (ref, _order_label(order), len(ws), sum(w >= 1.0 for w in ws), max(ws))
        for (ref, order), ws in sorted(groups.items())
    ]
    every = [r["worst"] for r in rows]
    out.append(("all", "J, GS", len(every), sum(w >= 1.0 for w in every), max(every)))
    return markdown_table(["reference", "order", "draws", "reached", "max x/c"], out, 4)


def five_table(rows: list[dict]) -> str:
    """Per bound, factor, reference: each controller's max x/c and mean error."""
    d = {(r["algorithm"], r["bound"], r["factor"], r["reference"]): r for r in rows}
    algorithms = [a for a in ALGORITHMS if any(r["algorithm"] == a for r in rows)]
    keys = sorted(
        {(r["bound"], r["factor"], r["reference"]) for r in rows},
        key=lambda k: (BOUNDS.index(k[0]), k[1], k[2]),
    )
    out = []
    for bound, factor, ref in keys:
        cells = [f"{d[a, bound, factor, ref]['worst']:.2f} / "
                 f"{d[a, bound, factor, ref]['mu_e'] * 1e3:.3g}" for a in algorithms]  # fmt: skip
        out.append([bound, factor, ref, *cells])
    header = ["bound", "factor", "reference", *(f"{a} max x/c / mu_e [mm]" for a in algorithms)]
    return markdown_table(header, out)


def figure(rows: list[dict], path: Path) -> Path:
    """Per bound: worst max|x|/c over the references and median error ratio vs factor."""
    fig, axes = plt.subplots(2, len(BOUNDS), figsize=(16, 6), sharex=True)
    algorithms = [a for a in ALGORITHMS if any(r["algorithm"] == a for r in rows)]
    for j, bound in enumerate(BOUNDS):
        for a in algorithms:
            sel = [r for r in rows if r["algorithm"] == a and r["bound"] == bound]
            factors = sorted({r["factor"] for r in sel})
            worst = [max(r["worst"] for r in sel if r["factor"] == f) for f in factors]
            ratio = [
                sorted(r["ratio"] for r in sel if r["factor"] == f)[len(sel) // len(factors) // 2]
                for f in factors
            ]
            axes[0, j].plot(factors, worst, "o-", label=a)
            axes[1, j].plot(factors, ratio, "o-", label=a)
        axes[0, j].axhline(1.0, color="k", lw=0.8)
        axes[0, j].set_title(f"{bound} at factor x need")
        axes[1, j].set_yscale("log")
        axes[1, j].set_xlabel("bound factor")
    axes[0, 0].set_ylabel("worst max|x|/c (4 references)")
    axes[1, 0].set_ylabel("median mu_e / slack mu_e")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def constraints_study(
    out: Path,
    algorithms: tuple[str, ...] = ALGORITHMS,
    references: tuple[str, ...] = tuple(SIGNALS),
    factors: tuple[float, ...] = FACTORS,
    seeds: tuple[int, ...] = (0,),
    orders: tuple[str, ...] = ("jacobi",),
    duration: float = 1.0,
) -> dict[str, Path]:
    """Run the sweep and write ``constraints.csv``, ``.md`` and ``.png`` into ``out``."""
    check_selection(references, algorithms)
    if not duration > 0.5:
        raise ValueError(f"duration = {duration!r} s must exceed the steady part's 0.5 s")
    out.mkdir(parents=True, exist_ok=True)
    rows = constraint_sweep(
        algorithms=tuple(algorithms),
        references=tuple(references),
        factors=tuple(factors),
        seeds=tuple(seeds),
        orders=tuple(orders),
        t_end=duration,
    )
    paths = {"csv": out / "constraints.csv", "md": out / "constraints.md"}
    with paths["csv"].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
    paths["md"].write_text(five_table(rows) + "\n")
    paths["png"] = figure(rows, out / "constraints.png")
    return paths


def constraints_command(
    out: Path, algorithms: list[str], references: list[str], duration: float, seed: int
) -> int:
    """``ehss compare --constraints``: run the study, print its table; 2 for bad input."""
    try:
        paths = constraints_study(
            out, tuple(algorithms), tuple(references), seeds=(seed,), duration=duration
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(paths["md"].read_text())
    for path in paths.values():
        print(f"wrote {path}")
    return 0
