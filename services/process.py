"""``flsight process``: recordings through the whole stack, into a map, triggers and a report.

Each sonar file is one dive (``--one-dive``: all of them together); navigation-only files (a DVL's PD0,
given among the files or with ``--nav``) join every dive, merged by stamp. A dive runs as the demo does
(:func:`services.stackrun.run_lockstep`): every service is its own process over a loopback Zenoh router
and the bridge plays the files in lockstep, so no frame is shed and the same files give the same
results. ``--jobs N`` runs N dives at once, each its own stack.

Before anything starts, every file is read once through the very source the bridge uses: its format,
its frames and navigation, its time span, and any damage (the reader's byte offset and reason). A damaged
file's whole part is still processed; the command then exits :data:`~services.exit_codes.BAD_INPUT`
naming the file, the byte and the reason. A file that is not a recording at all stops the command before
any stack starts.

Per dive, in its folder (``--out``, or ``--out/<sonar file stem>`` for several dives):
``summary.json`` (sources, frames, rejections by service and reason, mapper, triggers, tracker and
navigation figures, and ``origin``, the geodetic position of the map frame's (0, 0) where navigation has
one), ``report.md`` (with a fan image of a representative ping and the height map), ``triggers.json`` (one
entry per revision, with lat/lon where the origin is known), ``map.sqlite`` and ``export/`` (the map's
products, :func:`services.seafloor_mapper.products.export_map`).
"""

from __future__ import annotations

import json
import math
import sys
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError, FlsightError

from . import exit_codes
from .common.launcher import Launcher
from .stackrun import BusWatch, StackRun, prepare_outputs, progress, run_lockstep, trigger_records

__all__ = ["ProcessOptions", "FileScan", "scan_file", "plan_dives", "run_process"]

REPO = Path(__file__).resolve().parents[1]


@dataclass
class ProcessOptions:
    files: list[str]
    out: str | Path
    deploy: str | Path | None = None
    cfg: list[str] = field(default_factory=list)  # SERVICE.KEY:VALUE
    nav: list[str] = field(default_factory=list)
    one_dive: bool = False
    jobs: int = 1
    quiet: bool = False
    timeout_s: float = 3600.0


@dataclass
class FileScan:
    """What one file holds, read through the bridge's own source (``services.sensor_bridge.sources``)."""

    path: Path
    format: str
    messages: Counter = field(default_factory=Counter)  # per topic
    first_ns: int | None = None
    last_ns: int | None = None
    devices: set[str] = field(default_factory=set)
    error: str | None = None  # the reader's one-line reason (file, byte, what) if the file is damaged

    @property
    def frames(self) -> int:
        return int(self.messages.get("sonar/frame", 0))

    @property
    def span_s(self) -> float:
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) * 1e-9

    def as_dict(self) -> dict[str, Any]:
        return {
            "file": str(self.path),
            "format": self.format,
            "frames": self.frames,
            "messages": dict(sorted(self.messages.items())),
            "devices": sorted(self.devices),
            "span_s": round(self.span_s, 3),
            "first_stamp_ns": self.first_ns,
            "error": self.error,
        }


def scan_file(path: str | Path) -> FileScan:
    """Read ``path`` once, as the bridge will: an unreadable file (missing, not a recording) raises
    :class:`~schemas.errors.FlsightError`; a damaged one returns what was whole with ``error`` set."""
    from .sensor_bridge.readers import ReaderError, detect_format
    from .sensor_bridge.sources import FileSource, McapSource

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such file")
    fmt = detect_format(p)  # UnknownFormatError (a ReaderError) names the file
    scan = FileScan(p, fmt)
    source = McapSource(str(p)) if fmt == "mcap" else FileSource(str(p))
    try:
        for topic, msg in source.messages():
            scan.messages[topic] += 1
            stamp = msg.header.stamp_ns
            scan.first_ns = stamp if scan.first_ns is None else min(scan.first_ns, stamp)
            scan.last_ns = stamp if scan.last_ns is None else max(scan.last_ns, stamp)
            if topic == "sonar/frame":
                scan.devices.add(msg.device)
    except (ReaderError, FlsightError) as exc:
        scan.error = str(exc)
    return scan


@dataclass
class Dive:
    name: str
    files: list[FileScan]
    out: Path

    @property
    def frames(self) -> int:
        return sum(f.frames for f in self.files)


def plan_dives(scans: list[FileScan], nav: list[FileScan], out: Path, one_dive: bool) -> list[Dive]:
    """Sonar files become dives (one each, or one with ``one_dive``); files without a sonar frame join
    every dive as its navigation."""
    sonar = [s for s in scans if s.frames > 0]
    nav_only = [s for s in scans if s.frames == 0] + list(nav)
    if not sonar:  # navigation alone: its report says what navigation made of it, and that no map can be
        return [Dive(nav_only[0].path.stem, nav_only, out)]
    if one_dive or len(sonar) == 1:
        return [Dive(sonar[0].path.stem, sonar + nav_only, out)]
    stems = Counter(s.path.stem for s in sonar)
    dives = []
    for k, s in enumerate(sonar):
        name = s.path.stem if stems[s.path.stem] == 1 else f"{s.path.stem}-{k}"
        dives.append(Dive(name, [s, *nav_only], out / name))
    return dives


def _user_cfg(items: list[str], services: dict[str, Any]) -> dict[str, list[str]]:
    """``SERVICE.KEY:VALUE`` -> ``{SERVICE: ["--cfg", "KEY:VALUE"]}``; an unknown service is refused."""
    extra: dict[str, list[str]] = {}
    for item in items:
        head, sep, value = item.partition(":")
        service, dot, key = head.partition(".")
        if not (sep and dot and key):
            raise ConfigError(
                f"--cfg {item!r}: expected SERVICE.KEY:VALUE, e.g. seafloor_mapper.sonar_tilt_deg:12"
            )
        if service not in services:
            raise ConfigError(f"--cfg {item!r}: no service {service!r} in the deploy ({', '.join(services)})")
        extra.setdefault(service, []).extend(["--cfg", f"{key}:{value}"])
    return extra


def _origin(watch: BusWatch) -> dict[str, float] | None:
    """The geodetic position of the map frame's (0, 0), from the newest navigation state that has one."""
    with watch.lock:
        states = sorted(watch.nav.items())
    for _, m in reversed(states):
        lat, lon = getattr(m, "origin_lat_deg", None), getattr(m, "origin_lon_deg", None)
        if lat is not None and lon is not None:
            return {"lat_deg": float(lat), "lon_deg": float(lon)}
    return None


def _navigation_figures(watch: BusWatch) -> dict[str, Any]:
    with watch.lock:
        states = [m for _, m in sorted(watch.nav.items())]
    invalid = Counter(m.invalid_reason for m in states if not m.valid)
    figures: dict[str, Any] = {
        "states": len(states),
        "valid_states": sum(m.valid for m in states),
        "invalid_by_reason": dict(invalid.most_common()),
    }
    valid = [m for m in states if m.valid]
    if valid:
        last = valid[-1]
        cov = last.position_covariance
        figures["distance_travelled_m"] = round(float(last.distance_travelled_m), 3)
        figures["final_horizontal_sigma_m"] = round(math.sqrt(max(0.0, cov[0, 0] + cov[1, 1]) / 2.0), 4)
        alt = [m.altitude_m for m in valid if m.altitude_m is not None]
        figures["altitude_m"] = {"min": round(min(alt), 3), "max": round(max(alt), 3)} if alt else None
    h = watch.health.get("navigation")
    if h is not None:
        figures["rejected_inputs"] = dict(h.rejected)
        figures["stats"] = {k: v for k, v in h.stats.items() if not k.startswith("_")}
    return figures


def _services_figures(run: StackRun) -> dict[str, Any]:
    out = {}
    for name in run.launcher.children:
        h = run.watch.health.get(name)
        out[name] = {
            "restarts": run.launcher.children[name].restarts,
            "rejected": dict(h.rejected) if h else None,
            "shed_frames": sum(h.shed.values()) if h else None,
            "handler_errors": h.handler_errors if h else None,
            "last_error": h.last_error if h else None,
        }
        if name in run.launcher.failed:
            out[name]["failed"] = run.launcher.failed[name]
    return out


def _why_no_map(summary: dict[str, Any]) -> str:
    """The mapper's own reasons, biggest first, for a run that mapped nothing."""
    if not summary["frames"]:
        return "no sonar frame in these files (navigation only)"
    m = summary["services"].get("seafloor_mapper") or {}
    rejected = {k: v for k, v in (m.get("rejected") or {}).items() if v}
    nav = summary["navigation"].get("invalid_by_reason") or {}
    parts = []
    if rejected:
        parts.append("the mapper rejected " + ", ".join(f"{v} frames: {k}" for k, v in rejected.items()))
    if nav:
        parts.append("navigation states invalid: " + ", ".join(f"{v} {k}" for k, v in nav.items()))
    if m.get("last_error"):
        parts.append(f"last: {m['last_error']}")
    return "; ".join(parts) or "the mapper produced no point"


def process_dive(dive: Dive, opts: ProcessOptions, deploy: Path, label: str) -> dict[str, Any]:
    """One dive through the stack; writes its folder and returns its summary."""
    from .seafloor_mapper.products import export_map

    out = dive.out
    out.mkdir(parents=True, exist_ok=True)
    children = Launcher(deploy, host_router=False, on_line=lambda *_: None, validate=False).children
    extra: dict[str, list[str]] = {name: [] for name in children}
    for name, args in prepare_outputs(children, out).items():
        extra[name] += args
    for name, args in _user_cfg(opts.cfg, children).items():
        extra[name] += args
    files = [str(f.path.resolve()) for f in dive.files]
    source = ["source:file", f"file:{json.dumps(files[0])}"]
    if len(files) > 1:
        source.append(f"more_files:{json.dumps(files[1:])}")
    run = run_lockstep(
        deploy,
        source,
        extra,
        out / "services.log",
        label=label,
        frames_expected=dive.frames,
        timeout_s=opts.timeout_s,
        quiet=opts.quiet,
    )
    watch = run.watch
    origin = _origin(watch)
    summary: dict[str, Any] = {
        "dive": dive.name,
        "sources": [f.as_dict() for f in dive.files],
        "frames": dive.frames,
        "frames_published": run.published,
        "duration_s": round(run.duration_s, 2),
        "completed": run.completed,
        "stopped": run.stopped,
        "origin": origin,
        "services": _services_figures(run),
        "navigation": _navigation_figures(watch),
    }
    h = watch.health.get("seafloor_mapper")
    stats = h.stats if h else {}
    summary["mapper"] = {
        "frames": int(stats.get("frames", 0)),
        "rejected_frames": int(stats.get("rejected_frames", 0)),
        "points": int(stats.get("points", 0)),
    }
    triggers = trigger_records(watch.triggers, origin)
    (out / "triggers.json").write_text(json.dumps(triggers, indent=2) + "\n")
    summary["triggers"] = {
        "raised": len({t["trigger_id"] for t in triggers}),
        "events": len(triggers),
    }
    t = watch.health.get("obstacle_tracker")
    if t is not None:
        from .demo import tracker_results

        summary["tracker"] = tracker_results(t.stats)
    summary["fan_png"] = watch.fan.write(out / "fan.png", watch.keys.vehicle_id)
    summary["fan_ping"] = watch.fan.best_seq
    db = out / "map.sqlite"
    products = (
        export_map(db, out / "export", origin=origin, track=watch, triggers=watch.triggers)
        if db.exists()
        else None
    )
    summary["export"] = products
    summary["mapper"]["cells"] = products["cells"] if products else 0
    if not summary["mapper"]["points"]:
        summary["mapper"]["why_empty"] = _why_no_map(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "report.md").write_text(render_report(summary))
    return summary


def render_report(s: dict[str, Any]) -> str:
    state = "completed" if s["completed"] else f"INCOMPLETE ({s['stopped']})"
    lines = [
        f"# flsight process: {s['dive']}",
        "",
        f"{s['frames']} sonar frames in {s['duration_s']} s; run {state}.",
        "",
        "## Sources",
        "",
        "| file | format | frames | navigation messages | span (s) | damage |",
        "|---|---|---|---|---|---|",
    ]
    for f in s["sources"]:
        nav = ", ".join(f"{k} {v}" for k, v in f["messages"].items() if k != "sonar/frame") or "none"
        lines.append(
            f"| {Path(f['file']).name} | {f['format']} | {f['frames']} | {nav} | {f['span_s']} | "
            f"{f['error'] or ''} |"
        )
    o = s.get("origin")
    lines += [
        "",
        "Map frame origin: "
        + (
            f"{o['lat_deg']:.7f}, {o['lon_deg']:.7f} (WGS 84)"
            if o
            else "unknown (no position fix): local metres"
        ),
        "",
        "## Services",
        "",
        "| service | restarts | rejected (by reason) | shed frames | handler errors (last) |",
        "|---|---|---|---|---|",
    ]
    for name, v in s["services"].items():
        rej = ", ".join(f"{k} {n}" for k, n in (v["rejected"] or {}).items() if n) or "0"
        errors = f"{v['handler_errors']} ({v['last_error']})" if v["handler_errors"] else "0"
        lines.append(f"| {name} | {v['restarts']} | {rej} | {v['shed_frames']} | {errors} |")
    nav = s["navigation"]
    lines += ["", "## Navigation", "", f"- states: {nav['states']} ({nav['valid_states']} valid)"]
    if nav.get("invalid_by_reason"):
        lines.append("- invalid: " + ", ".join(f"{k} {v}" for k, v in nav["invalid_by_reason"].items()))
    if "distance_travelled_m" in nav:
        lines.append(f"- distance travelled: {nav['distance_travelled_m']} m")
        lines.append(f"- final horizontal σ: {nav['final_horizontal_sigma_m']} m")
    m = s["mapper"]
    lines += [
        "",
        "## Map",
        "",
        f"{m['points']} points, {m['cells']} cells from {m['frames']} frames "
        f"({m['rejected_frames']} rejected).",
    ]
    if m.get("why_empty"):
        lines += ["", f"**No map:** {m['why_empty']}."]
    ex = s.get("export") or {}
    if ex.get("heightmap_png"):
        lines += ["", f"![height map](export/{ex['heightmap_png']})"]
    if ex.get("files"):
        lines += ["", "Products in export/: " + ", ".join(ex["files"]) + "."]
    tr = s["triggers"]
    lines += [
        "",
        "## Triggers",
        "",
        f"{tr['raised']} raised ({tr['events']} events with revisions): triggers.json.",
    ]
    if s.get("tracker"):
        lines += ["", "## Obstacle tracker", "", f"- confirmed tracks: {s['tracker']['tracks_confirmed']}"]
    if s.get("fan_png"):
        lines += ["", f"Ping {s['fan_ping']}:", "", f"![sonar fan]({s['fan_png']})"]
    return "\n".join(lines) + "\n"


def run_process(opts: ProcessOptions) -> int:
    """The command: scan, plan, run each dive, write the folders; the exit code says how it went."""
    from .demo import DEFAULT_DEPLOY

    out = Path(opts.out)
    deploy = Path(opts.deploy) if opts.deploy else DEFAULT_DEPLOY
    if opts.jobs < 1:
        raise ConfigError(f"--jobs {opts.jobs}: must be at least 1")
    try:
        scans = [scan_file(f) for f in opts.files]
        nav = [scan_file(f) for f in opts.nav]
    except FlsightError as exc:  # not a recording at all: nothing runs
        print(f"flsight process: {exc}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    for s in [*scans, *nav]:
        progress(
            f"{s.path.name}: {s.format}, {s.frames} frames, {sum(s.messages.values()) - s.frames} navigation "
            f"messages over {s.span_s:.1f} s" + (f"; DAMAGED: {s.error}" if s.error else ""),
            opts.quiet,
        )
    dives = plan_dives(scans, nav, out, opts.one_dive)
    out.mkdir(parents=True, exist_ok=True)

    def one(k: int, dive: Dive) -> dict[str, Any]:
        label = f"process {dive.name}" + (f" ({k + 1}/{len(dives)})" if len(dives) > 1 else "")
        return process_dive(dive, opts, deploy, label)

    with ThreadPoolExecutor(max_workers=opts.jobs) as pool:
        summaries = list(pool.map(one, range(len(dives)), dives))
    if len(dives) > 1:
        index = [
            {
                "dive": s["dive"],
                "folder": str(d.out),
                "completed": s["completed"],
                "points": s["mapper"]["points"],
            }
            for s, d in zip(summaries, dives, strict=True)
        ]
        (out / "dives.json").write_text(json.dumps(index, indent=2) + "\n")
    damaged = [s for s in [*scans, *nav] if s.error]
    for s in damaged:
        print(f"flsight process: {s.error}", file=sys.stderr)
    for s, d in zip(summaries, dives, strict=True):
        state = "completed" if s["completed"] else f"INCOMPLETE: {s['stopped']}"
        mapped = f"{s['mapper']['points']} points, {s['triggers']['raised']} triggers"
        if not s["mapper"]["points"]:
            mapped += f" (no map: {s['mapper']['why_empty']})"
        progress(f"{d.name}: {state}; {mapped}; report in {d.out}/report.md", opts.quiet)
    if damaged:
        return exit_codes.BAD_INPUT
    return exit_codes.OK if all(s["completed"] for s in summaries) else exit_codes.INCOMPLETE
