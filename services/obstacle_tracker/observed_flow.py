"""Observed optical flow of detections by patch correlation between successive pings (paper 000, 4.2).

Paper 000 measures how a detected echo moved between two pings "based on the correlation of small
images that surround the detected object echo on two successive pings" (its Fig. 2) and compares that
observed motion with the theoretical flow of the process model (its Fig. 3 for the moored mine, Fig. 4
for the shipwreck). This module does the measurement and the comparison:

* :func:`observed_flow`: for each detection of the previous ping, the patch of ``patch_px`` samples
  centred on it is correlated (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``: zero-mean normalised
  cross-correlation, so gain and offset changes between pings do not matter) over a window of
  ``±search_px`` samples of the new ping; the integer peak is refined below one sample by a quadratic
  fit to its 3×3 neighbourhood of the correlation surface (parabolic, or Gaussian: through the log);
  the match is rejected when it cannot be trusted (see :class:`MatchStatus`).
* :func:`fan_displacement_m`: a polar displacement as a displacement in the fan plane (paper 000 eq. 3),
  in metres; use it on :func:`services.obstacle_tracker.flow.predict_polar`'s output to get the
  theoretical flow in the same units.
* :func:`compare_flows`: both flows and their difference per detection, in fan pixels (paper Fig. 3-4).

Which image. The correlation runs on the **polar** image ``(M ranges, N beams)``, not on the fan image:

1. the polar samples are the sonar's own measurements, one per range cell and beam; the fan image is an
   interpolation of them that, at the range-cell scale, spreads one 1.5° beam over tens of pixels at
   long range (invented texture that correlates with itself) and is ~100× larger (Reson 8101: 2000 × 40
   polar samples against ~2000 × 2000 fan pixels at 5 cm), so cutting patches there costs a render;
2. over one ping a still target moves by less than a metre: in the polar image that is a shift in range
   and azimuth, the echo keeps its shape, and the shift reads directly as ``(Δd, Δδ)``, the state the
   tracker filters (paper eq. 14);
3. the detections (``detection.py``) come in polar coordinates.

The result is also given in the fan plane (eq. 3) so that it can be drawn and compared as the paper does.
A polar sample shift ``(Δrow, Δcol)`` is ``Δd = Δrow · ε_r`` and ``Δδ = δ(col + Δcol) - δ(col)`` with
the fan geometry's azimuth of a fractional column (beams need not be uniform).

Accuracy (tests/unit/test_observed_flow.py). A known sub-sample shift of a smooth texture is recovered
within 0.1 sample (0.07 at worst measured). On the simulated moored-mine pass (Reson 8101, 2 m/s, 5 Hz)
the mine's echo moves ~8 fan px of 5 cm per ping and the observed flow differs from the theoretical
one by a median 0.7 px (90 % within 1.5 px); the range part is within a median 0.35 range cell. The
echo fills one 1.5° beam, so its azimuth is measured to a beam at best: when it crosses from one beam
to the next the match jumps by up to a column (one accepted outlier of ~1 m across at 50 m).

Sample scale. NCC is invariant to gain and offset, not to log compression; any scale works, and linear
amplitude (what the detector needs too) lets a hard target's echo dominate the fresh speckle around it.

No transport is imported here.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.errors import FlsightError
from services.common.fan import FanGeometry
from services.common.geometry import range_of_row, range_resolution

__all__ = [
    "ObservedFlowInputError",
    "CorrelationConfig",
    "MatchStatus",
    "ObservedFlow",
    "FlowComparison",
    "observed_flow",
    "fan_displacement_m",
    "compare_flows",
    "subpixel_peak_offset",
]


class ObservedFlowInputError(FlsightError, ValueError):
    """The images, detections, patch or search sizes cannot be used; the message names what is wrong.

    Fix the caller: two 2-D finite images of one shape matching the fan geometry (rows = ranges,
    columns = beams), odd positive patch sizes, non-negative search sizes, flows of shape ``(K, 2)``.
    """


class CorrelationConfig(BaseModel):
    """Acceptance thresholds of the patch correlation (the patch and search sizes are arguments)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_peak: float = Field(
        0.5,
        ge=-1.0,
        le=1.0,
        description="Smallest normalised correlation peak accepted (TM_CCOEFF_NORMED, -1..1). Fresh "
        "speckle on the simulated Reson 8101 seafloor peaked at 0.31 at most (160 patches of 41 x 5, search "
        "+-16 x +-2); the moored mine's echo at 0.5-0.96.",
    )
    max_second_ratio: float = Field(
        0.8,
        gt=0.0,
        le=1.0,
        description="A match is ambiguous when another local maximum of the correlation surface, at least "
        "`exclusion_px` samples from the best one, reaches this fraction of the best peak.",
    )
    exclusion_px: int = Field(
        2,
        ge=1,
        description="Chebyshev radius (samples) around the best peak inside which other maxima are the "
        "same peak (its noisy shoulder), not a rival.",
    )
    subpixel: Literal["parabolic", "gaussian"] = Field(
        "parabolic",
        description="Sub-sample refinement of the peak: 'parabolic' (a quadratic through the 3 x 3 "
        "correlation values around it) or 'gaussian' (the same through their logarithm, where all are "
        "positive; otherwise parabolic).",
    )


class MatchStatus(str, enum.Enum):
    """Why a match was accepted or rejected (``ObservedFlow.status``); a str whose ``str()`` is its value."""

    def __str__(self) -> str:  # as enum.StrEnum's (Python 3.11), here on 3.10 too
        return str(self.value)

    OK = "ok"
    OUTSIDE_IMAGE = "outside_image"  # the patch around the detection does not fit in the previous image
    FLAT_TEMPLATE = "flat_template"  # the patch has no contrast (constant samples): nothing to correlate
    LOW_PEAK = "low_peak"  # best correlation below CorrelationConfig.min_peak
    AMBIGUOUS = "ambiguous"  # a rival peak reaches max_second_ratio of the best
    SEARCH_BORDER = "search_border"  # best peak on the edge of the search window: the true one may be beyond
    FLAT_PEAK = "flat_peak"  # no curvature at the peak on a searched axis: sub-sample position undefined


@dataclass(frozen=True)
class ObservedFlow:
    """The observed motion of one detection of the previous ping to the current ping.

    ``index``: position of the detection in ``detections_prev``. ``row``, ``col``: its fractional polar
    position in the previous ping (sample centres on integers; row ↔ range, col ↔ beam);
    ``range_m`` (m) and ``azimuth_rad`` (rad, positive to starboard): the same in sonar coordinates.
    ``shift_px``: ``(Δrow, Δcol)``, the sub-sample displacement of the patch on the polar image, samples.
    ``d_range_m`` (m) and ``d_azimuth_rad`` (rad): that displacement in sonar coordinates.
    ``fan_m``: ``(Δu, Δv) · Δd``, the displacement in the fan plane along the fan image's axes (u to
    starboard, v down the screen, i.e. toward the sonar), m (:func:`fan_displacement_m`).
    ``peak``: the best normalised correlation (-1..1). ``second_peak``: the best rival local maximum
    (NaN when there is none). ``sharpness``: ``(κ_row, κ_col)``, minus the second difference of the
    correlation at the integer peak along each axis, 1/sample² (larger = sharper; 0 on an axis that was
    not searched). ``status``: :class:`MatchStatus`; ``accepted`` is ``status is OK``. Where the match is
    rejected before a peak exists (``OUTSIDE_IMAGE``, ``FLAT_TEMPLATE``) the displacements are NaN; a
    rejected match with a peak keeps its (untrusted) displacement for display.
    """

    index: int
    row: float
    col: float
    range_m: float
    azimuth_rad: float
    shift_px: tuple[float, float]
    d_range_m: float
    d_azimuth_rad: float
    fan_m: tuple[float, float]
    peak: float
    second_peak: float
    sharpness: tuple[float, float]
    status: MatchStatus

    @property
    def accepted(self) -> bool:
        return self.status is MatchStatus.OK


@dataclass(frozen=True)
class FlowComparison:
    """Theoretical against observed flow per detection, in fan-image pixels (paper 000 Fig. 3-4).

    ``theoretical_px``, ``observed_px``: ``(K, 2)`` displacements ``(Δu, Δv)`` on the fan image, px.
    ``difference_px``: ``observed - theoretical``, ``(K, 2)``, px; ``difference_norm_px``: its length,
    ``(K,)``, px. Rows with a NaN flow (a rejected match) are NaN.
    """

    theoretical_px: np.ndarray
    observed_px: np.ndarray
    difference_px: np.ndarray
    difference_norm_px: np.ndarray


def _pair(value, name: str) -> tuple[int, int]:
    """``(rows, cols)`` from one int (both axes) or two ints."""
    pair = (value, value) if np.ndim(value) == 0 else tuple(value)
    if len(pair) != 2 or not all(float(v).is_integer() for v in pair):
        raise ObservedFlowInputError(f"{name} must be one int or two ints (rows, cols), got {value!r}")
    return int(pair[0]), int(pair[1])


def subpixel_peak_offset(minus: float, centre: float, plus: float, method: str = "parabolic") -> float:
    """Sub-sample offset (in ``(-0.5, 0.5)`` samples) of a peak from 3 samples around its integer maximum.

    Parabolic: the vertex of the parabola through ``(-1, minus), (0, centre), (1, plus)``,
    ``δ = (minus - plus) / (2 (minus - 2 centre + plus))``. Gaussian: the same through the logarithms
    (exact for a Gaussian-shaped peak), used only where all three are positive. 0 where the curvature
    is not negative (a flat top).
    """
    if method == "gaussian" and minus > 0.0 and centre > 0.0 and plus > 0.0:
        minus, centre, plus = math.log(minus), math.log(centre), math.log(plus)
    denominator = minus - 2.0 * centre + plus
    if not denominator < 0.0:
        return 0.0
    return float(np.clip(0.5 * (minus - plus) / denominator, -0.5, 0.5))


def _refine_peak(
    surface: np.ndarray, i0: int, j0: int, searched: tuple[bool, bool], method: str
) -> tuple[tuple[float, float], tuple[float, float], bool]:
    """Sub-sample peak of a correlation surface around its interior integer maximum ``(i0, j0)``.

    Both axes searched: the vertex of the quadratic through the 3×3 neighbourhood (central differences,
    gradient ``g`` and Hessian ``H`` with its cross term), ``δ = -H⁻¹ g``. Fitting the cross term matters:
    a texture that is not isotropic tilts the peak, and separate 1-D fits along the axes are then biased
    (about 0.2 px against 0.05 px on the unit test's smooth textures). Falls back to 1-D fits
    (:func:`subpixel_peak_offset`) when ``H`` is not negative definite or the vertex lies more than one
    sample away. One axis searched: the 1-D fit on it. ``method='gaussian'`` fits the logarithm where
    all nine values are positive. Returns ``(offsets, sharpness, flat)``: offsets (rows, cols) in
    samples, sharpness ``-diag(H)`` (1/sample², 0 on an axis not searched), and whether the peak has no
    curvature on a searched axis.
    """
    # an axis not searched has length 1: repeat it (zero slope, zero curvature)
    rows = slice(i0 - 1, i0 + 2) if searched[0] else slice(i0, i0 + 1)
    cols = slice(j0 - 1, j0 + 2) if searched[1] else slice(j0, j0 + 1)
    f = surface[rows, cols].astype(np.float64)
    if f.shape != (3, 3):
        f = np.broadcast_to(f, (3, 3))
    if method == "gaussian" and f.min() > 0.0:
        f = np.log(f)
    f = f.tolist()  # plain floats: 9 values, faster than numpy scalars
    h_rr = f[2][1] - 2.0 * f[1][1] + f[0][1]
    h_cc = f[1][2] - 2.0 * f[1][1] + f[1][0]
    sharp = (float(-h_rr) if searched[0] else 0.0, float(-h_cc) if searched[1] else 0.0)
    flat = any(on and not k > 0.0 for on, k in zip(searched, sharp, strict=True))
    if searched[0] and searched[1]:
        h_rc = 0.25 * (f[2][2] - f[2][0] - f[0][2] + f[0][0])
        det = h_rr * h_cc - h_rc * h_rc
        if h_rr < 0.0 and det > 0.0:
            g_r, g_c = 0.5 * (f[2][1] - f[0][1]), 0.5 * (f[1][2] - f[1][0])
            d_r = -(h_cc * g_r - h_rc * g_c) / det  # δ = -H⁻¹ g
            d_c = -(h_rr * g_c - h_rc * g_r) / det
            if abs(d_r) <= 1.0 and abs(d_c) <= 1.0:
                return (float(d_r), float(d_c)), sharp, flat
    d_r = subpixel_peak_offset(f[0][1], f[1][1], f[2][1]) if searched[0] else 0.0
    d_c = subpixel_peak_offset(f[1][0], f[1][1], f[1][2]) if searched[1] else 0.0
    return (d_r, d_c), sharp, flat


def _detection_positions(detections_prev) -> np.ndarray:
    """``(K, 2)`` fractional (row, col) from Detection-like objects or a ``(K, 2)`` array."""
    if isinstance(detections_prev, np.ndarray):
        pos = np.asarray(detections_prev, float).reshape(-1, 2) if detections_prev.size else np.empty((0, 2))
        if detections_prev.size and detections_prev.shape[-1] != 2:
            raise ObservedFlowInputError(
                f"detection array must be (K, 2) (row, col), got {detections_prev.shape}"
            )
    else:
        try:
            pos = np.array([(float(d.row), float(d.col)) for d in detections_prev], float).reshape(-1, 2)
        except AttributeError as exc:
            raise ObservedFlowInputError(
                "detections_prev must be Detection-like objects (with .row and .col) or a (K, 2) array"
            ) from exc
    if not np.all(np.isfinite(pos)):
        raise ObservedFlowInputError("detection positions must be finite")
    return pos


def _check_images(prev_image, image, fan: FanGeometry) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(prev_image)
    b = np.asarray(image)
    expected = (fan.n_ranges, fan.n_beams)
    if a.ndim != 2 or a.shape != expected or b.shape != expected:
        raise ObservedFlowInputError(
            f"images have shapes {a.shape} and {b.shape}; the fan geometry expects {expected} (ranges, beams)"
        )
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ObservedFlowInputError("images hold a non-finite sample")
    return a, b


def _rival_peak(surface: np.ndarray, i0: int, j0: int, exclusion: int) -> float:
    """Highest local maximum (3×3) of ``surface`` at Chebyshev distance > ``exclusion`` from (i0, j0)."""
    local_max = surface >= cv2.dilate(surface, _KERNEL_3X3)
    local_max[max(i0 - exclusion, 0) : i0 + exclusion + 1, max(j0 - exclusion, 0) : j0 + exclusion + 1] = (
        False
    )
    return float(surface[local_max].max()) if local_max.any() else float("nan")


_KERNEL_3X3 = np.ones((3, 3), np.uint8)


def fan_displacement_m(fan: FanGeometry, range0_m, azimuth0_rad, range1_m, azimuth1_rad) -> np.ndarray:
    """Displacement in the fan plane (m) from ``(d0, δ0)`` to ``(d1, δ1)``, shape ``S + (2,)``.

    Paper 000 eq. 3: ``(u, v) = g(d, δ)``; the result is ``(u1 - u0, v1 - v0) · Δd``, i.e. along the fan
    image's u (starboard) and v (down the screen, toward the sonar) axes, metres, independent of the
    fan's pixel scale: ``(d1 sin δ1 - d0 sin δ0, -(d1 cos δ1 - d0 cos δ0))``. Divide by any fan's
    ``scale_m_per_px`` for pixels. Inputs broadcast (m, rad).
    """
    u0, v0 = fan.to_pixel(range0_m, azimuth0_rad)
    u1, v1 = fan.to_pixel(range1_m, azimuth1_rad)
    return np.stack([u1 - u0, v1 - v0], axis=-1) * fan.scale_m_per_px


def observed_flow(
    prev_image: np.ndarray,
    image: np.ndarray,
    detections_prev,
    fan: FanGeometry,
    patch_px: int | Sequence[int] = (41, 5),
    search_px: int | Sequence[int] = (16, 2),
    config: CorrelationConfig | None = None,
) -> list[ObservedFlow]:
    """Observed motion of each detection of the previous ping, by patch correlation (paper 000, 4.2).

    ``prev_image``, ``image``: the previous and the current polar frames ``(M ranges, N beams)``, any
    sample scale (linear amplitude recommended), same shape. ``detections_prev``: the previous ping's
    detections (:class:`services.obstacle_tracker.detection.Detection`, or anything with fractional
    ``.row``/``.col``), or a ``(K, 2)`` array of (row, col). ``fan``: the frame geometry (beam azimuths,
    range window, ``n_ranges``) as a :class:`FanGeometry`, which also gives the fan plane of eq. 3.
    ``patch_px``: (rows, cols) of the correlated patch, odd, centred on the detection's nearest sample
    (one int: both). ``search_px``: (rows, cols), the largest displacement searched either way,
    samples (0 on an axis: no search there). Choose ``search_px`` rows above the largest range motion
    per ping (speed / frame rate / ε_r, e.g. 2 m/s / 5 Hz / 5 cm = 8 rows).

    Returns one :class:`ObservedFlow` per detection, in order (rejected ones included, with their
    :class:`MatchStatus`). Correlation is ``cv2.matchTemplate(..., TM_CCOEFF_NORMED)``; the window is
    clipped to the image (a peak on a clipped edge is at the search border, hence rejected).
    """
    cfg = config or CorrelationConfig()
    a, b = _check_images(prev_image, image, fan)
    ph, pw = _pair(patch_px, "patch_px")
    sr, sc = _pair(search_px, "search_px")
    if ph < 1 or pw < 1 or ph % 2 == 0 or pw % 2 == 0:
        raise ObservedFlowInputError(f"patch_px must be odd and positive (rows, cols), got {(ph, pw)}")
    if sr < 0 or sc < 0:
        raise ObservedFlowInputError(f"search_px must be >= 0 (rows, cols), got {(sr, sc)}")
    pos = _detection_positions(detections_prev)
    matches = [_match_one(a, b, row, col, (ph, pw), (sr, sc), cfg) for row, col in pos.tolist()]
    # conversions to sonar and fan coordinates, all detections at once
    shift = np.array([m[0] for m in matches], float).reshape(-1, 2)
    range0 = range_of_row(pos[:, 0], fan.range_min_m, fan.range_max_m, fan.n_ranges)
    az0 = fan.azimuth_of_column(pos[:, 1])
    d_range = shift[:, 0] * range_resolution(fan.range_min_m, fan.range_max_m, fan.n_ranges)  # affine rows
    d_az = fan.azimuth_of_column(pos[:, 1] + np.nan_to_num(shift[:, 1])) - az0
    d_az = np.where(np.isnan(shift[:, 1]), np.nan, d_az)
    fan_m = fan_displacement_m(fan, range0, az0, range0 + d_range, az0 + d_az)
    return [
        ObservedFlow(
            index=k,
            row=float(pos[k, 0]),
            col=float(pos[k, 1]),
            range_m=float(range0[k]),
            azimuth_rad=float(az0[k]),
            shift_px=(float(shift[k, 0]), float(shift[k, 1])),
            d_range_m=float(d_range[k]),
            d_azimuth_rad=float(d_az[k]),
            fan_m=(float(fan_m[k, 0]), float(fan_m[k, 1])),
            peak=peak,
            second_peak=second,
            sharpness=sharp,
            status=status,
        )
        for k, (_, peak, second, sharp, status) in enumerate(matches)
    ]


_NAN2 = (float("nan"), float("nan"))


def _match_one(a, b, row: float, col: float, patch, search, cfg: CorrelationConfig):
    """Correlate one detection's patch: ``((Δrow, Δcol), peak, second_peak, sharpness, status)``."""
    (ph, pw), (sr, sc) = patch, search
    n_rows, n_cols = a.shape
    ci, cj = int(round(row)), int(round(col))
    r0, r1, c0, c1 = ci - ph // 2, ci + ph // 2 + 1, cj - pw // 2, cj + pw // 2 + 1
    nan = float("nan")
    if r0 < 0 or c0 < 0 or r1 > n_rows or c1 > n_cols:
        return _NAN2, nan, nan, (0.0, 0.0), MatchStatus.OUTSIDE_IMAGE
    template = a[r0:r1, c0:c1]
    t_min, t_max, _, _ = cv2.minMaxLoc(template)
    if t_max - t_min <= 1e-6 * max(1.0, abs(t_min), abs(t_max)):
        return _NAN2, nan, nan, (0.0, 0.0), MatchStatus.FLAT_TEMPLATE
    # search window, clipped to the image
    w_r0, w_c0 = max(0, r0 - sr), max(0, c0 - sc)
    window = b[w_r0 : min(n_rows, r1 + sr), w_c0 : min(n_cols, c1 + sc)]
    surface = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
    if not cv2.checkRange(surface):  # NaN/inf (not seen with a non-flat template; be safe)
        surface = np.where(np.isfinite(surface), surface, -1.0).astype(np.float32)
    _, peak, _, (j0, i0) = cv2.minMaxLoc(surface)  # maxLoc is (x, y) = (col, row)
    shift_int = (w_r0 + i0 - r0, w_c0 + j0 - c0)
    searched = (sr > 0, sc > 0)
    n_i, n_j = surface.shape
    second = _rival_peak(surface, i0, j0, cfg.exclusion_px)
    if (searched[0] and i0 in (0, n_i - 1)) or (searched[1] and j0 in (0, n_j - 1)):
        return (float(shift_int[0]), float(shift_int[1])), peak, second, (0.0, 0.0), MatchStatus.SEARCH_BORDER
    offsets, sharp, flat = _refine_peak(surface, i0, j0, searched, cfg.subpixel)
    if peak < cfg.min_peak:
        status = MatchStatus.LOW_PEAK
    elif np.isfinite(second) and second >= cfg.max_second_ratio * peak:
        status = MatchStatus.AMBIGUOUS
    elif flat:
        status = MatchStatus.FLAT_PEAK
    else:
        status = MatchStatus.OK
    return (shift_int[0] + offsets[0], shift_int[1] + offsets[1]), float(peak), second, sharp, status


def compare_flows(theoretical_fan_m, observed_fan_m, metres_per_px: float) -> FlowComparison:
    """Both flows and their difference per detection, in fan pixels (paper 000 Fig. 3 and 4).

    ``theoretical_fan_m``, ``observed_fan_m``: ``(K, 2)`` displacements in the fan plane, m, along the
    fan image's (u, v) axes (:func:`fan_displacement_m`; ``ObservedFlow.fan_m``); NaN rows allowed
    (rejected matches). ``metres_per_px``: the fan image's scale ``Δd`` (paper eq. 1), m/px.
    Returns a :class:`FlowComparison` (``difference = observed - theoretical``).
    """
    theo = np.asarray(theoretical_fan_m, float)
    obs = np.asarray(observed_fan_m, float)
    if theo.ndim != 2 or theo.shape[-1] != 2 or theo.shape != obs.shape:
        raise ObservedFlowInputError(
            f"flows must both be (K, 2) displacements in metres, got {theo.shape} and {obs.shape}"
        )
    scale = float(metres_per_px)
    if not (math.isfinite(scale) and scale > 0.0):
        raise ObservedFlowInputError(f"metres_per_px must be finite and > 0, got {metres_per_px!r}")
    theo_px, obs_px = theo / scale, obs / scale
    diff = obs_px - theo_px
    return FlowComparison(theo_px, obs_px, diff, np.hypot(diff[:, 0], diff[:, 1]))
