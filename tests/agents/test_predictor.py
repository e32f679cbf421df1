"""agents.predictor: the delay-compensating ego wrapper.

Against a target that holds its speed (a malicious one) the prediction is exact: the
observation handed to the policy equals the env's true observation at the step its command
takes effect. A last-moment braking rule that stops short of a line without faults overshoots
it under latency or delay, and stops where it did without faults once compensated.
"""

import numpy as np
import pytest

from agents.predictor import DelayCompensated
from aseq_marl.episode import run_episode
from envs import observation as O
from envs.faults import apply_faults, parse_faults
from envs.intersection import IntersectionEnv
from envs.scenarios import load_scenarios


def _env(faults: str):
    return apply_faults(IntersectionEnv(scenarios=load_scenarios("paper")), parse_faults(faults))


class _Cycle:
    """An ego that cycles through a fixed list of actions (accelerating and braking)."""

    def __init__(self, on_step=None):
        self.t, self.on_step = 0, on_step

    def reset(self, seed=None):
        self.t = 0

    def act(self, obs):
        self.t += 1
        return [0, 5, 9, 12, 18, 3, 14, 10, 10, 10][self.t % 10]

    def after_step(self, actions, obs, rewards, infos):
        if self.on_step is not None:
            self.on_step()


@pytest.mark.parametrize("faults,k,d", [("latency=3", 3, 0), ("delay=2", 0, 2), ("latency=2,delay=3", 2, 3)])
def test_prediction_equals_the_true_observation_when_the_command_takes_effect(faults, k, d):
    env = _env(faults)
    base = env.unwrapped
    truth, predicted = {}, {}

    def record_truth():
        if "ego" in base.agents:
            truth[pol._steps] = base._observe("ego")

    pol = DelayCompensated(_Cycle(record_truth), env, k, d)
    predict = pol.predict

    def spy(obs):
        out = predict(obs)
        predicted[pol._steps + d] = out
        return out

    pol.predict = spy
    run_episode(env, {"ego": pol}, seed=0, scenario="case_c")
    both = [j for j in predicted if j in truth and truth[j][O.OTHER_PRESENT] == 1 and predicted[j][O.OTHER_PRESENT] == 1]
    assert len(both) > 30
    # every entry but the times to the conflict point, whose sign flips at the point itself (-1: past)
    keep = [i for i in range(O.SIZE) if i not in (O.OWN_TIME_TO_CONFLICT, O.OTHER_TIME_TO_CONFLICT)]
    err = max(float(np.max(np.abs(predicted[j][keep] - truth[j][keep]))) for j in both)
    assert err < 1e-3


def test_without_latency_or_delay_the_wrapper_changes_nothing():
    env = _env("noise=0.5")
    pol = DelayCompensated(_Cycle(), env, 0, 0)
    obs = env.reset(seed=0, options={"scenario": "case_c"})[0]["ego"]
    assert pol.predict(obs) is obs
    a = run_episode(_env("none"), {"ego": _Cycle()}, seed=0, scenario="case_c")
    b = run_episode(_env("none"), {"ego": DelayCompensated(_Cycle(), _env("none"), 0, 0)}, seed=0, scenario="case_c")
    assert np.array_equal(a.actions["ego"], b.actions["ego"]) and a.cleared_time_s == b.cleared_time_s


class _BrakeAtLine:
    """Hold the initial speed until the ego is ``line_m`` from the conflict point, then brake in full."""

    def __init__(self, accelerations, line_m: float = 22.0):
        self.line = line_m
        self.hold = int(np.argmin(np.abs(np.asarray(accelerations))))

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return 0 if obs[O.OWN_TO_CONFLICT] <= self.line else self.hold


def _stop_distance(faults: str, compensate: bool) -> float:
    env = _env(faults)
    f = parse_faults(faults)
    pol = _BrakeAtLine(env.unwrapped.accelerations("ego"))
    if compensate:
        pol = DelayCompensated(pol, env, f.latency_steps, f.action_delay_steps)
    run_episode(env, {"ego": pol}, seed=0, scenario="case_c")
    base = env.unwrapped
    return float(base.world.s_conflict["ego"] - base.vehicles["ego"].s)


def test_a_late_brake_overshoots_and_the_compensated_one_stops_where_the_fault_free_one_did():
    clean = _stop_distance("none", False)
    assert clean > 0  # it stops short of the conflict point
    for faults in ("latency=3", "delay=3", "latency=1,delay=2"):
        late = _stop_distance(faults, False)
        assert late < clean - 2.0, faults  # three steps at ~10 m/s: ~3 m further
        assert _stop_distance(faults, True) == pytest.approx(clean, abs=0.05), faults


def test_bad_step_counts_are_rejected():
    with pytest.raises(ValueError, match="latency_steps must be an integer >= 0"):
        DelayCompensated(_Cycle(), _env("none"), -1, 0)
    with pytest.raises(ValueError, match="action_delay_steps must be an integer >= 0"):
        DelayCompensated(_Cycle(), _env("none"), 0, True)
