"""Episode metrics (SPEC §7; the paper gives no definitions, these are ours).

* **crossing time** (s): from the episode start until the ego's rear leaves
  the intersection box; ``None`` if it never does (collision or time-out).
* **minimum speed** (m/s): the ego's minimum over that interval (over the
  whole episode when it does not cross).
* **comfort index** (m/s^3): RMS jerk of the ego over the same interval,
  jerk being the change of the realised acceleration ``Δv/dt`` per step
  divided by dt; lower is smoother. Kept as *the* comfort index (reports, eval
  JSON); two other common definitions sit beside it for comparison:
* **mean absolute jerk** (m/s^3): the mean of ``|jerk|`` over the same steps
  (an L1 comfort measure, less dominated by single spikes than the RMS);
* **peak acceleration change** (m/s^2 per step): the largest ``|Δa|`` between
  two consecutive steps (dt apart), and the same as a rate, the **peak jerk**
  (m/s^3 = peak change / dt), what jerk-bounded planners limit.
* **minimum distance** (m): minimum centre-to-centre distance while both
  vehicles are on the map; reported as "Hit" when they collide.

:func:`summarize` aggregates episodes as mean ± 95 % confidence half-width.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from aseq_marl.episode import EpisodeLog

# two-sided 95 % Student-t quantiles for small samples (df = 1..30), then normal
_T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042]


@dataclass(frozen=True)
class EpisodeMetrics:
    """The paper's four comparison metrics for one episode (SPEC §7)."""

    name: str
    collided: bool
    crossing_time_s: float | None
    min_speed_mps: float
    comfort_index: float
    min_distance_m: float
    mean_abs_jerk_mps3: float = 0.0
    """mean of |jerk| over the crossing interval (m/s^3)"""
    peak_accel_change_mps2: float = 0.0
    """largest change of the realised acceleration between two steps (m/s^2 per step of dt)"""
    peak_jerk_mps3: float = 0.0
    """``peak_accel_change_mps2 / dt`` (m/s^3)"""

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}

    @property
    def min_distance_label(self) -> str:
        return "Hit" if self.collided else f"{self.min_distance_m:.3f}"


def episode_metrics(log: EpisodeLog) -> EpisodeMetrics:
    """Compute :class:`EpisodeMetrics` from a recorded episode."""
    ego = log.vehicles["ego"]
    t_cross = log.cleared_time_s.get("ego")
    alive = ego["alive"].astype(bool)
    # the ego's last time on the map: the step it cleared, or the last recorded one
    last = int(np.nonzero(alive)[0][-1]) + 1 if not alive.all() else len(alive) - 1
    last = min(last, len(alive) - 1)
    v = ego["speed"][: last + 1]
    acc = np.concatenate([[ego["accel"][0]], np.diff(v) / log.dt_s])
    jerk = np.diff(acc) / log.dt_s
    comfort = float(np.sqrt(np.mean(jerk ** 2))) if jerk.size else 0.0
    mean_abs = float(np.mean(np.abs(jerk))) if jerk.size else 0.0
    peak_da = float(np.max(np.abs(np.diff(acc)))) if jerk.size else 0.0
    d = log.distance()
    min_d = float(np.nanmin(d)) if np.isfinite(d).any() else math.inf
    return EpisodeMetrics(name=log.scenario, collided=log.collided, crossing_time_s=t_cross,
                          min_speed_mps=float(v.min()), comfort_index=comfort, min_distance_m=min_d,
                          mean_abs_jerk_mps3=mean_abs, peak_accel_change_mps2=peak_da,
                          peak_jerk_mps3=peak_da / log.dt_s)


def mean_ci(values) -> tuple[float, float, int]:
    """Mean, 95 % confidence half-width (Student t) and count of the finite values."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(x[0]), math.nan, 1
    t = _T95[n - 2] if n - 1 <= len(_T95) else 1.96
    return float(x.mean()), float(t * x.std(ddof=1) / math.sqrt(n)), n


SUMMARY_KEYS = ("crossing_time_s", "min_speed_mps", "comfort_index", "min_distance_m", "mean_abs_jerk_mps3",
                "peak_accel_change_mps2", "peak_jerk_mps3")
"""the per-episode metrics :func:`summarize` aggregates"""


def summarize(metrics: list[EpisodeMetrics]) -> dict:
    """Aggregate: collision count and rate, and mean/CI, median and 95th percentile of each
    metric of :data:`SUMMARY_KEYS` (finite values only; min distance without the collided episodes)."""
    out = {"episodes": len(metrics), "collisions": sum(m.collided for m in metrics)}
    out["collision_rate"] = out["collisions"] / max(len(metrics), 1)
    for key in SUMMARY_KEYS:
        vals = [getattr(m, key) for m in metrics if not (key == "min_distance_m" and m.collided)]
        mean, ci, n = mean_ci(vals)
        finite = [v for v in vals if v is not None and math.isfinite(v)]
        out[key] = {"mean": None if math.isnan(mean) else mean, "ci95": None if math.isnan(ci) else ci, "n": n,
                    "median": float(np.median(finite)) if finite else None,
                    "p95": float(np.percentile(finite, 95)) if finite else None}
    return out
