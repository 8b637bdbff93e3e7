"""The comparison: determinism, worker independence, the report's content."""

from __future__ import annotations

from pathlib import Path

import pytest

from ehss_fmu.study.compare import Job, compare, run_job, run_jobs


def test_same_seed_same_tables_to_the_last_digit(tmp_path: Path) -> None:
    kwargs = dict(
        references=["sine"], controllers=["ndo_anc", "pid"], duration=0.6, via="core", workers=1
    )
    compare(tmp_path / "a", **kwargs)
    compare(tmp_path / "b", **kwargs)
    assert (tmp_path / "a" / "table_sine.csv").read_text() == (
        tmp_path / "b" / "table_sine.csv"
    ).read_text()


def test_monte_carlo_split_over_workers_equals_serial() -> None:
    jobs = [
        Job(alg, "multisine", seed, 0.4, 0.1, "core")
        for seed in range(4)
        for alg in ("ndo_anc", "bc")
    ]
    serial = run_jobs(jobs, workers=1)
    parallel = run_jobs(jobs, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert a.job == b.job
        assert a.steady == b.steady and a.margins == b.margins


def test_fmu_and_core_runs_agree(fmu_dir: Path) -> None:
    core = run_job(Job("ndo_anc", "quasi_sine", 7, 0.3, 0.1, "core"))
    fmu = run_job(Job("ndo_anc", "quasi_sine", 7, 0.3, 0.1, "fmu", str(fmu_dir / "ehss.ssp")))
    for key in ("Me", "mu_e", "sigma_e"):
        assert fmu.whole[key] == pytest.approx(core.whole[key], rel=1e-9, abs=1e-15)


def test_report_has_tables_figures_and_montecarlo(tmp_path: Path) -> None:
    out = tmp_path / "r"
    result = compare(out, references=["sine"], duration=0.6, via="core", runs=2, workers=2)
    report = (out / "report.md").read_text()
    for text in (
        "## Conditions",
        "## sine",
        "## Monte Carlo",
        "runs leaving a bound",
        "fig_sine.png",
        "fig_indices.png",
        "stress.png",
        "fmpy",
    ):
        assert text in report
    for name in ("fig_sine.png", "fig_indices.png", "stress.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    rows = {r["controller"]: r for r in result["montecarlo"]["sine"]}
    assert rows["NDO-ANC"]["runs"] == 2
    assert rows["NDO-ANC"]["runs leaving a bound"] == 0


def test_bad_options_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'square'"):
        compare(tmp_path, references=["square"], via="core")
    with pytest.raises(ValueError, match="'lqr'"):
        compare(tmp_path, controllers=["lqr"], via="core")
    with pytest.raises(ValueError, match="runs = 0"):
        compare(tmp_path, runs=0, via="core")
