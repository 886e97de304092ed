"""Issue 17's consistency floor: the horizontal NEES against the simulator's truth, realistic preset,
20 runs, inside the two-sided 95 % χ² band at ≥ 90 % of pings (tests/navconsistency.py says how); and
its fix floor: with GNSS before the dive and a USBL fix a minute, the final error ≤ 0.5 % of the
distance on the worst of 20 seeds.

Slow (20 simulated surveys each): ``make test`` leaves them out. Measured when written, seeds 1-20 and
21-40 (after the position took the trapezoid of the DVL's samples and a fix kept the position's
correlation with the heading error):

* survey, dead reckoning alone: 99.9 % and 100 % of pings inside (run-averaged NEES 2.04 and 1.69; it
  was 95.8 % and 71.5 % with the Kalman-filtered velocity's covariance, 2.6 times too large);
* survey-usbl-long (another sonar, speed, depth and leg length, 10 minutes, 30 s without bottom lock):
  93.8 % and 100 % inside (2.06, 1.97; 62 % before the fix kept that correlation); final error mean
  0.089 %, worst 0.206 % of 899 m.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.evaluate import nees_band, nees_consistency
from tests.navconsistency import consistency


def test_the_band_is_the_chi_square_one():
    lo, hi = nees_band(20)
    assert lo == pytest.approx(24.433 / 20, rel=1e-4) and hi == pytest.approx(59.342 / 20, rel=1e-4)


def test_consistency_of_honest_and_of_overconfident_runs():
    """20 runs of χ²₂ draws (an honest covariance) pass at about 95 % of pings; the same errors against
    a covariance half as large (NEES × 2) fail above the band; pings invalid in one run are left out."""
    rng = np.random.default_rng(5)
    honest = rng.chisquare(2, (20, 2000))
    honest[3, :100] = np.nan
    c = nees_consistency(honest.tolist())
    assert c.runs == 20 and c.pings == 1900
    assert 0.9 < c.inside < 0.99 and c.mean == pytest.approx(2.0, abs=0.05)
    bold = nees_consistency((2 * honest).tolist())
    assert bold.inside < 0.6 and bold.above > 0.4
    assert nees_consistency(honest[:1].tolist()) is None


def _report(r: dict) -> None:
    pct = r["final_error_percent_of_distance"]
    print(
        f"NEES inside [{r['band'][0]:.2f}, {r['band'][1]:.2f}] at {100 * r['fraction_inside']:.1f} % of "
        f"{r['pings']} pings (below {100 * r['below']:.1f} %, above {100 * r['above']:.1f} %; mean "
        f"{r['mean_nees']:.2f}); final error mean {np.mean(pct):.3f} %, worst {np.max(pct):.3f} %"
    )


@pytest.mark.slow
def test_horizontal_nees_inside_the_95_percent_band_on_the_realistic_survey():
    r = consistency(range(1, 21), "survey", "realistic", fixes=False)
    _report(r)
    assert r["pings"] >= 900
    assert r["fraction_inside"] >= 0.9
    assert r["above"] < 0.05  # never over-confident for long: that is what would mislead a consumer


@pytest.mark.slow
@pytest.mark.timeout(600)  # 20 ten-minute dives: 113 s alone on 2 cores, past the 120 s default when shared
def test_usbl_a_minute_keeps_the_final_error_within_half_a_percent_and_the_nees_in_band():
    r = consistency(range(1, 21), "survey-usbl-long", "realistic")
    _report(r)
    assert r["pings"] >= 1100
    assert np.max(r["final_error_percent_of_distance"]) <= 0.5
    assert r["fraction_inside"] >= 0.9
