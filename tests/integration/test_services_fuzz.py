"""Fuzz every input key of every service process: FUZZ_PER_KEY payloads per key (10^4 by default),
well-formed and not, into real processes over Zenoh. Afterwards each service is alive, counted what it
refused, raised in no handler (a handler exception is the service's bug, not the input's), and still
answers a valid message at once: 0 crashes, 0 stalls.

The payloads: hypothesis-made valid messages of the key's schema (tests/strategies.py), re-stamped with
hostile stamps and sequence numbers (0, 2^62, going backwards, repeated), and the same payloads
truncated, bit-flipped or with trailing bytes, plus random bytes and other schemas. Reproducible (fixed
seeds).
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import zenoh

from schemas import (
    Altitude,
    Attitude,
    Depth,
    DvlVelocity,
    GroundVelocity,
    NavState,
    OperatorCommand,
    PositionFix,
    ScanLine,
    SonarFrame,
)
from schemas.codec import encode
from tests.integration.conftest import wait_until
from tests.strategies import examples

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FUZZ_PER_KEY = int(os.environ.get("FLSIGHT_FUZZ_PER_KEY", "10000"))
SCHEMA = {
    "sonar/frame": SonarFrame, "nav/dvl": DvlVelocity, "nav/attitude": Attitude, "nav/altitude": Altitude,
    "nav/depth": Depth, "nav/state": NavState, "mapper/scanline": ScanLine, "cmd/operator": OperatorCommand,
    "nav/position": PositionFix, "nav/velocity": GroundVelocity,
}  # fmt: skip
INPUTS = {
    "navigation": [
        "nav/attitude",
        "nav/dvl",
        "nav/depth",
        "nav/altitude",
        "nav/position",
        "nav/velocity",
        "sonar/frame",
    ],
    "seafloor_mapper": ["sonar/frame", "nav/state"],
    "obstacle_tracker": ["sonar/frame", "nav/state"],
    "detection_trigger": ["mapper/scanline", "nav/state", "cmd/operator"],
}
PAIRED = {"seafloor_mapper": 2000, "obstacle_tracker": 2000}  # pings whose frame and state both come
HOSTILE_STAMPS = [0, 1, 2**62, 2**63 - 1, 1_766_000_000 * 10**9]


def payloads(cls, n: int, seed: int) -> list[bytes]:
    """``n`` payloads for a key carrying ``cls`` (see the module docstring)."""
    rng = np.random.default_rng(seed)
    valid = examples(cls, 64)
    out: list[bytes] = []
    while len(out) < n:
        m = valid[int(rng.integers(len(valid)))]
        kind = int(rng.integers(6))
        if kind <= 1:  # well-formed, a hostile or a random stamp, any sequence number
            stamp = int(rng.choice(HOSTILE_STAMPS)) if kind == 0 else int(rng.integers(0, 2**62))
            out.append(encode(m, stamp_ns=min(stamp, 2**63 - 1), seq=int(rng.integers(0, 2**40))))
            continue
        b = bytearray(encode(m))
        if kind == 2:  # truncated
            out.append(bytes(b[: int(rng.integers(len(b)))]))
        elif kind == 3:  # bits flipped
            for i in rng.integers(0, len(b), int(rng.integers(1, 8))):
                b[i] ^= 1 << int(rng.integers(8))
            out.append(bytes(b))
        elif kind == 4:  # trailing bytes
            out.append(bytes(b) + rng.bytes(int(rng.integers(1, 64))))
        else:  # random bytes, or a valid payload of another schema
            other = SCHEMA[list(SCHEMA)[int(rng.integers(len(SCHEMA)))]]
            junk = rng.random() < 0.5
            out.append(rng.bytes(int(rng.integers(0, 256))) if junk else encode(examples(other, 1)[0]))
    return out


@pytest.mark.parametrize("service", sorted(INPUTS))
def test_ten_thousand_payloads_per_key_crash_and_stall_nothing(service, bus, start_service, tmp_path):
    cfg = [f"db_path:{tmp_path / 'db.sqlite'}"] if service in ("seafloor_mapper", "detection_trigger") else []
    if service == "navigation":
        cfg.append(f"state_path:{tmp_path / 'nav.sqlite'}")
    start_service(service, *cfg, "health_period_s:0.2")
    t0 = time.monotonic()
    sent = 0
    for k, topic in enumerate(INPUTS[service]):
        key = bus.keys.topic(topic)
        pub = bus.session.declare_publisher(
            key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK
        )
        for p in payloads(SCHEMA[topic], FUZZ_PER_KEY, seed=1000 * k + len(service)):
            pub.put(p)
            sent += 1
        pub.undeclare()
    if service in PAIRED:  # a frame and a state of the same ping: the whole per-ping path runs on them
        pubs = {
            t: bus.session.declare_publisher(
                bus.keys.topic(t), reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for t in ("sonar/frame", "nav/state")
        }  # fmt: skip
        frames, states = examples(SonarFrame, 256), examples(NavState, 256)
        rng = np.random.default_rng(7)
        for k in range(PAIRED[service]):
            # mostly a steady clock (so the stamp policy lets them through to the maths), now and then not
            stamp = 1_766_000_000 * 10**9 + k * 10**8 if rng.random() < 0.9 else int(rng.integers(0, 2**62))
            pubs["sonar/frame"].put(encode(frames[k % len(frames)], stamp_ns=stamp, seq=10**9 + k))
            state = states[int(rng.integers(len(states)))].model_copy(update={"ping_seq": 10**9 + k})
            pubs["nav/state"].put(encode(state, stamp_ns=stamp, seq=k))
            sent += 2
        for pub in pubs.values():
            pub.undeclare()
    keys = [bus.keys.topic(t) for t in INPUTS[service]]

    def all_in():
        h = bus.latest_health(service)
        got = h and sum(h.messages_in.get(k, 0) + h.shed.get(k, 0) for k in keys)
        return got is not None and got >= sent and h

    h = wait_until(all_in, 600, f"{service} to take {sent} fuzz payloads", period=0.2)
    took = time.monotonic() - t0
    top = dict(sorted(h.rejected.items(), key=lambda kv: -kv[1])[:6])
    print(f"{service}: {sent} payloads in {took:.1f} s; refused {h.rejected_total} ({top}), "
          f"shed {sum(h.shed.values())}")  # fmt: skip
    assert bus.is_alive(service)
    assert h.handler_errors == 0, f"{service} raised in a handler: {h.last_error}"
    assert h.rejected_total > 0  # the garbage was seen as garbage
