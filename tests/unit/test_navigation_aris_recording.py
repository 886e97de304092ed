"""A recording's own navigation end to end: a simulated pass written as an ARIS file (sim/to_aris.py:
attitude, depth, altitude, a speed along the heading, noisy lat/lon fixes with their GPS age), read back by
the bridge's FileSource and fed to the navigator in the bridge's order, with no DVL. Expected positions are
the simulator's truth, taken to the navigator's frame through GeoOrigin (its origin is the first fix)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.navigation.core import Navigator, NavigatorConfig
from services.sensor_bridge.sim.to_aris import aris_mapping_pass, write_aris_from_simulation
from services.sensor_bridge.sources import FileSource


@pytest.fixture(scope="module")
def navigated(tmp_path_factory):
    written = write_aris_from_simulation(
        aris_mapping_pass(frames=120), tmp_path_factory.mktemp("aris") / "pass.aris", realism="realistic"
    )
    nav = Navigator(NavigatorConfig())
    pings, sigmas = [], []
    feed = {
        "nav/attitude": lambda m: nav.add_attitude(
            m.header.stamp_ns, m.roll_rad, m.pitch_rad, m.yaw_rad, m.rates_body_radps
        ),
        "nav/velocity": lambda m: nav.add_ground_velocity(
            m.header.stamp_ns, m.velocity_mps, m.velocity_frame, m.velocity_covariance
        ),
        "nav/position": lambda m: (
            nav.add_position_fix(m.header.stamp_ns, m.latitude_deg, m.longitude_deg, m.horizontal_sigma_m),
            sigmas.append(m.horizontal_sigma_m),
        ),
        "nav/depth": lambda m: nav.add_depth(m.header.stamp_ns, m.depth_m),
        "nav/altitude": lambda m: nav.add_altitude(m.header.stamp_ns, m.altitude_m),
        "sonar/frame": lambda m: pings.append(m.header.stamp_ns),
    }
    for topic, m in FileSource(written.path).messages():
        feed[topic](m)
    return written, nav, pings, sigmas


def test_every_ping_of_the_recording_is_navigated_within_its_sigma(navigated):
    written, nav, pings, sigmas = navigated
    sim = written.simulation
    assert len(pings) == 120 and not nav.rejections
    assert nav.accepted["velocity"] == 120 and nav.accepted["position"] >= 7  # 1 Hz fixes over 8 s
    truth = sim.true_state(np.array([sim.time_s(p) for p in pings])).position_ned
    lat, lon = written.origin.to_geodetic(truth[:, 0], truth[:, 1])
    north, east = nav.origin.to_local(lat, lon)
    worst = 0.0
    for k, p in enumerate(pings):
        s = nav.state_at(p)
        assert s.valid and s.velocity_source == "velocity", (k, s.invalid_reason)
        assert (s.origin_lat_deg, s.origin_lon_deg) == (nav.origin.lat_deg, nav.origin.lon_deg)
        d = s.position_ned[:2] - [north[k], east[k]]
        z = float(math.sqrt(d @ np.linalg.solve(s.position_cov[:2, :2], d)))
        worst = max(worst, z)
        assert s.depth_m == pytest.approx(truth[k, 2], abs=0.2)  # the file's depth sensor
    print(f"worst normalised horizontal error over {len(pings)} pings: {worst:.2f}")
    assert worst < 3.5
    # the first fix put the origin: off the simulator's by that fix's error, within its 3 σ
    n0, e0 = written.origin.to_local(nav.origin.lat_deg, nav.origin.lon_deg)
    assert math.hypot(float(n0), float(e0)) < 3 * math.sqrt(2) * sigmas[0]


def test_the_fixes_shrink_the_position_sigma_along_the_pass(navigated):
    _, nav, pings, sigmas = navigated
    first, last = nav.state_at(pings[0]), nav.state_at(pings[-1])
    assert math.sqrt(first.position_cov[0, 0]) == pytest.approx(sigmas[0], rel=0.05)
    assert math.sqrt(last.position_cov[0, 0]) < 0.5 * sigmas[0]
