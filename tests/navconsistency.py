"""Consistency of the navigation's reported horizontal covariance against the simulator's truth (issue 17).

The standard filter-consistency test (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to
Tracking and Navigation*, 2001, §5.4.2): over ``N`` independent runs the normalised estimation error
squared of the horizontal position, ``ε_k = e_kᵀ P_k⁻¹ e_k`` (2 dof), averaged over the runs at each ping
``k``, times ``N``, is χ² with ``2N`` dof when the covariance is honest; the ping passes when the average
lies inside the two-sided 95 % band ``[χ²_{2N}(0.025), χ²_{2N}(0.975)] / N`` ([1.22, 2.97] for 20 runs).
The statistics are ``services.evaluate.nees_consistency``'s, which ``flsight evaluate`` reports from the
services' own states; this is the navigation core alone, fed the simulator's sensors (seconds a run).

Without position fixes the error at a ping is the dead-reckoned position (which starts at the
navigator's origin at its first DVL sample) minus the true displacement from the truth at that sample's
measurement time; with them (a scenario's GNSS and USBL, on in realistic) it is taken on the Earth, the
navigator's position through its own origin (set by the first fix) into the scenario's NED. Each seed
draws its own heading bias, DVL scale error, clock offsets, fixes and noise (sim/realism.py).

Run: ``.venv/bin/python -m tests.navconsistency [--seeds 20] [--scenario survey] [--preset realistic]
[--no-fixes]``.
"""

from __future__ import annotations

import argparse
import heapq

import numpy as np

from services.evaluate import nees_consistency
from services.navigation.core import Navigator, NavigatorConfig, NavInputError
from services.sensor_bridge.sim.events import DvlSample, PositionFixSample
from services.sensor_bridge.sim.simulation import Simulation
from tests.simnav import feed, sensor_events


def run_nees(
    sim: Simulation, config: NavigatorConfig | None = None, fixes: bool = True
) -> tuple[np.ndarray, np.ndarray, float]:
    """Per ping: horizontal NEES (NaN where the state is invalid) and the horizontal error norm (m); and
    the distance travelled (m). Position fixes (where the realism lets them speak; none when ``fixes`` is
    False: dead reckoning alone) reach the navigator when they are delivered, as the bridge publishes
    them."""
    nav = Navigator(config)
    pings = [int(t) for t in sim.ping_stamps_ns]
    states, k, first = [], 0, None
    samples = ((e.stamp_ns, e) for e in sensor_events(sim))
    fx = ((e.delivered_ns, e) for e in sim.position_fixes.events(sim.start_ns)) if fixes else iter(())
    for now, ev in heapq.merge(samples, fx, key=lambda x: x[0]):
        try:
            if isinstance(ev, PositionFixSample):
                nav.add_position_fix(ev.stamp_ns, ev.latitude_deg, ev.longitude_deg, ev.horizontal_sigma_m)
            else:
                feed(nav, ev)
                if first is None and isinstance(ev, DvlSample):
                    first = ev.seq  # the navigator's origin: its first accepted DVL sample
        except NavInputError:
            pass  # counted in nav.rejections and dropped, as the service shell does (logged there)
        while k < len(pings) and pings[k] < now:  # the ping is bracketed now
            states.append(nav.state_at(pings[k]))
            k += 1
    n = len(states)
    truth = sim.true_state(sim.ping_times_s[:n]).position_ned[:, :2]
    est = np.array([s.position_ned[:2] for s in states])
    if nav.origin is not None:  # on the Earth: through the navigator's origin into the scenario's NED
        lat, lon = nav.origin.to_geodetic(est[:, 0], est[:, 1])
        est = np.column_stack(sim.origin.to_local(lat, lon))
    else:  # dead reckoning from the first DVL sample: compare displacements from it
        t0 = float(sim.dvl.t_s[first])  # that sample's measurement time (true clock)
        truth = truth - sim.true_state(t0).position_ned[0, :2]
    nees = np.full(n, np.nan)
    err = np.full(n, np.nan)
    for k, s in enumerate(states):
        if not s.valid:
            continue
        e = est[k] - truth[k]
        P = s.position_cov[:2, :2]
        nees[k] = float(e @ np.linalg.solve(P, e))
        err[k] = float(np.hypot(*e))
    travelled = float(np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1)))
    return nees, err, travelled


def consistency(
    seeds,
    scenario: str = "survey",
    preset: str = "realistic",
    config: NavigatorConfig | None = None,
    fixes: bool = True,
) -> dict:
    """Run-averaged NEES per ping over ``seeds`` and the fraction of pings inside the 95 % band."""
    runs = [run_nees(Simulation(scenario, seed=int(s), realism=preset), config, fixes) for s in seeds]
    n = min(len(r[0]) for r in runs)
    c = nees_consistency([r[0][:n].tolist() for r in runs])
    err = np.stack([r[1][:n] for r in runs])
    return {
        "runs": c.runs,
        "pings": c.pings,
        "band": c.band,
        "fraction_inside": c.inside,
        "below": c.below,
        "above": c.above,
        "mean_nees": c.mean,
        "median_nees": float(np.median(c.per_ping)),
        "mean_nees_per_ping": np.asarray(c.per_ping),
        "final_error_m": err[:, -1],
        "final_error_percent_of_distance": np.array([100.0 * r[1][n - 1] / r[2] for r in runs]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--scenario", default="survey")
    ap.add_argument("--preset", default="realistic")
    ap.add_argument("--no-fixes", action="store_true", help="dead reckoning alone: leave the fixes out")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    r = consistency(seeds, args.scenario, args.preset, fixes=not args.no_fixes)
    m = r["mean_nees_per_ping"]
    lo, hi = r["band"]
    print(f"{args.scenario}/{args.preset}, {r['runs']} runs, {r['pings']} pings valid in every run")
    print(f"95 % band of the run-averaged NEES: [{lo:.3f}, {hi:.3f}]")
    print(
        f"inside {100 * r['fraction_inside']:.1f} %, below {100 * r['below']:.1f} %, "
        f"above {100 * r['above']:.1f} %; mean {r['mean_nees']:.3f}, median {r['median_nees']:.3f}"
    )
    deciles = np.array_split(m, 10)
    print("mean NEES by tenth of the run: " + " ".join(f"{d.mean():.2f}" for d in deciles))
    final = r["final_error_m"]
    print(f"final horizontal error (m): mean {np.mean(final):.3f}, max {np.max(final):.3f}")
    pct = r["final_error_percent_of_distance"]
    print(f"final error (% of the distance): mean {np.mean(pct):.3f}, worst {np.max(pct):.3f}")


if __name__ == "__main__":
    main()
