"""Shared fixtures: a session-wide FMU build into a temporary folder."""

from __future__ import annotations

import pytest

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
