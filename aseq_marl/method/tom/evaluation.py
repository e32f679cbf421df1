"""Accuracy of a fitted model on a held-out history (:func:`evaluate`); query timings are ``aseq bench tom``."""

from __future__ import annotations

import numpy as np

from aseq_marl.method.tom.belief import BeliefFilter
from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.network import ToMModel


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
