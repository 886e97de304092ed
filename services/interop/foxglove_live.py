"""Foxglove live: the topside monitor's messages served to Foxglove through foxglove-sdk's WebSocket server.

``flsight monitor --foxglove [PORT]`` (issue 20 item 2). Every message the monitor receives from a vehicle
(sonar frames, tracker output, navigation, triggers, health, the map grid it polls) goes through the same
conversion as a ``--profile foxglove`` recording (:class:`services.interop.foxglove.FoxgloveWriter`, its
module docstring lists the channels), with the WebSocket server as the sink instead of an MCAP file. In
Foxglove: *Open connection*, *Foxglove WebSocket*, ``ws://127.0.0.1:PORT``.

Access. The server advertises no capability: no client publishing, no services, no parameters, so
nothing a Foxglove user does reaches a vehicle; operator decisions stay on the dashboard, behind its login
and role (:mod:`services.topside.web`). Foxglove's protocol has no login of its own, so the server listens
on loopback only, whatever the dashboard's ``web_host``: from another machine, tunnel to it (``ssh -L``).

Load. :meth:`FoxgloveLive.offer` never blocks the monitor's Zenoh callbacks: messages queue for one
converter thread (the writer is not thread-safe), and beyond ``queue_max`` the newest is dropped and
counted (:attr:`FoxgloveLive.dropped`), so a slow converter costs the live view frames, never the
dashboard its data.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

import foxglove

from schemas.errors import ConfigError

from .foxglove import FoxgloveWriter

__all__ = ["FoxgloveLive", "LOOPBACK"]

log = logging.getLogger("flsight.topside.foxglove")

LOOPBACK = "127.0.0.1"


class FoxgloveLive:
    """A foxglove-sdk WebSocket server on ``127.0.0.1:port`` (0: any free port) fed by :meth:`offer`."""

    def __init__(self, port: int, *, queue_max: int = 256, name: str = "flsight topside") -> None:
        self.writer = FoxgloveWriter(None)
        try:
            self.server = foxglove.start_server(
                name=name, host=LOOPBACK, port=int(port), capabilities=[], context=self.writer.context
            )
        except RuntimeError as exc:  # foxglove-sdk's for a port it cannot bind ("Address already in use")
            raise ConfigError(
                f"--foxglove {port}: cannot serve Foxglove on {LOOPBACK}:{port}: {exc}"
            ) from None
        self.port = int(self.server.port)
        self.sent = 0  # messages converted
        self.dropped = 0  # messages dropped with the queue full
        self.errors = 0  # messages the conversion raised on (logged)
        self._queue: queue.Queue[tuple[str, Any, int] | None] = queue.Queue(maxsize=queue_max)
        self._thread = threading.Thread(target=self._run, name="foxglove-live", daemon=True)
        self._thread.start()
        log.info("Foxglove live at %s (read-only: no client publishing, services or parameters)", self.url)

    @property
    def url(self) -> str:
        return f"ws://{LOOPBACK}:{self.port}"

    def offer(self, key: str, msg: Any) -> None:
        """Queue one decoded message received on ``key`` (never blocks; dropped and counted when full)."""
        try:
            self._queue.put_nowait((key, msg, time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            key, msg, log_ns = item
            try:
                self.writer.write_message(key, msg, log_ns)
                self.sent += 1
            except Exception:  # one message the conversion cannot take must not end the live view
                self.errors += 1
                log.exception("Foxglove conversion of a message on %s failed", key)

    def close(self) -> None:
        """Stop the converter (what is queued is converted first), then the server."""
        try:
            self._queue.put(None, timeout=5.0)
        except queue.Full:
            pass
        self._thread.join(10.0)
        log.info(
            "Foxglove live closed: %d messages sent, %d dropped (queue full), %d failed to convert",
            self.sent, self.dropped, self.errors,
        )  # fmt: skip
        try:
            self.writer.close()
        finally:
            self.server.stop()
