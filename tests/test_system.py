"""System layer: the packed SSP through our master, through libcosim, and `ehss`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ehss_fmu.cli import main
from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.cosim.validate import validate
from ehss_fmu.fmi.build import pack_ssp
from ehss_fmu.fmi.ssp import UNCERTAIN_SEED, system_description
from ehss_fmu.loop import simulate

pytestmark = pytest.mark.system


def libcosim_run(ssp: Path, stop: float, variables: dict[str, list[str]]):
    """Run an SSP in libcosim and return {component.variable: samples}."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    ex = CosimExecution.from_ssp_file(ssp_path=str(ssp))
    obs = CosimObserver.create_time_series()
    ex.add_observer(obs)
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    refs = {}
    for comp, names in variables.items():
        by_name = {v.name.decode(): v.reference for v in ex.slave_variables(index[comp])}
        for name in names:
            refs[f"{comp}.{name}"] = (index[comp], by_name[name])
            obs.start_time_series(index[comp], by_name[name], CosimVariableType.REAL)
    assert ex.simulate_until(target_time=round(stop * 1e9))
    n = round(stop / 1e-3) + 1
    out = {}
    for key, (slave, vr) in refs.items():
        times, _, values = obs.time_series_real_samples(slave, vr, from_step=0, sample_count=n)
        out[key] = np.array(values)
        out["time"] = np.array(times) * 1e-9
    return out


def test_libcosim_runs_the_ssp_unmodified_and_agrees(fmu_dir: Path) -> None:
    stop = 0.5
    theirs = libcosim_run(fmu_dir / "ehss.ssp", stop, {"plant": ["y"], "controller": ["y_d", "u"]})
    ours = run_ssp(fmu_dir / "ehss.ssp", stop_time=stop)
    n = len(theirs["plant.y"])
    assert n >= 0.99 * stop / 1e-3
    assert np.allclose(theirs["time"], ours["time"][:n])
    amplitude = np.max(np.abs(ours["controller.y_d"]))
    assert np.max(np.abs(theirs["plant.y"] - ours["plant.y"][:n])) <= 1e-6 * amplitude
    # libcosim applied the controller's .ssv (the String 'algorithm' included): same u.
    # (Compared on the controller's output: libcosim samples an input at t_k before the
    # master updates it for the step from t_k, one sample behind our recording.)
    assert np.max(np.abs(theirs["controller.u"] - ours["controller.u"][:n])) <= 1e-6 * 10.0


def test_ehss_validate_passes_and_fails_honestly(fmu_dir: Path, tmp_path: Path) -> None:
    assert validate(fmu_dir) == 0
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "plant.fmu").write_bytes(b"not a zip")
    assert validate(broken) == 1


def test_ehss_run_main_job_writes_csv_and_png(fmu_dir: Path, capsys) -> None:
    code = main(["run", "--out", str(fmu_dir), "--stop-time", "0.6", "--reference", "sine"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "mu_e" in printed and "constraint margins" in printed
    assert (fmu_dir / "results" / "ndo_anc_sine.csv").stat().st_size > 1000
    png = fmu_dir / "results" / "ndo_anc_sine.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def ecos_run(pkg: Path, parameter_set: str, steps: int) -> np.ndarray:
    from ecospy import EcosSimulation

    sim = EcosSimulation(ssp_path=str(pkg), step_size=1e-3)
    sim.init(parameter_set=parameter_set)  # ecos applies one bound set, chosen by name
    ys = []
    for _ in range(steps):
        ys.append(sim.get_real("plant::y"))
        sim.step()
    sim.terminate()
    sim.free()
    return np.array(ys)


def test_ecos_runs_the_ssp_with_its_bindings(fmu_dir: Path) -> None:
    """A second, independent SSP engine (ecospy). The SSD binds the uncertain plant and
    the PID gain set; ecos applies one named set per run, so each is checked against
    the in-process loop with the same plant and controller."""
    from conftest import uncertain_plant

    try:
        import ecospy  # noqa: F401
    except (ImportError, OSError) as exc:  # its native library needs Debian's libtbb12
        pytest.skip(f"ecospy unavailable: {exc}")
    pkg = pack_ssp(
        fmu_dir,
        name="ehss_pid_uncertain.ssp",
        ssd_text=system_description(
            plant_set="plant_uncertain.ssv", controller_set="controller_pid.ssv"
        ),
    )
    cases = {
        "plant_uncertain": simulate(
            "ndo_anc", "arctan_sine", 0.399, plant=uncertain_plant(UNCERTAIN_SEED)
        ),
        "controller_pid": simulate("pid", "arctan_sine", 0.399),
    }
    for name, ref in cases.items():
        ys = ecos_run(pkg, name, 400)
        assert np.max(np.abs(ys - ref.y)) <= 1e-9 * np.max(np.abs(ref.y_d)), name


def test_master_reuses_its_unpacked_copy_only_for_the_same_content(
    fmu_dir: Path, tmp_path: Path
) -> None:
    """run_ssp keeps one unpacked copy per package content in the process: a package file
    rewritten with other content runs the new content, and the same content runs as the
    first time."""
    import shutil

    package = tmp_path / "system.ssp"
    shutil.copyfile(fmu_dir / "ehss.ssp", package)
    ideal = run_ssp(package, stop_time=0.2)
    shutil.copyfile(fmu_dir / "ehss_rig.ssp", package)  # same path, other system
    rig = run_ssp(package, stop_time=0.2)
    shutil.copyfile(fmu_dir / "ehss.ssp", package)
    again = run_ssp(package, stop_time=0.2)
    assert ideal.error is None and rig.error is None and again.error is None
    # The ideal wiring feeds the true y; the rig feeds the noisy y_m (the rig's sensors).
    assert np.array_equal(ideal["controller.y"], ideal["plant.y"])
    assert not np.array_equal(rig["controller.y"], rig["plant.y"])
    for name in ideal.data.dtype.names:
        np.testing.assert_array_equal(again[name], ideal[name], err_msg=name)


def test_later_runs_take_the_loaded_fmus_and_agree(fmu_dir: Path) -> None:
    """A package's later runs in a process take the FMUs an earlier run loaded (fmpy's
    FMU2Slave, 2.5 ms each to make) and give them back: the same objects, the same
    results, also after a run whose FMU refused its parameters, and with two runs at
    once on two threads (each takes its own)."""
    from concurrent.futures import ThreadPoolExecutor

    from ehss_fmu.cosim import master
    from ehss_fmu.cosim.master import MasterError

    package = fmu_dir / "ehss.ssp"
    first = run_ssp(package, stop_time=0.1)
    loaded = {key: {id(f) for f in fmus} for key, fmus in master._LOADED.items()}
    again = run_ssp(package, stop_time=0.1)
    assert {key: {id(f) for f in fmus} for key, fmus in master._LOADED.items()} == loaded
    with pytest.raises(MasterError, match="outside the allowed range"):
        run_ssp(package, overrides={"plant.m": -1.0}, stop_time=0.1)
    after = run_ssp(package, stop_time=0.1)
    with ThreadPoolExecutor(2) as pool:
        pair = list(pool.map(lambda _: run_ssp(package, stop_time=0.1), range(2)))
    for run in (again, after, *pair):
        assert run.error is None
        for name in first.data.dtype.names:
            np.testing.assert_array_equal(run[name], first[name], err_msg=name)


def test_a_fresh_unpacking_closes_the_pooled_libraries(fmu_dir: Path, tmp_path: Path) -> None:
    """Unpacking a package again into the same folder first closes the libraries the pool
    held for it (overwriting a mapped library crashed the process, measured; dlopen of the
    same path would hand the old code back) and runs the same."""
    from ehss_fmu.cosim import master

    package = fmu_dir / "ehss.ssp"
    folder = tmp_path / "unpacked"
    first = run_ssp(package, stop_time=0.05, unpacked=folder)
    pooled = [f for key, fmus in master._LOADED.items() if str(folder) in key[0] for f in fmus]
    assert len(pooled) == 2
    closed = []

    def recording(fmu):
        free = fmu.freeLibrary
        return lambda: (closed.append(fmu), free())

    for fmu in pooled:
        fmu.freeLibrary = recording(fmu)
    (folder / master._UNPACKED_MARK).unlink()  # as if the folder were new
    again = run_ssp(package, stop_time=0.05, unpacked=folder)
    assert sorted(map(id, closed)) == sorted(map(id, pooled))
    for name in first.data.dtype.names:
        np.testing.assert_array_equal(again[name], first[name], err_msg=name)


@pytest.mark.parametrize("what", ["missing", "folder"])
def test_master_names_an_ssp_path_that_is_not_a_file(tmp_path: Path, what: str) -> None:
    from ehss_fmu.cosim.master import MasterError

    path = tmp_path / "none.ssp"
    if what == "folder":
        path.mkdir()
    with pytest.raises(MasterError, match=r"none\.ssp does not exist or is not a file"):
        run_ssp(path)
