"""The simulated vehicle flying the trigger's mission commands: the bridge's side of the closed loop.

The bridge (``fly_commands``) hears ``cmd/approach`` (``schemas.trigger.MissionCommand``) and the
navigation's states. A command stamped ``s`` takes effect ``command_delay_s`` later (the vehicle's
controller taking up a new plan), at the first event of the simulation at or after ``s + delay``, so
the same commands give the same flight whatever the load. One that reaches the bridge after the
simulation passed that time is flown from the next event and counted ``late``: a lockstep run paces on
the trigger (:mod:`services.sensor_bridge.service`) so that this does not happen while
``command_delay_s`` exceeds the lockstep window and lead.

The trigger places its waypoints in the navigation frame; the vehicle steers on its navigation, so it
arrives where its navigation says the waypoint is. The simulator flies the true trajectory, so the
target is moved by the navigation's error at the command's stamp (the newest per-ping state at or before
it, against the true pose there).

Every command flown is written, with the time it took effect, to ``flown_log`` (JSON lines) when given:
:func:`replay_flown` applies them to a fresh :class:`~.sim.simulation.Simulation` of the same scenario,
seed and realism, which then flies the same trajectory (the demo scores the truth on it).
"""

from __future__ import annotations

import json
import threading
from collections import deque
from pathlib import Path

import numpy as np

from schemas.nav import NavState
from schemas.trigger import MissionCommand

from .sim.guidance import FlyCommand
from .sim.simulation import Simulation

__all__ = ["CommandFollower", "replay_flown", "read_flown"]


class CommandFollower:
    """Takes commands and navigation states (from the bus's threads) and flies the due commands on
    ``sim`` when the bridge's producer calls :meth:`apply_due` with the time of the event it just sent."""

    def __init__(self, sim: Simulation, delay_s: float, log_path: str | Path | None = None) -> None:
        self.sim = sim
        self.delay_s = float(delay_s)
        self._lock = threading.Lock()
        self._pending: list[tuple[float, int, MissionCommand]] = []
        self._order = 0
        self._nav: deque[tuple[int, float, float]] = deque(maxlen=20000)
        self._last_t: float | None = None
        self.received = self.flown = self.late = self.not_flown = 0
        self.log_path = None if log_path is None else Path(log_path)
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self.log_path.write_text("")

    def on_command(self, m: MissionCommand, key: str = "") -> None:
        due = self.sim.time_s(m.header.stamp_ns) + self.delay_s
        with self._lock:
            self._pending.append((due, self._order, m))
            self._order += 1
            self.received += 1

    def on_nav(self, m: NavState, key: str = "") -> None:
        if m.ping_seq is None or not m.valid:
            return
        with self._lock:
            self._nav.append((m.header.stamp_ns, float(m.position_ned_m[0]), float(m.position_ned_m[1])))

    def _nav_offset(self, stamp_ns: int) -> np.ndarray:
        """Navigation's horizontal error (estimate − truth, m) at the newest state at or before the stamp."""
        with self._lock:
            states = [s for s in self._nav if s[0] <= stamp_ns] or list(self._nav)[:1]
        if not states:
            return np.zeros(2)
        stamp, n, e = max(states, key=lambda s: s[0])
        true = self.sim.true_pose(stamp).position_ned
        return np.array([n - true[0], e - true[1]])

    def apply_due(self, t_s: float) -> None:
        """Fly every command due by ``t_s`` (the time of the event just sent), from ``t_s`` on."""
        with self._lock:
            due = sorted(c for c in self._pending if c[0] <= t_s)
            self._pending = [c for c in self._pending if c[0] > t_s]
        for due_s, _, m in due:
            late = self._last_t is not None and due_s < self._last_t
            self.late += late
            offset = self._nav_offset(m.header.stamp_ns)
            wp = m.waypoint_ned_m
            target = None if wp is None else (float(wp[0] - offset[0]), float(wp[1] - offset[1]))
            ext = m.extent_m
            fly = FlyCommand(
                m.command, target, m.altitude_m, None if ext is None else (float(ext[0]), float(ext[1])),
                m.trigger_id, m.object_height_m,
            )  # fmt: skip
            flown = self.sim.fly(t_s, fly)
            self.flown += flown
            self.not_flown += not flown
            if self.log_path is not None:
                rec = {
                    "t_s": t_s, "command_stamp_ns": m.header.stamp_ns, "due_s": due_s, "late": bool(late),
                    "flown": bool(flown), "nav_offset_ne": [float(x) for x in offset], "fly": fly.to_dict(),
                }  # fmt: skip
                with self.log_path.open("a") as f:
                    f.write(json.dumps(rec) + "\n")
        self._last_t = t_s

    def stats(self) -> dict[str, float]:
        return {
            "closed_loop.commands": float(self.received),
            "closed_loop.flown": float(self.flown),
            "closed_loop.not_flown": float(self.not_flown),
            "closed_loop.late": float(self.late),
        }


def read_flown(path: str | Path) -> list[dict]:
    """The records of a ``flown_log`` (one per command taken, flown or not)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def replay_flown(sim: Simulation, path: str | Path) -> list[dict]:
    """Fly on ``sim`` every command the log says was flown, at its time: ``sim`` then flies what the
    bridge's simulation flew. Returns the log's records."""
    records = read_flown(path)
    for r in records:
        if r["flown"]:
            sim.fly(float(r["t_s"]), FlyCommand.from_dict(r["fly"]))
    return records
