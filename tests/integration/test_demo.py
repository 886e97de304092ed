"""`flsight demo` through the real stack: complete, nothing shed, and the same seed gives the same report."""

from __future__ import annotations

import numpy as np
import pytest

from services.demo import DemoOptions, run_demo
from services.seafloor_mapper.store import MapStore

pytestmark = pytest.mark.integration


def test_demo_is_complete_and_reproducible(tmp_path):
    a = run_demo(DemoOptions(scenario="wave-basin", out=tmp_path / "a", quiet=True, timeout_s=300))
    b = run_demo(DemoOptions(scenario="wave-basin", out=tmp_path / "b", quiet=True, timeout_s=300))
    for s in (a, b):
        assert s["completed"] and s["frames"] == 368
        assert all(
            v["shed_frames"] == 0 and v["rejected_messages"] == 0 and v["restarts"] == 0
            for v in s["services"].values()
        )
        assert s["navigation"]["valid_states"] == 368
        assert s["navigation"]["final_error_percent_of_distance"] < 0.5
    assert a["navigation"] == b["navigation"] and a["objects"] == b["objects"]
    # the map itself, point for point: each ping's state interpolates every navigation stream (depth and
    # altimeter included) whatever order the keys arrived in, so the same streams give the same map
    maps = []
    for run in ("a", "b"):
        with MapStore(tmp_path / run / "map.sqlite") as store:
            maps.append(store.points("all"))
    for x, y in zip(*maps, strict=True):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    # the default world is realistic, and the report says which errors this seed injected
    assert a["realism"]["preset"] == "realistic" and a["injected_errors"] == b["injected_errors"]
    assert a["injected_errors"]["tilt_error_deg"] != 0.0
    heights = {o["id"]: o["height_error_m"] for o in a["objects"] if o["id"].startswith("basket")}
    print("realistic wave-basin, height errors (m):", heights)  # issue 15's floor; not met yet
    # issue 5's floor, through the whole stack with dead-reckoned navigation, in the world it was set in
    # (ideal): every basket within 2 cm, mean absolute error at most 1 cm
    ideal = run_demo(
        DemoOptions(scenario="wave-basin", out=tmp_path / "ideal", quiet=True, timeout_s=300, realism="ideal")
    )
    assert ideal["completed"] and ideal["realism"]["preset"] == "ideal"
    errors = [abs(o["height_error_m"]) for o in ideal["objects"] if o["id"].startswith("basket")]
    assert len(errors) == 6 and max(errors) <= 0.02 and sum(errors) / 6 <= 0.01
    report = (tmp_path / "a" / "report.md").read_text()
    assert f"final horizontal error: {a['navigation']['final_position_error_m']} m" in report
    assert "| navigation | 0 | 0 | 0 |" in report
