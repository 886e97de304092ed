"""The codec: round trip of every schema, and malformed payloads rejected with one typed error."""

from __future__ import annotations

import math
import zlib

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import schemas as S
from schemas.codec import decode, decode_any, encode, encode_tree, encoding_of, field_order, parse_encoding
from schemas.registry import MESSAGES
from tests.strategies import STRATEGIES, examples

ALL = sorted(MESSAGES.values(), key=lambda c: c.SCHEMA)


def same(a, b) -> bool:
    """Deep equality of two plain trees, arrays compared with NaN == NaN."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return type(a) is type(b) and a == b


def tree(m):
    return {
        k: tree(v)
        if hasattr(v, "__dict__") and not isinstance(v, np.ndarray)
        else [tree(x) for x in v]
        if isinstance(v, list)
        else v
        for k, v in m.__dict__.items()
    }


def test_every_message_has_a_strategy():
    assert set(STRATEGIES) == set(MESSAGES.values())


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_round_trip(cls):
    @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(STRATEGIES[cls])
    def check(msg):
        back = decode(encode(msg), cls, "flsight/t/x")
        assert same(tree(back), tree(msg))
        assert back.header.schema_name == cls.SCHEMA and back.header.version == cls.VERSION

    check()


def _owner(arr: np.ndarray) -> object:
    """The object at the end of an array's ``.base`` chain (a memoryview counts as what it views)."""
    base = arr.base
    while isinstance(base, np.ndarray):
        base = base.base
    return base.obj if isinstance(base, memoryview) else base


@pytest.mark.parametrize("kind", [bytes, bytearray, memoryview])
def test_arrays_are_views_into_the_payload(kind):
    frame = examples(S.SonarFrame, 1)[0]
    payload = kind(encode(frame))
    back = decode(payload, S.SonarFrame)
    for arr in (back.image, back.azimuths_rad):
        assert not arr.flags.owndata and not arr.flags.writeable
        assert np.shares_memory(arr, np.frombuffer(payload, dtype=np.uint8))
        owner = _owner(arr)
        assert owner is payload or (kind is memoryview and owner is payload.obj)


def test_payload_is_plain_msgpack():
    frame = examples(S.SonarFrame, 1)[0]
    n_body, body, _pad, blob = msgpack.unpackb(encode(frame), raw=False)
    dtype, shape, offset = body[field_order(S.SonarFrame).index("image")]
    img = np.frombuffer(blob, dtype=dtype, count=math.prod(shape), offset=offset).reshape(shape)
    assert np.array_equal(img, frame.image)
    assert dict(zip(field_order(S.Header), body[0], strict=True))["schema"] == "flsight.sonar.SonarFrame"


def test_encoding_names_schema_and_version():
    assert encoding_of(S.NavState) == "application/msgpack;flsight.nav.NavState/1"
    assert parse_encoding(encoding_of(S.NavState)) == ("flsight.nav.NavState", 1)
    assert parse_encoding("text/plain") is None


def _valid_tree(cls):
    msg = examples(cls, 1)[0]
    t = tree(msg)
    t["header"]["schema"] = t["header"].pop("schema_name")
    return t


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_semantic_errors_name_the_field(cls):
    t = _valid_tree(cls)
    newer = {**t, "header": {**t["header"], "version": cls.VERSION + 1}}
    with pytest.raises(S.DecodeError) as e:
        decode(encode_tree(newer), cls, "flsight/auv1/k")
    assert (
        e.value.reason == "newer_version"
        and e.value.field == "header.version"
        and e.value.key == "flsight/auv1/k"
    )
    other = next(c for c in ALL if c is not cls)
    with pytest.raises(S.DecodeError) as e:
        decode(encode(examples(other, 1)[0]), cls, "flsight/auv1/k")
    assert e.value.reason == "wrong_schema" and cls.SCHEMA in str(e.value)
    # a NaN in the first finite float field, wherever it is
    floats = [k for k, v in t.items() if isinstance(v, float) and k != "header"]
    if floats:
        bad = {**t, floats[0]: float("nan")}
        with pytest.raises(S.DecodeError) as e:
            decode(encode_tree(bad), cls)
        assert e.value.reason == "not_finite" and e.value.field == floats[0]
    arrays = [k for k, v in t.items() if isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.size]
    for k in arrays:
        arr = t[k].copy()
        arr.flat[0] = np.inf
        try:
            decode(encode_tree({**t, k: arr}), cls)
        except S.DecodeError as exc:
            assert exc.reason == "not_finite" and exc.field == k
        else:  # only fields that declare NaN allowed (DVL beam ranges) may pass
            assert k == "beam_ranges_m"
        wrong = {**t, k: np.zeros(t[k].shape + (2,))}
        with pytest.raises(S.DecodeError) as e:
            decode(encode_tree(wrong), cls)
        assert e.value.reason == "wrong_shape" and e.value.field == k


MUTATIONS_PER_DECODER = 10_000


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_malformed_payloads_only_raise_decode_error(cls):
    rng = np.random.default_rng(zlib.crc32(cls.SCHEMA.encode()))
    originals = [encode(m) for m in examples(cls, 8)]
    rejected = outcomes = 0
    for i in range(MUTATIONS_PER_DECODER):
        p = bytearray(originals[i % len(originals)])
        kind = i % 5
        if kind == 0:  # truncation anywhere: must always be rejected
            p = p[: int(rng.integers(0, len(p)))]
        elif kind == 1:  # flip 1-4 bytes
            for _ in range(int(rng.integers(1, 5))):
                p[int(rng.integers(0, len(p)))] ^= int(rng.integers(1, 256))
        elif kind == 2:  # trailing garbage: must always be rejected
            p += rng.bytes(int(rng.integers(1, 16)))
        elif kind == 3:  # random bytes
            p = bytearray(rng.bytes(int(rng.integers(0, 64))))
        else:  # overwrite a run in the body
            at = int(rng.integers(0, max(1, len(p) - 8)))
            p[at : at + 8] = rng.bytes(8)
        try:
            decode(bytes(p), cls, "flsight/auv1/fuzz")
        except S.DecodeError as exc:
            rejected += 1
            assert exc.schema == cls.SCHEMA and exc.key == "flsight/auv1/fuzz" and exc.reason
        else:
            assert kind in (1, 4), f"mutation kind {kind} must always be rejected"
        outcomes += 1
    assert outcomes == MUTATIONS_PER_DECODER
    assert rejected >= 0.6 * MUTATIONS_PER_DECODER


@given(st.binary(max_size=200))
@settings(max_examples=300, deadline=None)
def test_decode_any_garbage(data):
    with pytest.raises(S.DecodeError):
        decode_any(data, "flsight/auv1/x")
