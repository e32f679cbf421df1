"""The ASEQ ego: its config, the one player of a Q-table, Algorithm 1's episode and greedy play.

A trained table is played by exactly one piece of code, :class:`TablePlayer`
(belief filter, state index, decisions held for ``qlearning.decision_steps``
env steps). :class:`Learner` wraps it in Algorithm 1's training episode (ε-greedy,
the ASEQ reward of :mod:`aseq_marl.method.reward`, eq20 or the λ-return update);
:class:`ASEQPolicy` wraps it in the policy interface of :mod:`agents.policy` for
evaluation, recordings and any other loop. Both share the same ``TablePlayer``
code, so greedy play at training time and in ``aseq eval`` choose the same actions.

The ablations of the paper are one explicit mapping, :data:`ABLATIONS`. An
ablation *sets* the fields it owns when they are left unset (``tom.order`` and
``env.standard.adaptive_weights``, both ``null`` by default); a conflicting
explicit value is rejected with a :class:`aseq_marl.model.config.ConfigError`,
so a saved ``config.json`` always says what ran.

ToM of order k >= 1 needs a fitted :class:`aseq_marl.method.tom.ToMModel`
(order 1 is the paper's belief, k >= 2 the level-k belief of
:mod:`aseq_marl.method.tom.levelk`, which wraps it; any ablation with ToM, i.e. C,
takes any order >= 1: ``tom.order = 2`` with ablation ``C`` is case C with a
second-order belief, and an order >= 1 with ablation A or B is an error). This
layer does not fit one (fitting runs simulated episodes, which is experiment
work): pass it as ``tom_model``; :func:`aseq_marl.tom_fit.default_model` builds
the default one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agents.aseq import CheckpointError, DiscretisationConfig, Discretiser, QLearningConfig, QTable, load_checkpoint
from agents.margins import MarginGeometry
from agents.registry import make_target
from agents.shield import Shield, ShieldConfig
from aseq_marl import __version__
from aseq_marl.method import tom
from aseq_marl.method.reward import ASEQReward, ASEQRewardConfig
from aseq_marl.model.config import Config, ConfigError, EnvConfig, param
from aseq_marl.model.payoffs import make_payoff
from envs import observation as O
from envs import scenarios as S


@dataclass(frozen=True)
class Ablation:
    """What one paper case fixes (SPEC §7)."""

    name: str
    description: str
    tom_order: int
    """``tom.order`` of the case"""
    adaptive_weights: bool
    """``env.standard.adaptive_weights`` of the case: W_s(TTC) (eq13) or fixed weights"""


ABLATIONS: dict[str, Ablation] = {
    "A": Ablation("A", "game reward only, fixed weights 0.4/0.3/0.3", 0, False),
    "B": Ablation("B", "+ adaptive weights W_s(TTC)", 0, True),
    "C": Ablation("C", "+ first-order ToM (full ASEQ)", 1, True),
}
"""The paper's cases A-C as settings of one agent; the shaping is the same for all."""


@dataclass(frozen=True)
class SuiteConfig(Config):
    """The seeded randomized training suite (:func:`envs.scenarios.random_suite`)."""

    n: int = param(400, "scenarios", "number of scenarios", low=1, high=100_000)
    seed: int = param(1, "-", "suite seed (independent of the training seed); seed + 7919 draws the validation suite (with file: the validation sample of the file)", low=0, high=2**63 - 1)
    malicious_fraction: float = param(0.7, "-", "share of malicious targets", low=0.0, high=1.0)
    aggressive_fraction: float = param(0.0, "-", "share of aggressive targets (accelerate into the gap)", low=0.0,
                                       high=1.0)
    deceptive_fraction: float = param(0.0, "-", "share of deceptive targets (feint a yield, then go); the targets "
                                      "not malicious, aggressive or deceptive are lawful", low=0.0, high=1.0)
    target_speed_min_mps: float = param(S.TARGET_SPEED_RANGE_MPS[0], "m/s", "lowest target speed", low=0.0, high=100.0)
    target_speed_max_mps: float = param(S.TARGET_SPEED_RANGE_MPS[1], "m/s", "highest target speed", low=0.0, high=100.0)
    ego_time_min_s: float = param(S.EGO_TIME_TO_CONFLICT_RANGE_S[0], "s", "shortest time of the ego to the conflict "
                                  "point at its initial speed", low=0.5, high=60.0)
    ego_time_max_s: float = param(S.EGO_TIME_TO_CONFLICT_RANGE_S[1], "s", "longest time of the ego to the conflict "
                                  "point at its initial speed", low=0.5, high=60.0)
    gap_min_s: float = param(S.ARRIVAL_GAP_RANGE_S[0], "s", "earliest target arrival relative to the ego's", low=-60.0, high=0.0)
    gap_max_s: float = param(S.ARRIVAL_GAP_RANGE_S[1], "s", "latest target arrival relative to the ego's", low=0.0, high=60.0)
    file: str | None = param(None, "-", "a scenario TOML file (or built-in suite name) to train on instead of the "
                             "random suite — any behaviour mix; validation plays a seeded sample of "
                             "qlearning.validation_scenarios of its scenarios")

    def inert_fields(self) -> dict[str, str]:
        """With a ``file`` the random suite's fields (all but ``seed``, which draws the validation
        sample) have no effect."""
        if self.file is None:
            return {}
        return dict.fromkeys(("n", "malicious_fraction", "aggressive_fraction", "deceptive_fraction",
                              "target_speed_min_mps", "target_speed_max_mps", "ego_time_min_s", "ego_time_max_s",
                              "gap_min_s", "gap_max_s"),
                             "with suite.file set (the file's scenarios are trained on, not a random suite)")

    def check(self) -> None:
        self._check_order("target_speed_min_mps", "target_speed_max_mps", "m/s")
        self._check_order("ego_time_min_s", "ego_time_max_s", "s")
        shares = self.malicious_fraction + self.aggressive_fraction + self.deceptive_fraction
        if shares > 1.0 + 1e-9:
            raise ConfigError(f"suite.malicious_fraction + suite.aggressive_fraction + suite.deceptive_fraction "
                              f"must not exceed 1 (the rest are lawful), got {shares:g}")

    def mix(self) -> dict[str, float]:
        """The behaviour weights of the random suite (lawful: what the named shares leave)."""
        named = {"malicious": self.malicious_fraction, "aggressive": self.aggressive_fraction,
                 "deceptive": self.deceptive_fraction}
        mix = dict(named, lawful=max(0.0, 1.0 - sum(named.values())))
        return {k: v for k, v in mix.items() if v > 1e-12}

    def scenarios(self):
        if self.file is not None:
            from agents.registry import check_scenarios
            suite = S.load_scenarios(self.file)
            check_scenarios(suite)
            return suite
        return S.random_suite(self.n, self.seed, target_speed_mps=(self.target_speed_min_mps, self.target_speed_max_mps),
                              ego_time_to_conflict_s=(self.ego_time_min_s, self.ego_time_max_s),
                              arrival_gap_s=(self.gap_min_s, self.gap_max_s), behaviors=self.mix(), prefix="train")


@dataclass(frozen=True)
class AgentConfig(Config):
    """Everything that defines one ASEQ agent and its training run."""

    ablation: str = param("C", "-", "paper case (ABLATIONS): A game only (fixed weights), B + adaptive weights, "
                          "C + first-order ToM", choices=tuple(ABLATIONS))
    env: EnvConfig = param(EnvConfig(), "-", "the world and payoffs (standard.adaptive_weights: set by the ablation)")
    reward: ASEQRewardConfig = param(ASEQRewardConfig(), "-", "eq15–eq19 and the shaping of SPEC §5")
    tom: tom.ToMConfig = param(tom.ToMConfig(), "-", "theory-of-mind model (order: set by the ablation when unset; "
                               "an ablation with ToM takes any order >= 1)")
    discretisation: DiscretisationConfig = param(DiscretisationConfig(), "-", "tabular state")
    qlearning: QLearningConfig = param(QLearningConfig(), "-", "eq20 hyper-parameters and budget")
    suite: SuiteConfig = param(SuiteConfig(), "-", "training scenarios")
    shield: ShieldConfig = param(ShieldConfig(), "-", "the braking shield under the table (agents.shield)")

    def __post_init__(self) -> None:
        ab = ABLATIONS.get(self.ablation) if isinstance(self.ablation, str) else None
        if ab is not None and isinstance(self.tom, tom.ToMConfig) and self.tom.order is None:
            object.__setattr__(self, "tom", replace(self.tom, order=ab.tom_order))
        if ab is not None and isinstance(self.env, EnvConfig) and self.env.standard.adaptive_weights is None:
            std = replace(self.env.standard, adaptive_weights=ab.adaptive_weights)
            object.__setattr__(self, "env", replace(self.env, standard=std))
        super().__post_init__()

    def check(self) -> None:
        ab = ABLATIONS[self.ablation]
        if (self.tom.order >= 1) != (ab.tom_order >= 1):
            raise ConfigError(f"AgentConfig.tom.order = {self.tom.order} conflicts with ablation {ab.name!r} "
                              f"({ab.description}: ToM order {ab.tom_order}); leave tom.order unset or choose "
                              f"the ablation that has it")
        if self.env.standard.adaptive_weights != ab.adaptive_weights:
            raise ConfigError(f"AgentConfig.env.standard.adaptive_weights = {self.env.standard.adaptive_weights} "
                              f"conflicts with ablation {ab.name!r} ({ab.description}); leave it unset")

    @property
    def tom_order(self) -> int:
        return self.tom.order

    def inert_fields(self) -> dict[str, str]:
        """Fields one section makes inert in another: the early close of a held decision
        (``qlearning.interrupt``) is the margin scheme's. (The ToM settings without ToM are not
        refused: a sweep over the ablations shares one ``tom`` section among A, B and C.)"""
        if self.discretisation.scheme != "margins":
            return {"qlearning.interrupt": "with discretisation.scheme = 'kinematic' (it closes on margin bins)"}
        return {}

    def with_ablation(self, ablation: str) -> "AgentConfig":
        """This config as another paper case. Fields the current ablation set (they hold its
        values) are re-set by the new one; a field set to something else is kept, and is
        an error if it conflicts with the new ablation."""
        if ablation not in ABLATIONS:
            raise ConfigError(f"AgentConfig.ablation must be one of {list(ABLATIONS)}, got {ablation!r}")
        cur = ABLATIONS[self.ablation]
        tom_cfg, env = self.tom, self.env
        if tom_cfg.order == cur.tom_order:
            tom_cfg = replace(tom_cfg, order=None)
        if env.standard.adaptive_weights == cur.adaptive_weights:
            env = replace(env, standard=replace(env.standard, adaptive_weights=None))
        return replace(self, ablation=ablation, tom=tom_cfg, env=env)

    @classmethod
    def from_file_dict(cls, data) -> "AgentConfig":
        """An agent config from a JSON document: its fields, or a run's ``config.json``
        (``{"agent": {...}, "seed": ...}``) as ``aseq train`` writes it."""
        if data is None or not isinstance(data, dict):
            raise ConfigError(f"an agent config file must hold a JSON object, got {type(data).__name__}")
        if "agent" in data and isinstance(data["agent"], dict) and set(data) <= RUN_CONFIG_KEYS:
            check_run_config(data)
            data = data["agent"]
        return cls.from_dict(data)

    def ego_game_payoff(self):
        """The ego's payoff model in the game (the ablation's weights)."""
        return make_payoff("standard", self.env, "ego")


RUN_CONFIG_KEYS = {"agent", "seed", "checkpoint_every", "changes", "environment"}
"""The keys of a run's ``config.json`` (:func:`aseq_marl.training.train` writes it)."""


def check_run_config(data: dict) -> int | None:
    """The checks of a run's ``config.json`` beyond its agent config: ``seed`` a non-negative
    integer (or absent), ``environment`` a table (or absent). Returns the seed. The seed is
    the run's record, not a setting: ``aseq train`` trains with ``--seed``."""
    seed = data.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ConfigError(f"run config field 'seed' must be a non-negative integer, got {seed!r}")
    every = data.get("checkpoint_every")
    if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 0):
        raise ConfigError(f"run config field 'checkpoint_every' must be a non-negative integer, got {every!r}")
    if not isinstance(data.get("changes", []), list):
        raise ConfigError(f"run config field 'changes' must be a list, got {data['changes']!r}")
    env = data.get("environment")
    if env is not None and not isinstance(env, dict):
        raise ConfigError(f"run config field 'environment' must be a table (the run's library versions), got {env!r}")
    return seed


# ----------------------------------------------------------------------------
# the one player of a table
# ----------------------------------------------------------------------------

def command_reach(command_jerk_mps3: float | None, accelerations, dt_s: float) -> float:
    """The planner's largest change of the commanded acceleration per step (m/s^2):
    ``command_jerk_mps3 * dt``, but at least the widest gap between neighbouring actions (so a
    decision is always reached); inf when ``command_jerk_mps3`` is None."""
    if command_jerk_mps3 is None:
        return float("inf")
    acc = np.sort(np.asarray(accelerations, dtype=float))
    gap = float(np.max(np.diff(acc))) if len(acc) > 1 else 0.0
    return max(float(command_jerk_mps3) * dt_s, gap)


class TablePlayer:
    """Plays a Q-table from the ego's observations: belief, state index, held decisions.

    Per episode: :meth:`start` with the first observation, then per env step
    :meth:`decide` (the action) and :meth:`observe` (the next observation). A
    decision is held for ``decision_steps`` env steps (SMDP); :meth:`observe`
    returns whether the held decision closed in that step.
    """

    def __init__(self, table: QTable, disc: Discretiser, belief, decision_steps: int = 1, feasible=None,
                 interrupt: bool = False, shield: Shield | None = None, accelerations=None,
                 command_reach_mps2: float = float("inf")):
        self.table, self.disc, self.belief = table, disc, belief
        self.acc = None if accelerations is None else np.asarray(accelerations, dtype=float)
        self.command_reach = float(command_reach_mps2)
        """the planner's largest change of the commanded acceleration per step (m/s^2;
        ``qlearning.command_jerk_mps3 * dt``; inf: the decision is commanded at once)"""
        self.shield = shield
        """:class:`agents.shield.Shield` checked every step (None: the table alone)"""
        self.obs = None
        self.k = decision_steps
        self.interrupt = interrupt
        self.feasible = feasible
        """``feasible(a_prev) -> bool (n,)``: the actions a jerk-limited actuator can apply after the
        observed acceleration (:meth:`envs.world.World.feasible`); None: every action"""
        self.mask = None
        self.p = 0.0
        self.s = 0
        self.s_decision = 0
        self.a = 0
        self.held = 0

    def start(self, obs: np.ndarray) -> None:
        self.obs = obs
        self.belief.reset()
        self.p = self.belief.update(obs)
        self.s = self.disc.index(obs, self.p)
        self.mask = self._mask(obs)
        self.held = 0

    def _mask(self, obs):
        return None if self.feasible is None else self.feasible(float(obs[O.OWN_ACCEL]))

    def decide(self, epsilon: float = 0.0) -> int:
        """The action for this step: a new ε-greedy choice at a decision point, else the held one,
        commanded through the planner's ramp (:meth:`command`); the shield's brake instead when
        it fires (:attr:`a` stays the table's decision)."""
        if self.held == 0:
            self.a = self.table.act(self.s, epsilon, self.mask)
            self.s_decision = self.s
        a = self.command(self.a, float(self.obs[O.OWN_ACCEL]))
        if self.shield is None:
            return a
        return self.shield.action(self.obs, a)

    def command(self, decision: int, a_now: float) -> int:
        """The action commanded this step for the table's ``decision`` with the ego's applied
        acceleration at ``a_now`` (m/s^2): the action nearest the decision's acceleration
        clipped to ``a_now ± command_reach`` — a jerk-limited planner, so a decision 1 m/s^2
        away is reached in two steps of 0.5 m/s^2 instead of one (qlearning.command_jerk_mps3;
        docs/model.md, 'A jerk-limited planner'). The decision itself without a ramp."""
        if self.command_reach == float("inf") or self.acc is None:
            return decision
        u = self.acc[decision]
        if abs(u - a_now) <= self.command_reach + 1e-9:
            return decision
        goal = a_now + self.command_reach if u > a_now else a_now - self.command_reach
        return int(np.abs(self.acc - goal).argmin())

    def observe(self, obs: np.ndarray, *, target_seen: bool, done: bool) -> bool:
        """Take the observation after a step; ``target_seen``: the target was on the map before
        or after it (the belief only updates on evidence of it). Returns True when the
        decision closed (held ``decision_steps`` steps, or the episode ended)."""
        self.obs = obs
        if target_seen:
            self.p = self.belief.update(obs)
        self.held += 1
        s_now = None
        if self.interrupt and not done and self.held < self.k:
            s_now = self.disc.index(obs, self.p)
        if done or self.held == self.k or (s_now is not None and self.disc.interrupts(self.s_decision, s_now)):
            if not done:
                self.s = self.disc.index(obs, self.p) if s_now is None else s_now
                self.mask = self._mask(obs)
            self.held = 0
            return True
        return False


def _belief(cfg: AgentConfig, tom_model):
    if cfg.tom_order >= 1 and tom_model is None:
        raise ValueError(f"ablation {cfg.ablation!r} has ToM order {cfg.tom_order}: pass a fitted tom_model "
                         "(aseq_marl.tom_fit.default_model, or a file from 'aseq tom fit')")
    return tom.make_belief(tom_model if cfg.tom_order >= 1 else None, cfg.tom)


class Learner:
    """One Q-learning ego bound to an env: the inner loop of Algorithm 1.

    ``tom_model``: the fitted ToM network (required when the ablation has ToM).
    """

    def __init__(self, cfg: AgentConfig, env, seed: int, q: np.ndarray | None = None, *, tom_model=None):
        self.cfg, self.env = cfg, env
        n_act = len(env.accelerations("ego"))
        self.disc = Discretiser(cfg.discretisation, cfg.tom_order, n_act, MarginGeometry.from_world(env.world))
        self.rng = np.random.default_rng(seed)
        self.table = QTable(self.disc.n_states, n_act, cfg.qlearning, self.rng)
        if q is not None:
            if q.shape != self.table.q.shape:
                raise CheckpointError(f"checkpoint table shape {q.shape} does not match this config's {self.table.q.shape}")
            self.table.q[:] = q
        self.reward = ASEQReward(env.world, cfg.ego_game_payoff(), env.payoffs["target"], cfg.reward, cfg.tom.epsilon)
        self.tom_model = tom_model
        self.belief = _belief(cfg, tom_model)
        limited = env.world.jerk_reach["ego"] != float("inf")
        self.feasible = (lambda a_prev: env.world.feasible("ego", a_prev)) if limited else None
        self.shield = (Shield(cfg.shield, self.disc.geometry, env.world,
                              stopped_speed_mps=cfg.discretisation.stopped_speed_mps,
                              target_accel=cfg.discretisation.target_motion == "accel")
                       if cfg.shield.enabled else None)
        self.player = TablePlayer(self.table, self.disc, self.belief, cfg.qlearning.decision_steps, self.feasible,
                                  cfg.qlearning.interrupt, self.shield, accelerations=env.accelerations("ego"),
                                  command_reach_mps2=command_reach(cfg.qlearning.command_jerk_mps3,
                                                                  env.accelerations("ego"), env.world.cfg.dt_s))
        self._targets: dict[str, object] = {}

    def target_policy(self, sc):
        if sc.name not in self._targets:
            self._targets[sc.name] = make_target(sc.target, self.env.accelerations("target"))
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
        env, table, player = self.env, self.table, self.player
        obs, _ = env.reset(seed=seed, options={"scenario": scenario} if scenario is not None else None)
        tpol = self.target_policy(env.scenario)
        player.start(obs["ego"])
        ret_raw, ret, steps, cleared = 0.0, 0.0, 0, False
        gamma, lam = self.cfg.qlearning.gamma, self.cfg.qlearning.trace_lambda
        transitions: list = []
        macro_r, discount = 0.0, 1.0
        while "ego" in env.agents:
            a = player.decide(epsilon)
            acts = {"ego": a}
            target_live = "target" in env.agents
            if target_live:
                acts["target"] = int(tpol.act(obs["target"]))
            pre_e, pre_t = env.vehicles["ego"], env.vehicles["target"]
            obs, _, terms, truncs, infos = env.step(acts)
            cleared = bool(infos["ego"]["cleared"])
            done = terms["ego"] or truncs["ego"]
            target_seen = target_live or "target" in env.agents
            closed = player.observe(obs["ego"], target_seen=target_seen, done=done)
            if not rewards:
                R = 0.0
            elif target_live:
                R = self.reward.step(pre_e, pre_t, (a, acts["target"]), player.p).R
            else:
                R = self.reward.alone(a)
            r = self.reward.shaped(R, env.collided, cleared, bool(truncs["ego"]), infos["ego"]["accel"] - pre_e.a)
            macro_r += discount * r
            discount *= gamma
            if closed:  # the table's decision is credited (a: the shield's brake where it fired)
                if learn and lam > 0.0:
                    transitions.append((player.s_decision, player.a, macro_r, player.s, done, discount))
                elif learn:
                    table.update(player.s_decision, player.a, macro_r, player.s, terminal=done, discount=discount)
                macro_r, discount = 0.0, 1.0
            ret_raw += R
            ret += r
            steps += 1
        if transitions:
            table.update_episode(transitions, lam)
        return {"return": ret, "return_raw": ret_raw, "steps": steps, "collided": env.collided,
                "cleared": cleared, "scenario": env.scenario.name}


# ----------------------------------------------------------------------------
# greedy play behind the policy interface
# ----------------------------------------------------------------------------

class ASEQPolicy:
    """Greedy play of a trained table (:class:`TablePlayer`), with diagnostics for logs and recordings.

    The policy interface of :mod:`agents.policy`: ``reset(seed)``, ``act(obs)``,
    and ``after_step(actions, obs, rewards, infos)``, which feeds the next
    observation to the player and computes the step's ASEQ reward terms for
    :attr:`diagnostics` from the pre-step vehicle states (``env.vehicles``).
    """

    name = "aseq"

    def __init__(self, cfg: AgentConfig, q: np.ndarray, env, *, tom_model=None):
        self.learner = Learner(cfg, env, seed=0, q=q, tom_model=tom_model)
        self.player = self.learner.player
        self.env = env
        self.diagnostics: dict = {}
        self._started = False
        self._pre = None

    def reset(self, seed=None) -> None:
        self._started = False
        self.diagnostics = {}

    def act(self, obs) -> int:
        if not self._started:
            self.player.start(obs)
            self._started = True
        a = self.player.decide(0.0)
        self._q = self.learner.table.q[self.player.s].copy()
        self._pre = (self.env.vehicles["ego"], self.env.vehicles["target"], "target" in self.env.agents)
        return a

    def after_step(self, actions, obs, rewards, infos) -> None:
        pre_e, pre_t, live = self._pre
        a = actions["ego"]
        done = "ego" not in self.env.agents
        if "ego" in obs:
            self.player.observe(obs["ego"], target_seen=live or "target" in self.env.agents, done=done)
        acc_e = self.env.accelerations("ego")
        beliefs = tuple(self.player.belief.beliefs)
        # p_malicious: the order-1 belief (eq18 at order 1); beliefs: every order's, the last enters eq18
        d = {"q_values": self._q, "p_malicious": float(beliefs[0]) if beliefs else 0.0, "action": a,
             "decision": f"{'brake' if acc_e[a] < 0 else 'accelerate' if acc_e[a] > 0 else 'hold'} {acc_e[a]:+g} m/s^2"}
        if len(beliefs) > 1:
            d["beliefs"] = np.asarray(beliefs, dtype=float)
        rw = self.learner.reward
        if live and "target" in actions:
            sr = rw.step(pre_e, pre_t, (a, actions["target"]), self.player.p)
            d.update(sr.diagnostics(rw.ego_acc, rw.target_acc, (a, actions["target"])))
        self.diagnostics = d


# ----------------------------------------------------------------------------
# checkpoints of the agent: the config schema travels with the table
# ----------------------------------------------------------------------------

CONFIG_SCHEMA = 6
"""Version of the config layout in checkpoints. A field added later reads, in an older
checkpoint, as what the older code did — not as today's default (:data:`_SCHEMA_PAST`)."""

_SCHEMA_PAST = {
    # schema 1 -> 2: the margin state, λ-returns and the conflict-only belief became defaults
    1: {("discretisation", "scheme"): "kinematic", ("qlearning", "trace_lambda"): 0.0,
        ("reward", "tom_while_conflict"): False},
    2: {},
    # schema 3 -> 4: the margins read the target's observed acceleration (discretisation.target_motion)
    3: {("discretisation", "target_motion"): "speed"},
    # schema 4 -> 5: the braking shield (agents.shield) came in, on by default
    4: {("shield", "enabled"): False},
    # schema 5 -> 6: the jerk-limited planner between the table and the actuator (qlearning.command_jerk_mps3)
    5: {("qlearning", "command_jerk_mps3"): None},
}
_SCHEMA_DROP = {
    # schema 2 -> 3: tom.order and env.standard.adaptive_weights were overridden by the ablation
    # whatever they said; now the ablation sets them and a conflicting value is an error
    2: (("tom", "order"), ("env", "standard", "adaptive_weights")),
}


def upgrade_config(config: dict, schema: int) -> dict:
    """An older checkpoint's config dict in today's layout, meaning what it meant then."""
    config = json.loads(json.dumps(config))
    for old in range(schema, CONFIG_SCHEMA):
        for (section, field), value in _SCHEMA_PAST[old].items():
            config.setdefault(section, {}).setdefault(field, value)
        for path in _SCHEMA_DROP.get(old, ()):
            node = config
            for key in path[:-1]:
                node = node.get(key, {}) if isinstance(node, dict) else {}
            if isinstance(node, dict):
                node.pop(path[-1], None)
    return config


def checkpoint_meta(cfg: AgentConfig, seed: int, episodes_done: int) -> dict:
    return {"config": cfg.to_dict(), "config_schema": CONFIG_SCHEMA, "seed": seed, "episodes_done": episodes_done,
            "aseq_marl_version": __version__, "ablation": cfg.ablation,
            "accelerations": list(cfg.env.world.ego.actions.accelerations)}


def check_compatible(meta: dict, cfg: AgentConfig | None = None) -> AgentConfig:
    """Rebuild the checkpoint's config; with ``cfg``, check the action set and table layout match."""
    try:
        schema = int(meta.get("config_schema", 1))
        if not 1 <= schema <= CONFIG_SCHEMA:
            raise CheckpointError(f"checkpoint config schema {schema} is unknown to this code (it reads 1 to {CONFIG_SCHEMA})")
        saved = AgentConfig.from_dict(upgrade_config(meta["config"], schema), check_inert=False)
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


def load_table(path: str | Path) -> tuple[np.ndarray, AgentConfig, Path]:
    """A run directory written by ``aseq train`` or a checkpoint file -> (table, its config, the file)."""
    p = Path(path)
    ck = p / "checkpoint.npz" if p.is_dir() else p
    q, meta = load_checkpoint(ck)
    return q, check_compatible(meta), ck


def policy_from_checkpoint(path: str | Path, env, *, tom_model=None) -> ASEQPolicy:
    """Greedy :class:`ASEQPolicy` of a saved table on ``env`` (``tom_model`` when its ablation has ToM)."""
    q, cfg, ck = load_table(path)
    if tuple(cfg.env.world.ego.actions.accelerations) != env.accelerations("ego"):
        raise CheckpointError(f"checkpoint {str(ck)!r} was trained with actions {list(cfg.env.world.ego.actions.accelerations)}"
                              f", the env has {list(env.accelerations('ego'))}")
    trained, here = cfg.env.world.ego.jerk_limit_mps3, env.world.vehicles["ego"].jerk_limit_mps3
    if trained != here:  # the table's values (and its masked, never-updated actions) assume its actuator
        raise CheckpointError(f"checkpoint {str(ck)!r} was trained with world.ego.jerk_limit_mps3 = {trained}, "
                              f"the env has {here}: evaluate it in the world it was trained in")
    return ASEQPolicy(cfg, q, env, tom_model=tom_model)
