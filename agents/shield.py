"""A braking shield: the last moment to stop short of the conflict is not left to the table.

A tabular policy is exact only at its bin centres. Near the edge of the last chance to
stop, the greedy action of a bin that also holds states with room to spare can be a
gentle brake that no longer suffices (issue 11: a malicious target at 15.6 m/s, the ego
easing −0.5 m/s² at a time and reaching its stop line at 2 m/s). The shield watches
every env step, whether or not a held decision closes, and commands full braking when

* the ego can still stop short of its conflict window, but by less than ``slack_s``
  seconds of driving on (:func:`agents.margins.margins`' braking slack, computed with the
  jerk-limited ramp from the current acceleration), and
* going first is not open by at least ``go_margin_s`` (the go margin at full throttle,
  with the target holding its observed acceleration or speed, as the state reads it), and
* nor is flowing in behind it: holding its current acceleration, the ego would enter its
  window less than ``flow_margin_s`` after the target has left its own
  (:attr:`agents.margins.Margins.flow_s`).

Past that point, when it can no longer stop short and yielding is closed too (braking as
hard as it can it would enter its window less than ``commit_yield_s`` after the target
has left), the ego is committed: while going first is tight (the go margin below
``commit_go_s``) the shield takes whichever way has the larger margin, full throttle
(going first) or full braking (letting the target through first). A table that had
decided to go but eases off would otherwise let the go margin it relied on melt away.

It is checked once per step, so a slack above one step's worth (0.1 s) at the firing step
still leaves room to stop: the ramp from the applied acceleration down to ``a_min`` is the
one :func:`agents.margins.ramped_stop` assumed. Nothing else changes: the table still
decides every other step, and learning credits the table's decision (the shield is part
of the environment the table learns in), for ablations A, B and C alike. It is the kind
of rule-based safety layer (a "shield", Alshiekh et al., 2018) an automated-driving stack
puts under a learned planner; ``shield.enabled = false`` gives the table alone.
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.margins import MarginGeometry, Margins, margins, ramped_stop
from aseq_marl.model.config import Config, param
from envs import observation as O
from envs.kinematics import advance


@dataclass(frozen=True)
class ShieldConfig(Config):
    """When the shield overrides the table with full braking (module docstring)."""

    enabled: bool = param(True, "-", "brake in full when the last chance to stop short of the conflict is near "
                          "and going first is not open (false: the table alone)")
    slack_s: float = param(0.2, "s", "fire when the braking slack (how long the ego can drive on before it must "
                           "brake to stop short) falls below this; at least one step (dt) of room", low=0.0, high=10.0)
    go_margin_s: float = param(0.1, "s", "...and the go margin (the target's entry minus the ego's exit at full "
                               "throttle) is below this", low=-10.0, high=10.0)
    flow_margin_s: float = param(0.2, "s", "...and the ego, holding its acceleration, would enter its window less "
                                 "than this after the target has left its own", low=-10.0, high=10.0)
    commit_yield_s: float = param(0.2, "s", "committed (it can no longer stop short): take the larger margin at full "
                                  "throttle or full braking when the yield margin is below this...", low=-10.0, high=10.0)
    commit_go_s: float = param(0.5, "s", "...and the go margin below this (a wide-open go is left to the table)",
                               low=-10.0, high=10.0)
    finish_brake: bool = param(False, "-", "also brake in full when the slack is below slack_s, only going first "
                               "is open and the table's command brakes anyway (it has given up going first: make it "
                               "a stop, not a half-brake that closes both ways)")
    lookahead: bool = param(False, "-", "also brake in full when one more step at the table's command would leave "
                            "the ego unable to stop short while going first and flowing in are not open (an "
                            "accelerating ego can lose more than one step of slack in a step)")

    def inert_fields(self) -> dict[str, str]:
        """Every threshold when the shield is off."""
        if self.enabled:
            return {}
        return dict.fromkeys(("slack_s", "go_margin_s", "flow_margin_s", "commit_yield_s", "commit_go_s",
                              "finish_brake", "lookahead"), "with enabled = false (no shield)")


class Shield:
    """The override of one ego (:class:`ShieldConfig`) in ``world`` (its actuator:
    :meth:`envs.world.World.applied_index`), with the margins' ``geometry``.

    ``stopped_speed_mps`` and ``target_accel`` read the target as the state does
    (``discretisation.stopped_speed_mps``, ``discretisation.target_motion == "accel"``)."""

    def __init__(self, cfg: ShieldConfig, geometry: MarginGeometry, world, *, stopped_speed_mps: float,
                 target_accel: bool):
        self.cfg, self.geometry, self.world = cfg, geometry, world
        self.stopped, self.target_accel = stopped_speed_mps, target_accel
        self._full = len(world.accelerations["ego"]) - 1
        self.fired = 0
        """on how many steps it changed the table's action (since construction)"""

    def margins(self, obs) -> Margins:
        """The margins the shield reads on this ego observation (any sequence of its 20 entries)."""
        return margins(obs, self.geometry, self.stopped, self.target_accel)

    def verdict(self, obs, m: Margins | None = None) -> int:
        """What the shield does on this ego observation: 0 nothing, -1 full braking, +1 full throttle.
        ``m``: :meth:`margins` of ``obs`` when the caller has them already (a batch shares them
        with the state's)."""
        if not self.cfg.enabled:
            return 0
        m = self.margins(obs) if m is None else m
        c = self.cfg
        if m.can_stop:
            return -1 if m.slack_s < c.slack_s and self._no_way_open(m) else 0
        if m.yield_s < c.commit_yield_s and m.go_s < c.commit_go_s:
            return 1 if m.go_s >= m.yield_s else -1
        return 0

    def fires(self, obs) -> bool:
        """Whether the shield overrides the table on this ego observation."""
        return self.verdict(obs) != 0

    def _no_way_open(self, m: Margins) -> bool:
        """Neither going first nor flowing in behind the target is open (by the braking rule's
        margins ``go_margin_s`` and ``flow_margin_s``)."""
        return m.go_s < self.cfg.go_margin_s and m.flow_s < self.cfg.flow_margin_s

    def _loses_stop(self, obs, a: int, a_prev: float, m: Margins) -> bool:
        """:attr:`ShieldConfig.lookahead`: whether the ego can stop short now but, after one more
        step of the table's command ``a`` (as the actuator applies it from ``a_prev``:
        :meth:`envs.world.World.applied`), no longer could, while no way is open."""
        if not (m.can_stop and self._no_way_open(m)):
            return False
        g = self.geometry
        a1 = float(self.world.applied("ego", a_prev, float(self.world.accelerations["ego"][a])))
        ds, v1 = advance(float(obs[O.OWN_SPEED]), a1, g.dt_s, g.ego_v_cap)
        return ramped_stop(v1, a1, g) >= float(obs[O.OWN_TO_CONFLICT]) - ds - g.ego_before_m

    def _half_brake(self, a: int, m: Margins) -> bool:
        """:attr:`ShieldConfig.finish_brake`: the slack is nearly spent, going first is open but
        flowing in is not, and the command ``a`` brakes."""
        c = self.cfg
        return (m.can_stop and m.slack_s < c.slack_s and m.go_s >= c.go_margin_s and m.flow_s < c.flow_margin_s
                and float(self.world.accelerations["ego"][a]) < 0.0)

    def brake(self, a_prev: float) -> int:
        """The action of the strongest braking the actuator reaches from ``a_prev`` (m/s^2)."""
        return self.world.applied_index("ego", a_prev, 0)

    def throttle(self, a_prev: float) -> int:
        """The action of the strongest acceleration the actuator reaches from ``a_prev`` (m/s^2)."""
        return self.world.applied_index("ego", a_prev, self._full)

    def action(self, obs, a: int, m: Margins | None = None) -> int:
        """The table's action ``a``, or the shield's when it fires on the ego observation ``obs``
        (which holds the applied acceleration it ramps from; actions are in ascending order of
        acceleration); ``m`` as in :meth:`verdict`."""
        if not self.cfg.enabled:
            return a
        m = self.margins(obs) if m is None else m
        v = self.verdict(obs, m)
        a_prev = float(obs[O.OWN_ACCEL])
        if v == 0 and self.cfg.lookahead and self._loses_stop(obs, a, a_prev, m):
            v = -1
        if v == 0 and self.cfg.finish_brake and self._half_brake(a, m):
            v = -1
        if v == 0:
            return a
        # a command at least as strong as the shield's stands (the actuator clips it alike)
        out = min(a, self.brake(a_prev)) if v < 0 else max(a, self.throttle(a_prev))
        self.fired += out != a
        return out
