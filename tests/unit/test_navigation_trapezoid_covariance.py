"""The chain's position covariance is that of the estimator it uses: the trapezoid of the measured
velocities (filters.VelocityFilter's module docstring).

The exact variance of a trapezoid over ``N`` steps of ``Δt`` of samples with independent noise ``σ`` per
axis: the first and last samples weigh ``Δt/2``, the others ``Δt``, so ``Var = (N - ½)·Δt²σ²``; the
accelerations between samples add the Brownian-bridge term ``q Δt³/12`` a step. Before this, the chain
integrated the Kalman-filtered velocity and reported the filter's position covariance, 2.6 times the
true error variance of a vehicle at a steady speed (tests/navconsistency.py, white noise only).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.navigation.core import Navigator, NavigatorConfig

T0 = 1_767_225_600_000_000_000
S = 1_000_000_000
ATT_NS = 50_000_000
DVL_NS = 200_000_000

# only the integrated noise: no error sources the trapezoid does not see
QUIET = dict(
    heading_bias_sigma_deg=0.0, heading_random_walk_deg_per_sqrt_s=0.0, heading_noise_deg=0.0,
    ground_velocity_scale_sigma_percent=0.0, attitude_tilt_sigma_deg=0.0, dvl_lever_arm_sigma_m=0.0,
    clock_offset_sigma_s=0.0,
)  # fmt: skip


def _run(seconds: float, sigma: float, q: float, rng: np.random.Generator | None = None):
    """North at 1 m/s, level; a GroundVelocity every 0.2 s with noise σ (drawn from ``rng``; none without
    one) and covariance σ²I; the state at the last sample."""
    nav = Navigator(NavigatorConfig(**QUIET, velocity_process_noise=q))
    for i in range(int(seconds * S / ATT_NS) + 1):
        t_ns = i * ATT_NS
        nav.add_attitude(T0 + t_ns, 0.0, 0.0, 0.0)
        if t_ns % DVL_NS == 0:
            v = np.array([1.0, 0.0, 0.0])
            if rng is not None:
                v = v + sigma * rng.standard_normal(3)
            nav.add_ground_velocity(T0 + t_ns, v, frame="body", velocity_cov=np.eye(3) * sigma**2)
    return nav.state_at(T0 + int(seconds * S))


@pytest.mark.parametrize("q", [1e-9, 5e-4])
def test_the_position_variance_is_the_trapezoids_of_the_samples_noise(q):
    sigma, dt, seconds = 0.01, 0.2, 60.0
    n = round(seconds / dt)
    s = _run(seconds, sigma, q)
    expected = (n - 0.5) * dt**2 * sigma**2 + n * q * dt**3 / 12.0
    assert s.position_cov[0, 0] == pytest.approx(expected, rel=1e-9)
    assert s.position_cov[1, 1] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(s.position_ned[:2], [60.0, 0.0], atol=1e-9)  # noise-free: exact


def test_the_reported_variance_is_the_spread_of_the_error_over_noisy_runs():
    """200 runs of 20 s with σ 2 cm/s: the sample variance of the north error against the reported one.
    With 200 runs the estimate's own 1-σ is √(2/200) = 10 %; ±30 % is three of them (the filtered
    velocity's covariance was 160 % too large)."""
    rng = np.random.default_rng(17)
    sigma, seconds = 0.02, 20.0
    errs, reported = [], None
    for _ in range(200):
        s = _run(seconds, sigma, 5e-4, rng)
        errs.append(s.position_ned[:2] - [seconds, 0.0])
        reported = s.position_cov[0, 0]
    e = np.array(errs)
    ratio = float(np.mean(e**2, axis=0).mean() / reported)
    print(f"empirical / reported variance: {ratio:.3f} ({math.sqrt(reported):.4f} m reported)")
    assert 0.7 < ratio < 1.3
