"""Alert's closest-approach fields, added last and optional: an Alert written before them decodes.

``tests/unit/golden_legacy/flsight.tracking.Alert.v1.before-cpa.msgpack.hex`` is the golden Alert payload
as committed before ``time_to_closest_approach_s``/``closest_approach_m`` existed (the bytes of
``tests/unit/golden/flsight.tracking.Alert.v1.msgpack.hex`` at commit fbb43a1).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas.codec import decode, encode
from schemas.tracking import Alert
from tests.unit.golden_layout2 import assert_fields_equal, golden_messages

LEGACY = Path(__file__).with_name("golden_legacy") / "flsight.tracking.Alert.v1.before-cpa.msgpack.hex"
KEY = "flsight/auv1/tracker/alert"


def test_an_alert_written_before_the_closest_approach_fields_decodes_without_them():
    old = decode(bytes.fromhex(LEGACY.read_text()), Alert, KEY)
    assert old.time_to_closest_approach_s is None and old.closest_approach_m is None
    new = golden_messages()[Alert]
    assert_fields_equal(old, new, but=("time_to_closest_approach_s", "closest_approach_m"))


def test_the_closest_approach_round_trips_and_is_range_checked():
    new = golden_messages()[Alert]
    back = decode(encode(new), Alert, KEY)
    assert (back.time_to_closest_approach_s, back.closest_approach_m) == (14.75, 3.125)
    with pytest.raises(ValueError, match="closest_approach_m"):
        Alert.model_validate({**dict(new), "closest_approach_m": -1.0})
