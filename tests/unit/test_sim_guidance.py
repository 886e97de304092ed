"""The simulated vehicle flying mission commands (sim/guidance.py): Dubins paths, legs, limits, and the
simulation's sensors after a replan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common.camera import CameraModel, footprint_points
from services.sensor_bridge.sim import SeafloorModel, Trajectory
from services.sensor_bridge.sim.guidance import FlyCommand, Guidance, dubins_path, goto_path, path_length
from services.sensor_bridge.sim.scenario import TrajectorySpec, VehicleSpec
from services.sensor_bridge.sim.simulation import Simulation
from services.sensor_bridge.sim.trajectory import path_horizontal

FLOOR = SeafloorModel(depth_m=20.0, slope_north=0.02, slope_east=-0.01)


def _end_pose(path):
    s = path_length(path)
    pos, psi, _ = path_horizontal(path, np.array([s]))
    return pos[0], float(psi[0])


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("seed", range(40))
def test_dubins_reaches_the_pose_and_is_no_longer_than_a_known_feasible_path(seed):
    rng = np.random.default_rng(seed)
    R = rng.uniform(1.0, 10.0)
    p0, p1 = rng.uniform(-30, 30, 2), rng.uniform(-30, 30, 2)
    psi0, psi1 = rng.uniform(-math.pi, math.pi, 2)
    path = dubins_path(p0, psi0, p1, psi1, R)
    end, psi = _end_pose(path)
    assert np.allclose(end, p1, atol=1e-6)
    assert abs(_wrap(psi - psi1)) < 1e-9
    # continuity between segments: each starts where the previous ends, with its heading
    for a, b in zip(path, path[1:], strict=False):
        pa, ha, _ = path_horizontal([a], np.array([a.s0_m + a.length_m]))
        assert np.allclose(pa[0], b.start_ne, atol=1e-9) and abs(_wrap(ha[0] - b.heading0_rad)) < 1e-9
    # never shorter than the straight line, never longer than a feasible detour: turn to face p1 on
    # the spot's circle, fly there, turn to psi1 (≤ 2·2πR + chord + 2·2R for the circles' offsets)
    chord = float(np.hypot(*(p1 - p0)))
    assert chord - 1e-9 <= path_length(path) <= chord + 4 * math.pi * R + 4 * R


def test_dubins_known_lengths():
    R = 5.0
    # straight ahead: the line itself
    assert path_length(dubins_path([0, 0], 0.0, [20, 0], 0.0, R)) == pytest.approx(20.0)
    # a U-turn onto the parallel line 2R to starboard: half a circle
    assert path_length(dubins_path([0, 0], 0.0, [0, 2 * R], math.pi, R)) == pytest.approx(math.pi * R)


def test_goto_flies_straight_over_the_target():
    R = 4.0
    for target in ([20.0, 15.0], [-10.0, 3.0], [0.5, 6.0], [2.0, 0.5]):
        path = goto_path(np.zeros(2), 0.0, np.array(target), R)
        s = np.linspace(0, path_length(path) + 10, 4000)
        pos, _, _ = path_horizontal(path, s)
        assert np.hypot(*(pos - target).T).min() < 1e-2, target


def _trajectory(**vehicle):
    spec = TrajectorySpec(speed_mps=1.0, altitude_m=4.0, waypoints=[[0, 0], [200, 0]], yaw_rate_deg_s=12.0)
    return Trajectory(spec, VehicleSpec(**vehicle), FLOOR, duration_s=100.0)


def test_a_replan_is_continuous_and_its_legs_are_exact_derivatives():
    traj = _trajectory()
    g = Guidance(traj)
    g.fly(10.0, FlyCommand("goto", (25.0, 12.0), 2.0))
    g.fly(40.0, FlyCommand("resume_survey", None, 4.0))
    for t0 in (10.0, 40.0):
        a, b = traj.state(np.array([t0 - 1e-7])), traj.state(np.array([t0 + 1e-7]))
        assert np.abs(a.position_ned - b.position_ned).max() < 1e-5
        assert abs(_wrap(a.yaw[0] - b.yaw[0])) < 1e-5
        assert np.abs(a.velocity_ned[:, :2] - b.velocity_ned[:, :2]).max() < 1e-5
    t = np.linspace(10.5, 99.5, 500)
    t = t[(np.abs(t - 40.0) > 0.01)]
    dt = 1e-4
    fd = (traj.state(t + dt).position_ned - traj.state(t - dt).position_ned) / (2 * dt)
    st = traj.state(t)
    ramp_kink = np.abs(fd[:, 2] - st.velocity_ned[:, 2]) > 1e-4  # the ramps' start and end only
    assert ramp_kink.sum() <= 4
    assert np.abs(fd[:, :2] - st.velocity_ned[:, :2]).max() < 1e-5
    assert np.allclose(np.hypot(st.velocity_ned[:, 0], st.velocity_ned[:, 1]), 1.0)


def test_limits_climb_dive_and_minimum_altitude():
    traj = _trajectory(dive_rate_mps=0.25, climb_rate_mps=0.5, min_altitude_m=1.2, heave_amplitude_m=0.0)
    g = Guidance(traj)
    g.fly(5.0, FlyCommand("goto", (60.0, 0.0), 0.5))  # below the minimum: flown at it
    st = traj.state(np.array([5.0, 9.0, 30.0]))
    assert st.altitude_m[0] == pytest.approx(4.0)
    assert st.altitude_m[1] == pytest.approx(4.0 - 0.25 * 4.0)
    assert st.altitude_m[2] == pytest.approx(1.2)
    g.fly(30.0, FlyCommand("resume_survey", None, 4.0))
    assert traj.state(np.array([32.0])).altitude_m[0] == pytest.approx(1.2 + 0.5 * 2.0)
    t = np.linspace(0, 100, 2001)
    assert traj.state(t).altitude_m.min() >= 1.2 - 1e-9
    assert np.abs(np.rad2deg(traj.state(t).euler_rates[:, 2])).max() <= 12.0 + 1.0  # turn rate + wobble


def test_resume_rejoins_the_survey_where_it_was_left():
    traj = _trajectory(yaw_amplitude_deg=0.0)
    g = Guidance(traj, rejoin="left")
    g.fly(20.0, FlyCommand("goto", (30.0, 10.0), 2.0))
    assert g.survey_left_s == pytest.approx(20.0)
    leg = g.fly(45.0, FlyCommand("resume_survey", None, 4.0))
    join_t = leg.t0_s + leg.survey_from_m / 1.0
    st = traj.state(np.array([join_t, join_t + 10.0]))
    assert np.allclose(st.position_ned[:, :2], [[20.0, 0.0], [30.0, 0.0]], atol=1e-6)
    assert traj.survey_s(join_t + 10.0) == pytest.approx(30.0)
    assert traj.survey_s(30.0) is None


def test_an_inspection_pattern_images_the_whole_area():
    traj = _trajectory(roll_amplitude_deg=0.0, pitch_amplitude_deg=0.0, heave_amplitude_m=0.0)
    cam = CameraModel()
    g = Guidance(traj, cam)
    centre, extent = np.array([40.0, 1.0]), (3.0, 4.0)
    g.fly(5.0, FlyCommand("goto", tuple(centre), 1.5))
    # inspect when over the area's near edge, as the trigger's arrival radius would
    t_arrive = 5.0 + 40.0 - 5.0 - 2.0
    g.fly(t_arrive, FlyCommand("inspect", tuple(centre), 1.5, extent))
    t = np.arange(t_arrive, 400.0, 0.1)
    st = traj.state(t)
    box = [centre[0] - 1.5, centre[0] + 1.5, centre[1] - 2.0, centre[1] + 2.0]
    pts = footprint_points(np.array(box), 0.05)
    seen = cam.imaged(pts, st.position_ned[:, :2], st.yaw, st.altitude_m)
    assert seen.mean() == 1.0
    # a camera swath at 1.5 m is 1.73 m: a 4 m wide area takes several lines
    assert len(traj.legs[-1].segments) > 3


def test_the_camera_sees_nothing_beyond_its_visibility():
    cam = CameraModel(visibility_m=2.0)
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.8], [0.0, 2.0]])
    assert cam.imaged(pts, np.array([[0.0, 0.0]]), 0.0, 1.5).tolist() == [True, True, True, False]
    assert not cam.imaged(pts, np.array([[0.0, 0.0]]), 0.0, 2.5).any()
    # turned with the heading: the long side across the vehicle
    east = cam.imaged(np.array([[0.0, 0.8]]), np.array([[0.0, 0.0]]), math.pi / 2, 1.5)
    assert not east[0]  # along the vehicle the half-extent is 1.5·tan(22.5°) = 0.62 m


def test_the_sensors_before_a_replan_stay_as_they_were_and_events_go_on():
    sim = Simulation("survey", realism="realistic")
    base = Simulation("survey", realism="realistic")
    seen = []
    flew = False
    for ev in sim.events():
        seen.append(ev)
        if not flew and sim.last_time_s(ev) > 12.0:
            flew = sim.fly(sim.last_time_s(ev), FlyCommand("goto", (20.0, 8.0), 1.5))
        if sim.last_time_s(ev) > 25.0:
            break
    assert flew
    t_fly = sim.flown[0][0]
    keys = [
        ((getattr(e, "delivered_ns", None) or e.stamp_ns), type(e).__name__, getattr(e, "seq", 0))
        for e in seen
    ]
    assert keys == sorted(keys, key=lambda k: k[0]) and len(set(keys)) == len(keys)
    before = base.dvl.t_s <= t_fly
    assert np.array_equal(sim.dvl.velocity_body_mps[before], base.dvl.velocity_body_mps[before])
    after = sim.dvl.t_s > t_fly + 5.0
    assert not np.allclose(sim.dvl.velocity_body_mps[after], base.dvl.velocity_body_mps[after])
    n_pings = sum(type(e).__name__ == "SonarPing" for e in seen)
    assert n_pings == int(np.sum(sim.ping_times_s <= sim.last_time_s(seen[-1]) + 1e-9))


def test_resume_ahead_takes_the_survey_up_beyond_the_vehicle():
    traj = _trajectory(yaw_amplitude_deg=0.0)
    g = Guidance(traj)
    g.fly(20.0, FlyCommand("goto", (30.0, 3.0), 2.0))
    leg = g.fly(35.0, FlyCommand("resume_survey", None, 4.0))
    pos, _, _, _ = traj.path_pose(35.0)
    join_t = leg.t0_s + leg.survey_from_m
    st = traj.state(np.array([join_t]))
    # on the survey line (east 0) ahead of the point abreast of where it was, by 0.5 to 3 turn radii
    assert abs(st.position_ned[0, 1]) < 1e-6
    lead = st.position_ned[0, 0] - pos[0]
    assert 0.5 * g.radius_m - 0.3 <= lead <= 3 * g.radius_m + 0.3
    assert g.survey_skipped_m == pytest.approx(st.position_ned[0, 0] - 20.0, abs=1e-6)
    # and far sooner than going back to where it left
    back = Guidance(_trajectory(yaw_amplitude_deg=0.0), rejoin="left")
    back.fly(20.0, FlyCommand("goto", (30.0, 3.0), 2.0))
    assert back.fly(35.0, FlyCommand("resume_survey", None, 4.0)).survey_from_m > leg.survey_from_m + 10


def test_resume_ahead_of_a_vehicle_on_its_line_needs_no_loop():
    traj = _trajectory(yaw_amplitude_deg=0.0)
    g = Guidance(traj)
    g.fly(20.0, FlyCommand("goto", (40.0, 0.1), 2.0))  # straight on over a target on the line
    leg = g.fly(25.0, FlyCommand("resume_survey", None, 4.0))
    # the join is half a turn radius ahead: the path there barely turns
    assert leg.survey_s0_m == pytest.approx(25.0 + 0.5 * g.radius_m, abs=0.3)
    assert sum(s.length_m / s.radius_m for s in leg.segments[:3] if s.kind == "arc") < 0.5


def test_a_hold_circles_where_it_was_commanded_and_the_survey_resumes_where_it_was_left():
    """hold: circles of the turn radius (1 m/s at 12°/s: R = 4.77 m) to starboard from the pose it was
    commanded at, at the commanded altitude, turning no faster than the vehicle can; resume_survey then
    takes the line up where the hold left it."""
    traj = _trajectory(yaw_amplitude_deg=0.0, heave_amplitude_m=0.0)
    g = Guidance(traj, rejoin="left")
    R = 1.0 / math.radians(12.0)
    leg = g.fly(20.0, FlyCommand("hold", (20.0, 0.0), 3.0))
    assert leg is not None and leg.kind == "hold" and g.survey_left_s == pytest.approx(20.0)
    t = np.linspace(20.0, 80.0, 601)
    st = traj.state(t)
    centre = np.array([20.0, R])  # heading north, circling to starboard (east)
    assert np.allclose(np.hypot(*(st.position_ned[:, :2] - centre).T), R, atol=1e-6)
    assert np.abs(np.rad2deg(st.euler_rates[:, 2])).max() <= 12.0 + 1e-6
    period = 2 * math.pi * R  # s at 1 m/s: back where it began
    assert np.allclose(traj.state(np.array([20.0 + period])).position_ned[0, :2], [20.0, 0.0], atol=1e-6)
    assert traj.state(np.array([20.0 + 1.0 / 0.3 + 1.0])).altitude_m[0] == pytest.approx(3.0)  # 0.3 m/s dive
    assert traj.survey_s(50.0) is None  # off the survey while holding
    back = g.fly(80.0, FlyCommand("resume_survey", None, 4.0))
    join_t = back.t0_s + back.survey_from_m / 1.0
    assert np.allclose(traj.state(np.array([join_t])).position_ned[0, :2], [20.0, 0.0], atol=1e-6)
    assert traj.survey_s(join_t + 5.0) == pytest.approx(25.0)


def test_a_command_on_the_way_back_keeps_where_the_survey_is_to_be_taken_up():
    """A goto that comes while a resume_survey is still flying back (not yet on the line) leaves the
    survey where that resume was going to rejoin it: the next resume goes there, not to the survey's
    start (issue 19's note: a closed-loop survey went back 25 m to where it had begun)."""
    traj = _trajectory(yaw_amplitude_deg=0.0)
    g = Guidance(traj, rejoin="left")
    g.fly(20.0, FlyCommand("goto", (30.0, 10.0), 2.0))
    first = g.fly(40.0, FlyCommand("resume_survey", None, 4.0))
    assert traj.survey_s(41.0) is None  # still on its way back at 41 s
    g.fly(41.0, FlyCommand("goto", (35.0, -8.0), 2.0))
    assert g.survey_left_s == pytest.approx(20.0) == pytest.approx(first.survey_s0_m)
    again = g.fly(60.0, FlyCommand("resume_survey", None, 4.0))
    assert again.survey_s0_m == pytest.approx(20.0)
    join_t = again.t0_s + again.survey_from_m / 1.0
    assert np.allclose(traj.state(np.array([join_t])).position_ned[0, :2], [20.0, 0.0], atol=1e-6)
