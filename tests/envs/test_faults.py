"""Fault wrappers: each does what it says, is seeded from the reset seed, and keeps the parallel API."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from aseq_marl.model.config import ConfigError
from envs import observation as O
from envs.faults import (
    POSITION_ENTRIES,
    ActionDelay,
    DroppedObservations,
    FaultConfig,
    ObservationLatency,
    ObservationNoise,
    apply_faults,
    parse_faults,
)
from envs.intersection import IntersectionEnv
from envs.scenarios import EgoInit, Scenario, TargetInit

_ACC = {a: IntersectionEnv().accelerations(a) for a in ("ego", "target")}


def _idx(agent, accel):
    """The index of the action of ``agent`` that accelerates at ``accel`` m/s^2 (the ego's action set
    is finer than the target's, so the same index means different accelerations)."""
    return _ACC[agent].index(accel)


def _rollout(env, actions, seed=3, n=30):
    """Observations of both agents over ``n`` steps of a fixed action sequence."""
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for k in range(n):
        if not env.agents:
            break
        obs, *_ = env.step({a: actions(a, k) for a in env.agents})
        out.append(obs)
    return out


def _const(a, k):
    return _idx(a, 0.0)


def _varying(a, k):
    return _idx(a, [3.0, -6.0, -2.0, 1.0, -4.0][k % 5] if a == "ego" else 0.0)


def test_no_fault_is_no_wrapper():
    env = IntersectionEnv()
    assert apply_faults(env, FaultConfig()) is env
    assert apply_faults(env, None) is env


@pytest.mark.parametrize("spec", ["noise=0.5", "latency=2", "drop=0.3", "delay=2", "noise=1,latency=1,drop=0.2,delay=1"])
def test_parallel_api(spec):
    parallel_api_test(apply_faults(IntersectionEnv(), parse_faults(spec), agents=("ego", "target")), num_cycles=100)


def test_noise_perturbs_only_the_faulted_agent_and_keeps_observations_consistent():
    clean = _rollout(IntersectionEnv(), _const)
    noisy = _rollout(ObservationNoise(IntersectionEnv(), pos_std_m=0.5, speed_std_mps=0.5), _const)
    diffs = []
    for c, n in zip(clean, noisy):
        np.testing.assert_array_equal(c["target"], n["target"])  # not faulted
        o, t = n["ego"], c["ego"]
        diffs.append(o[list(POSITION_ENTRIES)] - t[list(POSITION_ENTRIES)])
        # derived entries follow the noisy ones (the env's own formulas)
        assert o[O.DISTANCE] == pytest.approx(np.hypot(o[O.OTHER_X] - o[O.OWN_X], o[O.OTHER_Y] - o[O.OWN_Y]), rel=1e-5)
        assert o[O.OWN_TIME_TO_CONFLICT] == pytest.approx(min(o[O.OWN_TO_CONFLICT] / o[O.OWN_SPEED], 10.0), rel=1e-4)
        assert np.hypot(o[O.OWN_VX], o[O.OWN_VY]) == pytest.approx(o[O.OWN_SPEED], rel=1e-5)
        assert o[O.OWN_ACCEL] == t[O.OWN_ACCEL] and o[O.OTHER_PRESENT] == t[O.OTHER_PRESENT]
    d = np.concatenate(diffs)
    assert abs(d.mean()) < 0.1 and 0.4 < d.std() < 0.6  # N(0, 0.5) on each position entry


def test_noise_does_not_change_the_world():
    env = ObservationNoise(IntersectionEnv(), pos_std_m=2.0, speed_std_mps=2.0)
    ref = IntersectionEnv()
    for e in (env, ref):
        _rollout(e, _const, n=20)
    assert env.vehicles["ego"] == ref.vehicles["ego"] and env.vehicles["target"] == ref.vehicles["target"]


def test_noise_is_seeded_from_the_reset_seed():
    a = _rollout(ObservationNoise(IntersectionEnv(), 0.5, 0.5), _const, seed=11)
    b = _rollout(ObservationNoise(IntersectionEnv(), 0.5, 0.5), _const, seed=11)
    c = _rollout(ObservationNoise(IntersectionEnv(), 0.5, 0.5), _const, seed=12)
    assert all(np.array_equal(x["ego"], y["ego"]) for x, y in zip(a, b))
    assert not all(np.array_equal(x["ego"], y["ego"]) for x, y in zip(a, c))


def test_latency_delivers_the_observation_of_k_steps_ago():
    k = 3
    clean = _rollout(IntersectionEnv(), _varying)
    late = _rollout(ObservationLatency(IntersectionEnv(), steps=k), _varying)
    for t, obs in enumerate(late):
        np.testing.assert_array_equal(obs["ego"], clean[max(t - k, 0)]["ego"])
        np.testing.assert_array_equal(obs["target"], clean[t]["target"])


def test_dropped_observations_repeat_the_previous_one_at_rate_p():
    p = 0.3
    clean = _rollout(IntersectionEnv(), _varying, n=60)
    lossy = _rollout(DroppedObservations(IntersectionEnv(), p=p), _varying, n=60)
    np.testing.assert_array_equal(lossy[0]["ego"], clean[0]["ego"])
    repeats = 0
    for t in range(1, len(lossy)):
        got = lossy[t]["ego"]
        if np.array_equal(got, clean[t]["ego"]):
            continue
        np.testing.assert_array_equal(got, lossy[t - 1]["ego"])  # a lost one repeats what was delivered last
        repeats += 1
    assert 0 < repeats < len(lossy) - 1
    every = _rollout(DroppedObservations(IntersectionEnv(), p=1.0), _varying, n=10)
    assert all(np.array_equal(o["ego"], clean[0]["ego"]) for o in every)


def test_action_delay_applies_the_action_of_k_steps_ago():
    k = 2
    env = ActionDelay(IntersectionEnv(), steps=k)
    env.reset(seed=0)
    # each within the jerk-limited ego's reach (1 m/s^2 per step) of the one before, and of 0 m/s^2
    chosen = [1.0, 0.0, -1.0, 0.0, 1.0, 2.0]
    applied = []
    for a in chosen:
        _, _, _, _, infos = env.step({"ego": _idx("ego", a), "target": _idx("target", 0.0)})
        applied.append(infos["ego"]["accel"])
    assert applied == [0.0] * k + chosen[:-k]  # default: the action nearest 0 m/s^2


def test_faults_seeded_episode_is_deterministic():
    f = parse_faults("noise=0.5,latency=1,drop=0.2,delay=1")
    a = _rollout(apply_faults(IntersectionEnv(), f), _varying, seed=5)
    b = _rollout(apply_faults(IntersectionEnv(), f), _varying, seed=5)
    assert all(np.array_equal(x["ego"], y["ego"]) for x, y in zip(a, b))


def test_oracle_sees_through_observation_faults():
    from agents.oracle import OraclePolicy
    from aseq_marl.episode import run_episode
    from aseq_marl.metrics import episode_metrics
    sc = Scenario("s", EgoInit(40.0, 10.0), TargetInit(52.8, 13.2))
    clean = episode_metrics(run_episode(e := IntersectionEnv(scenarios=sc), {"ego": OraclePolicy(e)}))
    env = apply_faults(IntersectionEnv(scenarios=sc), parse_faults("noise=2,latency=3,drop=0.5"))
    faulty = episode_metrics(run_episode(env, {"ego": OraclePolicy(env)}, seed=1))
    assert faulty.crossing_time_s == clean.crossing_time_s and not faulty.collided


def test_parser_reads_every_key():
    f = parse_faults("noise=0.5,latency=1,drop=0.1,delay=2")
    assert (f.noise_pos_m, f.noise_speed_mps, f.latency_steps, f.drop_prob, f.action_delay_steps) == (0.5, 0.5, 1, 0.1, 2)
    g = parse_faults(" noise_pos = 1.5 , noise_speed=0.2 ")
    assert (g.noise_pos_m, g.noise_speed_mps) == (1.5, 0.2)
    assert parse_faults("") == FaultConfig() == parse_faults("none") == parse_faults(None)
    assert parse_faults(f.label()) == f


@pytest.mark.parametrize("text, names", [
    ("nois=1", "nois"), ("latency=1.5", "latency"), ("drop=2", "drop_prob"), ("noise=-1", "noise_pos_m"),
    ("delay", "delay"), ("noise=nan", "noise"), ("noise=1,noise_pos=2", "noise_pos"), ("drop=inf", "drop"),
])
def test_parser_errors_name_the_key(text, names):
    with pytest.raises(ConfigError, match=names):
        parse_faults(text)


def test_wrappers_reject_bad_arguments():
    env = IntersectionEnv()
    with pytest.raises(ValueError, match="steps"):
        ObservationLatency(env, steps=-1)
    with pytest.raises(ValueError, match="p must"):
        DroppedObservations(env, p=1.5)
    with pytest.raises(ValueError, match="pos_std_m"):
        ObservationNoise(env, pos_std_m=-0.1)
    with pytest.raises(ValueError, match="unknown agent"):
        ActionDelay(env, agents=("bus",))
