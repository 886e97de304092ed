"""The mapper's SQLite store: WAL, batched commits, idempotent pings, dives, restart, a SIGKILL after
commit, and a version-1 file migrated."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import FlsightError
from services.common.heightgrid import HeightGrid
from services.seafloor_mapper.store import MapStore, StoreError, StoreInputError

REPO = Path(__file__).resolve().parents[2]


def scanline(seq: int, k: int = 24, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ping's line across track at north 0.05·seq: heights 0 except a 0.3 m object in the middle."""
    rng = np.random.default_rng([seed, seq])
    east = np.linspace(-0.6, 0.6, k)
    h = np.where(np.abs(east) < 0.2, 0.3, 0.0) + rng.normal(0.0, 0.003, k)
    pts = np.column_stack([np.full(k, 0.05 * seq + 0.01), east, 4.0 - h])
    return pts, h, np.arange(k)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_wal_tables_and_indexes(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path):
        pass
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    names = {r[0] for r in db.execute("SELECT name FROM sqlite_master")}
    assert {"meta", "scanlines", "points", "cells", "points_by_ne", "points_by_line"} <= names
    plan = " ".join(
        str(r) for r in db.execute("EXPLAIN QUERY PLAN SELECT * FROM points WHERE n >= 1 AND n < 2 AND e < 3")
    )
    assert "points_by_ne" in plan  # a region query uses the index, not a scan


def test_commits_every_n_lines_every_t_seconds_and_on_commit():
    clock = Clock()
    store = MapStore(":memory:", commit_every_lines=3, commit_every_s=2.0, clock=clock)
    got = [store.add_scanline(s, 1000 + s, *scanline(s)).committed for s in range(3)]
    assert got == [(), (), (0, 1, 2)]  # the third line completes a batch
    assert store.last_ping_seq() == 2 and store.pending == ()
    assert store.add_scanline(3, 1003, *scanline(3)).committed == ()
    clock.t = 1.9
    assert store.commit_if_due() == ()
    clock.t = 2.0
    assert store.commit_if_due() == (3,)  # the oldest pending line is 2 s old
    store.add_scanline(4, 1004, *scanline(4))
    assert store.pending == (4,) and store.last_ping_seq() == 3
    assert store.commit() == (4,) and store.commit() == ()
    assert store.close() == () and store.close() == ()
    with pytest.raises(StoreError):
        store.has_ping(4)


def test_a_ping_is_stored_once(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, commit_every_lines=100) as store:
        assert store.add_scanline(7, 70, *scanline(7)).stored
        assert not store.add_scanline(7, 70, *scanline(7, seed=1)).stored  # still pending: refused
    with MapStore(path) as store:
        assert not store.add_scanline(7, 70, *scanline(7)).stored  # committed: refused
        assert store.add_scanline(8, 80, np.empty((0, 3)), np.empty(0)).stored  # an empty line counts
        seqs, stamps, n = store.scanlines()
        np.testing.assert_array_equal(seqs, [7, 8])
        np.testing.assert_array_equal(n, [24, 0])
        pts, h, ps, beams = store.points()
        assert pts.shape == (24, 3) and np.all(ps == 7)
        np.testing.assert_array_equal(beams, np.arange(24))
        np.testing.assert_allclose(h, scanline(7)[1])  # the first copy, not the second


def test_restarted_store_rebuilds_the_same_grid_and_answers_region_queries(tmp_path):
    path = tmp_path / "map.db"
    live = HeightGrid(0.05)
    with MapStore(path, commit_every_lines=5) as store:
        for s in range(40):
            pts, h, beams = scanline(s)
            live.add(pts, h, store.add_scanline(s, 10 * s, pts, h, beams).line)
        store.save_cells(live.cells(), live.cell_size_m)
    with MapStore(path) as store:
        assert store.last_ping_seq() == 39
        rebuilt = store.load_grid()
        a, b = live.cells(), rebuilt.cells()
        for name in ("north", "east", "top_height", "count", "support", "lines", "max_height"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert rebuilt.summary() == live.summary()
        saved, cell = store.load_cells()
        assert cell == 0.05
        for name in ("i", "j", "top_height", "count", "support", "lines"):
            np.testing.assert_array_equal(getattr(a, name), getattr(saved, name), err_msg=name)
        q_db, q_mem = store.query_region(0.5, 1.0, -0.1, 0.3), live.query_region(0.5, 1.0, -0.1, 0.3)
        assert len(q_db) == len(q_mem) > 0
        np.testing.assert_array_equal(q_db.points_ned, q_mem.points_ned)
        np.testing.assert_array_equal(q_db.ping_seq, q_mem.ping_seq)
        assert abs(rebuilt.summary()["max_height"] - 0.3) < 0.02
        # carries on where it stopped
        assert store.add_scanline(40, 400, *scanline(40)).stored


WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from services.seafloor_mapper.store import MapStore
    store = MapStore(sys.argv[1], commit_every_lines=1000, commit_every_s=1e9)
    for s in range(30):
        k = 48
        pts = np.column_stack([np.full(k, 0.05 * s), np.linspace(-1, 1, k), np.full(k, 4.0)])
        store.add_scanline(s, 1000 + s, pts, np.full(k, 0.01 * s), np.arange(k))
    committed = store.commit()
    print("committed", len(committed), flush=True)
    for s in range(30, 35):  # written, never committed: never published
        store.add_scanline(s, 1000 + s, np.zeros((4, 3)), np.zeros(4))
    print("pending", flush=True)
    time.sleep(60)
    """
)


def test_nothing_committed_is_lost_when_the_writer_is_sigkilled(tmp_path):
    path = tmp_path / "map.db"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().split() == ["committed", "30"]
        assert proc.stdout.readline().strip() == "pending"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with MapStore(path) as store:
        assert store.last_ping_seq() == 29
        seqs, stamps, n = store.scanlines()
        np.testing.assert_array_equal(seqs, np.arange(30))
        np.testing.assert_array_equal(stamps, 1000 + np.arange(30))
        pts, h, ps, _ = store.points()
        np.testing.assert_array_equal(np.bincount(ps), n)  # every committed line whole, nothing partial
        assert pts.shape == (30 * 48, 3)
        assert store.add_scanline(30, 1030, np.zeros((1, 3)), np.zeros(1)).stored  # the lost ping maps anew


@pytest.mark.parametrize(
    "bad",
    [
        lambda s: s.add_scanline(0, 0, np.zeros((3, 2)), np.zeros(3)),
        lambda s: s.add_scanline(0, 0, np.zeros((3, 3)), np.zeros(2)),
        lambda s: s.add_scanline(0, 0, np.zeros((2, 3)), np.zeros(2), beams=[1, 2, 3]),
        lambda s: s.add_scanline(0, 0, np.array([[0.0, np.nan, 1.0]]), np.zeros(1)),
        lambda s: s.add_scanline(-1, 0, np.zeros((1, 3)), np.zeros(1)),
        lambda s: MapStore(":memory:", commit_every_lines=0),
        lambda s: MapStore(":memory:", synchronous="OFF"),
    ],
)
def test_bad_input_raises_a_typed_error(bad):
    with MapStore(":memory:") as store:
        with pytest.raises(StoreInputError) as info:
            bad(store)
        assert isinstance(info.value, FlsightError)
        assert store.scanlines()[0].size == 0  # nothing half-written


def test_a_foreign_file_or_another_schema_version_is_refused(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="junk.db"):
        MapStore(junk)
    newer = tmp_path / "newer.db"
    with MapStore(newer):
        pass
    db = sqlite3.connect(newer)
    db.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    db.commit()
    db.close()
    with pytest.raises(StoreError, match="schema version 99"):
        MapStore(newer)


def test_a_second_dive_is_stored_beside_the_first_and_maps_as_configured(tmp_path):
    path = tmp_path / "map.db"
    with MapStore(path, dive="d1") as store:
        for s in range(10):
            assert store.add_scanline(s, 100 + s, *scanline(s)).stored
    # the next dive's pings start from 0 again: stored, not taken for the first dive's
    with MapStore(path, dive="d2") as store:
        assert store.last_ping_seq() is None and not store.has_ping(3)
        lines = [store.add_scanline(s, 900 + s, *scanline(s, seed=2)).line for s in range(6)]
        assert len(set(lines)) == 6
        assert not store.add_scanline(2, 902, *scanline(2)).stored  # within a dive, still once
        assert [(d.dive, d.lines, d.first_stamp_ns, d.last_stamp_ns) for d in store.dives()] == [
            ("d1", 10, 100, 109),
            ("d2", 6, 900, 905),
        ]
        assert store.scanlines()[0].size == 16 and store.scanlines("this")[0].size == 6
        np.testing.assert_array_equal(store.scanlines("d1")[1], 100 + np.arange(10))
        everything, this = store.load_grid(), store.load_grid(dives="this")
        assert everything.summary()["frames"] == 16 and this.summary()["frames"] == 6
        assert everything.summary()["points"] == 16 * 24 and this.summary()["points"] == 6 * 24
        pts, h, ps, _ = store.points("this")
        assert pts.shape == (6 * 24, 3) and sorted(set(ps.tolist())) == list(range(6))
        assert len(store.query_region(-1, 10, -1, 1, dives="d1")) == 10 * 24
    with MapStore(path, dive="d1") as store:  # a restart of the first dive carries on where it stopped
        assert store.last_ping_seq() == 9 and not store.add_scanline(9, 109, *scanline(9)).stored


def test_a_version_1_file_is_migrated_with_its_lines_kept(tmp_path):
    path = tmp_path / "v1.db"
    db = sqlite3.connect(path)
    db.executescript(
        """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        INSERT INTO meta VALUES ('schema_version', '1');
        CREATE TABLE scanlines (ping_seq INTEGER PRIMARY KEY, stamp_ns INTEGER NOT NULL,
            n_points INTEGER NOT NULL);
        CREATE TABLE points (ping_seq INTEGER NOT NULL, beam INTEGER NOT NULL,
            n REAL NOT NULL, e REAL NOT NULL, d REAL NOT NULL, height REAL NOT NULL);
        CREATE INDEX points_by_ne ON points (n, e);
        CREATE INDEX points_by_ping ON points (ping_seq);
        CREATE TABLE cells (i INTEGER NOT NULL, j INTEGER NOT NULL, north REAL NOT NULL,
            east REAL NOT NULL, top REAL, count INTEGER NOT NULL, support INTEGER NOT NULL,
            lines INTEGER NOT NULL, max_height REAL, PRIMARY KEY (i, j)) WITHOUT ROWID;
        """
    )
    for s in range(5):
        pts, h, beams = scanline(s)
        db.execute("INSERT INTO scanlines VALUES (?, ?, ?)", (s, 10 * s, len(h)))
        db.executemany(
            "INSERT INTO points VALUES (?,?,?,?,?,?)",
            [(s, int(b), *map(float, p), float(x)) for p, x, b in zip(pts, h, beams, strict=True)],
        )
    db.commit()
    db.close()
    with MapStore(path, dive="new") as store:
        assert [(d.dive, d.lines) for d in store.dives()] == [("v1", 5)]
        pts, h, ps, beams = store.points()
        assert pts.shape == (5 * 24, 3) and np.array_equal(np.bincount(ps), [24] * 5)
        np.testing.assert_allclose(h[:24], scanline(0)[1])
        assert store.add_scanline(0, 5000, *scanline(0)).stored  # the new dive's ping 0 is its own
    db = sqlite3.connect(path)
    assert db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == "3"
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_a_version_2_file_gains_the_sigma_columns_and_keeps_its_points(tmp_path):
    """Issue 15 item 7: a map written before σ (schema 2) opens, its points and cells with σ unknown
    (NaN), and the lines stored after carry theirs into the rebuilt grid and the saved cells."""
    path = tmp_path / "v2.db"
    db = sqlite3.connect(path)
    db.executescript(
        """
        CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
        INSERT INTO meta VALUES ('schema_version', '2');
        CREATE TABLE scanlines (
            line INTEGER PRIMARY KEY, dive TEXT NOT NULL, ping_seq INTEGER NOT NULL,
            stamp_ns INTEGER NOT NULL, n_points INTEGER NOT NULL, UNIQUE (dive, ping_seq));
        CREATE TABLE points (
            line INTEGER NOT NULL, beam INTEGER NOT NULL,
            n REAL NOT NULL, e REAL NOT NULL, d REAL NOT NULL, height REAL NOT NULL);
        CREATE TABLE cells (
            i INTEGER NOT NULL, j INTEGER NOT NULL, north REAL NOT NULL, east REAL NOT NULL, top REAL,
            count INTEGER NOT NULL, support INTEGER NOT NULL, lines INTEGER NOT NULL, max_height REAL,
            PRIMARY KEY (i, j)) WITHOUT ROWID;
        INSERT INTO cells VALUES (1, 2, 0.15, 0.25, 0.3, 4, 3, 3, 0.35);
        """
    )
    pts, h, beams = scanline(0)
    db.execute("INSERT INTO scanlines VALUES (1, 'd1', 0, 0, ?)", (len(h),))
    db.executemany(
        "INSERT INTO points VALUES (?,?,?,?,?,?)",
        [(1, int(b), *map(float, p), float(x)) for p, x, b in zip(pts, h, beams, strict=True)],
    )
    db.commit()
    db.close()
    with MapStore(path, dive="d1") as store:
        cells, _ = store.load_cells()
        assert cells.top_height[0] == 0.3 and np.isnan(cells.top_sigma[0])
        pts1, h1, beams1 = scanline(1)
        sig = np.linspace(0.01, 0.05, len(h1))
        assert store.add_scanline(1, 100, pts1, h1, beams1, sig).stored
        store.commit()
        grid = store.load_grid(0.1, min_support=1)
        cells = grid.cells()
        ok = np.isfinite(cells.top_sigma)
        assert ok.any() and set(np.round(cells.top_sigma[ok], 6)) <= set(np.round(sig, 6))
        store.save_cells(cells, 0.1)
        store.commit()
        back, _ = store.load_cells()
        saved = {(int(i), int(j)): v for i, j, v in zip(back.i, back.j, back.top_sigma, strict=True)}
        assert len(saved) == len(cells) + 1 and np.isnan(saved.pop((1, 2)))  # the old cell, kept
        got = np.array([saved[(int(i), int(j))] for i, j in zip(cells.i, cells.j, strict=True)])
        np.testing.assert_array_equal(got, cells.top_sigma)
        with pytest.raises(StoreInputError, match="sigmas_m must be finite and >= 0"):
            store.add_scanline(2, 200, pts1, h1, beams1, -sig)
    db = sqlite3.connect(path)
    assert db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == "3"
    assert db.execute("SELECT COUNT(*) FROM points WHERE height_sigma IS NULL").fetchone()[0] == len(h)
