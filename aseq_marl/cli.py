"""The ``aseq`` command line. ``aseq --help`` and ``aseq COMMAND --help`` document every flag.

Commands
--------
simulate   scripted episodes, per-scenario metrics as JSON
train      train an ASEQ ego (progress bar; checkpoint, config, learning curve)
eval       evaluate a policy (run dir, checkpoint, or built-in name) on scenarios
faults     the fault table: collisions and crossing times under sensing/actuation faults -> markdown (+ JSON)
reproduce  the paper's experiments (cases A–D over seeds) -> logs/<run>/report.md
tom-order  train the ego at each ToM order, evaluate it on each target type -> DIR/report.md
generalize the paper's generalization test: ASEQ (and baselines) trained at the intersection / the roundabout,
           evaluated at the roundabout -> DIR/report.md
baselines  torchrl baselines: ``baselines train --algo {dqn,pg,a3c,ppo}``, ``baselines bench``
compare    every framework (ASEQ runs, baselines, the oracle) on the same scenarios -> DIR/report.md
adversary  ``adversary train``: learned adversarial targets by iterated best response -> DIR/generation_<g>/;
           ``adversary target``: one learned target (tabular or PPO) against one fixed ego
scenarios  generate a seeded randomized scenario suite as TOML
tom fit    fit the theory-of-mind Bayesian network from simulated history
replay     open / serve / summarize a rerun recording
bench      benchmarks (env steps/s, training, reward, game, ToM, decisions, oracle, recording, highway-env)
sweep      a grid of train/eval jobs on a process pool or Ray -> one table with mean ± 95 % CI
config     print every config field with its default and unit
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from pathlib import Path

from envs.scenarios import EVAL_SUITE_SEED

DEFAULT_CHECKPOINT_EVERY = 500
"""``aseq train``'s checkpoint interval (episodes)."""


def _add_scenarios(p, default="paper"):
    p.add_argument("--scenarios", default=default,
                   help="scenario TOML file, built-in suite name, or a generated suite random:N:SEED[:BEHAVIOUR] / "
                        "wide:N:SEED[:BEHAVIOUR] (wide: beyond the training distribution) / traffic:N:SEED:K (K "
                        "vehicles: the ego, a malicious target and lawful traffic) (default: %(default)s)")


def _loaded(scenarios):
    """The scenarios of a ``--scenarios`` value when it names a file or suite that loads, else None."""
    from envs.scenarios import ScenarioError, load_scenarios
    try:
        return load_scenarios(scenarios)
    except ScenarioError:
        return None


def _inputs(**flags) -> list[tuple[str, str]]:
    """``(flag, path)`` of a command's inputs that are existing paths (an output must not be one)."""
    return [(f"--{name.replace('_', '-')}", str(v)) for name, v in flags.items()
            if isinstance(v, str) and v and Path(v).exists()]


def _cmd_simulate(args) -> int:
    from agents.registry import check_scenarios
    from agents.scripted import make_ego_policy
    from aseq_marl.episode import run_episode
    from aseq_marl.metrics import episode_metrics
    from aseq_marl.traffic_eval import evaluate_traffic, is_traffic_suite
    from envs.intersection import IntersectionEnv
    if is_traffic_suite(args.scenarios) or is_traffic_suite(_loaded(args.scenarios)):
        result = evaluate_traffic(args.ego_policy, args.scenarios, seed=args.seed, oracle=False)
        print(json.dumps(result["scenarios"], indent=2))
        return 0
    env = IntersectionEnv(scenarios=args.scenarios)
    check_scenarios(env.scenarios)
    out = []
    for sc in env.scenarios:
        pol = make_ego_policy(args.ego_policy, env.accelerations("ego"))
        log = run_episode(env, {"ego": pol}, seed=args.seed, scenario=sc.name)
        out.append(episode_metrics(log).to_dict())
    print(json.dumps(out, indent=2))
    return 0


def _int_arg(low: int):
    """An argparse type: an integer >= ``low`` (``--episodes 0`` is an error, not "the default")."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value
    parse.__name__ = f"integer >= {low}"
    return parse


def _json_file(path: str):
    """The JSON document of a ``--config`` file (:func:`aseq_marl.model.files.read_json`: at most
    ``MAX_CONFIG_BYTES``, a FIFO or device refused unread); :class:`ConfigError` naming the file
    when it is not JSON (binary, truncated, nested too deeply for the parser) or repeats a key."""
    from aseq_marl.model.config import ConfigError
    from aseq_marl.model.files import read_json
    return read_json(path, what="config file", error=ConfigError)


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (``--seconds 0``, ``-1`` or ``nan`` are errors)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _agent_config(args, base=None):
    """The agent config of a command: ``base`` (default: the defaults), or the ``--config``
    file, with the flags that set config fields applied on top."""
    from agents.aseq_agent import AgentConfig
    from aseq_marl.model.config import ConfigError
    cfg = AgentConfig() if base is None else base
    if getattr(args, "config", None) is not None:
        data = _json_file(args.config)
        if not isinstance(data, dict):
            raise ConfigError(f"config file {args.config!r} must hold a JSON object of AgentConfig fields "
                              f"(or a run's config.json), got {json.dumps(data)[:40]}")
        cfg = AgentConfig.from_file_dict(data)
        _warn_file_seed(args, data)
    if getattr(args, "ablation", None):
        cfg = cfg.with_ablation(args.ablation)
    if getattr(args, "episodes", None) is not None:
        cfg = cfg.replace(qlearning=cfg.qlearning.replace(episodes=args.episodes))
    if getattr(args, "train_scenarios", None):
        cfg = cfg.replace(suite=cfg.suite.replace(file=str(Path(args.train_scenarios).resolve())
                                                  if Path(args.train_scenarios).exists() else args.train_scenarios))
    if getattr(args, "tom_model", None):
        cfg = cfg.replace(tom=cfg.tom.replace(model_file=str(Path(args.tom_model).resolve())))
    if getattr(args, "tom_order", None) is not None:
        cfg = cfg.replace(tom=cfg.tom.replace(order=args.tom_order))
    return cfg


def _resumed_run(path: str) -> tuple:
    """The config, seed and checkpoint interval a ``--resume`` checkpoint (or run folder) was trained with."""
    from agents.aseq import load_checkpoint
    from agents.aseq_agent import check_compatible
    from aseq_marl.runs import recorded_interval
    p = Path(path)
    _, meta = load_checkpoint(p / "checkpoint_last.npz" if p.is_dir() else p)
    seed = meta.get("seed", 0)
    return check_compatible(meta), seed if isinstance(seed, int) else 0, recorded_interval(meta, DEFAULT_CHECKPOINT_EVERY)


def _warn_file_seed(args, data: dict) -> None:
    """A run's ``config.json`` records its seed; the run given it trains with ``--seed``: say so
    when they differ, rather than ignore the file's seed in silence."""
    seed = data.get("seed") if "agent" in data else None
    if seed is not None and getattr(args, "seed", None) is not None and seed != args.seed:
        print(f"aseq {args.command}: warning: the config file's seed ({seed}) is the seed of the run it came from; "
              f"this run trains with --seed {args.seed}", file=sys.stderr)


def _cmd_train(args) -> int:
    from aseq_marl import runs
    from aseq_marl.training import train
    runs.check_out_path(args.out)  # before any work (train checks the folder's content)
    if args.resume is not None:  # the run's own settings; a flag that changes one is refused unless --force
        base, seed, every = _resumed_run(args.resume)
        args.seed = seed if args.seed is None else args.seed
        args.checkpoint_every = every if args.checkpoint_every is None else args.checkpoint_every
        cfg = _agent_config(args, base=None if args.config is not None else base)
    else:
        args.seed = 0 if args.seed is None else args.seed
        args.checkpoint_every = DEFAULT_CHECKPOINT_EVERY if args.checkpoint_every is None else args.checkpoint_every
        cfg = _agent_config(args)
    on_episode = None
    if args.record_every:
        from aseq_marl.experiments import recorder_callback
        on_episode = recorder_callback(Path(args.out) / "recordings", args.record_every, cfg, args.seed)
    res = train(cfg, seed=args.seed, out_dir=args.out, progress=not args.quiet, resume=args.resume,
                on_episode=on_episode, checkpoint_every=args.checkpoint_every, force=args.force,
                stop_on_signal=True)
    print(json.dumps({"out": str(args.out), "episodes": cfg.qlearning.episodes, "seconds": round(res.seconds, 2),
                      "plateau_episode": res.plateau_episode}, indent=2))
    return 0


def _cmd_eval(args) -> int:
    from aseq_marl import outputs
    from aseq_marl.experiments import check_policy_spec, episode_lines_path, evaluate_policy
    from aseq_marl.traffic_eval import evaluate_traffic, is_traffic_suite
    traffic = is_traffic_suite(args.scenarios) or is_traffic_suite(_loaded(args.scenarios))
    inputs = _inputs(policy=args.policy, scenarios=args.scenarios)
    out = outputs.check_file_output(args.out, force=args.force, inputs=inputs)
    if not traffic:  # the per-episode lines beside the JSON (a traffic evaluation writes none)
        outputs.check_file_outputs([("--out", out), ("--out's episode lines", episode_lines_path(out))],
                                   force=args.force, inputs=inputs)
    if args.record is not None:
        outputs.check_record_folder(args.record, force=args.force)
    note = check_policy_spec(args.policy)
    if note:
        print(f"aseq eval: warning: {note}", file=sys.stderr)
    from envs.faults import parse_faults
    faults = parse_faults(args.faults)
    if args.compensate and not (faults.latency_steps or faults.action_delay_steps):
        print("aseq eval: warning: --compensate does nothing without a latency or delay in --faults", file=sys.stderr)
    if args.filter and not (faults.noise_pos_m or faults.noise_speed_mps):
        print("aseq eval: warning: --filter does nothing without noise in --faults", file=sys.stderr)
    from aseq_marl.generalize import env_config as world_config
    from aseq_marl.generalize import trained_world
    if traffic:
        if faults.active or args.compensate or args.filter:
            raise ValueError("--faults, --compensate and --filter are for the two-vehicle env; a traffic suite runs "
                             "without them")
        summary = evaluate_traffic(args.policy, args.scenarios, out=args.out, record_dir=args.record, seed=args.seed,
                                   oracle=not args.no_oracle, progress=not args.quiet, env_config=world_config(args.world))
        print(json.dumps(summary["summary"], indent=2))
        return 0
    env_config = world_config(args.world)
    world = trained_world(args.policy)  # a learned policy plays the vehicle it was trained on
    if world is not None:
        env_config = env_config.replace(world=world.replace(layout=args.world))
    summary = evaluate_policy(args.policy, args.scenarios, out=args.out, record_dir=args.record,
                              seed=args.seed, oracle_ratio=not args.no_oracle, faults=faults,
                              progress=not args.quiet, env_config=env_config, compensate=args.compensate,
                              filtered=args.filter)
    print(json.dumps(summary["summary"], indent=2))
    return 0


def _cmd_faults(args) -> int:
    from aseq_marl.experiments_faults import run
    return run(args)


def _adversary_config(args):
    """The :class:`aseq_marl.adversary.AdversaryConfig` of ``aseq adversary train|target``: ``--config``
    (a JSON object of its fields, or a run's ``adversary_config.json``) with the flags applied."""
    from dataclasses import replace

    from aseq_marl.adversary import AdversaryConfig
    from aseq_marl.model.config import ConfigError
    cfg = AdversaryConfig()
    if args.config:
        data = _json_file(args.config)
        if isinstance(data, dict) and set(data) <= {"adversary", "seed"} and isinstance(data.get("adversary"), dict):
            from agents.aseq_agent import check_run_config
            check_run_config(data)  # its seed: a non-negative integer
            data = data["adversary"]  # a run's adversary_config.json, as it is written
        if not isinstance(data, dict):
            raise ConfigError(f"config file {args.config!r} must hold a JSON object of AdversaryConfig fields")
        cfg = AdversaryConfig.from_dict(data)
    over = {k: v for k, v in (("generations", getattr(args, "generations", None)),
                              ("ego_episodes", getattr(args, "ego_episodes", None)),
                              ("eval_scenarios", args.eval_scenarios), ("workers", getattr(args, "workers", None)),
                              ("learner", args.learner)) if v is not None}
    cfg = replace(cfg, **over) if over else cfg
    if args.target_episodes is not None:
        cfg = replace(cfg, target=replace(cfg.target, qlearning=replace(cfg.target.qlearning, episodes=args.target_episodes)))
    if args.target_frames is not None:
        p = cfg.ppo_target
        cfg = replace(cfg, ppo_target=replace(p, ppo=replace(p.ppo, base=replace(p.ppo.base, frames=args.target_frames))))
    if args.objective is not None:
        cfg = replace(cfg, target=replace(cfg.target, objective=args.objective),
                      ppo_target=replace(cfg.ppo_target, target=replace(cfg.ppo_target.target, objective=args.objective)))
    # validated, errors name the field (the file's own fields were checked for effect above)
    return AdversaryConfig.from_dict(cfg.to_dict(), check_inert=False)


def _cmd_adversary_train(args) -> int:
    from aseq_marl import runs
    from aseq_marl.adversary import iterated_best_response
    runs.check_out_path(args.out)
    cfg = _adversary_config(args)
    if args.ego is not None:  # a bad --ego fails before anything is written
        from aseq_marl.experiments import check_policy_spec, make_policy
        from envs.intersection import IntersectionEnv
        check_policy_spec(args.ego)
        make_policy(args.ego, IntersectionEnv(scenarios="paper"))
    with contextlib.redirect_stdout(sys.stderr):  # progress, and torchrl's logger (PPO learner): keep stdout for the JSON
        report = iterated_best_response(args.out, cfg, seed=args.seed, ego=args.ego, progress=not args.quiet,
                                        force=args.force)
    print(json.dumps({"out": str(args.out), "goals": report["goals"], "seconds": round(report["seconds"], 1)}, indent=2))
    return 0


def _cmd_adversary_target(args) -> int:
    from aseq_marl import runs
    from aseq_marl.adversary import duel
    from aseq_marl.experiments import check_policy_spec, make_policy
    from envs.intersection import IntersectionEnv
    runs.check_out_path(args.out)
    cfg = _adversary_config(args)
    check_policy_spec(args.ego)
    make_policy(args.ego, IntersectionEnv(scenarios="paper"))  # a bad --ego fails before any training
    with contextlib.redirect_stdout(sys.stderr):  # torchrl's logger writes to stdout: keep it for the JSON
        report = duel(args.out, cfg, args.ego, seed=args.seed, progress=not args.quiet, force=args.force)
    print(json.dumps({"out": str(args.out), "learner": report["learner"], "ego": report["ego"],
                      "against_target": {k: report["against_target"][k] for k in
                                         ("episodes", "collisions", "avoidable_collisions", "avoidable_collision_rate",
                                          "avoidable_vs_policy", "timeouts")},
                      "seconds": round(report["seconds"], 1)}, indent=2))
    return 0


def _cmd_baselines(args) -> int:
    from agents.baselines import common
    if args.baselines_command == "bench":
        with contextlib.redirect_stdout(sys.stderr):  # torchrl's logger writes to stdout: keep it for the JSON
            result = common.benchmark(seconds=args.seconds)
        print(json.dumps(result, indent=2))
        return 0
    cfg = _json_file(args.config) if args.config else None
    if args.config and not isinstance(cfg, dict):
        from aseq_marl.model.config import ConfigError
        raise ConfigError(f"config file {args.config!r} must hold a JSON object of the {args.algo} config's fields, "
                          f"got {json.dumps(cfg)[:40]}")
    from aseq_marl import outputs
    outputs.check_run_output(args.out, force=args.force)  # as 'aseq train': new or empty, --force to replace
    # the config resolves (unknown fields, bad values) before anything is removed or written
    common.resolve_config(common.algo_module(args.algo).Config, cfg, frames=args.frames, seed=args.seed,
                          backend=args.backend, num_envs=args.num_envs)
    if isinstance(cfg, dict) and cfg.get("reward") == "aseq" and not cfg.get("tom_model_file"):
        from aseq_marl.tom_fit import default_model_file
        cfg = dict(cfg, tom_model_file=str(default_model_file()))
    if args.force and Path(args.out).is_dir():
        outputs.replace_run(args.out, "baseline")  # an earlier run of any kind: eval must play this one
    summary = common.run(args.algo, args.out, frames=args.frames, seed=args.seed, config=cfg, progress=not args.quiet,
                         backend=args.backend, num_envs=args.num_envs)
    print(json.dumps(dict(summary, out=str(args.out)), indent=2))
    return 0


def _cmd_compare(args) -> int:
    from aseq_marl.compare import compare
    from aseq_marl.runs import check_out_path
    frameworks: dict[str, list[str]] = {}
    for item in args.run:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise ValueError(f"--run {item!r}: expected NAME=RUN_DIR (e.g. ASEQ=logs/run1)")
        if not Path(path).exists():
            raise ValueError(f"--run {item!r}: {path!r} does not exist")
        frameworks.setdefault(name.strip(), []).append(path)
    from aseq_marl.compare import OUTPUT_FILES
    from aseq_marl.outputs import check_output_folder
    check_out_path(args.out)
    check_output_folder(args.out, OUTPUT_FILES, force=args.force)
    from aseq_marl.generalize import env_config as world_config
    env_config = world_config(args.world)
    path = compare(frameworks, args.out, n_malicious=args.n_malicious, n_other=args.n_other, progress=not args.quiet,
                   env_config=env_config)
    print(f"report written to {path}")
    return 0


def _cmd_generalize(args) -> int:
    from aseq_marl.generalize import generalize
    from aseq_marl.runs import check_out_path
    baselines: dict[str, list[str]] = {}
    for item in args.baseline or []:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise ValueError(f"--baseline {item!r}: expected NAME=RUN_DIR (e.g. PPO=logs/ppo_seed0)")
        if not (Path(path) / "baseline.json").is_file() and not (Path(path) / "checkpoint.npz").is_file():
            raise ValueError(f"--baseline {item!r}: {path!r} is not a run directory (no baseline.json or checkpoint.npz)")
        baselines.setdefault(name.strip(), []).append(path)
    from aseq_marl.outputs import check_new_folder
    check_out_path(args.out)
    check_new_folder(args.out)  # its runs and report never mix with an earlier experiment's
    path = generalize(args.out, episodes=args.episodes, seeds=tuple(args.seeds), ablations=tuple(args.ablations),
                      baselines=baselines, n_malicious=args.n_malicious, n_other=args.n_other,
                      workers=args.workers, progress=not args.quiet)
    print(f"report written to {path}")
    return 0


def _cmd_reproduce(args) -> int:
    from aseq_marl.experiments import reproduce
    from aseq_marl.runs import check_out_path
    check_out_path(args.out)
    path = reproduce(out_root=args.out, seeds=args.seeds, episodes=args.episodes,
                     random_eval=args.random_eval, quick=args.quick, workers=args.workers, wide_eval=args.wide_eval)
    print(f"report written to {path}")
    return 0


def _cmd_tom_order(args) -> int:
    from aseq_marl.runs import check_out_path
    from aseq_marl.tom_order import run
    check_out_path(args.out)
    path = run(args.orders, args.targets, args.out, seeds=args.seeds, episodes=args.episodes, n_eval=args.eval_n,
               n_train=args.train_n, workers=args.workers, progress=not args.quiet,
               resume=args.resume or args.collect, collect=args.collect, oracle=not args.no_oracle)
    print(f"report written to {path}")
    return 0


def _cmd_scenarios(args) -> int:
    from aseq_marl.outputs import check_file_output
    from aseq_marl.runs import atomic_write_text
    from envs.scenarios import MAX_VEHICLES, ScenarioError, dump_scenarios, random_suite, traffic_suite
    if args.out is not None:
        check_file_output(args.out, force=args.force)
    mix = {}
    for item in args.behaviors.split(","):
        name, _, w = item.partition(":")
        if name.strip() in mix:
            raise ScenarioError(f"--behaviors: {name.strip()!r} appears more than once")
        try:
            mix[name.strip()] = float(w) if w else 1.0
        except ValueError:
            raise ScenarioError(f"--behaviors: weight {w!r} of {name.strip()!r} is not a number") from None
    if args.vehicles > MAX_VEHICLES:
        raise ScenarioError(f"--vehicles must be <= {MAX_VEHICLES}, got {args.vehicles}")
    if args.vehicles >= 3:  # a traffic suite: one target behaviour, the ranges of traffic_suite
        from agents.registry import behaviors
        duel_only = [flag for flag, value, default in (("--target-speed-min", args.target_speed_min, 10.0),
                                                       ("--target-speed-max", args.target_speed_max, 18.0),
                                                       ("--gap", args.gap, 1.5)) if value != default]
        if duel_only:
            raise ScenarioError(f"{duel_only[0]} applies to duel suites (--vehicles 2), not to traffic suites")
        if len(mix) != 1:
            raise ScenarioError(f"--behaviors: a traffic suite (--vehicles {args.vehicles}) takes one target "
                                f"behaviour, got {len(mix)}")
        (behaviour,) = mix
        if behaviour not in behaviors():
            raise ScenarioError(f"--behaviors: {behaviour!r} is not a known behaviour (known: {', '.join(behaviors())})")
        suite = traffic_suite(args.n, args.seed, vehicles=args.vehicles, behavior=behaviour,
                              prefix=args.prefix or "traffic")
        from agents.registry import check_scenarios
        from envs.scenarios import EgoInit, Scenario, TargetInit
        if suite:  # the target's behaviour builds without parameters (as each duel's target is checked)
            check_scenarios([Scenario(suite[0].name, EgoInit(0.0, 0.0), TargetInit(0.0, 0.0, behavior=behaviour))])
    else:
        suite = random_suite(args.n, args.seed, target_speed_mps=(args.target_speed_min, args.target_speed_max),
                             arrival_gap_s=(-args.gap, args.gap), behaviors=mix, prefix=args.prefix or "rand")
        from agents.registry import check_scenarios
        check_scenarios(suite)
    text = dump_scenarios(suite)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(args.out), text)
        print(f"wrote {len(suite)} scenarios to {args.out}")
    else:
        print(text, end="")
    return 0


def _cmd_tom_fit(args) -> int:
    from aseq_marl.outputs import check_file_output
    from aseq_marl.tom_fit import fit_main
    check_file_output(args.out, force=args.force)
    print(json.dumps(fit_main(args.out, args.episodes, args.seed), indent=2, default=str))
    return 0


def _cmd_replay(args) -> int:
    from aseq_marl.replay import replay_main
    return replay_main(args.path, web=args.web, print_summary=args.print, port=args.port)


def _cmd_bench(args) -> int:
    import torch
    torch.set_num_threads(1)
    from aseq_marl import bench

    def show(name, figures):
        if not args.json:
            print(bench.format_table({name: figures}).split("\n", 2)[-1], flush=True)

    if not args.json:
        m = bench.machine()
        print(f"machine: {m['cpu_count']} cores, {m['platform']}, python {m['python']}", flush=True)
    # with --json, stdout holds the one JSON object only: what the benchmarked libraries print
    # while they run (torchrl's logger writes to stdout) goes to stderr
    with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
        result = bench.run_all(args.names or None, repeats=args.repeats, warmup=args.warmup, quick=args.quick,
                               on_result=show)
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    elif result.get("highway_env", {}).get("ratio") is not None:
        print(f"ours / highway-env intersection-v0, simulated seconds per CPU-second: "
              f"{result['highway_env']['ratio']:.1f}x")
    return 0


def _cmd_sweep(args) -> int:
    from aseq_marl.sweep import run_sweep, table_markdown
    res = run_sweep(args.file, out=args.out, backend=args.backend, workers=args.workers, address=args.address,
                    progress=not args.quiet)
    print(table_markdown(res["table"]), end="")
    run = res["run"]
    print(f"{run['jobs']} jobs on {run['backend']} ({run['workers']} workers) in {run['wall_s']:.1f} s "
          f"({run['jobs_per_s']:.3g} jobs/s)" + (f"; written to {args.out}" if args.out else ""))
    return 0


def _cmd_config(args) -> int:
    from agents.aseq_agent import AgentConfig
    for name, default, unit, doc in AgentConfig.describe():
        print(f"{name:55s} {default:28s} [{unit}] {doc}")
    return 0


FORCE_FILE = "replace an existing output file (never a link, a special file, an input or a run's own file)"


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line on stderr (and exit code 2), like every other CLI error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="aseq", description="ASEQ-MARL: autonomous-vehicle decisions against "
                                 "malicious drivers at unsignalized intersections (PettingZoo env, ASEQ "
                                 "Q-learning, rerun replay).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Run 'aseq COMMAND --help' for a command's flags.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="scripted episodes; per-scenario metrics as JSON")
    _add_scenarios(p)
    from agents.scripted import EGO_POLICIES
    p.add_argument("--ego-policy", default="constant", choices=sorted(EGO_POLICIES), help="scripted ego (default: %(default)s)")
    p.add_argument("--seed", type=_int_arg(0), default=0, help="env seed (default: %(default)s)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("train", help="train an ASEQ ego")
    p.add_argument("--out", required=True, help="run directory to write")
    p.add_argument("--seed", type=_int_arg(0), default=None, help="training seed (default: 0; with --resume the run's)")
    p.add_argument("--ablation", choices=["A", "B", "C"], help="paper case (default: C, full ASEQ)")
    p.add_argument("--episodes", type=_int_arg(1), help="training budget (default: the config's; with --resume the run's)")
    p.add_argument("--config", help="JSON file with AgentConfig fields (unknown fields are errors)")
    p.add_argument("--resume", help="checkpoint to continue from (a run's checkpoint_last.npz, or its folder): the run "
                   "continues with its own config, seed, budget and checkpoint interval and equals an uninterrupted "
                   "run; a flag that changes one of them is refused unless --force")
    p.add_argument("--checkpoint-every", type=_int_arg(0), default=None, metavar="N",
                   help="write checkpoint_last.npz (resumable) and checkpoint.npz atomically every N episodes; "
                        "0: only at the end. With lockstep batches each checkpoint is a barrier, so the interval "
                        f"is part of the run (default: {DEFAULT_CHECKPOINT_EVERY}; with --resume the run's)")
    p.add_argument("--force", action="store_true", help="replace the run files of an existing --out folder; with "
                   "--resume, continue under changed settings (recorded in config.json)")
    p.add_argument("--scenarios", dest="train_scenarios",
                   help="scenario TOML file or built-in suite to train on (config: suite.file; default: the random suite)")
    p.add_argument("--tom-model", help="fitted ToM network from 'aseq tom fit' (config: tom.model_file)")
    p.add_argument("--tom-order", type=int, help="the ego's ToM order (config: tom.order; must fit the ablation)")
    p.add_argument("--record-every", type=_int_arg(0), default=0, help="write a rerun recording every N episodes")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("eval", help="evaluate a policy on scenarios")
    _add_scenarios(p)
    p.add_argument("--policy", required=True,
                   help="run directory from 'aseq train' or 'aseq baselines train', a checkpoint .npz, 'oracle', or a scripted ego name")
    p.add_argument("--out", required=True,
                   help="JSON file to write at the end; each episode is appended to the same name with .jsonl as it finishes")
    p.add_argument("--record", help="new or empty directory for one rerun .rrd per scenario and their shared layout (.rbl)")
    p.add_argument("--seed", type=_int_arg(0), default=0)
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle crossing-time ratio")
    p.add_argument("--world", default="intersection", choices=["intersection", "roundabout"],
                   help="the world to play in (config world.layout; default: %(default)s)")
    p.add_argument("--faults", help="ego sensing/actuation faults, e.g. 'noise=0.5,latency=1,drop=0.1,delay=1' "
                                    "(noise: std in m and m/s; latency, delay: steps; drop: probability)")
    p.add_argument("--compensate", action="store_true",
                   help="the ego knows its --faults latency and delay and acts on the state predicted for when its "
                        "command takes effect (agents.predictor)")
    p.add_argument("--force", action="store_true", help="replace an existing --out (and its .jsonl), and write into "
                   "a --record folder that holds files (never a link, a special file, an input or a run's own file)")
    p.add_argument("--filter", action="store_true",
                   help="the ego knows its --faults noise and reads a Kalman filter's estimate instead of the noisy "
                        "observation (agents.estimator; with --compensate the prediction starts from the estimate)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_eval)

    from aseq_marl import experiments_faults
    p = sub.add_parser("faults", help="the fault table: collision rate and crossing time of each ego under each "
                                      "fault level (python -m aseq_marl.experiments_faults)",
                       description=experiments_faults.__doc__.split("\n")[0])
    experiments_faults.add_arguments(p)
    p.set_defaults(func=_cmd_faults)

    p = sub.add_parser("baselines", help="torchrl baselines (DQN, PG, A3C, PPO): train, bench")
    bsub = p.add_subparsers(dest="baselines_command", required=True)
    b = bsub.add_parser("train", help="train one baseline ego; the run dir works with 'aseq eval --policy DIR'")
    b.add_argument("--algo", required=True, choices=["dqn", "pg", "a3c", "ppo"])
    b.add_argument("--frames", type=int, help="training budget in env frames (default: the algorithm's)")
    b.add_argument("--seed", type=int, help="training seed (default: 0)")
    b.add_argument("--config", help="JSON file with the algorithm's config fields (unknown fields are errors)")
    b.add_argument("--backend", choices=["gym", "batched"],
                   help="collection env: 'gym' GymWrapper(EgoEnv), one episode at a time, or 'batched', the batched "
                        "torch-native env (default: the config's, 'gym')")
    b.add_argument("--num-envs", type=int, help="sub-envs of the batched backend (default: the config's, 16)")
    b.add_argument("--out", required=True, help="run directory to write (new or empty)")
    b.add_argument("--force", action="store_true", help="replace the run of an existing --out folder (its files "
                   "of any run, ASEQ or baseline, are removed first)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b = bsub.add_parser("bench", help="collection and training frames/s on one core, as JSON")
    b.add_argument("--seconds", type=_positive_float, default=3.0, help="seconds per collection measurement")
    p.set_defaults(func=_cmd_baselines)

    p = sub.add_parser("adversary", help="learned adversarial targets: iterated best response against the ASEQ ego")
    asub = p.add_subparsers(dest="adversary_command", required=True)
    a = asub.add_parser("train", help="G generations: a target against the current ego, then the ego against the "
                        "target pool and the scripted suite -> DIR/generation_<g>/{target,ego}, DIR/report.md")
    a.add_argument("--out", required=True, help="folder to write")
    a.add_argument("--generations", type=_int_arg(1), help="generations G (default: the config's, 2)")
    a.add_argument("--seed", type=_int_arg(0), default=0, help="seed of suites and training (default: %(default)s)")
    a.add_argument("--quiet", action="store_true", help="no progress bars")
    a.add_argument("--config", help="JSON file with AdversaryConfig fields (aseq_marl/adversary.py)")
    a.add_argument("--ego", help="start from this 'aseq train' run folder instead of training the default ego")
    a.add_argument("--learner", choices=("tabular", "ppo"), help="how each target is trained: tabular Q-learning "
                   "(default) or torchrl PPO (config: learner, ppo_target)")
    a.add_argument("--objective", choices=("payoff", "adversarial"), help="the target's objective (default: the "
                   "config's, adversarial)")
    a.add_argument("--target-episodes", type=_int_arg(1), help="each tabular target's training budget (config: target.qlearning.episodes)")
    a.add_argument("--target-frames", type=_int_arg(1), help="each PPO target's training budget in target steps "
                   "(config: ppo_target.ppo.base.frames)")
    a.add_argument("--ego-episodes", type=_int_arg(1), help="each ego's training budget (default: the default config's)")
    a.add_argument("--eval-scenarios", type=_int_arg(1), help="scenarios per evaluation suite (default: 100)")
    a.add_argument("--workers", type=_int_arg(1), help="parallel evaluation processes (default: 2)")
    a.add_argument("--force", action="store_true", help="replace the files of an existing --out folder")
    a.set_defaults(func=_cmd_adversary_train)
    a = asub.add_parser("target", help="one learned target against one fixed ego, and the ego's avoidable collision "
                        "rate against it -> DIR/target/checkpoint.npz, DIR/target/scenarios.toml, DIR/report.json",
                        description="Train one learned target (tabular Q-learning, or torchrl PPO with --learner ppo) "
                        "against a fixed ego on the suite of generation 1 of 'adversary train', then evaluate the ego "
                        "against it on the evaluation suite: avoidable collisions, crossing time, the oracle's ratio. "
                        "The checkpoint plays in a scenario file as behavior = \"learned\", checkpoint = \"PATH\".")
    a.add_argument("--out", required=True, help="folder to write")
    a.add_argument("--ego", required=True, help="the fixed ego: an 'aseq train' run folder or checkpoint, or a scripted "
                   "ego name (as 'aseq eval --policy')")
    a.add_argument("--learner", choices=("tabular", "ppo"), help="tabular Q-learning (default) or torchrl PPO")
    a.add_argument("--objective", choices=("payoff", "adversarial"), help="the target's objective (default: adversarial)")
    a.add_argument("--seed", type=_int_arg(0), default=0, help="seed of suites and training (default: %(default)s)")
    a.add_argument("--config", help="JSON file with AdversaryConfig fields (aseq_marl/adversary.py): target, "
                   "ppo_target, learner, target_scenarios, eval_scenarios")
    a.add_argument("--target-episodes", type=_int_arg(1), help="tabular budget (config: target.qlearning.episodes)")
    a.add_argument("--target-frames", type=_int_arg(1), help="PPO budget in target steps (config: ppo_target.ppo.base.frames)")
    a.add_argument("--eval-scenarios", type=_int_arg(1), help="scenarios of the evaluation suite (default: 100)")
    a.add_argument("--quiet", action="store_true", help="no progress bars")
    a.add_argument("--force", action="store_true", help="replace the files of an existing --out folder")
    a.set_defaults(func=_cmd_adversary_target)

    p = sub.add_parser("compare", help="every framework on the same scenarios -> a comparative table beside the paper's")
    p.add_argument("--run", action="append", required=True, metavar="NAME=RUN_DIR",
                   help="a trained run (aseq train or aseq baselines train); repeat a NAME for its seeds")
    p.add_argument("--out", required=True, help="folder for report.md, results.json and the case C speed figure")
    p.add_argument("--force", action="store_true", help="replace those files of an earlier comparison in --out")
    p.add_argument("--n-malicious", type=_int_arg(1), default=200, help="random malicious scenarios (default: %(default)s)")
    p.add_argument("--n-other", type=_int_arg(1), default=100,
                   help="random scenarios of each other behaviour (default: %(default)s)")
    p.add_argument("--world", default="intersection", choices=["intersection", "roundabout"],
                   help="the world every episode plays in (config world.layout; default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("reproduce", help="the paper's experiments -> logs/<run>/report.md")
    p.add_argument("--out", default="logs", help="parent directory of the run (default: %(default)s)")
    p.add_argument("--seeds", type=_int_arg(1), default=3, help="training seeds per ablation (default: %(default)s)")
    p.add_argument("--episodes", type=_int_arg(1), default=None, help="training budget per run (default: the config's)")
    p.add_argument("--random-eval", type=_int_arg(0), default=200, help="random malicious scenarios to evaluate on (default: %(default)s)")
    p.add_argument("--wide-eval", type=_int_arg(0), default=300,
                   help="malicious scenarios of the wide suite beyond the training distribution (min(N, 100) of each "
                        "other behaviour; 0: none) (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="tiny budgets, to check the pipeline")
    p.add_argument("--workers", type=_int_arg(1), default=None, help="parallel training processes (default: CPU cores)")
    p.set_defaults(func=_cmd_reproduce)

    p = sub.add_parser("tom-order", help="train the ego at each ToM order and evaluate it on each target type -> report")
    p.add_argument("--orders", type=_int_arg(0), nargs="+", default=[0, 1, 2, 3], help="ToM orders (default: %(default)s)")
    p.add_argument("--targets", nargs="+", default=["lawful", "malicious", "aggressive", "deceptive", "reactive"],
                   help="registered target behaviours (any name of agents.registry, e.g. 'learned') or scenario "
                        "files (.toml); trained on as one mix, evaluated one by one (default: %(default)s)")
    p.add_argument("--seeds", type=_int_arg(1), default=3, help="training seeds per order (default: %(default)s)")
    p.add_argument("--episodes", type=_int_arg(1), default=None, help="training budget per run (default: the config's)")
    p.add_argument("--eval-n", type=_int_arg(1), default=100, help="held-out scenarios per target (default: %(default)s)")
    p.add_argument("--train-n", type=_int_arg(1), default=400, help="scenarios of the mixed training suite (default: %(default)s)")
    p.add_argument("--workers", type=_int_arg(1), default=None, help="parallel jobs (default: CPU cores)")
    p.add_argument("--out", required=True, help="new or empty folder for report.md, tom_order.png, results.json, runs/")
    p.add_argument("--resume", action="store_true", help="--out holds an interrupted tom-order run: keep its finished jobs")
    p.add_argument("--collect", action="store_true", help="train nothing: the report from the finished jobs in --out")
    p.add_argument("--no-oracle", action="store_true", help="skip the oracle (no crossing-time ratio)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_tom_order)

    p = sub.add_parser("generalize", help="the generalization test: trained at the intersection / the roundabout, "
                                          "evaluated at the roundabout -> report.md with a table and Fig. 15")
    p.add_argument("--out", required=True, help="new or empty folder for the runs, report.md, results.json and the figure")
    p.add_argument("--episodes", type=_int_arg(1), default=None, help="ASEQ training budget per run (default: the config's)")
    p.add_argument("--seeds", type=_int_arg(0), nargs="+", default=[0, 1], help="training seeds (default: 0 1)")
    p.add_argument("--ablations", nargs="+", choices=["A", "B", "C"], default=["C"],
                   help="ASEQ ablations to train in each world (default: C, the full ASEQ)")
    p.add_argument("--baseline", action="append", metavar="NAME=RUN_DIR",
                   help="a trained run to evaluate too (repeat; one per seed); its world is read from its config")
    p.add_argument("--n-malicious", type=_int_arg(1), default=100, help="random malicious scenarios (default: %(default)s)")
    p.add_argument("--n-other", type=_int_arg(1), default=30,
                   help="random scenarios of each other behaviour (default: %(default)s)")
    p.add_argument("--workers", type=_int_arg(1), default=None, help="parallel jobs (default: CPU cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_generalize)

    p = sub.add_parser("scenarios", help="generate a seeded randomized scenario suite (TOML)")
    p.add_argument("--n", type=_int_arg(1), default=200, help="number of scenarios (default: %(default)s)")
    p.add_argument("--seed", type=_int_arg(0), default=EVAL_SUITE_SEED, help="suite seed (default: %(default)s)")
    p.add_argument("--behaviors", default="malicious", help="behaviour mix, e.g. 'malicious:0.7,lawful:0.3' (default: %(default)s)")
    p.add_argument("--target-speed-min", type=float, default=10.0, help="m/s (default: %(default)s)")
    p.add_argument("--target-speed-max", type=float, default=18.0, help="m/s (default: %(default)s)")
    p.add_argument("--gap", type=float, default=1.5, help="arrival-time gaps within ±GAP s (default: %(default)s)")
    p.add_argument("--vehicles", type=_int_arg(2), default=2, metavar="K",
                   help="vehicles per scenario (default: %(default)s, the duel of an ego and a target); 3 or more "
                        "(at most 64): a traffic suite of vehicle lists (envs.scenarios.traffic_suite): the ego on "
                        "S:straight, a target (one --behaviors name) on a route from another approach that crosses or "
                        "merges with the ego's, and K-2 'idm' traffic vehicles on routes that conflict with the ego's "
                        "(--target-speed-* and --gap are for duels)")
    p.add_argument("--prefix", help="scenario name prefix (default: rand; traffic with --vehicles 3 or more)")
    p.add_argument("--out", help="file to write (default: stdout)")
    p.add_argument("--force", action="store_true", help=FORCE_FILE)
    p.set_defaults(func=_cmd_scenarios)

    p = sub.add_parser("tom", help="theory-of-mind model")
    tsub = p.add_subparsers(dest="tom_command", required=True)
    f = tsub.add_parser("fit", help="fit the Bayesian network from simulated, labelled history")
    f.add_argument("--out", required=True, help="JSON model file to write")
    f.add_argument("--episodes", type=_int_arg(1), default=400, help="history episodes (default: %(default)s)")
    f.add_argument("--seed", type=_int_arg(0), default=0)
    f.add_argument("--force", action="store_true", help=FORCE_FILE)
    f.set_defaults(func=_cmd_tom_fit)

    p = sub.add_parser("replay", help="open, serve or summarize a rerun recording")
    p.add_argument("path", help=".rrd file")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its address")
    p.add_argument("--print", action="store_true", help="summarize in the terminal (no display needed)")
    p.add_argument("--port", type=int, default=9090)
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser("bench", help="benchmarks: a table of medians, or one JSON object")
    p.add_argument("names", nargs="*", metavar="NAME",
                   help="benchmarks to run (default: all): env train reward game tom decision oracle recording "
                        "highway_env, and any registered in aseq_marl.bench.BENCHMARKS")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--repeats", type=int, default=None, help="timed repetitions, median reported (default: per benchmark)")
    p.add_argument("--warmup", type=int, default=1, help="untimed warm-up runs (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="tiny sizes, to check that every benchmark runs")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("sweep", help="a grid of train/eval jobs -> one table with mean ± 95 %% CI")
    p.add_argument("file", help="sweep file (.toml or .json; see aseq_marl.sweep)")
    p.add_argument("--out", help="new or empty folder for sweep.json, results.{csv,md,json}, jobs.json, run.json")
    p.add_argument("--backend", default="local", choices=["local", "ray"],
                   help="local process pool or Ray (extra: pip install -e '.[ray]') (default: %(default)s)")
    p.add_argument("--workers", type=int, default=None, help="parallel jobs (default: CPU cores)")
    p.add_argument("--address", default=None, help="Ray: join this running cluster instead of starting one")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("config", help="list config fields, defaults and units")
    p.set_defaults(func=_cmd_config)
    return ap


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 500 else text[:500] + " ..."


_OUT_OF_MEMORY = ("can't allocate memory", "cannot allocate memory", "out of memory", "unable to allocate")
"""How torch's and numpy's allocators say it in a ``RuntimeError`` (torch: ``DefaultCPUAllocator:
can't allocate memory``; CUDA: ``out of memory``)."""


def _out_of_memory(exc: BaseException) -> bool:
    """Whether ``exc`` is the memory running out: a ``MemoryError``, or an allocator's ``RuntimeError``."""
    return isinstance(exc, MemoryError) or (isinstance(exc, RuntimeError) and
                                            any(s in str(exc).lower() for s in _OUT_OF_MEMORY))


def _where(exc: BaseException) -> str:
    """The project function an exception came from (its innermost frame in ``aseq_marl``,
    ``agents`` or ``envs``), as ``module.qualified_name``; empty when none is."""
    root = Path(__file__).resolve().parent.parent
    where, tb = "", exc.__traceback__
    while tb is not None:
        code = tb.tb_frame.f_code
        try:
            rel = Path(code.co_filename).resolve().relative_to(root)
        except ValueError:
            rel = None
        if rel is not None and rel.parts and rel.parts[0] in ("aseq_marl", "agents", "envs"):
            where = ".".join(rel.with_suffix("").parts) + "." + getattr(code, "co_qualname", code.co_name)
        tb = tb.tb_next
    return where


def _memory_message(exc: BaseException) -> str:
    """One line for a memory exhaustion: where it happened, the allocator's words (what was
    asked for) when it gave any, and what to do."""
    where = f" in {_where(exc)}" if _where(exc) else ""
    said = f": {_one_line(exc)[:200]}" if str(exc).strip() else ""
    return (f"out of memory{where} ({type(exc).__name__}{said}); smaller sizes in the config ask for less "
            f"(aseq config lists the fields)")


def main(argv: list[str] | None = None) -> int:
    """Run one command. Every project error (all are ``ValueError`` subclasses: config,
    scenario, checkpoint, run-folder and env errors), every ``OSError`` (a full disk names
    the file) and the memory running out (``MemoryError``, or an allocator's ``RuntimeError``,
    named with the function it happened in) end as one line on stderr and exit code 2; an
    unexpected exception as one line and exit code 3 (``ASEQ_TRACEBACK=1`` shows its
    traceback); Ctrl-C as one line and 130."""
    import os
    args = build_parser().parse_args(argv)
    from aseq_marl.runs import TrainingInterrupted
    try:
        return int(args.func(args) or 0)
    except TrainingInterrupted as exc:
        print(f"aseq {args.command}: {_one_line(exc)}", file=sys.stderr)
        return 128 + exc.signum
    except OSError as exc:
        where = f" ({exc.filename})" if getattr(exc, "filename", None) and str(exc.filename) not in str(exc.strerror) else ""
        print(f"aseq {args.command}: error: {exc.strerror or _one_line(exc)}{where}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"aseq {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"aseq {args.command}: interrupted", file=sys.stderr)
        return 130
    except (MemoryError, RuntimeError) as exc:
        if os.environ.get("ASEQ_TRACEBACK"):
            raise
        if not _out_of_memory(exc):
            return _internal_error(args, exc)
        print(f"aseq {args.command}: error: {_memory_message(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: still one line unless asked
        if os.environ.get("ASEQ_TRACEBACK"):
            raise
        return _internal_error(args, exc)


def _internal_error(args, exc: BaseException) -> int:
    """A bug: one line with the exception, exit code 3."""
    print(f"aseq {args.command}: internal error: {type(exc).__name__}: {_one_line(exc)} "
          f"(ASEQ_TRACEBACK=1 shows the traceback)", file=sys.stderr)
    return 3


if __name__ == "__main__":
    sys.exit(main())
