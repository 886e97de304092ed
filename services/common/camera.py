"""The downward-looking camera of the optical inspection (paper 001, II-A; issue 19).

A pinhole camera pointing straight down, its image's long side across the vehicle: at a height ``h``
above what it looks at, it images the rectangle ``h·tan(fov_along/2)`` ahead and behind and
``h·tan(fov_across/2)`` to either side, turned with the vehicle's heading. Roll and pitch of a few degrees
shift it by ``h·tan(angle)``, a few cm at inspection heights, and are left out. Light does not carry
beyond ``visibility_m`` in turbid water: a point farther than that (slant range) is not imaged, nor is
anything from closer than ``min_range_m`` (out of focus, or the vehicle would be on it).

The trigger service estimates an inspection's coverage from its navigation with this model; the demo
scores the true coverage of each object with the same one over the true trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CameraModel", "footprint_points"]


@dataclass(frozen=True)
class CameraModel:
    """Fields of view (deg) along and across the vehicle, visibility (m) and the closest focus (m)."""

    fov_along_deg: float = 45.0
    fov_across_deg: float = 60.0
    visibility_m: float = 2.5
    min_range_m: float = 0.3

    def __post_init__(self) -> None:
        for name in ("fov_along_deg", "fov_across_deg"):
            v = getattr(self, name)
            if not 0.0 < v < 170.0:
                raise ValueError(f"camera {name} = {v}: expected a field of view in (0, 170) deg")
        if not self.visibility_m > self.min_range_m >= 0.0:
            raise ValueError(
                f"camera visibility_m {self.visibility_m} must exceed min_range_m {self.min_range_m} ≥ 0"
            )

    def half_extent_m(self, height_m: float) -> tuple[float, float]:
        """Half the imaged rectangle (along, across; m) at ``height_m`` above the scene."""
        h = max(float(height_m), 0.0)
        return h * math.tan(math.radians(self.fov_along_deg) / 2), h * math.tan(
            math.radians(self.fov_across_deg) / 2
        )

    def swath_m(self, height_m: float) -> float:
        """Width imaged across the track at ``height_m`` (m), 0 beyond the visibility."""
        if not self.min_range_m <= height_m <= self.visibility_m:
            return 0.0
        return 2.0 * self.half_extent_m(height_m)[1]

    def imaged(
        self, points_ne: np.ndarray, position_ne: np.ndarray, yaw_rad: np.ndarray, height_m: np.ndarray
    ) -> np.ndarray:
        """Which of ``points_ne`` ``(m, 2)`` any of the ``n`` frames images: frames at ``position_ne``
        ``(n, 2)`` with headings ``yaw_rad`` ``(n,)``, each at ``height_m`` ``(n,)`` above the points (the
        points' own height already taken off). Returns a bool mask ``(m,)``."""
        pts = np.asarray(points_ne, float).reshape(-1, 2)
        pos = np.asarray(position_ne, float).reshape(-1, 2)
        yaw = np.broadcast_to(np.asarray(yaw_rad, float), (len(pos),))
        h = np.broadcast_to(np.asarray(height_m, float), (len(pos),))
        seen = np.zeros(len(pts), bool)
        ta, tc = (
            math.tan(math.radians(self.fov_along_deg) / 2),
            math.tan(math.radians(self.fov_across_deg) / 2),
        )
        for k in np.flatnonzero((h >= self.min_range_m) & (h <= self.visibility_m)):
            d = pts - pos[k]
            c, s = math.cos(yaw[k]), math.sin(yaw[k])
            along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
            slant2 = along**2 + across**2 + h[k] ** 2
            seen |= (
                (np.abs(along) <= h[k] * ta)
                & (np.abs(across) <= h[k] * tc)
                & (slant2 <= self.visibility_m**2)
            )
        return seen


def footprint_points(bbox_ne: np.ndarray, step_m: float = 0.05) -> np.ndarray:
    """Cell centres ``(m, 2)`` of a [n_min, n_max, e_min, e_max] box at ``step_m`` (at least one)."""
    n0, n1, e0, e1 = (float(x) for x in bbox_ne)
    nn = np.arange(n0 + step_m / 2, max(n1, n0 + step_m), step_m)
    ee = np.arange(e0 + step_m / 2, max(e1, e0 + step_m), step_m)
    g = np.stack(np.meshgrid(nn, ee, indexing="ij"), -1).reshape(-1, 2)
    return g if len(g) else np.array([[0.5 * (n0 + n1), 0.5 * (e0 + e1)]])
