"""The Foxglove profile's conversions (services/interop/foxglove.py), one message kind at a time.

Every Foxglove message is decoded back from its bytes with protobuf's own runtime, from the
FileDescriptorSet foxglove-sdk ships as the schema (no class of ours in between), and compared with an
independent construction: scipy for rotations, the frame's own array bytes, hand-worked geometry.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas.mapping import MapGrid, ScanLine
from schemas.nav import DvlVelocity, NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Detection, Detections, Track, Tracks
from schemas.trigger import InspectionTrigger
from services.common.geometry import R_ENU_NED, quaternion_xyzw
from services.interop import foxglove as fx
from tests.foxglove_proto import message_class

STAMP = 1_767_225_600_123_456_789


def decode(msg):
    """The protobuf message of a foxglove-sdk message, built from the schema's FileDescriptorSet."""
    schema = type(msg).get_schema()
    return message_class(bytes(schema.data), schema.name).FromString(msg.encode())


def stamp_ns(ts) -> int:
    return (
        ts.seconds * 1_000_000_000 + ts.nanos if hasattr(ts, "seconds") else ts.sec * 1_000_000_000 + ts.nsec
    )


def sonar_frame(image: np.ndarray, tilt=0.2) -> SonarFrame:
    n = image.shape[1]
    return SonarFrame.build(
        STAMP,
        3,
        "test",
        image=image,
        scale="log_db",
        db_range=80.0,
        azimuths_rad=np.linspace(-0.25, 0.25, n),
        range_min_m=1.0,
        range_max_m=6.0,
        sound_speed_mps=1500.0,
        frequency_hz=1.8e6,
        tx_beamwidth_rad=0.2,
        rx_beamwidth_rad=0.005,
        tilt_rad=tilt,
    )


def nav_state(roll=0.1, pitch=-0.2, yaw=2.5, lat=None, lon=None, cov=None) -> NavState:
    return NavState.build(
        STAMP,
        4,
        "test",
        ping_seq=3,
        valid=True,
        extrapolated=False,
        position_ned_m=np.array([10.0, -4.0, 12.5]),
        position_covariance=np.diag([1.0, 4.0, 9.0]) if cov is None else cov,
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        omega_body_radps=np.zeros(3),
        rates_source="mru",
        velocity_body_mps=np.array([1.0, 0.0, 0.0]),
        velocity_valid=True,
        velocity_covariance=np.eye(3) * 1e-4,
        altitude_m=3.0,
        altitude_source="dvl",
        depth_m=12.5,
        bottom_lock=True,
        distance_travelled_m=5.0,
        lat_deg=lat,
        lon_deg=lon,
        origin_lat_deg=lat,
        origin_lon_deg=lon,
    )


# ---- sonar --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("dtype", "encoding", "itemsize"), [("u1", "mono8", 1), ("<u2", "mono16", 2), ("<f4", "32FC1", 4)]
)
def test_a_sonar_frame_is_a_raw_image_rows_ranges_columns_beams(dtype, encoding, itemsize):
    rng = np.random.default_rng(1)
    image = (rng.random((64, 12)) * 200).astype(dtype)
    got = decode(fx.raw_image(sonar_frame(image)))
    assert (got.width, got.height, got.encoding, got.step) == (12, 64, encoding, 12 * itemsize)
    assert got.frame_id == "sonar" and stamp_ns(got.timestamp) == STAMP
    # row-major, little-endian samples: row i (range), column j (beam) at byte i*step + j*itemsize
    assert len(got.data) == 64 * 12 * itemsize
    for i, j in [(0, 0), (5, 11), (63, 7)]:
        off = i * got.step + j * itemsize
        want = np.frombuffer(got.data[off : off + itemsize], dtype=np.dtype(dtype).newbyteorder("<"))[0]
        assert want == image[i, j]
    assert got.data == image.astype(np.dtype(dtype).newbyteorder("<")).tobytes()


def test_display_levels_from_the_histogram_match_the_dashboards():
    from services.topside.render import display_levels

    rng = np.random.default_rng(2)
    for scale in ("log_db", "linear"):
        image = np.clip(rng.normal(90, 40, (200, 48)), 0, 255).astype(np.uint8)
        frame = sonar_frame(image).model_copy(update={"scale": scale})
        fast = fx._u8_levels(frame).astype(int)
        ref = display_levels(frame).astype(int)
        assert np.abs(fast - ref).max() <= 1  # a percentile's last bits may differ
        assert (fast == ref).mean() > 0.99


def test_the_fan_image_is_a_lossless_png_of_the_fan_geometry():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (128, 24), dtype=np.uint8)
    frame = sonar_frame(image)
    geom = fx.fan_geometry_of(frame, 200)
    got = decode(fx.fan_image(frame, geom))
    assert got.format == "png" and got.frame_id == "sonar" and stamp_ns(got.timestamp) == STAMP
    png = cv2.imdecode(np.frombuffer(got.data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert png.shape == geom.shape and max(png.shape) == 200
    assert np.array_equal(png, geom.render(fx._u8_levels(frame)))
    assert png[~geom.mask].max() == 0  # nothing drawn outside the fan


# ---- navigation ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"), [(0.1, -0.2, 2.5), (0.0, 0.0, math.pi / 2), (-3.0, 1.4, -3.1)]
)
def test_nav_state_is_the_world_ned_to_body_frd_transform(roll, pitch, yaw):
    got = decode(fx.frame_transform(nav_state(roll, pitch, yaw)))
    assert (got.parent_frame_id, got.child_frame_id) == ("world_ned", "body_frd")
    assert stamp_ns(got.timestamp) == STAMP
    assert (got.translation.x, got.translation.y, got.translation.z) == (10.0, -4.0, 12.5)
    q = np.array([got.rotation.x, got.rotation.y, got.rotation.z, got.rotation.w])
    want = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # intrinsic z-y'-x'': Rz Ry Rx
    assert abs(abs(np.dot(q, want)) - 1.0) < 1e-12  # the same rotation (q and -q are one)


def test_a_body_turned_east_points_its_nose_east():
    got = decode(fx.frame_transform(nav_state(0.0, 0.0, math.pi / 2)))
    r = Rotation.from_quat([got.rotation.x, got.rotation.y, got.rotation.z, got.rotation.w])
    assert np.allclose(r.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])  # forward -> east
    assert np.allclose(r.apply([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0])  # down stays down


def test_quaternion_of_a_matrix_matches_scipy_for_random_rotations():
    rng = np.random.default_rng(4)
    for r in Rotation.random(500, random_state=rng):
        want = r.as_quat()
        want = want if want[3] >= 0 else -want
        assert np.allclose(quaternion_xyzw(r.as_matrix()), want, atol=1e-12)


def test_the_enu_root_frame_is_an_explicit_rotation_of_ned():
    got = decode(fx.enu_transform())
    assert (got.parent_frame_id, got.child_frame_id) == ("world_enu", "world_ned")
    r = Rotation.from_quat([got.rotation.x, got.rotation.y, got.rotation.z, got.rotation.w])
    assert np.allclose(r.apply([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])  # north is ENU's y
    assert np.allclose(r.apply([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])  # east is ENU's x
    assert np.allclose(r.apply([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])  # down is -up
    assert np.isclose(np.linalg.det(R_ENU_NED), 1.0)


def test_the_sonar_mount_transform_tilts_the_boresight_down():
    t = 0.3
    got = decode(fx.sonar_mount_transform(t))
    assert (got.parent_frame_id, got.child_frame_id) == ("body_frd", "sonar")
    r = Rotation.from_quat([got.rotation.x, got.rotation.y, got.rotation.z, got.rotation.w])
    # boresight in the body frame: forward and down by t (FRD: +z is down)
    assert np.allclose(r.apply([1.0, 0.0, 0.0]), [math.cos(t), 0.0, math.sin(t)])


def test_location_fix_carries_lat_lon_and_the_covariance_in_enu():
    cov = np.array([[1.0, 0.5, 0.0], [0.5, 4.0, 0.2], [0.0, 0.2, 9.0]])  # NED
    got = decode(fx.location_fix(nav_state(lat=43.25, lon=5.375, cov=cov)))
    assert (got.latitude, got.longitude) == (43.25, 5.375)
    assert got.altitude == -12.5  # depth 12.5 m
    enu = np.array(got.position_covariance).reshape(3, 3)
    # E-E is N-E-D's east variance, N-N the north one, U-U the down one; E-N the N-E term, E-U = -(E-D)
    assert np.allclose(enu, [[4.0, 0.5, -0.2], [0.5, 1.0, 0.0], [-0.2, 0.0, 9.0]])
    assert got.position_covariance_type == 3  # KNOWN
    assert fx.location_fix(nav_state()) is None  # no lat/lon, no fix


# ---- tracks, detections, triggers -------------------------------------------------------------


def _track(i, georef: bool, status="confirmed"):
    return Track(
        track_id=i,
        status=status,
        model="nav_aided",
        range_m=4.0 + i,
        azimuth_rad=0.1 * i,
        covariance=np.eye(2),
        position_ned_m=np.array([1.0 * i, 2.0, 3.0]) if georef else None,
        hits=3,
        misses=0,
    )


def test_tracks_are_one_scene_entity_each_after_clearing_the_last():
    tracks = Tracks.build(
        STAMP, 0, "test", ping_seq=3, tracks=[_track(1, True), _track(2, False), _track(3, True, "tentative")]
    )
    got = decode(fx.tracks_scene(tracks))
    assert len(got.deletions) == 1 and got.deletions[0].type == 1  # ALL: last ping's tracks go
    assert [e.id for e in got.entities] == ["track-1", "track-2", "track-3"]
    e1, e2, _ = got.entities
    assert e1.frame_id == "world_ned"
    assert (e1.cubes[0].pose.position.x, e1.cubes[0].pose.position.y, e1.cubes[0].pose.position.z) == (
        1.0,
        2.0,
        3.0,
    )
    assert e2.frame_id == "sonar"  # not georeferenced: at range and azimuth on the boresight plane
    p = e2.cubes[0].pose.position
    assert np.allclose([p.x, p.y, p.z], [6.0 * math.cos(0.2), 6.0 * math.sin(0.2), 0.0])
    assert "T2 confirmed" in e2.texts[0].text
    assert decode(fx.tracks_scene(Tracks.build(STAMP, 1, "test", ping_seq=4, tracks=[]))).entities == []


def test_detections_are_spheres_in_the_sonar_frame():
    det = Detection(
        detection_id=0,
        row=10.0,
        col=3.0,
        range_m=5.0,
        azimuth_rad=-0.1,
        fan_xy_m=np.zeros(2),
        area_m2=0.1,
        contrast=0.5,
    )
    dets = Detections.build(
        STAMP, 0, "test", ping_seq=3, detections=[det, det.model_copy(update={"detection_id": 1})]
    )
    got = decode(fx.detections_scene(dets))
    assert len(got.entities) == 2 and all(e.frame_id == "sonar" for e in got.entities)
    p = got.entities[0].spheres[0].pose.position
    assert np.allclose([p.x, p.y, p.z], [5.0 * math.cos(-0.1), 5.0 * math.sin(-0.1), 0.0])


def test_a_trigger_is_a_box_standing_on_the_seafloor_point():
    trig = InspectionTrigger.build(
        STAMP, 0, "test", trigger_id="trg-1", object_id="obj-1", position_ned_m=np.array([5.0, 6.0, 20.0]),
        position_sigma_m=0.1, footprint_m=np.array([0.8, 0.4]), height_m=0.6, height_sigma_m=0.05,
        support_scanlines=4,
    )  # fmt: skip
    got = decode(fx.trigger_scene(trig))
    (e,) = got.entities
    assert e.id == "trg-1" and e.frame_id == "world_ned" and not got.deletions
    c = e.cubes[0]
    # centre half the height above the seafloor point; NED z is down, so up is -z
    assert np.allclose([c.pose.position.x, c.pose.position.y, c.pose.position.z], [5.0, 6.0, 19.7])
    assert np.allclose([c.size.x, c.size.y, c.size.z], [0.8, 0.4, 0.6])


# ---- map -----------------------------------------------------------------------------------------


def test_a_scan_line_is_a_point_cloud_of_ned_points_and_heights():
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.5], [-1.0, 0.25, 7.0]])
    line = ScanLine.build(
        STAMP, 0, "test", ping_seq=3, beams=np.array([0, 1, 2], np.int32), rows=np.zeros(3),
        points_ned_m=pts, points_body_m=pts, heights_m=np.array([0.1, 0.2, 0.3]), detection_possible=True,
    )  # fmt: skip
    got = decode(fx.scanline_cloud(line))
    assert got.frame_id == "world_ned" and got.point_stride == 16
    assert [(f.name, f.offset, f.type) for f in got.fields] == [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("height", 12, 7),
    ]
    data = np.frombuffer(got.data, "<f4").reshape(-1, 4)
    assert np.allclose(data[:, :3], pts) and np.allclose(data[:, 3], [0.1, 0.2, 0.3])


def test_a_map_grid_is_a_foxglove_grid_north_along_x():
    heights = np.array([[0.1, 0.2, np.nan], [0.4, 0.5, 0.6]], np.float32)  # rows north, columns east
    grid = MapGrid.build(
        STAMP, 0, "test", cell_size_m=0.5, extent_ned_m=np.array([10.0, 11.0, -2.0, -0.5]),
        heights_m=heights, counts=np.ones((2, 3), np.int32),
    )  # fmt: skip
    got = decode(fx.map_grid(grid, seafloor_depth_m=15.0))
    assert (
        got.frame_id == "world_ned" and got.column_count == 2 and got.cell_stride == 4 and got.row_stride == 8
    )
    assert (got.cell_size.x, got.cell_size.y) == (0.5, 0.5)
    assert (got.pose.position.x, got.pose.position.y, got.pose.position.z) == (10.0, -2.0, 15.0)
    cells = np.frombuffer(got.data, "<f4").reshape(3, 2)  # rows along y (east), columns along x (north)
    # the cell 1 north, 2 east: row 2 (east), column 1 (north)
    assert cells[2, 1] == np.float32(0.6) and cells[0, 1] == np.float32(0.4) and np.isnan(cells[2, 0])


def test_the_grid_cap_is_the_mappers_default():
    from services.seafloor_mapper.service import MapperSettings

    assert fx.MAPPER_MAX_GRID_CELLS == MapperSettings.model_fields["max_grid_cells"].default


def test_the_map_grid_is_the_highest_point_of_each_cell():
    from schemas.mapping import MapSummary

    state = fx._MapState()

    def line(seq, pts, heights):
        pts = np.asarray(pts, float)
        return ScanLine.build(
            STAMP + seq, seq, "t", ping_seq=seq, beams=np.arange(len(pts), dtype=np.int32),
            rows=np.zeros(len(pts)), points_ned_m=pts, points_body_m=pts,
            heights_m=np.asarray(heights, float), detection_possible=True,
        )  # fmt: skip

    # cell 0.5 m: (0.1, 0.1) and (0.2, 0.3) share cell (0, 0); (1.2, 0.1) is cell (2, 0)
    state.add(line(0, [[0.1, 0.1, 5.0], [1.2, 0.1, 5.0]], [0.2, 0.7]))
    state.add(line(1, [[0.2, 0.3, 5.0]], [0.5]))
    summary = MapSummary.build(
        STAMP, 0, "t", points=3, cells=2, frames=2, rejected_frames=0, cell_size_m=0.5,
        extent_ned_m=np.array([0.0, 1.5, 0.0, 0.5]),
    )  # fmt: skip
    grid = state.grid(summary)
    assert grid.cell_size_m == 0.5 and list(grid.extent_ned_m) == [0.0, 1.5, 0.0, 0.5]
    h = grid.heights_m
    assert h.shape == (3, 1) and h[0, 0] == np.float32(0.5) and h[2, 0] == np.float32(0.7)
    assert np.isnan(h[1, 0]) and grid.counts[0, 0] == 2


# ---- JSON --------------------------------------------------------------------------------------


def test_json_channels_are_strict_json_and_match_their_schema():
    dvl = DvlVelocity.build(
        STAMP, 0, "test", velocity_mps=np.zeros(3), velocity_frame="body", velocity_covariance=np.eye(3),
        bottom_lock=False, num_good_beams=0, beam_ranges_m=np.array([np.nan, 2.0]),
        beam_unit_vectors=np.zeros((2, 3)), sound_speed_mps=1500.0,
    )  # fmt: skip

    def no_nan(c):
        raise ValueError(f"non-JSON constant {c}")

    data = json.loads(fx.json_payload(dvl), parse_constant=no_nan)
    assert data["beam_ranges_m"] == [None, 2.0] and data["header"]["schema"] == "flsight.nav.DvlVelocity"
    schema = fx.json_schema_of(DvlVelocity)
    assert schema.name == "flsight.nav.DvlVelocity" and schema.encoding == "jsonschema"
    doc = json.loads(schema.data)
    untyped = {"velocity_covariance", "beam_unit_vectors"}  # matrices: Foxglove types no nested array
    assert doc["type"] == "object" and set(doc["x-flsight-untyped"]) == untyped
    assert set(data) == set(doc["properties"]) | untyped and not untyped & set(doc["properties"])
    ranges = doc["properties"]["beam_ranges_m"]  # NaN as null in the data, a number in the schema
    assert ranges["type"] == "array" and ranges["items"]["type"] == "number"
    assert doc["properties"]["header"]["properties"]["stamp_ns"]["type"] == "integer"  # $defs inlined
    assert data["velocity_covariance"] == np.eye(3).tolist()


def test_the_map_grid_equals_heightgrids_raw_maximum():
    """Random scan lines, merged in three goes: the same grid, extent and counts as HeightGrid with
    min_support=1 and radius 0 (the per-cell maximum) gives, on a grid it need not coarsen."""
    from schemas.mapping import MapSummary
    from services.common.heightgrid import HeightGrid

    rng = np.random.default_rng(7)
    state = fx._MapState()
    ref = HeightGrid(0.1, min_support=1, support_radius_cells=0, keep=1, keep_points=False)
    summary = MapSummary.build(
        STAMP, 0, "t", points=0, cells=0, frames=0, rejected_frames=0, cell_size_m=0.1,
        extent_ned_m=np.zeros(4),
    )  # fmt: skip
    for seq in range(30):
        pts = np.column_stack([rng.uniform(-3, 4, 40), rng.uniform(-1, 2, 40), np.full(40, 5.0)])
        h = rng.uniform(0, 1, 40)
        state.add(
            ScanLine.build(
                STAMP + seq, seq, "t", ping_seq=seq, beams=np.arange(40, dtype=np.int32), rows=np.zeros(40),
                points_ned_m=pts, points_body_m=pts, heights_m=h, detection_possible=True,
            )
        )  # fmt: skip
        ref.add(pts, h, seq)
        if seq in (9, 19, 29):
            grid = state.grid(summary)
    want = ref.grid()
    assert np.allclose(grid.extent_ned_m, want.extent) and grid.cell_size_m == 0.1
    assert np.array_equal(np.isnan(grid.heights_m), np.isnan(want.values))
    ok = ~np.isnan(want.values)
    assert np.array_equal(grid.heights_m[ok], want.values[ok].astype(np.float32))
    assert np.array_equal(grid.counts, np.nan_to_num(ref.grid(field="count").values).astype(np.int32))


def _foxglove_can_type(node: dict, where: str) -> None:
    """Foxglove 1.48's parseJsonSchema, as its rules read (mcap-support): an object's every property has
    one ``type`` among boolean, string, number, integer, object (with properties) and array, whose
    ``items`` has one of those but array; no reference, no union."""
    assert node.get("type") == "object" and isinstance(node.get("properties"), dict), where
    for name, field in node["properties"].items():
        at = f"{where}.{name}"
        assert "$ref" not in field and "anyOf" not in field and "oneOf" not in field, at
        kind = field.get("type")
        assert kind in ("boolean", "string", "number", "integer", "object", "array"), (at, kind)
        if kind == "object":
            _foxglove_can_type(field, at)
        if kind == "array":
            item = field["items"].get("type")
            assert item in ("boolean", "string", "number", "integer", "object"), (at, item)
            if item == "object":
                _foxglove_can_type(field["items"], at + "[]")


def test_every_message_schema_is_in_the_subset_foxglove_parses():
    """Every bus message's JSON Schema is one Foxglove types (the browser test opens a whole recording);
    what it cannot type is named, not dropped silently."""
    from schemas.registry import MESSAGES

    untyped = {}
    for name, cls in MESSAGES.items():
        doc = json.loads(fx.json_schema_of(cls).data)
        _foxglove_can_type(doc, name)
        untyped[name] = doc.get("x-flsight-untyped", [])
        assert doc["title"] == name and doc["x-flsight-version"] == cls.VERSION
    # the matrices, and nothing else at the top level
    assert untyped["flsight.nav.NavState"] == ["position_covariance", "velocity_covariance"]
    assert untyped["flsight.sonar.SonarFrame"] == ["image"]
    assert untyped["flsight.health.Health"] == []
