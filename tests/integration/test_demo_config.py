"""`flsight demo` with a bad setting refuses up front: exit 2, every bad service named with its file,
field and value, and no service started. What is checked is each service's command line as the demo
gives it, its own `--cfg`s included."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from schemas.errors import ConfigError
from services.demo import DEFAULT_DEPLOY, DemoOptions, run_demo
from tests.integration.conftest import REPO

pytestmark = pytest.mark.integration


def _bad_deploy(tmp_path, unknown_key: bool = True):
    text = DEFAULT_DEPLOY.read_text()
    # a navigation setting the demo's lockstep does not set itself (it gives publish_now, hold_max_s and
    # state_path with --cfg, which would mask the deploy file's)
    lever = "        dvl_lever_arm_m: [0.0, 0.0, 0.0]\n"
    text = text.replace(lever, "        dvl_lever_arm_m: half a metre\n")
    if unknown_key:
        text = text.replace(
            "      compiled_kernel: false", "      cell_sise_m: 0.1\n      compiled_kernel: false"
        )
        assert "cell_sise_m" in text
    assert "half a metre" in text
    path = tmp_path / "vehicle.yaml"
    path.write_text(text)
    return path


def test_demo_with_a_bad_setting_exits_2_before_starting_anything(tmp_path):
    path = _bad_deploy(tmp_path)
    out = tmp_path / "demo"
    t0 = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "services.cli", "demo", "--scenario", "wave-basin", "--deploy", str(path),
         "--out", str(out), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    print(f"flsight demo refused the deploy in {time.monotonic() - t0:.2f} s")
    text = result.stdout + result.stderr
    assert result.returncode == 2, text
    assert "Traceback" not in text
    assert f"flsight demo: {path}: 2 of 5 service(s) have bad settings; nothing was started" in text
    assert re.search(rf"^navigation: {re.escape(str(path))} \+ --cfg: invalid configuration$", text, re.M)
    assert re.search(r"^  field navigator.dvl_lever_arm_m: .*\(value 'half a metre'\)$", text, re.M), text
    assert re.search(r"^seafloor_mapper: .*\n  field cell_sise_m: Extra inputs .*\(value 0\.1\)$", text, re.M)
    # nothing ran: no service log, no map, no summary
    assert not any((out / f).exists() for f in ("services.log", "map.sqlite", "summary.json")), text


def test_run_demo_checks_the_command_lines_it_gives(tmp_path):
    """The demo gives the tracker and the mapper the scenario's lever arm with --cfg: a 2-element one in
    the deploy file is replaced for them, so it is not refused; the navigation error still is."""
    path = _bad_deploy(tmp_path, unknown_key=False)
    text = path.read_text().replace("sonar_lever_arm_m: [0.0, 0.0, 0.0]", "sonar_lever_arm_m: [0.0, 0.0]")
    assert text.count("sonar_lever_arm_m: [0.0, 0.0]") == 2
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        run_demo(DemoOptions(scenario="wave-basin", deploy=path, out=tmp_path / "demo", quiet=True))
    msg = str(err.value)
    assert "1 of 5 service(s) have bad settings" in msg and "field navigator.dvl_lever_arm_m" in msg, msg
    assert "sonar_lever_arm_m" not in msg
