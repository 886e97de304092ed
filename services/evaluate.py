"""``flsight evaluate``: the demo over a grid of scenarios, seeds and realism; the benchmark of record.

Each run is one ``flsight demo`` (the lockstep run through every service as its own process over Zenoh on
loopback) in a process of its own, with its own folder ``DIR/runs/<scenario>-<realism>-s<seed>/`` (report,
map, trigger and navigation databases, services log), its own Zenoh port (the demo picks a free one) and
its own dive id: nothing is shared between runs, so ``--jobs N`` runs N of them at once. A run that fails
(a crash, a timeout, a service that could not start) is a row with ``completed`` false and its error, never
the end of the evaluation.

``DIR/results.csv`` has one row per run: every figure of the run's ``summary.json`` flattened (nested keys
joined with ``.``), the per-object height and trigger figures aggregated (``heights.*``, ``triggers.*``,
``clutter.*``; the tracker's per-object truth figures as ``tracker.coverage.*``) and the errors the
seed injected (``injected_errors.*``). ``DIR/report.md`` has a table per scenario and realism: for each
figure the mean over the completed runs, the worst value and the seed that gave it ("worst" by each
figure: the largest error, the most false triggers, the fewest objects triggered; a tie goes to the
lowest seed). Accuracy floors are met on the worst seed, not the best.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError

from .sensor_bridge.sim.realism import PRESETS as REALISM_PRESETS

__all__ = [
    "EvaluateOptions",
    "EvaluateResult",
    "RunSpec",
    "FIGURES",
    "parse_seeds",
    "parse_realism",
    "resolve_scenarios",
    "flatten_summary",
    "object_figures",
    "tracker_object_figures",
    "aggregate",
    "render_evaluation_report",
    "nees_band",
    "nees_consistency",
    "NeesConsistency",
    "write_results_csv",
    "read_results_csv",
    "run_evaluate",
]

REPO = Path(__file__).resolve().parents[1]
PRESETS = tuple(REALISM_PRESETS)  # ideal, realistic, harsh (sim/realism.py)
IDENTITY = ["run_id", "scenario", "realism", "seed", "completed", "error", "frames", "duration_s"]

# (column, label, which way is worse): "max" the largest, "min" the smallest, "abs" the largest magnitude
FIGURES: list[tuple[str, str, str]] = [
    ("heights.mean_abs_error_m", "height error, mean abs over objects (m)", "max"),
    ("heights.worst_abs_error_m", "height error, worst object abs (m)", "max"),
    ("heights.mean_error_m", "height error, mean signed (m)", "abs"),
    ("heights.share_within_2sigma", "height errors within 2σ of the mapper's σ (share)", "min"),
    ("heights.not_seen", "objects not mapped", "max"),
    ("triggers.objects_triggered", "objects triggered", "min"),
    ("triggers.objects_missed", "objects missed", "max"),
    ("triggers.objects_multiple", "objects triggered more than once", "max"),
    ("false_triggers", "false triggers", "max"),
    ("clutter.triggered", "clutter objects triggered", "max"),
    ("triggers.position_error_mean_m", "trigger position error, mean (m)", "max"),
    ("tracker.prediction_rmse_m.nav_aided", "tracker prediction RMSE, nav-aided (m)", "max"),
    ("tracker.prediction_rmse_m.constant_velocity", "tracker prediction RMSE, constant velocity (m)", "max"),
    ("tracker.prediction_rmse_truth_m.nav_aided", "tracker prediction vs true echo, nav-aided (m)", "max"),
    (
        "tracker.prediction_rmse_truth_m.constant_velocity",
        "tracker prediction vs true echo, constant velocity (m)",
        "max",
    ),
    (
        "tracker.prediction_ratio_truth.nav_aided_over_constant_velocity",
        "tracker prediction vs true echo, nav-aided / constant velocity",
        "max",
    ),
    (
        "tracker.prediction_rmse_truth_m.nav_aided_turning",
        "tracker prediction vs true echo in turns, nav-aided (m)",
        "max",
    ),
    (
        "tracker.prediction_rmse_truth_m.constant_velocity_turning",
        "tracker prediction vs true echo in turns, constant velocity (m)",
        "max",
    ),
    (
        "tracker.prediction_ratio_truth.nav_aided_over_constant_velocity_turning",
        "tracker prediction vs true echo in turns, nav-aided / constant velocity",
        "max",
    ),
    (
        "tracker.prediction_rmse_truth_point_m.nav_aided",
        "tracker prediction vs true point, nav-aided (m)",
        "max",
    ),
    (
        "tracker.prediction_rmse_truth_point_m.constant_velocity",
        "tracker prediction vs true point, constant velocity (m)",
        "max",
    ),
    (
        "tracker.prediction_ratio_truth_point.nav_aided_over_constant_velocity",
        "tracker prediction vs true point, nav-aided / constant velocity",
        "max",
    ),
    (
        "tracker.prediction_ratio_truth_point.nav_aided_over_constant_velocity_turning",
        "tracker prediction vs true point in turns, nav-aided / constant velocity",
        "max",
    ),
    ("tracker.false_tracks", "tracker false tracks (confirmed, on no object)", "max"),
    ("tracker.false_tracks_per_600_pings", "tracker false tracks per 600 pings", "max"),
    ("tracker.coverage.worst_tracked_share", "tracker coverage, worst object's tracked share", "min"),
    ("tracker.coverage.most_track_ids", "tracker coverage, most track ids on one object", "max"),
    ("tracker.coverage.objects_failing", "tracker coverage, objects below the floor", "max"),
    ("tracker.flow_difference_px.median", "flow difference, median (px)", "max"),
    ("tracker.flow_difference_px.p95", "flow difference, 95th percentile (px)", "max"),
    ("inspection.floors.objects_inspected", "closed loop: objects >= 0.2 m inspected to 90 %", "min"),
    ("inspection.floors.worst_object_coverage", "closed loop: worst object's camera coverage", "min"),
    ("inspection.floors.worst_return_distance_m", "closed loop: farthest return from the line (m)", "max"),
    ("inspection.floors.not_back_on_line", "closed loop: inspections never back on the line", "max"),
    ("inspection.false_inspections", "closed loop: false inspections", "max"),
    ("inspection.floors.heights_worse_after", "closed loop: heights worse after inspection", "max"),
    ("inspection.mission.inspection_time_s", "closed loop: time in inspections (s)", "max"),
    ("inspection.mission.survey_not_flown_m", "closed loop: survey not flown by the end (m)", "max"),
    ("inspection.mission.min_altitude_m", "closed loop: lowest true altitude (m)", "min"),
    ("inspection.mission.min_clearance_over_objects_m", "closed loop: least clearance over tops (m)", "min"),
    ("navigation.final_position_error_m", "navigation final horizontal error (m)", "max"),
    ("navigation.max_position_error_m", "navigation largest horizontal error (m)", "max"),
    ("navigation.final_error_percent_of_distance", "navigation final error (% of distance)", "max"),
    ("navigation.origin_error_m", "navigation origin from the first fix, off by (m)", "max"),
    ("duration_s", "run duration (s)", "max"),
]
_AXES = ("x", "y", "z")


# ------------------------------------------------------------------------------------------ the grid


def parse_seeds(text: str) -> list[int]:
    """``"1-10"``, ``"3"``, ``"1,4,7"`` or a mix (``"1-3,7"``): the seeds in the order given, once each."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", part) or re.fullmatch(r"(\d+)", part)
        if m is None:
            raise ConfigError(f"seeds {text!r}: {part!r} is not a seed (N) or a range (A-B)")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.lastindex == 2 else lo
        if hi < lo:
            raise ConfigError(f"seeds {text!r}: range {part!r} runs backwards")
        if hi - lo >= 100_000:
            raise ConfigError(f"seeds {text!r}: range {part!r} is too long")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    return seeds


def parse_realism(text: str | None) -> list[str | None]:
    """Presets, comma-separated; None (or empty): each scenario's own realism."""
    if text is None or not str(text).strip():
        return [None]
    out: list[str | None] = []
    for part in str(text).split(","):
        part = part.strip()
        if part not in PRESETS:
            raise ConfigError(f"realism {text!r}: {part!r} is not one of {', '.join(PRESETS)}")
        if part not in out:
            out.append(part)
    return out


def _label(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "scenario"


def resolve_scenarios(text: str) -> list[tuple[str, str, str]]:
    """``all`` (every shipped scenario) or comma-separated names / YAML paths, each checked now:
    ``(label, argument for the demo, preset of the scenario's own realism)``."""
    from .sensor_bridge.sim.loading import list_scenarios, load_scenario
    from .sensor_bridge.sim.realism import resolve_realism

    parts = list_scenarios() if str(text).strip() == "all" else [p.strip() for p in str(text).split(",")]
    out: list[tuple[str, str, str]] = []
    for part in parts:
        if not part:
            raise ConfigError(f"scenarios {text!r}: an empty name")
        arg = str(Path(part).resolve()) if Path(part).exists() else part
        scenario = load_scenario(arg)  # a bad name or file refuses the evaluation before any run
        label = _label(scenario.name)
        if any(label == o[0] for o in out):
            raise ConfigError(f"scenarios {text!r}: two scenarios are named {scenario.name!r}")
        out.append((label, arg, resolve_realism(scenario.realism).preset))
    return out


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid."""

    scenario: str  # label (the scenario's name)
    scenario_arg: str  # shipped name or absolute YAML path
    realism: str | None  # the preset asked for; None: the scenario's own
    realism_label: str  # the preset in force
    seed: int

    @property
    def run_id(self) -> str:
        return f"{self.scenario}-{self.realism_label}-s{self.seed}"


# ------------------------------------------------------------------------------------------ one row


def _num(v: Any) -> float | int | None:
    """A figure as a number: None for absent / empty / not a number (CSV text is parsed)."""
    if v is None or isinstance(v, bool):
        return None if v is None else int(v)
    if isinstance(v, int | float):
        return None if isinstance(v, float) and math.isnan(v) else v
    s = str(v).strip()
    if not s or s.lower() in ("none", "nan"):
        return None
    if s in ("True", "False", "true", "false"):
        return int(s.lower() == "true")
    try:
        return int(s)
    except ValueError:
        try:
            f = float(s)
        except ValueError:
            return None
        return None if math.isnan(f) else f


def _truthy(v: Any) -> bool:
    return v is True or str(v).strip().lower() in ("true", "1")


def object_figures(objects: Sequence[dict[str, Any]] | None) -> dict[str, Any]:
    """The per-object results of a demo aggregated: heights over the real objects (not clutter), which
    were triggered, missed or triggered twice, and how many clutter objects were triggered."""
    if objects is None:
        return {}
    real = [o for o in objects if not o.get("clutter")]
    clutter = [o for o in objects if o.get("clutter")]
    errs = [(o["id"], float(o["height_error_m"])) for o in real if o.get("height_error_m") is not None]
    row: dict[str, Any] = {
        "heights.objects": len(real),
        "heights.seen": len(errs),
        "heights.not_seen": len(real) - len(errs),
        "heights.mean_abs_error_m": _round(sum(abs(e) for _, e in errs) / len(errs)) if errs else None,
        "heights.mean_error_m": _round(sum(e for _, e in errs) / len(errs)) if errs else None,
        "heights.worst_abs_error_m": None,
        "heights.worst_object": None,
    }
    if errs:
        wid, we = max(errs, key=lambda x: abs(x[1]))
        row["heights.worst_abs_error_m"] = _round(abs(we))
        row["heights.worst_object"] = wid
    sig = [o for o in real if o.get("height_error_m") is not None and o.get("est_height_sigma_m")]
    row["heights.share_within_2sigma"] = (
        _round(sum(abs(o["height_error_m"]) <= 2 * o["est_height_sigma_m"] for o in sig) / len(sig))
        if sig
        else None
    )
    if any("triggered" in o for o in objects):
        hit = [o for o in real if o.get("triggered")]
        pos = [
            float(o["trigger_position_error_m"]) for o in hit if o.get("trigger_position_error_m") is not None
        ]
        row.update(
            {
                "triggers.objects_triggered": len(hit),
                "triggers.objects_missed": len(real) - len(hit),
                "triggers.missed_objects": ";".join(o["id"] for o in real if not o.get("triggered")),
                "triggers.objects_multiple": sum(int(o.get("trigger_count", 0)) > 1 for o in real),
                "triggers.position_error_mean_m": _round(sum(pos) / len(pos)) if pos else None,
                "clutter.objects": len(clutter),
                "clutter.triggered": sum(bool(o.get("triggered")) for o in clutter),
            }
        )
    return row


COVERAGE_MIN_IN_VIEW_PINGS = 20
"""Issue 16's coverage floor applies to an object in view for at least this many pings..."""
COVERAGE_MIN_TRACKED_SHARE = 0.8
"""...tracked on at least this share of them..."""
COVERAGE_MAX_TRACK_IDS = 3
"""...by at most this many track ids."""


def tracker_object_figures(objects: Sequence[dict[str, Any]] | None) -> dict[str, Any]:
    """The tracker's per-object truth figures (``tracker.objects``, services/tracker_truth.py)
    aggregated over the real objects (not clutter) in view for ``COVERAGE_MIN_IN_VIEW_PINGS`` pings or
    more: the worst tracked share and its object, the most track ids on one object, and how many miss
    issue 16's floor (tracked share below ``COVERAGE_MIN_TRACKED_SHARE`` or more than
    ``COVERAGE_MAX_TRACK_IDS`` ids)."""
    if objects is None:
        return {}
    judged = [
        o
        for o in objects
        if not o.get("clutter") and int(o.get("in_view_pings", 0)) >= COVERAGE_MIN_IN_VIEW_PINGS
    ]
    row: dict[str, Any] = {"tracker.coverage.objects": len(judged)}
    if not judged:
        return row
    share = [(o["id"], int(o["tracked_pings"]) / int(o["in_view_pings"])) for o in judged]
    wid, worst = min(share, key=lambda x: x[1])
    failing = [
        o["id"]
        for o, (_, sh) in zip(judged, share, strict=True)
        if sh < COVERAGE_MIN_TRACKED_SHARE or len(o.get("track_ids", [])) > COVERAGE_MAX_TRACK_IDS
    ]
    row.update(
        {
            "tracker.coverage.worst_tracked_share": _round(worst),
            "tracker.coverage.worst_object": wid,
            "tracker.coverage.most_track_ids": max(len(o.get("track_ids", [])) for o in judged),
            "tracker.coverage.objects_failing": len(failing),
            "tracker.coverage.failing_objects": ";".join(failing),
        }
    )
    return row


def _round(v: float) -> float:
    return round(float(v), 6)


def flatten_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """Every figure of a demo's summary, one column each (nested keys joined with ``.``; a list of numbers
    one column per element; pictures left out), the objects aggregated by :func:`object_figures`."""
    row: dict[str, Any] = {}

    def walk(key: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(f"{key}.{k}" if key else str(k), x)
        elif isinstance(v, list | tuple):
            if v and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
                names = _AXES if len(v) == 3 else [str(i) for i in range(len(v))]
                for n, x in zip(names, v, strict=False):
                    row[f"{key}.{n}"] = x
            elif all(isinstance(x, str) for x in v):
                row[key] = ";".join(v)
        elif key.endswith("_png"):
            return
        else:
            row[key] = _round(v) if isinstance(v, float) else v

    for key, value in summary.items():
        if key == "objects":
            continue
        if key == "realism":  # the knobs follow from the preset; a scenario's own settings are named
            row["realism.preset"] = value.get("preset")
            row["realism.overridden"] = ";".join(value.get("overridden", []))
            continue
        if key == "missing_services":
            row[key] = "; ".join(f"{k}: {' '.join(str(v).split())}" for k, v in value.items())
            continue
        walk(key, value)
    row.update(object_figures(summary.get("objects")))
    tracker = summary.get("tracker")
    row.update(tracker_object_figures(tracker.get("objects") if isinstance(tracker, dict) else None))
    return row


def _failure(summary: dict[str, Any] | None, rc: int | None, log_tail: str) -> str:
    if summary is None:
        return f"no summary (exit {rc}): {log_tail}".strip()
    if summary.get("completed"):
        return ""
    why = [f"{k}: {' '.join(str(v).split())}" for k, v in summary.get("missing_services", {}).items()]
    why += [f"{n} failed: {v['failed']}" for n, v in summary.get("services", {}).items() if v.get("failed")]
    return "incomplete" + (" (" + "; ".join(why) + ")" if why else "") + f", exit {rc}"


def _log_tail(path: Path, n: int = 6) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return " | ".join(lines[-n:])[-600:]


# ------------------------------------------------------------------------------------------ aggregation


@dataclass
class FigureStat:
    key: str
    label: str
    mean: float
    worst: float | int
    worst_seed: int
    runs: int


def aggregate(
    rows: Iterable[dict[str, Any]], figures: Sequence[tuple[str, str, str]] = FIGURES
) -> list[FigureStat]:
    """Mean, worst value and worst seed of each figure over the *completed* rows (one scenario and
    realism); rows without a value of a figure are left out of it, a figure no row has is left out.
    A tie for the worst goes to the lowest seed."""
    done = sorted((r for r in rows if _truthy(r.get("completed"))), key=lambda r: int(_num(r["seed"]) or 0))
    stats = []
    for key, label, worse in figures:
        values = [(int(_num(r["seed"]) or 0), _num(r.get(key))) for r in done]
        values = [(s, v) for s, v in values if v is not None]
        if not values:
            continue
        score: Callable[[float], float] = {"max": lambda v: v, "min": lambda v: -v, "abs": abs}[worse]
        worst_seed, worst = values[0]
        for s, v in values[1:]:
            if score(v) > score(worst):
                worst_seed, worst = s, v
        mean = sum(v for _, v in values) / len(values)
        stats.append(FigureStat(key, label, mean, worst, worst_seed, len(values)))
    return stats


def nees_band(runs: int, dof: int = 2, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` band of the NEES averaged over ``runs`` independent runs of ``dof`` dof: with an
    honest covariance, ``runs ×`` the average is χ² with ``runs × dof`` dof (Bar-Shalom, Li & Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, 2001, §5.4.2); [1.22, 2.97] for 20 runs."""
    from scipy import stats

    a = (1.0 - level) / 2.0
    n = runs * dof
    return float(stats.chi2.ppf(a, n) / runs), float(stats.chi2.ppf(1.0 - a, n) / runs)


@dataclass
class NeesConsistency:
    """The consistency test over runs of one scenario and realism: the run-averaged horizontal NEES at
    each ping valid in every run, and the share of those pings inside, below and above the band."""

    runs: int
    pings: int
    band: tuple[float, float]
    inside: float
    below: float
    above: float
    mean: float
    per_ping: list[float] = field(default_factory=list)


def nees_consistency(runs: Sequence[Sequence[float | None]]) -> NeesConsistency | None:
    """``runs``: per run, the horizontal NEES at each ping (None/NaN where its state was invalid), pings
    in the same order in every run (a scenario's). The pings are those every run has and every run's
    state was valid at; None with fewer than two runs or no such ping."""
    import numpy as np

    if len(runs) < 2:
        return None
    n = min(len(r) for r in runs)
    a = np.array([[np.nan if v is None else float(v) for v in r[:n]] for r in runs], float)
    ok = np.all(np.isfinite(a), axis=0)
    if not ok.any():
        return None
    mean = a[:, ok].mean(axis=0)
    lo, hi = nees_band(len(runs))
    return NeesConsistency(
        runs=len(runs),
        pings=int(ok.sum()),
        band=(lo, hi),
        inside=float(((mean >= lo) & (mean <= hi)).mean()),
        below=float((mean < lo).mean()),
        above=float((mean > hi).mean()),
        mean=float(mean.mean()),
        per_ping=mean.tolist(),
    )


def _group_nees(out: Path, group: Sequence[dict[str, Any]]) -> NeesConsistency | None:
    """The consistency test over the completed runs of a group, from each run's ``nav_nees.json``."""
    runs = []
    for r in group:
        path = out / "runs" / str(r.get("run_id", "")) / "nav_nees.json"
        if not _truthy(r.get("completed")) or not path.exists():
            continue
        try:
            runs.append(json.loads(path.read_text())["value"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return nees_consistency(runs)


def _fmt(v: float | int) -> str:
    return str(v) if isinstance(v, int) else f"{v:.4f}"


def _groups(rows: Sequence[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((str(r["scenario"]), str(r["realism"])), []).append(r)
    return groups


def render_evaluation_report(rows: Sequence[dict[str, Any]], out: Path | None = None) -> str:
    """report.md: an overview, then one table per scenario and realism (mean, worst, worst seed) and, with
    ``out`` (the evaluation's folder, where each run left its per-ping NEES), the navigation's
    consistency test over the group's runs."""
    groups = _groups(rows)
    n_done = sum(_truthy(r.get("completed")) for r in rows)
    lines = [
        "# flsight evaluate",
        "",
        f"{len(rows)} runs ({len(groups)} scenario x realism groups), {n_done} completed. One row per run in "
        "results.csv; each run's own report in runs/<scenario>-<realism>-s<seed>/. Mean over the completed "
        "runs; worst by each figure (largest error, most false triggers, fewest objects triggered; a tie "
        "goes to the lowest seed).",
        "",
        "| scenario | realism | runs | completed | height worst (m) | objects missed, worst | "
        "false triggers, worst | nav final error, worst (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    overview = (
        "heights.worst_abs_error_m",
        "triggers.objects_missed",
        "false_triggers",
        "navigation.final_position_error_m",
    )
    for (scen, realism), group in groups.items():
        stats = {s.key: s for s in aggregate(group)}
        cells = [
            f"{_fmt(stats[k].worst)} (seed {stats[k].worst_seed})" if k in stats else "n/a" for k in overview
        ]
        done = sum(_truthy(r.get("completed")) for r in group)
        lines.append(f"| {scen} | {realism} | {len(group)} | {done} | " + " | ".join(cells) + " |")
    for (scen, realism), group in groups.items():
        done = [r for r in group if _truthy(r.get("completed"))]
        seeds = ", ".join(str(r["seed"]) for r in sorted(group, key=lambda r: int(_num(r["seed"]) or 0)))
        lines += ["", f"## {scen}, {realism}", "", f"Seeds {seeds}: {len(done)} of {len(group)} completed."]
        for r in group:
            if not _truthy(r.get("completed")):
                lines.append(
                    f"- seed {r['seed']} did not complete: {' '.join(str(r.get('error', '')).split())}"
                )
        stats = aggregate(group)
        if not stats:
            lines += ["", "No figures: no run completed."]
            continue
        lines += ["", "| figure | mean | worst | worst seed | runs |", "|---|---|---|---|---|"]
        for s in stats:
            lines.append(f"| {s.label} | {s.mean:.4f} | {_fmt(s.worst)} | {s.worst_seed} | {s.runs} |")
        c = _group_nees(out, group) if out is not None else None
        if c is not None:
            lines += [
                "",
                f"Navigation consistency over {c.runs} runs: the run-averaged horizontal NEES lies inside "
                f"the two-sided 95 % chi-square band [{c.band[0]:.3f}, {c.band[1]:.3f}] at "
                f"{100 * c.inside:.1f} % of the {c.pings} pings valid in every run (below "
                f"{100 * c.below:.1f} %, above {100 * c.above:.1f} %; mean {c.mean:.3f}, 2 when the "
                "covariance is honest).",
            ]
    return "\n".join(lines) + "\n"


def write_results_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """One row per run; the columns are the identity columns, then every other in first-seen order."""
    columns = list(IDENTITY)
    for r in rows:
        columns += [k for k in r if k not in columns]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r.get(k) for k in columns})
    tmp.replace(path)


def read_results_csv(path: str | Path) -> list[dict[str, str]]:
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


# ------------------------------------------------------------------------------------------ running


@dataclass
class EvaluateOptions:
    out: str | Path
    scenarios: str = "all"
    seeds: str = "1-10"
    realism: str | None = None  # comma-separated presets; None: each scenario's own
    jobs: int = 1
    deploy: str | Path | None = None
    timeout_s: float | None = None  # of one run; None: 900 s, or 1800 s with closed_loop
    quiet: bool = False
    closed_loop: bool = False  # the vehicle flies the trigger's commands (flsight demo --closed-loop)

    @property
    def run_timeout_s(self) -> float:
        """One run's limit (s): a closed-loop survey flies 10,000 pings, about 11 min on 2 cores."""
        if self.timeout_s is not None:
            return float(self.timeout_s)
        return 1800.0 if self.closed_loop else 900.0


@dataclass
class EvaluateResult:
    out: Path
    rows: list[dict[str, Any]] = field(default_factory=list)

    @property
    def all_completed(self) -> bool:
        return bool(self.rows) and all(_truthy(r.get("completed")) for r in self.rows)


def _say(msg: str, quiet: bool) -> None:
    if not quiet:
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()


def _demo_command(spec: RunSpec, run_dir: Path, opts: EvaluateOptions) -> list[str]:
    cmd = [sys.executable, "-m", "services.cli", "demo", "--scenario", spec.scenario_arg]
    cmd += ["--seed", str(spec.seed), "--out", str(run_dir), "--timeout", str(opts.run_timeout_s)]
    if spec.realism is not None:
        cmd += ["--realism", spec.realism]
    if opts.deploy is not None:
        cmd += ["--deploy", str(Path(opts.deploy).resolve())]
    if opts.closed_loop:
        cmd.append("--closed-loop")
    return cmd


def _run_one(
    spec: RunSpec, out: Path, opts: EvaluateOptions, stop: threading.Event | None = None
) -> dict[str, Any]:
    """One demo in a process of its own (its own session: a timeout or ``stop`` ends it and every
    service it started); its summary as a row, or a row saying why there is none."""
    from .common.dive import DIVE_ENV

    run_dir = out / "runs" / spec.run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    summary_path = run_dir / "summary.json"
    summary_path.unlink(missing_ok=True)  # a summary left by an earlier evaluation is not this run's
    log = run_dir / "demo.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop(DIVE_ENV, None)  # each run is a dive of its own (its launcher names it)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    started = time.monotonic()
    rc: int | None = None
    timed_out = False
    with log.open("w") as f:
        proc = subprocess.Popen(
            _demo_command(spec, run_dir, opts),
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        deadline = started + opts.run_timeout_s + 120.0  # the demo's own timeout, its start and its scoring
        try:
            while rc is None:
                try:
                    rc = proc.wait(timeout=0.5)
                except subprocess.TimeoutExpired:
                    timed_out = time.monotonic() > deadline
                    if timed_out or (stop is not None and stop.is_set()):
                        proc.send_signal(signal.SIGINT)  # the demo stops its stack on the way out
                        try:
                            rc = proc.wait(timeout=30.0)
                        except subprocess.TimeoutExpired:
                            os.killpg(proc.pid, signal.SIGKILL)
                            rc = proc.wait()
        except BaseException:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
    summary = None
    if summary_path.exists():
        try:
            summary = json.loads(summary_path.read_text())
        except (OSError, ValueError):
            summary = None
    row: dict[str, Any] = {
        "run_id": spec.run_id,
        "scenario": spec.scenario,
        "realism": spec.realism_label,
        "seed": spec.seed,
        "completed": bool(summary and summary.get("completed") and rc == 0),
        "error": "",
        "duration_s": round(time.monotonic() - started, 2),
    }
    if summary is not None:
        flat = flatten_summary(summary)
        flat.pop("scenario", None)  # the label above (a YAML path's scenario is named by its name)
        flat.pop("seed", None)
        row.update(flat)
    row["error"] = _failure(summary, rc, _log_tail(log)) if not row["completed"] else ""
    if timed_out and not row["completed"]:
        row["error"] = f"timed out after {opts.run_timeout_s + 120.0:.0f} s; " + row["error"]
    elif stop is not None and stop.is_set() and not row["completed"]:
        row["error"] = "interrupted; " + row["error"]
    if summary is not None and not row["error"] and rc != 0:
        row["error"] = f"exit {rc}"
    return row


def _failed_row(spec: RunSpec, exc: BaseException) -> dict[str, Any]:
    return {
        "run_id": spec.run_id,
        "scenario": spec.scenario,
        "realism": spec.realism_label,
        "seed": spec.seed,
        "completed": False,
        "error": f"{type(exc).__name__}: {exc}",
    }


def _progress_line(k: int, n: int, row: dict[str, Any]) -> str:
    if not _truthy(row.get("completed")):
        return f"[{k}/{n}] {row['run_id']}: FAILED: {row.get('error')}"
    parts = [f"completed in {row.get('duration_s')} s"]
    if row.get("heights.mean_abs_error_m") is not None:
        parts.append(
            f"heights mean abs {row['heights.mean_abs_error_m']:.3f} m, "
            f"worst {row['heights.worst_abs_error_m']:.3f} m"
        )
    if row.get("triggers.objects_triggered") is not None:
        parts.append(
            f"triggered {row['triggers.objects_triggered']}/{row['heights.objects']}, "
            f"false {row.get('false_triggers')}"
        )
    if row.get("navigation.final_position_error_m") is not None:
        parts.append(f"nav final {row['navigation.final_position_error_m']} m")
    return f"[{k}/{n}] {row['run_id']}: " + "; ".join(parts)


def run_evaluate(opts: EvaluateOptions) -> EvaluateResult:
    """Run the grid, ``opts.jobs`` at a time; write results.csv and report.md (after every run, so an
    interrupted evaluation keeps what it has)."""
    if opts.jobs < 1:
        raise ConfigError(f"jobs {opts.jobs}: at least 1")
    seeds = parse_seeds(opts.seeds)
    realisms = parse_realism(opts.realism)
    scenarios = resolve_scenarios(opts.scenarios)
    if opts.deploy is not None and not Path(opts.deploy).exists():
        raise ConfigError(f"deploy {opts.deploy}: no such file")
    specs = [
        RunSpec(label, arg, r, r or own, seed)
        for label, arg, own in scenarios
        for r in realisms
        for seed in seeds
    ]
    ids = [s.run_id for s in specs]
    if len(set(ids)) != len(ids):  # e.g. a scenario's own preset asked for by name as well
        raise ConfigError(
            "two runs of the grid would share a folder: "
            + ", ".join(sorted({i for i in ids if ids.count(i) > 1}))
        )
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    result = EvaluateResult(out)
    rows: list[dict[str, Any] | None] = [None] * len(specs)
    lock = threading.Lock()
    _say(
        f"evaluate: {len(specs)} runs ({len(scenarios)} scenarios x {len(realisms)} realism x {len(seeds)} "
        f"seeds), {opts.jobs} at once -> {out}/",
        opts.quiet,
    )

    def finished() -> list[dict[str, Any]]:
        return [r for r in rows if r is not None]

    stop = threading.Event()
    t0 = time.monotonic()
    pool = ThreadPoolExecutor(max_workers=opts.jobs, thread_name_prefix="evaluate")
    futures: dict[Any, int] = {}
    try:
        futures = {pool.submit(_run_one, spec, out, opts, stop): i for i, spec in enumerate(specs)}
        for k, fut in enumerate(as_completed(futures), start=1):
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # a run that could not even be started is a row too
                row = _failed_row(specs[i], exc)
            with lock:
                rows[i] = row
                done = finished()
                write_results_csv(out / "results.csv", done)
                (out / "report.md").write_text(render_evaluation_report(done, out))
            left = (time.monotonic() - t0) / k * (len(specs) - k)
            eta = f" (about {left / 60:.0f} min left)" if k < len(specs) and left >= 60 else ""
            _say(_progress_line(k, len(specs), row) + eta, opts.quiet)
    except KeyboardInterrupt:  # the demos run in sessions of their own: Ctrl-C reaches them from here
        _say("evaluate: interrupted; stopping the runs under way", opts.quiet)
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, i in futures.items():  # the runs stopped half-way are rows too (completed false)
            if rows[i] is None and fut.done() and not fut.cancelled() and fut.exception() is None:
                rows[i] = fut.result()
        write_results_csv(out / "results.csv", finished())
        (out / "report.md").write_text(render_evaluation_report(finished(), out))
        raise
    finally:
        pool.shutdown(wait=True)
    result.rows = finished()
    n_done = sum(_truthy(r.get("completed")) for r in result.rows)
    _say(f"evaluate: {n_done}/{len(specs)} runs completed; results.csv and report.md in {out}/", opts.quiet)
    return result
