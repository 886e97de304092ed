"""A mapper database's products in one folder: what ``flsight process`` and ``flsight map export`` write.

``grid.csv`` (the numeric grid), ``map.las`` (LAS 1.4) and ``map.ply`` (the points), ``heightmap.png``
(the grid coloured by height, with the vehicle's track and the triggers) and, with the map frame's
geodetic ``origin``, ``map.tif`` (GeoTIFF: height, count and σ bands), each through
:mod:`services.seafloor_mapper.export`. The origin places the LAS in its UTM zone with a WKT CRS, the
GeoTIFF in the origin's local projection and a lat/lon graticule on the PNG
(:mod:`services.common.geodesy`); without one they stay in local metres and ``warnings`` says so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .store import MapStore

__all__ = ["export_map", "trigger_markers"]


def trigger_markers(triggers: list) -> list[tuple[float, float, str]]:
    """The height map's markers of InspectionTrigger messages: ``(north, east, label)`` at the newest
    revision of each trigger."""
    latest = {t.trigger_id: t for t in sorted(triggers, key=lambda t: t.revision)}
    return [
        (float(t.position_ned_m[0]), float(t.position_ned_m[1]), f"trigger {t.trigger_id}")
        for t in latest.values()
    ]


def export_map(
    db_path: str | Path,
    out_dir: str | Path,
    *,
    origin: dict[str, float] | None = None,
    track: Any = None,
    triggers: list | None = None,
    cell_size_m: float | None = None,
    dive: str = "all",
    title: str | None = None,
) -> dict[str, Any]:
    """Write the map of ``db_path`` into ``out_dir``; returns ``{points, cells, files, heightmap_png, crs,
    warnings}``.

    ``track``: an object with ``nav`` (ping seq -> NavState, e.g. :class:`services.stackrun.BusWatch`)
    whose positions are drawn; ``triggers``: InspectionTrigger messages, the newest revision of each
    drawn. An empty map writes nothing and says so (``points`` 0).
    """
    from ..common.geodesy import GeoOrigin
    from .export import (
        ExportError,
        collect_map_export,
        export_geotiff,
        export_grid_csv,
        export_las,
        export_ply,
        render_height_map_png,
    )

    out = Path(out_dir)
    geo = GeoOrigin(origin["lat_deg"], origin["lon_deg"]) if origin else None
    result: dict[str, Any] = {
        "points": 0,
        "cells": 0,
        "files": [],
        "heightmap_png": None,
        "crs": None,
        "warnings": [],
    }
    with MapStore(db_path) as store:
        try:
            inp = collect_map_export(store, dives=dive, cell_size_m=cell_size_m)
        except ExportError:  # an empty map: nothing to write, and the caller says why
            return result
    result["points"] = int(len(inp.heights))
    result["cells"] = int(inp.grid.summary()["cells"])
    out.mkdir(parents=True, exist_ok=True)
    export_ply(out / "map.ply", inp.points_ned, inp.heights, ping_seq=inp.ping_seq)
    las = export_las(
        out / "map.las",
        inp.points_ned,
        inp.heights,
        ping_seq=inp.ping_seq,
        stamps_ns=inp.stamps_ns,
        origin=geo,
        sigmas=inp.height_sigmas,
    )
    result["warnings"] += list(las.warnings)
    result["crs"] = None if las.crs is None else str(las.crs.name)
    result["files"] += ["map.ply", "map.las"]
    values, extent, cell = inp.image
    export_grid_csv(out / "grid.csv", values, extent, cell)
    export_grid_csv(
        out / "grid_sigma.csv", inp.top_sigma, extent, cell, values_meaning="1-sigma of the top (m)"
    )
    result["files"] += ["grid.csv", "grid_sigma.csv"]
    if geo is not None:
        export_geotiff(
            out / "map.tif",
            values,
            extent,
            cell,
            geo,
            counts=inp.counts,
            sigma=inp.sigma,
            top_sigma=inp.top_sigma,
        )
        result["files"].append("map.tif")
    else:
        result["warnings"].append("no geodetic origin: no map.tif (a GeoTIFF needs a CRS)")
    track_ne = None
    if track is not None and getattr(track, "nav", None):
        with track.lock:
            states = [m for _, m in sorted(track.nav.items()) if m.valid]
        track_ne = np.array([m.position_ned_m[:2] for m in states]) if states else None
    markers = trigger_markers(triggers or [])
    render_height_map_png(
        out / "heightmap.png",
        values,
        extent,
        cell,
        track_ne=track_ne,
        markers=markers or None,
        title=title or f"{Path(db_path).name}: height above the seafloor",
        origin=geo,
    )
    result["files"].append("heightmap.png")
    result["heightmap_png"] = "heightmap.png"
    return result
