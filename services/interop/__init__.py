"""Recordings other tools open as they are: ``flsight mcap convert IN --profile NAME OUT``.

Each profile is a module with ``convert(in_path: Path, out_path: Path, progress) -> ConvertReport``
(:mod:`services.interop.report`). ``progress`` is ``None`` or a callable that takes the report so far;
a profile calls it now and then while it converts. Profiles read the input with the project's own
reader (:func:`services.sensor_bridge.recording.read_recording`, what ``flsight replay`` reads) and
decode every message with the project's codec (:func:`schemas.codec.decode_any`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from schemas.errors import ConfigError

from ..sensor_bridge.readers.errors import ReaderError, UnknownFormatError
from .report import ConvertReport

__all__ = [
    "PROFILES",
    "RECORD_PROFILES",
    "ConvertReport",
    "InputMissingError",
    "check_input",
    "convert",
    "load_profile",
    "open_recorder",
]

# profile name -> module that implements it
PROFILES: dict[str, str] = {
    "foxglove": "services.interop.foxglove",
    "ros2": "services.interop.ros2",
}


def load_profile(profile: str):
    """The module of ``profile``; :class:`ConfigError` naming what is missing when it cannot be loaded."""
    if profile not in PROFILES:
        raise ConfigError(f"unknown profile {profile!r}; known: {', '.join(sorted(PROFILES))}")
    module = PROFILES[profile]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        what = exc.name or str(exc)
        if what == module or module.startswith(f"{what}."):
            raise ConfigError(
                f"profile {profile!r} is not available in this install ({module} is missing)"
            ) from None
        raise ConfigError(
            f"profile {profile!r} needs the Python package {what!r}, which is not installed "
            "(pip install the flsight package with its dependencies)"
        ) from exc


class InputMissingError(ReaderError):
    """The input recording does not exist or is not a file."""


def check_input(in_path: Path) -> None:
    """Raise a :class:`ReaderError` unless ``in_path`` is an MCAP file (missing, a folder, another
    format: the error names the file and what it is)."""
    if not in_path.is_file():
        raise InputMissingError(f"{in_path}: no such file")
    from ..sensor_bridge.readers import detect_format

    kind = detect_format(in_path)  # UnknownFormatError for what no reader knows
    if kind != "mcap":
        raise UnknownFormatError(
            f"{in_path}: a {kind} file, not an flsight MCAP recording (flsight process reads {kind} files; "
            "record them with flsight record or flsight demo --record, then convert that)"
        )


def convert(
    in_path: str | Path,
    out_path: str | Path,
    profile: str,
    progress: Callable[[ConvertReport], None] | None = None,
) -> ConvertReport:
    """Convert the flsight recording ``in_path`` into ``out_path`` with ``profile`` (a key of
    :data:`PROFILES`). Raises :class:`ConfigError` (unknown or unavailable profile, output = input) or
    the reader's errors (:class:`~services.sensor_bridge.readers.errors.ReaderError`: missing, damaged
    or not an MCAP); what was whole before damage is in the output, which is always closed."""
    in_path, out_path = Path(in_path), Path(out_path)
    mod = load_profile(profile)
    check_input(in_path)
    if out_path.exists() and in_path.resolve() == out_path.resolve():
        raise ConfigError(f"output {out_path} is the input: name another file")
    return mod.convert(in_path, out_path, progress)


RECORD_PROFILES = ("flsight", "foxglove")


def open_recorder(path: str | Path, metadata: dict[str, str] | None = None, profile: str = "flsight"):
    """A writer with ``write(key, payload, encoding, log_time_ns, publish_time_ns)``, ``count`` and
    ``close()`` for ``profile`` (``flsight record --profile``; :data:`RECORD_PROFILES`): ``flsight``, the
    bus payloads as they are (what ``flsight replay`` plays), or ``foxglove``, Foxglove's schemas (what
    Foxglove opens; not replayable). :class:`ConfigError` for an unknown one or a missing package."""
    from ..sensor_bridge.recording import McapRecorder

    if profile == "flsight":
        return McapRecorder(path, metadata)
    if profile == "foxglove":
        try:
            from .foxglove import FoxgloveWriter
        except ModuleNotFoundError as exc:
            raise ConfigError(f"record --profile foxglove needs the Python package {exc.name!r}") from None
        return FoxgloveWriter(path, metadata)
    raise ConfigError(f"unknown recording profile {profile!r}; known: {', '.join(RECORD_PROFILES)}")
