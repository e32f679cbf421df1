"""State estimation under noisy sensing: a Kalman filter on each vehicle's motion along its path.

Under :class:`envs.faults.ObservationNoise` every position entry of the ego's observation
(own x, y, distances to the conflict point and to clear; the target's x, y and distance to
the conflict point) carries independent Gaussian noise of std ``σ_p`` and each speed entry
noise of std ``σ_v``; the derived entries (distance, TTC, times to the conflict point) are
computed from the noisy ones. A single reading therefore misplaces the target by about
``σ_p`` and misjudges its speed by ``σ_v``, and a tabular ego reads a neighbouring cell.

:class:`KalmanFiltered` wraps any ego policy. Before the policy reads an observation (in
``act`` and in the ``after_step`` hook a learner updates itself in) it is replaced by the
filtered estimate: per vehicle (the target, and by default the ego itself) a Kalman filter
on the state ``x = (s, v)`` (arc length along the vehicle's path, m; speed, m/s):

* **motion model** (``EstimatorConfig.motion``). ``"accel_input"``: the state moves under
  the acceleration applied over each step, through the world's own dynamics
  (:meth:`envs.world.World.advance`: ``s' = s + v dt + a dt²/2``, ``v' = v + a dt``, a stop
  and the speed cap included). For the ego that acceleration is known exactly: the
  actuator's response (:meth:`envs.world.World.applied`, its jerk limit included) to the
  command the wrapper sent, ``d`` steps earlier under an action delay of ``d`` steps; for
  the target it is the ``OTHER_ACCEL`` entry, which the noise leaves exact. This is the
  constant-acceleration model with the acceleration known, so it carries no acceleration
  in its state. ``"constant_velocity"``: the same with ``a = 0`` (every change of speed is
  process noise);
* **process noise**: white acceleration of std ``σ_a`` (``accel_noise_mps2``) over each
  step, ``Q = σ_a² G Gᵀ`` with ``G = (dt²/2, dt)`` (the discrete white-noise acceleration
  model; Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
  Navigation*, 2001, §6.3.2);
* **measurements**: the path distances (``z = s_conflict − s``, and for the ego
  ``z = s_clear − s``), the position ``(x(s), y(s))`` on the path (linearised at the
  current estimate with ``∂(x, y)/∂s = (cos h, sin h)``: an extended Kalman filter), each
  with std ``σ_p``, and the speed ``z = v`` with std ``σ_v``. The noise draws are
  independent, so the update is done one reading at a time (sequential scalar updates are
  the joint update for a diagonal ``R``);
* **predict / update** (Kalman, 1960; the equations as in Bar-Shalom et al. §5.2):
  ``x⁻ = f(x, a)``, ``P⁻ = F P Fᵀ + Q`` with ``F = [[1, dt], [0, 1]]``; per reading
  ``S = H P⁻ Hᵀ + r²``, ``K = P⁻ Hᵀ / S``, ``x = x⁻ + K (z − h(x⁻))`` and the Joseph form
  ``P = (I − K H) P⁻ (I − K H)ᵀ + r² K Kᵀ`` (it keeps ``P`` symmetric and positive);
* **start**: the first observation of an episode initialises each filter from a diffuse
  prior (std :data:`PRIOR_POS_STD_M`, :data:`PRIOR_SPEED_STD_MPS`), so the first estimate is
  the least-squares fit of that one observation.

A speed reading of exactly 0 is a clipped one (``ObservationNoise`` clips speeds at 0): not
Gaussian, it is skipped. Under a latency of ``k`` steps the observation handed over at step
``e`` was taken at ``τ = max(0, e − k)``: the filter estimates the state at ``τ`` (it moves
on only when ``τ`` does). An observation equal to the previous one entry for entry is a
repeated one (a dropped observation, or the first ones under latency), not a new reading:
the filter only predicts. Once the target has left the map its estimate is frozen, as the
env reports it. The observation is rebuilt from the two estimated states by the env's own
:meth:`envs.intersection.IntersectionEnv.observe` (positions, velocity components,
distances, TTC and times to the conflict point consistent with each other), with the
reported accelerations.

By default the measurement noise is the fault's (:meth:`KalmanFiltered.for_faults`: a
vehicle's designer knows its sensor's noise). With no noise at all the wrapper is the
identity. Latency and action delay are not predicted away here: :class:`agents.predictor.DelayCompensated`
inside this wrapper predicts from the filtered observation to the step the next command
takes effect. The filter is deterministic: it draws nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.predictor import ObservationView
from aseq_marl.model.config import Config, ConfigError, param
from envs import observation as O
from envs.kinematics import VehicleState

PRIOR_POS_STD_M = 1000.0
"""Std of the diffuse prior on a vehicle's arc length at the first observation (m)."""
PRIOR_SPEED_STD_MPS = 100.0
"""Std of the diffuse prior on a vehicle's speed at the first observation (m/s)."""
_TINY = 1e-12


@dataclass(frozen=True)
class EstimatorConfig(Config):
    """The Kalman filter of :class:`KalmanFiltered`: its motion model and noise levels."""

    motion: str = param("accel_input", "-", "motion model: 'accel_input' moves each vehicle under the acceleration "
                                            "its observation reports for the last step; 'constant_velocity' "
                                            "ignores it", choices=("accel_input", "constant_velocity"))
    accel_noise_mps2: float = param(0.1, "m/s^2", "process noise: std of the white acceleration the motion model "
                                                  "leaves out, over each step", low=0.0, high=50.0)
    pos_std_m: float | None = param(None, "m", "std of the noise on each position reading; null: the fault "
                                               "config's noise_pos_m", low=0.0, high=100.0)
    speed_std_mps: float | None = param(None, "m/s", "std of the noise on each speed reading; null: the fault "
                                                     "config's noise_speed_mps", low=0.0, high=50.0)
    filter_ego: bool = param(True, "-", "also filter the ego's own position and speed entries (else they are "
                                        "read as observed)")

    def with_faults(self, faults) -> "EstimatorConfig":
        """This config with the measurement stds it leaves unset (null) taken from ``faults``
        (an :class:`envs.faults.FaultConfig`)."""
        pos = faults.noise_pos_m if self.pos_std_m is None else self.pos_std_m
        spd = faults.noise_speed_mps if self.speed_std_mps is None else self.speed_std_mps
        return self.replace(pos_std_m=pos, speed_std_mps=spd)


class PathKalman:
    """A Kalman filter on one vehicle's ``(s, v)`` along its path (module docstring).

    ``world``: the env's world (paths, conflict and clearing arc lengths, dynamics);
    ``agent``: ``"ego"`` or ``"target"``; ``cfg``: an :class:`EstimatorConfig` with its
    stds set. ``a`` is the vehicle's acceleration as the world stores it (the one the
    actuator goes on from)."""

    def __init__(self, world, agent: str, cfg: EstimatorConfig):
        self.world, self.agent, self.cfg = world, agent, cfg
        self.path = world.paths[agent]
        dt = world.dt
        self.F = np.array([[1.0, dt], [0.0, 1.0]])
        g = np.array([0.5 * dt * dt, dt])
        self.Q = cfg.accel_noise_mps2 ** 2 * np.outer(g, g)
        self.x: np.ndarray | None = None
        self.P = np.diag([PRIOR_POS_STD_M ** 2, PRIOR_SPEED_STD_MPS ** 2])
        self.a = 0.0

    @property
    def started(self) -> bool:
        return self.x is not None

    def state(self, accel: float) -> VehicleState:
        """The estimate as a :class:`envs.kinematics.VehicleState` with acceleration ``accel``."""
        return VehicleState(float(self.x[0]), float(self.x[1]), accel)

    def start(self, obs: np.ndarray, own: bool) -> None:
        """Centre the diffuse prior on this vehicle's readings in the first observation."""
        i_d, i_v, i_a = ((O.OWN_TO_CONFLICT, O.OWN_SPEED, O.OWN_ACCEL) if own
                         else (O.OTHER_TO_CONFLICT, O.OTHER_SPEED, O.OTHER_ACCEL))
        self.x = np.array([self.world.s_conflict[self.agent] - float(obs[i_d]), float(obs[i_v])])
        self.a = float(obs[i_a])

    def predict(self, accel: float) -> None:
        """Time update over one step under the applied acceleration ``accel`` (m/s^2):
        ``x⁻ = f(x, a)`` through the world's dynamics (a stop and the cap included),
        ``P⁻ = F P Fᵀ + Q``. The constant-velocity model moves at ``a = 0``."""
        a = accel if self.cfg.motion == "accel_input" else 0.0
        nxt = self.world.advance(self.agent, VehicleState(float(self.x[0]), float(self.x[1]), self.a), a)
        self.x = np.array([nxt.s, nxt.v])
        self.a = nxt.a
        self.P = self.F @ self.P @ self.F.T + self.Q

    def update(self, z: float, h: float, H: np.ndarray, r: float) -> None:
        """Measurement update with one scalar reading ``z`` of std ``r`` (m or m/s), predicted ``h``
        with gradient ``H``: ``K = P Hᵀ / (H P Hᵀ + r²)``, Joseph-form covariance."""
        S = float(H @ self.P @ H) + r * r
        if S < _TINY:
            return
        K = self.P @ H / S
        self.x = self.x + K * (z - h)
        IKH = np.eye(2) - np.outer(K, H)
        self.P = IKH @ self.P @ IKH.T + r * r * np.outer(K, K)

    def correct(self, obs: np.ndarray, own: bool) -> None:
        """Update with the readings of this vehicle in ``obs`` (``own``: the observer's entries)."""
        cfg, w = self.cfg, self.world
        if own:
            dist = ((O.OWN_TO_CONFLICT, w.s_conflict[self.agent]), (O.OWN_TO_CLEAR, w.s_clear[self.agent]))
            ix, iy, iv, ia = O.OWN_X, O.OWN_Y, O.OWN_SPEED, O.OWN_ACCEL
        else:
            dist = ((O.OTHER_TO_CONFLICT, w.s_conflict[self.agent]),)
            ix, iy, iv, ia = O.OTHER_X, O.OTHER_Y, O.OTHER_SPEED, O.OTHER_ACCEL
        for i, ref in dist:
            self.update(float(obs[i]), ref - self.x[0], np.array([-1.0, 0.0]), cfg.pos_std_m)
        for i, k in ((ix, 0), (iy, 1)):
            pose = self.path.pose_cs(float(self.x[0]))
            self.update(float(obs[i]), pose[k], np.array([pose[3 + k], 0.0]), cfg.pos_std_m)
        if obs[iv] > 0.0:  # a reading of 0 is clipped: not Gaussian
            self.update(float(obs[iv]), self.x[1], np.array([0.0, 1.0]), cfg.speed_std_mps)
        self.x[1] = min(max(self.x[1], 0.0), w.cap[self.agent])
        self.a = float(obs[ia])  # the acceleration entries carry no noise


class KalmanFiltered(ObservationView):
    """``policy`` acting on filtered observations (module docstring).

    ``env``: the env the policy plays (faulted or not); its unwrapped world gives the paths and
    the dynamics. ``config``: an :class:`EstimatorConfig` whose measurement stds are set (see
    :meth:`for_faults`). ``latency_steps`` and ``action_delay_steps``: the sensing latency and
    the actuation delay the ego knows of (as :class:`agents.predictor.DelayCompensated` does),
    so that each observation is filtered at the time it was taken and the ego is moved under
    the commands that were applied then."""

    def __init__(self, policy, env, config: EstimatorConfig, latency_steps: int = 0, action_delay_steps: int = 0):
        if not isinstance(config, EstimatorConfig):
            raise ConfigError(f"KalmanFiltered: config must be an EstimatorConfig, got {type(config).__name__}")
        for name in ("pos_std_m", "speed_std_mps"):
            if getattr(config, name) is None:
                raise ConfigError(f"KalmanFiltered: EstimatorConfig.{name} is unset (null); "
                                  f"use KalmanFiltered.for_faults or set it")
        super().__init__(policy, env, latency_steps, action_delay_steps)
        self.config = config
        self.active = bool(config.pos_std_m or config.speed_std_mps)
        self.restart()

    @classmethod
    def for_faults(cls, policy, env, faults, config: EstimatorConfig | None = None) -> "KalmanFiltered":
        """``policy`` filtering the observation noise of ``faults`` (an :class:`envs.faults.FaultConfig`):
        the measurement stds ``config`` leaves unset are the fault's, and its latency and delay are known."""
        return cls(policy, env, (config or EstimatorConfig()).with_faults(faults), faults.latency_steps,
                   faults.action_delay_steps)

    def restart(self) -> None:
        w = self.base.world
        self.filters = {a: PathKalman(w, a, self.config) for a in ("ego", "target")}
        self._last_raw: np.ndarray | None = None
        self._estimate: np.ndarray | None = None
        self._done, self._t = -1, 0

    def view(self, obs):
        return self.filtered(obs)

    def filtered(self, obs):
        """The estimate for the ego observation ``obs`` of the current step. Each step's observation
        is taken in once (``after_step`` and the next ``act`` get the same one)."""
        if not self.active:
            return obs
        if self._done != self._steps:
            self._estimate = self.take_in(obs)
            self._done = self._steps
        return self._estimate

    def take_in(self, obs) -> np.ndarray:
        """Filter one observation (taken at step ``max(0, e - k)``) and rebuild it from the estimates."""
        o = np.asarray(obs, dtype=np.float64)
        fresh = self._last_raw is None or not np.array_equal(o, self._last_raw)
        self._last_raw = o
        present = bool(o[O.OTHER_PRESENT] >= 0.5)
        tau = max(0, self._steps - self.k)
        ego, tgt = self.filters["ego"], self.filters["target"]
        own = self.config.filter_ego
        w = self.base.world
        for j in range(self._t, tau):  # move on to the observation's time
            if own and ego.started:
                ego.predict(float(w.applied("ego", ego.a, self._acc[self.applied_command(j)])))
            if present and tgt.started:
                tgt.predict(float(o[O.OTHER_ACCEL]))
        self._t = tau
        for flt, mine, seen in ((ego, True, own), (tgt, False, present)):
            if seen and not flt.started:
                flt.start(o, mine)
                flt.correct(o, mine)
            elif seen and fresh:
                flt.correct(o, mine)
        if not tgt.started:  # absent from the first observation on: its frozen entries
            tgt.start(o, False)
        if own:
            ego_state = ego.state(float(o[O.OWN_ACCEL]))
        else:
            ego_state = VehicleState(w.s_conflict["ego"] - o[O.OWN_TO_CONFLICT], o[O.OWN_SPEED], o[O.OWN_ACCEL])
        return self.base.observe("ego", {"ego": ego_state, "target": tgt.state(float(o[O.OTHER_ACCEL]))},
                                 other_present=present)


__all__ = ["EstimatorConfig", "PathKalman", "KalmanFiltered", "PRIOR_POS_STD_M", "PRIOR_SPEED_STD_MPS"]
