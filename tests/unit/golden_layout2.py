"""Golden layout-2 payloads: one fully populated message of every registered schema, and its bytes.

``golden_messages()`` builds, from literals, one instance of every class in
:data:`schemas.registry.MESSAGES`: every field set (optional ones included), none at its default, the
values of one model's fields distinct from each other (so that two swapped fields change the bytes),
arrays of distinct values in their declared dtypes and shapes (some of a length that needs padding, a
``u2`` image and ``i4`` arrays so that byte order shows, NaN where a field allows it).

What ``schemas.codec.encode`` made of them is committed under ``tests/unit/golden/`` as
``<schema>.v<version>.msgpack.hex``: the payload in hex, 32 bytes a line, so that a diff points at the
bytes that changed (``xxd -r -p FILE`` gives the binary payload back). ``test_codec_golden.py`` checks
today's codec against them; it never writes them. To (re)write them deliberately, after a change to the
wire format or to a message (then bump the schema's ``VERSION`` if old payloads no longer decode)::

    .venv/bin/python -m tests.unit.golden_layout2            # which files differ (exit 1 if any)
    .venv/bin/python -m tests.unit.golden_layout2 --write    # rewrite them

:func:`body_nodes` walks a layout-2 body as a client in another language would: from plain ``msgpack``
values and the classes' field order (:func:`schemas.fields.field_order`), without ``schemas.codec``.
"""

from __future__ import annotations

import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, PlainValidator

import schemas as S
from schemas.base import _ArraySpec
from schemas.codec import encode
from schemas.fields import field_order
from schemas.registry import MESSAGES

GOLDEN_DIR = Path(__file__).with_name("golden")
_LINE = 32  # payload bytes per line of a golden file

NAN = float("nan")


def golden_messages() -> dict[type[S.Message], S.Message]:
    """One fully populated message of every registered class (the same bytes every time)."""
    stamp = 1_700_000_000_000_000_000
    made: list[S.Message] = []

    def build(cls: type[S.Message], k: int, **fields: Any) -> None:
        # stamp and seq differ from each other and from every other message's
        made.append(
            cls.build(
                stamp + k * 1_000_003_001, seq=100 + k, source=f"golden/{cls.__name__.lower()}", **fields
            )
        )

    build(
        S.SonarFrame,
        1,
        image=(np.arange(15, dtype="<u2").reshape(3, 5) * 257 + 3),  # 30 bytes: padded to 32
        scale="log_db",
        db_range=80.0,
        azimuths_rad=np.array([-0.3, -0.15, 0.02, 0.17, 0.31]),
        range_min_m=1.25,
        range_max_m=30.5,
        sound_speed_mps=1487.5,
        frequency_hz=1.2e6,
        tx_beamwidth_rad=0.3491,
        rx_beamwidth_rad=0.0052,
        tilt_rad=0.2618,
        near_field_corrupt_rows=50,
        device="aris3000",
    )
    build(
        S.DvlVelocity,
        2,
        velocity_mps=np.array([0.51, -0.07, 0.013]),
        velocity_frame="instrument",
        velocity_covariance=np.array([[1e-4, 2e-6, 3e-6], [4e-6, 1.1e-4, 5e-6], [6e-6, 7e-6, 2.5e-4]]),
        bottom_lock=True,
        num_good_beams=3,
        beam_ranges_m=np.array([12.5, 12.75, NAN, 13.0]),  # a beam without lock: NaN is allowed here
        beam_unit_vectors=np.array(
            [[0.35, 0.03, 0.94], [-0.04, 0.36, 0.93], [-0.34, 0.01, 0.92], [0.02, -0.33, 0.91]]
        ),
        sound_speed_mps=1491.25,
        roll_rad=0.021,
        pitch_rad=-0.034,
        yaw_rad=2.718,
    )
    build(
        S.Attitude,
        3,
        roll_rad=0.05,
        pitch_rad=-0.12,
        yaw_rad=1.75,
        rates_body_radps=np.array([0.011, -0.022, 0.033]),
        sigma_rad=np.array([0.001, 0.002, 0.004]),
    )
    build(S.Altitude, 4, altitude_m=7.25, sensor="dvl", sigma_m=0.05)
    build(S.Depth, 5, depth_m=42.5, sigma_m=0.02)
    build(S.PositionFix, 21, latitude_deg=43.6123, longitude_deg=-7.25, horizontal_sigma_m=2.5, sensor="usbl")
    build(
        S.GroundVelocity,
        22,
        velocity_mps=np.array([1.25, -0.125, 0.0625]),
        velocity_frame="earth",
        velocity_covariance=np.arange(9, dtype="f8").reshape(3, 3) * 0.001 + 0.0001,
        sensor="ins",
    )
    build(
        S.NavState,
        6,
        ping_seq=4242,
        valid=False,
        invalid_reason="no DVL sample within 0.5 s",
        extrapolated=True,
        position_ned_m=np.array([100.5, -20.25, 30.75]),
        position_covariance=np.array([[0.5, 0.01, 0.02], [0.03, 0.6, 0.04], [0.05, 0.06, 0.7]]),
        roll_rad=0.015,
        pitch_rad=-0.025,
        yaw_rad=-1.2,
        omega_body_radps=np.array([0.001, -0.003, 0.007]),
        rates_source="differentiated",
        velocity_body_mps=np.array([1.2, 0.05, -0.01]),
        velocity_valid=True,
        velocity_covariance=np.array([[0.0025, 1e-5, 2e-5], [3e-5, 0.0036, 4e-5], [5e-5, 6e-5, 0.0049]]),
        altitude_m=6.5,
        altitude_source="altimeter",
        depth_m=35.25,
        bottom_lock=False,
        distance_travelled_m=1234.5,
        origin_lat_deg=43.2951,
        origin_lon_deg=5.3739,
        lat_deg=43.2960,
        lon_deg=5.3736,
        coast_sigma_m=0.875,
        altitude_sigma_m=0.0625,
        seafloor_depth_m=41.75,
        seafloor_gradient=np.array([0.04, -0.02]),
        seafloor_sigma_m=0.03125,
    )
    build(
        S.Detections,
        7,
        ping_seq=77,
        detections=[
            S.Detection(
                detection_id=3,
                row=120.5,
                col=40.25,
                range_m=12.3,
                azimuth_rad=-0.11,
                fan_xy_m=np.array([-1.35, 12.2]),
                area_m2=0.42,
                contrast=0.87,
            ),
            S.Detection(
                detection_id=4,
                row=210.75,
                col=80.5,
                range_m=21.7,
                azimuth_rad=0.09,
                fan_xy_m=np.array([1.95, 21.6]),
                area_m2=0.66,
                contrast=1.23,
            ),
        ],
    )
    build(
        S.Flows,
        8,
        ping_seq=78,
        flows=[
            S.FlowVector(
                detection_id=5,
                origin_fan_m=np.array([-1.25, 11.5]),
                theoretical_fan_m=np.array([0.02, -0.35]),
                observed_fan_m=np.array([0.03, -0.31]),
                difference_px=2.5,
            ),
            S.FlowVector(
                detection_id=6,
                origin_fan_m=np.array([2.75, 19.5]),
                theoretical_fan_m=np.array([-0.04, -0.45]),
                observed_fan_m=np.array([-0.06, -0.41]),
                difference_px=3.25,
            ),
        ],
    )
    build(
        S.Tracks,
        9,
        ping_seq=79,
        tracks=[
            S.Track(
                track_id=11,
                status="confirmed",
                model="nav_aided",
                range_m=14.5,
                azimuth_rad=-0.07,
                covariance=np.array([[0.01, 0.002], [0.003, 0.0004]]),
                position_ned_m=np.array([110.5, -18.25, 33.0]),
                hits=17,
                misses=2,
                nav_degraded=True,
            ),
            S.Track(
                track_id=12,
                status="lost",
                model="constant_velocity",
                range_m=25.75,
                azimuth_rad=0.21,
                covariance=np.array([[0.05, 0.006], [0.007, 0.0008]]),
                position_ned_m=np.array([121.5, -9.75, 34.5]),
                hits=4,
                misses=6,
                nav_degraded=True,
            ),
        ],
    )
    build(
        S.Alert,
        10,
        track_id=11,
        time_to_corridor_s=12.5,
        position_ned_m=np.array([112.25, -17.5, 32.75]),
        severity="warning",
        time_to_closest_approach_s=14.75,
        closest_approach_m=3.125,
    )
    build(
        S.ScanLine,
        11,
        ping_seq=80,
        beams=np.array([5, 260, 511], dtype="<i4"),  # 12 bytes: padded to 16
        rows=np.array([300.25, 310.5, 295.75]),
        points_ned_m=np.array([[101.0, -21.5, 38.25], [101.5, -20.0, 38.5], [102.0, -18.5, 38.75]]),
        points_body_m=np.array([[8.5, -1.25, 7.5], [9.0, 0.25, 7.75], [9.5, 1.75, 8.0]]),
        heights_m=np.array([0.35, 0.55, 0.45]),
        detection_possible=True,
        heights_sigma_m=np.array([0.0125, 0.03125, 0.0625]),
    )
    build(
        S.MapSummary,
        12,
        points=123_456,
        cells=789,
        frames=321,
        rejected_frames=4,
        cell_size_m=0.25,
        extent_ned_m=np.array([-10.5, 90.25, -40.75, 60.5]),
        max_height_m=1.75,
    )
    build(
        S.InspectionTrigger,
        13,
        trigger_id="trg-0007",
        object_id="obj-0042",
        position_ned_m=np.array([105.5, -19.25, 39.5]),
        position_sigma_m=0.35,
        footprint_m=np.array([1.5, 2.25]),
        height_m=0.85,
        height_sigma_m=0.12,
        support_scanlines=6,
        revision=2,
    )
    build(
        S.TriggerState, 14, state="INSPECT", previous="APPROACH", trigger_id="trg-0007", reason="at standoff"
    )
    build(S.TriggerStatus, 15, trigger_id="trg-0008", status="active", acknowledged=True, operator="op-alice")
    build(
        S.MissionCommand,
        16,
        command="goto",
        trigger_id="trg-0009",
        waypoint_ned_m=np.array([95.5, -25.0, 36.0]),
        altitude_m=4.5,
        timeout_s=120.0,
        survey_line=3,
        extent_m=np.array([2.5, 1.75]),
        object_height_m=0.65,
    )
    build(S.OperatorCommand, 17, action="veto", trigger_id="trg-0010", operator="op-bob")
    build(
        S.Health,
        18,
        service="navigation",
        pid=4321,
        uptime_s=3600.5,
        restarts=2,
        messages_in={"flsight/auv1/nav/dvl": 36_000, "flsight/auv1/sonar/frame": 54_000},
        messages_out={"flsight/auv1/nav/state": 53_990},
        rejected={"wrong_type": 1, "not_finite": 2},
        rejected_total=3,
        handler_errors=1,
        shed={"flsight/auv1/sonar/frame": 10},
        queue_depths={"nav": 5, "sonar": 7},
        last_error="DecodeError: not_finite",
        last_input_stamp_ns={"flsight/auv1/nav/dvl": 1_700_003_600_000_000_000},
        last_input_seq={"flsight/auv1/nav/dvl": 35_999},
        state="stopping",
        stats={"prediction_rms_m": 0.125, "rate_hz": 14.75},
    )
    build(
        S.MapPoints,
        19,
        region_ned_m=np.array([90.0, 110.5, -30.0, -10.5]),
        points_ned_m=np.array([[95.25, -21.5, 38.0], [96.75, -20.25, 37.5]]),
        heights_m=np.array([0.65, 0.15]),
    )
    build(
        S.MapGrid,
        20,
        cell_size_m=0.5,
        extent_ned_m=np.array([80.0, 81.5, -31.0, -29.5]),
        heights_m=np.array([[0.25, NAN, 0.75], [1.0, 1.25, 1.5], [1.75, 2.0, 2.25]], dtype="<f4"),  # 36 B
        counts=np.array([[1, 0, 3], [4, 5, 6], [7, 8, 9]], dtype="<i4"),
    )
    out = {type(m): m for m in made}
    assert len(out) == len(made), "a class built twice"
    return out


# ------------------------------------------------------------------------------------------ files


def golden_path(cls: type[S.Message]) -> Path:
    return GOLDEN_DIR / f"{cls.SCHEMA}.v{cls.VERSION}.msgpack.hex"


def to_hex(payload: bytes) -> str:
    return "".join(payload[i : i + _LINE].hex() + "\n" for i in range(0, len(payload), _LINE))


def read_golden(cls: type[S.Message]) -> bytes:
    return bytes.fromhex(golden_path(cls).read_text())


def _stale() -> dict[type[S.Message], str]:
    """Every class whose golden file is missing or differs from what today's encoder writes."""
    out = {}
    for cls, msg in golden_messages().items():
        path = golden_path(cls)
        if not path.exists():
            out[cls] = "missing"
        elif path.read_text() != to_hex(encode(msg)):
            out[cls] = "differs"
    return out


def write_golden() -> list[Path]:
    """(Re)write the golden file of every message (only the ones that changed); returns those written."""
    GOLDEN_DIR.mkdir(exist_ok=True)
    messages = golden_messages()
    written = []
    for cls in _stale():
        golden_path(cls).write_text(to_hex(encode(messages[cls])))
        written.append(golden_path(cls))
    return written


def main(argv: list[str]) -> int:
    if argv == ["--write"]:
        for path in write_golden():
            print(f"wrote {path}")
        return 0
    if argv:
        print(__doc__)
        return 2
    stale = _stale()
    for cls, what in stale.items():
        print(f"{what}: {golden_path(cls)}")
    unknown = set(MESSAGES.values()) - set(golden_messages())
    for cls in unknown:
        print(f"no golden message: {cls.__name__} (add it to golden_messages())")
    return 1 if stale or unknown else 0


# ------------------------------------------------------------------------------------------ walk


class Node(NamedTuple):
    """One value of a layout-2 body, with what its class declares for it.

    ``where``: the indices (and dict keys) that reach it in the body; ``field``: its name as a
    DecodeError's ``field`` (and pydantic's ``loc``) gives it, e.g. ``"detections.1.fan_xy_m"``;
    ``kind``: ``array``, ``model``, ``list``, ``dict``, ``none`` (an absent optional value), ``literal``
    or the scalar type's name (``float``, ``int``, ``str``, ``bool``); ``spec``: an array's
    :class:`~schemas.base._ArraySpec`, a model's class, a literal's values.
    """

    where: tuple[Any, ...]
    field: str
    kind: str
    spec: Any
    value: Any


def body_nodes(cls: type[BaseModel], body: list[Any]) -> Iterator[Node]:
    """Every value of the layout-2 body of a (valid) ``cls``, depth first, by the classes' field order."""
    yield from _model_nodes(cls, body, (), ())


def _model_nodes(cls: type[BaseModel], values: list[Any], where: tuple, field: tuple) -> Iterator[Node]:
    names = field_order(cls)
    assert len(values) <= len(names), f"{cls.__name__}: {len(values)} values for {len(names)} fields"
    for i, (wire, fi, value) in enumerate(zip(names, cls.model_fields.values(), values, strict=False)):
        yield from _nodes(fi.annotation, list(fi.metadata), value, (*where, i), (*field, wire))


def _nodes(tp: Any, metadata: list[Any], value: Any, where: tuple, field: tuple) -> Iterator[Node]:
    while typing.get_origin(tp) is typing.Annotated:
        metadata, tp = [*metadata, *tp.__metadata__], tp.__origin__
    name = ".".join(str(f) for f in field)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            yield Node(where, name, "none", None, value)
            return
        (inner,) = [a for a in args if a is not type(None)]
        yield from _nodes(inner, metadata, value, where, field)
    elif tp is np.ndarray:
        (spec,) = [
            m.func for m in metadata if isinstance(m, PlainValidator) and isinstance(m.func, _ArraySpec)
        ]
        yield Node(where, name, "array", spec, value)
    elif isinstance(tp, type) and issubclass(tp, BaseModel):
        yield Node(where, name, "model", tp, value)
        yield from _model_nodes(tp, value, where, field)
    elif origin is list:
        yield Node(where, name, "list", args[0], value)
        for i, v in enumerate(value):
            yield from _nodes(args[0], [], v, (*where, i), (*field, i))
    elif origin is dict:
        yield Node(where, name, "dict", args[1], value)
        for k, v in value.items():
            yield from _nodes(args[1], [], v, (*where, k), (*field, k))
    elif origin is typing.Literal:
        yield Node(where, name, "literal", args, value)
    else:
        yield Node(where, name, tp.__name__, metadata, value)


def value_at(message: BaseModel, field: str) -> Any:
    """The value of a message at a dotted field path of :class:`Node` (list indices as numbers)."""
    value: Any = message
    for part in field.split("."):
        if isinstance(value, list):
            value = value[int(part)]
        elif isinstance(value, dict):
            value = value[part]
        else:
            name = next(n for n, fi in type(value).model_fields.items() if (fi.alias or n) == part)
            value = getattr(value, name)
    return value


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))


def assert_fields_equal(old: S.Message, new: S.Message, *, but: tuple[str, ...] = ()) -> None:
    """Every field of ``old`` equals ``new``'s (arrays element for element), but the fields ``but``: what
    a legacy payload's decode is checked with against today's golden message (fields added since)."""
    for name in type(new).model_fields:
        if name in but:
            continue
        a, b = getattr(old, name), getattr(new, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            assert a == b, name
