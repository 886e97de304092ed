"""ARIS reader and SDK sample reordering, checked against the real files' verified parameters.

The real files are read from ``shared/data/real`` beside the repository (or ``$FLSIGHT_REAL_DATA``);
the tests skip, saying so, where that folder is absent.
"""

from __future__ import annotations

import datetime as dt
import struct
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import FlsightError
from services.sensor_bridge.readers import (
    CorruptRecordError,
    NavRecord,
    SonarRecord,
    TruncatedRecordError,
    UnsupportedVariantError,
    read_aris,
    reorder_aris_samples,
)
from services.sensor_bridge.readers.aris_beams import aris_azimuths, aris_beam_table_deg
from tests.real_data import real_data_dir

FRAME_BYTES = 1024 + 48 * 2000  # frame header + samples of sample.aris
FILE_HEADER = 1024


_real_data = real_data_dir


@pytest.fixture(scope="module")
def sample_aris() -> Path:
    path = _real_data() / "soundmetrics-aris-file-sdk" / "sample.aris"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    return path


@pytest.fixture(scope="module")
def integration_dir() -> Path:
    path = _real_data() / "soundmetrics-aris-integration-sdk"
    if not path.is_dir():
        pytest.skip(f"{path} missing")
    return path


def _sonar(records):
    return [r for r in records if isinstance(r, SonarRecord)]


def test_sample_aris_matches_the_verified_parameters(sample_aris):
    frames = _sonar(read_aris(sample_aris))
    assert len(frames) == 6
    assert [f.seq for f in frames] == list(range(6))
    f0 = frames[0]
    assert f0.image.shape == (2000, 48) and f0.image.dtype == np.uint8
    assert f0.range_min_m == pytest.approx(3.298, abs=1e-3)
    assert f0.range_max_m == pytest.approx(23.401, abs=1e-3)
    assert (f0.range_max_m - f0.range_min_m) / f0.n_ranges == pytest.approx(0.01005, abs=1e-5)
    assert f0.sound_speed_mps == pytest.approx(1435.93, abs=0.01)
    assert f0.scale == "log_db" and f0.db_range == 80.0
    assert f0.device == "ARIS 1200" and f0.serial == "1098"
    assert f0.extra["telephoto"] is True and f0.extra["ping_mode"] == 1
    assert f0.vertical_width_rad is None  # telephoto: not known
    t0 = dt.datetime(2013, 6, 14, 8, 21, 19, 122500, tzinfo=dt.timezone.utc).timestamp()
    assert f0.stamp_ns / 1e9 == pytest.approx(t0, abs=1e-4)
    spacing = np.diff([f.stamp_ns for f in frames]) / 1e9
    assert np.allclose(spacing, 0.1528, atol=0.002)
    images = np.stack([f.image for f in frames])
    assert images.mean() == pytest.approx(91.0, abs=1.0)
    assert f0.image.max() == 190
    # Mean intensity falls with range: row 0 is the nearest range.
    assert f0.image[:200].mean() > f0.image[-200:].mean() + 40


def test_beam_zero_is_starboard_so_columns_are_reversed(sample_aris):
    raw = np.frombuffer(sample_aris.read_bytes(), np.uint8, 48 * 2000, FILE_HEADER + 1024).reshape(2000, 48)
    f0 = _sonar(read_aris(sample_aris))[0]
    assert np.array_equal(f0.image[:, 0], raw[:, 47])  # port-most column = SDK beam 47
    assert np.array_equal(f0.image, raw[:, ::-1])


def test_azimuths_come_from_the_sdk_telephoto_table(sample_aris):
    f0 = _sonar(read_aris(sample_aris))[0]
    assert f0.extra["azimuth_source"] == "sdk_table"
    assert np.all(np.diff(f0.azimuths_rad) > 0)
    # SDK BeamWidths_ARIS_Telephoto_48.h: beam 47 (port-most, our column 0) at +6.742 deg to port.
    assert np.rad2deg(f0.azimuths_rad[0]) == pytest.approx(-6.742)
    assert np.rad2deg(f0.azimuths_rad[-1]) == pytest.approx(6.742)
    assert np.rad2deg(f0.azimuths_rad[24]) == pytest.approx(0.154)  # column 24 = SDK beam 23 (-0.154 port)
    assert f0.horizontal_beamwidth_rad == pytest.approx(np.deg2rad(0.29), abs=np.deg2rad(0.02))


@pytest.mark.parametrize(
    "n_beams, telephoto", [(48, False), (96, False), (64, False), (128, False), (48, True), (96, True)]
)
def test_every_sdk_table_is_starboard_first_and_converts_to_increasing_azimuths(n_beams, telephoto):
    table = aris_beam_table_deg(n_beams, telephoto)
    assert table.shape == (n_beams,) and table[0] < 0 < table[-1]
    az, source = aris_azimuths(n_beams, telephoto)
    assert source == "sdk_table" and np.all(np.diff(az) > 0)
    assert np.allclose(az, np.deg2rad(-table[::-1]))


def test_aris_3000_telephoto_falls_back_to_a_uniform_fan():
    az, source = aris_azimuths(128, telephoto=True)
    assert source == "uniform_fallback"
    assert np.allclose(np.diff(az), np.diff(az)[0])
    assert np.rad2deg(az[-1] - az[0]) == pytest.approx(15.0 * 127 / 128)


def test_aris_negative_header_tilt_means_looking_down(sample_aris, tmp_path):
    """ARIS SonarTilt -2.25 deg (negative = down) becomes flsight tilt +2.25 deg (positive = down).

    Unset is decided per file: in a file whose SonarTilt is set, a frame's 0.0 is a level sonar and a
    NaN is that frame's gap; a file with 0.0 in every frame reports no tilt."""
    f0 = _sonar(read_aris(sample_aris))[0]
    assert f0.tilt_rad == pytest.approx(np.deg2rad(2.246862), abs=1e-6)
    data = bytearray(sample_aris.read_bytes())
    struct.pack_into("<f", data, FILE_HEADER + 248, 5.0)  # frame 0 looking 5 deg up
    struct.pack_into("<f", data, FILE_HEADER + FRAME_BYTES + 248, 0.0)  # frame 1: level
    struct.pack_into("<f", data, FILE_HEADER + 2 * FRAME_BYTES + 248, float("nan"))  # frame 2: none
    copy = tmp_path / "tilted.aris"
    copy.write_bytes(bytes(data))
    frames = _sonar(read_aris(copy))
    assert frames[0].tilt_rad == pytest.approx(np.deg2rad(-5.0))
    assert frames[1].tilt_rad == 0.0
    assert frames[2].tilt_rad is None
    assert frames[3].tilt_rad == pytest.approx(np.deg2rad(2.246862), abs=1e-6)
    for k in range(6):
        struct.pack_into("<f", data, FILE_HEADER + k * FRAME_BYTES + 248, 0.0)
    copy.write_bytes(bytes(data))
    # no tilt anywhere: the compass (the head's attitude) stands in for the body, so the tilt is 0
    assert {f.extra["tilt_source"] for f in _sonar(read_aris(copy))} == {"compass_is_body"}
    assert all(f.tilt_rad == 0.0 for f in _sonar(read_aris(copy)))


def test_compass_attitude_becomes_navigation_records(sample_aris):
    records = list(read_aris(sample_aris))
    nav = [r for r in records if isinstance(r, NavRecord)]
    assert len(nav) == 6 and {n.source for n in nav} == {"aris.compass"}  # platform fields are all 0
    frames = _sonar(records)
    assert [n.stamp_ns for n in nav] == [f.stamp_ns for f in frames]
    n0 = nav[0]
    assert n0.yaw == pytest.approx(np.deg2rad(49.6), abs=1e-6)
    assert n0.pitch == pytest.approx(np.deg2rad(-2.2), abs=1e-6)
    assert n0.roll == pytest.approx(np.deg2rad(-2.7), abs=1e-6)
    assert n0.depth_m is None and n0.altitude_m is None
    without_nav = list(read_aris(sample_aris, with_nav=False))
    assert len(without_nav) == 6 and all(isinstance(r, SonarRecord) for r in without_nav)


@pytest.mark.parametrize(
    "name, ping_mode, samples",
    [("1_1200", 1, 512), ("1_1800", 1, 544), ("3", 3, 512), ("9", 9, 512)],
)
def test_reorder_matches_the_sdk_expected_buffers(integration_dir, name, ping_mode, samples):
    raw = (integration_dir / f"input_pingmode_{name}.dat").read_bytes()
    expected = np.frombuffer((integration_dir / f"expected_pingmode_{name}.dat").read_bytes(), np.uint8)
    out = reorder_aris_samples(raw, ping_mode, samples)
    assert out.shape == (samples, expected.size // samples)
    assert np.array_equal(out.ravel(), expected)
    assert not np.array_equal(np.frombuffer(raw, np.uint8), expected)  # the check is not vacuous


def test_reorder_rejects_unknown_modes_and_wrong_sizes():
    with pytest.raises(UnsupportedVariantError):
        reorder_aris_samples(bytes(48 * 10), 2, 10)
    with pytest.raises(UnsupportedVariantError):
        reorder_aris_samples(bytes(48 * 10 + 1), 1, 10)
    assert issubclass(UnsupportedVariantError, FlsightError)


def test_a_frame_in_network_order_is_reordered_by_the_reader(sample_aris, integration_dir, tmp_path):
    """A synthesised .aris file holding the SDK's ping-mode-1 network buffer (ReorderedSamples = 0)."""
    raw = (integration_dir / "input_pingmode_1_1200.dat").read_bytes()
    expected = np.frombuffer((integration_dir / "expected_pingmode_1_1200.dat").read_bytes(), np.uint8)
    src = sample_aris.read_bytes()
    header = bytearray(src[FILE_HEADER : FILE_HEADER + 1024])
    struct.pack_into("<I", header, 468, 512)  # SamplesPerBeam
    struct.pack_into("<I", header, 516, 0)  # ReorderedSamples
    path = tmp_path / "network_order.aris"
    path.write_bytes(src[:FILE_HEADER] + bytes(header) + raw)
    (frame,) = _sonar(read_aris(path))
    assert frame.extra["reordered_in_file"] is False
    assert np.array_equal(frame.image, expected.reshape(512, 48)[:, ::-1])


@pytest.mark.parametrize(
    "cut, n_before, at",
    [
        (FILE_HEADER + 3 * FRAME_BYTES + 500, 3, FILE_HEADER + 3 * FRAME_BYTES),  # inside frame 3's header
        (FILE_HEADER + 3 * FRAME_BYTES + 1024 + 7, 3, FILE_HEADER + 3 * FRAME_BYTES + 1024),  # its samples
        (FILE_HEADER + 5 * FRAME_BYTES + FRAME_BYTES - 1, 5, FILE_HEADER + 5 * FRAME_BYTES + 1024),
    ],
)
def test_truncated_file_yields_frames_before_then_a_located_error(sample_aris, tmp_path, cut, n_before, at):
    path = tmp_path / "cut.aris"
    path.write_bytes(sample_aris.read_bytes()[:cut])
    got = []
    with pytest.raises(TruncatedRecordError) as info:
        for record in read_aris(path, with_nav=False):
            got.append(record)
    assert [r.seq for r in got] == list(range(n_before))
    assert info.value.offset == at and info.value.path == str(path)
    assert "ends inside" in str(info.value)


def test_cut_inside_the_file_header_is_an_error(sample_aris, tmp_path):
    path = tmp_path / "stub.aris"
    path.write_bytes(sample_aris.read_bytes()[:300])
    with pytest.raises(TruncatedRecordError):
        list(read_aris(path))


@pytest.mark.parametrize(
    "field_offset, value, reason",
    [
        (12, 0x05464445, "signature"),  # Version
        (436, 77, "PingMode"),
        (464, None, "SoundSpeed"),  # a flipped exponent bit
        (0, 9, "FrameIndex"),
        (468, 1999, "frame size"),  # SamplesPerBeam changes mid-file
    ],
)
def test_damaged_frame_header_is_caught(sample_aris, tmp_path, field_offset, value, reason):
    data = bytearray(sample_aris.read_bytes())
    frame2 = FILE_HEADER + 2 * FRAME_BYTES
    if value is None:
        data[frame2 + field_offset + 3] ^= 0x40
    else:
        struct.pack_into("<I", data, frame2 + field_offset, value)
    path = tmp_path / "flipped.aris"
    path.write_bytes(bytes(data))
    got = []
    with pytest.raises(CorruptRecordError) as info:
        for record in read_aris(path, with_nav=False):
            got.append(record)
    assert len(got) == 2
    assert info.value.offset == frame2
    assert reason in info.value.reason
