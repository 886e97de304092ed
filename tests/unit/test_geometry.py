"""The geometry module against independent derivations.

Each check derives the expected value a second way, without the function under test: rotations from
quaternions, Euler rate maps from a finite difference of R(t), the effective region from brute-force
ray casting onto the seafloor plane, the centre beam from paper 001 eq. 5-6, rows from paper 001 eq. 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.common import geometry as g

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
angle = st.floats(-np.pi, np.pi, allow_nan=False)
any_angle = st.floats(-20.0, 20.0, allow_nan=False)
pitch_ok = st.floats(-1.45, 1.45, allow_nan=False)  # away from the ZYX singularity at ±90°


# --- an independent rotation construction: unit quaternions --------------------------------------


def quat_axis_angle(axis, angle_rad) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle_rad / 2)], np.sin(angle_rad / 2) * axis])


def quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_rotate(q, v) -> np.ndarray:
    """q v q*, the active rotation of vector v."""
    qc = q * np.array([1.0, -1.0, -1.0, -1.0])
    return quat_mul(quat_mul(q, np.concatenate([[0.0], v])), qc)[1:]


def quat_matrix(q) -> np.ndarray:
    return np.stack([quat_rotate(q, e) for e in np.eye(3)], axis=1)


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_matrix(q / np.linalg.norm(q))


def vee(S) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2.0


# --- rotations ------------------------------------------------------------------------------------


@PROPERTY
@given(angle, pitch_ok, angle)
def test_rotation_zyx_equals_quaternion_product_z_y_x(roll, pitch, yaw):
    q = quat_mul(
        quat_mul(quat_axis_angle([0, 0, 1], yaw), quat_axis_angle([0, 1, 0], pitch)),
        quat_axis_angle([1, 0, 0], roll),
    )
    np.testing.assert_allclose(g.rotation_zyx(roll, pitch, yaw), quat_matrix(q), atol=1e-12)


def test_rotation_zyx_physical_meaning_in_ned_frd():
    # yaw 90°: the nose points east
    np.testing.assert_allclose(g.rotation_zyx(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # pitch +10°: nose up, i.e. the body x axis gets a negative (upward) NED z
    nose = g.rotation_zyx(0, np.radians(10), 0) @ [1, 0, 0]
    assert nose[2] == pytest.approx(-np.sin(np.radians(10)))
    # roll +10°: starboard down, the body y axis gets a positive (downward) z
    starboard = g.rotation_zyx(np.radians(10), 0, 0) @ [0, 1, 0]
    assert starboard[2] == pytest.approx(np.sin(np.radians(10)))


def test_rotation_zyx_broadcasts():
    roll = np.linspace(-1, 1, 5)
    R = g.rotation_zyx(roll[:, None], 0.2, np.array([0.1, 0.3]))
    assert R.shape == (5, 2, 3, 3)
    np.testing.assert_allclose(R[3, 1], g.rotation_zyx(roll[3], 0.2, 0.3))


@PROPERTY
@given(any_angle, pitch_ok, any_angle)
def test_euler_zyx_inverts_rotation_zyx_with_wrap(roll, pitch, yaw):
    r, p, y = g.euler_zyx(g.rotation_zyx(roll, pitch, yaw))
    # same angle modulo 2π (compare on the circle, the wrap point is ±π)
    assert abs(np.angle(np.exp(1j * (r - roll)))) < 1e-9
    assert abs(np.angle(np.exp(1j * (y - yaw)))) < 1e-9
    assert p == pytest.approx(pitch, abs=1e-9)
    assert -np.pi < r <= np.pi and -np.pi < y <= np.pi


def test_euler_zyx_of_wrapped_yaw():
    _, _, y = g.euler_zyx(g.rotation_zyx(0.0, 0.0, np.radians(190)))
    assert y == pytest.approx(np.radians(-170))


def test_wrap_angle_interval():
    a = np.array([-3 * np.pi, -np.pi, 0.0, np.pi, 3 * np.pi + 0.1, 7.0])
    w = g.wrap_angle(a)
    assert np.all((w >= -np.pi) & (w < np.pi))
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * a), atol=1e-12)


# --- SO(3) exp / log --------------------------------------------------------------------------------


@PROPERTY
@given(st.floats(1e-3, np.pi - 1e-3), st.integers(0, 2**32 - 1))
def test_so3_exp_equals_quaternion_axis_angle(theta, seed):
    axis = np.random.default_rng(seed).normal(size=3)
    axis /= np.linalg.norm(axis)
    R = g.so3_exp(theta * axis)
    np.testing.assert_allclose(R, quat_matrix(quat_axis_angle(axis, theta)), atol=1e-12)
    np.testing.assert_allclose(g.so3_log(R), theta * axis, atol=1e-10)


@pytest.mark.parametrize("theta", [0.0, 1e-12, 1e-9, 1e-7, 1e-6, 1.5e-6, 1e-4, 0.5])
def test_so3_exp_log_near_zero(theta):
    w = theta * np.array([0.48, -0.6, 0.64])
    R = g.so3_exp(w)
    np.testing.assert_allclose(R, quat_matrix(quat_axis_angle([0.48, -0.6, 0.64], theta)), atol=1e-15)
    np.testing.assert_allclose(g.so3_log(R), w, rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("gap", [0.0, 1e-10, 1e-7, 1e-5, 1e-4, 9.9e-4, 1.01e-3, 1e-2])
def test_so3_log_near_pi(gap):
    rng = np.random.default_rng(7)
    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w = (np.pi - gap) * axis
        R = quat_matrix(quat_axis_angle(axis, np.pi - gap))
        log = g.so3_log(R)
        if gap == 0.0:  # at exactly π, w and -w are the same rotation
            err = min(np.abs(log - w).max(), np.abs(log + w).max())
        else:
            err = np.abs(log - w).max()
        assert err < 1e-9, (gap, axis, log)
        np.testing.assert_allclose(g.so3_exp(log), R, atol=1e-12)


def test_so3_log_batch_mixes_small_regular_and_near_pi():
    axes = np.array([[1.0, 0, 0], [0, 0.6, 0.8], [0, 0, 1.0], [0.6, 0.8, 0]])
    thetas = np.array([1e-8, 1.0, np.pi - 1e-6, 2.5])
    w = axes * thetas[:, None]
    Rs = np.stack([quat_matrix(quat_axis_angle(a, t)) for a, t in zip(axes, thetas, strict=True)])
    np.testing.assert_allclose(g.so3_log(Rs), w, atol=1e-10)
    np.testing.assert_allclose(g.so3_exp(w), Rs, atol=1e-12)


def test_skew_is_cross_product():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 3))
    np.testing.assert_allclose(g.skew(a) @ b, np.cross(a, b), atol=1e-15)


# --- interpolation --------------------------------------------------------------------------------


def test_interpolate_rotation_across_180_yaw():
    R0 = g.rotation_zyx(0.0, 0.0, np.radians(179.0))
    R1 = g.rotation_zyx(0.0, 0.0, np.radians(-179.0))
    _, _, y_mid = g.euler_zyx(g.interpolate_rotation(R0, R1, 0.5))
    assert abs(abs(y_mid) - np.pi) < 1e-12  # through 180°, not through 0°
    _, _, y_q = g.euler_zyx(g.interpolate_rotation(R0, R1, 0.25))
    assert y_q == pytest.approx(np.radians(179.5), abs=1e-12)
    _, _, y_x = g.euler_zyx(g.interpolate_rotation(R0, R1, 1.5))  # extrapolation
    assert y_x == pytest.approx(np.radians(-178.0), abs=1e-12)


def test_interpolate_rotation_is_the_geodesic():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R0, R1 = random_rotation(rng), random_rotation(rng)
        total = np.arccos(np.clip((np.trace(R0.T @ R1) - 1) / 2, -1, 1))
        if total > np.pi - 1e-3:
            continue
        np.testing.assert_allclose(g.interpolate_rotation(R0, R1, 0.0), R0, atol=1e-12)
        np.testing.assert_allclose(g.interpolate_rotation(R0, R1, 1.0), R1, atol=1e-10)
        Ra = g.interpolate_rotation(R0, R1, 0.3)
        d0 = np.arccos(np.clip((np.trace(R0.T @ Ra) - 1) / 2, -1, 1))
        d1 = np.arccos(np.clip((np.trace(Ra.T @ R1) - 1) / 2, -1, 1))
        assert d0 == pytest.approx(0.3 * total, abs=1e-7)
        assert d1 == pytest.approx(0.7 * total, abs=1e-7)


# --- Euler rates <-> body rates against a finite difference of R(t) -------------------------------


@PROPERTY
@given(angle, st.floats(-1.3, 1.3), angle, st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_euler_rates_to_body_rates_is_vee_of_rt_rdot(roll, pitch, yaw, rates):
    dt = 1e-6
    a0 = np.array([roll, pitch, yaw])
    ad = np.asarray(rates)
    Rp = g.rotation_zyx(*(a0 + dt * ad))
    Rm = g.rotation_zyx(*(a0 - dt * ad))
    R = g.rotation_zyx(*a0)
    omega_fd = vee(R.T @ (Rp - Rm) / (2 * dt))  # ω = vee(Rᵀ Ṙ), body frame
    omega = g.euler_rates_to_body_rates(roll, pitch, *ad)
    np.testing.assert_allclose(omega, omega_fd, atol=1e-8)
    np.testing.assert_allclose(g.body_rates_to_euler_rates(roll, pitch, omega), ad, atol=1e-9)


def test_body_rates_for_pure_yaw_rate_when_pitched():
    # a yaw rate seen from a body pitched by θ has a roll-axis component -sin θ·ψ̇
    w = g.euler_rates_to_body_rates(0.0, np.radians(30), 0.0, 0.0, 1.0)
    np.testing.assert_allclose(w, [-0.5, 0.0, np.cos(np.radians(30))], atol=1e-15)


# --- the sonar mount --------------------------------------------------------------------------------


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0, 20.0, 45.0, 80.0])
def test_tilted_sonar_boresight_points_down_by_tilt(tilt_deg):
    mount = g.SonarMount(tilt_rad=np.radians(tilt_deg), lever_arm_m=(1.0, 0.2, 0.3))
    p, R = g.sonar_pose([10.0, 5.0, 20.0], np.eye(3), mount)
    boresight = R @ [1.0, 0.0, 0.0]
    depression = np.degrees(np.arcsin(boresight[2]))  # NED z is down: positive = below the horizon
    assert depression == pytest.approx(tilt_deg, abs=1e-12)
    assert boresight[1] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(p, [11.0, 5.2, 20.3])
    # the sonar's starboard axis stays horizontal and to starboard
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_tilt_and_vehicle_pitch_combine():
    mount = g.SonarMount(tilt_rad=np.radians(20.0), lever_arm_m=(2.0, 0.0, 0.0))
    R_wb = g.rotation_zyx(0.0, np.radians(5.0), np.radians(90.0))  # nose up 5°, heading east
    p, R = g.sonar_pose([0.0, 0.0, 0.0], R_wb, mount)
    b = R @ [1.0, 0.0, 0.0]
    assert np.degrees(np.arcsin(b[2])) == pytest.approx(15.0)
    assert b[0] == pytest.approx(0.0, abs=1e-15) and b[1] > 0  # looks east
    np.testing.assert_allclose(p, [0.0, 2 * np.cos(np.radians(5)), -2 * np.sin(np.radians(5))], atol=1e-15)


@PROPERTY
@given(
    st.floats(0.1, 100.0),
    st.floats(-1.2, 1.2),
    st.floats(-1.5, 1.5),
    st.integers(0, 2**32 - 1),
)
def test_world_to_sonar_polar_round_trip(r, azimuth, elevation, seed):
    rng = np.random.default_rng(seed)
    R_ws = random_rotation(rng)
    pos = rng.normal(scale=50.0, size=3)
    world = g.sonar_polar_to_world(r, azimuth, elevation, pos, R_ws)
    r2, a2, e2 = g.world_to_sonar_polar(world, pos, R_ws)
    assert r2 == pytest.approx(r, rel=1e-12)
    assert a2 == pytest.approx(azimuth, abs=1e-9)
    assert e2 == pytest.approx(elevation, abs=1e-7)
    # independent: the world point is pos + R·(r·u)
    u = [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    np.testing.assert_allclose(world, pos + R_ws @ (r * np.asarray(u)), atol=1e-9)


def test_world_to_sonar_polar_of_a_point_ahead_and_below():
    mount = g.SonarMount(tilt_rad=np.radians(30.0))
    p, R = g.sonar_pose([0.0, 0.0, 0.0], np.eye(3), mount)
    # a point 10 m north and 5 m down, 2 m to starboard
    r, a, e = g.world_to_sonar_polar([10.0, 2.0, 5.0], p, R)
    assert r == pytest.approx(np.sqrt(129.0))
    # in the sonar frame: rotate world by +30° pitch about y (undo the tilt)
    x = 10 * np.cos(np.radians(30)) + 5 * np.sin(np.radians(30))
    z = -10 * np.sin(np.radians(30)) + 5 * np.cos(np.radians(30))
    assert a == pytest.approx(np.arctan2(2.0, x))
    assert e == pytest.approx(np.arcsin(z / np.sqrt(129.0)))


# --- effective region against brute-force ray casting ---------------------------------------------


def brute_force_region(h, R_ws, azimuth, width, n=20001):
    """Cast n rays across the vertical beam, intersect each with the plane z = h below the sonar."""
    e = np.linspace(-width / 2, width / 2, n)
    u = np.stack([np.cos(e) * np.cos(azimuth), np.cos(e) * np.sin(azimuth), np.sin(e)], axis=-1)
    down = (u @ R_ws.T)[:, 2]
    hits = down > 0
    if not hits.any():
        return np.inf, np.inf
    ranges = h / down[hits]
    r_far = np.inf if not hits.all() else ranges.max()
    return ranges.min(), r_far


@pytest.mark.parametrize("seed", range(12))
def test_effective_region_matches_brute_force_with_roll_and_pitch(seed):
    rng = np.random.default_rng(seed)
    tilt = np.radians(rng.uniform(10, 60))
    width = np.radians(rng.uniform(8, 20))
    roll, pitch, yaw = np.radians(rng.uniform(-20, 20)), np.radians(rng.uniform(-15, 15)), rng.uniform(-3, 3)
    h = rng.uniform(1.0, 30.0)
    _, R_ws = g.sonar_pose([0, 0, 0], g.rotation_zyx(roll, pitch, yaw), g.SonarMount(tilt_rad=tilt))
    az = np.radians(np.sort(rng.uniform(-35, 35, size=9)))
    r_emin, r_emax, e_steep, e_shallow = g.effective_region(h, R_ws, az, width)
    assert r_emin.shape == az.shape
    for j, a in enumerate(az):
        bmin, bmax = brute_force_region(h, R_ws, a, width)
        assert r_emin[j] == pytest.approx(bmin, rel=1e-6)
        if np.isinf(bmax):
            assert np.isinf(r_emax[j])
        else:
            # the shallowest ray is where the range is most sensitive: the grid gives a lower bound
            assert r_emax[j] == pytest.approx(bmax, rel=1e-5)
            assert r_emax[j] >= bmax * (1 - 1e-12)
        # the returned elevations are the rays that produce those ranges
        d_steep = (R_ws @ g.ray_direction(a, e_steep[j]))[2]
        assert h / d_steep == pytest.approx(r_emin[j], rel=1e-12)
        assert -width / 2 - 1e-15 <= e_steep[j] <= width / 2 + 1e-15


def _levelling_rotation(gradient) -> tuple[np.ndarray, float]:
    """The rotation taking the sloped plane's unit normal (-g_n, -g_e, 1)/|.| onto world down (0, 0, 1),
    and |(-g_n, -g_e, 1)|: in that frame the plane is level, at h/|.| below a point h above it vertically."""
    n = np.array([-gradient[0], -gradient[1], 1.0])
    norm = float(np.linalg.norm(n))
    n /= norm
    axis = np.cross(n, [0.0, 0.0, 1.0])
    angle = np.arcsin(np.linalg.norm(axis))
    Q = g.so3_exp(axis / np.linalg.norm(axis) * angle) if angle > 0 else np.eye(3)
    assert np.allclose(Q @ n, [0.0, 0.0, 1.0])
    return Q, norm


@pytest.mark.parametrize("seed", range(8))
def test_effective_region_on_a_sloped_plane_is_the_level_one_of_the_levelled_frame(seed):
    """Independent derivation: turn the world so that the plane is level (its normal down) and cast rays
    at the level plane there (brute force), at the perpendicular distance h/|n|."""
    rng = np.random.default_rng(100 + seed)
    tilt, width = np.radians(rng.uniform(10, 50)), np.radians(rng.uniform(8, 20))
    roll, pitch, yaw = np.radians(rng.uniform(-10, 10)), np.radians(rng.uniform(-8, 8)), rng.uniform(-3, 3)
    grad = rng.uniform(-0.1, 0.1, size=2)
    h = rng.uniform(1.0, 20.0)
    _, R_ws = g.sonar_pose([0, 0, 0], g.rotation_zyx(roll, pitch, yaw), g.SonarMount(tilt_rad=tilt))
    az = np.radians(np.sort(rng.uniform(-30, 30, size=7)))
    r_emin, r_emax, _, _ = g.effective_region(h, R_ws, az, width, floor_gradient=grad)
    Q, norm = _levelling_rotation(grad)
    table = g.EffectiveRegionTable(az, width)
    r_fast, u_steep = table.steepest_rays(h, R_ws, grad)
    np.testing.assert_allclose(r_fast[0], r_emin, rtol=1e-12)
    for j, a in enumerate(az):
        bmin, bmax = brute_force_region(h / norm, Q @ R_ws, a, width)
        assert r_emin[j] == pytest.approx(bmin, rel=1e-6)
        if np.isfinite(bmax):
            assert r_emax[j] == pytest.approx(bmax, rel=1e-5)
        # the point at r_emin on the steepest ray is on the plane z = h + g·(n, e) (sonar at 0)
        x = r_emin[j] * (R_ws @ u_steep[j])
        assert x[2] == pytest.approx(h + grad[0] * x[0] + grad[1] * x[1], abs=1e-9)
    # a vehicle heading north up a 5 % slope (depth falling northwards) meets the floor sooner
    _, R_level = g.sonar_pose([0, 0, 0], np.eye(3), g.SonarMount(tilt_rad=tilt))
    flat = g.effective_region(h, R_level, az, width)[0]
    up = g.effective_region(h, R_level, az, width, floor_gradient=(-0.05, 0.0))[0]
    assert np.all(up < flat)


def test_effective_region_roll_makes_the_boundary_asymmetric():
    tilt, width, h = np.radians(30.0), np.radians(14.0), 5.0
    _, R_ws = g.sonar_pose([0, 0, 0], g.rotation_zyx(np.radians(10.0), 0, 0), g.SonarMount(tilt_rad=tilt))
    r_emin, _, _, _ = g.effective_region(h, R_ws, np.radians([-20.0, 0.0, 20.0]), width)
    # starboard down: the starboard beam meets the seafloor sooner than the port beam
    assert r_emin[2] < r_emin[1] < r_emin[0]


def test_effective_region_steep_ray_inside_the_beam():
    # a sonar looking almost straight down: the vertical ray lies inside the beam, r_emin = h exactly
    _, R_ws = g.sonar_pose([0, 0, 0], np.eye(3), g.SonarMount(tilt_rad=np.radians(85.0)))
    r_emin, _, e_steep, _ = g.effective_region(4.0, R_ws, np.array([0.0]), np.radians(14.0))
    assert r_emin[0] == pytest.approx(4.0, rel=1e-12)
    assert np.degrees(e_steep[0]) == pytest.approx(5.0)


@pytest.mark.parametrize(
    "h, tilt_deg, width_deg", [(3.18, 45.0, 14.0), (2.0, 20.0, 14.0), (10.0, 15.0, 15.0), (1.0, 7.0, 14.0)]
)
def test_effective_region_centre_beam_is_paper_001_eq_5_6(h, tilt_deg, width_deg):
    t, s = np.radians(tilt_deg), np.radians(width_deg)
    # paper 001 eq. 5-6, written out here
    want_min = h / np.sin(t + s / 2)
    want_max = h / np.sin(t - s / 2) if t > s / 2 else np.inf
    c_min, c_max = g.effective_region_centre_beam(h, t, s)
    assert c_min == pytest.approx(want_min) and c_max == pytest.approx(want_max)
    _, R_ws = g.sonar_pose([0, 0, 0], np.eye(3), g.SonarMount(tilt_rad=t))
    r_emin, r_emax, e_steep, e_shallow = g.effective_region(h, R_ws, np.array([0.0]), s)
    assert r_emin[0] == pytest.approx(want_min, rel=1e-12)
    assert r_emax[0] == pytest.approx(want_max, rel=1e-12)
    assert e_steep[0] == pytest.approx(s / 2) and e_shallow[0] == pytest.approx(-s / 2)


def test_effective_region_off_centre_beam_is_farther_than_centre():
    # level vehicle, tilt t: an off-centre beam's steepest ray dips less, so r_emin grows with |azimuth|
    t, s, h = np.radians(20.0), np.radians(14.0), 3.0
    _, R_ws = g.sonar_pose([0, 0, 0], np.eye(3), g.SonarMount(tilt_rad=t))
    az = np.radians([0.0, 7.0, 14.5])
    r_emin, _, _, _ = g.effective_region(h, R_ws, az, s)
    # exact: the down component of R·u(a, s/2) for a level mount is cos e cos a sin t + sin e cos t
    d = np.cos(s / 2) * np.cos(az) * np.sin(t) + np.sin(s / 2) * np.cos(t)
    np.testing.assert_allclose(r_emin, h / d, rtol=1e-12)
    assert r_emin[0] < r_emin[1] < r_emin[2]


# --- rows <-> ranges --------------------------------------------------------------------------------


def test_range_of_row_is_paper_001_eq_1_shifted_to_zero_based():
    r_min, r_max, M = 1.676, 6.676, 512
    eps = (r_max - r_min) / M  # paper 001 eq. 3
    i_paper = np.arange(1, M + 1)
    r_paper = r_min + eps * (i_paper - 0.5)  # paper 001 eq. 1, 1-based
    np.testing.assert_allclose(g.range_of_row(i_paper - 1, r_min, r_max, M), r_paper, rtol=1e-15)
    assert g.range_of_row(0, r_min, r_max, M) == pytest.approx(r_min + eps / 2)
    assert g.range_of_row(M - 1, r_min, r_max, M) == pytest.approx(r_max - eps / 2)
    assert g.range_resolution(r_min, r_max, M) == pytest.approx(5.0 / 512)


@PROPERTY
@given(st.floats(-0.5, 2047.5), st.floats(0.0, 10.0), st.floats(0.5, 100.0), st.integers(16, 2048))
def test_row_of_range_inverts_range_of_row(row, r_min, span, M):
    r = g.range_of_row(row, r_min, r_min + span, M)
    assert g.row_of_range(r, r_min, r_min + span, M) == pytest.approx(row, abs=1e-8)
    # the window's edges are the outer edges of the first and last rows
    assert g.row_of_range(r_min, r_min, r_min + span, M) == pytest.approx(-0.5)
    assert g.row_of_range(r_min + span, r_min, r_min + span, M) == pytest.approx(M - 0.5)


def test_janus_beams_lean_by_the_beam_angle_towards_their_azimuths():
    from services.common.geometry import janus_beam_directions

    d = janus_beam_directions(np.radians(30.0))
    assert d.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(np.degrees(np.arccos(d[:, 2])), 30.0)  # angle from the down axis
    np.testing.assert_allclose(d[0], [0.5, 0.0, np.sqrt(3) / 2], atol=1e-15)  # beam 1 leans forward
    np.testing.assert_allclose(d[:, :2].sum(axis=0), 0.0, atol=1e-15)  # opposed pairs cancel
    d45 = janus_beam_directions(np.radians(20.0), np.radians([45.0, 135.0, 225.0, 315.0]))
    np.testing.assert_allclose(np.degrees(np.arctan2(d45[:, 1], d45[:, 0])), [45, 135, -135, -45])
