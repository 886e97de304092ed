"""Navigation sensors simulated from the true trajectory, each at its own rate with its own noise.

* DVL (Janus, 4 beams at ``beam_angle`` from body z): bottom-track velocity at the DVL,
  ``v_dvl = v_body + ω × r_dvl`` plus bias and white noise; beam slant ranges from rays cast into the
  same scene as the sonar. Bottom lock is lost in dropout windows (given or Poisson-drawn) and when a beam
  finds no bottom within ``max_range_m``; then velocity and ranges are NaN.
* MRU: roll, pitch, yaw with white noise (yaw wrapped to [-π, π)), body rates ``ω`` plus bias and noise.
* Altimeter: range along the body z axis to the first echo (seafloor or object), with noise.
* Depth: NED z of the body origin plus bias and noise.

Each sensor draws from its own random stream, so changing one sensor's settings leaves the others' noise
unchanged. Series are computed once, vectorised, and turned into events on demand.

Realism (sim/realism.py ``NavigationRealism`` and the seed's ``InjectedErrors``; all zero in ``ideal``,
which leaves every sample bit for bit as it was):

* MRU: a constant heading bias ``heading_bias_rad`` plus a heading random walk
  ``W(t) = σ_w Σ √Δt_k z_k`` (``W(0) = 0`` at mission start, ``σ_w`` = heading_random_walk_deg_per_sqrt_s,
  ``z`` drawn from the attitude stream after its white noise); constant roll and pitch biases. Body rates
  are left as they were (a heading bias does not turn).
* DVL: ``v_meas = dvl_scale_factor · v_true + bias + noise`` (the scale acts on the velocity, not on the
  beam ranges); random bottom-lock losses at ``dropout_rate_hz + dvl_dropout_rate_hz`` with the scenario's
  mean duration.
* Altimeter: a fraction ``altimeter_outlier_rate`` of the valid samples is replaced by a wrong echo: with
  probability ½ a fish (or any water-column target), uniform in ``[0, r)`` below the true range ``r``;
  otherwise the second bottom echo (floor, vehicle hull, floor again) at ``2r`` plus the sensor's
  noise, or a fish when ``2r`` lies beyond ``max_range_m``. ``AltimeterSeries.outlier`` marks them (truth
  only; nothing marks them on the bus).
* Time: each stream runs on its own clock, ``errors.<sensor>_clock_offset_s`` ahead of the sonar's (the
  reference), so a sample measured at true time ``t`` is stamped ``t + offset``; it reaches the vehicle's
  computer at ``t + latency_s`` on the reference clock (``delivered_ns``), the order in which
  ``Simulation.events()`` hands the samples on. Both stay strictly increasing per sensor (constant offsets
  added to strictly increasing integer times).

Position fixes (``simulate_position_fixes``; only where ``NavigationRealism.position_fixes``, off in
``ideal``), placed on the Earth through services.common.geodesy.GeoOrigin at the scenario's ``origin``
(the NED (0, 0)); white horizontal noise of σ per axis, :func:`geodetic_fixes` (shared with the ARIS
writer's fixes):

* GNSS (``navigation.gnss``): one fix at the surface before the dive, of the horizontal position where
  the mission starts (the descent is not modelled), stamped at mission start and delivered then: the
  vehicle holds it when the mission's first sample comes.
* USBL (``navigation.usbl``, off unless ``interval_s``): a fix at ``first_s + k·interval_s``, its σ
  ``sigma_floor_m + sigma_slant_fraction·r`` with ``r`` the slant range from the transceiver (3-D, the
  body origin against the transceiver at its depth); stamped when the vehicle was there, delivered
  ``2r/c + latency_s`` later (the reply up, the fix back down over the acoustic link, the processing).
  A fraction ``usbl_outlier_rate`` is off a reflected path: displaced by ``u·r``, ``u`` uniform in
  [0.05, 0.3], in a uniformly drawn direction (``PositionFixSeries.outlier``, truth only).
* Stamps and delivery are on the reference clock (a GNSS-disciplined topside, no clock offset); the series
  is in delivery order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common.geodesy import GeoOrigin
from services.common.geometry import janus_beam_directions, wrap_angle

from .events import AltimeterSample, AttitudeSample, DepthSample, DvlSample, PositionFixSample
from .realism import InjectedErrors, NavigationRealism
from .scenario import AltimeterSpec, AttitudeSpec, DepthSpec, DvlSpec, GnssSpec, UsblSpec
from .scene import Scene
from .trajectory import Trajectory


def sample_times(rate_hz: float, offset_s: float, end_s: float) -> np.ndarray:
    """Sample times (s since mission start) ``offset + k/rate`` up to ``end_s``."""
    n = int(np.floor((end_s - offset_s) * rate_hz + 1e-9)) + 1
    return offset_s + np.arange(max(n, 0)) / rate_hz


def _stamps(start_ns: int, t_s: np.ndarray, offset_s: float = 0.0) -> np.ndarray:
    """UTC ns of times ``t_s`` on a clock ``offset_s`` ahead of the reference (the offset rounded once)."""
    return start_ns + np.round(t_s * 1e9).astype(np.int64) + int(round(offset_s * 1e9))


def _timing(start_ns: int, t_s: np.ndarray, clock_offset_s: float, latency_s: float):
    """Per sample: (stamp on the sensor's clock, delivery on the reference clock), as Python ints."""
    stamps = _stamps(start_ns, t_s, clock_offset_s).tolist()
    return zip(stamps, _stamps(start_ns, t_s, latency_s).tolist(), strict=True)


def dropout_windows(
    spec: DvlSpec, end_s: float, rng: np.random.Generator, extra_rate_hz: float = 0.0
) -> list[tuple[float, float]]:
    """Configured dropout windows plus Poisson-drawn ones (rate ``dropout_rate_hz + extra_rate_hz``, the
    scenario's mean duration)."""
    windows = [(float(a), float(b)) for a, b in spec.dropout_windows_s]
    rate = spec.dropout_rate_hz + extra_rate_hz
    if rate > 0:
        count = rng.poisson(rate * end_s)
        starts = np.sort(rng.uniform(0.0, end_s, count))
        durations = rng.exponential(spec.dropout_duration_s, count)
        windows += [(float(s), float(s + d)) for s, d in zip(starts, durations, strict=True)]
    return windows


@dataclass(frozen=True)
class DvlSeries:
    """DVL samples: t_s (n,), velocity (n,3) m/s (NaN without lock), lock (n,), ranges (n,4), dirs (4,3)."""

    t_s: np.ndarray
    velocity_body_mps: np.ndarray
    bottom_lock: np.ndarray
    beam_ranges_m: np.ndarray
    beam_directions_body: np.ndarray
    velocity_sigma_mps: float
    windows_s: list[tuple[float, float]]
    clock_offset_s: float = 0.0  # the DVL's clock against the sonar's
    latency_s: float = 0.0  # measurement to delivery

    def events(self, start_ns: int):
        timing = _timing(start_ns, self.t_s, self.clock_offset_s, self.latency_s)
        for i, (stamp, delivered) in enumerate(timing):
            yield DvlSample(
                stamp,
                i,
                self.velocity_body_mps[i],
                bool(self.bottom_lock[i]),
                self.beam_ranges_m[i],
                self.beam_directions_body,
                self.velocity_sigma_mps,
                delivered_ns=delivered,
            )


def dvl_beam_directions(spec: DvlSpec) -> np.ndarray:
    """Unit beam directions (4,3) in the body frame FRD."""
    return janus_beam_directions(np.deg2rad(spec.beam_angle_deg), np.deg2rad(spec.beam_azimuths_deg))


def simulate_dvl(
    spec: DvlSpec,
    traj: Trajectory,
    scene: Scene,
    end_s: float,
    rng: np.random.Generator,
    realism: NavigationRealism | None = None,
    errors: InjectedErrors | None = None,
) -> DvlSeries:
    """DVL series over ``[offset, end_s]`` (see the module docstring; no realism/errors: ideal)."""
    realism = NavigationRealism() if realism is None else realism
    errors = InjectedErrors() if errors is None else errors
    t = sample_times(spec.rate_hz, spec.offset_s, end_s)
    st = traj.state(t)
    lever = np.asarray(spec.lever_arm_m, float)
    dirs_body = dvl_beam_directions(spec)
    origin = st.position_ned + st.R_world_body @ lever  # (n,3)
    dirs_world = np.einsum("nij,bj->nbi", st.R_world_body, dirs_body)  # (n,4,3)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        hits = scene.cast(np.repeat(origin, 4, axis=0), dirs_world.reshape(-1, 3))
    true_ranges = hits.t.reshape(-1, 4)
    ranges = true_ranges + spec.range_sigma_m * rng.standard_normal(true_ranges.shape)
    v_true = st.velocity_body + np.cross(st.omega_body, lever)
    velocity = (
        errors.dvl_scale_factor * v_true
        + np.asarray(spec.velocity_bias_mps)
        + spec.velocity_sigma_mps * rng.standard_normal(v_true.shape)
    )
    windows = dropout_windows(spec, end_s, rng, realism.dvl_dropout_rate_hz)
    lock = np.all(np.isfinite(true_ranges) & (true_ranges <= spec.max_range_m), axis=1)
    for a, b in windows:
        lock &= ~((t >= a) & (t < b))
    velocity[~lock] = np.nan
    ranges[~lock] = np.nan
    return DvlSeries(
        t,
        velocity,
        lock,
        ranges,
        dirs_body,
        spec.velocity_sigma_mps,
        windows,
        errors.dvl_clock_offset_s,
        realism.latency_s,
    )


@dataclass(frozen=True)
class AttitudeSeries:
    """MRU samples: t_s (n,), roll/pitch/yaw (n,) rad, rates (n,3) rad/s body (None if not provided)."""

    t_s: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    rates_body_radps: np.ndarray | None
    sigma_rad: np.ndarray
    rate_sigma_radps: float
    clock_offset_s: float = 0.0  # the MRU's clock against the sonar's
    latency_s: float = 0.0  # measurement to delivery

    def events(self, start_ns: int):
        timing = _timing(start_ns, self.t_s, self.clock_offset_s, self.latency_s)
        for i, (stamp, delivered) in enumerate(timing):
            rates = None if self.rates_body_radps is None else self.rates_body_radps[i]
            yield AttitudeSample(
                stamp,
                i,
                float(self.roll[i]),
                float(self.pitch[i]),
                float(self.yaw[i]),
                rates,
                self.sigma_rad,
                self.rate_sigma_radps,
                delivered_ns=delivered,
            )


def heading_random_walk(t_s: np.ndarray, sigma_rad_per_sqrt_s: float, z: np.ndarray) -> np.ndarray:
    """``W(t_k) = σ Σ_{j≤k} √(t_j - t_{j-1}) z_j`` with ``t_{-1} = 0`` (mission start): a Wiener process."""
    dt = np.diff(t_s, prepend=0.0)
    return sigma_rad_per_sqrt_s * np.cumsum(np.sqrt(np.maximum(dt, 0.0)) * z)


def simulate_attitude(
    spec: AttitudeSpec,
    traj: Trajectory,
    end_s: float,
    rng: np.random.Generator,
    realism: NavigationRealism | None = None,
    errors: InjectedErrors | None = None,
) -> AttitudeSeries:
    """MRU series over ``[offset, end_s]`` (no realism/errors: ideal)."""
    realism = NavigationRealism() if realism is None else realism
    errors = InjectedErrors() if errors is None else errors
    t = sample_times(spec.rate_hz, spec.offset_s, end_s)
    st = traj.state(t)
    srp = np.deg2rad(spec.roll_pitch_sigma_deg)
    sy = np.deg2rad(spec.yaw_sigma_deg)
    sr = np.deg2rad(spec.rate_sigma_dps)
    noise = rng.standard_normal((t.size, 3))
    roll = st.roll + srp * noise[:, 0]
    pitch = st.pitch + srp * noise[:, 1]
    yaw = wrap_angle(st.yaw + sy * noise[:, 2])
    rate_noise = rng.standard_normal((t.size, 3))
    rates = st.omega_body + np.deg2rad(np.asarray(spec.rate_bias_dps)) + sr * rate_noise
    # realism, drawn after the white noise so that the noise is the same with it or without
    sigma_walk = np.deg2rad(realism.heading_random_walk_deg_per_sqrt_s)
    walk = heading_random_walk(t, sigma_walk, rng.standard_normal(t.size))
    heading_error = errors.heading_bias_rad + walk
    if np.any(heading_error != 0.0):
        yaw = wrap_angle(st.yaw + sy * noise[:, 2] + heading_error)
    if errors.roll_bias_rad:
        roll = roll + errors.roll_bias_rad
    if errors.pitch_bias_rad:
        pitch = pitch + errors.pitch_bias_rad
    return AttitudeSeries(
        t,
        roll,
        pitch,
        yaw,
        rates if spec.provide_rates else None,
        np.array([srp, srp, sy]),
        float(sr),
        errors.attitude_clock_offset_s,
        realism.latency_s,
    )


@dataclass(frozen=True)
class AltimeterSeries:
    """Altimeter samples (only where an echo was found within range): t_s (n,), altitude_m (n,)."""

    t_s: np.ndarray
    altitude_m: np.ndarray
    sigma_m: float
    outlier: np.ndarray | None = None  # (n,) bool: the sample is a wrong echo (truth only)
    clock_offset_s: float = 0.0  # the altimeter's clock against the sonar's
    latency_s: float = 0.0  # measurement to delivery

    def events(self, start_ns: int):
        timing = _timing(start_ns, self.t_s, self.clock_offset_s, self.latency_s)
        for i, (stamp, delivered) in enumerate(timing):
            yield AltimeterSample(stamp, i, float(self.altitude_m[i]), self.sigma_m, delivered_ns=delivered)


def simulate_altimeter(
    spec: AltimeterSpec,
    traj: Trajectory,
    scene: Scene,
    end_s: float,
    rng: np.random.Generator,
    realism: NavigationRealism | None = None,
    errors: InjectedErrors | None = None,
) -> AltimeterSeries:
    """Altimeter series over ``[offset, end_s]`` (no realism/errors: ideal)."""
    realism = NavigationRealism() if realism is None else realism
    errors = InjectedErrors() if errors is None else errors
    t = sample_times(spec.rate_hz, spec.offset_s, end_s)
    st = traj.state(t)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        hits = scene.cast(st.position_ned, st.R_world_body[:, :, 2])
    rng_noise = spec.sigma_m * rng.standard_normal(t.size)
    ok = np.isfinite(hits.t) & (hits.t <= spec.max_range_m)
    measured = hits.t + rng_noise
    # outliers, drawn after the noise (three uniforms per sample, whatever the rate)
    pick, kind, frac = rng.uniform(size=(3, t.size))
    outlier = ok & (pick < realism.altimeter_outlier_rate)
    with np.errstate(invalid="ignore"):
        second = outlier & (kind < 0.5) & (2.0 * hits.t <= spec.max_range_m)
    fish = outlier & ~second
    measured[second] = 2.0 * hits.t[second] + rng_noise[second]
    measured[fish] = frac[fish] * hits.t[fish]
    return AltimeterSeries(
        t[ok], measured[ok], spec.sigma_m, outlier[ok], errors.altimeter_clock_offset_s, realism.latency_s
    )


@dataclass(frozen=True)
class DepthSeries:
    """Depth samples: t_s (n,), depth_m (n,)."""

    t_s: np.ndarray
    depth_m: np.ndarray
    sigma_m: float
    clock_offset_s: float = 0.0  # the depth sensor's clock against the sonar's
    latency_s: float = 0.0  # measurement to delivery

    def events(self, start_ns: int):
        timing = _timing(start_ns, self.t_s, self.clock_offset_s, self.latency_s)
        for i, (stamp, delivered) in enumerate(timing):
            yield DepthSample(stamp, i, float(self.depth_m[i]), self.sigma_m, delivered_ns=delivered)


def simulate_depth(
    spec: DepthSpec,
    traj: Trajectory,
    end_s: float,
    rng: np.random.Generator,
    realism: NavigationRealism | None = None,
    errors: InjectedErrors | None = None,
) -> DepthSeries:
    """Depth series over ``[offset, end_s]`` (no realism/errors: ideal)."""
    realism = NavigationRealism() if realism is None else realism
    errors = InjectedErrors() if errors is None else errors
    t = sample_times(spec.rate_hz, spec.offset_s, end_s)
    z = traj.state(t).position_ned[:, 2]
    return DepthSeries(
        t,
        z + spec.bias_m + spec.sigma_m * rng.standard_normal(t.size),
        spec.sigma_m,
        errors.depth_clock_offset_s,
        realism.latency_s,
    )


def geodetic_fixes(
    origin: GeoOrigin, true_ne: np.ndarray, sigma_m, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fixes of horizontal positions ``true_ne`` (n, 2) (m, local NED of ``origin``) with white noise of
    ``sigma_m`` per axis (a scalar or one per fix): ``(lat_deg, lon_deg, noisy_ne)``, the noise drawn as
    one ``standard_normal((n, 2))``."""
    true_ne = np.asarray(true_ne, float).reshape(-1, 2)
    sigma = np.asarray(sigma_m, float)
    sigma = sigma.reshape(-1, 1) if sigma.ndim else sigma
    noisy = true_ne + sigma * rng.standard_normal(true_ne.shape)
    lat, lon = origin.to_geodetic(noisy[:, 0], noisy[:, 1])
    return np.atleast_1d(np.asarray(lat, float)), np.atleast_1d(np.asarray(lon, float)), noisy


@dataclass(frozen=True)
class PositionFixSeries:
    """Position fixes in delivery order: t_s (n,) when the vehicle was there, delivered_s (n,) when the fix
    reached it (s since mission start, reference clock), latitude/longitude (n,) deg, sigma_m (n,) per
    horizontal axis, sensor (n,) 'gnss' | 'usbl', slant_range_m (n,) (NaN for GNSS), outlier (n,) (truth
    only), true_ne (n, 2) and measured_ne (n, 2) in the scenario's NED (truth only)."""

    t_s: np.ndarray
    delivered_s: np.ndarray
    latitude_deg: np.ndarray
    longitude_deg: np.ndarray
    sigma_m: np.ndarray
    sensor: tuple[str, ...]
    slant_range_m: np.ndarray
    outlier: np.ndarray
    true_ne: np.ndarray
    measured_ne: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.size)

    def events(self, start_ns: int):
        stamps = _stamps(start_ns, self.t_s).tolist()
        delivered = _stamps(start_ns, self.delivered_s).tolist()
        for i, (stamp, d) in enumerate(zip(stamps, delivered, strict=True)):
            yield PositionFixSample(
                stamp,
                i,
                float(self.latitude_deg[i]),
                float(self.longitude_deg[i]),
                float(self.sigma_m[i]),
                self.sensor[i],
                delivered_ns=d,
            )


def usbl_sigma(spec: UsblSpec, slant_range_m) -> np.ndarray:
    """1-σ per horizontal axis of a USBL fix at slant range ``r`` (m): ``floor + fraction·r``."""
    return spec.sigma_floor_m + spec.sigma_slant_fraction * np.asarray(slant_range_m, float)


def simulate_position_fixes(
    gnss: GnssSpec,
    usbl: UsblSpec,
    origin: GeoOrigin,
    traj: Trajectory,
    end_s: float,
    rng: np.random.Generator,
    realism: NavigationRealism | None = None,
) -> PositionFixSeries:
    """GNSS at the surface and USBL fixes over ``[0, end_s]`` (see the module docstring); none where the
    realism has ``position_fixes`` off (the ideal default). GNSS and USBL draw from two streams spawned
    from ``rng`` (GNSS: 2 normals; USBL: 3 uniforms per fix, outlier pick, magnitude and direction, then
    2 normals per fix), so one's settings never shift the other's noise."""
    realism = NavigationRealism() if realism is None else realism
    on = realism.position_fixes
    parts: list[tuple] = []  # (t, delivered, lat, lon, true_ne, measured_ne, sigma, sensor, slant, outlier)
    gnss_rng, usbl_rng = rng.spawn(2)  # one sensor's settings never shift the other's draws
    if on and gnss.enabled:
        t0 = np.zeros(1)
        true0 = traj.state(t0).position_ned[:, :2]
        lat, lon, meas = geodetic_fixes(origin, true0, gnss.sigma_m, gnss_rng)
        parts.append((t0, t0, lat, lon, true0, meas, np.full(1, gnss.sigma_m), ["gnss"], np.full(1, np.nan),
                      np.zeros(1, bool)))  # fmt: skip
    if on and usbl.interval_s is not None:
        first = usbl.interval_s if usbl.first_s is None else usbl.first_s
        t_u = sample_times(1.0 / usbl.interval_s, first, end_s)
        p = traj.state(t_u).position_ned.reshape(-1, 3)
        xcvr = np.array([*usbl.transceiver_ne_m, usbl.transceiver_depth_m], float)
        r = np.linalg.norm(p - xcvr, axis=1)
        sigma = usbl_sigma(usbl, r)
        # outliers first (3 uniforms per fix, whatever the rate), then the noise (geodetic_fixes)
        pick, mag, ang = usbl_rng.uniform(size=(3, t_u.size))
        outlier = pick < realism.usbl_outlier_rate
        d = ((0.05 + 0.25 * mag) * r * outlier)[:, None] * np.column_stack(
            [np.cos(2 * np.pi * ang), np.sin(2 * np.pi * ang)]
        )
        lat, lon, meas = geodetic_fixes(origin, p[:, :2] + d, sigma, usbl_rng)
        delivered = t_u + 2.0 * r / usbl.sound_speed_mps + usbl.latency_s
        parts.append((t_u, delivered, lat, lon, p[:, :2], meas, sigma, ["usbl"] * t_u.size, r, outlier))
    if not parts:
        e = np.zeros(0)
        return PositionFixSeries(e, e, e, e, e, (), e, np.zeros(0, bool), np.zeros((0, 2)), np.zeros((0, 2)))
    t, deliv, lat, lon, true_ne, meas, sig, sensors, slant, outl = (
        np.concatenate([np.asarray(q[k]) for q in parts]) for k in range(10)
    )
    order = np.argsort(deliv, kind="stable")
    return PositionFixSeries(
        t[order],
        deliv[order],
        lat[order],
        lon[order],
        sig[order],
        tuple(str(x) for x in sensors[order]),
        slant[order],
        outl[order].astype(bool),
        true_ne[order],
        meas[order],
    )
