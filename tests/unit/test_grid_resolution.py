"""Issue 15 item 3: the height grid's cell from the sonar's footprint, kept with the map; confirming lines
that agree on a height (HeightGrid's upper tolerance); a Reson-like swath that maps where 5 cm did not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common.geometry import SonarMount, ray_direction, rotation_zyx, sonar_pose
from services.common.heightgrid import HeightGrid, MapInputError
from services.seafloor_mapper.planning import PlanningError, footprint_cell_size
from services.seafloor_mapper.store import CellSizeMismatch, MapStore, StoreInputError

DEG = math.pi / 180


def floor_hits(altitude_m: float, tilt_rad: float, s_rad: float, azimuths: np.ndarray) -> np.ndarray:
    """World NED points where the steepest ray of each beam meets a level floor ``altitude_m`` below a
    level sonar at the origin: ray-cast with the mount's rotation (not the footprint formula)."""
    mount = SonarMount(tilt_rad=tilt_rad)
    _, R = sonar_pose(np.zeros(3), rotation_zyx(0.0, 0.0, 0.0), mount)
    best = None
    for e in (-0.5 * s_rad, 0.5 * s_rad):  # whichever edge of the fan points steeper down is the steepest
        u = ray_direction(azimuths, np.full(azimuths.shape, e)) @ R.T
        if best is None or u[:, 2].mean() > best[:, 2].mean():
            best = u
    r = altitude_m / best[:, 2]
    return best * r[:, None]


def lines_in_worst_window(cell_m: float, spacing_m: float, radius: int = 1) -> int:
    """Brute force: the fewest pings ``spacing_m`` apart (one beam's track) that any support window of
    ``2 radius + 1`` cells holds, over every phase of the track against the grid."""
    fewest = 10**9
    for phase in np.linspace(0.0, spacing_m, 37, endpoint=False):
        pos = phase + spacing_m * np.arange(400)
        cells = np.floor(pos / cell_m).astype(int)
        for centre in range(cells[10] + radius, cells[-10] - radius):
            fewest = min(fewest, int(np.count_nonzero(np.abs(cells - centre) <= radius)))
    return fewest


# -- the derivation against hand-computed footprints -------------------------------------------------


def test_didson_in_the_wave_basin_gets_the_5_cm_grid_limited_along_track():
    # paper 001 V-A: h 3.18 m, t 45 deg, s 14 deg, 96 beams over 29 deg, 1.676-6.676 m in 512 rows,
    # 0.5 m/s at 10 Hz. By hand: T = 52 deg, r_emin = 3.18 / 0.78801 = 4.0355 m; range term
    # 5/512 * cos 52 = 0.00601 m; across 4.0355 * (29/95 deg = 0.0053278 rad) = 0.02150 m; along
    # 3 * 0.05 / 3 = 0.05 m.
    az = np.linspace(-14.5, 14.5, 96) * DEG
    fc = footprint_cell_size(3.18, 52 * DEG, float(np.diff(az)[0]), 5.0 / 512, 0.05)
    assert fc.r_emin_m == pytest.approx(4.0355, abs=1e-4)
    assert fc.range_term_m == pytest.approx(0.00601, abs=1e-5)
    assert fc.across_term_m == pytest.approx(0.02150, abs=1e-5)
    assert fc.along_term_m == pytest.approx(0.05, abs=1e-12)
    assert fc.cell_m == 0.05 and fc.limited_by == "along"
    # the ray-cast spacing of two centre beams on the floor: the across term bounds it within 1 %
    hits = floor_hits(3.18, 45 * DEG, 14 * DEG, az[47:49])
    spacing = float(np.hypot(*(hits[1, :2] - hits[0, :2])))
    assert spacing <= fc.across_term_m <= 1.01 * spacing


def test_reson_8101_on_the_moored_mine_pass_gets_a_cell_as_wide_as_its_beams_at_r_emin():
    # paper 000: sonar 9.7 m above the floor, t 15 deg, s 15 deg, 40 beams over 60 deg, 5 cm range
    # cells, 2 m/s at 5 Hz. By hand: T = 22.5 deg, r_emin = 9.7 / 0.382683 = 25.347 m; across
    # 25.347 * (60/39 deg = 0.026851 rad) = 0.6806 m; along 3 * 0.4 / 3 = 0.4 m; range 0.05 * 0.92388
    # = 0.0462 m: the cell is the across term, rounded to 5 mm: 0.68 m.
    az = np.linspace(-30, 30, 40) * DEG
    fc = footprint_cell_size(9.7, 22.5 * DEG, float(np.diff(az)[0]), 0.05, 0.4)
    assert fc.r_emin_m == pytest.approx(25.347, abs=1e-3)
    assert fc.across_term_m == pytest.approx(0.6806, abs=1e-4)
    assert fc.along_term_m == pytest.approx(0.4, abs=1e-12)
    assert fc.range_term_m == pytest.approx(0.04619, abs=1e-5)
    assert fc.cell_m == pytest.approx(0.68) and fc.limited_by == "across"
    hits = floor_hits(9.7, 15 * DEG, 15 * DEG, az[19:21])
    spacing = float(np.hypot(*(hits[1, :2] - hits[0, :2])))
    assert spacing <= fc.across_term_m <= 1.01 * spacing
    # at 40 m range (the figure) the beams are 1.07 m apart: a 0.05 m grid is 21 times finer
    assert 40.0 * fc.across_term_m / fc.r_emin_m == pytest.approx(1.074, abs=1e-3)


@pytest.mark.parametrize(("spacing", "min_support"), [(0.05, 3), (0.4, 3), (0.3, 4), (0.17, 2)])
def test_the_along_track_term_is_the_smallest_cell_whose_window_always_holds_min_support_lines(
    spacing, min_support
):
    fc = footprint_cell_size(1.0, 80 * DEG, 1e-4, 1e-4, spacing, min_support=min_support, minimum_m=1e-3,
                             quantum_m=0.0)  # fmt: skip
    assert fc.limited_by == "along"
    assert lines_in_worst_window(fc.cell_m * (1 + 1e-9), spacing) >= min_support
    assert lines_in_worst_window(fc.cell_m * 0.97, spacing) < min_support  # any smaller misses somewhere


def test_the_cell_is_never_below_the_minimum_and_bad_geometry_is_a_typed_error():
    fc = footprint_cell_size(1.0, 60 * DEG, 0.001, 0.001, None, minimum_m=0.05)
    assert fc.cell_m == 0.05 and fc.limited_by == "minimum" and math.isnan(fc.ping_spacing_m)
    assert fc.along_term_m == 0.0  # ping spacing unknown: the term is left out
    with pytest.raises(PlanningError, match="below the horizon"):
        footprint_cell_size(1.0, -1 * DEG, 0.01, 0.05, 0.1)
    with pytest.raises(PlanningError, match="altitude_m"):
        footprint_cell_size(0.0, 30 * DEG, 0.01, 0.05, 0.1)
    with pytest.raises(PlanningError, match="ping_spacing_m"):
        footprint_cell_size(5.0, 30 * DEG, 0.01, 0.05, float("nan"))


# -- the store keeps the map's cell ---------------------------------------------------------------------


def test_the_map_file_keeps_its_cell_and_refuses_another(tmp_path):
    path = tmp_path / "map.sqlite"
    with MapStore(path, dive="d1") as st:
        assert st.map_cell_size() is None
        assert st.claim_cell_size(0.68, 0.03) == 0.68
        pts = np.array([[0.1, 0.1, 9.0], [2.0, 3.0, 9.0]])
        st.add_scanline(0, 1, pts, np.array([0.0, 1.0]))
    with MapStore(path, dive="d2") as st:  # a second dive (or a restart) finds it
        assert st.map_cell_size() == 0.68
        assert st.claim_cell_size(0.68) == 0.68
        with pytest.raises(CellSizeMismatch, match=r"0\.68 m grid.*0\.05 m") as err:
            st.claim_cell_size(0.05)
        assert (err.value.stored_m, err.value.asked_m) == (0.68, 0.05)
        assert st.map_cell_size() == 0.68  # refused: nothing changed
        grid = st.load_grid()  # a reader rebuilds the mapper's grid: its cell and its statistic
        assert grid.cell_size_m == 0.68 and grid.upper_tolerance_m == 0.03
        assert sorted(grid.cells().i.tolist()) == [0, 2]  # floor(0.1/0.68), floor(2/0.68)
        assert st.load_grid(0.05).cell_size_m == 0.05  # an explicit re-binning writes nothing
        assert st.map_cell_size() == 0.68
        with pytest.raises(StoreInputError):
            st.claim_cell_size(0.0)


def test_a_file_from_before_the_cell_was_kept_takes_the_first_claim(tmp_path):
    path = tmp_path / "old.sqlite"
    with MapStore(path) as st:
        st.add_scanline(0, 1, np.array([[0.0, 0.0, 9.0]]), np.array([0.0]))
        st._conn().execute("DELETE FROM meta WHERE key LIKE 'map_%'")
    with MapStore(path) as st:
        assert st.map_cell_size() is None and st.map_upper_tolerance() == "unknown"
        assert st.load_grid().upper_tolerance_m is None  # the statistic such a file was mapped with
        assert st.claim_cell_size(0.3, None) == 0.3
        assert st.map_upper_tolerance() is None
    with MapStore(path) as st:
        assert st.map_cell_size() == 0.3


# -- confirmation by lines that agree --------------------------------------------------------------------


def reference_tops(points, heights, pings, cell, tol, upper, min_support, radius=1):
    """Brute force over cells: each line's estimate in a cell is its highest point there; a cell's
    estimate h is confirmed by the lines with any estimate in [h - tol, h + upper] among the cell and its
    neighbours; the top is the highest confirmed estimate (NaN if none)."""
    i = np.floor(points[:, 0] / cell).astype(int)
    j = np.floor(points[:, 1] / cell).astype(int)
    est: dict[tuple[int, int], dict[int, float]] = {}
    for a, b, h, s in zip(i.tolist(), j.tolist(), heights.tolist(), pings.tolist(), strict=True):
        d = est.setdefault((a, b), {})
        d[s] = max(d.get(s, -np.inf), h)
    tops = {}
    for (a, b), own in est.items():
        near = [est.get((a + di, b + dj), {}) for di in range(-radius, radius + 1)
                for dj in range(-radius, radius + 1)]  # fmt: skip
        best = np.nan
        for h in sorted(own.values(), reverse=True):
            hi = np.inf if upper is None else h + upper
            lines = {s for d in near for s, v in d.items() if h - tol <= v <= hi}
            if len(lines) >= min_support:
                best = h
                break
        tops[(a, b)] = best
    return tops


@pytest.mark.parametrize("upper", [None, 0.03, 0.1])
def test_the_vectorised_statistic_equals_the_brute_force_one(upper):
    rng = np.random.default_rng(4)
    n = 1500
    pts = np.column_stack([rng.uniform(0, 1.0, n), rng.uniform(0, 1.0, n), np.zeros(n)])
    heights = np.round(rng.choice([0.0, 0.3, 0.5], n) + rng.normal(0, 0.02, n), 3)
    pings = rng.integers(0, 40, n)
    g = HeightGrid(0.1, min_support=3, tolerance_m=0.03, keep=64, upper_tolerance_m=upper, keep_points=False)
    g.add(pts, heights, pings)
    c = g.cells()
    ref = reference_tops(pts, heights, pings, 0.1, 0.03, upper, 3)
    got = {(a, b): t for a, b, t in zip(c.i.tolist(), c.j.tolist(), c.top_height.tolist(), strict=True)}
    assert got.keys() == ref.keys()
    for k, v in ref.items():
        assert (np.isnan(v) and np.isnan(got[k])) or got[k] == pytest.approx(v, abs=1e-12), k


def test_a_rising_sequence_is_confirmed_only_without_the_upper_tolerance():
    # one floor patch read ever higher by successive pings (moored-mine's beam-tail artefact: 0.6, 1.3,
    # 1.2, 2.0, 2.8 ... m): any higher line "confirms" a lower one; no three lines agree on a height
    seq = [0.57, 1.34, 1.17, 2.04, 2.83, 2.66, 4.92, 4.36, 5.9, 5.26]
    for upper, confirmed in ((None, True), (0.03, False)):
        g = HeightGrid(0.68, upper_tolerance_m=upper, keep_points=False)
        for k, h in enumerate(seq):
            g.add(np.array([[30.1 + 0.05 * k, 0.2, 25.0]]), np.array([h]), k)
        top = g.cells().top_height
        assert bool(np.isfinite(top).any()) is confirmed
    with pytest.raises(MapInputError):
        HeightGrid(0.1, upper_tolerance_m=-0.01)


# -- a Reson-like swath ----------------------------------------------------------------------------------


def reson_like_lines(n_pings: int = 60, seed: int = 2):
    """Scan lines of a sonar whose beams fall 1 m apart across track, pings 0.1 m apart along it: a
    floor at 0 m (2 cm noise) and a 2 m high, 3 m wide box at north 3-6 m, east -1.5..1.5 m."""
    rng = np.random.default_rng(seed)
    east = np.arange(-10.0, 10.5, 1.0) + 0.013
    for k in range(n_pings):
        north = np.full(east.size, 0.013 + 0.1 * k)
        on_box = (north >= 3.0) & (north < 6.0) & (np.abs(east) < 1.5)
        h = np.where(on_box, 2.0, 0.0) + rng.normal(0.0, 0.005, east.size)
        yield np.column_stack([north, east, 20.0 - h]), h, k


def test_a_reson_like_swath_maps_on_its_footprint_cell_where_the_5_cm_grid_has_no_cell_confirmed():
    fc = footprint_cell_size(9.7, 22.5 * DEG, 1.0 / 25.347, 0.05, 0.1)  # beams 1 m apart at r_emin
    assert fc.cell_m == pytest.approx(1.0) and fc.limited_by == "across"
    fine = HeightGrid(0.05, upper_tolerance_m=0.03, keep_points=False)
    coarse = HeightGrid(fc.cell_m, upper_tolerance_m=0.03, keep_points=False)
    for pts, h, k in reson_like_lines():
        fine.add(pts, h, k)
        coarse.add(pts, h, k)
    assert fine.summary()["confirmed"] == 0  # a beam's track: one point per 5 cm cell, 0.1 m apart
    c = coarse.cells()
    # the swath (21 beams from east -10 to 10 m, 6 m along track) is covered: every 1 m cell inside its
    # edges (north 1-5 m, east -9..9 m) holds a confirmed top
    inner = (c.i >= 1) & (c.i < 5) & (c.j >= -9) & (c.j < 9)
    assert set(zip(c.i[inner].tolist(), c.j[inner].tolist(), strict=True)) == {
        (a, b) for a in range(1, 5) for b in range(-9, 9)
    }
    assert np.isfinite(c.top_height[inner]).all()
    box = (c.north > 3.0) & (c.north < 6.0) & (np.abs(c.east) < 1.0)
    assert box.any() and np.all(np.abs(c.top_height[box] - 2.0) < 0.03)
    floor = inner & ~((c.north > 2.0) & (c.north < 7.0) & (np.abs(c.east) < 2.5))
    assert np.all(np.abs(c.top_height[floor]) < 0.03)


# -- the mapper shell: the first ping waits for the second -----------------------------------------------


def test_the_mapper_holds_its_first_ping_then_maps_both_on_the_derived_cell(tmp_path):
    from services.seafloor_mapper.service import MapperService, MapperSettings
    from services.sensor_bridge.sim.simulation import Simulation
    from tests.integration.test_mapper_service import _ping_messages

    sim = Simulation("moored-mine")
    (f0, n0), (f1, n1) = _ping_messages(sim, 40), _ping_messages(sim, 41)
    svc = MapperService(
        MapperSettings(
            db_path=str(tmp_path / "map.sqlite"), commit_every_lines=10_000, commit_every_s=1e6,
            elevation_patterns={},
        )
    )  # fmt: skip
    assert svc.open_store()
    try:
        svc.map_ping(f0, n0)
        assert svc.frames == 0 and svc.held is not None and svc.store.map_cell_size() is None
        svc.map_ping(f1, n1)
        assert svc.frames == 2 and svc.held is None
        # by hand from what the mapper was told (lever arm 0): the beams' spacing at r_emin
        T = sim.profile.tilt_rad + n1.pitch_rad + 0.5 * sim.profile.vertical_width_rad
        across = n1.altitude_m / math.sin(T) * float(np.median(np.diff(np.sort(sim.profile.azimuths_rad))))
        assert svc.grid.cell_size_m == pytest.approx(round(across / 0.005) * 0.005)
        assert svc.store.map_cell_size() == svc.grid.cell_size_m
        assert svc.health().stats["cell_size_m"] == svc.grid.cell_size_m
        assert set(svc.store.scanlines("all")[0].tolist()) == {40, 41}
    finally:
        svc.store.close()
