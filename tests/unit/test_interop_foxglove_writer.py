"""The Foxglove writer and ``flsight mcap convert``'s contract: registry, errors, exit codes; and the
default recording's schemas with their field order.

The files written are read back with the ``mcap`` library: protobuf channels through
``mcap-protobuf-support`` (message classes built from each channel's own FileDescriptorSet), JSON
channels with ``json.loads``.
"""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from schemas.codec import encode, encoding_of
from schemas.errors import ConfigError
from schemas.fields import field_order
from schemas.health import Health
from schemas.nav import NavState
from schemas.tracking import Tracks
from services import exit_codes
from services.cli import main
from services.interop import PROFILES, InputMissingError, convert, load_profile, open_recorder
from services.interop.foxglove import FoxgloveWriter
from services.sensor_bridge.readers.errors import UnknownFormatError
from services.sensor_bridge.recording import McapRecorder
from tests.unit.test_interop_foxglove import STAMP, _track, nav_state, sonar_frame


def health(i: int) -> Health:
    return Health.build(
        STAMP + i, i, "navigation", service="navigation", pid=1, uptime_s=1.0, messages_in={},
        messages_out={}, rejected={}, rejected_total=0, handler_errors=0, shed={}, queue_depths={},
        last_input_stamp_ns={}, last_input_seq={},
    )  # fmt: skip


def write_all(writer, prefix="flsight/auv3"):
    rng = np.random.default_rng(5)
    for k in range(3):
        stamp = STAMP + k * 100_000_000
        frame = sonar_frame(rng.integers(0, 255, (64, 16), dtype=np.uint8))
        frame = frame.model_copy(update={"header": frame.header.model_copy(update={"stamp_ns": stamp})})
        nav = nav_state(lat=43.0, lon=5.0)
        nav = nav.model_copy(update={"header": nav.header.model_copy(update={"stamp_ns": stamp})})
        tracks = Tracks.build(stamp, k, "t", ping_seq=k, tracks=[_track(1, True), _track(2, False)])
        for topic, msg in [("sonar/frame", frame), ("nav/state", nav), ("tracker/tracks", tracks)]:
            writer.write(f"{prefix}/{topic}", encode(msg), encoding_of(type(msg)), stamp + 1000, stamp)
    writer.write(f"{prefix}/status/navigation", encode(health(0)), encoding_of(Health), STAMP, STAMP)
    writer.write(f"{prefix}/nav/state", b"\x93garbage", encoding_of(NavState), STAMP, STAMP)


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes ``json`` channels whose schema is a ``jsonschema`` object: strict JSON (no NaN), every
    key a declared property (typed, or named untyped), every required property present."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        assert schema is not None and schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        assert doc["type"] == "object"
        props = set(doc["properties"]) | set(doc.get("x-flsight-untyped", []))
        required = set(doc.get("required", []))

        def no_constant(c):
            raise ValueError(f"not strict JSON: {c}")

        def decode(data: bytes):
            value = json.loads(data, parse_constant=no_constant)
            assert required <= set(value) <= props, set(value) ^ props
            return value

        return decode


def decoded_messages(path):
    """The summary, and per topic every message decoded: (schema, message, value)."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        out: dict[str, list] = {}
        for schema, channel, message, value in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((schema, message, value))
        return reader.get_summary(), out


def test_the_writer_writes_foxglove_channels_that_the_mcap_reader_decodes(tmp_path):
    path = tmp_path / "fox.mcap"
    with FoxgloveWriter(path, {"scenario": "unit"}, fan_size_px=120) as w:
        write_all(w)
    assert w.count == 11 and w.report.skipped == {"undecodable (malformed) on flsight/auv3/nav/state": 1}
    summary, out = decoded_messages(path)
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    p = "flsight/auv3"
    assert schemas == {
        f"{p}/tf_static": "foxglove.FrameTransform",
        f"{p}/sonar/frame/polar": "foxglove.RawImage",
        f"{p}/sonar/frame/fan": "foxglove.CompressedImage",
        f"{p}/nav/state": "flsight.nav.NavState",
        f"{p}/nav/state/tf": "foxglove.FrameTransform",
        f"{p}/nav/state/fix": "foxglove.LocationFix",
        f"{p}/nav/state/path": "foxglove.PosesInFrame",
        f"{p}/tracker/tracks": "flsight.tracking.Tracks",
        f"{p}/tracker/tracks/scene": "foxglove.SceneUpdate",
        f"{p}/status/navigation": "flsight.health.Health",
    }
    counts = Counter({t: len(v) for t, v in out.items()})
    assert counts[f"{p}/sonar/frame/polar"] == counts[f"{p}/sonar/frame/fan"] == 3
    assert counts[f"{p}/nav/state/tf"] == counts[f"{p}/nav/state/fix"] == 3
    assert counts[f"{p}/tf_static"] == 2  # the ENU root and the sonar mount (one tilt)
    assert counts == Counter(w.report.messages_out)
    _, msg, scene = out[f"{p}/tracker/tracks/scene"][0]
    assert len(scene.entities) == 2 and msg.log_time == STAMP + 1000
    _, _, image = out[f"{p}/sonar/frame/polar"][0]
    assert (image.width, image.height, image.encoding) == (16, 64, "mono8")
    _, _, hjson = out[f"{p}/status/navigation"][0]
    assert hjson["service"] == "navigation" and hjson["header"]["schema"] == "flsight.health.Health"
    with path.open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["flsight"]["scenario"] == "unit" and meta["flsight"]["profile"] == "foxglove"


def test_convert_refuses_a_missing_input_another_format_and_an_unknown_profile(tmp_path):
    with pytest.raises(InputMissingError, match="nope.mcap: no such file"):
        convert(tmp_path / "nope.mcap", tmp_path / "out.mcap", "foxglove")
    other = tmp_path / "x.bin"
    other.write_bytes(b"not a recording at all" * 4)
    with pytest.raises(UnknownFormatError):
        convert(other, tmp_path / "out.mcap", "foxglove")
    with pytest.raises(ConfigError, match="unknown profile 'vtk'"):
        convert(other, tmp_path / "out.mcap", "vtk")
    assert not (tmp_path / "out.mcap").exists()


def test_a_profile_whose_module_is_missing_is_a_clear_config_error(monkeypatch):
    monkeypatch.setitem(PROFILES, "ros9", "services.interop.ros9")
    with pytest.raises(
        ConfigError, match="profile 'ros9' is not available.*services.interop.ros9 is missing"
    ):
        load_profile("ros9")
    assert PROFILES["foxglove"] == "services.interop.foxglove" and PROFILES["ros2"] == "services.interop.ros2"


def test_mcap_convert_exit_codes(tmp_path, capsys):
    assert (
        main(
            [
                "mcap",
                "convert",
                str(tmp_path / "none.mcap"),
                str(tmp_path / "o.mcap"),
                "--profile",
                "foxglove",
            ]
        )
        == exit_codes.BAD_INPUT
    )
    assert "none.mcap: no such file" in capsys.readouterr().err
    rec = tmp_path / "rec.mcap"
    with McapRecorder(rec, {"vehicle_id": "auv3"}) as r:
        write_all(r)
    out = tmp_path / "fox.mcap"
    assert main(["mcap", "convert", str(rec), str(out), "--profile", "foxglove", "--quiet"]) == exit_codes.OK
    printed = capsys.readouterr().out
    assert "11 messages in" in printed and "skipped       1  undecodable (malformed)" in printed
    assert main(["mcap", "convert", str(rec), str(rec), "--profile", "foxglove"]) == exit_codes.CONFIG


def test_the_default_recording_schema_carries_the_field_order(tmp_path):
    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as r:
        write_all(r)
    with path.open("rb") as f:
        schemas = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()}
    nav = schemas["flsight.nav.NavState/1"]
    assert nav["x-flsight-field-order"] == list(NavState.model_fields)  # header, ping_seq, ... in order
    assert nav["x-flsight-field-order"][:3] == ["header", "ping_seq", "valid"]
    assert nav["$defs"]["Header"]["x-flsight-field-order"] == [
        "schema",
        "version",
        "stamp_ns",
        "seq",
        "frame_id",
        "source",
    ]
    tracks = schemas["flsight.tracking.Tracks/1"]
    assert tracks["$defs"]["Track"]["x-flsight-field-order"] == field_order(type(_track(1, True)))
    assert tracks["x-flsight-encoding"] == "application/msgpack;flsight.tracking.Tracks/1"


def test_record_profiles(tmp_path):
    w = open_recorder(tmp_path / "a.mcap", {"vehicle_id": "auv3"}, "foxglove")
    try:
        assert isinstance(w, FoxgloveWriter)
    finally:
        w.close()
    assert isinstance(open_recorder(tmp_path / "b.mcap", None, "flsight"), McapRecorder)
    with pytest.raises(ConfigError, match="unknown recording profile 'ros'"):
        open_recorder(tmp_path / "c.mcap", None, "ros")


def test_record_profile_foxglove_writes_what_crosses_the_bus(tmp_path):
    """BusRecorder with profile foxglove on a real Zenoh session (a router on loopback): the messages
    published on the bus come out as Foxglove channels."""
    import time

    from schemas.keys import Keys
    from services.common.config import ZenohSettings
    from services.common.session import open_session
    from services.sensor_bridge.recorder import BusRecorder
    from tests.integration.conftest import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint]))
    try:
        path, meta = tmp_path / "live.mcap", {"vehicle_id": "auv3"}
        rec = BusRecorder(router, Keys("auv3"), path, meta, writer=open_recorder(path, meta, "foxglove"))
        tracks = Tracks.build(STAMP, 0, "t", ping_seq=0, tracks=[_track(1, True)])
        nav = nav_state(lat=43.0, lon=5.0)
        pub_nav = router.declare_publisher("flsight/auv3/nav/state")
        pub_trk = router.declare_publisher("flsight/auv3/tracker/tracks")
        for _ in range(2):
            pub_nav.put(encode(nav), encoding=encoding_of(NavState))
            pub_trk.put(encode(tracks), encoding=encoding_of(Tracks))
        while rec.count < 4:  # until the recorder's thread has written all four (pytest-timeout bounds it)
            time.sleep(0.01)
        rec.close()
    finally:
        router.close()
    summary, out = decoded_messages(tmp_path / "live.mcap")
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert schemas["flsight/auv3/nav/state/tf"] == "foxglove.FrameTransform"
    assert schemas["flsight/auv3/nav/state/fix"] == "foxglove.LocationFix"
    assert schemas["flsight/auv3/tracker/tracks/scene"] == "foxglove.SceneUpdate"
    _, _, fix = out["flsight/auv3/nav/state/fix"][0]
    assert (fix.latitude, fix.longitude) == (43.0, 5.0)
