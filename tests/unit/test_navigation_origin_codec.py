"""NavState's origin fields, added at the end of the model: payloads written before them still decode.

``tests/unit/golden_legacy/flsight.nav.NavState.v1.before-origin.msgpack.hex`` is the golden NavState
payload as committed before ``origin_lat_deg``/``origin_lon_deg`` existed (the bytes of
``tests/unit/golden/flsight.nav.NavState.v1.msgpack.hex`` at commit 4e68602), kept so that this stays
checked after the golden file was rewritten with the new fields.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.nav import NavState
from tests.unit.golden_layout2 import golden_messages

LEGACY = Path(__file__).with_name("golden_legacy") / "flsight.nav.NavState.v1.before-origin.msgpack.hex"
KEY = "flsight/auv1/nav/state"


def test_a_navstate_written_before_the_origin_fields_decodes_with_no_origin():
    old = bytes.fromhex(LEGACY.read_text())
    m = decode(old, NavState, KEY)
    assert m.origin_lat_deg is None and m.origin_lon_deg is None
    # everything else is what the golden message says (the new golden only adds the two fields)
    new = golden_messages()[NavState]
    for name in NavState.model_fields:
        if name in ("origin_lat_deg", "origin_lon_deg"):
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
