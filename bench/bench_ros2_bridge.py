"""Latency the ROS 2 bridge adds to sonar frames (issue 20's floor: 15 Hz 512x96 and 40 Hz 703x256 frames
kept, at most 5 ms added, p99).

Run: ``.venv/bin/python bench/bench_ros2_bridge.py`` (about 30 s; ``--help`` for the rates and counts).

This process hosts a Zenoh router on a free loopback port and publishes typed SonarFrames on
``flsight/auv1/sonar/frame`` at each case's rate; the bridge runs as its own process
(``python -m services.ros2_bridge``, a client of the router, ros2dds layout, outbound only). One
subscriber session here hears each frame twice: on the flsight key (what any consumer of the bus gets)
and as CDR on ``ros2/flsight/auv1/sonar/image`` (what a ROS 2 side gets). The *added latency* of a frame
is the second arrival minus the first, both read on this process's clock, matched by the header stamp
(read from the CDR's first bytes). Reported per case: frames published, frames that came out as CDR
(a frame the bridge cannot keep up with is shed by its ring, counted here as lost), p50/p99/max of the
added latency, the bridge's own per-message time from its health (decode, mapping and CDR of a
frame and its companions: ``out.latency_p99_ms``), and beside them the p99 of the plain path (put
to arrival on the flsight key), which says how much of a p99 is the machine's own jitter. Verdict:
PASS when no frame is lost and p99 <= 5 ms. Exit status 0 unless the run itself failed (a timing FAIL
is a result, printed).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from schemas import Health, SonarFrame, decode, encode, encoding_of  # noqa: E402
from schemas.keys import Keys  # noqa: E402
from services.common.config import ZenohSettings  # noqa: E402
from services.common.session import open_session  # noqa: E402

FLOOR_P99_MS = 5.0
CASES = (("512x96 at 15 Hz", 512, 96, 15.0), ("703x256 at 40 Hz", 703, 256, 40.0))
REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def frame(rows: int, beams: int) -> SonarFrame:
    rng = np.random.default_rng(0)
    return SonarFrame.build(
        0, 0, "bench", image=rng.integers(0, 255, (rows, beams), dtype=np.uint8), scale="log_db",
        db_range=60.0, azimuths_rad=np.linspace(-0.3, 0.3, beams), range_min_m=0.5, range_max_m=30.0,
        sound_speed_mps=1500.0, frequency_hz=1.2e6, tx_beamwidth_rad=0.35, rx_beamwidth_rad=0.01,
        tilt_rad=0.3, device="bench",
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each case")
    args = ap.parse_args(argv)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("auv1")
    router = open_session(ZenohSettings(mode="router", listen=[endpoint]))
    proc = None
    lock = threading.Lock()
    direct: dict[int, int] = {}
    via: dict[int, int] = {}
    health: list[Health] = []
    entities = []
    try:
        client = open_session(ZenohSettings(mode="client", connect=[endpoint]))

        def on_frame(sample: zenoh.Sample) -> None:
            now = time.perf_counter_ns()
            stamp = decode(sample.payload.to_bytes(), SonarFrame).header.stamp_ns
            with lock:
                direct[stamp] = now

        def on_ros(sample: zenoh.Sample) -> None:
            now = time.perf_counter_ns()
            sec, nsec = struct.unpack_from("<iI", sample.payload.to_bytes(), 4)  # after the CDR header
            with lock:
                via[sec * 1_000_000_000 + nsec] = now

        def on_health(sample: zenoh.Sample) -> None:
            health.append(decode(sample.payload.to_bytes(), Health))

        alive = threading.Event()
        entities += [
            client.declare_subscriber(keys.sonar_frame, on_frame),
            client.declare_subscriber("ros2/flsight/auv1/sonar/image", on_ros),
            client.declare_subscriber(f"{keys.prefix}/status/ros2_bridge", on_health),
            client.liveliness().declare_subscriber(
                keys.liveliness("ros2_bridge"), lambda s: alive.set(), history=True
            ),
        ]
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.ros2_bridge", "--mode", "client", "--connect", endpoint,
             "--cfg", "health_period_s:0.5", "--cfg", "sonar_queue:4"],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        if not alive.wait(60):
            print("the bridge did not come up in 60 s")
            return 1
        pub = client.declare_publisher(
            keys.sonar_frame,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        entities.append(pub)
        enc = zenoh.Encoding(encoding_of(SonarFrame))
        print(f"ROS 2 bridge, added latency of sonar frames (floor p99 <= {FLOOR_P99_MS:g} ms, none lost)")
        head = ("case", "sent", "out", "p50 ms", "p99 ms", "max ms", "bridge p99", "bus p99")
        print("{:<18} {:>5} {:>5} {:>7} {:>7} {:>7} {:>10} {:>11}  verdict".format(*head))
        seq = 0
        for name, beams, rows, rate in CASES:
            f = frame(rows, beams)
            for _ in range(5):  # the bridge's first frame declares its publishers and tokens
                seq += 1
                pub.put(encode(f, stamp_ns=time.time_ns(), seq=seq), encoding=enc)
                time.sleep(0.1)
            time.sleep(0.5)
            with lock:
                direct.clear()
                via.clear()
            n = int(args.seconds * rate)
            stamps = []
            sent_at: dict[int, int] = {}
            t0 = time.perf_counter()
            for k in range(n):
                due = t0 + k / rate
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                seq += 1
                stamp = time.time_ns()
                stamps.append(stamp)
                payload = encode(f, stamp_ns=stamp, seq=seq)
                sent_at[stamp] = time.perf_counter_ns()
                pub.put(payload, encoding=enc)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                with lock:
                    if len(via) >= n and len(direct) >= n:
                        break
                time.sleep(0.05)
            time.sleep(1.0)  # the health that counts the case
            with lock:
                added = [(via[s] - direct[s]) * 1e-6 for s in stamps if s in via and s in direct]
                plain = [(direct[s] - sent_at[s]) * 1e-6 for s in stamps if s in direct]
            out = sum(1 for s in stamps if s in via)
            bridge = health[-1].stats.get("out.latency_p99_ms", float("nan")) if health else float("nan")
            if added:
                p50, p99, mx = np.percentile(added, 50), np.percentile(added, 99), max(added)
            else:
                p50 = p99 = mx = float("nan")
            ok = out == n and p99 <= FLOOR_P99_MS
            bus99 = np.percentile(plain, 99) if plain else float("nan")
            print(
                f"{name:<18} {n:>5} {out:>5} {p50:>7.2f} {p99:>7.2f} {mx:>7.2f} {bridge:>8.2f} ms "
                f"{bus99:>8.2f} ms  {'PASS' if ok else 'FAIL'}"
            )
        print("(bridge p99: its decode, mapping and CDR per message, its last 2000, from its health;")
        print(" bus p99: the plain path, put to arrival on the flsight key: the machine's jitter, beside it)")
        return 0
    finally:
        for e in entities:
            try:
                e.undeclare()
            except Exception:
                pass
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        router.close()


if __name__ == "__main__":
    raise SystemExit(main())
