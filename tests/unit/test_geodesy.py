"""The map frame on the Earth (services/common/geodesy.py) against independent derivations: Karney's
geodesic (pyproj.Geod: distance and azimuth from the origin), the ellipsoid's radii of curvature, and UTM's
definition (a central meridian's easting is 500 km)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Geod

from schemas.errors import ConfigError
from services.common.geodesy import GeoOrigin, utm_crs_of

A, F = 6378137.0, 1 / 298.257223563  # WGS 84
E2 = F * (2 - F)


@pytest.mark.parametrize("lat0, lon0", [(43.6123, -7.25), (-33.9, 151.2), (69.5, 18.9), (0.0, 0.0)])
def test_a_local_point_lies_at_its_distance_and_azimuth_from_the_origin(lat0, lon0):
    o = GeoOrigin(lat0, lon0)
    geod = Geod(ellps="WGS84")
    rng = np.random.default_rng(7)
    north, east = rng.uniform(-5000, 5000, 50), rng.uniform(-5000, 5000, 50)
    lat, lon = o.to_geodetic(north, east)
    az, _, dist = geod.inv(np.full(50, lon0), np.full(50, lat0), lon, lat)
    np.testing.assert_allclose(dist, np.hypot(north, east), atol=1e-4)
    want = np.degrees(np.arctan2(east, north))
    np.testing.assert_allclose(((az - want + 180) % 360) - 180, 0, atol=1e-7)


def test_small_offsets_follow_the_radii_of_curvature():
    lat0 = 43.6123
    o = GeoOrigin(lat0, -7.25)
    phi = math.radians(lat0)
    w = 1 - E2 * math.sin(phi) ** 2
    meridian = A * (1 - E2) / w**1.5  # M: metres per radian of latitude
    prime = A / math.sqrt(w)  # N: metres per radian of longitude is N cos(phi)
    lat, lon = o.to_geodetic(np.array([10.0, 0.0]), np.array([0.0, 10.0]))
    assert math.radians(lat[0] - lat0) * meridian == pytest.approx(10.0, abs=1e-6)
    assert math.radians(lon[1] + 7.25) * prime * math.cos(phi) == pytest.approx(10.0, abs=1e-6)


def test_local_and_geodetic_round_trip():
    o = GeoOrigin(-12.5, 130.8)
    north, east = np.array([-321.5, 0.0, 2500.25]), np.array([88.125, 0.0, -1999.5])
    n2, e2 = o.to_local(*o.to_geodetic(north, east))
    np.testing.assert_allclose(n2, north, atol=1e-6)
    np.testing.assert_allclose(e2, east, atol=1e-6)


def test_utm_zone_and_a_central_meridian_point():
    assert utm_crs_of(43.6, -7.25).to_epsg() == 32629  # zone 29 N spans 12°W to 6°W
    assert utm_crs_of(-33.9, 151.2).to_epsg() == 32756  # zone 56 S
    o = GeoOrigin(0.0, 3.0)  # zone 31's central meridian at the equator: (500 km, 0)
    x, y = o.to_utm(np.array([0.0]), np.array([0.0]))
    assert x[0] == pytest.approx(500_000.0, abs=1e-3) and y[0] == pytest.approx(0.0, abs=1e-3)
    # 1 km east along the equator on the central meridian: UTM's scale there is k0 = 0.9996
    x, _ = o.to_utm(np.array([0.0]), np.array([1000.0]))
    assert x[0] - 500_000.0 == pytest.approx(999.6, abs=1e-3)


@pytest.mark.parametrize("lat, lon", [(91.0, 0.0), (0.0, float("nan")), (0.0, 181.0)])
def test_an_origin_off_the_earth_is_refused_by_name(lat, lon):
    with pytest.raises(ConfigError, match="origin"):
        GeoOrigin(lat, lon)
