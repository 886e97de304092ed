"""`flsight evaluate` through the real stack: two seeds of a short scenario at once, one CSV row each, a
report whose mean and worst seed follow from those rows, and each seed another vehicle (other errors)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml

from schemas.codec import decode
from schemas.sonar import SonarFrame
from services.cli import main
from services.demo import DEFAULT_DEPLOY, DemoOptions, run_demo
from services.evaluate import FIGURES, read_results_csv
from services.sensor_bridge.recording import read_recording, recording_metadata
from services.sensor_bridge.sim.loading import _scenario_path
from services.sensor_bridge.sources import SimSource

pytestmark = pytest.mark.integration


@pytest.fixture
def short_scenario(tmp_path):
    """The wave basin cut to 100 frames (5 m) over one basket."""
    data = yaml.safe_load(_scenario_path("wave-basin").read_text())
    data.update(name="short-basin", frames=100)
    data["trajectory"]["waypoints"] = [[0.0, 0.0], [5.0, 0.0]]
    data["objects"] = [dict(data["objects"][0], position=[4.0, 0.0])]
    path = tmp_path / "short-basin.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _section(report: str, title: str) -> str:
    start = report.index(f"## {title}\n")
    end = report.find("\n## ", start + 1)
    return report[start : None if end < 0 else end]


def test_two_seeds_in_parallel_give_rows_a_report_and_other_vehicles(tmp_path, short_scenario, capsys):
    out = tmp_path / "eval"
    argv = ["evaluate", "--scenarios", str(short_scenario), "--seeds", "3,5", "--realism", "realistic"]
    rc = main([*argv, "--jobs", "2", "--timeout", "240", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "[2/2] short-basin-realistic-s" in err and "2/2 runs completed" in err

    rows = read_results_csv(out / "results.csv")
    assert sorted(r["seed"] for r in rows) == ["3", "5"]
    for r in rows:
        assert r["completed"] == "True" and r["error"] == "" and r["frames"] == "100", r
        assert r["scenario"] == "short-basin" and r["realism"] == "realistic" == r["realism.preset"]
        run = out / "runs" / f"short-basin-realistic-s{r['seed']}"
        summary = json.loads((run / "summary.json").read_text())
        assert summary["seed"] == int(r["seed"]) and summary["realism"]["preset"] == "realistic"
        # nothing shared between the runs: each has its own databases and navigation state
        assert all((run / f).exists() for f in ("map.sqlite", "triggers.sqlite", "nav.sqlite", "report.md"))
        assert "## Realism: realistic" in (run / "report.md").read_text()
        # the row is the summary's figures
        assert (
            float(r["navigation.final_position_error_m"]) == summary["navigation"]["final_position_error_m"]
        )
        assert float(r["injected_errors.tilt_error_deg"]) == summary["injected_errors"]["tilt_error_deg"]
        assert int(r["heights.objects"]) == 1 and r["heights.worst_object"] == "basket-1"
        assert abs(float(r["heights.worst_abs_error_m"])) == pytest.approx(
            abs(summary["objects"][0]["height_error_m"])
        )

    # two seeds, two vehicles: every drawn error differs
    a, b = rows
    for key in ("heading_bias_deg", "tilt_error_deg", "sound_speed_error_percent", "lever_arm_error_m.x"):
        assert a[f"injected_errors.{key}"] != b[f"injected_errors.{key}"], key

    # the report's table: mean and worst seed worked out here from the CSV rows
    table = _section((out / "report.md").read_text(), "short-basin, realistic")
    checked = 0
    for key, label, worse in FIGURES:
        vals = [(int(r["seed"]), float(r[key])) for r in rows if r.get(key, "") != ""]
        if not vals:
            continue
        pick = {"max": lambda v: v, "min": lambda v: -v, "abs": abs}[worse]
        best = max(pick(v) for _, v in vals)
        worst_seed = min(s for s, v in vals if pick(v) == best)
        worst = dict(vals)[worst_seed]
        mean = sum(v for _, v in vals) / len(vals)
        m = re.search(rf"^\| {re.escape(label)} \| ([^|]+) \| ([^|]+) \| (\d+) \| (\d+) \|$", table, re.M)
        assert m is not None, (label, table)
        assert float(m.group(1)) == pytest.approx(mean, abs=6e-5), label
        assert float(m.group(2)) == pytest.approx(worst, abs=6e-5), label
        assert (int(m.group(3)), int(m.group(4))) == (worst_seed, len(vals)), label
        checked += 1
    assert checked >= 12  # heights, triggers, tracker, navigation all in the table


def test_a_run_that_fails_is_a_row_not_a_crash(tmp_path, short_scenario, capsys):
    """A deploy file the demo refuses: every run fails before anything starts; each is a row with its
    error, the report lists them, and the evaluation exits non-zero."""
    bad = tmp_path / "vehicle.yaml"
    lever = "        dvl_lever_arm_m: [0.0, 0.0, 0.0]\n"
    bad.write_text(DEFAULT_DEPLOY.read_text().replace(lever, "        dvl_lever_arm_m: somewhere\n"))
    out = tmp_path / "eval"
    argv = ["evaluate", "--scenarios", str(short_scenario), "--seeds", "1-2", "--deploy", str(bad)]
    assert main([*argv, "--jobs", "2", "--out", str(out)]) == 1
    assert "0/2 runs completed" in capsys.readouterr().err
    rows = read_results_csv(out / "results.csv")
    assert [r["seed"] for r in rows] == ["1", "2"]  # the grid's order, whichever finished first
    for r in rows:
        assert r["completed"] == "False" and "dvl_lever_arm_m" in r["error"], r
        # no --realism: the scenario's own, realistic by default
        assert r["run_id"] == f"short-basin-realistic-s{r['seed']}"
    report = (out / "report.md").read_text()
    assert "- seed 1 did not complete: no summary (exit 2)" in report
    assert "No figures: no run completed." in report


def test_the_demo_scores_the_world_the_bridge_simulated(tmp_path, short_scenario):
    """``realism`` reaches the bridge: a scenario that asks for harsh, run as ideal, puts on the bus the
    frames of the ideal world (those a SimSource of that world makes, byte for byte), and the report
    names the preset and this seed's injected errors (all zero in the ideal world)."""
    data = yaml.safe_load(short_scenario.read_text())
    data.update(frames=30, realism="harsh")
    path = tmp_path / "harsh-basin.yaml"
    path.write_text(yaml.safe_dump(data))
    run = tmp_path / "run.mcap"
    s = run_demo(DemoOptions(scenario=str(path), seed=4, realism="ideal", out=tmp_path / "d", record=run,
                             quiet=True, timeout_s=240))  # fmt: skip
    assert s["completed"] and s["realism"]["preset"] == "ideal"
    assert all(v in (0.0, [0.0, 0.0, 0.0]) for v in s["injected_errors"].values()), s["injected_errors"]
    assert recording_metadata(run)["realism"] == "ideal"
    report = (tmp_path / "d" / "report.md").read_text()
    assert "## Realism: ideal" in report and "| tilt_error_deg | 0 |" in report

    def frames(source: SimSource, n: int) -> list[bytes]:
        out = []
        for topic, msg in source.messages():
            if topic == "sonar/frame":
                out.append(np.asarray(msg.image).tobytes())
                if len(out) == n:
                    return out
        return out

    on_bus = [
        np.asarray(decode(m.payload, SonarFrame, m.key).image).tobytes()
        for m in read_recording(run)
        if m.key.endswith("sonar/frame")
    ][:3]
    assert on_bus == frames(SimSource(str(path), 4, "ideal"), 3)
    assert on_bus != frames(SimSource(str(path), 4, None), 3)  # the scenario's own world: harsh
