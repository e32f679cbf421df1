"""Theory of mind of order k >= 2: a level-k / cognitive-hierarchy belief (:class:`LevelKBelief`, SPEC §4).

What each order believes
------------------------
Every order answers the same question, the one eq18 needs: how likely is it
that the target will **not yield** at its next step? They differ in how they
model the target.

* **Order 1** (:class:`aseq_marl.method.tom.BeliefFilter`, the paper): the
  target has a fixed intent and does not model the ego (a *level-0* driver);
  ``P_1 = P(malicious | evidence so far)`` (eq18 as printed).
* **Order 2**: the target may also be a *level-1* driver, an order-1 reasoner
  about the ego: it watches the ego, forms a belief ``Q`` that the ego will
  yield, and goes when it believes the ego yields (it yields only when it
  believes the ego will not; :class:`agents.scripted.Reactive` is such a
  driver). The ego simulates that belief on its own trajectory — the same
  evidence the target sees: whether the ego is decelerating or stopped before
  the conflict point — so the level-1 target's predicted not-yield
  probability is ``Q``. ``P_2 = w_0 P_1 + w_1 Q``.
* **Order k**: the target may be of any level ``j < k`` (cognitive hierarchy).
  A level-``j`` target (``j >= 1``) goes when it believes the ego yields,
  with a belief of order ``j`` about the ego; that belief is a mixture over
  ego levels ``i < j``: a level-0 ego yields by intent (``Q``), a level-``i``
  ego yields when *its* order-``i`` belief says the target will not yield.
  So, with ``T(m)`` the order-``m`` prediction that the target does not
  yield and ``E(m)`` the order-``m`` prediction that the ego yields::

      T(m) = sum_{j<m} w^T_j t_j / sum_{j<m} w^T_j,   t_0 = P_1,  t_j = E(j)
      E(m) = sum_{i<m} w^E_i e_i / sum_{i<m} w^E_i,   e_0 = Q,    e_i = T(i)

  ``T(1) = P_1``, ``T(2) = mix(P_1, Q)``, ``T(3) = mix(P_1, Q, mix(Q, P_1))``
  (a level-2 target expects the ego to yield when the ego believes it
  malicious), and so on.

**What enters eq18 at order k >= 2**: ``P = T(k)``, the order-k probability
that the target will not yield at its next step, in place of ``P_malicious``:
``R_ToM = sigmoid(-epsilon * a_ego * T(k))``. At order 1 ``T(1) = P_1`` is
the paper's ``P_malicious`` unchanged. The state's belief bin
(:class:`agents.aseq.DiscretisationConfig` ``belief_edges``) bins the same
``T(k)``, so the table layout is the same for every order >= 1.

Level weights (adaptive level-k)
--------------------------------
The weights ``w^T`` over target levels and ``w^E`` over ego levels start
uniform and are updated every step by how well each level predicted what
the vehicle then did (Bayes on the observed yield flag, tempered by
``level_evidence_weight`` like the order-1 filter, and mixed with the
uniform distribution by ``level_floor`` so a level that was wrong for a
while can still win back): ``log w_j += lambda * log P(observed | level
j)``. Steps where no conflict remains (the vehicle is past its conflict
point, or the other has cleared it) are not scored.

The ego's simulated ``Q`` is a log-odds filter with memory:
``l_t = m * l_{t-1} +/- L`` (``+`` when the ego yields this step), clamped to
``[logit(belief_floor), logit(belief_ceiling)]``, ``m = ego_evidence_memory``,
``L = ego_yield_llr``; ``m = 1`` is a plain recursive sum, ``m = 0`` a one-step
belief.

Prior art: the hierarchy of levels is the cognitive hierarchy of Camerer, Ho
and Chong (2004) as applied to driving by Li et al. (game-theoretic
cognitive-hierarchy models of interacting drivers); updating the weights of
the levels online from the other driver's observed actions follows Tian et
al.'s adaptive level-k reasoning at roundabouts/intersections. We keep the
ego's own order-1 Bayesian network (eq18) as the level-0 model, which
neither of them has.
"""

from __future__ import annotations

import math

from aseq_marl.method.tom.belief import BeliefFilter
from aseq_marl.method.tom.config import ToMConfig
from aseq_marl.method.tom.network import ToMModel, _logit, _sigmoid
from envs import observation as O

_P_CLIP = 1e-3
"""predictions are clipped to [_P_CLIP, 1 - _P_CLIP] when scored, so one surprise is not fatal to a level"""


def ego_yielding(ego_obs, cfg: ToMConfig) -> int | None:
    """The ego's own yield flag as the target sees it, from the ego's observation: 1 if the ego is
    decelerating (``<= yield_accel_mps2``) or stopped (``<= stopped_speed_mps``) before its conflict
    point while the target has not cleared it, else 0; ``None`` when no conflict remains (not scored)."""
    if ego_obs[O.OTHER_PRESENT] < 0.5 or ego_obs[O.OWN_TO_CONFLICT] <= 0.0 or \
            ego_obs[O.OTHER_TO_CONFLICT] < -cfg.clear_margin_m:
        return None
    return int(ego_obs[O.OWN_ACCEL] <= cfg.yield_accel_mps2 or ego_obs[O.OWN_SPEED] <= cfg.stopped_speed_mps)


def target_yielding(ego_obs, cfg: ToMConfig) -> int | None:
    """The target's yield flag from the ego's observation (the ``yielding`` evidence node of
    order 1), or ``None`` when no conflict remains (target past its conflict point, ego clear)."""
    if ego_obs[O.OTHER_PRESENT] < 0.5 or ego_obs[O.OTHER_TO_CONFLICT] <= 0.0 or \
            ego_obs[O.OWN_TO_CONFLICT] < -cfg.clear_margin_m:
        return None
    return int(ego_obs[O.OTHER_ACCEL] <= cfg.yield_accel_mps2 or ego_obs[O.OTHER_SPEED] <= cfg.stopped_speed_mps)


def _mix(weights: list[float], values: list[float]) -> float:
    return sum(w * v for w, v in zip(weights, values)) / sum(weights)


def _score(log_w: list[float], preds: list[float], not_yield: int, lam: float, floor: float) -> list[float]:
    """One tempered Bayes step on the level weights (log), then mixed with the uniform distribution."""
    lw = [l + lam * math.log(min(max(p if not_yield else 1.0 - p, _P_CLIP), 1.0 - _P_CLIP))
          for l, p in zip(log_w, preds)]
    top = max(lw)
    w = [math.exp(l - top) for l in lw]
    s = sum(w)
    n = len(w)
    return [math.log((1.0 - floor) * x / s + floor / n) for x in w]


class LevelKBelief:
    """Order ``k >= 2`` (see the module docstring): ``update(ego_obs)`` returns ``T(k)``, the
    probability that the target will not yield at its next step; :attr:`beliefs` holds
    ``(T(1), ..., T(k))``, ``T(1)`` being the order-1 ``P_malicious``.

    Parameters
    ----------
    model : the fitted order-1 network (its filter is the level-0 model)
    cfg : the ToM settings (order, level-k fields); default the model's
    """

    def __init__(self, model: ToMModel, cfg: ToMConfig | None = None):
        cfg = cfg or model.config
        k = cfg.resolved_order
        if k < 2:
            raise ValueError(f"LevelKBelief is for ToM order >= 2, got {k} (use make_belief)")
        self.order = k
        self.model, self.cfg = model, cfg
        self.first = BeliefFilter(model, cfg)
        self._consts = (-cfg.clear_margin_m, cfg.yield_accel_mps2, cfg.stopped_speed_mps, cfg.level_evidence_weight,
                        cfg.level_floor, cfg.ego_evidence_memory, cfg.ego_yield_llr)
        self._q0 = _logit(cfg.prior_ego_yields)
        self._lo, self._hi = _logit(cfg.belief_floor), _logit(cfg.belief_ceiling)
        self.reset()

    def clone(self) -> "LevelKBelief":
        """A fresh belief with the same model and settings."""
        return LevelKBelief(self.model, self.cfg)

    def reset(self) -> None:
        k = self.order
        self.first.reset()
        self._lq = self._q0
        self.log_w_target = [-math.log(k)] * k
        """log weights of target levels 0..k-1"""
        self.log_w_ego = [-math.log(k - 1)] * (k - 1)
        """log weights of ego levels 0..k-2"""
        self._levels()

    @property
    def q_ego_yields(self) -> float:
        """``Q``: the (simulated) level-1 target's belief that the ego yields."""
        return _sigmoid(self._lq)

    @property
    def weights_target(self) -> tuple[float, ...]:
        """Weights of the target levels 0..k-1 (sum 1)."""
        w = [math.exp(l) for l in self.log_w_target]
        return tuple(x / sum(w) for x in w)

    def _levels(self) -> None:
        """The recursion of the module docstring: ``T(1..k)`` and each level's own prediction."""
        k = self.order
        wt = [math.exp(l) for l in self.log_w_target]
        we = [math.exp(l) for l in self.log_w_ego]
        tgt = [self.first.belief] + [0.0] * (k - 1)  # t_j: level-j target's P(not yield)
        ego = [self.q_ego_yields] + [0.0] * (k - 2)  # e_i: level-i ego's P(yield)
        T = [0.0] * (k + 1)
        for m in range(1, k + 1):
            if m >= 2:
                tgt[m - 1] = _mix(we[:m - 1], ego[:m - 1])  # E(m-1)
            T[m] = tgt[0] if m == 1 else _mix(wt[:m], tgt[:m])  # T(1) is P_1 exactly
            if m <= k - 2:
                ego[m] = T[m]
        self._tgt, self._ego = tgt, ego
        self._T = tuple(T[1:])

    def update(self, ego_obs) -> float:
        o = ego_obs.tolist() if hasattr(ego_obs, "tolist") else list(ego_obs)  # floats: fast scalar access
        if o[O.OTHER_PRESENT] < 0.5:
            return self._T[-1]
        clear, ya, sv, lam, floor, mem, llr = self._consts
        own_d, other_d = o[O.OWN_TO_CONFLICT], o[O.OTHER_TO_CONFLICT]
        if other_d > 0.0 and own_d >= clear:  # target_yielding(): scored while a conflict remains
            ty = o[O.OTHER_ACCEL] <= ya or o[O.OTHER_SPEED] <= sv
            self.log_w_target = _score(self.log_w_target, self._tgt, not ty, lam, floor)
        if own_d > 0.0 and other_d >= clear:  # ego_yielding()
            ey = o[O.OWN_ACCEL] <= ya or o[O.OWN_SPEED] <= sv
            if self.order > 2:
                self.log_w_ego = _score(self.log_w_ego, self._ego, ey, lam, floor)
            lq = mem * self._lq + (llr if ey else -llr)
            self._lq = self._lo if lq < self._lo else (self._hi if lq > self._hi else lq)
        self.first.update(o)
        self._levels()
        return self._T[-1]

    @property
    def belief(self) -> float:
        """``T(k)``: what enters eq18 and the state's belief bin."""
        return self._T[-1]

    @property
    def beliefs(self) -> tuple[float, ...]:
        """``(T(1), ..., T(k))``: the belief of every order 1..k (``T(1) = P_malicious``)."""
        return self._T
