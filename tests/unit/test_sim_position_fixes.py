"""The simulator's position fixes (sim/navsensors.py ``simulate_position_fixes``): a GNSS fix at the surface
before the dive and USBL fixes, checked against derivations of their own: the delay from the slant range
and the sound speed, the noise's σ against ``a + b·r`` within a χ² bound, the lat/lon back through
GeoOrigin equal to the truth plus that noise; and navigation fed the stream against dead reckoning."""

from __future__ import annotations

import heapq

import numpy as np
import pytest
from scipy import stats

from services.common.geodesy import GeoOrigin
from services.navigation.core import Navigator, NavigatorConfig
from services.sensor_bridge.sim.events import PositionFixSample, SonarPing
from services.sensor_bridge.sim.loading import load_scenario, scenario_from_dict
from services.sensor_bridge.sim.navsensors import simulate_position_fixes
from services.sensor_bridge.sim.realism import NavigationRealism
from services.sensor_bridge.sim.scenario import GnssSpec, UsblSpec
from services.sensor_bridge.sim.simulation import Simulation
from tests.simnav import NAV_SENSORS, feed

P_TAIL = 1e-6  # two-sided probability of a χ² bound failing by chance


def straight(frames=500, usbl=None, gnss=None, realism="realistic", seed=7, origin=None):
    """Straight and level at 1.5 m/s on a heading of 63°, pings at 5 Hz (100 s for 500 frames)."""
    nav = {}
    if usbl is not None:
        nav["usbl"] = usbl
    if gnss is not None:
        nav["gnss"] = gnss
    d = {
        "name": "straight-fixes",
        "seed": seed,
        "sonar": {"profile": "didson", "tilt_deg": 25, "range_min_m": 1.0, "range_max_m": 11.0},
        "frame_rate_hz": 5,
        "frames": frames,
        "trajectory": {"speed_mps": 1.5, "altitude_m": 3.0, "waypoints": [[0.0, 0.0], [80.0, 160.0]]},
        "seafloor": {"depth_m": 15.0, "slope": [0.005, 0.01], "material": "sand"},
        "navigation": nav,
        "realism": realism,
    }
    if origin is not None:
        d["origin"] = origin
    return Simulation(scenario_from_dict(d))


def chi2_bound(k: int) -> tuple[float, float]:
    return stats.chi2.ppf(P_TAIL / 2, k), stats.chi2.ppf(1 - P_TAIL / 2, k)


def slant(sim: Simulation, t_s, ne=(0.0, 0.0), depth=2.0) -> np.ndarray:
    """Slant range from a transceiver at ``ne``, ``depth`` to the true body origin at ``t_s``."""
    p = sim.true_state(np.asarray(t_s)).position_ned
    return np.sqrt((p[:, 0] - ne[0]) ** 2 + (p[:, 1] - ne[1]) ** 2 + (p[:, 2] - depth) ** 2)


def test_no_fixes_in_the_ideal_world_nor_in_the_basin():
    assert len(straight(50, realism="ideal").position_fixes) == 0
    assert len(Simulation("wave-basin").position_fixes) == 0  # under a carriage: gnss disabled
    sim = Simulation("survey")  # realistic: the surface fix only, USBL is off unless asked
    assert sim.position_fixes.sensor == ("gnss",)


def test_gnss_fix_is_the_start_position_stamped_and_delivered_at_mission_start():
    sim = straight(50, origin={"lat_deg": -33.9, "lon_deg": 151.3})
    f = sim.position_fixes
    assert f.sensor == ("gnss",) and f.t_s[0] == 0.0 and f.delivered_s[0] == 0.0
    assert f.sigma_m[0] == GnssSpec().sigma_m == 2.5
    ev = next(iter(f.events(sim.start_ns)))
    assert ev.stamp_ns == ev.delivered_ns == sim.start_ns
    # back through an origin of our own at the scenario's lat/lon: the start position plus the noise
    n, e = GeoOrigin(-33.9, 151.3).to_local(ev.latitude_deg, ev.longitude_deg)
    start = sim.true_state(0.0).position_ned[0, :2]
    assert np.allclose([n, e], start + (f.measured_ne[0] - f.true_ne[0]), atol=1e-6)
    assert 0 < np.hypot(n - start[0], e - start[1]) < 6 * 2.5
    # the first event on the bus: every other sensor's first sample is delivered with its latency
    assert next(iter(sim.events())) == ev


def test_gnss_noise_sigma_within_chi2_bound_over_many_draws():
    sim = straight(50)
    gnss, usbl, knobs = GnssSpec(sigma_m=3.0), UsblSpec(), NavigationRealism(position_fixes=True)
    start = sim.true_state(0.0).position_ned[0, :2]
    res = []
    for k in range(800):
        f = simulate_position_fixes(
            gnss, usbl, sim.origin, sim.trajectory, 10.0, np.random.default_rng(k), knobs
        )
        res.append(np.array(sim.origin.to_local(f.latitude_deg[0], f.longitude_deg[0])) - start)
    q = float(np.sum((np.array(res) / 3.0) ** 2))
    lo, hi = chi2_bound(2 * len(res))
    assert lo < q < hi, (q, lo, hi)


def test_usbl_delay_is_two_way_travel_plus_latency_and_stamps_are_measurement_times():
    usbl = {"interval_s": 7.0, "first_s": 3.0, "transceiver_ne_m": [40.0, -20.0], "transceiver_depth_m": 5.0,
            "latency_s": 0.8, "sound_speed_mps": 1480.0}  # fmt: skip
    sim = straight(500, usbl=usbl)
    f = sim.position_fixes
    u = np.array([s == "usbl" for s in f.sensor])
    t = f.t_s[u]
    assert np.allclose(t, 3.0 + 7.0 * np.arange(t.size)) and t[-1] <= sim.duration_s < t[-1] + 7.0
    r = slant(sim, t, (40.0, -20.0), 5.0)
    assert np.allclose(f.slant_range_m[u], r)
    assert np.allclose(f.delivered_s[u] - t, 2 * r / 1480.0 + 0.8, atol=1e-12)
    # on the bus: stamped at the measurement, coming after every ping stamped before its delivery
    evs = list(sim.events())
    fixes = [(k, e) for k, e in enumerate(evs) if isinstance(e, PositionFixSample) and e.sensor == "usbl"]
    assert len(fixes) == t.size
    for (k, e), ti, di in zip(fixes, t, f.delivered_s[u], strict=True):
        assert e.stamp_ns == sim.stamp_ns(ti) and e.delivered_ns == sim.stamp_ns(di)
        before = [p.stamp_ns for p in evs[:k] if isinstance(p, SonarPing)]
        after = [p.stamp_ns for p in evs[k:] if isinstance(p, SonarPing)]
        assert before and max(before) > e.stamp_ns  # pings stamped after the fix came before it
        assert max(before) <= e.delivered_ns and (not after or min(after) >= e.delivered_ns)


def test_usbl_noise_sigma_grows_with_slant_range_within_chi2_bound():
    # 1 fix/s over 100 s from a transceiver 50 m off the track: r from about 50 to 130 m
    usbl = UsblSpec(
        interval_s=0.25, transceiver_ne_m=(-30.0, 40.0), sigma_floor_m=0.3, sigma_slant_fraction=0.02
    )
    sim = straight(500)
    knobs = NavigationRealism(position_fixes=True)  # no outliers
    q, n = 0.0, 0
    near = []
    for k in range(6):
        f = simulate_position_fixes(GnssSpec(enabled=False), usbl, sim.origin, sim.trajectory, sim.duration_s,
                                    np.random.default_rng(100 + k), knobs)  # fmt: skip
        assert set(f.sensor) == {"usbl"}
        sigma = 0.3 + 0.02 * slant(sim, f.t_s, (-30.0, 40.0), 2.0)  # σ = a + b·r, r of our own
        assert np.ptp(sigma) > 1.0  # the range does change σ here
        ne = np.column_stack(sim.origin.to_local(f.latitude_deg, f.longitude_deg))
        res = ne - sim.true_state(f.t_s).position_ned[:, :2]
        q += float(np.sum((res / sigma[:, None]) ** 2))
        n += res.size
        near.append(
            np.abs(res[sigma < np.median(sigma)]).mean() / np.abs(res[sigma >= np.median(sigma)]).mean()
        )
    lo, hi = chi2_bound(n)
    assert lo < q < hi, (q, lo, hi, n)
    assert np.mean(near) < 0.9  # the far fixes are noisier than the near ones


def test_usbl_outliers_are_off_by_a_fraction_of_the_slant_range():
    usbl = UsblSpec(interval_s=0.25, sigma_floor_m=0.01, sigma_slant_fraction=0.0)
    sim = straight(500)
    knobs = NavigationRealism(position_fixes=True, usbl_outlier_rate=0.3)
    f = simulate_position_fixes(GnssSpec(enabled=False), usbl, sim.origin, sim.trajectory, sim.duration_s,
                                np.random.default_rng(3), knobs)  # fmt: skip
    n, k = len(f), int(f.outlier.sum())
    assert stats.binom.cdf(k, n, 0.3) > P_TAIL and stats.binom.sf(k - 1, n, 0.3) > P_TAIL
    ne = np.column_stack(sim.origin.to_local(f.latitude_deg, f.longitude_deg))
    off = np.hypot(*(ne - sim.true_state(f.t_s).position_ned[:, :2]).T)
    r = slant(sim, f.t_s)
    assert np.all(off[~f.outlier] < 6 * 0.01 * np.sqrt(2))
    frac = off[f.outlier] / r[f.outlier]
    assert frac.min() > 0.05 - 0.01 and frac.max() < 0.3 + 0.01 and np.ptp(frac) > 0.15


def test_usbl_settings_leave_the_gnss_fix_and_the_other_sensors_alone():
    a = straight(100)
    b = straight(100, usbl={"interval_s": 5.0})
    assert b.position_fixes.sensor[0] == "gnss" and b.position_fixes.sensor.count("usbl") == 4
    assert a.position_fixes.latitude_deg[0] == b.position_fixes.latitude_deg[0]
    assert np.array_equal(a.dvl.velocity_body_mps, b.dvl.velocity_body_mps, equal_nan=True)
    assert np.array_equal(a.attitude.yaw, b.attitude.yaw)


def test_bridge_publishes_nav_position_only_when_the_simulation_has_fixes():
    from schemas.nav import PositionFix
    from services.sensor_bridge.sources import SIM_TOPICS, SimSource

    assert SimSource("wave-basin").topics == SIM_TOPICS
    source = SimSource("survey-usbl")
    assert source.topics == (*SIM_TOPICS, "nav/position")
    sim = source.sim

    class FixesOnly:  # the bridge's mapping of the fixes only: no sonar frame is rendered
        def events(self):
            return sim.position_fixes.events(sim.start_ns)

    source.sim = FixesOnly()
    topics, fixes = zip(*source.messages(), strict=True)
    assert set(topics) == {"nav/position"} and all(isinstance(m, PositionFix) for m in fixes)
    assert [m.sensor for m in fixes] == ["gnss", "usbl"] and [m.header.seq for m in fixes] == [0, 1]
    assert fixes[1].header.stamp_ns == sim.stamp_ns(60.0)
    n, e = sim.origin.to_local(fixes[1].latitude_deg, fixes[1].longitude_deg)
    assert (
        np.hypot(*(np.array([n, e]) - sim.true_state(60.0).position_ned[0, :2]))
        < 6 * fixes[1].horizontal_sigma_m
    )


def test_survey_usbl_scenario_is_the_survey_with_a_fix_a_minute():
    a, b = load_scenario("survey"), load_scenario("survey-usbl")
    assert b.navigation.usbl.interval_s == 60.0 and a.navigation.usbl.interval_s is None
    assert a.trajectory == b.trajectory and a.objects == b.objects and a.navigation.dvl == b.navigation.dvl


# ---------------------------------------------------------------------------- navigation fed the stream


def navigate(sim: Simulation, fixes: bool, **config) -> np.ndarray:
    """Navigation fed the simulated sensors in stamp order and the fixes when they are delivered (late:
    the core lags them); its final (north, east) in the scenario's NED, through its own origin when a fix
    set one (on the Earth), else its local frame (the origin known)."""
    nav = Navigator(NavigatorConfig(**config))
    streams = [getattr(sim, s).events(sim.start_ns) for s in NAV_SENSORS]
    samples = ((e.stamp_ns, e) for e in heapq.merge(*streams, key=lambda e: e.stamp_ns))
    fx = ((e.delivered_ns, e) for e in sim.position_fixes.events(sim.start_ns)) if fixes else iter(())
    outcomes = []
    for _, ev in heapq.merge(samples, fx, key=lambda x: x[0]):
        if isinstance(ev, PositionFixSample):
            outcomes.append(nav.add_position_fix(ev.stamp_ns, ev.latitude_deg, ev.longitude_deg,
                                                 ev.horizontal_sigma_m))  # fmt: skip
        else:
            feed(nav, ev)
    assert not fixes or outcomes == ["origin"] + ["updated"] * (len(outcomes) - 1)
    p = np.asarray(nav.state_at(int(sim.ping_stamps_ns[-1])).position_ned[:2], float)
    if nav.origin is None:
        return p
    lat, lon = nav.origin.to_geodetic(p[0], p[1])
    return np.array(sim.origin.to_local(lat, lon), float)


def test_navigation_with_usbl_fixes_ends_closer_than_dead_reckoning_on_a_biased_run():
    # a straight run with a heading bias drawn with σ 3° (seed 3 draws about -3.0°, checked below): dead
    # reckoning from the known origin drifts across the track by about L·sin(bias)
    realism = {"preset": "realistic", "navigation": {"heading_bias_deg": 3.0}}
    sim = straight(500, usbl={"interval_s": 20.0}, realism=realism, seed=3)
    bias = sim.errors.heading_bias_rad
    assert abs(np.degrees(bias)) > 2.0
    truth = sim.true_state(sim.time_s(int(sim.ping_stamps_ns[-1]))).position_ned[0, :2]
    travelled = np.hypot(*(truth - sim.true_state(0.0).position_ned[0, :2]))
    dr = np.hypot(*(navigate(sim, fixes=False) - truth))
    assert 0.7 * travelled * abs(np.sin(bias)) < dr < 1.3 * travelled * abs(np.sin(bias)) + 0.5
    # the navigator's default error model (a 0.3° compass) believes itself within decimetres, so the
    # fixes (σ 0.4-0.9 m) pull it only part of the way: still closer than dead reckoning
    assert np.hypot(*(navigate(sim, fixes=True) - truth)) < dr
    # told the class of its compass, it follows the fixes: what is left is about the drift since the last
    # fix fused (80 s: 30 m at the bias) plus that fix's error
    fused = np.hypot(*(navigate(sim, fixes=True, heading_bias_sigma_deg=3.0) - truth))
    since_last = 30.0 * abs(np.sin(bias))
    sigma_80 = 0.25 + 0.005 * slant(sim, [80.0])[0]
    assert fused < dr / 2 and fused < since_last + 3 * sigma_80, (fused, dr, since_last, sigma_80)


@pytest.mark.parametrize("seed", [1, 2])
def test_survey_with_gnss_only_is_as_far_off_as_the_surface_fix(seed):
    # no USBL: the origin is the GNSS fix, so the final error on the Earth is the fix's error (σ 2.5 m
    # per axis) carried along plus the dead reckoning's (decimetres over this survey)
    sim = Simulation("survey", seed=seed)
    f = sim.position_fixes
    fix_error = f.measured_ne[0] - f.true_ne[0]
    truth = sim.true_state(sim.time_s(int(sim.ping_stamps_ns[-1]))).position_ned[0, :2]
    end = navigate(sim, fixes=True)
    assert np.hypot(*(end - truth - fix_error)) < 0.5
