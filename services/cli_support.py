"""What every ``flsight`` sub-command shares: stop signals, a worker that keeps the main thread free
for them, the replay progress line, the checks of an argument before anything runs, the version.

Stop signals (:class:`StopSignals`): SIGINT and SIGTERM end a command at once. The first one is
remembered and the command exits ``128 + signum`` (:data:`~services.exit_codes.INTERRUPTED` 130,
:data:`~services.exit_codes.TERMINATED` 143), whatever it returned: a run cut short says so. A command
that runs in the main thread gets a :class:`Stopped` exception (a ``KeyboardInterrupt``, so ``finally``
blocks and ``except KeyboardInterrupt`` clean up as for Ctrl-C); a command waiting on a worker
(:meth:`StopSignals.wait_for`) is told instead and stops its worker cleanly.

Python runs a signal handler only in the main thread and only between bytecodes: a main thread blocked
in a call into Rust (``zenoh.open`` retrying a router that is not there) would not see SIGTERM until the
call returns. :meth:`StopSignals.wait_for` runs such a call in a worker and waits in short steps.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "Stopped",
    "StopSignals",
    "ReplayProgress",
    "file_position",
    "mcap_topic_counts",
    "check_scenario_arg",
    "flsight_version",
]

T = TypeVar("T")

# how often a waiting main thread looks at its worker and at a stop request (s): the bound on how late
# a stop is acted on, small against a person's reaction and large against the cost of waking up
_POLL_S = 0.05
MCAP_MAGIC = b"\x89MCAP0\r\n"  # services.sensor_bridge.recording.MCAP_MAGIC, without importing the bridge


class Stopped(KeyboardInterrupt):
    """A stop signal arrived; ``exit_code`` is ``128 + signum`` as a shell reports it."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum


class StopSignals:
    """SIGINT and SIGTERM for the life of one command (installed by :meth:`install`, main thread only)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.event = threading.Event()
        self.raising = True  # a signal raises Stopped in the main thread (off within wait_for/quiet)
        self.abandoned = False  # a worker was left running (still connecting): exit without joining it
        self.count = 0  # signals so far: a second one while a worker stops cleanly leaves it

    @property
    def exit_code(self) -> int | None:
        return None if self.signum is None else 128 + self.signum

    def install(self) -> None:
        # installed even where the parent left SIGINT ignored (a background job of a non-interactive shell)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
        self.count += 1
        self.event.set()
        if self.raising:
            raise Stopped(signum)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for a stop signal (True) or ``timeout`` seconds (False), responsive to signals."""
        raising, self.raising = self.raising, False
        try:
            return self.event.wait(timeout)
        finally:
            self.raising = raising

    def wait_for(
        self,
        fn: Callable[[], T],
        *,
        on_stop: Callable[[], bool] | None = None,
        on_tick: Callable[[], None] | None = None,
        name: str = "flsight-worker",
    ) -> T:
        """Run ``fn`` in a daemon thread and return what it returns (or raise what it raised).

        On a stop signal ``on_stop`` is called once: True means "the worker is stopping, wait for it"
        (a service closing its session); False, or no ``on_stop``, leaves the worker and raises
        :class:`Stopped` at once (a worker still connecting holds nothing to save); so does a second
        signal while the worker stops (a second Ctrl-C: leave now). ``on_tick`` is called
        about every 50 ms while waiting (a progress line).
        """
        box: dict[str, Any] = {}

        def work() -> None:
            try:
                box["value"] = fn()
            except BaseException as exc:  # handed to the main thread
                box["error"] = exc

        worker = threading.Thread(target=work, name=name, daemon=True)
        raising, self.raising = self.raising, False
        try:
            worker.start()
            stopping = False
            while worker.is_alive():
                worker.join(_POLL_S)
                if on_tick is not None:
                    on_tick()
                if self.event.is_set() and not stopping:
                    stopping = True
                    first = self.count
                    if on_stop is None or not on_stop():
                        self.abandoned = True
                        raise Stopped(self.signum or signal.SIGTERM)
                if stopping and worker.is_alive() and self.count > first:
                    self.abandoned = True
                    raise Stopped(self.signum or signal.SIGTERM)
        finally:
            self.raising = raising
        if "error" in box:
            raise box["error"]
        return box["value"]


def exit_now(code: int) -> None:
    """End the process with ``code`` without waiting for abandoned workers (a thread inside zenoh.open,
    a session's own threads, which would otherwise hold the interpreter's exit)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


# ---------------------------------------------------------------------------- replay progress


def file_position(path: str | Path) -> int | None:
    """How far this process has read ``path``: the offset of its open descriptor on the file (Linux
    ``/proc/self/fdinfo``; a buffered reader is at most its buffer, 8 KiB, ahead of what it parsed).
    None where the file is not open or the system has no ``/proc``."""
    try:
        target = os.path.realpath(path)
        best = None
        for fd in os.listdir("/proc/self/fd"):
            try:
                if os.readlink(f"/proc/self/fd/{fd}") != target:
                    continue
                with open(f"/proc/self/fdinfo/{fd}") as f:
                    for line in f:
                        if line.startswith("pos:"):
                            pos = int(line.split()[1])
                            best = pos if best is None else max(best, pos)
                            break
            except OSError:  # closed between listing and reading
                continue
        return best
    except OSError:
        return None


def _clock(seconds: float) -> str:
    s = int(round(max(0.0, seconds)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def mcap_topic_counts(path: str | Path) -> dict[str, int] | None:
    """Messages per topic (``nav/dvl``...: the key less ``flsight/<vehicle>/``) from an MCAP file's
    summary statistics; None where the file has none (cut before its summary) or is no MCAP."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # no summary to read: the caller falls back to the file position
        return None
    if summary is None or summary.statistics is None:
        return None
    counts: dict[str, int] = {}
    for channel_id, n in summary.statistics.channel_message_counts.items():
        channel = summary.channels.get(channel_id)
        if channel is not None:
            topic = "/".join(channel.topic.split("/")[2:])
            counts[topic] = counts.get(topic, 0) + n
    return counts


class ReplayProgress:
    """One progress line on stderr about every ``period_s`` (1 s): messages and frames published, the
    position in the file (%) and an ETA, the time so far scaled by what is left
    (``elapsed * (1 - f) / f``), which a paced replay follows closely.

    The position is the messages published against the number the replay will publish where the file
    says it (an MCAP recording's summary counts each topic's messages; its compressed chunks make the
    read position jump a megabyte at a time), else the read position (:func:`file_position`) against
    the file's size (an instrument file, read record by record).

    ``service`` is a running :class:`~services.sensor_bridge.service.BridgeService` (its counters are
    read, never written); ``clock`` is replaceable in tests.
    """

    def __init__(
        self,
        service: Any,
        path: str | Path,
        *,
        out: Any = None,
        period_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.service = service
        self.path = Path(path)
        self.size = self.path.stat().st_size
        self.out = out if out is not None else sys.stderr
        self.period_s = period_s
        self.clock = clock
        self.started: float | None = None  # the first line's time (the replay's start, once connected)
        self.finished = False  # set by the caller once the whole file went out: 100 %
        self._last = -float("inf")
        self._pos = 0
        self._text = ""
        with self.path.open("rb") as f:
            is_mcap = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
        self._counts = mcap_topic_counts(self.path) if is_mcap else None
        self._total: int | None = None  # messages the replay will publish, once its source is open
        self.lines = 0

    def line(self) -> str:
        svc = self.service
        status = svc.keys.prefix + "/status/"
        messages = sum(n for k, n in list(svc.messages_out.items()) if not k.startswith(status))
        if self._counts is not None and self._total is None and getattr(svc, "source", None) is not None:
            self._total = sum(self._counts.get(t, 0) for t in svc.source.topics)
        f = None
        if self._total:
            f = messages / self._total
        else:
            pos = file_position(self.path)
            if pos is not None:
                self._pos = max(self._pos, pos)  # closed at the end: the last position seen
            if self.size > 0 and (pos is not None or self._pos):
                f = self._pos / self.size
        if self.finished:
            f = 1.0
        if self.started is None:
            self.started = self.clock()
        elapsed = self.clock() - self.started
        text = f"replay {self.path.name}: {messages} messages, {svc.published_frames} frames"
        if f is not None:
            f = min(1.0, f)
            text += f", {100 * f:.1f}% of the file"
            if 0 < f < 1:
                text += f", ETA {_clock(elapsed * (1 - f) / f)}"
        return text + f", {_clock(elapsed)} elapsed"

    def tick(self, force: bool = False) -> None:
        now = self.clock()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        text = self.line()
        if force and text == self._text:
            return  # the closing line says nothing the last one did not
        self._text = text
        print(text, file=self.out, flush=True)
        self.lines += 1


# ---------------------------------------------------------------------------- argument checks


def check_scenario_arg(scenario: str) -> None:
    """``flsight demo --scenario``: a shipped name, or a YAML file. A recording (ARIS, Oculus, PD0, MCAP)
    or any other file that is not UTF-8 text raises :class:`ConfigError` saying what to use instead."""
    from schemas.errors import ConfigError

    p = Path(scenario)
    if not p.is_file():
        return  # a shipped name, or a path load_scenario reports as missing
    from .sensor_bridge.readers import detect_format
    from .sensor_bridge.readers.errors import ReaderError

    try:
        fmt = detect_format(p)
    except (ReaderError, OSError):
        fmt = None
    if fmt == "mcap":
        raise ConfigError(
            f"{scenario} is not a scenario YAML (it is an MCAP recording); "
            f"use flsight demo --replay {scenario}"
        )
    if fmt is not None:
        kind = {"aris": "an ARIS", "oculus": "an Oculus", "pd0": "a PD0"}[fmt]
        raise ConfigError(
            f"{scenario} is not a scenario YAML (it is {kind} recording); use flsight process {scenario}"
        )
    try:
        with p.open(encoding="utf-8") as f:
            f.read(1 << 20)
    except UnicodeDecodeError:
        raise ConfigError(f"{scenario} is not a scenario YAML; use flsight process for recordings") from None


# ---------------------------------------------------------------------------- version


def flsight_version() -> str:
    """The installed distribution's version (importlib.metadata); in a checkout that was never installed,
    pyproject.toml's, marked as such."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("flsight")
    except PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    try:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib

        return f"{tomllib.loads(pyproject.read_text())['project']['version']} (checkout, not installed)"
    except (OSError, KeyError, ValueError, ImportError):  # ImportError: 3.10 with no tomli on the path
        return "unknown (not installed)"
