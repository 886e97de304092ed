"""The ROS 2 bridge as a real process on loopback Zenoh (services/ros2_bridge).

Outbound: flsight messages put on the bus come out as CDR on the keys of the layout, decoded by rosbags
(an independent CDR implementation) and mapped back to the input, with the discovery tokens and, for
rmw_zenoh, the attachment. Inbound: a ProjectedSonarImage published as CDR by this test process, as a
ROS 2 driver would (no flsight fields beside it), is mapped by a real mapper like the simulated frame it
was made from; a DVL and an IMU arrive on the bus; bytes that are not CDR are counted and the rest goes on.
"""

from __future__ import annotations

import math
import struct
import threading

import numpy as np
import pytest

from schemas import (
    DvlVelocity,
    InspectionTrigger,
    MapGrid,
    NavState,
    SonarFrame,
    Tracks,
    decode,
    encode,
    encoding_of,
)
from schemas.nav import Attitude
from services.interop import ros2
from services.sensor_bridge.sim.simulation import Simulation
from tests.integration.conftest import wait_until
from tests.integration.test_mapper_service import _collect_scanlines, _ping_messages
from tests.unit.test_interop_ros2 import (
    assert_same_message,
    janus_dvl,
    nav_state,
    sonar_frame,
    tracks,
    trigger,
)

pytestmark = pytest.mark.integration

TS = ros2.typestore()


def _dds(msgtype: str) -> str:
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def _key(layout: str, topic: str, msgtype: str) -> str:
    """The key, written out from the two layouts' documents (not from the bridge's code)."""
    if layout == "ros2dds":
        return "ros2" + topic
    return f"0{topic}/{_dds(msgtype)}/{TS.hash_rihs01(msgtype)}"


class _Catch:
    def __init__(self, bus, expr: str) -> None:
        self.got: dict[str, list[tuple[bytes, bytes | None]]] = {}
        self._lock = threading.Lock()
        self.sub = bus.session.declare_subscriber(expr, self._on)

    def _on(self, sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with self._lock:
            self.got.setdefault(str(sample.key_expr), []).append((sample.payload.to_bytes(), att))

    def has(self, keys) -> bool:
        with self._lock:
            return all(k in self.got for k in keys)


@pytest.mark.parametrize("layout", ["ros2dds", "rmw_zenoh"])
def test_flsight_topics_come_out_as_ros2_cdr_and_map_back(bus, start_service, layout):
    catch = _Catch(bus, "ros2/**" if layout == "ros2dds" else "0/**")
    start_service("ros2_bridge", f"layout:{layout}")
    cases = {
        "sonar/frame": (sonar_frame(), "/flsight/auv1/sonar/image", ros2.PROJECTED_SONAR_IMAGE),
        "nav/state": (nav_state(), "/flsight/auv1/nav/odometry", ros2.ODOMETRY),
        "nav/dvl": (janus_dvl(), "/flsight/auv1/nav/dvl", ros2.DVL),
        "tracker/tracks": (tracks(), "/flsight/auv1/tracker/tracks", ros2.MARKER_ARRAY),
        "trigger/event": (trigger(), "/flsight/auv1/trigger/event", ros2.MARKER_ARRAY),
    }
    for topic, (msg, _, _) in cases.items():
        bus.put(bus.keys.topic(topic), encode(msg), encoding=encoding_of(type(msg)))
    want = {_key(layout, t, m) for _, t, m in cases.values()}
    want |= {_key(layout, t + "/flsight_fields", ros2.DIAGNOSTIC_ARRAY) for _, t, _ in cases.values()}
    want |= {_key(layout, "/tf", ros2.TF_MESSAGE), _key(layout, "/tf_static", ros2.TF_MESSAGE)}
    wait_until(lambda: catch.has(want), 30, f"every ROS 2 key: {sorted(want)}")

    def back(topic, cls, inverse):
        msg, ros_name, msgtype = cases[topic]
        [(raw, att)] = catch.got[_key(layout, ros_name, msgtype)]
        assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation, as DDS carries it
        [(fraw, _)] = catch.got[_key(layout, ros_name + "/flsight_fields", ros2.DIAGNOSTIC_ARRAY)]
        fields = ros2.ros_fields(TS.deserialize_cdr(fraw, ros2.DIAGNOSTIC_ARRAY), cls)
        if layout == "rmw_zenoh":  # seq, source time (ns), GID length, 16-byte GID (little-endian)
            assert att is not None and len(att) == 33
            seq, stamp, n = struct.unpack_from("<qqB", att)
            assert seq == 1 and n == 16 and stamp > 1_700_000_000 * 10**9
        return msg, inverse(TS.deserialize_cdr(raw, msgtype), fields)

    msg, got = back("sonar/frame", SonarFrame, ros2.ros_to_sonar_frame)
    assert_same_message(got, msg, close={"azimuths_rad": 1e-15})
    msg, got = back("nav/state", NavState, ros2.ros_to_nav_state)
    assert_same_message(
        got, msg, close={k: 1e-12 for k in ("position_ned_m", "roll_rad", "pitch_rad", "yaw_rad")}
    )
    msg, got = back("nav/dvl", DvlVelocity, ros2.ros_to_dvl)
    assert_same_message(got, msg)
    msg, got = back("trigger/event", InspectionTrigger, ros2.ros_to_trigger)
    assert_same_message(got, msg, close={"position_ned_m": 1e-12})
    msg, got = back("tracker/tracks", Tracks, ros2.ros_to_tracks)
    assert got.header == msg.header and [t.track_id for t in got.tracks] == [t.track_id for t in msg.tracks]
    for b, w in zip(got.tracks, msg.tracks, strict=True):
        np.testing.assert_array_equal(b.position_ned_m, w.position_ned_m)

    # the discovery tokens a ROS 2 side finds the publications by
    tokens = {str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/**", timeout=5.0) if r.ok}
    if layout == "ros2dds":
        sonar = [t for t in tokens if "/MP/ros2§flsight§auv1§sonar§image/" in t]
        assert sonar and sonar[0].endswith("/marine_acoustic_msgs§msg§ProjectedSonarImage/:::"), tokens
        static = [t for t in tokens if "/MP/ros2§tf_static/" in t]
        assert static and static[0].endswith("/:1:1:0,1"), static  # reliable, transient local, depth 1
    else:
        node = [t for t in tokens if t.startswith("@ros2_lv/0/") and "/NN/%/%/flsight_bridge" in t]
        sonar = [t for t in tokens if "/MP/%/%/flsight_bridge/%flsight%auv1%sonar%image/" in t]
        assert sonar, tokens
        assert (
            f"/{_dds(ros2.PROJECTED_SONAR_IMAGE)}/{TS.hash_rihs01(ros2.PROJECTED_SONAR_IMAGE)}/" in sonar[0]
        )
        assert node, tokens
    catch.sub.undeclare()


def _driver_image(frame: SonarFrame) -> bytes:
    """The CDR a ROS 2 sonar driver publishes: the ProjectedSonarImage alone, no flsight fields."""
    return bytes(
        TS.serialize_cdr(ros2.sonar_frame_to_ros(frame, TS, vehicle="auv1"), ros2.PROJECTED_SONAR_IMAGE)
    )


def _renumbered(msg, seq: int, **update):
    return msg.model_copy(update={"header": msg.header.model_copy(update={"seq": seq}), **update})


def test_a_ros2_driver_s_sonar_is_mapped_like_the_simulated_frame(bus, start_service, tmp_path):
    sim = Simulation("wave-basin")
    pings = list(range(60, 90))  # basket-1 comes into view (0.33 m)
    msgs = [_ping_messages(sim, s) for s in pings]

    # the frames as the simulator gives them, straight onto the bus
    lines, sub = _collect_scanlines(bus)
    mapper = start_service("seafloor_mapper", f"db_path:{tmp_path / 'a.sqlite'}")
    for i, (frame, nav) in enumerate(msgs, start=1):
        bus.put(bus.keys.sonar_frame, encode(_renumbered(frame, i)), encoding=encoding_of(SonarFrame))
        bus.put(bus.keys.nav_state, encode(_renumbered(nav, i, ping_seq=i)), encoding=encoding_of(NavState))
    wait_until(lambda: len(lines) == len(msgs), 60, "a scan line per simulated frame")
    direct = dict(lines)
    mapper.stop()
    sub.undeclare()
    # the next mapper's token must be its own: a start seeing this one's would put frames before it listens
    wait_until(lambda: not bus.is_alive("seafloor_mapper"), 10, "the first mapper's token to vanish")

    # the same frames as a ROS 2 driver's CDR on Zenoh, through the bridge (which numbers them 1, 2...;
    # its ring holds all 30: a live bridge sheds the oldest of a burst, this one must lose none)
    lines, sub = _collect_scanlines(bus)
    p = sim.profile
    start_service(
        "ros2_bridge", "inbound:true", "seq_base:0", "map_period_s:0.5", "sonar_queue:64",
        "sonar_scale:log_db",
        f"sonar_db_range:{msgs[0][0].db_range}", f"sonar_tilt_deg:{math.degrees(p.tilt_rad)!r}",
        "sonar_device:",
    )  # fmt: skip
    start_service("seafloor_mapper", f"db_path:{tmp_path / 'b.sqlite'}")
    key = _key("ros2dds", "/sonar/image", ros2.PROJECTED_SONAR_IMAGE)
    for i, (frame, nav) in enumerate(msgs, start=1):
        bus.put(bus.keys.nav_state, encode(_renumbered(nav, i, ping_seq=i)), encoding=encoding_of(NavState))
        bus.put(key, _driver_image(frame))
    try:
        wait_until(lambda: len(lines) == len(msgs), 60, "a scan line per driver frame")
    except AssertionError:
        for name in ("ros2_bridge", "seafloor_mapper"):
            h = bus.latest_health(name)
            print(name, h.rejected, h.last_error, h.messages_in, h.messages_out, h.stats)
        raise
    n_points = 0
    for i in direct:
        a, b = direct[i], lines[i]
        assert a.stamp_ns == b.stamp_ns
        # the message carries ranges as float32: the same points, to well under a range cell
        assert a.heights_m.shape == b.heights_m.shape, i
        np.testing.assert_allclose(b.heights_m, a.heights_m, atol=1e-4, err_msg=f"ping {i}")
        np.testing.assert_allclose(b.points_ned_m, a.points_ned_m, atol=1e-4, err_msg=f"ping {i}")
        n_points += a.heights_m.size
    assert n_points > 0 and max(float(m.heights_m.max(initial=0.0)) for m in lines.values()) > 0.25
    print(f"{len(lines)} driver frames mapped like the simulated ones: {n_points} points")
    sub.undeclare()

    # and the map goes out to ROS 2 too: the mapper's grid as a PointCloud2, a point per cell with data
    maps = _Catch(bus, "ros2/flsight/auv1/mapper/map")
    [grid] = [
        decode(r.ok.payload.to_bytes(), MapGrid)
        for r in bus.session.get(f"{bus.keys.mapper_map}?grid", timeout=10.0)
        if r.ok is not None
    ]
    cells = int(np.isfinite(grid.heights_m).sum())

    def whole_map():
        with maps._lock:
            clouds = [TS.deserialize_cdr(raw, ros2.POINT_CLOUD2) for raw, _ in maps.got.get(maps_key, [])]
        return any(c.width == cells for c in clouds)

    maps_key = "ros2/flsight/auv1/mapper/map"
    wait_until(whole_map, 30, f"a PointCloud2 of the {cells} cells with data")
    maps.sub.undeclare()


def test_a_ros2_driver_s_dvl_and_imu_reach_the_bus_and_garbage_is_counted(bus, start_service):
    got: dict[str, list] = {"nav/dvl": [], "nav/attitude": []}
    subs = [
        bus.session.declare_subscriber(
            bus.keys.topic(t), lambda s, t=t, c=c: got[t].append(decode(s.payload.to_bytes(), c))
        )
        for t, c in (("nav/dvl", DvlVelocity), ("nav/attitude", Attitude))
    ]
    start_service("ros2_bridge", "inbound:true", "outbound:false")
    dvl = janus_dvl()
    att = Attitude.build(dvl.stamp_ns, 1, "mru", roll_rad=0.05, pitch_rad=-0.1, yaw_rad=2.0)
    bus.put("ros2/imu", b"\x00\x01\x00\x00\x01")  # a CDR header and one byte: not an Imu
    bus.put("ros2/dvl", bytes(TS.serialize_cdr(ros2.dvl_to_ros(dvl, TS, vehicle="auv1"), ros2.DVL)))
    bus.put("ros2/imu", bytes(TS.serialize_cdr(ros2.attitude_to_imu(att, TS, vehicle="auv1"), ros2.IMU)))
    wait_until(lambda: got["nav/dvl"] and got["nav/attitude"], 30, "the DVL and the attitude on the bus")
    d, a = got["nav/dvl"][0], got["nav/attitude"][0]
    assert d.stamp_ns == dvl.stamp_ns and d.header.source == "ros2_bridge"
    # numbered from the clock at start: a restarted bridge never repeats a seq the stores hold
    assert d.header.seq > 1_700_000_000 * 10**6 and a.header.seq > 1_700_000_000 * 10**6
    np.testing.assert_allclose(d.velocity_mps, dvl.velocity_mps, atol=1e-12)
    assert d.bottom_lock == dvl.bottom_lock
    assert (a.roll_rad, a.pitch_rad, a.yaw_rad) == pytest.approx((0.05, -0.1, 2.0), abs=1e-12)

    def counted():
        h = bus.latest_health("ros2_bridge")
        return h is not None and h.rejected.get("ros2_cdr") == 1 and h.stats.get("in.nav/attitude") == 1

    wait_until(counted, 10, "the bad payload counted, the good one taken")
    assert "sensor_msgs/msg/Imu: 5 bytes do not deserialise" in bus.latest_health("ros2_bridge").last_error
    for s in subs:
        s.undeclare()


def test_an_empty_namespace_is_refused_where_it_would_write_on_the_bus_s_keys():
    from services.ros2_bridge.service import Ros2BridgeSettings

    with pytest.raises(ValueError, match="own keys"):
        Ros2BridgeSettings(namespace="")
    Ros2BridgeSettings(namespace="", layout="rmw_zenoh")  # its keys start with the domain id


def test_rmw_zenoh_inbound_takes_any_type_hash_and_shows_its_subscriptions(bus, start_service):
    got: list[Attitude] = []
    sub = bus.session.declare_subscriber(
        bus.keys.topic("nav/attitude"), lambda s: got.append(decode(s.payload.to_bytes(), Attitude))
    )
    start_service("ros2_bridge", "layout:rmw_zenoh", "inbound:true", "outbound:false")
    tokens = {str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/**", timeout=5.0) if r.ok}
    imu_sub = [t for t in tokens if "/MS/%/%/flsight_bridge/%imu/sensor_msgs::msg::dds_::Imu_/RIHS01_" in t]
    assert imu_sub and imu_sub[0].startswith("@ros2_lv/0/"), tokens
    att = Attitude.build(1_767_225_600 * 10**9, 1, "mru", roll_rad=-0.02, pitch_rad=0.04, yaw_rad=-1.0)
    cdr = bytes(TS.serialize_cdr(ros2.attitude_to_imu(att, TS, vehicle="auv1"), ros2.IMU))
    # a driver built against another Imu definition hashes it otherwise: still taken, decoded by ours
    bus.put(f"0/imu/{_dds(ros2.IMU)}/RIHS01_{'0' * 64}", cdr)
    wait_until(lambda: got, 30, "the rmw_zenoh driver's attitude on the bus")
    assert (got[0].roll_rad, got[0].pitch_rad, got[0].yaw_rad) == pytest.approx(
        (-0.02, 0.04, -1.0), abs=1e-12
    )
    sub.undeclare()
