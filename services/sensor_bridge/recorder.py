"""``flsight record``: a client that writes every message on a vehicle's bus to MCAP.

The Zenoh callback only enqueues; one writer thread owns the file (MCAP writing, and the chunk
compression it does, never runs on Zenoh's threads). Profiles (:data:`RECORD_PROFILES`): ``flsight``
(the bus payloads as they are, services/sensor_bridge/recording.py: what ``flsight replay`` plays) or
``foxglove`` (Foxglove's schemas, services/interop/foxglove.py: what Foxglove opens; not replayable).
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

import zenoh

from schemas.codec import header_of
from schemas.errors import ConfigError
from schemas.keys import Keys

from .recording import McapRecorder

__all__ = ["BusRecorder", "RECORD_PROFILES", "open_recorder"]

_STOP = object()
RECORD_PROFILES = ("flsight", "foxglove")


def open_recorder(path: str | Path, metadata: dict[str, str] | None = None, profile: str = "flsight"):
    """A writer with ``write(key, payload, encoding, log_time_ns, publish_time_ns)``, ``count`` and
    ``close()`` for ``profile``; :class:`ConfigError` for an unknown one or a missing package."""
    if profile == "flsight":
        return McapRecorder(path, metadata)
    if profile == "foxglove":
        try:
            from ..interop.foxglove import FoxgloveWriter
        except ModuleNotFoundError as exc:
            raise ConfigError(f"record --profile foxglove needs the Python package {exc.name!r}") from None
        return FoxgloveWriter(path, metadata)
    raise ConfigError(f"unknown recording profile {profile!r}; known: {', '.join(RECORD_PROFILES)}")


class BusRecorder:
    """Records ``flsight/<vehicle_id>/**`` from an open session until :meth:`close`."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        path: str | Path,
        metadata: dict[str, str] | None = None,
        profile: str = "flsight",
    ) -> None:
        self.recorder = open_recorder(path, metadata, profile)
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._write, name="mcap-writer", daemon=True)
        self._thread.start()
        self._sub = session.declare_subscriber(f"{keys.prefix}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(
            (str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.time_ns())
        )

    def _write(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            key, payload, encoding, log_ns = item
            self.recorder.write(key, payload, encoding, log_ns, _publish_time(payload, log_ns))

    @property
    def count(self) -> int:
        return self.recorder.count

    def close(self) -> None:
        self._sub.undeclare()
        self._queue.put(_STOP)
        self._thread.join()
        self.recorder.close()


def _publish_time(payload: bytes, default: int) -> int:
    """The message's own stamp_ns (its measurement time), read from the header without validation."""
    header = header_of(payload)
    stamp = header.get("stamp_ns") if header else None
    return stamp if isinstance(stamp, int) and stamp >= 0 else default
