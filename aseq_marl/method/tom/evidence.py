"""Evidence: an ego observation as five discrete states about the target (:class:`EvidenceBins`)."""

from __future__ import annotations

import math
from bisect import bisect_right

from aseq_marl.method.tom.config import ToMConfig
from aseq_marl.model.config import EnvConfig
from envs import observation as O


class EvidenceBins:
    """Maps an ego observation vector to the evidence tuple (see the :mod:`aseq_marl.method.tom` docstring).

    Parameters
    ----------
    cfg : the bins
    speed_limit_mps : the legal limit the speed ratio is relative to (m/s);
        default :attr:`aseq_marl.model.config.WorldConfig.speed_limit_mps`
    """

    def __init__(self, cfg: ToMConfig | None = None, speed_limit_mps: float | None = None):
        cfg = cfg or ToMConfig()
        if speed_limit_mps is None:
            speed_limit_mps = EnvConfig().world.speed_limit_mps
        if not (math.isfinite(speed_limit_mps) and speed_limit_mps > 0):
            raise ValueError(f"speed_limit_mps must be a positive number, got {speed_limit_mps!r}")
        self.cfg = cfg
        self.speed_limit_mps = float(speed_limit_mps)
        # Python lists + bisect beat numpy on scalars by an order of magnitude
        self._speed = [e * self.speed_limit_mps for e in cfg.speed_ratio_edges]
        self._accel = list(cfg.accel_edges)
        self._dist = list(cfg.to_conflict_edges)
        self._gap = list(cfg.time_gap_edges)
        self._gap_na = len(self._gap) + 1
        self._yield_a = cfg.yield_accel_mps2
        self._stop_v = cfg.stopped_speed_mps
        self._clear = -cfg.clear_margin_m

    def __call__(self, ego_obs) -> tuple[int, int, int, int, int]:
        o = ego_obs.tolist() if hasattr(ego_obs, "tolist") else list(ego_obs)
        v, a, d = o[O.OTHER_SPEED], o[O.OTHER_ACCEL], o[O.OTHER_TO_CONFLICT]
        yielding = int(d > 0.0 and o[O.OWN_TO_CONFLICT] > self._clear and (a <= self._yield_a or v <= self._stop_v))
        t_other, t_own = o[O.OTHER_TIME_TO_CONFLICT], o[O.OWN_TIME_TO_CONFLICT]
        gap = self._gap_na if (t_other < 0.0 or t_own < 0.0) else bisect_right(self._gap, t_other - t_own)
        return (bisect_right(self._speed, v), bisect_right(self._accel, a), bisect_right(self._dist, d),
                yielding, gap)


def evidence(ego_obs, cfg: ToMConfig | None = None, speed_limit_mps: float | None = None) -> tuple[int, ...]:
    """Discrete evidence ``(speed, accel, to_conflict, yielding, time_gap)`` from the ego's observation.

    A convenience around :class:`EvidenceBins` (build one once for per-step use,
    or use :meth:`ToMModel.evidence`). The target's presence is not part of the
    evidence: filters skip steps with ``OTHER_PRESENT = 0``.
    """
    return EvidenceBins(cfg, speed_limit_mps)(ego_obs)
