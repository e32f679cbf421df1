"""The ``aseq`` command line. ``aseq --help`` and ``aseq COMMAND --help`` document every flag.

Commands
--------
simulate   scripted episodes, per-scenario metrics as JSON
train      train an ASEQ ego (progress bar; checkpoint, config, learning curve)
eval       evaluate a policy (run dir, checkpoint, or built-in name) on scenarios
reproduce  the paper's experiments (cases A–D over seeds) -> logs/<run>/report.md
scenarios  generate a seeded randomized scenario suite as TOML
tom fit    fit the theory-of-mind Bayesian network from simulated history
replay     open / serve / summarize a rerun recording
bench      benchmarks (env steps/s, training, reward cost, decision latency, recording)
config     print every config field with its default and unit
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _add_scenarios(p, default="paper"):
    p.add_argument("--scenarios", default=default,
                   help="scenario TOML file or built-in suite name (default: %(default)s)")


def _cmd_simulate(args) -> int:
    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    from aseq_marl.metrics import episode_metrics
    from envs.intersection import IntersectionEnv

    env = IntersectionEnv(scenarios=args.scenarios)
    out = []
    for sc in env.scenarios:
        pol = make_ego_policy(args.ego_policy, env.accelerations("ego"))
        log = run_episode(env, {"ego": pol}, seed=args.seed, scenario=sc.name)
        out.append(episode_metrics(log).to_dict())
    print(json.dumps(out, indent=2))
    return 0


def _agent_config(args):
    from aseq_marl.training import AgentConfig
    cfg = AgentConfig()
    if getattr(args, "config", None):
        cfg = AgentConfig.from_dict(json.loads(Path(args.config).read_text()))
    changes = {}
    if getattr(args, "ablation", None):
        changes["ablation"] = args.ablation
    if changes:
        cfg = cfg.replace(**changes)
    if getattr(args, "episodes", None):
        cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=args.episodes))
    return cfg


def _cmd_train(args) -> int:
    from aseq_marl.training import train
    cfg = _agent_config(args)
    on_episode = None
    if args.record_every:
        from aseq_marl.experiments import recorder_callback
        on_episode = recorder_callback(Path(args.out) / "recordings", args.record_every, cfg, args.seed)
    res = train(cfg, seed=args.seed, out_dir=args.out, progress=not args.quiet, resume=args.resume,
                on_episode=on_episode)
    print(json.dumps({"out": str(args.out), "episodes": cfg.qlearning.episodes, "seconds": round(res.seconds, 2),
                      "plateau_episode": res.plateau_episode}, indent=2))
    return 0


def _cmd_eval(args) -> int:
    from aseq_marl.experiments import evaluate_policy
    summary = evaluate_policy(args.policy, args.scenarios, out=args.out, record_dir=args.record,
                              seed=args.seed, oracle_ratio=not args.no_oracle)
    print(json.dumps(summary["summary"], indent=2))
    return 0


def _cmd_reproduce(args) -> int:
    from aseq_marl.experiments import reproduce
    path = reproduce(out_root=args.out, seeds=args.seeds, episodes=args.episodes,
                     random_eval=args.random_eval, quick=args.quick, workers=args.workers)
    print(f"report written to {path}")
    return 0


def _cmd_scenarios(args) -> int:
    from envs.scenarios import dump_scenarios, random_suite
    mix = {}
    for item in args.behaviors.split(","):
        name, _, w = item.partition(":")
        mix[name.strip()] = float(w) if w else 1.0
    suite = random_suite(args.n, args.seed, target_speed_mps=(args.target_speed_min, args.target_speed_max),
                         arrival_gap_s=(-args.gap, args.gap), behaviors=mix, prefix=args.prefix)
    text = dump_scenarios(suite)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        print(f"wrote {len(suite)} scenarios to {args.out}")
    else:
        print(text, end="")
    return 0


def _cmd_tom_fit(args) -> int:
    from aseq_marl.method.tom import fit_main
    print(json.dumps(fit_main(args.out, args.episodes, args.seed), indent=2, default=str))
    return 0


def _cmd_replay(args) -> int:
    from aseq_marl.replay import replay_main
    return replay_main(args.path, web=args.web, print_summary=args.print, port=args.port)


def _cmd_bench(args) -> int:
    import torch
    torch.set_num_threads(1)
    from aseq_marl import bench, bench_aseq, bench_batched, recording
    runs = {
        "env": bench.bench_env,
        "train": bench_aseq.bench_train,
        "reward": bench_aseq.bench_reward,
        "decision": bench_aseq.bench_decision,
        "recording": recording.bench_recording,
        "env_batched": bench_batched.bench_env_batched,
        "train_batched": bench_batched.bench_train_batched,
        "reward_batched": bench_batched.bench_reward_batched,
    }
    names = list(runs) if args.what == "all" else [args.what]
    out = {}
    for name in names:
        out[name] = runs[name]()
        print(json.dumps({name: out[name]}), flush=True)
    return 0


def _cmd_config(args) -> int:
    from aseq_marl.training import AgentConfig
    for name, default, unit, doc in AgentConfig.describe():
        print(f"{name:55s} {default:28s} [{unit}] {doc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="aseq", description="ASEQ-MARL: autonomous-vehicle decisions against "
                                 "malicious drivers at unsignalized intersections (PettingZoo env, ASEQ "
                                 "Q-learning, rerun replay).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Run 'aseq COMMAND --help' for a command's flags.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="scripted episodes; per-scenario metrics as JSON")
    _add_scenarios(p)
    from agents.scripted import EGO_POLICIES
    p.add_argument("--ego-policy", default="constant", choices=sorted(EGO_POLICIES), help="scripted ego (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="env seed (default: %(default)s)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("train", help="train an ASEQ ego")
    p.add_argument("--out", required=True, help="run directory to write")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    p.add_argument("--ablation", choices=["A", "B", "C"], help="paper case (default: C, full ASEQ)")
    p.add_argument("--episodes", type=int, help="training budget (default: the config's)")
    p.add_argument("--config", help="JSON file with AgentConfig fields (unknown fields are errors)")
    p.add_argument("--resume", help="checkpoint to continue from (a run's checkpoint_last.npz)")
    p.add_argument("--record-every", type=int, default=0, help="write a rerun recording every N episodes")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("eval", help="evaluate a policy on scenarios")
    _add_scenarios(p)
    p.add_argument("--policy", required=True,
                   help="run directory from 'aseq train', a checkpoint .npz, 'oracle', or a scripted ego name")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--record", help="directory for one rerun .rrd per scenario")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle crossing-time ratio")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("reproduce", help="the paper's experiments -> logs/<run>/report.md")
    p.add_argument("--out", default="logs", help="parent directory of the run (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=3, help="training seeds per ablation (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=None, help="training budget per run (default: the config's)")
    p.add_argument("--random-eval", type=int, default=200, help="random malicious scenarios to evaluate on (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="tiny budgets, to check the pipeline")
    p.add_argument("--workers", type=int, default=None, help="parallel training processes (default: CPU cores)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("scenarios", help="generate a seeded randomized scenario suite (TOML)")
    p.add_argument("--n", type=int, default=200, help="number of scenarios (default: %(default)s)")
    p.add_argument("--seed", type=int, default=2024, help="suite seed (default: %(default)s)")
    p.add_argument("--behaviors", default="malicious", help="behaviour mix, e.g. 'malicious:0.7,lawful:0.3' (default: %(default)s)")
    p.add_argument("--target-speed-min", type=float, default=10.0, help="m/s (default: %(default)s)")
    p.add_argument("--target-speed-max", type=float, default=18.0, help="m/s (default: %(default)s)")
    p.add_argument("--gap", type=float, default=1.5, help="arrival-time gaps within ±GAP s (default: %(default)s)")
    p.add_argument("--prefix", default="rand", help="scenario name prefix")
    p.add_argument("--out", help="file to write (default: stdout)")
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("tom", help="theory-of-mind model")
    tsub = p.add_subparsers(dest="tom_command", required=True)
    f = tsub.add_parser("fit", help="fit the Bayesian network from simulated, labelled history")
    f.add_argument("--out", required=True, help="JSON model file to write")
    f.add_argument("--episodes", type=int, default=400, help="history episodes (default: %(default)s)")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=_cmd_tom_fit)

    p = sub.add_parser("replay", help="open, serve or summarize a rerun recording")
    p.add_argument("path", help=".rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its address")
    p.add_argument("--print", action="store_true", help="summarize in the terminal (no display needed)")
    p.add_argument("--port", type=int, default=9090)
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("bench", help="benchmarks, printed as JSON")
    p.add_argument("what", nargs="?", default="all", choices=["all", "env", "train", "reward", "decision", "recording",
                                                                  "env_batched", "train_batched", "reward_batched"])
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("config", help="list config fields, defaults and units")
    p.set_defaults(func=_cmd_config)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from aseq_marl.model.config import ConfigError
    from envs.scenarios import ScenarioError
    try:
        return int(args.func(args) or 0)
    except (ConfigError, ScenarioError, ValueError, FileNotFoundError) as exc:
        print(f"aseq {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
