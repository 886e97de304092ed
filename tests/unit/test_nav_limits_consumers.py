"""Issue 17 item 2, the consumers' side: the mapper and the trigger refuse a ping whose navigation σ
exceeds their own limit (σ exactly at the limit accepted, the next float above refused), counted with
its reason; the tracker refuses nothing and takes the state's σ into its process noise instead.

The services run without Zenoh here (their cores and stores are real: the mapper's SQLite store, the
simulator's frames); only what they would publish is not sent.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.mapping import ScanLine
from schemas.nav import NavState
from services.common.nav_limits import altitude_sigma_unknown, nav_refusal
from services.detection_trigger.service import TriggerService, TriggerSettings
from services.obstacle_tracker.pipeline import (
    COASTING_SIGMA_M,
    _core_view,
    flow_usable,
    nav_sigma_of,
)
from services.obstacle_tracker.track_types import NavUncertainty
from services.obstacle_tracker.tracking import nav_from_state
from services.seafloor_mapper.service import MapperService, MapperSettings
from services.sensor_bridge.sim.simulation import Simulation
from tests.integration.test_mapper_service import _ping_messages

COAST = 0.25  # the defaults, derived in MapperSettings' descriptions
ALT = 0.05
ABOVE_COAST = math.nextafter(COAST, 1.0)
ABOVE_ALT = math.nextafter(ALT, 1.0)


class _State:
    """What nav_refusal reads, nothing else."""

    def __init__(self, coast: float, alt_sigma: float | None, altitude: float | None = 3.0) -> None:
        self.coast_sigma_m, self.altitude_sigma_m, self.altitude_m = coast, alt_sigma, altitude


# ------------------------------------------------------------------ the rule


@pytest.mark.parametrize(
    ("coast", "alt_sigma", "reason"),
    [
        (0.0, None, None),
        (COAST, ALT, None),  # exactly at both limits: accepted
        (ABOVE_COAST, ALT, "nav_coast_sigma"),
        (COAST, ABOVE_ALT, "nav_altitude_sigma"),
        (ABOVE_COAST, ABOVE_ALT, "nav_coast_sigma"),  # the horizontal test first
        (COAST, None, None),  # an altitude without σ passes
        (math.nan, None, "nav_coast_sigma"),  # nothing unknown passes as small
        (0.0, math.nan, "nav_altitude_sigma"),
    ],
)
def test_nav_refusal_at_the_boundary(coast, alt_sigma, reason):
    got = nav_refusal(_State(coast, alt_sigma), COAST, ALT)
    assert (None if got is None else got[0]) == reason
    if got is not None:
        assert ("max_coast_sigma_m" if reason == "nav_coast_sigma" else "max_altitude_sigma_m") in got[1]


def test_altitude_sigma_unknown_only_with_an_altitude():
    assert altitude_sigma_unknown(_State(0.0, None))
    assert not altitude_sigma_unknown(_State(0.0, 0.01))
    assert not altitude_sigma_unknown(_State(0.0, None, altitude=None))


def test_defaults_are_the_derived_limits():
    """Mapper and trigger share the limits: 2σ of 0.5 m (issue 18's trigger placement) and of 0.1 m
    (issue 15's smallest height that must not trigger)."""
    for settings in (MapperSettings(), TriggerSettings()):
        assert settings.max_coast_sigma_m == pytest.approx(0.5 / 2)
        assert settings.max_altitude_sigma_m == pytest.approx(0.1 / 2)


# ------------------------------------------------------------------ the mapper


@pytest.fixture(scope="module")
def basin_pings():
    """Four simulated wave-basin pings (frame and true navigation) where basket-1 is in view."""
    sim = Simulation("wave-basin", realism="ideal")
    return [_ping_messages(sim, seq) for seq in (80, 81, 82, 83, 84)]


def _mapper(tmp_path) -> MapperService:
    svc = MapperService(
        MapperSettings(
            db_path=str(tmp_path / "map.sqlite"),
            commit_every_lines=10_000,  # nothing committed, so nothing to publish (no Zenoh here)
            commit_every_s=1e6,
            elevation_patterns={},
            cell_size_m=0.05,  # a fixed grid: cell_size_m auto holds the first ping for the ping spacing
        )
    )
    assert svc.open_store()
    return svc


def _with(nav: NavState, **update) -> NavState:
    return nav.model_copy(update=update)


def test_mapper_refuses_above_the_limits_and_maps_at_them(tmp_path, basin_pings):
    svc = _mapper(tmp_path)
    try:
        (f0, n0), (f1, n1), (f2, n2), (f3, n3), (f4, n4) = basin_pings
        svc.map_ping(f0, _with(n0, coast_sigma_m=ABOVE_COAST, altitude_sigma_m=0.01))
        assert svc.frames == 0 and svc.rejected["frame_nav_coast_sigma"] == 1
        assert svc.conditions.get("navigation") and svc.health().state == "degraded"
        assert svc.grid.summary()["points"] == 0 and len(svc.store.scanlines("all")[0]) == 0

        svc.map_ping(f1, _with(n1, coast_sigma_m=COAST, altitude_sigma_m=ALT))  # exactly at both
        assert svc.frames == 1 and "navigation" not in svc.conditions
        points_after_one = svc.grid.summary()["points"]
        assert points_after_one > 0

        svc.map_ping(f2, _with(n2, coast_sigma_m=0.0, altitude_sigma_m=ABOVE_ALT))
        assert svc.frames == 1 and svc.rejected["frame_nav_altitude_sigma"] == 1
        assert svc.grid.summary()["points"] == points_after_one
        assert svc.unpublished.keys() == {f1.header.seq}  # nothing of the refused pings waits to go out

        svc.map_ping(f3, _with(n3, coast_sigma_m=0.0, altitude_sigma_m=None))  # no σ: mapped, counted
        assert svc.frames == 2 and svc.altitude_sigma_unknown == 1

        h = svc.health()
        assert h.rejected == {"frame_nav_coast_sigma": 1, "frame_nav_altitude_sigma": 1}
        assert h.stats["frames"] == 2 and h.stats["rejected_frames"] == 2
        assert h.stats["altitude_sigma_unknown"] == 1
        assert h.state == "running"  # the last ping was within the limits
        stored = set(int(s) for s in svc.store.scanlines("all")[0])
        assert stored == {f1.header.seq, f3.header.seq}
    finally:
        svc.store.close()


def test_mapper_limits_are_its_own_settings(tmp_path, basin_pings):
    """A looser mapper takes what the default refuses: the limit is the setting, not a constant."""
    svc = MapperService(
        MapperSettings(
            db_path=str(tmp_path / "map.sqlite"),
            commit_every_lines=10_000,
            commit_every_s=1e6,
            elevation_patterns={},
            cell_size_m=0.05,  # a fixed grid: cell_size_m auto holds the first ping for the ping spacing
            max_coast_sigma_m=1.0,
            max_altitude_sigma_m=0.1,
        )
    )
    assert svc.open_store()
    try:
        f, n = basin_pings[4]
        svc.map_ping(f, _with(n, coast_sigma_m=0.9, altitude_sigma_m=0.09))
        assert svc.frames == 1 and not svc.rejected
    finally:
        svc.store.close()


# ------------------------------------------------------------------ the trigger


def _line(seq: int, stamp_ns: int) -> ScanLine:
    pts = np.array([[10.0, 0.0, 15.0], [10.0, 0.1, 15.0]])
    return ScanLine.build(
        stamp_ns,
        seq,
        "test",
        ping_seq=seq,
        beams=np.array([0, 1], np.int32),
        rows=np.array([10.0, 11.0]),
        points_ned_m=pts,
        points_body_m=pts,
        heights_m=np.array([0.0, 0.0]),
        detection_possible=True,
    )


def test_trigger_refuses_lines_of_pings_beyond_its_limits(tmp_path, basin_pings):
    svc = TriggerService(TriggerSettings(db_path=str(tmp_path / "t.sqlite"), update_period_s=1e3))
    _, nav = basin_pings[0]
    t0 = nav.header.stamp_ns
    cases = [  # (coast σ, altitude σ, line refused as)
        (COAST, ALT, None),
        (ABOVE_COAST, 0.01, "line_nav_coast_sigma"),
        (0.0, ABOVE_ALT, "line_nav_altitude_sigma"),
        (0.0, None, None),
    ]
    for k, (coast, alt, _) in enumerate(cases):
        stamp = t0 + k * 100_000_000
        state = nav.model_copy(
            update={"ping_seq": k, "coast_sigma_m": coast, "altitude_sigma_m": alt}
        ).model_copy(update={"header": nav.header.model_copy(update={"stamp_ns": stamp, "seq": k})})
        svc.on_nav(state, "nav/state")
        svc.on_line(_line(k, stamp), "mapper/scanline")
    assert svc.lines == 2  # the two within the limits
    assert svc.rejected == {"line_nav_coast_sigma": 1, "line_nav_altitude_sigma": 1}
    assert svc.grid.summary()["points"] > 0
    h = svc.health()
    assert h.stats["nav_over_limit_states"] == 2
    assert h.state == "running"  # the last state was within the limits


# ------------------------------------------------------------------ the tracker


def _nav(basin_pings, **update) -> NavState:
    return basin_pings[0][1].model_copy(update=update)


def test_tracker_takes_a_coasting_velocity_sigma_into_its_noise(basin_pings):
    """30 s of coasting at navigation's coast_process_noise q = 2e-5 m²/s³ grows the velocity variance by
    q·τ = 6e-4 (m/s)²: that σ, √(1.6e-4 + 6e-4) = 0.0276 m/s, is what the flow's Q_v is built from."""
    var = 1.6e-4 + 2e-5 * 30.0
    state = _nav(basin_pings, velocity_covariance=np.diag([var, 0.5 * var, 0.2 * var]), coast_sigma_m=0.42)
    nav, sigma = nav_from_state(_core_view(state))
    assert nav is not None  # not refused: avoidance goes on
    assert sigma.velocity_sigma_mps == pytest.approx(math.sqrt(var), rel=1e-12)  # the worst axis
    assert state.coast_sigma_m > COASTING_SIGMA_M


def test_tracker_altitude_sigma_only_down_weights(basin_pings):
    base = NavUncertainty(velocity_sigma_mps=0.02)
    assert nav_sigma_of(_nav(basin_pings, altitude_sigma_m=0.12), base).altitude_sigma_m == 0.12
    assert nav_sigma_of(_nav(basin_pings, altitude_sigma_m=0.01), base) == base  # never below the floor
    assert nav_sigma_of(_nav(basin_pings, altitude_sigma_m=None), base) == base
    assert nav_sigma_of(_nav(basin_pings, altitude_sigma_m=0.12), base).velocity_sigma_mps == 0.02


@pytest.mark.parametrize(
    ("valid", "reason", "velocity_valid", "usable"),
    [
        (True, None, True, True),
        (False, "position_sigma", True, True),  # the motion is known; only the position is not
        (False, "dvl_silent", True, True),
        (False, "dvl_silent", False, False),  # the hold has ended: no velocity, the image fallback
        (False, "attitude_gap", True, False),
        (False, "no_dvl", False, False),
    ],
)
def test_tracker_uses_states_invalid_for_their_position_only(
    basin_pings, valid, reason, velocity_valid, usable
):
    state = _nav(basin_pings, valid=valid, invalid_reason=reason, velocity_valid=velocity_valid)
    assert flow_usable(state) is usable
    nav, _ = nav_from_state(_core_view(state))
    assert (nav is not None) is usable


def test_velocity_sigma_reaches_the_flow_noise_as_variance_propagation():
    """The nav-aided EKF's velocity term is the linear propagation of the velocity's σ through the flow:
    Q_v = σ_v² Σ_i g_i g_iᵀ, g_i = ∂(d', δ')/∂v_i, here by central differences of the flow's prediction
    with the velocity moved along each body axis. The state's coasting σ (30 s at q = 2e-5 on a locked
    0.0126 m/s) then costs that much more prediction variance than the locked one, in proportion."""
    from services.common.geometry import SonarMount
    from services.obstacle_tracker.flow import NavKinematics
    from services.obstacle_tracker.track_management import LiveTrack
    from services.obstacle_tracker.track_models import NavAidedPredictor
    from services.obstacle_tracker.track_types import Scan

    mount = SonarMount(tilt_rad=math.radians(25.0), lever_arm_m=(0.3, 0.0, 0.1))
    pred = NavAidedPredictor(mount)
    dt, x0 = 0.2, np.array([8.0, 0.15, 0.3])

    def step(v, sigma_v):
        nav = NavKinematics(
            roll=0.02, pitch=-0.03, yaw=0.4, omega_body=np.array([0.0, 0.0, 0.05]),
            velocity_body=np.asarray(v, float), altitude_m=3.0,
        )  # fmt: skip
        unc = NavUncertainty(velocity_sigma_mps=sigma_v)
        t = LiveTrack(0, x0.copy(), np.eye(3) * 1e-4)
        pred.predict([t], dt, Scan(0, (), nav, unc), Scan(int(dt * 1e9), (), nav, unc))
        assert not t.nav_degraded
        return np.asarray(t.x_prior, float), np.asarray(t.Q, float)

    v = np.array([1.0, 0.05, 0.02])
    _, Q0 = step(v, 0.0)
    eps = 1e-4
    G = np.array([(step(v + eps * e, 0.0)[0] - step(v - eps * e, 0.0)[0])[:2] / (2 * eps) for e in np.eye(3)])
    locked, coasting = 0.0126, math.sqrt(0.0126**2 + 2e-5 * 30.0)
    for sigma_v in (locked, coasting):
        _, Q = step(v, sigma_v)
        np.testing.assert_allclose((Q - Q0)[:2, :2], sigma_v**2 * G.T @ G, rtol=1e-3, atol=1e-12)
    assert coasting**2 / locked**2 > 4.7  # the coast's velocity variance, ×4.8, reaches the filter
