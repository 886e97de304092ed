"""Issue 17 item 2's floor through the whole running stack (`flsight demo`: simulator → navigation →
mapper → trigger → tracker, every service its own process), recorded and checked against the
simulator's truth:

"A 30 s DVL dropout: σ covers the true error throughout; the mapper adds no points while σ exceeds its
limit; no trigger is raised from those pings."

The world: a straight 80 m pass north at 1 m/s and 3 m altitude (DIDSON, tilt 25°, 1-11 m, 5 pings/s),
the realistic preset, bottom lock lost from 10 s to 42 s (32 s: a 30 s dropout and its edges). Three
0.5 m boxes: ``before`` (north 15 m) is seen with lock; ``coast`` (north 44 m) only from 33-40 m north,
which the vehicle passes 23-30 s into the coast, when navigation's coast σ is past the mapper's 0.25 m
(√(q τ³/3) alone passes it at τ = 21 s with q = 2e-5 m²/s³); ``after`` (north 64 m) with lock again.

Checked at every ping (the state each service used: the first one navigation sent for the ping):
(a) the horizontal error against the truth within 3σ of the state's own covariance (Mahalanobis,
    2 degrees of freedom: eᵀP⁻¹e ≤ 11.83, the 3σ probability 0.9973) — the absolute covariance,
    which the absolute error must stay inside;
(b) no scan line of a ping whose coast σ exceeds ``max_coast_sigma_m``, such pings exist (≥ 5 s of
    them), the mapper's health counts every one (``frame_nav_coast_sigma``) and every ping within the
    limits is mapped;
(c) no trigger from those pings: the ``coast`` box, seen only then, is not triggered, while ``before``
    is; no trigger matches no object; the trigger got no line of a refused ping.
The tracker goes on through the dropout (its health counts the pings tracked on coasting navigation).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from schemas.codec import decode
from schemas.health import Health
from schemas.mapping import ScanLine
from schemas.nav import NavState
from services.demo import DemoOptions, run_demo
from services.seafloor_mapper.service import MapperSettings
from services.seafloor_mapper.store import MapStore
from services.sensor_bridge.recording import read_recording
from services.sensor_bridge.sim.loading import load_scenario
from services.sensor_bridge.sim.simulation import Simulation

pytestmark = [pytest.mark.integration, pytest.mark.slow]

DROPOUT_S = (10.0, 42.0)
CHI2_2DOF_3SIGMA = 11.829  # P(χ²₂ ≤ x) = 0.9973 (the 1-D 3σ probability): x = -2 ln(1 - 0.9973)
SCENARIO = {
    "name": "dropout-pass",
    "description": "Straight pass with a 32 s DVL dropout over a box seen only while coasting",
    "seed": 17,
    "realism": "realistic",
    "sonar": {"profile": "didson", "tilt_deg": 25, "range_min_m": 1.0, "range_max_m": 11.0},
    "frame_rate_hz": 5,
    "frames": 400,
    "trajectory": {"speed_mps": 1.0, "altitude_m": 3.0, "waypoints": [[0.0, 0.0], [90.0, 0.0]]},
    "seafloor": {"depth_m": 15.0, "slope": [0.005, 0.0], "material": "sand"},
    "objects": [
        {"id": "before", "shape": "box", "position": [15.0, 0.0], "size": [1.0, 0.6, 0.5]},
        {"id": "coast", "shape": "box", "position": [44.0, 0.0], "size": [1.0, 0.6, 0.5]},
        {"id": "after", "shape": "box", "position": [64.0, 0.0], "size": [1.0, 0.6, 0.5]},
    ],
    "navigation": {"dvl": {"dropout_windows_s": [list(DROPOUT_S)]}},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("dropout")
    path = d / "dropout-pass.yaml"
    path.write_text(yaml.safe_dump(SCENARIO, sort_keys=False))
    rec = d / "bus.mcap"
    summary = run_demo(DemoOptions(scenario=str(path), out=d / "out", quiet=True, timeout_s=600, record=rec))
    assert summary["completed"], "the demo did not complete"
    states: dict[int, NavState] = {}  # ping -> the first state navigation sent for it
    lines: dict[int, ScanLine] = {}
    health: dict[str, Health] = {}
    for r in read_recording(rec):
        topic = r.key.split("/", 2)[2]
        if topic == "nav/state":
            m = decode(r.payload, NavState, r.key)
            if m.ping_seq is not None:
                states.setdefault(m.ping_seq, m)
        elif topic == "mapper/scanline":
            m = decode(r.payload, ScanLine, r.key)
            lines[m.ping_seq] = m
        elif topic.startswith("status/"):
            m = decode(r.payload, Health, r.key)
            health[m.service] = m  # the last one
    return summary, Simulation(load_scenario(str(path))), states, lines, health, d / "out"


def _errors(sim, states):
    """Per ping (in order): seq, mission time (s), horizontal error against the truth (m, (2,))."""
    seqs = sorted(states)
    t = np.array([sim.time_s(states[k].header.stamp_ns) for k in seqs])
    truth = np.asarray(sim.true_state(t).position_ned)[:, :2]
    est = np.array([np.asarray(states[k].position_ned_m[:2]) for k in seqs])
    return seqs, t, est - truth


def test_sigma_covers_the_true_error_at_every_ping(run):
    _, sim, states, _, _, _ = run
    assert len(states) >= 0.99 * SCENARIO["frames"]
    seqs, t, err = _errors(sim, states)
    worst = 0.0
    for seq, e in zip(seqs, err, strict=True):
        s = states[seq]
        assert s.valid, (seq, s.invalid_reason)
        P = np.asarray(s.position_covariance)[:2, :2]
        d2 = float(e @ np.linalg.solve(P, e))
        worst = max(worst, d2)
        assert d2 <= CHI2_2DOF_3SIGMA, f"ping {seq}: error {e} m outside 3σ of {P.tolist()} (d² {d2:.1f})"
    # the coast σ's own claim: the error accrued since the last locked ping (what the earlier pings do not
    # share) within 3 coast σ at every ping of the dropout
    coasting = (t > DROPOUT_S[0]) & (t < DROPOUT_S[1])
    ref = int(np.flatnonzero(t <= DROPOUT_S[0])[-1])  # the last ping with lock
    accrued = np.linalg.norm(err[coasting] - err[ref], axis=1)
    coast = np.array([states[k].coast_sigma_m for k in np.asarray(seqs)[coasting]])
    ratio = accrued / coast
    print(
        f"max eᵀP⁻¹e {worst:.3f} (3σ: {CHI2_2DOF_3SIGMA}); over the dropout: accrued error up to "
        f"{accrued.max():.3f} m, coast σ up to {coast.max():.3f} m, accrued/coast σ up to {ratio.max():.2f}"
    )
    assert coasting.sum() >= 25 * SCENARIO["frame_rate_hz"]
    assert np.all(accrued <= 3.0 * coast), f"accrued error beyond 3 coast σ: max ratio {ratio.max():.2f}"


def test_mapper_adds_nothing_from_pings_past_its_coast_limit(run):
    _, sim, states, lines, health, _ = run
    limit = MapperSettings().max_coast_sigma_m
    over = sorted(seq for seq, s in states.items() if s.coast_sigma_m > limit)
    within = sorted(seq for seq, s in states.items() if s.coast_sigma_m <= limit)
    coast = [states[k].coast_sigma_m for k in over]
    t_over = [sim.time_s(states[k].header.stamp_ns) for k in over]
    print(
        f"{len(over)} pings over {limit} m coast σ, {t_over[0]:.1f}-{t_over[-1]:.1f} s, σ up to "
        f"{max(coast):.3f} m; largest within: {max(states[k].coast_sigma_m for k in within):.3f} m"
    )
    assert len(over) >= 5 * SCENARIO["frame_rate_hz"]  # at least 5 s of them
    assert DROPOUT_S[0] < t_over[0] and t_over[-1] < DROPOUT_S[1] + 1.0  # inside the dropout
    assert not set(over) & set(lines), "scan lines of pings past the coast limit"
    assert set(within) <= set(lines)  # everything else mapped (none refused for anything else)
    mapper = health["seafloor_mapper"]
    assert mapper.rejected.get("frame_nav_coast_sigma") == len(over)
    assert mapper.stats["frames"] == len(within)
    with MapStore(run[5] / "map.sqlite") as store:  # the durable map: no line, so no point, of them
        stored = {int(k) for k in store.scanlines("all")[0]}
        assert stored == set(within)
        _, _, pings, _ = store.points("all")
        assert not set(np.unique(pings).tolist()) & set(over)


def test_no_trigger_from_those_pings(run):
    summary, _, states, lines, health, _ = run
    objects = {o["id"]: o for o in summary["objects"]}
    print({k: (o["trigger_count"], o.get("trigger_position_error_m")) for k, o in objects.items()})
    assert objects["coast"]["trigger_count"] == 0  # seen only while coasting past the limit
    assert objects["before"]["trigger_count"] == 1 and objects["after"]["trigger_count"] == 1
    assert summary["false_triggers"] == 0
    trigger = health["detection_trigger"]
    assert trigger.stats["lines"] == len(lines)  # it got exactly the mapper's lines
    assert not any(k.startswith("line_nav") for k in trigger.rejected)


def test_tracker_keeps_tracking_through_the_dropout(run):
    _, _, states, _, health, _ = run
    tracker = health["obstacle_tracker"]
    coasting = sum(1 for s in states.values() if s.coast_sigma_m > 0.01)
    print({k: v for k, v in tracker.stats.items() if k.startswith(("pings_nav", "nav_velocity"))})
    assert tracker.stats["pings_nav_coasting"] == coasting > 0  # tracked with the flow, down-weighted
    assert tracker.stats["pings_nav_fallback"] == 0
    # the largest velocity σ the flow's Q_v used is the largest the states carried (the worst axis), and
    # the coast grew it: locked, at most the largest of the pings with lock
    sigma_v = {k: float(np.sqrt(np.max(np.diag(s.velocity_covariance)))) for k, s in states.items()}
    locked = max(v for k, v in sigma_v.items() if states[k].coast_sigma_m <= 0.01)
    used = tracker.stats["nav_velocity_sigma_mps.max"]
    print(f"velocity σ: locked up to {locked:.4f} m/s, coasting up to {used:.4f} m/s")
    assert used == pytest.approx(max(sigma_v.values()), rel=1e-9)
    assert used > 1.5 * locked
