"""The braking shield (agents.shield): a table that would run into the target is stopped short,
an open crossing is left alone, and every player of a table applies it alike."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents.aseq_agent import AgentConfig, Learner, check_compatible, checkpoint_meta
from agents.batched import BatchedLearner
from agents.margins import MarginGeometry, margins, ramped_stop
from agents.shield import Shield, ShieldConfig
from aseq_marl.model.config import ConfigError
from envs import observation as O
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit

V_T = 13.2  # m/s: a malicious target holding its speed


def _scenario(name: str, d_ego: float, gap_s: float) -> Scenario:
    """The ego ``d_ego`` m from the conflict point at 10 m/s; the target arrives ``gap_s`` after it."""
    return Scenario(name, EgoInit(d_ego, 10.0), TargetInit(V_T * (d_ego / 10.0 + gap_s), V_T, behavior="malicious"),
                    duration_s=10.0)


SUITE = [_scenario("together", 20.0, 0.0), _scenario("just_before", 30.0, -0.3), _scenario("after", 30.0, 0.3)]


def _speeding_learner(on: bool) -> Learner:
    """Ablation B (no ToM model needed) with a table whose greedy action is always the strongest
    acceleration the actuator reaches: a driver that never brakes."""
    cfg = AgentConfig(ablation="B")
    # its decisions commanded at once (no planner ramp): full throttle from the first step
    cfg = cfg.replace(shield=cfg.shield.replace(enabled=on), qlearning=cfg.qlearning.replace(command_jerk_mps3=None))
    env = IntersectionEnv(scenarios=SUITE, config=cfg.env)
    n = len(env.accelerations("ego"))
    probe = Learner(cfg, env, 0)
    return Learner(cfg, env, 0, q=np.broadcast_to(np.arange(n, dtype=float), probe.table.q.shape).copy())


def _play(learner: Learner, name: str) -> dict:
    return learner.episode(0.0, learn=False, scenario=name, rewards=False)


@pytest.mark.parametrize("name", ["together", "just_before"])
def test_a_table_that_never_brakes_collides_and_the_shield_stops_it_short(name):
    assert _play(_speeding_learner(False), name)["collided"]
    shielded = _speeding_learner(True)
    out = _play(shielded, name)
    assert not out["collided"] and out["cleared"]
    assert shielded.shield.fired > 0


def test_the_shield_leaves_a_crossing_alone_when_the_target_is_gone_in_time():
    """The ego arrives 0.3 s before the target would... at full throttle it clears first; the
    shield never fires and the episode is the table's own."""
    off, on = _speeding_learner(False), _speeding_learner(True)
    a, b = _play(off, "after"), _play(on, "after")
    assert not a["collided"] and a == b
    assert on.shield.fired == 0


def _shield(enabled=True) -> tuple[Shield, MarginGeometry]:
    env = IntersectionEnv(scenarios=SUITE)
    g = MarginGeometry.from_world(env.world)
    return Shield(ShieldConfig(enabled=enabled), g, env.world, stopped_speed_mps=1.0, target_accel=True), g


def _obs(d_e, v_e, d_t, v_t, a_e=0.0):
    return O.make(own_to_conflict=d_e, own_speed=v_e, own_accel=a_e, other_to_conflict=d_t, other_speed=v_t,
                  other_present=1.0)


def test_the_shield_fires_only_at_the_last_chance_to_stop_with_the_target_in_the_way():
    sh, g = _shield()
    # the ego can stop with 1.2 m (0.1 s at 12 m/s) to spare, the target arriving with it
    x = g.ego_before_m + ramped_stop(12.0, 0.0, g) + 1.2
    m = margins(_obs(x, 12.0, 22.0, 12.0), g, 1.0, True)
    assert m.can_stop and m.slack_s < 0.2 and m.go_s < 0.1 and m.flow_s < 0.2
    assert sh.fires(_obs(x, 12.0, 22.0, 12.0))
    # room to spare: not yet
    assert not sh.fires(_obs(x + 10.0, 12.0, 32.0, 12.0))
    # the target is inside its window and gone before the ego gets there: it may flow in behind
    gone = _obs(x, 12.0, -g.target_after_m + 2.0, 12.0)
    assert margins(gone, g, 1.0, True).flow_s > 0.2 and not sh.fires(gone)
    # no target in the way (past the conflict, or stopped short of it)
    assert not sh.fires(_obs(x, 12.0, -20.0, 12.0))
    assert not sh.fires(_obs(x, 12.0, 22.0, 0.0))
    # off: never
    assert not _shield(enabled=False)[0].fires(_obs(x, 12.0, 22.0, 12.0))


def test_the_shield_brakes_as_hard_as_the_actuator_reaches():
    sh, _ = _shield()
    acc = IntersectionEnv(scenarios=SUITE).accelerations("ego")
    reach = 1.0  # m/s^2 per step: 10 m/s^3 x 0.1 s
    for a_prev in (2.0, 0.0, -4.5, -5.5, -6.0):
        assert acc[sh.brake(a_prev)] == pytest.approx(max(a_prev - reach, acc[0]))


@pytest.mark.parametrize("batch", [1, 3])
def test_the_batched_player_applies_the_shield_as_the_sequential_one(batch):
    seq, bat = _speeding_learner(True), _speeding_learner(True)
    outs = BatchedLearner(bat, batch).play([sc.name for sc in SUITE])
    for sc, out in zip(SUITE, outs):
        ref = _play(seq, sc.name)
        assert (out["collided"], out["cleared"], out["steps"]) == (ref["collided"], ref["cleared"], ref["steps"])
    assert not any(o["collided"] for o in outs)


def test_schema_4_checkpoints_load_without_the_shield():
    meta = checkpoint_meta(AgentConfig(), seed=0, episodes_done=1)
    old = json.loads(json.dumps(meta))
    old["config_schema"] = 4
    del old["config"]["shield"]
    assert AgentConfig().shield.enabled
    assert not check_compatible(old).shield.enabled
    assert check_compatible(meta).shield.enabled


def test_shield_config_names_a_bad_field():
    with pytest.raises(ConfigError, match="slack_s"):
        ShieldConfig(slack_s=-1.0)


def test_a_committed_ego_takes_the_larger_margin_while_going_first_is_tight():
    sh, g = _shield()
    acc = IntersectionEnv(scenarios=SUITE).accelerations("ego")
    # 6 m short of its window at 10 m/s: it cannot stop (about 8 m plus the ramp)
    x = g.ego_before_m + 6.0
    for d_t, expect in ((25.0, 0), (21.0, 1), (9.0, -1)):
        m = margins(_obs(x, 10.0, d_t, 12.0), g, 1.0, True)
        assert not m.can_stop and m.yield_s < 0.2
        v = sh.verdict(_obs(x, 10.0, d_t, 12.0))
        if expect == 0:  # going first is wide open: the table's own choice
            assert m.go_s >= 0.5 and v == 0
        elif expect == 1:  # going first is tight but the better way: full throttle
            assert 0.0 < m.go_s < 0.5 and m.go_s >= m.yield_s and v == 1
            assert acc[sh.action(_obs(x, 10.0, d_t, 12.0), 12)] == pytest.approx(1.0)
        else:  # the target is nearly there: braking leaves the larger margin
            assert m.go_s < m.yield_s and v == -1
    # a command stronger than the shield's stands
    assert sh.action(_obs(x, 10.0, 21.0, 12.0), 18) == 18


def test_the_lookahead_brakes_before_an_accelerating_ego_loses_its_last_chance_to_stop():
    """An ego at +1 m/s^2 with 0.21 s of slack (above slack_s) whose table asks for +2: one more
    step would leave it unable to stop short (more speed, and a longer ramp down from +2), so with
    ``lookahead`` the shield brakes now; the default shield lets the step happen (the case of
    ``rand_0816`` in docs/model.md, "The shield's blind step")."""
    env = IntersectionEnv(scenarios=SUITE)
    g = MarginGeometry.from_world(env.world)
    acc = env.accelerations("ego")
    plus2 = acc.index(2.0)
    v = 11.0
    x = g.ego_before_m + ramped_stop(v, 1.0, g) + 0.21 * v
    obs = _obs(x, v, 22.0, 12.0, a_e=1.0)  # the target arriving with the ego: no way open
    m = margins(obs, g, 1.0, True)
    assert m.can_stop and m.slack_s > ShieldConfig().slack_s and m.go_s < 0.1 and m.flow_s < 0.2
    plain = Shield(ShieldConfig(), g, env.world, stopped_speed_mps=1.0, target_accel=True)
    ahead = Shield(ShieldConfig(lookahead=True), g, env.world, stopped_speed_mps=1.0, target_accel=True)
    assert plain.action(obs, plus2) == plus2
    assert ahead.action(obs, plus2) == ahead.brake(1.0)
    # after one step of +2 the ego can no longer stop short (what the lookahead foresaw)
    a1 = acc[env.world.applied_index("ego", 1.0, plus2)]
    assert a1 == 2.0
    ds, v1 = v * 0.1 + 0.5 * a1 * 0.01, v + a1 * 0.1
    assert not margins(_obs(x - ds, v1, 22.0 - 1.2, 12.0, a_e=a1), g, 1.0, True).can_stop
    # a command that keeps the stop within reach is left alone; so is an open crossing
    hold = acc.index(1.0)
    assert ahead.action(obs, hold) == hold
    assert ahead.action(_obs(x, v, 60.0, 12.0, a_e=1.0), plus2) == plus2


def test_finish_brake_turns_a_half_brake_with_the_slack_spent_into_a_stop():
    """The traced collision of the ToM-order run (order 3, seed 2, ``eval_malicious_0016``): the
    slack under slack_s, going first still open by the go margin, flowing in not, and the table
    braking at −3 m/s². The default shield leaves it (going first is open) and the half-brake
    closes both ways; with ``finish_brake`` the shield brakes in full. A table that holds or
    accelerates (it is going first) is left alone either way."""
    env = IntersectionEnv(scenarios=SUITE)
    g = MarginGeometry.from_world(env.world)
    acc = env.accelerations("ego")
    v, a_now = 10.15, -3.0
    x = g.ego_before_m + ramped_stop(v, a_now, g) + 0.15 * v
    obs = _obs(x, v, 33.0, 15.4, a_e=a_now)  # the target ~2.1 s out at 15.4 m/s, the ego ~1.4 s
    m = margins(obs, g, 1.0, True)
    assert m.can_stop and m.slack_s < ShieldConfig().slack_s
    assert m.go_s >= ShieldConfig().go_margin_s and m.flow_s < ShieldConfig().flow_margin_s
    plain = Shield(ShieldConfig(), g, env.world, stopped_speed_mps=1.0, target_accel=True)
    finish = Shield(ShieldConfig(finish_brake=True), g, env.world, stopped_speed_mps=1.0, target_accel=True)
    brake3 = acc.index(-3.0)
    assert plain.action(obs, brake3) == brake3
    assert finish.action(obs, brake3) == finish.brake(a_now) and acc[finish.brake(a_now)] == -4.0
    for keep in (acc.index(0.0), acc.index(1.0)):
        assert finish.action(obs, keep) == keep
    # slack to spare: the table's brake stands
    roomy = _obs(x + 5.0, v, 37.0, 15.4, a_e=a_now)
    assert margins(roomy, g, 1.0, True).slack_s > ShieldConfig().slack_s
    assert finish.action(roomy, brake3) == brake3


def test_a_threshold_of_a_disabled_shield_is_refused_naming_it():
    from aseq_marl.model.config import ConfigError
    with pytest.raises(ConfigError, match=r"ShieldConfig\.slack_s has no effect with enabled = false"):
        ShieldConfig.from_dict({"enabled": False, "slack_s": 0.5})
    assert ShieldConfig.from_dict({"enabled": False}).enabled is False
    assert ShieldConfig.from_dict({"slack_s": 0.5}).slack_s == 0.5
