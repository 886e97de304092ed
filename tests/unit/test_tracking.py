"""The tracking core on exact synthetic scenes: assignment, gating, management, fallback, alerts.

Scenes are fixed world points on a flat seafloor projected exactly into the sonar
(``geometry.world_to_sonar_polar``) from a vehicle pose that moves analytically, so every expected value
is known independently of the flow module the tracker uses.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as kf_predict
from filterpy.kalman import update as kf_update

from services.common.geometry import (
    SonarMount,
    elevation_on_plane,
    rotation_zyx,
    sonar_polar_to_world,
    sonar_pose,
    world_to_sonar_polar,
)
from services.obstacle_tracker.flow import NavKinematics, predict_polar
from services.obstacle_tracker.tracking import (
    ConstantVelocityConfig,
    ConstantVelocityPredictor,
    CorridorAlerter,
    CorridorConfig,
    FieldOfView,
    GlobalNearestNeighbour,
    Measurement,
    MissDeleter,
    MOfNInitiator,
    NavAidedPredictor,
    Scan,
    Tracker,
    TrackerConfig,
    TrackingInputError,
    build_tracker,
    chi2_gate_2dof,
    fan_plane_distance_m,
    inside_effective_region,
    solve_assignment,
)

MOUNT = SonarMount(tilt_rad=np.deg2rad(25.0), lever_arm_m=(0.5, 0.0, 0.2))
ALT = 3.0
DT = 0.1
T0 = 1_700_000_000_000_000_000
R_MEAS = np.diag([0.02**2, 0.003**2])


def _pose(t: float, yaw_rate: float, speed: float = 1.0):
    """Level vehicle flying an arc (or a line) at ``speed``; returns (position NED, R_wb, NavKinematics)."""
    yaw = yaw_rate * t
    if abs(yaw_rate) > 1e-12:
        rad = speed / yaw_rate
        pos = np.array([rad * math.sin(yaw), rad * (1.0 - math.cos(yaw)), 0.0])
    else:
        pos = np.array([speed * t, 0.0, 0.0])
    nav = NavKinematics(0.0, 0.0, yaw, np.array([0.0, 0.0, yaw_rate]), np.array([speed, 0.0, 0.0]), ALT)
    return pos, rotation_zyx(0.0, 0.0, yaw), nav


def _seafloor_points(ranges, azimuths):
    """World points on the seafloor seen at (range, azimuth) from the pose at t = 0."""
    pos, R_wb, _ = _pose(0.0, 0.0)
    p_s, R_ws = sonar_pose(pos, R_wb, MOUNT)
    depth = ALT - (R_wb @ MOUNT.lever_arm)[2]
    e, ok = elevation_on_plane(np.asarray(ranges, float), np.asarray(azimuths, float), R_ws, depth)
    assert np.all(ok)
    return sonar_polar_to_world(np.asarray(ranges, float), np.asarray(azimuths, float), e, p_s, R_ws)


def _scans(world, n_pings, yaw_rate=0.0, noise=0.0, seed=0, drop=(), no_nav=()):
    """Exact (optionally noisy) scans of still world points; ``drop``: pings without detections."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_pings):
        t = k * DT
        pos, R_wb, nav = _pose(t, yaw_rate)
        p_s, R_ws = sonar_pose(pos, R_wb, MOUNT)
        r, a, _ = world_to_sonar_polar(world, p_s, R_ws)
        meas = ()
        if k not in drop:
            r = r + noise * rng.normal(0, 0.02, r.shape)
            a = a + noise * rng.normal(0, 0.003, a.shape)
            meas = tuple(Measurement(float(r[i]), float(a[i]), R_MEAS, i) for i in range(len(r)))
        out.append(Scan(T0 + round(t * 1e9), meas, None if k in no_nav else nav, position_ned=pos))
    return out


# ---- assignment ------------------------------------------------------------------------------


def _brute_force(C):
    n, m = C.shape
    best = math.inf
    if n <= m:
        for perm in itertools.permutations(range(m), n):
            best = min(best, sum(C[i, perm[i]] for i in range(n)))
    else:
        for perm in itertools.permutations(range(n), m):
            best = min(best, sum(C[perm[j], j] for j in range(m)))
    return best


def test_solve_assignment_matches_brute_force_on_random_matrices():
    rng = np.random.default_rng(11)
    for _ in range(300):
        n, m = rng.integers(1, 6, 2)
        C = rng.uniform(0, 10, (n, m))
        if rng.random() < 0.3:  # ties and integer costs
            C = np.round(C)
        rows, cols = solve_assignment(C)
        assert len(rows) == min(n, m)
        assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
        assert np.all(np.diff(rows) > 0)
        assert C[rows, cols].sum() == pytest.approx(_brute_force(C), abs=1e-9)


def test_solve_assignment_edge_cases():
    rows, cols = solve_assignment(np.zeros((0, 3)))
    assert rows.size == 0 and cols.size == 0
    rows, cols = solve_assignment(np.array([[5.0]]))
    assert rows.tolist() == [0] and cols.tolist() == [0]
    with pytest.raises(TrackingInputError):
        solve_assignment(np.array([[1.0, np.inf]]))


def test_chi2_gate_is_the_2dof_quantile():
    assert chi2_gate_2dof(0.99) == pytest.approx(9.2103, abs=1e-4)
    rng = np.random.default_rng(2)
    d2 = np.sum(rng.normal(size=(200_000, 2)) ** 2, axis=1)
    for p in (0.5, 0.9, 0.99):
        assert np.mean(d2 <= chi2_gate_2dof(p)) == pytest.approx(p, abs=0.004)
    with pytest.raises(TrackingInputError):
        chi2_gate_2dof(1.0)


def test_global_assignment_beats_greedy_when_detections_are_close():
    # track 0 is nearest to detection 0, but detection 0 is the only one track 1 can take:
    # greedy gives 1 pair, the global optimum gives 2
    z_pred = np.array([[10.0, 0.0], [10.0, 0.02]])
    S = np.repeat(np.diag([0.01, 1e-4])[None], 2, axis=0)
    z_pred[1, 1] = 0.021
    z = np.array([[10.0, 0.010], [10.0, -0.014]])
    R = np.repeat(np.diag([1e-4, 1e-6])[None], 2, axis=0)
    assoc = GlobalNearestNeighbour(chi2_gate_2dof(0.99)).associate(z_pred, S, z, R)
    assert assoc.pairs == ((0, 1), (1, 0))
    d2 = assoc.d2
    assert d2[0, 0] < d2[0, 1] and d2[1, 1] > 9.21  # greedy would take (0, 0) and leave track 1 empty
    assert assoc.unassigned_tracks == () and assoc.unassigned_measurements == ()


def test_gate_leaves_far_detections_and_tracks_unassigned():
    z_pred = np.array([[10.0, 0.0]])
    S = np.diag([0.01, 1e-4])[None]
    z = np.array([[10.5, 0.0], [10.0, 0.005]])  # 5 σ away in range; 0.5 σ in azimuth
    R = np.repeat(np.diag([1e-12, 1e-12])[None], 2, axis=0)
    assoc = GlobalNearestNeighbour(chi2_gate_2dof(0.99)).associate(z_pred, S, z, R)
    assert assoc.pairs == ((0, 1),)
    assert assoc.d2[0, 0] == pytest.approx(25.0) and assoc.d2[0, 1] == pytest.approx(0.25)
    assert assoc.unassigned_measurements == (0,)
    far = GlobalNearestNeighbour(chi2_gate_2dof(0.99)).associate(z_pred, S, z[:1], R[:1])
    assert far.pairs == () and far.unassigned_tracks == (0,)


def test_association_is_optimal_against_brute_force_with_unassigned_options():
    rng = np.random.default_rng(5)
    gate = chi2_gate_2dof(0.99)
    for _ in range(100):
        n, m = rng.integers(1, 5, 2)
        z_pred = rng.uniform([9.0, -0.05], [10.0, 0.05], (n, 2))
        z = rng.uniform([9.0, -0.05], [10.0, 0.05], (m, 2))
        S = np.repeat(np.diag([0.05, 4e-4])[None], n, axis=0)
        R = np.repeat(np.diag([0.01, 1e-4])[None], m, axis=0)
        assoc = GlobalNearestNeighbour(gate).associate(z_pred, S, z, R)
        d2 = assoc.d2

        def cost(pairs, d2=d2, n=n, m=m):
            return sum(d2[i, j] for i, j in pairs) + gate * (n + m - 2 * len(pairs))

        best = math.inf
        for k in range(min(n, m) + 1):
            for ts in itertools.combinations(range(n), k):
                for ms in itertools.permutations(range(m), k):
                    pairs = list(zip(ts, ms, strict=True))
                    if all(d2[i, j] <= gate for i, j in pairs):
                        best = min(best, cost(pairs))
        assert all(d2[i, j] <= gate for i, j in assoc.pairs)
        assert cost(assoc.pairs) == pytest.approx(best, abs=1e-9)


# ---- filters ---------------------------------------------------------------------------------


def test_nav_aided_prediction_is_the_flow_and_update_is_the_kalman_update():
    world = _seafloor_points([8.0], [0.1])
    scans = _scans(world, 3, yaw_rate=0.2)
    pred = NavAidedPredictor(MOUNT)
    tracker = Tracker(pred)
    tracker.step(scans[0])
    track = tracker._tracks[0]
    x0, P0 = track.x.copy(), track.P.copy()
    assert x0[2] == 0.0 and P0[2, 2] == pytest.approx(pred.config.target_height_sigma_m**2)
    tracker.step(scans[1])
    # prior = predict_polar with the previous ping's attitude and the mean of both pings' rates
    nav0, nav1 = scans[0].nav, scans[1].nav
    mean_nav = NavKinematics(
        nav0.roll,
        nav0.pitch,
        nav0.yaw,
        0.5 * (nav0.omega_body + nav1.omega_body),
        0.5 * (nav0.velocity_body + nav1.velocity_body),
        nav0.altitude_m,
    )
    expect = predict_polar(x0[0], x0[1], mean_nav, MOUNT, DT)
    assert track.x_prior == pytest.approx([float(expect.range_m), float(expect.azimuth_rad), 0.0], abs=1e-12)
    # F: the flow's Jacobian in (d, δ); its height column against a central difference of the flow
    F = track.F
    assert F[:2, :2] == pytest.approx(expect.jacobian, abs=1e-12)
    hi = predict_polar(x0[0], x0[1], mean_nav, MOUNT, DT, target_height_m=0.01)
    lo = predict_polar(x0[0], x0[1], mean_nav, MOUNT, DT, target_height_m=-0.01)
    dh = np.array([float(hi.range_m - lo.range_m), float(hi.azimuth_rad - lo.azimuth_rad)]) / 0.02
    assert np.abs(dh).max() > 1e-4  # the height matters in a turn
    assert F[:2, 2] == pytest.approx(dh, rel=1e-3, abs=1e-9)
    assert F[2] == pytest.approx([0.0, 0.0, 1.0])
    # the batch prediction and update equal filterpy's function forms
    x_fn, P_fn = kf_predict(x0, P0, F, track.Q)
    assert track.P_prior == pytest.approx(P_fn, abs=1e-15)
    m = scans[1].measurements[0]
    H = np.hstack([np.eye(2), np.zeros((2, 1))])
    x_fn, P_fn = kf_update(track.x_prior.copy(), track.P_prior.copy(), m.z, m.covariance, H)
    assert track.x == pytest.approx(x_fn, abs=1e-12)
    assert track.P == pytest.approx(P_fn, abs=1e-15)
    # exact scene: the flow predicts the next detection to well within its noise
    r, a = scans[1].measurements[0].range_m, scans[1].measurements[0].azimuth_rad
    assert float(fan_plane_distance_m(track.x_prior[0], track.x_prior[1], r, a)) < 2e-3


def test_batch_filters_equal_filterpy_track_by_track():
    """Many tracks at once (gating, assignment, batch predict and update) against filterpy's
    ``KalmanFilter`` class run per track on the same associations (for the EKF, ``P`` with the same
    ``F`` and ``Q``; its ``x = f(x)`` is the flow, checked in the test above)."""
    rng = np.random.default_rng(4)
    world = _seafloor_points(rng.uniform(6.0, 10.0, 12), rng.uniform(-0.3, 0.3, 12))
    scans = _scans(world, 12, yaw_rate=0.15, noise=1.0, seed=9)
    for predictor in (ConstantVelocityPredictor(), NavAidedPredictor(MOUNT)):
        tracker = Tracker(predictor)
        ref: dict[int, KalmanFilter] = {}
        for s in scans:
            step = tracker.step(s)
            index = {st.track_id: st.measurement_index for st in step.tracks}
            for t in tracker._tracks:
                j = index[t.track_id]
                kf = ref.get(t.track_id)
                if kf is None:  # born this ping: filterpy starts from the same prior
                    kf = ref[t.track_id] = KalmanFilter(dim_x=len(t.x), dim_z=2)
                    kf.x, kf.P = predictor.new_state(s.measurements[j])
                    continue
                kf.predict(F=t.F, Q=t.Q)
                if predictor.model == "nav_aided":  # EKF: x = f(x) (checked against the flow above)
                    kf.x = t.x_prior.copy()
                assert kf.x == pytest.approx(t.x_prior, abs=1e-12)
                assert kf.P == pytest.approx(t.P_prior, rel=1e-9, abs=1e-15)
                if j >= 0:
                    H = np.hstack([np.eye(2), np.zeros((2, len(t.x) - 2))])
                    kf.update(s.measurements[j].z, R=s.measurements[j].covariance, H=H)
                assert kf.x == pytest.approx(t.x, abs=1e-12)
                assert kf.P == pytest.approx(t.P, rel=1e-9, abs=1e-15)
        assert len(ref) >= 12


def test_nav_aided_beats_constant_velocity_in_a_turn_on_exact_data():
    world = _seafloor_points([7.0, 8.0, 9.0, 8.5], [-0.1, 0.05, 0.0, 0.15])
    # straight for 1 s, then a 0.3 rad/s turn: the constant-velocity model lags at the onset
    scans = _scans(world, 10, yaw_rate=0.0) + [
        Scan(s.stamp_ns + 10 * round(DT * 1e9), s.measurements, s.nav, position_ned=s.position_ned)
        for s in _turn_continuation(world)
    ]
    nav_t, cv_t = Tracker(NavAidedPredictor(MOUNT)), Tracker(ConstantVelocityPredictor())
    for s in scans:
        nav_t.step(s)
        cv_t.step(s)
    assert nav_t.prediction_errors_m.size == cv_t.prediction_errors_m.size > 30
    assert nav_t.prediction_rms_m() < 0.2 * cv_t.prediction_rms_m()
    assert nav_t.prediction_rms_m() < 0.005


def _turn_continuation(world, n=8, yaw_rate=0.3):
    """Scans after the straight second: the vehicle (at x = 1 m) turns at ``yaw_rate``."""
    out = []
    for k in range(n):
        t = k * DT
        yaw = yaw_rate * t
        rad = 1.0 / yaw_rate
        pos = np.array([1.0 + rad * math.sin(yaw), rad * (1.0 - math.cos(yaw)), 0.0])
        R_wb = rotation_zyx(0.0, 0.0, yaw)
        nav = NavKinematics(0.0, 0.0, yaw, np.array([0.0, 0.0, yaw_rate]), np.array([1.0, 0.0, 0.0]), ALT)
        p_s, R_ws = sonar_pose(pos, R_wb, MOUNT)
        r, a, _ = world_to_sonar_polar(world, p_s, R_ws)
        meas = tuple(Measurement(float(r[i]), float(a[i]), R_MEAS, i) for i in range(len(r)))
        out.append(Scan(T0 + round(t * 1e9), meas, nav, position_ned=pos))
    return out


def test_constant_velocity_tracks_a_constant_velocity_target_exactly():
    pred = ConstantVelocityPredictor(
        ConstantVelocityConfig(range_accel_density=1e-6, azimuth_accel_density=1e-8)
    )
    F, Q = pred.transition(0.5)
    assert F == pytest.approx(np.array([[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], [0, 0, 0, 1]]))
    assert Q[0, 0] == pytest.approx(1e-6 * 0.5**3 / 3) and Q[0, 2] == pytest.approx(1e-6 * 0.5**2 / 2)
    tracker = Tracker(pred)
    for k in range(30):
        m = Measurement(9.0 - 0.8 * k * DT, 0.1 + 0.05 * k * DT, R_MEAS, 0)
        tracker.step(Scan(T0 + k * round(DT * 1e9), (m,)))
    (t,) = [s for s in tracker._tracks]
    assert t.x[2:] == pytest.approx([-0.8, 0.05], abs=2e-3)
    assert tracker.prediction_errors_m[-5:].max() < 1e-3


# ---- management ------------------------------------------------------------------------------


def test_tentative_confirmed_lost_with_stable_ids_and_predict_only_pings():
    world = _seafloor_points([8.0, 9.0], [-0.1, 0.1])
    # detections vanish at pings 3 (one miss) and from 8 on (lost after K = 3 misses)
    scans = _scans(world, 14, yaw_rate=0.1, drop=(3, 8, 9, 10, 11, 12, 13))
    tracker = Tracker(NavAidedPredictor(MOUNT), initiator=MOfNInitiator(3, 4), deleter=MissDeleter(3))
    statuses = []
    for s in scans:
        step = tracker.step(s)
        statuses.append({t.track_id: (t.status, t.hits, t.misses) for t in step.tracks})
    assert statuses[0] == {0: ("tentative", 1, 0), 1: ("tentative", 1, 0)}
    assert statuses[1][0][0] == "tentative" and statuses[2][0] == ("confirmed", 3, 0)
    assert statuses[3][0] == ("confirmed", 3, 1)  # a ping without detections: predicted, one miss
    assert statuses[4][0] == ("confirmed", 4, 0)
    assert set(statuses[7]) == {0, 1}  # the ids never changed and no new track was started
    assert statuses[10][0] == ("lost", 7, 3) and statuses[10][1][0] == "lost"
    assert statuses[11] == {}  # lost tracks are reported once, then removed
    assert tracker.n_lost == 2


def test_predict_only_ping_moves_the_track_and_grows_its_covariance():
    world = _seafloor_points([8.0], [0.0])
    scans = _scans(world, 6, yaw_rate=0.2, drop=(5,))
    tracker = Tracker(NavAidedPredictor(MOUNT))
    for s in scans[:5]:
        before = tracker.step(s)
    after = tracker.step(scans[5])
    (b,), (a,) = before.tracks, after.tracks
    assert a.measurement_index == -1 and a.misses == 1
    assert abs(a.azimuth_rad - b.azimuth_rad) > 0.01  # the turn moved it on the screen
    assert np.linalg.det(a.covariance) > np.linalg.det(b.covariance)
    assert after.prediction_errors == ()


def test_tentative_track_that_cannot_reach_m_of_n_is_dropped():
    m = Measurement(8.0, 0.0, R_MEAS, 0)
    tracker = Tracker(ConstantVelocityPredictor(), initiator=MOfNInitiator(3, 4))
    tracker.step(Scan(T0, (m,)))
    tracker.step(Scan(T0 + 100_000_000, ()))
    assert [t.status for t in tracker._tracks] == ["tentative"]  # 1 hit, 2 pings left: can still make it
    tracker.step(Scan(T0 + 200_000_000, ()))
    assert tracker._tracks == [] and tracker.n_dropped_tentative == 1


def test_track_predicted_out_of_view_is_lost():
    world = _seafloor_points([8.0], [0.0])
    fov = FieldOfView(1.0, 11.0, -0.25, 0.25)
    scans = []
    for s in _scans(world, 14, yaw_rate=-0.3):  # turning to port moves the target to starboard
        seen = tuple(m for m in s.measurements if fov.contains(m.range_m, m.azimuth_rad))
        scans.append(Scan(s.stamp_ns, seen, s.nav, field_of_view=fov))
    tracker = Tracker(NavAidedPredictor(MOUNT), deleter=MissDeleter(max_misses=5))
    history = [tracker.step(s).tracks for s in scans]
    first_lost = next(k for k, tracks in enumerate(history) if any(t.status == "lost" for t in tracks))
    (gone,) = history[first_lost]
    assert gone.track_id == 0 and gone.hits >= 3  # it was confirmed, then left the fan
    assert gone.azimuth_rad > 0.25 and gone.misses == 1  # lost at once, not after K = 5 misses
    assert history[first_lost - 1][0].status == "confirmed"
    assert all(tracks == () for tracks in history[first_lost + 1 :])


# ---- navigation fallback ---------------------------------------------------------------------


def test_without_navigation_the_nav_aided_filter_falls_back_and_flags_the_track():
    world = _seafloor_points([8.0], [0.0])
    scans = _scans(world, 10, yaw_rate=0.2, no_nav=(6, 7))
    tracker = Tracker(NavAidedPredictor(MOUNT))
    flags, rates = [], []
    for s in scans:
        step = tracker.step(s)
        flags.append(step.tracks[0].nav_degraded)
        rates.append(step.tracks[0].azimuth_rate_radps)
    assert flags == [False] * 6 + [True, True] + [False] * 2
    assert rates[6] == rates[5]  # constant velocity at the last flow rates
    assert tracker._tracks[0].status == "confirmed"  # the fallback kept the track
    degraded = [e for e in tracker.prediction_errors if e.nav_degraded]
    assert len(degraded) == 2 and max(e.error_m for e in degraded) < 0.05


def test_prediction_errors_cover_confirmed_updates_only_and_are_fan_plane_distances():
    world = _seafloor_points([8.0], [0.05])
    scans = _scans(world, 8, yaw_rate=0.1, noise=1.0, seed=3)
    tracker = Tracker(ConstantVelocityPredictor(), initiator=MOfNInitiator(3, 4))
    for s in scans:
        step = tracker.step(s)
        for e in step.prediction_errors:
            track = tracker._tracks[0]
            m = s.measurements[0]
            assert e.error_m == pytest.approx(
                float(fan_plane_distance_m(track.x_prior[0], track.x_prior[1], m.range_m, m.azimuth_rad))
            )
    assert tracker.prediction_errors_m.size == 8 - 3  # confirmed at ping 2, updates at pings 3..7
    assert fan_plane_distance_m(10.0, 0.0, 10.0, 0.1) == pytest.approx(2 * 10.0 * math.sin(0.05))


# ---- alerts ----------------------------------------------------------------------------------


def test_alert_for_a_confirmed_track_entering_the_corridor():
    # a target on the seafloor dead ahead, 3 m below the body: in a band reaching 3.5 m down it is in the
    # path; it enters when the vehicle is within reach_m of it
    world = _seafloor_points([7.0, 7.0], [0.0, 0.2])
    cfg = CorridorConfig(width_m=2.0, depth_band_m=(-1.0, 3.5), reach_m=1.0, horizon_s=10.0, step_s=0.05)
    tracker = Tracker(NavAidedPredictor(MOUNT), alerter=CorridorAlerter(MOUNT, cfg))
    scans = _scans(world, 4, yaw_rate=0.0)
    for s in scans:
        step = tracker.step(s)
    (alert,) = step.alerts  # the target off to the side (0.2 rad, about 1.3 m across) raises none
    ahead = tracker._tracks[0]
    pos, R_wb, _ = _pose(3 * DT, 0.0)
    along = world[0][0] - pos[0]  # horizontal distance ahead of the body origin (m)
    assert alert.track_id == ahead.track_id
    assert alert.time_to_corridor_s == pytest.approx(along - cfg.reach_m, abs=0.06)
    assert alert.severity == ("caution" if alert.time_to_corridor_s > 0.5 * cfg.horizon_s else "warning")
    assert alert.position_ned_m == pytest.approx(world[0], abs=0.05)
    assert alert.position_body_m[0] == pytest.approx(cfg.reach_m, abs=0.06)
    # closest approach: straight and level at 1 m/s, the target passes under the body origin when it is
    # abeam, `along` seconds from now, at its depth below the body (the seafloor 3 m down), dead ahead
    assert alert.time_to_closest_approach_s == pytest.approx(along, abs=0.06)
    below = world[0][2] - pos[2]
    assert alert.closest_approach_m == pytest.approx(below, abs=0.05)
    # a shallower band (the target 3 m down is under the vehicle's path, not in it): no alert
    high = Tracker(
        NavAidedPredictor(MOUNT),
        alerter=CorridorAlerter(MOUNT, cfg.model_copy(update={"depth_band_m": (-1.0, 1.0)})),
    )
    for s in scans:
        step = high.step(s)
    assert step.alerts == ()


def test_a_tall_object_ahead_alerts_at_its_estimated_height_and_the_seafloor_does_not():
    """Issue 16's case: an object 1.7 m tall about 5 m ahead of a vehicle 3 m up gave no alert, every
    track placed on the seafloor (target_height_m 0), 3 m below a band reaching 1.5 m down. The alerter
    now stands each track at its filter's height (here 1.4 m, σ 0.13, after 25 pings of parallax) plus
    its σ: the object's top is 1.5 m below the body, in the band. A target on the seafloor there, whose
    height the filter keeps near 0, is under the path, not in it: no alert."""
    cfg = CorridorConfig()  # width 3 m, band -1.5..1.5 m, reach 2 m, horizon 20 s
    seafloor = _seafloor_points([7.0], [0.0])
    tall = seafloor - np.array([0.0, 0.0, 1.7])
    steps = {}
    for name, world in (("tall", tall), ("seafloor", seafloor)):
        tracker = Tracker(NavAidedPredictor(MOUNT), alerter=CorridorAlerter(MOUNT, cfg))
        for s in _scans(world, 25):
            steps[name] = tracker.step(s)
    (track,) = steps["tall"].tracks
    assert track.status == "confirmed" and 1.2 < track.height_m < 1.7 and track.height_sigma_m < 0.2
    (alert,) = steps["tall"].alerts
    pos, _, _ = _pose(24 * DT, 0.0)
    along = tall[0][0] - pos[0]  # 4.5 m ahead of the body origin; the corridor reaches 2 m: 2.5 s at 1 m/s
    assert alert.track_id == track.track_id
    assert alert.time_to_corridor_s == pytest.approx(along - cfg.reach_m, abs=0.15)
    (ground,) = steps["seafloor"].tracks
    assert ground.status == "confirmed" and abs(ground.height_m) < 0.3
    assert steps["seafloor"].alerts == ()


def test_a_track_below_the_plane_stands_on_nothing_above_its_point():
    """A track whose filter puts it below the seafloor plane (h < 0) occupies its point and its σ above,
    not a column up to the plane: placed 2.5 m deeper than the seafloor target of the test above, it is
    under a band reaching 3.5 m down (the seafloor 3 m below is in it) and raises no alert."""
    cfg = CorridorConfig(width_m=2.0, depth_band_m=(-1.0, 3.5), reach_m=1.0, horizon_s=10.0, step_s=0.05)
    world = _seafloor_points([7.0], [0.0])
    tracker = Tracker(NavAidedPredictor(MOUNT))
    scans = _scans(world, 4)
    for s in scans:
        step = tracker.step(s)
    (track,) = step.tracks
    alerter = CorridorAlerter(MOUNT, cfg)
    assert len(alerter.alerts(scans[-1], [track._replace(height_m=0.0, height_sigma_m=0.1)])) == 1
    assert alerter.alerts(scans[-1], [track._replace(height_m=-2.5, height_sigma_m=0.1)]) == ()


def test_alert_severity_follows_the_horizon():
    world = _seafloor_points([6.0], [0.0])
    scans = _scans(world, 4)
    for horizon, severity in ((30.0, "warning"), (5.0, "caution")):
        cfg = CorridorConfig(width_m=2.0, depth_band_m=(-1.0, 3.5), reach_m=1.0, horizon_s=horizon)
        tracker = Tracker(NavAidedPredictor(MOUNT), alerter=CorridorAlerter(MOUNT, cfg))
        for s in scans:
            step = tracker.step(s)
        (alert,) = step.alerts
        assert alert.severity == severity


# ---- configuration, inputs -------------------------------------------------------------------


def test_build_tracker_switches_the_process_model_by_configuration():
    nav_t = build_tracker(TrackerConfig(), MOUNT)
    cv_t = build_tracker(TrackerConfig(model="constant_velocity", corridor=CorridorConfig()), MOUNT)
    assert isinstance(nav_t.predictor, NavAidedPredictor) and nav_t.alerter is None
    assert isinstance(cv_t.predictor, ConstantVelocityPredictor) and isinstance(cv_t.alerter, CorridorAlerter)
    assert nav_t.associator.gate_chi2 == pytest.approx(chi2_gate_2dof(0.99))
    with pytest.raises(ValueError, match="confirm_hits"):
        TrackerConfig(confirm_hits=5, confirm_window=4)
    with pytest.raises(ValueError, match="depth_band_m"):
        CorridorConfig(depth_band_m=(2.0, 1.0))
    with pytest.raises(ValueError):
        TrackerConfig(gate_probabilty=0.9)  # misspelt field: refused, not ignored


def test_bad_inputs_raise_typed_errors():
    with pytest.raises(TrackingInputError, match="positive definite"):
        Measurement(5.0, 0.0, np.diag([1e-4, -1e-6]))
    with pytest.raises(TrackingInputError):
        Measurement(float("nan"), 0.0, R_MEAS)
    tracker = Tracker(ConstantVelocityPredictor())
    tracker.step(Scan(T0))
    with pytest.raises(TrackingInputError, match="does not follow"):
        tracker.step(Scan(T0))


def test_region_edges_are_not_targets():
    _, _, nav = _pose(0.0, 0.0)
    # level sonar tilted 25°, vertical width 14°: centre-beam edges at h/sin(32°) and h/sin(18°)
    h = ALT - MOUNT.lever_arm[2]
    r_emin, r_emax = h / math.sin(np.deg2rad(32.0)), h / math.sin(np.deg2rad(18.0))
    r = np.array([r_emin + 0.05, r_emin + 0.5, 0.5 * (r_emin + r_emax), r_emax - 0.5, r_emax - 0.05])
    keep = inside_effective_region(r, np.zeros(5), nav, MOUNT, np.deg2rad(14.0), margin_m=0.3)
    assert keep.tolist() == [False, True, True, True, False]
