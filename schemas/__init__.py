"""flsight's bus messages: pydantic models, the msgpack codec and the key expressions.

Import what you need from here::

    from schemas import SonarFrame, NavState, Keys, encode, decode
"""

from .base import Header, Message, NdArray
from .codec import decode, decode_any, encode, encoding_of
from .errors import ConfigError, DecodeError, FlsightError
from .health import Health
from .keys import SCHEMA_OF, Keys, schema_for_key
from .mapping import MapGrid, MapPoints, MapSummary, ScanLine
from .nav import Altitude, Attitude, Depth, DvlVelocity, GroundVelocity, NavState, PositionFix
from .sonar import SonarFrame
from .tracking import Alert, Detection, Detections, Flows, FlowVector, Track, Tracks
from .trigger import InspectionTrigger, MissionCommand, OperatorCommand, TriggerState, TriggerStatus

__all__ = [
    "Alert",
    "Altitude",
    "Attitude",
    "ConfigError",
    "DecodeError",
    "Depth",
    "Detection",
    "Detections",
    "DvlVelocity",
    "FlowVector",
    "Flows",
    "FlsightError",
    "GroundVelocity",
    "Header",
    "Health",
    "InspectionTrigger",
    "Keys",
    "MapGrid",
    "MapPoints",
    "MapSummary",
    "Message",
    "MissionCommand",
    "PositionFix",
    "NavState",
    "NdArray",
    "OperatorCommand",
    "SCHEMA_OF",
    "ScanLine",
    "SonarFrame",
    "Track",
    "Tracks",
    "TriggerState",
    "TriggerStatus",
    "decode",
    "decode_any",
    "encode",
    "encoding_of",
    "schema_for_key",
]
