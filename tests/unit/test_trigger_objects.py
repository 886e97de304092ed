"""Objects in the seafloor map and one trigger per object (issue 7): synthetic cell maps and scenario truth.

The maps stand in for the mapper's grid: a 0.1 m grid of top heights relative to the mapper's own
seafloor estimate, so a seafloor slope the mapper does not model shows as a trend (here up to 0.3 m over
the map, more than the 0.2 m threshold), plus per-cell noise biased upward (the mapper keeps a maximum),
clutter of 0.05-0.08 m, partial coverage (only some cells observed), and approach-side ramps (the
mapper's under-estimates before the critical point, paper 001 III-D).
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from services.detection_trigger.objects import (
    MapCells,
    MapTooLargeError,
    ObjectDetectorConfig,
    ObjectTracker,
    TriggerEvent,
    TriggerInputError,
    find_candidates,
    row_nanmedian,
)
from services.sensor_bridge.sim import Simulation

CELL = 0.1


def _grid(n_range=(-3.0, 33.0), e_range=(-4.0, 24.0)):
    n = np.arange(round(n_range[0] / CELL), round(n_range[1] / CELL) + 1) * CELL
    e = np.arange(round(e_range[0] / CELL), round(e_range[1] / CELL) + 1) * CELL
    N, E = np.meshgrid(n, e, indexing="ij")
    return N, E


def _polygon_mask(N, E, poly):
    """Cells whose centre lies inside a convex polygon [(n, e), ...] (either orientation)."""
    poly = np.asarray(poly, float)
    inside = np.ones(N.shape, bool)
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        cross = (b[0] - a[0]) * (E - a[1]) - (b[1] - a[1]) * (N - a[0])
        inside &= cross * _orientation(poly) >= 0
    return inside


def _orientation(poly):
    area = 0.0
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        area += a[0] * b[1] - b[0] * a[1]
    return 1.0 if area > 0 else -1.0


def _box_poly(n, e, length, width, yaw_deg):
    y = math.radians(yaw_deg)
    c, s = math.cos(y), math.sin(y)
    pts = []
    for dl, dw in ((1, 1), (1, -1), (-1, -1), (-1, 1)):
        ln, lw = dl * length / 2, dw * width / 2
        pts.append((n + c * ln - s * lw, e + s * ln + c * lw))
    return pts


def _true_heights(N, E, objects):
    """True height above the seafloor of every cell for objects given as dicts."""
    H = np.zeros(N.shape)
    for ob in objects:
        if ob["shape"] == "box":
            m = _polygon_mask(
                N, E, _box_poly(ob["n"], ob["e"], ob["length"], ob["width"], ob.get("yaw", 0.0))
            )
            H = np.where(m, np.maximum(H, ob["h"]), H)
        elif ob["shape"] == "cylinder":
            m = np.hypot(N - ob["n"], E - ob["e"]) <= ob["r"]
            H = np.where(m, np.maximum(H, ob["h"]), H)
        elif ob["shape"] == "dome":  # a sphere of radius r whose top is h above the seafloor
            d2 = (N - ob["n"]) ** 2 + (E - ob["e"]) ** 2
            r = ob["r"]
            z = ob["h"] - r + np.sqrt(np.clip(r * r - d2, 0.0, None))
            H = np.where(d2 <= r * r, np.maximum(H, np.clip(z, 0.0, None)), H)
        elif ob["shape"] == "ellipse":
            y = math.radians(ob.get("yaw", 0.0))
            dn, de = N - ob["n"], E - ob["e"]
            u = dn * math.cos(y) + de * math.sin(y)
            v = -dn * math.sin(y) + de * math.cos(y)
            m = (u / ob["a"]) ** 2 + (v / ob["b"]) ** 2 <= 1.0
            H = np.where(m, np.maximum(H, ob["h"]), H)
    return H


def _with_ramps(N, E, H, length=0.4, side=-1):
    """Approach-side under-estimates: cells up to ``length`` south (side -1) or north of an object get a
    height ramping from 0 to half the object's height (what the mapper reads before the critical point)."""
    out = H.copy()
    steps = round(length / CELL)
    for k in range(1, steps + 1):
        shifted = np.roll(H, side * k, axis=0) * 0.5 * (1 - k / (steps + 1))
        out = np.maximum(out, shifted)
    return out


def make_map(
    objects,
    *,
    seed=0,
    clutter=80,
    clutter_h=(0.05, 0.08),
    noise=0.03,
    trend=(0.01, -0.005, 0.05),
    coverage=0.75,
    ramps=True,
    support_top=(3, 9),
    n_range=(-3.0, 33.0),
    e_range=(-4.0, 24.0),
    observed_north_max=None,
):
    """Synthetic map cells over the grid; returns (MapCells, true height raster, N, E)."""
    rng = np.random.default_rng(seed)
    N, E = _grid(n_range, e_range)
    clutter_obs = []
    for _ in range(clutter):
        n = rng.uniform(N.min(), N.max())
        e = rng.uniform(E.min(), E.max())
        h = rng.uniform(*clutter_h)
        if rng.random() < 0.5:
            clutter_obs.append(
                {"shape": "dome", "n": n, "e": e, "r": max(h * rng.uniform(0.6, 1.5), h / 2), "h": h}
            )
        else:
            clutter_obs.append(
                {
                    "shape": "box",
                    "n": n,
                    "e": e,
                    "length": rng.uniform(0.08, 0.3),
                    "width": rng.uniform(0.08, 0.3),
                    "yaw": rng.uniform(0, 180),
                    "h": h,
                }
            )
    true = _true_heights(N, E, list(objects) + clutter_obs)
    seen = _with_ramps(N, E, true) if ramps else true
    bias = trend[0] * N + trend[1] * E + trend[2]
    # the mapper keeps the largest accepted estimate: the noise of a max of a few draws leans upward
    noisy = seen + bias + noise * np.max(rng.standard_normal((3,) + N.shape), axis=0)
    observed = rng.random(N.shape) < coverage
    if observed_north_max is not None:
        observed &= N <= observed_north_max
    count = np.where(observed, rng.integers(1, 12, N.shape), 0)
    support = np.where(
        true > 0.15, rng.integers(support_top[0], support_top[1] + 1, N.shape), rng.integers(1, 6, N.shape)
    )
    support = np.where(observed, support, 0)
    cells = MapCells(
        north_m=N.ravel(),
        east_m=E.ravel(),
        top_height_m=np.where(observed, noisy, np.nan).ravel(),
        count=count.ravel(),
        support=support.ravel(),
        cell_size_m=CELL,
    )
    return cells, true, N, E


REEF = [  # paper 001 V-C: reef types of about 1.2, 0.66 and 0.36 m
    {"id": "A", "shape": "box", "n": 12.0, "e": 0.3, "length": 2.0, "width": 2.0, "yaw": 30.0, "h": 1.2},
    {"id": "B", "shape": "cylinder", "n": 20.0, "e": -0.8, "r": 0.8, "h": 0.66},
    {"id": "C", "shape": "box", "n": 26.3, "e": 9.0, "length": 1.5, "width": 1.5, "yaw": 10.0, "h": 0.36},
    {"id": "D", "shape": "dome", "n": 6.0, "e": 18.4, "r": 0.5, "h": 0.45},
]

VEHICLE = np.array([15.0, 10.0, 12.0])


def _nearest(events, ob):
    d = [math.hypot(ev.position_ned[0] - ob["n"], ev.position_ned[1] - ob["e"]) for ev in events]
    k = int(np.argmin(d))
    return events[k], d[k]


def _check_one_per_object(events, objects, tol_m=0.5):
    assert len(events) == len(objects), [(ev.position_ned[:2], ev.height_m) for ev in events]
    used = set()
    for ob in objects:
        ev, d = _nearest(events, ob)
        assert d <= tol_m, (ob["id"], d)
        used.add(ev.trigger_id)
    assert len(used) == len(objects)


def test_each_object_triggers_once_near_its_centre_on_a_sloped_noisy_map():
    cells, *_ = make_map(REEF, seed=1)
    tracker = ObjectTracker()
    events = tracker.update(cells, VEHICLE, stamp_ns=1_000)
    assert all(ev.is_new and ev.revision == 0 for ev in events)
    _check_one_per_object(events, REEF, tol_m=0.25)
    for ob in REEF:
        ev, _ = _nearest(events, ob)
        assert abs(ev.height_m - ob["h"]) < 0.1, (ob["id"], ev.height_m)
        assert 0 < ev.position_sigma_m < 0.2 and 0 < ev.height_sigma_m < 0.1
        assert ev.support_scanlines >= 3


def test_the_trend_alone_would_exceed_the_threshold_but_raises_nothing():
    cells, *_ = make_map([], seed=2, trend=(0.01, -0.005, 0.05))
    h = cells.top_height_m[np.isfinite(cells.top_height_m)]
    assert (h > 0.2).mean() > 0.2  # a plain threshold on the mapper's heights would fire everywhere
    assert find_candidates(cells, ObjectDetectorConfig()) == []
    assert ObjectTracker().update(cells, VEHICLE, 1) == []


def test_clutter_and_objects_under_a_tenth_of_a_metre_raise_nothing():
    low = [
        {"id": f"low{k}", "shape": "box", "n": 5.0 + 6 * k, "e": 5.0, "length": 1.2, "width": 1.0, "h": 0.1}
        for k in range(4)
    ]
    for seed in range(3):
        cells, *_ = make_map(low, seed=10 + seed, clutter=150, clutter_h=(0.05, 0.08))
        assert ObjectTracker().update(cells, VEHICLE, 1) == []


def test_objects_of_the_floor_height_trigger():
    floor = [
        {
            "id": f"f{k}",
            "shape": "box",
            "n": 4.0 + 7 * k,
            "e": 6.0 + 3 * k,
            "length": 0.8,
            "width": 0.6,
            "h": 0.2,
        }
        for k in range(4)
    ]
    for seed in range(2):
        cells, *_ = make_map(floor, seed=20 + seed, noise=0.02)
        events = ObjectTracker().update(cells, VEHICLE, 1)
        _check_one_per_object(events, floor, tol_m=0.5)


def test_repeated_passes_and_legs_update_never_retrigger():
    tracker = ObjectTracker()
    stamp = 0
    # first leg: only the southern half of the map is observed (A and D, part of nothing else)
    cells, *_ = make_map(REEF, seed=3, observed_north_max=15.0)
    first = tracker.update(cells, VEHICLE, stamp)
    assert sorted(round(ev.position_ned[0]) for ev in first) == [6, 12]
    all_new = list(first)
    for k in range(4):  # the whole map, then repeated passes with fresh noise and coverage
        stamp += 1_000_000_000
        cells, *_ = make_map(REEF, seed=30 + k)
        events = tracker.update(cells, VEHICLE, stamp)
        all_new += [ev for ev in events if ev.is_new]
        for ev in events:
            if not ev.is_new:
                assert ev.revision >= 1 and ev.first_stamp_ns < ev.stamp_ns
    _check_one_per_object(all_new, REEF)
    assert len(tracker.objects) == len(REEF)
    assert tracker.counters.triggers == len(REEF)


def test_an_object_growing_over_updates_is_revised_with_increasing_revision():
    big = [{"id": "W", "shape": "ellipse", "n": 14.0, "e": 10.0, "a": 3.0, "b": 1.0, "yaw": 10.0, "h": 1.0}]
    tracker = ObjectTracker()
    events = []
    for k, north_max in enumerate((12.5, 14.0, 16.0, 30.0)):
        cells, *_ = make_map(big, seed=40 + k, observed_north_max=north_max, clutter=0)
        events += tracker.update(cells, VEHICLE, k)
    assert [ev.is_new for ev in events].count(True) == 1
    revs = [ev.revision for ev in events]
    assert revs == list(range(len(revs))) and len(revs) >= 3
    final = tracker.objects[0]
    assert math.hypot(final.position_ned[0] - 14.0, final.position_ned[1] - 10.0) < 0.3
    assert final.footprint_m[0] > 5.0


def test_after_a_restart_the_restored_objects_are_updated_not_retriggered():
    cells, *_ = make_map(REEF, seed=5)
    t1 = ObjectTracker()
    raised = t1.update(cells, VEHICLE, 1)
    stored = [TriggerEvent.from_dict(ev.to_dict()) for ev in raised]
    t2 = ObjectTracker()
    t2.restore(stored)
    cells2, *_ = make_map(REEF, seed=6)
    again = t2.update(cells2, VEHICLE, 2)
    assert not any(ev.is_new for ev in again)
    # a genuinely new object after the restart gets a fresh id
    extra = REEF + [{"id": "E", "shape": "cylinder", "n": 2.0, "e": 2.0, "r": 0.5, "h": 0.5}]
    cells3, *_ = make_map(extra, seed=7)
    new = [ev for ev in t2.update(cells3, VEHICLE, 3) if ev.is_new]
    assert len(new) == 1 and new[0].trigger_id not in {ev.trigger_id for ev in raised}
    assert abs(new[0].position_ned[0] - 2.0) < 0.3


def test_unconfirmed_objects_wait_for_enough_scan_lines():
    cells, *_ = make_map(REEF, seed=8, support_top=(1, 2))
    tracker = ObjectTracker()
    assert tracker.update(cells, VEHICLE, 1) == []
    assert tracker.counters.unconfirmed == len(REEF)
    cands = find_candidates(cells, ObjectDetectorConfig())
    assert len(cands) == len(REEF) and not any(c.confirmed for c in cands)
    cells, *_ = make_map(REEF, seed=8, support_top=(3, 4))
    assert len(tracker.update(cells, VEHICLE, 2)) == len(REEF)


def test_min_height_is_configurable():
    cells, *_ = make_map(REEF, seed=9)
    cfg = ObjectDetectorConfig(min_height_m=0.5, cluster_height_m=0.2)
    events = ObjectTracker(cfg).update(cells, VEHICLE, 1)
    _check_one_per_object(events, [ob for ob in REEF if ob["h"] > 0.5])


def test_seafloor_down_from_cells_or_from_vehicle_altitude():
    one = [REEF[1]]
    cells, _, N, E = make_map(one, seed=12, clutter=0, trend=(0.0, 0.0, 0.1), noise=0.005)
    depth = 18.0 + 0.01 * N  # the seafloor the mapper measured from (its heights read 0.1 m above it)
    with_down = MapCells(**{**cells.__dict__, "seafloor_down_m": depth.ravel()})
    ev = ObjectTracker().update(with_down, VEHICLE, 1)[0]
    assert ev.position_ned[2] == pytest.approx(18.0 + 0.01 * 20.0 - 0.1, abs=0.02)
    ev = ObjectTracker().update(cells, np.array([0.0, 0.0, 15.0]), 1, altitude_m=3.0)[0]
    assert ev.position_ned[2] == pytest.approx(18.0)
    ev = ObjectTracker().update(cells, VEHICLE, 1)[0]
    assert math.isnan(ev.position_ned[2])


def test_event_dict_round_trip():
    cells, *_ = make_map([REEF[0]], seed=13, clutter=0)
    ev = ObjectTracker().update(cells, VEHICLE, 7)[0]
    back = TriggerEvent.from_dict(ev.to_dict())
    assert back.trigger_id == ev.trigger_id and back.revision == ev.revision
    np.testing.assert_array_equal(back.position_ned, ev.position_ned)
    np.testing.assert_array_equal(back.bbox_ne, ev.bbox_ne)


def test_cells_from_the_mapper_grid_by_its_field_names():
    cells, *_ = make_map([REEF[1]], seed=15, clutter=0)
    grid = types.SimpleNamespace(
        north=cells.north_m,
        east=cells.east_m,
        top_height=cells.top_height_m,
        count=cells.count,
        support=cells.support,
    )
    events = ObjectTracker().update(MapCells.from_grid(grid, CELL), VEHICLE, 1)
    _check_one_per_object(events, [REEF[1]], tol_m=0.2)


def test_bad_cells_are_refused_with_a_typed_error():
    cells, *_ = make_map([], seed=14, clutter=0, n_range=(0, 2), e_range=(0, 2))
    with pytest.raises(TriggerInputError, match="east_m"):
        find_candidates(MapCells(**{**cells.__dict__, "east_m": cells.east_m[:-1]}), ObjectDetectorConfig())
    with pytest.raises(TriggerInputError, match="grid"):
        find_candidates(
            MapCells(
                **{**cells.__dict__, "north_m": cells.north_m + 0.04 * np.arange(cells.north_m.size) % 0.1}
            ),
            ObjectDetectorConfig(),
        )
    with pytest.raises(TriggerInputError, match="cell_size_m"):
        find_candidates(MapCells(**{**cells.__dict__, "cell_size_m": 0.0}), ObjectDetectorConfig())
    with pytest.raises(MapTooLargeError, match="window"):
        find_candidates(cells, ObjectDetectorConfig(max_raster_cells=100))
    # one cell a continent away (a hostile scan line, 10^8 m): the span, not an int64 overflow taken for
    # cells "off the grid" (the service fuzz found it)
    first = np.arange(cells.north_m.size) == 0
    far = MapCells(**{**cells.__dict__, "north_m": np.where(first, 1e8, cells.north_m)})
    with pytest.raises(MapTooLargeError, match="window"):
        find_candidates(far, ObjectDetectorConfig())
    with pytest.raises(ValueError):
        ObjectDetectorConfig(min_height_m=0.2, cluster_height_m=0.3)
    empty = MapCells(*(np.zeros(0),) * 5, cell_size_m=0.1)
    assert find_candidates(empty, ObjectDetectorConfig()) == []


# ---------------------------------------------------------------------------------------------
# The simulator's scenarios: their true objects (and clutter) rasterised into a map
# ---------------------------------------------------------------------------------------------


def _truth_as_objects(truth):
    obs, clutter = [], []
    for o in truth.objects:
        n, e = float(o.position_ned[0]), float(o.position_ned[1])
        if o.shape == "box":
            d = o.dimensions
            ob = {
                "shape": "box",
                "n": n,
                "e": e,
                "length": d["length_m"],
                "width": d["width_m"],
                "yaw": math.degrees(o.yaw_rad),
                "h": o.top_height_m,
            }
        elif o.shape == "cylinder":
            ob = {"shape": "cylinder", "n": n, "e": e, "r": o.footprint_radius_m, "h": o.top_height_m}
        elif o.shape in ("sphere", "moored_sphere"):
            ob = {"shape": "dome", "n": n, "e": e, "r": o.dimensions["radius_m"], "h": o.top_height_m}
        elif o.shape == "wreck":
            d = o.dimensions
            ob = {
                "shape": "ellipse",
                "n": n,
                "e": e,
                "a": d["length_m"] / 2,
                "b": d["beam_m"] / 2,
                "yaw": math.degrees(o.yaw_rad),
                "h": d["deck_height_m"],
            }
            obs.append(
                {
                    "shape": "box",
                    "n": n,
                    "e": e,
                    "length": d["length_m"] / 4,
                    "width": 0.6 * d["beam_m"],
                    "yaw": math.degrees(o.yaw_rad),
                    "h": o.top_height_m,
                    "id": o.id + "-house",
                }
            )
        else:
            raise AssertionError(o.shape)
        ob["id"] = o.id
        (clutter if o.is_clutter else obs).append(ob)
    return obs, clutter


@pytest.mark.parametrize("scenario", ["reef-field", "survey"])
def test_scenario_objects_trigger_once_within_half_a_metre(scenario):
    truth = Simulation(scenario, seed=0).ground_truth()
    obs, clutter = _truth_as_objects(truth)
    N, E = _grid((-4.0, 34.0), (-5.0, 25.0))
    rng = np.random.default_rng(50)
    true = _true_heights(N, E, obs + clutter)
    seen = _with_ramps(N, E, true)
    slope = truth.seafloor
    bias = 0.04 + 0.3 * (slope.slope_north * N + slope.slope_east * E)  # part of the slope left in the map
    h = seen + bias + 0.03 * np.max(rng.standard_normal((3,) + N.shape), axis=0)
    observed = rng.random(N.shape) < 0.7
    cells = MapCells(
        north_m=N.ravel(),
        east_m=E.ravel(),
        top_height_m=np.where(observed, h, np.nan).ravel(),
        count=observed.ravel().astype(int) * 4,
        support=np.where(observed, rng.integers(3, 9, N.shape), 0).ravel(),
        cell_size_m=CELL,
    )
    events = ObjectTracker().update(cells, VEHICLE, 1)
    targets = [ob for ob in obs if not ob["id"].endswith("-house")]
    assert all(truth.by_id(ob["id"]).top_height_m >= 0.2 for ob in targets)
    assert not any(c.top_height_m >= 0.1 for c in truth.objects if c.is_clutter)
    _check_one_per_object(events, targets, tol_m=0.5)


def _survey_lines(objects, seed=3, swath=(-1.6, 1.6), beams=64, step=0.08, north=(0.0, 30.0)):
    """Scan lines as the mapper makes them: a row of points across the swath at each ping, moving north by
    ``step``; heights the true ones (under-estimated before the critical point: the front 0.3 m of an
    object reads half) with noise, a slope the mapper does not model, and low clutter."""
    rng = np.random.default_rng(seed)
    e = np.linspace(*swath, beams)
    clutter = [
        {"shape": "dome", "n": rng.uniform(*north), "e": rng.uniform(*swath), "r": 0.1, "h": 0.06}
        for _ in range(25)
    ]
    for k, n0 in enumerate(np.arange(north[0], north[1], step)):
        n = n0 + 0.02 * rng.standard_normal(beams)
        N, E = n[None, :], e[None, :] + 0.01 * rng.standard_normal(beams)[None, :]
        h = _true_heights(N, E, list(objects) + clutter)[0]
        front = _true_heights(N + 0.3, E, objects)[0]  # what lies 0.3 m ahead: not yet at its top
        h = np.where((front > h) & (h == 0), 0.5 * front, h)
        h = h + 0.004 * N[0] + 0.015 * rng.standard_normal(beams)
        yield k, np.column_stack([N[0], E[0], np.full(beams, 12.0)]), h


LINE = [  # objects along the track, as bench/bench_pipeline.py lays them out
    {"id": f"o{k}", "shape": "box" if k % 2 else "cylinder", "n": 4.0 + 3.3 * k, "e": (0.6, -0.6)[k % 2],
     "length": 0.8, "width": 0.6, "yaw": 20.0, "r": 0.4, "h": (0.35, 0.6, 0.9, 0.45)[k % 4]}
    for k in range(7)
]  # fmt: skip


def test_a_look_at_the_window_around_a_line_raises_what_a_look_at_the_whole_map_would():
    """After every scan line: ``raise_new`` on the window (look_window) against ``update`` on the whole
    map by a tracker that knows the same objects. Every trigger the window raises is the whole map's,
    field for field; every new object of the whole map that the line reaches and the window holds whole
    is raised by it (nothing here stands near another: nothing is left to the whole map's look); and so
    every object is raised by a window look, at the line that confirmed it."""
    from services.common.heightgrid import HeightGrid
    from services.detection_trigger.objects import line_may_confirm, look_window

    cfg = ObjectDetectorConfig()
    grid = HeightGrid(CELL, keep_points=False)
    fast = ObjectTracker(cfg)
    raised_at = {}
    skipped = 0
    for k, pts, h in _survey_lines(LINE):
        grid.add(pts, h, k)
        ext = grid.extent(confirmed=True)
        if ext is None:
            continue
        if not line_may_confirm(h, cfg, grid.tolerance_m):  # as the service does: no look at all
            skipped += 1
            continue
        win = look_window(pts[:, 0], pts[:, 1], ext, cfg, CELL, 2.0)
        whole = ObjectTracker(cfg)
        whole.restore(fast.objects)
        expect = [
            ev
            for ev in whole.update(MapCells.from_grid(grid.cells(), CELL), VEHICLE, k)
            if ev.is_new
            and win.exact_ne[0] + 0.3 <= ev.bbox_ne[0] and ev.bbox_ne[1] <= win.exact_ne[1] - 0.3
            and win.line_ne[0] - 1.0 <= ev.position_ned[0] <= win.line_ne[1] + 1.0
        ]  # fmt: skip
        got = fast.raise_new(MapCells.from_grid(grid.cells(win.region_ne), CELL), win, VEHICLE, k)
        for ev in got:  # the same numbers, to the rounding of another raster origin
            same = [x for x in whole.objects if np.allclose(x.bbox_ne, ev.bbox_ne, rtol=0, atol=1e-9)]
            assert len(same) == 1, f"line {k}: the window raised what the whole map does not"
            x = same[0]
            assert x.is_new and x.support_scanlines == ev.support_scanlines and x.n_cells == ev.n_cells
            assert x.height_m == pytest.approx(ev.height_m, abs=1e-12)
            assert x.position_ned[:2] == pytest.approx(ev.position_ned[:2], abs=1e-9)
            raised_at[len(raised_at)] = (k, ev)
        assert len(got) >= len(expect), f"line {k}: the window missed {[e.position_ned for e in expect]}"
    assert fast.counters.window_triggers == len(raised_at) and fast.counters.window_deferred == 0
    assert skipped > fast.counters.window_looks  # most lines cross no object's top: no look
    # raised as soon as confirmed, before the lines have passed the whole object: from its front, up to
    # 0.7 m short of its centre here (the looks at the whole map revise it, as a later look would have)
    _check_one_per_object(
        [ev for _, ev in raised_at.values()], LINE, tol_m=ObjectDetectorConfig().match_gate_m
    )


# ---------------------------------------------------------------------------------------------
# Boundaries that targeted mutations slipped through (issue 15): `support >= min` against `>`, and the
# revision rule's `and` (any change beyond its threshold revises) against `or`.
# ---------------------------------------------------------------------------------------------

ONE_BOX = [
    {"id": "A", "shape": "box", "n": 12.0, "e": 0.3, "length": 2.0, "width": 2.0, "yaw": 0.0, "h": 0.6}
]


@pytest.mark.parametrize("min_support", [2, 3, 5])
def test_an_object_seen_by_exactly_the_minimum_of_scan_lines_is_confirmed(min_support):
    cfg = ObjectDetectorConfig(min_support_scanlines=min_support)
    exact, *_ = make_map(ONE_BOX, seed=11, clutter=0, support_top=(min_support, min_support))
    cands = find_candidates(exact, cfg)
    assert len(cands) == 1 and cands[0].support_scanlines == min_support and cands[0].confirmed
    one_less, *_ = make_map(ONE_BOX, seed=11, clutter=0, support_top=(min_support - 1, min_support - 1))
    cands = find_candidates(one_less, cfg)
    assert len(cands) == 1 and cands[0].support_scanlines == min_support - 1 and not cands[0].confirmed


def _raised_then(changed, cfg=None):
    """Raise ONE_BOX, then update with ``changed`` (the same box, one property changed): the events."""
    tracker = ObjectTracker(cfg or ObjectDetectorConfig())
    clean = dict(clutter=0, noise=0.0, ramps=False, coverage=1.0, trend=(0.0, 0.0, 0.0))
    first, *_ = make_map(ONE_BOX, seed=21, **clean)
    raised = tracker.update(first, VEHICLE, 1)
    assert len(raised) == 1 and raised[0].is_new
    again, *_ = make_map(changed, seed=21, **clean)
    return raised[0], tracker.update(again, VEHICLE, 2)


def test_the_same_object_seen_again_unchanged_is_not_revised():
    _, events = _raised_then(ONE_BOX)
    assert events == []


def test_a_height_change_alone_revises_the_object():
    """Same centre, same footprint, 0.3 m taller: beyond revision_height_m (0.05) only."""
    taller = [dict(ONE_BOX[0], h=0.9)]
    first, events = _raised_then(taller)
    assert len(events) == 1
    rev = events[0]
    assert not rev.is_new and rev.revision == 1 and rev.trigger_id == first.trigger_id
    assert rev.height_m - first.height_m > 0.2
    assert math.hypot(*(rev.position_ned[:2] - first.position_ned[:2])) <= 0.1  # it did not move
    assert np.abs(rev.footprint_m - first.footprint_m).max() <= 0.25  # nor grow


def test_a_footprint_change_alone_revises_the_object():
    """Same centre, same height, 1 m longer both ways: beyond revision_footprint_m (0.25) only."""
    longer = [dict(ONE_BOX[0], length=3.0)]
    first, events = _raised_then(longer)
    assert len(events) == 1
    rev = events[0]
    assert not rev.is_new and rev.revision == 1 and rev.trigger_id == first.trigger_id
    assert rev.footprint_m.max() - first.footprint_m.max() > 0.5
    assert abs(rev.height_m - first.height_m) <= 0.05
    assert math.hypot(*(rev.position_ned[:2] - first.position_ned[:2])) <= 0.1


def test_a_move_alone_revises_the_object():
    """Same height and footprint, centre 0.4 m north: beyond revision_position_m (0.1) only."""
    moved = [dict(ONE_BOX[0], n=12.4)]
    first, events = _raised_then(moved)
    assert len(events) == 1 and events[0].revision == 1
    assert abs(events[0].position_ned[0] - first.position_ned[0] - 0.4) < 0.1


def test_a_part_absorbed_while_its_object_moves_on_is_never_a_second_trigger():
    """The realistic survey's 6 m wreck, mapped in pieces: an object raised from a small part P; the next
    look finds a larger part A1 within the gate (P absorbed, the object revised to A1); the next a still
    larger A2 within the gate of A1 but beyond it from P, with P still there. Matched against where the
    object is now (A2's centre and box), P is 1.25 m away and boxes 0.55 m apart: before the extent it
    was raised as a second trigger of the same wreck (make demo, seed 42: trg-0008, at trg-0007's first
    position). Every part ever matched to the object stays it."""
    clean = dict(clutter=0, noise=0.0, ramps=False, coverage=1.0, trend=(0.0, 0.0, 0.0), seed=5)

    def box(n, half):
        side = 2 * half
        return {"shape": "box", "n": n, "e": 10.0, "length": side, "width": side, "yaw": 0.0, "h": 0.3}

    p, a1, a2 = box(10.0, 0.15), box(10.8, 0.35), box(11.25, 0.6)
    tracker = ObjectTracker()
    first = tracker.update(make_map([p], **clean)[0], VEHICLE, 1)
    assert len(first) == 1 and first[0].is_new
    second = tracker.update(make_map([p, a1], **clean)[0], VEHICLE, 2)
    assert [ev.is_new for ev in second] == [False], second  # A1 revises it, P is absorbed
    assert abs(second[0].position_ned[0] - 10.8) < 0.1
    third = tracker.update(make_map([p, a2], **clean)[0], VEHICLE, 3)
    assert [ev.is_new for ev in third] == [False], [(ev.trigger_id, ev.position_ned[:2]) for ev in third]
    assert abs(third[0].position_ned[0] - 11.25) < 0.1 and third[0].trigger_id == first[0].trigger_id
    assert len(tracker.objects) == 1


@pytest.mark.parametrize("width", [1, 2, 9, 81])
def test_row_nanmedian_is_numpys_nanmedian(width):
    """The background's median of block medians: np.nanmedian (the oracle) row by row, with rows of every
    count of finite values, all-NaN ones included (NaN), odd and even counts."""
    import warnings

    rng = np.random.default_rng(width)
    x = rng.normal(0.0, 0.3, (500, width))
    x[rng.random(x.shape) < rng.random((500, 1))] = np.nan  # each row its own share of NaN
    x[:5] = np.nan
    x[5:10] = np.round(x[5:10], 1)  # ties
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        expected = np.nanmedian(x, axis=1)
    np.testing.assert_array_equal(row_nanmedian(x), expected)
