"""`flsight up` as a real process: hosts the router, runs services, restarts one killed with SIGKILL;
refuses a deploy with bad settings before it starts anything; never restarts a service that exits on a
configuration error. Every wait is on an event (a log line, a token, a health message, an exit), with a
generous bound against a hang; measured times are printed, not asserted tight.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
import time
from types import SimpleNamespace

import pytest

from services.common.launcher import Launcher
from services.demo import build_summary, render_report
from services.stackrun import BusWatch
from tests.integration.conftest import Bus, free_port, spawn, wait_until

pytestmark = pytest.mark.integration


def _deploy(tmp_path, port: int) -> str:
    path = tmp_path / "vehicle.yaml"
    path.write_text(f"""
vehicle_id: auv1
zenoh:
  router: {{mode: router, listen: ["tcp/127.0.0.1:{port}"]}}
  services: {{mode: client}}
restart_backoff_s: [0.2, 5.0]
services:
  navigation: {{enabled: true, settings: {{health_period_s: 0.2}}}}
  obstacle_tracker: {{enabled: true}}
""")
    return str(path)


def test_up_runs_services_and_restarts_a_killed_one(tmp_path):
    port = free_port()
    log = tmp_path / "up.log"
    proc = spawn([sys.executable, "-m", "services.cli", "up", _deploy(tmp_path, port)], log)
    bus = None
    try:
        wait_until(lambda: "router up" in log.read_text() or proc.poll() is not None, 30, "router")
        assert proc.poll() is None, log.read_text()
        bus = Bus(f"tcp/127.0.0.1:{port}")
        wait_until(lambda: bus.is_alive("navigation"), 30, "navigation token")
        health = wait_until(lambda: bus.latest_health("navigation"), 10, "navigation health")
        assert health.restarts == 0
        old_pid = health.pid
        os.kill(old_pid, signal.SIGKILL)
        killed_at = time.monotonic()
        # the launcher notices and starts a new process (back-off 0.2 s; the bound only guards a hang)
        wait_until(
            lambda: re.search(r"started navigation \(pid \d+, restarts 1\)", log.read_text()),
            30,
            "the launcher to restart navigation",
        )
        restarted_after = time.monotonic() - killed_at
        h2 = wait_until(
            lambda: (h := bus.latest_health("navigation")) and h.pid != old_pid and h,
            30,
            "health from the restarted process",
        )
        assert h2.restarts == 1 and bus.is_alive("navigation")
        print(f"restart started {restarted_after:.2f} s after SIGKILL")
        # the tracker runs too: its token, and its own start line with the pid the launcher started
        wait_until(lambda: bus.is_alive("obstacle_tracker"), 30, "obstacle_tracker token")
        text = wait_until(
            lambda: (t := log.read_text()) and "obstacle_tracker up (" in t and t, 30, "the tracker's up line"
        )
        assert "[navigation]" in text  # log lines are prefixed with the service's name
        started = re.search(r"started obstacle_tracker \(pid (\d+), restarts 0\)", text)
        assert started, text
        assert f"obstacle_tracker up (vehicle auv1, pid {started[1]})" in text, text
        assert re.search(r"^\[obstacle_tracker\] .*obstacle_tracker up \(", text, flags=re.M), text
        assert "not implemented" not in text
    finally:
        if bus is not None:
            bus.close()
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(20)
        except Exception:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
    assert proc.returncode == 130, log.read_text()  # stopped by SIGINT (README: Exit codes)
    assert "all stopped" in log.read_text()


def _bad_deploy(tmp_path, port: int) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(f"""
vehicle_id: auv1
zenoh:
  router: {{mode: router, listen: ["tcp/127.0.0.1:{port}"]}}
  services: {{mode: client}}
services:
  navigation: {{enabled: true, settings: {{health_period_s: often}}}}
  obstacle_tracker: {{enabled: true, settings: {{sonar_lever_arm_m: [0.0, 0.0]}}}}
  seafloor_mapper: {{enabled: true, settings: {{db_path: {tmp_path / "map.sqlite"}, cell_size: 0.1}}}}
""")
    return str(path)


def test_up_with_bad_settings_exits_2_naming_them_and_starts_nothing(tmp_path):
    port = free_port()
    log = tmp_path / "up.log"
    path = _bad_deploy(tmp_path, port)
    t0 = time.monotonic()
    proc = spawn([sys.executable, "-m", "services.cli", "up", path], log)
    try:
        code = proc.wait(60)  # a hang guard: it takes about as long as importing the services
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    took = time.monotonic() - t0
    print(f"flsight up refused the deploy in {took:.2f} s")
    text = log.read_text()
    assert code == 2, text
    assert "Traceback" not in text
    assert f"flsight up: {path}: 3 of 3 service(s) have bad settings; nothing was started" in text
    for name, field, value in (
        ("navigation", "health_period_s", "'often'"),
        ("obstacle_tracker", "sonar_lever_arm_m", "[0.0, 0.0]"),
        ("seafloor_mapper", "cell_size", "0.1"),  # an unknown key (the field is cell_size_m)
    ):
        assert re.search(rf"^{name}: {re.escape(path)}: invalid configuration$", text, flags=re.M), text
        assert re.search(rf"^  field {field}: .*\(value {re.escape(value)}\)$", text, flags=re.M), text
    # no router, no service: nothing was started, and nothing of its process group is left
    assert "router up" not in text and "restarting" not in text
    assert not re.search(r"started \w+ \(pid", text), text
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)
    assert not (tmp_path / "map.sqlite").exists()


def test_a_service_exiting_on_a_configuration_error_is_not_restarted(tmp_path):
    """The deploy file is edited while the stack runs (valid when `up` checked it), then the tracker
    dies: its restart reads the bad file and exits 2. It stays down, is reported with its error, and
    navigation runs on, unrestarted."""
    port = free_port()
    path = tmp_path / "vehicle.yaml"
    text = f"""
vehicle_id: auv1
zenoh:
  router: {{mode: router, listen: ["tcp/127.0.0.1:{port}"]}}
  services: {{mode: client}}
restart_backoff_s: [0.05, 0.1]
services:
  navigation: {{enabled: true, settings: {{health_period_s: 0.2}}}}
  obstacle_tracker: {{enabled: true, settings: {{health_period_s: 0.2, sonar_lever_arm_m: [0.0, 0.0, 0.0]}}}}
"""
    path.write_text(text)
    log = tmp_path / "launcher.log"
    out = log.open("w")
    launcher = Launcher(path, out=out)
    launcher.start()
    supervisor = threading.Thread(target=launcher.supervise, daemon=True)
    supervisor.start()
    bus = Bus(f"tcp/127.0.0.1:{port}")
    try:
        wait_until(lambda: bus.is_alive("navigation") and bus.is_alive("obstacle_tracker"), 30, "both tokens")
        nav = wait_until(lambda: bus.latest_health("navigation"), 30, "navigation health")
        path.write_text(text.replace("[0.0, 0.0, 0.0]", "[0.0, 0.0]"))
        killed = time.monotonic()
        os.kill(launcher.pid_of("obstacle_tracker"), signal.SIGKILL)
        wait_until(lambda: "obstacle_tracker" in launcher.failed, 60, "the tracker marked failed")
        print(f"tracker SIGKILLed, restarted and marked failed {time.monotonic() - killed:.2f} s later")
        reason = launcher.failed["obstacle_tracker"]
        assert f"obstacle_tracker: {path}: invalid configuration" in reason, reason
        assert "field sonar_lever_arm_m" in reason and "(value [0.0, 0.0])" in reason, reason

        # navigation publishes 5 more health messages (1 s; the longest back-off is 0.1 s) and the
        # tracker is never started again
        status = bus.keys.status("navigation")
        sent = bus.latest_health("navigation").messages_out.get(status, 0)
        wait_until(
            lambda: bus.latest_health("navigation").messages_out.get(status, 0) >= sent + 5,
            30,
            "navigation running on",
        )
        h = bus.latest_health("navigation")
        assert h.pid == nav.pid and h.restarts == 0 and launcher.pid_of("navigation") == nav.pid
        assert launcher.pid_of("obstacle_tracker") is None and not bus.is_alive("obstacle_tracker")
        assert launcher.children["obstacle_tracker"].restarts == 1 and list(launcher.failed) == [
            "obstacle_tracker"
        ]
        out.flush()
        logged = log.read_text()
        assert len(re.findall(r"started obstacle_tracker \(pid \d+", logged)) == 2, logged
        assert re.search(r"obstacle_tracker exited with -9; restarting in", logged), logged
        assert "obstacle_tracker exited with 2 (configuration error" in logged, logged
        assert re.search(r"^\[launcher\] +field sonar_lever_arm_m: ", logged, flags=re.M), logged

        # the demo's report names it with its reason (the report of this launcher's run)
        rec = BusWatch(bus.keys)
        summary = build_summary(SimpleNamespace(name="edited", frames=0), 1, rec, launcher, {}, 1.0, False)
        missing = summary["missing_services"]["obstacle_tracker"]
        assert missing.startswith("exited on a configuration error, not restarted: obstacle_tracker: ")
        assert "sonar_lever_arm_m" in missing and summary["services"]["obstacle_tracker"]["failed"] == reason
        report = render_report(summary)
        assert "Not in this run: obstacle_tracker (exited on a configuration error" in report
        assert "field sonar_lever_arm_m" in report
    finally:
        bus.close()
        launcher.stop()
        supervisor.join(30)
        out.close()
    assert not supervisor.is_alive()
    assert "all stopped" in log.read_text()
