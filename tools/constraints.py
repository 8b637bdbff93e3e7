"""Bound factor against max|x|/c and mean error: the tables and figure of docs/constraints.md.

Each bound (c_y, c_v, c_p, c_u, or all four) is set to factor x what the reference needs
on a +-10 % plant with disturbances (``ehss_fmu.loop.reference_needs``) and the run's
largest x / bound over y, v, p_L, u and its steady mean error (t >= 0.5 s of 1 s) are
recorded (``ehss_fmu.loop.constraint_sweep``). Reproduce::

    PYTHONPATH=. python3 tools/constraints.py ndo    # NDO-ANC, plants 0-2, Jacobi and GS
    PYTHONPATH=. python3 tools/constraints.py five   # all five controllers, plant 0, Jacobi

Each writes ``constraints_<which>.json`` and ``constraints_<which>.md`` in ``--out``;
``five`` also writes ``constraints.png`` (per bound: worst max|x|/c over the references,
and the median mean error over the slack-bound one, against the factor).
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ehss_fmu.control.gains import ALGORITHMS
from ehss_fmu.loop import BOUND_NAMES, constraint_sweep
from ehss_fmu.markdown import markdown_table

BOUNDS = (*BOUND_NAMES, "all")


def ndo_table(rows: list[dict]) -> str:
    """Per bound, factor, reference, order: worst over the plants."""
    groups = collections.defaultdict(list)
    for r in rows:
        groups[r["bound"], r["factor"], r["reference"], r["order"]].append(r)
    out = []
    for (bound, factor, ref, order), rs in groups.items():
        worst = max(r["worst"] for r in rs)
        out.append(
            (
                bound,
                factor,
                ref,
                "GS" if order == "gauss_seidel" else "J",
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


def five_table(rows: list[dict]) -> str:
    """Per bound, factor, reference: each controller's max x/c and mean error."""
    d = {(r["algorithm"], r["bound"], r["factor"], r["reference"]): r for r in rows}
    keys = sorted(
        {(r["bound"], r["factor"], r["reference"]) for r in rows},
        key=lambda k: (BOUNDS.index(k[0]), k[1], k[2]),
    )
    out = []
    for bound, factor, ref in keys:
        cells = [f"{d[a, bound, factor, ref]['worst']:.2f} / "
                 f"{d[a, bound, factor, ref]['mu_e'] * 1e3:.3g}" for a in ALGORITHMS]  # fmt: skip
        out.append([bound, factor, ref, *cells])
    return markdown_table(["bound", "factor", "reference"] + [f"{a}" for a in ALGORITHMS], out)


def figure(rows: list[dict], path: Path) -> None:
    """Per bound: worst max|x|/c over the references and median error ratio vs factor."""
    fig, axes = plt.subplots(2, len(BOUNDS), figsize=(16, 6), sharex=True)
    for j, bound in enumerate(BOUNDS):
        for a in ALGORITHMS:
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


def main() -> None:
    """Run one sweep and write its table (and the figure for ``five``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", choices=("ndo", "five"))
    ap.add_argument("--out", type=Path, default=Path("."))
    args = ap.parse_args()
    if args.which == "ndo":
        rows = constraint_sweep()
        table = ndo_table(rows)
    else:
        rows = constraint_sweep(algorithms=ALGORITHMS, seeds=(0,), orders=("jacobi",))
        table = five_table(rows)
        figure(rows, args.out / "constraints.png")
    (args.out / f"constraints_{args.which}.json").write_text(json.dumps(rows))
    (args.out / f"constraints_{args.which}.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
