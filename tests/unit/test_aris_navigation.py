"""Navigation from ARIS frame headers, file to bus: which fields a file carries (decided per file), which
attitude is the vehicle's, the mount tilt, velocity and position fixes, and a fixed mount.

Files are written with the ARIS writer from literal values; expectations are worked out here by hand or
with scipy's rotations (independent of services.common.geometry)."""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from services.sensor_bridge.readers import NavRecord, SonarRecord, TruncatedRecordError, read_aris
from services.sensor_bridge.readers.aris import scan_aris_navigation
from services.sensor_bridge.readers.aris_writer import write_aris
from services.sensor_bridge.service import BridgeSettings, FixedMountSettings
from services.sensor_bridge.sources import (
    RECORDING_POSITION_SIGMA_M,
    RECORDING_SPEED_SIGMA_MPS,
    FileSource,
    FixedMountSource,
)
from tests.real_data import real_file

T0_US = 1_767_225_600_000_000  # 2026-01-01 UTC
FRAME_US = 100_000  # 10 Hz


def write(path, navs: list[dict]) -> list[int]:
    """A 48-beam file, one frame per dict of header navigation fields; returns the frames' stamps (ns)."""
    frames = []
    for k, nav in enumerate(navs):
        fields = {
            "FrameTime": T0_US + FRAME_US * k,
            "PingMode": 1,
            "SamplePeriod": 10,
            "SampleStartDelay": 1000,
            "SoundSpeed": 1500.0,
            **nav,
        }
        frames.append((np.full((20, 48), k, np.uint8), fields))
    write_aris(path, frames)
    return [(T0_US + FRAME_US * k) * 1000 for k in range(len(navs))]


def by_topic(path) -> dict[str, list]:
    out: dict[str, list] = defaultdict(list)
    for topic, msg in FileSource(str(path)).messages():
        out[topic].append(msg)
    return out


def increasing(msgs) -> bool:
    stamps = [m.header.stamp_ns for m in msgs]
    return all(b > a for a, b in zip(stamps, stamps[1:], strict=False))


def head_euler_deg(roll, pitch, heading, tilt) -> tuple[float, float, float]:
    """The head's (roll, pitch, heading) deg of a body at (roll, pitch, heading) deg carrying a sonar
    tilted ``tilt`` deg down, with scipy: R_world_head = R_world_body · Ry(-tilt) (intrinsic ZYX)."""
    R = Rotation.from_euler("ZYX", [heading, pitch, roll], degrees=True) * Rotation.from_euler(
        "Y", -tilt, degrees=True
    )
    yaw, p, r = R.as_euler("ZYX", degrees=True)
    return float(r), float(p), float(yaw % 360.0)


def test_a_file_with_every_field_feeds_every_topic(tmp_path):
    navs = []
    for k in range(6):
        cr, cp, ch = head_euler_deg(1.0, 2.0 - k, 30.0 + 5 * k, 25.0)
        navs.append(
            dict(
                Heading=30.0 + 5 * k,
                Pitch=2.0 - k,
                Roll=1.0,
                HeadingRate=5.0,
                PitchRate=-1.0,
                RollRate=0.5,
                Depth=10.0 + 0.1 * k,
                Altitude=2.0,
                Velocity=0.8,
                Latitude=43.36 + 1e-6 * (k // 2),  # a new fix every second frame
                Longitude=-8.41,
                CompassHeading=ch,
                CompassPitch=cp,
                CompassRoll=cr,
                SonarTilt=-25.0,
            )
        )
    stamps = write(tmp_path / "all.aris", navs)
    got = by_topic(tmp_path / "all.aris")
    assert Counter({t: len(v) for t, v in got.items()}) == Counter(
        {"sonar/frame": 6, "nav/attitude": 6, "nav/depth": 6, "nav/altitude": 6, "nav/velocity": 6,
         "nav/position": 3}
    )  # fmt: skip
    assert all(increasing(v) for v in got.values())
    # the platform's attitude, never the compass's (which differs from it by 25 deg of pitch)
    assert [m.header.stamp_ns for m in got["nav/attitude"]] == stamps
    assert [math.degrees(m.pitch_rad) for m in got["nav/attitude"]] == pytest.approx(
        [2.0 - k for k in range(6)]
    )
    assert [math.degrees(m.yaw_rad) for m in got["nav/attitude"]] == pytest.approx(
        [30.0 + 5 * k for k in range(6)]
    )
    assert got["nav/attitude"][0].rates_body_radps is not None
    v = got["nav/velocity"][2]
    psi = math.radians(40.0)
    assert v.velocity_frame == "earth" and v.sensor == "recording"
    assert np.allclose(v.velocity_mps, [0.8 * math.cos(psi), 0.8 * math.sin(psi), 0.0], atol=1e-6)
    assert np.allclose(np.diag(v.velocity_covariance)[:2], RECORDING_SPEED_SIGMA_MPS**2)
    fixes = got["nav/position"]
    assert [f.header.stamp_ns for f in fixes] == [stamps[0], stamps[2], stamps[4]]
    assert [f.latitude_deg for f in fixes] == [43.36, 43.36 + 1e-6, 43.36 + 2e-6]
    assert all(f.sensor == "recording" and f.horizontal_sigma_m == RECORDING_POSITION_SIGMA_M for f in fixes)
    assert [m.depth_m for m in got["nav/depth"]] == pytest.approx([10.0 + 0.1 * k for k in range(6)])
    assert got["sonar/frame"][0].tilt_rad == pytest.approx(math.radians(25.0))


def test_zero_is_a_reading_where_the_field_varies_and_absent_where_it_never_does(tmp_path):
    """Heading 0.0 in one frame of a file whose heading varies is north; Depth 0.0 at the surface; a
    field that is 0.0 in every frame (Altitude, Velocity, the compass) is not there at all."""
    navs = [
        dict(Heading=h, Pitch=1.0, Roll=-1.0, Depth=d) for h, d in ((10.0, 0.5), (0.0, 0.0), (350.0, 0.25))
    ]
    write(tmp_path / "zero.aris", navs)
    scan = scan_aris_navigation(tmp_path / "zero.aris")
    assert scan.present == {"Heading", "Pitch", "Roll", "Depth"} and scan.attitude_source == "platform"
    got = by_topic(tmp_path / "zero.aris")
    assert [math.degrees(m.yaw_rad) for m in got["nav/attitude"]] == pytest.approx([10.0, 0.0, -10.0])
    assert [m.depth_m for m in got["nav/depth"]] == [0.5, 0.0, 0.25]
    assert set(got) == {"sonar/frame", "nav/attitude", "nav/depth"}
    # the same file with Heading 0.0 everywhere: no heading, so no vehicle attitude at all
    write(tmp_path / "noheading.aris", [dict(n, Heading=0.0) for n in navs])
    assert "nav/attitude" not in by_topic(tmp_path / "noheading.aris")
    assert scan_aris_navigation(tmp_path / "noheading.aris").attitude_source is None


def test_nan_is_a_frames_gap_and_no_altitude_or_null_island(tmp_path):
    nan = float("nan")
    navs = [
        dict(Depth=5.0, Altitude=2.0, Latitude=0.0, Longitude=0.0),  # before the first fix
        dict(Depth=nan, Altitude=0.0, Latitude=43.0, Longitude=-8.0),  # altimeter without echo
        dict(Depth=5.2, Altitude=2.1, Latitude=43.0, Longitude=-8.0),  # the same fix, repeated
    ]
    stamps = write(tmp_path / "gaps.aris", navs)
    got = by_topic(tmp_path / "gaps.aris")
    assert [m.header.stamp_ns for m in got["nav/depth"]] == [stamps[0], stamps[2]]
    assert [m.altitude_m for m in got["nav/altitude"]] == pytest.approx([2.0, 2.1])
    assert [(f.header.stamp_ns, f.latitude_deg) for f in got["nav/position"]] == [(stamps[1], 43.0)]


def test_the_compass_stands_in_for_the_vehicle_with_the_mount_removed(tmp_path):
    """No platform attitude: the vehicle's is the head's with the frame's tilt removed. A body at roll 3,
    pitch 4, heading 200 with the sonar 20 deg down shows the compass (scipy) what head_euler_deg says."""
    body = (3.0, 4.0, 200.0)
    cr, cp, ch = head_euler_deg(*body, 20.0)
    assert cp == pytest.approx(4.0 - 20.0, abs=0.3)  # the head looks 16 deg down
    write(
        tmp_path / "compass.aris",
        [dict(CompassRoll=cr, CompassPitch=cp, CompassHeading=ch, SonarTilt=-20.0)] * 3,
    )
    records = list(read_aris(tmp_path / "compass.aris"))
    compass = [r for r in records if isinstance(r, NavRecord)]
    assert {r.source for r in compass} == {"aris.compass"} and len(compass) == 3
    assert compass[0].pitch == pytest.approx(math.radians(cp), abs=1e-6)  # as measured, the head's
    got = by_topic(tmp_path / "compass.aris")
    assert len(got["nav/attitude"]) == 3 and increasing(got["nav/attitude"])
    a = got["nav/attitude"][0]
    assert math.degrees(a.roll_rad) == pytest.approx(3.0, abs=1e-4)
    assert math.degrees(a.pitch_rad) == pytest.approx(4.0, abs=1e-4)
    assert math.degrees(a.yaw_rad) % 360.0 == pytest.approx(200.0, abs=1e-4)
    assert got["sonar/frame"][0].tilt_rad == pytest.approx(math.radians(20.0))
    # without SonarTilt the head is the body: its attitude as measured, the frame's tilt 0
    write(tmp_path / "head.aris", [dict(CompassRoll=cr, CompassPitch=cp, CompassHeading=ch)] * 2)
    got = by_topic(tmp_path / "head.aris")
    assert math.degrees(got["nav/attitude"][0].pitch_rad) == pytest.approx(cp, abs=1e-4)
    assert got["sonar/frame"][0].tilt_rad == 0.0


def test_the_compass_gives_the_mount_tilt_against_the_platform(tmp_path):
    """Platform attitude and compass, no SonarTilt: the tilt is what the compass shows against the
    platform, one per file (the median), here with the vehicle rolling and pitching."""
    navs = []
    for k, (roll, pitch, heading) in enumerate([(5.0, -3.0, 80.0), (-4.0, 6.0, 95.0), (2.0, 1.0, 270.0)]):
        cr, cp, ch = head_euler_deg(roll, pitch, heading, 35.0 + (0.4 if k == 2 else 0.0))  # one off
        navs.append(
            dict(Roll=roll, Pitch=pitch, Heading=heading, CompassRoll=cr, CompassPitch=cp, CompassHeading=ch)
        )
    write(tmp_path / "tilt.aris", navs)
    scan = scan_aris_navigation(tmp_path / "tilt.aris")
    assert scan.tilt_source == "compass_vs_platform"
    assert math.degrees(scan.compass_mount_tilt_rad) == pytest.approx(35.0, abs=1e-4)
    frames = [r for r in read_aris(tmp_path / "tilt.aris") if isinstance(r, SonarRecord)]
    assert {round(math.degrees(f.tilt_rad), 4) for f in frames} == {35.0}
    got = by_topic(tmp_path / "tilt.aris")
    assert [math.degrees(m.roll_rad) for m in got["nav/attitude"]] == pytest.approx([5.0, -4.0, 2.0])


def test_a_fix_is_reported_once_stamped_by_its_age(tmp_path):
    """A 1 Hz fix in a 10 Hz file: GpsTimeAge grows by 100 ms a frame and falls at each new fix, which
    is stamped FrameTime - GpsTimeAge (even when the receiver reports the same position again)."""
    navs = []
    for k in range(25):
        fix = (k + 3) // 10  # fixes at -0.3 s, 0.7 s, 1.7 s relative to frame 0
        navs.append(
            dict(
                Latitude=43.0 + (1e-5 if fix == 1 else 0.0),
                Longitude=-8.0,
                GpsTimeAge=1 + 100_000 * ((k + 3) % 10),
            )
        )
    stamps = write(tmp_path / "fix.aris", navs)
    fixes = by_topic(tmp_path / "fix.aris")["nav/position"]
    expected = [stamps[0] - 300_001_000, stamps[7] - 1000, stamps[17] - 1000]  # age + 1 µs
    assert [f.header.stamp_ns for f in fixes] == expected
    assert [f.latitude_deg for f in fixes] == [43.0, 43.00001, 43.0]


def test_sample_aris_attitude_is_the_compass_with_the_rotator_tilt_removed():
    """The SDK's sample.aris has only the compass (pitch about -2.2 deg) and SonarTilt -2.25 deg: the
    vehicle (the tripod) is level within the compass's 0.2 deg noise, once per frame."""
    got = by_topic(real_file("soundmetrics-aris-file-sdk", "sample.aris"))
    assert len(got["nav/attitude"]) == len(got["sonar/frame"]) == 6
    assert [m.header.stamp_ns for m in got["nav/attitude"]] == [m.header.stamp_ns for m in got["sonar/frame"]]
    assert all(abs(math.degrees(m.pitch_rad)) < 0.2 for m in got["nav/attitude"])
    assert set(got) == {"sonar/frame", "nav/attitude"}


def test_a_fixed_mount_publishes_its_attitude_position_and_no_motion(tmp_path):
    navs = [
        dict(Heading=10.0 * k + 5.0, Pitch=1.0, Roll=1.0, Depth=3.0, Latitude=44.0, Longitude=-9.0)
        for k in range(4)
    ]
    stamps = write(tmp_path / "pole.aris", navs)
    settings = BridgeSettings(
        source="file",
        file=str(tmp_path / "pole.aris"),
        fixed_mount={"heading_deg": 270.0, "pitch_deg": -10.0, "tilt_deg": 15.0, "latitude_deg": 43.5,
                     "longitude_deg": -8.5, "position_sigma_m": 0.5},
    )  # fmt: skip
    source = FixedMountSource(FileSource(settings.file), settings.fixed_mount)
    messages = list(source.messages())
    got: dict[str, list] = defaultdict(list)
    for topic, msg in messages:
        got[topic].append(msg)
    assert [m.header.stamp_ns for m in got["nav/attitude"]] == stamps  # the mount's, the file's dropped
    assert all(math.degrees(m.yaw_rad) == pytest.approx(-90.0) for m in got["nav/attitude"])
    assert all(math.degrees(m.pitch_rad) == pytest.approx(-10.0) for m in got["nav/attitude"])
    assert [(f.latitude_deg, f.longitude_deg, f.horizontal_sigma_m) for f in got["nav/position"]] == [
        (43.5, -8.5, 0.5)
    ] * 4
    assert all(
        np.array_equal(v.velocity_mps, np.zeros(3)) and v.velocity_frame == "earth"
        for v in got["nav/velocity"]
    )
    assert len(got["nav/velocity"]) == 4
    assert all(f.tilt_rad == pytest.approx(math.radians(15.0)) for f in got["sonar/frame"])
    assert [m.depth_m for m in got["nav/depth"]] == [3.0] * 4  # depth still the file's
    # the mount's messages come before their frame, at its stamp
    topics = [t for t, _ in messages]
    assert topics[:5] == ["nav/depth", "nav/attitude", "nav/position", "nav/velocity", "sonar/frame"]
    assert messages[1][1].header.stamp_ns == messages[4][1].header.stamp_ns
    # without a fixed position the file's fixes go through and no velocity is invented
    moving = FixedMountSource(FileSource(settings.file), FixedMountSettings(heading_deg=0.0))
    topics = Counter(t for t, _ in moving.messages())
    assert topics["nav/position"] == 1 and topics["nav/velocity"] == 0 and topics["nav/attitude"] == 4
    with pytest.raises(ValidationError, match="both latitude_deg and longitude_deg"):
        FixedMountSettings(heading_deg=0.0, latitude_deg=43.0)
    # a pole in a basin has no altimeter: its height above the floor is declared, once a frame
    pole = FixedMountSource(FileSource(settings.file), FixedMountSettings(heading_deg=0.0, altitude_m=1.25))
    alts = [m for t, m in pole.messages() if t == "nav/altitude"]
    assert [(a.altitude_m, a.sigma_m, a.header.stamp_ns) for a in alts] == [(1.25, 0.02, s) for s in stamps]


def test_a_frames_navigation_goes_out_before_it_and_a_cut_file_ends_with_its_last_frame(tmp_path):
    stamps = write(
        tmp_path / "order.aris", [dict(Heading=10.0 + k, Pitch=1.0, Roll=2.0, Depth=4.0) for k in range(3)]
    )
    messages = list(FileSource(str(tmp_path / "order.aris")).messages())
    assert [t for t, _ in messages] == ["nav/attitude", "nav/depth", "sonar/frame"] * 3
    assert [m.header.stamp_ns for _, m in messages] == [s for s in stamps for _ in range(3)]
    cut = tmp_path / "cut.aris"
    cut.write_bytes((tmp_path / "order.aris").read_bytes()[: 1024 + 2 * (1024 + 20 * 48) + 500])
    got = []
    with pytest.raises(TruncatedRecordError):
        for topic, _ in FileSource(str(cut)).messages():
            got.append(topic)
    assert got == ["nav/attitude", "nav/depth", "sonar/frame"] * 2


def test_a_platform_heading_alone_replaces_the_compass_heading(tmp_path):
    """Heading from the vehicle, no platform pitch or roll: the compass gives roll and pitch (the mount
    removed), the platform its heading, whatever the head's magnetic compass says (10 deg off here)."""
    cr, cp, ch = head_euler_deg(3.0, 4.0, 200.0, 20.0)
    nav = dict(Heading=200.0, CompassRoll=cr, CompassPitch=cp, CompassHeading=ch - 10.0, SonarTilt=-20.0)
    write(tmp_path / "heading.aris", [nav] * 2)
    assert scan_aris_navigation(tmp_path / "heading.aris").attitude_source == "compass"
    (a, _) = by_topic(tmp_path / "heading.aris")["nav/attitude"]
    assert math.degrees(a.yaw_rad) % 360.0 == pytest.approx(200.0, abs=1e-4)
    assert math.degrees(a.pitch_rad) == pytest.approx(4.0, abs=1e-4)
    assert math.degrees(a.roll_rad) == pytest.approx(3.0, abs=1e-4)
