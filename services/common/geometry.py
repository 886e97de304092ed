"""Frames, rotations and sonar geometry: written once, used by the simulator, the mapper and the tracker.

Conventions (DESIGN.md, "Conventions"):

* World frame **NED**: x north, y east, z down, metres.
* Body frame **FRD**: x forward, y starboard, z down.
* Attitude roll φ, pitch θ, yaw ψ in radians, ZYX order: ``R = Rz(ψ)·Ry(θ)·Rx(φ)`` maps body
  vectors to world vectors. Positive pitch is nose up, positive roll is starboard down.
* Sonar frame: x along the boresight, y to starboard, z down (the body frame of a sonar that is
  bolted on level and looking forward). The sonar is mounted at a lever arm (body frame) and
  tilted down by ``tilt`` (positive down), i.e. ``R_body_sonar = Ry(-tilt)``; an optional mount
  yaw/roll completes the mount rotation.
* A sample of the polar image sits at slant range ``r``, azimuth ``a`` (positive to starboard) and
  an unknown elevation ``e`` (positive **down**, the depression below the boresight); its position in the
  sonar frame is ``r·u(a, e)`` with ``u = [cos e cos a, cos e sin a, sin e]``. The rays of one beam
  leave between ``e = -s/2`` and ``e = +s/2`` (``s`` the vertical beam width).
* Polar image rows ↔ range, columns ↔ beam (paper 001 eq. 1-4, written 0-based here):
  ``r_i = r_min + ε_r (i + 0.5)``, ``ε_r = (r_max - r_min)/M``.

Every function takes SI units and radians and broadcasts over leading array dimensions where that is
natural. Nothing here imports the transport.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "JANUS_AZIMUTHS_XY_RAD",
    "janus_beam_directions",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_zyx",
    "euler_zyx",
    "R_ENU_NED",
    "quaternion_xyzw",
    "wrap_angle",
    "skew",
    "so3_exp",
    "so3_log",
    "interpolate_rotation",
    "euler_rates_to_body_rates",
    "body_rates_to_euler_rates",
    "SonarMount",
    "sonar_pose",
    "ray_direction",
    "polar_to_sonar_xyz",
    "sonar_xyz_to_polar",
    "world_to_sonar_polar",
    "sonar_polar_to_world",
    "effective_region",
    "floor_down",
    "effective_region_centre_beam",
    "EffectiveRegionTable",
    "range_of_row",
    "row_of_range",
    "range_resolution",
    "ray_direction_derivatives",
    "elevation_on_plane",
    "sonar_polar_jacobian",
    "height_sigma",
]


# --------------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------------


def rot_x(angle: float) -> np.ndarray:
    """Rotation about x by ``angle`` (rad), active (rotates vectors)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y by ``angle`` (rad), active."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` (rad), active."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_zyx(roll, pitch, yaw) -> np.ndarray:
    """Body→world rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)``; broadcasts to shape ``(..., 3, 3)``."""
    roll, pitch, yaw = np.broadcast_arrays(
        np.asarray(roll, float), np.asarray(pitch, float), np.asarray(yaw, float)
    )
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def euler_zyx(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`rotation_zyx`: ``(roll, pitch, yaw)`` in rad, yaw and roll in (-π, π]."""
    R = np.asarray(R, float)
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return roll, pitch, yaw


# World NED -> world ENU (x east, y north, z up, REP-103's world axes): ``v_enu = R_ENU_NED @ v_ned``.
# A proper rotation (det +1; 180 deg about (1, 1, 0)/sqrt 2), so it is a transform, not a mirror.
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def quaternion_xyzw(R) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` (``w >= 0``) of a rotation matrix: a 3x3 array, or the row-major
    9-tuple of :func:`rotation_zyx_fast`. Hamilton convention, as ROS and Foxglove take it
    (``R v = q v q*``). Shepperd's method: it divides by the largest of the trace and the diagonal terms,
    so it stays accurate near 180 deg. Plain floats throughout (called once a ping)."""
    if not (isinstance(R, tuple) and len(R) == 9):
        R = tuple(float(v) for v in np.asarray(R, float).reshape(9))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    t = m00 + m11 + m22
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    n = -n if q[3] < 0.0 else n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def wrap_angle(angle):
    """Wrap to [-π, π)."""
    return (np.asarray(angle, float) + np.pi) % (2.0 * np.pi) - np.pi


def skew(w) -> np.ndarray:
    """``skew(w) @ v == cross(w, v)``; broadcasts to ``(..., 3, 3)``."""
    w = np.asarray(w, float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def so3_exp(w) -> np.ndarray:
    """Rodrigues: the rotation by angle ``|w|`` about ``w/|w|``; broadcasts."""
    w = np.asarray(w, float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R) -> np.ndarray:
    """Rotation vector of ``R`` (inverse of :func:`so3_exp`, angle in [0, π]); broadcasts."""
    R = np.asarray(R, float)
    cos_t = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    vee = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1
    )
    # R - Rᵀ = 2 sin θ [n]ₓ, so |vee| = 2 sin θ: atan2 is well conditioned at every angle, where
    # arccos of the trace loses half the digits near 0 and near π.
    sin_t = 0.5 * np.linalg.norm(vee, axis=-1)
    theta = np.arctan2(sin_t, cos_t)
    out = np.empty(R.shape[:-2] + (3,))
    small = theta < 1e-6
    near_pi = np.pi - theta < 1e-3
    regular = ~(small | near_pi)
    out[small] = 0.5 * vee[small]
    out[regular] = (theta[regular] / (2.0 * sin_t[regular]))[..., None] * vee[regular]
    if np.any(near_pi):
        # Near π, vee is tiny; recover the axis from the symmetric part
        # (R + Rᵀ)/2 = cos θ·I + (1 - cos θ)·n nᵀ, which carries no sin θ term.
        Rp = R[near_pi]
        c = cos_t[near_pi][..., None, None]
        B = (0.5 * (Rp + np.swapaxes(Rp, -1, -2)) - c * np.eye(3)) / (1.0 - c)
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        cols = B[np.arange(len(k)), :, k]
        n = cols / np.linalg.norm(cols, axis=-1, keepdims=True)
        sign = np.sign(np.sum(n * vee[near_pi], axis=-1))
        sign[sign == 0] = 1.0
        out[near_pi] = (sign * theta[near_pi])[..., None] * n
    return out


def interpolate_rotation(R0: np.ndarray, R1: np.ndarray, alpha) -> np.ndarray:
    """Geodesic interpolation on SO(3): ``R0·exp(alpha·log(R0ᵀR1))``; ``alpha`` may extrapolate."""
    alpha = np.asarray(alpha, float)
    delta = so3_log(np.swapaxes(R0, -1, -2) @ R1)
    return R0 @ so3_exp(alpha[..., None] * delta)


def euler_rates_to_body_rates(roll, pitch, roll_rate, pitch_rate, yaw_rate) -> np.ndarray:
    """Body angular velocity ``ω = [p, q, r]`` (FRD, rad/s) from ZYX Euler angle rates."""
    sr, cr = np.sin(roll), np.cos(roll)
    sp, cp = np.sin(pitch), np.cos(pitch)
    p = roll_rate - sp * yaw_rate
    q = cr * pitch_rate + sr * cp * yaw_rate
    r = -sr * pitch_rate + cr * cp * yaw_rate
    return np.stack(np.broadcast_arrays(p, q, r), axis=-1)


def body_rates_to_euler_rates(roll, pitch, omega) -> np.ndarray:
    """ZYX Euler angle rates ``[φ̇, θ̇, ψ̇]`` from body rates ``ω`` (singular at pitch ±90°)."""
    omega = np.asarray(omega, float)
    p, q, r = omega[..., 0], omega[..., 1], omega[..., 2]
    sr, cr = np.sin(roll), np.cos(roll)
    tp, cp = np.tan(pitch), np.cos(pitch)
    roll_rate = p + sr * tp * q + cr * tp * r
    pitch_rate = cr * q - sr * r
    yaw_rate = (sr * q + cr * r) / cp
    return np.stack([roll_rate, pitch_rate, yaw_rate], axis=-1)


# --------------------------------------------------------------------------------------------
# The sonar on the vehicle
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SonarMount:
    """Where the sonar sits on the vehicle.

    ``lever_arm_m``: sonar acoustic centre in the body frame (FRD, m).
    ``tilt_rad``: depression of the boresight below the body x axis (positive down).
    ``yaw_rad`` / ``roll_rad``: mount misalignment (normally zero).
    """

    tilt_rad: float
    lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    rotation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Sonar→body: first roll about the boresight, then tilt down (pitch by -tilt), then mount yaw.
        R = rot_z(self.yaw_rad) @ rot_y(-self.tilt_rad) @ rot_x(self.roll_rad)
        object.__setattr__(self, "rotation", R)

    @property
    def lever_arm(self) -> np.ndarray:
        return np.asarray(self.lever_arm_m, float)


def sonar_pose(position_ned, R_world_body, mount: SonarMount) -> tuple[np.ndarray, np.ndarray]:
    """Sonar position (NED, m) and sonar→world rotation from the vehicle pose and the mount."""
    R_world_body = np.asarray(R_world_body, float)
    p = np.asarray(position_ned, float) + R_world_body @ mount.lever_arm
    return p, R_world_body @ mount.rotation


def ray_direction(azimuth, elevation) -> np.ndarray:
    """Unit vector ``u(a, e)`` in the sonar frame; broadcasts to ``(..., 3)``."""
    azimuth, elevation = np.asarray(azimuth, float), np.asarray(elevation, float)
    if azimuth.shape != elevation.shape:
        azimuth, elevation = np.broadcast_arrays(azimuth, elevation)
    ce = np.cos(elevation)
    u = np.empty(azimuth.shape + (3,))
    np.multiply(ce, np.cos(azimuth), out=u[..., 0])
    np.multiply(ce, np.sin(azimuth), out=u[..., 1])
    np.sin(elevation, out=u[..., 2])
    return u


def polar_to_sonar_xyz(r, azimuth, elevation) -> np.ndarray:
    """Sonar-frame position of a point at slant range ``r`` (m), azimuth and elevation (rad)."""
    return np.asarray(r, float)[..., None] * ray_direction(azimuth, elevation)


def sonar_xyz_to_polar(xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`polar_to_sonar_xyz`: ``(r, azimuth, elevation)``."""
    xyz = np.asarray(xyz, float)
    r = np.linalg.norm(xyz, axis=-1)
    azimuth = np.arctan2(xyz[..., 1], xyz[..., 0])
    elevation = np.arcsin(np.clip(xyz[..., 2] / np.where(r > 0, r, 1.0), -1.0, 1.0))
    return r, azimuth, elevation


def world_to_sonar_polar(points_ned, sonar_position, R_world_sonar):
    """Exact projection of world points (NED) into the sonar: ``(r, azimuth, elevation)``."""
    rel = np.asarray(points_ned, float) - np.asarray(sonar_position, float)
    xyz = rel @ np.asarray(R_world_sonar, float)  # Rᵀ·rel for row vectors
    return sonar_xyz_to_polar(xyz)


def sonar_polar_to_world(r, azimuth, elevation, sonar_position, R_world_sonar) -> np.ndarray:
    """World position (NED) of the sample at ``(r, azimuth, elevation)``."""
    xyz = polar_to_sonar_xyz(r, azimuth, elevation)
    return xyz @ np.asarray(R_world_sonar, float).T + np.asarray(sonar_position, float)


def floor_down(R_world_sonar, floor_gradient=None) -> np.ndarray:
    """The seafloor plane's "down" seen in the sonar frame, ``q`` (3,): a sonar-frame ray ``u`` closes on
    the plane by ``q·u`` metres of height per metre of range.

    Level floor (``floor_gradient`` None): world down, ``R_world_sonar[2, :]``. A plane whose depth grows
    by ``g = (g_n, g_e)`` per metre north and east (``z = z_0 + g_n n + g_e e``, NED): a point ``s + r·R u``
    is on it when ``s_z + r (R u)_z = z(s) + r g·(R u)_{n,e}``, so ``r = h / q·u`` with ``h = z(s) - s_z``
    (the plane's depth under the sonar minus the sonar's, measured vertically) and
    ``q = R[2] - g_n R[0] - g_e R[1]``, the plane's (unnormalised) normal ``(-g_n, -g_e, 1)`` in the sonar
    frame. A height above that plane is then ``h - r·q·u`` for the point at range ``r`` on ``u``."""
    R = np.asarray(R_world_sonar, float)
    if floor_gradient is None:
        return R[2]
    gn, ge = (float(x) for x in floor_gradient)
    return R[2] - gn * R[0] - ge * R[1]


def effective_region(altitude_m, R_world_sonar, azimuths, vertical_width_rad, floor_gradient=None):
    """Per-beam effective region on a flat, level seafloor ``altitude_m`` below the sonar, or on a sloped
    plane of ``floor_gradient`` (see :func:`floor_down`; ``altitude_m`` is then the plane's depth under
    the sonar minus the sonar's).

    For each beam azimuth the rays of the beam span elevations ``[-s/2, +s/2]``; the world-down
    component of ray ``u(a, e)`` is ``d(e) = A cos e + B sin e`` with ``A, B`` from the full
    sonar→world rotation (vehicle roll and pitch, mount tilt). The nearest seafloor return is on the
    ray that points most steeply down (``r_emin = h / max d``) and the farthest on the shallowest
    (``r_emax = h / min d``, ``inf`` where that ray never meets the seafloor). This generalises paper
    001 eq. 5-6, which is the centre beam with a level vehicle.

    Returns ``(r_emin, r_emax, e_steep, e_shallow)``: ranges (m) and the elevations (rad) of the
    steepest and shallowest rays, each of the shape of ``azimuths``.
    """
    az = np.asarray(azimuths, float)
    q = floor_down(R_world_sonar, floor_gradient)
    half = 0.5 * float(vertical_width_rad)
    # down component of R·u(a,e): R[2,:]·[cos e cos a, cos e sin a, sin e] (q·u on a sloped plane)
    A = q[0] * np.cos(az) + q[1] * np.sin(az)
    B = np.broadcast_to(q[2], az.shape)
    candidates = [np.full(az.shape, -half), np.full(az.shape, half)]
    e_star = np.arctan2(B, A)  # maximiser of A cos e + B sin e
    inside = (e_star > -half) & (e_star < half)
    candidates.append(np.where(inside, e_star, -half))
    e_min_c = e_star + np.pi  # minimiser, wrapped into (-π, π]
    e_min_c = wrap_angle(e_min_c)
    inside_min = (e_min_c > -half) & (e_min_c < half)
    candidates.append(np.where(inside_min, e_min_c, half))
    E = np.stack(candidates)
    D = A[None] * np.cos(E) + B[None] * np.sin(E)
    i_max = np.argmax(D, axis=0)
    i_min = np.argmin(D, axis=0)
    take = np.arange(az.size).reshape(az.shape)
    d_max = D.reshape(4, -1)[i_max.ravel(), take.ravel()].reshape(az.shape)
    d_min = D.reshape(4, -1)[i_min.ravel(), take.ravel()].reshape(az.shape)
    e_steep = E.reshape(4, -1)[i_max.ravel(), take.ravel()].reshape(az.shape)
    e_shallow = E.reshape(4, -1)[i_min.ravel(), take.ravel()].reshape(az.shape)
    h = float(altitude_m)
    with np.errstate(divide="ignore"):
        r_emin = np.where(d_max > 0, h / np.where(d_max > 0, d_max, 1.0), np.inf)
        r_emax = np.where(d_min > 0, h / np.where(d_min > 0, d_min, 1.0), np.inf)
    return r_emin, r_emax, e_steep, e_shallow


class EffectiveRegionTable:
    """Per-fan fast twin of :func:`effective_region`: the trigonometry of one fan, kept for every ping.

    ``EffectiveRegionTable(azimuths, vertical_width_rad)(altitude_m, R_world_sonar)`` returns what
    ``effective_region(altitude_m, R_world_sonar, azimuths, vertical_width_rad)`` returns,
    ``(r_emin, r_emax, e_steep, e_shallow)`` (m, m, rad, rad; shape ``(N,)``), with the candidates in
    closed form instead of stacked. With ``q = R_world_sonar[2, :]`` (world down seen in the sonar frame)
    the down component of ``u(a, e)`` is ``d(e) = A cos e + B sin e``, ``A = q_x cos a + q_y sin a``,
    ``B = q_z``, linear in ``q``: the end-point values ``d(∓s/2)`` are one ``(2N, 3)`` table times ``q``.
    Over ``[-s/2, s/2]`` the maximum is ``ρ = hypot(A, B)`` where ``e* = atan2(B, A)`` lies strictly
    inside (``A tan(s/2) > |B|``), else the larger end point (ties: ``-s/2``, as :func:`effective_region`);
    the minimum is ``-ρ`` where ``e* + π`` lies inside (``-A tan(s/2) > |B|``), else the smaller end point.
    For ``0 < s < π``. ``r = h/d`` where ``d > 0``, ``inf`` elsewhere.
    """

    def __init__(self, azimuths, vertical_width_rad: float) -> None:
        az = np.asarray(azimuths, float).reshape(-1)
        self.azimuths = az
        self.half = 0.5 * float(vertical_width_rad)
        ch, sh = math.cos(self.half), math.sin(self.half)
        self._tan_half = math.tan(self.half)
        self._cs = np.column_stack([np.cos(az), np.sin(az)])  # (N, 2): A = cs @ q[:2]
        ends = np.zeros((2, az.size, 3))
        ends[:, :, 0] = ch * np.cos(az)
        ends[:, :, 1] = ch * np.sin(az)
        ends[0, :, 2] = -sh  # d(-s/2) = A cos(s/2) - B sin(s/2)
        ends[1, :, 2] = sh  # d(+s/2) = A cos(s/2) + B sin(s/2)
        self._ends = ends.reshape(2 * az.size, 3)
        self._u_ends = ends.copy()  # [u(a, -s/2), u(a, +s/2)] (2, N, 3), for steepest_rays
        self._u_ends.setflags(write=False)
        self._signs = np.array([-self.half, self.half])

    def __call__(self, altitude_m: float, R_world_sonar, floor_gradient=None):
        """``(r_emin, r_emax, e_steep, e_shallow)`` exactly as :func:`effective_region`."""
        r, e_steep, e_shallow = self._solve(altitude_m, floor_down(R_world_sonar, floor_gradient), True)
        return r[0], r[1], e_steep, e_shallow

    def boundaries(
        self, altitude_m: float, R_world_sonar, floor_gradient=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """What a mapper needs per ping: ``(r, e_steep)``, ``r = [r_emin, r_emax]`` stacked ``(2, N)``."""
        r, e_steep, _ = self._solve(altitude_m, floor_down(R_world_sonar, floor_gradient), False)
        return r, e_steep

    def steepest_rays(
        self, altitude_m: float, R_world_sonar, floor_gradient=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per ping, for a mapper that puts points on the steepest ray: ``(r, u_steep)``.

        ``r = [r_emin, r_emax]`` ``(2, N)`` equal to :meth:`boundaries`'s (m, ``inf`` where the ray never
        meets the seafloor); ``u_steep`` ``(N, 3)`` the sonar-frame unit vector ``u(a_j, e_steep(j))``
        (``ray_direction`` of :meth:`boundaries`'s ``e_steep``), read-only, possibly shared between calls.

        The fast case, every forward-looking sonar's: no beam has an interior extremum
        (``hypot(q_x, q_y)·tan(s/2) <= |q_z|`` bounds every ``|A_j| tan(s/2)``: the tilt is short of
        ``90° - s/2``) and ``d(+s/2) - d(-s/2) = 2 q_z sin(s/2)`` is far from 0, so the same end of the
        beam is the steepest on every beam (``+s/2`` when ``q_z > 0``): ``r`` is one division and
        ``u_steep`` a row of the fan's own table ``u(a, ∓s/2)``. Elsewhere this is :meth:`boundaries`
        followed by :func:`ray_direction`. ``floor_gradient``: a sloped plane (:func:`floor_down`).
        """
        q = floor_down(R_world_sonar, floor_gradient)
        qx, qy, qz = q.tolist()
        if (
            math.hypot(qx, qy) * self._tan_half * (1.0 + 1e-9) > abs(qz)  # margin for rounding in A_j
            or abs(qz) * math.sin(self.half) < 1e-9  # the two ends nearly tie: compare them per beam
        ):
            r, e_steep, _ = self._solve(altitude_m, q, False)
            return r, ray_direction(self.azimuths, e_steep)
        ends = (self._ends @ q).reshape(2, self.azimuths.size)  # d(-s/2), d(+s/2)
        if qz > 0.0:  # d(+s/2) > d(-s/2) on every beam: [d_max, d_min] = [d(+s/2), d(-s/2)]
            ext, u_steep = ends[::-1], self._u_ends[1]
        else:
            ext, u_steep = ends, self._u_ends[0]
        h = float(altitude_m)
        if float(np.minimum.reduce(ends, axis=None)) > 0.0:  # every ray of the fan meets the seafloor
            return np.divide(h, ext), u_steep
        r = np.full(ext.shape, np.inf)
        np.divide(h, ext, out=r, where=ext > 0)
        return r, u_steep

    def _solve(self, altitude_m, q, want_shallow: bool):
        """``q``: the floor's down in the sonar frame (:func:`floor_down`)."""
        n = self.azimuths.size
        ends = (self._ends @ q).reshape(2, n)  # d(-s/2), d(+s/2)
        hi_steeper = ends[1] > ends[0]
        ext = np.where(hi_steeper, ends[::-1], ends)  # [d_max, d_min]: ties give equal values
        e_steep = self._signs[hi_steeper.view(np.int8)]
        e_shallow = self._signs[(ends[1] < ends[0]).view(np.int8)] if want_shallow else None  # ties: -s/2
        A = self._cs @ q[:2]
        B = float(q[2])
        At = A * self._tan_half
        if (np.abs(At) > abs(B)).any():  # e* or e* + π strictly inside the beam: an interior extremum
            inside_max = At > abs(B)
            inside_min = -At > abs(B)
            rho = np.hypot(A, B)
            e_star = np.arctan2(B, A)
            ext[0] = np.where(inside_max, rho, ext[0])
            ext[1] = np.where(inside_min, -rho, ext[1])
            e_steep = np.where(inside_max, e_star, e_steep)
            if want_shallow:
                e_back = np.where(e_star > 0, e_star - np.pi, e_star + np.pi)
                e_shallow = np.where(inside_min, e_back, e_shallow)
        r = np.full(ext.shape, np.inf)
        np.divide(float(altitude_m), ext, out=r, where=ext > 0)
        return r, e_steep, e_shallow


def effective_region_centre_beam(altitude_m: float, tilt_rad: float, vertical_width_rad: float):
    """Paper 001 eq. 5-6: ``r_emin = h/sin(t+s/2)``, ``r_emax = h/sin(t-s/2)`` (centre beam, level)."""
    r_emin = altitude_m / np.sin(tilt_rad + 0.5 * vertical_width_rad)
    low = tilt_rad - 0.5 * vertical_width_rad
    r_emax = altitude_m / np.sin(low) if low > 0 else np.inf
    return r_emin, r_emax


# --------------------------------------------------------------------------------------------
# DVL beams
# --------------------------------------------------------------------------------------------

# A 4-beam Janus DVL with its beams in the instrument's x-z and y-z planes: +x, -x, +y, -y.
JANUS_AZIMUTHS_XY_RAD = (0.0, math.pi, 0.5 * math.pi, -0.5 * math.pi)


def janus_beam_directions(beam_angle_rad: float, azimuths_rad=JANUS_AZIMUTHS_XY_RAD) -> np.ndarray:
    """Unit vectors ``(n, 3)`` of down-looking DVL beams in the instrument frame (FRD axes).

    Each beam leans ``beam_angle_rad`` away from the instrument's z axis (down) towards azimuth
    ``azimuths_rad[k]`` (from x, positive towards y): ``[sin b cos a, sin b sin a, cos b]``.
    """
    az = np.asarray(azimuths_rad, float)
    b = float(beam_angle_rad)
    return np.column_stack([np.sin(b) * np.cos(az), np.sin(b) * np.sin(az), np.full(az.shape, np.cos(b))])


# --------------------------------------------------------------------------------------------
# Polar image indexing
# --------------------------------------------------------------------------------------------


def range_resolution(range_min_m: float, range_max_m: float, n_ranges: int) -> float:
    """Paper 001 eq. 3: ``ε_r = (r_max - r_min) / M``."""
    return (range_max_m - range_min_m) / n_ranges


def range_of_row(row, range_min_m: float, range_max_m: float, n_ranges: int):
    """Range (m) at the centre of row ``row`` (0-based; fractional rows allowed). Paper 001 eq. 1."""
    eps = range_resolution(range_min_m, range_max_m, n_ranges)
    return range_min_m + eps * (np.asarray(row, float) + 0.5)


def row_of_range(r, range_min_m: float, range_max_m: float, n_ranges: int):
    """Fractional 0-based row of range ``r`` (inverse of :func:`range_of_row`)."""
    eps = range_resolution(range_min_m, range_max_m, n_ranges)
    return (np.asarray(r, float) - range_min_m) / eps - 0.5


# --------------------------------------------------------------------------------------------
# A sample on a horizontal plane, and derivatives of the polar projection
# --------------------------------------------------------------------------------------------


def ray_direction_derivatives(azimuth, elevation) -> tuple[np.ndarray, np.ndarray]:
    """Partial derivatives ``(∂u/∂a, ∂u/∂e)`` of :func:`ray_direction`, each ``(..., 3)``, per rad.

    ``∂u/∂a = [-cos e sin a, cos e cos a, 0]`` and ``∂u/∂e = [-sin e cos a, -sin e sin a, cos e]``;
    both are orthogonal to ``u``.
    """
    azimuth, elevation = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    ce, se = np.cos(elevation), np.sin(elevation)
    ca, sa = np.cos(azimuth), np.sin(azimuth)
    du_da = np.stack([-ce * sa, ce * ca, np.zeros_like(ce)], axis=-1)
    du_de = np.stack([-se * ca, -se * sa, ce], axis=-1)
    return du_da, du_de


def elevation_on_plane(range_m, azimuth, R_world_sonar, depth_below_sonar_m):
    """Elevation (rad, positive down) of the sample ``(r, a)`` that lies on a horizontal plane.

    The plane is ``depth_below_sonar_m`` metres below the sonar's acoustic centre (world down,
    NED z; negative puts it above). The sample at ``(r, a, e)`` is on it when the world-down
    component of ``r·R_world_sonar·u(a, e)`` equals the depth ``D``. With ``q`` the world down axis
    seen in the sonar frame (the third row of ``R_world_sonar``) that reads
    ``A cos e + B sin e = D / r``, ``A = q_x cos a + q_y sin a``, ``B = q_z``, i.e.
    ``ρ cos(e - e*) = D / r`` with ``ρ = hypot(A, B)`` and ``e* = atan2(B, A)`` the elevation of
    the steepest-down ray of that beam. Of the two roots ``e* ∓ arccos(D/(rρ))`` the one returned
    is ``e* - arccos(…)``, the intersection on the forward side of the steepest ray (for a level
    sonar tilted by ``t``: ``e = arcsin(D/r) - t``, paper 001 eq. 11's geometry); the other root lies
    behind the nadir.

    Broadcasts over ``range_m``, ``azimuth`` and ``depth_below_sonar_m``; ``R_world_sonar`` is one
    ``(3, 3)`` rotation. Returns ``(elevation, valid)``: ``valid`` is false (and the elevation NaN)
    where no ray of that azimuth meets the plane at that range or the root is behind the sonar
    (``cos e <= 0``).
    """
    R = np.asarray(R_world_sonar, float)
    r, a, depth = np.broadcast_arrays(
        np.asarray(range_m, float), np.asarray(azimuth, float), np.asarray(depth_below_sonar_m, float)
    )
    A = R[2, 0] * np.cos(a) + R[2, 1] * np.sin(a)
    B = np.broadcast_to(R[2, 2], A.shape)
    rho = np.hypot(A, B)
    e_steep = np.arctan2(B, A)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = depth / (r * rho)
    valid = (r > 0) & (rho > 0) & np.isfinite(c) & (np.abs(c) <= 1.0)
    e = wrap_angle(e_steep - np.arccos(np.clip(np.where(valid, c, 0.0), -1.0, 1.0)))
    valid &= np.cos(e) > 0
    return np.where(valid, e, np.nan), valid


def height_sigma(
    points_body,
    R_world_body,
    mount: SonarMount,
    floor_gradient=None,
    *,
    altitude_sigma_m: float = 0.0,
    range_sigma_m: float = 0.0,
    euler_sigma_rad=None,
    tilt_sigma_rad: float = 0.0,
) -> np.ndarray:
    """1-σ (m) of the heights the mapper gives its points, from the errors of what it was told (issue 15
    item 7): first-order propagation, the error sources independent.

    A point at body position ``p_b`` (``(K, 3)`` FRD, m: ``l + r·R_body_sonar·u``) stands
    ``h = a - n·(R_world_body·p_b)`` above the seafloor plane, ``a`` the altitude of the body origin and
    ``n = (-g_n, -g_e, 1)`` the plane's normal (:func:`floor_down`, in the world frame; ``(0, 0, 1)`` for a
    level floor). The lever arm's share of the sonar's altitude is in it: this is the mapper's height
    (``h_s - r·q·u``, ``h_s = a - n·R_wb l``) written once. Its derivatives:

    - altitude ``a``: 1, with ``altitude_sigma_m`` (navigation's altitude σ);
    - slant range ``r``: ``-n·R_wb (p_b - l)/r``, with ``range_sigma_m`` (the edge's range σ);
    - roll, pitch, yaw (``R_wb = R_z(ψ) R_y(θ) R_x(φ)``, :func:`rotation_zyx`): ``-n·∂R_wb/∂φ p_b`` with
      ``∂R_wb/∂φ p = R_wb (x̂ × p)``, ``∂R_wb/∂θ p = R_wb ((R_x(φ)ᵀ ŷ) × p)``, ``∂R_wb/∂ψ p = ẑ × R_wb p``,
      with ``euler_sigma_rad`` ``(3,)`` (navigation's attitude σ; None: none);
    - the mount's tilt (``R_body_sonar = R_z(yaw_m) R_y(-t) R_x(roll_m)``, :class:`SonarMount`):
      ``∂p_b/∂t = (R_body_sonar R_x(roll_m)ᵀ(-ŷ)) × (p_b - l)``, with ``tilt_sigma_rad`` (its calibration).

    Not in it: the error of the beam's own edge (where the steepest ray really is: a beam pattern or a
    vertical width off its data sheet) and of the plane's gradient; the heading and position errors move a
    point sideways, not up. Tested against finite differences of the height through :func:`rotation_zyx`
    and :class:`SonarMount` (tests/unit/test_height_sigma.py).
    """
    pb = np.asarray(points_body, float).reshape(-1, 3)
    R = np.asarray(R_world_body, float)
    n = np.array([0.0, 0.0, 1.0])
    if floor_gradient is not None:
        gn, ge = (float(x) for x in floor_gradient)
        n = np.array([-gn, -ge, 1.0])
    lever = mount.lever_arm
    rel = pb - lever
    r = np.linalg.norm(rel, axis=1)
    var = np.full(pb.shape[0], float(altitude_sigma_m) ** 2)
    nR = n @ R  # n·R_wb p = (Rᵀ n)·p
    with np.errstate(invalid="ignore", divide="ignore"):
        d_range = np.where(r > 0, (rel @ nR) / np.where(r > 0, r, 1.0), 0.0)
    var += (d_range * float(range_sigma_m)) ** 2
    if euler_sigma_rad is not None:
        s_roll, s_pitch, s_yaw = (float(x) for x in np.asarray(euler_sigma_rad, float).reshape(3))
        roll = math.atan2(R[2, 1], R[2, 2])
        pitch_axis = rot_x(roll).T @ np.array([0.0, 1.0, 0.0])
        d_roll = np.cross(np.array([1.0, 0.0, 0.0]), pb) @ nR
        d_pitch = np.cross(pitch_axis, pb) @ nR
        d_yaw = np.cross(np.array([0.0, 0.0, 1.0]), pb @ R.T) @ n
        var += (d_roll * s_roll) ** 2 + (d_pitch * s_pitch) ** 2 + (d_yaw * s_yaw) ** 2
    if tilt_sigma_rad:
        axis = mount.rotation @ (rot_x(mount.roll_rad).T @ np.array([0.0, -1.0, 0.0]))
        d_tilt = np.cross(axis, rel) @ nR
        var += (d_tilt * float(tilt_sigma_rad)) ** 2
    return np.sqrt(var)


def sonar_polar_jacobian(xyz) -> np.ndarray:
    """Jacobian ``∂(r, a, e)/∂(x, y, z)`` of :func:`sonar_xyz_to_polar`, shape ``(..., 3, 3)``.

    Rows: ``∂r = p/r``; ``∂a = [-y, x, 0]/ρ²``; ``∂e = [-x z/ρ, -y z/ρ, ρ]/r²``, ``ρ = hypot(x, y)``
    (units 1, rad/m, rad/m). Times a velocity in the sonar frame it gives the polar rates
    ``(ṙ, ȧ, ė)``. Singular on the sonar's z axis (``ρ = 0``).
    """
    xyz = np.asarray(xyz, float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    rho2 = x * x + y * y
    rho = np.sqrt(rho2)
    r2 = rho2 + z * z
    r = np.sqrt(r2)
    J = np.empty(xyz.shape[:-1] + (3, 3))
    J[..., 0, :] = xyz / r[..., None]
    J[..., 1, 0], J[..., 1, 1], J[..., 1, 2] = -y / rho2, x / rho2, 0.0
    J[..., 2, 0], J[..., 2, 1], J[..., 2, 2] = -x * z / (rho * r2), -y * z / (rho * r2), rho / r2
    return J


# --------------------------------------------------------------------------------------------
# Scalar fast path: one rotation at a time, in plain floats
# --------------------------------------------------------------------------------------------
# Per-ping code (navigation's state_at) handles one 3x3 rotation at a time, where numpy's per-call
# overhead dominates (interpolate_rotation costs ~100x the arithmetic). These are plain-float twins
# of rotation_zyx / euler_zyx / so3_exp / so3_log / interpolate_rotation with the same conventions;
# a rotation is a row-major 9-tuple ``(r00, r01, r02, r10, ..., r22)``, a vector a 3-tuple.
# tests/unit/test_navigation_geometry_fast.py checks each against its numpy twin.

Mat3 = tuple[float, float, float, float, float, float, float, float, float]
Vec3 = tuple[float, float, float]


def rotation_zyx_fast(roll: float, pitch: float, yaw: float) -> Mat3:
    """Body→world ``Rz(yaw)·Ry(pitch)·Rx(roll)`` as a row-major 9-tuple (twin of :func:`rotation_zyx`)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    )  # fmt: skip


def euler_zyx_fast(R: Mat3) -> Vec3:
    """``(roll, pitch, yaw)`` (rad) of a 9-tuple rotation (twin of :func:`euler_zyx`)."""
    return (
        math.atan2(R[7], R[8]),
        -math.asin(max(-1.0, min(1.0, R[6]))),
        math.atan2(R[3], R[0]),
    )


def mat3_mul(A: Mat3, B: Mat3) -> Mat3:
    """``A·B`` of two 9-tuples."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (
        a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8,
    )  # fmt: skip


def mat3_tmul(A: Mat3, B: Mat3) -> Mat3:
    """``Aᵀ·B`` of two 9-tuples (the relative rotation ``R0ᵀR1``)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (
        a0 * b0 + a3 * b3 + a6 * b6, a0 * b1 + a3 * b4 + a6 * b7, a0 * b2 + a3 * b5 + a6 * b8,
        a1 * b0 + a4 * b3 + a7 * b6, a1 * b1 + a4 * b4 + a7 * b7, a1 * b2 + a4 * b5 + a7 * b8,
        a2 * b0 + a5 * b3 + a8 * b6, a2 * b1 + a5 * b4 + a8 * b7, a2 * b2 + a5 * b5 + a8 * b8,
    )  # fmt: skip


def mat3_apply(A: Mat3, v) -> Vec3:
    """``A·v`` for a 9-tuple ``A`` and a 3-vector ``v``."""
    x, y, z = v
    return (A[0] * x + A[1] * y + A[2] * z, A[3] * x + A[4] * y + A[5] * z, A[6] * x + A[7] * y + A[8] * z)


def mat3_apply_transpose(A: Mat3, v) -> Vec3:
    """``Aᵀ·v`` (world→body when ``A`` is body→world)."""
    x, y, z = v
    return (A[0] * x + A[3] * y + A[6] * z, A[1] * x + A[4] * y + A[7] * z, A[2] * x + A[5] * y + A[8] * z)


def so3_exp_fast(w) -> Mat3:
    """Rodrigues ``exp([w]ₓ)`` as a 9-tuple (twin of :func:`so3_exp`)."""
    x, y, z = w
    t2 = x * x + y * y + z * z
    if t2 < 1e-16:
        a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    # I + a·K + b·K², K = [w]ₓ, K² = w wᵀ - |w|² I
    return (
        1.0 + b * (x * x - t2), -a * z + b * x * y, a * y + b * x * z,
        a * z + b * x * y, 1.0 + b * (y * y - t2), -a * x + b * y * z,
        -a * y + b * x * z, a * x + b * y * z, 1.0 + b * (z * z - t2),
    )  # fmt: skip


def so3_log_fast(R: Mat3) -> Vec3:
    """Rotation vector of a 9-tuple rotation, angle in [0, π] (twin of :func:`so3_log`)."""
    vx, vy, vz = R[7] - R[5], R[2] - R[6], R[3] - R[1]
    cos_t = 0.5 * (R[0] + R[4] + R[8] - 1.0)
    sin_t = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    theta = math.atan2(sin_t, cos_t)  # well conditioned at every angle
    if theta < 1e-6:
        return (0.5 * vx, 0.5 * vy, 0.5 * vz)
    if math.pi - theta >= 1e-3:
        k = theta / (2.0 * sin_t)
        return (k * vx, k * vy, k * vz)
    # Near π: the axis from the symmetric part (R + Rᵀ)/2 = cos θ·I + (1 - cos θ)·n nᵀ.
    d = 1.0 - cos_t
    B = (
        (R[0] - cos_t) / d, 0.5 * (R[1] + R[3]) / d, 0.5 * (R[2] + R[6]) / d,
        0.5 * (R[1] + R[3]) / d, (R[4] - cos_t) / d, 0.5 * (R[5] + R[7]) / d,
        0.5 * (R[2] + R[6]) / d, 0.5 * (R[5] + R[7]) / d, (R[8] - cos_t) / d,
    )  # fmt: skip
    k = max(range(3), key=lambda i: B[4 * i])
    n = (B[k], B[3 + k], B[6 + k])
    norm = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    sign = -1.0 if n[0] * vx + n[1] * vy + n[2] * vz < 0.0 else 1.0
    s = sign * theta / norm
    return (s * n[0], s * n[1], s * n[2])


def interpolate_rotation_fast(R0: Mat3, R1: Mat3, alpha: float) -> Mat3:
    """Geodesic ``R0·exp(alpha·log(R0ᵀR1))`` on 9-tuples (twin of :func:`interpolate_rotation`)."""
    dx, dy, dz = so3_log_fast(mat3_tmul(R0, R1))
    return mat3_mul(R0, so3_exp_fast((alpha * dx, alpha * dy, alpha * dz)))


__all__ += [
    "Mat3",
    "Vec3",
    "rotation_zyx_fast",
    "euler_zyx_fast",
    "mat3_mul",
    "mat3_tmul",
    "mat3_apply",
    "mat3_apply_transpose",
    "so3_exp_fast",
    "so3_log_fast",
    "interpolate_rotation_fast",
]


# Scalar twins of the sonar-geometry functions, for per-target code that handles a few targets per
# ping (the tracker's small-track-count path), where numpy's per-call overhead is ~100x the arithmetic.
# Same conventions as their numpy originals; tests/unit/test_tracking_fast_path.py checks each against
# its twin.


def ray_frame_fast(azimuth: float, elevation: float) -> tuple[Vec3, Vec3, Vec3]:
    """``(u, ∂u/∂a, ∂u/∂e)`` at one ``(a, e)`` (twin of :func:`ray_direction` and
    :func:`ray_direction_derivatives`): ``u = [cos e cos a, cos e sin a, sin e]``."""
    ca, sa = math.cos(azimuth), math.sin(azimuth)
    ce, se = math.cos(elevation), math.sin(elevation)
    return (ce * ca, ce * sa, se), (-ce * sa, ce * ca, 0.0), (-se * ca, -se * sa, ce)


def elevation_on_plane_fast(
    range_m: float, azimuth: float, down_sonar: Vec3, depth_below_sonar_m: float
) -> float:
    """Elevation (rad) of the sample ``(r, a)`` on the plane ``depth_below_sonar_m`` below the sonar, or
    NaN where there is none (twin of :func:`elevation_on_plane`, same root). ``down_sonar``: the world
    down axis in the sonar frame, ``q`` = the third row of ``R_world_sonar``."""
    qx, qy, qz = down_sonar
    A = qx * math.cos(azimuth) + qy * math.sin(azimuth)
    rho = math.hypot(A, qz)
    if not (range_m > 0.0 and rho > 0.0):
        return math.nan
    c = depth_below_sonar_m / (range_m * rho)
    if not abs(c) <= 1.0:  # also false for NaN
        return math.nan
    e = (math.atan2(qz, A) - math.acos(c) + math.pi) % (2.0 * math.pi) - math.pi  # wrap to [-π, π)
    return e if math.cos(e) > 0.0 else math.nan


def sonar_xyz_to_polar_fast(xyz: Vec3) -> Vec3:
    """``(r, azimuth, elevation)`` of one sonar-frame point (twin of :func:`sonar_xyz_to_polar`)."""
    x, y, z = xyz
    r = math.sqrt(x * x + y * y + z * z)
    return r, math.atan2(y, x), math.asin(max(-1.0, min(1.0, z / (r if r > 0.0 else 1.0))))


def sonar_polar_jacobian_fast(xyz: Vec3) -> Mat3:
    """``∂(r, a, e)/∂(x, y, z)`` at one point, a row-major 9-tuple (twin of :func:`sonar_polar_jacobian`)."""
    x, y, z = xyz
    rho2 = x * x + y * y
    rho = math.sqrt(rho2)
    r2 = rho2 + z * z
    r = math.sqrt(r2)
    return (
        x / r, y / r, z / r,
        -y / rho2, x / rho2, 0.0,
        -x * z / (rho * r2), -y * z / (rho * r2), rho / r2,
    )  # fmt: skip


__all__ += [
    "ray_frame_fast",
    "elevation_on_plane_fast",
    "sonar_xyz_to_polar_fast",
    "sonar_polar_jacobian_fast",
]
