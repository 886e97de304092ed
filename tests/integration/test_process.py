"""``flsight process``: recordings through the real stack (every service its own process over loopback
Zenoh), into a map, triggers and a report; damaged and foreign files get a one-line reason and an exit
code of their own."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from services import exit_codes
from services.demo import DemoOptions, run_demo
from services.sensor_bridge.sim.loading import _scenario_path
from tests.real_data import real_file

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
ARIS_FRAME = 1024 + 48 * 2000  # sample.aris: a 1024-byte frame header, then 48 beams x 2000 samples


def _process(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    t0 = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "services.cli", "process", *args],
        cwd=REPO, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip
    print(f"flsight process {' '.join(args)}: exit {result.returncode} in {time.monotonic() - t0:.1f} s")
    return result


def test_a_demo_recording_maps_as_the_live_demo_did(tmp_path):
    data = yaml.safe_load(_scenario_path("wave-basin").read_text())
    data["frames"] = 80
    scenario = tmp_path / "short-basin.yaml"
    scenario.write_text(yaml.safe_dump(data))
    run = tmp_path / "run.mcap"
    live = run_demo(DemoOptions(scenario=str(scenario), out=tmp_path / "live", record=run, quiet=True))
    assert live["completed"] and live["mapper"]["points"] > 0

    out = tmp_path / "processed"
    result = _process(str(run), "--out", str(out), "--quiet")
    assert result.returncode == exit_codes.OK, result.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["completed"] and s["frames"] == 80 and s["frames_published"] == 80
    assert s["sources"][0]["format"] == "mcap" and s["sources"][0]["messages"]["nav/dvl"] > 0
    # the same sensor messages through the same lockstep stack: the same map, point for point
    assert s["mapper"]["points"] == live["mapper"]["points"]
    assert s["navigation"]["valid_states"] == live["navigation"]["valid_states"] == 80
    # the trigger looks at the map every 0.5 s of wall clock, so which lines a revision saw depends on
    # the run's speed (and its down on the vehicle's depth then); the objects and where they end are not
    live_last = {t["trigger_id"]: t for t in json.loads((tmp_path / "live" / "triggers.json").read_text())}
    mine = json.loads((out / "triggers.json").read_text())
    my_last = {t["trigger_id"]: t for t in mine}
    assert my_last.keys() == live_last.keys() and my_last
    for tid, t in my_last.items():
        d = np.hypot(*(np.subtract(t["position_ned_m"][:2], live_last[tid]["position_ned_m"][:2])))
        assert d <= 0.05, f"{tid}: {t['position_ned_m']} against {live_last[tid]['position_ned_m']}"
    assert s["triggers"]["raised"] == len({t["trigger_id"] for t in mine})
    for name in ("map.las", "map.ply", "grid.csv", "grid_sigma.csv", "heightmap.png"):
        assert (out / "export" / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "run completed" in report and "![height map](export/heightmap.png)" in report
    assert (out / "fan.png").stat().st_size > 0
    # a DVL dive has no position fix: local metres, and `map export --origin` places the same map
    assert s["origin"] is None and not (out / "export" / "map.tif").exists()
    geo = tmp_path / "geo"
    placed = subprocess.run(
        [sys.executable, "-m", "services.cli", "map", "export", "--db", str(out / "map.sqlite"),
         "--out", str(geo), "--origin", "43.6,-7.25"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert placed.returncode == exit_codes.OK, placed.stderr
    import laspy
    import rasterio

    las = laspy.read(geo / "map.las")
    assert las.header.parse_crs().to_epsg() == 32629  # UTM 29 N holds 7.25 W
    sig = np.asarray(las.height_sigma)  # each point's height σ came through the bus and the store
    assert np.isfinite(sig).all() and 0.001 < float(np.median(sig)) < 0.5
    with rasterio.open(geo / "map.tif") as tif:
        assert tif.count == 4 and tif.crs is not None
        assert tif.descriptions[3] == "top_sigma_m" and np.isfinite(tif.read(4)).any()


def test_damaged_and_whole_files_run_as_dives_at_once_and_the_damage_is_named(tmp_path):
    sample = real_file("soundmetrics-aris-file-sdk", "sample.aris")
    whole = tmp_path / "whole.aris"
    whole.write_bytes(sample.read_bytes())
    cut = tmp_path / "cut.aris"
    cut_at = 1024 + 3 * ARIS_FRAME + 500  # inside frame 4's header
    cut.write_bytes(sample.read_bytes()[:cut_at])
    out = tmp_path / "out"
    result = _process(str(whole), str(cut), "--out", str(out), "--jobs", "2", "--quiet")
    assert result.returncode == exit_codes.BAD_INPUT, result.stderr
    assert "Traceback" not in result.stderr
    damage = [line for line in result.stderr.splitlines() if "cut.aris" in line and "byte" in line]
    assert damage and str(1024 + 3 * ARIS_FRAME) in damage[0], result.stderr
    dives = json.loads((out / "dives.json").read_text())
    assert sorted(d["dive"] for d in dives) == ["cut", "whole"]
    s_whole = json.loads((out / "whole" / "summary.json").read_text())
    s_cut = json.loads((out / "cut" / "summary.json").read_text())
    assert s_whole["frames"] == s_whole["frames_published"] == 6 and s_whole["sources"][0]["error"] is None
    # what was whole went through the stack; the summary says where the file broke
    assert s_cut["frames"] == s_cut["frames_published"] == 3
    assert "byte" in s_cut["sources"][0]["error"] and not s_cut["completed"]
    # sample.aris carries no navigation a map could stand on: the report says why there is no map
    assert s_whole["mapper"]["points"] == 0
    assert "no_dvl" in s_whole["mapper"]["why_empty"] or "nav" in s_whole["mapper"]["why_empty"]
    assert "**No map:**" in (out / "whole" / "report.md").read_text()


def test_a_file_that_is_no_recording_is_refused_before_anything_runs(tmp_path):
    notes = tmp_path / "notes.aris"
    notes.write_text("this is not a sonar recording\n")
    out = tmp_path / "out"
    result = _process(str(notes), "--out", str(out))
    assert result.returncode == exit_codes.BAD_INPUT
    assert "notes.aris" in result.stderr and "Traceback" not in result.stderr
    assert not out.exists()
    missing = _process(str(tmp_path / "nowhere.aris"), "--out", str(out))
    assert missing.returncode == exit_codes.BAD_INPUT and "no such file" in missing.stderr
