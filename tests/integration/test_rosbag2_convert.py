"""``mcap convert --profile ros2``: a recording of the bus becomes a rosbag2 MCAP that others read.

The bag is read back with rosbags' Reader and with its AnyReader, which builds every type from the
definitions the bag carries (no typestore of ours), and with the ``mcap`` library, whose view is the
one ``ros2 bag play``'s MCAP plugin and Foxglove have: profile ``ros2``, ``cdr`` messages, ``ros2msg``
schemas. The sonar, navigation, track and trigger messages are mapped back and equal the recorded ones.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from schemas.codec import encode, encoding_of
from schemas.errors import ConfigError
from schemas.nav import Attitude, NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Tracks
from schemas.trigger import InspectionTrigger
from services.interop import ros2
from services.sensor_bridge.recording import McapRecorder, read_recording
from tests.unit.test_interop_ros2 import STAMP, nav_state, sonar_frame, tracks, trigger

pytestmark = pytest.mark.integration

N_PINGS = 5
PERIOD_NS = 100_000_000


def restamp(msg, k):
    h = msg.header.model_copy(update={"stamp_ns": STAMP + k * PERIOD_NS, "seq": k})
    return msg.model_copy(update={"header": h})


@pytest.fixture
def recording(tmp_path):
    """A small recording written by the project's recorder: five pings of sonar, nav and tracks, one
    trigger, attitude (no ROS 2 mapping) and one damaged sonar payload."""
    path = tmp_path / "run.mcap"
    sent: dict[str, list] = {"sonar/frame": [], "nav/state": [], "tracker/tracks": [], "trigger/event": []}
    with McapRecorder(path, {"scenario": "unit", "seed": "1", "vehicle_id": "auv7"}) as rec:

        def put(topic, msg, log_offset_ns=0):
            rec.write(
                f"flsight/auv7/{topic}",
                encode(msg),
                encoding_of(type(msg)),
                msg.stamp_ns + 3_000_000 + log_offset_ns,  # received a little after the stamp
                msg.stamp_ns,
            )
            if topic in sent:
                sent[topic].append(msg)

        for k in range(N_PINGS):
            put(
                "nav/attitude",
                Attitude.build(STAMP + k * PERIOD_NS, roll_rad=0.0, pitch_rad=0.0, yaw_rad=1.0),
            )
            put("sonar/frame", restamp(sonar_frame("u1" if k % 2 else "u2"), k))
            put("nav/state", restamp(nav_state(0.05 * k, -0.1, 3.0 - k), k))
            put("tracker/tracks", restamp(tracks(), k))
        put("trigger/event", restamp(trigger(), 3))
        rec.write("flsight/auv7/sonar/frame", b"\x94\xce\x00\x00", encoding_of(SonarFrame), STAMP, STAMP)
    return path, sent


def test_converted_bag_reads_back_as_the_recording(tmp_path, recording):
    src, sent = recording
    out = tmp_path / "bag"
    seen = []
    report = ros2.convert(src, out, progress=seen.append)
    assert seen and seen[-1] is report

    # the report: what came in, went out, and why the rest did not
    assert report.total_in == 4 * N_PINGS + 2
    assert report.skipped == {"no ROS 2 mapping: nav/attitude": N_PINGS, "decode: malformed": 1}
    base = "/flsight/auv7/"
    want_out = {
        base + "sonar/image": N_PINGS,
        base + "nav/odometry": N_PINGS,
        base + "tracker/tracks": N_PINGS,
        base + "trigger/event": 1,
        "/tf": N_PINGS,
    }
    for topic, n in want_out.items():
        assert report.messages_out[topic] == n, topic
        if topic != "/tf":
            assert report.messages_out[topic + "/flsight_fields"] == n, topic
    assert report.messages_out["/tf_static"] == 1  # the first message is a sonar frame: all frames at once
    assert report.span_s == pytest.approx((N_PINGS - 1) * PERIOD_NS / 1e9)

    # rosbags' Reader with the typestore: every message, mapped back, equals the recorded one
    ts = ros2.typestore()
    by_topic: dict[str, list] = {}
    with Reader(out) as bag:
        assert bag.message_count == report.total_out
        for conn, t, raw in bag.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            by_topic.setdefault(conn.topic, []).append((t, msg))
    for topic, msgs in by_topic.items():
        stamps = [t for t, _ in msgs]
        assert stamps == sorted(stamps), topic
    inverse = {
        "sonar/frame": ("sonar/image", SonarFrame, lambda m, f: ros2.ros_to_sonar_frame(m, f)),
        "nav/state": ("nav/odometry", NavState, ros2.ros_to_nav_state),
        "tracker/tracks": ("tracker/tracks", Tracks, ros2.ros_to_tracks),
        "trigger/event": ("trigger/event", InspectionTrigger, ros2.ros_to_trigger),
    }
    for fls_topic, (name, cls, back) in inverse.items():
        msgs, fields = by_topic[base + name], by_topic[base + name + "/flsight_fields"]
        assert len(msgs) == len(fields) == len(sent[fls_topic])
        for (t, m), (tf, f), want in zip(msgs, fields, sent[fls_topic], strict=True):
            assert t == tf == want.stamp_ns  # the bag's clock is the mission's
            got = back(m, ros2.ros_fields(f, cls))
            assert got.header == want.header
            if cls is SonarFrame:
                np.testing.assert_array_equal(got.image, want.image)
                assert got.image.dtype == want.image.dtype
                np.testing.assert_allclose(got.azimuths_rad, want.azimuths_rad, rtol=0, atol=1e-15)
                assert got.model_dump(exclude={"image", "azimuths_rad"}) == want.model_dump(
                    exclude={"image", "azimuths_rad"}
                )
            elif cls is NavState:
                np.testing.assert_allclose(got.position_ned_m, want.position_ned_m, rtol=0, atol=1e-12)
                for a in ("roll_rad", "pitch_rad", "yaw_rad"):
                    assert getattr(got, a) == pytest.approx(getattr(want, a), abs=1e-12)
                np.testing.assert_array_equal(got.position_covariance, want.position_covariance)
                np.testing.assert_array_equal(got.velocity_body_mps, want.velocity_body_mps)
                assert got.distance_travelled_m == want.distance_travelled_m and got.lat_deg == want.lat_deg
            elif cls is Tracks:
                assert got.ping_seq == want.ping_seq and len(got.tracks) == len(want.tracks)
                for tg, tw in zip(got.tracks, want.tracks, strict=True):
                    for a, b in zip(tg.model_dump().values(), tw.model_dump().values(), strict=True):
                        np.testing.assert_array_equal(a, b)  # ENU -> NED of a position is exact
            else:
                np.testing.assert_allclose(got.position_ned_m, want.position_ned_m, rtol=0, atol=1e-12)
                assert got.trigger_id == want.trigger_id and got.height_m == want.height_m

    # the TF of each ping is the Odometry's pose
    for (_, tfm), (_, odom) in zip(by_topic["/tf"], by_topic[base + "nav/odometry"], strict=True):
        tr = tfm.transforms[0]
        assert tr.transform.translation.x == odom.pose.pose.position.x
        assert tr.transform.rotation.w == odom.pose.pose.orientation.w

    # rosbags' AnyReader: types from the definitions the bag carries, not from our typestore
    counts: Counter[str] = Counter()
    with AnyReader([out]) as bag:
        for conn, _, raw in bag.messages():
            bag.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
        types = {c.topic: c.msgtype for c in bag.connections}
    assert dict(counts) == dict(report.messages_out)
    assert types[base + "sonar/image"] == "marine_acoustic_msgs/msg/ProjectedSonarImage"
    assert types[base + "nav/odometry"] == "nav_msgs/msg/Odometry"

    # what ros2 bag play's MCAP storage and Foxglove see
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == report.total_out
    with (out / meta["relative_file_paths"][0]).open("rb") as f:
        summary = make_reader(f).get_summary()
        header_profile = make_reader(f).get_header().profile
    assert header_profile == "ros2"
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    sonar_schema = next(s for s in summary.schemas.values() if s.name.endswith("ProjectedSonarImage"))
    text = sonar_schema.data.decode()
    assert "MSG: marine_acoustic_msgs/PingInfo" in text and "uint8[] data" in text


def test_an_existing_output_is_refused(tmp_path, recording):
    src, _ = recording
    out = tmp_path / "bag"
    out.mkdir()
    with pytest.raises(ConfigError, match="exists"):
        ros2.convert(src, out)


@pytest.mark.slow
def test_demo_recording_converts_every_message(tmp_path):
    """A short wave-basin demo recorded by ``flsight demo --record``: every converted message decodes
    from the bag's own definitions, and each sonar frame and navigation state is there once."""
    from services.demo import DemoOptions, run_demo
    from services.sensor_bridge.sim.loading import _scenario_path

    data = yaml.safe_load(_scenario_path("wave-basin").read_text())
    data["frames"] = 30
    scenario = tmp_path / "short-basin.yaml"
    scenario.write_text(yaml.safe_dump(data))
    run = tmp_path / "run.mcap"
    assert run_demo(DemoOptions(scenario=str(scenario), out=tmp_path / "demo", record=run, quiet=True))[
        "completed"
    ]
    recorded = Counter(m.key for m in read_recording(run))
    report = ros2.convert(run, tmp_path / "bag")
    assert not [r for r in report.skipped if not r.startswith("no ROS 2 mapping")]
    counts: Counter[str] = Counter()
    with AnyReader([tmp_path / "bag"]) as bag:
        for conn, _, raw in bag.messages():
            msg = bag.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.msgtype == ros2.PROJECTED_SONAR_IMAGE:
                assert msg.image.beam_count * len(msg.ranges) == len(msg.image.data)
            if conn.msgtype == ros2.ODOMETRY:
                q = msg.pose.pose.orientation
                assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, abs_tol=1e-12)
    assert counts["/flsight/auv1/sonar/image"] == recorded["flsight/auv1/sonar/frame"] == 30
    assert counts["/flsight/auv1/nav/odometry"] == recorded["flsight/auv1/nav/state"]
    assert counts["/tf"] == recorded["flsight/auv1/nav/state"]
    assert dict(counts) == dict(report.messages_out)
