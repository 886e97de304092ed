"""``geometry.height_sigma`` against an independent derivation: central differences of the height of a
point recomputed from scratch (``rotation_zyx``, ``SonarMount``, ``ray_direction``) with each error source
perturbed in turn (issue 15 item 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common import geometry as g


def height_of(r, az, el, roll, pitch, yaw, tilt, altitude, lever, mount_roll, mount_yaw, gradient):
    """The height above the plane of the point at ``(r, az, el)`` in the sonar frame, written out."""
    mount = g.SonarMount(tilt_rad=tilt, lever_arm_m=tuple(lever), roll_rad=mount_roll, yaw_rad=mount_yaw)
    R_wb = g.rotation_zyx(roll, pitch, yaw)
    p_body = np.asarray(lever, float) + r * (mount.rotation @ g.ray_direction(az, el))
    world = R_wb @ p_body  # from the body origin
    # the plane's depth under the point, minus its own depth, both from the body origin's plane depth
    gn, ge = gradient
    return altitude - (world[2] - gn * world[0] - ge * world[1])


CASES = [
    # r, az, el, roll, pitch, yaw, tilt, lever, mount roll, mount yaw, gradient
    (6.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.2, (0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0)),
    (9.5, 0.3, 0.31, 0.05, -0.04, 1.2, 0.35, (1.2, 0.1, 0.4), 0.0, 0.0, (0.0, 0.0)),
    (25.0, -0.5, 0.2, -0.08, 0.06, -2.5, 0.26, (0.8, -0.2, 0.3), 0.02, -0.01, (0.04, -0.02)),
    (4.0, 0.45, 0.5, 0.2, 0.15, 0.7, 0.5, (0.3, 0.3, 0.6), -0.03, 0.02, (-0.05, 0.03)),
]


@pytest.mark.parametrize("case", CASES)
def test_height_sigma_matches_finite_differences_of_the_height(case):
    r, az, el, roll, pitch, yaw, tilt, lever, m_roll, m_yaw, grad = case
    sig = {"altitude": 0.04, "range": 0.011, "roll": 0.003, "pitch": 0.004, "yaw": 0.01, "tilt": 0.009}
    base = dict(
        r=r, az=az, el=el, roll=roll, pitch=pitch, yaw=yaw, tilt=tilt, altitude=7.0, lever=lever,
        mount_roll=m_roll, mount_yaw=m_yaw, gradient=grad,
    )  # fmt: skip
    names = {"altitude": "altitude", "range": "r", "roll": "roll", "pitch": "pitch", "yaw": "yaw"}
    names["tilt"] = "tilt"
    var = 0.0
    for source, arg in names.items():
        d = 1e-6
        hi = height_of(**{**base, arg: base[arg] + d})
        lo = height_of(**{**base, arg: base[arg] - d})
        var += ((hi - lo) / (2 * d) * sig[source]) ** 2
    expected = math.sqrt(var)

    mount = g.SonarMount(tilt_rad=tilt, lever_arm_m=lever, roll_rad=m_roll, yaw_rad=m_yaw)
    p_body = np.asarray(lever) + r * (mount.rotation @ g.ray_direction(az, el))
    got = g.height_sigma(
        p_body[None],
        g.rotation_zyx(roll, pitch, yaw),
        mount,
        None if grad == (0.0, 0.0) else grad,
        altitude_sigma_m=sig["altitude"],
        range_sigma_m=sig["range"],
        euler_sigma_rad=[sig["roll"], sig["pitch"], sig["yaw"]],
        tilt_sigma_rad=sig["tilt"],
    )
    assert got.shape == (1,)
    assert got[0] == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_each_source_alone_and_the_level_floor_ignores_yaw():
    """One source at a time: the altitude passes 1:1; on a level floor a heading error moves a point
    sideways only; a pitch error of δ at range r on a ray of elevation e below the horizontal moves the
    height by r·cos(e)·δ (level vehicle, centre beam, no lever arm)."""
    tilt, el, r = 0.3, 0.2, 10.0
    mount = g.SonarMount(tilt_rad=tilt)
    p_body = r * (mount.rotation @ g.ray_direction(0.0, el))
    R = np.eye(3)
    assert g.height_sigma(p_body[None], R, mount, altitude_sigma_m=0.05)[0] == pytest.approx(0.05)
    yaw_only = g.height_sigma(p_body[None], R, mount, euler_sigma_rad=[0, 0, 0.1])[0]
    assert yaw_only == pytest.approx(0, abs=1e-12)
    down = tilt + el  # the ray's depression below the horizontal
    got = g.height_sigma(p_body[None], R, mount, euler_sigma_rad=[0, 0.01, 0])[0]
    assert got == pytest.approx(r * math.cos(down) * 0.01, rel=1e-9)
    assert g.height_sigma(p_body[None], R, mount, tilt_sigma_rad=0.01)[0] == pytest.approx(got, rel=1e-9)
    got = g.height_sigma(p_body[None], R, mount, range_sigma_m=0.02)[0]
    assert got == pytest.approx(math.sin(down) * 0.02, rel=1e-9)
