"""Rayleigh speckle detector of targets on the polar sonar image (paper 000, section 4.1).

Speckle makes the linear amplitude of a homogeneous patch of seafloor or water Rayleigh distributed,
whose ratio of standard deviation to mean is a constant, ``sqrt((4 - π)/π) ≈ 0.5227`` whatever the
backscatter strength. The polar image is cut into tiles of ``tile_rows × tile_cols`` samples; a tile
whose ratio departs from that value by more than ``k_sigma`` standard errors (:func:`rayleigh_ratio_std`)
is not speckle, i.e. holds (part of) a target. Tiles that depart form 8-connected groups; each group
is one :class:`Detection`. The paper puts it at "the centre of inertia of a set of connected small
images whose pixels do not follow a Rayleigh distribution": the amplitude-weighted centre of all the
group's samples (``DetectorConfig.centroid = "tiles"``). That centre is pulled towards the middle of
the tiles by the speckle inside them and jumps when a tile joins or leaves the group, so by default
(``"excess"``) only the amplitude above ``excess_factor`` times the surrounding speckle's mean counts:
the echo itself. On the simulated survey this cuts the scatter of a small object's detections about
their median by 3 (robust σ 2.8 → 0.9 cm in range, 5.4 → 1.6 cm across) for about 0.2 ms per frame.

Scale. The statistics hold for **linear amplitude** only. :func:`detect_targets` needs linear
amplitude (any gain: the ratio is scale free); real sonars store log-compressed values (ARIS: 0-255
for 0-80 dB), which :func:`to_linear_amplitude` undoes first.

Image layout (DESIGN.md): ``(M ranges, N beams)``, row 0 the nearest range, sample centres at
``r_i = r_min + ε_r (i + 0.5)`` (``geometry.range_of_row``), one azimuth per column (rad, any order,
not assumed uniform). Pixel coordinates below put pixel centres on integers. Nothing here imports the
transport; everything is vectorised over tiles (no Python loop over tiles).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.common.amplitude import SampleScaleError, to_linear_amplitude
from services.common.geometry import range_of_row, range_resolution

__all__ = [
    "RAYLEIGH_RATIO",
    "DetectionInputError",
    "DetectorConfig",
    "Detection",
    "DetectionResult",
    "rayleigh_ratio_std",
    "to_linear_amplitude",
    "detect_targets",
]

#: std/mean of a Rayleigh variable: ``sqrt(Var/E²) = sqrt(((4-π)/2)/(π/2))`` (paper 000: "about 0.52").
RAYLEIGH_RATIO = float(np.sqrt((4.0 - np.pi) / np.pi))


class DetectionInputError(SampleScaleError):
    """The image or its geometry cannot be used by the detector; the message names what is wrong.

    Fix the caller: a 2-D finite non-negative image of linear amplitude, as many azimuths as columns,
    at least one tile of samples, a known sample scale.
    """


def _rayleigh_central_moments() -> tuple[float, float, float, float]:
    """Mean and 2nd-4th central moments of a unit-scale Rayleigh variable (raw: √(π/2), 2, 3√(π/2), 8)."""
    mu = np.sqrt(np.pi / 2.0)
    var = (4.0 - np.pi) / 2.0
    m3 = mu * (np.pi - 3.0)  # E X³ - 3μ E X² + 2μ³
    m4 = 8.0 - 3.0 * np.pi**2 / 4.0  # E X⁴ - 4μ E X³ + 6μ² E X² - 3μ⁴
    return float(mu), float(var), float(m3), float(m4)


def rayleigh_ratio_std(n_samples: int) -> float:
    """Standard error of the sample ratio ``std/mean`` of ``n`` independent Rayleigh samples.

    Delta method on ``R = s/m`` with ``m`` the sample mean and ``s² `` the sample variance:
    ``Var m = σ²/n``, ``Var s² ≈ (μ₄ - σ⁴)/n``, ``Cov(m, s²) ≈ μ₃/n``; with ``∂R/∂m = -σ/μ²`` and
    ``∂R/∂s² = 1/(2σμ)``::

        n·Var R ≈ σ⁴/μ⁴ + (μ₄ - σ⁴)/(4σ²μ²) - μ₃/μ³      (= 0.1379 for Rayleigh)

    so the standard error is ``0.3713/√n`` (scale free). Verified by Monte Carlo in
    ``tests/unit/test_detection.py`` (within a few % for n ≥ 16). The estimator's bias
    (``ddof=1``) is about ``-0.1/n``, a few hundredths of this error for n ≥ 32, and is neglected.
    Samples of a real sonar are correlated (oversampled in range), which makes the true spread larger:
    use ``DetectorConfig.reference = "frame"`` there.
    """
    n = int(n_samples)
    if n < 2:
        raise DetectionInputError(f"rayleigh_ratio_std needs n_samples >= 2, got {n}")
    mu, var, m3, m4 = _rayleigh_central_moments()
    n_var = var**2 / mu**4 + (m4 - var**2) / (4.0 * var * mu**2) - m3 / mu**3
    return float(np.sqrt(n_var / n))


class DetectorConfig(BaseModel):
    """Settings of the Rayleigh detector (paper 000 section 4.1)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tile_rows: int = Field(8, ge=2, description="Tile height in range samples (rows).")
    tile_cols: int = Field(8, ge=1, description="Tile width in beams (columns).")
    k_sigma: float = Field(
        4.0,
        gt=0,
        description="A tile departs when |ratio - reference| > k_sigma x the ratio's standard error.",
    )
    direction: Literal["both", "above", "below"] = Field(
        "both",
        description="Which departures count: 'above' (ratio too high: an edge or bright target in the tile), "
        "'below' (too low: a smooth, saturated or clipped tile), or 'both' (the paper).",
    )
    reference: Literal["rayleigh", "frame"] = Field(
        "rayleigh",
        description="'rayleigh': reference sqrt((4-pi)/pi) and the delta-method standard error for "
        "independent samples; 'frame': the median and 1.4826 x MAD of this frame's tested tile ratios "
        "(robust to correlated speckle and processing of real sonars).",
    )
    min_tiles: int = Field(1, ge=1, description="Smallest group of connected departing tiles reported.")
    min_relative_mean: float = Field(
        0.25,
        ge=0,
        description="Tiles darker than this fraction of the frame's median tile mean are not tested "
        "(water column, shadows, clipped noise floor: no echo there).",
    )
    skip_rows: int = Field(
        0, ge=0, description="Leading range rows not tested (near field known to be corrupt)."
    )
    max_detections: int = Field(
        64, ge=1, description="At most this many detections per frame, strongest first."
    )
    centroid: Literal["excess", "tiles"] = Field(
        "excess",
        description="Where a detection is: 'excess' (default), the centre of its tiles' amplitude above "
        "excess_factor x the local speckle mean (the echo itself); 'tiles', the amplitude-weighted centre of "
        "all its tiles' samples (the paper's centre of inertia, background speckle included).",
    )
    excess_factor: float = Field(
        3.0,
        gt=0,
        description="centroid='excess': samples count by their amplitude above this multiple of the mean of "
        "the surrounding speckle tiles (Rayleigh speckle exceeds 3x its mean in 0.09 % of samples).",
    )

    @model_validator(mode="after")
    def _enough_samples(self) -> DetectorConfig:
        if self.tile_rows * self.tile_cols < 8:
            raise ValueError(
                f"tile_rows x tile_cols = {self.tile_rows * self.tile_cols} samples is too few for a ratio "
                "test; use at least 8"
            )
        return self


@dataclass(frozen=True)
class Detection:
    """One group of connected non-Rayleigh tiles.

    ``row``, ``col``: the group's centre (``DetectorConfig.centroid``) in polar pixel coordinates (float,
    pixel centres on integers; row ↔ range, col ↔ beam). ``range_m`` (m) and ``azimuth_rad`` (rad, the
    frame's azimuth convention): the same centre in sonar coordinates (weighted mean of sample ranges and
    beam azimuths). ``area_tiles``: number of tiles; ``area_m2``: their footprint, the sum of polar cells
    ``r·ε_r·|Δa|`` (m², on the slant-range plane). ``mean_contrast``: mean over the tiles of the tile
    mean amplitude / the frame's median tile mean (1: as bright as the background). ``ratio``: mean
    std/mean ratio over the tiles. ``peak_z``: largest |departure| in standard errors.
    """

    row: float
    col: float
    range_m: float
    azimuth_rad: float
    area_tiles: int
    area_m2: float
    mean_contrast: float
    ratio: float
    peak_z: float


@dataclass(frozen=True)
class DetectionResult:
    """Detections of one frame plus the tile maps behind them (for display and diagnostics).

    ``detections``: strongest first (sum of |z| over the group). Tile maps have shape
    ``(n_tile_rows, n_tile_cols)``; tile ``(p, q)`` covers rows ``skip_rows + p·tile_rows ..`` and columns
    ``q·tile_cols ..``; samples past the last whole tile are not tested. ``tile_ratio``: std/mean
    (NaN where not tested); ``tile_z``: departure in standard errors (NaN where not tested);
    ``tile_labels``: connected group of each departing tile (0 = none). ``reference_ratio`` and
    ``ratio_std``: what the tiles were compared with. ``dropped``: groups beyond ``max_detections``.
    """

    detections: tuple[Detection, ...]
    tile_ratio: np.ndarray
    tile_z: np.ndarray
    tile_labels: np.ndarray
    reference_ratio: float
    ratio_std: float
    dropped: int


def _check_inputs(amplitude, range_min_m, range_max_m, azimuths_rad, config):
    amplitude = np.asarray(amplitude)
    az = np.asarray(azimuths_rad, np.float64)
    if amplitude.ndim != 2:
        raise DetectionInputError(f"image must be 2-D (ranges, beams), got shape {amplitude.shape}")
    n_ranges, n_beams = amplitude.shape
    if az.shape != (n_beams,):
        raise DetectionInputError(f"azimuths_rad has shape {az.shape}, the image has {n_beams} beams")
    if not (np.isfinite(range_min_m) and np.isfinite(range_max_m) and range_max_m > range_min_m >= 0):
        raise DetectionInputError(f"range window [{range_min_m}, {range_max_m}] m is not valid")
    if not np.all(np.isfinite(az)):
        raise DetectionInputError("azimuths_rad holds a non-finite value")
    ty = (n_ranges - config.skip_rows) // config.tile_rows
    tx = n_beams // config.tile_cols
    if ty < 1 or tx < 1:
        raise DetectionInputError(
            f"image {amplitude.shape} (skip_rows={config.skip_rows}) holds no whole "
            f"{config.tile_rows}x{config.tile_cols} tile"
        )
    return amplitude, az, ty, tx


def detect_targets(
    amplitude: np.ndarray,
    range_min_m: float,
    range_max_m: float,
    azimuths_rad: np.ndarray,
    config: DetectorConfig | None = None,
) -> DetectionResult:
    """Detect non-speckle tile groups in one polar frame of **linear amplitude** (paper 000 section 4.1).

    ``amplitude``: ``(M, N)`` linear amplitude, any gain (use :func:`to_linear_amplitude` on log data).
    ``range_min_m``/``range_max_m``: the range window (m, near edge of row 0, far edge of the last row).
    ``azimuths_rad``: ``(N,)`` beam azimuths (rad). Returns a :class:`DetectionResult`.
    """
    cfg = config or DetectorConfig()
    amplitude, az, ty, tx = _check_inputs(amplitude, range_min_m, range_max_m, azimuths_rad, cfg)
    n_ranges = amplitude.shape[0]
    th, tw, r0 = cfg.tile_rows, cfg.tile_cols, cfg.skip_rows
    n = th * tw
    a = amplitude[r0 : r0 + ty * th, : tx * tw].astype(np.float64, copy=False)
    t = a.reshape(ty, th, tx, tw)

    # per-tile sums, all tiles at once: Σa, Σa², Σa·row, Σa·col, Σa·azimuth
    row_sum = t.sum(axis=3)  # (ty, th, tx)
    col_sum = t.sum(axis=1)  # (ty, tx, tw)
    W = row_sum.sum(axis=1)  # (ty, tx)
    S2 = np.einsum("ijkl,ijkl->ik", t, t)
    rows = (r0 + np.arange(ty * th, dtype=np.float64)).reshape(ty, th)
    cols = np.arange(tx * tw, dtype=np.float64).reshape(tx, tw)
    W_row = np.einsum("ijk,ij->ik", row_sum, rows)
    W_col = np.einsum("ikl,kl->ik", col_sum, cols)
    W_az = np.einsum("ikl,kl->ik", col_sum, az[: tx * tw].reshape(tx, tw))
    if not np.all(np.isfinite(W)) or (a.size and a.min() < 0):
        raise DetectionInputError("image holds a negative or non-finite amplitude: pass linear amplitude")

    mean = W / n
    var = np.maximum(S2 - W * mean, 0.0) / (n - 1)  # unbiased sample variance
    lit = mean > 0
    background = float(np.median(mean[lit])) if lit.any() else 0.0
    tested = lit & (mean >= cfg.min_relative_mean * background)
    ratio = np.full(mean.shape, np.nan)
    ratio[tested] = np.sqrt(var[tested]) / mean[tested]

    ref, sigma = RAYLEIGH_RATIO, rayleigh_ratio_std(n)
    if cfg.reference == "frame" and tested.sum() >= 8:
        vals = ratio[tested]
        ref = float(np.median(vals))
        mad = 1.4826 * float(np.median(np.abs(vals - ref)))
        sigma = mad if mad > 0 else sigma
    z = (ratio - ref) / sigma  # NaN where not tested
    with np.errstate(invalid="ignore"):
        if cfg.direction == "both":
            flag = np.abs(z) > cfg.k_sigma
        elif cfg.direction == "above":
            flag = z > cfg.k_sigma
        else:
            flag = z < -cfg.k_sigma

    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(
        flag.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    if n_lab <= 1:
        return DetectionResult((), ratio, z, labels, ref, sigma, 0)

    # per-group sums by label (vectorised): tiles → groups
    lab = labels.ravel()
    on = lab > 0
    lab_on = lab[on]

    def group_sum(x):
        return np.bincount(lab_on, weights=x.ravel()[on], minlength=n_lab)

    eps_r = range_resolution(range_min_m, range_max_m, n_ranges)
    r_rows = range_of_row(np.arange(r0, r0 + ty * th), range_min_m, range_max_m, n_ranges)
    tile_range_extent = (eps_r * r_rows).reshape(ty, th).sum(axis=1)  # Σ r·ε_r over the tile's rows
    beam_width = np.abs(np.gradient(az)) if az.size > 1 else np.ones(1)
    tile_az_extent = beam_width[: tx * tw].reshape(tx, tw).sum(axis=1)
    tile_area = np.outer(tile_range_extent, tile_az_extent)  # m², polar cells r·ε_r·|Δa|

    absz = np.abs(np.nan_to_num(z))
    g_w = group_sum(W)
    g_row = group_sum(W_row) / np.where(g_w > 0, g_w, 1.0)
    g_col = group_sum(W_col) / np.where(g_w > 0, g_w, 1.0)
    g_az = group_sum(W_az) / np.where(g_w > 0, g_w, 1.0)
    g_area = group_sum(tile_area)
    g_tiles = stats[:, cv2.CC_STAT_AREA]
    contrast = mean / background if background > 0 else np.zeros_like(mean)
    g_contrast = group_sum(contrast) / np.maximum(g_tiles, 1)
    g_ratio = group_sum(np.nan_to_num(ratio)) / np.maximum(g_tiles, 1)
    g_score = group_sum(absz)
    g_peak = np.zeros(n_lab)
    np.maximum.at(g_peak, lab_on, absz.ravel()[on])

    ids = np.flatnonzero((np.arange(n_lab) > 0) & (g_tiles >= cfg.min_tiles) & (g_w > 0))
    ids = ids[np.argsort(-g_score[ids], kind="stable")]
    dropped = max(0, ids.size - cfg.max_detections)
    ids = ids[: cfg.max_detections]
    if cfg.centroid == "excess":
        _excess_centroids(t, az, labels, flag, tested, mean, background, cfg, r0, g_row, g_col, g_az)
    g_range = range_of_row(g_row[ids], range_min_m, range_max_m, n_ranges)
    detections = tuple(
        Detection(
            row=float(g_row[i]),
            col=float(g_col[i]),
            range_m=float(rng),
            azimuth_rad=float(g_az[i]),
            area_tiles=int(g_tiles[i]),
            area_m2=float(g_area[i]),
            mean_contrast=float(g_contrast[i]),
            ratio=float(g_ratio[i]),
            peak_z=float(g_peak[i]),
        )
        for i, rng in zip(ids, g_range, strict=True)
    )
    return DetectionResult(detections, ratio, z, labels, ref, sigma, dropped)


def _excess_centroids(t, az, labels, flag, tested, tile_mean, background, cfg, r0, g_row, g_col, g_az):
    """Move each group's centre (``g_row``, ``g_col``, ``g_az``, indexed by label, in place) to the centre
    of its echo.

    Over a departing tile's samples, a sample's weight is its amplitude in excess of ``excess_factor``
    times the local speckle mean ``b``: the mean of the tested tiles that do not depart among the tile's
    eight neighbours and itself (the frame's ``background`` if there are none). Speckle exceeds ``3 b`` with
    probability ``exp(-9π/4) ≈ 0.09 %``, so the background inside a group's tiles, which pulls the tile
    centroid towards the middle of its tiles, no longer counts. A group with no such sample keeps its tile
    centroid. ``t``: the tiled image ``(ty, th, tx, tw)``."""
    th, tw = cfg.tile_rows, cfg.tile_cols
    speckle = (tested & ~flag).astype(np.float64)
    kernel = (3, 3)
    near_sum = cv2.boxFilter(
        np.where(speckle > 0, tile_mean, 0.0), -1, kernel, normalize=False, borderType=cv2.BORDER_CONSTANT
    )
    near_n = cv2.boxFilter(speckle, -1, kernel, normalize=False, borderType=cv2.BORDER_CONSTANT)
    p, q = np.nonzero(flag)
    b = np.where(near_n[p, q] > 0, near_sum[p, q] / np.maximum(near_n[p, q], 1.0), background)
    w = np.maximum(t[p, :, q, :] - (cfg.excess_factor * b)[:, None, None], 0.0)  # (n, th, tw)
    by_row, by_col = w.sum(axis=2), w.sum(axis=1)  # (n, th), (n, tw)
    rows = r0 + p[:, None] * th + np.arange(th)
    cols = q[:, None] * tw + np.arange(tw)
    lab = labels[p, q]
    n_lab = g_row.size
    s_w = np.bincount(lab, weights=by_row.sum(axis=1), minlength=n_lab)
    s_row = np.bincount(lab, weights=(by_row * rows).sum(axis=1), minlength=n_lab)
    s_col = np.bincount(lab, weights=(by_col * cols).sum(axis=1), minlength=n_lab)
    s_az = np.bincount(lab, weights=(by_col * az[cols]).sum(axis=1), minlength=n_lab)
    ok = s_w > 0
    g_row[ok] = s_row[ok] / s_w[ok]
    g_col[ok] = s_col[ok] / s_w[ok]
    g_az[ok] = s_az[ok] / s_w[ok]
