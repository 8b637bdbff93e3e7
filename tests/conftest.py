"""Shared fixtures: a session-wide FMU build into a temporary folder, a local cluster."""

from __future__ import annotations

import pytest
from distributed import Client, LocalCluster

from ehss_fmu.model.plant import paper_plant as uncertain_plant  # noqa: F401 - used by tests


@pytest.fixture(scope="session")
def controller_kernel() -> None:
    """The compiled controller kernel beside the package (what ``ehss build`` compiles);
    skips where no C compiler exists."""
    from ehss_fmu.control import kernel
    from ehss_fmu.fmi.native import compile_kernel

    if not kernel.available():
        if compile_kernel(kernel.LIBRARY.parent, kernel) is None:
            pytest.skip("no C compiler: only the pure-Python controller step exists")
    assert kernel.available()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory):
    """Build what ``ehss build`` builds once per test session: plant.fmu, controller.fmu,
    ehss.ssp and the cross-check files beside each FMU."""
    from ehss_fmu.cosim.crosscheck import write_artefacts
    from ehss_fmu.fmi.build import build_all

    out = tmp_path_factory.mktemp("build")
    build_all(out)
    write_artefacts(out)
    return out


@pytest.fixture(scope="session")
def dask_client():
    """A local Dask cluster of two single-threaded worker processes on the loopback."""
    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # no fixed port: clusters side by side
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client
