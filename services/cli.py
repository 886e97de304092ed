"""The ``flsight`` command: argument parsing only; every sub-command calls ready functions."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence

from schemas.errors import FlsightError

from . import exit_codes
from .cli_support import Stopped, StopSignals, exit_now, flsight_version

# the stop signals of the command under way (main() installs a fresh one for each call)
_stop = StopSignals()

EXIT_CODES_EPILOG = """exit codes:
  0    everything asked for was done
  1    it ran but did not finish (a demo or process run that did not catch up, an empty map)
  2    bad arguments or settings, a missing map database: nothing ran
  3    an input recording it cannot read (missing, damaged, truncated, unknown format);
       what was whole before the damage was still used
  4    no Zenoh router answered within --connect-timeout
  130  stopped by SIGINT (Ctrl-C)
  143  stopped by SIGTERM (systemctl stop; the unit files list it in SuccessExitStatus)
a stop replaces 0 and 1, never 2, 3 or 4"""


def _cmd_schema(args: argparse.Namespace) -> int:
    from schemas.registry import write_json_schemas

    paths = write_json_schemas(args.out)
    print(f"wrote {len(paths)} JSON Schemas to {args.out}")
    return 0


def _cmd_up(args: argparse.Namespace) -> int:
    from .common.entry import setup_logging
    from .common.launcher import Launcher

    setup_logging("INFO")
    # checks every service's settings first: a ConfigError (every bad service, file, field, value)
    # reaches main() below, which prints it and exits 2 before the router or any service started
    launcher = Launcher(args.deploy, router_listen=args.listen or None)
    try:
        launcher.start()
    except Stopped:  # a signal while starting: stop what did start
        launcher.shutdown()
        raise
    # supervised in a worker (the launcher installs no handlers there): a signal stops it from here
    _stop.wait_for(launcher.supervise, on_stop=lambda: launcher.stop() or True, name="supervise")
    if launcher.failed:  # services that exited with a configuration error and were not restarted
        print(f"flsight up: failed on a configuration error: {', '.join(launcher.failed)}", file=sys.stderr)
        return 2
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .cli_support import check_scenario_arg
    from .demo import DemoOptions, run_demo

    check_scenario_arg(args.scenario)  # a recording given as the scenario: say what to use instead
    opts = DemoOptions(
        scenario=args.scenario,
        out=args.out,
        seed=args.seed,
        deploy=args.deploy,
        quiet=args.quiet,
        timeout_s=args.timeout,
        record=args.record,
        replay=args.replay,
        realism=args.realism,
        closed_loop=args.closed_loop,
        frames=args.frames,
    )
    summary = run_demo(opts)
    return 0 if summary.get("completed") else 1


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .evaluate import EvaluateOptions, run_evaluate

    opts = EvaluateOptions(
        out=args.out,
        scenarios=args.scenarios,
        seeds=args.seeds,
        realism=args.realism,
        jobs=args.jobs,
        deploy=args.deploy,
        timeout_s=args.timeout,
        closed_loop=args.closed_loop,
    )
    try:
        return 0 if run_evaluate(opts).all_completed else 1
    except KeyboardInterrupt:  # the runs under way were stopped; results.csv has those that ended
        print(f"flsight evaluate: interrupted; what ran is in {args.out}/", file=sys.stderr)
        return 130


def _cmd_process(args: argparse.Namespace) -> int:
    from .process import ProcessOptions, run_process

    opts = ProcessOptions(
        files=args.files,
        out=args.out,
        deploy=args.deploy,
        cfg=args.cfg or [],
        nav=args.nav or [],
        one_dive=args.one_dive,
        jobs=args.jobs,
        quiet=args.quiet,
        timeout_s=args.timeout,
    )
    return run_process(opts)


def _cmd_monitor(args: argparse.Namespace) -> int:
    from .common.config import load_settings
    from .common.entry import setup_logging
    from .topside.monitor import Monitor, MonitorSettings

    overrides = []
    if args.port is not None:
        overrides.append(f"web_port:{args.port}")
    if args.role is not None:
        overrides.append(f"role:{args.role}")
    settings = load_settings(MonitorSettings, "topside", args, overrides=overrides)
    setup_logging(settings.log_level)
    live = None
    if args.foxglove is not None:  # foxglove-sdk loads only when asked for
        from .interop.foxglove_live import FoxgloveLive

        live = FoxgloveLive(args.foxglove)
    monitor = Monitor(settings, live)  # Monitor.run installs handlers of its own; these are the command's
    _connecting("monitor", settings.zenoh)
    _stop.wait_for(monitor.start, name="monitor-start")  # connecting: a signal leaves at once
    try:
        _stop.wait()
    finally:
        monitor.close()
    return 0


DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def _client_settings(args: argparse.Namespace):
    from .common.session import bounded_client

    if not args.connect_timeout > 0:
        raise _usage_error(f"--connect-timeout must be > 0 s, got {args.connect_timeout}")
    return bounded_client(args.connect or [DEFAULT_CONNECT], args.connect_timeout)


def _connecting(command: str, settings, quiet: bool = False) -> None:
    if quiet:
        return
    timeout_s = settings.extra.get("connect/timeout_ms", -1) / 1000
    bound = f" (up to {timeout_s:g} s)" if timeout_s >= 0 else ""
    where = ", ".join(settings.connect)
    print(f"flsight {command}: connecting to {where}{bound}", file=sys.stderr, flush=True)


def _usage_error(message: str):
    from schemas.errors import ConfigError

    return ConfigError(message)


def _cmd_record(args: argparse.Namespace) -> int:
    import time

    from schemas.keys import Keys

    from .common.session import open_session
    from .interop import open_recorder
    from .sensor_bridge.recorder import BusRecorder

    settings = _client_settings(args)
    _connecting("record", settings, args.quiet)
    session = _stop.wait_for(lambda: open_session(settings), name="connect")  # a signal: leave at once
    try:
        try:
            meta = {"vehicle_id": args.vehicle_id}
            writer = open_recorder(args.out, meta, args.profile)
            rec = BusRecorder(session, Keys(args.vehicle_id), args.out, meta, writer=writer)
        except OSError as exc:  # a folder it cannot write: a bad argument, nothing recorded
            print(f"flsight record: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return exit_codes.CONFIG
        try:
            print(f"recording flsight/{args.vehicle_id}/** to {args.out}; Ctrl-C to stop", file=sys.stderr)
            end = None if args.duration is None else time.monotonic() + args.duration
            shown = 0
            while True:  # until a stop signal or the duration; the count at most once a second
                left = 1.0 if end is None else min(1.0, end - time.monotonic())
                if left <= 0 or _stop.wait(left):
                    break
                if not args.quiet and rec.count != shown:
                    shown = rec.count
                    print(f"recording: {shown} messages written to {args.out}", file=sys.stderr, flush=True)
        finally:
            rec.close()  # the MCAP's summary and footer: a stopped recording is a whole file
        how = f" (stopped by {signal.Signals(_stop.signum).name})" if _stop.signum else ""
        print(f"{rec.count} messages written to {args.out}{how}", file=sys.stderr)
    finally:
        session.close()
    return exit_codes.OK


def _cmd_replay(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from .cli_support import ReplayProgress
    from .common.entry import setup_logging
    from .sensor_bridge.readers import ReaderError, detect_format
    from .sensor_bridge.service import BridgeService, BridgeSettings

    if not Path(args.file).is_file():  # an input it cannot read, as for flsight process
        print(f"flsight replay: {args.file}: no such file", file=sys.stderr)
        return exit_codes.BAD_INPUT
    detect_format(args.file)  # of no known format (3): said before connecting
    setup_logging("WARNING" if args.quiet else "INFO")
    settings = BridgeSettings(
        vehicle_id=args.vehicle_id, zenoh=_client_settings(args), source="file", file=args.file,
        rate="realtime", speed=args.rate, replay_topics="all" if args.all else "sensors", exit_when_done=True,
    )  # fmt: skip
    service = BridgeService(settings)
    _connecting("replay", settings.zenoh, args.quiet)
    progress = None if args.quiet else ReplayProgress(service, args.file)

    def tick() -> None:
        if progress is not None and service.session is not None:
            progress.tick()

    def on_stop() -> bool:  # connected: stop and close the session; still connecting: leave at once
        service.request_stop()
        return service.session is not None

    # the service runs in a worker (it installs no handlers there): the main thread takes the signals
    _stop.wait_for(service.run, on_stop=on_stop, on_tick=tick, name="bridge")
    if progress is not None and progress.lines:
        progress.finished = _stop.signum is None and service.source_error is None
        progress.tick(force=True)
    if service.source_error is not None:  # what was whole went out; the damage is named, no traceback
        logging.getLogger("flsight.replay").debug("source error", exc_info=service.source_error)
        err = service.source_error  # a reader's error names the file; a payload's the key it was on
        named = err if isinstance(err, ReaderError) else f"{args.file}: a recorded message is damaged: {err}"
        print(f"flsight replay: {named}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    if service.handler_errors:  # the source (or a tick) raised otherwise: logged with its traceback
        return exit_codes.INCOMPLETE
    return exit_codes.OK


def _cmd_map_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .seafloor_mapper.store import MapStore, StoreError

    if not Path(args.db).is_file():  # a typo must not leave an empty database behind
        print(f"flsight map export: {args.db}: no such map database", file=sys.stderr)
        return exit_codes.CONFIG
    out = Path(args.out)
    try:
        store = MapStore(args.db, must_exist=True)
    except StoreError as exc:  # not a map database, another schema version
        print(f"flsight map export: {exc}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    out.mkdir(parents=True, exist_ok=True)
    with store:
        dives = store.dives()
        if args.dive != "all" and args.dive not in {d.dive for d in dives}:
            print(f"{args.db}: no dive {args.dive!r}; it holds {[d.dive for d in dives]}", file=sys.stderr)
            return 2
        _, heights, _, _ = store.points(args.dive)
    if not len(heights):
        print(f"{args.db}: the map is empty", file=sys.stderr)
        return exit_codes.INCOMPLETE
    origin = None
    if args.origin:
        from .common.geodesy import GeoOrigin

        try:
            lat, lon = (float(x) for x in args.origin.split(","))
        except ValueError:
            print(f"flsight map export: --origin {args.origin!r}: expected LAT,LON (deg)", file=sys.stderr)
            return exit_codes.CONFIG
        origin = GeoOrigin(lat, lon).as_dict()  # a ConfigError (off the Earth) reaches main(): exit 2
    from .seafloor_mapper.products import export_map

    done = export_map(args.db, out, origin=origin, cell_size_m=args.cell, dive=args.dive)
    for w in done["warnings"]:
        print(f"flsight map export: {w}", file=sys.stderr)
    crs = f", {done['crs']}" if done["crs"] else ""
    print(f"{done['points']} points, {done['cells']} cells -> {out}/: {', '.join(done['files'])}{crs}")
    return exit_codes.OK


def _cmd_mcap_convert(args: argparse.Namespace) -> int:
    from .interop import convert

    def progress(report) -> None:
        print(f"converting: {report.total_in} messages, {report.seconds:.1f} s", file=sys.stderr, flush=True)

    # a missing or unreadable input: ReaderError (exit 3); an unavailable profile: ConfigError (exit 2)
    report = convert(args.input, args.output, args.profile, None if args.quiet else progress)
    print(report.format())
    if not report.total_out:  # nothing the profile could write: not a success
        return exit_codes.INCOMPLETE
    return exit_codes.OK


def _cmd_certs(args: argparse.Namespace) -> int:
    from .common.certs import add_vehicle, create_deployment, parse_host_args

    vehicle_ids = args.vehicle_id or ["auv1"]
    hosts = parse_host_args(vehicle_ids, args.host)  # each vehicle only its own names
    if args.add:
        pairs = [add_vehicle(args.out, v, hosts[v], force=args.force) for v in vehicle_ids]
        files = [p for pair in pairs for p in (pair.cert, pair.key)]
    else:
        d = create_deployment(args.out, vehicle_ids, hosts=hosts, force=args.force)
        files = [d.ca.cert, d.ca.key, d.users_file]
        files += [p for pair in d.roles.values() for p in (pair.cert, pair.key)]
        files += [p for pair in d.vehicles.values() for p in (pair.cert, pair.key)]
        files += list(d.password_files.values())
    for f in files:
        print(f)
    print("keep ca-key.pem offline once every certificate is issued (see deploy/README.md)", file=sys.stderr)
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from .sensor_bridge.sim.loading import list_scenarios

    for name in list_scenarios():
        print(name)
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    import json
    import math

    from .seafloor_mapper.planning import format_plan_table, plan
    from .sensor_bridge.sim.profiles import load_profile

    profile = load_profile(args.sonar)
    result = plan(
        sonar_vertical_width_deg=math.degrees(profile.vertical_width_rad),
        altitude_m=args.altitude,
        tilt_deg=args.tilt,
        spread_deg=args.spread,
        range_min_m=args.range_min,
        range_max_m=args.range_max,
        n_ranges=profile.n_ranges,
        object_range_m=args.object_range,
        altitude_error_m=args.altitude_error,
        tilt_error_deg=args.tilt_error,
    )
    print(json.dumps(result, indent=2) if args.json else format_plan_table(result))
    return 0


def _add_connect_timeout(s: argparse.ArgumentParser) -> None:
    """The bounded connect of a command that joins a router as a client (record, replay)."""
    s.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="Give up (exit 4) when no router answers within this many seconds (default 5).",
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="flsight",
        description="Onboard FLS perception for AUVs, over Zenoh.",
        epilog=EXIT_CODES_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"flsight {flsight_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("schema", help="Write the JSON Schema of every message.")
    s.add_argument("--out", required=True, help="Output folder.")
    s.set_defaults(func=_cmd_schema)

    s = sub.add_parser("up", help="Start every service of a deploy file, restart any that dies.")
    s.add_argument("deploy", help="Deploy YAML, e.g. deploy/vehicle.yaml.")
    s.add_argument("--listen", action="append", help="Router listen endpoint (overrides the file).")
    s.set_defaults(func=_cmd_up)

    s = sub.add_parser("demo", help="Run a whole simulated mission through the stack and write a report.")
    s.add_argument("--scenario", default="survey", help="Shipped scenario name or a YAML path.")
    s.add_argument("--out", default="out/demo", help="Report folder.")
    s.add_argument("--seed", type=int, default=None, help="Override the scenario's seed.")
    s.add_argument("--deploy", default=None, help="Deploy YAML (default: the packaged vehicle.yaml).")
    s.add_argument("--timeout", type=float, default=900.0, help="Give up after this many seconds.")
    s.add_argument("--quiet", action="store_true", help="No progress line.")
    s.add_argument("--record", default=None, metavar="MCAP", help="Also record every message on the bus.")
    s.add_argument(
        "--replay",
        default=None,
        metavar="MCAP",
        help="Play a demo recording instead of simulating (scenario and seed come from it).",
    )
    s.add_argument(
        "--realism",
        choices=["ideal", "realistic", "harsh"],
        default=None,
        help="The simulated world's realism (default: the scenario's own; realistic if it names none).",
    )
    s.add_argument(
        "--closed-loop",
        action="store_true",
        help="The simulated vehicle flies the trigger's commands: approach, inspect with its camera, return "
        "(issue 19); the report gains a timeline per trigger and the camera's coverage of each object.",
    )
    s.add_argument(
        "--frames", type=int, default=None, help="Pings to simulate (default: the scenario's; closed loop: "
        "150 s more per object)."
    )
    s.set_defaults(func=_cmd_demo)

    s = sub.add_parser(
        "evaluate", help="Run the demo over scenarios x seeds x realism; write results.csv and report.md."
    )
    s.add_argument("--out", required=True, help="Folder for results.csv, report.md and runs/.")
    s.add_argument(
        "--scenarios", default="all", help="Comma-separated scenario names or YAML paths, or all (default)."
    )
    s.add_argument("--seeds", default="1-10", help="Seeds: 1-10, 3, 1,4,7 or a mix (default 1-10).")
    s.add_argument(
        "--realism",
        default=None,
        help="Comma-separated presets among ideal, realistic, harsh (default: each scenario's own).",
    )
    s.add_argument("--jobs", type=int, default=1, help="Runs at once (each its own stack and Zenoh port).")
    s.add_argument("--deploy", default=None, help="Deploy YAML (default: the packaged vehicle.yaml).")
    s.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="Give up on one run after this many seconds (default 900; 1800 with --closed-loop).",
    )
    s.add_argument(
        "--closed-loop",
        action="store_true",
        help="Each run flies the trigger's commands (flsight demo --closed-loop): the inspections scored.",
    )
    s.set_defaults(func=_cmd_evaluate)

    s = sub.add_parser(
        "process", help="Run the stack over recordings (.aris, Oculus, PD0, MCAP): map, triggers, report."
    )
    s.add_argument(
        "files",
        nargs="+",
        metavar="FILE",
        help="Recordings: each sonar file is a dive; navigation-only files (PD0) join every dive by time.",
    )
    s.add_argument("--out", required=True, help="Folder for summary.json, report.md, triggers.json, export/.")
    s.add_argument("--deploy", default=None, help="Deploy YAML (default: the packaged vehicle.yaml).")
    s.add_argument(
        "--cfg",
        action="append",
        metavar="SERVICE.KEY:VALUE",
        help="A setting of one service, e.g. sensor_bridge.mount_tilt_deg:12 (repeatable).",
    )
    s.add_argument(
        "--nav", action="append", metavar="FILE", help="A navigation file (PD0) of the dives (repeatable)."
    )
    s.add_argument(
        "--one-dive", action="store_true", help="All sonar files are one dive, merged by time (one report)."
    )
    s.add_argument("--jobs", type=int, default=1, help="Dives processed at once (each its own stack).")
    s.add_argument("--timeout", type=float, default=3600.0, help="Give up on one dive after this many s.")
    s.add_argument("--quiet", action="store_true", help="No progress line.")
    s.set_defaults(func=_cmd_process)

    s = sub.add_parser("monitor", help="Serve the topside dashboard of every vehicle on localhost.")
    from .common.config import add_common_flags

    add_common_flags(s)
    s.add_argument("--port", type=int, default=None, help="Dashboard port (default 8765; 0: any free port).")
    s.add_argument("--role", choices=["auto", "operator", "watcher"], default=None, help="Dashboard role.")
    s.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8766,
        default=None,
        metavar="PORT",
        help="Also serve the live channels to Foxglove on ws://127.0.0.1:PORT (default 8766; read-only).",
    )
    s.set_defaults(func=_cmd_monitor)

    s = sub.add_parser("record", help="Write every message of a vehicle's bus to MCAP until Ctrl-C.")
    s.add_argument("--out", required=True, help="MCAP file to write.")
    s.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447).")
    s.add_argument("--vehicle-id", default="auv1", help="Vehicle to record.")
    s.add_argument("--duration", type=float, default=None, help="Stop after this many seconds.")
    s.add_argument(
        "--profile",
        choices=["flsight", "foxglove"],
        default="flsight",
        help="flsight: the bus as it is, for flsight replay (default); foxglove: Foxglove's schemas "
        "(what mcap convert --profile foxglove writes).",
    )
    s.add_argument("--quiet", action="store_true", help="No connecting line, no count of what was written.")
    _add_connect_timeout(s)
    s.set_defaults(func=_cmd_record)

    s = sub.add_parser(
        "replay", help="Play a file (MCAP recording, .aris, Oculus, PD0; by content) onto the bus."
    )
    s.add_argument("file", help="File to play.")
    s.add_argument("--rate", type=float, default=1.0, help="Speed factor against the original timing.")
    s.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447).")
    s.add_argument("--vehicle-id", default="auv1", help="Vehicle id to publish as.")
    s.add_argument("--all", action="store_true", help="MCAP: replay every recorded topic, not only sensors.")
    _add_connect_timeout(s)
    s.add_argument("--quiet", action="store_true", help="No connecting or progress line: warnings, errors.")
    s.set_defaults(func=_cmd_replay)

    s = sub.add_parser("map", help="The seafloor map a mapper left in its database.")
    msub = s.add_subparsers(dest="map_command", required=True)
    e = msub.add_parser(
        "export", help="Write PLY and LAS point clouds, a height-map PNG, a CSV grid (--origin: a GeoTIFF)."
    )
    e.add_argument("--db", required=True, help="The mapper's SQLite file (e.g. out/demo/map.sqlite).")
    e.add_argument("--out", required=True, help="Folder to write into.")
    e.add_argument("--cell", type=float, default=None, help="Grid cell size (m); default the store's.")
    e.add_argument(
        "--dive", default="all", help="Export one dive of the file (its id, as `flsight up` logs it) or all."
    )
    e.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON",
        help="Geodetic position of the map frame's (0, 0) (deg, WGS 84, e.g. from flsight process's "
        "summary.json): the LAS in UTM with its CRS, map.tif, a lat/lon graticule on the PNG.",
    )
    e.set_defaults(func=_cmd_map_export)

    s = sub.add_parser("mcap", help="Turn flsight MCAP recordings into files other tools open.")
    msub = s.add_subparsers(dest="mcap_command", required=True)
    c = msub.add_parser(
        "convert",
        help="Convert a recording (flsight record, demo --record): foxglove (Foxglove's schemas) or "
        "ros2 (rosbag2).",
    )
    c.add_argument("input", metavar="IN", help="The flsight MCAP recording.")
    c.add_argument("output", metavar="OUT", help="The MCAP file to write (overwritten).")
    c.add_argument("--profile", required=True, choices=["foxglove", "ros2"], help="What to write.")
    c.add_argument("--quiet", action="store_true", help="No progress lines.")
    c.set_defaults(func=_cmd_mcap_convert)

    s = sub.add_parser("certs", help="Create the CA, vehicle and topside certificates of a deployment.")
    s.add_argument("--out", required=True, help="Folder to write into (e.g. /etc/flsight/certs).")
    s.add_argument(
        "--vehicle-id",
        action="append",
        help="A vehicle to issue a certificate for (repeatable; default auv1).",
    )
    s.add_argument(
        "--host",
        action="append",
        metavar="[VEHICLE_ID=]HOST",
        help="A name or IP the topside dials for that vehicle, which only its certificate names "
        "(repeatable; e.g. --host auv1=auv1.local; a bare HOST only with a single --vehicle-id; "
        "default for a single vehicle: localhost, 127.0.0.1).",
    )
    s.add_argument(
        "--add", action="store_true", help="Only issue vehicle certificates with the CA already in --out."
    )
    s.add_argument("--force", action="store_true", help="Overwrite existing files.")
    s.set_defaults(func=_cmd_certs)

    s = sub.add_parser("scenarios", help="List the shipped scenarios.")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("plan", help="What the geometry allows at this altitude and tilt (paper 001 V-B).")
    s.add_argument("--sonar", default="didson", help="Sonar profile.")
    s.add_argument("--altitude", type=float, required=True, help="Sonar altitude (m).")
    s.add_argument("--tilt", type=float, required=True, help="Tilt (deg, down positive).")
    s.add_argument(
        "--spread", type=float, default=None, help="Vertical beam width (deg); default the profile's."
    )
    s.add_argument("--range-min", type=float, default=None, help="Window start (m).")
    s.add_argument("--range-max", type=float, default=None, help="Window end (m).")
    s.add_argument(
        "--object-range", type=float, default=None, help="Range of an object's highlight front (m)."
    )
    s.add_argument("--altitude-error", type=float, default=0.0, help="Altitude error (m).")
    s.add_argument("--tilt-error", type=float, default=0.0, help="Tilt error (deg).")
    s.add_argument("--json", action="store_true", help="Print JSON.")
    s.set_defaults(func=_cmd_plan)
    return p


_REPLACED_BY_A_STOP = (exit_codes.OK, exit_codes.INCOMPLETE, exit_codes.INTERRUPTED)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns its exit code (services.exit_codes, the epilog of ``--help``).

    SIGINT and SIGTERM are the command's while it runs (restored on return): the first ends it with
    ``128 + signum`` in place of 0 or 1 (2, 3 and 4 say more and stay). A worker left behind (a connect
    under way) ends the process at once with that code (``os._exit``): a caller in-process must not
    signal it.
    """
    global _stop
    args = build_parser().parse_args(argv)
    _stop = stop = StopSignals()
    in_main = threading.current_thread() is threading.main_thread()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
    if in_main:
        stop.install()
    try:
        code = _run(args)
        # a run cut short by a signal says so, where it would only have said "done" or "not finished"
        # (a configuration error, a bad input or no router says more, and stays)
        if stop.exit_code is not None and code in _REPLACED_BY_A_STOP:
            code = stop.exit_code
        if stop.abandoned:
            exit_now(code)
        return code
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace) -> int:
    from .common.session import NoRouterError
    from .sensor_bridge.readers.errors import ReaderError

    try:
        return int(args.func(args) or 0)
    except Stopped as exc:
        return exc.exit_code
    except NoRouterError as exc:
        print(f"flsight {args.command}: {exc}", file=sys.stderr)
        return exit_codes.NO_ROUTER
    except ReaderError as exc:  # names the file (and the byte offset of damage)
        print(f"flsight {args.command}: {exc}", file=sys.stderr)
        return exit_codes.BAD_INPUT
    except FlsightError as exc:
        print(f"flsight {args.command}: {exc}", file=sys.stderr)
        return exit_codes.CONFIG


if __name__ == "__main__":
    raise SystemExit(main())
