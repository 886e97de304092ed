"""Geo-referenced exports: LAS 1.4 in UTM with its WKT CRS and GPS time, the GeoTIFF, the PNG's graticule.

The oracle for "where is this point on the Earth" is independent of :class:`GeoOrigin`'s projection: the
local frame is the azimuthal equidistant projection centred on the origin, i.e. a point ``(n, e)`` lies
at geodesic distance ``hypot(n, e)`` and azimuth ``atan2(e, n)`` from the origin, which
``pyproj.Geod.fwd`` (Karney's geodesic, no projection) turns into a latitude and longitude; a pyproj
``Transformer`` from WGS 84, built here, gives its UTM coordinates.
"""

from __future__ import annotations

import datetime as dt
import math

import cv2
import laspy
import numpy as np
import pytest
import rasterio
from pyproj import CRS, Geod, Proj, Transformer

from schemas.errors import FlsightError
from services.common.geodesy import GeoOrigin
from services.common.gps_time import (
    GpsTimeError,
    gps_seconds_of_utc_ns,
    las_standard_gps_time,
    leap_seconds_gps_minus_utc,
)
from services.common.heightgrid import HeightGrid
from services.common.mapdraw import format_dms, graticule_step_arcsec
from services.seafloor_mapper.export import (
    ExportError,
    cell_height_sigma,
    collect_map_export,
    export_geotiff,
    export_las,
    render_height_map_png,
)
from services.seafloor_mapper.store import MapStore

GEOD = Geod(ellps="WGS84")
OSLO = GeoOrigin(59.9, 10.7)  # UTM zone 32N: floor((10.7 + 180) / 6) + 1 = 32, EPSG 32632
CAPE = GeoOrigin(-34.2, 18.3)  # zone 34S: floor((18.3 + 180) / 6) + 1 = 34, EPSG 32734
WEEK_S = 604_800


def utc_ns(*args) -> int:
    return int(dt.datetime(*args, tzinfo=dt.timezone.utc).timestamp()) * 1_000_000_000


def geodetic_by_geodesic(origin: GeoOrigin, north, east):
    """Latitude, longitude (deg) of local (north, east) metres: distance and azimuth from the origin."""
    north, east = np.broadcast_arrays(np.asarray(north, float), np.asarray(east, float))
    az = np.degrees(np.arctan2(east, north))
    lon, lat, _ = GEOD.fwd(
        np.full(north.shape, origin.lon_deg), np.full(north.shape, origin.lat_deg), az, np.hypot(north, east)
    )
    return np.asarray(lat), np.asarray(lon)


def local_by_geodesic(origin: GeoOrigin, lat, lon):
    """Local (north, east) metres of a latitude, longitude: the inverse geodesic from the origin."""
    lat, lon = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float))
    az, _, dist = GEOD.inv(np.full(lat.shape, origin.lon_deg), np.full(lat.shape, origin.lat_deg), lon, lat)
    az = np.radians(az)
    return np.asarray(dist * np.cos(az)), np.asarray(dist * np.sin(az))


# --------------------------------------------------------------------------------------------
# GPS time
# --------------------------------------------------------------------------------------------


def test_gps_time_of_known_utc_instants():
    # 1980-01-06 to 2017-01-01 is 13 510 days = 1930 weeks exactly, and GPS was 18 s ahead of UTC then
    assert (dt.date(2017, 1, 1) - dt.date(1980, 1, 6)).days == 1930 * 7
    t2017 = utc_ns(2017, 1, 1)
    assert gps_seconds_of_utc_ns([t2017])[0] == 1930 * WEEK_S + 18
    assert las_standard_gps_time([t2017])[0] == 1930 * WEEK_S + 18 - 1_000_000_000
    # one UTC second earlier the offset was 17 s: the leap second 2016-12-31T23:59:60 is the missing GPS 17
    assert gps_seconds_of_utc_ns([t2017 - 1_000_000_000])[0] == 1930 * WEEK_S + 16
    assert leap_seconds_gps_minus_utc([t2017 - 1, t2017]).tolist() == [17, 18]
    # the epoch itself, and 1999-01-01 (13 s: TAI - UTC 32 s less the 19 s of TAI - GPS)
    assert gps_seconds_of_utc_ns([utc_ns(1980, 1, 6)])[0] == 0.0
    days = (dt.date(1999, 1, 1) - dt.date(1980, 1, 6)).days
    assert gps_seconds_of_utc_ns([utc_ns(1999, 1, 1)])[0] == days * 86_400 + 13
    # sub-second stamps keep their microseconds in LAS standard time (values near 4e8 s)
    t = utc_ns(2026, 12, 21, 3, 0, 0) + 123_456_789
    expected = (t // 1_000_000_000 - 315_964_800 + 18 - 1_000_000_000) + 0.123456789
    assert las_standard_gps_time([t])[0] == pytest.approx(expected, abs=1e-7)


def test_gps_time_refuses_what_is_not_a_utc_ns_stamp():
    with pytest.raises(GpsTimeError, match="GPS epoch") as info:
        gps_seconds_of_utc_ns([utc_ns(1979, 12, 31)])
    assert isinstance(info.value, FlsightError)
    with pytest.raises(GpsTimeError, match="integer"):
        gps_seconds_of_utc_ns([1.7e18])


# --------------------------------------------------------------------------------------------
# LAS 1.4 with a CRS
# --------------------------------------------------------------------------------------------


def survey(k: int = 400, seed: int = 5):
    rng = np.random.default_rng(seed)
    n = rng.uniform(-200.0, 300.0, k)
    e = rng.uniform(-100.0, 400.0, k)
    h = rng.uniform(0.0, 1.5, k)
    d = 55.0 - h + rng.normal(0.0, 0.2, k)
    seq = np.arange(k) // 8 + 70_000  # beyond 65 535: the extra dimension keeps what point_source_id cannot
    stamps = utc_ns(2026, 6, 1, 12) + (seq - 70_000) * 100_000_000
    return np.column_stack([n, e, d]), h, seq, stamps


@pytest.mark.parametrize(("origin", "epsg"), [(OSLO, 32632), (CAPE, 32734)])
def test_las_is_in_the_origins_utm_zone_with_its_wkt_crs(tmp_path, origin, epsg):
    pts, h, seq, stamps = survey()
    path = tmp_path / "map.las"
    out = export_las(path, pts, h, ping_seq=seq, stamps_ns=stamps, origin=origin)
    assert out.warnings == () and out.crs == CRS.from_epsg(epsg)
    las = laspy.read(path)
    assert (las.header.version.major, las.header.version.minor) == (1, 4)
    assert las.header.point_format.id == 7
    assert las.header.global_encoding.value & 0b10001 == 0b10001  # standard GPS time (bit 0), WKT (bit 4)
    wkt = [v for v in las.header.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert len(wkt) == 1 and wkt[0].string.startswith("PROJCS[")  # OGC WKT1, as LAS 1.4 R15 asks
    assert las.header.parse_crs() == origin.utm_crs == CRS.from_epsg(epsg)
    # X, Y: UTM of each point, from the geodesic and a Transformer of our own
    lat, lon = geodetic_by_geodesic(origin, pts[:, 0], pts[:, 1])
    x, y = Transformer.from_crs(4326, epsg, always_xy=True).transform(lon, lat)
    np.testing.assert_allclose(las.x, x, rtol=0, atol=1e-3)
    np.testing.assert_allclose(las.y, y, rtol=0, atol=1e-3)
    np.testing.assert_allclose(las.z, h, rtol=0, atol=5e-4 + 1e-9)  # Z: the height above the seafloor
    np.testing.assert_array_equal(las.depth, pts[:, 2])
    np.testing.assert_array_equal(las.ping_seq, seq)
    np.testing.assert_array_equal(las.point_source_id, seq % 65536)
    # 2026-06-01T12:00Z: GPS - UTC 18 s; LAS stores GPS seconds - 1e9
    gps = (stamps // 1_000_000_000 - 315_964_800 + 18 - 1_000_000_000) + (stamps % 1_000_000_000) * 1e-9
    np.testing.assert_allclose(las.gps_time, gps, rtol=0, atol=1e-6)
    week, sow = divmod(las.gps_time[0] + 1e9, WEEK_S)
    assert (week, sow) == (2421, 1 * 86_400 + 12 * 3600 + 18)  # Monday 2026-06-01 of GPS week 2421
    assert (dt.date(2026, 5, 31) - dt.date(1980, 1, 6)).days == 2421 * 7  # that week began on Sunday


def test_las_without_stamps_says_its_gps_time_is_not_a_time(tmp_path):
    pts, h, seq, _ = survey(20)
    out = export_las(tmp_path / "m.las", pts, h, ping_seq=seq, origin=OSLO)
    assert out.crs == OSLO.utm_crs and any("not a time" in w for w in out.warnings)
    assert np.all(laspy.read(tmp_path / "m.las").gps_time == 0.0)


# --------------------------------------------------------------------------------------------
# The σ band
# --------------------------------------------------------------------------------------------


def test_cell_sigma_is_the_scatter_of_the_scan_lines_estimates():
    c = 0.5
    extent = [0.0, 1.0, 0.0, 1.0]  # 2 x 2 cells
    # cell (0, 0): line 1 gives 0.1 and 0.3 (estimate 0.3), line 2 gives 0.2, line 3 gives 0.5 and 0.4
    # cell (1, 1): one line only (no spread); one point outside the extent (ignored)
    pts = np.array(
        [[0.1, 0.1, 9], [0.2, 0.3, 9], [0.3, 0.2, 9], [0.4, 0.4, 9], [0.1, 0.2, 9],
         [0.7, 0.8, 9], [0.8, 0.9, 9], [5.0, 5.0, 9]],
    )  # fmt: skip
    h = np.array([0.1, 0.3, 0.2, 0.5, 0.4, 1.0, 2.0, 7.0])
    lines = np.array([1, 1, 2, 3, 3, 4, 4, 1])
    sigma = cell_height_sigma(pts, h, lines, extent, c)
    assert sigma.shape == (2, 2)
    assert sigma[0, 0] == pytest.approx(np.std([0.3, 0.2, 0.5], ddof=1))
    assert np.isnan(sigma[1, 1]) and np.isnan(sigma[0, 1]) and np.isnan(sigma[1, 0])


def test_collect_map_export_gives_each_point_its_own_dives_stamp(tmp_path):
    db = tmp_path / "map.sqlite"
    rng = np.random.default_rng(3)
    with MapStore(db, dive="a") as a:
        for seq in range(5):
            p = np.column_stack([rng.uniform(0, 2, 30), rng.uniform(0, 2, 30), np.full(30, 20.0)])
            a.add_scanline(seq, utc_ns(2026, 1, 1) + seq * 10**8, p, rng.uniform(0, 0.3, 30))
    with MapStore(db, dive="b") as b:
        for seq in range(3):  # the same ping seqs as dive a, another day
            p = np.column_stack([rng.uniform(0, 2, 30), rng.uniform(0, 2, 30), np.full(30, 21.0)])
            b.add_scanline(seq, utc_ns(2026, 2, 1) + seq * 10**8, p, rng.uniform(0, 0.3, 30))
        got = collect_map_export(b, "all", 0.25)
        only_b = collect_map_export(b, "this", 0.25)
    assert got.heights.shape == (8 * 30,) and only_b.heights.shape == (3 * 30,)
    day_b = got.points_ned[:, 2] == 21.0
    np.testing.assert_array_equal(got.stamps_ns[~day_b], utc_ns(2026, 1, 1) + got.ping_seq[~day_b] * 10**8)
    np.testing.assert_array_equal(got.stamps_ns[day_b], utc_ns(2026, 2, 1) + got.ping_seq[day_b] * 10**8)
    assert np.unique(got.line_ids).size == 8  # the two dives' ping 0 are two scan lines
    assert got.counts.shape == got.image.values.shape == got.sigma.shape
    assert np.nansum(got.counts) == 8 * 30  # every point is in a cell of the grid


# --------------------------------------------------------------------------------------------
# GeoTIFF
# --------------------------------------------------------------------------------------------


def grid_inputs():
    """A 4 m x 6 m map 150 m north and 80 m east of the origin, 0.25 m cells, with holes."""
    rng = np.random.default_rng(11)
    g = HeightGrid(0.25, min_support=1)
    k = 3000
    n, e = rng.uniform(150.0, 154.0, k), rng.uniform(80.0, 86.0, k)
    keep = ~((n < 151) & (e < 81))  # an empty south-west corner
    h = np.where(np.hypot(n - 152, e - 83) < 1.0, 0.8, 0.05) + rng.normal(0, 0.01, k)
    pts = np.column_stack([n, e, 30.0 - h])[keep]
    lines = (np.arange(k) // 100)[keep]
    g.add(pts, h[keep], lines, rng.uniform(0.01, 0.05, k)[keep])
    image = g.grid()
    counts = g.grid(image.extent, field="count").values
    sigma = cell_height_sigma(pts, h[keep], lines, image.extent, image.cell_size)
    return image, counts, sigma, g.grid(image.extent, field="top_sigma").values


def test_geotiff_in_the_local_crs_places_each_cell_centre(tmp_path):
    (values, extent, c), counts, sigma, top_sigma = grid_inputs()
    path = tmp_path / "map.tif"
    out = export_geotiff(path, values, extent, c, OSLO, counts=counts, sigma=sigma, top_sigma=top_sigma)
    assert out.fit_residual_m == 0.0
    rows, cols = values.shape
    with rasterio.open(path) as ds:
        assert (ds.count, ds.height, ds.width) == (4, rows, cols)
        assert ds.dtypes == ("float32",) * 4 and math.isnan(ds.nodata)
        assert ds.descriptions == ("height_m", "count", "sigma_m", "top_sigma_m")
        crs = CRS.from_wkt(ds.crs.to_wkt())
        band = ds.read()
        to_geo = Transformer.from_crs(crs, 4326, always_xy=True)
        for row, col in [(0, 0), (rows - 1, cols - 1), (3, 17)]:
            # grid row r (south first) is file row rows - 1 - r: north up
            r = rows - 1 - row
            north, east = extent[0] + (r + 0.5) * c, extent[2] + (col + 0.5) * c
            lon, lat = to_geo.transform(*ds.xy(row, col))  # the file's cell centre on the Earth
            lat_g, lon_g = geodetic_by_geodesic(OSLO, north, east)
            _, _, miss = GEOD.inv(lon, lat, lon_g, lat_g)
            assert miss < 1e-3
            for b, ref in enumerate((values, counts, sigma, top_sigma)):
                v = band[b, row, col]
                assert (np.isnan(v) and np.isnan(ref[r, col])) or v == pytest.approx(ref[r, col], abs=1e-6)
    np.testing.assert_array_equal(np.isnan(band[0]), np.isnan(values[::-1]))
    np.testing.assert_allclose(band[1][::-1], counts, equal_nan=True)
    assert np.isfinite(band[2]).sum() > 10  # 100-point lines over 0.25 m cells: several lines per cell
    np.testing.assert_allclose(band[3][::-1], top_sigma, rtol=1e-6, equal_nan=True)
    assert np.array_equal(np.isfinite(band[3]), np.isfinite(band[0]))  # every top has its σ here


def test_geotiff_in_utm_rotates_by_the_meridian_convergence(tmp_path):
    (values, extent, c), counts, sigma, _ = grid_inputs()
    path = tmp_path / "map_utm.tif"
    out = export_geotiff(path, values, extent, c, OSLO, counts=counts, crs="utm")
    assert out.fit_residual_m < 1e-4
    rows, cols = values.shape
    with rasterio.open(path) as ds:
        assert CRS.from_wkt(ds.crs.to_wkt()) == CRS.from_epsg(32632)
        assert ds.descriptions == (
            "height_m",
            "count",
            "sigma_m (not provided)",
            "top_sigma_m (not provided)",
        )
        assert np.isnan(ds.read(3)).all()
        to_utm = Transformer.from_crs(4326, 32632, always_xy=True)
        for row, col in [(0, 0), (rows - 1, cols - 1), (5, 2)]:
            r = rows - 1 - row
            lat_g, lon_g = geodetic_by_geodesic(OSLO, extent[0] + (r + 0.5) * c, extent[2] + (col + 0.5) * c)
            x, y = ds.xy(row, col)
            xg, yg = to_utm.transform(lon_g, lat_g)
            assert math.hypot(x - xg, y - yg) < 1e-3
        t = ds.transform
    # a column's step points along local east: rotated from UTM's x axis by the convergence at the map
    lat_c, lon_c = geodetic_by_geodesic(OSLO, 152.0, 83.0)
    gamma = Proj(CRS.from_epsg(32632)).get_factors(lon_c, lat_c).meridian_convergence  # deg
    assert gamma == pytest.approx(math.degrees(math.atan(math.tan(math.radians(lon_c - 9)) * math.sin(
        math.radians(lat_c)))), abs=0.01)  # fmt: skip
    assert abs(gamma) > 1.0  # 1.7° east of zone 32's central meridian (9° E) at 60° N: 1.5°
    # East of the central meridian in the north, meridians lean towards it: true north is gamma to the
    # west (anticlockwise) of grid north, and so is true east of the x axis. A column step is local
    # east, i.e. true east at the origin (whose own convergence differs from the map's by 0.001°).
    gamma_origin = Proj(CRS.from_epsg(32632)).get_factors(OSLO.lon_deg, OSLO.lat_deg).meridian_convergence
    assert gamma_origin == pytest.approx(gamma, abs=0.01)
    assert math.degrees(math.atan2(t.d, t.a)) == pytest.approx(gamma_origin, abs=0.001)
    with pytest.raises(ExportError, match="crs='local'"):
        export_geotiff(path, values, extent, c, OSLO, crs="utm", max_fit_residual_m=1e-9)


def test_geotiff_bad_input_raises_a_typed_error(tmp_path):
    (values, extent, c), counts, _, _ = grid_inputs()
    with pytest.raises(ExportError, match="geodetic origin") as info:
        export_geotiff(tmp_path / "x.tif", values, extent, c, None)
    assert isinstance(info.value, FlsightError)
    with pytest.raises(ExportError, match="does not match"):
        export_geotiff(tmp_path / "x.tif", values, [0, 1, 0, 1], c, OSLO)
    with pytest.raises(ExportError, match="count must have"):
        export_geotiff(tmp_path / "x.tif", values, extent, c, OSLO, counts=counts[:-1])
    with pytest.raises(ExportError, match="'local' or 'utm'"):
        export_geotiff(tmp_path / "x.tif", values, extent, c, OSLO, crs="mercator")
    with pytest.raises(ExportError, match="cannot write"):
        export_geotiff(tmp_path / "missing" / "x.tif", values, extent, c, OSLO)


# --------------------------------------------------------------------------------------------
# PNG graticule
# --------------------------------------------------------------------------------------------


def test_graticule_spacing_and_labels():
    # 300 m of east at 59.9° N is 300 / (111 320 cos 59.9°) deg = about 19.4": 5" gives 3.9 lines
    assert graticule_step_arcsec(19.4 / 3600) == 5.0
    assert graticule_step_arcsec(2 / 3600) == 0.5
    assert graticule_step_arcsec(3.0) == 3600.0
    assert format_dms(10.7 + 5 / 3600, 5.0, "E", "W") == ("10", "42'05\"E")
    assert format_dms(-34.2, 60.0, "N", "S") == ("34", "12'S")
    assert format_dms(59.9 + 0.02 / 3600, 0.02, "N", "S") == ("59", "54'00.02\"N")
    assert format_dms(18.0, 3600.0, "E", "W") == ("18", "E")


def white(img, x, y, reach=1) -> bool:
    patch = img[
        int(round(y)) - reach : int(round(y)) + reach + 1, int(round(x)) - reach : int(round(x)) + reach + 1
    ]
    return bool((patch == 255).all(axis=2).any())


def test_png_graticule_lines_lie_at_their_longitudes_and_latitudes(tmp_path):
    rng = np.random.default_rng(1)
    values = rng.uniform(0.0, 0.5, (400, 600))  # viridis everywhere: no white but the graticule's
    extent = [-100.0, 100.0, -150.0, 150.0]
    out = render_height_map_png(tmp_path / "g.png", values, extent, 0.5, origin=OSLO, title="g")
    img = cv2.imread(str(tmp_path / "g.png"))
    mx0, my0, mx1, my1 = out.map_box
    sx, sy = (mx1 - mx0) / 300.0, (my1 - my0) / 200.0  # pixels per metre
    px = lambda north, east: (mx0 + (east + 150.0) * sx, my1 - (north + 100.0) * sy)  # noqa: E731
    # meridians 10°41'55", 10°42'00" (through the origin), 10°42'05"; parallels 59°53'58"...59°54'02"
    for lon in (10.7 - 5 / 3600, 10.7, 10.7 + 5 / 3600):
        for lat in (59.9 - 1 / 3600, 59.9 + 1 / 3600):  # half-way between the parallels (2" apart)
            north, east = local_by_geodesic(OSLO, lat, lon)
            assert white(img, *px(north, east)), (lon, lat)
    for lat in (59.9 - 2 / 3600, 59.9, 59.9 + 2 / 3600):
        north, east = local_by_geodesic(OSLO, lat, 10.7 - 2 / 3600)
        assert white(img, *px(north, east)), lat
    # between the lines, no white (a column half-way between two meridians, at the origin's latitude)
    north, east = local_by_geodesic(OSLO, 59.9 + 1 / 3600, 10.7 + 2.5 / 3600)
    assert not white(img, *px(north, east))
    kinds = [k for k, _ in out.graticule]
    assert kinds.count("lon") == 3 and kinds.count("lat") == 3
    # labels: dark text on white boxes at the top end of the meridians
    _, top_y = px(100.0, 0.0)
    x_origin, _ = px(0.0, 0.0)
    label = img[int(top_y) : int(top_y) + 20, int(x_origin) : int(x_origin) + 60]
    assert (label < 80).all(axis=2).any() and (label == 255).all(axis=2).sum() > 200
    # without an origin: no graticule at all
    plain = render_height_map_png(tmp_path / "p.png", values, extent, 0.5)
    assert plain.graticule == ()
    px0, py0, px1, py1 = plain.map_box
    assert not (plain.image[py0:py1, px0:px1] == 255).all(axis=2).any()


def test_png_graticule_turns_with_the_map(tmp_path):
    rng = np.random.default_rng(2)
    values = rng.uniform(0.0, 0.5, (400, 600))
    extent = [-100.0, 100.0, -150.0, 150.0]
    out = render_height_map_png(tmp_path / "r.png", values, extent, 0.5, origin=OSLO, north_axis="right")
    # north to the right, east down (RenderedMap.pixel, tested in test_export.py): the meridian through
    # the origin runs across the picture, the parallel through it down the picture
    for lat in (59.9 - 1 / 3600, 59.9 + 1 / 3600):
        assert white(out.image, *out.pixel(*local_by_geodesic(OSLO, lat, 10.7)))
    for lon in (10.7 - 2 / 3600, 10.7 + 2 / 3600):
        assert white(out.image, *out.pixel(*local_by_geodesic(OSLO, 59.9, lon)))
    assert not white(out.image, *out.pixel(*local_by_geodesic(OSLO, 59.9 + 1 / 3600, 10.7 + 2.5 / 3600)))
