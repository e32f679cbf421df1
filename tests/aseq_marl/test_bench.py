"""The benchmark suite (aseq_marl.bench, ``aseq bench``; issues #2, #8, #12).

Timings are never asserted (noisy shared machines); what is asserted is what the
figures must satisfy whatever the machine: their presence, their arithmetic,
seeded counts, the median reduction and the registry/CLI behaviour."""

from __future__ import annotations

import json
import math

import pytest

from aseq_marl import bench
from aseq_marl.bench import bench_env, median_figures, run_benchmark


def test_bench_env_reports_its_measurement():
    r = bench_env(steps=3000, seed=1)
    assert set(r) == {"steps", "seconds", "steps_per_s", "episodes", "cpu_seconds", "sim_s_per_cpu_s"}
    assert r["steps"] == 3000 and r["seconds"] > 0
    assert r["steps_per_s"] == pytest.approx(r["steps"] / r["seconds"])
    assert r["sim_s_per_cpu_s"] == pytest.approx(3000 * 0.1 / r["cpu_seconds"], rel=1e-6)
    # random play ends an episode every few dozen steps (collision, clearing or time-out)
    assert 3000 / 120 <= r["episodes"] <= 3000
    assert bench_env(steps=3000, seed=1)["episodes"] == r["episodes"]  # seeded


def test_bench_rejects_bad_steps():
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        bench_env(steps=0)
    with pytest.raises(ValueError, match="steps must be a positive integer"):
        bench.bench_recording(steps=0)
    with pytest.raises(ValueError, match="n_games"):
        bench.bench_game(n_games=True)


def test_median_figures():
    runs = [{"a": 1.0, "b": 3, "s": "x", "nan": math.nan}, {"a": 5.0, "b": 1, "s": "y", "nan": 2.0},
            {"a": 2.0, "b": 2, "s": "z", "nan": math.nan}]
    m = median_figures(runs)
    assert m["a"] == 2.0 and m["b"] == 2 and isinstance(m["b"], int)
    assert m["s"] == "x" and m["nan"] == 2.0  # non-finite values left out of the median
    assert math.isnan(median_figures([{"x": math.nan}])["x"])
    with pytest.raises(ValueError):
        median_figures([])


def test_run_benchmark_warms_up_takes_the_median_and_measures_memory(monkeypatch):
    calls = []

    def fake(size=10):
        calls.append(size)
        _ = [0.0] * (size * 1000)  # something for tracemalloc to see
        return {"value": float(len(calls)), "size": size}

    monkeypatch.setitem(bench.BENCHMARKS, "fake", fake)
    out = run_benchmark("fake", repeats=3, warmup=2, size=20)
    # 2 warm-ups, the second one traced for memory, + 3 timed runs; the timed runs return 3, 4, 5
    assert calls == [20] * 5
    assert out["value"] == 4.0 and out["size"] == 20 and out["repeats"] == 3
    assert out["peak_memory_mib"] > 20 * 1000 * 8 / 2**20 * 0.9
    calls.clear()
    out = run_benchmark("fake", repeats=2, warmup=0)  # no warm-up: the memory run is still untimed
    assert calls == [10] * 3 and out["value"] == 2.5 and out["peak_memory_mib"] > 0
    with pytest.raises(ValueError, match="unknown benchmark"):
        run_benchmark("no_such")
    with pytest.raises(ValueError, match="repeats"):
        run_benchmark("fake", repeats=0)


def test_register_is_the_hook_for_other_benchmarks(monkeypatch):
    monkeypatch.setattr(bench, "BENCHMARKS", dict(bench.BENCHMARKS))
    monkeypatch.setattr(bench, "QUICK", dict(bench.QUICK))
    bench.register("batched_env", lambda steps=5: {"steps_per_s": float(steps)}, quick={"steps": 2})
    assert bench.run_benchmark("batched_env", repeats=1, quick=True)["steps_per_s"] == 2.0
    with pytest.raises(ValueError, match="already registered"):
        bench.register("env", bench_env)


def test_registry_names_every_figure_of_the_issue():
    assert {"env", "train", "reward", "game", "tom", "decision", "oracle", "recording",
            "highway_env"} <= set(bench.BENCHMARKS)
    assert set(bench.QUICK) <= set(bench.BENCHMARKS)


def test_bench_game_small():
    res = bench.bench_game(n_games=60, n=6, seed=1)
    assert set(res) >= {"us_per_game_pure", "us_per_game_mixed", "frac_no_pure", "worst_regret"}
    assert 0.0 <= res["frac_no_pure"] <= 1.0
    assert res["worst_regret"] <= 1e-7 and res["n_approximate"] == 0


def test_bench_oracle_small():
    r = bench.bench_oracle(limit=2)
    assert r["scenarios"] == 2 and r["ms_per_scenario"] > 0 and r["ms_max"] >= r["ms_per_scenario"]
    assert r["expanded_per_scenario"] > 0 and 0 <= r["crossed"] <= 2


def test_bench_recording_small():
    """Every figure is reported. The marginal cost is a difference of two timings and
    may even come out negative under load; only sizes, which are deterministic, must
    be positive."""
    out = bench.bench_recording(steps=40)
    assert out["steps"] >= 40
    for key in ("logging_us_per_step", "episode_us_per_step", "logging_fraction", "logging_cpu_fraction",
                "embedded_logging_us_per_step", "embedded_logging_fraction", "embedded_logging_cpu_fraction",
                "logging_marginal_us_per_step", "per_call_us_per_step"):
        assert math.isfinite(out[key]), key
    assert out["logging_fraction"] == pytest.approx(out["logging_us_per_step"] / out["episode_us_per_step"])
    assert out["embedded_logging_fraction"] == pytest.approx(out["embedded_logging_us_per_step"]
                                                             / out["episode_us_per_step"])
    assert out["bytes_per_100_steps"] > 0 and out["fixed_bytes_per_file"] > 0
    assert out["logging_cpu_fraction"] > 0
    # the file's chunks: the data's (one per entity; the blueprint lies beside it), and an embedded blueprint's
    assert 15 <= out["chunks_per_file"] <= 25 and out["blueprint_chunks_per_file"] >= 30


def test_highway_env_absent_is_reported_not_raised(monkeypatch):
    monkeypatch.setattr(bench, "highway_env_version", lambda: None)
    r = bench.bench_highway_env()
    assert r["installed"] is False and r["ratio"] is None and "pip install" in r["note"]
    assert run_benchmark("highway_env", repeats=2)["ratio"] is None


def test_highway_env_side_by_side():
    pytest.importorskip("highway_env")
    theirs = bench.bench_highway_steps(steps=30, seed=0)
    assert theirs["vehicles"] == 2  # the ego and the challenger, no traffic
    assert theirs["sim_s_per_step"] == pytest.approx(1 / bench.HIGHWAY_POLICY_HZ)
    r = bench.bench_highway_env(steps=30, our_steps=1000)
    assert r["installed"] is True and r["ratio"] > 0
    assert r["ratio"] == pytest.approx(r["ours_sim_s_per_cpu_s"] / r["highway_sim_s_per_cpu_s"])


def test_format_table_lists_every_figure():
    text = bench.format_table({"machine": bench.machine(), "env": {"steps_per_s": 12345.6, "episodes": 3}})
    assert "cpu_count" in text and "steps_per_s" in text and "12,346" in text and "episodes" in text


def test_cli_bench_one_as_json(capsys):
    from aseq_marl.cli import main
    assert main(["bench", "game", "--json", "--quick", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"machine", "game"} and out["machine"]["cpu_count"] >= 1
    assert out["game"]["repeats"] == 1 and out["game"]["n_games"] == bench.QUICK["game"]["n_games"]


def test_cli_bench_table_and_bad_name(capsys):
    from aseq_marl.cli import main
    assert main(["bench", "env", "--quick", "--repeats", "1"]) == 0
    assert "steps_per_s" in capsys.readouterr().out
    assert main(["bench", "no_such"]) == 2
    assert "unknown benchmark 'no_such'" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_bench_all_quick(capsys):
    from aseq_marl.cli import main
    assert main(["bench", "--json", "--quick", "--repeats", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(bench.BENCHMARKS) <= set(out) and "ratio" in out["highway_env"]


def test_env_and_reward_benchmarks_report_figures():
    env = bench.bench_env_batched(batch_sizes=(4,), seconds=0.05)
    assert env["kernel_B4_episode_steps_per_s"] > 0 and env["env_steps_per_s (PettingZoo, one episode)"] > 0
    rw = bench.bench_reward_batched(n=48, batch_sizes=(16,))
    assert rw["batch_B16_us_per_step"] > 0 and rw["scalar_us_per_step"] > 0
    assert 0.0 <= rw["games_without_pure_equilibrium"] <= 1.0


def test_oracle_methods_agree_and_report_figures():
    r = bench.bench_oracle_methods(n=2, beam=200, suite_repeats=1, malicious_n=3, malicious_beam_sample=1)
    assert r["scenarios"] == 7
    assert r["all_same_plan"] == 7 and r["all_same_crossing"] == 7 and r["all_suite_same_plan"] == 7
    assert r["all_dp_s_per_scenario"] > 0 and r["all_beam_s_per_scenario"] > 0 and r["all_suite_s_per_scenario"] > 0
    assert r["big_malicious_scenarios"] == 3 and r["big_malicious_beam_sampled"] == 1
    assert r["big_malicious_suite_same_plan"] == 3 and r["big_malicious_sample_same_plan"] == 1


def test_bench_recording_aseq_small():
    """The ASEQ episodes' recording benchmark reports both sides of the ratio, over the
    steps it actually played (every episode at least one step)."""
    out = bench.bench_recording_aseq(episodes=2, train_episodes=3)
    assert out["episodes"] == 2 and out["steps"] >= 2
    for key in ("episode_us_per_step", "logging_us_per_step", "logging_fraction", "logging_cpu_fraction"):
        assert math.isfinite(out[key]) and out[key] > 0, key
    assert out["logging_fraction"] == pytest.approx(out["logging_us_per_step"] / out["episode_us_per_step"])
