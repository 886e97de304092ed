"""``flsight`` as a user under systemd meets it, on real processes: a bounded connect (exit 4 naming the
router), SIGTERM and SIGINT acted on at once (while connecting, recording, replaying, supervising),
a recording stopped so is a whole MCAP, replay's progress line, and a damaged file ending a replay
with one line (file, byte, reason) and exit 3 after what was whole went out.

Every wait is on an event (a line in the process's output, an exit, messages arriving) with a generous
bound against a hang; measured times are printed, never asserted tight.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from schemas import DvlVelocity, decode
from schemas.codec import encode, encoding_of
from schemas.nav import Depth
from services import exit_codes
from services.sensor_bridge.readers import read_pd0
from services.sensor_bridge.readers.errors import CorruptRecordError
from services.sensor_bridge.recording import McapRecorder, read_recording
from tests.integration.conftest import free_port, spawn, wait_until
from tests.real_data import real_file

pytestmark = pytest.mark.integration

FLSIGHT = [sys.executable, "-m", "services.cli"]


def _exit(proc: subprocess.Popen, timeout: float = 60.0) -> tuple[int, float]:
    """The exit code and how long after now it came (the bound only guards a hang)."""
    t0 = time.monotonic()
    try:
        code = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise AssertionError(f"no exit within {timeout} s") from None
    return code, time.monotonic() - t0


def _signal(proc: subprocess.Popen, sig: int) -> None:
    os.kill(proc.pid, sig)  # the process only, as systemd's KillMode=mixed sends SIGTERM


def _slow_mcap(path: Path, n: int = 600, period_s: float = 1.0) -> Path:
    """A recording of ``n`` depth messages ``period_s`` apart: at --rate 1 it plays for minutes."""
    with McapRecorder(path, {"vehicle_id": "auv1"}) as rec:
        for i in range(n):
            stamp = 1_700_000_000_000_000_000 + int(i * period_s * 1e9)
            msg = Depth.build(stamp, i, "test/slow", depth_m=10.0 + 0.01 * i)
            rec.write("flsight/auv1/nav/depth", encode(msg), encoding_of(Depth), stamp, stamp)
    return path


def test_replay_with_no_router_exits_4_naming_it(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    log = tmp_path / "replay.log"
    t0 = time.monotonic()
    proc = spawn([*FLSIGHT, "replay", str(_slow_mcap(tmp_path / "r.mcap", 5)), "--connect", endpoint,
                  "--connect-timeout", "1"], log)  # fmt: skip
    code, _ = _exit(proc)
    took = time.monotonic() - t0
    text = log.read_text()
    print(f"replay without a router exited {code} after {took:.2f} s (connect timeout 1 s)")
    assert code == exit_codes.NO_ROUTER, text
    assert f"connecting to {endpoint} (up to 1 s)" in text
    assert f"flsight replay: no Zenoh router at {endpoint} after 1 s" in text
    assert "Traceback" not in text


def test_sigterm_while_connecting_exits_143_at_once(tmp_path):
    """A connect that would retry for 120 s: SIGTERM ends it now, not when zenoh.open gives up."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "record.log"
    out = tmp_path / "never.mcap"
    proc = spawn(
        [*FLSIGHT, "record", "--out", str(out), "--connect", endpoint, "--connect-timeout", "120"], log
    )
    wait_until(lambda: "connecting to" in log.read_text() or proc.poll() is not None, 30, "connecting line")
    assert proc.poll() is None, log.read_text()
    _signal(proc, signal.SIGTERM)
    code, took = _exit(proc)
    print(f"record stopped while connecting: exit {code} {took:.3f} s after SIGTERM")
    assert code == exit_codes.TERMINATED, log.read_text()
    assert not out.exists()  # nothing was connected, nothing recorded
    assert "Traceback" not in log.read_text()


def test_sigterm_stops_a_recording_and_leaves_a_whole_mcap(bus, tmp_path):
    log = tmp_path / "record.log"
    out = tmp_path / "bus.mcap"
    proc = spawn([*FLSIGHT, "record", "--out", str(out), "--connect", bus.endpoint], log)
    try:
        wait_until(lambda: "Ctrl-C to stop" in log.read_text() or proc.poll() is not None, 30, "recording")
        assert proc.poll() is None, log.read_text()
        pub = bus.session.declare_publisher(bus.keys.nav_depth)
        # the router knows the recorder's subscription once the publisher matches it (an event)
        wait_until(lambda: pub.matching_status.matching, 30, "the recorder's subscription")
        sent = []
        for i in range(20):
            payload = encode(Depth.build(1_000_000_000 * (i + 1), i, "test/rec", depth_m=float(i)))
            sent.append(payload)
            bus.put(bus.keys.nav_depth, payload, encoding_of(Depth))
        # the recorder says what it has written, at most once a second
        wait_until(lambda: "recording: 20 messages written" in log.read_text(), 30, "20 messages written")
        pub.undeclare()
        _signal(proc, signal.SIGTERM)
        code, took = _exit(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    print(f"record: exit {code} {took:.3f} s after SIGTERM")
    assert code == exit_codes.TERMINATED, text
    assert f"20 messages written to {out} (stopped by SIGTERM)" in text
    got = list(read_recording(out))  # a whole file: summary and footer written (a cut one raises)
    assert [m.payload for m in got] == sent
    assert {m.key for m in got} == {bus.keys.nav_depth}


def test_sigterm_and_sigint_stop_a_paced_replay(bus, tmp_path):
    """600 messages a second apart at --rate 1 (ten minutes): a signal ends it within moments."""
    mcap = _slow_mcap(tmp_path / "slow.mcap")
    for sig, want in ((signal.SIGTERM, exit_codes.TERMINATED), (signal.SIGINT, exit_codes.INTERRUPTED)):
        log = tmp_path / f"replay-{sig}.log"
        proc = spawn([*FLSIGHT, "replay", str(mcap), "--connect", bus.endpoint], log)
        try:
            wait_until(
                lambda log=log, proc=proc: "replay slow.mcap:" in log.read_text() or proc.poll() is not None,
                30,
                "progress",
            )
            assert proc.poll() is None, log.read_text()
            _signal(proc, sig)
            code, took = _exit(proc)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        text = log.read_text()
        print(f"replay: exit {code} {took:.3f} s after {signal.Signals(sig).name}")
        assert code == want, text
        assert "Traceback" not in text and "sensor_bridge stopped" in text


def _progress(text: str) -> list[tuple[int, float, str]]:
    """(messages, percent, the line) of each progress line."""
    rows = []
    for line in text.splitlines():
        m = re.match(r"replay \S+: (\d+) messages, \d+ frames, ([\d.]+)% of the file", line)
        if m:
            rows.append((int(m[1]), float(m[2]), line))
    return rows


@pytest.mark.slow
def test_replay_shows_progress_at_most_once_a_second(bus, tmp_path):
    pd0 = real_file("adcpreader-pathfinder-dvl", "PF230519.PD0")
    log = tmp_path / "replay.log"
    t0 = time.monotonic()
    # 631 s of ensembles at 200x: about 3 s
    proc = spawn([*FLSIGHT, "replay", str(pd0), "--rate", "200", "--connect", bus.endpoint], log)
    code, _ = _exit(proc)
    wall = time.monotonic() - t0
    text = log.read_text()
    assert code == exit_codes.OK, text
    rows = _progress(text)
    print(f"{len(rows)} progress lines in {wall:.1f} s:", *(r[2] for r in rows), sep="\n  ")
    assert len(rows) >= 2, text
    assert len(rows) <= wall + 2  # at most one a second, plus the closing line
    assert [r[1] for r in rows] == sorted(r[1] for r in rows)  # the position only moves forward
    assert rows[-1][1] == 100.0 and "ETA" in rows[0][2] + rows[1][2]
    # 175 ensembles, each a DVL message and a depth: the count the bridge published
    assert rows[-1][0] == 2 * 175


def test_a_truncated_pd0_plays_what_was_whole_then_exits_3_with_one_line(bus, tmp_path):
    pd0 = real_file("adcpreader-pathfinder-dvl", "PF230519.PD0")
    cut = tmp_path / "cut.pd0"
    cut.write_bytes(pd0.read_bytes()[:70_000])
    # what is whole, read by the reader alone: the ensembles before its error, and the error's offset
    whole = 0
    with pytest.raises(CorruptRecordError) as damage:
        for _ in read_pd0(cut):
            whole += 1
    assert 0 < whole < 175
    got: list[DvlVelocity] = []
    lock = threading.Lock()

    def on_dvl(sample):
        with lock:
            got.append(decode(sample.payload.to_bytes(), DvlVelocity, str(sample.key_expr)))

    sub = bus.session.declare_subscriber(bus.keys.nav_dvl, on_dvl)
    log = tmp_path / "replay.log"
    proc = spawn([*FLSIGHT, "replay", str(cut), "--rate", "1000", "--quiet", "--connect", bus.endpoint], log)
    code, _ = _exit(proc)
    text = log.read_text()
    assert code == exit_codes.BAD_INPUT, text
    wait_until(lambda: len(got) == whole, 10, f"{whole} DVL messages")
    sub.undeclare()
    final = [ln for ln in text.splitlines() if ln.startswith("flsight replay:")]
    assert final == [
        f"flsight replay: {cut}: corrupt record at byte {damage.value.offset}: {damage.value.reason}"
    ]
    assert "file ends inside" in final[0]
    assert "Traceback" not in text and not _progress(text)  # --quiet: no progress line


def _deploy(tmp_path: Path, port: int) -> Path:
    path = tmp_path / "vehicle.yaml"
    path.write_text(f"""
vehicle_id: auv1
zenoh:
  router: {{mode: router, listen: ["tcp/127.0.0.1:{port}"]}}
  services: {{mode: client}}
services:
  navigation: {{enabled: true, settings: {{health_period_s: 0.2, state_path: "{tmp_path / "nav.sqlite"}"}}}}
""")
    return path


@pytest.mark.slow
def test_up_stopped_by_sigterm_stops_its_services_and_exits_143(tmp_path):
    from tests.integration.conftest import Bus

    port = free_port()
    log = tmp_path / "up.log"
    proc = spawn([*FLSIGHT, "up", str(_deploy(tmp_path, port))], log)
    bus = None
    try:
        wait_until(lambda: "router up" in log.read_text() or proc.poll() is not None, 30, "router")
        assert proc.poll() is None, log.read_text()
        bus = Bus(f"tcp/127.0.0.1:{port}")
        health = wait_until(lambda: bus.latest_health("navigation"), 30, "navigation health")
        _signal(proc, signal.SIGTERM)
        code, took = _exit(proc)
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    print(f"up: exit {code} {took:.2f} s after SIGTERM")
    assert code == exit_codes.TERMINATED, text
    assert "all stopped" in text and "did not stop" not in text
    with pytest.raises(ProcessLookupError):  # the service went with it
        os.kill(health.pid, 0)


def _processes_naming(text: str) -> list[int]:
    """Pids of live processes whose command line names ``text`` (Linux /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next(
                (ln for ln in (entry / "status").read_text().splitlines() if ln.startswith("State:")), ""
            )
        except OSError:
            continue
        if text in cmdline and "zombie" not in state:
            pids.append(int(entry.name))
    return pids


@pytest.mark.slow
def test_demo_stopped_by_sigterm_stops_its_stack_and_exits_143(tmp_path):
    import yaml

    from services.sensor_bridge.sim.loading import _scenario_path

    data = yaml.safe_load(_scenario_path("wave-basin").read_text())
    data["frames"] = 100_000  # far longer than the test: only the signal ends it
    scenario = tmp_path / "long-basin.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out = tmp_path / "demo"
    log = tmp_path / "demo.log"
    proc = spawn([*FLSIGHT, "demo", "--scenario", str(scenario), "--out", str(out)], log)
    try:
        # a progress line: the stack is up and the bridge publishes
        wait_until(
            lambda: re.search(r"frames [1-9]\d*", log.read_text()) or proc.poll() is not None, 120, "frames"
        )
        assert proc.poll() is None, log.read_text()
        assert _processes_naming(str(out)), "the stack's services name the demo's folder"
        _signal(proc, signal.SIGTERM)
        code, took = _exit(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    print(f"demo: exit {code} {took:.2f} s after SIGTERM")
    assert code == exit_codes.TERMINATED, text
    assert "Traceback" not in text
    assert _processes_naming(str(out)) == []  # every service of its stack stopped with it


def test_monitor_still_connecting_stops_at_once_on_sigterm(tmp_path):
    """The monitor waits for its vehicle for as long as it takes (no connect timeout: topside may start
    first), and a SIGTERM meanwhile ends it at once."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "monitor.log"
    proc = spawn([*FLSIGHT, "monitor", "--connect", endpoint, "--port", "0"], log)
    wait_until(lambda: "connecting to" in log.read_text() or proc.poll() is not None, 30, "connecting line")
    assert proc.poll() is None, log.read_text()
    _signal(proc, signal.SIGTERM)
    code, took = _exit(proc)
    print(f"monitor stopped while connecting: exit {code} {took:.3f} s after SIGTERM")
    assert code == exit_codes.TERMINATED, log.read_text()


def test_a_recording_with_a_damaged_message_plays_what_precedes_it_then_exits_3(bus, tmp_path):
    """An MCAP whose sixth message does not decode: five go out, then one line naming the file."""
    path = tmp_path / "damaged.mcap"
    with McapRecorder(path, {"vehicle_id": "auv1"}) as rec:
        for i in range(6):
            stamp = 1_700_000_000_000_000_000 + i * 1_000_000
            payload = encode(Depth.build(stamp, i, "test/damaged", depth_m=float(i)))
            if i == 5:
                payload = payload[: len(payload) // 2]  # cut inside the message
            rec.write(bus.keys.nav_depth, payload, encoding_of(Depth), stamp, stamp)
    got: list[Depth] = []
    sub = bus.session.declare_subscriber(
        bus.keys.nav_depth, lambda s: got.append(decode(s.payload.to_bytes(), Depth, str(s.key_expr)))
    )
    log = tmp_path / "replay.log"
    proc = spawn([*FLSIGHT, "replay", str(path), "--rate", "1000", "--connect", bus.endpoint], log)
    code, _ = _exit(proc)
    text = log.read_text()
    assert code == exit_codes.BAD_INPUT, text
    wait_until(lambda: len(got) == 5, 10, "the five whole messages")
    sub.undeclare()
    assert [m.depth_m for m in got] == [0.0, 1.0, 2.0, 3.0, 4.0]
    final = [ln for ln in text.splitlines() if ln.startswith("flsight replay: ") and "connecting" not in ln]
    assert len(final) == 1 and final[0].startswith(f"flsight replay: {path}: a recorded message is damaged")
    assert "Traceback" not in text
