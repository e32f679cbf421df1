"""agents.estimator: the Kalman-filtering ego wrapper.

On noisy observations of vehicles that hold their speed the estimate's error is a fraction of
the noise; the motion model that reads the reported acceleration keeps up with an ego that
brakes and accelerates; without noise the wrapper is the identity; a rebuilt observation is the
env's own; bad configs are rejected naming the field.
"""

import numpy as np
import pytest

from agents.estimator import EstimatorConfig, KalmanFiltered
from aseq_marl.episode import run_episode
from aseq_marl.model.config import ConfigError
from envs import observation as O
from envs.faults import apply_faults, parse_faults
from envs.intersection import IntersectionEnv
from envs.scenarios import load_scenarios, random_suite


def _env(faults: str, scenarios=None):
    return apply_faults(IntersectionEnv(scenarios=scenarios or load_scenarios("paper")), parse_faults(faults))


class _Spy:
    """Wraps an ego policy and records, at each decision, the true observation and the one it was given."""

    def __init__(self, policy, env):
        self.policy, self.base, self.seen = policy, env.unwrapped, []

    def reset(self, seed=None):
        self.policy.reset(seed)

    def act(self, obs):
        self.seen.append((self.base._observe("ego"), np.array(obs, dtype=np.float64)))
        return self.policy.act(obs)


class _Hold:
    """An ego that holds its speed whatever it observes."""

    def __init__(self, accelerations):
        self.a = int(np.argmin(np.abs(np.asarray(accelerations))))

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return self.a


class _Cycle:
    """An ego that brakes and accelerates in a fixed cycle, whatever it observes."""

    def __init__(self):
        self.t = 0

    def reset(self, seed=None):
        self.t = 0

    def act(self, obs):
        self.t += 1
        return [0, 0, 2, 9, 9, 9, 9, 9, 5, 3][self.t % 10]


def _errors(faults: str, make_policy, config=None, episodes: int = 12, wrap: bool = True, known: bool = True):
    """RMS error of each observation entry (the estimate, or the raw reading with ``wrap=False``), over
    the decisions from the 10th on while both vehicles approach the conflict point; one noise seed per
    episode. ``known=False``: the filter is not told the faults' action delay."""
    suite = random_suite(episodes, 99, target_speed_mps=(10.0, 18.0), arrival_gap_s=(-1.5, 1.5), prefix="kf")
    env = _env(faults, suite)
    spy = _Spy(make_policy(env), env)
    f = parse_faults(faults)
    pol = KalmanFiltered(spy, env, (config or EstimatorConfig()).with_faults(f), f.latency_steps,
                         f.action_delay_steps if known else 0) if wrap else spy
    err = []
    for seed, sc in enumerate(suite):
        spy.seen.clear()
        run_episode(env, {"ego": pol}, seed=seed, scenario=sc.name)
        true = np.array([t for t, _ in spy.seen])
        est = np.array([e for _, e in spy.seen])
        keep = ((np.arange(len(true)) >= 10) & (true[:, O.OTHER_PRESENT] == 1)
                & (true[:, O.OWN_TO_CONFLICT] > 0) & (true[:, O.OTHER_TO_CONFLICT] > 0))
        err.append(est[keep] - true[keep])
    err = np.concatenate(err)
    assert len(err) > 150
    return np.sqrt(np.mean(err ** 2, axis=0))


def _hold(env):
    return _Hold(env.accelerations("ego"))


def test_the_estimate_of_vehicles_that_hold_their_speed_is_far_better_than_one_reading():
    raw = _errors("noise=1", _hold, wrap=False)
    est = _errors("noise=1", _hold)
    for i in (O.OTHER_TO_CONFLICT, O.OTHER_SPEED, O.OWN_TO_CONFLICT, O.OWN_SPEED):
        assert raw[i] > 0.8, O.NAMES[i]  # the noise as drawn: std 1 m, 1 m/s
        assert est[i] < 0.4, O.NAMES[i]
    # the derived entries follow: the target's time to the conflict point, the distance between them
    assert est[O.OTHER_TIME_TO_CONFLICT] < 0.5 * raw[O.OTHER_TIME_TO_CONFLICT]
    assert est[O.DISTANCE] < 0.5 * raw[O.DISTANCE]


def test_the_reported_acceleration_keeps_the_estimate_up_with_an_ego_that_brakes_and_accelerates():
    def cycle(env):
        return _Cycle()
    raw = _errors("noise=1", cycle, wrap=False)
    fed = _errors("noise=1", cycle, EstimatorConfig(motion="accel_input", accel_noise_mps2=0.1))
    blind = _errors("noise=1", cycle, EstimatorConfig(motion="constant_velocity", accel_noise_mps2=0.1))
    assert fed[O.OWN_SPEED] < 0.4 * raw[O.OWN_SPEED]
    assert fed[O.OWN_TO_CONFLICT] < 0.4 * raw[O.OWN_TO_CONFLICT]
    # without the acceleration the same filter lags behind every change of speed
    assert blind[O.OWN_SPEED] > 2 * fed[O.OWN_SPEED]


def test_knowing_its_action_delay_the_filter_moves_the_ego_under_the_commands_applied():
    def cycle(env):
        return _Cycle()
    known = _errors("noise=1,delay=3", cycle)
    unknown = _errors("noise=1,delay=3", cycle, known=False)
    assert known[O.OWN_SPEED] < 0.8 * unknown[O.OWN_SPEED]


def test_without_noise_the_wrapper_is_the_identity():
    env = _env("latency=2")
    pol = KalmanFiltered.for_faults(_Cycle(), env, parse_faults("latency=2"))
    obs = env.reset(seed=0, options={"scenario": "case_c"})[0]["ego"]
    assert pol.filtered(obs) is obs
    from agents.scripted import make_ego_policy
    for sc in ("case_a", "case_c", "case_d_25"):
        plain_env, wrapped_env = _env("none"), _env("none")
        a = run_episode(plain_env, {"ego": make_ego_policy("yielding", plain_env.accelerations("ego"))},
                        seed=3, scenario=sc)
        wrapped = KalmanFiltered.for_faults(make_ego_policy("yielding", wrapped_env.accelerations("ego")),
                                            wrapped_env, parse_faults("none"))
        b = run_episode(wrapped_env, {"ego": wrapped}, seed=3, scenario=sc)
        assert np.array_equal(a.actions["ego"], b.actions["ego"]) and a.cleared_time_s == b.cleared_time_s


def test_the_rebuilt_observation_is_the_envs_own():
    """With readings nearly exact (a tiny noise the filter is told of) the estimate is the true
    observation, entry for entry: positions, velocity components, distance, TTC, times."""
    env = _env("noise=0.000001")
    spy = _Spy(_Cycle(), env)
    run_episode(env, {"ego": KalmanFiltered.for_faults(spy, env, parse_faults("noise=0.000001"))},
                seed=0, scenario="case_c")
    keep = [i for i in range(O.SIZE) if i not in (O.OWN_TIME_TO_CONFLICT, O.OTHER_TIME_TO_CONFLICT)]
    both = [(t, e) for t, e in spy.seen if t[O.OTHER_PRESENT] == 1]
    assert len(both) > 30
    assert max(float(np.max(np.abs(e[keep] - t[keep]))) for t, e in both) < 1e-3


def test_a_repeated_observation_is_no_new_reading_the_estimate_moves_on():
    env = _env("noise=1")
    pol = KalmanFiltered.for_faults(_Cycle(), env, parse_faults("noise=1"))
    obs = env.reset(seed=0, options={"scenario": "case_c"})[0]["ego"]
    first = pol.filtered(obs)
    pol.after_step({"ego": 0}, {"ego": obs}, {}, {})  # the next step delivers the same observation (a dropped one)
    again = pol.filtered(obs)
    v = first[O.OTHER_SPEED]
    assert again[O.OTHER_TO_CONFLICT] == pytest.approx(first[O.OTHER_TO_CONFLICT] - v * 0.1, abs=1e-4)
    assert again[O.OTHER_SPEED] == pytest.approx(v, abs=1e-4)


def test_the_filter_draws_nothing_the_same_episode_gives_the_same_estimates():
    runs = []
    for _ in range(2):
        env = _env("noise=1")
        spy = _Spy(_Cycle(), env)
        run_episode(env, {"ego": KalmanFiltered.for_faults(spy, env, parse_faults("noise=1"))}, seed=5,
                    scenario="case_b")
        runs.append(np.array([e for _, e in spy.seen]))
    assert np.array_equal(runs[0], runs[1])


def test_the_measurement_noise_comes_from_the_faults_unless_set():
    f = parse_faults("noise_pos=0.7,noise_speed=0.3")
    assert EstimatorConfig().with_faults(f).pos_std_m == 0.7
    assert EstimatorConfig().with_faults(f).speed_std_mps == 0.3
    assert EstimatorConfig(pos_std_m=2.0).with_faults(f).pos_std_m == 2.0


@pytest.mark.parametrize("fields, name", [
    ({"accel_noise_mps2": -1.0}, "EstimatorConfig.accel_noise_mps2"),
    ({"pos_std_m": float("nan")}, "EstimatorConfig.pos_std_m"),
    ({"speed_std_mps": 80.0}, "EstimatorConfig.speed_std_mps"),
    ({"motion": "constant_acceleration"}, "EstimatorConfig.motion"),
    ({"filter_ego": "yes"}, "EstimatorConfig.filter_ego"),
    ({"accel_noise": 1.0}, "'accel_noise'"),
])
def test_a_bad_config_is_rejected_naming_the_field(fields, name):
    with pytest.raises(ConfigError, match=name):
        EstimatorConfig.from_dict(fields)


def test_a_filter_without_its_noise_levels_is_rejected():
    with pytest.raises(ConfigError, match="EstimatorConfig.pos_std_m is unset"):
        KalmanFiltered(_Cycle(), _env("none"), EstimatorConfig())
