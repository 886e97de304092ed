"""The tracker's types: its error, its inputs and outputs (one ping's scan, a track's snapshot, the
step's result) and its configuration. No maths here; see :mod:`.tracking` for the whole picture.

Units: metres, radians, seconds, stamps in UTC nanoseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.errors import FlsightError

from .flow import NavKinematics

__all__ = [
    "TrackingInputError",
    "Measurement",
    "NavUncertainty",
    "FieldOfView",
    "Scan",
    "TrackState",
    "PredictionError",
    "Alert",
    "TrackerStep",
    "NavAidedConfig",
    "ConstantVelocityConfig",
    "CorridorConfig",
    "TrackerConfig",
]


class TrackingInputError(FlsightError, ValueError):
    """A scan, a measurement or a cost matrix cannot be used; the message says what is wrong.

    Fix the caller: stamps that increase from scan to scan, finite measurements with a positive
    definite 2x2 covariance, finite cost matrices.
    """


# --------------------------------------------------------------------------------------------
# Inputs and outputs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Measurement:
    """One detection as the tracker sees it.

    ``range_m`` (m) and ``azimuth_rad`` (rad, positive to starboard): the detection's centre on the polar
    image. ``covariance``: ``R``, the ``(2, 2)`` covariance of ``[range, azimuth]`` (m², m·rad, rad²).
    ``detection_index``: its index in the frame's detection list (to name it back), -1 if none.
    """

    range_m: float
    azimuth_rad: float
    covariance: np.ndarray
    detection_index: int = -1

    def __post_init__(self) -> None:
        R = np.asarray(self.covariance, float)
        if R.shape != (2, 2) or not np.all(np.isfinite(R)):
            raise TrackingInputError(f"Measurement covariance must be a finite 2x2, got {R.shape}: {R}")
        if not (math.isfinite(self.range_m) and math.isfinite(self.azimuth_rad) and self.range_m > 0):
            raise TrackingInputError(
                f"Measurement range {self.range_m} m / azimuth {self.azimuth_rad} rad not finite and positive"
            )
        if R[0, 0] <= 0 or R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0] <= 0:
            raise TrackingInputError(f"Measurement covariance is not positive definite: {R.tolist()}")
        object.__setattr__(self, "covariance", 0.5 * (R + R.T))

    @property
    def z(self) -> np.ndarray:
        """``[range_m, azimuth_rad]``, shape ``(2,)``."""
        return np.array([self.range_m, self.azimuth_rad])


@dataclass(frozen=True)
class NavUncertainty:
    """1-σ errors of the navigation the flow uses (what the nav-aided process noise is built from).

    ``velocity_sigma_mps``: each body-velocity axis (m/s). ``omega_sigma_radps``: each body rate
    (rad/s). ``altitude_sigma_m``: altitude (m). ``attitude_sigma_rad``: roll and pitch (rad).
    """

    velocity_sigma_mps: float = 0.01
    omega_sigma_radps: float = 0.002
    altitude_sigma_m: float = 0.05
    attitude_sigma_rad: float = 0.003


@dataclass(frozen=True)
class FieldOfView:
    """The polar image's extent: tracks predicted outside it are lost (they left the view).

    ``range_min_m``/``range_max_m`` (m) and ``azimuth_min_rad``/``azimuth_max_rad`` (rad, fan edges).
    """

    range_min_m: float
    range_max_m: float
    azimuth_min_rad: float
    azimuth_max_rad: float

    def contains(self, range_m, azimuth_rad) -> np.ndarray:
        """True where ``(range, azimuth)`` lies inside (edges inclusive); broadcasts."""
        r, a = np.asarray(range_m, float), np.asarray(azimuth_rad, float)
        return (
            (r >= self.range_min_m)
            & (r <= self.range_max_m)
            & (a >= self.azimuth_min_rad)
            & (a <= self.azimuth_max_rad)
        )


@dataclass(frozen=True)
class Scan:
    """Everything the tracker needs for one ping.

    ``stamp_ns``: the ping's time (UTC ns), strictly increasing from scan to scan. ``measurements``:
    this ping's detections (an empty tuple is the defined "no detection this ping": predict only).
    ``nav``: the vehicle's motion at this ping (:class:`~services.obstacle_tracker.flow.NavKinematics`),
    ``None`` when navigation is not valid for it. ``nav_sigma``: its uncertainty.
    ``field_of_view``: the image's extent (``None``: tracks are never lost for leaving it).
    ``position_ned``: body origin in the world (NED, m), only used to georeference alerts.
    """

    stamp_ns: int
    measurements: tuple[Measurement, ...] = ()
    nav: NavKinematics | None = None
    nav_sigma: NavUncertainty = field(default_factory=NavUncertainty)
    field_of_view: FieldOfView | None = None
    position_ned: np.ndarray | None = None


class TrackState(NamedTuple):
    """A track after one ping (a snapshot: immutable, later pings do not change it; a NamedTuple, which
    costs a fifth of a frozen dataclass to build, and the tracker builds one per track and ping).

    ``track_id``: stable id. ``status``: ``tentative`` | ``confirmed`` | ``lost`` (reported once, then
    removed). ``model``: ``nav_aided`` | ``constant_velocity``. ``range_m`` (m), ``azimuth_rad`` (rad):
    filtered position on the polar image; ``covariance``: its ``(2, 2)`` covariance (m², m·rad, rad²).
    ``range_rate_mps``, ``azimuth_rate_radps``: the rates of the last prediction (nav-aided: the flow;
    constant velocity: the state). ``hits``: updates with a detection; ``misses``: consecutive pings
    without; ``age``: pings since birth (1 at birth). ``nav_degraded``: the last prediction used the
    fallback model. ``measurement_index``: this ping's associated measurement (-1: none).
    ``height_m``: the nav-aided filter's estimate of the target's height above the seafloor (m; NaN
    for the constant-velocity baseline, which has none); ``height_sigma_m``: its 1-σ (m; NaN there too).
    """

    track_id: int
    status: Literal["tentative", "confirmed", "lost"]
    model: Literal["nav_aided", "constant_velocity"]
    range_m: float
    azimuth_rad: float
    covariance: np.ndarray
    range_rate_mps: float
    azimuth_rate_radps: float
    hits: int
    misses: int
    age: int
    nav_degraded: bool
    measurement_index: int
    height_m: float = math.nan
    height_sigma_m: float = math.nan


class PredictionError(NamedTuple):
    """One confirmed-track update: how far the one-ping-ahead prediction was from its detection.

    ``error_m``: distance in the fan plane (m, ``x = d sin δ``, ``y = d cos δ``). ``nav_degraded``: the
    prediction used the fallback model. ``stamp_ns``: the ping. ``predicted_range_m`` (m),
    ``predicted_azimuth_rad`` (rad): the one-ping-ahead prediction itself (to score it against a ground
    truth). ``measurement_index``: the associated measurement's index in the scan.
    """

    stamp_ns: int
    track_id: int
    error_m: float
    nav_degraded: bool
    predicted_range_m: float = math.nan
    predicted_azimuth_rad: float = math.nan
    measurement_index: int = -1


@dataclass(frozen=True)
class Alert:
    """A confirmed track predicted to enter the vehicle's path corridor within the horizon.

    ``time_to_corridor_s`` (s, 0 if inside now). ``position_body_m``: the target's predicted position
    when it enters, in the body frame (FRD, m) of that future time. ``position_ned_m``: the target's
    (still) world position (NED, m), ``None`` when the scan carries no ``position_ned``.
    ``severity``: ``warning`` within half the horizon, ``caution`` beyond. ``time_to_closest_approach_s``
    (s) and ``closest_approach_m`` (m, from the body origin): the first minimum of the target's distance
    along the same prediction (NaN where not computed).
    """

    stamp_ns: int
    track_id: int
    time_to_corridor_s: float
    position_body_m: np.ndarray
    position_ned_m: np.ndarray | None
    severity: Literal["caution", "warning"]
    time_to_closest_approach_s: float = math.nan
    closest_approach_m: float = math.nan


class TrackerStep(NamedTuple):
    """What one :meth:`Tracker.step` produced (a NamedTuple, built once a ping: cheaper than a frozen
    dataclass).

    ``tracks``: every live track plus those lost at this ping (status ``lost``), by id. ``alerts``:
    from the alerter (empty without one or without valid navigation). ``prediction_errors``: this
    ping's confirmed-track updates. ``unassigned_measurements``: indices into ``scan.measurements``
    that no existing track took (they started tentative tracks).
    """

    stamp_ns: int
    tracks: tuple[TrackState, ...]
    alerts: tuple[Alert, ...]
    prediction_errors: tuple[PredictionError, ...]
    unassigned_measurements: tuple[int, ...]

    @property
    def confirmed(self) -> tuple[TrackState, ...]:
        return tuple(t for t in self.tracks if t.status == "confirmed")


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NavAidedConfig(_Config):
    """Settings of the navigation-aided predictor (paper 000's process model in an EKF)."""

    target_height_m: float = Field(
        0.0, ge=0, description="Height above the seafloor (m) every target is assumed to have (0: on it)."
    )
    target_height_sigma_m: float = Field(
        0.5, gt=0, description="1-σ prior spread of a new target's height about that (m): P₀ of h."
    )
    height_noise_m2ps: float = Field(
        1e-4, ge=0, description="Random walk of the height state, q_h (m²/s): Q_hh = q_h·dt."
    )
    range_noise_m2ps: float = Field(
        1e-4, ge=0, description="Floor of the process noise on range, q_d (m²/s): Q += q_d·dt."
    )
    azimuth_noise_rad2ps: float = Field(
        2e-6, ge=0, description="Floor of the process noise on azimuth, q_δ (rad²/s): Q += q_δ·dt."
    )
    fallback_range_rate_sigma_mps: float = Field(
        0.3, gt=0, description="Fallback (no navigation): 1-σ of the held range rate (m/s)."
    )
    fallback_azimuth_rate_sigma_radps: float = Field(
        0.1, gt=0, description="Fallback (no navigation): 1-σ of the held azimuth rate (rad/s)."
    )
    rk4_steps: int = Field(1, ge=1, description="RK4 steps of the flow over one ping.")


class ConstantVelocityConfig(_Config):
    """Settings of the constant-velocity baseline in the polar image (state [d, δ, ḋ, δ̇])."""

    range_accel_density: float = Field(
        0.05, gt=0, description="White-acceleration spectral density on range, q_d (m²/s³)."
    )
    azimuth_accel_density: float = Field(
        0.01, gt=0, description="White-acceleration spectral density on azimuth, q_δ (rad²/s³)."
    )
    initial_range_rate_sigma_mps: float = Field(
        1.5, gt=0, description="1-σ of the range rate of a new track (m/s); its mean is 0."
    )
    initial_azimuth_rate_sigma_radps: float = Field(
        0.3, gt=0, description="1-σ of the azimuth rate of a new track (rad/s); its mean is 0."
    )


class CorridorConfig(_Config):
    """The vehicle's path corridor: the box it sweeps, along its current velocity."""

    width_m: float = Field(3.0, gt=0, description="Full width of the corridor across the velocity (m).")
    depth_band_m: tuple[float, float] = Field(
        (-1.5, 1.5),
        description="Vertical band (m, positive down, relative to the body origin) that counts as in the "
        "path: [upper, lower].",
    )
    reach_m: float = Field(
        2.0, gt=0, description="Along-velocity extent ahead of the body origin that the vehicle occupies (m)."
    )
    horizon_s: float = Field(20.0, gt=0, description="How far ahead targets are predicted (s).")
    step_s: float = Field(0.1, gt=0, description="Time step of that prediction (s); finer if reach needs it.")

    @model_validator(mode="after")
    def _band_ordered(self) -> CorridorConfig:
        lo, hi = self.depth_band_m
        if not lo < hi:
            raise ValueError(
                f"depth_band_m must be [upper, lower] with upper < lower, got {self.depth_band_m}"
            )
        return self


class TrackerConfig(_Config):
    """A whole tracker, wired by declaration (:func:`build_tracker`)."""

    model: Literal["nav_aided", "constant_velocity"] = Field(
        "nav_aided",
        description="Process model: paper 000's theoretical flow, or the constant-velocity baseline.",
    )
    nav_aided: NavAidedConfig = Field(default_factory=NavAidedConfig, description="Nav-aided predictor.")
    constant_velocity: ConstantVelocityConfig = Field(
        default_factory=ConstantVelocityConfig, description="Constant-velocity baseline."
    )
    gate_probability: float = Field(
        0.99, gt=0, lt=1, description="Probability mass of the Mahalanobis gate (χ², 2 dof)."
    )
    confirm_hits: int = Field(3, ge=1, description="M: hits that confirm a tentative track ...")
    confirm_window: int = Field(4, ge=1, description="N: ... within its first N pings.")
    max_misses: int = Field(3, ge=1, description="K: consecutive misses that lose a confirmed track.")
    corridor: CorridorConfig | None = Field(None, description="Path corridor for alerts (None: no alerts).")

    @model_validator(mode="after")
    def _m_of_n(self) -> TrackerConfig:
        if self.confirm_hits > self.confirm_window:
            raise ValueError(
                f"confirm_hits (M={self.confirm_hits}) must not exceed "
                f"confirm_window (N={self.confirm_window})"
            )
        return self
