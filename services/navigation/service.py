"""The navigation service: a time-aligned :class:`~schemas.nav.NavState` for every sonar ping.

Shell only: subscribes to the DVL, attitude, depth and altitude streams (FIFO, never dropped) and
to sonar frames (a ring: only the ping's stamp and seq matter here), feeds the core
(:mod:`services.navigation.core`) and publishes the state of every ping. A ping is answered once every
navigation stream has passed its stamp, so the state is *interpolated* between bracketing samples;
a ping still waiting after ``hold_max_s`` is answered with what exists (extrapolated and flagged, or
invalid) rather than held forever. The depth and altimeter streams count while they speak (heard within
``hold_max_s``): a state interpolates them too, and altimeter samples are fed once the chain has passed
their stamp (their seafloor point hangs off the chain's position there), so the same streams give the
same states whatever order their keys arrive in.

With ``publish_now`` (on in ``deploy/vehicle.yaml``: a live consumer needs a state now, not when the
DVL sample after the ping arrives, up to a DVL period later) a ping that navigation has not passed yet
is answered twice, with the same ``ping_seq``: at once with the core's extrapolation from the latest
samples (``Navigator.state_at`` past the newest sample: attitude along the body rate, the last DVL
velocity held, covariance grown for the extrapolation; ``extrapolated`` True), and then with the final
state as above (the interpolated correction, ``extrapolated`` False). An extrapolated state that would
be invalid is not sent early: that ping gets its final state only. The consumers in this repository
use the first state of a ping (:class:`~services.common.pingjoin.PingJoiner`; bench/README.md says
why); a consumer that needs the interpolated state waits for the one with ``extrapolated`` False.

Without a DVL (a recording's own navigation, an INS): ``nav/velocity`` (:class:`~schemas.nav.GroundVelocity`)
dead-reckons as a DVL without beams would, and gives way to a DVL's bottom track while it has lock
(``navigator.dvl_priority_s``); ``nav/position`` (:class:`~schemas.nav.PositionFix`) sets the geodetic
origin (the first accepted fix, unless ``navigator.origin_lat_deg``/``origin_lon_deg`` declare one) and
updates the position, or navigates alone (fixes only). DVL samples, GroundVelocity samples and fixes feed
one chain in stamp order: each waits until attitude has passed its stamp, and until the velocity streams
heard within ``hold_max_s`` have too (:data:`WAITS_FOR`; Zenoh keeps one key's order, not the order
across keys), or for ``hold_max_s``. Every state carries the origin (``origin_lat_deg``/``origin_lon_deg``,
None before one is known); ``Health.stats`` say per source what was taken and rejected, and which
velocity the last state used (see :meth:`NavigationService.health`).

Durable within a dive: after every ``state_every_dvl`` accepted DVL samples the newest dead-reckoning
node goes to ``state_path`` (:mod:`services.navigation.store`, one SQLite row). A process that starts
finds it there and, if it belongs to this dive (``dive_id``) and is at most ``resume_max_age_s`` old,
carries on from it (``Navigator.resume``: the position goes on, its variance grown for the gap) instead
of starting from the origin; the log and ``Health.stats`` (``resume.*``) say which and why.
"""

from __future__ import annotations

import bisect
import math
import time
from collections import Counter, deque
from pathlib import Path

import numpy as np
from pydantic import Field

from schemas.nav import Altitude, Attitude, Depth, DvlVelocity, GroundVelocity, NavState, PositionFix
from schemas.sonar import SonarFrame
from schemas.trigger import OperatorCommand

from ..common import geometry as g
from ..common.config import ServiceSettings
from ..common.service import Fifo, Ring, Service
from .core import STREAMS, VELOCITY_SOURCES, Navigator, NavigatorConfig, NavInputError
from .store import NavStateStore, NavStateStoreError, decide_resume, format_stamp

__all__ = ["NavigationSettings", "NavigationService", "beam_directions_in_body", "main"]

CHAIN_STREAMS = ("dvl", "velocity", "position")
"""The streams that feed the dead-reckoning chain, in the order they are fed at one stamp."""

WAITS_FOR = {"dvl": ("velocity",), "velocity": ("dvl",), "position": ("dvl", "velocity")}
"""Which other chain streams a sample waits for (to have passed its stamp, while they speak): a velocity
stamped before the chain's newest node cannot be integrated (the core rejects it, ``behind_chain``), a
fix can (the core fuses a lagged fix), so nothing waits for the fixes: a recording's fixes are as old as
their GPS age, and a velocity waiting for them would wait for ``hold_max_s`` every time."""

INSTRUMENT_FRAME_IDS = ("dvl", "instrument")
"""``frame_id`` values of a DvlVelocity whose beam unit vectors are in the DVL's instrument frame."""


def beam_directions_in_body(m: DvlVelocity, R_body_dvl: np.ndarray) -> np.ndarray:
    """The sample's beam unit vectors ``(n, 3)`` in the body frame (FRD), as the core takes them.

    ``beam_unit_vectors`` are in the frame of ``m.header.frame_id`` (schema): ``'body'`` as they are;
    ``'dvl'``/``'instrument'`` (a real DVL's own axes, e.g. RDI PD0) rotated by the configured DVL mount,
    ``u_body = R_body_dvl·u_instrument`` (``R_body_dvl`` (3, 3) from ``navigator.dvl_rotation_deg``).
    Raises :class:`NavInputError` (``bad_frame``) for any other frame.
    """
    u = np.asarray(m.beam_unit_vectors, float)
    frame_id = m.header.frame_id
    if frame_id == "body":
        return u
    if frame_id in INSTRUMENT_FRAME_IDS:
        return u @ np.asarray(R_body_dvl, float).T
    raise NavInputError(
        "dvl", "bad_frame", "header.frame_id", frame_id, "beam_unit_vectors must be in 'dvl' or 'body'"
    )


class NavigationSettings(ServiceSettings):
    """Settings of the navigation service."""

    navigator: NavigatorConfig = Field(
        default_factory=NavigatorConfig, description="The dead-reckoning core."
    )
    hold_max_s: float = Field(
        0.5, ge=0, le=10, description="Longest wall-clock wait for navigation past a ping's stamp (s)."
    )
    publish_now: bool = Field(
        False,
        description="Answer a ping at once with the state extrapolated from the latest samples "
        "(extrapolated=True, covariance grown for it), then with the interpolated correction for the same "
        "ping_seq once navigation has passed the ping's stamp (or what exists at hold_max_s). Off: one "
        "state per ping, once interpolated (reproducible runs: the demo's lockstep).",
    )
    publish_on_dvl: bool = Field(
        False,
        description="Also publish a state at every accepted DVL sample, and every GroundVelocity sample used "
        "(ping_seq None): a navigation track from recordings that have no sonar, such as a DVL file.",
    )
    sonar_ring: int = Field(64, ge=1, description="Capacity of the sonar-frame ring (frames shed beyond it).")
    state_path: str | None = Field(
        "flsight-nav.sqlite",
        description="SQLite file of the dead-reckoned state (created if absent), so a navigation restarted "
        "within a dive resumes where it was; beside the map and trigger databases. None: not kept.",
    )
    state_every_dvl: int = Field(
        1,
        ge=1,
        description="Write the state after every this many accepted DVL samples. A write upserts one row "
        "(synchronous=NORMAL: 35 µs median, 70 µs mean with the WAL checkpoints, about a fifth of the "
        "core's own work per DVL sample), so every sample is cheap. A resume's gap grows by up to this "
        "many DVL periods.",
    )
    resume_max_age_s: float = Field(
        120.0,
        gt=0,
        description="A stored state written longer ago than this (s, wall clock), or older than this "
        "at the first DVL sample after the restart (s, stamps), is not resumed: navigation starts from "
        "the origin, and every state is invalid ('restart_without_state') until a position fix places "
        "the vehicle or the operator accepts the origin (cmd/operator 'reset_navigation'): never silently "
        "from the origin. Resumed, the position's σ grows by navigator.resume_speed_bound_mps × the gap.",
    )
    operator_identity: str | None = Field(
        "operator",
        min_length=1,
        description="Who sends every command on cmd/operator (as detection_trigger.operator_identity: the "
        "one identity the vehicle router admits there). A 'reset_navigation' signed by anyone else is "
        "refused and counted (rejected operator_identity). None: take the field as written.",
    )


class NavigationService(Service):
    name = "navigation"

    def __init__(self, settings: NavigationSettings) -> None:
        super().__init__(settings)
        self.settings: NavigationSettings = settings
        self.core = Navigator(settings.navigator)
        # the DVL mount, instrument -> body: the core's own rotation (NavigatorConfig.dvl_rotation_deg)
        self.R_body_dvl = g.rotation_zyx(*np.radians(settings.navigator.dvl_rotation_deg))
        # [stamp_ns, seq, wall time received, early state sent (or tried)], in order of arrival
        self.pending: deque[list] = deque()
        self.early_states = 0  # extrapolated states sent at once (publish_now)
        self.final_states = 0  # states sent once navigation passed the ping (or at hold_max_s)
        self.held_out_states = 0  # of those, sent at hold_max_s with navigation not yet past the ping
        # chain inputs (DVL, GroundVelocity, PositionFix) in stamp order: [stamp, stream order, arrival
        # number, stream, message, wall time received]
        self.pending_chain: list[tuple] = []
        self._arrivals = 0
        self.chain_heard: dict[str, tuple[int, float]] = {}  # stream -> (newest stamp received, wall time)
        self.velocity_states: Counter[str] = Counter()  # states published per velocity source
        self.last_velocity_source = "none"
        self.pending_track: deque[tuple[int, float]] = deque()  # (DVL stamp_ns, wall time)
        self.invalid_states: Counter[str] = Counter()
        self.latest_depth = -1
        self.latest = {"attitude": -1, "dvl": -1, "velocity": -1, "position": -1}
        # altimeter samples held until the chain, attitude and depth have passed them: (stamp, message,
        # wall time received); the altimeter's seafloor point is placed with the chain's position there
        self.pending_altitude: deque[tuple[int, Altitude, float]] = deque()
        self.latest_altitude = -1  # newest altimeter stamp fed to the core
        # depth and altimeter streams -> (newest stamp received, wall time): a ping waits for those that
        # speak (heard within hold_max_s) to pass its stamp, since its state interpolates them
        self.aux_heard: dict[str, tuple[int, float]] = {}
        self.out_seq = 0
        self.store: NavStateStore | None = None
        self.state_writes = 0
        self.state_write_errors = 0
        self.resume_reason = "none"  # the decision at start (store.ResumeDecision.reason), 'no_store'
        self._resume_reported = False
        self._dvl_since_write = 0

    def setup(self) -> None:
        self.open_state()
        self.pub = self.publisher("nav/state")
        self.subscribe("nav/attitude", self.on_attitude, Fifo())
        self.subscribe("nav/dvl", self.on_dvl, Fifo())
        self.subscribe("nav/velocity", self.on_velocity, Fifo())
        self.subscribe("nav/position", self.on_position, Fifo())
        self.subscribe("nav/depth", self.on_depth, Fifo())
        self.subscribe("nav/altitude", self.on_altitude, Fifo())
        self.subscribe("sonar/frame", self.on_frame, Ring(self.settings.sonar_ring))
        self.subscribe("cmd/operator", self.on_operator, Fifo())
        self.set_tick(0.05)

    # --------------------------------------------------------------- durable state

    def open_state(self) -> None:
        """Open ``state_path`` and hand this dive's stored state, if any and recent, to the core.

        A file that cannot be used (corrupt, another kind) is reported, naming it, and navigation runs
        without a durable state: a navigation from the origin beats none."""
        s = self.settings
        if s.state_path is None:
            self.resume_reason = "no_store"
            return
        try:
            Path(s.state_path).parent.mkdir(parents=True, exist_ok=True)
            self.store = NavStateStore(s.state_path)
            stored = self.store.load()
        except (NavStateStoreError, OSError) as exc:
            self.resume_reason = "no_store"
            self.note_error("nav_state_store", str(exc))
            self.log.error("navigation state not kept, starting from the origin: %s", exc)
            if self.store is not None:
                self.store.close()
                self.store = None
            return
        decision = decide_resume(stored, s.dive_id, s.resume_max_age_s)
        self.resume_reason = decision.reason
        self.log.info("%s: %s", s.state_path, decision.message)
        if decision.snapshot is not None:
            self.core.resume(decision.snapshot, max_gap_s=s.resume_max_age_s)
        elif decision.reason == "too_old":  # this dive was navigated before: its position is lost, its
            self.core.require_fix(snapshot=stored.snapshot)  # frame (the origin) is not
            self.log.warning(
                "restarted dive %s without a usable state: states are invalid (restart_without_state) "
                "until a position fix or an operator's reset_navigation",
                s.dive_id,
            )

    def save_state(self) -> None:
        """Write the newest dead-reckoning node (a failed write is counted and navigation goes on)."""
        if self.store is None:
            return
        snap = self.core.snapshot()
        if snap is None:
            return
        try:
            self.store.save(self.settings.dive_id, snap)
            self.state_writes += 1
        except NavStateStoreError as exc:
            self.state_write_errors += 1
            self.note_error("nav_state_write", str(exc))

    def _after_dvl(self) -> None:
        out = self.core.resume_outcome
        if out is not None and not self._resume_reported:
            self._resume_reported = True
            if out.resumed:
                self.log.info(
                    "resumed from %s (gap %.2f s, σ %.2f m)%s",
                    format_stamp(out.from_stamp_ns),
                    out.gap_s,
                    out.sigma_m,
                    "; the DVL clock went back: velocity forgotten" if out.reason != "resumed" else "",
                )
            else:
                self.log.warning(
                    "not resumed from %s: the first DVL sample is %.1f s after it, more than "
                    "resume_max_age_s = %g s; starting from the origin",
                    format_stamp(out.from_stamp_ns),
                    out.gap_s,
                    self.settings.resume_max_age_s,
                )
        self._dvl_since_write += 1
        if self._dvl_since_write >= self.settings.state_every_dvl:
            self._dvl_since_write = 0
            self.save_state()

    def teardown(self) -> None:
        if self.store is not None:
            self.save_state()
            self.store.close()
            self.store = None

    def health(self):
        """``Health.stats`` (all floats), besides the durable state's and the resume's:

        * ``source.<stream>.accepted``, ``source.<stream>.rejected`` and ``source.<stream>.rejected.<reason>``
          for every stream of the core (``dvl``, ``velocity``, ``position``, ``attitude``, ``depth``,
          ``altitude``; reasons as :class:`~services.navigation.core.NavInputError` says);
          ``source.velocity.superseded_by_dvl``: GroundVelocity samples taken but not used, the DVL had lock.
        * ``source.altitude.on_object``: altimeter readings left out, on an object above the tracked seafloor
          plane; ``source.altitude.below_floor``: left out as wrong echoes far below it;
          ``source.altitude.floor_restarted``: the plane restarted (a ledge, a floor that dropped away);
          ``source.altitude.raw``: readings passed on as the raw range (no depth, position or attitude to
          place them). Not under ``rejected``: these samples were valid (see ``Navigator.add_altitude``).
        * ``velocity_source.<src>``: 1.0 for the velocity source the last published state used, 0.0 for the
          others (``dvl``, ``velocity``, ``fixes``, ``none``); ``states.velocity_source.<src>``: states
          published per source.
        * ``origin.known`` (1/0), ``origin.from_fix`` (1/0: the first fix set it, not the settings),
          ``origin.lat_deg``, ``origin.lon_deg`` (only when known); ``fixes.reanchored``.
        * ``states.early``, ``states.final``; ``states.held_out``: final states sent at ``hold_max_s`` before
          navigation had passed the ping (a sensor behind, a stalled feed), with what existed then;
          ``frames_waiting_for_state``: pings not answered yet (a lockstep bridge paces on it).
        """
        h = super().health()
        core = self.core
        stats = {}
        for stream in STREAMS:
            stats[f"source.{stream}.accepted"] = float(core.accepted[stream])
            stats[f"source.{stream}.rejected"] = 0.0
        for (stream, reason), n in core.rejections_by_stream.items():
            stats[f"source.{stream}.rejected"] = stats.get(f"source.{stream}.rejected", 0.0) + n
            stats[f"source.{stream}.rejected.{reason}"] = float(n)
        stats["source.velocity.superseded_by_dvl"] = float(core.events["velocity_superseded_by_dvl"])
        ev = core.events
        stats["source.altitude.on_object"] = float(ev["altimeter_on_object"])
        stats["source.altitude.below_floor"] = float(ev["altimeter_below_floor"])
        stats["source.altitude.floor_restarted"] = float(
            ev["altimeter_floor_restarted"] + ev["altimeter_floor_reacquired"]
        )
        stats["source.altitude.raw"] = float(sum(n for k, n in ev.items() if k.startswith("altimeter_raw:")))
        for src in VELOCITY_SOURCES:
            stats[f"velocity_source.{src}"] = 1.0 if self.last_velocity_source == src else 0.0
            stats[f"states.velocity_source.{src}"] = float(self.velocity_states[src])
        stats["origin.known"] = 1.0 if core.origin is not None else 0.0
        stats["origin.from_fix"] = 1.0 if core.origin_source == "fix" else 0.0
        if core.origin is not None:
            stats["origin.lat_deg"] = float(core.origin.lat_deg)
            stats["origin.lon_deg"] = float(core.origin.lon_deg)
        stats["fixes.reanchored"] = float(core.events["fix_reanchor"])
        stats |= {
            "state.writes": float(self.state_writes),
            "state.write_errors": float(self.state_write_errors),
            "states.early": float(self.early_states),
            "states.final": float(self.final_states),
            "states.held_out": float(self.held_out_states),
            "frames_waiting_for_state": float(len(self.pending)),  # pings navigation has not passed yet
        }
        out = self.core.resume_outcome
        stats["resume.resumed"] = 1.0 if out is not None and out.resumed else 0.0
        if out is not None:
            stats["resume.from_stamp_s"] = out.from_stamp_ns * 1e-9
            stats["resume.gap_s"] = float(out.gap_s)
            if out.sigma_m is not None:
                stats["resume.sigma_m"] = float(out.sigma_m)
        return h.model_copy(update={"stats": {**h.stats, **stats}})

    # --------------------------------------------------------------- inputs

    def _feed(self, fn, *args, **kwargs) -> bool:
        try:
            fn(*args, **kwargs)
            return True
        except NavInputError as exc:
            self.note_error(f"nav_{exc.reason}", str(exc))  # the core counts too: core.rejections
            return False

    def on_attitude(self, m: Attitude, key: str) -> None:
        if self._feed(
            self.core.add_attitude,
            m.header.stamp_ns,
            m.roll_rad,
            m.pitch_rad,
            m.yaw_rad,
            rates_body=m.rates_body_radps,
        ):
            self.latest["attitude"] = max(self.latest["attitude"], m.header.stamp_ns)
        self.release()

    def _queue_chain(self, stream: str, m) -> None:
        """Hold a chain input until it can be fed in stamp order (see :meth:`release`)."""
        now = time.monotonic()
        stamp = m.header.stamp_ns
        heard = self.chain_heard.get(stream)
        self.chain_heard[stream] = (max(stamp, heard[0]) if heard else stamp, now)
        self._arrivals += 1
        bisect.insort(
            self.pending_chain, (stamp, CHAIN_STREAMS.index(stream), self._arrivals, stream, m, now)
        )

    def on_dvl(self, m: DvlVelocity, key: str) -> None:
        # A DVL sample is fed once attitude has passed its stamp (its velocity is rotated with the
        # attitude *at* that stamp); streams from different sensors arrive in any interleaving.
        self._queue_chain("dvl", m)
        self.release()

    def on_velocity(self, m: GroundVelocity, key: str) -> None:
        self._queue_chain("velocity", m)
        self.release()

    def on_operator(self, m: OperatorCommand, key: str) -> None:
        """``reset_navigation``: the operator accepts the origin after a restart without state
        (:meth:`Navigator.operator_reset`). The trigger's commands (acknowledge, veto, abort) are its own."""
        if m.action != "reset_navigation":
            return
        who = self.settings.operator_identity
        if who is not None and m.operator != who:  # the sender is `who` (router policy), whatever it wrote
            self.note_error(
                "operator_identity",
                f"reset_navigation on {key} signed {m.operator!r} refused: the only identity the router "
                f"admits there is {who!r}",
            )
            return
        was = self.core.unanchored
        self.core.operator_reset()
        self.log.warning(
            "reset_navigation by %s: %s", m.operator, f"{was} cleared" if was else "nothing to reset"
        )

    def on_position(self, m: PositionFix, key: str) -> None:
        self._queue_chain("position", m)
        self.release()

    def _feed_velocity(self, m: GroundVelocity) -> None:
        try:
            used = self.core.add_ground_velocity(
                m.header.stamp_ns, m.velocity_mps, frame=m.velocity_frame, velocity_cov=m.velocity_covariance
            )
        except NavInputError as exc:
            self.note_error(f"nav_{exc.reason}", str(exc))
            return
        if used:  # superseded by the DVL's lock: the DVL's stamps say how far the chain got
            self.latest["velocity"] = max(self.latest["velocity"], m.header.stamp_ns)
            self._after_dvl()
            if self.settings.publish_on_dvl:
                self.pending_track.append((m.header.stamp_ns, time.monotonic()))

    def _feed_position(self, m: PositionFix) -> None:
        had_origin = self.core.origin is not None
        try:
            self.core.add_position_fix(
                m.header.stamp_ns, m.latitude_deg, m.longitude_deg, m.horizontal_sigma_m
            )
        except NavInputError as exc:
            self.note_error(f"nav_{exc.reason}", str(exc))
            return
        self.latest["position"] = max(self.latest["position"], m.header.stamp_ns)
        if not had_origin and self.core.origin is not None:
            o = self.core.origin
            self.log.info(
                "geodetic origin from the first position fix (%s): %.7f°, %.7f°",
                m.sensor,
                o.lat_deg,
                o.lon_deg,
            )

    def _feed_dvl(self, m: DvlVelocity) -> None:
        attitude = None
        if m.velocity_frame == "earth" and None not in (m.roll_rad, m.pitch_rad, m.yaw_rad):
            attitude = (m.roll_rad, m.pitch_rad, m.yaw_rad)
        frame = m.velocity_frame  # 'instrument' gets the configured DVL mount rotation and lever arm
        velocity = m.velocity_mps if m.bottom_lock else np.full(3, np.nan)
        ranges = m.beam_ranges_m
        try:  # beam directions in the frame of frame_id: instrument ones through the configured mount
            directions = beam_directions_in_body(m, self.R_body_dvl)
        except NavInputError as exc:
            self.note_error(f"nav_{exc.reason}", str(exc))
            ranges = directions = None  # the velocity still counts; the beams give no altitude
        if self._feed(
            self.core.add_dvl,
            m.header.stamp_ns,
            velocity,
            m.bottom_lock,
            frame=frame,
            beam_ranges=ranges,
            beam_directions_body=directions,
            attitude=attitude,
        ):
            self.latest["dvl"] = max(self.latest["dvl"], m.header.stamp_ns)
            self._after_dvl()
            if attitude is not None:  # the DVL carries its own attitude stream (PD0 files)
                self.latest["attitude"] = max(self.latest["attitude"], m.header.stamp_ns)
            if self.settings.publish_on_dvl:  # answered once depth, if any, has reached the stamp too
                self.pending_track.append((m.header.stamp_ns, time.monotonic()))

    def _heard(self, stream: str, stamp_ns: int) -> None:
        heard = self.aux_heard.get(stream)
        self.aux_heard[stream] = (max(stamp_ns, heard[0]) if heard else stamp_ns, time.monotonic())

    def on_depth(self, m: Depth, key: str) -> None:
        self._heard("depth", m.header.stamp_ns)
        if self._feed(self.core.add_depth, m.header.stamp_ns, m.depth_m):
            self.latest_depth = max(self.latest_depth, m.header.stamp_ns)
        self.release()

    def on_altitude(self, m: Altitude, key: str) -> None:
        # fed once the chain has passed its stamp: the altimeter's seafloor point hangs off the chain's
        # position there, interpolated then rather than extrapolated from whatever had arrived
        self._heard("altitude", m.header.stamp_ns)
        self.pending_altitude.append((m.header.stamp_ns, m, time.monotonic()))
        self.release()

    def _speaks(self, stream: str, now: float) -> bool:
        heard = self.aux_heard.get(stream)
        return heard is not None and now - heard[1] < self.settings.hold_max_s

    def on_frame(self, m: SonarFrame, key: str) -> None:
        self.pending.append([m.header.stamp_ns, m.header.seq, time.monotonic(), False])
        self.release()

    def on_tick(self) -> None:
        self.release()

    # --------------------------------------------------------------- output

    def release(self) -> None:
        """Feed DVL samples that attitude has passed, then answer every ping that navigation has
        passed; whatever waited longer than ``hold_max_s`` goes through with what exists. With
        ``publish_now``, every ping still waiting gets its extrapolated state first, once."""
        now = time.monotonic()
        hold = self.settings.hold_max_s
        while self.pending_chain:
            stamp, _, _, stream, m, received = self.pending_chain[0]
            if now - received < hold:
                own_attitude = stream == "dvl" and m.velocity_frame == "earth" and m.yaw_rad is not None
                if not own_attitude and stamp > self.latest["attitude"]:
                    break
                # another chain stream that speaks may still bring a velocity stamped before this one
                if any(
                    newest < stamp and now - heard_at < hold
                    for other, (newest, heard_at) in self.chain_heard.items()
                    if other in WAITS_FOR[stream]
                ):
                    break
            self.pending_chain.pop(0)
            if stream == "dvl":
                self._feed_dvl(m)
            elif stream == "velocity":
                self._feed_velocity(m)
            else:
                self._feed_position(m)
        # navigation has passed a stamp when attitude and the chain (whichever stream moved it) have
        chain = max(self.latest["dvl"], self.latest["velocity"], self.latest["position"])
        horizon = min(self.latest["attitude"], chain)
        # a state interpolates depth and altitude too: while their sensors speak, it waits for them, so
        # the same streams give the same states whatever order the keys arrive in
        if self._speaks("depth", now):
            horizon = min(horizon, self.latest_depth)
        altitude_horizon = horizon
        while self.pending_altitude:
            stamp, m, received = self.pending_altitude[0]
            if stamp > altitude_horizon and now - received < hold:
                break
            self.pending_altitude.popleft()
            self._feed(self.core.add_altitude, stamp, m.altitude_m, m.sigma_m or None)
            self.latest_altitude = max(self.latest_altitude, stamp)  # passed, taken or not
        if self._speaks("altitude", now):
            horizon = min(horizon, self.latest_altitude)
        while self.pending:
            stamp, seq, received, _ = self.pending[0]
            if stamp > horizon and now - received < self.settings.hold_max_s:
                break
            self.pending.popleft()
            self.publish_state(stamp, seq)
            self.final_states += 1
            self.held_out_states += stamp > horizon
        if self.settings.publish_now:
            for item in self.pending:  # not passed yet: the extrapolation now, the correction later
                if not item[3]:
                    item[3] = True
                    if self.publish_state(item[0], item[1], early=True):
                        self.early_states += 1
        # a track state waits for depth too (at most hold_max_s when there is no depth sensor at all)
        track_horizon = min(horizon, self.latest_depth)
        while self.pending_track:
            stamp, received = self.pending_track[0]
            if stamp > track_horizon and now - received < self.settings.hold_max_s:
                break
            self.pending_track.popleft()
            self.publish_state(stamp, None)

    def publish_state(self, stamp_ns: int, ping_seq: int | None, early: bool = False) -> bool:
        """Publish the core's state at ``stamp_ns``; ``early``: only if valid (an invalid extrapolation
        helps nobody; the final state follows anyway). Returns whether a state went out."""
        s = self.core.state_at(stamp_ns)
        if early and not s.valid:
            return False
        self.last_velocity_source = s.velocity_source
        self.velocity_states[s.velocity_source] += 1
        if not s.valid:
            self.invalid_states[s.invalid_reason or "unknown"] += 1
            if self.invalid_states[s.invalid_reason or "unknown"] in (1, 10, 100):
                self.log.warning("invalid state at %d: %s", stamp_ns, s.invalid_reason)
        lat = lon = None
        origin = self.core.origin
        if origin is not None and np.isfinite(s.position_ned[:2]).all():
            la, lo = origin.to_geodetic(float(s.position_ned[0]), float(s.position_ned[1]))
            lat, lon = float(la), float(lo)
        seafloor = s.seafloor_depth_m
        plane = s.seafloor_gradient is not None and seafloor is not None and s.altitude_sigma_m is not None
        msg = NavState.build(
            stamp_ns,
            self.out_seq,
            "navigation",
            ping_seq=ping_seq,
            valid=bool(s.valid),
            invalid_reason=s.invalid_reason,
            extrapolated=bool(s.extrapolated),
            # an invalid state still goes out (never a silent gap): what the core could not know
            # travels as 0 with an "unknown" covariance instead of NaN, and valid=False says so
            position_ned_m=_finite(s.position_ned, 0.0),
            position_covariance=_finite(s.position_cov, UNKNOWN_VARIANCE),
            roll_rad=float(_finite(s.roll, 0.0)),
            pitch_rad=float(_finite(s.pitch, 0.0)),
            yaw_rad=float(_finite(s.yaw, 0.0)),
            omega_body_radps=_finite(s.omega_body, 0.0),
            rates_source=s.rates_source,
            velocity_body_mps=_finite(s.velocity_body, 0.0),
            velocity_valid=bool(s.velocity_valid),
            velocity_covariance=_finite(s.velocity_cov, UNKNOWN_VARIANCE),
            altitude_m=None if s.altitude_m is None else float(s.altitude_m),
            altitude_source=s.altitude_source,
            depth_m=None if s.depth_m is None else float(s.depth_m),
            bottom_lock=bool(s.bottom_lock),
            distance_travelled_m=float(s.distance_travelled_m),
            origin_lat_deg=s.origin_lat_deg,
            origin_lon_deg=s.origin_lon_deg,
            lat_deg=lat,
            lon_deg=lon,
            coast_sigma_m=float(s.coast_sigma_m) if math.isfinite(s.coast_sigma_m) else UNKNOWN_SIGMA,
            altitude_sigma_m=None if s.altitude_m is None else s.altitude_sigma_m,
            seafloor_depth_m=float(seafloor) if plane else None,
            seafloor_gradient=np.array(s.seafloor_gradient, float) if plane else None,
            seafloor_sigma_m=float(s.altitude_sigma_m) if plane else None,
        )
        self.pub.put(msg)
        self.out_seq += 1
        return True


UNKNOWN_VARIANCE = 1e12  # m² (or m²/s²): "unknown" in a covariance that must stay finite
UNKNOWN_SIGMA = 1e6  # m: its square root, for a σ that must stay finite


def _finite(value, fill: float) -> np.ndarray:
    """``value`` as a float array with NaN/inf replaced by ``fill`` (only invalid states have any)."""
    arr = np.asarray(value, float)
    return np.where(np.isfinite(arr), arr, fill) if not np.isfinite(arr).all() else arr


def main(settings: NavigationSettings) -> int:
    return NavigationService(settings).run()
