"""Delay compensation: an ego that knows its sensing latency and actuation delay predicts them away.

Under :class:`envs.faults.ObservationLatency` the ego sees the world ``k`` steps late, and
under :class:`envs.faults.ActionDelay` its command takes effect ``d`` steps late. Both are
the classic dead time of a control loop, and the classic remedy is a predictor (Smith,
1957): the controller acts on the state *at the time its command will take effect*,
predicted from the late observation and the commands it has already sent.

:class:`DelayCompensated` wraps any ego policy. Before the policy reads an observation
(``act``, and the ``after_step`` hook a learner updates itself in), it replaces it by the
prediction at time ``e + d``, with ``e`` the env steps done so far and the observation
taken at ``τ = max(0, e - k)``:

* the ego is advanced step by step through the world's own actuator and dynamics
  (:meth:`envs.world.World.applied`, :meth:`envs.world.World.advance`) under the
  commands that were or will be applied in ``[τ, e + d)``: the command sent at step
  ``j - d`` (before the first ``d`` steps: the action nearest 0 m/s², what
  :class:`envs.faults.ActionDelay` applies), which the wrapper remembers; this part is
  exact;
* the target is advanced holding its observed acceleration (speed clipped at 0 and its
  cap), the same reading of the target as the state's margins
  (``discretisation.target_motion = "accel"``);
* the observation is rebuilt from the two predicted states by the env's own
  :meth:`envs.intersection.IntersectionEnv.observe` (relative entries included; a target
  that has left stays frozen, as the env reports it).

Noise and dropped observations are not compensated (they are not dead time). The
wrapper assumes the policy's env is the one the faults wrap and that ``k`` and ``d`` are
known, as a vehicle's designer knows its sensor latency and its actuator's delay.
"""

from __future__ import annotations

import numpy as np

from envs import observation as O
from envs.faults import idle_action
from envs.kinematics import VehicleState


class ObservationView:
    """Base of the ego wrappers that know their own dead time: ``policy`` reads
    :meth:`view` of each observation (in ``act`` and in the ``after_step`` a learner updates
    itself in) instead of the observation itself, and the wrapper remembers the commands it
    sent, so it knows which one the env applies at each step under an action delay of
    ``action_delay_steps`` (:meth:`applied_command`). ``env``: the env the policy plays
    (faulted or not); its unwrapped world gives the paths, the actuator and the dynamics."""

    def __init__(self, policy, env, latency_steps: int = 0, action_delay_steps: int = 0):
        for name, v in (("latency_steps", latency_steps), ("action_delay_steps", action_delay_steps)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{type(self).__name__}: {name} must be an integer >= 0, got {v!r}")
        self.policy = policy
        self.base = getattr(env, "unwrapped", env)
        self.k, self.d = latency_steps, action_delay_steps
        acc = self.base.world.accelerations["ego"]
        self._acc = [float(x) for x in acc]
        self._idle = idle_action(acc)  # what ActionDelay applies at first (its default_action)
        self._sent: list[int] = []
        self._steps = 0

    def view(self, obs):
        """What the policy reads in place of the ego observation ``obs`` of the current step."""
        raise NotImplementedError

    def restart(self) -> None:
        """Per-episode state of a subclass, cleared at :meth:`reset`."""

    def __getattr__(self, name):  # diagnostics, name, ... of the wrapped policy
        return getattr(self.policy, name)

    def reset(self, seed=None) -> None:
        self._sent, self._steps = [], 0
        self.restart()
        self.policy.reset(seed)

    def act(self, obs) -> int:
        a = int(self.policy.act(self.view(obs)))
        self._sent.append(a)
        return a

    def after_step(self, actions, obs, rewards, infos) -> None:
        self._steps += 1
        hook = getattr(self.policy, "after_step", None)
        if hook is None:
            return
        if "ego" in obs:
            obs = dict(obs, ego=self.view(obs["ego"]))
        hook(actions, obs, rewards, infos)

    def applied_command(self, j: int) -> int:
        """The action the env applies at step ``j``: the one sent ``d`` steps earlier."""
        i = j - self.d
        return self._sent[i] if 0 <= i < len(self._sent) else self._idle


class DelayCompensated(ObservationView):
    """``policy`` acting on observations predicted ``latency_steps`` + ``action_delay_steps``
    ahead (module docstring). ``env``: the env the policy plays (faulted or not); its
    unwrapped world gives the paths, the actuator and the dynamics."""

    @classmethod
    def for_faults(cls, policy, env, faults) -> "DelayCompensated":
        """``policy`` compensating the latency and action delay of ``faults``
        (an :class:`envs.faults.FaultConfig`)."""
        return cls(policy, env, faults.latency_steps, faults.action_delay_steps)

    def view(self, obs):
        return self.predict(obs)

    def predict(self, obs):
        """The ego observation ``obs`` (taken at ``max(0, e - k)``) predicted to step ``e + d``."""
        if not (self.k or self.d):
            return obs
        e = self._steps
        tau = max(0, e - self.k)
        return self.advance(obs, [self.applied_command(j) for j in range(tau, e + self.d)])

    def advance(self, obs, commands):
        """``obs`` after the ego applies ``commands`` (action indices, one per step) and the target
        holds its observed acceleration for as many steps."""
        if not commands:
            return obs
        w = self.base.world
        o = np.asarray(obs, dtype=np.float64)
        ego = VehicleState(w.s_conflict["ego"] - o[O.OWN_TO_CONFLICT], o[O.OWN_SPEED], o[O.OWN_ACCEL])
        tgt = VehicleState(w.s_conflict["target"] - o[O.OTHER_TO_CONFLICT], o[O.OTHER_SPEED], o[O.OTHER_ACCEL])
        present = o[O.OTHER_PRESENT] >= 0.5
        for c in commands:
            ego = w.advance("ego", ego, float(w.applied("ego", ego.a, self._acc[c])))
            if present:
                tgt = w.advance("target", tgt, tgt.a)
        return self.base.observe("ego", {"ego": ego, "target": tgt}, other_present=bool(present))
