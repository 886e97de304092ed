"""The ``flsight`` command's hygiene in-process: --version, the exit codes in --help, refusals before
anything runs (a missing map database, a recording given as a scenario, a replay file that is missing
or of no known format), the bounded connect, stop signals, and the replay progress line."""

from __future__ import annotations

import io
import os
import signal
import threading
from importlib.metadata import version
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import pytest

from services import exit_codes
from services.cli import main
from services.cli_support import ReplayProgress, Stopped, StopSignals, file_position, flsight_version
from services.common.session import NoRouterError, bounded_client, open_session
from services.seafloor_mapper.store import MapStore, StoreError
from tests.integration.conftest import free_port
from tests.real_data import real_file

REPO = Path(__file__).resolve().parents[2]


def test_version_is_the_installed_distributions(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    # this checkout is installed (editable): the metadata's version, which pyproject.toml declares
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert capsys.readouterr().out.strip() == f"flsight {declared}" == f"flsight {version('flsight')}"
    assert flsight_version() == declared


def test_help_lists_every_exit_code(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    codes = {n: getattr(exit_codes, n) for n in exit_codes.__all__}
    assert set(codes.values()) == {0, 1, 2, 3, 4, 130, 143}
    for value in codes.values():
        assert f"\n  {value:<4} " in out, (value, out)
    # and README's section lists the same codes
    readme = (REPO / "README.md").read_text()
    section = readme.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    for value in codes.values():
        assert f"| {value} |" in section, value


def test_map_export_refuses_a_missing_database_and_creates_nothing(tmp_path, capsys):
    db = tmp_path / "typo.sqlite"
    assert main(["map", "export", "--db", str(db), "--out", str(tmp_path / "out")]) == exit_codes.CONFIG
    assert f"{db}: no such map database" in capsys.readouterr().err
    assert not db.exists() and not (tmp_path / "out").exists()
    # the store's own refusal, for a reader that skips the CLI's check (it would race a deletion)
    with pytest.raises(StoreError):
        MapStore(db, must_exist=True)
    assert sorted(tmp_path.iterdir()) == []


def test_map_export_of_a_file_that_is_no_database_is_bad_input(tmp_path, capsys):
    db = tmp_path / "notes.sqlite"
    db.write_text("shopping list\n")
    assert main(["map", "export", "--db", str(db), "--out", str(tmp_path / "o")]) == exit_codes.BAD_INPUT
    err = capsys.readouterr().err
    assert "notes.sqlite" in err and "not a database" in err
    assert db.read_text() == "shopping list\n"


def test_map_store_must_exist_opens_an_existing_map(tmp_path):
    db = tmp_path / "map.sqlite"
    with MapStore(db) as store:
        assert store.dives() == []
    with MapStore(db, must_exist=True) as store:  # opens, does not refuse
        assert store.dives() == []


def test_demo_refuses_a_recording_as_its_scenario(tmp_path, capsys):
    aris = real_file("soundmetrics-aris-file-sdk", "sample.aris")
    assert main(["demo", "--scenario", str(aris), "--out", str(tmp_path / "d")]) == exit_codes.CONFIG
    err = capsys.readouterr().err
    assert f"{aris} is not a scenario YAML" in err and "use flsight process" in err
    assert not (tmp_path / "d").exists()


def test_demo_refuses_a_binary_file_as_its_scenario(tmp_path, capsys):
    junk = tmp_path / "junk.yaml"
    junk.write_bytes(bytes(range(128, 256)) * 8)  # not UTF-8, and no recording format
    assert main(["demo", "--scenario", str(junk), "--out", str(tmp_path / "d")]) == exit_codes.CONFIG
    assert f"{junk} is not a scenario YAML" in capsys.readouterr().err


def test_replay_of_a_missing_or_unknown_file_is_refused_before_connecting(tmp_path, capsys):
    nowhere = f"tcp/127.0.0.1:{free_port()}"  # nothing listens: a connect would take the whole timeout
    missing = tmp_path / "nowhere.aris"
    args = ["--connect", nowhere, "--connect-timeout", "30"]
    assert main(["replay", str(missing), *args]) == exit_codes.BAD_INPUT
    assert f"{missing}: no such file" in capsys.readouterr().err
    notes = tmp_path / "notes.aris"
    notes.write_text("not a sonar file\n")
    assert main(["replay", str(notes), *args]) == exit_codes.BAD_INPUT
    err = capsys.readouterr().err
    assert "notes.aris" in err and "matches none of" in err and "Traceback" not in err


def test_connect_timeout_must_be_positive(tmp_path, capsys):
    pd0 = real_file("adcpreader-pathfinder-dvl", "PF230519.PD0")
    assert main(["replay", str(pd0), "--connect-timeout", "0"]) == exit_codes.CONFIG
    assert "--connect-timeout must be > 0 s" in capsys.readouterr().err


def test_a_bounded_client_with_no_router_raises_no_router_error():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(NoRouterError) as e:
        open_session(bounded_client([endpoint], 0.3))
    assert str(e.value) == f"no Zenoh router at {endpoint} after 0.3 s"
    assert e.value.endpoints == [endpoint] and "Unable to connect" in e.value.detail


def test_a_stop_signal_leaves_a_blocked_worker_at_once():
    """SIGTERM while the worker blocks (as zenoh.open does): Stopped with 143, the worker left behind."""
    stop = StopSignals()
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    never = threading.Event()
    stop.install()
    try:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        with pytest.raises(Stopped) as e:
            stop.wait_for(never.wait)
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
        never.set()
    assert e.value.exit_code == 128 + signal.SIGTERM == exit_codes.TERMINATED
    assert stop.abandoned and stop.exit_code == 143


def test_a_stop_signal_lets_a_stopping_worker_finish():
    """on_stop returning True (a service closing its session): the worker's result comes back."""
    stop = StopSignals()
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    stopping = threading.Event()
    stop.install()
    try:
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()
        got = stop.wait_for(lambda: stopping.wait(30) and "closed", on_stop=lambda: stopping.set() or True)
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    assert got == "closed" and not stop.abandoned
    assert stop.exit_code == exit_codes.INTERRUPTED == 130


def test_file_position_is_the_descriptors_offset(tmp_path):
    path = tmp_path / "data.bin"
    path.write_bytes(bytes(1000))
    assert file_position(path) is None  # not open
    with path.open("rb", buffering=0) as f:
        f.read(250)
        assert file_position(path) == 250


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_replay_progress_line_percent_and_eta(tmp_path):
    from services.sensor_bridge.service import BridgeService, BridgeSettings

    path = tmp_path / "rec.bin"
    path.write_bytes(bytes(4000))
    service = BridgeService(BridgeSettings(source="file", file=str(path)))  # not run: its counters only
    service.messages_out[service.keys.topic("nav/dvl")] = 30
    service.messages_out[service.keys.status("sensor_bridge")] = 5  # health: not replayed data
    service.published_frames = 7
    out, clock = io.StringIO(), _Clock()
    progress = ReplayProgress(service, path, out=out, clock=clock)
    with path.open("rb", buffering=0) as f:
        progress.tick()  # starts the clock: 0 s
        f.read(1000)  # a quarter of the file
        clock.t += 10.0
        progress.tick()
        clock.t += 0.5
        progress.tick()  # within a second of the last line: nothing
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines
    # 10 s for 25 %: 30 s for the 75 % left
    assert lines[1] == "replay rec.bin: 30 messages, 7 frames, 25.0% of the file, ETA 0:30, 0:10 elapsed"
    progress.finished = True
    clock.t += 2.0
    progress.tick(force=True)
    assert (
        out.getvalue().splitlines()[-1]
        == "replay rec.bin: 30 messages, 7 frames, 100.0% of the file, 0:12 elapsed"
    )


def test_record_into_a_path_it_cannot_write_is_refused(tmp_path, capsys):
    from services.common.config import ZenohSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", listen=[endpoint]))
    try:
        blocker = tmp_path / "a-file"
        blocker.write_text("")
        out = blocker / "run.mcap"  # under a file: no folder can be made there
        assert main(["record", "--out", str(out), "--connect", endpoint, "--quiet"]) == exit_codes.CONFIG
    finally:
        router.close()
    assert f"flsight record: cannot write {out}" in capsys.readouterr().err


def test_version_in_a_checkout_that_was_never_installed(tmp_path):
    """No distribution metadata anywhere on the path (no site-packages, no egg-info): pyproject's."""
    import shutil
    import subprocess
    import sys

    (tmp_path / "services").mkdir()
    (tmp_path / "services" / "__init__.py").write_text("")
    shutil.copy2(REPO / "services" / "cli_support.py", tmp_path / "services" / "cli_support.py")
    shutil.copy2(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    probe = "from services.cli_support import flsight_version; print(flsight_version())"
    out = subprocess.run(  # -I -S: neither the venv's site-packages nor this checkout on the path
        [sys.executable, "-I", "-S", "-c", f"import sys; sys.path.insert(0, {str(tmp_path)!r}); {probe}"],
        capture_output=True, text=True, check=True, cwd=tmp_path,
    )  # fmt: skip
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    if sys.version_info < (3, 11):  # no tomllib, and -S hides tomli: the version cannot be read
        assert out.stdout.strip() == "unknown (not installed)"
    else:
        assert out.stdout.strip() == f"{declared} (checkout, not installed)"


def test_replay_progress_of_a_recording_counts_its_messages(tmp_path):
    """An MCAP's position is the messages published against those its summary counts on the topics the
    replay plays (an MCAP's read position jumps a compressed chunk at a time)."""
    from schemas.codec import encode, encoding_of
    from schemas.nav import Depth
    from services.sensor_bridge.recording import McapRecorder
    from services.sensor_bridge.service import BridgeService, BridgeSettings
    from services.sensor_bridge.sources import open_source

    path = tmp_path / "rec.mcap"
    with McapRecorder(path) as rec:
        for i in range(40):  # 40 sensor messages, and 10 of a topic a sensor replay skips
            stamp = 1_000_000_000 * (i + 1)
            rec.write("flsight/auv1/nav/depth", encode(Depth.build(stamp, i, "t", depth_m=1.0)),
                      encoding_of(Depth), stamp, stamp)  # fmt: skip
            if i % 4 == 0:
                rec.write("flsight/auv1/nav/state", b"not played", "x", stamp, stamp)
    service = BridgeService(BridgeSettings(source="file", file=str(path)))
    service.source = open_source(service.settings)  # what setup() opens
    service.messages_out[service.keys.topic("nav/depth")] = 10
    out, clock = io.StringIO(), _Clock()
    progress = ReplayProgress(service, path, out=out, clock=clock)
    progress.tick()
    clock.t += 4.0
    service.messages_out[service.keys.topic("nav/depth")] = 20
    progress.tick()
    lines = out.getvalue().splitlines()
    # 20 of 40 in 4 s: 4 s more
    assert lines[-1] == "replay rec.mcap: 20 messages, 0 frames, 50.0% of the file, ETA 0:04, 0:04 elapsed"
