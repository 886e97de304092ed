"""Recordings of the bus in MCAP: every message with its key, schema, receive time and stamp.

Layout: one MCAP channel per key expression (``message_encoding = "msgpack"``: the payload is the
bus payload, byte for byte), one MCAP schema per flsight schema and version (``encoding =
"jsonschema"``, the message's JSON Schema with ``x-flsight-field-order`` on it and on every nested
model, as ``flsight schema`` writes it: the msgpack body is positional, and the sorted ``properties``
do not give the order a generic reader needs), ``log_time`` = when the recorder received it,
``publish_time`` = the message's ``stamp_ns``. A metadata record ``flsight`` carries what produced the
run (scenario, seed, vehicle id), so a replay can be judged against the same ground truth.

No transport here: the recorder's subscription lives in the CLI and the demo.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from schemas.codec import parse_encoding
from schemas.registry import MESSAGES, schema_document

from .readers.errors import CorruptRecordError

__all__ = [
    "McapRecorder",
    "RecordedMessage",
    "read_recording",
    "recording_metadata",
    "schema_document",
    "MCAP_MAGIC",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class RecordedMessage:
    key: str
    payload: bytes
    encoding: str
    log_time_ns: int
    publish_time_ns: int


class McapRecorder:
    """Writes bus messages to an MCAP file. Use as a context manager, or call :meth:`close`."""

    def __init__(self, path: str | Path, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = self.path.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="flsight", library="flsight")
        if metadata:
            self._writer.add_metadata("flsight", {k: str(v) for k, v in metadata.items()})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self.count = 0

    def _schema_id(self, encoding: str) -> int:
        if encoding not in self._schemas:
            parsed = parse_encoding(encoding)
            name, version = parsed if parsed else (encoding or "unknown", 0)
            cls = MESSAGES.get(name)
            data = json.dumps(schema_document(cls)).encode() if cls else b""
            self._schemas[encoding] = self._writer.register_schema(f"{name}/{version}", "jsonschema", data)
        return self._schemas[encoding]

    def write(self, key: str, payload: bytes, encoding: str, log_time_ns: int, publish_time_ns: int) -> None:
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(
                key, "msgpack", self._schema_id(encoding), {"zenoh_encoding": encoding}
            )
        self._writer.add_message(self._channels[key], log_time_ns, payload, publish_time_ns, self._seq)
        self._seq += 1
        self.count += 1

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _records(path: Path) -> Iterator[object]:
    with path.open("rb") as f:
        reader = StreamReader(f, skip_magic=False)
        try:
            yield from reader.records
        except (McapError, EOFError, ValueError, KeyError) as exc:
            raise CorruptRecordError(path, f.tell(), f"MCAP damaged or truncated: {exc}") from None


def read_recording(path: str | Path) -> Iterator[RecordedMessage]:
    """Messages in file order (= receive order); damage ends the stream with :class:`CorruptRecordError`
    after every message before it."""
    path = Path(path)
    channels: dict[int, Channel] = {}
    for rec in _records(path):
        if isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise CorruptRecordError(path, 0, f"message on unknown channel {rec.channel_id}")
            yield RecordedMessage(
                ch.topic,
                bytes(rec.data),
                ch.metadata.get("zenoh_encoding", ""),
                rec.log_time,
                rec.publish_time,
            )


def recording_metadata(path: str | Path) -> dict[str, str]:
    """The ``flsight`` metadata record of a recording (empty if it has none)."""
    for rec in _records(Path(path)):
        if isinstance(rec, Metadata) and rec.name == "flsight":
            return dict(rec.metadata)
        if isinstance(rec, (Schema, Message)):
            break  # metadata is written first
    return {}
