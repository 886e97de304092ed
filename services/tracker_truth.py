"""The obstacle tracker scored against the simulator's per-ping echo truth (issue 16 item 1).

What the demo's detection-based figure cannot say (the error of a prediction against a *detection*
carries the detection's own noise, about 1 m across a 1.5° beam at 40 m): whether each true object
is tracked, by how many track ids, how many confirmed tracks sit on nothing, and how far each model's
one-ping-ahead prediction falls from the object's true echo. The truth is
``Simulation.truth(seq)`` (:mod:`services.sensor_bridge.sim.truth`): per object in view, its
intensity-weighted echo centroid and the image cells its echo covers. It never crosses the bus.

**Where the tracks come from** (:func:`replay_tracker`). The tracker publishes only its configured
model's tracks (``tracker/tracks``), each as its filtered state after the ping; the baseline model's
tracks and every one-ping-ahead prediction stay inside the service. So the scorer runs the tracker's
per-ping pipeline again, outside the stack, on the same inputs: the frames the simulator renders
(every ping on its own, byte for byte the same, ``Simulation.ping``) and the navigation states the
live run published; the same steps as ``TrackerService._track`` (detector, measurements from its
tiles, the effective-region margin, one :class:`~.obstacle_tracker.tracking.Scan` stepped through
both trackers), without flows, alerts or publishing. The demo checks that this replay reproduces the live
tracker's own figures (confirmed tracks, updates per model; ``replay.matches_live``). A prediction is
read from each :class:`~.obstacle_tracker.track_types.TrackerStep`: for a confirmed track updated at
the ping, its ``PredictionError``'s ``predicted_range_m/azimuth_rad``; for one that took a miss, its
state, which is then the prediction itself (no update moved it). A track confirmed at this very ping
was tentative when predicted and has no scored prediction.

**Definitions** (all in the fan plane of the image, ``x = d sin δ``, ``y = d cos δ``, the image's
ranges: a true range times ``PingTruth.range_scale``):

* *in view*: the ping's truth holds the object's echo in the image (``PingTruth.objects``), however
  weak (an echo of the vertical beam's tail counts).
* *on an object*: a confirmed track whose state lies within the object's **gate**: the distance from
  the track to the nearest cell centre of the echo's footprint is at most
  ``resolution_cells × ρ(d)`` with ``ρ(d) = hypot(ε_r, d·β)``, ``ε_r`` the range cell and ``β`` the
  horizontal beam width (the sonar's resolution cell at that range: an echo is spread over one range
  cell by the pulse and over one beam width across). The footprint is the object's (it covers a long
  wreck, not a disc around its centroid). The margin, ``GATE_RESOLUTION_CELLS`` = 3, is for what
  blurs a track off the footprint: the point spread (one cell) and the filter's lag behind its
  detections. Measured (realistic preset; the distance from each confirmed nav-aided track to the
  nearest footprint, in ρ, at pings with an object in view): survey (DIDSON) 1039 of 1203 within
  1 ρ, 13 in 1-3 ρ, none in 3-4 ρ; moored-mine (Reson 8101) 92 of 153 within 1 ρ, none in 1-4 ρ;
  shipwreck 258 of 580 within 1 ρ, 22 in 1-3 ρ, 15 in 3-4 ρ and a continuum beyond (a wreck's
  strong echo spreads past its footprint by range blur and beam leakage, which the truth's cells
  leave out). 3 ρ keeps the point spread and parts the compact objects' tracks from the seafloor
  texture beside them. A track in two gates goes to the nearer footprint.
* *tracked ping* of an object: in view, with at least one confirmed track of the published model on
  it. ``track_ids``: every confirmed track of the published model on it at some ping.
* *false track*: a confirmed track on an object on fewer than half of the pings it was confirmed
  (``FALSE_TRACK_ON_OBJECT_SHARE``): a track that spends most of its confirmed life on nothing.
* *prediction error*: at ping ``k``, for a confirmed track on object ``o`` at ``k`` with a
  prediction, the fan-plane distance from its one-ping-ahead prediction (from ping ``k-1``) to
  ``o``'s true echo centroid at ``k``. RMS per object and model, and over every object: the whole
  pass, and the *turning* pings, where the true yaw rate exceeds ``TURNING_YAW_RATE_RADPS``
  (2°/s, the issue's). For an object larger than its resolution cell a track on one part of it is
  scored against the whole echo's centroid: the figure then holds the track's offset from the
  centroid, for both models alike; compare models, not absolute values, on extended objects
  (``echo_extent_m``: the median over its pings of the farthest footprint cell from the centroid).
* *point prediction error* (``prediction_rmse_truth_point_m``, per object ``prediction_rmse_point_m``):
  the same prediction against where the world point under the track's state at ping ``k-1`` shows
  at ``k``: that state's ray placed on the horizontal plane at the depth of ``o``'s true echo centroid
  (``geometry.elevation_on_plane``, the elevation the image lost), moved into ping ``k``'s true sonar
  pose (``geometry.world_to_sonar_polar``): what a perfect one-ping-ahead predictor of a still point
  outputs. It leaves out the track's offset from the centroid, so it is the figure that compares the
  models on an extended object (a 28 m wreck), and it needs a state at the previous ping (the pings
  consecutive). Both ignore detection noise: neither compares with a detection.

Pure: no transport. :class:`TruthScorer` takes one ping at a time (truth, yaw rate, both models'
tracks) and keeps only the per-ping associations.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.errors import FlsightError

from .common.geometry import elevation_on_plane, sonar_polar_to_world, world_to_sonar_polar

__all__ = [
    "FALSE_TRACK_ON_OBJECT_SHARE",
    "TURNING_YAW_RATE_RADPS",
    "ImageGeometry",
    "TrackAtPing",
    "TruthScorer",
    "TruthScoreError",
    "GATE_RESOLUTION_CELLS",
    "associate",
    "replay_tracker",
    "tracks_at_ping",
]

TURNING_YAW_RATE_RADPS = math.radians(2.0)
"""A ping is *turning* when the true yaw rate's magnitude exceeds this (rad/s): issue 16's 2°/s."""

GATE_RESOLUTION_CELLS = 3.0
"""A confirmed track is on an object within this many resolution cells of its footprint (module doc)."""

FALSE_TRACK_ON_OBJECT_SHARE = 0.5
"""A confirmed track is false when on an object on fewer than this share of its confirmed pings."""


class TruthScoreError(FlsightError, ValueError):
    """Input the scorer cannot use (a geometry without beams, pings out of order); the message says what."""


@dataclass(frozen=True)
class ImageGeometry:
    """The polar image the tracks and the truth share: ``range_min_m``/``range_max_m`` (m),
    ``n_ranges`` rows, ``azimuths_rad`` (beam centres, rad), ``beamwidth_rad`` (horizontal, rad)."""

    range_min_m: float
    range_max_m: float
    n_ranges: int
    azimuths_rad: tuple[float, ...]
    beamwidth_rad: float

    def __post_init__(self) -> None:
        if not (self.n_ranges > 0 and self.range_max_m > self.range_min_m and len(self.azimuths_rad) > 0):
            raise TruthScoreError(
                f"image geometry needs rows, beams and range_max > range_min; got {self.n_ranges} rows, "
                f"{len(self.azimuths_rad)} beams, {self.range_min_m}..{self.range_max_m} m"
            )
        if not self.beamwidth_rad > 0:
            raise TruthScoreError(f"beamwidth_rad must be > 0, got {self.beamwidth_rad}")

    @property
    def range_cell_m(self) -> float:
        """``ε_r = (r_max - r_min) / M`` (paper 001 eq. 3)."""
        return (self.range_max_m - self.range_min_m) / self.n_ranges

    def resolution_m(self, range_m) -> np.ndarray:
        """``ρ(d) = hypot(ε_r, d·β)`` (m): the resolution cell's size at range ``d``."""
        return np.hypot(self.range_cell_m, np.asarray(range_m, float) * self.beamwidth_rad)

    def cells_fan_xy(self, cells: np.ndarray) -> np.ndarray:
        """Fan-plane centres ``(K, 2)`` of image cells ``(K, 2)`` = (row, beam): ``d`` at the row's
        centre (``r_min + ε_r (row + ½)``), ``δ`` the beam's azimuth."""
        c = np.asarray(cells, int).reshape(-1, 2)
        d = self.range_min_m + self.range_cell_m * (c[:, 0] + 0.5)
        a = np.asarray(self.azimuths_rad, float)[c[:, 1]]
        return np.column_stack([d * np.sin(a), d * np.cos(a)])


def fan_xy(range_m, azimuth_rad) -> np.ndarray:
    """``(x, y) = (d sin δ, d cos δ)`` (m), paper 000 eq. 1; broadcasts to ``(..., 2)``."""
    d, a = np.asarray(range_m, float), np.asarray(azimuth_rad, float)
    return np.stack([d * np.sin(a), d * np.cos(a)], axis=-1)


@dataclass(frozen=True)
class TrackAtPing:
    """One track after one ping, as the scorer sees it: ``track_id``, ``status``, its state
    ``range_m``/``azimuth_rad`` (image range, m; rad) and its one-ping-ahead prediction for this ping
    ``predicted_range_m``/``predicted_azimuth_rad`` (NaN where none is scored: module doc)."""

    track_id: int
    status: str
    range_m: float
    azimuth_rad: float
    predicted_range_m: float = math.nan
    predicted_azimuth_rad: float = math.nan

    @property
    def has_prediction(self) -> bool:
        return math.isfinite(self.predicted_range_m) and math.isfinite(self.predicted_azimuth_rad)


def tracks_at_ping(step: Any) -> tuple[TrackAtPing, ...]:
    """The confirmed tracks of one ``TrackerStep`` with their predictions (module doc): an updated
    track's from its ``PredictionError``, a missed one's from its state (older than one ping)."""
    predicted = {e.track_id: (e.predicted_range_m, e.predicted_azimuth_rad) for e in step.prediction_errors}
    out = []
    for t in step.tracks:
        if t.status != "confirmed":
            continue
        if t.track_id in predicted:
            pr, pa = predicted[t.track_id]
        elif t.measurement_index < 0 and t.age > 1:
            pr, pa = t.range_m, t.azimuth_rad
        else:
            pr = pa = math.nan
        out.append(TrackAtPing(t.track_id, t.status, float(t.range_m), float(t.azimuth_rad), pr, pa))
    return tuple(out)


def associate(
    tracks: Sequence[TrackAtPing], truth: Any, geometry: ImageGeometry, cells: float
) -> dict[int, str]:
    """``track id -> object id`` for the confirmed tracks of one ping on an object of ``truth`` (a
    ``PingTruth``): within ``cells × ρ(d)`` of the object's footprint, the nearest footprint if two."""
    if not tracks or not truth.objects:
        return {}
    conf = [t for t in tracks if t.status == "confirmed"]
    if not conf:
        return {}
    xy = fan_xy([t.range_m for t in conf], [t.azimuth_rad for t in conf])  # (n, 2)
    gate = cells * geometry.resolution_m([t.range_m for t in conf])
    best = np.full(len(conf), np.inf)
    owner: list[str | None] = [None] * len(conf)
    for o in truth.objects:
        fp = geometry.cells_fan_xy(o.cells)
        if not len(fp):
            continue
        d = np.min(np.linalg.norm(xy[:, None, :] - fp[None, :, :], axis=2), axis=1)
        for i in np.nonzero((d <= gate) & (d < best))[0]:
            best[i], owner[i] = d[i], o.object_id
    return {t.track_id: oid for t, oid in zip(conf, owner, strict=True) if oid is not None}


def _rms(e: Sequence[float]) -> float | None:
    return round(float(np.sqrt(np.mean(np.square(e)))), 4) if len(e) else None


def _rmse_and_ratio(models, errors, errors_turning) -> tuple[dict[str, Any], dict[str, Any]]:
    """``({model: rms, model_turning: rms}, {nav_aided_over_constant_velocity[_turning]: ratio})``."""
    rmse: dict[str, Any] = {}
    for m in models:
        rmse[m] = _rms(errors[m])
        rmse[f"{m}_turning"] = _rms(errors_turning[m])
    ratio = {}
    for suffix in ("", "_turning"):
        na, cv = rmse.get(f"nav_aided{suffix}"), rmse.get(f"constant_velocity{suffix}")
        ratio[f"nav_aided_over_constant_velocity{suffix}"] = round(na / cv, 4) if na and cv else None
    return rmse, ratio


@dataclass
class _ObjectTally:
    clutter: bool
    in_view: int = 0
    tracked: int = 0
    track_ids: set[int] = field(default_factory=set)
    extents: list[float] = field(default_factory=list)
    errors: dict[str, list[float]] = field(default_factory=dict)
    point_errors: dict[str, list[float]] = field(default_factory=dict)


class TruthScorer:
    """Accumulates the truth-based figures ping by ping (module doc for every definition).

    ``models``: the trackers' names (``nav_aided``, ``constant_velocity``); ``published``: the one whose
    tracks the stack publishes (coverage and ``false_tracks`` are its). ``geometry``: the image's;
    ``cells``: the gate's margin in resolution cells (:data:`GATE_RESOLUTION_CELLS`).
    """

    def __init__(
        self,
        models: Sequence[str],
        published: str,
        geometry: ImageGeometry,
        cells: float = GATE_RESOLUTION_CELLS,
        turning_yaw_rate_radps: float = TURNING_YAW_RATE_RADPS,
    ) -> None:
        if published not in models:
            raise TruthScoreError(f"published model {published!r} is not one of {list(models)}")
        self.models, self.published, self.geometry = tuple(models), published, geometry
        self.cells, self.turning = float(cells), float(turning_yaw_rate_radps)
        self.objects: dict[str, _ObjectTally] = {}
        self.pings = 0
        self.turning_pings = 0
        self._last_seq: int | None = None
        # per model, track id -> [confirmed pings, pings on an object]
        self.life: dict[str, dict[int, list[int]]] = {m: {} for m in self.models}
        self.errors: dict[str, list[float]] = {m: [] for m in self.models}
        self.errors_turning: dict[str, list[float]] = {m: [] for m in self.models}
        self.point_errors: dict[str, list[float]] = {m: [] for m in self.models}
        self.point_errors_turning: dict[str, list[float]] = {m: [] for m in self.models}
        # the previous ping: (seq, truth, {model: {track id: (range, azimuth)}}) of its confirmed tracks
        self._prev: tuple[int, Any, dict[str, dict[int, tuple[float, float]]]] | None = None

    def add(
        self, seq: int, truth: Any, yaw_rate_radps: float, tracks: Mapping[str, Sequence[TrackAtPing]]
    ) -> None:
        """One ping: its ``truth`` (a ``PingTruth``), the true yaw rate (rad/s) and each model's tracks."""
        if self._last_seq is not None and seq <= self._last_seq:
            raise TruthScoreError(f"ping {seq} does not follow ping {self._last_seq}")
        self._last_seq = seq
        self.pings += 1
        turning = abs(float(yaw_rate_radps)) > self.turning
        self.turning_pings += turning
        scale = float(getattr(truth, "range_scale", 1.0))
        centroid = {o.object_id: fan_xy(o.range_m * scale, o.azimuth_rad) for o in truth.objects}
        depth = {o.object_id: float(np.asarray(o.position_ned, float)[2]) for o in truth.objects}
        for o in truth.objects:
            tally = self.objects.setdefault(o.object_id, _ObjectTally(bool(o.is_clutter)))
            tally.in_view += 1
            fp = self.geometry.cells_fan_xy(o.cells)
            if len(fp):
                tally.extents.append(float(np.max(np.linalg.norm(fp - centroid[o.object_id], axis=1))))
        for model in self.models:
            ts = tracks.get(model, ())
            on = associate(ts, truth, self.geometry, self.cells)
            for t in ts:
                if t.status != "confirmed":
                    continue
                life = self.life[model].setdefault(t.track_id, [0, 0])
                life[0] += 1
                oid = on.get(t.track_id)
                if oid is None:
                    continue
                life[1] += 1
                tally = self.objects[oid]
                if model == self.published:
                    tally.track_ids.add(t.track_id)
                if t.has_prediction:
                    e = float(
                        np.linalg.norm(fan_xy(t.predicted_range_m, t.predicted_azimuth_rad) - centroid[oid])
                    )
                    tally.errors.setdefault(model, []).append(e)
                    self.errors[model].append(e)
                    if turning:
                        self.errors_turning[model].append(e)
                    target = self._point_target(seq, model, t.track_id, truth, depth[oid])
                    if target is not None:
                        e = float(
                            np.linalg.norm(fan_xy(t.predicted_range_m, t.predicted_azimuth_rad) - target)
                        )
                        tally.point_errors.setdefault(model, []).append(e)
                        self.point_errors[model].append(e)
                        if turning:
                            self.point_errors_turning[model].append(e)
            if model == self.published:
                for oid in set(on.values()):
                    self.objects[oid].tracked += 1
        self._prev = (
            seq,
            truth,
            {
                m: {
                    t.track_id: (t.range_m, t.azimuth_rad)
                    for t in tracks.get(m, ())
                    if t.status == "confirmed"
                }
                for m in self.models
            },
        )

    def _point_target(self, seq: int, model: str, track_id: int, truth: Any, depth_ned_m: float):
        """Where the world point under the track's state at the previous ping shows at this ping (fan
        plane, m), by the true poses (module doc, *point*); None without a previous ping or state, or
        where that ray meets no plane at the object's depth."""
        if self._prev is None or self._prev[0] != seq - 1 or track_id not in self._prev[2][model]:
            return None
        truth0 = self._prev[1]
        r_img, a = self._prev[2][model][track_id]
        r = r_img / float(getattr(truth0, "range_scale", 1.0))
        p0, R0 = np.asarray(truth0.sonar_position_ned, float), np.asarray(truth0.R_world_sonar, float)
        e, ok = elevation_on_plane(r, a, R0, depth_ned_m - p0[2])
        if not bool(ok):
            return None
        world = sonar_polar_to_world(r, a, float(e), p0, R0)
        r1, a1, _ = world_to_sonar_polar(world, truth.sonar_position_ned, truth.R_world_sonar)
        return fan_xy(float(r1) * float(getattr(truth, "range_scale", 1.0)), float(a1))

    def false_tracks(self, model: str) -> list[int]:
        """Confirmed tracks of ``model`` on an object on fewer than half their confirmed pings."""
        return sorted(tid for tid, (n, k) in self.life[model].items() if k < FALSE_TRACK_ON_OBJECT_SHARE * n)

    def result(self) -> dict[str, Any]:
        """The figures for ``summary.json``'s ``tracker`` (issue 16 item 1's names)."""
        objects = []
        for oid, t in sorted(self.objects.items()):
            objects.append(
                {
                    "id": oid,
                    "clutter": t.clutter,
                    "in_view_pings": t.in_view,
                    "tracked_pings": t.tracked,
                    "tracked_share": round(t.tracked / t.in_view, 4) if t.in_view else None,
                    "track_ids": sorted(t.track_ids),
                    "echo_extent_m": round(float(np.median(t.extents)), 3) if t.extents else None,
                    "prediction_rmse_m": {m: _rms(t.errors.get(m, [])) for m in self.models},
                    "prediction_pairs": {m: len(t.errors.get(m, [])) for m in self.models},
                    "prediction_rmse_point_m": {m: _rms(t.point_errors.get(m, [])) for m in self.models},
                }
            )
        false = {m: len(self.false_tracks(m)) for m in self.models}
        rmse, ratio = _rmse_and_ratio(self.models, self.errors, self.errors_turning)
        rmse_point, ratio_point = _rmse_and_ratio(self.models, self.point_errors, self.point_errors_turning)
        return {
            "objects": objects,
            "false_tracks": false[self.published],
            "false_tracks_per_600_pings": round(600.0 * false[self.published] / self.pings, 3)
            if self.pings
            else None,
            "false_tracks_by_model": false,
            "confirmed_tracks_by_model": {m: len(self.life[m]) for m in self.models},
            "prediction_rmse_truth_m": rmse,
            "prediction_ratio_truth": ratio,
            "prediction_pairs_truth": {
                **{m: len(self.errors[m]) for m in self.models},
                **{f"{m}_turning": len(self.errors_turning[m]) for m in self.models},
            },
            "prediction_rmse_truth_point_m": rmse_point,
            "prediction_ratio_truth_point": ratio_point,
            "prediction_pairs_truth_point": {
                **{m: len(self.point_errors[m]) for m in self.models},
                **{f"{m}_turning": len(self.point_errors_turning[m]) for m in self.models},
            },
            "truth_pings": self.pings,
            "turning_pings": self.turning_pings,
            "gate_resolution_cells": round(self.cells, 3),
        }


# --------------------------------------------------------------------------------------------
# The replay: the tracker's per-ping pipeline on the live run's inputs
# --------------------------------------------------------------------------------------------


@dataclass
class Replay:
    """What :func:`replay_tracker` keeps besides the steps: every confirmed id and every scored update
    per model (to compare with the live tracker's health stats), and the pings it refused."""

    confirmed_ids: dict[str, set[int]] = field(default_factory=dict)
    prediction_updates: dict[str, int] = field(default_factory=dict)
    refused_pings: int = 0


def replay_tracker(
    settings: Any, pings: Iterable[tuple[Any, Any]], replay: Replay | None = None
) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(seq, {model: TrackerStep})`` for each ``(SonarFrame, NavState)`` of ``pings``, stepped as
    ``TrackerService._track`` steps them (the same ``obstacle_tracker.pipeline`` functions) with
    ``settings`` (``TrackerSettings``), both models.

    ``replay``: filled with the confirmed ids and scored updates per model. A frame the service refuses
    (vendor scale, no tilt, a typed input error) yields nothing, as the service publishes nothing.
    """
    from .common.geometry import SonarMount
    from .obstacle_tracker.pipeline import detect_ping, ping_scan
    from .obstacle_tracker.tracking import build_tracker

    rep = replay if replay is not None else Replay()
    cfg = settings.tracker
    models = (cfg.model, "constant_velocity" if cfg.model == "nav_aided" else "nav_aided")
    for m in models:
        rep.confirmed_ids.setdefault(m, set())
        rep.prediction_updates.setdefault(m, 0)
    mount, trackers = None, {}
    det_cfg = settings.detector
    for frame, state in pings:
        tilt = (
            math.radians(settings.sonar_tilt_deg) if settings.sonar_tilt_deg is not None else frame.tilt_rad
        )
        if tilt is None or frame.scale == "vendor":
            rep.refused_pings += 1
            continue
        if mount is None or mount.tilt_rad != tilt:
            mount = SonarMount(tilt_rad=tilt, lever_arm_m=tuple(settings.sonar_lever_arm_m))
            # without the corridor: alerts only read the tracks (the live baseline has none either), and
            # they cost the replay a third of its tracking time
            trackers = {
                m: build_tracker(cfg.model_copy(update={"model": m, "corridor": None}), mount) for m in models
            }
        try:
            _, _, meas = detect_ping(frame, det_cfg)
            scan = ping_scan(frame, state, meas, mount, settings.edge_margin_m)
            steps = {m: trackers[m].step(scan) for m in models}
        except FlsightError:
            rep.refused_pings += 1
            continue
        for m, st in steps.items():
            rep.confirmed_ids[m].update(t.track_id for t in st.tracks if t.status == "confirmed")
            rep.prediction_updates[m] += len(st.prediction_errors)
        yield frame.header.seq, steps
