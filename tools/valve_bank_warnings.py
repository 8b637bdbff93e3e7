"""When does NDO-ANC report a declared valve 2x off? (docs/actuator.md)

Runs NDO-ANC on the actuator map's declared ``half``, ``truth`` and ``double`` rows
(:mod:`ehss_fmu.study.actuator`, the rig set: its lag bank checked against the declared
valve; zeta 0.5/0.7/1.0, draws 3000-3001) and prints per row and real valve on how many
runs :meth:`~ehss_fmu.control.backstepping.Backstepping.valve_misfit` became non-zero or
:meth:`~ehss_fmu.control.backstepping.Backstepping.declared_unseen` true (the controller
FMU's warning), with which acting model over the declared (2x off or further) and when
first::

    PYTHONPATH=. python3 tools/valve_bank_warnings.py sine,arctan_sine,multisine,quasi_sine
"""

from __future__ import annotations

import math
import sys

from ehss_fmu.control import backstepping
from ehss_fmu.study.actuator import Case, simulate_case

VALVES = (500.0, 300.0, 200.0, 150.0, 100.0, 64.0, 45.0, 30.0)


def main() -> None:
    refs = (sys.argv[1] if len(sys.argv) > 1 else "sine,arctan_sine").split(",")
    seen: dict[int, tuple[float, float]] = {}
    step = backstepping.Backstepping.step

    def spy(self, t, measurements, reference):  # the first misfit of each controller
        u = step(self, t, measurements, reference)
        factor = self.valve_misfit() or (self.declared_unseen(t) and math.inf)
        if factor and id(self) not in seen:
            seen[id(self)] = (t, factor)
        return u

    backstepping.Backstepping.step = spy
    for declared in ("half", "truth", "double"):
        for f_real in VALVES:
            warned = []
            runs = 0
            for zeta in (0.5, 0.7, 1.0):
                for ref in refs:
                    for seed in (3000, 3001):
                        seen.clear()
                        simulate_case(Case("ndo_anc", ref, seed, f_real, zeta, declared))
                        runs += 1
                        warned += list(seen.values())
            first = min((t for t, _ in warned), default=float("nan"))
            models = sorted({round(f, 3) for _, f in warned})  # inf: unseen
            print(f"{declared:6s} {f_real:5.0f} Hz: {len(warned)}/{runs} warned, models "
                  f"{models}, first at t = {first:.3f} s", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
