"""Oracle time per scenario: the vectorised search (``dp``) against the node-by-node one (``beam``).

    python -m aseq_marl.bench_oracle [--n 50] [--repeat 1] [--json]

Runs both methods on the paper cases and on ``n`` seeded random scenarios of
every target behaviour (interleaved, so both see the same machine load),
checks that they agree, and prints CPU seconds per scenario (the median of
``repeat`` runs) by behaviour, with the speed-up. Figures are printed, never
asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def bench(n: int = 50, seed: int = 7, repeat: int = 1, beam: int = 2000) -> dict:
    """Per-scenario timings and agreement of the two oracle methods."""
    from agents.oracle import plan_crossing
    from agents.scripted import BEHAVIORS
    from envs.intersection import IntersectionEnv
    from envs.scenarios import load_scenarios, random_suite
    suites = [("paper", sc) for sc in load_scenarios("paper")]
    suites += [("mixed", sc) for sc in random_suite(n, seed, behaviors={b: 1.0 for b in BEHAVIORS}, prefix="mix")]
    rows = []
    for group, sc in suites:
        env = IntersectionEnv(scenarios=sc)
        env.reset()
        row = {"group": group, "name": sc.name, "behavior": sc.target.behavior}
        for method in ("dp", "beam"):
            times = []
            for _ in range(repeat):
                t0 = time.process_time()
                plan = plan_crossing(env, beam=beam, method=method)
                times.append(time.process_time() - t0)
            row[f"{method}_s"] = statistics.median(times)
            row[f"{method}_crossing_s"] = plan.crossing_time_s
            row[f"{method}_actions"] = plan.actions
        row["same_crossing"] = row["dp_crossing_s"] == row["beam_crossing_s"]
        row["same_plan"] = row.pop("dp_actions") == row.pop("beam_actions")
        rows.append(row)
    out = {"rows": rows, "groups": {}}
    keys = [("paper", lambda r: r["group"] == "paper")] + [
        (b, lambda r, b=b: r["group"] == "mixed" and r["behavior"] == b) for b in BEHAVIORS] + [
        ("all", lambda r: True)]
    for name, pick in keys:
        sel = [r for r in rows if pick(r)]
        if not sel:
            continue
        dp, bm = sum(r["dp_s"] for r in sel), sum(r["beam_s"] for r in sel)
        out["groups"][name] = {"scenarios": len(sel), "dp_s_per_scenario": dp / len(sel),
                               "beam_s_per_scenario": bm / len(sel), "speedup": bm / dp,
                               "same_crossing": sum(r["same_crossing"] for r in sel),
                               "same_plan": sum(r["same_plan"] for r in sel)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aseq_marl.bench_oracle", description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=50, help="random mixed scenarios (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=1, help="runs per scenario and method; the median is kept")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args(argv)
    res = bench(args.n, args.seed, args.repeat)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"{'suite':<12}{'n':>4}{'beam s/sc':>12}{'dp s/sc':>10}{'speed-up':>10}{'same time':>11}{'same plan':>11}")
    for name, g in res["groups"].items():
        print(f"{name:<12}{g['scenarios']:>4}{g['beam_s_per_scenario']:>12.3f}{g['dp_s_per_scenario']:>10.4f}"
              f"{g['speedup']:>9.1f}x{g['same_crossing']:>11}{g['same_plan']:>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
