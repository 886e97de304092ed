"""Association of predicted tracks with detections: Mahalanobis gate, then one global assignment.

Gate ``yᵀS⁻¹y ≤ γ`` (χ² with 2 degrees of freedom, :func:`chi2_gate_2dof`), ``y = z - ẑ``,
``S = HPHᵀ + R``; then the assignment of least total cost over all tracks and detections at once
(:class:`GlobalNearestNeighbour`, not greedy), "not assigned" allowed at the gate's cost, solved by
scipy's ``linear_sum_assignment`` (:func:`solve_assignment`).

``scipy.optimize`` is imported at the service's start, not with this module (:mod:`services.common.deferred`):
about 0.4 s of CPU (2-core development VM) that the launcher's check of the tracker's settings need not pay.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..common.deferred import import_at_start
from .track_types import TrackingInputError

import_at_start("scipy.optimize")

__all__ = ["Association", "GlobalNearestNeighbour", "chi2_gate_2dof", "mahalanobis_d2", "solve_assignment"]


def chi2_gate_2dof(probability: float) -> float:
    """The χ² quantile with 2 degrees of freedom: ``-2 ln(1 - p)`` (exact; e.g. 0.99 → 9.21)."""
    p = float(probability)
    if not 0.0 < p < 1.0:
        raise TrackingInputError(f"gate probability must be in (0, 1), got {probability}")
    return -2.0 * math.log1p(-p)


def _linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's ``linear_sum_assignment`` (``scipy.optimize`` is loaded at the service's start)."""
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment(cost)


def solve_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment of rows to columns of a finite ``(n, m)`` cost matrix.

    Every row is assigned if ``n <= m`` (every column otherwise), each column at most once, with the
    least total cost. Returns ``(rows, cols)``, index arrays sorted by row: scipy's
    ``linear_sum_assignment``, which refuses nothing finite; a non-finite cost is refused here (give a
    forbidden pair a large finite cost and reject it after solving).
    """
    C = np.asarray(cost, float)
    if C.ndim != 2:
        raise TrackingInputError(f"cost matrix must be 2-D, got shape {C.shape}")
    if C.size and not np.all(np.isfinite(C)):
        raise TrackingInputError("cost matrix holds a non-finite value; use a large finite cost instead")
    if C.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    return _linear_sum_assignment(C)


class Association(NamedTuple):
    """Result of one association: ``pairs`` ``(track_index, measurement_index)``; ``d2``: the
    ``(n_tracks, n_measurements)`` squared Mahalanobis distances; unassigned indices on both sides (a
    NamedTuple, built once a ping: cheaper than a frozen dataclass)."""

    pairs: tuple[tuple[int, int], ...]
    d2: np.ndarray
    unassigned_tracks: tuple[int, ...]
    unassigned_measurements: tuple[int, ...]


def mahalanobis_d2(z_pred: np.ndarray, S_pred: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``d²_ij = y_ijᵀ (S_i + R_j)⁻¹ y_ij``, ``y_ij = z_j - ẑ_i``: ``(n, 2)``, ``(n, 2, 2)``, ``(m, 2)``,
    ``(m, 2, 2)`` → ``(n, m)`` (closed-form 2x2 inverse; ``inf`` or NaN where ``S_i + R_j`` is singular)."""
    y = z[None, :, :] - z_pred[:, None, :]
    S = S_pred[:, None, :, :] + R[None, :, :, :]
    a, b, c = S[..., 0, 0], 0.5 * (S[..., 0, 1] + S[..., 1, 0]), S[..., 1, 1]
    det = a * c - b * b
    y0, y1 = y[..., 0], y[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (c * y0 * y0 - 2.0 * b * y0 * y1 + a * y1 * y1) / det  # yᵀ S⁻¹ y, S⁻¹ = [[c, -b], [-b, a]]/det


class GlobalNearestNeighbour:
    """Gated global nearest neighbour: the assignment of least total ``d²`` (not greedy).

    ``gate_chi2``: pairs with ``d² > gate_chi2`` are never made (:func:`chi2_gate_2dof` gives it from a
    probability). Leaving a track or a detection unassigned costs ``gate_chi2`` each, so a pair is only
    made where it beats leaving both free. Total cost ``Σ_pairs d² + γ·(unassigned tracks + unassigned
    detections)`` equals ``Σ_pairs (d² - 2γ) + const``, so the rectangular matrix ``[D² | 2γ·I]`` (one
    "unassigned" column per track, detections left over for free) has the same optimum as the square
    ``[[D², γI], [γI, 0]]``. Gated-out pairs get a finite cost worse than any "unassigned" (an optimum
    never takes one) and are rejected after solving. Only the tracks and detections with at least one
    gated pair enter the solver; the others are unassigned.
    """

    def __init__(self, gate_chi2: float = 9.21) -> None:
        if not (math.isfinite(gate_chi2) and gate_chi2 > 0):
            raise TrackingInputError(f"gate_chi2 must be a positive number, got {gate_chi2}")
        self.gate_chi2 = float(gate_chi2)

    def associate(self, z_pred, S_pred, z, R) -> Association:
        """Associate predicted measurements ``ẑ (n, 2)`` with covariances ``HPHᵀ (n, 2, 2)`` to
        measurements ``z (m, 2)`` with ``R (m, 2, 2)``."""
        n, m = len(z_pred), len(z)
        if n == 0 or m == 0:
            return Association((), np.zeros((n, m)), tuple(range(n)), tuple(range(m)))
        d2 = mahalanobis_d2(
            np.asarray(z_pred, float), np.asarray(S_pred, float), np.asarray(z, float), np.asarray(R, float)
        )
        ok = np.isfinite(d2) & (d2 <= self.gate_chi2)
        pairs = self._assign(d2, ok)
        taken_t, taken_m = {i for i, _ in pairs}, {j for _, j in pairs}
        return Association(
            tuple(pairs),
            d2,
            tuple(i for i in range(n) if i not in taken_t),
            tuple(j for j in range(m) if j not in taken_m),
        )

    def _assign(self, d2: np.ndarray, ok: np.ndarray) -> list[tuple[int, int]]:
        """The optimal pairs ``(track, measurement)``, sorted by track, on the gated sub-matrix."""
        tracks, meas = np.flatnonzero(ok.any(axis=1)), np.flatnonzero(ok.any(axis=0))
        if tracks.size == 0:
            return []
        gate = self.gate_chi2
        big = 4.0 * gate + 1.0  # worse than any "unassigned" (2γ): never chosen
        n, m = len(tracks), len(meas)
        sub_ok = ok[np.ix_(tracks, meas)]
        C = np.full((n, m + n), big)
        C[:, :m] = np.where(sub_ok, d2[np.ix_(tracks, meas)], big)
        C[np.arange(n), m + np.arange(n)] = 2.0 * gate  # track i unassigned
        rows, cols = _linear_sum_assignment(C)  # finite by construction: solve_assignment's checks not needed
        made = cols < m
        rows, cols = rows[made], cols[made]
        made = sub_ok[rows, cols]
        return list(zip(tracks[rows[made]].tolist(), meas[cols[made]].tolist(), strict=True))
