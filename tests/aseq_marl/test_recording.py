"""Tests of the rerun recordings (aseq_marl.recording, aseq_marl.replay; GitHub issue #4).

Recordings are read back with rerun's own reader (``rerun.chunk.RrdReader``)
in strict mode, so anything rerun would warn about and drop fails the test.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from agents.scripted import make_ego_policy
from aseq_marl import recording as R
from aseq_marl import replay
from aseq_marl.episode import run_episode
from aseq_marl.recording.columns import rgba
from aseq_marl.recording.reader import decode_column
from aseq_marl.recording.scene import SERIES_COLORS
from aseq_marl.recording.writer import EpisodeWriter
from envs import intersection_v0
from envs.geometry import rectangle_corners

SCENARIO = "case_a"  # both vehicles reach the conflict point together: a constant-speed ego collides


@pytest.fixture(autouse=True, scope="module")
def strict_mode():
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


class FakeASEQ:
    """An ego policy exposing every diagnostic the recorder knows, made up from
    fixed random tables (seeded per step), driving like ``base``.

    ``fail_at``: raise in ``act`` of that step (1-based), to test exception safety.
    """

    ORDERS = 3

    def __init__(self, base, acc_ego, acc_target, seed: int = 0, fail_at: int | None = None):
        self.base, self.acc_e, self.acc_t = base, np.asarray(acc_ego, float), np.asarray(acc_target, float)
        self.seed, self.fail_at = seed, fail_at
        self.q_table = np.random.default_rng(seed).normal(size=(400, len(self.acc_e)))
        self.diagnostics: dict = {}
        self.t = 0

    def reset(self, seed=None):
        self.t = 0
        self.base.reset(seed)

    def act(self, obs):
        if self.fail_at is not None and self.t + 1 == self.fail_at:
            raise RuntimeError(f"policy failed at step {self.fail_at}")
        return self.base.act(obs)

    def after_step(self, actions, obs, rewards, infos):
        self.t = t = self.t + 1
        rng = np.random.default_rng([self.seed, t])
        n_eq = 1 + t % 3  # a varying number of equilibria per step
        eq = np.column_stack([rng.choice(self.acc_e, n_eq), rng.choice(self.acc_t, n_eq)])
        p = min(0.95, 0.2 + 0.02 * t)
        a_ego = self.acc_e[actions["ego"]]
        self.diagnostics = {
            "q_values": self.q_table[t].copy(),
            "p_malicious": p,
            "beliefs": np.array([p, 0.9 * p, 0.8 * p]),
            "R_ToM": float(rng.random()), "R_Game": float(rng.random()), "R": float(rng.random()),
            "decision": f"accelerate {a_ego:+g} m/s^2",
            "epsilon": 0.5 / t,                      # an unknown scalar: a generic time series
            "hidden_state": np.zeros((4, 4)),        # an unknown array: skipped
        }
        if "target" in actions:  # like the ASEQ agent: a game only while the target is on the map
            self.diagnostics.update({
                "game_distance": float(rng.random() * 3),
                "payoff_ego": rng.normal(size=(len(self.acc_e), len(self.acc_t))),
                "payoff_target": rng.normal(size=(len(self.acc_e), len(self.acc_t))),
                "equilibria": eq, "nearest": eq[0].copy(),
                "played": np.array([a_ego, float(infos["target"]["accel"])]),
            })


@pytest.fixture(scope="module")
def env():
    e = intersection_v0.parallel_env()
    yield e
    e.close()


def _fake(env, base_name: str, **kw) -> FakeASEQ:
    acc_e = env.accelerations("ego")
    return FakeASEQ(make_ego_policy(base_name, acc_e), acc_e, env.accelerations("target"), **kw)


@pytest.fixture(scope="module")
def yielding(env, tmp_path_factory):
    """An episode in which the ego gives way and both clear, recorded."""
    log = run_episode(env, {"ego": _fake(env, "yielding")}, seed=0, scenario=SCENARIO)
    assert not log.collided
    path = R.record_episode(log, env.world, tmp_path_factory.mktemp("rec") / "yield.rrd")
    return log, path, R.read_recording(path)


@pytest.fixture(scope="module")
def crash(env, tmp_path_factory):
    """An episode that ends in a collision, recorded."""
    log = run_episode(env, {"ego": _fake(env, "constant")}, seed=0, scenario=SCENARIO)
    assert log.collided
    path = R.record_episode(log, env.world, tmp_path_factory.mktemp("rec") / "crash.rrd")
    return log, path, R.read_recording(path)


def _drawn(log, agent: str) -> np.ndarray:
    """States in which a vehicle is on the map: alive, or the one in which it left."""
    alive = log.vehicles[agent]["alive"].astype(bool)
    return alive | np.concatenate([[True], alive[:-1]])


def _scalars(ent: R.EntityData) -> np.ndarray:
    return np.array([row for row in ent.columns["Scalars:scalars"]], dtype=float)


def _events(data) -> list[tuple[int, str, str]]:
    ev = data["events"]
    return [(int(s), lv[0], t[0]) for s, lv, t in zip(ev.steps, ev.columns["TextLog:level"],
                                                       ev.columns["TextLog:text"])]


# -----------------------------------------------------------------------------
# Layout and values
# -----------------------------------------------------------------------------

EXPECTED = {
    "meta", "world/map", "world/ego", "world/target", "events", "plots/distance",
    "q_values/ego", "plots/belief/ego", "plots/aseq/ego",
    "plots/game_distance/ego", "plots/extras/ego/epsilon", "game/ego/payoff_ego", "game/ego/payoff_target",
    "game/ego/actions", "game/ego/points", "game/ego/summary",
} | {f"plots/{q}" for q in ("speed", "accel", "ttc", "payoff", "reward", "weights", "parts")}  # both vehicles


def test_entity_paths_exist(yielding, crash):
    for _, _, data in (yielding, crash):
        assert set(data) - {"__properties"} == EXPECTED | ({"world/collision"} if data is crash[2] else set())
    assert not any("hidden_state" in k for k in yielding[2])


def test_one_chunk_per_entity(yielding, crash):
    """rerun's cost is per chunk: every entity's data is one chunk (styles ride in its rows), the
    recording's properties one; only ``world/map``, ``meta`` and ``game/<a>/actions`` are static
    beside them."""
    for _, path, data in (yielding, crash):
        chunks = list(rr.chunk.RrdReader(str(path)).stream())
        assert Counter(c.entity_path.lstrip("/") for c in chunks) == {k: 1 for k in data}
        statics = {c.entity_path.lstrip("/") for c in chunks if c.is_static}
        assert statics == {"__properties", "meta", "world/map", "game/ego/actions"}
        assert len(chunks) == len(data) <= 25


def test_recording_properties(yielding):
    """The name and start time in one ``/__properties`` chunk, as rerun's own properties hold them."""
    log, path, data = yielding
    props = data["__properties"].static
    assert props["RecordingInfo:name"] == [f"{log.scenario} yield"]
    assert props["RecordingInfo:start_time"][0] > 1.7e18  # ns since the epoch: after 2023
    assert R.summarize_recording(path)["recording_name"] == f"{log.scenario} yield"


def test_store_opens_with_rerun_reader(yielding):
    log, path, _ = yielding
    store = rr.chunk.RrdReader(path).store()
    summary = store.summary()
    assert f"/q_values/ego rows={log.steps} static=False" in summary
    assert f"/world/ego rows={log.steps + 1} static=False" in summary
    reader = rr.chunk.RrdReader(path)
    assert [r.application_id for r in reader.recordings()] == ["aseq_marl"]
    assert len(reader.blueprints()) == 1


def test_timelines(yielding):
    log, _, data = yielding
    ent = data["world/ego"]
    assert ent.steps.tolist() == list(range(log.steps + 1))
    np.testing.assert_allclose(ent.sim_time_s, log.time_s, atol=1e-9)
    q = data["q_values/ego"]
    assert q.steps.tolist() == list(range(1, log.steps + 1))
    np.testing.assert_allclose(q.sim_time_s, log.time_s[1:], atol=1e-9)


@pytest.mark.parametrize("which", ["yielding", "crash"])
def test_vehicle_series_equal_episode(which, request):
    """One entity per quantity with one series per vehicle: each series holds exactly the
    vehicle's rows (a vehicle that has left has no value, never a NaN), in the episode's values."""
    log, _, data = request.getfixturevalue(which)
    for q in ("speed", "accel", "ttc", "payoff", "reward"):
        assert f"plots/{q}" in data and not any(f"plots/{q}/{a}" in data for a in ("ego", "target"))
        assert sorted(R.style_of(data[f"plots/{q}"], "SeriesLines:names")) == ["ego", "target"]
        assert all(np.isfinite(v).all() for row in data[f"plots/{q}"].columns["Scalars:scalars"] for v in row)
    for a in ("ego", "target"):
        v = log.vehicles[a]
        shown = _drawn(log, a)
        for q, col in (("speed", "speed"), ("accel", "accel")):
            steps, vals = R.series(data, f"plots/{q}")[a]
            assert steps.tolist() == np.nonzero(shown)[0].tolist()
            np.testing.assert_array_equal(vals, v[col][shown])
        rows = np.nonzero(np.isfinite(v["U"]))[0]
        for q, col in (("payoff", "U"), ("reward", "reward")):
            steps, vals = R.series(data, f"plots/{q}")[a]
            assert steps.tolist() == rows.tolist()
            np.testing.assert_array_equal(vals, v[col][rows])
        steps, vals = R.series(data, "plots/ttc")[a]
        ttc_rows = np.nonzero(~np.isnan(v["TTC"]))[0]  # an infinite TTC is drawn at the cap
        assert steps.tolist() == ttc_rows.tolist()
        np.testing.assert_array_equal(vals, np.minimum(v["TTC"][ttc_rows], R.TTC_PLOT_CAP_S))
        names = R.style_of(data["plots/speed"], "SeriesLines:names")
        assert R.style_of(data["plots/speed"], "SeriesLines:colors")[names.index(a)] == rgba(R.COLORS[a]).to_pylist()[0]
        for group, parts in (("weights", ("W_s", "W_e", "W_c")), ("parts", ("f_s", "f_e", "f_c"))):
            got = R.series(data, f"plots/{group}")  # one entity, three series per vehicle
            for p in parts:
                steps, vals = got[f"{p} ({a})"]
                assert steps.tolist() == rows.tolist()
                np.testing.assert_array_equal(vals, v[p][rows])
    longer = max(("ego", "target"), key=lambda a: np.isfinite(log.vehicles[a]["U"]).sum())
    shorter = "target" if longer == "ego" else "ego"
    for group, parts in (("weights", ("W_s", "W_e", "W_c")), ("parts", ("f_s", "f_e", "f_c"))):
        ent = data[f"plots/{group}"]  # the vehicle with more rows first, the other's series paler
        assert R.style_of(ent, "SeriesLines:names") == [f"{p} ({a})" for a in (longer, shorter) for p in parts]
        colors = R.style_of(ent, "SeriesLines:colors")
        assert colors[0] != colors[3]
        assert all(row == ent.columns["SeriesLines:names"][0] for row in ent.columns["SeriesLines:names"])
    # the vehicle on the map longer is the first series: the other's rows end (a trailing instance left out)
    speed = data["plots/speed"]
    first = R.style_of(speed, "SeriesLines:names")[0]
    assert _drawn(log, first).sum() >= _drawn(log, "target" if first == "ego" else "ego").sum()
    assert [len(r) for r in speed.columns["Scalars:scalars"]][0] == 2
    d = log.distance()
    keep = np.isfinite(d)
    np.testing.assert_array_equal(_scalars(data["plots/distance"])[:, 0], d[keep])


def test_style_of_reads_static_styles_of_older_files_too():
    """Files written before the styles rode in the rows hold them in a static chunk."""
    old = R.EntityData(static={"SeriesLines:names": ["ego", "target"]}, steps=np.array([0, 1]),
                       columns={"Scalars:scalars": [[1.0, 2.0], [3.0]]})
    new = R.EntityData(steps=np.array([0, 1]), columns={"Scalars:scalars": [[1.0, 2.0], [3.0]],
                                                        "SeriesLines:names": [["ego", "target"]] * 2})
    for ent in (old, new):
        assert R.style_of(ent, "SeriesLines:names") == ["ego", "target"]
        got = R.series({"plots/speed": ent}, "plots/speed")
        assert got["ego"][1].tolist() == [1.0, 3.0] and got["target"][0].tolist() == [0]
    assert R.style_of(new, "SeriesLines:colors") is None


def test_a_series_with_gaps_is_a_trailing_instance_or_an_entity_of_its_own(env, tmp_path):
    """Missing values of one series: that series goes last and its rows there leave it out (a
    break in the viewer). Missing values of two series on different rows cannot be drawn that
    way: each series then goes to ``<path>/<name>`` (nothing lost, nothing drawn wrong)."""
    log = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario=SCENARIO)
    n = log.steps
    gappy = [None if k % 5 == 2 else 0.1 * k for k in range(n)]
    other = [None if k % 7 == 3 else -0.1 * k for k in range(n)]
    one = dataclasses.replace(log, extras={"ego/R_ToM": [0.5] * n, "ego/R_Game": gappy, "ego/R": [1.0] * n})
    data = R.read_recording(R.record_episode(one, env.world, tmp_path / "one_gap.rrd"))
    aseq = data["plots/aseq/ego"]
    assert R.style_of(aseq, "SeriesLines:names") == ["R_ToM", "R", "R_Game"]
    assert [len(r) for r in aseq.columns["Scalars:scalars"]] == [2 if g is None else 3 for g in gappy]
    two = dataclasses.replace(log, extras={"ego/R_ToM": other, "ego/R_Game": gappy, "ego/R": [1.0] * n})
    data2 = R.read_recording(R.record_episode(two, env.world, tmp_path / "two_gaps.rrd"))
    assert "plots/aseq/ego" not in data2
    assert {"plots/aseq/ego/R_ToM", "plots/aseq/ego/R_Game", "plots/aseq/ego/R"} <= set(data2)
    for d in (data, data2):
        steps, vals = R.series(d, "plots/aseq/ego")["R_Game"]
        expected = [(k + 1, g) for k, g in enumerate(gappy) if g is not None]
        assert steps.tolist() == [k for k, _ in expected]
        np.testing.assert_allclose(vals, [g for _, g in expected])
    steps, vals = R.series(data2, "plots/aseq/ego")["R_ToM"]
    assert steps.tolist() == [k + 1 for k, g in enumerate(other) if g is not None]


def test_diagnostic_series_equal_episode(yielding):
    log, _, data = yielding
    ex = {k.split("/", 1)[1]: v for k, v in log.extras.items()}
    steps = list(range(1, log.steps + 1))
    belief = data["plots/belief/ego"]  # one entity, a list of series: P(malicious), then the orders
    assert belief.steps.tolist() == steps
    # order 1 equals P(malicious) here: one line, named after it (not a second line hiding the first)
    assert R.style_of(belief, "SeriesLines:names") == ["P(malicious) = order 1", "order 2", "order 3"]
    np.testing.assert_array_equal(_scalars(belief)[:, 0], ex["p_malicious"])
    np.testing.assert_array_equal(_scalars(belief), np.array(ex["beliefs"]))
    widths = R.style_of(belief, "SeriesLines:widths")
    assert widths[0] > widths[1]
    assert R.style_of(belief, "SeriesLines:colors")[0] == rgba(SERIES_COLORS["p_malicious"]).to_pylist()[0]
    aseq = data["plots/aseq/ego"]
    assert aseq.steps.tolist() == steps
    np.testing.assert_array_equal(_scalars(aseq), np.column_stack([ex["R_ToM"], ex["R_Game"], ex["R"]]))
    gd = [g for g in ex["game_distance"] if g is not None]
    np.testing.assert_array_equal(_scalars(data["plots/game_distance/ego"])[:, 0], gd)
    np.testing.assert_array_equal(_scalars(data["plots/extras/ego/epsilon"])[:, 0], ex["epsilon"])
    decisions = [(k, t) for k, lv, t in _events(data) if lv == "DEBUG"]  # in the event log, level DEBUG
    assert decisions == [(k, f"ego: {d}") for k, d in zip(steps, ex["decision"])]


def test_q_values_bar_chart_keeps_every_row(yielding, env):
    """The BarChart column holds one 1-D tensor per step, exactly the Q-values."""
    log, _, data = yielding
    q = data["q_values/ego"]
    rows = q.columns["BarChart:values"]
    assert len(rows) == log.steps
    for row, expected in zip(rows, log.extras["ego/q_values"]):
        assert len(row) == 1 and row[0].shape == expected.shape
        np.testing.assert_array_equal(row[0], expected)
    np.testing.assert_array_equal(R.style_of(q, "BarChart:abscissa")[0], env.accelerations("ego"))
    assert all(len(a) == 1 for a in q.columns["BarChart:abscissa"])  # in every row, one chunk


def test_a_2d_barchart_column_is_refused():
    """Why the encoding exists: rerun reads a 2-D array as one 2-D tensor."""
    with pytest.raises(ValueError, match="1D"):
        rr.BarChart.columns(values=np.zeros((5, 4)))


def test_bimatrix_and_equilibria(yielding):
    log, _, data = yielding
    ex = {k.split("/", 1)[1]: v for k, v in log.extras.items()}
    played = [i + 1 for i, m in enumerate(ex["payoff_ego"]) if m is not None]
    assert 0 < len(played) < log.steps  # the game ends when the target leaves; the episode goes on
    ends = played[-1] + 1  # the row that clears the game views
    for name in ("payoff_ego", "payoff_target"):
        ent = data[f"game/ego/{name}"]
        assert ent.steps.tolist() == played + [ends]
        rows = ent.columns["Tensor:data"]
        for row, k in zip(rows, played):
            np.testing.assert_array_equal(row[0], ex[name][k - 1])
        assert rows[-1] == []
    pts = data["game/ego/points"]  # per step: the nearest, the equilibria, the joint action played
    assert pts.steps.tolist() == played + [ends]
    positions, labels = pts.columns["Points2D:positions"], pts.columns["Points2D:labels"]
    assert positions[-1] == [] and labels[-1] == []
    counts = [len(r) for r in positions[:-1]]
    assert counts == [len(ex["equilibria"][k - 1]) + 2 for k in played] and len(set(counts)) > 1  # ragged rows
    for row, lab, col, rad, k in zip(positions, labels, pts.columns["Points2D:colors"], pts.columns["Points2D:radii"],
                                     played):
        n_eq = len(ex["equilibria"][k - 1])
        assert lab == ["nearest"] + ["equilibrium"] * n_eq + ["played"]
        want = np.vstack([ex["nearest"][k - 1], ex["equilibria"][k - 1], ex["played"][k - 1]])
        np.testing.assert_allclose(np.array(row), R.screen(want), rtol=1e-6)
        assert col == [rgba(R.COLORS[kind]).to_pylist()[0] for kind in lab]
        assert rad[0] > rad[1] > rad[-1]  # the nearest's disc under its equilibrium; the played point on top
    assert not pts.static
    gd = data["plots/game_distance/ego"]
    assert gd.steps.tolist() == played
    doc = data["game/ego/summary"].columns["TextDocument:text"][0][0]
    assert "nearest" in doc and ex["decision"][0] in doc


def test_vehicle_outlines_headings_trails(yielding, env):
    """``world/<a>``: per state two line strips, the outline then the trail, and the heading arrow."""
    log, _, data = yielding
    for a in ("ego", "target"):
        v, veh = log.vehicles[a], env.world.vehicles[a]
        ent = data[f"world/{a}"]
        strips = ent.columns["LineStrips2D:strips"]
        assert len(strips) == log.steps + 1
        shown = _drawn(log, a)
        for k, row in enumerate(strips):
            if not shown[k]:
                assert row == [] and ent.columns["Arrows2D:vectors"][k] == []  # gone: cleared
                continue
            assert len(row) == 2
            corners = rectangle_corners(v["x"][k], v["y"][k], v["heading"][k], veh.length_m, veh.width_m)
            np.testing.assert_allclose(np.array(row[0]), R.screen(np.vstack([corners, corners[:1]])), atol=1e-4)
            np.testing.assert_allclose(np.array(row[1][-1]), R.screen(np.array([v["x"][k], v["y"][k]])), atol=1e-4)
        k = 5
        vec = np.array(ent.columns["Arrows2D:vectors"][k][0])
        reach = veh.length_m / 2 + v["speed"][k] * R.HEADING_LOOKAHEAD_S
        np.testing.assert_allclose(vec, R.screen(reach * np.array([np.cos(v["heading"][k]), np.sin(v["heading"][k])])),
                                   atol=1e-4)
        np.testing.assert_allclose(np.array(ent.columns["Arrows2D:origins"][k][0]),
                                   R.screen(np.array([v["x"][k], v["y"][k]])), atol=1e-4)
        lengths = [len(row[1]) if row else 0 for row in strips]
        assert lengths[:3] == [1, 2, 3] and max(lengths) == R.TRAIL_STEPS
        # the style rides in every row of the entity's one chunk (no static chunk of its own)
        assert not ent.static
        color = rgba(R.COLORS[a]).to_pylist()
        assert all(c == color * 2 for c in ent.columns["LineStrips2D:colors"])
        assert all(c == color for c in ent.columns["Arrows2D:colors"])
        np.testing.assert_allclose(np.array(ent.columns["LineStrips2D:radii"]), [[0.1, 0.05]] * len(strips), rtol=1e-6)
        np.testing.assert_allclose(np.array(ent.columns["Arrows2D:radii"]).ravel(), 0.08, rtol=1e-6)
        assert all(lb == [a] for lb in ent.columns["Arrows2D:labels"])
    target_gone = ~log.vehicles["target"]["alive"].astype(bool)
    assert target_gone.any(), "the target should leave the map in this episode"


def test_static_geometry(yielding, env):
    """``world/map``: the road edges, lane markings, box, both paths and the conflict zone as
    one batch of strips (in that order), and the conflict point."""
    _, _, data = yielding
    m = data["world/map"].static
    cp = np.array(m["Points2D:positions"][0])
    np.testing.assert_allclose(cp, R.screen(np.array(env.world.conflict_xy)), atol=1e-5)
    assert m["Points2D:labels"] == ["conflict point"]
    edges, centre, box = R.road_lines(env.world)
    strips = [np.array(x) for x in m["LineStrips2D:strips"]]
    assert len(edges) == 8 and len(strips) == 8 + len(centre) + 1 + 2 + 1
    assert len(m["LineStrips2D:colors"]) == len(m["LineStrips2D:radii"]) == len(strips)
    zone = strips[-1]
    assert zone.shape == (5, 2) and np.allclose(zone[0], zone[-1])
    lo, hi = zone.min(axis=0), zone.max(axis=0)
    assert np.all(lo < cp) and np.all(cp < hi)
    np.testing.assert_allclose(strips[8 + len(centre)], R.screen(box), atol=1e-5)
    assert np.allclose(np.abs(strips[8 + len(centre)]), env.world.half_box)
    for j, a in enumerate(("ego", "target")):
        np.testing.assert_allclose(strips[9 + len(centre) + j], R.screen(env.world.paths[a].points(400)), atol=1e-4)
    assert m["LineStrips2D:colors"][-1] == rgba(R.COLORS["conflict"]).to_pylist()[0]


def test_outlines_match_rectangle_corners():
    rng = np.random.default_rng(1)
    x, y, h = rng.normal(size=(3, 6))
    got = R.outlines(x, y, h, 4.5, 1.8)
    for k in range(6):
        c = rectangle_corners(x[k], y[k], h[k], 4.5, 1.8)
        np.testing.assert_allclose(got[k], np.vstack([c, c[:1]]))


def test_column_helpers_keep_their_meaning():
    """The vectorised helpers give what the step-by-step definitions give: plain numbers and None
    (NaN) in one conversion, anything else refused; ragged beliefs padded with NaN; a clearing row
    after each run of steps, never past the last."""
    from aseq_marl.recording.columns import numbers, with_clears
    from aseq_marl.recording.writer import _belief_table
    np.testing.assert_array_equal(numbers([None, 1, 2.5, np.float32(0.5), True]), [np.nan, 1, 2.5, 0.5, 1])
    with pytest.raises(TypeError, match="step 1"):
        numbers(["1.5"])
    np.testing.assert_array_equal(_belief_table([[0.1, 0.2], None, [0.3]]),
                                  [[0.1, 0.2], [np.nan, np.nan], [0.3, np.nan]])
    mats = [np.arange(6.0).reshape(2, 3) + k for k in range(4)]  # stacked and one by one: the same tensors
    assert R.tensor_array(np.stack(mats), ("a", "b")).equals(R.tensor_array(mats, ("a", "b")))
    assert R.tensor_array(np.stack(mats)).equals(R.tensor_array([m + 0 for m in mats]))
    rng = np.random.default_rng(0)
    for _ in range(500):
        last = int(rng.integers(0, 20))
        steps = np.unique(rng.integers(0, last + 3, size=rng.integers(0, 12)))
        rows, present = with_clears(steps, last)
        clears = [k for k in range(1, last + 1) if k - 1 in steps and k not in steps]
        assert rows.tolist() == sorted(set(steps.tolist()) | set(clears))
        assert present.tolist() == [int(k in steps) for k in rows.tolist()]


def test_tensor_array_roundtrip():
    rows = [np.arange(3.0), np.arange(5.0) - 2, np.ones((2, 3))]
    arr = R.tensor_array(rows)
    assert len(arr) == 3 and arr.type == rr.components.TensorDataBatch._ARROW_DATATYPE
    decoded = decode_column(__import__("pyarrow").ListArray.from_arrays([0, 1, 2, 3], arr))
    for got, want in zip(decoded, rows):
        np.testing.assert_array_equal(got[0], want)


# -----------------------------------------------------------------------------
# Events and completeness
# -----------------------------------------------------------------------------

def test_collision_recording_is_complete_with_event(crash):
    log, path, data = crash
    events = _events(data)
    k = int(np.argmin(np.abs(log.time_s - log.collision_time_s)))
    assert (k, "ERROR", f"collision at t = {log.time_s[k]:.2f} s") in events
    s = R.summarize_recording(path)
    assert s["footer"] and s["steps"] == log.steps
    assert s["duration_s"] == pytest.approx(log.time_s[-1])
    assert any("collision" in e["text"] for e in s["events"])
    np.testing.assert_allclose(np.array(data["world/collision"].columns["Points2D:positions"][0][0]),
                               R.screen(np.array([(log.vehicles["ego"]["x"][k] + log.vehicles["target"]["x"][k]) / 2,
                                                  (log.vehicles["ego"]["y"][k] + log.vehicles["target"]["y"][k]) / 2])),
                               atol=1e-4)


def test_rrd_verify_passes(crash):
    _, path, _ = crash
    out = subprocess.run([*replay.rerun_executable(), "rrd", "verify", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_yield_and_belief_events(yielding):
    log, _, data = yielding
    texts = [t for _, _, t in _events(data)]
    assert "ego yields: target passes the conflict point first" in texts
    assert "target clears the intersection" in texts
    p = np.array(log.extras["ego/p_malicious"])
    first_above = int(np.argmax(p > 0.5)) + 1
    assert (first_above, "WARN", f"ego: P(malicious) rises above 0.5 ({p[first_above - 1]:.3f})") in _events(data)
    assert not any("could not record" in t for t in texts)


def test_exception_mid_episode_writes_complete_recording(env, tmp_path):
    pol = _fake(env, "yielding", fail_at=11)
    path = tmp_path / "boom.rrd"
    with pytest.raises(RuntimeError, match="policy failed at step 11"):
        with R.EpisodeRecorder(path, env, {"ego": pol}) as rec:
            log = run_episode(env, {"ego": pol}, seed=0, scenario=SCENARIO, on_step=rec.on_step)
            rec.finish(log)
    assert [p.name for p in tmp_path.iterdir()] == ["boom.rrd"]
    s = R.summarize_recording(path)
    assert s["footer"] and s["steps"] == 10
    assert any(e["level"] == "ERROR" and e["text"].startswith("exception: RuntimeError: policy failed")
               for e in s["events"])
    data = R.read_recording(path)
    assert len(data["q_values/ego"].steps) == 10 and len(data["world/ego"].steps) == 11


def test_recorder_collects_what_run_episode_logs(env, tmp_path):
    """Without finish(), the recorder's own log gives the same recording content."""
    pol = _fake(env, "constant")
    rec = R.EpisodeRecorder(tmp_path / "partial.rrd", env, {"ego": pol})
    with rec:
        log = run_episode(env, {"ego": pol}, seed=0, scenario=SCENARIO, on_step=rec.on_step)
    mine = rec.partial_log()
    assert mine.steps == log.steps and mine.collided == log.collided
    np.testing.assert_allclose(mine.time_s, log.time_s)
    for a in ("ego", "target"):
        for c, col in log.vehicles[a].items():
            np.testing.assert_allclose(mine.vehicles[a][c], col, err_msg=f"{a}/{c}", equal_nan=True)
    assert sorted(mine.extras) == sorted(log.extras)
    a, b = R.read_recording(rec.written), R.read_recording(R.record_episode(log, env.world, tmp_path / "full.rrd"))
    for ent in ("plots/speed", "plots/weights", "plots/aseq/ego"):
        assert a[ent].columns["Scalars:scalars"] == b[ent].columns["Scalars:scalars"]


def test_failed_write_leaves_no_partial_file(env, tmp_path, monkeypatch, crash):
    log = crash[0]
    path = R.record_episode(log, env.world, tmp_path / "ep.rrd")
    before = path.read_bytes()

    def broken(self):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(EpisodeWriter, "vehicles", broken)
    with pytest.raises(OSError, match="disk full"):
        R.record_episode(log, env.world, path)
    with pytest.raises(OSError):
        R.record_episode(log, env.world, tmp_path / "new.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.rrd"]  # no temp files, no new.rrd
    assert path.read_bytes() == before  # the old complete file was not touched


@pytest.mark.parametrize("where", ["save", "send"])
def test_reruns_encoder_failing_on_a_full_disk_is_a_recording_write_error(env, tmp_path, monkeypatch, crash, where):
    """rerun raises ``RuntimeError: Failed to encode LogMsg`` when the disk fills: an ``OSError``
    naming the recording, with no temporary and no partial ``.rrd`` left."""
    log = crash[0]
    path = R.record_episode(log, env.world, tmp_path / "ep.rrd")
    before = path.read_bytes()

    def full(*args, **kwargs):
        raise RuntimeError("Failed to encode LogMsg: No space left on device (os error 28)")

    if where == "save":
        monkeypatch.setattr(rr.RecordingStream, "save", full)
    else:
        monkeypatch.setattr(EpisodeWriter, "flush", full)
    for target in (path, tmp_path / "new.rrd"):
        with pytest.raises(R.RecordingWriteError, match=rf"cannot write recording '.*{target.name}': rerun: Failed "
                                                        r"to encode LogMsg"):
            R.record_episode(log, env.world, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.rrd"]
    assert path.read_bytes() == before
    assert issubclass(R.RecordingWriteError, OSError)


def test_malformed_diagnostic_is_reported_not_fatal(env, tmp_path, crash):
    log = crash[0]
    bad = dataclasses.replace(log, extras={**log.extras, "ego/q_values": ["not a vector"] * log.steps,
                                 "ego/p_malicious": [np.zeros(3)] * log.steps})
    with pytest.warns(RuntimeWarning) as caught:
        path = R.record_episode(bad, env.world, tmp_path / "bad.rrd")
    assert sorted(str(w.message).split(":")[0] for w in caught) == [
        "could not record ego/p_malicious, beliefs", "could not record ego/q_values"]
    data = R.read_recording(path)
    texts = [t for _, _, t in _events(data)]
    assert any(t.startswith("could not record ego/q_values") for t in texts)
    assert any(t.startswith("could not record ego/p_malicious") for t in texts)
    assert "q_values/ego" not in data and "plots/speed" in data and "game/ego/points" in data


def test_episode_without_diagnostics(env, tmp_path):
    log = run_episode(env, {"ego": make_ego_policy("brake", env.accelerations("ego"))}, seed=0, scenario=SCENARIO)
    path = R.record_episode(log, env.world, tmp_path / "plain.rrd", recording_name="plain")
    s = R.summarize_recording(path)
    assert s["recording_name"] == "plain"
    assert "q_values/ego" not in s["entity_paths"] and "plots/speed" in s["entity_paths"]
    assert s["meta"]["truncated"] is True
    assert any(e["text"].startswith("time-out") for e in s["events"])


def test_format_summary(crash):
    _, path, _ = crash
    text = R.format_summary(R.summarize_recording(path))
    assert "collision" in text and "q_values/ego" in text and "decisions not shown" in text


# -----------------------------------------------------------------------------
# aseq replay
# -----------------------------------------------------------------------------

def _no_process(*args, **kwargs):
    raise AssertionError("no viewer process may be started in the tests")


def test_replay_print(crash, capsys, monkeypatch):
    monkeypatch.setattr(subprocess, "Popen", _no_process)
    assert replay.replay_main(str(crash[1]), print_summary=True) == 0
    out = capsys.readouterr().out
    assert "steps: " in out and "collision" in out


def test_replay_missing_file_and_bad_port(tmp_path, crash, capsys, monkeypatch):
    monkeypatch.setattr(subprocess, "Popen", _no_process)
    assert replay.replay_main(str(tmp_path / "nope.rrd")) == 2
    assert replay.replay_main(str(crash[1]), web=True, port=0) == 2
    assert replay.replay_main(str(crash[1]), web=True, port=9876) == 2  # same as the gRPC port
    assert "no such recording" in capsys.readouterr().err


def test_replay_of_a_fifo_is_refused_unread_in_one_line(tmp_path, capsys):
    import os
    fifo = tmp_path / "ep.rrd"
    os.mkfifo(fifo)  # rerun's reader would block on it
    assert replay.replay_main(str(fifo), print_summary=True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ep.rrd' is a FIFO (named pipe), not a regular file" in err


def test_replay_without_display_says_what_to_do(crash, capsys, monkeypatch):
    monkeypatch.setattr(subprocess, "Popen", _no_process)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert replay.replay_main(str(crash[1])) == 1
    err = capsys.readouterr().err
    assert "no display" in err and "--web" in err and "--print" in err and err.count("\n") == 1


@pytest.mark.parametrize("damage", ["empty", "text", "half", "header"])
def test_replay_of_a_damaged_or_foreign_file_is_one_line_and_exit_2(tmp_path, crash, capsys, damage):
    data = Path(crash[1]).read_bytes()
    bad = tmp_path / "bad.rrd"
    bad.write_bytes({"empty": b"", "text": b"hello\n", "half": data[: len(data) // 2], "header": data[:20]}[damage])
    assert replay.replay_main(str(bad), print_summary=True) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"aseq replay: cannot read {bad}") and err.count("\n") == 1


def test_replay_of_a_folder_says_so(tmp_path, capsys):
    assert replay.replay_main(str(tmp_path), print_summary=True) == 2
    assert "is a folder" in capsys.readouterr().err


def test_web_command_binds_localhost_only(tmp_path):
    cmd = replay.viewer_command(tmp_path / "x.rrd", web=True, port=9191, grpc_port=9877)
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    assert cmd[cmd.index("--web-viewer-port") + 1] == "9191" and cmd[cmd.index("--port") + 1] == "9877"
    assert "--serve-web" in cmd and "0.0.0.0" not in cmd and cmd[-1].endswith("x.rrd")
    assert replay.web_address(9191, 9877).startswith("http://127.0.0.1:9191/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9877")
    native = replay.viewer_command(tmp_path / "x.rrd")
    assert "--serve-web" not in native and Path(native[-1]).name == "x.rrd"
    with pytest.raises(ValueError):
        replay.viewer_command("x.rrd", web=True, port=70000)


def _belief_writer(env, extras):
    log = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario="case_a")
    log = dataclasses.replace(log, extras={f"ego/{k}": v for k, v in extras(log.steps).items()})
    return log


@pytest.mark.parametrize("case", ["p_only", "orders_differ"])
def test_belief_panel_is_a_list_of_series(env, tmp_path, case):
    """P(malicious) alone is one line; orders that differ from it are lines of their own after it."""
    def extras(n):
        p = [0.88 + 0.11 * k / n for k in range(n)]  # the 0.88-0.99
        out = {"p_malicious": p}
        if case == "orders_differ":
            out["beliefs"] = [np.array([0.5, 0.3]) for _ in range(n)]
        return out
    log = _belief_writer(env, extras)
    data = R.read_recording(R.record_episode(log, env.world, tmp_path / "b.rrd"))
    belief = data["plots/belief/ego"]
    names = ["P(malicious)"] + (["order 1", "order 2"] if case == "orders_differ" else [])
    assert R.style_of(belief, "SeriesLines:names") == names
    np.testing.assert_allclose(_scalars(belief)[:, 0], log.extras["ego/p_malicious"])
    assert not any(k.startswith("plots/belief/ego/") for k in data)


def test_map_view_frames_the_conflict_point(env, tmp_path):
    """The blueprint's map view: 30 m either side of the conflict point (screen coordinates, y down)."""
    x_range, y_range = R.map_view_range(env.world)
    cx, cy = env.world.conflict_xy
    assert x_range == [cx - 30.0, cx + 30.0] and y_range == [-cy - 30.0, -cy + 30.0]
    from aseq_marl.recording.writer import EpisodeWriter
    log = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario="case_a")
    w = EpisodeWriter(None, log, env.world, env.world.accelerations, trail_steps=5, ttc_cap_s=10.0, events=(),
                      bimatrix_table=False)
    views = []

    def walk(node):
        views.append(node)
        if isinstance(getattr(node, "contents", None), (list, tuple)):  # a container (a view's contents is a query)
            for sub in node.contents:
                walk(sub)
    walk(w.blueprint().root_container)
    (map_view,) = [v for v in views if getattr(v, "name", None) == "map"]
    bounds = map_view.properties["VisualBounds2D"].range.as_arrow_array().to_pylist()
    assert bounds == [{"x_range": x_range, "y_range": y_range}]


UUID = r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}"


def _blueprint_content(path) -> list:
    """The blueprint store of a file: (entity, static, {component: values}) per chunk, sorted
    (row and chunk ids, the views' and containers' random ids and the ``log_time`` timeline left
    out: they differ between any two blueprints)."""
    reader = rr.chunk.RrdReader(str(path))
    (store,) = reader.blueprints()
    out = []
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        kinds = {f.name: (f.metadata or {}).get(b"rerun:kind", b"").decode() for f in rb.schema}
        comps = {n: decode_column(rb.column(n)) for n, k in kinds.items()
                 if (k == "data" and n != "ViewportBlueprint:root_container")  # a container id, as bytes
                 or (k == "index" and n != "log_time")}
        out.append(re.sub(UUID, "<id>", repr((chunk.entity_path, chunk.is_static, sorted(comps.items())))))
    return sorted(out)


def test_cached_blueprint_equals_rerun_send_blueprint(env, tmp_path, crash):
    """Every file gets the blueprint rerun's own ``send_blueprint`` writes (the cached chunks of its
    layout, sent twice here to check that the cache is not drained by a send), and the two layouts
    of a file with and without the ASEQ diagnostics differ."""
    from aseq_marl.recording import writer as W
    log = crash[0]
    first, second = (R.record_episode(log, env.world, tmp_path / f"cached{i}.rrd") for i in range(2))
    w = EpisodeWriter(None, log, env.world, env.world.accelerations, trail_steps=R.TRAIL_STEPS,
                      ttc_cap_s=R.TTC_PLOT_CAP_S, events=(), bimatrix_table=False)
    w.entities = {k: 0 for k in crash[2]}
    assert w.layout() in W._BLUEPRINT_CHUNKS
    ref_path = tmp_path / "reference.rrd"
    rec = rr.RecordingStream("aseq_marl")
    rec.save(ref_path)
    rec.send_blueprint(w.blueprint(), make_active=True, make_default=True)
    rec.disconnect()
    reference = _blueprint_content(ref_path)
    assert len(reference) > 20
    assert _blueprint_content(first) == reference and _blueprint_content(second) == reference
    plain = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario=SCENARIO)
    assert _blueprint_content(R.record_episode(plain, env.world, tmp_path / "plain.rrd")) != reference


def test_shared_static_chunks_in_every_file(env, tmp_path, crash):
    """The map is cut into a chunk once per process and re-sent to every file (the styles, in
    every row, are memoised columns): a second file holds the same static data and styles as the
    first, and a file of another layout too."""
    log = crash[0]
    a, b = (R.read_recording(R.record_episode(log, env.world, tmp_path / f"s{i}.rrd")) for i in range(2))
    plain = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario=SCENARIO)
    c = R.read_recording(R.record_episode(plain, env.world, tmp_path / "plain.rrd"))
    statics = {k for k, v in a.items() if v.static and not k.startswith("__")}
    assert statics == {"world/map", "game/ego/actions", "meta"}
    for k in statics - {"meta"}:
        assert repr(b[k].static) == repr(a[k].static), k
    assert repr(c["world/map"].static) == repr(a["world/map"].static)
    for k, comp in (("plots/speed", "SeriesLines:names"), ("plots/weights", "SeriesLines:colors"),
                    ("world/ego", "LineStrips2D:colors"), ("q_values/ego", "BarChart:abscissa")):
        assert repr(R.style_of(b[k], comp)) == repr(R.style_of(a[k], comp)), k
        if k in c:
            assert repr(R.style_of(c[k], comp)) == repr(R.style_of(a[k], comp)), k
    assert a["meta"].static["steps"] == [log.steps] and c["meta"].static["steps"] == [plain.steps]


def test_shared_blueprint_is_one_rbl_per_layout_named_in_meta(env, tmp_path, crash):
    """``blueprint="shared"`` (what ``aseq eval --record`` writes): the files carry no blueprint,
    the folder one ``.rbl`` per layout holding the very blueprint an embedded file carries, and
    each file's ``meta`` names its own; ``aseq replay`` opens the two together."""
    log = crash[0]
    files = [R.record_episode(log, env.world, tmp_path / f"ep{i}.rrd", blueprint="shared") for i in range(3)]
    (rbl,) = tmp_path.glob("*.rbl")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([rbl.name] + [f.name for f in files])
    for f in files:
        assert rr.chunk.RrdReader(str(f)).blueprints() == []
        assert R.read_recording(f)["meta"].static["blueprint"] == [rbl.name]
        assert R.summarize_recording(f)["footer"]
    embedded = R.record_episode(log, env.world, tmp_path / "embedded" / "ep.rrd")
    assert _blueprint_content(rbl) == _blueprint_content(embedded)
    assert R.read_recording(embedded)["meta"].static["blueprint"] == ["embedded"]
    assert rr.chunk.RrdReader(str(R.record_episode(log, env.world, tmp_path / "none" / "ep.rrd",
                                                   blueprint=False))).blueprints() == []
    # another layout (no ASEQ diagnostics) in the same folder: a second .rbl, named by its own file
    plain = run_episode(env, {"ego": make_ego_policy("yielding", env.accelerations("ego"))}, scenario=SCENARIO)
    other = R.record_episode(plain, env.world, tmp_path / "plain.rrd", blueprint="shared")
    (name,) = R.read_recording(other)["meta"].static["blueprint"]
    assert name != rbl.name and sorted(p.name for p in tmp_path.glob("*.rbl")) == sorted([rbl.name, name])
    assert replay.shared_blueprint(files[0]) == rbl and replay.shared_blueprint(other) == tmp_path / name
    assert replay.viewer_command(files[0], blueprint=rbl)[-2:] == [str(files[0]), str(rbl)]
    assert replay.shared_blueprint(embedded) is None
    rbl.unlink()
    assert replay.shared_blueprint(files[0]) is None  # named but gone: the file opens alone


def test_shared_blueprint_name_is_the_same_in_every_process(env, crash):
    """The ``.rbl``'s name is a digest of the layout, not of Python's per-process hash: files of
    one layout written by several processes (sweep workers) share one blueprint file."""
    from aseq_marl.recording import writer as W
    w = EpisodeWriter(None, crash[0], env.world, env.world.accelerations, trail_steps=R.TRAIL_STEPS,
                      ttc_cap_s=R.TTC_PLOT_CAP_S, events=(), bimatrix_table=False)
    w.entities = {k: 0 for k in crash[2]}
    layout = w.layout()
    code = ("import sys; from aseq_marl.recording.writer import shared_blueprint_name as n; "
            f"print(n('aseq_marl', {layout!r}))")
    names = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                            env={"PYTHONHASHSEED": seed}).stdout.strip() for seed in ("1", "2")}
    assert names == {W.shared_blueprint_name("aseq_marl", layout)}
    assert W.shared_blueprint_name("a/b", layout).startswith("a_b-")  # never a path


def test_bad_blueprint_mode_is_refused(env, tmp_path, crash):
    with pytest.raises(ValueError, match="blueprint must be"):
        R.record_episode(crash[0], env.world, tmp_path / "x.rrd", blueprint="inline")
    assert list(tmp_path.iterdir()) == []


def test_blueprint_falls_back_to_rerun_send_blueprint(env, tmp_path, crash, monkeypatch):
    """Without a temporary folder for the cached blueprint (or with rerun bindings that differ),
    the file still gets the full blueprint, through rerun's own send_blueprint."""
    from aseq_marl.recording import writer as W

    def no_tmp(layout):
        raise OSError("no temporary folder")
    path = R.record_episode(crash[0], env.world, tmp_path / "cached.rrd")
    monkeypatch.setattr(W, "blueprint_chunks", no_tmp)
    fallback = R.record_episode(crash[0], env.world, tmp_path / "fallback.rrd")
    assert _blueprint_content(fallback) == _blueprint_content(path)
    assert R.summarize_recording(fallback)["footer"]
