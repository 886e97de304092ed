"""Optional compiled twin (numba) of steps 3-8 of :func:`highlight.extract_scanline`, one beam at a time.

Imported by ``highlight`` only when switched on (``highlight.use_compiled_kernel(True)``, the mapper's
``compiled_kernel`` setting or ``FLSIGHT_MAPPER_KERNEL=numba``) and numba is installed (the ``fast``
extra); the vectorised numpy core stays the default, the tested fallback and the definition of the
result. This loop gives **the same bits** as that core, so every operation is the
core's, in its order and its dtype:

- row numbers, counts and ranges in float64 (image values widened by ``np.float64``: numba's ``float()``
  keeps a float32 a float32) in the core's operation order (no fused multiply-add: numba
  compiles without fast-math);
- eq. 9 in the image's own dtype, the strongest edge the first maximum (``argmax``);
- comparisons of image values with a level (``x < dark_level``) in the image's dtype, the level rounded
  to it, as numpy 2 compares a float32 array with a Python float (NEP 50);
- sums of squares as ``np.add.reduce`` sums a row: numpy's pairwise summation (:func:`_pairwise_sum`);
- order statistics (the percentiles of step 4) by quickselect: the k-th value does not depend on how it
  is found.

Cases the core leaves to numpy's own conventions (a NaN in eq. 9 or in the candidate bounds, an infinite
bound) are not decided here: :func:`scanline` returns ``FALLBACK`` and the caller runs the numpy core.
tests/unit/test_highlight_kernel.py compares the two, field by field and bit for bit, on simulated and
random frames. Nothing here imports the transport.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

OK, NO_USABLE_S2, DARK_S2, FALLBACK = 0, 1, 2, 3


@njit(cache=True, nogil=True, inline="always")
def _minimum(a, b):
    """``np.minimum`` of two floats (NaN propagates; ``a`` on ties)."""
    return a if (a <= b or a != a) else b


@njit(cache=True, nogil=True, inline="always")
def _maximum(a, b):
    """``np.maximum`` of two floats (NaN propagates; ``a`` on ties)."""
    return a if (a >= b or a != a) else b


@njit(cache=True, nogil=True)
def _pairwise_sum(v, n):
    """``np.add.reduce`` of ``v[:n]`` (float64, n <= 128) in numpy's pairwise order: below 8 terms one
    running sum, else 8 running sums over whole blocks of 8, combined as a tree, then the rest."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += v[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
    i = 8
    while i < n - (n % 8):
        r0 += v[i]
        r1 += v[i + 1]
        r2 += v[i + 2]
        r3 += v[i + 3]
        r4 += v[i + 4]
        r5 += v[i + 5]
        r6 += v[i + 6]
        r7 += v[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += v[i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _kth(values, n, k):
    """The ``k``-th smallest of ``values[:n]`` (``np.partition``'s value; no NaN), by quickselect in
    place (the caller's scratch array): about four times faster than numba's ``np.partition`` here."""
    lo, hi = 0, n - 1
    while lo < hi:
        pivot = values[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while values[i] < pivot:
                i += 1
            while values[j] > pivot:
                j -= 1
            if i <= j:
                values[i], values[j] = values[j], values[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return values[k]
    return values[k]


@njit(cache=True, nogil=True)
def scanline(image, r_e, nf, ints, reals, h_s, cand_scale, seafloor_points):
    """Steps 3-8 of the core for one frame.

    ``image`` (M, N) float32 or float64, C-contiguous. ``r_e`` (2, N) ``[r_emin, r_emax]`` (m).
    ``ints`` = ``[K samples per beam, min_s2_rows, L, plateau_rows, front_search_rows]``;
    ``reals`` = ``[1/ε_r, r_min/ε_r + 0.5, ε_r, r_min, min_height, noise q, √(-ln(1-q)), noise_factor,
    dark_noise_factor, threshold percentile/100, threshold_scale, dark_fraction, 0.5/plateau_rows]``;
    ``h_s`` the sonar's altitude (m), ``cand_scale`` ``(1 - min_height/h_s)·(1/ε_r)`` (rows per m of the
    candidates' end on the steepest ray).

    Returns ``(status, threshold, n_points, beams, values, on_seafloor)``: ``values`` (3, N) rows, ranges
    and heights of the first ``n_points`` points, ``beams`` and ``on_seafloor`` likewise (``OK``); else
    ``NO_USABLE_S2`` / ``DARK_S2`` (the core's two ``no_seafloor_highlight`` cases) or ``FALLBACK``.
    """
    M, N = image.shape
    K, min_s2, L, Lp, G = ints[0], ints[1], ints[2], ints[3], ints[4]
    inv_eps, shift, eps_r, r_min, min_h = reals[0], reals[1], reals[2], reals[3], reals[4]
    q_noise, q_denom, noise_factor, dark_noise_factor = reals[5], reals[6], reals[7], reals[8]
    pct, thr_scale, dark_fraction, half_scale = reals[9], reals[10], reals[11], reals[12]
    beams = np.empty(N, np.int64)
    values = np.empty((3, N))
    on_seafloor = np.empty(N, np.bool_)
    cast = np.empty(1, image.dtype)  # rounds a level to the image's dtype, as numpy 2 compares

    # 3. S1 / S2 per column and 4. the even samples of S2 and of the water column
    row_emin = np.empty(N)
    s2_first = np.empty(N)
    sample = np.empty(N * K, image.dtype)
    water = np.empty(N * K, image.dtype)
    n_s, n_w = 0, 0
    M1 = float(M + 1)
    for j in range(N):
        re0 = _minimum(r_e[0, j] * inv_eps - shift, M1)
        re1 = _minimum(r_e[1, j] * inv_eps - shift, M1)
        row_emin[j] = re0
        s2f = _maximum(np.ceil(re0), float(nf))
        s2_first[j] = s2f
        count = _minimum(np.floor(re1) + 1.0, float(M)) - s2f
        if count >= min_s2:
            c, f = int(count), int(s2f)
            for k in range(K):
                sample[n_s] = image[f + (k * c) // K, j]
                n_s += 1
        count = _minimum(s2f, float(M)) - nf
        if count >= 1.0:
            c = int(count)
            for k in range(K):
                water[n_w] = image[nf + (k * c) // K, j]
                n_w += 1
    if n_s == 0:
        return NO_USABLE_S2, 0.0, 0, beams, values, on_seafloor
    noise_rms = 0.0
    if n_w:
        k = int(np.rint(q_noise * (n_w - 1)))
        noise_rms = np.float64(_kth(water, n_w, k)) / q_denom
    floor = noise_factor * noise_rms
    noise_dark = dark_noise_factor * noise_rms
    if noise_dark > 0.0:
        cast[0] = noise_dark
        level = cast[0]
        n_lit = 0
        for i in range(n_s):
            if sample[i] >= level:
                sample[n_lit] = sample[i]
                n_lit += 1
        if n_lit == 0:
            sample[0] = floor
            n_lit = 1
        n_s = n_lit
    k = int(np.rint(pct * (n_s - 1)))
    threshold = np.float64(_kth(sample, n_s, k)) * thr_scale
    if floor > threshold:
        threshold = floor
    dark_level = dark_fraction * threshold
    if noise_dark > dark_level:
        dark_level = noise_dark
    if not threshold > 0.0:
        return DARK_S2, threshold, 0, beams, values, on_seafloor
    cast[0] = dark_level
    dark = cast[0]
    bright = Lp * threshold * threshold

    # 5. strongest rising edge among the candidate rows of S1 (eq. 9)
    echo = np.zeros(N, np.bool_)
    cand_end = np.empty(N)
    end_max = -np.inf
    for j in range(N):
        ce = np.floor(r_e[0, j] * cand_scale - shift) + 1.0
        ce = _minimum(_minimum(ce, s2_first[j]), float(M - L))
        if s2_first[j] > M:
            ce = -1.0
        if not math.isfinite(ce):  # NaN, or -inf (the core's int() of it raises): numpy decides
            return FALLBACK, threshold, 0, beams, values, on_seafloor
        cand_end[j] = ce
        if ce > end_max:
            end_max = ce
    r0 = nf + L
    r1 = int(end_max)
    w = np.empty(Lp + 2)
    if r1 > r0:
        # eq. 9 over the rows r0 … r1-1 (as the core: whole rows, in the image's dtype), then every beam's
        # first maximum over its candidate rows, row by row (the rows are contiguous)
        T = image[r0 + 1 : r1 + 1] - image[r0 - 1 : r1 - 1]
        for k in range(2, L + 1):
            T += image[r0 + k : r1 + k] - image[r0 - k : r1 - k]
        best = np.full(N, -np.inf, image.dtype)
        best_row = np.full(N, r0, np.int64)
        nan = False
        for i in range(r1 - r0):
            r = r0 + i
            for j in range(N):
                t = T[i, j]
                if r < cand_end[j]:  # a candidate row of this beam
                    nan |= t != t
                    if t > best[j]:
                        best[j] = t
                        best_row[j] = r
        if nan:  # numpy's argmax takes the first NaN as the maximum
            return FALLBACK, threshold, 0, beams, values, on_seafloor
        clamp_last = r0 - G < nf
        for j in range(N):
            if not best[j] > 0:
                continue
            i_star = best_row[j]
            # ... accepted when the highlight behind it is as bright as S2's
            for k in range(Lp):
                x = np.float64(image[min(i_star + 1 + k, M - 1), j])
                w[k] = x * x
            if not _pairwise_sum(w, Lp) >= bright:
                continue
            # 6. front end: the last dark row back from i* (row i*-G counts as dark)
            back = G
            for b in range(G):
                if image[min(max(i_star - b, 0), M - 1), j] < dark:
                    back = b
                    break
            last = i_star - back
            if clamp_last and last < nf - 1:
                last = nf - 1
            for k in range(Lp + 2):
                x = np.float64(image[min(max(last + k, 0), M - 1), j])
                w[k] = x * x
            half = _pairwise_sum(w[2:], Lp) * half_scale
            m, frac = 0, 1.0
            for k in range(Lp + 1):
                if w[k] < half and w[k + 1] >= half:
                    m = k
                    frac = (half - w[k]) / (w[k + 1] - w[k])
                    break
            row = _maximum(frac + m, 0.5) + last
            # 7. range and height (eq. 10-11 generalised)
            rng = (row + 0.5) * eps_r + r_min
            height = (1.0 - rng / r_e[0, j]) * h_s
            if height >= min_h:
                echo[j] = True
                values[0, j], values[1, j], values[2, j] = row, rng, height

    # 8. the points: every echo, and the seafloor point of every other beam with r_emin in the window
    n = 0
    for j in range(N):
        if echo[j]:
            values[0, n], values[1, n], values[2, n] = values[0, j], values[1, j], values[2, j]
        elif seafloor_points and row_emin[j] >= nf and row_emin[j] <= M - 1:
            values[0, n], values[1, n], values[2, n] = row_emin[j], r_e[0, j], 0.0
        else:
            continue
        beams[n] = j
        on_seafloor[n] = not echo[j]
        n += 1
    return OK, threshold, n, beams, values, on_seafloor
