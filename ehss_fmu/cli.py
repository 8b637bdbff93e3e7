"""The ``ehss`` command: build, run, validate, compare, sweep, tune, generate.

Argument parsing only: each subcommand's logic is an importable function
(:func:`ehss_fmu.study.main_job.run_main_job`, :func:`ehss_fmu.cosim.validate.validate`,
:func:`ehss_fmu.study.compare.compare_command`, :func:`ehss_fmu.study.sweep.sweep_command`,
:func:`ehss_fmu.study.tuning.tune_command`, :func:`ehss_fmu.study.rig.rig_command`,
:func:`ehss_fmu.fmi.build.build_command`, :func:`ehss_fmu.fmi.generate.generate_command`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .control.gains import ALGORITHMS
from .cosim import stepper
from .cosim.crosscheck import write_artefacts
from .cosim.validate import validate
from .experiment import ORDERS, STEADY_FROM, STOP_TIME
from .fmi.build import build_command
from .fmi.generate import generate_command
from .signals import SIGNALS
from .study.compare import compare_command
from .study.constraints import constraints_command
from .study.main_job import DEFAULT_OUT, run_main_job
from .study.rig import rig_command
from .study.sweep import METRICS, parse_value, sweep_command
from .study.tuning import RULES, SCENARIOS, tune_command


def parse_assignment(text: str) -> tuple[str, Any]:
    """``component.var=value`` -> (name, value) with value as float, int or str."""
    if "=" not in text:
        raise SystemExit(f"--set expects component.variable=value, got {text!r}")
    key, raw = text.split("=", 1)
    return key.strip(), parse_value(raw)


def _study_options(p: argparse.ArgumentParser) -> None:
    """Options ``compare`` and ``sweep`` share: steady part and cluster."""
    p.add_argument(
        "--steady-from",
        type=float,
        default=STEADY_FROM,
        metavar="SECONDS",
        help="start of the steady part the indices are computed over",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on this Dask cluster (tcp://host:8786) instead of local workers",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local single-threaded worker processes (default: all cores)",
    )


#: ``ehss compare`` options of the paper's scenario that the rig scenario does not take.
PAPER_ONLY = ("references", "duration", "uncertainty", "seed", "runs", "via", "steady_from",
              "build", "constraints")  # fmt: skip


def _check_compare_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse options that the chosen ``compare`` scenario would ignore."""
    if args.scenario == "rig":
        given = [n for n in PAPER_ONLY if getattr(args, n) != parser.get_default(n)]
        if given:
            names = ", ".join("--" + n.replace("_", "-") for n in given)
            parser.error(f"--scenario rig takes --test, --controllers, --workers, --scheduler "
                         f"and --out; not {names}")  # fmt: skip
    elif args.test != parser.get_default("test"):
        parser.error("--test applies to --scenario rig only (the paper's scenario: --seed, --runs)")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ehss`` console script."""
    parser = argparse.ArgumentParser(prog="ehss", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build plant.fmu, controller.fmu and ehss.ssp")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument(
        "--link-libpython",
        action="store_true",
        help="no-op, kept for old scripts: every build runs in native hosts (docs/hosts.md)",
    )
    p = sub.add_parser("run", help="the main job: run the SSP, print indices, write CSV + PNG")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--algorithm", default="ndo_anc")
    p.add_argument("--reference", default="arctan_sine")
    p.add_argument("--stop-time", type=float, default=STOP_TIME)
    p.add_argument(
        "--scenario", default="nominal", help="nominal, uncertain (+-10 %%) or rig (docs/rig.md)"
    )
    p.add_argument("--order", default="jacobi", choices=ORDERS)
    p.add_argument("--set", action="append", default=[], metavar="COMP.VAR=VALUE")
    p = compare = sub.add_parser(
        "compare", help="the paper's comparison: tables, figures, report.md"
    )
    p.add_argument("--out", type=Path, default=Path("results"))
    p.add_argument("--build", type=Path, default=DEFAULT_OUT, help="where the FMUs are built")
    p.add_argument("--references", default=",".join(SIGNALS))
    p.add_argument("--controllers", default=",".join(ALGORITHMS))
    p.add_argument("--duration", type=float, default=STOP_TIME)
    p.add_argument("--uncertainty", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=int, default=1, help="Monte Carlo plants per pair")
    _study_options(p)
    p.add_argument("--via", default="fmu", choices=("fmu", "core"))
    p.add_argument(
        "--scenario",
        default="paper",
        choices=("paper", "rig"),
        help="rig: the paper's experiments on the virtual rig (docs/rig.md), Monte Carlo "
        "over the --test draws with the rig gains (in-process)",
    )
    p.add_argument("--test", default="2000-2019", metavar="SEEDS", help="rig draws")
    p.add_argument(
        "--constraints",
        action="store_true",
        help="instead: each bound at 1.01-3x what the reference needs, max|x|/c and mean "
        "error per controller (constraints.csv/.md/.png; in-process, --duration > 0.5 s)",
    )
    p = sub.add_parser(
        "sweep", help="cases (a grid of --set values or a CSV) x references x seeds: one CSV"
    )
    p.add_argument("--out", type=Path, default=Path("results/sweep"))
    p.add_argument("--build", type=Path, default=DEFAULT_OUT, help="where the FMUs are built")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="COMP.VAR=V1,V2,...",
        help="a swept FMU parameter (repeat: every combination)",
    )
    p.add_argument("--cases", type=Path, default=None, help="CSV: header of names, row per case")
    p.add_argument("--references", default="sine")
    p.add_argument("--controllers", default="ndo_anc")
    p.add_argument("--duration", type=float, default=STOP_TIME)
    p.add_argument("--uncertainty", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=int, default=1, help="plants (seeds) per case")
    p.add_argument("--metric", default="mu_e", choices=METRICS, help="index in the figure")
    _study_options(p)
    p = sub.add_parser(
        "tune", help="tune every controller on training draws, judge on disjoint test draws"
    )
    p.add_argument("--out", type=Path, default=Path("results/tune"))
    p.add_argument("--scenario", default="family", choices=tuple(SCENARIOS))
    p.add_argument("--controllers", default=",".join(ALGORITHMS))
    p.add_argument("--train", default="100-107", metavar="SEEDS", help="e.g. 100-107 or 1,5")
    p.add_argument("--test", default="1000-1019", metavar="SEEDS", help="disjoint from --train")
    p.add_argument("--budget", type=int, default=30, help="candidate evaluations per controller")
    p.add_argument("--rule", default="worst", choices=RULES, help="cost over draws: worst or mean")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS")
    p.add_argument("--workers", type=int, default=None)
    p = sub.add_parser("validate", help="validate the FMUs and the SSP (for CI)")
    p.add_argument("folder", nargs="?", type=Path, default=DEFAULT_OUT)
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="folder with <model>_in.csv, _ref.csv, _ref.opt to cross-check against "
        "(default: those beside the FMUs)",
    )
    p = sub.add_parser(
        "generate", help="regenerate ssp/ and the docs' variable tables from the core"
    )
    p.add_argument("--root", type=Path, default=Path("."))
    p.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    if args.command == "build":
        if args.link_libpython:
            print(
                "note: --link-libpython is a no-op: every build runs in native hosts",
                file=sys.stderr,
            )
        code = build_command(args.out)
        if code == 0:  # the cross-check artefacts beside each FMU (docs/robustness.md)
            for name, files in write_artefacts(args.out).items():
                print(f"{name:10s} " + " ".join(str(p) for p in files.values()))
            if stepper.available():  # the master's compiled loop (else its Python loop)
                print(f"{'stepper':10s} {stepper.library()}")
        return code
    if args.command == "run":
        overrides = dict(parse_assignment(s) for s in args.set)
        return run_main_job(
            args.out,
            args.algorithm,
            args.reference,
            args.stop_time,
            args.scenario,
            overrides,
            args.order,
        )
    if args.command == "validate":
        return validate(args.folder, reference=args.reference)
    if args.command == "compare":
        _check_compare_options(compare, args)
    if args.command == "compare" and args.scenario == "rig":
        return rig_command(
            args.out, args.test, args.controllers.split(","), args.workers, args.scheduler
        )
    if args.command == "compare" and args.constraints:
        return constraints_command(
            args.out,
            args.controllers.split(","),
            args.references.split(","),
            args.duration,
            args.seed,
        )
    if args.command == "compare":
        return compare_command(
            args.out,
            args.references.split(","),
            args.controllers.split(","),
            args.duration,
            args.uncertainty,
            args.seed,
            args.runs,
            args.via,
            args.workers,
            args.build,
            args.scheduler,
            args.steady_from,
        )
    if args.command == "sweep":
        return sweep_command(
            args.out,
            args.set,
            args.cases,
            args.references.split(","),
            args.controllers.split(","),
            args.seed,
            args.runs,
            args.duration,
            args.uncertainty,
            args.metric,
            args.workers,
            args.scheduler,
            args.build,
            args.steady_from,
        )
    if args.command == "tune":
        return tune_command(
            args.out,
            args.scenario,
            args.controllers.split(","),
            args.train,
            args.test,
            args.budget,
            args.workers,
            args.scheduler,
            args.rule,
        )
    if args.command == "generate":
        return generate_command(args.root, args.check)
    return 2  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
