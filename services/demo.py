"""``flsight demo``: a whole simulated mission through the real vehicle stack, then a report.

The stack runs in lockstep (:func:`services.stackrun.run_lockstep`: every service its own process over
a loopback Zenoh router, the bridge playing the scenario so that no consumer sheds a frame and the same
seed gives the same report); the demo then compares the results with the simulator's ground truth
(which never crosses the vehicle's bus).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import ConfigError
from schemas.nav import NavState
from schemas.trigger import InspectionTrigger

from .common.deploy_files import deploy_file
from .common.launcher import Launcher, service_available
from .sensor_bridge.sim.realism import PRESETS
from .stackrun import PER_PING_TOPIC, BusWatch, prepare_outputs, run_lockstep, trigger_records

__all__ = [
    "DemoOptions",
    "run_demo",
    "DEFAULT_DEPLOY",
    "MISSING_ISSUES",
    "PER_PING_TOPIC",
    "REALISM_PRESETS",
]

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DEPLOY = deploy_file("vehicle.yaml")  # installed: package data; a checkout: deploy/
REALISM_PRESETS = tuple(PRESETS)  # ideal, realistic, harsh
MISSING_ISSUES = {
    "obstacle_tracker": "issue 6",
    "seafloor_mapper": "issue 5",
    "detection_trigger": "issue 7",
    "topside": "issue 8",
}


@dataclass
class DemoOptions:
    scenario: str = "survey"
    out: str | Path = "out/demo"
    seed: int | None = None
    deploy: str | Path | None = None
    quiet: bool = False
    timeout_s: float = 900.0
    record: str | Path | None = None
    replay: str | Path | None = None
    realism: str | None = None  # ideal | realistic | harsh; None: the scenario's own (default realistic)
    closed_loop: bool = False  # the simulated vehicle flies the trigger's commands (issue 19)
    frames: int | None = None  # pings to simulate; None: the scenario's (closed loop: closed_loop_frames)
    # called with the run's BusWatch every 0.1 s (its ``session`` publishes: a test acting as the operator)
    on_tick: Any = None


def run_demo(opts: DemoOptions) -> dict[str, Any]:
    from .sensor_bridge.sim.loading import load_scenario

    scenario_arg = str(Path(opts.scenario).resolve()) if Path(opts.scenario).exists() else opts.scenario
    seed = opts.seed
    if opts.replay:  # the recording says which scenario and seed produced it: that is the ground truth
        from .sensor_bridge.recording import recording_metadata

        meta = recording_metadata(opts.replay)
        if "scenario" not in meta:
            raise ConfigError(f"{opts.replay}: not an flsight demo recording (no scenario in its metadata)")
        scenario_arg, seed = meta["scenario"], int(meta["seed"])
        realism = meta.get("realism") or None
    else:
        realism = opts.realism
    if realism is not None and realism not in REALISM_PRESETS:
        raise ConfigError(f"realism {realism!r}: one of {', '.join(REALISM_PRESETS)}")
    scenario = load_scenario(scenario_arg)
    seed = scenario.seed if seed is None else seed
    frames = opts.frames
    if opts.closed_loop and frames is None:
        frames = closed_loop_frames(scenario)
    if frames is not None:
        if opts.replay:
            raise ConfigError("--frames: a replay plays the recording's own frames")
        scenario = scenario.model_copy(update={"frames": int(frames)})
    flown = out_flown = None
    if opts.closed_loop:
        if opts.replay:
            raise ConfigError("--closed-loop: a replay's vehicle flew what it flew; simulate instead")
        out_flown = Path(opts.out) / "flown.jsonl"
        flown = out_flown
    from .sensor_bridge.sim.simulation import Simulation

    # the world the bridge simulates: its knobs and this seed's errors, for the report (never the bus)
    world = Simulation(scenario, seed=seed, realism=realism)
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    deploy = Path(opts.deploy) if opts.deploy else DEFAULT_DEPLOY
    # which services run (their settings are checked by run_lockstep, with the arguments added here)
    children = Launcher(deploy, host_router=False, on_line=lambda *_: None, validate=False).children
    extra: dict[str, list[str]] = {name: [] for name in children}
    if opts.replay:
        source = ["source:file", f"file:{Path(opts.replay).resolve()}"]
    else:
        source = ["source:sim", f"scenario:{scenario_arg}", f"seed:{seed}"]
        if realism is not None:
            source.append(f"realism:{realism}")
        if frames is not None:
            source.append(f"frames:{int(frames)}")
        if out_flown is not None:
            if out_flown.exists():
                out_flown.unlink()
            source += ["fly_commands:true", f"flown_log:{out_flown.resolve()}", *CLOSED_LOOP_BRIDGE]
    db_path = out / "map.sqlite"
    # a demo maps from scratch into fresh databases in its folder: same seed, same report
    for name, args in prepare_outputs(children, out).items():
        extra[name] += args
    from .sensor_bridge.sim.profiles import resolve_profile

    profile = resolve_profile(scenario.profile_spec())
    lever = "[" + ", ".join(repr(float(x)) for x in profile.lever_arm_m) + "]"
    for name in ("seafloor_mapper", "obstacle_tracker"):
        if name in extra:
            extra[name] += ["--cfg", f"sonar_lever_arm_m:{lever}"]
    if opts.closed_loop and "detection_trigger" in extra:
        # the vehicle flies: the survey resumes when it is back at the point it left, the inspection ends
        # on the camera's coverage (the open-loop demo's vehicle never arrives, so it returns at once)
        extra["detection_trigger"] += ["--cfg", "scenario.return_mode:position"]
    if "seafloor_mapper" in extra and world.realism.imaging.beam_support <= 1.0:
        # the ideal world's sonar is a hypothetical one whose beam stops at +-s/2: the mapper is told so
        extra["seafloor_mapper"] += ["--cfg", f"elevation_patterns:{{{profile.name}: {{shape: hard}}}}"]
    meta = {"scenario": scenario_arg, "seed": str(seed)}
    if realism is not None:
        meta["realism"] = realism
    run = run_lockstep(
        deploy,
        source,
        extra,
        out / "services.log",
        label=f"demo {scenario.name}",
        frames_expected=scenario.frames,
        timeout_s=opts.timeout_s,
        quiet=opts.quiet,
        record=opts.record,
        record_meta=meta,
        pace_also={"detection_trigger": ""} if opts.closed_loop else None,
        on_tick=opts.on_tick,
    )
    rec, launcher, consumers, completed = run.watch, run.launcher, run.consumers, run.completed
    keys = rec.keys
    duration = run.duration_s
    summary = build_summary(
        scenario, seed, rec, launcher, consumers, duration, completed, realism=realism, flown=flown
    )
    summary["stopped"] = run.stopped  # why an incomplete run ended (None when it completed)
    nees = summary["navigation"].pop("nees", None)  # per ping: for flsight evaluate, not the summary
    if nees is not None:
        (out / "nav_nees.json").write_text(json.dumps(nees) + "\n")
    if rec.health.get("navigation") is not None:  # pings answered at hold_max_s, before navigation passed
        stats = rec.health["navigation"].stats
        held = stats.get("states.held_out")
        summary["navigation"]["held_out_states"] = None if held is None else int(held)
        summary["navigation"]["fixes"] = {  # position fixes navigation took and refused
            k: int(stats.get(f"source.position.{k}", 0)) for k in ("accepted", "rejected")
        }
    summary["realism"] = world.realism.as_dict()
    summary["injected_errors"] = world.errors.as_dict()
    if "seafloor_mapper" in launcher.children and db_path.exists():
        summary.update(map_results(scenario, seed, db_path, out, rec, realism=realism))
    if "obstacle_tracker" in launcher.children and rec.health.get("obstacle_tracker"):
        summary["tracker"] = tracker_results(rec.health["obstacle_tracker"].stats)
        summary["tracker"]["fan_png"] = rec.fan.write(out / "fan.png", keys.vehicle_id)
        summary["tracker"]["fan_ping"] = rec.fan.best_seq
        argv = launcher.children["obstacle_tracker"].argv
        summary["tracker"].update(
            tracker_truth_results(scenario_arg, seed, realism, rec, argv, frames=frames, flown=flown)
        )
    if "detection_trigger" in launcher.children:
        trig = trigger_results(scenario, seed, rec, out, realism=realism)
        per_object = trig.pop("object_triggers")
        summary.update(trig)
        for o in summary.get("objects", []):
            o.update(per_object.get(o["id"], {}))
        if opts.closed_loop:
            from .inspection import inspection_results

            trig_argv = launcher.children["detection_trigger"].argv
            summary["inspection"] = inspection_results(
                truth_simulation(scenario, seed, realism, flown), rec, out, trig_argv
            )
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=False) + "\n")
    (out / "report.md").write_text(render_report(summary))
    if not opts.quiet:
        state = "completed" if completed else f"INCOMPLETE ({run.stopped})"
        print(f"demo {state} in {duration:.1f} s, realism {world.realism.preset}; report in {out}/")
    return summary


CLOSED_LOOP_BRIDGE = ["lockstep_lead_s:0.75", "command_delay_s:2.0"]
"""A closed-loop run's bridge: a command takes effect 2 s after its stamp, later than anything the
lockstep bridge sends ahead of the trigger (its window, 4 pings, and a 0.75 s lead: the slowest sensor,
a 4 Hz altimeter, plus its latency)."""


def closed_loop_frames(scenario: Any) -> int:
    """Pings for a closed-loop mission over ``scenario``: its own, and 150 s more per object (a goto, a
    pass or a pattern and the way back at survey speed), so that the survey is still flown to its end."""
    rate = scenario.frame_rate_hz or 10.0
    return int(scenario.frames + 150.0 * rate * len(scenario.objects))


def truth_simulation(scenario: Any, seed: int, realism: str | None, flown: Path | None = None):
    """The simulation the bridge ran, for the truth: with ``flown`` (a closed-loop run's log) it flies the
    commands the bridge's vehicle flew, so its trajectory and sensors are the bridge's."""
    from .sensor_bridge.sim.simulation import Simulation

    sim = Simulation(scenario, seed=seed, realism=realism)
    if flown is not None and Path(flown).exists():
        from .sensor_bridge.closed_loop import replay_flown

        replay_flown(sim, flown)
    return sim


def nav_accuracy(
    scenario: Any, seed: int, nav: dict[int, NavState], realism: str | None = None, flown: Path | None = None
) -> dict[str, Any]:
    """Navigated position against the simulator's true pose at each ping (``realism``: the world the
    bridge simulated, None the scenario's own). A state with a geodetic origin (set by the first position
    fix) is compared on the Earth: its (north, east) through its origin to WGS 84 and back into the
    scenario's NED through the scenario's ``origin`` (services.common.geodesy), so a fix's error counts;
    a state without one is compared in the local frame, its (0, 0) taken as the scenario's."""
    from .common.geodesy import GeoOrigin

    if not nav:
        return {"states": 0}
    sim = truth_simulation(scenario, seed, realism, flown)
    seqs = sorted(nav)
    stamps = np.array([nav[s].header.stamp_ns for s in seqs])
    truth = np.asarray(sim.true_state(np.array([sim.time_s(int(t)) for t in stamps])).position_ned)
    est = np.array([nav[s].position_ned_m for s in seqs])
    origins = [(nav[s].origin_lat_deg, nav[s].origin_lon_deg) for s in seqs]
    geo = np.array([o[0] is not None and o[1] is not None for o in origins])
    origin_error = None
    for o in sorted({o for o, g in zip(origins, geo, strict=True) if g}):
        rows = np.array([x == o for x in origins]) & geo
        lat, lon = GeoOrigin(*o).to_geodetic(est[rows, 0], est[rows, 1])
        n, e = sim.origin.to_local(lat, lon)
        est[rows, 0], est[rows, 1] = n, e
    if geo.any():  # how far the last state's origin (the first fix's) is from the scenario's
        origin_error = float(np.hypot(*sim.origin.to_local(*origins[int(np.flatnonzero(geo)[-1])])))
    valid = np.array([nav[s].valid for s in seqs])
    e2 = (est - truth)[:, :2]
    err = np.linalg.norm(e2, axis=1)
    # the horizontal NEES eᵀP⁻¹e of each valid state (NaN otherwise): flsight evaluate averages it over the
    # seeds at each ping for the consistency test (evaluate.nees_consistency)
    nees = np.full(len(seqs), np.nan)
    for k, s in enumerate(seqs):
        P = np.asarray(nav[s].position_covariance, float)[:2, :2]
        if valid[k] and np.all(np.isfinite(P)) and np.linalg.det(P) > 0.0:
            nees[k] = float(e2[k] @ np.linalg.solve(P, e2[k]))
    travelled = float(np.sum(np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1)))
    final = float(err[-1])
    return {
        "states": len(seqs),
        "valid_states": int(valid.sum()),
        "distance_travelled_m": round(travelled, 3),
        "final_position_error_m": round(final, 4),
        "max_position_error_m": round(float(err.max()), 4),
        "final_error_percent_of_distance": round(100.0 * final / travelled, 4) if travelled > 0 else None,
        "extrapolated_states": int(sum(nav[s].extrapolated for s in seqs)),
        "frame": "geodetic" if geo.all() else ("local" if not geo.any() else "mixed"),
        "origin_error_m": None if origin_error is None else round(origin_error, 4),
        "nees_mean": round(float(np.nanmean(nees)), 4) if np.isfinite(nees).any() else None,
        "nees": {"seq": [int(s) for s in seqs], "value": [None if not np.isfinite(v) else round(float(v), 5)
                                                           for v in nees]},
    }


def _inside_footprint(obj: Any, north: np.ndarray, east: np.ndarray, margin_m: float) -> np.ndarray:
    """Cells whose centre lies within an object's plan-view footprint (grown by ``margin_m``)."""
    import cv2

    if obj.footprint_radius_m is not None:
        d = np.hypot(north - obj.position_ned[0], east - obj.position_ned[1])
        return d <= obj.footprint_radius_m + margin_m
    poly = np.asarray(obj.footprint_polygon_ne, np.float32).reshape(-1, 1, 2)
    dist = np.array(
        [cv2.pointPolygonTest(poly, (float(n), float(e)), True) for n, e in zip(north, east, strict=True)]
    )
    return dist >= -margin_m


def object_top_face(tops: np.ndarray, band_m: float = 0.03) -> np.ndarray:
    """Which of an object's converged cell tops are its top face: those within ``band_m`` of their 95th
    percentile (a bool mask; all False for no tops)."""
    if not tops.size:
        return np.zeros(0, dtype=bool)
    return tops >= float(np.percentile(tops, 95)) - band_m


def object_top_height(tops: np.ndarray, band_m: float = 0.03) -> float | None:
    """An object's height from the converged tops of the map cells in its footprint: the median of its
    top face (:func:`object_top_face`), robust to a noisy cell at either end (the maximum would be biased
    up by the grid's confirmation tolerance)."""
    if not tops.size:
        return None
    return float(np.median(tops[object_top_face(tops, band_m)]))


def map_results(
    scenario: Any, seed: int, db_path: Path, out: Path, rec: BusWatch, realism: str | None = None
) -> dict[str, Any]:
    """The map the mapper left on disk, against the scene's objects; writes the height-map picture."""
    from .seafloor_mapper.export import render_height_map_png
    from .seafloor_mapper.products import trigger_markers
    from .seafloor_mapper.store import MapStore
    from .sensor_bridge.sim.simulation import Simulation

    with MapStore(db_path) as store:
        grid = store.load_grid()
    cells = grid.cells()
    truth = Simulation(scenario, seed=seed, realism=realism).ground_truth()
    objects = []
    for obj in truth.objects:
        inside = _inside_footprint(obj, cells.north, cells.east, 0.0)
        known = inside & np.isfinite(cells.top_height)
        tops = cells.top_height[known]
        est = object_top_height(tops)
        sigma = None
        if est is not None:  # the mapper's σ of the cells that make the height (its top face)
            face = cells.top_sigma[known][object_top_face(tops)]
            face = face[np.isfinite(face)]
            sigma = float(np.median(face)) if face.size else None
        objects.append(
            {
                "id": obj.id,
                "shape": obj.shape,
                "clutter": bool(obj.is_clutter),
                "true_height_m": round(float(obj.top_height_m), 4),
                "est_height_m": None if est is None else round(est, 4),
                "height_error_m": None if est is None else round(est - float(obj.top_height_m), 4),
                "est_height_sigma_m": None if sigma is None else round(sigma, 4),
            }
        )
    h = rec.health.get("seafloor_mapper")
    stats = h.stats if h else {}
    mapper = {
        "points": int(stats.get("points", 0)),
        "frames": int(stats.get("frames", 0)),
        "rejected_frames": int(stats.get("rejected_frames", 0)),
    }
    picture = None
    if grid.summary()["cells"]:
        values, extent, cell = grid.grid()
        track = np.array([m.position_ned_m[:2] for _, m in sorted(rec.nav.items())]) if rec.nav else None
        markers = [
            (float(o.position_ned[0]), float(o.position_ned[1]), o.id)
            for o in truth.objects
            if not o.is_clutter
        ]
        markers += trigger_markers(rec.triggers)
        render_height_map_png(
            out / "heightmap.png",
            values,
            extent,
            cell,
            track_ne=track,
            markers=markers,
            title=f"{scenario.name}: height above the seafloor",
        )
        picture = "heightmap.png"
    return {"objects": objects, "mapper": mapper, "height_map_png": picture}


def tracker_results(stats: dict[str, float]) -> dict[str, Any]:
    """The tracker's own figures (its health stats): both filters were run on the same detections."""

    def get(key: str) -> float | None:
        v = stats.get(key)
        return None if v is None else round(float(v), 4)

    return {
        "tracks_confirmed": int(stats.get("tracks_confirmed", 0)),
        "prediction_rmse_m": {
            "nav_aided": get("prediction_rmse_m.nav_aided"),
            "constant_velocity": get("prediction_rmse_m.constant_velocity"),
        },
        "prediction_updates": {
            "nav_aided": int(stats.get("prediction_updates.nav_aided", 0)),
            "constant_velocity": int(stats.get("prediction_updates.constant_velocity", 0)),
        },
        "flow_difference_px": {
            "median": get("flow_difference_px.median"),
            "p95": get("flow_difference_px.p95"),
            "n": int(stats.get("flow_difference_px.n", 0)),
        },
        # frames given up waiting for their state (the join overflowed): pings the figures lack
        "frames_without_state": int(stats.get("frames_without_state", 0)),
    }


def tracker_truth_results(
    scenario_arg: str,
    seed: int,
    realism: str | None,
    rec: BusWatch,
    tracker_argv: list[str],
    frames: int | None = None,
    flown: Path | None = None,
) -> dict[str, Any]:
    """The tracker against the simulator's per-ping echo truth (issue 16 item 1; definitions in
    :mod:`services.tracker_truth`): the tracker's pipeline replayed on the frames the bridge simulated
    (re-rendered, the same bytes) and the navigation states this run published, with the settings the
    tracker process parsed from ``tracker_argv`` (its command line); ``replay`` says whether the replay
    reproduced the live tracker's own figures (its health stats)."""
    from .common.entry import parse_settings
    from .obstacle_tracker.service import TrackerSettings
    from .sensor_bridge.sources import SimSource
    from .tracker_truth import ImageGeometry, Replay, TruthScorer, replay_tracker, tracks_at_ping

    settings = parse_settings("obstacle_tracker", TrackerSettings, tracker_argv[3:])
    src = SimSource(scenario_arg, seed=seed, realism=realism, frames=frames)
    sim = src.sim
    if flown is not None and Path(flown).exists():  # the vehicle flew the trigger's commands
        from .sensor_bridge.closed_loop import replay_flown

        replay_flown(sim, flown)
    frames: dict[int, Any] = {}

    def pings():
        for topic, m in src.messages():
            if topic == "sonar/frame" and m.header.seq in rec.nav:  # a frame the live tracker paired
                frames[m.header.seq] = m
                yield m, rec.nav[m.header.seq]

    cfg = settings.tracker
    models = (cfg.model, "constant_velocity" if cfg.model == "nav_aided" else "nav_aided")
    replay, scorer = Replay(), None
    for seq, steps in replay_tracker(settings, pings(), replay):
        f = frames.pop(seq)
        if scorer is None:
            az = tuple(map(float, f.azimuths_rad))
            geometry = ImageGeometry(f.range_min_m, f.range_max_m, f.n_ranges, az, f.rx_beamwidth_rad)
            scorer = TruthScorer(models, cfg.model, geometry)
        yaw_rate = float(sim.true_state(np.array([sim.time_s(f.header.stamp_ns)])).euler_rates[0, 2])
        scorer.add(seq, sim.truth(seq), yaw_rate, {m: tracks_at_ping(st) for m, st in steps.items()})
        frames.clear()
    h = rec.health.get("obstacle_tracker")
    live = h.stats if h else {}
    replayed = {
        "tracks_confirmed": len(replay.confirmed_ids.get(cfg.model, ())),
        **{f"prediction_updates.{m}": replay.prediction_updates.get(m, 0) for m in models},
    }
    live_figures = {k: int(live.get(k, -1)) for k in replayed}
    result = scorer.result() if scorer is not None else {"objects": [], "false_tracks": None}
    result["replay"] = {
        "matches_live": replayed == live_figures,
        "replayed": replayed,
        "live": live_figures,
        "refused_pings": replay.refused_pings,
    }
    return result


def trigger_results(
    scenario: Any, seed: int, rec: BusWatch, out: Path, realism: str | None = None
) -> dict[str, Any]:
    """Triggers as published, matched to the scene's objects: one trigger per object is the contract."""
    from .sensor_bridge.sim.simulation import Simulation

    truth = Simulation(scenario, seed=seed, realism=realism).ground_truth()
    raised = [t for t in rec.triggers if t.revision == 0]
    latest: dict[str, InspectionTrigger] = {}
    for t in rec.triggers:
        if t.trigger_id not in latest or t.revision >= latest[t.trigger_id].revision:
            latest[t.trigger_id] = t
    (out / "triggers.json").write_text(json.dumps(trigger_records(rec.triggers), indent=2) + "\n")
    matched: dict[str, tuple[str, float]] = {}  # trigger id -> (object id, distance)
    objects = [o for o in truth.objects]
    for tid, t in latest.items():
        best = min(
            objects, key=lambda o: np.hypot(*(t.position_ned_m[:2] - o.position_ned[:2])), default=None
        )
        if best is None:
            continue
        d = float(np.hypot(*(t.position_ned_m[:2] - best.position_ned[:2])))
        reach = (best.footprint_radius_m or 0.5 * max(best.dimensions.get("length_m", 1.0), 1.0)) + 1.0
        if d <= reach:
            matched[tid] = (best.id, d)
    per_object = {}
    for o in objects:
        hits = [(tid, d) for tid, (oid, d) in matched.items() if oid == o.id]
        per_object[o.id] = {
            "triggered": bool(hits),
            "trigger_count": len(hits),
            "trigger_position_error_m": round(min(d for _, d in hits), 4) if hits else None,
        }
    false_triggers = [tid for tid in latest if tid not in matched]
    return {
        "triggers": {"raised": len(raised), "events": len(rec.triggers)},
        "false_triggers": len(false_triggers),
        "object_triggers": per_object,
    }


def build_summary(
    scenario: Any,
    seed: int,
    rec: BusWatch,
    launcher: Launcher,
    consumers: dict[str, str],
    duration: float,
    completed: bool,
    realism: str | None = None,
    flown: Path | None = None,
) -> dict[str, Any]:
    services = {}
    for name in launcher.children:
        h = rec.health.get(name)
        services[name] = {
            "restarts": launcher.children[name].restarts,
            "rejected_messages": h.rejected_total if h else None,
            "rejected_by_reason": dict(h.rejected) if h else None,
            "shed_frames": sum(h.shed.values()) if h else None,
            "handler_errors": h.handler_errors if h else None,
        }
        if name in launcher.failed:
            services[name]["failed"] = launcher.failed[name]
    missing = {}
    for name, issue in MISSING_ISSUES.items():
        if name in launcher.missing or not service_available(name):
            missing[name] = f"not implemented yet, {issue}"
    for name, reason in launcher.failed.items():
        missing[name] = f"exited on a configuration error, not restarted: {reason}"
    return {
        "scenario": scenario.name,
        "seed": seed,
        "frames": scenario.frames,
        "duration_s": round(duration, 2),
        "completed": completed,
        "services": services,
        "missing_services": missing,
        "navigation": nav_accuracy(scenario, seed, rec.nav, realism, flown),
    }


def _realism_lines(s: dict[str, Any]) -> list[str]:
    """The world the run was judged in: its preset and the errors this seed injected."""
    r, errors = s.get("realism"), s.get("injected_errors")
    if r is None:
        return []
    over = f" (knobs set by the scenario: {', '.join(r['overridden'])})" if r.get("overridden") else ""
    lines = ["", f"## Realism: {r['preset']}{over}", ""]
    if not errors:
        return lines
    lines += [
        f"Errors injected for seed {s['seed']}: the simulator used them, the stack was told the nominal "
        "values (sim/realism.py).",
        "",
        "| error | value |",
        "|---|---|",
    ]

    def shown(x: float) -> str:
        return f"{x:+g}" if x else "0"  # (a zero spread draws -0.0 as often as 0.0)

    for k, v in errors.items():
        lines.append(f"| {k} | {', '.join(map(shown, v)) if isinstance(v, list) else shown(v)} |")
    return lines


def _tracker_truth_lines(t: dict[str, Any]) -> list[str]:
    """The tracker against the true echoes (``tracker_truth_results``): a table per object (the low
    clutter summed in one line), false tracks, prediction against the true echo centroid."""
    if "prediction_rmse_truth_m" not in t:
        return []

    def m(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.3f}"

    lines = [
        "",
        "### Against the true echoes (simulator truth; services/tracker_truth.py)",
        "",
        "Prediction RMS against the true echo centroid, and (point) against the true image of the world "
        "point under the track.",
        "",
        "| object | in view (pings) | tracked (pings) | track ids | prediction nav-aided (m) | "
        "constant velocity (m) | point: nav-aided (m) | constant velocity (m) | echo extent (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    clutter = [o for o in t["objects"] if o.get("clutter")]
    for o in t["objects"]:
        if o.get("clutter"):
            continue
        share = "" if o["tracked_share"] is None else f" ({100 * o['tracked_share']:.0f} %)"
        rm, rp_o = o["prediction_rmse_m"], o["prediction_rmse_point_m"]
        lines.append(
            f"| {o['id']} | {o['in_view_pings']} | {o['tracked_pings']}{share} | {len(o['track_ids'])} | "
            f"{m(rm['nav_aided'])} | {m(rm['constant_velocity'])} | {m(rp_o['nav_aided'])} | "
            f"{m(rp_o['constant_velocity'])} | {m(o.get('echo_extent_m'))} |"
        )
    if clutter:
        seen = [o for o in clutter if o["in_view_pings"]]
        tracked, viewed = sum(o["tracked_pings"] for o in seen), sum(o["in_view_pings"] for o in seen)
        lines += [
            "",
            f"Low clutter: {len(seen)} objects in view on {viewed} object-pings, tracked on {tracked}; "
            f"{sum(1 for o in seen if o['track_ids'])} of them by some track "
            "(per object in summary.json).",
        ]
    rm, ratio, pairs = t["prediction_rmse_truth_m"], t["prediction_ratio_truth"], t["prediction_pairs_truth"]
    rp = t.get("replay", {})
    pt, ptr = t["prediction_rmse_truth_point_m"], t["prediction_ratio_truth_point"]
    false, conf = t["false_tracks_by_model"], t["confirmed_tracks_by_model"]
    lines += [
        "",
        f"- false tracks (confirmed, on an object on under half their confirmed pings): nav-aided "
        f"{false.get('nav_aided')} of {conf.get('nav_aided')}, constant velocity "
        f"{false.get('constant_velocity')} of {conf.get('constant_velocity')}; the published tracks' "
        f"{t['false_tracks_per_600_pings']} per 600 pings",
        f"- one-ping-ahead prediction against the true echo centroid, whole pass: nav-aided "
        f"{m(rm['nav_aided'])} m ({pairs['nav_aided']}), constant velocity {m(rm['constant_velocity'])} m "
        f"({pairs['constant_velocity']}), ratio {m(ratio['nav_aided_over_constant_velocity'])}",
        f"- in turns (|yaw rate| > 2°/s, {t['turning_pings']} of {t['truth_pings']} pings): nav-aided "
        f"{m(rm['nav_aided_turning'])} m ({pairs['nav_aided_turning']}), constant velocity "
        f"{m(rm['constant_velocity_turning'])} m ({pairs['constant_velocity_turning']}), ratio "
        f"{m(ratio['nav_aided_over_constant_velocity_turning'])}",
        f"- the same predictions against the true image of the world point under each track's previous "
        f"state (no offset from the centroid): whole pass nav-aided {m(pt['nav_aided'])} m, constant "
        f"velocity {m(pt['constant_velocity'])} m, ratio {m(ptr['nav_aided_over_constant_velocity'])}; "
        f"in turns {m(pt['nav_aided_turning'])} m against {m(pt['constant_velocity_turning'])} m, ratio "
        f"{m(ptr['nav_aided_over_constant_velocity_turning'])}",
        "- scored on a replay of the tracker's pipeline on the same frames and navigation states, which "
        + (
            "reproduces the live tracker's figures"
            if rp.get("matches_live")
            else f"does NOT reproduce the live tracker's: {rp.get('replayed')} against {rp.get('live')}"
        ),
    ]
    return lines


def _inspection_lines(i: dict[str, Any]) -> list[str]:
    """The closed loop (services/inspection.py): a timeline and the truth per trigger served, the mission."""
    cam, m = i["camera"], i["mission"]

    def f(v: Any, nd: int = 1) -> str:
        return "–" if v is None else f"{v:.{nd}f}" if isinstance(v, float) else str(v)

    lines = [
        "",
        "## Approach and inspect (closed loop)",
        "",
        f"The vehicle flew the trigger's commands. Camera: {cam['fov_along_deg']:g}° × "
        f"{cam['fov_across_deg']:g}° field of view, {cam['visibility_m']:g} m visibility; an inspection "
        f"ends when navigation's estimate of the coverage reaches {i['coverage_target']:.0%}. Times in s "
        "after the start.",
        "",
        "| trigger | object | detected | approach | arrived | inspected | back on line | ended "
        "| true coverage | height before → after (true) | return error (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in i["triggers"]:
        before, after = f(e.get("height_before_m"), 2), f(e.get("height_after_m"), 2)
        cov = e.get("camera_coverage")
        lines.append(
            f"| {e['trigger_id']} | {e.get('object_id') or 'none'} | {f(e.get('detected_s'))} | "
            f"{f(e.get('approach_s'))} | {f(e.get('arrived_s'))} | {f(e.get('inspected_s'))} | "
            f"{f(e.get('back_on_line_s'))} | {e.get('end') or 'not ended'} | "
            f"{'–' if cov is None else f'{cov:.0%}'} | {before} → {after} ({f(e.get('true_height_m'), 2)}) | "
            f"{f(e.get('return_distance_m'), 2)} |"
        )
    lines += [
        "",
        f"- inspections: {f(m['inspection_time_s'])} s, {f(m['inspection_distance_m'])} m flown; survey "
        f"line not reached by the end: {f(m['survey_not_flown_m'])} m, skipped by rejoining ahead: "
        f"{f(m.get('survey_skipped_m'))} m (completed: {m['survey_completed']})",
        f"- false inspections: {i['false_inspections']}; commands {m['commands']} "
        f"({m['commands_flown']} flown, {m['commands_late']} late)",
        f"- lowest altitude {f(m['min_altitude_m'], 2)} m (limit {m['min_altitude_limit_m']} m); least "
        f"clearance over an object's top {f(m['min_clearance_over_objects_m'], 2)} m",
    ]
    return lines


def render_report(s: dict[str, Any]) -> str:
    nav = s["navigation"]
    lines = [
        f"# flsight demo: {s['scenario']} (seed {s['seed']})",
        "",
        f"{s['frames']} frames in {s['duration_s']} s; run "
        f"{'completed' if s['completed'] else 'INCOMPLETE'}"
        f"{'' if s['completed'] or not s.get('stopped') else ': ' + str(s['stopped'])}.",
        *_realism_lines(s),
        "",
        "## Services",
        "",
        "| service | restarts | rejected | shed frames |",
        "|---|---|---|---|",
    ]
    for name, v in s["services"].items():
        lines.append(f"| {name} | {v['restarts']} | {v['rejected_messages']} | {v['shed_frames']} |")
    if s["missing_services"]:
        lines += [
            "",
            "Not in this run: "
            + ", ".join(f"{k} ({' '.join(v.split())})" for k, v in s["missing_services"].items())
            + ".",
        ]
    if "objects" in s:
        lines += [
            "",
            "## Objects: true against mapped height",
            "",
            "| object | shape | true height (m) | mapped height (m) | its σ (m) | error (m) | trigger |",
            "|---|---|---|---|---|---|---|",
        ]
        clutter = [o for o in s["objects"] if o.get("clutter")]
        for o in s["objects"]:
            if o.get("clutter"):
                continue
            est = "not seen" if o["est_height_m"] is None else f"{o['est_height_m']:.3f}"
            err = "" if o["height_error_m"] is None else f"{o['height_error_m']:+.3f}"
            sig = "" if o.get("est_height_sigma_m") is None else f"{o['est_height_sigma_m']:.3f}"
            if "triggered" not in o:
                trig = "n/a"
            elif o["triggered"]:
                trig = f"yes, {o['trigger_position_error_m']:.2f} m off" + (
                    f" ({o['trigger_count']} triggers!)" if o["trigger_count"] > 1 else ""
                )
            else:
                trig = "no"
            shape = o["shape"] + (" (clutter)" if o.get("clutter") else "")
            true = f"{o['true_height_m']:.3f}"
            lines.append(f"| {o['id']} | {shape} | {true} | {est} | {sig} | {err} | {trig} |")
        scored = [
            o
            for o in s["objects"]
            if not o.get("clutter") and o["height_error_m"] is not None and o.get("est_height_sigma_m")
        ]
        if scored:
            within = sum(abs(o["height_error_m"]) <= 2 * o["est_height_sigma_m"] for o in scored)
            lines += [
                "",
                f"Height errors within 2σ: {within} of {len(scored)}. The σ is the mapper's, propagated from "
                "navigation's altitude σ, the attitude and tilt σ it is configured with and the range cell "
                "(services/common/geometry.py height_sigma); a bias of the extraction (a beam's tails) is "
                "not in it.",
            ]
        if clutter:
            top = max(o["true_height_m"] for o in clutter)
            hit = [o["id"] for o in clutter if o.get("triggered")]
            lines += [
                "",
                f"Low clutter: {len(clutter)} objects up to {top:.3f} m high; triggered: "
                + (", ".join(hit) if hit else "none")
                + " (per object in summary.json).",
            ]
        if "false_triggers" in s:
            lines += [
                "",
                f"Triggers raised: {s['triggers']['raised']} ({s['triggers']['events']} events with "
                f"revisions); false triggers: {s['false_triggers']}. The list is in triggers.json.",
            ]
        m = s["mapper"]
        lines += [
            "",
            f"Mapper: {m['points']} points from {m['frames']} frames ({m['rejected_frames']} rejected).",
        ]
        if s.get("height_map_png"):
            lines += ["", f"![height map]({s['height_map_png']})"]
    if "tracker" in s:
        t = s["tracker"]
        rm, up, fd = t["prediction_rmse_m"], t["prediction_updates"], t["flow_difference_px"]
        lines += [
            "",
            "## Obstacle tracker",
            "",
            f"- confirmed tracks: {t['tracks_confirmed']}",
            f"- one-ping-ahead prediction RMS on the same detections: navigation-aided {rm['nav_aided']} m "
            f"({up['nav_aided']} updates), constant velocity {rm['constant_velocity']} m "
            f"({up['constant_velocity']} updates)",
            f"- theoretical against observed flow: median {fd['median']} px, 95th percentile {fd['p95']} px "
            f"({fd['n']} matches)",
        ]
        lines += _tracker_truth_lines(t)
        if t.get("fan_png"):
            lines += [
                "",
                f"Ping {t['fan_ping']}, the one with the most confirmed tracks: detections (yellow), "
                "navigation-aided tracks (green), constant-velocity tracks (blue), theoretical (cyan) and "
                "observed (magenta) flow, magnified.",
                "",
                f"![sonar fan with tracks]({t['fan_png']})",
            ]
    if "inspection" in s:
        lines += _inspection_lines(s["inspection"])
    lines += ["", "## Navigation (against ground truth)", ""]
    if nav.get("states"):
        pct = nav["final_error_percent_of_distance"]
        lines += [
            f"- states: {nav['states']} ({nav['valid_states']} valid, "
            f"{nav['extrapolated_states']} extrapolated)",
            f"- distance travelled: {nav['distance_travelled_m']} m",
            f"- final horizontal error: {nav['final_position_error_m']} m"
            + (f" ({pct} % of distance)" if pct is not None and not math.isnan(pct) else ""),
            f"- largest horizontal error: {nav['max_position_error_m']} m",
        ]
        if nav.get("origin_error_m") is not None:
            lines.append(
                f"- compared on the Earth ({nav['frame']}): the origin from the first fix is "
                f"{nav['origin_error_m']} m from the scenario's"
            )
    else:
        lines.append("- no navigation states were received")
    return "\n".join(lines) + "\n"
