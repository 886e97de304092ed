"""The mapper's durable store: every scan line's points in an embedded SQLite database (WAL, batched).

Dives. A store is opened for one dive (``MapStore(path, dive=settings.dive_id)``, see
:mod:`services.common.dive`): every line is keyed by ``(dive, ping_seq)``. A second dive on the same
file is stored beside the first (a new ``flsight up`` is never taken for a replay of the last one), and
:meth:`MapStore.load_grid` rebuilds the map of every dive (``dives="all"``, the same site another day)
or of this one only (``dives="this"``, a new map in the same file).

The contract with the service shell ("nothing published is lost when the process is killed")
    1. ``outcome = store.add_scanline(ping_seq, stamp_ns, points_ned, heights_m, beams)`` writes the
       line into the open transaction. A ping already stored in this dive (committed or pending) is not
       stored again: ``outcome.stored`` is False (idempotent on ``(dive, ping_seq)``, so a replay or a
       restart within a dive cannot double it). ``outcome.line`` is the stored line's id, unique in the
       file across dives: the id the height grid knows the line by.
    2. The store commits by itself every ``commit_every_lines`` new lines or when the oldest pending line
       is ``commit_every_s`` old (checked at each call of ``add_scanline`` and ``commit_if_due``), and on
       :meth:`MapStore.commit` / :meth:`MapStore.close`. Every call returns the ``ping_seq`` values it made
       durable (``outcome.committed``, or the tuple ``commit()`` returns).
    3. The shell publishes a scan line **only once its ping_seq has come back as committed**. Whatever
       was published is then on disk: a SIGKILL after ``commit()`` returns loses nothing (with
       ``synchronous="FULL"``, the default, not even a power cut does; ``"NORMAL"`` survives a killed
       process but may lose the last commits to a power cut). Lines still pending when the process dies
       were never published, and the ping will be mapped again when it is replayed.
    4. A restarted mapper opens the same file with the same dive: :meth:`MapStore.last_ping_seq` says
       where this dive stopped, :meth:`MapStore.load_grid` rebuilds the
       :class:`~services.common.heightgrid.HeightGrid` from the points (the authoritative record),
       :meth:`MapStore.load_cells` reads the last saved grid.

The file (schema version 3)
    ``meta(key, value)``: ``schema_version``, ``cell_size_m`` of the saved cells, ``map_cell_size_m``:
    the cell of the map's height grid (issue 15 item 3: derived from the sonar's footprint at the first
    ping, :func:`~services.seafloor_mapper.planning.footprint_cell_size`), claimed once by
    :meth:`MapStore.claim_cell_size` and kept by every later run and dive on the file. The points are the
    record and have no cell; the key says which grid they are mapped on, so that a restart or a second
    dive rebuilds and extends the same grid, and a mapper configured for another cell is refused
    (:class:`CellSizeMismatch`) rather than silently building a different map from the same file.
    A file without the key (written before it) takes the first cell claimed. ``map_upper_tolerance_m``:
    the grid statistic's upper tolerance the last mapper confirmed with (``none`` for none), so that a
    reader (an export, a report) rebuilds the grid the mapper published.
    ``scanlines(line PRIMARY KEY, dive, ping_seq, stamp_ns, n_points)``: one row per ping (UTC ns stamp),
    ``(dive, ping_seq)`` unique.
    ``points(line, beam, n, e, d, height, height_sigma)``: world NED metres, the height above the local
    seafloor and its 1-σ (m; NULL: not known); indexes on ``(n, e)`` for region queries and on ``line``.
    ``cells(i, j, north, east, top, count, support, lines, max_height, top_sigma)``: the grid as the
    mapper last saved it (:meth:`MapStore.save_cells`), keyed by cell index; ``top`` NULL where
    unconfirmed, ``top_sigma`` its σ (NULL where unknown).
    A version-1 file (before dives: lines keyed by ``ping_seq`` alone) is migrated in place when opened,
    its lines becoming dive ``LEGACY_DIVE``; a version-2 file (before σ) gains the two σ columns, NULL
    for what it holds.

Single writer (the mapper), any number of readers (WAL lets an exporter read while the mapper writes).
No transport is imported.
"""

from __future__ import annotations

import math
import os
import sqlite3
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from schemas.errors import FlsightError
from services.common.heightgrid import HeightGrid, MapCells, RegionPoints

__all__ = [
    "StoreError", "StoreInputError", "StoreWriteError", "CellSizeMismatch",
    "AddOutcome", "MapStore", "DiveInfo", "SCHEMA_VERSION",
]  # fmt: skip

SCHEMA_VERSION = 3
LEGACY_DIVE = "v1"  # the dive that the lines of a version-1 file (before dives) belong to
_READ_BATCH = 100_000  # rows fetched at a time when a whole table is read

# version 1 -> 2: lines keyed by (dive, ping_seq), points by the line's id (the old ping_seq)
_MIGRATE_1 = f"""
ALTER TABLE scanlines RENAME TO scanlines_v1;
ALTER TABLE points RENAME TO points_v1;
DROP INDEX IF EXISTS points_by_ping;
DROP INDEX IF EXISTS points_by_ne;
CREATE TABLE scanlines (
    line INTEGER PRIMARY KEY, dive TEXT NOT NULL, ping_seq INTEGER NOT NULL,
    stamp_ns INTEGER NOT NULL, n_points INTEGER NOT NULL, UNIQUE (dive, ping_seq));
INSERT INTO scanlines (line, dive, ping_seq, stamp_ns, n_points)
    SELECT ping_seq, '{LEGACY_DIVE}', ping_seq, stamp_ns, n_points FROM scanlines_v1;
CREATE TABLE points (
    line INTEGER NOT NULL, beam INTEGER NOT NULL,
    n REAL NOT NULL, e REAL NOT NULL, d REAL NOT NULL, height REAL NOT NULL);
INSERT INTO points (line, beam, n, e, d, height)
    SELECT ping_seq, beam, n, e, d, height FROM points_v1 ORDER BY rowid;
DROP TABLE scanlines_v1;
DROP TABLE points_v1;
UPDATE meta SET value = '2' WHERE key = 'schema_version';
"""

# version 2 -> 3 (issue 15 item 7): each point's height σ, each saved cell's top σ (NULL: not known);
# a file without a cells table gets it from _SCHEMA, with the column
_MIGRATE_2_POINTS = "ALTER TABLE points ADD COLUMN height_sigma REAL;"
_MIGRATE_2_CELLS = "ALTER TABLE cells ADD COLUMN top_sigma REAL;"
_MIGRATE_2_DONE = "UPDATE meta SET value = '3' WHERE key = 'schema_version';"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS scanlines (
    line INTEGER PRIMARY KEY, dive TEXT NOT NULL, ping_seq INTEGER NOT NULL,
    stamp_ns INTEGER NOT NULL, n_points INTEGER NOT NULL, UNIQUE (dive, ping_seq));
CREATE TABLE IF NOT EXISTS points (
    line INTEGER NOT NULL, beam INTEGER NOT NULL,
    n REAL NOT NULL, e REAL NOT NULL, d REAL NOT NULL, height REAL NOT NULL, height_sigma REAL);
CREATE INDEX IF NOT EXISTS points_by_ne ON points (n, e);
CREATE INDEX IF NOT EXISTS points_by_line ON points (line);
CREATE TABLE IF NOT EXISTS cells (
    i INTEGER NOT NULL, j INTEGER NOT NULL, north REAL NOT NULL, east REAL NOT NULL, top REAL,
    count INTEGER NOT NULL, support INTEGER NOT NULL, lines INTEGER NOT NULL, max_height REAL,
    top_sigma REAL, PRIMARY KEY (i, j)) WITHOUT ROWID;
"""


def _upper_text(upper_tolerance_m: float | None) -> str:
    return "none" if upper_tolerance_m is None else repr(float(upper_tolerance_m))


def _unwritable(path: Path) -> str:
    """Why ``path`` cannot be written, as a clause for an error message ('' if no reason is seen)."""
    where = path if path.exists() else path.parent
    try:
        if os.statvfs(where).f_flag & os.ST_RDONLY:
            return f" (the file system of {where} is mounted read-only)"
    except OSError as exc:
        return f" ({where}: {exc.strerror})"
    if not os.access(where, os.W_OK):
        return f" (no write permission on {where})"
    return ""


class StoreError(FlsightError):
    """The map database cannot be used (not a flsight map, another schema version, disk or lock error).

    The message names the file; move a foreign or corrupt file aside, or point the mapper at a new path.
    """


class StoreInputError(StoreError, ValueError):
    """A scan line handed to the store is malformed (shape, non-finite value, negative ping_seq)."""


class StoreWriteError(StoreError):
    """Writing or committing failed (disk full, a read-only file system, an I/O error). The open
    transaction was rolled back: the lines it held, ``lost`` (their ping_seq values), are not durable and
    must not be published; everything committed before is intact, and the store takes new lines again
    as soon as the disk does."""

    def __init__(self, message: str, lost: tuple[int, ...]) -> None:
        super().__init__(message)
        self.lost = lost


class CellSizeMismatch(StoreError):
    """The map file's grid has another cell than the one asked for (``stored_m``, ``asked_m``, m).

    Its points would be mapped on a different grid than every earlier run's: configure the file's cell
    (or ``cell_size_m: auto``, which adopts it), or start a new map file."""

    def __init__(self, message: str, stored_m: float, asked_m: float) -> None:
        super().__init__(message)
        self.stored_m = stored_m
        self.asked_m = asked_m


@dataclass(frozen=True)
class AddOutcome:
    """What :meth:`MapStore.add_scanline` did: ``stored`` False when the ping was already in this dive;
    ``line`` the stored line's id (unique in the file; None when not stored); ``committed``: the
    ping_seq values this call made durable (publish those, and only those)."""

    stored: bool
    committed: tuple[int, ...]
    line: int | None = None


@dataclass(frozen=True)
class DiveInfo:
    """One dive in a map file: its id, how many lines it stored, and the UTC ns stamps of its first and
    last ones."""

    dive: str
    lines: int
    first_stamp_ns: int
    last_stamp_ns: int


class MapStore:
    """Scan lines and grid cells of one map in the SQLite file ``path`` (created if missing), written
    for the dive ``dive`` (see the module docstring).

    ``commit_every_lines`` (>= 1) and ``commit_every_s`` (s, > 0) batch the transactions (see the module
    docstring); ``synchronous`` is SQLite's ``FULL`` (durable through a power cut) or ``NORMAL`` (through a
    killed process); ``clock`` returns seconds (monotonic) and is replaceable in tests. Use as a context
    manager, or call :meth:`close`, which commits. ``path=":memory:"`` gives a throw-away store (no WAL,
    nothing durable) for tests. ``must_exist`` refuses a missing file (StoreError) instead of creating it.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        dive: str = "local",
        commit_every_lines: int = 20,
        commit_every_s: float = 1.0,
        synchronous: str = "FULL",
        clock: Callable[[], float] = time.monotonic,
        must_exist: bool = False,
    ) -> None:
        if int(commit_every_lines) < 1:
            raise StoreInputError(f"commit_every_lines must be >= 1, got {commit_every_lines!r}")
        if not (math.isfinite(commit_every_s) and commit_every_s > 0):
            raise StoreInputError(f"commit_every_s must be > 0 s, got {commit_every_s!r}")
        if synchronous.upper() not in ("FULL", "NORMAL"):
            raise StoreInputError(f"synchronous must be 'FULL' or 'NORMAL', got {synchronous!r}")
        if not isinstance(dive, str) or not dive:
            raise StoreInputError(f"dive must be a non-empty id, got {dive!r}")
        self.path = Path(path)
        self.dive = dive
        self.commit_every_lines = int(commit_every_lines)
        self.commit_every_s = float(commit_every_s)
        self._clock = clock
        self._pending: list[int] = []
        self._pending_since = 0.0
        try:
            # must_exist (a reader: `flsight map export`): SQLite's mode=rw opens, never creates
            target = f"{self.path.resolve().as_uri()}?mode=rw" if must_exist else str(path)
            self._db = sqlite3.connect(target, isolation_level=None, uri=must_exist)  # explicit transactions
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal" and str(path) != ":memory:":
                raise StoreError(f"{self.path}: SQLite refused the WAL journal (got {mode!r})")
            self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            version = self._stored_version()
            if version == 1:
                self._db.executescript(f"BEGIN IMMEDIATE; {_MIGRATE_1} COMMIT;")
                version = 2
            if version == 2:
                has_cells = self._db.execute(
                    "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'cells'"
                ).fetchone()
                script = _MIGRATE_2_POINTS + (_MIGRATE_2_CELLS if has_cells else "") + _MIGRATE_2_DONE
                self._db.executescript(f"BEGIN IMMEDIATE; {script} COMMIT;")
                version = 3
            elif version is not None and version != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: map schema version {version}, this flsight reads {SCHEMA_VERSION}; "
                    "export it with the flsight that wrote it, or start a new map file"
                )
            self._db.executescript(_SCHEMA)
            if version is None:
                self._db.execute(
                    "INSERT INTO meta (key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
                )
            row = self._db.execute("SELECT MAX(ping_seq) FROM scanlines WHERE dive = ?", (dive,)).fetchone()
        except sqlite3.Error as exc:
            raise StoreError(
                f"{self.path}: cannot open as a flsight map database: {exc}{_unwritable(self.path)}"
            ) from exc
        self._last_committed: int | None = row[0]

    def _stored_version(self) -> int | None:
        """The file's schema version, None for a new (empty) file."""
        has_meta = self._db.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'"
        ).fetchone()
        if not has_meta:
            return None
        row = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        return None if row is None else int(row[0])

    # -- lifecycle ------------------------------------------------------------------------------

    def __enter__(self) -> MapStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> tuple[int, ...]:
        """Commit what is pending and close the file; returns the ping_seq values committed."""
        if self._db is None:
            return ()
        done = self.commit()
        self._db.close()
        self._db = None
        return done

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise StoreError(f"{self.path}: the store is closed")
        return self._db

    @contextmanager
    def snapshot(self) -> Iterator[MapStore]:
        """Reads inside see one state of the file, whatever a mapper commits meanwhile (one WAL read
        transaction): :meth:`points`, :meth:`height_sigmas` and :meth:`scanlines` read one after another
        outside it could each see a different number of lines (a restarted trigger's rebuild did:
        14,784 points against 15,936 σ)."""
        db = self._conn()
        if db.in_transaction:  # this store's own write transaction: its reads see one state already
            yield self
            return
        db.execute("BEGIN")
        try:
            yield self
        finally:
            db.execute("COMMIT")

    def _meta(self, key: str) -> str | None:
        row = self._conn().execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def _begin(self) -> None:
        if not self._conn().in_transaction:
            self._db.execute("BEGIN IMMEDIATE")

    # -- writing --------------------------------------------------------------------------------

    def add_scanline(
        self, ping_seq: int, stamp_ns: int, points_ned, heights_m, beams=None, sigmas_m=None
    ) -> AddOutcome:
        """Store one ping's scan line (in the open transaction; committed as the module docstring says).

        ``ping_seq`` (>= 0) the sonar frame's seq; ``stamp_ns`` its UTC ns stamp; ``points_ned`` ``(K, 3)``
        world NED (m); ``heights_m`` ``(K,)`` above the local seafloor (m); ``beams`` ``(K,)`` beam index
        of each point (-1 if None); ``sigmas_m`` ``(K,)`` each height's 1-σ (m; None or NaN: unknown,
        stored NULL). ``K = 0`` is a valid line (the ping was mapped, nothing stood out).
        """
        p = np.asarray(points_ned, dtype=np.float64)
        h = np.asarray(heights_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise StoreInputError(f"ping {ping_seq}: points_ned must be (K, 3) NED metres, got {p.shape}")
        k = p.shape[0]
        b = np.full(k, -1, dtype=np.int64) if beams is None else np.asarray(beams).astype(np.int64)
        sig = np.full(k, np.nan) if sigmas_m is None else np.asarray(sigmas_m, dtype=np.float64)
        if h.shape != (k,) or b.shape != (k,) or sig.shape != (k,):
            raise StoreInputError(
                f"ping {ping_seq}: heights_m {h.shape}, beams {b.shape} and sigmas_m {sig.shape} must be "
                f"({k},) like points_ned"
            )
        if (sig < 0).any() or np.isinf(sig).any():
            raise StoreInputError(f"ping {ping_seq}: sigmas_m must be finite and >= 0 m (NaN: unknown)")
        if not (np.isfinite(p).all() and np.isfinite(h).all()):
            raise StoreInputError(f"ping {ping_seq}: points_ned and heights_m must be finite")
        if int(ping_seq) < 0:
            raise StoreInputError(f"ping_seq must be >= 0, got {ping_seq}")
        seq = int(ping_seq)
        db = self._conn()
        try:
            self._begin()
            cur = db.execute(
                "INSERT OR IGNORE INTO scanlines (dive, ping_seq, stamp_ns, n_points) VALUES (?, ?, ?, ?)",
                (self.dive, seq, int(stamp_ns), k),
            )
            stored = cur.rowcount == 1
            line = cur.lastrowid if stored else None
            if stored:
                rows = zip(
                    [line] * k,
                    b.tolist(),
                    p[:, 0].tolist(),
                    p[:, 1].tolist(),
                    p[:, 2].tolist(),
                    h.tolist(),
                    [None if math.isnan(v) else v for v in sig.tolist()],
                    strict=True,
                )
                db.executemany(
                    "INSERT INTO points (line, beam, n, e, d, height, height_sigma) VALUES (?,?,?,?,?,?,?)",
                    rows,
                )
                if not self._pending:
                    self._pending_since = self._clock()
                self._pending.append(seq)
        except sqlite3.Error as exc:
            raise self._write_failed(f"cannot store ping {seq}", exc) from exc
        return AddOutcome(stored=stored, committed=self.commit_if_due(), line=line)

    def commit_if_due(self) -> tuple[int, ...]:
        """Commit if ``commit_every_lines`` lines are pending or the oldest is ``commit_every_s`` old.

        Call it from a timer when lines may stop arriving; returns the ping_seq values committed (or ()).
        """
        if self._pending and (
            len(self._pending) >= self.commit_every_lines
            or self._clock() - self._pending_since >= self.commit_every_s
        ):
            return self.commit()
        return ()

    def commit(self) -> tuple[int, ...]:
        """Make everything pending durable now; returns the ping_seq values committed (publish those)."""
        db = self._conn()
        if db.in_transaction:
            try:
                db.execute("COMMIT")
            except sqlite3.Error as exc:
                raise self._write_failed("commit failed", exc) from exc
        done = tuple(self._pending)
        self._pending = []
        if done:
            top = max(done)
            self._last_committed = top if self._last_committed is None else max(self._last_committed, top)
        return done

    def _write_failed(self, what: str, exc: sqlite3.Error) -> StoreWriteError:
        """Roll the open transaction back (if SQLite has not already) and forget what it held."""
        lost = tuple(self._pending)
        self._pending = []
        try:
            if self._db is not None and self._db.in_transaction:
                self._db.execute("ROLLBACK")
        except sqlite3.Error:  # nothing more to undo: the journal keeps the file consistent
            pass
        why = _unwritable(self.path) if str(self.path) != ":memory:" else ""
        return StoreWriteError(
            f"{self.path}: {what}: {exc}{why}; {len(lost)} uncommitted line(s) dropped, the committed map "
            "intact",
            lost,
        )

    def map_cell_size(self) -> float | None:
        """The cell (m) of this file's map grid (meta ``map_cell_size_m``), None before one is claimed."""
        saved = self._meta("map_cell_size_m")
        return None if saved is None else float(saved)

    def claim_cell_size(self, cell_size_m: float, upper_tolerance_m: float | None | str = "keep") -> float:
        """Make ``cell_size_m`` (m, > 0) the cell of this file's map grid, or check that it is.

        The first claim on a file stores it (durable at once when no line is pending, else with those
        lines: before any of them is published). A later claim of the same cell returns it; one of
        another cell raises :class:`CellSizeMismatch` and changes nothing. ``upper_tolerance_m`` (m or
        None; "keep" leaves it) is recorded as the grid statistic's (:class:`HeightGrid`) with an
        accepted claim. Returns the map's cell (m).
        """
        c = float(cell_size_m)
        if not (math.isfinite(c) and c > 0):
            raise StoreInputError(f"cell_size_m must be a positive number of metres, got {cell_size_m!r}")
        saved = self.map_cell_size()
        if upper_tolerance_m != "keep" and upper_tolerance_m is not None and not (
            math.isfinite(float(upper_tolerance_m)) and float(upper_tolerance_m) >= 0
        ):
            raise StoreInputError(f"upper_tolerance_m must be >= 0 m or None, got {upper_tolerance_m!r}")
        if saved is not None:
            if not math.isclose(saved, c, rel_tol=1e-9, abs_tol=1e-12):
                raise CellSizeMismatch(
                    f"{self.path}: the map in this file is on a {saved:g} m grid, this mapper asks for "
                    f"{c:g} m; set cell_size_m to {saved:g} (or auto, which adopts the file's), or map into "
                    "a new file",
                    saved,
                    c,
                )
        upper = self._meta("map_upper_tolerance_m")
        if saved is not None and (upper_tolerance_m == "keep" or upper == _upper_text(upper_tolerance_m)):
            return saved
        try:
            self._begin()
            self._db.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES ('map_cell_size_m', ?)", (repr(c),)
            )
            if upper_tolerance_m != "keep":
                self._db.execute(
                    "INSERT OR REPLACE INTO meta (key, value) VALUES ('map_upper_tolerance_m', ?)",
                    (_upper_text(upper_tolerance_m),),
                )
            if not self._pending:
                self._db.execute("COMMIT")
        except sqlite3.Error as exc:
            raise self._write_failed("cannot store the map's cell size", exc) from exc
        return c

    def map_upper_tolerance(self) -> float | None | str:
        """The grid statistic's upper tolerance (m) the mapper recorded (None: none), "unknown" when the
        file records none (written before issue 15: the statistic had none)."""
        v = self._meta("map_upper_tolerance_m")
        return "unknown" if v is None else (None if v == "none" else float(v))

    def save_cells(self, cells: MapCells, cell_size_m: float) -> None:
        """Write (upsert) grid cells, e.g. ``store.save_cells(grid.cells(), grid.cell_size_m)``, in the open
        transaction (durable at the next commit). Cells saved with another cell size are dropped first."""
        saved = self._meta("cell_size_m")
        try:
            self._begin()
            if saved is not None and float(saved) != float(cell_size_m):
                self._db.execute("DELETE FROM cells")
            self._db.execute(
                "INSERT OR REPLACE INTO meta (key, value) VALUES ('cell_size_m', ?)",
                (repr(float(cell_size_m)),),
            )
            top = [None if not math.isfinite(v) else v for v in cells.top_height.tolist()]
            mx = [None if not math.isfinite(v) else v for v in cells.max_height.tolist()]
            ts = cells.top_sigma if cells.top_sigma is not None else np.full(len(cells), np.nan)
            tsig = [None if not math.isfinite(v) else v for v in ts.tolist()]
            rows = zip(
                cells.i.tolist(),
                cells.j.tolist(),
                cells.north.tolist(),
                cells.east.tolist(),
                top,
                cells.count.tolist(),
                cells.support.tolist(),
                cells.lines.tolist(),
                mx,
                tsig,
                strict=True,
            )
            self._db.executemany(
                "INSERT OR REPLACE INTO cells (i, j, north, east, top, count, support, lines, max_height, "
                "top_sigma) VALUES (?,?,?,?,?,?,?,?,?,?)",
                rows,
            )
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot save grid cells: {exc}") from exc

    # -- reading --------------------------------------------------------------------------------

    @property
    def pending(self) -> tuple[int, ...]:
        """ping_seq values of this dive written but not yet committed (not to be published yet)."""
        return tuple(self._pending)

    def last_ping_seq(self) -> int | None:
        """This dive's highest committed ping_seq (None when it has none): where a restarted mapper
        carries on."""
        return self._last_committed

    def has_ping(self, ping_seq: int) -> bool:
        """Whether ``ping_seq`` of this dive is stored (committed or pending)."""
        q = "SELECT 1 FROM scanlines WHERE dive = ? AND ping_seq = ?"
        return self._conn().execute(q, (self.dive, int(ping_seq))).fetchone() is not None

    def dives(self) -> list[DiveInfo]:
        """Every dive in the file, in the order they were first stored."""
        rows = self._conn().execute(
            "SELECT dive, COUNT(*), MIN(stamp_ns), MAX(stamp_ns), MIN(line) FROM scanlines "
            "GROUP BY dive ORDER BY MIN(line)"
        )
        return [DiveInfo(d, int(n), int(a), int(b)) for d, n, a, b, _ in rows.fetchall()]

    def _dive_filter(self, dives: str, column: str = "dive") -> tuple[str, tuple]:
        """SQL condition and arguments for ``dives``: "all", "this" (the store's dive) or a dive id."""
        if dives == "all":
            return "1", ()
        return f"{column} = ?", (self.dive if dives == "this" else dives,)

    def scanlines(self, dives: str = "all") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ping_seq, stamp_ns, n_points)`` of the stored lines of ``dives`` ("all", "this" or a dive
        id), in the order they were stored (int64 arrays)."""
        cond, args = self._dive_filter(dives)
        rows = self._conn().execute(
            f"SELECT ping_seq, stamp_ns, n_points FROM scanlines WHERE {cond} ORDER BY line", args
        )
        a = np.array(rows.fetchall(), dtype=np.int64).reshape(-1, 3)
        return a[:, 0], a[:, 1], a[:, 2]

    def _read_points(
        self, where: str = "1", args: tuple = (), order: str = "p.rowid", limit: int | None = None
    ):
        cur = self._conn().execute(
            "SELECT s.ping_seq, p.beam, p.line, p.n, p.e, p.d, p.height, p.height_sigma "
            f"FROM points p JOIN scanlines s ON s.line = p.line WHERE {where} ORDER BY {order}"
            + ("" if limit is None else f" LIMIT {int(limit)}"),
            args,
        )
        parts = []
        while batch := cur.fetchmany(_READ_BATCH):
            parts.append(np.array(batch, dtype=np.float64))
        a = np.concatenate(parts) if parts else np.empty((0, 8))
        return a[:, :3].astype(np.int64), a[:, 3:]

    def points(self, dives: str = "all") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The stored points of ``dives`` ("all", "this" or a dive id): ``(points_ned (K,3) m,
        heights_m (K,), ping_seq (K,), beams (K,))``; their σ: :meth:`height_sigmas`."""
        ids, v = self._read_points(*self._dive_filter(dives, "s.dive"))
        return v[:, :3], v[:, 3], ids[:, 0], ids[:, 1]

    def height_sigmas(self, dives: str = "all") -> np.ndarray:
        """The height σ (m, NaN where not known) of the points :meth:`points` gives, in its order."""
        _, v = self._read_points(*self._dive_filter(dives, "s.dive"))
        return v[:, 4]

    def query_region(
        self, n0: float, n1: float, e0: float, e1: float, dives: str = "all", limit: int | None = None
    ) -> RegionPoints:
        """Stored points of ``dives`` with ``n0 <= north < n1`` and ``e0 <= east < e1`` (NED, m), via the
        ``(n, e)`` index; the same answer as :meth:`HeightGrid.query_region` of the map built from them
        (``ping_seq`` there is the line id the grid knows them by). At most ``limit`` points (the first
        stored) when given."""
        cond, args = self._dive_filter(dives, "s.dive")
        ids, v = self._read_points(
            f"p.n >= ? AND p.n < ? AND p.e >= ? AND p.e < ? AND {cond}",
            (float(n0), float(n1), float(e0), float(e1), *args),
            limit=limit,
        )
        return RegionPoints(points_ned=v[:, :3], heights_m=v[:, 3], ping_seq=ids[:, 2])

    def load_grid(self, cell_size_m: float | None = None, dives: str = "all", **grid_options) -> HeightGrid:
        """Rebuild the height map from the stored points of ``dives`` (the authoritative record): "all"
        (every dive in the file), "this" (the store's own dive) or a dive id. The grid knows each line by
        its line id (:attr:`AddOutcome.line`).

        ``cell_size_m`` defaults to the map's (:meth:`map_cell_size`), else that of the saved cells, else
        0.05 m; another one re-bins the same points on another grid (an export at a chosen resolution)
        and writes nothing. ``grid_options`` go to :class:`HeightGrid` (``upper_tolerance_m`` defaults to
        the one the file records). The result equals the grid the mapper built live from the same lines.
        """
        if cell_size_m is None:
            saved = self._meta("map_cell_size_m") or self._meta("cell_size_m")
            cell_size_m = 0.05 if saved is None else float(saved)
        upper = self.map_upper_tolerance()
        if "upper_tolerance_m" not in grid_options and upper != "unknown":
            grid_options = {**grid_options, "upper_tolerance_m": upper}  # the mapper's statistic
        grid = HeightGrid(cell_size_m, **grid_options)
        cond, args = self._dive_filter(dives, "s.dive")
        cur = self._conn().execute(
            "SELECT p.line, p.n, p.e, p.d, p.height, p.height_sigma FROM points p "
            f"JOIN scanlines s ON s.line = p.line WHERE {cond} ORDER BY p.line, p.rowid",
            args,
        )
        while batch := cur.fetchmany(_READ_BATCH):
            a = np.array(batch, dtype=np.float64)  # NULL σ reads as NaN
            grid.add(a[:, 1:4], a[:, 4], a[:, 0].astype(np.int64), a[:, 5])
        cond, args = self._dive_filter(dives)
        lines = self._conn().execute(f"SELECT line FROM scanlines WHERE {cond}", args).fetchall()
        grid.pings.update(r[0] for r in lines)  # lines without points were mapped too
        return grid

    def load_cells(self) -> tuple[MapCells, float | None]:
        """The grid as last saved: ``(MapCells sorted by i then j, cell_size_m or None if never saved)``."""
        rows = self._conn().execute(
            "SELECT i, j, north, east, top, count, support, lines, max_height, top_sigma FROM cells "
            "ORDER BY i, j"
        )
        a = np.array(
            [tuple(np.nan if x is None else x for x in r) for r in rows.fetchall()], dtype=np.float64
        )
        a = a.reshape(-1, 10)
        saved = self._meta("cell_size_m")
        cells = MapCells(
            north=a[:, 2], east=a[:, 3], top_height=a[:, 4], count=a[:, 5].astype(np.int64),
            support=a[:, 6].astype(np.int64), lines=a[:, 7].astype(np.int64), max_height=a[:, 8],
            i=a[:, 0].astype(np.int64), j=a[:, 1].astype(np.int64), top_sigma=a[:, 9],
        )  # fmt: skip
        return cells, None if saved is None else float(saved)
