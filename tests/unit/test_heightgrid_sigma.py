"""The σ of a cell's top (issue 15 item 7): the σ of the point that is the top, against a brute force.

The oracle, written out per cell: each scan line's estimate is its highest point in the cell (the first
of equal ones), with that point's σ; the top is the highest estimate that ``min_support`` lines confirm
(3x3 neighbourhood, within ``[h - tolerance, h + upper]``); its σ is that estimate's (of two lines'
equal estimates, the one added first).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.common.heightgrid import HeightGrid, MapInputError


def brute_force(points, heights, sigmas, pings, cell, tol, upper, min_support):
    i = np.floor(points[:, 0] / cell).astype(int)
    j = np.floor(points[:, 1] / cell).astype(int)
    est: dict[tuple[int, int], dict[int, tuple[float, float]]] = {}
    for k in np.argsort(pings, kind="stable"):  # in the order the lines are added
        per = est.setdefault((i[k], j[k]), {})
        old = per.get(pings[k])
        if old is None or heights[k] > old[0]:
            per[pings[k]] = (heights[k], sigmas[k])
    out = {}
    for (ci, cj), per in est.items():
        top = (np.nan, np.nan)
        for h, s in sorted(per.values(), key=lambda v: -v[0]):
            lines = set()
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    for p, (hh, _) in est.get((ci + di, cj + dj), {}).items():
                        if h - tol <= hh <= h + upper:
                            lines.add(p)
            if len(lines) >= min_support:
                top = (h, s)
                break
        out[(ci, cj)] = top
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_top_sigma_is_the_sigma_of_the_confirmed_estimate(seed):
    rng = np.random.default_rng(seed)
    n = 600
    points = np.column_stack([rng.uniform(0, 0.6, n), rng.uniform(0, 0.6, n), np.full(n, 10.0)])
    heights = np.round(rng.uniform(0, 0.3, n), 2)  # ties on purpose: the first point's σ goes with them
    sigmas = rng.uniform(0.005, 0.05, n)
    pings = rng.integers(0, 40, n)
    grid = HeightGrid(0.1, min_support=3, tolerance_m=0.03, upper_tolerance_m=0.03, keep=40)
    for p in np.unique(pings):  # one line at a time, as the mapper adds them
        sel = pings == p
        grid.add(points[sel], heights[sel], int(p), sigmas[sel])
    want = brute_force(points, heights, sigmas, pings, 0.1, 0.03, 0.03, 3)
    cells = grid.cells()
    assert len(cells) == len(want)
    confirmed = 0
    for ci, cj, top, sig in zip(cells.i, cells.j, cells.top_height, cells.top_sigma, strict=True):
        h, s = want[(int(ci), int(cj))]
        if np.isnan(h):
            assert np.isnan(top) and np.isnan(sig)
        else:
            confirmed += 1
            assert (top, sig) == (h, s)
    assert confirmed > 10


def test_sigma_unknown_stays_nan_and_a_bad_sigma_is_refused():
    grid = HeightGrid(0.1, min_support=1)
    grid.add(np.array([[0.05, 0.05, 1.0]]), np.array([0.2]), 1)
    assert np.isnan(grid.cells().top_sigma[0]) and grid.cells().top_height[0] == 0.2
    grid.add(np.array([[0.05, 0.05, 1.0]]), np.array([0.3]), 2, np.array([0.02]))
    assert grid.cells().top_sigma[0] == 0.02
    assert np.nanmax(grid.grid(field="top_sigma").values) == 0.02
    with pytest.raises(MapInputError, match="sigmas_m must be >= 0"):
        grid.add(np.array([[0.05, 0.05, 1.0]]), np.array([0.3]), 3, np.array([-0.1]))
    with pytest.raises(MapInputError, match=r"sigmas_m must be \(1,\)"):
        grid.add(np.array([[0.05, 0.05, 1.0]]), np.array([0.3]), 3, np.array([0.1, 0.2]))
