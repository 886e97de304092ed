"""The codec's compiled per-class path against its reference path (pydantic ``model_validate``).

The compiled decoder may only accept what pydantic accepts, and must build the same model when it does;
whatever it does not accept goes to the reference path. These tests feed both paths the same valid and
mutated payloads and compare, and check that the compiled path is really the one that runs.
"""

from __future__ import annotations

import copy
import math
import threading
import zlib

import msgpack
import numpy as np
import pytest

import schemas as S
from schemas import codec as C
from schemas.registry import MESSAGES
from tests.strategies import examples

ALL = sorted(MESSAGES.values(), key=lambda c: c.SCHEMA)


def same(a, b) -> bool:
    """Deep equality of two decoded values: models by class, fields and fields_set; arrays exactly."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            type(a) is type(b)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
            and a.flags.writeable == b.flags.writeable
        )
    if isinstance(a, S.Message) or hasattr(a, "model_fields_set"):
        return (
            type(a) is type(b)
            and a.model_fields_set == b.model_fields_set
            and a.__pydantic_extra__ == b.__pydantic_extra__
            and a.__pydantic_private__ == b.__pydantic_private__
            and same(a.__dict__, b.__dict__)
        )
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return type(b) is list and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return type(a) is type(b) and a == b


def paths(cls, payload):
    """(compiled result or None, reference result or the DecodeError) for one payload."""
    body, buf, start, size = C._split(payload)
    C._check_header(body, cls, None)
    try:
        fast = C._codec_of(cls).decode(body, buf, start, size)
    except Exception:
        fast = None
    try:
        ref = C._decode_reference(body, buf, start, cls, None)
    except S.DecodeError as exc:
        ref = exc
    return fast, ref


def reframe(body, blob: bytes) -> bytes:
    """A payload from a (mutated) body map and the original array section."""
    out = C._Blob()
    out.parts, out.size = [blob], len(blob)
    return C._frame(msgpack.packb(body, use_bin_type=True), out)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_every_message_class_is_compiled(cls):
    codec = C._codec_of(cls)
    assert codec is not None, f"{cls.__name__} would always take the slow reference path"
    assert "def decode" in codec.source and "def encode" in codec.source


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_valid_messages_take_the_compiled_path_and_agree(cls, monkeypatch):
    payloads = [C.encode(m) for m in examples(cls, 12)]
    refs = [C._decode_reference(*C._split(p)[:3], cls, None) for p in payloads]

    def no_reference(*args, **kwargs):
        raise AssertionError("a valid payload went to the reference path")

    monkeypatch.setattr(C, "_decode_reference", no_reference)
    for p, ref in zip(payloads, refs, strict=True):
        back = C.decode(p, cls, "flsight/t/x")
        assert same(back, ref)


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_compiled_encode_matches_the_generic_walk(cls):
    for m in examples(cls, 6):
        body_f, buf_f, start_f, _ = C._split(C.encode(m))
        body_g, buf_g, start_g, _ = C._split(C.encode_tree(m))
        assert body_f == body_g
        assert bytes(buf_f[start_f:]) == bytes(buf_g[start_g:])


# values a mutation writes in place of one leaf of the body tree
POOL = [
    0,
    1,
    -1,
    7,
    2**31,
    2**63,
    2**64 - 1,
    -(2**63),
    0.0,
    -0.0,
    0.5,
    -2.5,
    1500.0,
    1e300,
    -1e300,
    float("nan"),
    float("inf"),
    float("-inf"),
    True,
    False,
    None,
    "",
    "x",
    "log_db",
    "linear",
    "confirmed",
    "SEARCH",
    "flsight.sonar.SonarFrame",
    "<f8",
    "|u1",
    "<i4",
    "<f4",
    b"\x00",
    [],
    [3],
    [0, 3],
    [2, 2],
    {},
    {"$nd": ["<f8", [3], 0]},
    {"a": 1},
]


def leaves(tree, path=()):
    """Every (path, value) of a body tree, containers included."""
    yield path, tree
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from leaves(v, (*path, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from leaves(v, (*path, i))


# the header, its schema name and its version: decode checks them first, for both paths alike
PROTECTED = {(0,), (0, C._H_SCHEMA), (0, C._H_VERSION)}


def mutate(body, rng):
    """A deep copy of ``body`` (layout 2) with one value replaced, one value or key deleted, or one added."""
    out = copy.deepcopy(body)
    spots = [p for p, _ in leaves(out) if p and p not in PROTECTED]
    path = spots[int(rng.integers(len(spots)))]
    parent = out
    for k in path[:-1]:
        parent = parent[k]
    kind = rng.random()
    if kind < 0.8:
        parent[path[-1]] = copy.deepcopy(POOL[int(rng.integers(len(POOL)))])
    elif kind < 0.9:
        del parent[path[-1]]  # from a list: every later value moves one position forward
    elif isinstance(parent, dict):
        parent["extra_" + str(path[-1])] = 1
    else:
        parent.append(copy.deepcopy(POOL[int(rng.integers(len(POOL)))]))
    return out


MUTATIONS = 1500


@pytest.mark.parametrize("cls", ALL, ids=lambda c: c.SCHEMA)
def test_mutated_bodies_compiled_never_accepts_what_pydantic_rejects(cls):
    rng = np.random.default_rng(zlib.crc32(cls.SCHEMA.encode()))
    originals = []
    for m in examples(cls, 6):
        body, buf, start, _ = C._split(C.encode(m))
        originals.append((body, bytes(buf[start:])))
    accepted_fast = accepted_ref = 0
    for i in range(MUTATIONS):
        body, blob = originals[i % len(originals)]
        payload = reframe(mutate(body, rng), blob)
        fast, ref = paths(cls, payload)
        if fast is not None:
            accepted_fast += 1
            assert not isinstance(ref, S.DecodeError), f"compiled accepted what pydantic rejects: {ref}"
            assert same(fast, ref)
        if not isinstance(ref, S.DecodeError):
            accepted_ref += 1
        try:  # and decode() itself agrees with the reference path
            back = C.decode(payload, cls, "flsight/t/m")
        except S.DecodeError as exc:
            assert isinstance(ref, S.DecodeError) and (exc.reason, exc.field) == (ref.reason, ref.field)
        else:
            assert same(back, ref)
    # the mutations must exercise both outcomes, or the test proves nothing
    print(f"{cls.__name__}: compiled accepted {accepted_fast}, pydantic {accepted_ref} of {MUTATIONS}")
    assert accepted_fast > 0 and accepted_ref < MUTATIONS


def _frame_tree(**changes):
    """The layout-2 body of a valid SonarFrame with some values changed, and its array section."""
    msg = examples(S.SonarFrame, 1)[0]
    body, buf, start, _ = C._split(C.encode(msg))
    order = C.field_order(S.SonarFrame)
    for name, value in changes.items():
        body[order.index(name)] = value
    return body, bytes(buf[start:])


def test_int_where_float_is_declared_is_converted_as_pydantic_does():
    body, blob = _frame_tree(range_min_m=0, range_max_m=12)
    fast, ref = paths(S.SonarFrame, reframe(body, blob))
    assert fast is None and type(ref.range_max_m) is float and ref.range_max_m == 12.0
    assert same(C.decode(reframe(body, blob), S.SonarFrame), ref)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_scalars_are_rejected_by_both_paths(bad):
    body, blob = _frame_tree(tilt_rad=bad)
    fast, ref = paths(S.SonarFrame, reframe(body, blob))
    assert fast is None and isinstance(ref, S.DecodeError) and ref.reason == "not_finite"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_array_elements_are_rejected_by_both_paths(bad):
    msg = examples(S.NavState, 1)[0]
    pos = msg.position_ned_m.copy()
    pos[1] = bad
    fast, ref = paths(S.NavState, C.encode(msg.model_copy(update={"position_ned_m": pos})))
    assert fast is None and isinstance(ref, S.DecodeError)
    assert (ref.reason, ref.field) == ("not_finite", "position_ned_m")


def test_huge_finite_array_values_fall_back_and_are_accepted():
    # the compiled finiteness test (a sum of squares) overflows here: the reference path must accept it
    msg = examples(S.NavState, 1)[0].model_copy(update={"position_ned_m": np.array([1e200, -1e300, 3.0])})
    fast, ref = paths(S.NavState, C.encode(msg))
    assert fast is None and not isinstance(ref, S.DecodeError)
    assert np.array_equal(C.decode(C.encode(msg), S.NavState).position_ned_m, [1e200, -1e300, 3.0])


def test_strided_and_big_endian_arrays_encode_through_the_generic_path():
    msg = max(examples(S.SonarFrame, 8), key=lambda m: min(m.image.shape))
    wide = np.zeros((msg.n_ranges, 2 * msg.n_beams), dtype=msg.image.dtype)
    wide[:, ::2] = msg.image
    strided = msg.model_copy(update={"image": wide[:, ::2]})
    assert not strided.image.flags.c_contiguous
    back = C.decode(C.encode(strided), S.SonarFrame)
    assert np.array_equal(back.image, msg.image)
    swapped = msg.model_copy(update={"azimuths_rad": msg.azimuths_rad.astype(">f8")})
    back = C.decode(C.encode(swapped), S.SonarFrame)
    assert back.azimuths_rad.dtype == np.dtype("<f8") and np.array_equal(back.azimuths_rad, msg.azimuths_rad)


def test_model_construct_with_numpy_scalars_still_encodes():
    msg = examples(S.Altitude, 1)[0]
    raw = S.Altitude.model_construct(
        header=msg.header, altitude_m=np.float64(3.5), sensor="dvl", sigma_m=np.float32(0.25)
    )
    back = C.decode(C.encode(raw), S.Altitude)
    assert back.altitude_m == 3.5 and back.sigma_m == 0.25 and type(back.sigma_m) is float


def test_a_failing_model_validator_goes_to_the_reference_error():
    body, blob = _frame_tree(range_min_m=20.0, range_max_m=10.0)
    fast, ref = paths(S.SonarFrame, reframe(body, blob))
    assert fast is None and isinstance(ref, S.DecodeError) and "range_max_m" in ref.detail


def test_encode_from_many_threads_at_once():
    frames = examples(S.SonarFrame, 8)
    want = [C.encode_tree(m) for m in frames]
    errors: list[str] = []

    def work(k: int) -> None:
        for i in range(300):
            j = (i + k) % len(frames)
            p = C.encode(frames[j])
            if C._split(p)[0] != C._split(want[j])[0] or not same(
                C.decode(p, S.SonarFrame), C.decode(want[j], S.SonarFrame)
            ):
                errors.append(f"thread {k} frame {j}")

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors


def test_a_class_the_compiler_does_not_know_uses_the_reference_path():
    from typing import Literal

    from pydantic import Field, field_validator

    class Odd(S.Message):
        SCHEMA = "flsight.test.Odd"
        level: Literal[1, 2] = Field(description="an int literal: not a type the compiler knows")
        name: str = Field(description="upper-cased by a field validator")
        child: Odd | None = Field(None, description="a model that refers to itself")

        @field_validator("name")
        @classmethod
        def _upper(cls, v: str) -> str:
            return v.upper()

    assert C._codec_of(Odd) is None
    msg = Odd.build(5, level=2, name="ab", child=Odd.build(6, level=1, name="c"))
    back = C.decode(C.encode(msg), Odd)
    assert back.level == 2 and back.name == "AB" and back.header.stamp_ns == 5 and back.child.level == 1
    with pytest.raises(S.DecodeError) as e:
        C.decode(C.encode(msg.model_copy(update={"level": 3})), Odd)
    assert e.value.field == "level"


def _wide_frame(n_beams: int = 32) -> S.SonarFrame:
    rng = np.random.default_rng(5)
    return S.SonarFrame.build(
        10,
        image=rng.integers(0, 256, (20, n_beams), dtype=np.uint8),
        scale="linear",
        azimuths_rad=np.linspace(-0.5, 0.5, n_beams),
        range_min_m=1.0,
        range_max_m=5.0,
        sound_speed_mps=1500.0,
        frequency_hz=1e6,
        tx_beamwidth_rad=0.2,
        rx_beamwidth_rad=0.01,
    )


@pytest.mark.parametrize("n_beams", [16, 32, 512])
def test_an_azimuth_table_seen_before_is_no_pass_for_a_changed_one(n_beams, monkeypatch):
    # the compiled decoder skips the finiteness test, and SonarFrame's validator the increasing test, for a
    # table equal to one that passed them: a table differing in one value must still be tested
    good = _wide_frame(n_beams)
    for _ in range(2):  # the second decode meets the remembered table
        fast, ref = paths(S.SonarFrame, C.encode(good))
        assert fast is not None and same(fast, ref)
    for bad_value, reason in ((np.nan, "not_finite"), (np.inf, "not_finite"), (good.azimuths_rad[3], None)):
        az = good.azimuths_rad.copy()
        az[4] = bad_value  # NaN, inf, or equal to its neighbour: not increasing
        bad = C.encode(good.model_copy(update={"azimuths_rad": az}))
        fast, ref = paths(S.SonarFrame, bad)
        assert fast is None and isinstance(ref, S.DecodeError)
        assert ref.reason == reason or "increase" in ref.detail
        with pytest.raises(S.DecodeError):
            C.decode(bad, S.SonarFrame)
    assert C.decode(C.encode(good), S.SonarFrame).n_beams == n_beams


@pytest.mark.parametrize("kind", [bytes, bytearray])
def test_a_float_array_seen_before_is_no_pass_for_a_changed_one(kind):
    # the compiled decoder remembers the last 1-D float array (16 to 512 values) of each field that passed
    # its finiteness test; any other bytes in that field are tested again
    n = 20
    line = S.ScanLine.build(
        3,
        ping_seq=1,
        beams=np.arange(n, dtype=np.int32),
        rows=np.linspace(10.0, 30.0, n),
        points_ned_m=np.zeros((n, 3)),
        points_body_m=np.ones((n, 3)),
        heights_m=np.linspace(0.0, 0.5, n),
        detection_possible=True,
    )
    for _ in range(2):
        fast, ref = paths(S.ScanLine, kind(C.encode(line)))
        assert fast is not None and same(fast, ref)
    for bad_value in (np.nan, np.inf, -np.inf):
        heights = line.heights_m.copy()
        heights[7] = bad_value
        bad = kind(C.encode(line.model_copy(update={"heights_m": heights})))
        fast, ref = paths(S.ScanLine, bad)
        assert fast is None and isinstance(ref, S.DecodeError)
        assert (ref.reason, ref.field) == ("not_finite", "heights_m")
        with pytest.raises(S.DecodeError):
            C.decode(bad, S.ScanLine)
