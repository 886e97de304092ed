"""Issue 15 item 3 over real processes: the mapper derives its grid cell from a Reson 8101's footprint at
the first two pings, keeps it in the map file, the trigger's grid follows it, and a restarted mapper
configured for another cell is refused rather than mapping the file on a different grid."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import NavState, SonarFrame, encode, encoding_of
from services.seafloor_mapper.planning import footprint_cell_size
from services.seafloor_mapper.store import MapStore
from services.sensor_bridge.sim.simulation import Simulation
from tests.integration.conftest import wait_until
from tests.integration.test_mapper_service import _collect_scanlines, _ping_messages

pytestmark = pytest.mark.integration


def test_reson_pings_map_on_their_footprint_cell_kept_in_the_file(bus, start_service, tmp_path):
    db = tmp_path / "map.sqlite"
    sim = Simulation("moored-mine")
    p = sim.profile
    messages = [_ping_messages(sim, seq) for seq in range(40, 52)]
    # what the mapper is told (lever arm 0 in its settings): altitude of the body origin, the frame's
    # tilt plus the pitch and half the vertical width, the beam spacing, the range cell, and the
    # distance between the first two pings
    (_, n0), (f1, n1) = messages[0], messages[1]
    spacing = float(np.hypot(*(n1.position_ned_m[:2] - n0.position_ned_m[:2])))
    expected = footprint_cell_size(
        n1.altitude_m,
        p.tilt_rad + n1.pitch_rad + 0.5 * p.vertical_width_rad,
        float(np.median(np.diff(np.sort(p.azimuths_rad)))),
        (p.range_max_m - p.range_min_m) / f1.image.shape[0],
        spacing,
    )
    assert expected.limited_by == "across" and 0.5 < expected.cell_m < 0.8  # beams ~0.7 m apart
    lines, sub = _collect_scanlines(bus)
    mapper = start_service("seafloor_mapper", f"db_path:{db}", "commit_every_lines:1")
    start_service("detection_trigger", f"db_path:{tmp_path / 'trg.sqlite'}", f"map_db_path:{db}")
    for frame, nav in messages:
        bus.put(bus.keys.sonar_frame, encode(frame), encoding=encoding_of(SonarFrame))
        bus.put(bus.keys.nav_state, encode(nav), encoding=encoding_of(NavState))
    wait_until(lambda: len(lines) == len(messages), 60, "a scan line per ping, the held first one too")
    assert sum(len(m.heights_m) for m in lines.values()) > 0

    def stat(service, key):
        h = bus.latest_health(service)
        return None if h is None else h.stats.get(key)

    def settled():  # each service's own health after the last ping (a mapper health from before the
        # second ping still shows the grid it started on, min_cell_size_m)
        n = len(messages)
        return stat("seafloor_mapper", "frames") == n and stat("detection_trigger", "lines") == n

    wait_until(settled, 20, "both services' health after the last line")
    assert stat("seafloor_mapper", "cell_size_m") == pytest.approx(expected.cell_m)
    assert stat("detection_trigger", "cell_size_m") == pytest.approx(max(0.1, expected.cell_m))
    with MapStore(db) as store:
        assert store.map_cell_size() == pytest.approx(expected.cell_m)
        grid = store.load_grid()
    assert grid.cell_size_m == pytest.approx(expected.cell_m)
    assert grid.summary()["confirmed"] > 0  # the 5 cm grid confirmed nothing on these pings
    sub.undeclare()

    mapper.stop()
    wait_until(lambda: not bus.is_alive("seafloor_mapper"), 10, "the mapper's token to vanish")
    start_service("seafloor_mapper", f"db_path:{db}", "cell_size_m:0.05")

    def refused():
        h = bus.latest_health("seafloor_mapper")
        return h is not None and h.last_error is not None and "grid" in h.last_error and h

    h = wait_until(refused, 20, "the mismatching cell refused")
    assert f"{expected.cell_m:g} m grid" in h.last_error and "0.05 m" in h.last_error, h.last_error
    assert h.state == "degraded"
    with MapStore(db) as store:
        assert math.isclose(store.map_cell_size(), expected.cell_m)  # the file's cell is untouched
