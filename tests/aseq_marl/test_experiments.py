"""The main job's pipeline (`aseq reproduce`) end to end on tiny budgets."""

import json

import pytest

from agents.baselines.common import MARKER, SCHEMA, BaselineCheckpointError
from aseq_marl.experiments import (
    BEHAVIOUR_SUITE_SEEDS,
    WIDE_SUITE_SEEDS,
    behaviour_suites,
    check_policy_spec,
    evaluate_policy,
    reproduce,
    wide_suites,
)
from aseq_marl.runs import RunError
from envs.scenarios import load_scenarios


def test_behaviour_suites_are_seeded_and_single_behaviour():
    a, b = behaviour_suites(5), behaviour_suites(5)
    assert list(a) == list(BEHAVIOUR_SUITE_SEEDS)
    for name, suite in a.items():
        assert {sc.target.behavior for sc in suite} == {name}
        assert [sc.name for sc in suite] == [sc.name for sc in b[name]]
        assert [sc.target.speed_mps for sc in suite] == [sc.target.speed_mps for sc in b[name]]


def test_wide_suites_are_the_specs_suites_and_apart_from_the_others():
    w = wide_suites(4, 3)
    assert list(w) == list(WIDE_SUITE_SEEDS) and len(w["malicious"]) == 4 and len(w["lawful"]) == 3
    for b, suite in w.items():  # what `aseq eval --scenarios wide:N:SEED:BEHAVIOUR` plays
        assert suite == load_scenarios(f"wide:{len(suite)}:{WIDE_SUITE_SEEDS[b]}:{b}")
        assert {sc.duration_s for sc in suite} == {15.0}
    assert not set(WIDE_SUITE_SEEDS.values()) & set(BEHAVIOUR_SUITE_SEEDS.values())


def test_reproduce_writes_a_report_with_every_section(tmp_path):
    report = reproduce(out_root=tmp_path, seeds=1, episodes=3, random_eval=2, workers=1, wide_eval=2)
    text = report.read_text()
    for section in ("## Claims", "## Comparative table", "## Safety, time and comfort per suite",
                    "## Variation over seeds", "## Figures", "## Training", "## Per-scenario results"):
        assert section in text
    # every suite of the full ASEQ, from the training distribution and beyond it
    for row in ("| training | malicious | 2 |", "| training | deceptive | 2 |", "| wide | malicious | 2 |",
                "| wide | aggressive | 2 |"):
        assert row in text
    assert "CPU-min" in text and "mean abs jerk" in text
    assert text.count("| A | 0 | case_") == 5  # every paper case for every ablation
    for fig in ("speed_case_a.png", "speed_case_d.png", "distance_case_d.png", "decision_1p5s.png"):
        assert (report.parent / fig).stat().st_size > 0
    for ab in "ABC":
        assert (report.parent / f"train_{ab}_seed0" / "checkpoint.npz").is_file()
    cfg = json.loads((report.parent / "config.json").read_text())
    assert cfg["wide_eval"] == 2 and cfg["environment"]["libraries"]["numpy"] and cfg["environment"]["platform"]


def test_check_policy_spec_accepts_a_baseline_run_folder(tmp_path):
    (tmp_path / MARKER).write_text(json.dumps({"schema": SCHEMA, "algo": "dqn"}))
    assert check_policy_spec(str(tmp_path)) is None


@pytest.mark.parametrize("text", ["{oops", "[]", '{"schema": 999, "algo": "dqn"}'])
def test_check_policy_spec_names_a_bad_baseline_json(tmp_path, text):
    (tmp_path / MARKER).write_text(text)
    with pytest.raises(BaselineCheckpointError, match=MARKER):
        check_policy_spec(str(tmp_path))


def test_check_policy_spec_refuses_a_folder_that_is_no_run(tmp_path):
    with pytest.raises(RunError, match="without checkpoint.npz or baseline.json"):
        check_policy_spec(str(tmp_path))


def test_evaluate_policy_writes_no_episode_lines_when_the_policy_fails_to_load(tmp_path):
    out = tmp_path / "e.json"
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate_policy(str(tmp_path / "nope"), "random:2:1", out=out, oracle_ratio=False)
    assert not out.exists() and not out.with_suffix(".jsonl").exists()
    evaluate_policy("constant", "random:2:1", out=out, oracle_ratio=False)
    assert len(out.with_suffix(".jsonl").read_text().splitlines()) == 2


def test_the_episode_lines_hold_whole_lines_only_when_the_disk_fills(tmp_path):
    """A line the disk cannot hold is cut off again (the .jsonl is read line by line), and the
    error names the file."""
    import errno
    import os

    from aseq_marl.experiments import LineLog
    path = tmp_path / "e.jsonl"
    log = LineLog(path)
    assert not path.exists()  # opened at the first line
    log.write({"a": 1})
    real = log._f

    class HalfThenFull:
        def write(self, data):
            real.write(bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def fileno(self):
            return real.fileno()

    log._f = HalfThenFull()
    with pytest.raises(OSError) as e:
        log.write({"b": 2, "pad": "x" * 100})
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
    assert path.read_text() == '{"a": 1}\n'
    log._f = real
    log.write({"c": 3})  # space again: it goes on after the last whole line
    log.close()
    assert path.read_text() == '{"a": 1}\n{"c": 3}\n'
