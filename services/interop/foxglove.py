"""The ``foxglove`` profile: flsight messages as Foxglove's well-known schemas, in an MCAP Foxglove opens.

Written through foxglove-sdk (``foxglove.open_mcap`` and the typed channels of ``foxglove.channels``):
the SDK carries the maintained ``foxglove.*`` protobuf schemas and writes each channel with its
``FileDescriptorSet``, so nothing here hand-writes a schema of Foxglove's.

Channels (``<key>`` is the flsight key the input message came on, e.g. ``flsight/auv1/sonar/frame``):

==============================  ==========================  =============================================
topic                           schema                      from
==============================  ==========================  =============================================
``<key>/polar``                 ``foxglove.RawImage``       SonarFrame: the polar image as it is, rows =
                                                            ranges (row 0 nearest, at the top), columns =
                                                            beams (column 0 port-most); mono8 / mono16
                                                            (little-endian) / 32FC1 for u1 / u2 / f4
``<key>/fan``                   ``foxglove.CompressedImage`` SonarFrame: the fan (paper 000 eq. 1-3,
                                                            services/common/fan.py) as PNG, the
                                                            dashboard's display levels, apex at the bottom
``<key>/tf``                    ``foxglove.FrameTransform`` NavState: world_ned -> body_frd
``<key>/path``                  ``foxglove.PosesInFrame``   NavState: the path so far in world_ned, one
                                                            message per second of mission
``<key>/fix``                   ``foxglove.LocationFix``    NavState with lat_deg/lon_deg
``<prefix>/tf_static``          ``foxglove.FrameTransform`` world_enu -> world_ned (fixed) and
                                                            body_frd -> sonar (the frame's tilt)
``<key>/scene``                 ``foxglove.SceneUpdate``    Tracks, Detections, Alert, InspectionTrigger
``<key>/points``                ``foxglove.PointCloud``     ScanLine: x, y, z (NED) and height, float32
``<prefix>/mapper/map/grid``    ``foxglove.Grid``           the height map (MapGrid, per-cell maximum of
                                                            the scan lines), every 10 s and at the end
``<key>``                       JSON (jsonschema)           every other message, health included
==============================  ==========================  =============================================

Frames. flsight's world is NED (x north, y east, z down) and the body FRD (DESIGN.md "Conventions");
Foxglove's 3-D panel works in any right-handed frame, so the transforms are published as they are:
``world_ned`` -> ``body_frd`` is ``(position_ned_m, R_world_body)`` with ``R = Rz(yaw) Ry(pitch)
Rx(roll)`` (services/common/geometry.rotation_zyx) and its quaternion (geometry.quaternion_xyzw);
``body_frd`` -> ``sonar`` is the mount tilt (geometry.SonarMount, the frame's ``tilt_rad``; the lever arm
is not in a recording and is taken as zero). For a z-up view, one fixed transform ``world_enu`` ->
``world_ned`` (geometry.R_ENU_NED: x east, y north, z up) is published too: choose ``world_enu`` as the
display frame in Foxglove. Nothing is converted silently: every pose stays in the frame it was measured in.

Times. ``log_time`` is the input's (when the recorder received the message); every Foxglove message's
``timestamp`` is the flsight ``stamp_ns`` (time of measurement), so transforms and scenes meet at the
sonar's ping times. Static transforms carry timestamp 0 (valid from the start).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove import Channel, Context, Schema, open_mcap
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformChannel,
    GridChannel,
    LocationFixChannel,
    PointCloudChannel,
    PosesInFrameChannel,
    RawImageChannel,
    SceneUpdateChannel,
)
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    Color,
    CompressedImage,
    CubePrimitive,
    Duration,
    FrameTransform,
    Grid,
    LocationFix,
    LocationFixPositionCovarianceType,
    PackedElementField,
    PackedElementFieldNumericType,
    PointCloud,
    Pose,
    PosesInFrame,
    Quaternion,
    RawImage,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector2,
    Vector3,
)

from schemas.base import Message
from schemas.codec import decode_any
from schemas.errors import DecodeError, FlsightError
from schemas.mapping import MapGrid, MapSummary, ScanLine
from schemas.nav import NavState
from schemas.sonar import SonarFrame
from schemas.tracking import Alert, Detections, Tracks
from schemas.trigger import InspectionTrigger

from ..common.fan import FanGeometry
from ..common.geometry import R_ENU_NED, SonarMount, polar_to_sonar_xyz, quaternion_xyzw, rotation_zyx_fast
from .report import ConvertReport

__all__ = [
    "FRAME_WORLD",
    "FRAME_BODY",
    "FRAME_SONAR",
    "FRAME_ENU",
    "FAN_SIZE_PX",
    "FoxgloveWriter",
    "convert",
    "raw_image",
    "fan_image",
    "frame_transform",
    "enu_transform",
    "sonar_mount_transform",
    "location_fix",
    "tracks_scene",
    "detections_scene",
    "alert_scene",
    "trigger_scene",
    "scanline_cloud",
    "map_grid",
    "json_schema_of",
    "json_payload",
]

FRAME_WORLD = "world_ned"
FRAME_BODY = "body_frd"
FRAME_SONAR = "sonar"
FRAME_ENU = "world_enu"

# Longer side of the fan PNG (px): 320 px show a 512-range frame at 1.6 rows per pixel (the polar
# RawImage keeps every sample) for ~0.2-0.5 ms a ping (render 0.1 ms, PNG 0.1-0.4 ms; 400 px cost twice
# that). cv2's PNG with no row filter, RLE (the fan is half zeros); zlib level 1 for a live server (what
# goes out is what the link carries), level 0 (stored) into an MCAP file, whose LZ4 chunks compress it
# as well: the wave-basin recording converts to 30 MB either way, and level 1 costs 0.6 ms more a ping,
# 0.22 s of its 0.94 s (bench/bench_convert.py)
FAN_SIZE_PX = 320
PNG_LEVEL_LIVE = 1
PNG_LEVEL_FILE = 0


def _png_params(level: int) -> list[int]:
    return [
        cv2.IMWRITE_PNG_COMPRESSION, int(level),
        cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE,
        cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
    ]  # fmt: skip

_IMAGE_ENCODING = {np.dtype("u1"): "mono8", np.dtype("<u2"): "mono16", np.dtype("<f4"): "32FC1"}
_F32 = PackedElementFieldNumericType.Float32
PATH_PERIOD_NS = 1_000_000_000  # one PosesInFrame per second of mission
PATH_MAX_POSES = 5000  # the path keeps its newest poses (at 10 Hz, 8 minutes)
GRID_PERIOD_NS = 10_000_000_000  # one map Grid per 10 s of mission, and the last at the end
# the mapper's ?grid cap (MapperSettings.max_grid_cells; a test holds them equal): not imported from the
# service, whose import (zenoh, the store) would double a short conversion's time
MAPPER_MAX_GRID_CELLS = 16_384

_GREEN = Color(r=0.25, g=0.85, b=0.25, a=0.9)
_GREY = Color(r=0.65, g=0.65, b=0.65, a=0.7)
_RED = Color(r=0.95, g=0.2, b=0.15, a=0.9)
_ORANGE = Color(r=1.0, g=0.6, b=0.1, a=0.9)
_YELLOW = Color(r=1.0, g=0.9, b=0.1, a=0.9)
_CYAN = Color(r=0.1, g=0.9, b=0.95, a=0.6)
_WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_TRACK_COLOR = {"confirmed": _GREEN, "tentative": _GREY, "lost": _RED}
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


class FoxgloveInputError(FlsightError, ValueError):
    """A message cannot be drawn as its Foxglove schema (the message names the field)."""


def _ts(stamp_ns: int) -> Timestamp:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def _vec(v) -> Vector3:
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else v
    return Vector3(x=float(x), y=float(y), z=float(z))


def _quat(R) -> Quaternion:
    x, y, z, w = quaternion_xyzw(R)
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(position, orientation: Quaternion = _IDENTITY) -> Pose:
    return Pose(position=_vec(position), orientation=orientation)


# ---- conversions, one per message kind (pure: a flsight message in, foxglove messages out) ----------


def raw_image(frame: SonarFrame) -> RawImage:
    """The polar image as a ``foxglove.RawImage``: width = beams, height = ranges, the samples' bytes as
    they are (little-endian), ``step`` = beams x bytes per sample."""
    img = np.asarray(frame.image)
    enc = _IMAGE_ENCODING.get(img.dtype)
    if enc is None:
        raise FoxgloveInputError(f"SonarFrame.image dtype {img.dtype} has no foxglove.RawImage encoding")
    height, width = img.shape
    return RawImage(
        timestamp=_ts(frame.header.stamp_ns),
        frame_id=FRAME_SONAR,
        width=int(width),
        height=int(height),
        encoding=enc,
        step=int(width * img.dtype.itemsize),
        data=np.ascontiguousarray(img).tobytes(),
    )


# the value of each uint8 code: [0] as it is (log codes), [1] in dB (a linear amplitude, as display_levels)
_LEVEL_VALUES = (
    np.arange(256, dtype=np.float32),
    20.0 * np.log10(np.maximum(np.arange(256, dtype=np.float32), 1e-6)),
)


def _u8_levels(frame: SonarFrame) -> np.ndarray:
    """The dashboard's display levels (services/topside/render.display_levels). For uint8 samples the
    same mapping as a 256-entry table: the percentiles from the histogram, the per-value formula applied
    to 0..255 (a sample's level depends only on its value and the two percentiles)."""
    from ..topside.render import display_levels

    img = np.asarray(frame.image)
    if img.dtype != np.uint8:
        return display_levels(frame)
    hist = cv2.calcHist([img], [0], None, [256], [0, 256])  # float32 counts, exact below 2^24 samples
    cum = np.cumsum(hist.ravel().astype(np.int64))
    n = int(cum[-1])
    values = _LEVEL_VALUES[frame.scale == "linear"]
    # numpy's default ('linear') percentile of the sorted samples: samples k and k + 1 of each
    pos = np.array([0.01, 0.997]) * (n - 1)
    k = np.floor(pos)
    at = np.searchsorted(cum, np.concatenate([k, np.minimum(k + 1, n - 1)]), side="right")
    ab = values[at].astype(float)
    lo, hi = (ab[:2] + (ab[2:] - ab[:2]) * (pos - k)).tolist()
    if not hi > lo:
        hi = lo + 1.0
    lut = np.clip((values - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    return cv2.LUT(img, lut)


def fan_geometry_of(frame: SonarFrame, size_px: int = FAN_SIZE_PX) -> FanGeometry:
    from ..topside.render import fan_geometry

    return fan_geometry(frame, size_px)


def fan_image(
    frame: SonarFrame,
    geom: FanGeometry | None = None,
    size_px: int = FAN_SIZE_PX,
    png_level: int = PNG_LEVEL_LIVE,
) -> CompressedImage:
    """The fan (sector) view of the frame as a PNG ``foxglove.CompressedImage``: display levels as on the
    dashboard, rendered by services/common/fan.FanGeometry (apex at the bottom centre, starboard right).
    ``png_level``: zlib's level (0 stored … 9); lossless at every level."""
    geom = geom or fan_geometry_of(frame, size_px)
    fan = geom.render(_u8_levels(frame))
    ok, buf = cv2.imencode(".png", fan, _png_params(png_level))
    if not ok:
        raise FoxgloveInputError("PNG encoding of the fan image failed")
    return CompressedImage(
        timestamp=_ts(frame.header.stamp_ns), frame_id=FRAME_SONAR, data=buf.tobytes(), format="png"
    )


def frame_transform(nav: NavState, rotation: Quaternion | None = None) -> FrameTransform:
    """``world_ned`` -> ``body_frd``: translation = the body origin in NED (m), rotation = the quaternion
    of ``R_world_body = Rz(yaw) Ry(pitch) Rx(roll)`` (body vectors to world vectors, as Foxglove's
    parent <- child transform is)."""
    return FrameTransform(
        timestamp=_ts(nav.header.stamp_ns),
        parent_frame_id=FRAME_WORLD,
        child_frame_id=FRAME_BODY,
        translation=_vec(nav.position_ned_m),
        rotation=rotation or _nav_rotation(nav),
    )


def _nav_rotation(nav: NavState) -> Quaternion:
    """The quaternion of ``R_world_body`` (geometry.rotation_zyx_fast, the scalar twin of rotation_zyx)."""
    return _quat(rotation_zyx_fast(nav.roll_rad, nav.pitch_rad, nav.yaw_rad))


def enu_transform() -> FrameTransform:
    """The fixed ``world_enu`` -> ``world_ned`` transform (geometry.R_ENU_NED maps NED vectors to ENU),
    timestamp 0: a z-up display frame for Foxglove's 3-D panel."""
    return FrameTransform(
        timestamp=Timestamp(0, 0),
        parent_frame_id=FRAME_ENU,
        child_frame_id=FRAME_WORLD,
        translation=Vector3(x=0.0, y=0.0, z=0.0),
        rotation=_quat(R_ENU_NED),
    )


def sonar_mount_transform(tilt_rad: float, stamp_ns: int = 0) -> FrameTransform:
    """``body_frd`` -> ``sonar``: the mount rotation of a sonar tilted down by ``tilt_rad``
    (geometry.SonarMount: ``R_body_sonar = Ry(-tilt)``); zero lever arm (a recording does not carry it).
    Timestamp 0 (from the start) unless ``stamp_ns`` says from when."""
    mount = SonarMount(tilt_rad=float(tilt_rad))
    return FrameTransform(
        timestamp=_ts(stamp_ns),
        parent_frame_id=FRAME_BODY,
        child_frame_id=FRAME_SONAR,
        translation=_vec(mount.lever_arm),
        rotation=_quat(mount.rotation),
    )


def location_fix(nav: NavState) -> LocationFix | None:
    """Latitude/longitude of the body origin (WGS 84), None without them. ``altitude`` = ``-depth_m``
    (height above the sea surface, not above the ellipsoid; 0 without a depth); the covariance is
    navigation's position covariance turned from NED into the ENU order LocationFix asks for."""
    if nav.lat_deg is None or nav.lon_deg is None:
        return None
    cov = R_ENU_NED @ np.asarray(nav.position_covariance, float) @ R_ENU_NED.T
    return LocationFix(
        timestamp=_ts(nav.header.stamp_ns),
        frame_id=FRAME_BODY,
        latitude=float(nav.lat_deg),
        longitude=float(nav.lon_deg),
        altitude=-float(nav.depth_m) if nav.depth_m is not None else 0.0,
        position_covariance=[float(v) for v in cov.ravel()],
        position_covariance_type=LocationFixPositionCovarianceType.Known,
    )


def _text(position, text: str, color: Color = _WHITE) -> TextPrimitive:
    return TextPrimitive(
        pose=_pose(position), billboard=True, font_size=14.0, scale_invariant=True, color=color, text=text
    )


def _in_sonar(range_m, azimuth_rad) -> np.ndarray:
    """Sonar-frame positions ``(n, 3)`` of ranges and azimuths on the boresight plane (elevation 0;
    geometry.polar_to_sonar_xyz), one call for a whole message."""
    r = np.asarray(range_m, float).reshape(-1)
    a = np.asarray(azimuth_rad, float).reshape(-1)
    return np.asarray(polar_to_sonar_xyz(r, a, np.zeros_like(r)), float).reshape(-1, 3)


_DELETE_ALL = SceneEntityDeletion(type=SceneEntityDeletionType.All, id="")


def tracks_scene(tracks: Tracks, size_m: float = 0.3) -> SceneUpdate:
    """One entity per track (the topic's earlier entities deleted first): a cube of ``size_m`` at the
    track's world position (``world_ned``) when georeferenced, else at its filtered range and azimuth in
    the ``sonar`` frame; a label with id, status and model; colour by status."""
    stamp = _ts(tracks.header.stamp_ns)
    entities = []
    polar = _in_sonar([t.range_m for t in tracks.tracks], [t.azimuth_rad for t in tracks.tracks])
    for t, in_sonar in zip(tracks.tracks, polar, strict=True):
        if t.position_ned_m is not None:
            frame, pos = FRAME_WORLD, np.asarray(t.position_ned_m, float)
        else:
            frame, pos = FRAME_SONAR, in_sonar
        color = _TRACK_COLOR.get(t.status, _GREY)
        label = f"T{t.track_id} {t.status} {t.model}" + (" nav-degraded" if t.nav_degraded else "")
        entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=frame,
                id=f"track-{t.track_id}",
                cubes=[
                    CubePrimitive(pose=_pose(pos), size=Vector3(x=size_m, y=size_m, z=size_m), color=color)
                ],
                texts=[_text(pos - np.array([0.0, 0.0, size_m]), label, color)],
            )
        )
    return SceneUpdate(deletions=[_DELETE_ALL], entities=entities)


def detections_scene(dets: Detections, size_m: float = 0.2) -> SceneUpdate:
    """One sphere per detection at its centre of mass (range, azimuth) in the ``sonar`` frame."""
    stamp = _ts(dets.header.stamp_ns)
    size = Vector3(x=size_m, y=size_m, z=size_m)
    polar = _in_sonar([d.range_m for d in dets.detections], [d.azimuth_rad for d in dets.detections])
    entities = [
        SceneEntity(
            timestamp=stamp,
            frame_id=FRAME_SONAR,
            id=f"det-{d.detection_id}",
            spheres=[SpherePrimitive(pose=_pose(pos), size=size, color=_YELLOW)],
        )
        for d, pos in zip(dets.detections, polar, strict=True)
    ]
    return SceneUpdate(deletions=[_DELETE_ALL], entities=entities)


def alert_scene(alert: Alert, size_m: float = 0.5, lifetime_s: float = 2.0) -> SceneUpdate:
    """The alert's predicted position (``world_ned``) as a sphere with a label, shown ``lifetime_s``."""
    pos = np.asarray(alert.position_ned_m, float)
    color = _RED if alert.severity == "warning" else _ORANGE
    label = f"ALERT T{alert.track_id} {alert.severity}: corridor in {alert.time_to_corridor_s:.1f} s"
    return SceneUpdate(
        entities=[
            SceneEntity(
                timestamp=_ts(alert.header.stamp_ns),
                frame_id=FRAME_WORLD,
                id=f"alert-{alert.track_id}",
                lifetime=Duration.from_secs(lifetime_s),
                spheres=[
                    SpherePrimitive(pose=_pose(pos), size=Vector3(x=size_m, y=size_m, z=size_m), color=color)
                ],
                texts=[_text(pos - np.array([0.0, 0.0, size_m]), label, color)],
            )
        ]
    )


def trigger_scene(trig: InspectionTrigger) -> SceneUpdate:
    """The object of a trigger as a box in ``world_ned``: footprint north x east, height up from the
    seafloor point ``position_ned_m`` (the box's centre is ``height/2`` above it, z down); a label. The
    entity's id is the trigger id, so a revision replaces it; it stays (no lifetime)."""
    h = max(float(trig.height_m), 0.05)
    n, e, d = (float(v) for v in trig.position_ned_m)
    centre = np.array([n, e, d - h / 2.0])
    size = Vector3(x=max(float(trig.footprint_m[0]), 0.05), y=max(float(trig.footprint_m[1]), 0.05), z=h)
    label = f"{trig.trigger_id}: {trig.height_m:.2f} m high (rev {trig.revision})"
    return SceneUpdate(
        entities=[
            SceneEntity(
                timestamp=_ts(trig.header.stamp_ns),
                frame_id=FRAME_WORLD,
                id=trig.trigger_id,
                cubes=[CubePrimitive(pose=_pose(centre), size=size, color=_CYAN)],
                texts=[_text(centre - np.array([0.0, 0.0, h]), label, _CYAN)],
            )
        ]
    )


_CLOUD_FIELDS = [
    PackedElementField(name="x", offset=0, type=_F32),
    PackedElementField(name="y", offset=4, type=_F32),
    PackedElementField(name="z", offset=8, type=_F32),
    PackedElementField(name="height", offset=12, type=_F32),
]


def scanline_cloud(line: ScanLine) -> PointCloud:
    """The scan line's points in ``world_ned`` (x north, y east, z down; m) with their height above the
    seafloor, four float32 per point (stride 16 bytes)."""
    pts = np.empty((line.points_ned_m.shape[0], 4), dtype="<f4")
    pts[:, :3] = line.points_ned_m
    pts[:, 3] = line.heights_m
    return PointCloud(
        timestamp=_ts(line.header.stamp_ns),
        frame_id=FRAME_WORLD,
        pose=_pose((0.0, 0.0, 0.0)),
        point_stride=16,
        fields=_CLOUD_FIELDS,
        data=pts.tobytes(),
    )


def map_grid(grid: MapGrid, seafloor_depth_m: float = 0.0, stamp_ns: int | None = None) -> Grid:
    """The height map as a ``foxglove.Grid`` in ``world_ned``, one float32 field ``height`` (m above the
    seafloor, NaN where empty). MapGrid rows run north and columns east; Grid's columns run along the
    pose's x and rows along y, so with the identity orientation x = north, y = east the cells are the
    MapGrid transposed: ``data[east j][north i] = heights_m[i, j]``. The grid's corner is at
    ``(north_min, east_min, seafloor_depth_m)``: drawn on the seafloor (navigation's plane) below."""
    h = np.asarray(grid.heights_m, dtype="<f4").T
    n_east, n_north = h.shape
    c = float(grid.cell_size_m)
    return Grid(
        timestamp=_ts(grid.header.stamp_ns if stamp_ns is None else stamp_ns),
        frame_id=FRAME_WORLD,
        pose=_pose((float(grid.extent_ned_m[0]), float(grid.extent_ned_m[2]), float(seafloor_depth_m))),
        column_count=int(n_north),
        cell_size=Vector2(x=c, y=c),
        row_stride=int(n_north * 4),
        cell_stride=4,
        fields=[PackedElementField(name="height", offset=0, type=_F32)],
        data=np.ascontiguousarray(h).tobytes(),
    )


# ---- JSON channels ----------------------------------------------------------------------------------


def _json_arrays(node: Any) -> Any:
    """The message's JSON Schema with each numpy array field (an object of dtype, shape and offset on
    the msgpack wire) as the nested lists its JSON form has (pydantic's json mode: ``tolist``); arrays
    that may hold NaN allow null, which :func:`json_payload` writes for NaN."""
    if isinstance(node, dict):
        if "x-ndim" in node and node.get("type") == "object":
            ndim = node.get("x-ndim")
            leaf: dict = {"type": "number"} if node.get("x-finite", True) else {"type": ["number", "null"]}
            out: dict = {"type": "array"} if ndim is None else leaf
            for _ in range(ndim or 0):
                out = {"type": "array", "items": out}
            out["description"] = "numpy array as nested lists"
            return out
        return {k: _json_arrays(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_json_arrays(v) for v in node]
    return node


_FOXGLOVE_SCALARS = ("boolean", "string", "number", "integer")
_SCHEMA_NOTES = ("description", "title", "enum", "minimum", "maximum", "default")


def _foxglove_field(node: dict, defs: dict) -> dict | None:
    """One property's schema in the subset of JSON Schema that Foxglove reads (its ``parseJsonSchema``,
    read in foxglove/studio 1.48's mcap-support): a single ``type`` per field, one of boolean, string,
    number, integer, an object with ``properties`` or an array whose ``items`` is one of those but not
    an array. None: Foxglove cannot type it (a nested array, a mixed union, a field of any type)."""
    if "$ref" in node:  # pydantic's #/$defs/Name, inlined (Foxglove follows no reference)
        target = defs[node["$ref"].rsplit("/", 1)[-1]]
        node = {**target, **{k: v for k, v in node.items() if k != "$ref"}}
    alternatives = node.get("anyOf") or node.get("oneOf")
    if alternatives is not None:  # Optional[X] is anyOf [X, null]: typed as X, null in the data
        typed = [a for a in alternatives if a.get("type") != "null"]
        if len(typed) != 1:
            return None
        notes = {k: v for k, v in node.items() if k in _SCHEMA_NOTES and k != "default"}
        return _foxglove_field({**typed[0], **notes}, defs)
    kind = node.get("type")
    if isinstance(kind, list):  # ["number", "null"]: NaN written as null
        kinds = [k for k in kind if k != "null"]
        if len(kinds) != 1:
            return None
        kind = kinds[0]
    out = {k: v for k, v in node.items() if k in _SCHEMA_NOTES and v is not None}
    if kind in _FOXGLOVE_SCALARS:
        return {**out, "type": kind}
    if kind == "object":
        return {**out, **_foxglove_object(node, defs)}
    if kind == "array":
        items = node.get("items")
        item = _foxglove_field(items, defs) if isinstance(items, dict) else None
        if item is None or item["type"] == "array":
            return None
        return {**out, "type": "array", "items": item}
    return None


def _foxglove_object(node: dict, defs: dict) -> dict:
    """An object's properties in Foxglove's subset; what it cannot type is named under
    ``x-flsight-untyped`` (the JSON still carries it, and Foxglove shows it, untyped). A map (pydantic's
    ``additionalProperties`` schema, no properties) is an object with no typed properties."""
    props, untyped = {}, []
    for name, field in (node.get("properties") or {}).items():
        typed = _foxglove_field(field, defs)
        if typed is None:
            untyped.append(name)
        else:
            props[name] = typed
    out: dict = {"type": "object", "properties": props}
    required = [r for r in node.get("required", []) if r in props]
    if required:
        out["required"] = required
    if untyped:
        out["x-flsight-untyped"] = untyped
    return out


@functools.lru_cache(maxsize=64)
def json_schema_of(cls: type[Message]) -> Schema:
    """A ``jsonschema`` Schema record for the JSON form of a flsight message class (made once per class
    and process: pydantic's schema generation costs ~5 ms a class).

    In the subset of JSON Schema that Foxglove parses (:func:`_foxglove_field`): pydantic's ``$defs``
    inlined, ``Optional[X]`` typed as ``X`` (null in the data where None), NaN-able numbers as numbers.
    Fields it cannot type (matrices: nested arrays) are listed under ``x-flsight-untyped`` and left out
    of ``properties``; the JSON carries them all the same. The profile's msgpack twin (``flsight``
    profile) keeps the full schema."""
    raw = _json_arrays(cls.model_json_schema(by_alias=True))
    doc = _foxglove_object(raw, raw.get("$defs", {}))
    doc["title"] = cls.SCHEMA
    doc["description"] = raw.get("description", "")
    doc["x-flsight-version"] = cls.VERSION
    return Schema(name=cls.SCHEMA, encoding="jsonschema", data=json.dumps(doc).encode())


def json_payload(msg: Message) -> bytes:
    """The message as strict JSON: field names as on the wire, arrays as lists, NaN and inf as null
    (pydantic's ``model_dump_json``, its default ``ser_json_inf_nan='null'``)."""
    return msg.model_dump_json(by_alias=True).encode()


# ---- the writer -------------------------------------------------------------------------------------

_TYPED = {
    "polar": RawImageChannel,
    "fan": CompressedImageChannel,
    "tf": FrameTransformChannel,
    "tf_static": FrameTransformChannel,
    "path": PosesInFrameChannel,
    "fix": LocationFixChannel,
    "scene": SceneUpdateChannel,
    "points": PointCloudChannel,
    "grid": GridChannel,
}
# message kinds drawn only as their Foxglove views (their arrays would make big, slow JSON)
_NO_JSON = (SonarFrame, ScanLine)


class FoxgloveWriter:
    """Writes flsight bus messages to an MCAP file as Foxglove channels (module docstring).

    Same interface as :class:`services.sensor_bridge.recording.McapRecorder` (``write(key, payload,
    encoding, log_time_ns, publish_time_ns)``, ``count``, ``close``), so ``flsight record --profile
    foxglove`` writes through it; :meth:`write_message` takes a message already decoded. Counts go to
    ``report`` (a :class:`ConvertReport`). ``path`` None: no MCAP; the channels go to whatever sink
    :attr:`context` has (``flsight monitor --foxglove``: foxglove-sdk's WebSocket server,
    :mod:`services.interop.foxglove_live`). Not thread-safe: one thread writes.
    """

    def __init__(
        self,
        path: str | Path | None,
        metadata: dict[str, str] | None = None,
        *,
        fan_size_px: int = FAN_SIZE_PX,
        report: ConvertReport | None = None,
    ) -> None:
        self.path = None if path is None else Path(path)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.report = report or ConvertReport(profile="foxglove", output=str(self.path or "live"))
        self.fan_size_px = int(fan_size_px)
        self._ctx = Context()
        # LZ4 chunks: cheaper to write than the SDK's default zstd (the images are most of the bytes, and
        # the fans are PNG already), and Foxglove reads both; compression_threads=0: on this thread (no
        # thread per core on a vehicle)
        self._writer = None
        if self.path is not None:
            options = MCAPWriteOptions(compression=MCAPCompression.Lz4, compression_threads=0)
            self._writer = open_mcap(
                self.path, allow_overwrite=True, context=self._ctx, writer_options=options
            )
            meta = {
                "profile": "foxglove",
                "frames": f"{FRAME_ENU} -> {FRAME_WORLD} -> {FRAME_BODY} -> {FRAME_SONAR}",
            }
            meta.update({k: str(v) for k, v in (metadata or {}).items()})
            self._writer.write_metadata("flsight", meta)
        self._channels: dict[str, Any] = {}
        self._geoms: dict[tuple, FanGeometry] = {}
        self._tilts: dict[str, float] = {}
        self._static_prefixes: set[str] = set()
        self._path: dict[str, list[Pose]] = {}
        self._path_last: dict[str, int] = {}
        self._seafloor_m: dict[str, float] = {}
        self._maps: dict[str, _MapState] = {}
        self.count = 0  # input messages written
        self._last_log_ns = 0
        self._png_level = PNG_LEVEL_LIVE if self.path is None else PNG_LEVEL_FILE
        self._closed = False

    # ---- channels ----

    def _channel(self, topic: str, view: str | None, cls: type[Message] | None = None):
        ch = self._channels.get(topic)
        if ch is None:
            if view is not None:
                ch = _TYPED[view](topic, context=self._ctx)
            else:
                assert cls is not None
                ch = Channel(topic, schema=json_schema_of(cls), message_encoding="json", context=self._ctx)
            self._channels[topic] = ch
        return ch

    def _log(self, topic: str, view: str | None, msg: Any, log_time_ns: int, cls=None) -> None:
        self._channel(topic, view, cls).log(msg, log_time=log_time_ns)
        self.report.count_out(topic)

    # ---- input ----

    def write(self, key: str, payload: bytes, encoding: str, log_time_ns: int, publish_time_ns: int) -> None:
        """One bus message as recorded (McapRecorder's interface): decoded with the project's codec, then
        :meth:`write_message`. An undecodable payload is skipped and counted by reason."""
        self.count += 1
        self.report.count_in(key, publish_time_ns)
        try:
            msg = decode_any(payload, key)
        except DecodeError as exc:
            self.report.skip(f"undecodable ({exc.reason}) on {key}")
            return
        self._convert(key, msg, log_time_ns)

    def write_message(self, key: str, msg: Message, log_time_ns: int) -> None:
        self.count += 1
        self.report.count_in(key, msg.header.stamp_ns)
        self._convert(key, msg, log_time_ns)

    def _convert(self, key: str, msg: Message, log_ns: int) -> None:
        self._last_log_ns = log_ns
        prefix = "/".join(key.split("/")[:2])
        if prefix not in self._static_prefixes:
            self._static_prefixes.add(prefix)
            self._log(f"{prefix}/tf_static", "tf_static", enu_transform(), log_ns)
        try:
            self._convert_one(key, prefix, msg, log_ns)
        except FlsightError as exc:  # a value the view cannot show: counted, the rest goes on
            self.report.skip(f"{type(exc).__name__} on {key}: {exc}")

    def _convert_one(self, key: str, prefix: str, msg: Message, log_ns: int) -> None:
        if not isinstance(msg, _NO_JSON):
            self._log(key, None, json_payload(msg), log_ns, type(msg))
        if isinstance(msg, SonarFrame):
            self._sonar(key, prefix, msg, log_ns)
        elif isinstance(msg, NavState):
            self._nav(key, msg, log_ns)
            sf = msg.seafloor_depth_m
            if sf is None and msg.depth_m is not None and msg.altitude_m is not None:
                sf = msg.depth_m + msg.altitude_m
            if sf is not None:
                self._seafloor_m[prefix] = float(sf)
        elif isinstance(msg, Tracks):
            self._log(f"{key}/scene", "scene", tracks_scene(msg), log_ns)
        elif isinstance(msg, Detections):
            self._log(f"{key}/scene", "scene", detections_scene(msg), log_ns)
        elif isinstance(msg, Alert):
            self._log(f"{key}/scene", "scene", alert_scene(msg), log_ns)
        elif isinstance(msg, InspectionTrigger):
            self._log(f"{key}/scene", "scene", trigger_scene(msg), log_ns)
        elif isinstance(msg, ScanLine):
            self._log(f"{key}/points", "points", scanline_cloud(msg), log_ns)
            self._map(prefix).add(msg)
        elif isinstance(msg, MapSummary):
            self._emit_grid(prefix, msg, log_ns)
        elif isinstance(msg, MapGrid):
            self._log(f"{key}/grid", "grid", map_grid(msg, self._seafloor_m.get(prefix, 0.0)), log_ns)

    def _sonar(self, key: str, prefix: str, frame: SonarFrame, log_ns: int) -> None:
        self._log(f"{key}/polar", "polar", raw_image(frame), log_ns)
        gkey = (frame.azimuths_rad.tobytes(), frame.range_min_m, frame.range_max_m, frame.n_ranges)
        geom = self._geoms.get(gkey)
        if geom is None:
            if len(self._geoms) >= 16:
                self._geoms.clear()
            geom = self._geoms[gkey] = fan_geometry_of(frame, self.fan_size_px)
        # the fan is drawn on this thread: a worker thread drawing it was slower (1.12 s against 0.94 s for
        # the wave-basin recording): the GIL passed back and forth between the two at every cv2 call
        self._log(f"{key}/fan", "fan", fan_image(frame, geom, png_level=self._png_level), log_ns)
        if frame.tilt_rad is not None and self._tilts.get(prefix) != frame.tilt_rad:
            # the first tilt holds from the start (timestamp 0), a change from the frame that has it
            stamp = 0 if prefix not in self._tilts else frame.header.stamp_ns
            self._tilts[prefix] = frame.tilt_rad
            self._log(
                f"{prefix}/tf_static", "tf_static", sonar_mount_transform(frame.tilt_rad, stamp), log_ns
            )

    def _nav(self, key: str, nav: NavState, log_ns: int) -> None:
        q = _nav_rotation(nav)
        self._log(f"{key}/tf", "tf", frame_transform(nav, q), log_ns)
        fix = location_fix(nav)
        if fix is not None:
            self._log(f"{key}/fix", "fix", fix, log_ns)
        path = self._path.setdefault(key, [])
        path.append(_pose(nav.position_ned_m, q))
        if len(path) > PATH_MAX_POSES:
            del path[: len(path) - PATH_MAX_POSES]
        last = self._path_last.get(key)
        if last is None or nav.header.stamp_ns - last >= PATH_PERIOD_NS:
            self._path_last[key] = nav.header.stamp_ns
            msg = PosesInFrame(timestamp=_ts(nav.header.stamp_ns), frame_id=FRAME_WORLD, poses=path)
            self._log(f"{key}/path", "path", msg, log_ns)

    def _map(self, prefix: str) -> _MapState:
        state = self._maps.get(prefix)
        if state is None:
            state = self._maps[prefix] = _MapState()
        return state

    def _emit_grid(self, prefix: str, summary: MapSummary | None, log_ns: int, final: bool = False) -> None:
        """A Grid at a MapSummary once ``GRID_PERIOD_NS`` of mission (scan-line stamps) has passed since
        the last one, and a last one at the end."""
        state = self._map(prefix)
        if summary is not None:
            state.summary = summary
        due = (
            state.last_stamp_ns is not None
            and state.emitted_ns is not None
            and state.last_stamp_ns - state.emitted_ns >= GRID_PERIOD_NS
        )
        if not (due or (final and state.dirty)) or state.summary is None:
            return
        grid = state.grid(state.summary)
        if grid is not None:
            state.emitted_ns = state.last_stamp_ns
            topic = f"{prefix}/mapper/map/grid"
            self._log(
                topic, "grid", map_grid(grid, self._seafloor_m.get(prefix, 0.0), state.last_stamp_ns), log_ns
            )

    def close(self) -> None:
        """Finish the MCAP (the last map, summary, footer); a closed writer ignores a second close."""
        if self._closed:
            return
        self._closed = True
        for prefix in list(self._maps):
            try:
                self._emit_grid(prefix, None, self._last_log_ns, final=True)
            except FlsightError as exc:
                self.report.skip(f"{type(exc).__name__} on the last map of {prefix}: {exc}")
        for ch in self._channels.values():
            ch.close()
        if self._writer is not None:
            self._writer.close()

    @property
    def context(self) -> Context:
        """The foxglove-sdk context the channels log to (its sinks: the MCAP file, a server)."""
        return self._ctx

    def __enter__(self) -> FoxgloveWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_KEY_BIAS = 1 << 30  # cell indices within +-2^30 cells: a key (i + B) * 2^31 + (j + B) fits an int64


class _MapState:
    """The height map rebuilt from the recording's scan lines on the cell size each MapSummary states,
    laid out and coarsened as the mapper answers ``?grid`` (heightgrid's cells ``i = floor(north / c)``,
    ``j = floor(east / c)``, :func:`~services.common.heightgrid.coarsen_grid` to max_grid_cells): per cell
    the **highest point** any scan line put there and the number of points, which is what HeightGrid
    gives with ``min_support=1`` and radius 0 (a test holds them equal). Kept as sorted cell keys with
    their maximum and count, merged with the new points at each Grid (numpy, no per-ping Python).

    Not the mapper's confirmed top (3 scan lines agreeing within 3 cm): that statistic's refresh costs
    ~0.27 s for the 13,000 cells of the wave basin, against ~0.01 s for the maximum, and would by itself
    hold a 37 s recording's conversion under the 50x real time floor. The two differ where one line saw
    something the others did not (697 of 13,667 cells of the basin are unconfirmed): the triggers
    (``trigger/event/scene``) and ``flsight map export`` of the mapper's database show the confirmed
    map."""

    def __init__(self) -> None:
        self.lines: list[tuple[np.ndarray, np.ndarray]] = []  # (north, east) and heights of every line
        self.merged = 0  # lines already in the cell table
        self.cell: float | None = None
        self.keys = np.empty(0, np.int64)
        self.top = np.empty(0)
        self.count = np.empty(0, np.int64)
        self.summary: MapSummary | None = None
        self.last_stamp_ns: int | None = None  # newest scan line's stamp
        self.emitted_ns: int | None = None  # last_stamp_ns when the last Grid went out
        self.last: MapGrid | None = None

    @property
    def dirty(self) -> bool:
        return self.merged < len(self.lines)

    def add(self, line: ScanLine) -> None:
        self.last_stamp_ns = line.header.stamp_ns
        if self.emitted_ns is None:  # the first Grid a period after the first line
            self.emitted_ns = line.header.stamp_ns
        if line.points_ned_m.shape[0]:
            self.lines.append(
                (np.asarray(line.points_ned_m[:, :2], float), np.asarray(line.heights_m, float))
            )

    def _merge(self, cell: float) -> None:
        from ..common.heightgrid import cell_index

        if cell != self.cell:  # a new cell size: every line again
            self.cell, self.merged = cell, 0
            self.keys, self.top, self.count = np.empty(0, np.int64), np.empty(0), np.empty(0, np.int64)
        new = self.lines[self.merged :]
        self.merged = len(self.lines)
        ne = np.concatenate([p for p, _ in new])
        h = np.concatenate([v for _, v in new])
        i, j = cell_index(ne[:, 0], ne[:, 1], cell)
        keys = np.concatenate([self.keys, (i + _KEY_BIAS) * (1 << 31) + (j + _KEY_BIAS)])
        tops = np.concatenate([self.top, h])
        counts = np.concatenate([self.count, np.ones(h.shape[0], np.int64)])
        order = np.argsort(keys, kind="stable")
        keys, tops, counts = keys[order], tops[order], counts[order]
        starts = np.flatnonzero(np.concatenate([[True], keys[1:] != keys[:-1]]))
        self.keys = keys[starts]
        self.top = np.maximum.reduceat(tops, starts)
        self.count = np.add.reduceat(counts, starts)

    def grid(self, summary: MapSummary) -> MapGrid | None:
        from ..common.heightgrid import GridImage, coarsen_grid

        if not self.lines:
            return None
        cell = float(summary.cell_size_m)
        if cell == self.cell and not self.dirty and self.last is not None:
            return self.last
        self._merge(cell)
        i = self.keys // (1 << 31) - _KEY_BIAS
        j = self.keys % (1 << 31) - _KEY_BIAS
        i0, j0 = int(i.min()), int(j.min())
        shape = (int(i.max()) - i0 + 1, int(j.max()) - j0 + 1)
        values = np.full(shape, np.nan)
        values[i - i0, j - j0] = self.top
        counts = np.zeros(shape)
        counts[i - i0, j - j0] = self.count
        extent = np.array([i0 * cell, (i0 + shape[0]) * cell, j0 * cell, (j0 + shape[1]) * cell])
        image, counts = coarsen_grid(GridImage(values, extent, cell), counts, MAPPER_MAX_GRID_CELLS)
        values, extent, c = image
        self.last = MapGrid.build(
            summary.header.stamp_ns,
            0,
            "interop/foxglove",
            cell_size_m=float(c),
            extent_ned_m=np.asarray(extent, float),
            heights_m=np.asarray(values, np.float32),
            counts=np.nan_to_num(np.asarray(counts, float)).astype(np.int32),
        )
        return self.last


# ---- the profile's entry point ----------------------------------------------------------------------


def convert(
    in_path: Path, out_path: Path, progress: Callable[[ConvertReport], None] | None = None
) -> ConvertReport:
    """Convert an flsight recording (``flsight record`` / ``flsight demo --record``) into a Foxglove MCAP.

    Reads with the project's reader (services/sensor_bridge/recording.read_recording) and codec; a
    damaged input raises its CorruptRecordError after everything before the damage was written, and the
    output is closed (a whole MCAP) either way."""
    from ..sensor_bridge.recording import read_recording, recording_metadata

    t0 = time.perf_counter()
    report = ConvertReport(profile="foxglove", input=str(in_path), output=str(out_path))
    meta = {"converted_from": Path(in_path).name, **recording_metadata(in_path)}
    writer = FoxgloveWriter(out_path, meta, report=report)
    # cv2 splits each fan's remap over a thread per core, which for a 320 px fan costs more than it gives:
    # 0.34 s more CPU and no shorter wall time on the wave-basin recording. One thread while converting
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for i, rec in enumerate(read_recording(in_path)):
            writer.write(rec.key, rec.payload, rec.encoding, rec.log_time_ns, rec.publish_time_ns)
            if progress is not None and i % 500 == 499:
                report.seconds = time.perf_counter() - t0
                progress(report)
    finally:
        cv2.setNumThreads(threads)
        writer.close()
        report.seconds = time.perf_counter() - t0
    return report
