"""The approach-and-inspect state machine of paper 001's interactive scenario (Fig. 1(b); issue 7).

"Using sonar images, the AUV roughly scans the seafloor at a long distance away from seafloor. If a
suspected object appears in the sonar image, the AUV approaches close to the seafloor and executes an
optical investigation on the area, including the object. After investigation, the AUV returns to its
original altitude and continues sonar-based searching." (paper 001, II-A)::

    SEARCH ──trigger──► APPROACH ──arrived──► INSPECT ──inspected──► RETURN ──resumed──► SEARCH
                           │ timeout / veto / abort ─────────────────► RETURN
                           INSPECT ── veto / abort ──────────────────► RETURN

Every call returns a :class:`ScenarioOutput`: the transitions it made (state, previous, trigger id,
reason) and the mission commands the vehicle controller needs, the values of
``schemas.trigger.TriggerState`` and ``schemas.trigger.MissionCommand``:

* entering APPROACH: ``goto`` a waypoint over the object at ``inspection_altitude_m`` (higher over a
  tall object: ``inspection_clearance_m`` above the highest top known within
  ``clearance_area_margin_m`` of it, the object's own, other triggers' and the map's, each at
  height + 2σ), with ``approach_timeout_s``; again (same trigger, no transition) when a revision moves
  the object by more than ``waypoint_update_m``, or when that altitude must rise (checked every
  ``altitude_check_s`` and on each revision, in APPROACH and INSPECT alike; it never comes down);
* entering INSPECT (the vehicle within ``arrival_radius_m`` of the waypoint, horizontally): ``inspect``
  over it (its extent and height with it). ``inspect_until: coverage`` (default): the camera
  (:mod:`services.common.camera`), placed by each navigation state with its heading and altitude from
  the approach on, images the trigger's footprint cells on the object's top; at ``coverage_target`` the
  machine goes to RETURN (reason ``inspected``). A vehicle that passed the area and is
  ``reinspect_distance_m`` beyond it short of the target is sent over it again (``inspect``), up to
  ``max_inspect_passes`` (then ``inspect_incomplete``); after ``inspect_timeout_s``, ``inspect_timeout``.
  The area is the trigger's as it stood on arrival: a revision during the inspection (the map of a
  vehicle circling low over it) changes neither the area nor the pattern;
  ``inspect_until: duration``: RETURN after ``inspect_duration_s`` (reason ``inspected``);
* APPROACH past its timeout: RETURN (reason ``timeout``);
* entering RETURN: ``resume_survey`` at ``survey_altitude_m`` towards the point where the survey was left
  and its survey line; back to SEARCH when the vehicle is within ``return_radius_m`` of that point, or of
  the survey line through it ahead of it and heading along it (headings known), and within
  ``altitude_tolerance_m`` of the survey altitude when an altitude is given; after ``return_timeout_s``;
  or at once when ``return_mode`` is ``"immediate"`` (a vehicle that does not fly).

Triggers that arrive while the machine is busy wait in a FIFO queue; the next one starts when the
machine is back in SEARCH. With ``require_acknowledge`` a trigger waits until an operator acknowledges
it; meanwhile the vehicle keeps its survey, or with ``while_awaiting: loiter`` holds where it is
(``hold``, SEARCH → SEARCH ``awaiting_operator``) until an acknowledgement, a veto of the last waiting
trigger (``resume_survey``, reason ``veto``) or ``loiter_timeout_s`` (``loiter_timeout``). An operator
(an identity in ``operators``) may acknowledge or veto a trigger (a veto of the active
trigger aborts it to RETURN, of a queued one removes it; a vetoed trigger is never served) and abort the
active inspection (the queue goes on). Commands from anyone else raise
:class:`UnauthorisedOperatorError` and are counted in ``rejected_commands``.

The machine moves only on :meth:`ScenarioMachine.step` with a time and a vehicle position (and heading
and altitude), so a test drives it by those inputs alone; the closed-loop demo's simulated vehicle flies
its commands (services/sensor_bridge/sim/guidance.py). Nothing here imports the transport.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import FlsightError

from ..common.camera import CameraModel, footprint_points
from .objects import TriggerEvent

__all__ = [
    "ScenarioError",
    "UnauthorisedOperatorError",
    "UnknownTriggerError",
    "ScenarioConfig",
    "ScenarioState",
    "Transition",
    "MissionCommandOut",
    "ScenarioOutput",
    "ScenarioMachine",
]

ScenarioState = Literal["SEARCH", "APPROACH", "INSPECT", "RETURN"]
TriggerStatus = Literal["queued", "active", "inspected", "timeout", "vetoed", "aborted"]


class ScenarioError(FlsightError):
    """An operator command the scenario cannot accept."""


class UnauthorisedOperatorError(ScenarioError):
    """The command's operator identity is not in ``ScenarioConfig.operators``: it was ignored and counted.

    Add the identity to the configuration if that operator should be able to command the vehicle.
    """


class UnknownTriggerError(ScenarioError):
    """The command names a trigger this machine never received: check the id (``trg-0001`` ...)."""


class ScenarioConfig(BaseModel):
    """Settings of the approach-and-inspect scenario (distances m, altitudes m above seafloor, times s)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    inspection_altitude_m: float = Field(1.5, gt=0, description="Altitude for the camera inspection (m).")
    inspection_clearance_m: float = Field(
        1.0,
        gt=0,
        description="Over a tall object the inspection flies at least this far above its top (m), and above "
        "every top known near it (clearance_area_margin_m), each at its height + 2σ: the altitude is "
        "max(inspection_altitude_m, that).",
    )
    clearance_area_margin_m: float = Field(
        3.0,
        ge=0,
        description="The inspection altitude clears the highest thing known within this of the object's box "
        "(m): every trigger there, at its height + 2σ, and the map's tops there (the service's grid, at "
        "top + 2σ). The lawn-mower flies 0.5 m beyond the box and turns at radius 1.43 m (0.5 m/s at "
        "20°/s): 3 m holds both turns of a line end.",
    )
    altitude_check_s: float = Field(
        2.0,
        gt=0,
        description="In APPROACH and INSPECT the altitude is worked out again this often (s of stamps), "
        "and on each revision; one that must rise by more than 5 cm re-issues the command. It never "
        "comes down within one inspection.",
    )
    line_settle_s: float = Field(
        20.0,
        ge=0,
        description="A trigger served within this long (s) of the last return's end keeps that return's "
        "survey point and heading as where the survey was left: the vehicle may still be turning onto "
        "the line (back within return_radius_m of the point, or timed out), so its own pose is not the "
        "line's.",
    )
    survey_altitude_m: float = Field(3.0, gt=0, description="Altitude of the sonar survey to return to (m).")
    approach_timeout_s: float = Field(120.0, gt=0, description="Give up the approach after this long (s).")
    arrival_radius_m: float = Field(
        1.0, gt=0, description="Within this horizontal distance of the waypoint the inspection starts (m)."
    )
    inspect_until: Literal["coverage", "duration"] = Field(
        "coverage",
        description="'coverage': the inspection ends when the camera, placed by the navigation, has imaged "
        "coverage_target of the object's footprint (or after inspect_timeout_s); 'duration': after "
        "inspect_duration_s (a vehicle that does not fly, or reports no heading).",
    )
    inspect_duration_s: float = Field(
        20.0, gt=0, description="How long the inspection lasts (s; 'duration')."
    )
    inspect_timeout_s: float = Field(
        240.0, gt=0, description="An inspection short of its coverage ends after this long (s; 'coverage')."
    )
    coverage_target: float = Field(
        0.95, gt=0, le=1, description="Fraction of the footprint the camera must image ('coverage')."
    )
    coverage_margin_m: float = Field(
        0.3,
        ge=0,
        description="'coverage': the footprint to image is the trigger's box grown by this (and 2σ of its "
        "position) each side (m): the sonar has mapped the object's lit side, not yet all of it.",
    )
    reinspect_distance_m: float = Field(
        15.0,
        gt=0,
        description="'coverage': a vehicle this far from the area (beyond its half extent) after passing "
        "over it short of the coverage is sent over it again (m; above the pattern's turns, 2 turn radii).",
    )
    max_inspect_passes: int = Field(
        3, ge=1, description="'coverage': passes over the area before the inspection ends short of it."
    )
    camera_fov_along_deg: float = Field(45.0, gt=0, lt=170, description="Camera field of view along (deg).")
    camera_fov_across_deg: float = Field(60.0, gt=0, lt=170, description="Camera field of view across (deg).")
    camera_visibility_m: float = Field(
        2.5, gt=0, description="Slant range the camera sees to in this water (m; turbidity)."
    )
    return_mode: Literal["position", "immediate"] = Field(
        "position",
        description="'position': back in SEARCH when the vehicle is back at the survey point and altitude; "
        "'immediate': at once (simulation, where the vehicle does not fly the approach).",
    )
    return_radius_m: float = Field(
        2.0, gt=0, description="Within this horizontal distance of the survey point the survey resumes (m)."
    )
    altitude_tolerance_m: float = Field(
        0.5, gt=0, description="Back at survey altitude when within this of it (m; checked when given)."
    )
    return_timeout_s: float = Field(120.0, gt=0, description="Resume the survey after this long anyway (s).")
    waypoint_update_m: float = Field(
        0.3, ge=0, description="A revision moving the object more than this re-issues the goto (m)."
    )
    require_acknowledge: bool = Field(
        False, description="A trigger waits in the queue until an operator acknowledges it."
    )
    while_awaiting: Literal["survey", "loiter"] = Field(
        "survey",
        description="With require_acknowledge, what the vehicle does while a trigger waits for an "
        "operator: 'survey' keeps its line (the trigger is served from wherever the vehicle is when it "
        "is acknowledged); 'loiter' holds at survey altitude where it is (command 'hold': circles of its "
        "turn radius) until each waiting trigger is acknowledged (the approach starts from there) or "
        "vetoed (it resumes its line where it left it), or loiter_timeout_s passes.",
    )
    loiter_timeout_s: float = Field(
        600.0,
        gt=0,
        description="'loiter': with no operator's decision after this long the vehicle resumes its survey "
        "(s; a link that dropped must not hold it for ever); the triggers stay queued for the operator.",
    )
    operators: list[str] = Field(
        default_factory=list, description="Operator identities whose commands are accepted (none: nobody's)."
    )


@dataclass(frozen=True)
class Transition:
    """One state change at ``stamp_ns`` (UTC ns): ``previous`` → ``state`` for ``trigger_id``, by ``reason``.

    Reasons: trigger, arrived, inspected, inspect_timeout, timeout, veto, abort, resumed, return_timeout,
    simulation, awaiting_operator (SEARCH → SEARCH: a hold begins), loiter_timeout.
    """

    stamp_ns: int
    state: ScenarioState
    previous: ScenarioState
    trigger_id: str | None
    reason: str


@dataclass(frozen=True)
class MissionCommandOut:
    """What the vehicle controller must do next (the fields of ``schemas.trigger.MissionCommand``).

    ``command``: 'goto' | 'inspect' | 'resume_survey' | 'hold' (loiter where ``waypoint_ned`` is, the
    vehicle's position, at ``altitude_m``, until the next command). ``waypoint_ned`` ``(3,)``: target
    (m, world NED; its down is the object's seafloor down minus the inspection altitude, or the
    vehicle's last down when the seafloor depth is unknown, NaN only when neither is known; hold
    ``altitude_m``).
    ``altitude_m``: altitude to hold (m above the seafloor). ``timeout_s``: give up after (s).
    ``survey_line``: the survey leg to resume (resume_survey only, None if never told). ``extent_ne``
    ``(2,)``: north/east extent of the area to inspect (m; goto and inspect), else None;
    ``object_height_m`` its top above the seafloor (m), the camera's footprint being smaller on it.
    """

    stamp_ns: int
    command: Literal["goto", "inspect", "resume_survey", "hold"]
    trigger_id: str | None
    waypoint_ned: np.ndarray
    altitude_m: float
    timeout_s: float
    survey_line: int | None = None
    extent_ne: np.ndarray | None = None
    object_height_m: float | None = None


@dataclass
class ScenarioOutput:
    """What one call did: transitions then commands, in the order they happened."""

    transitions: list[Transition] = field(default_factory=list)
    commands: list[MissionCommandOut] = field(default_factory=list)

    def extend(self, other: ScenarioOutput) -> None:
        self.transitions += other.transitions
        self.commands += other.commands


def _boxes_meet(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two boxes ``[n0, n1, e0, e1]`` overlap (touching counts)."""
    return bool(a[0] <= b[1] and b[0] <= a[1] and a[2] <= b[3] and b[2] <= a[3])


def _horizontal_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


class ScenarioMachine:
    """SEARCH → APPROACH → INSPECT → RETURN → SEARCH, driven by triggers, time and vehicle position."""

    def __init__(self, config: ScenarioConfig | None = None) -> None:
        self.config = config or ScenarioConfig()
        self.state: ScenarioState = "SEARCH"
        self.active_trigger_id: str | None = None
        self.rejected_commands = 0
        self.ignored_revisions = 0
        self._triggers: dict[str, TriggerEvent] = {}
        self._status: dict[str, TriggerStatus] = {}
        self._acknowledged: set[str] = set()
        self._decided_by: dict[str, str] = {}  # trigger id -> the operator who last acknowledged/vetoed it
        self._queue: deque[str] = deque()
        self._entered_ns = 0
        self._waypoint = np.full(3, np.nan)
        self._vehicle = np.full(3, np.nan)
        self._survey_line: int | None = None
        self._resume_point = np.full(3, np.nan)
        cfg = self.config
        self.camera = CameraModel(
            cfg.camera_fov_along_deg, cfg.camera_fov_across_deg, cfg.camera_visibility_m
        )
        self._poses: list[tuple[float, float, float, float]] = []  # (n, e, yaw, altitude) since APPROACH
        self._points = np.zeros((0, 2))  # the active trigger's footprint, as cell centres
        self._point_height = 0.0
        self._seen = np.zeros(0, bool)
        self._yaw: float | None = None  # the newest heading stepped on (rad)
        self._resume_heading: float | None = None  # the heading where the survey was left
        self._passes, self._over_area = 0, False  # passes over the area; near it since the last one
        self.coverage_of: dict[str, float] = {}
        """Per trigger served: the fraction of its footprint the camera imaged (navigation's estimate)."""
        self.area_top: Callable[[np.ndarray], float | None] | None = None
        """The highest top (m above the floor, + 2σ) the map knows within a box ``[n0, n1, e0, e1]`` (m), or
        None; the trigger service sets it from its grid (clearance_area_margin_m)."""
        self._commanded_altitude = math.nan  # the altitude of the last goto/inspect sent (m)
        self._altitude_checked_ns = 0
        self.altitude_raises = 0
        """Commands re-issued because the area's known top rose (the health counts them)."""
        self._holding_since: int | None = None  # 'loiter': when the hold for waiting triggers began
        self._left: tuple[np.ndarray, float | None] | None = None  # where (and heading) the survey was left
        self._waited: set[str] = set()  # triggers a hold has already waited for
        self._returned_ns: int | None = None  # when the last return ended (RETURN → SEARCH)

    # -- views --------------------------------------------------------------------------------

    @property
    def queue(self) -> tuple[str, ...]:
        """Trigger ids waiting to be served, first first."""
        return tuple(self._queue)

    def restore(self, events, statuses: dict[str, tuple[str, bool, str | None]]) -> None:
        """After a restart: the triggers the store holds (their newest revisions, in the order raised) and
        where each stood. A trigger that was *active* when the service stopped (its approach or
        inspection interrupted) is queued again ahead of the others, so it is served first; one that
        ended (inspected, timeout, vetoed, aborted) stays ended; one without a saved status is queued.
        Call on a fresh machine, before any other input."""
        if self._status:
            raise ScenarioError("restore() needs a fresh machine: it already holds triggers")
        interrupted, waiting = [], []
        for ev in events:
            tid = ev.trigger_id
            status, acknowledged, operator = statuses.get(tid, ("queued", False, None))
            if status not in ("queued", "active", "inspected", "timeout", "vetoed", "aborted"):
                raise ScenarioError(f"stored status {status!r} of {tid} is not one this machine knows")
            self._triggers[tid] = ev
            if acknowledged:
                self._acknowledged.add(tid)
            if operator:
                self._decided_by[tid] = operator
            if status == "active":
                interrupted.append(tid)
                status = "queued"
            elif status == "queued":
                waiting.append(tid)
            self._status[tid] = status
        self._queue = deque([*interrupted, *waiting])

    @property
    def coverage(self) -> float | None:
        """The active trigger's footprint fraction imaged so far (None when no trigger is active)."""
        if self.active_trigger_id is None:
            return None
        return self.coverage_of.get(self.active_trigger_id, 0.0)

    @property
    def trigger_ids(self) -> tuple[str, ...]:
        """Every trigger received, in the order received."""
        return tuple(self._status)

    def acknowledged(self, trigger_id: str) -> bool:
        return trigger_id in self._acknowledged

    def decided_by(self, trigger_id: str) -> str | None:
        """The operator who last acknowledged or vetoed ``trigger_id`` (None if nobody did)."""
        return self._decided_by.get(trigger_id)

    def status(self, trigger_id: str) -> TriggerStatus:
        """Where a trigger stands: queued, active, inspected, timeout, vetoed or aborted."""
        if trigger_id not in self._status:
            raise UnknownTriggerError(f"no trigger {trigger_id!r} was received")
        return self._status[trigger_id]

    # -- inputs -------------------------------------------------------------------------------

    def on_trigger(self, event: TriggerEvent, now_ns: int) -> ScenarioOutput:
        """A trigger (``is_new``) is queued and served when the machine is free; a revision updates it.

        A new trigger already received (republished after a crash) is ignored. A revision of the active
        trigger in APPROACH that moves the object by more than ``waypoint_update_m`` re-issues the goto.
        """
        out = ScenarioOutput()
        tid = event.trigger_id
        if tid not in self._triggers:
            if not event.is_new:
                self.ignored_revisions += 1  # a revision of a trigger raised before this machine started
                return out
            self._triggers[tid] = event
            self._status[tid] = "queued"
            self._queue.append(tid)
            if self.state == "SEARCH":
                out.extend(self._dispatch(now_ns))
            return out
        if event.is_new or event.revision <= self._triggers[tid].revision:
            return out
        old = self._triggers[tid]
        self._triggers[tid] = event
        if tid == self.active_trigger_id and self.state == "APPROACH":
            self._footprint(event)  # a closer look: the coverage is of the object as now estimated
        if tid == self.active_trigger_id and self.state == "APPROACH":
            moved = _horizontal_distance(old.position_ned, event.position_ned)
            if moved > self.config.waypoint_update_m:
                self._waypoint = self._waypoint_over(event)
                elapsed = (int(now_ns) - self._entered_ns) * 1e-9
                remaining = max(self.config.approach_timeout_s - elapsed, 1e-3)
                out.commands.append(self._goto(now_ns, tid, remaining))
                return out
        if self.state in ("APPROACH", "INSPECT") and self.active_trigger_id is not None:
            out.extend(self._raise_altitude(now_ns))  # any revision may raise the area's known top
        return out

    def step(
        self,
        now_ns: int,
        vehicle_position_ned: np.ndarray,
        altitude_m: float | None = None,
        survey_line: int | None = None,
        yaw_rad: float | None = None,
    ) -> ScenarioOutput:
        """Advance with the time ``now_ns`` (UTC ns) and the vehicle position (m, world NED, ``(3,)``).

        ``altitude_m``: vehicle altitude (m; None unknown) for the return check and the camera.
        ``survey_line``: the leg the survey is on (recorded in SEARCH, resumed after the inspection).
        ``yaw_rad``: heading (rad; None unknown), which turns the camera's footprint.
        """
        cfg = self.config
        now_ns = int(now_ns)
        self._vehicle = np.asarray(vehicle_position_ned, float).reshape(3).copy()
        out = ScenarioOutput()
        self._yaw = float(yaw_rad) if yaw_rad is not None and math.isfinite(yaw_rad) else None
        if self.state == "SEARCH":
            if survey_line is not None and self._holding_since is None:
                self._survey_line = int(survey_line)
            out.extend(self._dispatch(now_ns))
            held = self._holding_since
            if held is not None and (now_ns - held) * 1e-9 >= cfg.loiter_timeout_s:
                out.extend(self._end_hold(now_ns, "loiter_timeout"))
            return out
        elapsed = (now_ns - self._entered_ns) * 1e-9
        if self.state in ("APPROACH", "INSPECT") and yaw_rad is not None and altitude_m is not None:
            if math.isfinite(yaw_rad) and math.isfinite(altitude_m):
                north, east = float(self._vehicle[0]), float(self._vehicle[1])
                self._look(north, east, float(yaw_rad), float(altitude_m))
        if self.state in ("APPROACH", "INSPECT"):
            if (now_ns - self._altitude_checked_ns) * 1e-9 >= cfg.altitude_check_s:
                out.extend(self._raise_altitude(now_ns))
        if self.state == "APPROACH":
            if _horizontal_distance(self._vehicle, self._waypoint) <= cfg.arrival_radius_m:
                out.transitions.append(self._enter(now_ns, "INSPECT", "arrived"))
                self._passes, self._over_area = 1, True
                out.commands.append(
                    self._inspect(
                        now_ns,
                        cfg.inspect_duration_s if cfg.inspect_until == "duration" else cfg.inspect_timeout_s,
                    )
                )
            elif elapsed >= cfg.approach_timeout_s:
                out.extend(self._to_return(now_ns, "timeout", "timeout"))
        elif self.state == "INSPECT":
            if cfg.inspect_until == "duration":
                if elapsed >= cfg.inspect_duration_s:
                    out.extend(self._to_return(now_ns, "inspected", "inspected"))
            elif (self.coverage or 0.0) >= cfg.coverage_target:
                out.extend(self._to_return(now_ns, "inspected", "inspected"))
            elif elapsed >= cfg.inspect_timeout_s:
                out.extend(self._to_return(now_ns, "inspect_timeout", "timeout"))
            else:
                out.extend(self._another_pass(now_ns))
        elif self.state == "RETURN":
            near = self._back_on_line()
            if altitude_m is not None and math.isfinite(altitude_m):
                near = near and abs(altitude_m - cfg.survey_altitude_m) <= cfg.altitude_tolerance_m
            if near or not np.isfinite(self._resume_point[:2]).all():
                out.extend(self._to_search(now_ns, "resumed"))
            elif elapsed >= cfg.return_timeout_s:
                out.extend(self._to_search(now_ns, "return_timeout"))
        return out

    def operator(self, action: str, trigger_id: str | None, operator: str, now_ns: int) -> ScenarioOutput:
        """An operator's command: ``acknowledge`` or ``veto`` a trigger, or ``abort`` the active inspection.

        Raises :class:`UnauthorisedOperatorError` (counted) for an identity not in ``operators``,
        :class:`UnknownTriggerError` (counted) for a trigger never received, :class:`ScenarioError`
        (counted) for an unknown action or a missing trigger id.
        """
        if operator not in self.config.operators:
            self.rejected_commands += 1
            raise UnauthorisedOperatorError(
                f"operator {operator!r} is not authorised (ScenarioConfig.operators); "
                f"command {action!r} ignored"
            )
        out = ScenarioOutput()
        now_ns = int(now_ns)
        if action == "reset_navigation":
            return out  # navigation's command (services/navigation), not the trigger's
        if action == "abort":
            if self.state in ("APPROACH", "INSPECT"):
                out.extend(self._to_return(now_ns, "abort", "aborted"))
            return out
        if action not in ("acknowledge", "veto"):
            self.rejected_commands += 1
            raise ScenarioError(f"unknown operator action {action!r}; expected acknowledge, veto or abort")
        if trigger_id is None or trigger_id not in self._status:
            self.rejected_commands += 1
            raise UnknownTriggerError(f"{action} names trigger {trigger_id!r}, which was never received")
        self._decided_by[trigger_id] = operator
        if action == "acknowledge":
            self._acknowledged.add(trigger_id)
            if self.state == "SEARCH":
                out.extend(self._dispatch(now_ns))
            return out
        # veto
        if trigger_id == self.active_trigger_id:
            out.extend(self._to_return(now_ns, "veto", "vetoed"))
        elif self._status[trigger_id] == "queued":
            self._queue.remove(trigger_id)
            self._status[trigger_id] = "vetoed"
            if self.state == "SEARCH" and self._holding_since is not None and not self._waiting():
                out.extend(self._end_hold(now_ns, "veto"))  # nothing left to wait for: back to the line
        return out

    # -- transitions --------------------------------------------------------------------------

    def _enter(self, now_ns: int, state: ScenarioState, reason: str) -> Transition:
        tr = Transition(now_ns, state, self.state, self.active_trigger_id, reason)
        self.state = state
        self._entered_ns = now_ns
        return tr

    def _dispatch(self, now_ns: int) -> ScenarioOutput:
        """In SEARCH: start the approach of the first eligible queued trigger; with none, and a trigger
        waiting for an operator under ``while_awaiting: loiter``, hold (:meth:`_hold`)."""
        out = ScenarioOutput()
        for tid in self._queue:
            if self.config.require_acknowledge and tid not in self._acknowledged:
                continue
            self._queue.remove(tid)
            self.active_trigger_id = tid
            self._status[tid] = "active"
            # where the survey is left: here, where the vehicle left it to loiter, or, just after a return,
            # where that return was going (line_settle_s)
            here = (self._vehicle.copy(), self._yaw)
            returned = self._returned_ns
            if returned is not None and (int(now_ns) - returned) * 1e-9 <= self.config.line_settle_s:
                here = (self._resume_point.copy(), self._resume_heading)
            self._resume_point, self._resume_heading = self._left or here
            self._holding_since, self._left = None, None
            self._commanded_altitude = math.nan
            self._altitude_checked_ns = int(now_ns)
            self._waypoint = self._waypoint_over(self._triggers[tid])
            self._poses = []
            self.coverage_of[tid] = 0.0
            self._footprint(self._triggers[tid])
            out.transitions.append(self._enter(now_ns, "APPROACH", "trigger"))
            out.commands.append(self._goto(now_ns, tid, self.config.approach_timeout_s))
            return out
        return self._hold(now_ns)

    def _waiting(self) -> list[str]:
        return [t for t in self._queue if t not in self._acknowledged]

    def _hold(self, now_ns: int) -> ScenarioOutput:
        """'loiter' (require_acknowledge): a trigger no hold has waited for yet waits for an operator, so
        the vehicle holds where it is, at survey altitude (command 'hold', transition SEARCH → SEARCH
        'awaiting_operator'); where it left the survey is kept for the approach's return."""
        cfg, out = self.config, ScenarioOutput()
        fresh = [t for t in self._waiting() if t not in self._waited]
        if not (cfg.require_acknowledge and cfg.while_awaiting == "loiter" and fresh):
            return out
        self._waited.update(fresh)
        if self._holding_since is not None or not np.isfinite(self._vehicle).all():
            return out
        self._holding_since = int(now_ns)
        self._left = (self._vehicle.copy(), self._yaw)
        out.transitions.append(self._enter(now_ns, "SEARCH", "awaiting_operator"))
        out.commands.append(
            MissionCommandOut(
                int(now_ns), "hold", fresh[0], self._vehicle.copy(), cfg.survey_altitude_m,
                cfg.loiter_timeout_s,
            )  # fmt: skip
        )
        return out

    def _end_hold(self, now_ns: int, reason: str) -> ScenarioOutput:
        """Back to the survey from a hold: every waiting trigger was vetoed, or loiter_timeout_s passed
        (``reason`` 'veto' / 'loiter_timeout'); resume_survey where the vehicle left its line."""
        out = ScenarioOutput()
        if self._holding_since is None or self._left is None:
            return out
        point = self._left[0]
        self._holding_since, self._left = None, None
        out.transitions.append(self._enter(now_ns, "SEARCH", reason))
        out.commands.append(
            MissionCommandOut(
                int(now_ns), "resume_survey", None, point.copy(), self.config.survey_altitude_m,
                self.config.return_timeout_s, self._survey_line,
            )
        )  # fmt: skip
        return out

    def _to_return(self, now_ns: int, reason: str, status: TriggerStatus) -> ScenarioOutput:
        out = ScenarioOutput()
        if self.active_trigger_id is not None:
            self._status[self.active_trigger_id] = status
        out.transitions.append(self._enter(now_ns, "RETURN", reason))
        out.commands.append(
            MissionCommandOut(
                now_ns,
                "resume_survey",
                self.active_trigger_id,
                self._resume_point.copy(),
                self.config.survey_altitude_m,
                self.config.return_timeout_s,
                self._survey_line,
            )
        )
        if self.config.return_mode == "immediate":
            out.extend(self._to_search(now_ns, "simulation"))
        return out

    def _to_search(self, now_ns: int, reason: str) -> ScenarioOutput:
        out = ScenarioOutput()
        self._returned_ns = int(now_ns)
        out.transitions.append(self._enter(now_ns, "SEARCH", reason))
        self.active_trigger_id = None
        out.extend(self._dispatch(now_ns))
        return out

    def _waypoint_over(self, event: TriggerEvent, altitude: float | None = None) -> np.ndarray:
        down = float(event.position_ned[2]) - (self._altitude(event) if altitude is None else altitude)
        if not math.isfinite(down):
            down = float(self._vehicle[2])
        return np.array([float(event.position_ned[0]), float(event.position_ned[1]), down])

    def _goto(self, now_ns: int, tid: str, timeout_s: float) -> MissionCommandOut:
        alt = self._commanded()
        return MissionCommandOut(
            int(now_ns), "goto", tid, self._waypoint.copy(), alt, timeout_s,
            extent_ne=self._extent(), object_height_m=self._object_height(),
        )  # fmt: skip

    def _inspect(self, now_ns: int, timeout_s: float) -> MissionCommandOut:
        alt = self._commanded()
        return MissionCommandOut(
            int(now_ns), "inspect", self.active_trigger_id, self._waypoint.copy(), alt,
            timeout_s, extent_ne=self._extent(), object_height_m=self._object_height(),
        )  # fmt: skip

    def _commanded(self) -> float:
        """The altitude to command: the area's (:meth:`_altitude`), never below what this trigger's
        commands already asked for; the waypoint's depth follows it."""
        alt = self._altitude()
        if math.isfinite(self._commanded_altitude):
            alt = max(alt, self._commanded_altitude)
        self._commanded_altitude = alt
        ev = self._triggers.get(self.active_trigger_id or "")
        if ev is not None and np.isfinite(self._waypoint).all():
            self._waypoint = self._waypoint_over(ev, alt)
        return alt

    def _raise_altitude(self, now_ns: int) -> ScenarioOutput:
        """APPROACH / INSPECT: the command again, higher, where the area's known top now needs more than
        5 cm more altitude than was commanded (checked every ``altitude_check_s`` and on revisions)."""
        out = ScenarioOutput()
        self._altitude_checked_ns = int(now_ns)
        if not self._altitude() > self._commanded_altitude + 0.05:
            return out
        self.altitude_raises += 1
        elapsed = (int(now_ns) - self._entered_ns) * 1e-9
        tid = self.active_trigger_id
        if self.state == "APPROACH" and tid is not None:
            out.commands.append(self._goto(now_ns, tid, max(self.config.approach_timeout_s - elapsed, 1e-3)))
        elif self.state == "INSPECT":
            cfg = self.config
            limit = cfg.inspect_duration_s if cfg.inspect_until == "duration" else cfg.inspect_timeout_s
            out.commands.append(self._inspect(now_ns, max(limit - elapsed, 1e-3)))
        return out

    def _back_on_line(self) -> bool:
        """RETURN: within ``return_radius_m`` of the point where the survey was left or, with headings
        known, of the survey line through it (ahead of it, heading within 30° of the line's): a vehicle
        that takes the survey up again beyond where it left it is back too."""
        r = self.config.return_radius_m
        if _horizontal_distance(self._vehicle, self._resume_point) <= r:
            return True
        if self._resume_heading is None or self._yaw is None:
            return False
        d = self._vehicle[:2] - self._resume_point[:2]
        h = self._resume_heading
        along, across = d[0] * math.cos(h) + d[1] * math.sin(h), -d[0] * math.sin(h) + d[1] * math.cos(h)
        turned = abs(math.remainder(self._yaw - h, 2 * math.pi))
        return bool(along >= 0.0 and abs(across) <= r and turned <= math.radians(30.0))

    def _another_pass(self, now_ns: int) -> ScenarioOutput:
        """'coverage': the vehicle went over the area and away, short of the coverage: once it is
        ``reinspect_distance_m`` beyond the area, ``inspect`` again (it turns back), up to
        ``max_inspect_passes``; then the inspection ends (reason ``inspect_incomplete``)."""
        cfg, out = self.config, ScenarioOutput()
        ext = self._extent()
        reach = cfg.reinspect_distance_m + (0.5 * float(np.hypot(*ext)) if ext is not None else 0.0)
        d = _horizontal_distance(self._vehicle, self._waypoint)
        if d <= reach:
            self._over_area = True
            return out
        if not self._over_area:
            return out
        self._over_area = False
        if self._passes >= cfg.max_inspect_passes:
            return self._to_return(now_ns, "inspect_incomplete", "timeout")
        self._passes += 1
        elapsed = (int(now_ns) - self._entered_ns) * 1e-9
        out.commands.append(self._inspect(now_ns, max(cfg.inspect_timeout_s - elapsed, 1e-3)))
        return out

    def _altitude(self, event: TriggerEvent | None = None) -> float:
        """The inspection altitude over the active trigger's object (or ``event``'s): the configured one,
        or ``inspection_clearance_m`` over the highest thing known in the area the inspection flies (its
        box grown by ``clearance_area_margin_m``) where that is higher: the object's top at height + 2σ,
        every other trigger's whose box reaches into the area, and the map's tops there
        (:attr:`area_top`). The object's own height alone is not enough: the first trigger on a wreck
        may be one low corner of it (issue 19's note: a wreck triggered at 0.22 m for its 1.5 m)."""
        cfg = self.config
        ev = event if event is not None else self._triggers.get(self.active_trigger_id or "")
        if ev is None:
            return cfg.inspection_altitude_m
        m = cfg.clearance_area_margin_m
        area = np.asarray(ev.bbox_ne, float) + np.array([-m, m, -m, m])
        top = -math.inf
        for other in self._triggers.values():
            if other is ev or _boxes_meet(np.asarray(other.bbox_ne, float), area):
                if math.isfinite(other.height_m):
                    sigma = other.height_sigma_m if math.isfinite(other.height_sigma_m) else 0.0
                    top = max(top, float(other.height_m) + 2.0 * sigma)
        if self.area_top is not None:
            mapped = self.area_top(area)
            if mapped is not None and math.isfinite(mapped):
                top = max(top, float(mapped))
        return max(cfg.inspection_altitude_m, top + cfg.inspection_clearance_m)

    def _object_height(self) -> float | None:
        ev = self._triggers.get(self.active_trigger_id or "")
        return None if ev is None or not math.isfinite(ev.height_m) else max(float(ev.height_m), 0.0)

    def _extent(self) -> np.ndarray | None:
        ev = self._triggers.get(self.active_trigger_id or "")
        return None if ev is None else np.asarray(ev.footprint_m, float).copy()

    # -- the camera's coverage (services.common.camera) ---------------------------------------

    def _footprint(self, ev: TriggerEvent) -> None:
        """The active trigger's footprint as points (at most ~4000, at least 5 cm apart) to be imaged,
        its top ``height_m`` above the floor; the poses seen so far are looked at again. The footprint is
        the trigger's box grown each side by ``coverage_margin_m`` and twice its position σ: the sonar
        maps an object's lit side first (its far side is in its shadow), and covering the box where the
        map put it would leave out what the position error moved out of it."""
        sigma = ev.position_sigma_m if math.isfinite(ev.position_sigma_m) else 0.0
        grow = self.config.coverage_margin_m + 2.0 * sigma
        box = np.asarray(ev.bbox_ne, float) + np.array([-grow, grow, -grow, grow])
        area = max((box[1] - box[0]) * (box[3] - box[2]), 0.0)
        self._points = footprint_points(box, max(0.05, math.sqrt(area / 4000.0)))
        self._point_height = float(ev.height_m) if math.isfinite(ev.height_m) else 0.0
        self._seen = np.zeros(len(self._points), bool)
        poses = self._poses
        self._poses = []
        for pose in poses:
            self._look(*pose)

    def _look(self, north: float, east: float, yaw: float, altitude: float) -> None:
        self._poses.append((north, east, yaw, altitude))
        if self.active_trigger_id is None or not len(self._points):
            return
        todo = ~self._seen
        if todo.any():
            h = altitude - self._point_height  # the camera's height above the object's top
            self._seen[todo] = self.camera.imaged(self._points[todo], np.array([north, east]), yaw, h)
        self.coverage_of[self.active_trigger_id] = float(self._seen.mean())
