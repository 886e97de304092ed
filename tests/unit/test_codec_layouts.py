"""The codec's two body layouts: layout 2 (positional, what encode writes) as a client in another language
reads it from ``flsight schema``'s field order, layout 1 (keyed, written before) still decoded, the
layout-2 shape errors, and re-stamping a message's header at encode."""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest
from pydantic import BaseModel

import schemas as S
from schemas import codec as C
from schemas.registry import MESSAGES, write_json_schemas
from tests.strategies import examples
from tests.unit.codec_v1_payloads import V1_PAYLOADS

ALL = sorted(MESSAGES.values(), key=lambda c: c.SCHEMA)


def golden_messages() -> dict[str, S.Message]:
    """Messages built from literals; ``codec_v1_payloads`` holds what the layout-1 encoder made of them."""
    frame = S.SonarFrame.build(
        1_700_000_000_123_456_789,
        seq=41,
        source="golden/sim",
        image=np.arange(12, dtype=np.uint8).reshape(4, 3) * 20,
        scale="log_db",
        db_range=80.0,
        azimuths_rad=np.array([-0.25, 0.0, 0.25]),
        range_min_m=1.5,
        range_max_m=9.5,
        sound_speed_mps=1490.0,
        frequency_hz=1.1e6,
        tx_beamwidth_rad=0.244,
        rx_beamwidth_rad=0.0052,
        tilt_rad=0.35,
        near_field_corrupt_rows=2,
        device="didson",
    )
    att = S.Attitude.build(
        5_000,
        seq=3,
        source="golden/mru",
        roll_rad=0.01,
        pitch_rad=-0.02,
        yaw_rad=1.5,
        rates_body_radps=np.array([0.1, -0.2, 0.3]),
    )
    tracks = S.Tracks.build(
        7_000,
        seq=9,
        source="golden/tracker",
        ping_seq=41,
        tracks=[
            S.Track(
                track_id=1,
                status="confirmed",
                model="nav_aided",
                range_m=4.5,
                azimuth_rad=-0.1,
                covariance=np.array([[0.01, 0.0], [0.0, 0.002]]),
                position_ned_m=np.array([10.0, -2.0, 30.0]),
                hits=5,
                misses=0,
            ),
            S.Track(
                track_id=2,
                status="tentative",
                model="constant_velocity",
                range_m=7.25,
                azimuth_rad=0.2,
                covariance=np.array([[0.04, 0.001], [0.001, 0.003]]),
                hits=1,
                misses=2,
                nav_degraded=True,
            ),
        ],
    )
    health = S.Health.build(
        9_000,
        seq=2,
        source="golden/svc",
        service="navigation",
        pid=321,
        uptime_s=12.5,
        messages_in={"flsight/auv1/nav/dvl": 10},
        messages_out={"flsight/auv1/nav/state": 9},
        rejected={"wrong_type": 1},
        rejected_total=1,
        handler_errors=0,
        shed={},
        queue_depths={"nav": 0},
        last_error="DecodeError: wrong_type",
        last_input_stamp_ns={"flsight/auv1/nav/dvl": 8_000},
        last_input_seq={"flsight/auv1/nav/dvl": 10},
        stats={"rate_hz": 9.5},
    )
    return {"sonar_frame": frame, "attitude": att, "tracks": tracks, "health": health}


@pytest.mark.parametrize("name", sorted(V1_PAYLOADS))
def test_layout_1_payloads_written_by_the_old_encoder_still_decode(name):
    payload, want = V1_PAYLOADS[name], golden_messages()[name]
    assert type(C._split(payload)[0]) is dict  # really the keyed layout
    for back in (C.decode(payload, type(want), "flsight/auv1/x"), C.decode_any(payload)):
        assert type(back) is type(want) and _equal(_as_tree(back), _as_tree(want))
    assert C.header_of(payload)["stamp_ns"] == want.header.stamp_ns
    # today's layout-1 walk (encode_tree of a plain tree) writes exactly what the old encoder wrote
    blob = C._Blob()
    assert C._frame(msgpack.packb(C._to_plain(want, blob, False), use_bin_type=True), blob) == payload
    again = C.encode(C.decode(payload, type(want)))
    assert type(C._split(again)[0]) is list and _equal(_as_tree(C.decode(again, type(want))), _as_tree(want))


def test_layout_1_errors_still_name_the_field():
    body, buf, start, _ = C._split(V1_PAYLOADS["sonar_frame"])
    body["azimuths_rad"] = {"$nd": ["<f8", [2], 0]}  # two beams for an image of three
    out = C._Blob()
    out.parts, out.size = [bytes(buf[start:])], len(buf) - start
    with pytest.raises(S.DecodeError) as e:
        C.decode(C._frame(msgpack.packb(body), out), S.SonarFrame, "flsight/auv1/sonar/frame")
    assert e.value.reason == "wrong_shape" and e.value.key == "flsight/auv1/sonar/frame"


def _client_decode(payload: bytes, schema: dict, defs: dict) -> dict:
    """What a client in another language does: plain msgpack, the field order from the JSON Schema."""
    _, body, _, blob = msgpack.unpackb(payload, raw=False)

    def build(values: list, sch: dict) -> dict:
        out = {}
        for name, value in zip(sch["x-flsight-field-order"], values, strict=True):
            prop = sch["properties"][name]
            ref = prop.get("$ref") or next((a["$ref"] for a in prop.get("anyOf", ()) if "$ref" in a), None)
            items = prop.get("items", {}).get("$ref")
            array = prop.get("description", "").startswith("numpy array") or any(
                "x-ndim" in a for a in prop.get("anyOf", ())
            )
            if value is None:
                out[name] = None
            elif "x-ndim" in prop or array:
                dtype, shape, offset = value
                out[name] = np.frombuffer(blob, dtype, math.prod(shape), offset).reshape(shape)
            elif ref:
                out[name] = build(value, defs[ref.rsplit("/", 1)[-1]])
            elif items:
                out[name] = [build(v, defs[items.rsplit("/", 1)[-1]]) for v in value]
            else:
                out[name] = value
        return out

    return build(body, schema)


def _as_tree(model) -> object:
    if isinstance(model, BaseModel):
        return {
            (fi.alias or name): _as_tree(getattr(model, name))
            for name, fi in type(model).model_fields.items()
        }
    if isinstance(model, list):
        return [_as_tree(v) for v in model]
    return model


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return (
            isinstance(b, list) and len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
        )
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_a_client_reads_layout_2_with_the_exported_field_order(cls, tmp_path):
    write_json_schemas(tmp_path)
    schema = json.loads((tmp_path / f"{cls.SCHEMA}.v{cls.VERSION}.json").read_text())
    defs = schema.get("$defs", {})
    for sub in [schema, *defs.values()]:
        if "properties" in sub:
            assert sorted(sub["x-flsight-field-order"]) == sorted(sub["properties"])
    for msg in examples(cls, 4):
        assert _equal(_client_decode(C.encode(msg), schema, defs), _as_tree(msg))


def _sonar_body():
    msg = examples(S.SonarFrame, 1)[0]
    body, buf, start, _ = C._split(C.encode(msg))
    return msg, body, bytes(buf[start:])


def _reframe(body, blob: bytes) -> bytes:
    out = C._Blob()
    out.parts, out.size = [blob], len(blob)
    return C._frame(msgpack.packb(body, use_bin_type=True), out)


def test_layout_2_shape_errors_are_typed_and_named():
    msg, body, blob = _sonar_body()
    order = C.field_order(S.SonarFrame)
    cases = [
        (body + [1], "unknown_field", None),
        ([{"schema": S.SonarFrame.SCHEMA}] + body[1:], "missing_field", "header"),
        ([body[0][:3]] + body[1:], "missing_field", "header.seq"),
        (body[: order.index("scale")], "missing_field", "scale"),
    ]
    i = order.index("image")
    cases.append((body[:i] + [{"$nd": body[i]}] + body[i + 1 :], "wrong_type", "image"))
    cases.append((body[:i] + [body[i][:2]] + body[i + 1 :], "malformed", None))
    for bad, reason, field in cases:
        with pytest.raises(S.DecodeError) as e:
            C.decode(_reframe(bad, blob), S.SonarFrame, "flsight/auv1/sonar/frame")
        assert (e.value.reason, e.value.field) == (reason, field), bad


def test_layout_2_trailing_defaults_may_be_left_out():
    msg, body, blob = _sonar_body()
    back = C.decode(_reframe(body[:-1], blob), S.SonarFrame)  # no device: its default ""
    assert back.device == "" and np.array_equal(back.image, msg.image)


def test_encode_restamps_the_header_without_a_new_model():
    msg = examples(S.SonarFrame, 1)[0]
    before = msg.header
    back = C.decode(C.encode(msg, stamp_ns=123_456, seq=77), S.SonarFrame)
    assert (back.header.stamp_ns, back.header.seq) == (123_456, 77)
    assert back.header.source == before.source and np.array_equal(back.image, msg.image)
    assert msg.header is before  # the message itself is unchanged
    only_seq = C.decode(C.encode(msg, seq=5), S.SonarFrame).header
    assert (only_seq.stamp_ns, only_seq.seq) == (before.stamp_ns, 5)
    # the generic walk (a strided image) stamps the same way
    wide = np.zeros((msg.n_ranges, 2 * msg.n_beams), dtype=msg.image.dtype)
    strided = msg.model_copy(update={"image": wide[:, ::2]})
    assert C.decode(C.encode(strided, stamp_ns=9), S.SonarFrame).header.stamp_ns == 9
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError):
            C.encode(msg, stamp_ns=bad)
        with pytest.raises(ValueError):
            C.encode(msg, seq=bad)
