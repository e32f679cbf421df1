"""Theory of mind of order k: a belief about the target's intent (paper eq18) and level-k above it (SPEC §4).

The ego infers ``P_malicious``, the probability that the target vehicle
intends to act maliciously (not yield, speed, accelerate into the gap), and
turns it into the ToM reward of eq18::

    R_ToM = sigmoid(-epsilon * a_ego * P_malicious)

Pipeline
--------
1. **Evidence** (:func:`evidence`, :class:`EvidenceBins`): each step the ego's
   observation vector (:mod:`envs.observation`) is mapped to five discrete
   evidence states about the target:

   ===========  ===============================================================
   node         meaning (states = bins of :class:`ToMConfig` edges)
   ===========  ===============================================================
   speed        target speed / speed limit ("exceeds the legal limit")
   accel        target acceleration of the last step ("accelerating")
   to_conflict  target path distance to the conflict point (the context)
   yielding     1 if the target gives way: before the conflict point, the ego
                not clear of it, and the target decelerating or stopped
   time_gap     target's minus ego's time to the conflict point; one extra
                state when either is already past it
   ===========  ===============================================================

2. **Bayesian network** (:func:`fit`): a ``pgmpy`` ``DiscreteBayesianNetwork``
   whose root ``malicious`` (0 lawful, 1 malicious) is a parent of every
   evidence node. ``structure="context"`` (the default) adds three
   evidence-to-evidence edges that a naive-Bayes model gets wrong:
   ``to_conflict -> accel`` (accelerating *after* the conflict point is what a
   lawful driver does too), ``accel -> yielding`` (yielding is partly a
   function of the acceleration; without the edge the same deceleration is
   counted twice) and ``speed -> time_gap`` (a fast target arrives early
   whatever its intent). ``structure="naive"`` is plain naive Bayes. The CPDs
   of the evidence nodes are **learned from historical trajectories**
   (:func:`aseq_marl.tom_fit.generate_history`: the simulator with labelled lawful and
   malicious targets against varied ego policies) with pgmpy's
   ``DiscreteBayesianEstimator`` and a BDeu (or K2) prior, so a state never
   seen in the history keeps a non-zero probability. The root CPD is the
   configured prior ``prior_malicious``, not the class balance of the
   history, which is an artefact of how the history was generated.

3. **Query.** :meth:`ToMModel.posterior_pgmpy` answers ``P(malicious | e)``
   by variable elimination (pgmpy, the reference); :meth:`ToMModel.posterior`
   answers the same from a precomputed numpy table of log-likelihood ratios,
   one entry per evidence combination (the two agree to ~1e-15 over all
   2,800 combinations; the table is what runs every step).

4. **Filter over the episode** (:class:`BeliefFilter`, order 1). Beliefs
   accumulate over the history, not one step alone: a recursive Bayes filter
   in log-odds, ``l_t = l_{t-1} + w * LLR(e_t)`` from ``l_0 = logit(prior)``,
   clamped to ``[logit(belief_floor), logit(belief_ceiling)]``. Why this
   filter: the target's type is a fixed (hidden) property of the driver, so
   the exact Bayes update for i.i.d. evidence is this sum. Consecutive steps
   are strongly correlated (the same evidence repeats for a second or more),
   so the plain sum is over-confident; ``evidence_weight`` ``w`` < 1 tempers
   each step's ratio (a "power likelihood") so that the belief moves over a
   few tenths of a second instead of jumping to certainty in one step, and
   the clamp keeps it responsive: a belief pinned at 1e-9 could not recover
   when a target that looked lawful turns (the deceptive target of SPEC §6).
   ``switch_prob`` > 0 turns the filter into a two-state hidden-type HMM
   (the type may switch with that probability per step, a forward
   prediction step before each update); it is off by default because the
   clamp already bounds how long a reversal takes and the paper treats the
   type as fixed. The default ``w`` = 0.3 was chosen by measurement (below):
   smaller ``w`` is slightly more accurate on the trained mix but slower to
   flag a deceptive target after it reveals itself; larger ``w`` the reverse.

5. **Order.** :func:`make_belief` builds the belief model for ``order``:
   0 = none (:class:`NoToM`, belief 0, so ``R_ToM`` = 0.5 is constant; the
   paper's Case B), 1 = :class:`BeliefFilter` (Case C, the paper), k >= 2 =
   :class:`LevelKBelief` (:mod:`aseq_marl.method.tom.levelk`): the ego also
   models the target's belief about the ego (level-k / cognitive hierarchy);
   it wraps the order-1 filter and its ``belief`` — what eq18 uses — is the
   order-k probability that the target will not yield. Any class with
   ``order``, ``reset()``, ``update(ego_obs) -> float``, ``belief``,
   ``beliefs`` (every order's) and ``clone()`` satisfies :class:`BeliefModel`.

The measurements behind the defaults are in ``docs/model.md`` (ToM).

Files
-----
:meth:`ToMModel.save` writes plain JSON (config, node states, structure, CPD
values, metadata), atomically; :meth:`ToMModel.load` validates schema,
version, shapes and probabilities and raises :class:`ValueError` naming the
problem. Never pickle.

Example
-------
>>> model = aseq_marl.tom_fit.default_model()               # doctest: +SKIP
>>> belief = make_belief(model, model.config)                # doctest: +SKIP
>>> belief.reset(); p = belief.update(obs["ego"])            # doctest: +SKIP
>>> r = tom_reward(a_ego=2.0, p_malicious=p, epsilon=1.0)    # doctest: +SKIP
"""

from __future__ import annotations

from aseq_marl.method.tom.belief import BeliefFilter, BeliefModel, NoToM, evaluate, make_belief, tom_reward
from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, MAX_ORDER, STRUCTURES, ToMConfig
from aseq_marl.method.tom.evidence import EvidenceBins, evidence
from aseq_marl.method.tom.levelk import LevelKBelief, ego_yielding, target_yielding
from aseq_marl.method.tom.network import FORMAT, VERSION, ToMModel, fit

__all__ = [
    "FORMAT",
    "VERSION",
    "STRUCTURES",
    "ToMConfig",
    "LABEL",
    "EVIDENCE_NODES",
    "EvidenceBins",
    "evidence",
    "fit",
    "ToMModel",
    "BeliefModel",
    "NoToM",
    "BeliefFilter",
    "LevelKBelief",
    "MAX_ORDER",
    "ego_yielding",
    "target_yielding",
    "make_belief",
    "tom_reward",
    "evaluate",
]
