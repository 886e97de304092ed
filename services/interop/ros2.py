"""The ROS 2 profile of ``flsight mcap convert``: a rosbag2 MCAP with CDR messages and their definitions.

``convert(IN, OUT)`` reads a recording of the bus (``flsight record``, ``flsight demo --record``; read with
:func:`services.sensor_bridge.recording.read_recording`) and writes the rosbag2 bag directory ``OUT``
(``OUT/metadata.yaml`` and ``OUT/OUT.mcap``, rosbag2 format version 8, MCAP storage, uncompressed: zstd
chunks made the wave-basin bag 23 % smaller, 17.9 MB against 23.2, for a quarter more conversion time),
which rosbags' Reader and ``ros2 bag play OUT`` open. Messages are serialised to CDR by rosbags' typestore
of ROS 2 Humble (:func:`typestore`), to which ``marine_acoustic_msgs`` (PingInfo, SonarImageData,
ProjectedSonarImage, Dvl) is added from its ``.msg`` text in ``services/interop/msg/`` (release 2.1.0 of
apl-ocean-engineering/marine_msgs); the bag carries each type's full definition. A message's bag
timestamp is its ``stamp_ns`` (the mission's clock, as its header stamp), not the time the recorder
received it: ``ros2 bag play --clock`` then plays the mission at its own pace, and the /clock it
publishes agrees with every header and TF stamp (a demo records faster than real time).

Topics, for a vehicle ``v`` (the second part of the flsight key):

=======================  ====================================  =========================================
flsight key              ROS 2 topic                           type
=======================  ====================================  =========================================
``flsight/v/sonar/frame``   ``/flsight/v/sonar/image``         ``marine_acoustic_msgs/ProjectedSonarImage``
``flsight/v/nav/state``     ``/flsight/v/nav/odometry``        ``nav_msgs/Odometry``
                            ``/tf``                            ``tf2_msgs/TFMessage`` (v/map → v/base_link)
(first of v, first sonar)   ``/tf_static``                     ``tf2_msgs/TFMessage`` (transient local)
``flsight/v/nav/dvl``       ``/flsight/v/nav/dvl``             ``marine_acoustic_msgs/Dvl``
``flsight/v/mapper/scanline`` ``/flsight/v/mapper/scanline``   ``sensor_msgs/PointCloud2`` (ENU)
``flsight/v/tracker/tracks``  ``/flsight/v/tracker/tracks``    ``visualization_msgs/MarkerArray``
``flsight/v/trigger/event``   ``/flsight/v/trigger/event``     ``visualization_msgs/MarkerArray``
each /flsight/... topic     ``<its topic>/flsight_fields``     ``diagnostic_msgs/DiagnosticArray``
=======================  ====================================  =========================================

Every other flsight topic is counted in the report's ``skipped`` (reason ``no ROS 2 mapping: <topic>``).
The height grid (MapGrid, the mapper's ``?grid`` reply, which recordings do not hold) maps to a
PointCloud2 with :func:`map_grid_to_ros`, for the live bridge.

**The fields a ROS type has no place for** travel beside it, on ``<topic>/flsight_fields``: a
DiagnosticArray with the same header stamp and one DiagnosticStatus named ``<schema>/<version>``, whose
KeyValue ``flsight`` is a JSON object of the remaining flsight fields (floats by ``repr``: exact; NaN as
``NaN``) and ``header`` (seq, source, flsight frame id). One JSON text, not a KeyValue per field: a
third of the cost (the conversion's speed floor). With them the inverse mappings (``ros_to_*``) give
back the flsight message field for field; without them (a message from a foreign ROS 2 driver) the
inverse takes what the ROS message has and the caller's defaults. Values that ROS stores as float32
(sonar ranges, frequency, sound speed, beam widths) are carried exactly in the fields.

**Frames (REP-103, REP-105).** flsight's world is NED and its body FRD (DESIGN.md); ROS's are ENU and
FLU. With the fixed axis swaps ``T`` (NED → ENU: ``(n, e, d) → (e, n, -d)``) and ``S`` (FRD → FLU:
``(f, r, d) → (f, -r, -d)``), both symmetric and their own inverses:

* a world point: ``p_enu = T · p_ned``; a body vector (velocity, angular rate): ``v_flu = S · v_frd``;
* the attitude: ``R_ned_frd`` maps FRD vectors to NED (``Rz(ψ)·Ry(θ)·Rx(φ)``, geometry.rotation_zyx), so
  ``R_enu_flu · v_flu = T · R_ned_frd · v_frd = T · R_ned_frd · S · v_flu``, i.e.
  ``R_enu_flu = T · R_ned_frd · S⁻¹ = T · R_ned_frd · S`` (``S⁻¹ = Sᵀ = S``). Equivalently
  ``R_enu_flu = Rz(π/2 - ψ) · Ry(-θ) · Rx(φ)``: the ENU yaw is counter-clockwise from east, nose-up pitch
  is a negative rotation about FLU's left axis, roll is unchanged (tests check both constructions agree);
* covariances: ``T · P · Tᵀ`` and ``S · Σ · Sᵀ`` (exact: permutations and sign flips).

Frame ids: ``v/map`` (world, ENU, the flsight world's origin), ``v/base_link`` (body, FLU),
``v/map_ned`` and ``v/base_link_frd`` (the flsight axes, REP-103's suffix frames; /tf_static ties them
to map and base_link), ``v/sonar`` (ProjectedSonarImage's frame: X up, Y starboard, Z forward, on
/tf_static from the frame's tilt; the lever arm is not in a recording and is left zero), ``v/dvl``.

**Sonar.** A beam at flsight azimuth θ (positive to starboard) points along ``(0, sin θ, cos θ)`` in the
sonar frame (X up, Y starboard, Z forward: the message's "rotation about X" is -θ); back, θ =
``atan2(y, z)``. ``ranges`` are the sample centres of paper 001 eq. 1 (float32); the image is the polar
array as its own dtype (u1 → DTYPE_UINT8, u2 → DTYPE_UINT16, f4 → DTYPE_FLOAT32), little-endian, rows =
range and beams fastest (the message's row-major layout). ProjectedSonarImage has no field for the sample
scale: it is declared in the fields (``scale``: ``"linear"``, ``"log_db"`` with ``db_range`` the
full-scale span in dB, or ``"vendor"``), and an inbound image without them takes the source's setting.

**Playing it.** ``ros2 bag play OUT`` (Iron, Jazzy; the MCAP storage plugin and marine_acoustic_msgs
installed, ``--clock`` for the mission's time). The metadata is rosbag2 format 8, newer than Humble's
own; on Humble play the file itself, ``ros2 bag play OUT/OUT.mcap`` (rosbag2 0.15.3 and later detect
the storage from it; the MCAP carries the ``ros2`` profile, ``ros2msg`` schemas and each channel's
``offered_qos_profiles`` as rosbag2 writes them). Not tried here against a ROS installation: the tests
read the bag with rosbags' Reader and AnyReader (types from the bag's own definitions) and the ``mcap``
library.

**Speed** (issue 20's floor: 50x real time). The wave-basin demo recording (3918 messages, 37.3 s of
mission) converts in 0.62 s of CPU, 60x, best of 7 in one process on the shared 2-core development VM
(load 5-7; wall 0.79 s, 48x, with the other engineers' jobs on the cores). A fresh interpreter adds
about 0.3 s once: rosbags' Humble typestore module (0.2-0.37 s to import) and its generated serialisers.
Where the time goes (CPU, measured stage by stage): rosbags' CDR serialisation ~25 %, reading and
decoding the recording ~20 %, the mappings ~20 %, rosbags' MCAP writer ~20 %, the fields' JSON ~13 %.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from scipy.spatial.transform import Rotation

from schemas.base import ID_MAX_LEN, Header, Message
from schemas.codec import decode_any
from schemas.errors import ConfigError, DecodeError, FlsightError
from schemas.keys import vehicle_of_key
from schemas.mapping import MapGrid, ScanLine
from schemas.nav import Attitude, DvlVelocity, NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Track, Tracks
from schemas.trigger import InspectionTrigger
from services.common.geometry import R_ENU_NED, SonarMount, euler_zyx, quaternion_xyzw, rotation_zyx
from services.sensor_bridge.recording import read_recording, recording_metadata

from .report import ConvertReport

__all__ = [
    "Ros2MappingError",
    "typestore",
    "convert",
    "RosMapper",
    "RosOut",
    "ros_topic",
    "ros_frame",
    "T_ENU_NED",
    "S_FLU_FRD",
    "rotation_enu_flu",
    "rotation_ned_frd",
    "sonar_frame_to_ros",
    "ros_to_sonar_frame",
    "nav_state_to_ros",
    "nav_state_to_tf",
    "ros_to_nav_state",
    "scanline_to_ros",
    "map_grid_to_ros",
    "tracks_to_ros",
    "ros_to_tracks",
    "trigger_to_ros",
    "ros_to_trigger",
    "dvl_to_ros",
    "ros_to_dvl",
    "attitude_to_imu",
    "imu_to_attitude",
    "fields_to_ros",
    "ros_fields",
]

MSG_DIR = Path(__file__).with_name("msg")
# in dependency order (ProjectedSonarImage uses PingInfo and SonarImageData)
MARINE_ACOUSTIC_MSGS = ("PingInfo", "SonarImageData", "ProjectedSonarImage", "Dvl")

PROJECTED_SONAR_IMAGE = "marine_acoustic_msgs/msg/ProjectedSonarImage"
DVL = "marine_acoustic_msgs/msg/Dvl"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
IMU = "sensor_msgs/msg/Imu"

# flsight topic -> (ROS topic under /flsight/<vehicle>/, ROS type)
ROS_TOPICS: dict[str, tuple[str, str]] = {
    "sonar/frame": ("sonar/image", PROJECTED_SONAR_IMAGE),
    "nav/state": ("nav/odometry", ODOMETRY),
    "nav/dvl": ("nav/dvl", DVL),
    "mapper/scanline": ("mapper/scanline", POINT_CLOUD2),
    "tracker/tracks": ("tracker/tracks", MARKER_ARRAY),
    "trigger/event": ("trigger/event", MARKER_ARRAY),
}
MAP_TOPIC = "mapper/map"  # the live bridge's height grid (map_grid_to_ros), under /flsight/<vehicle>/
FIELDS_SUFFIX = "/flsight_fields"
FIELDS_KEY = "flsight"  # the KeyValue of a fields DiagnosticStatus that holds them, as a JSON object

# NED -> ENU and FRD -> FLU: fixed axis swaps, symmetric, each its own inverse (module docstring)
T_ENU_NED = R_ENU_NED  # geometry's: (n, e, d) -> (e, n, -d)
S_FLU_FRD = np.diag([1.0, -1.0, -1.0])
# flsight's sonar frame (x boresight, y starboard, z down) from ProjectedSonarImage's (X up, Y starboard,
# Z forward): a vector (a, b, c) there is a·up + b·starboard + c·forward = (c, b, -a) in flsight's
R_FLS_ROSSONAR = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

_DTYPE_CODES = {np.dtype("u1"): 0, np.dtype("u2"): 2, np.dtype("f4"): 8}  # SonarImageData.DTYPE_*
_CODE_DTYPES = {0: "u1", 1: "i1", 2: "u2", 3: "i2", 4: "u4", 5: "i4", 6: "u8", 7: "i8", 8: "f4", 9: "f8"}
_MAX_SEC = 2**31 - 1  # builtin_interfaces/Time.sec is int32


class Ros2MappingError(FlsightError):
    """A message cannot be mapped to or from its ROS 2 type; names the type, the field and what was wrong."""

    def __init__(self, msgtype: str, field: str, reason: str) -> None:
        self.msgtype, self.field, self.reason = msgtype, field, reason
        super().__init__(f"{msgtype}: field {field!r}: {reason}")


@lru_cache(maxsize=1)
def typestore() -> Any:
    """rosbags' ROS 2 Humble typestore plus marine_acoustic_msgs from the project's .msg definitions."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name in MARINE_ACOUSTIC_MSGS:
        text = (MSG_DIR / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"marine_acoustic_msgs/msg/{name}"))
    store.register(types)
    return store


# --------------------------------------------------------------------------------------------
# Frames, stamps, headers
# --------------------------------------------------------------------------------------------

_ROS_NAME = {"world": "map", "body": "base_link"}
_FLS_NAME = {"map": "world", "base_link": "body"}


def ros_topic(vehicle: str, topic: str) -> str:
    """``/flsight/<vehicle>/<topic>``."""
    return f"/flsight/{vehicle}/{topic}"


def ros_frame(vehicle: str, flsight_frame: str) -> str:
    """ROS frame id of a flsight frame id: world → ``<vehicle>/map``, body → ``<vehicle>/base_link``."""
    name = _ROS_NAME.get(flsight_frame, flsight_frame)
    return f"{vehicle}/{name}" if vehicle else name


def _flsight_frame(ros_frame_id: str, default: str) -> str:
    name = ros_frame_id.rsplit("/", 1)[-1]
    name = _FLS_NAME.get(name, name)
    ok = 0 < len(name) <= ID_MAX_LEN and all(c.isascii() and (c.isalnum() or c in "_-") for c in name)
    return name if ok else default


def rotation_enu_flu(R_ned_frd: np.ndarray) -> np.ndarray:
    """``R_enu_flu = T · R_ned_frd · S`` (module docstring)."""
    return T_ENU_NED @ np.asarray(R_ned_frd, float) @ S_FLU_FRD


def rotation_ned_frd(R_enu_flu: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_enu_flu`: ``T · R_enu_flu · S``."""
    return T_ENU_NED @ np.asarray(R_enu_flu, float) @ S_FLU_FRD


def _stamp(ts: Any, stamp_ns: int, msgtype: str) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if sec > _MAX_SEC:
        raise Ros2MappingError(
            msgtype, "header.stamp", f"stamp_ns {stamp_ns} is past builtin_interfaces' int32"
        )
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(ts: Any, stamp_ns: int, frame_id: str, msgtype: str) -> Any:
    return ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, stamp_ns, msgtype), frame_id=frame_id)


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vec3(ts: Any, v: Iterable[float]) -> Any:
    x, y, z = (float(c) for c in v)
    return ts.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _point(ts: Any, v: Iterable[float]) -> Any:
    x, y, z = (float(c) for c in v)
    return ts.types["geometry_msgs/msg/Point"](x=x, y=y, z=z)


def _quaternion(ts: Any, R: Any) -> Any:
    """geometry_msgs/Quaternion of a rotation matrix (geometry.quaternion_xyzw: Hamilton, w >= 0)."""
    x, y, z, w = quaternion_xyzw(R)
    return ts.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _matrix(q: Any) -> np.ndarray:
    """Rotation matrix of a geometry_msgs/Quaternion (scipy normalises it: a foreign writer's float noise)."""
    if not (math.isfinite(q.x + q.y + q.z + q.w) and q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w > 0):
        raise Ros2MappingError(ODOMETRY, "pose.pose.orientation", "zero or non-finite quaternion")
    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


def _flsight_header(
    cls: type[Message], ros_header: Any, fields: dict[str, Any] | None, **dflt: Any
) -> Header:
    extra = (fields or {}).get("header", {})
    return cls.make_header(
        _stamp_ns(ros_header),
        seq=extra.get("seq", dflt.get("seq", 0)),
        source=extra.get("source", dflt.get("source", "")),
        frame_id=extra.get("frame_id") or _flsight_frame(ros_header.frame_id, cls.FRAME_ID),
    )


# --------------------------------------------------------------------------------------------
# The fields a ROS type has no place for (diagnostic_msgs/DiagnosticArray beside the message)
# --------------------------------------------------------------------------------------------

# per schema: the fields the ROS message carries (pydantic exclude spec); the rest go to the fields
# per schema: the fields the ROS message carries; the rest go to the fields. Nested models (a track
# in Tracks) leave out the fields in _NESTED_CARRIED.
_CARRIED: dict[str, frozenset[str]] = {
    SonarFrame.SCHEMA: frozenset({"header", "image", "azimuths_rad"}),
    NavState.SCHEMA: frozenset(
        {
            "header",
            "position_ned_m",
            "position_covariance",
            "roll_rad",
            "pitch_rad",
            "yaw_rad",
            "omega_body_radps",
            "velocity_body_mps",
            "velocity_covariance",
        }
    ),
    Tracks.SCHEMA: frozenset({"header"}),
    InspectionTrigger.SCHEMA: frozenset(
        {"header", "trigger_id", "position_ned_m", "footprint_m", "height_m"}
    ),
    ScanLine.SCHEMA: frozenset({"header", "points_ned_m", "heights_m", "beams", "rows", "points_body_m"}),
    DvlVelocity.SCHEMA: frozenset({"header", "velocity_mps", "velocity_covariance"}),
}
_NESTED_CARRIED: dict[type, frozenset[str]] = {Track: frozenset({"position_ned_m"})}
_HEADER_ONLY = frozenset({"header"})


def _plain(value: Any) -> Any:
    """JSON of what json does not know: numpy arrays as nested lists (NaN stays NaN: Python's json
    writes and reads it), numpy scalars, nested models as objects of their fields (what
    ``model_dump`` gives, without pydantic's serialiser: a fifth of the fields' cost)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, BaseModel):
        skip = _NESTED_CARRIED.get(type(value), frozenset())
        return {k: v for k, v in vars(value).items() if k not in skip}
    raise TypeError(f"{type(value).__name__} is not JSON")


def fields_to_ros(msg: Message, ts: Any, *, vehicle: str = "") -> Any:
    """The DiagnosticArray with ``msg``'s fields that its ROS type does not carry (module docstring)."""
    carried = _CARRIED.get(msg.SCHEMA, _HEADER_ONLY)
    rest = {k: v for k, v in vars(msg).items() if k not in carried}
    h = msg.header
    rest["header"] = {"seq": h.seq, "source": h.source, "frame_id": h.frame_id}
    kv = ts.types["diagnostic_msgs/msg/KeyValue"]
    status = ts.types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=0,
        name=f"{msg.SCHEMA}/{msg.VERSION}",
        message="flsight fields without a place in the ROS message beside this one",
        hardware_id=h.source,
        values=[kv(key=FIELDS_KEY, value=json.dumps(rest, default=_plain))],
    )
    return ts.types["diagnostic_msgs/msg/DiagnosticArray"](
        header=_header(ts, h.stamp_ns, ros_frame(vehicle, h.frame_id), DIAGNOSTIC_ARRAY), status=[status]
    )


def ros_fields(diag: Any, cls: type[Message]) -> dict[str, Any]:
    """The flsight fields of a DiagnosticArray written by :func:`fields_to_ros` for ``cls``."""
    want = f"{cls.SCHEMA}/{cls.VERSION}"
    for status in diag.status:
        if status.name == want:
            text = next((kv.value for kv in status.values if kv.key == FIELDS_KEY), None)
            if text is None:
                raise Ros2MappingError(DIAGNOSTIC_ARRAY, "status.values", f"no key {FIELDS_KEY!r}")
            try:
                fields = json.loads(text)
            except ValueError as exc:
                raise Ros2MappingError(DIAGNOSTIC_ARRAY, "status.values", f"not JSON: {exc}") from None
            if not isinstance(fields, dict):
                raise Ros2MappingError(DIAGNOSTIC_ARRAY, "status.values", "not a JSON object")
            return fields
    raise Ros2MappingError(DIAGNOSTIC_ARRAY, "status.name", f"no status named {want!r}")


def _build(cls: type[Message], header: Header, values: dict[str, Any], msgtype: str) -> Any:
    values = {k: v for k, v in values.items() if k != "header"}
    try:
        return cls(header=header, **values)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        raise Ros2MappingError(msgtype, cls.SCHEMA, f"does not make a valid {cls.__name__}: {exc}") from None


# --------------------------------------------------------------------------------------------
# Sonar: SonarFrame <-> marine_acoustic_msgs/ProjectedSonarImage
# --------------------------------------------------------------------------------------------


_DIRECTIONS: dict[bytes, list[Any]] = {}  # azimuth table's bytes -> its Vector3s (a sonar sends one table)


def _beam_directions(ts: Any, az: np.ndarray) -> list[Any]:
    """``(0, sin θ, cos θ)`` per beam, the same list for the same table (read-only to rosbags); bounded."""
    key = az.tobytes()
    dirs = _DIRECTIONS.get(key)
    if dirs is None:
        vec3 = ts.types["geometry_msgs/msg/Vector3"]
        dirs = [vec3(x=0.0, y=y, z=z) for y, z in zip(np.sin(az).tolist(), np.cos(az).tolist(), strict=True)]
        if len(_DIRECTIONS) >= 16:
            _DIRECTIONS.clear()
        _DIRECTIONS[key] = dirs
    return dirs


def sonar_frame_to_ros(msg: SonarFrame, ts: Any, *, vehicle: str = "") -> Any:
    """ProjectedSonarImage of a sonar frame (module docstring: directions, ranges, image)."""
    t = ts.types
    az = msg.azimuths_rad
    n = az.shape[0]
    image = np.ascontiguousarray(msg.image, dtype=msg.image.dtype.newbyteorder("<"))
    ping = t["marine_acoustic_msgs/msg/PingInfo"](
        frequency=float(msg.frequency_hz),
        sound_speed=float(msg.sound_speed_mps),
        tx_beamwidths=np.full(n, msg.tx_beamwidth_rad, np.float32),
        rx_beamwidths=np.full(n, msg.rx_beamwidth_rad, np.float32),
    )
    data = t["marine_acoustic_msgs/msg/SonarImageData"](
        is_bigendian=False,
        dtype=_DTYPE_CODES[image.dtype.newbyteorder("=")],
        beam_count=n,
        data=image.reshape(-1).view(np.uint8),
    )
    return t[PROJECTED_SONAR_IMAGE](
        header=_header(
            ts, msg.header.stamp_ns, ros_frame(vehicle, msg.header.frame_id), PROJECTED_SONAR_IMAGE
        ),
        ping_info=ping,
        beam_directions=_beam_directions(ts, az),
        ranges=msg.ranges_m.astype(np.float32),
        image=data,
    )


def ros_to_sonar_frame(
    img: Any,
    fields: dict[str, Any] | None = None,
    *,
    scale: str = "vendor",
    db_range: float | None = None,
    tilt_rad: float | None = None,
    tx_beamwidth_rad: float | None = None,
    rx_beamwidth_rad: float | None = None,
    device: str = "",
    seq: int = 0,
    source: str = "",
) -> SonarFrame:
    """SonarFrame of a ProjectedSonarImage; ``fields`` (from :func:`ros_fields`) make it exact, else the
    keyword defaults fill what the message lacks (scale, tilt, device; beam widths if it reports none)."""
    T = PROJECTED_SONAR_IMAGE
    data = img.image
    if data.dtype not in _CODE_DTYPES:
        raise Ros2MappingError(T, "image.dtype", f"unknown SonarImageData dtype {data.dtype}")
    dtype = np.dtype(_CODE_DTYPES[data.dtype]).newbyteorder(">" if data.is_bigendian else "<")
    if dtype.newbyteorder("=") not in _DTYPE_CODES:
        raise Ros2MappingError(T, "image.dtype", f"{dtype.name} is not a SonarFrame dtype (u1, u2, f4)")
    n = int(data.beam_count)
    raw = np.asarray(data.data, np.uint8)
    if n <= 0 or raw.size % (n * dtype.itemsize):
        raise Ros2MappingError(T, "image.data", f"{raw.size} bytes are not rows of {n} {dtype.name} beams")
    image = raw.view(dtype).reshape(-1, n).astype(dtype.newbyteorder("<"), copy=False)
    m = image.shape[0]
    if len(img.beam_directions) != n:
        raise Ros2MappingError(T, "beam_directions", f"{len(img.beam_directions)} directions for {n} beams")
    ranges = np.asarray(img.ranges, np.float64)
    if ranges.shape[0] != m:
        raise Ros2MappingError(T, "ranges", f"{ranges.shape[0]} ranges for {m} image rows")
    azimuths = np.array([math.atan2(d.y, d.z) for d in img.beam_directions])
    f = dict(fields or {})
    if "range_min_m" not in f:
        if m < 2:
            raise Ros2MappingError(T, "ranges", "one range bin gives no window")
        eps = (ranges[-1] - ranges[0]) / (m - 1)
        uniform = ranges[0] + eps * np.arange(m)
        if not eps > 0 or np.max(np.abs(ranges - uniform)) > 1e-3 * eps + 4e-7 * ranges[-1]:
            raise Ros2MappingError(T, "ranges", "bin centres are not uniform and increasing")
        f["range_min_m"], f["range_max_m"] = float(ranges[0] - eps / 2), float(ranges[-1] + eps / 2)
    pi = img.ping_info
    beam = {"tx_beamwidth_rad": (pi.tx_beamwidths, tx_beamwidth_rad)}
    beam["rx_beamwidth_rad"] = (pi.rx_beamwidths, rx_beamwidth_rad)
    for key, (reported, dflt) in beam.items():
        if key not in f:
            value = float(np.mean(np.asarray(reported, np.float64))) if len(reported) else dflt
            if value is None:
                raise Ros2MappingError(T, f"ping_info.{key[:2]}_beamwidths", "empty and no default given")
            f[key] = value
    f.setdefault("frequency_hz", float(pi.frequency))
    f.setdefault("sound_speed_mps", float(pi.sound_speed))
    f.setdefault("scale", scale)
    f.setdefault("db_range", db_range)
    f.setdefault("tilt_rad", tilt_rad)
    f.setdefault("device", device)
    header = _flsight_header(SonarFrame, img.header, fields, seq=seq, source=source)
    return _build(SonarFrame, header, {**f, "image": image, "azimuths_rad": azimuths}, T)


# --------------------------------------------------------------------------------------------
# Navigation: NavState <-> nav_msgs/Odometry (+ tf2_msgs/TFMessage)
# --------------------------------------------------------------------------------------------


def _cov6(ts: Any, top_left: np.ndarray) -> np.ndarray:
    cov = np.zeros((6, 6))
    cov[:3, :3] = top_left
    return cov.reshape(36)


def nav_state_to_ros(msg: NavState, ts: Any, *, vehicle: str = "") -> Any:
    """Odometry of a navigation state: pose in ``v/map`` (ENU), twist in ``v/base_link`` (FLU).
    The attitude and angular-rate covariances are not estimated by navigation: zeros."""
    t = ts.types
    R = rotation_enu_flu(_rotation_zyx(msg))
    pose = t["geometry_msgs/msg/Pose"](
        position=_point(ts, T_ENU_NED @ msg.position_ned_m),
        orientation=_quaternion(ts, R),
    )
    twist = t["geometry_msgs/msg/Twist"](
        linear=_vec3(ts, S_FLU_FRD @ msg.velocity_body_mps),
        angular=_vec3(ts, S_FLU_FRD @ msg.omega_body_radps),
    )
    P = T_ENU_NED @ msg.position_covariance @ T_ENU_NED.T
    V = S_FLU_FRD @ msg.velocity_covariance @ S_FLU_FRD.T
    return t[ODOMETRY](
        header=_header(ts, msg.header.stamp_ns, ros_frame(vehicle, "world"), ODOMETRY),
        child_frame_id=ros_frame(vehicle, "body"),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=_cov6(ts, P)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=_cov6(ts, V)),
    )


def _rotation_zyx(msg: NavState) -> np.ndarray:
    return rotation_zyx(msg.roll_rad, msg.pitch_rad, msg.yaw_rad)


def nav_state_to_tf(msg: NavState, ts: Any, *, vehicle: str = "", odom: Any = None) -> Any:
    """TFMessage ``v/map → v/base_link`` of a navigation state: the Odometry's pose (``odom``, that of
    :func:`nav_state_to_ros` for ``msg``, if the caller has it: its orientation is not computed again)."""
    t = ts.types
    if odom is None:
        odom = nav_state_to_ros(msg, ts, vehicle=vehicle)
    pose = odom.pose.pose
    tf = t["geometry_msgs/msg/TransformStamped"](
        header=odom.header,
        child_frame_id=odom.child_frame_id,
        transform=t["geometry_msgs/msg/Transform"](
            translation=_vec3(ts, (pose.position.x, pose.position.y, pose.position.z)),
            rotation=pose.orientation,
        ),
    )
    return t[TF_MESSAGE](transforms=[tf])


def ros_to_nav_state(odom: Any, fields: dict[str, Any]) -> NavState:
    """NavState of an Odometry written by :func:`nav_state_to_ros` and its fields (NavState's flags,
    altitude, depth and origin have no place in Odometry, so the fields are required)."""
    if fields is None:
        raise Ros2MappingError(ODOMETRY, "flsight_fields", "a NavState needs its fields (flags, altitude)")
    p = odom.pose.pose.position
    R = rotation_ned_frd(_matrix(odom.pose.pose.orientation))
    roll, pitch, yaw = (float(a) for a in euler_zyx(R))
    if yaw >= math.pi:  # NavState's yaw is in [-π, π); atan2 gives (-π, π]
        yaw -= 2.0 * math.pi
    P = np.asarray(odom.pose.covariance, float).reshape(6, 6)[:3, :3]
    V = np.asarray(odom.twist.covariance, float).reshape(6, 6)[:3, :3]
    tw = odom.twist.twist
    carried = {
        "position_ned_m": T_ENU_NED @ np.array([p.x, p.y, p.z]),
        "position_covariance": T_ENU_NED @ P @ T_ENU_NED.T,
        "roll_rad": roll,
        "pitch_rad": pitch,
        "yaw_rad": yaw,
        "omega_body_radps": S_FLU_FRD @ np.array([tw.angular.x, tw.angular.y, tw.angular.z]),
        "velocity_body_mps": S_FLU_FRD @ np.array([tw.linear.x, tw.linear.y, tw.linear.z]),
        "velocity_covariance": S_FLU_FRD @ V @ S_FLU_FRD.T,
    }
    return _build(NavState, _flsight_header(NavState, odom.header, fields), {**fields, **carried}, ODOMETRY)


def _static_tf(ts: Any, vehicle: str, stamp_ns: int, tilt_rad: float | None, *, with_sonar: bool) -> Any:
    """/tf_static of one vehicle: map → map_ned, base_link → base_link_frd, and base_link → sonar
    (``R_flu_sonar = S · R_body_sonar(tilt) · R_FLS_ROSSONAR``, no lever arm) when ``with_sonar``."""
    t = ts.types
    pairs = [("map", "map_ned", T_ENU_NED), ("base_link", "base_link_frd", S_FLU_FRD)]
    if with_sonar:
        R_flu_sonar = S_FLU_FRD @ SonarMount(tilt_rad=tilt_rad or 0.0).rotation @ R_FLS_ROSSONAR
        pairs.append(("base_link", "sonar", R_flu_sonar))
    out = []
    for parent, child, R in pairs:
        out.append(
            t["geometry_msgs/msg/TransformStamped"](
                header=_header(ts, stamp_ns, ros_frame(vehicle, parent), TF_MESSAGE),
                child_frame_id=ros_frame(vehicle, child),
                transform=t["geometry_msgs/msg/Transform"](
                    translation=_vec3(ts, (0.0, 0.0, 0.0)), rotation=_quaternion(ts, R)
                ),
            )
        )
    return t[TF_MESSAGE](transforms=out)


# --------------------------------------------------------------------------------------------
# Scan lines: ScanLine -> sensor_msgs/PointCloud2 (ENU)
# --------------------------------------------------------------------------------------------

_CLOUD_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("height", "<f4"), ("beam", "<i4"), ("row", "<f4")]
)


def scanline_to_ros(msg: ScanLine, ts: Any, *, vehicle: str = "") -> Any:
    """PointCloud2 in ``v/map`` (ENU): x, y, z, height (above the local seafloor) and row (the edge's
    sub-cell row) as float32, beam int32. The body-frame points are left out (the TF gives them)."""
    t = ts.types
    pf = t["sensor_msgs/msg/PointField"]
    n = msg.beams.shape[0]
    cloud = np.empty(n, _CLOUD_DTYPE)
    enu = msg.points_ned_m @ T_ENU_NED.T
    cloud["x"], cloud["y"], cloud["z"] = enu[:, 0], enu[:, 1], enu[:, 2]
    cloud["height"], cloud["beam"], cloud["row"] = msg.heights_m, msg.beams, msg.rows
    fields = [
        pf(name=name, offset=_CLOUD_DTYPE.fields[name][1], datatype=7 if name != "beam" else 5, count=1)
        for name in _CLOUD_DTYPE.names
    ]  # PointField.FLOAT32 = 7, INT32 = 5
    return t[POINT_CLOUD2](
        header=_header(ts, msg.header.stamp_ns, ros_frame(vehicle, "world"), POINT_CLOUD2),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=_CLOUD_DTYPE.itemsize,
        row_step=_CLOUD_DTYPE.itemsize * n,
        data=cloud.view(np.uint8).reshape(-1),
        is_dense=True,
    )


_GRID_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("height", "<f4"), ("count", "<i4")])


def map_grid_to_ros(msg: MapGrid, ts: Any, *, vehicle: str = "") -> Any:
    """PointCloud2 in ``v/map`` of the height grid (the mapper's ``?grid`` reply; not in recordings): a
    point per cell with data at its centre, x = east ``e_min + (c + 0.5)·cell``, y = north ``n_min +
    (r + 0.5)·cell`` (services/common/heightgrid.py), z = height above the local seafloor: a height map
    that rviz colours by z, not an ENU altitude. Fields x, y, z, height (float32), count (int32)."""
    t = ts.types
    pf = t["sensor_msgs/msg/PointField"]
    rows, cols = np.nonzero(np.isfinite(msg.heights_m))
    cell = msg.cell_size_m
    n0, e0 = float(msg.extent_ned_m[0]), float(msg.extent_ned_m[2])
    cloud = np.empty(rows.size, _GRID_DTYPE)
    cloud["x"] = e0 + (cols + 0.5) * cell
    cloud["y"] = n0 + (rows + 0.5) * cell
    cloud["z"] = cloud["height"] = msg.heights_m[rows, cols]
    cloud["count"] = msg.counts[rows, cols]
    fields = [
        pf(name=name, offset=_GRID_DTYPE.fields[name][1], datatype=5 if name == "count" else 7, count=1)
        for name in _GRID_DTYPE.names
    ]  # PointField.FLOAT32 = 7, INT32 = 5
    return t[POINT_CLOUD2](
        header=_header(ts, msg.header.stamp_ns, ros_frame(vehicle, "world"), POINT_CLOUD2),
        height=1,
        width=int(rows.size),
        fields=fields,
        is_bigendian=False,
        point_step=_GRID_DTYPE.itemsize,
        row_step=_GRID_DTYPE.itemsize * int(rows.size),
        data=cloud.view(np.uint8).reshape(-1),
        is_dense=True,
    )


# --------------------------------------------------------------------------------------------
# Tracks and triggers: visualization_msgs/MarkerArray
# --------------------------------------------------------------------------------------------

_STATUS_RGBA = {
    "confirmed": (1.0, 0.2, 0.1, 1.0),
    "tentative": (1.0, 0.85, 0.1, 0.8),
    "lost": (0.6, 0.6, 0.6, 0.5),
}
TRACKS_NS, TRACK_LABELS_NS, TRIGGER_NS_PREFIX = "tracks", "track_labels", "trigger/"


@lru_cache(maxsize=1)
def _no_texture(ts: Any) -> Any:
    """The empty texture every marker carries (one object: serialisation only reads it)."""
    t = ts.types
    return t["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, 0, "", MARKER_ARRAY), format="", data=np.empty(0, np.uint8)
    )


@lru_cache(maxsize=1)
def _no_mesh(ts: Any) -> Any:
    return ts.types["visualization_msgs/msg/MeshFile"](filename="", data=np.empty(0, np.uint8))


# constant parts of markers, one object each (rosbags' serialisation only reads them)
@lru_cache(maxsize=1)
def _identity(ts: Any) -> Any:
    return ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)


@lru_cache(maxsize=1)
def _forever(ts: Any) -> Any:
    return ts.types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)  # lifetime 0: until replaced


@lru_cache(maxsize=16)
def _color(ts: Any, rgba: tuple[float, float, float, float]) -> Any:
    r, g, b, a = (float(c) for c in rgba)
    return ts.types["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)


def _marker(ts: Any, header: Any, ns: str, mid: int, mtype: int, pos: Any, scale: Any, rgba: Any, text=""):
    t = ts.types
    return t["visualization_msgs/msg/Marker"](
        header=header,
        ns=ns,
        id=mid,
        type=mtype,
        action=0,  # ADD
        pose=t["geometry_msgs/msg/Pose"](position=_point(ts, pos), orientation=_identity(ts)),
        scale=_vec3(ts, scale),
        color=_color(ts, rgba),
        lifetime=_forever(ts),
        frame_locked=False,
        points=[],
        colors=[],
        texture_resource="",
        texture=_no_texture(ts),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=_no_mesh(ts),
        mesh_use_embedded_materials=False,
    )


def tracks_to_ros(msg: Tracks, ts: Any, *, vehicle: str = "") -> Any:
    """MarkerArray of the live tracks: DELETEALL, then per track a sphere (ns ``tracks``, id = track id)
    and a label (ns ``track_labels``), in ``v/map`` (ENU) when georeferenced, else in ``v/sonar`` at
    ``r·(0, sin az, cos az)``; colour by status."""
    t = ts.types
    M = t["visualization_msgs/msg/Marker"]
    stamp = msg.header.stamp_ns
    clear = _marker(ts, _header(ts, stamp, ros_frame(vehicle, "world"), MARKER_ARRAY), "", 0, 2, (0, 0, 0),
                    (0, 0, 0), (0, 0, 0, 0))  # fmt: skip
    clear.action = M.DELETEALL
    markers = [clear]
    for tr in msg.tracks:
        if tr.position_ned_m is not None:
            frame, pos = ros_frame(vehicle, "world"), T_ENU_NED @ tr.position_ned_m
        else:
            frame = ros_frame(vehicle, "sonar")
            pos = (0.0, tr.range_m * math.sin(tr.azimuth_rad), tr.range_m * math.cos(tr.azimuth_rad))
        header = _header(ts, stamp, frame, MARKER_ARRAY)
        rgba = _STATUS_RGBA[tr.status]
        markers.append(_marker(ts, header, TRACKS_NS, tr.track_id, M.SPHERE, pos, (0.3, 0.3, 0.3), rgba))
        label = f"track {tr.track_id} {tr.status}"
        markers.append(
            _marker(
                ts, header, TRACK_LABELS_NS, tr.track_id, M.TEXT_VIEW_FACING, pos, (0, 0, 0.25), rgba, label
            )
        )
    return t[MARKER_ARRAY](markers=markers)


def ros_to_tracks(array: Any, fields: dict[str, Any]) -> Tracks:
    """Tracks of a MarkerArray written by :func:`tracks_to_ros` and its fields: positions from the
    spheres (ENU → NED), the filter state from the fields."""
    if fields is None:
        raise Ros2MappingError(MARKER_ARRAY, "flsight_fields", "Tracks need their fields (filter state)")
    spheres = {m.id: m for m in array.markers if m.ns == TRACKS_NS and m.action == 0}
    tracks = []
    for tr in fields.get("tracks", []):
        m = spheres.get(tr["track_id"])
        if m is None:
            raise Ros2MappingError(MARKER_ARRAY, "markers", f"no sphere for track {tr['track_id']}")
        p = m.pose.position
        georef = _flsight_frame(m.header.frame_id, "") == "world"
        tracks.append({**tr, "position_ned_m": T_ENU_NED @ np.array([p.x, p.y, p.z]) if georef else None})
    if not array.markers:
        raise Ros2MappingError(MARKER_ARRAY, "markers", "empty: tracks_to_ros writes at least DELETEALL")
    header = _flsight_header(Tracks, array.markers[0].header, fields)
    return _build(Tracks, header, {**fields, "tracks": tracks}, MARKER_ARRAY)


def trigger_to_ros(msg: InspectionTrigger, ts: Any, *, vehicle: str = "") -> Any:
    """MarkerArray of one inspection trigger in ``v/map`` (ENU), ns ``trigger/<trigger_id>``: a cube
    (id 0) over the footprint (x = east extent, y = north extent) and as tall as the object, its centre
    half the height above the seafloor point; and a label (id 1). A revision replaces the same markers."""
    t = ts.types
    M = t["visualization_msgs/msg/Marker"]
    header = _header(ts, msg.header.stamp_ns, ros_frame(vehicle, "world"), MARKER_ARRAY)
    e, n, u = T_ENU_NED @ msg.position_ned_m
    h = msg.height_m
    centre = (e, n, u + 0.5 * h)
    ns = TRIGGER_NS_PREFIX + msg.trigger_id
    rgba = (0.1, 0.9, 0.3, 0.8)
    cube = _marker(ts, header, ns, 0, M.CUBE, centre, (msg.footprint_m[1], msg.footprint_m[0], h), rgba)
    label = f"{msg.trigger_id}: {h:.2f} m"
    text = _marker(ts, header, ns, 1, M.TEXT_VIEW_FACING, (e, n, u + h + 0.3), (0, 0, 0.3), rgba, label)
    return t[MARKER_ARRAY](markers=[cube, text])


def ros_to_trigger(array: Any, fields: dict[str, Any]) -> InspectionTrigger:
    """InspectionTrigger of a MarkerArray written by :func:`trigger_to_ros` and its fields."""
    if fields is None:
        raise Ros2MappingError(MARKER_ARRAY, "flsight_fields", "a trigger needs its fields (σ, support)")
    cubes = [m for m in array.markers if m.ns.startswith(TRIGGER_NS_PREFIX) and m.type == 1 and m.id == 0]
    if len(cubes) != 1:
        raise Ros2MappingError(MARKER_ARRAY, "markers", f"{len(cubes)} trigger cubes, expected 1")
    m = cubes[0]
    p, s = m.pose.position, m.scale
    h = float(s.z)
    carried = {
        "trigger_id": m.ns[len(TRIGGER_NS_PREFIX) :],
        "position_ned_m": T_ENU_NED @ np.array([p.x, p.y, p.z - 0.5 * h]),
        "footprint_m": np.array([s.y, s.x]),
        "height_m": h,
    }
    header = _flsight_header(InspectionTrigger, m.header, fields)
    return _build(InspectionTrigger, header, {**fields, **carried}, MARKER_ARRAY)


# --------------------------------------------------------------------------------------------
# DVL: DvlVelocity -> marine_acoustic_msgs/Dvl
# --------------------------------------------------------------------------------------------


def dvl_to_ros(msg: DvlVelocity, ts: Any, *, vehicle: str = "") -> Any:
    """Dvl of a bottom-track sample. Velocity as measured, in the frame its ``velocity_frame`` names:
    ``v/base_link_frd`` (body), ``v/map_ned`` (earth) or the instrument's frame; Dvl.msg's frame is the
    DVL's (z along its axis, x forward), so no axes change. Four beams (the message's fixed size): fewer
    are padded with zeros, beams without lock have range 0 and range covariance -1 (unknown)."""
    t = ts.types
    n = msg.beam_unit_vectors.shape[0]
    if n > 4:
        raise Ros2MappingError(DVL, "beam_unit_vec", f"{n} beams; marine_acoustic_msgs/Dvl holds 4")
    frame = {"body": "base_link_frd", "earth": "map_ned"}.get(msg.velocity_frame, msg.header.frame_id)
    ranges = np.zeros(4)
    lock = np.zeros(4, bool)
    lock[:n] = np.isfinite(msg.beam_ranges_m)
    ranges[:n][lock[:n]] = msg.beam_ranges_m[lock[:n]]
    units = np.zeros((4, 3))
    units[:n] = msg.beam_unit_vectors
    good = lock & (units[:, 2] != 0)
    altitude = float(np.mean(ranges[good] * np.abs(units[good, 2]))) if good.any() else 0.0
    vx, vy, _ = msg.velocity_mps
    return t[DVL](
        header=_header(ts, msg.header.stamp_ns, ros_frame(vehicle, frame), DVL),
        velocity_mode=1,  # DVL_MODE_BOTTOM
        dvl_type=0,  # DVL_TYPE_PISTON
        velocity=_vec3(ts, msg.velocity_mps),
        velocity_covar=np.asarray(msg.velocity_covariance, float).reshape(9),
        altitude=altitude,
        course_gnd=math.atan2(vy, vx),
        speed_gnd=math.hypot(vx, vy),
        num_good_beams=msg.num_good_beams,
        sound_speed=float(msg.sound_speed_mps),
        beam_ranges_valid=bool(lock.any()),
        beam_velocities_valid=False,
        beam_unit_vec=[_vec3(ts, u) for u in units],
        range=ranges,
        range_covar=np.where(lock, 0.0, -1.0).astype(np.float32),
        beam_quality=lock.astype(np.float32),
        beam_velocity=np.zeros(4, np.float32),
        beam_velocity_covar=np.full(4, -1.0, np.float32),
    )


_DVL_FRAMES = {"base_link_frd": "body", "map_ned": "earth"}


def ros_to_dvl(
    dvl: Any, fields: dict[str, Any] | None = None, *, seq: int = 0, source: str = ""
) -> DvlVelocity:
    """DvlVelocity of a Dvl: velocity and its covariance from the message; with ``fields`` (from
    :func:`dvl_to_ros`' companion) the rest exactly, else from the message: the frame from the frame id
    (``*/base_link_frd`` body, ``*/map_ned`` earth, else the instrument), bottom lock from the bottom
    mode with three good beams or more, a beam's range NaN where its range covariance is negative."""
    v = dvl.velocity
    carried = {
        "velocity_mps": np.array([v.x, v.y, v.z]),
        "velocity_covariance": np.asarray(dvl.velocity_covar, float).reshape(3, 3),
    }
    if fields is None:
        frame = dvl.header.frame_id.rsplit("/", 1)[-1]
        ranges = np.asarray(dvl.range, float).copy()
        valid = np.asarray(dvl.range_covar) >= 0 if dvl.beam_ranges_valid else np.zeros(4, bool)
        ranges[~valid] = np.nan
        fields = {
            "velocity_frame": _DVL_FRAMES.get(frame, "instrument"),
            "bottom_lock": bool(dvl.velocity_mode == 1 and dvl.num_good_beams >= 3),
            "num_good_beams": int(dvl.num_good_beams),
            "beam_ranges_m": ranges,
            "beam_unit_vectors": np.array([[u.x, u.y, u.z] for u in dvl.beam_unit_vec]),
            "sound_speed_mps": float(dvl.sound_speed),
        }
    header = _flsight_header(DvlVelocity, dvl.header, fields, seq=seq, source=source)
    return _build(DvlVelocity, header, {**fields, **carried}, DVL)


# --------------------------------------------------------------------------------------------
# The conversion
# --------------------------------------------------------------------------------------------


def attitude_to_imu(msg: Attitude, ts: Any, *, vehicle: str = "") -> Any:
    """sensor_msgs/Imu of an Attitude: the orientation of base_link (FLU) in map (ENU), the body rates in
    FLU (all zero, covariance[0] -1, where the MRU gives none: REP-145's "unknown"); no linear
    acceleration (covariance[0] -1). The attitude's σ (roll, pitch, yaw) is the orientation covariance's
    diagonal: the axis swaps keep each angle's magnitude (module docstring)."""
    R = rotation_enu_flu(rotation_zyx(msg.roll_rad, msg.pitch_rad, msg.yaw_rad))
    unknown = np.zeros(9)
    unknown[0] = -1.0
    orient_cov = (
        np.zeros(9) if msg.sigma_rad is None else np.diag(np.asarray(msg.sigma_rad, float) ** 2).ravel()
    )
    rates = msg.rates_body_radps
    return ts.types[IMU](
        header=_header(ts, msg.stamp_ns, ros_frame(vehicle, "base_link"), IMU),
        orientation=_quaternion(ts, R),
        orientation_covariance=orient_cov,
        angular_velocity=_vec3(
            ts, (0.0, 0.0, 0.0) if rates is None else S_FLU_FRD @ np.asarray(rates, float)
        ),
        angular_velocity_covariance=unknown.copy() if rates is None else np.zeros(9),
        linear_acceleration=_vec3(ts, (0.0, 0.0, 0.0)),
        linear_acceleration_covariance=unknown.copy(),
    )


def imu_to_attitude(imu: Any, *, seq: int = 0, source: str = "") -> Attitude:
    """Attitude of a sensor_msgs/Imu, taken as base_link's (FLU) orientation in an ENU world (REP-103;
    an IMU driver mounted otherwise needs its static transform applied first): ``R_ned_frd = T ·
    R_enu_flu · S``, then ZYX Euler angles; the angular velocity from FLU to FRD, where its covariance
    does not say unknown (-1). An orientation the message says is unknown (covariance[0] -1), or a zero
    or non-finite quaternion, is a :class:`Ros2MappingError`."""
    if float(imu.orientation_covariance[0]) == -1.0:
        raise Ros2MappingError(IMU, "orientation_covariance", "the IMU reports no orientation (-1)")
    q = imu.orientation
    if not (math.isfinite(q.x + q.y + q.z + q.w) and q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w > 0):
        raise Ros2MappingError(IMU, "orientation", "zero or non-finite quaternion")
    R = rotation_ned_frd(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix())
    roll, pitch, yaw = (float(a) for a in euler_zyx(R))
    rates = None
    if float(imu.angular_velocity_covariance[0]) != -1.0:
        w = imu.angular_velocity
        rates = S_FLU_FRD @ np.array([w.x, w.y, w.z], float)
        if not np.isfinite(rates).all():
            raise Ros2MappingError(IMU, "angular_velocity", "non-finite body rate")
    cov = np.asarray(imu.orientation_covariance, float).reshape(3, 3)
    sigma = np.sqrt(np.diag(cov)) if np.all(np.diag(cov) > 0) and np.isfinite(cov).all() else None
    return Attitude.build(
        _stamp_ns(imu.header), seq, source, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
        rates_body_radps=rates, sigma_rad=sigma,
    )  # fmt: skip


_MAPPERS: dict[str, Callable[..., Any]] = {
    "sonar/frame": sonar_frame_to_ros,
    "nav/state": nav_state_to_ros,
    "nav/dvl": dvl_to_ros,
    "mapper/scanline": scanline_to_ros,
    "tracker/tracks": tracks_to_ros,
    "trigger/event": trigger_to_ros,
}

# /tf_static is latched (transient local, depth 1) as tf2's static broadcaster offers it; every other
# topic offers no profile, so ``ros2 bag play`` publishes it with its default (reliable, volatile). (An
# offered profile costs a YAML dump at each connection and again at close: 15 % of the conversion.)
_LATCHED = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, QosTime(0, 0),
    QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False,
)  # fmt: skip


class RosOut(NamedTuple):
    """One ROS 2 message a flsight message maps to: its topic, type, message and offered QoS (None:
    the default, reliable and volatile)."""

    topic: str
    msgtype: str
    message: Any
    qos: Qos | None = None


class RosMapper:
    """flsight messages to the ROS 2 messages they map to (module docstring), for the bag and the live
    bridge alike: :meth:`map` gives, in order, a vehicle's /tf_static (at its first message, again at
    its first sonar frame, which adds the sonar's tilt: /tf_static is latched with depth 1, the last one
    must hold every static frame), the mapped message, its ``flsight_fields`` companion and, for a
    NavState, its /tf."""

    def __init__(self, ts: Any = None) -> None:
        self.ts = typestore() if ts is None else ts
        self._static_done: dict[str, bool] = {}  # vehicle -> its /tf_static has the sonar

    def map(self, vehicle: str, topic: str, msg: Message) -> list[RosOut]:
        """The ROS 2 messages of ``msg``, on flsight ``topic`` (a key of :data:`ROS_TOPICS`) of
        ``vehicle``; raises :class:`Ros2MappingError` for a message the mapping cannot carry and
        KeyError for a topic with no mapping."""
        ts = self.ts
        name, msgtype = ROS_TOPICS[topic]
        rosmsg = _MAPPERS[topic](msg, ts, vehicle=vehicle)
        ros_name = ros_topic(vehicle, name)
        out = []
        sonar = isinstance(msg, SonarFrame)
        done = self._static_done.get(vehicle)
        if done is not True and (done is None or sonar):
            tilt = msg.tilt_rad if sonar else None
            static = _static_tf(ts, vehicle, msg.stamp_ns, tilt, with_sonar=sonar)
            out.append(RosOut("/tf_static", TF_MESSAGE, static, _LATCHED))
            self._static_done[vehicle] = sonar
        out.append(RosOut(ros_name, msgtype, rosmsg))
        fields = fields_to_ros(msg, ts, vehicle=vehicle)
        out.append(RosOut(ros_name + FIELDS_SUFFIX, DIAGNOSTIC_ARRAY, fields))
        if isinstance(msg, NavState):
            out.append(RosOut("/tf", TF_MESSAGE, nav_state_to_tf(msg, ts, odom=rosmsg)))
        return out


def convert(
    in_path: Path, out_path: Path, progress: Callable[[ConvertReport], None] | None = None
) -> ConvertReport:
    """Convert a recording into the rosbag2 directory ``out_path`` (module docstring).

    ``progress`` is called with the report so far every 500 input messages and at the end. A message
    that does not decode is counted in ``skipped`` (``decode: <reason>``) and the rest goes on; a damaged
    file ends the conversion with the reader's CorruptRecordError after closing the bag (what was whole
    before the damage is in it). An existing ``out_path`` is a :class:`ConfigError`: rosbag2 writes a new
    bag directory and never overwrites one."""
    t0 = time.perf_counter()
    ts = typestore()
    report = ConvertReport(profile="ros2", input=str(in_path), output=str(out_path))
    out_path = Path(out_path)
    if out_path.exists():
        raise ConfigError(f"output {out_path} exists: a rosbag2 bag is a new directory, name another")
    writer = Writer(out_path, version=8, storage_plugin=StoragePlugin.MCAP)
    meta = recording_metadata(in_path)
    if meta:
        writer.set_custom_data("flsight.recording", json.dumps(meta, sort_keys=True))
    writer.set_custom_data("flsight.frames", "world ENU (REP-103) from flsight NED; body FLU from FRD")
    try:
        writer.open()
    except (WriterError, OSError) as exc:
        raise ConfigError(f"cannot write the rosbag2 bag {out_path}: {exc}") from None
    connections: dict[tuple[str, str], Any] = {}
    mapper = RosMapper(ts)

    def put(topic: str, msgtype: str, rosmsg: Any, log_time: int, qos: Qos | None = None) -> None:
        conn = connections.get((topic, msgtype))
        if conn is None:
            offered = [qos] if qos is not None else []
            conn = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=offered)
            connections[topic, msgtype] = conn
        writer.write(conn, log_time, ts.serialize_cdr(rosmsg, msgtype))
        report.count_out(topic)

    try:
        for rec in read_recording(in_path):
            topic = "/".join(rec.key.split("/")[2:])
            report.count_in(rec.key, rec.publish_time_ns)  # the span: the longest of one topic's
            if progress is not None and report.total_in % 500 == 0:
                progress(report)
            vehicle = vehicle_of_key(rec.key)
            if vehicle is None or topic not in ROS_TOPICS:
                report.skip(f"no ROS 2 mapping: {topic or rec.key}")
                continue
            try:
                out = mapper.map(vehicle, topic, decode_any(rec.payload, rec.key))
            except DecodeError as exc:
                report.skip(f"decode: {exc.reason}")
                continue
            except Ros2MappingError as exc:
                report.skip(f"mapping: {exc.msgtype} {exc.field}")
                continue
            for m in out:
                put(m.topic, m.msgtype, m.message, rec.publish_time_ns, m.qos)
    finally:
        writer.close()
        if progress is not None:
            progress(report)
        report.seconds = time.perf_counter() - t0
    return report
