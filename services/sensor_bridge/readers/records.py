"""What the readers produce: one small dataclass per kind of measurement, numpy arrays, SI units, radians.

These are the functional core's types; the sensor-bridge shell converts them to bus messages. Frames and
conventions are those of ``DESIGN.md`` ("Conventions"): azimuth positive to starboard, tilt positive down,
ZYX attitude (roll φ, pitch θ nose-up positive, yaw ψ), world NED, body FRD.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import RecordValueError

__all__ = ["SonarRecord", "NavRecord", "DvlRecord", "SampleScale", "DvlFrame"]

SampleScale = Literal["log_db", "linear", "vendor_gain"]
DvlFrame = Literal["instrument", "earth", "ship", "beam"]


@dataclass(frozen=True, eq=False)
class SonarRecord:
    """One FLS ping/frame as a polar image.

    ``stamp_ns``: time of the ping, UTC nanoseconds since 1970 (or a documented relative clock where the
    file has no absolute time; see each reader). ``seq``: the instrument's own frame/ping counter.
    ``image``: ``(n_ranges, n_beams)``, row 0 the nearest range, column 0 the port-most beam; dtype as
    stored (uint8 or uint16), a view on the file bytes where possible. Row ``i`` is centred on
    ``range_of_row(i, range_min_m, range_max_m, n_ranges)`` (``services.common.geometry``).
    ``scale``: ``'log_db'`` (log-compressed, ``db_range`` dB over the full code range), ``'linear'``
    (amplitude) or ``'vendor_gain'`` (vendor-processed intensity with gain applied, scale unknown).
    ``azimuths_rad``: ``(n_beams,)`` beam centre azimuths in the sonar frame, strictly increasing
    (positive to starboard). ``range_min_m``/``range_max_m``: the range window (m).
    ``horizontal_beamwidth_rad``/``vertical_width_rad``: one beam's width across / the fan's vertical
    aperture ``s`` (rad), ``None`` if unknown. ``tilt_rad``: boresight depression below the vehicle's
    horizontal as reported by the instrument (positive down), ``None`` if not reported.
    ``extra``: vendor fields kept for diagnosis (documented per reader).
    """

    stamp_ns: int
    seq: int
    image: np.ndarray
    scale: SampleScale
    db_range: float | None
    azimuths_rad: np.ndarray
    range_min_m: float
    range_max_m: float
    sound_speed_mps: float
    frequency_hz: float
    horizontal_beamwidth_rad: float | None
    vertical_width_rad: float | None
    tilt_rad: float | None
    device: str
    serial: str | None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.image.ndim != 2:
            raise RecordValueError(f"SonarRecord.image must be 2-D (ranges x beams), got {self.image.shape}")
        if self.azimuths_rad.shape != (self.image.shape[1],):
            raise RecordValueError(
                f"SonarRecord.azimuths_rad has shape {self.azimuths_rad.shape}, "
                f"expected ({self.image.shape[1]},) for an image of {self.image.shape}"
            )
        if self.image.shape[1] > 1 and not np.all(np.diff(self.azimuths_rad) > 0):
            raise RecordValueError("SonarRecord.azimuths_rad must be strictly increasing (port to starboard)")
        if not (np.isfinite(self.range_min_m) and np.isfinite(self.range_max_m)):
            raise RecordValueError("SonarRecord range window must be finite")
        if not self.range_max_m > self.range_min_m >= 0.0:
            raise RecordValueError(
                f"SonarRecord range window [{self.range_min_m}, {self.range_max_m}] m is not 0 <= min < max"
            )
        if self.scale not in ("log_db", "linear", "vendor_gain"):
            raise RecordValueError(f"SonarRecord.scale {self.scale!r} is not log_db, linear or vendor_gain")

    @property
    def n_ranges(self) -> int:
        return int(self.image.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.image.shape[1])


@dataclass(frozen=True, eq=False)
class NavRecord:
    """Attitude / depth / altitude (and what else the instrument carries) reported at ``stamp_ns`` (UTC ns).

    ``roll``, ``pitch``, ``yaw``: rad, ZYX convention of ``DESIGN.md`` as far as the instrument's own
    convention maps onto it (each reader says how); ``depth_m``: below the surface (m, positive down);
    ``altitude_m``: above the seafloor (m). Any field is ``None`` when the instrument did not provide a
    valid value. ``source``: which instrument/field group produced it, e.g. ``'aris.compass'``.

    Optional, ``None`` where the instrument has none:

    * ``attitude_frame``: whose attitude ``roll``/``pitch``/``yaw`` are: ``'body'``, the vehicle's, or
      ``'sonar'``, the sonar head's own (a compass in the head, so its tilt on the vehicle is included).
    * ``body_attitude``: ``(roll, pitch, yaw)`` rad of the vehicle body the reader derived from a
      ``'sonar'`` attitude (the head's attitude with the frame's mount removed) where it stands in for
      the vehicle's; ``None`` where the vehicle's attitude comes from elsewhere. A bridge publishes a
      record's attitude as the vehicle's only when ``attitude_frame == 'body'`` or ``body_attitude`` is set.
    * ``rates_body_radps``: body angular velocity ``[p, q, r]`` (rad/s, FRD).
    * ``speed_mps`` / ``course_rad``: horizontal speed over the ground (m/s) and the direction it points
      (rad from north, clockwise), e.g. a vehicle's speed along its heading.
    * ``latitude_deg`` / ``longitude_deg`` (WGS 84) with ``position_stamp_ns``: a position fix and the
      time it was taken (UTC ns; it may precede ``stamp_ns``). Set only on the record where a new fix
      appears, so a fix repeated by the instrument is reported once.
    """

    stamp_ns: int
    roll: float | None
    pitch: float | None
    yaw: float | None
    depth_m: float | None
    altitude_m: float | None
    source: str
    attitude_frame: Literal["body", "sonar"] = "body"
    body_attitude: tuple[float, float, float] | None = None
    rates_body_radps: tuple[float, float, float] | None = None
    speed_mps: float | None = None
    course_rad: float | None = None
    latitude_deg: float | None = None
    longitude_deg: float | None = None
    position_stamp_ns: int | None = None

    def vehicle_attitude(self) -> tuple[float, float, float] | None:
        """``(roll, pitch, yaw)`` of the vehicle body this record gives (rad), or ``None``."""
        if self.attitude_frame == "body":
            if None in (self.roll, self.pitch, self.yaw):
                return None
            return (float(self.roll), float(self.pitch), float(self.yaw))  # type: ignore[arg-type]
        return self.body_attitude


@dataclass(frozen=True, eq=False)
class DvlRecord:
    """One DVL ensemble's bottom track.

    ``velocity_mps`` (3,): the *vehicle's* velocity over the ground (m/s) in ``frame``, NaN when there
    is no bottom lock or in beam coordinates. Axis order by frame: ``'earth'`` → NED (north, east,
    down); ``'ship'`` → FRD (forward, starboard, down); ``'instrument'`` → the instrument's own X, Y, Z
    (mounting-dependent, not converted). ``beam_velocities_mps`` (4,): along-beam
    velocities (m/s) exactly as the instrument reports them (RDI: the bottom's motion relative to the
    transducer) when ``frame == 'beam'``, else ``None``. ``bottom_lock``: the velocity is valid.
    ``beam_ranges_m`` (4,): slant range to the bottom along each beam (m, NaN where not detected).
    ``heading``, ``pitch``, ``roll``: rad as the instrument reports them. ``sound_speed_mps`` (m/s),
    ``depth_m`` (transducer depth, m), ``temperature_c`` (°C). ``beam_angle_rad``: beam angle from the
    vertical (e.g. 30° Janus); ``convex``: convex (True) or concave transducer; ``n_beams``: beam count.
    """

    stamp_ns: int
    seq: int
    velocity_mps: np.ndarray
    frame: DvlFrame
    bottom_lock: bool
    beam_ranges_m: np.ndarray
    beam_velocities_mps: np.ndarray | None
    heading: float
    pitch: float
    roll: float
    sound_speed_mps: float
    depth_m: float
    temperature_c: float
    beam_angle_rad: float | None
    convex: bool
    n_beams: int
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.velocity_mps.shape != (3,):
            raise RecordValueError(
                f"DvlRecord.velocity_mps must have shape (3,), got {self.velocity_mps.shape}"
            )
        if self.frame not in ("instrument", "earth", "ship", "beam"):
            raise RecordValueError(f"DvlRecord.frame {self.frame!r} is not instrument, earth, ship or beam")
        if self.bottom_lock and not np.all(np.isfinite(self.velocity_mps)) and self.frame != "beam":
            raise RecordValueError("DvlRecord with bottom_lock must carry a finite velocity")
