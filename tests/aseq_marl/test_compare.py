"""aseq compare: an ASEQ table and a torchrl baseline on the same scenarios, the oracle as a row."""

from __future__ import annotations

import json

from aseq_marl.cli import main


def test_compare_writes_the_table_and_the_figure(tmp_path, capsys):
    aseq = tmp_path / "aseq"
    assert main(["train", "--out", str(aseq), "--ablation", "B", "--episodes", "5", "--quiet"]) == 0
    dqn = tmp_path / "dqn"
    assert main(["baselines", "train", "--algo", "dqn", "--frames", "300", "--out", str(dqn), "--quiet"]) == 0
    out = tmp_path / "cmp"
    assert main(["compare", "--run", f"ASEQ={aseq}", "--run", f"DQN={dqn}", "--out", str(out),
                 "--n-malicious", "3", "--n-other", "2", "--quiet"]) == 0
    report = (out / "report.md").read_text()
    for name in ("| ASEQ | 1 |", "| DQN | 1 |", "| oracle | 1 |", "7.208 / 0.275"):
        assert name in report
    res = json.loads((out / "results.json").read_text())
    assert res["oracle"]["suites"]["malicious"][0]["collisions"] == 0  # the oracle never collides
    assert res["oracle"]["suites"]["malicious"][0]["ratio_to_oracle"]["mean"] == 1.0
    assert res["DQN"]["suites"]["deceptive"][0]["episodes"] == 2
    assert (out / "speed_case_c.png").stat().st_size > 1000
    capsys.readouterr()
    assert main(["compare", "--run", "nonsense", "--out", str(tmp_path / "x")]) == 2
    assert "NAME=RUN_DIR" in capsys.readouterr().err


def test_a_run_that_does_not_load_fails_before_the_oracle_plays_or_a_file_is_written(tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "checkpoint.npz").write_bytes(b"not a zip")
    out = tmp_path / "cmp"
    assert main(["compare", "--run", f"ASEQ={bad}", "--out", str(out), "--n-malicious", "1", "--n-other", "1",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoint.npz" in err and not out.exists()
