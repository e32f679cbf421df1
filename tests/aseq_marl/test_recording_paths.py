"""Recordings stay inside their folder (issue 12: ``aseq eval --record DIR`` wrote outside DIR)."""

from __future__ import annotations

import os

import pytest

from aseq_marl.cli import main
from aseq_marl.recording.recorder import RecordingPathError, recording_path
from envs.scenarios import EgoInit, Scenario, TargetInit


@pytest.mark.parametrize("name", ["../x/evil", "/abs/path/owned", "a/b", "a\\b", "..", ".", "", "nul\x00",
                                  "line\nbreak"])
def test_names_that_leave_the_folder_are_refused(tmp_path, name):
    with pytest.raises(RecordingPathError):
        recording_path(tmp_path, name)


def test_plain_names_stay_inside(tmp_path):
    assert recording_path(tmp_path, "case_a") == tmp_path / "case_a.rrd"
    assert recording_path(tmp_path / "new", "episode_000010_rand_0001").parent == tmp_path / "new"


@pytest.mark.skipif(not hasattr(os, "symlink"), reason="no symbolic links")
def test_a_symbolic_link_out_of_the_folder_is_refused(tmp_path):
    rec, outside = tmp_path / "rec", tmp_path / "outside"
    rec.mkdir()
    outside.mkdir()
    (rec / "case_a.rrd").symlink_to(outside / "owned.rrd")
    with pytest.raises(RecordingPathError, match="outside"):
        recording_path(rec, "case_a")


def _toml(name: str) -> str:
    return (f'[[scenario]]\nname = "{name}"\nego = {{ distance_to_conflict_m = 40.0, speed_mps = 10.0 }}\n'
            f'target = {{ distance_to_conflict_m = 52.8, speed_mps = 13.2, behavior = "lawful" }}\n')


@pytest.mark.parametrize("name", ["../x/evil", "/abs/path/owned"])
def test_eval_record_refuses_traversal_and_writes_nothing(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evil.toml").write_text(_toml(name))
    rc = main(["eval", "--policy", "constant", "--scenarios", "evil.toml", "--record", "rec", "--no-oracle",
               "--out", "out.json"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "field 'name'" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evil.toml"]


def test_a_hand_built_scenario_cannot_escape_either(tmp_path):
    """A Scenario made in code gets the loader's name check when it is built; defence in depth:
    one whose name was changed around that check still cannot write outside the folder."""
    from aseq_marl.experiments import run_suite
    from envs.scenarios import ScenarioError
    with pytest.raises(ScenarioError, match="must not contain path separators"):
        Scenario("../escaped", EgoInit(40.0, 10.0), TargetInit(52.8, 13.2, behavior="lawful"))
    sc = Scenario("fine", EgoInit(40.0, 10.0), TargetInit(52.8, 13.2, behavior="lawful"))
    object.__setattr__(sc, "name", "../escaped")
    with pytest.raises(RecordingPathError, match="separator"):
        run_suite("constant", [sc], record_dir=tmp_path / "rec")
    assert not (tmp_path / "escaped.rrd").exists()
