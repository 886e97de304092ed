"""Speed of the obstacle tracker's detector and theoretical flow, measured side by side in one run.

Run: ``.venv/bin/python bench/bench_detection.py``. Single-threaded (OpenCV and BLAS threads pinned to 1).
Prints, per frame size: the vectorised detector's ms per frame (budget: 2 ms per frame on one core),
a per-tile Python-loop reference of the same tile statistics and their ratio; the log-dB → linear
conversion; then theoretical_flow and predict_polar cost per target (batched and one at a time).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.common.geometry import SonarMount  # noqa: E402
from services.obstacle_tracker.detection import (  # noqa: E402
    DetectorConfig,
    detect_targets,
    to_linear_amplitude,
)
from services.obstacle_tracker.flow import NavKinematics, predict_polar, theoretical_flow  # noqa: E402

BUDGET_MS = 2.0


def best_of(fn, repeat=7, number=20) -> float:
    """Best mean seconds per call over ``repeat`` batches of ``number`` calls."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def tile_ratios_loop(amp, th, tw):
    """Reference: the same per-tile std/mean, one Python iteration per tile."""
    ty, tx = amp.shape[0] // th, amp.shape[1] // tw
    out = np.empty((ty, tx))
    for p in range(ty):
        for q in range(tx):
            tile = amp[p * th : (p + 1) * th, q * tw : (q + 1) * tw]
            out[p, q] = tile.std(ddof=1) / tile.mean()
    return out


def frame(rng, n_ranges, n_beams):
    amp = rng.rayleigh(size=(n_ranges, n_beams))
    for _ in range(5):  # a few bright targets so that groups exist
        r, c = rng.integers(0, n_ranges - 8), rng.integers(0, n_beams - 3)
        amp[r : r + 6, c : c + 3] *= 8.0
    return amp


def bench_detection() -> None:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    cfg = DetectorConfig()
    tiles_cfg = DetectorConfig(centroid="tiles")
    th, tw = cfg.tile_rows, cfg.tile_cols
    print(f"detector, tiles {cfg.tile_rows}x{cfg.tile_cols}, one core; budget {BUDGET_MS:.1f} ms/frame")
    cases = [
        ("Reson 8101-like 1000 ranges x 40 beams", 1000, 40, np.deg2rad(np.linspace(-30, 30, 40)), 2.0, 52.0),
        ("DIDSON 512 ranges x 96 beams", 512, 96, np.deg2rad(np.linspace(-14.5, 14.5, 96)), 1.676, 6.676),
    ]
    for name, m, n, az, r0, r1 in cases:
        amp = frame(rng, m, n)
        codes = np.clip(np.round(20 * np.log10(amp) * 255 / 80 + 120), 0, 255).astype(np.uint8)
        n_det = len(detect_targets(amp, r0, r1, az, cfg).detections)
        t_det = best_of(lambda amp=amp, r0=r0, r1=r1, az=az: detect_targets(amp, r0, r1, az, cfg))
        t_tiles = best_of(lambda amp=amp, r0=r0, r1=r1, az=az: detect_targets(amp, r0, r1, az, tiles_cfg))
        t_lin = best_of(lambda codes=codes: to_linear_amplitude(codes, "log_db", 80.0))
        t_loop = best_of(lambda amp=amp: tile_ratios_loop(amp, th, tw), repeat=3, number=3)
        verdict = "OK" if t_det * 1e3 <= BUDGET_MS else "OVER BUDGET"
        print(
            f"  {name}: detect {t_det * 1e3:.3f} ms/frame ({1 / t_det:,.0f} frames/s, {n_det} detections) "
            f"[{verdict}] (centroid='{cfg.centroid}'; 'tiles' {t_tiles * 1e3:.3f} ms); "
            f"+ log-dB->linear {t_lin * 1e3:.3f} ms; per-tile loop (ratios only) "
            f"{t_loop * 1e3:.2f} ms -> vectorised full detection is {t_loop / t_det:.0f}x faster"
        )


def bench_flow() -> None:
    rng = np.random.default_rng(1)
    mount = SonarMount(tilt_rad=np.deg2rad(15.0), lever_arm_m=(2.0, 0.0, 0.3))
    nav = NavKinematics(0.02, -0.03, 1.0, np.array([0.01, -0.02, 0.05]), np.array([2.0, 0.1, 0.0]), 10.0)
    print("theoretical flow, one core")
    for k in (1, 10, 100, 1000):
        d = rng.uniform(40, 90, k)
        a = rng.uniform(-0.5, 0.5, k)
        t_flow = best_of(lambda d=d, a=a: theoretical_flow(d, a, nav, mount))
        t_pred = best_of(lambda d=d, a=a: predict_polar(d, a, nav, mount, 0.2))
        print(
            f"  {k:5d} targets per call: theoretical_flow {t_flow * 1e6:8.1f} us/call = "
            f"{t_flow / k * 1e6:7.2f} us/target; predict_polar (RK4 + Jacobian) "
            f"{t_pred * 1e6:8.1f} us/call = "
            f"{t_pred / k * 1e6:7.2f} us/target"
        )


if __name__ == "__main__":
    bench_detection()
    bench_flow()
