"""Issue 19 over real processes: the simulated vehicle flies the trigger's commands (`flsight demo
--closed-loop`): every service its own process over Zenoh, the bridge's vehicle taking cmd/approach.

The world: the first 50 s of a straight line north at 1 m/s and 3 m altitude (DIDSON, tilt 25°, 1-11 m,
10 pings/s, 500 pings), realistic preset, camera visibility 2.5 m (about the survey altitude less the
objects' heights: from the line the camera sees at most the middle of their tops), two objects near
the line: a 0.5 m box and a 0.6 m cylinder.

Checked against the simulator's truth (the demo replays the commands the bridge flew):
- each object is approached, inspected to the coverage target by navigation's estimate, and the true
  camera coverage of its footprint is at least 90 % (issue 19's floor);
- the vehicle really went down (below the survey altitude by more than the 0.5 m the trigger allows,
  on its way to the inspection altitude: the camera sees the object before it gets there), never below
  its minimum altitude, and cleared every object's top;
- it is back on its survey line within 5 m (the truth, when the trigger said so), and no command came
  after the simulation had passed its time.
Not asserted here: that no inspection was of nothing. In this realistic world the map sometimes raises
a false trigger just over the 0.2 m threshold (0.206 m in one CI run, after the close looks), which is
issue 15's realistic height bias; when the trigger's wall-clock looks fall makes it come or not. The
floor "no false inspection" is issue 19's, scored by ``flsight evaluate --closed-loop`` and not met on
the realistic survey; here a false one is printed and must be what the summary counts.
With an operator in the loop (``require_acknowledge``; this test publishes on cmd/operator while the run
goes on) who vetoes the first trigger as its approach starts: it returns at once (reason veto), the
vehicle is back on its line, and the trigger queued behind it is still served.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from schemas.codec import encode, encoding_of
from schemas.trigger import OperatorCommand
from services.demo import DemoOptions, run_demo

pytestmark = [pytest.mark.integration]
DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "vehicle.yaml"

SCENARIO = {
    "name": "inspect-pass",
    "description": "A straight pass over two objects for the closed loop",
    "seed": 5,
    "realism": "realistic",
    "sonar": {"profile": "didson", "tilt_deg": 25, "range_min_m": 1.0, "range_max_m": 11.0},
    "frame_rate_hz": 10,
    "frames": 500,
    "trajectory": {"speed_mps": 1.0, "altitude_m": 3.0, "waypoints": [[0.0, 0.0], [90.0, 0.0]]},
    "seafloor": {"depth_m": 15.0, "slope": [0.005, 0.0], "material": "sand"},
    "objects": [
        {"id": "box", "shape": "box", "position": [15.0, 0.3], "size": [1.0, 0.6, 0.5], "yaw_deg": 15},
        {"id": "drum", "shape": "cylinder", "position": [40.0, -0.4], "radius_m": 0.4, "height_m": 0.6},
    ],
}


def _scenario(tmp_path, objects=None):
    path = tmp_path / "inspect-pass.yaml"
    sc = dict(SCENARIO)
    if objects is not None:
        sc["objects"] = objects
    path.write_text(yaml.safe_dump(sc, sort_keys=False))
    return path


@pytest.mark.timeout(900)
def test_the_vehicle_approaches_inspects_and_returns(tmp_path):
    summary = run_demo(
        DemoOptions(
            scenario=str(_scenario(tmp_path)), out=tmp_path / "out", quiet=True, closed_loop=True, frames=500
        )
    )
    assert summary["completed"], summary.get("stopped")
    i = summary["inspection"]
    rows = {e["object_id"]: e for e in i["triggers"]}
    print({k: {f: e.get(f) for f in ("approach_s", "inspected_s", "camera_coverage", "return_distance_m",
                                     "height_before_m", "height_after_m", "true_height_m")}
           for k, e in rows.items()}, i["mission"])  # fmt: skip
    false = [e for e in i["triggers"] if e["object_id"] is None]
    rows = {k: e for k, e in rows.items() if k is not None}
    assert set(rows) == {"box", "drum"}
    assert i["false_inspections"] == len(false)
    for e in false:
        print("false trigger served:", e)
    for oid, e in rows.items():
        assert e["end"] == "inspected", (oid, e)
        assert e["arrived_s"] >= e["approach_s"] >= e["detected_s"]
        assert e["camera_coverage"] >= 0.9, (oid, e["camera_coverage"])
        assert e["back_on_line_s"] is not None and e["return_distance_m"] <= 5.0, (oid, e)
    m = i["mission"]
    # the floors' figures agree with the rows (both objects are taller than 0.2 m)
    f = i["floors"]
    assert f["objects"] == 2 and f["objects_inspected"] == 2
    assert f["worst_object_coverage"] == min(e["camera_coverage"] for e in rows.values())
    returns = [e["return_distance_m"] for e in i["triggers"] if e.get("return_distance_m") is not None]
    assert f["worst_return_distance_m"] == max(returns)
    worse = sum(e["height_error_after_m"] > e["height_error_before_m"] + 1e-9 for e in rows.values())
    assert f["heights_worse_after"] == worse
    assert m["commands_late"] == 0 and m["commands_flown"] >= 6
    # it went down towards the inspection altitude, and the camera imaged the object on the way: from 2 m
    # above a 0.5 m top the slant range is within the 2.5 m visibility, from the survey's 3 m it is not
    assert m["min_altitude_limit_m"] <= m["min_altitude_m"] < 2.5
    assert m["min_clearance_over_objects_m"] > 0.3
    assert (tmp_path / "out" / "flown.jsonl").exists()
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Approach and inspect (closed loop)" in report and "| trg-0001 | box |" in report
    # navigation answered every ping of the flown mission
    assert summary["navigation"]["states"] == 500


@pytest.mark.slow  # 85 s each on 2 cores: the CI's slow suite
@pytest.mark.timeout(900)
@pytest.mark.parametrize("while_awaiting", ["survey", "loiter"])
def test_a_veto_mid_approach_returns_the_vehicle_and_keeps_the_queue(tmp_path, while_awaiting):
    """With ``require_acknowledge`` the operator (this test, on cmd/operator) acknowledges the first
    trigger, vetoes it as soon as its approach starts, and only then acknowledges the others (each waits
    in the queue, unserved, until then): the vehicle goes back to its line and the others are served.
    ``loiter``: while the first waits for its acknowledgement the vehicle holds, circling at survey
    altitude, and the approach starts from the hold."""
    deploy = yaml.safe_load(DEPLOY.read_text())
    scenario = deploy["services"]["detection_trigger"]["settings"].setdefault("scenario", {})
    scenario["require_acknowledge"] = True
    scenario["while_awaiting"] = while_awaiting
    deploy_path = tmp_path / "vehicle.yaml"
    deploy_path.write_text(yaml.safe_dump(deploy, sort_keys=False))
    acted: dict[str, str] = {}

    def operator(watch):
        with watch.lock:
            raised = [m.trigger_id for m in watch.triggers if m.revision == 0]
            approaching = [m.trigger_id for m in watch.states if m.state == "APPROACH"]
            nav = max(watch.nav.values(), key=lambda m: m.header.stamp_ns, default=None)
        if nav is None or not raised:
            return

        def send(action, tid):
            cmd = OperatorCommand.build(nav.header.stamp_ns, len(acted), "topside", action=action,
                                        trigger_id=tid, operator="operator")  # fmt: skip
            watch.session.put(watch.keys.cmd_operator, encode(cmd), encoding=encoding_of(OperatorCommand))
            acted[tid] = action

        first = raised[0]
        if first not in acted:
            send("acknowledge", first)
        elif acted[first] == "acknowledge" and first in approaching:
            send("veto", first)
        elif acted[first] == "veto":
            for tid in raised[1:]:
                if tid not in acted:
                    send("acknowledge", tid)

    summary = run_demo(
        DemoOptions(
            scenario=str(_scenario(tmp_path)), out=tmp_path / "out", quiet=True, closed_loop=True,
            frames=500, on_tick=operator, deploy=deploy_path,
        )
    )  # fmt: skip
    assert summary["completed"], summary.get("stopped")
    print(acted, summary["inspection"]["triggers"])
    rows = {e["trigger_id"]: e for e in summary["inspection"]["triggers"]}
    vetoed = [t for t, a in acted.items() if a == "veto"]
    assert len(vetoed) == 1, acted
    first = rows[vetoed[0]]
    assert first["end"] == "veto" and first.get("inspected_s") is None
    assert first["back_on_line_s"] is not None and first["return_distance_m"] <= 5.0
    # the others on real objects (a false one may come at the end: see the module docstring)
    others = [e for tid, e in rows.items() if tid != vetoed[0] and e["object_id"] is not None]
    assert others, "no other trigger was served after the veto"
    assert all(e["approach_s"] > first["end_s"] and e["end"] == "inspected" for e in others), others
    assert {e["object_id"] for e in rows.values()} - {None} == {"box", "drum"}
    flown = [json.loads(x) for x in (tmp_path / "out" / "flown.jsonl").read_text().splitlines()]
    assert [r["fly"]["kind"] for r in flown if r["fly"]["trigger_id"] == vetoed[0]][-1] == "resume_survey"
    holds = [r for r in flown if r["fly"]["kind"] == "hold"]
    if while_awaiting == "survey":
        assert not holds
    else:  # the first trigger's wait was a hold at survey altitude, before its approach
        assert holds and holds[0]["fly"]["trigger_id"] == vetoed[0] and holds[0]["fly"]["altitude_m"] == 3.0
        # flown in that order (an acknowledgement within the 2 s command delay makes both due at one event)
        fly = [r["fly"] for r in flown]
        k_goto = next(k for k, f in enumerate(fly) if f["kind"] == "goto" and f["trigger_id"] == vetoed[0])
        assert k_goto > flown.index(holds[0]) and flown[k_goto]["t_s"] >= holds[0]["t_s"]
