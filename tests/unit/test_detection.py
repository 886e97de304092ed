"""The Rayleigh speckle detector (paper 000 section 4.1) on synthetic speckle and on real sonar frames."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from services.common.amplitude import SampleScaleError
from services.common.geometry import range_of_row
from services.obstacle_tracker.detection import (
    RAYLEIGH_RATIO,
    DetectionInputError,
    DetectorConfig,
    detect_targets,
    rayleigh_ratio_std,
    to_linear_amplitude,
)


def _real_data() -> Path:
    env = os.environ.get("FLSIGHT_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


def _need(relative: str) -> Path:
    path = _real_data() / relative
    if not path.is_file():
        pytest.skip(f"real sonar sample {path} is not available (set FLSIGHT_REAL_DATA to its folder)")
    return path


# Reson 8101-like frame: 40 beams over 60 deg, 1000 ranges of 5 cm from 2 m
N_RANGES, N_BEAMS, R_MIN = 1000, 40, 2.0
R_MAX = R_MIN + 0.05 * N_RANGES
AZ = np.deg2rad(np.linspace(-30.0, 30.0, N_BEAMS))


def _speckle(rng, shape=(N_RANGES, N_BEAMS), level=1.0):
    return level * rng.rayleigh(size=shape)


def test_rayleigh_ratio_constant():
    assert RAYLEIGH_RATIO == pytest.approx(0.5227232, abs=1e-7)


@pytest.mark.parametrize("n", [16, 64, 256])
def test_ratio_standard_error_matches_monte_carlo(n):
    rng = np.random.default_rng(100 + n)
    x = rng.rayleigh(scale=3.7, size=(40000, n))
    ratio = x.std(axis=1, ddof=1) / x.mean(axis=1)
    # MC standard error of the MC std is ~0.4 %; the delta method is first order in 1/n
    assert ratio.std() == pytest.approx(rayleigh_ratio_std(n), rel=0.04)
    assert ratio.mean() == pytest.approx(RAYLEIGH_RATIO, abs=0.15 / n + 3 * ratio.std() / 200)
    assert rayleigh_ratio_std(n) == pytest.approx(0.37135 / np.sqrt(n), rel=1e-4)


def test_pure_speckle_gives_almost_no_detections():
    rng = np.random.default_rng(1)
    total = 0
    for _ in range(10):
        result = detect_targets(_speckle(rng, level=rng.uniform(0.1, 50.0)), R_MIN, R_MAX, AZ)
        total += len(result.detections)
        assert np.nanmedian(np.abs(result.tile_z)) < 1.0
    assert total <= 2  # 625 tiles x 10 frames at 4 sigma


def test_bright_target_is_detected_at_its_place():
    rng = np.random.default_rng(2)
    img = _speckle(rng)
    r0, c0 = 603, 17  # target rows 603..608, beams 17..19, 8x brighter speckle
    img[r0 : r0 + 6, c0 : c0 + 3] *= 8.0
    result = detect_targets(img, R_MIN, R_MAX, AZ)
    assert len(result.detections) == 1
    det = result.detections[0]
    assert det.row == pytest.approx(r0 + 2.5, abs=1.5)
    assert det.col == pytest.approx(c0 + 1.0, abs=1.0)
    assert det.range_m == pytest.approx(float(range_of_row(r0 + 2.5, R_MIN, R_MAX, N_RANGES)), abs=0.08)
    assert det.azimuth_rad == pytest.approx(float(np.interp(det.col, np.arange(N_BEAMS), AZ)), abs=1e-9)
    assert det.mean_contrast > 1.5 and det.ratio > RAYLEIGH_RATIO and det.peak_z > 4
    # footprint of its tiles: about r·Δr·Δa per sample
    per_sample = det.range_m * 0.05 * (AZ[1] - AZ[0])
    assert det.area_m2 == pytest.approx(det.area_tiles * 64 * per_sample, rel=0.05)


def test_excess_centroid_finds_the_echo_not_the_middle_of_its_tiles():
    """A small echo off the middle of its tiles: the tile centroid is pulled towards the tiles' middle by
    the background speckle inside them; the default ('excess') centroid is not, and it jitters less."""
    errors = {"excess": [], "tiles": []}
    for seed in range(20):
        rng = np.random.default_rng(40 + seed)
        img = _speckle(rng)
        r0, c0 = 601 + seed % 4, 9 + seed % 3  # near one corner of the tile rows 600..607, beams 8..15
        img[r0 : r0 + 3, c0 : c0 + 2] *= 12.0
        for mode in errors:
            found = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(centroid=mode)).detections
            det = min(found, key=lambda d: abs(d.row - r0) + abs(d.col - c0))
            errors[mode].append((det.row - (r0 + 1.0), det.col - (c0 + 0.5)))
    rms = {mode: np.sqrt(np.mean(np.square(e), axis=0)) for mode, e in errors.items()}
    assert np.all(rms["excess"] < 0.5), rms  # rows, columns (pixels)
    assert np.all(rms["excess"] < 0.5 * rms["tiles"]), rms
    det = detect_targets(img, R_MIN, R_MAX, AZ).detections[0]
    assert det.azimuth_rad == pytest.approx(float(np.interp(det.col, np.arange(N_BEAMS), AZ)), abs=1e-9)
    assert det.range_m == pytest.approx(float(range_of_row(det.row, R_MIN, R_MAX, N_RANGES)), abs=1e-9)


def test_centre_of_mass_is_amplitude_weighted_across_connected_tiles():
    rng = np.random.default_rng(3)
    img = _speckle(rng)
    img[400:424, 8:16] *= 10.0  # three tiles in range, fully bright: smooth inside, edges at the borders
    img[396:428, 8:16] = np.where(np.arange(396, 428)[:, None] % 8 < 4, 20.0, 0.5) * img[396:428, 8:16]
    result = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(direction="above", centroid="tiles"))
    det = max(result.detections, key=lambda d: d.area_tiles)
    block = img[392:432, 8:16]
    rows = np.arange(392, 432)[:, None]
    assert det.row == pytest.approx(float((block * rows).sum() / block.sum()), abs=3.0)
    assert det.area_tiles >= 3


def test_smooth_tile_departs_below():
    rng = np.random.default_rng(4)
    img = _speckle(rng)
    img[200:208, 24:32] = 1.25  # constant: ratio 0, a specular or saturated patch
    below = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(direction="below"))
    above = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(direction="above"))
    assert len(below.detections) == 1 and below.detections[0].ratio == pytest.approx(0.0, abs=1e-6)
    assert below.detections[0].row == pytest.approx(203.5, abs=1e-6)
    assert len(above.detections) == 0


def test_dark_tiles_skip_rows_and_min_tiles():
    rng = np.random.default_rng(5)
    img = _speckle(rng)
    img[:96] = 0.0  # dark water column, ending on a tile border: not tested, no detection
    img[120:126, 30:32] *= 8.0  # small target: one tile
    result = detect_targets(img, R_MIN, R_MAX, AZ)
    assert np.isnan(result.tile_ratio[:12]).all()
    assert len(result.detections) == 1 and result.detections[0].col == pytest.approx(30.5, abs=2.5)
    assert detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(min_tiles=3)).detections == ()
    assert detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(skip_rows=128)).detections == ()
    img[96:100] = 0.0  # now the first seafloor return cuts a row of tiles: they are no speckle either
    edge = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(min_tiles=3))
    assert len(edge.detections) == 1
    assert edge.detections[0].row == pytest.approx(101.5, abs=1.0) and edge.detections[0].area_tiles == 5


def test_max_detections_keeps_the_strongest():
    rng = np.random.default_rng(6)
    img = _speckle(rng)
    for k in range(6):
        img[100 + 120 * k : 104 + 120 * k, 4:6] *= 3.0 + 3 * k  # brighter further out
    result = detect_targets(img, R_MIN, R_MAX, AZ, DetectorConfig(max_detections=2))
    assert len(result.detections) == 2 and result.dropped >= 3
    assert result.detections[0].peak_z >= result.detections[1].peak_z
    assert min(d.range_m for d in result.detections) > R_MIN + 0.05 * 400


def test_log_db_round_trip_keeps_the_speckle_ratio():
    rng = np.random.default_rng(7)
    amp = _speckle(rng, (512, 96), level=30.0)
    db = 20 * np.log10(amp)
    codes = np.clip(np.round((db + 30.0) * 255 / 80.0), 0, 255).astype(np.uint8)  # 0-255 for 0-80 dB
    back = to_linear_amplitude(codes, "log_db", 80.0)
    assert back.dtype == np.float64 and back.shape == codes.shape
    ratio = back.std() / back.mean()
    assert ratio == pytest.approx(RAYLEIGH_RATIO, abs=0.01)
    # the log-compressed codes themselves are not Rayleigh: their ratio is far from 0.52
    assert abs(codes.std() / codes.mean() - RAYLEIGH_RATIO) > 0.2
    az = np.deg2rad(np.linspace(-14.5, 14.5, 96))
    assert len(detect_targets(back, 1.0, 11.0, az).detections) <= 1
    np.testing.assert_allclose(to_linear_amplitude(np.array([0.0, 20.0]), "log_db", 80.0), [1.0, 10.0])
    np.testing.assert_allclose(to_linear_amplitude(np.array([4.0]), "linear_power", None), [2.0])


def test_scale_and_input_errors():
    with pytest.raises(SampleScaleError, match="db_range"):
        to_linear_amplitude(np.zeros((4, 4), np.uint8), "log_db")
    with pytest.raises(SampleScaleError, match="vendor"):
        to_linear_amplitude(np.zeros((4, 4), np.uint8), "vendor")
    with pytest.raises(DetectionInputError, match="beams"):
        detect_targets(np.ones((64, 8)), 1.0, 2.0, np.zeros(7))
    with pytest.raises(DetectionInputError, match="whole"):
        detect_targets(np.ones((4, 8)), 1.0, 2.0, np.zeros(8))
    with pytest.raises(DetectionInputError, match="negative or non-finite"):
        img = np.ones((64, 8))
        img[3, 3] = np.nan
        detect_targets(img, 1.0, 2.0, np.zeros(8))
    with pytest.raises(ValidationError):
        DetectorConfig(tile_rows=2, tile_cols=2)
    with pytest.raises(ValidationError):
        DetectorConfig(k_sigma=-1.0)


def _sanity(result, shape, range_min, range_max, azimuths, cfg):
    assert len(result.detections) <= cfg.max_detections
    lo, hi = min(azimuths), max(azimuths)
    for det in result.detections:
        values = [det.row, det.col, det.range_m, det.azimuth_rad, det.area_m2, det.mean_contrast, det.ratio]
        assert np.all(np.isfinite(values))
        assert 0 <= det.row <= shape[0] - 1 and 0 <= det.col <= shape[1] - 1
        assert range_min <= det.range_m <= range_max and lo <= det.azimuth_rad <= hi
        assert det.area_tiles >= cfg.min_tiles and det.area_m2 > 0


@pytest.mark.parametrize("reference", ["rayleigh", "frame"])
def test_runs_on_real_aris_frames(reference):
    raw = np.fromfile(_need("soundmetrics-aris-file-sdk/sample.aris"), np.uint8)
    frames = raw[1024:].reshape(6, 1024 + 2000 * 48)[:, 1024:].reshape(6, 2000, 48)
    frames = frames[:, :, ::-1]  # beam 0 is the right-most: put port on the left
    range_min, range_max = 3.298, 23.401  # README: from the frame header's sample delay and period
    az = np.deg2rad(np.linspace(-14.0, 14.0, 48))  # sanity only: the lens' beam table is not needed here
    cfg = DetectorConfig(tile_rows=32, tile_cols=2, reference=reference, skip_rows=50)
    for frame in frames:
        amp = to_linear_amplitude(frame, "log_db", 80.0)  # ARIS: 0-255 for 0-80 dB
        result = detect_targets(amp, range_min, range_max, az, cfg)
        _sanity(result, frame.shape, range_min, range_max, az, cfg)
        assert len(result.detections) >= 1  # a real scene is not pure speckle


@pytest.mark.parametrize("reference", ["rayleigh", "frame"])
def test_runs_on_real_oculus_pings(reference):
    raw = np.fromfile(_need("apl-liboculus/three_pings_8bit.raw"), np.uint8).reshape(3, 182016)
    cfg = DetectorConfig(tile_rows=16, tile_cols=8, reference=reference)
    for message in raw:
        image = message[2048 : 2048 + 703 * 256].reshape(703, 256)
        bearings = np.deg2rad(message[122 : 122 + 512].view("<i2") / 100.0)  # 0.01 deg units
        assert bearings[0] == pytest.approx(np.deg2rad(-30.0))
        # 8-bit gain-compressed, curve unpublished: declared linear, sanity only
        result = detect_targets(to_linear_amplitude(image, "linear"), 0.0, 2.0, bearings, cfg)
        _sanity(result, image.shape, 0.0, 2.0, bearings, cfg)
