"""``flsight up``: host the vehicle's Zenoh router and run every configured service as its own process.

Each service is started with spawn/exec (``python -m services.<name>``, never ``fork``: forking after
a Zenoh session is open is unsafe), its log lines are prefixed with its name, a service that dies is
restarted with back-off (its restart count reaches its health message through ``FLSIGHT_RESTARTS``),
and Ctrl-C / SIGTERM stops everything cleanly (SIGTERM, then SIGKILL after a grace period).

Bad settings never loop. Before anything starts (the router included) the launcher loads every enabled
service's settings with that service's own settings class from the very command line the child will
get (:func:`services.common.entry.parse_settings`); any error refuses the whole run with one
:class:`ConfigError` naming every bad service with its file, field and value. A child that still exits
with the configuration-error code 2 (its deploy file edited since, a setting only its setup can check)
is not restarted: it is listed in :attr:`Launcher.failed` with its last output lines, and the others
keep running.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import signal
import subprocess
import sys
import threading
import time
import unicodedata
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.errors import ConfigError

from .config import ZenohSettings, format_validation_error, read_yaml
from .dive import DIVE_ENV, check_dive_id, new_dive_id
from .entry import CONFIG_ERROR_EXIT, parse_settings
from .session import open_session

__all__ = ["Launcher", "DeploySpec", "load_deploy", "SERVICES", "SETTINGS_OF", "settings_class"]

log = logging.getLogger("flsight.launcher")

# the settings class each ``services/<name>/__main__.py`` hands to service_main, as "module:Class"
# (tests/unit/test_launcher_config.py reads every __main__ and checks this table against it)
SETTINGS_OF = {
    "sensor_bridge": "services.sensor_bridge.service:BridgeSettings",
    "navigation": "services.navigation.service:NavigationSettings",
    "obstacle_tracker": "services.obstacle_tracker.service:TrackerSettings",
    "seafloor_mapper": "services.seafloor_mapper.service:MapperSettings",
    "detection_trigger": "services.detection_trigger.service:TriggerSettings",
    "topside": "services.topside.monitor:MonitorSettings",
    "ros2_bridge": "services.ros2_bridge.service:Ros2BridgeSettings",
}
SERVICES = tuple(SETTINGS_OF)
# lines of a child's output kept to say why it failed
_TAIL_LINES = 20


class ServiceEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="Start this service.")
    settings: dict[str, Any] = Field(default_factory=dict, description="The service's own settings.")
    args: list[str] = Field(default_factory=list, description="Extra command-line arguments.")


class ZenohSides(BaseModel):
    model_config = ConfigDict(extra="forbid")

    router: ZenohSettings = Field(
        default_factory=lambda: ZenohSettings(mode="router", listen=["tcp/127.0.0.1:7447"]),
        description="The router the launcher hosts.",
    )
    services: dict[str, Any] = Field(
        default_factory=dict, description="Zenoh settings of every service (connect defaults to the router)."
    )


class DeploySpec(BaseModel):
    """A deploy file: the vehicle id, the Zenoh sides and which services run with which settings."""

    model_config = ConfigDict(extra="forbid")

    vehicle_id: str = Field("auv1", description="Vehicle id (key prefix flsight/<vehicle_id>/).")
    zenoh: ZenohSides = Field(default_factory=ZenohSides, description="Router and service Zenoh settings.")
    services: dict[str, ServiceEntry] = Field(default_factory=dict, description="Services by name.")
    restart_backoff_s: list[float] = Field(
        [0.2, 10.0], min_length=2, max_length=2, description="First and longest delay before a restart (s)."
    )
    stable_after_s: float = Field(10.0, gt=0, description="Run this long to reset the back-off.")


def load_deploy(path: str | Path) -> DeploySpec:
    data = read_yaml(path)
    try:
        spec = DeploySpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(path))) from None
    unknown = sorted(set(spec.services) - set(SERVICES))
    if unknown:
        raise ConfigError(f"{path}: field services: unknown service(s) {unknown}; known: {list(SERVICES)}")
    return spec


def service_available(name: str) -> bool:
    """True when ``python -m services.<name>`` exists in this installation."""
    return importlib.util.find_spec(f"services.{name}.__main__") is not None


def settings_class(name: str) -> type:
    """The settings class service ``name`` loads its settings with (imported, not started)."""
    module, _, cls = SETTINGS_OF[name].partition(":")
    return getattr(importlib.import_module(module), cls)


# zenoh 1.x (DEFAULT_CONFIG.json5, scouting/delay): "the period dedicated to scouting remote peers before
# attempting other operations", 500 ms by default, which zenoh.open waits out in router mode. The router
# the launcher hosts has nothing to scout for (multicast scouting is off, its clients dial it) and does
# nothing else with its session, so its open needs no delay: 0.50 s -> 0.003 s (2-core VM), at the
# start of every `flsight up`, demo and process run. A deploy file's own `extra` entry wins.
ROUTER_SCOUTING_DELAY = "scouting/delay"

_LINE_MAX = 64 * 1024  # a child's longer line is cut into pieces of this many bytes, each prefixed
# what a log line must not carry: C0/C1 controls ("\r", ESC, form feed, NEL...), line and paragraph
# separators, and format characters (bidirectional overrides), all of which can start a new line or
# move the cursor on a terminal, a pager or a log viewer, and so forge another service's "[name] " prefix
_ESCAPED_CATEGORIES = frozenset(("Cc", "Cf", "Zl", "Zp", "Cs"))


def escape_line(line: str) -> str:
    """``line`` with every control, format or line-separator character written as ``\\xNN`` /
    ``\\uNNNN`` (a tab is kept): printed after a prefix it stays one line that only looks like itself."""
    if line.isprintable():
        return line
    out = []
    for ch in line:
        if ch != "\t" and unicodedata.category(ch) in _ESCAPED_CATEGORIES:
            code = ord(ch)
            out.append(
                f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"
            )
        else:
            out.append(ch)
    return "".join(out)


@dataclass
class _Child:
    name: str
    argv: list[str]
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    failures: int = 0
    next_start: float = 0.0
    reader: threading.Thread | None = None
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=_TAIL_LINES))
    failed: bool = False


class Launcher:
    """Runs the services of a deploy file. ``start()``, then ``supervise()`` until ``stop()``.

    The constructor checks every service it will start (:meth:`check_settings`) and raises
    :class:`ConfigError` before anything runs; ``validate=False`` skips that (only to list the services).
    """

    def __init__(
        self,
        deploy_path: str | Path,
        *,
        router_listen: list[str] | None = None,
        extra_args: dict[str, list[str]] | None = None,
        only: list[str] | None = None,
        out: IO[str] | None = None,
        host_router: bool = True,
        on_line: Callable[[str, str], None] | None = None,
        dive_id: str | None = None,
        validate: bool = True,
    ) -> None:
        self.path = Path(deploy_path)
        # one dive per launcher: every child, and every restart of it, gets the same id
        try:
            self.dive_id = check_dive_id(dive_id or os.environ.get(DIVE_ENV) or new_dive_id())
        except ValueError as exc:
            raise ConfigError(f"{DIVE_ENV}: {exc}") from None
        self.spec = load_deploy(self.path)
        router = self.spec.zenoh.router
        if router_listen:
            router = router.model_copy(update={"listen": router_listen})
        self.router_settings = router
        self.host_router = host_router
        self.out = out or sys.stdout
        self.on_line = on_line
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._router = None
        self.missing: list[str] = []
        # services that exited with the configuration-error code: name -> why (never restarted)
        self.failed: dict[str, str] = {}
        self.children: dict[str, _Child] = {}
        connect = self.spec.zenoh.services.get("connect") or router.listen
        for name, entry in self.spec.services.items():
            if only is not None and name not in only:
                continue
            if not entry.enabled:
                continue
            if not service_available(name):
                self.missing.append(name)
                continue
            argv = [
                sys.executable,
                "-m",
                f"services.{name}",
                "--deploy",
                str(self.path),
                "--mode",
                self.spec.zenoh.services.get("mode", "client"),
            ]
            for ep in connect:
                argv += ["--connect", ep]
            argv += entry.args + (extra_args or {}).get(name, [])
            self.children[name] = _Child(name, argv)
        if validate:
            self.check_settings()

    def check_settings(self) -> None:
        """Load every service's settings as its process will (its class, its command line, this deploy
        file); raise one :class:`ConfigError` naming every service that would fail, with file, field and
        value. Starts nothing."""
        bad: list[str] = []
        for name, child in self.children.items():
            try:
                cls = settings_class(name)
            except Exception as exc:  # the child could not import it either
                bad.append(f"{name}: cannot import its settings {SETTINGS_OF[name]}: {exc}")
                continue
            try:
                parse_settings(name, cls, child.argv[3:])  # what follows `python -m services.<name>`
            except ConfigError as exc:
                bad.append(f"{name}: {exc}")
        if bad:
            raise ConfigError(
                f"{self.path}: {len(bad)} of {len(self.children)} service(s) have bad settings; "
                "nothing was started:\n" + "\n".join(bad)
            )

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self.start_router()
        self.start_services()

    def start_router(self) -> None:
        """Host the router (if configured to); clients may connect before any service starts."""
        if self.host_router and self._router is None:
            settings = self.router_settings
            if ROUTER_SCOUTING_DELAY not in settings.extra:
                settings = settings.model_copy(update={"extra": {**settings.extra, ROUTER_SCOUTING_DELAY: 0}})
            self._router = open_session(settings)
            self._emit("launcher", f"router up on {', '.join(self.router_settings.listen)}")

    def start_services(self) -> None:
        self._emit("launcher", f"dive {self.dive_id}")
        for name in self.missing:
            self._emit("launcher", f"{name}: enabled but not implemented in this version; skipped")
        for child in self.children.values():
            self._spawn(child)

    def _spawn(self, child: _Child) -> None:
        env = dict(
            os.environ, PYTHONUNBUFFERED="1", FLSIGHT_RESTARTS=str(child.restarts), **{DIVE_ENV: self.dive_id}
        )
        child.proc = subprocess.Popen(
            child.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            bufsize=-1,  # buffered bytes: readline() returns each line as it completes
        )
        child.started_at = time.monotonic()
        child.tail = deque(maxlen=_TAIL_LINES)
        child.reader = threading.Thread(target=self._pump, args=(child, child.proc), daemon=True)
        child.reader.start()
        self._emit("launcher", f"started {child.name} (pid {child.proc.pid}, restarts {child.restarts})")

    def _pump(self, child: _Child, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        tail = child.tail
        # bytes, split on b"\n" only (a text stream would also split on "\r"), each piece at most
        # _LINE_MAX bytes, control characters escaped: the child's line is one line with its prefix
        while raw := proc.stdout.readline(_LINE_MAX):
            line = escape_line(raw.removesuffix(b"\n").decode("utf-8", "backslashreplace"))
            tail.append(line)
            self._emit(child.name, line)

    def _emit(self, name: str, line: str) -> None:
        if self.on_line is not None:
            self.on_line(name, line)
            return
        with self._lock:
            self.out.write(f"[{name}] {line}\n")
            self.out.flush()

    def poll(self) -> None:
        """Restart children that died (with back-off). Call periodically."""
        first, longest = self.spec.restart_backoff_s
        now = time.monotonic()
        for child in self.children.values():
            if child.failed:
                continue
            proc = child.proc
            if proc is None:
                if now >= child.next_start and not self._stop.is_set():
                    child.restarts += 1
                    self._spawn(child)
                continue
            code = proc.poll()
            if code is None:
                if child.failures and now - child.started_at > self.spec.stable_after_s:
                    child.failures = 0
                continue
            child.proc = None
            if self._stop.is_set():
                continue
            if code == CONFIG_ERROR_EXIT:
                self._fail(child, proc)
                continue
            delay = min(first * (2**child.failures), longest)
            child.failures += 1
            child.next_start = now + delay
            self._emit("launcher", f"{child.name} exited with {code}; restarting in {delay:.2f} s")

    def _fail(self, child: _Child, proc: subprocess.Popen) -> None:
        """``child`` exited with the configuration-error code: the same settings would fail again."""
        if child.reader is not None:
            child.reader.join(timeout=5.0)  # its last lines, read to the end of its output
        lines = [ln for ln in child.tail if ln.strip()]
        reason = "\n".join(lines) or f"exited with {CONFIG_ERROR_EXIT} (no output)"
        child.failed = True
        self.failed[child.name] = reason
        self._emit(
            "launcher",
            f"{child.name} exited with {CONFIG_ERROR_EXIT} (configuration error; pid {proc.pid}); "
            f"not restarting it, the others keep running. It said:",
        )
        for line in lines:
            self._emit("launcher", f"  {line}")

    def supervise(self, period_s: float = 0.05) -> None:
        """Block, restarting children, until :meth:`stop` (or SIGINT/SIGTERM in the main thread)."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, lambda *_: self._stop.set())
            signal.signal(signal.SIGTERM, lambda *_: self._stop.set())
        while not self._stop.is_set():
            self.poll()
            self._stop.wait(period_s)
        self.shutdown()

    def stop(self) -> None:
        self._stop.set()

    def shutdown(self, grace_s: float = 5.0) -> None:
        self._stop.set()
        for child in self.children.values():
            if child.proc is not None and child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in self.children.values():
            if child.proc is None:
                continue
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._emit("launcher", f"{child.name} did not stop in {grace_s} s; killing")
                child.proc.kill()
                child.proc.wait()
            if child.reader is not None:
                child.reader.join(timeout=1.0)
        if self._router is not None:
            self._router.close()
            self._router = None
        self._emit("launcher", "all stopped")

    def pid_of(self, name: str) -> int | None:
        child = self.children.get(name)
        return child.proc.pid if child and child.proc else None
