"""Settings of the theory-of-mind model (:class:`ToMConfig`) and the network's node names."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from aseq_marl.model.config import Config, ConfigError, param

LABEL = "malicious"
"""the hidden (label) node: 0 = lawful, 1 = malicious"""
EVIDENCE_NODES = ("speed", "accel", "to_conflict", "yielding", "time_gap")
"""evidence nodes, in the order of :func:`evidence`'s tuple"""
STRUCTURES = {
    "naive": (),
    "context": (("to_conflict", "accel"), ("accel", "yielding"), ("speed", "time_gap")),
}
"""evidence-to-evidence edges added to ``malicious -> every evidence node``"""
_MODEL_FIELDS = ("speed_ratio_edges", "accel_edges", "to_conflict_edges", "time_gap_edges",
                 "yield_accel_mps2", "stopped_speed_mps", "clear_margin_m", "structure",
                 "prior_type", "equivalent_sample_size")
"""ToMConfig fields that define the network; a belief's config must match its model's"""


MAX_ORDER = 9
"""the highest ToM order a config accepts (the level-k recursion costs O(k^2) per step)"""


def _increasing(values: tuple[float, ...]) -> bool:
    return all(b > a for a, b in zip(values, values[1:]))


@dataclass(frozen=True)
class ToMConfig(Config):
    """Theory of mind: evidence bins, network fitting, the order-1 filter, the level-k belief of
    orders >= 2 (:mod:`aseq_marl.method.tom.levelk`) and eq18."""

    order: int | None = param(None, "-", "ToM order: 0 = none (cases A, B; R_ToM constant 0.5), 1 = first-order belief "
                              "about the target's intent (Case C, P_malicious); k >= 2 = level-k: the ego also models "
                              "the target's belief about the ego, and eq18 uses P(the target will not yield) of order k; "
                              "null (default): the agent's ablation sets it, 1 without one", low=0, high=MAX_ORDER)
    model_file: str | None = param(None, "-", "a fitted network ('aseq tom fit --out FILE') to use; null: the default "
                                   "network, fitted on a seeded history and cached")
    epsilon: float = param(1.0, "1/(m/s^2)", "sensitivity of R_ToM = sigmoid(-epsilon a_ego P_malicious) (eq18)",
                           low=0.0, low_open=True)
    prior_malicious: float = param(0.5, "-", "prior P(malicious) before any evidence; also the root CPD of the network",
                                   low=0.0, high=1.0, low_open=True)
    belief_floor: float = param(0.01, "-", "the filtered belief never goes below this (keeps it responsive)",
                                low=0.0, high=0.5, low_open=True)
    belief_ceiling: float = param(0.99, "-", "the filtered belief never goes above this (keeps it responsive)",
                                  low=0.5, high=1.0)
    evidence_weight: float = param(0.3, "-", "weight w of each step's log-likelihood ratio in the filter; < 1 tempers "
                                   "the correlation between consecutive steps", low=0.0, high=1.0, low_open=True)
    switch_prob: float = param(0.0, "1/step", "probability per step that the target's type switches (hidden-type HMM); "
                               "0 = fixed type, a plain recursive Bayes filter", low=0.0, high=0.5)
    structure: str = param("context", "-", "network structure: 'naive' (malicious -> each evidence node) or 'context' "
                           "(+ to_conflict->accel, accel->yielding, speed->time_gap)", choices=tuple(STRUCTURES))
    prior_type: str = param("BDeu", "-", "Dirichlet prior of the CPD estimator (unseen states keep probability > 0)",
                            choices=("BDeu", "K2"))
    equivalent_sample_size: float = param(10.0, "-", "equivalent sample size of the BDeu prior", low=0.0, low_open=True)
    speed_ratio_edges: tuple[float, ...] = param(
        (0.1, 0.6, 0.9, 1.03, 1.15, 1.35), "-",
        "bin edges of the target's speed divided by the speed limit (states = edges + 1)", low=0.0)
    accel_edges: tuple[float, ...] = param(
        (-3.5, -0.5, 0.5, 1.5), "m/s^2", "bin edges of the target's acceleration of the last step")
    to_conflict_edges: tuple[float, ...] = param(
        (0.0, 10.0, 25.0, 45.0), "m", "bin edges of the target's path distance to the conflict point (negative: past)")
    time_gap_edges: tuple[float, ...] = param(
        (-4.0, -1.5, -0.5, 0.5, 1.5, 4.0), "s", "bin edges of the target's minus the ego's time to the conflict point "
        "(one more state when either is past it)")
    yield_accel_mps2: float = param(-0.5, "m/s^2", "at or below this acceleration the target counts as decelerating "
                                    "(for 'yielding')", high=0.0)
    stopped_speed_mps: float = param(0.5, "m/s", "at or below this speed the target counts as stopped (for 'yielding')",
                                     low=0.0)
    clear_margin_m: float = param(4.0, "m", "the ego has cleared the conflict zone once this far past the conflict "
                                  "point (for 'yielding')", low=0.0)

    prior_ego_yields: float = param(0.5, "-", "order >= 2: the simulated target's prior belief that the ego yields (Q)",
                                    low=0.0, high=1.0, low_open=True)
    ego_yield_llr: float = param(3.0, "-", "order >= 2: log-likelihood ratio one step of the ego yielding (or not) "
                                 "adds to (or takes from) the simulated target's belief Q", low=0.0, low_open=True)
    ego_evidence_memory: float = param(0.5, "-", "order >= 2: factor m on Q's log-odds before each step's evidence "
                                       "(1 = plain sum over the history, 0 = the last step only)", low=0.0, high=1.0)
    level_evidence_weight: float = param(0.3, "-", "order >= 2: weight of each step's likelihood in the update of the "
                                         "level weights (adaptive level-k; < 1 tempers correlated steps)",
                                         low=0.0, high=1.0, low_open=True)
    level_floor: float = param(0.05, "-", "order >= 2: share of the uniform distribution mixed into the level weights "
                               "each step (a level that was wrong can win back)", low=0.0, high=0.5)

    def check(self) -> None:
        if not self.belief_floor <= self.prior_malicious <= self.belief_ceiling:
            raise ConfigError(f"{self._name('prior_malicious')} ({self.prior_malicious}) must lie within "
                              f"[belief_floor, belief_ceiling] = [{self.belief_floor}, {self.belief_ceiling}]")
        if self.belief_ceiling >= 1.0:
            raise ConfigError(f"{self._name('belief_ceiling')} must be < 1, got {self.belief_ceiling}")
        if self.prior_ego_yields >= 1.0:
            raise ConfigError(f"{self._name('prior_ego_yields')} must be < 1, got {self.prior_ego_yields}")
        if self.prior_malicious >= 1.0:
            raise ConfigError(f"{self._name('prior_malicious')} must be < 1, got {self.prior_malicious}")
        for name in ("speed_ratio_edges", "accel_edges", "to_conflict_edges", "time_gap_edges"):
            edges = getattr(self, name)
            if not edges:
                raise ConfigError(f"{self._name(name)} must have at least one edge")
            if not _increasing(edges):
                raise ConfigError(f"{self._name(name)} must be strictly increasing, got {list(edges)}")
            if not all(math.isfinite(e) for e in edges):
                raise ConfigError(f"{self._name(name)} must be finite, got {list(edges)}")

    @property
    def cardinality(self) -> dict[str, int]:
        """Number of states of every node (the label included)."""
        return {LABEL: 2, "speed": len(self.speed_ratio_edges) + 1, "accel": len(self.accel_edges) + 1,
                "to_conflict": len(self.to_conflict_edges) + 1, "yielding": 2,
                "time_gap": len(self.time_gap_edges) + 2}

    @property
    def edges(self) -> tuple[tuple[str, str], ...]:
        """Edges of the network for :attr:`structure`."""
        return tuple((LABEL, n) for n in EVIDENCE_NODES) + STRUCTURES[self.structure]

    @property
    def resolved_order(self) -> int:
        """:attr:`order`, or 1 when it is unset (outside an agent config)."""
        return 1 if self.order is None else self.order

    def model_fields(self) -> dict[str, Any]:
        """The fields that define the network (must match between a model and its belief filter)."""
        d = self.to_dict()
        return {k: d[k] for k in _MODEL_FIELDS}
