"""Theoretical optical flow of still targets: the tracker's process model (paper 000, section 3).

A still target seen by the forward-looking sonar at slant range ``d`` and azimuth ``δ`` moves on the
polar image only because the vehicle moves. Given the vehicle's attitude, body rates, body velocity
and altitude at the ping, this module says how fast ``(d, δ)`` change (:func:`theoretical_flow`),
where the target will be after ``dt`` (:func:`predict_polar`, the Kalman prediction step, with its
Jacobian), and how much that depends on the target's unknown height (:func:`flow_height_sensitivity`).
Screen motion (paper eq. 13) is the fan image's pixel Jacobian times these rates; the fan image lives
in ``services/common/fan.py``, not here.

The chain of paper eq. 15, ``f = f_d ∘ g⁻¹ ∘ f_c ∘ f_b ∘ f_a``, done from the geometry (eq. 8 second
line, 10 and 11 are damaged in print and ignore the lever arm and the mount tilt):

* ``f_a`` (eq. 8-11): the image gives ``(d, δ)`` but not the elevation ``e`` inside the vertical
  beam. For a target on the flat seafloor (or on a plane raised by the target's height ``h_t``) the
  elevation follows from the plane constraint ``[R_wb·m]_z = h - h_t`` (paper eq. 8 third line,
  ``-sinθ m_x + cosθ sinφ m_y + cosθ cosφ m_z = h``), solved in closed form by
  :func:`services.common.geometry.elevation_on_plane` with the full sonar pose: ``m = l + R_m·d·u(δ, e)``
  (lever arm ``l``, mount rotation ``R_m``). This replaces the quadratic of eq. 9-10 exactly.
* ``f_b`` (eq. 7): a still world point seen from the body obeys ``ṁ = -Rᵀ Ṙ m - v = -ω × m - v``.
* ``f_c`` (eq. 14): the sonar-frame position ``s = R_mᵀ (m - l)`` moves at ``ṡ = R_mᵀ ṁ`` (rigid mount)
  and ``(ḋ, δ̇, ė) = ∂(d, δ, e)/∂s · ṡ`` (:func:`services.common.geometry.sonar_polar_jacobian`). With
  ``l = 0`` the first row is eq. 14's ``ḋ = m·ṁ / d``. The paper's second line uses
  ``m_y = d·tan δ``; here the azimuth is the geometry module's ``δ = atan2(s_y, s_x)``, so
  ``δ̇ = (s_x ṡ_y - s_y ṡ_x)/(s_x² + s_y²)``.

Units: metres, seconds, radians. Frames: body FRD, world NED, sonar frame as in ``geometry.py``.
The altitude is that of the vehicle's **body origin** above the seafloor; the sonar's own height
follows from the lever arm and the attitude. The seafloor is flat and level. No transport is imported.

Unknown target height. A detection gives no height. The tracker treats every target as lying on
the seafloor (``target_height_m = 0``) unless it knows better (a moored object of known or estimated
height: pass that height, and the constraint plane is raised by it). The error that makes is first
order in the height: :func:`flow_height_sensitivity` gives ``S = ∂(ḋ, δ̇)/∂h_t`` analytically, so a
filter can either inflate its process noise by ``S σ_h² Sᵀ dt²`` (``σ_h`` the prior spread of heights,
e.g. half a tether length) or carry ``h_t`` as a (constant) state with ``S`` as its Jacobian column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import NamedTuple

import numpy as np

from schemas.errors import FlsightError
from services.common.geometry import (
    SonarMount,
    elevation_on_plane,
    elevation_on_plane_fast,
    mat3_apply,
    mat3_apply_transpose,
    mat3_mul,
    ray_direction,
    ray_direction_derivatives,
    ray_frame_fast,
    rotation_zyx,
    rotation_zyx_fast,
    skew,
    sonar_polar_jacobian,
    sonar_polar_jacobian_fast,
    sonar_xyz_to_polar,
    sonar_xyz_to_polar_fast,
)

__all__ = [
    "FlowInputError",
    "NavKinematics",
    "FlowRates",
    "PolarPrediction",
    "PolarPredictionOne",
    "HeightSensitivity",
    "FlowStep",
    "theoretical_flow",
    "flow_step",
    "predict_polar",
    "predict_polar_step",
    "predict_polar_one",
    "flow_height_sensitivity",
]


class FlowInputError(FlsightError):
    """The navigation input or the target arrays cannot be used (non-finite value, wrong shape).

    Fix the caller: pass finite attitude, rates, velocity and altitude (a NavState with no bottom
    lock still has a dead-reckoned velocity), ranges and azimuths of one common shape.
    """


@dataclass(frozen=True)
class NavKinematics:
    """The vehicle's motion at one ping, as the flow needs it (the navigation NavState adapts to it).

    ``roll``, ``pitch``, ``yaw``: attitude, rad, ZYX (body FRD → world NED).
    ``omega_body``: angular velocity ``ω = [p, q, r]`` in the body frame, rad/s, shape ``(3,)``.
    ``velocity_body``: velocity over ground of the body origin in the body frame, m/s, ``(3,)``
    (what a bottom-locked DVL measures, moved to the body origin).
    ``altitude_m``: height of the body origin above the seafloor, m (positive).
    """

    roll: float
    pitch: float
    yaw: float
    omega_body: np.ndarray
    velocity_body: np.ndarray
    altitude_m: float

    def __post_init__(self) -> None:
        omega = np.asarray(self.omega_body, float).reshape(-1)
        vel = np.asarray(self.velocity_body, float).reshape(-1)
        if omega.shape != (3,) or vel.shape != (3,):
            raise FlowInputError(
                f"NavKinematics: omega_body and velocity_body must have 3 components, got "
                f"{omega.shape} and {vel.shape}"
            )
        scalars = np.array([self.roll, self.pitch, self.yaw, self.altitude_m], float)
        if not (np.all(np.isfinite(scalars)) and np.all(np.isfinite(omega)) and np.all(np.isfinite(vel))):
            raise FlowInputError(
                f"NavKinematics: non-finite value (roll, pitch, yaw, altitude = {scalars.tolist()}, "
                f"omega = {omega.tolist()}, velocity = {vel.tolist()})"
            )
        object.__setattr__(self, "omega_body", omega)
        object.__setattr__(self, "velocity_body", vel)

    @property
    def rotation(self) -> np.ndarray:
        """Body → world rotation ``R_wb = Rz(ψ)·Ry(θ)·Rx(φ)``, ``(3, 3)``."""
        return rotation_zyx(self.roll, self.pitch, self.yaw)


@dataclass(frozen=True)
class FlowRates:
    """Theoretical flow of still targets, arrays of the targets' common shape ``S``.

    ``range_rate_mps``: ``ḋ``, m/s. ``azimuth_rate_radps``: ``δ̇``, rad/s (azimuth positive to
    starboard, the geometry module's convention). ``elevation_rad``: the elevation inside the vertical
    beam that the plane constraint gives (positive down), rad. ``position_body``: the target in the body
    frame (FRD, m), shape ``S + (3,)``. ``valid``: false where no ray at that range and azimuth meets the
    plane in front of the sonar; every other field is NaN there. ``elevation_rate_radps``: ``ė``, rad/s.
    """

    range_rate_mps: np.ndarray
    azimuth_rate_radps: np.ndarray
    elevation_rad: np.ndarray
    position_body: np.ndarray
    valid: np.ndarray
    elevation_rate_radps: np.ndarray


@dataclass(frozen=True)
class PolarPrediction:
    """Where still targets will be after ``dt`` (the Kalman prediction step), shape ``S``.

    ``range_m`` (m), ``azimuth_rad`` (rad), ``elevation_rad`` (rad, positive down) at ``t + dt``;
    ``jacobian``: ``∂(d(t+dt), δ(t+dt)) / ∂(d(t), δ(t))``, shape ``S + (2, 2)``, analytic (the exact
    derivative of the discrete map, plane constraint included); ``valid`` as in :class:`FlowRates`.
    ``position_sonar``: the predicted sonar-frame position ``s'`` (m), ``S + (3,)``; ``jacobian_sonar``:
    ``∂(d', δ')/∂s'`` there, ``S + (2, 3)`` (what a process noise built in the sonar frame needs).
    """

    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    jacobian: np.ndarray
    valid: np.ndarray
    position_sonar: np.ndarray | None = None
    jacobian_sonar: np.ndarray | None = None


@dataclass(frozen=True)
class HeightSensitivity:
    """Analytic sensitivity of the flow to the target's height above the seafloor, shape ``S``.

    ``range_rate_per_m``: ``∂ḋ/∂h_t`` (1/s); ``azimuth_rate_per_m``: ``∂δ̇/∂h_t`` (rad/s per m);
    ``elevation_per_m``: ``∂e/∂h_t`` (rad/m). NaN where the flow is not valid.
    """

    range_rate_per_m: np.ndarray
    azimuth_rate_per_m: np.ndarray
    elevation_per_m: np.ndarray


@dataclass(frozen=True)
class _TargetGeometry:
    """Internal: everything :func:`_locate` solves once per call (shapes ``S``, ``S+(3,)``)."""

    elevation: np.ndarray
    valid: np.ndarray
    e0: np.ndarray  # elevation with 0 where invalid (keeps the arithmetic finite)
    u: np.ndarray  # ray direction u(δ, e), sonar frame
    s: np.ndarray  # sonar-frame position d·u, m
    m: np.ndarray  # body-frame position l + R_m s, m
    q: np.ndarray  # world down axis in the sonar frame, (3,)


def _as_targets(range_m, azimuth_rad) -> tuple[np.ndarray, np.ndarray]:
    try:
        d, a = np.broadcast_arrays(np.asarray(range_m, float), np.asarray(azimuth_rad, float))
    except ValueError as exc:
        raise FlowInputError(
            f"range_m {np.shape(range_m)} and azimuth_rad {np.shape(azimuth_rad)} do not broadcast"
        ) from exc
    return d, a


def _locate(d, a, nav: NavKinematics, mount: SonarMount, target_height_m) -> _TargetGeometry:
    """Paper eq. 8-11 (``f_a``), from the geometry: the target's elevation and body position."""
    R_wb = nav.rotation
    R_ws = R_wb @ mount.rotation
    lever = mount.lever_arm
    # the sonar is (R_wb·l)_z below the body origin; the plane is h - h_t below it (NED z down)
    depth = nav.altitude_m - np.asarray(target_height_m, float) - (R_wb @ lever)[2]
    e, valid = elevation_on_plane(d, a, R_ws, depth)
    e0 = np.where(valid, e, 0.0)
    u = ray_direction(a, e0)
    s = d[..., None] * u
    m = lever + s @ mount.rotation.T  # m = l + R_m s
    return _TargetGeometry(e, valid, e0, u, s, m, R_ws[2].copy())


def _sonar_velocity(s, m, nav: NavKinematics, mount: SonarMount) -> np.ndarray:
    """``ṡ = R_mᵀ ṁ`` with ``ṁ = -ω × m - v`` (paper eq. 7)."""
    m_dot = m @ skew(nav.omega_body) - nav.velocity_body  # paper eq. 7: -ω × m - v (row vectors)
    return m_dot @ mount.rotation  # R_mᵀ ṁ for row vectors


def _nan_where(valid, *arrays):
    out = []
    for x in arrays:
        mask = valid.reshape(valid.shape + (1,) * (x.ndim - valid.ndim))
        out.append(np.where(mask, x, np.nan))
    return out


def theoretical_flow(range_m, azimuth_rad, nav: NavKinematics, mount: SonarMount, target_height_m=0.0):
    """Range and azimuth rates of still targets (paper eq. 7, 8, 14), vectorised over targets.

    ``range_m`` (m) and ``azimuth_rad`` (rad, positive to starboard) broadcast to the targets' shape
    ``S``; ``target_height_m`` (m above the seafloor, 0 for a seafloor target; scalar or shape ``S``)
    raises the constraint plane (a moored object). ``nav``: the vehicle's motion at the ping;
    ``mount``: where the sonar sits. Returns :class:`FlowRates`.
    """
    d, a = _as_targets(range_m, azimuth_rad)
    g = _locate(d, a, nav, mount, target_height_m)
    s_dot = _sonar_velocity(g.s, g.m, nav, mount)
    J = sonar_polar_jacobian(g.s)
    rates = np.einsum("...ij,...j->...i", J, s_dot)  # paper eq. 14, (ḋ, δ̇, ė) = ∂(d,δ,e)/∂s · ṡ
    d_dot, a_dot, e_dot, m = _nan_where(g.valid, rates[..., 0], rates[..., 1], rates[..., 2], g.m)
    return FlowRates(d_dot, a_dot, g.elevation, m, g.valid, e_dot)


@dataclass(frozen=True)
class FlowStep:
    """One prediction step's map, the same for every target of a ping (built by :func:`flow_step`).

    RK4 of paper eq. 7 with ``ω`` and ``v`` held constant, ``ṁ = A m + b`` (``A = -[ω]ₓ``, ``b = -v``),
    is an affine map of the start position, exactly: one step of length ``τ`` is
    ``m' = Φ₁ m + g₁`` with ``Φ₁ = I + τA + (τA)²/2 + (τA)³/6 + (τA)⁴/24`` and
    ``g₁ = τ (I + τA/2 + (τA)²/6 + (τA)³/24) b`` (each RK4 stage is affine in ``m``), and ``n`` steps
    compose to ``m' = Φ m + g``. In the sonar frame (``s = R_mᵀ (m - l)``) that reads ``s' = M s + c``
    with ``M = R_mᵀ Φ R_m = ∂s'/∂s`` and ``c = R_mᵀ (Φ l + g - l)``.

    ``down_sonar``: ``q``, the world down axis in the sonar frame (third row of ``R_ws``).
    ``depth_m``: the seafloor's depth below the sonar (m), ``h - (R_wb l)_z``; a target of height
    ``h_t`` lies on the plane ``depth_m - h_t`` below it. ``M``: a row-major 9-tuple; ``c``: a 3-tuple.
    ``attitude``: the ``(roll, pitch, yaw)`` (rad) and ``mount_rotation``: ``R_m`` (9-tuple) the map was
    built at, from which ``R_ws`` (sonar → world, a 9-tuple) follows on first use (the plain-float path
    needs only ``down_sonar``). The same as arrays (built on first use, for the batched path):
    ``R_ws_np``, ``M_np`` (``(3, 3)``), ``c_np`` (``(3,)``).
    """

    down_sonar: tuple[float, float, float]
    depth_m: float
    M: tuple[float, ...]
    c: tuple[float, float, float]
    attitude: tuple[float, float, float]
    mount_rotation: tuple[float, ...]

    @cached_property
    def R_ws(self) -> tuple[float, ...]:
        return mat3_mul(rotation_zyx_fast(*self.attitude), self.mount_rotation)

    @cached_property
    def R_ws_np(self) -> np.ndarray:
        return np.array(self.R_ws).reshape(3, 3)

    @cached_property
    def M_np(self) -> np.ndarray:
        return np.array(self.M).reshape(3, 3)

    @cached_property
    def c_np(self) -> np.ndarray:
        return np.array(self.c)


def _mount_tuples(mount: SonarMount) -> tuple[tuple[float, ...], tuple[float, float, float], tuple]:
    """The mount's rotation ``R_m`` (row-major 9-tuple), lever arm ``l`` and ``R_mᵀ l`` (the lever arm in
    the sonar frame; 3-tuples), once per mount."""
    try:
        return _mount_tuples_cached(mount)
    except TypeError:  # a mount built with an unhashable lever arm (a list)
        return _mount_tuples_cached.__wrapped__(mount)


@lru_cache(maxsize=64)
def _mount_tuples_cached(mount: SonarMount) -> tuple[tuple[float, ...], tuple[float, float, float], tuple]:
    R_m, lever = tuple(mount.rotation.ravel().tolist()), tuple(mount.lever_arm.tolist())
    return R_m, lever, mat3_apply_transpose(R_m, lever)


def _identity_plus(a: float, A: tuple, b: float, B: tuple, scale: float = 1.0) -> tuple[float, ...]:
    """``scale·(I + a·A + b·B)`` of row-major 9-tuples."""
    return (
        scale * (1.0 + a * A[0] + b * B[0]), scale * (a * A[1] + b * B[1]), scale * (a * A[2] + b * B[2]),
        scale * (a * A[3] + b * B[3]), scale * (1.0 + a * A[4] + b * B[4]), scale * (a * A[5] + b * B[5]),
        scale * (a * A[6] + b * B[6]), scale * (a * A[7] + b * B[7]), scale * (1.0 + a * A[8] + b * B[8]),
    )  # fmt: skip


def flow_step(
    nav: NavKinematics,
    mount: SonarMount,
    dt: float,
    n_steps: int = 1,
    omega_body: tuple[float, float, float] | None = None,
    velocity_body: tuple[float, float, float] | None = None,
) -> FlowStep:
    """The :class:`FlowStep` of ``n_steps`` RK4 steps over ``dt`` seconds (``dt`` may be negative).

    Attitude and altitude from ``nav``; body rates (rad/s) and velocity (m/s) from ``nav`` too unless
    given (finite floats: a filter that averages two pings' rates passes the mean)."""
    if not math.isfinite(dt) or int(n_steps) < 1:
        raise FlowInputError(f"flow step: dt must be finite and n_steps >= 1, got dt={dt}, n_steps={n_steps}")
    n_steps = int(n_steps)
    tau = float(dt) / n_steps
    R_m, lever, lever_s = _mount_tuples(mount)
    # the map in the sonar frame (s = R_mᵀ (m - l)): ω and v rotate into it, A = -[R_mᵀ ω]ₓ = R_mᵀ(-[ω]ₓ)R_m
    wx, wy, wz = mat3_apply_transpose(R_m, nav.omega_body.tolist() if omega_body is None else omega_body)
    vx, vy, vz = mat3_apply_transpose(
        R_m, nav.velocity_body.tolist() if velocity_body is None else velocity_body
    )
    # B = τA = -τ[ω]ₓ (paper eq. 7); [ω]ₓ³ = -|ω|²[ω]ₓ gives B³ = -θ²B and B⁴ = -θ²B², θ = τ|ω|
    B1 = (0.0, tau * wz, -tau * wy, -tau * wz, 0.0, tau * wx, tau * wy, -tau * wx, 0.0)
    t2 = tau * tau
    theta2 = t2 * (wx * wx + wy * wy + wz * wz)
    B2 = (
        t2 * wx * wx - theta2, t2 * wx * wy, t2 * wx * wz,
        t2 * wy * wx, t2 * wy * wy - theta2, t2 * wy * wz,
        t2 * wz * wx, t2 * wz * wy, t2 * wz * wz - theta2,
    )  # B² = τ²[ω]ₓ² = τ²(ω ωᵀ - |ω|² I)  # fmt: skip
    a1, a2 = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0  # Φ₁ = I + B + B²/2 + B³/6 + B⁴/24 = I + a₁B + a₂B²
    b1, b2 = 0.5 - theta2 / 24.0, 1.0 / 6.0  # g₁ = τ (I + B/2 + B²/6 + B³/24) b = τ (I + b₁B + b₂B²) b
    Phi1 = _identity_plus(a1, B1, a2, B2)
    G1 = _identity_plus(b1, B1, b2, B2, tau)
    g1 = mat3_apply(G1, (-vx, -vy, -vz))  # b = -v
    M, g = Phi1, g1
    for _ in range(n_steps - 1):  # s ← Φ₁ s + g₁ composed: Φ ← Φ₁ Φ, g ← Φ₁ g + g₁
        M = mat3_mul(Phi1, M)
        g = tuple(x + y for x, y in zip(mat3_apply(Phi1, g), g1, strict=True))
    # s' = M s + c with c = R_mᵀ (Φ l + g_body - l) = M l_s - l_s + g (M = R_mᵀ Φ R_m, l_s = R_mᵀ l)
    ml = mat3_apply(M, lever_s)
    c = (ml[0] - lever_s[0] + g[0], ml[1] - lever_s[1] + g[1], ml[2] - lever_s[2] + g[2])
    # the world's down axis in the body frame is R_wb's third row (-sin θ, cos θ sin φ, cos θ cos φ)
    cp = math.cos(nav.pitch)
    down = (-math.sin(nav.pitch), cp * math.sin(nav.roll), cp * math.cos(nav.roll))
    down_sonar = mat3_apply_transpose(R_m, down)  # third row of R_ws = R_wb R_m
    lever_down = down[0] * lever[0] + down[1] * lever[1] + down[2] * lever[2]  # (R_wb l)_z
    attitude = (float(nav.roll), float(nav.pitch), float(nav.yaw))
    return FlowStep(down_sonar, float(nav.altitude_m) - lever_down, M, c, attitude, R_m)


def predict_polar(
    range_m, azimuth_rad, nav: NavKinematics, mount: SonarMount, dt: float, target_height_m=0.0, n_steps=1
) -> PolarPrediction:
    """Predict still targets' ``(d, δ)`` after ``dt`` seconds, with the Jacobian (Kalman prediction step).

    The target is placed on the (raised) plane at the ping (:func:`theoretical_flow`'s ``f_a``), its
    body-frame position is integrated with RK4 over ``dt`` (``n_steps`` equal steps) under paper eq. 7
    with ``ω`` and ``v`` held constant (:class:`FlowStep`), and re-projected into the sonar. The Jacobian
    ``∂(d', δ')/∂(d, δ)`` is analytic: ``P(s') · M · ∂s/∂(d, δ)``, with ``M = R_mᵀ Φ R_m`` (``Φ`` the RK4
    map's own linear transition matrix) and ``∂s/∂(d, δ)`` from implicit differentiation of the plane
    constraint ``F = d·q·u(δ, e) - D = 0`` (``∂e/∂d = -q·u/(d q·u_e)``, ``∂e/∂δ = -q·u_δ/(q·u_e)``).
    Units: m, rad, s; ``dt`` may be negative (retrodiction).
    """
    if not np.isfinite(dt) or int(n_steps) < 1:
        raise FlowInputError(
            f"predict_polar: dt must be finite and n_steps >= 1, got dt={dt}, n_steps={n_steps}"
        )
    d, a = _as_targets(range_m, azimuth_rad)
    return predict_polar_step(d, a, flow_step(nav, mount, float(dt), int(n_steps)), target_height_m)


def predict_polar_step(range_m, azimuth_rad, step: FlowStep, target_height_m=0.0) -> PolarPrediction:
    """:func:`predict_polar` with the ping's :class:`FlowStep` already built (vectorised over targets).

    Also fills :class:`PolarPrediction`'s ``position_sonar`` and ``jacobian_sonar``."""
    d, a = _as_targets(range_m, azimuth_rad)
    q = np.array(step.down_sonar)
    e, valid = elevation_on_plane(d, a, step.R_ws_np, step.depth_m - np.asarray(target_height_m, float))
    e0 = np.where(valid, e, 0.0)
    du_da, du_de = ray_direction_derivatives(a, e0)
    u = ray_direction(a, e0)
    s1 = (d[..., None] * u) @ step.M_np.T + step.c_np  # s' = M s + c
    d1, a1, e1 = sonar_xyz_to_polar(s1)
    # ∂s/∂(d, δ) on the constraint (implicit function theorem)
    q_u = u @ q
    q_ue = du_de @ q
    q_ua = du_da @ q
    with np.errstate(divide="ignore", invalid="ignore"):
        e_d = -q_u / (d * q_ue)
        e_a = -q_ua / q_ue
    ds_dd = u + (d * e_d)[..., None] * du_de
    ds_da = d[..., None] * (du_da + e_a[..., None] * du_de)
    ds0 = np.stack([ds_dd, ds_da], axis=-1)  # S + (3, 2)
    P = sonar_polar_jacobian(s1)[..., :2, :]  # ∂(d', δ')/∂s'
    jac = P @ step.M_np @ ds0
    d1, a1, e1, jac, s1, P = _nan_where(valid, d1, a1, e1, jac, s1, P)
    return PolarPrediction(d1, a1, e1, jac, valid, s1, P)


class PolarPredictionOne(NamedTuple):
    """One target's prediction (:func:`predict_polar_one`), in plain floats.

    ``range_m``, ``azimuth_rad``, ``elevation_rad``: at ``t + dt``; ``position_sonar``: ``s'`` (m);
    ``jacobian``: ``∂(d', δ')/∂(d, δ)`` row-major ``(j00, j01, j10, j11)``; ``jacobian_sonar``:
    ``∂(d', δ')/∂s'`` as two rows. The last two are ``None`` when not asked for. ``low``: the
    ``(range_m, azimuth_rad)`` at ``t + dt`` of the same sample placed on the plane of ``low_height_m``
    (``None`` when not asked for).
    """

    range_m: float
    azimuth_rad: float
    elevation_rad: float
    position_sonar: tuple[float, float, float]
    jacobian: tuple[float, float, float, float] | None
    jacobian_sonar: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    low: tuple[float, float] | None = None


def predict_polar_one(
    range_m: float,
    azimuth_rad: float,
    step: FlowStep,
    target_height_m: float = 0.0,
    jacobian: bool = True,
    low_height_m: float | None = None,
) -> PolarPredictionOne | None:
    """:func:`predict_polar_step` for one target in plain floats (the same equations), ``None`` where it is
    not valid. For code that predicts a few targets per ping, where numpy's per-call cost dominates.

    ``low_height_m``: also predict the same sample placed at that height (``low``: range and azimuth
    only, the same bits as a second call's; ``None`` where either is not valid), for the tracker's
    height column ``∂(d', δ')/∂h`` by a difference, without a second call's overhead."""
    d, a = range_m, azimuth_rad
    q = step.down_sonar
    e = elevation_on_plane_fast(d, a, q, step.depth_m - target_height_m)
    if e != e:  # NaN: no ray at (d, a) meets the plane
        return None
    u, u_a, u_e = ray_frame_fast(a, e)
    mx, my, mz = mat3_apply(step.M, (d * u[0], d * u[1], d * u[2]))
    c = step.c
    s1 = (mx + c[0], my + c[1], mz + c[2])  # s' = M s + c
    if s1[0] == 0.0 and s1[1] == 0.0:  # on the sonar's axis: no azimuth
        return None
    d1, a1, e1 = sonar_xyz_to_polar_fast(s1)
    low = None
    if low_height_m is not None:  # as above at the other height (range and azimuth only)
        e_low = elevation_on_plane_fast(d, a, q, step.depth_m - low_height_m)
        if e_low != e_low:
            return None
        ce, se = math.cos(e_low), math.sin(e_low)
        lx, ly, lz = mat3_apply(step.M, (d * (ce * math.cos(a)), d * (ce * math.sin(a)), d * se))
        lx, ly, lz = lx + c[0], ly + c[1], lz + c[2]
        if lx == 0.0 and ly == 0.0:
            return None
        low = (math.sqrt(lx * lx + ly * ly + lz * lz), math.atan2(ly, lx))  # sonar_xyz_to_polar_fast's
    if not jacobian:
        return PolarPredictionOne(d1, a1, e1, s1, None, None, low)
    q_u = q[0] * u[0] + q[1] * u[1] + q[2] * u[2]
    q_ue = q[0] * u_e[0] + q[1] * u_e[1] + q[2] * u_e[2]
    q_ua = q[0] * u_a[0] + q[1] * u_a[1]  # u_a has no z component
    if q_ue == 0.0:  # the ray grazes the plane: the constraint does not fix e
        return None
    e_d = -q_u / (d * q_ue)
    e_a = -q_ua / q_ue
    k = d * e_d
    ds_dd = mat3_apply(step.M, (u[0] + k * u_e[0], u[1] + k * u_e[1], u[2] + k * u_e[2]))  # M ∂s/∂d
    ds_da = mat3_apply(
        step.M, (d * (u_a[0] + e_a * u_e[0]), d * (u_a[1] + e_a * u_e[1]), d * e_a * u_e[2])
    )  # M ∂s/∂δ
    Pj = sonar_polar_jacobian_fast(s1)
    p0, p1 = Pj[0:3], Pj[3:6]
    jac = (
        p0[0] * ds_dd[0] + p0[1] * ds_dd[1] + p0[2] * ds_dd[2],
        p0[0] * ds_da[0] + p0[1] * ds_da[1] + p0[2] * ds_da[2],
        p1[0] * ds_dd[0] + p1[1] * ds_dd[1],
        p1[0] * ds_da[0] + p1[1] * ds_da[1],
    )  # P(s') · M · ∂s/∂(d, δ); P's azimuth row has no z component
    return PolarPredictionOne(d1, a1, e1, s1, jac, (p0, p1), low)


def flow_height_sensitivity(
    range_m, azimuth_rad, nav: NavKinematics, mount: SonarMount, target_height_m=0.0
) -> HeightSensitivity:
    """Analytic ``∂(ḋ, δ̇, e)/∂h_t``: how the flow of a target seen at ``(d, δ)`` changes with its height.

    Raising the plane by ``∂h`` at fixed ``(d, δ)`` moves the elevation by ``∂e = -∂h/(d q·u_e)``
    (implicit differentiation of ``d q·u(δ, e) = h - h_t - (R_wb l)_z``), so the sonar-frame position by
    ``∂s = d u_e ∂e`` and its velocity by ``∂ṡ = -ω_s × ∂s`` (``ω_s = R_mᵀ ω``, from paper eq. 7). Then
    ``∂ḋ = (∂s·ṡ + s·∂ṡ)/d`` (``s·∂s = 0``) and
    ``∂δ̇ = (∂s_x ṡ_y + s_x ∂ṡ_y - ∂s_y ṡ_x - s_y ∂ṡ_x)/ρ² - 2 δ̇ (s_x ∂s_x + s_y ∂s_y)/ρ²``.
    Use it to inflate process noise for targets of unknown height (module docstring).
    """
    d, a = _as_targets(range_m, azimuth_rad)
    g = _locate(d, a, nav, mount, target_height_m)
    s, s_dot = g.s, _sonar_velocity(g.s, g.m, nav, mount)
    _, du_de = ray_direction_derivatives(a, g.e0)
    with np.errstate(divide="ignore", invalid="ignore"):
        e_h = -1.0 / (d * (du_de @ g.q))
    ds = (d * e_h)[..., None] * du_de
    omega_s = mount.rotation.T @ nav.omega_body
    ds_dot = ds @ skew(omega_s)  # -ω_s × ∂s (row vectors)
    r_dot_h = (np.sum(ds * s_dot, -1) + np.sum(s * ds_dot, -1)) / d
    rho2 = s[..., 0] ** 2 + s[..., 1] ** 2
    a_dot = (s[..., 0] * s_dot[..., 1] - s[..., 1] * s_dot[..., 0]) / rho2
    a_dot_h = (
        ds[..., 0] * s_dot[..., 1]
        + s[..., 0] * ds_dot[..., 1]
        - ds[..., 1] * s_dot[..., 0]
        - s[..., 1] * ds_dot[..., 0]
    ) / rho2 - 2.0 * a_dot * (s[..., 0] * ds[..., 0] + s[..., 1] * ds[..., 1]) / rho2
    r_dot_h, a_dot_h, e_h = _nan_where(g.valid, r_dot_h, a_dot_h, e_h)
    return HeightSensitivity(r_dot_h, a_dot_h, e_h)
