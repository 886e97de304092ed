"""Objects that stand out of the seafloor map, and one trigger per object (issue 7; paper 001 sections I-II).

Paper 001's scenario (Fig. 1(b)): the vehicle scans the seafloor from altitude with the sonar; when a
suspected object protrudes from the seafloor it goes down to look at it with a camera. The mapper turns
every ping's highlight extension into heights (paper 001 eq. 11) and keeps per grid cell a top height
that converges to the true top (DESIGN.md, seafloor_mapper). This module decides, from those cells,
*which objects exist*, where they are, and raises **one** trigger for each.

Pipeline of :func:`find_candidates` (vectorised over cells; the only loop is over clusters):

1. **Raster.** The cells (world NED, north/east on a regular grid of ``cell_size_m``) go into a dense
   raster over their bounding box; cells never observed (``count == 0``) are unknown (NaN).
2. **Background level** ``B``: the median of the observed heights in blocks of ``background_block_m``,
   then the median of those block medians over a square of ``±background_radius_m``. It follows a
   sloped or biased seafloor (the mapper's heights are relative to its own seafloor estimate) and
   ignores objects smaller than about half the window.
3. **Clusters.** Cells higher than ``B + cluster_height_m`` are *raised*; raised cells closer than
   ``link_distance_m`` to each other form one cluster (connected components after a dilation by half
   that distance; 8-connectivity).
4. **Local seafloor level** of each cluster: the median height of the observed, non-raised cells of an
   annulus ``annulus_inner_m .. annulus_inner_m + annulus_width_m`` around it (a robust level right
   where the object stands: a linear slope averages out over a ring). Fallback when the ring holds
   fewer than ``min_annulus_cells``: the median of ``B`` under the cluster.
5. **Object test.** Heights relative to that level, ``h_rel = top_height - level``; the cluster keeps
   its cells with ``h_rel > cluster_height_m``; its height is the ``height_quantile`` quantile of their
   ``h_rel`` (robust to a lone spike). It is an *object candidate* when its height exceeds
   ``min_height_m`` and its area ``min_area_m2``, and it is **confirmed** when at least
   ``min_support_scanlines`` independent scan lines support its top (the largest ``support`` of the
   cells at or above that quantile, the cells that make its height: different cells may share scan
   lines, so the cells' support is not summed).
6. **Position**: the *footprint centroid* of the top cells (``h_rel >= top_fraction × height``; the
   unweighted mean of their centres), not a height-weighted centroid: the mapper's under-estimates on
   the approach side of an object (paper 001 III-D, before the critical point) are low cells, which the
   top fraction leaves out. **Footprint**: north and east extent of the kept cells.

**A look at a window** (:func:`look_window`, :meth:`ObjectTracker.raise_new`): a new scan line can only
confirm an object it reaches, so a live trigger need not wait for its next look at the whole map. The
window is the line's extent grown by ``reach_m`` (the objects to catch) and by the ring and the link
distance, then by the background's reach (``background_radius_m`` plus a block), snapped to the blocks
of the whole map's raster (same origin), so a cluster that lies, with its ring, inside the grown extent
comes out of :func:`find_candidates` on the window exactly as on the whole map: same background, same
cells, same ring. :meth:`ObjectTracker.raise_new` raises those of them that are confirmed, new and
reached by the line; it revises nothing (that, and every object the window does not hold whole, is left
to the next look at the whole map). In a whole-map look, a known object revised in the same look may
absorb a new cluster beside it (a wreck's deckhouse beside its hull): so a candidate that another cluster
of the window could absorb there is left to that look too. What a window raises, the whole map would
have raised at that line; what it leaves, the next whole-map look raises, as before.

:class:`ObjectTracker` keeps the objects across updates, map legs and restarts: a candidate matches an
existing object when their centres are within ``match_gate_m`` or their footprints overlap; then the
object is revised (``revision += 1``, ``is_new`` False) when its estimate moved by more than the
``revision_*`` thresholds, otherwise nothing is emitted. An unmatched confirmed candidate raises a new
trigger (``revision`` 0, ``is_new`` True) exactly once. :meth:`ObjectTracker.restore` reloads the objects
from the durable store (:mod:`services.detection_trigger.store`) after a restart.

Nothing here imports the transport.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.base import ID_PATTERN
from schemas.errors import FlsightError

__all__ = [
    "TriggerInputError",
    "MapTooLargeError",
    "ObjectDetectorConfig",
    "MapCells",
    "ObjectCandidate",
    "TriggerEvent",
    "find_candidates",
    "LookWindow",
    "look_window",
    "line_may_confirm",
    "TrackerCounters",
    "ObjectTracker",
]

#: 1.4826 × MAD estimates σ of a normal sample; √(π/2) ≈ 1.2533 is the median's standard-error factor.
_MAD_TO_SIGMA = 1.4826
_MEDIAN_SE = math.sqrt(math.pi / 2.0)


class TriggerInputError(FlsightError, ValueError):
    """The map cells given to the detector cannot be used; the message names the array and what is wrong.

    Fix the caller: 1-D arrays of one length, cell centres on one regular grid of ``cell_size_m > 0``,
    finite positions.
    """


class MapTooLargeError(TriggerInputError):
    """The cells span a raster larger than ``max_raster_cells``: pass a window of the map around the vehicle
    (whole objects inside it) instead of the whole survey, or raise the limit knowingly."""


class ObjectDetectorConfig(BaseModel):
    """Settings of the object detector and of the one-trigger-per-object tracker (issue 7)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_height_m: float = Field(
        0.2, gt=0, description="An object stands more than this above the local seafloor level (m)."
    )
    cluster_height_m: float = Field(
        0.1,
        gt=0,
        description="Cells higher than this above the seafloor level are clustered (m); <= min_height_m. "
        "Lower than min_height_m so the footprint includes the object's flanks; equal to it gives the "
        "plain rule 'cells above min_height_m are clustered'.",
    )
    link_distance_m: float = Field(
        0.25, gt=0, description="Raised cells closer than this belong to one cluster (m, world)."
    )
    background_block_m: float = Field(
        1.0, gt=0, description="Block size of the coarse background median (m)."
    )
    background_radius_m: float = Field(
        4.0, gt=0, description="Half-width of the square over which block medians are combined (m)."
    )
    annulus_inner_m: float = Field(
        0.3, ge=0, description="Gap between a cluster and the ring that gives its seafloor level (m)."
    )
    annulus_width_m: float = Field(1.2, gt=0, description="Width of that ring (m).")
    min_annulus_cells: int = Field(
        8, ge=1, description="Fewer observed ring cells than this: the level falls back to the background."
    )
    height_quantile: float = Field(
        0.9, gt=0, le=1, description="Object height = this quantile of its cells' heights above the level."
    )
    top_fraction: float = Field(
        0.5, gt=0, le=1, description="Cells at least this fraction of the object's height give its centre."
    )
    min_area_m2: float = Field(0.04, ge=0, description="Smallest object footprint (m²).")
    min_support_scanlines: int = Field(
        3, ge=1, description="Confirmed when its top is supported by at least this many scan lines."
    )
    match_gate_m: float = Field(
        1.0,
        gt=0,
        description="A candidate this close (centre to centre, m) to a known object is that object.",
    )
    revision_position_m: float = Field(
        0.1, ge=0, description="A known object is revised when its centre moves by more than this (m) ..."
    )
    revision_height_m: float = Field(
        0.05, ge=0, description="... or its height changes by more than this (m) ..."
    )
    revision_footprint_m: float = Field(
        0.25, ge=0, description="... or its footprint extent changes by more than this (m)."
    )
    max_raster_cells: int = Field(
        16_000_000, ge=1, description="Largest raster (cells of the map's bounding box) accepted per update."
    )
    id_prefix: str = Field(
        "trg",
        min_length=1,
        max_length=40,
        pattern=ID_PATTERN,
        description="Prefix of trigger ids (e.g. a mission id, unique per vehicle): letters, digits, '_' "
        "and '-' (the id rule of every id field, schemas.base.ID_PATTERN).",
    )

    @model_validator(mode="after")
    def _cluster_below_min_height(self) -> ObjectDetectorConfig:
        if self.cluster_height_m > self.min_height_m:
            raise ValueError(
                f"cluster_height_m = {self.cluster_height_m} must not exceed "
                f"min_height_m = {self.min_height_m}"
            )
        return self


@dataclass(frozen=True)
class MapCells:
    """The seafloor map's cells at one update, as the mapper's grid gives them (world NED).

    ``north_m``, ``east_m`` ``(K,)``: cell centres (m, world NED), on one regular grid of ``cell_size_m``
    (any origin). ``top_height_m`` ``(K,)``: top above the local seafloor as the mapper estimated it
    (m, up positive; NaN = unknown). ``count`` ``(K,)``: accepted height estimates in the cell (0 =
    unobserved). ``support`` ``(K,)``: independent scan lines supporting the top. ``seafloor_down_m``
    optional ``(K,)``: the down coordinate (m, NED) of the seafloor the mapper measured heights from;
    when given, an object's NED down comes from it (else from the vehicle's depth + altitude).
    ``top_sigma_m`` optional ``(K,)``: 1-σ of each top (m, NaN unknown; the mapper grid's ``top_sigma``).
    """

    north_m: np.ndarray
    east_m: np.ndarray
    top_height_m: np.ndarray
    count: np.ndarray
    support: np.ndarray
    cell_size_m: float
    seafloor_down_m: np.ndarray | None = None
    top_sigma_m: np.ndarray | None = None

    @classmethod
    def from_grid(cls, grid_cells: Any, cell_size_m: float) -> MapCells:
        """From the mapper grid's cells (any object with ``north``, ``east``, ``top_height``, ``count``,
        ``support`` arrays, as ``services.common.heightgrid.MapCells``), without importing it."""
        return cls(
            north_m=np.asarray(grid_cells.north, float),
            east_m=np.asarray(grid_cells.east, float),
            top_height_m=np.asarray(grid_cells.top_height, float),
            count=np.asarray(grid_cells.count),
            support=np.asarray(grid_cells.support),
            cell_size_m=float(cell_size_m),
            top_sigma_m=(
                None
                if getattr(grid_cells, "top_sigma", None) is None
                else np.asarray(grid_cells.top_sigma, float)
            ),
        )


@dataclass(frozen=True)
class ObjectCandidate:
    """A cluster of the map that stands out of the seafloor, at one update (world NED, metres).

    ``position_ne`` ``(2,)``: footprint centroid of the top cells [north, east] (m). ``position_sigma_m``:
    1-σ per horizontal axis (m): quantisation ``cell/√12`` and the centroid's standard error, in
    quadrature. ``footprint_m`` ``(2,)``: extent along north and east of the kept cells (m).
    ``bbox_ne`` ``(4,)``: [north_min, north_max, east_min, east_max] of the kept cell edges (m).
    ``height_m``: top above the local seafloor level (m). ``height_sigma_m``: 1-σ from the level's standard
    error, the cells' scatter and the mapper's σ of the top cells (the median of their ``top_sigma_m``:
    navigation, range and tilt; issue 15 item 7), in quadrature (m; a bias of the extraction, a beam
    tail's, is not in it). ``seafloor_level_m``: the level
    in the map's height units (m). ``seafloor_down_m``: NED down of the seafloor under it (m, NaN when
    unknown). ``support_scanlines``: largest support of the cells at or above its height. ``n_cells``:
    kept cells; ``area_m2``: their area. ``confirmed``: support >= ``min_support_scanlines``.
    ``level_from_annulus``: False when the ring had too few cells and the background gave the level.
    ``cluster_bbox_ne`` ``(4,)``: cell edges of the whole linked cluster (its raised cells grown by half
    the link distance), which holds every cell the candidate was computed from but its ring.
    """

    position_ne: np.ndarray
    position_sigma_m: float
    footprint_m: np.ndarray
    bbox_ne: np.ndarray
    height_m: float
    height_sigma_m: float
    seafloor_level_m: float
    seafloor_down_m: float
    support_scanlines: int
    n_cells: int
    area_m2: float
    confirmed: bool
    level_from_annulus: bool
    cluster_bbox_ne: np.ndarray | None = None


@dataclass(frozen=True)
class TriggerEvent:
    """One trigger (``revision`` 0, ``is_new`` True) or a revision of it (``is_new`` False), world NED.

    The fields of ``schemas.trigger.InspectionTrigger`` plus what a restart needs. ``trigger_id``,
    ``object_id``: stable ids (``<prefix>-0001``, ``<prefix>-obj-0001``). ``stamp_ns``: UTC ns of the map
    update that produced this revision; ``first_stamp_ns``: of the one that raised it. ``position_ned``
    ``(3,)``: object centre on the seafloor (m; down NaN when no seafloor depth was known).
    ``position_sigma_m``, ``footprint_m`` ``(2,)`` [north, east extent], ``bbox_ne`` ``(4,)``,
    ``height_m``, ``height_sigma_m``: as :class:`ObjectCandidate`. ``support_scanlines``: the most scan
    lines seen supporting it so far. ``n_cells``: cells of the last estimate.
    """

    trigger_id: str
    object_id: str
    revision: int
    is_new: bool
    stamp_ns: int
    first_stamp_ns: int
    position_ned: np.ndarray
    position_sigma_m: float
    footprint_m: np.ndarray
    bbox_ne: np.ndarray
    height_m: float
    height_sigma_m: float
    support_scanlines: int
    n_cells: int

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (arrays as lists of floats, NaN as ``None``)."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("position_ned", "footprint_m", "bbox_ne"):
            d[k] = [None if not math.isfinite(v) else float(v) for v in np.asarray(d[k], float)]
        for k in ("position_sigma_m", "height_m", "height_sigma_m"):
            d[k] = float(d[k])
        for k in ("revision", "stamp_ns", "first_stamp_ns", "support_scanlines", "n_cells"):
            d[k] = int(d[k])
        d["is_new"] = bool(d["is_new"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TriggerEvent:
        """Inverse of :meth:`to_dict`."""
        arrays = {
            k: np.array([np.nan if v is None else v for v in d[k]], float)
            for k in ("position_ned", "footprint_m", "bbox_ne")
        }
        rest = {k: d[k] for k in cls.__dataclass_fields__ if k not in arrays}
        return cls(**rest, **arrays)


# ---------------------------------------------------------------------------------------------
# Candidates: pure function of the cells
# ---------------------------------------------------------------------------------------------


@dataclass
class _Raster:
    height: np.ndarray  # (rows=north, cols=east) float64, NaN unobserved
    support: np.ndarray  # int64
    down: np.ndarray | None  # float64 NaN where unknown
    top_sigma: np.ndarray | None  # float64 NaN where unknown
    north0: float
    east0: float
    cell: float


def _check_cells(cells: MapCells) -> None:
    c = float(cells.cell_size_m)
    if not math.isfinite(c) or c <= 0:
        raise TriggerInputError(f"cell_size_m must be finite and > 0, got {cells.cell_size_m!r}")
    names = ["north_m", "east_m", "top_height_m", "count", "support"]
    if cells.seafloor_down_m is not None:
        names.append("seafloor_down_m")
    if cells.top_sigma_m is not None:
        names.append("top_sigma_m")
    k = None
    for name in names:
        a = np.asarray(getattr(cells, name))
        if a.ndim != 1:
            raise TriggerInputError(f"MapCells.{name} must be 1-D, got shape {a.shape}")
        if k is None:
            k = a.shape[0]
        elif a.shape[0] != k:
            raise TriggerInputError(f"MapCells.{name} has {a.shape[0]} cells, north_m has {k}")
    for name in ("north_m", "east_m"):
        if not np.isfinite(np.asarray(getattr(cells, name), float)).all():
            raise TriggerInputError(f"MapCells.{name} must be finite (NaN or inf present)")


def _raster(cells: MapCells, max_cells: int, origin_ne=None) -> _Raster | None:
    _check_cells(cells)
    c = float(cells.cell_size_m)
    n = np.asarray(cells.north_m, float)
    e = np.asarray(cells.east_m, float)
    h = np.asarray(cells.top_height_m, float)
    cnt = np.asarray(cells.count)
    use = (cnt > 0) & np.isfinite(h)
    if not use.any():
        return None
    n, e, h = n[use], e[use], h[use]
    n0, e0 = float(n.min()), float(e.min())
    if origin_ne is not None:
        o_n, o_e = (float(v) for v in origin_ne)
        if not (math.isfinite(o_n) and math.isfinite(o_e)) or o_n > n0 + c / 4 or o_e > e0 + c / 4:
            raise TriggerInputError(
                f"origin_ne {origin_ne!r} must be finite and at or before the first cell ({n0}, {e0})"
            )
        n0, e0 = o_n, o_e
    fi, fj = (n - n0) / c, (e - e0) / c
    span = (float(fi.max()) + 1.0) * (float(fj.max()) + 1.0)  # checked before any int conversion overflows
    if span > max_cells:
        raise MapTooLargeError(
            f"the cells span {fi.max() + 1:.0f} x {fj.max() + 1:.0f} raster cells of {c} m, more than "
            f"max_raster_cells = {max_cells}: pass a window of the map around the vehicle"
        )
    i, j = np.rint(fi).astype(np.int64), np.rint(fj).astype(np.int64)
    off = max(float(np.abs(fi - i).max()), float(np.abs(fj - j).max()))
    if off > 0.25:
        raise TriggerInputError(
            f"cell centres are not on one grid of cell_size_m = {c} m (a centre is {off:.2f} cells off)"
        )
    shape = (int(i.max()) + 1, int(j.max()) + 1)
    if shape[0] * shape[1] > max_cells:
        raise MapTooLargeError(
            f"the cells span {shape[0]} x {shape[1]} = {shape[0] * shape[1]} raster cells of {c} m, more "
            f"than max_raster_cells = {max_cells}: pass a window of the map around the vehicle"
        )
    height = np.full(shape, np.nan)
    height[i, j] = h
    support = np.zeros(shape, np.int64)
    support[i, j] = np.asarray(cells.support)[use].astype(np.int64)
    down = None
    if cells.seafloor_down_m is not None:
        down = np.full(shape, np.nan)
        down[i, j] = np.asarray(cells.seafloor_down_m, float)[use]
    top_sigma = None
    if cells.top_sigma_m is not None:
        top_sigma = np.full(shape, np.nan)
        top_sigma[i, j] = np.asarray(cells.top_sigma_m, float)[use]
    return _Raster(height, support, down, top_sigma, n0, e0, c)


def _block_background(height: np.ndarray, block: int, radius_blocks: int) -> np.ndarray:
    """Per-cell background level: median of block medians over ``(2k+1)²`` blocks (NaN where no data)."""
    rows, cols = height.shape
    nbi, nbj = -(-rows // block), -(-cols // block)
    ii, jj = np.nonzero(np.isfinite(height))
    vals = height[ii, jj]
    key = (ii // block) * nbj + (jj // block)
    order = np.lexsort((vals, key))
    key, vals = key[order], vals[order]
    uk, start, counts = np.unique(key, return_index=True, return_counts=True)
    med = 0.5 * (vals[start + (counts - 1) // 2] + vals[start + counts // 2])
    blocks = np.full(nbi * nbj, np.nan)
    blocks[uk] = med
    blocks = blocks.reshape(nbi, nbj)
    k = radius_blocks
    padded = np.pad(blocks, k, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (2 * k + 1, 2 * k + 1))
    level = row_nanmedian(windows.reshape(nbi * nbj, -1)).reshape(nbi, nbj)
    return np.repeat(np.repeat(level, block, axis=0), block, axis=1)[:rows, :cols]


def row_nanmedian(x: np.ndarray) -> np.ndarray:
    """The median of each row of ``x`` (2-D) over its finite values, NaN for a row with none: what
    ``np.nanmedian(x, axis=1)`` gives (tested against it), ten times faster on the background's windows
    (sorted, NaN last, then the middle one or two of the finite values; nanmedian goes through masked
    arrays). On a 10-minute survey's map (58,000 windows of 81 blocks) 0.03 s against 0.3 s."""
    s = np.sort(x, axis=1)
    n = np.isfinite(x).sum(axis=1)
    lo = np.maximum((n - 1) // 2, 0)[:, None]
    hi = np.maximum(n // 2, 0)[:, None]
    with np.errstate(invalid="ignore"):
        med = 0.5 * (np.take_along_axis(s, lo, 1)[:, 0] + np.take_along_axis(s, hi, 1)[:, 0])
    med[n == 0] = np.nan
    return med


def _top_sigma(ras: _Raster, i0: int, i1: int, j0: int, j1: int, top: np.ndarray) -> float:
    """The mapper's σ of the tops that make an object's height (``top``: those cells of the window
    ``[i0:i1, j0:j1]``): their median, 0 where the map carries none. Not reduced by their number: the
    cells' errors are mostly the same navigation and tilt errors (services/common/heightgrid.py)."""
    if ras.top_sigma is None:
        return 0.0
    v = ras.top_sigma[i0:i1, j0:j1][top]
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else 0.0


def _disk(radius_cells: int) -> np.ndarray:
    r = max(int(radius_cells), 0)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def find_candidates(
    cells: MapCells,
    config: ObjectDetectorConfig,
    fallback_seafloor_down_m: float = math.nan,
    *,
    origin_ne=None,
) -> list[ObjectCandidate]:
    """Object candidates in the map's cells (module docstring, steps 1-6), largest first.

    ``fallback_seafloor_down_m``: NED down of the seafloor (m) used when ``cells.seafloor_down_m`` is
    absent (e.g. vehicle depth + altitude); NaN leaves the objects' down unknown. Candidates below
    ``min_height_m`` or ``min_area_m2`` are not returned; unconfirmed ones are (``confirmed`` False).
    ``origin_ne`` ``(2,)``: the centre of the raster's first cell (m; on the cells' grid, at or before the
    first cell with a height), where the background's blocks start; default the first cell's (a window
    of a map passes the whole map's: :func:`look_window`).
    Raises :class:`TriggerInputError` for unusable cells, :class:`MapTooLargeError` for a too large map.
    """
    ras = _raster(cells, config.max_raster_cells, origin_ne)
    if ras is None:
        return []
    c = ras.cell
    H = ras.height
    observed = np.isfinite(H)
    block = max(1, round(config.background_block_m / c))
    radius_blocks = max(1, math.ceil(config.background_radius_m / (block * c)))
    B = _block_background(H, block, radius_blocks)  # step 2
    with np.errstate(invalid="ignore"):
        raised = observed & (H - B > config.cluster_height_m)  # step 3
    if not raised.any():
        return []
    link = cv2.dilate(raised.astype(np.uint8), _disk(math.floor(config.link_distance_m / (2 * c) + 1e-9)))
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(link, connectivity=8)
    raised_per_label = np.bincount(labels[raised], minlength=n_labels)
    cell_area = c * c
    r_in = math.ceil(config.annulus_inner_m / c - 1e-9)
    r_out = math.ceil((config.annulus_inner_m + config.annulus_width_m) / c - 1e-9)
    ring_kernel_out, ring_kernel_in = _disk(r_out), _disk(r_in)
    rows, cols = H.shape
    out: list[ObjectCandidate] = []
    for lab in range(1, n_labels):
        if raised_per_label[lab] * cell_area < config.min_area_m2:
            continue
        x, y, w, h_, _ = stats[lab]
        i0, i1 = max(0, y - r_out - 1), min(rows, y + h_ + r_out + 1)
        j0, j1 = max(0, x - r_out - 1), min(cols, x + w + r_out + 1)
        Hc = H[i0:i1, j0:j1]
        member = (labels[i0:i1, j0:j1] == lab) & raised[i0:i1, j0:j1]
        m8 = member.astype(np.uint8)
        ring = cv2.dilate(m8, ring_kernel_out).astype(bool) & ~cv2.dilate(m8, ring_kernel_in).astype(bool)
        ring &= observed[i0:i1, j0:j1] & ~raised[i0:i1, j0:j1]
        ring_h = Hc[ring]
        # step 4: the local seafloor level, a median over the ring (robust to clutter and other objects)
        if ring_h.size >= config.min_annulus_cells:
            level = float(np.median(ring_h))
            scatter = _MAD_TO_SIGMA * float(np.median(np.abs(ring_h - level)))
            level_sigma = _MEDIAN_SE * scatter / math.sqrt(ring_h.size)
            from_ring = True
        else:
            bc = B[i0:i1, j0:j1][member]
            level = float(np.median(bc))
            hm = Hc[member]
            scatter = _MAD_TO_SIGMA * float(np.median(np.abs(hm - np.median(hm))))
            level_sigma = scatter
            from_ring = False
        # step 5: heights above that level; the object's height is a high quantile of its cells
        h_rel = Hc - level
        with np.errstate(invalid="ignore"):
            keep = member & (h_rel > config.cluster_height_m)
        n_keep = int(keep.sum())
        if n_keep * cell_area < config.min_area_m2:
            continue
        hk = h_rel[keep]
        height = float(np.quantile(hk, config.height_quantile))
        if height <= config.min_height_m:
            continue
        # step 6: footprint centroid of the top cells
        top = keep & (h_rel >= config.top_fraction * height)
        ti, tj = np.nonzero(top)
        n_top = ti.size
        north = ras.north0 + (i0 + ti) * c
        east = ras.east0 + (j0 + tj) * c
        centre = np.array([north.mean(), east.mean()])
        spread = 0.5 * (north.var() + east.var())
        pos_sigma = math.sqrt(c * c / 12.0 + spread / n_top)
        h_sigma = math.sqrt(
            level_sigma**2
            + scatter**2 / n_top
            + _top_sigma(ras, i0, i1, j0, j1, keep & (h_rel >= height)) ** 2
        )
        ki, kj = np.nonzero(keep)
        kn, ke = ras.north0 + (i0 + ki) * c, ras.east0 + (j0 + kj) * c
        bbox = np.array([kn.min() - c / 2, kn.max() + c / 2, ke.min() - c / 2, ke.max() + c / 2])
        down = fallback_seafloor_down_m
        if ras.down is not None:
            dr = ras.down[i0:i1, j0:j1][ring if from_ring else member]
            dr = dr[np.isfinite(dr)]
            if dr.size:
                # the mapper's seafloor is `level` below the true one: heights are measured from it
                down = float(np.median(dr)) - level
        support = int(ras.support[i0:i1, j0:j1][keep & (h_rel >= height)].max())
        out.append(
            ObjectCandidate(
                position_ne=centre,
                position_sigma_m=pos_sigma,
                footprint_m=np.array([bbox[1] - bbox[0], bbox[3] - bbox[2]]),
                bbox_ne=bbox,
                height_m=height,
                height_sigma_m=h_sigma,
                seafloor_level_m=level,
                seafloor_down_m=float(down),
                support_scanlines=support,
                n_cells=n_keep,
                area_m2=n_keep * cell_area,
                confirmed=support >= config.min_support_scanlines,
                level_from_annulus=from_ring,
                cluster_bbox_ne=np.array(
                    [
                        ras.north0 + (y - 0.5) * c,
                        ras.north0 + (y + h_ - 0.5) * c,
                        ras.east0 + (x - 0.5) * c,
                        ras.east0 + (x + w - 0.5) * c,
                    ]
                ),
            )
        )
    out.sort(key=lambda cand: -cand.n_cells)
    return out


@dataclass(frozen=True)
class LookWindow:
    """Where :meth:`ObjectTracker.raise_new` looks after one scan line (see :func:`look_window`); all
    ``[north_min, north_max, east_min, east_max]`` in metres (cell edges), world NED.

    ``region_ne``: the cells to pass. ``origin_ne`` ``(2,)``: the raster origin to pass to
    :func:`find_candidates` (a cell centre on the whole map's background blocks). ``exact_ne``: where
    the window's background equals the whole map's; a cluster that lies, grown by its ring and the link
    distance, inside it is found as on the whole map. ``line_ne``: the scan line's extent.
    """

    region_ne: np.ndarray
    origin_ne: np.ndarray
    exact_ne: np.ndarray
    line_ne: np.ndarray


def _ring_cells(config: ObjectDetectorConfig, c: float) -> int:
    """Cells beyond a cluster's linked extent that its candidate reads (ring, link), plus one."""
    r_out = math.ceil((config.annulus_inner_m + config.annulus_width_m) / c - 1e-9)
    link = math.floor(config.link_distance_m / (2 * c) + 1e-9)
    return max(r_out, 2 * link) + 1


def look_window(
    line_north_m, line_east_m, map_extent_ne, config: ObjectDetectorConfig, cell_size_m: float, reach_m: float
) -> LookWindow:
    """The window of the map to look at after a scan line (module docstring, a look at a window).

    ``line_north_m``, ``line_east_m`` ``(K,)``: the line's points (m). ``map_extent_ne`` ``(4,)``: cell
    edges ``[north_min, north_max, east_min, east_max]`` (m) of the whole map's cells that have a height
    (:meth:`services.common.heightgrid.HeightGrid.extent` with ``confirmed=True``): its raster's extent.
    ``reach_m``: how far from the line an object may extend and still be raised from the window (m).
    Where the window reaches the map's own edge, the exact zone is unbounded on that side (nothing lies
    beyond it on the map either).
    """
    c = float(cell_size_m)
    block = max(1, round(config.background_block_m / c))
    radius_blocks = max(1, math.ceil(config.background_radius_m / (block * c)))
    pad = (radius_blocks + 1) * block  # cells whose background the exact zone's cells read
    grow = math.ceil(reach_m / c - 1e-9) + _ring_cells(config, c)
    n = np.asarray(line_north_m, float)
    e = np.asarray(line_east_m, float)
    li0, li1 = math.floor(n.min() / c), math.floor(n.max() / c) + 1  # cell index range [i0, i1)
    lj0, lj1 = math.floor(e.min() / c), math.floor(e.max() / c) + 1
    m0, m1, m2, m3 = (round(float(v) / c) for v in map_extent_ne)  # cell index edges
    oi, oj = m0, m2

    def span(lo: int, hi: int, origin: int) -> tuple[int, int]:
        start = origin + math.floor((lo - grow - pad - origin) / block) * block  # on the map's blocks
        stop = origin + math.ceil((hi + grow + pad - origin) / block) * block
        return max(start, origin), stop

    wi0, wi1 = span(li0, li1, oi)
    wj0, wj1 = span(lj0, lj1, oj)
    exact = np.array([wi0 + pad, wi1 - pad, wj0 + pad, wj1 - pad], float) * c
    for k, (at_edge, side) in enumerate(((wi0 <= m0, -1), (wi1 >= m1, 1), (wj0 <= m2, -1), (wj1 >= m3, 1))):
        if at_edge:  # the map's own edge: nothing lies beyond it, on the window or on the map
            exact[k] = side * math.inf
    return LookWindow(
        region_ne=np.array([wi0, wi1, wj0, wj1], float) * c,
        origin_ne=np.array([(wi0 + 0.5) * c, (wj0 + 0.5) * c]),
        exact_ne=exact,
        line_ne=np.array([li0, li1, lj0, lj1], float) * c,
    )


# ---------------------------------------------------------------------------------------------
# One trigger per object
# ---------------------------------------------------------------------------------------------


def line_may_confirm(heights_m, config: ObjectDetectorConfig, tolerance_m: float) -> bool:
    """Whether a scan line can have confirmed an object, so a look at its window is worth its cost.

    A line changes the map where it confirms a cell's estimate: with one of its own within
    ``tolerance_m`` (the grid's) below it. A cell counts towards an object only ``cluster_height_m``
    above the background; so a line whose highest point is less than ``cluster_height_m - tolerance_m``
    above its own median (its seafloor, unless most of its beams are on an object: then the object is
    too large for a window anyway) adds no cell to an object: not to its top (``min_height_m`` up), nor
    to its flanks, which can be what makes its area enough. A cheap test, not an exact one (the median
    stands in for the background); the look at the whole map (``update_period_s``) covers the rest.
    """
    h = np.asarray(heights_m, float)
    if h.size == 0:
        return False
    return bool(h.max() - np.median(h) >= config.cluster_height_m - tolerance_m)


def _fallback_down(vehicle_position_ned, altitude_m: float | None) -> float:
    """NED down of the seafloor under the vehicle (depth + altitude), NaN when either is unknown."""
    vpos = np.asarray(vehicle_position_ned, float).reshape(3)
    if altitude_m is not None and math.isfinite(altitude_m) and math.isfinite(vpos[2]):
        return float(vpos[2] + altitude_m)
    return math.nan


def _bbox_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    return bool(
        a[0] - margin <= b[1] and b[0] - margin <= a[1] and a[2] - margin <= b[3] and b[2] - margin <= a[3]
    )


@dataclass
class TrackerCounters:
    """What :class:`ObjectTracker` did so far (for the service's health)."""

    updates: int = 0
    triggers: int = 0
    revisions: int = 0
    unconfirmed: int = 0
    absorbed: int = 0
    restored: int = 0
    window_looks: int = 0
    window_triggers: int = 0
    window_deferred: int = 0


class ObjectTracker:
    """Objects of the map across updates, legs and restarts; one trigger per object.

    ``update(cells, vehicle_position_ned, stamp_ns, altitude_m)`` returns the new triggers (``is_new``
    True, ``revision`` 0, each exactly once per object) and the revisions of known objects whose estimate
    changed (``is_new`` False, ``revision`` + 1), in that order. The caller persists every event
    (:class:`~services.detection_trigger.store.TriggerStore`) before publishing it; after a restart,
    :meth:`restore` with the stored events brings the objects back, so the same object seen again is a
    revision, never a second trigger.

    An object is matched by its *extent*: the union of the boxes of every cluster it was ever matched
    with, its revisions' and the parts it absorbed (an extended object seen as several clusters: a
    wreck's hull and its deckhouse, a 6 m hull mapped in pieces). A revision takes the largest part's
    box; the extent keeps the others, so a part absorbed in one look is still this object in the next,
    never a trigger of its own.
    """

    def __init__(self, config: ObjectDetectorConfig | None = None) -> None:
        self.config = config or ObjectDetectorConfig()
        self._objects: dict[str, TriggerEvent] = {}
        self._extent: dict[str, np.ndarray] = {}  # trigger id -> union of its clusters' boxes
        self._reserved: set[str] = set()
        self._next_index = 1
        self.counters = TrackerCounters()

    @property
    def objects(self) -> tuple[TriggerEvent, ...]:
        """The latest revision of every object, in the order they were raised."""
        return tuple(self._objects.values())

    def restore(self, events: Iterable[TriggerEvent]) -> None:
        """Reload objects from stored events (any order, any revisions; the highest revision wins)."""
        for ev in sorted(events, key=lambda ev: (ev.first_stamp_ns, ev.trigger_id, ev.revision)):
            known = self._objects.get(ev.trigger_id)
            self._grow(ev.trigger_id, ev.bbox_ne)
            if known is None or ev.revision >= known.revision:
                if known is None:
                    self.counters.restored += 1
                self._objects[ev.trigger_id] = ev
        self._next_index = max(self._next_index, len(self._objects) + 1)

    def reserve_ids(self, trigger_ids: Iterable[str]) -> None:
        """Never hand out these trigger ids (another dive's, in the same store) for a new object."""
        self._reserved.update(trigger_ids)

    def _new_ids(self) -> tuple[str, str]:
        prefix = self.config.id_prefix
        while True:
            k = self._next_index
            self._next_index += 1
            tid = f"{prefix}-{k:04d}"
            if tid not in self._objects and tid not in self._reserved:
                return tid, f"{prefix}-obj-{k:04d}"

    def update(
        self,
        cells: MapCells,
        vehicle_position_ned: np.ndarray,
        stamp_ns: int,
        altitude_m: float | None = None,
    ) -> list[TriggerEvent]:
        """Detect objects in ``cells`` (the map now) and return new triggers then revisions.

        ``vehicle_position_ned`` ``(3,)``: vehicle position (m, world NED); with ``altitude_m`` (m above the
        seafloor, None/NaN unknown) it gives the seafloor's down coordinate when the cells carry none.
        ``stamp_ns``: UTC ns of the map update.
        """
        cfg = self.config
        self.counters.updates += 1
        candidates = find_candidates(cells, cfg, _fallback_down(vehicle_position_ned, altitude_m))
        claimed: set[str] = set()
        new_events: list[TriggerEvent] = []
        revisions: list[TriggerEvent] = []
        for cand in candidates:  # largest first: a split object's biggest part takes the match
            match = self._match(cand)
            if match is not None:
                self._grow(match.trigger_id, cand.bbox_ne)
                if match.trigger_id in claimed:
                    self.counters.absorbed += 1
                    continue
                claimed.add(match.trigger_id)
                rev = self._revise(match, cand, stamp_ns)
                if rev is not None:
                    self._objects[rev.trigger_id] = rev
                    revisions.append(rev)
                    self.counters.revisions += 1
                continue
            if not cand.confirmed:
                self.counters.unconfirmed += 1
                continue
            ev = self._raise(cand, stamp_ns)
            claimed.add(ev.trigger_id)
            new_events.append(ev)
        return new_events + revisions

    def raise_new(
        self,
        cells: MapCells,
        window: LookWindow,
        vehicle_position_ned: np.ndarray,
        stamp_ns: int,
        altitude_m: float | None = None,
    ) -> list[TriggerEvent]:
        """The new triggers of a look at ``window`` of the map (``cells``: the map's cells inside
        ``window.region_ne``; the other arguments as :meth:`update`): every confirmed candidate that
        matches no known object, reaches the scan line and lies, grown by its ring and the link distance,
        inside ``window.exact_ne``, raised exactly as :meth:`update` on the whole map would raise it.
        Nothing is revised (module docstring); a candidate that another one of the window could absorb
        there (as :meth:`update` matches them: centres within ``match_gate_m``, or boxes overlapping) is
        left to the look at the whole map (counted in ``counters.window_deferred``)."""
        cfg = self.config
        self.counters.window_looks += 1
        fallback = _fallback_down(vehicle_position_ned, altitude_m)
        candidates = find_candidates(cells, cfg, fallback, origin_ne=window.origin_ne)
        margin = _ring_cells(cfg, float(cells.cell_size_m)) * float(cells.cell_size_m)
        gate, link = cfg.match_gate_m, cfg.link_distance_m / 2
        x = window.exact_ne

        def whole(c: ObjectCandidate) -> bool:  # found as on the whole map
            b = c.cluster_bbox_ne
            return (
                b[0] - margin >= x[0]
                and b[1] + margin <= x[1]
                and b[2] - margin >= x[2]
                and b[3] + margin <= x[3]
            )

        out: list[TriggerEvent] = []
        for cand in candidates:  # largest first, as update() takes them
            if not (
                cand.confirmed and whole(cand) and _bbox_overlap(cand.cluster_bbox_ne, window.line_ne, 0.0)
            ):
                continue
            if self._match(cand) is not None:
                continue
            # Another cluster close enough that, on the whole map, it revises a known object (or is raised)
            # and absorbs this one, as _match() would judge them there: the parts of one object (a hull and
            # its deckhouse). That look decides; this one revises nothing. A cluster the window holds only
            # in part may be larger on the whole map: it is judged with the gate as margin.
            beside = any(
                other is not cand
                and (
                    float(np.hypot(*(other.position_ne - cand.position_ne))) <= gate
                    or _bbox_overlap(other.bbox_ne, cand.bbox_ne, link if whole(other) else gate)
                )
                for other in candidates
            )
            if beside:
                self.counters.window_deferred += 1
                continue
            out.append(self._raise(cand, stamp_ns))
            self.counters.window_triggers += 1
        return out

    def _raise(self, cand: ObjectCandidate, stamp_ns: int) -> TriggerEvent:
        """A new trigger for ``cand`` (revision 0), kept as a known object from now on."""
        tid, oid = self._new_ids()
        ev = TriggerEvent(
            trigger_id=tid,
            object_id=oid,
            revision=0,
            is_new=True,
            stamp_ns=int(stamp_ns),
            first_stamp_ns=int(stamp_ns),
            position_ned=np.array([cand.position_ne[0], cand.position_ne[1], cand.seafloor_down_m]),
            position_sigma_m=cand.position_sigma_m,
            footprint_m=cand.footprint_m.copy(),
            bbox_ne=cand.bbox_ne.copy(),
            height_m=cand.height_m,
            height_sigma_m=cand.height_sigma_m,
            support_scanlines=cand.support_scanlines,
            n_cells=cand.n_cells,
        )
        self._objects[tid] = ev
        self._grow(tid, cand.bbox_ne)
        self.counters.triggers += 1
        return ev

    def _grow(self, trigger_id: str, bbox_ne: np.ndarray) -> None:
        """Widen the object's extent to hold ``bbox_ne`` (class docstring)."""
        b = np.asarray(bbox_ne, float)
        e = self._extent.get(trigger_id)
        self._extent[trigger_id] = (
            b.copy()
            if e is None
            else np.array([min(e[0], b[0]), max(e[1], b[1]), min(e[2], b[2]), max(e[3], b[3])])
        )

    def _match(self, cand: ObjectCandidate) -> TriggerEvent | None:
        best, best_d = None, math.inf
        margin = self.config.link_distance_m / 2
        for tid, obj in self._objects.items():
            d = float(np.hypot(*(obj.position_ned[:2] - cand.position_ne)))
            extent = self._extent.get(tid, obj.bbox_ne)
            if d <= self.config.match_gate_m or _bbox_overlap(extent, cand.bbox_ne, margin):
                if d < best_d:
                    best, best_d = obj, d
        return best

    def _revise(self, obj: TriggerEvent, cand: ObjectCandidate, stamp_ns: int) -> TriggerEvent | None:
        cfg = self.config
        moved = float(np.hypot(*(obj.position_ned[:2] - cand.position_ne)))
        dh = abs(obj.height_m - cand.height_m)
        dfoot = float(np.abs(obj.footprint_m - cand.footprint_m).max())
        if (
            moved <= cfg.revision_position_m
            and dh <= cfg.revision_height_m
            and dfoot <= cfg.revision_footprint_m
        ):
            return None
        down = cand.seafloor_down_m if math.isfinite(cand.seafloor_down_m) else float(obj.position_ned[2])
        return replace(
            obj,
            revision=obj.revision + 1,
            is_new=False,
            stamp_ns=int(stamp_ns),
            position_ned=np.array([cand.position_ne[0], cand.position_ne[1], down]),
            position_sigma_m=cand.position_sigma_m,
            footprint_m=cand.footprint_m.copy(),
            bbox_ne=cand.bbox_ne.copy(),
            height_m=cand.height_m,
            height_sigma_m=cand.height_sigma_m,
            support_scanlines=max(obj.support_scanlines, cand.support_scanlines),
            n_cells=cand.n_cells,
        )
