"""The true trajectory: waypoints joined by constant-yaw-rate arcs, flown at constant speed and altitude.

Everything is analytic in time, so position, velocity and attitude rates are exact derivatives of each
other: the path heading ψ_p(s) is piecewise linear in arc length s = v·t (lines: ψ̇ = 0; arcs of radius
``R = v / ψ̇_turn``: ψ̇ = ±ψ̇_turn), and the vehicle's attitude adds small sinusoids

    φ(t) = A_φ sin(2πt/T_φ + c_φ),  θ(t) = A_θ sin(2πt/T_θ + c_θ),  ψ(t) = ψ_p(t) + A_ψ sin(2πt/T_ψ + c_ψ)

with analytic rates; the body rates are ``geometry.euler_rates_to_body_rates`` of those. The vehicle holds
``altitude(t) = h + A_h sin(2πt/T_h + c_h)`` above the seafloor plane, so ``z = z_plane(n, e) - altitude``
and ``ż = g_n ṅ + g_e ė - altitude'``. Body velocity is ``Rᵀ·v_NED`` (paper 000 eq. 4 read backwards).

Altitude keeping follows the plane, not the ripples or the texture: an AUV's depth/altitude loop has a
bandwidth of about 0.05-0.2 Hz (pitch-controlled, altimeter/DVL altitude filtered over seconds), while
ripples of 0.1-1 m and texture of ~0.5 m pass under a vehicle at 1-2 m/s at 1-20 Hz, and are a few cm
against metres of altitude: a real controller neither can nor tries to follow them. The true altitude
(``altitude_m``, above the relief under the vehicle) therefore varies by the relief; the plane part
(slopes up to 10 % and beyond) is followed exactly.
Beyond the last waypoint the vehicle continues straight on.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common.geometry import euler_rates_to_body_rates, rotation_zyx, wrap_angle

from .errors import ScenarioError
from .scenario import TrajectorySpec, VehicleSpec
from .scene import SeafloorModel

# Fixed phases (rad) of the perturbation sinusoids: deterministic, and not all zero at t = 0.
ROLL_PHASE, PITCH_PHASE, YAW_PHASE, HEAVE_PHASE = 0.0, 1.3, 0.7, 2.1


@dataclass(frozen=True)
class PathSegment:
    """One piece of the horizontal path: a line or an arc, starting at arc length ``s0_m``."""

    kind: str  # "line" | "arc"
    s0_m: float
    length_m: float
    start_ne: np.ndarray  # (2,) [north, east] at s0
    heading0_rad: float  # path heading at s0 (unwrapped)
    centre_ne: np.ndarray | None = None  # arc centre
    radius_m: float = 0.0
    turn_sign: float = 0.0  # +1 turning to starboard (yaw increasing), -1 to port


@dataclass(frozen=True)
class TrajectoryState:
    """The true vehicle state at times ``t_s`` (arrays over the leading dimension).

    position_ned (n,3) m, NED; roll/pitch/yaw (n,) rad (yaw wrapped to [-π, π)); euler_rates (n,3) rad/s
    ``[φ̇, θ̇, ψ̇]``; velocity_ned (n,3) m/s; velocity_body (n,3) m/s FRD; omega_body (n,3) rad/s FRD;
    altitude_m (n,) vertical height of the body origin above the seafloor; R_world_body (n,3,3).
    """

    t_s: np.ndarray
    position_ned: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    euler_rates: np.ndarray
    velocity_ned: np.ndarray
    velocity_body: np.ndarray
    omega_body: np.ndarray
    altitude_m: np.ndarray
    R_world_body: np.ndarray


def build_path(spec: TrajectorySpec, source: str | Path | None = None) -> list[PathSegment]:
    """Lines between waypoints with tangent arcs of radius ``speed / yaw_rate`` at each turn.

    Raises :class:`ScenarioError` (field ``trajectory.waypoints``) when a turn does not fit its legs
    at the configured yaw rate, or turns back by 179° or more.
    """
    W = np.asarray(spec.waypoints, float)
    legs = np.diff(W, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    radius = spec.speed_mps / np.deg2rad(spec.yaw_rate_deg_s)
    n_legs = len(legs)
    turn = np.zeros(n_legs + 1)  # signed turn at each waypoint (0 at the ends)
    for i in range(1, n_legs):
        turn[i] = float(wrap_angle(headings[i] - headings[i - 1]))
        if abs(turn[i]) >= np.deg2rad(179.0):
            raise ScenarioError(
                source,
                f"trajectory.waypoints[{i}]",
                spec.waypoints[i],
                "the path turns back on itself here; add a waypoint to make the U-turn",
            )
    tangent = radius * np.tan(np.abs(turn) / 2.0)
    for i in range(n_legs):
        need = tangent[i] + tangent[i + 1]
        if need > lengths[i] + 1e-9:
            at = i + 1 if tangent[i + 1] >= tangent[i] else i  # the waypoint whose turn needs the most room
            raise ScenarioError(
                source,
                f"trajectory.waypoints[{at}]",
                spec.waypoints[at],
                f"leg {i} is {lengths[i]:.2f} m but its turns at {spec.yaw_rate_deg_s} deg/s "
                f"(radius {radius:.2f} m) need {need:.2f} m; raise trajectory.yaw_rate_deg_s "
                "or move the waypoint",
            )
    segments: list[PathSegment] = []
    s = 0.0
    psi = float(headings[0])
    for i in range(n_legs):
        d = legs[i] / lengths[i]
        start = W[i] + tangent[i] * d
        line_len = lengths[i] - tangent[i] - tangent[i + 1]
        if line_len > 1e-9 or i == n_legs - 1:
            segments.append(PathSegment("line", s, line_len, start, psi))
            s += line_len
        if i + 1 < n_legs and abs(turn[i + 1]) > 1e-12:
            sign = float(np.sign(turn[i + 1]))
            t_in = W[i + 1] - tangent[i + 1] * d
            right = np.array([-np.sin(psi), np.cos(psi)])
            centre = t_in + sign * radius * right
            arc_len = radius * abs(turn[i + 1])
            segments.append(PathSegment("arc", s, arc_len, t_in, psi, centre, radius, sign))
            s += arc_len
        if i + 1 < n_legs:
            psi += float(turn[i + 1])
    return segments


@dataclass(frozen=True)
class Leg:
    """One stretch of flight from ``t0_s`` on: a horizontal path flown at ``speed_mps`` (the survey's when
    None) from its arc length 0, and an altitude ramp from ``altitude0_m`` to ``altitude1_m`` at
    ``rate_mps`` (the climb or dive rate), held after it. ``kind``: what the leg is for (survey, goto,
    inspect, resume). Where the leg runs on along the survey path, ``survey_from_m`` is the leg's arc
    length where it joins the survey and ``survey_s0_m`` the survey's own arc length there (None: the
    leg never joins the survey)."""

    t0_s: float
    segments: tuple[PathSegment, ...]
    altitude0_m: float
    altitude1_m: float
    rate_mps: float = 1.0
    kind: str = "survey"
    survey_from_m: float = 0.0
    survey_s0_m: float | None = 0.0
    speed_mps: float | None = None  # None: the survey's

    def altitude(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Commanded altitude (m) and its rate (m/s) at times ``t`` (s, ≥ ``t0_s``)."""
        d = self.altitude1_m - self.altitude0_m
        if d == 0.0:
            return np.full(t.shape, self.altitude0_m), np.zeros(t.shape)
        ramp = np.minimum(self.rate_mps * np.maximum(t - self.t0_s, 0.0), abs(d))
        rate = np.where(ramp < abs(d), np.sign(d) * self.rate_mps, 0.0)
        return self.altitude0_m + np.sign(d) * ramp, rate

    def survey_s(self, u: float) -> float | None:
        """The survey's arc length where the leg is at its own arc length ``u`` (None off the survey)."""
        if self.survey_s0_m is None or u < self.survey_from_m:
            return None
        return self.survey_s0_m + u - self.survey_from_m


def path_horizontal(
    segments: tuple[PathSegment, ...] | list[PathSegment], s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path position ``(n,2)``, heading ψ_p (rad, unwrapped), curvature dψ_p/ds (1/m) at arc length s.

    Beyond the last segment the vehicle goes on along it (straight on after a line)."""
    s = np.asarray(s, float)
    s0 = np.array([seg.s0_m for seg in segments])
    idx = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(segments) - 1)
    pos = np.empty(s.shape + (2,))
    psi = np.empty(s.shape)
    kappa = np.zeros(s.shape)
    for k, seg in enumerate(segments):
        m = idx == k
        if not np.any(m):
            continue
        u = s[m] - seg.s0_m
        if seg.kind == "line":
            psi[m] = seg.heading0_rad
            d = np.array([np.cos(seg.heading0_rad), np.sin(seg.heading0_rad)])
            pos[m] = seg.start_ne + u[:, None] * d
        else:
            ps = seg.heading0_rad + seg.turn_sign * u / seg.radius_m
            psi[m] = ps
            kappa[m] = seg.turn_sign / seg.radius_m
            pos[m] = seg.centre_ne + seg.turn_sign * seg.radius_m * np.stack([np.sin(ps), -np.cos(ps)], -1)
    return pos, psi, kappa


def path_from(
    segments: tuple[PathSegment, ...] | list[PathSegment], s: float, s0_m: float = 0.0
) -> list[PathSegment]:
    """The part of a path from its arc length ``s`` on, as segments whose arc length starts at ``s0_m``."""
    out: list[PathSegment] = []
    for k, seg in enumerate(segments):
        last = k == len(segments) - 1
        end = seg.s0_m + seg.length_m
        if end <= s and not last:
            continue
        cut = max(s - seg.s0_m, 0.0)
        pos, psi, _ = path_horizontal([seg], np.array([seg.s0_m + cut]))
        start = s0_m + max(seg.s0_m - s, 0.0)
        out.append(
            PathSegment(
                seg.kind, start, max(seg.length_m - cut, 0.0), pos[0], float(psi[0]),
                seg.centre_ne, seg.radius_m, seg.turn_sign,
            )
        )  # fmt: skip
    return out


class Trajectory:
    """The analytic true trajectory of a scenario (see the module docstring).

    It is flown as :class:`Leg` s: the survey path first; :meth:`replan` (the simulated vehicle following
    a command, sim/guidance.py) starts a new one from a time on, leaving everything before it as it was.
    """

    def __init__(
        self,
        spec: TrajectorySpec,
        vehicle: VehicleSpec,
        seafloor: SeafloorModel,
        duration_s: float | None = None,
        source: str | Path | None = None,
    ) -> None:
        self.spec = spec
        self.vehicle = vehicle
        self.seafloor = seafloor
        self.segments = build_path(spec, source)
        self.legs: list[Leg] = [Leg(0.0, tuple(self.segments), spec.altitude_m, spec.altitude_m)]
        if duration_s is not None:
            t = np.linspace(0.0, duration_s, max(2, int(duration_s * 4) + 1))
            z = self.state(t).position_ned[:, 2]
            if np.any(z <= 0.0):
                k = int(np.argmax(z <= 0.0))
                raise ScenarioError(
                    source,
                    "trajectory.altitude_m",
                    spec.altitude_m,
                    f"the vehicle would break the surface at t = {t[k]:.1f} s (seafloor too shallow)",
                )

    @property
    def path_length_m(self) -> float:
        """Arc length of the waypoint path (m); the vehicle flies straight on beyond it."""
        last = self.segments[-1]
        return last.s0_m + last.length_m

    def horizontal(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Survey path position ``(n,2)``, heading ψ_p (rad, unwrapped), curvature dψ_p/ds (1/m) at arc
        length s."""
        return path_horizontal(self.segments, s)

    def leg_at(self, t_s: float) -> Leg:
        """The leg flown at time ``t_s``."""
        return self.legs[max(int(np.searchsorted([g.t0_s for g in self.legs], t_s, side="right")) - 1, 0)]

    def replan(self, leg: Leg) -> None:
        """Fly ``leg`` from its ``t0_s`` on: the legs after that time are dropped, those before kept."""
        self.legs = [g for g in self.legs if g.t0_s < leg.t0_s] + [leg]

    def path_pose(self, t_s: float) -> tuple[np.ndarray, float, float, float]:
        """Where the guidance stands at ``t_s``: path position ``(2,)`` [n, e], path heading (rad), commanded
        altitude (m, without heave) and its rate (m/s)."""
        leg = self.leg_at(t_s)
        pos, psi, _ = path_horizontal(leg.segments, np.array([self.leg_speed(leg) * (t_s - leg.t0_s)]))
        alt, rate = leg.altitude(np.array([t_s]))
        return pos[0], float(psi[0]), float(alt[0]), float(rate[0])

    def survey_s(self, t_s: float) -> float | None:
        """The survey path's arc length the vehicle is at, at ``t_s`` (None while off the survey)."""
        leg = self.leg_at(t_s)
        return leg.survey_s(self.leg_speed(leg) * (t_s - leg.t0_s))

    def leg_speed(self, leg: Leg) -> float:
        """The speed a leg is flown at (m/s)."""
        return self.spec.speed_mps if leg.speed_mps is None else leg.speed_mps

    def state(self, t_s) -> TrajectoryState:
        """The true state at times ``t_s`` (s since mission start; array or scalar → arrays of shape (n,))."""
        t = np.atleast_1d(np.asarray(t_s, float))
        veh = self.vehicle
        pos_ne = np.empty(t.shape + (2,))
        v = np.empty(t.shape)
        psi_p, kappa, altitude_cmd, altitude_rate = (np.empty(t.shape) for _ in range(4))
        starts = np.array([g.t0_s for g in self.legs])
        which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.legs) - 1)
        for k, leg in enumerate(self.legs):
            m = which == k
            if np.any(m):
                v[m] = self.leg_speed(leg)
                pos_ne[m], psi_p[m], kappa[m] = path_horizontal(leg.segments, v[m] * (t[m] - leg.t0_s))
                altitude_cmd[m], altitude_rate[m] = leg.altitude(t[m])
        vel_ne = v[:, None] * np.stack([np.cos(psi_p), np.sin(psi_p)], axis=-1)

        def sinus(amp, period, phase):
            w = 2.0 * np.pi / period
            return amp * np.sin(w * t + phase), amp * w * np.cos(w * t + phase)

        roll, roll_rate = sinus(np.deg2rad(veh.roll_amplitude_deg), veh.roll_period_s, ROLL_PHASE)
        pitch, pitch_rate = sinus(np.deg2rad(veh.pitch_amplitude_deg), veh.pitch_period_s, PITCH_PHASE)
        dyaw, dyaw_rate = sinus(np.deg2rad(veh.yaw_amplitude_deg), veh.yaw_period_s, YAW_PHASE)
        heave, heave_rate = sinus(veh.heave_amplitude_m, veh.heave_period_s, HEAVE_PHASE)
        yaw_u = psi_p + dyaw
        yaw_rate = kappa * v + dyaw_rate
        altitude = altitude_cmd + heave
        gn, ge = self.seafloor.slope_north, self.seafloor.slope_east
        floor = self.seafloor
        z = floor.plane_depth_at(pos_ne[:, 0], pos_ne[:, 1]) - altitude  # altitude keeping follows the plane
        zdot = gn * vel_ne[:, 0] + ge * vel_ne[:, 1] - heave_rate - altitude_rate
        true_altitude = altitude  # above the relief: the plane's altitude less the relief's height under it
        if floor.has_relief:
            true_altitude = altitude - floor.relief_at(pos_ne[:, 0], pos_ne[:, 1])[0]
        position = np.column_stack([pos_ne, z])
        velocity_ned = np.column_stack([vel_ne, zdot])
        R = rotation_zyx(roll, pitch, yaw_u)
        velocity_body = np.einsum("nji,nj->ni", R, velocity_ned)  # Rᵀ v
        omega = euler_rates_to_body_rates(roll, pitch, roll_rate, pitch_rate, yaw_rate)
        return TrajectoryState(
            t_s=t,
            position_ned=position,
            roll=roll,
            pitch=pitch,
            yaw=wrap_angle(yaw_u),
            euler_rates=np.column_stack([roll_rate, pitch_rate, yaw_rate]),
            velocity_ned=velocity_ned,
            velocity_body=velocity_body,
            omega_body=omega,
            altitude_m=true_altitude,
            R_world_body=R,
        )
