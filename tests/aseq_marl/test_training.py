"""Training runs (aseq_marl.training): the validation suite is bounded and seeded apart from training."""

from __future__ import annotations

import pytest

from agents.aseq_agent import AgentConfig, Learner
from aseq_marl.training import VALIDATION_SEED_OFFSET, Validator, make_learner, train, validation_suite
from envs.intersection import IntersectionEnv
from envs.scenarios import dump_scenarios, random_suite


@pytest.fixture(scope="module")
def big_file(tmp_path_factory):
    """A training file of 300 scenarios (the hostile user's had 100,000: the same code path)."""
    path = tmp_path_factory.mktemp("suite") / "big.toml"
    path.write_text(dump_scenarios(random_suite(300, 11, behaviors={"malicious": 0.7, "lawful": 0.3})))
    return path


def _cfg(path, episodes: int = 3, validation: int = 5, **ql):
    cfg = AgentConfig(ablation="B")
    cfg = cfg.replace(suite=cfg.suite.replace(file=str(path)))
    return cfg.replace(qlearning=cfg.qlearning.replace(episodes=episodes, validate_every=1,
                                                       validation_scenarios=validation, batch_size=1, **ql))


def test_a_training_file_validates_on_a_seeded_sample_of_its_size(big_file):
    cfg = _cfg(big_file)
    names = [sc.name for sc in validation_suite(cfg)]
    file_names = [sc.name for sc in cfg.suite.scenarios()]
    assert len(names) == 5 and len(set(names)) == 5
    assert names == [n for n in file_names if n in set(names)]  # a subset, in file order
    assert names == [sc.name for sc in validation_suite(cfg)]  # fixed by the config
    reseeded = cfg.replace(suite=cfg.suite.replace(seed=cfg.suite.seed + 1))
    assert [sc.name for sc in validation_suite(reseeded)] != names  # drawn with suite.seed + offset
    assert VALIDATION_SEED_OFFSET == 7919


def test_a_file_smaller_than_the_sample_validates_on_all_of_it(big_file):
    cfg = _cfg(big_file, validation=1000)
    assert [sc.name for sc in validation_suite(cfg)] == [sc.name for sc in cfg.suite.scenarios()]


def test_the_sample_does_not_depend_on_the_training_seed_nor_move_its_draws(big_file):
    cfg = _cfg(big_file)
    env = IntersectionEnv(scenarios=cfg.suite.scenarios(), config=cfg.env)
    env.reset(seed=4)
    state = env.np_random.bit_generator.state
    for seed in (0, 4):
        assert Validator(cfg, make_learner(cfg, env, seed)).names == [sc.name for sc in validation_suite(cfg)]
    assert env.np_random.bit_generator.state == state  # the training draws are untouched


def test_training_on_a_large_file_plays_the_sample_size_per_validation(big_file, monkeypatch):
    """Counted in episodes, not time: 3 episodes validated after each plays 3 x 5 greedy episodes,
    not 3 x 300 (the whole file, which took 6.5 minutes on 100,000 scenarios)."""
    played = {"greedy": 0, "learning": 0}
    episode = Learner.episode

    def counting(self, epsilon, learn=True, *args, **kwargs):
        played["learning" if learn else "greedy"] += 1
        return episode(self, epsilon, learn, *args, **kwargs)
    monkeypatch.setattr(Learner, "episode", counting)
    res = train(_cfg(big_file), seed=0, progress=False)
    assert played == {"learning": 3, "greedy": 3 * 5}
    assert len(res.validations) == 3
