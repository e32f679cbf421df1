"""The ToM model cache (issue 12): a user cache folder keyed by a content hash, verified
on load, refitted when unusable, never the current folder."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from aseq_marl import tom_fit as tom
from aseq_marl.tom_fit import CACHE_ENV, cache_root

EP, SEED = 20, 5  # a tiny history: fits in about a second


@pytest.fixture(autouse=True)
def fresh_memo():
    tom._MEMO.clear()
    yield
    tom._MEMO.clear()


def test_cache_root_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "mine"))
    assert cache_root() == tmp_path / "mine"
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "aseq-marl"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_root() == tmp_path / "home" / ".cache" / "aseq-marl"


def test_default_model_never_touches_the_current_folder(monkeypatch, tmp_path):
    cwd, cache = tmp_path / "cwd", tmp_path / "cache"
    cwd.mkdir()
    planted = cwd / "logs" / "tom"
    planted.mkdir(parents=True)
    for name in ("tom_default_x.json",):
        (planted / name).write_text("{}")
    monkeypatch.chdir(cwd)
    monkeypatch.setenv(CACHE_ENV, str(cache))
    m = tom.default_model(episodes=EP, seed=SEED)
    assert sorted(p.name for p in planted.iterdir()) == ["tom_default_x.json"]
    assert sorted(p.relative_to(cwd).as_posix() for p in cwd.rglob("*")) == ["logs", "logs/tom", "logs/tom/tom_default_x.json"]
    files = sorted(p.name for p in (cache / "tom").iterdir())
    assert len(files) == 2 and files[0].endswith(".json") and files[1].endswith(".sha256")
    assert m.metadata["cache_key"] and files[0].startswith("tom_default_" + m.metadata["cache_key"][:16])


def test_an_edited_cache_file_is_refitted(tmp_path):
    m1 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    path = next(tmp_path.glob("tom_default_*.json"))
    doc = json.loads(path.read_text())
    doc["metadata"]["n_rows"] = -1  # still a valid model file, but not the one the checksum names
    path.write_text(json.dumps(doc))
    tom._MEMO.clear()
    m2 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    assert m2.to_dict() == m1.to_dict()
    assert json.loads(path.read_text())["metadata"]["n_rows"] == m1.metadata["n_rows"]  # rewritten


def test_a_file_with_a_matching_checksum_but_another_key_is_refitted(tmp_path):
    m1 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    path = next(tmp_path.glob("tom_default_*.json"))
    doc = json.loads(path.read_text())
    doc["metadata"]["cache_key"] = "0" * 64
    path.write_text(json.dumps(doc))
    import hashlib
    path.with_suffix(".sha256").write_text(hashlib.sha256(path.read_bytes()).hexdigest())
    tom._MEMO.clear()
    m2 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    assert m2.metadata["cache_key"] == m1.metadata["cache_key"]


def test_an_unwritable_cache_falls_back_to_memory(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = tom.default_model(tmp_path / "file" / "tom", episodes=EP, seed=SEED)
    assert any("not writable" in str(w.message) for w in caught)
    ref = tom.default_model(tmp_path / "ok", episodes=EP, seed=SEED)
    assert np.array_equal(m.llr, ref.llr)


def test_a_cache_hit_is_the_same_model_without_a_refit(tmp_path, monkeypatch):
    from aseq_marl import tom_fit as default
    m1 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    tom._MEMO.clear()

    def no_fit(*a, **k):
        raise AssertionError("refitted although the cache is valid")
    monkeypatch.setattr(default, "fit", no_fit)
    m2 = tom.default_model(tmp_path, episodes=EP, seed=SEED)
    assert m2.to_dict() == m1.to_dict()


def test_training_case_c_writes_nothing_into_the_current_folder(monkeypatch, tmp_path):
    """A read-only checkout works: nothing but the run folder and the user cache is written."""
    from agents.aseq_agent import AgentConfig
    from aseq_marl.training import train
    from envs.scenarios import load_scenarios
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    cfg = AgentConfig(ablation="C")
    cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=2, validate_every=0))
    train(cfg, seed=0, out_dir=tmp_path / "run", progress=False, scenarios=load_scenarios("paper")[:1])
    assert list(cwd.iterdir()) == []
    assert (tmp_path / "run" / "train_summary.json").is_file()


def test_the_cache_key_holds_the_default_world(monkeypatch, tmp_path):
    """A model fitted on history from another default world (e.g. the instant actuator) is not
    the cached one: the key holds the env config the history is simulated in."""
    from aseq_marl.model.config import EnvConfig
    tom.default_model(tmp_path, episodes=20, seed=3)
    before = {p.name for p in tmp_path.glob("tom_default_*.json")}
    w = EnvConfig().world
    other = EnvConfig().replace(world=w.replace(ego=w.ego.replace(jerk_limit_mps3=None)))
    monkeypatch.setattr(tom, "EnvConfig", lambda: other)
    tom._MEMO.clear()
    tom.default_model(tmp_path, episodes=20, seed=3)
    after = {p.name for p in tmp_path.glob("tom_default_*.json")}
    assert len(before) == 1 and len(after) == 2
