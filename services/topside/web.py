"""The dashboard's web side: a Starlette app served by uvicorn in a thread of the monitor.

It serves the page (``static/index.html``), its login page (``static/login.html``) and the API the page
uses: ``GET /api/state``, ``GET /api/frame/<vehicle>.jpg``, ``GET /api/map/<vehicle>.png``,
``POST /api/command`` and ``POST /api/login`` / ``/api/logout``. It replaced a hand-written
``http.server`` handler (security issue, items 3 and 4): a maintained ASGI server parses HTTP, and this
module only adds the limits and the login.

**Login.** Every command needs a session: ``POST /api/login`` with the dashboard's secret (the content
of ``web_secret_file``, or a random token made at each start and logged as a login address
``http://host:port/login#token=...``; the fragment never reaches a server log) sets an ``HttpOnly``,
``SameSite=Strict`` session cookie (``Secure`` over TLS) and returns a CSRF token the page sends back in
``X-Flsight-Csrf`` with each command. A command without a valid session gets 401, with a wrong CSRF
token 403; login attempts are rate-limited (429). Reads (state, pictures) need the login too with
``web_login_reads`` (forced when the dashboard listens beyond loopback). The monitor refuses to start
on a non-loopback ``web_host`` unless TLS (``web_tls_cert``, ``web_tls_key``) and ``web_secret_file``
are set: a per-start token would be a password sent in clear.

**Limits.** A request head larger than 16 KiB is refused by uvicorn (h11); a head not complete within
``web_header_timeout_s`` closes the connection (slow-loris); a body over ``web_max_body_bytes`` gets 413
(from its Content-Length before anything is read, or as it streams), one not complete within
``web_body_timeout_s`` 408; a malformed Content-Length (``-1``) 400 (h11). JSON nested deeper than
``web_json_depth`` gets 400 with a reply (checked before parsing, so the parser never recurses). Work
(state, pictures, commands) runs on ``web_workers`` threads at most; past ``web_max_connections`` open
connections uvicorn answers 503. Commands only name vehicles the monitor has heard on the bus (one it is
configured to watch but has not heard is unknown): any other gets 404 and never becomes a vehicle on the
page (the vehicle's trigger service judges the trigger id).

The Host check (against DNS rebinding) and the Origin check (a command only from this dashboard's own
page) are kept from the old handler.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import logging
import secrets
import socket
import threading
import time
from collections import OrderedDict
from importlib import resources
from pathlib import Path
from typing import Any

import anyio.to_thread
import h11
import uvicorn
from anyio import CapacityLimiter
from pydantic import BaseModel, Field, model_validator
from starlette.applications import Starlette
from starlette.requests import ClientDisconnect, Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route
from uvicorn.protocols.http.h11_impl import H11Protocol

from schemas.errors import ConfigError
from schemas.keys import check_id

from ..common.service import TokenBucket

__all__ = ["DashboardSettings", "Dashboard", "json_depth", "is_loopback_host"]

log = logging.getLogger("flsight.topside.web")

SESSION_COOKIE = "flsight_session"
CSRF_HEADER = "x-flsight-csrf"
ACTIONS = ("acknowledge", "veto", "abort", "reset_navigation")
VEHICLE_ACTIONS = ("abort", "reset_navigation")  # name no trigger
_HEAD_MAX = 16 * 1024  # bytes of a request's line and headers (h11's limit)
_SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": "default-src 'self'; script-src 'self' 'unsafe-inline'; "
    "style-src 'self' 'unsafe-inline'; img-src 'self'; frame-ancestors 'none'; form-action 'self'",
}


class DashboardSettings(BaseModel):
    """The dashboard's login and limits (part of :class:`~services.topside.monitor.MonitorSettings`)."""

    web_secret_file: str | None = Field(
        None,
        description="File holding the dashboard's secret (at least 16 characters; keep it mode 0600): the "
        "login asks for it. None: a random token made at each start, logged as a login address.",
    )
    web_tls_cert: str | None = Field(None, description="PEM certificate (chain) of the dashboard (HTTPS).")
    web_tls_key: str | None = Field(None, description="PEM private key of web_tls_cert.")
    web_login_reads: bool = Field(
        False,
        description="Also the state and pictures need a login (always, off loopback). Commands always do.",
    )
    web_session_s: float = Field(12 * 3600, gt=0, description="A login lasts this long (s).")
    web_max_body_bytes: int = Field(
        16 * 1024, ge=256, le=1 << 20, description="Largest request body (bytes)."
    )
    web_json_depth: int = Field(16, ge=2, le=64, description="Deepest JSON nesting a request may have.")
    web_header_timeout_s: float = Field(
        10.0, gt=0, le=300, description="A request's line and headers must arrive within this (s)."
    )
    web_body_timeout_s: float = Field(
        10.0, gt=0, le=300, description="A request's body must arrive within this (s)."
    )
    web_workers: int = Field(4, ge=1, le=64, description="Threads that build the state and pictures.")
    web_max_connections: int = Field(
        64, ge=4, le=10_000, description="Open connections at most; past it the dashboard answers 503."
    )

    @model_validator(mode="after")
    def _beyond_loopback_needs_tls_and_login(self) -> DashboardSettings:
        host = str(getattr(self, "web_host", "127.0.0.1"))
        if (self.web_tls_cert is None) != (self.web_tls_key is None):
            raise ValueError("web_tls_cert and web_tls_key go together")
        if not is_loopback_host(host) and (self.web_tls_cert is None or self.web_secret_file is None):
            raise ValueError(
                f"web_host {host!r} is reachable from other machines: set web_tls_cert, web_tls_key and "
                "web_secret_file (HTTPS and a login), or listen on 127.0.0.1 behind a reverse proxy"
            )
        return self


def is_loopback_host(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1); anything else may be reached from outside."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def json_depth(raw: bytes, limit: int) -> int:
    """The nesting depth of JSON text ``raw`` (brackets outside strings), counting stops past ``limit``."""
    depth = deepest = 0
    in_str = esc = False
    for b in raw:
        if in_str:
            if esc:
                esc = False
            elif b == 0x5C:  # backslash
                esc = True
            elif b == 0x22:
                in_str = False
        elif b == 0x22:
            in_str = True
        elif b in (0x5B, 0x7B):  # [ {
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > limit:
                    return deepest
        elif b in (0x5D, 0x7D):
            depth -= 1
    return deepest


class _Refused(Exception):
    def __init__(self, status: int, error: str) -> None:
        super().__init__(error)
        self.status, self.error = status, error


class Sessions:
    """Logged-in browsers: session id -> (CSRF token, expiry). At most ``max_sessions`` (oldest go)."""

    def __init__(self, secret: str, ttl_s: float, max_sessions: int = 32) -> None:
        self._secret = secret.encode()
        self.ttl_s = float(ttl_s)
        self.max_sessions = max_sessions
        self._lock = threading.Lock()
        self._by_id: OrderedDict[str, tuple[str, float]] = OrderedDict()
        self.attempts = TokenBucket(rate=0.5, burst=5)  # login tries: 5 at once, then one per 2 s

    def login(self, given: str) -> tuple[str, str] | None:
        if not hmac.compare_digest(given.encode(), self._secret):
            return None
        sid, csrf = secrets.token_urlsafe(32), secrets.token_urlsafe(32)
        with self._lock:
            self._by_id[sid] = (csrf, time.monotonic() + self.ttl_s)
            while len(self._by_id) > self.max_sessions:
                self._by_id.popitem(last=False)
        return sid, csrf

    def csrf_of(self, sid: str | None) -> str | None:
        if not sid:
            return None
        with self._lock:
            got = self._by_id.get(sid)
            if got is None:
                return None
            if time.monotonic() > got[1]:
                del self._by_id[sid]
                return None
            return got[0]

    def logout(self, sid: str | None) -> None:
        with self._lock:
            self._by_id.pop(sid or "", None)


def _protocol_with_head_timeout(timeout_s: float) -> type[H11Protocol]:
    """uvicorn's h11 protocol that closes a connection whose request head has not arrived within
    ``timeout_s`` of the connection opening or of the previous response (uvicorn itself only times out
    idle keep-alive connections, and a single byte of a new request stops that timer)."""

    class HeadTimedH11(H11Protocol):
        _head_timer: asyncio.TimerHandle | None = None

        def _arm_head_timer(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
            self._head_timer = self.loop.call_later(timeout_s, self._head_timed_out)

        def _head_timed_out(self) -> None:
            self._head_timer = None
            # their_state stays IDLE until h11 has the whole request head
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm_head_timer()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm_head_timer()

        def connection_lost(self, exc: Exception | None) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None
            super().connection_lost(exc)

    return HeadTimedH11


def _static(settings: Any, name: str) -> bytes:
    if settings.web_root:
        return (Path(settings.web_root) / name).read_bytes()
    return resources.files("services.topside").joinpath(f"static/{name}").read_bytes()


class Dashboard:
    """The web server of one :class:`~services.topside.monitor.Monitor` (``start()``, ``url``,
    ``close()``)."""

    def __init__(self, monitor: Any) -> None:
        self.monitor = monitor
        s = self.settings = monitor.settings
        if s.web_secret_file:
            try:
                secret = Path(s.web_secret_file).read_text().strip()
            except OSError as exc:
                raise ConfigError(f"web_secret_file {s.web_secret_file}: cannot read it ({exc})") from None
            if len(secret) < 16:
                raise ConfigError(f"web_secret_file {s.web_secret_file}: the secret must be >= 16 characters")
            self.generated = False
        else:
            secret = secrets.token_urlsafe(24)
            self.generated = True
        self.secret = secret
        self.tls = s.web_tls_cert is not None
        self.reads_need_login = bool(s.web_login_reads) or not is_loopback_host(s.web_host)
        self.sessions = Sessions(secret, s.web_session_s)
        self.limiter = CapacityLimiter(s.web_workers)
        self.allowed_hosts = {
            "localhost",
            "127.0.0.1",
            "::1",
            s.web_host.lower(),
            *(h.lower() for h in s.web_hosts),
        }
        self.app = Starlette(
            routes=[
                Route("/", self.index, methods=["GET"]),
                Route("/index.html", self.index, methods=["GET"]),
                Route("/login", self.login_page, methods=["GET"]),
                Route("/api/state", self.state, methods=["GET"]),
                Route("/api/frame/{name}", self.frame, methods=["GET"]),
                Route("/api/map/{name}", self.map, methods=["GET"]),
                Route("/api/login", self.login, methods=["POST"]),
                Route("/api/logout", self.logout, methods=["POST"]),
                Route("/api/command", self.command, methods=["POST"]),
            ],
            exception_handlers={404: self._not_found, 405: self._not_allowed},
        )
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

    # ------------------------------------------------------------------ lifecycle

    @property
    def url(self) -> str:
        assert self._sock is not None
        host, port = self._sock.getsockname()[:2]
        if ":" in host:
            host = f"[{host}]"
        return f"{'https' if self.tls else 'http'}://{host}:{port}/"

    def login_url(self) -> str:
        return f"{self.url}login#token={self.secret}" if self.generated else f"{self.url}login"

    def start(self) -> None:
        s = self.settings
        info = socket.getaddrinfo(s.web_host, s.web_port, type=socket.SOCK_STREAM)[0]
        sock = socket.socket(info[0], socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(info[4])
        sock.listen(128)
        sock.set_inheritable(True)
        self._sock = sock
        config = uvicorn.Config(
            self.app,
            http=_protocol_with_head_timeout(s.web_header_timeout_s),
            ws="none",
            lifespan="off",
            log_level="warning",
            access_log=False,
            server_header=False,
            date_header=False,
            limit_concurrency=s.web_max_connections,
            timeout_keep_alive=5,
            h11_max_incomplete_event_size=_HEAD_MAX,
            ssl_certfile=s.web_tls_cert,
            ssl_keyfile=s.web_tls_key,
        )
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [sock]}, name="monitor-web", daemon=True
        )
        self._thread.start()
        for _ in range(1000):  # uvicorn starts in milliseconds; 10 s at most
            if self._server.started or not self._thread.is_alive():
                break
            time.sleep(0.01)
        if not self._server.started:
            raise RuntimeError("the dashboard's web server did not start")
        if self.generated:
            log.warning("dashboard login (this run only): %s", self.login_url())
        else:
            log.info("dashboard login with the secret in %s at %s", s.web_secret_file, self.login_url())

    def close(self) -> None:
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self._sock is not None:
            self._sock.close()

    # ------------------------------------------------------------------ helpers

    def _reply(self, status: int, obj: Any, headers: dict[str, str] | None = None) -> JSONResponse:
        return JSONResponse(obj, status_code=status, headers={**_SECURITY_HEADERS, **(headers or {})})

    def _error(self, status: int, error: str) -> JSONResponse:
        return self._reply(status, {"error": error})

    async def _not_found(self, request: Request, exc: Exception) -> Response:
        return self._error(404, f"no such page {request.url.path!r}")

    async def _not_allowed(self, request: Request, exc: Exception) -> Response:
        return self._error(405, f"{request.method} is not taken at {request.url.path!r}")

    def _check_host(self, request: Request) -> None:
        host = (request.headers.get("host") or "").rsplit(":", 1)[0].strip("[]").lower()
        if host not in self.allowed_hosts:
            raise _Refused(403, f"this dashboard does not answer to host {host!r}")

    def _session(self, request: Request) -> tuple[str | None, str | None]:
        sid = request.cookies.get(SESSION_COOKIE)
        return sid, self.sessions.csrf_of(sid)

    def _check_post(self, request: Request) -> None:
        """A JSON body from this dashboard's own origin (a cross-site form cannot send JSON without a CORS
        preflight, which this server never grants), of a declared size within the cap."""
        ctype = (request.headers.get("content-type") or "").split(";", 1)[0].strip().lower()
        if ctype != "application/json":
            raise _Refused(415, "the body must be JSON (Content-Type: application/json)")
        origin, host = request.headers.get("origin"), request.headers.get("host")
        if origin is not None and (host is None or origin not in (f"http://{host}", f"https://{host}")):
            raise _Refused(403, f"commands are taken from this dashboard only, not {origin!r}")
        declared = request.headers.get("content-length")
        if declared is not None and int(declared) > self.settings.web_max_body_bytes:  # h11 checked digits
            raise _Refused(413, f"the body is larger than {self.settings.web_max_body_bytes} bytes")

    async def _json_body(self, request: Request) -> dict[str, Any]:
        cap, limit = self.settings.web_max_body_bytes, self.settings.web_json_depth

        async def read() -> bytes:
            parts, n = [], 0
            async for chunk in request.stream():
                n += len(chunk)
                if n > cap:
                    raise _Refused(413, f"the body is larger than {cap} bytes")
                parts.append(chunk)
            return b"".join(parts)

        try:
            raw = await asyncio.wait_for(read(), self.settings.web_body_timeout_s)
        except TimeoutError:
            raise _Refused(
                408, f"the body did not arrive within {self.settings.web_body_timeout_s:g} s"
            ) from None
        if json_depth(raw, limit) > limit:
            raise _Refused(400, f"the JSON is nested deeper than {limit} levels")
        try:
            body = json.loads(raw or b"{}")
        except (ValueError, RecursionError):
            raise _Refused(400, "the body is not valid JSON") from None
        if not isinstance(body, dict):
            raise _Refused(400, "the body must be a JSON object")
        return body

    async def _work(self, fn, *args):
        """``fn(*args)`` on one of the ``web_workers`` threads."""
        return await anyio.to_thread.run_sync(fn, *args, limiter=self.limiter)

    async def _guarded(self, request: Request, handler, *, read: bool = True) -> Response:
        try:
            self._check_host(request)
            if read and self.reads_need_login and self._session(request)[1] is None:
                raise _Refused(401, "log in first (/login)")
            return await handler(request)
        except _Refused as exc:
            return self._error(exc.status, exc.error)
        except ClientDisconnect:
            return Response(status_code=400)
        except Exception:  # a bad picture must not take the dashboard down; the reply says nothing more
            log.exception("%s %r", request.method, request.url.path)
            return self._error(500, "internal error (the monitor logged it)")

    # ------------------------------------------------------------------ pages and reads

    async def index(self, request: Request) -> Response:
        async def page(_: Request) -> Response:
            body = await self._work(_static, self.settings, "index.html")
            return Response(body, media_type="text/html; charset=utf-8", headers=_SECURITY_HEADERS)

        return await self._guarded(request, page, read=False)  # the page holds no data; the API does

    async def login_page(self, request: Request) -> Response:
        async def page(_: Request) -> Response:
            body = await self._work(_static, self.settings, "login.html")
            return Response(body, media_type="text/html; charset=utf-8", headers=_SECURITY_HEADERS)

        return await self._guarded(request, page, read=False)

    async def state(self, request: Request) -> Response:
        async def handle(_: Request) -> Response:
            snap = await self._work(self.monitor.page_state)
            csrf = self._session(request)[1]
            snap["monitor"]["login"] = {
                "logged_in": csrf is not None,
                "csrf": csrf,
                "reads_need_login": self.reads_need_login,
            }
            return self._reply(200, snap)

        return await self._guarded(request, handle)

    async def frame(self, request: Request) -> Response:
        return await self._guarded(request, lambda r: self._picture(r, ".jpg", "image/jpeg"))

    async def map(self, request: Request) -> Response:
        return await self._guarded(request, lambda r: self._picture(r, ".png", "image/png"))

    async def _picture(self, request: Request, suffix: str, media: str) -> Response:
        name = request.path_params["name"]
        if not name.endswith(suffix):
            raise _Refused(404, f"no such page {request.url.path!r}")
        vid = name[: -len(suffix)]
        what = self.monitor.frame_jpeg if suffix == ".jpg" else self.monitor.map_png
        data = await self._work(what, vid)
        if data is None:
            kind = "frame" if suffix == ".jpg" else "map"
            raise _Refused(404, f"no {kind} from that vehicle yet")
        return Response(data, media_type=media, headers=_SECURITY_HEADERS)

    # ------------------------------------------------------------------ login

    async def login(self, request: Request) -> Response:
        async def handle(_: Request) -> Response:
            self._check_post(request)
            if not self.sessions.attempts.take():
                raise _Refused(429, "too many login attempts; wait a few seconds")
            body = await self._json_body(request)
            given = body.get("secret")
            if not isinstance(given, str) or len(given) > 1024:
                raise _Refused(400, 'the body must be {"secret": "..."}')
            got = self.sessions.login(given)
            if got is None:
                log.warning("failed dashboard login from %s", request.client.host if request.client else "?")
                raise _Refused(401, "wrong secret")
            sid, csrf = got
            resp = self._reply(200, {"logged_in": True, "csrf": csrf})
            resp.set_cookie(
                SESSION_COOKIE,
                sid,
                max_age=int(self.settings.web_session_s),
                path="/",
                secure=self.tls,
                httponly=True,
                samesite="strict",
            )
            return resp

        return await self._guarded(request, handle, read=False)

    async def logout(self, request: Request) -> Response:
        async def handle(_: Request) -> Response:
            self._check_post(request)
            sid, csrf = self._session(request)
            if csrf is not None and hmac.compare_digest(request.headers.get(CSRF_HEADER, ""), csrf):
                self.sessions.logout(sid)
            resp = self._reply(200, {"logged_in": False})
            resp.delete_cookie(SESSION_COOKIE, path="/")
            return resp

        return await self._guarded(request, handle, read=False)

    # ------------------------------------------------------------------ commands

    async def command(self, request: Request) -> Response:
        return await self._guarded(request, self._command, read=False)

    async def _command(self, request: Request) -> Response:
        m = self.monitor
        self._check_post(request)
        _, csrf = self._session(request)
        if csrf is None:
            raise _Refused(401, "log in first (/login): commands need a session")
        if not hmac.compare_digest(request.headers.get(CSRF_HEADER, ""), csrf):
            raise _Refused(403, f"the command lacks this session's {CSRF_HEADER} header")
        body = await self._json_body(request)
        extra = set(body) - {"vehicle_id", "action", "trigger_id"}
        if extra:
            raise _Refused(400, "a command has vehicle_id, action and trigger_id only")
        vid, action, tid = body.get("vehicle_id", ""), body.get("action", ""), body.get("trigger_id")
        if (
            not isinstance(vid, str)
            or not isinstance(action, str)
            or not (tid is None or isinstance(tid, str))
        ):
            raise _Refused(400, "vehicle_id and action are strings, trigger_id a string or null")
        if action not in ACTIONS:
            raise _Refused(400, f"action must be one of {', '.join(ACTIONS)}, not {action[:32]!r}")
        try:
            check_id(vid)
            if tid is not None:
                check_id(tid, "trigger_id")
        except ValueError as exc:
            raise _Refused(400, str(exc)) from None
        if vid == "*" or tid == "*":
            raise _Refused(400, "a command names one vehicle and one trigger, not '*'")
        if tid is None and action not in VEHICLE_ACTIONS:
            raise _Refused(400, f"{action} names a trigger (trigger_id)")
        if m.role != "operator":
            raise _Refused(403, "this monitor watches only (role watcher): commands are not sent")
        if not self._known(vid):
            raise _Refused(404, f"no vehicle {vid!r} has been heard on the bus")
        try:
            cmd = await self._work(m.send_command, vid, action, tid)
        except PermissionError as exc:
            raise _Refused(403, str(exc)) from None
        except ValueError as exc:
            raise _Refused(400, str(exc)) from None
        return self._reply(200, {"sent": cmd.action, "trigger_id": cmd.trigger_id, "seq": cmd.header.seq})

    def _known(self, vid: str) -> bool:
        """Whether the monitor has heard ``vid`` on the bus (data, a query answered, a liveliness token)."""
        state = self.monitor.state
        with state.lock:
            v = state.vehicles.get(vid)
            return v is not None and (
                v.link.last_rx is not None or v.link.last_query_ok is not None or bool(v.services)
            )
