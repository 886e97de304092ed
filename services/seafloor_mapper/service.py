"""The seafloor mapper service: one 3-D scan line per ping, a durable height map, queries over it.

Shell only. Each sonar frame is paired with the navigation state computed for it
(:class:`~services.common.pingjoin.PingJoiner`), the core extracts the scan line
(:mod:`services.seafloor_mapper.highlight`), the grid (:mod:`services.common.heightgrid`) keeps the
converging top height per cell, and the store (:mod:`.store`, SQLite WAL) persists the points. A scan line is
published only once the store has committed it, so nothing published is lost when the process is
killed; a restarted mapper reopens the store and carries on. Queries on ``mapper/map``:
``?region=n0,n1,e0,e1`` answers the points inside, ``?grid`` the height grid; both capped in size
(``max_region_points``, ``max_grid_cells``) and in rate (``queries``), a bad one refused with a typed
error (:class:`~schemas.errors.QueryRefused`).

A ping is mapped only on navigation within the mapper's own limits (issue 17 item 2,
:mod:`services.common.nav_limits`): coast σ at most ``max_coast_sigma_m``, altitude σ at most
``max_altitude_sigma_m``. A ping beyond them maps nothing, is counted (``rejected``
``frame_nav_coast_sigma`` / ``frame_nav_altitude_sigma``, logged at a low rate), and the health says
``degraded`` (condition ``navigation``) until a ping within them comes.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Literal

import numpy as np
import zenoh
from pydantic import Field

from schemas.errors import QueryRefused
from schemas.mapping import MapGrid, MapPoints, MapSummary, ScanLine
from schemas.nav import NavState
from schemas.sonar import SonarFrame

from ..common.beampattern import KNOWN_PATTERNS, ElevationPattern, pattern_for_device
from ..common.config import ServiceSettings
from ..common.geometry import SonarMount, height_sigma, range_resolution, rotation_zyx, sonar_pose
from ..common.heightgrid import HeightGrid, coarsen_grid
from ..common.nav_limits import altitude_sigma_unknown, nav_refusal
from ..common.pingjoin import PingJoiner
from ..common.service import Fifo, QueryLimits, Ring, Service, floats_param, int_param, query_params
from .highlight import (
    MapperConfig,
    MapperInputError,
    extract_scanline,
    linear_amplitude,
    use_compiled_kernel,
    warm_up_compiled_kernel,
)
from .planning import PlanningError, detection_possible, footprint_cell_size
from .store import MapStore, StoreError, StoreWriteError

__all__ = ["MapperSettings", "MapperService", "main"]


class MapperSettings(ServiceSettings):
    """Settings of the seafloor mapper."""

    extraction: MapperConfig = Field(
        default_factory=MapperConfig, description="Per-frame scan-line extraction."
    )
    db_path: str = Field("flsight-map.sqlite", description="SQLite file of the map (created if absent).")
    new_dive: Literal["continue", "new"] = Field(
        "continue",
        description="What a new dive on an existing db_path maps into: 'continue' the map of every dive "
        "stored there (the same site another day), or a 'new' map of this dive alone (the file keeps the "
        "older dives; `flsight map export --dive` picks one). Either way the new dive's pings are stored.",
    )
    elevation_patterns: dict[str, ElevationPattern] = Field(
        default_factory=lambda: dict(KNOWN_PATTERNS),
        description="Vertical beam pattern beyond +-s/2 per sonar model (the frame's `device`): where an "
        "echo's front lies when the beam does not stop at its nominal edge (services/common/beampattern.py; "
        "defaults: the makers' data). A model not listed is taken as paper 001's hard-edged beam, and the "
        "mapper's health says so. {shape: hard} for a simulated world without beam tails (realism ideal).",
    )
    cell_size_m: float | Literal["auto"] = Field(
        "auto",
        description="Height-grid cell size (m), or 'auto': from the sonar's footprint at the first two pings "
        "(planning.footprint_cell_size: range cell, beam spacing at r_emin, ping spacing; DIDSON in the "
        "basin 0.05 m, Reson 8101 at 10 m altitude 0.68 m). Kept in the map file: a restart or a later "
        "dive maps on the same grid; a number the file disagrees with is refused (store degraded).",
    )
    min_cell_size_m: float = Field(
        0.05, gt=0, description="cell_size_m auto: never finer than this (m)."
    )
    grid_upper_tolerance_m: float | None = Field(
        0.03,
        ge=0,
        description="A cell's height is confirmed by scan lines that agree on it: within the grid's 0.03 m "
        "below and this far above (m; heightgrid, issue 15). None: any higher line confirms it (a rising "
        "sequence of beam-tail artefacts on a coarse grid did: 158 false triggers on moored-mine).",
    )
    commit_every_lines: int = Field(20, ge=1, description="Commit the store after this many scan lines...")
    commit_every_s: float = Field(
        0.5, gt=0, description="...or this long after the oldest uncommitted one (s)."
    )
    summary_period_s: float = Field(1.0, gt=0, description="Period of the MapSummary message (s).")
    sonar_lever_arm_m: list[float] = Field(
        [0.0, 0.0, 0.0], min_length=3, max_length=3, description="Sonar position in the body frame (FRD, m)."
    )
    sonar_tilt_deg: float | None = Field(
        None, description="Sonar tilt (deg, down positive); None = the tilt each frame carries."
    )
    altitude_sigma_m: float = Field(
        0.05,
        ge=0,
        description="1-σ altitude error assumed for the detectability check, and for a point's height σ "
        "when navigation gives none (NavState.altitude_sigma_m None).",
    )
    tilt_sigma_deg: float = Field(
        0.5,
        ge=0,
        description="1-σ error of the mount's tilt calibration (deg), for the detectability check and each "
        "point's height σ. 0.5: a tilt measured on the bench to about ±1° (uniform: σ 0.58°).",
    )
    attitude_sigma_deg: list[float] = Field(
        [0.1, 0.1, 0.5],
        min_length=3,
        max_length=3,
        description="1-σ of navigation's roll, pitch and yaw (deg) for each point's height σ (NavState "
        "carries none): a survey-grade MRU's roll and pitch to 0.1°, its heading to 0.5°.",
    )
    check_object_height_m: float = Field(
        0.2, gt=0, description="Smallest object height the detectability check must still see (m)."
    )
    max_coast_sigma_m: float = Field(
        0.25,
        ge=0,
        description="A ping whose navigation's coast σ (NavState.coast_sigma_m: the horizontal error accrued "
        "since velocity over ground was last measured, what misplaces this ping's points against the "
        "earlier pings') exceeds this (m) maps nothing (rejected frame_nav_coast_sigma). 0.25: a trigger "
        "must lie within 0.5 m of its object (issue 18's floor), so a ping may misplace its points by at "
        "most 0.5 m at 2σ. Realistic scenarios publish at most 0.053 m (survey, its 5 s and 1.5 s DVL "
        "dropouts); a dropout reaches 0.25 m after (3·0.25²/q)^(1/3) = 21 s at navigation's "
        "coast_process_noise q = 2e-5 m²/s³. Not the absolute position σ: a heading bias grows that with "
        "the distance from the start while the map stays locally consistent.",
    )
    max_altitude_sigma_m: float = Field(
        0.05,
        ge=0,
        description="A ping whose altitude σ (NavState.altitude_sigma_m) exceeds this (m) maps nothing "
        "(rejected frame_nav_altitude_sigma): an echo's height is the altitude minus its drop, so an "
        "altitude error is a height error. 0.05: nothing under 0.1 m may trigger and 0.2 m objects must "
        "(issue 15), so 2σ stays under 0.1 m. Realistic scenarios publish 0.011-0.022 m (median), at most "
        "0.035 m except shipwreck's pass over the hull (up to 0.059 m; 11 of its 400 pings refused). An "
        "altitude without σ (a median of DVL beams, a raw altimeter range) is mapped and counted "
        "(stats altitude_sigma_unknown).",
    )
    seafloor: Literal["navigation_plane", "level"] = Field(
        "navigation_plane",
        description="The seafloor an echo's height is measured from: 'navigation_plane', the plane "
        "navigation tracks under the vehicle (NavState.seafloor_gradient, from the DVL's beams; level "
        "where the state has none: an altimeter's one range gives no slope), or 'level', paper "
        "001's flat floor at the altitude under the vehicle. On a 4 % slope the level floor reads every "
        "object 4 cm high per metre between the vehicle and the echo (issue 15).",
    )
    sonar_ring: int = Field(64, ge=1, description="Capacity of the sonar-frame ring.")
    store_retry_s: float = Field(
        5.0, gt=0, description="A map file that cannot be opened (read-only, missing disk) is tried again "
        "this often (s); meanwhile the mapper is degraded and maps nothing.",
    )
    compiled_kernel: bool = Field(
        False,
        description="Run the extraction's steps 3-8 in the compiled numba twin (same results, ~2.4x faster; "
        "needs `pip install 'flsight[fast]'`). The service compiles it at start, before it reports up: "
        "10-25 s the first time on a 2-core machine, ~2 s afterwards from numba's cache.",
    )
    max_grid_cells: int = Field(
        16_384,
        ge=64,
        le=4_000_000,
        description="A ?grid reply has at most about this many cells (the grid coarsened by block maximum, "
        "as ?grid;max_cells=N, which may only ask for fewer): 16384 cells are 128 kB.",
    )
    max_region_points: int = Field(
        20_000,
        ge=1,
        le=10_000_000,
        description="A ?region query with more points than this is refused (too_large): ask a smaller one "
        "(20000 points are 640 kB).",
    )
    queries: QueryLimits = Field(
        default_factory=lambda: QueryLimits(rate_hz=4.0, burst=8, max_waiting=4),
        description="Queries answered on mapper/map (one token bucket for every querier: Zenoh does not "
        "tell the mapper who asks); the others are refused at once (rate_limited, busy).",
    )


class MapperService(Service):
    name = "seafloor_mapper"

    def __init__(self, settings: MapperSettings) -> None:
        super().__init__(settings)
        self.settings: MapperSettings = settings
        self.join: PingJoiner[SonarFrame, NavState] = PingJoiner(settings.sonar_ring)
        self.frames = 0
        self.rejected_frames = 0
        self.unknown_patterns: set[str] = set()  # sonar models mapped as hard-edged beams
        self.altitude_sigma_unknown = 0  # pings mapped on an altitude without σ (nav_limits)
        self.pings_on_plane = 0  # pings mapped above navigation's sloped plane (seafloor 'navigation_plane')
        self.unpublished: dict[int, ScanLine] = {}
        self.last_summary = 0.0
        self.cell = None  # planning.FootprintCell once cell_size_m auto is derived
        self.cell_known = False  # the grid is on the map's cell (the file's, fixed, or derived)
        self.held = None  # (frame, nav, wall time): cell_size_m auto's first ping, until the second comes

    def setup(self) -> None:
        s = self.settings
        if s.compiled_kernel:
            if use_compiled_kernel(True):
                self.log.info(
                    "compiled extraction kernel ready in %.1f s", warm_up_compiled_kernel(s.extraction)
                )
            else:
                self.log.warning("compiled_kernel is set but numba is not installed: using the numpy core")
        self.store: MapStore | None = None
        self.grid = HeightGrid(self._fixed_cell() or s.min_cell_size_m, **self._grid_options())
        self.open_store()
        self.pub_line = self.publisher("mapper/scanline")
        self.pub_summary = self.publisher("mapper/summary")
        self.subscribe("sonar/frame", self.on_frame, Ring(s.sonar_ring))
        self.subscribe("nav/state", self.on_nav, Fifo())
        self.queryable(self.keys.mapper_map, self.on_query, self.settings.queries)
        self.set_tick(0.1)

    def open_store(self) -> bool:
        """Open the map file and rebuild the grid from it; False (and degraded) if it cannot be opened."""
        s = self.settings
        self.store_tried = time.monotonic()
        try:
            Path(s.db_path).parent.mkdir(parents=True, exist_ok=True)
            store = MapStore(
                s.db_path,
                dive=s.dive_id,
                commit_every_lines=s.commit_every_lines,
                commit_every_s=s.commit_every_s,
            )
        except (StoreError, OSError) as exc:
            self.set_degraded("store", f"{exc} (tried again every {s.store_retry_s:g} s)")
            return False
        try:  # the map's grid: the file's, or this mapper's fixed one (claimed), or derived at the 1st pings
            fixed = self._fixed_cell()
            cell = fixed if fixed is not None else store.map_cell_size()
            if cell is not None:
                cell = store.claim_cell_size(cell, s.grid_upper_tolerance_m)
        except StoreError as exc:  # CellSizeMismatch: another grid than the file's would be built
            store.close()
            self.set_degraded("store", f"{exc} (tried again every {s.store_retry_s:g} s)")
            return False
        self.store = store
        self.set_degraded("store", None)
        # the grid keeps per-cell estimates only (memory bounded by the area mapped, not by the mission's
        # length); region queries read the points from the store, which holds them all anyway
        self.scope = scope = "all" if s.new_dive == "continue" else "this"
        self.grid = store.load_grid(cell or s.min_cell_size_m, dives=scope, **self._grid_options())
        self.cell_known = cell is not None
        self.frames = len(store.scanlines(scope)[0])
        dives = store.dives()
        if dives:
            mine = next((d.lines for d in dives if d.dive == s.dive_id), 0)
            self.log.info(
                "opened %s: %d dive(s), %d scan lines; dive %s %s (%d lines so far), map of %s",
                s.db_path, len(dives), sum(d.lines for d in dives), s.dive_id,
                "carries on" if mine else "is new", mine,
                "every dive" if scope == "all" else "this dive",
            )  # fmt: skip
        return True

    def _grid_options(self) -> dict:
        return {"keep_points": False, "upper_tolerance_m": self.settings.grid_upper_tolerance_m}

    def _fixed_cell(self) -> float | None:
        c = self.settings.cell_size_m
        return None if c == "auto" else float(c)

    def _settle_cell(self, frame: SonarFrame, nav: NavState, mount, R) -> bool:
        """cell_size_m auto, no cell in the file yet: hold the first ping; at the second, derive the cell
        from its footprint (planning.footprint_cell_size; the ping spacing is the distance between the
        two pings' positions per ping), claim it in the store, rebuild the grid on it and map the held
        ping. With ``mount`` None (the held ping alone, at a timeout or at the end) the along-track term
        is left out and the held ping is mapped. True when the ping given may be mapped now."""
        s = self.settings
        held, self.held = self.held, None
        alone = mount is None
        spacing = None
        if alone:
            frame, nav = held[0], held[1]
            held = None
            tilt = math.radians(s.sonar_tilt_deg) if s.sonar_tilt_deg is not None else frame.tilt_rad
            mount = SonarMount(tilt_rad=tilt, lever_arm_m=tuple(s.sonar_lever_arm_m))
            R = rotation_zyx(nav.roll_rad, nav.pitch_rad, nav.yaw_rad)
        elif held is None:
            self.held = (frame, nav, time.monotonic())
            return False
        else:
            dseq = frame.header.seq - held[0].header.seq
            if dseq > 0:
                d = np.asarray(nav.position_ned_m[:2]) - np.asarray(held[1].position_ned_m[:2])
                spacing = float(np.hypot(*d)) / dseq
        sonar_pos, _ = sonar_pose(nav.position_ned_m, R, mount)
        altitude = float(nav.altitude_m) - float(sonar_pos[2] - nav.position_ned_m[2])
        az = np.sort(np.asarray(frame.azimuths_rad, float))
        spacing_az = float(np.median(np.diff(az))) if az.size > 1 else float(frame.rx_beamwidth_rad)
        try:
            cell = footprint_cell_size(
                altitude,
                mount.tilt_rad + nav.pitch_rad + 0.5 * frame.tx_beamwidth_rad,
                spacing_az,
                range_resolution(frame.range_min_m, frame.range_max_m, frame.image.shape[0]),
                spacing,
                min_support=self.grid.min_support,
                support_radius_cells=self.grid.support_radius_cells,
                minimum_m=s.min_cell_size_m,
            )
            c = self.store.claim_cell_size(cell.cell_m, s.grid_upper_tolerance_m)
        except (PlanningError, StoreError) as exc:  # no cell from this geometry: the next pair tries
            self._reject("cell_size", f"ping {frame.header.seq}: no grid cell from its footprint: {exc}")
            if not alone:
                self.held = (frame, nav, time.monotonic())
            return False
        self.cell, self.cell_known = cell, True
        self.grid = self.store.load_grid(c, dives=self.scope, **self._grid_options())
        self.log.info(
            "grid cell %.3f m from the sonar's footprint (limited by %s): range %.3f, across %.3f at "
            "r_emin %.1f m, along %.3f (ping spacing %.3f m), minimum %.3f",
            c, cell.limited_by, cell.range_term_m, cell.across_term_m, cell.r_emin_m, cell.along_term_m,
            cell.ping_spacing_m, cell.minimum_m,
        )  # fmt: skip
        if held is not None:
            self.map_ping(held[0], held[1])
        if alone:
            self.map_ping(frame, nav)
        return True

    def store_failed(self, exc: StoreWriteError) -> None:
        """A write or commit failed: its lines are not durable, so they are never published."""
        for seq in exc.lost:
            self.unpublished.pop(seq, None)
        self.note_error("store_write", str(exc))
        self.set_degraded("store", str(exc))

    # ------------------------------------------------------------------ inputs

    def on_frame(self, m: SonarFrame, key: str) -> None:
        # judged as it arrives, so a stretch of pings without navigation (a restarting navigation) is
        # not taken for a clock jump when the next pair completes
        resynced = self.admit_stamp("sonar/frame", m.header.stamp_ns)
        if resynced is None:
            self.rejected_frames += 1
            return
        if resynced:
            self.join.drop_frames()
        pair = self.join.add_frame(m.header.seq, m)
        if pair:
            self.map_ping(*pair)

    def on_nav(self, m: NavState, key: str) -> None:
        if m.ping_seq is None:
            return
        pair = self.join.add_state(m.ping_seq, m)
        if pair:
            self.map_ping(*pair)

    def _reject(self, reason: str, text: str) -> None:
        self.rejected_frames += 1
        self.note_error(f"frame_{reason}", text)

    def _pattern(self, device: str) -> ElevationPattern | None:
        """The frame's sonar's vertical pattern, or None (hard edge) for a model the settings lack."""
        pattern = pattern_for_device(device, self.settings.elevation_patterns)
        if pattern is None and device not in self.unknown_patterns:
            self.unknown_patterns.add(device)  # mapped all the same: its health's stats count it
            self.log.warning(
                "sonar model %r has no elevation pattern in the settings: its heights assume a hard-edged "
                "beam (an object seen beyond the nominal edge reads high)",
                device,
            )
        return pattern

    def map_ping(self, frame: SonarFrame, nav: NavState) -> None:
        s = self.settings
        if self.store is None:
            self._reject("store_unavailable", f"ping {frame.header.seq}: {self.conditions.get('store')}")
            return
        if not nav.valid or nav.altitude_m is None:
            self._reject("nav_invalid", f"ping {frame.header.seq}: {nav.invalid_reason or 'no altitude'}")
            return
        refusal = nav_refusal(nav, s.max_coast_sigma_m, s.max_altitude_sigma_m)
        if refusal is not None:  # mapped, its points would sit off the earlier pings' (nav_limits)
            reason, text = refusal
            self._reject(reason, f"ping {frame.header.seq}: {text}")
            self.set_degraded("navigation", f"pings refused: {text}")
            return
        self.set_degraded("navigation", None)
        tilt = math.radians(s.sonar_tilt_deg) if s.sonar_tilt_deg is not None else frame.tilt_rad
        if tilt is None:
            self._reject("geometry_missing", f"ping {frame.header.seq}: no tilt in the frame or the settings")
            return
        if frame.scale == "vendor":  # as the tracker: its half-power edges need amplitude, not a curve
            self._reject(
                "scale",
                f"ping {frame.header.seq}: vendor gain curve, not linear amplitude (undo it in the reader, "
                "or declare the frame linear knowingly)",
            )
            return
        mount = SonarMount(tilt_rad=tilt, lever_arm_m=tuple(s.sonar_lever_arm_m))
        R = rotation_zyx(nav.roll_rad, nav.pitch_rad, nav.yaw_rad)
        if not self.cell_known and not self._settle_cell(frame, nav, mount, R):
            return  # cell_size_m auto: this first ping waits for the second (the ping spacing)
        gradient = nav.seafloor_gradient if s.seafloor == "navigation_plane" else None
        try:
            image = linear_amplitude(frame.image, frame.scale, frame.db_range)
            line = extract_scanline(
                image,
                frame.azimuths_rad,
                frame.range_min_m,
                frame.range_max_m,
                frame.tx_beamwidth_rad,
                mount,
                nav.position_ned_m,
                R,
                nav.altitude_m,
                s.extraction,
                near_field_rows=frame.near_field_corrupt_rows,
                elevation_pattern=self._pattern(frame.device),
                floor_gradient=gradient,
            )
        except MapperInputError as exc:
            self._reject(exc.reason, f"ping {frame.header.seq}: {exc}")
            return
        seq = frame.header.seq
        if not self.grid.within_reach(line.points_ned):  # a position no vehicle reaches: nothing stored
            self._reject("out_of_reach", f"ping {seq}: points beyond the map's reach (navigation at "
                         f"{np.round(nav.position_ned_m, 1).tolist()} m)")  # fmt: skip
            return
        try:  # before anything is stored: a geometry the check cannot judge maps nothing
            possible, _ = detection_possible(
                line.sonar_altitude_m,
                tilt + nav.pitch_rad,
                frame.tx_beamwidth_rad,
                s.altitude_sigma_m,
                math.radians(s.tilt_sigma_deg),
                object_height_m=s.check_object_height_m,
            )
        except PlanningError as exc:
            self._reject("geometry", f"ping {seq}: {exc}")
            return
        sigmas = self._height_sigmas(line, frame, nav, mount, R, gradient)
        try:
            outcome = self.store.add_scanline(
                seq, frame.header.stamp_ns, line.points_ned, line.heights_m, line.beams, sigmas
            )
        except StoreWriteError as exc:
            self.rejected_frames += 1
            self.store_failed(exc)
            return
        if not outcome.stored:  # this dive has mapped this ping before (a replay, a restarted bridge)
            self._reject("duplicate", f"ping {seq} of dive {s.dive_id} is already in the map")
            self.publish_durable(outcome.committed)
            return
        self.frames += 1
        self.altitude_sigma_unknown += altitude_sigma_unknown(nav)
        self.pings_on_plane += gradient is not None
        self.grid.add(line.points_ned, line.heights_m, outcome.line, sigmas)
        self.unpublished[seq] = ScanLine.build(
            frame.header.stamp_ns,
            seq,
            self.name,
            ping_seq=seq,
            beams=line.beams.astype(np.int32),
            rows=line.rows,
            points_ned_m=line.points_ned,
            points_body_m=line.points_body,
            heights_m=line.heights_m,
            detection_possible=bool(possible),
            heights_sigma_m=sigmas,
        )
        self.publish_durable(outcome.committed)  # this line too, once the store has made it durable

    def _height_sigmas(self, line, frame: SonarFrame, nav: NavState, mount, R, gradient) -> np.ndarray:
        """Each point's height σ (m; issue 15 item 7; ``geometry.height_sigma``): navigation's altitude σ
        (the setting where it gives none), the attitude σ and tilt σ of the settings, and the range cell's
        quantisation ``ε_r/√12`` (the half-power edge is interpolated below one cell; this is its bound)."""
        s = self.settings
        alt_sigma = nav.altitude_sigma_m if nav.altitude_sigma_m is not None else s.altitude_sigma_m
        eps_r = range_resolution(frame.range_min_m, frame.range_max_m, frame.image.shape[0])
        return height_sigma(
            line.points_body,
            R,
            mount,
            gradient,
            altitude_sigma_m=alt_sigma,
            range_sigma_m=eps_r / math.sqrt(12.0),
            euler_sigma_rad=np.radians(s.attitude_sigma_deg),
            tilt_sigma_rad=math.radians(s.tilt_sigma_deg),
        )

    # ------------------------------------------------------------------ outputs

    def publish_durable(self, committed) -> None:
        """Publish the scan lines the store has just made durable (and only those)."""
        if committed and "store" in self.conditions:
            self.set_degraded("store", None)  # the disk takes lines again
        for seq in committed:
            msg = self.unpublished.pop(seq, None)
            if msg is not None:
                self.pub_line.put(msg)

    def summary(self) -> MapSummary:
        sm = self.grid.summary()
        extent = sm.get("extent") or (0.0, 0.0, 0.0, 0.0)
        max_h = sm.get("max_height")
        return MapSummary.build(
            time.time_ns(),
            int(self.messages_out[self.pub_summary.key]),
            self.name,
            points=int(sm["points"]),
            cells=int(sm["cells"]),
            frames=self.frames,
            rejected_frames=self.rejected_frames,
            cell_size_m=self.grid.cell_size_m,
            extent_ned_m=np.asarray(extent, float),
            max_height_m=None if max_h is None or not math.isfinite(max_h) else float(max_h),
        )

    def on_tick(self) -> None:
        if self.held is not None and time.monotonic() - self.held[2] >= 1.0:  # no second ping: map it alone
            self._settle_cell(*self.held[:2], None, None)
        if self.store is None:
            if time.monotonic() - self.store_tried >= self.settings.store_retry_s:
                self.open_store()
        else:
            try:
                self.publish_durable(self.store.commit_if_due())
            except StoreWriteError as exc:
                self.store_failed(exc)
        now = time.monotonic()
        if now - self.last_summary >= self.settings.summary_period_s:
            self.pub_summary.put(self.summary())
            self.last_summary = now

    def on_query(self, query: zenoh.Query) -> list:
        """``?region=n0,n1,e0,e1`` (at most ``max_region_points`` points, else refused ``too_large``) or
        ``?grid[;max_cells=N]`` (at most ``max_grid_cells`` cells whatever N); anything else is refused
        ``bad_parameter`` (:class:`~schemas.errors.QueryRefused`, nothing of the input echoed)."""
        s = self.settings
        params = query_params(query, {"region", "grid", "max_cells"})
        if "region" in params:
            n0, n1, e0, e1 = floats_param(params, "region", 4, 1e7)
            if not (n0 <= n1 and e0 <= e1):
                raise QueryRefused("bad_parameter", "region must be n0,n1,e0,e1 with n0 <= n1 and e0 <= e1")
            if self.store is None:
                raise QueryRefused("unavailable", "the map store is unavailable (see the mapper's health)")
            pts = self.store.query_region(n0, n1, e0, e1, dives=self.scope, limit=s.max_region_points + 1)
            if len(pts.heights_m) > s.max_region_points:
                raise QueryRefused(
                    "too_large", f"more than {s.max_region_points} points in that region: ask a smaller one"
                )
            return [
                MapPoints.build(
                    time.time_ns(),
                    0,
                    self.name,
                    region_ned_m=np.array([n0, n1, e0, e1]),
                    points_ned_m=np.asarray(pts.points_ned, float).reshape(-1, 3),
                    heights_m=np.asarray(pts.heights_m, float),
                )
            ]
        if "grid" in params:
            max_cells = int_param(params, "max_cells", 1, 1 << 40, default=s.max_grid_cells)
            image = self.grid.grid()
            counts = self.grid.grid(field="count").values
            # a querier behind a slow link asks for a coarser grid; nobody gets a finer one than the cap
            image, counts = coarsen_grid(image, counts, min(max_cells, s.max_grid_cells))
            values, extent, cell = image
            return [
                MapGrid.build(
                    time.time_ns(),
                    0,
                    self.name,
                    cell_size_m=float(cell),
                    extent_ned_m=np.asarray(extent, float),
                    heights_m=np.asarray(values, np.float32),
                    counts=np.nan_to_num(np.asarray(counts, float)).astype(np.int32),
                )
            ]
        raise QueryRefused("bad_parameter", "use ?region=n0,n1,e0,e1, ?grid or ?grid;max_cells=N")

    def progress(self) -> dict:
        return {}

    def health(self):
        h = super().health()
        sm = self.grid.summary()
        stats = {
            "points": float(sm["points"]),
            "frames": float(self.frames),
            "rejected_frames": float(self.rejected_frames),
            "nav_later_states": float(self.join.later_states),
            "frames_waiting_for_state": float(self.join.waiting[0]),  # a run's end waits for none
            "frames_without_state": float(self.join.frames_without_state),  # given up: the join overflowed
            "sonars_without_pattern": float(len(self.unknown_patterns)),
            "altitude_sigma_unknown": float(self.altitude_sigma_unknown),
            "pings_on_plane": float(self.pings_on_plane),
            "cell_size_m": float(self.grid.cell_size_m),
        }
        return h.model_copy(update={"stats": stats})

    def teardown(self) -> None:
        if self.store is None:
            return
        if self.held is not None:  # the only ping of the run: mapped on its own footprint
            self._settle_cell(*self.held[:2], None, None)
        try:
            self.publish_durable(self.store.close())
        except StoreWriteError as exc:
            self.store_failed(exc)


def main(settings: MapperSettings) -> int:
    return MapperService(settings).run()
