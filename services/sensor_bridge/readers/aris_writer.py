"""Writing Sound Metrics ARIS recordings (``.aris``, DDF_05): the inverse of :mod:`.aris`.

Layout (SoundMetrics/aris-file-sdk ``type-definitions/C/FileHeader.h`` and ``FrameHeader.h``, packed,
little-endian): a 1024-byte file header, then per frame a 1024-byte frame header and ``SamplesPerBeam ×
beams`` uint8 samples. Frame-header fields are packed at the offsets of :data:`.aris.FRAME_FIELDS`
(the reader's own table, so the two cannot disagree on a name; the tests check the bytes against the
SDK's offsets independently); every other byte is 0. Of the file header the writer fills what the SDK
says "writers should populate" (``Version``, ``FrameCount``, ``NumRawBeams``, ``SamplesPerChannel``) and
the serial number and date; the obsolete fields stay 0 (readers use the frame headers).

Samples: the writer takes a frame as flsight holds it (:class:`.records.SonarRecord` ``image``: rows =
range, row 0 nearest, column 0 the port-most beam) and stores it as a recorded file does, SDK beam 0
(starboard-most) first in each range row, ``ReorderedSamples = 1``. With ``reordered=False`` it stores
the sonar's network order instead (``ReorderedSamples = 0``, :func:`network_order_samples`, the inverse
of the SDK's ``Reorder``), as a frame straight from the sonar would be.
"""

from __future__ import annotations

import datetime as dt
import struct
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType

import numpy as np

from .aris import (
    _BEAMS_PER_PING,
    _CHANNEL_TO_BEAM_GROUP,
    ARIS_SIGNATURE,
    FILE_HEADER_SIZE,
    FRAME_FIELDS,
    FRAME_HEADER_SIZE,
    pings_per_frame,
)
from .aris_beams import beams_of_ping_mode
from .errors import RecordValueError, UnsupportedVariantError

__all__ = [
    "ArisWriter",
    "write_aris",
    "frame_header_bytes",
    "file_header_bytes",
    "network_order_samples",
    "ping_mode_of_beams",
]

_SIGNATURE = struct.unpack("<I", ARIS_SIGNATURE)[0]  # 0x05464444
# Fields the writer sets itself from the samples and the frame's place in the file.
_WRITER_OWNED = frozenset({"FrameIndex", "Version", "SamplesPerBeam", "ReorderedSamples"})
_REQUIRED = ("FrameTime", "PingMode", "SamplePeriod", "SampleStartDelay", "SoundSpeed")
# One ping mode per beam count, the one the SDK reorders (aris.pings_per_frame): 48 -> 1, 96 -> 3, 64 -> 6,
# 128 -> 9 (beams_of_ping_mode lists the others, which share these beam counts).
_PING_MODE_OF_BEAMS = {48: 1, 96: 3, 64: 6, 128: 9}


def ping_mode_of_beams(n_beams: int) -> int:
    """The ARIS ping mode written for a frame of ``n_beams`` beams (1, 3, 6 or 9); raises
    :class:`UnsupportedVariantError` for a beam count no ARIS has (48, 64, 96, 128)."""
    mode = _PING_MODE_OF_BEAMS.get(int(n_beams))
    if mode is None:
        raise UnsupportedVariantError(f"no ARIS has {n_beams} beams (48, 64, 96 or 128)")
    return mode


def network_order_samples(samples: np.ndarray, ping_mode: int) -> np.ndarray:
    """A range-row-major frame ``[sample, SDK beam]`` in the sonar's network order (1-D uint8): the
    inverse of :func:`.aris.reorder_aris_samples`. Ping ``p``'s channel ``c`` is beam ``G[c]·P + p``
    (the SDK's ``Reorder``), so the buffer holds, per ping and per sample, the 16 channels' bytes."""
    p = pings_per_frame(ping_mode)
    if p == 0:
        raise UnsupportedVariantError(f"ARIS ping mode {ping_mode} has no known sample reordering")
    samples = np.asarray(samples)
    if samples.ndim != 2 or samples.shape[1] != _BEAMS_PER_PING * p:
        raise RecordValueError(
            f"ping mode {ping_mode} frames have {_BEAMS_PER_PING * p} beams, got samples {samples.shape}"
        )
    beam_of = _CHANNEL_TO_BEAM_GROUP[None, :] * p + np.arange(p)[:, None]  # [ping, channel] -> beam
    return np.ascontiguousarray(samples[:, beam_of].transpose(1, 0, 2), dtype=np.uint8).reshape(-1)


def _pack(block: bytearray, name: str, value) -> None:
    try:
        offset, code = FRAME_FIELDS[name]
    except KeyError:
        raise RecordValueError(f"ARIS frame header has no field {name!r} flsight writes") from None
    if code in "IQ":
        v = int(value) if isinstance(value, (int, np.integer)) else int(round(float(value)))
        limit = 2**32 if code == "I" else 2**64
        if not 0 <= v < limit:
            raise RecordValueError(
                f"ARIS frame header field {name} = {value!r} does not fit uint{8 * struct.calcsize(code)}"
            )
        struct.pack_into("<" + code, block, offset, v)
    else:
        struct.pack_into("<" + code, block, offset, float(value))


def frame_header_bytes(fields: Mapping[str, float]) -> bytes:
    """A 1024-byte frame header: ``fields`` (names of :data:`.aris.FRAME_FIELDS`) at their SDK offsets,
    ``Version`` the DDF_05 signature, every other byte 0. An unknown name or a value that does not fit
    its integer field raises :class:`RecordValueError`."""
    block = bytearray(FRAME_HEADER_SIZE)
    _pack(block, "Version", _SIGNATURE)
    for name, value in fields.items():
        _pack(block, name, value)
    return bytes(block)


def file_header_bytes(
    *,
    frame_count: int,
    num_raw_beams: int,
    samples_per_channel: int,
    serial: int = 0,
    date: dt.datetime | None = None,
    header_id: str = "",
) -> bytes:
    """A 1024-byte DDF_05 file header (FileHeader.h): Version (0), FrameCount (4), NumRawBeams (16),
    SamplesPerChannel (24), SN (44), strDate (48, 32 chars), strHeaderID (80, 256 chars); else 0."""
    block = bytearray(FILE_HEADER_SIZE)
    struct.pack_into("<I", block, 0, _SIGNATURE)
    struct.pack_into("<I", block, 4, int(frame_count))
    struct.pack_into("<I", block, 16, int(num_raw_beams))
    struct.pack_into("<I", block, 24, int(samples_per_channel))
    struct.pack_into("<I", block, 44, int(serial))
    if date is not None:
        text = date.astimezone(dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S").encode("ascii")
        block[48 : 48 + len(text)] = text
    ident = header_id.encode("ascii", "replace")[:255]
    block[80 : 80 + len(ident)] = ident
    return bytes(block)


class ArisWriter:
    """Write an ``.aris`` file frame by frame (a context manager; :meth:`close` writes the frame count).

    ``serial``: the sonar's serial number (file header ``SN``). ``reordered``: store frames range-row-major
    (``ReorderedSamples = 1``, as recorded files are) or in network order (``0``).
    """

    def __init__(self, path, *, serial: int = 0, reordered: bool = True, header_id: str = "") -> None:
        self.path = Path(path)
        self.serial = int(serial)
        self.reordered = bool(reordered)
        self.header_id = header_id
        self.frames = 0
        self._shape: tuple[int, int] | None = None
        self._first_time: dt.datetime | None = None
        self._stream = self.path.open("wb")
        self._stream.write(bytes(FILE_HEADER_SIZE))  # rewritten by close(), once the count is known

    def write_frame(self, image: np.ndarray, fields: Mapping[str, float]) -> None:
        """Append one frame: ``image`` ``(samples_per_beam, beams)`` uint8, column 0 the port-most beam
        (flsight's order; stored SDK beam 0 = starboard first), and its header ``fields``.

        ``fields`` must hold ``FrameTime`` (µs since 1970), ``PingMode`` (its beam count must be the
        image's), ``SamplePeriod``, ``SampleStartDelay`` (µs) and ``SoundSpeed`` (m/s); the writer sets
        ``FrameIndex``, ``Version``, ``SamplesPerBeam`` and ``ReorderedSamples``. Every frame of a file has
        the first one's shape (the reader checks it)."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 2:
            raise RecordValueError(f"ARIS samples are a 2-D uint8 array, got {image.dtype} {image.shape}")
        missing = [k for k in _REQUIRED if k not in fields]
        if missing:
            raise RecordValueError(f"ARIS frame {self.frames}: header fields {missing} are required")
        owned = sorted(_WRITER_OWNED & set(fields))
        if owned:
            raise RecordValueError(f"ARIS frame {self.frames}: the writer sets {owned} itself")
        n_beams = beams_of_ping_mode(int(fields["PingMode"]))
        if n_beams != image.shape[1]:
            raise RecordValueError(
                f"ARIS frame {self.frames}: PingMode {fields['PingMode']} has {n_beams} beams, "
                f"the image {image.shape[1]}"
            )
        if self._shape is not None and image.shape != self._shape:
            raise RecordValueError(
                f"ARIS frame {self.frames}: shape {image.shape}, the file's is {self._shape}"
            )
        sdk = image[:, ::-1]  # column 0 port-most -> SDK beam 0 starboard-most
        data = sdk if self.reordered else network_order_samples(sdk, int(fields["PingMode"]))
        header = frame_header_bytes(
            {
                **fields,
                "FrameIndex": self.frames,
                "SamplesPerBeam": image.shape[0],
                "ReorderedSamples": 1 if self.reordered else 0,
            }
        )
        self._stream.write(header)
        self._stream.write(np.ascontiguousarray(data, dtype=np.uint8).tobytes())
        if self._first_time is None:
            self._first_time = dt.datetime.fromtimestamp(int(fields["FrameTime"]) * 1e-6, dt.timezone.utc)
        self._shape = image.shape
        self.frames += 1

    def close(self) -> None:
        """Write the file header (frame count, beams, samples, serial, first frame's date); idempotent."""
        if self._stream.closed:
            return
        beams, samples = (self._shape[1], self._shape[0]) if self._shape else (0, 0)
        self._stream.seek(0)
        self._stream.write(
            file_header_bytes(
                frame_count=self.frames,
                num_raw_beams=beams,
                samples_per_channel=samples,
                serial=self.serial,
                date=self._first_time,
                header_id=self.header_id,
            )
        )
        self._stream.close()

    def __enter__(self) -> ArisWriter:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def write_aris(
    path,
    frames: Iterable[tuple[np.ndarray, Mapping[str, float]]],
    *,
    serial: int = 0,
    reordered: bool = True,
    header_id: str = "",
) -> int:
    """Write ``(image, header fields)`` frames (see :meth:`ArisWriter.write_frame`) to ``path``; returns
    the number of frames written."""
    with ArisWriter(path, serial=serial, reordered=reordered, header_id=header_id) as writer:
        for image, fields in frames:
            writer.write_frame(image, fields)
        return writer.frames
