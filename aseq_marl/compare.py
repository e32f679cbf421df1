"""``aseq compare``: every framework on the same scenarios, beside the paper's comparative table (SPEC §7).

Each framework is one or more trained run directories (one per seed): ASEQ
tables from ``aseq train``, torchrl baselines from ``aseq baselines train``;
the oracle is a row of its own. All are played greedily on

* the paper's cases (the paper's table is its case C; Fig. 13's speed curves too), and
* seeded random suites: ``n_malicious`` malicious scenarios and ``n_other`` of
  each other behaviour (lawful, aggressive, deceptive), drawn apart from the
  training suites.

The report (``report.md``, ``results.json``, ``speed_case_c.png``) gives, per
framework, the four metrics of the paper on case C as mean ± 95 % CI over its
seeds, and on the random suites the collision and time-out rates and the
crossing time relative to the oracle's (per episode where both cross).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from aseq_marl.experiments import PAPER_TABLE, fmt_mean_ci, run_suite, speed_figure
from aseq_marl.metrics import mean_ci
from aseq_marl.model.files import atomic_write_text
from envs.scenarios import EVAL_SUITE_SEED, load_scenarios, random_suite

OTHER_BEHAVIOURS = ("lawful", "aggressive", "deceptive")


def suites(n_malicious: int, n_other: int, seed: int = EVAL_SUITE_SEED) -> dict[str, list]:
    """The evaluation suites, seeded: the paper's cases and one random suite per behaviour."""
    out = {"paper": load_scenarios("paper"),
           "malicious": random_suite(n_malicious, seed, behaviors={"malicious": 1.0}, prefix="cmp_mal")}
    for k, b in enumerate(OTHER_BEHAVIOURS):
        out[b] = random_suite(n_other, seed + 101 * (k + 1), behaviors={b: 1.0}, prefix=f"cmp_{b[:3]}")
    return out


def _row(metrics, oracle) -> dict:
    """Rates and the oracle ratio of one policy's episodes on one suite."""
    n = len(metrics)
    coll = sum(m.collided for m in metrics)
    tout = sum(m.crossing_time_s is None and not m.collided for m in metrics)
    ratios = [m.crossing_time_s / o.crossing_time_s for m, o in zip(metrics, oracle)
              if m.crossing_time_s and o.crossing_time_s]
    mean, ci, k = mean_ci(ratios)
    return {"episodes": n, "collisions": coll, "timeouts": tout, "collision_rate": coll / max(n, 1),
            "timeout_rate": tout / max(n, 1), "ratio_to_oracle": {"mean": mean, "ci95": ci, "n": k}}


OUTPUT_FILES = ("report.md", "results.json", "speed_case_c.png")
"""What :func:`compare` writes in its folder (``aseq compare --out`` checks them before any work)."""


def compare(frameworks: dict[str, list[str]], out_dir: str | Path, *, n_malicious: int = 200, n_other: int = 100,
            seed: int = 0, progress: bool = True, env_config=None) -> Path:
    """Evaluate ``frameworks`` (name -> run directories, one per seed) and the oracle; write the report.
    ``env_config`` is the env every episode plays in (default: the intersection), e.g. the roundabout's."""
    from aseq_marl.experiments import check_policy_spec, make_policy
    from envs.intersection import IntersectionEnv
    for dirs in frameworks.values():  # every run loads before the oracle plays or a file is written
        for d in dirs:
            check_policy_spec(str(d))
            make_policy(str(d), IntersectionEnv(scenarios="paper", config=env_config))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sts = suites(n_malicious, n_other)
    label = (lambda s: s) if progress else (lambda s: None)
    oracle = {name: run_suite("oracle", sc, seed, progress=label(f"oracle {name}"), env_config=env_config)[1]
              for name, sc in sts.items()}
    results: dict[str, dict] = {"oracle": {"runs": ["oracle"], "suites": {}, "case_c": []}}
    case_c_logs: dict[str, list] = {}
    for name, dirs in frameworks.items():
        res = {"runs": list(dirs), "suites": {}, "case_c": []}
        for d in dirs:
            for sname, sc in sts.items():
                logs, metrics = run_suite(str(d), sc, seed, progress=label(f"{name} {Path(d).name} {sname}"),
                                          env_config=env_config)
                res["suites"].setdefault(sname, []).append(_row(metrics, oracle[sname]))
                if sname == "paper":
                    res["case_c"].append(next(m for m in metrics if m.name == "case_c").to_dict())
                    case_c_logs.setdefault(name, []).append(next(lg for lg in logs if lg.scenario == "case_c"))
        results[name] = res
    for sname in sts:
        results["oracle"]["suites"][sname] = [_row(oracle[sname], oracle[sname])]
    results["oracle"]["case_c"] = [next(m for m in oracle["paper"] if m.name == "case_c").to_dict()]
    env_logs, _ = run_suite("oracle", [s for s in sts["paper"] if s.name == "case_c"], seed, env_config=env_config)
    case_c_logs["oracle"] = env_logs
    speed_figure(out / "speed_case_c.png", case_c_logs, "Case C: ego speed of every framework (paper Fig. 13)")
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=float))
    atomic_write_text(out / "report.md", _report(results, sts, n_malicious, n_other))
    return out / "report.md"


def _case_c_cell(rows: list[dict], key: str) -> str:
    if key == "min_distance_m":
        hits = sum(r["collided"] for r in rows)
        vals = [r[key] for r in rows if not r["collided"] and r[key] is not None]
        mean, ci, _ = mean_ci(vals)
        text = fmt_mean_ci(mean, ci) if vals else ""
        return (text + (f" ({hits}/{len(rows)} Hit)" if hits else "")).strip() or "Hit"
    mean, ci, _ = mean_ci([r[key] for r in rows if r[key] is not None])
    return fmt_mean_ci(mean, ci)


def _rate_cell(rows: list[dict], key: str) -> str:
    mean, ci, _ = mean_ci([r[key] for r in rows])
    return fmt_mean_ci(100 * mean, None if ci is None or math.isnan(ci) else 100 * ci, 1) + " %"


def _ratio_cell(rows: list[dict]) -> str:
    vals = [r["ratio_to_oracle"]["mean"] for r in rows if r["ratio_to_oracle"]["n"]]
    mean, ci, _ = mean_ci(vals)
    return fmt_mean_ci(mean, ci)


def _report(results: dict, sts: dict, n_malicious: int, n_other: int) -> str:
    lines = ["# Comparative evaluation (SPEC §7)", "",
             "Every framework greedy on the same scenarios; cells are mean ± 95 % CI over the framework's "
             "seeds (the runs listed). Crossing time, minimum speed, comfort index (RMS jerk, m/s³) and "
             "minimum distance are the paper's four metrics on **case C**; the paper's own figures "
             "(Prescan/Simulink) are beside them.", "",
             "Beside the comfort index: the mean absolute jerk (m/s³) and the peak acceleration change "
             "per step of 0.1 s (m/s²), other common comfort definitions.", "",
             "| framework | seeds | crossing time (s) | min speed (m/s) | comfort index | min distance (m) | "
             "mean abs jerk | peak Δa | paper: time / min speed / comfort / distance |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        rows = res["case_c"]
        paper = PAPER_TABLE.get(name.upper())
        ptxt = " / ".join(str(x) for x in paper) if paper else "–"
        lines.append(f"| {name} | {len(res['runs'])} | {_case_c_cell(rows, 'crossing_time_s')} | "
                     f"{_case_c_cell(rows, 'min_speed_mps')} | {_case_c_cell(rows, 'comfort_index')} | "
                     f"{_case_c_cell(rows, 'min_distance_m')} | {_case_c_cell(rows, 'mean_abs_jerk_mps3')} | "
                     f"{_case_c_cell(rows, 'peak_accel_change_mps2')} | {ptxt} |")
    lines += ["", f"Random suites ({n_malicious} malicious, {n_other} of each of "
              f"{', '.join(OTHER_BEHAVIOURS)}; seeded apart from training): collision rate / time-out rate / "
              "crossing time ÷ the oracle's.", "",
              "| framework | " + " | ".join(s for s in sts if s != "paper") + " |",
              "|---|" + "---|" * (len(sts) - 1)]
    for name, res in results.items():
        cells = []
        for sname in sts:
            if sname == "paper":
                continue
            rows = res["suites"][sname]
            cells.append(f"{_rate_cell(rows, 'collision_rate')} / {_rate_cell(rows, 'timeout_rate')} / "
                         f"{_ratio_cell(rows)}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "![Case C speed of every framework](speed_case_c.png)", "",
              "Runs: " + "; ".join(f"{n}: {', '.join(str(r) for r in res['runs'])}" for n, res in results.items()), ""]
    return "\n".join(lines)
