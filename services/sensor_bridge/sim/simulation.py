"""The sensor-bridge simulator: one scenario in, time-ordered sonar pings and navigation samples out.

Physics, in twenty lines (items 1-10 are the ``ideal`` world; 11 says what realism adds):

1. World NED, body FRD, ZYX attitude (services.common.geometry). The seafloor is a plane
   ``depth = d0 + g_n·n + g_e·e`` (plus ripples and a random texture where the scenario or realism asks:
   scene.SeafloorModel); objects stand on it (heights are tops above the floor under their centre).
2. The vehicle flies the waypoints at constant speed and altitude; turns are arcs at a set yaw rate, and
   small roll/pitch/yaw/heave sinusoids ride on top. All of it is analytic, so velocity and body rates are
   exact derivatives of the pose (trajectory.py).
3. The sonar sits at a lever arm and tilt (geometry.SonarMount); its pose is geometry.sonar_pose.
4. Each beam is sampled by rays across its vertical width ``s`` (and, optionally, its horizontal width), each
   weighted by a Gaussian two-way beam pattern that is ``beam_edge_db`` down at ±s/2.
5. Every ray finds its first hit among seafloor, boxes, cylinders, spheres, moored spheres (with tether) and
   hull-like wrecks: range and incidence. What a hit hides gets no energy: shadows. The water column returns
   nothing, so before the effective-region boundary (geometry.effective_region) a beam holds noise only.
6. Backscatter per unit intercepted power is Lambertian (``μ cos i``) plus a specular lobe, per material.
7. A ray's echo is spread over the ranges its elevation slab covers (``|dr/de|·Δe``) and integrated exactly
   into the profile's range cells; time-varied gain removes spreading.
8. Amplitude = |coherent part + complex Gaussian (diffuse echo + noise floor)|: Rayleigh speckle on the
   seafloor (std/mean ≈ 0.523), Rician on hard targets. Same seed → same bytes.
9. Ground truth (objects, seafloor, true pose at every ping) is read off the same scene and trajectory.
10. DVL (with bottom-lock dropouts and beam ranges cast into the scene), MRU, altimeter and depth sample the
    true trajectory at their own rates with their own noise streams (navsensors.py); GNSS at the surface
    and USBL give geodetic fixes through the scenario's ``origin`` where the realism lets them speak.
11. Realism (realism.py): the sensors carry this seed's biases, DVL scale, altimeter outliers, clock
    offsets and latency (navsensors.py); the imager renders the true sonar (``true_profile``: tilt, lever arm
    and sound speed with the seed's calibration errors) while the stack is told the nominal ``profile``, with
    beam tails, range blur, leakage, correlated speckle, a TVG residual, water-column and surface echoes,
    stored as u8 log dB (imaging.py). Per-ping truth of what the image shows: ``truth(seq)`` (truth.py).
"""

from __future__ import annotations

import dataclasses
import heapq
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from services.common.geodesy import GeoOrigin

from .events import EVENT_ORDER, Event, SonarPing, TruePose
from .guidance import FlyCommand, Guidance
from .imaging import SonarImager
from .loading import check_scenario, load_scenario
from .navsensors import (
    AltimeterSeries,
    AttitudeSeries,
    DepthSeries,
    DvlSeries,
    PositionFixSeries,
    simulate_altimeter,
    simulate_attitude,
    simulate_depth,
    simulate_dvl,
    simulate_position_fixes,
)
from .profiles import SonarProfile, resolve_profile
from .realism import InjectedErrors, Realism, RealismSpec, draw_errors, resolve_realism
from .scenario import Scenario
from .scene import GroundTruth, build_scene
from .trajectory import Trajectory, TrajectoryState
from .truth import PingTruth, ping_truth

# Independent random streams (SeedSequence spawn keys), so one sensor's draws never shift another's.
STREAM_SONAR, STREAM_DVL, STREAM_ATTITUDE, STREAM_ALTIMETER, STREAM_DEPTH, STREAM_ERRORS = range(6)
STREAM_WORLD = 6  # seafloor texture and other per-seed features of the world
STREAM_SPECKLE = 7  # the complex speckle field of each ping (spawn key (7, seq)), shared by neighbours
STREAM_POSITION = 8  # the position fixes (GNSS, USBL: navsensors.simulate_position_fixes)
NAV_TAIL_S = 0.5  # navigation runs on this long after the last ping, so every ping can be interpolated


class Simulation:
    """A simulated mission from a :class:`Scenario` (or a shipped scenario name / YAML path).

    ``seed`` overrides the scenario's seed; ``realism`` its realism (a preset name or a
    :class:`~.realism.RealismSpec`). Deterministic: the same scenario, seed and realism give the same bytes.
    """

    def __init__(
        self,
        scenario: Scenario | str | Path,
        seed: int | None = None,
        realism: RealismSpec | str | None = None,
    ) -> None:
        if isinstance(scenario, Scenario):
            check_scenario(scenario)  # (load_scenario has done this for files)
        else:
            scenario = load_scenario(scenario)
        if realism is not None:
            scenario = scenario.model_copy(update={"realism": RealismSpec.model_validate(realism)})
        self.scenario = scenario
        self.seed = int(scenario.seed if seed is None else seed)
        self.realism: Realism = resolve_realism(scenario.realism)
        """The knobs in force (sim/realism.py)."""
        self.errors: InjectedErrors = draw_errors(self.realism, self._rng(STREAM_ERRORS))
        """The errors this seed drew: used by the simulator, never handed to the stack."""
        self.profile: SonarProfile = resolve_profile(scenario.profile_spec())
        """The sonar as the stack is told it is (nominal tilt, lever arm, sound speed)."""
        self.true_profile: SonarProfile = true_profile(self.profile, self.errors)
        """The sonar as it really is (nominal + this seed's calibration errors); what the imager uses."""
        self.scene = build_scene(scenario, self.realism.seafloor, self._rng(STREAM_WORLD))
        self.n_pings = scenario.frames
        self.ping_times_s = scenario.sonar_offset_s + np.arange(self.n_pings) / self.profile.frame_rate_hz
        self.duration_s = float(self.ping_times_s[-1] + NAV_TAIL_S)
        self.trajectory = Trajectory(
            scenario.trajectory,
            scenario.vehicle,
            self.scene.seafloor,
            duration_s=self.duration_s,
            source=scenario._source,
        )
        self.imager = SonarImager(self.true_profile, self.scene, self.realism.imaging, self.errors)
        self.start_ns = scenario.start_ns
        self.origin = GeoOrigin(scenario.origin.lat_deg, scenario.origin.lon_deg)
        """WGS 84 of the NED (0, 0) (the scenario's ``origin``): where the position fixes are placed."""
        self.guidance = Guidance(self.trajectory, scenario.vehicle.camera.model())
        """The vehicle flying mission commands (:meth:`fly`); without any it flies the survey."""
        self.flown: list[tuple[float, FlyCommand]] = []
        """The commands flown, with the time (s after start) each took effect."""
        self._plan_version = 0
        self._simulate_sensors()

    def _simulate_sensors(self) -> None:
        """The navigation sensors over the whole mission, on the trajectory as it stands. Their noise is
        drawn per sample from their own streams, whatever the vehicle flies, so a replan from a time on
        leaves every sample measured before it as it was."""
        nav = self.scenario.navigation
        # the sensors' errors (navsensors.py): biases, scale, outliers, clock offsets and latency
        knobs, errs, end = self.realism.navigation, self.errors, self.duration_s
        self.dvl: DvlSeries = simulate_dvl(
            nav.dvl, self.trajectory, self.scene, end, self._rng(STREAM_DVL), knobs, errs
        )
        self.attitude: AttitudeSeries = simulate_attitude(
            nav.attitude, self.trajectory, end, self._rng(STREAM_ATTITUDE), knobs, errs
        )
        self.altimeter: AltimeterSeries = simulate_altimeter(
            nav.altimeter, self.trajectory, self.scene, end, self._rng(STREAM_ALTIMETER), knobs, errs
        )
        self.depth: DepthSeries = simulate_depth(
            nav.depth, self.trajectory, end, self._rng(STREAM_DEPTH), knobs, errs
        )
        self.position_fixes: PositionFixSeries = simulate_position_fixes(
            nav.gnss, nav.usbl, self.origin, self.trajectory, end, self._rng(STREAM_POSITION), knobs
        )
        """GNSS at the surface and USBL fixes (empty unless the realism's ``position_fixes`` is on)."""

    # -- the vehicle flying commands (closed loop, issue 19) ----------------------------------

    def fly(self, t_s: float, command: FlyCommand) -> bool:
        """The vehicle flies ``command`` from ``t_s`` (s after mission start) on (sim/guidance.py): the
        trajectory after ``t_s`` and the navigation samples measured after it change, nothing before.
        :meth:`events`, iterating, goes on from the last event it gave with the new plan; ``t_s`` must not
        be before that event's delivery. Returns whether the vehicle flies it (a hold is not flown)."""
        leg = self.guidance.fly(float(t_s), command)
        if leg is None:
            return False
        self.flown.append((float(t_s), command))
        self._simulate_sensors()
        self._plan_version += 1
        return True

    def _rng(self, *key: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=tuple(key)))

    # -- time ---------------------------------------------------------------------------------

    def stamp_ns(self, t_s: float) -> int:
        """UTC nanoseconds of ``t_s`` seconds after mission start."""
        return self.start_ns + int(round(t_s * 1e9))

    def time_s(self, stamp_ns: int) -> float:
        """Seconds after mission start of a UTC-ns stamp."""
        return (int(stamp_ns) - self.start_ns) * 1e-9

    @property
    def ping_stamps_ns(self) -> np.ndarray:
        """Stamps (UTC ns) of every ping."""
        return self.start_ns + np.round(self.ping_times_s * 1e9).astype(np.int64)

    # -- truth --------------------------------------------------------------------------------

    def ground_truth(self) -> GroundTruth:
        """Objects (id, shape, footprint, top height, seafloor depth under it) and the seafloor model."""
        return self.scene.ground_truth()

    def true_state(self, t_s) -> TrajectoryState:
        """The true trajectory state at times ``t_s`` (s after mission start), vectorised."""
        return self.trajectory.state(t_s)

    def true_pose(self, stamp_ns: int) -> TruePose:
        """The vehicle's true pose at a stamp (UTC ns)."""
        return _pose(int(stamp_ns), self.trajectory.state(self.time_s(stamp_ns)))

    # -- sonar --------------------------------------------------------------------------------

    def ping(self, seq: int) -> SonarPing:
        """Ping ``seq`` (0-based); any ping can be rendered on its own, in any order, with the same bytes.

        Randomness: ``_rng(STREAM_SONAR, seq)`` (near-field clutter, water column, white speckle in the ideal
        world) and, for correlated speckle, the white fields of this ping and the previous one,
        ``_rng(STREAM_SPECKLE, k)`` (ping 0's previous field: ``_rng(STREAM_SPECKLE, 0, 1)``).
        """
        if not 0 <= seq < self.n_pings:
            raise IndexError(f"ping {seq} outside 0..{self.n_pings - 1}")
        stamp = int(self.ping_stamps_ns[seq])
        st = self.trajectory.state(self.time_s(stamp))
        imager = self.imager
        white = None
        if imager.correlated_speckle:

            def rng_of(k: int) -> np.random.Generator:
                return self._rng(STREAM_SPECKLE, k) if k >= 0 else self._rng(STREAM_SPECKLE, 0, 1)

            white = (imager.cached_white(seq, rng_of), imager.cached_white(seq - 1, rng_of))
        image = imager.render(st.position_ned[0], st.R_world_body[0], self._rng(STREAM_SONAR, seq), white)
        return SonarPing(
            stamp_ns=stamp,
            seq=seq,
            image=image,
            true_pose=_pose(stamp, st),
            scale=imager.scale,
            db_range=imager.db_range,
        )

    def truth(self, seq: int) -> PingTruth:
        """Per-ping truth of ping ``seq`` (sim/truth.py): echo centroid, image footprint and bounding box of
        every object in view, the seafloor onset range per beam. For the scorer only, never the bus."""
        if not 0 <= seq < self.n_pings:
            raise IndexError(f"ping {seq} outside 0..{self.n_pings - 1}")
        stamp = int(self.ping_stamps_ns[seq])
        st = self.trajectory.state(self.time_s(stamp))
        p, R = self.imager.sonar_pose(st.position_ned[0], st.R_world_body[0])
        return ping_truth(self.imager, self.scene, seq, stamp, p, R)

    def pings(self) -> Iterator[SonarPing]:
        """Every ping in order."""
        for seq in range(self.n_pings):
            yield self.ping(seq)

    # -- the event stream ---------------------------------------------------------------------

    def _sonar_events(self, first_seq: int = 0) -> Iterator[Event]:
        for seq in range(first_seq, self.n_pings):
            ping = self.ping(seq)
            yield ping.true_pose
            yield ping

    def _merged(self, after: tuple | None) -> Iterator[Event]:
        first = 0
        if after is not None:  # the pings not yet given (a ping's pose and image share its stamp)
            first = int(np.searchsorted(self.ping_stamps_ns, after[0], side="left"))
        streams = [
            self._sonar_events(first),
            self.attitude.events(self.start_ns),
            self.dvl.events(self.start_ns),
            self.depth.events(self.start_ns),
            self.altimeter.events(self.start_ns),
            self.position_fixes.events(self.start_ns),
        ]
        return heapq.merge(*streams, key=_event_key)

    def events(self) -> Iterator[Event]:
        """Every event of the mission in delivery order (ties: truth, attitude, DVL, depth, altimeter, fix,
        ping).

        A navigation sample comes when it is delivered (``delivered_ns``: measured + latency, on the
        sonar's clock) and carries its sensor's stamp (``stamp_ns``), so with realism a sample may come
        after a ping stamped later than it; each sensor's samples stay in order. After :meth:`fly` the
        stream goes on, from the event after the last one given, on the new plan.
        """
        last: tuple | None = None
        while True:
            version = self._plan_version
            for e in self._merged(last):
                key = _event_key(e)
                if last is not None and key <= last:
                    continue
                last = key
                yield e
                if self._plan_version != version:
                    break  # the vehicle flies a new plan from here on
            else:
                return

    def last_time_s(self, event: Event) -> float:
        """When ``event`` reached the vehicle's computer (s after mission start): the earliest a command
        given after it can take effect."""
        return self.time_s(_delivery_ns(event))


def _event_key(e: Event) -> tuple:
    return (_delivery_ns(e), EVENT_ORDER[type(e)], getattr(e, "seq", 0))


def _delivery_ns(e: Event) -> int:
    """When an event reaches the vehicle's computer (reference clock): a sample's delivery, else its stamp."""
    d = getattr(e, "delivered_ns", None)
    return e.stamp_ns if d is None else d


def true_profile(nominal: SonarProfile, errors: InjectedErrors) -> SonarProfile:
    """The sonar as mounted: tilt + tilt_error_rad, lever arm + lever_arm_error_m, sound speed ×
    sound_speed_factor (the imager renders with it; the stack only ever hears ``nominal``). Without
    calibration errors, ``nominal`` itself."""
    e = errors
    lever = tuple(float(a) + float(b) for a, b in zip(nominal.lever_arm_m, e.lever_arm_error_m, strict=True))
    if e.tilt_error_rad == 0.0 and lever == tuple(nominal.lever_arm_m) and e.sound_speed_factor == 1.0:
        return nominal
    return dataclasses.replace(
        nominal,
        tilt_rad=nominal.tilt_rad + errors.tilt_error_rad,
        lever_arm_m=lever,
        sound_speed_mps=nominal.sound_speed_mps * errors.sound_speed_factor,
    )


def _pose(stamp_ns: int, st: TrajectoryState) -> TruePose:
    """The first state of ``st`` as a :class:`TruePose`."""
    return TruePose(
        stamp_ns=stamp_ns,
        position_ned=st.position_ned[0],
        roll=float(st.roll[0]),
        pitch=float(st.pitch[0]),
        yaw=float(st.yaw[0]),
        velocity_body=st.velocity_body[0],
        omega_body=st.omega_body[0],
        altitude_m=float(st.altitude_m[0]),
        velocity_ned=st.velocity_ned[0],
        euler_rates=st.euler_rates[0],
    )
