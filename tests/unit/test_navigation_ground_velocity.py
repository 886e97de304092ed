"""Dead reckoning from a GroundVelocity (INS, speed log, a recording's own velocity), without a DVL.

Every expected position is a closed-form integral of the commanded motion, not the navigator's output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.navigation.core import Navigator, NavigatorConfig, NavInputError

T0 = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z
S = 1_000_000_000
ATT_NS = 50_000_000  # attitude at 20 Hz
VEL_NS = 200_000_000  # velocity at 5 Hz


def _run(nav: Navigator, seconds: float, yaw, pitch, velocity, frame: str, cov=None) -> None:
    """Attitude at 20 Hz and a GroundVelocity at 5 Hz over ``seconds``; ``yaw(t)``, ``pitch(t)`` (rad),
    ``velocity(t)`` (3,) in ``frame``, all functions of the time since T0 (s)."""
    for i in range(int(seconds * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, pitch(t), yaw(t))
        if t_ns % VEL_NS == 0:
            assert nav.add_ground_velocity(T0 + t_ns, velocity(t), frame=frame, velocity_cov=cov) is True


def test_earth_frame_straight_run_is_the_integral_of_the_velocity():
    """A constant earth-frame velocity (north, east and a descent): p(t) = v·t, exactly."""
    v = np.array([0.8, -0.6, 0.05])
    nav = Navigator(NavigatorConfig())
    _run(nav, 20.0, lambda t: 0.7, lambda t: 0.0, lambda t: v, "earth", cov=np.eye(3) * 1e-6)
    for t in (0.3, 5.0, 12.55, 19.9):
        s = nav.state_at(T0 + int(t * S))
        assert s.valid and s.velocity_valid and s.velocity_source == "velocity", s.invalid_reason
        np.testing.assert_allclose(s.position_ned, v * t, atol=1e-4)
        # the body velocity is the earth velocity seen from a body yawed 0.7 rad: Rz(0.7)ᵀ·v
        c, sn = math.cos(0.7), math.sin(0.7)
        np.testing.assert_allclose(
            s.velocity_body, [c * v[0] + sn * v[1], -sn * v[0] + c * v[1], v[2]], atol=1e-5
        )
        assert not s.bottom_lock and s.altitude_m is None and s.altitude_source == "none"
    assert nav.accepted["velocity"] == 101 and not nav.rejections


def test_body_frame_velocity_through_a_constant_rate_turn_is_the_circle():
    """Body velocity (u, 0, 0) while the yaw turns at ω: the path is the circle of radius u/ω,
    n = (u/ω)·sin(ωt), e = (u/ω)·(1 - cos(ωt)). The trapezoid of world velocities between 5 Hz nodes
    errs by u·ω²·Δt³/12 a step (3e-4 m over 100 steps here)."""
    u, w = 1.2, 0.1
    nav = Navigator(NavigatorConfig())
    _run(nav, 20.0, lambda t: w * t, lambda t: 0.0, lambda t: [u, 0.0, 0.0], "body")
    r = u / w
    for t in (1.0, 7.3, 15.0, 19.95):
        s = nav.state_at(T0 + int(t * S))
        assert s.valid and s.velocity_source == "velocity"
        np.testing.assert_allclose(
            s.position_ned[:2], [r * math.sin(w * t), r * (1 - math.cos(w * t))], atol=2e-3
        )
        assert s.distance_travelled_m == pytest.approx(u * t, abs=2e-3)


def test_body_velocity_with_pitch_climbs_and_has_no_lever_arm():
    """Nose up θ, body velocity (u, 0, 0): world velocity (u·cosθ, 0, -u·sinθ). A DVL lever arm in the
    settings does not touch a GroundVelocity (the velocity is of the body origin) even while rotating."""
    u, th = 1.0, 0.2
    cfg = NavigatorConfig(dvl_lever_arm_m=(1.0, 0.5, 0.8))
    nav = Navigator(cfg)
    _run(nav, 10.0, lambda t: 0.3 * math.sin(t), lambda t: th, lambda t: [u, 0.0, 0.0], "body")
    s = nav.state_at(T0 + 10 * S - VEL_NS)
    t = 10.0 - 0.2
    # the horizontal path length and the climb are independent of the yaw's wander
    assert s.position_ned[2] == pytest.approx(-u * math.sin(th) * t, abs=1e-3)
    assert s.distance_travelled_m == pytest.approx(u * t, abs=2e-3)


def test_default_covariance_is_the_configured_sigma():
    nav = Navigator(NavigatorConfig(ground_velocity_sigma_mps=0.2))
    _run(nav, 0.0, lambda t: 0.0, lambda t: 0.0, lambda t: [1.0, 0.0, 0.0], "body")
    s = nav.state_at(T0)
    # the first sample fused against an unknown velocity (σ max_speed_mps = 5): P = (1/25 + 1/0.04)⁻¹
    expected = 1.0 / (1.0 / 25.0 + 1.0 / 0.04)
    assert s.velocity_cov[0, 0] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "reason", "field"),
    [
        ({"velocity": [math.nan, 0.0, 0.0]}, "non_finite", "velocity"),
        ({"velocity": [1.0, 0.0]}, "bad_shape", "velocity"),
        ({"velocity": [9.0, 0.0, 0.0]}, "out_of_range", "velocity"),
        ({"frame": "instrument"}, "bad_value", "frame"),
        ({"velocity_cov": np.full((3, 3), math.inf)}, "bad_shape", "velocity_cov"),
        ({"velocity_cov": -np.eye(3)}, "bad_value", "velocity_cov"),
    ],
)
def test_a_bad_ground_velocity_is_rejected_counted_and_changes_nothing(kwargs, reason, field):
    nav = Navigator(NavigatorConfig())
    _run(nav, 2.0, lambda t: 0.0, lambda t: 0.0, lambda t: [1.0, 0.0, 0.0], "body")
    before = nav.state_at(T0 + 2 * S + VEL_NS)
    args = {"velocity": [0.0, 1.0, 0.0], "frame": "body", "velocity_cov": None} | kwargs
    with pytest.raises(NavInputError) as e:
        nav.add_ground_velocity(T0 + 2 * S + VEL_NS, args["velocity"], args["frame"], args["velocity_cov"])
    assert (e.value.stream, e.value.reason, e.value.field) == ("velocity", reason, field)
    assert nav.rejections_by_stream[("velocity", reason)] == 1
    after = nav.state_at(T0 + 2 * S + VEL_NS)
    np.testing.assert_array_equal(after.position_ned, before.position_ned)


def test_duplicate_and_behind_chain_stamps_are_rejected():
    nav = Navigator(NavigatorConfig())
    _run(nav, 2.0, lambda t: 0.0, lambda t: 0.0, lambda t: [1.0, 0.0, 0.0], "body")
    with pytest.raises(NavInputError) as e:
        nav.add_ground_velocity(T0 + 2 * S, [1.0, 0.0, 0.0])
    assert e.value.reason == "duplicate_stamp"
    # a fix put a node at 2.1 s; a velocity stamped 2.05 s cannot be integrated before it any more
    nav.add_attitude(T0 + 2 * S + 100_000_000, 0.0, 0.0, 0.0)
    nav.add_position_fix(T0 + 2 * S + 100_000_000, 43.0, 5.0, 1.0)
    with pytest.raises(NavInputError) as e:
        nav.add_ground_velocity(T0 + 2 * S + 50_000_000, [1.0, 0.0, 0.0])
    assert (e.value.stream, e.value.reason) == ("velocity", "behind_chain")
    assert nav.rejections_by_stream[("velocity", "behind_chain")] == 1


def test_no_attitude_at_the_stamp_rejects_the_sample():
    nav = Navigator(NavigatorConfig())
    with pytest.raises(NavInputError) as e:
        nav.add_ground_velocity(T0, [1.0, 0.0, 0.0])
    assert e.value.reason == "no_attitude"
    assert not nav.state_at(T0).valid and nav.accepted["velocity"] == 0


def _dvl_and_velocity(nav: Navigator, seconds: float, dvl_lock, v_dvl, v_gv) -> list[bool]:
    """Attitude (yaw 0) at 20 Hz; a DVL (body frame) at 5 Hz on the 0.2 s ticks, locked where
    ``dvl_lock(t)``; a GroundVelocity at 5 Hz between them (+0.1 s). Returns add_ground_velocity's results."""
    used = []
    for i in range(int(seconds * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        t = t_ns / S
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, 0.0)
        if t_ns % VEL_NS == 0:
            lock = dvl_lock(t)
            nav.add_dvl(T0 + t_ns, v_dvl if lock else [math.nan] * 3, lock, frame="body")
        elif t_ns % VEL_NS == VEL_NS // 2:
            used.append(nav.add_ground_velocity(T0 + t_ns, v_gv, frame="body"))
    return used


def test_dvl_bottom_track_wins_while_locked_and_the_ground_velocity_fills_its_gaps():
    """DVL north at 1 m/s, locked for 0-10 s and again from 25 s; a GroundVelocity says east at 0.5 m/s all
    along. Locked: the path is the DVL's (x = t, y = 0: the other ignored, counted as superseded). In the
    gap: the chain coasts on the DVL's last velocity for dvl_priority_s (5 s), then the GroundVelocity takes
    over (its velocity, its source); relocked, the DVL is used again at once."""
    nav = Navigator(NavigatorConfig(dvl_priority_s=5.0))
    used = _dvl_and_velocity(nav, 35.0, lambda t: t <= 10.0 or t >= 25.0, [1.0, 0.0, 0.0], [0.0, 0.5, 0.0])
    s = nav.state_at(T0 + 9 * S)
    assert s.velocity_source == "dvl" and s.bottom_lock
    np.testing.assert_allclose(s.position_ned[:2], [9.0, 0.0], atol=1e-3)
    # the 50 samples at 0.1..9.9 s and the ones up to 15 s (within 5 s of the last lock at 10 s) are unused
    gap_first = [k for k, u in enumerate(used) if u]
    t_first_used = 0.1 + 0.2 * gap_first[0]
    assert t_first_used == pytest.approx(15.1, abs=1e-9)
    assert nav.events["velocity_superseded_by_dvl"] == used.count(False)
    s = nav.state_at(T0 + 12 * S)
    assert s.velocity_source == "dvl" and not s.bottom_lock  # coasting on the DVL's velocity
    np.testing.assert_allclose(s.velocity_body, [1.0, 0.0, 0.0], atol=1e-3)
    s = nav.state_at(T0 + 24 * S)
    assert s.velocity_source == "velocity" and s.valid
    np.testing.assert_allclose(s.velocity_body, [0.0, 0.5, 0.0], atol=0.01)  # converged to the other's
    s = nav.state_at(T0 + int(30.05 * S))
    assert s.velocity_source == "dvl" and s.bottom_lock
    np.testing.assert_allclose(s.velocity_body, [1.0, 0.0, 0.0], atol=0.01)
    assert all(not u for u, k in zip(used, range(len(used)), strict=True) if 0.1 + 0.2 * k > 25.0)


def test_a_ground_velocity_alone_after_the_dvl_went_silent_keeps_navigating():
    """The DVL speaks for 10 s and stops; the GroundVelocity carries the position on as its integral."""
    nav = Navigator(NavigatorConfig(dvl_priority_s=1.0, ground_velocity_sigma_mps=0.001))
    for i in range(int(30 * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, 0.0)
        if t_ns % VEL_NS == 0 and t_ns <= 10 * S:
            nav.add_dvl(T0 + t_ns, [1.0, 0.0, 0.0], True, frame="body")
        if t_ns % VEL_NS == VEL_NS // 2 and t_ns > 11 * S:
            assert nav.add_ground_velocity(T0 + t_ns, [1.0, 0.0, 0.0], frame="body")
    s = nav.state_at(T0 + 29 * S)
    assert s.valid and s.velocity_source == "velocity"
    assert s.position_ned[0] == pytest.approx(29.0, abs=2e-3)
