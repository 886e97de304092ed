"""`flsight evaluate`'s pure parts: the grid's syntax, a demo summary as one CSV row, and the report's
mean / worst / worst seed, checked on hand-made rows against values worked out by hand."""

from __future__ import annotations

import re

import pytest

from schemas.errors import ConfigError
from services.cli import main
from services.evaluate import (
    FIGURES,
    aggregate,
    flatten_summary,
    object_figures,
    parse_realism,
    parse_seeds,
    read_results_csv,
    render_evaluation_report,
    write_results_csv,
)

LABEL = {key: label for key, label, _ in FIGURES}


@pytest.mark.parametrize(
    "text, seeds",
    [("1-10", list(range(1, 11))), ("3", [3]), ("1,4,7", [1, 4, 7]), ("1-3, 7,2", [1, 2, 3, 7]), ("0", [0])],
)
def test_seed_syntax(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", "a", "5-3", "1,,2", "-1", "1-2-3", "1.5"])
def test_bad_seeds_are_refused(text):
    with pytest.raises(ConfigError):
        parse_seeds(text)


def test_realism_syntax():
    assert parse_realism(None) == [None]
    assert parse_realism("ideal, harsh,ideal") == ["ideal", "harsh"]
    with pytest.raises(ConfigError, match="'rough' is not one of ideal, realistic, harsh"):
        parse_realism("ideal,rough")


def test_cli_refuses_a_bad_grid_before_any_run(tmp_path, capsys):
    assert main(["evaluate", "--seeds", "9-2", "--out", str(tmp_path / "e")]) == 2
    assert "range '9-2' runs backwards" in capsys.readouterr().err
    assert main(["evaluate", "--scenarios", "no-such-scenario", "--seeds", "1", "--out", str(tmp_path)]) == 2
    assert "no such scenario" in capsys.readouterr().err
    assert not (tmp_path / "e").exists() and not (tmp_path / "results.csv").exists()


OBJECTS = [
    {"id": "a", "clutter": False, "height_error_m": 0.02, "triggered": True, "trigger_count": 1,
     "trigger_position_error_m": 0.10, "est_height_sigma_m": 0.0125},
    {"id": "b", "clutter": False, "height_error_m": -0.05, "triggered": True, "trigger_count": 2,
     "trigger_position_error_m": 0.30, "est_height_sigma_m": 0.02},
    {"id": "c", "clutter": False, "height_error_m": None, "triggered": False, "trigger_count": 0,
     "trigger_position_error_m": None},
    {"id": "rock", "clutter": True, "height_error_m": 0.5, "triggered": True, "trigger_count": 1,
     "trigger_position_error_m": 0.2},
]  # fmt: skip


def test_object_figures_aggregate_the_real_objects():
    f = object_figures(OBJECTS)
    # three real objects, two mapped: |0.02| and |-0.05|; the clutter's 0.5 is not a height error
    assert (f["heights.objects"], f["heights.seen"], f["heights.not_seen"]) == (3, 2, 1)
    assert f["heights.mean_abs_error_m"] == pytest.approx(0.035)
    assert f["heights.mean_error_m"] == pytest.approx(-0.015)
    assert f["heights.worst_abs_error_m"] == pytest.approx(0.05) and f["heights.worst_object"] == "b"
    assert f["heights.share_within_2sigma"] == pytest.approx(0.5)  # 0.02 <= 0.025; 0.05 > 0.04
    assert (f["triggers.objects_triggered"], f["triggers.objects_missed"]) == (2, 1)
    assert f["triggers.missed_objects"] == "c" and f["triggers.objects_multiple"] == 1
    assert f["triggers.position_error_mean_m"] == pytest.approx(0.2)
    assert (f["clutter.objects"], f["clutter.triggered"]) == (1, 1)
    # a run without a trigger has no trigger figures (not zeros)
    no_trigger = object_figures([{k: v for k, v in o.items() if "trigger" not in k} for o in OBJECTS])
    assert "triggers.objects_triggered" not in no_trigger and no_trigger["heights.seen"] == 2
    assert object_figures(None) == {}


def test_flatten_summary_keeps_every_figure():
    summary = {
        "scenario": "s",
        "seed": 4,
        "completed": True,
        "services": {"navigation": {"restarts": 0, "shed_frames": 0}},
        "missing_services": {"topside": "not implemented yet,\n issue 8"},
        "navigation": {"final_position_error_m": 0.12, "states": 10},
        "realism": {
            "preset": "harsh",
            "overridden": ["navigation.latency_s"],
            "imaging": {"beam_support": 3},
        },
        "injected_errors": {"tilt_error_deg": -0.5, "lever_arm_error_m": [0.01, -0.02, 0.03]},
        "objects": OBJECTS,
        "height_map_png": "heightmap.png",
        "tracker": {"prediction_rmse_m": {"nav_aided": 0.1, "constant_velocity": None}, "fan_png": "fan.png"},
        "false_triggers": 2,
    }
    row = flatten_summary(summary)
    assert row["services.navigation.restarts"] == 0 and row["navigation.final_position_error_m"] == 0.12
    assert row["missing_services"] == "topside: not implemented yet, issue 8"
    assert row["realism.preset"] == "harsh" and row["realism.overridden"] == "navigation.latency_s"
    assert "realism.imaging.beam_support" not in row
    assert row["injected_errors.tilt_error_deg"] == -0.5
    assert [row[f"injected_errors.lever_arm_error_m.{a}"] for a in "xyz"] == [0.01, -0.02, 0.03]
    assert row["tracker.prediction_rmse_m.nav_aided"] == 0.1
    assert row["tracker.prediction_rmse_m.constant_velocity"] is None
    assert not any(k.endswith("_png") for k in row) and not any(k.startswith("objects") for k in row)
    assert row["heights.worst_object"] == "b" and row["false_triggers"] == 2


def _row(seed, completed=True, **figures):
    return {"run_id": f"x-realistic-s{seed}", "scenario": "x", "realism": "realistic", "seed": seed,
            "completed": completed, "error": "" if completed else "boom", **figures}  # fmt: skip


ROWS = [
    _row(3, **{"heights.worst_abs_error_m": 0.04, "triggers.objects_triggered": 2, "false_triggers": 1,
               "heights.mean_error_m": 0.01, "navigation.final_position_error_m": 0.2}),
    _row(1, **{"heights.worst_abs_error_m": 0.07, "triggers.objects_triggered": 3, "false_triggers": 0,
               "heights.mean_error_m": -0.03, "navigation.final_position_error_m": None}),
    _row(2, **{"heights.worst_abs_error_m": 0.07, "triggers.objects_triggered": 1, "false_triggers": 1,
               "heights.mean_error_m": 0.02, "navigation.final_position_error_m": 0.5}),
    # an incomplete run's figures are not averaged (it is listed as a failure instead)
    _row(9, completed=False, **{"heights.worst_abs_error_m": 9.0, "triggers.objects_triggered": 0,
                                "false_triggers": 99, "navigation.final_position_error_m": 99.0}),
]  # fmt: skip


def test_aggregate_mean_worst_and_its_seed():
    stats = {s.key: s for s in aggregate(ROWS)}
    h = stats["heights.worst_abs_error_m"]
    # 0.04, 0.07, 0.07: mean 0.06; worst 0.07, by seeds 1 and 2: the tie goes to the lowest seed
    assert h.mean == pytest.approx(0.06) and h.worst == 0.07 and h.worst_seed == 1 and h.runs == 3
    t = stats["triggers.objects_triggered"]  # fewest triggered is worst
    assert t.mean == pytest.approx(2.0) and (t.worst, t.worst_seed) == (1, 2)
    f = stats["false_triggers"]  # most false triggers is worst; 1 at seeds 2 and 3
    assert f.mean == pytest.approx(2 / 3) and (f.worst, f.worst_seed) == (1, 2)
    b = stats["heights.mean_error_m"]  # signed: the largest magnitude is worst
    assert b.mean == pytest.approx(0.0) and (b.worst, b.worst_seed) == (-0.03, 1)
    n = stats["navigation.final_position_error_m"]  # seed 1 has none: left out of this figure only
    assert n.runs == 2 and n.mean == pytest.approx(0.35) and (n.worst, n.worst_seed) == (0.5, 2)
    assert "tracker.prediction_rmse_m.nav_aided" not in stats  # no row has it


def test_report_and_csv_round_trip(tmp_path):
    other = [_row(5, **{"false_triggers": 4}) | {"scenario": "y", "realism": "harsh", "run_id": "y-harsh-s5"}]
    rows = ROWS + other
    write_results_csv(tmp_path / "results.csv", rows)
    back = read_results_csv(tmp_path / "results.csv")
    assert [r["seed"] for r in back] == ["3", "1", "2", "9", "5"]
    assert list(back[0])[:6] == ["run_id", "scenario", "realism", "seed", "completed", "error"]
    assert back[1]["navigation.final_position_error_m"] == "" and back[3]["completed"] == "False"
    # the CSV's text gives the same statistics as the numbers it was written from
    assert aggregate(back[:4]) == aggregate(ROWS)
    report = render_evaluation_report(back)
    assert "5 runs (2 scenario x realism groups), 4 completed" in report
    assert "## x, realistic" in report and "## y, harsh" in report
    assert "- seed 9 did not complete: boom" in report
    row = re.search(rf"^\| {re.escape(LABEL['heights.worst_abs_error_m'])} \| (.*) \|$", report, re.M)
    assert row is not None and row.group(1).split(" | ") == ["0.0600", "0.0700", "1", "3"]
    row = re.search(rf"^\| {re.escape(LABEL['triggers.objects_triggered'])} \| (.*) \|$", report, re.M)
    assert row is not None and row.group(1).split(" | ") == ["2.0000", "1", "2", "3"]
    # the overview: the worst of each group with its seed
    overview = "| x | realistic | 4 | 3 | 0.0700 (seed 1) | n/a | 1 (seed 2) | 0.5000 (seed 2) |"
    assert overview in report.splitlines(), report
    assert "| y | harsh | 1 | 1 | n/a | n/a | 4 (seed 5) | n/a |" in report.splitlines()


def test_report_has_the_navigation_consistency_of_the_runs_per_ping_nees(tmp_path):
    """Each completed run left its per-ping NEES (nav_nees.json, as the demo writes it); the group's
    line is the consistency test over them: here seeds 3, 1 and 2 at NEES 2 except ping 1 of seed 1 (no
    valid state: left out) and ping 2, at 20 in every run (above the 3-run band [0.41, 4.82])."""
    import json

    for seed in (3, 1, 2, 9):
        values = [2.0, None if seed == 1 else 2.0, 20.0, 2.0]
        d = tmp_path / "runs" / f"x-realistic-s{seed}"
        d.mkdir(parents=True)
        (d / "nav_nees.json").write_text(json.dumps({"seq": [0, 1, 2, 3], "value": values}))
    report = render_evaluation_report(ROWS, tmp_path)
    line = next(x for x in report.splitlines() if x.startswith("Navigation consistency"))
    assert "over 3 runs" in line and "[0.412, 4.816]" in line  # seed 9 did not complete: not counted
    assert "at 66.7 % of the 3 pings valid in every run (below 0.0 %, above 33.3 %; mean 8.000" in line
    assert "Navigation consistency" not in render_evaluation_report(ROWS)  # no folder: no runs' NEES


def test_closed_loop_runs_fly_the_commands_and_get_the_longer_limit(tmp_path):
    from services.evaluate import EvaluateOptions, RunSpec, _demo_command

    spec = RunSpec("survey", "survey", "realistic", "realistic", 3)
    plain, closed = EvaluateOptions(out=tmp_path), EvaluateOptions(out=tmp_path, closed_loop=True)
    assert "--closed-loop" not in _demo_command(spec, tmp_path, plain)
    cmd = _demo_command(spec, tmp_path, closed)
    assert cmd[-1] == "--closed-loop" and cmd[cmd.index("--timeout") + 1] == "1800.0"
    assert plain.run_timeout_s == 900.0
    assert EvaluateOptions(out=tmp_path, closed_loop=True, timeout_s=60).run_timeout_s == 60.0
    # the closed loop's figures are aggregated like any other (worse: fewer inspected, more false)
    rows = [
        {"seed": s, "completed": True, "inspection.floors.objects_inspected": n,
         "inspection.false_inspections": f}
        for s, n, f in ((1, 3, 5), (2, 6, 0))
    ]  # fmt: skip
    stats = {s.key: s for s in aggregate(rows)}
    assert stats["inspection.floors.objects_inspected"].worst == 3
    assert stats["inspection.false_inspections"].worst_seed == 1
