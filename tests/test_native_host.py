"""Native FMI hosts (no Python in the process) run the default build, or fail cleanly.

Hosts: our C host (``dlopen`` with RTLD_LOCAL) and the ecos command-line simulator that
the ecospy wheel ships. Both start without PYTHONPATH, PYTHONHOME or LD_PRELOAD.
"""

from __future__ import annotations

import csv
import ctypes
import importlib.util
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ehss_fmu.cli import main
from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.fmi.native import (
    CONFIG_ENTRY,
    compiler,
    host_env,
    install_shim,
    libpython,
    python_version,
    run_c_host,
)

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.skipif(compiler() is None, reason="no C compiler"),
]
T_END = 0.5
FMI2_ERROR = 3


def master_reference(folder: Path) -> np.ndarray:
    r = run_ssp(folder / "ehss.ssp", overrides={"controller.reference": "sine"}, stop_time=T_END)
    assert r.error is None
    return np.column_stack(
        [r["time"], r["plant.y"], r["plant.v"], r["plant.p_L"], r["controller.u"]]
    )


@pytest.fixture(scope="module")
def reference(fmu_dir: Path) -> np.ndarray:
    return master_reference(fmu_dir)


def check_equal(csv_path: Path, reference: np.ndarray) -> None:
    ours = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    assert ours.shape == reference.shape
    for j in range(1, 5):
        scale = np.max(np.abs(reference[:, j]))
        assert np.max(np.abs(ours[:, j] - reference[:, j])) <= 1e-9 * scale, j


def other_libpython() -> Path | None:
    """A shared libpython of this version from another installation without numpy."""
    exe = Path(f"/usr/bin/python{python_version()}")
    if not exe.exists() or exe.resolve() == Path(sys.executable).resolve():
        return None
    code = (
        "import importlib.util, sysconfig as s; print(s.get_config_var('LIBDIR'), "
        "s.get_config_var('INSTSONAME'), importlib.util.find_spec('numpy') is None)"
    )
    done = subprocess.run([str(exe), "-c", code], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        return None
    libdir, name, without_numpy = done.stdout.split()
    path = Path(libdir) / name
    if without_numpy != "True" or not path.exists() or path.resolve() == libpython().resolve():
        return None
    return path


def test_default_build_runs_in_c_host_without_preload(
    fmu_dir: Path, tmp_path: Path, reference: np.ndarray
) -> None:
    done = run_c_host(fmu_dir, tmp_path, t_end=T_END, env={"EHSS_VERBOSE": "1"})
    assert done.returncode == 0, done.stderr
    # The first FMU loaded the build-time libpython; the second found it in the process.
    assert f"loaded {libpython()} (build-time path" in done.stderr
    assert "the process has the Python C API: loading no libpython" in done.stderr
    check_equal(tmp_path / "c_host.csv", reference)


def test_missing_libpython_fails_cleanly_with_its_message(fmu_dir: Path, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / f"libpython{python_version()}.so.1.0"
    done = run_c_host(fmu_dir, tmp_path, t_end=0.01, env={"EHSS_LIBPYTHON": str(missing)})
    assert done.returncode == 2, done.stderr  # the host's "instantiate failed", no signal
    # Logged through the host's logger (status fmi2Error) and printed on stderr.
    assert "[plant status 3] ehss shim: cannot run this FMU; tried:" in done.stderr
    assert done.stderr.count(f"EHSS_LIBPYTHON {missing}: ") == 2
    assert "cannot open shared object file" in done.stderr
    assert f"set EHSS_LIBPYTHON to its libpython{python_version()}.so.1.0" in done.stderr
    assert "EHSS_SITE_PACKAGES" in done.stderr
    assert "build-time path" not in done.stderr  # an explicit choice has no fallback
    assert "fmi2Instantiate of plant failed" in done.stderr
    assert not (tmp_path / "c_host.csv").exists()


def venv_with_numpy(folder: Path) -> Path:
    """A venv that sees this interpreter's numpy (system site-packages); its bin folder."""
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", "--system-site-packages", str(folder)],
        check=True, capture_output=True,
    )  # fmt: skip
    return folder / "bin"


def test_numpy_comes_from_the_recorded_site_packages(
    fmu_dir: Path, tmp_path: Path, reference: np.ndarray
) -> None:
    """Another installation's libpython (no numpy) runs the FMUs with the build's numpy.

    The host runs with a venv that has numpy first on PATH, as in a shell with an
    activated venv: the embedded interpreter must still be the loaded library's own
    installation, so numpy comes from the fallback and EHSS_SITE_PACKAGES decides it.
    """
    other = other_libpython()
    if other is None:
        pytest.skip(f"no second Python {python_version()} without numpy on this machine")
    path = f"{venv_with_numpy(tmp_path / 'venv')}{os.pathsep}{os.environ.get('PATH', '')}"
    env = {"EHSS_LIBPYTHON": str(other), "EHSS_VERBOSE": "1", "PATH": path}
    done = run_c_host(fmu_dir, tmp_path / "recorded", t_end=T_END, env=env)
    assert done.returncode == 0, done.stderr
    assert f"loaded {other} (EHSS_LIBPYTHON" in done.stderr
    assert "numpy from the fallback site-packages of resources/ehss_python.cfg" in done.stderr
    check_equal(tmp_path / "recorded" / "c_host.csv", reference)
    # EHSS_SITE_PACKAGES overrides the record: pointing nowhere, numpy is missing.
    env["EHSS_SITE_PACKAGES"] = str(tmp_path / "empty")
    done = run_c_host(fmu_dir, tmp_path / "override", t_end=0.01, env=env)
    assert done.returncode == 2, done.stderr
    assert "ModuleNotFoundError: No module named 'numpy'" in done.stderr
    assert "numpy is not importable by that Python" in done.stderr
    assert f"{tmp_path / 'empty'} (EHSS_SITE_PACKAGES)" in done.stderr


def test_own_numpy_is_reported_as_such(fmu_dir: Path, tmp_path: Path) -> None:
    """The build's libpython imports numpy from its own installation, and says so."""
    own = importlib.util.find_spec("numpy")
    assert own is not None and own.origin is not None
    if Path(sys.prefix) != Path(sys.base_prefix):
        pytest.skip("running in a venv: the base installation's numpy may be absent")
    done = run_c_host(fmu_dir, tmp_path, t_end=0.01, env={"EHSS_VERBOSE": "1"})
    assert done.returncode == 0, done.stderr
    assert f"numpy from its own installation: {own.origin}" in done.stderr


def test_loader_path_is_tried_after_a_missing_build_time_path(
    fmu_dir: Path, tmp_path: Path
) -> None:
    """An FMU whose build-time libpython is gone loads libpythonX.Y.so.1.0 by name."""
    name = f"libpython{python_version()}.so.1.0"
    listed = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, check=False)
    if name not in listed.stdout:
        pytest.skip(f"{name} is not on the loader's path")
    moved = tmp_path / "moved"
    moved.mkdir()
    for fmu in ("plant.fmu", "controller.fmu"):
        shutil.copy(fmu_dir / fmu, moved / fmu)
        install_shim(moved / fmu, libpython_path=str(tmp_path / "gone" / name))
    done = run_c_host(moved, tmp_path / "run", t_end=0.05, env={"EHSS_VERBOSE": "1"})
    assert done.returncode == 0, done.stderr
    assert f"build-time path {tmp_path / 'gone' / name}: " in done.stderr
    assert f"loaded {name} (loader path" in done.stderr


def test_unknown_components_get_fmi2error_not_a_crash(fmu_dir: Path, tmp_path: Path) -> None:
    with zipfile.ZipFile(fmu_dir / "plant.fmu") as zf:
        zf.extractall(tmp_path)
    shim = next(p for p in (tmp_path / "binaries" / "linux64").glob("*.so") if "_py" not in p.name)
    lib = ctypes.CDLL(str(shim))
    lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    lib.fmi2Terminate.argtypes = [ctypes.c_void_p]
    lib.fmi2GetReal.argtypes = [ctypes.c_void_p] * 2 + [ctypes.c_size_t, ctypes.c_void_p]
    lib.fmi2GetString.argtypes = [ctypes.c_void_p] * 2 + [ctypes.c_size_t, ctypes.c_void_p]
    lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
    lib.fmi2FreeInstance.restype = None
    foreign = ctypes.create_string_buffer(256)  # not an instance of this shim
    vr = (ctypes.c_uint * 2)(0, 1)
    for component in (None, ctypes.addressof(foreign), 0x10):
        assert lib.fmi2DoStep(component, 0.0, 1e-3, 1) == FMI2_ERROR
        assert lib.fmi2Terminate(component) == FMI2_ERROR
        # Outputs are defined even so, for hosts that read them regardless of the status.
        real = (ctypes.c_double * 2)(7.0, 7.0)
        assert lib.fmi2GetReal(component, vr, 2, real) == FMI2_ERROR
        assert list(real) == [0.0, 0.0]
        text = (ctypes.c_char_p * 2)(b"x", b"x")
        assert lib.fmi2GetString(component, vr, 2, text) == FMI2_ERROR
        assert list(text) == [b"", b""]
        lib.fmi2FreeInstance(component)  # ignored
    assert foreign.raw == bytes(256)  # never written


def test_fmu_records_the_build_python(fmu_dir: Path) -> None:
    with zipfile.ZipFile(fmu_dir / "plant.fmu") as zf:
        lines = zf.read(CONFIG_ENTRY).decode().splitlines()
    config = dict(line.split("=", 1) for line in lines if not line.startswith("#"))
    assert config["python_version"] == python_version()
    assert config["libpython"] == str(libpython())
    sites = config["site_packages"].split(":")
    assert str(Path(np.__file__).resolve().parents[1]) in sites
    assert sysconfig.get_paths()["purelib"] in sites


def ecos_cli(work: Path) -> Path:
    """An executable copy of the ecos CLI from the installed ecospy wheel (or skip)."""
    spec = importlib.util.find_spec("ecospy")  # without importing its native library
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("ecospy is not installed")
    shipped = Path(next(iter(spec.submodule_search_locations))) / "binaries" / "ecos"
    if not shipped.exists():
        pytest.skip(f"no ecos CLI in {shipped.parent}")
    exe = work / "ecos"
    shutil.copy(shipped, exe)  # the wheel installs it without the execute bit
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    done = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"the ecos CLI does not start (libtbb12?): {done.stderr.strip()}")
    return exe


def test_ecos_cli_runs_the_default_ssp_like_our_master(fmu_dir: Path, tmp_path: Path) -> None:
    exe = ecos_cli(tmp_path)
    done = subprocess.run(
        [str(exe), "simulate", "--path", str(fmu_dir / "ehss.ssp"),
         "--stopTime", repr(T_END), "--stepSize", "0.001"],
        cwd=tmp_path, env=host_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "ehss shim" not in done.stderr, done.stderr  # no load failure, no bad component
    with open(tmp_path / "ehss.csv", newline="") as f:
        rows = list(csv.reader(f))
    header = [h.strip() for h in rows[0]]
    t_col, y_col = header.index("time"), header.index("plant::y[REAL]")
    printed = [row[y_col].strip() for row in rows[1:]]
    t = np.array([float(row[t_col]) for row in rows[1:]])
    y = np.array([float(v) for v in printed])
    assert len(t) == round(T_END / 1e-3)  # t = 0, ..., T_END - h
    ours = run_ssp(fmu_dir / "ehss.ssp", stop_time=T_END)
    index = np.rint(t / 1e-3).astype(int)
    assert np.allclose(np.asarray(ours["time"])[index], t, atol=1e-9)
    decimals = max(len(v.partition(".")[2]) for v in printed)
    resolution = 10.0**-decimals
    assert np.max(np.abs(y)) > 1e3 * resolution  # a trajectory, not a column of zeros
    assert np.max(np.abs(y - np.asarray(ours["plant.y"])[index])) <= 0.5 * resolution + 1e-12


def test_ecos_cli_reports_a_missing_libpython_without_crashing(
    fmu_dir: Path, tmp_path: Path
) -> None:
    exe = ecos_cli(tmp_path)
    missing = tmp_path / "nowhere" / f"libpython{python_version()}.so.1.0"
    done = subprocess.run(
        [str(exe), "simulate", "--path", str(fmu_dir / "ehss.ssp"),
         "--stopTime", "0.01", "--stepSize", "0.001"],
        cwd=tmp_path, env=host_env({"EHSS_LIBPYTHON": str(missing)}),
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    # ecos ignores a NULL fmi2Instantiate and goes on calling; the FMUs answer fmi2Error.
    assert done.returncode >= 0, f"killed by signal {-done.returncode}: {done.stderr}"
    assert done.stderr.count("ehss shim: cannot run this FMU; tried:") == 2  # both FMUs
    assert f"EHSS_LIBPYTHON {missing}: " in done.stderr


def test_link_libpython_is_a_no_op_alias(fmu_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["build", "--out", str(tmp_path), "--link-libpython"]) == 0
    assert "--link-libpython is a no-op" in capsys.readouterr().err
    for fmu in ("plant.fmu", "controller.fmu"):
        with zipfile.ZipFile(fmu_dir / fmu) as a, zipfile.ZipFile(tmp_path / fmu) as b:
            for name in a.namelist():
                if name.startswith("binaries/") or name == CONFIG_ENTRY:
                    assert a.read(name) == b.read(name), name
