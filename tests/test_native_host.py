"""A non-Python host (C, dlopen with RTLD_LOCAL) runs both FMUs in a closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.fmi.build import build_all
from ehss_fmu.fmi.native import compiler, run_c_host

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.skipif(compiler() is None, reason="no C compiler"),
]
T_END = 0.5


@pytest.fixture(scope="module")
def linked_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("linked")
    build_all(out, link_libpython=True)
    return out


def master_reference(folder: Path) -> np.ndarray:
    r = run_ssp(folder / "ehss.ssp", overrides={"controller.reference": "sine"}, stop_time=T_END)
    assert r.error is None
    return np.column_stack(
        [r["time"], r["plant.y"], r["plant.v"], r["plant.p_L"], r["controller.u"]]
    )


def check_equal(csv: Path, reference: np.ndarray) -> None:
    ours = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert ours.shape == reference.shape
    for j in range(1, 5):
        scale = np.max(np.abs(reference[:, j]))
        assert np.max(np.abs(ours[:, j] - reference[:, j])) <= 1e-9 * scale, j


def test_plain_fmu_fails_in_c_host_without_libpython(fmu_dir: Path, tmp_path: Path) -> None:
    done = run_c_host(fmu_dir, tmp_path, t_end=0.01, preload=False)
    assert done.returncode != 0
    assert "undefined symbol" in done.stderr


def test_c_host_with_ld_preload_equals_master(fmu_dir: Path, tmp_path: Path) -> None:
    done = run_c_host(fmu_dir, tmp_path, t_end=T_END, preload=True)
    assert done.returncode == 0, done.stderr
    check_equal(tmp_path / "c_host.csv", master_reference(fmu_dir))


def test_linked_fmu_runs_in_c_host_without_preload(linked_dir: Path, tmp_path: Path) -> None:
    done = run_c_host(linked_dir, tmp_path, t_end=T_END, preload=False)
    assert done.returncode == 0, done.stderr
    check_equal(tmp_path / "c_host.csv", master_reference(linked_dir))


def test_linked_fmu_still_valid_for_python_hosts(linked_dir: Path) -> None:
    for name in ("plant", "controller"):
        assert validate_fmu(str(linked_dir / f"{name}.fmu")) == []
