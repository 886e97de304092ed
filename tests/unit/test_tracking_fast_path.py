"""The tracker's plain-float paths (few tracks) against the batched numpy ones they duplicate.

For a few tracks the tracker evaluates the flow, its Jacobian, the process noise and the Kalman
equations track by track in plain floats (numpy's per-call cost dominates there); above
``tracking._FEW_TRACKS`` it runs one vectorised pass. Both are the same equations: every pair is checked
here on random inputs, to rounding, including the cases where the flow has no solution.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common import geometry as g
from services.obstacle_tracker import tracking
from services.obstacle_tracker.flow import (
    NavKinematics,
    flow_step,
    predict_polar,
    predict_polar_one,
    predict_polar_step,
)
from services.obstacle_tracker.tracking import (
    ConstantVelocityPredictor,
    NavAidedPredictor,
    NavUncertainty,
    Scan,
)


def _random_nav(rng, altitude_max_m: float = 20.0) -> NavKinematics:
    return NavKinematics(
        roll=rng.uniform(-0.3, 0.3),
        pitch=rng.uniform(-0.3, 0.3),
        yaw=rng.uniform(-np.pi, np.pi),
        omega_body=rng.uniform(-0.4, 0.4, 3),
        velocity_body=np.array([rng.uniform(0.2, 2.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)]),
        altitude_m=rng.uniform(2.0, altitude_max_m),
    )


def _random_mount(rng) -> g.SonarMount:
    return g.SonarMount(
        tilt_rad=np.deg2rad(rng.uniform(10.0, 40.0)),
        lever_arm_m=tuple(rng.uniform(-1.0, 1.0, 3).tolist()),
        yaw_rad=rng.uniform(-0.05, 0.05),
        roll_rad=rng.uniform(-0.05, 0.05),
    )


# ---- geometry twins --------------------------------------------------------------------------


def test_scalar_sonar_geometry_twins_agree_with_numpy():
    rng = np.random.default_rng(11)
    n_invalid = 0
    for _ in range(300):
        a, e = rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)
        u, u_a, u_e = g.ray_frame_fast(a, e)
        du_da, du_de = g.ray_direction_derivatives(a, e)
        np.testing.assert_allclose(u, g.ray_direction(a, e), atol=1e-15)
        np.testing.assert_allclose(u_a, du_da, atol=1e-15)
        np.testing.assert_allclose(u_e, du_de, atol=1e-15)
        xyz = rng.normal(size=3) * rng.uniform(0.5, 30.0)
        np.testing.assert_allclose(
            g.sonar_xyz_to_polar_fast(tuple(xyz)), g.sonar_xyz_to_polar(xyz), atol=1e-14
        )
        np.testing.assert_allclose(
            np.reshape(g.sonar_polar_jacobian_fast(tuple(xyz)), (3, 3)),
            g.sonar_polar_jacobian(xyz),
            rtol=1e-13,
        )
        R = g.rotation_zyx(*rng.uniform(-0.5, 0.5, 3)) @ g.rot_y(-rng.uniform(0.1, 0.7))
        r, depth = rng.uniform(0.5, 30.0), rng.uniform(-2.0, 15.0)
        e_np, ok = g.elevation_on_plane(r, a, R, depth)
        e_f = g.elevation_on_plane_fast(r, a, tuple(R[2]), depth)
        assert bool(ok) == (not math.isnan(e_f))
        if ok:
            assert e_f == pytest.approx(float(e_np), abs=1e-13)
        else:
            n_invalid += 1
    assert 30 < n_invalid < 270  # both outcomes were exercised


# ---- the flow --------------------------------------------------------------------------------


def _rk4(m, omega, v, dt, n_steps):
    """Plain RK4 of paper eq. 7, ``ṁ = -ω × m - v``, on one point (independent of flow.FlowStep)."""

    def f(x):
        return -np.cross(omega, x) - v

    h = dt / n_steps
    for _ in range(n_steps):
        k1 = f(m)
        k2 = f(m + 0.5 * h * k1)
        k3 = f(m + 0.5 * h * k2)
        k4 = f(m + h * k3)
        m = m + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return m


@pytest.mark.parametrize("n_steps", [1, 3])
def test_flow_step_is_the_rk4_map_in_the_sonar_frame(n_steps):
    rng = np.random.default_rng(12 + n_steps)
    for _ in range(50):
        nav, mount = _random_nav(rng), _random_mount(rng)
        dt = rng.uniform(-0.3, 0.5)
        step = flow_step(nav, mount, dt, n_steps)
        s = rng.normal(size=3) * 5.0
        m = mount.lever_arm + mount.rotation @ s
        m1 = _rk4(m, nav.omega_body, nav.velocity_body, dt, n_steps)
        s1_rk4 = mount.rotation.T @ (m1 - mount.lever_arm)
        np.testing.assert_allclose(step.M_np @ s + step.c_np, s1_rk4, atol=1e-12)
        R_ws = nav.rotation @ mount.rotation
        np.testing.assert_allclose(step.R_ws_np, R_ws, atol=1e-15)
        assert step.down_sonar == pytest.approx(R_ws[2], abs=1e-15)
        assert step.depth_m == pytest.approx(nav.altitude_m - (nav.rotation @ mount.lever_arm)[2], abs=1e-12)


def test_predict_polar_one_equals_the_vectorised_prediction():
    rng = np.random.default_rng(13)
    n_valid = n_invalid = n_pair_invalid = 0
    for _ in range(40):
        nav, mount = _random_nav(rng), _random_mount(rng)
        step = flow_step(nav, mount, rng.uniform(0.05, 0.3), int(rng.integers(1, 3)))
        d = rng.uniform(1.0, 40.0, 8)
        a = rng.uniform(-0.6, 0.6, 8)
        h = rng.uniform(-0.5, 1.5, 8)
        batch = predict_polar_step(d, a, step, h)
        for k in range(8):
            one = predict_polar_one(float(d[k]), float(a[k]), step, float(h[k]))
            # the second height evaluated inside the call: the same bits as a call of its own
            h_low = float(h[k]) - 0.3 * (k % 3)  # also equal heights, and a plane that may not be met
            pair = predict_polar_one(float(d[k]), float(a[k]), step, float(h[k]), low_height_m=h_low)
            alone = predict_polar_one(float(d[k]), float(a[k]), step, h_low, jacobian=False)
            if one is None or alone is None:
                assert pair is None
                n_pair_invalid += one is not None
            else:
                assert pair.low == (alone.range_m, alone.azimuth_rad) and pair[:6] == one[:6]
            if not batch.valid[k]:
                assert one is None
                n_invalid += 1
                continue
            n_valid += 1
            assert (one.range_m, one.azimuth_rad, one.elevation_rad) == pytest.approx(
                (batch.range_m[k], batch.azimuth_rad[k], batch.elevation_rad[k]), abs=1e-12
            )
            np.testing.assert_allclose(one.position_sonar, batch.position_sonar[k], atol=1e-12)
            np.testing.assert_allclose(
                np.reshape(one.jacobian, (2, 2)), batch.jacobian[k], rtol=1e-10, atol=1e-12
            )
            np.testing.assert_allclose(one.jacobian_sonar, batch.jacobian_sonar[k], rtol=1e-12, atol=1e-14)
            light = predict_polar_one(float(d[k]), float(a[k]), step, float(h[k]), jacobian=False)
            assert light.range_m == one.range_m and light.jacobian is None
    assert n_valid > 60 and n_invalid > 20 and n_pair_invalid > 0


def test_predict_polar_keeps_its_public_form():
    """``predict_polar`` (nav, mount, dt) is ``flow_step`` + ``predict_polar_step``, value for value."""
    rng = np.random.default_rng(14)
    nav, mount = _random_nav(rng), _random_mount(rng)
    d, a = rng.uniform(3.0, 20.0, 5), rng.uniform(-0.4, 0.4, 5)
    p = predict_polar(d, a, nav, mount, 0.2, 0.3, 2)
    q = predict_polar_step(d, a, flow_step(nav, mount, 0.2, 2), 0.3)
    for name in ("range_m", "azimuth_rad", "elevation_rad", "jacobian", "valid"):
        np.testing.assert_array_equal(getattr(p, name), getattr(q, name))


# ---- the filters -----------------------------------------------------------------------------


def _tracks_for(predictor, rng, n, mount=None):
    tracks = []
    for i in range(n):
        A = rng.normal(size=(3, 3)) * 0.05
        if predictor.model == "nav_aided":
            x = np.array([rng.uniform(3.0, 12.0), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.8)])
            P = A @ A.T + np.diag([1e-4, 1e-5, 0.1])
        else:
            x = np.array([rng.uniform(3.0, 12.0), rng.uniform(-0.4, 0.4), rng.normal(), rng.normal() * 0.1])
            B = rng.normal(size=(4, 4)) * 0.05
            P = B @ B.T + np.diag([1e-4, 1e-5, 0.5, 0.05])
        t = tracking._Track(i, x, P)
        t.rates = rng.normal(size=2) * 0.1
        tracks.append(t)
    if predictor.model == "nav_aided":
        tracks[0].x[0] = 0.3  # too close for the seafloor: no flow solution (fallback)
    return tracks


def _copy(tracks):
    return [
        tracking._Track(t.track_id, t.x.copy(), t.P.copy(), rates=np.array(t.rates, float)) for t in tracks
    ]


def _assert_same_tracks(few, batched):
    """Equal to rounding. ``F``'s height column is a 1 mm difference of two predicted ranges (m): the
    ~1e-15 m by which the two forms' sums round apart become ~1e-12 there, relative ~1e-10 in the
    covariance terms it feeds; rtol 1e-8 (filterpy's own check uses 1e-9 on one form against itself)."""
    for a, b in zip(few, batched, strict=True):
        np.testing.assert_allclose(a.x, b.x, rtol=1e-11, atol=1e-13)
        np.testing.assert_allclose(a.P, b.P, rtol=1e-8, atol=1e-15)
        for name in ("x_prior", "P_prior", "F", "Q"):
            if getattr(b, name) is not None:
                np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-8, atol=1e-15)
        np.testing.assert_allclose(
            np.asarray(a.rates, float), np.asarray(b.rates, float), rtol=1e-10, atol=1e-14
        )
        assert a.nav_degraded == b.nav_degraded


@pytest.mark.parametrize("with_nav", ["both pings", "previous missing", "none now"])
def test_nav_aided_few_track_predict_equals_the_batched_one(monkeypatch, with_nav):
    rng = np.random.default_rng(15)
    degraded = []  # the flow had no solution: fallback (both branches must run)
    for _ in range(10):
        mount = _random_mount(rng)
        predictor = NavAidedPredictor(mount)
        nav0, nav1 = _random_nav(rng, altitude_max_m=4.0), _random_nav(rng, altitude_max_m=4.0)
        prev = Scan(0, (), None if with_nav == "previous missing" else nav0)
        scan = Scan(
            100_000_000, (), None if with_nav == "none now" else nav1, NavUncertainty(0.03, 0.004, 0.1, 0.01)
        )
        tracks = _tracks_for(predictor, rng, 5)
        few, batched = _copy(tracks), _copy(tracks)
        monkeypatch.setattr(tracking, "_FEW_TRACKS", 8)
        predictor.predict(few, 0.1, prev, scan)
        monkeypatch.setattr(tracking, "_FEW_TRACKS", 0)
        predictor.predict(batched, 0.1, prev, scan)
        _assert_same_tracks(few, batched)
        degraded += [t.nav_degraded for t in few]
    assert all(degraded) if with_nav == "none now" else 0 < sum(degraded) < 0.7 * len(degraded)


def test_constant_velocity_few_track_predict_equals_the_batched_one(monkeypatch):
    rng = np.random.default_rng(23)
    predictor = ConstantVelocityPredictor()
    for dt in (0.05, 0.1, 0.37):
        tracks = _tracks_for(predictor, rng, 5)
        for t in tracks:  # a covariance that is symmetric only to rounding, as after a Joseph update
            t.P = t.P + rng.normal(size=(4, 4)) * 1e-17
        few, batched = _copy(tracks), _copy(tracks)
        monkeypatch.setattr(tracking, "_FEW_TRACKS", 8)
        predictor.predict(few, dt, Scan(0), Scan(1))
        monkeypatch.setattr(tracking, "_FEW_TRACKS", 0)
        predictor.predict(batched, dt, Scan(0), Scan(1))
        _assert_same_tracks(few, batched)
        assert few[2].x[0] == pytest.approx(tracks[2].x[0] + dt * tracks[2].x[2], abs=1e-12)  # it moved
        assert few[2].P[0, 0] > tracks[2].P[0, 0]


def test_track_state_in_plain_floats_reads_back_as_arrays():
    """A track written in plain floats reads back as numpy arrays; an array read and changed in place
    is what the plain-float path then sees (the numpy form became the authority)."""
    t = tracking._Track(0, np.array([5.0, 0.1, 0.2]), np.eye(3))
    t.set_state_lists([6.0, 0.2, 0.3], [[1.0, 0.5, 0.0], [0.5, 2.0, 0.0], [0.0, 0.0, 3.0]])
    np.testing.assert_array_equal(t.position_covariance(), [[1.0, 0.5], [0.5, 2.0]])
    assert t.x_list() == [6.0, 0.2, 0.3]
    assert isinstance(t.x, np.ndarray) and t.x.tolist() == [6.0, 0.2, 0.3]
    t.x[0] = 7.0
    t.P[1, 1] = 4.0
    x, P = t.state_lists()
    assert x == [7.0, 0.2, 0.3] and P[1][1] == 4.0 and t.x_list() == x
    np.testing.assert_array_equal(t.position_covariance(), [[1.0, 0.5], [0.5, 4.0]])
    assert t.x_prior is None and t.F is None
    t.set_prior([1.0, 2.0, 3.0], [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], tuple(range(9)), tuple(range(9)))
    assert t.F.shape == (3, 3) and t.F[1, 2] == 5.0 and t.x_prior.tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("model", ["nav_aided", "constant_velocity"])
def test_few_track_update_equals_the_batched_one(monkeypatch, model):
    rng = np.random.default_rng(16)
    predictor = NavAidedPredictor(_random_mount(rng)) if model == "nav_aided" else ConstantVelocityPredictor()
    for _ in range(10):
        tracks = _tracks_for(predictor, rng, 6)
        Z = np.array([t.x[:2] + rng.normal(size=2) * [0.05, 0.01] for t in tracks])
        R = np.array([np.diag(rng.uniform([1e-4, 1e-6], [1e-3, 1e-5])) for _ in tracks])
        R[:, 0, 1] = R[:, 1, 0] = 1e-6
        few, batched = _copy(tracks), _copy(tracks)
        monkeypatch.setattr(tracking, "_FEW_UPDATES", 8)
        predictor.update(few, Z, R)
        monkeypatch.setattr(tracking, "_FEW_UPDATES", 0)
        predictor.update(batched, Z, R)
        _assert_same_tracks(few, batched)
        assert not np.allclose(few[1].x, tracks[1].x)  # the update moved the state


def test_three_state_update_is_the_general_one_bit_for_bit():
    """:func:`tracking._update_one_3` (loops written out) against :func:`tracking._update_one`."""
    rng = np.random.default_rng(21)
    for _ in range(200):
        A = rng.normal(size=(3, 3))
        P = (A @ A.T + 0.1 * np.eye(3)).tolist()
        x = [rng.uniform(2, 30), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)]
        z = [x[0] + rng.normal() * 0.1, x[1] + rng.normal() * 0.01]
        r = rng.uniform(1e-5, 1e-2)
        R = [[r, 0.3 * r], [0.3 * r, 2 * r]]
        assert tracking._update_one_3(x, P, z, R) == tracking._update_one(x, P, z, R)
        assert tracking._update_one_3(x, P, z, R)[0] != x  # the update moved the state


def _crowded_scene(rng, n: int, m: int, range_spread_m: float, azimuth_half_rad: float, r_corr=2e-6):
    """``n`` predicted tracks and ``m`` detections packed in a small patch (8 m ahead): ``(ẑ, S, z, R)``."""
    lo, hi = [8.0, -azimuth_half_rad], [8.0 + range_spread_m, azimuth_half_rad]
    z_pred, z = rng.uniform(lo, hi, (n, 2)), rng.uniform(lo, hi, (m, 2))
    S = np.array([np.diag(rng.uniform([1e-3, 1e-5], [4e-3, 4e-5])) for _ in range(n)])
    R = np.array([np.diag([4e-4, 1e-5])] * m)
    R[:, 0, 1] = R[:, 1, 0] = r_corr
    return z_pred, S, z, R


def test_few_pair_association_equals_the_numpy_one(monkeypatch):
    """Gated global nearest neighbour with d² and row minima in plain floats (a few pairs) against the
    numpy path, on crowded random scenes (shared nearest detections, unassigned on both sides)."""
    rng = np.random.default_rng(17)
    gnn = tracking.GlobalNearestNeighbour(tracking.chi2_gate_2dof(0.99))
    n_conflicts = 0
    for _ in range(200):
        n, m = int(rng.integers(1, 7)), int(rng.integers(1, 7))
        z_pred, S, z, R = _crowded_scene(rng, n, m, 0.3, 0.05)
        monkeypatch.setattr(tracking, "_FEW_PAIRS", 64)
        few = gnn.associate(z_pred, S, z, R)
        monkeypatch.setattr(tracking, "_FEW_PAIRS", 0)
        ref = gnn.associate(z_pred, S, z, R)
        np.testing.assert_allclose(few.d2, ref.d2, rtol=1e-12)
        assert few.pairs == ref.pairs
        assert few.unassigned_tracks == ref.unassigned_tracks
        assert few.unassigned_measurements == ref.unassigned_measurements
        ok = ref.d2 <= gnn.gate_chi2
        n_conflicts += tracking._distinct_row_minima(ref.d2, ok) is None
    assert n_conflicts > 20  # the cluster solver ran behind both


def test_fan_plane_distance_one_equals_the_numpy_one():
    rng = np.random.default_rng(19)
    ra, rb = rng.uniform(0.5, 40.0, (2, 200))
    aa, ab = rng.uniform(-0.8, 0.8, (2, 200))
    ref = tracking.fan_plane_distance_m(ra, aa, rb, ab)
    got = [tracking._fan_plane_distance_one(*v) for v in zip(ra, aa, rb, ab, strict=True)]
    np.testing.assert_allclose(got, ref, rtol=1e-14)


# ---- the whole step -------------------------------------------------------------------------


def _cluttered_scans(rng, n_targets=6, n_pings=40):
    """Scans of still seafloor targets seen from a turning vehicle, with misses, clutter, targets that
    leave the view, a field of view and two pings without navigation (every branch of the step)."""
    from services.obstacle_tracker.tracking import FieldOfView, Measurement

    mount = g.SonarMount(tilt_rad=np.deg2rad(25.0), lever_arm_m=(0.5, 0.0, 0.2))
    d = rng.uniform(4.0, 11.0, n_targets)
    a = rng.uniform(-0.4, 0.4, n_targets)
    fov = FieldOfView(2.0, 12.0, -0.45, 0.45)
    R_cov = np.diag([0.03**2, 0.005**2])
    R_cov[0, 1] = R_cov[1, 0] = 2e-5
    scans, nav = [], NavKinematics(0.0, 0.0, 0.0, np.array([0.0, 0.0, 0.08]), np.array([1.0, 0.1, 0.0]), 3.0)
    for k in range(n_pings):
        nav_k = None if k in (17, 18) else nav
        if k:  # targets drift as still points would, roughly (exactness is not the point here)
            p = predict_polar(d, a, nav, mount, 0.1)
            d, a = np.where(p.valid, p.range_m, d - 0.1), np.where(p.valid, p.azimuth_rad, a)
        meas = [
            Measurement(float(d[i] + rng.normal(0, 0.02)), float(a[i] + rng.normal(0, 0.004)), R_cov, i)
            for i in range(n_targets)
            if rng.uniform() > 0.15 and fov.contains(d[i], a[i])
        ]
        for _ in range(int(rng.integers(0, 3))):  # clutter
            meas.append(Measurement(rng.uniform(3.0, 11.0), rng.uniform(-0.4, 0.4), R_cov, len(meas)))
        scans.append(Scan(1_000_000_000 + k * 100_000_000, tuple(meas), nav_k, field_of_view=fov))
    return scans, mount


@pytest.mark.parametrize("model", ["nav_aided", "constant_velocity"])
@pytest.mark.parametrize("plain_pairs", [10**6, 0])
def test_whole_step_with_plain_floats_equals_the_numpy_step(monkeypatch, model, plain_pairs):
    """Every fast path on (few tracks, pairs and updates in plain floats) against every one off, through
    whole tracker runs: the same tracks, statuses, associations and errors, values to rounding. With
    ``plain_pairs`` 0 the plain-float tracks feed the numpy association (nested lists converted there)."""
    rng = np.random.default_rng(20)
    scans, mount = _cluttered_scans(rng)

    def run(fast: bool):
        for name, fast_value in (("_FEW_TRACKS", 1000), ("_FEW_PAIRS", plain_pairs), ("_FEW_UPDATES", 1000)):
            monkeypatch.setattr(tracking, name, fast_value if fast else 0)
        predictor = NavAidedPredictor(mount) if model == "nav_aided" else ConstantVelocityPredictor()
        tracker = tracking.Tracker(predictor)
        return [tracker.step(s) for s in scans], tracker

    fast, fast_tracker = run(True)
    slow, slow_tracker = run(False)
    n_lost = n_left = 0
    for a, b in zip(fast, slow, strict=True):
        assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]
        assert a.unassigned_measurements == b.unassigned_measurements
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            assert (ta.status, ta.hits, ta.misses, ta.age, ta.measurement_index, ta.nav_degraded) == (
                tb.status, tb.hits, tb.misses, tb.age, tb.measurement_index, tb.nav_degraded
            )  # fmt: skip
            np.testing.assert_allclose(
                [ta.range_m, ta.azimuth_rad, ta.range_rate_mps, ta.azimuth_rate_radps],
                [tb.range_m, tb.azimuth_rad, tb.range_rate_mps, tb.azimuth_rate_radps],
                rtol=1e-9,
                atol=1e-12,
            )
            np.testing.assert_allclose(ta.covariance, tb.covariance, rtol=1e-8, atol=1e-15)
            n_lost += ta.status == "lost"
        assert [(e.track_id, e.measurement_index) for e in a.prediction_errors] == [
            (e.track_id, e.measurement_index) for e in b.prediction_errors
        ]
        np.testing.assert_allclose(
            [e.error_m for e in a.prediction_errors], [e.error_m for e in b.prediction_errors], rtol=1e-9
        )
        n_left += sum(t.left_view for t in fast_tracker._tracks)
    assert len(fast_tracker.prediction_errors) > 100 and n_lost > 0  # a real run, tracks lost as well
    assert fast_tracker.n_dropped_tentative == slow_tracker.n_dropped_tentative > 0


def test_plain_float_assignment_equals_solve_assignment():
    """Same algorithm, same steps: the same assignment, ties included (integer costs), either shape."""
    rng = np.random.default_rng(21)
    for k in range(400):
        n, m = int(rng.integers(1, 8)), int(rng.integers(1, 8))
        C = rng.integers(0, 4, (n, m)).astype(float) if k % 2 else rng.uniform(0.0, 20.0, (n, m))
        rows, cols = tracking.solve_assignment(C)
        assert tracking._solve_assignment_few(C.tolist()) == list(
            zip(rows.tolist(), cols.tolist(), strict=True)
        )


def test_plain_float_clusters_equal_the_numpy_ones(monkeypatch):
    """Crowded scenes (clusters of several tracks sharing detections): the clusters solved in plain
    floats against numpy's, the same pairs; and both optimal (brute force over every assignment)."""
    import itertools

    rng = np.random.default_rng(22)
    gnn = tracking.GlobalNearestNeighbour(tracking.chi2_gate_2dof(0.99))
    n_solved = 0
    for _ in range(150):
        n, m = int(rng.integers(2, 6)), int(rng.integers(2, 6))
        z_pred, S, z, R = _crowded_scene(rng, n, m, 0.2, 0.03, r_corr=0.0)
        monkeypatch.setattr(tracking, "_FEW_PAIRS", 0)
        monkeypatch.setattr(tracking, "_FEW_CLUSTER_COSTS", 10**6)
        few = gnn.associate(z_pred, S, z, R)
        monkeypatch.setattr(tracking, "_FEW_CLUSTER_COSTS", 0)
        ref = gnn.associate(z_pred, S, z, R)
        assert few.pairs == ref.pairs and few.unassigned_measurements == ref.unassigned_measurements
        ok = ref.d2 <= gnn.gate_chi2
        if tracking._distinct_row_minima(ref.d2, ok) is not None:
            continue
        n_solved += 1

        def cost(pairs, d2=ref.d2, n_free=n + m):  # Σ d² + γ per unassigned track or detection
            return sum(d2[i, j] for i, j in pairs) + gnn.gate_chi2 * (n_free - 2 * len(pairs))

        best = math.inf
        for cols in itertools.product(range(-1, m), repeat=n):  # -1: track unassigned
            taken = [c for c in cols if c >= 0]
            if len(set(taken)) == len(taken) and all(ok[i, c] for i, c in enumerate(cols) if c >= 0):
                best = min(best, cost([(i, c) for i, c in enumerate(cols) if c >= 0]))
        assert cost(few.pairs) == pytest.approx(best, rel=1e-12)
    assert n_solved > 40  # the solver ran, not only the row minima
