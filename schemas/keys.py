"""Every key expression of the bus, built in one place, rooted at ``flsight/<vehicle_id>/``.

A topside watches a fleet by passing ``vehicle_id="*"``. Each data key carries exactly one schema
(:data:`SCHEMA_OF`), which is how a decoder knows a payload of the wrong schema when it sees one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .base import ID_MAX_LEN, Message
from .health import Health
from .mapping import MapSummary, ScanLine
from .nav import Altitude, Attitude, Depth, DvlVelocity, GroundVelocity, NavState, PositionFix
from .sonar import SonarFrame
from .tracking import Alert, Detections, Flows, Tracks
from .trigger import InspectionTrigger, MissionCommand, OperatorCommand, TriggerState, TriggerStatus

ROOT = "flsight"
_ID = re.compile(r"[A-Za-z0-9_\-]+")  # the id rule of schemas.base.ID_PATTERN, matched whole

# topic (the part after flsight/<vehicle_id>/) -> schema it carries
SCHEMA_OF: dict[str, type[Message]] = {
    "sonar/frame": SonarFrame,
    "nav/dvl": DvlVelocity,
    "nav/attitude": Attitude,
    "nav/altitude": Altitude,
    "nav/depth": Depth,
    "nav/position": PositionFix,
    "nav/velocity": GroundVelocity,
    "nav/state": NavState,
    "tracker/detections": Detections,
    "tracker/flow": Flows,
    "tracker/tracks": Tracks,
    "tracker/alert": Alert,
    "mapper/scanline": ScanLine,
    "mapper/summary": MapSummary,
    "trigger/event": InspectionTrigger,
    "trigger/state": TriggerState,
    "trigger/status": TriggerStatus,
    "cmd/approach": MissionCommand,
    "cmd/operator": OperatorCommand,
}


def check_id(name: str, what: str = "vehicle_id") -> str:
    # fullmatch: ``match`` with '$' would let "auv1\n" through (a forged log line after the newline)
    if name != "*" and not (isinstance(name, str) and _ID.fullmatch(name) and len(name) <= ID_MAX_LEN):
        raise ValueError(
            f"{what} {name!r} must be 1 to {ID_MAX_LEN} letters, digits, '_' or '-' (or '*' to match all)"
        )
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions of one vehicle (or of all, with ``vehicle_id='*'``)."""

    vehicle_id: str

    def __post_init__(self) -> None:
        check_id(self.vehicle_id)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.vehicle_id}"

    def topic(self, topic: str) -> str:
        """Full key of a data topic, e.g. ``topic('sonar/frame')`` → ``flsight/auv1/sonar/frame``."""
        if topic not in SCHEMA_OF:
            raise KeyError(f"unknown topic {topic!r}; known: {', '.join(sorted(SCHEMA_OF))}")
        return f"{self.prefix}/{topic}"

    sonar_frame = property(lambda self: self.topic("sonar/frame"))
    nav_dvl = property(lambda self: self.topic("nav/dvl"))
    nav_attitude = property(lambda self: self.topic("nav/attitude"))
    nav_altitude = property(lambda self: self.topic("nav/altitude"))
    nav_depth = property(lambda self: self.topic("nav/depth"))
    nav_position = property(lambda self: self.topic("nav/position"))
    nav_velocity = property(lambda self: self.topic("nav/velocity"))
    nav_state = property(lambda self: self.topic("nav/state"))
    tracker_detections = property(lambda self: self.topic("tracker/detections"))
    tracker_flow = property(lambda self: self.topic("tracker/flow"))
    tracker_tracks = property(lambda self: self.topic("tracker/tracks"))
    tracker_alert = property(lambda self: self.topic("tracker/alert"))
    mapper_scanline = property(lambda self: self.topic("mapper/scanline"))
    mapper_summary = property(lambda self: self.topic("mapper/summary"))
    trigger_event = property(lambda self: self.topic("trigger/event"))
    trigger_state = property(lambda self: self.topic("trigger/state"))
    trigger_status = property(lambda self: self.topic("trigger/status"))
    cmd_approach = property(lambda self: self.topic("cmd/approach"))
    cmd_operator = property(lambda self: self.topic("cmd/operator"))

    @property
    def mapper_map(self) -> str:
        """Queryable of the mapper: ``?region=n0,n1,e0,e1`` for points, ``?grid`` for the height grid."""
        return f"{self.prefix}/mapper/map"

    @property
    def trigger_store(self) -> str:
        """Queryable over the durable trigger store (late joiners fetch what they missed)."""
        return f"{self.prefix}/trigger/store"

    def liveliness(self, service: str) -> str:
        """Liveliness token of a service: present while its process is alive."""
        return f"{self.prefix}/health/{check_id(service, 'service')}"

    def status(self, service: str) -> str:
        """Periodic :class:`~schemas.health.Health` message of a service."""
        return f"{self.prefix}/status/{check_id(service, 'service')}"


def schema_for_key(key: str) -> type[Message] | None:
    """The schema a concrete key carries (``flsight/<vid>/<topic>`` or a status key), or None."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    topic = "/".join(parts[2:])
    if parts[2] == "status" and len(parts) == 4:
        return Health
    return SCHEMA_OF.get(topic)


def vehicle_of_key(key: str) -> str | None:
    parts = key.split("/")
    return parts[1] if len(parts) >= 2 and parts[0] == ROOT else None
