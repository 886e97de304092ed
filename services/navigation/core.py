"""Navigation core: dead reckoning from DVL + MRU, one time-aligned :class:`NavState` per sonar ping.

A plain module over numpy and floats; it imports no transport. The service shell feeds samples
(``add_attitude``, ``add_dvl``, ``add_ground_velocity``, ``add_position_fix``, ``add_depth``,
``add_altitude``) and asks ``state_at(ping_stamp_ns)``. A state's ``invalid_reason`` is ``'no_dvl'``
while nothing navigates yet (no DVL, no GroundVelocity, no fix).

Frames and conventions are those of :mod:`services.common.geometry`: world NED, body FRD, ZYX Euler
angles, ``R_world_body = Rz(ψ)·Ry(θ)·Rx(φ)``. Times are integer UTC nanoseconds (``stamp_ns``).

What happens, per stream:

* **Attitude** (MRU, 10-100 Hz): kept in a bounded history. At a ping it is interpolated on SO(3)
  between the two bracketing samples (geodesic, so ±180° yaw wraps correctly), or extrapolated
  along the body rate for at most ``max_extrapolation_s`` (flagged); beyond that the state is
  invalid. Body rates ``ω`` come from the MRU when it gives them, else they are the local
  least-squares slope, over ``rate_window_s``, of the path ``φ_k = Σ log(R_{k-1}ᵀ R_k)`` of SO(3)
  log increments (for a constant body rate ``φ`` is exactly linear in time with slope ``ω``).
* **DVL** (1-10 Hz, or 0.3 Hz for a glider's PD0): each sample becomes a *node* of the dead-reckoning
  chain. Velocity in the instrument, body or earth frame is brought to the body origin, lever-arm
  corrected (``v_b = R_dvl·v_dvl - ω × l``); the position integrates the trapezoid of these measured
  world velocities ``R·v_b`` between nodes (paper 000 eq. 4, ``ṗ = R(φ,θ,ψ)·v_r``), and a filterpy Kalman
  filter smooths them for the published velocity (:class:`~.filters.VelocityFilter`; see there why the
  position takes the samples, not the filter's output). Without bottom
  lock it coasts on the last good body velocity (rotated by the attitude as it turns), the velocity's
  covariance growing as a random walk of ``coast_process_noise``, for at most ``dvl_dropout_hold_s``;
  then the velocity is invalid, the position stops and its covariance grows at ``max_speed_mps``.
* **Covariance**: the integrated DVL noise (:class:`~.filters.VelocityFilter`), plus what the errors it
  cannot see make of the position (:class:`~.filters.SourceErrorModel`: heading bias, random walk and
  noise, DVL scale; and lever arm, clock offset, tilt): see the settings of each. A state is ``valid``
  only while its horizontal 1-σ is within ``max_position_sigma_m`` (else
  ``invalid_reason='position_sigma'``). Slant ranges of the beams give an altitude through the full
  attitude: each beam's bottom point is placed in the dead-reckoning frame and fused into
  :class:`~.filters.SeafloorTracker`, the local seafloor plane along the track, which leaves out beams
  that lie well above it (on an object: a wreck's hull, a rock) so the altitude stays that over the
  seafloor; ``altitude_sigma_m`` says how well it is known (it grows while every beam is on an object
  and the plane is only predicted).
* **GroundVelocity** (:meth:`Navigator.add_ground_velocity`: an INS, a speed log, a recording's own
  Velocity along its Heading): a node of the same chain as a DVL sample without beams (no altitude), the
  velocity taken as the body origin's (no lever arm). A DVL's bottom track wins while it has lock
  (``dvl_priority_s``); the other fills its gaps. Its scale error (``ground_velocity_scale_sigma_percent``)
  replaces the DVL's in the error sources' model while it drives the chain.
* **Position fixes** (:meth:`Navigator.add_position_fix`: WGS 84 lat/lon and σ): the first accepted one
  sets the geodetic origin (:attr:`Navigator.origin`, a :class:`~services.common.geodesy.GeoOrigin`)
  unless ``origin_lat_deg``/``origin_lon_deg`` declare one; later ones are Schmidt-Kalman updates of the
  chain's horizontal position (gated at ``fix_gate_sigmas``; a lagged one moved along the dead reckoning).
  With no velocity source at all, :class:`~.filters.FixTrack` navigates from the fixes alone (a
  constant-velocity filter, states interpolated between fixes with a bounded covariance), until a velocity
  comes and the chain starts where the track has the vehicle.
* **Depth**/**altitude** sensors: interpolated within ``aux_tolerance_s``. An altimeter's range (to the
  first echo along its axis, seafloor or object) goes into a seafloor plane of its own, placed with the
  depth sensor, the chain's position and the attitude, so a reading on an object is left out as a DVL
  beam on one is (:meth:`Navigator.add_altitude`; the raw range where that cannot be placed).
* **A restart** (the process killed or crashed within a dive): :meth:`Navigator.snapshot` gives the
  newest node of the chain (a :class:`NavSnapshot`, for the shell to store); a new navigator's
  :meth:`Navigator.resume` puts it back at the head of the chain at the first DVL sample, so the
  position carries on across the gap as across missing DVL samples, with each position variance grown
  by ``(resume_speed_bound_mps × gap)²`` since nothing (not even the attitude) was seen in it.

Every sample is validated; a bad one is counted per reason in :attr:`Navigator.rejections` and
raised as :class:`NavInputError` for the shell to log. The core's state is untouched by it.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from schemas.errors import FlsightError
from services.common import geometry as g
from services.common.geodesy import GeoOrigin
from services.common.stamps import StampGuard, StampRejected

from .filters import FixTrack, PositionCovarianceModel, SeafloorTracker, SourceErrorModel, VelocityFilter

__all__ = [
    "NavInputError",
    "NavigatorConfig",
    "NavSnapshot",
    "NavState",
    "Navigator",
    "ResumeOutcome",
    "STREAMS",
    "VELOCITY_SOURCES",
    "horizontal_sigma_m",
]

STREAMS = ("attitude", "dvl", "velocity", "position", "depth", "altitude")
VELOCITY_SOURCES = ("dvl", "velocity", "fixes", "none")
"""What a state's velocity came from (``NavState.velocity_source``): a DVL's bottom track, a
:meth:`Navigator.add_ground_velocity` (``GroundVelocity``: INS, speed log, a recording's own), the
fixes-only track (:class:`~.filters.FixTrack`), or nothing."""
_NAN3 = (math.nan, math.nan, math.nan)
_ZERO3 = (0.0, 0.0, 0.0)


class NavInputError(FlsightError):
    """A navigation sample was rejected; the navigator dropped it and keeps running.

    ``stream``: one of :data:`STREAMS` (``velocity``: a GroundVelocity, ``position``: a PositionFix).
    ``reason``: a short key, counted in :attr:`Navigator.rejections` (``duplicate_stamp``,
    ``out_of_order``, ``clock_jump``, ``non_finite``, ``out_of_range``, ``bad_shape``, ``bad_value``,
    ``implausible_jump``, ``no_attitude``; ``behind_chain``: stamped before the dead-reckoning chain's
    newest node, which another stream already put later; ``outlier``: a fix beyond
    ``fix_gate_sigmas``). ``field``: the argument that was wrong. ``value``: the offending value.
    """

    def __init__(self, stream: str, reason: str, field: str, value=None, detail: str = "") -> None:
        self.stream, self.reason, self.field, self.value = stream, reason, field, value
        text = f"{stream} sample rejected ({reason}): field {field!r}"
        if detail:
            text += f", {detail}"
        super().__init__(text + "; the sample was dropped and navigation continues")


Vec3Cfg = tuple[float, float, float]


class NavigatorConfig(BaseModel):
    """Settings of the navigation core (degrees only here; radians inside)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dvl_rotation_deg: Vec3Cfg = Field(
        (0.0, 0.0, 0.0),
        description="Roll, pitch, yaw (deg, ZYX) of the DVL instrument frame in the body frame: "
        "v_body = R_dvl·v_instrument.",
    )
    dvl_lever_arm_m: Vec3Cfg = Field(
        (0.0, 0.0, 0.0), description="DVL transducer centre in the body frame (FRD, m) from the body origin."
    )
    dvl_beam_angle_deg: float = Field(
        30.0,
        gt=0,
        lt=80,
        description="Janus beam angle from the instrument z axis (deg), used when a "
        "sample gives beam ranges without beam directions.",
    )
    dvl_velocity_sigma_mps: float = Field(
        0.01, gt=0, description="1-σ of one DVL velocity component (m/s) when the sample gives no covariance."
    )
    velocity_process_noise: float = Field(
        5e-4,
        gt=0,
        description="White-acceleration spectral density q of the body-velocity random walk "
        "(m²/s³): larger follows manoeuvres faster, smaller smooths more.",
    )
    max_interp_gap_s: float = Field(
        0.5, gt=0, description="Two attitude samples further apart than this (s) are not interpolated across."
    )
    max_extrapolation_s: float = Field(
        0.25,
        ge=0,
        description="Attitude is extrapolated along the body rate at most this far (s) from the "
        "nearest sample; farther, the state is invalid.",
    )
    nav_tolerance_s: float = Field(
        15.0,
        gt=0,
        description="A ping later than the newest DVL sample (locked or not) by more than this "
        "(s) gets an invalid state: the DVL is silent.",
    )
    dvl_dropout_hold_s: float = Field(
        60.0,
        ge=0,
        description="Without bottom lock, dead reckoning coasts on the last good body velocity at most "
        "this long (s), its covariance growing by coast_process_noise; then velocity_valid is False, the "
        "position stops and its σ grows at max_speed_mps (so the state soon fails max_position_sigma_m). "
        "Whether a coasting state is still usable is max_position_sigma_m's to say, not this.",
    )
    coast_process_noise: float = Field(
        2e-5,
        gt=0,
        description="White-acceleration density (m²/s³) of the body velocity while coasting without bottom "
        "lock: how fast the velocity over ground drifts from the last one measured when nothing measures "
        "it. An AUV's autopilot holds speed and heading, so the body velocity drifts only with thrust "
        "and current changes: 2e-5 gives σ_v 2.4 cm/s and σ_p 0.4 m after 30 s at any speed. Not "
        "velocity_process_noise, which is tuned to follow manoeuvres the DVL sees (25 times larger).",
    )
    max_position_sigma_m: float = Field(
        20.0,
        gt=0,
        description="A state whose horizontal position 1-σ (m, the worse axis) exceeds this is invalid "
        "(invalid_reason 'position_sigma'): 'valid' means the position is known this well, not that a "
        "sensor spoke recently. A coarse bound (a restart's gap of up to 8 s at resume_speed_bound_mps "
        "stays valid; a clock resynchronisation, 25 m, does not). Consumers with tighter needs set their "
        "own limits, on what they depend on: the mapper and the trigger on NavState.coast_sigma_m (the "
        "error accrued since velocity was last measured; the absolute σ grows with distance while a map "
        "stays locally consistent) and altitude_sigma_m; the tracker weighs its flow by the velocity's σ.",
    )
    aux_tolerance_s: float = Field(
        1.0, gt=0, description="Depth and altitude samples further than this (s) from a ping are not used."
    )
    rate_window_s: float = Field(
        1.0,
        gt=0,
        description="Window (s) of the least-squares slope that differentiates attitude into "
        "body rates when the MRU gives none.",
    )
    max_speed_mps: float = Field(
        5.0, gt=0, description="Speeds above this (m/s) are rejected as out of range."
    )
    max_rate_radps: float = Field(
        3.0,
        gt=0,
        description="Body rates, given or implied by two attitude samples, above this (rad/s) are rejected.",
    )
    max_clock_jump_s: float = Field(
        5.0,
        gt=0,
        description="A sample stamped more than this (s) after the newest sample of any stream is "
        "a clock jump and is rejected.",
    )
    clock_resync_samples: int = Field(
        3,
        ge=2,
        description="After this many consecutive, mutually consistent samples rejected for their "
        "stamps, the stream is resynchronised to the new clock (history cleared, counted).",
    )
    max_depth_m: float = Field(11000.0, gt=0, description="Depths outside [-10, this] (m) are rejected.")
    max_altitude_m: float = Field(1000.0, gt=0, description="Altitudes outside [0, this] (m) are rejected.")
    min_altitude_beams: int = Field(
        2, ge=1, description="DVL altitude needs at least this many valid beams (median of their heights)."
    )
    dvl_altitude_model: Literal["auto", "seafloor_tracker", "median"] = Field(
        "auto",
        description="'seafloor_tracker': beams fused into the tracked local seafloor plane, beams on an "
        "object left out (see filters.SeafloorTracker); it needs the beams' true geometry (directions, "
        "slant ranges). 'median': the median of the beams' heights, the baseline it replaces (half the "
        "beams on a hull pull it half-way up the hull). 'auto': the tracker for DVL samples that give "
        "their beam_directions_body, the median for those left to the default Janus layout (a guess: "
        "a PD0 file's beams contradict it by metres, which a plane would amplify and a median does not).",
    )
    dvl_range_sigma_m: float = Field(
        0.02, gt=0, description="1-σ of a DVL beam's slant range (m), the part independent of range."
    )
    dvl_range_sigma_fraction: float = Field(
        0.005,
        ge=0,
        description="1-σ of a DVL beam's slant range per metre of range (added in quadrature to "
        "dvl_range_sigma_m): bottom-track ranges are specified to a fraction of a percent.",
    )
    seafloor_roughness_m: float = Field(
        0.03,
        ge=0,
        description="1-σ of the seafloor's relief about its local plane at one beam's footprint (m): "
        "sand ripples and low clutter, which are seafloor, not objects.",
    )
    seafloor_depth_process_m2_per_m: float = Field(
        0.02**2,
        gt=0,
        description="Variance (m²) per metre travelled of the seafloor depth's change that its slope "
        "does not explain: larger follows uneven ground faster and believes a seafloor rise sooner.",
    )
    seafloor_depth_process_m2_per_s: float = Field(
        1e-4,
        ge=0,
        description="Variance (m²) per second of the tracked seafloor depth's change in the dead-reckoning "
        "frame: that frame's depth drifts with a vertical velocity bias, also while the vehicle hovers.",
    )
    seafloor_slope_process_per_m: float = Field(
        1e-5,
        gt=0,
        description="Variance of the seafloor slope's change (dimensionless²) per metre travelled: "
        "0.3 % per √m, so a row of beams left out on an object for metres does not let the slope "
        "(unobserved along that row) swing the plane up to it.",
    )
    dvl_attitude_sigma_deg: float = Field(
        0.2,
        ge=0,
        description="1-σ of the roll and pitch the DVL beams are placed with (deg): a tilt error moves a "
        "beam's bottom point vertically by this angle times its horizontal distance from the DVL.",
    )
    seafloor_max_object_m: float = Field(
        60.0,
        gt=0,
        description="A DVL beam found above the seafloor plane over more than this distance travelled "
        "(m) in a row, while other beams lie on it, is not on an object (none is that long: the shipped "
        "wrecks are up to 45 m) but contradicts the configured beam geometry: the altitude falls back to "
        "the median of the beams for good (event dvl_altitude_geometry_fallback).",
    )
    seafloor_initial_slope_sigma: float = Field(
        0.3, gt=0, description="1-σ of the seafloor slope before any beam (dimensionless, dz/dn and dz/de)."
    )
    seafloor_max_reacquisitions: int = Field(
        3,
        ge=1,
        description="The plane is restarted when a beam lies far *below* it (nothing protrudes downwards, "
        "so the plane was wrong: a start over an object, a seafloor that drops away). This many restarts "
        "within seafloor_reacquisition_window_m of travel say instead that the beams never agree on a "
        "plane with the configured geometry and attitude: the altitude falls back to the median for "
        "good (event dvl_altitude_geometry_fallback). Simulated missions restart at most once.",
    )
    seafloor_reacquisition_window_m: float = Field(
        50.0, gt=0, description="Distance travelled (m) over which seafloor_max_reacquisitions count."
    )
    seafloor_gate_sigmas: float = Field(
        4.0,
        gt=0,
        description="A DVL beam whose bottom point lies above the tracked seafloor plane by more than this "
        "many σ of its innovation is on an object and gives no altitude (one-sided: nothing protrudes "
        "below the seafloor). 4 σ loses a seafloor return with probability 3e-5.",
    )
    min_beam_vertical: float = Field(
        0.2,
        gt=0,
        le=1,
        description="A beam whose world-down component is below this (cosine) gives no altitude.",
    )
    altitude_priority: tuple[Literal["dvl", "altimeter"], ...] = Field(
        ("dvl", "altimeter"), description="Altitude sources in order of preference."
    )
    altimeter_model: Literal["seafloor_tracker", "raw"] = Field(
        "seafloor_tracker",
        description="'seafloor_tracker': each altimeter range gives a seafloor point (along "
        "altimeter_direction_body from the vehicle's dead-reckoned position, the depth sensor's depth and "
        "the attitude at its stamp) fused into a tracked seafloor plane of its own, a point well above the "
        "plane (on an object) left out; the altitude is the plane's below the body origin (see "
        "Navigator.add_altitude). 'raw': the range as it is (the behaviour before the tracker).",
    )
    altimeter_direction_body: tuple[float, float, float] = Field(
        (0.0, 0.0, 1.0),
        description="The altimeter's beam axis in the body frame (FRD, normalised here): body z, straight "
        "down for a level vehicle, as the simulator's (sim/navsensors.py) and an ARIS file's Altitude.",
    )

    @field_validator("altimeter_direction_body")
    @classmethod
    def _altimeter_axis(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        n = math.sqrt(sum(x * x for x in v))
        if not (math.isfinite(n) and n > 1e-9):
            raise ValueError(f"altimeter_direction_body {v}: not a direction (zero or non-finite length)")
        return v

    altimeter_lever_arm_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="The altimeter's transducer in the body frame (FRD, m)."
    )
    altimeter_range_sigma_m: float = Field(
        0.02,
        gt=0,
        description="1-σ of an altimeter range (m) when its sample gives none: the simulator's "
        "(sim/scenario.py AltimeterSpec.sigma_m).",
    )
    altimeter_max_object_m: float = Field(
        10.0,
        gt=0,
        description="Altimeter readings above the seafloor plane (on an object) for more than this "
        "distance travelled (m) in a row are a change of the floor itself (a ledge, a step up): the "
        "plane restarts from the new level (event altimeter_floor_restarted). 10 m: longer than every "
        "object the stack must see under an altimeter-only vehicle (DESIGN.md: the basin's 0.72 m "
        "baskets, the reef's 0.36-1.2 m objects, the ARIS pass's 0.6-1 m boxes) by ten times. A lower "
        "rise is believed sooner, once the plane's σ grown while coasting (its depth's process noise, and "
        "its along-track slope's σ times the distance, the one range seeing no slope across) opens the "
        "gate to it: measured at 1 m/s, 1.6 m altitude, defaults (tests/unit/"
        "test_navigation_altimeter_objects.py): 0.3 m after ~3.6 m, 0.6 and 1.0 m at this 10 m (a rise "
        "under the gate, 4 σ ≈ 0.18 m, is seafloor at once). "
        "A wreck (up to 45 m) is longer: over it the altitude becomes the hull's, as the raw range gave.",
    )
    altimeter_initial_slope_sigma: float = Field(
        0.05,
        gt=0,
        description="1-σ of the altimeter plane's slope before its first reading (dimensionless). One range "
        "straight down sees the slope only along the track, never across it: the across-track slope stays "
        "at this prior, and every metre moved across the track (a crab, a fix's correction, a turn) grows "
        "the plane's σ, and so the object gate, by this much. 0.05 (about 3°), not the DVL plane's 0.3 "
        "that four beams resolve at once: with 0.3 a 0.1 m sideways correction alone opens the gate by "
        "0.12 m (4 σ), and the ARIS pass's boxes went half into the plane.",
    )
    altimeter_depth_noise_sigma_m: float = Field(
        0.02,
        gt=0,
        description="1-σ of the depth sensor's sample-to-sample noise (m) in an altimeter's seafloor point: "
        "its bias cancels (the altimeter's plane lives in the depth sensor's frame), so not depth_sigma_m. "
        "0.02: the simulator's (sim/scenario.py DepthSpec.sigma_m). Larger opens the object gate.",
    )
    altimeter_depth_accel_sigma_mps2: float = Field(
        0.05,
        gt=0,
        description="1-σ of the vehicle's vertical acceleration (m/s²) in the kinematic filter of the depth "
        "sensor's samples that the altimeter's plane and its altitude share: the altitude a consumer "
        "gets is the plane's depth minus this filtered depth, so the sensor's sample noise does not reach "
        "each ping's altitude whole. 0.05: a heave of a few centimetres over several seconds (an AUV's "
        "depth loop; the simulator's 5 cm at its period), with margin; larger follows the raw samples.",
    )
    altimeter_below_samples: int = Field(
        3,
        ge=1,
        description="Consecutive altimeter readings far *below* the seafloor plane, and agreeing with each "
        "other, that restart it (the floor dropped away, or the plane began on an object); see "
        "altimeter_below_s. Fewer are taken for outliers (a second bottom echo at twice the range, "
        "sim/navsensors.py) and left out: 3 samples, 0.75 s of a 4 Hz altimeter, so one or two wrong "
        "echoes in a row do not move the plane. *Agreeing*: a new floor is one level, so a reading "
        "whose seafloor depth differs from the newest one's by more than seafloor_gate_sigmas of their "
        "joint σ (plus the altimeter plane's slope prior times the distance between them) is dropped "
        "from the run. One wrong echo that a recording's header interpolates over several frames (an "
        "ARIS file written at its frame rate from a slower altimeter) is a ramp, not a level: 1.85, 2.28, "
        "2.71, 3.11 m over a 1.55 m floor restarted the plane at 2.7 m and lost two of three boxes.",
    )
    altimeter_below_s: float = Field(
        0.5,
        ge=0,
        description="The run of agreeing below-floor readings (altimeter_below_samples) must also span this "
        "long (s) before the plane restarts on it. A second bottom echo agrees with itself from ping to "
        "ping (twice the range each time), so agreement alone does not tell it from a drop; a real drop "
        "stays. 0.5 s: the follow-up after a drop is 0.5 m at 1 m/s, a tenth of the altimeter_max_object_m "
        "that a rise waits for.",
    )
    attitude_from_dvl: Literal["auto", "always", "never"] = Field(
        "auto",
        description="Use the attitude carried by a DVL sample as an attitude sample: 'auto' when "
        "no MRU sample came within nav_tolerance_s (e.g. an RDI PD0 file).",
    )
    # -- the error sources that dead reckoning cannot see (filters.SourceErrorModel): defaults for the
    # class of sensor the simulator's realistic preset models (sim/realism.py has the same magnitudes);
    # set them from the vehicle's own instruments' data sheets and calibration
    heading_bias_sigma_deg: float = Field(
        0.3,
        ge=0,
        description="1-σ of a constant heading error (deg): it turns the track by this angle, a cross-track "
        "error growing with the displacement from the start. 0.3°: the class of a calibrated tilt-"
        "compensated magnetic compass (the realistic preset's heading bias); a fibre-optic gyro INS does "
        "better.",
    )
    heading_random_walk_deg_per_sqrt_s: float = Field(
        0.005,
        ge=0,
        description="Heading random walk (deg/√s) of the gyro the heading is filtered with. 0.005 °/√s = "
        "0.3 °/√h: the class of a navigation-grade MEMS gyro (the realistic preset's heading random walk).",
    )
    heading_noise_deg: float = Field(
        0.2,
        ge=0,
        description="1-σ of the white noise on each heading sample (deg); it averages out along the track "
        "(each DVL step rotated by an independent error). 0.2°: the compass's short-term repeatability.",
    )
    dvl_scale_sigma_percent: float = Field(
        0.2,
        ge=0,
        description="1-σ of the DVL's scale-factor error (%): an along-track error of this fraction of the "
        "displacement. 0.2 %: the class of a bottom-tracking DVL's long-term accuracy (the realistic "
        "preset's DVL scale error), mostly sound speed at the transducer.",
    )
    attitude_tilt_sigma_deg: float = Field(
        0.1,
        ge=0,
        description="1-σ of constant roll and pitch errors (deg): mounting alignment of the MRU after a "
        "calibration. Horizontally they matter only through vertical motion (a tilt error times the "
        "depth change), which the depth sensor does not undo.",
    )
    dvl_lever_arm_sigma_m: float = Field(
        0.01,
        ge=0,
        description="1-σ of each axis of dvl_lever_arm_m (m), as surveyed at installation. A lever-arm error "
        "δl gives ω×δl of false velocity whose integral is exactly (R(t) - R(t0))·δl: bounded by 2|δl|.",
    )
    clock_offset_sigma_s: float = Field(
        0.005,
        ge=0,
        description="1-σ of the offset between the DVL's and the sonar's clocks (s): a ping placed this "
        "much early or late along the track, an error of σ·|v|. 5 ms: NTP on the vehicle's network.",
    )
    dr_error_fraction: float = Field(
        0.0,
        ge=0,
        description="Extra 1-σ horizontal position error per metre travelled (m/m), added in quadrature "
        "for error sources not modelled above (0: none; before issue 17 the only term, 0.002).",
    )
    initial_position_ned_m: Vec3Cfg = Field(
        (0.0, 0.0, 0.0), description="Position (NED, m) of the body origin at the first DVL sample."
    )
    initial_position_sigma_m: float = Field(0.0, ge=0, description="1-σ of initial_position_ned_m (m).")
    depth_sigma_m: float = Field(0.05, gt=0, description="1-σ of the depth sensor (m).")
    history_s: float = Field(60.0, gt=0, description="How much history (s) each stream keeps for late pings.")
    resume_speed_bound_mps: float = Field(
        2.5,
        gt=0,
        description="Fastest the vehicle flies (m/s, over ground): after a restart (Navigator.resume) "
        "nothing was integrated for the gap between the stored state and the first DVL sample, so each "
        "position variance grows by (this × gap)². Not max_speed_mps, the DVL's plausibility bound.",
    )
    # -- navigation without a DVL: a GroundVelocity (INS, speed log, a recording's own) and position fixes
    ground_velocity_sigma_mps: float = Field(
        0.05,
        gt=0,
        description="1-σ of one GroundVelocity component (m/s) when a sample gives no covariance. 5 cm/s: "
        "an unknown instrument's speed over ground (a recording's Velocity), five times a DVL's.",
    )
    ground_velocity_scale_sigma_percent: float = Field(
        2.0,
        ge=0,
        description="1-σ of a GroundVelocity's scale-factor error (%): the error sources' model "
        "(filters.SourceErrorModel) takes it instead of dvl_scale_sigma_percent while the chain runs on a "
        "GroundVelocity. A constant error, not noise: it grows the position error coherently, which the "
        "fixes' updates keep (see Navigator._fix_update). 2 %: a recording's speed of unknown origin; a "
        "speed log's water-relative error (the current) is not a scale and is not modelled.",
    )
    dvl_priority_s: float = Field(
        5.0,
        ge=0,
        description="A GroundVelocity is not used (counted as superseded) while the DVL's last bottom-locked "
        "velocity is at most this old (s): bottom track wins while it has lock, the other fills its gaps. "
        "Longer than the DVL's period (a glider's 0.3 Hz PD0 needs 4 s), so one late DVL sample does not "
        "hand the chain to the other source and back.",
    )
    origin_lat_deg: float | None = Field(
        None,
        ge=-90,
        le=90,
        description="Latitude (deg, WGS 84) of the local frame's (0, 0), declared; None: the first accepted "
        "position fix sets it. Give origin_lon_deg with it. With a declared origin, initial_position_ned_m "
        "and initial_position_sigma_m say where the vehicle starts in that frame (a first fix that comes "
        "before the first velocity sets the start instead).",
    )
    origin_lon_deg: float | None = Field(
        None,
        ge=-180,
        le=180,
        description="Longitude (deg, WGS 84) of the declared origin (see origin_lat_deg).",
    )
    fix_gate_sigmas: float = Field(
        5.0,
        gt=0,
        description="A position fix whose innovation (fix minus the predicted position) exceeds this many σ "
        "of its covariance (Mahalanobis distance, the chain's position covariance plus the fix's) is "
        "rejected as an outlier (counted). 5 σ: a true fix is rejected with probability 4e-6 (χ², 2 dof).",
    )
    fix_before_chain_s: float = Field(
        1.0,
        ge=0,
        description="A fix stamped at most this long before the dead-reckoning chain began (s) is taken "
        "at the chain's first node, moved there by the velocity at that node: the streams are separate "
        "keys, so a fix stamped before the first velocity sample may arrive after it. Older, or before "
        "a chain that history_s trimmed, it is refused (behind_chain).",
    )
    fix_reanchor_after: int = Field(
        5,
        ge=1,
        description="After this many consecutive fixes rejected as outliers, the next one is taken as the "
        "position itself (covariance the fix's; event fix_reanchor): the chain, not the fixes, is wrong "
        "then (a drift its covariance did not foresee), and a navigation that refuses every fix forever "
        "helps nobody. The position jumps there.",
    )
    fix_process_noise: float = Field(
        0.01,
        gt=0,
        description="White-acceleration density q (m²/s³) of the constant-velocity model that navigates "
        "from fixes alone (no velocity source at all; filters.FixTrack): the velocity's variance grows "
        "by q per second between fixes. 0.01: σ_v 0.1 m/s after 1 s, an AUV's manoeuvring accelerations "
        "(a few cm/s² sustained for seconds).",
    )

    @model_validator(mode="after")
    def _origin_pair(self) -> NavigatorConfig:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ValueError("origin_lat_deg and origin_lon_deg must be given together (or neither)")
        return self


@dataclass(slots=True)
class NavState:
    """Navigation at one ping's ``stamp_ns`` (UTC ns). When ``valid`` is False the numbers are the best
    available (NaN where nothing is) and must not be used for georeferencing; ``invalid_reason`` says why.

    ``position_ned``: body origin, world NED (m), (3,). ``position_cov``: its covariance (m²), (3, 3).
    ``roll``, ``pitch``, ``yaw``: rad, ZYX, yaw in [-π, π]. ``R_world_body``: body→world (3, 3).
    ``omega_body``: body angular velocity [p, q, r] (rad/s, FRD). ``rates_source``: 'mru' |
    'differentiated' | 'none'. ``velocity_body``: velocity over ground, body FRD (m/s), (3,), zeros when
    ``velocity_valid`` is False; ``velocity_cov`` (m²/s²). ``altitude_m``: body origin above the seafloor
    (m) or None; ``altitude_source``: 'dvl' | 'altimeter' | 'none'. ``depth_m``: below the surface (m)
    or None; ``depth_source``: 'depth_sensor' | 'none'. ``bottom_lock``: lock of the DVL sample at or
    before the ping. ``extrapolated``: attitude extrapolated or ping after the newest DVL sample;
    ``extrapolated_s``: by how long (s). ``distance_travelled_m``: dead-reckoned path length (m).
    ``altitude_sigma_m``: 1-σ of the altitude (m) or None where the source gives none.
    """

    stamp_ns: int
    valid: bool
    invalid_reason: str | None
    extrapolated: bool
    extrapolated_s: float
    position_ned: np.ndarray
    position_cov: np.ndarray
    roll: float
    pitch: float
    yaw: float
    R_world_body: np.ndarray
    omega_body: np.ndarray
    rates_source: str
    velocity_body: np.ndarray
    velocity_valid: bool
    velocity_cov: np.ndarray
    altitude_m: float | None
    altitude_source: str
    depth_m: float | None
    depth_source: str
    bottom_lock: bool
    distance_travelled_m: float
    altitude_sigma_m: float | None = None
    """1-σ of ``altitude_m`` (m) when the source knows it (the DVL's or the altimeter's seafloor tracker),
    else None (a median of DVL beams, a raw altimeter range)."""
    velocity_source: str = "none"
    """What the velocity of this state came from: one of :data:`VELOCITY_SOURCES`."""
    origin_lat_deg: float | None = None
    """Latitude (deg, WGS 84) of the local frame's (0, 0): declared, or set by the first fix; None before."""
    origin_lon_deg: float | None = None
    """Longitude (deg, WGS 84) of the origin, with origin_lat_deg."""
    coast_sigma_m: float = 0.0
    """1-σ (m, worse horizontal axis) of the position error accrued since velocity over ground was last
    measured: the velocity filter's position covariance now minus its covariance at that measurement
    (coasting on a held velocity, then at ``max_speed_mps`` once the hold ends; a resume's gap counts).
    Millimetres while a DVL is locked. A state from fixes alone has no velocity measured: all of its σ."""
    seafloor_gradient: tuple[float, float] | None = None
    """Slope of the tracked seafloor plane the altitude comes from (d depth/d north, d depth/d east),
    or None where the altitude is not a plane's (a median of beams, a raw range, none)."""

    @property
    def seafloor_depth_m(self) -> float | None:
        """Depth (m) of the seafloor under the body origin: the state's depth plus its altitude."""
        if self.altitude_m is None:
            return None
        z = self.depth_m if self.depth_m is not None else float(self.position_ned[2])
        return z + self.altitude_m if math.isfinite(z) else None


@dataclass(frozen=True, slots=True)
class NavSnapshot:
    """What dead reckoning needs to carry on in another process: the newest node of the chain.

    Taken by :meth:`Navigator.snapshot`, kept by a store (``services.navigation.store``), handed to a
    new navigator's :meth:`Navigator.resume`. ``stamp_ns``: UTC ns the node is valid at.
    ``position_ned``: body origin (NED, m). ``R_world_body``: attitude there, body→world, row-major 9
    floats. ``velocity_body``: the body velocity the chain integrates there (FRD, m/s: the DVL's last
    sample, held while it coasts), zeros when not ``velocity_valid``.
    ``bottom_lock``: the DVL's lock at the node. ``last_velocity_ns``: stamp of the last DVL velocity
    fused (the dropout hold runs from it). ``distance_m``: dead-reckoned path length (m).
    ``covariance``: the chain's joint covariance of ``[δp_world, e_u]`` (position and integrated-velocity
    errors, ``filters.VelocityFilter.P``; 36 floats,
    row-major; m², m²/s, m²/s²), with the error sources' horizontal position error at the node
    (``filters.SourceErrorModel``) added to its position block, without the ``dr_error_fraction ×
    distance`` term that :meth:`Navigator.state_at` adds on top.
    """

    stamp_ns: int
    position_ned: tuple[float, float, float]
    R_world_body: tuple[float, ...]
    velocity_body: tuple[float, float, float]
    velocity_valid: bool
    bottom_lock: bool
    last_velocity_ns: int
    distance_m: float
    covariance: tuple[float, ...]
    origin_lat_deg: float | None = None
    """The geodetic origin of the frame ``position_ned`` is in (deg, WGS 84), None when none was known:
    a resumed navigator keeps it, so that its first fix does not put (0, 0) somewhere else."""
    origin_lon_deg: float | None = None

    def check(self) -> NavSnapshot:
        """``self`` if it can be resumed from, else ValueError naming the field."""
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ValueError("origin_lat_deg and origin_lon_deg must both be given, or neither")
        if self.origin_lat_deg is not None:
            for name, v, lim in (("origin_lat_deg", self.origin_lat_deg, 90.0),
                                 ("origin_lon_deg", self.origin_lon_deg, 180.0)):  # fmt: skip
                if isinstance(v, bool) or not isinstance(v, int | float) or not -lim <= v <= lim:
                    raise ValueError(f"{name} must be an angle in [-{lim}, {lim}] deg, got {v!r}")
        if isinstance(self.stamp_ns, bool) or not isinstance(self.stamp_ns, int) or self.stamp_ns < 0:
            raise ValueError(f"stamp_ns must be a non-negative integer (ns), got {self.stamp_ns!r}")
        if isinstance(self.last_velocity_ns, bool) or not isinstance(self.last_velocity_ns, int):
            raise ValueError(f"last_velocity_ns must be an integer (ns), got {self.last_velocity_ns!r}")
        for name, n in (("position_ned", 3), ("R_world_body", 9), ("velocity_body", 3), ("covariance", 36)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be {n} finite floats, got {getattr(self, name)!r}")
        R = np.asarray(self.R_world_body, float).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("R_world_body is not a rotation")
        P = np.asarray(self.covariance, float).reshape(6, 6)
        if not np.allclose(P, P.T, rtol=1e-9, atol=1e-12) or np.any(np.diag(P) < 0):
            raise ValueError("covariance is not a covariance (asymmetric or a negative variance)")
        if not (math.isfinite(self.distance_m) and self.distance_m >= 0):
            raise ValueError(f"distance_m must be finite and >= 0, got {self.distance_m!r}")
        return self


@dataclass(frozen=True, slots=True)
class ResumeOutcome:
    """What became of a :meth:`Navigator.resume`, decided at the first DVL sample after it.

    ``resumed``: the chain carries on from the stored node (else it started from
    ``initial_position_ned_m``, as a fresh navigator does). ``reason``: ``'resumed'``;
    ``'resumed_clock_back'`` (the DVL's stamps are not after the stored state's: carried on as after a
    clock resynchronisation, velocity forgotten); ``'too_old'`` (the gap exceeds the limit given to
    :meth:`Navigator.resume`). ``from_stamp_ns``: the stored state's stamp; ``at_stamp_ns``: the first
    DVL sample's; ``gap_s``: between them (s). ``sigma_m``: horizontal 1-σ of the position at
    ``at_stamp_ns`` (m, the larger axis; None when not resumed).
    """

    resumed: bool
    reason: str
    from_stamp_ns: int
    at_stamp_ns: int
    gap_s: float
    sigma_m: float | None


def _horizontal_block(cov: PositionCovarianceModel) -> tuple[float, float, float]:
    """``(nn, ne, ee)`` (m²) of the position covariance at a node (its ``A``)."""
    A = cov.A
    return (A[0], 0.5 * (A[1] + A[3]), A[4])


def horizontal_sigma_m(P: list[float], extra_var: float = 0.0) -> float:
    """1-σ (m) along the worse horizontal axis of a row-major 3×3 position covariance (+ ``extra_var``)."""
    a, b, d = P[0] + extra_var, 0.5 * (P[1] + P[3]), P[4] + extra_var
    return math.sqrt(max(0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b), 0.0))


# --------------------------------------------------------------------------------------------
# Histories
# --------------------------------------------------------------------------------------------


class _AttitudeHistory:
    """Attitude samples in time order, with prefix sums for O(1) least-squares rate fits.

    ``phi[k]``: the path of SO(3) log increments (rad), ``phi[k] = phi[k-1] + log(R[k-1]ᵀ R[k])``.
    The prefix sums (over ``tau`` = seconds since ``t_ref``) hold Σ1 (implicit in the index), Στ,
    Στ², Σφ, Στφ, so the slope over any index range is a few float operations.
    """

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.t: list[int] = []
        self.R: list[g.Mat3] = []
        self.mru: list[g.Vec3 | None] = []
        self.phi: list[g.Vec3] = []
        self.t_ref = 0
        self.sums: list[tuple[float, ...]] = [(0.0,) * 8]

    def __len__(self) -> int:
        return len(self.t)

    def append(self, t_ns: int, R: g.Mat3, mru: g.Vec3 | None) -> None:
        if not self.t:
            self.t_ref = t_ns
            phi = _ZERO3
        else:
            dx, dy, dz = g.so3_log_fast(g.mat3_tmul(self.R[-1], R))
            px, py, pz = self.phi[-1]
            phi = (px + dx, py + dy, pz + dz)
        self.t.append(t_ns)
        self.R.append(R)
        self.mru.append(mru)
        self.phi.append(phi)
        self._push_sum(t_ns, phi)

    def _push_sum(self, t_ns: int, phi: g.Vec3) -> None:
        tau = (t_ns - self.t_ref) * 1e-9
        s = self.sums[-1]
        self.sums.append(
            (
                s[0] + tau, s[1] + tau * tau,
                s[2] + phi[0], s[3] + phi[1], s[4] + phi[2],
                s[5] + tau * phi[0], s[6] + tau * phi[1], s[7] + tau * phi[2],
            )
        )  # fmt: skip

    def trim(self, keep_from_ns: int) -> None:
        """Drop samples older than ``keep_from_ns`` (amortised: only when many are old)."""
        k = bisect.bisect_left(self.t, keep_from_ns)
        k = min(k, len(self.t) - 2)
        if k < 64:
            return
        del self.t[:k], self.R[:k], self.mru[:k], self.phi[:k]
        px, py, pz = self.phi[0]
        self.phi = [(a - px, b - py, c - pz) for a, b, c in self.phi]
        self.t_ref = self.t[0]
        self.sums = [(0.0,) * 8]
        for t_ns, phi in zip(self.t, self.phi, strict=True):
            self._push_sum(t_ns, phi)

    def slope(self, i0: int, i1: int) -> g.Vec3 | None:
        """Least-squares slope dφ/dt (rad/s, body) over samples ``[i0, i1)``; None if degenerate."""
        n = i1 - i0
        if n < 2:
            return None
        a, b = self.sums[i1], self.sums[i0]
        s1, s2 = a[0] - b[0], a[1] - b[1]
        den = n * s2 - s1 * s1  # n Σ(τ-τ̄)²
        if den <= 1e-18:
            return None
        return (
            (n * (a[5] - b[5]) - s1 * (a[2] - b[2])) / den,
            (n * (a[6] - b[6]) - s1 * (a[3] - b[3])) / den,
            (n * (a[7] - b[7]) - s1 * (a[4] - b[4])) / den,
        )

    def differentiated_rate(self, t_ns: int, window_ns: int) -> g.Vec3 | None:
        """Body rate at ``t_ns`` from the samples within ``±window/2`` (at least two neighbours)."""
        ts, n = self.t, len(self.t)
        half = window_ns // 2
        i0 = bisect.bisect_left(ts, t_ns - half)
        i1 = bisect.bisect_right(ts, t_ns + half)
        while i1 - i0 < 2 and (i0 > 0 or i1 < n):
            if i0 > 0:
                i0 -= 1
            if i1 - i0 < 2 and i1 < n:
                i1 += 1
        return self.slope(i0, i1)


class _ScalarHistory:
    """Time-ordered scalar samples (depth, altitude), linearly interpolated within a tolerance."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.v: list[float] = []

    def clear(self) -> None:
        self.t.clear()
        self.v.clear()

    def append(self, t_ns: int, value: float) -> None:
        self.t.append(t_ns)
        self.v.append(value)

    def trim(self, keep_from_ns: int) -> None:
        k = min(bisect.bisect_left(self.t, keep_from_ns), len(self.t) - 2)
        if k >= 64:
            del self.t[:k], self.v[:k]

    def at(self, t_ns: int, tol_ns: int) -> float | None:
        """Value at ``t_ns``: interpolated between brackets within ``tol``, else nearest within ``tol``."""
        ts = self.t
        i = bisect.bisect_right(ts, t_ns)
        n = len(ts)
        if n == 0:
            return None
        if 0 < i < n:
            t0, t1 = ts[i - 1], ts[i]
            if t_ns - t0 <= tol_ns and t1 - t_ns <= tol_ns:
                a = (t_ns - t0) / (t1 - t0)
                return self.v[i - 1] + a * (self.v[i] - self.v[i - 1])
            j = i - 1 if t_ns - t0 <= t1 - t_ns else i
        else:
            j = n - 1 if i == n else 0
        return self.v[j] if abs(ts[j] - t_ns) <= tol_ns else None


class _DepthFilter:
    """The depth sensor's samples through a constant-velocity Kalman filter (state: depth, depth rate;
    white vertical acceleration of 1-σ ``accel_sigma``, the discretised Wiener-process acceleration model,
    Bar-Shalom et al. 2001, 6.2.2), measurement noise ``sigma``. Causal: each output uses the samples up to
    its own."""

    def __init__(self, sigma: float, accel_sigma: float) -> None:
        self.r = sigma * sigma
        self.q = accel_sigma * accel_sigma
        self.reset()

    def reset(self) -> None:
        self.t: int | None = None
        self.x = np.zeros(2)
        self.P = np.zeros((2, 2))

    def update(self, t_ns: int, z: float) -> float:
        if self.t is None:
            self.t, self.x = t_ns, np.array([z, 0.0])
            self.P = np.diag([self.r, 1.0])  # the rate unknown: 1 m/s, far beyond a depth loop's
            return z
        dt = (t_ns - self.t) * 1e-9
        self.t = t_ns
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        x = F @ self.x
        P = F @ self.P @ F.T + Q
        s = P[0, 0] + self.r
        k = P[:, 0] / s
        self.x = x + k * (z - x[0])
        self.P = P - np.outer(k, P[0, :])
        return float(self.x[0])


@dataclass(slots=True)
class _Node:
    """One committed step of the dead-reckoning chain, at a DVL sample (or a hold expiry).

    ``p``: position (NED, m). ``v_in`` / ``v_out``: world velocity (m/s) that the segment ending /
    starting here integrates (they differ only where the velocity became invalid or valid again).
    ``v_body``: filtered body velocity (m/s, the published one), zeros when not ``valid``; ``u_body``: the
    body velocity the chain integrates (``v_out = R·u_body``; the DVL's sample itself, held while it
    coasts; None: ``v_body``). ``speed_out``: |v_out|.
    ``t_good``: stamp of the last DVL velocity fused. ``cov``: closed-form propagation from here.
    """

    t: int
    p: g.Vec3
    v_in: g.Vec3
    v_out: g.Vec3
    v_body: g.Vec3
    speed_in: float
    speed_out: float
    R: g.Mat3
    valid: bool
    lock: bool
    t_good: int
    distance: float
    cov: PositionCovarianceModel
    src: tuple = ()  # SourceErrorModel covariance at the node (16 floats; see filters.SourceErrorModel)
    vsrc: str = "none"  # where v_out came from: 'dvl' | 'velocity' (a GroundVelocity) | 'none'
    xab: tuple = ()  # cross-covariance (2×2 row-major, m²) of the filter's and the sources' horizontal δp
    fix_only: bool = False  # put here by a fix, no velocity measured at it (yet: see _commit)
    p_good: tuple = ()  # the filter's horizontal position covariance (nn, ne, ee; m²) at t_good; () none
    u_body: g.Vec3 | None = None  # the integrated body velocity (see above); None: v_body
    xat: tuple = ()  # cross-covariance (2×2 row-major) of the filter's horizontal δp with the sources'
    # parameters (heading error ε, rad; scale s): made by a fix (see _fix_update); () none


def _xab_after(k: _Node, p) -> tuple:
    """``k.xab`` (Cov(a, b), the filter's against the sources' horizontal δp) carried from node ``k`` to
    the position ``p``: the sources' error grows by ``G·θ`` (``G = [JΔ, Δ]``, ``Δ`` the horizontal step,
    θ = (ε, s); filters.SourceErrorModel), so ``Cov(a, b') = Cov(a, b) + Cov(a, θ)·Gᵀ``, ``Cov(a, θ)`` being
    ``k.xat`` (what a fix made; the filter's own increments are independent of θ)."""
    if not k.xat:
        return k.xab
    dn, de = p[0] - k.p[0], p[1] - k.p[1]
    x0, x1, x2, x3 = k.xat
    c = k.xab or (0.0, 0.0, 0.0, 0.0)
    # G rows: n = (-de, dn), e = (dn, de); (X Gᵀ)_ij = Σ_m X_im G_jm
    return (
        c[0] + x0 * -de + x1 * dn,
        c[1] + x0 * dn + x1 * de,
        c[2] + x2 * -de + x3 * dn,
        c[3] + x2 * dn + x3 * de,
    )


# --------------------------------------------------------------------------------------------
# The navigator
# --------------------------------------------------------------------------------------------


def _finite3(x, stream: str, field: str, err) -> g.Vec3:
    """``x`` as a finite float 3-tuple, else raise the counted rejection built by ``err``."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise err(stream, "bad_value", field, x, "not numeric") from None
    if a.shape != (3,):
        raise err(stream, "bad_shape", field, getattr(a, "shape", None), "expected shape (3,)")
    if not np.all(np.isfinite(a)):
        raise err(stream, "non_finite", field, x, "NaN or inf")
    return (float(a[0]), float(a[1]), float(a[2]))


class Navigator:
    """Dead-reckoning navigator: feed samples as they come, ask :meth:`state_at` for each ping.

    Not thread-safe: the shell calls it from one thread (its FIFO consumer).
    """

    def __init__(self, config: NavigatorConfig | None = None) -> None:
        self.config = cfg = config or NavigatorConfig()
        self._R_body_dvl = g.rotation_zyx_fast(*np.radians(cfg.dvl_rotation_deg).tolist())
        self._lever = tuple(float(x) for x in cfg.dvl_lever_arm_m)
        janus = g.janus_beam_directions(math.radians(cfg.dvl_beam_angle_deg)).tolist()
        self._janus_body = [g.mat3_apply(self._R_body_dvl, tuple(d)) for d in janus]
        ns = 1_000_000_000
        self._interp_gap_ns = int(cfg.max_interp_gap_s * ns)
        self._extrap_ns = int(cfg.max_extrapolation_s * ns)
        self._tol_ns = int(cfg.nav_tolerance_s * ns)
        self._hold_ns = int(cfg.dvl_dropout_hold_s * ns)
        self._aux_ns = int(cfg.aux_tolerance_s * ns)
        self._window_ns = int(cfg.rate_window_s * ns)
        self._history_ns = int(cfg.history_s * ns)
        self._att = _AttitudeHistory()
        self._depth = _ScalarHistory()
        # the depth sensor through a constant-velocity Kalman filter, for the altimeter's plane and altitude
        self._depth_kf = _DepthFilter(cfg.altimeter_depth_noise_sigma_m, cfg.altimeter_depth_accel_sigma_mps2)
        self._depth_smooth = _ScalarHistory()
        self._alt = {"dvl": _ScalarHistory(), "altimeter": _ScalarHistory()}
        # the slope (north, east) of the plane each altitude came from, same stamps (NaN: no plane's)
        self._alt_grad = {k: (_ScalarHistory(), _ScalarHistory()) for k in self._alt}
        self._alt_sigma = _ScalarHistory()  # 1-σ of each DVL altitude, same stamps as _alt["dvl"]
        self._floor_t = 0  # stamp (ns) of the seafloor tracker's last step
        self._beam_rejected_m: dict[int, float] = {}  # per beam index: metres off the plane in a row
        self._floor_travel_m = 0.0  # distance travelled while the plane was tracked
        self._reacquired_at_m: list[float] = []  # _floor_travel_m at each restart of the plane
        self._altitude_model = cfg.dvl_altitude_model  # 'median' after a geometry fallback
        self._floor = SeafloorTracker(
            cfg.seafloor_depth_process_m2_per_m,
            cfg.seafloor_slope_process_per_m,
            cfg.seafloor_depth_process_m2_per_s,
            cfg.seafloor_initial_slope_sigma,
            cfg.seafloor_gate_sigmas,
        )
        # the altimeter's own seafloor plane (see add_altitude): depth-sensor depths, chain positions
        self._alt_floor = SeafloorTracker(
            cfg.seafloor_depth_process_m2_per_m,
            cfg.seafloor_slope_process_per_m,
            cfg.seafloor_depth_process_m2_per_s,
            cfg.altimeter_initial_slope_sigma,
            cfg.seafloor_gate_sigmas,
        )
        self._alt_floor_t = 0  # stamp (ns) of the altimeter plane's last step
        self._alt_object_m = 0.0  # metres travelled with every altimeter reading on an object, in a row
        # consecutive altimeter readings far below the plane that agree with the newest: (t, north, east,
        # depth, variance) of each seafloor point, positions in the chain's frame
        self._alt_below: list[tuple[int, float, float, float, float]] = []
        self._alt_alt_sigma = _ScalarHistory()  # 1-σ of each altimeter altitude (NaN: a raw one)
        self._alt_floor_depth = _ScalarHistory()  # the plane's depth under the vehicle (NaN: a raw one)
        u = np.asarray(cfg.altimeter_direction_body, float)
        norm = float(np.linalg.norm(u))  # > 0: NavigatorConfig checks it
        self._alt_dir = tuple((u / norm).tolist())
        self._alt_lever = tuple(float(x) for x in cfg.altimeter_lever_arm_m)
        self._nodes: list[_Node] = []
        self._chain_start_ns: int | None = None  # the first node's stamp of the chain now running
        self._node_t: list[int] = []
        self._filter: VelocityFilter | None = None
        self._src = SourceErrorModel(
            math.radians(cfg.heading_bias_sigma_deg),
            math.radians(cfg.heading_random_walk_deg_per_sqrt_s),
            math.radians(cfg.heading_noise_deg),
            0.01 * cfg.dvl_scale_sigma_percent,
        )
        self._lever_var = cfg.dvl_lever_arm_sigma_m**2
        self._tilt_var = math.radians(cfg.attitude_tilt_sigma_deg) ** 2
        self._clock_var = cfg.clock_offset_sigma_s**2
        self._R0: g.Mat3 | None = None  # attitude at the first node (the lever-arm error's reference)
        self._anchored = False  # a velocity was fused (or a state resumed): the chain's origin is fixed
        self._pz0 = 0.0  # dead-reckoned depth at the first node (the tilt error's reference)
        self._stamps = StampGuard(cfg.max_clock_jump_s, cfg.clock_resync_samples, "max_clock_jump_s")
        self._last_mru_ns: int | None = None
        self._restart_from: _Node | None = None
        self._resume: NavSnapshot | None = None  # set by resume(), taken at the first DVL sample
        self._resume_max_gap_ns: int | None = None
        self.resume_outcome: ResumeOutcome | None = None
        """What became of :meth:`resume` (None before the first DVL sample after it, or without it)."""
        self._clock_break: tuple[int, int] | None = None  # (newest stamp before, first stamp after)
        self.rejections: Counter[str] = Counter()
        """Rejected samples per reason (e.g. ``rejections['out_of_order']``)."""
        self.rejections_by_stream: Counter[tuple[str, str]] = Counter()
        """Rejected samples per ``(stream, reason)``."""
        self.events: Counter[str] = Counter()
        """Things that are not rejections but worth a health line (``clock_resync:dvl``, ...)."""
        self.accepted: Counter[str] = Counter()
        """Samples taken per stream (:data:`STREAMS`); a GroundVelocity superseded by the DVL is taken
        (its stamp counts) but not used: ``events['velocity_superseded_by_dvl']``."""
        self._prio_ns = int(cfg.dvl_priority_s * ns)
        self._last_dvl_lock_ns: int | None = None  # stamp of the last bottom-locked DVL velocity fused
        self._track = FixTrack(cfg.fix_process_noise, cfg.max_speed_mps)
        self._scale_src = "dvl"  # whose scale factor the error sources' model holds (see _scale_for)
        self._fix_rejected_run = 0  # consecutive fixes rejected as outliers
        self.origin: GeoOrigin | None = None
        """The geodetic position of the local frame's (0, 0): declared (``origin_lat_deg``) or set by the
        first accepted fix (:meth:`add_position_fix`); None before."""
        self.origin_source = "none"
        """``'config'``, ``'fix'``, ``'resumed'`` (a stored state's, :meth:`resume`) or ``'none'``."""
        if cfg.origin_lat_deg is not None and cfg.origin_lon_deg is not None:
            self.origin = GeoOrigin(float(cfg.origin_lat_deg), float(cfg.origin_lon_deg))
            self.origin_source = "config"
        self.unanchored: str | None = None
        """``'restart_without_state'`` after a restart of a dive whose stored state could not be used
        (:meth:`require_fix`): every state is invalid with that reason until a position fix re-anchors
        the chain or an operator accepts the origin (:meth:`operator_reset`); None otherwise."""

    def require_fix(
        self, reason: str = "restart_without_state", snapshot: NavSnapshot | None = None
    ) -> None:
        """This navigator restarts a dive it has no usable state of (too old, or its gap too long): it
        integrates from the origin as always, but says so. Every state is invalid (``reason``) until a
        position fix, fused as the position itself (``'reanchored'``, ``events['fix_after_restart']``),
        or :meth:`operator_reset`. Never silently from the origin: the map and the triggers would place
        everything the restart's distance away. ``snapshot``: the dive's stored state, too old to carry
        on from; its geodetic origin still holds (a frame does not move), so a fix places the vehicle in
        the frame the dive's map is in, not in a new one under the restart's position."""
        self.unanchored = reason
        self.events["restart_without_state"] += 1
        if snapshot is not None:
            self._adopt_stored_origin(snapshot)

    def _adopt_stored_origin(self, snapshot: NavSnapshot) -> None:
        """The stored state's origin, where none is declared (a declared one wins, counted)."""
        if snapshot.origin_lat_deg is not None:
            stored = GeoOrigin(float(snapshot.origin_lat_deg), float(snapshot.origin_lon_deg))
            if self.origin is None:
                self.origin, self.origin_source = stored, "resumed"
            elif stored != self.origin:
                self.events["resume_origin_differs"] += 1  # the declared one wins; say so

    def operator_reset(self) -> None:
        """An operator accepts the origin as the vehicle's position after a restart without state (the
        vehicle is back at the origin, or the map may start again there): states are valid again."""
        if self.unanchored is not None:
            self.events["operator_reset"] += 1
        self.unanchored = None

    # ---------------------------------------------------------------------------------- input

    def _reject(self, stream: str, reason: str, field: str, value=None, detail: str = "") -> NavInputError:
        self.rejections[reason] += 1
        self.rejections_by_stream[(stream, reason)] += 1
        return NavInputError(stream, reason, field, value, detail)

    def _check_stamp(self, stream: str, stamp_ns) -> tuple[int, bool]:
        """Validate a stamp against its stream and the other streams' clock by the stack's one stamp
        policy (:class:`~services.common.stamps.StampGuard`); ``(stamp, resynced)``."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int | np.integer):
            raise self._reject(stream, "bad_value", "stamp_ns", stamp_ns, "stamp_ns must be an integer (ns)")
        t = int(stamp_ns)
        if t < 0:
            raise self._reject(stream, "out_of_range", "stamp_ns", t, "negative stamp")
        newest_before = self._stamps.newest
        try:
            resynced = self._stamps.check(stream, t)
        except StampRejected as exc:
            raise self._reject(stream, exc.reason, "stamp_ns", t, exc.detail) from None
        if resynced:  # a clock that really jumped stays jumped: after N consistent samples, follow it
            self.events[f"clock_resync:{stream}"] += 1
            self._clock_break = (newest_before, t)
        return t, resynced

    def _accept_stamp(self, stream: str, t: int) -> None:
        self._stamps.accept(stream, t)

    def _check_attitude_values(self, stream: str, roll, pitch, yaw, field: str) -> g.Vec3:
        rpy = _finite3((roll, pitch, yaw), stream, field, self._reject)
        if abs(rpy[1]) > math.pi / 2 + 1e-9:
            raise self._reject(stream, "out_of_range", f"{field}.pitch", rpy[1], "|pitch| > π/2")
        if abs(rpy[0]) > 2 * math.pi + 1e-9 or abs(rpy[2]) > 2 * math.pi + 1e-9:
            raise self._reject(stream, "out_of_range", field, rpy, "|roll| or |yaw| > 2π")
        return rpy

    def add_attitude(self, stamp_ns: int, roll: float, pitch: float, yaw: float, rates_body=None) -> None:
        """One MRU attitude sample: ZYX angles (rad) and optionally body rates [p, q, r] (rad/s, FRD).

        Raises :class:`NavInputError` (counted) on bad input; the navigator is unchanged then.
        """
        rpy = self._check_attitude_values("attitude", roll, pitch, yaw, "attitude")
        rates = None
        if rates_body is not None:
            rates = _finite3(rates_body, "attitude", "rates_body", self._reject)
            if max(abs(w) for w in rates) > self.config.max_rate_radps:
                raise self._reject("attitude", "out_of_range", "rates_body", rates, "above max_rate_radps")
        self._ingest_attitude(stamp_ns, rpy, rates)
        self._last_mru_ns = self._stamps.last("attitude")

    def _ingest_attitude(self, stamp_ns, rpy: g.Vec3, rates: g.Vec3 | None) -> None:
        R = g.rotation_zyx_fast(*rpy)
        att = self._att
        t, resynced = self._check_stamp("attitude", stamp_ns)
        if resynced:
            att.clear()
        elif len(att):
            # A spike (one sample off by tens of degrees) implies an impossible rate: drop it.
            dt = (t - att.t[-1]) * 1e-9
            wx, wy, wz = g.so3_log_fast(g.mat3_tmul(att.R[-1], R))
            rate = math.sqrt(wx * wx + wy * wy + wz * wz) / dt
            if rate > self.config.max_rate_radps:
                raise self._reject(
                    "attitude", "implausible_jump", "attitude", rpy, f"implies {rate:.2f} rad/s"
                )
        self._accept_stamp("attitude", t)
        self.accepted["attitude"] += 1
        att.append(t, R, rates)
        att.trim(t - self._history_ns)

    def add_depth(self, stamp_ns: int, depth_m: float) -> None:
        """Depth of the body origin below the surface (m, positive down) from the pressure sensor."""
        d = float(depth_m) if isinstance(depth_m, int | float | np.floating | np.integer) else math.nan
        if not math.isfinite(d):
            raise self._reject("depth", "non_finite", "depth_m", depth_m)
        if not -10.0 <= d <= self.config.max_depth_m:
            raise self._reject("depth", "out_of_range", "depth_m", d, "outside [-10, max_depth_m]")
        t, resynced = self._check_stamp("depth", stamp_ns)
        if resynced:
            self._depth.clear()
            self._depth_smooth.clear()
            self._depth_kf.reset()
        self._accept_stamp("depth", t)
        self.accepted["depth"] += 1
        self._depth.append(t, d)
        self._depth.trim(t - self._history_ns)
        self._depth_smooth.append(t, self._depth_kf.update(t, d))
        self._depth_smooth.trim(t - self._history_ns)

    def add_altitude(self, stamp_ns: int, altitude_m: float, sigma_m: float | None = None) -> None:
        """Altimeter: its range ``altitude_m`` (m) to the first echo along its axis, seafloor *or object*
        (``altimeter_direction_body``: body z unless configured; ``altimeter_lever_arm_m`` from the body
        origin); ``sigma_m``: its 1-σ (m; None or 0: ``altimeter_range_sigma_m``).

        With ``altimeter_model='seafloor_tracker'`` the range gives a seafloor point, as a DVL beam does
        (:meth:`_dvl_altitude`): ``b = p + R·l + r·R·u`` with the horizontal position ``p`` of the
        dead-reckoning chain at the stamp, the depth sensor's depth and the attitude ``R`` there. It goes
        into a seafloor plane of its own (:class:`~.filters.SeafloorTracker`, same process noise and gate
        ``seafloor_gate_sigmas`` as the DVL's): a point shallower than the plane by more than the gate is
        on an object and left out (``events['altimeter_on_object']``); a point far deeper is a wrong echo
        (a second bottom echo) and left out (``events['altimeter_below_floor']``) unless
        ``altimeter_below_samples`` in a row say the floor dropped away (the plane restarts:
        ``events['altimeter_floor_reacquired']``); readings on an object over more than
        ``altimeter_max_object_m`` travelled are a ledge (``events['altimeter_floor_restarted']``). The
        altitude kept is then the plane's depth under the body origin minus the body origin's depth:
        ``r·cos(tilt)`` over a flat floor for a tilted body z, the floor's altitude over an object.

        Its own plane, not the DVL's: that one lives in the dead-reckoned depth's frame, this one in the
        depth sensor's; a DVL with bottom lock still comes first by ``altitude_priority``, and the
        altimeter's plane keeps running beside it, ready for when the DVL's beams are lost.

        Falls back to the raw range (as before the tracker; ``events['altimeter_raw:<why>']``) where no
        seafloor point can be placed: no depth sensor sample within ``aux_tolerance_s`` (``no_depth``:
        the dead-reckoned depth of a GroundVelocity is not trusted vertically), no position from the
        chain with a valid velocity at the stamp (``no_position``: fixes alone, or no velocity; the
        plane is forgotten then, its horizontal frame broken), no attitude (``no_attitude``).
        """
        cfg = self.config
        h = float(altitude_m) if isinstance(altitude_m, int | float | np.floating | np.integer) else math.nan
        if not math.isfinite(h):
            raise self._reject("altitude", "non_finite", "altitude_m", altitude_m)
        if not 0.0 <= h <= cfg.max_altitude_m:
            raise self._reject("altitude", "out_of_range", "altitude_m", h, "outside [0, max_altitude_m]")
        sigma = None
        if sigma_m is not None:
            is_num = isinstance(sigma_m, int | float | np.floating | np.integer)
            sigma = float(sigma_m) if is_num else math.nan
            if not (math.isfinite(sigma) and 0.0 <= sigma <= cfg.max_altitude_m):
                # a σ beyond the altimeter's whole range says nothing (and squared it overflows a float)
                raise self._reject(
                    "altitude", "bad_value", "sigma_m", sigma_m, "expected a finite σ in [0, max_altitude_m]"
                )
        t, resynced = self._check_stamp("altitude", stamp_ns)
        hist = self._alt["altimeter"]
        if resynced:
            hist.clear()
            self._alt_alt_sigma.clear()
            self._alt_floor_depth.clear()
            self._alt_floor.reset()
            for grad in self._alt_grad["altimeter"]:  # not `h`: that is the reading
                grad.clear()
        self._accept_stamp("altitude", t)
        self.accepted["altitude"] += 1
        altitude, alt_sigma = h, math.nan
        if cfg.altimeter_model == "seafloor_tracker":
            altitude, alt_sigma = self._altimeter_floor(t, h, sigma or cfg.altimeter_range_sigma_m)
        if altitude < 0.0:
            return  # the plane above the vehicle: nothing to publish (a restart follows the next reading)
        hist.append(t, altitude)
        hist.trim(t - self._history_ns)
        self._alt_alt_sigma.append(t, alt_sigma)
        self._alt_alt_sigma.trim(t - self._history_ns)
        floor_depth = self._alt_floor.depth_m if math.isfinite(alt_sigma) else math.nan
        self._alt_floor_depth.append(t, floor_depth)
        self._alt_floor_depth.trim(t - self._history_ns)
        # no slope from the altimeter's plane: one range straight down never sees the slope across the
        # track (it stays at its prior) and sees the slope along it only through the motion; on the ARIS
        # pass's flat floor its noise moved the mapper's box tops by +1 cm (seed 3: -0.6, +0.1, +1.0 cm
        # level, +1.9, +1.0, +1.6 cm on that slope). The DVL's four beams resolve both.
        self._push_gradient("altimeter", t, None)

    def _altimeter_floor(self, t: int, r: float, sigma_r: float) -> tuple[float, float]:
        """``(altitude, σ)`` of an altimeter range ``r`` at ``t`` through its seafloor plane (see
        :meth:`add_altitude`); ``(r, NaN)``, the raw range, where no seafloor point can be placed."""
        cfg = self.config
        floor = self._alt_floor
        depth = self._depth_smooth.at(t, self._aux_ns)
        R = self._attitude_at(t)[0]
        pos = self._chain_horizontal_at(t)
        if pos is None:
            floor.reset()  # no velocity: the chain's position stops, the plane's frame with it
            self._alt_object_m = 0.0
            self._alt_below.clear()
        why = "no_depth" if depth is None else "no_attitude" if R is None else ""
        why = why or ("no_position" if pos is None else "")
        if why:
            self.events[f"altimeter_raw:{why}"] += 1
            return r, math.nan
        u = g.mat3_apply(R, self._alt_dir)  # R·u, world NED
        if u[2] < cfg.min_beam_vertical:
            self.events["altimeter_raw:not_downward"] += 1
            return r, math.nan
        dl = g.mat3_apply(R, self._alt_lever)
        offset = np.array([[dl[0] + r * u[0], dl[1] + r * u[1]]])  # seafloor point − body origin (m)
        z = np.array([depth + dl[2] + r * u[2]])  # its depth below the surface (m)
        # the range noise along the vertical, the depth sensor's, a tilt error times the point's
        # horizontal distance, the seafloor's own relief (the DVL beams' model, _dvl_altitude)
        var = np.array(
            [
                (sigma_r * u[2]) ** 2
                + cfg.altimeter_depth_noise_sigma_m**2
                + math.radians(cfg.dvl_attitude_sigma_deg) ** 2 * r * r * (u[0] ** 2 + u[1] ** 2)
                + cfg.seafloor_roughness_m**2
            ]
        )
        step_m = floor.move_to(pos[0], pos[1], (t - self._alt_floor_t) * 1e-9 if floor.initialised else 0.0)
        self._alt_floor_t = t
        if floor.initialised:
            nu, s = floor.innovation(offset, z, var)
            bound = floor.gate * float(s[0])
            if nu[0] < -bound:  # shallower than the plane: on an object
                self.events["altimeter_on_object"] += 1
                self._alt_below.clear()
                self._alt_object_m += step_m
                if self._alt_object_m <= cfg.altimeter_max_object_m:
                    return self._altimeter_plane_altitude(depth)
                floor.reset()  # longer than any object: the floor itself rose (a ledge)
                floor.move_to(pos[0], pos[1], 0.0)
                self.events["altimeter_floor_restarted"] += 1
            elif nu[0] > bound:  # deeper: a wrong echo, or the floor dropped away once confirmed
                here = (pos[0] + offset[0, 0], pos[1] + offset[0, 1])
                run = self._below_run(t, float(here[0]), float(here[1]), float(z[0]), float(var[0]))
                span_ns = run[-1][0] - run[0][0]
                if len(run) < cfg.altimeter_below_samples or span_ns < cfg.altimeter_below_s * 1e9:
                    self.events["altimeter_below_floor"] += 1
                    return self._altimeter_plane_altitude(depth)
                # the floor dropped away: a new plane from the whole agreeing run, not its newest reading
                floor.reset()
                floor.move_to(pos[0], pos[1], 0.0)
                self.events["altimeter_floor_reacquired"] += 1
                offset = np.array([[r[1] - pos[0], r[2] - pos[1]] for r in run])
                z = np.array([r[3] for r in run])
                var = np.array([r[4] for r in run])
        self._alt_object_m = 0.0
        self._alt_below.clear()
        floor.update(offset, z, var)
        return self._altimeter_plane_altitude(depth)

    def _below_run(self, t: int, north: float, east: float, z: float, var: float) -> list:
        """Add a below-floor seafloor point to the run and drop the earlier ones that do not agree with
        it (see ``altimeter_below_samples``); returns the run, oldest first."""
        cfg = self.config
        k, slope = cfg.seafloor_gate_sigmas, cfg.altimeter_initial_slope_sigma
        self._alt_below = [
            r for r in self._alt_below
            if abs(r[3] - z) <= k * (math.sqrt(r[4] + var) + slope * math.hypot(r[1] - north, r[2] - east))
        ]  # fmt: skip
        self._alt_below.append((t, north, east, z, var))
        return self._alt_below

    def _altimeter_plane_altitude(self, depth: float) -> tuple[float, float]:
        """The altimeter plane's depth under the body origin minus its depth, and that altitude's 1-σ."""
        floor = self._alt_floor
        sigma = math.hypot(floor.depth_sigma_m, self.config.altimeter_depth_noise_sigma_m)
        return floor.depth_m - depth, sigma

    def _chain_horizontal_at(self, t: int) -> tuple[float, float] | None:
        """The dead-reckoning chain's horizontal position (north, east; m) at ``t`` where it has a valid
        velocity there (inside a segment that integrates one, or within the hold past its newest node);
        None otherwise (before the chain, no velocity, fixes alone)."""
        nodes = self._nodes
        if not nodes or not self._anchored:
            return None
        i = bisect.bisect_right(self._node_t, t)
        if i == 0:
            return None
        k = nodes[i - 1]
        if not k.valid:
            return None
        tau = (t - k.t) * 1e-9
        if i < len(nodes):
            nxt = nodes[i]
            c = 0.5 * tau * tau / ((nxt.t - k.t) * 1e-9)
            pa = zip(k.p[:2], k.v_out[:2], nxt.v_in[:2], strict=True)
            return tuple(pk + tau * a + c * (b - a) for pk, a, b in pa)
        if t - k.t_good > self._hold_ns:
            return None
        return k.p[0] + tau * k.v_out[0], k.p[1] + tau * k.v_out[1]

    def add_dvl(
        self,
        stamp_ns: int,
        velocity,
        bottom_lock: bool,
        frame: Literal["instrument", "body", "earth"] = "instrument",
        beam_ranges=None,
        beam_directions_body=None,
        attitude=None,
        velocity_cov=None,
    ) -> None:
        """One DVL bottom-track sample.

        ``velocity`` (3,) m/s of the DVL transducer over the ground, in ``frame``: 'instrument' (DVL
        axes; rotated by ``dvl_rotation_deg``), 'body' (FRD axes, already rotated by the DVL) or 'earth'
        (NED, e.g. RDI PD0 in earth coordinates). Ignored (may be NaN) when ``bottom_lock`` is False.
        ``beam_ranges`` (n,) slant ranges (m, NaN/≤0 where a beam has no bottom) with
        ``beam_directions_body`` (n, 3) unit vectors in the body frame (default: the 4 Janus beams of
        ``dvl_beam_angle_deg`` rotated by the mount). ``attitude``: (roll, pitch, yaw) rad of the DVL's
        own sensor, the body attitude at this stamp; used instead of the MRU stream for this sample.
        ``velocity_cov`` (3, 3) m²/s² in ``frame`` (default ``dvl_velocity_sigma_mps²·I``).
        """
        cfg = self.config
        if frame not in ("instrument", "body", "earth"):
            raise self._reject("dvl", "bad_value", "frame", frame, "expected 'instrument', 'body' or 'earth'")
        if not isinstance(bottom_lock, bool | np.bool_):
            raise self._reject("dvl", "bad_value", "bottom_lock", bottom_lock, "expected a bool")
        lock = bool(bottom_lock)
        v = None
        if lock:
            v = _finite3(velocity, "dvl", "velocity", self._reject)
            speed = math.hypot(*v)  # finite for any finite v (v[0] ** 2 overflows from about 1e154)
            if speed > cfg.max_speed_mps:
                raise self._reject("dvl", "out_of_range", "velocity", v, f"|v| = {speed:.2f} m/s too fast")
        elif np.shape(velocity) != (3,):
            raise self._reject("dvl", "bad_shape", "velocity", np.shape(velocity), "expected shape (3,)")
        own_rpy = None
        if attitude is not None:
            if np.shape(attitude) != (3,):
                raise self._reject("dvl", "bad_shape", "attitude", np.shape(attitude), "expected (3,)")
            own_rpy = self._check_attitude_values("dvl", *attitude, field="attitude")
        ranges = dirs = None
        if beam_ranges is not None:
            ranges = np.asarray(beam_ranges, float)
            if ranges.ndim != 1:
                raise self._reject("dvl", "bad_shape", "beam_ranges", ranges.shape, "expected (n,)")
            if beam_directions_body is not None:
                dirs = np.asarray(beam_directions_body, float)
                if dirs.shape != (ranges.shape[0], 3) or not np.all(np.isfinite(dirs)):
                    raise self._reject("dvl", "bad_shape", "beam_directions_body", dirs.shape, "need (n, 3)")
            elif ranges.shape[0] != 4:
                raise self._reject("dvl", "bad_shape", "beam_ranges", ranges.shape, "Janus default: 4 beams")
        cov = None
        if velocity_cov is not None and lock:
            cov = np.asarray(velocity_cov, float)
            if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
                raise self._reject("dvl", "bad_shape", "velocity_cov", cov.shape, "expected finite (3, 3)")

        t, resynced = self._check_stamp("dvl", stamp_ns)
        resynced = self._confirmed_resync(t, resynced)
        self._check_behind_chain("dvl", t, resynced)
        if own_rpy is not None and self._use_dvl_attitude(t):
            try:
                self._ingest_attitude(t, own_rpy, None)
            except NavInputError:
                pass  # counted under 'attitude'; the DVL sample itself is fine
        if own_rpy is not None:
            R = g.rotation_zyx_fast(*own_rpy)
        else:
            R = self._attitude_at(t)[0]
            if R is None:
                raise self._reject("dvl", "no_attitude", "stamp_ns", t, "no attitude at this stamp")
        self._accept_stamp("dvl", t)
        self.accepted["dvl"] += 1
        omega = self._rates_at(t)[0]

        # Measured velocity of the body origin, body frame: v_b = R_dvl·v_dvl - ω × l
        z = None
        if lock:
            if frame == "instrument":
                vb = g.mat3_apply(self._R_body_dvl, v)
            elif frame == "body":
                vb = v
            else:
                vb = g.mat3_apply_transpose(R, v)
            lx, ly, lz = self._lever
            wx, wy, wz = omega
            z = np.array(
                [vb[0] - (wy * lz - wz * ly), vb[1] - (wz * lx - wx * lz), vb[2] - (wx * ly - wy * lx)]
            )
        R_meas = np.eye(3) * cfg.dvl_velocity_sigma_mps**2
        if cov is not None:
            # rotate the covariance from the sample's frame into the body frame: M·Σ·Mᵀ
            if frame == "instrument":
                M = np.asarray(self._R_body_dvl).reshape(3, 3)
            elif frame == "earth":
                M = np.asarray(R).reshape(3, 3).T
            else:
                M = np.eye(3)
            R_meas = M @ cov @ M.T
        if resynced:
            self._restart_chain()
            self._clock_break = None
        if z is not None:
            self._last_dvl_lock_ns = t
        self._commit(t, R, z, R_meas, lock, vsrc="dvl")
        self._after_commit()
        if ranges is not None:
            self._dvl_altitude(t, R, ranges, dirs, self._nodes[-1])
        self._trim_nodes(t - self._history_ns)

    def _confirmed_resync(self, t: int, resynced: bool) -> bool:
        brk = self._clock_break
        if brk is not None and self._nodes and self._nodes[-1].t <= brk[0] and t >= brk[1]:
            return True  # another stream confirmed a clock jump: do not integrate across it
        return resynced

    def _check_behind_chain(self, stream: str, t: int, resynced: bool) -> None:
        """The chain's nodes are in time order, whichever stream made them (DVL, GroundVelocity, fix): a
        sample at or before the newest node (put there by another stream) cannot be integrated."""
        last = self._nodes[-1] if self._nodes else None
        if not resynced and last is not None and (t < last.t or (t == last.t and not last.fix_only)):
            raise self._reject(
                stream, "behind_chain", "stamp_ns", t,
                f"at or before the dead-reckoning chain's newest node ({self._nodes[-1].t})",
            )  # fmt: skip

    def _after_commit(self) -> None:
        out = self.resume_outcome
        if out is not None and out.resumed and out.sigma_m is None:  # the first node after resume()
            k = self._nodes[-1]
            extra = (self.config.dr_error_fraction * k.distance) ** 2
            self.resume_outcome = replace(out, sigma_m=horizontal_sigma_m(k.cov.position_cov(0.0), extra))

    def add_ground_velocity(
        self,
        stamp_ns: int,
        velocity,
        frame: Literal["body", "earth"] = "body",
        velocity_cov=None,
    ) -> bool:
        """One velocity over ground that is not a DVL's bottom track (a ``GroundVelocity``: an INS, a speed
        log, a recording's own navigation): dead reckoning as with a DVL sample that has no beams.

        ``velocity`` (3,) m/s *of the body origin* (no lever arm is applied: an INS or a recording gives
        the vehicle's velocity, not a transducer's) in ``frame``: 'body' (FRD) or 'earth' (NED, brought to
        the body by the attitude at ``stamp_ns``). ``velocity_cov`` (3, 3) m²/s² in ``frame`` (default
        ``ground_velocity_sigma_mps²·I``). It feeds the same chain as :meth:`add_dvl` (stream
        ``'velocity'`` for the stamp checks and the rejection counts), gives no altitude, and says
        ``velocity_source='velocity'`` in the states it makes.

        Priority: a DVL's bottom track wins while it has lock. A sample within ``dvl_priority_s`` after
        the last bottom-locked DVL velocity (or before it) is taken but not used (returns False, counted
        in ``events['velocity_superseded_by_dvl']``); otherwise it is integrated (returns True), so it
        fills the DVL's gaps (no lock, silence) and the DVL takes over again at its next locked sample.
        Raises :class:`NavInputError` (counted) on bad input; the navigator is unchanged then.
        """
        cfg = self.config
        if frame not in ("body", "earth"):
            raise self._reject("velocity", "bad_value", "frame", frame, "expected 'body' or 'earth'")
        v = _finite3(velocity, "velocity", "velocity", self._reject)
        speed = math.hypot(*v)
        if speed > cfg.max_speed_mps:
            raise self._reject("velocity", "out_of_range", "velocity", v, f"|v| = {speed:.2f} m/s too fast")
        cov = None
        if velocity_cov is not None:
            cov = np.asarray(velocity_cov, float)
            if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
                raise self._reject(
                    "velocity", "bad_shape", "velocity_cov", cov.shape, "expected finite (3, 3)"
                )
            if np.any(np.diag(cov) < 0) or not np.allclose(cov, cov.T, rtol=1e-6, atol=1e-12):
                raise self._reject("velocity", "bad_value", "velocity_cov", cov.tolist(), "not a covariance")
        t, resynced = self._check_stamp("velocity", stamp_ns)
        last_lock = self._last_dvl_lock_ns
        if last_lock is not None and t - last_lock <= self._prio_ns:
            self._accept_stamp("velocity", t)
            self.accepted["velocity"] += 1
            self.events["velocity_superseded_by_dvl"] += 1
            return False
        resynced = self._confirmed_resync(t, resynced)
        self._check_behind_chain("velocity", t, resynced)
        R = self._attitude_at(t)[0]
        if R is None:
            raise self._reject("velocity", "no_attitude", "stamp_ns", t, "no attitude at this stamp")
        self._accept_stamp("velocity", t)
        self.accepted["velocity"] += 1
        vb = v if frame == "body" else g.mat3_apply_transpose(R, v)
        if cov is None:
            R_meas = np.eye(3) * cfg.ground_velocity_sigma_mps**2
        elif frame == "earth":
            M = np.asarray(R).reshape(3, 3).T  # world -> body: Σ_b = Rᵀ Σ_w R
            R_meas = M @ cov @ M.T
        else:
            R_meas = cov
        if resynced:
            self._restart_chain()
            self._clock_break = None
        self._commit(t, R, np.array(vb), R_meas, False, vsrc="velocity")
        self._after_commit()
        self._trim_nodes(t - self._history_ns)
        return True

    def add_position_fix(
        self, stamp_ns: int, latitude_deg: float, longitude_deg: float, horizontal_sigma_m: float
    ) -> str:
        """One geodetic fix of the body origin (a ``PositionFix``: GNSS, USBL/LBL, an INS's, a recording's
        Latitude/Longitude; WGS 84 deg, 1-σ of each horizontal axis in m). Returns what it did:

        * ``'origin'``: no origin yet (none declared): this fix sets it (:attr:`origin`). The origin is
          placed so that the fix's local (north, east) is where navigation has the vehicle at this stamp
          (so the local frame the chain already integrates in, and a map built in it, does not move):
          exactly the fix where nothing moved the vehicle yet (``initial_position_ned_m`` north and east
          zero, the usual case). The horizontal position covariance becomes the fix's (the frame was
          arbitrary before: the fix is all that places it on the Earth).
        * ``'updated'``: a Kalman update of the horizontal position, the fix's ``σ²·I`` against the
          position covariance of the chain at the fix (the velocity filter's plus the heading and scale
          errors', which the fix absorbs: filters.SourceErrorModel's position block starts again from 0),
          at a node of the chain put at the fix's stamp (as if a velocity sample without a velocity had
          come). With no velocity source at all, the fix goes to the fixes-only track instead
          (:class:`~.filters.FixTrack`: a constant-velocity filter whose velocity comes from consecutive
          fixes; the states between two fixes are interpolated, see there).
        * ``'reanchored'``: see ``fix_reanchor_after``.

        A fix whose innovation is beyond ``fix_gate_sigmas`` σ (Mahalanobis, the predicted position's
        covariance plus the fix's) raises :class:`NavInputError` (``outlier``, counted) and changes
        nothing; so do bad values, bad stamps (stream ``'position'``) and a fix stamped before the oldest
        node the chain keeps (``behind_chain``, ``history_s``). A fix stamped before the chain's newest node
        (a recording's fix is as old as its GPS age; a fix that came late) is *lagged*: moved to the newest
        node along the dead reckoning in between (``y + p(newest) - p(fix)``), its covariance grown by the
        chain's growth in between, and fused there (``events['fix_lagged']``). A velocity of the same stamp
        as a fix may come before or after it.
        """
        cfg = self.config
        vals = []
        for name, x in (("latitude_deg", latitude_deg), ("longitude_deg", longitude_deg),
                        ("horizontal_sigma_m", horizontal_sigma_m)):  # fmt: skip
            if isinstance(x, bool) or not isinstance(x, int | float | np.floating | np.integer):
                raise self._reject("position", "bad_value", name, x, "not a number")
            if not math.isfinite(float(x)):
                raise self._reject("position", "non_finite", name, x, "NaN or inf")
            vals.append(float(x))
        lat, lon, sigma = vals
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise self._reject("position", "out_of_range", "latitude_deg", (lat, lon), "not a WGS 84 lat/lon")
        if not sigma > 0.0:
            raise self._reject("position", "out_of_range", "horizontal_sigma_m", sigma, "must be > 0")
        t, resynced = self._check_stamp("position", stamp_ns)
        chain = bool(self._nodes) and self._anchored
        R = None
        lagged = False
        R_fix = np.eye(2) * sigma**2
        if chain:
            resynced = self._confirmed_resync(t, resynced)
            lagged = not resynced and t < self._nodes[-1].t
            first = self._nodes[0].t
            early_s = (first - t) * 1e-9 if lagged and t < first else 0.0
            if early_s and not (first == self._chain_start_ns and early_s <= cfg.fix_before_chain_s):
                raise self._reject(
                    "position", "behind_chain", "stamp_ns", t,
                    f"before the dead-reckoning chain's oldest node kept ({self._nodes[0].t}, history_s)",
                )  # fmt: skip
            if not lagged:
                R = self._nodes[-1].R if t == self._nodes[-1].t else self._attitude_at(t)[0]
                if R is None:
                    raise self._reject("position", "no_attitude", "stamp_ns", t, "no attitude at this stamp")
            if resynced:
                self._restart_chain()
                self._clock_break = None
                chain = False  # a new chain starts at the next velocity; the track carries the fixes
                self._track.clear()  # from this fix on: the motion across the jump is unknown
        elif resynced:
            self._track.clear()
        # where navigation has the vehicle at the fix (p_at) and where it updates it (p_pred, P_pred; m, m²)
        lag_d = np.zeros(2)
        if lagged:
            # a fix stamped before the chain's newest node (a recording's fix is as old as its GPS age):
            # moved along the dead reckoning since, to the newest node, its noise grown by what the dead
            # reckoning adds in between (the growth of the chain's covariance, P(newest) - P(fix))
            # (a fix from before the chain's start, fix_before_chain_s: taken at its first node, moved there
            # by the velocity at that node)
            s_f = self.state_at(t if not early_s else self._nodes[0].t)
            s_n = self.state_at(self._nodes[-1].t)
            p_at = s_f.position_ned[:2] - np.asarray(self._nodes[0].v_out[:2], float) * early_s
            lag_d = s_n.position_ned[:2] - p_at
            grow = s_n.position_cov[:2, :2] - s_f.position_cov[:2, :2]
            w, V = np.linalg.eigh(0.5 * (grow + grow.T))
            R_fix = R_fix + (V * np.clip(w, 0.0, None)) @ V.T
            p_pred, P_pred = s_n.position_ned[:2], s_n.position_cov[:2, :2]
        elif chain:
            s = self.state_at(t)
            p_pred, P_pred = s.position_ned[:2], s.position_cov[:2, :2]
            p_at = p_pred
        elif len(self._track) and t > self._track.t[-1]:
            r = self._track.at(t)
            p_pred, P_pred = r[0], r[1]
            p_at = p_pred
        else:
            p_pred, P_pred = np.asarray(cfg.initial_position_ned_m[:2], float), None
            p_at = p_pred
        outcome = "updated"
        if self.origin is None:
            self.origin = self._place_origin(lat, lon, p_at)
            self.origin_source = "fix"
            outcome = "origin"
        y = np.array([float(c) for c in self.origin.to_local(lat, lon)]) + lag_d
        if outcome != "origin" and self.unanchored is not None:
            # a restart that could not resume: the chain runs from the origin, so the fix *is* the position
            outcome = "reanchored"
            self.events["fix_after_restart"] += 1
        elif outcome != "origin" and P_pred is not None:
            nu = y - p_pred
            S = P_pred + R_fix  # S = P + R
            d = float(math.sqrt(max(nu @ np.linalg.solve(S, nu), 0.0)))
            if d > cfg.fix_gate_sigmas:
                if self._fix_rejected_run < cfg.fix_reanchor_after:
                    self._fix_rejected_run += 1
                    raise self._reject(
                        "position", "outlier", "latitude_deg", (lat, lon),
                        f"{d:.1f} σ from the predicted position (|ν| = {math.hypot(*nu):.1f} m, gate "
                        f"{cfg.fix_gate_sigmas:g} σ)",
                    )  # fmt: skip
                outcome = "reanchored"
                self.events["fix_reanchor"] += 1
        self._fix_rejected_run = 0
        self.unanchored = None
        self._accept_stamp("position", t)
        self.accepted["position"] += 1
        if chain:
            k = self._nodes[-1]
            if t > k.t:
                self._commit(t, R, None, None, k.lock, vsrc=k.vsrc)
                self._nodes[-1].fix_only = True
            if lagged:
                self.events["fix_lagged"] += 1
            self._fix_update(y, R_fix, anchor=outcome != "updated")
            self._trim_nodes(t - self._history_ns)
        else:
            if outcome == "reanchored" or (len(self._track) and t <= self._track.t[-1]):
                self._track.clear()
            self._track.add(t, y, sigma)
            self._track.trim(t - self._history_ns)
        if outcome == "origin":
            self.events["origin_from_fix"] += 1
        return outcome

    def _place_origin(self, lat: float, lon: float, p_ne) -> GeoOrigin:
        """The origin whose local frame has the fix ``(lat, lon)`` at ``p_ne`` (north, east, m): the fix
        itself when ``p_ne`` is zero; else moved by ``-p_ne`` from it, refined twice (the azimuthal
        projection is not symmetric between two points: the meridians converge)."""
        pn, pe = float(p_ne[0]), float(p_ne[1])
        if pn == 0.0 and pe == 0.0:
            return GeoOrigin(lat, lon)
        o = GeoOrigin(lat, lon)
        la, lo = o.to_geodetic(-pn, -pe)
        o = GeoOrigin(float(la), float(lo))
        for _ in range(2):
            n, e = o.to_local(lat, lon)
            la, lo = o.to_geodetic(float(n) - pn, float(e) - pe)  # move the origin against the residual
            o = GeoOrigin(float(la), float(lo))
        return o

    def _fix_update(self, y: np.ndarray, R_fix: np.ndarray, anchor: bool) -> None:
        """Kalman update of the newest node's horizontal position with the fix ``y`` (north, east, m) of
        covariance ``R_fix`` (2, 2) (m²; ``σ²I``, plus the dead reckoning's growth for a lagged fix);
        ``anchor``: the fix *is* the position (origin, reanchor): covariance ``R_fix``, uncorrelated with
        anything.

        The horizontal position error is ``e = a + b``: ``a`` the velocity filter's (covariance ``A``, its
        position block), ``b`` the error sources' (``B``, filters.SourceErrorModel's position block), with
        cross-covariance ``C`` (zero until a fix correlates them). A Schmidt-Kalman update, the velocity and
        the error sources' parameters (heading bias, scale) *considered*, not corrected::

            Σ = A + B + C + Cᵀ,  S = Σ + R_fix,  K_a = (A + C)S⁻¹,  K_b = (B + Cᵀ)S⁻¹
            p⁺ = p + (K_a + K_b)(y - p)
            A⁺ = A - K_a S K_aᵀ,  B⁺ = B - K_b S K_bᵀ,  C⁺ = C - K_a S K_bᵀ   (A⁺ + B⁺ + C⁺ + C⁺ᵀ = Σ - ΣS⁻¹Σ)
            Cov(a, v)⁺ = (I - K_a)·Cov(a, v)
            Cov(a, θ)⁺ = (I - K_a)·Cov(a, θ) - K_a·Cov(b, θ)
            Cov(b, θ)⁺ = (I - K_b)·Cov(b, θ) - K_b·Cov(a, θ)

        Keeping the parameters' cross-covariances is what keeps a biased velocity honest: a scale error the
        fixes keep pulling back still grows the error coherently between them, so the covariance converges
        to the lag the bias leaves, not to zero. ``Cov(a, θ)`` (``k.xat``) matters as much: a fix that
        corrects mostly ``a`` (the larger part, after a coarse GNSS origin) leaves ``b`` = θ·J·(p - p₀) as it
        was, and ``a`` holds the correction, correlated with θ; when the vehicle then turns back and ``b``
        shrinks, ``C`` must follow (:func:`_xab_after`), or the total shrinks with it (it did: a cross-track
        σ of 0.12 m against a true error of 1.2 m, 60 s after a USBL fix, on a 10-minute survey).
        (Cov(b, v), which the update would create, is not kept: the next DVL sample starts ``v`` afresh.)"""
        k = self._nodes[-1]
        P = self._filter.P
        src = np.asarray(k.src, float).reshape(4, 4) if k.src else np.zeros((4, 4))
        A = P[0:2, 0:2].copy()
        B = src[0:2, 0:2].copy()
        C = np.asarray(k.xab, float).reshape(2, 2) if k.xab else np.zeros((2, 2))
        Xa = np.asarray(k.xat, float).reshape(2, 2) if k.xat else np.zeros((2, 2))
        Rf = np.asarray(R_fix, float)
        p = np.array(k.p[:2])
        if anchor:
            p_new = np.asarray(y, float)
            A_new, B_new, C_new = Rf, np.zeros((2, 2)), np.zeros((2, 2))
            Ka = Kb = np.eye(2)
        else:
            Sigma = A + B + C + C.T
            S = Sigma + Rf
            S_inv = np.linalg.inv(S)
            Ka = (A + C) @ S_inv
            Kb = (B + C.T) @ S_inv
            p_new = p + (Ka + Kb) @ (y - p)
            A_new = A - Ka @ S @ Ka.T
            B_new = B - Kb @ S @ Kb.T
            C_new = C - Ka @ S @ Kb.T
        cross = (np.eye(2) - Ka) @ P[0:2, 2:6]
        P[0:2, 0:2] = 0.5 * (A_new + A_new.T)
        P[0:2, 2:6] = cross
        P[2:6, 0:2] = cross.T
        if k.src:
            Xb = src[0:2, 2:4].copy()
            theta = np.zeros((2, 2)) if anchor else (np.eye(2) - Kb) @ Xb - Kb @ Xa
            src[0:2, 0:2] = 0.5 * (B_new + B_new.T)
            src[0:2, 2:4] = theta
            src[2:4, 0:2] = theta.T
            k.src = tuple(src.ravel().tolist())
            k.xab = tuple(C_new.ravel().tolist())
            k.xat = () if anchor else tuple(((np.eye(2) - Ka) @ Xa - Ka @ Xb).ravel().tolist())
        else:
            P[0:2, 0:2] += 0.5 * (B_new + B_new.T) + C_new + C_new.T  # no sources' model: all in A
        k.p = (float(p_new[0]), float(p_new[1]), k.p[2])
        k.cov = self._filter.covariance_model(np.asarray(k.R).reshape(3, 3), k.cov.q)
        if k.t_good == k.t:  # a velocity measured at this node: what coasts from here starts from the fix
            k.p_good = _horizontal_block(k.cov)

    def _use_dvl_attitude(self, t: int) -> bool:
        mode = self.config.attitude_from_dvl
        if mode == "always":
            return True
        if mode == "never":
            return False
        return self._last_mru_ns is None or t - self._last_mru_ns > self._tol_ns

    def _dvl_altitude(
        self, t: int, R: g.Mat3, ranges: np.ndarray, dirs: np.ndarray | None, node: _Node
    ) -> None:
        """Altitude of the body origin from beam slant ranges through the full attitude.

        Each usable beam's bottom point ``b_i = p + R·l + ρ_i·R·u_i`` (dead-reckoning frame, ``u_i`` the
        unit beam direction in the body) goes to the seafloor tracker; the altitude is the tracked
        seafloor depth under the body origin minus the body origin's depth, ``d - p_z``. The frame of
        the plane is the dead-reckoning chain, so it is forgotten whenever the chain has no velocity
        (its position stops while the vehicle does not). The median of the beams' heights where
        ``dvl_altitude_model`` says so (see there).
        """
        cfg = self.config
        directions = self._janus_body if dirs is None else [tuple(d) for d in dirs.tolist()]
        beams = []  # (beam index, ρ, world unit direction)
        for k, (rho, d) in enumerate(zip(ranges.tolist(), directions, strict=True)):
            if not (math.isfinite(rho) and 0.0 < rho <= cfg.max_altitude_m * 3):
                continue
            norm = math.hypot(*d)
            if not (math.isfinite(norm) and norm > 0.0):  # a beam without a direction says nothing
                continue
            u = g.mat3_apply(R, (d[0] / norm, d[1] / norm, d[2] / norm))  # R·d, world NED
            if u[2] >= cfg.min_beam_vertical:  # world-down component
                beams.append((k, rho, u))
        model = self._altitude_model
        if model == "auto":
            model = "median" if dirs is None else "seafloor_tracker"
        if model == "median":
            if len(beams) >= cfg.min_altitude_beams:
                self._push_dvl_altitude(t, self._median_altitude(R, beams), None)
            return
        floor = self._floor
        if not node.valid:
            floor.reset()  # no velocity: the dead-reckoned position stops, the plane's frame with it
            self._beam_rejected_m.clear()
        if not beams or (not floor.initialised and len(beams) < cfg.min_altitude_beams):
            return
        pn, pe, pz = node.p
        dl = np.array(g.mat3_apply(R, self._lever))  # lever arm in the world frame
        rho = np.array([b[1] for b in beams])
        u = np.array([b[2] for b in beams])
        offsets = dl[:2] + rho[:, None] * u[:, :2]  # bottom point − body origin, horizontal (m)
        depths = pz + dl[2] + rho * u[:, 2]  # bottom point depth, dead-reckoning frame (m)
        # noise of a bottom point's depth: the range noise along the vertical, a tilt error times the
        # point's horizontal distance from the DVL, and the seafloor's own relief
        sigma_rho2 = cfg.dvl_range_sigma_m**2 + (cfg.dvl_range_sigma_fraction * rho) ** 2
        horizontal2 = rho**2 * (u[:, 0] ** 2 + u[:, 1] ** 2)
        variances = (
            sigma_rho2 * u[:, 2] ** 2
            + math.radians(cfg.dvl_attitude_sigma_deg) ** 2 * horizontal2
            + cfg.seafloor_roughness_m**2
        )
        step_m = floor.move_to(pn, pe, (t - self._floor_t) * 1e-9 if floor.initialised else 0.0)
        self._floor_t = t
        reacquired = floor.reacquired
        seafloor = floor.update(offsets, depths, variances)
        self._floor_travel_m += step_m
        if floor.reacquired != reacquired:
            self.events["seafloor_reacquired"] += 1
            self._beam_rejected_m.clear()
            window = cfg.seafloor_reacquisition_window_m
            recent = [d for d in self._reacquired_at_m if self._floor_travel_m - d <= window]
            self._reacquired_at_m = [*recent, self._floor_travel_m]
            if len(self._reacquired_at_m) >= cfg.seafloor_max_reacquisitions:
                self._altitude_model = "median"  # the beams never agree on a plane: see the setting
                self.events["dvl_altitude_geometry_fallback"] += 1
                self._push_dvl_altitude(t, self._median_altitude(R, beams), None)
                return
        on_object = int(seafloor.size - np.count_nonzero(seafloor))
        if on_object:
            self.events["dvl_beam_on_object"] += on_object
        altitude = floor.depth_m - pz
        self._push_dvl_altitude(t, altitude, floor.depth_sigma_m, floor.x)
        # Objects end: a beam that stays off the plane while the others lie on it, for longer than any
        # object, says the beams disagree with the configured geometry (beam layout, range convention,
        # attitude signs), not that there is an object. Then the plane cannot be trusted: fall back to
        # the median for good, and say so.
        run = self._beam_rejected_m
        for (k, _, _), ok in zip(beams, seafloor.tolist(), strict=True):
            run[k] = 0.0 if ok else run.get(k, 0.0) + step_m
        if seafloor.any() and max(run.values()) > cfg.seafloor_max_object_m:
            self._altitude_model = "median"
            self.events["dvl_altitude_geometry_fallback"] += 1

    def _median_altitude(self, R: g.Mat3, beams: list) -> float:
        """The median of the beams' heights above the bottom, moved to the body origin (m)."""
        heights = sorted(rho * u[2] for _, rho, u in beams)
        m = len(heights)
        median = heights[m // 2] if m % 2 else 0.5 * (heights[m // 2 - 1] + heights[m // 2])
        lx, ly, lz = self._lever  # the DVL sits (R·l)_z below the body origin
        return median + (R[6] * lx + R[7] * ly + R[8] * lz)

    def _push_dvl_altitude(self, t: int, altitude: float, sigma: float | None, plane=None) -> None:
        if altitude >= 0.0:
            self._alt["dvl"].append(t, altitude)
            self._alt["dvl"].trim(t - self._history_ns)
            self._alt_sigma.append(t, math.nan if sigma is None else sigma)
            self._alt_sigma.trim(t - self._history_ns)
            self._push_gradient("dvl", t, plane)

    def _push_gradient(self, source: str, t: int, plane) -> None:
        """The slope of ``plane`` (a SeafloorTracker's ``x = [d, g_n, g_e]``; None: no plane's) at ``t``."""
        for h, v in zip(self._alt_grad[source], (1, 2), strict=True):
            h.append(t, math.nan if plane is None else float(plane[v]))
            h.trim(t - self._history_ns)

    # ---------------------------------------------------------------------------- DR chain

    def snapshot(self) -> NavSnapshot | None:
        """The newest node of the dead-reckoning chain, for a store to keep so that a new process can
        :meth:`resume` from it; None before the first DVL sample. Costs a few microseconds."""
        if not self._nodes or self._filter is None:
            return None
        k = self._nodes[-1]  # the filter's state is that of the newest node (see _commit)
        return NavSnapshot(
            stamp_ns=k.t,
            position_ned=k.p,
            R_world_body=tuple(k.R),
            velocity_body=k.v_body if k.u_body is None else k.u_body,
            velocity_valid=k.valid,
            bottom_lock=k.lock,
            last_velocity_ns=k.t_good,
            distance_m=k.distance,
            covariance=tuple(self._folded_covariance(k).ravel().tolist()),
            origin_lat_deg=None if self.origin is None else float(self.origin.lat_deg),
            origin_lon_deg=None if self.origin is None else float(self.origin.lon_deg),
        )

    def _folded_covariance(self, k: _Node) -> np.ndarray:
        """The filter's joint covariance with the error sources' horizontal position error at node ``k``
        added to its position block (what a resumed navigator must start from)."""
        P = self._filter.P.copy()
        if k.src:
            nn, ne, ee = self._src.horizontal(k.src, 0.0, 0.0, 0.0)
            P[0, 0] += nn
            P[0, 1] += ne
            P[1, 0] += ne
            P[1, 1] += ee
        if k.xab:
            C = np.asarray(k.xab, float).reshape(2, 2)
            P[0:2, 0:2] += C + C.T
        return P

    def resume(self, snapshot: NavSnapshot, max_gap_s: float | None = None) -> None:
        """Carry on the dead reckoning of a previous process (killed, crashed) from its ``snapshot``.

        Call before the first sample. It takes effect at the first DVL sample (stamp ``t``): the chain
        continues from the stored node exactly as across a DVL sample that did not come (the trapezoid
        of the stored and the new world velocity; past ``dvl_dropout_hold_s`` the position stops), and
        as nothing was integrated over the gap ``t - snapshot.stamp_ns`` and the attitude in it is
        unknown, each position variance first grows by ``(resume_speed_bound_mps × gap)²``. A DVL clock
        that is not after the stored stamp carries on as after a clock resynchronisation (position kept,
        velocity forgotten, variance grown by ``(max_speed_mps × max_clock_jump_s)²``). A gap over
        ``max_gap_s`` is not bridged: the navigator starts from ``initial_position_ned_m`` as if never
        resumed. :attr:`resume_outcome` says which, and :attr:`events` counts it.
        """
        started = self._nodes or self._filter is not None or self._stamps.newest is not None
        if started or self._resume is not None:
            raise RuntimeError("Navigator.resume() must come before the first sample, and once")
        self._resume = snapshot.check()
        self._adopt_stored_origin(snapshot)
        self._resume_max_gap_ns = None if max_gap_s is None else int(max_gap_s * 1e9)

    def _start_from_resume(self, t: int) -> None:
        """At the first DVL sample after :meth:`resume`: put the stored node at the head of the chain."""
        snap, self._resume = self._resume, None
        cfg = self.config
        gap_ns = t - snap.stamp_ns
        if self._resume_max_gap_ns is not None and gap_ns > self._resume_max_gap_ns:
            self.events["resume_discarded:too_old"] += 1
            self.require_fix()
            self.resume_outcome = ResumeOutcome(False, "too_old", snap.stamp_ns, t, gap_ns * 1e-9, None)
            return
        f = VelocityFilter(cfg.velocity_process_noise, cfg.initial_position_sigma_m, cfg.max_speed_mps)
        f.restore(np.asarray(snap.covariance, float).reshape(6, 6), snap.velocity_body)
        self._filter = f
        R = tuple(float(x) for x in snap.R_world_body)
        vb = tuple(float(x) for x in snap.velocity_body) if snap.velocity_valid else _ZERO3
        vw = g.mat3_apply(R, vb)
        speed = math.sqrt(vb[0] ** 2 + vb[1] ** 2 + vb[2] ** 2)
        # the gap is a coast: the states after it carry its inflation in coast_sigma_m
        P = f.P
        p_good = (float(P[0, 0]), float(0.5 * (P[0, 1] + P[1, 0])), float(P[1, 1]))
        if gap_ns > 0:
            # nothing integrated, attitude unknown: anywhere within the speed bound around the trapezoid
            f.inflate_position((cfg.resume_speed_bound_mps * gap_ns * 1e-9) ** 2)
        p = tuple(float(x) for x in snap.position_ned)
        self._R0, self._pz0 = R, p[2]
        self._anchored = True
        # the error sources' position error up to the snapshot is in its covariance (folded there by
        # snapshot()); their parameters start again from their priors
        self._append_node(
            _Node(snap.stamp_ns, p, vw, vw, vb, speed, speed, R, bool(snap.velocity_valid),
                  bool(snap.bottom_lock), int(snap.last_velocity_ns), float(snap.distance_m),
                  f.covariance_model(np.asarray(R).reshape(3, 3)), self._src.P0,
                  "dvl" if snap.velocity_valid else "none", p_good=p_good, u_body=vb)
        )  # fmt: skip
        reason = "resumed"
        if gap_ns <= 0:
            reason = "resumed_clock_back"
            self._restart_chain()
        self.events[reason] += 1
        self.resume_outcome = ResumeOutcome(True, reason, snap.stamp_ns, t, gap_ns * 1e-9, None)

    def _restart_chain(self) -> None:
        """After a DVL clock resync: keep the last position, forget the velocity, start a new chain."""
        if not self._nodes:
            return
        last = self._nodes[-1]
        self._filter.forget_velocity()
        self._filter.inflate_position((self.config.max_speed_mps * self.config.max_clock_jump_s) ** 2)
        self._floor.reset()  # the motion across the jump is unknown, so is the seafloor plane's frame
        self._alt_floor.reset()
        self._nodes = []
        self._node_t = []
        self._restart_from = last

    def _from_track(self, t: int):
        """At the first velocity ever fused, after fixes alone navigated (:class:`~.filters.FixTrack`):
        ``(north, east, P_pp (2, 2), distance)`` of the track at ``t``, where the chain starts; else None."""
        if not len(self._track) or t < self._track.t[0]:
            return None
        p2, P2, _, _, dist, _, _ = self._track.at(t)
        return float(p2[0]), float(p2[1]), P2, dist

    def _start_at_track(self, start) -> None:
        P = self._filter.P
        P[0:2, 0:2] = start[2]
        P[0:2, 2:6] = 0.0
        P[2:6, 0:2] = 0.0
        self.events["chain_started_from_fixes"] += 1

    def _commit(self, t: int, R: g.Mat3, z, R_meas, lock: bool, vsrc: str = "dvl") -> None:
        """Put a node at ``t``: ``z`` the body velocity measured there (None: none, a coast), ``vsrc``
        its source ('dvl' or 'velocity'; a node without ``z`` carries the previous node's)."""
        cfg = self.config
        if self._resume is not None:
            self._start_from_resume(t)
        if self._filter is None:
            self._filter = VelocityFilter(
                cfg.velocity_process_noise, cfg.initial_position_sigma_m, cfg.max_speed_mps
            )
        f = self._filter
        if not self._nodes:
            prev = self._restart_from
            p = tuple(float(x) for x in cfg.initial_position_ned_m) if prev is None else prev.p
            dist = 0.0 if prev is None else prev.distance
            valid = z is not None
            if valid:
                f.measure(0.0, R, R, z, R_meas)
                start = self._from_track(t) if prev is None and not self._anchored else None
                if start is not None:
                    p, dist = (start[0], start[1], p[2]), start[3]
                    self._start_at_track(start)
                self._anchored = True
            vb = tuple(f.velocity_body.tolist()) if valid else _ZERO3
            u = tuple(f.integration_velocity.tolist()) if valid else _ZERO3
            vw = g.mat3_apply(R, u)
            speed = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
            if self._R0 is None:
                self._R0, self._pz0 = R, p[2]
            if prev is None:
                src, self._scale_src = self._src.P0, "dvl"
            else:
                src = prev.src
            if valid:
                src, _ = self._scale_for(src, vsrc)
            cov = f.covariance_model(np.asarray(R).reshape(3, 3)) if self._anchored else self._origin_model()
            self._append_node(
                _Node(t, p, vw, vw, vb, speed, speed, R, valid, lock, t if valid else -(1 << 62), dist,
                      cov, src, vsrc if valid else "none", prev.xab if prev is not None else (),
                      p_good=_horizontal_block(cov) if valid else (), u_body=u,
                      xat=prev.xat if prev is not None else ())
            )  # fmt: skip
            return
        k = self._nodes[-1]
        if t == k.t and k.fix_only and z is not None:
            self._fuse_at_fix_node(k, R, z, R_meas, lock, vsrc)
            return
        q_coast = cfg.coast_process_noise
        if k.valid and t - k.t_good > self._hold_ns:
            # The hold runs out inside this step: commit the expiry, then carry on without velocity.
            t_e = k.t_good + self._hold_ns
            R_e = self._attitude_at(t_e)[0] or k.R
            dte = (t_e - k.t) * 1e-9
            f.predict(dte, np.asarray(g.interpolate_rotation_fast(k.R, R_e, 0.5)).reshape(3, 3), q_coast)
            u = tuple(f.integration_velocity.tolist())
            v_in = g.mat3_apply(R_e, u)
            p = tuple(pk + 0.5 * dte * (a + b) for pk, a, b in zip(k.p, k.v_out, v_in, strict=True))
            speed = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
            dist = k.distance + 0.5 * dte * (k.speed_out + speed)
            f.forget_velocity()
            src = self._src.step(k.src, p[0] - k.p[0], p[1] - k.p[1], dte)
            k = _Node(t_e, p, v_in, _ZERO3, _ZERO3, speed, 0.0, R_e, False, False, k.t_good, dist,
                      f.covariance_model(np.asarray(R_e).reshape(3, 3), q_coast), src, "none",
                      _xab_after(k, p), p_good=k.p_good, xat=k.xat)  # fmt: skip
            self._append_node(k)
        dt = (t - k.t) * 1e-9
        # a step that ends without a velocity is a coast: the velocity drifts as coast_process_noise says
        q = None if z is not None else q_coast
        R3 = np.asarray(R).reshape(3, 3)
        if z is None:
            f.predict(dt, np.asarray(g.interpolate_rotation_fast(k.R, R, 0.5)).reshape(3, 3), q)
        elif not k.valid:
            # back from no velocity: the step integrates nothing (v_in below is the node's zero), so its
            # error is the whole unknown displacement, a coast at the unknown velocity; then the sample
            f.predict(dt, np.asarray(g.interpolate_rotation_fast(k.R, R, 0.5)).reshape(3, 3))
            f.measure(0.0, R3, R3, z, R_meas)
        else:
            f.measure(dt, np.asarray(k.R).reshape(3, 3), R3, z, R_meas)
        t_good = k.t_good
        src = None
        start = None
        if z is not None:
            t_good = t
            if not self._anchored:
                # the first velocity ever: nothing moved the chain before it (no velocity to integrate),
                # so the origin is where this one is measured, known as well as initial_position_sigma_m;
                # not where an unlocked first sample happened to be, max_speed × the wait away (or where
                # the fixes-only track has the vehicle, if fixes came before)
                f.anchor_position(cfg.initial_position_sigma_m)
                start = self._from_track(t)
                if start is not None:
                    self._start_at_track(start)
                src, self._scale_src = self._src.P0, "dvl"
                self._anchored = True
        elif not self._anchored:
            f.anchor_position(cfg.initial_position_sigma_m)  # no velocity yet: the chain is the origin
        valid = z is not None or k.valid
        vb = tuple(f.velocity_body.tolist()) if valid else _ZERO3
        u = tuple(f.integration_velocity.tolist()) if valid else _ZERO3
        v_out = g.mat3_apply(R, u)
        speed = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
        # coming back from no velocity: the gap integrates nothing (its covariance already says so)
        v_in, speed_in = (v_out, speed) if k.valid else (k.v_out, k.speed_out)
        # trapezoid of world velocities between nodes (paper 000 eq. 4 integrated)
        p = tuple(pk + 0.5 * dt * (a + b) for pk, a, b in zip(k.p, k.v_out, v_in, strict=True))
        dist = k.distance + 0.5 * dt * (k.speed_out + speed_in)
        if start is not None:
            p, dist = (start[0], start[1], p[2]), start[3]
        xab, xat = (_xab_after(k, p), k.xat) if src is None else ((), ())
        if src is None:
            src = self._src.step(k.src, p[0] - k.p[0], p[1] - k.p[1], dt)
        if z is not None:
            src, xat = self._scale_for(src, vsrc, xat)
        cov = f.covariance_model(np.asarray(R).reshape(3, 3), q) if self._anchored else self._origin_model()
        vs = vsrc if z is not None else (k.vsrc if valid else "none")
        p_good = _horizontal_block(cov) if z is not None else k.p_good
        self._append_node(
            _Node(t, p, v_in, v_out, vb, speed_in, speed, R, valid, lock, t_good, dist, cov, src, vs, xab,
                  p_good=p_good, u_body=u, xat=xat)
        )  # fmt: skip

    def _fuse_at_fix_node(self, k: _Node, R: g.Mat3, z, R_meas, lock: bool, vsrc: str) -> None:
        """A velocity stamped exactly at a fix that came first (a recording gives both per frame, in any
        order): fuse it at the fix's node. The segment ending there keeps what it integrated; the velocity
        leaving it is the one measured now, and the position the fix's."""
        f = self._filter
        R3 = np.asarray(k.R).reshape(3, 3)
        f.measure(0.0, R3, R3, z, R_meas)  # no time passed since the node: no prediction
        u = tuple(f.integration_velocity.tolist())
        k.v_out = g.mat3_apply(R, u)
        k.v_body = tuple(f.velocity_body.tolist())
        k.u_body = u
        k.speed_out = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
        k.valid, k.lock, k.t_good, k.vsrc, k.fix_only = True, lock, k.t, vsrc, False
        k.src, k.xat = self._scale_for(k.src, vsrc, k.xat)
        k.cov = f.covariance_model(np.asarray(k.R).reshape(3, 3))
        k.p_good = _horizontal_block(k.cov)

    def _scale_for(self, src: tuple, vsrc: str, xat: tuple = ()) -> tuple[tuple, tuple]:
        """The error sources' covariance ``src`` with the scale factor of the velocity source ``vsrc``: the
        DVL's (``dvl_scale_sigma_percent``) or the GroundVelocity's (``ground_velocity_scale_sigma_percent``).
        When the source changes, the new instrument's scale error is a new parameter: its variance the new
        one's, uncorrelated with the error so far (which stays in the position block); ``xat`` (the filter's
        position against the parameters) loses its scale column alike. Returns both."""
        if vsrc == self._scale_src or not src:
            return src, xat
        self._scale_src = vsrc
        pct = (
            self.config.dvl_scale_sigma_percent
            if vsrc == "dvl"
            else self.config.ground_velocity_scale_sigma_percent
        )
        P = np.asarray(src, float).reshape(4, 4).copy()
        P[3, :] = 0.0
        P[:, 3] = 0.0
        P[3, 3] = (0.01 * pct) ** 2
        if xat:
            xat = (xat[0], 0.0, xat[2], 0.0)
        return tuple(P.ravel().tolist()), xat

    def _origin_model(self) -> PositionCovarianceModel:
        """Before the first velocity (a fresh start without bottom lock) nothing moves the chain: its
        position *is* the origin, as well known as initial_position_sigma_m, whatever the time."""
        P = self._filter.P
        zero = (0.0,) * 9
        return PositionCovarianceModel(
            tuple(P[0:3, 0:3].ravel().tolist()), zero, zero, tuple(P[3:6, 3:6].ravel().tolist()), 0.0
        )

    def _append_node(self, node: _Node) -> None:
        if not self._nodes:
            self._chain_start_ns = node.t
        self._nodes.append(node)
        self._node_t.append(node.t)

    def _trim_nodes(self, keep_from_ns: int) -> None:
        k = min(bisect.bisect_left(self._node_t, keep_from_ns), len(self._node_t) - 2)
        if k >= 64:
            del self._nodes[:k], self._node_t[:k]

    # ---------------------------------------------------------------------------- queries

    def _rates_at(self, t: int, i: int | None = None) -> tuple[g.Vec3, str]:
        """Body rates (rad/s) at ``t``: MRU where the bracketing samples carry them, else differentiated."""
        att = self._att
        n = len(att)
        if n == 0:
            return _ZERO3, "none"
        if i is None:
            i = bisect.bisect_right(att.t, t)
        lo, hi = max(i - 1, 0), min(i, n - 1)
        m0, m1 = att.mru[lo], att.mru[hi]
        if m0 is not None and m1 is not None:
            if lo == hi:
                return m0, "mru"
            a = (t - att.t[lo]) / (att.t[hi] - att.t[lo])
            w = (m0[0] + a * (m1[0] - m0[0]), m0[1] + a * (m1[1] - m0[1]), m0[2] + a * (m1[2] - m0[2]))
            return w, "mru"
        w = att.differentiated_rate(t, self._window_ns)
        if w is None:
            return _ZERO3, "none"
        return w, "differentiated"

    def _attitude_at(self, t: int):
        """``(R | None, omega, rates_source, extrapolated_s, reason)`` at ``t`` (see module docstring)."""
        att = self._att
        ts = att.t
        n = len(ts)
        if n == 0:
            return None, _ZERO3, "none", 0.0, "no_attitude"
        i = bisect.bisect_right(ts, t)
        omega, source = self._rates_at(t, i)
        if i > 0 and ts[i - 1] == t:
            return att.R[i - 1], omega, source, 0.0, None
        if 0 < i < n:
            t0, t1 = ts[i - 1], ts[i]
            if t1 - t0 <= self._interp_gap_ns:
                R = g.interpolate_rotation_fast(att.R[i - 1], att.R[i], (t - t0) / (t1 - t0))
                return R, omega, source, 0.0, None
            j = i - 1 if t - t0 <= t1 - t else i
            reason = "attitude_gap"
        elif i == n:
            j, reason = n - 1, "attitude_stale"
        else:
            j, reason = 0, "before_attitude_history"
        dt_ns = t - ts[j]
        if abs(dt_ns) > self._extrap_ns:
            return None, omega, source, abs(dt_ns) * 1e-9, reason
        # geodesic continuation along the body rate: R(t) = R_j·exp(ω Δt)
        dt = dt_ns * 1e-9
        R = g.mat3_mul(att.R[j], g.so3_exp_fast((omega[0] * dt, omega[1] * dt, omega[2] * dt)))
        return R, omega, source, abs(dt), None

    def ready(self, stamp_ns: int) -> bool:
        """True when attitude and DVL samples at or after ``stamp_ns`` have arrived, so that
        :meth:`state_at` interpolates rather than extrapolates (a shell may hold a ping until then)."""
        newest = max(self._node_t[-1] if self._node_t else -1, self._track.t[-1] if len(self._track) else -1)
        return bool(self._att.t) and self._att.t[-1] >= stamp_ns and newest >= stamp_ns

    def state_at(self, stamp_ns: int) -> NavState:
        """The navigation state at a ping's ``stamp_ns`` (UTC ns). Never raises for a bad time: a ping
        that navigation cannot cover gets ``valid=False`` with the reason.

        From the dead-reckoning chain (DVL or GroundVelocity, fixes as updates) where it covers the
        stamp; else from the fixes-only track (no velocity source yet: ``velocity_source='fixes'``); else
        invalid (``no_dvl``: nothing navigates yet). ``origin_lat_deg``/``origin_lon_deg``: the origin
        known now (it is one per navigator: set once, it never moves)."""
        s = self._state_at(int(stamp_ns))
        if self.origin is not None:
            s.origin_lat_deg, s.origin_lon_deg = float(self.origin.lat_deg), float(self.origin.lon_deg)
        return s

    def _state_at(self, t: int) -> NavState:
        R, omega, rates_source, extrap_s, reason = self._attitude_at(t)
        nodes = self._nodes
        node_t = self._node_t
        i = bisect.bisect_right(node_t, t)
        if not nodes or i == 0 or not self._anchored:
            s = self._track_state(t, R, omega, rates_source, extrap_s, reason)
            if s is not None:
                return s
        if not nodes:
            return self._invalid_state(t, R, omega, rates_source, extrap_s, reason or "no_dvl")
        if i == 0:
            return self._invalid_state(t, R, omega, rates_source, extrap_s, reason or "before_dvl_history")
        k = nodes[i - 1]
        tau = (t - k.t) * 1e-9
        extrapolated = extrap_s > 0.0
        if i < len(nodes):
            # inside a committed segment: integrate the linear world velocity between the two nodes
            nxt = nodes[i]
            span = (nxt.t - k.t) * 1e-9
            c = 0.5 * tau * tau / span
            p = tuple(pk + tau * a + c * (b - a) for pk, a, b in zip(k.p, k.v_out, nxt.v_in, strict=True))
            dist = k.distance + tau * k.speed_out + c * (nxt.speed_in - k.speed_out)
            a = tau / span
            v_ping = tuple(x + a * (y - x) for x, y in zip(k.v_out, nxt.v_in, strict=True))
            valid_v = k.valid
            if valid_v:
                a = tau / span
                vb = tuple(x + a * (y - x) for x, y in zip(k.v_body, nxt.v_body, strict=True))
            else:
                vb = _ZERO3
            P = k.cov.position_cov(tau)
            Pv = k.cov.velocity_cov(tau)
        else:
            # past the newest DVL sample: hold its body velocity, rotated by the attitude of the ping
            extrapolated = True
            extrap_s = max(extrap_s, tau)
            t_exp = k.t_good + self._hold_ns
            if k.valid and t <= t_exp:
                valid_v = True
                vb = k.v_body
                u = k.v_body if k.u_body is None else k.u_body
                vw = g.mat3_apply(R, u) if R is not None else k.v_out
                p = tuple(pk + 0.5 * tau * (a + b) for pk, a, b in zip(k.p, k.v_out, vw, strict=True))
                dist = k.distance + tau * k.speed_out
                v_ping = vw
                P = k.cov.position_cov(tau)
                Pv = k.cov.velocity_cov(tau)
            elif k.valid:
                valid_v, vb, v_ping = False, _ZERO3, _ZERO3
                tau_e = (t_exp - k.t) * 1e-9
                p = tuple(pk + tau_e * a for pk, a in zip(k.p, k.v_out, strict=True))
                dist = k.distance + tau_e * k.speed_out
                P = k.cov.position_cov(tau_e)
                grow = (self.config.max_speed_mps * (tau - tau_e)) ** 2
                P[0] += grow
                P[4] += grow
                P[8] += grow
                vmax2 = self.config.max_speed_mps**2
                Pv = [vmax2, 0.0, 0.0, 0.0, vmax2, 0.0, 0.0, 0.0, vmax2]
            else:
                valid_v, vb, p, dist, v_ping = False, _ZERO3, k.p, k.distance, _ZERO3
                P = k.cov.position_cov(tau)
                Pv = k.cov.velocity_cov(tau)
            if reason is None and t - k.t > self._tol_ns:
                reason = "dvl_silent"
        coast = horizontal_sigma_m(P)  # nothing measured a velocity yet: all of it
        if k.p_good:
            nn, ne, ee = k.p_good
            coast = horizontal_sigma_m([P[0] - nn, P[1] - ne, 0.0, P[3] - ne, P[4] - ee, 0.0, 0.0, 0.0, 0.0])
        self._add_source_errors(P, k, p, tau, v_ping, R, dist)
        if reason is None and self.unanchored is not None:
            reason = self.unanchored  # a restart with no usable state: never silently from the origin
        if reason is None and horizontal_sigma_m(P) > self.config.max_position_sigma_m:
            reason = "position_sigma"  # 'valid' means the position is known within the configured limit
        depth = self._depth.at(t, self._aux_ns)
        if depth is not None:
            p = (p[0], p[1], depth)
            P[2] = P[5] = P[6] = P[7] = 0.0
            P[8] = self.config.depth_sigma_m**2
        altitude, alt_source, alt_sigma, grad = self._altitude_at(t)
        if R is None:
            roll = pitch = yaw = math.nan
            R_arr = np.full((3, 3), math.nan)
        else:
            roll, pitch, yaw = g.euler_zyx_fast(R)
            R_arr = np.array(R).reshape(3, 3)
        return NavState(
            stamp_ns=t,
            valid=reason is None,
            invalid_reason=reason,
            extrapolated=extrapolated,
            extrapolated_s=extrap_s,
            position_ned=np.array(p),
            position_cov=np.array(P).reshape(3, 3),
            roll=roll,
            pitch=pitch,
            yaw=yaw,
            R_world_body=R_arr,
            omega_body=np.array(omega),
            rates_source=rates_source,
            velocity_body=np.array(vb),
            velocity_valid=valid_v,
            velocity_cov=np.array(Pv).reshape(3, 3),
            altitude_m=altitude,
            altitude_source=alt_source,
            depth_m=depth,
            depth_source="depth_sensor" if depth is not None else "none",
            bottom_lock=k.lock,
            distance_travelled_m=dist,
            altitude_sigma_m=alt_sigma,
            velocity_source=k.vsrc if valid_v else "none",
            coast_sigma_m=coast,
            seafloor_gradient=grad,
        )

    def _altitude_at(self, t: int) -> tuple[float | None, str, float | None, tuple[float, float] | None]:
        """``(altitude_m, source, sigma_m, seafloor_gradient)`` at ``t`` by ``altitude_priority``; the
        gradient (d depth/d north, d depth/d east) is the source's seafloor plane's, None where the
        altitude is no plane's."""
        for source in self.config.altitude_priority:
            altitude = self._alt[source].at(t, self._aux_ns)
            if altitude is not None:
                if source == "altimeter":
                    # the plane's depth minus the depth the state itself carries at t: depth + altitude is
                    # then the plane, the depth sensor's noise cancels in what a consumer adds them to
                    floor_depth = self._alt_floor_depth.at(t, self._aux_ns)
                    depth = self._depth_smooth.at(t, self._aux_ns)
                    if floor_depth is not None and math.isfinite(floor_depth) and depth is not None:
                        altitude = max(floor_depth - depth, 0.0)
                sig = self._alt_sigma if source == "dvl" else self._alt_alt_sigma
                alt_sigma = sig.at(t, self._aux_ns)
                alt_sigma = alt_sigma if alt_sigma is not None and math.isfinite(alt_sigma) else None
                gn, ge = (h.at(t, self._aux_ns) for h in self._alt_grad[source])
                ok = alt_sigma is not None and gn is not None and ge is not None
                grad = (gn, ge) if ok and math.isfinite(gn) and math.isfinite(ge) else None
                return altitude, source, alt_sigma, grad
        return None, "none", None, None

    def _track_state(self, t, R, omega, rates_source, extrap_s, reason) -> NavState | None:
        """The state from fixes alone (:class:`~.filters.FixTrack`, see there for the numbers), or None
        where the track does not reach ``t`` (before its first fix). The depth is the depth sensor's (NaN,
        its variance NaN, without one: fixes are horizontal); the velocity is the chord's between the
        fixes around ``t`` (vertical unknown: 0 with variance ``max_speed_mps²``), valid from the second
        fix on; past the newest fix by more than ``nav_tolerance_s`` the state is invalid
        (``fix_silent``)."""
        r = self._track.at(t)
        if r is None:
            return None
        cfg = self.config
        p2, P2, v2, Pv2, dist, known, tau = r
        extrapolated = extrap_s > 0.0 or tau > 0.0
        extrap_s = max(extrap_s, tau)
        if reason is None and tau * 1e9 > self._tol_ns:
            reason = "fix_silent"
        P = np.full((3, 3), math.nan)
        P[0:2, 0:2] = P2
        P[0:2, 2] = P[2, 0:2] = 0.0
        if reason is None and horizontal_sigma_m(P.ravel().tolist()) > cfg.max_position_sigma_m:
            reason = "position_sigma"
        depth = self._depth.at(t, self._aux_ns)
        z = math.nan
        if depth is not None:
            z = depth
            P[2, 2] = cfg.depth_sigma_m**2
        Pw = np.zeros((3, 3))
        Pw[0:2, 0:2] = Pv2
        Pw[2, 2] = cfg.max_speed_mps**2
        if R is None:
            roll = pitch = yaw = math.nan
            R_arr = np.full((3, 3), math.nan)
            vb = np.zeros(3)
            Pv = np.full((3, 3), math.nan)
        else:
            roll, pitch, yaw = g.euler_zyx_fast(R)
            R_arr = np.array(R).reshape(3, 3)
            vb = R_arr.T @ np.array([v2[0], v2[1], 0.0]) if known else np.zeros(3)
            Pv = R_arr.T @ Pw @ R_arr  # body: Rᵀ Σ_w R
        altitude, alt_source, alt_sigma, grad = self._altitude_at(t)
        valid_v = bool(known and R is not None)
        return NavState(
            stamp_ns=t, valid=reason is None, invalid_reason=reason,
            extrapolated=extrapolated, extrapolated_s=extrap_s,
            position_ned=np.array([p2[0], p2[1], z]), position_cov=P,
            roll=roll, pitch=pitch, yaw=yaw, R_world_body=R_arr, omega_body=np.array(omega),
            rates_source=rates_source, velocity_body=np.asarray(vb, float), velocity_valid=valid_v,
            velocity_cov=Pv, altitude_m=altitude, altitude_source=alt_source,
            depth_m=depth, depth_source="depth_sensor" if depth is not None else "none",
            bottom_lock=False, distance_travelled_m=float(dist), altitude_sigma_m=alt_sigma,
            velocity_source="fixes" if valid_v else "none",
            coast_sigma_m=horizontal_sigma_m(P.ravel().tolist()), seafloor_gradient=grad,
        )  # fmt: skip

    def _add_source_errors(
        self, P: list[float], k: _Node, p: g.Vec3, tau: float, v: g.Vec3, R, dist: float
    ) -> None:
        """Add to the row-major position covariance ``P`` (m², in place) what the error sources the
        velocity filter cannot see make of the dead-reckoned position ``p`` at ``tau`` s after node ``k``,
        world velocity ``v`` (m/s) and attitude ``R`` there, path length ``dist`` (m) (see each setting)."""
        if k.src:
            nn, ne, ee = self._src.horizontal(k.src, p[0] - k.p[0], p[1] - k.p[1], tau)
            P[0] += nn
            P[1] += ne
            P[3] += ne
            P[4] += ee
        c = _xab_after(k, p)
        if c:  # the fixes' correlation of the two (see _fix_update): Var(a + b) = A + B + C + Cᵀ
            P[0] += 2.0 * c[0]
            P[1] += c[1] + c[2]
            P[3] += c[1] + c[2]
            P[4] += 2.0 * c[3]
        # a clock offset δt places the ping δt along the track: δp = -v δt
        c = self._clock_var
        P[0] += c * v[0] * v[0]
        P[1] += c * v[0] * v[1]
        P[3] += c * v[0] * v[1]
        P[4] += c * v[1] * v[1]
        R0 = self._R0
        if R is not None and R0 is not None and self._lever_var > 0.0:
            # lever-arm error δl: the false velocity R·(ω×δl) = d(R δl)/dt integrates to (R - R0)·δl
            dn = (R[0] - R0[0], R[1] - R0[1], R[2] - R0[2])
            de = (R[3] - R0[3], R[4] - R0[4], R[5] - R0[5])
            lv = self._lever_var
            nn = lv * (dn[0] * dn[0] + dn[1] * dn[1] + dn[2] * dn[2])
            ne = lv * (dn[0] * de[0] + dn[1] * de[1] + dn[2] * de[2])
            ee = lv * (de[0] * de[0] + de[1] * de[1] + de[2] * de[2])
            P[0] += nn
            P[1] += ne
            P[3] += ne
            P[4] += ee
        # a tilt error δ turns vertical motion Δz into horizontal error δ·Δz
        tz = self._tilt_var * (p[2] - self._pz0) ** 2
        # distance-proportional extra (dr_error_fraction, for sources not modelled)
        e = tz + (self.config.dr_error_fraction * dist) ** 2
        P[0] += e
        P[4] += e

    def _invalid_state(self, t, R, omega, rates_source, extrap_s, reason) -> NavState:
        if R is None:
            roll = pitch = yaw = math.nan
            R_arr = np.full((3, 3), math.nan)
        else:
            roll, pitch, yaw = g.euler_zyx_fast(R)
            R_arr = np.array(R).reshape(3, 3)
        depth = self._depth.at(t, self._aux_ns)
        return NavState(
            stamp_ns=t, valid=False, invalid_reason=reason,
            extrapolated=extrap_s > 0.0, extrapolated_s=extrap_s,
            position_ned=np.full(3, math.nan), position_cov=np.full((3, 3), math.nan),
            roll=roll, pitch=pitch, yaw=yaw, R_world_body=R_arr, omega_body=np.array(omega),
            rates_source=rates_source, velocity_body=np.zeros(3), velocity_valid=False,
            velocity_cov=np.full((3, 3), math.nan), altitude_m=None, altitude_source="none",
            depth_m=depth, depth_source="depth_sensor" if depth is not None else "none",
            bottom_lock=False, distance_travelled_m=0.0, coast_sigma_m=math.inf,
        )  # fmt: skip
