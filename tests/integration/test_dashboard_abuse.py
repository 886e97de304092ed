"""The dashboard under attack (security issue, items 3 and 4), against the monitor as its own process.

The old hand-written ``http.server`` handler had no login (a POST with no Origin header from any local
process acknowledged a trigger), took ``Content-Length: -1`` as "read to the end" (300 MB grew it from
114 to 424 MB), started a thread per connection with no read timeout (800 half-sent POSTs: 822
threads), dropped the connection on deeply nested JSON (RecursionError, no reply), and made a vehicle of
every id a POST named (200 POSTs: 199 fake vehicles, each polled over the link every second).

Now (services/topside/web.py, uvicorn + Starlette): commands need a session from the login step (401
without, 403 without its CSRF token), bodies are capped (413; a malformed length 400), request heads
and bodies time out, work runs on a bounded pool, JSON is depth-checked (400 with a reply), and a
command for a vehicle not heard on the bus is 404. A non-loopback ``web_host`` is refused unless TLS and
a secret file are set. Attack traffic goes to 127.0.0.1 only; every loop is bounded in count, each wait
bounded against a hang; measured numbers are printed, the bounds asserted generously.
"""

from __future__ import annotations

import json
import select
import socket
import ssl
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from schemas.codec import encode, encoding_of
from schemas.trigger import InspectionTrigger
from tests.integration.conftest import free_port, spawn, wait_until
from tests.integration.monitor_rig import WebSession, login, post_json, start_monitor

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

WORKERS = 4  # DashboardSettings.web_workers, the default
MB = 1024 * 1024


def _proc_status(pid: int) -> dict[str, int]:
    out = {}
    for line in open(f"/proc/{pid}/status"):
        key, _, value = line.partition(":")
        if key in ("VmRSS", "Threads"):
            out[key] = int(value.split()[0])
    return out


def _announce_vehicle(bus) -> None:
    """One trigger of auv1 on the bus: the monitor has then heard auv1 (and lists trg-0001)."""
    trig = InspectionTrigger.build(
        time.time_ns(),
        1,
        "detection_trigger",
        trigger_id="trg-0001",
        object_id="trg-obj-0001",
        position_ned_m=np.array([10.0, 2.0, 20.0]),
        position_sigma_m=0.2,
        footprint_m=np.array([0.7, 0.5]),
        height_m=0.3,
        height_sigma_m=0.05,
        support_scanlines=3,
    )
    bus.put(bus.keys.trigger_event, encode(trig), encoding=encoding_of(InspectionTrigger))


def _raw(port: int, head: bytes, body=(), read_s: float = 15.0) -> tuple[bytes, int]:
    """Send ``head`` then the chunks of ``body`` on one connection, stopping as soon as the server answers
    or closes; returns (the start of the answer, body bytes sent)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=read_s)
    sent = 0
    answer = b""
    try:
        s.sendall(head)
        for chunk in body:
            if select.select([s], [], [], 0)[0]:  # the server answered (or closed): stop sending
                break
            try:
                s.sendall(chunk)
            except OSError:
                break
            sent += len(chunk)
        try:
            while len(answer) < 4096:
                got = s.recv(4096)
                if not got:
                    break
                answer += got
                if b"\r\n\r\n" in answer and (b"}" in answer or b"Content-Length: 0" in answer):
                    break
        except OSError:
            pass
    finally:
        s.close()
    return answer, sent


def _status(answer: bytes) -> int | None:
    parts = answer.split(b" ", 2)
    return int(parts[1]) if len(parts) >= 2 and answer.startswith(b"HTTP/") else None


def _chunks(total: int, size: int = MB):
    block = b"x" * size
    for _ in range(total // size):
        yield block


def test_commands_need_the_login_step(bus, tmp_path):
    mon = start_monitor([bus.endpoint], tmp_path / "monitor.log", "role:operator")
    try:
        _announce_vehicle(bus)
        wait_until(
            lambda: mon.vehicle("auv1") and mon.vehicle("auv1")["triggers"], 30, "auv1's trigger listed"
        )
        ack = {"vehicle_id": "auv1", "action": "acknowledge", "trigger_id": "trg-0001"}
        # a local script: no Origin header, no session
        status, body = post_json(mon.url + "api/command", ack, session=None)
        print(f"command with no session: {status} {body}")
        assert status == 401, body
        status, body = post_json(mon.url + "api/command", ack, session=WebSession("made-up", "made-up"))
        assert status == 401, body
        good = mon.session()
        status, body = post_json(mon.url + "api/command", ack, session=WebSession(good.cookie, "wrong"))
        assert status == 403 and "csrf" in body["error"].lower(), body
        assert mon.state()["monitor"]["commands_sent"] == 0
        status, body = post_json(mon.url + "api/command", ack, session=good)
        assert status == 200 and body["sent"] == "acknowledge", body
        assert mon.state()["monitor"]["commands_sent"] == 1
        # a wrong secret is refused, and guessing is slowed: 5 tries at once, then 429
        codes = []
        for _ in range(8):
            try:
                login(mon.url, "not-the-secret-0123456789")
                codes.append(200)
            except urllib.error.HTTPError as exc:
                codes.append(exc.code)
        print(f"8 wrong logins: {codes}")
        assert 200 not in codes and codes.count(401) <= 6 and 429 in codes
    finally:
        mon.stop()


def test_a_per_start_token_is_logged_as_the_login_address(bus, tmp_path):
    log = tmp_path / "monitor.log"
    mon = start_monitor([bus.endpoint], log, "web_secret_file:null")
    try:

        def logged():
            return next((x for x in log.read_text().splitlines() if "login#token=" in x), None)

        line = wait_until(logged, 15, "the login address in the log")
        token = line.rsplit("login#token=", 1)[1].strip()
        assert token != mon.secret and len(token) >= 24
        with pytest.raises(urllib.error.HTTPError) as err:
            login(mon.url, mon.secret)  # the rig's file was not read: null wins
        assert err.value.code == 401
        assert isinstance(login(mon.url, token), WebSession)
    finally:
        mon.stop()


def _web_certificate(tmp_path):
    """A CA and a server certificate for 127.0.0.1, issued by the project's own ``flsight certs`` code."""
    from services.common.certs import create_ca, issue_certificate

    ca = create_ca(tmp_path / "pki", "flsight-dashboard-test CA")
    web = issue_certificate(
        ca, tmp_path / "pki", "web", "flsight-dashboard-test", ["127.0.0.1"], server=True, client=False
    )
    return ca.cert, web.cert, web.key


def test_beyond_loopback_only_with_tls_and_a_login(bus, tmp_path):
    # refused at start, naming what is missing (exit 2: a configuration error, never restarted)
    log = tmp_path / "refused.log"
    args = [sys.executable, "-m", "services.topside", "--mode", "client", "--connect", bus.endpoint]
    proc = spawn([*args, "--cfg", "web_host:0.0.0.0", "--cfg", f"web_port:{free_port()}"], log)
    assert proc.wait(timeout=60) == 2
    assert "web_tls_cert" in log.read_text() and "0.0.0.0" in log.read_text(), log.read_text()

    ca_cert, cert, key = _web_certificate(tmp_path)
    port = free_port()
    cfg = ("web_host:0.0.0.0", f"web_tls_cert:{cert}", f"web_tls_key:{key}")
    secret_file = tmp_path / "secret"
    secret_file.write_text("a-long-enough-dashboard-secret\n")
    proc = spawn([*args, *(x for c in cfg for x in ("--cfg", c)), "--cfg", f"web_port:{port}",
                  "--cfg", f"web_secret_file:{secret_file}"], tmp_path / "tls.log")  # fmt: skip
    try:
        ctx = ssl.create_default_context(cafile=str(ca_cert))
        url = f"https://127.0.0.1:{port}/"

        def answers():
            assert proc.poll() is None, (tmp_path / "tls.log").read_text()
            try:
                urllib.request.urlopen(url + "api/state", context=ctx, timeout=2)
            except urllib.error.HTTPError as exc:
                return exc.code
            except OSError:
                return None
            return 200

        code = wait_until(answers, 30, "the HTTPS dashboard")
        assert code == 401  # off loopback the state needs the login too
        req = urllib.request.Request(url + "api/login", data=b'{"secret": "a-long-enough-dashboard-secret"}',
                                     headers={"Content-Type": "application/json"}, method="POST")  # fmt: skip
        with urllib.request.urlopen(req, context=ctx, timeout=5) as r:
            cookie = r.headers["Set-Cookie"]
        print(f"HTTPS login cookie: {cookie.split('=', 1)[0]}=...; {cookie.split(';', 1)[1].strip()}")
        assert "Secure" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
        # plain HTTP on the same port gets no dashboard
        with pytest.raises(OSError):
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=5).read()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.slow  # 17 s: in the slow suite, so make test stays under 10 minutes on 2 cores
def test_abuse_is_bounded(bus, tmp_path):
    mon = start_monitor([bus.endpoint], tmp_path / "monitor.log", "role:operator")
    pid, port = mon.proc.pid, int(mon.url.rsplit(":", 1)[1].strip("/"))
    try:
        _announce_vehicle(bus)
        wait_until(lambda: mon.vehicle("auv1"), 30, "auv1 heard")
        session = mon.session()
        auth = "".join(f"{k}: {v}\r\n" for k, v in session.headers().items()).encode()
        before = _proc_status(pid)
        print(f"monitor before: {before['VmRSS'] / 1024:.0f} MB, {before['Threads']} threads")

        def post_head(extra: bytes) -> bytes:
            return (
                b"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                + auth + extra + b"\r\n"
            )  # fmt: skip

        # Content-Length: -1, then 300 MB; a huge declared length; 300 MB chunked
        for what, extra in (
            ("Content-Length: -1", b"Content-Length: -1\r\n"),
            ("Content-Length: 300 MB", b"Content-Length: 314572800\r\n"),
            ("chunked 300 MB", b"Transfer-Encoding: chunked\r\n"),
        ):
            body = _chunks(300 * MB)
            if "chunked" in what:
                body = (b"%x\r\n" % len(c) + c + b"\r\n" for c in _chunks(300 * MB))
            answer, sent = _raw(port, post_head(extra), body)
            rss = _proc_status(pid)["VmRSS"]
            print(
                f"{what}: answered {_status(answer)} after {sent / MB:.1f} MB sent; RSS {rss / 1024:.0f} MB"
            )
            assert _status(answer) in (400, 413), answer[:200]
            assert (rss - before["VmRSS"]) / 1024 <= 50
            assert mon.proc.poll() is None

        # deeply nested JSON: a reply, 400, naming the limit
        deep = b"[" * 5000 + b"]" * 5000
        answer, _ = _raw(port, post_head(b"Content-Length: %d\r\n" % len(deep)), [deep])
        status_line, reply = answer.split(b"\r\n", 1)[0], answer.rsplit(b"\r\n", 1)[-1][:80]
        print(f"nested 5000 deep: {status_line!r} {reply!r}")
        assert _status(answer) == 400 and b"nested deeper" in answer

        # 200 commands naming made-up vehicles: refused, and none becomes a vehicle
        codes = set()
        for i in range(200):
            veto = {"vehicle_id": f"fake{i}", "action": "veto", "trigger_id": "trg-0001"}
            status, _ = post_json(mon.url + "api/command", veto)
            codes.add(status)
        vehicles = sorted(mon.state()["vehicles"])
        print(f"200 commands for made-up vehicles: answered {codes}; vehicles shown {vehicles}")
        assert codes == {404} and vehicles == ["auv1"]

        # 800 half-sent POSTs: 400 stop inside the head, 400 inside the body
        socks = []
        t0 = time.monotonic()
        for i in range(800):
            s = socket.create_connection(("127.0.0.1", port), timeout=30)
            if i % 2:
                s.sendall(post_head(b"Content-Length: 100\r\n") + b'{"vehicle_id": ')
            else:
                s.sendall(b"POST /api/command HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Le")
            socks.append(s)
        during = _proc_status(pid)
        print(f"800 half-sent POSTs open: {during['Threads']} threads (before {before['Threads']}), "
              f"RSS {during['VmRSS'] / 1024:.0f} MB")  # fmt: skip
        assert during["Threads"] <= before["Threads"] + WORKERS + 2
        assert (during["VmRSS"] - before["VmRSS"]) / 1024 <= 50
        # the server closes every one of them (head and body timeouts: 10 s), each waited on
        closed = 0
        for s in socks:
            try:
                while s.recv(4096):
                    pass
            except OSError:
                pass
            closed += 1
            s.close()
        all_closed = time.monotonic() - t0
        print(f"all 800 closed by the server {all_closed:.1f} s after the first was opened")
        assert closed == 800 and all_closed <= 120
        assert mon.state()["vehicles"]["auv1"] is not None and mon.proc.poll() is None
        after = _proc_status(pid)
        print(f"monitor after: {after['VmRSS'] / 1024:.0f} MB, {after['Threads']} threads")
        assert after["Threads"] <= before["Threads"] + WORKERS + 2
        assert json.loads(json.dumps(mon.state()))["monitor"]["commands_sent"] == 0
    finally:
        mon.stop()
