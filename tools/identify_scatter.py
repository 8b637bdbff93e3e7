"""Are ``ehss identify``'s intervals as wide as its estimates scatter? (docs/own-actuator.md)

One hidden plant (tools/identify_coverage.py's draw ``--plant``), the same experiment
repeated with ``--noise-seeds`` sensor-noise seeds, each fitted for ``--fit`` (the other
parameters known at their hidden values). Per fitted parameter it prints the scatter of
the estimates about the hidden value over the median reported sigma, with the ratio's
95 % range from the chi-square law of a sample variance (1 inside it: the intervals are
honest), the mean error in sigmas, and how many 95 % intervals hold the hidden value::

    PYTHONPATH=. python3 tools/identify_scatter.py --plant 3 --noise-seeds 0-29 --fit m,beta_e
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from scipy.stats import chi2

from ehss_fmu.control.gains import ExcitationParams
from ehss_fmu.model.params import RIG_SENSORS
from ehss_fmu.study.excite import DURATION, hidden_plant, hidden_truth, log_columns, run_core
from ehss_fmu.study.identify import FITTED, check_log, identify
from ehss_fmu.study.tuning import parse_seeds


def one(args: tuple[int, int, tuple[str, ...]]) -> dict:
    plant_seed, noise_seed, fit = args
    model = hidden_plant(plant_seed)
    truth = hidden_truth(model)
    result = run_core(model, RIG_SENSORS.replace(seed=noise_seed), ExcitationParams(), DURATION)
    log = check_log(log_columns(result), f"hidden plant {plant_seed}, noise {noise_seed}")
    known = {"A": model.params.A, "p_s": model.params.p_s}
    known.update({n: truth[n] for n in FITTED if n not in fit})
    f = identify(log, known)
    return {
        "noise_seed": noise_seed,
        "seconds": f.seconds,
        "tau": f.tau,
        **{n: {"true": truth[n], "estimate": f.estimate[n], "sigma": f.sigma[n]} for n in fit},
    }


def table(rows: list[dict], fit: tuple[str, ...]) -> None:
    """Print each parameter's scatter against its reported sigma."""
    k = len(rows)
    lo_q, hi_q = (math.sqrt(chi2.ppf(q, k) / k) for q in (0.025, 0.975))
    print(f"{k} noise seeds; scatter/sigma = RMS(estimate - true) / median sigma, "
          f"its 95 % range for honest intervals [{lo_q:.2f}, {hi_q:.2f}]")  # fmt: skip
    print(f"{'parameter':12s} scatter/sigma  mean error/sigma  inside 95 %")
    for n in fit:
        err = np.array([r[n]["estimate"] - r[n]["true"] for r in rows])
        sig = np.array([r[n]["sigma"] for r in rows])
        ratio = math.sqrt(float(np.mean(err**2))) / float(np.median(sig))
        inside = int(np.sum(np.abs(err) <= 1.959963984540054 * sig))
        print(f"{n:12s} {ratio:8.2f}        {np.mean(err) / np.median(sig):+8.2f}"
              f"          {inside}/{k}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plant", type=int, default=3, help="hidden plant seed")
    ap.add_argument("--noise-seeds", default="0-29")
    ap.add_argument("--fit", default="m,beta_e", help="the fitted parameters, comma separated")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the per-seed results here")
    a = ap.parse_args()
    fit = tuple(a.fit.split(","))
    unknown = [n for n in fit if n not in FITTED]
    if unknown:
        ap.error(f"--fit {unknown[0]!r} is not a fitted parameter; choose from {', '.join(FITTED)}")
    jobs = [(a.plant, s, fit) for s in parse_seeds(a.noise_seeds)]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(one, jobs))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    table(rows, fit)


if __name__ == "__main__":
    main()
