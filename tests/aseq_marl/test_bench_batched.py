"""The batched benchmarks run and report their figures (values are printed, never asserted)."""

from aseq_marl.bench_batched import bench_env_batched, bench_reward_batched


def test_env_and_reward_benchmarks_report_figures():
    env = bench_env_batched(batch_sizes=(4,), seconds=0.05)
    assert env["kernel_B4_episode_steps_per_s"] > 0 and env["env_steps_per_s (PettingZoo, one episode)"] > 0
    rw = bench_reward_batched(n=48, batch_sizes=(16,))
    assert rw["batch_B16_us_per_step"] > 0 and rw["scalar_us_per_step"] > 0
    assert 0.0 <= rw["games_without_pure_equilibrium"] <= 1.0
