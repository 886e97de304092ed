"""The ROS 2 bridge: flsight's topics as ROS 2 messages on Zenoh, and ROS 2 sensor drivers onto the bus.

No ROS installation is needed: messages are CDR, serialised and read by rosbags' typestore
(:mod:`services.interop.ros2`, the same mappings as ``flsight mcap convert --profile ros2``), and put on
the Zenoh keys a ROS 2 system reaches them by, in one of two layouts (``layout``):

* ``ros2dds`` (default), as zenoh-bridge-ros2dds routes them: a topic ``/a/b`` is the key ``ns/a/b``
  behind ``namespace`` (``ros2`` by default, as that bridge's own ``namespace`` setting prefixes keys;
  never empty, where /flsight/auv1/nav/dvl would be the bus's own key), the payload the CDR sample with
  its 4-byte encapsulation header. Each publication declares the bridge's discovery token
  ``@ros2_lv/<zid>/MP/<key>/<type>/<qos>`` (``/`` written ``§`` in the key and the type; the QoS as
  ``<keyless>:<reliability>:<durability>:<history>,<depth>``, empty for DDS's default), so a
  zenoh-bridge-ros2dds on the same Zenoh network creates the DDS writer that ``ros2 topic list`` sees.
* ``rmw_zenoh``, as rmw_zenoh_cpp (Jazzy and later) speaks: the key
  ``<domain_id>/<topic>/<dds type>/<type hash>`` (``marine_acoustic_msgs::msg::dds_::ProjectedSonarImage_``
  and its REP-2016 ``RIHS01_`` hash, from rosbags), an attachment of the sequence number (int64 LE), the
  source timestamp (ns, int64 LE), the GID's length (one byte, 16) and a 16-byte publisher GID; the graph
  tokens of a node ``flsight_bridge`` and of each publisher, ``@ros2_lv/<domain>/<zid>/0/<id>/MP/%/%/
  flsight_bridge/<topic, / as %>/<type>/<hash>/<qos>`` (rmw_zenoh's design document).

**Outbound** (``outbound``): every flsight topic of :data:`~services.interop.ros2.ROS_TOPICS` of this
vehicle (sonar, navigation with its /tf, DVL, scan lines, tracks, triggers) and each one's
``flsight_fields`` companion; and every ``map_period_s`` the mapper's height grid (its ``?grid`` query,
at most ``map_max_cells``) as a PointCloud2 on ``/flsight/<vehicle>/mapper/map``. The companions
carry what the ROS type has no place for (the inverse mappings give the flsight message back field for
field). Sonar frames wait in a ring of ``sonar_queue`` (a frame
that cannot go out before newer ones arrive is dropped, counted in ``shed``); everything else in order.
/tf_static is offered transient-local (depth 1) in the ros2dds layout; rmw_zenoh's transient-local
needs a publication cache, which this bridge does not keep: there a late ROS subscriber misses it.

**Inbound** (``inbound``): a ROS 2 driver's ``marine_acoustic_msgs/ProjectedSonarImage``
(``inbound_sonar``), ``marine_acoustic_msgs/Dvl`` (``inbound_dvl``) and ``sensor_msgs/Imu``
(``inbound_imu``) become the bus's sonar/frame, nav/dvl and nav/attitude, as a sensor bridge's source
would: this is the way to live sensors behind ROS drivers. (It is this service, not a source of the
sensor bridge: the mappings live in services.interop, which reads the sensor bridge's recordings, and
a source there would make the two import each other.) What a driver's message lacks and flsight needs
is set here (the sonar's sample scale, tilt, device name; beam widths where the message gives none). A
sample that does not deserialise, or that the mapping refuses (an IMU without orientation, a sonar
image whose data is not rows of its beams), is counted by reason, logged, and dropped; the rest goes on.
"""

from __future__ import annotations

import hashlib
import math
import struct
import threading
import time
from collections import Counter, deque
from typing import Any, Literal

import numpy as np
import zenoh
from pydantic import Field, field_validator, model_validator

from schemas.base import Message
from schemas.codec import decode
from schemas.errors import DecodeError
from schemas.mapping import MapGrid

from ..common.config import ServiceSettings, check_seq_base
from ..common.service import Fifo, Ring, Service, TypedPublisher
from ..interop.ros2 import (
    DVL,
    IMU,
    MAP_TOPIC,
    POINT_CLOUD2,
    PROJECTED_SONAR_IMAGE,
    ROS_TOPICS,
    Ros2MappingError,
    RosMapper,
    imu_to_attitude,
    map_grid_to_ros,
    ros_to_dvl,
    ros_to_sonar_frame,
    ros_topic,
    typestore,
)

__all__ = ["Ros2BridgeSettings", "Ros2BridgeService", "ros_key", "main"]

NODE_NAME = "flsight_bridge"
GID_LEN = 16
# DDS enum values (cyclors / the DDS spec) as zenoh-bridge-ros2dds writes them in its QoS chunk
_DDS_RELIABLE, _DDS_TRANSIENT_LOCAL, _DDS_KEEP_LAST = 1, 1, 0
# rmw_qos enums as rmw_zenoh writes them (rmw/types.h): RELIABLE 1, TRANSIENT_LOCAL 1, KEEP_LAST 1
_RMW_RELIABLE, _RMW_TRANSIENT_LOCAL, _RMW_KEEP_LAST = 1, 1, 1


class Ros2BridgeSettings(ServiceSettings):
    layout: Literal["ros2dds", "rmw_zenoh"] = Field(
        "ros2dds", description="Zenoh key layout: zenoh-bridge-ros2dds's or rmw_zenoh_cpp's (see the module)."
    )
    domain_id: int = Field(0, ge=0, le=232, description="ROS_DOMAIN_ID (rmw_zenoh layout).")
    namespace: str = Field(
        "ros2",
        description="ros2dds layout: a prefix of every key, as zenoh-bridge-ros2dds's 'namespace' setting "
        "writes one. Not empty: /flsight/auv1/nav/dvl would be the key flsight/auv1/nav/dvl, the bus's own.",
    )
    outbound: bool = Field(True, description="Publish this vehicle's flsight topics as ROS 2 messages.")
    sonar_queue: int = Field(4, ge=1, le=64, description="Outbound sonar frames waiting at most (a ring).")
    map_period_s: float = Field(
        5.0, ge=0, le=3600, description="Outbound: ask the mapper for its grid this often and publish it as "
        "a PointCloud2 on /flsight/<vehicle>/mapper/map (0: never).",
    )  # fmt: skip
    map_max_cells: int = Field(
        65536, ge=16, le=4_000_000, description="The grid asked for holds at most this many cells (coarser)."
    )
    inbound: bool = Field(False, description="Take a ROS 2 driver's sonar, DVL and IMU onto the bus.")
    inbound_sonar: str | None = Field(
        "/sonar/image", description="ROS 2 topic of the driver's ProjectedSonarImage (None: not taken)."
    )
    inbound_dvl: str | None = Field("/dvl", description="ROS 2 topic of the driver's Dvl (None: not taken).")
    inbound_imu: str | None = Field("/imu", description="ROS 2 topic of the driver's Imu (None: not taken).")
    sonar_scale: Literal["linear", "log_db", "vendor"] = Field(
        "vendor", description="Sample scale of the driver's images (ProjectedSonarImage does not say)."
    )
    sonar_db_range: float | None = Field(
        None, gt=0, description="Full-scale span (dB) of a log_db driver's samples."
    )
    sonar_tilt_deg: float = Field(
        0.0, ge=-90, le=90, description="The sonar's mount tilt, down positive (deg): the message has none."
    )
    sonar_device: str = Field("ros2", description="Device name given to the driver's frames.")
    seq_base: Literal["clock"] | int = Field(
        "clock",
        description="Inbound: the seq before the first message of each topic: 'clock' (µs since the epoch "
        "at start, so a restarted bridge never repeats a ping number the stores hold) or an int >= 0.",
    )
    sonar_tx_beamwidth_deg: float | None = Field(
        None, gt=0, description="Vertical beam width (deg) where the message gives none."
    )
    sonar_rx_beamwidth_deg: float | None = Field(
        None, gt=0, description="Horizontal beam width (deg) where the message gives none."
    )

    @field_validator("inbound_sonar", "inbound_dvl", "inbound_imu")
    @classmethod
    def _topic(cls, v: str | None) -> str | None:
        if v is not None and (not v.startswith("/") or "//" in v or v.endswith("/") or "*" in v):
            raise ValueError(f"a ROS 2 topic is an absolute name like /sonar/image, not {v!r}")
        return v

    @field_validator("seq_base")
    @classmethod
    def _base(cls, v: str | int) -> str | int:
        return check_seq_base(v)

    @field_validator("namespace")
    @classmethod
    def _ns(cls, v: str) -> str:
        v = v.strip("/")
        if "*" in v or "//" in v or "$" in v:
            raise ValueError(f"namespace {v!r} is not a plain key prefix")
        return v

    @model_validator(mode="after")
    def _not_the_bus(self) -> Ros2BridgeSettings:
        # the ROS topics are /flsight/<vehicle>/...: with no prefix their keys are flsight's own
        if self.layout == "ros2dds" and (not self.namespace or self.namespace.split("/")[0] == "flsight"):
            raise ValueError(
                f"namespace {self.namespace!r} would put CDR on the bus's own keys (/flsight/"
                f"{self.vehicle_id}/nav/dvl is the key flsight/{self.vehicle_id}/nav/dvl); name a prefix"
            )
        return self


def dds_type(msgtype: str) -> str:
    """``pkg/msg/Name`` as DDS names it in CDR: ``pkg::msg::dds_::Name_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_key(settings: Ros2BridgeSettings, topic: str, msgtype: str, ts: Any) -> str:
    """The Zenoh key a ROS 2 ``topic`` of ``msgtype`` travels on in the settings' layout."""
    name = topic.lstrip("/")
    if settings.layout == "ros2dds":
        return f"{settings.namespace}/{name}" if settings.namespace else name
    return f"{settings.domain_id}/{name}/{dds_type(msgtype)}/{ts.hash_rihs01(msgtype)}"


def _ros2dds_qos(latched: bool) -> str:
    # <keyless>:<reliability>:<durability>:<history>,<depth>; a ROS topic is keyless (empty first chunk)
    if latched:
        return f":{_DDS_RELIABLE}:{_DDS_TRANSIENT_LOCAL}:{_DDS_KEEP_LAST},1"
    return ":::"


def _rmw_qos(latched: bool) -> str:
    # <reliability>:<durability>:<history>,<depth>:<deadline s,ns>:<lifespan s,ns>:<liveliness,lease s,ns>
    if latched:
        return f"{_RMW_RELIABLE}:{_RMW_TRANSIENT_LOCAL}:{_RMW_KEEP_LAST},1:,:,:,,"
    return "::,10:,:,:,,"


def _radians(deg: float | None) -> float | None:
    return None if deg is None else math.radians(deg)


def _rmw_entity_token(
    service: Ros2BridgeService, kind: str, topic: str, msgtype: str, latched: bool = False
) -> str:
    """rmw_zenoh's graph token of this node's next publisher (``MP``) or subscription (``MS``)."""
    s, session = service.settings, service.session
    assert session is not None
    service._entity += 1
    return (
        f"@ros2_lv/{s.domain_id}/{session.zid()}/0/{service._entity}/{kind}/%/%/{NODE_NAME}/"
        f"{topic.replace('/', '%')}/{dds_type(msgtype)}/{service.ts.hash_rihs01(msgtype)}/{_rmw_qos(latched)}"
    )


class _RosPublisher:
    """One ROS 2 topic on its Zenoh key, with its discovery token."""

    def __init__(self, service: Ros2BridgeService, topic: str, msgtype: str, latched: bool) -> None:
        s, session = service.settings, service.session
        assert session is not None
        self.key = ros_key(s, topic, msgtype, service.ts)
        self.rmw = s.layout == "rmw_zenoh"
        self.seq = 0
        self.gid = service.gid(topic)
        if self.rmw:
            token = _rmw_entity_token(service, "MP", topic, msgtype, latched)
        else:
            ke, typ = self.key.replace("/", "§"), msgtype.replace("/", "§")
            token = f"@ros2_lv/{session.zid()}/MP/{ke}/{typ}/{_ros2dds_qos(latched)}"
        # sonar frames are dropped where the link is congested (a live sensor does not wait, and a slow
        # ROS consumer must not hold navigation's messages up behind them); everything else blocks
        sonar = msgtype == PROJECTED_SONAR_IMAGE
        self.pub = session.declare_publisher(
            self.key,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP if sonar else zenoh.CongestionControl.BLOCK,
        )
        self.token = session.liveliness().declare_token(token)
        service.track(self.pub, self.token)

    def put(self, cdr: bytes | bytearray) -> None:
        self.seq += 1
        if self.rmw:
            attachment = struct.pack("<qqB", self.seq, time.time_ns(), GID_LEN) + self.gid
            self.pub.put(cdr, attachment=attachment)
        else:
            self.pub.put(cdr)


class Ros2BridgeService(Service):
    name = "ros2_bridge"

    def __init__(self, settings: Ros2BridgeSettings) -> None:
        super().__init__(settings)
        self.settings: Ros2BridgeSettings = settings
        self.ts = typestore()
        self.mapper = RosMapper(self.ts)
        self.ros_pubs: dict[str, _RosPublisher] = {}
        self.sent: Counter[str] = Counter()  # ROS messages out, per ROS topic
        self.taken: Counter[str] = Counter()  # driver messages onto the bus, per flsight topic
        self.pubs: dict[str, TypedPublisher] = {}
        self._seq: Counter[str] = Counter()
        self.latency_s: deque[float] = deque(maxlen=2000)  # outbound: decode to the last put, per message
        self._next_map = 0.0
        self._entity = 0  # rmw_zenoh: the entity ids of this node's publishers and subscriptions
        self._grid_selector = f"{self.keys.mapper_map}?grid;max_cells={settings.map_max_cells}"
        self._grid_lock = threading.Lock()
        self._grid_replies: list[tuple[bool, bytes]] = []  # from Zenoh's thread, published in the worker
        self.maps_sent = 0
        self.map_refusals = 0  # grid queries the mapper refused
        if settings.seq_base != "clock":
            self.seq_base = settings.seq_base

    def track(self, *entities: Any) -> None:
        self._zenoh_entities.extend(entities)

    def gid(self, topic: str) -> bytes:
        """A 16-byte publisher GID: the session id's bytes mixed with the topic (stable for a session)."""
        assert self.session is not None
        return hashlib.blake2b(f"{self.session.zid()}/{topic}".encode(), digest_size=GID_LEN).digest()

    def setup(self) -> None:
        s = self.settings
        assert self.session is not None
        if s.layout == "rmw_zenoh":  # the node the publishers belong to, in rmw_zenoh's graph
            node = f"@ros2_lv/{s.domain_id}/{self.session.zid()}/0/0/NN/%/%/{NODE_NAME}"
            self.track(self.session.liveliness().declare_token(node))
        if s.outbound:
            for topic in ROS_TOPICS:
                policy = Ring(s.sonar_queue) if topic == "sonar/frame" else Fifo()
                self.subscribe(topic, lambda m, k, t=topic: self._out(t, m), policy)
            if s.map_period_s > 0:
                self.set_tick(min(s.map_period_s, 1.0))
        if s.inbound:
            for ros_topic_name, msgtype, handler in (
                (s.inbound_sonar, PROJECTED_SONAR_IMAGE, self._in_sonar),
                (s.inbound_dvl, DVL, self._in_dvl),
                (s.inbound_imu, IMU, self._in_imu),
            ):
                if ros_topic_name is None:
                    continue
                key = ros_key(s, ros_topic_name, msgtype, self.ts)
                if s.layout == "rmw_zenoh":  # any type hash: a driver built against another definition
                    key = key.rsplit("/", 1)[0] + "/*"  # still reaches us (and is decoded by ours)
                policy = Ring(s.sonar_queue) if msgtype == PROJECTED_SONAR_IMAGE else Fifo()
                self.subscribe_bytes(key, lambda b, k, t=msgtype, h=handler: self._in(t, b, h), policy)
                if s.layout == "rmw_zenoh":  # the subscription in rmw_zenoh's graph (ros2 topic info)
                    token = _rmw_entity_token(self, "MS", ros_topic_name, msgtype)
                    self.track(self.session.liveliness().declare_token(token))
            for topic in ("sonar/frame", "nav/dvl", "nav/attitude"):
                self.pubs[topic] = self.publisher(topic)

    # ------------------------------------------------------------------ outbound

    def _out(self, topic: str, msg: Message) -> None:
        t0 = time.perf_counter()
        try:
            outs = self.mapper.map(self.settings.vehicle_id, topic, msg)
        except Ros2MappingError as exc:
            self.note_error("ros2_mapping", str(exc))
            return
        for o in outs:
            self._send(o.topic, o.msgtype, o.message, latched=o.qos is not None)
        self.latency_s.append(time.perf_counter() - t0)

    def on_tick(self) -> None:
        s = self.settings
        if not (s.outbound and s.map_period_s > 0):
            return
        with self._grid_lock:
            replies, self._grid_replies = self._grid_replies, []
        for ok, payload in replies:
            self._publish_grid(ok, payload)
        now = time.monotonic()
        if now >= self._next_map:
            self._next_map = now + s.map_period_s
            assert self.session is not None
            # answered in Zenoh's thread: a busy mapper never holds this worker (and the sonar) up
            self.session.get(self._grid_selector, self._on_grid_reply, timeout=min(s.map_period_s, 5.0))

    def _on_grid_reply(self, reply: Any) -> None:
        ok = reply.ok is not None
        payload = (reply.ok if ok else reply.err).payload.to_bytes()
        with self._grid_lock:
            self._grid_replies.append((ok, payload))

    def _publish_grid(self, ok: bool, payload: bytes) -> None:
        s = self.settings
        if not ok:  # the mapper refused (busy, rate limited): asked again at the next period
            self.map_refusals += 1
            return
        try:
            grid = decode(payload, MapGrid, self._grid_selector)
            cloud = map_grid_to_ros(grid, self.ts, vehicle=s.vehicle_id)
        except DecodeError as exc:
            self.note_error(exc.reason, str(exc))
            return
        except Ros2MappingError as exc:
            self.note_error("ros2_mapping", str(exc))
            return
        self._send(ros_topic(s.vehicle_id, MAP_TOPIC), POINT_CLOUD2, cloud, latched=False)
        self.maps_sent += 1

    def _send(self, topic: str, msgtype: str, message: Any, latched: bool) -> None:
        pub = self.ros_pubs.get(topic)
        if pub is None:
            pub = self.ros_pubs[topic] = _RosPublisher(self, topic, msgtype, latched)
            self.log.info("publishing %s (%s) on %s", topic, msgtype, pub.key)
        cdr = self.ts.serialize_cdr(message, msgtype)  # a memoryview of rosbags' own bytearray
        whole = isinstance(cdr.obj, bytearray) and len(cdr.obj) == cdr.nbytes
        pub.put(cdr.obj if whole else bytes(cdr))  # Zenoh takes the bytearray: one copy of a frame fewer
        self.sent[topic] += 1

    # ------------------------------------------------------------------ inbound

    def _in(self, msgtype: str, payload: bytes, handler: Any) -> None:
        try:
            rosmsg = self.ts.deserialize_cdr(payload, msgtype)
        except Exception as exc:  # rosbags raises its own errors, and struct/index errors on short data
            self.note_error("ros2_cdr", f"{msgtype}: {len(payload)} bytes do not deserialise: {exc!r}"[:300])
            return
        try:
            handler(rosmsg)
        except Ros2MappingError as exc:
            self.note_error("ros2_mapping", str(exc))
        except ValueError as exc:  # the flsight message refused a value (pydantic's ValidationError)
            self.note_error("ros2_value", f"{msgtype}: {exc}"[:300])

    def _publish(self, topic: str, msg: Message) -> None:
        self.pubs[topic].put(msg)
        self.taken[topic] += 1

    def _next_seq(self, topic: str) -> int:
        self._seq[topic] += 1
        return self.seq_base + self._seq[topic]  # a restart starts from a new base (seq_base)

    def _in_sonar(self, img: Any) -> None:
        s = self.settings
        frame = ros_to_sonar_frame(
            img,
            None,
            scale=s.sonar_scale,
            db_range=s.sonar_db_range,
            tilt_rad=math.radians(s.sonar_tilt_deg),
            tx_beamwidth_rad=_radians(s.sonar_tx_beamwidth_deg),
            rx_beamwidth_rad=_radians(s.sonar_rx_beamwidth_deg),
            device=s.sonar_device,
            seq=self._next_seq("sonar/frame"),
            source=self.name,
        )
        self._publish("sonar/frame", frame)

    def _in_dvl(self, dvl: Any) -> None:
        self._publish("nav/dvl", ros_to_dvl(dvl, None, seq=self._next_seq("nav/dvl"), source=self.name))

    def _in_imu(self, imu: Any) -> None:
        att = imu_to_attitude(imu, seq=self._next_seq("nav/attitude"), source=self.name)
        self._publish("nav/attitude", att)

    # ------------------------------------------------------------------ health

    def health(self):
        h = super().health()
        stats: dict[str, float] = {}
        for topic, n in self.sent.items():
            stats[f"out.{topic}"] = float(n)
        for topic, n in self.taken.items():
            stats[f"in.{topic}"] = float(n)
        stats["out.maps"] = float(self.maps_sent)
        stats["out.map_queries_refused"] = float(self.map_refusals)
        if self.latency_s:
            lat = np.asarray(self.latency_s)
            stats["out.latency_p50_ms"] = float(np.percentile(lat, 50) * 1e3)
            stats["out.latency_p99_ms"] = float(np.percentile(lat, 99) * 1e3)
        return h.model_copy(update={"stats": {**h.stats, **stats}})


def main(settings: Ros2BridgeSettings) -> int:
    return Ros2BridgeService(settings).run()
