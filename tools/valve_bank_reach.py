"""How far off a declared valve NDO-ANC still holds the loop, in its two designs.

    PYTHONPATH=. python3 tools/valve_bank_reach.py            # about 20 s on one core

Runs NDO-ANC on the actuator map's conditions (:mod:`ehss_fmu.study.actuator`, zeta 0.7,
draws 3000-3001, ``sine`` and ``arctan_sine``) with the declared valve at :data:`DECLARED`
times the real one, beyond the map's half and double, and prints per declared factor and
real valve the largest max|x|/c over the runs and the median mean error [mm] (``DIV``: a
run left 1.5x a bound). Two tables: the rig set (the lag bank, the declared valve only
checked against it) and the valve design without the valve-gain estimate
(:data:`~ehss_fmu.control.gains.VALVE_DESIGN`, the declared valve's bank at
``ehss_fmu.control.backstepping.VALVE_BANK_FACTORS``).
"""

from __future__ import annotations

import math
import sys

from ehss_fmu.markdown import markdown_table
from ehss_fmu.study.actuator import VALVE_DESIGN_CHANGES, Case, cut_cell, run_case

#: Declared omega over the real one: the real valve 8x, 5.7x (the bank's fastest model),
#: 4x and 3x faster, 3x, 4x, 6x and 8x slower.
DECLARED = (0.125, 2.0**-2.5, 0.25, 1.0 / 3.0, 3.0, 4.0, 6.0, 8.0)
VALVES = (300.0, 150.0, 100.0, 64.0, 30.0)
REFERENCES = ("sine", "arctan_sine")
SEEDS = (3000, 3001)
#: Each design's fields on top of the rig set (the declared valve set per run).
DESIGNS = {
    "the rig set (lag bank)": (),
    "the valve design (declared valve's bank)": VALVE_DESIGN_CHANGES,
}


def main() -> int:
    header = ["declared / real", *(f"{f:g} Hz" for f in VALVES)]
    for title, design in DESIGNS.items():
        table = []
        for factor in DECLARED:
            cells = []
            for f_real in VALVES:
                change = (*design, ("valve_omega", 2.0 * math.pi * f_real * factor))
                rows = [
                    run_case(Case("ndo_anc", ref, seed, f_real, 0.7, "truth", change))
                    for ref in REFERENCES
                    for seed in SEEDS
                ]
                cells.append(cut_cell(rows))
            table.append([f"{factor:.3g}x", *cells])
        print(f"{title}:\n\n{markdown_table(header, table)}\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
