"""Figures and ``report.md`` of the comparison (generated; nothing here is committed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..control.gains import ALGORITHMS
from ..loop import STRESS_BOUNDS, STRESS_OFFSET
from ..markdown import markdown_table
from ..model.params import PAPER_DISTURBANCE, UNCERTAIN_FIELDS
from .paper import LABELS
from .plots import pyplot, tracking_figure


def _label(alg: str) -> str:
    return LABELS[alg]


def format_rows(rows: list[dict[str, Any]], digits: int = 4) -> str:
    """Result rows (dicts with the same keys) as a Markdown table."""
    if not rows:
        return ""
    keys = list(rows[0])
    return markdown_table(keys, [[row[k] for k in keys] for row in rows], digits)


def figures(summaries: list, references: list[str], out: Path) -> dict[str, Path]:
    """Figure 2 layout per reference and the Figure 7 bar chart; returns their paths."""
    paths: dict[str, Path] = {}
    for ref in references:
        runs = {
            _label(s.job.algorithm): s.series
            for s in summaries
            if s.job.reference == ref and s.series
        }
        ndo = next(
            (
                s
                for s in summaries
                if s.job.reference == ref and s.job.algorithm == "ndo_anc" and "beta_1" in s.series
            ),
            None,
        )
        filt = None
        if ndo is not None:
            t = ndo.series["t"]
            # Panel (d): the filter's derivative estimate against the numerically
            # differentiated virtual control it filters (central differences).
            filt = {"t": t, "q2": ndo.series["q2_1"], "dbeta": np.gradient(ndo.series["beta_1"], t)}
        if runs:
            paths[ref] = tracking_figure(
                runs,
                out / f"fig_{ref}.png",
                title=f"{ref}: tracking of the five controllers",
                filter_signals=filt,
            )
    paths["indices"] = bar_chart(summaries, references, out / "fig_indices.png")
    return paths


def bar_chart(summaries: list, references: list[str], path: Path) -> Path:
    """Grouped bars of Me, mu_e, sigma_e (steady part) per controller and reference."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    width = 0.8 / len(ALGORITHMS)
    x = np.arange(len(references))
    for k, key in enumerate(("Me", "mu_e", "sigma_e")):
        ax = axes[k]
        positive = False
        for j, alg in enumerate(ALGORITHMS):
            vals = []
            for ref in references:
                s = next(
                    (s for s in summaries if s.job.reference == ref and s.job.algorithm == alg),
                    None,
                )
                vals.append(s.steady.get(key, math.nan) * 1e3 if s else math.nan)
            ax.bar(x + (j - 2) * width, vals, width, label=_label(alg))
            positive = positive or any(v > 0 for v in vals if math.isfinite(v))
        ax.set_xticks(x, references, rotation=15)
        if positive:  # a run shorter than its steady part has no steady indices
            ax.set_yscale("log")
        ax.set_title(f"{key} [mm] (t >= 0.5 s)")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stress_figure(stress: dict, path: Path) -> Path:
    """The constraint stress scenario: y, v, p_L and u of BC and NDO-ANC with their bounds."""
    plt = pyplot()
    bounds = STRESS_BOUNDS
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    specs = (
        ("y", 1e3, "y [mm]", bounds.c_y * 1e3),
        ("v", 1.0, "v [m/s]", bounds.c_v),
        ("p_L", 1e-6, "p_L [MPa]", bounds.c_p * 1e-6),
        ("u", 1.0, "u [V]", bounds.c_u),
    )
    for ax, (key, scale, label, bound) in zip(axes, specs, strict=True):
        for alg, s in stress.items():
            ax.plot(s.series["t"], s.series[key] * scale, lw=0.9, label=_label(alg))
        if key == "y":
            first = next(iter(stress.values()))
            ax.plot(first.series["t"], first.series["y_d"] * scale, "k--", lw=0.8, label="y_d")
        for sign in (1, -1):
            ax.axhline(sign * bound, color="r", ls=":", lw=1.0)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title(
        f"constraint stress: start {STRESS_OFFSET * 1e3:g} mm off the reference, "
        f"c_v = {bounds.c_v:g} m/s (red: bounds)"
    )
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    path: Path,
    tables: dict[str, list[dict[str, Any]]],
    montecarlo: dict[str, list[dict[str, Any]]],
    figs: dict[str, Path],
    conditions: dict[str, Any],
    stress: dict,
    versions: dict[str, str],
) -> Path:
    """``report.md``: conditions, tables, figures, Monte Carlo, stress scenario."""
    lines = ["# EHSS controller comparison (generated)", "", "## Conditions", ""]
    lines += [f"- {k}: {v}" for k, v in conditions.items()]
    lines += [
        f"- uncertain plant parameters (each U(1-f, 1+f) from the seed): "
        f"{', '.join(UNCERTAIN_FIELDS)}",
        f"- disturbances: {PAPER_DISTURBANCE}",
        "- plant starts at rest at y_d(0); indices in mm; 'mu_e vs PID' is the "
        "reduction of mean |e| relative to PID on the steady part, next to the paper's",
        "",
        "Tool versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()),
        "",
    ]
    for ref, rows in tables.items():
        lines += [f"## {ref}", "", format_rows(rows), ""]
        if ref in figs:
            lines += [f"![{ref}]({figs[ref].name})", ""]
    lines += [
        "## Indices per controller and reference",
        "",
        f"![indices]({figs['indices'].name})",
        "",
    ]
    if montecarlo:
        lines += ["## Monte Carlo", ""]
        for ref, rows in montecarlo.items():
            lines += [f"### {ref}", "", format_rows(rows), ""]
    lines += [
        "## Constraint stress scenario",
        "",
        "quasi_sine (peak velocity demand 0.31 m/s), plant started 5 mm below y_d(0), "
        "velocity bound c_v = 0.5 m/s, disturbances on.",
        "",
    ]
    for alg, s in stress.items():
        m = ", ".join(f"{k} {v:.3f}" for k, v in s.margins.items())
        lines.append(f"- {alg}: max|x|/c = {m}")
    lines += ["", f"![stress]({figs['stress'].name})", ""]
    path.write_text("\n".join(lines))
    return path
