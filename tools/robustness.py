"""Check gain candidates on the paper's condition before adopting them as defaults.

``tools/tune.py`` optimises on the nominal plant; a gain set it proposes can sit close
to a stability limit that a +-10 % plant crosses. This script runs a candidate
(overrides of the NDO-ANC defaults) on ``--seeds`` perturbed plants with the
disturbances on, for the four references, against the other four controllers at their
defaults, and prints per reference: in how many runs NDO-ANC does *not* have the
smallest mu_e / Me, how many runs leave a bound, the mean mu_e [mm], the worst
mu_e(NDO-ANC)/mu_e(PID), and whether the constraint stress scenario stays in bounds.

How the NDO-ANC defaults were chosen: the descent proposed k_2 = 750, kappa_2 = 3277,
kappa_3 = 4800 (best nominal cost); on 10 plants those left a bound in 3-4 runs per
reference. Candidates between that and the previous defaults were checked here;
k_2 = 600, k_3 = 1500, kappa_2 = 400, kappa_3 = 600 was the first with no run leaving a
bound and NDO-ANC best in mu_e in all 40 runs (Me: 39 of 40). Reproduce with::

    python tools/robustness.py "dict(k_2=750., kappa_2=3277., kappa_3=4800.)" "dict()"
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ehss_fmu.control import make_controller
from ehss_fmu.control.gains import ALGORITHMS, NDOANCGains
from ehss_fmu.loop import constraint_stress, simulate
from ehss_fmu.model.plant import paper_plant
from ehss_fmu.signals import SIGNALS


def run(args: tuple[str, dict, str, int]) -> tuple[float, float, bool]:
    """(mu_e, Me, violated) of one steady-part run."""
    algorithm, overrides, reference, seed = args
    gains = dataclasses.replace(NDOANCGains(), **overrides) if algorithm == "ndo_anc" else None
    r = simulate(make_controller(algorithm, gains), reference, 2.0, plant=paper_plant(seed))
    idx = r.indices(0.5)
    return idx.mu_e, idx.Me, r.violated()


def main() -> None:
    """Evaluate each candidate given on the command line (Python dict literals)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidates", nargs="+", help='e.g. "dict(k_2=600.)"; "dict()" = defaults')
    parser.add_argument("--seeds", type=int, default=10)
    args = parser.parse_args()
    seeds = range(args.seeds)
    others = [a for a in ALGORITHMS if a != "ndo_anc"]
    with ProcessPoolExecutor() as pool:
        base = {
            (a, ref): list(pool.map(run, [(a, {}, ref, s) for s in seeds]))
            for a in others for ref in SIGNALS
        }  # fmt: skip
        for text in args.candidates:
            overrides = eval(text, {"dict": dict})
            parts = []
            for ref in SIGNALS:
                nd = list(pool.map(run, [("ndo_anc", overrides, ref, s) for s in seeds]))
                lose_mu = sum(nd[i][0] >= min(base[a, ref][i][0] for a in others) for i in seeds)
                lose_me = sum(nd[i][1] >= min(base[a, ref][i][1] for a in others) for i in seeds)
                ratio = max(nd[i][0] / base["pid", ref][i][0] for i in seeds)
                mean_mu = np.mean([x[0] for x in nd]) * 1e3
                parts.append(
                    f"{ref}: not best mu_e {lose_mu}, Me {lose_me}; out of bounds "
                    f"{sum(x[2] for x in nd)}; mean mu_e {mean_mu:.4f} mm;"
                    f" worst ratio to PID {ratio:.3f}"
                )
            gains = dataclasses.replace(NDOANCGains(), **overrides)
            stress = (
                "in bounds"
                if not constraint_stress("ndo_anc", gains=gains).violated()
                else "LEAVES a bound"
            )
            print(
                f"{text}\n  " + "\n  ".join(parts) + f"\n  constraint stress: {stress}", flush=True
            )


if __name__ == "__main__":
    main()
