"""What the dashboard tests share: a simulated vehicle of real service processes, the monitor as its own
process, and a real headless Chromium driven by Playwright.

The browser is Debian's ``/usr/bin/chromium`` (``.ci/run`` installs it); Playwright never downloads one.
Where it or Playwright is missing the browser tests skip and say why, unless ``FLSIGHT_REQUIRE_BROWSER=1``
(set by ``.ci/run``), where they fail instead: CI must not pass by skipping them.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from http.cookies import SimpleCookie
from pathlib import Path

import pytest

from services.topside.web import SESSION_COOKIE
from tests.integration.conftest import REPO, ServiceProcess, free_port, spawn, wait_until

CHROMIUM = os.environ.get("FLSIGHT_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = REPO / "out" / "test-artifacts"
# the flags a root, offline machine needs (no sandbox as root; no calls home that the network refuses)
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VEHICLE_SERVICES = ("navigation", "obstacle_tracker", "seafloor_mapper", "detection_trigger")


def need_browser():
    """The Playwright module, or skip (fail under FLSIGHT_REQUIRE_BROWSER=1) saying what is missing."""
    missing = None
    try:
        from playwright import sync_api
    except ImportError:
        missing, sync_api = "the playwright package is not installed (pip install -e '.[test]')", None
    if missing is None and not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        missing = f"no Chromium at {CHROMIUM} (apt-get install chromium, or set FLSIGHT_CHROMIUM)"
    if missing:
        if os.environ.get("FLSIGHT_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser test cannot run: {missing}")
        pytest.skip(missing)
    return sync_api


@contextmanager
def browser_page() -> Iterator[object]:
    sync_api = need_browser()
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 1300})
            yield page
        finally:
            browser.close()


def get_json(url: str, timeout: float = 2.0) -> dict:
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return json.loads(r.read())


@dataclass(frozen=True)
class WebSession:
    """A logged-in dashboard session: its cookie and CSRF token (what the page's login step gets)."""

    cookie: str
    csrf: str

    def headers(self) -> dict[str, str]:
        return {"Cookie": f"{SESSION_COOKIE}={self.cookie}", "X-Flsight-Csrf": self.csrf}


_MONITORS: dict[str, MonitorProcess] = {}  # url -> the monitor started there (post_json logs in to it)
_AUTO = object()


def post_json(
    url: str, body: dict, timeout: float = 2.0, session: WebSession | None | object = _AUTO
) -> tuple[int, dict]:
    """POST ``body`` as JSON; by default with the session of the monitor at ``url`` (logged in once, as
    its page does), or with ``session``, or none (``session=None``: what a stray script sends)."""
    headers = {"Content-Type": "application/json"}
    if session is _AUTO:
        mon = next((m for base, m in _MONITORS.items() if url.startswith(base)), None)
        session = mon.session() if mon is not None else None
    if isinstance(session, WebSession):
        headers.update(session.headers())
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def login(url: str, secret: str, timeout: float = 5.0) -> WebSession:
    """``POST /api/login`` as the login page does; the session cookie and CSRF token it gives."""
    req = urllib.request.Request(
        url + "api/login",
        data=json.dumps({"secret": secret}).encode(),
        headers={"Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(req, timeout=timeout) as r:
        csrf = json.loads(r.read())["csrf"]
        cookie = SimpleCookie(r.headers["Set-Cookie"])[SESSION_COOKIE].value
    return WebSession(cookie, csrf)


class MonitorProcess(ServiceProcess):
    url: str
    secret: str  # the dashboard's login secret (its web_secret_file)
    _session: WebSession | None = None

    def state(self) -> dict:
        return get_json(self.url + "api/state")

    def vehicle(self, vid: str = "auv1") -> dict | None:
        return self.state()["vehicles"].get(vid)

    def session(self) -> WebSession:
        if self._session is None:
            self._session = login(self.url, self.secret)
        return self._session

    def login_url(self) -> str:
        """The page's login step in one address (the token in the fragment, never sent to a server)."""
        return f"{self.url}login#token={self.secret}"


def start_monitor(
    endpoints: list[str], log: Path, *cfg: str, deploy: Path | None = None, command: list[str] | None = None
) -> MonitorProcess:
    """``python -m services.topside`` dialling ``endpoints`` (``command``: what follows ``python -m`` in its
    place, e.g. ``["services.cli", "monitor", "--foxglove", "PORT"]``); returns once its web page answers."""
    port = free_port()
    secret_file = log.parent / f"dashboard-{port}.secret"
    secret = secrets.token_urlsafe(24)
    secret_file.write_text(secret + "\n")
    secret_file.chmod(0o600)
    args = [sys.executable, "-m", *(command or ["services.topside"])]
    if deploy is not None:
        args += ["--deploy", str(deploy)]
    else:
        args += ["--mode", "client"]
    for ep in endpoints:
        args += ["--connect", ep]
    args += ["--cfg", f"web_port:{port}", "--cfg", "refresh_s:0.2", "--cfg", "poll_period_s:0.3"]
    args += ["--cfg", f"web_secret_file:{secret_file}"]
    for item in cfg:
        args += ["--cfg", item]
    mp = MonitorProcess("topside", spawn(args, log), log)
    mp.url = f"http://127.0.0.1:{port}/"
    mp.secret = secret

    def answers() -> bool:
        if mp.proc.poll() is not None:
            raise AssertionError(f"the monitor exited with {mp.proc.returncode}:\n{mp.output()}")
        try:
            mp.state()
            return True
        except OSError:
            return False

    wait_until(answers, 30, "the monitor's web page", period=0.1)
    _MONITORS[mp.url] = mp
    return mp


def start_vehicle(start_service, tmp_path: Path, scenario: str = "reef-field", speed: float = 2.0) -> dict:
    """Every vehicle service as its own process on the test's router; the bridge last, in real time."""
    procs = {name: start_service(name, *_own_cfg(name, tmp_path)) for name in VEHICLE_SERVICES}
    procs["sensor_bridge"] = start_service(
        "sensor_bridge", "source:sim", f"scenario:{scenario}", "rate:realtime", f"speed:{speed}"
    )
    return procs


def _own_cfg(name: str, tmp_path: Path) -> list[str]:
    if name == "seafloor_mapper":
        return [f"db_path:{tmp_path / 'map.sqlite'}"]
    if name == "detection_trigger":
        return [f"db_path:{tmp_path / 'triggers.sqlite'}", "scenario.operators:[operator]"]
    return []


def screenshot(page, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}-{time.strftime('%Y%m%dT%H%M%S')}.png"
    page.screenshot(path=str(path), full_page=True)
    return path
