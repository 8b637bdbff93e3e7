"""``ehss sweep``: cases from a grid or a CSV, one row per run, same engine as compare."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from distributed import Client

from ehss_fmu.cli import main
from ehss_fmu.study.compare import Job, run_job, summary_row
from ehss_fmu.study.sweep import check_cases, grid, parse_set, read_cases, sweep

SETS = ["controller.ndo_anc.k_1=100,200", "plant.m=18,22.5"]


def test_grid_varies_the_first_name_slowest() -> None:
    assert parse_set("plant.m=18,22.5") == ("plant.m", [18, 22.5])
    assert grid(parse_set(s) for s in SETS) == [
        {"controller.ndo_anc.k_1": 100, "plant.m": 18},
        {"controller.ndo_anc.k_1": 100, "plant.m": 22.5},
        {"controller.ndo_anc.k_1": 200, "plant.m": 18},
        {"controller.ndo_anc.k_1": 200, "plant.m": 22.5},
    ]
    with pytest.raises(ValueError, match="set twice"):
        grid([("plant.m", [1]), ("plant.m", [2])])


def test_unknown_and_reserved_names_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"'plant\.mass'"):
        check_cases([{"plant.mass": 20}])
    with pytest.raises(ValueError, match=r"did you mean .*controller\.ndo_anc\.k_1"):
        check_cases([{"controller.k_1": 150}])
    with pytest.raises(ValueError, match="--controllers"):
        check_cases([{"controller.algorithm": "pid"}])
    assert main(["sweep", "--set", "plant.mass=1,2", "--out", str(tmp_path)]) == 2


def test_sweep_on_a_2x2_grid(tmp_path: Path, fmu_dir: Path, dask_client: Client) -> None:
    options = ["--runs", "2", "--duration", "0.3", "--steady-from", "0.1"]
    argv = ["sweep", *(a for s in SETS for a in ("--set", s)), *options, "--build", str(fmu_dir)]
    assert main([*argv, "--out", str(tmp_path / "one"), "--workers", "1"]) == 0
    cases = grid(parse_set(s) for s in SETS)
    result = sweep(
        tmp_path / "two",
        cases,
        runs=2,
        duration=0.3,
        t_steady=0.1,
        client=dask_client,
        build_dir=fmu_dir,
    )
    # Same engine, same determinism: 1 local worker and the 2-worker cluster agree.
    assert (tmp_path / "one" / "sweep.csv").read_bytes() == result["csv"].read_bytes()
    rows = result["rows"]
    assert [(r["case"], r["controller.ndo_anc.k_1"], r["plant.m"], r["seed"]) for r in rows] == [
        (i, case["controller.ndo_anc.k_1"], case["plant.m"], seed)
        for i, case in enumerate(cases)
        for seed in (0, 1)
    ]
    assert all(r["error"] == "" and r["controller"] == "ndo_anc" for r in rows)
    assert len({r["mu_e [mm]"] for r in rows}) == len(rows)  # every case and seed differs
    # A row is the run of its case: the swept values reach the FMUs and win over the draw.
    last = Job(
        "ndo_anc", "sine", 1, 0.3, 0.1, "fmu", str(fmu_dir / "ehss.ssp"),
        t_steady=0.1, overrides=tuple(cases[-1].items()),
    )  # fmt: skip
    expected = summary_row(run_job(last))
    assert {k: rows[-1][k] for k in expected} == expected
    assert result["figure"].read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "one" / "sweep.png").exists()


def test_cases_from_csv_with_a_failing_case(
    tmp_path: Path, fmu_dir: Path, dask_client: Client
) -> None:
    path = tmp_path / "cases.csv"
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows([["plant.m", "controller.c_u"], [20, 10], [-1, 10], [20, 8.5]])
    cases = read_cases(path)
    assert cases[1] == {"plant.m": -1, "controller.c_u": 10}
    result = sweep(
        tmp_path / "out", cases, references=["sine", "multisine"], duration=0.2,
        t_steady=0.1, client=dask_client, build_dir=fmu_dir,
    )  # fmt: skip
    rows = result["rows"]
    assert [(r["case"], r["reference"]) for r in rows] == [
        (c, ref) for c in range(3) for ref in ("sine", "multisine")
    ]
    failed = [r for r in rows if r["error"]]
    assert [r["case"] for r in failed] == [1, 1]
    assert all("m = -1.0 kg" in r["error"] and r["seed"] == 0 for r in failed)
    assert all(r["mu_e [mm]"] > 0 for r in rows if not r["error"])
    assert result["figure"].exists()
