"""The ``ehss`` command: build, run, validate (and the paper comparison).

Each subcommand's logic is an importable function (:func:`run_main_job`,
:func:`validate`, ...); ``main`` only parses arguments.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

DEFAULT_OUT = Path("build")


class Progress:
    """A one-line progress bar with ETA on stderr."""

    def __init__(self, label: str, stream: Any = None):
        self.label = label
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = -1.0

    def __call__(self, fraction: float) -> None:
        if not self.tty:
            # Logs (CI) get a line per quarter, not a carriage-return animation.
            if fraction < 1.0 and fraction - self.last < 0.25:
                return
            self.last = fraction
            elapsed = time.perf_counter() - self.start
            eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
            self.stream.write(
                f"{self.label}: {100 * fraction:5.1f} % after {elapsed:.1f} s, ETA {eta:.1f} s\n"
            )
            self.stream.flush()
            return
        elapsed = time.perf_counter() - self.start
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        bar = "#" * int(30 * fraction)
        self.stream.write(f"\r{self.label} [{bar:<30}] {100 * fraction:5.1f} %  ETA {eta:5.1f} s ")
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


def ensure_built(out: Path) -> dict[str, Path]:
    """Build the FMUs and the SSP into ``out`` unless they are current with the sources."""
    from .build import build_all, is_current

    paths = {name: out / f"{name}.fmu" for name in ("plant", "controller")}
    paths["ssp"] = out / "ehss.ssp"
    if is_current(out):
        return paths
    print(f"building FMUs and SSP into {out}/ ...", file=sys.stderr)
    return build_all(out)


def parse_assignment(text: str) -> tuple[str, Any]:
    """``component.var=value`` -> (name, value) with value as float, int or str."""
    if "=" not in text:
        raise SystemExit(f"--set expects component.variable=value, got {text!r}")
    key, raw = text.split("=", 1)
    value: Any = raw
    for cast in (int, float):
        try:
            value = cast(raw)
            break
        except ValueError:
            continue
    return key.strip(), value


def run_main_job(
    out: Path = DEFAULT_OUT,
    algorithm: str = "ndo_anc",
    reference: str = "arctan_sine",
    stop_time: float = 2.0,
    scenario: str = "nominal",
    overrides: dict[str, Any] | None = None,
    order: str = "jacobi",
) -> int:
    """Build if needed, run the SSP through our master, print indices, write CSV + PNG."""
    from .master import MasterError, simulate_ssp
    from .metrics import constraint_margins, control_effort, tracking_indices
    from .params import ALGORITHMS, Bounds
    from .plots import tracking_figure
    from .references import make_reference

    if algorithm not in ALGORITHMS:
        raise SystemExit(f"--algorithm {algorithm!r} is unknown; allowed: {', '.join(ALGORITHMS)}")
    if scenario not in ("nominal", "uncertain"):
        raise SystemExit(f"--scenario {scenario!r} is unknown; allowed: nominal, uncertain")
    ref = make_reference(reference)
    paths = ensure_built(out)
    sets = []
    if scenario == "uncertain":
        sets.append(("plant", _resource(paths["ssp"], "plant_uncertain.ssv", out)))
    sets.append(("controller", _resource(paths["ssp"], f"controller_{algorithm}.ssv", out)))
    settings: dict[str, Any] = {"controller.reference": reference, "plant.y_0": ref(0.0)[0]}
    if order == "gauss_seidel":
        # The controller steps first and its command reaches the plant without delay.
        settings["controller.sample_delay"] = 0
    settings.update(overrides or {})
    print(
        f"running {paths['ssp']}: {algorithm} on {reference}, {scenario} plant, "
        f"{stop_time:g} s, {order}",
        file=sys.stderr,
    )
    try:
        result = simulate_ssp(
            paths["ssp"],
            sets,
            settings,
            stop_time=stop_time,
            order=order,
            progress=Progress("simulating"),
        )
    except MasterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    csv_path = result.write_csv(out / "results" / f"{algorithm}_{reference}.csv")
    if result.error:
        print(f"error: {result.error}", file=sys.stderr)
        print(f"partial results ({len(result.data)} samples) written to {csv_path}")
        return 1
    t = result["time"]
    e = result["plant.y"] - result["controller.y_d"]
    bounds = Bounds()
    for key, value in settings.items():
        if key.startswith("controller.c_"):
            bounds = bounds.replace(**{key.split(".", 1)[1]: float(value)})
    whole = tracking_indices(t, e)
    steady = tracking_indices(t, e, 0.5) if t[-1] > 0.5 else whole
    margins = constraint_margins(
        result["plant.y"],
        result["plant.v"],
        result["plant.p_L"],
        result["plant.u"],
        bounds.as_tuple(),
    )
    effort = control_effort(t, result["plant.u"])
    print(f"{'':14s}{'Me [mm]':>10s}{'mu_e [mm]':>11s}{'sigma_e [mm]':>14s}")
    for label, idx in (("whole run", whole), ("t >= 0.5 s", steady)):
        print(f"{label:14s}{idx.Me * 1e3:10.4f}{idx.mu_e * 1e3:11.4f}{idx.sigma_e * 1e3:14.4f}")
    print("constraint margins max|x|/c: " + ", ".join(f"{k} {v:.3f}" for k, v in margins.items()))
    print(f"control effort: RMS u {effort['u_rms']:.3f} V, RMS du/dt {effort['du_rms']:.1f} V/s")
    png = tracking_figure(
        {
            algorithm: {
                "t": t,
                "y": result["plant.y"],
                "y_d": result["controller.y_d"],
                "u": result["plant.u"],
            }
        },
        out / "results" / f"{algorithm}_{reference}.png",
        title=f"{algorithm} on {reference} ({scenario} plant)",
    )
    print(f"wrote {csv_path}")
    print(f"wrote {png}")
    return 0


def _resource(ssp: Path, name: str, out: Path) -> Path:
    """Extract ``resources/<name>`` of the SSP next to it (for binding by path)."""
    import zipfile

    dest = out / "ssv" / name
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(ssp) as zf:
        dest.write_bytes(zf.read(f"resources/{name}"))
    return dest


def validate(folder: Path = DEFAULT_OUT, smoke_time: float = 0.05) -> int:
    """validate_fmu on both FMUs, the SSD schema check and a short run; 0 if all pass."""
    from fmpy.ssp.ssd import read_ssd
    from fmpy.validation import validate_fmu

    from .master import MasterError, simulate_ssp

    problems: list[str] = []
    for name in ("plant", "controller"):
        path = folder / f"{name}.fmu"
        if not path.exists():
            problems.append(f"{path}: missing (run 'ehss build --out {folder}')")
            continue
        try:
            found = validate_fmu(str(path))
        except Exception as exc:  # a broken archive is a finding, not a crash
            found = [f"cannot be read as an FMU: {exc}"]
        problems += [f"{path}: {p}" for p in found]
        print(f"{path}: {'OK' if not found else f'{len(found)} problem(s)'}")
    ssp = folder / "ehss.ssp"
    if ssp.exists():
        try:
            read_ssd(str(ssp), validate=True)
            print(f"{ssp}: SSD passes the SSP 1.0 schema")
            result = simulate_ssp(ssp, stop_time=smoke_time)
            if result.error:
                problems.append(f"{ssp}: smoke run failed: {result.error}")
            else:
                print(f"{ssp}: smoke run of {smoke_time:g} s OK ({len(result.data)} samples)")
        except (MasterError, Exception) as exc:  # any failure is a finding here
            problems.append(f"{ssp}: {exc}")
    else:
        problems.append(f"{ssp}: missing (run 'ehss build --out {folder}')")
    if not problems:
        problems += native_host_check(folder)
    for p in problems:
        print(f"PROBLEM: {p}", file=sys.stderr)
    print("validation " + ("passed" if not problems else f"failed: {len(problems)} problem(s)"))
    return 0 if not problems else 1


def compare_command(args: argparse.Namespace) -> int:
    """Run the comparison and print its tables."""
    from .compare import compare, format_markdown

    try:
        result = compare(
            args.out,
            args.references.split(","),
            args.controllers.split(","),
            args.duration,
            args.uncertainty,
            args.seed,
            args.runs,
            args.via,
            args.workers,
            progress=Progress(f"{args.runs} x comparison"),
            build_dir=args.build,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for ref, rows in result["tables"].items():
        print(f"\n## {ref}\n")
        print(format_markdown(rows))
    for ref, rows in result["montecarlo"].items():
        print(f"\n## Monte Carlo: {ref}\n")
        print(format_markdown(rows))
    print(f"\nwrote {args.out / 'report.md'} ({result['elapsed']:.1f} s)")
    return 0


def native_host_check(folder: Path) -> list[str]:
    """Run both FMUs in the C host (if a compiler exists); returns problems found."""
    import tempfile

    from .native_host import compiler, run_c_host

    if compiler() is None:
        print("native host check skipped: no C compiler")
        return []
    with tempfile.TemporaryDirectory(prefix="ehss_host_") as tmp:
        linked = _links_libpython(folder / "plant.fmu")
        try:
            done = run_c_host(folder, Path(tmp), t_end=0.05, preload=not linked)
        except Exception as exc:  # compiler or FMU trouble is a finding
            return [f"native host check could not run: {exc}"]
        how = "libpython shim" if linked else "LD_PRELOAD of libpython"
        if done.returncode != 0:
            return [f"C host failed ({how}): {done.stderr.strip()[-500:]}"]
        print(f"C host ran both FMUs for 0.05 s ({how})")
    return []


def _links_libpython(fmu: Path) -> bool:
    """True if the FMU's shim loads libpython itself (built with --link-libpython)."""
    import zipfile

    with zipfile.ZipFile(fmu) as zf:
        sos = [
            n
            for n in zf.namelist()
            if n.startswith("binaries/linux64/")
            and n.endswith(".so")
            and not n.endswith("_pythonfmu.so")
        ]
        return any(b"libpython" in zf.read(n) for n in sos)


def build_command(out: Path, link_libpython: bool = False) -> int:
    """Build plant.fmu, controller.fmu and ehss.ssp into ``out``."""
    from .build import build_all

    try:
        paths = build_all(out, link_libpython=link_libpython)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name, path in paths.items():
        print(f"{name:10s} {path}")
    return 0


def generated_files(root: Path) -> dict[Path, str]:
    """Every committed generated file (ssp/ and the README's tables) and its content."""
    from . import ssp
    from .fmu_tables import controller_table, markdown, plant_table

    files = {root / "ssp" / name: text for name, text in ssp.sources().items()}
    readme = root / "README.md"
    if readme.exists():
        text = readme.read_text()
        for key, table in (("plant", plant_table()), ("controller", controller_table())):
            start, end = f"<!-- {key}-variables:start -->", f"<!-- {key}-variables:end -->"
            if start in text and end in text:
                head, rest = text.split(start, 1)
                _, tail = rest.split(end, 1)
                text = f"{head}{start}\n{markdown(table)}\n{end}{tail}"
        files[readme] = text
    return files


def generate_command(root: Path, check: bool) -> int:
    """Regenerate (or, with ``check``, only compare) ssp/ and the README's tables."""
    stale = []
    for path, text in generated_files(root).items():
        if path.exists() and path.read_text() == text:
            continue
        stale.append(path)
        if not check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    if check:
        for path in stale:
            print(f"stale: {path} (run 'ehss generate')", file=sys.stderr)
        return 1 if stale else 0
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ehss`` console script."""
    parser = argparse.ArgumentParser(prog="ehss", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build plant.fmu, controller.fmu and ehss.ssp")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument(
        "--link-libpython",
        action="store_true",
        help="make the FMUs load in non-Python hosts without LD_PRELOAD (ties them to "
        "this Python installation; needs gcc)",
    )
    p = sub.add_parser("run", help="the main job: run the SSP, print indices, write CSV + PNG")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--algorithm", default="ndo_anc")
    p.add_argument("--reference", default="arctan_sine")
    p.add_argument("--stop-time", type=float, default=2.0)
    p.add_argument("--scenario", default="nominal", help="nominal or uncertain plant")
    p.add_argument("--order", default="jacobi", choices=("jacobi", "gauss_seidel"))
    p.add_argument("--set", action="append", default=[], metavar="COMP.VAR=VALUE")
    p = sub.add_parser("compare", help="the paper's comparison: tables, figures, report.md")
    p.add_argument("--out", type=Path, default=Path("results"))
    p.add_argument("--build", type=Path, default=DEFAULT_OUT, help="where the FMUs are built")
    p.add_argument(
        "--references", default=",".join(["arctan_sine", "sine", "multisine", "quasi_sine"])
    )
    p.add_argument("--controllers", default="ndo_anc,anc,bc,smc,pid")
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--uncertainty", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", type=int, default=1, help="Monte Carlo plants per pair")
    p.add_argument("--workers", type=int, default=None, help="default: all cores")
    p.add_argument("--via", default="fmu", choices=("fmu", "core"))
    p = sub.add_parser("validate", help="validate the FMUs and the SSP (for CI)")
    p.add_argument("folder", nargs="?", type=Path, default=DEFAULT_OUT)
    p = sub.add_parser("generate", help="regenerate ssp/ and the README tables from the core")
    p.add_argument("--root", type=Path, default=Path("."))
    p.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    if args.command == "build":
        return build_command(args.out, args.link_libpython)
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
        return validate(args.folder)
    if args.command == "compare":
        return compare_command(args)
    if args.command == "generate":
        return generate_command(args.root, args.check)
    return 2  # pragma: no cover


if __name__ == "__main__":
    sys.exit(main())
