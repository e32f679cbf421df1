"""Episode metrics and their aggregation (aseq_marl.metrics, SPEC §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.scripted import make_ego_policy
from aseq_marl.episode import EpisodeLog, run_episode
from aseq_marl.metrics import EpisodeMetrics, episode_metrics, mean_ci, summarize
from envs import intersection_v0


def make_log(ego_speed, ego_y, tgt_x, ego_alive, tgt_alive, *, dt=0.1, accel0=0.0, collided=False,
             cleared_ego=None) -> EpisodeLog:
    n = len(ego_speed)
    ego = {"x": np.full(n, 1.75), "y": np.asarray(ego_y, float), "heading": np.full(n, math.pi / 2),
           "s": np.zeros(n), "speed": np.asarray(ego_speed, float), "accel": np.full(n, accel0),
           "alive": np.asarray(ego_alive, float)}
    tgt = {"x": np.asarray(tgt_x, float), "y": np.full(n, 0.0), "heading": np.zeros(n), "s": np.zeros(n),
           "speed": np.full(n, 10.0), "accel": np.zeros(n), "alive": np.asarray(tgt_alive, float)}
    return EpisodeLog(scenario="hand", dt_s=dt, time_s=np.round(np.arange(n) * dt, 9),
                      vehicles={"ego": ego, "target": tgt},
                      actions={"ego": np.zeros(n - 1, int), "target": np.zeros(n - 1, int)},
                      collided=collided, collision_time_s=(n - 1) * dt if collided else None,
                      cleared_time_s={"ego": cleared_ego, "target": None}, truncated=False)


# five steps; the ego clears at the fifth (t = 0.5 s) and is gone after it
SPEEDS = [10.0, 10.0, 9.0, 8.0, 8.0, 9.0]
# the target on the x axis; the ego at y = 0 the whole time, so distance = |x - 1.75|
TGT_X = [21.75, 16.75, 11.75, 7.75, 9.75, 13.75]  # distances 20, 15, 10, 6, 8, 12


def test_metrics_of_a_hand_constructed_episode():
    log = make_log(SPEEDS, [0.0] * 6, TGT_X, [1, 1, 1, 1, 1, 0], [1] * 6, cleared_ego=0.5)
    m = episode_metrics(log)
    assert m.crossing_time_s == 0.5
    assert m.min_speed_mps == 8.0
    # realised acceleration: a_0 = 0 (the log's first accel), then Δv/dt = 0, -10, -10, 0, +10 m/s^2;
    # jerk = Δa/dt = 0, -100, 0, 100, 100 m/s^3; RMS = sqrt((0 + 1e4 + 0 + 1e4 + 1e4)/5) = sqrt(6000)
    assert m.comfort_index == pytest.approx(math.sqrt(6000.0))
    # mean |jerk| = (0 + 100 + 0 + 100 + 100) / 5; the largest step change of a is 10 m/s^2 (0 -> -10,
    # -10 -> 0, 0 -> +10), i.e. a peak jerk of 10 / 0.1 = 100 m/s^3
    assert m.mean_abs_jerk_mps3 == pytest.approx(60.0)
    assert m.peak_accel_change_mps2 == pytest.approx(10.0) and m.peak_jerk_mps3 == pytest.approx(100.0)
    assert m.min_distance_m == pytest.approx(6.0)
    assert not m.collided and m.min_distance_label == "6.000"
    assert m.name == "hand"


def test_min_distance_counts_the_step_a_vehicle_leaves():
    # closest approach (2 m) exactly on the step the ego clears: it is still on the map then
    x = [21.75, 16.75, 11.75, 7.75, 3.75, 13.75]  # distances 20, 15, 10, 6, 2, 12
    log = make_log(SPEEDS, [0.0] * 6, x, [1, 1, 1, 1, 0, 0], [1] * 6, cleared_ego=0.4)
    assert episode_metrics(log).min_distance_m == pytest.approx(2.0)
    d = log.distance()
    assert np.isnan(d[5]) and d[4] == pytest.approx(2.0)  # gone after it left


def test_metrics_stop_at_the_crossing():
    # after the ego clears (index 3) its frozen values (speed 0 here) are ignored
    log = make_log([10.0, 11.0, 12.0, 12.0, 0.0, 0.0], [0.0] * 6, [100.0] * 6, [1, 1, 1, 0, 0, 0], [1] * 6,
                   cleared_ego=0.3)
    m = episode_metrics(log)
    assert m.min_speed_mps == 10.0
    # a: 0, 10, 10, 0 -> jerk 100, 0, -100: RMS = sqrt(2e4 / 3)
    assert m.comfort_index == pytest.approx(math.sqrt(2e4 / 3))
    assert m.mean_abs_jerk_mps3 == pytest.approx(200.0 / 3)
    assert m.peak_accel_change_mps2 == pytest.approx(10.0)


def test_comfort_measures_differ_as_defined():
    # one spike of a against a steady oscillation with the same RMS jerk: the peak change and the mean
    # |jerk| tell them apart, the RMS does not. dt = 0.5 s here, so a per-second rate is 2x the step change.
    spike = make_log([10.0, 10.0, 10.0, 12.0, 12.0, 12.0, 12.0], [0.0] * 7, [100.0] * 7, [1] * 7, [1] * 7, dt=0.5)
    m = episode_metrics(spike)
    # a = 0, 0, 0, 4, 0, 0, 0 -> Δa = 0, 0, 4, -4, 0, 0; jerk = Δa / 0.5 = 0, 0, 8, -8, 0, 0
    assert m.comfort_index == pytest.approx(math.sqrt(128 / 6))
    assert m.mean_abs_jerk_mps3 == pytest.approx(16 / 6)
    assert m.peak_accel_change_mps2 == pytest.approx(4.0) and m.peak_jerk_mps3 == pytest.approx(8.0)
    steady = make_log([10.0, 10.0, 10.0, 10.0], [0.0] * 4, [100.0] * 4, [1] * 4, [1] * 4, dt=0.5)
    s = episode_metrics(steady)
    assert s.comfort_index == s.mean_abs_jerk_mps3 == s.peak_accel_change_mps2 == s.peak_jerk_mps3 == 0.0


def test_collided_episode_reports_hit():
    log = make_log(SPEEDS, [0.0] * 6, TGT_X, [1, 1, 1, 1, 1, 0], [1, 1, 1, 1, 1, 0], collided=True)
    m = episode_metrics(log)
    assert m.collided and m.crossing_time_s is None
    assert m.min_distance_label == "Hit"
    assert m.to_dict()["collided"] is True


def test_to_dict_turns_infinities_into_none():
    m = EpisodeMetrics("x", False, None, 1.0, 0.0, math.inf)
    assert m.to_dict() == {"name": "x", "collided": False, "crossing_time_s": None, "min_speed_mps": 1.0,
                           "comfort_index": 0.0, "min_distance_m": None, "mean_abs_jerk_mps3": 0.0,
                           "peak_accel_change_mps2": 0.0, "peak_jerk_mps3": 0.0}


def test_mean_ci_of_a_known_sample():
    # 1, 2, 3, 4: mean 2.5, sample sd sqrt(5/3) = 1.290994, t(0.975, df=3) = 3.182:
    # half-width 3.182 * 1.290994 / sqrt(4) = 2.053972
    mean, ci, n = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert (mean, n) == (2.5, 4)
    assert ci == pytest.approx(2.053972, abs=1e-6)
    # None and non-finite values are skipped
    assert mean_ci([1.0, None, math.inf, 3.0])[:1] == (2.0,) and mean_ci([1.0, None, math.nan, 3.0])[2] == 2
    assert mean_ci([5.0])[0] == 5.0 and math.isnan(mean_ci([5.0])[1])
    assert mean_ci([])[2] == 0 and math.isnan(mean_ci([])[0])
    # 40 values: the normal quantile 1.96
    x = np.arange(40.0)
    assert mean_ci(x)[1] == pytest.approx(1.96 * x.std(ddof=1) / math.sqrt(40))


def test_summarize():
    ms = [EpisodeMetrics("a", False, 6.0, 2.0, 3.0, 5.0),
          EpisodeMetrics("b", False, 7.0, 3.0, 4.0, 7.0),
          EpisodeMetrics("c", True, None, 1.0, 9.0, 0.5),
          EpisodeMetrics("d", False, 8.0, 4.0, 5.0, 9.0)]
    s = summarize(ms)
    assert s["episodes"] == 4 and s["collisions"] == 1 and s["collision_rate"] == 0.25
    # crossing time of the three that crossed: 6, 7, 8 -> mean 7, sd 1, t(df=2) = 4.303: 4.303 / sqrt(3)
    assert s["crossing_time_s"]["mean"] == pytest.approx(7.0)
    assert s["crossing_time_s"]["ci95"] == pytest.approx(4.303 / math.sqrt(3))
    assert s["crossing_time_s"]["n"] == 3
    # min distance leaves the collided episode out; min speed keeps it
    assert s["min_distance_m"]["mean"] == pytest.approx(7.0) and s["min_distance_m"]["n"] == 3
    assert s["min_speed_mps"]["mean"] == pytest.approx(2.5) and s["min_speed_mps"]["n"] == 4
    # comfort 3, 4, 9, 5: median 4.5; 95th percentile (linear) 5 + 0.85 * (9 - 5) = 8.4
    assert s["comfort_index"]["median"] == pytest.approx(4.5) and s["comfort_index"]["p95"] == pytest.approx(8.4)
    assert {"mean_abs_jerk_mps3", "peak_accel_change_mps2", "peak_jerk_mps3"} <= set(s)
    empty = summarize([])
    assert empty["episodes"] == 0 and empty["crossing_time_s"]["mean"] is None
    assert empty["comfort_index"]["median"] is None


def test_metrics_of_real_episodes():
    env = intersection_v0.parallel_env()
    hold = make_ego_policy("constant", env.accelerations("ego"))
    m = episode_metrics(run_episode(env, {"ego": hold}, seed=0, scenario="case_a"))
    assert m.collided and m.min_distance_label == "Hit" and m.crossing_time_s is None
    assert m.min_speed_mps == 10.0 and m.comfort_index == 0.0  # it held its speed until the hit
    brake = make_ego_policy("brake", env.accelerations("ego"))
    m = episode_metrics(run_episode(env, {"ego": brake}, seed=0, scenario="case_a"))
    assert not m.collided and m.crossing_time_s is None and m.min_speed_mps == 0.0
    assert 5.0 < m.min_distance_m < 60.0
    fast = make_ego_policy("accelerate", env.accelerations("ego"))
    m = episode_metrics(run_episode(env, {"ego": fast, "target": make_ego_policy("brake", env.accelerations("target"))},
                                    seed=0, scenario="case_a"))
    assert not m.collided and 3.0 < m.crossing_time_s < 6.0
