"""Any interleaving of DVL, GroundVelocity, fixes and attitude, hostile values and stamps included: the
navigator raises nothing but its counted NavInputError, and every valid state it gives is finite with a
positive semi-definite covariance."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.navigation.core import Navigator, NavigatorConfig, NavInputError

T0 = 1_767_225_600_000_000_000

value = st.one_of(
    st.floats(-3.0, 3.0), st.just(math.nan), st.just(math.inf), st.floats(-1e6, 1e6), st.just(0.0)
)
step_ns = st.one_of(st.integers(1, 400_000_000), st.just(0), st.integers(-300_000_000, 0), st.just(10**10))
event = st.tuples(
    st.sampled_from(["attitude", "attitude", "dvl", "velocity", "velocity", "fix", "fix"]),
    step_ns,
    st.lists(value, min_size=3, max_size=3),
    st.booleans(),
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(event, min_size=1, max_size=60), st.booleans())
def test_any_sequence_of_sources_gives_only_counted_rejections_and_sane_states(events, declared):
    cfg = NavigatorConfig(origin_lat_deg=43.0, origin_lon_deg=5.0) if declared else NavigatorConfig()
    nav = Navigator(cfg)
    t = T0
    rejected = 0
    for kind, dt, (a, b, c), flag in events:
        t = max(t + dt, 0)
        try:
            if kind == "attitude":
                nav.add_attitude(t, 0.1 * a, 0.1 * b, c)
            elif kind == "dvl":
                nav.add_dvl(t, [a, b, c], flag, frame="body")
            elif kind == "velocity":
                nav.add_ground_velocity(t, [a, b, 0.1 * c], "earth" if flag else "body")
            else:
                nav.add_position_fix(t, 43.0 + 1e-5 * a, 5.0 + 1e-5 * b, abs(c) if flag else 0.5)
        except NavInputError:
            rejected += 1
        for q in (t - 100_000_000, t, t + 200_000_000):
            s = nav.state_at(q)
            if s.valid:
                assert np.all(np.isfinite(s.position_ned[:2])), s
                P = s.position_cov[:2, :2]
                assert np.all(np.isfinite(P)) and np.allclose(P, P.T, atol=1e-9 * (1 + np.abs(P).max()))
                assert np.linalg.eigvalsh(P).min() >= -1e-9 * (1 + np.abs(P).max())
                assert s.velocity_source in ("dvl", "velocity", "fixes", "none")
                assert (s.origin_lat_deg is None) == (nav.origin is None)
    assert sum(nav.rejections.values()) == rejected
