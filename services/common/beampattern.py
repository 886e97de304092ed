"""The two-way vertical (elevation) beam pattern of a forward-looking sonar, and where a bright echo is
still seen beyond the nominal beam edge.

One runtime form, used by the simulator (its rays' weights, ``sim/imaging.py``) and by the seafloor mapper
(the elevation at which an echo's front was detected).

The pattern ``b(e)`` is the two-way intensity gain (1 on the boresight) at elevation ``e`` re the
boresight, for a fan of nominal vertical width ``s``; ``x = 2e/s``:

* ``|x| ≤ 1``: the Gaussian main lobe ``10^(edge_db/10 · x²)``: ``edge_db`` (two-way) at ``±s/2``, the
  width a data sheet quotes (-6 dB two-way is -3 dB one-way);
* beyond, by ``shape``: ``gaussian`` (an acoustic lens: the roll-off goes on) or ``sinc`` (a uniformly
  weighted line aperture, two-way ``sinc⁴(u0·x)`` with ``u0`` chosen so that it is ``edge_db`` at
  ``x = 1``: first null at ``x = π/u0``, the first side lobe at -26.5 dB when ``edge_db`` is -6), or
  ``hard`` (nothing: the hard-edged beam of paper 001); both floored at ``pedestal_db`` (lens flare and
  scatter inside a lens, the filled nulls of a real array) where one is given.

Why the mapper needs it (paper 001 with a real beam). The paper puts an echo's front on the beam's
steepest ray, ``s/2`` below the boresight: exact for a hard edge. A real pattern goes on beyond ``s/2``,
so an object's top is still seen there, dimmer by ``b(e)``; the mapper's front is the first row whose
amplitude reaches its lit level ``L``, so an echo whose main-lobe amplitude is ``A`` is found out to the
elevation where ``A·√b(e) = L``: :meth:`ElevationPattern.detection_elevation` with ``b = (L/A)²``. A
basket ten times brighter than the lit level is seen to ``b = -20 dB``, 1.8·s/2 for a -6 dB Gaussian:
read on the nominal edge, a 0.33 m basket seen from 4 m maps about 0.2 m high. The elevation is that of
the main lobe's own run outward from ``s/2`` (a sinc's side lobe beyond the first null is a separate
highlight, which the front search never crosses: a null is dark).
"""

from __future__ import annotations

import math
from functools import cached_property, lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["ElevationPattern", "KNOWN_PATTERNS", "model_key", "pattern", "pattern_for_device"]

#: Elevations sampled per nominal half width in :meth:`ElevationPattern.detection_elevation`'s table
_TABLE_PER_HALF_WIDTH = 2000


@lru_cache(maxsize=64)
def _sinc4_scale(edge_db: float) -> float:
    """``u0`` with ``sinc⁴(u0) = 10^(edge_db/10)`` on the main lobe (``0 < u0 < π``), by bisection."""
    target = 10.0 ** (edge_db / 40.0)  # sinc(u0): the fourth root of the two-way gain
    lo, hi = 1e-9, math.pi
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if math.sin(mid) / mid > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class ElevationPattern(BaseModel):
    """A sonar's two-way vertical beam pattern beyond the Gaussian main lobe (module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    shape: Literal["gaussian", "sinc", "hard"] = Field(
        "gaussian",
        description="Beyond +-s/2: 'gaussian' (a lens: the main lobe's roll-off goes on), 'sinc' (a "
        "uniform line aperture, two-way sinc^4) or 'hard' (nothing: paper 001's hard-edged beam).",
    )
    edge_db: float = Field(
        -6.0, ge=-40.0, le=0.0, description="Two-way gain at +-s/2 (dB): where the nominal width is quoted."
    )
    pedestal_db: float | None = Field(
        None,
        ge=-80.0,
        le=0.0,
        description="Floor of the pattern beyond +-s/2 (dB; None: none), lens flare or filled nulls.",
    )
    support_half_widths: float = Field(
        4.0,
        ge=1.0,
        le=10.0,
        description="Where the pattern is taken to end, in half widths s/2: nothing is seen beyond "
        "+-support*s/2 (it caps the elevation of an echo brighter than the pedestal can dim).",
    )

    def gain(self, elevation_rad, vertical_width_rad: float) -> np.ndarray:
        """Two-way intensity gain ``b(e)`` (1 on the boresight) at elevations (rad, re the boresight)."""
        x = 2.0 * np.asarray(elevation_rad, float) / vertical_width_rad
        gauss = 10.0 ** (self.edge_db / 10.0 * x**2)
        if self.shape == "hard":
            return np.where(np.abs(x) <= 1.0, gauss, 0.0)
        if self.shape == "sinc":
            u = _sinc4_scale(self.edge_db) * np.abs(x)
            with np.errstate(invalid="ignore", divide="ignore"):
                tail = np.where(u > 0, np.sin(u) / np.where(u > 0, u, 1.0), 1.0) ** 4
        else:
            tail = gauss
        if self.pedestal_db is not None:
            tail = np.maximum(tail, 10.0 ** (self.pedestal_db / 10.0))
        return np.where(np.abs(x) <= 1.0, gauss, tail)

    def detection_elevation(self, gain, vertical_width_rad: float) -> np.ndarray:
        """The largest ``|e| ≥ s/2`` (rad) out to which the pattern stays at or above ``gain`` without a
        break from ``s/2`` on (the main lobe's run; ``s/2`` where ``b(s/2) < gain`` or the shape is
        ``hard``; at most ``support_half_widths·s/2``), linear in ``x`` between table points
        (``1/_TABLE_PER_HALF_WIDTH`` of a half width apart). ``gain`` broadcasts; NaN gives NaN."""
        half = 0.5 * vertical_width_rad
        if self.shape == "hard":
            return np.full(np.shape(gain), half)
        # the pattern's running minimum outward is non-increasing in x: reversed, it is the abscissa of an
        # interpolation whose ends clamp to x = 1 (brighter than b(s/2) needs) and to the support
        x_rev, run_min_rev = self._run_min
        return half * np.interp(gain, run_min_rev, x_rev)

    @cached_property
    def _run_min(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, running minimum of b outward)`` over ``x = support_half_widths … 1`` (descending x, so
        the gains ascend), made once."""
        n = int(round((self.support_half_widths - 1.0) * _TABLE_PER_HALF_WIDTH)) + 1
        x = np.linspace(1.0, self.support_half_widths, max(n, 2))
        run_min = np.minimum.accumulate(self.gain(x, 2.0))  # s = 2: e = x
        x, run_min = x[::-1].copy(), run_min[::-1].copy()
        x.setflags(write=False)
        run_min.setflags(write=False)
        return x, run_min


#: The patterns of the sonars the stack knows, from their makers' data: the nominal vertical width is
#: quoted at -3 dB one-way (-6 dB two-way). DIDSON and ARIS form their beams with acoustic lenses: a
#: Gaussian roll-off with lens flare about 30 dB down. Oculus and Reson 8101 are arrays: uniformly
#: weighted in elevation (sinc), nulls filled about 45 dB down by element errors. The simulator's
#: profiles of these sonars use the same patterns (tests/unit/test_beampattern.py checks they agree).
KNOWN_PATTERNS: dict[str, ElevationPattern] = {
    "didson": ElevationPattern(shape="gaussian", edge_db=-6.0, pedestal_db=-30.0),
    "aris3000": ElevationPattern(shape="gaussian", edge_db=-6.0, pedestal_db=-30.0),
    "oculus-m1200d": ElevationPattern(shape="sinc", edge_db=-6.0, pedestal_db=-45.0),
    "reson8101": ElevationPattern(shape="sinc", edge_db=-6.0, pedestal_db=-45.0),
}


@lru_cache(maxsize=64)
def pattern(shape: str, edge_db: float, pedestal_db: float | None) -> ElevationPattern:
    """The (shared, immutable) :class:`ElevationPattern` of these values."""
    return ElevationPattern(shape=shape, edge_db=edge_db, pedestal_db=pedestal_db)


def model_key(device: str) -> str:
    """A sonar model's name as the pattern tables know it: lower case, letters and digits only, so that a
    reader's "ARIS 3000" (its SDK's name) and a profile's "aris3000" are one model."""
    return "".join(ch for ch in device.lower() if ch.isalnum())


def pattern_for_device(device: str, patterns: dict[str, ElevationPattern] | None = None):
    """The pattern of sonar model ``device`` from ``patterns`` (default :data:`KNOWN_PATTERNS`), or None:
    the entry of that exact name, else the one whose :func:`model_key` is the device's."""
    table = KNOWN_PATTERNS if patterns is None else patterns
    if device in table:
        return table[device]
    want = model_key(device)
    return next((p for name, p in table.items() if model_key(name) == want), None)
