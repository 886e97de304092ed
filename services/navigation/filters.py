"""The dead-reckoning filter of the navigation core: the position integrates the DVL's velocities, a
Kalman filter smooths them for the published velocity and bridges dropouts.

**The position and its covariance (why raw samples).** The chain's position integrates the trapezoid of
the *measured* world velocities ``R·u_k`` between DVL samples (paper 000 eq. 4, ``ṗ = R(φ, θ, ψ)·v_b``):
``p_{k+1} = p_k + Δt/2·(R_k u_k + R_{k+1} u_{k+1})``. Its error is then the integrated measurement noise and
nothing else the vehicle does: for any motion the DVL resolves, the trapezoid of the true velocities
misses the true displacement only by the Brownian-bridge term ``q Δt³/12`` of the accelerations between
two samples. So the covariance is that of the estimator actually used, whatever the vehicle's
accelerations, and needs no model of them. (Integrating a Kalman-*filtered* velocity instead gains no
accuracy, as the filter's DC gain is 1, and its covariance is right only where the vehicle accelerates
exactly as the filter's process noise says: 2.6 times the true error variance at a steady 1 m/s.) The
error state is ``[δp_world (3), e_u (3)]``, ``e_u`` the error of the body velocity ``u`` the chain
integrates (the sample's own noise, ``var R_k``, where one was measured)::

    measured at k+1:  δp' = δp + Δt/2·R_k e_u + Δt/2·R_{k+1} n_{k+1} + b,   e_u' = n_{k+1}
    coast (held u):   δp' = δp + Δt·R e_u - Δt/2·R w + b,                  e_u' = e_u - w

with ``n ~ N(0, R_meas)``, ``w ~ N(0, qΔt I)`` the drift of the true velocity from the held one (white
acceleration of density ``q``), and ``b ~ N(0, qΔt³/12 I)`` the bridge term, independent of ``w``. The
coast's covariance is therefore the integrated random walk ``F P Fᵀ + Q``, ``F = [[I, Δt·R], [0, I]]``,
``Q = q·[[Δt³/3·I, Δt²/2·R], [Δt²/2·Rᵀ, Δt·I]]``.

**The velocity.** An AUV's body velocity changes slowly (large inertia, thrust-limited accelerations of a
few cm/s²), and a coordinated turn keeps it nearly constant *in the body frame* while it rotates in the
world. So the published velocity is filterpy's :class:`~filterpy.kalman.KalmanFilter` over the body
velocity ``v_b``, a random walk driven by white acceleration of density ``q`` (m²/s³), measured directly
by the DVL (linear: the plain Kalman filter is exact). It is what the tracker and the status read; the
position does not integrate it. During a bottom-lock dropout both the filter and the chain hold the last
velocity, their covariances growing as the coast's ``q`` says: the honest "last good velocity, inflating".
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from ..common.deferred import import_at_start

import_at_start("filterpy.kalman")  # used by VelocityFilter; imported at the service's start (deferred.py)

__all__ = ["FixTrack", "VelocityFilter", "PositionCovarianceModel", "SeafloorTracker", "SourceErrorModel"]


@dataclass(slots=True)
class PositionCovarianceModel:
    """Closed-form propagation of the position covariance from one filter node, for per-ping queries.

    With no measurement in between, ``P_pp(τ) = A + τ·S + τ²·C + (q τ³/3)·I`` where, at the node,
    ``A = P_pp``, ``S = P_pu Rᵀ + R P_up``, ``C = R P_uu Rᵀ`` (world frame, m², m²/s, m²/s²) — the
    position block of the coast's ``F P Fᵀ + Q`` above with ``R`` frozen at the node (inside a segment
    whose end was measured it is a bound within a few mm² of the trapezoid's). All as row-major 9-tuples
    of plain floats so a query costs a few microseconds. ``vv`` is the Kalman filter's covariance of the
    published velocity (body, m²/s²), not ``P_uu``.
    """

    A: tuple
    S: tuple
    C: tuple
    vv: tuple
    q: float

    def position_cov(self, tau_s: float) -> list[float]:
        """Position covariance (world NED, m²) ``tau_s`` seconds after the node, row-major 9 floats."""
        t2 = tau_s * tau_s
        out = [a + tau_s * s + t2 * c for a, s, c in zip(self.A, self.S, self.C, strict=True)]
        extra = self.q * t2 * tau_s / 3.0
        out[0] += extra
        out[4] += extra
        out[8] += extra
        return out

    def velocity_cov(self, tau_s: float) -> list[float]:
        """Body-velocity covariance (m²/s²) ``tau_s`` seconds after the node: ``P_vv + q τ I``."""
        out = list(self.vv)
        extra = self.q * tau_s
        out[0] += extra
        out[4] += extra
        out[8] += extra
        return out


class VelocityFilter:
    """The chain's error covariance and the smoothed body velocity (see the module docstring).

    ``q``: white-acceleration spectral density (m²/s³) of the body velocity. ``initial_position_sigma_m``:
    1-σ of the start position (m). ``unknown_velocity_sigma_mps``: 1-σ given to a velocity nobody
    measured (at start and after a dropout outlasts the hold time), typically the vehicle's maximum speed.

    :attr:`P` is the joint covariance of ``[δp_world, e_u]``, the errors of the chain's position and of
    the body velocity it integrates (:attr:`integration_velocity`); callers that move the position (a
    fix, an anchor, a restart) edit it in place. :attr:`velocity_body` and :attr:`velocity_cov` are the
    Kalman filter's, for publishing.
    """

    def __init__(self, q: float, initial_position_sigma_m: float, unknown_velocity_sigma_mps: float) -> None:
        self.q = float(q)
        self.unknown_velocity_var = float(unknown_velocity_sigma_mps) ** 2
        from filterpy.kalman import KalmanFilter  # loaded at the service's start (import_at_start above)

        kf = KalmanFilter(dim_x=3, dim_z=3)
        kf.x = np.zeros((3, 1))
        kf.P = np.eye(3) * self.unknown_velocity_var
        kf.H = np.eye(3)
        kf.R = np.eye(3) * 1e-4
        self._kf = kf
        self.P = np.diag([initial_position_sigma_m**2] * 3 + [self.unknown_velocity_var] * 3)
        """Joint covariance of ``[δp_world, e_u]`` (6, 6): m², m²/s, m²/s²."""
        self._u = np.zeros(3)

    @property
    def velocity_body(self) -> np.ndarray:
        """Filtered body velocity (FRD, m/s), shape (3,): what is published."""
        return self._kf.x[:, 0].copy()

    @property
    def velocity_cov(self) -> np.ndarray:
        """Covariance (3, 3, m²/s²) of :attr:`velocity_body`."""
        return self._kf.P

    @property
    def integration_velocity(self) -> np.ndarray:
        """The body velocity (FRD, m/s) the chain integrates: the last one measured, held while coasting."""
        return self._u.copy()

    def predict(self, dt_s: float, R_world_body: np.ndarray, q: float | None = None) -> None:
        """A step of ``dt_s`` seconds that ends with no velocity measured (a coast): the velocity is held;
        ``R_world_body`` (3, 3): the body→world rotation of the step; ``q`` (m²/s³): the white-acceleration
        density of the step (default the filter's own, ``self.q``; a coast without bottom lock passes its
        own)."""
        if dt_s <= 0.0:
            return
        q = self.q if q is None else float(q)
        dt, R = float(dt_s), np.asarray(R_world_body, float)
        F = np.eye(6)
        F[0:3, 3:6] = dt * R  # ṗ = R·v_b (paper 000 eq. 4)
        Q = np.empty((6, 6))
        Q[0:3, 0:3] = np.eye(3) * (q * dt**3 / 3.0)
        Q[0:3, 3:6] = R * (q * dt**2 / 2.0)
        Q[3:6, 0:3] = R.T * (q * dt**2 / 2.0)
        Q[3:6, 3:6] = np.eye(3) * (q * dt)
        self.P = F @ self.P @ F.T + Q
        self._kf.predict(F=np.eye(3), Q=np.eye(3) * (q * dt))  # the filter's velocity is held too

    def measure(
        self,
        dt_s: float,
        R_start: np.ndarray,
        R_end: np.ndarray,
        v_body_measured: np.ndarray,
        R_meas: np.ndarray,
    ) -> None:
        """A step of ``dt_s`` seconds (0 for a velocity at the same instant as the node) that ends with
        the body velocity ``v_body_measured`` (FRD, m/s; covariance ``R_meas`` (3, 3, m²/s²)) measured:
        the chain's trapezoid takes it, the filter fuses it. ``R_start``, ``R_end`` (3, 3): body→world at
        the step's two ends."""
        dt = max(float(dt_s), 0.0)
        q = self.q
        z = np.asarray(v_body_measured, float).reshape(3)
        Rm = np.asarray(R_meas, float)
        Rs, Re = np.asarray(R_start, float).reshape(3, 3), np.asarray(R_end, float).reshape(3, 3)
        F = np.zeros((6, 6))
        F[0:3, 0:3] = np.eye(3)
        F[0:3, 3:6] = 0.5 * dt * Rs  # the held error's half of the trapezoid; e_u starts afresh
        N = np.empty((6, 6))
        G = 0.5 * dt * Re  # the new sample's half
        N[0:3, 0:3] = G @ Rm @ G.T + np.eye(3) * (q * dt**3 / 12.0)  # + the bridge term
        N[0:3, 3:6] = G @ Rm
        N[3:6, 0:3] = N[0:3, 3:6].T
        N[3:6, 3:6] = Rm
        P = F @ self.P @ F.T + N
        self.P = 0.5 * (P + P.T)
        self._u = z.copy()
        kf = self._kf
        if dt > 0.0:
            kf.predict(F=np.eye(3), Q=np.eye(3) * (q * dt))
        kf.update(z.reshape(3, 1), R=Rm)  # y = z - x ; S = P + R ; K = PS⁻¹ ; x = x + Ky

    def forget_velocity(self) -> None:
        """The velocity is no longer known: zero it, give it ``unknown_velocity_sigma²``, decorrelate."""
        self._kf.x[:, 0] = 0.0
        self._kf.P = np.eye(3) * self.unknown_velocity_var
        self._u = np.zeros(3)
        P = self.P
        P[0:3, 3:6] = 0.0
        P[3:6, 0:3] = 0.0
        P[3:6, 3:6] = np.eye(3) * self.unknown_velocity_var

    def restore(self, P: np.ndarray, velocity_body) -> None:
        """Take the joint covariance ``P`` (6, 6) and the integrated body velocity (3,) (m/s) of an earlier
        filter (a navigation process that restarts: see ``Navigator.resume``); the filter's velocity
        starts from the same, as well known."""
        P = np.asarray(P, float)
        if P.shape != (6, 6):
            raise ValueError(f"P must be (6, 6), got {P.shape}")
        self.P = 0.5 * (P + P.T)
        self._u = np.asarray(velocity_body, float).reshape(3).copy()
        self._kf.x = self._u.reshape(3, 1).copy()
        self._kf.P = self.P[3:6, 3:6].copy()

    def anchor_position(self, sigma_m: float) -> None:
        """Start the position error afresh (the origin is here): variance ``sigma_m²`` per axis, no
        correlation with the velocity."""
        P = self.P
        P[0:3, 0:3] = np.eye(3) * float(sigma_m) ** 2
        P[0:3, 3:6] = 0.0
        P[3:6, 0:3] = 0.0

    def inflate_position(self, extra_var_m2: float) -> None:
        """Add ``extra_var_m2`` (m²) to each position variance (e.g. after a clock resynchronisation)."""
        self.P[0:3, 0:3] += np.eye(3) * float(extra_var_m2)

    def covariance_model(self, R_world_body: np.ndarray, q: float | None = None) -> PositionCovarianceModel:
        """The closed-form propagation from the current state, with the node's rotation (3, 3) and the
        white-acceleration density ``q`` (m²/s³) of what follows (default the filter's own); its ``vv`` is
        the filter's velocity covariance (the published one)."""
        P = self.P
        R = np.asarray(R_world_body, float)
        A = P[0:3, 0:3]
        B = P[0:3, 3:6] @ R.T
        S = B + B.T
        C = R @ P[3:6, 3:6] @ R.T
        return PositionCovarianceModel(
            A=tuple(A.ravel().tolist()),
            S=tuple(S.ravel().tolist()),
            C=tuple(C.ravel().tolist()),
            vv=tuple(self.velocity_cov.ravel().tolist()),
            q=self.q if q is None else float(q),
        )


class SeafloorTracker:
    """The local seafloor plane under the vehicle, tracked along its path: DVL beams that hit an object
    are told from beams that hit the seafloor, so the altitude stays the altitude over the *seafloor*.

    Why: the mapper measures heights above the seafloor implied by depth + altitude. While a vehicle
    passes over a wreck, two of the four Janus beams can lie on its hull for metres; their median is then
    half-way up the hull (0.5-0.75 m short over the survey's 1.5 m wreck) and every height mapped there
    is that much low. Objects protrude *above* the seafloor, never below it, and the seafloor's depth
    changes slowly along the track; so a beam whose bottom point lies well above the tracked plane is
    on an object, and is left out.

    State ``x = [d, g_n, g_e]``: seafloor depth (m, NED z, in the dead-reckoning frame) under the anchor
    (the body origin's horizontal position at the last step) and the plane's slope ``∂z/∂n, ∂z/∂e``.
    Moving the anchor by ``Δ = (Δn, Δe)`` metres in ``Δt`` seconds (:meth:`move_to`)::

        d ← d + g·Δ,   F = [[1, Δn, Δe], [0, 1, 0], [0, 0, 1]]
        P ← F P Fᵀ + |Δ|·diag(q_d, q_g, q_g) + Δt·diag(q_t, 0, 0)

    ``q_d``, ``q_g``: the seafloor's depth and slope random walks *per metre travelled*; ``q_t`` (m²/s):
    per second, for what the plane's frame itself does in time: the dead-reckoned depth drifts (a
    vertical velocity bias), which must not freeze into the altitude while the vehicle hovers.

    A beam's bottom point at horizontal offset ``e_i`` from the anchor, depth ``z_i``, measures
    ``z_i = d + g·e_i + n_i``, ``var(n_i) = r_i`` (range noise projected on the vertical plus the
    seafloor's own roughness), so ``H_i = [1, e_n, e_e]``.

    The gate: with innovation ``ν_i = z_i - H_i x`` and ``S_i = H_i P H_iᵀ + r_i``, a beam with
    ``ν_i < -k·√S_i`` (shallower than the plane by more than ``k`` σ) is on an object and is left out.
    ``k = 4`` loses a true seafloor return with probability 3·10⁻⁵, and at 3 m altitude (σ ≈ 4 cm)
    treats anything lower than ~0.16 m as seafloor relief, below the 0.2 m objects the trigger must
    find. A beam *deeper* than the plane by more than ``k`` σ cannot be on an object (nothing protrudes
    downwards): the plane itself is wrong there (it started over an object, or the seafloor dropped
    away), so the tracker starts again from the current beams (counted in :attr:`reacquired`).

    When every beam is on an object the tracker only predicts: the altitude is the plane's prediction and
    its variance grows with the distance coasted, and so does the gate, so a rise of the seafloor itself
    (a ledge) is believed once the prediction's σ at the beams reaches ``height/k``: after about
    ``((height/k)² - r)/q_d`` metres with every beam on it (11 m for a 0.3 m ledge with ``q_d = 0.02²``;
    sooner where the slope's own uncertainty, times the beams' offsets, adds to it; 150 m for a 1 m rise).

    ``coasted_m``: metres moved since a beam last updated the plane.

    The first update (or after :meth:`reset`) takes every beam, from a vague prior on ``d`` (the median
    of the beams) and a slope prior of ``initial_slope_sigma`` (a weighted least-squares plane).
    """

    _VAGUE_DEPTH_VAR = 1e4  # m²: "depth unknown" before the first beams

    def __init__(
        self,
        depth_process_m2_per_m: float,
        slope_process_per_m: float,
        depth_process_m2_per_s: float,
        initial_slope_sigma: float,
        gate_sigmas: float,
    ) -> None:
        self.q_d = float(depth_process_m2_per_m)
        self.q_g = float(slope_process_per_m)
        self.q_t = float(depth_process_m2_per_s)
        self.slope_var0 = float(initial_slope_sigma) ** 2
        self.gate = float(gate_sigmas)
        self.reacquired = 0
        """How often a beam far below the plane made the tracker start again from the current beams."""
        self.reset()

    def reset(self) -> None:
        """Forget the plane (the dead-reckoning frame it lives in broke, or nothing was seen yet)."""
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.anchor_ne: tuple[float, float] | None = None
        self.coasted_m = 0.0

    @property
    def initialised(self) -> bool:
        return self.x is not None

    @property
    def depth_m(self) -> float:
        """Seafloor depth (m, NED z, dead-reckoning frame) under the anchor."""
        return float(self.x[0])

    @property
    def depth_sigma_m(self) -> float:
        """1-σ of :attr:`depth_m` (m)."""
        return float(np.sqrt(self.P[0, 0]))

    def move_to(self, north: float, east: float, dt_s: float) -> float:
        """Move the anchor to the body origin's horizontal position ``(north, east)`` (m, NED), ``dt_s``
        seconds after the last move; returns the horizontal distance moved (m)."""
        if self.x is None or self.anchor_ne is None:
            self.anchor_ne = (float(north), float(east))
            return 0.0
        dn, de = north - self.anchor_ne[0], east - self.anchor_ne[1]
        self.anchor_ne = (float(north), float(east))
        dist = float(np.hypot(dn, de))
        F = np.array([[1.0, dn, de], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        self.x = F @ self.x  # d ← d + g·Δ
        # P = F P Fᵀ + |Δ|·diag(q_d, q_g, q_g) + Δt·diag(q_t, 0, 0)
        Q = np.diag([self.q_d * dist + self.q_t * max(float(dt_s), 0.0), self.q_g * dist, self.q_g * dist])
        self.P = F @ self.P @ F.T + Q
        self.coasted_m += dist
        return dist

    def innovation(self, offsets_ne, depths, variances) -> tuple[np.ndarray, np.ndarray]:
        """``(ν, √S)`` of points (as :meth:`update` takes them) against the plane, without fusing them:
        ``ν_i = z_i - H_i x`` (m, positive: deeper than the plane), ``S_i = H_i P H_iᵀ + r_i``. The gate
        of :meth:`update` is ``|ν_i| > gate·√S_i``. Needs an :attr:`initialised` plane."""
        e = np.asarray(offsets_ne, float).reshape(-1, 2)
        z = np.asarray(depths, float).ravel()
        r = np.asarray(variances, float).ravel()
        H = np.column_stack([np.ones(z.size), e])
        nu = z - H @ self.x
        S = np.einsum("ij,jk,ik->i", H, self.P, H) + r
        return nu, np.sqrt(S)

    def update(self, offsets_ne: np.ndarray, depths: np.ndarray, variances: np.ndarray) -> np.ndarray:
        """Fuse beam bottom points: horizontal offsets from the anchor ``(m, 2)`` (m), depths ``(m,)``
        (m, NED z, same frame as the anchor) and their noise variances ``(m,)`` (m²). Returns the mask of
        beams taken as seafloor (the others are on an object). All rejected: the plane is unchanged."""
        e = np.asarray(offsets_ne, float).reshape(-1, 2)
        z = np.asarray(depths, float).ravel()
        r = np.asarray(variances, float).ravel()
        H = np.column_stack([np.ones(z.size), e])  # H_i = [1, e_n, e_e]
        if self.x is not None:
            nu = z - H @ self.x  # ν_i = z_i - H_i x
            S = np.einsum("ij,jk,ik->i", H, self.P, H) + r  # S_i = H_i P H_iᵀ + r_i
            bound = self.gate * np.sqrt(S)
            if np.any(nu > bound):
                # a beam far *below* the plane: nothing protrudes downwards, so the plane is wrong there
                # (it started on an object, or the seafloor dropped away): start again from these beams
                self.x = None
                self.reacquired += 1
        if self.x is None:
            self.x = np.array([float(np.median(z)), 0.0, 0.0])
            self.P = np.diag([self._VAGUE_DEPTH_VAR, self.slope_var0, self.slope_var0])
            if self.anchor_ne is None:
                self.anchor_ne = (0.0, 0.0)  # offsets were taken from the origin
            ok = np.ones(z.size, bool)
        else:
            ok = nu >= -bound  # only "too shallow" is an object
        if not ok.any():
            return ok
        Ha, za, ra = H[ok], z[ok], r[ok]
        P = self.P
        S = Ha @ P @ Ha.T + np.diag(ra)  # S = H P Hᵀ + R
        K = np.linalg.solve(S, Ha @ P).T  # K = P Hᵀ S⁻¹  (S and P symmetric)
        self.x = self.x + K @ (za - Ha @ self.x)  # x = x + K (z - H x)
        I_KH = np.eye(3) - K @ Ha
        self.P = I_KH @ P @ I_KH.T + (K * ra) @ K.T  # P = (I-KH) P (I-KH)ᵀ + K R Kᵀ (Joseph)
        self.coasted_m = 0.0
        return ok


class SourceErrorModel:
    """Horizontal dead-reckoning error from the errors of the heading and of the DVL's scale factor.

    The velocity filter above knows the DVL's white noise only. What makes a dead-reckoned track wrong
    over a survey are errors it cannot see: a heading read ``ε`` too far clockwise turns every step
    ``Δ = (Δn, Δe)`` by ``ε``, ``δp += ε·JΔ`` with ``JΔ = (-Δe, Δn)``; a DVL reading ``1 + s`` times the
    speed stretches it, ``δp += s·Δ``. Both are "consider" parameters: nothing here observes them, so
    their covariance says how wrong the track may be, not what to correct. State
    ``x = [δp_n, δp_e, ε, s]``, per dead-reckoning step of horizontal displacement ``Δ`` in ``Δt``::

        F = [[1, 0, -Δe, Δn],
             [0, 1,  Δn, Δe],
             [0, 0,   1,  0],
             [0, 0,   0,  1]]
        P ← F P Fᵀ + Q
        Q_εε = w Δt,  Q_pε = JΔ·w Δt/2,  Q_pp = JΔ JΔᵀ·(w Δt/3 + σ_h²)

    ``ε = b + W(t)``: a constant bias ``b`` (1-σ ``heading_bias_sigma_rad``, the initial variance of
    ``ε``) plus a random walk ``W`` of diffusion ``w = heading_walk²`` (rad²/s); ``Q`` integrates the
    walk within the step (the step's velocity constant). ``σ_h``: white heading noise of the attitude a
    step is rotated with (independent from step to step). ``s``: constant, 1-σ ``scale_sigma``.

    A constant bias gives ``δp = ε·J(p - p_0)``: the error grows with the *displacement* from the start,
    not with the distance travelled (a lawnmower's legs cancel), and it is across the track; the scale
    error is along it. All tuples are row-major 4×4, floats only, so a per-ping query
    (:meth:`horizontal`) costs a few dozen operations; :meth:`step` is the numpy form it is tested
    against.
    """

    def __init__(
        self,
        heading_bias_sigma_rad: float,
        heading_walk_rad_per_sqrt_s: float,
        heading_noise_rad: float,
        scale_sigma: float,
    ) -> None:
        self.w = float(heading_walk_rad_per_sqrt_s) ** 2
        self.noise_var = float(heading_noise_rad) ** 2
        prior = [0.0, 0.0, float(heading_bias_sigma_rad) ** 2, float(scale_sigma) ** 2]
        self.P0 = tuple(np.diag(prior).ravel().tolist())  # δp = 0 at the start; ε, s from their priors

    def step(self, P: tuple, dn: float, de: float, dt_s: float) -> tuple:
        """``P`` (16 floats) after a step of horizontal displacement ``(dn, de)`` (m) in ``dt_s`` (s)."""
        F = np.eye(4)
        F[0, 2], F[0, 3], F[1, 2], F[1, 3] = -de, dn, dn, de  # δp += ε·JΔ + s·Δ
        u = np.array([-de, dn])  # JΔ
        dt = max(float(dt_s), 0.0)
        Q = np.zeros((4, 4))
        Q[2, 2] = self.w * dt
        Q[0:2, 2] = Q[2, 0:2] = u * (self.w * dt / 2.0)
        Q[0:2, 0:2] = np.outer(u, u) * (self.w * dt / 3.0 + self.noise_var)
        out = F @ np.asarray(P, float).reshape(4, 4) @ F.T + Q  # P = F P Fᵀ + Q
        return tuple((0.5 * (out + out.T)).ravel().tolist())

    def horizontal(self, P: tuple, dn: float, de: float, dt_s: float) -> tuple[float, float, float]:
        """``(P_nn, P_ne, P_ee)`` (m²) of :meth:`step`'s result, without forming it (per-ping query)."""
        un, ue = -de, dn  # JΔ, the column of ε in F; Δ is the column of s
        # X = F's top-right block times the parameter rows: pn = P_pp + G·P_xp + (G·P_xp)ᵀ + G·P_xx·Gᵀ
        ge_n = un * P[8] + dn * P[12]  # (G·P_xp)[n, n]: G row n = (un, dn) against P_xp col n
        ge_e = un * P[9] + dn * P[13]  # (G·P_xp)[n, e]
        gf_n = ue * P[8] + de * P[12]  # (G·P_xp)[e, n]
        gf_e = ue * P[9] + de * P[13]  # (G·P_xp)[e, e]
        xx_ee, xx_es, xx_ss = P[10], P[11], P[15]
        gxg_nn = un * un * xx_ee + 2.0 * un * dn * xx_es + dn * dn * xx_ss
        gxg_ne = un * ue * xx_ee + (un * de + dn * ue) * xx_es + dn * de * xx_ss
        gxg_ee = ue * ue * xx_ee + 2.0 * ue * de * xx_es + de * de * xx_ss
        q = self.w * max(float(dt_s), 0.0) / 3.0 + self.noise_var
        nn = P[0] + 2.0 * ge_n + gxg_nn + q * un * un
        ne = P[1] + ge_e + gf_n + gxg_ne + q * un * ue
        ee = P[5] + 2.0 * gf_e + gxg_ee + q * ue * ue
        return nn, ne, ee


class FixTrack:
    """Navigation from position fixes alone (no velocity source at all): a constant-velocity Kalman filter
    on the horizontal ``x = [n, e, v_n, v_e]`` (world NED, m and m/s), one node per accepted fix.

    Model (the textbook white-noise-acceleration one): between fixes ``Δt`` apart::

        F = [[I, Δt·I], [0, I]],   Q = q·[[Δt³/3·I, Δt²/2·I], [Δt²/2·I, Δt·I]]
        H = [I, 0],  z = the fix's local (north, east),  R = σ_fix²·I

    ``q`` (m²/s³): white-acceleration density (``NavigatorConfig.fix_process_noise``). The first fix
    gives the position (covariance ``R``) and a velocity of ``unknown_velocity_sigma_mps`` (the vehicle's
    top speed): the second fix then gives the velocity, ``(z_2 - z_1)/Δt``, with ``2σ²/Δt²``.

    Between two nodes ``i`` and ``i+1`` (``T`` apart, fraction ``a`` of the way) the state is the
    *interpolation* of the two filtered positions, ``p = (1-a)·p_i + a·p_{i+1}``, and of their filtered
    velocities likewise (not the chord's ``(p_{i+1} - p_i)/T``: that has the positions' noise over ``T``,
    1.5 m/s for 1 m fixes a second apart, where the filter's velocity has a tenth of it). Covariances
    (:meth:`at`)::

        P(a) = (1-a)·P_i + a·P_{i+1} + q·T³·a²(1-a)²/3·I

    The first two terms bound the variance of the interpolated estimate whatever the correlation of the
    two nodes' errors (convexity: ``((1-a)σ_i + aσ_{i+1})² <= (1-a)σ_i² + aσ_{i+1}²``); the last is
    what the vehicle's own wander adds between fixes: for velocity a random walk of density ``q``, the
    deviation of the path from its chord at ``aT`` has exactly this variance (``x(t) = ∫W``,
    ``Var[x(aT) - a·x(T)] = qT³(a³/3 - a(a² - a³/3) + a²/3) = qT³a²(1-a)²/3``). The velocity's likewise:
    ``(1-a)·Pv_i + a·Pv_{i+1} + q·T·a(1-a)·I``, the last the Brownian bridge's variance of a random walk
    between two known ends. Past the newest node the state is the filter's prediction (``F P Fᵀ + Q``).
    """

    def __init__(self, q: float, unknown_velocity_sigma_mps: float) -> None:
        self.q = float(q)
        self.vel_var0 = float(unknown_velocity_sigma_mps) ** 2
        self.t: list[int] = []  # stamps (ns) of the nodes
        self.x: list[np.ndarray] = []  # (4,) each
        self.P: list[np.ndarray] = []  # (4, 4) each
        self.dist: list[float] = []  # chord path length (m) at each node

    def __len__(self) -> int:
        return len(self.t)

    def clear(self) -> None:
        self.t, self.x, self.P, self.dist = [], [], [], []

    def predict(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``(x, P)`` of the newest node predicted to ``t_ns`` (at or after it)."""
        dt = max((t_ns - self.t[-1]) * 1e-9, 0.0)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.q
        Q = np.zeros((4, 4))
        Q[0:2, 0:2] = np.eye(2) * (q * dt**3 / 3.0)
        Q[0:2, 2:4] = Q[2:4, 0:2] = np.eye(2) * (q * dt**2 / 2.0)
        Q[2:4, 2:4] = np.eye(2) * (q * dt)
        return F @ self.x[-1], F @ self.P[-1] @ F.T + Q

    def innovation(self, t_ns: int, z: np.ndarray, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
        """``(ν, S)`` of a fix ``z`` (2,) (m) of 1-σ ``sigma_m`` at ``t_ns``: ``ν = z - Hx⁻``,
        ``S = HP⁻Hᵀ + R``."""
        x, P = self.predict(t_ns)
        return np.asarray(z, float) - x[0:2], P[0:2, 0:2] + np.eye(2) * float(sigma_m) ** 2

    def add(self, t_ns: int, z: np.ndarray, sigma_m: float) -> None:
        """Fuse a fix ``z`` (2,) (north, east, m) of 1-σ ``sigma_m`` at ``t_ns`` (after the newest node)."""
        z = np.asarray(z, float).reshape(2)
        R = np.eye(2) * float(sigma_m) ** 2
        if not self.t:
            x = np.array([z[0], z[1], 0.0, 0.0])
            P = np.diag([R[0, 0], R[1, 1], self.vel_var0, self.vel_var0])
            self._push(t_ns, x, P, 0.0)
            return
        x, P = self.predict(t_ns)
        H = np.hstack([np.eye(2), np.zeros((2, 2))])
        S = H @ P @ H.T + R  # S = HPHᵀ + R
        K = np.linalg.solve(S, H @ P).T  # K = PHᵀS⁻¹
        x = x + K @ (z - H @ x)
        I_KH = np.eye(4) - K @ H
        P = I_KH @ P @ I_KH.T + K @ R @ K.T  # Joseph form
        step = float(np.hypot(*(x[0:2] - self.x[-1][0:2])))
        self._push(t_ns, x, 0.5 * (P + P.T), self.dist[-1] + step)

    def _push(self, t_ns: int, x: np.ndarray, P: np.ndarray, dist: float) -> None:
        self.t.append(int(t_ns))
        self.x.append(x)
        self.P.append(P)
        self.dist.append(dist)

    def trim(self, keep_from_ns: int) -> None:
        k = min(bisect.bisect_left(self.t, keep_from_ns), len(self.t) - 2)
        if k >= 64:
            del self.t[:k], self.x[:k], self.P[:k], self.dist[:k]

    def at(self, t_ns: int):
        """``(p (2,), P_pp (2, 2), v (2,), P_vv (2, 2), distance_m, velocity_known, seconds past the newest
        node)`` at ``t_ns``, or None before the first node (see the class docstring)."""
        ts = self.t
        i = bisect.bisect_right(ts, t_ns)
        if i == 0:
            return None
        n = len(ts)
        known = n >= 2
        if i < n:
            x0, x1, P0, P1 = self.x[i - 1], self.x[i], self.P[i - 1], self.P[i]
            T = (ts[i] - ts[i - 1]) * 1e-9
            a = (t_ns - ts[i - 1]) * 1e-9 / T
            p = (1.0 - a) * x0[0:2] + a * x1[0:2]
            P = (
                (1.0 - a) * P0[0:2, 0:2]
                + a * P1[0:2, 0:2]
                + np.eye(2) * (self.q * T**3 * (a * (1 - a)) ** 2 / 3)
            )
            v = (1.0 - a) * x0[2:4] + a * x1[2:4]
            Pv = (1.0 - a) * P0[2:4, 2:4] + a * P1[2:4, 2:4] + np.eye(2) * (self.q * T * a * (1.0 - a))
            dist = self.dist[i - 1] + a * (self.dist[i] - self.dist[i - 1])
            return p, P, v, Pv, dist, True, 0.0
        x, P = self.predict(t_ns)
        tau = (t_ns - ts[-1]) * 1e-9
        dist = self.dist[-1] + tau * float(np.hypot(x[2], x[3])) if known else self.dist[-1]
        return x[0:2], P[0:2, 0:2], x[2:4], P[2:4, 2:4], dist, known, tau
