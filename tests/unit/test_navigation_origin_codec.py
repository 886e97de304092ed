"""NavState's trailing optional fields (the origin, then per-state lat/lon, coast σ, altitude σ and the
seafloor plane), added at the end of the model: payloads written before them still decode.

``tests/unit/golden_legacy/flsight.nav.NavState.v1.before-origin.msgpack.hex`` is the golden NavState
payload as committed before ``origin_lat_deg``/``origin_lon_deg`` existed (the bytes of
``tests/unit/golden/flsight.nav.NavState.v1.msgpack.hex`` at commit 4e68602), kept so that this stays
checked after the golden file was rewritten with the new fields. ``...before-plane.msgpack.hex`` is the
same file at commit 95b580f, with the origin and without the fields added after it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.nav import NavState
from tests.unit.golden_layout2 import assert_fields_equal, golden_messages

LEGACY = Path(__file__).with_name("golden_legacy") / "flsight.nav.NavState.v1.before-origin.msgpack.hex"
BEFORE_PLANE = Path(__file__).with_name("golden_legacy") / "flsight.nav.NavState.v1.before-plane.msgpack.hex"
AFTER_ORIGIN = (
    "lat_deg",
    "lon_deg",
    "coast_sigma_m",
    "altitude_sigma_m",
    "seafloor_depth_m",
    "seafloor_gradient",
    "seafloor_sigma_m",
)
KEY = "flsight/auv1/nav/state"


def test_a_navstate_written_before_the_origin_fields_decodes_with_no_origin():
    old = bytes.fromhex(LEGACY.read_text())
    m = decode(old, NavState, KEY)
    assert m.origin_lat_deg is None and m.origin_lon_deg is None
    # everything else is what the golden message says (the new golden only adds the two fields)
    new = golden_messages()[NavState]
    for name in NavState.model_fields:
        if name in ("origin_lat_deg", "origin_lon_deg", *AFTER_ORIGIN):
            continue
        a, b = getattr(m, name), getattr(new, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, name
    # and it is the new golden payload without its two trailing values: the header's version is the same
    assert m.header.version == new.header.version == NavState.VERSION == 1


def test_the_origin_round_trips_and_is_range_checked():
    new = golden_messages()[NavState]
    back = decode(encode(new), NavState, KEY)
    assert (back.origin_lat_deg, back.origin_lon_deg) == (43.2951, 5.3739)
    with pytest.raises(ValueError, match="origin_lat_deg"):
        NavState.model_validate({**dict(new), "origin_lat_deg": 91.0})


def _assert_fields_after_origin_default(m: NavState) -> None:
    assert (m.lat_deg, m.lon_deg, m.altitude_sigma_m) == (None, None, None)
    assert (m.seafloor_depth_m, m.seafloor_gradient, m.seafloor_sigma_m) == (None, None, None)
    assert m.coast_sigma_m == 0.0


def test_a_navstate_written_before_the_plane_fields_decodes_with_its_origin_and_their_defaults():
    m = decode(bytes.fromhex(BEFORE_PLANE.read_text()), NavState, KEY)
    assert (m.origin_lat_deg, m.origin_lon_deg) == (43.2951, 5.3739)
    _assert_fields_after_origin_default(m)
    _assert_fields_after_origin_default(decode(bytes.fromhex(LEGACY.read_text()), NavState, KEY))
    assert_fields_equal(m, golden_messages()[NavState], but=AFTER_ORIGIN)


def test_the_plane_fields_round_trip_and_are_range_checked():
    new = golden_messages()[NavState]
    back = decode(encode(new), NavState, KEY)
    assert (back.lat_deg, back.lon_deg, back.coast_sigma_m) == (43.2960, 5.3736, 0.875)
    assert (back.altitude_sigma_m, back.seafloor_depth_m, back.seafloor_sigma_m) == (0.0625, 41.75, 0.03125)
    np.testing.assert_array_equal(back.seafloor_gradient, [0.04, -0.02])
    for name, bad in (("coast_sigma_m", -0.1), ("altitude_sigma_m", -1.0), ("lat_deg", 90.5)):
        with pytest.raises(ValueError, match=name):
            NavState.model_validate({**dict(new), name: bad})
