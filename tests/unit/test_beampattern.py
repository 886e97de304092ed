"""The vertical beam pattern (services/common/beampattern.py) against closed forms, and the mapper's
step 7b (an echo seen beyond the nominal beam edge) against an image written from its own forward model.

The forward model here is independent of the simulator and of the mapper: one beam straight ahead of a
level sonar, tilted ``t`` down, the floor and a flat-topped box written row by row as amplitude
``A·√b(e)``, ``e`` the elevation at which that range meets the surface (``sin(t + e) = drop / r``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from services.common.beampattern import KNOWN_PATTERNS, ElevationPattern
from services.common.geometry import SonarMount
from services.seafloor_mapper.highlight import extract_scanline, height_quantum_m

S = math.radians(14.0)
HALF = S / 2
PROFILES = Path(__file__).resolve().parents[2] / "services" / "sensor_bridge" / "profiles"


def db(x):
    return 10.0 * np.log10(x)


# ------------------------------------------------------------------------------------ the pattern


def test_gaussian_main_lobe_and_tail_in_closed_form():
    p = ElevationPattern(shape="gaussian", edge_db=-6.0, pedestal_db=-30.0)
    x = np.array([0.0, 0.5, 1.0, 1.5, 2.0, 2.3, 3.0])
    got = db(p.gain(x * HALF, S))
    want = np.maximum(-6.0 * x**2, -30.0)  # -6 dB at x = 1, the Gaussian on, floored at -30 dB
    want[x <= 1] = -6.0 * x[x <= 1] ** 2
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert p.gain(-1.5 * HALF, S) == pytest.approx(p.gain(1.5 * HALF, S))  # symmetric


def test_sinc_is_continuous_at_the_edge_with_its_null_and_side_lobe():
    p = ElevationPattern(shape="sinc", edge_db=-6.0, pedestal_db=None)
    assert db(p.gain(HALF * (1 + 1e-9), S)) == pytest.approx(-6.0, abs=1e-6)
    assert db(p.gain(HALF * (1 - 1e-9), S)) == pytest.approx(-6.0, abs=1e-6)
    # sinc(u0) = 10^(-6/40): u0 solves it; the first null is at x = π/u0, the first side lobe (the
    # maximum of sinc⁴ between its first two nulls, at tan u = u, u = 4.4934) is -26.5 dB re the axis
    u0 = next(u for u in np.linspace(1e-6, math.pi, 2_000_001) if math.sin(u) / u <= 10 ** (-6 / 40))
    x_null = math.pi / u0
    assert p.gain(x_null * HALF, S) < 1e-12
    x = np.linspace(x_null, 2 * math.pi / u0, 20001)
    side = db(p.gain(x * HALF, S))
    assert side.max() == pytest.approx(db((math.sin(4.4934) / 4.4934) ** 4), abs=0.01)
    assert side.max() == pytest.approx(-26.5, abs=0.1)
    assert x_null == pytest.approx(2.26, abs=0.01)


def test_hard_edge_is_nothing_beyond_half_width():
    p = ElevationPattern(shape="hard")
    assert p.gain(0.999 * HALF, S) > 0.25
    assert p.gain(1.001 * HALF, S) == 0.0
    np.testing.assert_array_equal(p.detection_elevation([1.0, 1e-3, 1e-9], S), HALF)


@pytest.mark.parametrize("level_db", [-6.5, -10.0, -17.3, -25.0, -29.9])
def test_gaussian_detection_elevation_inverts_it(level_db):
    p = ElevationPattern(shape="gaussian", edge_db=-6.0, pedestal_db=-30.0)
    e = float(p.detection_elevation(10 ** (level_db / 10), S))
    assert e / HALF == pytest.approx(math.sqrt(level_db / -6.0), abs=1e-6)  # -6 x² = level


def test_detection_elevation_limits():
    p = ElevationPattern(shape="gaussian", edge_db=-6.0, pedestal_db=-30.0, support_half_widths=3.0)
    got = p.detection_elevation([1.0, 10 ** (-0.3), 10 ** (-3.1), 1e-9, np.nan], S)
    # brighter than the edge's gain needs: the edge; dimmer than the pedestal can hide: the support
    np.testing.assert_allclose(got[:4] / HALF, [1.0, 1.0, 3.0, 3.0], atol=1e-9)
    assert np.isnan(got[4])


def test_sinc_detection_stops_at_the_main_lobe():
    """A gain between the pedestal and the side lobe: the run from s/2 on ends before the first null;
    the side lobe beyond it (a separate highlight behind a dark gap) is not reached."""
    p = ElevationPattern(shape="sinc", edge_db=-6.0, pedestal_db=-45.0)
    for level in (-20.0, -30.0, -40.0):
        e = float(p.detection_elevation(10 ** (level / 10), S))
        assert e / HALF < 2.26
        assert db(p.gain(e, S)) == pytest.approx(level, abs=0.05)
    # below the pedestal: nothing dims the echo enough, out to the support
    e = float(p.detection_elevation(10 ** (-50 / 10), S))
    assert e / HALF == pytest.approx(p.support_half_widths)


@pytest.mark.parametrize("path", sorted(PROFILES.glob("*.yaml")), ids=lambda p: p.stem)
def test_simulator_profiles_use_the_known_patterns(path):
    """The mapper's defaults and the simulated sonars are the same instruments."""
    prof = yaml.safe_load(path.read_text())
    known = KNOWN_PATTERNS[prof["name"]]
    assert known.shape == prof.get("elevation_pattern", "gaussian")
    assert known.edge_db == prof.get("beam_edge_db", -6.0)
    assert known.pedestal_db == prof.get("elevation_pedestal_db")


# ------------------------------------------------------------------- step 7b, against a forward model

H_S = 4.0  # sonar altitude (m), level vehicle, no lever arm
TILT = math.radians(45.0)
R0, R1, ROWS = 1.0, 11.0, 600
A_FLOOR, A_BOX = 1.0, 4.0  # amplitudes on the boresight: the box 12 dB above the floor


def _forward_image(pattern: ElevationPattern, box_height: float, x_front: float, x_back: float):
    """(rows, 3 beams) amplitude of the floor and a flat box top from x_front to x_back ahead (m)."""
    r = R0 + (np.arange(ROWS) + 0.5) * (R1 - R0) / ROWS

    def along(drop, amplitude, x_lo=None, x_hi=None):
        s_te = drop / r
        ok = s_te <= 1.0
        e = np.where(ok, np.arcsin(np.clip(s_te, -1, 1)) - TILT, np.nan)  # elevation re the boresight
        x = np.sqrt(np.maximum(r**2 - drop**2, 0.0))
        if x_lo is not None:
            ok &= (x >= x_lo) & (x <= x_hi)
        inside = ok & (np.abs(e) <= pattern.support_half_widths * HALF)
        return np.where(inside, amplitude * np.sqrt(pattern.gain(np.nan_to_num(e), S)), 0.0), x

    floor, x_floor = along(H_S, A_FLOOR)
    box, _ = along(H_S - box_height, A_BOX, x_front, x_back)
    # the floor under the box and in its shadow: up to where the ray over its back edge comes down
    floor[(x_floor >= x_front) & (x_floor <= x_back * H_S / (H_S - box_height))] = 0.0
    col = np.maximum(floor, box)
    return np.repeat(col[:, None], 3, axis=1).astype(np.float32)


def _height(image, pattern):
    az = np.array([-1e-4, 0.0, 1e-4])
    line = extract_scanline(
        image, az, R0, R1, S, SonarMount(tilt_rad=TILT), np.zeros(3), np.eye(3), H_S,
        elevation_pattern=pattern,
    )  # fmt: skip
    echo = line.echoes
    assert echo.size == 3, "the box must be seen in every beam"
    return float(np.median(line.heights_m[echo])), line


def test_an_echo_beyond_the_edge_is_put_where_the_pattern_lets_it_be_seen():
    """A 0.33 m box 12 dB brighter than the floor, whose top runs from deep in the tail (past where even
    the -30 dB pedestal leaves it lit) into the main lobe: its front is where A_box·√b(e) reaches the lit
    level, an elevation the forward model knows; the hard-edge reading is off by what that elevation
    says."""
    pattern = KNOWN_PATTERNS["didson"]
    H = 0.33
    image = _forward_image(pattern, H, x_front=1.6, x_back=4.2)
    h_pattern, line = _height(image, pattern)
    h_hard, _ = _height(image, None)
    quantum = height_quantum_m(R0, R1, ROWS, TILT + HALF)
    # what the forward model predicts for the hard-edge reading: the front at the lit level L on the box
    # (the threshold is S2's lit median; L = dark_fraction x it), read on the ray at s/2
    lit = 0.25 * line.threshold
    e_front = float(pattern.detection_elevation((lit / A_BOX) ** 2, S))
    r_front = (H_S - H) / math.sin(TILT + e_front)
    predicted_hard = H_S - r_front * math.sin(TILT + HALF)
    print(
        f"box {H} m: pattern {h_pattern:.4f} m, hard edge {h_hard:.4f} m (predicted {predicted_hard:.4f}), "
        f"front at {math.degrees(e_front):.2f} deg (edge {math.degrees(HALF):.1f}); quantum {quantum:.4f} m"
    )
    assert e_front > 1.5 * HALF  # the case under test: seen well beyond the edge
    assert abs(h_hard - predicted_hard) <= quantum
    assert h_hard - H > 10 * quantum  # the hard edge reads it high ...
    assert abs(h_pattern - H) <= quantum  # ... the pattern puts it back


def test_a_hard_pattern_changes_nothing():
    pattern = KNOWN_PATTERNS["didson"]
    image = _forward_image(pattern, 0.33, x_front=1.6, x_back=4.2)
    args = (image, np.array([-1e-4, 0.0, 1e-4]), R0, R1, S, SonarMount(tilt_rad=TILT), np.zeros(3), np.eye(3))
    a = extract_scanline(*args, H_S)
    b = extract_scanline(*args, H_S, elevation_pattern=ElevationPattern(shape="hard"))
    np.testing.assert_array_equal(a.heights_m, b.heights_m)
    np.testing.assert_array_equal(a.points_ned, b.points_ned)


def test_a_readers_model_name_finds_the_profiles_pattern():
    from services.common.beampattern import KNOWN_PATTERNS, model_key, pattern_for_device

    assert model_key("ARIS 3000") == model_key("aris3000") == "aris3000"
    assert pattern_for_device("ARIS 3000") is KNOWN_PATTERNS["aris3000"]
    assert pattern_for_device("Oculus M1200d") is KNOWN_PATTERNS["oculus-m1200d"]
    assert pattern_for_device("ARIS 1800") is None  # no pattern of that model: the mapper says so
    mine = {"ARIS 3000": KNOWN_PATTERNS["didson"]}
    assert pattern_for_device("ARIS 3000", mine) is KNOWN_PATTERNS["didson"]  # an exact name wins
