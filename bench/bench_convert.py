"""How fast ``flsight mcap convert --profile foxglove`` runs against the mission time it converts.

Records the wave-basin demo (``flsight demo --scenario wave-basin --record``, 368 pings at 10 Hz: 36.8 s
of sonar) unless ``--recording FILE`` names one, then converts it ``--repeats`` times in this process
(modules already imported, as a second conversion in one process would be) and reports, best of the
runs, the wall and CPU seconds, the real time the recording covers (the longest stamp span of one
topic, ConvertReport.span_s) and the factor: mission seconds per wall second. The floor of issue 20 is
50x. Beside it, interleaved with those runs, the same recording only read and decoded by the project's
reader and codec: what any profile must do first, the floor under a conversion, timed under the same
load. Also one conversion through the CLI in a fresh interpreter (imports included). Prints a summary;
exit status 0 even when the floor is missed (a result, not a failure). Never used by tests.

    .venv/bin/python bench/bench_convert.py [--recording FILE] [--repeats 5]

Results (2-core development VM, load 0.7-0.9, 2026-12-22 01:22-01:30; the wave-basin demo recording:
3925 messages, 18.6 MB, 37.3 s of mission; output 31 MB, 5468 messages). This VM's speed wanders by
half from minute to minute (the read + decode floor alone took 0.147-0.250 s), so a range is given:
    before (the fan drawn on a worker thread, PNG level 1, cv2's threads): best of 5 1.141 s wall,
    1.464 s CPU -> 33x, under the 50x floor;
    after (the fan on the converting thread, PNG level 0 into the LZ4 chunks, cv2 on one thread):
    best of 7 0.585-0.599 s wall (62-64x, PASS) in quiet minutes, 0.76-0.88 s (42-49x) in slow ones;
    CPU equals wall (one thread). Read + decode alone: 0.147-0.25 s (149-253x).
    What each change gave (best of 5-7 in one minute): the worker thread itself 1.12 -> 0.94 s (the GIL
    went back and forth at every cv2 call), PNG level 0 0.94 -> 0.72 s (same 30 MB file: the chunks'
    LZ4 compresses a stored PNG as well as zlib 1 does), cv2's remap threads 0.34 s of CPU for nothing.
    The CLI in a fresh interpreter adds about 1.2 s of imports (cv2, pydantic, foxglove, the codec).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RUN_ALL_TIMEOUT_S = 600
FLOOR = 50.0
REPO = Path(__file__).resolve().parents[1]


def record_demo(folder: Path) -> Path:
    run = folder / "wave-basin.mcap"
    cmd = [sys.executable, "-m", "services.cli", "demo", "--scenario", "wave-basin", "--record", str(run)]
    subprocess.run(
        [*cmd, "--out", str(folder / "demo"), "--quiet"], check=True, cwd=REPO, capture_output=True
    )
    return run


def read_and_decode(path: Path) -> tuple[float, float]:
    """Wall and CPU seconds of reading and decoding every message (the floor of any conversion)."""
    from schemas.codec import decode_any
    from services.sensor_bridge.recording import read_recording

    t0, c0 = time.perf_counter(), time.process_time()
    for rec in read_recording(path):
        decode_any(rec.payload, rec.key)
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--recording", type=Path, default=None, help="An flsight MCAP (default: record the demo)."
    )
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    from services.interop import convert

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rec = args.recording or record_demo(folder)
        out = folder / "fox.mcap"
        best = None
        floor = (float("inf"), float("inf"))
        for _ in range(max(1, args.repeats)):
            c0 = time.process_time()
            report = convert(rec, out, "foxglove")
            cpu = time.process_time() - c0
            if best is None or report.seconds < best[0].seconds:
                best = (report, cpu)
            floor = min(floor, read_and_decode(rec))
        report, cpu = best
        t0 = time.perf_counter()
        cli = [sys.executable, "-m", "services.cli", "mcap", "convert", str(rec), str(out)]
        subprocess.run([*cli, "--profile", "foxglove", "--quiet"], check=True, cwd=REPO, capture_output=True)
        cli_s = time.perf_counter() - t0
        size_in, size_out = rec.stat().st_size / 1e6, out.stat().st_size / 1e6

    span = report.span_s
    factor = report.realtime_factor or 0.0
    print(f"recording: {rec.name}, {report.total_in} messages, {size_in:.1f} MB, {span:.1f} s of mission")
    print(
        f"foxglove convert: best of {args.repeats}: {report.seconds:.3f} s wall, {cpu:.3f} s CPU -> "
        f"{factor:.0f}x real time ({'PASS' if factor >= FLOOR else 'FAIL'} >= {FLOOR:.0f}x); "
        f"{report.total_out} messages out, {size_out:.1f} MB"
    )
    print(
        f"read + decode only (the floor): best {floor[0]:.3f} s wall, {floor[1]:.3f} s CPU -> "
        f"{span / floor[0]:.0f}x real time"
    )
    print(f"CLI, fresh interpreter (imports included): {cli_s:.2f} s -> {span / cli_s:.0f}x real time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
