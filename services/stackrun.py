"""One lockstep run of the whole vehicle stack, watched from a client session: what ``flsight demo``
(a simulated mission) and ``flsight process`` (recordings) share.

The launcher hosts a Zenoh router on a free loopback port and starts every service of the deploy file as
its own process; the bridge plays its source in ``lockstep`` (so no consumer sheds a frame and the same
input gives the same results); this process joins as a client, keeps what the services publish
(:class:`BusWatch`), waits until every service has processed the last frame and stops the stack.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import zenoh

from schemas.codec import decode
from schemas.errors import DecodeError
from schemas.health import Health
from schemas.keys import Keys
from schemas.nav import NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Detections, Flows, Tracks
from schemas.trigger import InspectionTrigger, MissionCommand, TriggerState

from .common.config import ZenohSettings
from .common.launcher import Launcher
from .common.session import open_session

__all__ = [
    "PER_PING_TOPIC",
    "BusWatch",
    "FanPicker",
    "StackRun",
    "free_port",
    "prepare_outputs",
    "progress",
    "run_lockstep",
    "trigger_records",
]

# per-ping output of each consumer: how the bridge and the watcher see its progress
PER_PING_TOPIC = {
    "navigation": "nav/state",
    "obstacle_tracker": "tracker/tracks",
    "seafloor_mapper": "mapper/scanline",
}
CAUGHT_UP_GRACE_S = 30.0  # after the bridge finished, how long consumers may go without progress


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def progress(msg: str, quiet: bool) -> None:
    if not quiet and msg:
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()


class FanPicker:
    """Keeps the ping with the most confirmed navigation-aided tracks, with its frame, detections and
    flows, for a report's fan picture (the topside dashboard's drawing). Until a ping has a confirmed
    track, the newest frame stands in (a recording may hold no obstacle at all)."""

    KEPT = 16

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.recent: dict[str, dict[int, Any]] = {"frame": {}, "detections": {}, "tracks": {}, "flows": {}}
        self.best: dict[str, Any] = {}
        self.best_seq: int | None = None
        self.best_score = 0
        self.frames = 0

    def on(self, what: str, cls: type, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), cls, str(sample.key_expr))
        except DecodeError:
            return
        seq = m.header.seq if what == "frame" else m.ping_seq
        with self.lock:
            if seq == self.best_seq:
                self.best[what] = m
            kept = self.recent[what]
            kept[seq] = m
            while len(kept) > self.KEPT:
                kept.pop(next(iter(kept)))
            if what == "frame":
                self.frames += 1
                if self.best_score == 0 and self.frames % 25 == 1:  # a representative ping, until tracks
                    self.best_seq, self.best = seq, {"frame": m}
            if what == "tracks":
                score = sum(t.status == "confirmed" and t.model == "nav_aided" for t in m.tracks)
                if score > self.best_score and seq in self.recent["frame"]:
                    self.best_score, self.best_seq = score, seq
                    self.best = {k: v.get(seq) for k, v in self.recent.items()}

    def write(self, path: Path, vehicle_id: str) -> str | None:
        from .topside.render import fan_picture
        from .topside.state import FrameBundle

        with self.lock:
            b = dict(self.best)
        if b.get("frame") is None:
            return None
        bundle = FrameBundle(vehicle_id, b["frame"], b.get("detections"), b.get("tracks"), b.get("flows"))
        cv2.imwrite(str(path), fan_picture(bundle, 640))
        return path.name


class BusWatch:
    """Collects, from a client session, what the stack publishes."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.fan = FanPicker()
        self.lock = threading.Lock()
        self.nav: dict[int, NavState] = {}
        self.triggers: list[InspectionTrigger] = []
        self.states: list[TriggerState] = []  # the approach-and-inspect transitions, as published
        self.commands: list[MissionCommand] = []
        self.health: dict[str, Health] = {}
        self.alive: set[str] = set()
        self.rejected = 0
        self.session: Any = None  # the run's client session, once it is open

    def on_nav(self, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), NavState, str(sample.key_expr))
        except DecodeError:
            self.rejected += 1
            return
        if m.ping_seq is None:  # a DVL track state, not one of the pings
            return
        with self.lock:
            self.nav[m.ping_seq] = m

    def on_trigger(self, sample: zenoh.Sample) -> None:
        self.on_typed(sample, InspectionTrigger, self.triggers)

    def on_typed(self, sample: zenoh.Sample, cls: type, into: list) -> None:
        """A message of ``cls`` kept in ``into`` (one that does not decode is counted in ``rejected``)."""
        try:
            m = decode(sample.payload.to_bytes(), cls, str(sample.key_expr))
        except DecodeError:
            self.rejected += 1
            return
        with self.lock:
            into.append(m)

    def trigger_caught_up(self) -> bool:
        """The trigger has taken every scan line the mapper published (on its grid, or refused: its ping's
        navigation beyond the trigger's limits) and looked at the map after the last one it kept."""
        mapper, trig = self.health.get("seafloor_mapper"), self.health.get("detection_trigger")
        if trig is None:
            return False
        lines = mapper.messages_out.get(self.keys.mapper_scanline, 0) if mapper else 0
        kept = trig.stats.get("lines", 0.0)
        refused = trig.stats.get("refused_lines", 0.0)
        return kept + refused == lines and trig.stats.get("evaluated_lines") == kept

    def trigger_progress(self) -> tuple:
        """The trigger's scan-line counters (kept, refused, evaluated): they change while it works."""
        trig = self.health.get("detection_trigger")
        if trig is None:
            return ()
        return tuple(trig.stats.get(k) for k in ("lines", "refused_lines", "evaluated_lines"))

    def on_health(self, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), Health, str(sample.key_expr))
        except DecodeError:
            self.rejected += 1
            return
        with self.lock:
            self.health[m.service] = m

    def on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)


@dataclass
class StackRun:
    """What one lockstep run left: the watcher's collection, the launcher (its children, restarts and
    failures), the consumers the bridge paced on, and how it ended."""

    watch: BusWatch
    launcher: Launcher
    consumers: dict[str, str]
    completed: bool
    published: int
    duration_s: float
    stopped: str | None = None  # why the run stopped early: a configuration error, a timeout, an input error
    extra: dict[str, Any] = field(default_factory=dict)


def prepare_outputs(services: list[str] | dict[str, Any], out: Path) -> dict[str, list[str]]:
    """The settings that put a run's databases in ``out`` (fresh: stale ones are removed, so that the same
    input gives the same results) and make its per-ping outputs reproducible, as command-line arguments
    per service: ``out/map.sqlite``, ``out/triggers.sqlite``, ``out/nav.sqlite``."""
    db_path, trigger_db, nav_state = out / "map.sqlite", out / "triggers.sqlite", out / "nav.sqlite"
    for stale in [*out.glob("map.sqlite*"), *out.glob("triggers.sqlite*"), *out.glob("nav.sqlite*")]:
        stale.unlink()
    args: dict[str, list[str]] = {}
    if "detection_trigger" in services:
        args["detection_trigger"] = [
            "--cfg",
            f"db_path:{trigger_db.resolve()}",
            "--cfg",
            f"map_db_path:{db_path.resolve()}",  # a restarted trigger rebuilds its grid from the map
            "--cfg",
            "scenario.return_mode:immediate",
            "--cfg",
            "update_period_s:0.5",
        ]
    if "navigation" in services:
        # one state per ping, interpolated: the live stack's extrapolated state first (publish_now) would
        # pair a ping with whichever state its consumers saw first, which the same input need not repeat;
        # its durable state in this run's folder, never the deploy file's (two runs at once: one file)
        # and a ping waits for the samples after it (the lockstep bridge always sends them) for up to 3 s
        # of wall time, not the live stack's 0.5 s: under load a starved bridge took longer than that and
        # the same input gave 2 extrapolated states in one run, 0 in the next (test_demo's
        # reproducibility). The simulator's navigation runs on past the last ping (NAV_TAIL_S), and a
        # recording's header navigation is stamped with its frame, so the end of a run waits no longer.
        args["navigation"] = ["--cfg", "publish_now:false", "--cfg", "hold_max_s:3"]
        args["navigation"] += ["--cfg", f"state_path:{nav_state.resolve()}"]
    if "seafloor_mapper" in services:
        # one transaction per scan line: each is published as soon as it is durable, which is what the
        # lockstep bridge waits on (the deployed default batches 20 lines or 0.5 s)
        args["seafloor_mapper"] = ["--cfg", f"db_path:{db_path.resolve()}", "--cfg", "commit_every_lines:1"]
    return args


def trigger_records(triggers: list[InspectionTrigger], origin: dict[str, float] | None = None) -> list[dict]:
    """``triggers.json``: one entry per revision, in the order published; with the map frame's geodetic
    ``origin`` (``{lat_deg, lon_deg}``) each entry also has the object's latitude and longitude."""
    geo = None
    if origin is not None:
        from .common.geodesy import GeoOrigin

        geo = GeoOrigin(origin["lat_deg"], origin["lon_deg"])
    records = []
    for t in triggers:
        r = {
            "trigger_id": t.trigger_id,
            "object_id": t.object_id,
            "revision": t.revision,
            "stamp_ns": t.header.stamp_ns,
            "position_ned_m": [round(float(x), 4) for x in t.position_ned_m],
            "height_m": round(t.height_m, 4),
            "height_sigma_m": round(t.height_sigma_m, 4),
            "position_sigma_m": round(t.position_sigma_m, 4),
            "footprint_m": [round(float(x), 4) for x in t.footprint_m],
            "support_scanlines": t.support_scanlines,
        }
        if geo is not None:
            lat, lon = geo.to_geodetic(t.position_ned_m[0], t.position_ned_m[1])
            r["lat_deg"], r["lon_deg"] = round(float(lat), 8), round(float(lon), 8)  # 8 decimals: 1 mm
        records.append(r)
    return records


def _eta(published: int, expected: int | None, elapsed: float) -> str:
    if not expected or published <= 0 or published >= expected:
        return ""
    left = (expected - published) * elapsed / published
    return f", ETA {left:.0f} s" if left < 120 else f", ETA {left / 60:.1f} min"


def run_lockstep(
    deploy: str | Path,
    source_cfg: list[str],
    extra: dict[str, list[str]],
    log_path: Path,
    *,
    label: str,
    frames_expected: int | None,
    timeout_s: float,
    quiet: bool,
    record: str | Path | None = None,
    record_meta: dict[str, str] | None = None,
    on_tick: Callable[[BusWatch], None] | None = None,
    pace_also: dict[str, str] | None = None,
) -> StackRun:
    """Run every service of ``deploy`` with the bridge in lockstep over ``source_cfg`` (bridge settings
    as ``key:value``) and ``extra`` command-line arguments per service, until every consumer processed
    the last frame the bridge published, a service failed on its configuration, or ``timeout_s``.

    ``frames_expected``: the frames the source holds (``None`` when unknown); a run completes when the
    bridge published that many and every consumer caught up. ``pace_also``: further lockstep consumers
    (service → per-ping topic, "" for its health alone: the trigger whose commands the vehicle flies).
    Each service's log lines go to
    ``log_path``. A progress line (frames, rate, ETA) goes to stderr unless ``quiet``.
    """
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    lock = threading.Lock()
    log_file = None

    def on_line(name: str, line: str) -> None:
        with lock:
            log_file.write(f"[{name}] {line}\n")
            log_file.flush()

    # which services run (their settings are checked below, with the arguments added here)
    probe = Launcher(
        deploy, router_listen=[endpoint], host_router=False, on_line=lambda *_: None, validate=False
    )
    consumers = {n: t for n, t in PER_PING_TOPIC.items() if n in probe.children}
    consumers.update({n: t for n, t in (pace_also or {}).items() if n in probe.children})
    empty = "''"  # a consumer paced on its health alone
    pace = "{" + ", ".join(f"{n}: {t or empty}" for n, t in consumers.items()) + "}"
    common = ["--cfg", "health_period_s:0.25"]
    args = {name: [*common, *extra.get(name, [])] for name in probe.children}
    args["sensor_bridge"] = (
        common
        + [
            # one fresh dive into fresh databases: its pings are numbered from 0, as the report shows
            a
            for item in [*source_cfg, "rate:lockstep", f"pace_on:{pace}", "seq_base:0"]
            for a in ("--cfg", item)
        ]
        + extra.get("sensor_bridge", [])
    )
    # a bad setting refuses the run here (ConfigError naming every bad service), before anything runs
    launcher = Launcher(deploy, router_listen=[endpoint], extra_args=args, on_line=on_line)
    log_file = Path(log_path).open("w")
    keys = Keys(launcher.spec.vehicle_id)
    watch = BusWatch(keys)
    started = time.monotonic()
    launcher.start_router()
    session = open_session(ZenohSettings(mode="client", connect=[endpoint]))
    watch.session = session  # an on_tick callback may publish (a test acting as the operator)
    completed, stopped, published = False, None, 0
    recorder = None
    try:
        # every subscription of this process is in place before the first service starts
        subs = [
            session.declare_subscriber(keys.nav_state, watch.on_nav),
            session.declare_subscriber(keys.trigger_event, watch.on_trigger),
            session.declare_subscriber(
                keys.trigger_state, lambda x: watch.on_typed(x, TriggerState, watch.states)
            ),
            session.declare_subscriber(
                keys.cmd_approach, lambda x: watch.on_typed(x, MissionCommand, watch.commands)
            ),
            session.declare_subscriber(f"{keys.prefix}/status/*", watch.on_health),
            session.liveliness().declare_subscriber(f"{keys.prefix}/health/*", watch.on_token, history=True),
        ]
        for what, key, cls in (
            ("frame", keys.sonar_frame, SonarFrame),
            ("detections", keys.tracker_detections, Detections),
            ("tracks", keys.tracker_tracks, Tracks),
            ("flows", keys.tracker_flow, Flows),
        ):
            subs.append(session.declare_subscriber(key, lambda x, w=what, c=cls: watch.fan.on(w, c, x)))
        if record:
            from .sensor_bridge.recorder import BusRecorder

            meta = {"vehicle_id": keys.vehicle_id, **(record_meta or {})}
            recorder = BusRecorder(session, keys, record, meta)
        launcher.start_services()
        deadline = started + timeout_s
        last_line, last_print, finished_at = "", 0.0, time.monotonic()
        last_progress: tuple = ()
        stopped = "timeout"
        while time.monotonic() < deadline:
            launcher.poll()
            if launcher.failed:  # a service exited on a configuration error: the run cannot complete
                stopped = f"{', '.join(launcher.failed)} failed on a configuration error"
                progress(f"{label}: {stopped}", quiet)
                break
            with watch.lock:
                bridge = watch.health.get("sensor_bridge")
                done_bridge = bridge is not None and bridge.state == "finished"
                published = bridge.messages_out.get(keys.sonar_frame, 0) if bridge else 0
                seen = {
                    n: watch.health[n].last_input_seq.get(keys.sonar_frame, -1) if n in watch.health else -1
                    for n in consumers
                }
                # a frame seen may still wait for its state (the tracker's and mapper's figures lack it)
                waiting = sum(h.stats.get("frames_waiting_for_state", 0.0) for h in watch.health.values())
                n_nav = len(watch.nav)
            if on_tick is not None:
                on_tick(watch)
            elapsed = time.monotonic() - started
            of = f"/{frames_expected}" if frames_expected else ""
            line = (
                f"{label}: frames {published}{of}, nav states {n_nav}, "
                f"services up {len(watch.alive)}/{len(launcher.children)}"
                f"{_eta(published, frames_expected, elapsed)}"
            )
            if line != last_line and time.monotonic() - last_print > 1.0:
                progress(line, quiet)
                last_line, last_print = line, time.monotonic()
            if done_bridge:
                # the grace runs from the last progress any consumer made: a trigger working through a
                # long dive's scan lines after the bridge finished is slow, not stuck
                now_progress = (tuple(seen.values()), waiting, n_nav, watch.trigger_progress())
                if now_progress != last_progress:
                    last_progress, finished_at = now_progress, time.monotonic()
                caught_up = (
                    all(s >= published - 1 for s in seen.values())
                    and waiting == 0
                    and ("navigation" not in consumers or n_nav >= published)
                    and ("detection_trigger" not in launcher.children or watch.trigger_caught_up())
                )
                if caught_up or time.monotonic() - finished_at > CAUGHT_UP_GRACE_S:
                    completed = caught_up and (frames_expected is None or published == frames_expected)
                    if not caught_up:
                        stopped = f"consumers made no progress for {CAUGHT_UP_GRACE_S:.0f} s"
                    elif not completed:
                        stopped = f"the bridge published {published} of {frames_expected} frames"
                    else:
                        stopped = None
                    if bridge.handler_errors:  # the source stopped on its input (what was whole went out)
                        completed, stopped = False, f"the source failed: {bridge.last_error}"
                    break
            else:
                finished_at = time.monotonic()
            time.sleep(0.1)
        for s in subs:
            s.undeclare()
    finally:
        if recorder is not None:
            recorder.close()
        session.close()
        launcher.shutdown()
        log_file.close()
    progress("", quiet)
    return StackRun(watch, launcher, consumers, completed, published, time.monotonic() - started, stopped)
