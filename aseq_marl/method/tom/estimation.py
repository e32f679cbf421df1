"""Fitting the network's CPDs on a history with pgmpy (:func:`fit`)."""

from __future__ import annotations

import warnings
from typing import Any, Mapping

import numpy as np

from aseq_marl.model.config import EnvConfig
from aseq_marl.method.tom.config import EVIDENCE_NODES, LABEL, ToMConfig
from aseq_marl.method.tom.network import _CPD, ToMModel, _import_pgmpy


def fit(history_df, cfg: ToMConfig | None = None, *, speed_limit_mps: float | None = None,
        metadata: Mapping[str, Any] | None = None) -> ToMModel:
    """Fit the evidence CPDs on a history (:func:`generate_history`) with pgmpy.

    Uses ``pgmpy.parameter_estimator.DiscreteBayesianEstimator`` (the
    successor of ``pgmpy.estimators.BayesianEstimator`` in pgmpy 1.1) with the
    config's ``prior_type`` and ``equivalent_sample_size``, all states of every
    node declared (so unseen states get the prior's pseudo counts). The root
    CPD is set to ``cfg.prior_malicious``; the history's class balance is
    recorded in the metadata as ``label_fraction``.
    """
    DiscreteBayesianNetwork, TabularCPD, _, DiscreteBayesianEstimator = _import_pgmpy()
    cfg = cfg or ToMConfig()
    nodes = (LABEL, *EVIDENCE_NODES)
    missing = [n for n in nodes if n not in history_df.columns]
    if missing:
        raise ValueError(f"history has no column {missing[0]!r} (needs {', '.join(nodes)})")
    if len(history_df) == 0:
        raise ValueError("history is empty")
    data = history_df[list(nodes)].astype(np.int64)
    card = cfg.cardinality
    for n in nodes:
        lo, hi = int(data[n].min()), int(data[n].max())
        if lo < 0 or hi >= card[n]:
            raise ValueError(f"history column {n!r} has states in [{lo}, {hi}] but the config gives "
                             f"{card[n]} states; was it generated with other bins?")
    if data[LABEL].nunique() < 2:
        raise ValueError("history must contain both lawful (0) and malicious (1) rows")
    if speed_limit_mps is None:
        speed_limit_mps = history_df.attrs.get("speed_limit_mps", EnvConfig().world.speed_limit_mps)
    states = {n: list(range(card[n])) for n in nodes}
    net = DiscreteBayesianNetwork(list(cfg.edges))
    est = DiscreteBayesianEstimator(state_names=states, prior_type=cfg.prior_type,
                                    equivalent_sample_size=cfg.equivalent_sample_size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        net.fit(data, estimator=est)
    cpds: dict[str, _CPD] = {}
    for node in EVIDENCE_NODES:
        c = net.get_cpds(node)
        par = tuple(c.variables[1:])
        for v in (node, *par):
            if list(c.state_names[v]) != states[v]:
                raise RuntimeError(f"pgmpy returned states {c.state_names[v]} for {v!r}")
        vals = np.asarray(c.get_values(), dtype=float).reshape(card[node], *(card[p] for p in par))
        cpds[node] = _CPD(node, par, vals)
    p = cfg.prior_malicious
    cpds[LABEL] = _CPD(LABEL, (), np.array([1.0 - p, p]))
    meta = {"n_rows": int(len(data)), "label_fraction": float(data[LABEL].mean()),
            "created_by": "aseq_marl.method.tom.fit"}
    for k in ("seed", "n_episodes"):
        if k in history_df.attrs:
            meta[k] = history_df.attrs[k]
    try:
        import pgmpy
        meta["pgmpy_version"] = pgmpy.__version__
    except Exception:  # pragma: no cover - metadata only
        pass
    meta.update(metadata or {})
    return ToMModel(cfg, cpds, speed_limit_mps=speed_limit_mps, metadata=meta)
