"""NavState's coast σ and seafloor plane (issue 17 items 2 and 6).

* ``coast_sigma_m`` is the horizontal position σ accrued since velocity over ground was last measured:
  checked against the coast's closed form ``√(q_c τ³/3)`` (a velocity known exactly, then a body
  velocity drifting as white acceleration of density ``q_c``), against ``max_speed_mps × τ`` past the
  hold, and near 0 with bottom lock, whatever the absolute σ (which a heading bias grows).
* ``seafloor_gradient`` is the slope of the tracked plane the altitude comes from: the DVL's beams and
  the altimeter's readings over a floor of known slope (the worlds of test_navigation_seafloor and
  test_navigation_altimeter_objects, whose ranges are exact ray intersections).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.navigation.core import NavigatorConfig, horizontal_sigma_m
from tests.unit.test_navigation_altimeter_objects import World as AltimeterWorld
from tests.unit.test_navigation_altimeter_objects import run as run_altimeter
from tests.unit.test_navigation_coast import QUIET, _mission
from tests.unit.test_navigation_seafloor import World as DvlWorld
from tests.unit.test_navigation_seafloor import fly

NS = 1_000_000_000


def test_coast_sigma_is_the_integrated_random_walk_since_the_last_lock():
    qc = 3e-4
    nav = _mission(NavigatorConfig(**QUIET, coast_process_noise=qc), 60.0, (10.0, 40.0))
    t_last_lock = 9.8  # the DVL's samples are at multiples of 0.2 s
    for t in (12.3, 17.0, 21.9, 29.8):
        s = nav.state_at(int(round(t * NS)))
        tau = t - t_last_lock
        assert s.coast_sigma_m == pytest.approx(math.sqrt(qc * tau**3 / 3.0), rel=1e-4), t
    for t in (5.0, 9.7, 40.1, 55.0):  # locked (at 40.0 the DVL is back): millimetres at most
        s = nav.state_at(int(round(t * NS)))
        assert s.coast_sigma_m < 1e-3, (t, s.coast_sigma_m)


def test_coast_sigma_past_the_hold_grows_at_the_maximum_speed():
    cfg = NavigatorConfig(**QUIET, coast_process_noise=1e-6, dvl_dropout_hold_s=5.0, max_position_sigma_m=1e4)
    nav = _mission(cfg, 30.0, (10.0, 40.0))
    s = nav.state_at(int(round(25.0 * NS)))
    beyond = 25.0 - (9.8 + 5.0)  # seconds since the hold ran out
    # the hold's own random walk is tiny (q 1e-6): the rest is max_speed × time, per axis
    assert s.coast_sigma_m == pytest.approx(cfg.max_speed_mps * beyond, rel=1e-3)
    assert not s.velocity_valid


def test_coast_sigma_stays_small_while_a_heading_bias_grows_the_absolute_sigma():
    # the default error sources: the heading bias grows σ with the displacement; the coast σ does not
    nav = _mission(NavigatorConfig(), 300.0, (400.0, 401.0))
    s = nav.state_at(int(round(290.0 * NS)))
    assert horizontal_sigma_m(s.position_cov.ravel().tolist()) > 1.0  # 0.3° over 290 m: 1.5 m
    assert s.coast_sigma_m < 0.01


@pytest.mark.parametrize("slope", [(0.04, 0.0), (0.03, -0.02)])
def test_the_dvl_plane_gradient_is_the_floors_slope(slope):
    world = DvlWorld(slope_n=slope[0], slope_e=slope[1], range_sigma=0.01)
    nav, states = fly(world, 60.0)
    late = [(n, s) for n, s in states if n > 20.0]
    assert late
    for n, s in late:
        assert s.seafloor_gradient is not None and s.altitude_sigma_m is not None
        np.testing.assert_allclose(s.seafloor_gradient, slope, atol=0.01)
        # depth + altitude is the floor under the body origin (its depth sensor's depth)
        assert s.seafloor_depth_m == pytest.approx(world.floor(n, 0.0), abs=0.03)


def test_the_median_altitude_has_no_plane():
    nav, states = fly(DvlWorld(slope_n=0.04), 20.0, model="median")
    assert all(s.seafloor_gradient is None and s.altitude_m is not None for _, s in states[5:])


def test_the_altimeter_plane_publishes_its_depth_but_no_slope():
    """One range straight down never sees the slope across the track: the altimeter's plane gives the
    seafloor depth under the vehicle (its altitude) but no gradient, so the mapper measures from a level
    floor there rather than from a slope it cannot trust (on the ARIS pass's flat floor that slope's
    noise read the boxes 1 cm high)."""
    world = AltimeterWorld(slope_n=-0.05)
    _, out, _ = run_altimeter(world, 24.0, altimeter_sigma=0.02, depth_sigma=0.01)
    late = [(n, s) for n, _, s in out if n >= 10.0]
    assert all(s.seafloor_gradient is None and s.altitude_sigma_m is not None for _, s in late)
    assert all(abs(s.seafloor_depth_m - world.floor(n)) < 0.05 for n, s in late)


def test_the_raw_altimeter_has_no_plane():
    _, out, _ = run_altimeter(AltimeterWorld(), 5.0, altimeter_sigma=0.02, altimeter_model="raw")
    assert all(s.seafloor_gradient is None for _, _, s in out)


def test_an_altimeter_clock_resync_keeps_the_reading_and_forgets_the_plane():
    """Found by the services' fuzz suite: a resynchronised altimeter clock cleared the plane's gradient
    history with a loop variable that shadowed the reading, and the next comparison raised TypeError."""
    from services.navigation.core import Navigator

    nav = Navigator()
    t0 = 1_700_000_000 * NS
    for k in range(40):
        t = t0 + k * NS // 10
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_ground_velocity(t, (1.0, 0.0, 0.0), frame="earth")
        nav.add_depth(t, 10.0)
        nav.add_altitude(t, 1.6)
    assert nav.state_at(t).altitude_sigma_m is not None  # the altimeter's plane runs
    # the altimeter's clock jumps back 100 s and stays there: three agreeing stamps are a new clock
    for k in range(4):
        t2 = t0 - 100 * NS + k * NS // 10
        try:
            nav.add_altitude(t2, 1.55)
        except Exception as exc:  # the first ones are refused by the stamp policy, typed
            assert type(exc).__name__ == "NavInputError", exc
    assert nav.events["clock_resync:altitude"] == 1 and nav.rejections["out_of_order"] == 2, nav.events
