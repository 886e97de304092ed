"""The approach-and-inspect state machine (issue 7, paper 001 Fig. 1(b)), driven by time and position only."""

from __future__ import annotations

import numpy as np
import pytest

from services.detection_trigger.objects import ObjectTracker, TriggerEvent
from services.detection_trigger.scenario import (
    ScenarioConfig,
    ScenarioError,
    ScenarioMachine,
    UnauthorisedOperatorError,
    UnknownTriggerError,
)
from tests.unit.test_trigger_objects import REEF, make_map

S = 1_000_000_000  # ns per s


def _trigger(k: int, north: float, east: float, down: float = 18.0, revision: int = 0) -> TriggerEvent:
    return TriggerEvent(
        trigger_id=f"trg-{k:04d}",
        object_id=f"trg-obj-{k:04d}",
        revision=revision,
        is_new=revision == 0,
        stamp_ns=k * S,
        first_stamp_ns=k * S,
        position_ned=np.array([north, east, down]),
        position_sigma_m=0.05,
        footprint_m=np.array([1.0, 1.0]),
        bbox_ne=np.array([north - 0.5, north + 0.5, east - 0.5, east + 0.5]),
        height_m=0.5,
        height_sigma_m=0.02,
        support_scanlines=4,
        n_cells=80,
    )


def _t(out):
    return [(t.state, t.previous, t.trigger_id, t.reason) for t in out.transitions]


CFG = ScenarioConfig(
    inspection_altitude_m=1.5,
    survey_altitude_m=3.0,
    approach_timeout_s=60,
    arrival_radius_m=1.0,
    inspect_until="duration",
    inspection_clearance_m=0.75,
    inspect_duration_s=10,
    return_radius_m=2.0,
    return_timeout_s=90,
    operators=["alice"],
)


def test_a_full_cycle_by_vehicle_position():
    m = ScenarioMachine(CFG)
    assert m.step(0, [0.0, 0.0, 15.0], altitude_m=3.0, survey_line=2).transitions == []
    out = m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    assert _t(out) == [("APPROACH", "SEARCH", "trg-0001", "trigger")]
    (goto,) = out.commands
    assert goto.command == "goto" and goto.trigger_id == "trg-0001"
    np.testing.assert_allclose(goto.waypoint_ned, [12.0, 0.3, 18.0 - 1.5])
    assert goto.altitude_m == 1.5 and goto.timeout_s == 60
    assert m.step(5 * S, [8.0, 0.3, 16.0]).transitions == []  # still 4 m away
    out = m.step(9 * S, [11.4, 0.6, 16.4])
    assert _t(out) == [("INSPECT", "APPROACH", "trg-0001", "arrived")]
    assert out.commands[0].command == "inspect" and out.commands[0].timeout_s == 10
    assert m.step(18 * S, [12.0, 0.3, 16.5]).transitions == []
    out = m.step(19 * S, [12.0, 0.3, 16.5])
    assert _t(out) == [("RETURN", "INSPECT", "trg-0001", "inspected")]
    (resume,) = out.commands
    assert resume.command == "resume_survey" and resume.altitude_m == 3.0 and resume.survey_line == 2
    np.testing.assert_allclose(resume.waypoint_ned, [0.0, 0.0, 15.0])  # where the survey was left
    assert m.step(30 * S, [6.0, 0.0, 15.0], altitude_m=3.0).transitions == []  # not back yet
    assert m.step(40 * S, [1.0, 0.5, 15.0], altitude_m=1.8).transitions == []  # back, but too low
    out = m.step(45 * S, [1.0, 0.5, 15.0], altitude_m=2.9)
    assert _t(out) == [("SEARCH", "RETURN", "trg-0001", "resumed")]
    assert m.state == "SEARCH" and m.active_trigger_id is None and m.status("trg-0001") == "inspected"


def test_approach_timeout_returns_with_reason_timeout_and_return_times_out_too():
    m = ScenarioMachine(CFG)
    m.step(0, [0.0, 0.0, 15.0])
    m.on_trigger(_trigger(1, 20.0, 5.0), 0)
    assert m.step(59 * S, [0.0, 0.0, 15.0]).transitions == []
    out = m.step(60 * S, [0.0, 0.0, 15.0] + np.array([30.0, 30.0, 0.0]))
    assert _t(out) == [("RETURN", "APPROACH", "trg-0001", "timeout")]
    assert m.status("trg-0001") == "timeout"
    out = m.step(150 * S, [30.0, 30.0, 15.0])
    assert _t(out) == [("SEARCH", "RETURN", "trg-0001", "return_timeout")]


def test_in_simulation_time_alone_drives_it_and_the_queue_is_served_in_order():
    cfg = CFG.model_copy(update={"return_mode": "immediate"})
    m = ScenarioMachine(cfg)
    still = [0.0, 0.0, 15.0]  # the simulated vehicle does not fly the approach
    m.step(0, still)
    served = []
    out = m.on_trigger(_trigger(1, 10.0, 0.0), 0)
    served += [t.trigger_id for t in out.transitions if t.state == "APPROACH"]
    for k in (2, 3):
        assert m.on_trigger(_trigger(k, 10.0 + 5 * k, 0.0), k * S).transitions == []  # busy: queued
    assert m.on_trigger(_trigger(2, 99.0, 0.0), 4 * S).transitions == []  # republished duplicate: ignored
    assert m.queue == ("trg-0002", "trg-0003")
    reasons = []
    for t_s in range(0, 400, 5):
        out = m.step(t_s * S, still)
        served += [t.trigger_id for t in out.transitions if t.state == "APPROACH"]
        reasons += [t.reason for t in out.transitions]
    assert served == ["trg-0001", "trg-0002", "trg-0003"]
    assert reasons.count("timeout") == 3 and reasons.count("simulation") == 3
    assert m.state == "SEARCH" and m.queue == ()


def test_operator_veto_acknowledge_and_abort():
    m = ScenarioMachine(CFG)
    m.step(0, [0.0, 0.0, 15.0])
    for k in (1, 2, 3):
        m.on_trigger(_trigger(k, 10.0 * k, 0.0), 0)
    assert m.active_trigger_id == "trg-0001" and m.queue == ("trg-0002", "trg-0003")
    with pytest.raises(UnauthorisedOperatorError, match="mallory"):
        m.operator("veto", "trg-0001", "mallory", 1 * S)
    assert m.rejected_commands == 1 and m.state == "APPROACH"
    with pytest.raises(UnknownTriggerError):
        m.operator("veto", "trg-0042", "alice", 1 * S)
    with pytest.raises(ScenarioError, match="unknown operator action"):
        m.operator("launch", "trg-0001", "alice", 1 * S)
    assert m.rejected_commands == 3
    assert m.operator("acknowledge", "trg-0003", "alice", 1 * S).transitions == []
    assert m.operator("veto", "trg-0002", "alice", 2 * S).transitions == []  # queued: removed
    assert m.queue == ("trg-0003",) and m.status("trg-0002") == "vetoed"
    out = m.operator("veto", "trg-0001", "alice", 3 * S)  # active: back to the survey
    assert _t(out) == [("RETURN", "APPROACH", "trg-0001", "veto")]
    assert out.commands[0].command == "resume_survey"
    out = m.step(4 * S, [0.5, 0.0, 15.0])  # back on the line: the next one starts
    assert _t(out) == [
        ("SEARCH", "RETURN", "trg-0001", "resumed"),
        ("APPROACH", "SEARCH", "trg-0003", "trigger"),
    ]
    out = m.operator("abort", None, "alice", 5 * S)
    assert _t(out) == [("RETURN", "APPROACH", "trg-0003", "abort")]
    assert m.status("trg-0003") == "aborted"
    assert m.operator("abort", None, "alice", 6 * S).transitions == []  # nothing to abort


def test_with_require_acknowledge_a_trigger_waits_for_the_operator():
    m = ScenarioMachine(CFG.model_copy(update={"require_acknowledge": True}))
    m.step(0, [0.0, 0.0, 15.0])
    assert m.on_trigger(_trigger(1, 10.0, 0.0), 0).transitions == []
    assert m.step(1 * S, [0.0, 0.0, 15.0]).transitions == []
    out = m.operator("acknowledge", "trg-0001", "alice", 2 * S)
    assert _t(out) == [("APPROACH", "SEARCH", "trg-0001", "trigger")]


def test_a_revision_moves_the_waypoint_only_when_the_object_moved():
    m = ScenarioMachine(CFG)
    m.step(0, [0.0, 0.0, 15.0])
    m.on_trigger(_trigger(1, 10.0, 0.0), 0)
    assert m.on_trigger(_trigger(1, 10.1, 0.0, revision=1), 1 * S).commands == []
    out = m.on_trigger(_trigger(1, 11.0, 0.0, revision=2), 10 * S)
    (goto,) = out.commands
    assert out.transitions == [] and goto.command == "goto"
    np.testing.assert_allclose(goto.waypoint_ned[:2], [11.0, 0.0])
    assert goto.timeout_s == pytest.approx(50.0)
    assert m.on_trigger(_trigger(7, 1.0, 1.0, revision=3), 11 * S).commands == []  # unknown: ignored
    assert m.ignored_revisions == 1


def test_the_waypoint_down_falls_back_to_the_vehicle_depth():
    m = ScenarioMachine(CFG)
    m.step(0, [0.0, 0.0, 14.0])
    goto = m.on_trigger(_trigger(1, 10.0, 0.0, down=np.nan), 0).commands[0]
    np.testing.assert_allclose(goto.waypoint_ned, [10.0, 0.0, 14.0])


def test_map_triggers_drive_the_machine_and_each_object_is_inspected_once():
    cfg = CFG.model_copy(update={"return_mode": "immediate", "approach_timeout_s": 5.0})
    tracker, m = ObjectTracker(), ScenarioMachine(cfg)
    approached = []
    for k in range(6):  # map updates every 10 s along a leg; the machine steps every second
        cells, *_ = make_map(REEF, seed=70 + k, observed_north_max=8.0 + 5 * k)
        now = k * 10 * S
        pos = np.array([5.0 * k, 0.0, 15.0])
        for ev in tracker.update(cells, pos, now, altitude_m=3.0):
            out = m.on_trigger(ev, now)
            approached += [t.trigger_id for t in out.transitions if t.state == "APPROACH"]
        for s in range(10):
            out = m.step(now + s * S, pos)
            approached += [t.trigger_id for t in out.transitions if t.state == "APPROACH"]
    assert len(approached) == len(REEF) == len(set(approached))


def test_who_decided_and_acknowledgement_are_kept_per_trigger():
    m = ScenarioMachine(CFG.model_copy(update={"require_acknowledge": True}))
    m.step(0, np.array([0.0, 0.0, 15.0]), 3.0)
    m.on_trigger(_trigger(1, 10.0, 0.0), 1 * S)
    m.on_trigger(_trigger(2, 20.0, 0.0), 2 * S)
    assert m.trigger_ids == ("trg-0001", "trg-0002")
    assert not m.acknowledged("trg-0001") and m.decided_by("trg-0001") is None
    m.operator("acknowledge", "trg-0001", "alice", 3 * S)
    m.operator("veto", "trg-0002", "alice", 4 * S)
    assert m.acknowledged("trg-0001") and m.decided_by("trg-0001") == "alice"
    assert m.status("trg-0001") == "active" and m.status("trg-0002") == "vetoed"
    assert m.decided_by("trg-0002") == "alice" and not m.acknowledged("trg-0002")


def test_restore_serves_queued_and_interrupted_triggers_and_not_ended_ones():
    events = [_trigger(k, 10.0 * k, 0.0) for k in (1, 2, 3, 4)]
    saved = {
        "trg-0001": ("inspected", True, "alice"),
        "trg-0002": ("queued", False, None),
        "trg-0003": ("active", False, None),  # its approach was under way when the service stopped
    }  # trg-0004: stored, but the machine never heard of it before the stop
    m = ScenarioMachine(CFG)
    m.restore(events, saved)
    assert m.queue == ("trg-0003", "trg-0002", "trg-0004")
    assert (
        m.status("trg-0001") == "inspected"
        and m.acknowledged("trg-0001")
        and m.decided_by("trg-0001") == "alice"
    )
    out = m.step(5 * S, np.array([0.0, 0.0, 15.0]), 3.0)
    assert _t(out) == [("APPROACH", "SEARCH", "trg-0003", "trigger")]  # the interrupted one first
    with pytest.raises(ScenarioError):
        m.restore(events, saved)  # only a fresh machine
    with pytest.raises(ScenarioError):
        ScenarioMachine(CFG).restore(events[:1], {"trg-0001": ("lost", False, None)})


def _pass(m, t0_s, north0, north1, east=0.3, altitude=1.5, yaw=0.0, rate_hz=10.0, speed=1.0):
    """Fly the vehicle from north0 to north1 along east at altitude, stepping the machine; returns outputs."""
    out, t, n = [], t0_s, north0
    step = speed / rate_hz
    sign = 1.0 if north1 >= north0 else -1.0
    while sign * (north1 - n) > 0:
        out.append(m.step(int(t * S), np.array([n, east, 16.5]), altitude, yaw_rad=yaw))
        n += sign * step
        t += 1.0 / rate_hz
    return out, t


def test_coverage_ends_the_inspection_once_the_camera_imaged_the_footprint():
    cfg = CFG.model_copy(
        update={"inspect_until": "coverage", "coverage_target": 0.95, "coverage_margin_m": 0.0}
    )
    m = ScenarioMachine(cfg)
    m.step(0, np.array([0.0, 0.3, 15.0]), 3.0)
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    outs, _ = _pass(m, 1.0, 0.0, 20.0)
    trans = [t for o in outs for t in o.transitions]
    cmds = [c for o in outs for c in o.commands]
    assert [(t.state, t.reason) for t in trans] == [("INSPECT", "arrived"), ("RETURN", "inspected")]
    assert cmds[0].command == "inspect" and np.allclose(cmds[0].extent_ne, [1.0, 1.0])
    # the camera's swath at 1.5 - 0.5 m above the top is 1.15 m: the box, 1 m + 2 x 2σ (0.1 m) wide, is
    # covered by a track over its centre
    assert m.coverage_of["trg-0001"] >= 0.95
    # it returned when the box's far edge came into the footprint, not at the end of the pass
    assert trans[1].stamp_ns < (1.0 + 12.5 / 1.0) * S


def test_a_pass_beside_the_area_is_flown_again_then_given_up():
    cfg = CFG.model_copy(
        update={"inspect_until": "coverage", "max_inspect_passes": 2, "reinspect_distance_m": 5.0}
    )
    m = ScenarioMachine(cfg)
    m.step(0, np.array([0.0, 0.3, 15.0]), 3.0)
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    # the vehicle's track passes 0.9 m beside the box's centre: within the arrival radius, outside the swath
    outs, t = _pass(m, 1.0, 0.0, 22.0, east=1.2)
    outs2, t = _pass(m, t, 22.0, -5.0, east=1.2, yaw=np.pi)
    cmds = [c.command for o in outs + outs2 for c in o.commands]
    trans = [(x.state, x.reason) for o in outs + outs2 for x in o.transitions]
    assert cmds == ["inspect", "inspect", "resume_survey"]
    assert trans == [("INSPECT", "arrived"), ("RETURN", "inspect_incomplete")]
    assert m.status("trg-0001") == "timeout"
    assert m.coverage_of["trg-0001"] < 0.95


def test_a_tall_object_is_inspected_from_above_its_top():
    m = ScenarioMachine(CFG)
    m.step(0, np.array([0.0, 0.3, 15.0]), 3.0)
    tall = _trigger(1, 12.0, 0.3)
    tall = type(tall)(**{**tall.__dict__, "height_m": 1.6, "height_sigma_m": 0.1})
    (goto,) = m.on_trigger(tall, 1 * S).commands
    assert goto.altitude_m == pytest.approx(1.6 + 0.2 + CFG.inspection_clearance_m)
    assert goto.waypoint_ned[2] == pytest.approx(18.0 - goto.altitude_m)


def test_back_on_the_survey_line_ahead_of_where_it_was_left():
    m = ScenarioMachine(CFG)
    m.step(0, np.array([4.0, 0.0, 15.0]), 3.0, yaw_rad=0.0)  # heading north along east = 0
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    m.step(2 * S, np.array([12.0, 0.3, 16.5]), 1.5, yaw_rad=0.0)
    m.operator("abort", None, "alice", 3 * S)
    assert m.state == "RETURN"
    # beside the line, or across it, or heading the other way: not yet
    for pos, yaw in (([20.0, 3.0], 0.0), ([20.0, 0.5], 1.2), ([20.0, 0.5], np.pi), ([1.0, 0.5], 0.0)):
        assert not m.step(4 * S, np.array([*pos, 15.0]), 3.0, yaw_rad=yaw).transitions
    out = m.step(5 * S, np.array([25.0, 1.5, 15.0]), 3.0, yaw_rad=0.2)
    assert [(t.state, t.reason) for t in out.transitions] == [("SEARCH", "resumed")]


def test_the_area_to_cover_is_grown_by_the_margin_and_two_sigma():
    cfg = CFG.model_copy(update={"inspect_until": "coverage", "coverage_margin_m": 0.5})
    m = ScenarioMachine(cfg)
    m.step(0, np.array([0.0, 0.3, 15.0]), 3.0)
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    # 1 m box + 2 x (0.5 + 0.1): 2.2 m wide, wider than the 1.15 m swath; one pass covers about half
    outs, _ = _pass(m, 1.0, 0.0, 20.0)
    assert m.state == "INSPECT" and 0.4 < m.coverage_of["trg-0001"] < 0.6
    # two more passes 0.7 m either side cover it
    outs2, t = _pass(m, 21.0, 20.0, 0.0, east=1.0, yaw=np.pi)
    outs3, _ = _pass(m, t, 0.0, 20.0, east=-0.4)
    assert [x.reason for o in outs2 + outs3 for x in o.transitions] == ["inspected"]


def _tall(k: int, north: float, east: float, height: float, revision: int = 0) -> TriggerEvent:
    ev = _trigger(k, north, east, revision=revision)
    return TriggerEvent(**{**ev.__dict__, "height_m": height, "height_sigma_m": 0.05})


def test_the_inspection_altitude_clears_every_top_known_in_the_area():
    """The altitude clears, by inspection_clearance_m, the highest of: the object (h + 2σ), any other
    trigger whose box reaches within clearance_area_margin_m of it, and the map's tops there; a trigger
    farther off does not count."""
    cfg = CFG.model_copy(
        update={"clearance_area_margin_m": 3.0, "inspection_clearance_m": 0.75, "require_acknowledge": True}
    )
    m = ScenarioMachine(cfg)
    m.step(0, [0.0, 0.0, 15.0], altitude_m=3.0)
    for ev in (_tall(1, 12.0, 0.3, 0.5), _tall(2, 40.0, 0.3, 3.0), _tall(3, 14.5, 0.3, 1.2)):
        assert m.on_trigger(ev, 1 * S).commands == []  # queued, none acknowledged
    # trg-0002 stands 28 m off; trg-0003's box starts 1.5 m past trg-0001's: within the 3 m
    (goto,) = m.operator("acknowledge", "trg-0001", "alice", 2 * S).commands
    assert goto.trigger_id == "trg-0001"
    assert goto.altitude_m == pytest.approx(1.2 + 2 * 0.05 + 0.75)  # trg-0003's top, not trg-0002's
    np.testing.assert_allclose(goto.waypoint_ned, [12.0, 0.3, 18.0 - goto.altitude_m])


def test_a_higher_top_in_the_map_raises_the_commands_and_a_lower_one_never_lowers_them():
    cfg = CFG.model_copy(update={"altitude_check_s": 2.0, "inspection_clearance_m": 0.75})
    m = ScenarioMachine(cfg)
    mapped = {"top": 0.6}
    boxes = []
    m.area_top = lambda box: boxes.append(np.asarray(box).copy()) or mapped["top"]
    m.step(0, [0.0, 0.0, 15.0], altitude_m=3.0)
    (goto,) = m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S).commands
    assert goto.altitude_m == 1.5  # 0.6 + 0.75 < the configured 1.5
    np.testing.assert_allclose(boxes[-1], [11.5 - 3.0, 12.5 + 3.0, -0.2 - 3.0, 0.8 + 3.0])  # the area
    mapped["top"] = 1.4  # a closer look at something tall beside it
    assert m.step(2 * S, [4.0, 0.3, 16.0]).commands == []  # 1 s after the goto: not checked yet
    (again,) = m.step(3 * S, [5.0, 0.3, 16.0]).commands
    assert again.command == "goto" and again.altitude_m == pytest.approx(1.4 + 0.75)
    np.testing.assert_allclose(again.waypoint_ned, [12.0, 0.3, 18.0 - 2.15])
    assert again.timeout_s == pytest.approx(60 - 2)  # what is left of the approach
    assert m.altitude_raises == 1
    mapped["top"] = 0.1  # the map's top drops (a recomputed cell): the vehicle does not come down
    assert m.step(6 * S, [8.0, 0.3, 16.0]).commands == []
    out = m.step(9 * S, [11.6, 0.3, 16.0])  # arrived: the inspection keeps the raised altitude
    assert out.commands[0].command == "inspect" and out.commands[0].altitude_m == pytest.approx(2.15)
    # in INSPECT a revision that raises the object itself re-issues the inspection, higher
    (higher,) = m.on_trigger(_tall(1, 12.0, 0.3, 2.0, revision=1), 10 * S).commands
    assert higher.command == "inspect" and higher.altitude_m == pytest.approx(2.0 + 0.1 + 0.75)
    assert higher.timeout_s == pytest.approx(10 - 1)  # inspect_duration_s less the second gone
    assert m.altitude_raises == 2


LOITER = CFG.model_copy(
    update={"require_acknowledge": True, "while_awaiting": "loiter", "loiter_timeout_s": 100.0}
)


def test_loiter_holds_for_the_operator_then_approaches_and_returns_to_where_it_left():
    m = ScenarioMachine(LOITER)
    m.step(0, [5.0, 0.0, 15.0], altitude_m=3.0, survey_line=1, yaw_rad=0.0)
    out = m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    assert _t(out) == [("SEARCH", "SEARCH", None, "awaiting_operator")]
    (hold,) = out.commands
    assert hold.command == "hold" and hold.trigger_id == "trg-0001" and hold.altitude_m == 3.0
    np.testing.assert_allclose(hold.waypoint_ned, [5.0, 0.0, 15.0])  # where it is
    # circling: no second hold, nor one for the same trigger after a step
    assert m.step(5 * S, [7.0, 3.0, 15.0], altitude_m=3.0, yaw_rad=2.0).commands == []
    (goto,) = m.operator("acknowledge", "trg-0001", "alice", 10 * S).commands
    assert goto.command == "goto" and m.state == "APPROACH"
    m.step(20 * S, [11.5, 0.3, 16.5], altitude_m=1.5, yaw_rad=0.0)  # arrived
    out = m.step(31 * S, [12.0, 0.3, 16.5], altitude_m=1.5, yaw_rad=0.0)  # inspected (10 s)
    (resume,) = out.commands
    assert resume.command == "resume_survey" and resume.survey_line == 1
    np.testing.assert_allclose(resume.waypoint_ned, [5.0, 0.0, 15.0])  # where the hold began, not (7, 3)
    # back on the line ahead of that point, heading along it: the heading of the survey, not the circle's
    assert _t(m.step(50 * S, [8.0, 0.2, 15.0], altitude_m=3.0, yaw_rad=0.05))[0][3] == "resumed"


def test_loiter_a_veto_of_the_only_waiting_trigger_resumes_the_survey():
    m = ScenarioMachine(LOITER)
    m.step(0, [5.0, 0.0, 15.0], altitude_m=3.0, survey_line=2, yaw_rad=0.0)
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    m.on_trigger(_trigger(2, 30.0, 0.3), 2 * S)  # a second one while holding: no second hold
    assert m.operator("veto", "trg-0001", "alice", 3 * S).commands == []  # trg-0002 still waits
    out = m.operator("veto", "trg-0002", "alice", 4 * S)
    assert _t(out) == [("SEARCH", "SEARCH", None, "veto")]
    (resume,) = out.commands
    assert resume.command == "resume_survey" and resume.survey_line == 2
    np.testing.assert_allclose(resume.waypoint_ned, [5.0, 0.0, 15.0])
    assert m.status("trg-0001") == m.status("trg-0002") == "vetoed"


def test_loiter_gives_up_after_its_timeout_and_the_trigger_stays_queued():
    m = ScenarioMachine(LOITER)
    m.step(0, [5.0, 0.0, 15.0], altitude_m=3.0, yaw_rad=0.0)
    m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S)
    assert m.step(100 * S, [6.0, 1.0, 15.0], altitude_m=3.0).commands == []  # 99 s of 100
    out = m.step(101 * S, [6.0, 1.0, 15.0], altitude_m=3.0)
    assert _t(out) == [("SEARCH", "SEARCH", None, "loiter_timeout")]
    assert out.commands[0].command == "resume_survey"
    assert m.step(110 * S, [20.0, 0.0, 15.0], altitude_m=3.0).commands == []  # no new hold for it
    assert m.status("trg-0001") == "queued" and m.queue == ("trg-0001",)
    (goto,) = m.operator("acknowledge", "trg-0001", "alice", 120 * S).commands  # served when answered
    assert goto.command == "goto"
    # survey while awaiting (the default): no hold at all
    m = ScenarioMachine(LOITER.model_copy(update={"while_awaiting": "survey"}))
    m.step(0, [5.0, 0.0, 15.0], altitude_m=3.0)
    assert m.on_trigger(_trigger(1, 12.0, 0.3), 1 * S).commands == []


def test_a_trigger_served_just_after_a_return_keeps_that_returns_line():
    """The second trigger is served the moment the first's return ends, the vehicle within 2 m of the
    survey point but still turning (heading 1.2 rad off the line's): its own return is judged against the
    survey point and heading the first one returned to, not that turning pose; a trigger served later
    (line_settle_s, 20 s) takes the vehicle's pose again."""
    m = ScenarioMachine(CFG)
    m.step(0, [0.0, 0.0, 15.0], altitude_m=3.0, yaw_rad=0.0)
    m.on_trigger(_trigger(1, 12.0, 6.0), 1 * S)
    m.on_trigger(_trigger(2, 30.0, 6.0), 1 * S)  # queued behind the first
    m.step(10 * S, [11.5, 6.0, 16.5], altitude_m=1.5, yaw_rad=0.5)  # arrived
    m.step(21 * S, [12.0, 6.0, 16.5], altitude_m=1.5, yaw_rad=0.5)  # inspected: RETURN
    out = m.step(40 * S, [1.5, 0.8, 15.0], altitude_m=3.0, yaw_rad=1.2)  # within 2 m, turning
    assert [t[3] for t in _t(out)] == ["resumed", "trigger"] and out.commands[0].trigger_id == "trg-0002"
    m.step(50 * S, [29.5, 6.0, 16.5], altitude_m=1.5, yaw_rad=0.0)  # arrived
    (resume,) = m.step(61 * S, [30.0, 6.0, 16.5], altitude_m=1.5, yaw_rad=0.0).commands
    np.testing.assert_allclose(resume.waypoint_ned, [0.0, 0.0, 15.0])  # the line's point, not (1.5, 0.8)
    # back on the line 10 m ahead of it, heading along it (0 rad): resumed, as the line's heading says
    assert _t(m.step(80 * S, [10.0, 0.3, 15.0], altitude_m=3.0, yaw_rad=0.05))[0][3] == "resumed"
