"""Beliefs over an episode: the :class:`BeliefModel` protocol, order 0 (:class:`NoToM`) and order 1
(:class:`BeliefFilter`), and :func:`make_belief`."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from aseq_marl.method.tom.config import ToMConfig
from aseq_marl.method.tom.logodds import _logit, _sigmoid
from aseq_marl.method.tom.network import ToMModel
from envs import observation as O


@runtime_checkable
class BeliefModel(Protocol):
    """What the ego's reward needs from a theory-of-mind model of any order."""

    order: int

    def reset(self) -> None:
        """Start of an episode: back to the prior."""

    def update(self, ego_obs) -> float:
        """Take one step's ego observation; return the new ``P_malicious``."""

    @property
    def belief(self) -> float:
        """The current ``P_malicious``."""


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
    def log_odds(self) -> float:
        """The current belief in log-odds."""
        return self._l


def make_belief(model: ToMModel | None, cfg: ToMConfig | None = None) -> BeliefModel:
    """The belief model of ``cfg.order``: 0 -> :class:`NoToM`, 1 -> :class:`BeliefFilter`."""
    cfg = cfg or (model.config if model is not None else ToMConfig())
    if cfg.resolved_order == 0:
        return NoToM()
    if cfg.resolved_order == 1:
        if model is None:
            raise ValueError("ToM order 1 needs a fitted ToMModel (see default_model() or 'aseq tom fit')")
        return BeliefFilter(model, cfg)
    raise ValueError(f"ToM order {cfg.order} is not implemented (0 and 1 are; 2+ is planned, SPEC §4)")
