"""A lockstep run with a sonar faster than its slowest navigation sensor: an Oculus at its own 40 Hz over a
4 Hz altimeter. A ping's state interpolates the altimeter, so navigation answers it only once the sample
after it has arrived; a bridge holding that sample back behind frames waiting for their turn (4 frames,
0.1 s at 40 Hz) left navigation to answer at ``hold_max_s`` with what it had (48 of 240 pings in one run,
none in another: wall-clock dependent), and the tracker's figures no longer matched a replay of the same
pings. With the other sensors' samples running up to ``lockstep_lead_s`` ahead of a held frame, every
ping is answered once navigation has passed it. The bridge counts a consumer's health as an answer only
while it holds no frame waiting for its state (under load the tracker's join overflowed otherwise), and
the run ends only when none does."""

from __future__ import annotations

import time

import pytest

from services.demo import DemoOptions, run_demo

pytestmark = pytest.mark.integration

SCENARIO = """\
name: oculus-40hz
description: "Oculus M1200d at its own 40 Hz over a box (lockstep with a 4 Hz altimeter)"
seed: 3
sonar: {profile: oculus-m1200d, tilt_deg: 30, range_min_m: 0.5, range_max_m: 12.0}
frames: 160
trajectory:
  speed_mps: 1.0
  altitude_m: 3.0
  waypoints: [[0.0, 0.0], [30.0, 0.0]]
seafloor: {depth_m: 20.0, slope: [0.0, 0.0], material: sand}
objects:
  - {id: box-a, shape: box, position: [6.0, 0.0], size: [0.8, 0.5, 0.35], yaw_deg: 0}
"""


@pytest.mark.slow  # 19 s: in the slow suite, so make test stays under 10 minutes on 2 cores
def test_a_40_hz_sonar_runs_in_lockstep_without_waiting_out_navigation(tmp_path):
    path = tmp_path / "oculus-40hz.yaml"
    path.write_text(SCENARIO)
    t0 = time.monotonic()
    s = run_demo(DemoOptions(scenario=str(path), out=tmp_path / "out", quiet=True, timeout_s=600))
    print(f"160 pings at 40 Hz in lockstep: {time.monotonic() - t0:.1f} s; navigation {s['navigation']}")
    assert s["completed"], s["stopped"]
    nav = s["navigation"]
    assert nav["states"] == 160 and nav["extrapolated_states"] == 0
    # no ping answered at hold_max_s: each state is the interpolation navigation had passed
    assert nav["held_out_states"] == 0, nav
    # no frame given up waiting for its state: the bridge paces on what the tracker has done with frames,
    # not on what it has received (under load its join overflowed: 2-4 frames in 3 of 4 runs)
    assert s["tracker"]["frames_without_state"] == 0, s["tracker"]
    # the live tracker did what a replay of the same frames and states does (its figures include the
    # last pings: the run waited for them)
    assert s["tracker"]["replay"]["matches_live"], s["tracker"]["replay"]
    assert s["mapper"]["frames"] == 160
