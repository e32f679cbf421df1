"""Recordings of traffic episodes (:func:`aseq_marl.recording.record_traffic_episode`)."""

from __future__ import annotations

import dataclasses
import subprocess

import numpy as np
import pytest
import rerun as rr

from agents.policy import Leading
from agents.scripted import make_ego_policy
from aseq_marl import recording as R
from aseq_marl import replay
from aseq_marl.episode import run_traffic_episode
from envs.scenarios import load_scenarios
from envs.traffic import TrafficEnv

VEHICLES = 6


@pytest.fixture(autouse=True, scope="module")
def strict_mode():
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


@pytest.fixture(scope="module")
def env():
    return TrafficEnv(load_scenarios(f"traffic:2:1:{VEHICLES}"))


@pytest.fixture(scope="module")
def traffic(env, tmp_path_factory):
    """A traffic episode with a collision between two traffic vehicles added to its log (so the
    test does not hang on the scenario producing one) and a belief about the target."""
    log = run_traffic_episode(env, {"ego": Leading(make_ego_policy("constant", env.accelerations("ego")))}, seed=0)
    assert len(log.vehicles) >= 5
    k = log.steps // 2
    extras = {**log.extras, "ego/p_malicious": [0.2 + 0.6 * i / log.steps for i in range(log.steps)]}
    extras["ego/p_malicious"][3] = None  # a missing value is left out
    log = dataclasses.replace(log, collisions=[*log.collisions, (float(log.time_s[k]), "ego", "traffic_1")],
                              extras=extras)
    path = R.record_traffic_episode(log, env, tmp_path_factory.mktemp("traffic") / "ep.rrd")
    return log, path, R.read_recording(path)


def test_every_vehicle_has_a_row_per_state(traffic):
    log, _, data = traffic
    for name in log.vehicles:
        ent = data[f"world/vehicles/{name}"]
        assert len(ent.steps) == log.steps + 1
        np.testing.assert_array_equal(ent.steps, np.arange(log.steps + 1))
        np.testing.assert_allclose(ent.sim_time_s, log.time_s, atol=1e-9)
        assert f"world/routes/{name}" in data and f"plots/speed/{name}" in data


def test_footprints_follow_the_log(traffic):
    log, _, data = traffic
    for name, v in log.vehicles.items():
        ent = data[f"world/vehicles/{name}"]
        shown = log.on_map(name)
        for k in (0, int(np.nonzero(shown)[0][-1])):
            outline = np.asarray(ent.columns["LineStrips2D:strips"][k][0])
            assert outline.shape == (5, 2)
            centre = outline[:4].mean(axis=0)
            np.testing.assert_allclose(centre, R.screen(np.array([v["x"][k], v["y"][k]])), atol=1e-3)
            sides = np.hypot(*np.diff(outline[:3], axis=0).T)
            np.testing.assert_allclose(sorted(sides), [1.8, 4.5], atol=1e-3)
        gone = np.nonzero(~shown)[0]
        for k in gone:  # an empty row once it has left: the viewer draws nothing
            assert not ent.columns["LineStrips2D:strips"][k]


def test_sizes_come_from_the_env_or_the_caller(env, traffic, tmp_path):
    log = traffic[0]
    path = R.record_traffic_episode(log, env.junction, tmp_path / "big.rrd", sizes={"traffic": (10.0, 2.5)})
    ent = R.read_recording(path)["world/vehicles/traffic_0"]
    sides = np.hypot(*np.diff(np.asarray(ent.columns["LineStrips2D:strips"][0][0])[:3], axis=0).T)
    np.testing.assert_allclose(sorted(sides), [2.5, 10.0], atol=1e-3)


def test_labels_name_role_route_and_behaviour(traffic):
    log, _, data = traffic
    for name in log.vehicles:
        label = R.style_of(data[f"world/vehicles/{name}"], "Arrows2D:labels")[0]
        assert label.startswith(f"{name} [{log.roles[name]}] {log.routes[name]}")
        assert log.behaviors[name] in label
    meta = data["meta"].static
    assert meta["vehicles"] == list(log.vehicles)
    assert meta["routes"] == [log.routes[n] for n in log.vehicles]
    assert meta["roles"] == [log.roles[n] for n in log.vehicles]


def test_roles_have_distinct_colours(traffic):
    log, _, data = traffic
    by_role = {}
    for name in log.vehicles:
        by_role.setdefault(log.roles[name], set()).add(R.style_of(data[f"world/vehicles/{name}"], "Arrows2D:colors")[0])
    assert {"ego", "target", "traffic"} <= set(by_role)
    assert by_role["ego"].isdisjoint(by_role["target"]) and by_role["traffic"].isdisjoint(by_role["ego"] | by_role["target"])


def test_speed_series_equal_the_log(traffic):
    log, _, data = traffic
    for name, v in log.vehicles.items():
        (steps, values), = R.series(data, f"plots/speed/{name}").values()
        np.testing.assert_array_equal(steps, np.nonzero(log.on_map(name))[0])
        np.testing.assert_allclose(values, v["speed"][steps])


def test_belief_about_the_target(traffic):
    log, _, data = traffic
    target = next(n for n, r in log.roles.items() if r == "target")
    s = R.series(data, f"plots/belief/ego/{target}")
    (steps, values), = s.values()
    want = [(i + 1, p) for i, p in enumerate(log.extras["ego/p_malicious"]) if p is not None]
    np.testing.assert_array_equal(steps, [k for k, _ in want])
    np.testing.assert_allclose(values, [p for _, p in want])


def test_beliefs_per_target_key(env, traffic, tmp_path):
    log = dataclasses.replace(traffic[0], extras={"ego/belief/target": [0.5] * traffic[0].steps,
                                                  "ego/belief/traffic_0": [0.1] * traffic[0].steps})
    data = R.read_recording(R.record_traffic_episode(log, env, tmp_path / "b.rrd"))
    assert {k for k in data if k.startswith("plots/belief/")} == {"plots/belief/ego/target", "plots/belief/ego/traffic_0"}
    bad = dataclasses.replace(log, extras={"ego/belief/target": ["high"] * log.steps})
    with pytest.raises(TypeError, match="ego/belief/target"):
        R.record_traffic_episode(bad, env, tmp_path / "bad.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.rrd"]


def test_collisions_are_events_and_markers(traffic):
    log, path, data = traffic
    summary = R.summarize_recording(path)
    texts = [e["text"] for e in summary["events"] if e["level"] == "ERROR"]
    for t, a, b in log.collisions:
        assert f"collision: {a} and {b} at t = {t:.2f} s" in texts
    hits = data["world/collisions"]
    k = int(np.argmin(np.abs(log.time_s - log.collisions[-1][0])))
    row = list(hits.steps).index(k)
    labels = hits.columns["Points2D:labels"][row]
    i = labels.index("ego x traffic_1")
    e, t1 = log.vehicles["ego"], log.vehicles["traffic_1"]
    np.testing.assert_allclose(hits.columns["Points2D:positions"][row][i],
                               R.screen(np.array([(e["x"][k] + t1["x"][k]) / 2, (e["y"][k] + t1["y"][k]) / 2])),
                               atol=1e-4)


def test_map_holds_every_route_and_the_box(env, traffic):
    data = traffic[2]
    strips = data["world/map"].static["LineStrips2D:strips"]
    assert len(strips) == len(env.junction.routes) + 1
    w = env.junction.half_box
    np.testing.assert_allclose(np.abs(np.asarray(strips[-1])), w)


def test_roundabout_draws_the_ring(tmp_path):
    renv = TrafficEnv(load_scenarios("traffic:1:1:5"), config={"world": {"layout": "roundabout"}})
    log = run_traffic_episode(renv, {"ego": Leading(make_ego_policy("constant", renv.accelerations("ego")))}, seed=0)
    data = R.read_recording(R.record_traffic_episode(log, renv, tmp_path / "ring.rrd"))
    strips = data["world/map"].static["LineStrips2D:strips"]
    assert len(strips) == len(renv.junction.routes) + 2  # the ring's outer edge and the island
    np.testing.assert_allclose(np.hypot(*np.asarray(strips[-2]).T), renv.junction.half_box, atol=1e-6)
    assert len(data["world/vehicles/ego"].steps) == log.steps + 1


def test_file_verifies_and_has_a_blueprint(traffic):
    path = traffic[1]
    out = subprocess.run([*replay.rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    reader = rr.chunk.RrdReader(str(path))
    assert [r.application_id for r in reader.recordings()] == ["aseq_marl"]
    assert len(reader.blueprints()) == 1


def test_replay_print_summarises_it(traffic, capsys, monkeypatch):
    log, path, _ = traffic

    def no_process(*args, **kwargs):
        raise AssertionError("no viewer process may be started in the tests")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    assert replay.replay_main(str(path), print_summary=True) == 0
    out = capsys.readouterr().out
    assert f"steps: {log.steps}" in out and "kind=traffic" in out
    assert all(name in out for name in log.vehicles)
    assert "collision: ego and traffic_1" in out


@pytest.mark.parametrize("where", ["folder", "missing_parent", "parent_is_a_file"])
def test_a_bad_path_is_refused_and_nothing_is_left(env, traffic, tmp_path, where):
    log = traffic[0]
    (tmp_path / "a_file").write_text("x")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    path, error, match = {"folder": (tmp_path, IsADirectoryError, "folder"),
                          "missing_parent": (tmp_path / "nope" / "ep.rrd", FileNotFoundError, "does not exist"),
                          "parent_is_a_file": (tmp_path / "a_file" / "ep.rrd", NotADirectoryError, "not a folder")}[where]
    with pytest.raises(error, match=match):
        R.record_traffic_episode(log, env, path)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_a_failed_write_leaves_no_partial_file(env, traffic, tmp_path, monkeypatch):
    from aseq_marl.recording import traffic as T
    log = traffic[0]
    good = R.record_traffic_episode(log, env, tmp_path / "ep.rrd")
    before = good.read_bytes()

    def broken(self, rec, name):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(T._Scene, "speed", broken)
    with pytest.raises(OSError, match="disk full"):
        R.record_traffic_episode(log, env, good)
    with pytest.raises(OSError, match="disk full"):
        R.record_traffic_episode(log, env, tmp_path / "new.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.rrd"]
    assert good.read_bytes() == before


def test_a_duel_log_records_too(tmp_path):
    from aseq_marl.episode import run_episode
    from envs import intersection_v0
    denv = intersection_v0.parallel_env(scenarios=load_scenarios("paper"))
    log = run_episode(denv, {"ego": make_ego_policy("constant", denv.world.accelerations["ego"])}, seed=0)
    data = R.read_recording(R.record_traffic_episode(log, TrafficEnv(load_scenarios("traffic:1:1:5")), tmp_path / "d.rrd"))
    assert R.style_of(data["world/vehicles/target"], "Arrows2D:labels")[0].startswith("target [target] N:left")
    assert len(data["world/vehicles/ego"].steps) == log.steps + 1


def test_an_odd_vehicle_name_is_one_escaped_path_part(env, traffic, tmp_path):
    log = traffic[0]

    def renamed(d):
        return {("car 1/x" if k == "traffic_0" else k): v for k, v in d.items()}

    odd = dataclasses.replace(log, vehicles=renamed(log.vehicles), roles=renamed(log.roles), routes=renamed(log.routes),
                              behaviors=renamed(log.behaviors), collisions=[], extras={})
    data = R.read_recording(R.record_traffic_episode(odd, env, tmp_path / "odd.rrd"))
    ent = data[f"world/vehicles/{rr.escape_entity_path_part('car 1/x')}"]
    assert len(ent.steps) == log.steps + 1
    assert R.style_of(ent, "Arrows2D:labels")[0].startswith("car 1/x [traffic]")


def test_reruns_failure_to_write_a_traffic_recording_is_one_error_and_no_file(env, traffic, tmp_path, monkeypatch):
    def full(*args, **kwargs):
        raise RuntimeError("Failed to encode LogMsg")
    monkeypatch.setattr(rr.RecordingStream, "send_recording_name", full)
    with pytest.raises(R.RecordingWriteError, match=r"cannot write recording '.*ep\.rrd': rerun: Failed to encode"):
        R.record_traffic_episode(traffic[0], env, tmp_path / "ep.rrd")
    assert list(tmp_path.iterdir()) == []
