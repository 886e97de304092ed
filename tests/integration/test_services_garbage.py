"""Garbage on any input key of any service is counted in its health and harms nothing."""

from __future__ import annotations

import pytest

from schemas import encode
from tests.integration.conftest import wait_until
from tests.strategies import examples

pytestmark = pytest.mark.integration

INPUTS = {
    "navigation": [
        "nav/attitude",
        "nav/dvl",
        "nav/velocity",
        "nav/position",
        "nav/depth",
        "nav/altitude",
        "sonar/frame",
    ],  # fmt: skip
    "seafloor_mapper": ["sonar/frame", "nav/state"],
    "obstacle_tracker": ["sonar/frame", "nav/state"],
    "detection_trigger": ["mapper/scanline", "nav/state", "cmd/operator"],
}


@pytest.mark.parametrize("service", sorted(INPUTS))
def test_garbage_on_every_input_key_is_counted(service, bus, start_service, tmp_path):
    cfg = [f"db_path:{tmp_path / 'db.sqlite'}"] if service in ("seafloor_mapper", "detection_trigger") else []
    start_service(service, *cfg)
    from schemas import Health

    wrong = encode(examples(Health, 1)[0])  # valid bytes, wrong schema for every data key
    keys = [bus.keys.topic(t) for t in INPUTS[service]]
    for key in keys:
        for payload in (b"", b"\x94\xce\x00\x00", b"garbage" * 10, wrong):
            bus.put(key, payload)
    want = 4 * len(keys)
    h = wait_until(
        lambda: (h := bus.latest_health(service)) and h.rejected_total >= want and h,
        20,
        f"{want} rejections counted by {service}",
    )
    assert h.rejected.get("wrong_schema") == len(keys)
    assert h.handler_errors == 0
    assert all(h.messages_in.get(k) == 4 for k in keys)
    assert bus.is_alive(service)
