"""A mapper database's products in one folder: what ``flsight process`` and ``flsight map export`` write.

``grid.csv`` (the numeric grid), ``map.las`` and ``map.ply`` (the points), ``heightmap.png`` (the grid
coloured by height, with the vehicle's track and the triggers), each through
:mod:`services.seafloor_mapper.export`. With the map frame's geodetic ``origin`` the products are placed
on the Earth (see :mod:`services.common.geodesy`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .store import MapStore

__all__ = ["export_map"]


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
    """Write the map of ``db_path`` into ``out_dir``; returns ``{points, cells, files, heightmap_png}``.

    ``track``: an object with ``nav`` (ping seq -> NavState, e.g. :class:`services.stackrun.BusWatch`)
    whose positions are drawn; ``triggers``: InspectionTrigger messages, the newest revision of each
    drawn. An empty map writes nothing and says so (``points`` 0).
    """
    from .export import export_grid_csv, export_las, export_ply, render_height_map_png

    out = Path(out_dir)
    with MapStore(db_path) as store:
        points, heights, ping_seq, _ = store.points(dive)
        grid = store.load_grid(cell_size_m, dives=dive)
    result: dict[str, Any] = {"points": int(len(heights)), "cells": 0, "files": [], "heightmap_png": None}
    if not len(heights):
        return result
    out.mkdir(parents=True, exist_ok=True)
    export_ply(out / "map.ply", points, heights, ping_seq=ping_seq)
    export_las(out / "map.las", points, heights, ping_seq=ping_seq)
    result["files"] += ["map.ply", "map.las"]
    result["cells"] = int(grid.summary()["cells"])
    if result["cells"]:
        values, extent, cell = grid.grid()
        export_grid_csv(out / "grid.csv", values, extent, cell)
        track_ne = None
        if track is not None and getattr(track, "nav", None):
            with track.lock:
                states = [m for _, m in sorted(track.nav.items()) if m.valid]
            track_ne = np.array([m.position_ned_m[:2] for m in states]) if states else None
        latest = {t.trigger_id: t for t in sorted(triggers or [], key=lambda t: t.revision)}
        markers = [
            (float(t.position_ned_m[0]), float(t.position_ned_m[1]), f"trigger {t.trigger_id}")
            for t in latest.values()
        ]
        render_height_map_png(
            out / "heightmap.png",
            values,
            extent,
            cell,
            track_ne=track_ne,
            markers=markers or None,
            title=title or f"{Path(db_path).name}: height above the seafloor",
        )
        result["files"] += ["grid.csv", "heightmap.png"]
        result["heightmap_png"] = "heightmap.png"
    return result
