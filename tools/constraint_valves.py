"""The constraint grid's tight bounds with a servo valve in the plant (docs/actuator.md).

    PYTHONPATH=. python3 tools/constraint_valves.py               # about 1 min on 2 cores
    PYTHONPATH=. python3 tools/constraint_valves.py --first 10 --plants 3 --zetas 0.5,1 \
        --valves 400,250,90,40 --factors 1.05,1.3,2                  # the held-out check
    PYTHONPATH=. python3 tools/constraint_valves.py --design valve --valves 300,64

Each bound (c_y, c_v, c_p, c_u, or all four) is set to factor x what the reference needs
on the ideal-valve +-10 % plant with disturbances (``ehss_fmu.loop.reference_needs``, as
the constraint grid of docs/constraints.md does), and NDO-ANC runs on the same plant with a
second-order valve (zeta 0.7 by default; Jacobi, 1 s, the four references, plants
FIRST..FIRST+N-1). Prints
per valve, bound and factor the largest max|x|/c over the runs, with the reference, plant
and state it came from, and how many runs left the bound. ``--design default``: the
default set (nothing declared, the lag bank); ``valve``: the valve design
(``VALVE_DESIGN``) with the real valve declared.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor

from ehss_fmu.control.gains import NDOANCGains, valve_design_gains
from ehss_fmu.loop import _bounded_run, paper_plant, reference_needs, tightened
from ehss_fmu.markdown import markdown_table
from ehss_fmu.model.params import ValveParams

REFERENCES = ("arctan_sine", "sine", "multisine", "quasi_sine")
BOUNDS = ("c_y", "c_v", "c_p", "c_u", "all")


def run(case: tuple[str, float, float, str, int, str, float]) -> tuple:
    """One bounded run: (design, valve [Hz], its damping [1], reference, plant, bound,
    factor) -> its case, the largest x/c and the state it was reached on."""
    design, f_hz, zeta, reference, seed, bound, factor = case
    ideal = paper_plant(seed)
    needs = reference_needs(reference, ideal, "jacobi", 1.0)
    plant = dataclasses.replace(ideal, valve=ValveParams(2.0 * math.pi * f_hz, zeta))
    omega = 2.0 * math.pi * f_hz
    gains = valve_design_gains().replace(valve_omega=omega) if design == "valve" else NDOANCGains()
    _, margins = _bounded_run(
        "ndo_anc", reference, plant, "jacobi", tightened(needs, bound, factor), 1.0, gains
    )
    state = max(margins, key=margins.get)
    return case, margins[state], state


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", choices=("default", "valve"), default="default")
    ap.add_argument(
        "--valves", default="500,300,200,120,64,45,30", help="real valves [Hz], comma-separated"
    )
    ap.add_argument("--zetas", default="0.7", help="their dampings [1], comma-separated")
    ap.add_argument("--factors", default="1.05,1.5,3", help="bound factors x the need")
    ap.add_argument("--first", type=int, default=0, help="the first plant")
    ap.add_argument("--plants", type=int, default=4, help="plants FIRST..FIRST+N-1")
    ap.add_argument("--workers", type=int, default=2, help="local worker processes")
    args = ap.parse_args()
    valves = [float(x) for x in args.valves.split(",")]
    zetas = [float(x) for x in args.zetas.split(",")]
    factors = [float(x) for x in args.factors.split(",")]
    plants = range(args.first, args.first + args.plants)
    todo = list(itertools.product(
        [args.design], valves, zetas, REFERENCES, plants, BOUNDS, factors
    ))  # fmt: skip
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run, todo, chunksize=4))
    cells: dict[tuple, list] = defaultdict(list)
    for (_, f_hz, zeta, ref, seed, bound, factor), worst, state in results:
        cells[(f_hz, bound, factor)].append((worst, ref, seed, zeta, state))
    rows = []
    for (f_hz, bound, factor), runs in sorted(cells.items(), key=lambda kv: (-kv[0][0], kv[0][1:])):
        worst, ref, seed, zeta, state = max(runs)
        left = sum(w > 1.0 for w, *_ in runs)
        where = f"{state}, {ref}, {seed}" + (f", zeta {zeta:g}" if len(zetas) > 1 else "")
        rows.append([f"{f_hz:g} Hz", bound, f"{factor:g}", f"{worst:.3g} ({where})",
                     f"{left}/{len(runs)}"])  # fmt: skip
    print(markdown_table(["valve", "bound", "factor", "largest max x/c", "left it"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
