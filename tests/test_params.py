"""Parameter dataclasses: validation messages and the uncertainty helper."""

from __future__ import annotations

import dataclasses

import pytest

from ehss_fmu.control import make_controller
from ehss_fmu.control.gains import (
    GAINS,
    NDO_ANC_GROUPS,
    Bounds,
    NDOANCGains,
    check_initial_state,
)
from ehss_fmu.fmi.controller_variables import controller_table
from ehss_fmu.model.params import (
    UNCERTAIN_FIELDS,
    DisturbanceParams,
    InitialState,
    PlantParams,
    perturb,
)
from ehss_fmu.model.plant import Plant, PlantModel


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (PlantParams(m=0.0), r"m = 0.0 kg is outside the allowed range \(0, inf\)"),
        (PlantParams(m=-1.0), r"m = -1.0"),
        (PlantParams(p_s=1e5, p_r=2e5), r"p_s = 100000.0 Pa must exceed p_r"),
        (PlantParams(beta_e=float("nan")), r"beta_e = nan is not finite"),
        (Bounds(c_v=0.0), r"c_v = 0.0 m/s is outside"),
        (DisturbanceParams(v_s=-0.01), r"v_s = -0.01"),
    ],
)
def test_bad_parameters_name_field_value_and_range(obj, match) -> None:
    with pytest.raises(ValueError, match=match):
        obj.validate()


def test_initial_state_outside_bounds_is_named() -> None:
    with pytest.raises(ValueError, match=r"y_0 = 0.2 lies outside the state bound.*\(-0.1, 0.1\)"):
        check_initial_state(InitialState(y_0=0.2), Bounds())


def test_bad_gains_are_named_with_prefix() -> None:
    gains = dataclasses.replace(GAINS["ndo_anc"](), kappa_2=-5.0)
    with pytest.raises(ValueError, match=r"ndo_anc.kappa_2 = -5.0"):
        make_controller("ndo_anc", gains)
    with pytest.raises(ValueError, match=r"algorithm = 'lqr' is not allowed"):
        make_controller("lqr")
    with pytest.raises(ValueError, match="must be PIDGains"):
        make_controller("pid", GAINS["bc"]())


def test_plant_rejects_bad_model() -> None:
    with pytest.raises(ValueError, match="rho"):
        Plant(PlantModel(params=PlantParams(rho=0.0)))


def test_perturb_is_bounded_seeded_and_touches_only_uncertain_fields() -> None:
    nominal = PlantParams()
    draws = [perturb(nominal, 0.1, seed) for seed in range(50)]
    for p in draws:
        for f in dataclasses.fields(PlantParams):
            ratio = getattr(p, f.name) / getattr(nominal, f.name) if getattr(nominal, f.name) else 1
            if f.name in UNCERTAIN_FIELDS:
                assert 0.9 <= ratio <= 1.1
            else:
                assert ratio == 1.0
    assert perturb(nominal, 0.1, 3) == perturb(nominal, 0.1, 3)
    assert perturb(nominal, 0.1, 3) != perturb(nominal, 0.1, 4)
    spread = max(d.beta_e for d in draws) / min(d.beta_e for d in draws)
    assert spread > 1.15  # the draws really use the +-10 % range
    with pytest.raises(ValueError, match="fraction"):
        perturb(nominal, 1.5, 0)


def test_every_ndo_anc_parameter_has_one_group_and_its_role_in_the_fmu() -> None:
    """NDO_ANC_GROUPS sorts every NDOANCGains field into exactly one group (a new field
    without a group fails here), a group's user-set fields are its own, and each FMU
    description opens with the field's group and role."""
    grouped = [name for group in NDO_ANC_GROUPS for name in group.fields]
    assert sorted(grouped) == sorted(f.name for f in dataclasses.fields(NDOANCGains))
    assert len(grouped) == len(set(grouped))
    for group in NDO_ANC_GROUPS:
        assert set(group.user_set) <= set(group.fields), group.key
    assert {"valve_omega", "valve_zeta", "k_1", "kappa_2"} <= {
        name for group in NDO_ANC_GROUPS for name in group.user_set
    }
    descriptions = {v.name: v.description for v in controller_table()}
    for group in NDO_ANC_GROUPS:
        for name in group.fields:
            who = "user-set" if name in group.user_set else "design constant"
            assert descriptions[f"ndo_anc.{name}"].startswith(f"[{group.key}, {who}] ")
    assert not descriptions["bc.k_1"].startswith("[")
