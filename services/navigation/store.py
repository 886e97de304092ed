"""Navigation's durable state: the newest node of dead reckoning in a one-row SQLite table (WAL), so that
a navigation process killed within a dive (``kill -9``, a crash the launcher restarts) carries on where it
was instead of at the origin, which moved the map and doubled its objects.

The contract with the service shell
    1. After each accepted DVL sample (every ``state_every_dvl`` of them) the shell calls
       ``store.save(dive_id, navigator.snapshot())``: one row upserted and committed (autocommit). With
       ``synchronous=NORMAL`` (the default here) a committed row survives a killed process; a power cut
       may lose the last few, which only makes the gap of the next resume longer.
    2. A new process reads :meth:`NavStateStore.load` and asks :func:`decide_resume` whether to resume:
       only a state of the *same* dive (``settings.dive_id``, one per ``flsight up``) written no longer
       than ``max_age_s`` ago is handed to ``Navigator.resume``; the decision says which and why.

The file (schema version 1)
    ``meta(key, value)``: ``kind`` = ``flsight.navigation.state`` (so no other flsight database, such as
    a map, is ever taken for, or written as, a navigation state), ``schema_version``.
    ``nav_state(id = 1, dive_id, stamp_ns, written_ns, north, east, down, sigma_m, snapshot)``: the one
    row. ``stamp_ns``: UTC ns the state is valid at (measurement time); ``written_ns``: UTC ns of the
    write (wall clock, for the age); ``north/east/down`` (m) and ``sigma_m`` (horizontal 1-σ, m, without
    the distance term) for a human with ``sqlite3``; ``snapshot``: JSON of
    :class:`~services.navigation.core.NavSnapshot` (floats as their shortest exact repr; its geodetic
    origin, ``origin_lat_deg``/``origin_lon_deg``, may be absent: rows written before it existed, read
    as "no origin known").

Single writer (the navigation service). No transport is imported.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Literal

from schemas.errors import FlsightError

from .core import NavSnapshot, horizontal_sigma_m

__all__ = [
    "KIND",
    "SCHEMA_VERSION",
    "NavStateStoreError",
    "StoredState",
    "ResumeDecision",
    "NavStateStore",
    "decide_resume",
    "format_stamp",
]

KIND = "flsight.navigation.state"
SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS nav_state (
    id INTEGER PRIMARY KEY CHECK (id = 1), dive_id TEXT NOT NULL, stamp_ns INTEGER NOT NULL,
    written_ns INTEGER NOT NULL, north REAL NOT NULL, east REAL NOT NULL, down REAL NOT NULL,
    sigma_m REAL NOT NULL, snapshot TEXT NOT NULL);
"""
_UPSERT = """
INSERT INTO nav_state (id, dive_id, stamp_ns, written_ns, north, east, down, sigma_m, snapshot)
VALUES (1, ?, ?, ?, ?, ?, ?, ?, ?)
ON CONFLICT (id) DO UPDATE SET dive_id = excluded.dive_id, stamp_ns = excluded.stamp_ns,
    written_ns = excluded.written_ns, north = excluded.north, east = excluded.east,
    down = excluded.down, sigma_m = excluded.sigma_m, snapshot = excluded.snapshot
"""
_FIELDS = tuple(f.name for f in fields(NavSnapshot))
_REQUIRED = tuple(f.name for f in fields(NavSnapshot) if f.default is MISSING)


class NavStateStoreError(FlsightError):
    """The navigation state file cannot be used: corrupt, another kind of file (a map, say), another
    schema version, or a disk/lock error. The message names the file; move it aside or point
    ``state_path`` at a new one (navigation then starts from the origin)."""


@dataclass(frozen=True, slots=True)
class StoredState:
    """The row of a state file: the dive that wrote it, when (``written_ns``, UTC ns, wall clock) and
    the :class:`~services.navigation.core.NavSnapshot` itself."""

    dive_id: str
    written_ns: int
    snapshot: NavSnapshot


@dataclass(frozen=True, slots=True)
class ResumeDecision:
    """Whether a new process resumes: ``snapshot`` to hand to ``Navigator.resume`` (None: start from the
    origin); ``reason``; ``message``: one line for the log, saying which state and why."""

    snapshot: NavSnapshot | None
    reason: Literal["resume", "no_state", "other_dive", "too_old"]
    message: str


def format_stamp(stamp_ns: int) -> str:
    """A UTC-ns stamp as ISO 8601 with milliseconds, e.g. ``2026-01-01T00:00:05.200Z``."""
    s, ns = divmod(int(stamp_ns), 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(s)) + f".{ns // 1_000_000:03d}Z"


def decide_resume(
    stored: StoredState | None, dive_id: str, max_age_s: float, now_ns: int | None = None
) -> ResumeDecision:
    """Resume only from a state of this dive written at most ``max_age_s`` (s, wall clock) before
    ``now_ns`` (UTC ns, default now). A state from another dive, or too old, is not resumed."""
    if stored is None:
        return ResumeDecision(None, "no_state", "no stored navigation state: starting from the origin")
    snap = stored.snapshot
    what = f"the stored state at {format_stamp(snap.stamp_ns)} (dive {stored.dive_id})"
    if stored.dive_id != dive_id:
        return ResumeDecision(
            None, "other_dive", f"not resuming {what}: this is dive {dive_id}; starting from the origin"
        )
    now = time.time_ns() if now_ns is None else int(now_ns)
    age_s = (now - stored.written_ns) * 1e-9
    if age_s > max_age_s:
        return ResumeDecision(
            None,
            "too_old",
            f"not resuming {what}: written {age_s:.1f} s ago, more than resume_max_age_s = {max_age_s:g} s; "
            "starting from the origin",
        )
    return ResumeDecision(
        snap, "resume", f"resuming {what}, written {age_s:.1f} s ago, at the next DVL sample"
    )


class NavStateStore:
    """The navigation state of one vehicle in the SQLite file ``path`` (created if missing).

    ``synchronous``: SQLite's ``NORMAL`` (a committed row survives a killed process; the default) or
    ``FULL`` (also a power cut, at an fsync per write). ``path=":memory:"`` gives a throw-away store for
    tests. Raises :class:`NavStateStoreError`, naming the file, for anything it cannot use.
    """

    def __init__(self, path: str | Path, *, synchronous: str = "NORMAL") -> None:
        if synchronous.upper() not in ("FULL", "NORMAL"):
            raise NavStateStoreError(f"{path}: synchronous must be 'FULL' or 'NORMAL', got {synchronous!r}")
        self.path = Path(path)
        self._db: sqlite3.Connection | None = None
        try:
            self._db = sqlite3.connect(str(path), isolation_level=None)  # autocommit: each save commits
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if tables and "meta" not in tables:
                raise NavStateStoreError(
                    f"{self.path}: not a flsight navigation state file (it holds tables {sorted(tables)}); "
                    "move it aside or set navigation.state_path to another file"
                )
            kind = version = None
            if "meta" in tables:
                kind = self._meta("kind")
                version = self._meta("schema_version")
                if kind != KIND:
                    raise NavStateStoreError(
                        f"{self.path}: not a flsight navigation state file (kind {kind!r}, tables "
                        f"{sorted(tables)}); move it aside or set navigation.state_path to another file"
                    )
                if version is None or int(version) != SCHEMA_VERSION:
                    raise NavStateStoreError(
                        f"{self.path}: navigation state schema version {version}, this flsight reads "
                        f"{SCHEMA_VERSION}; move it aside (navigation then starts from the origin)"
                    )
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal" and str(path) != ":memory:":
                raise NavStateStoreError(f"{self.path}: SQLite refused the WAL journal (got {mode!r})")
            self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            if kind is None:  # a new file: tables and kind in one transaction, never half a file
                self._db.execute("BEGIN IMMEDIATE")
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        self._db.execute(statement)
                self._db.executemany(
                    "INSERT OR IGNORE INTO meta (key, value) VALUES (?, ?)",
                    [("kind", KIND), ("schema_version", str(SCHEMA_VERSION))],
                )
                self._db.execute("COMMIT")
        except NavStateStoreError:
            self._close_quietly()
            raise
        except (sqlite3.Error, ValueError) as exc:
            self._close_quietly()
            raise NavStateStoreError(f"{self.path}: cannot open as a navigation state file: {exc}") from exc

    # -- lifecycle ------------------------------------------------------------------------------

    def __enter__(self) -> NavStateStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None

    def _close_quietly(self) -> None:
        try:
            self.close()
        except sqlite3.Error:
            self._db = None

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise NavStateStoreError(f"{self.path}: the store is closed")
        return self._db

    def _meta(self, key: str) -> str | None:
        row = self._conn().execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    # -- the row --------------------------------------------------------------------------------

    def save(self, dive_id: str, snapshot: NavSnapshot, written_ns: int | None = None) -> None:
        """Upsert the state of ``dive_id`` and commit. ``written_ns``: UTC ns of the write (default now)."""
        p = snapshot.position_ned
        c = snapshot.covariance
        sigma = horizontal_sigma_m([c[0], c[1], c[2], c[6], c[7], c[8], c[12], c[13], c[14]])
        body = json.dumps({f: getattr(snapshot, f) for f in _FIELDS}, separators=(",", ":"), allow_nan=False)
        now = time.time_ns() if written_ns is None else int(written_ns)
        try:
            self._conn().execute(
                _UPSERT,
                (dive_id, int(snapshot.stamp_ns), now, float(p[0]), float(p[1]), float(p[2]), sigma, body),
            )
        except sqlite3.Error as exc:
            raise NavStateStoreError(f"{self.path}: cannot write the navigation state: {exc}") from exc

    def load(self) -> StoredState | None:
        """The stored state (None when the file holds none). A row that does not make a
        :class:`~services.navigation.core.NavSnapshot` raises :class:`NavStateStoreError`."""
        try:
            row = (
                self._conn()
                .execute("SELECT dive_id, written_ns, snapshot FROM nav_state WHERE id = 1")
                .fetchone()
            )
        except sqlite3.Error as exc:
            raise NavStateStoreError(f"{self.path}: cannot read the navigation state: {exc}") from exc
        if row is None:
            return None
        dive_id, written_ns, body = row
        try:
            data = json.loads(body)
            # a row written before the origin fields existed has none: the origin is then unknown
            if not isinstance(data, dict) or not set(_REQUIRED) <= set(data) <= set(_FIELDS):
                raise ValueError(f"expected the fields {list(_FIELDS)}")
            snap = NavSnapshot(
                stamp_ns=data["stamp_ns"],
                position_ned=tuple(data["position_ned"]),
                R_world_body=tuple(data["R_world_body"]),
                velocity_body=tuple(data["velocity_body"]),
                velocity_valid=bool(data["velocity_valid"]),
                bottom_lock=bool(data["bottom_lock"]),
                last_velocity_ns=data["last_velocity_ns"],
                distance_m=float(data["distance_m"]),
                covariance=tuple(data["covariance"]),
                origin_lat_deg=data.get("origin_lat_deg"),
                origin_lon_deg=data.get("origin_lon_deg"),
            ).check()
            if not isinstance(dive_id, str) or not isinstance(written_ns, int):
                raise ValueError(f"dive_id {dive_id!r} / written_ns {written_ns!r} of the wrong type")
        except (ValueError, TypeError, KeyError) as exc:
            raise NavStateStoreError(
                f"{self.path}: the stored navigation state is malformed ({exc}); move the file aside"
            ) from exc
        return StoredState(dive_id, written_ns, snap)
