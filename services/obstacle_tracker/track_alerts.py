"""Alerts: confirmed tracks predicted to enter the vehicle's path corridor (:class:`CorridorAlerter`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from services.common.geometry import SonarMount, so3_exp

from .flow import theoretical_flow
from .track_types import Alert, CorridorConfig, Scan, TrackState

__all__ = ["CorridorAlerter"]


class CorridorAlerter:
    """Alerts for confirmed tracks whose predicted position enters the vehicle's path corridor.

    Each confirmed track is placed in the body frame at its own height above the seafloor, the
    nav-aided filter's estimate ``h`` (``target_height_m`` for a track without one: the constant-velocity
    baseline), on the seafloor plane raised by ``h``
    (:func:`~services.obstacle_tracker.flow.theoretical_flow`'s ``position_body``), and moved as a still
    point under the current body rates and velocity, ``ṁ = -ω × m - v`` (paper 000 eq. 7), exactly over
    each step ``Δ``: ``m ← exp(-Δ[ω]ₓ)(m - vΔ/2) - vΔ/2`` (rotation by ``geometry.so3_exp``; the velocity
    term by the midpoint rule, exact when ``ω = 0``). The object stands from the seafloor up to ``h``
    plus its 1-σ (an obstacle is judged by how tall it may be, a moored one with its tether below): the
    vertical segment from ``m + max(h, 0)·d`` to ``m - σ_h·d`` (``d``: world down in body coordinates),
    which turns with the body as the point does. The corridor is fixed to the vehicle along its current
    velocity ``v̂``: along ``m·v̂ ∈ [0, reach]``, across ``|m·ê_lat| ≤ width/2``, and the segment's
    vertical span ``[top·ê_down, foot·ê_down]`` meets ``depth_band`` (``ê_down`` the world down axis made
    orthogonal to ``v̂``, ``ê_lat = ê_down × v̂``). The first ``τ ≤ horizon`` inside is the time to the
    corridor. The time and distance of closest approach (``time_to_closest_approach_s``,
    ``closest_approach_m``) are those of the first minimum of ``|m|``, the target's distance from the body
    origin, along the same prediction (0 and today's distance for a target already receding). No alerts
    without navigation or while the vehicle is (nearly) still.
    """

    def __init__(self, mount: SonarMount, config: CorridorConfig | None = None, target_height_m: float = 0.0):
        self.mount = mount
        self.config = config or CorridorConfig()
        self.target_height_m = float(target_height_m)

    def alerts(self, scan: Scan, tracks: Sequence[TrackState]) -> tuple[Alert, ...]:
        nav = scan.nav
        confirmed = [t for t in tracks if t.status == "confirmed"]
        if nav is None or not confirmed:
            return ()
        v = nav.velocity_body
        speed = float(np.linalg.norm(v))
        if speed < 1e-3:
            return ()
        cfg = self.config
        d = np.array([t.range_m for t in confirmed])
        a = np.array([t.azimuth_rad for t in confirmed])
        h = np.array([t.height_m if math.isfinite(t.height_m) else self.target_height_m for t in confirmed])
        sigma = np.array([t.height_sigma_m if math.isfinite(t.height_sigma_m) else 0.0 for t in confirmed])
        flow = theoretical_flow(d, a, nav, self.mount, h)
        e_along = v / speed
        down = nav.rotation[2]  # world down axis in body coordinates (third row of R_wb)
        e_down = down - (down @ e_along) * e_along
        e_down /= np.linalg.norm(e_down)
        e_lat = np.cross(e_down, e_along)
        dt = min(cfg.step_s, 0.25 * cfg.reach_m / speed)
        n_steps = int(math.ceil(cfg.horizon_s / dt))
        Phi = so3_exp(-nav.omega_body * dt)  # exp(-Δ[ω]ₓ)
        half = 0.5 * dt * v
        m = np.where(flow.valid[:, None], flow.position_body, np.nan)
        # from the point down to the seafloor under it (none for a point below the plane, h < 0), and up
        # to its top: world-fixed
        foot = np.maximum(h, 0.0)[:, None] * down
        top = -sigma[:, None] * down  # offsets, which turn with the body (o <- exp(-Δ[ω]ₓ) o)
        first = np.full(len(confirmed), np.nan)
        where = np.full((len(confirmed), 3), np.nan)
        cpa_t = np.zeros(len(confirmed))
        cpa_d = np.linalg.norm(m, axis=1)
        approaching = flow.valid.copy()  # not past the first minimum of the distance yet
        lo, hi = cfg.depth_band_m
        for k in range(n_steps + 1):
            along, lat = m @ e_along, m @ e_lat
            v_top, v_foot = (m + top) @ e_down, (m + foot) @ e_down
            inside = (along >= 0) & (along <= cfg.reach_m) & (np.abs(lat) <= 0.5 * cfg.width_m)
            inside &= (np.minimum(v_top, v_foot) <= hi) & (np.maximum(v_top, v_foot) >= lo) & np.isnan(first)
            first[inside] = k * dt
            where[inside] = m[inside]
            if k:
                dist = np.linalg.norm(m, axis=1)
                closer = approaching & (dist < cpa_d)
                cpa_d[closer], cpa_t[closer] = dist[closer], k * dt
                approaching &= closer
            if not np.any((np.isnan(first) | approaching) & flow.valid):
                break
            m = (m - half) @ Phi.T - half
            foot, top = foot @ Phi.T, top @ Phi.T
        out = []
        R_wb = nav.rotation
        for i, t in enumerate(confirmed):
            if np.isnan(first[i]) or first[i] > cfg.horizon_s:
                continue
            ned = None
            if scan.position_ned is not None:
                ned = np.asarray(scan.position_ned, float) + R_wb @ flow.position_body[i]
            severity = "warning" if first[i] <= 0.5 * cfg.horizon_s else "caution"
            out.append(
                Alert(scan.stamp_ns, t.track_id, float(first[i]), where[i].copy(), ned, severity,
                      float(cpa_t[i]), float(cpa_d[i]))
            )  # fmt: skip
        return tuple(out)
