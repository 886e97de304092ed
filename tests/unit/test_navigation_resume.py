"""A navigation restarted within a dive resumes its dead reckoning from the durable state, with an honest
σ for the gap; a state of another dive, or too old, is not resumed; a bad state file is a typed error."""

from __future__ import annotations

import math
import sqlite3

import numpy as np
import pytest

from schemas.errors import FlsightError
from services.navigation.core import Navigator, NavigatorConfig, NavSnapshot
from services.navigation.store import (
    KIND,
    NavStateStore,
    NavStateStoreError,
    StoredState,
    decide_resume,
    format_stamp,
)
from tests.simnav import feed, sensor_events, straight_run

NS = 1_000_000_000
MS = 1_000_000
DIVE = "20260101T000000Z-ab12"


def _leg(nav: Navigator, t0_s: float, t1_s: float, speed: float = 1.2, yaw: float = 0.4) -> None:
    """Attitude at 20 Hz, DVL at 5 Hz, straight at ``speed`` (m/s) on ``yaw`` (rad), [t0, t1)."""
    for k in range(round(t0_s * 20), round(t1_s * 20)):
        t = k * 50 * MS
        nav.add_attitude(t, 0.0, 0.0, yaw)
        if k % 4 == 0:
            nav.add_dvl(t, (speed, 0.0, 0.0), True, frame="body")


def _snapshot_at(t_s: float) -> NavSnapshot:
    nav = Navigator()
    _leg(nav, 0.0, t_s)
    return nav.snapshot()


# ------------------------------------------------------------------------------ the store


def test_store_round_trip_is_exact_and_keeps_one_row(tmp_path):
    path = tmp_path / "nav.sqlite"
    first, second = _snapshot_at(10.0), _snapshot_at(20.0)
    with NavStateStore(path) as store:
        assert store.load() is None
        store.save(DIVE, first, written_ns=5 * NS)
        store.save(DIVE, second, written_ns=7 * NS)
    with NavStateStore(path) as store:
        stored = store.load()
    assert stored == StoredState(DIVE, 7 * NS, second)  # every float back bit for bit
    db = sqlite3.connect(path)
    assert db.execute("SELECT COUNT(*) FROM nav_state").fetchone() == (1,)
    assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    assert db.execute("SELECT value FROM meta WHERE key = 'kind'").fetchone() == (KIND,)
    north, east, stamp = db.execute("SELECT north, east, stamp_ns FROM nav_state").fetchone()
    assert (north, east, stamp) == (second.position_ned[0], second.position_ned[1], second.stamp_ns)
    db.close()


def test_a_state_of_this_dive_is_resumed_one_of_another_dive_is_not():
    stored = StoredState(DIVE, 100 * NS, _snapshot_at(10.0))
    same = decide_resume(stored, DIVE, max_age_s=120.0, now_ns=110 * NS)
    assert same.reason == "resume" and same.snapshot is stored.snapshot
    assert "written 10.0 s ago" in same.message
    other = decide_resume(stored, "20260102T000000Z-cd34", max_age_s=120.0, now_ns=110 * NS)
    assert other.reason == "other_dive" and other.snapshot is None
    assert DIVE in other.message and "20260102T000000Z-cd34" in other.message and "origin" in other.message
    none = decide_resume(None, DIVE, max_age_s=120.0)
    assert none.reason == "no_state" and none.snapshot is None


def test_a_state_older_than_the_limit_is_not_resumed():
    stored = StoredState(DIVE, 100 * NS, _snapshot_at(10.0))
    old = decide_resume(stored, DIVE, max_age_s=120.0, now_ns=(100 + 121) * NS)
    assert old.reason == "too_old" and old.snapshot is None
    assert "121.0 s ago" in old.message and "resume_max_age_s = 120 s" in old.message
    assert decide_resume(stored, DIVE, max_age_s=120.0, now_ns=(100 + 119) * NS).reason == "resume"


def test_a_corrupt_file_is_a_typed_error_naming_it(tmp_path):
    path = tmp_path / "garbage.sqlite"
    path.write_bytes(b"this is not SQLite at all\x00" * 200)
    with pytest.raises(NavStateStoreError, match="garbage.sqlite") as info:
        NavStateStore(path)
    assert isinstance(info.value, FlsightError)
    assert path.read_bytes().startswith(b"this is not SQLite")  # left as it was


@pytest.mark.parametrize(
    "script",
    [
        "CREATE TABLE points (n REAL, e REAL)",  # some other database
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT);"
        "INSERT INTO meta VALUES ('schema_version', '1')",
    ],  # the second looks like a flsight map (meta, schema version 1) but is not a navigation state
)
def test_a_foreign_database_is_refused_and_left_untouched(tmp_path, script):
    path = tmp_path / "map.sqlite"
    db = sqlite3.connect(path)
    db.executescript(script)
    db.close()
    with pytest.raises(NavStateStoreError, match="map.sqlite.*not a flsight navigation state file"):
        NavStateStore(path)
    db = sqlite3.connect(path)
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    db.close()
    assert "nav_state" not in tables


def test_another_schema_version_and_a_malformed_row_are_typed_errors(tmp_path):
    path = tmp_path / "nav.sqlite"
    with NavStateStore(path) as store:
        store.save(DIVE, _snapshot_at(10.0))
    db = sqlite3.connect(path)
    db.execute("UPDATE nav_state SET snapshot = '{\"stamp_ns\": 1}'")
    db.commit()
    with NavStateStore(path) as store, pytest.raises(NavStateStoreError, match="nav.sqlite.*malformed"):
        store.load()
    db.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    db.commit()
    db.close()
    with pytest.raises(NavStateStoreError, match="nav.sqlite.*schema version 99"):
        NavStateStore(path)


def test_format_stamp():
    assert format_stamp(1_767_225_605_200_000_000) == "2026-01-01T00:00:05.200Z"


# ------------------------------------------------------------------------------ the resume


def test_killed_halfway_a_resumed_navigator_ends_within_its_sigma_of_the_unkilled_run(tmp_path):
    """Straight run: one navigator sees it all; another is 'killed' at 45 s (its store not closed, as
    after kill -9), a new one resumes from the store 3 s of samples later and runs to the end."""
    sim = straight_run()
    kill_ns, restart_ns = sim.stamp_ns(45.0), sim.stamp_ns(48.0)
    unkilled, killed = Navigator(), Navigator()
    path = tmp_path / "nav.sqlite"
    store = NavStateStore(path)
    events = list(sensor_events(sim))
    for ev in events:
        feed(unkilled, ev)
        if ev.stamp_ns <= kill_ns:
            feed(killed, ev)
            if type(ev).__name__ == "DvlSample":
                store.save(DIVE, killed.snapshot())  # what the service does after each DVL sample
    before = killed.state_at(kill_ns)
    del killed, store  # kill -9: no teardown, nothing closed

    with NavStateStore(path) as reopened:
        decision = decide_resume(reopened.load(), DIVE, max_age_s=120.0)
    assert decision.reason == "resume"
    resumed, fresh = Navigator(), Navigator()
    resumed.resume(decision.snapshot, max_gap_s=120.0)
    for ev in events:
        if ev.stamp_ns >= restart_ns:
            feed(resumed, ev)
            feed(fresh, ev)  # what happened before: a restart from the origin
    out = resumed.resume_outcome
    assert out.resumed and out.reason == "resumed" and resumed.events["resumed"] == 1
    assert 3.0 <= out.gap_s < 3.3  # the kill, plus the DVL period the stored state lagged
    assert out.sigma_m == pytest.approx(2.5 * out.gap_s, rel=0.02)  # resume_speed_bound_mps × gap

    end = int(sim.ping_stamps_ns[-1])
    a, b, c = unkilled.state_at(end), resumed.state_at(end), fresh.state_at(end)
    assert a.valid and b.valid and c.valid
    truth = np.asarray(sim.true_state(np.array([sim.time_s(end)])).position_ned)[0]
    err = float(np.linalg.norm((b.position_ned - a.position_ned)[:2]))
    sigma = math.sqrt(max(np.linalg.eigvalsh(b.position_cov[:2, :2])))
    err_truth = float(np.linalg.norm((b.position_ned - truth)[:2]))
    travelled = float(np.linalg.norm(truth[:2]))
    print(
        f"resume after a {out.gap_s:.2f} s gap at {format_stamp(out.from_stamp_ns)}: "
        f"σ {out.sigma_m:.2f} m at the resume; at the end ({travelled:.1f} m out) "
        f"|resumed - unkilled| {err:.3f} m, σ {sigma:.2f} m "
        f"({err / sigma:.3f} σ); |resumed - truth| {err_truth:.3f} m; a restart from the origin "
        f"{np.linalg.norm((c.position_ned - truth)[:2]):.1f} m off"
    )
    assert err < sigma and err_truth < 3 * sigma
    assert before.valid and float(np.linalg.norm(before.position_ned[:2])) > 60.0  # it had come far
    assert float(np.linalg.norm((c.position_ned - truth)[:2])) > 60.0  # the origin restart is that far off
    assert b.distance_travelled_m > a.distance_travelled_m - 1.0  # the path length carries on too
    assert resumed.rejections == {}


def test_a_gap_longer_than_the_dvl_hold_stops_the_position_and_still_covers_the_truth():
    """Down for 30 s (the hold is 10 s): the chain carries the stored velocity 10 s, then the position
    stops; σ grows 2.5 m/s × 30 s, so the vehicle's 36 m of unseen travel lie within it."""
    cfg = NavigatorConfig(dvl_dropout_hold_s=10.0)
    nav = Navigator(cfg)
    _leg(nav, 0.0, 20.0)
    snap = nav.snapshot()
    resumed = Navigator(cfg)
    resumed.resume(snap, max_gap_s=120.0)
    _leg(resumed, 20.0 + 30.0, 60.0)
    out = resumed.resume_outcome
    assert out.resumed and out.gap_s == pytest.approx(30.2, abs=0.01)
    s = resumed.state_at(60 * NS - 50 * MS)
    truth = 1.2 * (60.0 - 0.05) * np.array([math.cos(0.4), math.sin(0.4)])
    err = float(np.linalg.norm(s.position_ned[:2] - truth))
    sigma = math.sqrt(s.position_cov[0, 0])
    assert 20.0 < err < sigma  # the unseen 20 s after the hold, honestly inside σ (≈ 75 m)
    assert s.velocity_valid and not s.valid and s.invalid_reason == "position_sigma"  # σ over 20 m


def test_a_gap_over_the_limit_starts_from_the_origin_flagged_invalid_until_a_fix():
    # issue 17 item 5: never silently from the origin
    resumed = Navigator(NavigatorConfig(origin_lat_deg=43.0, origin_lon_deg=5.0))
    resumed.resume(_snapshot_at(20.0), max_gap_s=60.0)
    _leg(resumed, 100.0, 110.0)
    out = resumed.resume_outcome
    assert not out.resumed and out.reason == "too_old" and out.gap_s > 60.0
    assert resumed.events["resume_discarded:too_old"] == 1
    s = resumed.state_at(109 * NS)
    assert float(np.linalg.norm(s.position_ned[:2])) < 1.2 * 9.0 + 0.1  # integrated from the origin
    assert not s.valid and s.invalid_reason == "restart_without_state"
    # a fix far from where the origin start puts the vehicle (300 m): not gated out, it *is* the position
    north, east = 300.0, -40.0
    lat, lon = resumed.origin.to_geodetic(north, east)
    assert resumed.add_position_fix(110 * NS, float(lat), float(lon), 2.0) == "reanchored"
    assert resumed.events["fix_after_restart"] == 1 and resumed.unanchored is None
    _leg(resumed, 110.0, 115.0)
    s = resumed.state_at(114 * NS)
    assert s.valid, s.invalid_reason
    along = 1.2 * 4.0 * np.array([math.cos(0.4), math.sin(0.4)])
    np.testing.assert_allclose(s.position_ned[:2], np.array([north, east]) + along, atol=0.05)
    assert math.sqrt(s.position_cov[0, 0]) == pytest.approx(2.0, abs=0.3)  # the fix's σ, grown 4 s


def test_a_restart_without_state_keeps_the_dives_geodetic_origin_so_a_fix_lands_in_its_frame():
    """The dive's stored state is too old to carry on from, but its origin (the map's frame) still holds:
    a fix then places the vehicle in that frame, where the dive's map is, not in a new frame under the
    restart's origin-based position."""
    from services.common.geodesy import GeoOrigin

    home = GeoOrigin(43.0, 5.0)
    first = Navigator()
    lat, lon = home.to_geodetic(0.0, 0.0)
    first.add_position_fix(0, float(lat), float(lon), 1.0)  # the dive's origin, from its first fix
    _leg(first, 0.0, 20.0)
    snap = first.snapshot()
    assert (snap.origin_lat_deg, snap.origin_lon_deg) == pytest.approx((43.0, 5.0), abs=1e-9)
    restarted = Navigator()
    restarted.require_fix(snapshot=snap)
    assert restarted.origin_source == "resumed" and restarted.origin == first.origin
    _leg(restarted, 100.0, 105.0)
    north, east = 80.0, 35.0  # where the vehicle really is in the dive's frame
    lat, lon = home.to_geodetic(north, east)
    assert restarted.add_position_fix(105 * NS, float(lat), float(lon), 1.0) == "reanchored"
    s = restarted.state_at(105 * NS)
    assert s.valid
    np.testing.assert_allclose(s.position_ned[:2], [north, east], atol=0.05)


def test_an_operator_reset_accepts_the_origin_after_a_restart_without_state():
    nav = Navigator()
    nav.require_fix()
    _leg(nav, 0.0, 5.0)
    assert nav.state_at(4 * NS).invalid_reason == "restart_without_state"
    nav.operator_reset()
    assert nav.state_at(4 * NS).valid and nav.events["operator_reset"] == 1


def test_a_dvl_clock_behind_the_stored_state_keeps_the_position_and_forgets_the_velocity():
    snap = _snapshot_at(20.0)
    resumed = Navigator()
    resumed.resume(snap, max_gap_s=120.0)
    _leg(resumed, 5.0, 10.0)  # the sensors' clock starts again earlier (a bridge restarted a replay)
    out = resumed.resume_outcome
    assert out.resumed and out.reason == "resumed_clock_back" and out.gap_s < 0
    s = resumed.state_at(9 * NS)
    carried = np.asarray(snap.position_ned) + 1.2 * 4.0 * np.array([math.cos(0.4), math.sin(0.4), 0.0])
    assert np.allclose(s.position_ned, carried, atol=0.05)
    assert math.sqrt(s.position_cov[0, 0]) >= 5.0 * 5.0  # max_speed_mps × max_clock_jump_s


def test_resume_comes_first_and_refuses_a_bad_snapshot():
    nav = Navigator()
    _leg(nav, 0.0, 1.0)
    with pytest.raises(RuntimeError, match="before the first sample"):
        nav.resume(_snapshot_at(2.0))
    good = _snapshot_at(2.0)
    bad = NavSnapshot(
        **{**{f: getattr(good, f) for f in good.__slots__}, "position_ned": (math.nan, 0.0, 0.0)}
    )
    with pytest.raises(ValueError, match="position_ned"):
        Navigator().resume(bad)
    assert Navigator().snapshot() is None


def test_resume_speed_bound_is_a_setting():
    snap = _snapshot_at(20.0)
    for bound in (1.0, 4.0):
        nav = Navigator(NavigatorConfig(resume_speed_bound_mps=bound))
        nav.resume(snap)
        _leg(nav, 25.0, 26.0)
        assert nav.resume_outcome.sigma_m == pytest.approx(bound * 5.2, rel=0.02)
