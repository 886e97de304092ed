"""Paper 001's 3-D scan line from the highlight extension, one frame at a time, exact for every beam.

What one call of :func:`extract_scanline` does (paper 001 sections III-IV, DESIGN.md "seafloor_mapper"):

1. **Pose of the sonar.** Sonar position and sonar→world rotation from the vehicle pose and the mount
   (``geometry.sonar_pose``). The seafloor is taken flat and level at the navigation altitude below the
   body origin; the sonar's own altitude is that minus the world-down component of the lever arm:
   ``h_s = h - (R_world_body·l)_z``.
2. **Effective region per beam** (eq. 5-6 generalised): the steepest ray of beam ``j`` meets the seafloor
   at ``r_emin(j)``, the shallowest at ``r_emax(j)`` (``geometry.effective_region``, through its per-fan
   twin ``geometry.EffectiveRegionTable`` that keeps the fan's trigonometry). Off the centre beam and
   with roll or pitch these differ from beam to beam.
3. **S1/S2/S3** (eq. 7-8, per column): S1 the rows whose range is before ``r_emin(j)``, S2 the rows in
   ``[r_emin(j), r_emax(j)]``, S3 the rest. Rows ``< near_field_rows`` (the sonar's corrupt near field)
   belong to none of them.
4. **Brightness threshold from the frame itself**: the ``threshold_percentile`` of a systematic sample of
   S2 pixels (``threshold_samples_per_beam`` rows spread evenly over the S2 of every beam that has at
   least ``min_s2_rows`` S2 rows), times ``threshold_scale``. Only *lit* S2 pixels count: an object's
   shadow is part of S2 but not a seafloor highlight, and a large object (a 2 m reef seen from 8 m)
   shadows most of the fan's S2, which would drag a plain median down to the noise floor and let
   speckle in the water column pass as highlights. The noise level comes from the frame too: the water
   column (S1 after the near field) holds noise only, apart from a few highlights, so the
   ``noise_percentile`` of an even sample of it gives the noise RMS of Rayleigh amplitude,
   ``σ_n = a_q / √(-ln(1-q))``. S2 pixels below ``dark_noise_factor·σ_n`` are dark (shadow) and left
   out; the threshold is never below ``noise_factor·σ_n``. A noise-free frame (σ_n = 0) gives the plain
   percentile of S2, as the paper.
5. **Strongest rising edge in S1**: the range difference filter of eq. 9 (generalised to a half length
   ``L = edge_filter_rows``: ``T(i) = Σ_{k=1..L} S(i+k) - S(i-k)``; ``L = 1`` is eq. 9) and its largest
   positive value ``i*``, over the S1 rows that are at least ``min_height_m`` above the seafloor on the
   steepest ray (so the seafloor's own rise at ``r_emin`` never outbids an object's). The edge is
   accepted when the highlight behind it is as bright as S2's: the RMS amplitude of the
   ``plateau_rows`` rows after ``i*`` is at least the threshold (paper IV-A tests one pixel; a few rows
   are robust to speckle).
6. **Front end of that highlight, below one range cell.** Speckle inside a highlight makes rises as
   strong as its front, so the strongest edge is often a few rows into it. The front end is the first
   row of the run of lit rows (amplitude ``>= dark_fraction × threshold``) that holds ``i*+1``, searched
   back at most ``front_search_rows`` rows and never into the near field (a row is dark below
   ``max(dark_fraction × threshold, dark_noise_factor·σ_n)``, so water-column noise is never lit). Its
   range is the half-power point of the rise (DESIGN.md): in power ``q = S²``, the first up-crossing
   of ``P/2`` (``P`` the mean power of the ``plateau_rows`` rows after the front row) from the last dark
   row on, interpolated linearly between the two row centres. The height quantum of one row is
   ``ε_r·sin(t + s/2)`` (about 8 mm in the wave basin); this beats it (tests/unit/test_highlight.py
   measures by how much).
7. **3-D point and height**: the echo is put on the steepest ray of its beam (elevation ``e_steep(j)``)
   at the edge range ``r`` (eq. 12-16 with ``geometry.polar_to_sonar_xyz``); its height above the
   seafloor is the sonar altitude minus its drop, ``h_s - r·d_max(j) = h_s·(1 - r/r_emin(j))``
   (eq. 11 generalised: ``d_max`` is the world-down component of the steepest ray, ``h_s/r_emin``).
   Body and world coordinates follow with the full pose (eq. 17-20 in this project's conventions:
   body ``= R_body_sonar·x + l``, world ``= R_world_body·body + p``). Points lower than
   ``min_height_m`` are dropped.
7b. **A real beam** (``elevation_pattern``, the sonar's vertical pattern beyond ``±s/2``,
   ``services.common.beampattern``): a beam that does not stop at its nominal edge shows a bright
   object's top beyond it, dimmed by the pattern, so the front of an echo of main-lobe power ``P`` is
   where ``P·b(e)`` reaches the lit level, at an elevation ``e`` past ``s/2``; the point goes on that ray
   and its height is ``h_s - r·d(e)``. Without it (or ``hard``) the point stays on the steepest ray, as
   the paper. Measured on the realistic world (issue 15's note): the 0.33 m baskets read +0.10 to
   +0.20 m instead of +0.27 to +0.38 m. With a pattern the compiled twin is not used.
8. **Seafloor points** (paper IV-B: "if no peak is detected in the j-th column, m(j) is set to
   M_emin, which implies that the j-th column does not include an object higher than the seafloor";
   IV-C: the scan line has N points). Every beam without an accepted extension whose ``r_emin`` lies in
   the window past the near field gives the point where its steepest ray meets the seafloor, height 0
   (``on_seafloor`` True). Without them the map holds only objects: nothing says where the seafloor was
   seen flat, and an object has no seafloor around it to stand out of. ``seafloor_points=False``
   leaves them out.

Scale: the image must be **linear amplitude** (any gain), as the simulator writes it; the half-power
point is defined on amplitude squared. Log-compressed frames (ARIS 0-255 for 0-80 dB, dB floats) go
through :func:`linear_amplitude` (``services.common.amplitude.to_linear_amplitude``) first. The image
must be finite (the bus decoder rejects NaN/inf before a frame reaches a core).

Speed (bench/bench_mapper.py): a frame costs about a hundred numpy calls on arrays of at most a few
hundred rows by N beams, so the per-call overhead, not the arithmetic, is the cost; the code is written to
make few calls. No Python loop over beams; what depends only on the geometry (the fan's effective-region
table, its end-point rays u(a, ∓s/2), row numbers, the sample offsets of step 4) is cached per geometry
(azimuths, window, rows, vertical width); per ping ``EffectiveRegionTable.steepest_rays`` gives r_e and the
steepest rays in one division when one end of the beam is steepest on every beam (any forward-looking
sonar). The threshold samples of S2 and of the water column are one gather; from step 5 on every beam is
carried along in N-long arrays (a beam without an accepted echo is masked, not compressed out) and merged
with the seafloor points by ``np.where``; the windows of rows per beam (step 6) are gathered by one fancy
index each through a strided view of the image (a padded copy only when a window would cross the image's
first or last row). Equations 9-11 run on the image's own dtype and in the order the per-column reference
``highlight_reference.extract_scanline_reference`` uses, which tests/unit/test_highlight.py checks this
against. Nothing here imports the transport.

Optionally (``use_compiled_kernel(True)``, the mapper's ``compiled_kernel`` setting or
``FLSIGHT_MAPPER_KERNEL=numba``; needs numba: ``pip install 'flsight[fast]'``), steps 3-8 run instead
in their compiled twin, ``highlight_kernel.scanline`` (one beam at a time, about 2.4x faster per frame
in bench_mapper.py), which gives the same bits as the numpy code here
(tests/unit/test_highlight_kernel.py); frames it does not decide (a NaN in eq. 9) come back here. Off by
default: the first call in a process compiles it (10-25 s on a 2-core machine, then about 2 s from
numba's on-disk cache), which :func:`warm_up_compiled_kernel` moves to a service's start.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import FlsightError
from services.common.amplitude import to_linear_amplitude
from services.common.beampattern import ElevationPattern
from services.common.geometry import EffectiveRegionTable, SonarMount, floor_down, ray_direction

__all__ = [
    "MapperInputError",
    "MapperConfig",
    "ScanLineResult",
    "extract_scanline",
    "linear_amplitude",
    "height_quantum_m",
]

_EMPTY_B = np.zeros(0, dtype=bool)
_REASONS = ("wrong_shape", "geometry_missing", "nav_invalid", "no_seafloor_highlight")


class MapperInputError(FlsightError, ValueError):
    """A frame (or its geometry or navigation) the mapper cannot turn into a scan line.

    ``reason`` is one of ``'wrong_shape'`` (image not 2-D, columns ≠ azimuths), ``'geometry_missing'``
    (no or bad azimuths, range window, vertical width or mount), ``'nav_invalid'`` (position, rotation
    or altitude missing, not finite, not a rotation, or the sonar at or below the seafloor),
    ``'no_seafloor_highlight'`` (no beam has enough of its effective region S2 inside the window, or S2
    is dark, so the frame gives no brightness threshold). The shell counts ``reason`` and drops the
    frame; ``detail`` says what to fix.
    """

    def __init__(self, reason: str, detail: str) -> None:
        if reason not in _REASONS:
            raise ValueError(f"unknown MapperInputError reason {reason!r}")
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}")


class MapperConfig(BaseModel):
    """Settings of the per-frame scan-line extraction (paper 001 IV-A/B)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    threshold_percentile: float = Field(
        50.0,
        ge=0.0,
        le=100.0,
        description="Percentile (0-100) of the sampled S2 seafloor pixels that sets the brightness "
        "threshold an edge's highlight must reach (paper IV-A: 'the highlight pixels in S2').",
    )
    threshold_scale: float = Field(
        1.0, gt=0.0, description="Factor on that percentile (1 = as bright as the seafloor highlights)."
    )
    threshold_samples_per_beam: int = Field(
        8, ge=1, le=256, description="S2 rows sampled per beam (evenly spread) for the threshold."
    )
    min_s2_rows: int = Field(
        4,
        ge=1,
        description="A beam contributes to the threshold only with at least this many S2 rows in the "
        "window; with none such the frame is refused ('no_seafloor_highlight').",
    )
    noise_percentile: float = Field(
        25.0,
        gt=0.0,
        lt=100.0,
        description="Percentile (0-100) of an even sample of the water column (S1 rows after the near "
        "field) that gives the frame's noise level; low, so the highlights in S1 do not bias it.",
    )
    noise_factor: float = Field(
        3.0,
        ge=0.0,
        description="The threshold is at least this many noise RMS of the water column (0 = the plain "
        "S2 percentile, as paper IV-A).",
    )
    dark_noise_factor: float = Field(
        2.0,
        ge=0.0,
        description="A pixel below this many noise RMS is dark: S2 pixels that dark are shadow, not "
        "seafloor highlights, and are left out of the threshold; rows that dark end the front-end search.",
    )
    min_height_m: float = Field(
        0.05,
        ge=0.0,
        description="Lowest height above the seafloor (m) reported; edges lower than this on the "
        "steepest ray are not candidates (keeps the seafloor's own rise at r_emin out of S1).",
    )
    edge_filter_rows: int = Field(
        1,
        ge=1,
        le=8,
        description="Half length L of the range difference filter T(i) = sum_{k=1..L} S(i+k) - S(i-k) "
        "(rows); 1 is paper eq. 9's 3-row kernel [-1, 0, 1].",
    )
    plateau_rows: int = Field(
        3,
        ge=1,
        le=32,
        description="Rows after the edge whose mean power is the highlight level P: its RMS is tested "
        "against the threshold and P/2 is the half-power level of the sub-cell edge.",
    )
    dark_fraction: float = Field(
        0.25,
        gt=0.0,
        lt=0.5,
        description="A row is lit (part of a highlight) when its amplitude is at least this fraction of "
        "the threshold; the front end of a highlight is the first lit row after the last dark one.",
    )
    front_search_rows: int = Field(
        48, ge=1, le=512, description="Rows searched back from the strongest edge for the highlight's front."
    )
    seafloor_points: bool = Field(
        True,
        description="Beams without an accepted highlight extension give their seafloor point (height 0 "
        "at r_emin on the steepest ray; paper IV-B, m(j) = M_emin), so the map knows the seafloor it saw.",
    )
    near_field_rows: int | None = Field(
        None,
        ge=0,
        description="Rows from the nearest range to ignore as corrupt; None = what the caller passes "
        "(the sonar profile's near_field_corrupt_rows, paper V-C: 50 for DIDSON in the field).",
    )


@dataclass(frozen=True)
class ScanLineResult:
    """The scan line of one frame: one 3-D point per beam whose highlight extension was accepted, and
    (``MapperConfig.seafloor_points``) one seafloor point per other beam whose ``r_emin`` is in the window.

    ``beams`` (K,) int column indices (port→starboard), increasing. ``rows`` (K,) float: sub-cell row of
    the edge (0-based; row ``i``'s centre is at ``geometry.range_of_row(i)``). ``ranges_m`` (K,) slant
    range (m) of the edge. ``on_seafloor`` (K,) bool: True for a seafloor point (no extension in that
    beam: range ``r_emin``, height 0). ``points_body`` (K, 3) FRD body frame (m, from the body origin);
    ``points_ned`` (K, 3) world NED (m). ``heights_m`` (K,) above the (flat, level) seafloor (m).
    ``r_emin_m`` / ``r_emax_m`` (N,) the effective region per beam (m; ``inf`` where that ray never
    meets the seafloor). ``threshold``: brightness threshold (linear amplitude, the image's unit).
    ``sonar_altitude_m``: the sonar's height above the seafloor (m). ``near_field_rows``: rows ignored.
    """

    beams: np.ndarray
    rows: np.ndarray
    ranges_m: np.ndarray
    points_body: np.ndarray
    points_ned: np.ndarray
    heights_m: np.ndarray
    r_emin_m: np.ndarray
    r_emax_m: np.ndarray
    threshold: float
    sonar_altitude_m: float
    near_field_rows: int
    on_seafloor: np.ndarray = field(default_factory=lambda: _EMPTY_B)

    def __len__(self) -> int:
        return int(self.beams.shape[0])

    @property
    def echoes(self) -> np.ndarray:
        """Indices of the points that are highlight extensions (not seafloor points)."""
        return np.flatnonzero(~self.on_seafloor)


def height_quantum_m(range_min_m: float, range_max_m: float, n_ranges: int, steep_rad: float) -> float:
    """Height (m) of one range cell on the steepest ray: ``ε_r·sin(t + s/2)`` (``steep_rad = t + s/2``)."""
    return (range_max_m - range_min_m) / n_ranges * math.sin(steep_rad)


def linear_amplitude(
    image: np.ndarray, scale: Literal["linear", "linear_power", "log_db"], db_range: float | None = None
) -> np.ndarray:
    """The image as float32 linear amplitude for :func:`extract_scanline`.

    ``scale`` as ``schemas.sonar.SonarFrame.scale``: ``'log_db'`` (integer codes spanning ``0..db_range``
    dB, or dB floats) and ``'linear_power'`` are converted by
    ``services.common.amplitude.to_linear_amplitude``; ``'linear'`` passes through.
    """
    return np.ascontiguousarray(to_linear_amplitude(image, scale, db_range), dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Per-geometry tables
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _FanTable:
    """What depends only on the image geometry: the fan's effective-region table, row bookkeeping."""

    azimuths: np.ndarray  # (N,) rad
    region: EffectiveRegionTable
    columns: np.ndarray  # (N,) int
    row_index: np.ndarray  # (M, 1) float row numbers, for masks over a band of rows
    sample_offsets: (
        dict  # K -> (M + 1, K) int: [c, k] = ((k·c) // K)·N, the flat offset of sample k of c rows
    )
    offsets: dict  # (n, stride, start) -> (n,) int start, start + stride, start + 2·stride, …
    range_min_m: float
    range_max_m: float
    eps_r: float  # m per row
    n_rows: int


class _SampleOffsets(dict):
    """``offsets[K][c, k] = ((k·c) // K)·N``: the flat offset (rows · N) of sample ``k`` of ``K`` spread
    evenly over ``c`` rows (``c`` = 0 … M), made on first use."""

    def __init__(self, n_rows: int, n_cols: int) -> None:
        super().__init__()
        self._rows, self._cols = n_rows, n_cols

    def __missing__(self, K: int) -> np.ndarray:
        v = (np.arange(self._rows + 1)[:, None] * np.arange(K)) // K * self._cols
        v.setflags(write=False)
        self[K] = v
        return v


class _StridedOffsets(dict):
    """``offsets[n, stride, start]`` = ``arange(n) * stride + start`` (read-only), made on first use."""

    def __missing__(self, key: tuple[int, int, int]) -> np.ndarray:
        v = np.arange(key[0]) * key[1] + key[2]
        v.setflags(write=False)
        self[key] = v
        return v


_FAN_CACHE: dict[tuple, _FanTable] = {}
_FAN_CACHE_SIZE = 8


def _fan_table(azimuths_rad, n_rows: int, n_cols: int, range_min_m, range_max_m, vertical_width_rad):
    """The cached :class:`_FanTable` of this geometry (validated once, when first seen)."""
    if azimuths_rad is None:
        raise MapperInputError("geometry_missing", "no beam azimuths given")
    az = np.asarray(azimuths_rad, dtype=np.float64)
    try:
        key = (
            az.tobytes(),
            n_cols,
            n_rows,
            float(range_min_m),
            float(range_max_m),
            float(vertical_width_rad),
        )
    except (TypeError, ValueError):
        raise MapperInputError(
            "geometry_missing", "range window and vertical width must be numbers"
        ) from None
    table = _FAN_CACHE.get(key)
    if table is not None:
        return table
    if az.ndim != 1 or az.shape[0] != n_cols:
        raise MapperInputError(
            "wrong_shape", f"image has {n_cols} columns but {az.shape} azimuths were given (one per column)"
        )
    if not np.all(np.isfinite(az)) or np.any(np.abs(az) >= 0.5 * np.pi):
        raise MapperInputError("geometry_missing", "azimuths must be finite and within (-90°, 90°) (rad)")
    r0, r1, s = float(range_min_m), float(range_max_m), float(vertical_width_rad)
    if not (math.isfinite(r0) and math.isfinite(r1) and 0.0 <= r0 < r1):
        raise MapperInputError(
            "geometry_missing", f"range window must satisfy 0 <= r_min < r_max, got {r0}, {r1}"
        )
    if not (math.isfinite(s) and 0.0 < s < math.pi):
        raise MapperInputError("geometry_missing", f"vertical beam width must be in (0, π) rad, got {s}")
    az = az.copy()
    az.setflags(write=False)
    table = _FanTable(
        azimuths=az,
        region=EffectiveRegionTable(az, s),
        columns=np.arange(n_cols),
        row_index=np.arange(n_rows, dtype=np.float64)[:, None],
        sample_offsets=_SampleOffsets(n_rows, n_cols),
        offsets=_StridedOffsets(),
        range_min_m=r0,
        range_max_m=r1,
        eps_r=(r1 - r0) / n_rows,
        n_rows=n_rows,
    )
    if len(_FAN_CACHE) >= _FAN_CACHE_SIZE:
        _FAN_CACHE.pop(next(iter(_FAN_CACHE)))
    _FAN_CACHE[key] = table
    return table


def _check_pose(position_ned, R_world_body, altitude_m) -> tuple[np.ndarray, np.ndarray, float]:
    """Validated ``(position (3,), R_world_body (3, 3), altitude)`` or ``MapperInputError('nav_invalid')``."""
    if position_ned is None or R_world_body is None or altitude_m is None:
        raise MapperInputError("nav_invalid", "position, attitude and altitude are all needed")
    p = np.asarray(position_ned, dtype=np.float64)
    R = np.asarray(R_world_body, dtype=np.float64)
    if p.shape != (3,) or R.shape != (3, 3):
        raise MapperInputError(
            "nav_invalid", f"position must be (3,) and R_world_body (3, 3), got {p.shape}, {R.shape}"
        )
    try:
        h = float(altitude_m)
    except (TypeError, ValueError):
        raise MapperInputError("nav_invalid", f"altitude must be a number, got {altitude_m!r}") from None
    if not (math.isfinite(h) and h > 0.0):
        raise MapperInputError("nav_invalid", f"altitude must be finite and > 0 m, got {h}")
    x, y, z = p.tolist()
    r0, r1, r2 = R.tolist()
    # a sum of finite values is finite unless it overflows: only then is each value looked at
    if not math.isfinite(x + y + z + sum(r0) + sum(r1) + sum(r2)) and not all(
        math.isfinite(v) for v in (x, y, z, *r0, *r1, *r2)
    ):
        raise MapperInputError("nav_invalid", "position or rotation not finite")
    # orthonormal rows and det +1 (third row = first × second), in plain floats (cheaper than numpy here)
    cx = r0[1] * r1[2] - r0[2] * r1[1]
    cy = r0[2] * r1[0] - r0[0] * r1[2]
    cz = r0[0] * r1[1] - r0[1] * r1[0]
    err = max(
        abs(r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2] - 1.0),
        abs(r1[0] * r1[0] + r1[1] * r1[1] + r1[2] * r1[2] - 1.0),
        abs(r0[0] * r1[0] + r0[1] * r1[1] + r0[2] * r1[2]),
        abs(cx - r2[0]),
        abs(cy - r2[1]),
        abs(cz - r2[2]),
    )
    if not err < 1e-6:
        raise MapperInputError("nav_invalid", "R_world_body is not a rotation (orthonormal, det +1)")
    return p, R, h


_MAX_GRADIENT = 1.0  # 45°: no forward-looking sonar maps a steeper floor as a plane


def _check_gradient(floor_gradient) -> tuple[float, float]:
    try:
        g = np.asarray(floor_gradient, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MapperInputError(
            "nav_invalid", f"floor_gradient must be (g_n, g_e), got {floor_gradient!r}"
        ) from None
    if g.shape != (2,) or not np.isfinite(g).all() or float(np.abs(g).max()) > _MAX_GRADIENT:
        raise MapperInputError(
            "nav_invalid",
            f"floor_gradient must be two finite slopes within ±{_MAX_GRADIENT:g}, got {g.tolist()}",
        )
    return float(g[0]), float(g[1])


def _check_image(image) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        image = np.asarray(image)
    if image.ndim != 2 or image.shape[0] < 3 or image.shape[1] < 1:
        raise MapperInputError(
            "wrong_shape", f"image must be 2-D (ranges, beams) with >= 3 rows, got {image.shape}"
        )
    if image.dtype.kind not in "fiu":
        raise MapperInputError("wrong_shape", f"image must be numeric, got dtype {image.dtype}")
    if image.dtype.kind != "f":
        image = image.astype(np.float32)  # differences of unsigned codes would wrap
    return np.ascontiguousarray(image)


def _check_mount(mount) -> SonarMount:
    if not isinstance(mount, SonarMount):
        raise MapperInputError(
            "geometry_missing", f"mount must be a geometry.SonarMount, got {type(mount).__name__}"
        )
    return mount


_EMPTY_I = np.zeros(0, dtype=np.int64)
_EMPTY_F = np.zeros(0)
_EMPTY_3 = np.zeros((0, 3))


# --------------------------------------------------------------------------------------------
# The core
# --------------------------------------------------------------------------------------------


def extract_scanline(
    image: np.ndarray,
    azimuths_rad: np.ndarray,
    range_min_m: float,
    range_max_m: float,
    vertical_width_rad: float,
    mount: SonarMount,
    position_ned: np.ndarray,
    R_world_body: np.ndarray,
    altitude_m: float,
    config: MapperConfig | None = None,
    near_field_rows: int = 0,
    elevation_pattern: ElevationPattern | None = None,
    floor_gradient=None,
) -> ScanLineResult:
    """The 3-D scan line of one frame (see the module docstring for the method, step by step).

    ``image`` (M ranges, N beams) LINEAR amplitude, row 0 the nearest range (centre of row ``i`` at
    ``r_min + ε_r (i + 0.5)``), column 0 the port-most beam. ``azimuths_rad`` (N,) beam azimuths in the
    sonar frame (rad, positive to starboard). ``range_min_m``/``range_max_m`` the window (m).
    ``vertical_width_rad`` ``s``. ``mount`` lever arm (FRD, m) and tilt of the sonar. ``position_ned``
    (3,) body origin in world NED (m); ``R_world_body`` (3, 3) body→world; ``altitude_m`` body origin
    above the seafloor (m). ``near_field_rows``: the profile's corrupt near-field rows (overridden by
    ``config.near_field_rows``). ``elevation_pattern`` the sonar's vertical beam pattern beyond ``±s/2``
    (``services.common.beampattern``; None or ``hard``: paper 001's hard edge): each echo's point is then
    put at the elevation out to which the pattern lets it be seen (step 7b). ``floor_gradient``
    ``(g_n, g_e)``: the seafloor is the plane through the point ``altitude_m`` below the body origin with
    that slope (navigation's tracked plane, ``NavState.seafloor_gradient``), not a level one: rays meet it
    at ``h_s / q·u`` and heights are above it (``geometry.floor_down``); None: level. Raises
    :class:`MapperInputError` for frames it cannot use.
    """
    cfg = _DEFAULT_CONFIG if config is None else config
    image = _check_image(image)
    M, N = image.shape
    fan = _fan_table(azimuths_rad, M, N, range_min_m, range_max_m, vertical_width_rad)
    mount = _check_mount(mount)
    p, R_wb, h = _check_pose(position_ned, R_world_body, altitude_m)
    nf = int(near_field_rows if cfg.near_field_rows is None else cfg.near_field_rows)
    if nf < 0:
        raise MapperInputError("geometry_missing", f"near_field_rows must be >= 0, got {nf}")
    flat = image.reshape(-1)  # a view: _check_image made the image C-contiguous

    # 1. the sonar's pose (geometry.sonar_pose, written out: R_ws = R_wb·R_bs, lever arm l in FRD)
    R_bs, lever = mount.rotation, mount.lever_arm
    R_ws = R_wb @ R_bs
    h_s = h - float(R_wb[2] @ lever)  # level seafloor h below the body origin
    grad = None
    if floor_gradient is not None:
        grad = _check_gradient(floor_gradient)
        # the plane's depth under the sonar, not under the body origin: + g·(R_wb l)_{n,e}
        h_s += grad[0] * float(R_wb[0] @ lever) + grad[1] * float(R_wb[1] @ lever)
    if not h_s > 0.0:
        raise MapperInputError("nav_invalid", f"the sonar is {h_s:.3f} m above the seafloor (lever arm)")

    # 2. effective region per beam (paper eq. 5-6 generalised to every beam and any attitude):
    #    r_e = [r_emin, r_emax] (2, N), inf where that ray never meets the seafloor; u_steep (N, 3) the
    #    steepest ray of each beam (sonar frame), on which the points are put
    r_e, u_steep = fan.region.steepest_rays(h_s, R_ws, grad)
    r_emin = r_e[0]
    tails = elevation_pattern is not None and elevation_pattern.shape != "hard"
    if not tails and _kernel_enabled() and image.dtype.char in "fd":  # steps 3-8 compiled, per beam
        line = _extract_compiled(image, fan, cfg, nf, r_e, u_steep, h_s, R_bs, lever, R_wb, p)
        if line is not None:
            return line

    # 3. S1 / S2 per column (eq. 7-8); row of range r is (r - r_min)/ε_r - 0.5 (geometry.row_of_range).
    #    Beams whose steepest ray never meets the seafloor (r_emin = inf) have no S1 and no S2.
    inv_eps = 1.0 / fan.eps_r
    shift = fan.range_min_m * inv_eps + 0.5
    # seafloor (3, N): row and range of r_emin and height 0, the seafloor points of step 8; its rows_e
    # view (rows 0 and 3) holds the rows of r_emin and r_emax
    buf = np.zeros((4, N))
    rows_e, seafloor = buf[::3], buf[:3]
    np.multiply(r_e, inv_eps, out=rows_e)
    rows_e -= shift
    np.minimum(rows_e, float(M + 1), out=rows_e)  # inf -> M + 1
    row_emin = rows_e[0]
    buf[1] = r_emin
    # the two even samples of step 4, one per column: first[0] / count[0] the first row and the number of
    # rows of S2 (s2_first … min(r_emax row, M - 1)), first[1] / count[1] of the water column (nf …
    # min(s2_first, M) - 1)
    fc = np.empty((2, 2, N))
    first, count = fc[0], fc[1]
    s2_first = first[0]  # first row with r_i >= r_emin
    np.ceil(row_emin, out=s2_first)
    np.maximum(s2_first, nf, out=s2_first)
    first[1] = nf
    np.floor(rows_e[1], out=count[0])
    count[0] += 1.0
    count[1] = s2_first
    np.minimum(count, M, out=count)
    count -= first
    valid = count >= _min_counts(cfg.min_s2_rows)  # [S2 usable for the threshold, has a water column]
    all_valid = bool(np.logical_and.reduce(valid, axis=None))
    n_usable, n_water = (N, N) if all_valid else np.count_nonzero(valid, axis=1).tolist()

    # 4. brightness threshold: percentile of an even sample of each beam's S2 rows (paper IV-A), above
    #    the water column's noise; rows first + (k·count) // K, k = 0 … K-1, flat index row·N + col.
    if n_usable == 0:
        raise _no_usable_s2(cfg, h_s, fan)
    fci = fc.astype(np.intp)
    base = fci[0] * N  # (2, N) flat index of each sample's first row
    base += fan.columns
    idx = fan.sample_offsets[cfg.threshold_samples_per_beam].take(fci[1], axis=0, mode="clip")  # (2, N, K)
    idx += base[:, :, None]
    both = flat.take(idx, mode="clip")  # clip: the beams left out below may point outside the image
    sample = (both[0] if n_usable == N else both[0][valid[0]]).reshape(-1)
    noise_rms = 0.0
    if n_water:
        # Rayleigh amplitude: P(a <= a_q) = 1 - exp(-a_q²/rms²), so rms = a_q / √(-ln(1-q))
        water = (both[1] if n_water == N else both[1][valid[1]]).reshape(-1)
        q = cfg.noise_percentile / 100.0
        k = int(round(q * (water.size - 1)))
        water.partition(k)  # in place: `both` is this call's own
        noise_rms = float(water[k]) / math.sqrt(-math.log1p(-q))
    floor = cfg.noise_factor * noise_rms
    noise_dark = cfg.dark_noise_factor * noise_rms
    if noise_dark > 0.0:
        lit = sample[sample >= noise_dark]  # shadow in S2 is not a seafloor highlight
        sample = lit if lit.size else np.array([floor], dtype=sample.dtype)
    k_th = int(round(cfg.threshold_percentile / 100.0 * (sample.size - 1)))
    sample.partition(k_th)  # in place: a copy (lit) or a view of `both`
    threshold = max(float(sample[k_th]) * cfg.threshold_scale, floor)
    dark_level = max(cfg.dark_fraction * threshold, noise_dark)
    if not threshold > 0.0:
        raise MapperInputError("no_seafloor_highlight", _DARK_S2)
    line = _ScanLine(fan, cfg, nf, R_bs, lever, R_wb, p, r_e, seafloor, u_steep, threshold, h_s)

    # 5. strongest rising edge among S1 rows at least min_height_m up the steepest ray (eq. 9)
    L = cfg.edge_filter_rows
    cap = 1.0 - cfg.min_height_m / h_s  # height = h_s (1 - r / r_emin) >= min_height
    cand_end = r_emin * (cap * inv_eps)  # exclusive end row of the candidates; inf: M + 1 …
    cand_end -= shift
    np.floor(cand_end, out=cand_end)
    cand_end += 1.0
    np.minimum(cand_end, s2_first, out=cand_end)
    np.minimum(cand_end, M - L, out=cand_end)  # … then M - L: eq. 9 reads L rows beyond
    if np.maximum.reduce(s2_first) > M:
        cand_end[s2_first > M] = -1.0  # no seafloor on that beam in the window: no S1
    end_min, end_max, _, _ = cv2.minMaxLoc(cand_end)
    r0 = nf + L
    r1 = int(end_max)
    if r1 <= r0:
        return line.finish(None)
    T = image[r0 + 1 : r1 + 1] - image[r0 - 1 : r1 - 1]  # T[i - r0] = T(i), rows r0 … r1 - 1
    for k in range(2, L + 1):
        T += image[r0 + k : r1 + k] - image[r0 - k : r1 - k]
    c0 = max(int(end_min), r0)  # rows before c0 are candidates on every beam
    if c0 < r1:
        np.copyto(T[c0 - r0 :], -np.inf, where=fan.row_index[c0:r1] >= cand_end)
    # From here on every beam is carried along (N-long arrays, no compress until the end): a beam without
    # a positive peak (or without candidate rows: T = -inf, i* = r0) is dropped by the echo mask.
    i_star = T.argmax(axis=0)
    edge = T[i_star, fan.columns] > 0
    i_star += r0

    # Each beam's column is read through strided views of the image, [k, c] = row (k // N + c) of
    # column k % N, so one fancy index gathers a window of rows per beam. Rows the windows may read
    # before row 0 or after row M-1 are those rows repeated (a padded copy, only then).
    Lp, G = cfg.plateau_rows, cfg.front_search_rows
    top, bottom = max(G - r0, 0), max(r1 + Lp - (M - 1), 0)
    src = image if not (top or bottom) else np.pad(image, ((top, bottom), (0, 0)), mode="edge")
    start = i_star - (G - top)  # padded row of block column 0 (row i* - G)
    start *= N
    start += fan.columns
    W = G + Lp + 2
    block = _column_windows(src.reshape(-1), N, W)[start]  # (N, W) rows i*-G … i*+Lp+1, contiguous

    # ... accepted when the highlight behind it is as bright as S2's (RMS of plateau_rows rows after i*)
    plateau = np.square(block[:, G + 1 : G + 1 + Lp], dtype=np.float64)
    echo = np.add.reduce(plateau, axis=1) >= (Lp * threshold * threshold)
    echo &= edge

    # 6. front end of the highlight: the first lit row after the last dark one, back from i*+1; rows
    #    before the near field count as dark, and so does row i*-G (the search's end).
    dark = block[:, G::-1] < dark_level  # rows i*, i*-1, … i*-G
    dark[:, G] = True
    back = dark.argmax(axis=1)
    last = i_star - back  # the last dark row
    w_start = fan.offsets[N, W, G]  # block's flat index of row i* of each beam …
    if r0 - G < nf:
        np.maximum(last, nf - 1, out=last)
        w_start = w_start + last
        w_start -= i_star  # … of row `last`
    else:
        w_start = w_start - back
    # half-power up-crossing from the last dark row: power of rows last … last+Lp+1 (front-1 … front+Lp),
    # read out of the block (last >= i*-G), P = mean power of front+1 … front+Lp
    w = np.square(_column_windows(block.reshape(-1), 1, Lp + 2)[w_start], dtype=np.float64)
    half_p = np.add.reduce(w[:, 2:], axis=1)
    half_p *= 0.5 / Lp
    above = w >= half_p[:, None]
    up = above[:, 1:] > above[:, :-1]  # below P/2, then at or above it
    m = up.argmax(axis=1)
    at = fan.offsets[N, Lp + 2, 0] + m
    w_flat = w.reshape(-1)
    q0 = w_flat.take(at)  # power at m and m + 1
    at += 1
    q1 = w_flat.take(at)
    # rows, ranges and heights of every beam in one (3, N) array (the seafloor points are merged into it)
    out = np.empty((3, N))
    frac, ranges, heights = out
    frac.fill(1.0)
    has = np.logical_or.reduce(up, axis=1)
    half_p -= q0
    q1 -= q0
    np.divide(half_p, q1, out=frac, where=has)  # no up-crossing only when the window is lit throughout:
    # the front row then. The edge lies in the first lit row: a speckle-bright partial row must not pull
    # it before that row.
    rows = frac
    rows += m
    np.maximum(rows, 0.5, out=rows)
    rows += last

    # 7. range, height (eq. 10-11 generalised), 3-D point on the steepest ray (eq. 12-20)
    np.add(rows, 0.5, out=ranges)  # geometry.range_of_row: r_min + ε_r (row + 0.5)
    ranges *= fan.eps_r
    ranges += fan.range_min_m
    np.divide(ranges, r_emin, out=heights)  # h_s - r·d_max = h_s (1 - r / r_emin), d_max = h_s / r_emin
    np.subtract(1.0, heights, out=heights)
    heights *= h_s
    if tails and echo.any():
        _beyond_the_edge(
            src, top, echo, rows, ranges, heights, s2_first, dark_level, line, fan, cfg, elevation_pattern,
            float(vertical_width_rad), floor_down(R_ws, grad), h_s,
        )  # fmt: skip
    echo &= heights >= cfg.min_height_m
    return line.finish(echo, out)


def _beyond_the_edge(
    src, top, echo, rows, ranges, heights, s2_first, dark_level, line, fan, cfg, pattern, s, q, h_s
) -> None:
    """Step 7b, a real beam (``services.common.beampattern``). The front of each echo was found where its
    amplitude first reached the lit level ``L = dark_level``. A pattern that goes on beyond ``±s/2`` lets
    an echo of main-lobe power ``P`` reach ``L`` out to the elevation ``e`` where ``P·b(e) = L²``
    (``ElevationPattern.detection_elevation``), so the front lies on that ray of its beam, not on the
    steepest ray at ``s/2``: its height is ``h_s - r·d(e)`` (``d = q·u`` the rate at which the ray closes
    on the floor, ``q`` from ``geometry.floor_down``; on the steepest ray's side of the boresight) and its
    point moves onto that ray.

    ``P`` is the echo's brightest ``plateau_rows`` rows (their mean power) among the ``front_search_rows``
    rows from the front row on, short of the seafloor (S2). Two ways it is not the main-lobe power, left
    as they are (issue 15's note has the numbers): an object seen close, through the tail alone, is
    dimmed all along its echo (``P`` low: the height reads high); an echo whose front is the object's own
    edge inside the main lobe, not the pattern's reach, is put too steep (the height reads low, a lower
    bound that the map's converged top leaves behind).

    Writes ``heights`` and the echoes' rays (``line.u_steep``, a copy) in place."""
    M = fan.n_rows
    N = fan.columns.size
    idx = np.flatnonzero(echo)
    G, Lp = cfg.front_search_rows, cfg.plateau_rows
    first = np.floor(rows[idx]).astype(np.intp)  # the front row, in image rows (src has `top` more above)
    pad = max(int(first.max()) + top + G - src.shape[0], 0)
    img = src if not pad else np.pad(src, ((0, pad), (0, 0)), mode="edge")
    start = (first + top) * N + idx
    win = np.square(_column_windows(img.reshape(-1), N, G)[start], dtype=np.float64)  # (K, G)
    stop = np.minimum(s2_first[idx], M) - first  # rows at or past S2 (the seafloor) are not the echo's
    win *= fan.offsets[G, 1, 0] < stop[:, None]
    sums = win[:, : G - Lp + 1].copy()  # sums[:, i] = power of rows i … i+Lp-1
    for j in range(1, Lp):
        sums += win[:, j : G - Lp + 1 + j]
    peak = np.maximum.reduce(sums, axis=1)
    peak *= 1.0 / Lp
    gain = np.divide(dark_level * dark_level, peak, out=np.full(idx.size, np.nan), where=peak > 0.0)
    e = pattern.detection_elevation(gain, s)
    moved = e > 0.5 * s * (1.0 + 1e-12)
    if not moved.any():
        return
    k = idx[moved]
    e = e[moved]
    e *= np.sign(line.u_steep[k, 2]) + (line.u_steep[k, 2] == 0)  # the steepest end's side (+z is down)
    u = line.u_steep.copy()
    u[k] = ray_direction(fan.azimuths[k], e)
    heights[k] = h_s - ranges[k] * (u[k] @ q)
    line.u_steep = u


class _ScanLine:
    """Steps 7-8: the 3-D points of the accepted echoes and of the seafloor seen by the other beams."""

    __slots__ = (
        "fan",
        "cfg",
        "nf",
        "R_bs",
        "lever",
        "R_wb",
        "p",
        "r_e",
        "seafloor",
        "u_steep",
        "threshold",
        "h_s",
    )

    def __init__(self, fan, cfg, nf, R_bs, lever, R_wb, p, r_e, seafloor, u_steep, threshold, h_s):
        self.fan, self.cfg, self.nf, self.R_bs, self.lever = fan, cfg, nf, R_bs, lever
        self.R_wb, self.p = R_wb, p
        self.r_e, self.seafloor, self.u_steep = r_e, seafloor, u_steep
        self.threshold, self.h_s = threshold, h_s

    def finish(self, echo, values=None) -> ScanLineResult:
        """The scan line from every beam's echo: ``echo`` (N,) bool accepted (None: no beam has one) and
        ``values`` (3, N) their rows, ranges and heights, read where ``echo``; the other beams give their
        seafloor point (``seafloor`` (3, N): row and range of r_emin, height 0)."""
        fan, r_e, seafloor = self.fan, self.r_e, self.seafloor
        row_emin = seafloor[0]
        N = fan.columns.size
        if self.cfg.seafloor_points:
            # paper IV-B: m(j) = M_emin, the seafloor on the steepest ray, height 0, where r_emin is in the
            # window past the near field
            keep = row_emin >= self.nf
            keep &= row_emin <= fan.n_rows - 1
        else:
            keep = np.zeros(N, dtype=bool)
        if echo is None:
            on_seafloor = np.ones(N, dtype=bool)
            values = seafloor
        else:
            keep |= echo
            on_seafloor = ~echo
            np.copyto(values, seafloor, where=on_seafloor)
        n_keep = int(np.count_nonzero(keep))
        if n_keep == 0:
            return _empty(r_e, self.threshold, self.h_s, self.nf)
        if n_keep == N:
            beams, u = fan.columns.copy(), self.u_steep
        else:
            beams = keep.nonzero()[0]
            values = values.take(beams, axis=1)
            u, on_seafloor = self.u_steep[beams], on_seafloor[beams]
        rows, ranges, heights = values
        return _points(
            beams,
            rows,
            ranges,
            heights,
            on_seafloor,
            u,
            self.R_bs,
            self.lever,
            self.R_wb,
            self.p,
            r_e,
            self.threshold,
            self.h_s,
            self.nf,
        )


def _points(beams, rows, ranges, heights, on_seafloor, u, R_bs, lever, R_wb, p, r_e, threshold, h_s, nf):
    """Step 7's 3-D points on the steepest rays ``u`` (K, 3) of the kept beams, and the result."""
    xyz = ranges[:, None] * u  # sonar frame, eq. 14-16 (geometry.polar_to_sonar_xyz)
    body = xyz @ R_bs.T  # sonar → body (FRD)
    body += lever
    ned = body @ R_wb.T  # body → world NED, eq. 17 (R = Rz·Ry·Rx, ZYX)
    ned += p
    return ScanLineResult(
        beams=beams,
        rows=rows,
        ranges_m=ranges,
        points_body=body,
        points_ned=ned,
        heights_m=heights,
        r_emin_m=r_e[0],
        r_emax_m=r_e[1],
        threshold=threshold,
        sonar_altitude_m=h_s,
        near_field_rows=nf,
        on_seafloor=on_seafloor,
    )


def _no_usable_s2(cfg: MapperConfig, h_s: float, fan) -> MapperInputError:
    return MapperInputError(
        "no_seafloor_highlight",
        f"no beam has {cfg.min_s2_rows} rows of its effective region inside the window "
        f"(sonar {h_s:.2f} m above the seafloor; window {fan.range_min_m}-{fan.range_max_m} m)",
    )


_DARK_S2 = "the effective region S2 is dark (threshold 0)"


# --------------------------------------------------------------------------------------------
# The compiled twin of steps 3-8 (optional: numba, when installed)
# --------------------------------------------------------------------------------------------

_KERNEL_ENV = "FLSIGHT_MAPPER_KERNEL"
_kernel = None  # the highlight_kernel module once loaded; False: not available or switched off
_kernel_params: list = [None, None, None, None]  # fan, config, ints, reals of the last call


def use_compiled_kernel(enabled: bool | None = None) -> bool:
    """Switch the compiled twin of steps 3-8 (``highlight_kernel``, numba) on or off; ``None`` asks.

    Off unless switched on here or by ``FLSIGHT_MAPPER_KERNEL=numba``; switching on where numba is
    missing leaves it off. Both paths give the same bits (tests/unit/test_highlight_kernel.py). Returns
    whether the kernel is in use now. The first frame after switching on compiles it (see
    :func:`warm_up_compiled_kernel`).
    """
    global _kernel
    if enabled is None:
        return _kernel_enabled()
    if not enabled:
        _kernel = False
        return False
    try:
        from . import highlight_kernel
    except ImportError:
        _kernel = False
        return False
    _kernel = highlight_kernel
    return True


def warm_up_compiled_kernel(config: MapperConfig | None = None) -> float:
    """Compile the kernel now (if it is switched on) on a synthetic float32 frame, the dtype the mapper
    service passes, so the first real frame does not wait for it. Returns the seconds it took."""
    if not _kernel_enabled():
        return 0.0
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    image = rng.rayleigh(size=(512, 96)).astype(np.float32)
    azimuths = np.radians(np.linspace(-14.25, 14.25, 96))
    mount = SonarMount(tilt_rad=math.radians(25.0))
    try:
        extract_scanline(
            image, azimuths, 1.0, 11.0, math.radians(14.0), mount, np.zeros(3), np.eye(3), 3.0, config
        )
    except MapperInputError:
        pass  # what the synthetic frame holds does not matter: the call compiled the kernel
    return time.perf_counter() - t0


def _kernel_enabled() -> bool:
    if _kernel is None:
        use_compiled_kernel(os.environ.get(_KERNEL_ENV, "numpy").strip().lower() == "numba")
    return _kernel is not False


def _extract_compiled(image, fan, cfg, nf, r_e, u_steep, h_s, R_bs, lever, R_wb, p) -> ScanLineResult | None:
    """Steps 3-8 by ``highlight_kernel.scanline``; None where it leaves the frame to the numpy core."""
    params = _kernel_params
    if params[0] is not fan or params[1] is not cfg:
        q = cfg.noise_percentile / 100.0
        ints = (cfg.threshold_samples_per_beam, cfg.min_s2_rows, cfg.edge_filter_rows, cfg.plateau_rows)
        reals = (1.0 / fan.eps_r, fan.range_min_m * (1.0 / fan.eps_r) + 0.5, fan.eps_r, fan.range_min_m)
        reals += (cfg.min_height_m, q, math.sqrt(-math.log1p(-q)), cfg.noise_factor, cfg.dark_noise_factor)
        reals += (cfg.threshold_percentile / 100.0, cfg.threshold_scale, cfg.dark_fraction)
        reals += (0.5 / cfg.plateau_rows,)
        params[:] = fan, cfg, np.array(ints + (cfg.front_search_rows,)), np.array(reals)
    inv_eps = params[3][0]
    cand_scale = (1.0 - cfg.min_height_m / h_s) * inv_eps  # as step 5: cap · (1/ε_r)
    status, threshold, n, beams, values, on_seafloor = _kernel.scanline(
        image, r_e, nf, params[2], params[3], h_s, cand_scale, cfg.seafloor_points
    )
    if status != _kernel.OK:
        if status == _kernel.NO_USABLE_S2:
            raise _no_usable_s2(cfg, h_s, fan)
        if status == _kernel.DARK_S2:
            raise MapperInputError("no_seafloor_highlight", _DARK_S2)
        return None
    if n == 0:
        return _empty(r_e, threshold, h_s, nf)
    N = fan.columns.size
    if n == N:
        u = u_steep
    else:
        beams, values, on_seafloor = beams[:n], values[:, :n], on_seafloor[:n]
        u = u_steep[beams]
    rows, ranges, heights = values
    return _points(
        beams, rows, ranges, heights, on_seafloor, u, R_bs, lever, R_wb, p, r_e, threshold, h_s, nf
    )


_DEFAULT_CONFIG = MapperConfig()
_MIN_COUNTS: dict[int, np.ndarray] = {}


def _min_counts(min_s2_rows: int) -> np.ndarray:
    """``[[min_s2_rows], [1]]``: the fewest rows of S2 and of the water column a beam's sample needs."""
    v = _MIN_COUNTS.get(min_s2_rows)
    if v is None:
        v = _MIN_COUNTS[min_s2_rows] = np.array([[float(min_s2_rows)], [1.0]])
    return v


def _column_windows(flat: np.ndarray, n_cols: int, width: int) -> np.ndarray:
    """Strided view of a C-contiguous ``(rows, n_cols)`` image's ``flat``: ``[k, c] = flat[k + c·n_cols]``,
    row ``k // n_cols + c`` of column ``k % n_cols``: fancy-indexing its first axis copies ``width`` rows
    of one column per index. Only ever read (and copied out of) here, never handed on."""
    step = flat.itemsize
    return np.ndarray((flat.size - (width - 1) * n_cols, width), flat.dtype, flat, 0, (step, step * n_cols))


def _empty(r_e, threshold: float, h_s: float, nf: int) -> ScanLineResult:
    return ScanLineResult(
        beams=_EMPTY_I,
        rows=_EMPTY_F,
        ranges_m=_EMPTY_F,
        points_body=_EMPTY_3,
        points_ned=_EMPTY_3,
        heights_m=_EMPTY_F,
        r_emin_m=r_e[0],
        r_emax_m=r_e[1],
        threshold=threshold,
        sonar_altitude_m=h_s,
        near_field_rows=nf,
    )
