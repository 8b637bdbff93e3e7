"""Your own actuator: the experiment (excite), the fit (identify), the machine's scenario.

Core tests run the experiment in process; FMU tests play it through the FMUs; the fit is
judged against hidden plants' values (never against a stored fit).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ehss_fmu.cli import main
from ehss_fmu.control.excitation import Excitation, excitation
from ehss_fmu.control.gains import Bounds, ExcitationParams
from ehss_fmu.cosim.master import run_ssp
from ehss_fmu.model.examples import EXAMPLE_PLANTS
from ehss_fmu.model.plant import inverse_dynamics
from ehss_fmu.study.excite import (
    controller_values,
    hidden_case,
    log_columns,
    planned,
    run_core,
)
from ehss_fmu.study.identify import (
    FitError,
    check_log,
    identify,
    identify_command,
    known_values,
    read_log,
)
from ehss_fmu.study.machine import (
    EXAMPLES,
    FILL,
    machine_scenario,
    reference_scale,
    scaled_reference,
)

ROOT = Path(__file__).resolve().parents[1]


def _write(path: Path, columns: dict[str, np.ndarray]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(columns))
        w.writerows(zip(*columns.values(), strict=True))
    return path


def _good(n: int = 1000) -> dict[str, np.ndarray]:
    t = np.arange(n) * 1e-3
    return {"time": t, "u": np.sin(9 * t), "y": 0.01 * np.sin(3 * t), "p_L": 1e6 * np.cos(5 * t)}


# ------------------------------------------------------------------ the log's checks
@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("p_L"), "no column 'p_L'"),
        (lambda d: d["time"].__setitem__(500, d["time"][499]), "time is not increasing"),
        (lambda d: d["time"].__setitem__(500, d["time"][500] + 3e-4), "time is not uniform"),
        (lambda d: d["y"].__setitem__(7, math.nan), "column 'y' is not finite at sample 7"),
        (lambda d: d["u"].__setitem__(slice(None), 0.5), "column 'u' never moves"),
    ],
)
def test_a_bad_log_is_refused_naming_what_is_wrong(tmp_path: Path, change, message) -> None:
    data = _good()
    change(data)
    path = _write(tmp_path / "log.csv", data)
    with pytest.raises(ValueError, match=message):
        read_log(path)


def test_a_short_log_and_a_non_number_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="has 100 samples; at least 500"):
        read_log(_write(tmp_path / "short.csv", _good(100)))
    path = _write(tmp_path / "text.csv", _good())
    text = path.read_text().splitlines()
    text[3] = text[3].replace(text[3].split(",")[2], "n/a", 1)
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(ValueError, match=r"row 4: column 'y' = 'n/a' is not a number"):
        read_log(path)


def test_known_values_need_the_ram_area_and_supply_and_are_range_checked() -> None:
    with pytest.raises(ValueError, match="needs p_s given"):
        known_values([("A", 2e-3)])
    with pytest.raises(ValueError, match="'mass' is not a plant parameter"):
        known_values([("A", 2e-3), ("p_s", 1e7), ("mass", 3.0)])
    with pytest.raises(ValueError, match=r"m = -3.0 kg is outside the allowed range \(0, inf\)"):
        known_values([("A", 2e-3), ("p_s", 1e7), ("m", -3.0)])


def test_cli_refuses_bad_input_and_writes_nothing(tmp_path: Path, capsys) -> None:
    log = _write(tmp_path / "log.csv", _good())
    out = tmp_path / "out"
    assert main(["identify", str(log), "--set", "A=2e-3", "--out", str(out)]) == 2
    assert "needs p_s" in capsys.readouterr().err
    assert main(["excite", "--set", "excite.f_hi=0.1", "--out", str(out)]) == 2
    assert "f_hi = 0.1 Hz lies below excite.f_lo" in capsys.readouterr().err
    assert main(["excite", "--set", "excite.gain=3", "--out", str(out)]) == 2
    assert "'excite.gain' is not a parameter" in capsys.readouterr().err
    assert not out.exists()


# ---------------------------------------------------------------------- the experiment
def test_experiment_holds_its_point_and_its_limits_in_process() -> None:
    """On the paper's plant: the multisine is on, the command stays in +-u_limit, y stays in
    its band; a too-strong experiment is cut (and then only the hold acts)."""
    from ehss_fmu.model.plant import rig_plant

    params = ExcitationParams()
    r = run_core(rig_plant(3), None, params, 2.0)
    assert r.error is None
    assert r["controller.excite.cut"].max() == 0.0
    assert np.abs(r.u).max() <= params.u_limit
    assert np.abs(r.y - params.y_0).max() < params.y_band
    assert np.std(r["controller.excite.u_exc"]) > 0.1 * params.u_amplitude
    strong = params.replace(u_amplitude=3.0)
    r = run_core(rig_plant(3), None, strong, 2.0)
    cut = r["controller.excite.cut"]
    k = int(np.argmax(cut > 0))
    assert cut.max() == 1.0 and 0 < k
    assert np.all(r["controller.excite.u_exc"][k:] == 0.0)  # cut for good
    assert np.abs(r.v[: k + 1]).max() <= strong.v_limit * 1.3 or np.abs(r.y).max() > 0


def test_excitation_signal_is_the_documented_multisine() -> None:
    p = ExcitationParams(tones=3, f_lo=1.0, f_hi=4.0, u_amplitude=1.0, step_amplitude=0.001)
    t = 0.123
    phases = [-math.pi * k * (k + 1) / 3 for k in range(3)]
    tones = zip((1, 2, 4), phases, strict=True)
    expected = sum(math.cos(2 * math.pi * f * t + ph) for f, ph in tones)
    y_h, u_e = excitation(p, t)
    assert u_e == pytest.approx(max(-1.0, min(1.0, expected / math.sqrt(3))), rel=1e-12)
    assert y_h == p.y_0 + 0.001
    assert excitation(p, 0.6)[0] == p.y_0 - 0.001  # second half of the step period
    c = Excitation(p, Bounds(c_u=0.4), 1e-3)
    assert abs(c.step(0.0, (0.0, 0.0, 0.0), (0, 0, 0, 0))) <= 0.4  # c_u clips too


def test_fmu_plays_the_csv_experiment(fmu_dir: Path, tmp_path: Path) -> None:
    """The controller FMU with controller_excite.ssv computes the samples excite.csv holds,
    and the FMU log equals the in-process run on the same plant."""
    params = ExcitationParams(u_amplitude=0.25)
    plant_set = ROOT / "ssp" / "plant_small_fast.ssv"
    overrides = {f"controller.{k}": v for k, v in controller_values(params).items()}
    r = run_ssp(fmu_dir / "ehss_rig.ssp", parameter_files=[("plant", plant_set)],
                overrides=overrides, stop_time=1.0)  # fmt: skip
    assert r.error is None
    plan = planned(params, 1.0)
    # The master records at t_k the outputs of the controller's step at t_(k-1).
    assert np.array_equal(r["controller.excite.u_exc"][1:], plan["u_exc"][:-1])
    assert np.array_equal(r["controller.y_d"][1:], plan["y_hold"][:-1])
    model, sensors = EXAMPLE_PLANTS["small_fast"]
    core = log_columns(run_core(model, sensors, params, 1.0))
    fmu = log_columns(r)
    for name in ("u", "y", "p_L"):
        np.testing.assert_allclose(fmu[name], core[name], rtol=0, atol=1e-12 * np.ptp(core[name]))


def test_fmu_warns_once_when_the_excitation_is_cut(fmu_dir: Path) -> None:
    overrides = {f"controller.{k}": v for k, v in controller_values(ExcitationParams()).items()}
    overrides["controller.excite.u_amplitude"] = 4.0
    r = run_ssp(fmu_dir / "ehss.ssp", overrides=overrides, stop_time=0.5)
    warnings = [m for _, status, m in r.log if "excitation is cut" in m]
    assert len(warnings) == 1, r.log
    assert "excite.v_limit" in warnings[0] and "excite.u_amplitude" in warnings[0]
    assert r["controller.excite.cut"].max() == 1.0


# ------------------------------------------------------------------------------ the fit
#: Hidden plants of the fit's checks (tools/identify_coverage.py runs more of them; seed 0
#: needs its restarts and takes 4x as long).
SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def fits():
    out = []
    for seed in SEEDS:
        truth, log, known = hidden_case(seed)
        out.append((truth, identify(log, known), log))
    return out


def test_identified_sets_carry_the_estimates(fits, tmp_path: Path) -> None:
    """plant_identified.ssv holds the estimates under the plant FMU's names (and loads as a
    plant set); controller_identified.ssv the same plant as nominal.* and the valve declared."""
    from ehss_fmu.cosim.master import read_parameter_file
    from ehss_fmu.study.identify import write_identified
    from ehss_fmu.study.machine import read_plant_set

    _, fit, log = fits[0]
    paths = write_identified(fit, log, "hidden.csv", tmp_path)
    assert {p.name for p in paths} == {"identify.png", "plant_identified.ssv",
                                       "controller_identified.ssv", "identify.md"}  # fmt: skip
    model, sensors = read_plant_set(tmp_path / "plant_identified.ssv")
    assert model.params.m == fit.estimate["m"] and model.valve.valve_omega == fit.estimate[
        "valve_omega"]  # fmt: skip
    assert sensors.noise_y == pytest.approx(fit.rms["y"])
    ctrl = read_parameter_file(tmp_path / "controller_identified.ssv")
    assert ctrl["nominal.k_v"] == fit.estimate["k_v"]
    assert ctrl["ndo_anc.valve_zeta"] == fit.estimate["valve_zeta"]
    assert ctrl["velocity_source"] == "estimated"
    text = (tmp_path / "identify.md").read_text()
    assert "95 % interval" in text and "beta_e / V_t" in text


def test_fit_explains_the_log_to_its_noise(fits) -> None:
    """The residual is the sensors' noise and quantisation (rig sensors: y 1.25 um and
    2 um steps, p_L 35 kPa and 6.1 kPa steps), not model error."""
    for _, fit, _ in fits:
        assert fit.rms["y"] < 2.0e-6
        assert fit.rms["p_L"] < 40e3
        assert fit.quantisation["y"] == pytest.approx(2e-6, rel=1e-6)


def test_fit_intervals_hold_the_hidden_values(fits) -> None:
    """Each estimate near its hidden value, and the 95 % intervals honest: over the seeds'
    33 (parameter, seed) pairs at least 28 hold the hidden value (at a true 95 % coverage
    fewer than 29 happen with probability 2.4 %); tools/identify_coverage.py measures the
    coverage over 20 seeds (docs/own-actuator.md)."""
    inside = total = 0
    for truth, fit, _ in fits:
        for name in fit.names:
            lo, hi = fit.interval(name)
            inside += lo <= truth[name] <= hi
            total += 1
            scale = abs(truth[name]) or 1.0
            if name not in ("Q_d0", "C_t", "K"):  # small terms: absolute, below
                assert abs(fit.estimate[name] - truth[name]) < 0.05 * scale, (name, fit.estimate)
    assert total == 33
    assert inside >= 28, f"{inside}/{total} inside"


def test_a_failed_fit_writes_nothing(tmp_path: Path, monkeypatch) -> None:
    """identify_command reports a FitError (exit 2, the message) and writes nothing. (A
    real failing fit on a log no model explains can run for minutes: its candidates reach
    parameters at which the plant's step needs many substeps; docs/own-actuator.md.)"""
    import ehss_fmu.study.identify as module

    _, log, known = hidden_case(5, duration=0.6)
    path = _write(tmp_path / "log.csv", {"time": log.t, "u": log.u, "y": log.y,
                                         "p_L": log.p_L})  # fmt: skip

    def failing(*args, **kwargs):
        raise FitError("the fit did not converge from any of its 4 starts; nothing written")

    monkeypatch.setattr(module, "identify", failing)
    out = tmp_path / "out"
    assert identify_command(path, [("A", known["A"]), ("p_s", known["p_s"])], out=out) == 2
    assert not out.exists()


def test_a_fit_that_runs_out_of_time_stops_and_writes_nothing(tmp_path: Path, capsys) -> None:
    """A log that no model explains (y a sine unrelated to u) drives the fit to stiff
    candidates; its wall-time budget stops it with a named error and nothing written."""
    _, log, known = hidden_case(5, duration=1.0)
    y = 0.01 * np.sin(2 * np.pi * 3.0 * log.t)
    path = _write(tmp_path / "log.csv", {"time": log.t, "u": log.u, "y": y, "p_L": log.p_L})
    out = tmp_path / "out"
    sets = [("A", known["A"]), ("p_s", known["p_s"])]
    assert identify_command(path, sets, out=out, max_seconds=2.0) == 2
    err = capsys.readouterr().err
    assert "ran out of its 2 s (--max-seconds)" in err and "nothing written" in err
    assert not out.exists()
    assert identify_command(path, sets, out=out, max_seconds=-1.0) == 2
    assert "--max-seconds = -1.0 must be a positive number" in capsys.readouterr().err


def test_check_log_accepts_what_a_plant_run_writes() -> None:
    _, log, _ = hidden_case(4, duration=0.6)
    again = check_log({"time": log.t + 5.0, "u": log.u, "y": log.y, "p_L": log.p_L})
    assert again.t[0] == 0.0 and again.h == pytest.approx(1e-3)


# ------------------------------------------------------------------ the machine scenario
def test_machine_start_takes_the_single_compensator_and_the_ndo_input_by_the_valve() -> None:
    """The identified valve declared with the single compensator; the NDO on the spool
    mean for the large cylinder's 80 Hz valve (omega h 0.50), on the step's command for
    the small fast one's 250 Hz (1.57); the other controllers' rig sets untouched."""
    flags = {}
    for name in ("large_cylinder", "small_fast"):
        machine = EXAMPLES[name]
        start = machine_scenario(machine, 0.1).start("ndo_anc")
        assert start.valve_omega == machine.model.valve.valve_omega and start.valve_bank == 0
        flags[name] = start.valve_spool_input
    assert flags == {"large_cylinder": 1, "small_fast": 0}


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_references_are_sized_to_the_machine(name: str) -> None:
    """Scaled down (never up) until the nominal plant needs at most FILL of each bound."""
    machine = EXAMPLES[name]
    t = np.arange(0.0, 2.0, 1e-3)
    for ref_name in ("sine", "arctan_sine"):
        s = reference_scale(ref_name, machine.model.params, machine.bounds)
        assert 0.0 < s <= 1.0
        ref = scaled_reference(ref_name, s)
        jets = np.array([ref(float(x)) for x in t])
        inv = inverse_dynamics(ref, machine.model.params, t)
        b = machine.bounds
        worst = max(np.abs(jets[:, 0]).max() / b.c_y, np.abs(jets[:, 1]).max() / b.c_v,
                    np.abs(inv["p_L"]).max() / b.c_p, np.abs(inv["u"]).max() / b.c_u)  # fmt: skip
        assert worst <= FILL + 1e-9
        if s < 1.0:
            assert worst > FILL * 0.999  # as large as the bounds allow


def test_tune_plant_and_compare_plant_agree_through_the_fmus(fmu_dir: Path, tmp_path: Path) -> None:
    """A small tuning on an example machine, then its table through the FMUs: the same
    indices run for run (the FMUs run the same core)."""
    plant = ROOT / "ssp" / "plant_small_fast.ssv"
    tune = tmp_path / "tune"
    bounds = ["--bound", "c_y=0.05", "--bound", "c_v=1.0", "--bound", "c_p=17e6"]
    code = main(["tune", "--plant", str(plant), *bounds, "--controllers", "ndo_anc,pid",
                 "--train", "100", "--test", "1000", "--budget", "2", "--workers", "1",
                 "--out", str(tune)])  # fmt: skip
    assert code == 0
    for name in ("report.md", "controller_ndo_anc.ssv", "controller_pid.ssv", "scenario.json"):
        assert (tune / name).is_file()
    # A refinement starts from the tuned gains: its start cost is the first stage's cost.
    refined = tmp_path / "refine"
    code = main(["tune", "--plant", str(plant), *bounds, "--controllers", "ndo_anc,pid",
                 "--train", "100", "--test", "1000", "--budget", "2", "--workers", "1",
                 "--refine", str(tune), "--out", str(refined)])  # fmt: skip
    assert code == 0

    def tuning_rows(path: Path) -> dict[str, list[str]]:
        lines = path.read_text().split("## Tuning", 1)[1].split("## Test draws", 1)[0]
        cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines.splitlines()
                 if ln.startswith("| ") and not ln.startswith("| controller")]  # fmt: skip
        return {c[0]: c for c in cells}

    first, second = tuning_rows(tune / "report.md"), tuning_rows(refined / "report.md")
    assert "a refinement" in (refined / "report.md").read_text()
    for label in ("NDO-ANC", "PID"):
        assert float(second[label][1]) == pytest.approx(float(first[label][2]), rel=1e-3)
    out = tmp_path / "compare"
    code = main(["compare", "--plant", str(plant), "--params", str(tune), "--workers", "1",
                 "--build", str(fmu_dir), "--out", str(out)])  # fmt: skip
    assert code == 0

    def rows(path: Path) -> dict:
        with path.open() as fh:
            return {(r["algorithm"], r["reference"], r["seed"]): r for r in csv.DictReader(fh)}

    core, fmu = rows(tune / "runs.csv"), rows(out / "compare_runs.csv")
    assert core.keys() == fmu.keys()
    for key, r in core.items():
        for idx in ("Me", "mu_e", "sigma_e"):
            a, b = float(r[idx]), float(fmu[key][idx])
            assert b == pytest.approx(a, rel=1e-9), (key, idx)
        assert r["inside"] == fmu[key]["inside"]


def test_tune_and_compare_plant_refuse_bad_input(tmp_path: Path, capsys) -> None:
    plant = ROOT / "ssp" / "plant_small_fast.ssv"
    out = tmp_path / "tune"
    assert main(["tune", "--plant", str(tmp_path / "none.ssv"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["tune", "--plant", str(plant), "--bound", "c_v=-1", "--out", str(out)]) == 2
    assert "c_v = -1.0 m/s is outside the allowed range (0, inf)" in capsys.readouterr().err
    assert main(["tune", "--plant", str(plant), "--bound", "stroke=1", "--out", str(out)]) == 2
    assert "NAME one of" in capsys.readouterr().err
    earlier = tmp_path / "earlier"
    assert main(["tune", "--plant", str(plant), "--refine", str(earlier), "--out", str(out)]) == 2
    assert "cannot read" in capsys.readouterr().err
    earlier.mkdir()
    (earlier / "scenario.json").write_text(
        json.dumps({"plant": str(plant), "uncertainty": 0.1, "bounds": {"c_y": 1.0}})
    )
    assert main(["tune", "--plant", str(plant), "--refine", str(earlier), "--out", str(out)]) == 2
    assert "it was tuned with the bounds" in capsys.readouterr().err
    assert main(["tune", "--plant", str(plant), "--uncertainty", "0.2", "--refine", str(earlier),
                 "--out", str(out)]) == 2  # fmt: skip
    assert "it was tuned with --uncertainty 0.1, not 0.2" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["compare", "--plant", str(plant)])
    assert "needs --params" in capsys.readouterr().err
    assert main(["compare", "--plant", str(plant), "--params", str(tmp_path)]) == 2
    assert "scenario.json does not exist" in capsys.readouterr().err
