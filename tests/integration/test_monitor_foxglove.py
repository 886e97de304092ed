"""Foxglove live (issue 20 item 2): ``flsight monitor --foxglove`` serves a running vehicle's channels
through foxglove-sdk's WebSocket server, read-only.

The client is what Foxglove's web app is: a page of its own origin speaking Foxglove's WebSocket protocol
(the ``foxglove.sdk.v1`` subprotocol, which foxglove-sdk's server asks for), here headless Chromium
(monitor_rig) on a blank page this test serves (from ``about:blank`` Chromium sends no handshake, and the
dashboard's own page may not connect elsewhere: its Content-Security-Policy). It takes the server's
channel list, subscribes, and hands the binary messages back; they are decoded here from each channel's
own FileDescriptorSet with protobuf (no class of ours in between). No package ships Foxglove's app, so
this stands in for opening it.
"""

from __future__ import annotations

import base64
import http.server
import json
import threading
import time

import pytest

from services.sensor_bridge.sim.simulation import Simulation
from tests.foxglove_proto import message_class
from tests.integration.conftest import free_port, wait_until
from tests.integration.monitor_rig import browser_page, need_browser, start_monitor, start_vehicle

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

# In the page: connect, report serverInfo and the channels, subscribe to the wanted topics, collect the
# first message of each, then try to publish an operator command as a client would.
CLIENT_JS = """
async ([url, wanted, timeoutMs]) => {
  const out = {info: null, channels: [], messages: {}, statuses: [], subprotocol: null};
  const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
  ws.binaryType = "arraybuffer";
  const subs = {};
  const done = new Promise((resolve, reject) => {
    const timer = setTimeout(() => resolve("timeout"), timeoutMs);
    ws.onerror = () => reject(new Error("websocket error"));
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") {
        const m = JSON.parse(ev.data);
        if (m.op === "serverInfo") out.info = m;
        if (m.op === "status") out.statuses.push(m);
        if (m.op === "advertise") {
          for (const ch of m.channels) {
            out.channels.push({id: ch.id, topic: ch.topic, encoding: ch.encoding, schemaName: ch.schemaName,
                               schemaEncoding: ch.schemaEncoding, schema: ch.schema});
            if (wanted.includes(ch.topic) && !(ch.topic in subs)) {
              const id = Object.keys(subs).length;
              subs[ch.topic] = id;
              ws.send(JSON.stringify({op: "subscribe", subscriptions: [{id: id, channelId: ch.id}]}));
            }
          }
        }
        return;
      }
      const view = new DataView(ev.data);
      if (view.getUint8(0) !== 1) return;  // MessageData
      const sub = view.getUint32(1, true);
      const topic = Object.keys(subs).find((t) => subs[t] === sub);
      if (topic && !(topic in out.messages)) {
        const bytes = new Uint8Array(ev.data, 13);
        let s = "";
        for (let i = 0; i < bytes.length; i++) s += String.fromCharCode(bytes[i]);
        out.messages[topic] = btoa(s);
      }
      if (wanted.every((t) => t in out.messages)) { clearTimeout(timer); resolve("all"); }
    };
  });
  try {
    await new Promise((resolve, reject) => {
      ws.onopen = resolve;
      ws.onclose = (ev) => reject(new Error("closed " + ev.code));
    });
  } catch (err) {
    out.ended = String(err);
    return out;
  }
  out.subprotocol = ws.protocol;
  try { out.ended = await done; } catch (err) { out.ended = String(err); return out; }
  // a client publishing on the command key: not a capability this server has
  ws.send(JSON.stringify({op: "advertise", channels: [{id: 7, topic: "flsight/auv1/cmd/operator",
                                                       encoding: "json", schemaName: "cmd"}]}));
  ws.send(new Uint8Array([1, 7, 0, 0, 0, 123, 125]));  // ClientMessageData "{}" on that channel
  await new Promise((resolve) => setTimeout(resolve, 500));
  ws.close();
  return out;
}
"""


class BlankPage(http.server.BaseHTTPRequestHandler):
    """An empty page of another origin than the dashboard, as Foxglove's app is."""

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        body = b"<!doctype html><title>client</title>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args) -> None:
        pass


def decode(channel: dict, payload_b64: str):
    """The message of a protobuf channel, from the FileDescriptorSet the server advertised with it."""
    cls = message_class(base64.b64decode(channel["schema"]), channel["schemaName"])
    return cls.FromString(base64.b64decode(payload_b64))


def test_foxglove_sees_the_vehicle_live_and_cannot_command_it(bus, start_service, tmp_path):
    need_browser()
    start_vehicle(start_service, tmp_path)
    t0 = time.monotonic()
    port = free_port()
    monitor = start_monitor(
        [bus.endpoint],
        tmp_path / "monitor.log",
        "role:operator",
        command=["services.cli", "monitor", "--foxglove", str(port)],
    )
    wait_until(
        lambda: (v := monitor.vehicle()) and v["frames"]["seq"] is not None, 60, "a frame at the monitor"
    )
    polar, tf, health = (
        "flsight/auv1/sonar/frame/polar",
        "flsight/auv1/nav/state/tf",
        "flsight/auv1/status/seafloor_mapper",
    )
    print(f"vehicle and monitor up, a frame shown: {time.monotonic() - t0:.1f} s")
    blank = http.server.ThreadingHTTPServer(("127.0.0.1", 0), BlankPage)
    threading.Thread(target=blank.serve_forever, daemon=True).start()
    try:
        with browser_page() as page:
            page.goto(f"http://127.0.0.1:{blank.server_address[1]}/")
            got = page.evaluate(CLIENT_JS, [f"ws://127.0.0.1:{port}", [polar, tf, health], 20_000])
    finally:
        blank.shutdown()
    print(json.dumps({k: v for k, v in got.items() if k != "channels" and k != "messages"})[:2000])
    print(monitor.output()[-3000:])
    assert got["subprotocol"] == "foxglove.sdk.v1" and got["ended"] == "all", got["ended"]
    # read-only: the server offers no way in (client publishing, services, parameters)
    caps = set(got["info"]["capabilities"])
    assert not caps & {"clientPublish", "services", "parameters", "parametersSubscribe"}, caps
    channels = {c["topic"]: c for c in got["channels"]}
    assert channels[polar]["schemaName"] == "foxglove.RawImage" and channels[polar]["encoding"] == "protobuf"
    assert channels["flsight/auv1/sonar/frame/fan"]["schemaName"] == "foxglove.CompressedImage"

    # the polar image is the reef-field sonar's, as the simulator renders it
    prof = Simulation("reef-field").profile
    img = decode(channels[polar], got["messages"][polar])
    assert (img.width, img.height) == (prof.azimuths_rad.size, prof.n_ranges) and img.frame_id == "sonar"
    assert len(img.data) == img.step * img.height > 0
    pose = decode(channels[tf], got["messages"][tf])
    assert (pose.parent_frame_id, pose.child_frame_id) == ("world_ned", "body_frd")
    q = pose.rotation
    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-9
    status = json.loads(base64.b64decode(got["messages"][health]))
    assert channels[health]["encoding"] == "json" and status["header"]["source"] == "seafloor_mapper"

    # the client's attempt to publish was refused, and nothing reached the vehicle's command key
    assert any("clientPublish" in m["message"] for m in got["statuses"]), got["statuses"]
    cmd_key = bus.keys.cmd_operator
    trig = bus.latest_health("detection_trigger")
    assert trig is not None and trig.messages_in.get(cmd_key, 0) == 0
    monitor.stop()
