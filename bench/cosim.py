"""Benchmark: simulated seconds per wall second of four ways to run the same system.

Scenario: NDO-ANC on ``arctan_sine``, nominal plant, 1 ms steps, ``--stop`` seconds.
(a) the FMU system through our fmpy master (Jacobi), (b) the in-process core loop,
(c) ``fmpy.ssp.simulate_ssp`` on the same ``.ssp`` with the parameter set passed
explicitly (it ignores ParameterBindings), (d) libcosim on the same ``.ssp``.
Each is run ``--repeat`` times in this one process; the best time counts. Prints the
figures and their ratios. No targets: it measures.

Usage::

    python bench/cosim.py [--stop 2] [--repeat 3] [--out build]
"""

from __future__ import annotations

import argparse
import time
import zipfile
from pathlib import Path


def best_of(fn, repeat: int) -> float:
    """Smallest wall time [s] of ``repeat`` calls of ``fn``."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run_master(ssp: Path, stop: float) -> None:
    from ehss_fmu.cosim.master import run_ssp

    result = run_ssp(ssp, stop_time=stop)
    assert result.error is None, result.error


def run_core(stop: float) -> None:
    from ehss_fmu.loop import simulate

    assert simulate("ndo_anc", "arctan_sine", stop).error is None


def run_fmpy(ssp: Path, stop: float) -> None:
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssv

    params = ParameterSet(name="explicit")
    with zipfile.ZipFile(ssp) as zf:
        for comp, name in (
            ("plant", "plant_nominal.ssv"),
            ("controller", "controller_ndo_anc.ssv"),
        ):
            zf.extract(f"resources/{name}", ssp.parent / "bench_ssv")
            pset = read_ssv(str(ssp.parent / "bench_ssv" / "resources" / name))
            for p in pset.parameters:
                if p.type == "String":
                    continue  # fmpy's set_value has no String branch; the defaults match
                value = {"Real": float, "Integer": int}.get(p.type, str)(p.value)
                params.parameters.append(
                    Parameter(name=f"{comp}.{p.name}", type=p.type, value=value)
                )
    simulate_ssp(str(ssp), stop_time=stop, step_size=1e-3, parameter_set=params)


def run_libcosim(ssp: Path, stop: float) -> None:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp))
    assert ex.simulate_until(target_time=round(stop * 1e9))


def per_step_costs(n: int = 20000) -> None:
    """Print the cost of one controller step per algorithm and of one plant step."""
    from ehss_fmu.control import make_controller
    from ehss_fmu.control.gains import ALGORITHMS
    from ehss_fmu.model.plant import Plant
    from ehss_fmu.signals import make_reference

    ref = make_reference("arctan_sine")
    jets = [ref(k * 1e-3) for k in range(n)]
    for algorithm in ALGORITHMS:
        ctrl = make_controller(algorithm)
        t0 = time.perf_counter()
        for k in range(n):
            ctrl.step(k * 1e-3, (0.01, 0.1, 1e6), jets[k])
        print(f"controller step {algorithm:8s} {(time.perf_counter() - t0) / n * 1e6:7.1f} us")
    plant = Plant()
    t0 = time.perf_counter()
    for k in range(n):
        plant.step(k * 1e-3, 1e-3, 0.5)
    print(f"plant step (1 ms)        {(time.perf_counter() - t0) / n * 1e6:7.1f} us")


def main() -> None:
    """Measure and print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("build"))
    args = parser.parse_args()
    from ehss_fmu.fmi.build import ensure_built

    ssp = ensure_built(args.out)["ssp"]
    cases = {
        "(a) FMUs via our master": lambda: run_master(ssp, args.stop),
        "(b) in-process core loop": lambda: run_core(args.stop),
        "(c) fmpy.ssp.simulate_ssp": lambda: run_fmpy(ssp, args.stop),
        "(d) libcosim": lambda: run_libcosim(ssp, args.stop),
    }
    rates = {}
    for label, fn in cases.items():
        try:
            wall = best_of(fn, args.repeat)
        except Exception as exc:  # report, do not hide, a case that cannot run
            print(f"{label:28s} failed: {exc}")
            continue
        rates[label] = args.stop / wall
        print(
            f"{label:28s} {wall:8.3f} s wall for {args.stop:g} s"
            f"  ->  {rates[label]:7.2f} x real time"
        )
    base = rates.get("(a) FMUs via our master")
    if base:
        print(
            "ratios to (a):", ", ".join(f"{k.split()[0]} {v / base:.2f}" for k, v in rates.items())
        )


if __name__ == "__main__":
    main()
