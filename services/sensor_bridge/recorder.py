"""``flsight record``: a client that writes every message on a vehicle's bus to MCAP.

The Zenoh callback only enqueues; one writer thread owns the file (MCAP writing, and the chunk
compression it does, never runs on Zenoh's threads). It writes through any writer with
``write(key, payload, encoding, log_time_ns, publish_time_ns)``, ``count`` and ``close()``: the bus
payloads as they are by default (:class:`~.recording.McapRecorder`, what ``flsight replay`` plays), or
another profile's writer (``services.interop.open_recorder``: Foxglove's schemas), chosen by the caller so
that the bridge does not depend on the interop profiles above it.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path

import zenoh

from schemas.codec import header_of
from schemas.keys import Keys

from .recording import McapRecorder

__all__ = ["BusRecorder"]

_STOP = object()


class BusRecorder:
    """Records ``flsight/<vehicle_id>/**`` from an open session until :meth:`close`."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        path: str | Path,
        metadata: dict[str, str] | None = None,
        writer=None,
    ) -> None:
        """``writer``: an open writer for ``path`` (None: a :class:`~.recording.McapRecorder` of it)."""
        self.recorder = McapRecorder(path, metadata) if writer is None else writer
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
