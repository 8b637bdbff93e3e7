"""The comparison: determinism, worker independence, failures, the report's content."""

from __future__ import annotations

import dataclasses
import io
import math
import os
import signal
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from distributed import Client, get_task_stream

from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.study import progress as progress_module
from ehss_fmu.study.compare import (
    Job,
    RunSummary,
    compare,
    monte_carlo_rows,
    plant_overrides,
    run_job,
    run_jobs,
    run_rows,
)
from ehss_fmu.study.progress import Progress


def figures(s: RunSummary) -> str:
    """Everything a table takes from a run (repr: NaN compares equal, floats exactly)."""
    return repr((s.whole, s.steady, s.margins, s.effort, s.error))


def test_same_seed_same_tables_to_the_last_digit(tmp_path: Path, dask_client: Client) -> None:
    kwargs = dict(references=["sine"], controllers=["ndo_anc", "pid"], duration=0.6, via="core")
    compare(tmp_path / "a", client=dask_client, **kwargs)
    compare(tmp_path / "b", client=dask_client, **kwargs)
    assert (tmp_path / "a" / "table_sine.csv").read_text() == (
        tmp_path / "b" / "table_sine.csv"
    ).read_text()


def test_cluster_runs_equal_in_process_runs(dask_client: Client) -> None:
    jobs = [
        Job(alg, "multisine", seed, 0.4, 0.1, "core")
        for seed in range(4)
        for alg in ("ndo_anc", "bc")
    ]
    on_cluster = run_jobs(jobs, client=dask_client)
    for job, s in zip(jobs, on_cluster, strict=True):
        assert s.job == job
        assert figures(s) == figures(run_job(job))


def test_monte_carlo_tables_identical_on_1_and_2_workers(
    tmp_path: Path, fmu_dir: Path, dask_client: Client
) -> None:
    kwargs = dict(
        references=["sine"],
        controllers=["ndo_anc", "pid"],
        duration=0.3,
        t_steady=0.1,
        runs=3,
        build_dir=fmu_dir,
    )
    one = compare(tmp_path / "one", workers=1, **kwargs)
    with get_task_stream(dask_client) as stream:
        compare(tmp_path / "two", client=dask_client, **kwargs)
    assert len({task["worker"] for task in stream.data}) == 2  # both workers ran runs
    for name in ("montecarlo_sine.csv", "runs_sine.csv", "table_sine.csv"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    rows = {r["controller"]: r for r in one["montecarlo"]["sine"]}
    assert rows["NDO-ANC"]["runs"] == 3 and rows["NDO-ANC"]["failed runs"] == 0
    assert math.isfinite(rows["NDO-ANC"]["mu_e median [mm]"])
    assert rows["NDO-ANC"]["mu_e median [mm]"] < rows["PID"]["mu_e median [mm]"]


def test_a_killed_worker_s_runs_are_re_executed(fmu_dir: Path, dask_client: Client) -> None:
    ssp = str(fmu_dir / "ehss.ssp")
    jobs = [Job("ndo_anc", "sine", seed, 0.6, 0.1, "fmu", ssp, t_steady=0.1) for seed in range(6)]
    pids = dask_client.run(os.getpid)
    killed: list[str] = []

    def kill_a_busy_worker(fraction: float) -> None:
        # At the first result the other runs are in flight: kill a worker that has some.
        if killed or fraction >= 1.0:
            return
        busy = [w for w, keys in dask_client.processing().items() if keys and w in pids]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(busy[0])

    summaries = run_jobs(jobs, progress=kill_a_busy_worker, client=dask_client)
    assert killed
    dask_client.wait_for_workers(2, timeout=60)
    assert not set(dask_client.run(os.getpid).values()) <= set(pids.values())  # replaced
    for job, s in zip(jobs, summaries, strict=True):
        assert s.error is None
        assert figures(s) == figures(run_job(job))


def test_failed_runs_are_rows_with_seed_and_message(fmu_dir: Path, dask_client: Client) -> None:
    good = Job("ndo_anc", "sine", 0, 0.3, 0.1, "fmu", str(fmu_dir / "ehss.ssp"), t_steady=0.1)
    jobs = [
        good,
        dataclasses.replace(good, seed=1, overrides=(("plant.m", -1.0),)),  # rejected
        dataclasses.replace(good, seed=2, overrides=(("plant.m", 1e-6),)),  # blows up
        dataclasses.replace(good, seed=3, overrides=(("controller.c_v", 0.02),)),  # leaves c_v
        dataclasses.replace(good, seed=4),
    ]
    summaries = run_jobs(jobs, client=dask_client)
    rows = run_rows(summaries, "sine")
    assert [r["seed"] for r in rows] == [0, 1, 2, 3, 4]
    assert "m = -1.0 kg is outside the allowed range" in rows[1]["error"]
    assert "fmi2DoStep" in rows[2]["error"] and "non-finite" in rows[2]["error"]
    assert rows[3]["error"] == "" and rows[3]["bounds left"] == "v"
    for i in (0, 4):
        assert rows[i]["error"] == "" and rows[i]["bounds left"] == ""
        assert figures(summaries[i]) == figures(run_job(jobs[i]))
    mc = monte_carlo_rows(summaries, "sine")[0]
    assert (mc["runs"], mc["failed runs"], mc["runs leaving a bound"]) == (5, 2, 3)
    completed = [s.steady["mu_e"] * 1e3 for s in summaries if s.error is None]
    assert mc["mu_e median [mm]"] == float(np.median(completed))


def test_runs_from_a_kept_unpacked_package_are_bit_identical_to_fresh_ones(
    fmu_dir: Path, tmp_path: Path
) -> None:
    # What a worker does (unpack once, fresh instances per run) against a fresh unpack.
    ssp = fmu_dir / "ehss.ssp"
    plant = {f"plant.{k}": v for k, v in plant_overrides(3, 0.1).items()}
    fresh = run_ssp(ssp, overrides=plant, stop_time=0.2)
    kept = tmp_path / "unpacked"
    first = run_ssp(ssp, overrides=plant, stop_time=0.2, unpacked=kept)
    other = run_ssp(ssp, overrides={"controller.algorithm": "bc"}, stop_time=0.2, unpacked=kept)
    again = run_ssp(ssp, overrides=plant, stop_time=0.2, unpacked=kept)
    assert (kept / ".ehss-unpacked").exists()
    assert fresh.error is None and len(fresh.data) == 201
    assert first.data.tobytes() == fresh.data.tobytes() == again.data.tobytes()
    assert other.data.tobytes() != fresh.data.tobytes()


def test_fmu_and_core_runs_agree(fmu_dir: Path) -> None:
    core = run_job(Job("ndo_anc", "quasi_sine", 7, 0.3, 0.1, "core"))
    fmu = run_job(Job("ndo_anc", "quasi_sine", 7, 0.3, 0.1, "fmu", str(fmu_dir / "ehss.ssp")))
    for key in ("Me", "mu_e", "sigma_e"):
        assert fmu.whole[key] == pytest.approx(core.whole[key], rel=1e-9, abs=1e-15)


def test_report_has_tables_figures_and_montecarlo(tmp_path: Path, dask_client: Client) -> None:
    out = tmp_path / "r"
    result = compare(out, references=["sine"], duration=0.6, via="core", runs=2, client=dask_client)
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
        "- workers: 2",
    ):
        assert text in report
    for name in ("fig_sine.png", "fig_indices.png", "stress.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    rows = {r["controller"]: r for r in result["montecarlo"]["sine"]}
    assert rows["NDO-ANC"]["runs"] == 2
    assert rows["NDO-ANC"]["runs leaving a bound"] == 0
    assert len((out / "runs_sine.csv").read_text().splitlines()) == 1 + 2 * 5


def test_bad_options_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'square'"):
        compare(tmp_path, references=["square"], via="core")
    with pytest.raises(ValueError, match="'lqr'"):
        compare(tmp_path, controllers=["lqr"], via="core")
    with pytest.raises(ValueError, match="runs = 0"):
        compare(tmp_path, runs=0, via="core")
    with pytest.raises(ValueError, match="workers = 0"):
        compare(tmp_path, references=["sine"], via="core", workers=0)


def test_progress_in_logs_is_a_line_per_tenth() -> None:
    stream = io.StringIO()
    progress = Progress("runs", stream, total=37, delay=0.0)
    for done in range(1, 38):
        progress(done / 37)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 10
    assert lines[0].startswith("runs:  10.8 % (4/37)") and "ETA" in lines[0]
    assert lines[-1].startswith("runs: 100.0 % (37/37)")


def test_a_short_job_shows_no_progress_and_the_eta_excludes_set_up(monkeypatch) -> None:
    """A job done within the delay prints nothing; the clock starts at the first report."""
    stream = io.StringIO()
    progress = Progress("simulating", stream)
    for k in range(51):
        progress(k / 50)
    assert stream.getvalue() == ""  # 51 calls within microseconds: below the 2 s delay
    # Set-up took 30 s before the first report; stepping then runs 1 s per 10 %.
    times = iter([30.0] + [30.0 + k for k in range(1, 11)])
    monkeypatch.setattr(progress_module, "time", SimpleNamespace(perf_counter=lambda: next(times)))
    progress = Progress("simulating", stream, delay=2.0)
    for k in range(11):
        progress(k / 10)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "simulating:  20.0 % after 2.0 s, ETA 8.0 s"
    assert len(lines) == 9 and lines[-1].startswith("simulating: 100.0 % after 10.0 s")
    with pytest.raises(ValueError, match="delay = -1"):
        Progress("x", stream, delay=-1)
