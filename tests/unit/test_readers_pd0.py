"""PD0 reader against the README's verified numbers of the real glider DVL file, plus damage tests."""

from __future__ import annotations

import datetime as dt
import struct
from pathlib import Path

import numpy as np
import pytest

from services.sensor_bridge.readers import (
    CorruptRecordError,
    DvlRecord,
    TruncatedRecordError,
    parse_ensemble,
    read_pd0,
)
from tests.real_data import real_data_dir

_real_data = real_data_dir


@pytest.fixture(scope="module")
def pd0_path() -> Path:
    path = _real_data() / "adcpreader-pathfinder-dvl" / "PF230519.PD0"
    if not path.is_file():
        pytest.skip(f"{path} missing")
    return path


@pytest.fixture(scope="module")
def ensembles(pd0_path) -> list[DvlRecord]:
    return list(read_pd0(pd0_path))


def _ensemble_bounds(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every ensemble, walked independently of the reader from the byte counts."""
    out, off = [], 0
    while off < len(data):
        n = struct.unpack_from("<H", data, off + 2)[0]
        out.append((off, off + n + 2))
        off += n + 2
    return out


def _utc(stamp_ns: int) -> dt.datetime:
    return dt.datetime.fromtimestamp(stamp_ns / 1e9, tz=dt.timezone.utc)


def test_ensembles_match_the_verified_parameters(ensembles):
    assert len(ensembles) == 175
    assert [e.seq for e in ensembles] == list(range(1, 176))
    assert sum(bool(e.extra["bt_valid"].all()) for e in ensembles) == 108
    first, last = ensembles[0], ensembles[-1]
    assert _utc(first.stamp_ns) == dt.datetime(2016, 6, 23, 5, 19, 39, 860000, tzinfo=dt.timezone.utc)
    assert _utc(last.stamp_ns) == dt.datetime(2016, 6, 23, 5, 30, 11, 60000, tzinfo=dt.timezone.utc)
    assert np.mean(np.diff([e.stamp_ns for e in ensembles])) / 1e9 == pytest.approx(3.6, abs=0.1)
    assert first.sound_speed_mps == 1506.0 and first.temperature_c == pytest.approx(17.29)
    heading = np.rad2deg([e.heading for e in ensembles])
    pitch = np.rad2deg([e.pitch for e in ensembles])
    roll = np.rad2deg([e.roll for e in ensembles])
    assert (heading.min(), heading.max()) == pytest.approx((84.8, 185.1), abs=0.05)
    assert (pitch.min(), pitch.max()) == pytest.approx((-28.6, 31.7), abs=0.05)
    assert (roll.min(), roll.max()) == pytest.approx((3.0, 8.9), abs=0.05)


def test_fixed_leader_configuration(ensembles):
    e = ensembles[0]
    assert e.frame == "earth"  # EX = 0x1F
    assert e.extra["coord_transform"] == 0x1F and e.extra["system_config"] == 0x424B
    assert e.extra["frequency_hz"] == 600e3 and e.convex and not e.extra["up_facing"]
    assert e.beam_angle_rad == pytest.approx(np.deg2rad(30.0)) and e.n_beams == 4
    assert e.extra["n_cells"] == 30 and e.extra["cell_length_m"] == 2.0
    assert e.extra["firmware"] == "34.17"
    assert e.extra["data_type_ids"] == [0x0000, 0x0080, 0x0100, 0x0200, 0x0300, 0x0400, 0x0600]


def test_no_lock_is_bottom_lock_false_with_nan_velocity(ensembles):
    e = ensembles[0]  # at the surface: all four beams report -32768
    assert not e.bottom_lock
    assert np.all(np.isnan(e.velocity_mps)) and np.all(np.isnan(e.beam_ranges_m))
    locked = [e for e in ensembles if e.bottom_lock]
    assert len(locked) >= 108
    assert all(np.all(np.isfinite(e.velocity_mps)) for e in locked)
    assert all(e.beam_velocities_mps is None for e in ensembles)  # earth frame, not beam


def test_velocity_is_the_vehicles_in_ned_as_the_depth_rate_shows(ensembles):
    """RDI reports the bottom moving past the instrument; flsight carries the vehicle's velocity (NED)."""
    t = np.array([e.stamp_ns for e in ensembles]) / 1e9
    depth = np.array([e.depth_m for e in ensembles])
    v_down = np.array([e.velocity_mps[2] for e in ensembles])
    depth_rate = np.gradient(depth, t)
    ok = np.isfinite(v_down)
    assert np.corrcoef(v_down[ok], depth_rate[ok])[0, 1] > 0.85
    assert np.mean(np.sign(v_down[ok]) == np.sign(depth_rate[ok])) > 0.9
    assert np.median(np.abs(v_down[ok] - depth_rate[ok])) < 0.06


@pytest.fixture(scope="module")
def ensemble_bytes(pd0_path) -> bytes:
    data = pd0_path.read_bytes()
    start, end = _ensemble_bounds(data)[20]
    return data[start:end]


def _with_bt(ens: bytes, velocities_mm_s, coord_bits: int) -> bytes:
    """Ensemble 21 with new bottom-track velocities and coordinate transform, checksum recomputed."""
    e = bytearray(ens)
    n_types = e[5]
    starts = struct.unpack_from(f"<{n_types}H", e, 6)
    ids = {struct.unpack_from("<H", e, s)[0]: s for s in starts}
    struct.pack_into("<4h", e, ids[0x0600] + 24, *velocities_mm_s)
    e[ids[0x0000] + 25] = (e[ids[0x0000] + 25] & ~0x18) | (coord_bits << 3)
    n_bytes = struct.unpack_from("<H", e, 2)[0]
    struct.pack_into("<H", e, n_bytes, sum(e[:n_bytes]) & 0xFFFF)
    return bytes(e)


@pytest.mark.parametrize(
    "coord_bits, frame, expected",
    [
        (3, "earth", [-0.2, -0.1, 0.3]),  # raw (E, N, U) = (0.1, 0.2, 0.3) -> vehicle NED
        (2, "ship", [-0.2, -0.1, 0.3]),  # raw (stbd, fwd, up) -> vehicle FRD
        (1, "instrument", [-0.2, -0.1, 0.3]),  # raw (X, Y, Z) -> vehicle, instrument frame (Y, X, -Z)
    ],
)
def test_bottom_track_axes_per_coordinate_frame(ensemble_bytes, coord_bits, frame, expected):
    e = parse_ensemble(_with_bt(ensemble_bytes, (100, 200, 300, -7), coord_bits))
    assert e.frame == frame and e.bottom_lock
    assert np.allclose(e.velocity_mps, expected)
    assert e.extra["error_velocity_mps"] == pytest.approx(-0.007)


def test_beam_coordinates_keep_the_four_beam_velocities(ensemble_bytes):
    e = parse_ensemble(_with_bt(ensemble_bytes, (100, -200, 300, -32768), 0))
    assert e.frame == "beam" and e.bottom_lock  # three good beams
    assert np.all(np.isnan(e.velocity_mps))
    assert np.allclose(e.beam_velocities_mps[:3], [0.1, -0.2, 0.3]) and np.isnan(e.beam_velocities_mps[3])
    e = parse_ensemble(_with_bt(ensemble_bytes, (100, -32768, 300, -32768), 0))
    assert not e.bottom_lock


def test_beam_ranges_are_slant_metres_and_nan_where_not_detected(ensembles):
    e = ensembles[10]
    vertical = e.extra["bt_vertical_range_m"]  # RDI's BT range: vertical, cm in the file
    assert np.allclose(vertical[:3], [58.92, 61.24, 54.18]) and np.isnan(vertical[3])
    # slant = vertical / cos(beam angle), 30 deg from the system configuration 0x424B
    assert np.allclose(e.beam_ranges_m[:3], np.array([58.92, 61.24, 54.18]) / np.cos(np.radians(30.0)))
    assert np.isnan(e.beam_ranges_m[3])


def test_unknown_beam_angle_gives_no_slant_range(ensemble_bytes):
    e = bytearray(ensemble_bytes)
    starts = struct.unpack_from(f"<{e[5]}H", e, 6)
    fl = next(s for s in starts if struct.unpack_from("<H", e, s)[0] == 0x0000)
    e[fl + 5] |= 0b11  # system configuration bits 8-9: beam angle "other"
    if min(s for s in starts if s > fl) - fl > 58:  # a fixed leader long enough to store the angle
        e[fl + 58] = 0
    n_bytes = struct.unpack_from("<H", e, 2)[0]
    struct.pack_into("<H", e, n_bytes, sum(e[:n_bytes]) & 0xFFFF)
    rec = parse_ensemble(bytes(e))
    assert rec.beam_angle_rad is None
    assert np.all(np.isnan(rec.beam_ranges_m)) and np.isfinite(rec.extra["bt_vertical_range_m"]).sum() == 4


def test_truncated_file_yields_earlier_ensembles_then_a_located_error(pd0_path, tmp_path):
    data = pd0_path.read_bytes()
    start, end = _ensemble_bounds(data)[49]
    for cut in (start + 3, start + 100, end - 1):
        path = tmp_path / f"cut_{cut}.PD0"
        path.write_bytes(data[:cut])
        got = []
        with pytest.raises(TruncatedRecordError) as info:
            for e in read_pd0(path):
                got.append(e)
        assert len(got) == 49 and got[-1].seq == 49
        assert start <= info.value.offset <= start + 6


def test_flipped_byte_fails_the_checksum_after_the_good_ensembles(pd0_path, tmp_path):
    data = bytearray(pd0_path.read_bytes())
    start, end = _ensemble_bounds(bytes(data))[99]
    data[(start + end) // 2] ^= 0x01
    path = tmp_path / "flipped.PD0"
    path.write_bytes(bytes(data))
    got = []
    with pytest.raises(CorruptRecordError) as info:
        for e in read_pd0(path):
            got.append(e)
    assert len(got) == 99
    assert info.value.offset == start and "checksum" in info.value.reason


def test_stray_bytes_between_ensembles_are_an_error(pd0_path, tmp_path):
    data = pd0_path.read_bytes()
    start, _ = _ensemble_bounds(data)[5]
    path = tmp_path / "stray.PD0"
    path.write_bytes(data[:start] + b"\x00\x01" + data[start:])
    got = []
    with pytest.raises(CorruptRecordError) as info:
        for e in read_pd0(path):
            got.append(e)
    assert len(got) == 5 and info.value.offset == start and "7F7F" in info.value.reason
