"""amv-sim tune: CMA-ES from a preset over the documented cost; the parameter file it writes loads
into the autopilot's parameter service and holds the winner; bad tuning files are refused."""

from __future__ import annotations

import json

import pytest

from autopilot.mavlink.param_service import parse_params_file
from autopilot.params import ParamStore
from sim.cli import main
from sim.study import PoolExecutor
from sim.tune import COST_WEIGHTS, TuneError, candidate_params, flight_cost, parse_tune, tune

pytest.importorskip("cmaes")

TINY = {
    "name": "tiny", "scenario": "tuned_estimated", "duration_s": 1.0, "start": "tuned",
    "parameters": {"POS_X_P": [3.0, 9.0], "CLIK_K_POS": [1.0, 6.0]},
    "tie": {"POS_Y_P": "-POS_X_P", "CLIK_K_ATT": "CLIK_K_POS"},
    "task": [{"name": "paper", "window_s": 0.5}],
    "train": {"seeds": [0]}, "holdout": {"seeds": [9]},
    "optimizer": {"generations": 2, "population": 4, "sigma": 0.3, "seed": 1},
}


def test_tuning_keeps_the_best_candidate_never_worse_than_the_start_and_ties_follow():
    spec = parse_tune(TINY)
    ex = PoolExecutor(2)
    try:
        result = tune(spec, ex, log=lambda m: None)
    finally:
        ex.close()
    gens = result["history"]
    assert [g["generation"] for g in gens] == [0, 1, 2] and len(gens[1]["candidates"]) == 4
    start = gens[0]["candidates"][0]
    assert start["params"]["POS_X_P"] == ParamStore("tuned")["POS_X_P"]
    everything = [c for g in gens for c in g["candidates"]]
    best = result["best"]
    assert best["cost"] == min(c["cost"] for c in everything) <= start["cost"]
    for c in everything:
        p = c["params"]
        assert 3.0 <= p["POS_X_P"] <= 9.0 and p["POS_Y_P"] == -p["POS_X_P"] and p["CLIK_K_ATT"] == p["CLIK_K_POS"]
    # held out: both the start preset and the result flown on the seed training never saw
    assert {f["seed"] for f in result["holdout"]["tuned"]["flights"]} == {9}
    assert len(result["holdout"]["start"]["flights"]) == 1


def test_cli_tune_writes_a_params_file_the_autopilot_loads_and_a_report(tmp_path, capsys):
    import tomllib  # noqa: F401  (the file below is TOML)

    spec = tmp_path / "t.toml"
    spec.write_text("""
name = "tiny"
scenario = "tuned_estimated"
duration_s = 1.0
[parameters]
POS_X_P = [3.0, 9.0]
[tie]
POS_Y_P = "-POS_X_P"
[[task]]
name = "paper"
window_s = 0.5
[train]
seeds = [0]
[holdout]
seeds = [9]
[optimizer]
generations = 1
population = 4
""")
    out = tmp_path / "o"
    assert main(["tune", str(spec), "--out", str(out), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "held out, tuned" in text and "held out, tuned result" in text
    report = json.loads((out / "report.json").read_text())
    best = report["best"]["params"]
    rows = {name: value for name, value, _ in parse_params_file((out / "best.params").read_text())}
    assert rows["POS_X_P"] == pytest.approx(best["POS_X_P"]) and rows["POS_Y_P"] == pytest.approx(-best["POS_X_P"])
    assert rows["JNT_GFF"] == 1  # the rest of the file is the start preset
    assert "| tuned result |" in (out / "report.md").read_text()


def test_the_search_starts_from_start_set_but_the_comparison_is_the_preset():
    spec = parse_tune({**TINY, "start_set": {"POS_X_P": 4.0}, "optimizer": {"generations": 1, "population": 4}})
    ex = PoolExecutor(1)
    try:
        result = tune(spec, ex, log=lambda m: None)
    finally:
        ex.close()
    assert result["history"][0]["candidates"][0]["params"]["POS_X_P"] == 4.0
    assert result["holdout"]["start"]["params"]["POS_X_P"] == ParamStore("tuned")["POS_X_P"]


def test_candidate_values_are_what_a_params_file_stores():
    spec = parse_tune(TINY)
    p = candidate_params(spec, {"POS_X_P": 6.123456789, "CLIK_K_POS": 2.0})
    assert p["POS_X_P"] == pytest.approx(6.123456789, rel=1e-7) and p["POS_X_P"] != 6.123456789
    assert p["POS_Y_P"] == -p["POS_X_P"]


def test_cost_counts_never_settling_as_twice_the_flight_and_weights_saturation():
    base = {"t_settle_1cm_s": 2.0, "t_settle_1mm_s": 5.0, "ee_overshoot_m": 0.01, "max_tilt_deg": 3.0,
            "ee_pos_err_mean_last_m": 0.001, "rotor_saturation_after_1s_frac": 0.0}
    w = COST_WEIGHTS
    c = flight_cost(base, 20.0, w)
    assert c == pytest.approx(2.0 + 0.2 * 5.0 + 0.1 * 10.0 + 0.2 * 3.0 + 1.0)
    assert flight_cost({**base, "t_settle_1mm_s": None}, 20.0, w) == pytest.approx(c + 0.2 * (40.0 - 5.0))
    assert flight_cost({**base, "rotor_saturation_after_1s_frac": 0.1}, 20.0, w) == pytest.approx(c + 10.0)


@pytest.mark.parametrize("change, words", [
    ({"parameters": {}}, "no parameter"),
    ({"parameters": {"NOPE": [0, 1]}}, "unknown parameter 'NOPE'"),
    ({"parameters": {"ATT_ARM_FF": [0, 1]}}, "integer parameter"),
    ({"parameters": {"POS_X_P": [9.0, 3.0]}}, "low < high"),
    ({"parameters": {"POS_X_P": [8.0, 9.0], "CLIK_K_POS": [1.0, 6.0]}}, "outside its bounds"),
    ({"tie": {"POS_Y_P": "-NOPE"}}, "[tie]"),
    ({"start": "fast"}, "unknown start preset"),
    ({"train": {"seeds": [-1]}}, "seeds must be"),
    ({"cost": {"beauty": 1.0}}, "unknown weight"),
    ({"optimizer": {"population": 3}}, "population >= 4"),
    ({"start_set": {"POS_Z_P": 9.0}}, "[start_set] POS_Z_P is not a tuned parameter"),
    ({"start_set": {"POS_X_P": 99.0}}, "within its bounds"),
    ({"task": [{"set": {"colour": 1}}]}, "unknown field 'colour'"),
])
def test_bad_tuning_files_are_refused_with_a_reason(change, words):
    with pytest.raises(TuneError) as e:
        parse_tune({**TINY, **change})
    assert words in str(e.value)
