"""``flsight process`` against ``flsight demo``'s lockstep, on the same frames of a 10 Hz DIDSON recording.

Run: ``.venv/bin/python bench/bench_process.py`` (about 1 min a round on 2 cores; ``--rounds N``,
``--scenario``).

The wave-basin scenario (paper 001 V-A: DIDSON 512x96 at 10 Hz, 368 frames over 37.3 s) is recorded once
to MCAP through the live stack (``flsight demo --record``). Then, per round, side by side on the same
cores: ``flsight demo --replay`` (the demo's lockstep over the recording) and ``flsight process`` over the
same file, each the whole stack (every service its own process over a loopback Zenoh router). Reported
per run: the wall time from the command's start to its exit, the real-time factor (the recording's span
over that wall time), the CPU share the VM's host stole meanwhile (``/proc/stat``: above 2 % the run
measures the host, not the stack), and the ratio of the two commands.

Where the wall time goes, per run, from the services' own log lines (``services.log``, millisecond stamps)
and the CPU clock of every process of the command's tree (``/proc/<pid>/stat``, sampled every 50 ms):

* **start**: from the command's start to the last service's ``up`` line (the lockstep bridge publishes
  its first frame once its consumers are up): the scan of the file, the launcher's check of every
  service's settings, the router, and each service's interpreter, imports and setup;
* **stream**: from there to the bridge's ``source finished`` line, with its rate (frames/s, and as a
  real-time factor) and the CPU every process spent in it, per ping (the command's own process hosts
  the Zenoh router and the watcher);
* **end**: from there to the command's exit: the wait until every consumer has reported the last ping,
  the services' exit, and (``process``) the map's export and the report.

The floor (issue 18): ``flsight process`` at least 20x real time on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.bench_pipeline import STOLEN_MAX, cpu_times  # noqa: E402

FLOOR_X = 20.0
SAMPLE_S = 0.05
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01
_STAMP = re.compile(r"^\[(\w+)\] (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) \w+ \S+: (.*)$")


def _proc_table() -> dict[int, tuple[int, float]]:
    """pid -> (parent pid, utime + stime in s) of every process (Linux ``/proc``)."""
    out = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                rest = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            out[int(d)] = (int(rest[1]), (int(rest[11]) + int(rest[12])) * TICK_S)
    return out


def _name(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "?"
    if "-m" in argv and argv.index("-m") + 1 < len(argv):
        module = argv[argv.index("-m") + 1]
        return "command (router, watcher)" if module == "services.cli" else module.removeprefix("services.")
    return " ".join(argv[:2])[:40]


class TreeCpu:
    """Samples the CPU clock of a process and all its descendants every ``SAMPLE_S`` until stopped."""

    def __init__(self, root: int) -> None:
        self.root, self.names = root, {}
        self.series: list[tuple[float, dict[int, float]]] = []  # (wall clock, pid -> cpu s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            table = _proc_table()
            tree, grew = {self.root}, True
            while grew:
                grew = False
                for pid, (ppid, _) in table.items():
                    if ppid in tree and pid not in tree:
                        tree.add(pid)
                        grew = True
            now = time.time()
            cpu = {pid: table[pid][1] for pid in tree if pid in table}
            for pid in cpu:
                if self.names.get(pid, "?") in ("?",) or self.names[pid].startswith("/"):
                    self.names[pid] = _name(pid)
            self.series.append((now, cpu))
            self._stop.wait(SAMPLE_S)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def at(self, t: float) -> dict[int, float]:
        """Each process's CPU seconds at wall time ``t`` (the last sample before it; exited processes
        keep their last value)."""
        last: dict[int, float] = {}
        for ts, cpu in self.series:
            if ts > t:
                break
            last.update(cpu)
        return last

    def total(self) -> dict[int, float]:
        return self.at(float("inf"))


def _log_marks(log: Path) -> tuple[float | None, float | None]:
    """(the last service's ``up`` line, the bridge's ``source finished`` line), as wall-clock times."""
    up, finished = None, None
    for line in log.read_text(errors="replace").splitlines():
        m = _STAMP.match(line)
        if not m:
            continue
        t = datetime.strptime(m.group(2), "%Y-%m-%d %H:%M:%S,%f").timestamp()
        if re.match(r"\w+ up \(vehicle", m.group(3)):
            up = t if up is None else max(up, t)
        elif m.group(1) == "sensor_bridge" and m.group(3).startswith("source finished"):
            finished = t
    return up, finished


def _timed(cmd: list[str], out: Path, frames: int) -> dict:
    steal0, total0 = cpu_times()
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tree = TreeCpu(proc.pid)
    rc = proc.wait()
    t1 = time.time()
    tree.stop()
    steal1, total1 = cpu_times()
    r = {"wall": t1 - t0, "stolen": (steal1 - steal0) / max(1, total1 - total0), "rc": rc, "cpu": {}}
    up, finished = _log_marks(out / "services.log")
    r["cpu_total"] = sum(tree.total().values())
    if up is None or finished is None or finished <= up:
        return r
    r["start"], r["stream"], r["end"] = up - t0, finished - up, t1 - finished
    a, b = tree.at(up), tree.at(finished)
    for pid, cpu in b.items():
        name = tree.names.get(pid, "?")
        r["cpu"][name] = r["cpu"].get(name, 0.0) + (cpu - a.get(pid, 0.0)) / frames
    return r


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="wave-basin")
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--recording", help="An MCAP recording to use instead of recording the scenario.")
    p.add_argument("--only", choices=["demo", "process"], help="Run one of the two commands only.")
    p.add_argument("--cfg", action="append", default=[], help="SERVICE.KEY:VALUE for the process runs.")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-process-") as tmp:
        tmp = Path(tmp)
        rec = Path(args.recording) if args.recording else tmp / "rec.mcap"
        flsight = [sys.executable, "-m", "services.cli"]
        if not args.recording:
            subprocess.run(
                [*flsight, "demo", "--scenario", args.scenario, "--out", str(tmp / "rec"), "--record",
                 str(rec), "--quiet"], cwd=REPO, check=True,
            )  # fmt: skip
        from services.process import scan_file

        scan = scan_file(rec)
        span = scan.span_s
        print(f"recording: {scan.frames} frames over {span:.1f} s ({args.scenario}); load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")  # fmt: skip
        print()
        print("| round | command | wall (s) | x real time | start (s) | stream (s) | frames/s (x real time) "
              "| end (s) | CPU a ping (ms) | stolen | exit |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        results: dict[str, list[float]] = {"demo": [], "process": []}
        per_ping: dict[str, list[dict[str, float]]] = {"demo": [], "process": []}
        for k in range(args.rounds):
            runs = {
                "demo": [*flsight, "demo", "--replay", str(rec), "--out", str(tmp / f"demo{k}"), "--quiet"],
                "process": [*flsight, "process", str(rec), "--out", str(tmp / f"proc{k}"), "--quiet"]
                + [a for c in args.cfg for a in ("--cfg", c)],
            }
            for name, cmd in runs.items():
                if args.only and name != args.only:
                    continue
                r = _timed(cmd, tmp / f"{'demo' if name == 'demo' else 'proc'}{k}", scan.frames)
                x = span / r["wall"]
                flag = "" if r["stolen"] <= STOLEN_MAX else " (host busy)"
                if "stream" in r:
                    rate = scan.frames / r["stream"]
                    xs = rate / scan.frames * span
                    cpu = 1000 * sum(r["cpu"].values())
                    stream = f"{r['stream']:.1f} | {rate:.0f} ({xs:.1f}x)"
                    phases = f"{r['start']:.1f} | {stream} | {r['end']:.1f} | {cpu:.1f}"
                    per_ping[name].append(r["cpu"])
                else:
                    phases = "? | ? | ? | ? | ?"
                print(f"| {k + 1} | {name} | {r['wall']:.1f} | {x:.2f} | {phases} | {100 * r['stolen']:.1f} %"
                      f"{flag} | {r['rc']} |")  # fmt: skip
                if r["stolen"] <= STOLEN_MAX:
                    results[name].append(x)
            if args.only != "demo":
                summary = json.loads((tmp / f"proc{k}" / "summary.json").read_text())
                if not summary["completed"]:
                    print(f"process round {k + 1} incomplete: {summary['stopped']}")
        for name, rows in per_ping.items():
            if not rows:
                continue
            print()
            print(f"{name}: CPU a ping in the stream phase (ms), per process, each round")
            print()
            names = sorted({n for r in rows for n in r}, key=lambda n: -sum(r.get(n, 0) for r in rows))
            for n in names:
                print(f"| {n} | " + " | ".join(f"{1000 * r.get(n, 0.0):.2f}" for r in rows) + " |")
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
