"""How far off a declared valve the rig set's bank of spool models still holds the loop.

    PYTHONPATH=. python3 tools/valve_bank_reach.py            # about 10 s on one core

Runs NDO-ANC with its rig set (the bank, ``ehss_fmu.control.backstepping.VALVE_BANK_FACTORS``)
on the actuator map's conditions (:mod:`ehss_fmu.study.actuator`, zeta 0.7, draws 3000-3001,
``sine`` and ``arctan_sine``) with the declared valve at :data:`DECLARED` times the real one,
beyond the map's half and double, and prints per declared factor and real valve the largest
max|x|/c over the runs and the median mean error [mm] (``DIV``: a run left 1.5x a bound).
"""

from __future__ import annotations

import math
import sys

from ehss_fmu.markdown import markdown_table
from ehss_fmu.study.actuator import Case, cut_cell, run_case

#: Declared omega over the real one: the real valve 8x, 5.7x (the bank's fastest model),
#: 4x and 3x faster, 3x, 4x, 6x and 8x slower.
DECLARED = (0.125, 2.0**-2.5, 0.25, 1.0 / 3.0, 3.0, 4.0, 6.0, 8.0)
VALVES = (300.0, 150.0, 100.0, 64.0, 30.0)
REFERENCES = ("sine", "arctan_sine")
SEEDS = (3000, 3001)


def main() -> int:
    table = []
    for factor in DECLARED:
        cells = []
        for f_real in VALVES:
            omega = 2.0 * math.pi * f_real * factor
            change = (("valve_omega", omega),)
            rows = [
                run_case(Case("ndo_anc", ref, seed, f_real, 0.7, "truth", change))
                for ref in REFERENCES
                for seed in SEEDS
            ]
            cells.append(cut_cell(rows))
        table.append([f"{factor:.3g}x", *cells])
    header = ["declared / real", *(f"{f:g} Hz" for f in VALVES)]
    print(markdown_table(header, table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
