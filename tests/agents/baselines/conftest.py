"""Shared fixtures of the baseline tests: a small fixed scenario set and the learning check."""

from __future__ import annotations

import json
import warnings

import pytest


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=UserWarning)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        yield


@pytest.fixture(scope="session")
def small_suite():
    """Four seeded scenarios, lawful and malicious targets: small enough to learn in seconds."""
    from envs.scenarios import random_suite
    return random_suite(4, seed=11, behaviors={"lawful": 1.0, "malicious": 1.0}, prefix="t")


PAPER_GRID = {"world": {"ego": {"actions": {"step": 1.0}}}}
"""the paper's 10-action ego grid (the default is 19 actions on 0.5 m/s^2): the learning checks'
budgets of a few thousand frames are sized for it; the default world is trained in the smoke tests"""


def check_learns(algo: str, config: dict, scenarios, tmp_path, margin: float = 1.0) -> dict:
    """Train ``algo`` with ``config`` on ``scenarios`` in the paper's action grid (:data:`PAPER_GRID`,
    unless ``config`` sets the env); its greedy return there must beat an untrained network's
    (same architecture, seeded) by ``margin``."""
    import torch

    from agents.baselines import common
    mod = common.algo_module(algo)
    config = json.loads(json.dumps(config))
    config.setdefault("base", {}).setdefault("env", PAPER_GRID)
    cfg = mod.Config.from_dict(config)
    torch.manual_seed(0)
    initial = common.GreedyPolicy(common.make_net(cfg.base, common.ego_space(cfg.base), common.n_actions(cfg.base)))
    before = common.greedy_return(initial, scenarios, cfg.base)
    summary = mod.train(cfg, out_dir=tmp_path, progress=False, scenarios=scenarios)
    from envs.intersection import IntersectionEnv
    after = common.greedy_return(common.load_policy(tmp_path, IntersectionEnv(scenarios=scenarios, config=cfg.base.env)),
                                 scenarios, cfg.base)
    assert after["return"] > before["return"] + margin, (before, after, summary)
    return {"before": before, "after": after, "summary": summary}


def check_smoke(algo: str, config: dict, scenarios, tmp_path) -> dict:
    """The real training code on a tiny budget writes a run that plays as a policy."""
    import json

    import numpy as np

    from agents.baselines import common
    from envs.intersection import IntersectionEnv
    mod = common.algo_module(algo)
    cfg = mod.Config.from_dict(config)
    summary = mod.train(cfg, out_dir=tmp_path, progress=False, scenarios=scenarios)
    assert summary["frames"] >= cfg.base.frames and summary["algo"] == algo
    for name in (common.MARKER, common.WEIGHTS, "train_summary.json"):
        assert (tmp_path / name).is_file()
    meta = json.loads((tmp_path / common.MARKER).read_text())
    assert mod.Config.from_dict(meta["config"]) == cfg  # the resolved config round-trips
    assert list((tmp_path / "log" / algo / "scalars").glob("*.csv")), "the CSV logger wrote nothing"
    env = IntersectionEnv(scenarios=scenarios)
    pol = common.load_policy(tmp_path, env)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    a = pol.act(obs["ego"])
    assert isinstance(a, int) and 0 <= a < len(env.accelerations("ego"))
    # greedy: the argmax of the network's scores, the same every call
    assert a == pol.act(obs["ego"]) == int(np.argmax(pol.net(__import__("torch").as_tensor(obs["ego"])).detach().numpy()))
    return summary


@pytest.fixture
def learns(small_suite, tmp_path):
    """``learns(algo, config)``: :func:`check_learns` on the small suite."""
    return lambda algo, config, margin=1.0: check_learns(algo, config, small_suite, tmp_path, margin)


@pytest.fixture
def smoke(small_suite, tmp_path):
    """``smoke(algo, config)``: :func:`check_smoke` on the small suite."""
    return lambda algo, config: check_smoke(algo, config, small_suite, tmp_path)
