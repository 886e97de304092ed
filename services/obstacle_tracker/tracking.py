"""Tracking of still targets on the polar sonar image: filters, association, track management, alerts.

Paper 000 ends with "a Kalman filtering, in progress today" whose prediction step is its process model
(the theoretical optical flow of eq. 7-15). This module is that filter, assembled from parts declared
by the caller, as in Stone Soup's ``tracker/simple.py``::

    tracker = Tracker(
        predictor=NavAidedPredictor(mount),          # or ConstantVelocityPredictor(): the baseline
        associator=GlobalNearestNeighbour(gate_chi2=chi2_gate_2dof(0.99)),
        initiator=MOfNInitiator(confirm_hits=3, window=4),
        deleter=MissDeleter(max_misses=3),
        alerter=CorridorAlerter(mount, CorridorConfig()),   # optional
    )
    step = tracker.step(Scan(stamp_ns, measurements, nav=nav))   # nav=None: no valid navigation

**Nav-aided filter: an EKF**, state ``x = [d, δ, h]``: slant range (m) and azimuth (rad, positive to
starboard) of the target on the polar image, and its height ``h`` above the seafloor (m). Prediction
over ``dt`` is :func:`~services.obstacle_tracker.flow.predict_polar` (paper eq. 15 integrated: the
target placed on the plane ``h`` above the seafloor, moved with ``ṁ = -ω × m - v``, re-projected);
``h`` is constant. ``F``'s ``(d, δ)`` block is the flow's analytic Jacobian, its height column the
difference of the same flow at ``h`` and ``h - 1 mm`` (one vectorised call on ``2n`` targets). EKF
rather than UKF: the process model already comes with the exact derivative of its discrete map, so
the EKF costs one vectorised flow call for all tracks, where a UKF would need seven sigma points per
track for no gain with a nearly linear one-ping map (a rigid motion of the plane; its curvature over
one ping is far below the detector's noise). The measurement is a detection's ``(d, δ)``: ``H = [I 0]``.

Unknown height, moving targets (model choice). A still target is still in the world; what makes its
image move unlike the seafloor's is its height (a moored mine, the top of a large object), so the
height is *estimated* instead of inflating the process noise of every track: a new track starts at
``h = target_height_m`` with spread ``target_height_sigma_m``, and the flow's mismatch over the pings
(observable through ``F``'s height column) moves ``h``. The position itself then carries only the
navigation's errors, so the filter averages the detector's centroid noise over many pings. The
height is clipped, for the flow only, to keep the plane at least 0.2 m below the sonar.

Process noise of the nav-aided filter (per prediction, ``dt`` seconds; ``J = ∂(d', δ')/∂m'`` the polar
projection's Jacobian at the predicted body-frame position ``m'``), on ``(d, δ)``:

* velocity error ``σ_v`` (m/s, each body axis): ``δm = -δv dt`` → ``Q_v = σ_v² dt² J Jᵀ``;
* body-rate error ``σ_ω`` (rad/s): ``δm = -δω × m dt = [m]ₓ δω dt`` → ``Q_ω = σ_ω² dt² J [m]ₓ[m]ₓᵀ Jᵀ``;
* altitude error ``σ_alt`` and roll/pitch error ``σ_att`` (which moves the plane under a point at
  horizontal distance ``ρ`` by ``ρ σ_att``) act as a height error: with ``c = ∂(d', δ')/∂h`` (``F``'s
  height column over this step) ``Q_alt = (σ_alt² + ρ² σ_att²) c cᵀ``;
* a floor ``diag(q_d, q_δ) dt`` for what no model holds (an extended target's centroid drifting);

and ``q_h dt`` on the height (a slow random walk: an extended target's echo moves over it).

Without valid navigation for a ping (``Scan.nav is None``), or where the flow has no solution for a
track (its ray meets no seafloor), the nav-aided filter predicts with its **fallback**: constant
velocity in the image at the last rates ``(ḋ, δ̇)`` the flow gave that track, with ``F = I`` and
``Q = diag(σ_ḋ², σ_δ̇², q_h/dt) dt²``, and the track is marked ``nav_degraded``.

**Baseline: constant velocity in the polar image** (linear Kalman filter), state
``[d, δ, ḋ, δ̇]``, continuous white-noise acceleration of spectral densities ``q_d`` (m²/s³) and
``q_δ`` (rad²/s³). Polar rather than fan-plane ``(x, y)`` so that both filters share the measurement
space, ``H`` and the gate, and differ only in the process model.

Both filters are run over **all tracks at once**: the Kalman equations of filterpy's
``kalman.predict`` and ``kalman.update`` (``P = F P Fᵀ + Q``; Joseph-form update) in batched numpy
with a closed-form 2x2 innovation inverse, which the tests check against filterpy's ``KalmanFilter``
track by track. filterpy's per-call overhead (tens of µs per filter and call) dominated the update
cost with one filter object per track.

Association: Mahalanobis gate ``yᵀS⁻¹y ≤ γ`` (χ² with 2 degrees of freedom, :func:`chi2_gate_2dof`),
then one global assignment over all tracks and detections (:func:`solve_assignment`, the shortest
augmenting path form of the Hungarian / Jonker-Volgenant algorithm, pure numpy; split into clusters of
gated pairs, small ones solved by its plain-float twin), with "not assigned" allowed at the gate's cost.
Track management: a detection no track takes starts a *tentative* track;
``M`` hits in its first ``N`` pings confirm it, else it is dropped; a *confirmed* track is *lost* after
``K`` consecutive misses or when it is predicted out of the field of view (reported once as lost, then
removed). A ping without detections is a defined step: every track is predicted and takes a miss.
Track ids count up from 0 and are never reused.

Metric (the demo's): :attr:`Tracker.prediction_errors_m`, for every update of a confirmed track, the
distance in the fan plane (``x = d sin δ``, ``y = d cos δ``, m) between the filter's one-ping-ahead
prediction and the detection associated with it.

Units: metres, radians, seconds, stamps in UTC nanoseconds. Frames: body FRD, world NED, sonar frame
as in :mod:`services.common.geometry`. Nothing here imports the transport.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.errors import FlsightError
from services.common.geometry import (
    SonarMount,
    effective_region,
    mat3_apply_transpose,
    so3_exp,
)

from .detection import Detection
from .flow import (
    FlowInputError,
    FlowStep,
    NavKinematics,
    flow_step,
    predict_polar_one,
    predict_polar_step,
    theoretical_flow,
)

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
    "Association",
    "NavAidedConfig",
    "ConstantVelocityConfig",
    "CorridorConfig",
    "TrackerConfig",
    "NavAidedPredictor",
    "ConstantVelocityPredictor",
    "GlobalNearestNeighbour",
    "MOfNInitiator",
    "MissDeleter",
    "CorridorAlerter",
    "Tracker",
    "build_tracker",
    "chi2_gate_2dof",
    "solve_assignment",
    "measurements_from_detections",
    "inside_effective_region",
    "nav_from_state",
    "fan_plane_distance_m",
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
    for the constant-velocity baseline, which has none).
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
    ``severity``: ``warning`` within half the horizon, ``caution`` beyond.
    """

    stamp_ns: int
    track_id: int
    time_to_corridor_s: float
    position_body_m: np.ndarray
    position_ned_m: np.ndarray | None
    severity: Literal["caution", "warning"]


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


# --------------------------------------------------------------------------------------------
# Small functions
# --------------------------------------------------------------------------------------------


def chi2_gate_2dof(probability: float) -> float:
    """The χ² quantile with 2 degrees of freedom: ``-2 ln(1 - p)`` (exact; e.g. 0.99 → 9.21)."""
    p = float(probability)
    if not 0.0 < p < 1.0:
        raise TrackingInputError(f"gate probability must be in (0, 1), got {probability}")
    return -2.0 * math.log1p(-p)


def fan_plane_distance_m(range_a, azimuth_a, range_b, azimuth_b) -> np.ndarray:
    """Distance (m) in the fan plane between polar points: ``x = d sin δ``, ``y = d cos δ`` (paper eq. 1)."""
    ra, aa = np.asarray(range_a, float), np.asarray(azimuth_a, float)
    rb, ab = np.asarray(range_b, float), np.asarray(azimuth_b, float)
    return np.hypot(ra * np.sin(aa) - rb * np.sin(ab), ra * np.cos(aa) - rb * np.cos(ab))


def _fan_plane_distance_one(range_a: float, azimuth_a: float, range_b: float, azimuth_b: float) -> float:
    """:func:`fan_plane_distance_m` of one pair of points, in plain floats."""
    return math.hypot(
        range_a * math.sin(azimuth_a) - range_b * math.sin(azimuth_b),
        range_a * math.cos(azimuth_a) - range_b * math.cos(azimuth_b),
    )


def _mark_left_view(tracks: list[_Track], fov: FieldOfView) -> None:
    """Set each track's ``left_view``: its predicted ``(d, δ)`` lies outside ``fov`` (plain floats for a
    few tracks, one :meth:`FieldOfView.contains` call for many)."""
    if len(tracks) <= _FEW_TRACKS:
        r0, r1, a0, a1 = fov.range_min_m, fov.range_max_m, fov.azimuth_min_rad, fov.azimuth_max_rad
        for t in tracks:
            r, a = t.x_list()[:2]
            t.left_view = not (r0 <= r <= r1 and a0 <= a <= a1)
        return
    X = np.array([t.x[:2] for t in tracks])
    for t, ok in zip(tracks, fov.contains(X[:, 0], X[:, 1]).tolist(), strict=True):
        t.left_view = not ok


def measurements_from_detections(
    detections: Sequence[Detection],
    range_resolution_m: float,
    azimuths_rad: np.ndarray,
    tile_rows: int,
    tile_cols: int,
    sigma_tiles: float = 1.0 / math.sqrt(12.0),
) -> tuple[Measurement, ...]:
    """Measurements with ``R`` from the detector's tile size.

    A detection's centre is known to within its tiles: ``σ_d = sigma_tiles · tile_rows · ε_r`` (m) and
    ``σ_δ = sigma_tiles · tile_cols · Δa`` (rad), ``Δa`` the beam spacing at the detection's column.
    The default ``1/√12`` is the spread of a point uniform over one tile. ``range_resolution_m``: ``ε_r``
    (m); ``azimuths_rad``: the frame's beam azimuths (rad); ``tile_rows``/``tile_cols``: the detector's.
    """
    az = np.asarray(azimuths_rad, float)
    spacing = np.abs(np.gradient(az)) if az.size > 1 else np.ones(1)
    out = []
    for k, det in enumerate(detections):
        col = int(np.clip(round(det.col), 0, az.size - 1))
        s_r = sigma_tiles * tile_rows * range_resolution_m
        s_a = sigma_tiles * tile_cols * float(spacing[col])
        out.append(Measurement(det.range_m, det.azimuth_rad, np.diag([s_r * s_r, s_a * s_a]), k))
    return tuple(out)


def inside_effective_region(
    range_m, azimuth_rad, nav: NavKinematics, mount: SonarMount, vertical_width_rad: float, margin_m: float
) -> np.ndarray:
    """True where a detection lies ``margin_m`` (m) or more inside its beam's effective region.

    The edges of the region (``r_emin``, ``r_emax`` per beam, from
    :func:`services.common.geometry.effective_region` with the full pose: paper 001 eq. 5-6
    generalised) are where the seafloor's echo begins and fades; the detector flags them (they are not
    Rayleigh), but they move with the vehicle, not with the seafloor, so they are no still target:
    drop such detections before tracking.
    """
    r = np.asarray(range_m, float)
    a = np.asarray(azimuth_rad, float)
    R_wb = nav.rotation
    h_sonar = nav.altitude_m - (R_wb @ mount.lever_arm)[2]
    r_emin, r_emax, _, _ = effective_region(h_sonar, R_wb @ mount.rotation, a, vertical_width_rad)
    return (r >= r_emin + margin_m) & (r <= r_emax - margin_m)


def nav_from_state(state) -> tuple[NavKinematics | None, NavUncertainty]:
    """The flow's inputs from a navigation ``NavState`` (services.navigation.core), duck-typed.

    ``None`` for the kinematics when the state is not valid, has no velocity or no altitude: the
    tracker then predicts with its fallback. The uncertainty takes the velocity's from the state's
    covariance (root of the largest diagonal term) and defaults for the rest.
    """
    ok = bool(state.valid) and bool(state.velocity_valid) and state.altitude_m is not None
    sigma_v = float(np.sqrt(np.max(np.diag(np.asarray(state.velocity_cov, float)))))
    sigma = NavUncertainty(velocity_sigma_mps=sigma_v if math.isfinite(sigma_v) else 0.1)
    if not ok or not (state.altitude_m > 0):
        return None, sigma
    try:
        nav = NavKinematics(
            roll=state.roll,
            pitch=state.pitch,
            yaw=state.yaw,
            omega_body=state.omega_body,
            velocity_body=state.velocity_body,
            altitude_m=float(state.altitude_m),
        )
    except FlowInputError:
        return None, sigma
    return nav, sigma


# --------------------------------------------------------------------------------------------
# Optimal assignment (Hungarian / Jonker-Volgenant shortest augmenting path), pure numpy
# --------------------------------------------------------------------------------------------


def solve_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment of rows to columns of a finite ``(n, m)`` cost matrix.

    Every row is assigned if ``n <= m`` (every column otherwise), each column at most once, with the
    least total cost. Returns ``(rows, cols)``, index arrays sorted by row (like scipy's
    ``linear_sum_assignment``). Shortest augmenting paths with dual potentials ``u, v`` (Kuhn-Munkres in
    the Jonker-Volgenant form): each row is added by a Dijkstra search on reduced costs
    ``c_ij - u_i - v_j >= 0``, vectorised over columns; O(n² m).
    """
    C = np.asarray(cost, float)
    if C.ndim != 2:
        raise TrackingInputError(f"cost matrix must be 2-D, got shape {C.shape}")
    if C.size and not np.all(np.isfinite(C)):
        raise TrackingInputError("cost matrix holds a non-finite value; use a large finite cost instead")
    if C.shape[0] == 0 or C.shape[1] == 0:
        return np.zeros(0, int), np.zeros(0, int)
    transposed = C.shape[0] > C.shape[1]
    if transposed:
        C = C.T
    n, m = C.shape
    u = np.zeros(n + 1)
    v = np.zeros(m + 1)
    p = np.zeros(m + 1, int)  # p[j]: row (1-based) assigned to column j; column 0 is the virtual start
    way = np.zeros(m + 1, int)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            free = ~used
            free[0] = False
            cur = C[i0 - 1] - u[i0] - v[1:]  # reduced costs from row i0 to every column
            better = free[1:] & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            cand = np.where(free, minv, np.inf)
            j1 = int(np.argmin(cand))
            delta = cand[j1]
            u[p[used]] += delta  # dual update along the tree
            v[used] -= delta
            minv[free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:  # augment along the path
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    cols = np.nonzero(p[1:])[0]
    rows = p[1:][cols] - 1
    if transposed:
        rows, cols = cols, rows
    order = np.argsort(rows)
    return rows[order], cols[order]


def _solve_assignment_few(cost: list[list[float]]) -> list[tuple[int, int]]:
    """:func:`solve_assignment` on a small finite cost matrix of nested lists, in plain floats: the same
    algorithm step for step (first of equal minima, same dual updates), so the same assignment, as
    ``(row, col)`` pairs sorted by row. For a cluster of a few tracks, where numpy's per-call cost in
    the O(n²m) inner loop is most of the time."""
    transposed = len(cost) > len(cost[0])
    C = [list(col) for col in zip(*cost, strict=True)] if transposed else cost
    n, m = len(C), len(C[0])
    inf = math.inf
    u = [0.0] * (n + 1)
    v = [0.0] * (m + 1)
    p = [0] * (m + 1)  # p[j]: row (1-based) assigned to column j; column 0 is the virtual start
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [inf] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0 = p[j0]
            row, u_i0 = C[i0 - 1], u[i0]
            delta, j1 = inf, 0
            for j in range(1, m + 1):
                if not used[j]:
                    cur = row[j - 1] - u_i0 - v[j]  # reduced cost from row i0 to column j
                    if cur < minv[j]:
                        minv[j] = cur
                        way[j] = j0
                    if minv[j] < delta:
                        delta, j1 = minv[j], j
            for j in range(m + 1):  # dual update along the tree
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                elif j:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:  # augment along the path
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    pairs = [(p[j] - 1, j - 1) for j in range(1, m + 1) if p[j]]
    if transposed:
        pairs = [(c, r) for r, c in pairs]
    pairs.sort()
    return pairs


# --------------------------------------------------------------------------------------------
# Association
# --------------------------------------------------------------------------------------------


class Association(NamedTuple):
    """Result of one association: ``pairs`` ``(track_index, measurement_index)``; ``d2``: the
    ``(n_tracks, n_measurements)`` squared Mahalanobis distances; unassigned indices on both sides (a
    NamedTuple, built once a ping: cheaper than a frozen dataclass)."""

    pairs: tuple[tuple[int, int], ...]
    d2: np.ndarray
    unassigned_tracks: tuple[int, ...]
    unassigned_measurements: tuple[int, ...]


def mahalanobis_d2(z_pred: np.ndarray, S_pred: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``d²_ij = y_ijᵀ (S_i + R_j)⁻¹ y_ij``, ``y_ij = z_j - ẑ_i``: ``(n, 2)``, ``(n, 2, 2)``, ``(m, 2)``,
    ``(m, 2, 2)`` → ``(n, m)`` (closed-form 2x2 inverse)."""
    y = z[None, :, :] - z_pred[:, None, :]
    S = S_pred[:, None, :, :] + R[None, :, :, :]
    a, b, c = S[..., 0, 0], 0.5 * (S[..., 0, 1] + S[..., 1, 0]), S[..., 1, 1]
    det = a * c - b * b
    y0, y1 = y[..., 0], y[..., 1]
    return (c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / det  # yᵀ S⁻¹ y, S⁻¹ = [[c, -b], [-b, a]]/det


class GlobalNearestNeighbour:
    """Gated global nearest neighbour: the assignment of least total ``d²`` (not greedy).

    ``gate_chi2``: pairs with ``d² > gate_chi2`` are never made (:func:`chi2_gate_2dof` gives it from a
    probability). Leaving a track or a detection unassigned costs ``gate_chi2`` each, so a pair is only
    made where it beats leaving both free; the choice over all tracks and detections at once is
    :func:`solve_assignment` on the square matrix ``[[D², G_t], [G_m, 0]]`` (``G`` diagonal at the gate).
    """

    def __init__(self, gate_chi2: float = 9.21) -> None:
        if not (math.isfinite(gate_chi2) and gate_chi2 > 0):
            raise TrackingInputError(f"gate_chi2 must be a positive number, got {gate_chi2}")
        self.gate_chi2 = float(gate_chi2)

    def associate(self, z_pred, S_pred, z, R) -> Association:
        """Associate predicted measurements ``ẑ (n, 2)`` with covariances ``HPHᵀ (n, 2, 2)`` to
        measurements ``z (m, 2)`` with ``R (m, 2, 2)`` (numpy arrays or nested lists of floats).

        Tracks and detections are first split into clusters linked by gated pairs; each cluster is
        solved on its own (the global optimum is the union of the clusters' optima, since no pair links
        two clusters), a lone pair directly, larger clusters by :func:`solve_assignment`.
        """
        n, m = len(z_pred), len(z)
        if n == 0 or m == 0:
            return Association((), np.zeros((n, m)), tuple(range(n)), tuple(range(m)))
        if n * m <= _FEW_PAIRS:  # plain floats: numpy's per-call cost outweighs a few pairs' arithmetic
            d2_rows = _mahalanobis_d2_few(_as_lists(z_pred), _as_lists(S_pred), _as_lists(z), _as_lists(R))
            d2 = np.array(d2_rows)
            pairs = _distinct_row_minima_few(d2_rows, self.gate_chi2)
            ok = None
        else:
            z_pred, S_pred, z, R = np.asarray(z_pred), np.asarray(S_pred), np.asarray(z), np.asarray(R)
            d2 = mahalanobis_d2(z_pred, S_pred, z, R)
            ok = np.isfinite(d2) & (d2 <= self.gate_chi2)
            pairs = _distinct_row_minima(d2, ok)
        if pairs is None:
            if ok is None:
                ok = np.isfinite(d2) & (d2 <= self.gate_chi2)
            pairs = self._by_clusters(d2, ok)
        pairs.sort()
        return Association(tuple(pairs), d2, _left_over(n, pairs, 0), _left_over(m, pairs, 1))

    def _by_clusters(self, d2, ok) -> list[tuple[int, int]]:
        """Each cluster solved on its own: a lone pair directly, a small cluster in plain floats
        (:meth:`_solve_cluster_few`, up to ``_FEW_CLUSTER_COSTS`` cost entries), a large one by
        :meth:`_solve_cluster`."""
        pairs: list[tuple[int, int]] = []
        for tracks, meas in _clusters(ok):
            if len(tracks) == 1 and len(meas) == 1:
                pairs.append((tracks[0], meas[0]))
            elif len(tracks) * (len(meas) + len(tracks)) <= _FEW_CLUSTER_COSTS:
                sub = d2[tracks][:, meas].tolist()
                best = _distinct_row_minima_few(sub, self.gate_chi2)
                if best is None:
                    best = self._solve_cluster_few(sub)
                pairs.extend((tracks[i], meas[j]) for i, j in best)
            else:
                sub = _distinct_row_minima(d2[np.ix_(tracks, meas)], ok[np.ix_(tracks, meas)])
                if sub is not None:
                    pairs.extend((tracks[i], meas[j]) for i, j in sub)
                else:
                    pairs.extend(self._solve_cluster(d2, ok, tracks, meas))
        return pairs

    def _solve_cluster_few(self, d2: list[list[float]]) -> list[tuple[int, int]]:
        """:meth:`_solve_cluster` on one cluster's ``d²`` (nested lists, the cluster's own indices), in
        plain floats (:func:`_solve_assignment_few`): the same cost matrix ``[D² | 2γ·I]``."""
        gate = self.gate_chi2
        big = 4.0 * gate + 1.0  # worse than any dummy (2·gate): never chosen
        n, m = len(d2), len(d2[0])
        C = []
        for i, row in enumerate(d2):
            dummies = [big] * n
            dummies[i] = 2.0 * gate  # track i unassigned
            C.append([v if v <= gate else big for v in row] + dummies)
        return [(i, j) for i, j in _solve_assignment_few(C) if j < m and d2[i][j] <= gate]

    def _solve_cluster(self, d2, ok, tracks: list[int], meas: list[int]) -> list[tuple[int, int]]:
        """Optimal assignment inside one cluster, "unassigned" allowed at the gate's cost on each side.

        Total cost ``Σ_pairs d² + γ·(unassigned tracks + unassigned detections)`` equals
        ``Σ_pairs (d² - 2γ) + const``, so the rectangular matrix ``[D² | 2γ·I]`` (one dummy column per
        track, detections left over for free) has the same optimum as the square ``[[D², γI], [γI, 0]]``
        with fewer rows to augment.
        """
        gate = self.gate_chi2
        big = 4.0 * gate + 1.0  # worse than any dummy (2·gate): never chosen
        n, m = len(tracks), len(meas)
        sub_ok = ok[np.ix_(tracks, meas)]
        C = np.full((n, m + n), big)
        C[:, :m] = np.where(sub_ok, d2[np.ix_(tracks, meas)], big)
        C[np.arange(n), m + np.arange(n)] = 2.0 * gate  # track i unassigned
        rows, cols = solve_assignment(C)
        return [(tracks[i], meas[j]) for i, j in zip(rows, cols, strict=True) if j < m and sub_ok[i, j]]


def _distinct_row_minima(d2: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]] | None:
    """The optimal pairs when every track's nearest gated detection is a different one, else ``None``.

    In :class:`GlobalNearestNeighbour`'s cost a gated pair (``d² <= γ``) always beats leaving both free
    (``2γ``), so each track's own best is its least gated ``d²``; when no two tracks share that
    detection, taking each track's best is feasible and attains the sum of per-track lower bounds,
    hence optimal (ties between equal minima may pick either)."""
    masked = np.where(ok, d2, np.inf)
    best = np.argmin(masked, axis=1)
    rows = np.nonzero(ok[np.arange(len(best)), best])[0].tolist()
    cols = best[rows].tolist()
    if len(set(cols)) != len(cols):
        return None
    return list(zip(rows, cols, strict=True))


def _left_over(n: int, pairs: list[tuple[int, int]], side: int) -> tuple[int, ...]:
    """The indices ``0..n-1`` that no pair holds on its ``side`` (0: tracks, 1: measurements), in order."""
    if len(pairs) == n:  # every index is taken (each appears in at most one pair)
        return ()
    taken = {p[side] for p in pairs}
    return tuple([i for i in range(n) if i not in taken])


def _as_lists(a) -> list:
    """Nested lists of floats from an array or from nested lists (returned as they are)."""
    return a.tolist() if isinstance(a, np.ndarray) else a


# Up to this many cost entries (n·(m + n)), a cluster is solved in plain floats: timeit on the 2-core VM,
# square clusters, plain against numpy: 2 tracks 12 vs 175 us, 8 tracks 94 vs 770 us, 24 tracks 1.4 vs
# 4.7 ms (numpy pays ~10 calls per inner step whatever the size).
_FEW_CLUSTER_COSTS = 1200
_FEW_PAIRS = 64  # up to this many track-detection pairs, the association's d² and row minima in plain floats


def _mahalanobis_d2_few(z_pred: list, S_pred: list, z: list, R: list) -> list[list[float]]:
    """:func:`mahalanobis_d2` in plain floats, nested lists in and out (a few tracks and detections);
    ``inf`` where ``S_i + R_j`` is singular."""
    out = []
    for (p0, p1), S in zip(z_pred, S_pred, strict=True):
        (s00, s01), (s10, s11) = S
        row = []
        for (z0, z1), ((r00, r01), (r10, r11)) in zip(z, R, strict=True):
            a, b, c = s00 + r00, 0.5 * ((s01 + r01) + (s10 + r10)), s11 + r11
            det = a * c - b * b
            y0, y1 = z0 - p0, z1 - p1
            row.append((c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / det if det != 0.0 else math.inf)
        out.append(row)
    return out


def _distinct_row_minima_few(d2: list[list[float]], gate: float) -> list[tuple[int, int]] | None:
    """:func:`_distinct_row_minima` on nested lists, the gate ``d² <= gate`` applied here."""
    pairs = []
    taken = set()
    for i, row in enumerate(d2):
        best, best_j = math.inf, -1
        for j, v in enumerate(row):
            if v <= gate and v < best:  # the first of equal minima, as numpy's argmin
                best, best_j = v, j
        if best_j >= 0:
            if best_j in taken:
                return None
            taken.add(best_j)
            pairs.append((i, best_j))
    return pairs


def _clusters(ok: np.ndarray) -> list[tuple[list[int], list[int]]]:
    """Connected components of the bipartite gate graph ``ok (n, m)`` that hold at least one pair:
    ``(track indices, measurement indices)`` each."""
    n, m = ok.shape
    parent = list(range(n + m))  # union-find over tracks 0..n-1 and measurements n..n+m-1

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    ti, mj = np.nonzero(ok)
    lone = (ok.sum(axis=1)[ti] == 1) & (ok.sum(axis=0)[mj] == 1)  # a pair that is a cluster on its own
    groups: dict[int, tuple[list[int], list[int]]] = {  # keyed -1 - i: apart from the union-find roots
        -1 - i: ([i], [j]) for i, j in zip(ti[lone].tolist(), mj[lone].tolist(), strict=True)
    }
    ti, mj = ti[~lone], mj[~lone]
    for i, j in zip(ti.tolist(), mj.tolist(), strict=True):
        a, b = find(i), find(n + j)
        if a != b:
            parent[a] = b
    for i in sorted(set(ti.tolist())):
        groups.setdefault(find(i), ([], []))[0].append(i)
    for j in sorted(set(mj.tolist())):
        groups.setdefault(find(n + j), ([], []))[1].append(j)
    return list(groups.values())


# --------------------------------------------------------------------------------------------
# Tracks and predictors
# --------------------------------------------------------------------------------------------


class _Track:
    """A live track (internal): its filter state and management counters.

    ``x``, ``P``: the state and its covariance after the last update (nav-aided ``[d, δ, h]``,
    constant velocity ``[d, δ, ḋ, δ̇]``), numpy arrays. ``x_prior``, ``P_prior``, ``F``, ``Q``: the last
    prediction (filterpy's attribute names, kept for inspection and tests; ``None`` before the first).

    The state is held in whichever form the last writer used: numpy arrays (the batched path, or a
    caller that set ``x``/``P``) or plain floats (the few-track path: ``x`` a list, ``P`` a list of
    rows), so that the plain-float path does not convert numpy <-> floats every ping. Reading ``x`` or
    ``P`` makes the numpy form the authority (a caller may change it in place); :meth:`state_lists`
    reads the plain form, :meth:`set_state_lists` writes it.
    """

    __slots__ = (
        "track_id", "status", "hits", "misses", "age", "nav_degraded", "rates", "left_view",
        "_x", "_P", "_xl", "_Pl", "_prior",
    )  # fmt: skip

    def __init__(
        self,
        track_id: int,
        x: np.ndarray,
        P: np.ndarray,
        status: str = "tentative",
        hits: int = 1,
        misses: int = 0,
        age: int = 1,
        nav_degraded: bool = False,
        rates=(0.0, 0.0),
        left_view: bool = False,
    ) -> None:
        self.track_id, self.status, self.hits, self.misses, self.age = track_id, status, hits, misses, age
        self.nav_degraded, self.left_view = nav_degraded, left_view
        self.rates = rates  # last (ḋ, δ̇) of the prediction: any pair of floats
        self._x, self._P = x, P
        self._xl = self._Pl = None
        self._prior = None  # (x_prior, P_prior, F, Q) as their writer left them

    @property
    def x(self) -> np.ndarray:
        if self._x is None:
            self._x, self._xl = np.array(self._xl), None
        return self._x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._x, self._xl = value, None

    @property
    def P(self) -> np.ndarray:
        if self._P is None:
            self._P, self._Pl = np.array(self._Pl), None
        return self._P

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self._P, self._Pl = value, None

    def state_lists(self) -> tuple[list[float], list[list[float]]]:
        """``(x, P)`` in plain floats (a list, a list of rows); not to be changed in place."""
        xl = self._x.tolist() if self._xl is None else self._xl
        Pl = self._P.tolist() if self._Pl is None else self._Pl
        return xl, Pl

    def x_list(self) -> list[float]:
        """``x`` in plain floats (``P`` left in its form: the snapshot and the rates need only ``x``)."""
        return self._x.tolist() if self._xl is None else self._xl

    def set_state_lists(self, x: list[float], P: list[list[float]]) -> None:
        """Set the state in plain floats (the numpy form is built only if ``x`` or ``P`` is read)."""
        self._xl, self._Pl, self._x, self._P = x, P, None, None

    def position_covariance(self) -> np.ndarray:
        """``H P Hᵀ``: the ``(2, 2)`` covariance of ``(d, δ)``, a new array."""
        if self._Pl is not None:
            P0, P1 = self._Pl[0], self._Pl[1]
            return np.array(((P0[0], P0[1]), (P1[0], P1[1])))
        return self._P[:2, :2].copy()

    def set_prior(self, x, P, F, Q) -> None:
        """The last prediction: arrays, or plain floats (``x`` a sequence, ``P``, ``F``, ``Q`` row-major
        flat or as rows); read back as arrays by ``x_prior``, ``P_prior``, ``F``, ``Q``."""
        self._prior = (x, P, F, Q)

    def _prior_part(self, i: int) -> np.ndarray | None:
        if self._prior is None:
            return None
        value = self._prior[i]
        if isinstance(value, np.ndarray):
            return value
        k = len(self._prior[0])
        return np.asarray(value, float) if i == 0 else np.asarray(value, float).reshape(k, k)

    x_prior = property(lambda self: self._prior_part(0), doc="The predicted state ``f(x)`` (numpy).")
    P_prior = property(lambda self: self._prior_part(1), doc="The predicted covariance (numpy).")
    F = property(lambda self: self._prior_part(2), doc="The last prediction's ``F`` (numpy).")
    Q = property(lambda self: self._prior_part(3), doc="The last prediction's ``Q`` (numpy).")


# Up to this many tracks the nav-aided prediction works track by track in plain floats (flow,
# Jacobian and process noise by flow.predict_polar_one, then P = F P Fᵀ + Q); above it, in one
# vectorised numpy pass over all tracks. Measured on the 2-core VM (bench/bench_tracking.py and
# timeit): the vectorised nav-aided prediction costs ~0.5-0.8 ms a ping whatever the count (its ~60
# numpy calls) plus a few us a track, the plain-float one ~30-40 us a track, so they cross near 20.
# The two forms are the same equations and agree to rounding (tests/unit/test_tracking_fast_path.py).
# The constant-velocity prediction uses the same bound (timeit: batched ~25 us a ping + ~3 us a track,
# plain floats by _constant_velocity_predict_one ~2 + ~3.3 us a track: they cross near 80).
_FEW_TRACKS = 20
# The Kalman update alone (:func:`_update`) uses the same bound, so that up to _FEW_TRACKS a track's
# state stays plain floats from ping to ping (a lower bound converted it twice a ping between the two):
# bench_tracking, side by side, 4 -> 20 took 5 tracks 82 -> 62 us and 10 tracks 76 -> 69 us a track update.
_FEW_UPDATES = _FEW_TRACKS


def _batch_predict(tracks: list[_Track], X1: np.ndarray, F: np.ndarray, Q: np.ndarray) -> None:
    """``x = f(x)`` (given as ``X1 (n, k)``), ``P = F P Fᵀ + Q`` for every track at once.

    ``F``: ``(k, k)`` shared or ``(n, k, k)`` per track; ``Q`` likewise. The equations of filterpy's
    ``kalman.predict`` (checked against it in the tests), batched with numpy.
    """
    P = np.array([t.P for t in tracks])
    P1 = F @ P @ np.swapaxes(F, -1, -2) + Q  # P = F P Fᵀ + Q
    P1 = 0.5 * (P1 + np.swapaxes(P1, -1, -2))
    F_shared, Q_shared = F.ndim == 2, Q.ndim == 2
    for k, t in enumerate(tracks):
        t.x, t.P = X1[k], P1[k]
        t.set_prior(X1[k], P1[k], F if F_shared else F[k], Q if Q_shared else Q[k])


def _predict_one_3(t: _Track, x1, f, q) -> None:
    """:func:`_batch_predict` of one 3-state nav-aided track in plain floats: ``x1`` the predicted state,
    ``f`` and ``q`` row-major 9-tuples; ``P = F P Fᵀ + Q``, symmetrised, as there. ``F``'s last row is
    ``[0, 0, 1]`` (the height is constant: the flow's and the fallback's ``F`` alike), written out:
    with ``G = F P``, ``G``'s last row is ``P``'s and ``F P Fᵀ = [G fᵢ, G fⱼ, G e₂]``."""
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = t.state_lists()[1]
    f0, f1, f2, f3, f4, f5 = f[:6]
    g00, g01, g02 = (
        f0 * p00 + f1 * p10 + f2 * p20,
        f0 * p01 + f1 * p11 + f2 * p21,
        f0 * p02 + f1 * p12 + f2 * p22,
    )
    g10, g11, g12 = (
        f3 * p00 + f4 * p10 + f5 * p20,
        f3 * p01 + f4 * p11 + f5 * p21,
        f3 * p02 + f4 * p12 + f5 * p22,
    )
    q0, q1, q2, q3, q4, q5, q6, q7, q8 = q
    s01 = 0.5 * ((g00 * f3 + g01 * f4 + g02 * f5 + q1) + (g10 * f0 + g11 * f1 + g12 * f2 + q3))  # + Q, sym.
    s02 = 0.5 * ((g02 + q2) + (p20 * f0 + p21 * f1 + p22 * f2 + q6))
    s12 = 0.5 * ((g12 + q5) + (p20 * f3 + p21 * f4 + p22 * f5 + q7))
    P_new = [
        [g00 * f0 + g01 * f1 + g02 * f2 + q0, s01, s02],
        [s01, g10 * f3 + g11 * f4 + g12 * f5 + q4, s12],
        [s02, s12, p22 + q8],
    ]
    x_new = list(x1)
    t.set_state_lists(x_new, P_new)
    t.set_prior(x_new, P_new, f, q)


_ADJUGATE_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _batch_update(tracks: list[_Track], Z: np.ndarray, R: np.ndarray) -> None:
    """Kalman update of every track with its measurement ``Z (n, 2)``, ``R (n, 2, 2)``, ``H = [I₂ 0]``.

    The equations of filterpy's ``kalman.update`` (Joseph form; checked against it in the tests),
    batched with numpy and the closed-form 2x2 inverse.
    """
    X = np.array([t.x for t in tracks])
    P = np.array([t.P for t in tracks])
    k = X.shape[1]
    y = Z - X[:, :2]  # y = z - Hx
    S = P[:, :2, :2] + R  # S = HPHᵀ + R
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    # S⁻¹ = adj(S)/det, adj(S) = [[S₁₁, -S₀₁], [-S₁₀, S₀₀]]
    S_inv = np.swapaxes(S[:, ::-1, ::-1], 1, 2) * (_ADJUGATE_SIGN / det[:, None, None])
    K = P[:, :, :2] @ S_inv  # K = PHᵀS⁻¹
    X1 = X + (K @ y[:, :, None])[:, :, 0]  # x = x + Ky
    I_KH = np.eye(k) - K @ np.eye(2, k)  # I - KH
    P1 = I_KH @ P @ np.swapaxes(I_KH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)  # Joseph form
    for i, t in enumerate(tracks):
        t.x, t.P = X1[i], P1[i]


def _update_one(x: list, P: list, z, R) -> tuple[list, list]:
    """One track's Kalman update in plain floats, the equations of :func:`_batch_update` with the
    structure of ``H = [I₂ 0]`` written out: ``x`` (k), ``P`` (k rows of k), ``z`` (2), ``R`` (2 rows of 2).

    ``HP`` is ``P``'s first two rows, so ``(I - KH) P = P - K·P[:2]`` and
    ``(I - KH) P (I - KH)ᵀ = A - A[:, :2]·Kᵀ`` with ``A = (I - KH) P`` (Joseph form, as filterpy).
    Plain loops: on CPython 3.11 a nested comprehension costs more than the arithmetic it holds."""
    P0, P1 = P[0], P[1]
    (r00, r01), (r10, r11) = R
    y0, y1 = z[0] - x[0], z[1] - x[1]  # y = z - Hx
    s00, s01 = P0[0] + r00, P0[1] + r01  # S = HPHᵀ + R
    s10, s11 = P1[0] + r10, P1[1] + r11
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det  # S⁻¹
    K0, K1, x1 = [], [], []
    for xi, pi in zip(x, P, strict=True):
        ka, kb = pi[0] * i00 + pi[1] * i10, pi[0] * i01 + pi[1] * i11  # K = PHᵀS⁻¹
        K0.append(ka)
        K1.append(kb)
        x1.append(xi + ka * y0 + kb * y1)  # x = x + Ky
    k = len(x)
    P_new = []
    for i in range(k):
        pi, ka, kb = P[i], K0[i], K1[i]
        a0 = pi[0] - ka * P0[0] - kb * P1[0]  # row i of A = (I - KH) P, first two columns
        a1 = pi[1] - ka * P0[1] - kb * P1[1]
        kr0, kr1 = ka * r00 + kb * r10, ka * r01 + kb * r11  # row i of K R
        row = []
        for j in range(k):
            kj0, kj1 = K0[j], K1[j]
            aj = pi[j] - ka * P0[j] - kb * P1[j]
            row.append(aj - a0 * kj0 - a1 * kj1 + kr0 * kj0 + kr1 * kj1)  # A (I - KH)ᵀ + K R Kᵀ
        P_new.append(row)
    return x1, P_new


def _update_one_3(x: list, P: list, z, R) -> tuple[list, list]:
    """:func:`_update_one` of a 3-state track (the nav-aided ``[d, δ, h]``) with its loops written out:
    the same operations in the same order, so the same bits, for a third less time (no index loops)."""
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = P
    (r00, r01), (r10, r11) = R
    y0, y1 = z[0] - x[0], z[1] - x[1]  # y = z - Hx
    s00, s01 = p00 + r00, p01 + r01  # S = HPHᵀ + R
    s10, s11 = p10 + r10, p11 + r11
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det  # S⁻¹
    k00, k01 = p00 * i00 + p01 * i10, p00 * i01 + p01 * i11  # K = PHᵀS⁻¹, row by row
    k10, k11 = p10 * i00 + p11 * i10, p10 * i01 + p11 * i11
    k20, k21 = p20 * i00 + p21 * i10, p20 * i01 + p21 * i11
    x1 = [x[0] + k00 * y0 + k01 * y1, x[1] + k10 * y0 + k11 * y1, x[2] + k20 * y0 + k21 * y1]  # x + Ky
    P_new = []
    for (pi0, pi1, pi2), ka, kb in (
        ((p00, p01, p02), k00, k01),
        ((p10, p11, p12), k10, k11),
        (P[2], k20, k21),
    ):
        a0 = pi0 - ka * p00 - kb * p10  # row i of A = (I - KH) P
        a1 = pi1 - ka * p01 - kb * p11
        a2 = pi2 - ka * p02 - kb * p12
        kr0, kr1 = ka * r00 + kb * r10, ka * r01 + kb * r11  # row i of K R
        P_new.append(
            [
                a0 - a0 * k00 - a1 * k01 + kr0 * k00 + kr1 * k01,  # A (I - KH)ᵀ + K R Kᵀ
                a1 - a0 * k10 - a1 * k11 + kr0 * k10 + kr1 * k11,
                a2 - a0 * k20 - a1 * k21 + kr0 * k20 + kr1 * k21,
            ]
        )
    return x1, P_new


def _update(tracks: list[_Track], Z: np.ndarray, R: np.ndarray) -> None:
    """The Kalman update of :func:`_batch_update`, one track at a time (:func:`_update_one`,
    :func:`_update_one_3` for 3 states) for up to ``_FEW_UPDATES`` tracks: the batched form costs
    ~75-90 us at any small count (its numpy calls), the plain-float one ~6 us (3 states) to ~10 us
    (4 states) a track on plain-float state (2-core VM, timeit)."""
    if len(tracks) > _FEW_UPDATES:
        _batch_update(tracks, np.asarray(Z, float), np.asarray(R, float))
        return
    for t, z, r in zip(tracks, _as_lists(Z), _as_lists(R), strict=True):
        x, P = t.state_lists()
        t.set_state_lists(*(_update_one_3 if len(x) == 3 else _update_one)(x, P, z, r))


class Predictor(Protocol):
    """What :class:`Tracker` needs from a process model (``H = [I₂ 0]`` for every model)."""

    model: str

    def new_state(self, measurement: Measurement) -> tuple[np.ndarray, np.ndarray]: ...

    def predict(self, tracks: list[_Track], dt: float, previous: Scan, scan: Scan) -> None: ...

    def update(self, tracks: list[_Track], Z: np.ndarray, R: np.ndarray) -> None: ...


_HEIGHT_STEP_M = 1e-3


class NavAidedPredictor:
    """Paper 000's process model in an EKF (module docstring): ``x = [d, δ, h]``, prediction by the flow.

    ``mount``: where the sonar sits. The navigation of a step: attitude and altitude of the previous
    ping (where the state is), body rates and velocity averaged over the two pings (trapezoid; the
    previous ping's alone when it has none). Without navigation at this ping, the fallback.
    """

    model = "nav_aided"

    def __init__(self, mount: SonarMount, config: NavAidedConfig | None = None) -> None:
        self.mount = mount
        self.config = config or NavAidedConfig()
        self._R_m = tuple(mount.rotation.ravel().tolist())
        self._lever = tuple(mount.lever_arm.tolist())
        self._lever_s = mat3_apply_transpose(self._R_m, self._lever)  # R_mᵀ l: the lever arm, sonar frame

    def new_state(self, measurement: Measurement) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        x = np.array([measurement.range_m, measurement.azimuth_rad, cfg.target_height_m])
        P = np.zeros((3, 3))
        P[:2, :2] = measurement.covariance
        P[2, 2] = cfg.target_height_sigma_m**2
        return x, P

    def flow_step(self, previous: Scan, scan: Scan, dt: float) -> tuple[FlowStep, float] | None:
        """The step's flow map and the altitude (m) it starts from, ``None`` without navigation now.

        Attitude and altitude of the previous ping, rates and velocity averaged over both pings (the
        current ping's navigation alone when the previous one had none)."""
        now, before = scan.nav, previous.nav
        if now is None:
            return None
        if before is None:
            return flow_step(now, self.mount, dt, self.config.rk4_steps), now.altitude_m
        w0, w1 = before.omega_body.tolist(), now.omega_body.tolist()
        v0, v1 = before.velocity_body.tolist(), now.velocity_body.tolist()
        omega = (0.5 * (w0[0] + w1[0]), 0.5 * (w0[1] + w1[1]), 0.5 * (w0[2] + w1[2]))
        velocity = (0.5 * (v0[0] + v1[0]), 0.5 * (v0[1] + v1[1]), 0.5 * (v0[2] + v1[2]))
        step = flow_step(before, self.mount, dt, self.config.rk4_steps, omega, velocity)
        return step, before.altitude_m

    @staticmethod
    def _height_limits(step: FlowStep, altitude_m: float) -> tuple[float, float]:
        """Heights the flow is evaluated at: the plane must stay at least 0.2 m below the sonar."""
        return -altitude_m, step.depth_m - 0.2

    def transition(self, X: np.ndarray, step: FlowStep, altitude_m: float):
        """The flow step of every track: ``(X1 (n, 3), F (n, 3, 3), valid (n,), pred)``.

        One vectorised :func:`~services.obstacle_tracker.flow.predict_polar_step` call on ``2n``
        targets: each track at its height ``h`` and at ``h - Δh``, so that ``F``'s height column
        ``∂(d', δ')/∂h`` is the backward difference of the exact discrete map (``Δh`` = 1 mm), and its
        ``(d, δ)`` block the flow's analytic Jacobian. ``pred``: that prediction (its first ``n``
        entries are the tracks' own, with the sonar-frame position and Jacobian the noise needs).
        """
        n = X.shape[0]
        lo, hi = self._height_limits(step, altitude_m)
        h = np.clip(X[:, 2], lo, hi)
        d2 = np.concatenate([X[:, 0], X[:, 0]])
        a2 = np.concatenate([X[:, 1], X[:, 1]])
        pred = predict_polar_step(d2, a2, step, np.concatenate([h, h - _HEIGHT_STEP_M]))
        valid = pred.valid[:n] & pred.valid[n:]
        X1 = X.copy()
        X1[:, 0], X1[:, 1] = pred.range_m[:n], pred.azimuth_rad[:n]
        F = np.zeros((n, 3, 3))
        F[:, :2, :2] = pred.jacobian[:n]  # paper eq. 15's discrete map, analytic Jacobian
        F[:, 0, 2] = (pred.range_m[:n] - pred.range_m[n:]) / _HEIGHT_STEP_M
        F[:, 1, 2] = (pred.azimuth_rad[:n] - pred.azimuth_rad[n:]) / _HEIGHT_STEP_M
        F[:, 2, 2] = 1.0
        return X1, F, valid, pred

    def process_noise(self, F: np.ndarray, pred, sigma: NavUncertainty, dt: float) -> np.ndarray:
        """``Q`` per track ``(n, 3, 3)`` (module docstring): velocity, body-rate, altitude/attitude terms,
        the floor, and the height's random walk. ``pred``: :meth:`transition`'s prediction (its first
        ``n`` sonar-frame positions ``s'`` and Jacobians ``∂(d', δ')/∂s'``, where invalid: NaN)."""
        cfg = self.config
        n = len(F)
        R_m, lever = self.mount.rotation, self.mount.lever_arm
        m1 = lever + pred.position_sonar[:n] @ R_m.T  # m' = l + R_m s'
        J = pred.jacobian_sonar[:n] @ R_m.T  # ∂(d, δ)/∂m = ∂(d, δ)/∂s · R_mᵀ, (n, 2, 3)
        dt2 = dt * dt
        Q = np.zeros((n, 3, 3))
        Qp = sigma.velocity_sigma_mps**2 * dt2 * (J @ np.swapaxes(J, -1, -2))  # Q_v
        Jm = np.cross(J, m1[:, None, :])  # J [m]ₓ: each row r of J becomes r × m
        Qp += sigma.omega_sigma_radps**2 * dt2 * (Jm @ np.swapaxes(Jm, -1, -2))  # Q_ω
        col = F[:, :2, 2]  # ∂(d', δ')/∂h over this step: an altitude or level error acts the same way
        rho2 = m1[:, 0] ** 2 + m1[:, 1] ** 2  # horizontal distance² (body axes; level to first order)
        var_alt = sigma.altitude_sigma_m**2 + rho2 * sigma.attitude_sigma_rad**2
        Qp += var_alt[:, None, None] * (col[:, :, None] * col[:, None, :])  # Q_alt
        Qp[:, 0, 0] += cfg.range_noise_m2ps * dt
        Qp[:, 1, 1] += cfg.azimuth_noise_rad2ps * dt
        Q[:, :2, :2] = Qp
        Q[:, 2, 2] = cfg.height_noise_m2ps * dt
        return Q

    def _fallback_noise(self, dt: float) -> np.ndarray:
        """``Q = diag(σ_ḋ², σ_δ̇², q_h/dt) dt²`` of the fallback (constant velocity at the last rates)."""
        cfg = self.config
        return np.diag(
            [
                (cfg.fallback_range_rate_sigma_mps * dt) ** 2,
                (cfg.fallback_azimuth_rate_sigma_radps * dt) ** 2,
                cfg.height_noise_m2ps * dt,
            ]
        )

    def _transition_one(self, x, step: FlowStep, lo: float, hi: float, sigma: NavUncertainty, dt: float):
        """:meth:`transition` and :meth:`process_noise` of one track ``x = [d, δ, h]`` in plain floats:
        ``(x1, F, Q)`` as row-major tuples, or ``None`` where the flow has no solution (fallback)."""
        d, a, h = x
        hc = min(max(h, lo), hi)
        p = predict_polar_one(d, a, step, hc, low_height_m=hc - _HEIGHT_STEP_M)
        if p is None:
            return None
        j00, j01, j10, j11 = p.jacobian
        c0 = (p.range_m - p.low[0]) / _HEIGHT_STEP_M  # F's height column, backward difference
        c1 = (p.azimuth_rad - p.low[1]) / _HEIGHT_STEP_M
        # process noise (module docstring), as process_noise, in the sonar frame: the rows of
        # J = ∂(d, δ)/∂m are R_m jr, R_m ja (jr, ja: the rows of ∂(d, δ)/∂s') and m' = l + R_m s' = R_m w
        # with w = l_s + s' (l_s = R_mᵀ l), so the dot products of Q_v and Q_ω, invariant under R_m, are
        # those of jr, ja and of jr × w, ja × w (the rows of J [m]ₓ rotated back): no rotation per track
        cfg = self.config
        jr, ja = p.jacobian_sonar
        s1, lever_s = p.position_sonar, self._lever_s
        wx, wy, wz = s1[0] + lever_s[0], s1[1] + lever_s[1], s1[2] + lever_s[2]
        kr = (jr[1] * wz - jr[2] * wy, jr[2] * wx - jr[0] * wz, jr[0] * wy - jr[1] * wx)
        ka = (ja[1] * wz - ja[2] * wy, ja[2] * wx - ja[0] * wz, ja[0] * wy - ja[1] * wx)
        R_m, lever = self._R_m, self._lever  # m'_x, m'_y of m' = l + R_m s' (horizontal distance)
        mx = lever[0] + R_m[0] * s1[0] + R_m[1] * s1[1] + R_m[2] * s1[2]
        my = lever[1] + R_m[3] * s1[0] + R_m[4] * s1[1] + R_m[5] * s1[2]
        dt2 = dt * dt
        qv = sigma.velocity_sigma_mps**2 * dt2
        qw = sigma.omega_sigma_radps**2 * dt2
        var_alt = sigma.altitude_sigma_m**2 + (mx * mx + my * my) * sigma.attitude_sigma_rad**2
        q00 = (
            qv * (jr[0] * jr[0] + jr[1] * jr[1] + jr[2] * jr[2])  # Q_v
            + qw * (kr[0] * kr[0] + kr[1] * kr[1] + kr[2] * kr[2])  # Q_ω
            + var_alt * c0 * c0  # Q_alt
            + cfg.range_noise_m2ps * dt
        )
        q01 = (
            qv * (jr[0] * ja[0] + jr[1] * ja[1] + jr[2] * ja[2])
            + qw * (kr[0] * ka[0] + kr[1] * ka[1] + kr[2] * ka[2])
            + var_alt * c0 * c1
        )
        q11 = (
            qv * (ja[0] * ja[0] + ja[1] * ja[1] + ja[2] * ja[2])
            + qw * (ka[0] * ka[0] + ka[1] * ka[1] + ka[2] * ka[2])
            + var_alt * c1 * c1
            + cfg.azimuth_noise_rad2ps * dt
        )
        F = (j00, j01, c0, j10, j11, c1, 0.0, 0.0, 1.0)
        Q = (q00, q01, 0.0, q01, q11, 0.0, 0.0, 0.0, cfg.height_noise_m2ps * dt)
        return (p.range_m, p.azimuth_rad, h), F, Q

    def _predict_few(self, tracks: list[_Track], step: FlowStep, altitude_m, sigma, dt) -> None:
        """:meth:`predict` of a few tracks with navigation, one at a time in plain floats: the flow
        (:meth:`_transition_one`) or, where it has no solution, the fallback, then :func:`_predict_one_3`."""
        lo, hi = self._height_limits(step, altitude_m)
        Q_fb = None
        eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        for t in tracks:
            x = t.x_list()
            one = self._transition_one(x, step, lo, hi, sigma, dt)
            if one is None:  # fallback: constant velocity at the last flow rates
                if Q_fb is None:
                    Q_fb = tuple(self._fallback_noise(dt).ravel().tolist())
                r0, r1 = float(t.rates[0]), float(t.rates[1])
                _predict_one_3(t, (x[0] + r0 * dt, x[1] + r1 * dt, x[2]), eye, Q_fb)
                t.rates = (r0, r1)
            else:
                x1, f, q = one
                _predict_one_3(t, x1, f, q)
                t.rates = ((x1[0] - x[0]) / dt, (x1[1] - x[1]) / dt)
            t.nav_degraded = one is None

    def predict(self, tracks: list[_Track], dt: float, previous: Scan, scan: Scan) -> None:
        """Predict every track to this scan's time: the flow where navigation is valid, else fallback."""
        if not tracks:
            return
        flow = self.flow_step(previous, scan, dt)
        if flow is not None and len(tracks) <= _FEW_TRACKS:
            self._predict_few(tracks, flow[0], flow[1], scan.nav_sigma, dt)
            return
        X = np.array([t.x for t in tracks])
        old_rates = np.array([t.rates for t in tracks])
        X_fb = X.copy()
        X_fb[:, :2] += old_rates * dt  # fallback: constant velocity at the last flow rates
        if flow is None:
            X1, F, Q = X_fb, np.eye(3), self._fallback_noise(dt)
            valid_np = np.zeros(len(tracks), bool)
        else:
            X1, F, valid_np, pred = self.transition(X, *flow)
            Q = self.process_noise(F, pred, scan.nav_sigma, dt)
            bad = ~valid_np
            if np.any(bad):
                X1[bad], F[bad], Q[bad] = X_fb[bad], np.eye(3), self._fallback_noise(dt)
        rates = np.where(valid_np[:, None], (X1[:, :2] - X[:, :2]) / dt, old_rates)
        valid = valid_np.tolist()
        _batch_predict(tracks, X1, F, Q)
        for k, t in enumerate(tracks):
            t.rates = rates[k]
            t.nav_degraded = not valid[k]

    def update(self, tracks: list[_Track], Z: np.ndarray, R: np.ndarray) -> None:
        _update(tracks, Z, R)


class ConstantVelocityPredictor:
    """The baseline: constant velocity in the polar image, state ``[d, δ, ḋ, δ̇]`` (module docstring).

    ``F = [[I, dt I], [0, I]]``; ``Q`` continuous white acceleration per axis,
    ``q [[dt³/3, dt²/2], [dt²/2, dt]]``. A new track starts at rest with the configured rate spread.
    Navigation is not used.
    """

    model = "constant_velocity"

    def __init__(self, config: ConstantVelocityConfig | None = None) -> None:
        self.config = config or ConstantVelocityConfig()
        self._transitions: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def new_state(self, measurement: Measurement) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        x = np.array([measurement.range_m, measurement.azimuth_rad, 0.0, 0.0])
        P = np.zeros((4, 4))
        P[:2, :2] = measurement.covariance
        P[2, 2] = cfg.initial_range_rate_sigma_mps**2
        P[3, 3] = cfg.initial_azimuth_rate_sigma_radps**2
        return x, P

    def transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(F, Q)`` for a step of ``dt`` seconds (built once per distinct ``dt``, read-only)."""
        cached = self._transitions.get(dt)
        if cached is not None:
            return cached
        cfg = self.config
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        Q = np.zeros((4, 4))
        for pos, q in ((0, cfg.range_accel_density), (1, cfg.azimuth_accel_density)):
            vel = pos + 2
            Q[pos, pos] = q * dt**3 / 3.0
            Q[pos, vel] = Q[vel, pos] = q * dt**2 / 2.0
            Q[vel, vel] = q * dt
        F.flags.writeable = Q.flags.writeable = False
        if len(self._transitions) > 16:  # irregular pings: keep the cache small
            self._transitions.clear()
        self._transitions[dt] = (F, Q)
        return F, Q

    def predict(self, tracks: list[_Track], dt: float, previous: Scan, scan: Scan) -> None:
        if not tracks:
            return
        F, Q = self.transition(dt)
        if len(tracks) <= _FEW_TRACKS:
            Q_rows = Q.tolist()
            for t in tracks:
                x1, P1 = _constant_velocity_predict_one(*t.state_lists(), Q_rows, dt)
                t.set_state_lists(x1, P1)
                t.set_prior(x1, P1, F, Q)
                t.rates = x1[2:4]
            return
        X1 = np.array([t.x for t in tracks]) @ F.T  # x = F x
        _batch_predict(tracks, X1, F, Q)
        for k, t in enumerate(tracks):
            t.rates = X1[k, 2:4]

    def update(self, tracks: list[_Track], Z: np.ndarray, R: np.ndarray) -> None:
        _update(tracks, Z, R)
        for t in tracks:
            t.rates = t.x_list()[2:4]


def _constant_velocity_predict_one(x: list, P: list, Q: list, dt: float) -> tuple[list, list]:
    """:meth:`ConstantVelocityPredictor.predict` of one track in plain floats: ``x = F x``,
    ``P = F P Fᵀ + Q`` symmetrised (as :func:`_batch_predict`), ``F = [[I, dt I], [0, I]]`` written out.
    ``x`` (4), ``P``, ``Q`` (4 rows of 4).

    With ``P = [[A, B], [C, D]]`` in 2x2 blocks (position, rate):
    ``F P Fᵀ = [[A + dt (B + C) + dt² D, B + dt D], [C + dt D, D]]``."""
    d, a, d_dot, a_dot = x
    (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = P
    (q00, q01, q02, q03), (q10, q11, q12, q13), (q20, q21, q22, q23), (q30, q31, q32, q33) = Q
    dt2 = dt * dt
    # F P Fᵀ + Q, entry by entry (m_ij), then (P + Pᵀ)/2
    m00 = p00 + dt * (p02 + p20) + dt2 * p22 + q00
    m11 = p11 + dt * (p13 + p31) + dt2 * p33 + q11
    m01 = 0.5 * ((p01 + dt * (p03 + p21) + dt2 * p23 + q01) + (p10 + dt * (p12 + p30) + dt2 * p32 + q10))
    m02 = 0.5 * ((p02 + dt * p22 + q02) + (p20 + dt * p22 + q20))
    m03 = 0.5 * ((p03 + dt * p23 + q03) + (p30 + dt * p32 + q30))
    m12 = 0.5 * ((p12 + dt * p32 + q12) + (p21 + dt * p23 + q21))
    m13 = 0.5 * ((p13 + dt * p33 + q13) + (p31 + dt * p33 + q31))
    m22, m33, m23 = p22 + q22, p33 + q33, 0.5 * ((p23 + q23) + (p32 + q32))
    P1 = [[m00, m01, m02, m03], [m01, m11, m12, m13], [m02, m12, m22, m23], [m03, m13, m23, m33]]
    return [d + dt * d_dot, a + dt * a_dot, d_dot, a_dot], P1


# --------------------------------------------------------------------------------------------
# Track management
# --------------------------------------------------------------------------------------------


class MOfNInitiator:
    """Tentative → confirmed: ``confirm_hits`` (M) hits within the track's first ``window`` (N) pings.

    Every detection no track takes starts a tentative track (one hit, age 1). A tentative track that can
    no longer reach M hits within N pings is dropped.
    """

    def __init__(self, confirm_hits: int = 3, window: int = 4) -> None:
        if not 1 <= confirm_hits <= window:
            raise TrackingInputError(f"need 1 <= M <= N, got M={confirm_hits}, N={window}")
        self.confirm_hits, self.window = int(confirm_hits), int(window)

    def review(self, track: _Track) -> Literal["tentative", "confirmed", "drop"]:
        """The status a tentative track should have now."""
        if track.hits >= self.confirm_hits:
            return "confirmed"
        if track.hits + max(0, self.window - track.age) < self.confirm_hits:
            return "drop"
        return "tentative"


class MissDeleter:
    """Confirmed → lost: ``max_misses`` (K) consecutive pings without a detection, or out of view."""

    def __init__(self, max_misses: int = 3) -> None:
        if max_misses < 1:
            raise TrackingInputError(f"max_misses must be >= 1, got {max_misses}")
        self.max_misses = int(max_misses)

    def is_lost(self, track: _Track) -> bool:
        return track.left_view or track.misses >= self.max_misses


# --------------------------------------------------------------------------------------------
# Alerts
# --------------------------------------------------------------------------------------------


class CorridorAlerter:
    """Alerts for confirmed tracks whose predicted position enters the vehicle's path corridor.

    Each confirmed track is placed in the body frame (on the seafloor plane raised by
    ``target_height_m``: :func:`~services.obstacle_tracker.flow.theoretical_flow`'s ``position_body``)
    and moved as a still point under the current body rates and velocity, ``ṁ = -ω × m - v`` (paper
    000 eq. 7), exactly over each step ``Δ``: ``m ← exp(-Δ[ω]ₓ)(m - vΔ/2) - vΔ/2`` (rotation by
    ``geometry.so3_exp``; the velocity term by the midpoint rule, exact when ``ω = 0``). The corridor is
    fixed to the vehicle along its current velocity ``v̂``: along ``m·v̂ ∈ [0, reach]``, across
    ``|m·ê_lat| ≤ width/2``, vertical ``m·ê_down ∈ depth_band`` (``ê_down`` the world down axis in the
    body frame made orthogonal to ``v̂``, ``ê_lat = ê_down × v̂``). The first ``τ ≤ horizon`` inside is
    the time to the corridor. No alerts without navigation or while the vehicle is (nearly) still.
    """

    def __init__(self, mount: SonarMount, config: CorridorConfig | None = None, target_height_m: float = 0.0):
        self.mount = mount
        self.config = config or CorridorConfig()
        self.target_height_m = float(target_height_m)

    def alerts(self, scan: Scan, tracks: Sequence[TrackState]) -> tuple[Alert, ...]:
        nav = scan.nav
        confirmed = [t for t in tracks if t.status == "confirmed"]
        if nav is None or not confirmed:
            return ()
        v = nav.velocity_body
        speed = float(np.linalg.norm(v))
        if speed < 1e-3:
            return ()
        cfg = self.config
        d = np.array([t.range_m for t in confirmed])
        a = np.array([t.azimuth_rad for t in confirmed])
        flow = theoretical_flow(d, a, nav, self.mount, self.target_height_m)
        e_along = v / speed
        down = nav.rotation[2]  # world down axis in body coordinates (third row of R_wb)
        e_down = down - (down @ e_along) * e_along
        e_down /= np.linalg.norm(e_down)
        e_lat = np.cross(e_down, e_along)
        dt = min(cfg.step_s, 0.25 * cfg.reach_m / speed)
        n_steps = int(math.ceil(cfg.horizon_s / dt))
        Phi = so3_exp(-nav.omega_body * dt)  # exp(-Δ[ω]ₓ)
        half = 0.5 * dt * v
        m = np.where(flow.valid[:, None], flow.position_body, np.nan)
        first = np.full(len(confirmed), np.nan)
        where = np.full((len(confirmed), 3), np.nan)
        lo, hi = cfg.depth_band_m
        for k in range(n_steps + 1):
            along, lat, vert = m @ e_along, m @ e_lat, m @ e_down
            inside = (along >= 0) & (along <= cfg.reach_m) & (np.abs(lat) <= 0.5 * cfg.width_m)
            inside &= (vert >= lo) & (vert <= hi) & np.isnan(first)
            first[inside] = k * dt
            where[inside] = m[inside]
            if not np.any(np.isnan(first) & flow.valid):
                break
            m = (m - half) @ Phi.T - half
        out = []
        R_wb = nav.rotation
        for i, t in enumerate(confirmed):
            if np.isnan(first[i]) or first[i] > cfg.horizon_s:
                continue
            ned = None
            if scan.position_ned is not None:
                ned = np.asarray(scan.position_ned, float) + R_wb @ flow.position_body[i]
            severity = "warning" if first[i] <= 0.5 * cfg.horizon_s else "caution"
            out.append(Alert(scan.stamp_ns, t.track_id, float(first[i]), where[i].copy(), ned, severity))
        return tuple(out)


# --------------------------------------------------------------------------------------------
# The tracker
# --------------------------------------------------------------------------------------------


class Tracker:
    """A multi-target tracker wired from parts (Stone Soup style); :meth:`step` once per ping.

    ``predictor``: :class:`NavAidedPredictor` or :class:`ConstantVelocityPredictor`. ``associator``:
    :class:`GlobalNearestNeighbour`. ``initiator``: :class:`MOfNInitiator`. ``deleter``:
    :class:`MissDeleter`. ``alerter``: :class:`CorridorAlerter` or ``None``.
    """

    def __init__(
        self,
        predictor: Predictor,
        associator: GlobalNearestNeighbour | None = None,
        initiator: MOfNInitiator | None = None,
        deleter: MissDeleter | None = None,
        alerter: CorridorAlerter | None = None,
    ) -> None:
        self.predictor = predictor
        self.associator = associator or GlobalNearestNeighbour(chi2_gate_2dof(0.99))
        self.initiator = initiator or MOfNInitiator()
        self.deleter = deleter or MissDeleter()
        self.alerter = alerter
        self._tracks: list[_Track] = []
        self._next_id = 0
        self._previous: Scan | None = None
        self.prediction_errors: list[PredictionError] = []
        self.n_dropped_tentative = 0
        self.n_lost = 0

    @property
    def prediction_errors_m(self) -> np.ndarray:
        """Fan-plane distances (m) between the one-ping-ahead prediction and the associated detection,
        over every confirmed-track update so far (the demo's metric)."""
        return np.array([e.error_m for e in self.prediction_errors])

    def prediction_rms_m(self) -> float:
        """RMS of :attr:`prediction_errors_m` (m); NaN before the first confirmed update."""
        e = self.prediction_errors_m
        return float(np.sqrt(np.mean(e * e))) if e.size else math.nan

    def step(self, scan: Scan) -> TrackerStep:
        """Predict every track to ``scan.stamp_ns``, associate, update, manage, alert.

        With a few tracks and detections (up to ``_FEW_TRACKS`` of each) the predicted measurements, the
        errors and the update's inputs stay plain floats (nested lists), above that numpy arrays: the
        same equations, numpy's per-call cost being most of a few tracks' arithmetic."""
        prev = self._previous
        if prev is not None:
            dt = (int(scan.stamp_ns) - int(prev.stamp_ns)) * 1e-9
            if not dt > 0:
                raise TrackingInputError(
                    f"scan stamp {scan.stamp_ns} ns does not follow the previous {prev.stamp_ns} ns"
                )
            self.predictor.predict(self._tracks, dt, prev, scan)
            for t in self._tracks:
                t.age += 1
        tracks = self._tracks
        fov = scan.field_of_view
        if fov is not None and tracks:
            _mark_left_view(tracks, fov)
        active = [t for t in tracks if not t.left_view]
        meas = scan.measurements
        # up to _FEW_TRACKS tracks (and as many detections) their state is plain floats already: the
        # association converts what it needs (above _FEW_PAIRS pairs), the update keeps plain floats
        few = len(active) <= _FEW_TRACKS and len(meas) <= _FEW_TRACKS
        if few:  # H x and H P Hᵀ (H = [I 0]) of every active track, the measurements and their R
            z_pred, S_pred = [], []
            for t in active:
                x, P = t.state_lists()
                z_pred.append(x[:2])
                S_pred.append([P[0][:2], P[1][:2]])
            z = [[mm.range_m, mm.azimuth_rad] for mm in meas]
            R = [mm.covariance.tolist() for mm in meas]
        else:
            z_pred = np.array([t.x[:2] for t in active]) if active else np.zeros((0, 2))
            S_pred = np.array([t.P[:2, :2] for t in active]) if active else np.zeros((0, 2, 2))
            z = np.array([(mm.range_m, mm.azimuth_rad) for mm in meas]) if meas else np.zeros((0, 2))
            R = np.array([mm.covariance for mm in meas]) if meas else np.zeros((0, 2, 2))
        assoc = self.associator.associate(z_pred, S_pred, z, R)

        errors = []
        matched: dict[int, int] = {}
        if assoc.pairs:
            ti = [i for i, _ in assoc.pairs]
            mj = [j for _, j in assoc.pairs]
            if few:
                zp, zm, Rm = [z_pred[i] for i in ti], [z[j] for j in mj], [R[j] for j in mj]
                # fan plane (paper eq. 1): x = d sin δ, y = d cos δ
                err = [_fan_plane_distance_one(p[0], p[1], q[0], q[1]) for p, q in zip(zp, zm, strict=True)]
            else:
                zp_a, zm, Rm = z_pred[ti], z[mj], R[mj]
                err = fan_plane_distance_m(zp_a[:, 0], zp_a[:, 1], zm[:, 0], zm[:, 1]).tolist()
                zp = zp_a.tolist()
            for k, (i, j) in enumerate(assoc.pairs):
                t = active[i]
                if t.status == "confirmed":
                    p = zp[k]
                    errors.append(
                        PredictionError(scan.stamp_ns, t.track_id, err[k], t.nav_degraded, p[0], p[1], j)
                    )
                t.hits += 1
                t.misses = 0
                matched[t.track_id] = j
            self.predictor.update([active[i] for i in ti], zm, Rm)
        if prev is not None:
            for t in tracks:
                if t.track_id not in matched:
                    t.misses += 1

        reported: list[TrackState] = []
        keep: list[_Track] = []
        for t in tracks:
            if t.status == "tentative":
                status = "drop" if t.left_view else self.initiator.review(t)
                if status == "drop":
                    self.n_dropped_tentative += 1
                    continue
                t.status = status
            elif self.deleter.is_lost(t):
                self.n_lost += 1
                reported.append(self._snapshot(t, "lost", matched))
                continue
            keep.append(t)
        for j in assoc.unassigned_measurements:
            x0, P0 = self.predictor.new_state(meas[j])
            t = _Track(self._next_id, x0, P0)
            self._next_id += 1
            if self.initiator.review(t) == "confirmed":  # M = 1
                t.status = "confirmed"
            matched[t.track_id] = j
            keep.append(t)
        self._tracks = keep
        self._previous = scan
        self.prediction_errors.extend(errors)

        states = [self._snapshot(t, t.status, matched) for t in keep]  # in id order: ids only grow
        if reported:
            states = sorted(states + reported, key=lambda s: s.track_id)
        alerts = self.alerter.alerts(scan, states) if self.alerter is not None else ()
        return TrackerStep(
            scan.stamp_ns, tuple(states), alerts, tuple(errors), tuple(assoc.unassigned_measurements)
        )

    def _snapshot(self, t: _Track, status: str, matched: dict[int, int]) -> TrackState:
        x = t.x_list()
        return TrackState(
            t.track_id,
            status,  # type: ignore[arg-type]
            self.predictor.model,  # type: ignore[arg-type]
            x[0],
            x[1],
            t.position_covariance(),
            float(t.rates[0]),
            float(t.rates[1]),
            t.hits,
            t.misses,
            t.age,
            t.nav_degraded,
            matched.get(t.track_id, -1),
            x[2] if self.predictor.model == "nav_aided" else math.nan,
        )


def build_tracker(config: TrackerConfig, mount: SonarMount) -> Tracker:
    """A :class:`Tracker` wired from a :class:`TrackerConfig` (``model`` picks the predictor)."""
    if config.model == "nav_aided":
        predictor: Predictor = NavAidedPredictor(mount, config.nav_aided)
    else:
        predictor = ConstantVelocityPredictor(config.constant_velocity)
    alerter = None
    if config.corridor is not None:
        alerter = CorridorAlerter(mount, config.corridor, config.nav_aided.target_height_m)
    return Tracker(
        predictor=predictor,
        associator=GlobalNearestNeighbour(chi2_gate_2dof(config.gate_probability)),
        initiator=MOfNInitiator(config.confirm_hits, config.confirm_window),
        deleter=MissDeleter(config.max_misses),
        alerter=alerter,
    )
