"""One ping through the obstacle tracker's cores, without transport: what the service runs for each
(frame, navigation state) pair, and what the demo's truth score replays (services/tracker_truth.py), so
that there is one form of it.

:func:`detect_ping`: the part that needs no navigation (linear amplitude, the Rayleigh detector, its
measurements); :func:`ping_scan`: the bus NavState read as the tracking core's motion and uncertainty,
the detections kept inside the effective region, the :class:`~.track_types.Scan` the trackers step on.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

from schemas.nav import NavState
from schemas.sonar import SonarFrame

from ..common.amplitude import to_linear_amplitude
from ..common.geometry import SonarMount, range_resolution
from .detection import DetectorConfig, detect_targets
from .track_types import NavUncertainty
from .tracking import FieldOfView, Scan, inside_effective_region, measurements_from_detections, nav_from_state

__all__ = [
    "COASTING_SIGMA_M",
    "POSITION_ONLY_REASONS",
    "detect_ping",
    "flow_usable",
    "nav_sigma_of",
    "ping_scan",
]


POSITION_ONLY_REASONS = frozenset({"position_sigma", "dvl_silent"})
"""Navigation's invalid reasons that say the *position* is not known well enough (its σ beyond
max_position_sigma_m; no DVL sample for nav_tolerance_s while the held velocity is still valid): the
vehicle's motion, which is all the flow uses, is still known, with the σ the state carries."""

COASTING_SIGMA_M = 0.01
"""A ping counts as tracked on coasting navigation when its ``coast_sigma_m`` exceeds this (m): with
DVL lock it stays at millimetres (at most 3 mm on every realistic scenario), and a coast passes 1 cm
after (3·(0.01)²/q)^(1/3) = 2.5 s at navigation's coast_process_noise q = 2e-5 m²/s³."""


def flow_usable(m: NavState) -> bool:
    """True when the state's motion may drive the flow: valid, or invalid for its position alone
    (:data:`POSITION_ONLY_REASONS`) with a valid velocity."""
    return bool(m.valid) or (m.invalid_reason in POSITION_ONLY_REASONS and bool(m.velocity_valid))


def nav_sigma_of(m: NavState, base: NavUncertainty) -> NavUncertainty:
    """``base`` (nav_from_state's: velocity σ from the state's covariance) with the state's altitude σ
    where it is larger: the state's σ down-weights the flow, never sharpens it below the configured
    floor (the floor also holds what the state does not: the seafloor's roughness under the target)."""
    alt = m.altitude_sigma_m
    if alt is None or not math.isfinite(alt) or alt <= base.altitude_sigma_m:
        return base
    return dataclasses.replace(base, altitude_sigma_m=float(alt))


def _core_view(m: NavState) -> SimpleNamespace:
    """The bus NavState under the field names of the navigation core, which the tracking core reads;
    ``valid`` is :func:`flow_usable` (the tracking core reads it as "the motion is known")."""
    return SimpleNamespace(
        valid=flow_usable(m),
        velocity_valid=m.velocity_valid,
        altitude_m=m.altitude_m,
        roll=m.roll_rad,
        pitch=m.pitch_rad,
        yaw=m.yaw_rad,
        omega_body=m.omega_body_radps,
        velocity_body=m.velocity_body_mps,
        velocity_cov=m.velocity_covariance,
    )


def detect_ping(frame: SonarFrame, detector: DetectorConfig):
    """``(linear amplitude, detections, their measurements)`` of a frame: the part of a ping that needs
    no navigation."""
    amp = to_linear_amplitude(frame.image, frame.scale, frame.db_range)
    found = detect_targets(amp, frame.range_min_m, frame.range_max_m, frame.azimuths_rad, detector)
    eps = range_resolution(frame.range_min_m, frame.range_max_m, frame.n_ranges)
    meas = measurements_from_detections(
        list(found.detections), eps, frame.azimuths_rad, detector.tile_rows, detector.tile_cols
    )
    return amp, found, meas


def ping_scan(frame: SonarFrame, state: NavState, meas, mount: SonarMount, edge_margin_m: float) -> Scan:
    """The :class:`Scan` of one ping: the state's motion (None where it cannot drive the flow,
    :func:`flow_usable`) and its uncertainty (:func:`nav_sigma_of`), the measurements ``meas`` inside the
    effective region by ``edge_margin_m`` (with a motion: the region needs the attitude and altitude),
    the image's field of view and the body origin's position."""
    nav, sigma = nav_from_state(_core_view(state))
    sigma = nav_sigma_of(state, sigma)
    if meas and nav is not None:
        keep = inside_effective_region(
            [x.range_m for x in meas],
            [x.azimuth_rad for x in meas],
            nav,
            mount,
            frame.tx_beamwidth_rad,
            edge_margin_m,
        )
        meas = tuple(x for x, k in zip(meas, keep, strict=True) if k)
    az = frame.azimuths_rad
    fov = FieldOfView(frame.range_min_m, frame.range_max_m, float(az[0]), float(az[-1]))
    return Scan(
        frame.header.stamp_ns, tuple(meas), nav, sigma, field_of_view=fov, position_ned=state.position_ned_m
    )
