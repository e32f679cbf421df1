"""The main job's pipeline (`aseq reproduce`) end to end on tiny budgets."""

from aseq_marl.experiments import BEHAVIOUR_SUITE_SEEDS, behaviour_suites, reproduce


def test_behaviour_suites_are_seeded_and_single_behaviour():
    a, b = behaviour_suites(5), behaviour_suites(5)
    assert list(a) == list(BEHAVIOUR_SUITE_SEEDS)
    for name, suite in a.items():
        assert {sc.target.behavior for sc in suite} == {name}
        assert [sc.name for sc in suite] == [sc.name for sc in b[name]]
        assert [sc.target.speed_mps for sc in suite] == [sc.target.speed_mps for sc in b[name]]


def test_reproduce_writes_a_report_with_every_section(tmp_path):
    report = reproduce(out_root=tmp_path, seeds=1, episodes=3, random_eval=2, workers=1)
    text = report.read_text()
    for section in ("## Claims", "## Comparative table", "## Other target behaviours", "## Figures",
                    "## Training", "## Per-scenario results"):
        assert section in text
    assert text.count("| A | 0 | case_") == 5  # every paper case for every ablation
    for fig in ("speed_case_a.png", "speed_case_d.png", "distance_case_d.png", "decision_1p5s.png"):
        assert (report.parent / fig).stat().st_size > 0
    for ab in "ABC":
        assert (report.parent / f"train_{ab}_seed0" / "checkpoint.npz").is_file()
    assert (report.parent / "config.json").is_file()
