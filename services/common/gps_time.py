"""GPS time of the stack's UTC stamps: the one place that knows the GPS-UTC leap seconds.

Every ``stamp_ns`` in flsight is UTC in POSIX nanoseconds (``DESIGN.md`` "Conventions": time): seconds
since 1970-01-01T00:00:00Z with every UTC day 86 400 s long, i.e. leap seconds are not counted. GPS time
is a continuous atomic count from the GPS epoch, 1980-01-06T00:00:00 UTC (POSIX 315 964 800 s), and has
run ahead of UTC by one second at every leap second since then:

    GPS seconds = (POSIX seconds - 315 964 800) + (GPS - UTC)(t)

``GPS - UTC`` is TAI - UTC less the 19 s that TAI was ahead of GPS at its epoch. The table below lists
the UTC instants at which it stepped (IERS Bulletin C leap seconds, 1981-07-01 to 2017-01-01): 18 s since
2017-01-01T00:00:00Z, the last leap second (the one at the end of 2016-12-31). None has been inserted
since; the CGPM (2022, resolution 4) decided that UTC stops taking leap seconds by 2035. Should IERS
announce one, add its row here: nothing else in the stack holds this number.

LAS 1.4 "Adjusted Standard GPS Time" (global encoding bit 0 set) is GPS seconds - 1e9, which brings
today's values near 4e8 s, where a float64 resolves better than 0.1 µs.
"""

from __future__ import annotations

import datetime as dt

import numpy as np

from schemas.errors import FlsightError

__all__ = [
    "GpsTimeError",
    "GPS_EPOCH_POSIX_S",
    "LAS_STANDARD_GPS_OFFSET_S",
    "leap_seconds_gps_minus_utc",
    "gps_seconds_of_utc_ns",
    "las_standard_gps_time",
]

GPS_EPOCH_POSIX_S = 315_964_800  # 1980-01-06T00:00:00Z in POSIX seconds (3657 days after 1970-01-01)
LAS_STANDARD_GPS_OFFSET_S = 1.0e9  # LAS 1.4: Adjusted Standard GPS Time = GPS seconds - 1e9


class GpsTimeError(FlsightError, ValueError):
    """A stamp has no GPS time (before the GPS epoch, or not a finite integer of nanoseconds)."""


def _posix_s(year: int, month: int, day: int) -> int:
    return int(dt.datetime(year, month, day, tzinfo=dt.timezone.utc).timestamp())


# (UTC instant from which the offset holds, GPS - UTC in seconds from then on)
_LEAPS = (
    (1981, 7, 1, 1), (1982, 7, 1, 2), (1983, 7, 1, 3), (1985, 7, 1, 4), (1988, 1, 1, 5),
    (1990, 1, 1, 6), (1991, 1, 1, 7), (1992, 7, 1, 8), (1993, 7, 1, 9), (1994, 7, 1, 10),
    (1996, 1, 1, 11), (1997, 7, 1, 12), (1999, 1, 1, 13), (2006, 1, 1, 14), (2009, 1, 1, 15),
    (2012, 7, 1, 16), (2015, 7, 1, 17), (2017, 1, 1, 18),
)  # fmt: skip
_LEAP_STARTS_POSIX_S = np.array([_posix_s(y, m, d) for y, m, d, _ in _LEAPS], dtype=np.int64)
_LEAP_OFFSETS_S = np.array([0] + [s for *_, s in _LEAPS], dtype=np.int64)


def leap_seconds_gps_minus_utc(stamps_ns) -> np.ndarray:
    """GPS - UTC (whole seconds, int64) at each UTC POSIX-ns stamp (module docstring's table)."""
    posix_s = np.floor_divide(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
    return _LEAP_OFFSETS_S[np.searchsorted(_LEAP_STARTS_POSIX_S, posix_s, side="right")]


def _gps_whole_and_ns(stamps_ns) -> tuple[np.ndarray, np.ndarray]:
    """Whole GPS seconds and the nanoseconds beyond them (both int64, exact)."""
    raw = np.asarray(stamps_ns)
    if raw.size and not np.issubdtype(raw.dtype, np.integer):
        raise GpsTimeError(f"stamps must be integer UTC nanoseconds, got dtype {raw.dtype}")
    ns = raw.astype(np.int64)
    epoch_ns = GPS_EPOCH_POSIX_S * 1_000_000_000
    if ns.size and ns.min() < epoch_ns:
        raise GpsTimeError(
            f"stamp {int(ns.min())} ns is before the GPS epoch 1980-01-06T00:00:00Z ({epoch_ns} ns): "
            "not a UTC POSIX-ns stamp?"
        )
    whole, frac = np.divmod(ns - epoch_ns, 1_000_000_000)
    return whole + leap_seconds_gps_minus_utc(ns), frac


def gps_seconds_of_utc_ns(stamps_ns) -> np.ndarray:
    """Seconds since the GPS epoch (float64) of UTC POSIX-ns stamps. Raises :class:`GpsTimeError` for a
    stamp before 1980-01-06T00:00:00Z or one that is not an integer number of nanoseconds."""
    whole, frac = _gps_whole_and_ns(stamps_ns)
    return whole.astype(np.float64) + frac * 1e-9


def las_standard_gps_time(stamps_ns) -> np.ndarray:
    """LAS 1.4 Adjusted Standard GPS Time (s, float64) of UTC POSIX-ns stamps: GPS seconds - 1e9
    (the 1e9 taken off in whole seconds, before the float, so the sub-second part keeps its digits)."""
    whole, frac = _gps_whole_and_ns(stamps_ns)
    return (whole - int(LAS_STANDARD_GPS_OFFSET_S)).astype(np.float64) + frac * 1e-9
