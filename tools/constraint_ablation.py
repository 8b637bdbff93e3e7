"""What each NDO-ANC constraint-layer mechanism buys on the issue-9 constraint grid.

    PYTHONPATH=. python3 tools/constraint_ablation.py      # 25 min on one core
    PYTHONPATH=. python3 tools/constraint_ablation.py --first 1300 --plants 3   # about 1 min

Runs NDO-ANC's default set and each change of :data:`VARIANTS` (one mechanism switched to
its "off" value, as ``gains.py`` documents it) on the grid of ``tools/constraints.py``
(:func:`ehss_fmu.loop.constraint_sweep`): each bound alone and all four at 1.01x, 1.05x,
1.5x and 3x what the default set needs on the plant, the four references, Jacobi and
Gauss-Seidel, 1 s, mean error over t >= 0.5 s. The bounds are the same for every variant
(``reference_needs`` runs the default set); the slack-bound run each ``ratio`` divides by
is the variant's own (issue 9's bar), and ``vs default`` divides by the default set's.

The plants are held out: the constraint layer was designed on plants 0-299, plants
300-999 were held out until its last term and plants 1000-1299 run once it was fixed
(docs/constraints.md, "The grid on random plants"); the default plants 1300-1339 were
never run in its design. With the compiled kernels (``ehss build``) one variant takes
about 2 s per plant (160 runs and the slack ones), the default 40 plants 25 min
for the 20 variants; without them the pure-Python step is several times slower.

Prints three markdown tables, a row per variant:

- over all runs: the largest max|x|/c (``worst``), the runs with worst > 1 (left a bound)
  and > 1.5, the runs that stopped (a non-finite state), at factors >= 1.05x the runs with
  ``ratio`` > 2 (issue 9's second bar), the largest ratio and its 95th percentile, the
  median of ``ratio``, the median and 95th percentile of mu_e over the default set's slack
  mu_e (``vs default``) and the median mu_e [um];
- per bound (c_y, c_v, c_p, c_u, all): the largest worst and, in brackets, the runs > 1;
- per master order: the same.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections import defaultdict

from ehss_fmu.control import default_gains
from ehss_fmu.loop import constraint_sweep
from ehss_fmu.markdown import markdown_table

#: Variant name -> NDO-ANC changes (from the default set).
VARIANTS: dict[str, dict[str, float]] = {
    "the default set": {},
    "no one-sample barriers (rho_i = 0)": {"rho_1": 0.0, "rho_2": 0.0, "rho_3": 0.0},
    "no position barrier (rho_1 = 0)": {"rho_1": 0.0},
    "no velocity barrier (rho_2 = 0)": {"rho_2": 0.0},
    "no pressure barrier (rho_3 = 0)": {"rho_3": 0.0},
    "no governor (omega_g = 0)": {"omega_g": 0.0},
    "hard position clip (clip_zone = 0)": {"clip_zone": 0.0},
    "no braking envelope (tau_b = -1)": {"tau_b": -1.0},
    "no miss margin (miss_margin = 0)": {"miss_margin": 0.0},
    "Euler pressure prediction, no lead (curvature = 0)": {"curvature": 0.0},
    "no signed lead share (lead_trust = 0)": {"lead_trust": 0.0},
    "delay share in full (lead_move = 0)": {"lead_move": 0.0},
    "one-sided full lead (lead_trust = 0, lead_move = 0)": {"lead_trust": 0.0, "lead_move": 0.0},
    "no valve-gain spread (valve_gain_spread = 0)": {"valve_gain_spread": 0.0},
    "no valve-gain estimate (valve_gain_prior = 0)": {"valve_gain_prior": 0.0},
    "predictor at r g_3 (predict_change = 0)": {"predict_change": 0},
    "continuous step-1 feed-forward (ff_reference = 0)": {"ff_reference": 0},
    "no mapping margin (margin = 0)": {"margin": 0.0},
    "NN gain cap 20x (nn_cap = 1)": {"nn_cap": 1.0},
    "NN gain cap off (nn_cap = 1e9)": {"nn_cap": 1.0e9},
}  # fmt: skip
BOUNDS = ("c_y", "c_v", "c_p", "c_u", "all")


def check(changes: dict[str, float]) -> str | None:
    """Why ``changes`` are not valid NDO-ANC gains (None if they are)."""
    try:
        default_gains("ndo_anc").replace(**changes).validate(prefix="ndo_anc.")
    except (TypeError, ValueError) as exc:
        return str(exc)
    return None


def median(values: list[float]) -> float:
    """The median of the finite ``values`` (NaN if there is none)."""
    finite = [v for v in values if math.isfinite(v)]
    return statistics.median(finite) if finite else math.nan


def quantile(values: list[float], q: float) -> float:
    """The ``q`` quantile of the finite ``values`` (inclusive method; NaN if there is none)."""
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < 2:
        return finite[0] if finite else math.nan
    return statistics.quantiles(finite, n=100, method="inclusive")[round(100 * q) - 1]


def worst_cell(rows: list[dict]) -> str:
    """'largest worst (runs > 1)' of ``rows``."""
    worst = max(r["worst"] for r in rows)
    return f"{worst:.3f} ({sum(r['worst'] > 1.0 for r in rows)})"


def summary(rows: list[dict], slack: dict[tuple, float]) -> list:
    """The first table's cells for one variant's rows."""
    bar = [r for r in rows if r["factor"] >= 1.05 and math.isfinite(r["ratio"])]
    vs_default = [r["mu_e"] / slack[(r["reference"], r["seed"], r["order"])] for r in rows]
    return [
        len(rows),
        f"{max(r['worst'] for r in rows):.3f}",
        sum(r["worst"] > 1.0 for r in rows),
        sum(r["worst"] > 1.5 for r in rows),
        sum(not math.isfinite(r["mu_e"]) for r in rows),
        sum(r["ratio"] > 2.0 for r in bar),
        f"{max((r['ratio'] for r in bar), default=math.nan):.3g}",
        f"{quantile([r['ratio'] for r in bar], 0.95):.3g}",
        f"{median([r['ratio'] for r in rows]):.3g}",
        f"{median(vs_default):.3g}",
        f"{quantile(vs_default, 0.95):.3g}",
        f"{1e6 * median([r['mu_e'] for r in rows]):.3g}",
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first", type=int, default=1300, help="first plant seed")
    ap.add_argument("--plants", type=int, default=40, help="number of plants")
    ap.add_argument("--orders", default="jacobi,gauss_seidel", help="comma-separated")
    args = ap.parse_args()
    seeds = tuple(range(args.first, args.first + args.plants))
    orders = tuple(o.strip() for o in args.orders.split(","))
    print(
        f"NDO-ANC on the constraint grid: plants {seeds[0]}-{seeds[-1]}, {', '.join(orders)}, "
        "factors 1.01/1.05/1.5/3, references arctan_sine/sine/multisine/quasi_sine, 1 s\n",
        flush=True,
    )
    results: dict[str, list[dict]] = {}
    invalid: dict[str, str] = {}
    start = time.perf_counter()
    for name, changes in VARIANTS.items():
        why = check(changes)
        if why is not None:
            invalid[name] = why
            print(f"{name}: invalid, {why}", file=sys.stderr, flush=True)
            continue
        t0 = time.perf_counter()
        results[name] = constraint_sweep(seeds=seeds, orders=orders, changes=changes or None)
        took = time.perf_counter() - t0
        print(f"{name}: {len(results[name])} runs, {took:.0f} s", file=sys.stderr, flush=True)
    default = results["the default set"]
    slack = {(r["reference"], r["seed"], r["order"]): r["mu_slack"] for r in default}

    header = ["variant", "runs", "worst", "> 1", "> 1.5", "stopped", "ratio > 2 (>= 1.05x)",
              "ratio max (>= 1.05x)", "ratio p95 (>= 1.05x)", "ratio median",
              "vs default median", "vs default p95", "mu_e median [um]"]  # fmt: skip
    table = [[name, *summary(rows, slack)] for name, rows in results.items()]
    table += [[name, "invalid: " + why] + [""] * (len(header) - 2) for name, why in invalid.items()]
    print(markdown_table(header, table), end="\n\n")

    table = []
    for name, rows in results.items():
        per = defaultdict(list)
        for r in rows:
            per[r["bound"]].append(r)
        table.append([name] + [worst_cell(per[b]) for b in BOUNDS])
    print("Largest max|x|/c per bound (runs > 1):\n")
    print(markdown_table(["variant", *BOUNDS], table), end="\n\n")

    table = []
    for name, rows in results.items():
        table.append([name] + [worst_cell([r for r in rows if r["order"] == o]) for o in orders])
    print("Largest max|x|/c per master order (runs > 1):\n")
    print(markdown_table(["variant", *orders], table), end="\n\n")
    print(f"{time.perf_counter() - start:.0f} s in all", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
