"""Pictures of the height map: the colour scale and the drawing with axes, track and markers.

One drawing for everyone who shows the map: the mapper's PNG export (``flsight map export``), the demo's
report and the topside monitor's live map. Heights are metres above the local seafloor; positions NED.
Given the map frame's geodetic origin (:class:`~services.common.geodesy.GeoOrigin`) the drawing adds a
latitude / longitude graticule: meridians and parallels at a round spacing (seconds of arc down to
0.01", minutes, degrees) chosen from the map's extent, each traced through the origin's own conversion
(so a meridian is as straight or as curved as it really is on the map), labelled in degrees, minutes and
seconds.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.errors import FlsightError

from .geodesy import GeoOrigin
from .heightgrid import block_reduce

__all__ = [
    "MapDrawError",
    "MapMarker",
    "RenderedMap",
    "colour_limits",
    "height_colours",
    "draw_height_map",
    "encode_png",
    "graticule_step_arcsec",
    "format_dms",
]

_EMPTY_BGR = (220, 220, 220)
GRATICULE_BGR = (255, 255, 255)  # 1 px lines: white is on no viridis colour and no empty cell
# graticule spacings (seconds of arc): 1-2-5 below a second, then the round steps of a sexagesimal scale
_GRATICULE_STEPS_ARCSEC = (
    0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30,
    60, 120, 300, 600, 900, 1800, 3600, 7200, 18000, 36000,
)  # fmt: skip
_FONT = cv2.FONT_HERSHEY_SIMPLEX


class MapDrawError(FlsightError, ValueError):
    """The map cannot be drawn as asked (bad shapes or options)."""


def colour_limits(values: np.ndarray, vmin: float | None, vmax: float | None) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if vmin is None and finite.size else (0.0 if vmin is None else float(vmin))
    hi = float(finite.max()) if vmax is None and finite.size else (1.0 if vmax is None else float(vmax))
    if hi <= lo:
        hi = lo + 0.01
    return lo, hi


def height_colours(heights, vmin: float, vmax: float) -> np.ndarray:
    """Viridis colours ``(K, 3)`` uint8 **RGB** of heights (m) on the scale ``[vmin, vmax]`` (clipped).

    The same scale colours the PNG, the PLY and the LAS points.
    """
    h = np.asarray(heights, dtype=np.float64).ravel()
    u = np.clip((h - vmin) / (vmax - vmin), 0.0, 1.0)
    u8 = np.round(np.nan_to_num(u) * 255).astype(np.uint8)
    bgr = cv2.applyColorMap(u8.reshape(-1, 1), cv2.COLORMAP_VIRIDIS).reshape(-1, 3)
    return bgr[:, ::-1].copy()


@dataclass(frozen=True)
class MapMarker:
    """A labelled point drawn on the map (e.g. a trigger): ``north_m``, ``east_m`` (NED, m), ``label``."""

    north_m: float
    east_m: float
    label: str = ""


@dataclass(frozen=True)
class RenderedMap:
    """The picture :func:`render_height_map_png` wrote: ``image`` (BGR uint8), ``map_box`` and
    ``colorbar_box`` ``(x0, y0, x1, y1)`` pixels (exclusive ends), the value limits ``vmin``, ``vmax`` (m),
    and ``north_axis`` (``up`` or ``right``); :meth:`pixel` maps NED to pixels. ``graticule``: the lines
    drawn, ``("lat" | "lon", degrees)`` each (empty without an origin)."""

    image: np.ndarray
    map_box: tuple[int, int, int, int]
    colorbar_box: tuple[int, int, int, int]
    extent: tuple[float, float, float, float]
    vmin: float
    vmax: float
    north_axis: str
    graticule: tuple[tuple[str, float], ...] = ()

    def pixel(self, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
        """Pixel ``(x, y)`` (float) of NED positions on the map."""
        x0, y0, x1, y1 = self.map_box
        n0, n1, e0, e1 = self.extent
        un = (np.asarray(north_m, float) - n0) / (n1 - n0)
        ue = (np.asarray(east_m, float) - e0) / (e1 - e0)
        if self.north_axis == "up":
            return x0 + ue * (x1 - x0), y1 - un * (y1 - y0)
        return x0 + un * (x1 - x0), y0 + ue * (y1 - y0)  # north right, east down (seen from above)


def _nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """Round tick values (1, 2, 5 × 10^k steps) inside ``[lo, hi]``."""
    span = hi - lo
    raw = span / max(target, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks = np.arange(first, hi + step * 1e-9, step)
    return np.round(ticks / step) * step


def _fmt(v: float, step: float) -> str:
    decimals = max(0, -math.floor(math.log10(step) + 1e-9)) if step > 0 else 2
    return f"{v:.{decimals}f}"


def _text(img, s: str, org, scale=0.45, colour=(20, 20, 20), thick=1, anchor="left") -> None:
    (w, h), _ = cv2.getTextSize(s, _FONT, scale, thick)
    x, y = org
    if anchor == "centre":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, s, (int(x), int(y)), _FONT, scale, colour, thick, cv2.LINE_AA)


def _vertical_text(img, s: str, centre, scale=0.5) -> None:
    (w, h), base = cv2.getTextSize(s, _FONT, scale, 1)
    patch = np.full((h + base + 4, w + 4, 3), 255, np.uint8)
    cv2.putText(patch, s, (2, h + 2), _FONT, scale, (20, 20, 20), 1, cv2.LINE_AA)
    patch = cv2.rotate(patch, cv2.ROTATE_90_COUNTERCLOCKWISE)
    ph, pw = patch.shape[:2]
    x, y = int(centre[0] - pw / 2), int(centre[1] - ph / 2)
    y = max(0, y)
    img[y : y + ph, x : x + pw] = np.minimum(img[y : y + ph, x : x + pw], patch)


def graticule_step_arcsec(span_deg: float, max_lines: int = 4) -> float:
    """The smallest round spacing (seconds of arc) that puts at most ``max_lines`` lines across a span
    of ``span_deg`` degrees (the largest spacing listed for a wider span)."""
    span_s = abs(float(span_deg)) * 3600.0
    for step in _GRATICULE_STEPS_ARCSEC:
        if span_s / step <= max_lines:
            return float(step)
    return float(_GRATICULE_STEPS_ARCSEC[-1])


def format_dms(value_deg: float, step_arcsec: float, positive: str, negative: str) -> tuple[str, str]:
    """``(degrees, rest)`` of an angle for a label: ``("59", "54'30.5\\"N")``, rounded to the decimals
    that ``step_arcsec`` needs; minutes and seconds dropped where the spacing is whole degrees or
    minutes. Two parts because OpenCV's fonts have no degree sign (the drawing puts a ring between)."""
    decimals = max(0, math.ceil(-math.log10(step_arcsec) - 1e-9)) if step_arcsec < 1 else 0
    total = round(abs(value_deg) * 3600.0, decimals)
    deg, rem = divmod(total, 3600.0)
    minutes, seconds = divmod(rem, 60.0)
    hemi = positive if value_deg >= 0 else negative
    if step_arcsec >= 3600 and rem < 1e-6:
        return f"{int(deg)}", hemi
    if step_arcsec >= 60 and seconds < 1e-6:
        return f"{int(deg)}", f"{int(minutes):02d}'{hemi}"
    width = 3 + decimals if decimals else 2
    return f"{int(deg)}", f"{int(minutes):02d}'{seconds:0{width}.{decimals}f}\"{hemi}"


def _degree_label(img, parts: tuple[str, str], org, box, taken: list) -> None:
    """A white-boxed ``deg° rest`` label with its lower left near ``org``, kept inside ``box``; skipped
    where it would cover a label already in ``taken`` (the rectangles drawn so far, appended to)."""
    scale, thick = 0.4, 1
    (w1, h1), _ = cv2.getTextSize(parts[0], _FONT, scale, thick)
    (w2, _), _ = cv2.getTextSize(parts[1], _FONT, scale, thick)
    ring = 5
    w, h = w1 + ring + w2, h1
    bx0, by0, bx1, by1 = box
    x = int(min(max(org[0], bx0 + 2), bx1 - w - 4))
    y = int(min(max(org[1], by0 + h + 3), by1 - 4))
    rect = (x - 2, y - h - 3, x + w + 2, y + 3)
    if any(rect[0] <= r[2] and r[0] <= rect[2] and rect[1] <= r[3] and r[1] <= rect[3] for r in taken):
        return
    taken.append(rect)
    cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + 3), (255, 255, 255), -1)
    cv2.rectangle(img, (x - 2, y - h - 3), (x + w + 2, y + 3), (120, 120, 120), 1)
    cv2.putText(img, parts[0], (x, y), _FONT, scale, (20, 20, 20), thick, cv2.LINE_AA)
    cv2.circle(img, (x + w1 + 2, y - h + 2), 2, (20, 20, 20), 1, cv2.LINE_AA)
    cv2.putText(img, parts[1], (x + w1 + ring, y), _FONT, scale, (20, 20, 20), thick, cv2.LINE_AA)


def _draw_graticule(
    img, out: RenderedMap, origin: GeoOrigin, max_lines: int
) -> tuple[tuple[str, float], ...]:
    """Meridians and parallels over the map box (lines first, labels after, so no line crosses a label)."""
    n0, n1, e0, e1 = out.extent
    x0, y0, x1, y1 = out.map_box
    # the extent's lat/lon range from a lattice over it (a meridian may bow between the corners)
    gn, ge = np.meshgrid(np.linspace(n0, n1, 9), np.linspace(e0, e1, 9))
    lat, lon = origin.to_geodetic(gn.ravel(), ge.ravel())
    lat_lo, lat_hi, lon_lo, lon_hi = lat.min(), lat.max(), lon.min(), lon.max()
    steps = {
        "lat": graticule_step_arcsec(lat_hi - lat_lo, max_lines),
        "lon": graticule_step_arcsec(lon_hi - lon_lo, max_lines),
    }
    roi = img[y0:y1, x0:x1]
    drawn: list[tuple[str, float]] = []
    labels = []
    for kind, lo, hi in (("lon", lon_lo, lon_hi), ("lat", lat_lo, lat_hi)):
        step = steps[kind] / 3600.0
        k0, k1 = math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9)
        for k in range(k0, k1 + 1):
            value = k * step
            t = np.linspace(lat_lo, lat_hi, 65) if kind == "lon" else np.linspace(lon_lo, lon_hi, 65)
            along = np.full_like(t, value)
            north, east = origin.to_local(t, along) if kind == "lon" else origin.to_local(along, t)
            px, py = out.pixel(north, east)
            inside = (px >= x0) & (px < x1) & (py >= y0) & (py < y1)
            if not inside.any():
                continue
            pts = np.round(np.column_stack([px - x0, py - y0])).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(roi, [pts], False, GRATICULE_BGR, 1, cv2.LINE_8)
            drawn.append((kind, value))
            end = np.nonzero(inside)[0][-1]  # the northern end of a meridian, the eastern of a parallel
            text = format_dms(value, steps[kind], *(("E", "W") if kind == "lon" else ("N", "S")))
            labels.append((text, (px[end] + 4, py[end] + 14)))
    taken: list = []
    for text, org in labels:
        _degree_label(img, text, org, out.map_box, taken)
    return tuple(drawn)


def draw_height_map(
    grid,
    extent,
    cell_size,
    track_ne=None,
    markers: Iterable[MapMarker | Sequence] | None = None,
    title: str | None = None,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    north_axis: str = "up",
    max_size_px: int = 800,
    colorbar_label: str = "height above seafloor (m)",
    origin: GeoOrigin | None = None,
    graticule_max_lines: int = 4,
) -> RenderedMap:
    """Draw the height grid as a picture with axes in metres and a labelled colour bar; returns the picture.

    ``grid`` ``(rows = north ascending, cols = east ascending)`` heights (m), NaN empty, as
    :meth:`HeightGrid.grid` gives it, with its ``extent`` ``[north_min, north_max, east_min, east_max]``
    (m, cell edges) and ``cell_size`` (m). ``track_ne`` ``(T, 2)`` [north, east] (m): the vehicle's track,
    drawn as a polyline; ``markers``: :class:`MapMarker` or ``(north, east, label)`` tuples, drawn as
    labelled crosses. ``vmin``/``vmax`` (m) fix the colour scale (default: the grid's range).
    ``north_axis``: ``up`` (north up, east right) or ``right`` (north right, east **down**, still as seen
    from above: suits a long track). The map keeps square cells and its longer side is ``max_size_px``;
    shrunk maps show each block's maximum. ``origin``: the geodetic position of the NED frame's (0, 0);
    given, a latitude / longitude graticule is drawn (white 1 px lines, at most ``graticule_max_lines``
    of each kind, labelled at the northern end of each meridian and the eastern end of each parallel).
    Raises :class:`MapDrawError` on bad shapes or options.
    """
    values = np.asarray(grid, dtype=np.float64)
    if values.ndim != 2 or values.size == 0:
        raise MapDrawError(f"grid must be a non-empty 2-D array, got shape {values.shape}")
    if north_axis not in ("up", "right"):
        raise MapDrawError(f"north_axis must be 'up' or 'right', got {north_axis!r}")
    n0, n1, e0, e1 = (float(v) for v in extent)
    if not (n1 > n0 and e1 > e0 and cell_size > 0):
        raise MapDrawError(f"extent {extent!r} / cell_size {cell_size!r} describe no area")
    lo, hi = colour_limits(values, vmin, vmax)
    view = np.flipud(values) if north_axis == "up" else values.T  # screen rows top->bottom
    scale = max_size_px / max(view.shape)
    if scale < 1.0:
        view = block_reduce(view, math.ceil(1.0 / scale), "max")
        scale = max_size_px / max(view.shape)
    h_px, w_px = max(1, round(view.shape[0] * scale)), max(1, round(view.shape[1] * scale))
    colours = height_colours(view, lo, hi)[:, ::-1].reshape(*view.shape, 3)  # BGR
    colours[~np.isfinite(view)] = _EMPTY_BGR
    tile = cv2.resize(colours, (w_px, h_px), interpolation=cv2.INTER_NEAREST)

    left, top, right, bottom = 80, 46 if title else 24, 120, 56
    min_h = 220  # room for the colour bar's labels
    height = top + max(h_px, min_h) + bottom
    width = left + max(w_px, 160) + right
    img = np.full((height, width, 3), 255, np.uint8)
    x0, y0 = left, top
    img[y0 : y0 + h_px, x0 : x0 + w_px] = tile
    cv2.rectangle(img, (x0 - 1, y0 - 1), (x0 + w_px, y0 + h_px), (0, 0, 0), 1)
    out = RenderedMap(
        image=img,
        map_box=(x0, y0, x0 + w_px, y0 + h_px),
        colorbar_box=(0, 0, 0, 0),
        extent=(n0, n1, e0, e1),
        vmin=lo,
        vmax=hi,
        north_axis=north_axis,
    )

    # axes in metres: horizontal axis along the bottom, vertical along the left
    h_lo, h_hi, h_name = (e0, e1, "east (m)") if north_axis == "up" else (n0, n1, "north (m)")
    v_lo, v_hi, v_name = (n0, n1, "north (m)") if north_axis == "up" else (e0, e1, "east (m)")
    ticks = _nice_ticks(h_lo, h_hi, max(3, w_px // 70))
    step = ticks[1] - ticks[0] if ticks.size > 1 else h_hi - h_lo
    for t in ticks:
        x = x0 + (t - h_lo) / (h_hi - h_lo) * w_px
        cv2.line(img, (int(x), y0 + h_px), (int(x), y0 + h_px + 5), (0, 0, 0), 1)
        _text(img, _fmt(t, step), (x, y0 + h_px + 20), anchor="centre")
    _text(img, h_name, (x0 + w_px / 2, y0 + h_px + 44), scale=0.5, anchor="centre")
    ticks = _nice_ticks(v_lo, v_hi, max(3, h_px // 50))
    step = ticks[1] - ticks[0] if ticks.size > 1 else v_hi - v_lo
    for t in ticks:
        u = (t - v_lo) / (v_hi - v_lo)
        y = y0 + h_px - u * h_px if north_axis == "up" else y0 + u * h_px
        cv2.line(img, (x0 - 6, int(y)), (x0 - 1, int(y)), (0, 0, 0), 1)
        _text(img, _fmt(t, step), (x0 - 9, y + 5), anchor="right")
    _vertical_text(img, v_name, (16, y0 + h_px / 2))
    if title:
        _text(img, title, (width / 2, 28), scale=0.6, anchor="centre")

    # overlays: the graticule under the track and the markers
    graticule: tuple[tuple[str, float], ...] = ()
    if origin is not None:
        if not isinstance(origin, GeoOrigin):
            raise MapDrawError(f"origin must be a GeoOrigin, got {origin!r}")
        graticule = _draw_graticule(img, out, origin, max(1, int(graticule_max_lines)))
    if track_ne is not None:
        tr = np.asarray(track_ne, dtype=np.float64).reshape(-1, 2)
        xs, ys = out.pixel(tr[:, 0], tr[:, 1])
        pts = np.round(np.column_stack([xs, ys])).astype(np.int32).reshape(-1, 1, 2)
        roi = img[y0 : y0 + h_px, x0 : x0 + w_px]  # clip the track to the map
        shifted = pts - np.array([x0, y0], np.int32)
        cv2.polylines(roi, [shifted], False, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.polylines(roi, [shifted], False, (255, 255, 255), 1, cv2.LINE_AA)
    for m in markers or ():
        mk = (
            m
            if isinstance(m, MapMarker)
            else MapMarker(float(m[0]), float(m[1]), str(m[2]) if len(m) > 2 else "")
        )
        x, y = (int(round(float(v))) for v in out.pixel(mk.north_m, mk.east_m))
        cv2.drawMarker(img, (x, y), (0, 0, 0), cv2.MARKER_TILTED_CROSS, 15, 4, cv2.LINE_AA)
        cv2.drawMarker(img, (x, y), (40, 40, 235), cv2.MARKER_TILTED_CROSS, 13, 2, cv2.LINE_AA)
        if mk.label:
            (tw, th), _ = cv2.getTextSize(mk.label, _FONT, 0.42, 1)
            bx, by = x + 9, y - 9
            if bx + tw + 2 > x0 + w_px:  # keep the label on the map: put it left of the marker
                bx = x - 9 - tw
            cv2.rectangle(img, (bx - 2, by - th - 3), (bx + tw + 2, by + 4), (255, 255, 255), -1)
            cv2.rectangle(img, (bx - 2, by - th - 3), (bx + tw + 2, by + 4), (40, 40, 235), 1)
            _text(img, mk.label, (bx, by), scale=0.42, colour=(40, 40, 235))

    # colour bar with labelled heights in metres
    cb_x0, cb_x1 = x0 + max(w_px, 160) + 24, x0 + max(w_px, 160) + 42
    cb_y0, cb_y1 = y0, y0 + max(h_px, min_h)
    ramp = np.linspace(hi, lo, cb_y1 - cb_y0)
    bar = height_colours(ramp, lo, hi)[:, ::-1].reshape(-1, 1, 3)
    img[cb_y0:cb_y1, cb_x0:cb_x1] = np.repeat(bar, cb_x1 - cb_x0, axis=1)
    cv2.rectangle(img, (cb_x0 - 1, cb_y0 - 1), (cb_x1, cb_y1), (0, 0, 0), 1)
    ticks = _nice_ticks(lo, hi, 6)
    step = ticks[1] - ticks[0] if ticks.size > 1 else hi - lo
    for t in ticks:
        y = cb_y1 - (t - lo) / (hi - lo) * (cb_y1 - cb_y0)
        cv2.line(img, (cb_x1, int(y)), (cb_x1 + 5, int(y)), (0, 0, 0), 1)
        _text(img, _fmt(t, step), (cb_x1 + 8, y + 5))
    _vertical_text(img, colorbar_label, (cb_x1 + 62, (cb_y0 + cb_y1) / 2), scale=0.45)
    out = RenderedMap(
        image=img,
        map_box=out.map_box,
        colorbar_box=(cb_x0, cb_y0, cb_x1, cb_y1),
        extent=out.extent,
        vmin=lo,
        vmax=hi,
        north_axis=north_axis,
        graticule=graticule,
    )
    return out


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a BGR (or grey) uint8 picture."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise MapDrawError(f"OpenCV could not encode a {image.shape} {image.dtype} picture as PNG")
    return buf.tobytes()
