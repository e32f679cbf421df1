"""PPO baseline: smoke run of the real training code, and learning on a small fixed set."""



def test_smoke(smoke):
    s = smoke("ppo", {"base": {"frames": 400, "frames_per_batch": 200}, "minibatch": 100})
    assert s["episodes"] >= 1


def test_learns(learns):
    learns("ppo", {"base": {"frames": 4000, "frames_per_batch": 500, "lr": 1e-3}})


def test_smoke_batched(smoke):
    smoke("ppo", {"base": {"frames": 400, "frames_per_batch": 200, "backend": "batched", "num_envs": 4},
                  "minibatch": 50})


def test_learns_batched(learns):
    learns("ppo", {"base": {"frames": 4000, "frames_per_batch": 500, "lr": 1e-3, "backend": "batched", "num_envs": 8}})
