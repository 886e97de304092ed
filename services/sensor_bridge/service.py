"""The sensor bridge: where data enters the bus (simulator or real instrument files).

Shell only. A producer thread turns the source's time-ordered events into messages and publishes
each on its own key, stamped with the measurement time. Pacing:

* ``realtime`` — paced to the wall clock (times ``speed``); lagging consumers shed sonar frames.
* ``lockstep`` — reproducible runs: frame ``k`` is published only once every consumer named in
  ``pace_on`` has answered frame ``k - window`` (seen from the ``ping_seq`` of its per-ping output or
  from its health, while it holds no frame waiting for its state), so no consumer sheds a frame and the
  same seed gives the same report. While a frame
  waits for its turn, the other topics' messages stamped at most ``lockstep_lead_s`` after it go out:
  navigation answers a ping once every sensor that speaks has passed its stamp, and a sensor slower than
  ``window`` frames (a 4 Hz altimeter, 20 Hz pings) would otherwise hold every ping for ``hold_max_s``.
* ``asap`` — as fast as possible (benchmarks).

When the source is exhausted the bridge stays up, idle, with ``state = 'finished'`` in its health.

Restarted within a dive (the launcher's ``FLSIGHT_RESTARTS`` > 0) the bridge carries the dive on instead of
playing its source from the start again: it first waits (up to ``resume_wait_s``) for one health message
from every service alive on the bus, takes the newest stamp any of them has processed on one of its topics,
and publishes only the events after it. A replay from the first event would reach every consumer as a clock
restarted (they follow it, :mod:`services.common.stamps`): navigation would dead-reckon the replay on from
where the vehicle was, and the mapper would map every object seen before the kill a second time, offset.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from schemas.base import Message
from schemas.errors import DecodeError
from schemas.health import Health

from ..common.config import ServiceSettings, check_seq_base
from ..common.service import Fifo, Service, TypedPublisher
from .readers.errors import ReaderError
from .sources import FixedMountSource, open_source

if TYPE_CHECKING:
    from .closed_loop import CommandFollower

__all__ = ["BridgeSettings", "BridgeService", "FixedMountSettings", "main"]


class FixedMountSettings(BaseModel):
    """A sonar on a fixed mount (a pole, a carriage): the mount's attitude and heading, and where given
    its position and depth, declared here; the bridge publishes them at every frame
    (sources.FixedMountSource)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    heading_deg: float = Field(ge=-360, le=360, description="Heading of the mount (deg from true north).")
    pitch_deg: float = Field(0.0, ge=-90, le=90, description="Pitch of the mount (deg, nose up positive).")
    roll_deg: float = Field(0.0, ge=-180, le=180, description="Roll of the mount (deg, starboard down).")
    attitude_sigma_deg: float = Field(0.5, gt=0, le=45, description="1-σ of the declared attitude (deg).")
    tilt_deg: float | None = Field(
        None, ge=-90, le=90, description="Sonar tilt below the mount (deg, down positive); None: the file's."
    )
    latitude_deg: float | None = Field(
        None, ge=-90, le=90, description="Fixed position (WGS 84); None: the file's."
    )
    longitude_deg: float | None = Field(None, ge=-180, le=180, description="Fixed position (WGS 84).")
    position_sigma_m: float = Field(1.0, gt=0, description="1-σ of the fixed position per axis (m).")
    depth_m: float | None = Field(None, ge=-10, le=11000, description="Fixed depth (m); None: the file's.")
    altitude_m: float | None = Field(
        None,
        gt=0,
        le=1000,
        description="Height of the mount above the seafloor (m; a pole in a basin, measured once); None: "
        "the file's altimeter.",
    )
    altitude_sigma_m: float = Field(0.02, ge=0, description="1-σ of altitude_m (m).")

    @model_validator(mode="after")
    def _position(self) -> FixedMountSettings:
        if (self.latitude_deg is None) != (self.longitude_deg is None):
            raise ValueError("give both latitude_deg and longitude_deg, or neither")
        return self


class BridgeSettings(ServiceSettings):
    """Settings of the sensor bridge."""

    source: Literal["sim", "file"] = Field("sim", description="Simulator, or a real/recorded file.")
    scenario: str = Field("survey", description="Shipped scenario name or YAML path (source=sim).")
    seed: int | None = Field(None, description="Override the scenario's seed (source=sim).")
    realism: Literal["ideal", "realistic", "harsh"] | None = Field(
        None, description="Override the scenario's realism preset (source=sim; sim/realism.py)."
    )
    file: str | None = Field(None, description="File to play (source=file): .aris, Oculus raw, PD0, MCAP.")
    more_files: list[str] = Field(
        default_factory=list,
        description="Further files of the same dive (source=file), merged with file by stamp: a DVL's PD0 "
        "beside a sonar file, or a dive's consecutive sonar files.",
    )
    rate: Literal["realtime", "lockstep", "asap"] = Field("realtime", description="Pacing (see module doc).")
    speed: float = Field(1.0, gt=0, le=1000, description="Real-time factor for rate=realtime.")
    pace_on: dict[str, str] = Field(
        default_factory=lambda: {"navigation": "nav/state"},
        description="Lockstep consumers: service name -> its per-ping output topic (carries ping_seq).",
    )
    lockstep_window: int = Field(4, ge=1, le=1000, description="Frames a lockstep bridge may run ahead.")
    lockstep_lead_s: float = Field(
        2.0,
        ge=0,
        le=60,
        description="Lockstep: the other sensors' samples go out up to this long (s of measurement time) "
        "ahead of a frame waiting for its turn, so a ping whose state interpolates a slow sensor (a 4 Hz "
        "altimeter behind 20 Hz pings) finds the sample after it without waiting for frames held back.",
    )
    pace_stall_s: float = Field(
        5.0, gt=0, description="Lockstep: continue after waiting this long (counted)."
    )
    start_timeout_s: float = Field(60.0, gt=0, description="Lockstep: wait this long for consumers to be up.")
    start_delay_s: float = Field(0.0, ge=0, description="Wait before the first event (s).")
    replay_topics: Literal["sensors", "all"] = Field(
        "sensors", description="MCAP replay: only the sensor topics (the stack recomputes the rest) or all."
    )
    seq_base: Literal["clock"] | int = Field(
        "clock",
        description="The first published ping's seq: 'clock' (µs since the epoch at start, so a restarted "
        "bridge never repeats a ping number the stores already hold) or a fixed int >= 0.",
    )
    resume_wait_s: float = Field(
        3.0,
        gt=0,
        description="Restarted within a dive: wait at most this long for the health of the services on the "
        "bus, to carry on after the newest stamp they hold (see the module doc).",
    )
    exit_when_done: bool = Field(
        False, description="Stop the process when the source is exhausted (flsight replay); else stay idle."
    )
    frames: int | None = Field(
        None, gt=0, le=100000, description="source=sim: pings to simulate instead of the scenario's frames."
    )
    fly_commands: bool = Field(
        False,
        description="source=sim: the simulated vehicle flies the trigger's mission commands (cmd/approach; "
        "closed loop, services/sensor_bridge/closed_loop.py) instead of keeping its survey line.",
    )
    command_delay_s: float = Field(
        2.0,
        gt=0,
        le=60,
        description="fly_commands: a command takes effect this long after its stamp (the controller taking "
        "up a new plan; s of measurement time). A lockstep run keeps it above its window and lead.",
    )
    flown_log: str | None = Field(
        None, description="fly_commands: write every command flown, with its time, here (JSON lines)."
    )
    fixed_mount: FixedMountSettings | None = Field(
        None,
        description="The sonar is on a fixed mount (a pole, a carriage): publish this attitude (and "
        "position, depth, a zero velocity where given) at every frame instead of the source's.",
    )

    @field_validator("seq_base")
    @classmethod
    def _base(cls, v: str | int) -> str | int:
        return check_seq_base(v)

    @model_validator(mode="after")
    def _closed_loop(self) -> BridgeSettings:
        if self.fly_commands and self.source != "sim":
            raise ValueError("fly_commands needs source 'sim': only a simulated vehicle flies the commands")
        if self.fly_commands and self.rate == "lockstep" and self.command_delay_s <= self.lockstep_lead_s:
            raise ValueError(
                f"fly_commands: command_delay_s ({self.command_delay_s} s) must exceed lockstep_lead_s "
                f"({self.lockstep_lead_s} s), or commands would come after the simulation passed their time"
            )
        return self


class BridgeService(Service):
    name = "sensor_bridge"

    def __init__(self, settings: BridgeSettings) -> None:
        super().__init__(settings)
        self.settings: BridgeSettings = settings
        self.pubs: dict[str, TypedPublisher] = {}
        self.done = threading.Event()
        self.published_frames = 0
        self.source_error: ReaderError | DecodeError | None = None  # the damage that ended the source
        self._progress: dict[str, int] = {}
        self._alive: set[str] = set()
        self._pace = threading.Condition()
        self._thread: threading.Thread | None = None
        self._heard: dict[str, int] = {}  # restarted: service -> newest stamp it holds of our topics
        self.resume_after_ns: int | None = None
        self.resume_skipped = 0
        self.follower: CommandFollower | None = None
        if settings.seq_base != "clock":
            self.seq_base = settings.seq_base

    def setup(self) -> None:
        self.source = open_source(self.settings)
        if self.settings.fixed_mount is not None:
            self.source = FixedMountSource(self.source, self.settings.fixed_mount)
        if self.settings.fly_commands:
            from .closed_loop import CommandFollower

            self.follower = CommandFollower(
                self.source.sim, self.settings.command_delay_s, self.settings.flown_log
            )
            self.source.follower = self.follower
            self.subscribe("cmd/approach", self.follower.on_command, Fifo())
            self.subscribe("nav/state", self.follower.on_nav, Fifo())
        for topic in self.source.topics:
            # sonar frames may be dropped under congestion when paced to the wall clock (a live sensor
            # does not wait); a lockstep or asap run must lose nothing, so every topic blocks there
            live = self.settings.rate == "realtime"
            self.pubs[topic] = self.publisher(topic, reliable=not (live and topic == "sonar/frame"))
        if self.settings.rate == "lockstep":
            for service, topic in self.settings.pace_on.items():
                if topic:  # "": paced on its health alone (the trigger: the newest ping it stepped on)
                    self.subscribe(topic, lambda m, k, s=service: self._advance(s, m.ping_seq), Fifo())
                self.subscribe_key(
                    self.keys.status(service), Health, lambda m, k, s=service: self._heard_done(s, m), Fifo()
                )
        if self.settings.rate == "lockstep" or self.restarts:
            self._watch_liveliness()
        if self.restarts:
            self.subscribe_key(self.keys.status("*"), Health, self._hear, Fifo())
        self.set_tick(0.1)
        self._thread = threading.Thread(target=self._produce, name="bridge-producer", daemon=True)
        self._thread.start()

    def _watch_liveliness(self) -> None:
        def on_token(sample: Any) -> None:
            service = str(sample.key_expr).rsplit("/", 1)[-1]
            with self._pace:
                if sample.kind == zenoh.SampleKind.PUT:
                    self._alive.add(service)
                else:
                    self._alive.discard(service)
                self._pace.notify_all()

        assert self.session is not None
        self._zenoh_entities.append(
            self.session.liveliness().declare_subscriber(
                f"{self.keys.prefix}/health/*", on_token, history=True
            )
        )

    def _hear(self, m: Health, key: str) -> None:
        if m.service == self.name:
            return
        mine = [self.keys.topic(t) for t in self.source.topics]
        newest = max((m.last_input_stamp_ns.get(k, -1) for k in mine), default=-1)
        with self._pace:
            self._heard[m.service] = newest
            self._pace.notify_all()

    def _where_the_dive_stands(self) -> int | None:
        """Restarted: the newest stamp of this bridge's topics that a service on the bus has processed
        (None: no service holds any), once every live service has reported or ``resume_wait_s`` passed."""
        deadline = time.monotonic() + self.settings.resume_wait_s
        with self._pace:
            while not self.stop_event.is_set():
                others = self._alive - {self.name}
                if others and others <= set(self._heard):
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    self.note_error(
                        "resume_unheard", f"no health within {self.settings.resume_wait_s} s from "
                        f"{sorted(others - set(self._heard)) or 'any service'}",
                    )  # fmt: skip
                    break
                self._pace.wait(min(left, 0.05))
            newest = max(self._heard.values(), default=-1)
        return newest if newest >= 0 else None

    def _heard_done(self, service: str, m: Health) -> None:
        """A lockstep consumer's health: the newest frame it took counts as answered only while it holds
        no frame waiting for its state (``frames_waiting_for_state``), so the pace follows what consumers
        have done with frames, not what they have received (a tracker behind navigation would otherwise
        gather frames until its join gives them up). A frame refused outright leaves nothing waiting."""
        if m.stats.get("frames_waiting_for_state", 0.0) == 0.0:
            self._advance(service, m.last_input_seq.get(self.keys.sonar_frame, -1))

    def _advance(self, service: str, seq: int) -> None:
        with self._pace:
            if seq > self._progress.get(service, self.seq_base - 1):
                self._progress[service] = seq
                self._pace.notify_all()

    def _wait_consumers_up(self) -> None:
        want = set(self.settings.pace_on)
        deadline = time.monotonic() + self.settings.start_timeout_s
        with self._pace:
            while not want <= self._alive and not self.stop_event.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    self.note_error(
                        "consumers_absent", f"lockstep consumers not up: {sorted(want - self._alive)}"
                    )
                    return
                self._pace.wait(min(left, 0.1))

    def _wait_turn(self, seq: int) -> None:
        need = seq - self.settings.lockstep_window
        deadline = time.monotonic() + self.settings.pace_stall_s
        with self._pace:
            while not self.stop_event.is_set():
                if all(self._progress.get(s, self.seq_base - 1) >= need for s in self.settings.pace_on):
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    self.note_error("pace_timeout", f"consumers behind at frame {seq}: {self._progress}")
                    return
                self._pace.wait(min(left, 0.05))

    def _turn_ready(self, seq: int) -> bool:
        need = seq - self.settings.lockstep_window
        with self._pace:
            return all(self._progress.get(s, self.seq_base - 1) >= need for s in self.settings.pace_on)

    def _release_frames(self, held: deque, block: bool, count: int | None = None) -> None:
        """Publish the held lockstep frames in order: those whose turn has come (``block`` False), or
        waiting for each turn (``block``; at most ``count`` of them)."""
        done = 0
        while held and (count is None or done < count) and not self.stop_event.is_set():
            seq, _, msg = held[0]
            if block:
                self._wait_turn(seq)
            elif not self._turn_ready(seq):
                return
            held.popleft()
            self.pubs["sonar/frame"].put(msg, seq=seq)
            self.published_frames += 1
            done += 1

    def _produce(self) -> None:
        try:
            if self.settings.rate == "lockstep":
                self._wait_consumers_up()
            if self.settings.start_delay_s:
                self.stop_event.wait(self.settings.start_delay_s)
            if self.restarts:
                self.resume_after_ns = after = self._where_the_dive_stands()
                self.log.info(
                    "restarted within dive %s: %s", self.settings.dive_id,
                    "no service holds any of its data, playing from the start" if after is None
                    else f"carrying on after stamp {after} (the newest the services hold)",
                )  # fmt: skip
            t0_wall = time.monotonic()
            t0_stamp: int | None = None
            events: Iterator[tuple[str, Message]] = self.source.messages()
            lockstep = self.settings.rate == "lockstep"
            lead_ns = round(self.settings.lockstep_lead_s * 1e9)
            held: deque[tuple[int, int, Message]] = deque()  # lockstep frames waiting: (seq, stamp, msg)
            for topic, msg in events:
                if self.stop_event.is_set():
                    return
                stamp = msg.header.stamp_ns
                if self.resume_after_ns is not None and stamp <= self.resume_after_ns:
                    self.resume_skipped += 1  # the dive holds it already
                    continue
                if t0_stamp is None:
                    t0_wall, t0_stamp = time.monotonic(), stamp
                if self.settings.rate == "realtime":
                    due = t0_wall + (stamp - t0_stamp) * 1e-9 / self.settings.speed
                    delay = due - time.monotonic()
                    if delay > 0 and self.stop_event.wait(delay):
                        return
                seq = self.seq_base + msg.header.seq  # every key's numbers start at the base
                if lockstep:
                    if topic == "sonar/frame":
                        held.append((seq, stamp, msg))
                        self._release_frames(held, block=False)
                        continue
                    while held and stamp > held[0][1] + lead_ns:  # past the lead: the frame goes first
                        self._release_frames(held, block=True, count=1)
                self.pubs[topic].put(msg, seq=seq)
                if topic == "sonar/frame":
                    self.published_frames += 1
            self._release_frames(held, block=True)
        except (ReaderError, DecodeError) as exc:  # a damaged file: one line naming it, no traceback
            self.source_error = exc  # a reader's names the file, the byte offset and the reason
            self.handler_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            named = exc if isinstance(exc, ReaderError) else f"{self.settings.file}: {exc}"
            self.log.error("source stopped: %s", named)
        except Exception as exc:  # a broken source is reported, the service stays up
            self.handler_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self.log.exception("source failed")
        finally:
            self.done.set()
            self.log.info("source finished: %d frames published", self.published_frames)

    def on_tick(self) -> None:
        if self.settings.exit_when_done and self.done.is_set():
            self.request_stop()

    def health(self) -> Health:
        h = super().health()
        if self.done.is_set() and not self.stop_event.is_set():
            h = h.model_copy(update={"state": "finished"})
        if self.follower is not None:
            h = h.model_copy(update={"stats": {**h.stats, **self.follower.stats()}})
        if self.restarts:
            stats = {"resume.skipped_events": float(self.resume_skipped)}
            if self.resume_after_ns is not None:
                stats["resume.after_stamp_s"] = self.resume_after_ns * 1e-9
            h = h.model_copy(update={"stats": {**h.stats, **stats}})
        return h

    def teardown(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=2.0)


def main(settings: BridgeSettings) -> int:
    return BridgeService(settings).run()
