"""ScanLine's ``heights_sigma_m``, added last and optional: a scan line written before it decodes.

``tests/unit/golden_legacy/flsight.mapping.ScanLine.v1.before-sigma.msgpack.hex`` is the golden ScanLine
payload as committed before ``heights_sigma_m`` existed (the bytes of
``tests/unit/golden/flsight.mapping.ScanLine.v1.msgpack.hex`` at commit 74da6bf).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from schemas.codec import decode, encode
from schemas.mapping import ScanLine
from tests.unit.golden_layout2 import assert_fields_equal, golden_messages

LEGACY = Path(__file__).with_name("golden_legacy") / "flsight.mapping.ScanLine.v1.before-sigma.msgpack.hex"
KEY = "flsight/auv1/mapper/scanline"


def test_a_scan_line_written_before_the_height_sigma_decodes_without_it():
    old = decode(bytes.fromhex(LEGACY.read_text()), ScanLine, KEY)
    assert old.heights_sigma_m is None
    assert_fields_equal(old, golden_messages()[ScanLine], but=("heights_sigma_m",))


def test_the_height_sigma_round_trips_and_is_checked():
    new = golden_messages()[ScanLine]
    back = decode(encode(new), ScanLine, KEY)
    np.testing.assert_array_equal(back.heights_sigma_m, [0.0125, 0.03125, 0.0625])
    fields = dict(new)
    with pytest.raises(ValueError, match="heights_sigma_m has 2 entries for 3 points"):
        ScanLine.model_validate({**fields, "heights_sigma_m": np.array([0.1, 0.2])})
    with pytest.raises(ValueError, match="(?s)heights_sigma_m.*must be finite"):
        ScanLine.model_validate({**fields, "heights_sigma_m": np.array([0.1, np.nan, 0.2])})
    with pytest.raises(ValueError, match="heights_sigma_m must be >= 0"):
        ScanLine.model_validate({**fields, "heights_sigma_m": np.array([0.1, -0.01, 0.2])})
