"""The obstacle tracker service: detections, both optical flows, Kalman tracks and avoidance alerts.

Shell only. Each sonar frame is paired with its navigation state
(:class:`~services.common.pingjoin.PingJoiner`); the Rayleigh detector (:mod:`.detection`) finds the
targets, detections on the effective region's edges are dropped (they move with the vehicle), and the
same detections feed two trackers (:mod:`.tracking`): the configured one, whose tracks are published,
and the other (navigation-aided vs constant velocity), so their one-ping-ahead prediction errors are
measured side by side on the same data (``Health.stats``). For each detection of the previous ping the
theoretical flow (:mod:`.flow`, paper 000) and the observed flow (:mod:`.observed_flow`) are published
with their difference.

Latency: a frame whose state has not come yet goes through the detector at once (it needs no
navigation; the same result as later), so what is left when the state arrives (navigation's
``publish_now`` sends it a few ms after the frame) is the tracking; the tracks go out first, then the
baseline tracker's step, the detections and the flows.

Degraded navigation (issue 17 item 2): obstacle avoidance must go on through a DVL dropout, so the
tracker refuses no ping for its navigation's σ; it down-weights. The nav-aided filter's process noise
is built from the state's own uncertainty (:func:`nav_sigma_of`): the body velocity's σ from
``velocity_covariance`` (which grows as the coast's random walk while navigation holds a velocity
through a bottom-lock loss), the altitude's from ``altitude_sigma_m``, each never below the
configured floor (:class:`~.track_types.NavUncertainty`). The flow needs the vehicle's motion, not its
position, so a state navigation marks invalid only for its position (``position_sigma``, or
``dvl_silent`` while the held velocity is still valid) still drives it (:func:`flow_view`). Health
``stats`` count the pings tracked on coasting navigation (``pings_nav_coasting``), on a
position-invalid state (``pings_nav_position_invalid``), and with no usable navigation at all (the
image-plane fallback, ``pings_nav_fallback``), and the largest velocity σ used.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from pydantic import Field

from schemas.errors import FlsightError
from schemas.nav import NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Alert, Detection, Detections, Flows, FlowVector, Track, Tracks

from ..common.config import ServiceSettings
from ..common.fan import FanGeometry
from ..common.geometry import SonarMount
from ..common.pingjoin import PingJoiner
from ..common.service import Fifo, Ring, Service
from .detection import DetectorConfig
from .flow import predict_polar
from .observed_flow import CorrelationConfig, compare_flows, fan_displacement_m, observed_flow
from .pipeline import COASTING_SIGMA_M, detect_ping, ping_scan
from .track_types import NavUncertainty
from .tracking import TrackerConfig, build_tracker

__all__ = ["TrackerSettings", "TrackerService", "main"]


class TrackerSettings(ServiceSettings):
    """Settings of the obstacle tracker."""

    detector: DetectorConfig = Field(default_factory=DetectorConfig, description="Rayleigh speckle detector.")
    tracker: TrackerConfig = Field(
        default_factory=TrackerConfig, description="Tracker (model, gate, M-of-N)."
    )
    correlation: CorrelationConfig = Field(default_factory=CorrelationConfig, description="Observed flow.")
    sonar_lever_arm_m: list[float] = Field(
        [0.0, 0.0, 0.0], min_length=3, max_length=3, description="Sonar position in the body frame (FRD, m)."
    )
    sonar_tilt_deg: float | None = Field(
        None, description="Sonar tilt (deg, down positive); None = the frame's."
    )
    edge_margin_m: float = Field(
        0.3, ge=0, description="Drop detections this close to the effective region's edges."
    )
    fan_width_px: int = Field(
        400, ge=32, description="Width of the fan image the flows are expressed in (px)."
    )
    sonar_ring: int = Field(16, ge=1, description="Capacity of the sonar-frame ring.")


class TrackerService(Service):
    name = "obstacle_tracker"

    def __init__(self, settings: TrackerSettings) -> None:
        super().__init__(settings)
        self.settings: TrackerSettings = settings
        self.join: PingJoiner[SonarFrame, NavState] = PingJoiner(settings.sonar_ring)
        self.mount: SonarMount | None = None
        self.trackers: dict[str, object] = {}
        self.prev: tuple[SonarFrame, np.ndarray, list, object] | None = None  # frame, amplitude, dets, nav
        self.flow_diff_px: list[float] = []
        self.confirmed_ids: set[int] = set()
        self.out_seq = dict.fromkeys(("det", "flow", "tracks", "alert"), self.seq_base)
        # seq -> (amplitude, detections, measurements) of frames whose state has not come yet (on_frame)
        self._early: OrderedDict[int, tuple] = OrderedDict()
        # pings by the navigation they were tracked on (module docstring); the largest velocity σ used
        self.nav_pings = dict.fromkeys(("coasting", "position_invalid", "fallback"), 0)
        self.max_velocity_sigma = 0.0

    def setup(self) -> None:
        self.pub_det = self.publisher("tracker/detections")
        self.pub_flow = self.publisher("tracker/flow")
        self.pub_tracks = self.publisher("tracker/tracks")
        self.pub_alert = self.publisher("tracker/alert")
        self.subscribe("sonar/frame", self.on_frame, Ring(self.settings.sonar_ring))
        self.subscribe("nav/state", self.on_nav, Fifo())

    def _mount(self, frame: SonarFrame) -> SonarMount | None:
        tilt = (
            math.radians(self.settings.sonar_tilt_deg)
            if self.settings.sonar_tilt_deg is not None
            else frame.tilt_rad
        )
        if tilt is None:
            return None
        if self.mount is None or self.mount.tilt_rad != tilt:
            self.mount = SonarMount(tilt_rad=tilt, lever_arm_m=tuple(self.settings.sonar_lever_arm_m))
            cfg = self.settings.tracker
            other = "constant_velocity" if cfg.model == "nav_aided" else "nav_aided"
            self.trackers = {
                cfg.model: build_tracker(cfg, self.mount),
                other: build_tracker(cfg.model_copy(update={"model": other, "corridor": None}), self.mount),
            }
        return self.mount

    def on_frame(self, m: SonarFrame, key: str) -> None:
        # judged as it arrives (the sonar's own clock, steady through a navigation outage), not when its
        # pair completes
        resynced = self.admit_stamp("sonar/frame", m.header.stamp_ns)
        if resynced is None:  # a stamp the filters cannot step to (backwards, a day ahead): nothing from it
            return
        if resynced:  # a new clock (a restarted bridge): tracks and pings of the old one go
            self.mount, self.trackers, self.prev = None, {}, None
            self.join.drop_frames()
            self._early.clear()
        pair = self.join.add_frame(m.header.seq, m)
        if pair:
            self.track(*pair)
        else:  # its state is not here yet: detect now, while navigation answers (the same result later)
            self._detect_early(m)

    def _detect_early(self, frame: SonarFrame) -> None:
        if frame.scale == "vendor":
            return  # refused when its state comes
        try:
            self._early[frame.header.seq] = self._detect(frame)
        except Exception:  # the frame is refused, or the error counted, when its state comes
            return
        while len(self._early) > self.settings.sonar_ring:
            self._early.popitem(last=False)

    def _detect(self, frame: SonarFrame):
        """``(linear amplitude, detections, their measurements)`` of a frame: the part of a ping that needs
        no navigation."""
        return detect_ping(frame, self.settings.detector)

    def on_nav(self, m: NavState, key: str) -> None:
        if m.ping_seq is not None and (pair := self.join.add_state(m.ping_seq, m)):
            self.track(*pair)

    # ------------------------------------------------------------------ one ping

    def track(self, frame: SonarFrame, state: NavState) -> None:
        try:
            self._track(frame, state)
        except FlsightError as exc:  # a frame or state the cores cannot take (a typed input error)
            self.note_error(f"frame_{type(exc).__name__}", f"ping {frame.header.seq}: {exc}")

    def _track(self, frame: SonarFrame, state: NavState) -> None:
        mount = self._mount(frame)
        if mount is None:
            self.note_error(
                "frame_geometry_missing", f"ping {frame.header.seq}: no tilt in the frame or settings"
            )
            return
        if frame.scale == "vendor":
            self.note_error(
                "frame_scale", f"ping {frame.header.seq}: vendor gain curve, not linear amplitude"
            )
            return
        early = self._early.pop(frame.header.seq, None)
        amp, found, meas = early if early is not None else self._detect(frame)
        dets = list(found.detections)
        scan = ping_scan(frame, state, meas, mount, self.settings.edge_margin_m)
        nav = scan.nav
        self._count_nav(state, nav, scan.nav_sigma)
        az = frame.azimuths_rad
        fan = FanGeometry(
            az, frame.range_min_m, frame.range_max_m, frame.n_ranges, width_px=self.settings.fan_width_px
        )
        model = self.settings.tracker.model
        self.publish_tracks(frame, self.trackers[model].step(scan), state)  # first: what a live consumer
        for name, tr in self.trackers.items():  # waits for; the baseline, detections and flows after it
            if name != model:
                tr.step(scan)
        self.publish_detections(frame, dets, fan)
        self.publish_flows(frame, amp, fan, mount, nav)
        self.prev = (frame, amp, dets, nav)

    def _count_nav(self, state: NavState, nav, sigma: NavUncertainty) -> None:
        if nav is None:
            self.nav_pings["fallback"] += 1
            return
        if not state.valid:
            self.nav_pings["position_invalid"] += 1
        if state.coast_sigma_m > COASTING_SIGMA_M:
            self.nav_pings["coasting"] += 1
        self.max_velocity_sigma = max(self.max_velocity_sigma, sigma.velocity_sigma_mps)

    def publish_detections(self, frame: SonarFrame, dets: list, fan: FanGeometry) -> None:
        items = []
        for i, d in enumerate(dets):
            u, v = fan.to_pixel(d.range_m, d.azimuth_rad)
            xy = np.array([u - fan.apex_px[0], fan.apex_px[1] - v], float) * fan.scale_m_per_px
            items.append(
                Detection(
                    detection_id=i,
                    row=float(d.row),
                    col=float(d.col),
                    range_m=float(d.range_m),
                    azimuth_rad=float(d.azimuth_rad),
                    fan_xy_m=xy,
                    area_m2=float(d.area_m2),
                    contrast=float(d.mean_contrast),
                )
            )
        self.pub_det.put(
            Detections.build(
                frame.header.stamp_ns,
                self.out_seq["det"],
                self.name,
                ping_seq=frame.header.seq,
                detections=items,
            )
        )
        self.out_seq["det"] += 1

    def publish_flows(
        self, frame: SonarFrame, amp: np.ndarray, fan: FanGeometry, mount: SonarMount, nav
    ) -> None:
        """Theoretical against observed motion of the previous ping's detections (paper 000 Fig. 3-4)."""
        if self.prev is None or not self.prev[2]:
            return
        pframe, pamp, pdets, pnav = self.prev
        if pamp.shape != amp.shape or pnav is None:
            return
        dt = (frame.header.stamp_ns - pframe.header.stamp_ns) * 1e-9
        r0 = np.array([d.range_m for d in pdets])
        a0 = np.array([d.azimuth_rad for d in pdets])
        pred = predict_polar(r0, a0, pnav, mount, dt)
        theo = fan_displacement_m(fan, r0, a0, pred.range_m, pred.azimuth_rad)
        obs = observed_flow(pamp, amp, pdets, fan, config=self.settings.correlation)
        obs_fan = np.full_like(theo, np.nan)
        for o in obs:
            if o.accepted:
                obs_fan[o.index] = o.fan_m
        cmp = compare_flows(theo, obs_fan, fan.scale_m_per_px)
        items = []
        for i in range(len(pdets)):
            u, v = fan.to_pixel(r0[i], a0[i])
            origin = np.array([u - fan.apex_px[0], fan.apex_px[1] - v]) * fan.scale_m_per_px
            t_ok, o_ok = bool(np.isfinite(theo[i]).all()), bool(np.isfinite(obs_fan[i]).all())
            diff = float(cmp.difference_norm_px[i]) if t_ok and o_ok else None
            if diff is not None:
                self.flow_diff_px.append(diff)
            if not t_ok:
                continue
            items.append(
                FlowVector(
                    detection_id=i,
                    origin_fan_m=origin,
                    theoretical_fan_m=np.asarray(theo[i], float),
                    observed_fan_m=np.asarray(obs_fan[i], float) if o_ok else None,
                    difference_px=diff,
                )
            )
        self.pub_flow.put(
            Flows.build(
                frame.header.stamp_ns,
                self.out_seq["flow"],
                self.name,
                ping_seq=pframe.header.seq,
                flows=items,
            )
        )
        self.out_seq["flow"] += 1

    def publish_tracks(self, frame: SonarFrame, step, state: NavState) -> None:
        tracks = []
        for t in step.tracks:
            if t.status == "confirmed":
                self.confirmed_ids.add(t.track_id)
            tracks.append(
                Track(
                    track_id=t.track_id,
                    status=t.status,
                    model=t.model,
                    range_m=max(0.0, float(t.range_m)),
                    azimuth_rad=float(t.azimuth_rad),
                    covariance=np.asarray(t.covariance, float)[:2, :2],
                    hits=t.hits,
                    misses=t.misses,
                    nav_degraded=bool(t.nav_degraded),
                )
            )
        self.pub_tracks.put(
            Tracks.build(
                frame.header.stamp_ns,
                self.out_seq["tracks"],
                self.name,
                ping_seq=frame.header.seq,
                tracks=tracks,
            )
        )
        self.out_seq["tracks"] += 1
        for a in step.alerts:
            pos = a.position_ned_m if a.position_ned_m is not None else np.full(3, 0.0)
            self.pub_alert.put(
                Alert.build(
                    a.stamp_ns,
                    self.out_seq["alert"],
                    self.name,
                    track_id=a.track_id,
                    time_to_corridor_s=float(a.time_to_corridor_s),
                    position_ned_m=np.asarray(pos, float),
                    severity=a.severity,
                    time_to_closest_approach_s=_finite_or_none(a.time_to_closest_approach_s),
                    closest_approach_m=_finite_or_none(a.closest_approach_m),
                )
            )
            self.out_seq["alert"] += 1

    def health(self):
        h = super().health()
        stats: dict[str, float] = {
            "tracks_confirmed": float(len(self.confirmed_ids)),
            "alerts": float(self.out_seq["alert"] - self.seq_base),
            "nav_later_states": float(self.join.later_states),
            "frames_waiting_for_state": float(self.join.waiting[0]),  # a run's end waits for none
            "frames_without_state": float(self.join.frames_without_state),  # given up: the join overflowed
            "pings_nav_coasting": float(self.nav_pings["coasting"]),
            "pings_nav_position_invalid": float(self.nav_pings["position_invalid"]),
            "pings_nav_fallback": float(self.nav_pings["fallback"]),
            "nav_velocity_sigma_mps.max": float(self.max_velocity_sigma),
        }
        for name, tr in self.trackers.items():
            rms = tr.prediction_rms_m()
            if rms is not None and math.isfinite(rms):
                stats[f"prediction_rmse_m.{name}"] = float(rms)
            stats[f"prediction_updates.{name}"] = float(len(tr.prediction_errors_m))
        if self.flow_diff_px:
            d = np.asarray(self.flow_diff_px)
            stats["flow_difference_px.median"] = float(np.median(d))
            stats["flow_difference_px.p95"] = float(np.percentile(d, 95))
            stats["flow_difference_px.n"] = float(d.size)
        return h.model_copy(update={"stats": stats})


def main(settings: TrackerSettings) -> int:
    return TrackerService(settings).run()


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
