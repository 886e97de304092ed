"""Seafloor mapper messages: one 3-D scan line per ping (paper 001) and a periodic map summary."""

from __future__ import annotations

from pydantic import Field, model_validator

from .base import Message, NdArray


class ScanLine(Message):
    """The 3-D points one ping gives from the highlight extension of protruding objects."""

    SCHEMA = "flsight.mapping.ScanLine"
    FRAME_ID = "world"

    ping_seq: int = Field(ge=0, description="seq of the sonar frame.")
    beams: NdArray("i4", ndim=1) = Field(description="Beam (column) of each point.")
    rows: NdArray("f8", ndim=1) = Field(description="Sub-cell row of each point's edge.")
    points_ned_m: NdArray("f8", shape=(None, 3)) = Field(description="World position of each point (NED, m).")
    points_body_m: NdArray("f8", shape=(None, 3)) = Field(
        description="Body-frame position of each point (m)."
    )
    heights_m: NdArray("f8", ndim=1) = Field(description="Height of each point above the local seafloor (m).")
    detection_possible: bool = Field(
        description="False when navigation uncertainty makes detection impossible."
    )
    # last and optional: a ScanLine written before it decodes with None
    heights_sigma_m: NdArray("f8", ndim=1) | None = Field(
        None,
        description="1-σ of each point's height (m), propagated from navigation's altitude and attitude σ, "
        "the range cell and the mount's tilt σ (services.common.geometry.height_sigma); None: not known.",
    )

    @model_validator(mode="after")
    def _lengths(self) -> ScanLine:
        n = self.beams.shape[0]
        if not (
            self.rows.shape[0]
            == self.points_ned_m.shape[0]
            == self.points_body_m.shape[0]
            == self.heights_m.shape[0]
            == n
        ):
            raise ValueError("beams, rows, points and heights must have one entry per point")
        if self.heights_sigma_m is not None:
            sig = self.heights_sigma_m
            if sig.shape[0] != n:
                raise ValueError(f"heights_sigma_m has {sig.shape[0]} entries for {n} points")
            if not (sig >= 0).all():  # finite already (NdArray)
                raise ValueError("heights_sigma_m must be >= 0 m")
        return self


class MapSummary(Message):
    """Periodic summary of the map the mapper holds."""

    SCHEMA = "flsight.mapping.MapSummary"
    FRAME_ID = "world"

    points: int = Field(ge=0, description="Points stored.")
    cells: int = Field(ge=0, description="Grid cells with at least one point.")
    frames: int = Field(ge=0, description="Frames mapped.")
    rejected_frames: int = Field(ge=0, description="Frames rejected (bad geometry, invalid navigation).")
    cell_size_m: float = Field(gt=0, description="Grid cell size (m).")
    extent_ned_m: NdArray("f8", shape=(4,)) = Field(
        description="[north_min, north_max, east_min, east_max] (m)."
    )
    max_height_m: float | None = Field(None, description="Tallest cell above the seafloor (m).")


class MapPoints(Message):
    """Reply of the mapper's queryable for ``?region=n0,n1,e0,e1``: the stored points inside it."""

    SCHEMA = "flsight.mapping.MapPoints"
    FRAME_ID = "world"

    region_ned_m: NdArray("f8", shape=(4,)) = Field(
        description="[north_min, north_max, east_min, east_max] (m)."
    )
    points_ned_m: NdArray("f8", shape=(None, 3)) = Field(description="World position of each point (NED, m).")
    heights_m: NdArray("f8", ndim=1) = Field(description="Height of each point above the local seafloor (m).")

    @model_validator(mode="after")
    def _lengths(self) -> MapPoints:
        if self.points_ned_m.shape[0] != self.heights_m.shape[0]:
            raise ValueError("points_ned_m and heights_m must have one entry per point")
        return self


class MapGrid(Message):
    """Reply of the mapper's queryable for ``?grid``: the height grid (NaN where no cell has data)."""

    SCHEMA = "flsight.mapping.MapGrid"
    FRAME_ID = "world"

    cell_size_m: float = Field(gt=0, description="Cell size (m).")
    extent_ned_m: NdArray("f8", shape=(4,)) = Field(
        description="[north_min, north_max, east_min, east_max] (m)."
    )
    heights_m: NdArray("f4", ndim=2, finite=False) = Field(
        description="Top height per cell (m), rows = north, columns = east; NaN where empty."
    )
    counts: NdArray("i4", ndim=2) = Field(description="Accepted estimates per cell.")

    @model_validator(mode="after")
    def _shapes(self) -> MapGrid:
        if self.heights_m.shape != self.counts.shape:
            raise ValueError("heights_m and counts must have the same shape")
        return self
