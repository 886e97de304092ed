"""The ARIS writer against the SDK's layout: byte offsets written out here from FrameHeader.h /
FileHeader.h (not taken from the reader's table), the SDK's own network-order buffers, and the reader."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from schemas.errors import FlsightError
from services.sensor_bridge.readers import NavRecord, RecordValueError, SonarRecord, read_aris
from services.sensor_bridge.readers.aris import reorder_aris_samples
from services.sensor_bridge.readers.aris_writer import (
    ArisWriter,
    frame_header_bytes,
    network_order_samples,
    write_aris,
)
from tests.real_data import real_data_dir

# FrameHeader.h, ArisFrameHeaderOffsets: (offset, struct code) of the navigation fields, written out here
SDK_NAV_OFFSETS = {
    "Velocity": (124, "f"),
    "Depth": (128, "f"),
    "Altitude": (132, "f"),
    "Pitch": (136, "f"),
    "PitchRate": (140, "f"),
    "Roll": (144, "f"),
    "RollRate": (148, "f"),
    "Heading": (152, "f"),
    "HeadingRate": (156, "f"),
    "CompassHeading": (160, "f"),
    "CompassPitch": (164, "f"),
    "CompassRoll": (168, "f"),
    "Latitude": (172, "d"),
    "Longitude": (180, "d"),
    "SonarX": (232, "f"),
    "SonarY": (236, "f"),
    "SonarZ": (240, "f"),
    "SonarPan": (244, "f"),
    "SonarTilt": (248, "f"),
    "SonarRoll": (252, "f"),
    "GpsTimeAge": (728, "I"),
}
# literal values, exact in float32 where the field is a float
NAV_VALUES = {
    "Velocity": 1.25,
    "Depth": 12.5,
    "Altitude": 3.75,
    "Pitch": -4.5,
    "PitchRate": 0.5,
    "Roll": 2.25,
    "RollRate": -1.5,
    "Heading": 123.5,
    "HeadingRate": 2.0,
    "CompassHeading": 121.0,
    "CompassPitch": -24.5,
    "CompassRoll": 2.0,
    "Latitude": 43.3612345678,
    "Longitude": -8.4123456789,
    "SonarX": 10.5,
    "SonarY": -3.25,
    "SonarZ": 7.0,
    "SonarPan": 1.5,
    "SonarTilt": -20.0,
    "SonarRoll": 0.5,
    "GpsTimeAge": 250_000,
}
T0_US = 1_767_225_600_000_000  # 2026-01-01 UTC


def acquisition(k: int = 0, ping_mode: int = 1) -> dict:
    """The acquisition fields of frame k: 48 beams (ping mode 1), 10 µs samples from 1000 µs, 1500 m/s."""
    return {
        "FrameTime": T0_US + 100_000 * k,
        "PingMode": ping_mode,
        "SamplePeriod": 10,
        "SampleStartDelay": 1000,
        "SoundSpeed": 1500.0,
        "TheSystemType": 0,
        "FrequencyHiLow": 1,
    }


def image(seed: int, n_samples: int = 40, n_beams: int = 48) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n_samples, n_beams), dtype=np.uint8)


def test_every_navigation_field_lands_at_its_sdk_offset():
    block = frame_header_bytes({**acquisition(), **NAV_VALUES})
    assert len(block) == 1024
    assert struct.unpack_from("<I", block, 12)[0] == 0x05464444  # Version, DDF_05
    assert struct.unpack_from("<Q", block, 4)[0] == T0_US  # FrameTime
    for name, (offset, code) in SDK_NAV_OFFSETS.items():
        assert struct.unpack_from("<" + code, block, offset)[0] == NAV_VALUES[name], name
    assert struct.unpack_from("<I", block, 436)[0] == 1  # PingMode
    assert struct.unpack_from("<f", block, 464)[0] == 1500.0  # SoundSpeed


def test_file_layout_header_counts_and_sdk_beam_order(tmp_path):
    path = tmp_path / "three.aris"
    images = [image(k) for k in range(3)]
    assert write_aris(path, [(im, acquisition(k)) for k, im in enumerate(images)], serial=1234) == 3
    data = path.read_bytes()
    assert len(data) == 1024 + 3 * (1024 + 40 * 48)
    # FileHeader.h: Version 0, FrameCount 4, NumRawBeams 16, SamplesPerChannel 24, SN 44
    assert struct.unpack_from("<5I", data, 0)[:2] == (0x05464444, 3)
    assert struct.unpack_from("<I", data, 16)[0] == 48 and struct.unpack_from("<I", data, 24)[0] == 40
    assert struct.unpack_from("<I", data, 44)[0] == 1234
    for k, im in enumerate(images):
        at = 1024 + k * (1024 + 40 * 48)
        assert struct.unpack_from("<I", data, at)[0] == k  # FrameIndex
        assert struct.unpack_from("<I", data, at + 468)[0] == 40  # SamplesPerBeam
        assert struct.unpack_from("<I", data, at + 516)[0] == 1  # ReorderedSamples
        stored = np.frombuffer(data, np.uint8, 40 * 48, at + 1024).reshape(40, 48)
        assert np.array_equal(stored[:, 0], im[:, 47])  # SDK beam 0 (starboard) = flsight's last column
        assert np.array_equal(stored, im[:, ::-1])


def test_round_trip_reads_back_every_field(tmp_path):
    path = tmp_path / "nav.aris"
    frames = []
    for k in range(3):
        nav = dict(NAV_VALUES, Heading=123.5 + k, Latitude=43.36 + 1e-5 * k, GpsTimeAge=250_000 + k)
        frames.append((image(10 + k), {**acquisition(k), **nav}))
    write_aris(path, frames)
    records = list(read_aris(path))
    sonar = [r for r in records if isinstance(r, SonarRecord)]
    assert [s.seq for s in sonar] == [0, 1, 2]
    for s, (im, _) in zip(sonar, frames, strict=True):
        assert np.array_equal(s.image, im)
    s0 = sonar[0]
    assert s0.stamp_ns == T0_US * 1000
    assert s0.range_min_m == pytest.approx(1000e-6 * 1500 / 2)  # SampleStartDelay·c/2 = 0.75 m
    assert s0.range_max_m == pytest.approx(0.75 + 10e-6 * 40 * 1500 / 2)  # + SamplePeriod·N·c/2
    assert s0.tilt_rad == pytest.approx(math.radians(20.0))  # SonarTilt -20: 20 deg down
    assert s0.extra["tilt_source"] == "sonar_tilt"
    assert s0.extra["sonar_xyz_external"] == (10.5, -3.25, 7.0)
    assert s0.extra["rotator_pan_deg"] == 1.5 and s0.extra["rotator_roll_deg"] == 0.5
    platform = [r for r in records if isinstance(r, NavRecord) and r.source == "aris.platform"]
    compass = [r for r in records if isinstance(r, NavRecord) and r.source == "aris.compass"]
    assert len(platform) == len(compass) == 3
    p0 = platform[0]
    assert (p0.roll, p0.pitch) == pytest.approx((math.radians(2.25), math.radians(-4.5)))
    assert p0.yaw == pytest.approx(math.radians(123.5))
    assert p0.depth_m == 12.5 and p0.altitude_m == 3.75
    assert p0.speed_mps == 1.25 and p0.course_rad == pytest.approx(math.radians(123.5))
    assert (p0.latitude_deg, p0.longitude_deg) == (43.36, -8.4123456789)
    assert p0.position_stamp_ns == T0_US * 1000 - 250_000 * 1000  # FrameTime - GpsTimeAge
    # ZYX Euler rates to body rates, written out: p = φ̇ - ψ̇ sin θ, q = θ̇ cos φ + ψ̇ cos θ sin φ, r = ...
    phi, theta = math.radians(2.25), math.radians(-4.5)
    dphi, dtheta, dpsi = (math.radians(v) for v in (-1.5, 0.5, 2.0))
    expected = (
        dphi - dpsi * math.sin(theta),
        dtheta * math.cos(phi) + dpsi * math.cos(theta) * math.sin(phi),
        -dtheta * math.sin(phi) + dpsi * math.cos(theta) * math.cos(phi),
    )
    assert p0.rates_body_radps == pytest.approx(expected)
    c0 = compass[0]
    assert c0.attitude_frame == "sonar" and c0.body_attitude is None  # the platform is the vehicle's
    assert (c0.roll, c0.pitch, c0.yaw) == pytest.approx(tuple(math.radians(v) for v in (2.0, -24.5, 121.0)))
    assert [p.yaw for p in platform] == pytest.approx([math.radians(123.5 + k) for k in range(3)])


@pytest.mark.parametrize("ping_mode, n_beams", [(1, 48), (3, 96), (6, 64), (9, 128)])
def test_network_order_frames_are_reordered_back(tmp_path, ping_mode, n_beams):
    im = image(ping_mode, 32, n_beams)
    path = tmp_path / "network.aris"
    write_aris(path, [(im, acquisition(0, ping_mode))], reordered=False)
    data = path.read_bytes()
    assert struct.unpack_from("<I", data, 1024 + 516)[0] == 0  # ReorderedSamples
    raw = data[2048:]
    assert not np.array_equal(np.frombuffer(raw, np.uint8), im[:, ::-1].ravel())  # not vacuous
    assert np.array_equal(reorder_aris_samples(raw, ping_mode, 32), im[:, ::-1])
    (frame,) = [r for r in read_aris(path) if isinstance(r, SonarRecord)]
    assert frame.extra["reordered_in_file"] is False and np.array_equal(frame.image, im)


@pytest.mark.parametrize(
    "name, ping_mode, samples",
    [("1_1200", 1, 512), ("1_1800", 1, 544), ("3", 3, 512), ("9", 9, 512)],
)
def test_network_order_is_the_sdks_input_buffer(name, ping_mode, samples):
    """The SDK's reorder test pairs (aris-integration-sdk): the writer's network order of the expected
    (reordered) buffer is the sonar's input buffer, byte for byte."""
    folder = real_data_dir() / "soundmetrics-aris-integration-sdk"
    if not folder.is_dir():
        pytest.skip(f"{folder} missing")
    raw = (folder / f"input_pingmode_{name}.dat").read_bytes()
    expected = np.frombuffer((folder / f"expected_pingmode_{name}.dat").read_bytes(), np.uint8)
    out = network_order_samples(expected.reshape(samples, -1), ping_mode)
    assert out.tobytes() == raw


def test_bad_frames_are_refused_with_typed_errors(tmp_path):
    with ArisWriter(tmp_path / "bad.aris") as w:
        with pytest.raises(RecordValueError, match="no field 'Speed'"):
            w.write_frame(image(0), {**acquisition(), "Speed": 1.0})
        with pytest.raises(RecordValueError, match="uint8"):
            w.write_frame(image(0).astype(np.uint16), acquisition())
        with pytest.raises(RecordValueError, match="FrameTime"):
            w.write_frame(image(0), {k: v for k, v in acquisition().items() if k != "FrameTime"})
        with pytest.raises(RecordValueError, match="48 beams"):
            w.write_frame(image(0, 40, 64), acquisition())
        with pytest.raises(RecordValueError, match="sets"):
            w.write_frame(image(0), {**acquisition(), "FrameIndex": 7})
        with pytest.raises(RecordValueError, match="does not fit"):
            w.write_frame(image(0), {**acquisition(), "GpsTimeAge": -1})
        w.write_frame(image(0), acquisition())
        with pytest.raises(RecordValueError, match="shape"):
            w.write_frame(image(0, 41), acquisition(1))
    assert issubclass(RecordValueError, FlsightError)
    assert len([r for r in read_aris(tmp_path / "bad.aris") if isinstance(r, SonarRecord)]) == 1
