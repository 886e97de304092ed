"""The mapper's store on a disk that fills up under it or is read-only when it starts, with a real mapper
process and a real (tmpfs) file system: a clear error naming the file, health `degraded`, nothing
published that is not on disk, recovery once the disk takes writes again, and a file SQLite's
integrity_check passes afterwards.

Needs root (mount); skips, saying why, elsewhere.
"""

from __future__ import annotations

import sqlite3
import subprocess
from pathlib import Path

import pytest
import zenoh

from schemas import NavState, SonarFrame, encode, encoding_of
from services.sensor_bridge.sim.simulation import Simulation
from tests.integration.conftest import wait_until
from tests.integration.test_mapper_service import _collect_scanlines, _ping_messages

pytestmark = pytest.mark.integration


class SmallDisk:
    """A tmpfs of ``size`` mounted at ``path``: remount it read-only, read-write or with another size."""

    def __init__(self, path: Path, size: str) -> None:
        path.mkdir()
        self.path = path
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                              capture_output=True, text=True)  # fmt: skip
        if done.returncode:
            pytest.skip(f"cannot mount a tmpfs here (root needed): {done.stderr.strip()}")

    def remount(self, options: str) -> None:
        subprocess.run(["mount", "-o", f"remount,{options}", str(self.path)], check=True)

    def close(self) -> None:
        subprocess.run(["umount", "-l", str(self.path)], check=False)


@pytest.fixture
def disk(tmp_path):
    d = SmallDisk(tmp_path / "disk", "384k")
    yield d
    d.close()


def _send(bus, frame: SonarFrame, nav: NavState, seq: int) -> None:
    """One ping, published reliably with blocking congestion control (a burst of plain puts is dropped
    under load, which is not what these tests are about)."""
    nav = nav.model_copy(update={"ping_seq": seq})
    pubs = bus.__dict__.setdefault("blocking_publishers", {})
    for key, msg in ((bus.keys.sonar_frame, frame), (bus.keys.nav_state, nav)):
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = bus.session.declare_publisher(
                key, reliability=zenoh.Reliability.RELIABLE, congestion_control=zenoh.CongestionControl.BLOCK
            )
        pub.put(encode(msg, seq=seq), encoding=encoding_of(type(msg)))


def _frames_in(bus, n: int, pid: int | None = None):
    """The mapper's health once it counted ``n`` frames (of the process ``pid`` if given: the last
    health of a mapper stopped just before may still be the newest)."""

    def ok():
        h = bus.latest_health("seafloor_mapper")
        mine = h and (pid is None or h.pid == pid)
        return mine and h.messages_in.get(bus.keys.sonar_frame, 0) >= n and h

    return wait_until(ok, 60, f"the mapper to take {n} frames", period=0.05)


def _check_file(db: Path, published: set[int]) -> None:
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = {r[0] for r in con.execute("SELECT ping_seq FROM scanlines")}
        counts = dict(con.execute("SELECT line, COUNT(*) FROM points GROUP BY line").fetchall())
        lines = dict(con.execute("SELECT line, n_points FROM scanlines").fetchall())
    finally:
        con.close()
    assert published <= stored, f"published but not on disk: {sorted(published - stored)[:10]}"
    assert all(counts.get(k, 0) == n for k, n in lines.items()), "a line stored in part"


def test_a_full_disk_degrades_the_mapper_and_loses_nothing_published(bus, start_service, disk):
    sim = Simulation("wave-basin")
    pings = [_ping_messages(sim, k) for k in range(40, 140)]
    db = disk.path / "map.sqlite"
    lines, sub = _collect_scanlines(bus)
    mapper = start_service(
        "seafloor_mapper", f"db_path:{db}", "commit_every_lines:4", "sonar_ring:100000", "health_period_s:0.1"
    )
    seq, full = 0, None
    while full is None and seq < 4000:  # until the disk is full (a few hundred lines in 384 KiB)
        _send(bus, *pings[seq % len(pings)], seq)
        seq += 1
        if seq % 50 == 0:
            h = _frames_in(bus, seq)
            if h.rejected.get("store_write"):
                full = h
    assert full is not None, "the disk never filled: the test shows nothing"
    h = wait_until(
        lambda: (h := bus.latest_health("seafloor_mapper")) and h.state == "degraded" and h, 30, "degraded"
    )
    assert "full" in (h.last_error or "") and str(db) in h.last_error, h.last_error
    assert h.handler_errors == 0 and bus.is_alive("seafloor_mapper")
    print(f"disk full after {seq} pings, {len(lines)} lines published: {h.last_error}")
    # the disk grows again (space freed): new lines are stored and published, health recovers
    disk.remount("size=16m")
    before = len(lines)
    for k in range(30):
        _send(bus, *pings[k], seq)
        seq += 1
    wait_until(lambda: len(lines) > before, 60, "lines published again once the disk takes writes")
    wait_until(lambda: bus.latest_health("seafloor_mapper").state == "running", 30, "health running again")
    assert mapper.stop() == 0
    sub.undeclare()
    _check_file(db, set(lines))


def test_a_read_only_store_degrades_the_mapper_until_it_can_write(bus, start_service, disk):
    sim = Simulation("wave-basin")
    pings = [_ping_messages(sim, k) for k in range(60, 70)]
    db = disk.path / "map.sqlite"
    # room for the first run to close cleanly: on 384k its last checkpoint found the disk full (5 lines
    # at one commit each, with the points' σ), left the WAL, and the read-only file then opened from it
    disk.remount("size=4m")
    lines, sub = _collect_scanlines(bus)
    mapper = start_service("seafloor_mapper", f"db_path:{db}", "commit_every_lines:1", "health_period_s:0.1")
    for seq in range(5):
        _send(bus, *pings[seq], seq)
    wait_until(lambda: len(lines) == 5, 30, "5 lines on a writable disk")
    assert mapper.stop() == 0
    # (Linux refuses to turn a file system read-only while a process holds a file open for writing, so
    # the disk turns read-only between two runs; a write failing under a running mapper is the full disk)
    disk.remount("ro")
    # started on the read-only disk: up, degraded with the reason, mapping nothing; writable again: maps
    mapper = start_service(
        "seafloor_mapper", f"db_path:{db}", "commit_every_lines:1", "store_retry_s:0.2", "health_period_s:0.1"
    )
    for seq in range(10, 12):
        _send(bus, *pings[seq - 10], seq)
    h = _frames_in(bus, 2, pid=mapper.proc.pid)
    assert h.state == "degraded" and h.rejected.get("frame_store_unavailable") == 2, (h.state, h.rejected)
    assert "mounted read-only" in h.last_error and str(db) in h.last_error, h.last_error
    assert h.handler_errors == 0 and len(lines) == 5
    disk.remount("rw")
    wait_until(
        lambda: (h := bus.latest_health("seafloor_mapper")).pid == mapper.proc.pid and h.state == "running",
        30,
        "running once writable",
    )
    for seq in range(12, 15):
        _send(bus, *pings[seq - 10], seq)
    wait_until(lambda: {12, 13, 14} <= set(lines), 30, "lines of the pings after recovery")
    assert mapper.stop() == 0
    sub.undeclare()
    _check_file(db, set(lines))


def _fill(path: Path) -> Path:
    """Fill the file system of ``path`` to the last byte with a filler file (removed to free it)."""
    filler = path / "filler"
    with open(filler, "wb", buffering=0) as f:
        try:
            while f.write(b"\0" * 512):
                pass
        except OSError:  # ENOSPC: full
            pass
    return filler


def test_a_trigger_the_full_disk_refuses_waits_and_is_raised_once_it_has_room(bus, start_service, disk):
    from schemas import InspectionTrigger, decode
    from tests.integration.test_trigger_service import _play

    db = disk.path / "triggers.sqlite"
    events: list[InspectionTrigger] = []
    sub = bus.session.declare_subscriber(
        bus.keys.trigger_event,
        lambda s: events.append(decode(s.payload.to_bytes(), InspectionTrigger, str(s.key_expr))),
    )
    start_service(
        "detection_trigger", f"db_path:{db}", "update_period_s:0.2", "scenario.return_mode:immediate",
        "health_period_s:0.1",
    )  # fmt: skip
    # the WAL emptied first: SQLite reuses a WAL file's old bytes without asking the disk for more, so a
    # full disk refuses the next write only once the WAL must grow
    con = sqlite3.connect(db)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    filler = _fill(disk.path)
    import numpy as np

    _play(bus, range(0, 60), np.random.default_rng(1))  # the line sweeps across a 0.5 m object
    h = wait_until(
        lambda: (h := bus.latest_health("detection_trigger")) and h.state == "degraded" and h, 60,
        "the trigger degraded by the full disk",
    )  # fmt: skip
    assert h.rejected.get("store_write", 0) >= 1 and str(db) in h.last_error, (h.rejected, h.last_error)
    assert "waiting" in h.last_error and h.handler_errors == 0
    assert events == []  # nothing is published that is not on disk
    filler.unlink()  # room again: the waiting trigger is stored, then published, once
    wait_until(lambda: [e for e in events if e.revision == 0], 30, "the trigger once the disk has room")
    wait_until(lambda: bus.latest_health("detection_trigger").state == "running", 30, "running again")
    sub.undeclare()
    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        stored = con.execute("SELECT trigger_id FROM trigger_events WHERE revision = 0").fetchall()
    finally:
        con.close()
    assert [e.trigger_id for e in events if e.revision == 0] == [r[0] for r in stored]
    print(f"refused {h.rejected['store_write']} time(s) while full; then 1 trigger stored and published")
