"""What the topside knows about each vehicle: the functional core of the monitor (no transport, no HTTP).

The monitor's Zenoh callbacks feed decoded messages in (:meth:`FleetState.on_message`), liveliness
changes (:meth:`FleetState.on_liveliness`) and the results of its periodic queries (trigger store, map
grid); the web server reads :meth:`FleetState.snapshot` and the latest frame. Every method takes the
arrival time ``now`` (``time.monotonic()`` seconds) explicitly, so the link statistics are testable
without waiting.

Triggers are keyed by the vehicle's store sequence number (the ``seq`` of each InspectionTrigger's
header, the same number the store's queryable answers with): a trigger heard live and again from the
store after a link drop is one row, shown once; its newest revision wins.

The link to each vehicle is judged from what arrives: a *gap* is a silence longer than ``gap_s`` (every
vehicle service sends Health each second, so a healthy link is never silent that long); the round-trip
time is that of the monitor's periodic store query. While a vehicle's link is down the liveliness of its
services is not news about the services (the tokens vanish with the link), so they show as ``unknown``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.base import Message
from schemas.health import Health
from schemas.keys import vehicle_of_key
from schemas.mapping import MapGrid
from schemas.nav import NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Alert, Detections, Flows, Tracks
from schemas.trigger import InspectionTrigger, TriggerState, TriggerStatus

__all__ = ["FleetState", "VehicleView", "ServiceView", "TriggerRow", "LinkStats", "FrameBundle"]

_PER_PING_KEPT = 32  # detections/tracks/flows kept per vehicle to match a frame that arrived before them


@dataclass
class ServiceView:
    """One vehicle service as the topside sees it."""

    name: str
    alive: bool | None = None  # from its liveliness token; None = never heard of
    changed_at: float | None = None  # when ``alive`` last changed (monotonic s)
    health: Health | None = None
    health_at: float | None = None
    rate_in: float | None = None  # messages per second, between its last two Health messages
    rate_out: float | None = None


@dataclass
class TriggerRow:
    """One trigger as listed: its newest revision and where the topside first heard of it."""

    trigger: InspectionTrigger
    seq: int
    first_seen_at: float
    via: str  # "live" (its publication) or "store" (a query after a gap)
    decision: str | None = None  # what an operator here sent: acknowledge / veto


@dataclass
class LinkStats:
    """Health of the link to one vehicle, judged from arrivals and the monitor's own queries."""

    last_rx: float | None = None
    messages: int = 0
    bytes: int = 0
    gaps: int = 0
    longest_gap_s: float = 0.0
    rtt_ms: deque = field(default_factory=lambda: deque(maxlen=20))
    query_ok: int = 0
    query_failed: int = 0
    last_query_ok: float | None = None
    last_query_failed: float | None = None


@dataclass(frozen=True)
class FrameBundle:
    """A sonar frame with the tracker outputs of the same ping (each None until it arrives)."""

    vehicle_id: str
    frame: SonarFrame
    detections: Detections | None
    tracks: Tracks | None
    flows: Flows | None


@dataclass
class VehicleView:
    vehicle_id: str
    frames_seen: int = 0
    frames_kept: int = 0
    frames: deque = field(default_factory=lambda: deque(maxlen=8))  # (arrival, frame), newest last
    detections: OrderedDict = field(default_factory=OrderedDict)
    tracks: OrderedDict = field(default_factory=OrderedDict)
    flows: OrderedDict = field(default_factory=OrderedDict)
    nav: NavState | None = None
    track_ne: list = field(default_factory=list)
    grid: MapGrid | None = None
    grid_at: float | None = None
    grids: int = 0
    triggers: dict[int, TriggerRow] = field(default_factory=dict)  # store seq -> row
    scenario: TriggerState | None = None
    trigger_status: dict[str, str] = field(default_factory=dict)  # trigger id -> last transition it had
    statuses: dict[str, TriggerStatus] = field(default_factory=dict)  # trigger id -> its newest status
    alerts: deque = field(default_factory=lambda: deque(maxlen=20))
    services: dict[str, ServiceView] = field(default_factory=dict)
    link: LinkStats = field(default_factory=LinkStats)

    def shown_frame(self) -> tuple[float, SonarFrame] | None:
        """The frame to show: the newest kept one whose detections have arrived (the tracker answers a
        few milliseconds after the frame), or the newest when none has (no tracker running)."""
        for at, frame in reversed(self.frames):
            if frame.header.seq in self.detections:
                return at, frame
        return self.frames[-1] if self.frames else None

    def service(self, name: str) -> ServiceView:
        if name not in self.services:
            self.services[name] = ServiceView(name)
        return self.services[name]

    def trigger_rows(self) -> list[TriggerRow]:
        """One row per trigger id (its newest revision), in the order the vehicle first stored them."""
        newest: dict[str, TriggerRow] = {}
        for seq in sorted(self.triggers):
            row = self.triggers[seq]
            old = newest.get(row.trigger.trigger_id)
            if old is None:
                newest[row.trigger.trigger_id] = row
            elif row.trigger.revision >= old.trigger.revision:  # keep what the topside knew of it first
                newest[row.trigger.trigger_id] = TriggerRow(
                    row.trigger, row.seq, old.first_seen_at, old.via, row.decision or old.decision
                )
        return list(newest.values())


class FleetState:
    """Everything the dashboard shows, for every vehicle, updated from the monitor's callbacks.

    ``frame_every``: keep only every Nth sonar frame of a vehicle (the others are counted and dropped;
    a slow link downsamples upstream too, in the vehicle router's ``topside_link`` settings).
    ``gap_s``: a silence longer than this on a vehicle's link counts as a gap.
    ``link_down_s``: the link is *down* when nothing arrived and no query answered for this long.
    ``track_step_m``: the vehicle track keeps a point every this many metres.
    """

    def __init__(
        self,
        frame_every: int = 1,
        gap_s: float = 2.0,
        link_down_s: float = 3.0,
        track_step_m: float = 0.5,
        track_max_points: int = 20_000,
    ) -> None:
        if frame_every < 1:
            raise ValueError(f"frame_every must be >= 1, got {frame_every}")
        self.frame_every = int(frame_every)
        self.gap_s = float(gap_s)
        self.link_down_s = float(link_down_s)
        self.track_step_m = float(track_step_m)
        self.track_max_points = int(track_max_points)
        self.vehicles: dict[str, VehicleView] = {}
        self.rejected: dict[str, int] = {}
        self.last_error: str | None = None
        self.lock = threading.RLock()

    # ------------------------------------------------------------------ inputs

    def vehicle(self, vehicle_id: str) -> VehicleView:
        with self.lock:
            if vehicle_id not in self.vehicles:
                self.vehicles[vehicle_id] = VehicleView(vehicle_id)
            return self.vehicles[vehicle_id]

    def on_rx(self, vehicle_id: str, nbytes: int, now: float) -> None:
        """Anything arrived from ``vehicle_id`` (counted before decoding: the link carried it)."""
        with self.lock:
            link = self.vehicle(vehicle_id).link
            if link.last_rx is not None:
                silence = now - link.last_rx
                if silence > self.gap_s:
                    link.gaps += 1
                    link.longest_gap_s = max(link.longest_gap_s, silence)
            link.last_rx = now
            link.messages += 1
            link.bytes += int(nbytes)

    def on_reject(self, reason: str, text: str) -> None:
        with self.lock:
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            self.last_error = text

    def on_message(self, key: str, msg: Message, now: float) -> None:
        """A decoded message from ``key`` (``flsight/<vehicle_id>/...``)."""
        vid = vehicle_of_key(key)
        if vid is None:
            return
        with self.lock:
            v = self.vehicle(vid)
            if isinstance(msg, SonarFrame):
                v.frames_seen += 1
                if (v.frames_seen - 1) % self.frame_every == 0:
                    v.frames.append((now, msg))
                    v.frames_kept += 1
            elif isinstance(msg, Detections):
                _keep(v.detections, msg.ping_seq, msg)
            elif isinstance(msg, Tracks):
                _keep(v.tracks, msg.ping_seq, msg)
            elif isinstance(msg, Flows):
                _keep(v.flows, msg.ping_seq, msg)
            elif isinstance(msg, NavState):
                self._on_nav(v, msg)
            elif isinstance(msg, InspectionTrigger):
                self._on_trigger(v, msg, now, "live")
            elif isinstance(msg, TriggerStatus):
                self._on_status(v, msg)
            elif isinstance(msg, TriggerState):
                v.scenario = msg
                if msg.trigger_id:  # what the vehicle did about it: approach, inspect, return (why)
                    v.trigger_status[msg.trigger_id] = f"{msg.state.lower()} ({msg.reason})"
            elif isinstance(msg, Alert):
                v.alerts.append(msg)
            elif isinstance(msg, Health):
                s = v.service(msg.service)
                old = s.health
                if old is not None and old.pid == msg.pid and msg.uptime_s > old.uptime_s:
                    dt = msg.uptime_s - old.uptime_s  # the service's own clock: link jitter does not count
                    s.rate_in = (sum(msg.messages_in.values()) - sum(old.messages_in.values())) / dt
                    s.rate_out = (sum(msg.messages_out.values()) - sum(old.messages_out.values())) / dt
                s.health, s.health_at = msg, now
                if s.alive is None:  # its status arrived before the token's history
                    s.alive, s.changed_at = True, now

    def on_liveliness(self, vehicle_id: str, service: str, alive: bool, now: float) -> None:
        with self.lock:
            s = self.vehicle(vehicle_id).service(service)
            if s.alive != alive:
                s.alive, s.changed_at = alive, now

    def on_store_reply(self, vehicle_id: str, triggers: list[InspectionTrigger], rtt_s: float, now: float):
        """The store query answered (``triggers`` may be empty): the link works; add what was missed."""
        with self.lock:
            v = self.vehicle(vehicle_id)
            v.link.rtt_ms.append(rtt_s * 1e3)
            v.link.query_ok += 1
            v.link.last_query_ok = now
            for t in triggers:
                self._on_trigger(v, t, now, "store")

    def on_statuses(self, vehicle_id: str, statuses: list[TriggerStatus]) -> None:
        """The store's ``?status`` answer: where every trigger stands (catches up after a drop)."""
        with self.lock:
            v = self.vehicle(vehicle_id)
            for st in statuses:
                self._on_status(v, st)

    @staticmethod
    def _on_status(v: VehicleView, st: TriggerStatus) -> None:
        old = v.statuses.get(st.trigger_id)
        if old is None or st.header.seq >= old.header.seq:  # a late live copy never undoes a newer one
            v.statuses[st.trigger_id] = st

    def on_query_failed(self, vehicle_id: str, now: float) -> None:
        with self.lock:
            v = self.vehicle(vehicle_id)
            v.link.query_failed += 1
            v.link.last_query_failed = now

    def on_grid(self, vehicle_id: str, grid: MapGrid, now: float) -> None:
        with self.lock:
            v = self.vehicle(vehicle_id)
            v.grid, v.grid_at = grid, now
            v.grids += 1

    def record_decision(self, vehicle_id: str, trigger_id: str, action: str) -> None:
        with self.lock:
            v = self.vehicles.get(vehicle_id)  # a decision never makes a vehicle: only the bus does
            if v is None:
                return
            for row in v.triggers.values():
                if row.trigger.trigger_id == trigger_id:
                    row.decision = action

    def _on_nav(self, v: VehicleView, msg: NavState) -> None:
        v.nav = msg
        if not msg.valid:
            return
        n, e = float(msg.position_ned_m[0]), float(msg.position_ned_m[1])
        if not v.track_ne or np.hypot(n - v.track_ne[-1][0], e - v.track_ne[-1][1]) >= self.track_step_m:
            v.track_ne.append((n, e))
            if len(v.track_ne) > self.track_max_points:
                del v.track_ne[::2]  # halve the resolution rather than forget where the vehicle went

    def _on_trigger(self, v: VehicleView, t: InspectionTrigger, now: float, via: str) -> None:
        seq = int(t.header.seq)
        if seq in v.triggers:
            return  # heard live and again from the store: one row
        v.triggers[seq] = TriggerRow(t, seq, now, via)

    # ------------------------------------------------------------------ outputs

    def last_store_seq(self, vehicle_id: str) -> int:
        """The highest store seq such that every lower one has been received (0 if none): the ``since``
        of the next store query, so a trigger missed while the link was down is fetched once."""
        with self.lock:
            seqs = self.vehicle(vehicle_id).triggers
            n = 0
            while n + 1 in seqs:
                n += 1
            return n

    def link_up(self, v: VehicleView, now: float) -> bool:
        last = max((t for t in (v.link.last_rx, v.link.last_query_ok) if t is not None), default=None)
        if last is None:
            return False
        if v.link.last_query_failed is not None and v.link.last_query_failed > last:
            return False
        return now - last <= self.link_down_s

    def frame_bundle(self, vehicle_id: str) -> FrameBundle | None:
        with self.lock:
            v = self.vehicles.get(vehicle_id)
            shown = None if v is None else v.shown_frame()
            if shown is None:
                return None
            frame = shown[1]
            seq = frame.header.seq
            return FrameBundle(vehicle_id, frame, v.detections.get(seq), v.tracks.get(seq), v.flows.get(seq))

    def snapshot(self, now: float) -> dict[str, Any]:
        """A JSON-ready picture of the fleet for the dashboard (plain numbers and strings)."""
        with self.lock:
            return {
                "vehicles": {vid: self._vehicle_json(v, now) for vid, v in sorted(self.vehicles.items())},
                "monitor": {"rejected": dict(self.rejected), "last_error": self.last_error},
            }

    def _vehicle_json(self, v: VehicleView, now: float) -> dict[str, Any]:
        up = self.link_up(v, now)
        link = v.link
        rtts = sorted(link.rtt_ms)
        shown = v.shown_frame()
        services = {}
        for name, s in sorted(v.services.items()):
            h = s.health
            status = ("up" if s.alive else "down") if up and s.alive is not None else "unknown"
            services[name] = {
                "status": status,
                "since_s": None if s.changed_at is None else round(now - s.changed_at, 2),
                "state": None if h is None else h.state,
                "uptime_s": None if h is None else round(h.uptime_s, 1),
                "restarts": None if h is None else h.restarts,
                "rejected": None if h is None else h.rejected_total,
                "shed": None if h is None else int(sum(h.shed.values())),
                "handler_errors": None if h is None else h.handler_errors,
                "messages_in": None if h is None else int(sum(h.messages_in.values())),
                "messages_out": None if h is None else int(sum(h.messages_out.values())),
                "last_error": None if h is None else h.last_error,
                "health_age_s": None if s.health_at is None else round(now - s.health_at, 2),
                "rate_in": None if s.rate_in is None else round(s.rate_in, 1),
                "rate_out": None if s.rate_out is None else round(s.rate_out, 1),
            }
        triggers = []
        for row in v.trigger_rows():
            t = row.trigger
            triggers.append(
                {
                    "trigger_id": t.trigger_id,
                    "seq": row.seq,
                    "revision": t.revision,
                    "north_m": round(float(t.position_ned_m[0]), 2),
                    "east_m": round(float(t.position_ned_m[1]), 2),
                    "height_m": round(t.height_m, 2),
                    "sigma_m": round(t.position_sigma_m, 2),
                    "via": row.via,
                    "decision": row.decision,
                    "vehicle": _describe(v.statuses.get(t.trigger_id)) or v.trigger_status.get(t.trigger_id),
                }
            )
        nav = v.nav
        return {
            "link": {
                "up": up,
                "silence_s": None if link.last_rx is None else round(now - link.last_rx, 2),
                "messages": link.messages,
                "kbytes": round(link.bytes / 1024, 1),
                "gaps": link.gaps,
                "longest_gap_s": round(link.longest_gap_s, 2),
                "rtt_ms": None if not rtts else round(rtts[len(rtts) // 2], 1),
                "queries_failed": link.query_failed,
            },
            "frames": {
                "seen": v.frames_seen,
                "kept": v.frames_kept,
                "every": self.frame_every,
                "seq": None if shown is None else shown[1].header.seq,
                "age_s": None if shown is None else round(now - shown[0], 2),
            },
            "nav": None
            if nav is None
            else {
                "valid": nav.valid,
                "invalid_reason": nav.invalid_reason,
                "north_m": round(float(nav.position_ned_m[0]), 2),
                "east_m": round(float(nav.position_ned_m[1]), 2),
                "depth_m": round(float(nav.position_ned_m[2]), 2),
                "altitude_m": None if nav.altitude_m is None else round(nav.altitude_m, 2),
                "yaw_deg": round(float(np.degrees(nav.yaw_rad)), 1),
            },
            "map": {
                "available": v.grid is not None,
                "version": v.grids,
                "age_s": None if v.grid_at is None else round(now - v.grid_at, 2),
                "cells": None if v.grid is None else int((v.grid.counts > 0).sum()),
            },
            "scenario": None
            if v.scenario is None
            else {
                "state": v.scenario.state,
                "trigger_id": v.scenario.trigger_id,
                "reason": v.scenario.reason,
            },
            "alerts": [
                {
                    "track_id": a.track_id,
                    "severity": a.severity,
                    "time_to_corridor_s": round(a.time_to_corridor_s, 1),
                }
                for a in list(v.alerts)[-5:]
            ],
            "services": services,
            "triggers": triggers,
        }


def _describe(st: TriggerStatus | None) -> str | None:
    """``queued``, ``active, acknowledged by operator``, ``vetoed (decided by operator)`` ... or None."""
    if st is None:
        return None
    text = st.status
    if st.acknowledged:
        text += f", acknowledged by {st.operator}" if st.operator else ", acknowledged"
    elif st.operator:
        text += f" (decided by {st.operator})"
    return text


def _keep(store: OrderedDict, seq: int, msg: Message) -> None:
    store[seq] = msg
    while len(store) > _PER_PING_KEPT:
        store.popitem(last=False)
