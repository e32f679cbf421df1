"""Learned and adversarial targets against a fixed ego, and iterated best response (``aseq adversary train``).

:func:`train_target` trains a learned target (:mod:`agents.learned_target`: tabular
Q-learning, eq20 with the off-line λ-return, on the target's own observation)
against a fixed ego — a run folder or checkpoint of ``aseq train``, or a scripted
ego name — with the altered payoffs of the paper's §III or the adversarial
objective. The adversarial reward is honest: a collision or near miss counts only
if it was **avoidable**, i.e. the oracle ego that knows the target's realised
trajectory (:func:`agents.oracle.plan_crossing` against
:class:`agents.learned_target.ReplayTarget`, from the episode's initial state)
crosses without collision (:func:`avoidable`); an unavoidable collision is penalised.

:func:`train_target_ppo` is the torchrl PPO variant (:mod:`agents.learned_target_ppo`: the
same egos, objectives, judge, path and speed cap); ``AdversaryConfig.learner`` picks one for
:func:`train_and_save`, which every generation and :func:`duel` (``aseq adversary target``:
one target against one fixed ego, and the ego's avoidable collision rate against it) use.

:func:`iterated_best_response` alternates: train the target of generation ``g``
against the current ego, then train the ego (ASEQ, default config) on a suite of
the default scripted training scenarios plus scenarios against *every* target so
far (the opponent pool), for ``G`` generations. It writes::

    DIR/generation_0/ego/               the starting ego (``aseq train`` run folder)
    DIR/generation_<g>/target/          checkpoint.npz (a learned target) and scenarios.toml,
                                        an evaluation suite naming it (``checkpoint = "checkpoint.npz"``)
    DIR/generation_<g>/ego_suite.toml   the ego's training suite of generation g
    DIR/generation_<g>/ego/             the ego hardened against generations 1..g
    DIR/suites/*.toml                   the evaluation suites (scripted, pool)
    DIR/report.json, DIR/report.md      every ego against every suite

and evaluates every ego against every generation's target, against the pool and
against the scripted suites: avoidable collisions (and all collisions), time-outs,
crossing time and its ratio to the oracle's on the same scenarios (the oracle
plans against each scenario's actual target, the learned checkpoint included).
Evaluations run as jobs on :func:`aseq_marl.sweep.run_jobs` (a process pool).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agents.learned_target import LearnedTargetConfig, ReplayTarget, TargetLearner, save_target
from agents.learned_target_ppo import PPOTargetConfig
from aseq_marl.episode import run_episode
from aseq_marl.model.config import Config, param
from envs import scenarios as S
from envs.intersection import IntersectionEnv
from envs.kinematics import VehicleState

LEARNERS = ("tabular", "ppo")
"""How a target is trained: tabular Q-learning (:func:`train_target`) or torchrl PPO (:func:`train_target_ppo`)."""
SCRIPTED_SUITES = ("malicious", "lawful", "aggressive", "deceptive")
"""Scripted behaviours of the evaluation suites (each a random suite with the eval seed)."""


@dataclass(frozen=True)
class AdversaryConfig(Config):
    """Iterated best response: budgets and suite sizes."""

    generations: int = param(2, "generations", "alternations target -> ego", low=1, high=100)
    target: LearnedTargetConfig = param(LearnedTargetConfig(), "-", "the learned target and its training")
    learner: str = param("tabular", "-", "how each target is trained: 'tabular' Q-learning (config: target) or "
                         "torchrl 'ppo' (config: ppo_target)", choices=LEARNERS)
    ppo_target: PPOTargetConfig = param(PPOTargetConfig(), "-", "the PPO target and its training (learner 'ppo'); "
                                        "its own objective and limits in ppo_target.target")
    target_scenarios: int = param(400, "scenarios", "conflict scenarios (random_suite initial conditions) each target trains on", low=1, high=100_000)
    ego_episodes: int | None = param(None, "episodes", "the ego's training budget per generation (None: the default config's)", low=1, high=100_000_000)
    pool_scenarios: int = param(200, "scenarios", "scenarios against each generation's target in the ego's training suite", low=1, high=100_000)
    eval_scenarios: int = param(100, "scenarios", "scenarios of each evaluation suite", low=1, high=100_000)
    workers: int = param(2, "processes", "parallel evaluation jobs (aseq_marl.sweep.run_jobs)", low=1, high=1024)


# ----------------------------------------------------------------------------
# the ego a target trains against, and the avoidability test
# ----------------------------------------------------------------------------

class _LeanASEQ:
    """Greedy play of an ASEQ table without the per-step diagnostics of
    :class:`agents.aseq_agent.ASEQPolicy` (the game evaluated for recordings): the same
    :class:`agents.aseq_agent.TablePlayer`, so the same actions, several times faster."""

    def __init__(self, policy, env):
        self.player, self.env = policy.player, env
        self._started, self._live = False, True

    def reset(self, seed=None):
        self._started = False

    def act(self, obs) -> int:
        if not self._started:
            self.player.start(obs)
            self._started = True
        self._live = "target" in self.env.agents
        return self.player.decide(0.0)

    def after_step(self, actions, obs, rewards, infos) -> None:
        if "ego" in obs:
            self.player.observe(obs["ego"], target_seen=self._live or "target" in self.env.agents,
                                done="ego" not in self.env.agents)


def make_ego(spec, env):
    """The fixed ego of a target's training: ``spec`` as ``aseq eval --policy`` takes it, or a
    callable ``spec(env) -> policy``; an ASEQ table plays without diagnostics (:class:`_LeanASEQ`)."""
    from agents.aseq_agent import ASEQPolicy
    from aseq_marl.experiments import make_policy
    pol = spec(env) if callable(spec) else make_policy(spec, env)
    return _LeanASEQ(pol, env) if isinstance(pol, ASEQPolicy) else pol


def replay_from_log(env, log) -> ReplayTarget:
    """The realised target trajectory of an :class:`aseq_marl.episode.EpisodeLog` as a replay."""
    acts = np.asarray(log.actions["target"])
    n = int(np.sum(acts >= 0))
    v = log.vehicles["target"]
    dummy = VehicleState(0.0, 0.0, 0.0)
    obs = np.array([env.observe("target", {"ego": dummy, "target": VehicleState(float(v["s"][k]), float(v["speed"][k]),
                                                                                  float(v["accel"][k]))})
                    for k in range(n)]).reshape(n, -1)
    return ReplayTarget(obs, acts[:n], env.accelerations("target"))


def avoidable(env, scenario, replay: ReplayTarget) -> bool:
    """Whether the oracle ego, knowing the target's realised trajectory (``replay``), crosses
    ``scenario`` without collision. An ambiguous replay (:attr:`ReplayTarget.ambiguous`) proves
    nothing, so it counts as unavoidable (a conservative judge: the adversary is not rewarded)."""
    from agents.oracle import plan_crossing
    if replay.ambiguous:
        return False
    env.reset(options={"scenario": scenario})
    return plan_crossing(env, target_policy=replay).crossing_time_s is not None


def adversarial_reward(cfg: LearnedTargetConfig, collided: bool, min_distance_m: float, is_avoidable) -> float:
    """The adversarial objective's terminal reward (see :mod:`agents.learned_target`).
    ``is_avoidable`` is called only when the outcome needs judging."""
    near = not collided and min_distance_m < cfg.near_miss_m
    if not (collided or near):
        return 0.0
    ok = is_avoidable()
    if collided:
        return cfg.collision_reward if ok else -cfg.unavoidable_penalty
    return cfg.near_miss_reward * (1.0 - min_distance_m / cfg.near_miss_m) if ok else 0.0


@dataclass
class TargetResult:
    q: np.ndarray
    curve: list[dict]
    seconds: float


def train_target(cfg: LearnedTargetConfig, ego, scenarios, seed: int = 0, *, env_config=None,
                 progress: str | None = None) -> TargetResult:
    """Train a learned target against the fixed ego ``ego`` (:func:`make_ego`) on ``scenarios`` (their target
    behaviour is ignored: the learner drives the target). One episode at a time; ε decays
    linearly over ``cfg.qlearning.epsilon_decay_fraction`` of ``cfg.qlearning.episodes``."""
    scenarios = list(scenarios)
    env = IntersectionEnv(scenarios=scenarios, config=env_config)
    judge = IntersectionEnv(scenarios=scenarios, config=env_config)
    acc_t = env.accelerations("target")
    learner = TargetLearner(cfg, acc_t, np.random.default_rng(seed), env.config.world.dt_s)
    ego_pol = make_ego(ego, env)
    n = cfg.qlearning.episodes
    env.reset(seed=seed)
    curve: list[dict] = []
    bar = None
    if progress is not None:
        from tqdm import tqdm
        bar = tqdm(total=n, desc=progress, unit="ep", mininterval=0.5, leave=False)
    t0 = time.perf_counter()
    obs_rows: list[np.ndarray] = []
    step_r: list[float] = []

    class _Recording:
        def reset(self, seed=None):
            learner.reset(seed)
            obs_rows.clear()
            step_r.clear()

        def act(self, obs):
            obs_rows.append(np.array(obs, dtype=float))
            return learner.act(obs)

    def on_step(d):
        if "target" in d["actions"]:
            step_r.append(float(d["infos"]["target"]["U"]) if cfg.objective == "payoff" else 0.0)

    for ep in range(n):
        learner.epsilon = learner.table.epsilon(ep)
        log = run_episode(env, {"ego": ego_pol, "target": _Recording()}, on_step=on_step)
        d = log.distance()
        d_min = float(np.nanmin(d)) if np.isfinite(d).any() else math.inf
        judged = {}

        def is_avoidable(sc=env.scenario, judged=judged):
            judged["avoidable"] = avoidable(judge, sc, ReplayTarget(np.array(obs_rows), learner.actions, acc_t))
            return judged["avoidable"]

        if cfg.objective == "adversarial":
            terminal = adversarial_reward(cfg, log.collided, d_min, is_avoidable)
        else:
            terminal = cfg.payoff_collision_reward if log.collided else 0.0
        learner.learn(step_r, terminal)
        curve.append({"episode": ep, "scenario": log.scenario, "collided": log.collided,
                      "avoidable": judged.get("avoidable"), "min_distance_m": d_min,
                      "return": float(sum(step_r) + terminal)})
        if bar is not None:
            bar.update(1)
            if ep % 100 == 99:
                recent = curve[-200:]
                bar.set_postfix(coll=f"{np.mean([c['collided'] for c in recent]):.2f}",
                                avoid=f"{np.mean([bool(c['avoidable']) and c['collided'] for c in recent]):.2f}")
    if bar is not None:
        bar.close()
    return TargetResult(learner.table.q.copy(), curve, time.perf_counter() - t0)


def adversarial_judge(cfg: LearnedTargetConfig, judge_env):
    """The adversarial objective's terminal reward for :class:`agents.learned_target_ppo.TargetEnv`:
    ``judge(scenario, obs, actions, collided, d_min) -> (reward, avoidable or None)`` with
    :func:`adversarial_reward` and :func:`avoidable` on a replay of the realised trajectory,
    planned on ``judge_env`` (an env of the same suite)."""
    acc = judge_env.accelerations("target")

    def judge(scenario, obs, actions, collided: bool, d_min: float):
        judged = {}

        def is_avoidable():
            judged["avoidable"] = avoidable(judge_env, scenario, ReplayTarget(obs, actions, acc))
            return judged["avoidable"]
        return adversarial_reward(cfg, collided, d_min, is_avoidable), judged.get("avoidable")
    return judge


def train_target_ppo(cfg: PPOTargetConfig, ego, scenarios, seed: int = 0, *, env_config=None,
                     progress: str | None = None):
    """:func:`train_target` with torchrl PPO (:func:`agents.learned_target_ppo.train`): the same
    egos (:func:`make_ego`), objectives (``cfg.target.objective``; the adversarial one judged by
    :func:`adversarial_judge`), path and speed cap. Returns a
    :class:`agents.learned_target_ppo.PPOTargetResult` (the network's arrays, the curve)."""
    from agents import learned_target_ppo
    scenarios = list(scenarios)
    judge = None
    if cfg.target.objective == "adversarial":
        judge = adversarial_judge(cfg.target, IntersectionEnv(scenarios=scenarios, config=env_config))
    return learned_target_ppo.train(cfg, lambda env: make_ego(ego, env), scenarios, seed, judge=judge,
                                    env_config=env_config, progress=progress)


def train_and_save(cfg: AdversaryConfig, ego, scenarios, seed: int, out: Path, progress: str | None = None,
                   **meta) -> dict:
    """Train one target with ``cfg.learner`` against ``ego`` on ``scenarios`` and write it to
    ``out`` (``checkpoint.npz``); returns its training summary (episodes, seconds, collisions
    and avoidable collisions of the last 500 training episodes)."""
    env = IntersectionEnv(scenarios="paper")
    acc, dt = env.accelerations("target"), env.config.world.dt_s
    if cfg.learner == "ppo":
        from agents.learned_target_ppo import save_ppo_target
        res = train_target_ppo(cfg.ppo_target, ego, scenarios, seed, progress=progress)
        save_ppo_target(out, res.arrays, cfg.ppo_target, acc, dt, trained_against=str(ego), seed=seed,
                        frames=res.frames, **meta)
    else:
        res = train_target(cfg.target, ego, scenarios, seed, progress=progress)
        save_target(out, res.q, cfg.target, acc, dt, trained_against=str(ego), seed=seed,
                    episodes=cfg.target.qlearning.episodes, **meta)
    last = res.curve[-500:]
    return {"learner": cfg.learner, "trained_against": str(ego), "episodes": len(res.curve), "seconds": res.seconds,
            "collisions_last_500": sum(c["collided"] for c in last),
            "avoidable_last_500": sum(bool(c["avoidable"]) and c["collided"] for c in last)}


# ----------------------------------------------------------------------------
# evaluation: collisions (avoidable only), crossing time, the oracle's ratio
# ----------------------------------------------------------------------------

def oracle_times(suite: str | Path, seed: int = 0) -> list[float | None]:
    """The oracle's crossing time on each scenario of ``suite`` (planning against each
    scenario's actual target policy, a learned checkpoint included)."""
    from aseq_marl.experiments import run_suite
    _, metrics = run_suite("oracle", S.load_scenarios(suite), seed)
    return [m.crossing_time_s for m in metrics]


def evaluate_ego(ego, suite: str | Path, seed: int = 0) -> dict:
    """Per-scenario outcomes of ``ego`` (a ``--policy`` spec, or a callable ``ego(env) -> policy``)
    on ``suite``; each collision is judged avoidable or not (:func:`avoidable` on the realised
    target trajectory)."""
    from agents.registry import check_scenarios
    from aseq_marl.experiments import run_suite
    from aseq_marl.metrics import episode_metrics
    scenarios = S.load_scenarios(suite)
    if callable(ego):
        check_scenarios(scenarios)
        env = IntersectionEnv(scenarios=scenarios)
        pol = ego(env)
        logs = [run_episode(env, {"ego": pol}, seed=seed, scenario=sc.name) for sc in scenarios]
    else:
        logs, _ = run_suite(ego, scenarios, seed)
    judge = IntersectionEnv(scenarios=scenarios)
    rows = []
    for sc, log in zip(scenarios, logs):
        m = episode_metrics(log)
        ok = None
        if log.collided:
            judge.reset(options={"scenario": sc})
            ok = avoidable(judge, sc, replay_from_log(judge, log))
        rows.append({"scenario": sc.name, "collided": log.collided, "avoidable": ok,
                     "crossing_time_s": m.crossing_time_s,
                     "timeout": bool(not log.collided and m.crossing_time_s is None),
                     "min_distance_m": None if log.collided else m.min_distance_m})
    return {"ego": getattr(ego, "__name__", str(ego)), "suite": str(suite), "rows": rows}


def summarize_eval(ev: dict, oracle: list[float | None]) -> dict:
    """Rates and means of :func:`evaluate_ego`'s rows with the oracle's times of the same suite."""
    from aseq_marl.metrics import mean_ci
    rows = ev["rows"]
    n = len(rows)
    coll = sum(r["collided"] for r in rows)
    avoid = sum(bool(r["avoidable"]) for r in rows if r["collided"])
    # stricter: also avoidable against the target's actual (reactive) policy, i.e. the oracle that
    # plans against the policy itself crossed this scenario without collision
    avoid_policy = sum(bool(r["avoidable"]) and o is not None for r, o in zip(rows, oracle) if r["collided"])
    times = [r["crossing_time_s"] for r in rows if r["crossing_time_s"]]
    ratios = [r["crossing_time_s"] / o for r, o in zip(rows, oracle) if r["crossing_time_s"] and o]
    t_mean, t_ci, _ = mean_ci(times)
    r_mean, r_ci, r_n = mean_ci(ratios)
    return {"episodes": n, "collisions": coll, "avoidable_collisions": avoid,
            "avoidable_collision_rate": avoid / n if n else math.nan,
            "avoidable_vs_policy": avoid_policy,
            "timeouts": sum(r["timeout"] for r in rows),
            "crossing_time_s": {"mean": t_mean, "ci95": t_ci, "n": len(times)},
            "ratio_to_oracle": {"mean": r_mean, "ci95": r_ci, "n": r_n},
            "oracle_no_crossing": sum(o is None for o in oracle)}


# ----------------------------------------------------------------------------
# suites
# ----------------------------------------------------------------------------

def with_learned(scenarios, checkpoint: str | Path, prefix: str | None = None) -> list:
    """``scenarios`` with their target driven by the learned checkpoint (initial conditions kept)."""
    out = []
    for sc in scenarios:
        tgt = replace(sc.target, behavior="learned", params={"checkpoint": str(checkpoint)})
        out.append(replace(sc, target=tgt, name=sc.name if prefix is None else f"{prefix}_{sc.name}"))
    return out


def write_suite(path: Path, scenarios) -> Path:
    from aseq_marl.runs import atomic_write_text
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, S.dump_scenarios(list(scenarios)))
    return path


def eval_initial_conditions(n: int, offset: int = 0) -> list:
    """The evaluation suites' initial conditions: the random malicious evaluation suite's."""
    return S.random_suite(n, S.EVAL_SUITE_SEED + offset, prefix="eval")


def target_training_suite(n: int, seed: int, generation: int) -> list:
    return S.random_suite(n, seed * 1000 + generation, prefix=f"adv{generation}")


def ego_training_suite(generation: int, pool_scenarios: int, seed: int) -> list:
    """The default scripted training suite plus ``pool_scenarios`` scenarios against each
    target of generations 1..``generation`` (checkpoints relative to the generation's folder)."""
    from agents.aseq_agent import SuiteConfig
    out = list(SuiteConfig().scenarios())
    for h in range(1, generation + 1):
        ics = S.random_suite(pool_scenarios, seed * 1000 + 500 + h, prefix="pool")
        out += with_learned(ics, f"../generation_{h}/target", prefix=f"g{h}")
    return out


# ----------------------------------------------------------------------------
# iterated best response
# ----------------------------------------------------------------------------

def _train_ego(cfg: AdversaryConfig, out: Path, seed: int, suite_file: Path | None, progress: bool) -> Path:
    from agents.aseq_agent import AgentConfig, SuiteConfig
    from aseq_marl.training import train
    agent = AgentConfig()
    if cfg.ego_episodes is not None:
        agent = replace(agent, qlearning=replace(agent.qlearning, episodes=cfg.ego_episodes))
    if suite_file is not None:
        agent = replace(agent, suite=replace(SuiteConfig(), file=str(suite_file.resolve())))
    train(agent, seed=seed, out_dir=out, progress=progress)
    return out


def _fmt(x, digits=3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def report_markdown(report: dict) -> str:
    """The adversary report as markdown: one table per ego."""
    lines = ["# Iterated best response: learned adversarial targets vs ASEQ egos", "",
             f"generations: {report['generations']}, seed: {report['seed']}, "
             f"evaluation: {report['config']['eval_scenarios']} scenarios per suite", "",
             "Collisions count as the ego's failure only if **avoidable**: the oracle ego that knows the "
             "target's realised trajectory crosses without collision. Ratio: crossing time over the "
             "oracle's on the same scenario (the oracle plans against the actual target policy). "
             "'Avoidable against the policy' is stricter: the oracle planning against the target's actual, "
             "reactive policy (not its replay) also crosses that scenario without collision.", ""]
    for ego, suites in report["results"].items():
        lines += [f"## ego `{ego}`", "",
                  "| suite | avoidable collisions | of which avoidable against the policy | all collisions | time-outs "
                  "| crossing time (s) | ratio to oracle | oracle finds no crossing |",
                  "|---|---|---|---|---|---|---|---|"]
        for suite, s in suites.items():
            ct, r = s["crossing_time_s"], s["ratio_to_oracle"]
            lines.append(f"| {suite} | {s['avoidable_collisions']}/{s['episodes']} ({100 * s['avoidable_collision_rate']:.1f} %) "
                         f"| {s['avoidable_vs_policy']} | {s['collisions']} | {s['timeouts']} "
                         f"| {_fmt(ct['mean'], 2)} ± {_fmt(ct['ci95'], 2)} (n = {ct['n']}) "
                         f"| {_fmt(r['mean'])} ± {_fmt(r['ci95'])} (n = {r['n']}) | {s['oracle_no_crossing']} |")
        lines.append("")
    lines += ["## target training", "", "| generation | trained against | episodes | seconds | collisions, last 500 | avoidable, last 500 |",
              "|---|---|---|---|---|---|"]
    for t in report["targets"]:
        lines.append(f"| {t['generation']} | `{t['trained_against']}` | {t['episodes']} | {t['seconds']:.0f} "
                     f"| {t['collisions_last_500']} | {t['avoidable_last_500']} |")
    lines += ["", "## goals", ""] + [f"* {g}" for g in report["goals"]] + [""]
    return "\n".join(lines)


def _goals(report: dict, G: int) -> list[str]:
    res = report["results"]
    e0, eG = "generation_0/ego", f"generation_{G}/ego"
    g1 = res[e0]["generation_1"]["avoidable_collision_rate"]
    out = [f"first adversary raises the starting ego's avoidable collision rate to >= 20 %: "
           f"{100 * g1:.1f} % -> {'met' if g1 >= 0.2 else 'not met'}"]
    suites = [k for k in res[eG]]
    worst = {k: res[eG][k]["avoidable_collisions"] for k in suites}
    zero = all(v == 0 for v in worst.values())
    out.append(f"hardened ego has zero avoidable collisions against every generation, the pool and the scripted "
               f"suites: {'met' if zero else 'not met'} ({', '.join(f'{k}: {v}' for k, v in worst.items())})")
    changes = []
    for b in SCRIPTED_SUITES:
        t0, t1 = (res[e][f"scripted_{b}"]["crossing_time_s"]["mean"] for e in (e0, eG))
        if t0 and t1:
            changes.append((b, t0, t1))
    if changes:
        worst = max(t1 / t0 for _, t0, t1 in changes)
        out.append("crossing time on the scripted suites, before -> after hardening: "
                   + ", ".join(f"{b} {t0:.2f} -> {t1:.2f} s ({100 * (t1 / t0 - 1):+.1f} %)" for b, t0, t1 in changes)
                   + f"; goal <= +10 % on each: {'met' if worst <= 1.1 else 'not met'}")
    return out


def rewrite_report(out: str | Path) -> dict:
    """Re-derive the goals and ``report.md`` from a finished run's ``report.json`` (no new runs)."""
    from aseq_marl.runs import atomic_write_text
    root = Path(out)
    from aseq_marl.model.files import read_json
    report = read_json(root / "report.json", what="adversary report")
    report["goals"] = _goals(report, report["generations"])
    atomic_write_text(root / "report.json", json.dumps(report, indent=2))
    atomic_write_text(root / "report.md", report_markdown(report))
    return report


def duel(out: str | Path, cfg: AdversaryConfig | None = None, ego: str = "yielding", seed: int = 0, *,
         progress: bool = True, force: bool = False) -> dict:
    """One target against one fixed ego (``aseq adversary target``): train a target with
    ``cfg.learner`` against ``ego`` (a ``--policy`` spec: run folder, checkpoint or scripted
    ego name) on the suite and seed of generation 1 of :func:`iterated_best_response`, then
    evaluate the ego against it on the evaluation suite (:func:`evaluate_ego`, :func:`summarize_eval`:
    avoidable collisions, crossing time, the oracle's ratio). Writes ``out/target/checkpoint.npz``,
    ``out/target/scenarios.toml`` (a suite naming it), ``out/report.json``; returns the report."""
    from aseq_marl.runs import atomic_write_text, prepare_out_dir
    cfg = cfg or AdversaryConfig()
    root = prepare_out_dir(out, force=force)
    atomic_write_text(root / "adversary_config.json", json.dumps({"adversary": cfg.to_dict(), "seed": seed}, indent=2))
    t0 = time.perf_counter()
    t = train_and_save(cfg, ego, target_training_suite(cfg.target_scenarios, seed, 1), seed + 1, root / "target",
                       progress="target" if progress else None)
    suite = write_suite(root / "target" / "scenarios.toml",
                        with_learned(eval_initial_conditions(cfg.eval_scenarios), "checkpoint.npz"))
    summary = summarize_eval(evaluate_ego(ego, str(suite)), oracle_times(str(suite)))
    report = {"ego": str(ego), "learner": cfg.learner, "seed": seed, "target": t, "against_target": summary,
              "seconds": time.perf_counter() - t0}
    atomic_write_text(root / "report.json", json.dumps(report, indent=2))
    return report


def iterated_best_response(out: str | Path, cfg: AdversaryConfig | None = None, seed: int = 0, *,
                           ego: str | None = None, progress: bool = True, force: bool = False) -> dict:
    """Run ``cfg.generations`` generations of target -> ego best responses into ``out``
    (layout in the module docstring); ``ego``: start from this run folder instead of training
    the default ego. Returns the report (also written as ``report.json`` / ``report.md``)."""
    from aseq_marl.runs import atomic_write_text, prepare_out_dir
    from aseq_marl.sweep import apply_args, run_jobs
    cfg = cfg or AdversaryConfig()
    root = prepare_out_dir(out, force=force)
    atomic_write_text(root / "adversary_config.json", json.dumps({"adversary": cfg.to_dict(), "seed": seed}, indent=2))
    G = cfg.generations
    t_start = time.perf_counter()
    say = (lambda m: print(m, flush=True)) if progress else (lambda m: None)
    if ego is None:
        say("generation 0: training the default ego")
        ego0 = _train_ego(cfg, root / "generation_0" / "ego", seed, None, progress)
    else:
        ego0 = Path(ego)
    egos = {"generation_0/ego": str(ego0)}
    targets = []
    current = str(ego0)
    ics = eval_initial_conditions(cfg.eval_scenarios)
    suites = {f"scripted_{b}": write_suite(root / "suites" / f"scripted_{b}.toml",
                                           [replace(sc, target=replace(sc.target, behavior=b)) for sc in ics])
              for b in SCRIPTED_SUITES}
    gen_suites = {}
    for g in range(1, G + 1):
        gdir = root / f"generation_{g}"
        say(f"generation {g}: training the target against {current}")
        t = train_and_save(cfg, current, target_training_suite(cfg.target_scenarios, seed, g), seed + g,
                           gdir / "target", progress=f"target {g}" if progress else None, generation=g)
        gen_suites[f"generation_{g}"] = write_suite(gdir / "target" / "scenarios.toml",
                                                    with_learned(ics, "checkpoint.npz"))
        targets.append({"generation": g, **t})
        suite_file = write_suite(gdir / "ego_suite.toml", ego_training_suite(g, cfg.pool_scenarios, seed))
        say(f"generation {g}: hardening the ego against generations 1..{g} and the scripted suite")
        current = str(_train_ego(cfg, gdir / "ego", seed + g, suite_file, progress))
        egos[f"generation_{g}/ego"] = current
    pool_ics = eval_initial_conditions(cfg.eval_scenarios, offset=1)
    pool = [with_learned([sc], f"../generation_{1 + k % G}/target/checkpoint.npz", prefix=f"g{1 + k % G}")[0]
            for k, sc in enumerate(pool_ics)]
    all_suites = {**gen_suites, "pool": write_suite(root / "suites" / "pool.toml", pool), **suites}
    say(f"evaluating {len(egos)} egos on {len(all_suites)} suites (+ the oracle on each)")
    jobs = [(oracle_times, (str(p),)) for p in all_suites.values()]
    jobs += [(evaluate_ego, (e, str(p))) for e in egos.values() for p in all_suites.values()]
    outs = run_jobs(jobs, apply_args, workers=cfg.workers, desc="evaluate" if progress else None)
    oracle = dict(zip(all_suites, outs[:len(all_suites)]))
    results: dict = {}
    k = len(all_suites)
    for name in egos:
        results[name] = {}
        for sname in all_suites:
            results[name][sname] = summarize_eval(outs[k], oracle[sname])
            k += 1
    report = {"generations": G, "seed": seed, "config": cfg.to_dict(), "egos": egos, "targets": targets,
              "suites": {k: str(v.relative_to(root)) for k, v in all_suites.items()}, "results": results,
              "seconds": time.perf_counter() - t_start}
    report["goals"] = _goals(report, G)
    atomic_write_text(root / "report.json", json.dumps(report, indent=2))
    atomic_write_text(root / "report.md", report_markdown(report))
    return report


__all__ = ["AdversaryConfig", "train_target", "train_target_ppo", "train_and_save", "duel", "avoidable", "adversarial_reward", "replay_from_log",
           "evaluate_ego", "iterated_best_response", "with_learned"]
