"""``flsight process`` against ``flsight demo``'s lockstep, on the same frames of a 10 Hz DIDSON recording.

Run: ``.venv/bin/python bench/bench_process.py`` (about 2 min on 2 cores; ``--rounds N``, ``--scenario``).

The wave-basin scenario (paper 001 V-A: DIDSON 512x96 at 10 Hz, 368 frames over 36.8 s) is recorded once
to MCAP through the live stack (``flsight demo --record``). Then, per round, side by side on the same
cores: ``flsight demo --replay`` (the demo's lockstep over the recording) and ``flsight process`` over the
same file, each the whole stack (every service its own process over a loopback Zenoh router). Reported
per run: the wall time from the command's start to its last output, the real-time factor (the
recording's span over that wall time), the CPU share the VM's host stole meanwhile (``/proc/stat``:
above 2 % the run measures the host, not the stack), and the ratio of the two commands.

The floor (issue 18): ``flsight process`` at least 20x real time on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_pipeline import STOLEN_MAX, cpu_times  # noqa: E402

FLOOR_X = 20.0


def _timed(cmd: list[str]) -> tuple[float, float, int]:
    steal0, total0 = cpu_times()
    t0 = time.monotonic()
    rc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True).returncode
    wall = time.monotonic() - t0
    steal1, total1 = cpu_times()
    return wall, (steal1 - steal0) / max(1, total1 - total0), rc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="wave-basin")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--cfg", action="append", default=[], help="SERVICE.KEY:VALUE for the process runs.")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-process-") as tmp:
        tmp = Path(tmp)
        rec = tmp / "rec.mcap"
        flsight = [sys.executable, "-m", "services.cli"]
        subprocess.run(
            [*flsight, "demo", "--scenario", args.scenario, "--out", str(tmp / "rec"), "--record", str(rec),
             "--quiet"], cwd=REPO, check=True,
        )  # fmt: skip
        from services.process import scan_file

        scan = scan_file(rec)
        span = scan.span_s
        print(f"recording: {scan.frames} frames over {span:.1f} s ({args.scenario})")
        print()
        print("| round | command | wall (s) | x real time | stolen | exit |")
        print("|---|---|---|---|---|---|")
        results: dict[str, list[float]] = {"demo": [], "process": []}
        for k in range(args.rounds):
            runs = {
                "demo": [*flsight, "demo", "--replay", str(rec), "--out", str(tmp / f"demo{k}"), "--quiet"],
                "process": [*flsight, "process", str(rec), "--out", str(tmp / f"proc{k}"), "--quiet"]
                + [a for c in args.cfg for a in ("--cfg", c)],
            }
            for name, cmd in runs.items():
                wall, stolen, rc = _timed(cmd)
                x = span / wall
                flag = "" if stolen <= STOLEN_MAX else " (host busy)"
                print(f"| {k + 1} | {name} | {wall:.1f} | {x:.2f} | {100 * stolen:.1f} %{flag} | {rc} |")
                if stolen <= STOLEN_MAX:
                    results[name].append(x)
            summary = json.loads((tmp / f"proc{k}" / "summary.json").read_text())
            if not summary["completed"]:
                print(f"process round {k + 1} incomplete: {summary['stopped']}")
        print()
        for name, xs in results.items():
            if xs:
                print(f"{name}: best {max(xs):.2f}x, worst {min(xs):.2f}x real time over {len(xs)} rounds")
        if results["process"] and results["demo"]:
            print(f"process / demo: {max(results['process']) / max(results['demo']):.2f}x")
        if results["process"]:
            met = max(results["process"]) >= FLOOR_X
            print(f"floor {FLOOR_X:g}x real time: {'met' if met else 'NOT met'} (best unstolen round)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
