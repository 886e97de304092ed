"""The topside monitor: watches every vehicle over a link that drops, and serves a dashboard on localhost.

``flsight monitor --connect tls/auv1.local:7448 --deploy deploy/topside.yaml`` (or
``python -m services.topside``). It never publishes data into a vehicle: it subscribes, queries and
reads liveliness (all a watcher's credentials allow); with an operator's credentials it may also put
operator commands (acknowledge, veto, abort) on ``flsight/<vehicle_id>/cmd/operator``.

What crosses the link, and how it copes with losing it:

- subscriptions: sonar frames, tracker detections/flows/tracks/alerts, navigation state, trigger
  events and scenario state, and each service's Health (``status/<service>``). Not the mapper's scan
  lines: the map is fetched as one grid every ``map_period_s`` (``mapper/map?grid``), so a map missed
  while the link was down costs one query, not a replay;
- every ``poll_period_s`` a liveliness query per vehicle (``health/*``): its round trip is the link's
  latency, its answer says which services are up (a token that vanished while the link was down is
  seen as soon as it is back), and no answer means the link is down;
- then a trigger-store query ``trigger/store?since=N`` where N is the highest store sequence number
  below which the monitor has every trigger: whatever was raised while the link was down arrives
  once, and a trigger heard both live and from the store is one row (:mod:`.state`).

Given a live sink (``flsight monitor --foxglove``: :mod:`services.interop.foxglove_live`, built by the
command and handed in, so the monitor imports nothing of interop), every message received, and the
polled map grid, also goes to it: Foxglove, through foxglove-sdk's WebSocket server.

Downsampling for a slow link happens twice: the vehicle router sends sonar frames to topside links at
most ``sonar_frame_hz`` (its ``topside_link`` settings, ``services.common.config.TopsideLinkSettings``),
and the monitor keeps every ``frame_every``-th frame it receives and serves it as a JPEG of
``jpeg_quality`` and ``fan_px``.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from typing import Any, Literal

import zenoh
from pydantic import Field, model_validator

from schemas.base import ID_MAX_LEN, ID_PATTERN
from schemas.codec import decode, encode, encoding_of
from schemas.errors import DecodeError
from schemas.keys import ROOT, Keys, check_id, schema_for_key, vehicle_of_key
from schemas.mapping import MapGrid
from schemas.trigger import InspectionTrigger, OperatorCommand, TriggerStatus

from ..common.config import ServiceSettings
from ..common.session import open_session
from .render import encode_jpeg, fan_picture, map_picture
from .state import FleetState
from .web import Dashboard, DashboardSettings

__all__ = ["MonitorSettings", "Monitor", "main", "WATCHED_TOPICS"]

log = logging.getLogger("flsight.topside")

# what the dashboard shows, per vehicle (the mapper's scan lines are left on the vehicle: see module doc)
WATCHED_TOPICS = (
    "sonar/frame",
    "tracker/detections",
    "tracker/flow",
    "tracker/tracks",
    "tracker/alert",
    "nav/state",
    "trigger/event",
    "trigger/state",
    "trigger/status",
)


class MonitorSettings(ServiceSettings, DashboardSettings):
    """Settings of the topside monitor (`flsight monitor`)."""

    vehicle_id: str = Field("*", description="Vehicle to watch, or '*' for every vehicle on the link.")
    web_host: str = Field(
        "127.0.0.1",
        description="Address the dashboard listens on: loopback, unless web_tls_cert, web_tls_key and "
        "web_secret_file are set (HTTPS and a login; services.topside.web).",
    )
    web_port: int = Field(8765, ge=0, le=65535, description="Port of the dashboard (0: any free port).")
    refresh_s: float = Field(1.0, gt=0, le=60, description="How often the page asks for the state (s).")
    frame_every: int = Field(1, ge=1, le=1000, description="Keep every Nth sonar frame received.")
    jpeg_quality: int = Field(75, ge=10, le=100, description="JPEG quality of the fan picture.")
    fan_px: int = Field(640, ge=64, le=4096, description="Longer side of the fan picture (pixels).")
    flow_gain: float = Field(
        10.0,
        gt=0,
        le=100,
        description="Magnification of the flow arrows (one ping of motion is a few pixels).",
    )
    map_px: int = Field(640, ge=128, le=4096, description="Longer side of the map picture (pixels).")
    poll_period_s: float = Field(1.0, gt=0, le=60, description="Liveliness and trigger-store queries (s).")
    map_period_s: float = Field(3.0, gt=0, le=600, description="Map grid query period (s).")
    map_max_cells: int = Field(
        4096,
        ge=64,
        description="Ask the mapper for at most this many cells (it coarsens the grid by block maximum): "
        "the reply must fit a slow link (4096 cells: 32 kB; tests/integration/test_link_cut.py).",
    )
    map_max_rtt_ms: float = Field(
        500.0,
        gt=0,
        description="Fetch the map only while the link's round trip is below this (ms). For the topside's "
        "own sake: the poll loop waits for each reply in turn, and over a congested link a map grid "
        "arrives late or is dropped, holding the liveliness and trigger-store polls up to "
        "query_timeout_s and spending link capacity the live streams need. Not for the vehicle's: its "
        "router sends every reply to topside droppable (TopsideLinkSettings.never_block), and "
        "tests/integration/test_link_cut.py fetches the map over a slow link with this gate off.",
    )
    query_timeout_s: float = Field(2.0, gt=0, le=60, description="A query unanswered this long failed.")
    gap_s: float = Field(2.0, gt=0, description="A silence longer than this on a link is a gap (s).")
    link_down_s: float = Field(3.0, gt=0, description="Nothing for this long: the link is down (s).")
    role: Literal["auto", "operator", "watcher"] = Field(
        "auto",
        description="operator: show acknowledge/veto; auto: operator when logged in as one of "
        "operator_users, else watcher. The vehicle's access control decides what is accepted.",
    )
    operator_users: list[str] = Field(["operator"], description="User names that are operators.")
    operator_name: str = Field(
        "operator",
        min_length=1,
        max_length=ID_MAX_LEN,
        pattern=ID_PATTERN,
        description="Operator identity in commands when not logged in (an id: letters, digits, '_', '-').",
    )
    web_root: str | None = Field(None, description="Serve the page from this folder (development).")
    web_hosts: list[str] = Field(
        default_factory=list,
        description="Host names the dashboard answers to besides localhost, 127.0.0.1 and web_host "
        "(e.g. the ship machine's name behind a reverse proxy); any other Host header is refused, so a "
        "web page cannot reach the dashboard by rebinding its own name to this machine.",
    )

    @model_validator(mode="after")
    def _fleet_named(self) -> MonitorSettings:
        sec = self.zenoh.security
        if sec is not None and sec.tls is not None and sec.vehicles is None:
            raise ValueError(
                "zenoh.security.vehicles must list the fleet when the monitor dials over TLS: without it "
                "any vehicle's router could feed it another vehicle's data and receive that vehicle's "
                "commands (deploy/topside.yaml)"
            )
        if sec is not None and sec.vehicles is not None and self.vehicle_id not in ("*", *sec.vehicles):
            raise ValueError(f"vehicle_id {self.vehicle_id!r} is not among zenoh.security.vehicles")
        return self


class Monitor:
    """The monitor process: Zenoh session, poller thread and web server around a :class:`FleetState`."""

    def __init__(self, settings: MonitorSettings, live: Any | None = None) -> None:
        """``live``: a sink with ``offer(key, msg)`` and ``close()`` that gets every decoded message and map
        grid (:class:`services.interop.foxglove_live.FoxgloveLive`), closed with the monitor; None: none."""
        self.settings = settings
        self.live = live
        self.keys = Keys(settings.vehicle_id)
        self.state = FleetState(
            frame_every=settings.frame_every, gap_s=settings.gap_s, link_down_s=settings.link_down_s
        )
        creds = settings.zenoh.security.credentials if settings.zenoh.security else None
        self.user = creds.user if creds else None
        if settings.role == "auto":
            self.role = "operator" if self.user in settings.operator_users else "watcher"
        else:
            self.role = settings.role
        self.operator = self.user or settings.operator_name
        self.session: zenoh.Session | None = None
        self.stop = threading.Event()
        self.commands_sent = 0
        self._entities: list[Any] = []
        self._cache: dict[tuple[str, str], tuple[Any, bytes]] = {}
        self._cache_lock = threading.Lock()
        self.web: Dashboard | None = None
        self._next_map = 0.0

    # ------------------------------------------------------------------ zenoh side

    def start(self) -> None:
        self.session = open_session(self.settings.zenoh)
        for topic in WATCHED_TOPICS:
            self._entities.append(self.session.declare_subscriber(self.keys.topic(topic), self._on_sample))
        self._entities.append(
            self.session.declare_subscriber(f"{self.keys.prefix}/status/*", self._on_sample)
        )
        self._entities.append(
            self.session.liveliness().declare_subscriber(
                f"{self.keys.prefix}/health/*", self._on_token, history=True
            )
        )
        self.web = Dashboard(self)
        self.web.start()
        threading.Thread(target=self._poll_loop, name="monitor-poll", daemon=True).start()
        log.info("dashboard at %s (role %s)", self.url, self.role)

    @property
    def url(self) -> str:
        assert self.web is not None
        return self.web.url

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        now = time.monotonic()
        vid = vehicle_of_key(key)
        if vid is None:
            return
        self.state.on_rx(vid, len(payload), now)
        cls = schema_for_key(key)
        if cls is None:
            self.state.on_reject("unknown_key", f"{key}: no schema is published there")
            return
        try:
            msg = decode(payload, cls, key)
        except DecodeError as exc:
            self.state.on_reject(exc.reason, str(exc))
            log.warning("%s", exc)
            return
        self.state.on_message(key, msg, now)
        if self.live is not None:
            self.live.offer(key, msg)

    def _on_token(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) == 4 and parts[0] == ROOT and parts[2] == "health":
            alive = sample.kind == zenoh.SampleKind.PUT
            self.state.on_liveliness(parts[1], parts[3], alive, time.monotonic())

    def _poll_loop(self) -> None:
        while not self.stop.wait(self.settings.poll_period_s):
            try:
                self.poll_once()
            except Exception:  # a poll must never end the monitor
                log.exception("poll failed")

    def vehicle_ids(self) -> list[str]:
        if self.settings.vehicle_id != "*":
            return [self.settings.vehicle_id]
        return sorted(self.state.vehicles)

    def poll_once(self) -> None:
        """One round of queries: liveliness (latency, who is up), trigger store, and the map when due."""
        assert self.session is not None
        timeout = self.settings.query_timeout_s
        ids = self.vehicle_ids()
        if not ids:  # nothing heard yet: ask every vehicle who is there
            for r in self.session.liveliness().get(f"{ROOT}/*/health/*", timeout=timeout):
                if r.ok is not None:
                    self._on_token(r.ok)
            return
        due_map = time.monotonic() >= self._next_map
        if due_map:
            self._next_map = time.monotonic() + self.settings.map_period_s
        for vid in ids:
            keys = Keys(vid)
            t0 = time.monotonic()
            alive = set()
            for r in self.session.liveliness().get(f"{keys.prefix}/health/*", timeout=timeout):
                if r.ok is not None:
                    alive.add(str(r.ok.key_expr).rsplit("/", 1)[-1])
            now = time.monotonic()
            if not alive:
                self.state.on_query_failed(vid, now)
                continue
            for name in alive:
                self.state.on_liveliness(vid, name, True, now)
            for name in list(self.state.vehicle(vid).services):
                if name not in alive:
                    self.state.on_liveliness(vid, name, False, now)
            rtt_s = now - t0
            since = self.state.last_store_seq(vid)
            triggers = self._query(f"{keys.trigger_store}?since={since}", InspectionTrigger, timeout)
            self.state.on_store_reply(vid, triggers, rtt_s, time.monotonic())
            if triggers or self.state.vehicle(vid).triggers:
                self.state.on_statuses(
                    vid, self._query(f"{keys.trigger_store}?status", TriggerStatus, timeout)
                )
            if due_map and rtt_s * 1e3 < self.settings.map_max_rtt_ms:
                grids = self._query(
                    f"{keys.mapper_map}?grid;max_cells={self.settings.map_max_cells}", MapGrid, timeout
                )
                if grids:
                    self.state.on_grid(vid, grids[-1], time.monotonic())
                    if self.live is not None:
                        self.live.offer(keys.mapper_map, grids[-1])

    def _query(self, selector: str, cls: type, timeout: float) -> list:
        assert self.session is not None
        out = []
        replies = self.session.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE)
        for r in replies:
            if r.ok is None:
                continue
            key = str(r.ok.key_expr)
            try:
                out.append(decode(r.ok.payload.to_bytes(), cls, key))
            except DecodeError as exc:
                self.state.on_reject(exc.reason, str(exc))
        return out

    def send_command(self, vehicle_id: str, action: str, trigger_id: str | None) -> OperatorCommand:
        """Put an operator command for ``vehicle_id`` (raises :class:`PermissionError` for a watcher,
        :class:`ValueError` naming what is wrong with the command)."""
        if self.role != "operator":
            raise PermissionError("this monitor watches only (role watcher): commands are not sent")
        check_id(vehicle_id)
        if vehicle_id == "*":
            raise ValueError("a command names one vehicle, not '*'")
        cmd = OperatorCommand.build(
            time.time_ns(),
            self.commands_sent + 1,
            "topside",
            action=action,
            trigger_id=trigger_id,
            operator=self.operator,
        )
        assert self.session is not None
        self.session.put(Keys(vehicle_id).cmd_operator, encode(cmd), encoding=encoding_of(OperatorCommand))
        self.commands_sent += 1
        if trigger_id:
            self.state.record_decision(vehicle_id, trigger_id, action)
        log.info("sent %s %r to %r as %r", action, trigger_id, vehicle_id, self.operator)
        return cmd

    # ------------------------------------------------------------------ pictures

    def frame_jpeg(self, vehicle_id: str) -> bytes | None:
        bundle = self.state.frame_bundle(vehicle_id)
        if bundle is None:
            return None
        s = self.settings
        tag = (
            bundle.frame.header.seq,
            bundle.detections is None,
            bundle.tracks is None,
            bundle.flows is None,
        )
        return self._cached(
            ("frame", vehicle_id),
            tag,
            lambda: encode_jpeg(fan_picture(bundle, s.fan_px, s.flow_gain), s.jpeg_quality),
        )

    def map_png(self, vehicle_id: str) -> bytes | None:
        with self.state.lock:
            v = self.state.vehicles.get(vehicle_id)
            if v is None or v.grid is None:
                return None
            grid, track = v.grid, list(v.track_ne)
            marks = [
                (float(r.trigger.position_ned_m[0]), float(r.trigger.position_ned_m[1]), r.trigger.trigger_id)
                for r in v.trigger_rows()
            ]
            tag = (v.grid_at, len(track), len(marks))
        title = f"{vehicle_id}: height map"
        return self._cached(
            ("map", vehicle_id), tag, lambda: map_picture(grid, track, marks, title, self.settings.map_px)
        )

    def _cached(self, what: tuple[str, str], tag: Any, make) -> bytes:
        with self._cache_lock:
            hit = self._cache.get(what)
            if hit is not None and hit[0] == tag:
                return hit[1]
        data = make()
        with self._cache_lock:
            self._cache[what] = (tag, data)
        return data

    def page_state(self) -> dict[str, Any]:
        snap = self.state.snapshot(time.monotonic())
        snap["monitor"].update(
            role=self.role,
            user=self.user,
            refresh_s=self.settings.refresh_s,
            frame_every=self.settings.frame_every,
            commands_sent=self.commands_sent,
        )
        return snap

    # ------------------------------------------------------------------ lifecycle

    def run(self) -> int:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.stop.set())
        self.start()
        self.stop.wait()
        self.close()
        return 0

    def close(self) -> None:
        self.stop.set()
        if self.web is not None:
            self.web.close()
        for e in self._entities:
            try:
                e.undeclare()
            except Exception:
                pass
        if self.session is not None:
            self.session.close()
            self.session = None
        if self.live is not None:
            live, self.live = self.live, None
            live.close()


def main(settings: MonitorSettings) -> int:
    return Monitor(settings).run()
