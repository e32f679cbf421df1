"""The behaviour registry (agents.registry) and the payoff registry (aseq_marl.model.payoffs)."""

from __future__ import annotations

import pytest

from agents import registry
from agents.registry import check_scenarios, make_target_policy, register_behavior
from agents.scripted import ConstantSpeed, ScriptedPolicy
from aseq_marl.episode import run_episode
from aseq_marl.model import payoffs
from aseq_marl.model.config import ConfigError, EnvConfig
from envs import intersection_v0
from envs.scenarios import ScenarioError, load_scenarios

ONE = '''
[[scenario]]
name = "bad"
ego = {{ distance_to_conflict_m = 40.0, speed_mps = 10.0 }}
target = {{ distance_to_conflict_m = 52.8, speed_mps = 13.2, {target} }}
'''


def suite(tmp_path, target):
    p = tmp_path / "suite.toml"
    p.write_text(ONE.format(target=target))
    return load_scenarios(p)


def test_scripted_behaviours_are_registered():
    assert set(registry.behaviors()) >= {"lawful", "malicious", "aggressive", "deceptive"}


def test_unknown_behaviour_is_rejected_naming_scenario_and_field(tmp_path):
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'target.behavior' is 'kamikaze', which is not a "
                                            r"known behaviour \(known: lawful, malicious, aggressive, deceptive"):
        check_scenarios(suite(tmp_path, 'behavior = "kamikaze"'))


def test_bad_behaviour_params_are_rejected(tmp_path):
    with pytest.raises(ScenarioError, match=r"scenario 'bad': field 'target.params' is invalid for behaviour "
                                            r"'malicious': overspeed must be >= 0"):
        check_scenarios(suite(tmp_path, 'behavior = "malicious", params = { overspeed = -0.5 }'))
    with pytest.raises(ScenarioError, match=r"field 'target.params' is invalid .*speeed"):
        check_scenarios(suite(tmp_path, "params = { speeed = 1 }"))


class Stopper(ScriptedPolicy):
    """Brakes to a standstill and stays there."""

    name = "stopper_test"

    def __init__(self, accelerations, brake_mps2: float = -6.0):
        super().__init__(accelerations)
        self.brake = brake_mps2

    def act(self, obs):
        return self.nearest(self.brake)


def test_a_new_behaviour_is_named_in_a_scenario_file_and_played(tmp_path):
    register_behavior("stopper_test", Stopper)
    try:
        sc = suite(tmp_path, 'behavior = "stopper_test", params = { brake_mps2 = -6.0 }')
        check_scenarios(sc)
        env = intersection_v0.parallel_env(scenarios=sc)
        log = run_episode(env, {"ego": ConstantSpeed(env.accelerations("ego"))}, seed=0)
        # the target stops short of the conflict point, so the ego holding its speed crosses unharmed;
        # the scripted malicious target of the same scenario would have hit it
        assert not log.collided and log.cleared_time_s["ego"] is not None
        assert log.vehicles["target"]["speed"].min() == 0.0
        with pytest.raises(ValueError, match="already registered"):
            register_behavior("stopper_test", ConstantSpeed)
    finally:
        registry._BEHAVIORS.pop("stopper_test", None)
    with pytest.raises(ValueError, match="unknown target behaviour 'stopper_test'"):
        make_target_policy("stopper_test", (-1.0, 0.0, 1.0))


def test_a_new_payoff_is_named_in_the_env_config():
    class Idle:
        name = "idle"

        def __init__(self, cfg, agent):
            self.inner = payoffs.make_payoff("standard", cfg, agent)

        def evaluate(self, own, other, ops=payoffs.SCALAR, ttc=None):
            parts = self.inner.evaluate(own, other, ops, ttc)
            return parts._replace(U=parts.U * 0.0)

    with pytest.raises(ConfigError, match=r"EnvConfig.ego_payoff must be a registered payoff model"):
        EnvConfig(ego_payoff="idle")
    payoffs.register_payoff("idle", Idle)
    try:
        env = intersection_v0.parallel_env(config=EnvConfig(ego_payoff="idle"))
        env.reset(seed=0)
        _, rewards, _, _, infos = env.step({"ego": 6, "target": 6})
        assert rewards["ego"] == 0.0 and infos["ego"]["U"] == 0.0
        assert rewards["target"] != 0.0
    finally:
        payoffs._PAYOFFS.pop("idle", None)
