"""Accuracy of a fitted model on a held-out history (:func:`evaluate`) and query timings (:func:`benchmark`)."""

from __future__ import annotations

import time

import numpy as np

from aseq_marl.method.tom.belief import BeliefFilter
from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.network import ToMModel
from envs import observation as O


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


def benchmark(model: ToMModel, n: int = 2000, seed: int = 0) -> dict[str, float]:
    """Per-query times in µs: pgmpy VE, the numpy table, evidence extraction, a filter update."""
    rng = np.random.default_rng(seed)
    evs = [tuple(int(rng.integers(k)) for k in model.shape) for _ in range(n)]
    model.posterior_pgmpy(evs[0])
    n_ve = max(n // 10, 50)
    t = time.perf_counter()
    for e in evs[:n_ve]:
        model.posterior_pgmpy(e)
    ve = (time.perf_counter() - t) / n_ve * 1e6
    t = time.perf_counter()
    for e in evs:
        model.posterior(e)
    tab = (time.perf_counter() - t) / n * 1e6
    obs = O.make(other_speed=13.2, other_accel=0.0, other_to_conflict=30.0, own_to_conflict=25.0,
                 own_time_to_conflict=2.5, other_time_to_conflict=2.3)
    t = time.perf_counter()
    for _ in range(n):
        model.evidence(obs)
    ev_us = (time.perf_counter() - t) / n * 1e6
    filt = BeliefFilter(model)
    t = time.perf_counter()
    for _ in range(n):
        filt.update(obs)
    up = (time.perf_counter() - t) / n * 1e6
    return {"ve_query_us": ve, "table_query_us": tab, "evidence_us": ev_us, "filter_update_us": up}
