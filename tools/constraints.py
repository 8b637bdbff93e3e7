"""Bound factor against max|x|/c and mean error: the tables and figure of docs/constraints.md.

Each bound (c_y, c_v, c_p, c_u, or all four) is set to factor x what the reference needs
on a +-10 % plant with disturbances (``ehss_fmu.loop.reference_needs``) and the run's
largest x / bound over y, v, p_L, u and its steady mean error (t >= 0.5 s of 1 s) are
recorded (``ehss_fmu.loop.constraint_sweep``). Reproduce::

    PYTHONPATH=. python3 tools/constraints.py ndo    # NDO-ANC, plants 0-2, Jacobi and GS
    PYTHONPATH=. python3 tools/constraints.py five   # all five controllers, plant 0, Jacobi
    PYTHONPATH=. python3 tools/constraints.py random --bound c_p --draws 1000
        # NDO-ANC on random draws as the property tests draw them (loop.constraint_draws)
    PYTHONPATH=. python3 tools/constraints.py plants --factor 1.05 --plants 50
        # NDO-ANC, every bound at one factor on plants 0-49, J and GS: the 2x bar's spread
    PYTHONPATH=. python3 tools/constraints.py plants --factor 1.5 --first 300 --plants 700 \
        --bounds c_p,all    # plants 300-999 (held out from the design), two bounds only

(``--out DIR`` goes before the subcommand; default ``results/constraints``, a build output.)

Each writes ``constraints_<which>.json`` and ``constraints_<which>.md`` in ``--out``;
``five`` also writes ``constraints.png`` (per bound: worst max|x|/c over the references,
and the median mean error over the slack-bound one, against the factor); ``random``
writes ``constraints_random_<bound>.json``/``.md`` and prints the draws that reached a bound;
``plants`` writes ``constraints_plants_<factor>.json``/``.md``, with ``_<first>-<last>``
after the factor for other plants than 0-49 and ``_<bound>_...`` for a subset of the bounds.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ehss_fmu.control.gains import ALGORITHMS
from ehss_fmu.loop import constraint_draws, constraint_sweep
from ehss_fmu.study.constraints import (
    BOUNDS,
    draws_table,
    figure,
    five_table,
    ndo_table,
    plants_table,
)

#: ``plants``' default number of plants (its output's name says the range otherwise).
DEFAULT_PLANTS = 50


def main() -> None:
    """Run one sweep (or the random draws) and write its table (and the figure for ``five``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/constraints"))
    sub = ap.add_subparsers(dest="which", required=True)
    sub.add_parser("ndo", help="NDO-ANC, plants 0-2, Jacobi and GS")
    sub.add_parser("five", help="all five controllers, plant 0, Jacobi")
    draws = sub.add_parser("random", help="NDO-ANC on random draws (loop.constraint_draws)")
    draws.add_argument("--bound", default="c_p", help="c_y, c_v, c_p, c_u or all")
    draws.add_argument("--draws", type=int, default=200, help="number of draws")
    draws.add_argument("--rng-seed", type=int, default=7, help="seed of the draws")
    plants = sub.add_parser("plants", help="NDO-ANC, one factor, plants F..F+N-1, J and GS")
    plants.add_argument("--factor", type=float, default=1.05, help="bound factor x need")
    plants.add_argument("--plants", type=int, default=DEFAULT_PLANTS, help="number of plants N")
    plants.add_argument("--first", type=int, default=0, help="first plant seed F")
    plants.add_argument(
        "--bounds", default=",".join(BOUNDS), help=f"comma-separated, of {', '.join(BOUNDS)}"
    )
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.which == "random":
        rows = constraint_draws(args.bound, args.draws, args.rng_seed)
        table = draws_table(rows)
        print(table)
        for r in rows:
            if r["worst"] >= 1.0:
                case = f"{r['reference']} factor {r['factor']:.4f} plant {r['seed']} {r['order']}"
                print(f"reached: {case}: {r['worst']:.4f} (max |p_L| at {r['t_p_L']:.3f} s)")
        name = f"random_{args.bound}"
    elif args.which == "plants":
        if not args.factor >= 1.0:
            ap.error(f"--factor {args.factor} must be >= 1")
        if args.plants < 1 or args.first < 0:
            ap.error(f"--plants {args.plants} must be >= 1 and --first {args.first} >= 0")
        named = [b.strip() for b in args.bounds.split(",")]
        unknown = [repr(b) for b in named if b not in BOUNDS]
        if unknown:
            ap.error(f"--bounds {args.bounds!r}: {', '.join(unknown)} not in {', '.join(BOUNDS)}")
        bounds = tuple(b for b in BOUNDS if b in named)  # each once, in the table's order
        seeds = tuple(range(args.first, args.first + args.plants))
        rows = constraint_sweep(bounds=bounds, factors=(args.factor,), seeds=seeds)
        table = plants_table(rows)
        print(table)
        name = f"plants_{args.factor:g}"
        if args.first or args.plants != DEFAULT_PLANTS:
            name += f"_{args.first}-{args.first + args.plants - 1}"
        if bounds != BOUNDS:
            name += "_" + "_".join(bounds)
    elif args.which == "ndo":
        rows = constraint_sweep()
        table = ndo_table(rows)
        name = "ndo"
    else:
        rows = constraint_sweep(algorithms=ALGORITHMS, seeds=(0,), orders=("jacobi",))
        table = five_table(rows)
        figure(rows, args.out / "constraints.png")
        name = "five"
    (args.out / f"constraints_{name}.json").write_text(json.dumps(rows))
    (args.out / f"constraints_{name}.md").write_text(table + "\n")


if __name__ == "__main__":
    main()
