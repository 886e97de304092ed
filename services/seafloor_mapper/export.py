"""Exports of the seafloor map: PLY and LAS point clouds, a height-map PNG, a GeoTIFF and the grid as CSV.

Frames. The map lives in the world frame, NED metres whose (0, 0) is the mission origin (``DESIGN.md``
"Conventions"). Where that origin's geodetic position is known (a :class:`GeoOrigin`: the first fix
navigation accepted, or one a deploy file declares) the LAS, the GeoTIFF and the PNG are geo-referenced
through :mod:`services.common.geodesy`, the one module that converts; where it is not, they say so and
never claim a CRS.

PLY: local metres, **x = east, y = north, z = up = -down**: the world NED point ``(n, e, d)`` is written
``(e, n, -d)``, a right-handed east-north-up frame as point-cloud viewers expect; the height above the
local seafloor travels beside it (property ``height``). No geodetic reference.

LAS 1.4 (laspy, :func:`export_las`): point format 7 (format 6's 64-bit GPS time and LAS 1.4 return
fields, which WKT CRSs require, plus the RGB that shows the height colours in any viewer; format 6 has no
colour). ``X, Y`` = UTM easting, northing in the origin's zone, the CRS as an OGC WKT VLR (global
encoding WKT bit set); ``Z`` = the height above the local seafloor (m); the point's depth (m, positive
down) and ping seq as extra bytes; ``gps_time`` = Adjusted Standard GPS Time (GPS seconds - 1e9, global
encoding bit 0) from the ping's UTC stamp and the GPS-UTC leap seconds (:mod:`services.common.gps_time`,
18 s since 2017). Without an origin: ``X, Y`` = local east, north (m), no CRS VLR, WKT bit clear, the
system identifier :data:`LAS_SYSTEM_LOCAL` and a warning in the result (:data:`NO_ORIGIN_WARNING`).
Read it back with ``laspy.read`` (``las.header.parse_crs()``, ``las.depth``, ``las.ping_seq``).

GeoTIFF (rasterio, :func:`export_geotiff`): bands height, count and σ (float32, nodata NaN), north-up, in
the origin's azimuthal equidistant CRS (exact: the grid is built on true north and east at the origin)
or, on request, UTM with a fitted affine transform (the meridian convergence as a rotation); see there.
The map keeps no σ of a cell's top; :func:`cell_height_sigma` gives the scatter of the scan lines' looks.

PNG: the grid coloured by height (viridis) with a colour bar labelled in metres, metres on both axes
(north up by default, or north to the right for long straight tracks), empty cells light grey, and
optional overlays: the vehicle track, labelled markers (triggers) and, given ``origin``, a latitude /
longitude graticule (:func:`services.common.mapdraw.draw_height_map`).

Grid: CSV with a header (see :func:`export_grid_csv`), read back by :func:`read_grid_csv`.

:func:`collect_map_export` reads what the exports need from a map store (points with their pings'
stamps, the grid, counts and σ). No transport.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import laspy
import numpy as np
import rasterio
import rasterio.errors
from laspy.vlrs.known import WktCoordinateSystemVlr
from pyproj import CRS
from pyproj.enums import WktVersion
from rasterio.crs import CRS as RioCRS
from rasterio.transform import Affine

from schemas.errors import FlsightError

from ..common.geodesy import GeoOrigin
from ..common.gps_time import GpsTimeError, las_standard_gps_time
from ..common.heightgrid import GridImage, HeightGrid, cell_index
from ..common.mapdraw import (
    MapDrawError,
    MapMarker,
    RenderedMap,
    colour_limits,
    draw_height_map,
    height_colours,
)

__all__ = [
    "ExportError",
    "MapMarker",
    "RenderedMap",
    "height_colours",
    "export_ply",
    "read_ply",
    "LasExport",
    "export_las",
    "LAS_POINT_FORMAT",
    "LAS_SYSTEM_LOCAL",
    "NO_ORIGIN_WARNING",
    "GeoTiffExport",
    "GEOTIFF_BANDS",
    "export_geotiff",
    "cell_height_sigma",
    "MapExportInputs",
    "collect_map_export",
    "render_height_map_png",
    "export_grid_csv",
    "read_grid_csv",
]


class ExportError(FlsightError, ValueError):
    """An export cannot be written as asked (bad shapes, non-finite values, coordinates beyond the format)."""


def _check_points(points_ned, heights) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points_ned, dtype=np.float64)
    h = np.asarray(heights, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ExportError(f"points_ned must be (K, 3) NED metres, got shape {p.shape}")
    if h.shape != (p.shape[0],):
        raise ExportError(f"heights must be ({p.shape[0]},) like points_ned, got shape {h.shape}")
    if not (np.isfinite(p).all() and np.isfinite(h).all()):
        raise ExportError("points_ned and heights must be finite")
    return p, h


# --------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------

_PLY_DTYPE = np.dtype(
    [
        ("x", "<f8"),
        ("y", "<f8"),
        ("z", "<f8"),
        ("height", "<f4"),
        ("ping_seq", "<i4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
    ]
)
_PLY_TYPES = {"<f8": "double", "<f4": "float", "<i4": "int", "|u1": "uchar"}
_PLY_NUMPY = {"double": "<f8", "float": "<f4", "int": "<i4", "uchar": "u1", "uint": "<u4", "short": "<i2"}


def export_ply(path, points_ned, heights, *, ping_seq=None, vmin=None, vmax=None) -> int:
    """Write a binary little-endian PLY point cloud; returns the number of points.

    ``points_ned`` ``(K, 3)`` world NED (m), ``heights`` ``(K,)`` above the local seafloor (m),
    ``ping_seq`` ``(K,)`` (or None: -1). Vertex properties: ``double x`` = east, ``double y`` = north,
    ``double z`` = -down (m, module docstring), ``float height`` (m), ``int ping_seq``, ``uchar
    red/green/blue`` (height on the viridis scale ``[vmin, vmax]``, default the heights' range).
    """
    p, h = _check_points(points_ned, heights)
    k = p.shape[0]
    v = np.empty(k, dtype=_PLY_DTYPE)
    v["x"], v["y"], v["z"] = p[:, 1], p[:, 0], -p[:, 2]
    v["height"] = h
    v["ping_seq"] = -1 if ping_seq is None else np.asarray(ping_seq).astype(np.int64)
    rgb = height_colours(h, *colour_limits(h, vmin, vmax))
    v["red"], v["green"], v["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    props = "".join(f"property {_PLY_TYPES[_PLY_DTYPE[n].str]} {n}\n" for n in _PLY_DTYPE.names)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        "comment flsight seafloor point cloud\n"
        "comment axes: x = east (m), y = north (m), z = up = -down (m), from world NED\n"
        "comment height: metres above the local seafloor\n"
        f"element vertex {k}\n{props}end_header\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(v.tobytes())
    return k


def read_ply(path) -> np.ndarray:
    """Read the vertices of a binary little-endian PLY with one ``vertex`` element (as written by
    :func:`export_ply`) into a structured array of its properties. Raises :class:`ExportError` otherwise."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ExportError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ExportError(f"{path}: only binary_little_endian PLY is read here")
    n, fields = None, []
    for line in lines:
        parts = line.split()
        if parts[:2] == ["element", "vertex"]:
            n = int(parts[2])
        elif parts and parts[0] == "element":
            raise ExportError(f"{path}: only a vertex element is read here, found {line!r}")
        elif parts and parts[0] == "property":
            fields.append((parts[2], _PLY_NUMPY[parts[1]]))
    if n is None:
        raise ExportError(f"{path}: no vertex element")
    return np.frombuffer(data, dtype=np.dtype(fields), count=n, offset=end + len(b"end_header\n"))


# --------------------------------------------------------------------------------------------
# LAS 1.4 (laspy)
# --------------------------------------------------------------------------------------------

LAS_POINT_FORMAT = 7  # LAS 1.4 format 7: format 6 (64-bit GPS time, 4-bit returns) plus 16-bit RGB
LAS_SYSTEM_GEOREFERENCED = "flsight seafloor_mapper"
LAS_SYSTEM_LOCAL = "flsight LOCAL ENU m, no CRS"  # <= 32 characters (LAS system identifier)
NO_ORIGIN_WARNING = (
    "the map's frame has no geodetic origin: the LAS holds local mission metres (X east, Y north of the "
    "mission origin) and declares no CRS; give the export an origin (GeoOrigin) to geo-reference it"
)
NO_STAMPS_WARNING = "no point stamps were given: every gps_time is 0, which is not a time"


@dataclass(frozen=True)
class LasExport:
    """What :func:`export_las` wrote: ``n_points``; ``crs`` (the pyproj CRS of the WKT VLR, or None for
    a local file); ``point_format`` (7); ``scale`` and ``offset`` ``(3,)`` (m) of X, Y, Z; ``warnings``:
    sentences the caller should show (no origin, no stamps)."""

    n_points: int
    crs: CRS | None
    point_format: int
    scale: tuple[float, float, float]
    offset: tuple[float, float, float]
    warnings: tuple[str, ...] = ()


def export_las(
    path,
    points_ned,
    heights,
    *,
    ping_seq=None,
    stamps_ns=None,
    origin: GeoOrigin | None = None,
    depths=None,
    sigmas=None,
    scale_m: float = 0.001,
    vmin=None,
    vmax=None,
    created: dt.date | None = None,
) -> LasExport:
    """Write a LAS 1.4 point cloud, point data record format 7, with laspy; returns a :class:`LasExport`.

    ``points_ned`` ``(K, 3)`` world NED (m), ``heights`` ``(K,)`` above the local seafloor (m),
    ``ping_seq`` ``(K,)`` ints (or None), ``stamps_ns`` ``(K,)`` UTC POSIX ns of each point's ping (or None),
    ``origin``: the geodetic position of the NED frame's (0, 0) (or None: module docstring, "LAS"),
    ``depths`` ``(K,)`` (m, positive down; default the points' NED down). Per point:

    * ``X``, ``Y``: with ``origin``, UTM easting and northing (m) in ``origin.utm_crs``
      (:meth:`GeoOrigin.to_utm`); without, local east and north (m). ``Z``: ``heights`` (m above the
      local seafloor). Stored as int32 counts of ``scale_m`` (default 1 mm) from a per-axis offset (the
      axis minimum floored to a whole metre);
    * extra bytes ``depth`` (float64, m, positive down), ``ping_seq`` (int64, -1 if None) and
      ``height_sigma`` (float64, m: ``sigmas``, each height's 1-σ; NaN where not known or None);
      ``point_source_id`` = ``ping_seq`` mod 65536 (a ping is one scan line, LAS's "source");
    * ``gps_time``: LAS 1.4 Adjusted Standard GPS Time, GPS seconds - 1e9 (global encoding bit 0), from
      ``stamps_ns`` with the GPS-UTC leap seconds (:mod:`services.common.gps_time`); 0 if None;
    * return 1 of 1, classification 0 (never classified), intensity 0 (no echo strength is stored), RGB
      = the height on the viridis scale ``[vmin, vmax]`` (16-bit).

    With ``origin`` the CRS is an OGC WKT (WKT1, the LAS 1.4 R15 dialect: "not ESRI WKT") VLR and the
    global encoding's WKT bit is set; without, no CRS VLR, the WKT bit clear and the system identifier
    :data:`LAS_SYSTEM_LOCAL`. ``created`` sets the creation day and year (default: today, UTC). Raises
    :class:`ExportError` on bad shapes, non-finite values, or coordinates that int32 counts cannot hold.
    """
    p, h = _check_points(points_ned, heights)
    k = p.shape[0]
    if not (math.isfinite(scale_m) and scale_m > 0):
        raise ExportError(f"scale_m must be > 0 m, got {scale_m!r}")
    depth = p[:, 2] if depths is None else np.asarray(depths, dtype=np.float64)
    if depth.shape != (k,) or not np.isfinite(depth).all():
        raise ExportError(f"depths must be ({k},) finite metres like points_ned, got shape {depth.shape}")
    seq = np.full(k, -1, np.int64) if ping_seq is None else np.asarray(ping_seq).astype(np.int64)
    if seq.shape != (k,):
        raise ExportError(f"ping_seq must be ({k},) like points_ned, got shape {seq.shape}")
    sig = np.full(k, np.nan) if sigmas is None else np.asarray(sigmas, dtype=np.float64)
    if sig.shape != (k,) or (sig < 0).any() or np.isinf(sig).any():
        raise ExportError(f"sigmas must be ({k},) metres >= 0 (NaN: unknown), got shape {sig.shape}")
    warnings: list[str] = []
    if stamps_ns is None:
        gps = np.zeros(k)
        if k:
            warnings.append(NO_STAMPS_WARNING)
    else:
        stamps = np.asarray(stamps_ns)
        if stamps.shape != (k,):
            raise ExportError(f"stamps_ns must be ({k},) like points_ned, got shape {stamps.shape}")
        try:
            gps = las_standard_gps_time(stamps)
        except GpsTimeError as exc:
            raise ExportError(str(exc)) from None
    if origin is None:
        x, y, crs = p[:, 1], p[:, 0], None
        warnings.insert(0, NO_ORIGIN_WARNING)
    else:
        x, y = origin.to_utm(p[:, 0], p[:, 1])
        crs = origin.utm_crs
    xyz = np.column_stack([x, y, h]).reshape(k, 3)
    offset = np.floor(xyz.min(axis=0)) if k else np.zeros(3)
    if k and np.round((xyz - offset) / scale_m).max() > np.iinfo(np.int32).max:
        raise ExportError(
            f"the points span {np.ptp(xyz, axis=0).max():.0f} m, beyond int32 counts of {scale_m} m: "
            "export with a coarser scale_m"
        )

    header = laspy.LasHeader(version="1.4", point_format=LAS_POINT_FORMAT)
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams("depth", np.float64, description="depth, positive down (m)"),
            laspy.ExtraBytesParams("ping_seq", np.int64, description="sonar ping seq (-1 unknown)"),
            laspy.ExtraBytesParams("height_sigma", np.float64, description="1-sigma of Z (m), NaN unknown"),
        ]
    )
    header.offsets, header.scales = offset, np.full(3, scale_m)
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    if crs is not None:
        header.vlrs.append(WktCoordinateSystemVlr(crs.to_wkt(WktVersion.WKT1_GDAL)))
        header.global_encoding.wkt = True
    header.system_identifier = LAS_SYSTEM_GEOREFERENCED if crs is not None else LAS_SYSTEM_LOCAL
    header.generating_software = "flsight export.py (laspy)"
    header.creation_date = created or dt.datetime.now(dt.timezone.utc).date()
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.depth = depth
    las.ping_seq = seq
    las.height_sigma = sig
    las.point_source_id = (seq % 65536).astype(np.uint16)
    las.gps_time = gps
    las.return_number = np.ones(k, np.uint8)
    las.number_of_returns = np.ones(k, np.uint8)
    rgb = height_colours(h, *colour_limits(h, vmin, vmax)).astype(np.uint16) * 257
    las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    try:
        las.write(str(path))
    except OSError as exc:
        raise ExportError(f"{path}: cannot write the LAS: {exc}") from None
    return LasExport(
        n_points=k,
        crs=crs,
        point_format=LAS_POINT_FORMAT,
        scale=(scale_m,) * 3,
        offset=tuple(float(v) for v in offset),
        warnings=tuple(warnings),
    )


# --------------------------------------------------------------------------------------------
# GeoTIFF (rasterio)
# --------------------------------------------------------------------------------------------

GEOTIFF_BANDS = ("height_m", "count", "sigma_m", "top_sigma_m")


@dataclass(frozen=True)
class GeoTiffExport:
    """What :func:`export_geotiff` wrote: ``crs`` (pyproj), ``transform`` (the affine pixel-corner ->
    CRS map, rasterio's ``Affine``), ``shape`` ``(rows, cols)``, ``bands`` (their descriptions, in band
    order), ``fit_residual_m``: for ``crs="utm"`` the largest distance between the affine map and
    :meth:`GeoOrigin.to_utm` over the grid (m; 0 for ``crs="local"``, which is exact)."""

    crs: CRS
    transform: Affine
    shape: tuple[int, int]
    bands: tuple[str, ...]
    fit_residual_m: float


def _check_grid(values, extent, cell_size) -> tuple[np.ndarray, tuple[float, float, float, float], float]:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2 or v.size == 0:
        raise ExportError(f"grid must be a non-empty 2-D array, got shape {v.shape}")
    n0, n1, e0, e1 = (float(x) for x in extent)
    c = float(cell_size)
    if not (
        c > 0
        and math.isclose((n1 - n0) / c, v.shape[0], abs_tol=1e-6)
        and math.isclose((e1 - e0) / c, v.shape[1], abs_tol=1e-6)
    ):
        raise ExportError(
            f"extent {extent!r} / cell_size {cell_size} does not match the grid's shape {v.shape}"
        )
    return v, (n0, n1, e0, e1), c


def export_geotiff(
    path,
    grid_values,
    extent,
    cell_size,
    origin: GeoOrigin,
    counts=None,
    sigma=None,
    top_sigma=None,
    *,
    crs: str = "local",
    max_fit_residual_m: float | None = None,
) -> GeoTiffExport:
    """Write the height grid as a four-band float32 GeoTIFF (rasterio); returns a :class:`GeoTiffExport`.

    ``grid_values`` ``(rows = north ascending, cols = east ascending)`` heights (m above the local
    seafloor, NaN empty) with ``extent`` ``[north_min, north_max, east_min, east_max]`` (m, cell edges)
    and ``cell_size`` (m), as :meth:`HeightGrid.grid` gives them; ``counts``, ``sigma``, ``top_sigma``:
    the same shape (points per cell, :func:`cell_height_sigma`, the grid's ``top_sigma``: the σ of each
    confirmed top, issue 15 item 7), or None. Bands, north-up (row 0 is the northern edge): 1
    ``height_m``, 2 ``count``, 3 ``sigma_m`` (the looks' scatter), 4 ``top_sigma_m``; nodata NaN; a band
    not given is all NaN and its description says so. ``origin``: the geodetic position of the NED
    frame's (0, 0) (required: a GeoTIFF without one would be a picture, use :func:`export_grid_csv`).

    ``crs``: the grid's rows and columns run along true north and east *at the origin*; UTM's grid north
    differs from true north by the meridian convergence (about ``(lon - lon_zone_centre) sin(lat)``: 2.6°
    at 3° from the zone's central meridian at 60° N, 4.5 m across a 100 m map).

    * ``"local"`` (default): the origin's azimuthal equidistant CRS (:attr:`GeoOrigin.local_crs`, the
      frame the map is built in) with a north-up transform: exact, no cell resampled. GDAL-based tools
      (QGIS, gdalwarp) read it and reproject on the fly;
    * ``"utm"``: :attr:`GeoOrigin.utm_crs` with an affine transform (rotation by the convergence and
      UTM's scale factor) fitted by least squares to :meth:`GeoOrigin.to_utm` on a 9 x 9 lattice of the
      grid's cell corners: no cell resampled either, but a rotated geotransform that some tools ignore.
      The fit's residual is the projection's curvature (well under 1 mm over 1 km); above
      ``max_fit_residual_m`` (default a tenth of a cell) :class:`ExportError` says to use ``"local"``.

    Raises :class:`ExportError` on bad shapes, a missing origin, an unknown ``crs`` or an unwritable path.
    """
    v, (n0, n1, e0, e1), c = _check_grid(grid_values, extent, cell_size)
    if not isinstance(origin, GeoOrigin):
        raise ExportError(
            "a GeoTIFF needs the map's geodetic origin (a GeoOrigin), got "
            f"{origin!r}; without one export the grid as CSV (export_grid_csv)"
        )
    rows, cols = v.shape
    bands = [v]
    names = list(GEOTIFF_BANDS)
    for i, extra in ((1, counts), (2, sigma), (3, top_sigma)):
        if extra is None:
            bands.append(np.full(v.shape, np.nan))
            names[i] += " (not provided)"
        else:
            a = np.asarray(extra, dtype=np.float64)
            if a.shape != v.shape:
                raise ExportError(f"{GEOTIFF_BANDS[i]} must have the grid's shape {v.shape}, got {a.shape}")
            bands.append(a)
    residual = 0.0
    if crs == "local":
        out_crs = origin.local_crs
        transform = Affine(c, 0.0, e0, 0.0, -c, n1)  # x = east, y = north; row 0 at the north edge
    elif crs == "utm":
        out_crs = origin.utm_crs
        col, row = np.meshgrid(np.linspace(0, cols, 9), np.linspace(0, rows, 9))
        col, row = col.ravel(), row.ravel()
        x, y = origin.to_utm(n1 - row * c, e0 + col * c)
        design = np.column_stack([col, row, np.ones_like(col)])
        (a, b, xoff), *_ = np.linalg.lstsq(design, x, rcond=None)
        (d, e, yoff), *_ = np.linalg.lstsq(design, y, rcond=None)
        transform = Affine(a, b, xoff, d, e, yoff)
        residual = float(np.hypot(design @ [a, b, xoff] - x, design @ [d, e, yoff] - y).max())
        limit = c / 10.0 if max_fit_residual_m is None else float(max_fit_residual_m)
        if residual > limit:
            raise ExportError(
                f"the map is too large for one affine map to UTM: {residual:.4f} m off somewhere "
                f"(limit {limit:.4f} m); export it with crs='local'"
            )
    else:
        raise ExportError(f"crs must be 'local' or 'utm', got {crs!r}")
    stack = np.flip(np.stack(bands), axis=1).astype(np.float32)  # north-up: flip the rows
    profile = dict(
        driver="GTiff", width=cols, height=rows, count=len(bands), dtype="float32", nodata=np.nan,
        crs=RioCRS.from_wkt(out_crs.to_wkt()), transform=transform, compress="deflate",
    )  # fmt: skip
    try:
        with rasterio.open(str(path), "w", **profile) as dst:
            dst.write(stack)
            for i, name in enumerate(names, start=1):
                dst.set_band_description(i, name)
            dst.update_tags(1, units="m", meaning="height above the local seafloor (confirmed top)")
            dst.update_tags(2, units="points", meaning="sonar points that fell in the cell")
            dst.update_tags(3, units="m", meaning=SIGMA_MEANING)
            dst.update_tags(4, units="m", meaning=TOP_SIGMA_MEANING)
            dst.update_tags(
                origin_lat_deg=repr(origin.lat_deg),
                origin_lon_deg=repr(origin.lon_deg),
                grid_axes="true north and east at the origin (world NED)",
                cell_size_m=repr(c),
                software="flsight export.py (rasterio)",
            )
    except (rasterio.errors.RasterioError, OSError) as exc:
        raise ExportError(f"{path}: cannot write the GeoTIFF: {exc}") from None
    return GeoTiffExport(
        crs=out_crs, transform=transform, shape=(rows, cols), bands=tuple(names), fit_residual_m=residual
    )


SIGMA_MEANING = (
    "sample standard deviation of the scan lines' estimates of the cell (each ping's highest point in "
    "it), NaN where fewer than 2 pings put a point in the cell"
)


TOP_SIGMA_MEANING = (
    "1-sigma of the confirmed top (band 1), propagated from navigation's altitude and attitude sigma, the "
    "range cell and the mount's tilt sigma (services.common.geometry.height_sigma); NaN where unknown"
)


def cell_height_sigma(points_ned, heights, line_ids, extent, cell_size) -> np.ndarray:
    """The σ band of :func:`export_geotiff`: per cell of the grid ``extent`` / ``cell_size``, the sample
    standard deviation (ddof 1, m) of the cell's per-scan-line estimates, NaN where fewer than two lines.

    Not the σ of the top (that is the grid's ``top_sigma``, propagated from the instruments, GeoTIFF band
    4): a cell's top is one confirmed estimate, not a mean (services/common/heightgrid.py). This is the
    scatter of the looks: each scan line's
    estimate of a cell is the highest point that ping put in it (what :class:`HeightGrid` keeps per
    line), ``line_ids`` ``(K,)`` naming the line of each point (unique across dives). Paper 001 III-D:
    a ping before the critical point underestimates, so this scatter holds the growth too and is an
    upper bound of the plateau's own spread; one look has no spread (NaN). ``points_ned`` ``(K, 3)``
    NED (m), ``heights`` ``(K,)`` (m); points outside the extent are ignored.
    """
    p, h = _check_points(points_ned, heights)
    ids = np.asarray(line_ids).astype(np.int64)
    if ids.shape != h.shape:
        raise ExportError(f"line_ids must be ({h.shape[0]},) like heights, got shape {ids.shape}")
    n0, n1, e0, e1 = (float(v) for v in extent)
    c = float(cell_size)
    rows, cols = round((n1 - n0) / c), round((e1 - e0) / c)
    i, j = cell_index(p[:, 0], p[:, 1], c)
    r, q = i - round(n0 / c), j - round(e0 / c)
    inside = (r >= 0) & (r < rows) & (q >= 0) & (q < cols)
    cell, ids, h = r[inside] * cols + q[inside], ids[inside], h[inside]
    sigma = np.full(rows * cols, np.nan)
    if cell.size:
        # one estimate per (cell, line): the line's highest point in the cell (sorted runs, reduceat)
        order = np.lexsort((ids, cell))
        cell, ids, h = cell[order], ids[order], h[order]
        starts = np.flatnonzero(np.r_[True, (cell[1:] != cell[:-1]) | (ids[1:] != ids[:-1])])
        est = np.maximum.reduceat(h, starts)
        which = cell[starts]
        n = np.bincount(which, minlength=rows * cols)
        s1 = np.bincount(which, est, minlength=rows * cols)
        mean = np.divide(s1, n, out=np.zeros_like(s1), where=n > 0)
        s2 = np.bincount(which, (est - mean[which]) ** 2, minlength=rows * cols)  # two-pass: no cancellation
        ok = n >= 2
        sigma[ok] = np.sqrt(s2[ok] / (n[ok] - 1))
    return sigma.reshape(rows, cols)


@dataclass(frozen=True)
class MapExportInputs:
    """What :func:`collect_map_export` read from a map store for the exports: per point ``points_ned``
    ``(K, 3)`` (m), ``heights`` ``(K,)`` (m), ``ping_seq`` ``(K,)``, ``stamps_ns`` ``(K,)`` (the UTC
    stamp of the point's ping), ``line_ids`` ``(K,)`` (unique across dives); ``grid`` the rebuilt
    :class:`HeightGrid`; ``image`` its top heights (:class:`GridImage`), ``counts``, ``sigma`` and
    ``top_sigma`` on the same cells (points per cell, NaN where empty; :func:`cell_height_sigma`; the σ
    of each top); ``height_sigmas`` ``(K,)`` each point's height σ (NaN where not known)."""

    points_ned: np.ndarray
    heights: np.ndarray
    ping_seq: np.ndarray
    stamps_ns: np.ndarray
    line_ids: np.ndarray
    grid: HeightGrid
    image: GridImage
    counts: np.ndarray
    sigma: np.ndarray
    top_sigma: np.ndarray
    height_sigmas: np.ndarray


def collect_map_export(store, dives: str = "all", cell_size_m: float | None = None) -> MapExportInputs:
    """Read the points, their pings' stamps and the grid of ``dives`` ("all", "this" or a dive id) from a
    :class:`~services.seafloor_mapper.store.MapStore`, through its public readers, dive by dive (a ping
    seq is unique only within its dive). Raises :class:`ExportError` when the map has no points."""
    wanted = [d.dive for d in store.dives()]
    if dives == "this":
        wanted = [store.dive]
    elif dives != "all":
        wanted = [dives]
    parts = []
    for k, dive in enumerate(wanted):
        with store.snapshot():  # a mapper may be writing: one state of the file
            p, h, seq, _ = store.points(dive)
            hs = store.height_sigmas(dive)
            line_seq, line_stamp, _ = store.scanlines(dive)
        order = np.argsort(line_seq)
        at = np.searchsorted(line_seq[order], seq)
        if seq.size and not np.array_equal(line_seq[order][np.clip(at, 0, max(0, order.size - 1))], seq):
            raise ExportError(f"dive {dive!r}: a point's ping is not among the dive's scan lines")
        stamps = line_stamp[order][at] if seq.size else np.empty(0, np.int64)
        parts.append((p, h, seq, stamps, (np.int64(k) << 40) + seq, hs))
    if not parts or not sum(len(x[1]) for x in parts):
        raise ExportError(f"{store.path}: the map holds no points for dives={dives!r}")
    points, heights, seq, stamps, ids, hsig = (np.concatenate(x) for x in zip(*parts, strict=True))
    grid = store.load_grid(cell_size_m, dives=dives)
    image = grid.grid()
    counts = grid.grid(image.extent, field="count").values
    sigma = cell_height_sigma(points, heights, ids, image.extent, image.cell_size)
    top_sigma = grid.grid(image.extent, field="top_sigma").values
    return MapExportInputs(points, heights, seq, stamps, ids, grid, image, counts, sigma, top_sigma, hsig)


# --------------------------------------------------------------------------------------------
# Height-map PNG
# --------------------------------------------------------------------------------------------


def render_height_map_png(path, grid, extent, cell_size, track_ne=None, markers=None, title=None, **options):
    """Draw the height map (:func:`services.common.mapdraw.draw_height_map`, same arguments and options)
    and write it as a PNG at ``path``; returns the :class:`RenderedMap`. Raises :class:`ExportError`."""
    try:
        out = draw_height_map(grid, extent, cell_size, track_ne, markers, title, **options)
    except MapDrawError as exc:
        raise ExportError(str(exc)) from None
    if not cv2.imwrite(str(path), out.image):
        raise ExportError(f"{path}: OpenCV could not write the PNG (check the folder and the .png suffix)")
    return out


# --------------------------------------------------------------------------------------------
# Numeric grid
# --------------------------------------------------------------------------------------------

_CSV_META = re.compile(r"cell_size_m=([^;]+); extent_ned_m=([^;]+);")


def export_grid_csv(path, grid, extent, cell_size, values_meaning: str = "height above seafloor (m)") -> None:
    """Write the grid as CSV: one ``#`` comment line, a header row of cell-centre easts, then one row per
    cell row with its centre north first.

    Line 1: ``# flsight height grid v1; cell_size_m=C; extent_ned_m=N0,N1,E0,E1; rows=north ascending;
    columns=east ascending; values=height above seafloor (m); empty=nan`` (``values_meaning`` in place of
    the height's, for another field of the grid: ``1-sigma of the top (m)``). Line 2: ``north_m/east_m`` then
    the east (m) of every column's centre. Then per row: its north (m) centre and the values (m, 4
    decimals, ``nan`` where empty). ``numpy.genfromtxt(path, delimiter=",", comments="#")`` reads it, as
    does :func:`read_grid_csv`.
    """
    values = np.asarray(grid, dtype=np.float64)
    if values.ndim != 2:
        raise ExportError(f"grid must be 2-D, got shape {values.shape}")
    n0, n1, e0, e1 = (float(v) for v in extent)
    rows, cols = values.shape
    if not (
        math.isclose((n1 - n0) / cell_size, rows, abs_tol=1e-6)
        and math.isclose((e1 - e0) / cell_size, cols, abs_tol=1e-6)
    ):
        raise ExportError(
            f"extent {extent!r} / cell_size {cell_size} does not match the grid's shape {values.shape}"
        )
    north = n0 + (np.arange(rows) + 0.5) * cell_size
    east = e0 + (np.arange(cols) + 0.5) * cell_size
    with open(path, "w", encoding="ascii") as f:
        f.write(
            f"# flsight height grid v1; cell_size_m={cell_size!r}; extent_ned_m={n0!r},{n1!r},{e0!r},{e1!r}; "
            f"rows=north ascending; columns=east ascending; values={values_meaning}; empty=nan\n"
        )
        f.write("north_m/east_m," + ",".join(f"{e:.4f}" for e in east) + "\n")
        for n, row in zip(north, values, strict=True):
            f.write(f"{n:.4f}," + ",".join("nan" if not np.isfinite(v) else f"{v:.4f}" for v in row) + "\n")


def read_grid_csv(path) -> tuple[np.ndarray, np.ndarray, float]:
    """Read :func:`export_grid_csv`'s file back: ``(grid, extent [n0, n1, e0, e1], cell_size)``."""
    with open(path, encoding="ascii") as f:
        first = f.readline()
    m = _CSV_META.search(first)
    if not first.startswith("# flsight height grid v1") or m is None:
        raise ExportError(f"{path}: not a flsight height grid CSV")
    cell = float(m.group(1))
    extent = np.array([float(v) for v in m.group(2).split(",")])
    table = np.genfromtxt(path, delimiter=",", comments="#", skip_header=2, ndmin=2)
    return table[:, 1:], extent, cell
