"""A simulated mission written as an ARIS file (sim/to_aris.py) and read back through the bridge.

The expectations come from the simulator's own event stream (``Simulation.events()``: the samples in the
order they reach the vehicle), not from the generator's arrays: a frame's header must hold the newest
sample of each sensor delivered before its ping."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from services.common.geodesy import GeoOrigin
from services.common.geometry import wrap_angle
from services.sensor_bridge.readers import NavRecord, SonarRecord, read_aris
from services.sensor_bridge.readers.aris_beams import aris_azimuths
from services.sensor_bridge.sim.errors import ScenarioError
from services.sensor_bridge.sim.to_aris import aris_mapping_pass, write_aris_from_simulation
from services.sensor_bridge.sources import FileSource

FRAMES = 24


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    path = tmp_path_factory.mktemp("aris") / "pass.aris"
    return write_aris_from_simulation(aris_mapping_pass(frames=FRAMES), path, realism="realistic")


def newest_before_each_ping(sim) -> list[dict]:
    """Per ping, the newest attitude / DVL / depth / altimeter sample delivered before it (event order)."""
    held: dict = {}
    out = []
    for ev in sim.events():
        kind = type(ev).__name__
        if kind == "SonarPing":
            out.append(dict(held))
            if len(out) == FRAMES:
                return out
        elif kind != "TruePose":
            held[kind] = ev
    return out


def test_samples_and_geometry_are_the_simulators(written):
    sim = written.simulation
    frames = [r for r in read_aris(written.path, with_nav=False)]
    assert len(frames) == FRAMES and written.frames == FRAMES
    for k in (0, FRAMES - 1):
        ping = sim.ping(k)
        assert ping.scale == "log_db" and ping.db_range == 80.0
        assert np.array_equal(frames[k].image, ping.image)
        assert frames[k].stamp_ns == ping.stamp_ns // 1000 * 1000  # FrameTime holds whole µs
    f0 = frames[0]
    assert f0.device == "ARIS 3000" and f0.n_beams == 128 and f0.extra["ping_mode"] == 9
    az, _ = aris_azimuths(128, telephoto=False)
    assert np.allclose(sim.profile.azimuths_rad, az, rtol=0, atol=1e-12)  # rendered on the SDK's table
    assert np.array_equal(f0.azimuths_rad, az)
    # the window in whole microseconds at 1500 m/s: 0.7 m -> 933 µs, 4.3 m / 1024 samples -> 6 µs
    assert (written.sample_start_delay_us, written.sample_period_us) == (933, 6)
    assert f0.range_min_m == pytest.approx(933e-6 * 1500 / 2) == sim.profile.range_min_m
    assert f0.range_max_m == pytest.approx(sim.profile.range_max_m)
    assert f0.n_ranges == sim.profile.n_ranges == round(4.3 / (6e-6 * 750))
    assert f0.tilt_rad == pytest.approx(math.radians(30.0))


def test_headers_hold_the_sensors_newest_samples(written):
    sim = written.simulation
    held = newest_before_each_ping(sim)
    nav = [r for r in read_aris(written.path) if isinstance(r, NavRecord) and r.source == "aris.platform"]
    assert len(nav) == FRAMES
    f32 = 1e-6  # header floats are float32: degrees and metres to about 1e-6 relative
    for k in range(1, FRAMES):
        att, dvl, depth = held[k]["AttitudeSample"], held[k]["DvlSample"], held[k]["DepthSample"]
        rec = nav[k]
        assert rec.roll == pytest.approx(att.roll, abs=1e-6) and rec.pitch == pytest.approx(
            att.pitch, abs=1e-6
        )
        assert float(wrap_angle(rec.yaw - att.yaw)) == pytest.approx(0.0, abs=1e-6)
        assert rec.depth_m == pytest.approx(depth.depth_m, rel=f32)
        assert rec.altitude_m == pytest.approx(held[k]["AltimeterSample"].altitude_m, rel=f32)
        # speed along the heading: the DVL's body velocity turned to NED by the frame's attitude
        cr, sr, cp, sp = math.cos(att.roll), math.sin(att.roll), math.cos(att.pitch), math.sin(att.pitch)
        u, v, w = dvl.velocity_body_mps
        north_of_heading = cp * u + sp * sr * v + sp * cr * w  # R_z(ψ)ᵀ·R·v, its x: along the heading
        assert dvl.bottom_lock and rec.speed_mps == pytest.approx(north_of_heading, rel=1e-5)
        assert rec.course_rad == pytest.approx(rec.yaw)
    assert 0.45 < np.median([r.speed_mps for r in nav]) < 0.55  # the pass is flown at 0.5 m/s


def test_position_fixes_are_the_true_track_plus_the_stated_noise(written):
    sim = written.simulation
    fixes = [r for r in read_aris(written.path) if isinstance(r, NavRecord) and r.latitude_deg is not None]
    assert len(fixes) == 2  # 1 Hz over 1.6 s of pings: the fixes at 0 s and 1 s
    origin = GeoOrigin(*(43.36, -8.41))
    assert written.origin == origin
    for fix in fixes:
        t = sim.time_s(fix.position_stamp_ns)
        assert t == pytest.approx(round(t), abs=2e-6)  # stamped at the fix (FrameTime - GpsTimeAge)
        north, east = origin.to_local(fix.latitude_deg, fix.longitude_deg)
        true = sim.true_pose(sim.stamp_ns(round(t))).position_ned
        assert math.hypot(north - true[0], east - true[1]) < 4.0  # 1 m per axis: 4 sigma of the radius


def test_file_source_yields_every_topic_with_increasing_stamps(written):
    got: dict[str, list[int]] = defaultdict(list)
    for topic, msg in FileSource(str(written.path)).messages():
        got[topic].append(msg.header.stamp_ns)
    assert set(got) == {
        "sonar/frame",
        "nav/attitude",
        "nav/depth",
        "nav/altitude",
        "nav/velocity",
        "nav/position",
    }
    assert all(np.all(np.diff(s) > 0) for s in got.values())
    assert len(got["nav/attitude"]) == len(got["sonar/frame"]) == FRAMES


def test_compass_is_the_heads_attitude_and_gives_the_tilt_without_sonar_tilt(tmp_path):
    out = write_aris_from_simulation(
        aris_mapping_pass(frames=4), tmp_path / "c.aris", fields=["attitude", "compass"], realism="ideal"
    )
    records = list(read_aris(out.path))
    frames = [r for r in records if isinstance(r, SonarRecord)]
    assert {f.extra["tilt_source"] for f in frames} == {"compass_vs_platform"}
    assert frames[0].tilt_rad == pytest.approx(math.radians(30.0), abs=1e-6)
    platform = [r for r in records if isinstance(r, NavRecord) and r.source == "aris.platform"]
    compass = [r for r in records if isinstance(r, NavRecord) and r.source == "aris.compass"]
    # the head looks 30 deg below the body's nose
    assert all(
        c.pitch == pytest.approx(p.pitch - math.radians(30.0), abs=0.01)
        for c, p in zip(compass, platform, strict=True)
    )


def test_unwritten_groups_stay_unset_and_bad_input_is_refused(tmp_path):
    out = write_aris_from_simulation(aris_mapping_pass(frames=3), tmp_path / "d.aris", fields=["depth"])
    topics = {t for t, _ in FileSource(str(out.path)).messages()}
    assert topics == {"sonar/frame", "nav/depth"}
    assert all(r.tilt_rad is None for r in read_aris(out.path, with_nav=False))  # no tilt written
    with pytest.raises(ScenarioError, match="field groups"):
        write_aris_from_simulation(aris_mapping_pass(frames=1), tmp_path / "e.aris", fields=["gps"])
    with pytest.raises(ScenarioError, match="48, 64, 96 or 128"):
        write_aris_from_simulation("moored-mine", tmp_path / "f.aris", frames=1)
