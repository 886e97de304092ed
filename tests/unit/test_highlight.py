"""The per-frame mapper core (services/seafloor_mapper/highlight.py): geometry, sub-cell edge, errors.

Synthetic frames are built from the exact geometry: a box-integrated seafloor return over each beam's
effective region and, on chosen beams, an object highlight whose front is where the steepest ray meets
the object's top (``r_f = (h_s - H) / d_max``), at fractional rows spread over a whole cell. Simulated
frames (services.sensor_bridge.sim) check the core against the simulator's own ray casting and against
the per-column reference implementation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from schemas.errors import FlsightError
from services.common.amplitude import to_linear_amplitude
from services.common.geometry import (
    EffectiveRegionTable,
    SonarMount,
    effective_region,
    ray_direction,
    rotation_zyx,
    so3_exp,
    sonar_pose,
    world_to_sonar_polar,
)
from services.seafloor_mapper.highlight import (
    MapperConfig,
    MapperInputError,
    extract_scanline,
    height_quantum_m,
    linear_amplitude,
)
from services.seafloor_mapper.highlight_reference import extract_scanline_reference
from services.sensor_bridge.sim import Simulation, scenario_from_dict

# DIDSON in the wave basin (paper 001 V): 512 rows over 1.676-6.676 m, 96 beams over 29°, s = 14°, t = 45°
M, N = 512, 96
R_MIN, R_MAX = 1.676, 6.676
EPS = (R_MAX - R_MIN) / M
S = np.deg2rad(14.0)
AZ = np.linspace(-np.deg2rad(14.5), np.deg2rad(14.5), N)
TILT = np.deg2rad(45.0)
QUANTUM = height_quantum_m(R_MIN, R_MAX, M, TILT + S / 2)  # ≈ 7.7 mm


def cell_power(lo, hi, power):
    """(M,) power of a return of constant ``power`` over ranges [lo, hi], integrated into range cells."""
    edges = R_MIN + EPS * np.arange(M + 1)
    overlap = np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0.0, None)
    return power * overlap / EPS


def synthetic_frame(mount, position, R_wb, altitude, objects=None, seafloor_amp=20.0, object_amp=100.0):
    """Amplitude image: seafloor over each beam's [r_emin, r_emax]; ``objects`` maps beam -> height (m).

    Returns ``(image, truth)`` with truth[beam] = (range of the object's front on the steepest ray, height).
    """
    p_s, R_ws = sonar_pose(position, R_wb, mount)
    h_s = altitude - (p_s[2] - position[2])
    r_emin, r_emax, _, _ = effective_region(h_s, R_ws, AZ, S)
    power = np.zeros((M, N))
    truth = {}
    for j in range(N):
        power[:, j] = cell_power(r_emin[j], min(r_emax[j], 1e3), seafloor_amp**2)
        if objects and j in objects:
            height = objects[j]
            r_f = r_emin[j] * (1.0 - height / h_s)  # steepest ray meets the top: h_s - r·d_max = H
            power[:, j] += cell_power(r_f, r_f + 0.2, object_amp**2)
            truth[j] = (r_f, height)
    return np.sqrt(power).astype(np.float32), truth


def echoes_of(line):
    """The scan line's highlight extensions alone (its seafloor points left out)."""
    k = line.echoes
    return dataclasses.replace(
        line,
        beams=line.beams[k],
        rows=line.rows[k],
        ranges_m=line.ranges_m[k],
        points_body=line.points_body[k],
        points_ned=line.points_ned[k],
        heights_m=line.heights_m[k],
        on_seafloor=line.on_seafloor[k],
    )


def run(image, mount, position, R_wb, altitude, config=None, near_field_rows=0, fn=extract_scanline):
    """The echoes of one frame (its seafloor points are checked by test_seafloor_points_*)."""
    line = fn(image, AZ, R_MIN, R_MAX, S, mount, position, R_wb, altitude, config, near_field_rows)
    return echoes_of(line)


LEVEL = dict(
    mount=SonarMount(tilt_rad=TILT), position=np.array([0.0, 0.0, 1.0]), R_wb=np.eye(3), altitude=3.18
)


def heights_by_fraction(beams, lo=0.1, hi=0.4):
    """Heights whose fronts fall at evenly spread fractions of a row (a cell-centre answer errs ±½ cell)."""
    return {int(j): lo + (hi - lo) * k / len(beams) + 0.37 * QUANTUM * k for k, j in enumerate(beams)}


# --------------------------------------------------------------------------------------------
# geometry: the per-fan twin of effective_region
# --------------------------------------------------------------------------------------------


def test_effective_region_table_equals_effective_region():
    rng = np.random.default_rng(5)
    for _ in range(300):
        az = np.sort(rng.uniform(-1.4, 1.4, rng.integers(1, 130)))
        s = rng.uniform(0.02, 3.0)
        R = so3_exp(rng.normal(size=3) * rng.uniform(0.0, 3.0))
        h = rng.uniform(0.2, 30.0)
        expected = effective_region(h, R, az, s)
        got = EffectiveRegionTable(az, s)(h, R)
        for e, g in zip(expected, got, strict=True):
            assert g.shape == az.shape
            assert np.array_equal(np.isinf(e), np.isinf(g))
            finite = np.isfinite(e)
            np.testing.assert_allclose(g[finite], e[finite], rtol=1e-9, atol=1e-12)


def test_steepest_rays_equal_effective_region_and_ray_direction():
    """The mapper's per-ping geometry (EffectiveRegionTable.steepest_rays) against the canonical functions,
    over attitudes that take each of its branches: the fast one (one end steepest on every beam), an
    interior extremum (looking nearly straight down), near-ties (q_z ~ 0) and rays above the horizon."""
    rng = np.random.default_rng(11)
    fast = 0
    for trial in range(400):
        az = np.sort(rng.uniform(-1.2, 1.2, rng.integers(1, 130)))
        s = rng.uniform(0.02, 1.5)
        kind = trial % 4
        if kind == 0:  # a forward-looking sonar on a rolling, pitching vehicle
            R = rotation_zyx(*rng.normal(0.0, 0.15, 3)) @ SonarMount(tilt_rad=rng.uniform(0.0, 1.2)).rotation
        elif kind == 1:  # looking nearly straight down: interior extrema
            R = rotation_zyx(*rng.normal(0.0, 0.05, 3)) @ SonarMount(tilt_rad=rng.uniform(1.4, 1.6)).rotation
        elif kind == 2:  # boresight near the horizon, both signs of q_z
            R = SonarMount(tilt_rad=rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 1e-8)).rotation
        else:
            R = so3_exp(rng.normal(size=3) * rng.uniform(0.0, 3.0))
        h = rng.uniform(0.2, 30.0)
        r_emin, r_emax, e_steep, _ = effective_region(h, R, az, s)
        table = EffectiveRegionTable(az, s)
        r, u = table.steepest_rays(h, R)
        assert r.shape == (2, az.size) and u.shape == (az.size, 3)
        for e, g in ((r_emin, r[0]), (r_emax, r[1])):
            assert np.array_equal(np.isinf(e), np.isinf(g))
            np.testing.assert_allclose(g[np.isfinite(e)], e[np.isfinite(e)], rtol=1e-9)
        np.testing.assert_allclose(u, ray_direction(az, e_steep), rtol=0, atol=1e-12)
        # the same stacked boundaries as the per-ping part the mapper used before, to the bit
        assert np.array_equal(r, table.boundaries(h, R)[0])
        fast += int(not u.flags.writeable)  # the fast branch hands out the fan's own read-only rows
    assert 50 < fast < 400  # both branches ran


def test_effective_region_table_centre_beam_is_paper_eq_5_6():
    h = 3.18
    R_ws = SonarMount(tilt_rad=TILT).rotation
    r_emin, r_emax, e_steep, e_shallow = EffectiveRegionTable(np.array([0.0]), S)(h, R_ws)
    assert r_emin[0] == pytest.approx(h / np.sin(TILT + S / 2), rel=1e-12)
    assert r_emax[0] == pytest.approx(h / np.sin(TILT - S / 2), rel=1e-12)
    assert e_steep[0] == pytest.approx(S / 2) and e_shallow[0] == pytest.approx(-S / 2)


# --------------------------------------------------------------------------------------------
# the method on exact synthetic frames
# --------------------------------------------------------------------------------------------


def test_sub_cell_edge_beats_the_height_quantum_level_sonar():
    beams = np.arange(5, 91, 3)
    image, truth = synthetic_frame(**LEVEL, objects=heights_by_fraction(beams))
    line = run(image, **LEVEL)
    assert list(line.beams) == sorted(truth)
    true_r = np.array([truth[j][0] for j in line.beams])
    true_h = np.array([truth[j][1] for j in line.beams])
    fractions = ((true_r - R_MIN) / EPS) % 1.0
    assert fractions.min() < 0.15 and fractions.max() > 0.85  # fronts spread over a whole cell
    # half-power point of a one-cell rise: within 0.09 cell of the truth (linear interpolation's bias);
    # the row where the return first clears the water column would be up to a whole cell early
    assert np.abs(line.ranges_m - true_r).max() < 0.09 * EPS
    assert np.abs(line.heights_m - true_h).max() < 0.1 * QUANTUM
    assert QUANTUM == pytest.approx(0.0077, abs=3e-4)


def test_heights_and_points_exact_per_beam_with_roll_pitch_yaw_and_lever_arm():
    mount = SonarMount(tilt_rad=TILT, lever_arm_m=(0.5, 0.1, 0.3))
    position = np.array([12.0, -3.0, 20.0])
    R_wb = rotation_zyx(np.deg2rad(8.0), np.deg2rad(-4.0), np.deg2rad(30.0))
    altitude = 3.6
    beams = np.arange(2, 95, 4)
    image, truth = synthetic_frame(mount, position, R_wb, altitude, objects=heights_by_fraction(beams))
    line = run(image, mount, position, R_wb, altitude)
    # the boundary is not at one range: with 8° of roll it moves by many rows across the fan
    assert np.ptp(line.r_emin_m) > 20 * EPS
    assert list(line.beams) == sorted(truth)
    true_h = np.array([truth[j][1] for j in line.beams])
    assert np.abs(line.heights_m - true_h).max() < 0.1 * QUANTUM
    # world points: their depth is the seafloor's minus their height; they lie on each beam's steepest ray
    seafloor_depth = position[2] + altitude
    np.testing.assert_allclose(line.points_ned[:, 2], seafloor_depth - line.heights_m, atol=1e-9)
    p_s, R_ws = sonar_pose(position, R_wb, mount)
    r, az, el = world_to_sonar_polar(line.points_ned, p_s, R_ws)
    _, _, e_steep, _ = effective_region(line.sonar_altitude_m, R_ws, AZ, S)
    np.testing.assert_allclose(r, line.ranges_m, atol=1e-9)
    np.testing.assert_allclose(az, AZ[line.beams], atol=1e-12)
    np.testing.assert_allclose(el, e_steep[line.beams], atol=1e-12)
    # body frame: the same points, R_wbᵀ (x - p)
    np.testing.assert_allclose(line.points_body, (line.points_ned - position) @ R_wb, atol=1e-9)
    assert line.sonar_altitude_m == pytest.approx(altitude - (R_wb @ mount.lever_arm)[2])


def sloped_frame(
    mount, position, R_wb, altitude, gradient, objects=None, seafloor_amp=20.0, object_amp=100.0
):
    """As :func:`synthetic_frame`, on the plane through ``altitude`` below the body origin with slope
    ``gradient`` (depth per metre north, east), derived in the frame that levels the plane (its normal
    turned onto world down, so_exp): there the plane is level and the sonar ``h_s/|n|`` above it, with
    ``h_s`` the plane's depth under the sonar minus the sonar's. Heights are vertical, above the plane at
    the point: ``H/|n|`` perpendicular. Returns ``(image, truth, h_s)``."""
    p_s, R_ws = sonar_pose(position, R_wb, mount)
    gn, ge = gradient
    floor_under_sonar = position[2] + altitude + gn * (p_s[0] - position[0]) + ge * (p_s[1] - position[1])
    h_s = floor_under_sonar - p_s[2]
    n = np.array([-gn, -ge, 1.0])
    norm = np.linalg.norm(n)
    axis = np.cross(n / norm, [0.0, 0.0, 1.0])
    Q = so3_exp(axis / np.linalg.norm(axis) * np.arcsin(np.linalg.norm(axis)))
    r_emin, r_emax, _, _ = effective_region(h_s / norm, Q @ R_ws, AZ, S)  # level, in the levelled frame
    power = np.zeros((M, N))
    truth = {}
    for j in range(N):
        power[:, j] = cell_power(r_emin[j], min(r_emax[j], 1e3), seafloor_amp**2)
        if objects and j in objects:
            height = objects[j]
            r_f = r_emin[j] * (1.0 - height / h_s)  # (h_s - H)/|n| of (h_s)/|n|, on the steepest ray
            power[:, j] += cell_power(r_f, r_f + 0.2, object_amp**2)
            truth[j] = (r_f, height)
    return np.sqrt(power).astype(np.float32), truth, h_s


@pytest.mark.parametrize("gradient", [(-0.05, 0.0), (0.04, -0.02), (-0.03, 0.05)])
def test_heights_above_a_sloped_plane_are_exact_and_its_bare_floor_maps_nothing(gradient):
    """Issue 15 item 2: on a 5 % upslope a level floor read 'heights' up to 0.12 m on 72 of 96 beams of
    bare floor. Above navigation's plane (floor_gradient) the bare floor gives nothing and each echo's
    height is the one the levelled frame gives, its point on the plane's depth minus that height."""
    mount = SonarMount(tilt_rad=TILT, lever_arm_m=(0.5, 0.1, 0.3))
    position = np.array([12.0, -3.0, 20.0])
    R_wb = rotation_zyx(np.deg2rad(3.0), np.deg2rad(-2.0), np.deg2rad(30.0))
    altitude = 3.2
    bare, _, _ = sloped_frame(mount, position, R_wb, altitude, gradient)
    assert len(run(bare, mount, position, R_wb, altitude, fn=_sloped(gradient))) == 0
    level = run(bare, mount, position, R_wb, altitude)  # the old mapper on the same frame
    if gradient[0] < 0:  # uphill ahead: the floor comes in before the level plane's boundary, as "objects"
        assert len(level) > 0 and level.heights_m.max() > 0.02
    beams = np.arange(2, 95, 4)
    objects = heights_by_fraction(beams)
    image, truth, h_s = sloped_frame(mount, position, R_wb, altitude, gradient, objects=objects)
    line = run(image, mount, position, R_wb, altitude, fn=_sloped(gradient))
    assert list(line.beams) == sorted(truth)
    true_h = np.array([truth[j][1] for j in line.beams])
    assert np.abs(line.heights_m - true_h).max() < 0.1 * QUANTUM
    assert line.sonar_altitude_m == pytest.approx(h_s, abs=1e-12)
    # the points: the plane's depth at each point minus its height
    plane = position[2] + altitude + gradient[0] * (line.points_ned[:, 0] - position[0])
    plane += gradient[1] * (line.points_ned[:, 1] - position[1])
    np.testing.assert_allclose(line.points_ned[:, 2], plane - line.heights_m, atol=1e-9)


def _sloped(gradient):
    def fn(*args, **kwargs):
        return extract_scanline(*args, **kwargs, floor_gradient=gradient)

    return fn


def test_a_bad_floor_gradient_is_a_typed_error():
    image, _ = synthetic_frame(**LEVEL)
    for bad in ((np.nan, 0.0), (2.0, 0.0), (0.1,), "up"):
        with pytest.raises(MapperInputError) as err:
            _sloped(bad)(image, AZ, R_MIN, R_MAX, S, *LEVEL.values())
        assert err.value.reason == "nav_invalid" and "floor_gradient" in str(err.value)


def test_flat_seafloor_gives_no_points_and_the_threshold_is_the_s2_percentile():
    image, _ = synthetic_frame(**LEVEL, seafloor_amp=20.0)
    line = run(image, **LEVEL)
    assert len(line) == 0  # the seafloor's own rise at r_emin is not an object
    assert line.threshold == pytest.approx(20.0)  # median of S2 (its cells are fully lit)
    assert run(image, **LEVEL, config=MapperConfig(threshold_scale=1.5)).threshold == pytest.approx(30.0)


def test_seafloor_points_every_beam_without_an_echo_sees_the_seafloor_at_r_emin():
    """Paper IV-B: no peak in column j → m(j) = M_emin, no object higher than the seafloor; the scan line
    has a point per beam (IV-C). An echo's beam has no seafloor point; the near field hides r_emin."""
    mount = SonarMount(tilt_rad=TILT, lever_arm_m=(0.5, 0.1, 0.3))
    position = np.array([12.0, -3.0, 20.0])
    R_wb = rotation_zyx(np.deg2rad(6.0), np.deg2rad(-3.0), np.deg2rad(30.0))
    altitude = 3.4
    image, truth = synthetic_frame(mount, position, R_wb, altitude, objects={20: 0.3, 70: 0.25})
    args = (image, AZ, R_MIN, R_MAX, S, mount, position, R_wb, altitude)
    line = extract_scanline(*args)
    assert list(line.beams) == list(range(N))  # every beam's r_emin is in this window
    assert list(line.beams[line.echoes]) == [20, 70]
    floor = line.on_seafloor
    assert floor.sum() == N - 2 and np.all(line.heights_m[floor] == 0.0)
    np.testing.assert_allclose(line.ranges_m[floor], line.r_emin_m[line.beams[floor]], rtol=1e-12)
    # on the seafloor: its depth is the body origin's plus the altitude, on each beam's steepest ray
    np.testing.assert_allclose(line.points_ned[floor, 2], position[2] + altitude, atol=1e-9)
    p_s, R_ws = sonar_pose(position, R_wb, mount)
    _, az, el = world_to_sonar_polar(line.points_ned[floor], p_s, R_ws)
    _, _, e_steep, _ = effective_region(line.sonar_altitude_m, R_ws, AZ, S)
    np.testing.assert_allclose(el, e_steep[line.beams[floor]], atol=1e-12)
    np.testing.assert_allclose(az, AZ[line.beams[floor]], atol=1e-12)
    ref = extract_scanline_reference(*args)
    np.testing.assert_array_equal(ref.on_seafloor, line.on_seafloor)
    np.testing.assert_allclose(ref.points_ned, line.points_ned, atol=1e-9)
    off = extract_scanline(*args, MapperConfig(seafloor_points=False))
    assert list(off.beams) == [20, 70] and not off.on_seafloor.any()
    # a near field that reaches past r_emin hides the seafloor (and anything on it)
    rows_emin = (line.r_emin_m - R_MIN) / EPS - 0.5
    nf = int(np.median(rows_emin)) + 1
    hidden = extract_scanline(*args, None, nf)
    assert set(hidden.beams[hidden.on_seafloor]) == set(np.flatnonzero(rows_emin >= nf))


def test_an_edge_dimmer_than_the_seafloor_highlights_is_rejected():
    objects = {40: 0.25, 41: 0.26}
    dim, _ = synthetic_frame(**LEVEL, objects=objects, object_amp=15.0)
    bright, _ = synthetic_frame(**LEVEL, objects=objects, object_amp=25.0)
    assert len(run(dim, **LEVEL)) == 0
    assert list(run(bright, **LEVEL).beams) == [40, 41]


def test_min_height_drops_low_echoes():
    image, _ = synthetic_frame(**LEVEL, objects={10: 0.03, 20: 0.08})
    assert list(run(image, **LEVEL).beams) == [20]  # default min_height_m = 0.05
    assert list(run(image, **LEVEL, config=MapperConfig(min_height_m=0.01)).beams) == [10, 20]


def test_near_field_rows_are_ignored():
    image, _ = synthetic_frame(**LEVEL)
    image[20:30, 50] = 200.0  # a spurious near-field highlight (paper V-C)
    assert list(run(image, **LEVEL, near_field_rows=0).beams) == [50]
    assert len(run(image, **LEVEL, near_field_rows=50)) == 0
    override = MapperConfig(near_field_rows=50)
    assert len(run(image, **LEVEL, config=override, near_field_rows=0)) == 0
    assert run(image, **LEVEL, config=override).near_field_rows == 50


def test_front_end_of_a_speckled_highlight_not_its_strongest_inner_rise():
    objects = {30: 0.3}
    image, truth = synthetic_frame(**LEVEL, objects=objects)
    r_f = truth[30][0]
    row_f = int((r_f - R_MIN) / EPS)
    image[row_f + 6, 30] = 20.0  # a speckle dip, then a bright speckle peak inside the highlight
    image[row_f + 8, 30] = 400.0
    line = run(image, **LEVEL)
    assert list(line.beams) == [30]
    assert abs(line.ranges_m[0] - r_f) < 0.09 * EPS


def test_a_shadowed_effective_region_keeps_the_threshold_above_the_water_column_noise():
    """A large object shadows most of S2: the median of S2 would be noise, and speckle in the water column
    would pass as highlights. Dark S2 pixels are shadow, not seafloor highlights (the reef-field's 1.2 m
    reef gave tens of false points per frame from 8 m away before this)."""
    rng = np.random.default_rng(7)
    image, truth = synthetic_frame(**LEVEL, objects={40: 0.3})
    power = image.astype(np.float64) ** 2
    r_emin = run(image, **LEVEL).r_emin_m
    first = np.ceil((r_emin - R_MIN) / EPS - 0.5).astype(int)
    for j in range(N):
        power[first[j] + 10 :, j] = 0.0  # shadow behind the first 10 rows of every beam's S2
    noisy = np.sqrt((power + 1.0) * rng.standard_exponential(power.shape)).astype(np.float32)
    plain = run(noisy, **LEVEL, config=MapperConfig(noise_factor=0.0, dark_noise_factor=0.0))
    assert plain.threshold < 2.0 and len(plain) > 10  # the paper's plain median: noise passes
    line = run(noisy, **LEVEL)
    assert line.threshold > 10.0  # the lit seafloor's level (amplitude 20, Rayleigh)
    assert list(line.beams) == [40]
    assert abs(line.heights_m[0] - truth[40][1]) < 0.03
    ref = run(noisy, **LEVEL, fn=extract_scanline_reference)
    assert ref.threshold == line.threshold and list(ref.beams) == [40]


def test_integer_and_log_db_frames():
    image, truth = synthetic_frame(**LEVEL, objects={47: 0.3})
    as_int = np.round(image).astype(np.uint16)
    assert list(run(as_int, **LEVEL).beams) == [47]  # unsigned codes do not wrap in the filter
    codes = np.clip(np.round(20.0 * np.log10(np.maximum(image, 1.0)) * 255.0 / 80.0), 0, 255).astype(np.uint8)
    linear = linear_amplitude(codes, "log_db", db_range=80.0)
    assert linear.dtype == np.float32
    np.testing.assert_allclose(linear, to_linear_amplitude(codes, "log_db", 80.0), rtol=1e-6)
    line = run(linear, **LEVEL)
    assert list(line.beams) == [47]
    assert abs(line.heights_m[0] - truth[47][1]) < 0.01  # 8-bit dB codes are coarse (0.31 dB a code)


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------


def reason_of(**overrides):
    args = dict(
        image=synthetic_frame(**LEVEL)[0],
        azimuths_rad=AZ,
        range_min_m=R_MIN,
        range_max_m=R_MAX,
        vertical_width_rad=S,
        mount=LEVEL["mount"],
        position_ned=LEVEL["position"],
        R_world_body=LEVEL["R_wb"],
        altitude_m=LEVEL["altitude"],
    )
    args.update(overrides)
    with pytest.raises(MapperInputError) as info:
        extract_scanline(**args)
    assert isinstance(info.value, FlsightError)
    return info.value.reason


def test_typed_errors_name_the_reason():
    assert reason_of(image=np.zeros(M)) == "wrong_shape"
    assert reason_of(image=np.zeros((M, N - 1), np.float32)) == "wrong_shape"
    assert reason_of(image=np.zeros((M, N), complex)) == "wrong_shape"
    assert reason_of(azimuths_rad=None) == "geometry_missing"
    assert reason_of(azimuths_rad=np.full(N, np.nan)) == "geometry_missing"
    assert reason_of(range_max_m=R_MIN) == "geometry_missing"
    assert reason_of(vertical_width_rad=0.0) == "geometry_missing"
    assert reason_of(mount=None) == "geometry_missing"
    assert reason_of(position_ned=np.array([0.0, np.nan, 1.0])) == "nav_invalid"
    assert reason_of(R_world_body=2.0 * np.eye(3)) == "nav_invalid"
    assert reason_of(R_world_body=np.diag([1.0, 1.0, -1.0])) == "nav_invalid"  # a reflection
    assert reason_of(altitude_m=None) == "nav_invalid"
    assert reason_of(altitude_m=-1.0) == "nav_invalid"
    assert (
        reason_of(altitude_m=0.2, mount=SonarMount(tilt_rad=TILT, lever_arm_m=(0, 0, 0.3))) == "nav_invalid"
    )
    # vehicle so high that the effective region starts beyond the window
    assert reason_of(altitude_m=8.0) == "no_seafloor_highlight"
    assert reason_of(image=np.zeros((M, N), np.float32)) == "no_seafloor_highlight"
    with pytest.raises(ValueError):
        MapperInputError("bogus", "x")


def test_config_fields_are_documented_and_strict():
    for name, field in MapperConfig.model_fields.items():
        assert field.description, name
    with pytest.raises(ValidationError):
        MapperConfig(edge_filter_row=2)
    with pytest.raises(ValidationError):
        MapperConfig(threshold_percentile=101)


# --------------------------------------------------------------------------------------------
# simulated frames: the simulator's ray casting, and the per-column reference
# --------------------------------------------------------------------------------------------


def sim_line(sim, seq, fn=extract_scanline, config=None, image=None):
    prof = sim.profile
    ping = sim.ping(seq)
    pose = ping.true_pose
    R_wb = rotation_zyx(pose.roll, pose.pitch, pose.yaw)
    return fn(
        ping.amplitude() if image is None else image,
        prof.azimuths_rad,
        prof.range_min_m,
        prof.range_max_m,
        prof.vertical_width_rad,
        prof.mount,
        pose.position_ned,
        R_wb,
        pose.altitude_m,
        config,
        prof.near_field_corrupt_rows,
    )


@pytest.fixture(scope="module")
def basin():
    # the ideal world: these tests pin the extraction against the simulator's exact ray-cast geometry (a
    # hard-edged beam); on the realistic preset's beam tails the edge moves (issue 15)
    return Simulation("wave-basin", realism="ideal")


def test_noise_free_simulated_frames_put_top_face_echoes_at_the_ray_cast_range(basin):
    """Without speckle the edge range equals where the simulator's steepest ray meets a basket's top."""
    prof = basin.profile
    errors = []
    for seq in range(44, 80, 2):  # basket 1 from before to after its critical point
        pose = basin.ping(seq).true_pose
        R_wb = rotation_zyx(pose.roll, pose.pitch, pose.yaw)
        p_s, R_ws = sonar_pose(pose.position_ned, R_wb, prof.mount)
        diffuse, coherent = basin.imager.expected_intensity(p_s, R_ws)
        clean = np.sqrt(diffuse + coherent + basin.imager.noise_intensity).astype(np.float32)
        line = echoes_of(sim_line(basin, seq, image=clean))
        if not len(line):
            continue
        _, _, e_steep, _ = effective_region(
            line.sonar_altitude_m, R_ws, prof.azimuths_rad, prof.vertical_width_rad
        )
        u = ray_direction(prof.azimuths_rad[line.beams], e_steep[line.beams]) @ R_ws.T
        hits = basin.scene.cast(p_s, u)
        top = (hits.object_index >= 0) & (np.abs(hits.normal[:, 2]) > 0.999)
        errors.append((line.ranges_m - hits.t)[top] / prof.range_resolution_m)
    errors = np.abs(np.concatenate(errors))
    print("noise-free edge |error| (rows), quantiles 0/50/95/100:", np.quantile(errors, [0, 0.5, 0.95, 1]))
    assert errors.size > 100
    # the highlight brightens behind its front (the beam pattern is -6 dB at the steepest ray), so the
    # plateau level P is a little above the front's and the P/2 crossing a little late: ~0.1 row, 0.7 mm
    assert np.median(errors) < 0.12
    assert np.quantile(errors, 0.95) < 0.2
    # where the steepest ray grazes a top edge, the simulator's rays (64 across the beam, each standing
    # for a slab of it) straddle the edge: a few tenths of a row there
    assert errors.max() < 0.5


@pytest.mark.parametrize(
    "config",
    [
        None,
        MapperConfig(edge_filter_rows=2, plateau_rows=4),
        MapperConfig(near_field_rows=0, threshold_percentile=70),
    ],
)
def test_reference_and_vectorised_agree_on_simulated_frames(basin, config):
    off_centre = Simulation(
        scenario_from_dict(
            {
                "name": "agree",
                "seed": 3,
                "sonar": {"profile": "didson", "tilt_deg": 40, "lever_arm_m": [0.3, -0.1, 0.2]},
                "frames": 40,
                "trajectory": {"speed_mps": 1.0, "altitude_m": 3.0, "waypoints": [[0, 0], [10, 2]]},
                "seafloor": {"depth_m": 5.0},
                "vehicle": {"roll_amplitude_deg": 5.0, "roll_period_s": 3.0, "pitch_amplitude_deg": 3.0},
                "objects": [
                    {
                        "id": "a",
                        "shape": "box",
                        "position": [4.0, 1.2],
                        "size": [0.6, 0.5, 0.4],
                        "yaw_deg": 20,
                    },
                    {
                        "id": "b",
                        "shape": "cylinder",
                        "position": [6.0, 0.6],
                        "radius_m": 0.3,
                        "height_m": 0.5,
                    },
                ],
            }
        )
    )
    compared = 0
    for sim, frames in ((basin, range(30, 90, 4)), (off_centre, range(0, 40, 3))):
        for seq in frames:
            fast = sim_line(sim, seq, config=config)
            ref = sim_line(sim, seq, extract_scanline_reference, config=config)
            assert fast.threshold == ref.threshold
            np.testing.assert_array_equal(fast.beams, ref.beams)
            np.testing.assert_array_equal(fast.on_seafloor, ref.on_seafloor)
            np.testing.assert_allclose(fast.rows, ref.rows, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast.heights_m, ref.heights_m, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast.points_ned, ref.points_ned, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast.points_body, ref.points_body, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fast.r_emin_m, ref.r_emin_m, rtol=1e-12)
            compared += len(fast.echoes)
    assert compared > 200


@pytest.mark.parametrize("scenario", ["reef-field", "survey"])
@pytest.mark.parametrize(
    "config", [None, MapperConfig(noise_factor=0.0, dark_noise_factor=0.0, plateau_rows=5)]
)
def test_vectorised_core_equals_the_reference_on_shipped_scenarios(scenario, config):
    """The vectorised core (strided windows, every beam carried to the end) against the per-column
    reference on the shipped reef-field and survey missions: the same beams, rows, heights and points."""
    sim = Simulation(scenario)
    echoes = seafloor = 0
    for seq in np.linspace(0, sim.n_pings - 1, 16).astype(int):
        fast = sim_line(sim, int(seq), config=config)
        ref = sim_line(sim, int(seq), extract_scanline_reference, config=config)
        assert fast.threshold == ref.threshold
        np.testing.assert_array_equal(fast.beams, ref.beams)
        np.testing.assert_array_equal(fast.on_seafloor, ref.on_seafloor)
        np.testing.assert_allclose(fast.rows, ref.rows, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.ranges_m, ref.ranges_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.heights_m, ref.heights_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.points_ned, ref.points_ned, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.points_body, ref.points_body, rtol=0, atol=1e-9)
        echoes += len(fast.echoes)
        seafloor += int(fast.on_seafloor.sum())
    assert echoes > 50 and seafloor > 500  # both kinds of point were compared


def test_read_only_and_integer_frames_give_the_same_line():
    """A frame decoded off the bus is a read-only view; integer codes are converted before eq. 9: the
    strided windows the core reads through change neither."""
    objects = heights_by_fraction(range(10, 80, 7))
    image, _ = synthetic_frame(**LEVEL, objects=objects)
    coded = np.round(image).astype(np.uint16)
    frozen = coded.copy()
    frozen.setflags(write=False)
    lines = [run(x, **LEVEL, near_field_rows=20) for x in (coded, frozen, coded.astype(np.float32))]
    assert len(lines[0]) == len(objects)
    for line in lines[1:]:
        np.testing.assert_array_equal(line.beams, lines[0].beams)
        np.testing.assert_array_equal(line.rows, lines[0].rows)
    ref = run(frozen, **LEVEL, near_field_rows=20, fn=extract_scanline_reference)
    np.testing.assert_array_equal(ref.beams, lines[0].beams)
    np.testing.assert_allclose(ref.heights_m, lines[0].heights_m, rtol=0, atol=1e-9)
