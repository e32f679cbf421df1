"""Robustness under faults: collision rate and crossing time of each ego under each fault level.

:func:`fault_table` plays every policy on one seeded random suite of malicious
scenarios (:func:`envs.scenarios.random_suite`) once per fault level
(:class:`envs.faults.FaultConfig`, applied to the ego only) and returns one
row per (policy, fault level); :func:`format_fault_table` renders the rows as
the report's markdown table. From the command line::

    aseq faults --policy ASEQ=logs/my_run --n 1000 --out logs/faults.md

(``python -m aseq_marl.experiments_faults`` takes the same flags). A policy given with
``--compensate NAME=SPEC`` predicts its latency and action delay away
(:class:`agents.predictor.DelayCompensated`), one given with ``--filter NAME=SPEC`` filters
its observation noise (:class:`agents.estimator.KalmanFiltered`); a name given to both does
both (the filter first, the prediction from the filtered observation).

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


def _policy_rows(name: str, spec: str, suite, levels: Sequence[str], seed: int, compensate: bool = False,
                 filter_config: dict | None = None) -> list[dict]:
    """Every fault level for one policy (one worker job); ``compensate``: the policy predicts its
    latency and action delay away (:class:`agents.predictor.DelayCompensated`); ``filter_config``
    (the fields of an :class:`agents.estimator.EstimatorConfig`, or None: no filter): the policy
    filters its observation noise (:class:`agents.estimator.KalmanFiltered`)."""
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
        if filter_config is not None and spec != "oracle":
            from agents.estimator import EstimatorConfig, KalmanFiltered
            policy = KalmanFiltered.for_faults(policy, env, faults, EstimatorConfig.from_dict(filter_config))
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
                compensated: Sequence[str] = (), filtered: Sequence[str] = (), filter_config=None) -> list[dict]:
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
    filtered : names of ``policies`` that filter their observation noise
        (:class:`agents.estimator.KalmanFiltered`; a name in both lists does both)
    filter_config : the filters' :class:`agents.estimator.EstimatorConfig` (default: the default
        one); the measurement stds it leaves unset are each fault level's noise

    Crossing times are over the episodes that crossed without a collision.
    """
    from aseq_marl.experiments import _pool_map
    from envs.scenarios import random_suite
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    labels = [lv.label() if isinstance(lv, FaultConfig) else parse_faults(lv).label() for lv in levels]
    kw = {k: v for k, v in DEFAULT_SUITE.items() if k != "seed"}
    suite = random_suite(n, suite_seed, **kw)
    for what, names in (("compensated", compensated), ("filtered", filtered)):
        unknown = sorted(set(names) - set(policies))
        if unknown:
            raise ValueError(f"{what}: no policy named {', '.join(map(repr, unknown))}")
    from agents.estimator import EstimatorConfig
    fcfg = (filter_config if filter_config is not None else EstimatorConfig()).to_dict()  # checked before any work
    jobs = [(name, spec, suite, labels, seed, name in compensated, fcfg if name in filtered else None)
            for name, spec in policies.items()]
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


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The fault table's flags (``aseq faults`` and ``python -m aseq_marl.experiments_faults``)."""
    ap.add_argument("--policy", action="append", default=[], metavar="NAME=SPEC",
                    help="NAME=SPEC (repeatable): a run directory, a checkpoint, 'oracle' or a scripted ego name; "
                         "default: oracle, yielding, constant")
    ap.add_argument("--compensate", action="append", default=[], metavar="NAME=SPEC",
                    help="NAME=SPEC (repeatable): a policy that predicts its latency and action delay away "
                         "(agents.predictor)")
    ap.add_argument("--filter", action="append", default=[], metavar="NAME=SPEC",
                    help="NAME=SPEC (repeatable): a policy that filters its observation noise with a Kalman filter "
                         "(agents.estimator); a NAME also given to --compensate does both")
    ap.add_argument("--filter-config", metavar="JSON",
                    help="the filters' EstimatorConfig fields as a JSON object, e.g. '{\"accel_noise_mps2\": 0.5}' "
                         "(default: the defaults; unset measurement stds are each level's noise)")
    ap.add_argument("--n", type=int, default=1000, help="random malicious scenarios (default: %(default)s)")
    ap.add_argument("--suite-seed", type=int, default=DEFAULT_SUITE["seed"],
                    help="seed of the random malicious suite (default: %(default)s)")
    ap.add_argument("--levels", default=";".join(DEFAULT_LEVELS), help="fault levels separated by ';'")
    ap.add_argument("--seed", type=int, default=0, help="episode seed: every scenario gets it (default: %(default)s)")
    ap.add_argument("--workers", type=int, default=1, help="processes, one job per policy (default: %(default)s)")
    ap.add_argument("--no-baselines", action="store_true", help="only the --policy ones (no oracle, yielding, constant)")
    ap.add_argument("--out", help="markdown file to write (a .json with the rows goes beside it)")
    ap.add_argument("--force", action="store_true", help="replace an existing --out and its .json (never a link, "
                    "a special file, an input or a run's own file)")


def _filter_config(text: str | None):
    """The ``--filter-config`` JSON as an :class:`agents.estimator.EstimatorConfig` (None: the default)."""
    from agents.estimator import EstimatorConfig
    from aseq_marl.model.config import ConfigError
    if text is None:
        return None
    from aseq_marl.model.files import loads_json
    try:
        data = loads_json(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--filter-config: not JSON ({exc.msg})") from None
    except ValueError as exc:  # a repeated key
        raise ConfigError(f"--filter-config: {exc}") from None
    try:
        return EstimatorConfig.from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"--filter-config: {exc}") from None


def run(args: argparse.Namespace) -> int:
    """The fault table for parsed :func:`add_arguments` flags: print it, write ``--out``."""
    named = {flag: _name_specs(getattr(args, flag.strip("-")), flag) for flag in ("--policy", "--filter", "--compensate")}
    if any(v is None for v in named.values()):
        return 2
    policies: dict[str, str] = {}
    for flag, specs in named.items():
        for name, spec in specs.items():
            if policies.get(name, spec) != spec:
                print(f"{flag}: {name!r} is already {policies[name]!r}, not {spec!r}", file=sys.stderr)
                return 2
            policies[name] = spec
    compensated, filtered = named["--compensate"], named["--filter"]
    filter_config = _filter_config(args.filter_config)
    if args.out:
        from aseq_marl.outputs import check_file_output, check_file_outputs
        inputs = [("--policy", spec) for spec in policies.values() if Path(spec).exists()]
        try:  # the table and the rows beside it, before any episode runs
            check_file_output(args.out, force=args.force, inputs=inputs)
            check_file_outputs([("--out", args.out), ("--out's rows", Path(args.out).with_suffix(".json"))],
                               force=args.force, inputs=inputs)
        except ValueError as exc:
            print(f"aseq faults: error: {exc}", file=sys.stderr)
            return 2
    if not args.no_baselines:
        policies.update({p: p for p in ("oracle", "yielding", "constant") if p not in policies.values()})
    if not policies:
        print("no policies to evaluate", file=sys.stderr)
        return 2
    t0 = time.time()
    rows = fault_table(policies, args.levels.split(";"), n=args.n, suite_seed=args.suite_seed, seed=args.seed,
                       workers=args.workers, compensated=list(compensated), filtered=list(filtered),
                       filter_config=filter_config)
    wall = time.time() - t0
    table = format_fault_table(rows)
    print(table)
    print(f"\n{args.n} scenarios x {len(rows)} (policy, fault) runs: {wall:.0f} s wall, "
          f"{sum(r['cpu_s'] for r in rows):.0f} s CPU in episodes")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out), table + "\n")
        atomic_write_text(Path(args.out).with_suffix(".json"), json.dumps({"rows": rows, "wall_s": wall}, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m aseq_marl.experiments_faults", description=__doc__.split("\n")[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    try:
        return run(args)
    except ValueError as exc:  # a bad config, spec or suite: one line, as 'aseq faults' says it
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
