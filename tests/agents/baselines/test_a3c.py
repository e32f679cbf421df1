"""A3C baseline: asynchronous workers on a shared model — smoke, shared optimiser, learning."""



def test_smoke_two_workers(smoke):
    s = smoke("a3c", {"base": {"frames": 300}, "workers": 2, "rollout_frames": 50})
    assert s["frames"] < 300 + 2 * 50 + 1  # the shared counter stops both workers at the budget


def test_shared_adam_state_is_in_shared_memory():
    import torch

    from agents.baselines.a3c import _shared_adam
    p = torch.nn.Parameter(torch.ones(3))
    p.share_memory_()
    opt = _shared_adam([p], lr=0.1)
    assert all(t.is_shared() for t in opt.state[p].values())
    p.grad = torch.ones(3)
    opt.step()
    assert opt.state[p]["step"].item() == 1 and torch.all(p < 1)


def test_learns(learns):
    """One asynchronous worker: with two, the interleaving of Hogwild updates depends on the
    machine's load, and so does the learned policy (a loaded CI machine once missed the margin);
    one worker keeps the learning check deterministic. The two-worker path is the smoke test's."""
    # on the paper's instant actuator: 4,000 frames are too few to learn the jerk-limited ramp
    learns("a3c", {"base": {"frames": 4000, "lr": 1e-3, "env": {"world": {"ego": {"jerk_limit_mps3": None}}}}, "workers": 1})


def test_smoke_batched_workers(smoke):
    """Each worker owns a batched env; its rollout of rollout_frames frames spans its sub-envs."""
    s = smoke("a3c", {"base": {"frames": 300, "backend": "batched", "num_envs": 4}, "workers": 2, "rollout_frames": 48})
    assert s["frames"] < 300 + 2 * 48 + 1


def test_learns_batched(learns):
    learns("a3c", {"base": {"frames": 4000, "lr": 1e-3, "backend": "batched", "num_envs": 8}, "workers": 1})
