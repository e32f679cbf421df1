"""Beliefs over an episode: the :class:`BeliefModel` protocol, order 0 (:class:`NoToM`) and order 1
(:class:`BeliefFilter`), :func:`make_belief` (orders >= 2: :mod:`aseq_marl.method.tom.levelk`), the ToM reward of eq18 (:func:`tom_reward`), and the
accuracy of a fitted model's filter on a held-out history (:func:`evaluate`)."""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.network import ToMModel, _logit, _sigmoid
from aseq_marl.model.ops import SCALAR
from envs import observation as O


@runtime_checkable
class BeliefModel(Protocol):
    """What the ego's reward needs from a theory-of-mind model of any order.

    ``belief`` is the probability that enters eq18 (``P_malicious`` at order 1, the order-k
    probability that the target will not yield at order k >= 2); ``beliefs`` holds the belief
    of every order 1..k (empty at order 0), for diagnostics and recordings."""

    order: int

    def reset(self) -> None:
        """Start of an episode: back to the prior."""

    def update(self, ego_obs) -> float:
        """Take one step's ego observation; return the new :attr:`belief`."""

    @property
    def belief(self) -> float:
        """The current belief of this model's order (the ``P`` of eq18)."""

    @property
    def beliefs(self) -> tuple[float, ...]:
        """The current belief of every order 1..k."""

    def clone(self) -> "BeliefModel":
        """A fresh model with the same settings (one per episode slot of a batched learner)."""


class NoToM:
    """Order 0: no theory of mind. The belief is always 0, so ``R_ToM`` = 0.5 is constant (Case B)."""

    order = 0

    def reset(self) -> None:
        pass

    def update(self, ego_obs) -> float:
        return 0.0

    @property
    def belief(self) -> float:
        return 0.0

    @property
    def beliefs(self) -> tuple[float, ...]:
        return ()

    def clone(self) -> "NoToM":
        return NoToM()


class BeliefFilter:
    """Order 1: a recursive Bayes filter over the episode's evidence (see the :mod:`aseq_marl.method.tom` docstring).

    ``l_t = clamp(l'_{t-1} + w * LLR(e_t))`` in log-odds, where ``l'`` is the
    HMM prediction step when ``switch_prob`` > 0 (else ``l' = l``). Steps
    where the target is absent leave the belief unchanged.

    Parameters
    ----------
    model : the fitted network
    cfg : runtime settings (``prior_malicious``, ``belief_floor``/``ceiling``,
        ``evidence_weight``, ``switch_prob``); its network fields must match
        the model's. Default: the model's config.
    """

    order = 1

    def __init__(self, model: ToMModel, cfg: ToMConfig | None = None):
        cfg = cfg or model.config
        if cfg.model_fields() != model.config.model_fields():
            diff = [k for k, v in cfg.model_fields().items() if model.config.model_fields()[k] != v]
            raise ValueError(f"ToMConfig field(s) {diff} differ from the model's; the network was fitted with "
                             f"other bins or structure (refit, or take the model's config)")
        self.model = model
        self.cfg = cfg
        self._disc = model.discretiser
        self._llr = model._llr_flat
        self._strides = model._strides
        self._w = cfg.evidence_weight
        self._h = cfg.switch_prob
        self._l0 = _logit(cfg.prior_malicious)
        self._lo, self._hi = _logit(cfg.belief_floor), _logit(cfg.belief_ceiling)
        self.reset()

    def reset(self) -> None:
        self._l = self._l0
        self._p = _sigmoid(self._l0)
        self.steps = 0
        self.last_evidence: tuple[int, ...] | None = None

    def update(self, ego_obs) -> float:
        if ego_obs[O.OTHER_PRESENT] < 0.5:
            return self._p
        ev = self._disc(ego_obs)
        return self.update_evidence(ev)

    def update_evidence(self, ev) -> float:
        """Update with an evidence tuple directly (see :func:`evidence`)."""
        l = self._l
        if self._h > 0.0:
            p = _sigmoid(l)
            l = _logit(min(max(p + self._h * (1.0 - 2.0 * p), 1e-300), 1.0 - 1e-16))
        s = self._strides
        l += self._w * self._llr[s[0] * ev[0] + s[1] * ev[1] + s[2] * ev[2] + s[3] * ev[3] + s[4] * ev[4]]
        l = self._lo if l < self._lo else (self._hi if l > self._hi else l)
        self._l = l
        self._p = _sigmoid(l)
        self.steps += 1
        self.last_evidence = tuple(ev)
        return self._p

    @property
    def belief(self) -> float:
        return self._p

    @property
    def beliefs(self) -> tuple[float, ...]:
        return (self._p,)

    def clone(self) -> "BeliefFilter":
        return BeliefFilter(self.model, self.cfg)

    @property
    def log_odds(self) -> float:
        """The current belief in log-odds."""
        return self._l


def make_belief(model: ToMModel | None, cfg: ToMConfig | None = None) -> BeliefModel:
    """The belief model of ``cfg.order``: 0 -> :class:`NoToM`, 1 -> :class:`BeliefFilter`,
    k >= 2 -> :class:`aseq_marl.method.tom.levelk.LevelKBelief` (which wraps the order-1 filter)."""
    cfg = cfg or (model.config if model is not None else ToMConfig())
    k = cfg.resolved_order
    if k == 0:
        return NoToM()
    if model is None:
        raise ValueError(f"ToM order {k} needs a fitted ToMModel (see default_model() or 'aseq tom fit')")
    if k == 1:
        return BeliefFilter(model, cfg)
    from aseq_marl.method.tom.levelk import LevelKBelief
    return LevelKBelief(model, cfg)


def tom_reward(a_ego: float, p_malicious: float, epsilon: float, ops=SCALAR) -> float:
    """``R_ToM = sigmoid(-epsilon * a_ego * P_malicious)`` (paper eq18), in (0, 1).

    Parameters
    ----------
    a_ego : the ego's chosen acceleration (m/s^2)
    p_malicious : the belief that the target is malicious, in [0, 1]
    epsilon : sensitivity (1/(m/s^2), > 0)

    For ``a_ego > 0`` the reward falls as the belief rises; at ``P = 0`` it is
    0.5 whatever the acceleration. Stable for any finite input (no overflow).
    With ``ops=ARRAY`` (:mod:`aseq_marl.model.ops`) ``a_ego`` and ``p_malicious`` may be arrays.
    """
    if ops is not SCALAR:
        if not (np.all((0.0 <= p_malicious) & (p_malicious <= 1.0)) and epsilon > 0 and math.isfinite(epsilon)):
            raise ValueError("p_malicious must lie in [0, 1] and epsilon be a positive finite number")
        sigmoid = ops.sigmoid
    else:
        _check(a_ego, p_malicious, epsilon)
        sigmoid = _sigmoid
    return sigmoid(-epsilon * a_ego * p_malicious)


def _check(a_ego, p_malicious, epsilon) -> None:
    if not 0.0 <= p_malicious <= 1.0:
        raise ValueError(f"p_malicious must lie in [0, 1], got {p_malicious!r}")
    if not (epsilon > 0 and math.isfinite(epsilon)):
        raise ValueError(f"epsilon must be a positive finite number, got {epsilon!r}")
    if not math.isfinite(a_ego):
        raise ValueError(f"a_ego must be finite, got {a_ego!r}")


def evaluate(model: ToMModel, history_df, cfg: ToMConfig | None = None) -> dict[str, float]:
    """Accuracy of the per-step posterior and of the filter on a (held-out) history.

    Returns ``step_accuracy`` (single-step posterior > 0.5 vs the label, over
    rows), ``step_log_loss`` (nats per row), ``filter_accuracy`` (filtered
    belief > 0.5 at every step), ``final_accuracy`` (filtered belief at each
    episode's last recorded step) and ``scored_episodes``.
    """
    cfg = cfg or model.config
    ev = history_df[list(EVIDENCE_NODES)].to_numpy()
    y = history_df[LABEL].to_numpy()
    post = model.posterior_table()[tuple(ev.T)]
    eps = 1e-15
    log_loss = -np.mean(y * np.log(post + eps) + (1 - y) * np.log(1 - post + eps))
    filt = BeliefFilter(model, cfg)
    beliefs = np.empty(len(y))
    final_ok, n_ep = 0, 0
    episodes = history_df["episode"].to_numpy()
    prev = None
    for i in range(len(y)):
        if episodes[i] != prev:
            if prev is not None:
                final_ok += int((beliefs[i - 1] > 0.5) == (y[i - 1] == 1))
                n_ep += 1
            filt.reset()
            prev = episodes[i]
        beliefs[i] = filt.update_evidence(ev[i])
    if prev is not None:
        final_ok += int((beliefs[-1] > 0.5) == (y[-1] == 1))
        n_ep += 1
    return {"step_accuracy": float(np.mean((post > 0.5) == (y == 1))),
            "step_log_loss": float(log_loss),
            "filter_accuracy": float(np.mean((beliefs > 0.5) == (y == 1))),
            "final_accuracy": final_ok / max(n_ep, 1),
            "scored_episodes": n_ep}
