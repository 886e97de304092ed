"""The depth sensor's kinematic filter that the altimeter's plane and its altitude share
(services.navigation.core._DepthFilter): its steady-state error against the discrete Riccati equation
(scipy), and what it takes out of each ping's altitude on a heaving vehicle over a flat floor.

Why it matters: each ping's altitude is the altimeter plane's depth minus the vehicle's depth; with the
raw depth sample the sensor's 2 cm noise reached every ping, and the mapper's grid, which keeps a cell's
highest confirmed top, turned that noise into box tops 1-3 cm high (the ARIS pass of test_process_aris).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from services.navigation.core import Navigator, NavigatorConfig, _DepthFilter

NS = 1_000_000_000


def test_the_filters_error_is_the_riccati_steady_state():
    sigma, accel, dt = 0.02, 0.05, 0.2
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = accel**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    H = np.array([[1.0, 0.0]])
    # the a-priori steady state (the filter's dual DARE), then its a-posteriori depth variance
    P = solve_discrete_are(F.T, H.T, Q, np.array([[sigma**2]]))
    post = P[0, 0] - P[0, 0] ** 2 / (P[0, 0] + sigma**2)
    rng = np.random.default_rng(5)
    kf = _DepthFilter(sigma, accel)
    # the truth: a heave of 5 cm at an 8 s period (acceleration 0.031 m/s², inside the filter's 0.05)
    t = np.arange(0.0, 600.0, dt)
    truth = 10.0 + 0.05 * np.sin(2 * math.pi * t / 8.0)
    measured = truth + sigma * rng.standard_normal(t.size)
    est = np.array([kf.update(int(x * NS), z) for x, z in zip(t, measured, strict=True)])
    err = (est - truth)[100:]  # past the start
    rms = float(np.sqrt(np.mean(err**2)))
    print(f"filtered depth rms {rms * 100:.2f} cm, Riccati {math.sqrt(post) * 100:.2f} cm, raw 2 cm")
    # the model's error (a sinusoid is no white acceleration: a band), and under the raw samples' 2 cm
    assert 0.7 * math.sqrt(post) < rms < 1.3 * math.sqrt(post)
    assert rms < 0.75 * sigma
    assert abs(float(np.mean(err))) < 0.2 * math.sqrt(post)  # no bias from the heave


def test_a_heaving_vehicles_altitude_carries_less_than_the_depth_sensors_noise():
    # a flat floor at 11.6 m, the vehicle heaving 5 cm at 8 s about 10 m, going north at 0.5 m/s; the
    # altimeter and the depth sensor both 2 cm at 10 Hz (the simulator's sensors); the truth is 1.6 - heave
    nav = Navigator(NavigatorConfig())
    rng = np.random.default_rng(9)
    t0 = 1_700_000_000 * NS
    errors = []
    for k in range(600):
        ts = k / 10.0
        t = t0 + int(round(ts * NS))
        d = 10.0 + 0.05 * math.sin(2 * math.pi * ts / 8.0)
        nav.add_attitude(t, 0.0, 0.0, 0.0)
        nav.add_ground_velocity(t, (0.5, 0.0, 0.0), frame="earth")
        nav.add_depth(t, d + 0.02 * rng.standard_normal())
        nav.add_altitude(t, (11.6 - d) + 0.02 * rng.standard_normal(), 0.02)
        if ts >= 10.0:
            errors.append(nav.state_at(t).altitude_m - (11.6 - d))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    print(f"altitude rms {rms * 100:.2f} cm against each sensor's 2 cm")
    assert rms < 0.012  # the raw depth sample alone would put 2 cm into every altitude
