"""Simulated position fixes through the real stack: the bridge publishes nav/position (a GNSS fix before
the dive, USBL fixes), navigation takes its origin from the first and follows the others, and the demo
scores it on the Earth."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from services.demo import DemoOptions, run_demo
from services.sensor_bridge.sim.loading import _scenario_path
from services.sensor_bridge.sim.simulation import Simulation

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_fixes_flow_from_the_simulated_bridge_into_navigation(tmp_path):
    data = yaml.safe_load(_scenario_path("survey-usbl").read_text())
    data["frames"] = 300  # 30 s along the first leg
    data["navigation"]["usbl"].update({"interval_s": 10.0, "first_s": 5.0})
    scenario = tmp_path / "short-usbl.yaml"
    scenario.write_text(yaml.safe_dump(data))
    seed = 6
    sim = Simulation(str(scenario), seed=seed)
    fixes = sim.position_fixes
    assert fixes.sensor == ("gnss", "usbl", "usbl", "usbl")
    gnss_error = float(np.hypot(*(fixes.measured_ne[0] - fixes.true_ne[0])))
    assert gnss_error > 1.5  # this seed's surface fix is metres off: the USBL fixes must show

    s = run_demo(
        DemoOptions(scenario=str(scenario), seed=seed, out=tmp_path / "d", quiet=True, timeout_s=300)
    )
    log = (tmp_path / "d" / "services.log").read_text()
    refused = [line for line in log.splitlines() if "rejected" in line]
    assert s["completed"], s
    # every fix taken. Not asserted: that nothing else was refused. On a loaded 2-core CI one run refused
    # one sample (reason not kept then; the summary now says it, rejected_by_reason) without touching a fix
    print("navigation refused:", s["services"]["navigation"]["rejected_by_reason"], refused[:5])
    assert s["navigation"]["fixes"] == {"accepted": len(fixes.sensor), "rejected": 0}, refused[:5]
    nav = s["navigation"]
    # the origin came from the GNSS fix (the vehicle starts at the NED (0, 0)): off by that fix's error
    assert nav["frame"] == "geodetic" and nav["origin_error_m"] == pytest.approx(gnss_error, abs=1e-3)
    assert nav["max_position_error_m"] >= gnss_error - 0.5
    # and the USBL fixes (σ about 0.3 m at 10-30 m slant range) pulled it back: the last one, at 25 s,
    # with 5 s of dead reckoning after it
    sigma = 0.25 + 0.005 * float(fixes.slant_range_m[-1])
    assert nav["final_position_error_m"] < min(4 * sigma, gnss_error / 2), (nav, sigma)
    assert "geodetic origin from the first position fix (gnss)" in log
