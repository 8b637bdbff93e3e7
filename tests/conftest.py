"""Shared fixtures: a session-wide FMU build into a temporary folder."""

from __future__ import annotations

import pytest

from ehss_fmu.model.plant import paper_plant as uncertain_plant  # noqa: F401 - used by tests


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory):
    """Build plant.fmu, controller.fmu and ehss.ssp once per test session."""
    from ehss_fmu.fmi.build import build_all

    out = tmp_path_factory.mktemp("build")
    build_all(out)
    return out
