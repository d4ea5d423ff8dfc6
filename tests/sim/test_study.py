"""amv-sim sweep / replay: the table a study gives, on one worker, on two, on Ray, interrupted and
resumed; the fields reach the flight; bad study files get one line and exit code 2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from sim.cli import main
from sim.study import (
    METRICS,
    PoolExecutor,
    StudyError,
    load_study,
    parse_study,
    read_table,
    run_config,
    run_study,
    write_table,
)

TINY = """
name = "tiny"
scenario = "tuned_estimated"
duration_s = 0.6

[[axis]]
field = "seed"
values = [0, 1, 2]

[[axis]]
field = "payload_kg"
values = [0.0, 0.05]
"""


@pytest.fixture
def tiny(tmp_path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def _table(study, out: Path, workers: int, **kw) -> str:
    ex = PoolExecutor(workers)
    try:
        done = run_study(study, out, ex, **kw)
    finally:
        ex.close()
    return write_table(study, done, out).read_text()


def test_two_workers_give_the_one_worker_table_in_run_order(tiny, tmp_path):
    study = load_study(tiny)
    one = _table(study, tmp_path / "one", 1)
    two = _table(study, tmp_path / "two", 2)
    assert one == two
    rows = read_table(tmp_path / "one" / "results.csv")
    assert [r["run"] for r in rows] == [str(i) for i in range(6)]
    assert [(r["seed"], r["payload_kg"]) for r in rows[:3]] == [("0", "0.0"), ("0", "0.05"), ("1", "0.0")]
    assert list(rows[0]) == ["run", "seed", "payload_kg", *METRICS, "error"]
    assert all(r["error"] == "" and float(r["sim_time_s"]) == pytest.approx(0.6) for r in rows)
    # the axes reach the flights: seeds change the noise, so no two seeds fly alike
    assert len({r["ee_pos_err_m"] for r in rows}) == 6


def test_an_interrupted_study_resumes_to_the_same_table(tiny, tmp_path):
    study = load_study(tiny)
    straight = _table(study, tmp_path / "straight", 2)
    part = tmp_path / "resumed"
    _table(study, part, 2, limit=2)  # stopped after two runs
    (part / "journal.jsonl").open("a").write('{"row": {"run": 5, "se')  # a line torn by a kill
    assert len((part / "results.csv").read_text().splitlines()) == 3
    assert _table(study, part, 2) == straight


def test_a_folder_of_another_study_is_refused_unless_fresh(tiny, tmp_path):
    _table(load_study(tiny), tmp_path / "o", 1)
    other = tiny.with_name("other.toml")
    other.write_text(TINY.replace("[0, 1, 2]", "[3]"))
    with pytest.raises(StudyError, match="another study"):
        _table(load_study(other), tmp_path / "o", 1)
    assert _table(load_study(other), tmp_path / "o", 1, fresh=True).count("\n") == 3


@pytest.mark.ray
def test_ray_gives_the_local_pool_table(tiny, tmp_path):
    """A local Ray cluster (2 CPUs, started here) and the process pool: the same table."""
    pytest.importorskip("ray")
    from sim.study import RayExecutor

    study = load_study(tiny)
    pool = _table(study, tmp_path / "pool", 2)
    ex = RayExecutor(None, 2)
    try:
        done = run_study(study, tmp_path / "ray", ex)
    finally:
        ex.close()
    assert write_table(study, done, tmp_path / "ray").read_text() == pool
    hosts = {r["timing"]["pid"] for r in done.values()}
    assert len(hosts) >= 1


def test_fields_build_the_run_config():
    doc = {"scenario": "tuned_estimated", "set": {"param.CLIK_SPEED_MAX": 0.5, "state": "truth", "step_m": 0.3},
           "axis": [{"field": "step_azimuth_deg", "values": [90]}, {"field": "wind_e", "values": [1.5]},
                    {"field": "noise_scale", "values": [2.0]}]}
    study = parse_study(doc)
    (values,) = study.runs()
    cfg = run_config(study, values)
    assert cfg.state == "truth" and cfg.param_overrides["CLIK_SPEED_MAX"] == 0.5
    assert cfg.wind_force_ned_n == (0.0, 1.5, 0.0)
    assert cfg.sensors.noise.mocap_pos_noise_m == pytest.approx(0.002)
    from sim.study import hover_ee_ned_m

    h = hover_ee_ned_m(cfg.inertia, cfg.keyframe)
    (n, e, d) = cfg.targets[0].target.pos_ned_m
    # azimuth 90 deg is east: 0.3 m east of the hover EE position, same north and down
    assert (n - h[0], e - h[1], d - h[2]) == pytest.approx((0.0, 0.3, 0.0), abs=1e-12)
    up = run_config(parse_study({**doc, "axis": [{"field": "step_elevation_deg", "values": [90]}]}),
                    {"step_elevation_deg": 90})
    assert up.targets[0].target.pos_ned_m[2] - h[2] == pytest.approx(-0.3)  # up is -down


def test_random_studies_draw_reproducibly_within_bounds():
    doc = {"scenario": "paper", "kind": "random", "samples": 20, "seed": 4,
           "axis": [{"field": "param.POS_X_P", "low": 2.0, "high": 8.0, "log": True},
                    {"field": "seed", "values": [0, 1]}]}
    a, b = parse_study(doc).runs(), parse_study(doc).runs()
    assert a == b and len(a) == 20
    assert all(2.0 <= r["param.POS_X_P"] <= 8.0 and r["seed"] in (0, 1) for r in a)
    assert parse_study({**doc, "seed": 5}).runs() != a


@pytest.mark.parametrize("doc, words", [
    ({"axis": []}, "`scenario`"),
    ({"scenario": "paper", "axis": [{"field": "colour", "values": [1]}]}, "unknown field 'colour'"),
    ({"scenario": "paper", "axis": [{"field": "param.NOPE", "values": [1]}]}, "unknown parameter 'NOPE'"),
    ({"scenario": "paper", "axis": [{"field": "seed"}]}, "needs values or linspace"),
    ({"scenario": "paper", "axis": [{"field": "seed", "values": [-1]}]}, "seed must be a non-negative"),
    ({"scenario": "paper", "axis": [{"field": "param.ATT_RP_P", "values": [1e9]}]}, "ATT_RP_P"),
    ({"scenario": "paper", "axis": [{"field": "payload_kg", "values": [3.0]}]}, "payload_kg"),
    ({"scenario": "nope", "axis": [{"field": "seed", "values": [0]}]}, "nope"),
    ({"scenario": "paper", "kind": "random", "axis": [{"field": "seed", "values": [0]}]}, "samples"),
    ({"scenario": "paper", "report": {"metric": "fun"}}, "metric 'fun'"),
    ({"scenario": "paper", "bogus": 1}, "unknown key"),
])
def test_bad_studies_are_refused_with_a_reason(doc, words):
    with pytest.raises(StudyError, match=None) as e:
        parse_study(doc)
    assert words in str(e.value)


def test_cli_sweep_writes_table_summary_figures_and_replays_a_run(tiny, tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", str(tiny), "--out", str(out), "--workers", "2"]) == 0
    text = capsys.readouterr().out
    assert "6 runs (0 failed)" in text and "replay: amv-sim replay" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 6 and len(summary["worst"]) == 5
    assert (out / "figures" / "distributions.png").stat().st_size > 10_000
    assert (out / "figures" / "heatmap.png").stat().st_size > 5_000
    worst = summary["worst"][0]["run"]
    assert main(["replay", str(out), "--run", str(worst), "--out", str(tmp_path / "r"), "--no-figures"]) == 0
    assert "same metrics as the study's table: yes" in capsys.readouterr().out
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    row = read_table(out / "results.csv")[worst]
    assert math.isclose(m["max_ee_pos_err_m"], float(row["max_ee_pos_err_m"]), rel_tol=0, abs_tol=0)


@pytest.mark.parametrize("argv, words", [
    (["sweep", "missing_study", "--out", "{tmp}/o"], "cannot read study"),
    (["sweep", "{tiny}", "--out", "{tmp}/o", "--workers", "0"], "--workers must be >= 1"),
    (["sweep", "{tiny}", "--out", "{tmp}/o", "--format", "xls"], "--format must be csv or parquet"),
    (["replay", "{tmp}", "--run", "0", "--out", "{tmp}/r"], "holds no study"),
])
def test_sweep_bad_arguments_give_one_line_and_exit_code_2(tiny, tmp_path, capsys, argv, words):
    argv = [a.format(tmp=tmp_path, tiny=tiny) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("amv-sim: error:") and words in err


def test_bundled_studies_parse():
    for name in ("paper_seeds", "payload_wind", "ee_steps"):
        st = load_study(name)
        assert st.runs(), name
    assert len(load_study("paper_seeds").runs()) == 8
    assert len(load_study("payload_wind").runs()) == 25
