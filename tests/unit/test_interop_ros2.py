"""The ROS 2 mappings (services/interop/ros2.py): flsight -> CDR -> flsight through rosbags.

Every round trip serialises with rosbags' ``serialize_cdr`` and decodes with rosbags' ``deserialize_cdr``
(an independent CDR implementation), maps back and compares field by field with the input. Frame
conventions are checked against constructions that do not use the module's axis swaps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas.mapping import MapGrid, ScanLine
from schemas.nav import DvlVelocity, NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Track, Tracks
from schemas.trigger import InspectionTrigger
from services.common.geometry import ray_direction, rot_x, rot_y, rot_z, rotation_zyx
from services.interop import ros2
from services.interop.ros2 import Ros2MappingError

STAMP = 1_767_225_600_123_456_789  # 2026-01-01, with every nanosecond digit in use


@pytest.fixture(scope="module")
def ts():
    return ros2.typestore()


def cdr(ts, msg, typename):
    """Through rosbags' CDR and back: the bytes ROS 2 would carry, decoded independently of our code."""
    raw = bytes(ts.serialize_cdr(msg, typename))
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation header
    return ts.deserialize_cdr(raw, typename)


def fields_back(ts, msg, cls):
    return ros2.ros_fields(cdr(ts, ros2.fields_to_ros(msg, ts, vehicle="auv1"), ros2.DIAGNOSTIC_ARRAY), cls)


def sonar_frame(dtype="u1", scale="log_db", **over) -> SonarFrame:
    rng = np.random.default_rng(3)
    n_ranges, n_beams = 40, 12
    if dtype == "f4":
        image = rng.random((n_ranges, n_beams), dtype=np.float32)
    else:
        image = rng.integers(0, np.iinfo(dtype).max, (n_ranges, n_beams)).astype(dtype)
    # not uniform: a real table (ARIS, Oculus) is not, and the mapping must not assume it
    az = np.sort(rng.uniform(-0.6, 0.6, n_beams))
    fields = dict(
        image=image,
        scale=scale,
        db_range=80.0 if scale == "log_db" else None,
        azimuths_rad=az,
        range_min_m=1.676,
        range_max_m=6.676,
        sound_speed_mps=1483.7,
        frequency_hz=1.1e6 + 0.3,
        tx_beamwidth_rad=math.radians(14.0),
        rx_beamwidth_rad=math.radians(0.3),
        tilt_rad=math.radians(45.0),
        near_field_corrupt_rows=5,
        device="didson",
    )
    fields.update(over)
    return SonarFrame.build(STAMP, seq=17, source="sensor_bridge/sim", **fields)


def nav_state(roll=0.1, pitch=-0.2, yaw=2.5) -> NavState:
    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 3))
    return NavState.build(
        STAMP,
        seq=4,
        source="navigation",
        ping_seq=4,
        valid=True,
        extrapolated=False,
        position_ned_m=np.array([12.5, -3.25, 7.125]),
        position_covariance=A @ A.T,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        omega_body_radps=np.array([0.01, -0.02, 0.03]),
        rates_source="mru",
        velocity_body_mps=np.array([0.5, 0.04, -0.02]),
        velocity_valid=True,
        velocity_covariance=B @ B.T,
        altitude_m=2.4,
        altitude_source="dvl",
        depth_m=7.1,
        bottom_lock=True,
        distance_travelled_m=18.3,
        origin_lat_deg=47.6,
        origin_lon_deg=-122.3,
        lat_deg=47.6001,
        lon_deg=-122.3002,
        coast_sigma_m=0.0,
        altitude_sigma_m=0.05,
        seafloor_depth_m=9.5,
        seafloor_gradient=np.array([0.01, -0.02]),
        seafloor_sigma_m=0.1,
    )


def assert_same_message(back, want, close: dict[str, float] | None = None):
    """Field by field: arrays equal (dtype too), floats equal, except the named fields to a tolerance."""
    close = close or {}
    assert back.header == want.header
    for name in type(want).model_fields:
        if name == "header":
            continue
        a, b = getattr(back, name), getattr(want, name)
        if isinstance(b, np.ndarray):
            assert a.dtype == b.dtype and a.shape == b.shape, name
            if name in close:
                np.testing.assert_allclose(a, b, rtol=0, atol=close[name], err_msg=name)
            else:
                np.testing.assert_array_equal(a, b, err_msg=name)
        elif name in close:
            assert a == pytest.approx(b, abs=close[name]), name
        else:
            assert a == b and type(a) is type(b), name


# ---------------------------------------------------------------------------------------------
# Sonar
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", ["u1", "u2", "f4"])
def test_sonar_frame_round_trip_through_rosbags_cdr(ts, dtype):
    frame = sonar_frame(dtype)
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts, vehicle="auv1"), ros2.PROJECTED_SONAR_IMAGE)
    back = ros2.ros_to_sonar_frame(img, fields_back(ts, frame, SonarFrame))
    # azimuths travel as unit vectors (0, sin, cos): atan2 gives them back to rounding
    assert_same_message(back, frame, close={"azimuths_rad": 1e-15})


def test_sonar_image_layout_dtype_and_directions_in_the_message(ts):
    frame = sonar_frame("u2")
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts, vehicle="auv1"), ros2.PROJECTED_SONAR_IMAGE)
    assert img.header.frame_id == "auv1/sonar"
    assert (img.header.stamp.sec, img.header.stamp.nanosec) == (1_767_225_600, 123_456_789)
    assert img.image.dtype == 2 and not img.image.is_bigendian and img.image.beam_count == 12  # DTYPE_UINT16
    # row-major, beams fastest: sample (row i, beam j) is the 2-byte word i * n_beams + j
    words = np.asarray(img.image.data, np.uint8).view("<u2")
    assert words[7 * 12 + 5] == frame.image[7, 5] and words[39 * 12 + 11] == frame.image[39, 11]
    # bin centres of paper 001 eq. 1: r_min + (i + 0.5) * (r_max - r_min) / M, as float32
    eps = (6.676 - 1.676) / 40
    np.testing.assert_array_equal(img.ranges, np.float32(1.676 + eps * (np.arange(40) + 0.5)))
    # ProjectedSonarImage's frame is X up, Y starboard, Z forward: a beam at +θ (starboard) points to
    # (0, sin θ, cos θ); in flsight's sonar frame (x forward, y starboard, z down) it is geometry's
    # ray_direction(θ, 0)
    d = np.array([[v.x, v.y, v.z] for v in img.beam_directions])
    np.testing.assert_allclose(d[:, 0], 0.0, atol=0)
    assert np.all(np.sign(d[:, 1]) == np.sign(frame.azimuths_rad))
    np.testing.assert_allclose(d @ ros2.R_FLS_ROSSONAR.T, ray_direction(frame.azimuths_rad, 0.0), atol=1e-15)
    assert img.ping_info.frequency == np.float32(1.1e6 + 0.3)
    assert len(img.ping_info.rx_beamwidths) == 12


def test_sonar_from_a_foreign_driver_without_fields_takes_the_callers_scale(ts):
    """An inbound image (no flsight fields): the window from the float32 bin centres, the rest float32."""
    frame = sonar_frame("u1")
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts, vehicle="auv1"), ros2.PROJECTED_SONAR_IMAGE)
    back = ros2.ros_to_sonar_frame(img, scale="vendor", device="oculus-m1200d", seq=3, source="ros2")
    assert back.scale == "vendor" and back.db_range is None and back.tilt_rad is None
    assert back.device == "oculus-m1200d" and back.header.seq == 3 and back.header.frame_id == "sonar"
    np.testing.assert_array_equal(back.image, frame.image)
    assert back.range_min_m == pytest.approx(1.676, abs=2e-6)  # float32 centres near 6.7 m: ulp 4.8e-7
    assert back.range_max_m == pytest.approx(6.676, abs=2e-6)
    assert back.frequency_hz == float(np.float32(frame.frequency_hz))
    assert back.sound_speed_mps == float(np.float32(1483.7))
    assert back.rx_beamwidth_rad == float(np.float32(frame.rx_beamwidth_rad))


def test_sonar_rejects_what_a_sonar_frame_cannot_hold(ts):
    frame = sonar_frame("u1")
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts), ros2.PROJECTED_SONAR_IMAGE)
    img.image.dtype = 1  # DTYPE_INT8
    with pytest.raises(Ros2MappingError, match="image.dtype"):
        ros2.ros_to_sonar_frame(img)
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts), ros2.PROJECTED_SONAR_IMAGE)
    img.ranges = img.ranges.copy()
    img.ranges[10] += 0.05  # a bin 5 cm off: not a uniform window
    with pytest.raises(Ros2MappingError, match="ranges"):
        ros2.ros_to_sonar_frame(img)
    img = cdr(ts, ros2.sonar_frame_to_ros(frame, ts), ros2.PROJECTED_SONAR_IMAGE)
    img.image.data = img.image.data[:-1]
    with pytest.raises(Ros2MappingError, match="image.data"):
        ros2.ros_to_sonar_frame(img)
    late = frame.model_copy(update={"header": frame.header.model_copy(update={"stamp_ns": 2**31 * 10**9})})
    with pytest.raises(Ros2MappingError, match="header.stamp"):
        ros2.sonar_frame_to_ros(late, ts)


# ---------------------------------------------------------------------------------------------
# Navigation: NED/FRD -> ENU/FLU
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(20))
def test_enu_flu_rotation_equals_rep103_construction(seed):
    """T · R_ned_frd · S equals Rz(π/2 - ψ) · Ry(-θ) · Rx(φ): ENU yaw counter-clockwise from east,
    nose-up pitch a negative turn about FLU's left axis, roll unchanged."""
    rng = np.random.default_rng(seed)
    roll, pitch, yaw = rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi)
    R = ros2.rotation_enu_flu(rotation_zyx(roll, pitch, yaw))
    want = rot_z(math.pi / 2 - yaw) @ rot_y(-pitch) @ rot_x(roll)
    np.testing.assert_allclose(R, want, atol=1e-15)
    np.testing.assert_allclose(ros2.rotation_ned_frd(R), rotation_zyx(roll, pitch, yaw), atol=1e-15)


def test_enu_flu_physical_directions():
    # heading east (ψ = 90°), level: the vehicle's forward axis points along ENU x (east), its left to
    # ENU north, its up to ENU up
    R = ros2.rotation_enu_flu(rotation_zyx(0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, 1], atol=1e-15)
    # heading north, nose 10° up: forward points north and up
    R = ros2.rotation_enu_flu(rotation_zyx(0.0, math.radians(10), 0.0))
    np.testing.assert_allclose(
        R @ [1, 0, 0], [0, math.cos(0.17453292519943295), math.sin(0.17453292519943295)]
    )
    # 20° starboard down: the left axis rises
    R = ros2.rotation_enu_flu(rotation_zyx(math.radians(20), 0.0, 0.0))
    assert (R @ [0, 1, 0])[2] > 0.3


def test_nav_state_round_trip_through_rosbags_cdr(ts):
    nav = nav_state()
    odom = cdr(ts, ros2.nav_state_to_ros(nav, ts, vehicle="auv1"), ros2.ODOMETRY)
    back = ros2.ros_to_nav_state(odom, fields_back(ts, nav, NavState))
    tol = {k: 1e-12 for k in ("position_ned_m", "roll_rad", "pitch_rad", "yaw_rad")}
    assert_same_message(back, nav, close=tol)


@pytest.mark.parametrize("angles", [(0.0, 0.0, -math.pi), (3.1, 1.2, -3.1), (-0.4, -1.4, 0.0)])
def test_nav_state_round_trip_at_awkward_attitudes(ts, angles):
    nav = nav_state(*angles)
    odom = cdr(ts, ros2.nav_state_to_ros(nav, ts), ros2.ODOMETRY)
    back = ros2.ros_to_nav_state(odom, fields_back(ts, nav, NavState))
    for name, want in zip(("roll_rad", "pitch_rad", "yaw_rad"), angles, strict=True):
        assert getattr(back, name) == pytest.approx(want, abs=1e-12), name
    assert -math.pi <= back.yaw_rad < math.pi


def test_odometry_and_tf_in_enu_flu(ts):
    nav = nav_state(0.1, -0.2, 2.5)
    odom = cdr(ts, ros2.nav_state_to_ros(nav, ts, vehicle="auv1"), ros2.ODOMETRY)
    assert (odom.header.frame_id, odom.child_frame_id) == ("auv1/map", "auv1/base_link")
    p = odom.pose.pose.position
    assert (p.x, p.y, p.z) == (-3.25, 12.5, -7.125)  # (E, N, -D)
    v = odom.twist.twist.linear
    assert (v.x, v.y, v.z) == (0.5, -0.04, 0.02)  # (F, -R, -D)
    w = odom.twist.twist.angular
    assert (w.x, w.y, w.z) == (0.01, 0.02, -0.03)
    # the quaternion: scipy's of the REP-103 construction, up to sign
    q = odom.pose.pose.orientation
    want = Rotation.from_matrix(rot_z(math.pi / 2 - 2.5) @ rot_y(0.2) @ rot_x(0.1)).as_quat()
    got = np.array([q.x, q.y, q.z, q.w])
    assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-15
    # covariance: ENU rows/cols are (E, N, U): var(E) = var(ned[1]), cov(E, U) = -cov(ned[1], ned[2])
    P = np.asarray(odom.pose.covariance).reshape(6, 6)
    C = nav.position_covariance
    assert P[0, 0] == C[1, 1] and P[1, 1] == C[0, 0] and P[2, 2] == C[2, 2] and P[0, 2] == -C[1, 2]
    assert np.all(P[3:, :] == 0) and np.all(P[:, 3:] == 0)
    tf = cdr(ts, ros2.nav_state_to_tf(nav, ts, vehicle="auv1"), ros2.TF_MESSAGE).transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("auv1/map", "auv1/base_link")
    assert (tf.transform.translation.x, tf.transform.translation.y) == (-3.25, 12.5)
    assert tf.transform.rotation.w == q.w


def test_nav_state_needs_its_fields(ts):
    odom = cdr(ts, ros2.nav_state_to_ros(nav_state(), ts), ros2.ODOMETRY)
    with pytest.raises(Ros2MappingError, match="flsight_fields"):
        ros2.ros_to_nav_state(odom, None)


def test_static_tf_sonar_frame_from_tilt(ts):
    """base_link → sonar: ProjectedSonarImage's Z (a beam at azimuth 0) is the boresight, tilted down."""
    tf = ros2._static_tf(ts, "auv1", STAMP, math.radians(30), with_sonar=True)
    by_child = {t.child_frame_id: t for t in tf.transforms}
    assert set(by_child) == {"auv1/map_ned", "auv1/base_link_frd", "auv1/sonar"}
    q = by_child["auv1/sonar"].transform.rotation
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()  # FLU <- sonar
    boresight = R @ [0, 0, 1]
    np.testing.assert_allclose(
        boresight, [math.cos(math.radians(30)), 0, -math.sin(math.radians(30))], atol=1e-15
    )
    np.testing.assert_allclose(R @ [0, 1, 0], [0, -1, 0], atol=1e-15)  # starboard = -left
    q = by_child["auv1/map_ned"].transform.rotation
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()  # ENU <- NED
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)  # north
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # down


# ---------------------------------------------------------------------------------------------
# Tracks, triggers, scan lines, DVL
# ---------------------------------------------------------------------------------------------


def tracks() -> Tracks:
    t1 = Track(
        track_id=3,
        status="confirmed",
        model="nav_aided",
        range_m=4.25,
        azimuth_rad=-0.125,
        covariance=np.array([[0.01, 0.001], [0.001, 0.0004]]),
        position_ned_m=np.array([10.1, 2.2, 9.7]),
        hits=12,
        misses=0,
    )
    t2 = Track(
        track_id=8,
        status="tentative",
        model="constant_velocity",
        range_m=5.5,
        azimuth_rad=0.25,
        covariance=np.eye(2) * 0.02,
        position_ned_m=None,
        hits=1,
        misses=2,
        nav_degraded=True,
    )
    return Tracks.build(STAMP, seq=9, source="obstacle_tracker", ping_seq=9, tracks=[t1, t2])


def test_tracks_round_trip_through_rosbags_cdr(ts):
    msg = tracks()
    arr = cdr(ts, ros2.tracks_to_ros(msg, ts, vehicle="auv1"), ros2.MARKER_ARRAY)
    back = ros2.ros_to_tracks(arr, fields_back(ts, msg, Tracks))
    assert back.header == msg.header and back.ping_seq == msg.ping_seq
    assert len(back.tracks) == 2
    for b, w in zip(back.tracks, msg.tracks, strict=True):
        for name in Track.model_fields:
            x, y = getattr(b, name), getattr(w, name)
            if isinstance(y, np.ndarray):
                np.testing.assert_array_equal(x, y, err_msg=name)
            else:
                assert x == y, name


def test_no_tracks_round_trip_and_an_empty_array_is_refused(ts):
    msg = Tracks.build(STAMP, seq=1, source="obstacle_tracker", ping_seq=1, tracks=[])
    arr = cdr(ts, ros2.tracks_to_ros(msg, ts, vehicle="auv1"), ros2.MARKER_ARRAY)
    assert [m.action for m in arr.markers] == [3]  # only DELETEALL: rviz clears the last ping's tracks
    assert ros2.ros_to_tracks(arr, fields_back(ts, msg, Tracks)) == msg
    arr.markers = []
    with pytest.raises(Ros2MappingError, match="markers"):
        ros2.ros_to_tracks(arr, fields_back(ts, msg, Tracks))


def test_track_markers_where_rviz_draws_them(ts):
    arr = cdr(ts, ros2.tracks_to_ros(tracks(), ts, vehicle="auv1"), ros2.MARKER_ARRAY)
    assert arr.markers[0].action == 3  # DELETEALL: the array is the whole set of live tracks
    spheres = {m.id: m for m in arr.markers if m.ns == "tracks"}
    geo, polar = spheres[3], spheres[8]
    assert geo.header.frame_id == "auv1/map"
    assert (geo.pose.position.x, geo.pose.position.y, geo.pose.position.z) == (2.2, 10.1, -9.7)
    assert polar.header.frame_id == "auv1/sonar"  # X up, Y starboard, Z forward
    p = polar.pose.position
    assert (p.x, p.y, p.z) == (0.0, 5.5 * math.sin(0.25), 5.5 * math.cos(0.25))
    labels = {m.id: m.text for m in arr.markers if m.ns == "track_labels"}
    assert labels == {3: "track 3 confirmed", 8: "track 8 tentative"}


def trigger() -> InspectionTrigger:
    return InspectionTrigger.build(
        STAMP,
        seq=2,
        source="detection_trigger",
        trigger_id="trg-0003",
        object_id="obj-12",
        position_ned_m=np.array([21.3, -4.7, 12.05]),
        position_sigma_m=0.21,
        footprint_m=np.array([0.72, 0.47]),
        height_m=0.33,
        height_sigma_m=0.02,
        support_scanlines=7,
        revision=1,
    )


def test_trigger_round_trip_through_rosbags_cdr(ts):
    msg = trigger()
    arr = cdr(ts, ros2.trigger_to_ros(msg, ts, vehicle="auv1"), ros2.MARKER_ARRAY)
    back = ros2.ros_to_trigger(arr, fields_back(ts, msg, InspectionTrigger))
    # the cube's centre is half the height above the seafloor point: D back to rounding
    assert_same_message(back, msg, close={"position_ned_m": 1e-12})


def test_trigger_cube_stands_on_the_seafloor(ts):
    arr = cdr(ts, ros2.trigger_to_ros(trigger(), ts, vehicle="auv1"), ros2.MARKER_ARRAY)
    cube = arr.markers[0]
    assert cube.type == 1 and cube.ns == "trigger/trg-0003" and cube.header.frame_id == "auv1/map"
    assert (cube.scale.x, cube.scale.y, cube.scale.z) == (0.47, 0.72, 0.33)  # east, north extents; height
    assert cube.pose.position.z - cube.scale.z / 2 == pytest.approx(-12.05, abs=1e-12)  # bottom at -D


def test_scanline_point_cloud_in_enu(ts):
    pts = np.array([[1.0, 2.0, 3.0], [4.5, -5.5, 6.25]])
    msg = ScanLine.build(
        STAMP,
        ping_seq=1,
        beams=np.array([3, 40], np.int32),
        rows=np.array([100.25, 200.5]),
        points_ned_m=pts,
        points_body_m=pts * 0.5,
        heights_m=np.array([0.1, 0.33]),
        detection_possible=True,
    )
    pc = cdr(ts, ros2.scanline_to_ros(msg, ts, vehicle="auv1"), ros2.POINT_CLOUD2)
    assert pc.header.frame_id == "auv1/map" and pc.width == 2 and pc.height == 1
    names = {f.name: f for f in pc.fields}
    data = np.asarray(pc.data, np.uint8).reshape(2, pc.point_step)

    def column(name, dtype):
        off = names[name].offset
        return data[:, off : off + np.dtype(dtype).itemsize].copy().view(dtype).ravel()

    assert names["x"].datatype == 7 and names["beam"].datatype == 5  # FLOAT32, INT32
    np.testing.assert_array_equal(column("x", "<f4"), np.float32([2.0, -5.5]))  # east
    np.testing.assert_array_equal(column("y", "<f4"), np.float32([1.0, 4.5]))  # north
    np.testing.assert_array_equal(column("z", "<f4"), np.float32([-3.0, -6.25]))  # up
    np.testing.assert_array_equal(column("beam", "<i4"), [3, 40])
    np.testing.assert_array_equal(column("height", "<f4"), np.float32([0.1, 0.33]))


def janus_dvl() -> DvlVelocity:
    """Four 30° Janus beams each 10/cos30° long, the fourth without lock."""
    s, c = math.sin(math.radians(30)), math.cos(math.radians(30))
    units = np.array([[s, 0, c], [-s, 0, c], [0, s, c], [0, -s, c]])
    return DvlVelocity.build(
        STAMP,
        seq=11,
        source="sensor_bridge/sim",
        velocity_mps=np.array([0.5, 0.1, 0.0]),
        velocity_frame="body",
        velocity_covariance=np.eye(3) * 1e-4,
        bottom_lock=True,
        num_good_beams=3,
        beam_ranges_m=np.array([10 / c, 10 / c, 10 / c, np.nan]),
        beam_unit_vectors=units,
        sound_speed_mps=1500.0,
        roll_rad=0.01,
    )


def test_map_grid_point_cloud_at_cell_centres(ts):
    heights = np.full((3, 4), np.nan, np.float32)
    heights[0, 1], heights[2, 3] = 0.25, 0.5  # row 0 is the southern edge
    counts = np.zeros((3, 4), np.int32)
    counts[0, 1], counts[2, 3] = 4, 9
    grid = MapGrid.build(
        STAMP,
        cell_size_m=0.5,
        extent_ned_m=np.array([10.0, 11.5, -2.0, 0.0]),
        heights_m=heights,
        counts=counts,
    )
    pc = cdr(ts, ros2.map_grid_to_ros(grid, ts, vehicle="auv1"), ros2.POINT_CLOUD2)
    assert pc.header.frame_id == "auv1/map" and pc.width == 2
    pts = np.asarray(pc.data, np.uint8).reshape(2, pc.point_step)
    xyz = pts[:, :12].copy().view("<f4")
    # cell (0, 1): north 10 + 0.25, east -2 + 0.75; cell (2, 3): north 11.25, east -0.25
    np.testing.assert_array_equal(xyz, np.float32([[-1.25, 10.25, 0.25], [-0.25, 11.25, 0.5]]))
    assert pts[:, 16:20].copy().view("<i4").ravel().tolist() == [4, 9]


def test_dvl_message_janus_altitude(ts):
    """Altitude of four 30° beams each 10/cos30° long: 10 m, as Dvl.msg defines it."""
    msg = janus_dvl()
    dvl = cdr(ts, ros2.dvl_to_ros(msg, ts, vehicle="auv1"), ros2.DVL)
    assert dvl.header.frame_id == "auv1/base_link_frd"  # body FRD velocities, unchanged
    assert dvl.altitude == pytest.approx(10.0, abs=1e-12)
    assert dvl.speed_gnd == pytest.approx(math.hypot(0.5, 0.1)) and dvl.course_gnd == pytest.approx(
        math.atan2(0.1, 0.5)
    )
    assert dvl.num_good_beams == 3 and dvl.velocity_mode == 1
    np.testing.assert_array_equal(dvl.range_covar, np.float32([0, 0, 0, -1]))
    assert dvl.range[3] == 0.0
    fields = ros2.ros_fields(cdr(ts, ros2.fields_to_ros(msg, ts), ros2.DIAGNOSTIC_ARRAY), DvlVelocity)
    assert math.isnan(fields["beam_ranges_m"][3])  # the beam without lock keeps its NaN in the fields


def test_dvl_round_trip_through_rosbags_cdr(ts):
    msg = janus_dvl()
    dvl = cdr(ts, ros2.dvl_to_ros(msg, ts, vehicle="auv1"), ros2.DVL)
    back = ros2.ros_to_dvl(dvl, fields_back(ts, msg, DvlVelocity))
    assert back.header == msg.header
    for name in DvlVelocity.model_fields:
        np.testing.assert_array_equal(getattr(back, name), getattr(msg, name), err_msg=name)


def test_dvl_from_a_foreign_driver_without_fields(ts):
    msg = janus_dvl()
    dvl = cdr(ts, ros2.dvl_to_ros(msg, ts, vehicle="auv1"), ros2.DVL)
    back = ros2.ros_to_dvl(dvl, seq=2, source="ros2")
    assert back.velocity_frame == "body" and back.bottom_lock and back.num_good_beams == 3
    np.testing.assert_array_equal(back.velocity_mps, msg.velocity_mps)
    np.testing.assert_array_equal(back.beam_ranges_m, msg.beam_ranges_m)  # NaN where no lock
    np.testing.assert_array_equal(back.beam_unit_vectors, msg.beam_unit_vectors)
    assert back.sound_speed_mps == 1500.0 and back.roll_rad is None
    dvl.sound_speed = 0.0  # "unknown" in Dvl.msg: not a sound speed a DvlVelocity may carry
    with pytest.raises(Ros2MappingError, match="sound_speed_mps"):
        ros2.ros_to_dvl(dvl)


def test_fields_of_another_schema_are_refused(ts):
    diag = cdr(ts, ros2.fields_to_ros(trigger(), ts), ros2.DIAGNOSTIC_ARRAY)
    with pytest.raises(Ros2MappingError, match="no status named 'flsight.nav.NavState/1'"):
        ros2.ros_fields(diag, NavState)


def test_marine_acoustic_definitions_are_the_published_ones(ts):
    """The typestore's ProjectedSonarImage and Dvl have the fields of marine_msgs 2.1.0, in order."""
    names = list(ts.fielddefs["marine_acoustic_msgs/msg/ProjectedSonarImage"][1])
    assert [n for n, _ in names] == ["header", "ping_info", "beam_directions", "ranges", "image"]
    dvl = [n for n, _ in ts.fielddefs["marine_acoustic_msgs/msg/Dvl"][1]]
    assert dvl[:6] == ["header", "velocity_mode", "dvl_type", "velocity", "velocity_covar", "altitude"]
    assert dvl[-3:] == ["beam_quality", "beam_velocity", "beam_velocity_covar"]


# ---------------------------------------------------------------------------------------------
# IMU (the ROS 2 bridge's inbound attitude)
# ---------------------------------------------------------------------------------------------


def _imu(ts, roll, pitch, yaw, rates_flu=None):
    """An Imu as a ROS driver writes one: the orientation built from REP-103's construction (ENU yaw from
    east, pitch about FLU's left axis), not through the module's axis swaps."""
    q = Rotation.from_matrix(rot_z(math.pi / 2 - yaw) @ rot_y(-pitch) @ rot_x(roll)).as_quat()
    Vec3, Quat = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    unknown = np.zeros(9)
    unknown[0] = -1.0
    sec, nsec = divmod(STAMP, 1_000_000_000)
    return ts.types[ros2.IMU](
        header=ts.types["std_msgs/msg/Header"](
            stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="imu_link"
        ),
        orientation=Quat(x=q[0], y=q[1], z=q[2], w=q[3]),
        orientation_covariance=np.diag([1e-4, 1e-4, 4e-4]).ravel(),
        angular_velocity=Vec3(*(rates_flu if rates_flu is not None else (0.0, 0.0, 0.0))),
        angular_velocity_covariance=np.zeros(9) if rates_flu is not None else unknown,
        linear_acceleration=Vec3(x=0.0, y=0.0, z=9.81),
        linear_acceleration_covariance=unknown,
    )


@pytest.mark.parametrize("angles", [(0.1, -0.2, 2.5), (-0.05, 0.3, -3.0), (0.0, 0.0, math.pi / 2)])
def test_imu_from_a_driver_gives_the_ned_frd_attitude(ts, angles):
    roll, pitch, yaw = angles
    imu = cdr(ts, _imu(ts, roll, pitch, yaw, rates_flu=(0.01, -0.02, 0.03)), ros2.IMU)
    att = ros2.imu_to_attitude(imu, seq=4, source="test")
    assert att.stamp_ns == STAMP and att.header.seq == 4
    assert (att.roll_rad, att.pitch_rad, att.yaw_rad) == pytest.approx(angles, abs=1e-12)
    # FLU -> FRD: p unchanged, q and r change sign (left -> right, up -> down)
    np.testing.assert_allclose(att.rates_body_radps, [0.01, 0.02, -0.03], atol=1e-15)
    np.testing.assert_allclose(att.sigma_rad, [0.01, 0.01, 0.02], rtol=1e-12)


def test_attitude_to_imu_and_back(ts):
    from schemas.nav import Attitude

    rates, sigma = np.array([0.1, 0.2, 0.3]), np.array([0.01, 0.02, 0.03])
    att = Attitude.build(
        STAMP, 9, "mru", roll_rad=0.2, pitch_rad=-0.1, yaw_rad=-2.0, rates_body_radps=rates, sigma_rad=sigma
    )
    back = ros2.imu_to_attitude(
        cdr(ts, ros2.attitude_to_imu(att, ts, vehicle="auv1"), ros2.IMU), seq=9, source="mru"
    )
    assert_same_message(back, att, close={"roll_rad": 1e-12, "pitch_rad": 1e-12, "yaw_rad": 1e-12,
                                          "rates_body_radps": 1e-15, "sigma_rad": 1e-15})  # fmt: skip


def test_imu_without_orientation_or_with_a_zero_quaternion_is_refused(ts):
    imu = _imu(ts, 0.0, 0.0, 0.0)
    imu.orientation_covariance[0] = -1.0
    with pytest.raises(Ros2MappingError, match="orientation_covariance"):
        ros2.imu_to_attitude(imu)
    imu = _imu(ts, 0.0, 0.0, 0.0)
    imu.orientation.x = imu.orientation.y = imu.orientation.z = imu.orientation.w = 0.0
    with pytest.raises(Ros2MappingError, match="orientation"):
        ros2.imu_to_attitude(imu)
    imu = _imu(ts, 0.0, 0.0, 0.0)  # rates unknown: none, not zeros
    assert ros2.imu_to_attitude(imu).rates_body_radps is None


# ---------------------------------------------------------------------------------------------
# The mapper both the bag and the live bridge use
# ---------------------------------------------------------------------------------------------


def test_ros_mapper_sends_tf_static_first_and_again_with_the_sonar(ts):
    m = ros2.RosMapper(ts)
    first = m.map("auv1", "nav/state", nav_state())
    assert [o.topic for o in first] == [
        "/tf_static", "/flsight/auv1/nav/odometry", "/flsight/auv1/nav/odometry/flsight_fields", "/tf",
    ]  # fmt: skip
    assert first[0].qos is not None and first[1].qos is None
    again = m.map("auv1", "nav/state", nav_state())
    assert "/tf_static" not in [o.topic for o in again]
    sonar = m.map("auv1", "sonar/frame", sonar_frame())
    assert sonar[0].topic == "/tf_static"
    frames = {t.child_frame_id for t in sonar[0].message.transforms}
    assert "auv1/sonar" in frames
    assert "/tf_static" not in [o.topic for o in m.map("auv1", "sonar/frame", sonar_frame())]
