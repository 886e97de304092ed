"""Map exports: PLY and local LAS 1.4 round trips and header fields, the height-map PNG, the grid CSV.

The geo-referenced exports (LAS with a CRS, GeoTIFF, the PNG's graticule) are in test_export_geo.py."""

from __future__ import annotations

import datetime as dt
import struct

import cv2
import laspy
import numpy as np
import pytest

from schemas.errors import FlsightError
from services.common.heightgrid import HeightGrid
from services.seafloor_mapper.export import (
    ExportError,
    MapMarker,
    export_grid_csv,
    export_las,
    export_ply,
    height_colours,
    read_grid_csv,
    read_ply,
    render_height_map_png,
)


def cloud(k: int = 500, seed: int = 2):
    rng = np.random.default_rng(seed)
    n = rng.uniform(1000.0, 1020.0, k)  # far from the origin: offsets and scales matter
    e = rng.uniform(-305.0, -300.0, k)
    h = rng.uniform(0.0, 0.6, k)
    d = 40.0 - h
    return np.column_stack([n, e, d]), h, np.arange(k) // 96


def test_ply_round_trip_axes_are_east_north_up(tmp_path):
    pts, h, seq = cloud()
    path = tmp_path / "map.ply"
    assert export_ply(path, pts, h, ping_seq=seq) == len(h)
    head = path.read_bytes()[:400].decode("ascii", "replace")
    assert head.startswith("ply\nformat binary_little_endian 1.0\n")
    assert "x = east" in head and "z = up = -down" in head
    v = read_ply(path)
    assert v.shape == (len(h),)
    np.testing.assert_array_equal(v["x"], pts[:, 1])
    np.testing.assert_array_equal(v["y"], pts[:, 0])
    np.testing.assert_array_equal(v["z"], -pts[:, 2])
    np.testing.assert_allclose(v["height"], h, atol=1e-6)
    np.testing.assert_array_equal(v["ping_seq"], seq)
    rgb = np.column_stack([v["red"], v["green"], v["blue"]])
    np.testing.assert_array_equal(rgb, height_colours(h, h.min(), h.max()))
    # file size is exactly header + K records of 8*3 + 4 + 4 + 3 bytes
    assert path.stat().st_size == len(path.read_bytes().split(b"end_header\n")[0]) + 11 + len(h) * 35


def test_las_header_fields_and_round_trip_without_an_origin(tmp_path):
    pts, h, seq = cloud()
    stamps = 1_700_000_000_000_000_000 + seq * 100_000_000  # 2023-11-14, UTC ns
    path = tmp_path / "map.las"
    sig = np.where(np.arange(len(h)) % 5 == 0, np.nan, 0.01 + 0.001 * np.arange(len(h)))
    out = export_las(path, pts, h, ping_seq=seq, stamps_ns=stamps, sigmas=sig, created=dt.date(2024, 3, 1))
    assert out.crs is None and out.n_points == len(h) and out.point_format == 7
    assert any("no geodetic origin" in w for w in out.warnings)
    raw = path.read_bytes()
    # LAS 1.4 public header block fields at their byte offsets, read independently of laspy
    assert raw[0:4] == b"LASF"
    assert raw[24:26] == bytes([1, 4])  # version 1.4
    assert struct.unpack_from("<H", raw, 6)[0] == 0b1  # standard GPS time; WKT bit (4) clear: no CRS
    assert raw[26:58].rstrip(b"\0") == b"flsight LOCAL ENU m, no CRS"
    assert struct.unpack_from("<HH", raw, 90) == (61, 2024)  # creation day of year, year
    assert struct.unpack_from("<H", raw, 94)[0] == 375  # LAS 1.4 header size
    assert raw[104] == 7  # point format 7 ...
    assert struct.unpack_from("<H", raw, 105)[0] == 36 + 3 * 8  # 36 bytes + depth, ping_seq, height_sigma
    assert struct.unpack_from("<I", raw, 107)[0] == 0  # legacy count: 0 for formats 6-10
    assert struct.unpack_from("<Q", raw, 247)[0] == len(h)  # 64-bit point count
    assert struct.unpack_from("<3d", raw, 131) == (0.001, 0.001, 0.001)
    offset = struct.unpack_from("<3d", raw, 155)
    assert offset == (np.floor(pts[:, 1].min()), np.floor(pts[:, 0].min()), np.floor(h.min()))
    las = laspy.read(path)
    assert las.header.parse_crs() is None
    assert not any(isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr) for v in las.header.vlrs)
    # points: local east, north and the height above the seafloor, to the 1 mm scale
    xyz = np.column_stack([las.x, las.y, las.z])
    np.testing.assert_allclose(xyz, np.column_stack([pts[:, 1], pts[:, 0], h]), atol=5e-4 + 1e-9)
    np.testing.assert_array_equal(las.depth, pts[:, 2])
    np.testing.assert_array_equal(las.ping_seq, seq)
    np.testing.assert_array_equal(las.height_sigma, sig)  # NaN where not known
    np.testing.assert_array_equal(las.point_source_id, seq)
    # 2023 is after the 2017 leap second: GPS = POSIX - 315964800 + 18 s; LAS stores GPS - 1e9
    np.testing.assert_allclose(las.gps_time, stamps * 1e-9 - 315_964_800 + 18 - 1e9, rtol=0, atol=1e-6)
    assert np.all(las.return_number == 1) and np.all(las.number_of_returns == 1)
    rgb = np.column_stack([las.red, las.green, las.blue])
    np.testing.assert_array_equal(rgb, height_colours(h, h.min(), h.max()).astype(np.uint16) * 257)


def test_las_refuses_what_int32_counts_cannot_hold(tmp_path):
    pts = np.array([[0.0, 0.0, 0.0], [3.0e6, 0.0, 0.0]])  # 3000 km at 1 mm: beyond int32
    with pytest.raises(ExportError, match="coarser scale_m") as info:
        export_las(tmp_path / "big.las", pts, np.zeros(2))
    assert isinstance(info.value, FlsightError)
    out = export_las(tmp_path / "big.las", pts, np.zeros(2), scale_m=0.01)
    assert out.scale == (0.01, 0.01, 0.01)
    assert laspy.read(tmp_path / "big.las").y[1] == pytest.approx(3.0e6)


def test_las_bad_input_raises_a_typed_error(tmp_path):
    pts, h, seq = cloud(10)
    with pytest.raises(ExportError, match="stamps_ns must be"):
        export_las(tmp_path / "x.las", pts, h, stamps_ns=np.zeros(3, np.int64))
    with pytest.raises(ExportError, match="GPS epoch"):
        export_las(tmp_path / "x.las", pts, h, stamps_ns=np.zeros(10, np.int64))  # 1970: not GPS time
    with pytest.raises(ExportError, match="depths must be"):
        export_las(tmp_path / "x.las", pts, h, depths=np.full(10, np.nan))


def test_empty_clouds_are_valid_files(tmp_path):
    assert export_ply(tmp_path / "e.ply", np.empty((0, 3)), np.empty(0)) == 0
    assert read_ply(tmp_path / "e.ply").shape == (0,)
    assert export_las(tmp_path / "e.las", np.empty((0, 3)), np.empty(0)).n_points == 0
    assert laspy.read(tmp_path / "e.las").header.point_count == 0


def small_map():
    """A 1 m x 2 m map: a 0.3 m box in the middle of a flat floor, 5 cm cells, a hole at one corner."""
    g = HeightGrid(0.05, min_support=1)
    n, e = np.meshgrid(np.arange(0.025, 1.0, 0.05), np.arange(0.025, 2.0, 0.05), indexing="ij")
    h = np.where((np.abs(n - 0.5) < 0.2) & (np.abs(e - 1.0) < 0.3), 0.3, 0.0)
    keep = ~((n < 0.2) & (e < 0.2))  # no points in the south-west corner
    pts = np.column_stack([n[keep], e[keep], 10.0 - h[keep]])
    g.add(pts, h[keep], 0)
    return g.grid()


@pytest.mark.parametrize("north_axis", ["up", "right"])
def test_png_puts_each_cell_where_it_is_with_its_colour(tmp_path, north_axis):
    values, extent, cell = small_map()
    path = tmp_path / f"map_{north_axis}.png"
    track = np.array([[0.0, 1.0], [1.0, 1.0]])
    out = render_height_map_png(
        path, values, extent, cell, track_ne=track, markers=[MapMarker(0.5, 0.5, "T1")],
        title="test map", north_axis=north_axis,
    )  # fmt: skip
    img = cv2.imread(str(path))
    np.testing.assert_array_equal(img, out.image)
    assert (out.vmin, out.vmax) == (0.0, 0.3)
    px = lambda n, e: tuple(int(v) for v in out.pixel(n, e))  # noqa: E731
    box_colour = height_colours([0.3], 0.0, 0.3)[0, ::-1]
    floor_colour = height_colours([0.0], 0.0, 0.3)[0, ::-1]
    x, y = px(0.55, 0.85)  # on the box, away from the track and the marker
    np.testing.assert_array_equal(img[y, x], box_colour)
    x, y = px(0.9, 1.8)  # floor, north-east
    np.testing.assert_array_equal(img[y, x], floor_colour)
    x, y = px(0.05, 0.05)  # the empty corner
    np.testing.assert_array_equal(img[y, x], [220, 220, 220])
    x, y = px(0.3, 1.0)  # on the track: drawn in white
    assert img[y, x].min() > 200 and not np.array_equal(img[y, x], [220, 220, 220])
    x, y = px(0.5, 0.5)  # the marker's red cross
    assert img[y, x][2] > 200 and img[y, x][0] < 90
    # the colour bar runs from the top colour at the top to the bottom colour at the bottom
    cx0, cy0, cx1, cy1 = out.colorbar_box
    np.testing.assert_array_equal(img[cy0, (cx0 + cx1) // 2], box_colour)
    np.testing.assert_array_equal(img[cy1 - 1, (cx0 + cx1) // 2], floor_colour)
    # labels are drawn: dark text beside the colour bar and under the map
    assert (img[cy0:cy1, cx1 + 8 : cx1 + 50] < 100).any()
    mx0, my0, mx1, my1 = out.map_box
    assert (img[my1 + 8 : my1 + 50, mx0:mx1] < 100).any()
    assert (img[: my0 - 5, :] < 100).any()  # the title


def test_png_orientation_north_up_means_north_is_higher_on_screen(tmp_path):
    values, extent, cell = small_map()
    up = render_height_map_png(tmp_path / "u.png", values, extent, cell)
    right = render_height_map_png(tmp_path / "r.png", values, extent, cell, north_axis="right")
    (_, y_s), (_, y_n) = up.pixel(0.1, 1.0), up.pixel(0.9, 1.0)
    assert y_n < y_s  # north up
    (x_w, _), (x_e, _) = up.pixel(0.5, 0.1), up.pixel(0.5, 1.9)
    assert x_e > x_w  # east right
    (x_s, _), (x_n, _) = right.pixel(0.1, 1.0), right.pixel(0.9, 1.0)
    (_, y_w), (_, y_e) = right.pixel(0.5, 0.1), right.pixel(0.5, 1.9)
    assert x_n > x_s and y_e > y_w  # north right, east down: the same map turned, not mirrored


def test_png_of_a_big_map_keeps_the_tallest_cells(tmp_path):
    values = np.zeros((3000, 40))
    values[1234, 17] = 2.0  # one tall cell: a shrunk picture must not lose it
    out = render_height_map_png(tmp_path / "big.png", values, [0, 150.0, 0, 2.0], 0.05, max_size_px=600)
    mx0, my0, mx1, my1 = out.map_box
    assert max(mx1 - mx0, my1 - my0) <= 600
    top = height_colours([2.0], 0.0, 2.0)[0, ::-1]
    assert (out.image[my0:my1, mx0:mx1] == top).all(axis=2).any()


def test_png_bad_input_raises_a_typed_error(tmp_path):
    with pytest.raises(ExportError):
        render_height_map_png(tmp_path / "x.png", np.zeros(5), [0, 1, 0, 1], 0.05)
    with pytest.raises(ExportError):
        render_height_map_png(tmp_path / "x.png", np.zeros((2, 2)), [0, 1, 0, 1], 0.05, north_axis="left")
    with pytest.raises(ExportError, match="could not write"):
        render_height_map_png(tmp_path / "missing" / "x.png", np.zeros((2, 2)), [0, 0.1, 0, 0.1], 0.05)


def test_grid_csv_round_trip_and_header(tmp_path):
    values, extent, cell = small_map()
    path = tmp_path / "grid.csv"
    export_grid_csv(path, values, extent, cell)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# flsight height grid v1; cell_size_m=0.05; extent_ned_m=")
    assert lines[1].split(",")[:3] == ["north_m/east_m", "0.0250", "0.0750"]
    assert lines[2].split(",")[:2] == ["0.0250", "nan"]  # the empty corner
    back, ext, c = read_grid_csv(path)
    assert c == cell
    np.testing.assert_allclose(ext, extent)
    np.testing.assert_array_equal(np.isnan(back), np.isnan(values))
    np.testing.assert_allclose(back[np.isfinite(back)], values[np.isfinite(values)], atol=5e-5)
    with pytest.raises(ExportError, match="does not match"):
        export_grid_csv(path, values, [0, 1, 0, 1], cell)
    export_grid_csv(path, values * 0.1, extent, cell, values_meaning="1-sigma of the top (m)")
    assert "values=1-sigma of the top (m); empty=nan" in path.read_text().splitlines()[0]
    np.testing.assert_allclose(read_grid_csv(path)[0], values * 0.1, atol=5e-5)
