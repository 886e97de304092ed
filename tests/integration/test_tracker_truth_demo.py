"""`flsight demo` scores the obstacle tracker against the simulator's echo truth (issue 16 item 1): the
figures exist, agree with each other and with the live tracker, and reach report.md and evaluate."""

from __future__ import annotations

import numpy as np
import pytest

from services.demo import DemoOptions, run_demo
from services.evaluate import FIGURES, aggregate, flatten_summary
from services.sensor_bridge.sim.loading import load_scenario
from services.sensor_bridge.sim.simulation import Simulation

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.mark.timeout(300)
def test_demo_scores_the_tracker_against_the_truth(tmp_path):
    s = run_demo(DemoOptions(scenario="wave-basin", out=tmp_path, quiet=True, timeout_s=240))
    assert s["completed"]
    t = s["tracker"]
    # today's detection-based figure stays beside the truth-based ones
    assert set(t["prediction_rmse_m"]) == {"nav_aided", "constant_velocity"}
    assert set(t["prediction_rmse_truth_m"]) == {
        "nav_aided",
        "constant_velocity",
        "nav_aided_turning",
        "constant_velocity_turning",
    }
    assert set(t["prediction_rmse_truth_point_m"]) == set(t["prediction_rmse_truth_m"])
    # a point prediction needs the track's state at the previous ping: never more pairs than centroid ones
    for k, n in t["prediction_pairs_truth_point"].items():
        assert 0 <= n <= t["prediction_pairs_truth"][k]
    # the replay the truth is scored on is the live tracker: the same confirmed tracks and updates
    assert t["replay"]["matches_live"], t["replay"]
    assert t["confirmed_tracks_by_model"]["nav_aided"] == t["tracks_confirmed"]
    assert t["truth_pings"] == s["frames"] == 368
    # the carriage runs straight: no ping turns faster than 2 deg/s, so no turning figure
    sim = Simulation(load_scenario("wave-basin"), seed=s["seed"])
    rates = sim.true_state(np.array([sim.time_s(int(x)) for x in sim.ping_stamps_ns])).euler_rates[:, 2]
    assert np.all(np.abs(rates) <= np.radians(2.0))
    assert t["turning_pings"] == 0 and t["prediction_rmse_truth_m"]["nav_aided_turning"] is None
    # the objects are the scene's; each one's counts are consistent
    scene_ids = {o.id for o in sim.ground_truth().objects}
    ids = [o["id"] for o in t["objects"]]
    assert ids and set(ids) <= scene_ids
    assert any(i.startswith("basket") for i in ids)
    on_objects = set()
    for o in t["objects"]:
        assert 0 <= o["tracked_pings"] <= o["in_view_pings"] <= s["frames"]
        assert (o["tracked_pings"] > 0) == bool(o["track_ids"])
        on_objects |= set(o["track_ids"])
        for m in ("nav_aided", "constant_velocity"):
            assert (o["prediction_rmse_m"][m] is None) == (o["prediction_pairs"][m] == 0)
    # a track that is not false is on an object on at least half its confirmed pings: it is named by one
    assert 0 <= t["false_tracks"] <= t["tracks_confirmed"]
    assert t["tracks_confirmed"] - t["false_tracks"] <= len(on_objects)
    assert t["false_tracks_per_600_pings"] == pytest.approx(600 * t["false_tracks"] / 368, abs=1e-3)
    # per-object pairs add up to the whole pass
    for m in ("nav_aided", "constant_velocity"):
        assert sum(o["prediction_pairs"][m] for o in t["objects"]) == t["prediction_pairs_truth"][m]
    report = (tmp_path / "report.md").read_text()
    assert "### Against the true echoes" in report
    for o in t["objects"]:
        if not o["clutter"]:
            assert f"| {o['id']} | {o['in_view_pings']} | {o['tracked_pings']}" in report
    # evaluate: the new figures flatten and aggregate (one run: mean and worst are its value)
    row = flatten_summary(s) | {"seed": s["seed"], "completed": True}
    assert row["tracker.false_tracks"] == t["false_tracks"]
    assert "tracker.coverage.worst_tracked_share" in row
    stats = {x.key: x for x in aggregate([row])}
    for key in (
        "tracker.false_tracks",
        "tracker.prediction_rmse_truth_m.nav_aided",
        "tracker.coverage.worst_tracked_share",
        "tracker.prediction_ratio_truth_point.nav_aided_over_constant_velocity",
    ):
        assert key in {k for k, _, _ in FIGURES}
        assert stats[key].worst == pytest.approx(stats[key].mean)
