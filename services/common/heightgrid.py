"""The seafloor height map: a sparse world grid whose cells converge to the true top height.

Built by the mapper from its scan lines and rebuilt by the detection trigger from the same published
scan lines, so it lives here, beside both, rather than inside one service.

Paper 001 III-D: while the vehicle approaches an object its highlight extension grows, frame after frame,
until the object's front meets the steepest ray of the beam (the *critical point*); from then on it stays.
A single frame therefore **underestimates** until the critical point, and afterwards every frame reports
the true top (eq. 11: ``h(j) = h - r(j) sin(t + s/2)``). So the map keeps, per cell, the largest heights
that several frames agree on, not the last value nor the raw maximum (one bad frame would set that).

The grid
    World NED, horizontal only: cell ``(i, j)`` covers north ``[i c, (i+1) c)`` and east ``[j c, (j+1) c)``
    (``c`` = ``cell_size_m``, metres), ``i = floor(north / c)``, ``j = floor(east / c)``. Cells exist only
    where points fell (a dict of cells over flat arrays that double when full): the map grows with the
    mission, in any direction.

The statistic, per cell (all heights in metres above the local seafloor, as the extraction gives them)
    * ``count``: points that fell in the cell; ``lines``: distinct scan lines (pings) that did;
    * ``max_height``: running maximum of every point (raw, no rejection; for diagnostics);
    * one *estimate per scan line*: the highest point that ping put in the cell (the beams of one ping are
      one scan line, not independent looks); the ``keep`` highest estimates are kept, with their ping;
    * ``top_height``: the highest kept estimate ``h`` of the cell that is **confirmed**: at least
      ``min_support`` distinct scan lines, among the cell and its neighbours within
      ``support_radius_cells`` (a square), report an estimate ``>= h - tolerance_m`` (and, with
      ``upper_tolerance_m``, ``<= h + upper_tolerance_m``: they *agree* on ``h``). ``support`` is that
      number of lines (capped by what ``keep`` holds). A cell with no confirmed estimate has
      ``top_height`` NaN and is drawn empty.

    Why an upper tolerance (issue 15 item 3). Without it any higher line confirms a lower estimate: the
    growth before the critical point confirms its frames as soon as two later ones reach them (a rising
    underestimate). On a coarse grid (a Reson 8101's 0.68 m footprint cell gathers 5 pings x 3 beams in
    its support window) the S1 artefacts of a sonar with beam tails are such sequences too: one floor
    patch read 0.6, 1.3, 1.2, 2.0, 2.8, 2.7, 4.9 ... m by successive pings, each confirmed by the higher
    ones (302 confirmed cells above 0.2 m on the realistic moored-mine pass, 158 false triggers). With
    ``upper_tolerance_m`` the lines must agree on the height, as paper 001's plateau does (every frame
    past the critical point reports the true top): that pass keeps 1 such cell, and the wave basin's
    six baskets read the same heights to 0.1 mm (the plateau repeats within 3 cm there). During the
    growth a cell is then unconfirmed (NaN) instead of low.

    Why neighbours: a ping's point on an object's top moves on with the vehicle, one along-track step per
    ping (5 cm in the basin, 0.5 m/s at 10 Hz), so a 5 cm cell gets about one scan line; the lines that
    confirm it fall in the cells beside it. Why the cell's own estimate: the confirmed height is the
    cell's, so a tall neighbour does not raise a low cell (no smear past the object's edge).

    The σ of a top (issue 15 item 7). Each point may come with the 1-σ of its height
    (``geometry.height_sigma``: navigation's altitude and attitude σ, the range cell, the mount's tilt).
    A cell's estimate of a scan line keeps the σ of the point it is (the line's highest in the cell), and
    ``top_sigma`` is the σ of the estimate that is the top. The lines that confirm it are not averaged
    into a smaller σ: their errors are mostly the same altitude, attitude and tilt errors, shared from one
    ping to the next, and agreement within ``tolerance_m`` says nothing about those.

    What that gives: a growth-then-plateau sequence converges to the plateau (the plateau repeats, the
    growth is lower); a spike seen in fewer than ``min_support`` scan lines is rejected (the cell falls
    back to its highest confirmed estimate); low seafloor clutter stays low (only its own, low, estimates
    can be confirmed). Exact while ``keep >= min_support``: an estimate dropped from the buffer is below
    ``keep`` others of the same cell, so it could only ever confirm what those confirm already.

Everything is vectorised over the points of an add (``np.unique`` / ``np.maximum.at``) and over the cells
of a statistic refresh; the only Python loop runs over the new cells of a ping (a dict insert each). The
statistic is refreshed lazily (on ``cells``/``grid``/``summary``) for the cells an add touched and their
neighbours. No transport is imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.errors import FlsightError

__all__ = [
    "MapInputError",
    "HeightGrid",
    "MapCells",
    "RegionPoints",
    "GridImage",
    "block_reduce",
    "coarsen_grid",
    "cell_index",
]

_BIAS = 1 << 30  # cell indices live in [-2^30, 2^30): 53 000 km at 5 cm cells
_SPAN = 1 << 31
_REFRESH_BLOCK = 4096  # cells per block of the vectorised statistic (bounds its temporary arrays)


class MapInputError(FlsightError, ValueError):
    """Points given to the map are malformed (shape, non-finite value) or the map parameters are invalid."""


@dataclass(frozen=True)
class MapCells:
    """Every non-empty cell, as flat arrays of one entry per cell (sorted by north, then east index).

    ``north``, ``east``: cell centres (NED, m). ``top_height``: the confirmed top height (m above the
    local seafloor; NaN where no estimate is confirmed yet). ``count``: points in the cell. ``support``:
    distinct scan lines that confirm ``top_height`` (the best that any estimate reached where unconfirmed).
    ``lines``: distinct scan lines that put a point in the cell. ``max_height``: raw maximum of the cell's
    points (m, no outlier rejection). ``i``, ``j``: integer cell indices (north, east). ``top_sigma``:
    1-σ of ``top_height`` (m), the σ its scan line's point came with (the module docstring); NaN where
    unconfirmed or not known.
    """

    north: np.ndarray
    east: np.ndarray
    top_height: np.ndarray
    count: np.ndarray
    support: np.ndarray
    lines: np.ndarray
    max_height: np.ndarray
    i: np.ndarray
    j: np.ndarray
    top_sigma: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.north.shape[0])


@dataclass(frozen=True)
class RegionPoints:
    """Points of a region: ``points_ned`` ``(K, 3)`` (NED, m), ``heights_m`` ``(K,)`` (m above the local
    seafloor), ``ping_seq`` ``(K,)`` (the ping each came from)."""

    points_ned: np.ndarray
    heights_m: np.ndarray
    ping_seq: np.ndarray

    def __len__(self) -> int:
        return int(self.heights_m.shape[0])


@dataclass(frozen=True)
class GridImage:
    """A dense view of the map: ``values[r, c]`` is the cell at north ``extent[0] + (r + 0.5) cell_size``,
    east ``extent[2] + (c + 0.5) cell_size`` (row 0 is the *southern* edge; flip for a north-up picture),
    NaN where empty. ``extent`` = ``[north_min, north_max, east_min, east_max]`` (m, cell edges);
    ``cell_size`` (m). Iterable as ``(values, extent, cell_size)``."""

    values: np.ndarray
    extent: np.ndarray
    cell_size: float

    def __iter__(self):
        return iter((self.values, self.extent, self.cell_size))


def block_reduce(values: np.ndarray, factor: int, how: str = "max") -> np.ndarray:
    """``values`` (2-D) in blocks of ``factor`` × ``factor`` cells, NaN-aware: ``max`` (a tall cell never
    vanishes when the map shrinks) or ``sum`` (counts). The last row and column of blocks may be partial
    (padded with NaN); a block with no finite value is NaN for ``max``, 0 for ``sum``."""
    if factor < 1 or how not in ("max", "sum"):
        raise MapInputError(f"block_reduce needs factor >= 1 and how 'max' or 'sum', got {factor}, {how!r}")
    v = np.asarray(values, dtype=np.float64)
    if factor == 1:
        return v.copy()
    r, c = v.shape
    pr, pc = -r % factor, -c % factor
    v = np.pad(v, ((0, pr), (0, pc)), constant_values=np.nan)
    v = v.reshape((r + pr) // factor, factor, (c + pc) // factor, factor)
    finite = np.isfinite(v)
    if how == "sum":
        return np.where(finite, v, 0.0).sum(axis=(1, 3))
    out = np.where(finite, v, -np.inf).max(axis=(1, 3))
    return np.where(finite.any(axis=(1, 3)), out, np.nan)


def coarsen_grid(image: GridImage, counts: np.ndarray, max_cells: int) -> tuple[GridImage, np.ndarray]:
    """``image`` (heights) and its ``counts`` in square blocks of whole cells, the smallest blocks that give
    at most about ``max_cells`` cells: each block holds its tallest cell and the sum of its counts. The
    extent keeps its south-west corner and grows to whole blocks. Unchanged when it already fits."""
    values = np.asarray(image.values)
    factor = max(1, math.ceil(math.sqrt(values.size / max(1, int(max_cells)))))
    if factor == 1:
        return image, counts
    heights = block_reduce(values, factor, "max")
    cell = image.cell_size * factor
    n0, e0 = float(image.extent[0]), float(image.extent[2])
    extent = np.array([n0, n0 + heights.shape[0] * cell, e0, e0 + heights.shape[1] * cell])
    return GridImage(values=heights, extent=extent, cell_size=cell), block_reduce(counts, factor, "sum")


def cell_index(north_m, east_m, cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cell indices ``(i, j)`` of NED positions: ``i = floor(north / c)``, ``j = floor(east / c)``."""
    i = np.floor(np.asarray(north_m, float) / cell_size_m).astype(np.int64)
    j = np.floor(np.asarray(east_m, float) / cell_size_m).astype(np.int64)
    return i, j


def _encode(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """One int64 key per cell, ordered by ``i`` then ``j``."""
    return (i + _BIAS) * _SPAN + (j + _BIAS)


class HeightGrid:
    """A growing height map on the world NED grid (see the module docstring for the statistic).

    Parameters: ``cell_size_m`` (m, > 0); ``min_support`` (scan lines that must agree, >= 1; 1 gives the
    raw per-cell maximum); ``tolerance_m`` (m, >= 0: how far below an estimate a confirming line may be);
    ``support_radius_cells`` (>= 0; 0 = the cell alone, 1 = its 3 x 3 neighbourhood); ``keep`` (estimates
    kept per cell, >= ``min_support``); ``keep_points`` (keep every point for :meth:`query_region`);
    ``upper_tolerance_m`` (m, >= 0, or None: how far above an estimate a confirming line may be; None,
    any height above, the statistic before issue 15).
    """

    def __init__(
        self,
        cell_size_m: float = 0.05,
        *,
        min_support: int = 3,
        tolerance_m: float = 0.03,
        support_radius_cells: int = 1,
        keep: int = 8,
        keep_points: bool = True,
        upper_tolerance_m: float | None = None,
    ) -> None:
        if not (math.isfinite(cell_size_m) and cell_size_m > 0):
            raise MapInputError(f"cell_size_m must be a positive number of metres, got {cell_size_m!r}")
        if int(min_support) < 1:
            raise MapInputError(f"min_support must be >= 1 scan line, got {min_support!r}")
        if int(keep) < int(min_support):
            raise MapInputError(f"keep ({keep}) must be >= min_support ({min_support})")
        if not (math.isfinite(tolerance_m) and tolerance_m >= 0):
            raise MapInputError(f"tolerance_m must be >= 0 m, got {tolerance_m!r}")
        if int(support_radius_cells) < 0:
            raise MapInputError(f"support_radius_cells must be >= 0, got {support_radius_cells!r}")
        if upper_tolerance_m is not None and not (
            math.isfinite(upper_tolerance_m) and upper_tolerance_m >= 0
        ):
            raise MapInputError(f"upper_tolerance_m must be >= 0 m or None, got {upper_tolerance_m!r}")
        self.upper_tolerance_m = None if upper_tolerance_m is None else float(upper_tolerance_m)
        self.cell_size_m = float(cell_size_m)
        self.min_support = int(min_support)
        self.tolerance_m = float(tolerance_m)
        self.support_radius_cells = int(support_radius_cells)
        self.keep = int(keep)
        self.keep_points = bool(keep_points)
        self._row_of_key: dict[int, int] = {}
        self._n = 0
        self._alloc(1024)
        self._sorted_keys: np.ndarray | None = None
        self._sorted_rows: np.ndarray | None = None
        self._dirty: set[int] = set()
        self._chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._points: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.n_points = 0
        self.pings: set[int] = set()

    # -- storage ------------------------------------------------------------------------------

    def _alloc(self, cap: int) -> None:
        old = self._n
        k = self.keep

        def grow(name: str, fill, dtype, shape=()) -> None:
            new = np.full((cap, *shape), fill, dtype=dtype)
            if old:
                new[:old] = getattr(self, name)[:old]
            setattr(self, name, new)

        grow("_i", 0, np.int64)
        grow("_j", 0, np.int64)
        grow("_count", 0, np.int64)
        grow("_lines", 0, np.int64)
        grow("_max", -np.inf, np.float64)
        grow("_est_h", -np.inf, np.float64, (k,))  # per cell, descending; -inf = empty slot
        grow("_est_seq", -1, np.int64, (k,))
        grow("_est_sigma", np.nan, np.float64, (k,))
        grow("_top", np.nan, np.float64)
        grow("_top_sigma", np.nan, np.float64)
        grow("_support", 0, np.int64)
        self._cap = cap

    def _rows_for(self, keys: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rows of the cells with ``keys`` (unique), creating the cells that do not exist yet."""
        rows = np.empty(keys.shape[0], dtype=np.int64)
        table = self._row_of_key
        new: list[int] = []
        for pos, key in enumerate(keys.tolist()):
            row = table.get(key)
            if row is None:
                new.append(pos)
                row = -1
            rows[pos] = row
        if new:
            new_pos = np.asarray(new, dtype=np.int64)
            need = self._n + new_pos.size
            if need > self._cap:
                self._alloc(max(need, 2 * self._cap))
            new_rows = np.arange(self._n, need, dtype=np.int64)
            rows[new_pos] = new_rows
            self._i[new_rows] = i[new_pos]
            self._j[new_rows] = j[new_pos]
            table.update(zip(keys[new_pos].tolist(), new_rows.tolist(), strict=True))
            self._n = need
            self._sorted_keys = None
        return rows

    # -- adding points ------------------------------------------------------------------------

    def within_reach(self, points_ned) -> bool:
        """Whether every one of the finite ``(K, 3)`` NED points ``points_ned`` lies within the map's
        reach (2^30 cells of the NED origin in north and east): what :meth:`add` requires."""
        p = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
        if p.shape[0] == 0:
            return True
        # in floats: the int64 cell index of a point 10^18 cells away wraps round and would pass
        return bool(np.abs(p[:, :2]).max() / self.cell_size_m < _BIAS - 1)

    def add(self, points_ned, heights_m, ping_seq, sigmas_m=None) -> None:
        """Add the points of one scan line (or several).

        ``points_ned`` ``(K, 3)`` world NED positions (m); ``heights_m`` ``(K,)`` heights above the local
        seafloor (m); ``ping_seq`` the ping they come from: an int, or ``(K,)`` ints when the points of
        several pings are added at once (as when the map is rebuilt from the store). Adding a ping again
        merges with what it gave before (per cell the higher estimate; ``count`` grows). ``sigmas_m``
        ``(K,)``: each height's 1-σ (m, >= 0; NaN: unknown), or None (all unknown). Raises
        :class:`MapInputError` on a wrong shape or a non-finite value.
        """
        p = np.asarray(points_ned, dtype=np.float64)
        h = np.asarray(heights_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise MapInputError(f"points_ned must be (K, 3) NED metres, got shape {p.shape}")
        if h.shape != (p.shape[0],):
            raise MapInputError(f"heights_m must be ({p.shape[0]},) to match points_ned, got {h.shape}")
        seq = np.asarray(ping_seq)
        if seq.ndim == 0:
            seq = np.full(p.shape[0], int(seq), dtype=np.int64)
        elif seq.shape != (p.shape[0],):
            raise MapInputError(f"ping_seq must be an int or ({p.shape[0]},) ints, got shape {seq.shape}")
        seq = seq.astype(np.int64)
        if sigmas_m is None:
            sig = np.full(p.shape[0], np.nan)
        else:
            sig = np.asarray(sigmas_m, dtype=np.float64)
            if sig.shape != (p.shape[0],):
                raise MapInputError(f"sigmas_m must be ({p.shape[0]},) to match points_ned, got {sig.shape}")
            if (sig < 0).any():
                raise MapInputError("sigmas_m must be >= 0 m (NaN for unknown)")
        if p.shape[0] == 0:
            return
        if not (np.isfinite(p).all() and np.isfinite(h).all()):
            raise MapInputError("points_ned and heights_m must be finite (drop missing points before adding)")
        if not self.within_reach(p):
            raise MapInputError("a point lies beyond the map's reach (2^30 cells from the NED origin)")
        i, j = cell_index(p[:, 0], p[:, 1], self.cell_size_m)
        if self.keep_points:
            self._chunks.append((p.copy(), h.copy(), seq.copy()))
            self._points = None
        self.n_points += p.shape[0]
        pings = np.unique(seq)
        self.pings.update(pings.tolist())
        if pings.size == 1:
            self._add_line(i, j, h, sig, int(pings[0]))
        else:
            order = np.argsort(seq, kind="stable")
            bounds = np.searchsorted(seq[order], pings, side="left").tolist() + [seq.size]
            for k, s in enumerate(pings.tolist()):
                sel = order[bounds[k] : bounds[k + 1]]
                self._add_line(i[sel], j[sel], h[sel], sig[sel], s)

    def _add_line(self, i: np.ndarray, j: np.ndarray, h: np.ndarray, sig: np.ndarray, seq: int) -> None:
        """Fold one scan line (one ping) into the cells: one estimate per cell, the line's highest point
        (with its σ; of equal heights the first point's)."""
        keys = _encode(i, j)
        ukeys, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        line_max = np.full(ukeys.size, -np.inf)
        np.maximum.at(line_max, inv, h)
        # the σ of each cell's highest point: the first point of the cell at its maximum
        at_max = np.flatnonzero(h == line_max[inv])
        which = np.full(ukeys.size, h.size, dtype=np.int64)
        np.minimum.at(which, inv[at_max], at_max)
        line_sig = sig[which]
        rows = self._rows_for(ukeys, i[first], j[first])
        self._count[rows] += np.bincount(inv, minlength=ukeys.size)
        self._max[rows] = np.maximum(self._max[rows], line_max)
        est_h, est_s, est_g = self._est_h[rows], self._est_seq[rows], self._est_sigma[rows]
        same = est_s == seq  # this ping has been here before: merge, do not count a second line
        seen = same.any(axis=1)
        if seen.any():
            higher = same & (line_max[:, None] > est_h)
            est_h = np.where(higher, line_max[:, None], est_h)
            est_g = np.where(higher, line_sig[:, None], est_g)
        fresh = ~seen
        self._lines[rows[fresh]] += 1
        cand_h = np.concatenate([est_h, np.where(fresh, line_max, -np.inf)[:, None]], axis=1)
        cand_s = np.concatenate([est_s, np.where(fresh, seq, -1)[:, None]], axis=1)
        cand_g = np.concatenate([est_g, np.where(fresh, line_sig, np.nan)[:, None]], axis=1)
        order = np.argsort(-cand_h, axis=1, kind="stable")[:, : self.keep]  # keep the highest, descending
        self._est_h[rows] = np.take_along_axis(cand_h, order, axis=1)
        self._est_seq[rows] = np.take_along_axis(cand_s, order, axis=1)
        self._est_sigma[rows] = np.take_along_axis(cand_g, order, axis=1)
        self._dirty.update(rows.tolist())

    # -- the statistic --------------------------------------------------------------------------

    def _lookup(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rows of cells ``(i, j)`` (any shape), -1 where the cell does not exist."""
        if self._sorted_keys is None:
            keys = _encode(self._i[: self._n], self._j[: self._n])
            order = np.argsort(keys)
            self._sorted_keys, self._sorted_rows = keys[order], order
        sk = self._sorted_keys
        if sk.size == 0:
            return np.full(np.shape(i), -1, dtype=np.int64)
        q = _encode(i, j)
        pos = np.clip(np.searchsorted(sk, q), 0, sk.size - 1)
        return np.where(sk[pos] == q, self._sorted_rows[pos], -1)

    def _offsets(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.support_radius_cells
        d = np.arange(-r, r + 1)
        di, dj = np.meshgrid(d, d, indexing="ij")
        return di.ravel(), dj.ravel()

    def _refresh(self) -> None:
        """Recompute ``top`` and ``support`` of the cells touched since last time and of their neighbours."""
        if not self._dirty:
            return
        dirty = np.fromiter(self._dirty, dtype=np.int64, count=len(self._dirty))
        self._dirty.clear()
        di, dj = self._offsets()
        near = self._lookup(self._i[dirty][:, None] + di, self._j[dirty][:, None] + dj)
        affected = np.unique(near[near >= 0])
        for start in range(0, affected.size, _REFRESH_BLOCK):
            self._refresh_rows(affected[start : start + _REFRESH_BLOCK], di, dj)

    def _refresh_rows(self, rows: np.ndarray, di: np.ndarray, dj: np.ndarray) -> None:
        n = rows.size
        near = self._lookup(self._i[rows][:, None] + di, self._j[rows][:, None] + dj)  # (n, W)
        exists = near >= 0
        safe = np.where(exists, near, 0)
        nh = np.where(exists[..., None], self._est_h[safe], -np.inf).reshape(n, -1)  # (n, W*keep)
        ns = np.where(exists[..., None], self._est_seq[safe], -1).reshape(n, -1)
        # One vote per scan line: per (cell, ping) the neighbourhood's highest estimate of that ping.
        order = np.lexsort((-nh, ns), axis=-1)
        sh = np.take_along_axis(nh, order, axis=1)
        ss = np.take_along_axis(ns, order, axis=1)
        first = np.ones_like(ss, dtype=bool)
        first[:, 1:] = ss[:, 1:] != ss[:, :-1]
        votes = np.where(first & (ss >= 0), sh, -np.inf)  # (n, L)
        own = self._est_h[rows]  # (n, keep) descending, -inf = empty
        if self.upper_tolerance_m is None:
            # support of own estimate h: lines voting >= h - tolerance (module docstring)
            support = (votes[:, None, :] >= (own - self.tolerance_m)[:, :, None]).sum(axis=2)
        else:
            # lines with an estimate in [h - tolerance, h + upper], one vote per line: ss is sorted by
            # line, so each line's estimates are one run; count the first agreeing entry of each run
            agree = (
                (sh[:, None, :] >= (own - self.tolerance_m)[:, :, None])
                & (sh[:, None, :] <= (own + self.upper_tolerance_m)[:, :, None])
                & (ss >= 0)[:, None, :]
            )  # (n, keep, L)
            idx = np.arange(ss.shape[1])
            start = np.maximum.accumulate(np.where(first, idx, 0), axis=1)  # each entry's run start
            cs = np.cumsum(agree, axis=2, dtype=np.int32)
            before = np.take_along_axis(cs - agree, np.broadcast_to(start[:, None, :], agree.shape), axis=2)
            support = (agree & (cs - before == 1)).sum(axis=2)
        support = np.where(np.isfinite(own), support, 0)
        confirmed = support >= self.min_support
        has = confirmed.any(axis=1)
        best = np.argmax(confirmed, axis=1)  # the highest confirmed (estimates are sorted descending)
        self._top[rows] = np.where(has, own[np.arange(n), best], np.nan)
        self._top_sigma[rows] = np.where(has, self._est_sigma[rows][np.arange(n), best], np.nan)
        self._support[rows] = np.where(has, support[np.arange(n), best], support.max(axis=1))

    # -- reading the map ------------------------------------------------------------------------

    def __len__(self) -> int:
        """Number of non-empty cells."""
        return self._n

    def cells(self, region=None) -> MapCells:
        """Every non-empty cell (see :class:`MapCells`), sorted by north then east index; with ``region``
        ``[north_min, north_max, east_min, east_max]`` (m) only the cells whose centre lies inside."""
        self._refresh()
        n = self._n
        rows = None
        if region is not None:
            c = self.cell_size_m
            n0, n1, e0, e1 = (float(v) for v in region)
            i, j = self._i[:n], self._j[:n]
            # centre (i + 0.5) c in [n0, n1): i in [ceil(n0 / c - 0.5), ceil(n1 / c - 0.5))
            i0, i1 = math.ceil(n0 / c - 0.5 - 1e-9), math.ceil(n1 / c - 0.5 - 1e-9)
            j0, j1 = math.ceil(e0 / c - 0.5 - 1e-9), math.ceil(e1 / c - 0.5 - 1e-9)
            rows = np.nonzero((i >= i0) & (i < i1) & (j >= j0) & (j < j1))[0]
        ii = self._i[:n] if rows is None else self._i[rows]
        jj = self._j[:n] if rows is None else self._j[rows]
        order = np.lexsort((jj, ii))
        if rows is not None:
            order = rows[order]
        c = self.cell_size_m
        i, j = self._i[order], self._j[order]
        return MapCells(
            north=(i + 0.5) * c,
            east=(j + 0.5) * c,
            top_height=self._top[order],
            count=self._count[order],
            support=self._support[order],
            lines=self._lines[order],
            max_height=self._max[order],
            i=i,
            j=j,
            top_sigma=self._top_sigma[order],
        )

    def extent(self, confirmed: bool = False) -> np.ndarray | None:
        """``[north_min, north_max, east_min, east_max]`` (m, cell edges) of the non-empty cells (with
        ``confirmed``: of the cells with a confirmed top height), or None when there are none."""
        n = self._n
        i, j = self._i[:n], self._j[:n]
        if confirmed:
            self._refresh()
            ok = np.isfinite(self._top[:n])
            i, j = i[ok], j[ok]
        if i.size == 0:
            return None
        c = self.cell_size_m
        return np.array([i.min() * c, (i.max() + 1) * c, j.min() * c, (j.max() + 1) * c])

    def grid(self, extent=None, field: str = "top_height") -> GridImage:
        """A dense 2-D view (see :class:`GridImage`; unpacks as ``values, extent, cell_size``).

        ``extent`` ``[north_min, north_max, east_min, east_max]`` (m), snapped outwards to cell edges;
        default: every non-empty cell. ``field``: ``top_height`` (default), ``top_sigma``, ``max_height``,
        ``count``, ``support`` or ``lines``. Empty cells are NaN. Raises :class:`MapInputError` on an
        empty map without an extent, or an unknown field.
        """
        fields = {"top_height", "top_sigma", "max_height", "count", "support", "lines"}
        if field not in fields:
            raise MapInputError(f"field must be one of {sorted(fields)}, got {field!r}")
        c = self.cell_size_m
        if extent is None:
            extent = self.extent()
            if extent is None:
                raise MapInputError("the map is empty: give grid() an extent to draw")
        n0, n1, e0, e1 = (float(v) for v in extent)
        if not (n1 > n0 and e1 > e0):
            raise MapInputError(f"extent must be [north_min, north_max, east_min, east_max], got {extent!r}")
        i0, j0 = math.floor(n0 / c + 1e-9), math.floor(e0 / c + 1e-9)
        i1, j1 = math.ceil(n1 / c - 1e-9), math.ceil(e1 / c - 1e-9)
        values = np.full((i1 - i0, j1 - j0), np.nan)
        cells = self.cells()
        inside = (cells.i >= i0) & (cells.i < i1) & (cells.j >= j0) & (cells.j < j1)
        v = getattr(cells, field)[inside].astype(float)
        if field == "max_height":
            v = np.where(np.isfinite(v), v, np.nan)
        values[cells.i[inside] - i0, cells.j[inside] - j0] = v
        return GridImage(values=values, extent=np.array([i0 * c, i1 * c, j0 * c, j1 * c]), cell_size=c)

    def query_region(self, n0: float, n1: float, e0: float, e1: float) -> RegionPoints:
        """The points with ``n0 <= north < n1`` and ``e0 <= east < e1`` (NED, m), in the order added.

        Needs ``keep_points=True`` (raises :class:`MapInputError` otherwise; the store answers the same
        query from disk).
        """
        if not self.keep_points:
            raise MapInputError("this map keeps no points (keep_points=False): query the MapStore instead")
        if self._points is None:
            if self._chunks:
                self._points = tuple(np.concatenate(parts) for parts in zip(*self._chunks, strict=True))
                self._chunks = [self._points]
            else:
                self._points = (np.empty((0, 3)), np.empty(0), np.empty(0, dtype=np.int64))
        p, h, s = self._points
        m = (p[:, 0] >= n0) & (p[:, 0] < n1) & (p[:, 1] >= e0) & (p[:, 1] < e1)
        return RegionPoints(points_ned=p[m], heights_m=h[m], ping_seq=s[m])

    def summary(self) -> dict:
        """``points`` (added), ``cells`` (non-empty), ``frames`` (distinct pings), ``confirmed`` (cells with a
        confirmed top), ``extent`` (``[n0, n1, e0, e1]`` m or None), ``max_height`` (tallest confirmed top,
        m above the seafloor, or None), ``cell_size_m``."""
        self._refresh()
        top = self._top[: self._n]
        ok = np.isfinite(top)
        ext = self.extent()
        return {
            "points": int(self.n_points),
            "cells": int(self._n),
            "frames": len(self.pings),
            "confirmed": int(ok.sum()),
            "extent": None if ext is None else [float(v) for v in ext],
            "max_height": float(top[ok].max()) if ok.any() else None,
            "cell_size_m": self.cell_size_m,
        }
