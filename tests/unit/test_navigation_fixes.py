"""Position fixes: the geodetic origin, Kalman updates of the dead-reckoned position, outliers, and
navigation from fixes alone.

Expected positions come from :class:`~services.common.geodesy.GeoOrigin` (pyproj) and closed-form
tracks; the filter's steady state from scipy's discrete Riccati solver, not from the navigator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from services.common.geodesy import GeoOrigin
from services.navigation.core import Navigator, NavigatorConfig, NavInputError

T0 = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
S = 1_000_000_000
ATT_NS = 50_000_000
HOME = GeoOrigin(43.2951, 5.3739)  # off Marseille


def _fix(nav: Navigator, t_ns: int, north: float, east: float, sigma: float, origin: GeoOrigin = HOME):
    lat, lon = origin.to_geodetic(north, east)
    return nav.add_position_fix(T0 + t_ns, float(lat), float(lon), sigma)


def _in_frame(nav: Navigator, north: float, east: float) -> np.ndarray:
    """A true position (m in HOME's frame) in the navigator's frame: its origin is where the first fix put
    it, off HOME by that fix's error (and by where the chain was then)."""
    lat, lon = HOME.to_geodetic(north, east)
    return np.array([float(c) for c in nav.origin.to_local(float(lat), float(lon))])


def _attitude(nav: Navigator, seconds: float, yaw=lambda t: 0.0) -> None:
    for i in range(int(seconds * S / ATT_NS) + 1):
        nav.add_attitude(T0 + i * ATT_NS, 0.0, 0.0, yaw(i * ATT_NS / S))


def test_the_first_fix_is_the_origin_and_a_later_one_lands_where_geoorigin_puts_it():
    nav = Navigator(NavigatorConfig())
    _attitude(nav, 20.0)
    assert nav.origin is None and nav.state_at(T0).origin_lat_deg is None
    assert _fix(nav, 0, 0.0, 0.0, 1.0) == "origin"
    assert (nav.origin.lat_deg, nav.origin.lon_deg) == pytest.approx((HOME.lat_deg, HOME.lon_deg), abs=1e-12)
    assert nav.origin_source == "fix"
    # a fix 10 s later, 30 m north-east, far more precise than what 10 s at up to 5 m/s allow: the
    # position is the fix, at the local north/east an independent GeoOrigin gives for its lat/lon
    lat, lon = HOME.to_geodetic(21.2, 21.2)
    assert nav.add_position_fix(T0 + 10 * S, float(lat), float(lon), 0.01) == "updated"
    n, e = GeoOrigin(HOME.lat_deg, HOME.lon_deg).to_local(float(lat), float(lon))
    s = nav.state_at(T0 + 10 * S)
    np.testing.assert_allclose(s.position_ned[:2], [float(n), float(e)], atol=1e-3)
    assert (s.origin_lat_deg, s.origin_lon_deg) == (nav.origin.lat_deg, nav.origin.lon_deg)


def test_a_first_fix_after_the_chain_moved_places_the_origin_under_the_chain_not_at_the_fix():
    """200 m of dead reckoning north-east, then the first fix: the frame the chain (and a map built in it)
    uses does not move; the origin is where (0, 0) of that frame is on the Earth."""
    nav = Navigator(NavigatorConfig())
    for i in range(int(100 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, math.radians(45.0))
        if t_ns % (200 * 10**6) == 0:
            nav.add_ground_velocity(T0 + t_ns, [2.0, 0.0, 0.0], frame="body", velocity_cov=np.eye(3) * 1e-8)
    p = nav.state_at(T0 + 100 * S).position_ned[:2]
    np.testing.assert_allclose(p, [200 / math.sqrt(2)] * 2, atol=1e-3)
    lat, lon = 43.5, 5.5
    assert nav.add_position_fix(T0 + 100 * S, lat, lon, 2.0) == "origin"
    n, e = GeoOrigin(nav.origin.lat_deg, nav.origin.lon_deg).to_local(lat, lon)
    np.testing.assert_allclose([float(n), float(e)], p, atol=1e-3)
    assert abs(nav.origin.lat_deg - lat) > 1e-3  # 141 m south of the fix: not the fix
    s = nav.state_at(T0 + 100 * S)
    np.testing.assert_allclose(s.position_ned[:2], p, atol=1e-6)
    # the fix is what places the frame on the Earth: the position is known as well as it, no better
    assert math.sqrt(s.position_cov[0, 0]) == pytest.approx(2.0, rel=0.01)


def test_a_declared_origin_is_kept_and_the_first_fix_sets_the_start_in_it():
    cfg = NavigatorConfig(origin_lat_deg=HOME.lat_deg, origin_lon_deg=HOME.lon_deg)
    nav = Navigator(cfg)
    assert nav.origin_source == "config" and nav.state_at(T0).origin_lat_deg == HOME.lat_deg
    _attitude(nav, 5.0)
    assert _fix(nav, 0, -120.0, 35.0, 0.5) == "updated"  # not 'origin': the settings gave it
    assert (nav.origin.lat_deg, nav.origin.lon_deg) == (HOME.lat_deg, HOME.lon_deg)
    s = nav.state_at(T0)
    np.testing.assert_allclose(s.position_ned[:2], [-120.0, 35.0], atol=1e-3)


def test_origin_settings_come_in_pairs():
    with pytest.raises(ValueError, match="together"):
        NavigatorConfig(origin_lat_deg=43.0)


def test_an_outlier_fix_is_rejected_counted_and_changes_nothing():
    nav = Navigator(NavigatorConfig())
    _attitude(nav, 12.0)
    for k in range(10):
        _fix(nav, k * S, 1.0 * k, 0.0, 0.5)
    before = nav.state_at(T0 + 10 * S + S // 2)
    sigma = math.sqrt(before.position_cov[0, 0])
    with pytest.raises(NavInputError) as e:
        _fix(nav, 10 * S, 10.0 + 30.0, 0.0, 0.5)  # 30 m off at a σ of about 1 m
    assert (e.value.stream, e.value.reason) == ("position", "outlier")
    assert "σ from the predicted position" in str(e.value)
    assert nav.rejections_by_stream[("position", "outlier")] == 1
    after = nav.state_at(T0 + 10 * S + S // 2)
    np.testing.assert_array_equal(after.position_ned[:2], before.position_ned[:2])
    # one within the gate still counts: 3 σ of the innovation (σ_pred and the fix's in quadrature)
    s_inn = math.hypot(sigma, 0.5)
    assert _fix(nav, 11 * S, 11.0 + 3.0 * s_inn, 0.0, 0.5) == "updated"


def test_consecutive_outliers_reanchor_the_position_at_the_fixes():
    nav = Navigator(NavigatorConfig(fix_reanchor_after=3))
    _attitude(nav, 12.0)
    for k in range(4):
        _fix(nav, k * S, 0.0, 0.0, 0.5)
    for k in range(4, 7):
        with pytest.raises(NavInputError):
            _fix(nav, k * S, 500.0, 0.0, 0.5)
    assert _fix(nav, 7 * S, 500.0, 0.0, 0.5) == "reanchored"
    assert nav.events["fix_reanchor"] == 1
    np.testing.assert_allclose(nav.state_at(T0 + 7 * S).position_ned[:2], [500.0, 0.0], atol=1e-6)


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        ((math.nan, 5.0, 1.0), "non_finite"),
        ((43.0, math.inf, 1.0), "non_finite"),
        ((95.0, 5.0, 1.0), "out_of_range"),
        ((43.0, 5.0, 0.0), "out_of_range"),
        ((43.0, "5", 1.0), "bad_value"),
    ],
)
def test_a_bad_fix_is_rejected_by_reason(args, reason):
    nav = Navigator(NavigatorConfig())
    with pytest.raises(NavInputError) as e:
        nav.add_position_fix(T0, *args)
    assert (e.value.stream, e.value.reason) == ("position", reason)
    assert nav.origin is None and nav.accepted["position"] == 0


def test_a_duplicate_fix_stamp_is_rejected():
    nav = Navigator(NavigatorConfig())
    _attitude(nav, 1.0)
    _fix(nav, 0, 0.0, 0.0, 1.0)
    with pytest.raises(NavInputError) as e:
        _fix(nav, 0, 0.0, 0.0, 1.0)
    assert e.value.reason == "duplicate_stamp"


def _circle(t: np.ndarray, r: float, speed: float):
    w = speed / r
    return np.stack([r * np.sin(w * t), r * (1.0 - np.cos(w * t))], axis=-1)


def test_fixes_alone_on_a_circle_shrink_the_error_as_the_steady_state_filter_says():
    """Fixes at 1 Hz, σ 2 m, on a 60 m circle at 1 m/s, and nothing else but attitude. The constant-velocity
    filter's steady-state position σ at a fix is the discrete Riccati equation's (scipy) for
    F = [[1, T], [0, 1]], Q = q·[[T³/3, T²/2], [T²/2, T]], H = [1, 0], R = σ²: the navigator's own σ
    equals it, the error at the fixes shrinks to it (well below the fix's 2 m), and between the fixes
    the reported σ covers the error."""
    sigma, T, q = 2.0, 1.0, 0.01
    r, speed = 60.0, 1.0
    nav = Navigator(NavigatorConfig(fix_process_noise=q, history_s=1000.0))
    seconds = 400
    _attitude(nav, seconds, yaw=lambda t: math.remainder((speed / r) * t, 2 * math.pi))
    rng = np.random.default_rng(7)
    t_fix = np.arange(0, seconds + 1, T)
    truth = _circle(t_fix, r, speed)
    for k, t in enumerate(t_fix):
        noisy = truth[k] + rng.normal(0.0, sigma, 2)
        _fix(nav, int(t * S), float(noisy[0]), float(noisy[1]), sigma)
    F = np.array([[1.0, T], [0.0, 1.0]])
    Q = q * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]])
    H = np.array([[1.0, 0.0]])
    P_prior = solve_discrete_are(F.T, H.T, Q, np.array([[sigma**2]]))
    P_post = P_prior - P_prior @ H.T @ np.linalg.inv(H @ P_prior @ H.T + sigma**2) @ H @ P_prior
    sigma_ss = math.sqrt(P_post[0, 0])
    assert sigma_ss < 0.6 * sigma  # the shrinkage this test is about: 1.07 m from 2 m fixes
    warm = t_fix > 60
    err_fix, sig_fix = [], []
    for t, p in zip(t_fix[warm], [_in_frame(nav, *q) for q in truth[warm]], strict=True):
        s = nav.state_at(T0 + int(t * S))
        assert s.valid and s.velocity_source == "fixes"
        err_fix.append(s.position_ned[:2] - p)
        sig_fix.append(math.sqrt(s.position_cov[0, 0]))
    assert np.median(sig_fix) == pytest.approx(sigma_ss, rel=0.01)
    rms = float(np.sqrt(np.mean(np.square(err_fix))))  # per axis
    print(f"steady-state σ {sigma_ss:.3f} m (Riccati), per-axis RMS error at the fixes {rms:.3f} m")
    assert rms == pytest.approx(sigma_ss, rel=0.2)
    # between the fixes: interpolated, its σ a bound; 2-D normalised error below the χ²(2) 99.9 % point
    t_ping = np.arange(60.25, seconds - 1, 0.5)
    p_true = [_in_frame(nav, *q) for q in _circle(t_ping, r, speed)]
    nees, dvs = [], []
    for t, p in zip(t_ping, p_true, strict=True):
        s = nav.state_at(T0 + int(t * S))
        assert s.valid and not s.extrapolated
        d = s.position_ned[:2] - p
        nees.append(float(d @ np.linalg.solve(s.position_cov[:2, :2], d)))
        # the velocity: the filter's, along the circle's tangent, within 4 σ of its reported covariance
        dv = s.velocity_body[:2] - [speed, 0.0]  # the body moves along its own x on the circle
        assert np.all(np.abs(dv) < 4.0 * np.sqrt(np.diag(s.velocity_cov)[:2])), (t, dv)
        dvs.append(dv)
    print(f"velocity RMS error between the fixes {np.sqrt(np.mean(np.square(dvs))):.3f} m/s per axis")
    assert np.sqrt(np.mean(np.square(dvs))) < 0.25  # far better than the chord's 1.5 m/s
    assert np.mean(np.array(nees) > 13.8) < 0.01
    # consistent: a χ²(2)'s mean is 2; the circle's constant centripetal acceleration (0.017 m/s², not the
    # white noise the model has) makes the filter lag a little, the interpolation's bound makes up for it
    print(f"mean normalised squared error between the fixes {np.mean(nees):.2f} (χ²(2): 2)")
    assert 1.0 < np.mean(nees) < 2.6


def test_fixes_alone_past_the_last_fix_extrapolate_then_go_invalid():
    nav = Navigator(NavigatorConfig(nav_tolerance_s=5.0))
    _attitude(nav, 30.0)
    for k in range(2, 10):
        _fix(nav, k * S, 1.5 * k, 0.0, 0.5)
    s = nav.state_at(T0 + 11 * S)  # 2 s after the last fix: predicted along the velocity
    assert s.valid and s.extrapolated and s.extrapolated_s == pytest.approx(2.0)
    assert s.position_ned[0] == pytest.approx(1.5 * (11 - 2), abs=0.3)  # the first fix (2 s) is (0, 0)
    s2 = nav.state_at(T0 + 13 * S)
    assert s2.position_cov[0, 0] > s.position_cov[0, 0]
    assert nav.state_at(T0 + 15 * S).invalid_reason == "fix_silent"
    assert nav.state_at(T0 + S).invalid_reason == "no_dvl"  # before the first fix: nothing


def test_fixes_alone_with_a_coarse_sigma_are_invalid_by_max_position_sigma():
    nav = Navigator(NavigatorConfig(max_position_sigma_m=20.0))
    _attitude(nav, 5.0)
    for k in range(5):
        _fix(nav, k * S, 0.0, 0.0, 40.0)
    s = nav.state_at(T0 + 4 * S)
    assert not s.valid and s.invalid_reason == "position_sigma"


def test_fixes_bound_the_drift_of_a_biased_ground_velocity_and_its_sigma_stays_honest():
    """The GroundVelocity reads 5 % slow (0.95 m/s for a true 1 m/s north): alone, 20 m short after 400 s.
    With 1 Hz fixes of σ 1 m the error stays near a metre, and the reported σ, with the scale error's
    σ set to the bias's class (5 %), covers it (a scale error is a constant, so the covariance keeps its
    coherent growth across the fixes: the Schmidt update of Navigator._fix_update)."""
    nav = Navigator(NavigatorConfig(ground_velocity_scale_sigma_percent=5.0))
    err = []
    for i in range(int(400 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, 0.0)
        if t_ns % (200 * 10**6) == 0:
            nav.add_ground_velocity(T0 + t_ns, [0.95, 0.0, 0.0], frame="body")
        if t_ns % S == 0:
            truth = np.array([t, 0.0])
            noisy = truth + np.random.default_rng(i).normal(0.0, 1.0, 2)
            _fix(nav, t_ns, float(noisy[0]), float(noisy[1]), 1.0)
            if t > 100:
                s = nav.state_at(T0 + t_ns)
                assert s.valid and s.velocity_source == "velocity"
                err.append((s.position_ned[0] - _in_frame(nav, t, 0.0)[0]) / math.sqrt(s.position_cov[0, 0]))
    assert nav.accepted["position"] == 401 and not nav.rejections
    err = np.array(err)
    print(
        f"normalised along-track error at the fixes: mean {err.mean():.2f}, max |·| {np.abs(err).max():.2f}"
    )
    assert np.abs(err).max() < 4.0 and float(np.sqrt(np.mean(err**2))) < 2.0
    # without the fixes, the same velocity alone: 5 % of 400 m short
    alone = Navigator(NavigatorConfig())
    for i in range(int(400 * S / ATT_NS) + 1):
        alone.add_attitude(T0 + i * ATT_NS, 0.0, 0.0, 0.0)
        if i % 4 == 0:
            alone.add_ground_velocity(T0 + i * ATT_NS, [0.95, 0.0, 0.0], frame="body")
    assert alone.state_at(T0 + 400 * S).position_ned[0] == pytest.approx(380.0, abs=0.01)


def _gv_and_fixes(fix_first: bool) -> Navigator:
    """Attitude 20 Hz, a GroundVelocity at 5 Hz (east at 1 m/s) and a fix every second *at the same stamp*
    as a velocity sample, fed fix first or velocity first (a recording gives both per frame)."""
    nav = Navigator(NavigatorConfig())
    rng = np.random.default_rng(3)
    for i in range(int(60 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, math.pi / 2)
        calls = []
        if t_ns % (200 * 10**6) == 0:
            calls.append(lambda t_ns=t_ns: nav.add_ground_velocity(T0 + t_ns, [1.0, 0.0, 0.0], frame="body"))
        if t_ns % S == 0:
            noise = rng.normal(0.0, 0.5, 2)
            calls.append(lambda t_ns=t_ns, t=t, n=noise: _fix(nav, t_ns, n[0], t + n[1], 0.5))
        for call in reversed(calls) if fix_first else calls:
            call()
    return nav


def test_a_fix_and_a_velocity_of_the_same_stamp_may_come_in_either_order():
    a, b = _gv_and_fixes(fix_first=False), _gv_and_fixes(fix_first=True)
    for nav in (a, b):
        assert not nav.rejections and nav.accepted["position"] == 61 and nav.accepted["velocity"] == 301
    for t in (10.5, 30.1, 59.9):
        sa, sb = a.state_at(T0 + int(t * S)), b.state_at(T0 + int(t * S))
        assert sa.valid and sb.valid and sa.velocity_source == sb.velocity_source == "velocity"
        np.testing.assert_allclose(sa.position_ned[:2], [0.0, t], atol=1.5)  # east at 1 m/s, 0.5 m fixes
        # the two orders differ only in the order of two updates at one instant: millimetres
        np.testing.assert_allclose(sa.position_ned, sb.position_ned, atol=5e-3)
        np.testing.assert_allclose(sa.position_cov[:2, :2], sb.position_cov[:2, :2], rtol=0.02, atol=1e-6)
        # vertically nothing fixes the chain, so the one real difference shows: fix first, the segment
        # ending at the fix was integrated on the held velocity (a coast, var Δt²σ²) before the velocity
        # of that instant came, velocity first on the trapezoid of two samples (var Δt²σ²/2)
        assert sb.position_cov[2, 2] == pytest.approx(sa.position_cov[2, 2], rel=0.15)


def test_a_resumed_navigator_keeps_the_origin_of_the_frame_it_resumes_in():
    first = _gv_and_fixes(fix_first=False)
    snap = first.snapshot()
    assert (snap.origin_lat_deg, snap.origin_lon_deg) == (first.origin.lat_deg, first.origin.lon_deg)
    nav = Navigator(NavigatorConfig())
    nav.resume(snap)
    assert nav.origin == first.origin and nav.origin_source == "resumed"
    t_ns = 62 * S
    nav.add_attitude(T0 + t_ns, 0.0, 0.0, math.pi / 2)
    nav.add_ground_velocity(T0 + t_ns, [1.0, 0.0, 0.0], frame="body")
    # the next fix is an update in the same frame, not a new origin
    assert _fix(nav, t_ns, 0.0, 62.0, 0.5, origin=first.origin) == "updated"
    assert nav.state_at(T0 + t_ns).position_ned[1] == pytest.approx(62.0, abs=1.0)


def test_the_state_store_keeps_the_origin_and_reads_rows_written_before_it(tmp_path):
    import dataclasses
    import json
    import sqlite3

    from services.navigation.store import NavStateStore

    snap = _gv_and_fixes(fix_first=False).snapshot()
    path = tmp_path / "nav.sqlite"
    with NavStateStore(path) as store:
        store.save("dive-a", snap)
        assert store.load().snapshot == snap
    # a row as the store wrote it before the origin fields: no origin, still resumable
    old = {k: v for k, v in dataclasses.asdict(snap).items() if not k.startswith("origin_")}
    with sqlite3.connect(path) as db:
        db.execute("UPDATE nav_state SET snapshot = ? WHERE id = 1", (json.dumps(old),))
    with NavStateStore(path) as store:
        back = store.load().snapshot
    assert back.origin_lat_deg is None and back.origin_lon_deg is None
    assert back.position_ned == snap.position_ned


def test_a_lagged_fix_is_moved_along_the_dead_reckoning_and_fused_at_the_newest_node():
    """Fixes stamped 0.7 s before the velocity sample they come with (a recording's GPS age): each is
    older than the chain's newest node. They are taken (not behind_chain), and they hold a 3 % slow
    velocity to the true track (east at 1 m/s), the error within the reported σ's few multiples."""
    nav = Navigator(NavigatorConfig(ground_velocity_scale_sigma_percent=3.0))
    rng = np.random.default_rng(11)
    z = []
    for i in range(int(200 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, math.pi / 2)
        if t_ns % (200 * 10**6) == 0:
            nav.add_ground_velocity(T0 + t_ns, [0.97, 0.0, 0.0], frame="body")
        if t_ns % S == 0 and t >= 1.0:
            t_fix = t - 0.7
            n = rng.normal(0.0, 0.5, 2)
            _fix(nav, int(t_fix * S), n[0], t_fix + n[1], 0.5)
            s = nav.state_at(T0 + t_ns)
            if t > 30:
                z.append((s.position_ned[1] - _in_frame(nav, 0.0, t)[1]) / math.sqrt(s.position_cov[1, 1]))
    assert nav.accepted["position"] == 200 and not nav.rejections
    assert nav.events["fix_lagged"] == 200  # the first too: it sets the origin where the chain was then
    z = np.array(z)
    print(f"lagged fixes: normalised along-track error mean {z.mean():.2f}, max |·| {np.abs(z).max():.2f}")
    assert np.abs(z).max() < 4.0
    s = nav.state_at(T0 + 200 * S)
    assert abs(s.position_ned[1] - _in_frame(nav, 0.0, 200.0)[1]) < 1.0  # the velocity alone: 6 m short


def test_with_no_error_sources_a_fix_update_is_filterpys_kalman_update_of_the_position_rows():
    """The fix update (``Navigator._fix_update``) is a Schmidt-Kalman update: the position corrected, the
    velocity and the error sources' parameters *considered*. With every error source off it must equal,
    row for row on the position, filterpy's ``KalmanFilter.update`` of the joint ``[p, v]`` state with
    ``H = [I₂ 0]`` (a full update also corrects ``v``; the consider form leaves it: only rows 0-1 of
    ``P`` and ``x`` are compared)."""
    from filterpy.kalman import KalmanFilter

    from tests.unit.test_navigation_coast import QUIET

    cfg = {**QUIET, "dvl_velocity_sigma_mps": 0.02, "velocity_process_noise": 1e-3}
    nav = Navigator(NavigatorConfig(**cfg))
    _fix(nav, 0, 0.0, 0.0, 1.0)  # the origin
    for i in range(101):  # 20 s north-east at 1 m/s, DVL 5 Hz, turning slowly
        t = i * S // 5
        nav.add_attitude(T0 + t, 0.0, 0.0, 0.3 + 0.01 * i * 0.2)
        nav.add_dvl(T0 + t, (1.0, 0.05, 0.0), True, frame="body")
    k = nav._nodes[-1]
    P0, x0 = nav._filter.P.copy(), np.array([*k.p, *nav._filter.velocity_body])
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.x, kf.P = x0.reshape(6, 1).copy(), P0.copy()
    kf.H = np.hstack([np.eye(2), np.zeros((2, 4))])
    kf.R = np.eye(2) * 1.5**2
    y = x0[:2] + np.array([2.0, -1.5])  # a fix off the dead reckoning, within the gate
    kf.update(y.reshape(2, 1))
    lat, lon = nav.origin.to_geodetic(y[0], y[1])
    assert nav.add_position_fix(k.t, float(lat), float(lon), 1.5) == "updated"
    k = nav._nodes[-1]
    np.testing.assert_allclose(k.p[:2], kf.x[:2, 0], atol=1e-6)
    np.testing.assert_allclose(nav._filter.P[0:2, :], kf.P[0:2, :], rtol=1e-9, atol=1e-12)


def _out_and_back(sigma_fix: float) -> tuple[dict, list[tuple[float, np.ndarray]]]:
    """North at 1 m/s for 100 s, a half turn to port in 10 s, south for 90 s; GroundVelocity at 5 Hz
    (σ 1e-4 m/s), attitude at 20 Hz, the origin from a fix at 0 s (σ 2 m), one fix at 100 s. Returns the
    states at 100, 150 and 200 s (taken as they happen) and the world displacement of each velocity step
    (s, Δ) from the attitude at its ends."""
    cfg = NavigatorConfig(
        heading_bias_sigma_deg=1.0, heading_random_walk_deg_per_sqrt_s=0.0, heading_noise_deg=0.0,
        ground_velocity_scale_sigma_percent=1.0, attitude_tilt_sigma_deg=0.0, dvl_lever_arm_sigma_m=0.0,
        clock_offset_sigma_s=0.0, velocity_process_noise=1e-12,
    )  # fmt: skip
    nav = Navigator(cfg)

    def yaw(t: float) -> float:
        return 0.0 if t <= 100.0 else (math.pi if t >= 110.0 else -math.pi * (t - 100.0) / 10.0)

    steps, last, states = [], None, {}
    for i in range(int(200 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, yaw(t))
        if t_ns % (200 * 10**6) == 0:
            nav.add_ground_velocity(T0 + t_ns, [1.0, 0.0, 0.0], frame="body", velocity_cov=np.eye(3) * 1e-8)
            v = np.array([math.cos(yaw(t)), math.sin(yaw(t))])
            if last is not None:
                steps.append((t, 0.5 * (t - last[0]) * (last[1] + v)))  # the trapezoid's step
            last = (t, v)
            if t_ns == 0:
                assert _fix(nav, 0, 0.0, 0.0, 2.0) == "origin"
            elif t_ns == 100 * S:
                assert _fix(nav, t_ns, 100.0, 0.0, sigma_fix) == "updated"
            if t_ns in (100 * S, 150 * S, 200 * S):
                states[t] = nav.state_at(T0 + t_ns)
    return states, steps


def test_a_fix_keeps_the_correlation_of_the_position_with_the_heading_bias_it_corrected():
    """The horizontal covariance after an out-and-back leg with a fix at the far end is the joint
    consider filter's over [δp_n, δp_e, ε, s] (numpy below, one state for the whole error, not the
    navigator's split into the velocity filter's and the error sources' parts). Before the fix the
    cross-track error is ε × 100 m; the fix takes it out, and on the way back ε turns every step again, so
    the true σ grows from the fix's as ε × the distance back. The error sources' part alone, ε × the
    displacement from the start, shrinks on the way back: a split that drops the position's correlation
    with ε after the fix (as this navigator's did) shrank with it, and reported 0.12 m cross-track where
    the truth was 1.2 m on a 10-minute survey."""
    sigma_fix = 0.5
    states, steps = _out_and_back(sigma_fix)
    eps2, s2 = math.radians(1.0) ** 2, 0.01**2
    P = np.diag([4.0, 4.0, eps2, s2])  # the origin fix's σ 2 m; the parameters' priors
    checks = {}
    for t, (dn, de) in steps:
        F = np.eye(4)
        F[0, 2], F[0, 3], F[1, 2], F[1, 3] = -de, dn, dn, de
        P = F @ P @ F.T
        if t == 100.0:  # Schmidt update: the parameters considered, not corrected
            H = np.hstack([np.eye(2), np.zeros((2, 2))])
            Sm = H @ P @ H.T + np.eye(2) * sigma_fix**2
            K = P @ H.T @ np.linalg.inv(Sm)
            K[2:4, :] = 0.0
            IKH = np.eye(4) - K @ H
            P = IKH @ P @ IKH.T + K @ (np.eye(2) * sigma_fix**2) @ K.T
        if t in (100.0, 150.0, 200.0):
            checks[t] = P[0:2, 0:2].copy()
    assert math.sqrt(checks[100.0][1, 1]) < 0.5 < 1.2 < math.sqrt(checks[200.0][1, 1])  # ~ε × 90 m
    for t, expected in checks.items():
        got = states[t].position_cov[0:2, 0:2]
        np.testing.assert_allclose(got, expected, rtol=2e-3, atol=1e-6, err_msg=f"at {t} s")


def test_a_fix_stamped_just_before_the_chain_began_is_taken_at_its_first_node():
    """Separate keys: the surface fix stamped at 0 s can arrive after the first velocity (4 ms), which
    began the chain. Within fix_before_chain_s (1 s) of the chain's start it is taken there, moved by the
    velocity at that node (a CI run refused it as behind_chain); 2 s before the start it is refused."""
    nav = Navigator(NavigatorConfig())
    _attitude(nav, 5.0)
    for k in range(30):  # 1 m/s north from 4 ms on
        nav.add_ground_velocity(T0 + 4_000_000 + k * 100_000_000, [1.0, 0.0, 0.0])
    assert _fix(nav, 0, 0.0, 0.0, 0.5) == "origin"
    # the origin goes under the chain (its start stays at 0), the fix 4 mm behind it (4 ms at 1 m/s)
    np.testing.assert_allclose(nav.state_at(T0 + 4_000_000).position_ned[:2], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(_in_frame(nav, 0.0, 0.0), [-0.004, 0.0], atol=1e-6)
    late = Navigator(NavigatorConfig())
    _attitude(late, 5.0)
    for k in range(30):
        late.add_ground_velocity(T0 + 2 * S + k * 100_000_000, [1.0, 0.0, 0.0])
    with pytest.raises(NavInputError) as e:
        _fix(late, 0, 0.0, 0.0, 0.5)
    assert (e.value.stream, e.value.reason) == ("position", "behind_chain")
