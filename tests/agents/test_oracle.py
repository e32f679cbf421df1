"""The oracle planner: fastest collision-free crossing under the ego's own limits."""

import pytest

from agents.oracle import OraclePolicy, plan_crossing
from agents.scripted import make_ego_policy
from aseq_marl.episode import run_episode
from aseq_marl.metrics import episode_metrics
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit


@pytest.mark.parametrize("name", ["case_a", "case_d_50"])
def test_oracle_crosses_without_collision(name):
    env = IntersectionEnv()
    m = episode_metrics(run_episode(env, {"ego": OraclePolicy(env)}, scenario=name))
    assert not m.collided and m.crossing_time_s is not None
    assert m.min_speed_mps >= 0


def test_oracle_is_at_least_as_fast_as_scripted_egos():
    env = IntersectionEnv()
    env.reset(options={"scenario": "case_a"})
    best = plan_crossing(env).crossing_time_s
    for name in ("constant", "yielding", "accelerate", "brake"):
        m = episode_metrics(run_episode(env, {"ego": make_ego_policy(name, env.accelerations("ego"))}, scenario="case_a"))
        if m.crossing_time_s is not None and not m.collided:
            assert best <= m.crossing_time_s + 1e-9


def test_oracle_with_free_road_is_full_acceleration():
    # target far behind: nothing to avoid, so the fastest plan accelerates to the cap
    sc = Scenario("free", EgoInit(30.0, 8.0), TargetInit(140.0, 10.0, behavior="malicious"))
    env = IntersectionEnv(scenarios=sc)
    env.reset()
    plan = plan_crossing(env)
    acc = np.asarray(env.accelerations("ego"))
    # the jerk-limited actuator (10 m/s^3) reaches +3 m/s^2 from 0 in three steps: +1, +2, +3
    assert acc[plan.actions[:6]].tolist() == [1.0, 2.0, 3.0, 3.0, 3.0, 3.0]


def test_oracle_rejects_random_target():
    from agents.scripted import RandomPolicy
    env = IntersectionEnv()
    env.reset()
    with pytest.raises(ValueError, match="deterministic"):
        plan_crossing(env, target_policy=RandomPolicy(env.accelerations("target")))


# -- the vectorised search ('dp') against the node-by-node reference ('beam') --------------------------

import numpy as np  # noqa: E402

from agents.registry import make_target_policy  # noqa: E402
from agents.scripted import BEHAVIORS, ConstantSpeed  # noqa: E402
from envs.scenarios import load_scenarios, random_suite  # noqa: E402


def _both(sc, beam, target_policy=None):
    env = IntersectionEnv(scenarios=sc)
    env.reset()
    return (plan_crossing(env, target_policy=target_policy, beam=beam, method="dp"),
            plan_crossing(env, target_policy=target_policy, beam=beam, method="beam"))


def _replay(sc, plan, target_policy=None, config=None):
    """Play the plan open-loop in the env; the episode's metrics."""
    env = IntersectionEnv(scenarios=sc, config=config)
    pols = {"ego": _Replay(plan.actions, len(env.accelerations("ego")))}
    if target_policy is not None:
        pols["target"] = target_policy
    return episode_metrics(run_episode(env, pols))


class _Replay:
    def __init__(self, actions, n):
        self.actions, self.n, self.k = actions, n, 0

    def act(self, obs):
        a = self.actions[self.k] if self.k < len(self.actions) else self.n - 1
        self.k += 1
        return a


@pytest.mark.parametrize("sc", load_scenarios("paper"), ids=lambda s: s.name)
def test_dp_equals_beam_on_the_paper_cases(sc):
    fast, ref = _both(sc, beam=2000)
    assert fast.crossing_time_s == ref.crossing_time_s is not None
    assert fast.actions == ref.actions and fast.expanded == ref.expanded
    m = _replay(sc, fast)
    assert not m.collided and m.crossing_time_s == pytest.approx(fast.crossing_time_s)


MIXED = random_suite(12, 31, behaviors={b: 1.0 for b in BEHAVIORS}, prefix="eq")


@pytest.mark.parametrize("sc", MIXED, ids=lambda s: f"{s.name}_{s.target.behavior}")
def test_dp_equals_beam_on_a_random_suite_of_every_behaviour(sc):
    # a narrower beam keeps the reference fast; the pruning is the same at any width
    fast, ref = _both(sc, beam=150)
    assert fast.crossing_time_s == ref.crossing_time_s
    assert fast.actions == ref.actions
    if fast.crossing_time_s is not None:
        m = _replay(sc, fast)
        assert not m.collided and m.crossing_time_s == pytest.approx(fast.crossing_time_s)


def test_the_suite_covers_every_behaviour():
    assert {s.target.behavior for s in MIXED} == set(BEHAVIORS)


@pytest.mark.slow
def test_dp_equals_beam_full_width_on_50_mixed_scenarios():
    for sc in random_suite(50, 7, behaviors={b: 1.0 for b in BEHAVIORS}, prefix="mix"):
        fast, ref = _both(sc, beam=2000)
        assert fast.crossing_time_s == ref.crossing_time_s, sc.name
        if fast.crossing_time_s is not None:
            assert not _replay(sc, fast).collided


class _NoBatch:
    """A deterministic target without ``act_batch`` (as a learned policy may be): asked row by row."""

    def __init__(self, inner):
        self.inner = inner

    def act(self, obs):
        return self.inner.act(obs)


def test_plans_against_the_given_target_policy():
    # against the scenario's malicious target (holds 13.2 m/s) the ego must let it pass first
    sc = Scenario("x", EgoInit(40.0, 10.0), TargetInit(45.0, 13.2, behavior="malicious"))
    env = IntersectionEnv(scenarios=sc)
    env.reset()
    acc_t = env.accelerations("target")
    # the actual driver brakes to a stop before the box: the ego can go first, at full acceleration
    braking = make_target_policy("lawful", acc_t, cruise_speed_mps=0.0)
    default = plan_crossing(env, beam=2000)
    given = plan_crossing(env, target_policy=braking, beam=2000)
    assert given.crossing_time_s < default.crossing_time_s
    acc = np.asarray(env.accelerations("ego"))
    assert acc[given.actions[:3]].tolist() == [1.0, 2.0, 3.0]  # the ramp to full acceleration
    assert plan_crossing(env, target_policy=_NoBatch(braking), beam=2000).actions == given.actions
    assert plan_crossing(env, target_policy=_NoBatch(braking), beam=2000, method="beam").actions == given.actions
    m = _replay(sc, given, target_policy=make_target_policy("lawful", acc_t, cruise_speed_mps=0.0))
    assert not m.collided and m.crossing_time_s == pytest.approx(given.crossing_time_s)


def test_oracle_policy_uses_its_target_policy_and_method():
    sc = Scenario("x", EgoInit(40.0, 10.0), TargetInit(52.8, 13.2, behavior="malicious"))
    env = IntersectionEnv(scenarios=sc)
    tp = ConstantSpeed(env.accelerations("target"))
    m = episode_metrics(run_episode(env, {"ego": OraclePolicy(env, target_policy=tp, method="beam", beam=300),
                                          "target": ConstantSpeed(env.accelerations("target"))}))
    assert not m.collided and m.crossing_time_s is not None
    with pytest.raises(ValueError, match="method"):
        OraclePolicy(env, method="astar")
    env.reset()
    with pytest.raises(ValueError, match="method"):
        plan_crossing(env, method="astar")


def test_no_crossing_is_reported_as_none():
    # the target sits in the box for the whole (short) episode: nobody can cross
    sc = Scenario("blocked", EgoInit(20.0, 5.0), TargetInit(0.0, 0.0, behavior="malicious"), duration_s=3.0)
    fast, ref = _both(sc, beam=200)
    assert fast.crossing_time_s is None and ref.crossing_time_s is None and fast.actions == []


@pytest.mark.parametrize("sc", load_scenarios("paper")[:1] + MIXED[:4], ids=lambda s: f"{s.name}_{s.target.behavior}")
def test_jerk_bounded_oracle(sc):
    """``max_jerk_mps3`` on the paper's instant actuator (a jerk-limited ego: the test below)."""
    env = IntersectionEnv(scenarios=sc, config=_limited_config(None))
    env.reset()
    free = plan_crossing(env, beam=150)
    fast = plan_crossing(env, beam=150, max_jerk_mps3=10.0)
    ref = plan_crossing(env, beam=150, method="beam", max_jerk_mps3=10.0)
    assert fast.actions == ref.actions and fast.crossing_time_s == ref.crossing_time_s
    if fast.crossing_time_s is None:
        return
    assert fast.crossing_time_s >= free.crossing_time_s  # a bound can only cost time
    acc = np.array(env.accelerations("ego"))[fast.actions]
    jumps = np.abs(np.diff(np.concatenate([[sc.ego.accel_mps2], acc])))
    assert jumps.max() <= 1.0 + 1e-9  # 10 m/s^3 x 0.1 s
    m = _replay(sc, fast, config=_limited_config(None))
    assert not m.collided and m.crossing_time_s == pytest.approx(fast.crossing_time_s)


def test_jerk_bound_must_be_positive():
    env = IntersectionEnv()
    env.reset()
    with pytest.raises(ValueError, match="max_jerk_mps3"):
        plan_crossing(env, max_jerk_mps3=0.0)


@pytest.mark.parametrize("sc", [s for s in MIXED if s.target.behavior in ("malicious", "deceptive")][:4]
                         + load_scenarios("paper")[:1], ids=lambda s: f"{s.name}_{s.target.behavior}")
def test_one_shared_target_state_gives_the_same_plan(sc):
    """Against a target that ignores the ego the dp search keeps one target state per layer;
    asking the same policy about every node (ignores_other switched off) gives the same plan."""
    from agents.registry import make_target
    env = IntersectionEnv(scenarios=sc)
    env.reset()
    shared = make_target(sc.target, env.accelerations("target"))
    assert shared.ignores_other
    per_node = make_target(sc.target, env.accelerations("target"))
    per_node.ignores_other = False
    a, b = plan_crossing(env, target_policy=shared), plan_crossing(env, target_policy=per_node)
    assert (a.actions, a.crossing_time_s, a.expanded) == (b.actions, b.crossing_time_s, b.expanded)


def _limited_config(jerk=10.0):
    from aseq_marl.model.config import EnvConfig
    w = EnvConfig().world
    return EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=jerk)))


@pytest.mark.parametrize("sc", load_scenarios("paper")[:2] + MIXED[:4], ids=lambda s: f"{s.name}_{s.target.behavior}")
def test_the_oracle_drives_the_jerk_limited_ego_it_is_given(sc):
    """With world.ego.jerk_limit_mps3 the oracle plans under the actuator's limit on its own
    (dp equal to the reference), and the plan replayed in that env applies every command as
    planned (none out of reach), crosses at the planned time and does not collide."""
    cfg = _limited_config()
    env = IntersectionEnv(scenarios=sc, config=cfg)
    env.reset()
    fast, ref = plan_crossing(env, beam=150), plan_crossing(env, beam=150, method="beam")
    assert fast.actions == ref.actions and fast.crossing_time_s == ref.crossing_time_s
    if fast.crossing_time_s is None:
        return
    play = IntersectionEnv(scenarios=sc, config=cfg)
    play.reset()
    acc = play.accelerations("ego")
    tpol = make_target_policy(sc.target.behavior, play.accelerations("target"), **sc.target.params)
    tpol.reset(sc.seed)
    obs = play._observe("target")
    applied = []
    for a in fast.actions:
        acts = {"ego": a}
        if "target" in play.agents:
            acts["target"] = int(tpol.act(obs))
        out, _, _, _, info = play.step(acts)
        obs = out.get("target", obs)
        applied.append(info["ego"]["accel"])
        assert not play.collided
    assert applied == [acc[a] for a in fast.actions]
    assert "ego" not in play.agents and play.time_s == pytest.approx(fast.crossing_time_s)
    free = IntersectionEnv(scenarios=sc)
    free.reset()
    assert fast.crossing_time_s >= plan_crossing(free, beam=150).crossing_time_s  # the limit can only cost time
