"""What each NDO-ANC mechanism does on the actuator map: one parameter change at a time.

    PYTHONPATH=. python3 tools/actuator_ablation.py            # about 1 min on 2 cores
    PYTHONPATH=. python3 tools/actuator_ablation.py --workers 1   # 35 s on one core

Runs NDO-ANC on cuts of the actuator map (:mod:`ehss_fmu.study.actuator`, zeta 0.7, draws
3000-3001, ``sine`` and ``arctan_sine``) with its parameter set as the map gives it and
with each change of :data:`VARIANTS`, and prints per variant and real valve the largest
max|x|/c over the runs and the median mean error [mm] (``DIV``: a run left 1.5x a bound):

- ``half``: the declared valve at half the real one's bandwidth: the rig set (the lag
  bank, the declared valve only checked) and the valve design without the valve-gain
  estimate (:data:`~ehss_fmu.control.gains.VALVE_DESIGN`), where the single compensator
  diverges and the declared valve's bank holds, with its variants;
- ``nothing``: nothing declared (the default set), where the lag mode acts; the rig set's
  mechanisms are the same (it is the default set with the rig's valve declared).

The valve design already has the lead's signed share and its delay weighting off
(``lead_trust`` = ``lead_move`` = 0) and no valve-gain estimate, so the spread does
nothing there: ``half`` tries the default set's lead shares instead, and the lead and
spread variants proper are in ``nothing``.
"""

from __future__ import annotations

import argparse
import sys

from ehss_fmu.markdown import markdown_table
from ehss_fmu.study import engine
from ehss_fmu.study.actuator import VALVE_DESIGN_CHANGES, cases, cut_cell, parse_changes, run_case

#: The valve design's fields on top of the map's declared model (which sets the valve).
DESIGN = [f"{k}={v}" for k, v in VALVE_DESIGN_CHANGES]
#: (declared model, real valves [Hz], {variant: NDO-ANC changes}).
VARIANTS = {
    "half": (
        (300.0, 200.0, 100.0, 64.0, 30.0),
        {
            "the rig set (the lag bank)": [],
            "the valve design (its bank, the NDO on alpha_3)": DESIGN,
            "its single compensator (valve_bank = 0)": [*DESIGN, "valve_bank=0"],
            "its bank, the NDO on the spool mean (valve_spool_input = 1)": [
                *DESIGN,
                "valve_spool_input=1",
            ],
            "its single compensator, the NDO on the spool mean": [
                *DESIGN,
                "valve_bank=0",
                "valve_spool_input=1",
            ],
            "its gains without a valve model (valve_omega = 0)": [*DESIGN, "valve_omega=0"],
            "no one-sample barriers (rho_i = 0)": [*DESIGN, "rho_1=0", "rho_2=0", "rho_3=0"],
            "no governor (omega_g = 0)": [*DESIGN, "omega_g=0"],
            "no miss margin": [*DESIGN, "miss_margin=0"],
            "Euler pressure prediction (curvature = 0)": [*DESIGN, "curvature=0"],
            "the default set's lead shares (lead_trust = 0.7, lead_move = 0.1)": [
                *DESIGN,
                "lead_trust=0.7",
                "lead_move=0.1",
            ],
            "no braking envelope (tau_b = -1)": [*DESIGN, "tau_b=-1"],
            "hard position clip (clip_zone = 0)": [*DESIGN, "clip_zone=0"],
        },
    ),
    "nothing": (
        (0.0, 500.0, 300.0, 200.0, 100.0, 30.0),
        {
            "the default set": [],
            "no lag mode (lag_detect = 0)": ["lag_detect=0"],
            "no valve-gain estimate (valve_gain_prior = 0)": ["valve_gain_prior=0"],
            "no valve-gain spread (valve_gain_spread = 0)": ["valve_gain_spread=0"],
            "no one-sample barriers (rho_i = 0)": ["rho_1=0", "rho_2=0", "rho_3=0"],
            "no governor (omega_g = 0)": ["omega_g=0"],
            "no miss margin": ["miss_margin=0"],
            "Euler pressure prediction (curvature = 0)": ["curvature=0"],
            "no signed lead share (lead_trust = 0)": ["lead_trust=0"],
            "the lead's delay share in full (lead_move = 0)": ["lead_move=0"],
            "the rig's lead (lead_trust = 0, lead_move = 0)": ["lead_trust=0", "lead_move=0"],
            "no braking envelope (tau_b = -1)": ["tau_b=-1"],
            "hard position clip (clip_zone = 0)": ["clip_zone=0"],
        },
    ),
}
REFERENCES = ("sine", "arctan_sine")
SEEDS = (3000, 3001)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="local worker processes")
    args = ap.parse_args()
    with engine.connect(workers=args.workers) as client:
        for declared, (valves, variants) in VARIANTS.items():
            table = []
            for name, items in variants.items():
                todo = cases(valves, (0.7,), [declared], REFERENCES, ["ndo_anc"], SEEDS,
                             parse_changes(items))  # fmt: skip
                rows = engine.map_ordered(client, run_case, todo)
                table.append([name] + [
                    cut_cell([r for r in rows if r["f_real"] == f]) for f in valves
                ])  # fmt: skip
            header = [f"declared {declared}: NDO-ANC"] + [
                "ideal" if f == 0.0 else f"{f:g} Hz" for f in valves
            ]
            print(markdown_table(header, table), end="\n\n", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
