"""Where the map frame lies on the Earth: the one module that turns local NED metres into WGS 84 and UTM.

The stack works in a local world frame (NED metres, ``DESIGN.md`` "Conventions") whose (0, 0) is a
geodetic *origin*: the first position fix navigation accepted, or one a deploy file declares. Every
product that leaves the vehicle (the LAS's CRS, the GeoTIFF's transform, the triggers' lat/lon, the PNG's
graticule) goes through :class:`GeoOrigin`, so that all of them place a point at the same spot.

The local frame is the azimuthal equidistant projection centred on the origin (PROJ ``aeqd`` on the
WGS 84 ellipsoid): north and east are the true north and east at the origin, and a point's distance
and azimuth from the origin are exact. Over a dive's few kilometres it differs from the tangent plane by
less than a millimetre per kilometre (the sphere's 1 - cos(d/R) drop does not enter: depth is from the
pressure sensor, not from this frame). Grid north in UTM differs from true north by the meridian
convergence, which :meth:`GeoOrigin.to_utm` takes into account (PROJ does it, point by point).

pyproj (PROJ) does the geodesy: hand-rolled ellipsoid series are a second thing to keep right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pyproj import CRS, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info

from schemas.errors import ConfigError

__all__ = ["GeoOrigin", "utm_crs_of"]

_WGS84 = CRS.from_epsg(4326)


def utm_crs_of(lat_deg: float, lon_deg: float) -> CRS:
    """The WGS 84 UTM zone (EPSG 326xx north, 327xx south) whose area holds the point."""
    infos = query_utm_crs_info(
        datum_name="WGS 84",
        area_of_interest=AreaOfInterest(lon_deg, lat_deg, lon_deg, lat_deg),
    )
    # the PROJ database lists the zone proper (e.g. "WGS 84 / UTM zone 29N"); other datums' are filtered
    zones = [i for i in infos if i.name.startswith("WGS 84 / UTM zone")]
    if not zones:
        raise ConfigError(f"no WGS 84 UTM zone holds ({lat_deg}, {lon_deg}) (UTM covers 80°S to 84°N)")
    return CRS.from_epsg(int(zones[0].code))


@dataclass(frozen=True)
class GeoOrigin:
    """The geodetic position of the local frame's (0, 0): latitude and longitude (deg, WGS 84)."""

    lat_deg: float
    lon_deg: float

    def __post_init__(self) -> None:
        for name, v, lim in (("lat_deg", self.lat_deg, 90.0), ("lon_deg", self.lon_deg, 180.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and -lim <= v <= lim):
                raise ConfigError(f"origin {name} {v!r} is not a finite angle in [-{lim}, {lim}] deg")

    @cached_property
    def local_crs(self) -> CRS:
        return CRS.from_proj4(
            f"+proj=aeqd +lat_0={self.lat_deg!r} +lon_0={self.lon_deg!r} +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs"
        )

    @cached_property
    def utm_crs(self) -> CRS:
        return utm_crs_of(self.lat_deg, self.lon_deg)

    @cached_property
    def _to_geo(self) -> Transformer:  # local (east, north) -> (lon, lat)
        return Transformer.from_crs(self.local_crs, _WGS84, always_xy=True)

    @cached_property
    def _from_geo(self) -> Transformer:
        return Transformer.from_crs(_WGS84, self.local_crs, always_xy=True)

    @cached_property
    def _to_utm(self) -> Transformer:
        return Transformer.from_crs(self.local_crs, self.utm_crs, always_xy=True)

    def to_geodetic(self, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
        """Local north, east (m) -> latitude, longitude (deg)."""
        lon, lat = self._to_geo.transform(np.asarray(east_m, float), np.asarray(north_m, float))
        return np.asarray(lat), np.asarray(lon)

    def to_local(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """Latitude, longitude (deg) -> local north, east (m)."""
        east, north = self._from_geo.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(north), np.asarray(east)

    def to_utm(self, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
        """Local north, east (m) -> UTM easting, northing (m) in :attr:`utm_crs`."""
        x, y = self._to_utm.transform(np.asarray(east_m, float), np.asarray(north_m, float))
        return np.asarray(x), np.asarray(y)

    def as_dict(self) -> dict[str, float]:
        return {"lat_deg": float(self.lat_deg), "lon_deg": float(self.lon_deg)}
