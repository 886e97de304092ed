"""Paper 001's error model (section V-B, eq. 21-28, Table I) and the ``flsight plan`` core.

"At this altitude and tilt, what can I detect and how well?" Everything here is the paper's
*centre-beam, level-vehicle* geometry: the steepest ray of the vertical beam leaves at the grazing angle
``T = t + s/2`` (tilt ``t`` down positive, vertical beam width ``s``) and meets a flat seafloor ``h``
below the sonar at ``r_emin = h / sin T`` (eq. 5, via ``geometry.effective_region_centre_beam``).
An object whose highlight front is at range ``R < r_emin`` on that ray stands ``H = h - R sin T``
(eq. 11) above the seafloor.

Errors: with measured altitude ``h' = h + Δh`` and grazing angle ``T' = T + ΔT`` (``ΔT = Δt`` for a
calibrated ``s``), the mapper puts the boundary at ``r'_emin = h'/sin T'``; the object's extension is
found in ``S1`` only while ``r'_emin > R`` (section V-B, Fig. 21). Linearised that is eq. 23-24; the
height it reports is ``H' = h' - R sin T'`` (eq. 25), ``ΔH ≈ Δh - R cos T·ΔT`` (eq. 28).

The runtime geometry of the mapper (any beam, any roll and pitch) is ``geometry.effective_region``;
this module is the planning and reproduction model, and :func:`detection_possible` is the run-time
check the mapper makes with its navigation uncertainty. No transport is imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.errors import FlsightError
from services.common.geometry import effective_region_centre_beam, row_of_range

__all__ = [
    "PlanningError",
    "grazing_angle",
    "object_height",
    "object_range",
    "effective_region_shift",
    "detectability_margin",
    "height_error_linear",
    "height_error_exact",
    "minimum_detectable_height",
    "detection_possible",
    "plan",
    "format_plan_table",
    "FootprintCell",
    "footprint_cell_size",
    "CELL_QUANTUM_M",
]


class PlanningError(FlsightError, ValueError):
    """The planning inputs describe no usable geometry (the message names the input and the fix)."""


# --------------------------------------------------------------------------------------------
# The paper's formulas, one function each (angles in rad, lengths in m)
# --------------------------------------------------------------------------------------------


def grazing_angle(tilt_rad: float, vertical_width_rad: float) -> float:
    """``T = t + s/2`` (rad): depression of the steepest ray of the beam (paper 001 V-B)."""
    return tilt_rad + 0.5 * vertical_width_rad


def object_height(altitude_m: float, object_range_m: float, T_rad: float) -> float:
    """Paper 001 eq. 11: ``H = h - R sin T`` (m above the seafloor) of a highlight front at range ``R``."""
    return altitude_m - object_range_m * math.sin(T_rad)


def object_range(altitude_m: float, object_height_m: float, T_rad: float) -> float:
    """Eq. 11 solved for ``R``: slant range (m) of the top of an object ``H`` m high, on the steepest ray."""
    return (altitude_m - object_height_m) / math.sin(T_rad)


def effective_region_shift(altitude_m: float, T_rad: float, d_h_m: float, d_T_rad: float) -> float:
    """Paper 001 eq. 23: ``Δr_emin ≈ Δh / sin T - h cos T / sin² T · ΔT`` (m)."""
    s = math.sin(T_rad)
    return d_h_m / s - altitude_m * math.cos(T_rad) / (s * s) * d_T_rad


def detectability_margin(
    altitude_m: float, T_rad: float, object_range_m: float, d_h_m: float, d_T_rad: float
) -> float:
    """Paper 001 eq. 24, left side minus right side (m): detectable where it is positive.

    ``Δh/sin T - h cos T/sin² T·ΔT - (R - r_emin)``: how far inside ``S1`` the erroneous boundary
    ``r'_emin`` still leaves the highlight front at ``R``, to first order in the errors.
    """
    r_emin = altitude_m / math.sin(T_rad)  # eq. 5
    return effective_region_shift(altitude_m, T_rad, d_h_m, d_T_rad) - (object_range_m - r_emin)


def height_error_linear(object_range_m: float, T_rad: float, d_h_m: float, d_T_rad: float) -> float:
    """Paper 001 eq. 28: ``ΔH ≈ Δh - R cos T·ΔT`` (m)."""
    return d_h_m - object_range_m * math.cos(T_rad) * d_T_rad


def height_error_exact(object_range_m: float, T_rad: float, d_h_m: float, d_T_rad: float) -> float:
    """``H' - H`` from eq. 25 and eq. 11: ``Δh - R (sin(T + ΔT) - sin T)`` (m)."""
    return d_h_m - object_range_m * (math.sin(T_rad + d_T_rad) - math.sin(T_rad))


def minimum_detectable_height(
    altitude_m: float, T_rad: float, altitude_sigma_m: float, tilt_sigma_rad: float, n_sigma: float = 2.0
) -> float:
    """Smallest object height (m) that stays detectable when the errors reach ``n_sigma`` standard deviations.

    With ``R - r_emin = -H / sin T`` (eq. 11 into eq. 5), eq. 24 reads ``Δh - h cot T·ΔT > -H``; for
    independent zero-mean errors the left side has standard deviation ``sqrt(σ_h² + (h cot T·σ_T)²)``, so
    ``H_min = n_sigma·sqrt(σ_h² + (h cot T·σ_T)²)``.
    """
    cot = math.cos(T_rad) / math.sin(T_rad)
    return n_sigma * math.hypot(altitude_sigma_m, altitude_m * cot * tilt_sigma_rad)


def detection_possible(
    altitude_m: float,
    tilt_rad: float,
    vertical_width_rad: float,
    altitude_sigma_m: float,
    tilt_sigma_rad: float,
    object_range_m: float | None = None,
    *,
    object_height_m: float | None = None,
    n_sigma: float = 2.0,
) -> tuple[bool, float]:
    """Run-time check of paper 001 eq. 24 against the navigation uncertainty: ``(possible, margin_m)``.

    ``altitude_m``: sonar altitude above the seafloor (m). ``tilt_rad``: sonar depression (rad, down
    positive, vehicle pitch included). ``vertical_width_rad``: beam width ``s``. ``altitude_sigma_m`` /
    ``tilt_sigma_rad``: standard deviations of the altitude and tilt (grazing angle) errors.
    The object is given by ``object_range_m`` (slant range of its highlight front on the steepest ray,
    m) or by ``object_height_m`` (its height above the seafloor, m; eq. 11 gives the range).

    The left side of eq. 24 (``a Δh + b ΔT``) has standard deviation ``sqrt(a² σ_h² + b² σ_T²)``; the
    margin is ``(r_emin - R) - n_sigma·that`` (m): detection is possible while it is positive, i.e. while
    an ``n_sigma`` error in the unfavourable direction still leaves the highlight front inside ``S1``.
    """
    _check_geometry(altitude_m, tilt_rad, vertical_width_rad)
    if (object_range_m is None) == (object_height_m is None):
        raise PlanningError("give exactly one of object_range_m and object_height_m")
    if altitude_sigma_m < 0 or tilt_sigma_rad < 0 or n_sigma < 0:
        raise PlanningError("altitude_sigma_m, tilt_sigma_rad and n_sigma must be >= 0")
    T = grazing_angle(tilt_rad, vertical_width_rad)
    R = object_range_m if object_range_m is not None else object_range(altitude_m, object_height_m, T)
    s = math.sin(T)
    a = 1.0 / s  # eq. 22, ∂r_emin/∂h
    b = -altitude_m * math.cos(T) / (s * s)  # eq. 22, ∂r_emin/∂T
    r_emin = altitude_m / s  # eq. 5
    margin = (r_emin - R) - n_sigma * math.hypot(a * altitude_sigma_m, b * tilt_sigma_rad)
    return bool(margin > 0.0), float(margin)


# --------------------------------------------------------------------------------------------
# plan: the whole answer for one configuration
# --------------------------------------------------------------------------------------------


def _check_geometry(altitude_m: float, tilt_rad: float, vertical_width_rad: float) -> None:
    if not (math.isfinite(altitude_m) and altitude_m > 0):
        raise PlanningError(f"altitude must be a positive number of metres, got {altitude_m}")
    if not (math.isfinite(vertical_width_rad) and 0 < vertical_width_rad < math.pi):
        raise PlanningError(
            f"vertical beam width must be in (0, 180) deg, got {math.degrees(vertical_width_rad)}"
        )
    T = grazing_angle(tilt_rad, vertical_width_rad)
    if not (math.isfinite(T) and 0 < T <= math.pi / 2):
        raise PlanningError(
            f"tilt + width/2 = {math.degrees(T):.3f} deg: the steepest ray must point below the horizon and "
            "not past the vertical (0 < t + s/2 <= 90 deg) for paper 001's centre-beam formulas"
        )


def plan(
    sonar_vertical_width_deg: float,
    altitude_m: float,
    tilt_deg: float,
    spread_deg: float | None = None,
    range_min_m: float | None = None,
    range_max_m: float | None = None,
    n_ranges: int | None = None,
    object_range_m: float | None = None,
    altitude_error_m: float = 0.0,
    tilt_error_deg: float = 0.0,
    *,
    object_height_m: float | None = None,
) -> dict:
    """Paper 001's centre-beam geometry and error model for one configuration, as a JSON-ready dict.

    Inputs: ``sonar_vertical_width_deg`` (the profile's ``s``, deg), ``spread_deg`` (overrides ``s``
    when given, deg), ``altitude_m`` (sonar above the seafloor, m), ``tilt_deg`` (down positive, deg),
    the window ``range_min_m``, ``range_max_m`` (m) and ``n_ranges`` (rows ``M``), the object as
    ``object_range_m`` (slant range of its highlight front, m) or ``object_height_m`` (m), and the
    errors ``altitude_error_m`` (``Δh = h' - h``, m) and ``tilt_error_deg`` (``ΔT = T' - T``, deg).

    Keys (lengths in m, angles in deg; ``inf`` where the shallowest ray never meets the seafloor):

    * ``r_emin_m``, ``r_emax_m`` (eq. 5-6); ``grazing_angle_deg`` (``T``); ``inputs``;
    * ``rows`` (window given): ``m_emin``, ``m_emax`` (eq. 7-8, unrounded, the paper's index), the same
      boundaries as 0-based fractional rows of ``geometry.row_of_range`` (``row_emin``, ``row_emax``),
      ``range_resolution_m`` (eq. 3), ``height_quantum_m`` (``ε_r sin T``, one row of extension) and
      ``max_object_height_m`` (``h - r_min sin T``: taller objects start before the window, V-B);
    * ``sensitivity``: ``d_remin_d_h`` (eq. 22, 1), ``d_remin_d_T_m_per_deg`` (eq. 22),
      ``d_H_d_T_m_per_deg`` (eq. 27, ``-R cos T``; ``R = r_emin``, a point of the bare seafloor, when no
      object is given) and ``d_H_d_h`` (eq. 27, 1);
    * with an object: ``object_range_m``, ``object_height_m`` (eq. 11); ``detectability``:
      ``margin_m`` (eq. 24 left minus right), ``detectable``, ``altitude_error_threshold_m`` (detectable
      for ``Δh`` above it at ``ΔT = 0``), ``tilt_error_threshold_deg`` (detectable for ``ΔT`` below it at
      ``Δh = 0``), and the exact ``margin_exact_m`` (``r'_emin - R``) / ``detectable_exact``;
      ``height_error_m``: ``linear`` (eq. 28) and ``exact`` (``H' - H``, eq. 25); ``reported_height_m``:
      ``H + ΔH`` for both.
    """
    s_deg = float(spread_deg) if spread_deg is not None else float(sonar_vertical_width_deg)
    s = math.radians(s_deg)
    t = math.radians(float(tilt_deg))
    h = float(altitude_m)
    _check_geometry(h, t, s)
    T = grazing_angle(t, s)
    d_h = float(altitude_error_m)
    d_T = math.radians(float(tilt_error_deg))
    per_deg = math.pi / 180.0

    r_emin, r_emax = effective_region_centre_beam(h, t, s)  # eq. 5-6
    r_emin, r_emax = float(r_emin), float(r_emax)
    sin_T, cos_T = math.sin(T), math.cos(T)
    out: dict = {
        "inputs": {
            "vertical_width_deg": s_deg,
            "altitude_m": h,
            "tilt_deg": float(tilt_deg),
            "altitude_error_m": d_h,
            "tilt_error_deg": float(tilt_error_deg),
        },
        "grazing_angle_deg": math.degrees(T),
        "r_emin_m": r_emin,
        "r_emax_m": r_emax,
    }

    window = (range_min_m, range_max_m, n_ranges)
    if all(v is not None for v in window):
        r_min, r_max, M = float(range_min_m), float(range_max_m), int(n_ranges)
        if not (0 <= r_min < r_max and M >= 1):
            raise PlanningError(
                f"window needs 0 <= range_min_m < range_max_m and n_ranges >= 1, got {window}"
            )
        eps_r = (r_max - r_min) / M  # eq. 3
        out["inputs"].update({"range_min_m": r_min, "range_max_m": r_max, "n_ranges": M})
        out["rows"] = {
            "m_emin": M * (r_emin - r_min) / (r_max - r_min),  # eq. 7
            "m_emax": M * (r_emax - r_min) / (r_max - r_min) if math.isfinite(r_emax) else math.inf,  # eq. 8
            "row_emin": float(row_of_range(r_emin, r_min, r_max, M)),
            "row_emax": float(row_of_range(r_emax, r_min, r_max, M)) if math.isfinite(r_emax) else math.inf,
            "range_resolution_m": eps_r,
            "height_quantum_m": eps_r * sin_T,  # one row of extension on the steepest ray (eq. 11)
            "max_object_height_m": h - r_min * sin_T,  # eq. 11 at R = r_min
        }
    elif any(v is not None for v in (range_min_m, range_max_m)):
        raise PlanningError("the window needs range_min_m, range_max_m and n_ranges together")

    if object_range_m is not None and object_height_m is not None:
        raise PlanningError("give object_range_m or object_height_m, not both")
    R = None
    if object_range_m is not None:
        R = float(object_range_m)
    elif object_height_m is not None:
        R = object_range(h, float(object_height_m), T)
    if R is not None and not (math.isfinite(R) and R > 0):
        raise PlanningError(f"object range must be a positive number of metres, got {R}")
    R_sens = R if R is not None else r_emin

    out["sensitivity"] = {
        "d_remin_d_h": 1.0 / sin_T,  # eq. 22
        "d_remin_d_T_m_per_deg": -h * cos_T / sin_T**2 * per_deg,  # eq. 22
        "d_H_d_h": 1.0,  # eq. 27
        "d_H_d_T_m_per_deg": -R_sens * cos_T * per_deg,  # eq. 27
        "d_H_d_T_at_range_m": R_sens,
    }

    if R is not None:
        H = object_height(h, R, T)  # eq. 11
        margin = detectability_margin(h, T, R, d_h, d_T)  # eq. 24
        r_emin_err = (h + d_h) / math.sin(T + d_T)  # r'_emin = h'/sin T' (V-B)
        dH_lin = height_error_linear(R, T, d_h, d_T)  # eq. 28
        dH_exact = height_error_exact(R, T, d_h, d_T)  # eq. 25 - eq. 11
        out["object_range_m"] = R
        out["object_height_m"] = H
        out["detectability"] = {
            "margin_m": margin,
            "detectable": bool(margin > 0.0),
            # eq. 24 at ΔT = 0: Δh > (R - r_emin)·sin T  (= -H)
            "altitude_error_threshold_m": (R - r_emin) * sin_T,
            # eq. 24 at Δh = 0: ΔT < (r_emin - R)·sin² T / (h cos T)
            "tilt_error_threshold_deg": math.degrees((r_emin - R) * sin_T**2 / (h * cos_T))
            if cos_T > 1e-12
            else math.inf,
            "margin_exact_m": r_emin_err - R,
            "detectable_exact": bool(r_emin_err > R),
        }
        if "rows" in out:
            out["detectability"]["in_window"] = bool(out["inputs"]["range_min_m"] <= R)
        out["height_error_m"] = {"linear": dH_lin, "exact": dH_exact}
        out["reported_height_m"] = {"linear": H + dH_lin, "exact": H + dH_exact}
    return out


# --------------------------------------------------------------------------------------------
# A readable table for the CLI
# --------------------------------------------------------------------------------------------


def _fmt(value, unit: str = "", digits: int = 4) -> str:
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float) and math.isinf(value):
        return "inf (never meets the seafloor)"
    return f"{value:.{digits}f}{(' ' + unit) if unit else ''}"


def format_plan_table(result: dict) -> str:
    """A plain-text table of a :func:`plan` result, grouped by what the operator asks."""
    inp = result["inputs"]
    rows: list[tuple[str, str]] = [
        ("sonar altitude h", _fmt(inp["altitude_m"], "m")),
        ("tilt t / vertical width s", f"{inp['tilt_deg']:.3f} deg / {inp['vertical_width_deg']:.3f} deg"),
        ("grazing angle T = t + s/2", _fmt(result["grazing_angle_deg"], "deg")),
        ("r_emin (eq. 5)", _fmt(result["r_emin_m"], "m")),
        ("r_emax (eq. 6)", _fmt(result["r_emax_m"], "m")),
    ]
    if "rows" in result:
        r = result["rows"]
        rows += [
            (f"window {inp['range_min_m']:.4f}-{inp['range_max_m']:.4f} m, M", str(inp["n_ranges"])),
            ("M_emin / M_emax (eq. 7-8)", f"{_fmt(r['m_emin'], digits=2)} / {_fmt(r['m_emax'], digits=2)}"),
            ("range cell eps_r (eq. 3)", _fmt(r["range_resolution_m"], "m")),
            ("height per row of extension", _fmt(r["height_quantum_m"], "m")),
            ("tallest object in the window", _fmt(r["max_object_height_m"], "m")),
        ]
    sens = result["sensitivity"]
    rows += [
        ("d r_emin / d h (eq. 22)", _fmt(sens["d_remin_d_h"])),
        ("d r_emin / d T (eq. 22)", _fmt(sens["d_remin_d_T_m_per_deg"], "m/deg")),
        (
            f"d H / d T at R = {sens['d_H_d_T_at_range_m']:.4f} m (eq. 27)",
            _fmt(sens["d_H_d_T_m_per_deg"], "m/deg"),
        ),
    ]
    if "object_height_m" in result:
        det = result["detectability"]
        err = result["height_error_m"]
        rows += [
            ("object highlight front R", _fmt(result["object_range_m"], "m")),
            ("object height H (eq. 11)", _fmt(result["object_height_m"], "m")),
            (
                "errors dh / dT",
                f"{inp['altitude_error_m']:+.4f} m / {inp['tilt_error_deg']:+.4f} deg",
            ),
            ("detectability margin (eq. 24)", _fmt(det["margin_m"], "m")),
            ("detectable (linear / exact)", f"{_fmt(det['detectable'])} / {_fmt(det['detectable_exact'])}"),
            ("detectable while dh >", _fmt(det["altitude_error_threshold_m"], "m")),
            ("detectable while dT <", _fmt(det["tilt_error_threshold_deg"], "deg")),
            ("height error (eq. 28 / exact)", f"{_fmt(err['linear'], 'm')} / {_fmt(err['exact'], 'm')}"),
            (
                "reported height H'",
                f"{_fmt(result['reported_height_m']['linear'], 'm')} / "
                f"{_fmt(result['reported_height_m']['exact'], 'm')}",
            ),
        ]
        if "in_window" in det:
            rows.append(("front inside the window", _fmt(det["in_window"])))
    width = max(len(k) for k, _ in rows)
    lines = ["flsight plan (paper 001, centre beam, level vehicle)", "-" * (width + 24)]
    lines += [f"{k.ljust(width)}  {v}" for k, v in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# The height grid's cell from the sonar's footprint (issue 15 item 3)
# --------------------------------------------------------------------------------------------

CELL_QUANTUM_M = 0.005
"""A derived cell is rounded to the nearest 5 mm: the along-track term follows the measured speed, whose
noise of a few per cent must not give two dives of one sonar cells that differ by a fraction of a mm."""


@dataclass(frozen=True)
class FootprintCell:
    """The height grid's cell size derived from one ping's geometry (:func:`footprint_cell_size`).

    ``cell_m``: the cell (m). Its terms (m): ``range_term_m`` (a range cell's horizontal extent on the
    steepest ray, ``ε_r cos T``), ``across_term_m`` (beam spacing at ``r_emin``, ``r_emin Δa``),
    ``along_term_m`` (``m d / (2R + 1)``, the smallest cell whose support window holds ``m`` scan lines
    ``d`` apart), ``minimum_m`` (the configured floor). ``r_emin_m``: range of the steepest ray's
    seafloor hit (m); ``ping_spacing_m``: ``d`` (m, NaN when unknown); ``limited_by``: the largest term's
    name (``range``, ``across``, ``along`` or ``minimum``).
    """

    cell_m: float
    range_term_m: float
    across_term_m: float
    along_term_m: float
    minimum_m: float
    r_emin_m: float
    ping_spacing_m: float
    limited_by: str

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def footprint_cell_size(
    altitude_m: float,
    grazing_rad: float,
    azimuth_spacing_rad: float,
    range_cell_m: float,
    ping_spacing_m: float | None,
    *,
    min_support: int = 3,
    support_radius_cells: int = 1,
    minimum_m: float = 0.05,
    quantum_m: float = CELL_QUANTUM_M,
) -> FootprintCell:
    """The smallest height-grid cell (m) in which ``min_support`` scan lines can confirm a top and that
    leaves no gap between beams, from the sonar's footprint on the seafloor at one ping.

    Inputs: ``altitude_m`` sonar altitude ``h`` (m); ``grazing_rad`` ``T = t + s/2`` (rad, vehicle pitch
    included); ``azimuth_spacing_rad`` ``Δa`` between adjacent beams (rad; the points of one ping are one
    per beam); ``range_cell_m`` ``ε_r`` (paper 001 eq. 3); ``ping_spacing_m`` ``d = v / f``, the
    horizontal distance the vehicle covers between two pings (m; None when unknown: the along-track
    term is then left out). ``min_support`` ``m`` and ``support_radius_cells`` ``R`` are the grid's
    (:class:`~services.common.heightgrid.HeightGrid`).

    Derivation. The mapper's points lie on the steepest ray, at most at ``r_emin = h / sin T``
    (eq. 5; an object's front is nearer). Three lengths bound the cell ``c`` from below:

    * **range cell**: an echo's range is known to ``ε_r``; on the steepest ray that is ``ε_r cos T``
      horizontally: a finer cell is resolution the sonar does not have;
    * **across-track**: adjacent beams' points are ``r Δa`` apart, at most ``r_emin Δa``: a cell at least
      that wide gets a point of every ping that crosses it (the map covers the swath, no empty stripes
      between beams);
    * **along-track**: one ping's point on a top moves on with the vehicle by ``d`` per ping (heightgrid
      module docstring), so the support window of ``(2R + 1) c`` holds ``floor((2R + 1) c / d)`` lines
      of one beam wherever it lies: ``m`` of them need ``c >= m d / (2R + 1)``.

    ``c`` is the largest of these and ``minimum_m``, rounded to the nearest ``quantum_m``, never below
    ``minimum_m``.

    Numbers. DIDSON in the wave basin (paper 001 V-A: h = 3.18 m, t = 45°, s = 14°, 96 beams over 29°,
    1.676-6.676 m in 512 rows, 0.5 m/s at 10 Hz): ``T`` = 52°, ``r_emin`` = 4.04 m, range term
    0.0098 · 0.616 = 0.006 m, across 4.04 · 0.00533 = 0.022 m, along 3 · 0.05 / 3 = 0.05 m: **0.05 m**,
    the grid paper 001's basin was mapped on. Reson 8101 on the moored-mine pass (paper 000: sonar
    9.7 m up, t = 15°, s = 15°, 40 beams over 60°, 5 cm range cells, 2 m/s at 5 Hz): ``T`` = 22.5°,
    ``r_emin`` = 25.3 m, range term 0.046 m, across 25.3 · 0.0269 = 0.68 m, along 3 · 0.4 / 3 = 0.4 m:
    **0.68 m** (0.96 m at 13.7 m on the shipwreck pass, 1.07 m at 40 m range): on a 5 cm grid each
    beam's track is a line of cells 0.4 m apart that no three scan lines ever share.

    Why the centre beam's spacing. The outer beams of a tilted fan meet the floor farther out, so their
    points lie wider apart (moored-mine: 0.78 m at +-30 deg against 0.68 m at the centre, 0.82 m with
    the vehicle's roll). A cell that wide puts a beam's track through every column of the swath
    (measured on the realistic moored-mine pass: 80 % of the swath's area confirmed, against 64 %), but
    each spurious confirmed cell is then a larger "object": false triggers 0 -> 1 there and 1 -> 5 on
    the shipwreck with today's extraction, whose beam-tail artefacts (issue 15 item 1) those cells are.
    The centre beam's spacing stays until those artefacts are gone.
    """
    for name, v in (
        ("altitude_m", altitude_m),
        ("azimuth_spacing_rad", azimuth_spacing_rad),
        ("range_cell_m", range_cell_m),
        ("minimum_m", minimum_m),
    ):
        if not (math.isfinite(v) and v > 0):
            raise PlanningError(f"footprint_cell_size: {name} must be a positive number, got {v!r}")
    if not (math.isfinite(grazing_rad) and 0 < grazing_rad <= math.pi / 2):
        raise PlanningError(
            f"footprint_cell_size: the steepest ray must point below the horizon (0 < T <= 90 deg), got "
            f"{math.degrees(grazing_rad):.3f} deg"
        )
    if ping_spacing_m is not None and not (math.isfinite(ping_spacing_m) and ping_spacing_m >= 0):
        raise PlanningError(
            f"footprint_cell_size: ping_spacing_m must be >= 0 m or None, got {ping_spacing_m!r}"
        )
    if int(min_support) < 1 or int(support_radius_cells) < 0:
        raise PlanningError("footprint_cell_size: min_support must be >= 1 and support_radius_cells >= 0")
    r_emin = altitude_m / math.sin(grazing_rad)  # eq. 5
    terms = {
        "range": range_cell_m * math.cos(grazing_rad),
        "across": r_emin * azimuth_spacing_rad,
        "along": 0.0
        if ping_spacing_m is None
        else int(min_support) * ping_spacing_m / (2 * int(support_radius_cells) + 1),
        "minimum": float(minimum_m),
    }
    limited_by = max(terms, key=terms.get)
    cell = (
        max(float(minimum_m), round(terms[limited_by] / quantum_m) * quantum_m)
        if quantum_m > 0
        else terms[limited_by]
    )
    return FootprintCell(
        cell_m=float(round(cell, 6)),
        range_term_m=terms["range"],
        across_term_m=terms["across"],
        along_term_m=terms["along"],
        minimum_m=float(minimum_m),
        r_emin_m=float(r_emin),
        ping_spacing_m=float("nan") if ping_spacing_m is None else float(ping_spacing_m),
        limited_by=limited_by,
    )
