"""One-way latency and throughput of typed sonar frames over loopback Zenoh, against raw Zenoh bytes.

Run: ``.venv/bin/python bench/bench_bus.py`` (about 10 s; ``--help`` for counts and frame size).

This process opens a Zenoh **router** on a free ``tcp/127.0.0.1`` port
(:func:`services.common.session.open_session`) and publishes from it; a **subscriber** process (this script,
``--role sub``, started with ``subprocess``: a fresh interpreter, never a fork) connects as a client and
measures. The two paths, side by side in one run:

- ``typed``: a :class:`schemas.SonarFrame` (512 x 96 uint8 by default) is encoded with
  :func:`schemas.codec.encode` with a fresh ``stamp_ns`` (send time, ``time.time_ns()``) and ``seq`` written
  into the payload's header (``encode(frame, stamp_ns=..., seq=...)``: no new model per message) and put
  with its schema encoding; the subscriber takes ``sample.payload.to_bytes()`` (as the service runtime does),
  decodes with :func:`schemas.codec.decode` (full validation) and stamps the arrival *after* decoding;
- ``raw``: a bytearray of the same size as the typed payload, send time in its first 8 bytes (little-endian),
  put as is; the subscriber takes ``to_bytes()`` and reads the first 8 bytes.

Both processes read one clock (``CLOCK_REALTIME`` of one machine). Each path runs a *latency* phase (messages
paced ``--gap-ms`` apart so that queues stay empty: p50 and p99 of arrival minus send time) and a *throughput*
phase (a burst, reliable with congestion control BLOCK as the service runtime's reliable publishers: messages
per second end to end, from the first put to the last arrival; best round). The subscriber acknowledges each
phase once all of it arrived, so a phase never starts behind the previous one's backlog. The phases
alternate raw/typed over ``--rounds`` rounds so that drift of the shared machine hits both.
Floor: typed <= 1.5x raw in latency p50 and in throughput. To say where the typed latency goes, the
paced typed phases also report the p50 of the publisher's work before ``put()`` (the stamped encode) and
of the decode inside the subscriber's callback (code run once a millisecond runs with cold caches: both
are about twice what ``bench_codec.py`` measures in a tight loop).

The subscriber reports its measurements on stdout as one JSON line. Everything is bounded: counts, a 30 s
cap on the whole run, timeouts on every wait; sessions are closed in ``finally`` and the subscriber's process
group is killed if it has not exited.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from schemas import SonarFrame, decode, encode, encoding_of  # noqa: E402
from services.common.config import ZenohSettings  # noqa: E402
from services.common.session import open_session  # noqa: E402

FLOOR = 1.5  # typed may cost at most this many times raw (latency p50, throughput)
CAP_S = 30.0  # the whole run
READY = "READY"


# ------------------------------------------------------------------------------------------ subscriber


def run_subscriber(connect: str, prefix: str, wait_s: float) -> int:
    """Subscriber process: record (arrival, latency) per key until told the expected counts, print JSON."""
    lock = threading.Lock()
    records: dict[str, list[tuple[int, int]]] = {}
    targets: dict[str, int] = {}
    errors: dict[str, int] = {}
    expected: dict[str, int] = {}
    told = threading.Event()
    completed: queue.Queue[str] = queue.Queue()

    def note(key: str, arrival: int, latency: int) -> None:
        with lock:
            rec = records.get(key)
            if rec is None:
                rec = records[key] = []
                targets[key] = int(key.rsplit("/", 1)[1])  # the key ends with the phase's message count
            rec.append((arrival, latency))
            if len(rec) == targets[key]:
                completed.put(key)

    def on_raw(sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        now = time.time_ns()
        note(str(sample.key_expr), now, now - int.from_bytes(data[:8], "little"))

    decode_ns: list[int] = []  # decode time in the callback, paced (latency) phases only

    def on_typed(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            data = sample.payload.to_bytes()
            t0 = time.perf_counter_ns()
            frame = decode(data, SonarFrame, key)
            spent = time.perf_counter_ns() - t0
        except Exception as exc:  # counted, reported, never fatal
            with lock:
                errors[type(exc).__name__] = errors.get(type(exc).__name__, 0) + 1
            return
        now = time.time_ns()
        if "/lat/" in key:
            decode_ns.append(spent)
        note(key, now, now - frame.header.stamp_ns)

    def on_ctl(sample: zenoh.Sample) -> None:
        expected.update(json.loads(sample.payload.to_bytes()))
        told.set()

    session = open_session(ZenohSettings(mode="client", connect=[connect]))
    subs = []
    try:
        subs.append(session.declare_subscriber(f"{prefix}/raw/**", on_raw))
        subs.append(session.declare_subscriber(f"{prefix}/typed/**", on_typed))
        subs.append(session.declare_subscriber(f"{prefix}/ctl", on_ctl))
        ack = session.declare_publisher(f"{prefix}/ack", reliability=zenoh.Reliability.RELIABLE)
        subs.append(ack)
        print(READY, flush=True)
        deadline = time.monotonic() + wait_s
        while not told.is_set() and time.monotonic() < deadline:
            try:  # tell the publisher each phase has fully arrived, so the next starts on empty queues
                ack.put(completed.get(timeout=0.05).encode())
            except queue.Empty:
                pass
        with lock:
            out = {
                "records": {
                    k: {
                        "n": len(v),
                        "first_ns": v[0][0],
                        "last_ns": v[-1][0],
                        "latency_ns": [lat for _, lat in v],
                    }
                    for k, v in records.items()
                },
                "errors": errors,
                "expected": expected,
                "complete": told.is_set(),
                "decode_ns": decode_ns,
            }
        print(json.dumps(out), flush=True)
        return 0
    finally:
        for s in subs:
            s.undeclare()
        session.close()


# ------------------------------------------------------------------------------------------ publisher


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_frame(n_ranges: int, n_beams: int) -> SonarFrame:
    rng = np.random.default_rng(7)
    return SonarFrame.build(
        0,
        source="bench/bus",
        image=rng.integers(0, 256, (n_ranges, n_beams), dtype=np.uint8),
        scale="log_db",
        db_range=80.0,
        azimuths_rad=np.linspace(-0.26, 0.26, n_beams),
        range_min_m=1.0,
        range_max_m=11.0,
        sound_speed_mps=1500.0,
        frequency_hz=1.8e6,
        tx_beamwidth_rad=0.24,
        rx_beamwidth_rad=0.005,
        device="bench",
    )


def wait_matching(pub: zenoh.Publisher, timeout_s: float) -> bool:
    """Wait (bounded) until the publisher sees a matching subscriber."""
    matched = threading.Event()
    listener = pub.declare_matching_listener(lambda status: matched.set() if status.matching else None)
    try:
        return pub.matching_status or matched.wait(timeout_s)
    finally:
        listener.undeclare()


class Sender:
    """Puts one path's messages: ``send(seq)`` stamps the send time and puts one message."""

    def __init__(self, session: zenoh.Session, key: str, frame: SonarFrame, typed: bool, size: int) -> None:
        self.pub = session.declare_publisher(
            key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.frame, self.typed = frame, typed
        self.encoding = zenoh.Encoding(encoding_of(SonarFrame))
        self.buf = bytearray(size)
        self.prepare_ns: list[int] = []  # typed: the stamped encode before put()

    def send(self, seq: int) -> None:
        if self.typed:
            stamp = time.time_ns()
            # the send time and seq go straight into the payload's header: no new Header, no model_copy
            payload = encode(self.frame, stamp_ns=stamp, seq=seq)
            self.prepare_ns.append(time.time_ns() - stamp)
            self.pub.put(payload, encoding=self.encoding)
        else:
            self.buf[0:8] = time.time_ns().to_bytes(8, "little")
            self.pub.put(self.buf)


def percentile(values: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) if values else float("nan")


def run_publisher(args: argparse.Namespace) -> int:
    start = time.monotonic()
    n_ranges, n_beams = (int(x) for x in args.frame.lower().split("x"))
    frame = make_frame(n_ranges, n_beams)
    size = len(encode(frame))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prefix = f"bench/bus{os.getpid()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint]))
    proc = None
    entities: list = []  # publishers and subscribers, undeclared in finally
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                str(Path(__file__).resolve()),
                "--role",
                "sub",
                "--connect",
                endpoint,
                "--prefix",
                prefix,
                "--wait-s",
                str(CAP_S - 5),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        line = proc.stdout.readline().strip()  # blocks until the subscriber declared (or died)
        if line != READY:
            raise RuntimeError(f"subscriber did not start: {line!r} {proc.stderr.read()[-2000:]}")
        acked: set[str] = set()
        ack_cond = threading.Condition()

        def on_ack(sample: zenoh.Sample) -> None:
            with ack_cond:
                acked.add(sample.payload.to_bytes().decode())
                ack_cond.notify_all()

        entities.append(router.declare_subscriber(f"{prefix}/ack", on_ack))
        expected: dict[str, int] = {}
        send_start: dict[str, int] = {}
        incomplete: list[str] = []
        sent_rate: dict[str, list[float]] = {"raw": [], "typed": []}
        prepare_ns: list[int] = []
        plan = [("warm", -1, mode) for mode in ("raw", "typed")]  # warm routes and code paths, not counted
        for rnd in range(args.rounds):
            plan += [
                (phase, rnd, mode)
                for phase in ("lat", "tput")
                for mode in (("raw", "typed") if rnd % 2 == 0 else ("typed", "raw"))
            ]
        for phase, rnd, mode in plan:
            n = {"warm": args.warm_count, "lat": args.lat_count, "tput": args.tput_count}[phase]
            key = f"{prefix}/{mode}/{phase}/{rnd}/{n}"
            sender = Sender(router, key, frame, mode == "typed", size)
            entities.append(sender.pub)
            if not wait_matching(sender.pub, 5.0):
                raise RuntimeError(f"no subscriber matched {key} within 5 s")
            t0 = time.perf_counter()
            send_start[key] = time.time_ns()
            for i in range(n):
                sender.send(i)
                if phase != "tput":
                    time.sleep(args.gap_ms / 1000.0)
                if time.monotonic() - start > CAP_S - 8:
                    raise RuntimeError(f"over the {CAP_S:.0f} s cap while sending {key}")
            if phase == "tput":
                sent_rate[mode].append(n / (time.perf_counter() - t0))
            if phase == "lat" and mode == "typed":
                prepare_ns += sender.prepare_ns
            if phase != "warm":
                expected[key] = n
            with ack_cond:  # bounded wait until the subscriber has it all
                if not ack_cond.wait_for(lambda k=key: k in acked, timeout=5.0):
                    incomplete.append(key)
        ctl = router.declare_publisher(
            f"{prefix}/ctl",
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        entities.append(ctl)
        ctl.put(json.dumps(expected).encode())
        remaining = max(1.0, CAP_S - (time.monotonic() - start))
        out, err = proc.communicate(timeout=remaining)
        if proc.returncode != 0:
            raise RuntimeError(f"subscriber exited {proc.returncode}: {err[-2000:]}")
        report = json.loads(out.strip().splitlines()[-1])
        if incomplete:
            print(f"  phases not fully received within 5 s: {incomplete}")
        return print_report(args, size, report, expected, send_start, sent_rate, prepare_ns)
    finally:
        for entity in entities:
            entity.undeclare()
        router.close()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def print_report(
    args: argparse.Namespace,
    size: int,
    report: dict,
    expected: dict[str, int],
    send_start: dict[str, int],
    sent_rate: dict[str, list[float]],
    prepare_ns: list[int],
) -> int:
    recs = report["records"]
    stats = {}
    lost = {}
    for mode in ("raw", "typed"):
        lat: list[int] = []
        rates = []
        n_lost = 0
        for key, n in expected.items():
            _, m, phase, _, _ = key.rsplit("/", 4)
            if m != mode:
                continue
            r = recs.get(key, {"n": 0, "latency_ns": []})
            n_lost += n - r["n"]
            if phase == "lat":
                lat += r["latency_ns"]
            elif r["n"]:  # end to end: first put to last arrival
                rates.append(r["n"] / ((r["last_ns"] - send_start[key]) / 1e9))
        stats[mode] = {
            "p50": percentile(lat, 50) / 1e3,
            "p99": percentile(lat, 99) / 1e3,
            "rate": max(rates) if rates else 0.0,
            "sent": max(sent_rate[mode], default=0.0),
        }
        lost[mode] = n_lost
    print(
        f"bench_bus: one-way latency and throughput over loopback Zenoh (router here, client subscriber "
        f"process), SonarFrame {args.frame} uint8, payload {size} B"
    )
    print(
        f"  latency: {args.rounds} x {args.lat_count} msgs per path, {args.gap_ms} ms apart; throughput: "
        f"{args.rounds} x {args.tput_count} msgs burst (reliable, BLOCK), best round; raw/typed alternate"
    )
    print(
        f"  {'path':6s} {'p50 us':>9s} {'p99 us':>9s} {'msg/s':>11s} {'MB/s':>10s} {'put msg/s':>11s} "
        f"{'lost':>5s}"
    )
    for mode in ("raw", "typed"):
        s = stats[mode]
        print(
            f"  {mode:6s} {s['p50']:9.1f} {s['p99']:9.1f} {s['rate']:11.0f} {s['rate'] * size / 1e6:10.1f} "
            f"{s['sent']:11.0f} {lost[mode]:5d}"
        )
    raw, typed = stats["raw"], stats["typed"]
    r_lat = typed["p50"] / raw["p50"]
    r_tput = raw["rate"] / typed["rate"] if typed["rate"] else float("inf")
    print(
        f"  typed/raw: latency p50 {r_lat:.2f}x, p99 {typed['p99'] / raw['p99']:.2f}x, "
        f"throughput cost {r_tput:.2f}x (raw msg/s / typed msg/s); decode errors {report['errors'] or 0}"
    )
    prep, dec = percentile(prepare_ns, 50) / 1e3, percentile(report["decode_ns"], 50) / 1e3
    print(
        f"  typed p50 - raw p50 = {typed['p50'] - raw['p50']:.1f} us; of it, paced phases' p50: "
        f"stamped encode before put {prep:.1f} us, decode in the subscriber's callback {dec:.1f} us"
    )
    for name, ratio in (("latency p50", r_lat), ("throughput", r_tput)):
        ok = ratio <= FLOOR
        detail = f"{ratio:.2f}x" + ("" if ok else f" (over by {ratio / FLOOR:.2f}x)")
        print(f"  {'PASS' if ok else 'FAIL'}  typed <= {FLOOR}x raw, {name}: {detail}")
    complete = report["complete"] and not any(lost.values()) and not report["errors"]
    print(
        f"  {'PASS' if complete else 'FAIL'}  every message arrived and decoded "
        f"(lost raw {lost['raw']}, typed {lost['typed']}; errors {report['errors']})"
    )
    return 0 if complete else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("pub", "sub"), default="pub")
    ap.add_argument("--connect", help="(sub) router endpoint")
    ap.add_argument("--prefix", help="(sub) key prefix")
    ap.add_argument("--wait-s", type=float, default=25.0, help="(sub) longest wait for the end of the run")
    ap.add_argument("--frame", default="512x96", help="n_ranges x n_beams of the uint8 frame")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--lat-count", type=int, default=500, help="paced messages per path per round")
    ap.add_argument("--tput-count", type=int, default=1000, help="burst messages per path per round")
    ap.add_argument("--warm-count", type=int, default=100, help="uncounted paced messages per path first")
    ap.add_argument("--gap-ms", type=float, default=1.0, help="gap between paced messages")
    args = ap.parse_args(argv)
    if args.role == "sub":
        return run_subscriber(args.connect, args.prefix, args.wait_s)
    return run_publisher(args)


if __name__ == "__main__":
    sys.exit(main())
