"""A closed-loop run's approach-and-inspect, scored against the simulator's truth (issue 19 item 4).

The bridge's vehicle flew the trigger's commands (:mod:`services.sensor_bridge.closed_loop`); the demo
replays them on its own simulation (``truth_simulation``), so the true trajectory here is the one flown.

Per trigger served, from its transitions as published (``trigger/state``):

* the timeline, in seconds after the mission start: ``detected`` (revision 0's map stamp), ``approach``
  (→ APPROACH), ``arrived`` (→ INSPECT), ``inspected`` (INSPECT → RETURN, reason ``inspected``: the
  navigation's coverage estimate reached its target), ``back_on_line`` (RETURN → SEARCH) and ``end``,
  the reason the inspection ended;
* the object it is for (the nearest within its footprint and 1 m, as the demo's trigger matching);
* the true camera coverage of that object: the fraction of its footprint (5 cm cells) that the camera
  (:class:`services.common.camera.CameraModel`, the scenario's) imaged from the true trajectory, sampled
  at 10 Hz from the approach to the return, from its height above the object's top, and the lowest
  altitude it was imaged from;
* the height before (the newest revision before the approach) and after (the newest of all), against
  the truth;
* the return: the true distance from the vehicle to the survey path when the trigger said it was back.

For the mission: the time between the first approach and the last return spent in inspections, the
survey path not reached by the end against a vehicle that kept its line (m of survey line; sampled
at 1 Hz) and the part of it skipped by rejoining the line ahead, commands flown and late, the lowest
true altitude and the least clearance over any object (altitude above its top while over its
footprint).

``floors``: issue 19's floors as single figures, for ``flsight evaluate --closed-loop``: the objects at
least ``FLOOR_HEIGHT_M`` tall, how many of them the camera covered to ``FLOOR_COVERAGE`` (an object no
trigger served counts 0), the worst such coverage, the farthest return from the line, triggers never
back on the line, and triggers whose height error after the inspection is larger than before.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .common.camera import CameraModel
from .sensor_bridge.sim.trajectory import path_horizontal

__all__ = ["inspection_results", "object_points"]

SAMPLE_HZ = 10.0
FLOOR_HEIGHT_M = 0.2  # issue 19: every object at least this tall is approached and inspected …
FLOOR_COVERAGE = 0.9  # … to this camera coverage


def object_points(obj: Any, step_m: float = 0.05) -> np.ndarray:
    """Cell centres ``(m, 2)`` of an object's plan-view footprint (truth), ``step_m`` apart."""
    import cv2

    c = np.asarray(obj.position_ned[:2], float)
    if obj.footprint_radius_m is not None:
        r = float(obj.footprint_radius_m)
        g = np.arange(-r + step_m / 2, r, step_m)
        pts = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= r] + c
        return pts if len(pts) else c[None]
    poly = np.asarray(obj.footprint_polygon_ne, float)
    lo, hi = poly.min(0), poly.max(0)
    nn = np.arange(lo[0] + step_m / 2, hi[0], step_m)
    ee = np.arange(lo[1] + step_m / 2, hi[1], step_m)
    pts = np.stack(np.meshgrid(nn, ee, indexing="ij"), -1).reshape(-1, 2)
    p32 = poly.astype(np.float32).reshape(-1, 1, 2)
    inside = np.array([cv2.pointPolygonTest(p32, (float(n), float(e)), False) >= 0 for n, e in pts], bool)
    return pts[inside] if inside.any() else c[None]


def _survey_distance(sim: Any, ne: np.ndarray) -> float:
    """Distance (m) from a point to the survey path (its waypoint path, sampled every 0.1 m)."""
    traj = sim.trajectory
    s = np.arange(0.0, traj.path_length_m + 0.1, 0.1)
    pos, _, _ = path_horizontal(traj.segments, s)
    return float(np.hypot(*(pos - ne).T).min())


def _match(objects: list, pos_ne: np.ndarray) -> Any | None:
    best = min(objects, key=lambda o: np.hypot(*(pos_ne - o.position_ned[:2])), default=None)
    if best is None:
        return None
    reach = (best.footprint_radius_m or 0.5 * max(best.dimensions.get("length_m", 1.0), 1.0)) + 1.0
    return best if np.hypot(*(pos_ne - best.position_ned[:2])) <= reach else None


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def inspection_results(sim: Any, rec: Any, out: Path, trigger_argv: list[str]) -> dict[str, Any]:
    """The closed loop scored (see the module doc); ``sim`` flies what the bridge's vehicle flew."""
    from .common.entry import parse_settings
    from .detection_trigger.service import TriggerSettings

    cfg = parse_settings("detection_trigger", TriggerSettings, trigger_argv[3:]).scenario
    camera: CameraModel = sim.scenario.vehicle.camera.model()
    truth = sim.ground_truth()
    objects = [o for o in truth.objects if not o.is_clutter]
    end_s = sim.duration_s
    t_all = np.arange(0.0, end_s, 1.0 / SAMPLE_HZ)
    st_all = sim.true_state(t_all)
    latest_rev: dict[str, list] = {}
    for t in rec.triggers:
        latest_rev.setdefault(t.trigger_id, []).append(t)
    states = sorted(rec.states, key=lambda m: (m.header.stamp_ns, m.header.seq))
    served: dict[str, dict[str, Any]] = {}
    for m in states:
        tid = m.trigger_id
        if tid is None:
            continue
        e = served.setdefault(tid, {"trigger_id": tid})
        t = round(sim.time_s(m.header.stamp_ns), 2)
        if m.state == "APPROACH":
            e.setdefault("approach_s", t)
        elif m.state == "INSPECT":
            e.setdefault("arrived_s", t)
        elif m.state == "RETURN":
            e.setdefault("end", m.reason)
            e.setdefault("end_s", t)
            if m.reason == "inspected":
                e.setdefault("inspected_s", t)
        elif m.state == "SEARCH" and m.previous == "RETURN":
            e.setdefault("back_on_line_s", t)
            e.setdefault("back_reason", m.reason)
    rows, per_object = [], {}
    for tid, e in served.items():
        revs = sorted(latest_rev.get(tid, []), key=lambda m: m.revision)
        if not revs:
            continue
        e["detected_s"] = round(sim.time_s(revs[0].header.stamp_ns), 2)
        t0 = e.get("approach_s", e["detected_s"])
        before = [r for r in revs if sim.time_s(r.header.stamp_ns) <= t0] or revs[:1]
        after = revs[-1]
        obj = _match(objects, np.asarray(after.position_ned_m[:2], float))
        e["object_id"] = None if obj is None else obj.id
        e["height_before_m"], e["height_after_m"] = _r(before[-1].height_m), _r(after.height_m)
        e["revisions"] = len(revs)
        t1 = e.get("back_on_line_s", end_s)
        if obj is not None:
            e["true_height_m"] = _r(obj.top_height_m)
            e["height_error_before_m"] = _r(abs(before[-1].height_m - obj.top_height_m))
            e["height_error_after_m"] = _r(abs(after.height_m - obj.top_height_m))
            window = (t_all >= t0) & (t_all <= t1)
            pts = object_points(obj)
            h = st_all.altitude_m[window] - obj.top_height_m
            seen = camera.imaged(pts, st_all.position_ned[window, :2], st_all.yaw[window], h)
            e["camera_coverage"] = _r(float(seen.mean()))
            near = (
                np.hypot(*(st_all.position_ned[window, :2] - obj.position_ned[:2]).T) <= camera.visibility_m
            )
            e["min_altitude_near_m"] = (
                _r(float(st_all.altitude_m[window][near].min())) if near.any() else None
            )
            if obj.id not in per_object or (e["camera_coverage"] or 0) > (per_object[obj.id] or 0):
                per_object[obj.id] = e["camera_coverage"]
        if "back_on_line_s" in e:
            k = min(int(round(e["back_on_line_s"] * SAMPLE_HZ)), len(t_all) - 1)
            e["return_distance_m"] = _r(_survey_distance(sim, st_all.position_ned[k, :2]), 2)
        e["duration_s"] = _r(t1 - t0, 1)
        rows.append(e)
    # the mission: survey left unflown at the end, the lowest altitude, clearance over objects
    v = sim.trajectory.spec.speed_mps
    L = sim.trajectory.path_length_m
    on_survey = [sim.trajectory.survey_s(float(t)) for t in t_all[:: int(SAMPLE_HZ)]]
    s_end = max((x for x in on_survey if x is not None), default=0.0)  # the farthest survey point reached
    lost = max(min(v * end_s, L) - min(s_end, L), 0.0)
    clearance = None
    for o in objects:
        r = o.footprint_radius_m or 0.5 * max(o.dimensions.get("length_m", 1.0), 1.0)
        over = np.hypot(*(st_all.position_ned[:, :2] - o.position_ned[:2]).T) <= r
        if over.any():
            c = float((st_all.altitude_m[over] - o.top_height_m).min())
            clearance = c if clearance is None else min(clearance, c)
    flown = []
    log = out / "flown.jsonl"
    if log.exists():
        flown = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
    inspect_s = sum(e["duration_s"] or 0.0 for e in rows)
    # issue 19's floors, one number each for flsight evaluate: objects of at least FLOOR_HEIGHT_M (a
    # trigger never served one: coverage 0), the farthest return, heights that got worse
    tall = [o for o in objects if o.top_height_m >= FLOOR_HEIGHT_M]
    coverages = [per_object.get(o.id) or 0.0 for o in tall]
    returns = [e["return_distance_m"] for e in rows if e.get("return_distance_m") is not None]
    scored = [e for e in rows if e.get("height_error_after_m") is not None]
    floors = {
        "objects": len(tall),
        "objects_inspected": sum(1 for c in coverages if c >= FLOOR_COVERAGE),
        "worst_object_coverage": _r(min(coverages)) if coverages else None,
        "worst_return_distance_m": _r(max(returns), 2) if returns else None,
        "not_back_on_line": sum(1 for e in rows if "back_on_line_s" not in e),
        "heights_worse_after": sum(
            1 for e in scored if e["height_error_after_m"] > e["height_error_before_m"] + 1e-9
        ),
    }
    return {
        "camera": {
            "fov_along_deg": camera.fov_along_deg,
            "fov_across_deg": camera.fov_across_deg,
            "visibility_m": camera.visibility_m,
        },
        "coverage_target": cfg.coverage_target,
        "triggers": rows,
        "object_coverage": per_object,
        "false_inspections": sum(1 for e in rows if e.get("object_id") is None),
        "floors": floors,
        "mission": {
            "inspection_time_s": _r(inspect_s, 1),
            "inspection_distance_m": _r(inspect_s * v, 1),
            "survey_not_flown_m": _r(lost, 1),
            "survey_skipped_m": _r(sim.guidance.survey_skipped_m, 1),
            "survey_completed": bool(s_end >= L),
            "commands": len(rec.commands),
            "commands_flown": sum(1 for r in flown if r["flown"]),
            "commands_late": sum(1 for r in flown if r["late"]),
            "min_altitude_m": _r(float(st_all.altitude_m.min())),
            "min_altitude_limit_m": sim.scenario.vehicle.min_altitude_m,
            "min_clearance_over_objects_m": _r(clearance),
        },
    }
