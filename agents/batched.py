"""Batched Q-learning: B episodes of Algorithm 1 in lockstep on one shared table.

:class:`BatchedLearner` drives the sequential learner's parts — its
:class:`agents.aseq.Discretiser`, :class:`agents.aseq.QTable` (with its exploration
generator), ASEQ reward, belief model and target policies — over ``B`` episode
slots of the batched world kernel (:class:`envs.batched.BatchedIntersection`). Each
lockstep step plays one decision in every running slot, steps the B worlds as
arrays, evaluates the ASEQ reward (eq15–eq19) of all slots in one pass
(:meth:`aseq_marl.method.reward.ASEQReward.step_batch`) and records each slot's
transitions; a slot's λ-return update (eq20 with the off-line λ-return of
:meth:`agents.aseq.QTable.update_episode`) is applied to the shared table as soon
as its episode ends, and the slot starts the next episode of the schedule
(continuous collection: B parallel actors).

How lockstep batches change learning
------------------------------------
Algorithm 1 plays one episode at a time: episode ``e`` acts on the table that
episodes ``0 .. e-1`` wrote. With B slots, episode ``e`` starts while up to
``B - 1`` earlier episodes are still running, so it acts on a table that lacks
their updates (a staleness of at most ``B - 1`` episodes, about ``B - 1``
episodes' worth of learning); its own update is applied when it ends, on top of
whatever the others wrote meanwhile (updates are never lost, only reordered).
Each episode keeps its own ε from the linear schedule (by its episode number),
the scenario draws happen in episode-start order from the env's generator and
the exploration draws come from the table's one generator (for B > 1 one vector
of uniform draws per step over the deciding slots, in slot order, then the
random actions of those that explore). Hence:

* ``B = 1`` is exactly Algorithm 1 as :class:`agents.aseq_agent.Learner` runs it —
  the same scenario and exploration draws in the same order, the same updates —
  and gives the same table (``tests/agents/test_batched.py``);
* ``B > 1`` is the same algorithm with delayed updates and correlated
  exploration: the B concurrent episodes explore with the same stale greedy
  policy. The ε schedule, the number of updates and their targets are
  unchanged. Measured with the earlier defaults (constant α = 0.1; case C,
  20,000 episodes, seed 0; the current defaults' figures are in docs/model.md,
  "Batched training"): the training return
  per 2,000 episodes lags B = 1 by about 1,000-2,000 episodes in the middle of
  the run (episodes 6,000-12,000: -67/-51/-48 at B = 64 against -61/-45/-41) and
  ends about 2 lower (-37 against -35); the plateau episode is about the same
  (12,553 against 10,755 at B = 1; 10,079 and 11,074 for seeds 1 and 2 at B = 64).
  Greedy on ``random_suite(200, 2024)`` (malicious): B = 1 0 collisions / 0
  time-outs, crossing ratio to the oracle 1.37; B = 64 seeds 0/1/2: 0/1, 0/0, 0/0,
  ratio 1.48 ± 0.04 over the three seeds (``aseq reproduce``).
  :attr:`agents.aseq.QLearningConfig.training_batch_size` keeps at most 1 % of the
  budget in flight, so short runs are not dominated by their first batch.

Model selection and evaluation (greedy, no learning) are unaffected: a greedy
episode depends only on the table, so they give the same outcomes in a batch
as one at a time (:meth:`BatchedLearner.play`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from agents.registry import make_target_policy
from aseq_marl.method.tom import tom_reward
from envs import observation as O
from envs.batched import BatchedIntersection


def _clone_belief(belief):
    """A fresh belief model of the same kind and settings (one per slot)."""
    if hasattr(belief, "clone"):
        return belief.clone()
    if hasattr(belief, "model"):
        return type(belief)(belief.model, belief.cfg)
    return type(belief)()


@dataclass
class _Slot:
    """One running episode."""

    episode: int
    epsilon: float
    scenario: object
    policy: object
    belief: object
    obs_ego: np.ndarray
    obs_target: np.ndarray
    p: float
    s: int
    row: list = field(default_factory=list)
    """``obs_ego`` as Python floats (what the margins read, without numpy scalars)"""
    m: object = None
    """the margins of ``obs_ego`` once computed, when the shield and the state share them"""
    a: int = 0
    held: int = 0
    s_dec: int = 0
    macro_r: float = 0.0
    discount: float = 1.0
    ret: float = 0.0
    ret_raw: float = 0.0
    steps: int = 0
    cleared: bool = False
    transitions: list = field(default_factory=list)


class BatchedLearner:
    """B lockstep episode slots around one sequential learner's table and models.

    Parameters
    ----------
    learner : the sequential learner (:class:`agents.aseq_agent.Learner`, to move to
        :mod:`agents.aseq`); its env is the reference for the kernel and its
        generator draws the scenarios, its table is shared and updated in place
    batch_size : number of slots B (``qlearning.batch_size``)
    """

    def __init__(self, learner, batch_size: int):
        self.learner = learner
        self.B = int(batch_size)
        self.kernel = BatchedIntersection(learner.env, self.B)
        self._names = {sc.name: i for i, sc in enumerate(self.kernel.scenarios)}
        self._beliefs = [learner.belief] + [_clone_belief(learner.belief) for _ in range(self.B - 1)]
        self._policies: list[dict] = [learner._targets] + [{} for _ in range(self.B - 1)]
        self._acc_ego = learner.env.accelerations("ego")
        w, reward = learner.reward.cfg, learner.reward
        # R with no opponent left (no conflict: the game term at its maximum), per ego action
        self._alone = [w.w1 * tom_reward(float(a), 0.0, reward.epsilon) + w.w2 for a in self._acc_ego]
        self._shared = _share_margins(learner.shield, learner.disc)

    def _policy(self, b: int, sc):
        cache = self._policies[b]
        if sc.name not in cache:
            cache[sc.name] = make_target_policy(sc.target.behavior, self.learner.env.accelerations("target"),
                                                **sc.target.params)
        pol = cache[sc.name]
        pol.reset(sc.seed)
        return pol

    def _start(self, b: int, episode: int, epsilon: float, scenario: str | None) -> _Slot:
        env = self.learner.env
        if scenario is None:  # the env's own draw: the same generator and order as Learner.episode
            env.reset()
            sc = env.scenario
        else:
            sc = self.kernel.scenarios[self._names[scenario]]
        obs = self.kernel.reset([b], [self._names[sc.name]])
        belief = self._beliefs[b]
        belief.reset()
        p = belief.update(obs[0, 0])
        sl = _Slot(episode, epsilon, sc, self._policy(b, sc), belief, obs[0, 0], obs[1, 0], p, 0, obs[0, 0].tolist())
        sl.s = self._index(sl)
        return sl

    def _margins(self, sl: _Slot, owner):
        """The margins of the slot's ego observation as ``owner`` (the shield or the
        discretiser) reads them: computed once per observation when both read the same."""
        if not self._shared:
            return owner.margins(sl.row)
        if sl.m is None:
            sl.m = owner.margins(sl.row)
        return sl.m

    def _index(self, sl: _Slot) -> int:
        """The state of the slot's ego observation and belief (:meth:`agents.aseq.Discretiser.index`)."""
        disc = self.learner.disc
        m = self._margins(sl, disc) if disc.cfg.scheme == "margins" else None
        return disc.index(sl.obs_ego, sl.p, m)

    def train(self, start: int, stop: int, halt=None) -> Iterator[tuple[int, dict]]:
        """Training episodes ``start .. stop-1`` (ε of each from the table's schedule, scenarios
        drawn by the env); yields ``(episode, outcome)`` as each ends (not in order when B > 1).

        When the iterator is exhausted no episode is in flight: the episodes that ended are
        ``start .. k-1`` for some k. ``halt`` (a callable): once it returns true no further
        episode starts, so the running ones end and k < ``stop`` (a drain)."""
        eps = self.learner.table.epsilon

        def schedule():
            for ep in range(start, stop):
                if halt is not None and halt():
                    return
                yield ep, eps(ep), None
        return self._run(schedule(), learn=True, rewards=True)

    def play(self, scenarios: list[str], epsilon: float = 0.0, learn: bool = False,
             rewards: bool = False) -> list[dict]:
        """One episode on each named scenario, B at a time; outcomes in the given order."""
        outs: dict[int, dict] = {}
        for ep, out in self._run(((k, epsilon, name) for k, name in enumerate(scenarios)), learn, rewards):
            outs[ep] = out
        return [outs[k] for k in range(len(scenarios))]

    def _act(self, states: list[int], epsilons: list[float], a_prev=None) -> list[int]:
        """:meth:`agents.aseq.QTable.act` for several states: one uniform draw per state, then
        one action draw per exploring state (in order), greedy (first maximum) otherwise.
        ``a_prev`` (with a jerk-limited ego): the observed accelerations, whose reachable
        actions (:meth:`envs.world.World.feasible`) are the only ones explored or maximised over."""
        table = self.learner.table
        explore = table.rng.random(len(states)) < np.asarray(epsilons)
        if a_prev is None:
            acts = table.q[states].argmax(axis=1)
            if explore.any():
                acts[explore] = table.rng.integers(table.n_actions, size=int(explore.sum()))
            return acts.tolist()
        mask = self.learner.env.world.feasible("ego", np.asarray(a_prev, dtype=float))
        acts = np.where(mask, table.q[states], -np.inf).argmax(axis=1)
        if explore.any():
            m = mask[explore]
            pick = np.minimum((table.rng.random(len(m)) * m.sum(axis=1)).astype(np.int64), m.sum(axis=1) - 1)
            acts[explore] = (np.cumsum(m, axis=1) > pick[:, None]).argmax(axis=1)
        return acts.tolist()

    def _run(self, schedule, learn: bool, rewards: bool) -> Iterator[tuple[int, dict]]:
        """The lockstep loop of :meth:`agents.aseq_agent.Learner.episode` over B slots."""
        if learn and not rewards:
            raise ValueError("BatchedLearner: learning needs the rewards")
        L, kern, B = self.learner, self.kernel, self.B
        table, reward, shield, player = L.table, L.reward, L.shield, L.player
        limited = L.feasible is not None  # a jerk-limited ego: choices among the reachable actions
        slots: list[_Slot | None] = [None] * B
        schedule = iter(schedule)

        def fill(b: int) -> None:
            nxt = next(schedule, None)
            slots[b] = None if nxt is None else self._start(b, *nxt)
            if nxt is None:
                kern.alive[:, b] = False  # retired: the kernel leaves the slot alone

        for b in range(B):
            fill(b)
        actions = np.zeros((2, B), dtype=np.int64)
        while any(sl is not None for sl in slots):
            run = [b for b in range(B) if slots[b] is not None]
            target_live = kern.alive[1].tolist()
            deciding = [slots[b] for b in run if slots[b].held == 0]
            if B == 1:  # exactly Learner.episode's draws
                for sl in deciding:
                    sl.a = table.act(sl.s, sl.epsilon, L.feasible(float(sl.obs_ego[O.OWN_ACCEL])) if limited else None)
            elif deciding:  # ε-greedy for all deciding slots with one vector of draws
                a_prev = [sl.row[O.OWN_ACCEL] for sl in deciding] if limited else None
                for sl, a in zip(deciding, self._act([sl.s for sl in deciding], [sl.epsilon for sl in deciding],
                                                     a_prev)):
                    sl.a = a
            for sl in deciding:  # a new decision; it is held for k env steps (an SMDP transition)
                sl.s_dec, sl.macro_r, sl.discount = sl.s, 0.0, 1.0
            for b in run:  # the table's decision, or the shield's brake where it fires (sl.a is credited)
                sl = slots[b]
                a_cmd = player.command(sl.a, float(sl.row[O.OWN_ACCEL]))  # the planner's ramp
                actions[0, b] = a_cmd if shield is None else shield.action(sl.row, a_cmd, self._margins(sl, shield))
                if target_live[b]:
                    actions[1, b] = int(sl.policy.act(sl.obs_target))
            pre = (kern.s.copy(), kern.v.copy(), kern.a.copy())
            out = kern.step(actions, payoffs=False)
            rows = out.obs[0].tolist()
            for b in run:
                sl = slots[b]
                sl.obs_ego, sl.obs_target, sl.row, sl.m = out.obs[0, b], out.obs[1, b], rows[b], None
                if target_live[b]:
                    sl.p = sl.belief.update(sl.obs_ego)
            R = [0.0] * B
            if rewards:
                live = [b for b in run if target_live[b]]
                if live:
                    idx = np.array(live, dtype=np.int64)
                    step = reward.step_batch(tuple(x[0, idx] for x in pre), tuple(x[1, idx] for x in pre),
                                             actions[0, idx], actions[1, idx], [slots[b].p for b in live])
                    for b, r in zip(live, step.R.tolist()):
                        R[b] = r
                a_ego = actions[0].tolist()
                for b in run:
                    if not target_live[b]:  # no opponent left: no conflict, the game term at its maximum
                        R[b] = self._alone[a_ego[b]]
            yield from self._close(slots, run, out, pre, R, learn, fill)

    def _close(self, slots, run, out, pre, R, learn, fill) -> Iterator[tuple[int, dict]]:
        """The bookkeeping of one lockstep step for the running slots ``run``: shaped rewards,
        closed decisions (transitions or updates), and each finished episode's update, outcome
        (yielded) and the next episode in its slot (``fill``)."""
        L, kern, table, reward = self.learner, self.kernel, self.learner.table, self.learner.reward
        k_hold, gamma = L.cfg.qlearning.decision_steps, L.cfg.qlearning.gamma
        interrupt, lam, disc = L.cfg.qlearning.interrupt, L.cfg.qlearning.trace_lambda, L.disc
        cleared_, truncated, terminated = out.cleared[0].tolist(), out.truncated[0].tolist(), out.terminated[0].tolist()
        collided, jerk = kern.collided.tolist(), (out.accel[0] - pre[2][0]).tolist()
        for b in run:
            sl = slots[b]
            cleared, timed_out = cleared_[b], truncated[b]
            r = reward.shaped(R[b], collided[b], cleared, timed_out, jerk[b])
            done = terminated[b] or timed_out
            sl.macro_r += sl.discount * r
            sl.discount *= gamma
            sl.held += 1
            s_now = self._index(sl) if interrupt and not done and sl.held < k_hold else None
            if done or sl.held == k_hold or (s_now is not None and disc.interrupts(sl.s_dec, s_now)):
                s2 = (self._index(sl) if s_now is None else s_now) if not done else sl.s
                if learn and lam > 0.0:
                    sl.transitions.append((sl.s_dec, sl.a, sl.macro_r, s2, done, sl.discount))
                elif learn:
                    table.update(sl.s_dec, sl.a, sl.macro_r, s2, terminal=done, discount=sl.discount)
                sl.s, sl.held = s2, 0
            sl.ret_raw += R[b]
            sl.ret += r
            sl.steps += 1
            sl.cleared = cleared
            if done:
                if sl.transitions:
                    table.update_episode(sl.transitions, lam)
                # hooks such as train's on_episode read the learner's env.scenario as the episode's
                # (the env is only reset for its draws here, which set it again)
                L.env.scenario = sl.scenario
                yield sl.episode, {"return": sl.ret, "return_raw": sl.ret_raw, "steps": sl.steps,
                                   "collided": collided[b], "cleared": sl.cleared,
                                   "scenario": sl.scenario.name}
                fill(b)


def _share_margins(shield, disc) -> bool:
    """Whether the shield and the margin state read the same margins of an observation (the
    same geometry, stopped speed and target motion), so one computation serves both."""
    return (shield is not None and disc.cfg.scheme == "margins" and shield.geometry == disc.geometry
            and shield.stopped == disc.cfg.stopped_speed_mps
            and shield.target_accel == (disc.cfg.target_motion == "accel"))
