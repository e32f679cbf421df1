"""The suite oracle (agents.oracle_suite.plan_suite): the per-scenario dp plans, a whole suite at once."""

import dataclasses

import numpy as np
import pytest

from agents.oracle import OraclePolicy, plan_crossing
from agents.oracle_suite import plan_suite
from agents.registry import make_target_policy
from agents.scripted import BEHAVIORS, LEVEL_K_BEHAVIORS, RandomPolicy
from aseq_marl.episode import run_episode
from aseq_marl.metrics import episode_metrics
from aseq_marl.model.config import EnvConfig
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit, load_scenarios, random_suite

EVERY = {b: 1.0 for b in (*BEHAVIORS, *LEVEL_K_BEHAVIORS)}


def _suite():
    """Paper cases, random scenarios of every behaviour (reactive included), behaviour parameters,
    a scenario without a crossing and scenarios of other durations."""
    extra = [
        Scenario("blocked", EgoInit(20.0, 5.0), TargetInit(0.0, 0.0, behavior="malicious"), duration_s=3.0),
        Scenario("short", EgoInit(30.0, 9.0), TargetInit(33.0, 11.0, behavior="lawful"), duration_s=2.0),
        Scenario("speeding", EgoInit(35.0, 10.0), TargetInit(40.0, 11.0, behavior="malicious",
                                                               params={"overspeed": 0.25}), duration_s=7.0),
        Scenario("stops", EgoInit(40.0, 10.0), TargetInit(45.0, 13.2, behavior="lawful",
                                                          params={"cruise_speed_mps": 0.0})),
    ]
    mixed = random_suite(14, 31, behaviors=EVERY, prefix="st")
    return load_scenarios("paper")[:2] + mixed[:7] + extra + mixed[7:]


SUITE = _suite()


def _instant():
    w = EnvConfig().world
    return EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=None)))


def _dp(env, sc, method="dp", **kw):
    env.reset(options={"scenario": sc.name})
    return plan_crossing(env, method=method, **kw)


def _same(a, b):
    return (a.actions, a.crossing_time_s, a.expanded) == (b.actions, b.crossing_time_s, b.expanded)


def test_the_suite_covers_what_it_should():
    assert {s.target.behavior for s in SUITE} == set(EVERY)
    assert len({s.duration_s for s in SUITE}) >= 3


@pytest.mark.parametrize("world,beam,jerk", [("jerk-limited", 150, None), ("instant", 150, None),
                                             ("instant", 150, 10.0), ("jerk-limited", 2000, None)])
def test_suite_plans_equal_the_per_scenario_plans(world, beam, jerk):
    env = IntersectionEnv(scenarios=SUITE, config=_instant() if world == "instant" else None)
    scenarios = SUITE if beam < 2000 else SUITE[:4] + SUITE[9:12]  # the full beam on a few: the slowest
    plans = plan_suite(env, scenarios, beam=beam, max_jerk_mps3=jerk, chunk=5)
    assert len(plans) == len(scenarios)
    for sc, got in zip(scenarios, plans):
        want = _dp(env, sc, beam=beam, max_jerk_mps3=jerk)
        assert _same(got, want), sc.name
    by_name = dict(zip((s.name for s in scenarios), plans))
    assert by_name["blocked"].crossing_time_s is None and by_name["blocked"].actions == []
    assert sum(p.crossing_time_s is not None for p in plans) >= len(plans) // 2  # real plans, not only failures


def test_suite_plans_equal_the_per_scenario_plans_in_the_roundabout():
    from envs.roundabout import RoundaboutEnv
    picks = SUITE[:2] + SUITE[9:13]
    env = RoundaboutEnv(scenarios=picks)
    for sc, got in zip(picks, plan_suite(env, beam=150)):
        assert _same(got, _dp(env, sc, beam=150)), sc.name


def test_suite_plans_equal_the_node_by_node_reference():
    env = IntersectionEnv(scenarios=SUITE)
    picks = [SUITE[0], *(next(s for s in SUITE if s.target.behavior == b) for b in ("lawful", "reactive"))]
    for sc, got in zip(picks, plan_suite(env, picks, beam=100)):
        assert _same(got, _dp(env, sc, method="beam", beam=100)), sc.name


def test_the_result_does_not_depend_on_how_the_suite_is_cut():
    env = IntersectionEnv(scenarios=SUITE, config=_instant())
    a = plan_suite(env, beam=60, chunk=1)
    b = plan_suite(env, beam=60, chunk=len(SUITE))
    assert all(_same(x, y) for x, y in zip(a, b))


class _NoBatch:
    """A deterministic target without ``act_batch`` (asked row by row)."""

    def __init__(self, inner):
        self.inner = inner

    def act(self, obs):
        return self.inner.act(obs)


def test_given_target_policies_are_planned_against():
    env = IntersectionEnv(scenarios=SUITE)
    acc = env.accelerations("target")
    braking = make_target_policy("lawful", acc, cruise_speed_mps=0.0)
    picks = SUITE[:3]
    given = [braking, _NoBatch(braking), None]  # one object for two scenarios, one row by row, one default
    for sc, tp, got in zip(picks, given, plan_suite(env, picks, given, beam=150)):
        assert _same(got, _dp(env, sc, beam=150, target_policy=tp)), sc.name


def test_bad_arguments_are_refused():
    env = IntersectionEnv(scenarios=SUITE[:2])
    with pytest.raises(ValueError, match="target_policies"):
        plan_suite(env, target_policies=[None])
    with pytest.raises(ValueError, match="chunk"):
        plan_suite(env, chunk=0)
    with pytest.raises(ValueError, match="beam"):
        plan_suite(env, beam=0)
    with pytest.raises(ValueError, match="deterministic"):
        plan_suite(env, target_policies=[RandomPolicy(env.accelerations("target")), None])


def test_plan_crossing_suite_method_plans_from_the_current_state():
    env = IntersectionEnv(scenarios=SUITE[0])
    env.reset()
    env.step({"ego": 3, "target": 4})
    env.step({"ego": 4, "target": 4})
    assert _same(plan_crossing(env, method="suite", beam=150), plan_crossing(env, beam=150))


def test_the_oracle_policy_plans_a_suite_in_batches_with_the_same_episodes():
    """``OraclePolicy``'s suite batches give the same episodes as planning each alone; an
    episode that does not start from one of the env's scenarios is planned alone."""
    scenarios = SUITE[:2] + SUITE[9:13]
    env = IntersectionEnv(scenarios=scenarios)

    def metrics(policy):
        return [episode_metrics(run_episode(env, {"ego": policy}, seed=0, scenario=sc.name)).to_dict()
                for sc in scenarios]

    batched = OraclePolicy(env, beam=150, batch=4)
    assert metrics(batched) == metrics(OraclePolicy(env, beam=150, batch=1))
    assert batched._plans == {}  # every plan was used by its episode
    other = dataclasses.replace(scenarios[1], name="not_in_the_env")
    m = episode_metrics(run_episode(env, {"ego": batched}, scenario=other))
    ref = episode_metrics(run_episode(env, {"ego": OraclePolicy(env, beam=150, batch=1)}, scenario=other))
    assert m.to_dict() == ref.to_dict()
    with pytest.raises(ValueError, match="batch"):
        OraclePolicy(env, batch=0)


def test_the_oracle_policy_plans_ahead_only_in_suite_order():
    env = IntersectionEnv(scenarios=SUITE[:6])
    pol = OraclePolicy(env, beam=60, batch=3)
    for k, left in ((4, set()), (0, {1, 2}), (1, {2}), (2, set()), (3, {4, 5})):
        run_episode(env, {"ego": pol}, scenario=SUITE[k].name)
        assert set(pol._plans) == left, k


@pytest.mark.slow
def test_suite_plans_equal_the_per_scenario_plans_full_width_on_60_mixed_scenarios():
    suite = random_suite(60, 7, behaviors=EVERY, prefix="mix")
    env = IntersectionEnv(scenarios=suite)
    for sc, got in zip(suite, plan_suite(env)):
        assert _same(got, _dp(env, sc)), sc.name


def test_ranked_is_the_lexsort_of_scenario_arc_length_and_first_appearance():
    from agents.oracle_suite import _ranked
    rng = np.random.default_rng(5)
    s = rng.choice(rng.uniform(0.0, 50.0, 300), 2000)  # many equal arc lengths
    sid = np.sort(rng.integers(0, 7, 2000))
    first = rng.permutation(5000)[:2000]
    np.testing.assert_array_equal(_ranked(s, sid, first, 13), np.lexsort((first, -s, sid)))


def test_first_furthest_is_each_keys_furthest_first_among_equals():
    from agents.oracle import first_furthest
    rng = np.random.default_rng(6)
    key = rng.integers(0, 400, 3000)
    cs = rng.choice(np.arange(20.0), 3000)  # ties within keys
    win, first = first_furthest(key, cs, 12)
    for k, w, f in zip(np.unique(key), win, first):
        at = np.flatnonzero(key == k)
        assert w == at[np.flatnonzero(cs[at] == cs[at].max())[0]] and f == at[0]
    np.testing.assert_array_equal(first_furthest(key, cs, None)[0], win)


def test_first_furthest_finds_the_furthest_where_a_keys_arc_lengths_rise():
    """Candidates nearly in descending arc length (a search's order), with rises inside keys:
    each key's winner and first appearance equal a brute-force search's."""
    from agents.oracle import first_furthest
    rng = np.random.default_rng(7)
    for trial in range(20):
        m = int(rng.integers(1, 4000))
        key = rng.integers(0, int(rng.integers(1, 600)), m)
        cs = -np.arange(m) * 0.01 + np.where(rng.random(m) < 0.05, rng.uniform(0, 5, m), 0.0)
        if trial % 2:
            cs = np.round(cs, 1)  # ties
        for ibits in (13, None):
            win, first = first_furthest(key, cs, ibits)
            for k, w, f in zip(np.unique(key), win, first):
                at = np.flatnonzero(key == k)
                assert w == at[np.flatnonzero(cs[at] == cs[at].max())[0]] and f == at[0]


def test_dense_ids_is_unique_inverse():
    from agents.oracle_suite import dense_ids
    rng = np.random.default_rng(8)
    for n in (0, 1, 2, 50, 5000):
        v = np.repeat(rng.integers(0, 40, n), rng.integers(1, 6, n))  # runs of equal values, repeated values apart
        got = dense_ids(v)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, np.unique(v, return_inverse=True)[1].reshape(-1))


def test_children_leave_out_the_dropped_columns():
    """_children with a drop mask: the children without it, less those whose column's bit is set,
    in the same order (the table path for narrow reaches, the filter path for wide ones)."""
    from agents.oracle_suite import _children, _reach_table
    rng = np.random.default_rng(3)
    acc = np.arange(-6.0, 3.01, 0.5)
    a_order = acc[::-1]
    for da_max in (1.0 + 1e-9, 0.5 + 1e-9, None):
        lo, count, _ = _reach_table(acc, a_order, da_max, np.array([0.0, -2.5]))
        for n in (1, 7, 300):
            ec = rng.integers(0, lo.size, n)
            drop = rng.integers(0, 1 << acc.size, n) * (rng.random(n) < 0.7)
            c_par, c_col = _children(lo, count, ec)
            kept = ((drop[c_par] >> c_col) & 1) == 0
            got = _children(lo, count, ec, drop)
            np.testing.assert_array_equal(got[0], c_par[kept])
            np.testing.assert_array_equal(got[1], c_col[kept])


def test_bit_table_lists_set_bits():
    from agents.oracle_suite import _bit_table
    offsets, n_set = _bit_table(5)
    for m in range(32):
        pos = [b for b in range(5) if m >> b & 1]
        assert n_set[m] == len(pos) and list(offsets[m, :len(pos)]) == pos


def test_mixed_speed_blocks_bounds():
    """_same_child_keys is True only where every action gives both speeds' children one key, and
    _spread_bound bounds the step lengths' difference between the two speeds."""
    from agents.oracle_suite import _same_child_keys, _spread_bound
    from envs.kinematics import advance
    rng = np.random.default_rng(5)
    a_order = np.arange(3.0, -6.01, -0.5)
    dt, cap = 0.1, 15.0
    a_dt = a_order * dt
    u_lo = np.concatenate([rng.uniform(0, cap, 500), [0.0, cap, 0.3, 0.05]])
    u_hi = np.nextafter(u_lo, np.inf) + np.where(np.arange(u_lo.size) % 3 == 0, 4e-7, 0.0)
    u_hi = np.minimum(u_hi, cap)
    same = _same_child_keys(u_lo, u_hi, a_dt, a_order, cap)
    bound = _spread_bound(u_lo, u_hi, a_order, cap)
    for i in range(u_lo.size):
        for a in a_order:
            d0, v0 = advance(float(u_lo[i]), float(a), dt, cap)
            d1, v1 = advance(float(u_hi[i]), float(a), dt, cap)
            assert abs(d1 - d0) <= bound[i]
            key = [(round(v * 1e6), (v <= 0 and a < 0) or (v >= cap and a > 0)) for v in (v0, v1)]
            if same[i]:
                assert key[0] == key[1]
