"""Approach-and-inspect messages: the durable inspection trigger, the scenario state and commands."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import IdField, Message, NdArray

ScenarioState = Literal["SEARCH", "APPROACH", "INSPECT", "RETURN"]


class InspectionTrigger(Message):
    """One object that stands out of the seafloor: raised once per object, persisted before publication."""

    SCHEMA = "flsight.trigger.InspectionTrigger"
    FRAME_ID = "world"

    trigger_id: str = IdField(description="Stable id of the trigger (unique per vehicle).")
    object_id: str = IdField(description="Id of the map object it is for.")
    position_ned_m: NdArray("f8", shape=(3,)) = Field(description="Object centre on the seafloor (NED, m).")
    position_sigma_m: float = Field(ge=0, description="1-σ horizontal position uncertainty (m).")
    footprint_m: NdArray("f8", shape=(2,)) = Field(description="Extent along north and east (m).")
    height_m: float = Field(ge=0, description="Top of the object above the local seafloor (m).")
    height_sigma_m: float = Field(ge=0, description="1-σ of the height (m).")
    support_scanlines: int = Field(ge=1, description="Independent scan lines that support it.")
    revision: int = Field(
        0, ge=0, description="0 when raised; increases with each update of the same object."
    )


class TriggerState(Message):
    """The approach-and-inspect state machine, published on every transition."""

    SCHEMA = "flsight.trigger.TriggerState"
    FRAME_ID = "world"

    state: ScenarioState = Field(description="Current state.")
    previous: ScenarioState | None = Field(None, description="State before this transition.")
    trigger_id: str | None = IdField(None, description="Trigger being served, if any.")
    reason: str = Field(description="Why the transition happened.")


class TriggerStatus(Message):
    """Where one trigger stands in the scenario, published whenever that changes (and answered by the
    trigger store's ``?status`` query, so a topside that was cut off sees where every trigger stands)."""

    SCHEMA = "flsight.trigger.TriggerStatus"
    FRAME_ID = "world"

    trigger_id: str = IdField(description="The trigger.")
    status: Literal["queued", "active", "inspected", "timeout", "vetoed", "aborted"] = Field(
        description="queued (waiting), active (being approached or inspected), or how it ended."
    )
    acknowledged: bool = Field(description="An operator acknowledged it.")
    operator: str | None = IdField(None, description="Who last acknowledged or vetoed it, if anyone.")


class MissionCommand(Message):
    """What the vehicle controller must do next in the scenario."""

    SCHEMA = "flsight.trigger.MissionCommand"
    VERSION = 2  # 2: extent_m and object_height_m, the area an inspection covers
    FRAME_ID = "world"

    command: Literal["goto", "inspect", "resume_survey", "hold"] = Field(description="Command kind.")
    trigger_id: str | None = IdField(None, description="Trigger it serves.")
    waypoint_ned_m: NdArray("f8", shape=(3,)) | None = Field(None, description="Target position (NED, m).")
    altitude_m: float | None = Field(None, ge=0, description="Altitude to hold (m).")
    timeout_s: float | None = Field(None, gt=0, description="Give up after this long (s).")
    survey_line: int | None = Field(None, ge=0, description="Survey leg to resume.")
    extent_m: NdArray("f8", shape=(2,)) | None = Field(
        None, description="Extent along north and east (m) of the area to inspect, centred on the waypoint."
    )
    object_height_m: float | None = Field(
        None, ge=0, description="Top of the object to inspect above the seafloor (m): the camera's footprint "
        "on it is that much smaller."
    )


class OperatorCommand(Message):
    """An operator's decision from topside; accepted only from an authorised source."""

    SCHEMA = "flsight.trigger.OperatorCommand"
    FRAME_ID = "world"

    action: Literal["acknowledge", "veto", "abort", "reset_navigation"] = Field(
        description="What the operator decided. 'reset_navigation' is navigation's: after a restart "
        "without a usable state, accept the origin as the vehicle's position (services/navigation)."
    )
    trigger_id: str | None = IdField(
        None, description="Trigger it applies to (None for abort and reset_navigation)."
    )
    operator: str = IdField(description="Operator identity.")
