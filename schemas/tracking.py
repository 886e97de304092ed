"""Obstacle tracker messages: detections, flows, tracks and avoidance alerts (paper 000)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from .base import STRICT, Message, NdArray


class Detection(BaseModel):
    """One connected group of non-Rayleigh tiles in a sonar frame."""

    model_config = STRICT

    detection_id: int = Field(ge=0, description="Index of the detection within its frame.")
    row: float = Field(description="Centre of mass, polar row (fractional).")
    col: float = Field(description="Centre of mass, polar column (fractional).")
    range_m: float = Field(ge=0, description="Centre of mass, slant range (m).")
    azimuth_rad: float = Field(description="Centre of mass, azimuth (rad).")
    fan_xy_m: NdArray("f8", shape=(2,)) = Field(
        description="Centre in the fan image plane (m): [across, along]."
    )
    area_m2: float = Field(ge=0, description="Area of the group (m², approximate).")
    contrast: float = Field(description="Mean std/mean ratio departure of the group from the Rayleigh value.")


class Detections(Message):
    """All detections of one ping."""

    SCHEMA = "flsight.tracking.Detections"
    FRAME_ID = "sonar"

    ping_seq: int = Field(ge=0, description="seq of the sonar frame.")
    detections: list[Detection] = Field(description="Detections of this ping (may be empty).")


class FlowVector(BaseModel):
    """Theoretical (navigation-predicted) and observed (correlation) motion of a detection, one ping ahead."""

    model_config = STRICT

    detection_id: int = Field(ge=0, description="Detection this flow belongs to.")
    origin_fan_m: NdArray("f8", shape=(2,)) = Field(description="Start point in the fan plane (m).")
    theoretical_fan_m: NdArray("f8", shape=(2,)) = Field(
        description="Predicted displacement (m), paper 000 eq. 15."
    )
    observed_fan_m: NdArray("f8", shape=(2,)) | None = Field(
        None, description="Correlation displacement (m)."
    )
    difference_px: float | None = Field(None, ge=0, description="|theoretical - observed| in fan pixels.")


class Flows(Message):
    """All flow vectors of one ping."""

    SCHEMA = "flsight.tracking.Flows"
    FRAME_ID = "sonar"

    ping_seq: int = Field(ge=0, description="seq of the sonar frame.")
    flows: list[FlowVector] = Field(description="One per detection that has a predecessor.")


class Track(BaseModel):
    """State of one tracked target."""

    model_config = STRICT

    track_id: int = Field(ge=0, description="Stable id of the track.")
    status: Literal["tentative", "confirmed", "lost"] = Field(description="Track management state.")
    model: Literal["nav_aided", "constant_velocity"] = Field(description="Process model used for prediction.")
    range_m: float = Field(ge=0, description="Filtered slant range (m).")
    azimuth_rad: float = Field(description="Filtered azimuth (rad).")
    covariance: NdArray("f8", shape=(2, 2)) = Field(description="Covariance of [range, azimuth].")
    position_ned_m: NdArray("f8", shape=(3,)) | None = Field(
        None, description="World position if georeferenced."
    )
    hits: int = Field(ge=0, description="Updates with an associated detection.")
    misses: int = Field(ge=0, description="Consecutive pings without one.")
    nav_degraded: bool = Field(False, description="True when prediction fell back for lack of navigation.")


class Tracks(Message):
    """All live tracks after one ping."""

    SCHEMA = "flsight.tracking.Tracks"
    FRAME_ID = "sonar"

    ping_seq: int = Field(ge=0, description="seq of the sonar frame.")
    tracks: list[Track] = Field(description="Tracks after this ping's update.")


class Alert(Message):
    """A confirmed track predicted to enter the vehicle's path corridor within the horizon."""

    SCHEMA = "flsight.tracking.Alert"
    FRAME_ID = "world"

    track_id: int = Field(ge=0, description="Track that raised the alert.")
    time_to_corridor_s: float = Field(ge=0, description="Predicted time until it enters the corridor (s).")
    position_ned_m: NdArray("f8", shape=(3,)) = Field(description="Predicted world position (NED, m).")
    severity: Literal["caution", "warning"] = Field(
        description="Caution beyond half the horizon, else warning."
    )
    # last and optional: an Alert written before them decodes with None
    time_to_closest_approach_s: float | None = Field(
        None, ge=0, description="Predicted time until the track is closest to the vehicle (s)."
    )
    closest_approach_m: float | None = Field(
        None, ge=0, description="Its predicted distance from the body origin then (m)."
    )
