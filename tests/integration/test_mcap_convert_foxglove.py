"""Issue 20 floor: a demo recording converted with ``--profile foxglove`` is a file whose every channel's
schema the ``mcap`` reader validates and whose every message it decodes.

Protobuf channels are decoded by ``mcap-protobuf-support`` from the FileDescriptorSet each channel
carries (foxglove-sdk's own schemas), JSON channels by a strict JSON decoder against their JSON Schema.

And the file opened in Foxglove's own web app, in headless Chromium (tests/integration/foxglove_app.py:
npm's ``@foxglove/studio-base`` carries the app built). That test found what the decoders above did not:
Foxglove could not read the JSON channels' schemas (a ``$ref``, ``anyOf`` for Optional, nested arrays)
and listed 18 problems, one per JSON channel, before services/interop/foxglove.json_schema_of wrote them
in the subset it parses.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from schemas.codec import decode_any
from services import exit_codes
from services.cli import main
from services.demo import DemoOptions, run_demo
from services.sensor_bridge.recording import read_recording
from services.sensor_bridge.sim.loading import _scenario_path
from tests.integration.foxglove_app import RangeServer, foxglove_app
from tests.integration.monitor_rig import browser_page, screenshot
from tests.unit.test_interop_foxglove_writer import decoded_messages

pytestmark = [pytest.mark.integration, pytest.mark.slow]

FOXGLOVE_VIEWS = {
    "sonar/frame/polar": "foxglove.RawImage",
    "sonar/frame/fan": "foxglove.CompressedImage",
    "nav/state/tf": "foxglove.FrameTransform",
    "nav/state/path": "foxglove.PosesInFrame",
    "tf_static": "foxglove.FrameTransform",
    "tracker/tracks/scene": "foxglove.SceneUpdate",
    "tracker/detections/scene": "foxglove.SceneUpdate",
    "mapper/scanline/points": "foxglove.PointCloud",
    "mapper/map/grid": "foxglove.Grid",
}


@pytest.fixture
def basin_recording(tmp_path):
    data = yaml.safe_load(_scenario_path("wave-basin").read_text())
    data["frames"] = 80
    scenario = tmp_path / "short-basin.yaml"
    scenario.write_text(yaml.safe_dump(data))
    run = tmp_path / "run.mcap"
    live = run_demo(DemoOptions(scenario=str(scenario), out=tmp_path / "live", record=run, quiet=True))
    assert live["completed"]
    return run


def test_a_demo_recording_converts_to_channels_foxglove_decodes(tmp_path, basin_recording, capsys):
    out = tmp_path / "fox.mcap"
    code = main(["mcap", "convert", str(basin_recording), "--profile", "foxglove", str(out), "--quiet"])
    assert code == exit_codes.OK
    assert " 0 skipped" in capsys.readouterr().out

    recorded = [(r.key, decode_any(r.payload, r.key)) for r in read_recording(basin_recording)]
    frames = [m for k, m in recorded if k.endswith("/sonar/frame")]
    navs = [m for k, m in recorded if k.endswith("/nav/state")]
    assert len(frames) == 80 and len(navs) == 80

    summary, decoded = decoded_messages(out)  # every message of every channel, decoded
    assert sum(len(v) for v in decoded.values()) == summary.statistics.message_count
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    for view, name in FOXGLOVE_VIEWS.items():
        assert schemas[f"flsight/auv1/{view}"] == name, view
    health = [t for t in schemas if "/status/" in t]
    assert len(health) >= 5 and all(schemas[t] == "flsight.health.Health" for t in health)

    # one polar image, fan and transform per ping; the polar images are the frames' bytes, in order
    polar = decoded["flsight/auv1/sonar/frame/polar"]
    assert len(polar) == len(decoded["flsight/auv1/sonar/frame/fan"]) == 80
    assert len(decoded["flsight/auv1/nav/state/tf"]) == 80
    by_stamp = {f.header.stamp_ns: f for f in frames}
    for _, _, img in polar:
        f = by_stamp[img.timestamp.seconds * 1_000_000_000 + img.timestamp.nanos]
        assert (img.height, img.width) == f.image.shape and img.data == f.image.tobytes()
    # the transforms carry navigation's positions
    tf = {
        t.timestamp.seconds * 1_000_000_000 + t.timestamp.nanos: t
        for _, _, t in decoded["flsight/auv1/nav/state/tf"]
    }
    for nav in navs:
        t = tf[nav.header.stamp_ns].translation
        assert np.allclose([t.x, t.y, t.z], nav.position_ned_m)
    # the map at the end has cells where the scan lines put points
    _, _, grid = decoded["flsight/auv1/mapper/map/grid"][-1]
    cells = np.frombuffer(grid.data, "<f4")
    assert grid.column_count > 0 and np.isfinite(cells).sum() > 0


def test_foxglove_opens_the_converted_recording_and_shows_every_channel(tmp_path, basin_recording):
    """Foxglove's own app opens the converted file over HTTP: every channel is listed with its schema,
    the player reports no problem, and playing it draws the sonar fan and decodes a JSON channel."""
    out = tmp_path / "fox.mcap"
    assert main(["mcap", "convert", str(basin_recording), "--profile", "foxglove", str(out), "--quiet"]) == 0
    summary, _ = decoded_messages(out)
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    app = foxglove_app()
    with RangeServer(app, {"fox.mcap": out}) as server, browser_page() as page:
        console: list[str] = []
        page.on("console", lambda m: console.append(f"{m.type}: {m.text}"))
        page.on("pageerror", lambda e: console.append(f"pageerror: {e}"))
        page.goto(server.page("fox.mcap"))
        try:
            # the player has read the file's summary when the topic list shows the channels
            page.get_by_text("flsight/auv1/nav/state/tf", exact=True).wait_for(timeout=120_000)
            listed = page.inner_text("body")
            assert page.evaluate("self.__bootError") is None
            for topic, schema in schemas.items():
                assert topic in listed and schema in listed, (topic, schema)
            # the default layout's image panel takes the first image topic: the fan; play draws it
            page.get_by_text("Waiting for images on").wait_for(timeout=60_000)
            page.locator('[title="Play"]').first.click()
            page.get_by_text("Waiting for images on").wait_for(state="detached", timeout=60_000)
            # a JSON channel in the raw-messages panel: decoded with its schema, matrices untyped
            path = page.get_by_placeholder("/some/topic.msgs[0].field")
            path.click()
            path.fill("flsight/auv1/nav/state")
            path.press("Enter")
            page.get_by_text("flsight.nav.NavState @").wait_for(timeout=60_000)
            page.get_by_text("position_covariance").first.wait_for(timeout=30_000)
        finally:
            shot = screenshot(page, "foxglove-app")
            print(f"screenshot: {shot}")
    problems = [c for c in console if "Player problem" in c or c.startswith("pageerror")]
    errors = [c for c in console if c.startswith("error") and "GL Driver" not in c]
    print(f"{len(console)} console messages, {len(errors)} errors")
    assert not problems, problems[:5]
    assert not errors, errors[:5]
