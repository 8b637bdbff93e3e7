"""The tuning study: seeds, budget, monotone descent, the judging table (core runs)."""

from __future__ import annotations

import json
import math

import pytest

from ehss_fmu.control.factory import default_gains
from ehss_fmu.model.plant import paper_plant
from ehss_fmu.study.tuning import (
    FACTORS,
    REFINE_FACTORS,
    SEARCH,
    SEARCH_EXTRA,
    Run,
    Scenario,
    check_seeds,
    cost_of,
    descend,
    format_seeds,
    inert,
    parse_seeds,
    read_tuned_gains,
    run_indices,
    searched,
    summary,
    tune,
)

QUICK = Scenario("quick", paper_plant, "test", references=("sine", "multisine"), t_end=0.3,
                 steady_from=0.1)  # fmt: skip


def test_seed_lists_round_trip_and_must_be_disjoint() -> None:
    assert parse_seeds("100-103, 7") == [100, 101, 102, 103, 7]
    assert format_seeds(parse_seeds("100-103,7,9-10")) == "100-103, 7, 9-10"
    for bad in ("", "a-b", "5-3"):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)
    with pytest.raises(ValueError, match=r"overlap in seeds \[3\]"):
        check_seeds([1, 2, 3], [3, 4])


def test_cost_is_the_mean_normalised_index_sum_and_inf_outside_a_bound() -> None:
    a = {"Me": 2.0, "mu_e": 1.0, "sigma_e": 1.0, "amplitude": 2.0, "diverged": False, "excess": 0.0,
         "inside": True}  # fmt: skip
    b = {**a, "Me": 6.0, "amplitude": 4.0}
    assert cost_of([a, b], "mean") == pytest.approx((4.0 / 2.0 + 8.0 / 4.0) / 2)
    # worst: per reference the worst draw, then the mean over references
    c = {**a, "reference": "sine", "Me": 10.0}
    assert cost_of([{**a, "reference": "sine"}, c, {**b, "reference": "multisine"}]) == (
        pytest.approx((12.0 / 2.0 + 8.0 / 4.0) / 2)
    )
    with pytest.raises(ValueError, match="rule"):
        cost_of([a], "median")
    assert math.isinf(cost_of([a, {**b, "inside": False}]))
    assert math.isinf(cost_of([a, {**b, "diverged": True}]))


def test_descent_keeps_its_budget_and_never_gets_worse(dask_client) -> None:
    t = tune(dask_client, "pid", QUICK, [3], budget=5, log=lambda _: None)
    assert t.evaluations <= 5
    assert t.cost <= t.start_cost
    # The reported cost of the returned gains, recomputed run by run, independently.
    for gains, cost in ((t.gains, t.cost), (default_gains("pid"), t.start_cost)):
        runs = [Run("pid", gains, QUICK, r, 3) for r in QUICK.references]
        tagged = [{**run_indices(r), "reference": r.reference} for r in runs]
        assert cost_of(tagged) == pytest.approx(cost, rel=1e-12)


def test_lowest_counts_compare_draw_by_draw() -> None:
    def row(alg, seed, me):
        return {"algorithm": alg, "reference": "sine", "seed": seed, "Me": me, "mu_e": me,
                "sigma_e": me, "diverged": False, "inside": True}  # fmt: skip

    rows = [row("ndo_anc", 1, 1.0), row("ndo_anc", 2, 5.0), row("pid", 1, 2.0), row("pid", 2, 3.0)]
    table = {r["controller"]: r for r in summary(rows, ["sine"])}
    assert table["NDO-ANC"]["lowest Me"] == "1/2"
    assert table["PID"]["lowest Me"] == "1/2"
    assert table["NDO-ANC"]["Me median"] == pytest.approx(3000.0)


def test_rig_comparison_writes_its_tables_and_figures(tmp_path) -> None:
    from ehss_fmu.cli import main
    from ehss_fmu.control.gains import RIG_GAIN_CHANGES, rig_gains

    for alg, changes in RIG_GAIN_CHANGES.items():
        g = rig_gains(alg)
        g.validate()
        assert all(getattr(g, k) == v for k, v in changes.items())
    out = tmp_path / "rig"
    assert main(["compare", "--scenario", "rig", "--test", "2000", "--controllers",
                 "ndo_anc,pid", "--workers", "1", "--out", str(out)]) == 0  # fmt: skip
    report = (out / "rig_report.md").read_text()
    assert "Beside the paper's rig result" in report and "| PID | 19" in report
    for ref in ("sine", "multisine", "quasi_sine", "arctan_sine"):
        assert (out / f"fig_rig_{ref}.png").stat().st_size > 10_000
    rows = (out / "rig_runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 4  # header + 2 controllers x 4 references x 1 draw
    assert main(["compare", "--scenario", "rig", "--test", "9-3", "--out", str(out)]) == 2


def test_bad_study_input_is_refused_before_any_run(tmp_path) -> None:
    from ehss_fmu.cli import main

    out = str(tmp_path / "t")
    assert main(["tune", "--budget", "0", "--out", out]) == 2
    assert main(["tune", "--train", "1-3", "--test", "3-4", "--out", out]) == 2
    assert main(["tune", "--controllers", "lqr", "--out", out]) == 2
    with pytest.raises(SystemExit):  # a paper-only option with the rig scenario
        main(["compare", "--scenario", "rig", "--runs", "3", "--out", out])
    assert not (tmp_path / "t").exists()


def test_a_candidate_inside_the_bounds_beats_any_outside() -> None:
    from ehss_fmu.study.tuning import improves

    assert improves((0.0, 5.0), (0.3, 1.0))  # inside beats outside, whatever J
    assert not improves((0.3, 1.0), (0.0, 5.0))
    assert improves((0.2, math.inf), (0.3, math.inf))  # less far out
    assert not improves((0.3, math.inf), (0.3, math.inf))
    assert improves((0.0, 0.9), (0.0, 1.0)) and not improves((0.0, 0.99999), (0.0, 1.0))


def test_a_scenario_adds_its_searched_gains_after_their_anchor(monkeypatch) -> None:
    """On the rig NDO-ANC's compensator target is searched right after k_3; elsewhere (no
    valve model, where it does nothing) the search is SEARCH unchanged; a bad extra is
    named."""
    rig = searched("rig", "ndo_anc")
    assert rig.index("valve_omega_f") == rig.index("k_3") + 1
    assert tuple(n for n in rig if n != "valve_omega_f") == SEARCH["ndo_anc"]
    for scenario, alg in (("paper", "ndo_anc"), ("family", "ndo_anc"), ("rig", "pid")):
        assert searched(scenario, alg) == SEARCH[alg]
    monkeypatch.setitem(SEARCH_EXTRA, "x", {"pid": {"a": "k_p", "b": "k_p"}})
    assert searched("x", "pid")[:3] == ("k_p", "a", "b")  # in the order given
    monkeypatch.setitem(SEARCH_EXTRA, "x", {"pid": {"a": "k_q"}})
    with pytest.raises(ValueError, match="'a' follows 'k_q', which is not searched"):
        searched("x", "pid")
    monkeypatch.setitem(SEARCH_EXTRA, "x", {"pid": {"k_d": "k_p"}})
    with pytest.raises(ValueError, match="'k_d' is searched already"):
        searched("x", "pid")


def test_descent_scales_the_names_it_is_given() -> None:
    """A cost that only valve_omega_f lowers: the rig's search moves it, the plain one
    (SEARCH, without it) cannot; no simulation."""
    start = default_gains("ndo_anc").replace(valve_omega_f=1500.0)

    def cost(g):
        return 0.0, abs(math.log(g.valve_omega_f / 6000.0))

    moved = descend("ndo_anc", cost, 30, lambda _: None, start, searched("rig", "ndo_anc"))
    assert moved.gains.valve_omega_f == 6000.0 and moved.cost < moved.start_cost
    plain = descend("ndo_anc", cost, 30, lambda _: None, start)
    assert plain.gains.valve_omega_f == 1500.0 and plain.cost == plain.start_cost


def test_descent_skips_the_gains_that_cannot_act() -> None:
    """NDO-ANC's step 1 has no NN (gamma_1 = 0): scaling gamma_1 leaves it 0 and a_1 scales
    a term that is not there, so the descent spends no evaluation on either; with step 1's
    NN on (the rig's design) both are searched. No simulation: the cost records the
    candidates."""
    tried: list = []

    def cost(g):
        tried.append(g)
        return 0.0, 1.0  # nothing improves: one sweep per factor, every name tried

    start = default_gains("ndo_anc")
    assert start.gamma_1 == 0.0
    assert inert(start, "gamma_1") and inert(start, "a_1") and not inert(start, "a_2")
    out = descend("ndo_anc", cost, 1000, lambda _: None, start)
    moved = {n for g in tried for n in SEARCH["ndo_anc"] if getattr(g, n) != getattr(start, n)}
    assert moved == set(SEARCH["ndo_anc"]) - {"a_1", "gamma_1"}
    # two candidates per factor and searched name, plus the start
    assert out.evaluations == 1 + 2 * len(FACTORS) * (len(SEARCH["ndo_anc"]) - 2)
    tried.clear()
    with_nn = start.replace(gamma_1=1.0)
    descend("ndo_anc", cost, 1000, lambda _: None, with_nn)
    moved = {n for g in tried for n in SEARCH["ndo_anc"] if getattr(g, n) != getattr(with_nn, n)}
    assert moved == set(SEARCH["ndo_anc"])


def test_refinement_starts_where_it_is_told_and_scales_by_the_fine_factors_only() -> None:
    """descend with REFINE_FACTORS from given gains: every candidate is the best so far
    with one gain scaled by 1.25 or 1.1 either way; a cost that nothing lowers takes two
    candidates per fine factor and gain, plus the start. No simulation."""
    start = default_gains("bc").replace(k_1=300.0, k_2=500.0, k_3=700.0)
    tried: list = []

    def flat(g):
        tried.append(g)
        return 0.0, 1.0

    out = descend("bc", flat, 1000, lambda _: None, start, factors=REFINE_FACTORS)
    assert REFINE_FACTORS == (1.25, 1.1) and tried[0] == start
    assert out.evaluations == 1 + 2 * len(REFINE_FACTORS) * len(SEARCH["bc"])
    seen = set()
    for g in tried[1:]:
        ratios = [getattr(g, n) / getattr(start, n) for n in SEARCH["bc"]]
        moved = [r for r in ratios if r != 1.0]
        assert len(moved) == 1
        seen.add(round(max(moved[0], 1.0 / moved[0]), 12))
    assert seen == set(REFINE_FACTORS)

    def bowl(g):  # lowest at k_2 = 500 * 1.25^2 * 1.1
        return 0.0, abs(math.log(g.k_2 / (500.0 * 1.25**2 * 1.1)))

    out = descend("bc", bowl, 1000, lambda _: None, start, factors=REFINE_FACTORS)
    assert out.gains.k_2 == pytest.approx(500.0 * 1.25**2 * 1.1, rel=1e-12)
    assert (out.gains.k_1, out.gains.k_3) == (300.0, 700.0) and out.cost < 1e-12


def test_a_refinement_needs_every_controllers_gains_in_range(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"cannot read .*gains\.json"):
        read_tuned_gains(tmp_path, ["bc"])
    (tmp_path / "gains.json").write_text(json.dumps({"bc": {"k_1": 10.0}}))
    assert read_tuned_gains(tmp_path, ["bc"])["bc"] == default_gains("bc").replace(k_1=10.0)
    with pytest.raises(ValueError, match="has no gains of 'pid'"):
        read_tuned_gains(tmp_path, ["bc", "pid"])
    (tmp_path / "gains.json").write_text(json.dumps({"bc": {"k_9": 10.0}}))
    with pytest.raises(ValueError, match="bc has no gain 'k_9'"):
        read_tuned_gains(tmp_path, ["bc"])
    (tmp_path / "gains.json").write_text(json.dumps({"bc": {"k_1": -10.0}}))
    with pytest.raises(ValueError, match=r"bc\.k_1 = -10\.0"):
        read_tuned_gains(tmp_path, ["bc"])
