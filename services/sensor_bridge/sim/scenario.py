"""Scenarios: what a simulated mission contains, written in YAML, validated here.

The field names of the issue are a contract (``name, seed, sonar{profile, tilt_deg, range_min_m, range_max_m},
frame_rate_hz, frames, trajectory{speed_mps, altitude_m, waypoints}, objects[{id, shape, position, ...}]``).
Positions are ``[north, east]`` metres in NED; every object's height is the height of its *top* above the
seafloor under its centre. A bad field fails at load with :class:`ScenarioError` naming the file, the field
and the value.
"""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationInfo,
    create_model,
    field_validator,
)

from .profiles import OVERRIDABLE_FIELDS, ProfileSpec, load_profile_spec
from .realism import RealismSpec

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_EPOCH = datetime(2026, 1, 1, tzinfo=timezone.utc)

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------------------------------------
# Sonar: a profile name plus overrides of any profile field
# ---------------------------------------------------------------------------------------------

_override_fields: dict[str, Any] = {
    "profile": (str, Field(description="Name of a shipped profile (profiles/*.yaml): didson, aris3000, ...")),
}
for _name in OVERRIDABLE_FIELDS:
    _f = ProfileSpec.model_fields[_name]
    _override_fields[_name] = (
        _f.annotation | None,
        Field(None, description=f"Override of the profile field: {_f.description}"),
    )
SonarSettings = create_model(
    "SonarSettings",
    __config__=ConfigDict(extra="forbid", frozen=True),
    __doc__="The sonar of a scenario: a shipped profile and overrides of any of its fields.",
    **_override_fields,
)


# ---------------------------------------------------------------------------------------------
# Trajectory, vehicle motion, seafloor
# ---------------------------------------------------------------------------------------------


class TrajectorySpec(_Model):
    """Waypoints at constant speed and altitude; turns at waypoints are arcs flown at ``yaw_rate_deg_s``."""

    speed_mps: float = Field(gt=0, le=10, description="Speed over ground (m/s).")
    altitude_m: float = Field(gt=0, le=500, description="Altitude of the body origin above the seafloor (m).")
    waypoints: list[Vec2] = Field(
        min_length=2, description="[north, east] (m); the vehicle turns at each one."
    )
    yaw_rate_deg_s: float = Field(
        10.0, gt=0, le=90, description="Yaw rate in the turns (deg/s); turn radius = speed / yaw rate."
    )

    @field_validator("waypoints")
    @classmethod
    def _distinct(cls, v: list[Vec2]) -> list[Vec2]:
        for i in range(1, len(v)):
            if abs(v[i][0] - v[i - 1][0]) + abs(v[i][1] - v[i - 1][1]) < 1e-6:
                raise ValueError(f"waypoints {i - 1} and {i} coincide")
        return v


class CameraSpec(_Model):
    """The inspection camera (services.common.camera.CameraModel) and how far one sees in this water."""

    fov_along_deg: float = Field(45.0, gt=0, lt=170, description="Field of view along the vehicle (deg).")
    fov_across_deg: float = Field(60.0, gt=0, lt=170, description="Field of view across the vehicle (deg).")
    visibility_m: float = Field(
        2.5, gt=0, description="Slant range beyond which the water's turbidity hides everything (m)."
    )

    def model(self):
        from services.common.camera import CameraModel

        return CameraModel(self.fov_along_deg, self.fov_across_deg, self.visibility_m)


class VehicleSpec(_Model):
    """Small attitude and heave perturbations (sinusoids) so that the data is not trivially level."""

    roll_amplitude_deg: float = Field(1.0, ge=0, le=30, description="Roll oscillation amplitude (deg).")
    roll_period_s: float = Field(8.0, gt=0, description="Roll oscillation period (s).")
    pitch_amplitude_deg: float = Field(0.5, ge=0, le=30, description="Pitch oscillation amplitude (deg).")
    pitch_period_s: float = Field(11.0, gt=0, description="Pitch oscillation period (s).")
    yaw_amplitude_deg: float = Field(0.3, ge=0, le=30, description="Yaw wobble about the track (deg).")
    yaw_period_s: float = Field(17.0, gt=0, description="Yaw wobble period (s).")
    heave_amplitude_m: float = Field(0.05, ge=0, description="Altitude oscillation amplitude (m).")
    heave_period_s: float = Field(13.0, gt=0, description="Altitude oscillation period (s).")
    # the limits the simulated vehicle flies mission commands within (sim/guidance.py); its speed and turn
    # rate are the survey's (trajectory.speed_mps, trajectory.yaw_rate_deg_s)
    climb_rate_mps: float = Field(0.3, gt=0, le=5, description="Fastest climb (m/s).")
    dive_rate_mps: float = Field(0.3, gt=0, le=5, description="Fastest dive (m/s).")
    min_altitude_m: float = Field(1.0, gt=0, description="Lowest altitude it flies at, whatever asked (m).")
    inspect_speed_mps: float = Field(
        0.5, gt=0, le=10, description="Speed of an inspection pattern (m/s): slower, its turns are tighter."
    )
    inspect_yaw_rate_deg_s: float = Field(
        20.0, gt=0, le=90, description="Yaw rate in an inspection pattern's turns (deg/s; slower, tighter)."
    )
    camera: CameraSpec = Field(
        default_factory=lambda: CameraSpec(), description="The downward camera of the optical inspection."
    )


class RippleSpec(_Model):
    """Sand ripples: ``height = amplitude · cos(2π/wavelength · (n cos θ + e sin θ))`` above the plane."""

    amplitude_m: float = Field(
        ge=0, le=0.15, description="Half the crest-to-trough height (m); sand ripples are a few cm."
    )
    wavelength_m: float = Field(
        ge=0.05, le=5.0, description="Crest-to-crest spacing (m); wave ripples in sand 0.1-1 m."
    )
    direction_deg: float = Field(
        0.0, description="Heading of the ripples' wave vector, across the crests, from north (deg)."
    )

    @field_validator("wavelength_m")
    @classmethod
    def _repose(cls, v: float, info: ValidationInfo) -> float:
        # steepness 2A/λ above 0.2 makes flanks steeper than π·0.2 = 0.63 (32°), sand's angle of repose
        a = info.data.get("amplitude_m")
        if a is not None and 2.0 * a > 0.2 * v + 1e-12:
            raise ValueError(
                f"ripples of amplitude {a} m over {v} m are steeper (2A/wavelength > 0.2) than sand's "
                "angle of repose"
            )
        return v


class SeafloorSpec(_Model):
    """A plane, depth = depth_m + gn·north + ge·east (m, NED z), with optional sand ripples on it.

    The realism's ``seafloor`` knobs add a random texture (sim/realism.py); the vehicle's altitude keeping
    follows the plane (sim/trajectory.py).
    """

    depth_m: float = Field(
        20.0, gt=0, description="Seafloor depth below the surface at north = east = 0 (m)."
    )
    slope: Vec2 = Field(
        (0.0, 0.0),
        description="[d depth/d north, d depth/d east] (m/m); positive deepens. Up to 0.5 per axis; "
        "survey floors are usually within 0.1 (10 %).",
    )
    ripples: RippleSpec | None = Field(
        None, description="Sand ripples {amplitude_m, wavelength_m, direction_deg}; null for none."
    )
    material: str = Field("sand", description="Material of the seafloor (see materials).")

    @field_validator("slope")
    @classmethod
    def _gentle(cls, v: Vec2) -> Vec2:
        if max(abs(v[0]), abs(v[1])) > 0.5:
            raise ValueError(
                "slope gradients above 0.5 m/m are outside what the altitude-keeping model handles"
            )
        return v


class MaterialSpec(_Model):
    """Backscatter per unit intercepted power: ``σ(i) = 10^(L/10)·cos i + 10^(S/10)·exp(-i²/2w²)``."""

    lambert_db: float = Field(description="Lambert strength L (dB).")
    specular_db: float | None = Field(None, description="Specular strength S (dB); null for none.")
    specular_width_deg: float = Field(8.0, gt=0, description="Width w of the specular lobe (deg).")
    coherent_fraction: float = Field(
        0.0, ge=0, le=1, description="Fraction of the echo that is coherent (Rician)."
    )


# ---------------------------------------------------------------------------------------------
# Objects (discriminated on `shape`)
# ---------------------------------------------------------------------------------------------


class _ObjectBase(_Model):
    id: str = Field(min_length=1, description="Unique object id (ground truth).")
    position: Vec2 = Field(description="Centre of the footprint, [north, east] (m).")
    material: str | None = Field(None, description="Material name; default depends on the shape.")


class BoxSpec(_ObjectBase):
    """A box standing on the seafloor; size = [length along yaw, width, height of the top]."""

    shape: Literal["box"] = Field(description="'box'.")
    size: Vec3 = Field(description="[length, width, height] (m); height = top above the seafloor.")
    yaw_deg: float = Field(0.0, description="Heading of the length axis from north (deg).")

    @field_validator("size")
    @classmethod
    def _positive(cls, v: Vec3) -> Vec3:
        if min(v) <= 0:
            raise ValueError("every size must be > 0")
        return v


class CylinderSpec(_ObjectBase):
    """An upright cylinder (reef block, pile)."""

    shape: Literal["cylinder"] = Field(description="'cylinder'.")
    radius_m: float = Field(gt=0, description="Radius (m).")
    height_m: float = Field(gt=0, description="Top above the seafloor (m).")


class SphereSpec(_ObjectBase):
    """A sphere resting on (partly buried in) the seafloor: a boulder."""

    shape: Literal["sphere"] = Field(description="'sphere'.")
    radius_m: float = Field(gt=0, description="Radius (m).")
    height_m: float = Field(gt=0, description="Top above the seafloor (m), at most 2 radii.")

    @field_validator("height_m")
    @classmethod
    def _fits(cls, v: float, info: ValidationInfo) -> float:
        r = info.data.get("radius_m")
        if r is not None and v > 2 * r + 1e-9:
            raise ValueError(f"exceeds the diameter {2 * r}: a sphere standing higher is a moored_sphere")
        return v


class MooredSphereSpec(_ObjectBase):
    """A moored mine: a sphere whose top is ``height_m`` above the seafloor, on a tether to the anchor."""

    shape: Literal["moored_sphere"] = Field(description="'moored_sphere'.")
    radius_m: float = Field(gt=0, description="Radius (m); the centre is one radius below the top.")
    height_m: float = Field(gt=0, description="Top above the seafloor (m), at least 2 radii.")
    tether_radius_m: float = Field(0.015, gt=0, description="Radius of the tether (m).")
    tether_material: str = Field("rope", description="Material of the tether.")

    @field_validator("height_m")
    @classmethod
    def _fits(cls, v: float, info: ValidationInfo) -> float:
        r = info.data.get("radius_m")
        if r is not None and v < 2 * r:
            raise ValueError(f"is below the diameter {2 * r}: the sphere would be buried")
        return v


class WreckSpec(_ObjectBase):
    """A hull-like wreck: the lower half of an ellipsoid under a flat deck, and a deckhouse box."""

    shape: Literal["wreck"] = Field(description="'wreck'.")
    length_m: float = Field(gt=0, description="Length over all (m).")
    beam_m: float = Field(gt=0, description="Beam at the deck (m).")
    height_m: float = Field(gt=0, description="Top of the deckhouse above the seafloor (m).")
    yaw_deg: float = Field(0.0, description="Heading of the bow from north (deg).")
    deckhouse_height_m: float = Field(
        0.0, ge=0, description="Deckhouse height above the deck (m); 0 for none."
    )
    deckhouse_length_m: float | None = Field(
        None, gt=0, description="Deckhouse length (m); default 25% of length."
    )
    deckhouse_offset_m: float = Field(
        0.0, description="Deckhouse centre aft (-) or forward (+) of midships (m)."
    )

    @field_validator("deckhouse_height_m")
    @classmethod
    def _fits(cls, v: float, info: ValidationInfo) -> float:
        h = info.data.get("height_m")
        if h is not None and v >= h:
            raise ValueError(f"must be below height_m {h} (the deck must stand out of the seafloor)")
        return v


ObjectSpec = Annotated[
    BoxSpec | CylinderSpec | SphereSpec | MooredSphereSpec | WreckSpec, Field(discriminator="shape")
]


class ClutterSpec(_Model):
    """Low clutter: small stones scattered over a rectangle (ids ``clutter-000`` ...)."""

    count: int = Field(ge=0, le=5000, description="Number of clutter objects.")
    region: tuple[Vec2, Vec2] = Field(description="[[north_min, east_min], [north_max, east_max]] (m).")
    min_height_m: float = Field(0.02, gt=0, description="Smallest top height above the seafloor (m).")
    max_height_m: float = Field(0.08, gt=0, description="Largest top height above the seafloor (m).")
    material: str = Field("rock", description="Material of the stones.")
    seed: int | None = Field(None, description="Layout seed; default: the scenario seed.")

    @field_validator("max_height_m")
    @classmethod
    def _order(cls, v: float, info: ValidationInfo) -> float:
        lo = info.data.get("min_height_m")
        if lo is not None and v < lo:
            raise ValueError(f"must be >= min_height_m {lo}")
        return v

    @field_validator("region")
    @classmethod
    def _box(cls, v: tuple[Vec2, Vec2]) -> tuple[Vec2, Vec2]:
        (n0, e0), (n1, e1) = v
        if n1 <= n0 or e1 <= e0:
            raise ValueError("must be [[north_min, east_min], [north_max, east_max]] with max > min")
        return v


# ---------------------------------------------------------------------------------------------
# Navigation sensors
# ---------------------------------------------------------------------------------------------


class DvlSpec(_Model):
    """A 4-beam Janus DVL (body-aligned) giving body velocity over the bottom and beam slant ranges."""

    rate_hz: float = Field(5.0, gt=0, le=50, description="Sample rate (Hz).")
    offset_s: float = Field(0.013, ge=0, description="Time of the first sample after mission start (s).")
    velocity_sigma_mps: float = Field(0.01, ge=0, description="White noise on each velocity axis (m/s).")
    velocity_bias_mps: Vec3 = Field((0.0, 0.0, 0.0), description="Constant bias of the velocity (body, m/s).")
    range_sigma_m: float = Field(0.02, ge=0, description="Noise on each beam range (m).")
    max_range_m: float = Field(90.0, gt=0, description="Beyond this slant range a beam loses the bottom (m).")
    beam_angle_deg: float = Field(30.0, gt=0, lt=60, description="Beam angle from the body z axis (deg).")
    beam_azimuths_deg: tuple[float, float, float, float] = Field(
        (45.0, 135.0, 225.0, 315.0), description="Beam azimuths from the body x axis (deg)."
    )
    lever_arm_m: Vec3 = Field((0.0, 0.0, 0.0), description="DVL position in the body frame (m).")
    dropout_windows_s: list[Vec2] = Field(
        default_factory=list, description="[[start, end], ...] (s from mission start) without bottom lock."
    )
    dropout_rate_hz: float = Field(0.0, ge=0, description="Rate of random bottom-lock losses (1/s).")
    dropout_duration_s: float = Field(2.0, gt=0, description="Mean duration of a random loss (s).")


class AttitudeSpec(_Model):
    """An MRU: roll, pitch, yaw and body rates with white noise and a constant rate bias."""

    rate_hz: float = Field(25.0, gt=0, le=200, description="Sample rate (Hz).")
    offset_s: float = Field(0.0, ge=0, description="Time of the first sample after mission start (s).")
    roll_pitch_sigma_deg: float = Field(0.05, ge=0, description="Noise on roll and pitch (deg).")
    yaw_sigma_deg: float = Field(0.2, ge=0, description="Noise on yaw (deg).")
    rate_sigma_dps: float = Field(0.05, ge=0, description="Noise on each body rate (deg/s).")
    rate_bias_dps: Vec3 = Field((0.0, 0.0, 0.0), description="Constant body-rate bias (deg/s).")
    provide_rates: bool = Field(True, description="Whether the samples carry body rates.")


class AltimeterSpec(_Model):
    """A downward echosounder along the body z axis (its range is the altitude for a level vehicle)."""

    rate_hz: float = Field(4.0, gt=0, le=50, description="Sample rate (Hz).")
    offset_s: float = Field(0.031, ge=0, description="Time of the first sample after mission start (s).")
    sigma_m: float = Field(0.02, ge=0, description="Range noise (m).")
    max_range_m: float = Field(100.0, gt=0, description="Beyond this no sample is produced (m).")


class DepthSpec(_Model):
    """A pressure depth sensor at the body origin."""

    rate_hz: float = Field(5.0, gt=0, le=50, description="Sample rate (Hz).")
    offset_s: float = Field(0.047, ge=0, description="Time of the first sample after mission start (s).")
    sigma_m: float = Field(0.02, ge=0, description="Depth noise (m).")
    bias_m: float = Field(0.0, description="Constant depth bias (m).")


class GnssSpec(_Model):
    """One GNSS fix at the surface, taken before the dive (navsensors.simulate_position_fixes).

    The simulated mission starts submerged, on its trajectory; the descent is not modelled. The fix is of
    the horizontal position where the mission starts (the vehicle sat at the surface above it before it
    dived straight down), stamped at mission start and in the vehicle's hands then (delivered at its
    stamp). It is published only where the realism lets position sensors speak
    (``navigation.position_fixes``, off in ``ideal``)."""

    enabled: bool = Field(True, description="The vehicle takes a GNSS fix at the surface before the dive.")
    sigma_m: float = Field(
        2.5,
        gt=0,
        le=100,
        description="1-σ of each horizontal axis (m). 2.5: the metre-level open-sky error of an "
        "uncorrected single-frequency consumer receiver (no SBAS, RTK or PPP); an assumption of its class, "
        "not a data sheet.",
    )


class UsblSpec(_Model):
    """USBL fixes from a transceiver on a ship or buoy (navsensors.simulate_position_fixes).

    σ of each horizontal axis is ``sigma_floor_m + sigma_slant_fraction · r``, ``r`` the slant range from
    the transceiver to the vehicle. Each fix is stamped when the vehicle was there (the transponder's
    reply) and reaches the vehicle ``2 r / sound_speed_mps + latency_s`` later: the reply's way up, the
    fix's way back down over the acoustic link, and the topside's processing and the modem's message."""

    interval_s: float | None = Field(
        None, gt=0, le=3600, description="One fix every this many seconds (s); None: no USBL (default)."
    )
    first_s: float | None = Field(
        None, ge=0, description="Time of the first fix after mission start (s); None: one interval in."
    )
    sigma_floor_m: float = Field(
        0.25,
        gt=0,
        le=100,
        description="The part of σ that does not grow with range (m): the topside's own position (a "
        "differential GNSS on the ship) and the transceiver's alignment. 0.25: decimetres, the class of "
        "a ship with DGNSS; an assumption.",
    )
    sigma_slant_fraction: float = Field(
        0.005,
        ge=0,
        le=0.2,
        description="The part of σ that grows with slant range (fraction of it). 0.005 (0.5 %): a "
        "calibrated survey-class USBL on a vessel, between the compact portable systems (percent of slant "
        "range) and the high-end deep-water ones (tenths of a percent); the order of the class, not a data "
        "sheet.",
    )
    transceiver_ne_m: Vec2 = Field(
        (0.0, 0.0), description="The transceiver's [north, east] (m, the scenario's NED; a ship on station)."
    )
    transceiver_depth_m: float = Field(
        2.0, ge=0, le=100, description="Depth of the transceiver below the surface (m; a pole or hull mount)."
    )
    sound_speed_mps: float = Field(1500.0, gt=1300, lt=1700, description="Sound speed of the acoustic paths.")
    latency_s: float = Field(
        1.0,
        ge=0,
        le=60,
        description="Processing and telemetry latency on top of the acoustic travel (s): the topside "
        "computes the fix and the modem sends it down as a message. 1 s: an assumption.",
    )


class NavigationSpec(_Model):
    """Noise, rates and dropouts of the navigation sensors."""

    dvl: DvlSpec = Field(default_factory=DvlSpec, description="Doppler velocity log.")
    attitude: AttitudeSpec = Field(default_factory=AttitudeSpec, description="Motion reference unit.")
    altimeter: AltimeterSpec = Field(default_factory=AltimeterSpec, description="Altimeter.")
    depth: DepthSpec = Field(default_factory=DepthSpec, description="Depth sensor.")
    gnss: GnssSpec = Field(default_factory=GnssSpec, description="GNSS fix at the surface before the dive.")
    usbl: UsblSpec = Field(default_factory=UsblSpec, description="USBL fixes (off unless interval_s).")


class GeoOriginSpec(_Model):
    """WGS 84 position of the scenario's NED (0, 0) at the surface: where its fixes are placed on Earth."""

    lat_deg: float = Field(43.36, ge=-89, le=89, description="Latitude (deg, north positive).")
    lon_deg: float = Field(-8.41, ge=-180, le=180, description="Longitude (deg, east positive).")


# ---------------------------------------------------------------------------------------------
# The scenario
# ---------------------------------------------------------------------------------------------


class Scenario(_Model):
    """A whole simulated mission."""

    name: str = Field(min_length=1, description="Scenario name.")
    description: str = Field("", description="Free text: what the scenario reproduces.")
    seed: int = Field(0, ge=0, description="Seed of every random draw (speckle, noise, clutter layout).")
    start_utc: datetime = Field(DEFAULT_EPOCH, description="Mission start (UTC); stamps count from here.")
    sonar: SonarSettings = Field(description="Sonar profile and overrides.")  # type: ignore[valid-type]
    frame_rate_hz: float | None = Field(
        None, gt=0, le=200, description="Ping rate (Hz); default the profile's."
    )
    sonar_offset_s: float = Field(0.1, ge=0, description="Time of the first ping after mission start (s).")
    frames: int = Field(gt=0, le=100000, description="Number of pings.")
    trajectory: TrajectorySpec = Field(description="Path, speed and altitude.")
    seafloor: SeafloorSpec = Field(default_factory=SeafloorSpec, description="Seafloor plane.")
    objects: list[ObjectSpec] = Field(default_factory=list, description="Objects on or above the seafloor.")
    clutter: ClutterSpec | None = Field(None, description="Low clutter scattered over a region.")
    vehicle: VehicleSpec = Field(default_factory=VehicleSpec, description="Attitude perturbations.")
    navigation: NavigationSpec = Field(default_factory=NavigationSpec, description="Navigation sensors.")
    origin: GeoOriginSpec = Field(
        default_factory=GeoOriginSpec,
        description="WGS 84 of the NED (0, 0): lat_deg, lon_deg (default 43.36 N, 8.41 W: off A Coruña, "
        "an arbitrary coastal place; only the position fixes use it).",
    )
    materials: dict[str, MaterialSpec] = Field(
        default_factory=dict, description="Extra or overriding materials by name."
    )
    realism: RealismSpec = Field(
        default_factory=RealismSpec,
        description="How far the world departs from the ideal one: ideal | realistic | harsh, or "
        "{preset: ..., imaging: {...}, seafloor: {...}, navigation: {...}, calibration: {...}} "
        "(sim/realism.py). Default realistic.",
    )
    _source: str | None = PrivateAttr(None)

    @field_validator("start_utc")
    @classmethod
    def _utc(cls, v: datetime) -> datetime:
        return v.replace(tzinfo=timezone.utc) if v.tzinfo is None else v.astimezone(timezone.utc)

    @field_validator("objects")
    @classmethod
    def _unique_ids(cls, v: list) -> list:
        seen: set[str] = set()
        for obj in v:
            if obj.id in seen:
                raise ValueError(f"object id {obj.id!r} appears twice")
            seen.add(obj.id)
        return v

    @property
    def start_ns(self) -> int:
        """Mission start as UTC nanoseconds since 1970."""
        return int(round(self.start_utc.timestamp())) * 1_000_000_000 + self.start_utc.microsecond * 1000

    def profile_spec(self) -> ProfileSpec:
        """The sonar profile with this scenario's overrides (and frame rate) applied."""
        overrides = self.sonar.model_dump(exclude={"profile"}, exclude_none=True)
        if self.frame_rate_hz is not None:
            overrides["frame_rate_hz"] = self.frame_rate_hz
        return load_profile_spec(self.sonar.profile, overrides, source=self._source)
