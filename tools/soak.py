"""Soak: 600 s simulated through the two FMUs; memory growth and drift of the steady error.

Drives ``plant.fmu`` and ``controller.fmu`` of a build folder by hand through fmpy
(Jacobi, 1 ms, the default parameters and reference), keeping no time series: per
window of ``--window`` seconds it prints the resident set size and the window's mean
and maximum tracking error |y - y_d|. It passes if the RSS grows by at most
``--max-growth`` MB after the first window (imports, caches and allocator pools are warm
by then) and the mean error of the last window differs from that of the first steady
window by at most ``--max-drift`` (relative). Used by ``tests/test_robustness.py``
(``EHSS_SOAK=1``); by hand::

    PYTHONPATH=. python3 -m ehss_fmu.cli build --out build
    PYTHONPATH=. python3 tools/soak.py build --seconds 600
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

H = 1e-3


def rss_mb() -> float:
    """Current resident set size [MB] (Linux /proc)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20


def _unit(folder: Path, name: str):
    md = read_model_description(str(folder / f"{name}.fmu"))
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(folder / f"{name}.fmu")),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def soak(folder: Path, seconds: float = 600.0, window: float = 10.0) -> dict:
    """Run the loop for ``seconds`` [s] simulated; returns the per-window figures."""
    plant, p = _unit(folder, "plant")
    ctrl, c = _unit(folder, "controller")
    p_out = [p["y"], p["v"], p["p_L"]]
    c_in = [c["y"], c["v"], c["p_L"]]
    c_out = [c["u"], c["y_d"]]
    per_window = round(window / H)
    windows = []
    k = 0
    start = time.perf_counter()
    for _ in range(round(seconds / window)):
        err = np.empty(per_window)
        for i in range(per_window):
            t = k * H
            meas = plant.getReal(p_out)
            u, y_d = ctrl.getReal(c_out)  # Jacobi: u is the command computed at t_k-1
            err[i] = meas[0] - y_d
            ctrl.setReal(c_in, meas)
            plant.setReal([p["u"]], [u])
            ctrl.doStep(t, H)
            plant.doStep(t, H)
            k += 1
        a = np.abs(err)
        windows.append({
            "t_end": k * H, "rss_mb": rss_mb(), "mu_e_mm": 1e3 * float(a.mean()),
            "max_e_mm": 1e3 * float(a.max()), "wall_s": time.perf_counter() - start,
        })  # fmt: skip
        row = windows[-1]
        print(
            f"t = {row['t_end']:6.0f} s  RSS {row['rss_mb']:7.1f} MB  mu_e {row['mu_e_mm']:.4f} "
            f"mm  max|e| {row['max_e_mm']:.4f} mm  ({row['wall_s']:.0f} s wall)",
            flush=True,
        )
    for fmu in (plant, ctrl):
        fmu.terminate()
        fmu.freeInstance()
    return {"windows": windows}


def verdict(figures: dict, max_growth: float = 10.0, max_drift: float = 0.05) -> list[str]:
    """Problems with the soak figures (empty if it passed)."""
    w = figures["windows"]
    growth = w[-1]["rss_mb"] - w[0]["rss_mb"]
    steady = w[1] if len(w) > 1 else w[0]  # the first window holds the start-up
    drift = abs(w[-1]["mu_e_mm"] - steady["mu_e_mm"]) / steady["mu_e_mm"]
    print(
        f"RSS growth after the first window: {growth:.2f} MB; steady mu_e "
        f"{steady['mu_e_mm']:.4f} mm -> {w[-1]['mu_e_mm']:.4f} mm (drift {100 * drift:.2f} %)"
    )
    problems = []
    if growth > max_growth:
        problems.append(f"RSS grew by {growth:.2f} MB > {max_growth} MB")
    if drift > max_drift:
        problems.append(f"steady error drifted by {100 * drift:.2f} % > {100 * max_drift:g} %")
    return problems


def main(argv: list[str] | None = None) -> int:
    """Command line: ``soak.py FOLDER [--seconds S] [--window W]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--window", type=float, default=10.0)
    parser.add_argument("--max-growth", type=float, default=10.0, help="[MB]")
    parser.add_argument("--max-drift", type=float, default=0.05, help="relative")
    args = parser.parse_args(argv)
    problems = verdict(soak(args.folder, args.seconds, args.window), args.max_growth,
                       args.max_drift)  # fmt: skip
    for problem in problems:
        print(f"PROBLEM: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
