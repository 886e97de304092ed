"""The detection trigger service: objects standing out of the map raise one durable trigger each,
and the approach-and-inspect state machine turns them into mission commands.

Shell only. It keeps its own height grid (:mod:`services.common.heightgrid`, the mapper's
statistic) from the mapper's published scan lines, which the mapper publishes only once durable; every
``update_period_s`` of *measurement time* (the scan lines' stamps, not the wall clock, so a replayed or
simulated mission looks at the same maps and raises the same triggers every run) the object core
(:mod:`.objects`) looks for objects; a new trigger or a revision is written to the SQLite store
(:mod:`.store`) *before* it is published on ``trigger/event``. A topside that connects later, or was
cut off, gets every trigger it missed from the queryable ``trigger/store`` (``?since=SEQ``), answered
from the same store: one reply per event, all on that key, so query it with
``consolidation=zenoh.ConsolidationMode.NONE`` (zenoh's default keeps only the latest reply per key).
The state machine runs on the measurement time of the navigation (``stamp_ns``), so a simulated
mission gives the same transitions every run.

Restarted within a dive, the service would start with an empty grid: it would forget every line it had,
and never see those the mapper published while it was down, so an object mapped across the restart
might never be triggered. With ``map_db_path`` (the mapper's database) it first rebuilds its grid from
the lines of this dive stored there, then carries on with the published ones (a line that is both is
merged, not counted twice: :meth:`HeightGrid.add` by ping).

Navigation limits (issue 17 item 2, :mod:`services.common.nav_limits`, the mapper's rule): a ping whose
navigation state exceeds ``max_coast_sigma_m`` or ``max_altitude_sigma_m`` is remembered, and a scan
line of that ping is refused (``rejected`` ``line_nav_coast_sigma`` / ``line_nav_altitude_sigma``): no
trigger is placed from it, whatever the mapper's own limits let through. The state machine still steps
on such a state (its clock and timeouts must run; the vehicle flies on the same navigation), counted in
``stats.nav_over_limit_states`` with the health ``degraded`` (condition ``navigation``) while they last.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from pathlib import Path
from typing import Literal

import numpy as np
import zenoh
from pydantic import Field

from schemas.mapping import ScanLine
from schemas.nav import NavState
from schemas.trigger import InspectionTrigger, MissionCommand, OperatorCommand, TriggerState, TriggerStatus

from ..common.config import ServiceSettings
from ..common.heightgrid import HeightGrid, MapInputError
from ..common.nav_limits import nav_refusal
from ..common.pingjoin import FirstPerPing
from ..common.service import Fifo, QueryLimits, Service, int_param, query_params
from ..seafloor_mapper.store import MapStore, StoreError
from .objects import (
    MapCells,
    ObjectDetectorConfig,
    ObjectTracker,
    TriggerEvent,
    TriggerInputError,
    line_may_confirm,
    look_window,
)
from .scenario import ScenarioConfig, ScenarioMachine, ScenarioOutput
from .store import TriggerStore, TriggerStoreError

__all__ = ["TriggerSettings", "TriggerService", "main"]


class TriggerSettings(ServiceSettings):
    """Settings of the detection trigger."""

    objects: ObjectDetectorConfig = Field(
        default_factory=ObjectDetectorConfig, description="Object detection."
    )
    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig, description="The state machine.")
    db_path: str = Field(
        "flsight-triggers.sqlite", description="SQLite file of the triggers (created if absent)."
    )
    new_dive: Literal["continue", "new"] = Field(
        "continue",
        description="What a new dive on an existing db_path starts from: 'continue' knows every object "
        "triggered in earlier dives (the same site another day: none is raised again), 'new' only this "
        "dive's (earlier dives' triggers stay in the file; new trigger ids never reuse theirs).",
    )
    cell_size_m: float = Field(
        0.1,
        gt=0,
        description="Cell size of the trigger's own height grid (m): at least the map's, read from "
        "map_db_path's file at the first scan line (the mapper derives it from the sonar's footprint, "
        "issue 15 item 3: 0.68 m for a Reson 8101 at 10 m altitude); without map_db_path, this alone.",
    )
    grid_upper_tolerance_m: float | None = Field(
        0.03,
        ge=0,
        description="Its grid's cells are confirmed by scan lines agreeing on the height: at most this "
        "above (m), the mapper's setting of the same name (heightgrid, issue 15).",
    )
    operator_identity: str | None = Field(
        "operator",
        min_length=1,
        description="Who sends every command on cmd/operator: the one topside identity the vehicle "
        "router admits there (its access_control.operators, over a link presenting the operator's "
        "certificate; zenoh gives a subscriber no sender, so the router's policy is how the vehicle "
        "knows). A command whose operator field names anyone else is refused and counted "
        "(rejected operator_identity), never recorded under the name it claims. None: take the field as "
        "written (a vehicle with no topside link).",
    )
    map_db_path: str | None = Field(
        None,
        description="The mapper's database (its db_path): a trigger that starts within a dive the map "
        "already holds lines of (restarted) rebuilds its height grid from them, the lines published while "
        "it was down included. None: the grid starts empty.",
    )
    update_period_s: float = Field(
        1.0,
        gt=0,
        description="Look for objects this often (s of measurement time: scan-line stamps), and when no "
        "scan line came for this long (s, wall clock) since the last one.",
    )
    look_each_line: bool = Field(
        False,
        description="Also look, after every scan line, at the window of the map around it, and raise at "
        "once an object that line has confirmed (objects.look_window: exactly the trigger a look at the "
        "whole map would raise then; revisions, and objects the window does not hold whole, wait for the "
        "next look at the whole map). Its cost is bounded by the window, not the map.",
    )
    look_reach_m: float = Field(
        2.0,
        ge=0,
        description="look_each_line: how far beyond the scan line an object may extend and still be raised "
        "from the window (m); larger costs a larger window.",
    )
    max_coast_sigma_m: float = Field(
        0.25,
        ge=0,
        description="A scan line of a ping whose navigation state (as the trigger got it) has a coast σ "
        "(NavState.coast_sigma_m, the horizontal error accrued since velocity over ground was last "
        "measured) above this (m) is refused (rejected line_nav_coast_sigma). 0.25, the mapper's: a "
        "trigger must lie within 0.5 m of its object (issue 18), 2σ = 0.5 m.",
    )
    max_altitude_sigma_m: float = Field(
        0.05,
        ge=0,
        description="...and one whose altitude σ is above this (m; rejected line_nav_altitude_sigma). "
        "0.05, the mapper's: heights are altitudes minus drops, and nothing under 0.1 m may trigger "
        "(issue 15): 2σ under 0.1 m. An altitude without σ passes.",
    )
    max_store_replies: int = Field(
        200,
        ge=1,
        le=100_000,
        description="A ?since=SEQ query is answered with at most this many events (the oldest first): the "
        "querier asks again from the last one it got (the monitor does, every poll).",
    )
    queries: QueryLimits = Field(
        default_factory=lambda: QueryLimits(rate_hz=20.0, burst=40, max_waiting=8),
        description="Queries answered on trigger/store (one token bucket for every querier: Zenoh does not "
        "tell the service who asks); the others are refused at once (rate_limited, busy).",
    )


_NAV_PING_MEMORY = 4096
"""Pings whose over-limit state is remembered until its scan line comes: the mapper publishes a line
within a commit (commit_every_s 0.5 s, 20 lines), far fewer pings than this at any sonar rate."""


def _to_message(ev: TriggerEvent, seq: int, source: str, fallback_down: float) -> InspectionTrigger:
    pos = np.asarray(ev.position_ned, float).copy()
    if not np.isfinite(pos[2]):
        pos[2] = fallback_down  # the seafloor depth was unknown: the vehicle's own depth stands in
    return InspectionTrigger.build(
        ev.stamp_ns,
        seq,
        source,
        trigger_id=ev.trigger_id,
        object_id=ev.object_id,
        position_ned_m=pos,
        position_sigma_m=float(ev.position_sigma_m),
        footprint_m=np.asarray(ev.footprint_m, float),
        height_m=max(0.0, float(ev.height_m)),
        height_sigma_m=float(ev.height_sigma_m),
        support_scanlines=max(1, int(ev.support_scanlines)),
        revision=int(ev.revision),
    )


class TriggerService(Service):
    name = "detection_trigger"

    def __init__(self, settings: TriggerSettings) -> None:
        super().__init__(settings)
        self.settings: TriggerSettings = settings
        self.grid = HeightGrid(
            settings.cell_size_m, keep_points=False, upper_tolerance_m=settings.grid_upper_tolerance_m
        )
        self.grid_settled = False  # the grid's cell follows the map's (_settle_grid), once
        self.objects = ObjectTracker(settings.objects)
        self.machine = ScenarioMachine(settings.scenario)
        self.machine.area_top = self._area_top  # the inspection altitude clears the map's tops too
        self.nav: NavState | None = None
        # the state navigation sent for each of the newest pings, and the one of the newest scan line's
        # ping: an object's fallback down comes from the map's own time, not from however far navigation
        # has run ahead of the mapper (the same lines then give the same triggers)
        self.ping_nav: OrderedDict[int, NavState] = OrderedDict()
        self.line_nav: NavState | None = None
        self.nav_first = FirstPerPing()  # a ping's first state is taken, its correction is not (publish_now)
        self.answered_ping = -1  # the newest ping whose state the machine stepped on (health, lockstep pace)
        self.lines = 0
        self.evaluated_lines = 0
        self.refused_lines = 0  # scan lines taken in but not put on the grid (clock, navigation, unmappable)
        self.lines_not_looked = 0  # look_each_line: lines line_may_confirm() passed over
        self.last_update = 0.0  # wall clock of the last scan line (idle check)
        self.next_eval_ns: int | None = None  # measurement time at which the map is looked at next
        self.line_stamp_ns = 0
        self.restored_lines = 0  # this dive's lines the grid was rebuilt from (map_db_path)
        self._restored_unevaluated = False
        # above every seq a previous run sent, so a receiver that keeps the newest (the monitor's
        # trigger status) takes a restarted service's messages as new
        self.out_seq = {"state": self.seq_base, "cmd": self.seq_base, "status": self.seq_base}
        self.unstored: list[tuple[TriggerEvent, int]] = []  # events the store has not taken yet, in order
        # ping seq -> reason of the states over the navigation limits (the newest nav_ping_memory pings)
        self.nav_refused: OrderedDict[int, str] = OrderedDict()
        self.nav_over_limit_states = 0
        self.sent_status: dict[
            str, tuple
        ] = {}  # trigger id -> (status, acknowledged, operator) last published

    def setup(self) -> None:
        Path(self.settings.db_path).parent.mkdir(parents=True, exist_ok=True)
        self.store = TriggerStore(self.settings.db_path, dive=self.settings.dive_id)
        scope = "all" if self.settings.new_dive == "continue" else "this"
        stored = self.store.all(scope)
        self.objects.reserve_ids(self.store.trigger_ids())
        self.objects.restore([s.event for s in stored])
        # where each trigger stood in the scenario: a queued one is still served, an ended one is not
        latest = self.store.latest(scope)
        statuses = self.store.statuses()
        mine = {t.trigger_id for t in latest}
        self.machine.restore(latest, {tid: st for tid, st in statuses.items() if tid in mine})
        self.pub_event = self.publisher("trigger/event")
        self.pub_state = self.publisher("trigger/state")
        self.pub_cmd = self.publisher("cmd/approach")
        self.pub_status = self.publisher("trigger/status")
        self.subscribe("mapper/scanline", self.on_line, Fifo())
        self.subscribe("nav/state", self.on_nav, Fifo())
        self.subscribe("cmd/operator", self.on_operator, Fifo())
        self.queryable(self.keys.trigger_store, self.on_query, self.settings.queries)
        self._restore_grid()  # after subscribing: a line published meanwhile is queued, then merged
        for s in self.store.unpublished():  # a crash came between persisting and publishing
            self._publish_event(s.seq, s.event)
        if stored:
            self.log.info("reopened %s: %d trigger events", self.settings.db_path, len(stored))
        self._publish_statuses()  # announce where every restored trigger stands
        self.set_tick(0.1)

    def _restore_grid(self) -> None:
        """Rebuild the grid from this dive's lines in the mapper's store, if it holds any. Only when
        restarted: at a dive's first start this dive has no lines, and the mapper may be creating the
        file just then (opening it would race the mapper's first write of the file's schema version)."""
        path = self.settings.map_db_path
        if not self.restarts or path is None or not Path(path).exists():
            return
        try:
            with MapStore(path, dive=self.settings.dive_id) as store:
                self._settle_grid(store.map_cell_size())
                with store.snapshot():  # the mapper goes on writing: one state of the file
                    _, stamps, _ = store.scanlines("this")
                    points, heights, pings, _ = store.points("this")
                    sigmas = store.height_sigmas("this")
        except StoreError as exc:  # not readable: the grid starts empty, as without a map_db_path
            self.note_error("map_unreadable", str(exc))
            return
        if not stamps.size:
            return
        self.grid.add(points, heights, pings, sigmas)
        self.restored_lines = int(stamps.size)
        self.line_stamp_ns = int(stamps.max())
        self._restored_unevaluated = True
        self.log.info("grid rebuilt from %s: %d scan lines of this dive", path, stamps.size)

    def _map_cell_size(self) -> float | None:
        """The map's grid cell (m) from the mapper's file (map_db_path), None when there is none. Read at
        the first scan line: the mapper claims its cell in the file before it publishes any line."""
        path = self.settings.map_db_path
        if path is None or not Path(path).exists():
            return None
        try:
            with MapStore(path, dive=self.settings.dive_id, must_exist=True) as store:
                return store.map_cell_size()
        except StoreError as exc:
            self.note_error("map_unreadable", str(exc))
            return None

    def _settle_grid(self, map_cell_m: float | None) -> None:
        """Put the (still empty) grid on ``max(cell_size_m, the map's cell)``: never finer than the grid
        the mapper can confirm on (the sonar's footprint), so both see the same objects."""
        self.grid_settled = True
        c = max(self.settings.cell_size_m, map_cell_m or 0.0)
        if c != self.grid.cell_size_m and not len(self.grid):
            self.grid = HeightGrid(
                c, keep_points=False, upper_tolerance_m=self.settings.grid_upper_tolerance_m
            )
            self.log.info("grid cell %.3f m (the map's %s m)", c, map_cell_m)

    # ------------------------------------------------------------------ inputs

    def on_line(self, m: ScanLine, key: str) -> None:
        resynced = self.admit_stamp("mapper/scanline", m.header.stamp_ns)
        if resynced is None:  # a line stamped off the clock would hold the next look at the map off
            self.refused_lines += 1
            return
        if resynced:
            self.next_eval_ns, self.line_stamp_ns = None, 0
        refused = self.nav_refused.get(m.ping_seq)
        if refused is not None:  # its ping's navigation was beyond the limits: nothing placed from it
            limit = "max_coast_sigma_m" if refused == "nav_coast_sigma" else "max_altitude_sigma_m"
            text = f"scan line of ping {m.ping_seq}: its navigation exceeded {limit}"
            self.note_error(f"line_{refused}", text)
            self.refused_lines += 1
            return
        if not self.grid_settled:
            self._settle_grid(self._map_cell_size())
        if m.points_ned_m.shape[0]:
            try:
                self.grid.add(m.points_ned_m, m.heights_m, m.ping_seq, m.heights_sigma_m)
            except MapInputError as exc:  # a line no map can hold (points a continent away)
                self.note_error("line_unmappable", f"scan line of ping {m.ping_seq}: {exc}")
                self.refused_lines += 1
                return
        self.lines += 1
        self.last_update = time.monotonic()
        stamp = m.header.stamp_ns
        if stamp >= self.line_stamp_ns:
            self.line_nav = self.ping_nav.get(m.ping_seq, self.line_nav)
        self.line_stamp_ns = max(self.line_stamp_ns, stamp)
        period_ns = round(self.settings.update_period_s * 1e9)
        if self.next_eval_ns is None:
            self.next_eval_ns = stamp + period_ns
        elif stamp >= self.next_eval_ns:  # the map as it stood after this scan line, whatever the load
            self.next_eval_ns = stamp + period_ns
            self.evaluate()
        elif self.settings.look_each_line and m.points_ned_m.shape[0]:
            self.look_near(m)

    def on_nav(self, m: NavState, key: str) -> None:
        if m.ping_seq is not None and not self.nav_first.first(m.ping_seq):
            return  # the correction of a state taken already: the machine's clock never steps back to it
        stream = "nav/state" if m.ping_seq is not None else "nav/state:dvl"  # each in its own order
        if m.valid and self.admit_stamp(stream, m.header.stamp_ns) is not None:
            self._judge_nav(m)
            self.nav = m
            if m.ping_seq is not None:
                self.ping_nav[m.ping_seq] = m
                while len(self.ping_nav) > _NAV_PING_MEMORY:
                    self.ping_nav.popitem(last=False)
            stepped = self.machine.step(m.header.stamp_ns, m.position_ned_m, m.altitude_m, yaw_rad=m.yaw_rad)
            self._apply(stepped)
            if m.ping_seq is not None:
                self.answered_ping = max(self.answered_ping, m.ping_seq)

    def _judge_nav(self, m: NavState) -> None:
        """Remember a ping whose state exceeds the navigation limits (its scan line will be refused)."""
        s = self.settings
        refusal = nav_refusal(m, s.max_coast_sigma_m, s.max_altitude_sigma_m)
        if refusal is None:
            self.set_degraded("navigation", None)
            return
        self.nav_over_limit_states += 1
        self.set_degraded("navigation", f"scan lines refused: {refusal[1]}")
        if m.ping_seq is not None:
            self.nav_refused[m.ping_seq] = refusal[0]
            self.nav_refused.move_to_end(m.ping_seq)
            while len(self.nav_refused) > _NAV_PING_MEMORY:
                self.nav_refused.popitem(last=False)

    def on_operator(self, m: OperatorCommand, key: str) -> None:
        who = self.settings.operator_identity
        if who is not None and m.operator != who:  # the sender is `who` (router policy), whatever it wrote
            self.note_error(
                "operator_identity",
                f"a command on {key} signed {m.operator!r} ({m.action} {m.trigger_id}) refused: the only "
                f"identity the router admits there is {who!r}",
            )
            return
        now = self.nav.header.stamp_ns if self.nav else m.header.stamp_ns
        try:
            self._apply(self.machine.operator(m.action, m.trigger_id, m.operator, now))
        except Exception as exc:  # unauthorised or unknown: typed in the core, counted here
            self.note_error(
                f"operator_{type(exc).__name__}", f"{m.operator!r} {m.action} {m.trigger_id!r}: {exc}"
            )

    def on_query(self, query: zenoh.Query) -> list:
        """``?status`` (where every trigger stands, for a topside catching up) or ``?since=SEQ`` (at most
        ``max_store_replies`` events after SEQ); a bad parameter is refused ``bad_parameter`` with the
        rule it broke (:class:`~schemas.errors.QueryRefused`), never an exception's text."""
        params = query_params(query, {"status", "since"})
        if "status" in params:
            return [self._status_message(tid) for tid in self.machine.trigger_ids]
        since = int_param(params, "since", 0, 2**63 - 1, default=0)
        down = self._fallback_down()
        events = self.store.since(since, limit=self.settings.max_store_replies)
        return [_to_message(s.event, s.seq, self.name, down) for s in events]

    # ------------------------------------------------------------------ work

    def _fallback_down(self) -> float:
        if self.nav is None:
            return 0.0
        alt = self.nav.altitude_m or 0.0
        return float(self.nav.position_ned_m[2] + alt)

    def _publish_event(self, seq: int, ev: TriggerEvent) -> None:
        self.pub_event.put(_to_message(ev, seq, self.name, self._fallback_down()))
        try:
            self.store.mark_published(seq)
        except TriggerStoreError as exc:  # published all the same; after a restart it goes out once more
            self._store_failed(exc)

    def _status_message(self, tid: str) -> TriggerStatus:
        stamp = self.nav.header.stamp_ns if self.nav else time.time_ns()
        return TriggerStatus.build(
            stamp,
            self.out_seq["status"],
            self.name,
            trigger_id=tid,
            status=self.machine.status(tid),
            acknowledged=self.machine.acknowledged(tid),
            operator=self.machine.decided_by(tid),
        )

    def _publish_statuses(self) -> None:
        """Publish the status of every trigger whose status, acknowledgement or deciding operator changed."""
        m = self.machine
        for tid in m.trigger_ids:
            now = (m.status(tid), m.acknowledged(tid), m.decided_by(tid))
            if self.sent_status.get(tid) != now:
                msg = self._status_message(tid)
                try:
                    self.store.save_status(tid, *now, msg.header.stamp_ns)  # durable before anyone hears
                except TriggerStoreError as exc:  # not sent either: tried again at the next change or tick
                    self._store_failed(exc)
                    return
                self.pub_status.put(msg)
                self.out_seq["status"] += 1
                self.sent_status[tid] = now

    def _apply(self, out: ScenarioOutput) -> None:
        for t in out.transitions:
            self.pub_state.put(
                TriggerState.build(
                    t.stamp_ns,
                    self.out_seq["state"],
                    self.name,
                    state=t.state,
                    previous=t.previous,
                    trigger_id=t.trigger_id,
                    reason=t.reason,
                )
            )
            self.out_seq["state"] += 1
        for c in out.commands:
            wp = None if c.waypoint_ned is None or not np.isfinite(c.waypoint_ned).all() else c.waypoint_ned
            self.pub_cmd.put(
                MissionCommand.build(
                    c.stamp_ns,
                    self.out_seq["cmd"],
                    self.name,
                    command=c.command,
                    trigger_id=c.trigger_id,
                    waypoint_ned_m=None if wp is None else np.asarray(wp, float),
                    altitude_m=c.altitude_m,
                    timeout_s=c.timeout_s,
                    survey_line=c.survey_line,
                    extent_m=None if c.extent_ne is None else np.asarray(c.extent_ne, float),
                    object_height_m=c.object_height_m,
                )
            )
            self.out_seq["cmd"] += 1
        self._publish_statuses()

    def evaluate(self) -> None:
        """Look for objects in the map as it stands; persist, then publish, every new trigger or revision."""
        if self.nav is None or not self.grid.summary()["cells"]:
            return
        self.evaluated_lines = self.lines
        self._restored_unevaluated = False
        cells = MapCells.from_grid(self.grid.cells(), self.grid.cell_size_m)
        stamp = self.line_stamp_ns or self.nav.header.stamp_ns  # the map's time: its newest scan line
        now = max(stamp, self.nav.header.stamp_ns)  # the state machine's clock never runs back
        nav = self.line_nav or self.nav
        try:
            events = self.objects.update(cells, nav.position_ned_m, stamp, altitude_m=nav.altitude_m)
        except TriggerInputError as exc:  # a map the core cannot look at (too large a span): said, not raised
            self.note_error(f"map_{type(exc).__name__}", str(exc))
            self.set_degraded("map", str(exc))
            return
        self.set_degraded("map", None)
        self.unstored.extend((ev, now) for ev in events)
        self._flush_events()

    def look_near(self, m: ScanLine) -> None:
        """Look at the window of the map around scan line ``m`` for an object it has just confirmed
        (``look_each_line``); persist, then publish, its trigger as :meth:`evaluate` does."""
        if not line_may_confirm(m.heights_m, self.settings.objects, self.grid.tolerance_m):
            self.lines_not_looked += 1  # nothing on it stands out enough to be an object's top
            return
        extent = self.grid.extent(confirmed=True)  # where the whole map's raster starts
        if self.nav is None or extent is None:
            return
        c = self.grid.cell_size_m
        window = look_window(
            m.points_ned_m[:, 0],
            m.points_ned_m[:, 1],
            extent,
            self.settings.objects,
            c,
            self.settings.look_reach_m,
        )
        cells = MapCells.from_grid(self.grid.cells(window.region_ne), c)
        stamp = self.line_stamp_ns
        nav = self.line_nav or self.nav
        try:
            events = self.objects.raise_new(
                cells, window, nav.position_ned_m, stamp, altitude_m=nav.altitude_m
            )
        except TriggerInputError as exc:  # as in evaluate(): said, not raised
            self.note_error(f"map_{type(exc).__name__}", str(exc))
            return
        if events:
            now = max(stamp, self.nav.header.stamp_ns)
            self.unstored.extend((ev, now) for ev in events)
            self._flush_events()

    def _flush_events(self) -> None:
        """Persist, then publish, the events waiting, in order; one the store refuses (a full disk) stays
        first in line, with every later one behind it, until the store takes it."""
        while self.unstored:
            ev, now = self.unstored[0]
            try:
                stored = self.store.add(ev)  # durable before anyone hears of it
            except TriggerStoreError as exc:
                self._store_failed(exc)
                return
            self.unstored.pop(0)
            self._publish_event(stored.seq, ev)
            if ev.is_new:
                self.log.info(
                    "trigger %r: %.2f m high at %s", ev.trigger_id, ev.height_m, np.round(ev.position_ned, 2)
                )
            self._apply(self.machine.on_trigger(ev, now))
        if "store" in self.conditions:
            self.set_degraded("store", None)

    def _store_failed(self, exc: TriggerStoreError) -> None:
        self.note_error("store_write", str(exc))
        self.set_degraded("store", f"{exc} ({len(self.unstored)} event(s) waiting, tried again each tick)")

    def on_tick(self) -> None:
        if self.unstored or "store" in self.conditions:
            self._flush_events()
            self._publish_statuses()
        # the scan lines stopped (end of a mission, a mapper gone quiet): look at what came since
        idle = time.monotonic() - self.last_update >= self.settings.update_period_s
        if (self.lines > self.evaluated_lines or self._restored_unevaluated) and idle:
            self.evaluate()

    def teardown(self) -> None:
        if self.lines > self.evaluated_lines:
            self.evaluate()
        self.store.close()

    def _area_top(self, box_ne: np.ndarray) -> float | None:
        """The highest confirmed top + 2σ (m above the floor) of the grid's cells whose centre lies in
        ``box_ne`` ``[n0, n1, e0, e1]`` (m), None where none is confirmed (ScenarioMachine.area_top)."""
        cells = self.grid.cells(box_ne)
        if not len(cells):
            return None
        top = np.asarray(cells.top_height, float)
        sigma = np.zeros_like(top) if cells.top_sigma is None else np.asarray(cells.top_sigma, float)
        top = top + 2.0 * np.where(np.isfinite(sigma), sigma, 0.0)
        ok = np.isfinite(top)
        return float(top[ok].max()) if ok.any() else None

    def health(self):
        h = super().health()
        stats = {
            "lines": float(self.lines),
            "evaluated_lines": float(self.evaluated_lines),
            "refused_lines": float(self.refused_lines),
            "triggers": float(len(self.objects.objects)),
            "restored_lines": float(self.restored_lines),
            "nav_later_states": float(self.nav_first.later),
            "window_looks": float(self.objects.counters.window_looks),
            "window_triggers": float(self.objects.counters.window_triggers),
            "window_deferred": float(self.objects.counters.window_deferred),
            "window_skipped_lines": float(self.lines_not_looked),
            "nav_over_limit_states": float(self.nav_over_limit_states),
            "cell_size_m": float(self.grid.cell_size_m),
            "inspection.altitude_raises": float(self.machine.altitude_raises),
        }
        if self.machine.coverage is not None:
            stats["inspection.coverage"] = float(self.machine.coverage)
        update: dict = {"stats": stats}
        if self.answered_ping >= 0:
            # the newest ping whose navigation state the state machine has stepped on: a lockstep bridge
            # whose vehicle flies this service's commands paces on it (sensor_bridge fly_commands)
            update["last_input_seq"] = {**h.last_input_seq, self.keys.sonar_frame: self.answered_ping}
        return h.model_copy(update=update)


def main(settings: TriggerSettings) -> int:
    return TriggerService(settings).run()
