"""The benchmarks of the world core with any number of vehicles (``core_scaling``,
``traffic_batched``, ``traffic_highway`` of :mod:`aseq_marl.bench`) at tiny budgets: their
figures are present, positive and finite, and the vehicle counts are the ones asked for.
Timings are never asserted."""

from __future__ import annotations

import math

import pytest

from aseq_marl import bench


def _positive(figures, *keys):
    for key in keys:
        v = figures[key]
        assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (key, v)


def test_registered_with_quick_settings_and_repeats():
    for name in ("core_scaling", "traffic_batched", "traffic_highway"):
        assert name in bench.BENCHMARKS and name in bench.QUICK and name in bench.REPEATS


def test_core_scaling_reports_every_vehicle_count():
    r = bench.bench_core_scaling(vehicles=(2, 4), batch_size=8, steps=3, scenarios=4)
    assert r["batch_size"] == 8 and r["steps"] == 3 and r["vehicle_counts"] == "2,4"
    for n in (2, 4):
        assert r[f"N{n}_vehicles"] == n
        _positive(r, *(f"N{n}_{k}" for k in ("us_per_vehicle_step", "us_per_live_vehicle_step", "ms_per_step",
                                             "live_vehicles_per_step", "ratio_to_N2", "live_ratio_to_N2")))
        assert r[f"N{n}_live_vehicles_per_step"] <= n
        # per live vehicle costs at least as much as per slot (some slots may be empty)
        assert r[f"N{n}_us_per_live_vehicle_step"] >= r[f"N{n}_us_per_vehicle_step"] * (1 - 1e-9)
    assert r["N2_ratio_to_N2"] == 1.0
    assert r["N4_ratio_to_N2"] == pytest.approx(r["N4_us_per_vehicle_step"] / r["N2_us_per_vehicle_step"])
    with pytest.raises(ValueError, match="steps"):
        bench.bench_core_scaling(steps=0)


def test_traffic_batched_counts_vehicle_steps():
    r = bench.bench_traffic_batched(vehicles=4, batch_size=6, steps=4, scenarios=3)
    assert (r["vehicles"], r["agents"], r["batch_size"], r["steps"]) == (4, 2, 6, 4)
    _positive(r, "cpu_seconds", "ms_per_step", "us_per_vehicle_step", "vehicle_steps_per_s",
              "live_vehicle_steps_per_s", "episode_steps_per_s")
    assert r["vehicle_steps_per_s"] == pytest.approx(4 * 6 * 4 / r["cpu_seconds"])
    assert r["us_per_vehicle_step"] == pytest.approx(1e6 / r["vehicle_steps_per_s"])
    assert r["live_vehicle_steps_per_s"] <= r["vehicle_steps_per_s"] * (1 + 1e-9)


def test_traffic_env_steps_the_pettingzoo_env():
    r = bench.bench_traffic_env(steps=60, vehicles=4, scenarios=3)
    assert r["steps"] == 60 and r["vehicles"] == 4 and 0 < r["vehicles_mean"] <= 4
    assert r["episodes"] >= 1
    assert r["sim_s_per_cpu_s"] == pytest.approx(60 * 0.1 / r["cpu_seconds"], rel=1e-6)


def test_traffic_highway_without_highway_env(monkeypatch):
    monkeypatch.setattr(bench, "highway_env_version", lambda: None)
    r = bench.bench_traffic_highway(steps=5, our_steps=20, vehicles=4)
    assert r["installed"] is False and r["ratio"] is None and "pip install" in r["note"]
    assert r["ours_vehicles"] == 4 and r["ours_sim_s_per_cpu_s"] > 0


def test_traffic_highway_side_by_side():
    pytest.importorskip("highway_env")
    r = bench.bench_traffic_highway(steps=10, our_steps=100)
    assert r["installed"] is True and r["ours_vehicles"] == 8
    _positive(r, "ratio", "ours_sim_s_per_cpu_s", "highway_sim_s_per_cpu_s", "highway_vehicles",
              "highway_vehicles_mean", "ours_vehicles_mean")
    assert r["highway_vehicles"] > 2  # its default traffic, not the two-vehicle comparison's
    assert r["ratio"] == pytest.approx(r["ours_sim_s_per_cpu_s"] / r["highway_sim_s_per_cpu_s"])
    assert r["policy_hz"] == bench.HIGHWAY_POLICY_HZ == 10


def test_traffic_benchmarks_run_quick_through_the_runner():
    out = bench.run_benchmark("traffic_batched", repeats=1, quick=True)
    assert out["repeats"] == 1 and out["steps"] == bench.QUICK["traffic_batched"]["steps"]
    assert out["vehicles"] == 8 and out["batch_size"] == bench.TRAFFIC_BATCH and out["vehicle_steps_per_s"] > 0


def test_the_documented_tables_come_from_the_json():
    from aseq_marl.bench import traffic_tables
    result = {"core_scaling": {"vehicle_counts": "2,8", **{f"N{n}_{k}": v for n in (2, 8) for k, v in (
        ("us_per_vehicle_step", 4.0 / (n // 2)), ("ratio_to_N2", 1.0 / (n // 2)), ("us_per_live_vehicle_step", 5.0),
        ("live_ratio_to_N2", 1.0), ("ms_per_step", 2.0), ("live_vehicles_per_step", n - 0.5))}},
              "traffic_batched": {"batch_size": 256, "vehicles": 8, "vehicle_steps_per_s": 1.5e6,
                                  "live_vehicle_steps_per_s": 1e6, "ms_per_step": 1.2},
              "traffic_highway": {"installed": True, "version": "1.0", "ratio": 120.0, "ours_vehicles": 8,
                                  "ours_vehicles_mean": 5.0, "ours_sim_s_per_cpu_s": 600.0, "highway_vehicles": 7,
                                  "highway_vehicles_mean": 12.0, "highway_sim_s_per_cpu_s": 5.0}}
    text = traffic_tables(result)
    assert "| 8 | 1.00 | 0.25 |" in text and "1,500,000" in text and "120.0×" in text
