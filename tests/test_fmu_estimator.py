"""The controller FMU with ``velocity_source = 'estimated'``: the system equals the core
loop, and the ``v`` input is ignored (fed garbage and NaN, u is bit-identical)."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from ehss_fmu.control import make_controller
from ehss_fmu.cosim.master import _callbacks, run_ssp
from ehss_fmu.fmi import ssp
from ehss_fmu.loop import simulate
from ehss_fmu.model.plant import paper_plant
from ehss_fmu.signals import make_reference

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[1]
H = 1e-3


@pytest.mark.parametrize("algorithm", ["ndo_anc", "smc"])
def test_fmu_system_with_estimated_velocity_equals_core_loop(fmu_dir: Path, algorithm) -> None:
    result = run_ssp(
        fmu_dir / "ehss.ssp",
        [
            ("controller", ROOT / "ssp" / f"controller_{algorithm}.ssv"),
            ("plant", ROOT / "ssp" / "plant_uncertain.ssv"),
        ],
        {"controller.reference": "sine", "controller.velocity_source": "estimated"},
        stop_time=0.3,
    )
    assert result.error is None
    core = simulate(
        algorithm,
        "sine",
        0.3,
        plant=paper_plant(ssp.UNCERTAIN_SEED),
        initial=None,
        velocity_source="estimated",
    )
    for fmu_name, core_values in (
        ("plant.y", core.y),
        ("plant.v", core.v),
        ("plant.u", core.u),
        # The FMU publishes the internals of the step from t_k at t_k+1.
        ("controller.est.v_hat", np.concatenate(([0.0], core.internals["est.v_hat"][:-1]))),
    ):
        a = result[fmu_name]
        assert np.max(np.abs(a - core_values)) <= 1e-9 * np.max(np.abs(core_values)), fmu_name
    v_err = result["controller.est.v_hat"][51:] - result["plant.v"][50:-1]
    assert np.max(np.abs(v_err)) < 0.01  # the bound of tests/test_estimator.py on sine


def _commands(fmu_dir: Path, source: str, samples, log) -> list[float] | str:
    """u of the controller FMU fed ``samples`` (y, v, p_L) open loop; the error text if a
    step is refused."""
    md = read_model_description(str(fmu_dir / "controller.fmu"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=extract(str(fmu_dir / "controller.fmu")),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="c",
    )
    fmu.instantiate(callbacks=_callbacks(log), loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.setString([vr["velocity_source"]], [source])
    fmu.setString([vr["reference"]], ["multisine"])
    fmu.exitInitializationMode()
    out: list[float] | str = []
    try:
        for k, meas in enumerate(samples):
            fmu.setReal([vr["y"], vr["v"], vr["p_L"]], list(meas))
            fmu.doStep(k * H, H)
            out.append(fmu.getReal([vr["u"]])[0])
    except FMICallException:
        out = log[-1][2]
    fmu.terminate()
    fmu.freeInstance()
    return out


def test_controller_fmu_ignores_v_when_estimated(fmu_dir: Path) -> None:
    core = simulate("ndo_anc", "multisine", 0.2, plant=paper_plant(2), velocity_source="estimated")
    true = list(zip(core.y.tolist(), core.v.tolist(), core.p_L.tolist(), strict=True))
    rng = random.Random(5)
    garbage = [(y, 1e12 * (2.0 * rng.random() - 1.0), p) for y, _, p in true]
    nan = [(y, math.nan, p) for y, _, p in true]
    log: list = []
    u_true = _commands(fmu_dir, "estimated", true, log)
    assert u_true == _commands(fmu_dir, "estimated", garbage, log)
    assert u_true == _commands(fmu_dir, "estimated", nan, log)
    # Bit for bit the core's controller fed the same samples. The slave evaluates the
    # built-in reference's numpy jets on the grid t_start + k h; so does the replay (fed
    # open loop, the law amplifies a 1-ulp difference, and numpy's sin may differ from
    # libm's in the last bit on some machines).
    ref = make_reference("multisine")
    law = make_controller("ndo_anc", velocity_source="estimated")
    jets = ref.jet_rows(np.arange(len(true)) * H)
    assert u_true == [law.step(k * H, m, jets[k]) for k, m in enumerate(true)]
    # With the measured velocity, garbage changes u and NaN is refused with its name.
    assert _commands(fmu_dir, "measured", true, log) != u_true
    assert "input v = nan" in _commands(fmu_dir, "measured", nan, log)
