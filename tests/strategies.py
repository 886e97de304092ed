"""Hypothesis strategies that build a valid instance of every bus message."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

import schemas as S

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
small = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
positive = st.floats(0.01, 100, allow_nan=False, allow_infinity=False)
text = st.text(st.characters(min_codepoint=32, max_codepoint=0x2FFF), max_size=12)
ident = st.text("abcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=10)
# a header's source: an id that may also hold '.', ':' and '/' (schemas.base.SOURCE_PATTERN), or be empty
source_name = st.text("abcdefghijklmnopqrstuvwxyzABC0123456789_-.:/", max_size=12)
stamp = st.integers(0, 2**62)
seq = st.integers(0, 2**40)


@st.composite
def vec(draw, n: int, elements=small) -> np.ndarray:
    return np.array(draw(st.lists(elements, min_size=n, max_size=n)), dtype="f8")


@st.composite
def cov(draw, n: int) -> np.ndarray:
    a = draw(vec(n * n)).reshape(n, n)
    return a @ a.T


def _hdr(draw, cls):
    return dict(stamp_ns=draw(stamp), seq=draw(seq), source=draw(source_name))


@st.composite
def sonar_frame(draw):
    n_r = draw(st.integers(1, 40))
    n_b = draw(st.integers(1, 12))
    dtype = draw(st.sampled_from(["u1", "u2", "f4"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if dtype == "f4":
        img = rng.random((n_r, n_b), dtype=np.float32)
    else:
        img = rng.integers(0, 200, (n_r, n_b)).astype(dtype)
    az = np.sort(rng.uniform(-1.0, 1.0, n_b))
    az = az + np.arange(n_b) * 1e-3  # strictly increasing
    scale = draw(st.sampled_from(["linear", "log_db", "vendor"]))
    r0 = draw(st.floats(0, 50))
    return S.SonarFrame.build(
        **_hdr(draw, S.SonarFrame),
        image=img,
        scale=scale,
        db_range=80.0 if scale == "log_db" else None,
        azimuths_rad=az,
        range_min_m=r0,
        range_max_m=r0 + draw(positive),
        sound_speed_mps=draw(st.floats(1400, 1600)),
        frequency_hz=draw(st.floats(1e4, 3e6)),
        tx_beamwidth_rad=draw(st.floats(0.01, 0.5)),
        rx_beamwidth_rad=draw(st.floats(0.001, 0.1)),
        tilt_rad=draw(st.none() | small),
        near_field_corrupt_rows=draw(st.integers(0, 60)),
        device=draw(text),
    )


@st.composite
def dvl(draw):
    n = draw(st.integers(3, 4))
    lock = draw(st.booleans())
    ranges = draw(vec(n, st.floats(0.1, 200) | st.just(float("nan"))))
    u = draw(vec(3 * n)).reshape(n, 3)
    return S.DvlVelocity.build(
        **_hdr(draw, S.DvlVelocity),
        velocity_mps=draw(vec(3)),
        velocity_frame=draw(st.sampled_from(["body", "instrument", "earth"])),
        velocity_covariance=draw(cov(3)),
        bottom_lock=lock,
        num_good_beams=draw(st.integers(0, n)),
        beam_ranges_m=ranges,
        beam_unit_vectors=u,
        sound_speed_mps=draw(st.floats(1400, 1600)),
        roll_rad=draw(st.none() | small),
    )


@st.composite
def attitude(draw):
    return S.Attitude.build(
        **_hdr(draw, S.Attitude),
        roll_rad=draw(st.floats(-3.14, 3.14)),
        pitch_rad=draw(st.floats(-1.5, 1.5)),
        yaw_rad=draw(st.floats(-6.28, 6.28)),
        rates_body_radps=draw(st.none() | vec(3)),
        sigma_rad=draw(st.none() | vec(3, st.floats(0, 1))),
    )


@st.composite
def altitude(draw):
    return S.Altitude.build(
        **_hdr(draw, S.Altitude),
        altitude_m=draw(st.floats(0, 999)),
        sensor=draw(st.sampled_from(["altimeter", "dvl"])),
        sigma_m=draw(st.floats(0, 1)),
    )


@st.composite
def depth(draw):
    return S.Depth.build(
        **_hdr(draw, S.Depth), depth_m=draw(st.floats(-5, 6000)), sigma_m=draw(st.floats(0, 1))
    )


@st.composite
def position_fix(draw):
    return S.PositionFix.build(
        **_hdr(draw, S.PositionFix),
        latitude_deg=draw(st.floats(-90, 90)),
        longitude_deg=draw(st.floats(-180, 180)),
        horizontal_sigma_m=draw(st.floats(0.01, 1000)),
        sensor=draw(st.sampled_from(["gnss", "usbl", "lbl", "ins", "recording"])),
    )


@st.composite
def ground_velocity(draw):
    return S.GroundVelocity.build(
        **_hdr(draw, S.GroundVelocity),
        velocity_mps=draw(vec(3)),
        velocity_frame=draw(st.sampled_from(["body", "earth"])),
        velocity_covariance=draw(cov(3)),
        sensor=draw(st.sampled_from(["ins", "speed_log", "recording"])),
    )


@st.composite
def nav_state(draw):
    valid = draw(st.booleans())
    return S.NavState.build(
        **_hdr(draw, S.NavState),
        ping_seq=draw(st.none() | seq),
        valid=valid,
        invalid_reason=None if valid else draw(text),
        extrapolated=draw(st.booleans()),
        position_ned_m=draw(vec(3, finite)),
        position_covariance=draw(cov(3)),
        roll_rad=draw(small),
        pitch_rad=draw(small),
        yaw_rad=draw(small),
        omega_body_radps=draw(vec(3)),
        rates_source=draw(st.sampled_from(["mru", "differentiated", "none"])),
        velocity_body_mps=draw(vec(3)),
        velocity_valid=draw(st.booleans()),
        velocity_covariance=draw(cov(3)),
        altitude_m=draw(st.none() | st.floats(0, 100)),
        altitude_source=draw(st.sampled_from(["dvl", "altimeter", "none"])),
        depth_m=draw(st.none() | finite),
        bottom_lock=draw(st.booleans()),
        distance_travelled_m=draw(st.floats(0, 1e5)),
        origin_lat_deg=draw(st.none() | st.floats(-90, 90)),
        origin_lon_deg=draw(st.none() | st.floats(-180, 180)),
        lat_deg=draw(st.none() | st.floats(-90, 90)),
        lon_deg=draw(st.none() | st.floats(-180, 180)),
        coast_sigma_m=draw(st.floats(0, 1e4)),
        altitude_sigma_m=draw(st.none() | st.floats(0, 100)),
        seafloor_depth_m=draw(st.none() | finite),
        seafloor_gradient=draw(st.none() | vec(2, finite)),
        seafloor_sigma_m=draw(st.none() | st.floats(0, 100)),
    )


@st.composite
def detections(draw):
    items = [
        S.Detection(
            detection_id=i,
            row=draw(small),
            col=draw(small),
            range_m=draw(positive),
            azimuth_rad=draw(small),
            fan_xy_m=draw(vec(2)),
            area_m2=draw(positive),
            contrast=draw(small),
        )
        for i in range(draw(st.integers(0, 4)))
    ]
    return S.Detections.build(**_hdr(draw, S.Detections), ping_seq=draw(seq), detections=items)


@st.composite
def flows(draw):
    items = [
        S.FlowVector(
            detection_id=i,
            origin_fan_m=draw(vec(2)),
            theoretical_fan_m=draw(vec(2)),
            observed_fan_m=draw(st.none() | vec(2)),
            difference_px=draw(st.none() | positive),
        )
        for i in range(draw(st.integers(0, 4)))
    ]
    return S.Flows.build(**_hdr(draw, S.Flows), ping_seq=draw(seq), flows=items)


@st.composite
def tracks(draw):
    items = [
        S.Track(
            track_id=i,
            status=draw(st.sampled_from(["tentative", "confirmed", "lost"])),
            model=draw(st.sampled_from(["nav_aided", "constant_velocity"])),
            range_m=draw(positive),
            azimuth_rad=draw(small),
            covariance=draw(cov(2)),
            position_ned_m=draw(st.none() | vec(3)),
            hits=draw(st.integers(0, 100)),
            misses=draw(st.integers(0, 100)),
            nav_degraded=draw(st.booleans()),
        )
        for i in range(draw(st.integers(0, 3)))
    ]
    return S.Tracks.build(**_hdr(draw, S.Tracks), ping_seq=draw(seq), tracks=items)


@st.composite
def alert(draw):
    return S.Alert.build(
        **_hdr(draw, S.Alert),
        track_id=draw(st.integers(0, 99)),
        time_to_corridor_s=draw(positive),
        position_ned_m=draw(vec(3)),
        severity=draw(st.sampled_from(["caution", "warning"])),
        time_to_closest_approach_s=draw(st.none() | positive),
        closest_approach_m=draw(st.none() | positive),
    )


@st.composite
def scanline(draw):
    n = draw(st.integers(0, 20))
    return S.ScanLine.build(
        **_hdr(draw, S.ScanLine),
        ping_seq=draw(seq),
        beams=np.arange(n, dtype="i4"),
        rows=draw(vec(n)),
        points_ned_m=draw(vec(3 * n)).reshape(n, 3),
        points_body_m=draw(vec(3 * n)).reshape(n, 3),
        heights_m=draw(vec(n)),
        detection_possible=draw(st.booleans()),
    )


@st.composite
def map_summary(draw):
    return S.MapSummary.build(
        **_hdr(draw, S.MapSummary),
        points=draw(st.integers(0, 10**9)),
        cells=draw(st.integers(0, 10**6)),
        frames=draw(st.integers(0, 10**6)),
        rejected_frames=draw(st.integers(0, 10)),
        cell_size_m=draw(positive),
        extent_ned_m=draw(vec(4)),
        max_height_m=draw(st.none() | small),
    )


@st.composite
def trigger(draw):
    return S.InspectionTrigger.build(
        **_hdr(draw, S.InspectionTrigger),
        trigger_id=draw(ident),
        object_id=draw(ident),
        position_ned_m=draw(vec(3)),
        position_sigma_m=draw(positive),
        footprint_m=draw(vec(2)),
        height_m=draw(positive),
        height_sigma_m=draw(positive),
        support_scanlines=draw(st.integers(1, 99)),
        revision=draw(st.integers(0, 9)),
    )


states = st.sampled_from(["SEARCH", "APPROACH", "INSPECT", "RETURN"])


@st.composite
def trigger_state(draw):
    return S.TriggerState.build(
        **_hdr(draw, S.TriggerState),
        state=draw(states),
        previous=draw(st.none() | states),
        trigger_id=draw(st.none() | ident),
        reason=draw(text),
    )


@st.composite
def trigger_status(draw):
    return S.TriggerStatus.build(
        **_hdr(draw, S.TriggerStatus),
        trigger_id=draw(ident),
        status=draw(st.sampled_from(["queued", "active", "inspected", "timeout", "vetoed", "aborted"])),
        acknowledged=draw(st.booleans()),
        operator=draw(st.none() | ident),
    )


@st.composite
def mission_command(draw):
    return S.MissionCommand.build(
        **_hdr(draw, S.MissionCommand),
        command=draw(st.sampled_from(["goto", "inspect", "resume_survey", "hold"])),
        trigger_id=draw(st.none() | ident),
        waypoint_ned_m=draw(st.none() | vec(3)),
        altitude_m=draw(st.none() | positive),
        timeout_s=draw(st.none() | positive),
        survey_line=draw(st.none() | st.integers(0, 50)),
        extent_m=draw(st.none() | vec(2)),
        object_height_m=draw(st.none() | positive),
    )


@st.composite
def operator_command(draw):
    return S.OperatorCommand.build(
        **_hdr(draw, S.OperatorCommand),
        action=draw(st.sampled_from(["acknowledge", "veto", "abort"])),
        trigger_id=draw(st.none() | ident),
        operator=draw(ident),
    )


@st.composite
def health(draw):
    counts = st.dictionaries(ident, st.integers(0, 10**6), max_size=3)
    return S.Health.build(
        **_hdr(draw, S.Health),
        service=draw(ident),
        pid=draw(st.integers(0, 10**6)),
        uptime_s=draw(positive),
        restarts=draw(st.integers(0, 9)),
        messages_in=draw(counts),
        messages_out=draw(counts),
        rejected=draw(counts),
        rejected_total=draw(st.integers(0, 10)),
        handler_errors=draw(st.integers(0, 9)),
        shed=draw(counts),
        queue_depths=draw(counts),
        last_error=draw(st.none() | text),
        last_input_stamp_ns=draw(counts),
        last_input_seq=draw(counts),
        state="running",
        stats=draw(st.dictionaries(ident, small, max_size=2)),
    )


@st.composite
def map_points(draw):
    n = draw(st.integers(0, 20))
    return S.MapPoints.build(
        **_hdr(draw, S.MapPoints),
        region_ned_m=draw(vec(4)),
        points_ned_m=draw(vec(3 * n)).reshape(n, 3),
        heights_m=draw(vec(n)),
    )


@st.composite
def map_grid(draw):
    h, w = draw(st.integers(0, 6)), draw(st.integers(0, 6))
    heights = draw(vec(h * w, small | st.just(float("nan")))).reshape(h, w).astype("f4")
    return S.MapGrid.build(
        **_hdr(draw, S.MapGrid),
        cell_size_m=draw(positive),
        extent_ned_m=draw(vec(4)),
        heights_m=heights,
        counts=np.zeros((h, w), "i4"),
    )


STRATEGIES = {
    S.SonarFrame: sonar_frame(),
    S.DvlVelocity: dvl(),
    S.Attitude: attitude(),
    S.Altitude: altitude(),
    S.Depth: depth(),
    S.PositionFix: position_fix(),
    S.GroundVelocity: ground_velocity(),
    S.NavState: nav_state(),
    S.Detections: detections(),
    S.Flows: flows(),
    S.Tracks: tracks(),
    S.Alert: alert(),
    S.ScanLine: scanline(),
    S.MapSummary: map_summary(),
    S.InspectionTrigger: trigger(),
    S.TriggerState: trigger_state(),
    S.TriggerStatus: trigger_status(),
    S.MissionCommand: mission_command(),
    S.OperatorCommand: operator_command(),
    S.Health: health(),
    S.MapPoints: map_points(),
    S.MapGrid: map_grid(),
}


def examples(cls, n: int = 8) -> list:
    """``n`` reproducible valid instances of ``cls`` (derandomised hypothesis draws)."""
    from hypothesis import given, settings

    out: list = []

    @settings(derandomize=True, max_examples=n, database=None, deadline=None)
    @given(STRATEGIES[cls])
    def collect(m) -> None:
        out.append(m)

    collect()
    return out[:n] if len(out) >= n else (out * n)[:n]
