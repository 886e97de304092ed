"""The mapper's height σ (issue 15 item 7) holds where the world has only the errors it models.

``tests/data/calib-aris.yaml``: an ARIS 3000 (no shipped world's sonar) over crates on a 3 % slope, the
imaging ideal, but the mount's tilt off by a uniform ±0.87° (σ 0.50°, the mapper's ``tilt_sigma_deg``)
and roll and pitch biased (σ 0.1°, its ``attitude_sigma_deg``). Seed 5 draws the largest tilt error of
seeds 1-10 (+0.87°); seed 2 one of the other sign. Over seeds 1-10 all 30 errors were within 2σ and
22 within 1σ (the session's note). The realistic preset's errors are not: its beam tails bias the
extraction by +10 to +20 cm, which the σ does not claim to cover.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.demo import DemoOptions, run_demo

pytestmark = pytest.mark.integration

WORLD = Path(__file__).resolve().parents[1] / "data" / "calib-aris.yaml"


# seed 5 in the slow suite only: make test stays under 10 minutes on 2 cores
@pytest.mark.parametrize("seed", [2, pytest.param(5, marks=pytest.mark.slow)])
def test_height_errors_stay_within_two_sigma_of_what_the_mapper_says(tmp_path, seed):
    s = run_demo(DemoOptions(scenario=str(WORLD), out=tmp_path, seed=seed, quiet=True, timeout_s=300))
    assert s["completed"]
    tilt = s["injected_errors"]["tilt_error_deg"]
    objects = [o for o in s["objects"] if not o.get("clutter")]
    assert len(objects) == 3 and all(o["est_height_sigma_m"] is not None for o in objects)
    print(
        f"seed {seed}, tilt error {tilt:+.3f}°:",
        [(o["height_error_m"], o["est_height_sigma_m"]) for o in objects],
    )
    for o in objects:
        assert 0.01 < o["est_height_sigma_m"] < 0.05, o  # about 5 m x 0.5° of tilt, and the altitude
        assert abs(o["height_error_m"]) <= 2 * o["est_height_sigma_m"], o
    # the error is the tilt's: a steeper true beam reads high (the mapper puts the points on a shallower ray)
    assert all((o["height_error_m"] > 0) == (tilt > 0) for o in objects), (tilt, objects)
