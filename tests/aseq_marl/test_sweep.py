"""Sweeps (aseq_marl.sweep, ``aseq sweep``; issue #12): the file, the jobs, the
execution layer on both backends, aggregation and output."""

from __future__ import annotations

import json
import math
import time

import pytest

from aseq_marl import sweep as S
from aseq_marl.model.config import ConfigError

GARBAGE = bytes(range(256)) * 4

TINY = {
    "name": "tiny",
    "seeds": [0, 1],
    "suites": ["paper", "random:2:5"],
    "train": {"base": {"qlearning": {"episodes": 2, "validate_every": 0}, "suite": {"n": 3}},
              "grid": {"ablation": ["A", "B"]}},
    "eval": {"policies": ["constant"]},
}


def _square(x):
    return x * x


def _add(a, b):
    return a + b


def test_a_grid_over_a_field_without_effect_is_refused_naming_it():
    """qlearning.alpha is the constant schedule's step: swept under the default 'visits' schedule
    every job would train the same table."""
    grid = {"train": {**TINY["train"], "grid": {"qlearning.alpha": [0.1, 0.3]}}}
    with pytest.raises(S.SweepError, match=r"QLearningConfig\.alpha has no effect with alpha_schedule = 'visits'"):
        S.parse_sweep({**TINY, **grid})
    base = {"qlearning": {"episodes": 2, "validate_every": 0, "alpha_schedule": "constant"}}
    sw = S.parse_sweep({**TINY, "train": {"base": base, "grid": {"qlearning.alpha": [0.1, 0.3]}}})
    assert [c["qlearning"]["alpha"] for c in sw["train"]["configs"]] == [0.1, 0.3]


def test_grid_points_are_the_product_in_file_order():
    assert S.grid_points({}) == [{}]
    pts = S.grid_points({"a": [1, 2], "b.c": ["x", "y", "z"]})
    assert len(pts) == 6 and pts[0] == {"a": 1, "b.c": "x"} and pts[1] == {"a": 1, "b.c": "y"}


def test_parse_resolves_every_config_and_makes_seeded_jobs(tmp_path):
    sw = S.parse_sweep({**TINY, "train": {**TINY["train"], "grid": {"ablation": ["A"], "qlearning.alpha_min": [0.01, 0.03]}}})
    cfgs = sw["train"]["configs"]
    assert [c["qlearning"]["alpha_min"] for c in cfgs] == [0.01, 0.03]
    assert all(c["qlearning"]["episodes"] == 2 and c["suite"]["n"] == 3 for c in cfgs)  # base merged, not replaced
    assert cfgs[0]["qlearning"]["gamma"] == S.parse_sweep(TINY)["train"]["configs"][0]["qlearning"]["gamma"]
    jobs = S.make_jobs(sw, tmp_path)
    assert [j["index"] for j in jobs] == list(range(len(jobs))) and len(jobs) == (2 + 1) * 2
    assert [(j["kind"], j["seed"]) for j in jobs][:2] == [("train", 0), ("train", 1)]
    assert jobs[-1] == {**jobs[-1], "kind": "eval", "policy": "constant", "seed": 1, "eval_seed": 1}
    assert jobs[0]["run_dir"].startswith(str(tmp_path / "runs"))
    json.dumps(jobs)  # plain data, picklable for every backend


@pytest.mark.parametrize("bad, match", [
    ({"seeds": []}, "seeds"),
    ({"seeds": [0, 0]}, "duplicates"),
    ({"seeds": [1.5]}, "seeds"),
    ({"suites": ["random:x:1"]}, "integers"),
    ({"suites": ["no_such_suite"]}, "does not exist"),
    ({"colour": 1}, "unknown sweep key 'colour'"),
    ({"name": "../evil"}, "name"),
    ({"train": {"grid": {"qlearning.alpha": [-1.0]}}}, "alpha"),
    ({"train": {"grid": {"qlearning.nope": [1]}}}, "nope"),
    ({"train": {"grid": {"ablation": []}}}, "non-empty list"),
    ({"train": None, "eval": None}, "needs a 'train' table"),
    ({"eval": {"policies": ["no_such_policy"]}}, "eval.policies': unknown policy 'no_such_policy'"),
    ({"eval": {"policies": ["/"]}}, "eval.policies': --policy '/' is a folder without checkpoint.npz"),
])
def test_bad_sweeps_fail_early_naming_the_key(bad, match):
    data = {**TINY, **bad}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises((ConfigError, FileNotFoundError, ValueError), match=match):
        S.parse_sweep(data)


def test_load_sweep_reads_toml_and_json(tmp_path):
    (tmp_path / "s.toml").write_text('name = "t"\nseeds = [3]\n[eval]\npolicies = ["constant"]\n')
    assert S.load_sweep(tmp_path / "s.toml")["seeds"] == [3]
    (tmp_path / "s.json").write_text(json.dumps({"eval": {"policies": ["oracle"]}}))
    assert S.load_sweep(tmp_path / "s.json")["eval"]["policies"] == ["oracle"]
    (tmp_path / "bad.toml").write_text("name = ")
    with pytest.raises(S.SweepError, match="cannot parse"):
        S.load_sweep(tmp_path / "bad.toml")
    with pytest.raises(FileNotFoundError):
        S.load_sweep(tmp_path / "none.toml")


def test_run_jobs_keeps_job_order_on_the_pool():
    assert S.run_jobs([3, 1, 2], _square, workers=1) == [9, 1, 4]
    assert S.run_jobs(list(range(7)), _square, workers=2) == [k * k for k in range(7)]
    assert S.run_jobs([(_add, (1, 2)), (_add, (3, 4))], S.apply_args, workers=1) == [3, 7]
    assert S.run_jobs([], _square) == []
    with pytest.raises(S.SweepError, match="backend"):
        S.run_jobs([1], _square, backend="dask")
    with pytest.raises(S.SweepError, match="workers"):
        S.run_jobs([1], _square, workers=0)
    with pytest.raises(S.SweepError, match="address"):
        S.run_jobs([1], _square, address="auto")


def test_aggregate_mean_ci_over_seeds_in_job_order():
    rows = lambda v: [{"suite": "s", **{m: v for m in S.METRICS}}]  # noqa: E731
    res = [{"index": 1, "kind": "eval", "params": {"policy": "p"}, "seed": 1, "rows": rows(3.0)},
           {"index": 0, "kind": "eval", "params": {"policy": "p"}, "seed": 0, "rows": rows(1.0)},
           {"index": 2, "kind": "eval", "params": {"policy": "q"}, "seed": 0, "rows": rows(math.nan)}]
    table = S.aggregate(res)
    assert [r["param.policy"] for r in table] == ["p", "q"]
    p = table[0]
    assert p["n_seeds"] == 2 and p["collision_rate.mean"] == 2.0
    assert p["collision_rate.ci95"] == pytest.approx(12.706 * math.sqrt(2) / math.sqrt(2), rel=1e-3)
    assert table[1]["crossing_time_s.mean"] is None and table[1]["crossing_time_s.n"] == 0
    assert S.aggregate(list(reversed(res))) == table  # scheduling does not matter
    md = S.table_markdown(table)
    assert "| eval | p | s | 2 | 2.000 ± 12.706" in md and "n/a" in md
    assert S.table_csv(table).splitlines()[0].startswith("kind,param.policy,suite,n_seeds")


def test_sweep_writes_its_folder_and_refuses_a_used_one(tmp_path):
    sw = {**TINY, "train": None}
    sw = {k: v for k, v in sw.items() if v is not None}
    res = S.run_sweep(sw, out=tmp_path / "o", workers=1)
    files = {p.name for p in (tmp_path / "o").iterdir()}
    assert {"sweep.json", "results.csv", "results.md", "results.json", "jobs.json", "run.json"} <= files
    assert json.loads((tmp_path / "o" / "results.json").read_text()) == res["table"]
    assert json.loads((tmp_path / "o" / "sweep.json").read_text()) == S.parse_sweep(sw)
    assert len(res["table"]) == 2 and all(r["n_seeds"] == 2 for r in res["table"])
    with pytest.raises(S.SweepError, match="not empty"):
        S.run_sweep(sw, out=tmp_path / "o", workers=1)


@pytest.mark.slow
def test_same_sweep_same_table_on_one_and_two_workers(tmp_path):
    one = S.run_sweep(TINY, workers=1)["table"]
    two = S.run_sweep(TINY, workers=2)["table"]
    assert one == two and len(one) == (2 + 1) * 2


def test_same_sweep_same_table_on_the_pool_and_on_ray(tmp_path):
    pytest.importorskip("ray")
    local = S.run_sweep(TINY, out=tmp_path / "local", workers=1)
    ray = S.run_sweep(TINY, out=tmp_path / "ray", backend="ray", workers=2)
    assert ray["run"]["backend"] == "ray"
    assert local["table"] == ray["table"]
    assert (tmp_path / "local" / "results.json").read_text() == (tmp_path / "ray" / "results.json").read_text()
    import ray as ray_mod
    assert not ray_mod.is_initialized()  # the local instance was shut down


def test_cli_sweep(tmp_path, capsys):
    from aseq_marl.cli import main
    f = tmp_path / "s.toml"
    f.write_text('name = "cli"\nseeds = [0]\nsuites = ["random:2:1"]\n[eval]\npolicies = ["constant", "yielding"]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "| eval | constant | random:2:1 | 1 |" in out and "2 jobs on local" in out
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2


def test_the_documented_example_sweep_parses():
    from pathlib import Path
    sw = S.load_sweep(Path(__file__).resolve().parents[2] / "docs" / "sweep_example.toml")
    assert len(S.make_jobs(sw)) == 2 * 2 * 3 + 2 * 3


def test_cli_help_lists_sweep_and_bench(capsys):
    from aseq_marl.cli import main
    for argv in (["--help"], ["sweep", "--help"], ["bench", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    out = capsys.readouterr().out
    assert "sweep" in out and "--backend" in out and "--address" in out and "--json" in out


def test_an_enormous_grid_fails_before_it_is_expanded():
    grid = {f"qlearning.{k}": [0.1 * (i + 1) for i in range(9)]
            for k in ("alpha", "gamma", "epsilon_start", "epsilon_end", "trace_lambda", "alpha_min", "alpha_power")}
    t0 = time.perf_counter()
    with pytest.raises(S.SweepError, match="expands to 9565938 jobs"):  # 9^7 points x 2 seeds, never built
        S.parse_sweep({**TINY, "train": {"grid": grid}})
    assert time.perf_counter() - t0 < 5


@pytest.mark.parametrize("name,data,match", [("s.toml", GARBAGE, "cannot parse"),
                                             ("s.json", "[" * 100_000 + "]" * 100_000, "nested too deeply"),
                                             ("d", None, "is a folder")])
def test_load_sweep_names_the_file_it_cannot_read(tmp_path, name, data, match):
    p = tmp_path / name
    if data is None:
        p.mkdir()
    else:
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    with pytest.raises(S.SweepError, match=match) as exc:
        S.load_sweep(p)
    assert str(p) in str(exc.value)


def test_a_bad_policy_writes_no_sweep_folder(tmp_path, capsys):
    from aseq_marl.cli import main
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"seeds": [0], "suites": ["random:1:1"], "eval": {"policies": ["no_such_policy"]}}))
    assert main(["sweep", str(f), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 2
    assert capsys.readouterr().err.count("\n") == 1 and not (tmp_path / "out").exists()
    (tmp_path / "file").write_text("x")
    f.write_text(json.dumps({"seeds": [0], "suites": ["random:1:1"], "eval": {"policies": ["constant"]}}))
    assert main(["sweep", str(f), "--out", str(tmp_path / "file" / "out"), "--workers", "1", "--quiet"]) == 2
    assert "its parent" in capsys.readouterr().err


@pytest.mark.parametrize("name,text,key", [("s.toml", 'name = "a"\nname = "b"\nseeds = [0]\n', "name"),
                                           ("s.json", '{"seeds": [0], "seeds": [1]}', "seeds")])
def test_a_sweep_file_that_repeats_a_key_is_refused_naming_it(tmp_path, name, text, key):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(S.SweepError, match=rf"{name}: duplicate key '{key}'"):
        S.load_sweep(path)


def test_a_special_sweep_file_is_refused_unread(tmp_path):
    import os
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    with pytest.raises(S.SweepError, match=r"sweep file '.*s\.toml' is a FIFO"):
        S.load_sweep(fifo)
