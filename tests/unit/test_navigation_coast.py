"""Issue 17, dropouts: without bottom lock the navigator coasts on the last velocity with a covariance that
grows as the coast's random walk says, and ``valid`` means "position σ within max_position_sigma_m".

Before: a 30 s dropout at 1 m/s froze the position at 19.8 m (a 10 s hold) while the truth reached 39.9 m,
a 20 m offset stayed after re-lock, and the state was valid throughout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common import geometry as g
from services.navigation.core import Navigator, NavigatorConfig, horizontal_sigma_m

NS = 1_000_000_000
QUIET = {  # every error source off, the DVL nearly exact: what is left is the coast's own model
    "heading_bias_sigma_deg": 0.0,
    "heading_random_walk_deg_per_sqrt_s": 0.0,
    "heading_noise_deg": 0.0,
    "dvl_scale_sigma_percent": 0.0,
    "attitude_tilt_sigma_deg": 0.0,
    "dvl_lever_arm_sigma_m": 0.0,
    "clock_offset_sigma_s": 0.0,
    "dvl_velocity_sigma_mps": 1e-6,
    "velocity_process_noise": 1e-12,
}


def _mission(cfg, end_s, dropout, yaw_rate=0.0, speed=1.0, dt=0.04, dvl_every=5, lock_always=False):
    """Surge ``speed`` from heading 0 turning at ``yaw_rate``; the DVL has no lock in ``dropout``
    (a (start, end) in s) unless ``lock_always``. Returns the navigator."""
    nav = Navigator(cfg)
    for k in range(int(round(end_s / dt)) + 1):
        t = k * dt
        ts = int(round(t * NS))
        nav.add_attitude(ts, 0.0, 0.0, float(g.wrap_angle(yaw_rate * t)), rates_body=(0.0, 0.0, yaw_rate))
        if k % dvl_every == 0:
            lock = lock_always or not (dropout[0] <= t < dropout[1])
            nav.add_dvl(ts, (speed, 0.0, 0.0) if lock else (math.nan,) * 3, lock, frame="body")
    return nav


def _sigma(s) -> float:
    return horizontal_sigma_m(s.position_cov.ravel().tolist())


def test_a_30_s_dropout_coasts_on_the_last_velocity_and_keeps_no_offset():
    """The issue's case with the default settings: the position follows the held velocity through the
    dropout (40 m at 40 s, not 19.8 m), σ grows the whole time, and nothing is left after re-lock."""
    nav = _mission(NavigatorConfig(), 60.0, (10.0, 40.0))
    states = {t: nav.state_at(int(round(t * NS))) for t in np.arange(5.0, 59.0, 0.5)}
    for t, s in states.items():
        assert s.valid, (t, s.invalid_reason)
        assert s.velocity_valid
        assert s.position_ned[0] == pytest.approx(t, abs=1e-3)  # straight north at 1 m/s
    coast = [_sigma(states[t]) for t in sorted(states) if 10.0 <= t < 40.0]
    assert np.all(np.diff(coast) > 0.0)
    assert not states[25.0].bottom_lock and states[45.0].bottom_lock
    assert _sigma(states[45.0]) >= _sigma(states[39.5])  # re-lock does not shrink it: no fix came


def test_the_coast_covariance_is_the_integrated_random_walk():
    """Coasting from a velocity known exactly, with nothing else uncertain: a body velocity that drifts
    as white acceleration of density q_c gives P_vv = q_c τ and P_pp = q_c τ³/3 (per axis), at the DVL
    samples without lock and between them."""
    qc = 3e-4
    nav = _mission(NavigatorConfig(**QUIET, coast_process_noise=qc), 30.0, (10.0, 40.0))
    t_last_lock = 9.8  # the DVL's samples are at multiples of 0.2 s
    for t in (10.0, 12.3, 17.0, 21.9, 29.8):
        s = nav.state_at(int(round(t * NS)))
        tau = t - t_last_lock
        np.testing.assert_allclose(np.diag(s.position_cov), qc * tau**3 / 3.0, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(np.diag(s.velocity_cov), qc * tau, rtol=1e-5, atol=1e-9)


def test_valid_means_the_position_sigma_is_within_the_limit():
    """max_position_sigma_m 0.5 m, coast q_c 2e-5: σ = √(q_c τ³/3) reaches 0.5 m after
    τ = (3·0.25/q_c)^(1/3) = 33.5 s of coasting; the state is invalid from there on, saying why, and stays
    so after re-lock (no fix shrinks the σ)."""
    qc, limit = 2e-5, 0.5
    cfg = NavigatorConfig(**QUIET, coast_process_noise=qc, max_position_sigma_m=limit)
    nav = _mission(cfg, 60.0, (10.0, 50.0))
    pings = np.arange(5.0, 59.0, 0.1)
    states = [nav.state_at(int(round(t * NS))) for t in pings]
    for s in states:
        assert s.valid == (_sigma(s) <= limit)
        if not s.valid:
            assert s.invalid_reason == "position_sigma"
            assert np.all(np.isfinite(s.position_ned))  # the best estimate is still there
    first = next(t for t, s in zip(pings, states, strict=True) if not s.valid)
    expected = 9.8 + (3.0 * limit**2 / qc) ** (1.0 / 3.0)
    assert first == pytest.approx(expected, abs=0.11)
    assert not any(s.valid for t, s in zip(pings, states, strict=True) if t >= first)


def test_a_coast_through_a_turn_follows_the_attitude():
    """The body velocity is held, the attitude is not: a coordinated turn during the dropout is dead
    reckoned exactly as with lock (the same trapezoid of R·v_b)."""
    w = math.radians(6.0)
    coasting = _mission(NavigatorConfig(**QUIET), 30.0, (5.0, 25.0), yaw_rate=w)
    locked = _mission(NavigatorConfig(**QUIET), 30.0, (5.0, 25.0), yaw_rate=w, lock_always=True)
    for t in (8.0, 15.1, 24.9, 29.0):
        a, b = (n.state_at(int(round(t * NS))) for n in (coasting, locked))
        np.testing.assert_allclose(a.position_ned, b.position_ned, atol=1e-6)
    # and that is the arc of radius v/ω (to the trapezoid's chord error, (ωΔt)²/12 of the 0.2 s steps)
    s = coasting.state_at(20 * NS)
    arc = np.array([math.sin(w * 20.0), 1.0 - math.cos(w * 20.0)]) / w
    np.testing.assert_allclose(s.position_ned[:2], arc, atol=1e-3)


def test_past_the_hold_the_velocity_is_forgotten_and_the_state_soon_invalid():
    """dvl_dropout_hold_s (60 s by default) bounds a coast: then the velocity is unknown, the position
    stops, σ grows at max_speed_mps and passes max_position_sigma_m (20 m) within seconds."""
    cfg = NavigatorConfig(max_speed_mps=3.0)
    nav = _mission(cfg, 80.0, (5.0, 80.0))
    before = nav.state_at(int(64.0 * NS))
    assert before.valid and before.velocity_valid
    after = nav.state_at(int(72.0 * NS))
    assert not after.velocity_valid and not after.valid and after.invalid_reason == "position_sigma"
    assert _sigma(after) > 3.0 * 7.0  # ≥ max_speed × the 7+ s since the hold ran out at 64.8 s


def test_a_start_without_lock_puts_the_origin_at_the_first_velocity():
    """A DVL that first reports no lock for 3 s (a glider's first PD0 ensemble): nothing is integrated
    before the first velocity, so the position is the origin until then, as certain as
    initial_position_sigma_m, not max_speed_mps × 3 s = 15 m uncertain, and it never shrinks after."""
    nav = _mission(NavigatorConfig(**QUIET), 20.0, (0.0, 3.0))
    pings = np.arange(0.0, 19.9, 0.25)
    states = [nav.state_at(int(round(t * NS))) for t in pings]
    assert all(s.valid for s in states)
    var = [s.position_cov[0, 0] + s.position_cov[1, 1] for s in states]
    assert np.all(np.diff(var) >= -1e-12) and var[-1] < 1e-6
    for t, s in zip(pings, states, strict=True):
        assert s.position_ned[0] == pytest.approx(max(t - 3.0, 0.0), abs=1e-6)


def test_the_step_back_from_no_velocity_carries_the_whole_unknown_displacement():
    """A short hold (2 s), then the DVL silent for 10 s, then lock again: the step from the last node
    (velocity forgotten at the hold's end) to the new sample integrates nothing, so its position
    variance grows by the whole step at max_speed_mps, (3 m/s × 8 s)² per axis, not by half of it as a
    trapezoid with a measured end would say."""
    cfg = NavigatorConfig(**QUIET, dvl_dropout_hold_s=2.0, max_speed_mps=3.0, max_position_sigma_m=100.0)
    nav = Navigator(cfg)
    for k in range(int(round(20.0 / 0.04)) + 1):
        t = k * 0.04
        ts = int(round(t * NS))
        nav.add_attitude(ts, 0.0, 0.0, 0.0)
        if k % 5 == 0 and not (5.0 < t < 15.0):
            nav.add_dvl(ts, (1.0, 0.0, 0.0), True, frame="body")
    before = nav.state_at(int(7.0 * NS)).position_cov[0, 0]  # the hold ran out at 7.0 s
    after = nav.state_at(int(15.0 * NS)).position_cov[0, 0]
    assert after - before == pytest.approx((3.0 * 8.0) ** 2, rel=1e-3)
