"""Sound Metrics ARIS recordings (``.aris``, DDF_05) and raw ARIS sample buffers.

Layout (SoundMetrics/aris-file-sdk ``type-definitions/C/FileHeader.h`` and ``FrameHeader.h``, packed,
little-endian): a 1024-byte file header, then frames, each a 1024-byte frame header followed by
``beams × SamplesPerBeam`` uint8 samples. The beam count follows from the frame header's ``PingMode``.
Obsolete file-header fields are ignored; every frame is described by its own header.

Conventions converted here, once:

* range window (SDK ``docs/understanding-aris-data.md``): ``start = SampleStartDelay·1e-6·c/2``,
  ``length = SamplePeriod·SamplesPerBeam·1e-6·c/2`` with ``c = SoundSpeed``; the stored float
  ``WindowStart``/``WindowLength`` are kept in ``extra`` only (they may use another sound speed).
* beam 0 is the right-most (starboard) beam: columns are reversed so column 0 is port-most; azimuths come
  from the SDK's measured beam-centre tables (:mod:`.aris_beams`), a uniform fan only where it has none.
* a **negative** ``SonarTilt`` in the frame header looks **down**: ``tilt_rad = -radians(SonarTilt)``.
* samples are uint8, 0-255 for 0-80 dB: ``scale='log_db'``, ``db_range=80``.
* ``ReorderedSamples == 0`` frames (straight from the sonar) are put into range-row-major order with
  :func:`reorder_aris_samples` (the rule of the SDK's ``Reorder``; see its docstring).

There is no checksum in the format: a damaged header is caught by its signature and plausibility checks
(listed in :func:`_check_frame_header`), damaged samples are not detectable.

Navigation in the frame header (``FrameHeader.h``; the SDK gives no units for the "AUV integration"
fields, so flsight takes the ones ARIScope displays and the SDK uses elsewhere: degrees, degrees per
second, metres, metres per second):

* **Unset is decided per file, from the values.** A pre-scan reads every frame header (seeking over the
  samples: 1 KiB read per frame, :func:`scan_aris_navigation`). A field that is 0.0 or NaN in every frame
  is absent; one that is anything else in some frame is present, and then a 0.0 is a reading (a heading
  of 0.0 is north, a depth of 0.0 the surface) and a NaN is that frame's gap. Exceptions, each a value that
  a real instrument uses for "none" and that can not be a reading: an ``Altitude`` <= 0 (an altimeter
  without an echo reports 0; a vehicle sitting on the floor does not fly a sonar), and a ``Latitude`` /
  ``Longitude`` pair of exactly (0, 0) (the frames before the first fix).
* **The vehicle's attitude** comes from one source per file, so there are never two attitudes at one
  stamp. The platform fields ``Pitch``/``Roll``/``Heading`` ("from AUV integration") are the vehicle's and
  win whenever all three are present (record ``source='aris.platform'``). The ``Compass*`` fields are the
  sonar head's own sensor: its attitude is the head's, tilt included (record ``'aris.compass'``,
  ``attitude_frame='sonar'``, values as measured). Where the platform fields are absent, the compass
  stands in for the vehicle with the mount declared: the vehicle's attitude is the head's with the frame's
  mount (tilt below) removed, ``R_world_body = R_world_head · R_body_sonarᵀ`` (``NavRecord.body_attitude``,
  geometry.SonarMount); a platform ``Heading`` alone replaces the compass heading (a magnetic compass in
  the head is disturbed by the vehicle; the platform's heading is its navigation's).
* **The frame's tilt** (``SonarRecord.tilt_rad``, positive down) is, first, the rotator's ``SonarTilt``
  ("X2 tilt output", negative looks down); else, with the platform attitude, the mount tilt the compass
  shows against it: per frame ``R_body_sonar = R_world_bodyᵀ · R_world_head``, tilt = minus its pitch
  (a magnetic heading offset of the compass enters only times the vehicle's pitch or roll), one value
  per file (the median: the mount is rigid, the compass noisy); else, with the compass as the vehicle,
  0 (the head is the body, its
  tilt is in the attitude); else unknown (``None``). ``extra['tilt_source']`` says which.
* **Platform rates** ``PitchRate``/``RollRate``/``HeadingRate`` are Euler-angle rates; with the platform
  attitude they become body rates (geometry.euler_rates_to_body_rates).
* **Velocity** is a scalar, the platform's speed; flsight takes it as the horizontal speed over the ground
  along the vehicle's heading (``NavRecord.speed_mps`` and ``course_rad`` = the vehicle's yaw).
* **Latitude/Longitude** (doubles, "from auxiliary GPS sensor") are a position fix. An instrument repeats
  its last fix in every frame until the next: a fix is reported once, on the frame where it changes (or
  where ``GpsTimeAge``, "age of the last GPS fix", µs, falls), stamped ``FrameTime - GpsTimeAge``.
* **Not navigation flsight can use, kept in ``SonarRecord.extra``:** ``SonarX/Y/Z`` ("Sonar X location for
  3D processing. Bluefin, external sensor data": a vehicle-specific local frame whose axes, origin and
  units the SDK does not define, so it is not published as a position), ``SonarPan``/``SonarRoll`` (the
  rotator's pan and roll: a frame has no field for a mount yaw or roll), ``VehicleTime`` and ``Pressure``
  (psi; whether absolute or gauge is not documented, so no depth is derived from it).
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common.geometry import (
    SonarMount,
    euler_rates_to_body_rates,
    euler_zyx,
    rotation_zyx,
    wrap_angle,
)

from .aris_beams import aris_azimuths, beams_of_ping_mode
from .byte_stream import read_exact
from .errors import CorruptRecordError, UnknownFormatError, UnsupportedVariantError
from .records import NavRecord, SonarRecord

__all__ = [
    "ARIS_SIGNATURE",
    "FRAME_FIELDS",
    "NAV_FIELDS",
    "ArisNavigationScan",
    "read_aris",
    "scan_aris_navigation",
    "reorder_aris_samples",
    "pings_per_frame",
]

ARIS_SIGNATURE = b"DDF\x05"  # 0x05464444 little-endian, file and frame header "Version"
FILE_HEADER_SIZE = 1024
FRAME_HEADER_SIZE = 1024
DB_RANGE = 80.0  # uint8 0..255 spans 0..80 dB (SDK docs)

# Frame-header fields read (and written, readers/aris_writer.py): name -> (byte offset, struct code), from
# FrameHeader.h (its ArisFrameHeaderOffsets enum). Every other byte of the 1024 is left alone.
FRAME_FIELDS = {
    "FrameIndex": (0, "I"),
    "FrameTime": (4, "Q"),  # PC time, µs since 1970 UTC
    "Version": (12, "I"),
    "Status": (16, "I"),
    "sonarTimeStamp": (20, "Q"),  # on-sonar µs since 1970
    "WindowStart": (52, "f"),
    "WindowLength": (56, "f"),
    "ReceiverGain": (68, "I"),
    "Velocity": (124, "f"),  # platform velocity from AUV integration
    "Depth": (128, "f"),
    "Altitude": (132, "f"),
    "Pitch": (136, "f"),
    "PitchRate": (140, "f"),
    "Roll": (144, "f"),
    "RollRate": (148, "f"),
    "Heading": (152, "f"),
    "HeadingRate": (156, "f"),
    "CompassHeading": (160, "f"),  # the sonar's own compass
    "CompassPitch": (164, "f"),
    "CompassRoll": (168, "f"),
    "Latitude": (172, "d"),  # from auxiliary GPS sensor
    "Longitude": (180, "d"),
    "WaterTemp": (224, "f"),
    "SonarX": (232, "f"),  # "location for 3D processing", Bluefin external sensor data
    "SonarY": (236, "f"),
    "SonarZ": (240, "f"),
    "SonarPan": (244, "f"),  # X2 (rotator) pan / tilt / roll outputs
    "SonarTilt": (248, "f"),
    "SonarRoll": (252, "f"),
    "VehicleTime": (268, "d"),
    "QualityGGK": (284, "I"),
    "NumSatsGGK": (288, "I"),
    "DOPGGK": (292, "f"),
    "SampleRate": (420, "f"),
    "PingMode": (436, "I"),
    "FrequencyHiLow": (440, "I"),
    "PulseWidth": (444, "I"),
    "CyclePeriod": (448, "I"),
    "SamplePeriod": (452, "I"),
    "TransmitEnable": (456, "I"),
    "FrameRate": (460, "f"),
    "SoundSpeed": (464, "f"),
    "SamplesPerBeam": (468, "I"),
    "Enable150V": (472, "I"),
    "SampleStartDelay": (476, "I"),
    "LargeLens": (480, "I"),
    "TheSystemType": (484, "I"),
    "SonarSerialNumber": (488, "I"),
    "ReorderedSamples": (516, "I"),
    "Salinity": (520, "I"),
    "Pressure": (524, "f"),  # psi
    "GpsTimeAge": (728, "I"),  # µs since the last GPS fix, 0 if none
}
_FRAME_FIELDS = FRAME_FIELDS
_FRAME_NAMES = tuple(_FRAME_FIELDS)
_FRAME_STRUCTS = tuple(struct.Struct("<" + code) for _, code in _FRAME_FIELDS.values())

# The navigation fields whose presence the pre-scan decides per file (module docstring).
NAV_FIELDS = (
    "Velocity",
    "Depth",
    "Altitude",
    "Pitch",
    "PitchRate",
    "Roll",
    "RollRate",
    "Heading",
    "HeadingRate",
    "CompassHeading",
    "CompassPitch",
    "CompassRoll",
    "Latitude",
    "Longitude",
    "SonarX",
    "SonarY",
    "SonarZ",
    "SonarPan",
    "SonarTilt",
    "SonarRoll",
    "GpsTimeAge",
)
_PLATFORM_ATTITUDE = frozenset({"Pitch", "Roll", "Heading"})
_PLATFORM_RATES = frozenset({"PitchRate", "RollRate", "HeadingRate"})

_SYSTEM_NAMES = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}
# Nominal centre frequencies (Hz) per system type and FrequencyHiLow (1 = high, 0 = low), from the ARIS
# data sheets; the file does not store the frequency itself.
_FREQUENCY_HZ = {
    (0, 1): 1.8e6,
    (0, 0): 1.1e6,
    (1, 1): 3.0e6,
    (1, 0): 1.8e6,
    (2, 1): 1.2e6,
    (2, 0): 0.7e6,
}
# Vertical aperture of the standard ARIS lenses (14 deg, data sheets); unknown (None) for the telephoto lens.
_VERTICAL_WIDTH_STANDARD_RAD = float(np.deg2rad(14.0))

# SDK Reorder: the 16 channels of one ping land on these beam groups (chRvMap in Reorder.cpp).
_CHANNEL_TO_BEAM_GROUP = np.array([10, 2, 14, 6, 8, 0, 12, 4, 11, 3, 15, 7, 9, 1, 13, 5])
_BEAMS_PER_PING = 16


def pings_per_frame(ping_mode: int) -> int:
    """Pings fired per frame in the ARIS ping modes the SDK can reorder (1, 3, 6, 9); 0 otherwise."""
    return {1: 3, 3: 6, 6: 4, 9: 8}.get(int(ping_mode), 0)


def reorder_aris_samples(raw, ping_mode: int, samples_per_beam: int) -> np.ndarray:
    """Put a network-order ARIS sample buffer (``ReorderedSamples = 0``) into range-row-major order.

    The sonar fires ``P = pings_per_frame(ping_mode)`` pings per frame, each sampling 16 channels; the
    buffer holds, for each ping ``p`` and each sample ``s``, the 16 channel bytes ``c = 0..15``. Channel
    ``c`` of ping ``p`` is beam ``G[c]·P + p`` with ``G = [10, 2, 14, 6, 8, 0, 12, 4, 11, 3, 15, 7, 9, 1,
    13, 5]`` (the SDK's ``Reorder``). Returns a ``(samples_per_beam, 16·P)`` uint8 array indexed
    ``[sample, SDK beam]`` (beam 0 starboard-most), i.e. the byte order of a recorded ``.aris`` frame.
    Raises :class:`UnsupportedVariantError` for a ping mode the SDK does not reorder.
    """
    p = pings_per_frame(ping_mode)
    if p == 0:
        raise UnsupportedVariantError(f"ARIS ping mode {ping_mode} has no known sample reordering")
    n_beams = _BEAMS_PER_PING * p
    buf = np.frombuffer(raw, dtype=np.uint8) if not isinstance(raw, np.ndarray) else raw.reshape(-1)
    if buf.size != n_beams * samples_per_beam:
        raise UnsupportedVariantError(
            f"ARIS buffer of {buf.size} bytes does not hold {n_beams} beams x {samples_per_beam} samples"
        )
    by_ping = buf.reshape(p, samples_per_beam, _BEAMS_PER_PING)  # [ping, sample, channel]
    beam_of = _CHANNEL_TO_BEAM_GROUP[None, :] * p + np.arange(p)[:, None]  # [ping, channel] -> beam
    out = np.empty((samples_per_beam, n_beams), dtype=np.uint8)
    out[:, beam_of] = by_ping.transpose(1, 0, 2)
    return out


def _parse_frame_header(block: bytes) -> dict:
    return {
        name: s.unpack_from(block, off)[0]
        for name, s, (off, _) in zip(_FRAME_NAMES, _FRAME_STRUCTS, _FRAME_FIELDS.values(), strict=True)
    }


def _check_frame_header(h: dict, path, offset: int, expected_index: int | None, expected_shape) -> None:
    """Plausibility checks standing in for the checksum the format lacks; raise CorruptRecordError."""

    def bad(reason: str) -> CorruptRecordError:
        return CorruptRecordError(path, offset, f"ARIS frame header: {reason}")

    if h["Version"] != 0x05464444:
        raise bad(f"signature 0x{h['Version']:08x} is not DDF_05 (0x05464444)")
    if beams_of_ping_mode(h["PingMode"]) == 0:
        raise bad(f"PingMode {h['PingMode']} is not 1..12")
    if not 1 <= h["SamplesPerBeam"] <= 8192:
        raise bad(f"SamplesPerBeam {h['SamplesPerBeam']} outside 1..8192")
    if not 1 <= h["SamplePeriod"] <= 1000:
        raise bad(f"SamplePeriod {h['SamplePeriod']} us outside 1..1000")
    if not h["SampleStartDelay"] <= 1_000_000:
        raise bad(f"SampleStartDelay {h['SampleStartDelay']} us above 1 s")
    c = h["SoundSpeed"]
    if not (np.isfinite(c) and 1300.0 <= c <= 1800.0):
        raise bad(f"SoundSpeed {c} m/s outside 1300..1800")
    if h["ReorderedSamples"] not in (0, 1):
        raise bad(f"ReorderedSamples {h['ReorderedSamples']} is neither 0 nor 1")
    if not 946_684_800_000_000 <= h["FrameTime"] <= 4_102_444_800_000_000:  # 2000-01-01 .. 2100-01-01
        raise bad(f"FrameTime {h['FrameTime']} us is not between 2000 and 2100")
    if expected_index is not None and h["FrameIndex"] != expected_index:
        raise bad(f"FrameIndex {h['FrameIndex']} where {expected_index} was expected")
    shape = (h["SamplesPerBeam"], beams_of_ping_mode(h["PingMode"]))
    if expected_shape is not None and shape != expected_shape:
        raise bad(f"frame size {shape} differs from the first frame's {expected_shape}")


@dataclass(frozen=True)
class ArisNavigationScan:
    """What the pre-scan of a file's frame headers found (:func:`scan_aris_navigation`).

    ``n_frames``: frame headers read (up to the first damaged or cut one). ``present``: the
    :data:`NAV_FIELDS` that are something other than 0.0/NaN in some frame. ``attitude_source``: where the
    vehicle's attitude comes from, ``'platform'``, ``'compass'`` or ``None`` (module docstring).
    ``compass_mount_tilt_rad``: the mount tilt (positive down) the compass shows against the platform
    attitude, the median over the frames (``None`` without both).
    """

    n_frames: int
    present: frozenset[str]
    attitude_source: str | None
    compass_mount_tilt_rad: float | None

    @property
    def tilt_source(self) -> str | None:
        """Where the frames' tilt comes from: ``'sonar_tilt'``, ``'compass_vs_platform'``,
        ``'compass_is_body'`` or ``None`` (unknown)."""
        if "SonarTilt" in self.present:
            return "sonar_tilt"
        if self.attitude_source == "platform" and self.compass_mount_tilt_rad is not None:
            return "compass_vs_platform"
        if self.attitude_source == "compass":
            return "compass_is_body"
        return None


def scan_aris_navigation(path) -> ArisNavigationScan:
    """Read every frame header of an ``.aris`` file (seeking over the samples) and decide which navigation
    fields it carries. Stops quietly at the first damaged or cut frame (:func:`read_aris` raises there,
    after the frames before it); raises :class:`UnknownFormatError` for a file that is not DDF_05."""
    path = Path(path)
    values: dict[str, list[float]] = {name: [] for name in NAV_FIELDS}
    with path.open("rb") as stream:
        size = os.fstat(stream.fileno()).st_size
        head = stream.read(FILE_HEADER_SIZE)
        if head[:4] != ARIS_SIGNATURE:
            raise UnknownFormatError(f"{path}: not an ARIS DDF_05 file (starts {head[:4]!r})")
        offset, expected_index, expected_shape = FILE_HEADER_SIZE, None, None
        while True:
            block = stream.read(FRAME_HEADER_SIZE)
            if len(block) < FRAME_HEADER_SIZE:
                break
            h = _parse_frame_header(block)
            try:
                _check_frame_header(h, path, offset, expected_index, expected_shape)
            except CorruptRecordError:
                break
            n_samples, n_beams = h["SamplesPerBeam"], beams_of_ping_mode(h["PingMode"])
            end = offset + FRAME_HEADER_SIZE + n_samples * n_beams
            if end > size:
                break
            for name in NAV_FIELDS:
                values[name].append(float(h[name]))
            stream.seek(end)
            offset, expected_index, expected_shape = end, h["FrameIndex"] + 1, (n_samples, n_beams)
    arrays = {name: np.asarray(v, float) for name, v in values.items()}
    present = frozenset(n for n, v in arrays.items() if np.any(np.isfinite(v) & (v != 0.0)))
    if _PLATFORM_ATTITUDE <= present:
        source = "platform"
    elif {"CompassPitch", "CompassRoll"} <= present and ({"CompassHeading", "Heading"} & present):
        source = "compass"
    else:
        source = None
    tilt = None
    if source == "platform" and "CompassPitch" in present:
        names = ("Roll", "Pitch", "Heading", "CompassPitch", "CompassRoll", "CompassHeading")
        a = {n: np.deg2rad(arrays[n]) for n in names}
        R_world_body = rotation_zyx(a["Roll"], a["Pitch"], a["Heading"])
        compass_roll = a["CompassRoll"] if "CompassRoll" in present else np.zeros_like(a["Roll"])
        # the head's own heading where it has one: a constant magnetic offset then enters only multiplied
        # by the vehicle's pitch and roll (second order); the platform's where it has none
        head_yaw = a["CompassHeading"] if "CompassHeading" in present else a["Heading"]
        R_world_head = rotation_zyx(compass_roll, a["CompassPitch"], head_yaw)
        _, mount_pitch, _ = euler_zyx(np.swapaxes(R_world_body, -1, -2) @ R_world_head)
        good = np.isfinite(mount_pitch)
        if good.any():
            tilt = float(-np.median(mount_pitch[good]))  # R_body_sonar = Ry(-tilt)
    n = len(values["Depth"])
    return ArisNavigationScan(
        n_frames=n, present=present, attitude_source=source, compass_mount_tilt_rad=tilt
    )


class _FileNavigation:
    """Turns one frame header after another into navigation records, with the file's pre-scan decisions
    and the state that spans frames (the last position fix)."""

    def __init__(self, scan: ArisNavigationScan) -> None:
        self.scan = scan
        self.present = scan.present
        self.last_fix: tuple[float, float] | None = None
        self.last_fix_stamp_ns = -1
        self.last_age_us: int | None = None

    def value(self, h: dict, name: str) -> float | None:
        """A present field's value in this frame; ``None`` where the file lacks it or this frame is NaN."""
        if name not in self.present:
            return None
        v = float(h[name])
        return v if math.isfinite(v) else None

    def angle(self, h: dict, name: str) -> float | None:
        v = self.value(h, name)
        return None if v is None else math.radians(v)

    def tilt_rad(self, h: dict) -> float | None:
        """The frame's tilt, positive down (module docstring)."""
        source = self.scan.tilt_source
        if source == "sonar_tilt":
            v = self.value(h, "SonarTilt")
            return None if v is None else -math.radians(v)  # ARIS: negative tilt looks down
        if source == "compass_vs_platform":
            return self.scan.compass_mount_tilt_rad
        if source == "compass_is_body":
            return 0.0
        return None

    def records(self, h: dict, stamp_ns: int, tilt_rad: float | None) -> Iterator[NavRecord]:
        roll, pitch, heading = (self.angle(h, n) for n in ("Roll", "Pitch", "Heading"))
        c_roll, c_pitch, c_heading = (
            self.angle(h, n) for n in ("CompassRoll", "CompassPitch", "CompassHeading")
        )
        body_from_compass = None
        if self.scan.attitude_source == "compass" and tilt_rad is not None:
            head_yaw = heading if heading is not None else c_heading
            if None not in (c_roll, c_pitch, head_yaw):
                body_from_compass = _body_attitude_of_head(c_roll, c_pitch, head_yaw, tilt_rad)
                if heading is not None:  # a platform heading alone beats the head's magnetic one
                    body_from_compass = (body_from_compass[0], body_from_compass[1], _yaw(heading))
        vehicle_yaw = None
        if self.scan.attitude_source == "platform":
            vehicle_yaw = None if heading is None else _yaw(heading)
        elif body_from_compass is not None:
            vehicle_yaw = body_from_compass[2]
        rates = None
        if self.scan.attitude_source == "platform" and _PLATFORM_RATES <= self.present:
            r, p, y = (self.angle(h, n) for n in ("RollRate", "PitchRate", "HeadingRate"))
            if None not in (roll, pitch, r, p, y):
                w = euler_rates_to_body_rates(roll, pitch, r, p, y)
                rates = (float(w[0]), float(w[1]), float(w[2]))
        altitude = self.value(h, "Altitude")
        speed = self.value(h, "Velocity")
        lat, lon, fix_stamp = self.new_fix(h, stamp_ns)
        platform = NavRecord(
            stamp_ns=stamp_ns,
            source="aris.platform",
            roll=roll,
            pitch=pitch,
            yaw=None if heading is None else _yaw(heading),
            depth_m=self.value(h, "Depth"),
            altitude_m=altitude if altitude is not None and altitude > 0.0 else None,
            rates_body_radps=rates,
            speed_mps=speed,
            course_rad=vehicle_yaw if speed is not None else None,
            latitude_deg=lat,
            longitude_deg=lon,
            position_stamp_ns=fix_stamp,
        )
        carried = (
            platform.roll,
            platform.pitch,
            platform.yaw,
            platform.depth_m,
            platform.altitude_m,
            speed,
            lat,
        )
        if any(v is not None for v in carried):
            yield platform
        if any(v is not None for v in (c_roll, c_pitch, c_heading)):
            yield NavRecord(
                stamp_ns=stamp_ns,
                source="aris.compass",
                roll=c_roll,
                pitch=c_pitch,
                yaw=None if c_heading is None else _yaw(c_heading),
                depth_m=None,
                altitude_m=None,
                attitude_frame="sonar",
                body_attitude=body_from_compass,
            )

    def new_fix(self, h: dict, stamp_ns: int) -> tuple[float | None, float | None, int | None]:
        """``(lat, lon, stamp)`` where this frame holds a new position fix, else ``(None, None, None)``."""
        if not ({"Latitude", "Longitude"} & self.present):
            return None, None, None
        lat, lon = float(h["Latitude"]), float(h["Longitude"])
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0):
            return None, None, None
        if lat == 0.0 and lon == 0.0:  # before the first fix
            return None, None, None
        age = int(h["GpsTimeAge"]) if "GpsTimeAge" in self.present else None
        fresh = (lat, lon) != self.last_fix or (
            age is not None and self.last_age_us is not None and age < self.last_age_us
        )
        self.last_age_us = age
        if not fresh:
            return None, None, None
        fix_stamp = stamp_ns - 1000 * age if age else stamp_ns
        if fix_stamp <= self.last_fix_stamp_ns:
            return None, None, None
        self.last_fix, self.last_fix_stamp_ns = (lat, lon), fix_stamp
        return lat, lon, fix_stamp


def _yaw(heading_rad: float) -> float:
    """Heading (rad from north) as flsight's yaw in [-π, π)."""
    return float(wrap_angle(heading_rad))


def _body_attitude_of_head(
    roll: float, pitch: float, yaw: float, tilt_rad: float
) -> tuple[float, float, float]:
    """The vehicle's attitude from the sonar head's: ``R_world_body = R_world_head · R_body_sonarᵀ`` with
    ``R_body_sonar`` the mount of the frame's tilt (geometry.SonarMount); (roll, pitch, yaw) rad."""
    R_world_body = rotation_zyx(roll, pitch, yaw) @ SonarMount(tilt_rad=tilt_rad).rotation.T
    r, p, y = euler_zyx(R_world_body)
    return float(r), float(p), _yaw(float(y))


def _sonar_record(h: dict, samples: np.ndarray, file_serial: int, tilt_rad, tilt_source) -> SonarRecord:
    c = float(h["SoundSpeed"])
    n_samples, n_beams = samples.shape
    window_start = h["SampleStartDelay"] * 1e-6 * c / 2.0
    window_length = h["SamplePeriod"] * n_samples * 1e-6 * c / 2.0
    telephoto = bool(h["LargeLens"])
    azimuths, azimuth_source = aris_azimuths(n_beams, telephoto)
    system = h["TheSystemType"]
    serial = h["SonarSerialNumber"] or file_serial
    extra = {
        "ping_mode": int(h["PingMode"]),
        "telephoto": telephoto,
        "azimuth_source": azimuth_source,
        "sonar_time_ns": int(h["sonarTimeStamp"]) * 1000,
        "sample_period_us": int(h["SamplePeriod"]),
        "sample_start_delay_us": int(h["SampleStartDelay"]),
        "pulse_width_us": int(h["PulseWidth"]),
        "receiver_gain_db": int(h["ReceiverGain"]),
        "frame_rate_hz": float(h["FrameRate"]),
        "water_temp_c": float(h["WaterTemp"]),
        "salinity_code": int(h["Salinity"]),
        "header_window_m": (float(h["WindowStart"]), float(h["WindowLength"])),
        "reordered_in_file": bool(h["ReorderedSamples"]),
        "tilt_source": tilt_source,
        # kept for diagnosis, not published (module docstring)
        "rotator_pan_deg": float(h["SonarPan"]),
        "rotator_roll_deg": float(h["SonarRoll"]),
        "sonar_xyz_external": (float(h["SonarX"]), float(h["SonarY"]), float(h["SonarZ"])),
        "vehicle_time_s": float(h["VehicleTime"]),
        "pressure_psi": float(h["Pressure"]),
    }
    return SonarRecord(
        stamp_ns=int(h["FrameTime"]) * 1000,
        seq=int(h["FrameIndex"]),
        image=samples[:, ::-1],  # SDK beam 0 is starboard-most: column 0 becomes port-most
        scale="log_db",
        db_range=DB_RANGE,
        azimuths_rad=azimuths,
        range_min_m=window_start,
        range_max_m=window_start + window_length,
        sound_speed_mps=c,
        frequency_hz=_FREQUENCY_HZ.get((system, 1 if h["FrequencyHiLow"] else 0), float("nan")),
        horizontal_beamwidth_rad=float(np.median(np.diff(azimuths))),
        vertical_width_rad=None if telephoto else _VERTICAL_WIDTH_STANDARD_RAD,
        tilt_rad=tilt_rad,
        device=_SYSTEM_NAMES.get(system, f"ARIS (system type {system})"),
        serial=str(serial) if serial else None,
        extra=extra,
    )


def read_aris(path, with_nav: bool = True) -> Iterator[SonarRecord | NavRecord]:
    """Stream an ``.aris`` file: per frame one :class:`SonarRecord`, then its :class:`NavRecord` s.

    First a pre-scan of the frame headers (:func:`scan_aris_navigation`) decides which navigation fields
    the file carries; then one frame is in memory at a time. Per frame, after the sonar record: the
    platform record (``source='aris.platform'``: vehicle attitude, rates, depth, altitude, speed, a new
    position fix, where present) and the compass record (``'aris.compass'``, the head's attitude), each
    only where it carries something. ``with_nav=False`` yields the sonar records only. A damaged or
    truncated frame raises :class:`CorruptRecordError` / :class:`TruncatedRecordError` after every
    earlier frame has been yielded.
    """
    path = Path(path)
    nav = _FileNavigation(scan_aris_navigation(path)) if path.is_file() else None
    with path.open("rb") as stream:
        file_header = read_exact(stream, FILE_HEADER_SIZE, path, 0, "the ARIS file header")
        if file_header[:4] != ARIS_SIGNATURE:
            raise UnknownFormatError(f"{path}: not an ARIS DDF_05 file (starts {file_header[:4]!r})")
        assert nav is not None
        file_serial = struct.unpack_from("<I", file_header, 44)[0]
        offset = FILE_HEADER_SIZE
        expected_index = None
        expected_shape = None
        while True:
            block = read_exact(
                stream, FRAME_HEADER_SIZE, path, offset, "an ARIS frame header", allow_eof=True
            )
            if not block:
                return
            h = _parse_frame_header(block)
            _check_frame_header(h, path, offset, expected_index, expected_shape)
            n_samples, n_beams = h["SamplesPerBeam"], beams_of_ping_mode(h["PingMode"])
            data = read_exact(
                stream, n_samples * n_beams, path, offset + FRAME_HEADER_SIZE, "the ARIS frame samples"
            )
            if h["ReorderedSamples"]:
                samples = np.frombuffer(data, dtype=np.uint8).reshape(n_samples, n_beams)
            else:
                samples = reorder_aris_samples(data, h["PingMode"], n_samples)
            tilt = nav.tilt_rad(h)
            record = _sonar_record(h, samples, file_serial, tilt, nav.scan.tilt_source)
            yield record
            if with_nav:
                yield from nav.records(h, record.stamp_ns, tilt)
            expected_index = h["FrameIndex"] + 1
            expected_shape = (n_samples, n_beams)
            offset += FRAME_HEADER_SIZE + n_samples * n_beams
