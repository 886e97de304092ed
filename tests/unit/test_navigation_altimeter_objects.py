"""The altimeter's altitude over objects: without a DVL, an altimeter's range (to the first echo along
body z, seafloor or object, as sim/navsensors.py and a real one measure it) goes into a tracked seafloor
plane (services.navigation.core.Navigator.add_altitude), so the published altitude stays the seafloor's.

A synthetic world, derived here independently of the navigator: a vehicle at constant depth going north
at constant speed (GroundVelocity in the earth frame), a depth sensor, an attitude; the seafloor is
``z = depth + slope·n`` plus steps and flat-topped boxes; the altimeter's range is the exact distance
along body z (world direction ``R·e_z``) to that floor. The navigator's raw model (the behaviour before
the tracker) runs on the same samples as the control that shows the worlds do test something.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.navigation.core import Navigator, NavigatorConfig

NS = 1_000_000_000
RATE_HZ = 10.0  # every sensor at 10 Hz (an ARIS file's frame rate is of this order)


def body_z_world(roll: float, pitch: float) -> np.ndarray:
    """World NED direction of body z for ZYX angles (yaw 0): third column of Ry(θ)·Rx(φ), written out:
    Rx(φ)·e_z = (0, -sin φ, cos φ); Ry(θ)·(x, y, z) = (x cos θ + z sin θ, y, -x sin θ + z cos θ)."""
    return np.array([math.cos(roll) * math.sin(pitch), -math.sin(roll), math.cos(roll) * math.cos(pitch)])


@dataclass
class World:
    """Seafloor depth ``depth + slope_n·n`` (m, NED z) plus ``steps`` ``(n_from, dz)`` (the floor from
    ``n_from`` on moves by dz, negative: up) and flat boxes ``(n0, n1, height)`` across the track."""

    depth: float = 11.6
    slope_n: float = 0.0
    steps: list[tuple[float, float]] = field(default_factory=list)
    boxes: list[tuple[float, float, float]] = field(default_factory=list)
    depth_vehicle: float = 10.0
    speed: float = 1.0

    def floor(self, n: float) -> float:
        z = self.depth + self.slope_n * n
        return z + sum(dz for n0, dz in self.steps if n >= n0)

    def top(self, n: float) -> float:
        """The first surface straight below (n): a box's top or the floor."""
        z = self.floor(n)
        for n0, n1, h in self.boxes:
            if n0 <= n <= n1:
                z = min(z, self.floor(n) - h)
        return z

    def altimeter_range(self, n: float, roll: float, pitch: float) -> float:
        """Range along body z from (n, 0, depth_vehicle) to the first surface, ``r = (z_top - z_v)/u_z``
        with u the body z in the world: exact where the surface is level across the ray's footprint (the
        tilt test's flat floor) or the ray vertical (the level vehicle of the slope and box tests)."""
        u = body_z_world(roll, pitch)
        return (self.top(n) - self.depth_vehicle) / u[2]


def run(
    world: World,
    duration_s: float,
    *,
    altimeter_sigma: float = 0.0,
    depth_sigma: float = 0.0,
    roll=lambda t: 0.0,
    pitch=lambda t: 0.0,
    depth_sensor: bool = True,
    velocity: bool = True,
    seed: int = 1,
    **cfg,
):
    """Feed the world to a navigator; returns (navigator, [(north, true altitude, state)], ranges)."""
    nav = Navigator(NavigatorConfig(**cfg))
    rng = np.random.default_rng(seed)
    out, ranges = [], []
    t0 = 1_700_000_000 * NS
    n_samples = int(duration_s * RATE_HZ)
    for k in range(n_samples):
        ts = k / RATE_HZ
        t = t0 + int(round(ts * NS))
        n = world.speed * ts
        phi, theta = roll(ts), pitch(ts)
        nav.add_attitude(t, phi, theta, 0.0)
        if velocity:
            nav.add_ground_velocity(t, (world.speed, 0.0, 0.0), frame="earth")
        if depth_sensor:
            nav.add_depth(t, world.depth_vehicle + depth_sigma * rng.standard_normal())
        r = world.altimeter_range(n, phi, theta) + altimeter_sigma * rng.standard_normal()
        ranges.append(r)
        nav.add_altitude(t, r, altimeter_sigma or None)
        out.append((n, world.floor(n) - world.depth_vehicle, nav.state_at(t)))
    return nav, out, ranges


def test_a_box_on_the_track_leaves_the_altitude_that_of_the_floor():
    # 1.6 m over a flat floor, a 0.5 m box 0.8 m long (the ARIS pass's box-mid) at 20 m: the readings drop
    # by 0.5 m over it; the altitude must stay the floor's 1.6 m within the altimeter's σ
    world = World(boxes=[(20.0, 20.8, 0.5)])
    sigma = 0.02
    nav, out, ranges = run(world, 40.0, altimeter_sigma=sigma, depth_sigma=0.01)
    over = [(n, h, s) for n, h, s in out if 20.0 <= n <= 20.8]
    assert len(over) >= 7
    raw_over = [r for (n, _, _), r in zip(out, ranges, strict=True) if 20.0 <= n <= 20.8]
    assert max(raw_over) < 1.6 - 0.4  # the world does put the box under the altimeter
    err = np.array([s.altitude_m - h for n, h, s in over])
    assert all(s.altitude_source == "altimeter" for _, _, s in over)
    # per state: the depth sensor's 1 cm sample noise and the plane's (averaged over ~200 readings)
    assert np.sqrt(np.mean(err**2)) < sigma, err
    assert np.max(np.abs(err)) < 3 * sigma, err
    assert nav.events["altimeter_on_object"] == len(over)
    assert nav.events["altimeter_floor_restarted"] == 0
    # σ reported: the plane's and the depth sensor's noise (altimeter_depth_noise_sigma_m, 2 cm), and it
    # covers the errors seen; never the raw's None
    sig = np.array([s.altitude_sigma_m for _, _, s in over])
    assert np.all((sig >= 0.02) & (sig < 0.05)), sig
    assert np.sqrt(np.mean(err**2)) < np.mean(sig)
    # the control: the raw model publishes the box's top
    _, raw, _ = run(world, 40.0, altimeter_sigma=sigma, depth_sigma=0.01, altimeter_model="raw")
    assert min(s.altitude_m for n, _, s in raw if 20.0 <= n <= 20.8) < 1.2


def test_a_five_percent_upslope_is_followed():
    # z_floor(n) = 11.6 - 0.05 n, vehicle at 10 m: the altitude is 1.6 - 0.05 n (closed form), 3.2 m
    # lost over 64 s at 1 m/s; nothing is an object
    world = World(slope_n=-0.05)
    nav, out, _ = run(world, 24.0, altimeter_sigma=0.02, depth_sigma=0.01)
    late = [(n, h, s) for n, h, s in out if n >= 5.0]
    for n, h, s in late:
        assert abs(h - (1.6 - 0.05 * n)) < 1e-9  # the world is the closed form
        assert abs(s.altitude_m - h) < 0.05, (n, h, s.altitude_m)
    err = np.array([s.altitude_m - h for _, h, s in late])
    assert abs(np.mean(err)) < 0.01  # no lag left once the slope is learnt
    assert nav.events["altimeter_on_object"] <= 1  # a 4 σ gate: a rare outlier at most


def test_a_ledge_is_followed_after_the_documented_distance():
    # the floor steps up at 30 m and stays. For a first stretch longer than every object the stack must
    # see (DESIGN.md: up to 1.2 m; 3 m here) the rise is taken for an object (the old floor's 1.6 m); it
    # is followed at the latest altimeter_max_object_m (10 m) on: sooner where the plane's own σ, grown
    # while coasting, opens the gate to the rise (0.3 m: no restart), by the forced restart for a rise
    # the gate would not believe within 10 m (0.6 m, 1.0 m)
    cfg = NavigatorConfig()
    d_obj = cfg.altimeter_max_object_m
    for rise, restarts in ((0.3, 0), (0.6, 1), (1.0, 1)):
        world = World(steps=[(30.0, -rise)])
        nav, out, _ = run(world, 60.0, altimeter_sigma=0.02, depth_sigma=0.01)
        before = [s.altitude_m for n, _, s in out if 30.1 <= n <= 33.0]
        after = [s.altitude_m for n, _, s in out if n >= 30.0 + d_obj + 1.0]
        assert before and after
        assert max(abs(a - 1.6) for a in before) < 0.06, rise
        assert max(abs(a - (1.6 - rise)) for a in after) < 0.06, rise
        assert nav.events["altimeter_floor_restarted"] == restarts, rise
    # and a floor that drops away 0.6 m: once altimeter_below_samples agreeing readings spanning
    # altimeter_below_s are below it (6 readings at 10 Hz: 0.5 s), the plane follows it
    world = World(steps=[(30.0, 0.6)])
    m = max(cfg.altimeter_below_samples, math.ceil(cfg.altimeter_below_s * RATE_HZ) + 1)
    assert m == 6
    nav, out, _ = run(world, 40.0, altimeter_sigma=0.02, depth_sigma=0.01)
    after = [s.altitude_m for n, _, s in out if n >= 30.0 + m / RATE_HZ * world.speed + 0.05]
    assert max(abs(a - 2.2) for a in after) < 0.06
    assert nav.events["altimeter_floor_reacquired"] == 1
    assert nav.events["altimeter_below_floor"] == m - 1


def test_a_wrong_echo_interpolated_over_frames_is_a_ramp_and_does_not_restart_the_plane():
    # what an ARIS file's header made of one wrong echo (3.1 m over a 1.55 m floor), sampled at the frame
    # rate from a slower altimeter: a ramp up to it and back (realistic ARIS pass, seed 3). The old
    # count-only rule restarted the plane at 2.71 m on the third reading
    ramp = [1.852, 2.280, 2.708, 3.106, 2.692, 2.277, 1.863]
    nav = Navigator()
    t0 = 1_700_000_000 * NS
    for k in range(200):
        t = t0 + k * NS // 15
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_ground_velocity(t, (1.0, 0.0, 0.0), frame="earth")
        nav.add_depth(t, 10.0)
        nav.add_altitude(t, ramp[k - 100] if 100 <= k < 100 + len(ramp) else 1.55)
        if 100 <= k < 100 + len(ramp):
            assert abs(nav.state_at(t).altitude_m - 1.55) < 0.01
    assert nav.events["altimeter_below_floor"] == len(ramp)
    assert nav.events["altimeter_floor_reacquired"] == 0
    assert nav.events["altimeter_on_object"] == 0
    assert abs(nav.state_at(t).altitude_m - 1.55) < 0.01


def test_a_second_bottom_echo_that_agrees_with_itself_must_last_before_the_plane_restarts():
    # twice the range for 4 readings in a row at 10 Hz (0.3 s < altimeter_below_s): left out
    nav = Navigator()
    t0 = 1_700_000_000 * NS
    for k in range(200):
        t = t0 + k * NS // 10
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_ground_velocity(t, (1.0, 0.0, 0.0), frame="earth")
        nav.add_depth(t, 10.0)
        nav.add_altitude(t, 3.2 if 150 <= k < 154 else 1.6)
    assert nav.events["altimeter_below_floor"] == 4
    assert nav.events["altimeter_floor_reacquired"] == 0
    assert abs(nav.state_at(t).altitude_m - 1.6) < 0.01


def test_one_wrong_echo_far_below_does_not_move_the_plane():
    # a second bottom echo (twice the range, sim/navsensors.py's outlier) once: left out
    world = World()
    nav = Navigator()
    t0 = 1_700_000_000 * NS
    for k in range(200):
        t = t0 + k * NS // 10
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_ground_velocity(t, (1.0, 0.0, 0.0), frame="earth")
        nav.add_depth(t, 10.0)
        nav.add_altitude(t, 3.2 if k == 150 else 1.6)
        if k == 150:
            assert abs(nav.state_at(t).altitude_m - 1.6) < 0.01
    assert nav.events["altimeter_below_floor"] == 1
    assert nav.events["altimeter_floor_reacquired"] == 0
    del world


def test_tilt_of_body_z_is_taken_out():
    # roll ±5° (6 s period) and pitch 4°: over a flat floor h below, body z meets the floor at
    # r = h / (cos φ cos θ) (u_z of body_z_world), so the altitude is r·cos φ cos θ = h, not r
    world = World()
    nav, out, ranges = run(
        world, 20.0, roll=lambda t: math.radians(5.0) * math.sin(2 * math.pi * t / 6.0),
        pitch=lambda t: math.radians(4.0),
    )  # fmt: skip
    slanted = [(r, s) for r, (_, _, s) in zip(ranges, out, strict=True) if r - 1.6 > 0.008]
    assert len(slanted) > 20  # the control: the raw range is up to 1 cm long
    for _, _, s in out[5:]:
        assert abs(s.altitude_m - 1.6) < 1e-3, s.altitude_m
    # an independent check of the derivation: R·e_z from the ZYX rotation the navigator publishes
    s = out[37][2]
    u = s.R_world_body @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(u, body_z_world(s.roll, s.pitch), atol=1e-12)


def test_without_a_depth_sensor_or_a_velocity_the_raw_range_is_kept():
    world = World(boxes=[(20.0, 20.8, 0.5)])
    for kwargs, why in (({"depth_sensor": False}, "no_depth"), ({"velocity": False}, "no_position")):
        nav, out, ranges = run(world, 30.0, altimeter_sigma=0.02, **kwargs)
        for (_, _, s), r in zip(out, ranges, strict=True):
            if s.altitude_m is not None:
                assert s.altitude_m == r
                assert s.altitude_sigma_m is None
        assert nav.events[f"altimeter_raw:{why}"] == len(out)


def test_with_a_locked_dvl_its_beams_come_first_and_the_altimeter_plane_runs_beside():
    # a level vehicle 1.6 m over a flat floor, a DVL's four 30° beams (slant range h / cos 30°, their
    # footprints 0.92 m off nadir, beside the 0.8 m box under the altimeter) and the altimeter over the box
    world = World(boxes=[(20.0, 20.8, 0.5)])
    c, s30 = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    dirs = [(s30 * math.cos(a), s30 * math.sin(a), c) for a in np.radians([45.0, 135.0, 225.0, 315.0])]
    nav = Navigator()
    t0 = 1_700_000_000 * NS
    for k in range(300):
        t = t0 + k * NS // 10
        n = world.speed * k / RATE_HZ
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_dvl(t, (world.speed, 0.0, 0.0), True, frame="body",
                    beam_ranges=[1.6 / c] * 4, beam_directions_body=dirs)  # fmt: skip
        nav.add_depth(t, world.depth_vehicle)
        nav.add_altitude(t, world.altimeter_range(n, 0.0, 0.0))
        st = nav.state_at(t)
        assert st.altitude_source == "dvl"
        assert abs(st.altitude_m - 1.6) < 0.01, (n, st.altitude_m)
    assert nav.events["altimeter_on_object"] == 9  # n = 20.0 ... 20.8 at 0.1 m: the box, left out
    # the beams lost (no bottom in range) for longer than aux_tolerance_s: the altimeter's own plane,
    # run all along, gives the floor's altitude at once, also over a second box
    world.boxes.append((31.0, 31.8, 0.5))
    for k in range(300, 330):
        t = t0 + k * NS // 10
        n = world.speed * k / RATE_HZ
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_dvl(t, (world.speed, 0.0, 0.0), True, frame="body",
                    beam_ranges=[math.nan] * 4, beam_directions_body=dirs)  # fmt: skip
        nav.add_depth(t, world.depth_vehicle)
        nav.add_altitude(t, world.altimeter_range(n, 0.0, 0.0))
        st = nav.state_at(t)
        if k >= 311:  # aux_tolerance_s (1 s) after the last DVL altitude
            assert st.altitude_source == "altimeter"
            assert abs(st.altitude_m - 1.6) < 0.01, (n, st.altitude_m)
    assert nav.events["altimeter_on_object"] == 18


def test_a_sigma_beyond_the_altimeters_range_is_refused_by_name():
    # the fuzz suite's find: a schema-valid Altitude (sigma_m >= 0, no upper bound) of sigma 1e200 reached
    # the plane's variance, and squared it overflowed a float inside the handler
    import pytest

    from services.navigation.core import NavInputError

    world = World()
    nav, _, _ = run(world, 2.0, altimeter_sigma=0.02, depth_sigma=0.01)
    t = 1_700_000_000 * NS + 3 * NS
    with pytest.raises(NavInputError, match="sigma_m"):
        nav.add_altitude(t, 1.6, 1e200)
    nav.add_altitude(t, 1.6, 0.02)  # the stream goes on
