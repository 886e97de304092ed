"""The navigation service as a real process: typed messages both ways, garbage counted, clean stop."""

from __future__ import annotations

import os
import re
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from schemas import Altitude, Attitude, Depth, DvlVelocity, NavState, SonarFrame, decode, encode, encoding_of
from schemas.codec import encode_tree
from tests.integration.conftest import wait_until
from tests.simnav import bus_messages, straight_run

pytestmark = pytest.mark.integration

T0 = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z


def _frame(stamp: int, seq: int) -> SonarFrame:
    return SonarFrame.build(
        stamp,
        seq,
        "test",
        image=np.zeros((8, 4), np.uint8),
        scale="linear",
        azimuths_rad=np.linspace(-0.2, 0.2, 4),
        range_min_m=1.0,
        range_max_m=5.0,
        sound_speed_mps=1500.0,
        frequency_hz=1.8e6,
        tx_beamwidth_rad=0.24,
        rx_beamwidth_rad=0.005,
    )


def _publish_leg(
    session: zenoh.Session, keys, n_pings: int, speed: float = 1.0, pace_s: float = 0.0, t0: int = T0
) -> None:
    """A straight leg north at `speed`: attitude 20 Hz, DVL 5 Hz, pings 2 Hz; ``pace_s`` between messages
    (Zenoh keeps the order of one key's samples, not across keys: a burst may hand the service a frame
    after the samples stamped after it)."""
    att_pub = session.declare_publisher(keys.nav_attitude, congestion_control=zenoh.CongestionControl.BLOCK)
    dvl_pub = session.declare_publisher(keys.nav_dvl, congestion_control=zenoh.CongestionControl.BLOCK)
    frame_pub = session.declare_publisher(keys.sonar_frame, congestion_control=zenoh.CongestionControl.BLOCK)
    duration_ns = int((n_pings + 1) * 0.5e9)
    events = []
    for i in range(0, duration_ns // 50_000_000 + 1):
        events.append((t0 + i * 50_000_000, 0, i))
    for i in range(0, duration_ns // 200_000_000 + 1):
        events.append((t0 + i * 200_000_000, 1, i))
    for i in range(1, n_pings + 1):
        events.append((t0 + i * 500_000_000 + 10_000_000, 2, i - 1))
    for stamp, kind, i in sorted(events):
        if kind == 0:
            m = Attitude.build(stamp, i, "test", roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
            att_pub.put(encode(m), encoding=encoding_of(Attitude))
        elif kind == 1:
            m = DvlVelocity.build(
                stamp,
                i,
                "test",
                velocity_mps=np.array([speed, 0.0, 0.0]),
                velocity_frame="body",
                velocity_covariance=np.eye(3) * 1e-4,
                bottom_lock=True,
                num_good_beams=4,
                beam_ranges_m=np.full(4, 11.55),
                beam_unit_vectors=np.tile([0.5, 0, 0.866], (4, 1)),
                sound_speed_mps=1500.0,
            )
            dvl_pub.put(encode(m), encoding=encoding_of(DvlVelocity))
        else:
            frame_pub.put(encode(_frame(stamp, i)), encoding=encoding_of(SonarFrame))
        if pace_s:
            time.sleep(pace_s)
    for p in (att_pub, dvl_pub, frame_pub):
        p.undeclare()


def _collect_states(bus):
    states: dict[int, NavState] = {}
    lock = threading.Lock()

    def on_state(sample):
        m = decode(sample.payload.to_bytes(), NavState, str(sample.key_expr))
        with lock:
            states[m.ping_seq] = m

    return states, bus.session.declare_subscriber(bus.keys.nav_state, on_state)


def test_navigation_answers_every_ping_with_an_interpolated_state(bus, start_service, tmp_path):
    svc = start_service("navigation", f"state_path:{tmp_path / 'nav.sqlite'}")
    states, sub = _collect_states(bus)
    _publish_leg(bus.session, bus.keys, n_pings=6)
    wait_until(lambda: len(states) == 6, 15, "6 nav states")
    sub.undeclare()
    for seq, s in states.items():
        t = (s.header.stamp_ns - T0) * 1e-9
        assert s.header.stamp_ns == T0 + (seq + 1) * 500_000_000 + 10_000_000  # at the ping, not "latest"
        assert s.valid and not s.extrapolated, (seq, s.header.stamp_ns - T0, svc.output()[-3000:])
        assert s.position_ned_m[0] == pytest.approx(t * 1.0, abs=0.02)
        assert abs(s.position_ned_m[1]) < 1e-6
    assert svc.stop() == 0


def test_publish_now_answers_a_ping_at_once_then_with_the_interpolated_correction(
    bus, start_service, tmp_path
):
    start_service("navigation", "publish_now:true", f"state_path:{tmp_path / 'nav.sqlite'}")
    states: dict[int, list[NavState]] = {}
    lock = threading.Lock()

    def on_state(sample):
        m = decode(sample.payload.to_bytes(), NavState, str(sample.key_expr))
        with lock:
            states.setdefault(m.ping_seq, []).append(m)

    sub = bus.session.declare_subscriber(bus.keys.nav_state, on_state)
    _publish_leg(bus.session, bus.keys, n_pings=6, pace_s=0.01)  # a live sensor's order, not a burst
    wait_until(lambda: len(states) == 6 and all(len(v) == 2 for v in states.values()), 15, "2 states a ping")
    sub.undeclare()
    for seq, (early, final) in states.items():
        t = (final.header.stamp_ns - T0) * 1e-9
        assert early.header.stamp_ns == final.header.stamp_ns == T0 + (seq + 1) * 500_000_000 + 10_000_000
        assert early.valid and early.extrapolated and final.valid and not final.extrapolated
        assert early.header.seq < final.header.seq
        # the extrapolation holds the last velocity (exact on this leg); its covariance is propagated from
        # the last DVL sample for the time since it, as the interpolation's is (the core is no smoother)
        assert early.position_ned_m[0] == pytest.approx(t * 1.0, abs=0.02)
        assert early.position_covariance == pytest.approx(final.position_covariance, rel=1e-6)
        if seq:
            assert early.position_covariance[0, 0] > states[seq - 1][1].position_covariance[0, 0]
    h = wait_until(
        lambda: (h := bus.latest_health("navigation")) and h.stats.get("states.final", 0) >= 6 and h,
        15,
        "the health of 6 pings",
    )
    assert h.stats["states.early"] == h.stats["states.final"] == 6


def test_garbage_on_inputs_is_counted_and_the_service_keeps_serving(bus, start_service, tmp_path):
    start_service("navigation", f"state_path:{tmp_path / 'nav.sqlite'}")
    junk = [b"", b"\x00" * 7, b"not msgpack at all", encode(_frame(T0, 0))[:-3]]
    for key in (bus.keys.nav_attitude, bus.keys.nav_dvl, bus.keys.sonar_frame):
        for payload in junk:
            bus.put(key, payload)
    # a valid message of the wrong schema on a key is rejected too
    bus.put(bus.keys.nav_attitude, encode(_frame(T0, 0)))
    # a NaN attitude, written without validation, is rejected by the decoder before the core sees it
    att = Attitude.build(T0, 0, "test", roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
    tree = {
        "header": {**att.header.__dict__, "schema": att.SCHEMA},
        "roll_rad": float("nan"),
        "pitch_rad": 0.0,
        "yaw_rad": 0.0,
        "rates_body_radps": None,
        "sigma_rad": None,
    }
    del tree["header"]["schema_name"]
    bus.put(bus.keys.nav_attitude, encode_tree(tree))
    health = wait_until(
        lambda: (h := bus.latest_health("navigation")) and h.rejected_total >= 14 and h,
        15,
        "14 rejections in health",
    )
    assert health.rejected.get("wrong_schema") == 1
    assert health.rejected.get("not_finite") == 1
    assert health.rejected.get("truncated", 0) + health.rejected.get("malformed", 0) == 12
    assert health.handler_errors == 0
    states, sub = _collect_states(bus)
    _publish_leg(bus.session, bus.keys, n_pings=2)
    wait_until(lambda: len(states) == 2, 15, "states after garbage")
    sub.undeclare()
    assert bus.is_alive("navigation")


def test_bad_configuration_fails_at_start_naming_field_and_value(bus, start_service):
    svc = start_service("navigation", "hold_max_s:-3", wait=False)
    assert svc.proc.wait(30) == 2
    out = svc.output()
    assert "hold_max_s" in out and "-3" in out


def test_a_ping_without_navigation_gets_an_invalid_state_not_silence(bus, start_service, tmp_path):
    svc = start_service("navigation", "hold_max_s:0.2", f"state_path:{tmp_path / 'nav.sqlite'}")
    states, sub = _collect_states(bus)
    bus.put(bus.keys.sonar_frame, encode(_frame(T0, 0)), encoding=encoding_of(SonarFrame))
    wait_until(lambda: len(states) == 1, 15, "a state for the lone ping")
    sub.undeclare()
    s = states[0]
    assert not s.valid and s.invalid_reason and s.header.stamp_ns == T0
    assert np.isfinite(s.position_ned_m).all() and s.position_covariance[0, 0] >= 1e12  # unknown, said so
    assert bus.latest_health("navigation").handler_errors == 0
    assert svc.stop() == 0


def _publish(session: zenoh.Session, keys, messages) -> None:
    pubs = {}
    for topic, m in messages:
        if topic not in pubs:
            block = zenoh.CongestionControl.BLOCK
            pubs[topic] = session.declare_publisher(keys.topic(topic), congestion_control=block)
        pubs[topic].put(encode(m), encoding=encoding_of(type(m)))
    for p in pubs.values():
        p.undeclare()


def _kill(bus, svc) -> None:
    """kill -9, then wait for its liveliness token to go (so the next one seen is the new process's)."""
    os.killpg(svc.proc.pid, signal.SIGKILL)
    assert svc.proc.wait(30) == -signal.SIGKILL
    wait_until(lambda: not bus.is_alive("navigation"), 30, "the killed navigation's token to go")


def test_a_killed_navigation_resumes_its_dive_where_it_was(bus, start_service, tmp_path):
    """Sim sensor traffic; SIGKILL at 30 s; the sensors' next 3 s are lost (nobody listens); a new process
    of the same dive on the same file carries on from the position before the kill, not from the origin."""
    sim = straight_run(frames=225)  # 45 s
    kill_ns, restart_ns = sim.stamp_ns(30.0), sim.stamp_ns(33.0)
    messages = list(bus_messages(sim))
    pings = [int(t) for t in sim.ping_stamps_ns]
    before = [k for k, t in enumerate(pings) if t <= kill_ns]
    after = [k for k, t in enumerate(pings) if t >= restart_ns]
    # the pings come in a burst, faster than real time: a ring that holds them all sheds none
    cfg = [f"state_path:{tmp_path / 'nav.sqlite'}", "dive_id:test-dive-a", "sonar_ring:1000"]

    svc = start_service("navigation", *cfg)
    states, sub = _collect_states(bus)
    _publish(bus.session, bus.keys, [(tp, m) for tp, m in messages if m.header.stamp_ns <= kill_ns])
    wait_until(lambda: all(k in states for k in before), 30, "a state for every ping before the kill")
    _kill(bus, svc)
    last = states[before[-1]]
    assert last.valid and np.linalg.norm(last.position_ned_m[:2]) > 40.0, svc.output()[-3000:]

    svc2 = start_service("navigation", *cfg)
    _publish(bus.session, bus.keys, [(tp, m) for tp, m in messages if m.header.stamp_ns >= restart_ns])
    wait_until(lambda: all(k in states for k in after), 30, "a state for every ping after the restart")
    health = wait_until(
        lambda: (
            (h := bus.latest_health("navigation"))
            and h.pid == svc2.proc.pid
            and "resume.gap_s" in h.stats
            and h
        ),
        30,
        "the restarted navigation's health with its resume",
    )
    sub.undeclare()
    out = svc2.output()
    said = re.search(r"resumed from (\S+) \(gap ([\d.]+) s, σ ([\d.]+) m\)", out)
    assert said, out[-3000:]
    gap_s, sigma_m = float(said.group(2)), float(said.group(3))
    assert health.stats["resume.resumed"] == 1.0
    assert health.stats["resume.gap_s"] == pytest.approx(gap_s, abs=0.01)
    assert health.stats["resume.sigma_m"] == pytest.approx(sigma_m, abs=0.01)
    assert 3.0 <= gap_s < 3.0 + 0.2 + 0.01  # the kill's 3 s, plus at most one DVL period of lag
    assert said.group(1).startswith("2026-01-01T00:00:")

    truth = sim.true_state(np.array([sim.time_s(pings[k]) for k in after])).position_ned
    for k, p_true in zip(after, truth, strict=True):
        s = states[k]
        assert s.valid, (k, s.invalid_reason)
        err = float(np.linalg.norm(s.position_ned_m[:2] - p_true[:2]))
        sigma = float(np.sqrt(np.linalg.eigvalsh(s.position_covariance[:2, :2]).max()))
        assert err < sigma and sigma >= 0.99 * sigma_m, (k, err, sigma)
    first = states[after[0]]
    moved = float(np.linalg.norm(first.position_ned_m[:2] - last.position_ned_m[:2]))
    expected = 1.5 * (pings[after[0]] - pings[before[-1]]) * 1e-9
    print(
        f"resumed after a {gap_s:.2f} s gap, σ {sigma_m:.2f} m: first state after the restart "
        f"{moved:.2f} m on from the last before the kill (the vehicle flew {expected:.2f} m), "
        f"{np.linalg.norm(first.position_ned_m[:2] - truth[0][:2]):.3f} m from the truth"
    )
    assert abs(moved - expected) < sigma_m  # it carried on from where it was ...
    assert np.linalg.norm(first.position_ned_m[:2]) > 40.0  # ... not from the origin
    assert svc2.stop() == 0


def test_a_state_of_another_dive_is_not_resumed_and_the_log_says_why(bus, start_service, tmp_path):
    db = f"state_path:{tmp_path / 'nav.sqlite'}"
    states, sub = _collect_states(bus)
    first = start_service("navigation", db, "dive_id:test-dive-a")
    _publish_leg(bus.session, bus.keys, n_pings=4)
    wait_until(lambda: len(states) == 4, 15, "4 nav states")
    assert states[3].position_ned_m[0] > 1.5
    assert first.stop() == 0  # a clean stop writes the state too
    wait_until(lambda: not bus.is_alive("navigation"), 30, "the first navigation's token to go")
    states.clear()
    second = start_service("navigation", db, "dive_id:test-dive-b")
    _publish_leg(bus.session, bus.keys, n_pings=4)
    wait_until(lambda: len(states) == 4, 15, "4 nav states of the new dive")
    sub.undeclare()
    out = second.output()
    assert (
        "not resuming the stored state" in out
        and "dive test-dive-a" in out
        and "this is dive test-dive-b" in out
    )
    for seq, s in states.items():  # from the origin, as a new dive should
        t = (s.header.stamp_ns - T0) * 1e-9
        assert s.valid and s.position_ned_m[0] == pytest.approx(t * 1.0, abs=0.02), seq
    assert bus.latest_health("navigation").stats["resume.resumed"] == 0.0
    assert second.stop() == 0


def test_a_restart_without_a_usable_state_is_invalid_until_an_operator_reset(bus, start_service, tmp_path):
    """Issue 17 item 5: this dive's stored state is older than resume_max_age_s when navigation restarts,
    so it integrates from the origin, but never silently: every state is invalid (restart_without_state)
    until the operator's reset_navigation (a position fix would do too: tests/unit/test_navigation_resume).
    A reset signed by anyone but the router's one operator identity is refused and counted."""
    from schemas.trigger import OperatorCommand

    cfg = [f"state_path:{tmp_path / 'nav.sqlite'}", "dive_id:test-dive-a", "resume_max_age_s:0.2"]
    states, sub = _collect_states(bus)
    first = start_service("navigation", *cfg)
    _publish_leg(bus.session, bus.keys, n_pings=4)
    wait_until(lambda: len(states) == 4, 15, "4 nav states")
    assert all(s.valid for s in states.values())
    assert first.stop() == 0  # writes the state
    wait_until(lambda: not bus.is_alive("navigation"), 30, "the first navigation's token to go")
    time.sleep(0.3)  # the stored state must be older than resume_max_age_s (wall clock) at the restart
    states.clear()
    second = start_service("navigation", *cfg)
    _publish_leg(bus.session, bus.keys, n_pings=4)
    wait_until(lambda: len(states) == 4, 15, "4 nav states after the restart")
    assert all(not s.valid and s.invalid_reason == "restart_without_state" for s in states.values()), {
        k: (s.valid, s.invalid_reason) for k, s in states.items()
    }
    assert "without a usable state" in second.output()

    def command(operator: str) -> None:
        cmd = OperatorCommand.build(
            time.time_ns(), 1, "topside", action="reset_navigation", operator=operator
        )
        bus.session.put(bus.keys.cmd_operator, encode(cmd), encoding=encoding_of(OperatorCommand))

    command("mallory")
    wait_until(
        lambda: (h := bus.latest_health("navigation")) and h.rejected.get("operator_identity", 0) >= 1,
        15,
        "the forged reset counted in the health",
    )
    command("operator")
    wait_until(lambda: "reset_navigation by operator" in second.output(), 15, "the reset taken")
    states.clear()
    _publish_leg(bus.session, bus.keys, n_pings=2, t0=T0 + 3_000_000_000)  # the leg goes on
    wait_until(lambda: len(states) == 2, 15, "2 nav states after the reset")
    sub.undeclare()
    assert all(s.valid for s in states.values()), {k: s.invalid_reason for k, s in states.items()}
    assert second.stop() == 0


def test_without_a_dvl_velocity_and_fixes_give_valid_states_with_the_origin(bus, start_service, tmp_path):
    """A recording's own navigation: attitude 20 Hz, a GroundVelocity (body, 1 m/s north) 5 Hz and a
    PositionFix every second (stamped like a velocity sample, sent first, as the bridge does), sonar
    frames 2 Hz; no DVL at all. Every ping gets a valid state in the frame of the first fix, the origin
    in it; an outlier fix and a duplicate are counted per source in the health, and navigation goes on."""
    from schemas import GroundVelocity, PositionFix
    from services.common.geodesy import GeoOrigin

    home = GeoOrigin(43.2951, 5.3739)
    svc = start_service("navigation", f"state_path:{tmp_path / 'nav.sqlite'}")
    states, sub = _collect_states(bus)
    n_pings = 8
    messages = []
    for i in range(0, int((n_pings + 1) * 0.5 / 0.05) + 1):
        stamp = T0 + i * 50_000_000
        t = i * 0.05
        messages.append(
            ("nav/attitude", Attitude.build(stamp, i, "test", roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0))
        )
        if i % 20 == 0:
            lat, lon = home.to_geodetic(t * 1.0, 0.0)
            fix = PositionFix.build(
                stamp, i, "test", latitude_deg=float(lat), longitude_deg=float(lon), horizontal_sigma_m=0.5,
                sensor="recording",
            )  # fmt: skip
            messages.append(("nav/position", fix))
            if i == 60:  # the 3.0 s fix twice
                messages.append(("nav/position", fix))
        if i % 4 == 0:
            gv = GroundVelocity.build(
                stamp, i, "test", velocity_mps=np.array([1.0, 0.0, 0.0]), velocity_frame="body",
                velocity_covariance=np.eye(3) * 1e-4, sensor="recording",
            )  # fmt: skip
            messages.append(("nav/velocity", gv))
        if i % 10 == 0 and i:
            messages.append(("sonar/frame", _frame(stamp + 10_000_000, i // 10 - 1)))
        if i == 50:  # an outlier (1 km off) at 2.6 s
            lat, lon = home.to_geodetic(1000.0, 0.0)
            messages.append(("nav/position", PositionFix.build(
                stamp + 100_000_000, 0, "test", latitude_deg=float(lat), longitude_deg=float(lon),
                horizontal_sigma_m=0.5, sensor="recording")))  # fmt: skip
    messages.sort(key=lambda tm: tm[1].header.stamp_ns)
    _publish(bus.session, bus.keys, messages)
    wait_until(lambda: len(states) >= n_pings, 20, f"{n_pings} nav states")
    sub.undeclare()
    for seq, s in sorted(states.items()):
        t = (s.header.stamp_ns - T0) * 1e-9
        assert s.valid, (seq, s.invalid_reason, svc.output()[-3000:])
        assert (s.origin_lat_deg, s.origin_lon_deg) == pytest.approx((home.lat_deg, home.lon_deg), abs=1e-9)
        assert s.position_ned_m[0] == pytest.approx(t, abs=0.05) and abs(s.position_ned_m[1]) < 0.05
        assert s.velocity_valid and not s.bottom_lock
    health = wait_until(
        lambda: (
            (h := bus.latest_health("navigation")) and h.stats.get("source.position.accepted", 0) >= 4 and h
        ),
        15,
        "the health with the fixes",
    )
    st = health.stats
    assert st["source.velocity.accepted"] >= 20 and st["source.velocity.rejected"] == 0
    assert st["source.position.rejected.outlier"] == 1
    assert st["source.position.rejected.duplicate_stamp"] == 1
    assert st["source.position.rejected"] == 2
    assert st["source.dvl.accepted"] == 0
    assert st["velocity_source.velocity"] == 1.0 and st["velocity_source.dvl"] == 0.0
    assert st["origin.known"] == 1.0 and st["origin.from_fix"] == 1.0
    assert st["origin.lat_deg"] == pytest.approx(home.lat_deg, abs=1e-9)
    assert health.handler_errors == 0
    assert svc.stop() == 0


@pytest.mark.slow
def test_an_aris_recording_through_the_bridge_is_navigated_from_its_own_speed_and_fixes(
    bus, start_service, tmp_path
):
    """A simulated pass written as an ARIS file (speed along the heading, lat/lon fixes as old as their
    GPS age, no DVL) replayed by the bridge process: the navigation process answers every frame with a
    valid state in the frame of the first fix, within its σ of the simulator's truth, and says in its
    health which sources it used."""
    from services.common.geodesy import GeoOrigin
    from services.sensor_bridge.sim.to_aris import aris_mapping_pass, write_aris_from_simulation

    written = write_aris_from_simulation(
        aris_mapping_pass(frames=90), tmp_path / "pass.aris", realism="realistic"
    )
    start_service("navigation", f"state_path:{tmp_path / 'nav.sqlite'}", "sonar_ring:1000")
    states, sub = _collect_states(bus)
    start_service(
        "sensor_bridge",
        "source:file",
        f"file:{written.path}",
        "rate:realtime",
        "speed:2",
        "start_delay_s:0.5",
    )
    wait_until(lambda: len(states) >= 90, 60, "a state for each of the 90 frames")
    sub.undeclare()
    sim = written.simulation
    for seq, s in sorted(states.items()):
        assert s.valid, (seq, s.invalid_reason)
        assert s.origin_lat_deg is not None and s.origin_lon_deg is not None
        true = sim.true_state(np.array([sim.time_s(s.header.stamp_ns)])).position_ned[0]
        lat, lon = written.origin.to_geodetic(true[0], true[1])
        north, east = GeoOrigin(s.origin_lat_deg, s.origin_lon_deg).to_local(float(lat), float(lon))
        d = s.position_ned_m[:2] - [float(north), float(east)]
        assert float(d @ np.linalg.solve(s.position_covariance[:2, :2], d)) < 3.5**2, (seq, d)
        # the state's own lat/lon is its local position through the origin (within a millimetre)
        n2, e2 = GeoOrigin(s.origin_lat_deg, s.origin_lon_deg).to_local(s.lat_deg, s.lon_deg)
        np.testing.assert_allclose([float(n2), float(e2)], s.position_ned_m[:2], atol=1e-3)
    st = wait_until(
        lambda: (h := bus.latest_health("navigation")) and h.stats.get("states.final", 0) >= 90 and h.stats,
        15,
        "the health after 90 states",
    )
    assert st["source.velocity.accepted"] == 90 and st["source.velocity.rejected"] == 0
    assert st["source.position.accepted"] >= 5 and st["source.position.rejected"] == 0
    assert st["velocity_source.velocity"] == 1.0 and st["origin.from_fix"] == 1.0


def _leg_with_depth_and_altimeter(n_pings: int) -> list[tuple[int, str, object]]:
    """(stamp, topic, message) of a leg north at 1 m/s over a floor shoaling 1 cm per metre: attitude 20 Hz,
    a DVL 5 Hz without beam ranges (the altitude is the altimeter's), depth and altimeter 10 Hz, both
    changing along the leg so that which samples a state was interpolated from shows; pings 2 Hz."""
    out = []
    for i in range(0, n_pings * 10 + 20):
        t = T0 + i * 50_000_000
        att = Attitude.build(t, i, "test", roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0)
        out.append((t, "nav/attitude", att))
    for i in range(0, n_pings * 3 + 6):
        t = T0 + i * 200_000_000
        dvl = DvlVelocity.build(
            t, i, "test",
            velocity_mps=np.array([1.0, 0.0, 0.0]), velocity_frame="body",
            velocity_covariance=np.eye(3) * 1e-4, bottom_lock=True, num_good_beams=4,
            beam_ranges_m=np.full(4, np.nan), beam_unit_vectors=np.tile([0.5, 0, 0.866], (4, 1)),
            sound_speed_mps=1500.0,
        )  # fmt: skip
        out.append((t, "nav/dvl", dvl))
    for i in range(0, n_pings * 5 + 10):
        t = T0 + i * 100_000_000
        s = i * 0.1  # north (m)
        depth = 20.0 + 0.05 * np.sin(s)  # a vehicle that heaves a little
        out.append((t, "nav/depth", Depth.build(t, i, "test", depth_m=depth, sigma_m=0.01)))
        floor = 25.0 - 0.01 * s
        alt = Altitude.build(t + 1, i, "test", altitude_m=floor - depth, sensor="altimeter")
        out.append((t + 1, "nav/altitude", alt))
    for i in range(1, n_pings + 1):
        t = T0 + i * 500_000_000 + 30_000_000
        out.append((t, "sonar/frame", _frame(t, i - 1)))
    return out


@pytest.mark.parametrize("lag_s", [0.0, 0.35])
def test_the_state_of_a_ping_does_not_depend_on_when_depth_and_altitude_arrive(
    bus, start_service, tmp_path, lag_s
):
    """Zenoh keeps one key's order, not the order across keys: depth and altimeter samples may reach
    navigation after the DVL and the frame stamped after them. A ping's state interpolates depth and
    altitude at its stamp, so it waits for the sensors that speak to pass it: with those streams sent in
    stamp order, or each sample held back behind everything stamped up to ``lag_s`` after it, every ping
    gets the same depth and altitude, the ones interpolated at its stamp."""
    start_service("navigation", f"state_path:{tmp_path / 'nav.sqlite'}", "hold_max_s:3")
    states, sub = _collect_states(bus)
    n = 8
    events = _leg_with_depth_and_altimeter(n)
    late = {"nav/depth", "nav/altitude"}
    # both sensors speak before the leg (a sensor not heard yet holds no ping up: without this, under
    # load the first altimeter sample could reach navigation after ping 0, on another key, and that
    # ping would have no altitude at all)
    first = [min((e for e in events if e[1] == topic), key=lambda e: e[0]) for topic in sorted(late)]
    _publish(bus.session, bus.keys, [(topic, m) for _, topic, m in first])
    wait_until(
        lambda: (h := bus.latest_health("navigation"))
        and all(h.messages_in.get(bus.keys.topic(topic), 0) >= 1 for topic in late),
        30,
        "navigation hearing depth and altimeter",
    )
    rest = [e for e in events if not any(e is f for f in first)]
    order = sorted(rest, key=lambda e: e[0] + (int(lag_s * 1e9) if e[1] in late else 0))
    _publish(bus.session, bus.keys, [(topic, m) for _, topic, m in order])
    wait_until(lambda: len(states) == n, 30, f"{n} nav states")
    sub.undeclare()
    depth = {m.header.stamp_ns: m.depth_m for _, topic, m in events if topic == "nav/depth"}
    stamps = np.array(sorted(depth))
    for seq, s in sorted(states.items()):
        t = s.header.stamp_ns
        assert s.valid and not s.extrapolated, (seq, s.invalid_reason)
        expect = np.interp(t, stamps, [depth[k] for k in stamps])  # between the two samples around t
        assert s.position_ned_m[2] == pytest.approx(expect, abs=1e-6), (seq, lag_s)
        north = (t - T0) * 1e-9
        assert s.altitude_m == pytest.approx(25.0 - 0.01 * north - expect, abs=0.02), (seq, lag_s)
    print({seq: (round(s.position_ned_m[2], 6), round(s.altitude_m, 6)) for seq, s in sorted(states.items())})
