"""Scoring the obstacle tracker against the per-ping echo truth (services/tracker_truth.py), on hand-built
truth and tracks whose answers are worked out here: an exact RMSE, the gate's edge, a false track, the
turning split, and the prediction read from a real tracker's step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.obstacle_tracker.track_types import PredictionError, TrackerStep, TrackState
from services.obstacle_tracker.tracking import ConstantVelocityPredictor, Measurement, Scan, Tracker
from services.sensor_bridge.sim.truth import ObjectEcho, PingTruth
from services.tracker_truth import (
    GATE_RESOLUTION_CELLS,
    ImageGeometry,
    TrackAtPing,
    TruthScoreError,
    TruthScorer,
    associate,
    tracks_at_ping,
)

# 200 rows over 1..21 m: a 0.1 m range cell; 11 beams 0.02 rad apart, each 0.01 rad wide
GEOM = ImageGeometry(1.0, 21.0, 200, tuple(np.linspace(-0.1, 0.1, 11)), 0.01)
MODELS = ("nav_aided", "constant_velocity")


def echo(object_id: str, range_m: float, rows: list[int], beam: int = 5, clutter: bool = False) -> ObjectEcho:
    """An echo at ``range_m`` on beam ``beam`` (azimuth (beam - 5) * 0.02 rad) covering ``rows``."""
    cells = np.array([(r, beam) for r in rows])
    return ObjectEcho(
        object_id, clutter, 1.0, range_m, (beam - 5) * 0.02, np.zeros(3), cells,
        (min(rows), max(rows), beam, beam), len(rows),
    )  # fmt: skip


def truth(seq: int, *objects: ObjectEcho, range_scale: float = 1.0) -> PingTruth:
    return PingTruth(
        seq, seq * 100_000_000, np.zeros(3), np.eye(3), tuple(objects), np.full(11, np.nan),
        np.full(11, np.nan), range_scale,
    )  # fmt: skip


# the object: its centroid at 10 m on the centre beam, over rows 89 and 90 (centres 9.95 and 10.05 m)
MINE = echo("mine", 10.0, [89, 90])


def track(tid: int, r: float, pr: float = math.nan, a: float = 0.0, status: str = "confirmed") -> TrackAtPing:
    return TrackAtPing(tid, status, r, a, pr, 0.0 if math.isfinite(pr) else math.nan)


def test_resolution_cell_is_range_cell_and_beam_width_at_range() -> None:
    # at 10 m: range cell 0.1 m, beam 10 m x 0.01 rad = 0.1 m
    assert GEOM.range_cell_m == pytest.approx(0.1)
    assert float(GEOM.resolution_m(10.0)) == pytest.approx(math.sqrt(0.02))


def test_gate_edge_three_resolution_cells_from_the_footprint() -> None:
    # nearest footprint cell centre: 10.05 m on the track's own beam, so the distance is r - 10.05;
    # the gate 3 hypot(0.1, 0.01 r): 0.4339 m at 10.45 m (0.40 away: on), 0.4361 m at 10.55 m (0.50: off)
    assert GATE_RESOLUTION_CELLS == 3.0
    on = associate([track(1, 10.45), track(2, 10.55)], truth(0, MINE), GEOM, GATE_RESOLUTION_CELLS)
    assert on == {1: "mine"}


def test_tentative_tracks_are_not_associated() -> None:
    assert associate([track(1, 10.0, status="tentative")], truth(0, MINE), GEOM, 3.0) == {}


def test_a_track_between_two_echoes_goes_to_the_nearer_footprint() -> None:
    far = echo("rock", 10.6, [95, 96])  # rows 95-96: 10.55 and 10.65 m
    # at 10.35 m: 0.30 from the mine's 10.05 m, 0.20 from the rock's 10.55 m; both within 0.43 m
    on = associate([track(1, 10.35)], truth(0, MINE, far), GEOM, 3.0)
    assert on == {1: "rock"}


def test_prediction_rmse_exact_against_the_echo_centroid() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    # nav-aided predicted 0.3 m then 0.4 m beyond the centroid along the beam; constant velocity 0.1, 0.2
    s.add(
        0,
        truth(0, MINE),
        0.0,
        {"nav_aided": [track(1, 10.0, 10.3)], "constant_velocity": [track(7, 10.0, 9.9)]},
    )
    s.add(
        1,
        truth(1, MINE),
        0.0,
        {"nav_aided": [track(1, 10.0, 9.6)], "constant_velocity": [track(7, 10.0, 10.2)]},
    )
    r = s.result()
    na, cv = math.sqrt((0.3**2 + 0.4**2) / 2), math.sqrt((0.1**2 + 0.2**2) / 2)
    assert r["prediction_rmse_truth_m"]["nav_aided"] == pytest.approx(na, abs=1e-4)
    assert r["prediction_rmse_truth_m"]["constant_velocity"] == pytest.approx(cv, abs=1e-4)
    assert r["prediction_ratio_truth"]["nav_aided_over_constant_velocity"] == pytest.approx(na / cv, abs=2e-3)
    (obj,) = r["objects"]
    assert obj["id"] == "mine" and obj["in_view_pings"] == 2 and obj["tracked_pings"] == 2
    assert obj["track_ids"] == [1]  # the published model's only
    assert obj["prediction_rmse_m"]["nav_aided"] == pytest.approx(na, abs=1e-4)
    # the footprint's farthest cell centre is 0.05 m from the centroid
    assert obj["echo_extent_m"] == pytest.approx(0.05, abs=1e-3)
    assert r["false_tracks"] == 0 and r["turning_pings"] == 0
    assert r["prediction_rmse_truth_m"]["nav_aided_turning"] is None


def test_prediction_across_the_beam_is_a_fan_plane_distance() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    # predicted at 10 m, azimuth 0.03 rad: 2 * 10 * sin(0.015) from the centroid at (10 m, 0)
    t = TrackAtPing(1, "confirmed", 10.0, 0.0, 10.0, 0.03)
    s.add(0, truth(0, MINE), 0.0, {"nav_aided": [t]})
    assert s.result()["prediction_rmse_truth_m"]["nav_aided"] == pytest.approx(20 * math.sin(0.015), abs=1e-4)


def test_range_scale_moves_the_centroid_into_image_ranges() -> None:
    # a true 10 m echo drawn at 10.2 m (image / geometric range 1.02); predicted at 10.2 m: no error
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    s.add(
        0,
        truth(0, echo("mine", 10.0, [91, 92]), range_scale=1.02),
        0.0,
        {"nav_aided": [track(1, 10.2, 10.2)]},
    )
    assert s.result()["prediction_rmse_truth_m"]["nav_aided"] == pytest.approx(0.0, abs=1e-9)


def test_false_track_is_on_an_object_under_half_its_confirmed_pings() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    far = 15.0  # 5 m from the footprint
    # track 1 on the mine 3 of 3 pings; track 2 never; track 3 on it 1 of 3 (false); track 4 2 of 3 (not)
    pings = [
        [track(1, 10.0), track(2, far), track(3, 10.0), track(4, 10.0)],
        [track(1, 10.0), track(2, far), track(3, far), track(4, 10.0)],
        [track(1, 10.0), track(2, far), track(3, far), track(4, far), track(5, far, status="tentative")],
    ]
    for k, ts in enumerate(pings):
        s.add(k, truth(k, MINE), 0.0, {"nav_aided": ts, "constant_velocity": [track(9, far)]})
    assert s.false_tracks("nav_aided") == [2, 3]
    r = s.result()
    assert r["false_tracks"] == 2
    assert r["false_tracks_per_600_pings"] == pytest.approx(400.0)  # 2 in 3 pings
    assert r["false_tracks_by_model"] == {"nav_aided": 2, "constant_velocity": 1}
    assert r["confirmed_tracks_by_model"] == {"nav_aided": 4, "constant_velocity": 1}
    (obj,) = r["objects"]
    assert obj["tracked_pings"] == 3 and obj["track_ids"] == [1, 3, 4]


def test_turning_split_by_the_true_yaw_rate() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    # 2 deg/s = 0.0349 rad/s: 0.03 rad/s is straight, -0.05 rad/s is a turn (the magnitude counts)
    for k, (rate, pr) in enumerate([(0.0, 10.1), (0.03, 10.2), (-0.05, 10.3)]):
        s.add(k, truth(k, MINE), rate, {"nav_aided": [track(1, 10.0, pr)]})
    r = s.result()
    assert r["turning_pings"] == 1 and r["prediction_pairs_truth"]["nav_aided_turning"] == 1
    assert r["prediction_rmse_truth_m"]["nav_aided_turning"] == pytest.approx(0.3, abs=1e-4)
    assert r["prediction_rmse_truth_m"]["nav_aided"] == pytest.approx(math.sqrt(0.14 / 3), abs=1e-4)


def test_object_out_of_view_counts_no_ping_and_tracked_needs_the_published_model() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    s.add(0, truth(0), 0.0, {"nav_aided": [track(1, 10.0)]})  # nothing in view: track 1 on nothing
    s.add(1, truth(1, MINE), 0.0, {"constant_velocity": [track(2, 10.0)]})  # only the baseline on it
    (obj,) = s.result()["objects"]
    assert obj["in_view_pings"] == 1 and obj["tracked_pings"] == 0 and obj["track_ids"] == []
    assert s.false_tracks("nav_aided") == [1] and s.false_tracks("constant_velocity") == []


def test_bad_inputs_are_typed_errors() -> None:
    with pytest.raises(TruthScoreError, match="beams"):
        ImageGeometry(1.0, 21.0, 200, (), 0.01)
    with pytest.raises(TruthScoreError, match="beamwidth"):
        ImageGeometry(1.0, 21.0, 200, (0.0,), 0.0)
    with pytest.raises(TruthScoreError, match="published"):
        TruthScorer(MODELS, "kalman", GEOM)
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    s.add(3, truth(3, MINE), 0.0, {})
    with pytest.raises(TruthScoreError, match="does not follow"):
        s.add(3, truth(3, MINE), 0.0, {})


def _state(tid: int, r: float, status: str, age: int, index: int) -> TrackState:
    return TrackState(tid, status, "nav_aided", r, 0.0, np.eye(2), 0.0, 0.0, 3, 0, age, False, index)


def test_prediction_read_from_a_step() -> None:
    # updated confirmed track: its PredictionError's prediction; missed one: its state (the prior);
    # confirmed this ping (no error: tentative when predicted): none; tentative and lost: left out
    step = TrackerStep(
        0,
        (
            _state(1, 10.0, "confirmed", 5, 0),
            _state(2, 12.0, "confirmed", 5, -1),
            _state(3, 14.0, "confirmed", 3, 1),
            _state(4, 16.0, "tentative", 2, 2),
            _state(5, 18.0, "lost", 9, -1),
        ),
        (),
        (PredictionError(0, 1, 0.2, False, 10.2, 0.01, 0),),
        (),
    )
    got = {t.track_id: t for t in tracks_at_ping(step)}
    assert sorted(got) == [1, 2, 3]
    assert (got[1].predicted_range_m, got[1].predicted_azimuth_rad) == (10.2, 0.01)
    assert (got[2].predicted_range_m, got[2].predicted_azimuth_rad) == (12.0, 0.0)
    assert not got[3].has_prediction and got[1].has_prediction


def test_prediction_of_a_real_tracker_step() -> None:
    # a constant-velocity tracker on a point receding 0.1 m a ping (1 m/s at 10 Hz), confirmed at 3 hits;
    # once confirmed, an update's prediction is the PredictionError's and a missed ping's the state
    tracker = Tracker(ConstantVelocityPredictor())
    R = np.diag([0.01**2, 0.001**2])
    steps = []
    for k in range(8):
        meas = (Measurement(10.0 + 0.1 * k, 0.0, R),) if k != 6 else ()
        steps.append(tracker.step(Scan(k * 100_000_000, meas)))
    (t5,) = tracks_at_ping(steps[5])
    (e5,) = steps[5].prediction_errors
    assert t5.predicted_range_m == e5.predicted_range_m
    # a well-settled constant-velocity filter predicts the next point, 10.5 m, within a few mm
    assert t5.predicted_range_m == pytest.approx(10.5, abs=0.01)
    (t6,) = tracks_at_ping(steps[6])  # no detection: the state is the prediction, near 10.6 m
    assert t6.predicted_range_m == steps[6].tracks[0].range_m
    assert t6.predicted_range_m == pytest.approx(10.6, abs=0.02)


def posed(seq: int, p, R, *objects: ObjectEcho) -> PingTruth:
    """A truth with the sonar at ``p`` (NED, m) turned by ``R`` (sonar axes: forward, starboard, down)."""
    return PingTruth(
        seq, seq * 100_000_000, np.asarray(p, float), np.asarray(R, float), tuple(objects),
        np.full(11, np.nan), np.full(11, np.nan), 1.0,
    )  # fmt: skip


def deep(o: ObjectEcho, down_m: float) -> ObjectEcho:
    """``o`` with its echo centroid ``down_m`` below the world origin."""
    return ObjectEcho(
        o.object_id, o.is_clutter, o.energy, o.range_m, o.azimuth_rad, np.array([0.0, 0.0, down_m]),
        o.cells, o.bbox, o.n_rays,
    )  # fmt: skip


def test_point_prediction_follows_the_world_point_under_the_track() -> None:
    # the sonar level (R = I), 1 m north between pings; the object's echo 3 m below it. The track's state
    # at 5 m, azimuth 0, lies on that plane 4 m ahead (3-4-5); one metre on it is sqrt(3² + 3²) ahead
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    obj0 = deep(echo("mine", 5.0, [39, 40]), 3.0)
    obj1 = deep(echo("mine", 4.0, [29, 30, 31, 32, 33]), 3.0)  # centroid 4.0 m; rows 3.95-4.35 m
    s.add(0, posed(0, [0, 0, 0], np.eye(3), obj0), 0.0, {"nav_aided": [track(1, 5.0)]})
    s.add(1, posed(1, [1, 0, 0], np.eye(3), obj1), 0.0, {"nav_aided": [track(1, 4.25, 4.3)]})
    r = s.result()
    assert r["prediction_rmse_truth_point_m"]["nav_aided"] == pytest.approx(4.3 - math.sqrt(18), abs=1e-4)
    assert r["prediction_rmse_truth_m"]["nav_aided"] == pytest.approx(0.3, abs=1e-4)  # from the centroid
    assert r["objects"][0]["prediction_rmse_point_m"]["nav_aided"] == pytest.approx(0.0574, abs=1e-4)


def test_point_prediction_in_a_turn() -> None:
    # the sonar yaws 0.1 rad to starboard in place: a point dead ahead at 10 m is now at azimuth -0.1 rad
    c, sn = math.cos(0.1), math.sin(0.1)
    R1 = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])  # the sonar's forward axis (c, s, 0)
    port = echo("mine", 10.0, [89, 90], beam=0)  # beam 0: azimuth -0.1 rad
    for predicted_az, want in ((-0.1, 0.0), (0.0, 20 * math.sin(0.05))):
        s = TruthScorer(MODELS, "nav_aided", GEOM)
        s.add(0, posed(0, [0, 0, 0], np.eye(3), MINE), 0.0, {"nav_aided": [track(1, 10.0)]})
        t1 = TrackAtPing(1, "confirmed", 10.0, -0.1, 10.0, predicted_az)
        s.add(1, posed(1, [0, 0, 0], R1, port), 0.06, {"nav_aided": [t1]})
        r = s.result()
        assert r["prediction_rmse_truth_point_m"]["nav_aided"] == pytest.approx(want, abs=1e-4)
        assert r["prediction_rmse_truth_point_m"]["nav_aided_turning"] == pytest.approx(want, abs=1e-4)


def test_point_prediction_needs_the_previous_ping() -> None:
    s = TruthScorer(MODELS, "nav_aided", GEOM)
    s.add(0, truth(0, MINE), 0.0, {"nav_aided": [track(1, 10.0)]})
    s.add(2, truth(2, MINE), 0.0, {"nav_aided": [track(1, 10.0, 10.1)]})  # ping 1 missing: no anchor
    r = s.result()
    assert (
        r["prediction_pairs_truth_point"]["nav_aided"] == 0 and r["prediction_pairs_truth"]["nav_aided"] == 1
    )
