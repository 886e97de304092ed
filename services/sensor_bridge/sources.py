"""Sources of the bridge: each turns its native records into bus messages, in time order.

A source has ``topics`` (what it publishes) and ``messages()``, a generator of ``(topic, message)``.
This is the mapping layer between the cores (simulator, file readers) and the schemas; it holds no
physics and no parsing.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from schemas.base import Message
from schemas.codec import decode_any
from schemas.errors import ConfigError
from schemas.keys import SCHEMA_OF
from schemas.nav import Altitude, Attitude, Depth, DvlVelocity, GroundVelocity, PositionFix
from schemas.sonar import SonarFrame

from ..common.geometry import janus_beam_directions

__all__ = [
    "SimSource",
    "FileSource",
    "McapSource",
    "MergedSource",
    "FixedMountSource",
    "open_source",
    "SENSOR_TOPICS",
]

# what the simulated vehicle carries: a sonar, a DVL, an MRU, an altimeter and a depth sensor (a
# SimSource whose simulation has position fixes, GNSS or USBL, adds nav/position to its own topics)
SIM_TOPICS = ("sonar/frame", "nav/dvl", "nav/attitude", "nav/altitude", "nav/depth")
# what a bridge may publish: a recording may also carry a position fix and a velocity that is no DVL's
SENSOR_TOPICS = (*SIM_TOPICS, "nav/position", "nav/velocity")


def _source_name(file_name: str) -> str:
    """A file's name as it may stand in a header's ``source`` (schemas.base.SOURCE_PATTERN): any other
    character (a space, a newline, a control character) becomes '_', and at most 80 characters."""
    return re.sub(r"[^A-Za-z0-9_.:/\-]", "_", file_name)[:80] or "_"


class _Seq:
    def __init__(self) -> None:
        self.n: dict[str, int] = {}

    def __call__(self, topic: str) -> int:
        k = self.n.get(topic, 0)
        self.n[topic] = k + 1
        return k


class SimSource:
    """The simulator as a source (ground truth stays inside the simulator; see the demo)."""

    topics: tuple[str, ...] = SIM_TOPICS  # and nav/position where the simulation has position fixes
    follower: Any = None  # closed loop: the vehicle flies the trigger's commands (closed_loop.py)

    def __init__(
        self, scenario: str, seed: int | None = None, realism: str | None = None, frames: int | None = None
    ) -> None:
        from .sim.loading import load_scenario
        from .sim.simulation import Simulation

        self.scenario = load_scenario(scenario)
        if frames is not None:  # a longer (or shorter) mission over the same scene
            self.scenario = self.scenario.model_copy(update={"frames": int(frames)})
        self.sim = Simulation(self.scenario, seed=seed, realism=realism)
        self.profile = self.sim.profile
        if len(self.sim.position_fixes):  # GNSS at the surface, USBL (sim/navsensors.py)
            self.topics = (*SIM_TOPICS, "nav/position")

    def messages(self) -> Iterator[tuple[str, Message]]:
        p = self.profile
        src = "sensor_bridge/sim"
        for ev in self.sim.events():
            kind = type(ev).__name__
            if kind == "SonarPing":
                yield (
                    "sonar/frame",
                    SonarFrame.build(
                        ev.stamp_ns,
                        ev.seq,
                        src,
                        image=(
                            np.ascontiguousarray(ev.image, dtype=np.uint8)
                            if ev.scale == "log_db"
                            else np.ascontiguousarray(ev.image, dtype=np.float32)
                        ),
                        scale=ev.scale,
                        db_range=ev.db_range,
                        azimuths_rad=np.asarray(p.azimuths_rad, float),
                        range_min_m=float(p.range_min_m),
                        range_max_m=float(p.range_max_m),
                        sound_speed_mps=float(p.sound_speed_mps),
                        frequency_hz=float(p.frequency_hz),
                        tx_beamwidth_rad=float(p.vertical_width_rad),
                        rx_beamwidth_rad=float(p.horizontal_beamwidth_rad),
                        tilt_rad=float(p.tilt_rad),
                        near_field_corrupt_rows=int(getattr(p, "near_field_corrupt_rows", 0)),
                        device=p.name,
                    ),
                )
            elif kind == "DvlSample":
                sigma = float(ev.velocity_sigma_mps)
                ranges = np.asarray(ev.beam_ranges_m, float)
                dirs = np.asarray(ev.beam_directions_body, float)
                lock = bool(ev.bottom_lock)
                vel = np.asarray(ev.velocity_body_mps, float) if lock else np.zeros(3)
                yield (
                    "nav/dvl",
                    DvlVelocity.build(
                        ev.stamp_ns,
                        ev.seq,
                        src,
                        frame_id="body",  # the simulator's beam directions are body-frame (FRD)
                        velocity_mps=vel,
                        velocity_frame="body",
                        velocity_covariance=np.eye(3) * sigma**2,
                        bottom_lock=lock,
                        num_good_beams=int(np.isfinite(ranges).sum()) if lock else 0,
                        beam_ranges_m=ranges,
                        beam_unit_vectors=dirs,
                        sound_speed_mps=float(p.sound_speed_mps),
                    ),
                )
            elif kind == "AttitudeSample":
                rates = ev.rates_body_radps
                yield (
                    "nav/attitude",
                    Attitude.build(
                        ev.stamp_ns,
                        ev.seq,
                        src,
                        roll_rad=float(ev.roll),
                        pitch_rad=float(ev.pitch),
                        yaw_rad=float(ev.yaw),
                        rates_body_radps=None if rates is None else np.asarray(rates, float),
                        sigma_rad=np.asarray(ev.sigma_rad, float),
                    ),
                )
            elif kind == "AltimeterSample":
                yield (
                    "nav/altitude",
                    Altitude.build(
                        ev.stamp_ns,
                        ev.seq,
                        src,
                        altitude_m=float(ev.altitude_m),
                        sensor="altimeter",
                        sigma_m=float(ev.sigma_m),
                    ),
                )
            elif kind == "DepthSample":
                yield (
                    "nav/depth",
                    Depth.build(
                        ev.stamp_ns, ev.seq, src, depth_m=float(ev.depth_m), sigma_m=float(ev.sigma_m)
                    ),
                )
            elif kind == "PositionFixSample":
                yield (
                    "nav/position",
                    PositionFix.build(
                        ev.stamp_ns,
                        ev.seq,
                        src,
                        latitude_deg=float(ev.latitude_deg),
                        longitude_deg=float(ev.longitude_deg),
                        horizontal_sigma_m=float(ev.horizontal_sigma_m),
                        sensor=ev.sensor,
                    ),
                )
            # TruePose: ground truth, never on the vehicle's bus
            if self.follower is not None:  # the commands due by now change what comes next
                self.follower.apply_due(self.sim.last_time_s(ev))


class FileSource:
    """A real instrument file (ARIS, Oculus, RDI PD0), picked by content."""

    topics = SENSOR_TOPICS

    def __init__(self, path: str) -> None:
        from .readers import open_reader

        self.path = Path(path)
        self._open = open_reader

    def messages(self) -> Iterator[tuple[str, Message]]:
        """The file's records as messages. A frame's own navigation (a reader yields it after the frame,
        at the frame's stamp) is published before the frame, as the simulator orders a tie, so that a
        ping's navigation is there when the ping arrives. A reader's error comes after every message
        before it, the held frame included."""
        from .readers.records import DvlRecord, NavRecord, SonarRecord

        seq = _Seq()
        last: dict[str, int] = {}  # newest stamp per navigation topic: each topic's stamps increase
        src = f"sensor_bridge/file:{_source_name(self.path.name)}"
        held: tuple[str, Message] | None = None  # the last frame, until its navigation has gone out
        try:
            for rec in self._open(self.path):
                if isinstance(rec, SonarRecord):
                    if held is not None:
                        yield held
                    held = ("sonar/frame", sonar_frame_from_record(rec, src, seq("sonar")))
                elif isinstance(rec, NavRecord):
                    yield from _nav_messages(rec, src, seq, last)
                elif isinstance(rec, DvlRecord):
                    if math.isfinite(rec.depth_m):  # the transducer's own pressure depth, before the velocity
                        yield (
                            "nav/depth",
                            Depth.build(rec.stamp_ns, seq("depth"), src, depth_m=float(rec.depth_m)),
                        )
                    yield "nav/dvl", dvl_from_record(rec, src, seq("dvl"))
        except Exception:
            if held is not None:
                yield held
            raise
        if held is not None:
            yield held


def sonar_frame_from_record(rec: Any, source: str, seq: int) -> SonarFrame:
    scale = {"log_db": "log_db", "linear": "linear"}.get(rec.scale, "vendor")
    return SonarFrame.build(
        rec.stamp_ns,
        seq,
        source,
        image=rec.image,
        scale=scale,
        db_range=rec.db_range,
        azimuths_rad=np.asarray(rec.azimuths_rad, float),
        range_min_m=float(rec.range_min_m),
        range_max_m=float(rec.range_max_m),
        sound_speed_mps=float(rec.sound_speed_mps),
        frequency_hz=float(rec.frequency_hz),
        tx_beamwidth_rad=float(rec.vertical_width_rad or math.radians(14.0)),
        rx_beamwidth_rad=float(
            rec.horizontal_beamwidth_rad
            or (np.ptp(rec.azimuths_rad) / max(1, rec.image.shape[1] - 1) or 0.01)
        ),
        tilt_rad=rec.tilt_rad,
        device=rec.device,
    )


# The 1-σ flsight assumes for the navigation a recording carries, which names no instrument (an ARIS
# header's "platform velocity from AUV integration", "from auxiliary GPS sensor"): assumptions, not data
# sheets. Horizontal speed: 0.05 m/s per axis, five times the 0.01 m/s assumed for a DVL's own bottom
# track (dvl_from_record), as the file's speed is a vehicle's integrated estimate along its heading and
# drops any sideslip. Vertical: the file carries none; the 0 published has 1 m/s, so that depth comes
# from the depth sensor. Position: 5 m per axis, the order of a standalone GNSS fix.
RECORDING_SPEED_SIGMA_MPS = 0.05
RECORDING_VERTICAL_SIGMA_MPS = 1.0
RECORDING_POSITION_SIGMA_M = 5.0


def _fresh(last: dict[str, int], topic: str, stamp_ns: int) -> bool:
    """True (and remembered) when ``stamp_ns`` is newer than the topic's last: per topic, stamps increase."""
    if stamp_ns <= last.get(topic, -1):
        return False
    last[topic] = stamp_ns
    return True


def recording_ground_velocity(speed_mps: float, course_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """A recording's horizontal speed along a course as a velocity over ground in the earth frame (NED,
    m/s) and its covariance: ``[V cos c, V sin c, 0]``. Earth, not body: the speed is horizontal, and the
    body's x axis is not when the vehicle pitches (``[V, 0, 0]`` in the body would sink or climb it)."""
    v = np.array([speed_mps * math.cos(course_rad), speed_mps * math.sin(course_rad), 0.0])
    h, z = RECORDING_SPEED_SIGMA_MPS**2, RECORDING_VERTICAL_SIGMA_MPS**2
    return v, np.diag([h, h, z])


def _nav_messages(
    rec: Any, source: str, seq: _Seq, last: dict[str, int] | None = None
) -> Iterator[tuple[str, Message]]:
    """A reader's navigation record as bus messages: the vehicle's attitude (never a sonar head's unless
    the reader derived the vehicle's from it), depth, altitude, velocity over ground, a position fix.
    ``last`` (newest stamp per topic) drops a message not newer than its topic's last."""
    last = {} if last is None else last
    # the fix first: it may be older than the record (FrameTime - GpsTimeAge), and a navigator takes a
    # fix only after the velocities before it
    lat, lon = getattr(rec, "latitude_deg", None), getattr(rec, "longitude_deg", None)
    if lat is not None and lon is not None:
        stamp = rec.position_stamp_ns if rec.position_stamp_ns is not None else rec.stamp_ns
        if _fresh(last, "nav/position", stamp):
            yield (
                "nav/position",
                PositionFix.build(
                    stamp,
                    seq("pos"),
                    source,
                    latitude_deg=float(lat),
                    longitude_deg=float(lon),
                    horizontal_sigma_m=RECORDING_POSITION_SIGMA_M,
                    sensor="recording",
                ),
            )
    attitude = rec.vehicle_attitude() if hasattr(rec, "vehicle_attitude") else None
    if (
        attitude is not None
        and abs(attitude[1]) <= math.pi / 2
        and _fresh(last, "nav/attitude", rec.stamp_ns)
    ):
        rates = getattr(rec, "rates_body_radps", None)
        yield (
            "nav/attitude",
            Attitude.build(
                rec.stamp_ns,
                seq("att"),
                source,
                roll_rad=float(math.remainder(attitude[0], 2 * math.pi)),
                pitch_rad=float(attitude[1]),
                yaw_rad=float(attitude[2]),
                rates_body_radps=None if rates is None else np.asarray(rates, float),
            ),
        )
    if (
        rec.depth_m is not None
        and -10.0 <= rec.depth_m <= 11000.0
        and _fresh(last, "nav/depth", rec.stamp_ns)
    ):
        yield "nav/depth", Depth.build(rec.stamp_ns, seq("depth"), source, depth_m=float(rec.depth_m))
    if (
        rec.altitude_m is not None
        and 0.0 <= rec.altitude_m <= 1000.0
        and _fresh(last, "nav/altitude", rec.stamp_ns)
    ):
        yield (
            "nav/altitude",
            Altitude.build(
                rec.stamp_ns, seq("alt"), source, altitude_m=float(rec.altitude_m), sensor="altimeter"
            ),
        )
    speed, course = getattr(rec, "speed_mps", None), getattr(rec, "course_rad", None)
    if speed is not None and course is not None and _fresh(last, "nav/velocity", rec.stamp_ns):
        v, cov = recording_ground_velocity(float(speed), float(course))
        yield (
            "nav/velocity",
            GroundVelocity.build(
                rec.stamp_ns,
                seq("vel"),
                source,
                velocity_mps=v,
                velocity_frame="earth",
                velocity_covariance=cov,
                sensor="recording",
            ),
        )


class FixedMountSource:
    """A source whose sonar sits on a fixed mount (a pole, a carriage): the mount's attitude, heading and,
    where given, position and depth come from ``mount`` (service.FixedMountSettings), not the file.

    Before each sonar frame, at its stamp: an Attitude of the mount; with a fixed position a PositionFix
    and a zero GroundVelocity (earth frame, the mount does not move); with a fixed depth a Depth. The
    inner source's messages on those topics are dropped (its attitude is no longer the vehicle's: the
    mount's is declared); with a declared ``altitude_m`` an Altitude (the file's altimeter, if any, is
    dropped). ``mount.tilt_deg``, where given, replaces every frame's tilt (positive down):
    give it for an ARIS file without ``SonarTilt`` whose compass stood in for the vehicle, as the reader
    then reports the tilt 0 (the head was the body).
    """

    # 1-σ of the zero velocity of a fixed mount (m/s): it does not move, up to a pole's sway
    STILL_SIGMA_MPS = 0.01

    def __init__(self, inner: Any, mount: Any) -> None:
        self.inner = inner
        self.mount = mount
        self.fixed_position = mount.latitude_deg is not None and mount.longitude_deg is not None
        self.topics = tuple(
            dict.fromkeys((*inner.topics, "nav/attitude", "nav/velocity", "nav/position", "nav/altitude"))
        )

    def messages(self) -> Iterator[tuple[str, Message]]:
        m = self.mount
        replaced = {"nav/attitude"}
        if self.fixed_position:
            replaced |= {"nav/position", "nav/velocity"}
        if m.depth_m is not None:
            replaced.add("nav/depth")
        altitude = getattr(m, "altitude_m", None)
        if altitude is not None:
            replaced.add("nav/altitude")
        seq = _Seq()
        src = "sensor_bridge/fixed_mount"
        sigma = math.radians(m.attitude_sigma_deg)
        tilt = None if m.tilt_deg is None else math.radians(m.tilt_deg)
        last = -1
        for topic, msg in self.inner.messages():
            if topic in replaced:
                continue
            if topic == "sonar/frame":
                stamp = msg.header.stamp_ns
                if stamp > last:
                    last = stamp
                    yield (
                        "nav/attitude",
                        Attitude.build(
                            stamp,
                            seq("att"),
                            src,
                            roll_rad=math.radians(m.roll_deg),
                            pitch_rad=math.radians(m.pitch_deg),
                            yaw_rad=math.remainder(math.radians(m.heading_deg), 2 * math.pi),
                            rates_body_radps=np.zeros(3),
                            sigma_rad=np.full(3, sigma),
                        ),
                    )
                    if m.depth_m is not None:
                        yield "nav/depth", Depth.build(stamp, seq("depth"), src, depth_m=float(m.depth_m))
                    if altitude is not None:
                        yield (
                            "nav/altitude",
                            Altitude.build(
                                stamp,
                                seq("alt"),
                                src,
                                altitude_m=float(altitude),
                                sensor="altimeter",
                                sigma_m=float(m.altitude_sigma_m),
                            ),
                        )
                    if self.fixed_position:
                        yield (
                            "nav/position",
                            PositionFix.build(
                                stamp,
                                seq("pos"),
                                src,
                                latitude_deg=float(m.latitude_deg),
                                longitude_deg=float(m.longitude_deg),
                                horizontal_sigma_m=float(m.position_sigma_m),
                                sensor="gnss",
                            ),
                        )
                        yield (
                            "nav/velocity",
                            GroundVelocity.build(
                                stamp,
                                seq("vel"),
                                src,
                                velocity_mps=np.zeros(3),
                                velocity_frame="earth",
                                velocity_covariance=np.eye(3) * self.STILL_SIGMA_MPS**2,
                                sensor="ins",
                            ),
                        )
                if tilt is not None:
                    msg = msg.model_copy(update={"tilt_rad": tilt})
            yield topic, msg


def dvl_from_record(rec: Any, source: str, seq: int) -> DvlVelocity:
    """A PD0 ensemble as a DvlVelocity: earth/instrument velocity, slant beam ranges, the DVL's own attitude.

    The beam unit vectors are the reader's, in the DVL's instrument frame (``frame_id='dvl'``: x towards
    RDI beam 3, z along the beams' axis; see :mod:`.readers.pd0`), so navigation rotates them into the
    body with the configured DVL mount. A record without them (another reader) gets the default Janus
    layout of its beam angle, in the same frame.
    """
    frame = {"earth": "earth", "ship": "body", "instrument": "instrument"}.get(rec.frame, "instrument")
    lock = bool(rec.bottom_lock) and rec.frame != "beam" and bool(np.isfinite(rec.velocity_mps).all())
    ranges = np.asarray(rec.beam_ranges_m, float)
    dirs = rec.extra.get("beam_unit_vectors")
    if dirs is None:
        angle = rec.beam_angle_rad if rec.beam_angle_rad is not None else math.radians(30.0)
        dirs = janus_beam_directions(angle)
    return DvlVelocity.build(
        rec.stamp_ns,
        seq,
        source,
        frame_id="dvl",
        velocity_mps=np.asarray(rec.velocity_mps, float) if lock else np.zeros(3),
        velocity_frame=frame,
        velocity_covariance=np.eye(3) * 0.01**2,
        bottom_lock=lock,
        num_good_beams=int(np.isfinite(ranges).sum()),
        beam_ranges_m=ranges,
        beam_unit_vectors=np.asarray(dirs, float),
        sound_speed_mps=float(rec.sound_speed_mps),
        roll_rad=float(rec.roll),
        pitch_rad=float(rec.pitch),
        yaw_rad=float(rec.heading),
    )


class McapSource:
    """A recording of the bus (``flsight record``, ``flsight demo --record``), in receive order.

    ``replay_topics='sensors'`` plays only what a bridge publishes (the stack recomputes the rest);
    ``'all'`` plays every recorded topic (to show a past run on a topside without a stack). Each
    payload is decoded, so a damaged one stops the replay with a typed error, and republished under
    this bridge's vehicle id.
    """

    def __init__(self, path: str, replay_topics: str = "sensors") -> None:
        from .recording import read_recording

        self.path = Path(path)
        self._read = read_recording
        self.topics = SENSOR_TOPICS if replay_topics == "sensors" else tuple(SCHEMA_OF)

    def messages(self) -> Iterator[tuple[str, Message]]:
        wanted = set(self.topics)
        for rec in self._read(self.path):
            topic = "/".join(rec.key.split("/")[2:])
            if topic in wanted:
                yield topic, decode_any(rec.payload, rec.key)


class MergedSource:
    """Several files of one dive (a sonar file and a DVL file, or consecutive sonar files) as one
    source, merged by stamp. Each file's messages keep their own order; a tie goes to the file named
    first. A file's own error (damaged, truncated) stops the merge after every message stamped before
    it has been yielded."""

    def __init__(self, sources: list[FileSource | McapSource]) -> None:
        self.sources = sources
        self.topics = tuple(dict.fromkeys(t for s in sources for t in s.topics))

    def messages(self) -> Iterator[tuple[str, Message]]:
        import heapq

        def keyed(i: int, src: FileSource | McapSource) -> Iterator[tuple[int, int, str, Message]]:
            for topic, msg in src.messages():
                yield msg.header.stamp_ns, i, topic, msg

        streams = [keyed(i, s) for i, s in enumerate(self.sources)]
        for _, _, topic, msg in heapq.merge(*streams, key=lambda x: (x[0], x[1])):
            yield topic, msg


def _open_file(path: str, replay_topics: str) -> FileSource | McapSource:
    from .readers import detect_format

    if detect_format(path) == "mcap":
        return McapSource(path, replay_topics)
    return FileSource(path)


def open_source(settings: Any) -> SimSource | FileSource | McapSource | MergedSource:
    if settings.source == "sim":
        return SimSource(
            settings.scenario,
            settings.seed,
            getattr(settings, "realism", None),
            getattr(settings, "frames", None),
        )
    if not settings.file:
        raise ConfigError("sensor_bridge: field file is required when source is 'file'")
    files = [settings.file, *getattr(settings, "more_files", [])]
    if len(files) == 1:
        return _open_file(settings.file, settings.replay_topics)
    return MergedSource([_open_file(f, settings.replay_topics) for f in files])
