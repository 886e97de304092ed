"""The simulated vehicle's guidance: it flies the trigger's mission commands (issue 19).

A command turns into a new :class:`~.trajectory.Leg` of the true trajectory from the time it is applied
on, starting where the vehicle is (position, path heading and commanded altitude are continuous), and
flown within the vehicle's limits:

* speed: the survey's (``trajectory.speed_mps``), and ``vehicle.inspect_speed_mps`` over an inspection
  pattern (turning at ``vehicle.inspect_yaw_rate_deg_s`` there); constant over a leg (the change
  between legs is a step: the vehicle's acceleration, a second or two in reality, is left out);
* turn rate: the survey's ``trajectory.yaw_rate_deg_s``, so every turn is an arc of radius
  ``R = v / ψ̇``;
* climb and dive rates (``vehicle.climb_rate_mps``, ``vehicle.dive_rate_mps``): the altitude ramps to the
  commanded one and holds it;
* minimum altitude (``vehicle.min_altitude_m``): a command below it is flown at it.

Paths between poses are Dubins' shortest curves (Dubins 1957): of LSL, RSR, LSR, RSL (arc, line, arc)
and LRL, RLR (three arcs, between poses whose end circles are closer than 4R) the shortest that exists
(LSL and RSR always do). They are a car's paths with a bounded turn rate, which is what an AUV at
cruise speed flies.

The commands (``schemas.trigger.MissionCommand``):

* ``goto``: turn towards the waypoint (the shorter way for which it lies outside the turning circle)
  and fly straight at it, and on past it until the next command;
* ``inspect``: a lawn-mower over the area (centre and north/east extent, widened by ``margin_m`` each
  side), its lines along the heading the vehicle arrived on, spaced by the camera's swath at the
  inspection altitude less ``overlap`` (one line over an area narrower than the swath); the first line
  runs on from where the vehicle is, or (asked again after a pass) the vehicle turns back onto it;
* ``resume_survey``: a Dubins path onto the survey, then the survey from there on: where the vehicle left
  it, or (``rejoin: ahead``, the default) beyond the point abreast of the vehicle when that is past it,
  by the least of 0.5, 1, 2 or 3 turn radii that needs no loop, the survey between them left out
  (``survey_skipped_m``);
* ``hold``: loiter where the vehicle is, at the commanded altitude: circles to starboard at the turn
  radius (a flying vehicle has no hover), until the next command (at most ``HOLD_MAX_S``). A hold from
  the survey remembers where it left it, as a goto does, for the resume_survey that follows.

The vehicle flies commands in its *true* position: the bridge converts a waypoint from the navigation
frame, where the trigger gave it, by the navigation error at the time (what a real vehicle steering on its
navigation does). Nothing here imports the transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.common.camera import CameraModel
from services.common.geometry import wrap_angle

from .trajectory import Leg, PathSegment, Trajectory, path_from, path_horizontal

__all__ = ["FlyCommand", "Guidance", "dubins_path", "goto_path", "path_length"]

TWO_PI = 2.0 * math.pi


HOLD_MAX_S = 3600.0  # a hold's circles last this long (s) unless another command comes first


def _dir(psi: float) -> np.ndarray:
    return np.array([math.cos(psi), math.sin(psi)])


def _right(psi: float) -> np.ndarray:
    """Starboard of heading ψ in [north, east]."""
    return np.array([-math.sin(psi), math.cos(psi)])


def _heading(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def _turn(psi_from: float, psi_to: float, sign: float) -> float:
    """The turn (rad, ≥ 0) from one heading to another in direction ``sign`` (+1 starboard)."""
    return (sign * (psi_to - psi_from)) % TWO_PI


def _arc(s0: float, start: np.ndarray, psi: float, sign: float, radius: float, angle: float) -> PathSegment:
    centre = start + sign * radius * _right(psi)
    return PathSegment("arc", s0, radius * angle, np.asarray(start, float), psi, centre, radius, sign)


def _line(s0: float, start: np.ndarray, psi: float, length: float) -> PathSegment:
    return PathSegment("line", s0, length, np.asarray(start, float), psi)


def _append(path: list[PathSegment], seg: PathSegment, tol: float = 1e-9) -> float:
    if seg.length_m > tol:
        path.append(seg)
    return seg.s0_m + seg.length_m


def path_length(path: list[PathSegment]) -> float:
    return path[-1].s0_m + path[-1].length_m if path else 0.0


def _right_to_heading(r: np.ndarray) -> float:
    """The heading whose starboard unit vector is ``r``."""
    return math.atan2(-float(r[0]), float(r[1]))


def dubins_path(
    p0: np.ndarray, psi0: float, p1: np.ndarray, psi1: float, radius: float, s0: float = 0.0
) -> list[PathSegment]:
    """The shortest Dubins path from pose (p0, ψ0) to (p1, ψ1) at turn radius ``radius``: of the CSC
    family (arc, line, arc: LSL, RSR, LSR, RSL) and the CCC family (three arcs: LRL, RLR, between poses
    whose end circles are closer than 4R, such as the U-turn onto a line nearer than 2R).

    Positions [north, east] (m), headings from north (rad). The segments' arc length starts at ``s0``.
    Returns at least one segment (a zero-length line when the poses coincide).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    best: tuple[float, list[PathSegment]] | None = None

    def consider(path: list[PathSegment]) -> None:
        nonlocal best
        total = path_length(path) - s0 if path else 0.0
        if best is None or total < best[0] - 1e-12:
            best = (total, path)

    for a in (1.0, -1.0):
        for b in (1.0, -1.0):
            c0 = p0 + a * radius * _right(psi0)
            c1 = p1 + b * radius * _right(psi1)
            d = c1 - c0
            dist = float(np.hypot(*d))
            if a == b:
                length, theta = dist, _heading(d) if dist > 1e-12 else psi0
            else:
                if dist < 2.0 * radius:
                    continue
                length = math.sqrt(dist * dist - 4.0 * radius * radius)
                theta = _heading(d) + math.atan2(2.0 * a * radius, length)
            path: list[PathSegment] = []
            s = _append(path, _arc(s0, p0, psi0, a, radius, _turn(psi0, theta, a)))
            s = _append(path, _line(s, c0 - a * radius * _right(theta), theta, length))
            _append(path, _arc(s, c1 - b * radius * _right(theta), theta, b, radius, _turn(theta, psi1, b)))
            consider(path)
            if a == b and 1e-9 < dist <= 4.0 * radius:  # CCC: a middle circle turning the other way
                h = math.sqrt(max(4.0 * radius * radius - 0.25 * dist * dist, 0.0))
                perp = np.array([-d[1], d[0]]) / dist
                for side in (1.0, -1.0):
                    c2 = 0.5 * (c0 + c1) + side * h * perp
                    q1, q2 = 0.5 * (c0 + c2), 0.5 * (c2 + c1)
                    h1 = _right_to_heading(a * (c0 - c2) / (2.0 * radius))
                    h2 = _right_to_heading(a * (c1 - c2) / (2.0 * radius))
                    path = []
                    s = _append(path, _arc(s0, p0, psi0, a, radius, _turn(psi0, h1, a)))
                    s = _append(path, _arc(s, q1, h1, -a, radius, _turn(h1, h2, -a)))
                    _append(path, _arc(s, q2, h2, a, radius, _turn(h2, psi1, a)))
                    consider(path)
    assert best is not None  # LSL and RSR always exist
    path = best[1]
    if not path:
        path = [_line(s0, p0, psi0, 0.0)]
    return path


def goto_path(
    p0: np.ndarray, psi0: float, target: np.ndarray, radius: float, s0: float = 0.0, tolerance_m: float = 0.25
) -> list[PathSegment]:
    """Turn towards ``target`` and fly straight at it (then on past it): straight on where it lies ahead
    within ``tolerance_m`` of the track, else the shorter of the two turns for which the target lies
    outside the turning circle; where it lies inside both (closer than the turn allows), a Dubins path to
    the target with the heading from here to there."""
    p0, target = np.asarray(p0, float), np.asarray(target, float)
    rel = target - p0
    along, across = float(rel @ _dir(psi0)), float(rel @ _right(psi0))
    if along > 0.0 and abs(across) <= tolerance_m:  # it lies ahead: straight on over it
        return [_line(s0, p0, psi0, along)]
    best: tuple[float, list[PathSegment]] | None = None
    for a in (1.0, -1.0):
        c = p0 + a * radius * _right(psi0)
        d = target - c
        dist = float(np.hypot(*d))
        if dist < radius:
            continue
        length = math.sqrt(max(dist * dist - radius * radius, 0.0))
        theta = _heading(d) + math.atan2(a * radius, length)
        turn = _turn(psi0, theta, a)
        path: list[PathSegment] = []
        s = _append(path, _arc(s0, p0, psi0, a, radius, turn))
        q = c - a * radius * _right(theta)
        path.append(_line(s, q, theta, length))
        if best is None or radius * turn + length < best[0]:
            best = (radius * turn + length, path)
    if best is not None:
        return best[1]
    path = dubins_path(p0, psi0, target, _heading(target - p0), radius, s0)
    end = path_length(path)
    path.append(_line(end, target, path_horizontal(path, np.array([end]))[1][0], 0.0))
    return path


@dataclass(frozen=True)
class FlyCommand:
    """A mission command as the vehicle flies it: ``kind`` (goto, inspect, resume_survey, hold), the
    target [north, east] in the vehicle's *true* frame (m; None for resume_survey), the altitude to hold
    (m; None: keep), the area's north/east extent (inspect; m), the object's top above the seafloor (m;
    the camera's swath is taken on it) and the trigger it serves."""

    kind: str
    target_ne: tuple[float, float] | None = None
    altitude_m: float | None = None
    extent_ne: tuple[float, float] | None = None
    trigger_id: str | None = None
    object_height_m: float | None = None

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "target_ne": None if self.target_ne is None else [float(x) for x in self.target_ne],
            "altitude_m": self.altitude_m,
            "extent_ne": None if self.extent_ne is None else [float(x) for x in self.extent_ne],
            "trigger_id": self.trigger_id,
            "object_height_m": self.object_height_m,
        }

    @classmethod
    def from_dict(cls, d: dict) -> FlyCommand:
        t, e = d.get("target_ne"), d.get("extent_ne")
        return cls(
            d["kind"],
            None if t is None else (float(t[0]), float(t[1])),
            d.get("altitude_m"),
            None if e is None else (float(e[0]), float(e[1])),
            d.get("trigger_id"),
            d.get("object_height_m"),
        )


@dataclass
class Guidance:
    """Turns :class:`FlyCommand` s into legs of ``trajectory`` (see the module docstring)."""

    trajectory: Trajectory
    camera: CameraModel = field(default_factory=CameraModel)
    margin_m: float = 0.5
    overlap: float = 0.25
    survey_left_s: float | None = None
    """The survey's arc length where the vehicle left it (None while it is on it or never left)."""
    ignored: int = 0
    """Commands not flown (a goto or inspect with no target, an unknown kind)."""
    goto_tolerance_m: float = 0.5
    """A goto target this close to the track ahead is flown over straight on (no loop to hit it exactly:
    the inspection pattern that follows covers the rest)."""
    rejoin: str = "ahead"
    """Where the survey is taken up again: ``ahead`` (the survey point abreast of the vehicle, if past
    where it left, plus the least of 0.5, 1, 2 or 3 turn radii that needs no loop, on the survey line
    it left: what a mission planner does) or ``left`` (exactly where it left)."""
    survey_skipped_m: float = 0.0
    """Survey path left out by rejoining ahead (m)."""
    rejoin_s: float | None = None
    """The survey arc length the last resume_survey heads for: a command that comes before the vehicle
    is back on the survey leaves it there, not where it never was."""
    _now_s: float = 0.0

    def join_point(self, pos: np.ndarray, s_left: float) -> float:
        """The survey arc length to rejoin at (see ``rejoin``): never past the end of the straight survey
        line the vehicle left (the trigger knows the survey by that line alone); where it left in a turn,
        where it left."""
        if self.rejoin == "left":
            return s_left
        traj = self.trajectory
        seg = next(
            (g for g in traj.segments if g.s0_m <= s_left <= g.s0_m + g.length_m + 1e-9), traj.segments[-1]
        )
        if seg.kind != "line":
            return s_left
        end = seg.s0_m + seg.length_m if seg is not traj.segments[-1] else s_left + 200.0
        s = np.arange(s_left, end + 0.25, 0.25)
        ne, _, _ = path_horizontal(traj.segments, s)
        abreast = float(s[int(np.argmin(np.hypot(*(ne - pos).T)))])
        if abreast <= s_left:
            return s_left
        # the nearest join ahead that needs no loop: its Dubins path turns no more than the heading
        # difference and a quarter turn (3 turn radii always does)
        R = self.radius_m
        here, psi, _, _ = traj.path_pose(self._now_s)
        for lead in (0.5 * R, R, 2.0 * R, 3.0 * R):
            s_join = float(min(abreast + lead, end))
            goal, goal_psi, _ = path_horizontal(traj.segments, np.array([s_join]))
            path = dubins_path(here, psi, goal[0], float(goal_psi[0]), R)
            turned = sum(g.length_m / g.radius_m for g in path if g.kind == "arc")
            if turned <= abs(float(wrap_angle(goal_psi[0] - psi))) + 0.5 * math.pi:
                return s_join
        return float(min(abreast + 3.0 * R, end))

    @property
    def radius_m(self) -> float:
        """Turn radius at the survey speed (m)."""
        spec = self.trajectory.spec
        return spec.speed_mps / math.radians(spec.yaw_rate_deg_s)

    @property
    def inspect_radius_m(self) -> float:
        """Turn radius at the inspection speed (m)."""
        veh = self.trajectory.vehicle
        return veh.inspect_speed_mps / math.radians(veh.inspect_yaw_rate_deg_s)

    def _altitude_leg(
        self, t_s: float, kind: str, path: list[PathSegment], altitude: float | None, **kw
    ) -> Leg:
        veh = self.trajectory.vehicle
        _, _, alt0, _ = self.trajectory.path_pose(t_s)
        alt1 = alt0 if altitude is None else max(float(altitude), veh.min_altitude_m)
        rate = veh.climb_rate_mps if alt1 > alt0 else veh.dive_rate_mps
        return Leg(t_s, tuple(path), alt0, alt1, rate, kind, **kw)

    def fly(self, t_s: float, cmd: FlyCommand) -> Leg | None:
        """Apply ``cmd`` from ``t_s`` (s after mission start) on; returns the new leg (None: not flown)."""
        traj = self.trajectory
        self._now_s = float(t_s)
        pos, psi, _, _ = traj.path_pose(t_s)
        on_survey = traj.survey_s(t_s)
        if cmd.kind in ("goto", "inspect") and cmd.target_ne is None:
            self.ignored += 1
            return None
        if cmd.kind in ("goto", "inspect", "hold"):  # where the survey is taken up again:
            if on_survey is not None:  # where it is left now
                self.survey_left_s = on_survey
            elif self.survey_left_s is None and self.rejoin_s is not None:
                self.survey_left_s = self.rejoin_s  # on the way back to it: where it was going to rejoin
        R = self.radius_m
        if cmd.kind == "hold":  # loiter here: circles to starboard at the turn radius, for HOLD_MAX_S
            turns = max(1, math.ceil(HOLD_MAX_S * traj.spec.speed_mps / (2.0 * math.pi * R)))
            path = [_arc(0.0, pos, psi, 1.0, R, 2.0 * math.pi * turns)]
            leg = self._altitude_leg(t_s, "hold", path, cmd.altitude_m, survey_s0_m=None)
        elif cmd.kind == "goto":
            path = goto_path(pos, psi, np.asarray(cmd.target_ne, float), R, tolerance_m=self.goto_tolerance_m)
            leg = self._altitude_leg(t_s, "goto", path, cmd.altitude_m, survey_s0_m=None)
        elif cmd.kind == "inspect":
            path = self.inspect_path(
                pos,
                psi,
                np.asarray(cmd.target_ne, float),
                cmd.extent_ne,
                cmd.altitude_m,
                cmd.object_height_m or 0.0,
            )
            speed = traj.vehicle.inspect_speed_mps
            leg = self._altitude_leg(t_s, "inspect", path, cmd.altitude_m, survey_s0_m=None, speed_mps=speed)
        elif cmd.kind == "resume_survey":
            if on_survey is not None and self.survey_left_s is None:
                return None  # on the survey already
            s_left = self.survey_left_s if self.survey_left_s is not None else 0.0
            s_join = self.join_point(pos, s_left)
            goal, goal_psi, _ = path_horizontal(traj.segments, np.array([s_join]))
            path = dubins_path(pos, psi, goal[0], float(goal_psi[0]), R)
            join = path_length(path)
            path += path_from(traj.segments, s_join, join)
            alt = cmd.altitude_m if cmd.altitude_m is not None else traj.spec.altitude_m
            leg = self._altitude_leg(t_s, "resume", path, alt, survey_from_m=join, survey_s0_m=s_join)
            self.survey_skipped_m += s_join - s_left
            self.survey_left_s = None
            self.rejoin_s = s_join
        else:
            self.ignored += 1
            return None
        traj.replan(leg)
        return leg

    def inspect_path(
        self,
        p0: np.ndarray,
        psi0: float,
        centre: np.ndarray,
        extent_ne: tuple[float, float] | None,
        altitude_m: float | None,
        object_height_m: float = 0.0,
    ) -> list[PathSegment]:
        """The lawn-mower over ``centre`` (see the module docstring), from pose (p0, ψ0).

        Its lines run along ψ0, as few as cover the area's width with swaths overlapping by ``overlap``,
        centred on it. A vehicle short of the area on one of them flies it on from where it is; one past
        the area or beside every line (an inspection asked again after a pass that missed) turns back to
        the nearest line by a Dubins path. Each further line is flown the other way, nearest first."""
        R = self.inspect_radius_m
        ext = np.zeros(2) if extent_ne is None else np.abs(np.asarray(extent_ne, float))
        along_dir, across_dir = _dir(psi0), _right(psi0)
        # the area's extent along and across the lines (its north/east box, turned), with the margin
        half_along = 0.5 * (abs(ext[0] * along_dir[0]) + abs(ext[1] * along_dir[1])) + self.margin_m
        half_across = 0.5 * (abs(ext[0] * across_dir[0]) + abs(ext[1] * across_dir[1])) + self.margin_m
        veh = self.trajectory.vehicle
        alt = max(veh.min_altitude_m if altitude_m is None else altitude_m, veh.min_altitude_m)
        swath = max(self.camera.swath_m(alt - object_height_m), 0.1)  # on the object's top
        spacing = max(swath * (1.0 - self.overlap), 0.05)
        n = 1 if 2.0 * half_across <= swath else int(math.ceil((2.0 * half_across - swath) / spacing)) + 1
        offsets = list((np.arange(n) - 0.5 * (n - 1)) * spacing)
        rel = p0 - centre
        off0, along0 = float(rel @ across_dir), float(rel @ along_dir)
        path: list[PathSegment] = []
        s = 0.0
        pose_p, pose_psi = np.asarray(p0, float), psi0

        def fly_line(offset: float, sign: float) -> None:
            """A Dubins path to the start of the line at ``offset`` (flown along ψ0 for sign +1, against
            it for -1), then the line."""
            nonlocal s, pose_p, pose_psi
            psi = psi0 if sign > 0 else psi0 + math.pi
            start = centre + offset * across_dir - sign * half_along * along_dir
            for seg in dubins_path(pose_p, pose_psi, start, psi, R, s):
                s = _append(path, seg)
            s = _append(path, _line(s, start, psi, 2.0 * half_along))
            pose_p, pose_psi = start + 2.0 * half_along * _dir(psi), psi

        first = min(range(n), key=lambda k: abs(offsets[k] - off0))
        sign = 1.0
        if along0 < half_along - 0.5 and abs(offsets[first] - off0) <= 0.25 * swath:
            # on a line, short of the area's far edge: fly it on from here
            length = half_along - along0
            s = _append(path, _line(0.0, pose_p, psi0, length))
            pose_p = pose_p + length * along_dir
        else:
            sign = -1.0 if along0 > 0.0 else 1.0  # past the middle: come back the other way
            fly_line(offsets[first], sign)
        rest = sorted((k for k in range(n) if k != first), key=lambda k: abs(offsets[k] - offsets[first]))
        for k in rest:
            sign = -sign
            fly_line(offsets[k], sign)
        if not path or path[-1].kind != "line":
            path.append(_line(s, pose_p, float(wrap_angle(pose_psi)), 0.0))
        return path
