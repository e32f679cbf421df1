"""DQN baseline: smoke runs (plain and double DQN), and learning on a small fixed set."""

import pytest


@pytest.mark.parametrize("double", [False, True])
def test_smoke(smoke, double):
    smoke("dqn", {"base": {"frames": 400, "frames_per_batch": 100}, "double_dqn": double,
                        "init_random_frames": 100, "batch_size": 32, "updates_per_batch": 2})


def test_learns(learns):
    learns("dqn", {"base": {"frames": 3000}, "init_random_frames": 500, "eps_decay_frames": 1500,
                         "updates_per_batch": 15})


def test_smoke_batched(smoke):
    smoke("dqn", {"base": {"frames": 400, "frames_per_batch": 100, "backend": "batched", "num_envs": 4},
                  "init_random_frames": 100, "batch_size": 32, "updates_per_batch": 2})


def test_learns_batched(learns):
    learns("dqn", {"base": {"frames": 3000, "backend": "batched", "num_envs": 8}, "init_random_frames": 500,
                   "eps_decay_frames": 1500, "updates_per_batch": 15})
