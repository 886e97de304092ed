"""A simulated mission as an ARIS recording: the simulator's sonar pings and its navigation sensors'
outputs in the frame headers, so a file reader, the bridge and navigation can be tested end to end on a
file whose truth is known (``Simulation.true_pose``, ``ground_truth``).

What goes into the file, and from where (never the ground truth, except where noted):

* **Samples**: the simulator's pings, uint8 codes of 0..80 dB (the ARIS log scale: the realism's
  ``log_compression`` is switched on and the profile's ``db_range`` set to 80), column 0 port-most
  reversed into SDK beam order by :mod:`..readers.aris_writer`.
* **Sonar geometry**, made representable in a DDF_05 header before the simulation runs (the scenario's
  sonar block is overridden, so the images are rendered on exactly the geometry the reader will report):
  the beam azimuths are the SDK's beam-centre table of the beam count (:func:`..readers.aris_beams.
  aris_azimuths`, standard lens), not the profile's stand-in spacing; the range window is
  ``SampleStartDelay``/``SamplePeriod`` whole microseconds at the nominal sound speed, with the sample
  count chosen to keep the window's length. The beam count must be an ARIS one (48, 64, 96, 128):
  64/128 beams are written as an ARIS 3000, 48/96 as an ARIS 1800.
* **Platform attitude** ``Heading``/``Pitch``/``Roll`` (deg) and ``HeadingRate``/``PitchRate``/
  ``RollRate`` (Euler rates, deg/s, from the MRU's body rates, geometry.body_rates_to_euler_rates): the
  MRU's samples. **Depth**: the depth sensor's. **Altitude**: the altimeter's (its range along the body z
  axis, as an AUV would pass it on). **Velocity**: the horizontal speed over the ground along the
  heading, ``(R(φ, θ, ψ)·v_DVL)·[cos ψ, sin ψ, 0]``, from the DVL's body velocity and the frame's MRU
  attitude; NaN (that frame's gap) without bottom lock.
* **Sampling** (``nav_sampling``): ``'hold'`` (default) puts in each frame the newest sample of each
  sensor delivered by the ping (sample time + the sensor's latency <= the ping), as an ARIS's header
  update does, so the header lags by up to a sample period; ``'interpolate'`` interpolates each sensor's
  samples linearly to the ping's time (an ideal, latency-free integration). Either way the header is
  stamped by the sonar's clock: a sensor's own clock offset (realism) does not reach the file.
* **Latitude/Longitude**: the simulator's own fixes (GNSS before the dive, USBL) are too sparse for a
  header, so a GNSS/USBL-like sensor of the file's own is made here: fixes at ``position_rate_hz`` of
  the **true** body position plus white horizontal noise of ``position_sigma_m`` per axis (its own
  random stream, ``SeedSequence(seed, spawn_key=(100,))``; navsensors.geodetic_fixes, the simulator's
  noise model), through services.common.geodesy.GeoOrigin at ``origin_lat_lon`` (default the
  scenario's ``origin``); every frame repeats the newest fix and ``GpsTimeAge`` says how old it is (µs,
  at least 1).
* **Compass** ``CompassHeading``/``CompassPitch``/``CompassRoll``: the sonar head's attitude, the frame's
  MRU attitude composed with the nominal mount, ``R_world_head = R_world_body·R_body_sonar``
  (geometry.SonarMount); no compass error of its own is added. **SonarTilt**: minus the nominal tilt
  (ARIS: negative looks down). The seed's tilt error (realism calibration) stays out of the file, as
  a mounting error stays out of a real one.
* Not written (left 0, "unset"): ``SonarX/Y/Z``, ``SonarPan``/``SonarRoll``, the GGK fields.

``fields`` picks the groups written (:data:`FIELD_GROUPS`); the others stay 0, i.e. unset.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from services.common.geodesy import GeoOrigin
from services.common.geometry import body_rates_to_euler_rates, euler_zyx, rotation_zyx

from ..readers.aris import pings_per_frame
from ..readers.aris_beams import aris_azimuths
from ..readers.aris_writer import ArisWriter, ping_mode_of_beams
from .errors import ScenarioError
from .loading import load_scenario, scenario_from_dict
from .navsensors import geodetic_fixes
from .profiles import SonarProfile, resolve_profile
from .realism import RealismSpec
from .scenario import Scenario
from .simulation import Simulation

__all__ = [
    "FIELD_GROUPS",
    "ArisFromSimulation",
    "aris_mapping_pass",
    "aris_scenario",
    "write_aris_from_simulation",
]

# Header fields of each group ``fields`` may name.
FIELD_GROUPS: dict[str, tuple[str, ...]] = {
    "attitude": ("Heading", "Pitch", "Roll"),
    "rates": ("HeadingRate", "PitchRate", "RollRate"),
    "depth": ("Depth",),
    "altitude": ("Altitude",),
    "velocity": ("Velocity",),
    "position": ("Latitude", "Longitude", "GpsTimeAge"),
    "compass": ("CompassHeading", "CompassPitch", "CompassRoll"),
    "tilt": ("SonarTilt",),
}
STREAM_POSITION = 100  # spawn key of the position fixes' noise (the simulator's own streams are 0-7)
_SYSTEM_OF_BEAMS = {64: 1, 128: 1, 48: 0, 96: 0}  # TheSystemType: 1 = ARIS 3000, 0 = ARIS 1800
_HIGH_FREQUENCY_HZ = {1: 3.0e6, 0: 1.8e6}  # FrequencyHiLow = 1 above half-way to the low frequency
_LOW_FREQUENCY_HZ = {1: 1.8e6, 0: 1.1e6}


@dataclass(frozen=True)
class ArisFromSimulation:
    """What :func:`write_aris_from_simulation` wrote: ``path``, ``frames``; the ``simulation`` (its
    ``profile`` is the sonar as the file states it; truth: ``simulation.true_pose(stamp_ns)``,
    ``ground_truth()``); the geodetic ``origin`` of the simulator's NED (0, 0); the header field groups
    written; the ARIS acquisition parameters chosen (``ping_mode``, ``sample_period_us``,
    ``sample_start_delay_us``)."""

    path: Path
    frames: int
    simulation: Simulation
    origin: GeoOrigin
    fields: frozenset[str]
    ping_mode: int
    sample_period_us: int
    sample_start_delay_us: int

    @property
    def profile(self) -> SonarProfile:
        return self.simulation.profile


def aris_mapping_pass(frames: int = 300, seed: int = 3, speed_mps: float = 0.5) -> Scenario:
    """An ARIS 3000 mapping pass with attitude motion: profile ``aris3000`` (tilt 30°, window 0.7-5 m,
    15 Hz) at 1.6 m altitude over a flat sand floor 6 m deep, north along a 40 m line, rolling ±3° (4 s),
    pitching ±2° (5 s), yawing ±1° (7 s), heaving ±5 cm, past three boxes of 0.3, 0.5 and 0.8 m on
    the track. With the boresight 30° down, the floor enters the window at about 2.5 m and the vertical
    fan's far edge meets it at 3.8 m (``h / sin(t ∓ s/2)``, ``h`` 1.6 m, ``s`` 14°), inside the window."""
    return scenario_from_dict(
        {
            "name": "aris-mapping-pass",
            "description": "ARIS 3000 mapping pass with attitude motion (sim/to_aris.py)",
            "seed": int(seed),
            "sonar": {"profile": "aris3000", "tilt_deg": 30.0},
            "frames": int(frames),
            "trajectory": {
                "speed_mps": float(speed_mps),
                "altitude_m": 1.6,
                "waypoints": [[0.0, 0.0], [40.0, 0.0]],
            },
            "seafloor": {"depth_m": 6.0, "slope": [0.0, 0.0], "material": "sand"},
            "vehicle": {
                "roll_amplitude_deg": 3.0,
                "roll_period_s": 4.0,
                "pitch_amplitude_deg": 2.0,
                "pitch_period_s": 5.0,
                "yaw_amplitude_deg": 1.0,
                "yaw_period_s": 7.0,
                "heave_amplitude_m": 0.05,
            },
            "objects": [
                {
                    "id": "box-low",
                    "shape": "box",
                    "position": [4.0, 0.2],
                    "size": [0.6, 0.4, 0.3],
                    "yaw_deg": 10,
                },
                {
                    "id": "box-mid",
                    "shape": "box",
                    "position": [7.5, -0.3],
                    "size": [0.8, 0.5, 0.5],
                    "yaw_deg": 30,
                },
                {
                    "id": "box-tall",
                    "shape": "box",
                    "position": [10.5, 0.0],
                    "size": [0.6, 0.6, 0.8],
                    "yaw_deg": 0,
                },
            ],
        }
    )


def _window(profile: SonarProfile) -> tuple[int, int, int]:
    """(SampleStartDelay µs, SamplePeriod µs, samples) closest to the profile's window, ``t = 2r/c``."""
    c = profile.sound_speed_mps
    delay = int(round(2.0 * profile.range_min_m / c * 1e6))
    length = profile.range_max_m - profile.range_min_m
    period = max(1, int(round(2.0 * length / (c * profile.n_ranges) * 1e6)))
    n = max(1, int(round(2.0 * length / (c * period * 1e-6))))
    return delay, period, n


def aris_scenario(scenario: Scenario | str | Path, realism: RealismSpec | str | None = None) -> Scenario:
    """The scenario with its sonar made ARIS-representable and its frames stored as ARIS does (module
    docstring): SDK beam table, whole-µs window, 80 dB log compression. Raises :class:`ScenarioError`
    for a beam count no ARIS has."""
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    spec = RealismSpec.model_validate(realism) if realism is not None else scn.realism
    knobs = spec.model_dump(exclude_none=True)
    knobs["imaging"] = {**knobs.get("imaging", {}), "log_compression": True}
    scn = scn.model_copy(update={"realism": RealismSpec.model_validate(knobs)})
    profile = resolve_profile(scn.profile_spec())
    if profile.n_beams not in _SYSTEM_OF_BEAMS:
        raise ScenarioError(
            scn._source, "sonar.n_beams", profile.n_beams, "an ARIS file has 48, 64, 96 or 128 beams"
        )
    delay, period, n = _window(profile)
    c = profile.sound_speed_mps
    r_min = delay * 1e-6 * c / 2.0
    azimuths, _ = aris_azimuths(profile.n_beams, telephoto=False)
    sonar = scn.sonar.model_copy(
        update={
            "azimuths_deg": [float(a) for a in np.rad2deg(azimuths)],
            "n_ranges": n,
            "range_cell_m": None,
            "range_min_m": r_min,
            "range_max_m": r_min + period * n * 1e-6 * c / 2.0,
            "db_range": 80.0,
        }
    )
    out = scn.model_copy(update={"sonar": sonar})
    out._source = scn._source
    return out


def _held(t_ping: np.ndarray, t_sample: np.ndarray, latency_s: float) -> np.ndarray:
    """Index of the newest sample delivered by each ping (-1: none yet), in integer nanoseconds as the
    simulator's event stream orders them (a sample delivered at the ping's stamp comes before it)."""
    delivered = np.round(t_sample * 1e9).astype(np.int64) + int(round(latency_s * 1e9))
    ping = np.round(np.asarray(t_ping) * 1e9).astype(np.int64)
    return np.searchsorted(delivered, ping, side="right") - 1


def _sampled(values: np.ndarray, t_ping, t_sample, latency_s, how: str, angle: bool = False) -> np.ndarray:
    """``values`` (n,) or (n, k) of a sensor at each ping: held or interpolated (NaN before the first)."""
    values = np.asarray(values, float)
    if t_sample.size == 0:
        return np.full((t_ping.size, *values.shape[1:]), np.nan)
    if how == "hold":
        k = _held(t_ping, t_sample, latency_s)
        out = values[np.maximum(k, 0)].copy()
        out[k < 0] = np.nan
        return out
    v = np.unwrap(values, axis=0) if angle else values
    cols = v.reshape(v.shape[0], -1)
    out = np.stack([np.interp(t_ping, t_sample, c, left=np.nan, right=np.nan) for c in cols.T], axis=-1)
    out = out.reshape((t_ping.size, *values.shape[1:]))
    return np.asarray((out + np.pi) % (2 * np.pi) - np.pi) if angle else out


def write_aris_from_simulation(
    scenario: Scenario | str | Path,
    path,
    *,
    seed: int | None = None,
    realism: RealismSpec | str | None = None,
    origin_lat_lon: tuple[float, float] | None = None,
    fields: Literal["all"] | Iterable[str] = "all",
    nav_sampling: Literal["hold", "interpolate"] = "hold",
    position_sigma_m: float = 1.0,
    position_rate_hz: float = 1.0,
    frames: int | None = None,
    serial: int = 3000,
    reordered: bool = True,
) -> ArisFromSimulation:
    """Simulate ``scenario`` (shipped name, YAML path or :class:`Scenario`; ``seed``/``realism`` override
    its own) and write it to ``path`` as an ARIS DDF_05 file with header navigation (module docstring).

    ``origin_lat_lon``: WGS 84 (deg) of the simulator's NED origin (None: the scenario's ``origin``,
    43.36, -8.41 unless it names one). ``fields``: ``'all'`` or names of
    :data:`FIELD_GROUPS`. ``frames``: only the first pings (default all). ``reordered=False`` stores the
    samples in the sonar's network order. Returns what was written, with the simulation (for its truth).
    """
    groups = frozenset(FIELD_GROUPS) if fields == "all" else frozenset(fields)
    unknown = sorted(groups - set(FIELD_GROUPS))
    if unknown:
        raise ScenarioError(
            None, "fields", unknown, f"unknown header field groups; known: {sorted(FIELD_GROUPS)}"
        )
    if nav_sampling not in ("hold", "interpolate"):
        raise ScenarioError(None, "nav_sampling", nav_sampling, "must be 'hold' or 'interpolate'")
    if not (position_sigma_m >= 0 and position_rate_hz > 0):
        raise ScenarioError(None, "position", (position_sigma_m, position_rate_hz), "sigma >= 0, rate > 0")
    sim = Simulation(aris_scenario(scenario, realism), seed=seed)
    p = sim.profile
    origin = sim.origin if origin_lat_lon is None else GeoOrigin(*(float(x) for x in origin_lat_lon))
    n = sim.n_pings if frames is None else max(0, min(int(frames), sim.n_pings))
    t = sim.ping_times_s[:n]
    stamps = sim.ping_stamps_ns[:n]
    how = nav_sampling

    att = sim.attitude
    roll = _sampled(att.roll, t, att.t_s, att.latency_s, how, angle=True)
    pitch = _sampled(att.pitch, t, att.t_s, att.latency_s, how)
    yaw = _sampled(att.yaw, t, att.t_s, att.latency_s, how, angle=True)
    rates = None
    if att.rates_body_radps is not None:
        w = _sampled(att.rates_body_radps, t, att.t_s, att.latency_s, how)
        rates = body_rates_to_euler_rates(roll, pitch, w)  # [φ̇, θ̇, ψ̇] (n, 3)
    depth = _sampled(sim.depth.depth_m, t, sim.depth.t_s, sim.depth.latency_s, how)
    altitude = _sampled(sim.altimeter.altitude_m, t, sim.altimeter.t_s, sim.altimeter.latency_s, how)
    dvl = sim.dvl
    v_body = np.where(dvl.bottom_lock[:, None], dvl.velocity_body_mps, np.nan)
    v_body = _sampled(v_body, t, dvl.t_s, dvl.latency_s, how)
    R = rotation_zyx(np.nan_to_num(roll), np.nan_to_num(pitch), np.nan_to_num(yaw))
    v_ned = np.einsum("nij,nj->ni", R, v_body)
    speed = v_ned[:, 0] * np.cos(yaw) + v_ned[:, 1] * np.sin(yaw)  # along the heading, horizontal
    R_head = R @ p.mount.rotation
    c_roll, c_pitch, c_yaw = euler_zyx(R_head)

    # a GNSS/USBL-like fix of the file's own: the true position plus white noise (navsensors.geodetic_fixes,
    # the simulator's fixes' noise model), at the file's rate (the simulator's own fixes are sparser)
    t_fix = np.arange(0.0, sim.duration_s, 1.0 / position_rate_hz)
    rng = np.random.default_rng(np.random.SeedSequence(sim.seed, spawn_key=(STREAM_POSITION,)))
    true_ne = sim.true_state(t_fix).position_ned[:, :2]
    fix_lat, fix_lon, _ = geodetic_fixes(origin, true_ne, position_sigma_m, rng)
    fix_of_ping = np.searchsorted(t_fix, t, side="right") - 1

    ping_mode = ping_mode_of_beams(p.n_beams)
    assert pings_per_frame(ping_mode) > 0
    system = _SYSTEM_OF_BEAMS[p.n_beams]
    hi = abs(p.frequency_hz - _HIGH_FREQUENCY_HZ[system]) <= abs(p.frequency_hz - _LOW_FREQUENCY_HZ[system])
    c = p.sound_speed_mps
    delay, period, n_samples = _window(p)  # the window aris_scenario made representable
    assert n_samples == p.n_ranges

    def deg(a) -> float:
        return float(np.rad2deg(a))

    def header(k: int) -> dict[str, float]:
        us = int(stamps[k]) // 1000
        h: dict[str, float] = {
            "FrameTime": us,
            "sonarTimeStamp": us,
            "PingMode": ping_mode,
            "FrequencyHiLow": 1 if hi else 0,
            "TheSystemType": system,
            "SonarSerialNumber": serial,
            "SamplePeriod": period,
            "SampleStartDelay": delay,
            "SampleRate": 1e6 / period,
            "SoundSpeed": c,
            "FrameRate": p.frame_rate_hz,
            "CyclePeriod": min(65535, int(round(1e6 / p.frame_rate_hz))),
            "PulseWidth": 10,
            "TransmitEnable": 1,
            "Enable150V": 1,
            "Salinity": 35,
            "LargeLens": 0,
        }
        if "attitude" in groups:
            h.update(Heading=deg(yaw[k]) % 360.0, Pitch=deg(pitch[k]), Roll=deg(roll[k]))
        if "rates" in groups and rates is not None:
            h.update(RollRate=deg(rates[k, 0]), PitchRate=deg(rates[k, 1]), HeadingRate=deg(rates[k, 2]))
        if "depth" in groups:
            h["Depth"] = float(depth[k])
        if "altitude" in groups:
            h["Altitude"] = float(altitude[k])
        if "velocity" in groups:
            h["Velocity"] = float(speed[k])
        if "position" in groups and fix_of_ping[k] >= 0:
            j = fix_of_ping[k]
            h.update(
                Latitude=float(fix_lat[j]),
                Longitude=float(fix_lon[j]),
                GpsTimeAge=max(1, int(round((t[k] - t_fix[j]) * 1e6))),
            )
        if "compass" in groups:
            h.update(
                CompassHeading=deg(c_yaw[k]) % 360.0, CompassPitch=deg(c_pitch[k]), CompassRoll=deg(c_roll[k])
            )
        if "tilt" in groups:
            h["SonarTilt"] = -deg(p.tilt_rad)  # ARIS: negative looks down
        return h  # a NaN is that frame's gap (the reader's rule)

    with ArisWriter(
        path, serial=serial, reordered=reordered, header_id=f"flsight sim {sim.scenario.name}"
    ) as w:
        for k in range(n):
            ping = sim.ping(k)
            if ping.scale != "log_db" or ping.db_range != 80.0:
                raise ScenarioError(
                    sim.scenario._source, "realism", ping.scale, "frames must be 80 dB log codes"
                )
            w.write_frame(np.asarray(ping.image, np.uint8), header(k))
    return ArisFromSimulation(
        path=Path(path),
        frames=n,
        simulation=sim,
        origin=origin,
        fields=groups,
        ping_mode=ping_mode,
        sample_period_us=period,
        sample_start_delay_us=delay,
    )
