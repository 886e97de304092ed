"""The time-ordered events a simulation emits (plain dataclasses; the bus shell turns them into messages).

Every event has ``stamp_ns``: UTC nanoseconds since 1970 at the time of measurement, read off the
sensor's own clock (the sonar's clock is the reference; a navigation sensor's may run a constant offset
ahead of it, sim/realism.py). A navigation sample also has ``delivered_ns``: when it reaches the vehicle's
computer, on the reference clock (measurement + latency; None: at its stamp). Frames: world NED, body FRD,
angles in radians (ZYX: roll φ, pitch θ, yaw ψ), SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TruePose:
    """The vehicle's true state at ``stamp_ns`` (ground truth; emitted at every ping, just before it).

    position_ned (3,) m of the body origin; roll/pitch/yaw rad; velocity_body (3,) m/s FRD;
    omega_body (3,) rad/s FRD (body rates); altitude_m: vertical height of the body origin above the
    seafloor; velocity_ned (3,) m/s; euler_rates (3,) rad/s ``[φ̇, θ̇, ψ̇]``.
    """

    stamp_ns: int
    position_ned: np.ndarray
    roll: float
    pitch: float
    yaw: float
    velocity_body: np.ndarray
    omega_body: np.ndarray
    altitude_m: float
    velocity_ned: np.ndarray
    euler_rates: np.ndarray

    @property
    def depth_m(self) -> float:
        """Depth of the body origin below the surface (m) = NED z."""
        return float(self.position_ned[2])


@dataclass(frozen=True)
class SonarPing:
    """One sonar frame: ``image`` ``(n_ranges, n_beams)`` (row 0 = nearest range, column 0 = port-most
    beam), ping sequence number ``seq`` and the vehicle's true pose at the ping.

    ``scale``: ``"linear"`` (float32 linear amplitude) or ``"log_db"`` (uint8 codes 0..255 spanning
    ``0..db_range`` dB, as the instrument stores them; ``services.common.amplitude.to_linear_amplitude``)."""

    stamp_ns: int
    seq: int
    image: np.ndarray
    true_pose: TruePose
    scale: str = "linear"
    db_range: float | None = None

    def amplitude(self) -> np.ndarray:
        """The image as linear amplitude, what the detector and the mapper work on, whatever the scale it is
        stored in (the same conversion the services apply to a frame: ``to_linear_amplitude``)."""
        if self.scale == "linear":
            return self.image
        from services.common.amplitude import to_linear_amplitude

        return to_linear_amplitude(self.image, self.scale, self.db_range)


@dataclass(frozen=True)
class DvlSample:
    """DVL bottom-track sample in the DVL frame (= body frame FRD, the DVL is mounted aligned).

    velocity_body_mps (3,) m/s over the seafloor at the DVL (NaN when ``bottom_lock`` is False: no
    measurement); beam_ranges_m (4,) slant ranges along the beams (NaN when no lock);
    beam_directions_body (4, 3) unit vectors FRD; velocity_sigma_mps: 1-σ noise per axis (m/s).
    """

    stamp_ns: int
    seq: int
    velocity_body_mps: np.ndarray
    bottom_lock: bool
    beam_ranges_m: np.ndarray
    beam_directions_body: np.ndarray
    velocity_sigma_mps: float
    delivered_ns: int | None = None  # reference-clock UTC ns of delivery (None: stamp_ns)


@dataclass(frozen=True)
class AttitudeSample:
    """MRU sample: roll, pitch, yaw (rad), body rates (3,) rad/s FRD or None, 1-σ noises.

    sigma_rad (3,) for ``[roll, pitch, yaw]``; rate_sigma_radps per body rate.
    """

    stamp_ns: int
    seq: int
    roll: float
    pitch: float
    yaw: float
    rates_body_radps: np.ndarray | None
    sigma_rad: np.ndarray
    rate_sigma_radps: float
    delivered_ns: int | None = None  # reference-clock UTC ns of delivery (None: stamp_ns)


@dataclass(frozen=True)
class AltimeterSample:
    """Altimeter: range (m) along the body z axis to the first echo (the altitude for a level vehicle)."""

    stamp_ns: int
    seq: int
    altitude_m: float
    sigma_m: float
    delivered_ns: int | None = None  # reference-clock UTC ns of delivery (None: stamp_ns)


@dataclass(frozen=True)
class DepthSample:
    """Pressure depth of the body origin below the surface (m, NED z)."""

    stamp_ns: int
    seq: int
    depth_m: float
    sigma_m: float
    delivered_ns: int | None = None  # reference-clock UTC ns of delivery (None: stamp_ns)


@dataclass(frozen=True)
class PositionFixSample:
    """A geodetic fix of the body origin (WGS 84 deg) with the 1-σ of each horizontal axis (m); sensor
    'gnss' or 'usbl'. ``stamp_ns``: when the vehicle was there; ``delivered_ns``: when the fix reached it."""

    stamp_ns: int
    seq: int
    latitude_deg: float
    longitude_deg: float
    horizontal_sigma_m: float
    sensor: str
    delivered_ns: int | None = None  # reference-clock UTC ns of delivery (None: stamp_ns)


Event = TruePose | SonarPing | DvlSample | AttitudeSample | AltimeterSample | DepthSample | PositionFixSample

# Order of events that share a stamp: ground truth first, navigation next, the ping last.
EVENT_ORDER = {
    TruePose: 0,
    AttitudeSample: 1,
    DvlSample: 2,
    DepthSample: 3,
    AltimeterSample: 4,
    PositionFixSample: 5,
    SonarPing: 6,
}
