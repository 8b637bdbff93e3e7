"""How often NDO-ANC's pressure loop limit-cycles at default bounds: docs/constraints.md.

With the valve-gain band (the default) none of 1000 plants does; ``--gains
'{"valve_gain_prior": 0}'`` shows the design without it (118 of 8000 runs).

Runs NDO-ANC with its default gains and bounds on the +-10 % plants 0..N-1 with the paper's
disturbances (``paper_plant(seed)``, 0.6 s, 1 ms) for every reference and both master
orders, and counts the runs whose p_L over t >= 0.3 s has a limit-cycle index
(``ehss_fmu.metrics.limit_cycle_index``) above the threshold; prints per reference and
order the count, the plants and their index, and the valve-gain ratio r of those plants
(dp_L/du of the plant over that of the nominal model: what ``r_hat`` estimates). Gain
overrides go in ``--gains`` as JSON, e.g. ``--gains '{"valve_gain_prior": 0}'`` (the
design without the valve-gain band). Reproduce::

    PYTHONPATH=. python3 tools/limit_cycles.py --plants 1000    # about 35 s
"""

from __future__ import annotations

import argparse
import json

from ehss_fmu.control import make_controller
from ehss_fmu.control.factory import default_gains
from ehss_fmu.control.nominal import input_gain_ratio
from ehss_fmu.experiment import ORDERS, sample_delay
from ehss_fmu.loop import simulate
from ehss_fmu.metrics import limit_cycle_index
from ehss_fmu.model.plant import paper_plant
from ehss_fmu.signals import SIGNALS


def main() -> None:
    """Scan the plants and print the runs that limit-cycle."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=1000, help="plants 0..N-1")
    ap.add_argument("--threshold", type=float, default=0.05, help="limit-cycle index above")
    ap.add_argument("--gains", default="{}", help="NDO-ANC gain overrides (JSON)")
    args = ap.parse_args()
    gains = default_gains("ndo_anc").replace(**json.loads(args.gains))
    for order in ORDERS:
        for reference in sorted(SIGNALS):
            cycling = []
            for seed in range(args.plants):
                controller = make_controller(
                    "ndo_anc", gains=gains, sample_delay=sample_delay(order)
                )
                r = simulate(controller, reference, 0.6, plant=paper_plant(seed), order=order)
                index = limit_cycle_index(r.p_L[r.t >= 0.3])
                if index > args.threshold:
                    ratio = input_gain_ratio(paper_plant(seed).params)
                    cycling.append(f"{seed} ({index:.2f}, r {ratio:.2f})")
            print(f"{order} {reference}: {len(cycling)} of {args.plants}: {', '.join(cycling)}")


if __name__ == "__main__":
    main()
