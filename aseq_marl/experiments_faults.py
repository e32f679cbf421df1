"""Robustness under faults: collision rate and crossing time of each ego under each fault level.

:func:`fault_table` plays every policy on one seeded random suite of malicious
scenarios (:func:`envs.scenarios.random_suite`) once per fault level
(:class:`envs.faults.FaultConfig`, applied to the ego only) and returns one
row per (policy, fault level); :func:`format_fault_table` renders the rows as
the report's markdown table. From the command line::

    python -m aseq_marl.experiments_faults --policy ASEQ=logs/my_run --n 1000 --out logs/faults.md

The oracle plans once per scenario from the true initial state and replays the
plan open-loop (:class:`agents.oracle.OraclePolicy`), so observation faults
(noise, latency, drops) cannot reach it: its rows under those faults equal its
fault-free row, and they measure what perfect knowledge would achieve, not a
robust planner. An action delay does reach it (the plan is applied late) and
shows how brittle an open-loop plan is. Its plan does not depend on the fault
level, so it is computed once per scenario and shared across levels.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Mapping, Sequence

from aseq_marl.model.files import atomic_write_text
from envs.faults import FaultConfig, parse_faults

DEFAULT_LEVELS = ("none", "noise=0.5", "noise=1", "latency=1", "latency=3", "drop=0.3", "delay=1", "delay=3",
                  "noise=0.5,latency=1,drop=0.1,delay=1")
"""Fault levels of the report's table, in the ``--faults`` syntax."""

DEFAULT_SUITE = {"seed": 4242, "target_speed_mps": (10.0, 18.0), "arrival_gap_s": (-1.5, 1.5), "prefix": "fault"}
"""The random malicious suite of the table (:func:`envs.scenarios.random_suite` arguments besides ``n``)."""


def _policy_rows(name: str, spec: str, suite, levels: Sequence[str], seed: int, compensate: bool = False) -> list[dict]:
    """Every fault level for one policy (one worker job); ``compensate``: the policy predicts its
    latency and action delay away (:class:`agents.predictor.DelayCompensated`)."""
    from agents.oracle import OraclePolicy
    from aseq_marl.episode import run_episode
    from aseq_marl.experiments import make_policy
    from aseq_marl.metrics import episode_metrics
    from envs.faults import apply_faults
    from envs.intersection import IntersectionEnv

    plans: dict[str, object] = {}

    class SharedPlanOracle(OraclePolicy):
        """The oracle with its plan per scenario computed once for all fault levels."""

        def act(self, obs):
            if self.plan is None:
                name_ = self.env.scenario.name
                if name_ not in plans:
                    super().act(obs)
                    self._k = 0
                    plans[name_] = self.plan
                self.plan = plans[name_]
            return super().act(obs)

    rows = []
    for label in levels:
        faults = parse_faults(label)
        env = apply_faults(IntersectionEnv(scenarios=suite), faults)
        policy = SharedPlanOracle(env) if spec == "oracle" else make_policy(spec, env)
        if compensate and spec != "oracle":
            from agents.predictor import DelayCompensated
            policy = DelayCompensated.for_faults(policy, env, faults)
        t0 = time.process_time()
        ms = [episode_metrics(run_episode(env, {"ego": policy}, seed=seed, scenario=sc)) for sc in suite]
        cpu = time.process_time() - t0
        crossed = [m.crossing_time_s for m in ms if not m.collided and m.crossing_time_s is not None]
        collisions = sum(m.collided for m in ms)
        mean = sum(crossed) / len(crossed) if crossed else math.nan
        median = sorted(crossed)[len(crossed) // 2] if crossed else math.nan
        rows.append({"policy": name, "faults": faults.label(), "episodes": len(ms), "collisions": collisions,
                     "collision_rate": collisions / len(ms), "timeouts": len(ms) - collisions - len(crossed),
                     "crossing_time_mean_s": mean, "crossing_time_median_s": median, "cpu_s": cpu,
                     "crossing_times_s": [m.crossing_time_s for m in ms]})
    return rows


def fault_table(policies: Mapping[str, str], levels: Sequence[str | FaultConfig] = DEFAULT_LEVELS, n: int = 1000,
                suite_seed: int = DEFAULT_SUITE["seed"], seed: int = 0, workers: int = 1,
                compensated: Sequence[str] = ()) -> list[dict]:
    """Rows ``{policy, faults, episodes, collisions, collision_rate, timeouts, crossing_time_mean_s,
    crossing_time_median_s, cpu_s, crossing_times_s}`` for each policy and fault level.

    Parameters
    ----------
    policies : display name -> policy spec (a run directory, ``oracle`` or a scripted ego name,
        as :func:`aseq_marl.experiments.make_policy` reads it)
    levels : fault levels, as :class:`FaultConfig` or in the ``--faults`` syntax
    n : scenarios in the random malicious suite
    suite_seed : seed of the suite; ``seed``: the episodes' seed
    workers : processes (one job per policy)
    compensated : names of ``policies`` that predict their latency and action delay away
        (:class:`agents.predictor.DelayCompensated`)

    Crossing times are over the episodes that crossed without a collision.
    """
    from aseq_marl.experiments import _pool_map
    from envs.scenarios import random_suite
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    labels = [lv.label() if isinstance(lv, FaultConfig) else parse_faults(lv).label() for lv in levels]
    kw = {k: v for k, v in DEFAULT_SUITE.items() if k != "seed"}
    suite = random_suite(n, suite_seed, **kw)
    unknown = sorted(set(compensated) - set(policies))
    if unknown:
        raise ValueError(f"compensated: no policy named {', '.join(map(repr, unknown))}")
    jobs = [(name, spec, suite, labels, seed, name in compensated) for name, spec in policies.items()]
    out = _pool_map(_policy_rows, jobs, workers, "fault table")
    return [row for rows in out for row in rows]


def _fmt(x, digits=2):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def format_fault_table(rows: list[dict]) -> str:
    """Markdown: one line per fault level, per policy the collisions (rate) and the mean crossing time."""
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    levels = list(dict.fromkeys(r["faults"] for r in rows))
    by = {(r["policy"], r["faults"]): r for r in rows}
    n = rows[0]["episodes"] if rows else 0
    head = "| faults | " + " | ".join(f"{p}: collisions / {n}, crossing time (s)" for p in policies) + " |"
    lines = [head, "|" + "---|" * (len(policies) + 1)]
    for lv in levels:
        cells = []
        for p in policies:
            r = by.get((p, lv))
            if r is None:
                cells.append("–")
                continue
            t = f", {r['timeouts']} time-outs" if r["timeouts"] else ""
            cells.append(f"{r['collisions']} ({100 * r['collision_rate']:.1f} %), {_fmt(r['crossing_time_mean_s'])}{t}")
        lines.append(f"| {lv} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _name_specs(items: Sequence[str], flag: str) -> dict[str, str] | None:
    """``NAME=SPEC`` arguments of ``flag`` -> {name: spec}; None (after one line on stderr) for a
    malformed one."""
    out = {}
    for item in items:
        name, sep, spec = item.partition("=")
        if not sep:
            print(f"{flag}: expected NAME=SPEC, got {item!r}", file=sys.stderr)
            return None
        out[name] = spec
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aseq_marl.experiments_faults", description=__doc__.split("\n")[0])
    ap.add_argument("--policy", action="append", default=[],
                    help="NAME=SPEC (repeatable); default: oracle, yielding, constant")
    ap.add_argument("--compensate", action="append", default=[],
                    help="NAME=SPEC (repeatable): a policy that predicts its latency and action delay away "
                         "(agents.predictor)")
    ap.add_argument("--n", type=int, default=1000, help="random malicious scenarios (default: %(default)s)")
    ap.add_argument("--levels", default=";".join(DEFAULT_LEVELS), help="fault levels separated by ';'")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--no-baselines", action="store_true", help="only the --policy ones (no oracle, yielding, constant)")
    ap.add_argument("--out", help="markdown file to write (a .json with the rows goes beside it)")
    ap.add_argument("--force", action="store_true", help="replace an existing --out and its .json (never a link, "
                    "a special file, an input or a run's own file)")
    args = ap.parse_args(argv)
    compensated = _name_specs(args.compensate, "--compensate")
    plain = _name_specs(args.policy, "--policy")
    if compensated is None or plain is None:
        return 2
    policies = {**compensated, **plain}
    if args.out:
        from aseq_marl.outputs import check_file_output, check_file_outputs
        inputs = [("--policy", spec) for spec in policies.values() if Path(spec).exists()]
        try:  # the table and the rows beside it, before any episode runs
            check_file_output(args.out, force=args.force, inputs=inputs)
            check_file_outputs([("--out", args.out), ("--out's rows", Path(args.out).with_suffix(".json"))],
                               force=args.force, inputs=inputs)
        except ValueError as exc:
            print(f"{ap.prog}: error: {exc}", file=sys.stderr)
            return 2
    if not args.no_baselines:
        policies.update({p: p for p in ("oracle", "yielding", "constant") if p not in policies.values()})
    if not policies:
        print("no policies to evaluate", file=sys.stderr)
        return 2
    t0 = time.time()
    rows = fault_table(policies, args.levels.split(";"), n=args.n, seed=args.seed, workers=args.workers,
                       compensated=list(compensated))
    wall = time.time() - t0
    table = format_fault_table(rows)
    print(table)
    print(f"\n{args.n} scenarios x {len(rows)} (policy, fault) runs: {wall:.0f} s wall, "
          f"{sum(r['cpu_s'] for r in rows):.0f} s CPU in episodes")
    if args.out:
        from aseq_marl.model.files import atomic_write_text
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out), table + "\n")
        atomic_write_text(Path(args.out).with_suffix(".json"), json.dumps({"rows": rows, "wall_s": wall}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
