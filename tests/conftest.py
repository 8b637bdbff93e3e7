"""Shared fixtures: a session-wide FMU build into a temporary folder."""

from __future__ import annotations

import pytest

from ehss_fmu.params import PAPER_DISTURBANCE, PlantParams, perturb
from ehss_fmu.plant import PlantModel


def uncertain_plant(seed: int, fraction: float = 0.1) -> PlantModel:
    """The paper's test condition: +-10 % parameters, friction and disturbances on."""
    return PlantModel(perturb(PlantParams(), fraction, seed), PAPER_DISTURBANCE)


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory):
    """Build plant.fmu, controller.fmu and ehss.ssp once per test session."""
    from ehss_fmu.build import build_all

    out = tmp_path_factory.mktemp("build")
    build_all(out)
    return out
