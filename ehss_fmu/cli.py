"""The ``ehss`` command: build, run, validate, compare, sweep, tune, excite, identify, generate.

Argument parsing only: each subcommand's logic is an importable function
(:func:`ehss_fmu.study.main_job.run_main_job`, :func:`ehss_fmu.cosim.validate.validate`,
:func:`ehss_fmu.study.compare.compare_command`, :func:`ehss_fmu.study.sweep.sweep_command`,
:func:`ehss_fmu.study.tuning.tune_command`, :func:`ehss_fmu.study.rig.rig_command`,
:func:`ehss_fmu.fmi.build.build_command`, :func:`ehss_fmu.fmi.generate.generate_command`,
:func:`ehss_fmu.study.excite.excite_command`, :func:`ehss_fmu.study.identify.identify_command`,
:func:`ehss_fmu.study.machine.tune_plant_command`,
:func:`ehss_fmu.study.machine.compare_plant_command`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from . import __version__
from .control.gains import ALGORITHMS
from .cosim import stepper
from .cosim.crosscheck import write_artefacts
from .cosim.validate import validate
from .experiment import ORDERS, STEADY_FROM, STOP_TIME
from .fmi.build import build_command
from .fmi.generate import generate_command
from .signals import SIGNALS
from .study import actuator
from .study.compare import compare_command
from .study.constraints import constraints_command
from .study.excite import DURATION as EXCITE_DURATION
from .study.excite import excite_command
from .study.identify import MAX_SECONDS, identify_command
from .study.machine import compare_plant_command, tune_plant_command
from .study.main_job import DEFAULT_OUT, run_main_job
from .study.main_job import SCENARIOS as RUN_SCENARIOS
from .study.rig import rig_command
from .study.sweep import METRICS, parse_value, sweep_command
from .study.tuning import RULES, SCENARIOS, tune_command


def parse_assignment(text: str) -> tuple[str, Any]:
    """``component.var=value`` -> (name, value) with value as float, int or str."""
    if "=" not in text:
        raise SystemExit(f"--set expects component.variable=value, got {text!r}")
    key, raw = text.split("=", 1)
    return key.strip(), parse_value(raw)


def _names(choices: tuple[str, ...] | list[str]) -> str:
    """``a, b, c`` for a help text (argparse's ``%`` escaped)."""
    return ", ".join(choices).replace("%", "%%")


def _study_options(p: argparse.ArgumentParser) -> None:
    """Options ``compare`` and ``sweep`` share: steady part and cluster."""
    p.add_argument(
        "--steady-from",
        type=float,
        default=STEADY_FROM,
        metavar="SECONDS",
        help="start of the steady part the indices are computed over [s] (default: %(default)s)",
    )
    _cluster_options(p)


def _cluster_options(p: argparse.ArgumentParser) -> None:
    """Where a study runs: local Dask workers or the user's scheduler."""
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on this Dask cluster (tcp://host:8786) instead of local workers "
        "(default: a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local single-threaded worker processes (default: all cores)",
    )


def _plant_draw_options(p: argparse.ArgumentParser) -> None:
    """Duration, uncertainty and seed of the plants a study draws."""
    p.add_argument(
        "--duration",
        type=float,
        default=STOP_TIME,
        metavar="SECONDS",
        help="simulated time of each run [s] (default: %(default)s)",
    )
    p.add_argument(
        "--uncertainty",
        type=float,
        default=0.1,
        metavar="FRACTION",
        help="plant parameters drawn within +-FRACTION of nominal (0.1 = +-10 %%; "
        "0 = the nominal plant) (default: %(default)s)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the first plant draw; run k uses seed + k (default: %(default)s)",
    )


def _out_option(p: argparse.ArgumentParser, default: Path, what: str) -> None:
    p.add_argument(
        "--out", type=Path, default=default, metavar="DIR",
        help=f"{what} (default: %(default)s)",
    )  # fmt: skip


def _build_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--build", type=Path, default=DEFAULT_OUT, metavar="DIR",
        help="where the FMUs are built, rebuilt when their sources changed "
        "(default: %(default)s)",
    )  # fmt: skip


def _list_option(p: argparse.ArgumentParser, name: str, default: str, names: tuple) -> None:
    p.add_argument(
        f"--{name}", default=default, metavar="A,B,...",
        help=f"comma-separated, of: {_names(names)} (default: %(default)s)",
    )  # fmt: skip


#: ``ehss compare`` options that only some scenarios take: scenario -> those it takes.
SCENARIO_OPTIONS = {
    "paper": ("references", "duration", "uncertainty", "seed", "runs", "via", "steady_from",
              "build", "constraints"),
    "rig": ("test",),
    "actuator": ("test", "references", "valves", "zetas", "declared", "ndo_anc"),
    "plant": ("test", "build", "plant", "params"),
}  # fmt: skip
#: The default draws of the in-process scenarios (``--test``).
TEST_DEFAULT = {"rig": "2000-2019", "actuator": actuator.DEFAULT_TEST}


def _check_compare_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuse options that the chosen ``compare`` scenario would ignore."""
    takes = SCENARIO_OPTIONS[args.scenario]
    every = (n for names in SCENARIO_OPTIONS.values() for n in names)
    others = dict.fromkeys(n for n in every if n not in takes)
    given = [n for n in others if getattr(args, n) != parser.get_default(n)]
    if given:
        names = ", ".join("--" + n.replace("_", "-") for n in given)
        own = ", ".join("--" + n.replace("_", "-") for n in takes)
        parser.error(f"--scenario {args.scenario} does not take {names} (of the options only "
                     f"some scenarios take, it takes {own})")  # fmt: skip
    if args.scenario == "plant" and (args.plant is None or args.params is None):
        parser.error("--plant PLANT.ssv needs --params DIR (the folder of `ehss tune --plant`)")
    if args.test is None and args.scenario in TEST_DEFAULT:
        args.test = TEST_DEFAULT[args.scenario]


def build_parser() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    """The ``ehss`` parser and its ``compare`` subparser (for the scenario checks)."""
    parser = argparse.ArgumentParser(prog="ehss", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"ehss-fmu {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build plant.fmu, controller.fmu and ehss.ssp")
    _out_option(p, DEFAULT_OUT, "folder for plant.fmu, controller.fmu, ehss.ssp, ehss_rig.ssp")
    p.add_argument(
        "--link-libpython",
        action="store_true",
        help="no-op, kept for old scripts: every build runs in native hosts (docs/hosts.md)",
    )
    p = sub.add_parser("run", help="the main job: run the SSP, print indices, write CSV + PNG")
    _out_option(p, DEFAULT_OUT, "folder of the FMUs (rebuilt when stale), the CSV and the PNG")
    p.add_argument(
        "--algorithm", default="ndo_anc", choices=ALGORITHMS,
        help=f"controller: {_names(ALGORITHMS)} (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--reference", default="arctan_sine", choices=tuple(SIGNALS),
        help=f"reference signal y_d: {_names(tuple(SIGNALS))} (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--stop-time", type=float, default=STOP_TIME, metavar="SECONDS",
        help="simulated time [s] (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--scenario", default="nominal", choices=RUN_SCENARIOS,
        help="nominal plant, uncertain (+-10 %% and disturbances) or rig (docs/rig.md) "
        "(default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--order", default="jacobi", choices=ORDERS,
        help="co-simulation order: jacobi (the command reaches the plant one sample later, "
        "as libcosim) or gauss_seidel (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="COMP.VAR=VALUE",
        help="set an FMU variable, e.g. plant.m=22 or controller.ndo_anc.valve_omega=400 "
        "(repeatable; default: none)",
    )  # fmt: skip
    p = compare = sub.add_parser(
        "compare", help="the paper's comparison: tables, figures, report.md"
    )
    _out_option(p, Path("results"), "folder for the tables, figures and report.md")
    _build_option(p)
    _list_option(p, "references", ",".join(SIGNALS), tuple(SIGNALS))
    _list_option(p, "controllers", ",".join(ALGORITHMS), ALGORITHMS)
    _plant_draw_options(p)
    p.add_argument(
        "--runs", type=int, default=1, metavar="N",
        help="Monte Carlo plants per controller and reference (default: %(default)s)",
    )  # fmt: skip
    _study_options(p)
    p.add_argument(
        "--via", default="fmu", choices=("fmu", "core"),
        help="fmu: through the FMUs and our master; core: the in-process loop, the same "
        "numbers (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--scenario",
        default="paper",
        choices=("paper", "rig", "actuator", "plant"),
        help="paper: the paper's simulations; rig: its experiments on the virtual rig "
        "(docs/rig.md), Monte Carlo over the --test draws with the rig gains; actuator: "
        "the robustness map over real and declared servo valves (docs/actuator.md); rig "
        "and actuator run in-process; plant: your machine (set by --plant; "
        "docs/own-actuator.md) (default: %(default)s)",
    )
    p.add_argument(
        "--plant", type=Path, default=None, metavar="PLANT.ssv",
        help="your machine's plant set (ehss identify's plant_identified.ssv): the tuned "
        "controllers of --params through the FMUs on its test draws (default: none)",
    )  # fmt: skip
    p.add_argument(
        "--params", type=Path, default=None, metavar="DIR",
        help="with --plant: the folder of `ehss tune --plant` (default: none)",
    )  # fmt: skip
    p.add_argument(
        "--test", default=None, metavar="SEEDS",
        help="draws, e.g. 2000-2019 or 1,5 (--scenario rig, actuator or --plant only; "
        f"default: {TEST_DEFAULT['rig']} for rig, {TEST_DEFAULT['actuator']} for actuator, "
        "the tuning's test draws for --plant)",
    )  # fmt: skip
    p.add_argument(
        "--valves", default="ideal,500,300,200,150,100,64,45,30", metavar="HZ,...",
        help="real servo valves' natural frequencies [Hz], 'ideal' = no valve dynamics "
        "(--scenario actuator only; default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--zetas", default="0.5,0.7,1.0", metavar="Z,...",
        help="real servo valves' damping ratios [1] (--scenario actuator only; default: "
        "%(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--declared", default=",".join(actuator.DECLARED), metavar="M,...",
        help=f"what the controllers are told about the valve, of: {_names(actuator.DECLARED)} "
        "(--scenario actuator only; default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--ndo-anc", action="append", default=[], metavar="NAME=VALUE",
        help="an NDO-ANC parameter set on top of its set in every run, an ablation, e.g. "
        "rho_3=0 (repeatable; --scenario actuator only; default: none)",
    )  # fmt: skip
    p.add_argument(
        "--constraints",
        action="store_true",
        help="instead: each bound at 1.01-3x what the reference needs, max|x|/c and mean "
        "error per controller (constraints.csv/.md/.png; in-process, --duration > 0.5 s)",
    )
    p = sub.add_parser(
        "sweep", help="cases (a grid of --set values or a CSV) x references x seeds: one CSV"
    )
    _out_option(p, Path("results/sweep"), "folder for sweep.csv and its figure")
    _build_option(p)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="COMP.VAR=V1,V2,...",
        help="a swept FMU parameter (repeat: every combination; default: none)",
    )
    p.add_argument(
        "--cases", type=Path, default=None, metavar="CSV",
        help="instead of --set: a CSV with a header of COMP.VAR names and a row per case "
        "(default: none)",
    )  # fmt: skip
    _list_option(p, "references", "sine", tuple(SIGNALS))
    _list_option(p, "controllers", "ndo_anc", ALGORITHMS)
    _plant_draw_options(p)
    p.add_argument(
        "--runs", type=int, default=1, metavar="N",
        help="plants (seeds) per case (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--metric", default="mu_e", choices=METRICS,
        help=f"index shown in the figure: {_names(METRICS)} (default: %(default)s)",
    )  # fmt: skip
    _study_options(p)
    p = sub.add_parser(
        "tune", help="tune every controller on training draws, judge on disjoint test draws"
    )
    _out_option(p, Path("results/tune"), "folder for report.md, runs.csv and gains.json")
    p.add_argument(
        "--scenario", default="family", choices=tuple(SCENARIOS),
        help=f"draws to tune on: {_names(tuple(SCENARIOS))} (docs/tuning.md; "
        "default: %(default)s)",
    )  # fmt: skip
    _list_option(p, "controllers", ",".join(ALGORITHMS), ALGORITHMS)
    p.add_argument(
        "--train", default="100-107", metavar="SEEDS",
        help="training draws, e.g. 100-107 or 1,5 (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--test", default="1000-1019", metavar="SEEDS",
        help="test draws, disjoint from --train (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--budget", type=int, default=30, metavar="N",
        help="candidate evaluations per controller (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--rule", default="worst", choices=RULES,
        help=f"cost over the training draws: {_names(RULES)} (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--refine", type=Path, default=None, metavar="DIR",
        help="a second stage: start every controller from DIR/gains.json (an earlier tune "
        "of the same scenario, or with --plant of the same plant, uncertainty and bounds) "
        "and scale by the fine factors 1.25 and 1.1 only (default: none)",
    )  # fmt: skip
    p.add_argument(
        "--plant", type=Path, default=None, metavar="PLANT.ssv",
        help="tune for your machine instead of --scenario: draws about this plant set "
        "(ehss identify's plant_identified.ssv; docs/own-actuator.md) (default: none)",
    )  # fmt: skip
    p.add_argument(
        "--uncertainty", type=float, default=0.1, metavar="FRACTION",
        help="with --plant: the draws' plant parameters and valve bandwidth within "
        "+-FRACTION of the set (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--bound", action="append", default=[], metavar="NAME=VALUE",
        help="with --plant: your machine's bound, e.g. c_y=0.15 (stroke [m]), c_v (speed "
        "[m/s]), c_p (pressure rating [Pa]), c_u (valve input [V]), or a lower one c_y_lo "
        "...; repeatable (default: the controller's default bounds)",
    )  # fmt: skip
    _cluster_options(p)
    p = sub.add_parser(
        "excite", help="write an identification experiment: excite.csv, controller_excite.ssv"
    )
    _out_option(p, Path("results/excite"), "folder for excite.csv, controller_excite.ssv, log.csv")
    _build_option(p)
    p.add_argument(
        "--set", action="append", default=[], metavar="excite.NAME=VALUE",
        help="a parameter of the experiment, e.g. excite.u_amplitude=0.5 (repeatable; "
        "docs/variables.md; default: none)",
    )  # fmt: skip
    p.add_argument(
        "--duration", type=float, default=EXCITE_DURATION, metavar="SECONDS",
        help="length of the experiment [s] (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--plant", type=Path, default=None, metavar="PLANT.ssv",
        help="also run it through the FMUs on this plant set and write log.csv, what "
        "`ehss identify` reads (default: none)",
    )  # fmt: skip
    p = sub.add_parser("identify", help="fit the plant's parameters to a logged experiment (CSV)")
    p.add_argument(
        "data",
        type=Path,
        metavar="DATA.csv",
        help="the log: columns time, u, y, p_L (v optional), at the sample rate",
    )
    _out_option(
        p, Path("results/identify"),
        "folder for plant_identified.ssv, controller_identified.ssv, identify.md, identify.png",
    )  # fmt: skip
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE",
        help="a plant parameter you know, by its plant FMU name, e.g. A=2e-3 (A and p_s "
        "are required; repeatable; default: none)",
    )  # fmt: skip
    p.add_argument(
        "--known", type=Path, default=None, metavar="FILE.ssv",
        help="known plant parameters as an .ssv (--set applies after it; default: none)",
    )  # fmt: skip
    p.add_argument(
        "--segment", type=float, default=0.5, metavar="SECONDS",
        help="length of the multiple-shooting segments the log is cut into [s] "
        "(default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--max-seconds", type=float, default=MAX_SECONDS, metavar="SECONDS",
        help="wall time the fit may take before it gives up, writing nothing [s] "
        "(default: %(default)s)",
    )  # fmt: skip
    p = sub.add_parser("validate", help="validate the FMUs and the SSP (for CI)")
    p.add_argument(
        "folder", nargs="?", type=Path, default=DEFAULT_OUT,
        help="folder with plant.fmu, controller.fmu and ehss.ssp (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        metavar="DIR",
        help="folder with <model>_in.csv, _ref.csv, _ref.opt to cross-check against "
        "(default: those beside the FMUs)",
    )
    p = sub.add_parser(
        "generate", help="regenerate ssp/ and the docs' variable tables from the core"
    )
    p.add_argument(
        "--root", type=Path, default=Path("."), metavar="DIR",
        help="the source tree holding ssp/ and docs/ (default: %(default)s, the current folder)",
    )  # fmt: skip
    p.add_argument("--check", action="store_true", help="only report stale files")
    return parser, compare


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ehss`` console script."""
    parser, compare = build_parser()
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
        if args.plant is not None and args.scenario == "paper":
            args.scenario = "plant"
        _check_compare_options(compare, args)
    if args.command == "compare" and args.scenario == "plant":
        return compare_plant_command(
            args.out, args.plant, args.params, args.test, args.workers, args.scheduler,
            args.build,
        )  # fmt: skip
    if args.command == "compare" and args.scenario == "actuator":
        refs = args.references.split(",")
        return actuator.actuator_command(
            args.out,
            args.test,
            args.controllers.split(","),
            None if refs == list(SIGNALS) else refs,
            args.valves,
            args.zetas,
            args.declared,
            args.workers,
            args.scheduler,
            args.ndo_anc,
        )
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
    if args.command == "tune" and args.plant is not None:
        if args.scenario != "family":
            parser.error("--plant replaces --scenario: give one of them")
        return tune_plant_command(
            args.out, args.plant, args.bound, args.uncertainty, args.controllers.split(","),
            args.train, args.test, args.budget, args.workers, args.scheduler, args.rule,
            args.refine,
        )  # fmt: skip
    if args.command == "tune":
        if args.bound or args.uncertainty != 0.1:
            parser.error("--bound and --uncertainty go with --plant")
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
            args.refine,
        )
    if args.command == "excite":
        sets = [parse_assignment(text) for text in args.set]
        return excite_command(args.out, sets, args.duration, args.plant, args.build)
    if args.command == "identify":
        sets = [parse_assignment(text) for text in args.set]
        return identify_command(
            args.data, sets, args.known, args.out, args.segment, args.max_seconds
        )
    if args.command == "generate":
        return generate_command(args.root, args.check)
    return 2  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
