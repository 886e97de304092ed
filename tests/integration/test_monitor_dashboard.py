"""The topside dashboard in a real headless Chromium, against a running simulated vehicle (issue 8).

One vehicle (every service its own process, the bridge playing reef-field in real time) and two monitors:
an operator's and a watcher's. The operator's page shows a sonar frame with the tracker's outputs, the
height map, the trigger list with acknowledge/veto, and every service up; an acknowledgement reaches the
vehicle's trigger service. The watcher's page has no buttons and its command is refused. A SIGKILLed
service shows down (how soon is printed). Screenshots land in ``out/test-artifacts/``.
"""

from __future__ import annotations

import json
import os
import signal
import time
import urllib.error
import urllib.request

import pytest

from tests.integration.conftest import wait_until
from tests.integration.monitor_rig import (
    VEHICLE_SERVICES,
    browser_page,
    need_browser,
    post_json,
    screenshot,
    start_monitor,
    start_vehicle,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]


def wait_status(page, test_id: str, status: str, timeout_ms: int) -> None:
    """Wait for the row ``test_id`` to show ``status`` (queried afresh: the page redraws its tables)."""
    page.wait_for_function(
        "([id, s]) => document.querySelector(`[data-testid='${id}']`)?.dataset.status === s",
        arg=[test_id, status],
        timeout=timeout_ms,
    )


def test_dashboard_shows_the_vehicle_and_takes_an_operators_decision(bus, start_service, tmp_path):
    need_browser()
    procs = start_vehicle(start_service, tmp_path)
    operator = start_monitor([bus.endpoint], tmp_path / "monitor-operator.log", "role:operator")
    watcher = start_monitor([bus.endpoint], tmp_path / "monitor-watcher.log", "role:watcher")
    try:
        with browser_page() as page:
            # the login step: the login page takes the secret (from the address's fragment here) and
            # sends the browser on to the dashboard with a session
            page.goto(operator.login_url())
            page.wait_for_url(operator.url, timeout=15_000)
            page.get_by_test_id("login").filter(has_text="logged in").wait_for(timeout=10_000)
            # a frame from the running vehicle, drawn as a picture the browser decoded
            fan = page.get_by_test_id("fan-auv1")
            # read the size in the same check: the page swaps the picture for a newer frame every refresh
            size = page.wait_for_function(
                "el => el.complete && el.naturalWidth > 0 ? [el.naturalWidth, el.naturalHeight] : null",
                arg=fan.element_handle(),
                timeout=30_000,
            ).json_value()
            assert abs(max(size) - 640) <= 1, size  # the longer side is fan_px (the fan rounds up a row)
            assert "ping" in page.get_by_test_id("fan-caption-auv1").inner_text()

            # every vehicle service listed up, from its liveliness token
            for name in (*VEHICLE_SERVICES, "sensor_bridge"):
                wait_status(page, f"service-auv1-{name}", "up", 10_000)

            # the first trigger of reef-field, listed with its buttons; the map picture is there too
            first = page.locator("[data-testid^='trigger-auv1-']").first
            first.wait_for(timeout=60_000)
            trigger_id = first.get_attribute("data-testid").removeprefix("trigger-auv1-")
            map_img = page.get_by_test_id("map-auv1")
            page.wait_for_function(
                "el => el.complete && el.naturalWidth > 0", arg=map_img.element_handle(), timeout=15_000
            )
            # the screenshot shows a frame that has the tracker's overlays, loaded
            wait_until(lambda: operator.vehicle()["frames"]["seq"] is not None, 5, "a frame to show")
            page.wait_for_function(
                "el => el.complete && el.naturalWidth > 0", arg=fan.element_handle(), timeout=5_000
            )
            shot = screenshot(page, "dashboard-operator")
            assert shot.stat().st_size > 50_000

            page.get_by_test_id(f"ack-auv1-{trigger_id}").click()
            wait_until(
                lambda: "acknowledge" in page.get_by_test_id(f"trigger-auv1-{trigger_id}").inner_text(),
                5,
                "the decision shown in the trigger's row",
            )
            cmd_key = bus.keys.cmd_operator
            wait_until(
                lambda: (h := bus.latest_health("detection_trigger")) and h.messages_in.get(cmd_key, 0) >= 1,
                5,
                "the trigger service receiving the acknowledgement",
            )
            assert bus.latest_health("detection_trigger").rejected_total == 0
            # and the vehicle says so: the trigger's status comes back acknowledged, by this operator
            wait_until(
                lambda: (
                    "acknowledged by operator"
                    in page.get_by_test_id(f"trigger-status-auv1-{trigger_id}").inner_text()
                ),
                5,
                "the vehicle's status of the acknowledged trigger",
            )

            # the operator's navigation reset (after a restart without state), confirmed in a dialog: it
            # reaches navigation, signed by the identity navigation admits (with valid navigation it
            # changes nothing, as the dialog says)
            cmds = bus.latest_health("navigation").messages_in.get(cmd_key, 0)
            page.once("dialog", lambda d: d.accept() if "navigation" in d.message else d.dismiss())
            page.get_by_test_id("reset-nav-auv1").click()
            wait_until(
                lambda: (h := bus.latest_health("navigation")) and h.messages_in.get(cmd_key, 0) > cmds,
                5,
                "navigation receiving the operator's reset",
            )
            assert "operator_identity" not in bus.latest_health("navigation").rejected

            # a watcher sees the same trigger but has no buttons, and its command is refused
            page.goto(watcher.url)
            page.get_by_test_id(f"trigger-auv1-{trigger_id}").wait_for(timeout=15_000)
            assert page.get_by_test_id("role").inner_text().startswith("watcher")
            buttons = "[data-testid^='ack-'], [data-testid^='veto-'], [data-testid^='reset-nav-']"
            assert page.locator(buttons).count() == 0
            veto = {"vehicle_id": "auv1", "action": "veto", "trigger_id": trigger_id}
            status, body = post_json(watcher.url + "api/command", veto)  # logged in, as its page would be
            assert status == 403 and "watch" in body["error"]
            # and a script with no session is refused by either monitor before anything is read
            for mon in (watcher, operator):
                status, body = post_json(mon.url + "api/command", veto, session=None)
                assert status == 401 and "log in" in body["error"], body
            screenshot(page, "dashboard-watcher")

            # a killed service shows down (its token dies with its session): waited on, the time printed;
            # the 30 s bound only guards a hang
            page.goto(operator.url)  # the session cookie is still there: no second login
            wait_status(page, "service-auv1-navigation", "up", 10_000)
            killed = time.monotonic()
            os.killpg(procs["navigation"].proc.pid, signal.SIGKILL)
            wait_until(
                lambda: operator.vehicle()["services"]["navigation"]["status"] == "down",
                30,
                "the monitor seeing navigation down",
            )
            seen_down = time.monotonic() - killed
            wait_status(page, "service-auv1-navigation", "down", 30_000)  # the page asks every 0.2 s
            print(f"navigation SIGKILLed: the monitor showed it down {seen_down * 1e3:.0f} ms later")
            assert seen_down <= 30
            # and the others stay up
            states = operator.vehicle()["services"]
            assert all(states[n]["status"] == "up" for n in VEHICLE_SERVICES if n != "navigation"), states
            assert operator.state()["monitor"]["rejected"] == {}
    finally:
        operator.stop()
        watcher.stop()


def test_command_validation_names_what_is_wrong(bus, tmp_path):
    """Malformed commands from the page get a 400 naming the problem; the monitor keeps serving."""
    mon = start_monitor([bus.endpoint], tmp_path / "monitor.log", "role:operator")
    try:
        status, body = post_json(mon.url + "api/command", {"vehicle_id": "auv1", "action": "launch"})
        assert status == 400 and "action" in body["error"]
        status, body = post_json(mon.url + "api/command", {"vehicle_id": "*", "action": "abort"})
        assert status == 400 and "'*'" in body["error"]
        status, body = post_json(mon.url + "api/command", {"vehicle_id": "bad id!", "action": "abort"})
        assert status == 400 and "vehicle_id" in body["error"]
        # navigation's reset names no trigger: it passes validation and stops at the unknown vehicle
        reset = {"vehicle_id": "auv1", "action": "reset_navigation"}
        status, body = post_json(mon.url + "api/command", reset)
        assert status == 404 and "auv1" in body["error"], body
        status, body = post_json(mon.url + "api/command", {"vehicle_id": "auv1", "action": "veto"})
        assert status == 400 and "names a trigger" in body["error"], body
        assert mon.state()["vehicles"] == {}
        # only this dashboard's page may command: a form post or another site's script is refused
        body = json.dumps({"vehicle_id": "auv1", "action": "abort"}).encode()
        for headers, expected in (
            ({"Content-Type": "text/plain"}, 415),
            ({"Content-Type": "application/json", "Origin": "http://evil.example"}, 403),
            # DNS rebinding: another site's name pointed at this machine, same origin as far as it knows
            (
                {
                    "Content-Type": "application/json",
                    "Host": "evil.example:80",
                    "Origin": "http://evil.example:80",
                },
                403,
            ),
        ):
            req = urllib.request.Request(mon.url + "api/command", data=body, headers=headers, method="POST")
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(req, timeout=2)
            assert err.value.code == expected
        assert mon.state()["monitor"]["commands_sent"] == 0
        page = urllib.request.Request(mon.url + "api/state", headers={"Host": "evil.example"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(page, timeout=2)
        assert err.value.code == 403
        # garbage from the link is counted by reason and the monitor keeps serving
        for i in range(5):
            bus.put(bus.keys.nav_state, b"\x93garbage" + bytes([i]))
            bus.put(bus.keys.sonar_frame, b"")
        wait_until(
            lambda: sum(mon.state()["monitor"]["rejected"].values()) >= 10, 5, "the rejections counted"
        )
        st = mon.state()
        assert "cannot decode key 'flsight/auv1/" in st["monitor"]["last_error"], st["monitor"]
        assert st["vehicles"]["auv1"]["link"]["messages"] >= 10 and mon.proc.poll() is None
    finally:
        mon.stop()


def test_one_monitor_watches_two_vehicles(bus, start_service, tmp_path):
    """Two vehicles on the link, each with its own vehicle_id: one dashboard shows both, apart."""
    need_browser()
    start_service("sensor_bridge", "scenario:wave-basin", "rate:realtime")
    start_service("sensor_bridge", "vehicle_id:auv2", "scenario:reef-field", "rate:realtime", wait=False)
    mon = start_monitor([bus.endpoint], tmp_path / "monitor.log")
    try:
        wait_until(
            lambda: all((v := mon.vehicle(vid)) and v["frames"]["seen"] > 3 for vid in ("auv1", "auv2")),
            30,
            "frames from both vehicles",
            period=0.2,
        )
        with browser_page() as page:
            page.goto(mon.url)
            for vid in ("auv1", "auv2"):
                fan = page.get_by_test_id(f"fan-{vid}")
                page.wait_for_function(
                    "el => el.complete && el.naturalWidth > 0", arg=fan.element_handle(), timeout=15_000
                )
                wait_status(page, f"service-{vid}-sensor_bridge", "up", 10_000)
            screenshot(page, "dashboard-two-vehicles")
        v1, v2 = mon.vehicle("auv1"), mon.vehicle("auv2")
        assert set(v1["services"]) == {"sensor_bridge"} and set(v2["services"]) == {"sensor_bridge"}
        assert v1["frames"]["seq"] != v2["frames"]["seq"] or v1["nav"] != v2["nav"]
    finally:
        mon.stop()
