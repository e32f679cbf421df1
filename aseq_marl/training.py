"""Training and evaluating the ASEQ agent (Algorithm 1) against scripted targets.

:func:`train` runs tabular Q-learning on the ASEQ reward over a scenario
suite (by default a seeded randomized suite of malicious and lawful targets,
so the policy generalizes beyond cases A–D), writes a checkpoint, the
resolved config and a learning curve, and can resume from a checkpoint.
:class:`ASEQPolicy` plays a trained table greedily inside
:func:`aseq_marl.episode.run_episode`, exposing its Q-values, belief and
reward terms as diagnostics (for metrics, figures and rerun recordings).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from agents.aseq import (ABLATIONS, CheckpointError, DiscretisationConfig, Discretiser, QLearningConfig,
                         QTable, load_checkpoint, save_checkpoint)
from agents.margins import MarginGeometry
from agents.scripted import make_target_policy
from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig
from aseq_marl.method.tom import tom_reward
from aseq_marl.model.config import Config, ConfigError, EnvConfig, param
from aseq_marl.model.payoffs import make_payoff
from aseq_marl.method.tom import ToMConfig
from envs.intersection import IntersectionEnv
from envs.scenarios import random_suite

VERSION = "0.1.0"


@dataclass(frozen=True)
class SuiteConfig(Config):
    """The seeded randomized training suite (see :func:`envs.scenarios.random_suite`)."""

    n: int = param(400, "scenarios", "number of scenarios", low=1)
    seed: int = param(1, "-", "suite seed (independent of the training seed)", low=0)
    malicious_fraction: float = param(0.7, "-", "share of malicious targets; the rest are lawful", low=0.0, high=1.0)
    target_speed_min_mps: float = param(10.0, "m/s", "lowest target speed", low=0.0)
    target_speed_max_mps: float = param(18.0, "m/s", "highest target speed", low=0.0)
    gap_min_s: float = param(-1.5, "s", "earliest target arrival relative to the ego's", high=0.0)
    gap_max_s: float = param(1.5, "s", "latest target arrival relative to the ego's", low=0.0)

    def scenarios(self):
        mix = {"malicious": self.malicious_fraction, "lawful": 1.0 - self.malicious_fraction}
        return random_suite(self.n, self.seed, target_speed_mps=(self.target_speed_min_mps, self.target_speed_max_mps),
                            arrival_gap_s=(self.gap_min_s, self.gap_max_s),
                            behaviors={k: v for k, v in mix.items() if v > 0}, prefix="train")


@dataclass(frozen=True)
class AgentConfig(Config):
    """Everything that defines one ASEQ agent and its training run."""

    ablation: str = param("C", "-", "paper case: A game only (fixed weights), B + adaptive weights, C + first-order ToM", choices=ABLATIONS)
    env: EnvConfig = param(EnvConfig(), "-", "the world and payoffs")
    reward: ASEQRewardConfig = param(ASEQRewardConfig(), "-", "eq15–eq19 and the shaping of SPEC §5")
    tom: ToMConfig = param(ToMConfig(), "-", "theory-of-mind model (its order is set by the ablation)")
    discretisation: DiscretisationConfig = param(DiscretisationConfig(), "-", "tabular state")
    qlearning: QLearningConfig = param(QLearningConfig(), "-", "eq20 hyper-parameters and budget")
    suite: SuiteConfig = param(SuiteConfig(), "-", "training scenarios")

    @property
    def tom_order(self) -> int:
        return 1 if self.ablation == "C" else 0

    @property
    def adaptive_weights(self) -> bool:
        return self.ablation != "A"

    def ego_game_payoff_config(self) -> EnvConfig:
        """The env config whose standard payoff the ego uses in the game (fixed weights in case A)."""
        return replace(self.env, standard=replace(self.env.standard, adaptive_weights=self.adaptive_weights))


def _belief_model(cfg: AgentConfig):
    from aseq_marl.method import tom
    tcfg = replace(cfg.tom, order=cfg.tom_order)
    model = tom.default_model(cfg=tcfg) if cfg.tom_order >= 1 else None
    return tom.make_belief(model, tcfg)


class Learner:
    """One Q-learning ego bound to an env: the inner loop of Algorithm 1."""

    def __init__(self, cfg: AgentConfig, env: IntersectionEnv, seed: int, q: np.ndarray | None = None):
        self.cfg, self.env = cfg, env
        n_act = len(env.accelerations("ego"))
        self.disc = Discretiser(cfg.discretisation, cfg.tom_order, n_act, MarginGeometry.from_world(env.world))
        self.rng = np.random.default_rng(seed)
        self.table = QTable(self.disc.n_states, n_act, cfg.qlearning, self.rng)
        if q is not None:
            if q.shape != self.table.q.shape:
                raise CheckpointError(f"checkpoint table shape {q.shape} does not match this config's {self.table.q.shape}")
            self.table.q[:] = q
        ego_payoff = make_payoff("standard", cfg.ego_game_payoff_config(), "ego")
        self.reward = ASEQReward(env.world, ego_payoff, env.payoffs["target"], cfg.reward, cfg.tom.epsilon)
        self.belief = _belief_model(cfg)
        self._targets: dict[str, object] = {}

    def target_policy(self, sc):
        if sc.name not in self._targets:
            self._targets[sc.name] = make_target_policy(sc.target.behavior, self.env.accelerations("target"),
                                                        **sc.target.params)
        pol = self._targets[sc.name]
        pol.reset(sc.seed)
        return pol

    def episode(self, epsilon: float, learn: bool = True, seed: int | None = None, scenario=None,
                rewards: bool = True) -> dict:
        """Play one episode (``scenario``: a name to force); update the table if ``learn``.

        ``rewards=False`` (only without ``learn``) skips the ASEQ reward — the
        returns then read 0 — for evaluations that only count outcomes."""
        if learn and not rewards:
            raise ValueError("Learner.episode: learning needs the rewards")
        env, table, disc = self.env, self.table, self.disc
        obs, _ = env.reset(seed=seed, options={"scenario": scenario} if scenario is not None else None)
        tpol = self.target_policy(env.scenario)
        self.belief.reset()
        p = self.belief.update(obs["ego"])
        s = disc.index(obs["ego"], p)
        ret_raw, ret, steps, cleared = 0.0, 0.0, 0, False
        w = self.reward.cfg
        k, gamma = self.cfg.qlearning.decision_steps, self.cfg.qlearning.gamma
        held = 0
        lam = self.cfg.qlearning.trace_lambda
        transitions: list = []
        while "ego" in env.agents:
            if held == 0:  # a new decision; it is held for k env steps (an SMDP transition)
                a = table.act(s, epsilon)
                s_dec, macro_r, discount = s, 0.0, 1.0
            acts = {"ego": a}
            if "target" in env.agents:
                acts["target"] = int(tpol.act(obs["target"]))
            pre_e, pre_t = env.vehicles["ego"], env.vehicles["target"]
            target_live = "target" in acts
            obs, _, terms, truncs, infos = env.step(acts)
            p = self.belief.update(obs["ego"]) if "target" in env.agents or target_live else p
            if not rewards:
                R = 0.0
            elif target_live:
                R = self.reward.step(pre_e, pre_t, (a, acts["target"]), p).R
            else:  # no opponent left: no conflict, the game term is at its maximum
                R = w.w1 * tom_reward(float(env.accelerations("ego")[a]), 0.0, self.reward.epsilon) + w.w2
            cleared = bool(infos["ego"]["cleared"])
            timed_out = bool(truncs["ego"])
            r = self.reward.shaped(R, env.collided, cleared, timed_out)
            done = terms["ego"] or truncs["ego"]
            macro_r += discount * r
            discount *= gamma
            held += 1
            if done or held == k:
                s2 = disc.index(obs["ego"], p) if not done else s
                if learn and lam > 0.0:
                    transitions.append((s_dec, a, macro_r, s2, done, discount))
                elif learn:
                    table.update(s_dec, a, macro_r, s2, terminal=done, discount=discount)
                s, held = s2, 0
            ret_raw += R
            ret += r
            steps += 1
        if transitions:
            table.update_episode(transitions, lam)
        return {"return": ret, "return_raw": ret_raw, "steps": steps, "collided": env.collided,
                "cleared": cleared, "scenario": env.scenario.name}


@dataclass
class TrainResult:
    q: np.ndarray
    """the selected table: the best on the validation suite (or the last without validation)"""
    curve: list[dict]
    seconds: float
    plateau_episode: int | None
    out_dir: Path | None
    last_q: np.ndarray | None = None
    """the table after the last episode (what ``resume`` continues from)"""
    selected_episode: int | None = None
    selected_score: tuple | None = None
    validations: list | None = None


def plateau_episode(returns: list[float], window: int = 500, fraction: float = 0.95) -> int | None:
    """Episode at which the learning curve has plateaued: the first episode where the
    moving average (``window`` episodes) has made ``fraction`` of its total change
    from its first to its last value. None if the curve is too short or flat."""
    if len(returns) < 2 * window:
        return None
    ma = np.convolve(returns, np.ones(window) / window, mode="valid")
    change = ma[-1] - ma[0]
    if abs(change) < 1e-9:
        return None
    reached = np.nonzero((ma - ma[0]) / change >= fraction)[0]
    return int(reached[0] + window) if reached.size else None


def train(cfg: AgentConfig, seed: int = 0, out_dir: str | Path | None = None, *, progress: bool = True,
          resume: str | Path | None = None, scenarios=None,
          on_episode: Callable[[int, "Learner"], None] | None = None) -> TrainResult:
    """Train an ASEQ ego (Algorithm 1).

    Parameters
    ----------
    cfg : the agent and run config (budget in ``cfg.qlearning.episodes``)
    seed : seeds the env's scenario draws and the exploration generator
    out_dir : if given, writes ``checkpoint.npz``, ``config.json``,
        ``learning_curve.csv`` and ``learning_curve.png`` there
    resume : a checkpoint to continue from (its table and episode count)
    scenarios : override the training suite
    on_episode : called after each episode (e.g. to record a replay)
    """
    import torch  # noqa: F401  (only to pin threads if torch is around)
    torch.set_num_threads(1)
    env = IntersectionEnv(scenarios=scenarios or cfg.suite.scenarios(), config=cfg.env)
    q0, start = None, 0
    if resume is not None:
        q0, meta = load_checkpoint(resume)
        check_compatible(meta, cfg)
        start = int(meta.get("episodes_done", 0))
    learner = Learner(cfg, env, seed, q0)
    env.reset(seed=seed + start)
    validator = Validator(cfg, learner) if cfg.qlearning.validate_every else None
    best_q, best_score, best_ep = None, None, None
    validations: list[dict] = []
    n = cfg.qlearning.episodes
    curve = []
    t0 = time.perf_counter()
    batch = cfg.qlearning.training_batch_size
    if batch > 1:  # B lockstep episodes on the shared table (agents.batched)
        from agents.batched import BatchedLearner
        it = BatchedLearner(learner, batch).train(start, n)
    else:
        it = ((ep, learner.episode(learner.table.epsilon(ep))) for ep in range(start, n))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n - start, desc=f"train {cfg.ablation}", unit="ep", mininterval=0.5)
    for ep, out in it:
        out["episode"] = ep
        curve.append(out)
        done = start + len(curve)  # episodes finished (== ep + 1 one at a time; B > 1 ends them out of order)
        if bar is not None:
            bar.update(1)
        if on_episode is not None:
            on_episode(ep, learner)
        if validator is not None and (done % cfg.qlearning.validate_every == 0 or done == n):
            ev = validator.evaluate()
            score = validator.score(ev)
            validations.append(dict(ev, episode=done))
            if best_score is None or score < best_score:
                best_q, best_score, best_ep = learner.table.q.copy(), score, done
        if bar is not None and done % 200 == 1:
            recent = curve[-200:]
            bar.set_postfix(ret=f"{np.mean([c['return'] for c in recent]):.2f}",
                            coll=f"{np.mean([c['collided'] for c in recent]):.3f}")
    seconds = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    curve.sort(key=lambda c: c["episode"])
    plateau = plateau_episode([c["return"] for c in curve])
    result = TrainResult(learner.table.q if best_q is None else best_q, curve, seconds, plateau,
                         Path(out_dir) if out_dir else None, learner.table.q, best_ep, best_score, validations)
    if out_dir is not None:
        write_run(result, cfg, seed, n)
    return result


class Validator:
    """Greedy evaluation of the current table on a fixed validation suite (seeded
    apart from the training suite and from any evaluation suite), for model selection.

    Score (lower is better): ``(w * collisions + time-outs, mean crossing steps)``
    with ``w = qlearning.validation_collision_weight`` — collisions first alone would
    select the early, over-cautious tables that hardly cross.
    """

    def __init__(self, cfg: AgentConfig, learner: Learner):
        suite = replace(cfg.suite, n=cfg.qlearning.validation_scenarios, seed=cfg.suite.seed + 7919).scenarios()
        self.names = [sc.name for sc in suite]
        self.learner = Learner(cfg, IntersectionEnv(scenarios=suite, config=cfg.env), seed=0)
        self.learner.table = learner.table  # shared: evaluates the live table
        self._batched = None
        if cfg.qlearning.batch_size > 1:  # greedy episodes depend only on the table: same outcomes in a batch
            from agents.batched import BatchedLearner
            self._batched = BatchedLearner(self.learner, min(cfg.qlearning.batch_size, len(self.names)))

    def evaluate(self) -> dict:
        if self._batched is not None:
            outs = self._batched.play(self.names)
        else:
            outs = [self.learner.episode(0.0, learn=False, scenario=name, rewards=False) for name in self.names]
        crossed = [o["steps"] for o in outs if o["cleared"]]
        return {"collisions": sum(o["collided"] for o in outs),
                "timeouts": sum(not o["cleared"] and not o["collided"] for o in outs),
                "mean_steps_to_cross": float(np.mean(crossed)) if crossed else math.inf}

    def score(self, ev: dict) -> tuple[float, float]:
        w = self.learner.cfg.qlearning.validation_collision_weight
        return (w * ev["collisions"] + ev["timeouts"], ev["mean_steps_to_cross"])


CONFIG_SCHEMA = 2
"""Version of the config layout in checkpoints. A field added later reads, in an older
checkpoint, as what the older code did — not as today's default (:data:`_SCHEMA_PAST`)."""

_SCHEMA_PAST = {
    # schema 1 -> 2: the margin state, λ-returns and the conflict-only belief became defaults
    1: {("discretisation", "scheme"): "kinematic", ("qlearning", "trace_lambda"): 0.0,
        ("reward", "tom_while_conflict"): False},
}


def _upgrade_config(config: dict, schema: int) -> dict:
    config = json.loads(json.dumps(config))
    for old in range(schema, CONFIG_SCHEMA):
        for (section, field), value in _SCHEMA_PAST[old].items():
            config.setdefault(section, {}).setdefault(field, value)
    return config


def checkpoint_meta(cfg: AgentConfig, seed: int, episodes_done: int) -> dict:
    return {"config": cfg.to_dict(), "config_schema": CONFIG_SCHEMA, "seed": seed, "episodes_done": episodes_done,
            "aseq_marl_version": VERSION, "ablation": cfg.ablation,
            "accelerations": list(cfg.env.world.ego.actions.accelerations)}


def check_compatible(meta: dict, cfg: AgentConfig | None = None) -> AgentConfig:
    """Rebuild the checkpoint's config; with ``cfg``, check the action set and table layout match."""
    try:
        schema = int(meta.get("config_schema", 1))
        if not 1 <= schema <= CONFIG_SCHEMA:
            raise CheckpointError(f"checkpoint config schema {schema} is unknown to this code (it reads 1 to {CONFIG_SCHEMA})")
        saved = AgentConfig.from_dict(_upgrade_config(meta["config"], schema))
    except (KeyError, ConfigError, TypeError, ValueError, AttributeError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"checkpoint metadata has no valid config: {exc}") from None
    if cfg is not None:
        if tuple(meta.get("accelerations", ())) != tuple(cfg.env.world.ego.actions.accelerations):
            raise CheckpointError(f"checkpoint action set {meta.get('accelerations')} differs from this "
                                  f"config's {list(cfg.env.world.ego.actions.accelerations)}")
        if saved.discretisation != cfg.discretisation or saved.tom_order != cfg.tom_order:
            raise CheckpointError("checkpoint state discretisation / ToM order differs from this config's")
    return saved


def write_run(result: TrainResult, cfg: AgentConfig, seed: int, episodes_done: int) -> None:
    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    meta = checkpoint_meta(cfg, seed, episodes_done)
    save_checkpoint(out / "checkpoint.npz", result.q, dict(meta, selected_episode=result.selected_episode,
                                                           validation_score=result.selected_score))
    if result.last_q is not None:
        save_checkpoint(out / "checkpoint_last.npz", result.last_q, meta)
    (out / "config.json").write_text(json.dumps({"agent": cfg.to_dict(), "seed": seed}, indent=2))
    with open(out / "learning_curve.csv", "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=["episode", "return", "return_raw", "steps", "collided", "cleared", "scenario"])
        wr.writeheader()
        for row in result.curve:
            wr.writerow(row)
    plot_learning_curve(result.curve, out / "learning_curve.png", result.plateau_episode)
    (out / "train_summary.json").write_text(json.dumps({
        "episodes": episodes_done, "seconds": result.seconds, "plateau_episode": result.plateau_episode,
        "selected_episode": result.selected_episode, "validation_score": result.selected_score,
        "validations": result.validations,
        "final_collision_rate_last_1000": float(np.mean([c["collided"] for c in result.curve[-1000:]])) if result.curve else None,
    }, indent=2))


def plot_learning_curve(curve: list[dict], path: Path, plateau: int | None = None, window: int = 200) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    eps = np.array([c["episode"] for c in curve])
    ret = np.array([c["return"] for c in curve])
    col = np.array([c["collided"] for c in curve], dtype=float)
    w = max(1, min(window, len(ret) // 5 or 1))
    ma = np.convolve(ret, np.ones(w) / w, mode="valid")
    cma = np.convolve(col, np.ones(w) / w, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(eps, ret, color="0.8", lw=0.5, label="episode return")
    ax.plot(eps[w - 1:], ma, color="C0", lw=1.5, label=f"moving average ({w})")
    if plateau is not None:
        ax.axvline(plateau, color="C2", ls="--", label=f"plateau ≈ episode {plateau}")
    ax.set_xlabel("episode")
    ax.set_ylabel("shaped return")
    ax2 = ax.twinx()
    ax2.plot(eps[w - 1:], cma, color="C3", lw=1, label="collision rate")
    ax2.set_ylabel("collision rate", color="C3")
    ax2.set_ylim(0, 1)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], loc="upper left", fontsize=7, ncol=2, framealpha=0.9)
    ax.set_title("ASEQ learning curve")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


class ASEQPolicy:
    """Greedy play of a trained table, with diagnostics for logs and recordings.

    Built by :func:`load_policy`; bound to one env (it reads the env's
    pre-step vehicle states to evaluate the game it reports).
    """

    def __init__(self, cfg: AgentConfig, q: np.ndarray, env: IntersectionEnv):
        self.learner = Learner(cfg, env, seed=0, q=q)
        self.env = env
        self.diagnostics: dict = {}
        self._pre = None
        self._p = None
        self._held = 0

    def reset(self, seed=None):
        self.learner.belief.reset()
        self._p = None
        self._held = 0

    def act(self, obs) -> int:
        if self._p is None:
            self._p = self.learner.belief.update(obs)
        s = self.learner.disc.index(obs, self._p)
        if self._held == 0:
            self._a_held = self.learner.table.greedy(s)
        self._held = (self._held + 1) % self.learner.cfg.qlearning.decision_steps
        a = self._a_held
        self._pre = (self.env.vehicles["ego"], self.env.vehicles["target"], "target" in self.env.agents)
        self._q = self.learner.table.q[s].copy()
        self._a = a
        return a

    def after_step(self, actions, obs, rewards, infos) -> None:
        pre_e, pre_t, live = self._pre
        acc_e = self.env.accelerations("ego")
        if "ego" in obs:
            self._p = self.learner.belief.update(obs["ego"])
        d = {"q_values": self._q, "p_malicious": float(self._p), "action": self._a,
             "decision": f"{'brake' if acc_e[self._a] < 0 else 'accelerate' if acc_e[self._a] > 0 else 'hold'} "
                         f"{acc_e[self._a]:+.0f} m/s^2"}
        if live and "target" in actions:
            sr = self.learner.reward.step(pre_e, pre_t, (self._a, actions["target"]), self._p)
            d.update(sr.diagnostics(self.learner.reward.ego_acc, self.learner.reward.target_acc,
                                    (self._a, actions["target"])))
        self.diagnostics = d


def load_policy(path: str | Path, env: IntersectionEnv) -> ASEQPolicy:
    """A run directory written by :func:`train` or a checkpoint file -> greedy policy on ``env``."""
    p = Path(path)
    ck = p / "checkpoint.npz" if p.is_dir() else p
    q, meta = load_checkpoint(ck)
    cfg = check_compatible(meta)
    if tuple(cfg.env.world.ego.actions.accelerations) != env.accelerations("ego"):
        raise CheckpointError(f"checkpoint {str(ck)!r} was trained with actions {list(cfg.env.world.ego.actions.accelerations)}"
                              f", the env has {list(env.accelerations('ego'))}")
    return ASEQPolicy(cfg, q, env)
