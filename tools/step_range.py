"""Measure, per algorithm, the communication steps in which the sampled loop stays stable.

Each controller is designed for one sample period (``h = 1 ms``). This script runs the
in-process loop (:func:`ehss_fmu.loop.simulate`, Jacobi order, nominal plant, default
gains, plant started on the reference) for the paper's four references over a grid of
steps ``h`` and classifies each run:

* **diverges**: the plant state stops being finite, or a state leaves its bound
  (max |y|/c_y, |v|/c_v or |p_L|/c_p reaches 1) within the 2 s experiment;
* **stable**: it does not diverge and its mean steady error mu_e (t >= 0.5 s) is at most
  ``DEGRADE`` times mu_e at the design step, for every reference;
* otherwise **degraded** (bounded, but tracking clearly worse than designed).

Per algorithm it prints the contiguous range of grid steps around 1 ms that are stable
for every reference, the smallest grid step above it at which some reference diverges
and the largest such step below it (None if none does). The
result is the table ``STEP_RANGES`` in ``ehss_fmu/control/step_range.py``; the
controller FMU checks it at its first ``fmi2DoStep``. Reproduce with::

    PYTHONPATH=. python3 tools/step_range.py            # all algorithms, ~8 min on one core
    PYTHONPATH=. python3 tools/step_range.py pid smc    # a subset
"""

from __future__ import annotations

import sys

import numpy as np

from ehss_fmu.control.gains import ALGORITHMS, Bounds
from ehss_fmu.experiment import STEADY_FROM, STEP_SIZE, STOP_TIME
from ehss_fmu.loop import simulate
from ehss_fmu.metrics import constraint_margins, tracking_indices

#: Steps tried [s].
GRID = (1e-4, 2e-4, 5e-4, 1e-3, 1.5e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3, 8e-3, 1e-2, 1.5e-2, 2e-2)
REFERENCES = ("arctan_sine", "sine", "multisine", "quasi_sine")
#: A stable run tracks at most this many times worse (mu_e) than at the design step.
DEGRADE = 2.0


def classify(algorithm: str, reference: str, h: float, mu_design: float | None) -> tuple:
    """(verdict, mu_e [m], worst state margin) of one run."""
    r = simulate(algorithm, reference, STOP_TIME, h=h)
    bounds = Bounds()
    if r.error is not None or len(r.data) < round(STOP_TIME / h) + 1:
        return "diverges", float("nan"), float("inf")
    margins = constraint_margins(r["plant.y"], r["plant.v"], r["plant.p_L"], r["plant.u"],
                                 bounds.as_tuple())  # fmt: skip
    worst = max(margins["y"], margins["v"], margins["p_L"])
    if worst >= 1.0:
        return "diverges", float("nan"), worst
    mu = tracking_indices(r["time"], r["plant.y"] - r["controller.y_d"], STEADY_FROM).mu_e
    if mu_design is not None and mu > DEGRADE * mu_design:
        return "degraded", mu, worst
    return "stable", mu, worst


def measure(algorithm: str) -> tuple[float, float, float | None, float | None]:
    """(lowest and highest stable step, smallest diverging step above the stable range,
    largest diverging step below it) [s]; None where no grid step diverges."""
    verdicts: dict[float, list[str]] = {h: [] for h in GRID}
    for reference in REFERENCES:
        _, mu_design, _ = classify(algorithm, reference, STEP_SIZE, None)
        for h in GRID:
            verdict, mu, worst = classify(algorithm, reference, h, mu_design)
            verdicts[h].append(verdict)
            print(f"{algorithm:8s} {reference:12s} h = {h * 1e3:5.2f} ms  {verdict:9s} "
                  f"mu_e = {mu * 1e3:8.3f} mm  margin = {worst:.3f}", flush=True)  # fmt: skip
    ok = [all(v == "stable" for v in verdicts[h]) for h in GRID]
    i = GRID.index(STEP_SIZE)
    lo = hi = i
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi + 1 < len(GRID) and ok[hi + 1]:
        hi += 1
    above = [h for h in GRID[hi + 1 :] if "diverges" in verdicts[h]]
    below = [h for h in GRID[:lo] if "diverges" in verdicts[h]]
    return GRID[lo], GRID[hi], (above[0] if above else None), (below[-1] if below else None)


def main(argv: list[str]) -> int:
    """Measure the algorithms named in ``argv`` (default: all) and print the table."""
    table = {name: measure(name) for name in (argv or ALGORITHMS)}
    print("\nSTEP_RANGES = {")
    for name, (lo, hi, above, below) in table.items():
        print(f'    "{name}": StepRange({lo!r}, {hi!r}, {above!r}, {below!r}),')
    print("}")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main(sys.argv[1:]))
