"""The two tables of docs/reproduction.md, from the CSVs of ``ehss compare`` runs.

    python3 tools/doc_tables.py results/paper results/mc

prints the per-controller table of the first folder (``table_<reference>.csv``) and the
Monte Carlo table of the second (``montecarlo_<reference>.csv``), in the docs' columns.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from ehss_fmu.markdown import markdown_table
from ehss_fmu.signals import SIGNALS


def rows(path: Path) -> list[dict[str, str]]:
    """The rows of one CSV."""
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def num(text: str) -> float:
    """A CSV cell as a float (empty -> NaN)."""
    return float(text) if text not in ("", "nan") else float("nan")


def paper_table(folder: Path) -> str:
    """Steady indices, reduction vs PID beside the paper's, margins and effort."""
    out = []
    for ref in SIGNALS:
        for r in rows(folder / f"table_{ref}.csv"):
            margin = max(num(r[k]) for k in ("max|y|/c", "max|v|/c", "max|p_L|/c", "max|u|/c"))
            vs = num(r.get("mu_e vs PID [%]", "")) if r["controller"] != "PID" else float("nan")
            paper = num(r.get("paper [%]", ""))
            out.append([
                ref, r["controller"], num(r["Me [mm]"]), num(r["mu_e [mm]"]),
                num(r["sigma_e [mm]"]), "" if vs != vs else f"{vs:.1f} %",
                "" if paper != paper else f"{paper:.0f} %", f"{margin:.3f}",
                f"{num(r['RMS u [V]']):.3f}", f"{num(r['RMS du/dt [V/s]']):.1f}",
            ])  # fmt: skip
    header = ["reference", "controller", "Me [mm]", "mu_e [mm]", "sigma_e [mm]", "mu_e vs PID",
              "paper", "worst max x/c", "RMS u [V]", "RMS du/dt [V/s]"]  # fmt: skip
    return markdown_table(header, out)


def montecarlo_table(folder: Path) -> str:
    """Median and 95th percentile over the plants, and the runs leaving a bound."""
    out = []
    for ref in SIGNALS:
        for r in rows(folder / f"montecarlo_{ref}.csv"):
            out.append([
                ref, r["controller"], num(r["mu_e median [mm]"]), num(r["mu_e p95 [mm]"]),
                num(r["Me p95 [mm]"]), r["runs leaving a bound"], r["failed runs"],
            ])  # fmt: skip
    runs = rows(folder / f"montecarlo_{next(iter(SIGNALS))}.csv")[0]["runs"]
    header = ["reference", "controller", "mu_e median [mm]", "mu_e p95 [mm]", "Me p95 [mm]",
              f"runs leaving a bound (of {runs})", "failed runs"]  # fmt: skip
    return markdown_table(header, out)


if __name__ == "__main__":
    print(paper_table(Path(sys.argv[1])))
    print()
    print(montecarlo_table(Path(sys.argv[2])))
