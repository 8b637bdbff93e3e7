"""Shared fixtures: a session-wide FMU build into a temporary folder, a local cluster."""

from __future__ import annotations

import os
import sys

import pytest
from distributed import Client, LocalCluster

from ehss_fmu.model.plant import paper_plant as uncertain_plant  # noqa: F401 - used by tests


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


# pythonfmu 0.7.0's library destructor ``finalizePythonInterpreter`` reads memory that a
# C++ exit handler freed before it (valgrind, docs/robustness.md): a process that loaded
# several copies of its binary (every unpacked FMU is one) can abort at exit with
# "corrupted double-linked list" after every test passed. The test process therefore
# ends without the exit handlers, keeping pytest's exit status; EHSS_FULL_EXIT=1 runs them
# (to reproduce the abort). Open: issue 11's closing note.
_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    _EXIT_STATUS.append(int(exitstatus))


def pytest_unconfigure(config: pytest.Config) -> None:
    if _EXIT_STATUS and not os.environ.get("EHSS_FULL_EXIT"):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
