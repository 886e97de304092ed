"""Navigation messages: raw sensors (DVL, attitude, altitude, depth) and the fused :class:`NavState`.

:class:`DvlVelocity` follows ``marine_acoustic_msgs/Dvl``: velocity and its covariance, beam unit
vectors, beam ranges (slant, per beam) and their validity, sound speed, number of good beams.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from .base import Message, NdArray


class DvlVelocity(Message):
    """Bottom-track velocity of a DVL; without bottom lock ``velocity_mps`` is zeros."""

    SCHEMA = "flsight.nav.DvlVelocity"
    FRAME_ID = "dvl"

    velocity_mps: NdArray("f8", shape=(3,)) = Field(
        description="Velocity over the bottom (m/s) in velocity_frame."
    )
    velocity_frame: Literal["body", "instrument", "earth"] = Field(
        description="Frame of velocity_mps: vehicle body (FRD), DVL instrument, or earth (NED)."
    )
    velocity_covariance: NdArray("f8", shape=(3, 3)) = Field(
        description="Covariance of velocity_mps (m²/s²)."
    )
    bottom_lock: bool = Field(description="True when the bottom-track velocity is valid.")
    num_good_beams: int = Field(ge=0, le=8, description="Beams that contributed to the solution.")
    beam_ranges_m: NdArray("f8", ndim=1, finite=False) = Field(
        description="Slant range to the bottom along each beam (m); NaN where the beam has no lock."
    )
    beam_unit_vectors: NdArray("f8", shape=(None, 3)) = Field(
        description="Unit vector of each beam in the frame of frame_id (instrument or body)."
    )
    sound_speed_mps: float = Field(gt=1300, lt=1700, description="Sound speed used (m/s).")
    roll_rad: float | None = Field(None, description="The DVL's own attitude sensor, if any (rad).")
    pitch_rad: float | None = Field(None, description="The DVL's own attitude sensor, if any (rad).")
    yaw_rad: float | None = Field(None, description="The DVL's own heading, if any (rad).")

    @model_validator(mode="after")
    def _beams(self) -> DvlVelocity:
        if self.beam_ranges_m.shape[0] != self.beam_unit_vectors.shape[0]:
            raise ValueError("beam_ranges_m and beam_unit_vectors disagree on the number of beams")
        return self


class Attitude(Message):
    """Attitude of the vehicle body from the MRU/AHRS, ZYX Euler angles, and body rates where measured."""

    SCHEMA = "flsight.nav.Attitude"

    roll_rad: float = Field(ge=-3.1416, le=3.1416, description="Roll φ (rad), starboard down positive.")
    pitch_rad: float = Field(ge=-1.5708, le=1.5708, description="Pitch θ (rad), nose up positive.")
    yaw_rad: float = Field(ge=-6.2832, le=6.2832, description="Yaw ψ (rad) from north, clockwise positive.")
    rates_body_radps: NdArray("f8", shape=(3,)) | None = Field(
        None, description="Body angular velocity ω = [p, q, r] (rad/s, FRD) if the MRU measures it."
    )
    sigma_rad: NdArray("f8", shape=(3,)) | None = Field(None, description="1-σ of roll, pitch, yaw (rad).")


class Altitude(Message):
    """Height of the vehicle body origin above the seafloor."""

    SCHEMA = "flsight.nav.Altitude"

    altitude_m: float = Field(ge=0, le=1000, description="Altitude above the seafloor (m).")
    sensor: Literal["altimeter", "dvl"] = Field(description="Instrument that measured it.")
    sigma_m: float = Field(0.0, ge=0, description="1-σ (m).")


class Depth(Message):
    """Depth of the vehicle body origin below the surface (pressure sensor)."""

    SCHEMA = "flsight.nav.Depth"

    depth_m: float = Field(ge=-10, le=11000, description="Depth below the surface (m, positive down).")
    sigma_m: float = Field(0.0, ge=0, description="1-σ (m).")


class PositionFix(Message):
    """A geodetic position of the vehicle body origin: GNSS at the surface, USBL/LBL, or the navigation a
    recording carries (an ARIS file's Latitude/Longitude). WGS 84; navigation takes its first valid fix
    as the geodetic origin of its local NED frame."""

    SCHEMA = "flsight.nav.PositionFix"
    FRAME_ID = "wgs84"

    latitude_deg: float = Field(ge=-90, le=90, description="Latitude (deg, WGS 84, north positive).")
    longitude_deg: float = Field(ge=-180, le=180, description="Longitude (deg, WGS 84, east positive).")
    horizontal_sigma_m: float = Field(gt=0, le=100_000, description="1-σ of each horizontal axis (m).")
    sensor: Literal["gnss", "usbl", "lbl", "ins", "recording"] = Field(
        description="What fixed the position; 'recording': a file's own navigation, origin unknown."
    )


class GroundVelocity(Message):
    """Velocity over the ground from something other than a DVL's bottom track: an INS, a speed log, or
    the navigation a recording carries (an ARIS file's Velocity along its Heading). It has no beams, so
    it gives no altitude; navigation dead-reckons with it where no DVL speaks."""

    SCHEMA = "flsight.nav.GroundVelocity"

    velocity_mps: NdArray("f8", shape=(3,)) = Field(
        description="Velocity over ground (m/s) in velocity_frame."
    )
    velocity_frame: Literal["body", "earth"] = Field(
        description="Frame of velocity_mps: vehicle body (FRD) or earth (NED)."
    )
    velocity_covariance: NdArray("f8", shape=(3, 3)) = Field(
        description="Covariance of velocity_mps (m²/s²)."
    )
    sensor: Literal["ins", "speed_log", "recording"] = Field(
        description="What measured it; 'recording': a file's own navigation, instrument unknown."
    )


class NavState(Message):
    """Navigation at the exact stamp of one sonar ping (``header.stamp_ns`` = the ping's stamp).

    When ``valid`` is False the numbers are the best available but must not be used for georeferencing;
    ``invalid_reason`` says why. Never a silently stale state.
    """

    SCHEMA = "flsight.nav.NavState"
    FRAME_ID = "world"

    ping_seq: int | None = Field(
        ge=0,
        description="seq of the sonar frame this state belongs to; None for a track state published "
        "at a DVL sample (navigation.publish_on_dvl), which belongs to no ping.",
    )
    valid: bool = Field(description="False when no navigation brackets the ping within tolerance.")
    invalid_reason: str | None = Field(None, description="Why the state is invalid (None when valid).")
    extrapolated: bool = Field(description="True when the state was extrapolated past the last sample.")
    position_ned_m: NdArray("f8", shape=(3,)) = Field(description="Body origin in the world frame (NED, m).")
    position_covariance: NdArray("f8", shape=(3, 3)) = Field(description="Covariance of the position (m²).")
    roll_rad: float = Field(description="Roll φ (rad).")
    pitch_rad: float = Field(description="Pitch θ (rad).")
    yaw_rad: float = Field(description="Yaw ψ (rad), in [-π, π).")
    omega_body_radps: NdArray("f8", shape=(3,)) = Field(description="Body angular velocity ω (rad/s, FRD).")
    rates_source: Literal["mru", "differentiated", "none"] = Field(description="Where ω comes from.")
    velocity_body_mps: NdArray("f8", shape=(3,)) = Field(
        description="Velocity over ground in the body frame (m/s)."
    )
    velocity_valid: bool = Field(
        description="False once the DVL has had no lock for longer than the hold time."
    )
    velocity_covariance: NdArray("f8", shape=(3, 3)) = Field(description="Covariance of the body velocity.")
    altitude_m: float | None = Field(
        None, ge=0, description="Body origin above the seafloor (m), None if unknown."
    )
    altitude_source: Literal["dvl", "altimeter", "none"] = Field(
        description="Which instrument gave the altitude."
    )
    depth_m: float | None = Field(None, description="Depth below the surface (m), None if unknown.")
    bottom_lock: bool = Field(description="DVL bottom lock at the ping.")
    distance_travelled_m: float = Field(ge=0, description="Path length dead-reckoned since start (m).")
    origin_lat_deg: float | None = Field(
        None,
        ge=-90,
        le=90,
        description="Latitude (deg, WGS 84) of the world frame's (0, 0): declared in the settings or set by "
        "navigation's first accepted position fix; None until one is known (the frame is then local only). "
        "Last fields, optional: a payload written before they existed decodes with None.",
    )
    origin_lon_deg: float | None = Field(
        None, ge=-180, le=180, description="Longitude (deg, WGS 84) of the origin, with origin_lat_deg."
    )
    # Added after the origin fields, optional and last for the same reason: older payloads decode.
    lat_deg: float | None = Field(
        None, ge=-90, le=90, description="Latitude (deg, WGS 84) of the body origin; None without an origin."
    )
    lon_deg: float | None = Field(
        None, ge=-180, le=180, description="Longitude (deg, WGS 84) of the body origin, with lat_deg."
    )
    coast_sigma_m: float = Field(
        0.0,
        ge=0,
        description="1-σ (m, horizontal) of the position error accrued since velocity over ground was last "
        "measured (coasting on a held velocity); 0 while it is measured. It is the part of "
        "position_covariance that pings before the gap do not share: a consumer that places this ping "
        "against earlier ones (the map) limits on it, not on the absolute σ, which a heading bias grows "
        "with the distance from the start while the map stays locally consistent.",
    )
    altitude_sigma_m: float | None = Field(
        None, ge=0, description="1-σ of altitude_m (m); None when altitude_m is None or its σ is unknown."
    )
    seafloor_depth_m: float | None = Field(
        None,
        description="Depth (m) of navigation's tracked local seafloor plane under the body origin; None "
        "when no plane is tracked.",
    )
    seafloor_gradient: NdArray("f8", shape=(2,)) | None = Field(
        None,
        description="Gradient of the seafloor plane's depth (d depth/d north, d depth/d east; "
        "dimensionless), with seafloor_depth_m.",
    )
    seafloor_sigma_m: float | None = Field(
        None, ge=0, description="1-σ of seafloor_depth_m at the body origin (m), with seafloor_depth_m."
    )
